"""Per-point cloud-to-mesh distances in NumPy (for medians; the core reports only per-frame means).

Each point is tested against the triangles whose centroids are its ``candidates`` nearest ones
(scipy cKDTree), with the exact closest point on a triangle (Ericson, *Real-Time Collision
Detection* §5.1.5). With enough candidates this is the exact nearest-surface distance; the
benchmarks check it against the core's exact per-frame mean.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def closest_points_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(..., 3) closest point of triangle (a, b, c) to p, elementwise over the leading axes."""
    dot = lambda u, v: np.einsum("...i,...i->...", u, v)  # noqa: E731
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = p - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = p - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_in, w_in = vb / denom, vc / denom
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    out = a + v_in[..., None] * ab + w_in[..., None] * ac
    # edges, then vertices (later assignments win: vertex regions take precedence)
    on_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    out = np.where(on_bc[..., None], b + t_bc[..., None] * (c - b), out)
    on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out = np.where(on_ac[..., None], a + t_ac[..., None] * ac, out)
    on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out = np.where(on_ab[..., None], a + t_ab[..., None] * ab, out)
    out = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, out)
    return out


def point_to_mesh_distances_m(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, candidates: int = 24) -> np.ndarray:
    """(P,) distance from each point to the nearest point of the mesh surface, metres."""
    if len(points) == 0:
        return np.zeros(0)
    tri = vertices[faces]  # (F, 3, 3)
    _, nearest = cKDTree(tri.mean(axis=1)).query(points, k=min(candidates, len(faces)))
    t = tri[nearest]  # (P, k, 3, 3)
    p = np.broadcast_to(points[:, None, :], t.shape[:2] + (3,))
    closest = closest_points_on_triangles(p, t[..., 0, :], t[..., 1, :], t[..., 2, :])
    return np.sqrt(((closest - p) ** 2).sum(-1).min(axis=1))

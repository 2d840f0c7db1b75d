"""A naive NumPy twin of the point-cloud term: exact point-to-mesh distances by brute force."""

from __future__ import annotations

import numpy as np

__all__ = ["point_mesh_distances"]


def _segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P, F) distances from points (P, 3) to the segments a→b, each (F, 3)."""
    ab = b - a  # (F, 3)
    ap = points[:, None, :] - a[None]  # (P, F, 3)
    length2 = np.maximum(np.einsum("fi,fi->f", ab, ab), 1e-300)
    s = np.clip(np.einsum("pfi,fi->pf", ap, ab) / length2, 0.0, 1.0)
    return np.linalg.norm(ap - s[..., None] * ab[None], axis=-1)


def point_mesh_distances(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, *, chunk: int = 256) -> np.ndarray:
    """Distance from each point to the nearest point of a triangle mesh's surface.

    The distance to a triangle is the distance to its plane where the point projects inside it,
    else the distance to the nearest of its three edges; the minimum over triangles is exact.

    Args:
        points: (P, 3) float64, metres.
        vertices: (N, 3) float64, metres.
        faces: (F, 3) int vertex indices.

    Returns:
        (P,) float64 distances, metres.
    """
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    e0, e1 = b - a, c - a
    d00, d01, d11 = (np.einsum("fi,fi->f", x, y) for x, y in ((e0, e0), (e0, e1), (e1, e1)))
    denominator = d00 * d11 - d01 * d01
    out = np.empty(len(points))
    for start in range(0, len(points), chunk):
        p = points[start : start + chunk]
        ap = p[:, None, :] - a[None]
        plane = np.einsum("pfi,fi->pf", ap, normal)
        d20, d21 = np.einsum("pfi,fi->pf", ap, e0), np.einsum("pfi,fi->pf", ap, e1)
        v = (d11 * d20 - d01 * d21) / denominator
        w = (d00 * d21 - d01 * d20) / denominator
        inside = (v >= 0) & (w >= 0) & (v + w <= 1)
        best = np.where(inside, np.abs(plane), np.inf)
        for x, y in ((a, b), (b, c), (c, a)):
            best = np.minimum(best, _segment_distances(p, x, y))
        out[start : start + chunk] = best.min(axis=1)
    return out

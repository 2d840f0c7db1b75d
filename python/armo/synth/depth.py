"""Synthetic depth point clouds, made as a RealSense D435 makes them.

For each camera (its left IR sensor is the depth sensor), the scene — mouse, treadmill, head
post — is rasterized by the Rust core's z-buffer (:func:`rasterize`), giving the depth and the
object of every pixel. The pixels whose object is the mouse, through an imperfect mask (eroded
or dilated by one pixel at random; sphere and head-post pixels within ``stray_band_px`` of the
silhouette kept with probability ``stray_probability``), are back-projected with depth noise
growing as the square of the distance (stereo: σ_z = c z², c = ``depth_noise_per_m``)::

    z' = z + N(0, (c z²)²),   x_cam = ((u − cx) / fx · z', (v − cy) / fy · z', z')

(pixel centres at integer coordinates, OpenCV's convention), moved to the world frame, merged
over the cameras and subsampled (optional voxel grid, then at most ``max_points_per_frame``
points at random).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from armo.synth.options import SynthOptions
from armo.synth.rig import View

__all__ = [
    "BACKGROUND",
    "MOUSE",
    "SPHERE",
    "HEAD_POST",
    "OBJECT_NAMES",
    "rasterize",
    "rasterize_numpy",
    "dilate",
    "erode",
    "cloud_from_renders",
]

BACKGROUND, MOUSE, SPHERE, HEAD_POST = -1, 0, 1, 2
"""Object ids of the rendered scene (``BACKGROUND`` where no triangle covers a pixel)."""
OBJECT_NAMES = {MOUSE: "mouse", SPHERE: "sphere", HEAD_POST: "head_post"}


def rasterize(
    vertices_in_camera_m: np.ndarray,
    faces: np.ndarray,
    object_ids: np.ndarray,
    matrix: np.ndarray,
    image_size_px: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Renders triangles with a z-buffer (the Rust core's rasterizer, GIL released).

    Args:
        vertices_in_camera_m: (V, 3) float64, metres, camera frame (x right, y down, z forward).
        faces: (F, 3) int, indices into the vertices.
        object_ids: (F,) int, an id ≥ 0 per face.
        matrix: (3, 3) pinhole intrinsics (fx, fy, cx, cy are used; no skew, no distortion).
        image_size_px: (width, height).

    Returns:
        depth (H, W) float64, metres along the optical axis, +inf where empty;
        triangle_id (H, W) int64, face index or -1; object_id (H, W) int64, id or -1.

    Uses ``armo._native.rasterize`` (pixel centres at integer coordinates); the NumPy
    :func:`rasterize_numpy` is its slow reference, for tests.
    """
    from armo import _native

    width, height = image_size_px
    return _native.rasterize(
        np.ascontiguousarray(vertices_in_camera_m, dtype=np.float64),
        np.ascontiguousarray(faces, dtype=np.int64),
        np.ascontiguousarray(object_ids, dtype=np.int64),
        float(matrix[0, 0]), float(matrix[1, 1]), float(matrix[0, 2]), float(matrix[1, 2]),
        int(width), int(height),
    )


def rasterize_numpy(
    vertices_in_camera_m: np.ndarray,
    faces: np.ndarray,
    object_ids: np.ndarray,
    matrix: np.ndarray,
    image_size_px: tuple[int, int],
    *,
    near_m: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A vectorised NumPy z-buffer with :func:`rasterize`'s contract (a slow reference).

    A pixel (centre at integer coordinates) is covered by a triangle when its centre lies
    inside the projected triangle; its depth is where the pixel's ray meets the triangle's
    plane. Triangles with a vertex nearer than ``near_m`` are skipped; both windings are drawn.
    """
    width, height = image_size_px
    depth = np.full((height, width), np.inf)
    triangle = np.full((height, width), -1, dtype=np.int64)
    objects = np.full((height, width), -1, dtype=np.int64)
    v = np.asarray(vertices_in_camera_m, float)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]  # (F, 3, 3)
    keep = np.all(tri[:, :, 2] > near_m, axis=1)
    fx, fy, cx, cy = matrix[0, 0], matrix[1, 1], matrix[0, 2], matrix[1, 2]
    uv = np.empty(tri.shape[:2] + (2,))
    with np.errstate(divide="ignore", invalid="ignore"):
        uv[..., 0] = fx * tri[..., 0] / tri[..., 2] + cx
        uv[..., 1] = fy * tri[..., 1] / tri[..., 2] + cy
    lo = np.ceil(np.nan_to_num(uv.min(axis=1), nan=1e9, posinf=1e9, neginf=-1e9)).astype(np.int64)
    hi = np.floor(np.nan_to_num(uv.max(axis=1), nan=-1e9, posinf=1e9, neginf=-1e9)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [width - 1, height - 1])
    keep &= np.all(hi >= lo, axis=1)
    ids = np.flatnonzero(keep)
    if ids.size == 0:
        return depth, triangle, objects
    nx = hi[ids, 0] - lo[ids, 0] + 1
    ny = hi[ids, 1] - lo[ids, 1] + 1
    counts = nx * ny
    owner = np.repeat(np.arange(ids.size), counts)
    offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    pu = lo[ids, 0][owner] + offset % nx[owner]
    pv = lo[ids, 1][owner] + offset // nx[owner]
    a, b, c = (uv[ids, i][owner] for i in range(3))

    def edge(p, q, x, y):
        return (q[:, 0] - p[:, 0]) * (y - p[:, 1]) - (q[:, 1] - p[:, 1]) * (x - p[:, 0])

    e0, e1, e2 = edge(b, c, pu, pv), edge(c, a, pu, pv), edge(a, b, pu, pv)
    inside = ((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))
    inside &= (e0 != 0) | (e1 != 0) | (e2 != 0)
    owner, pu, pv = owner[inside], pu[inside], pv[inside]
    t = tri[ids][owner]
    normal = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    ray = np.stack([(pu - cx) / fx, (pv - cy) / fy, np.ones(pu.shape)], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.einsum("ij,ij->i", normal, t[:, 0]) / np.einsum("ij,ij->i", normal, ray)
    ok = np.isfinite(z) & (z > 0)
    owner, pu, pv, z = owner[ok], pu[ok], pv[ok], z[ok]
    pixel = pv * width + pu
    order = np.lexsort((z, pixel))
    pixel, z, owner = pixel[order], z[order], owner[order]
    first = np.ones(pixel.size, dtype=bool)
    first[1:] = pixel[1:] != pixel[:-1]
    pixel, z, face = pixel[first], z[first], ids[owner[first]]
    depth.reshape(-1)[pixel] = z
    triangle.reshape(-1)[pixel] = face
    objects.reshape(-1)[pixel] = np.asarray(object_ids, dtype=np.int64)[face]
    return depth, triangle, objects


def dilate(mask: np.ndarray, radius_px: int = 1) -> np.ndarray:
    """(H, W) bool mask dilated by a (2r+1)² square."""
    if radius_px <= 0:
        return mask.copy()
    r = int(radius_px)
    padded = np.pad(mask, r)
    out = np.zeros_like(mask)
    h, w = mask.shape
    for dy in range(2 * r + 1):
        for dx in range(2 * r + 1):
            out |= padded[dy:dy + h, dx:dx + w]
    return out


def erode(mask: np.ndarray, radius_px: int = 1) -> np.ndarray:
    """(H, W) bool mask eroded by a (2r+1)² square."""
    return ~dilate(~mask, radius_px)


def _backproject(view: View, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
    k = view.matrix
    x = (u - k[0, 2]) / k[0, 0] * z
    y = (v - k[1, 2]) / k[1, 1] * z
    return view.to_world(np.stack([x, y, z], axis=-1))


def cloud_from_renders(
    rng: np.random.Generator,
    views: Sequence[View],
    renders: Sequence[tuple[np.ndarray, np.ndarray]],
    options: SynthOptions,
) -> tuple[np.ndarray, np.ndarray]:
    """One frame's merged point cloud.

    Args:
        views: the depth sensors.
        renders: per depth sensor, (depth (H, W) float64 metres, object_id (H, W) int64).

    Returns:
        points (P, 3) float64, metres, world frame; labels (P,) int8, the object each point
        came from (:data:`MOUSE`, :data:`SPHERE` or :data:`HEAD_POST`: stray points).
    """
    all_points, all_labels = [], []
    for view, (depth, objects) in zip(views, renders):
        mouse = objects == MOUSE
        if options.mask_jitter:
            change = int(rng.integers(-1, 2))
            mask = erode(mouse) if change < 0 else dilate(mouse) if change > 0 else mouse
        else:
            mask = mouse
        if options.stray_band_px > 0 and options.stray_probability > 0:
            band = dilate(mouse, options.stray_band_px) & ((objects == SPHERE) | (objects == HEAD_POST))
            mask = mask | (band & (rng.random(mouse.shape) < options.stray_probability))
        mask &= np.isfinite(depth)
        v, u = np.nonzero(mask)
        z = depth[v, u]
        z = z + rng.standard_normal(z.shape) * options.depth_noise_per_m * z**2
        all_points.append(_backproject(view, u.astype(float), v.astype(float), z))
        all_labels.append(objects[v, u].astype(np.int8))
    points = np.concatenate(all_points) if all_points else np.zeros((0, 3))
    labels = np.concatenate(all_labels) if all_labels else np.zeros(0, np.int8)

    if options.voxel_size_m is not None and len(points):
        keys = np.floor(points / options.voxel_size_m).astype(np.int64)
        _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
        counts = np.bincount(inverse)
        points = np.stack([np.bincount(inverse, points[:, d]) / counts for d in range(3)], axis=1)
        labels = labels[first]
    if len(points) > options.max_points_per_frame:
        keep = np.sort(rng.choice(len(points), options.max_points_per_frame, replace=False))
        points, labels = points[keep], labels[keep]
    return points, labels

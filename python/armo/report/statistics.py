"""How well a fit explains its data: reprojection errors, triangulation and cloud distances.

Each function takes arrays (and the cameras or the mesh) and returns arrays, so each can be
checked on its own against a direct computation:

- :func:`reprojection_errors_px`: ``‖Π_c(P^t_k) − y^t_kc‖`` for every detection with confidence
  > 0, where ``P`` are the mesh's keypoints and ``y`` the 2D inputs.
- :func:`triangulation_distances_m`: ``‖X^t_k − P^t_k‖`` between the keypoints triangulated from
  the 2D inputs alone (``CameraGroup.triangulate_with_errors``) and the mesh's keypoints: how far
  the fit departs from what the cameras say, independently of the fit's robust loss.
- :func:`cloud_to_mesh_distances_m`: for each cloud point the distance to the nearest point of the
  posed mesh surface (exact, through the core's BVH); the square root of the mean of their
  squares is the RMS distance whose square is the per-frame point-cloud term L_pc.
- :func:`evenly_spaced` picks the frames a report reads (bounded, so that an hour of video
  takes seconds), :func:`percentiles` and :func:`median_and_p90` summarise.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Optional, Sequence

import numpy as np

from armo import _native
from armo.errors import ShapeError

if TYPE_CHECKING:
    from armo.cameras import CameraGroup

__all__ = [
    "cloud_to_mesh_distances_m",
    "evenly_spaced",
    "median_and_p90",
    "percentiles",
    "reprojection_errors_px",
    "triangulation_distances_m",
    "valid_detections",
]


def evenly_spaced(positions: np.ndarray, max_count: int) -> np.ndarray:
    """At most ``max_count`` of ``positions`` (sorted), evenly spaced, first and last included."""
    positions = np.asarray(positions, dtype=np.int64)
    if max_count < 1:
        raise ValueError(f"max_count must be at least 1, got {max_count}")
    if len(positions) <= max_count:
        return positions
    picks = np.unique(np.round(np.linspace(0, len(positions) - 1, max_count)).astype(np.int64))
    return positions[picks]


def valid_detections(keypoints_2d: np.ndarray) -> np.ndarray:
    """(..., C, K) bool: detections with finite pixels and confidence > 0 (NaN counts as missing)."""
    keypoints_2d = np.asarray(keypoints_2d, dtype=np.float64)
    return np.isfinite(keypoints_2d[..., :2]).all(axis=-1) & (keypoints_2d[..., 2] > 0)


def _check_keypoints(keypoints_m: np.ndarray, keypoints_2d: np.ndarray, n_cameras: int) -> tuple[np.ndarray, np.ndarray]:
    keypoints_m = np.asarray(keypoints_m, dtype=np.float64)
    keypoints_2d = np.asarray(keypoints_2d, dtype=np.float64)
    t, k = keypoints_m.shape[:2] if keypoints_m.ndim == 3 else (-1, -1)
    if keypoints_m.ndim != 3 or keypoints_m.shape[2] != 3:
        raise ShapeError(f"keypoints_m must be (T, K, 3) metres, got shape {keypoints_m.shape}")
    if keypoints_2d.shape != (t, n_cameras, k, 3):
        raise ShapeError(f"keypoints_2d must be (T={t}, C={n_cameras}, K={k}, 3) x px, y px, confidence; got {keypoints_2d.shape}")
    return keypoints_m, keypoints_2d


def reprojection_errors_px(cameras: "CameraGroup", keypoints_m: np.ndarray, keypoints_2d: np.ndarray) -> np.ndarray:
    """Distance in each image between the projected mesh keypoint and its detection.

    Args:
        cameras: the C cameras.
        keypoints_m: (T, K, 3) float64, metres, world frame: the mesh's keypoints.
        keypoints_2d: (T, C, K, 3) x px, y px, confidence: the detections.

    Returns:
        (T, C, K) float64 pixels; NaN where the detection is missing (NaN pixel, confidence NaN
        or ≤ 0) or the keypoint lies behind the camera.
    """
    keypoints_m, keypoints_2d = _check_keypoints(keypoints_m, keypoints_2d, len(cameras))
    projected_px = np.moveaxis(cameras.project(keypoints_m), 0, 1)  # (C, T, K, 2) → (T, C, K, 2)
    errors_px = np.linalg.norm(projected_px - keypoints_2d[..., :2], axis=-1)
    return np.where(valid_detections(keypoints_2d), errors_px, np.nan)


def triangulation_distances_m(
    cameras: "CameraGroup",
    keypoints_2d: np.ndarray,
    keypoints_m: np.ndarray,
    *,
    threshold_px: float,
    n_threads: Optional[int] = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Distance between the keypoints triangulated from the detections and the mesh's.

    Args:
        cameras: the C cameras.
        keypoints_2d: (T, C, K, 3) x px, y px, confidence.
        keypoints_m: (T, K, 3) float64, metres, world frame: the mesh's keypoints.
        threshold_px: views reprojecting farther than this are outliers of the triangulation
            (use the fit's ``triangulation_threshold_px``, so the points are those it started from).

    Returns:
        ``(distances_m, triangulated_m)``: (T, K) float64 metres, NaN where fewer than two views
        agree; (T, K, 3) float64 metres, world frame, the triangulated points.
    """
    keypoints_m, keypoints_2d = _check_keypoints(keypoints_m, keypoints_2d, len(cameras))
    triangulated_m = cameras.triangulate_with_errors(keypoints_2d, threshold_px=threshold_px, n_threads=n_threads).points
    return np.linalg.norm(triangulated_m - keypoints_m, axis=-1), triangulated_m


def cloud_to_mesh_distances_m(
    clouds: Sequence[np.ndarray],
    vertices_m: np.ndarray,
    faces: np.ndarray,
    *,
    n_threads: Optional[int] = None,
) -> list[np.ndarray]:
    """Distance from every cloud point to the nearest point of the posed mesh's surface.

    Args:
        clouds: T' clouds, each (P_t, 3) float64, metres, world frame (P_t may be 0).
        vertices_m: (T', N, 3) float64, metres, world frame: the posed mesh of each cloud's frame.
        faces: (F, 3) int vertex indices.

    Returns:
        T' arrays (P_t,) float64, metres.
    """
    vertices_m = np.asarray(vertices_m, dtype=np.float64)
    if vertices_m.ndim != 3 or vertices_m.shape[2] != 3 or len(clouds) != vertices_m.shape[0]:
        raise ShapeError(f"{len(clouds)} clouds need (T'={len(clouds)}, N, 3) vertices, got shape {vertices_m.shape}")
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    out = []
    for cloud, vertices in zip(clouds, vertices_m):
        points = np.ascontiguousarray(cloud, dtype=np.float64).reshape(-1, 3)
        if len(points) == 0:
            out.append(np.zeros(0))
            continue
        distances_m, _, _ = _native.nearest_on_mesh(points, np.ascontiguousarray(vertices), faces, n_threads=n_threads)
        out.append(np.asarray(distances_m, dtype=np.float64))
    return out


def percentiles(samples: Sequence[np.ndarray], q: Sequence[float]) -> np.ndarray:
    """(len(samples), len(q)) percentiles ``q`` (0–100) of each sample, NaN ignored; NaN rows for
    samples with no finite value."""
    out = np.full((len(samples), len(q)), np.nan)
    for i, sample in enumerate(samples):
        finite = np.asarray(sample, dtype=np.float64)
        finite = finite[np.isfinite(finite)]
        if finite.size:
            out[i] = np.percentile(finite, q)
    return out


def median_and_p90(values: np.ndarray) -> tuple[float, float]:
    """Median and 90th percentile of the finite ``values`` (NaN, NaN when there are none)."""
    finite = np.asarray(values, dtype=np.float64).ravel()
    finite = finite[np.isfinite(finite)]
    if finite.size == 0:
        return float("nan"), float("nan")
    median, p90 = np.percentile(finite, [50, 90])
    return float(median), float(p90)

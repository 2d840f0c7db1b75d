"""The core's point-cloud steps (Rust, GIL released), with array checks.

Definitions and defaults are in ``crates/armo-core/src/point_cloud/mod.rs``: exact k-NN (ties
by smaller index); statistical outlier removal keeps a point when its mean distance to its k
nearest other points is ≤ mean + ``std_ratio`` · std (sample std) of those means over the cloud
and ≤ ``max_mean_distance_m``; the voxel grid averages the points per voxel and grows the voxel
until at most ``max_points`` remain. Results do not depend on ``n_threads``.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from armo import _native

__all__ = ["knn", "mean_neighbour_distances", "statistical_outlier_inliers", "crop_box", "voxel_downsample"]


def _points(points: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(points, dtype=np.float64)


def knn(points: np.ndarray, queries: np.ndarray, k: int, *, n_threads: Optional[int] = None) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest of ``points`` to each query.

    Args:
        points: (P, 3) float64, metres.
        queries: (Q, 3) float64, metres, same frame.
        k: neighbours per query (capped at P).

    Returns:
        indices (Q, k) int64 into ``points``, nearest first; distances (Q, k) float64, metres.
    """
    return _native.knn(_points(points), _points(queries), int(k), n_threads=n_threads)


def mean_neighbour_distances(points: np.ndarray, k: int, *, n_threads: Optional[int] = None) -> np.ndarray:
    """(P,) float64, metres: each point's mean distance to its ``k`` nearest other points."""
    return _native.mean_neighbour_distances(_points(points), int(k), n_threads=n_threads)


def statistical_outlier_inliers(
    points: np.ndarray,
    *,
    k: int = 20,
    std_ratio: Optional[float] = 2.0,
    max_mean_distance_m: Optional[float] = None,
    n_threads: Optional[int] = None,
) -> np.ndarray:
    """(P_kept,) int64 ascending indices of the points that pass statistical outlier removal.

    Args:
        points: (P, 3) float64, metres.
        k: neighbours per point (PCL's ``MeanK``, Open3D's ``nb_neighbors``).
        std_ratio: n of the relative threshold mean + n·std; None disables it.
        max_mean_distance_m: absolute threshold of the mean neighbour distance; None disables it.
    """
    return _native.statistical_outlier_inliers(
        _points(points), k=int(k), std_ratio=std_ratio, max_mean_distance_m=max_mean_distance_m, n_threads=n_threads
    )


def crop_box(points: np.ndarray, min_m: Sequence[float], max_m: Sequence[float]) -> np.ndarray:
    """(P_kept,) int64 ascending indices of the points in the closed box [min_m, max_m] (3 each, metres)."""
    return _native.crop_box(_points(points), [float(v) for v in min_m], [float(v) for v in max_m])


def voxel_downsample(
    points: np.ndarray, voxel_m: float, *, max_points: Optional[int] = None, n_threads: Optional[int] = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """Voxel-grid centroids.

    Returns:
        centroids (M, 3) float64, metres; counts (M,) int64 points per voxel; the voxel edge
        used, metres (grown above ``voxel_m`` when needed so that M ≤ ``max_points``).
    """
    return _native.voxel_downsample(_points(points), float(voxel_m), max_points=max_points, n_threads=n_threads)

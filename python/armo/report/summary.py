"""The report's numbers as one JSON-ready dictionary: :func:`summary_numbers`.

Lengths in millimetres (``_mm``), pixels (``_px``), seconds (``_s``); NaN where a number could
not be computed (``json_ready`` turns it into null).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from armo.report.statistics import median_and_p90

if TYPE_CHECKING:
    from armo.report.collect import ReportData

__all__ = ["json_ready", "summary_numbers"]

MM_PER_M = 1e3


def _median_p90(values: np.ndarray, scale: float = 1.0) -> dict[str, float]:
    values = np.asarray(values, dtype=np.float64)
    median, p90 = median_and_p90(values)
    return {"median": median * scale, "p90": p90 * scale, "n": int(np.isfinite(values).sum())}


def _per_name(values: np.ndarray, names: Sequence[str], axis: int, scale: float = 1.0) -> dict[str, dict[str, float]]:
    moved = np.moveaxis(np.asarray(values, dtype=np.float64), axis, 0).reshape(len(names), -1)
    return {name: _median_p90(row, scale) for name, row in zip(names, moved)}


def summary_numbers(data: "ReportData") -> dict[str, Any]:
    """Frames, cameras, keypoints, shape, timings, error percentiles, PCA and warning counts."""
    results = data.results
    frames = results.frame_indices[data.finished]
    fps = results.fps
    lower, upper = results.model.bone_scale_bounds
    numbers: dict[str, Any] = {
        "frames": {
            "fitted": results.n_frames,
            "finished": int(len(data.finished)),
            "first_frame": int(frames.min()),
            "last_frame": int(frames.max()),
            "fps": fps,
            # The recording time the fitted frames span (frame numbers may have gaps).
            "duration_s": float((results.frame_indices.max() - results.frame_indices.min() + 1) / fps) if fps else None,
        },
        "cameras": list(results.cameras.names),
        "keypoints": list(results.keypoint_names),
        "shape": {
            "scale": float(results.scale),
            "bone_scales": {
                group: {
                    "joints": list(joints),
                    "value": float(results.bone_scales[results.model.joint_index(joints[0])]),
                    "min": float(lower[results.model.joint_index(joints[0])]),
                    "max": float(upper[results.model.joint_index(joints[0])]),
                }
                for group, joints in results.model.bone_groups.items()
            },
        },
        "stage_seconds": data.stage_seconds,
        "keypoint_loss_px2_per_frame": _median_p90(data.frame_losses.get("keypoints", np.zeros(0))),
    }
    if data.keypoints is not None:
        errors = data.keypoints.reprojection_errors_px
        distances = data.keypoints.triangulation_distances_m
        numbers["reprojection_px"] = {
            "all": _median_p90(errors),
            "per_camera": _per_name(errors, results.cameras.names, 1),
            "per_keypoint": _per_name(errors, results.keypoint_names, 2),
        }
        numbers["triangulated_to_mesh_mm"] = {
            "all": _median_p90(distances, MM_PER_M),
            "per_keypoint": _per_name(distances, results.keypoint_names, 1, MM_PER_M),
        }
    fits = [f for f in (data.clouds, data.compare_clouds) if f is not None]
    if fits:
        numbers["cloud_to_mesh_mm"] = {}
        for fit in fits:
            pooled = np.concatenate(fit.distances_m) if fit.distances_m else np.zeros(0)
            entry = _median_p90(pooled, MM_PER_M)
            entry["rms"] = float(np.sqrt(np.mean(pooled**2)) * MM_PER_M) if pooled.size else float("nan")
            entry["frames"] = int(len(fit.frame_positions))
            numbers["cloud_to_mesh_mm"][fit.label] = entry
    if data.pca is not None:
        numbers["posture_pca"] = {
            "joints": list(data.pca.joint_names),
            "explained_variance_ratio": [float(v) for v in data.pca.explained_variance_ratio[:10]],
            "components_for_90_percent": data.pca.n_components_for(0.9),
            "components_for_95_percent": data.pca.n_components_for(0.95),
        }
    numbers["warnings"] = len(data.warnings)
    return numbers


def json_ready(value: Any) -> Any:
    """``value`` with NaN and infinities as None and NumPy scalars as Python numbers."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value

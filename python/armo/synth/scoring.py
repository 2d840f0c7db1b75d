"""Accuracy of a fit against a synthetic session's truth (for the demo, tests and benchmarks)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from armo.synth.detections import VISIBLE

if TYPE_CHECKING:
    from armo.fitting import FitResult
    from armo.synth.session import SyntheticSession

__all__ = ["score_fit"]

#: Frames posed at once when comparing vertices (bounds memory to a chunk of T×N×3).
FRAME_CHUNK = 100


def joint_errors_mm(session: "SyntheticSession", result: "FitResult") -> dict[str, float]:
    """Distances between fitted and true joints: non-tail joints and all, mean and median, mm."""
    error_mm = np.linalg.norm(result.joints - session.truth_joints, axis=-1) * 1e3  # (T, J)
    body = [j for j, name in enumerate(session.model.joint_names) if not name.startswith("tail")]
    return {
        "joint_error_non_tail_mean_mm": float(error_mm[:, body].mean()),
        "joint_error_non_tail_median_mm": float(np.median(error_mm[:, body])),
        "joint_error_all_mean_mm": float(error_mm.mean()),
        "joint_error_all_median_mm": float(np.median(error_mm)),
    }


def vertex_error_mean_mm(session: "SyntheticSession", result: "FitResult") -> float:
    """Mean distance between fitted and true vertices, posed a chunk of frames at a time, mm."""
    total, count = 0.0, 0
    for start in range(0, session.truth.n_frames, FRAME_CHUNK):
        frames = slice(start, min(session.truth.n_frames, start + FRAME_CHUNK))
        error = np.linalg.norm(result.vertices(frames) - session.truth_vertices(frames), axis=-1)
        total, count = total + float(error.sum()), count + error.size
    return total / count * 1e3


def keypoint_reprojection_errors_px(session: "SyntheticSession", result: "FitResult") -> dict[str, float]:
    """Medians over visible, correct detections: to the detection, and to the true keypoint's pixel."""
    fitted = np.moveaxis(session.cameras.project(result.keypoints), 0, 1)  # (T, C, K, 2)
    truth = np.moveaxis(session.cameras.project(session.truth_keypoints), 0, 1)
    visible = session.detection_kinds == VISIBLE
    return {
        "keypoint_error_to_detection_median_px": float(np.median(np.linalg.norm(fitted - session.keypoints[..., :2], axis=-1)[visible])),
        "keypoint_error_to_truth_median_px": float(np.median(np.linalg.norm(fitted - truth, axis=-1)[visible])),
    }


def cloud_to_mesh_rms_mm(session: "SyntheticSession", result: "FitResult") -> float:
    """RMS distance from every cloud point to the fitted mesh surface (exact), mm."""
    counts = np.array([len(p) for p in session.points], dtype=float)
    if counts.sum() == 0:
        return float("nan")
    return float(np.sqrt((result.frame_losses["point_cloud"] * counts).sum() / counts.sum()) * 1e3)


def score_fit(session: "SyntheticSession", result: "FitResult") -> dict[str, float]:
    """Every accuracy figure of ``result`` against ``session``'s truth (mm, px)."""
    return {
        **joint_errors_mm(session, result),
        "vertex_error_mean_mm": vertex_error_mean_mm(session, result),
        **keypoint_reprojection_errors_px(session, result),
        "cloud_to_mesh_rms_mm": cloud_to_mesh_rms_mm(session, result),
    }

"""Accuracy of a fit against a synthetic session's truth (for the demo, tests and benchmarks)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from armo.synth.detections import VISIBLE

if TYPE_CHECKING:
    from armo.fitting import FitResult
    from armo.synth.session import SyntheticSession

__all__ = ["bend_angles_deg", "body_joints", "joint_angle_errors_deg", "joint_angle_errors_per_frame_deg", "rotation_between_deg",
           "score_fit"]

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


def rotation_between_deg(rotvecs_a: np.ndarray, rotvecs_b: np.ndarray) -> np.ndarray:
    """(...,) degrees: the angle of the rotation that takes ``a`` to ``b`` (both (..., 3) axis-angle
    vectors, radians), ``2 acos |q_a · q_b|`` of their unit quaternions."""
    def quaternion(r: np.ndarray) -> np.ndarray:
        angle = np.linalg.norm(r, axis=-1, keepdims=True)
        # sin(θ/2)/θ → 1/2 as θ → 0 (np.sinc(x) = sin(πx)/(πx)).
        return np.concatenate([np.cos(angle / 2), r * 0.5 * np.sinc(angle / (2 * np.pi))], axis=-1)

    dot = np.abs(np.sum(quaternion(np.asarray(rotvecs_a, float)) * quaternion(np.asarray(rotvecs_b, float)), axis=-1))
    return np.degrees(2 * np.arccos(np.clip(dot, 0.0, 1.0)))


def bend_angles_deg(joints: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(T, J) degrees: at each joint with a parent and exactly one child, the angle between the
    bone into it and the bone out of it (0 when straight), from joint positions (T, J, 3); NaN at
    the other joints. A twist about either bone does not change it."""
    joints = np.asarray(joints, dtype=np.float64)
    parents = np.asarray(parents, dtype=np.int64)
    out = np.full(joints.shape[:2], np.nan)
    for j, parent in enumerate(parents):
        children = np.flatnonzero(parents == j)
        if parent < 0 or len(children) != 1:
            continue
        into, out_of = joints[:, j] - joints[:, parent], joints[:, children[0]] - joints[:, j]
        cos = np.sum(into * out_of, axis=-1) / (np.linalg.norm(into, axis=-1) * np.linalg.norm(out_of, axis=-1))
        out[:, j] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out


def body_joints(model) -> list[int]:
    """The joints off the tail but the root, in joint order: those whose angles the scores cover."""
    parents = np.asarray(model.parents)
    return [j for j, name in enumerate(model.joint_names) if not name.startswith("tail") and parents[j] >= 0]


def joint_angle_errors_per_frame_deg(
    session: "SyntheticSession", rotvecs: np.ndarray, joints: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, J) degrees each, every joint: the errors of :func:`joint_angle_errors_deg` per frame,
    ``(‖θ‖ error, local rotation error, bend error)``; the bend error is NaN at the joints
    without a bend (see :func:`bend_angles_deg`)."""
    parents = np.asarray(session.model.parents)
    truth = np.asarray(session.truth.rotvecs, dtype=np.float64)
    fitted = np.asarray(rotvecs, dtype=np.float64)
    angle = np.abs(np.degrees(np.linalg.norm(fitted, axis=-1) - np.linalg.norm(truth, axis=-1)))
    local = rotation_between_deg(fitted, truth)
    bend = np.abs(bend_angles_deg(joints, parents) - bend_angles_deg(session.truth_joints, parents))
    return angle, local, bend


def joint_angle_errors_deg(session: "SyntheticSession", rotvecs: np.ndarray, joints: np.ndarray) -> dict[str, float]:
    """Joint-angle errors of a fit (``rotvecs`` (T, J, 3) radians, ``joints`` (T, J, 3) metres)
    against the truth, over the joints off the tail but the root (:func:`body_joints`), degrees:

    - ``rotation_angle_error_*``: ``|‖θ_fit‖ − ‖θ_true‖|``, the rotation angle that
      :meth:`armo.Results.joint_angles_deg` gives and the report plots;
    - ``local_rotation_error_*``: the angle between the fitted and the true local rotation;
    - ``bend_error_*``: of :func:`bend_angles_deg`, at the joints with one child.
    """
    body = body_joints(session.model)
    angle, local, bend = (e[:, body] for e in joint_angle_errors_per_frame_deg(session, rotvecs, joints))
    bend = bend[np.isfinite(bend)]
    return {
        "rotation_angle_error_mean_deg": float(angle.mean()),
        "local_rotation_error_mean_deg": float(local.mean()),
        "local_rotation_error_median_deg": float(np.median(local)),
        "bend_error_mean_deg": float(bend.mean()),
        "bend_error_median_deg": float(np.median(bend)),
    }


def score_fit(session: "SyntheticSession", result: "FitResult") -> dict[str, float]:
    """Every accuracy figure of ``result`` against ``session``'s truth (mm, px, degrees)."""
    return {
        **joint_errors_mm(session, result),
        **joint_angle_errors_deg(session, result.params.rotvecs, result.joints),
        "vertex_error_mean_mm": vertex_error_mean_mm(session, result),
        **keypoint_reprojection_errors_px(session, result),
        "cloud_to_mesh_rms_mm": cloud_to_mesh_rms_mm(session, result),
    }

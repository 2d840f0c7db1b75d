"""Everything a report shows, computed once from the results: :func:`collect_report_data`.

Which frames each part reads (so that an hour of video takes seconds, not hours):

1. Only finished frames (``results.frames_done``); a partial store says so in a warning.
2. Keypoint statistics, the posture PCA, joint angles and the rotation-bound check use up to
   :data:`MAX_SERIES_FRAMES` evenly spaced finished frames (every frame of a session up to
   about 5.5 minutes at 60 fps).
3. Cloud-to-mesh distances pose the mesh, so they use at most ``max_frames`` evenly spaced
   finished frames (default :data:`DEFAULT_MAX_MESH_FRAMES`), every point of their clouds.
4. Per-frame losses (for the outlier warnings) are read for every finished frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np

from armo import _native
from armo.report.fit_warnings import (
    FitWarning,
    bone_scale_warnings,
    iteration_cap_warnings,
    keypoint_placement_warnings,
    loss_outlier_warnings,
    rotation_bound_warnings,
    stall_warnings,
    unfinished_warning,
)
from armo.report.inputs import (
    CloudsLike,
    ResultsLike,
    as_results,
    behaviour_labels,
    load_clouds,
    positions_of_frames,
)
from armo.report.pose_pca import PosePCA, fit_pose_pca, joints_in_root_frame, posture_joints
from armo.report.statistics import cloud_to_mesh_distances_m, evenly_spaced, reprojection_errors_px, triangulation_distances_m

if TYPE_CHECKING:
    from armo.results.results import Results

__all__ = [
    "CloudStatistics",
    "DEFAULT_MAX_MESH_FRAMES",
    "KeypointStatistics",
    "MAX_SERIES_FRAMES",
    "ReportData",
    "TERM_UNITS",
    "collect_report_data",
]

#: Frames read for keypoint statistics, the PCA and joint angles.
MAX_SERIES_FRAMES = 20_000
#: Frames whose mesh is posed for cloud-to-mesh distances, unless ``max_frames`` says otherwise.
DEFAULT_MAX_MESH_FRAMES = 200
#: Frames posed at once (bounds the memory of the cloud distances).
_MESH_CHUNK = 50
#: Units of the loss terms (per-frame and history columns), unweighted.
TERM_UNITS = {
    "keypoints": "px²", "point_cloud": "m²", "rotvec_bounds": "rad", "rest_pose": "rad",
    "temporal": "rad + m", "bone_scale_bounds": "1",
}

#: Called as ``progress(step, done, total)``.
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class KeypointStatistics:
    """Keypoint errors of the frames at ``frame_positions`` (T').

    Attributes:
        reprojection_errors_px: (T', C, K) float64 pixels, NaN where no detection.
        triangulation_distances_m: (T', K) float64 metres, NaN where triangulation failed.
    """

    frame_positions: np.ndarray
    reprojection_errors_px: np.ndarray
    triangulation_distances_m: np.ndarray


@dataclass(frozen=True)
class CloudStatistics:
    """Cloud-to-mesh distances of one fit.

    Attributes:
        label: which fit (for legends).
        frame_positions: (T',) positions in that fit's results.
        frame_numbers: (T',) recording frame numbers.
        distances_m: T' arrays (P_t,) float64, metres.
    """

    label: str
    frame_positions: np.ndarray
    frame_numbers: np.ndarray
    distances_m: tuple[np.ndarray, ...]


@dataclass(frozen=True)
class ReportData:
    """What the figures and the page are drawn from (see the module docs for the frames read).

    Attributes:
        results: the fit. store_path: its results store, when given as a path.
        label: the fit's legend label. finished: (T_f,) positions of finished frames.
        series_positions: (T_s,) positions of the frames of the keypoint statistics, PCA, angles.
        frame_losses: name → (T_f,) unweighted per-frame terms of the finished frames.
        keypoints: keypoint statistics (None without 2D inputs).
        clouds, compare_clouds: cloud distances of the fit and of ``compare`` (None when absent).
        pca: posture PCA (None with fewer than 2 frames).
        joint_angles_deg: (T_s, J) degrees, ‖θ_j‖.
        behaviour: (T,) str labels of the fitted frames ('' unlabelled), or None.
        warnings: findings, each naming frames. notes: what was skipped or sampled, and why.
        stage_seconds: stage timings of the fit (``Results.stage_seconds``; None when unknown).
    """

    results: "Results"
    store_path: Optional[Path]
    label: str
    finished: np.ndarray
    series_positions: np.ndarray
    frame_losses: dict[str, np.ndarray]
    keypoints: Optional[KeypointStatistics]
    clouds: Optional[CloudStatistics]
    compare_clouds: Optional[CloudStatistics]
    pca: Optional[PosePCA]
    joint_angles_deg: np.ndarray
    behaviour: Optional[np.ndarray]
    warnings: tuple[FitWarning, ...]
    notes: tuple[str, ...]
    stage_seconds: Optional[dict[str, float]]


def fit_label(results: "Results", fallback: str) -> str:
    """A legend label saying whether the fit used the point-cloud term (λ_pc), else ``fallback``."""
    weight = results.options.get("point_cloud_weight")
    if weight is None:
        return fallback
    return "without point-cloud term (λ_pc = 0)" if float(weight) == 0 else f"with point-cloud term (λ_pc = {float(weight):g})"


def _keypoint_statistics(results: "Results", positions: np.ndarray, n_threads: Optional[int]) -> KeypointStatistics:
    from armo.cameras import DEFAULT_THRESHOLD_PX

    keypoints_m = results.keypoints(positions)
    keypoints_2d = results.keypoints_2d(positions)
    threshold_px = float(results.options.get("triangulation_threshold_px", DEFAULT_THRESHOLD_PX))
    distances_m, _ = triangulation_distances_m(results.cameras, keypoints_2d, keypoints_m, threshold_px=threshold_px, n_threads=n_threads)
    return KeypointStatistics(positions, reprojection_errors_px(results.cameras, keypoints_m, keypoints_2d), distances_m)


def _cloud_statistics(
    results: "Results", label: str, positions: np.ndarray, clouds: Sequence[np.ndarray], n_threads: Optional[int], progress: Progress
) -> CloudStatistics:
    distances: list[np.ndarray] = []
    for start in range(0, len(positions), _MESH_CHUNK):
        chunk = positions[start : start + _MESH_CHUNK]
        vertices_m = results.vertices(chunk)
        distances += cloud_to_mesh_distances_m(clouds[start : start + len(chunk)], vertices_m, results.model.faces, n_threads=n_threads)
        progress(f"cloud distances ({label})", start + len(chunk), len(positions))
    return CloudStatistics(label, positions, results.frame_indices[positions], tuple(distances))


def _pose_pca(results: "Results", positions: np.ndarray, rotvecs: np.ndarray) -> PosePCA:
    """Posture PCA of the frames at ``positions``, whose θ are ``rotvecs`` (T', J, 3)."""
    joints = posture_joints(results.joint_names)
    root = int(np.flatnonzero(results.model.parents < 0)[0])
    postures_m = joints_in_root_frame(results.joints(positions), rotvecs[:, root], root)[:, joints]
    return fit_pose_pca(
        postures_m, joint_names=[results.joint_names[j] for j in joints], joint_indices=joints,
        parents=results.model.parents, frame_positions=positions,
    )


def _warnings(
    results: "Results", finished: np.ndarray, series: np.ndarray, rotvecs: np.ndarray, losses: Mapping[str, np.ndarray]
) -> tuple[list[FitWarning], list[str]]:
    """The fit's warnings (see :mod:`armo.report.fit_warnings`) and notes on checks not made."""
    frame_indices = results.frame_indices
    warnings = unfinished_warning(results.frames_done, frame_indices)
    notes = []
    options = results.options
    if {"shape_iterations", "pose_iterations", "batch_size", "batch_overlap"} <= set(options):
        # The batches of the fit, as the core cut them (stored_fit lays out the store the same way).
        raw = _native.pose_batches(results.n_frames, int(options["batch_size"]), int(options["batch_overlap"]))
        batches = [tuple(int(x) for x in b) for b in raw]
        warnings += iteration_cap_warnings(
            results.history, options, batches=batches, shape_frames=results.shape_frames, frame_indices=frame_indices
        )
        warnings += stall_warnings(results.history, batches=batches, shape_frames=results.shape_frames, frame_indices=frame_indices)
    else:
        notes.append("the fit options were not recorded with these results: iteration caps were not checked")
    shape_frames = frame_indices[np.asarray(results.shape_frames, dtype=np.int64)]
    warnings += bone_scale_warnings(results.model, results.bone_scales, shape_frame_numbers=shape_frames)
    warnings += keypoint_placement_warnings(results.model, shape_frame_numbers=shape_frames)
    warnings += rotation_bound_warnings(results.model, rotvecs, frame_indices[series])
    terms = {name: losses[name] for name in ("keypoints", "point_cloud") if name in losses}
    warnings += loss_outlier_warnings(terms, frame_indices[finished], TERM_UNITS)
    return warnings, notes


def collect_report_data(
    results: ResultsLike,
    *,
    compare: Optional[ResultsLike] = None,
    clouds: CloudsLike = None,
    behaviour: Optional[Sequence[Any]] = None,
    behaviour_names: Optional[Union[Sequence[str], Mapping[Any, str]]] = None,
    max_frames: int = DEFAULT_MAX_MESH_FRAMES,
    n_threads: Optional[int] = None,
    progress: Optional[Progress] = None,
) -> ReportData:
    """Computes every number of the report (arguments as :func:`armo.report.report`).

    Raises:
        ValueError: no finished frame, or ``max_frames`` < 1.
    """
    report_progress = progress or (lambda step, done, total: None)
    if max_frames < 1:
        raise ValueError(f"max_frames must be at least 1, got {max_frames}")
    results, store_path = as_results(results)
    labels = behaviour_labels(behaviour, behaviour_names, results.n_frames)
    finished = np.flatnonzero(results.frames_done)
    if finished.size == 0:
        raise ValueError(f"the results have no finished frame yet (0 of {results.n_frames}); let the fit run further")
    notes: list[str] = []
    series = evenly_spaced(finished, MAX_SERIES_FRAMES)
    if len(series) < len(finished):
        notes.append(f"keypoint statistics, PCA and joint angles use {len(series)} evenly spaced of the {len(finished)} finished frames")
    losses = results.frame_losses(finished)
    label = fit_label(results, "this fit")

    report_progress("keypoints", 0, 1)
    keypoints = None
    if results.has_keypoints_2d:
        keypoints = _keypoint_statistics(results, series, n_threads)
    else:
        notes.append("the results do not hold the 2D keypoint inputs: reprojection and triangulation figures are left out")
    report_progress("keypoints", 1, 1)

    mesh_positions = evenly_spaced(finished, max_frames)
    cloud_positions, cloud_list, cloud_note = load_clouds(clouds, results, mesh_positions)
    cloud_stats = compare_stats = None
    if len(cloud_positions) and not any(len(c) for c in cloud_list):
        cloud_note += ", all empty in the frames sampled"
        cloud_positions = cloud_positions[:0]
    if len(cloud_positions):
        notes.append(cloud_note)
        if len(cloud_positions) < len(finished):
            notes.append(f"cloud-to-mesh distances use {len(cloud_positions)} evenly spaced of the {len(finished)} finished frames")
        cloud_stats = _cloud_statistics(results, label, cloud_positions, cloud_list, n_threads, report_progress)
    else:
        notes.append(f"no point clouds ({cloud_note}): the cloud-to-mesh figure is left out")
    if compare is not None:
        other, _ = as_results(compare)
        if cloud_stats is None:
            notes.append("a comparison fit was given but there are no point clouds to compare it on")
        else:
            at = positions_of_frames(other.frame_indices, cloud_stats.frame_numbers)
            usable = at >= 0
            usable[usable] = other.frames_done[at[usable]]
            if not usable.any():
                notes.append("the comparison fit has none of the sampled frames finished: it is not shown")
            else:
                kept = [c for c, u in zip(cloud_list, usable) if u]
                other_label = fit_label(other, "comparison fit")
                if other_label == label:  # two fits with the same λ_pc differ elsewhere
                    other_label += " (comparison)"
                compare_stats = _cloud_statistics(other, other_label, at[usable], kept, n_threads, report_progress)
                if not usable.all():
                    notes.append(f"the comparison fit lacks {(~usable).sum()} of the sampled frames")

    report_progress("posture", 0, 1)
    # Read once: a strided sample of a store is one HDF5 read per frame.
    rotvecs = results.rotvecs(series)
    pca = None
    try:
        pca = _pose_pca(results, series, rotvecs)
    except ValueError as error:
        notes.append(f"no posture PCA: {error}")
    angles = np.degrees(np.linalg.norm(rotvecs, axis=-1))  # Results.joint_angles_deg, without a second read
    report_progress("posture", 1, 1)

    warnings, warning_notes = _warnings(results, finished, series, rotvecs, losses)
    return ReportData(
        results=results, store_path=store_path, label=label, finished=finished, series_positions=series,
        frame_losses=losses, keypoints=keypoints, clouds=cloud_stats, compare_clouds=compare_stats, pca=pca,
        joint_angles_deg=angles, behaviour=labels,
        warnings=tuple(warnings), notes=tuple(notes + warning_notes),
        stage_seconds=dict(results.stage_seconds) or None,
    )

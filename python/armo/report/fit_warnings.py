"""What in a fit deserves a second look: :class:`FitWarning` and the checks that raise them.

Each check is a function of arrays and names the recording frames it concerns:

- :func:`iteration_cap_warnings`: phases whose history reached the iteration cap of the options
  (``shape_iterations`` / ``pose_iterations``): they stopped at the cap, not because the loss
  settled (``relative_tolerance`` over ``early_stop_window``), so their frames may be under-fitted.
  Pose phase 1 (γ and the root rotations) is only phase 2's warm start, and phase 2 moves the
  same variables and more: its cap is reported only for batches whose phase 2 did not settle
  either (measured: letting phase 1 settle moved no result; bench/RESULTS.md).
- :func:`bone_scale_warnings`: bone-scale groups whose fitted α sits at or beyond the model's
  bounds: the data pull the skeleton towards proportions the model forbids (wrong keypoint map,
  calibration scale, or another animal size).
- :func:`rotation_bound_warnings`: free rotation components at their bounds in many frames.
- :func:`keypoint_placement_warnings`: keypoints the shape stage placed more than
  :data:`PLACEMENT_WARNING_M` from their definitions (a body part mapped onto the wrong keypoint).
- :func:`loss_outlier_warnings`: frames whose per-frame loss is a robust outlier,
  ``loss > median + 5 · 1.4826 · MAD`` (MAD scaled to a standard deviation for normal data),
  e.g. swapped or missing detections, or a cloud that is not the mouse.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

if TYPE_CHECKING:
    from armo.body_model import BodyModel
    from armo.fitting import LossHistory

__all__ = [
    "BONE_SCALE_TOLERANCE",
    "FitWarning",
    "PLACEMENT_WARNING_M",
    "ROTATION_BOUND_MIN_FRACTION",
    "ROTATION_BOUND_MIN_FRAMES",
    "ROTATION_TOLERANCE_RAD",
    "bone_scale_warnings",
    "describe_frames",
    "iteration_cap_warnings",
    "keypoint_placement_warnings",
    "loss_outlier_warnings",
    "rotation_bound_warnings",
    "stall_warnings",
    "unfinished_warning",
]

#: A bone scale within this of a bound counts as at the bound (Adam's step is 0.005 by default).
BONE_SCALE_TOLERANCE = 0.005
#: A rotation component within this of a bound counts as at the bound (about 0.6°).
ROTATION_TOLERANCE_RAD = 0.01
#: A rotation component is reported when it is at a bound in at least this share of frames,
#: and in at least :data:`ROTATION_BOUND_MIN_FRAMES` frames (one frame of a short test is not "many").
ROTATION_BOUND_MIN_FRACTION = 0.05
ROTATION_BOUND_MIN_FRAMES = 3
#: Robust standard deviations above the median that make a frame's loss an outlier.
OUTLIER_MADS = 5.0
_MAD_TO_SD = 1.4826
_AXES = "xyz"


@dataclass(frozen=True)
class FitWarning:
    """One finding about a fit.

    Attributes:
        kind: "iteration_cap", "bone_scale_bound", "rotation_bound", "keypoint_placement",
            "keypoint_loss", "point_cloud_loss", "stall" or "unfinished".
        message: what was found and what it may mean.
        frames: (n,) int64 recording frame numbers it concerns.
    """

    kind: str
    message: str
    frames: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: kind, message, frames (a list of frame numbers)."""
        return {"kind": self.kind, "message": self.message, "frames": [int(f) for f in self.frames]}


def describe_frames(frames: np.ndarray, limit: int = 8) -> str:
    """Frame numbers as runs, ``"0–299, 600, 900–1199"``, the first ``limit`` runs and a count."""
    frames = np.unique(np.asarray(frames, dtype=np.int64))
    if frames.size == 0:
        return "none"
    breaks = np.flatnonzero(np.diff(frames) != 1) + 1
    runs = [f"{run[0]}" if len(run) == 1 else f"{run[0]}–{run[-1]}" for run in np.split(frames, breaks)]
    text = ", ".join(runs[:limit])
    if len(runs) > limit:
        text += f" and {len(runs) - limit} more runs"
    return f"{text} ({frames.size} frames)"


def iteration_cap_warnings(
    history: Sequence["LossHistory"],
    options: Mapping[str, Any],
    *,
    batches: Sequence[tuple[int, int, int, int]],
    shape_frames: Sequence[int],
    frame_indices: np.ndarray,
) -> list[FitWarning]:
    """One warning per stage and phase in which some batch (or round) ran to its iteration cap
    without settling; pose phase 1 only in batches whose phase 2 did not converge either.

    Args:
        history: the fit's loss histories.
        options: the fit options (``shape_iterations``, ``pose_iterations``).
        batches: the pose batches (core start, core end, extended start, extended end), positions.
        shape_frames: positions of the shape stage's frames.
        frame_indices: (T,) recording frame number of each position.
    """
    from armo.convergence import convergence_of

    warnings = []
    caps = {"shape": tuple(int(x) for x in options["shape_iterations"]), "pose": tuple(int(x) for x in options["pose_iterations"])}
    if {"early_stop_window", "relative_tolerance", "nearest_refresh_every"} <= set(options):
        converged = {(c.stage, c.batch, c.phase) for c in convergence_of(history, options) if c.converged}
    else:  # options recorded without the stopping test: below the cap and no stall
        converged = {(h.stage, h.batch, h.phase) for h in history
                     if len(h.total) < caps[h.stage][h.phase - 1] and not _stalled(h)}
    for stage in ("shape", "pose"):
        for phase in (1, 2):
            cap = caps[stage][phase - 1]
            phases = [h for h in history if h.stage == stage and h.phase == phase]
            # Pose phase 1 moves a subset of phase 2's variables: where phase 2 converged, phase 1
            # was a warm start that phase 2 moved on from.
            capped = [h for h in phases if len(h.total) >= cap and (stage, h.batch, phase) not in converged
                      and not (stage == "pose" and phase == 1 and ("pose", h.batch, 2) in converged)]
            if not capped:
                continue
            setting = f"{stage}_iterations[{phase - 1}]"
            if stage == "shape":
                frames = frame_indices[np.asarray(shape_frames, dtype=np.int64)]
                what = f"{len(capped)} of {len(phases)} round(s)"
            else:
                positions = [np.arange(batches[h.batch][0], batches[h.batch][1]) for h in capped if h.batch < len(batches)]
                frames = frame_indices[np.concatenate(positions)] if positions else np.zeros(0, dtype=np.int64)
                what = f"{len(capped)} of {len(phases)} batch(es)"
            warnings.append(FitWarning(
                "iteration_cap",
                f"{stage} stage, phase {phase}: {what} ran to the iteration cap of {cap} ({setting}) before the loss "
                f"settled; raise {setting} or check these frames for under-fitting",
                np.asarray(frames, dtype=np.int64),
            ))
    return warnings


def _stalled(h: "LossHistory") -> bool:
    """Whether LM's verdict found a stall at the end of this phase (False for Adam and where unknown)."""
    stalled = getattr(h, "stalled_frames", None)
    return stalled is not None and len(stalled) > 0 and np.nan_to_num(stalled[-1]) > 0


def stall_warnings(
    history: Sequence["LossHistory"],
    *,
    batches: Sequence[tuple[int, int, int, int]],
    shape_frames: Sequence[int],
    frame_indices: np.ndarray,
) -> list[FitWarning]:
    """One warning per stage and phase in which Levenberg–Marquardt stalled in some frames: it
    stopped before its cap, yet one line search from its result lowered the loss by more than
    its stopping tolerance (``LossHistory.stalled_frames``). The frames named are the stalled
    ones where the history knows them (``stalled_positions``), else all of their batch's (or
    the shape stage's).

    Args:
        history: the fit's loss histories.
        batches: the pose batches (core start, core end, extended start, extended end), positions.
        shape_frames: positions of the shape stage's frames.
        frame_indices: (T,) recording frame number of each position.
    """
    warnings = []
    shape_positions = np.asarray(shape_frames, dtype=np.int64)
    for stage in ("shape", "pose"):
        for phase in (1, 2):
            phases = [h for h in history if h.stage == stage and h.phase == phase]
            stalled = [h for h in phases if _stalled(h)]
            if not stalled:
                continue
            named, n_frames = [], 0
            for h in stalled:
                if stage == "shape":
                    among = shape_positions
                elif h.batch < len(batches):
                    among = np.arange(batches[h.batch][2], batches[h.batch][3])
                else:
                    continue
                n_frames += len(among)
                known = h.stalled_positions is not None and len(h.stalled_positions)
                named.append(among[h.stalled_positions[h.stalled_positions < len(among)]] if known else among)
            positions = np.unique(np.concatenate(named)) if named else np.zeros(0, dtype=np.int64)
            n_stalled = int(sum(np.nan_to_num(h.stalled_frames[-1]) for h in stalled))
            warnings.append(FitWarning(
                "stall",
                f"{stage} stage, phase {phase}: Levenberg–Marquardt stopped short of an optimum in {n_stalled} of "
                f"{n_frames} frames ({len(stalled)} of {len(phases)} batch(es) or round(s)): its damped steps shrank to nothing "
                f"(at a kink of the rest-pose or temporal term, or at a bound, or where the robust weights change fast) while a "
                f"line search from its result still lowered the loss by more than its stopping tolerance; those frames may be "
                f"under-fitted",
                frame_indices[positions],
            ))
    return warnings


def bone_scale_warnings(model: "BodyModel", bone_scales: np.ndarray, *, shape_frame_numbers: np.ndarray) -> list[FitWarning]:
    """One warning per bone-scale group whose α is within :data:`BONE_SCALE_TOLERANCE` of a bound
    or beyond it; the frames named are the shape stage's, which determined α."""
    lower, upper = model.bone_scale_bounds
    warnings = []
    for group, joints in model.bone_groups.items():
        j = model.joint_index(joints[0])
        alpha = float(bone_scales[j])
        if alpha <= lower[j] + BONE_SCALE_TOLERANCE:
            side, bound = "lower", lower[j]
        elif alpha >= upper[j] - BONE_SCALE_TOLERANCE:
            side, bound = "upper", upper[j]
        else:
            continue
        warnings.append(FitWarning(
            "bone_scale_bound",
            f"bone scale of group {group!r} ({', '.join(joints)}) is {alpha:.3f}, at its {side} bound {bound:.3f}: "
            "check the keypoint map and the calibration's length unit",
            np.asarray(shape_frame_numbers, dtype=np.int64),
        ))
    return warnings


#: A keypoint placed further than this from its definition (metres, model scale) is more likely
#: a body part mapped onto the wrong keypoint than a lab's own convention: on the real DANNCE
#: labels, surface points mapped onto joints inside the body were placed 3–27 mm away.
PLACEMENT_WARNING_M = 0.03


def keypoint_placement_warnings(model: "BodyModel", *, shape_frame_numbers: np.ndarray) -> list[FitWarning]:
    """One warning per keypoint of ``model`` whose offset from its definition is over
    :data:`PLACEMENT_WARNING_M`; the frames named are the shape stage's, which placed it."""
    distances = np.linalg.norm(model.keypoint_offsets_m, axis=1)
    return [
        FitWarning(
            "keypoint_placement",
            f"keypoint {name!r} was placed {1000 * d:.1f} mm from its definition (carried by {carrier!r}): "
            "check that the keypoint map puts it on the right body part",
            np.asarray(shape_frame_numbers, dtype=np.int64),
        )
        for name, carrier, d in zip(model.keypoint_names, model.keypoint_carriers, distances)
        if d > PLACEMENT_WARNING_M
    ]


def rotation_bound_warnings(model: "BodyModel", rotvecs: np.ndarray, frame_numbers: np.ndarray) -> list[FitWarning]:
    """One warning per free rotation component within :data:`ROTATION_TOLERANCE_RAD` of (or
    beyond) a bound in at least :data:`ROTATION_BOUND_MIN_FRACTION` of the frames (and at least
    :data:`ROTATION_BOUND_MIN_FRAMES` frames).

    Args:
        rotvecs: (T', J, 3) radians, the fitted θ of the frames checked.
        frame_numbers: (T',) their recording frame numbers.
    """
    rotvecs = np.asarray(rotvecs, dtype=np.float64)
    frame_numbers = np.asarray(frame_numbers, dtype=np.int64)
    lower, upper = model.rotvec_bounds
    # Frozen components read 0 and may have zero-width bounds; bounds at ±π bound nothing.
    free = model.dof_masks
    low_active = free & (lower > -np.pi + ROTATION_TOLERANCE_RAD)
    high_active = free & (upper < np.pi - ROTATION_TOLERANCE_RAD)
    at_low = low_active[None] & (rotvecs <= lower[None] + ROTATION_TOLERANCE_RAD)
    at_high = high_active[None] & (rotvecs >= upper[None] - ROTATION_TOLERANCE_RAD)
    warnings = []
    for j, name in enumerate(model.joint_names):
        for axis in range(3):
            for side, hits, bound in (("lower", at_low[:, j, axis], lower[j, axis]), ("upper", at_high[:, j, axis], upper[j, axis])):
                share = hits.mean() if len(hits) else 0.0
                if share < ROTATION_BOUND_MIN_FRACTION or hits.sum() < ROTATION_BOUND_MIN_FRAMES:
                    continue
                warnings.append(FitWarning(
                    "rotation_bound",
                    f"joint {name!r} rotation component {_AXES[axis]} is at its {side} bound "
                    f"({np.degrees(bound):.1f}°) in {100 * share:.0f}% of the frames checked: the data pull it "
                    "beyond the model's range (a keypoint mislabelled, or bounds too tight for this animal)",
                    frame_numbers[hits],
                ))
    return warnings


def loss_outlier_warnings(losses: Mapping[str, np.ndarray], frame_numbers: np.ndarray, units: Mapping[str, str]) -> list[FitWarning]:
    """One warning per term of ``losses`` (name → (T',) per-frame values) with robust outliers.

    ``units`` names each term's unit for the message. Terms that are 0 in every frame (no clouds)
    and NaN frames are skipped.
    """
    warnings = []
    frame_numbers = np.asarray(frame_numbers, dtype=np.int64)
    for name, values in losses.items():
        values = np.asarray(values, dtype=np.float64)
        finite = np.isfinite(values)
        if finite.sum() < 3 or not np.any(values[finite] != 0):
            continue
        median = float(np.median(values[finite]))
        spread = _MAD_TO_SD * float(np.median(np.abs(values[finite] - median)))
        # A spread of 0 (most frames identical) must not make every other frame an outlier.
        threshold = median + OUTLIER_MADS * max(spread, 1e-9 * abs(median), np.finfo(float).tiny)
        outliers = finite & (values > threshold)
        if not outliers.any():
            continue
        unit = units.get(name, "")
        warnings.append(FitWarning(
            "keypoint_loss" if name == "keypoints" else f"{name}_loss",
            f"{outliers.sum()} frame(s) with a {name.replace('_', ' ')} loss above {threshold:.4g} {unit} "
            f"(median {median:.4g} {unit} + {OUTLIER_MADS:g} robust SD); worst {values[outliers].max():.4g} {unit}: "
            "look for swapped or missing detections or a cloud that is not the mouse",
            frame_numbers[outliers],
        ))
    return warnings


def unfinished_warning(frames_done: np.ndarray, frame_indices: np.ndarray) -> list[FitWarning]:
    """A warning naming the frames of a partial store that are not final yet (none if all are)."""
    frames_done = np.asarray(frames_done, dtype=bool)
    if frames_done.all():
        return []
    return [FitWarning(
        "unfinished",
        f"{(~frames_done).sum()} of {len(frames_done)} frames are not finished (a partial store): the report uses "
        "the finished frames only",
        np.asarray(frame_indices, dtype=np.int64)[~frames_done],
    )]

"""How each phase of a fit ended, and warnings when it did not settle: :class:`PhaseConvergence`.

A phase stops early when its loss fell by less than ``relative_tolerance`` (relative) over the
last ``early_stop_window`` iterations, checked on the iterations that refresh the cloud's
nearest triangles (every ``nearest_refresh_every``), as the core's ``fit::phase`` checks it;
otherwise it runs to its cap (``shape_iterations`` / ``pose_iterations``). With
``solver = "lm"`` (the pose stage) or ``shape_solver = "lm"`` (the shape stage) a stage's phases
stop by the Levenberg–Marquardt solver's own tests, and one has converged when it stopped
before its cap and the solver's verdict there found no stall: LM stops both at an optimum and
where its damped steps shrink to nothing at a kink of the rest-pose or temporal term or at a
bound, so at its stop one line search along the kink-aware projected gradient tries to lower L
(``LossHistory.descent_left``); where it lowers L by more than LM's stopping tolerance, the
frames stalled (``LossHistory.stalled_frames``). The verdict is one-sided: a stall it reports
is proven (a lower L was found), an optimum only not disproven.
A phase at its cap has not settled: its frames may be under-fitted, and :func:`armo.fit` and
:meth:`armo.Session.fit` say so with a :class:`~armo.errors.FitConvergenceWarning`, as they do
for bone scales at their bounds and rotations at their bounds in many frames (the checks of
:mod:`armo.report.fit_warnings`). Pose phase 1 (γ and the root rotations) is the exception: it
is phase 2's warm start over a subset of its variables, so where phase 2 converged its cap is
recorded here (``converged=False``) but not warned about.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping, Optional, Sequence

import numpy as np

if TYPE_CHECKING:
    from armo.body_model import BodyModel
    from armo.fitting import LossHistory

__all__ = ["PhaseConvergence", "convergence_of", "warn_about_fit"]


@dataclass(frozen=True)
class PhaseConvergence:
    """How one phase of one stage (and batch) ended.

    Attributes:
        stage: "shape" or "pose". batch: the pose batch (the round for the shape stage). phase: 1 or 2.
        iterations: iterations run. cap: the most it could run.
        converged: it stopped because the loss settled (False: it ran to the cap, or
            Levenberg–Marquardt stalled in some of its frames).
        relative_change: the loss's fall over the last ``early_stop_window`` iterations,
            relative to the loss then (NaN when the phase ran fewer iterations than that).
        gradient_norm: the projected gradient norm of the loss at the last iteration (NaN when
            unknown: results stores written before it was recorded).
        stalled_frames: frames in which Levenberg–Marquardt stopped short of an optimum before
            its cap (0 for Adam and where unknown).
        descent_left: the decrease of L that the solver's verdict found from the result (its
            mean over frames solved apart); NaN for Adam and where unknown.
    """

    stage: str
    batch: int
    phase: int
    iterations: int
    cap: int
    converged: bool
    relative_change: float
    gradient_norm: float = float("nan")
    stalled_frames: int = 0
    descent_left: float = float("nan")


def convergence_of(history: Sequence["LossHistory"], options: Mapping[str, Any]) -> tuple[PhaseConvergence, ...]:
    """:class:`PhaseConvergence` of every phase in ``history`` (``options``: the fit options as a
    mapping, e.g. ``dataclasses.asdict(FitOptions(...))`` or ``Results.options``; without a
    ``solver`` or ``shape_solver`` they are "adam")."""
    lm = {"pose": options.get("solver", "adam") == "lm", "shape": options.get("shape_solver", "adam") == "lm"}
    window = int(options["early_stop_window"])
    tolerance = float(options["relative_tolerance"])
    refresh_every = max(1, int(options["nearest_refresh_every"]))
    caps = {"shape": options["shape_iterations"], "pose": options["pose_iterations"]}
    out = []
    for h in history:
        total = np.asarray(h.total, dtype=np.float64)
        cap = int(caps[h.stage][h.phase - 1])
        n = len(total)
        change = float("nan")
        settled = False
        if n > window:
            then, now = total[n - 1 - window], total[n - 1]
            change = float((then - now) / abs(then)) if then != 0 else float("nan")
            settled = (n - 1) % refresh_every == 0 and then - now <= tolerance * abs(then)
        if lm[h.stage]:
            settled = False  # LM's stopping tests are its own: only stopping before the cap says it converged
        gradient_norm = _last(getattr(h, "gradient_norm", None))
        stalled = _last(getattr(h, "stalled_frames", None))
        stalled_frames = int(stalled) if np.isfinite(stalled) else 0
        converged = (n < cap or settled) and stalled_frames == 0
        out.append(PhaseConvergence(h.stage, int(h.batch), int(h.phase), n, cap, converged, change, gradient_norm,
                                    stalled_frames, _last(getattr(h, "descent_left", None))))
    return tuple(out)


def _last(values: Optional[np.ndarray]) -> float:
    """The last value of a per-iteration column (NaN when there is none)."""
    return float(values[-1]) if values is not None and len(values) else float("nan")


def warn_about_fit(
    model: "BodyModel",
    history: Sequence["LossHistory"],
    options: Mapping[str, Any],
    *,
    bone_scales: np.ndarray,
    rotvecs: np.ndarray,
    batches: Sequence[tuple[int, int, int, int]],
    shape_frames: Sequence[int],
    frame_indices: np.ndarray,
    rotvec_positions: Optional[np.ndarray] = None,
    stacklevel: int = 3,
) -> list:
    """Warns (:class:`~armo.errors.FitConvergenceWarning`) about phases that stopped at their
    iteration cap without settling, bone scales at their bounds, rotations at their bounds
    in many frames and keypoints placed far from their definitions; returns the :class:`~armo.report.fit_warnings.FitWarning` list.

    ``rotvecs`` are of the frames at ``rotvec_positions`` (default: every frame), e.g. a sample
    of a long session; ``frame_indices`` gives every position's recording frame number.
    """
    from armo.errors import FitConvergenceWarning
    from armo.report.fit_warnings import (
        bone_scale_warnings,
        describe_frames,
        iteration_cap_warnings,
        keypoint_placement_warnings,
        rotation_bound_warnings,
        stall_warnings,
    )

    found = iteration_cap_warnings(history, options, batches=batches, shape_frames=shape_frames, frame_indices=frame_indices)
    found += stall_warnings(history, batches=batches, shape_frames=shape_frames, frame_indices=frame_indices)
    frame_indices = np.asarray(frame_indices, dtype=np.int64)
    shape_frame_numbers = frame_indices[np.asarray(shape_frames, dtype=np.int64)]
    found += bone_scale_warnings(model, np.asarray(bone_scales), shape_frame_numbers=shape_frame_numbers)
    found += keypoint_placement_warnings(model, shape_frame_numbers=shape_frame_numbers)
    positions = np.arange(len(frame_indices)) if rotvec_positions is None else np.asarray(rotvec_positions, dtype=np.int64)
    found += rotation_bound_warnings(model, np.asarray(rotvecs), frame_indices[positions])
    for finding in found:
        warnings.warn(FitConvergenceWarning(f"{finding.message} (frames {describe_frames(finding.frames)})"), stacklevel=stacklevel)
    return found

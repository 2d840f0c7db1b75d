"""Fitting the body model to a session: ``armo.fit``, ``armo.FitOptions``, ``armo.Objective``.

The procedure (Rust core, ``crates/armo-core/src/fit``):

1. Initialisation from the data: keypoints triangulated per frame, the model's rest keypoints
   aligned to them (scale, rotation, translation).
2. Shape: on a random, non-contiguous subset of ``shape_frames`` frames, with λ_time = 0; phase 1
   moves σ, γ and the root rotations, phase 2 everything but σ.
3. Pose: shape fixed, batches of ``batch_size`` contiguous frames in parallel; phase 1 moves γ
   and the root rotations, phase 2 all rotations and γ. Batches overlap by ``batch_overlap``
   frames on each side and are cross-faded, so no seam shows.

The objective (docs/ARCHITECTURE.md, "The objective")::

    L = (1/T) Σ_t ( λ_kp L_kp + λ_pc L_pc + λ_θ1 L_θ1 + λ_θ2 L_θ2 ) + λ_time L_time + λ_α L_α
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Callable, Optional, Sequence

import numpy as np

from armo import _native
from armo.body_model import BodyModel
from armo.errors import InvalidValueError, ShapeError, UnitWarning
from armo.params import Params

if TYPE_CHECKING:
    from armo.cameras import CameraGroup
    from armo.convergence import PhaseConvergence

__all__ = ["FitOptions", "FitResult", "LossHistory", "Objective", "ObjectiveValue", "fit", "FRAME_TERMS"]

#: Names of the per-frame terms, in the order of ``frame_losses`` columns.
FRAME_TERMS = ("keypoints", "point_cloud", "rotvec_bounds", "rest_pose")

#: The optimisers of :attr:`FitOptions.solver`.
SOLVERS = ("adam", "lm")

_WEIGHT_FIELDS = (
    "keypoint_weight",
    "point_cloud_weight",
    "temporal_weight",
    "bone_scale_bounds_weight",
    "rotvec_bounds_weight",
    "rest_pose_weight",
    "geman_mcclure_scale_px",
    "keypoint_offset_weight",
    "bone_scale_prior_weight",
)


@dataclass(frozen=True, kw_only=True)
class FitOptions:
    """Every setting of :func:`fit`; the defaults work on ``armo.synth`` sessions.

    Weights (λ of the objective):
        keypoint_weight: λ_kp, per px² of robust reprojection error (summed over cameras and
            keypoints, confidence weighted).
        point_cloud_weight: λ_pc, per m² of mean squared cloud-to-mesh distance; 1e7 makes 1 mm
            RMS distance cost 10, as much as a 1 px error on 10 keypoint detections.
        temporal_weight: λ_time, per radian (all joints together) or metre of frame-to-frame
            change; ignored in the shape stage.
        bone_scale_bounds_weight, rotvec_bounds_weight: λ_α, λ_θ1: steep penalties outside the
            model's bounds (per unit outside).
        rest_pose_weight: λ_θ2, a gentle L1 pull of every rotation towards the rest pose,
            per radian; it resolves what the data leave undetermined (e.g. unseen tail tips).
        geman_mcclure_scale_px: scale of the robust function: residuals well above it (gross
            outliers, swapped left/right detections) cost at most its square.
        keypoint_offset_weight: λ_δ, per m² of squared keypoint offset (summed over keypoints):
            the prior that holds placed keypoints (``place_keypoints``) near their definitions;
            1e4 makes a 1 cm offset cost 1, against about 1,600 px² per frame for a 1 cm
            misplacement seen by one camera at 4 px/mm: it decides only what the data leave open.
        bone_scale_prior_weight: λ_α2, per squared change of a bone-scale group from 1 (summed
            over groups): the pull of the bone scales towards the rig's proportions, which keeps
            groups the data hardly determine off their bounds once the shape stage reaches its
            optimum (``shape_solver="lm"``); 100 makes a group 10 % off cost 1.

    Optimiser (learning rates are Adam's step sizes per iteration):
        solver: the pose stage's optimiser. "adam": the paper's Adam with early stopping; "lm":
            Levenberg–Marquardt on the Gauss–Newton normal equations (block tridiagonal over a
            batch's frames, bounds held exactly), which stops when converged rather than at the
            iteration caps. Measured (bench/RESULTS.md): "lm" reaches a lower objective and lower
            errors, at about half of Adam's pose-stage speed on sessions with point clouds
            (0.46–0.59×) and 0.65× on keypoints alone without the temporal term. Its steps are
            held to 0.5 rad per rotation component, and with ``temporal_weight=0`` each frame
            is solved on its own (its own damping and stop: another frame's labels do not
            change its result), yet which of the objective's local optima it reaches can still
            follow rounding in a few frames (bench/input_sensitivity.py). Where it stops
            before the cap but one line search from its result still lowers the loss by more
            than its tolerance, the frames are reported as stalled, not converged
            (:class:`~armo.convergence.PhaseConvergence`, a ``FitConvergenceWarning`` naming
            them): on the DANNCE labels 1–3 of 91 frames per phase.
        shape_solver: the shape stage's optimiser, "adam" or "lm" (its normal equations are an
            arrowhead: the frames share σ, the bone scales and the keypoint offsets). "lm" goes
            to the optimum of the shape objective; where the data hardly determine some bone
            scales (the synthetic session) it leaves them at their bounds, and joints come out
            worse, while on real labels it fits better (bench/RESULTS.md). Adam's small steps,
            stopped early, keep the shape near the rest shape.
        lr_scale, lr_bone_scales: dimensionless.
        lr_translations_m: metres.
        lr_root_rotation_rad, lr_joint_rotations_rad: radians.
        lr_keypoint_offsets_m: metres (keypoint offsets, ``place_keypoints``).
        shape_iterations, pose_iterations: most iterations of phases 1 and 2 of each stage.
        relative_tolerance, early_stop_window: a phase stops when its loss fell by less than
            this fraction over that many iterations.
        nearest_refresh_every: the exact nearest triangles of the cloud points are searched
            every this many iterations; in between, the closest points on the last triangles.

    Stages:
        shape_frames: frames in the random subset of the shape stage.
        place_keypoints: whether the shape stage places the keypoints from the data: it
            estimates each keypoint's offset from its definition (carried by the keypoint's
            bone) with the bone scales, under the prior ``keypoint_offset_weight``, and the pose
            stage fits the model with them (:attr:`FitResult.keypoint_offsets`, and
            ``FitResult.model``, whose :meth:`~armo.BodyModel.write_keypoints` saves them for
            the lab's next session). None (the default): on for a lab's keypoint set (a model
            made by :meth:`~armo.BodyModel.with_keypoints`, or keypoints read through a keypoint
            map), off for the model's own keypoints; False holds the definitions fixed.
        shape_from_segment_lengths: start the shape stage from σ and bone scales fitted to the
            triangulated lengths of the rigid segments of its frames (pairs of keypoints on one
            bone; ``armo_core::fit::segment_lengths``) instead of the rest shape at the
            initialisation's σ. Off by default: on the real DANNCE labels and on synthetic
            sessions it changed accuracy by under 3 % either way (bench/RESULTS.md).
        shape_rounds: times the shape stage runs its two phases; from the second round on, σ is
            re-estimated with the fitted pose instead of the rest pose (1: the paper's procedure).
        shape_robust_scales_px: Geman–McClure scales (pixels) of extra shape rounds run first,
            widest first, e.g. ``(80.0, 40.0)``: a graduated robust loss, so that keypoints that
            are systematically off the model at the start (another lab's placement) shape it
            instead of being discarded as outliers; () runs none.
        batch_size, batch_overlap: contiguous frames per pose batch, and frames shared with
            each neighbour (cross-faded).
        triangulation_threshold_px: reprojection error above which a view is an outlier in the
            initial triangulation.
        max_points_per_frame: at most this many cloud points per frame are fitted (an even,
            deterministic subset); 0 keeps all. Final per-frame losses use every point.
        n_threads: worker threads (None: one per core). Results do not depend on it.
        seed: seed of every random choice (the shape subset).
    """

    keypoint_weight: float = 1.0
    point_cloud_weight: float = 1e7
    temporal_weight: float = 20.0
    bone_scale_bounds_weight: float = 1e3
    rotvec_bounds_weight: float = 1e3
    rest_pose_weight: float = 0.5
    geman_mcclure_scale_px: float = 20.0
    keypoint_offset_weight: float = 1e4
    bone_scale_prior_weight: float = 100.0
    solver: str = "adam"
    shape_solver: str = "adam"
    lr_scale: float = 0.005
    lr_bone_scales: float = 0.005
    lr_translations_m: float = 5e-4
    lr_root_rotation_rad: float = 0.01
    lr_joint_rotations_rad: float = 0.02
    lr_keypoint_offsets_m: float = 5e-4
    shape_iterations: tuple[int, int] = (150, 300)
    pose_iterations: tuple[int, int] = (30, 200)
    relative_tolerance: float = 1e-3
    early_stop_window: int = 20
    nearest_refresh_every: int = 20
    shape_frames: int = 50
    place_keypoints: Optional[bool] = None
    shape_from_segment_lengths: bool = False
    shape_rounds: int = 1
    shape_robust_scales_px: tuple[float, ...] = ()
    batch_size: int = 300
    batch_overlap: int = 10
    triangulation_threshold_px: float = 15.0
    max_points_per_frame: int = 400
    n_threads: Optional[int] = None
    seed: int = 0

    def __post_init__(self) -> None:
        """Refuses settings that would make the fit fail later or quietly do something else."""

        def refuse(name: str, value: object, expected: str) -> None:
            raise InvalidValueError(f"FitOptions.{name} = {value!r}; it must be {expected}")

        def real(name: str) -> float:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(value):
                refuse(name, value, "a finite real number")
            return float(value)

        def integer(name: str, value: object, minimum: int) -> None:
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
                refuse(name, value, f"an integer >= {minimum}")

        for name in _WEIGHT_FIELDS + ("lr_scale", "lr_bone_scales", "lr_translations_m", "lr_root_rotation_rad",
                                      "lr_joint_rotations_rad", "lr_keypoint_offsets_m", "relative_tolerance", "triangulation_threshold_px"):
            if real(name) < 0:
                refuse(name, getattr(self, name), ">= 0")
        if float(self.geman_mcclure_scale_px) <= 0:
            refuse("geman_mcclure_scale_px", self.geman_mcclure_scale_px, "> 0")
        for name in ("shape_iterations", "pose_iterations"):
            value = getattr(self, name)
            if not isinstance(value, (tuple, list)) or len(value) != 2:
                refuse(name, value, "two iteration counts (phase 1, phase 2)")
            for count in value:
                integer(name, count, 0)
        for name, minimum in (("early_stop_window", 1), ("nearest_refresh_every", 1), ("shape_frames", 1),
                              ("shape_rounds", 1), ("batch_size", 1), ("batch_overlap", 0), ("max_points_per_frame", 0),
                              ("seed", 0)):
            integer(name, getattr(self, name), minimum)
        if self.n_threads is not None:
            integer("n_threads", self.n_threads, 1)
        for name in ("solver", "shape_solver"):
            value = getattr(self, name)
            if not isinstance(value, str) or value not in SOLVERS:
                refuse(name, value, " or ".join(f'"{s}"' for s in SOLVERS))
        if not isinstance(self.shape_from_segment_lengths, bool):
            refuse("shape_from_segment_lengths", self.shape_from_segment_lengths, "True or False")
        if self.place_keypoints not in (None, True, False):
            refuse("place_keypoints", self.place_keypoints, "True, False or None (on for a lab's keypoint set)")
        scales = self.shape_robust_scales_px
        if not isinstance(scales, (tuple, list)) or not all(
            not isinstance(v, bool) and isinstance(v, (int, float, np.integer, np.floating)) and math.isfinite(v) and v > 0 for v in scales
        ):
            refuse("shape_robust_scales_px", scales, "a tuple of finite scales > 0 (pixels)")

    def replace(self, **changes: object) -> FitOptions:
        """A copy with some settings changed."""
        values = asdict(self)
        unknown = set(changes) - set(values)
        if unknown:
            raise TypeError(f"FitOptions has no setting(s) {sorted(unknown)}")
        values.update(changes)
        return FitOptions(**values)  # type: ignore[arg-type]

    def for_model(self, model: "BodyModel", *, mapped_keypoints: bool = False) -> FitOptions:
        """These options with ``place_keypoints`` decided for ``model`` (None → on for a lab's
        keypoint set: a model whose keypoints were replaced, or ``mapped_keypoints``)."""
        if self.place_keypoints is not None:
            return self
        return self.replace(place_keypoints=bool(model.keypoints_replaced or mapped_keypoints))

    def _native(self) -> dict[str, object]:
        d = asdict(self)
        d["place_keypoints"] = bool(self.place_keypoints)  # callers with a model resolve None first (for_model)
        d["shape_iterations"] = tuple(int(x) for x in self.shape_iterations)
        d["pose_iterations"] = tuple(int(x) for x in self.pose_iterations)
        d["shape_robust_scales_px"] = [float(x) for x in self.shape_robust_scales_px]
        d["solver"] = str(self.solver)
        d["shape_solver"] = str(self.shape_solver)
        return d

    def _weights(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in _WEIGHT_FIELDS}


def real_array(name: str, values: object) -> np.ndarray:
    """``values`` as float64, refusing complex, boolean, text and object arrays (NumPy would drop
    an imaginary part with only a warning, or fail later with an unrelated message)."""
    array = np.asarray(values)
    if array.dtype.kind not in "iuf":
        raise InvalidValueError(f"{name} must hold real numbers, got an array of dtype {array.dtype}")
    return array.astype(np.float64, copy=False)


def cloud_array(name: str, points: object) -> np.ndarray:
    """One cloud as contiguous (P, 3) float64, metres; (3, P) and other shapes are refused, not
    reshaped (reshaping a (3, P) cloud silently mixes up coordinates)."""
    cloud = real_array(name, points)
    if cloud.size == 0:
        return np.zeros((0, 3))
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        hint = " (transpose it: clouds are (P, 3), one point per row)" if cloud.ndim == 2 and cloud.shape[0] == 3 else ""
        raise ShapeError(f"{name} has shape {cloud.shape}, expected (P, 3){hint}")
    return np.ascontiguousarray(cloud)


#: Farthest a cloud point of a mouse rig lies from the world origin, metres: a D435 sees up to
#: about 10 m; points farther out are in another unit (millimetres) or raw depth counts.
RIG_EXTENT_M = 10.0


def warn_if_not_metres(clouds: Sequence[np.ndarray]) -> None:
    """Warns when the clouds do not look like metres around a mouse rig (e.g. millimetres)."""
    finite = [c[np.isfinite(c).all(axis=1)] for c in clouds]
    farthest_m = max((float(np.abs(c).max()) for c in finite if len(c)), default=0.0)
    if farthest_m > RIG_EXTENT_M:
        warnings.warn(
            f"cloud points reach {farthest_m:.4g} from the world origin; armo expects metres around a mouse rig "
            f"(within {RIG_EXTENT_M:g} m): are the clouds in millimetres (divide by 1000) or raw depth counts "
            "(multiply by the depth scale)?",
            UnitWarning,
            stacklevel=3,
        )


def _observations(
    model: BodyModel,
    cameras: "CameraGroup",
    keypoints: np.ndarray,
    points: Optional[Sequence[np.ndarray]],
    keypoint_names: Optional[Sequence[str]],
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Checks and orders the observations: keypoints (T, C, K, 3) in the model's keypoint order."""
    keypoints = real_array("keypoints", keypoints)
    if keypoints.ndim != 4 or keypoints.shape[-1] != 3:
        raise ShapeError(f"keypoints must be (T, C, K, 3): x px, y px, confidence; got shape {keypoints.shape}")
    t, c, k, _ = keypoints.shape
    if c != len(cameras):
        raise ShapeError(f"keypoints have {c} cameras but the camera group has {len(cameras)}")
    if keypoint_names is not None:
        names = list(keypoint_names)
        if len(names) != k:
            raise ShapeError(f"{len(names)} keypoint names for {k} keypoints in the array")
        unknown = [n for n in names if n not in model.keypoint_names]
        if unknown:
            raise ShapeError(
                f"keypoint names {unknown} are not keypoints of the model; the model has "
                f"{list(model.keypoint_names)} (map your set onto the mesh with BodyModel.with_keypoints)"
            )
        ordered = np.full((t, c, model.n_keypoints, 3), np.nan)
        ordered[..., 2] = 0.0
        for i, n in enumerate(names):
            ordered[:, :, model.keypoint_names.index(n)] = keypoints[:, :, i]
        keypoints = ordered
    elif k != model.n_keypoints:
        raise ShapeError(
            f"keypoints have {k} keypoints but the model has {model.n_keypoints} "
            f"({list(model.keypoint_names)}); pass keypoint_names= to map them"
        )
    if points is None:
        clouds = [np.zeros((0, 3)) for _ in range(t)]
    else:
        clouds = [cloud_array(f"points[{i}]", p) for i, p in enumerate(points)]
        if len(clouds) != t:
            raise ShapeError(f"points holds {len(clouds)} clouds but keypoints has {t} frames")
        warn_if_not_metres(clouds)
    return np.ascontiguousarray(keypoints), clouds


@dataclass(frozen=True)
class ObjectiveValue:
    """The objective at some parameters.

    Attributes:
        value: L.
        gradient: ∂L/∂params (a :class:`Params`).
        frame_losses: unweighted per-frame terms, name → (T,), see :data:`FRAME_TERMS`
            (keypoints px², point_cloud m², rotvec_bounds rad, rest_pose rad).
        temporal: (T−1,) unweighted temporal term per transition.
        bone_scale_bounds: unweighted L_α.
        bone_scale_prior: unweighted L_α2 = Σ_groups (α − 1)².
    """

    value: float
    gradient: Params
    frame_losses: dict[str, np.ndarray]
    temporal: np.ndarray
    bone_scale_bounds: float
    bone_scale_prior: float


class Objective:
    """The ArMo objective of a session, for inspection or another optimiser (e.g. scipy).

    Args:
        model: the body model.
        cameras: the camera group (C cameras).
        keypoints: (T, C, K, 3) detections: x px, y px, confidence (NaN or 0 where missing).
        points: T clouds (P, 3), metres, world frame, or None.
        options: the weights come from these :class:`FitOptions`.
        keypoint_names: names of the K keypoints of the array, if not the model's order.
    """

    def __init__(
        self,
        model: BodyModel,
        cameras: "CameraGroup",
        *,
        keypoints: np.ndarray,
        points: Optional[Sequence[np.ndarray]] = None,
        options: FitOptions = FitOptions(),
        keypoint_names: Optional[Sequence[str]] = None,
    ) -> None:
        kp, clouds = _observations(model, cameras, keypoints, points, keypoint_names)
        self.model = model
        self.n_frames = kp.shape[0]
        self._native = _native.Objective(
            model._native, cameras._arrays(), kp, clouds, options._weights(), n_threads=options.n_threads
        )

    def evaluate(self, params: Params) -> ObjectiveValue:
        """Value, gradient and every term at ``params``."""
        value, grad, terms, temporal, bone_bounds, bone_prior = self._native.value_and_grad(
            params.bone_scales, params.rotvecs, params.translations, params.scale
        )
        return ObjectiveValue(
            value=value,
            gradient=Params(**grad),
            frame_losses={name: terms[:, i].copy() for i, name in enumerate(FRAME_TERMS)},
            temporal=temporal,
            bone_scale_bounds=bone_bounds,
            bone_scale_prior=bone_prior,
        )

    def value_and_grad(self, params: Params) -> tuple[float, Params]:
        """``(L, ∂L/∂params)``."""
        e = self.evaluate(params)
        return e.value, e.gradient


_HISTORY_TERMS = ("keypoints", "point_cloud", "rotvec_bounds", "rest_pose", "temporal", "bone_scale_bounds")

#: Columns of a native history's ``values`` (and of a results store's histories): L, the
#: unweighted term means, the projected gradient norm, and Levenberg–Marquardt's verdict
#: (the decrease its line search still found, the number of frames that stalled; NaN and 0
#: for Adam).
HISTORY_COLUMNS = ("total",) + _HISTORY_TERMS + ("gradient_norm", "descent_left", "stalled_frames")


@dataclass(frozen=True)
class LossHistory:
    """The loss of one phase of one stage, per iteration.

    Attributes:
        stage: "shape" or "pose".
        batch: pose batch index (the round, for the shape stage).
        phase: 1 or 2.
        total: (I,) the loss L.
        terms: name → (I,) unweighted means over the frames: keypoints, point_cloud,
            rotvec_bounds, rest_pose, temporal, bone_scale_bounds.
        gradient_norm: (I,) Euclidean norm of the projected gradient of L over the phase's
            variables (NaN where not recorded: results stores written before it was).
        descent_left: (I,) Levenberg–Marquardt's verdict, on the phase's last iteration: the
            decrease of L that one projected steepest-descent line search from its result
            found, respecting the kinks of the rest-pose and temporal terms and the bounds; 0
            where nothing lowered L (NaN on the other iterations, for Adam and where not
            recorded).
        stalled_frames: (I,) frames whose Levenberg–Marquardt solve had stopped short of an
            optimum by this iteration: stopped before its cap although ``descent_left``
            exceeded its stopping tolerance (0 for Adam; NaN where not recorded).
        stalled_positions: (n,) int64 positions of those frames at the phase's end, in the
            pose batch's (extended) range or among the shape stage's frames; None where not
            recorded (results stores written before it was).
    """

    stage: str
    batch: int
    phase: int
    total: np.ndarray
    terms: dict[str, np.ndarray]
    gradient_norm: np.ndarray = None  # type: ignore[assignment]  # None: NaN per iteration
    descent_left: np.ndarray = None  # type: ignore[assignment]  # None: NaN per iteration
    stalled_frames: np.ndarray = None  # type: ignore[assignment]  # None: NaN per iteration
    stalled_positions: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        for name in ("gradient_norm", "descent_left", "stalled_frames"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.full(len(self.total), np.nan))

    @classmethod
    def from_columns(cls, stage: str, batch: int, phase: int, values: np.ndarray, columns: Sequence[str],
                     stalled_positions: Optional[Sequence[int]] = None) -> "LossHistory":
        """The history of (I, len(columns)) ``values`` whose columns are named ``columns`` (e.g.
        :data:`HISTORY_COLUMNS`); a column that is not among them is NaN."""
        index = {name: c for c, name in enumerate(columns)}

        def column(name: str) -> np.ndarray:
            return values[:, index[name]].copy() if name in index else np.full(len(values), np.nan)

        return cls(stage, int(batch), int(phase), column("total"), {name: column(name) for name in _HISTORY_TERMS},
                   column("gradient_norm"), column("descent_left"), column("stalled_frames"),
                   None if stalled_positions is None else np.asarray(stalled_positions, dtype=np.int64))


@dataclass(frozen=True)
class FitResult:
    """The outcome of :func:`fit`.

    Attributes:
        params: fitted :class:`Params` (shape shared, rotvecs and translations per frame).
        joints: (T, J, 3) metres, world frame.
        keypoints: (T, K, 3) metres, world frame.
        frame_losses: unweighted per-frame terms at the result, name → (T,), exact, on every
            cloud point (see :data:`FRAME_TERMS`).
        temporal: (T−1,) unweighted temporal term per transition.
        history: loss histories of every phase, stage and batch.
        shape_frames: the frames of the shape stage's subset.
        initial: the initialisation from the data.
        stage_seconds: wall-clock seconds of the initialisation, the shape and the pose stage, and
            of the final exact per-frame terms (every cloud point): "initialisation", "shape",
            "pose", "final_terms".
        model: the model that was fitted: the given one, with the placed keypoints' offsets
            folded in when ``place_keypoints`` (``model.write_keypoints(path)`` saves them).
        options: the options it was fitted with (``place_keypoints`` decided).
        keypoint_offsets: (K, 3) metres, rest pose, model frame: where the shape stage placed
            each keypoint relative to the given model's definition (zeros unless ``place_keypoints``).
    """

    params: Params
    joints: np.ndarray
    keypoints: np.ndarray
    frame_losses: dict[str, np.ndarray]
    temporal: np.ndarray
    history: tuple[LossHistory, ...]
    shape_frames: tuple[int, ...]
    initial: Params
    stage_seconds: dict[str, float]
    model: BodyModel = field(repr=False)
    options: Optional["FitOptions"] = field(default=None, repr=False)
    keypoint_offsets: Optional[np.ndarray] = field(default=None, repr=False)

    @property
    def convergence(self) -> tuple["PhaseConvergence", ...]:
        """How every phase of every stage and batch ended (:class:`armo.convergence.PhaseConvergence`:
        iterations, cap, converged or stopped at the cap, the loss's last relative change, the
        final projected gradient norm)."""
        from armo.convergence import convergence_of

        if self.options is None:
            raise ValueError("this FitResult does not record its options; convergence needs the iteration caps")
        return convergence_of(self.history, asdict(self.options))

    def vertices(self, frames: Optional[Sequence[int] | slice] = None) -> np.ndarray:
        """(T', N, 3) posed vertices of ``frames`` (all when None), computed on demand, metres."""
        index = np.arange(self.params.n_frames)[frames if frames is not None else slice(None)]
        index = np.atleast_1d(index)
        sub = Params(self.params.bone_scales, self.params.rotvecs[index], self.params.translations[index], self.params.scale)
        out = self.model.pose(sub, joints=False, keypoints=False).vertices
        assert out is not None
        return out


def fit(
    model: BodyModel,
    cameras: "CameraGroup",
    *,
    keypoints: np.ndarray,
    points: Optional[Sequence[np.ndarray]] = None,
    options: FitOptions = FitOptions(),
    keypoint_names: Optional[Sequence[str]] = None,
    progress: Optional[Callable[[str, int], None]] = None,
) -> FitResult:
    """Fits shape and pose of ``model`` to a session (see the module docs for the procedure).

    Args:
        model: the body model.
        cameras: the camera group (C cameras).
        keypoints: (T, C, K, 3) detections: x px, y px, confidence (NaN or 0 where missing).
        points: T clouds (P, 3), metres, world frame (empty arrays where none), or None.
        options: :class:`FitOptions`.
        keypoint_names: names of the K keypoints of the array, if not the model's order.
        progress: called as ``progress("shape", 0)`` and ``progress("batch", n_frames)`` as
            stages finish (from worker threads). An exception it raises, or Ctrl-C, stops the
            fit at the next iteration of every running batch and is raised here.

    Raises:
        ShapeError: observations that do not agree with the model or the cameras.
        InvalidValueError: NaN in a calibration, bad options, too little data to initialise.
        FitDivergedError: the loss stopped being finite.
    """
    kp, clouds = _observations(model, cameras, keypoints, points, keypoint_names)
    options = options.for_model(model)
    raw = _native.fit(model._native, cameras._arrays(), kp, clouds, options._native(), progress)
    params = Params(**raw["params"])
    offsets = raw["keypoint_offsets"]
    if len(offsets):
        model = model.with_keypoint_offsets(offsets)
    else:
        offsets = np.zeros((model.n_keypoints, 3))
    posed = model.pose(params, vertices=False, n_threads=options.n_threads)
    assert posed.joints is not None and posed.keypoints is not None
    history = tuple(LossHistory.from_columns(h["stage"], h["batch"], h["phase"], h["values"], HISTORY_COLUMNS,
                                             h.get("stalled_positions")) for h in raw["history"])
    result = FitResult(
        params=params,
        joints=posed.joints,
        keypoints=posed.keypoints,
        frame_losses={name: raw["frame_terms"][:, i].copy() for i, name in enumerate(FRAME_TERMS)},
        temporal=raw["temporal"],
        history=history,
        shape_frames=tuple(int(x) for x in raw["shape_frames"]),
        initial=Params(**raw["initial"]),
        stage_seconds=dict(zip(("initialisation", "shape", "pose", "final_terms"), raw["stage_seconds"])),
        model=model,
        options=options,
        keypoint_offsets=offsets,
    )
    from armo.convergence import warn_about_fit

    warn_about_fit(model, history, asdict(options), bone_scales=params.bone_scales, rotvecs=params.rotvecs,
                   batches=_native.pose_batches(params.n_frames, options.batch_size, options.batch_overlap),
                   shape_frames=result.shape_frames, frame_indices=np.arange(params.n_frames))
    return result

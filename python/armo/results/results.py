"""Fitted results of a session, read frame range by frame range: :class:`Results`.

A :class:`Results` reads from a results store (``armo.load_results(path)``, HDF5, see
docs/results-store.md) without loading the whole file, or wraps an in-memory
:class:`armo.FitResult` (:meth:`Results.from_fit`). Exporters, reports and viewers take either.
Frames are addressed by position ``0..T-1`` in the fitted range; ``frame_indices`` gives each
position's frame number in the recording.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np

from armo.params import Params

if TYPE_CHECKING:
    from armo.body_model import BodyModel
    from armo.cameras import CameraGroup
    from armo.fitting import FitOptions, FitResult, LossHistory

__all__ = ["Results", "Frames"]

#: Which frames to read: all (None), a slice, or positions in ``0..T-1``.
Frames = Union[None, slice, Sequence[int], np.ndarray]


def frame_positions(frames: Frames, n_frames: int) -> np.ndarray:
    """``frames`` as sorted-as-given int64 positions, checked against ``0..n_frames-1``."""
    if frames is None:
        return np.arange(n_frames)
    if isinstance(frames, slice):
        return np.arange(n_frames)[frames]
    positions = np.atleast_1d(np.asarray(frames))
    if positions.dtype.kind not in "iu":
        raise TypeError(f"frames must be integer positions, got dtype {positions.dtype}")
    positions = positions.astype(np.int64)
    if positions.size and (positions.min() < -n_frames or positions.max() >= n_frames):
        raise IndexError(f"frames {positions.min()}..{positions.max()} outside the {n_frames} fitted frames")
    return np.where(positions < 0, positions + n_frames, positions)


#: Reads a per-frame array ``name`` at positions (sorted, unique) → array with frames first.
Reader = Callable[[str, np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class Results:
    """The fitted shape and pose of a session, with what it was fitted from.

    Attributes:
        model: the body model that was fitted (its keypoint set included).
        cameras: the camera group (C cameras).
        fps: frames per second of the recording (None when unknown).
        frame_indices: (T,) int64 frame numbers in the recording of the fitted frames.
        bone_scales: (J,) fitted α. scale: fitted σ.
        frame_terms: names of the per-frame loss terms (see :data:`armo.fitting.FRAME_TERMS`).
        history: loss histories of every stage, phase and batch.
        shape_frames: positions of the shape stage's frames.
        options: the fit options as a dict.
        metadata: software version, input hashes, session path, ... (str → str).
        frames_done: (T,) bool, frames whose result is final (all True for a finished fit).
        stage_seconds: wall-clock seconds of the fit's stages, name → seconds (a stored fit:
            initialisation, shape, pose batches summed and the longest batch; an in-memory one:
            :attr:`armo.FitResult.stage_seconds`); empty when unknown.
    """

    model: "BodyModel"
    cameras: "CameraGroup"
    fps: Optional[float]
    frame_indices: np.ndarray
    bone_scales: np.ndarray
    scale: float
    frame_terms: tuple[str, ...]
    history: tuple["LossHistory", ...]
    shape_frames: tuple[int, ...]
    options: Mapping[str, Any]
    metadata: Mapping[str, str]
    frames_done: np.ndarray
    _read: Reader = field(repr=False)
    _keypoints_2d: Optional[Reader] = field(default=None, repr=False)
    stage_seconds: Mapping[str, float] = field(default_factory=dict)

    # --------------------------------------------------------------------- construction
    @classmethod
    def from_fit(
        cls,
        result: "FitResult",
        cameras: "CameraGroup",
        *,
        fps: Optional[float] = None,
        frame_indices: Optional[np.ndarray] = None,
        keypoints_2d: Optional[np.ndarray] = None,
        options: Union[None, "FitOptions", Mapping[str, Any]] = None,
    ) -> "Results":
        """Wraps an in-memory :class:`armo.FitResult` (``keypoints_2d``: the (T, C, K, 3) inputs;
        ``options``: the :class:`armo.FitOptions` of the fit, for reports that check its caps)."""
        from dataclasses import asdict, is_dataclass

        from armo.fitting import FRAME_TERMS

        if options is None:
            options = result.options
        if options is not None and is_dataclass(options):
            options = asdict(options)

        t = result.params.n_frames
        arrays = {
            "rotvecs": result.params.rotvecs,
            "translations": result.params.translations,
            "joints": result.joints,
            "keypoints": result.keypoints,
            **{f"losses/{name}": result.frame_losses[name] for name in FRAME_TERMS},
        }
        kp2d = None if keypoints_2d is None else np.asarray(keypoints_2d, dtype=np.float64)
        return cls(
            model=result.model,
            cameras=cameras,
            fps=fps,
            frame_indices=np.arange(t, dtype=np.int64) if frame_indices is None else np.asarray(frame_indices, dtype=np.int64),
            bone_scales=result.params.bone_scales,
            scale=result.params.scale,
            frame_terms=FRAME_TERMS,
            history=result.history,
            shape_frames=result.shape_frames,
            options=dict(options or {}),
            metadata={},
            frames_done=np.ones(t, dtype=bool),
            _read=lambda name, positions: arrays[name][positions],
            _keypoints_2d=None if kp2d is None else (lambda _name, positions: kp2d[positions]),
            stage_seconds=dict(result.stage_seconds),
        )

    # --------------------------------------------------------------------- description
    @property
    def n_frames(self) -> int:
        """T, the fitted frames."""
        return int(self.frame_indices.shape[0])

    @property
    def complete(self) -> bool:
        """Whether every frame's result is final."""
        return bool(self.frames_done.all())

    @property
    def joint_names(self) -> tuple[str, ...]:
        """(J,) joint names of the model."""
        return self.model.joint_names

    @property
    def keypoint_names(self) -> tuple[str, ...]:
        """(K,) keypoint names of the model."""
        return self.model.keypoint_names

    @property
    def has_keypoints_2d(self) -> bool:
        """Whether the 2D inputs are stored."""
        return self._keypoints_2d is not None

    # --------------------------------------------------------------------- per-frame reads
    def _get(self, name: str, frames: Frames, read: Optional[Reader] = None) -> np.ndarray:
        # Readers take sorted, unique positions (HDF5 slices); the caller's order is restored here.
        positions = frame_positions(frames, self.n_frames)
        unique, inverse = np.unique(positions, return_inverse=True)
        return np.asarray((read or self._read)(name, unique))[inverse]

    def params(self, frames: Frames = None) -> Params:
        """Fitted :class:`Params` of ``frames`` (shape shared)."""
        return Params(self.bone_scales, self._get("rotvecs", frames), self._get("translations", frames), self.scale)

    def rotvecs(self, frames: Frames = None) -> np.ndarray:
        """(T', J, 3) radians, axis-angle of each joint relative to its rest rotation."""
        return self._get("rotvecs", frames)

    def translations(self, frames: Frames = None) -> np.ndarray:
        """(T', 3) metres, world frame: root translation γ."""
        return self._get("translations", frames)

    def joints(self, frames: Frames = None) -> np.ndarray:
        """(T', J, 3) metres, world frame: joint positions."""
        return self._get("joints", frames)

    def keypoints(self, frames: Frames = None) -> np.ndarray:
        """(T', K, 3) metres, world frame: the mesh's keypoints."""
        return self._get("keypoints", frames)

    def frame_losses(self, frames: Frames = None) -> dict[str, np.ndarray]:
        """Unweighted per-frame loss terms, name → (T',) (keypoints px², point_cloud m², ...)."""
        return {name: self._get(f"losses/{name}", frames) for name in self.frame_terms}

    def keypoints_2d(self, frames: Frames = None) -> np.ndarray:
        """(T', C, K, 3) the 2D inputs (x px, y px, confidence), in the model's keypoint order."""
        if self._keypoints_2d is None:
            raise KeyError("these results do not hold the 2D keypoint inputs")
        return self._get("keypoints_2d", frames, self._keypoints_2d)

    def vertices(self, frames: Frames = None) -> np.ndarray:
        """(T', N, 3) posed vertices of ``frames``, metres, world frame, computed on demand."""
        posed = self.model.pose(self.params(frames), joints=False, keypoints=False)
        assert posed.vertices is not None
        return posed.vertices

    def joint_angles_deg(self, frames: Frames = None) -> np.ndarray:
        """(T', J) degrees: the rotation angle ‖θ_j‖ of each joint relative to its rest rotation."""
        return np.degrees(np.linalg.norm(self.rotvecs(frames), axis=-1))

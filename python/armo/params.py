"""Pose and shape parameters of a body model."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armo.errors import ShapeError

__all__ = ["Params"]


def _frozen_array(values: object, name: str, ndim: int) -> np.ndarray:
    array = np.array(values, dtype=np.float64, copy=True)
    if array.ndim != ndim:
        raise ShapeError(f"{name} must have {ndim} dimensions, got shape {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Params:
    """Shape (shared over frames) and pose (per frame) parameters; immutable.

    Attributes:
        bone_scales: (J,) float64, dimensionless α; joints of one symmetry group share a value.
        rotvecs: (T, J, 3) float64, radians, axis-angle θ of each joint relative to its rest
            rotation, in its parent's frame.
        translations: (T, 3) float64, metres, world frame: root translation γ.
        scale: overall scale σ (dimensionless).

    Used both for parameters and for their gradients (``BodyModel.pose_vjp``).
    """

    bone_scales: np.ndarray
    rotvecs: np.ndarray
    translations: np.ndarray
    scale: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "bone_scales", _frozen_array(self.bone_scales, "bone_scales", 1))
        object.__setattr__(self, "rotvecs", _frozen_array(self.rotvecs, "rotvecs", 3))
        object.__setattr__(self, "translations", _frozen_array(self.translations, "translations", 2))
        object.__setattr__(self, "scale", float(self.scale))
        t, j, three = self.rotvecs.shape
        if three != 3 or self.translations.shape != (t, 3) or self.bone_scales.shape != (j,):
            raise ShapeError(
                "Params shapes disagree: bone_scales (J,), rotvecs (T, J, 3), translations (T, 3) "
                f"expected; got {self.bone_scales.shape}, {self.rotvecs.shape}, {self.translations.shape}"
            )

    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return int(self.rotvecs.shape[0])

    def replace(self, **changes: object) -> Params:
        """A copy with some fields replaced, e.g. ``params.replace(scale=1.1)``."""
        fields = {
            "bone_scales": self.bone_scales,
            "rotvecs": self.rotvecs,
            "translations": self.translations,
            "scale": self.scale,
        }
        unknown = set(changes) - set(fields)
        if unknown:
            raise TypeError(f"Params has no field(s) {sorted(unknown)}")
        fields.update(changes)
        return Params(**fields)  # type: ignore[arg-type]

    def frames(self, start: int, stop: int) -> Params:
        """The parameters of frames ``start:stop`` (shape shared)."""
        return Params(self.bone_scales, self.rotvecs[start:stop], self.translations[start:stop], self.scale)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Params):
            return NotImplemented
        return (
            self.scale == other.scale
            and np.array_equal(self.bone_scales, other.bone_scales)
            and np.array_equal(self.rotvecs, other.rotvecs)
            and np.array_equal(self.translations, other.translations)
        )

    __hash__ = None  # type: ignore[assignment]

"""Building parameters from named joint rotations, and a few example poses of the mouse."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from armo.body_model import BodyModel
from armo.params import Params

__all__ = ["params_from_joint_rotations", "example_poses"]


def params_from_joint_rotations(
    model: BodyModel,
    rotations_rad: Mapping[str, Sequence[float]],
    *,
    translation_m: Sequence[float] = (0.0, 0.0, 0.0),
    clip_to_bounds: bool = True,
) -> Params:
    """One frame of parameters from ``{joint name: rotation vector (3,), radians}``.

    Frozen components are set to 0 and, with ``clip_to_bounds``, the others are clipped to
    the model's bounds, so the result is always a pose the fit could reach.
    """
    rotvecs = np.zeros((1, model.n_joints, 3))
    for name, rotvec in rotations_rad.items():
        rotvecs[0, model.joint_index(name)] = rotvec
    rotvecs[0] *= model.dof_masks
    if clip_to_bounds:
        lower, upper = model.rotvec_bounds
        rotvecs[0] = np.clip(rotvecs[0], lower, upper)
    return Params(np.ones(model.n_joints), rotvecs, np.asarray([translation_m], dtype=float), 1.0)


def _both_sides(rotations: Mapping[str, Sequence[float]]) -> dict[str, np.ndarray]:
    """Expands ``"hip_*"`` into ``hip_l`` and ``hip_r`` (mirrored: components 0 and 2 negated)."""
    out: dict[str, np.ndarray] = {}
    for name, r in rotations.items():
        r = np.asarray(r, dtype=float)
        if name.endswith("_*"):
            out[name[:-2] + "_l"] = r
            out[name[:-2] + "_r"] = r * np.array([-1.0, 1.0, -1.0])
        else:
            out[name] = r
    return out


def example_poses(model: BodyModel) -> dict[str, Params]:
    """A few recognisable poses of the default mouse (rest, stride, turn, rear), by name.

    Signs follow the default model's frames (component 1 is flexion/extension: positive turns a
    forward-pointing bone downwards; hip and elbow flexion are negative, knee flexion positive).
    """
    stride = {
        "hip_l": [0.0, -0.7, 0.0], "knee_l": [0.0, 0.7, 0.0], "ankle_l": [0.0, -0.4, 0.0],
        "hip_r": [0.0, 0.6, 0.0], "knee_r": [0.0, 0.2, 0.0], "ankle_r": [0.0, 0.3, 0.0],
        "shoulder_l": [0.0, 0.6, 0.0], "elbow_l": [0.0, -0.3, 0.0],
        "shoulder_r": [0.0, -0.6, 0.0], "elbow_r": [0.0, -0.9, 0.0], "wrist_r": [0.0, 0.6, 0.0],
        "tail_1": [0.0, -0.15, 0.1], "tail_4": [0.0, 0.1, -0.15],
    }
    turn = {
        "spine_lumbar": [0.0, 0.0, 0.25], "spine_thoracic": [0.0, 0.0, 0.3], "neck": [0.0, 0.2, 0.6],
        "head": [0.0, 0.2, 0.4], **{f"tail_{i}": [0.0, 0.0, 0.3 if i < 4 else -0.35] for i in range(9)},
    }
    rear = _both_sides({
        "spine_lumbar": [0.0, -0.5, 0.0], "spine_thoracic": [0.0, -0.55, 0.0], "neck": [0.0, 0.5, 0.0],
        "head": [0.0, 0.4, 0.0], "hip_*": [0.0, -0.6, 0.0], "knee_*": [0.0, 0.3, 0.0],
        "shoulder_*": [0.0, -1.0, 0.0], "elbow_*": [0.0, -1.2, 0.0], "wrist_*": [0.0, 0.6, 0.0],
        "tail_0": [0.0, 0.4, 0.0],
    })
    return {
        "rest": model.rest_params(1),
        "stride": params_from_joint_rotations(model, stride),
        "head turn, tail sway": params_from_joint_rotations(model, turn),
        "rear, forepaws up": params_from_joint_rotations(model, rear),
    }

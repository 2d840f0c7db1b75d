"""Seeded random parameters for the body-model tests."""

from __future__ import annotations

import numpy as np

import armo

__all__ = ["random_params", "rotvecs_with_angle"]


def rotvecs_with_angle(model: armo.BodyModel, rng: np.random.Generator, angle_rad: float) -> np.ndarray:
    """(J, 3): each joint's effective (masked) rotation vector has norm ``angle_rad`` in a random
    free direction; frozen components get random junk, which armo must ignore."""
    masks = model.dof_masks
    direction = rng.normal(size=(model.n_joints, 3)) * masks
    norms = np.linalg.norm(direction, axis=1, keepdims=True)
    direction = np.divide(direction, norms, out=np.zeros_like(direction), where=norms > 0)
    junk = rng.uniform(-1.0, 1.0, size=(model.n_joints, 3)) * ~masks
    return angle_rad * direction + junk


def random_params(
    model: armo.BodyModel,
    rng: np.random.Generator,
    n_frames: int = 1,
    *,
    angle_rad: float | None = None,
    rotvec_spread_rad: float = 0.6,
) -> armo.Params:
    """Random parameters: bone scales equal within each group (arbitrary for fixed joints),
    rotvecs uniform in ±``rotvec_spread_rad`` (or each of norm ``angle_rad``), translations
    within a few centimetres, scale near 1."""
    j = model.n_joints
    groups = model.bone_group_index
    per_group = rng.uniform(0.8, 1.25, size=max(int(groups.max()) + 1, 1))
    bone_scales = np.where(groups >= 0, per_group[np.maximum(groups, 0)], rng.uniform(0.5, 2.0, j))
    if angle_rad is None:
        rotvecs = rng.uniform(-rotvec_spread_rad, rotvec_spread_rad, size=(n_frames, j, 3))
    else:
        rotvecs = np.stack([rotvecs_with_angle(model, rng, angle_rad) for _ in range(n_frames)])
    translations = rng.uniform(-0.03, 0.03, size=(n_frames, 3))
    return armo.Params(bone_scales, rotvecs, translations, float(rng.uniform(0.9, 1.1)))

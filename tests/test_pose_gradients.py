"""``BodyModel.pose_vjp`` is the exact gradient of posing.

Two independent checks, for random poses and for poses with every joint angle near 0 or near π:

1. central finite differences of armo's own ``pose`` (step 1e-6, float64) along a sample of
   parameter directions that covers every joint at least once, every bone-scale group (all
   members perturbed together), every translation component and the scale;
2. the complete gradient from the NumPy reference (tests/numpy_reference.py) by the complex
   step, ``∂out/∂x = Im out(x + i h e_x) / h`` with h = 1e-30, which has no cancellation error,
   so the comparison is tight (relative 1e-9) for every single parameter.

Cotangents are random for vertices, joints and keypoints, together and one at a time.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

import armo
from numpy_reference import pose_reference
from sampling import random_params

FD_STEP = 1e-6
COMPLEX_STEP = 1e-30


class Direction(NamedTuple):
    """A perturbation of the parameters, and which entry of the VJP is its derivative."""

    name: str
    bone_scales: np.ndarray
    rotvecs: np.ndarray
    translations: np.ndarray
    scale: float
    # where to read the derivative from armo's gradient: ("rotvecs", (t, j, c)) etc.
    field: str
    index: tuple


def directions(model: armo.BodyModel, params: armo.Params, which_rotvecs) -> list[Direction]:
    """Unit directions: the given rotvec entries, every bone-scale group, γ and σ."""
    t, j = params.n_frames, model.n_joints
    zb, zr, zt = np.zeros(j), np.zeros((t, j, 3)), np.zeros((t, 3))
    out = []
    for (f, jj, c) in which_rotvecs:
        r = zr.copy()
        r[f, jj, c] = 1.0
        out.append(Direction(f"rotvecs[{f},{model.joint_names[jj]},{c}]", zb, r, zt, 0.0, "rotvecs", (f, jj, c)))
    groups = model.bone_group_index
    for g in range(int(groups.max()) + 1):
        members = np.flatnonzero(groups == g)
        b = (groups == g).astype(float)
        out.append(Direction(f"bone group {g}", b, zr, zt, 0.0, "bone_scales", (int(members[0]),)))
    for f in range(t):
        for c in range(3):
            tr = zt.copy()
            tr[f, c] = 1.0
            out.append(Direction(f"translations[{f},{c}]", zb, zr, tr, 0.0, "translations", (f, c)))
    out.append(Direction("scale", zb, zr, zt, 1.0, "scale", ()))
    return out


def all_free_rotvec_entries(model, n_frames):
    return [(f, j, c) for f in range(n_frames) for j in range(model.n_joints) for c in range(3) if model.dof_masks[j, c]]


def sampled_rotvec_entries(model, n_frames, rng):
    """One free component of every joint that has one (random frame), plus a few more."""
    entries = []
    for j in range(model.n_joints):
        free = np.flatnonzero(model.dof_masks[j])
        if free.size:
            entries.append((int(rng.integers(n_frames)), j, int(rng.choice(free))))
    extra = all_free_rotvec_entries(model, n_frames)
    for i in rng.choice(len(extra), size=min(10, len(extra)), replace=False):
        if extra[i] not in entries:
            entries.append(extra[i])
    return entries


def perturbed(params: armo.Params, d: Direction, step) -> tuple:
    return (
        params.bone_scales + step * d.bone_scales,
        params.rotvecs + step * d.rotvecs,
        params.translations + step * d.translations,
        params.scale + step * d.scale,
    )


def armo_output_derivative(model, params, d: Direction) -> tuple[np.ndarray, ...]:
    """Central difference of armo's outputs (differences taken before any dot product)."""
    plus = model.pose(armo.Params(*perturbed(params, d, FD_STEP)))
    minus = model.pose(armo.Params(*perturbed(params, d, -FD_STEP)))
    return tuple((p - m) / (2 * FD_STEP) for p, m in zip(plus, minus))


def reference_output_derivative(model, params, d: Direction) -> tuple[np.ndarray, ...]:
    """Complex-step derivative of the NumPy reference's outputs."""
    out = pose_reference(model, *perturbed(params, d, 1j * COMPLEX_STEP))
    return tuple(np.imag(o) / COMPLEX_STEP for o in out)


def gradient_entry(grad: armo.Params, d: Direction) -> float:
    value = getattr(grad, d.field)
    return float(value if d.field == "scale" else value[d.index])


COTANGENT_SETS = {
    "all": ("vertices", "joints", "keypoints"),
    "vertices": ("vertices",),
    "joints": ("joints",),
    "keypoints": ("keypoints",),
}


def random_cotangents(model, n_frames, rng) -> dict[str, np.ndarray]:
    return {
        "vertices": rng.normal(size=(n_frames, model.n_vertices, 3)),
        "joints": rng.normal(size=(n_frames, model.n_joints, 3)),
        "keypoints": rng.normal(size=(n_frames, model.n_keypoints, 3)),
    }


def vjp(model, params, cot, names) -> armo.Params:
    return model.pose_vjp(params, **{f"d_{n}": cot[n] for n in names})


def directional(derivs, cot, names) -> float:
    index = {"vertices": 0, "joints": 1, "keypoints": 2}
    return float(sum(np.sum(cot[n] * derivs[index[n]]) for n in names))


POSES = {
    "random_2_frames": dict(n_frames=2),
    "angles_1e-8": dict(n_frames=1, angle_rad=1e-8),
    "angles_near_pi": dict(n_frames=1, angle_rad=np.pi - 1e-6),
    "angles_zero": dict(n_frames=1, angle_rad=0.0),
}


@pytest.fixture(params=POSES.values(), ids=POSES.keys())
def pose_case(request, model, rng):
    params = random_params(model, rng, **request.param)
    return params, random_cotangents(model, params.n_frames, rng)


def test_vjp_matches_finite_differences_of_pose(model, rng, pose_case):
    params, cot = pose_case
    grads = {key: vjp(model, params, cot, names) for key, names in COTANGENT_SETS.items()}
    failures = []
    for d in directions(model, params, sampled_rotvec_entries(model, params.n_frames, rng)):
        derivs = armo_output_derivative(model, params, d)
        for key, names in COTANGENT_SETS.items():
            fd = directional(derivs, cot, names)
            g = gradient_entry(grads[key], d)
            floor = 1e-6 * max(np.max(np.abs(grads[key].rotvecs)), 1e-3)
            rel = abs(fd - g) / max(abs(fd), abs(g), floor)
            if rel > 1e-6:
                failures.append(f"{d.name} [{key}]: vjp {g:.12e} vs fd {fd:.12e} (rel {rel:.1e})")
    assert not failures, "\n".join(failures)


def test_vjp_matches_complex_step_gradient_of_numpy_reference(model, pose_case):
    params, cot = pose_case
    grads = {key: vjp(model, params, cot, names) for key, names in COTANGENT_SETS.items()}
    failures = []
    for d in directions(model, params, all_free_rotvec_entries(model, params.n_frames)):
        derivs = reference_output_derivative(model, params, d)
        for key, names in COTANGENT_SETS.items():
            want = directional(derivs, cot, names)
            got = gradient_entry(grads[key], d)
            scale = max(abs(want), 1e-3 * np.max(np.abs(grads[key].rotvecs)), 1e-12)
            if abs(got - want) > 1e-9 * scale:
                failures.append(f"{d.name} [{key}]: vjp {got:.15e} vs complex step {want:.15e}")
    assert not failures, "\n".join(failures)


def test_frozen_components_and_fixed_bone_scales_get_exactly_zero_gradient(model, pose_case):
    params, cot = pose_case
    grad = vjp(model, params, cot, COTANGENT_SETS["all"])
    frozen = np.broadcast_to(~model.dof_masks, grad.rotvecs.shape)
    assert frozen.any()
    assert np.all(grad.rotvecs[frozen] == 0.0)
    assert np.all(grad.rotvecs[~frozen] != 0.0), "every free component moves something"
    fixed = model.bone_group_index < 0
    assert np.all(grad.bone_scales[fixed] == 0.0)


def test_bone_scale_gradient_is_shared_by_every_member_of_a_group(model, pose_case):
    params, cot = pose_case
    grad = vjp(model, params, cot, COTANGENT_SETS["all"])
    groups = model.bone_group_index
    for g in range(int(groups.max()) + 1):
        members = grad.bone_scales[groups == g]
        assert np.all(members == members[0]), f"group {g}: {members}"
        assert members[0] != 0.0


def test_vjp_is_linear_in_the_cotangents(model, pose_case):
    params, cot = pose_case
    parts = [vjp(model, params, cot, (n,)) for n in ("vertices", "joints", "keypoints")]
    total = vjp(model, params, cot, COTANGENT_SETS["all"])
    for field in ("bone_scales", "rotvecs", "translations", "scale"):
        summed = sum(np.asarray(getattr(p, field)) for p in parts)
        np.testing.assert_allclose(getattr(total, field), summed, rtol=1e-12, atol=1e-12, err_msg=field)


def test_vjp_without_cotangents_is_zero(model, rng):
    params = random_params(model, rng, n_frames=2)
    grad = model.pose_vjp(params)
    assert np.all(grad.rotvecs == 0) and np.all(grad.bone_scales == 0)
    assert np.all(grad.translations == 0) and grad.scale == 0
    assert grad.rotvecs.shape == params.rotvecs.shape

"""The Levenberg–Marquardt solver of the shape and pose stages (``FitOptions(solver="lm")``)
against Adam on a small synthetic session: lower objectives, no worse joints, converged phases,
bounds held."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest

import armo
import armo.synth
from armo.convergence import convergence_of


@pytest.fixture(scope="module")
def session():
    return armo.synth.make_session(n_frames=40, seed=5)


@pytest.fixture(scope="module")
def fits(session):
    base = armo.FitOptions(n_threads=2, shape_frames=20, batch_size=20, batch_overlap=4)
    options = {"adam": base, "lm": base.replace(solver="lm"), "lm shape": base.replace(shape_solver="lm")}
    return {name: (o, armo.fit(session.model, session.cameras, keypoints=session.keypoints, points=session.points, options=o))
            for name, o in options.items()}


def test_lm_reaches_a_lower_objective_and_no_worse_joints_than_adam(session, fits) -> None:
    objective = armo.Objective(session.model, session.cameras, keypoints=session.keypoints, points=session.points,
                               options=fits["adam"][0])
    value = {s: objective.evaluate(r.params).value for s, (_, r) in fits.items()}
    error_mm = {s: float(np.linalg.norm(r.joints - session.truth_joints, axis=-1).mean() * 1e3) for s, (_, r) in fits.items()}
    # The shape stage is Adam in both, with the same seed: the shapes are identical.
    np.testing.assert_array_equal(fits["adam"][1].params.bone_scales, fits["lm"][1].params.bone_scales)
    assert value["lm"] <= value["adam"] * (1 + 1e-3), value
    assert error_mm["lm"] <= 1.1 * error_mm["adam"], error_mm


def test_lm_shape_stage_reaches_a_lower_objective_on_the_same_frames(session, fits) -> None:
    # Same seed, same shape frames, same weights: the shape stage's last losses compare directly.
    last = {s: [h for h in r.history if h.stage == "shape"][-1].total[-1] for s, (_, r) in fits.items()}
    assert last["lm shape"] < last["adam"], last
    options, result = fits["lm shape"]
    shape = [c for c in convergence_of(result.history, asdict(options)) if c.stage == "shape"]
    assert shape and all(c.iterations < c.cap for c in shape), shape
    # Below the cap, converged unless the verdict found a lower L (then every frame of the
    # shape stage stalled: they are solved together); either way the verdict is recorded.
    assert all(c.converged == (c.stalled_frames == 0) for c in shape), shape
    assert all(c.stalled_frames in (0, options.shape_frames) for c in shape), shape
    assert all(np.isfinite(c.descent_left) and c.descent_left >= 0 for c in shape), shape
    for h in (h for h in result.history if h.stage == "shape"):
        np.testing.assert_array_equal(h.stalled_positions, np.arange(int(h.stalled_frames[-1])))
    lower, upper = (np.asarray(b) for b in session.model.bone_scale_bounds)  # (J,) each
    assert np.all(result.params.bone_scales >= lower) and np.all(result.params.bone_scales <= upper)


def test_lm_pose_phases_converge_before_their_caps_with_gradient_norms(fits) -> None:
    options, result = fits["lm"]
    pose = [c for c in convergence_of(result.history, asdict(options)) if c.stage == "pose"]
    assert pose and all(c.converged for c in pose), pose
    assert all(c.iterations < c.cap for c in pose)
    assert all(np.isfinite(c.gradient_norm) and c.gradient_norm >= 0 for c in pose)
    # Far fewer iterations than Adam's for the same batches.
    adam = [c for c in convergence_of(fits["adam"][1].history, asdict(fits["adam"][0])) if c.stage == "pose"]
    assert sum(c.iterations for c in pose) < 0.5 * sum(c.iterations for c in adam)


def test_lm_holds_rotations_within_their_bounds(session, fits) -> None:
    _, result = fits["lm"]
    lower, upper = (np.asarray(b) for b in session.model.rotvec_bounds)  # (J, 3) each, radians
    free = np.asarray(session.model.dof_masks, dtype=bool)
    rotvecs = result.params.rotvecs
    assert np.all(rotvecs[:, free] >= lower[free]) and np.all(rotvecs[:, free] <= upper[free])


def test_without_the_temporal_term_lm_fits_each_frame_the_same_whatever_batch_holds_it(session) -> None:
    # Nothing couples the frames: each is solved on its own, so how frames are batched cannot
    # change a bit of the result; where batches overlap, the join's blend of two equal copies
    # rounds (within an ulp or two).
    base = armo.FitOptions(n_threads=2, shape_frames=20, temporal_weight=0.0, solver="lm")
    whole, apart, overlapping = (
        armo.fit(session.model, session.cameras, keypoints=session.keypoints, points=session.points,
                 options=base.replace(batch_size=size, batch_overlap=overlap))
        for size, overlap in ((40, 0), (15, 0), (13, 4)))
    assert len({h.batch for h in apart.history if h.stage == "pose"}) == 3
    np.testing.assert_array_equal(whole.params.bone_scales, apart.params.bone_scales)
    np.testing.assert_array_equal(whole.params.rotvecs, apart.params.rotvecs)
    np.testing.assert_array_equal(whole.params.translations, apart.params.translations)
    np.testing.assert_allclose(overlapping.params.rotvecs, whole.params.rotvecs, rtol=0, atol=1e-15)
    np.testing.assert_allclose(overlapping.params.translations, whole.params.translations, rtol=0, atol=1e-15)

"""Posing and its gradient do not depend on the thread count or on how frames are batched."""

from __future__ import annotations

import numpy as np

from sampling import random_params

N_FRAMES = 12


def cotangents(model, n_frames, rng):
    return dict(
        d_vertices=rng.normal(size=(n_frames, model.n_vertices, 3)),
        d_joints=rng.normal(size=(n_frames, model.n_joints, 3)),
        d_keypoints=rng.normal(size=(n_frames, model.n_keypoints, 3)),
    )


def test_pose_is_identical_for_one_and_two_threads(model, rng):
    params = random_params(model, rng, n_frames=N_FRAMES)
    one = model.pose(params, n_threads=1)
    two = model.pose(params, n_threads=2)
    default = model.pose(params)
    for a, b, c in zip(one, two, default):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)


def test_pose_vjp_is_identical_for_one_and_two_threads(model, rng):
    params = random_params(model, rng, n_frames=N_FRAMES)
    cot = cotangents(model, N_FRAMES, rng)
    one = model.pose_vjp(params, **cot, n_threads=1)
    two = model.pose_vjp(params, **cot, n_threads=2)
    assert one == two  # Params.__eq__ compares every array exactly
    assert one.scale != 0.0


def test_posing_many_frames_equals_posing_each_frame_alone(model, rng):
    params = random_params(model, rng, n_frames=N_FRAMES)
    batch = model.pose(params)
    for t in range(N_FRAMES):
        alone = model.pose(params.frames(t, t + 1))
        for a, b in zip(batch, alone):
            np.testing.assert_array_equal(a[t : t + 1], b)


def test_vjp_of_many_frames_equals_the_sum_of_single_frame_vjps(model, rng):
    params = random_params(model, rng, n_frames=N_FRAMES)
    cot = cotangents(model, N_FRAMES, rng)
    batch = model.pose_vjp(params, **cot)
    bone_scales = np.zeros(model.n_joints)
    scale = 0.0
    for t in range(N_FRAMES):
        alone = model.pose_vjp(params.frames(t, t + 1), **{k: v[t : t + 1] for k, v in cot.items()})
        np.testing.assert_array_equal(batch.rotvecs[t], alone.rotvecs[0])
        np.testing.assert_array_equal(batch.translations[t], alone.translations[0])
        bone_scales += alone.bone_scales
        scale += alone.scale
    # shared parameters: summed over frames (possibly in another order than ours)
    np.testing.assert_allclose(batch.bone_scales, bone_scales, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(batch.scale, scale, rtol=1e-12)


def test_zero_frames_pose_to_empty_arrays(model):
    posed = model.pose(model.rest_params(0))
    assert posed.vertices.shape == (0, model.n_vertices, 3)
    assert posed.joints.shape == (0, model.n_joints, 3)
    assert posed.keypoints.shape == (0, model.n_keypoints, 3)

"""armo's posing equals an independent NumPy implementation of the model equations."""

from __future__ import annotations

import numpy as np
import pytest

import armo
from numpy_reference import pose_reference
from sampling import random_params

ANGLES_RAD = {
    "zero": 0.0,
    "tiny_1e-8": 1e-8,
    "small_1e-4": 1e-4,
    "series_boundary_0.1": 0.1,
    "moderate_1.3": 1.3,
    "near_pi_minus_1e-7": np.pi - 1e-7,
    "pi": np.pi,
    "just_past_pi": np.pi + 1e-3,
}


def assert_pose_matches_reference(model: armo.BodyModel, params: armo.Params, tol: float = 1e-10) -> None:
    posed = model.pose(params)
    ref = pose_reference(model, params.bone_scales, params.rotvecs, params.translations, params.scale)
    for name, got, want in zip(("vertices", "joints", "keypoints"), posed, ref):
        assert got.shape == want.shape, name
        err = np.max(np.abs(got - want))
        assert err < tol, f"{name}: max |armo − reference| = {err:.3e}"


def test_random_poses_match_numpy_reference(model, rng):
    params = random_params(model, rng, n_frames=4)
    assert_pose_matches_reference(model, params)


@pytest.mark.parametrize("angle_rad", ANGLES_RAD.values(), ids=ANGLES_RAD.keys())
def test_poses_at_special_angles_match_numpy_reference(model, rng, angle_rad):
    params = random_params(model, rng, n_frames=2, angle_rad=angle_rad)
    assert_pose_matches_reference(model, params)


def test_large_rotations_match_numpy_reference(model, rng):
    params = random_params(model, rng, n_frames=2, rotvec_spread_rad=3.0)
    assert_pose_matches_reference(model, params)


def test_rest_params_give_rest_vertices_and_joint_positions(model):
    posed = model.pose(model.rest_params(2))
    np.testing.assert_allclose(posed.vertices, np.broadcast_to(model.rest_vertices, posed.vertices.shape), rtol=0, atol=1e-12)
    np.testing.assert_allclose(posed.joints, np.broadcast_to(model.rest_joint_positions, posed.joints.shape), rtol=0, atol=1e-12)


def test_rest_joint_positions_follow_from_rest_offsets_and_rotations(model):
    ref = pose_reference(model, np.ones(model.n_joints), np.zeros((1, model.n_joints, 3)), np.zeros((1, 3)), 1.0)
    np.testing.assert_allclose(ref[1][0], model.rest_joint_positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ref[0][0], model.rest_vertices, rtol=0, atol=1e-12)


def test_keypoints_are_centroids_of_their_posed_vertex_sets(model, rng):
    params = random_params(model, rng, n_frames=3)
    posed = model.pose(params)
    assert any(k.vertices for k in model.keypoints)
    for i, k in enumerate(model.keypoints):
        if k.vertices is not None:
            want = posed.vertices[:, list(k.vertices)].mean(axis=1)
        else:
            want = posed.joints[:, model.joint_index(k.joint)]
        np.testing.assert_allclose(posed.keypoints[:, i], want, rtol=0, atol=1e-12, err_msg=k.name)


def test_keypoints_alone_equal_keypoints_with_the_mesh(model, rng):
    params = random_params(model, rng, n_frames=2)
    full = model.pose(params)
    alone = model.pose(params, vertices=False, joints=False)
    assert alone.vertices is None and alone.joints is None
    np.testing.assert_allclose(alone.keypoints, full.keypoints, rtol=0, atol=1e-13)


def test_frozen_components_and_fixed_bone_scales_are_ignored(model, rng):
    params = random_params(model, rng, n_frames=2)
    cleaned = params.replace(
        rotvecs=params.rotvecs * model.dof_masks,
        bone_scales=np.where(model.bone_group_index >= 0, params.bone_scales, 1.0),
    )
    assert not np.array_equal(params.rotvecs, cleaned.rotvecs)  # the model does freeze something
    a, b = model.pose(params), model.pose(cleaned)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_scale_and_translation_act_after_skinning(model, rng):
    params = random_params(model, rng, n_frames=1)
    unit = model.pose(params.replace(scale=1.0, translations=np.zeros((1, 3))))
    posed = model.pose(params)
    for x, y in zip(posed, unit):
        np.testing.assert_allclose(x, params.scale * y + params.translations[:, None, :], rtol=0, atol=1e-13)

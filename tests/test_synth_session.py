"""armo.synth: synthetic sessions are shaped, seeded, physically consistent and behave."""

from __future__ import annotations

import numpy as np
import pytest

import armo
import armo.synth as synth
from armo.synth import detections as det
from armo.synth import motion
from armo.synth.depth import rasterize, rasterize_numpy
from armo.synth.rig import uv_sphere_mesh

N_FRAMES = 30


@pytest.fixture(scope="module")
def model() -> armo.BodyModel:
    return armo.BodyModel.load()


@pytest.fixture(scope="module")
def session(model) -> synth.SyntheticSession:
    return synth.make_session(n_frames=N_FRAMES, seed=11, model=model)


@pytest.fixture(scope="module")
def clean_session(model) -> synth.SyntheticSession:
    return synth.make_session(n_frames=8, seed=5, model=model, noise_px=0.0, dropout_rate=0.0, outlier_rate=0.0,
                              occluded_report_fraction=0.0)


def test_shapes_and_units(session, model):
    t, c, k, j = N_FRAMES, 8, model.n_keypoints, model.n_joints
    assert session.keypoints.shape == (t, c, k, 3)
    assert session.detection_kinds.shape == (t, c, k)
    assert session.truth.rotvecs.shape == (t, j, 3)
    assert session.truth_joints.shape == (t, j, 3)
    assert session.truth_keypoints.shape == (t, k, 3)
    assert len(session.points) == t and all(p.ndim == 2 and p.shape[1] == 3 for p in session.points)
    assert all(0 < len(p) <= session.options.max_points_per_frame for p in session.points)
    assert session.truth_vertices(slice(2, 5)).shape == (3, model.n_vertices, 3)
    assert session.truth_vertices(4).shape == (model.n_vertices, 3)
    assert session.fps == 60.0 and len(session.views) == 8
    conf = session.keypoints[..., 2]
    assert np.all((conf >= 0) & (conf <= 1))
    missing = np.isnan(session.keypoints[..., 0])
    assert np.all(conf[missing] == 0) and np.all(np.isnan(session.keypoints[..., 1][missing]))
    # the mouse sits on the treadmill, ~30 cm from every camera
    pelvis = session.truth_joints[:, 0]
    assert np.all(np.abs(np.linalg.norm(pelvis, axis=1) - 0.12) < 0.01)
    for view in session.views:
        assert 0.25 < np.linalg.norm(view.center_in_world_m - pelvis.mean(axis=0)) < 0.38


def test_same_seed_same_session_other_seed_differs(model):
    a = synth.make_session(n_frames=3, seed=2, model=model)
    b = synth.make_session(n_frames=3, seed=2, model=model)
    c = synth.make_session(n_frames=3, seed=3, model=model)
    assert a.truth == b.truth
    np.testing.assert_array_equal(a.keypoints, b.keypoints)
    for p, q in zip(a.points, b.points):
        np.testing.assert_array_equal(p, q)
    assert a.truth != c.truth
    assert not np.allclose(a.views[0].translation_camera_from_world_m, c.views[0].translation_camera_from_world_m)


def test_session_is_frozen(session):
    with pytest.raises(Exception):
        session.fps = 30.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        session.keypoints[0, 0, 0, 0] = 1.0


def test_truth_keypoints_are_the_posed_model_keypoints(session, model):
    posed = model.pose(session.truth)
    np.testing.assert_allclose(session.truth_keypoints, posed.keypoints, atol=1e-12)
    np.testing.assert_allclose(session.truth_joints, posed.joints, atol=1e-12)
    np.testing.assert_allclose(session.truth_vertices(slice(0, 3)), posed.vertices[:3], atol=1e-12)


def test_noiseless_visible_detections_are_the_camera_projections(clean_session):
    s = clean_session
    projected = np.moveaxis(np.asarray(s.cameras.project(s.truth_keypoints)), 0, 1)  # (T, C, K, 2)
    visible = s.detection_kinds == det.VISIBLE
    assert visible.mean() > 0.5
    np.testing.assert_allclose(s.keypoints[..., :2][visible], projected[visible], atol=1e-6)
    assert np.all(np.isnan(s.keypoints[..., 0][~visible]))  # nothing else reported in this setting


def test_occlusion_hides_the_far_eye_from_the_near_side(session, model):
    kinds = session.detection_kinds
    names = [v.name for v in session.views]
    right_eye = model.keypoint_names.index("right_eye")
    behind_left = [i for i, n in enumerate(names) if n.startswith("back_left")]
    front_right = [i for i, n in enumerate(names) if n.startswith("front_right")]
    hidden = np.isin(kinds[:, behind_left, right_eye], (det.HIDDEN_MISSING, det.HIDDEN_REPORTED))
    assert hidden.mean() > 0.9, "the right eye is behind the head seen from the back left"
    seen = kinds[:, front_right, right_eye] == det.VISIBLE
    assert seen.mean() > 0.5, "but the front-right camera sees it"
    # occluded but reported detections have low confidence
    reported = kinds == det.HIDDEN_REPORTED
    assert reported.any()
    hi = session.options.occluded_confidence_range[1]
    assert np.all(session.keypoints[..., 2][reported] <= hi)
    # and occlusion is not everything: most keypoints are visible somewhere
    assert (kinds == det.VISIBLE).mean() > 0.4


def test_outliers_have_high_confidence_and_dropouts_are_missing(model):
    s = synth.make_session(n_frames=4, seed=8, model=model, outlier_rate=0.2, dropout_rate=0.1)
    kinds = s.detection_kinds
    outliers = np.isin(kinds, (det.OUTLIER_RANDOM, det.OUTLIER_SWAPPED))
    assert outliers.mean() > 0.1 and (kinds == det.OUTLIER_SWAPPED).any()
    assert np.all(s.keypoints[..., 2][outliers] >= s.options.outlier_confidence_range[0])
    dropped = kinds == det.DROPOUT
    assert dropped.any() and np.all(np.isnan(s.keypoints[..., 0][dropped]))


def test_point_clouds_lie_on_the_truth_mesh(session):
    from scipy.spatial import cKDTree

    fractions = []
    for t in range(0, N_FRAMES, 5):
        points, labels = session.points[t], session.point_labels[t]
        mouse = points[labels == synth.MOUSE]
        assert len(mouse) > 0.8 * len(points)
        vertices = session.truth_vertices(t)
        distance, _ = cKDTree(vertices).query(mouse)
        fractions.append(np.mean(distance < 0.003))
        # stray points do come from the props, not from the mouse
        stray = points[labels == synth.SPHERE]
        if len(stray):
            assert np.all(np.abs(np.linalg.norm(stray, axis=1) - session.options.sphere_radius_m) < 0.003)
    assert min(fractions) >= 0.95, fractions


def test_clouds_see_only_the_near_side(session):
    # every mouse point faces one of the depth cameras: its nearest vertex normal points back to it
    t = 10
    points, labels = session.points[t], session.point_labels[t]
    mouse = points[labels == synth.MOUSE]
    vertices = session.truth_vertices(t)
    faces = session.model.faces
    face_normals = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    normals = np.zeros_like(vertices)
    for i in range(3):
        np.add.at(normals, faces[:, i], face_normals)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    from scipy.spatial import cKDTree

    _, nearest = cKDTree(vertices).query(mouse)
    centers = np.stack([session.views[c].center_in_world_m for c in session.depth_views])
    facing = np.einsum("pcd,pd->pc", centers[None] - mouse[:, None], normals[nearest]) > 0
    assert facing.any(axis=1).mean() > 0.95


def test_motion_within_bounds_and_frozen_components_zero(session, model):
    lower, upper = model.rotvec_bounds
    r = session.truth.rotvecs
    assert np.all(r >= lower) and np.all(r <= upper)
    assert np.all(r[:, ~model.dof_masks] == 0)
    # smooth: frame-to-frame changes are small
    assert np.abs(np.diff(r, axis=0)).max() < 0.25
    # root: small jitter only
    assert np.ptp(session.truth.translations, axis=0).max() < 0.008
    assert np.abs(r[:, 0]).max() < 0.15


def test_shape_within_bounds_and_shared_within_groups(model):
    for seed in range(5):
        s = synth.make_session(n_frames=1, seed=seed, model=model)
        alpha = s.truth.bone_scales
        lower, upper = model.bone_scale_bounds
        groups = model.bone_group_index
        assert np.all(alpha[groups >= 0] >= lower[groups >= 0]) and np.all(alpha[groups >= 0] <= upper[groups >= 0])
        assert np.all(alpha[groups < 0] == 1.0)
        for g in range(groups.max() + 1):
            assert np.ptp(alpha[groups == g]) == 0.0
        lo, hi = s.options.scale_range
        assert lo <= s.truth.scale <= hi
    assert np.ptp(alpha) > 0.01  # randomised at all


def test_running_gait_has_a_3_to_8_hz_stride(model):
    options = synth.SynthOptions(behaviour_weights=(1.0, 0.0, 0.0))
    m = motion.make_motion(np.random.default_rng(4), model, 600, options)
    assert np.all(m.behaviour == 0)
    hip = m.rotvecs[:, model.joint_index("hip_l"), 1]
    spectrum = np.abs(np.fft.rfft(hip - hip.mean()))
    freqs = np.fft.rfftfreq(len(hip), 1.0 / options.fps)
    peak = freqs[np.argmax(spectrum)]
    assert 3.0 <= peak <= 8.0, peak
    assert abs(peak - np.median(m.stride_frequency_hz)) < 1.5
    # trot: left and right hind limbs in antiphase
    hip_r = m.rotvecs[:, model.joint_index("hip_r"), 1]
    assert np.corrcoef(hip, hip_r)[0, 1] < -0.5


def test_behaviours_all_occur(model):
    m = motion.make_motion(np.random.default_rng(0), model, 3000, synth.SynthOptions())
    assert set(np.unique(m.behaviour)) == {0, 1, 2}


def test_rasterized_sphere_depth_matches_ray_sphere_intersection():
    center, radius = np.array([0.01, -0.02, 0.35]), 0.1
    vertices, faces = uv_sphere_mesh(radius, center_m=tuple(center))
    matrix = np.array([[400.0, 0.0, 319.5], [0.0, 410.0, 239.5], [0.0, 0.0, 1.0]])
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    ray = np.stack([(u - 319.5) / 400.0, (v - 239.5) / 410.0, np.ones(u.shape)], axis=-1)
    a = np.sum(ray**2, axis=-1)
    b = -2.0 * ray @ center
    c = center @ center - radius**2
    disc = b**2 - 4 * a * c
    analytic = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    # pixels well inside the silhouette (the mesh is a polyhedron: its rim differs)
    inner = disc > 0.25 * np.max(disc)
    for render in (rasterize, rasterize_numpy):
        depth, triangle, objects = render(vertices, faces, np.full(len(faces), 7), matrix, (640, 480))
        assert depth.shape == (480, 640)
        np.testing.assert_allclose(depth[inner], analytic[inner], atol=2e-4)
        assert np.all(objects[inner] == 7) and np.all(triangle[inner] >= 0)
        assert np.all(np.isinf(depth[disc < 0])) and np.all(objects[disc < 0] == -1)


def test_unknown_option_is_rejected(model):
    with pytest.raises(TypeError):
        synth.make_session(n_frames=1, model=model, noise=1.0)
    with pytest.raises(ValueError):
        synth.SynthOptions(dropout_rate=2.0)


# ------------------------------------------------------------------------- joint-angle scores
def test_rotation_between_is_the_angle_of_the_relative_rotation() -> None:
    from armo.synth.scoring import rotation_between_deg

    z = np.array([0.0, 0.0, 1.0])
    # Rotations about one axis differ by the difference of their angles; 0.3 rad about x then
    # 0.4 rad about y (orthogonal axes) by the angle of their composition.
    assert rotation_between_deg(0.2 * z, 0.7 * z) == pytest.approx(np.degrees(0.5), abs=1e-9)
    assert rotation_between_deg(np.zeros(3), np.zeros(3)) == pytest.approx(0.0, abs=1e-6)
    assert rotation_between_deg(np.pi * z, -np.pi * z) == pytest.approx(0.0, abs=1e-6), "the same rotation"
    a, b = np.array([0.3, 0.0, 0.0]), np.array([0.0, 0.4, 0.0])
    # cos(angle/2) = cos(0.15) cos(0.2), the scalar part of q_a* q_b for orthogonal axes.
    expected = np.degrees(2 * np.arccos(np.cos(0.15) * np.cos(0.2)))
    assert rotation_between_deg(a, b) == pytest.approx(expected, abs=1e-9)
    assert rotation_between_deg(np.stack([a, a]), np.stack([b, a])).shape == (2,)


def test_bend_angles_are_the_angles_between_consecutive_bones() -> None:
    from armo.synth.scoring import bend_angles_deg

    parents = np.array([-1, 0, 1, 2, 1])  # joint 1 has two children: no bend there
    joints = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 3], [2, 0, 0]]], dtype=float)
    bends = bend_angles_deg(joints, parents)
    assert bends.shape == (1, 5)
    assert np.isnan(bends[0, [0, 1, 3, 4]]).all()
    assert bends[0, 2] == pytest.approx(90.0)
    # A twist: rotating the chain after joint 2 about the bone 1→2 keeps the bend at joint 2.
    twisted = joints.copy()
    twisted[0, 3] = [1, 1 + 0.0, 0] + np.array([3 * np.sin(0.7), 0.0, 3 * np.cos(0.7)])
    assert bend_angles_deg(twisted, parents)[0, 2] == pytest.approx(90.0)


def test_joint_angle_errors_are_zero_at_the_truth_and_grow_with_a_rotation(model) -> None:
    from armo.synth.scoring import joint_angle_errors_deg

    session = synth.make_session(n_frames=3, seed=4, model=model)
    truth = np.asarray(session.truth.rotvecs)
    exact = joint_angle_errors_deg(session, truth, session.truth_joints)
    assert all(v == pytest.approx(0.0, abs=1e-5) for v in exact.values()), exact
    elbow = list(model.joint_names).index("elbow_l")
    parents = np.asarray(model.parents)
    body = [j for j, n in enumerate(model.joint_names) if not n.startswith("tail") and parents[j] >= 0]
    bend_joints = [j for j in body if np.sum(parents == j) == 1]
    assert elbow in bend_joints
    bend_changes = []
    for axis in np.eye(3):
        turned = truth.copy()
        turned[:, elbow] += np.radians(10.0) * axis
        joints = model.pose(session.truth.replace(rotvecs=turned), vertices=False, keypoints=False).joints
        errors = joint_angle_errors_deg(session, turned, joints)
        # Only the elbow's rotation moved: by about 10° (the sum of rotation vectors is not the
        # composition, but close for these angles), over every body joint.
        assert errors["local_rotation_error_mean_deg"] * len(body) == pytest.approx(10.0, rel=0.1)
        assert errors["rotation_angle_error_mean_deg"] <= errors["local_rotation_error_mean_deg"] + 1e-9
        # The bend changes at the elbow alone, and by no more than the rotation.
        bend_changes.append(errors["bend_error_mean_deg"] * len(bend_joints))
        assert bend_changes[-1] <= 10.0 * 1.1
    assert max(bend_changes) > 5.0, bend_changes

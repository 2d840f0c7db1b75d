"""armo.Objective through the Python API: terms, weights, gradient, missing data, and driving it with scipy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

import armo
import armo.synth
from point_mesh_reference import point_mesh_distances

OPTIONS = armo.FitOptions(n_threads=2)
CLEAN = dict(noise_px=0.0, outlier_rate=0.0, dropout_rate=0.0, occluded_report_fraction=0.0,
             depth_noise_per_m=0.0, stray_probability=0.0, mask_jitter=False)


@pytest.fixture(scope="module")
def session():
    """A noisy 6-frame session (detection noise, outliers, dropouts, stray cloud points)."""
    return armo.synth.make_session(n_frames=6, seed=11)


@pytest.fixture(scope="module")
def clean_session():
    """A noise-free 4-frame session: exact detections of visible keypoints, exact surface points."""
    return armo.synth.make_session(n_frames=4, seed=5, **CLEAN)


def make_objective(session, *, keypoints=None, points="session", **weights):
    points = [np.asarray(p) for p in session.points] if isinstance(points, str) else points
    return armo.Objective(session.model, session.cameras,
                          keypoints=session.keypoints if keypoints is None else keypoints,
                          points=points, options=OPTIONS.replace(**weights))


@pytest.fixture(scope="module")
def objective(session):
    return make_objective(session)


def body_joints(model):
    return [j for j, name in enumerate(model.joint_names) if not name.startswith("tail")]


def perturbed(params, model, rng, *, rotvec_rad, translation_m):
    """params with every free rotation component and the translations moved at random."""
    return params.replace(
        rotvecs=params.rotvecs + rotvec_rad * rng.normal(size=params.rotvecs.shape) * model.dof_masks,
        translations=params.translations + translation_m * rng.normal(size=params.translations.shape),
    )


@pytest.fixture(scope="module")
def inside_bounds(session):
    """The truth, slightly perturbed: every penalty inactive, no term at a kink."""
    return perturbed(session.truth, session.model, np.random.default_rng(7), rotvec_rad=0.02, translation_m=1e-3)


@pytest.fixture(scope="module")
def outside_bounds(session, inside_bounds):
    """As ``inside_bounds`` but with bounds violated: a knee rotation past its maximum, the thigh
    group's bone scale above α_max and the lumbar one below α_min."""
    model = session.model
    lo, hi = model.rotvec_bounds
    a_lo, a_hi = model.bone_scale_bounds
    rotvecs = np.array(inside_bounds.rotvecs)
    knee = model.joint_index("knee_l")
    c = int(np.flatnonzero(model.dof_masks[knee])[0])
    rotvecs[:, knee, c] = hi[knee, c] + 0.1
    bone_scales = np.array(inside_bounds.bone_scales)
    thigh = model.bone_group_index == model.bone_group_index[knee]
    bone_scales[thigh] = a_hi[thigh] + 0.05
    lumbar = model.joint_index("spine_lumbar")
    bone_scales[lumbar] = a_lo[lumbar] - 0.05
    return inside_bounds.replace(rotvecs=rotvecs, bone_scales=bone_scales)


def reconstructed_value(e, options):
    """L from the reported unweighted terms (ARCHITECTURE.md, "The objective")."""
    f = e.frame_losses
    per_frame = (options.keypoint_weight * f["keypoints"] + options.point_cloud_weight * f["point_cloud"]
                 + options.rotvec_bounds_weight * f["rotvec_bounds"] + options.rest_pose_weight * f["rest_pose"])
    temporal = options.temporal_weight * e.temporal.mean() if len(e.temporal) else 0.0
    return (per_frame.mean() + temporal + options.bone_scale_bounds_weight * e.bone_scale_bounds
            + options.bone_scale_prior_weight * e.bone_scale_prior)


# ----------------------------------------------------------------------------------- shapes and terms
def test_evaluate_reports_value_gradient_and_every_term_with_documented_shapes(session, objective, inside_bounds):
    model, t = session.model, session.n_frames
    e = objective.evaluate(inside_bounds)
    assert isinstance(e, armo.ObjectiveValue) and isinstance(e.gradient, armo.Params)
    assert np.isfinite(e.value) and e.value > 0
    assert e.gradient.rotvecs.shape == (t, model.n_joints, 3)
    assert e.gradient.translations.shape == (t, 3)
    assert e.gradient.bone_scales.shape == (model.n_joints,)
    assert np.isfinite(e.gradient.scale)
    assert set(e.frame_losses) == set(armo.fitting.FRAME_TERMS) == {"keypoints", "point_cloud", "rotvec_bounds", "rest_pose"}
    for name, values in e.frame_losses.items():
        assert values.shape == (t,), name
        assert np.all(np.isfinite(values)) and np.all(values >= 0), name
    assert e.temporal.shape == (t - 1,) and np.all(e.temporal > 0)
    assert e.bone_scale_bounds == 0.0
    assert objective.value_and_grad(inside_bounds)[0] == e.value


@pytest.mark.parametrize("where", ["inside_bounds", "outside_bounds"])
def test_value_is_the_weighted_sum_of_the_reported_terms(objective, where, request):
    params = request.getfixturevalue(where)
    e = objective.evaluate(params)
    assert e.value == pytest.approx(reconstructed_value(e, OPTIONS), rel=1e-12)
    if where == "outside_bounds":
        assert e.bone_scale_bounds == pytest.approx(0.05 + 0.05, rel=1e-9)  # thigh group counted once
        assert np.all(e.frame_losses["rotvec_bounds"] >= 0.1 - 1e-12)


def test_temporal_term_is_the_norm_of_frame_to_frame_changes(session, objective, inside_bounds):
    e = objective.evaluate(inside_bounds)
    masked = inside_bounds.rotvecs * session.model.dof_masks
    expected = (np.linalg.norm(np.diff(masked, axis=0).reshape(session.n_frames - 1, -1), axis=1)
                + np.linalg.norm(np.diff(inside_bounds.translations, axis=0), axis=1))
    np.testing.assert_allclose(e.temporal, expected, rtol=1e-12)


def test_point_cloud_term_equals_a_brute_force_mean_squared_point_to_mesh_distance(session, inside_bounds):
    points = [np.asarray(p)[::6] for p in session.points]  # every sixth point keeps the brute force quick
    e = make_objective(session, points=points).evaluate(inside_bounds)
    vertices = session.model.pose(inside_bounds.frames(0, 2), joints=False, keypoints=False).vertices
    for t in range(2):
        d = point_mesh_distances(points[t], vertices[t], session.model.faces)
        assert e.frame_losses["point_cloud"][t] == pytest.approx(np.mean(d**2), rel=1e-9)


# ------------------------------------------------------------------------------------------- gradient
def _bone_group(model, name):
    return np.flatnonzero(model.bone_group_index == list(model.bone_groups).index(name))


def _samples(model):
    """(label, kind, index) of the parameters whose derivative is checked."""
    j = model.joint_index
    rot = [(0, 0, 0), (0, 0, 1), (3, 0, 2), (1, j("spine_thoracic"), 1), (2, j("head"), 0),
           (4, j("elbow_l"), int(np.flatnonzero(model.dof_masks[j("elbow_l")])[0])),
           (5, j("knee_r"), int(np.flatnonzero(model.dof_masks[j("knee_r")])[0])),
           (1, j("shoulder_r"), 2), (3, j("hip_l"), 0), (2, j("tail_4"), 2)]
    out = [(f"rotvec[t={t},{model.joint_names[jj]},{c}]", "rotvecs", (t, jj, c)) for t, jj, c in rot]
    out += [(f"translation[t={t},{c}]", "translations", (t, c)) for t, c in [(0, 0), (2, 1), (5, 2)]]
    out += [("scale", "scale", None)]
    out += [(f"bone group {g}", "bone_group", g) for g in ("thigh", "tail_proximal", "lumbar", "upper_arm")]
    return out


STEPS = {"rotvecs": 1e-7, "translations": 1e-8, "scale": 1e-7, "bone_group": 1e-7}


def _shifted(model, params, kind, index, h):
    if kind == "scale":
        return params.replace(scale=params.scale + h)
    if kind == "bone_group":
        bone_scales = np.array(params.bone_scales)
        bone_scales[_bone_group(model, index)] += h
        return params.replace(bone_scales=bone_scales)
    values = np.array(getattr(params, kind))
    values[index] += h
    return params.replace(**{kind: values})


def _analytic(model, gradient, kind, index):
    if kind == "scale":
        return gradient.scale
    if kind == "bone_group":
        members = gradient.bone_scales[_bone_group(model, index)]
        assert np.all(members == members[0]), "every member of a group carries the group's derivative"
        return members[0]
    return getattr(gradient, kind)[index]


@pytest.mark.parametrize("where", ["inside_bounds", "outside_bounds"])
def test_gradient_matches_central_differences_on_rotvecs_translations_scale_and_bone_groups(session, objective, where, request):
    model = session.model
    params = request.getfixturevalue(where)
    gradient = objective.evaluate(params).gradient
    failures, checked = [], 0
    for label, kind, index in _samples(model):
        h = STEPS[kind]
        fd = (objective.evaluate(_shifted(model, params, kind, index, h)).value
              - objective.evaluate(_shifted(model, params, kind, index, -h)).value) / (2 * h)
        analytic = _analytic(model, gradient, kind, index)
        assert analytic != 0.0, label
        checked += 1
        if abs(fd - analytic) > 1e-6 * abs(analytic):
            failures.append(f"{label}: finite differences {fd:.12g}, gradient {analytic:.12g}")
    assert checked == len(_samples(model))
    assert not failures, "\n".join(failures)


def test_frozen_rotation_components_change_nothing_and_get_zero_gradient(session, objective, inside_bounds):
    model = session.model
    frozen = ~model.dof_masks
    assert frozen.any()
    junk = np.random.default_rng(3).uniform(-1, 1, size=inside_bounds.rotvecs.shape) * frozen
    a = objective.evaluate(inside_bounds)
    b = objective.evaluate(inside_bounds.replace(rotvecs=inside_bounds.rotvecs + junk))
    assert b.value == a.value
    assert np.all(b.gradient.rotvecs[:, frozen] == 0.0)


# -------------------------------------------------------------------------------------------- weights
@pytest.mark.parametrize("weight, contribution", [
    ("keypoint_weight", lambda e: e.frame_losses["keypoints"].mean()),
    ("point_cloud_weight", lambda e: e.frame_losses["point_cloud"].mean()),
    ("rest_pose_weight", lambda e: e.frame_losses["rest_pose"].mean()),
    ("rotvec_bounds_weight", lambda e: e.frame_losses["rotvec_bounds"].mean()),
    ("temporal_weight", lambda e: e.temporal.mean()),
    ("bone_scale_bounds_weight", lambda e: e.bone_scale_bounds),
    ("bone_scale_prior_weight", lambda e: e.bone_scale_prior),
])
def test_doubling_a_weight_doubles_its_contribution_to_the_value(session, outside_bounds, weight, contribution):
    w = getattr(OPTIONS, weight)
    once = make_objective(session).evaluate(outside_bounds)
    twice = make_objective(session, **{weight: 2 * w}).evaluate(outside_bounds)
    expected = w * contribution(once)
    assert expected > 1e-3 * once.value, f"{weight}: the term should matter at these parameters"
    assert twice.value - once.value == pytest.approx(expected, rel=1e-9)
    # the gradient is linear in the weight too: twice − once is the term's own gradient
    zero = make_objective(session, **{weight: 0.0}).evaluate(outside_bounds)
    np.testing.assert_allclose(twice.gradient.rotvecs - once.gradient.rotvecs,
                               once.gradient.rotvecs - zero.gradient.rotvecs, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("weight, term", [("keypoint_weight", "keypoints"), ("point_cloud_weight", "point_cloud")])
def test_a_term_with_zero_weight_still_reports_its_unweighted_value(session, inside_bounds, weight, term):
    weighted = make_objective(session).evaluate(inside_bounds).frame_losses[term]
    ablated = make_objective(session, **{weight: 0.0}).evaluate(inside_bounds).frame_losses[term]
    assert np.all(weighted > 0)
    np.testing.assert_allclose(ablated, weighted, rtol=1e-12)


def test_a_gross_outlier_costs_at_most_the_square_of_the_geman_mcclure_scale(session, objective, inside_bounds):
    keypoints = np.array(session.keypoints)
    c, k = 1, session.model.keypoint_names.index("nose")
    keypoints[0, c, k] = (1e6, -1e6, 0.8)
    far = make_objective(session, keypoints=keypoints).evaluate(inside_bounds).frame_losses["keypoints"][0]
    keypoints[0, c, k, 2] = 0.0
    without = make_objective(session, keypoints=keypoints).evaluate(inside_bounds).frame_losses["keypoints"][0]
    s2 = OPTIONS.geman_mcclure_scale_px**2
    assert 0.8 * s2 * 0.999 < far - without <= 0.8 * s2


# ---------------------------------------------------------------------------------------- missing data
def test_nan_position_nan_confidence_and_zero_confidence_are_all_the_same_missing_detection(session, inside_bounds):
    values = []
    for detection in [(np.nan, np.nan, 0.9), (123.0, 45.0, 0.0), (123.0, 45.0, np.nan), (np.nan, 45.0, 1.0)]:
        keypoints = np.array(session.keypoints)
        keypoints[:, 2, 0] = detection
        keypoints[1, 5, :] = detection
        e = make_objective(session, keypoints=keypoints).evaluate(inside_bounds)
        assert np.isfinite(e.value) and np.all(np.isfinite(e.gradient.rotvecs))
        values.append(e.value)
    assert values == [values[0]] * 4
    assert values[0] != make_objective(session).evaluate(inside_bounds).value


def test_a_camera_that_sees_nothing_gives_a_finite_value_equal_to_dropping_its_confidences(session, inside_bounds):
    blind = np.array(session.keypoints)
    blind[:, 3] = np.nan
    zero = np.array(session.keypoints)
    zero[:, 3, :, 2] = 0.0
    a = make_objective(session, keypoints=blind).evaluate(inside_bounds)
    b = make_objective(session, keypoints=zero).evaluate(inside_bounds)
    full = make_objective(session).evaluate(inside_bounds)
    assert np.isfinite(a.value) and np.all(np.isfinite(a.gradient.rotvecs)) and np.isfinite(a.gradient.scale)
    assert a.value == b.value
    assert np.all(a.frame_losses["keypoints"] < full.frame_losses["keypoints"])


def test_empty_point_clouds_give_a_zero_point_cloud_term_and_no_error(session, inside_bounds):
    model, t = session.model, session.n_frames
    empty = make_objective(session, points=[np.zeros((0, 3)) for _ in range(t)]).evaluate(inside_bounds)
    none = make_objective(session, points=None).evaluate(inside_bounds)
    assert np.isfinite(empty.value) and np.all(np.isfinite(empty.gradient.rotvecs))
    assert np.all(empty.frame_losses["point_cloud"] == 0.0)
    assert empty.value == none.value
    # one empty cloud among others: only that frame's term is 0
    mixed_points = [np.asarray(p) for p in session.points]
    mixed_points[2] = np.zeros((0, 3))
    mixed = make_objective(session, points=mixed_points).evaluate(inside_bounds)
    full = make_objective(session).evaluate(inside_bounds)
    assert mixed.frame_losses["point_cloud"][2] == 0.0
    np.testing.assert_array_equal(np.delete(mixed.frame_losses["point_cloud"], 2),
                                  np.delete(full.frame_losses["point_cloud"], 2))
    assert model.n_joints == mixed.gradient.rotvecs.shape[1]


def test_a_frame_with_no_detections_and_no_cloud_is_finite_and_held_only_by_the_regularisers(session, inside_bounds):
    keypoints = np.array(session.keypoints)
    keypoints[3] = np.nan
    points = [np.asarray(p) for p in session.points]
    points[3] = np.zeros((0, 3))
    e = make_objective(session, keypoints=keypoints, points=points).evaluate(inside_bounds)
    assert np.isfinite(e.value)
    assert e.frame_losses["keypoints"][3] == 0.0 and e.frame_losses["point_cloud"][3] == 0.0
    assert np.all(np.isfinite(e.gradient.rotvecs[3])) and np.all(np.isfinite(e.gradient.translations[3]))
    # translations enter only through the data and the temporal term
    no_temporal = make_objective(session, keypoints=keypoints, points=points, temporal_weight=0.0)
    np.testing.assert_array_equal(no_temporal.evaluate(inside_bounds).gradient.translations[3], 0.0)


def test_keypoint_names_reorder_the_keypoints_and_a_subset_leaves_the_rest_missing(session, inside_bounds):
    names = list(session.model.keypoint_names)
    order = np.random.default_rng(2).permutation(len(names))
    shuffled = armo.Objective(session.model, session.cameras, keypoints=session.keypoints[:, :, order],
                              points=list(session.points), options=OPTIONS, keypoint_names=[names[i] for i in order])
    assert shuffled.evaluate(inside_bounds).value == make_objective(session).evaluate(inside_bounds).value
    keep = [i for i in range(len(names)) if names[i] not in ("tail_tip", "left_ear")]
    subset = armo.Objective(session.model, session.cameras, keypoints=session.keypoints[:, :, keep],
                            points=list(session.points), options=OPTIONS, keypoint_names=[names[i] for i in keep])
    dropped = np.array(session.keypoints)
    dropped[:, :, [names.index("tail_tip"), names.index("left_ear")], 2] = 0.0
    assert subset.evaluate(inside_bounds).value == make_objective(session, keypoints=dropped).evaluate(inside_bounds).value


# ------------------------------------------------------------------------------------ truth vs perturbed
def test_on_noise_free_data_the_data_terms_vanish_at_the_truth_and_not_off_it(clean_session):
    objective = make_objective(clean_session)
    at_truth = objective.evaluate(clean_session.truth)
    off = objective.evaluate(perturbed(clean_session.truth, clean_session.model, np.random.default_rng(4),
                                       rotvec_rad=0.05, translation_m=1e-3))
    assert np.all(at_truth.frame_losses["keypoints"] < 1e-12), at_truth.frame_losses["keypoints"]
    assert np.all(at_truth.frame_losses["point_cloud"] < 1e-20), at_truth.frame_losses["point_cloud"]
    assert np.all(at_truth.frame_losses["rotvec_bounds"] == 0.0) and at_truth.bone_scale_bounds == 0.0
    assert np.all(off.frame_losses["keypoints"] > 10.0), off.frame_losses["keypoints"]
    assert np.all(off.frame_losses["point_cloud"] > 1e-7), off.frame_losses["point_cloud"]


def test_on_noisy_data_the_data_terms_at_the_truth_are_well_below_those_of_a_perturbed_pose(session, objective):
    at_truth = objective.evaluate(session.truth)
    off = objective.evaluate(perturbed(session.truth, session.model, np.random.default_rng(4),
                                       rotvec_rad=0.1, translation_m=2e-3))
    ratio_kp = at_truth.frame_losses["keypoints"] / off.frame_losses["keypoints"]
    ratio_pc = at_truth.frame_losses["point_cloud"] / off.frame_losses["point_cloud"]
    assert np.all(ratio_kp < 0.5), f"keypoint term truth/perturbed per frame: {ratio_kp}"
    assert np.all(ratio_pc < 0.8), f"point-cloud term truth/perturbed per frame: {ratio_pc}"
    assert np.all(at_truth.frame_losses["rotvec_bounds"] == 0.0) and at_truth.bone_scale_bounds == 0.0
    assert at_truth.value < 0.5 * off.value


# ------------------------------------------------------------------------------------- another optimiser
def test_scipy_lbfgsb_on_the_pose_of_two_frames_lowers_the_objective_and_recovers_the_body_joints(session):
    model, t_frames, j = session.model, 2, session.model.n_joints
    objective = armo.Objective(model, session.cameras, keypoints=session.keypoints[:t_frames],
                               points=[np.asarray(p)[::7] for p in session.points[:t_frames]], options=OPTIONS)
    truth = session.truth.frames(0, t_frames)
    start = perturbed(truth, model, np.random.default_rng(1), rotvec_rad=0.08, translation_m=3e-3)

    def unpack(x):
        return truth.replace(rotvecs=x[: t_frames * j * 3].reshape(t_frames, j, 3), translations=x[t_frames * j * 3:].reshape(t_frames, 3))

    def value_and_grad(x):
        e = objective.evaluate(unpack(x))
        return e.value, np.concatenate([e.gradient.rotvecs.ravel(), e.gradient.translations.ravel()])

    x0 = np.concatenate([start.rotvecs.ravel(), start.translations.ravel()])
    result = scipy.optimize.minimize(value_and_grad, x0, jac=True, method="L-BFGS-B", options=dict(maxiter=150))
    fitted = unpack(result.x)
    true_joints = model.pose(truth, vertices=False).joints
    body = body_joints(model)

    def body_error_mm(p):
        return 1e3 * np.linalg.norm(model.pose(p, vertices=False).joints[:, body] - true_joints[:, body], axis=-1)

    start_error, fitted_error = body_error_mm(start), body_error_mm(fitted)
    assert result.fun < 0.3 * value_and_grad(x0)[0]
    assert result.fun < 1.1 * objective.evaluate(truth).value
    assert start_error.mean() > 5.0, f"the start should be off: {start_error.mean():.2f} mm"
    assert fitted_error.mean() < 2.0 and fitted_error.max() < 5.0, (
        f"body joints after L-BFGS-B: mean {fitted_error.mean():.2f} mm, max {fitted_error.max():.2f} mm "
        f"(start: mean {start_error.mean():.2f} mm)")

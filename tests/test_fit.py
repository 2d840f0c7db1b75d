"""armo.fit on a small synthetic session: results, accuracy, determinism, batch seams, errors, progress."""

from __future__ import annotations

import copy

import numpy as np
import pytest

import armo
import armo.synth
from point_mesh_reference import point_mesh_distances

N_FRAMES = 60
#: Reduced iterations and points so that one fit of 60 frames takes about a second on two cores.
FAST = armo.FitOptions(shape_frames=10, shape_iterations=(40, 80), pose_iterations=(20, 60),
                       max_points_per_frame=150, n_threads=2)
#: Three pose batches of 20 frames that overlap their neighbours by 5 frames.
BATCHED = FAST.replace(batch_size=20, batch_overlap=5)
BOUNDARIES = (19, 39)  # transitions t → t+1 that cross a batch boundary


@pytest.fixture(scope="module")
def session():
    return armo.synth.make_session(n_frames=N_FRAMES, seed=1)


@pytest.fixture(scope="module")
def fitted(session):
    """``fitted(options, **inputs)``: the fit of the session, each distinct call computed once;
    ``fitted.progress[options]`` holds the progress calls of that fit."""
    cache: dict = {}

    def run(options: armo.FitOptions) -> armo.FitResult:
        if options not in cache:
            calls: list = []
            result = armo.fit(session.model, session.cameras, keypoints=session.keypoints,
                              points=list(session.points), options=options, progress=lambda *a: calls.append(a))
            cache[options] = (result, calls)
        return cache[options][0]

    run.progress = lambda options: cache[options][1]  # type: ignore[attr-defined]
    return run


def body_joints(model):
    return [j for j, name in enumerate(model.joint_names) if not name.startswith("tail")]


def body_error_mm(session, joints):
    """(T, J_body) distance of the non-tail joints from the truth, millimetres."""
    body = body_joints(session.model)
    return 1e3 * np.linalg.norm(joints[:, body] - session.truth_joints[:, body], axis=-1)


def assert_same_params(a: armo.Params, b: armo.Params):
    assert a.scale == b.scale
    np.testing.assert_array_equal(a.bone_scales, b.bone_scales)
    np.testing.assert_array_equal(a.rotvecs, b.rotvecs)
    np.testing.assert_array_equal(a.translations, b.translations)


# ------------------------------------------------------------------------------------------- result
def test_fit_returns_a_result_with_documented_shapes(session, fitted):
    model, t = session.model, N_FRAMES
    r = fitted(FAST)
    assert isinstance(r, armo.FitResult)
    assert r.params.rotvecs.shape == (t, model.n_joints, 3)
    assert r.params.translations.shape == (t, 3) and r.params.bone_scales.shape == (model.n_joints,)
    assert r.joints.shape == (t, model.n_joints, 3) and r.keypoints.shape == (t, model.n_keypoints, 3)
    assert set(r.frame_losses) == {"keypoints", "point_cloud", "rotvec_bounds", "rest_pose"}
    for name, values in r.frame_losses.items():
        assert values.shape == (t,) and np.all(np.isfinite(values)), name
    assert r.temporal.shape == (t - 1,) and np.all(np.isfinite(r.temporal))
    assert r.initial.rotvecs.shape == r.params.rotvecs.shape
    assert set(r.stage_seconds) == {"initialisation", "shape", "pose", "final_terms"} and all(s >= 0 for s in r.stage_seconds.values())
    posed = model.pose(r.params)
    np.testing.assert_array_equal(r.joints, posed.joints)
    np.testing.assert_array_equal(r.keypoints, posed.keypoints)


def test_vertices_are_posed_on_demand_for_the_requested_frames(session, fitted):
    r = fitted(FAST)
    some = r.vertices([3, 41])
    assert some.shape == (2, session.model.n_vertices, 3)
    np.testing.assert_array_equal(some[1], session.model.pose(r.params.frames(41, 42)).vertices[0])
    assert r.vertices(slice(10, 13)).shape == (3, session.model.n_vertices, 3)
    assert r.vertices().shape == (N_FRAMES, session.model.n_vertices, 3)


def test_history_holds_both_phases_of_the_shape_stage_and_of_every_pose_batch(fitted):
    r = fitted(BATCHED)
    entries = [(h.stage, h.batch, h.phase) for h in r.history]
    assert entries == [("shape", 0, 1), ("shape", 0, 2)] + [("pose", b, p) for b in range(3) for p in (1, 2)]
    limits = {("shape", 1): 40, ("shape", 2): 80, ("pose", 1): 20, ("pose", 2): 60}
    for h in r.history:
        assert 1 <= len(h.total) <= limits[h.stage, h.phase]
        assert set(h.terms) == {"keypoints", "point_cloud", "rotvec_bounds", "rest_pose", "temporal", "bone_scale_bounds"}
        assert all(v.shape == h.total.shape for v in h.terms.values())
        assert np.all(np.isfinite(h.total))
        assert h.total[-1] < h.total[0], f"{h.stage} batch {h.batch} phase {h.phase} did not lower its loss"


def test_progress_reports_the_shape_stage_once_and_batches_summing_to_every_frame(fitted):
    for options, n_batches in ((FAST, 1), (BATCHED, 3)):
        fitted(options)
        calls = fitted.progress(options)
        assert calls.count(("shape", 0)) == 1 and calls[0] == ("shape", 0)
        batches = [n for stage, n in calls if stage == "batch"]
        assert len(calls) == 1 + n_batches and len(batches) == n_batches
        assert sum(batches) == N_FRAMES


# ----------------------------------------------------------------------------------------- accuracy
def test_fit_recovers_non_tail_joints_within_3_mm_and_improves_on_the_initialisation(session, fitted):
    r = fitted(FAST)
    fitted_mm = body_error_mm(session, r.joints)
    initial_mm = body_error_mm(session, session.model.pose(r.initial, vertices=False).joints)
    assert fitted_mm.mean() < 3.0, f"mean non-tail joint error {fitted_mm.mean():.2f} mm"
    assert np.median(fitted_mm.mean(axis=1)) < 3.0
    assert fitted_mm.mean() < 0.5 * initial_mm.mean(), (
        f"fit {fitted_mm.mean():.2f} mm vs initialisation {initial_mm.mean():.2f} mm")


def test_the_point_cloud_term_brings_the_mesh_closer_to_the_cloud_at_little_keypoint_cost(session, fitted):
    with_pc, without_pc = fitted(FAST), fitted(FAST.replace(point_cloud_weight=0.0))
    model, frames = session.model, list(range(0, N_FRAMES, 20))

    def mean_mouse_distance_mm(result):
        vertices = result.vertices(frames)
        return 1e3 * np.mean(np.concatenate([
            point_mesh_distances(np.asarray(session.points[t])[session.point_labels[t] == armo.synth.MOUSE][::6],
                                 vertices[i], model.faces)
            for i, t in enumerate(frames)]))

    # every cloud point, stray ones included, through the objective's own exact term
    reference = armo.Objective(model, session.cameras, keypoints=session.keypoints, points=list(session.points), options=FAST)

    def rms_mm(result):
        return 1e3 * np.sqrt(reference.evaluate(result.params).frame_losses["point_cloud"].mean())

    d_on, d_off = mean_mouse_distance_mm(with_pc), mean_mouse_distance_mm(without_pc)
    rms_on, rms_off = rms_mm(with_pc), rms_mm(without_pc)
    kp_on, kp_off = with_pc.frame_losses["keypoints"].mean(), without_pc.frame_losses["keypoints"].mean()
    numbers = (f"mean mouse-point-to-mesh distance {d_on:.3f} mm with the term vs {d_off:.3f} mm without; "
               f"RMS over all points {rms_on:.3f} vs {rms_off:.3f} mm; keypoint loss {kp_on:.1f} vs {kp_off:.1f} px²")
    assert d_on < 0.85 * d_off, numbers
    assert rms_on < rms_off, numbers
    assert abs(kp_on - kp_off) < 0.05 * kp_off, numbers


def test_an_ablated_point_cloud_term_is_still_reported_at_the_result(session, fitted):
    without_pc = fitted(FAST.replace(point_cloud_weight=0.0))
    reference = armo.Objective(session.model, session.cameras, keypoints=session.keypoints,
                               points=list(session.points), options=FAST)
    np.testing.assert_allclose(without_pc.frame_losses["point_cloud"],
                               reference.evaluate(without_pc.params).frame_losses["point_cloud"], rtol=1e-9)


# ------------------------------------------------------------------------------------ determinism
def test_results_are_identical_for_one_and_two_threads(fitted):
    two, one = fitted(BATCHED), fitted(BATCHED.replace(n_threads=1))
    assert_same_params(one.params, two.params)
    assert_same_params(one.initial, two.initial)
    assert one.shape_frames == two.shape_frames
    for name in one.frame_losses:
        np.testing.assert_array_equal(one.frame_losses[name], two.frame_losses[name])
    np.testing.assert_array_equal(one.temporal, two.temporal)


def test_the_same_seed_twice_gives_identical_results(session, fitted):
    first = fitted(BATCHED)
    again = armo.fit(session.model, session.cameras, keypoints=session.keypoints, points=list(session.points),
                     options=BATCHED)
    assert_same_params(first.params, again.params)
    assert first.shape_frames == again.shape_frames
    for a, b in zip(first.history, again.history):
        np.testing.assert_array_equal(a.total, b.total)


def test_a_different_seed_draws_another_sorted_non_contiguous_shape_subset(fitted):
    a, b = fitted(FAST), fitted(FAST.replace(seed=1))
    for frames in (a.shape_frames, b.shape_frames):
        assert len(frames) == FAST.shape_frames == len(set(frames))
        assert list(frames) == sorted(frames) and 0 <= frames[0] and frames[-1] < N_FRAMES
        assert np.any(np.diff(frames) > 1), f"{frames} is one contiguous run"
    assert a.shape_frames != b.shape_frames
    assert not np.array_equal(a.params.bone_scales, b.params.bone_scales)


# ------------------------------------------------------------------------------------------- seams
def _error_change_mm(session, result):
    """(T−1,) per transition: mean over non-tail joints of ‖Δ(fit − truth)‖, mm — the frame-to-frame
    change of the joints with the true motion taken out."""
    body = body_joints(session.model)
    error = result.joints[:, body] - session.truth_joints[:, body]
    return 1e3 * np.linalg.norm(np.diff(error, axis=0), axis=-1).mean(axis=1)


def _deviation_at_boundaries_mm(session, batched, single):
    """Mean over the frames next to the boundaries of the non-tail joints' distance from a
    single-batch fit (which has no seams), mm."""
    body = body_joints(session.model)
    near = [t + d for t in BOUNDARIES for d in (-1, 0, 1, 2)]
    return 1e3 * np.linalg.norm(batched.joints[near][:, body] - single.joints[near][:, body], axis=-1).mean()


def test_batch_boundaries_show_no_bigger_frame_to_frame_change_than_inside_batches(session, fitted):
    r = fitted(BATCHED)
    change = _error_change_mm(session, r)
    raw = 1e3 * np.linalg.norm(np.diff(r.joints[:, body_joints(session.model)], axis=0), axis=-1).mean(axis=1)
    inside = np.delete(change, BOUNDARIES)
    assert change[list(BOUNDARIES)].max() <= inside.max(), (
        f"change at boundaries {change[list(BOUNDARIES)]} mm, inside batches at most {inside.max():.3f} mm")
    assert raw[list(BOUNDARIES)].max() <= np.delete(raw, BOUNDARIES).max()


def test_overlap_joins_batches_as_a_single_batch_would_fit_them_and_a_minimal_overlap_does_measurably_worse(session, fitted):
    # On this session each frame's data pin its pose down so well that the seam of a minimal
    # overlap stays far below the frame-to-frame noise (~1.5 mm), so the metric above cannot tell
    # overlaps apart; the distance from a single-batch fit of the same frames can.
    single = fitted(FAST)  # 60 frames < batch_size: one batch, no seams
    overlap_5 = _deviation_at_boundaries_mm(session, fitted(BATCHED), single)
    overlap_1 = _deviation_at_boundaries_mm(session, fitted(BATCHED.replace(batch_overlap=1)), single)
    numbers = f"distance from the single-batch fit near boundaries: overlap 5 {overlap_5:.4f} mm, overlap 1 {overlap_1:.4f} mm"
    assert overlap_5 < 0.05, numbers
    assert overlap_1 > 3.0 * overlap_5, numbers


def test_zero_overlap_fits_and_shows_a_bigger_seam_than_an_overlap_of_five(session, fitted):
    no_overlap = fitted(BATCHED.replace(batch_overlap=0))
    assert np.all(np.isfinite(no_overlap.params.rotvecs))
    single = fitted(FAST)
    assert (_deviation_at_boundaries_mm(session, no_overlap, single)
            > 3.0 * _deviation_at_boundaries_mm(session, fitted(BATCHED), single))


# ------------------------------------------------------------------------------------ keypoint names
def test_keypoint_names_map_a_reordered_keypoint_array_onto_the_model(session, fitted):
    names = list(session.model.keypoint_names)
    order = np.random.default_rng(5).permutation(len(names))
    shuffled = armo.fit(session.model, session.cameras, keypoints=session.keypoints[:, :, order],
                        points=list(session.points), options=FAST, keypoint_names=[names[i] for i in order])
    assert_same_params(shuffled.params, fitted(FAST).params)


def test_an_unknown_keypoint_name_raises_a_shape_error_naming_it(session):
    names = list(session.model.keypoint_names)
    names[3] = "left_whisker_pad"
    with pytest.raises(armo.ShapeError, match="left_whisker_pad"):
        armo.fit(session.model, session.cameras, keypoints=session.keypoints, options=FAST, keypoint_names=names)
    with pytest.raises(armo.ShapeError, match="13 keypoint names for 14"):
        armo.fit(session.model, session.cameras, keypoints=session.keypoints, options=FAST,
                 keypoint_names=list(session.model.keypoint_names)[:13])


# ---------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("case", ["one camera too few", "one keypoint too few", "no camera axis", "points of 59 frames"])
def test_observations_that_disagree_with_model_or_cameras_raise_shape_error(session, case):
    keypoints, points = np.asarray(session.keypoints), list(session.points)
    if case == "one camera too few":
        keypoints = keypoints[:, 1:]
    elif case == "one keypoint too few":
        keypoints = keypoints[:, :, 1:]
    elif case == "no camera axis":
        keypoints = keypoints[:, 0]
    else:
        points = points[:-1]
    with pytest.raises(armo.ShapeError):
        armo.fit(session.model, session.cameras, keypoints=keypoints, points=points, options=FAST)


def test_nan_in_a_camera_raises_invalid_value_error_naming_the_camera(session):
    camera = session.cameras[3]
    translation = np.array(camera.translation_camera_from_world_m)
    translation[1] = np.nan
    with pytest.raises(armo.InvalidValueError, match=camera.name):
        armo.Camera(camera.name, camera.image_size_px, camera.matrix, camera.distortion,
                    camera.rotvec_camera_from_world, translation)
    # a camera whose checks were bypassed is caught again by the fit itself
    broken = copy.copy(camera)
    object.__setattr__(broken, "translation_camera_from_world_m", translation)
    cameras = armo.CameraGroup([broken if c.name == camera.name else c for c in session.cameras])
    with pytest.raises(armo.InvalidValueError, match=camera.name):
        armo.fit(session.model, cameras, keypoints=session.keypoints, points=list(session.points), options=FAST)


def test_a_diverging_fit_raises_fit_diverged_error_and_returns_nothing(session):
    calls: list = []
    result = None
    with pytest.raises(armo.FitDivergedError, match="learning rate"):
        result = armo.fit(session.model, session.cameras, keypoints=session.keypoints, points=list(session.points),
                          options=FAST.replace(lr_translations_m=1e300), progress=lambda *a: calls.append(a))
    assert result is None and calls == []


def test_a_non_finite_learning_rate_is_rejected_before_fitting(session):
    with pytest.raises(armo.InvalidValueError, match="translations_m"):
        armo.fit(session.model, session.cameras, keypoints=session.keypoints, options=FAST.replace(lr_translations_m=np.inf))


def test_an_exception_in_the_progress_callback_stops_the_fit_and_is_raised(session):
    class Stop(Exception):
        pass

    calls = []

    def stop_after_the_shape_stage(kind, frames):
        calls.append(kind)
        raise Stop("enough")

    with pytest.raises(Stop, match="enough"):
        armo.fit(session.model, session.cameras, keypoints=session.keypoints, points=list(session.points),
                 options=BATCHED, progress=stop_after_the_shape_stage)
    # The shape stage reported, and the batches stopped instead of all reporting.
    assert calls[0] == "shape" and len(calls) < 1 + 3, calls


def test_phases_at_their_cap_are_reported_and_warned_about_naming_the_setting(model) -> None:
    import warnings as warnings_module

    from armo.errors import FitConvergenceWarning

    session = armo.synth.make_session(n_frames=12, seed=2, model=model)
    options = armo.FitOptions(shape_frames=6, shape_iterations=(4, 5), pose_iterations=(3, 200), batch_size=12,
                              early_stop_window=2, relative_tolerance=0.5, n_threads=2)
    with pytest.warns(FitConvergenceWarning) as caught:
        result = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points, options=options)
    messages = [str(w.message) for w in caught if issubclass(w.category, FitConvergenceWarning)]
    assert any("shape_iterations[0]" in m for m in messages) and any("shape_iterations[1]" in m for m in messages)
    assert not any("pose_iterations[1]" in m for m in messages), "a phase that settled is not warned about"
    assert not any("pose_iterations[0]" in m for m in messages), "pose phase 1 is the warm start of a settled phase 2"
    by_phase = {(c.stage, c.phase): c for c in result.convergence}
    assert by_phase[("pose", 1)].iterations == 3 and not by_phase[("pose", 1)].converged, "but it is reported"
    assert by_phase[("shape", 1)].iterations == 4 and not by_phase[("shape", 1)].converged
    assert by_phase[("pose", 2)].converged and by_phase[("pose", 2)].iterations < 200
    assert by_phase[("shape", 2)].cap == 5
    with warnings_module.catch_warnings():
        warnings_module.simplefilter("error", FitConvergenceWarning)
        generous = options.replace(shape_iterations=(300, 300), pose_iterations=(300, 300))
        settled = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points, options=generous)
    assert all(c.converged for c in settled.convergence)


def test_a_stored_fit_warns_like_armo_fit(model, tmp_path) -> None:
    from armo.errors import FitConvergenceWarning
    from armo.results import ArrayObservations, fit_to_store

    session = armo.synth.make_session(n_frames=12, seed=2, model=model)
    options = armo.FitOptions(shape_frames=6, shape_iterations=(4, 5), pose_iterations=(3, 4), batch_size=12, n_threads=2)
    with pytest.warns(FitConvergenceWarning, match=r"pose_iterations\[1\]"):
        fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), tmp_path / "r.h5", options=options)


def test_graduated_robust_rounds_run_first_and_store_like_the_others(model, tmp_path) -> None:
    from armo.errors import InvalidValueError
    from armo.results import ArrayObservations, fit_to_store

    session = armo.synth.make_session(n_frames=12, seed=2, model=model)
    options = armo.FitOptions(shape_frames=6, shape_iterations=(4, 5), pose_iterations=(3, 4), batch_size=12, n_threads=2,
                              shape_robust_scales_px=(80.0, 40.0))
    result = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points, options=options)
    shape = [(h.batch, h.phase) for h in result.history if h.stage == "shape"]
    assert shape == [(0, 1), (0, 2), (1, 1), (1, 2), (2, 1), (2, 2)]
    plain = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points,
                     options=options.replace(shape_robust_scales_px=()))
    assert result.params.bone_scales.tolist() != plain.params.bone_scales.tolist(), "the wide rounds change the shape"
    stored = fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), tmp_path / "r.h5",
                          options=options)
    assert stored.params() == result.params
    for bad in ((0.0,), (float("nan"),), (-5.0,), "80"):
        with pytest.raises(InvalidValueError, match="shape_robust_scales_px"):
            armo.FitOptions(shape_robust_scales_px=bad)

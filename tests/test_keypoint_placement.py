"""Keypoints placed from the data (issue 8 §2): offsets estimated by the shape stage, the
rules that switch it on, and the placement saved with a model, a keypoint file and results."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import armo
from armo.errors import InvalidValueError, ShapeError
from armo.synth import make_session

#: Known offsets, metres: each keypoint moved ~3 mm per axis off the model's definition.
TRUE_OFFSET_SD_M = 0.003


@pytest.fixture(scope="module")
def displaced(model):
    """A synthetic session whose keypoints sit at known offsets from the model's definitions,
    as a lab's would: the observations come from the displaced model, the fit gets the plain one."""
    offsets = np.random.default_rng(1).normal(0.0, TRUE_OFFSET_SD_M, (model.n_keypoints, 3))
    session = make_session(200, seed=3, model=model.with_keypoint_offsets(offsets))
    return offsets, session


def test_the_shape_stage_recovers_known_keypoint_offsets(model, displaced) -> None:
    offsets, session = displaced
    options = armo.FitOptions(n_threads=2)
    fixed = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points,
                     options=options.replace(place_keypoints=False))
    placed = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points,
                      options=options.replace(place_keypoints=True))
    assert np.array_equal(fixed.keypoint_offsets, np.zeros_like(offsets)), "held fixed means no offsets"
    error_m = np.linalg.norm(placed.keypoint_offsets - offsets, axis=1)
    size_m = np.linalg.norm(offsets, axis=1)
    # Measured (2026-12-16): 1.07 mm median, 1.31 mm mean offset error against 4.2 mm offsets.
    assert np.median(error_m) < 0.4 * np.median(size_m), (error_m, size_m)
    assert error_m.mean() < 0.45 * size_m.mean(), (error_m.mean(), size_m.mean())
    # Placing the keypoints makes the skeleton follow the truth better (measured 3.25 → 1.76 mm).
    joint_error = {name: np.linalg.norm(r.joints - session.truth_joints, axis=-1).mean()
                   for name, r in (("fixed", fixed), ("placed", placed))}
    assert joint_error["placed"] < 0.7 * joint_error["fixed"], joint_error
    # The result's model carries the placement, and poses the result's keypoints.
    assert np.array_equal(placed.model.keypoint_offsets_m, placed.keypoint_offsets)
    posed = placed.model.pose(placed.params, vertices=False).keypoints
    assert np.array_equal(posed, placed.keypoints)
    assert placed.options.place_keypoints is True


def test_placement_is_on_for_a_labs_keypoint_set_and_off_for_the_models_own(model) -> None:
    assert armo.FitOptions().place_keypoints is None
    assert armo.FitOptions().for_model(model).place_keypoints is False
    assert armo.FitOptions().for_model(model, mapped_keypoints=True).place_keypoints is True
    lab = model.with_keypoints([kp.entry() for kp in model.keypoints[:5]])
    assert lab.keypoints_replaced and not model.keypoints_replaced
    assert armo.FitOptions().for_model(lab).place_keypoints is True
    assert armo.FitOptions(place_keypoints=False).for_model(lab).place_keypoints is False, "can be held fixed"
    with pytest.raises(InvalidValueError, match="place_keypoints"):
        armo.FitOptions(place_keypoints="yes")  # type: ignore[arg-type]


def test_a_placement_written_as_a_keypoint_file_starts_the_next_session(model, tmp_path: Path) -> None:
    offsets = np.random.default_rng(2).normal(0.0, 0.002, (model.n_keypoints, 3))
    placed = model.with_keypoint_offsets(offsets)
    assert np.array_equal(placed.keypoint_offsets_m, offsets)
    placed.write_keypoints(tmp_path / "lab.json")
    entries = json.loads((tmp_path / "lab.json").read_text())["keypoints"]
    assert [e["name"] for e in entries] == list(model.keypoint_names)
    assert all(len(e["offset_m"]) == 3 for e in entries)
    again = armo.BodyModel.load().with_keypoints(tmp_path / "lab.json")
    assert np.array_equal(again.keypoint_offsets_m, offsets), "JSON keeps every bit"
    params = armo.Params(np.ones(model.n_joints), np.zeros((1, model.n_joints, 3)), np.zeros((1, 3)), 1.0)
    assert np.array_equal(again.pose(params).keypoints, placed.pose(params).keypoints)
    assert not np.allclose(model.pose(params).keypoints, placed.pose(params).keypoints)
    # A saved model keeps its placement too.
    placed.save(tmp_path / "lab.glb")
    assert np.array_equal(armo.BodyModel.load(tmp_path / "lab.glb").keypoint_offsets_m, offsets)
    # Offsets add up, each keypoint carried by its bone.
    twice = placed.with_keypoint_offsets(offsets)
    assert np.allclose(twice.keypoint_offsets_m, 2 * offsets, rtol=0, atol=1e-18)
    assert twice.keypoint_carriers == model.keypoint_carriers


def test_bad_offsets_are_errors_that_name_the_keypoint(model) -> None:
    with pytest.raises(ShapeError, match=r"\(K=14, 3\)"):
        model.with_keypoint_offsets(np.zeros((3, 3)))
    far = np.zeros((model.n_keypoints, 3))
    far[1, 0] = 2.0
    with pytest.raises(armo.errors.ArmoError, match=model.keypoint_names[1]):
        model.with_keypoint_offsets(far)
    with pytest.raises(armo.errors.ArmoError, match="offset_m"):
        model.with_keypoints([{"name": "x", "joint": model.joint_names[1], "offset_m": [float("nan"), 0, 0]}])


def test_a_stored_fit_saves_the_placement_with_its_results(model, displaced, tmp_path: Path) -> None:
    from armo.results.stored_fit import ArrayObservations, fit_to_store

    offsets, session = displaced
    options = armo.FitOptions(n_threads=2, place_keypoints=True, shape_iterations=(40, 80), pose_iterations=(10, 40))
    results = fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), tmp_path / "fit.h5",
                           options=options)
    expected = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points, options=options)
    assert np.array_equal(results.model.keypoint_offsets_m, expected.keypoint_offsets)
    assert results.params() == expected.params
    assert np.array_equal(results.keypoints(), expected.keypoints)
    # Read again, the results still hold the placed model.
    again = armo.load_results(tmp_path / "fit.h5")
    assert np.array_equal(again.model.keypoint_offsets_m, expected.keypoint_offsets)


def test_a_keypoint_placed_far_from_its_definition_is_warned_about(model) -> None:
    from armo.report.fit_warnings import PLACEMENT_WARNING_M, keypoint_placement_warnings

    offsets = np.zeros((model.n_keypoints, 3))
    offsets[3] = [0.0, 0.0, 0.9 * PLACEMENT_WARNING_M]
    assert keypoint_placement_warnings(model.with_keypoint_offsets(offsets), shape_frame_numbers=np.arange(3)) == []
    offsets[3, 0] = PLACEMENT_WARNING_M
    (found,) = keypoint_placement_warnings(model.with_keypoint_offsets(offsets), shape_frame_numbers=np.arange(3))
    assert found.kind == "keypoint_placement"
    assert repr(model.keypoint_names[3]) in found.message and "mm from its definition" in found.message
    assert repr(model.keypoint_carriers[3]) in found.message


def test_bounds_are_held_exactly_where_the_data_pull_beyond_them(model) -> None:
    # Keypoints of a mouse whose thighs are twice the model's upper bound and whose neck turns
    # past its bound: the fit must stop at the bounds, never overrun them (issue 8 §1).
    session = make_session(40, seed=2)
    truth = session.truth
    lower, upper = model.bone_scale_bounds
    thigh = [model.joint_index(n) for n in model.bone_groups["thigh"]]
    bone_scales = truth.bone_scales.copy()
    bone_scales[thigh] = 2.0 * upper[thigh]
    rotvecs = truth.rotvecs.copy()
    neck = model.joint_index("neck")
    rotvecs[:, neck, 2] = 1.6 * model.rotvec_bounds[1][neck, 2]
    posed = model.pose(truth.replace(bone_scales=bone_scales, rotvecs=rotvecs), vertices=False).keypoints
    pixels = session.cameras.project(posed)  # (C, T, K, 2)
    keypoints = np.concatenate([np.moveaxis(pixels, 0, 1), np.ones(pixels.shape[:-1])[..., None].swapaxes(0, 1)], axis=-1)
    result = armo.fit(model, session.cameras, keypoints=keypoints,
                      options=armo.FitOptions(n_threads=2, shape_iterations=(60, 400), pose_iterations=(20, 80)))
    alpha = result.params.bone_scales
    assert (alpha >= lower).all() and (alpha <= upper).all(), "bone scales within their bounds"
    assert alpha[thigh].max() > 0.98 * upper[thigh].max(), ("pulled to the bound", alpha[thigh])
    low, high = model.rotvec_bounds
    free = model.dof_masks
    assert ((result.params.rotvecs >= low) | ~free).all() and ((result.params.rotvecs <= high) | ~free).all()

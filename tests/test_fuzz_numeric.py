"""Fuzzing the numeric entry points (issue 9, §7; docs/fuzzing.md) with arrays of random shapes,
dtypes and values (NaN, ±inf, 1e300, huge and negative sizes): each either returns finite results
of the documented shapes or raises an armo error, ``ValueError`` or ``TypeError`` (NumPy's
conversion of a text or object array), never another error, a crash or a hang.

These run in this process: the native core turns panics into errors (test_hardening), and the
arrays are small, so a crash here is itself the finding.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import armo
from fuzz_mutations import FUZZ

# warnings about units and overflow are answers too: the property is about errors
pytestmark = pytest.mark.filterwarnings("ignore::armo.errors.UnitWarning", "ignore::armo.errors.FitConvergenceWarning", "ignore::RuntimeWarning")

#: What a numeric entry point may raise on bad input.
ALLOWED = (armo.ArmoError, ValueError, TypeError)
VALUES = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.sampled_from([0.0, -0.0, 1e300, -1e300, 1e-300, 1e6, 3.2])
DTYPES = st.sampled_from([np.float64, np.float32, np.int64, np.int8, np.bool_, np.complex128, np.uint16])
TINY_FIT = dict(shape_frames=2, shape_iterations=(2, 2), pose_iterations=(2, 2), n_threads=1)


@st.composite
def arrays_near(draw, shape: tuple[int, ...], *, elements=VALUES, bend_shape: bool = True) -> object:
    """An array of about ``shape`` (one axis changed, dropped or added one time in three), of a
    random dtype, with random values; sometimes a nested list or a text array instead."""
    if bend_shape and draw(st.integers(0, 2)) == 0:
        shape = list(shape)
        kind = draw(st.sampled_from(["change", "drop", "add"]))
        axis = draw(st.integers(0, max(len(shape) - 1, 0)))
        if kind == "change" and shape:
            shape[axis] = draw(st.integers(0, 5))
        elif kind == "drop" and shape:
            del shape[axis]
        else:
            shape.insert(axis, draw(st.integers(0, 3)))
        shape = tuple(shape)
    values = draw(hnp.arrays(np.float64, shape, elements=elements))
    form = draw(st.sampled_from(["array", "array", "dtype", "list", "text"]))
    if form == "dtype":
        with np.errstate(all="ignore"):
            return np.nan_to_num(values, nan=0, posinf=0, neginf=0).astype(draw(DTYPES))
    if form == "list":
        return values.tolist()
    if form == "text":
        return values.astype(str)
    return values


def allowed_or_finite(call, *outputs_of) -> None:
    """Runs ``call``; an allowed error passes, a result must be finite where ``outputs_of`` says."""
    try:
        result = call()
    except ALLOWED:
        return
    for pick in outputs_of:
        value = pick(result)
        if value is not None:
            assert np.all(np.isfinite(value)), f"non-finite output {value!r}"


@pytest.fixture(scope="module")
def session(model: armo.BodyModel):
    from armo.synth import make_session

    return make_session(n_frames=2, seed=6, model=model)


@FUZZ
@given(data=st.data())
def test_pose_returns_finite_points_or_an_error(model: armo.BodyModel, data) -> None:
    t, j = data.draw(st.integers(0, 3)), model.n_joints
    finite = st.floats(-1e7, 1e7, allow_nan=False) | VALUES
    try:
        params = armo.Params(
            bone_scales=data.draw(arrays_near((j,), elements=st.floats(0.1, 3) | VALUES)),
            rotvecs=data.draw(arrays_near((t, j, 3), elements=finite)),
            translations=data.draw(arrays_near((t, 3), elements=finite)),
            scale=data.draw(VALUES | st.floats(0.1, 3)),
        )
    except ALLOWED:
        return
    flags = {name: data.draw(st.booleans()) for name in ("vertices", "joints", "keypoints")}
    threads = data.draw(st.sampled_from([None, 1, 2, 0, -1, 10**6]))
    allowed_or_finite(lambda: model.pose(params, n_threads=threads, **flags),
                      lambda r: r.vertices, lambda r: r.joints, lambda r: r.keypoints)


@FUZZ
@given(data=st.data())
def test_project_and_triangulate_return_arrays_or_an_error(session, data) -> None:
    cameras = session.cameras
    points = data.draw(arrays_near((data.draw(st.integers(0, 4)), 3)))
    try:
        pixels = cameras.project(points)
    except ALLOWED:
        pixels = None
    if pixels is not None:
        assert pixels.shape == (len(cameras),) + np.shape(points)[:-1] + (2,)
    observations = data.draw(arrays_near((data.draw(st.integers(0, 2)), len(cameras), data.draw(st.integers(0, 3)), 3)))
    threshold = data.draw(st.sampled_from([15.0, 0.0, -1.0, float("nan"), float("inf"), 1e300]))
    try:
        triangulation = cameras.triangulate_with_errors(observations, threshold_px=threshold)
    except ALLOWED:
        return
    shape = np.shape(observations)  # (T, C, K, 3), or (C, K, 3) for one frame
    expected = (shape[0], shape[2], 3) if len(shape) == 4 else (shape[1], 3)
    assert np.shape(triangulation.points) == expected


@FUZZ
@given(data=st.data())
def test_clean_cloud_returns_a_cloud_or_an_error(session, data) -> None:
    from armo.point_clouds import clean_cloud

    cameras = list(session.cameras)[: data.draw(st.integers(1, 3))]
    per_camera = [data.draw(arrays_near((data.draw(st.integers(0, 40)), 3), elements=st.floats(-1, 1) | VALUES)) for _ in cameras]
    if data.draw(st.booleans()):
        per_camera = per_camera[:-1]
    options = {
        "voxel_m": data.draw(st.sampled_from([0.002, 0.0, -1.0, float("nan"), 1e300, 1e-300])),
        "max_points": data.draw(st.sampled_from([5000, 0, 1, -5, None])),
        "outlier_k": data.draw(st.sampled_from([10, 0, 1, -1, 10**9])),
        "pre_voxel_m": data.draw(st.sampled_from([0.001, None, 0.0, float("inf")])),
    }
    allowed_or_finite(lambda: clean_cloud(per_camera, cameras, **options), lambda r: r.points)


@FUZZ
@given(data=st.data())
def test_fit_returns_finite_parameters_or_an_error(model: armo.BodyModel, session, data) -> None:
    keypoints = np.array(session.keypoints)
    shape = keypoints.shape
    if data.draw(st.booleans()):  # damage some detections of the synthetic session
        for _ in range(data.draw(st.integers(1, 5))):
            index = tuple(data.draw(st.integers(0, n - 1)) for n in shape)
            keypoints[index] = data.draw(VALUES)
        observed: object = keypoints
    else:
        observed = data.draw(arrays_near(shape))
    points = None
    if data.draw(st.booleans()):
        points = [data.draw(arrays_near((data.draw(st.integers(0, 30)), 3), elements=st.floats(-0.2, 0.2) | VALUES)) for _ in range(shape[0])]
    allowed_or_finite(
        lambda: armo.fit(model, session.cameras, keypoints=observed, points=points, options=armo.FitOptions(**TINY_FIT)),
        lambda r: r.params.rotvecs, lambda r: r.params.translations, lambda r: r.params.bone_scales,
    )


# --------------------------------------------------------------------------- found by the fuzzer (fixed: clean_cloud checks its counts)
@pytest.mark.parametrize("option", [{"max_points": -5}, {"outlier_k": -1}, {"outlier_k": 10**30}, {"max_points": 10**30}])
def test_clean_cloud_refuses_counts_that_are_not_counts(session, option: dict) -> None:
    from armo.point_clouds import clean_cloud

    cloud = np.random.default_rng(0).normal(scale=0.01, size=(50, 3)) + [0.0, 0.0, 0.3]
    with pytest.raises((armo.ArmoError, ValueError)):
        clean_cloud([cloud], list(session.cameras)[:1], **option)

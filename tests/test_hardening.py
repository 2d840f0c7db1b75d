"""Regression tests of the hardening issue: inputs and uses that crashed, hung or were silently
wrong, each now a clear error (or a correct answer)."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import armo
from armo import _native


# ----------------------------------------------------------------------------- panics and the FFI
def test_a_panic_in_the_native_core_is_an_armo_error_that_except_exception_catches() -> None:
    with pytest.raises(armo.ArmoError, match="internal error in armo's native core: boom"):
        _native._panic_inside_guard("boom")
    try:
        _native._panic_inside_guard("again")
    except Exception as error:  # noqa: BLE001 - the point: a plain `except Exception` sees it
        assert isinstance(error, armo.ArmoError)


def test_a_mesh_primitive_naming_a_missing_accessor_is_a_model_file_error() -> None:
    document = {
        "asset": {"version": "2.0"},
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "nodes": [{"mesh": 0, "skin": 0}, {"name": "root"}],
        "skins": [{"joints": [1]}],
    }
    with pytest.raises(armo.ModelFileError, match=r"POSITION is 0, but the file has 0 accessors"):
        armo.BodyModel.from_bytes(json.dumps(document).encode())


def test_posing_more_frames_than_fit_in_memory_is_an_error_not_an_abort(model: armo.BodyModel) -> None:
    frames = 8 * 2**30 // (8 * 3 * model.n_vertices) + 10  # just above the 8 GiB output bound
    params = model.rest_params(1)
    many = armo.Params(params.bone_scales, np.broadcast_to(params.rotvecs, (frames,) + params.rotvecs.shape[1:]),
                       np.broadcast_to(params.translations, (frames, 3)), params.scale)
    with pytest.raises(armo.InvalidValueError, match=r"posing \d+ frames would need .* GB of output; pass at most \d+ frames"):
        model.pose(many, joints=False, keypoints=False)


# ----------------------------------------------------------------------------- threads
def test_an_absurd_thread_count_is_refused(model: armo.BodyModel) -> None:
    with pytest.raises(ValueError, match="n_threads = 100000 is more than armo starts"):
        model.pose(model.rest_params(1), n_threads=100_000)


def test_two_threads_sharing_one_objective_take_turns_instead_of_deadlocking() -> None:
    # In a child process: a deadlock there fails this test at the timeout instead of hanging it.
    script = textwrap.dedent(
        """
        import threading
        import numpy as np
        import armo
        from armo.synth import make_session

        model = armo.BodyModel.load()
        session = make_session(n_frames=4, seed=2, model=model)
        objective = armo.Objective(model, session.cameras, keypoints=session.keypoints, points=session.points)
        params = session.truth
        expected = objective.evaluate(params).value
        values, errors = [], []

        def work():
            try:
                for _ in range(20):
                    values.append(objective.evaluate(params).value)
            except Exception as error:
                errors.append(error)

        threads = [threading.Thread(target=work) for _ in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, errors
        assert len(values) == 60 and all(v == expected for v in values), (values[:3], expected)
        print("ok")
        """
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=240)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-3000:]


# ----------------------------------------------------------------------------- pickling for workers
def test_cameras_models_options_and_params_pickle(model: armo.BodyModel) -> None:
    from armo.synth import make_session

    session = make_session(n_frames=2, seed=4, model=model)
    cameras = pickle.loads(pickle.dumps(session.cameras))
    assert cameras == session.cameras and cameras.metadata == session.cameras.metadata
    np.testing.assert_array_equal(cameras.project(np.zeros(3)), session.cameras.project(np.zeros(3)))
    assert pickle.loads(pickle.dumps(session.cameras[0])) == session.cameras[0]
    options = armo.FitOptions(batch_size=7)
    assert pickle.loads(pickle.dumps(options)) == options
    params = pickle.loads(pickle.dumps(session.truth))
    assert params == session.truth
    again = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(again.pose(params).vertices, model.pose(params).vertices)


# ----------------------------------------------------------------------------- Ctrl-C
@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child process is POSIX")
@pytest.mark.parametrize("shape_iterations, batch_size", [(100000, 300), (3, 300), (3, 10)],
                         ids=["in the shape stage", "in one pose batch", "in parallel pose batches"])
def test_ctrl_c_during_fit_raises_keyboard_interrupt_promptly(shape_iterations: int, batch_size: int) -> None:
    import signal
    import time

    script = textwrap.dedent(
        f"""
        import sys, time
        import armo
        from armo.synth import make_session

        model = armo.BodyModel.load()
        session = make_session(n_frames=40, seed=5, model=model)
        # caps far beyond what a test waits for, and a stopping window as long: only Ctrl-C ends
        # this fit early (with the default window Adam stops once L has not fallen for 20
        # iterations, which tolerance 0 does not prevent: about 1 s into this fit)
        options = armo.FitOptions(shape_iterations=({shape_iterations}, {shape_iterations}), pose_iterations=(100000, 100000),
                                  relative_tolerance=0.0, early_stop_window=100000, batch_size={batch_size},
                                  batch_overlap=2, n_threads=2)
        print("fitting", flush=True)
        start = time.perf_counter()
        try:
            armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points, options=options)
        except KeyboardInterrupt:
            print(f"interrupted after {{time.perf_counter() - start:.2f}} s", flush=True)
            sys.exit(3)
        print("finished", flush=True)
        """
    )
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "fitting"
        time.sleep(1.0)
        sent = time.perf_counter()
        child.send_signal(signal.SIGINT)
        out, err = child.communicate(timeout=60)
        waited_s = time.perf_counter() - sent
    finally:
        child.kill()
    assert child.returncode == 3, (out, err[-2000:])
    assert "interrupted after" in out
    assert waited_s < 10.0, f"Ctrl-C took {waited_s:.1f} s to stop the fit"


# ----------------------------------------------------------------------------- silent wrong answers
@pytest.fixture(scope="module")
def small_session(model: armo.BodyModel):
    from armo.synth import make_session

    return make_session(n_frames=3, seed=6, model=model)


TINY_FIT = dict(shape_frames=2, shape_iterations=(2, 2), pose_iterations=(2, 2), n_threads=1)


def test_clouds_shaped_3_by_p_are_refused_not_reshaped(model: armo.BodyModel, small_session) -> None:
    clouds = [p.T.copy() for p in small_session.points]
    with pytest.raises(armo.ShapeError, match=r"points\[0\] has shape \(3, \d+\), expected \(P, 3\) \(transpose it"):
        armo.fit(model, small_session.cameras, keypoints=small_session.keypoints, points=clouds,
                 options=armo.FitOptions(**TINY_FIT))


def test_clouds_in_millimetres_warn_saying_what_was_expected(model: armo.BodyModel, small_session) -> None:
    clouds = [p * 1000.0 for p in small_session.points]
    with pytest.warns(armo.UnitWarning, match="expects metres around a mouse rig .* millimetres"):
        armo.fit(model, small_session.cameras, keypoints=small_session.keypoints, points=clouds, options=armo.FitOptions(**TINY_FIT))


def test_complex_and_text_keypoints_are_refused(model: armo.BodyModel, small_session) -> None:
    for bad, dtype in ((small_session.keypoints.astype(np.complex128), "complex128"), (small_session.keypoints.astype(str), "<U")):
        with pytest.raises(armo.InvalidValueError, match=f"keypoints must hold real numbers, got an array of dtype {dtype}"):
            armo.fit(model, small_session.cameras, keypoints=bad, points=small_session.points, options=armo.FitOptions(**TINY_FIT))


def test_raw_depth_counts_are_refused_and_millimetre_depth_warns(small_session) -> None:
    from armo.point_clouds.depth import points_in_camera_from_depth

    matrix = small_session.cameras[0].matrix
    counts = np.full((4, 5), 400, dtype=np.uint16)
    with pytest.raises(armo.InvalidValueError, match="depth_m is uint16: raw sensor counts, not metres; multiply by the depth scale"):
        points_in_camera_from_depth(counts, matrix)
    with pytest.warns(armo.UnitWarning, match="is it in millimetres"):
        points_in_camera_from_depth(counts.astype(np.float64), matrix)
    assert len(points_in_camera_from_depth(counts * 0.001, matrix)) == 20


def test_rotations_of_1e300_rad_are_refused(model: armo.BodyModel) -> None:
    params = model.rest_params(1)
    rotvecs = params.rotvecs.copy()
    rotvecs[0, 3] = [1e300, 0.0, 0.0]
    with pytest.raises(armo.InvalidValueError, match=r"rotvecs\[0, 3\] is \[1e300, 0e0, 0e0\] rad; rotation vectors must stay within 1e6 rad"):
        model.pose(params.replace(rotvecs=rotvecs))


def test_a_calibration_in_another_unit_than_the_model_is_refused(model: armo.BodyModel, small_session) -> None:
    from armo.cameras import Camera, CameraGroup

    millimetres = CameraGroup([
        Camera(c.name, c.image_size_px, c.matrix, c.distortion, c.rotvec_camera_from_world, c.translation_camera_from_world_m * 1000)
        for c in small_session.cameras
    ])
    with pytest.raises(armo.InvalidValueError, match=r"triangulated keypoints are .* times the size of the model's rest pose.*same unit"):
        armo.fit(model, millimetres, keypoints=small_session.keypoints, options=armo.FitOptions(**TINY_FIT))


@pytest.mark.parametrize("setting, value, expected", [
    ("early_stop_window", 0, "an integer >= 1"),
    ("relative_tolerance", float("nan"), "a finite real number"),
    ("relative_tolerance", -1e-3, ">= 0"),
    ("batch_size", 0, "an integer >= 1"),
    ("shape_iterations", (10,), "two iteration counts"),
    ("geman_mcclure_scale_px", 0.0, "> 0"),
    ("n_threads", 0, "an integer >= 1"),
    ("point_cloud_weight", float("inf"), "a finite real number"),
])
def test_fit_options_that_would_misbehave_are_refused(setting: str, value: object, expected: str) -> None:
    with pytest.raises(armo.InvalidValueError, match=f"FitOptions.{setting} = .*; it must be {expected}"):
        armo.FitOptions(**{setting: value})


def _glb_with_json(glb: bytes, change) -> bytes:
    """A .glb whose JSON chunk is changed by ``change(document)`` (binary chunk kept)."""
    import struct

    length = struct.unpack_from("<I", glb, 12)[0]
    document = json.loads(glb[20 : 20 + length])
    change(document)
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    rest = glb[20 + length :]
    body = struct.pack("<I", len(text)) + b"JSON" + text + rest
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


def test_primitives_multiplying_one_accessor_are_refused_before_allocating(model: armo.BodyModel, tmp_path) -> None:
    glb = tmp_path / "mouse.glb"
    model.save(glb)

    def multiply(document: dict) -> None:
        mesh = document["meshes"][0]
        mesh["primitives"] = mesh["primitives"] * 3000  # 3000 × 1803 vertices: past the 5,000,000 bound

    with pytest.raises(armo.ModelFileError, match=r"merges 3000 primitives into \d+ vertices .* at most 5000000"):
        armo.BodyModel.from_bytes(_glb_with_json(glb.read_bytes(), multiply))

"""The results store: the same numbers as armo.fit, committed batch by batch, resumable after
any interruption to the bit, and refused for resuming by other inputs."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

import armo
from armo.results import ArrayObservations, ResultsStoreError, fit_to_store, load_results
from armo.synth import make_session

CHILD = Path(__file__).with_name("stored_fit_child.py")
sys.path.insert(0, str(CHILD.parent))
from stored_fit_child import OPTIONS  # noqa: E402

#: Values that depend on the clock, not on the inputs.
TIMINGS = {"shape/seconds", "pose/seconds"}


@pytest.fixture(scope="module")
def session(model):
    return make_session(n_frames=40, seed=3, model=model)


@pytest.fixture(scope="module")
def saved_session(session, tmp_path_factory):
    """The session as files a child process reads."""
    folder = tmp_path_factory.mktemp("session")
    arrays = {f"points_{t}": p for t, p in enumerate(session.points)}
    np.savez(folder / "session.npz", keypoints=session.keypoints, n_frames=len(session.points), **arrays)
    (folder / "cameras.json").write_text(json.dumps(session.cameras.to_dict()))
    return folder / "session.npz", folder / "cameras.json"


@pytest.fixture(scope="module")
def reference_store(model, session, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("reference") / "results.h5"
    cameras = armo.CameraGroup.from_dict(session.cameras.to_dict())
    fit_to_store(model, cameras, ArrayObservations(session.keypoints, session.points), path, options=OPTIONS)
    return path


def _datasets(path: Path) -> dict[str, np.ndarray]:
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


def _assert_same_bits(a: Path, b: Path) -> None:
    da, db = _datasets(a), _datasets(b)
    assert sorted(da) == sorted(db)
    for name in sorted(set(da) - TIMINGS):
        assert np.asarray(da[name]).tobytes() == np.asarray(db[name]).tobytes(), f"{name} differs"


def test_store_holds_exactly_what_armo_fit_returns(model, session, reference_store) -> None:
    expected = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points, options=OPTIONS)
    results = load_results(reference_store)
    assert results.complete and results.n_frames == 40
    assert results.params() == expected.params
    assert np.array_equal(results.joints(), expected.joints)
    assert np.array_equal(results.keypoints(), expected.keypoints)
    for name, values in expected.frame_losses.items():
        assert np.array_equal(results.frame_losses()[name], values), name
    with h5py.File(reference_store, "r") as f:
        assert np.array_equal(f["frames/temporal"][...], expected.temporal)
    assert [(h.stage, h.batch, h.phase) for h in results.history] == [(h.stage, h.batch, h.phase) for h in expected.history]
    for got, want in zip(results.history, expected.history):
        assert np.array_equal(got.total, want.total)
        assert np.array_equal(got.gradient_norm, want.gradient_norm)
        assert all(np.array_equal(got.terms[name], values) for name, values in want.terms.items())
    assert results.options["solver"] == expected.options.solver == "adam"
    assert results.shape_frames == expected.shape_frames
    assert np.array_equal(results.keypoints_2d(), session.keypoints.astype(np.float32).astype(np.float64), equal_nan=True)
    # Vertices come from the stored model (glTF keeps float32 rotations and weights): within 1e-7 m.
    assert np.abs(results.vertices([3, 1]) - expected.vertices([3, 1])).max() < 1e-7


def test_store_reads_frame_ranges_without_the_rest(reference_store) -> None:
    results = load_results(reference_store)
    whole = results.joints()
    assert np.array_equal(results.joints([5, 6, 7, 20, 2]), whole[[5, 6, 7, 20, 2]])
    assert np.array_equal(results.rotvecs(slice(30, None)), results.params().rotvecs[30:])
    with pytest.raises(IndexError, match="outside the 40 fitted frames"):
        results.joints([40])


def _run_child(saved_session, store: Path, *extra: str) -> subprocess.Popen:
    session_npz, cameras_json = saved_session
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, str(CHILD), str(session_npz), str(cameras_json), str(store), *extra], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_final_frames(child: subprocess.Popen) -> None:
    """Returns once the child's pose stage has committed frames (it prints its progress)."""
    assert child.stdout is not None
    for line in child.stdout:
        stage, done, _total = line.split()
        if stage == "pose" and int(done) > 0:
            return
    raise AssertionError("the child ended before committing any frame")


def test_runs_killed_at_random_moments_resume_to_the_same_bits(saved_session, reference_store, tmp_path) -> None:
    """Kill a real run many times (SIGKILL, SIGTERM, SIGINT at random moments), resume each
    time with the same command, and compare every stored value with the uninterrupted run."""
    store = tmp_path / "results.h5"
    rng = random.Random(7)
    started = time.perf_counter()
    child = _run_child(saved_session, store)
    assert child.wait(timeout=300) == 0, child.stderr.read() if child.stderr else ""
    full_run_s = time.perf_counter() - started
    store.unlink()
    kills = 0
    progress = []
    for attempt in range(40):
        child = _run_child(saved_session, store)
        if kills < 8:
            time.sleep(rng.uniform(0.0, full_run_s))
            child.send_signal(rng.choice([signal.SIGKILL, signal.SIGKILL, signal.SIGTERM, signal.SIGINT]))
        code = child.wait(timeout=300)
        error = child.stderr.read() if child.stderr else ""
        # -SIGINT / -SIGTERM: the signal came while Python was still starting, before armo ran.
        assert code in (0, 130, -signal.SIGKILL, -signal.SIGINT, -signal.SIGTERM), f"attempt {attempt}: exit {code}\n{error}"
        if store.exists() and load_results(store).frames_done.any():
            progress.append(int(load_results(store).frames_done.sum()))
        if code == 0:
            break
        kills += 1
    assert code == 0, "the run never finished"
    assert kills >= 3, f"only {kills} runs were interrupted; the kills came too late to test anything"
    _assert_same_bits(store, reference_store)


def test_sigint_stops_promptly_and_keeps_committed_batches(saved_session, tmp_path) -> None:
    store = tmp_path / "results.h5"
    child = _run_child(saved_session, store, "slow")
    _wait_for_final_frames(child)
    sent = time.perf_counter()
    child.send_signal(signal.SIGINT)
    code = child.wait(timeout=60)
    stopped_s = time.perf_counter() - sent
    assert code == 130, child.stderr.read() if child.stderr else ""
    assert stopped_s < 5, f"Ctrl-C took {stopped_s:.1f} s to stop the fit"
    results = load_results(store)
    assert results.frames_done.any() and not results.complete


def test_resuming_with_other_options_is_refused_naming_them(model, session, reference_store, tmp_path) -> None:
    copy = tmp_path / "results.h5"
    copy.write_bytes(reference_store.read_bytes())
    before = copy.read_bytes()
    with pytest.raises(ResultsStoreError, match="options: stored") as error:
        fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), copy,
                     options=OPTIONS.replace(rest_pose_weight=0.25))
    assert "rest_pose_weight" in str(error.value) or "options" in str(error.value)
    other = session.keypoints.copy()
    other[0, 0, 0, 0] += 1.0
    with pytest.raises(ResultsStoreError, match="observations_sha256"):
        fit_to_store(model, session.cameras, ArrayObservations(other, session.points), copy, options=OPTIONS)
    assert copy.read_bytes() == before, "a refused resume changed the store"


def test_a_finished_store_resumes_as_a_no_op(model, session, reference_store, tmp_path) -> None:
    copy = tmp_path / "results.h5"
    copy.write_bytes(reference_store.read_bytes())
    results = fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), copy,
                           options=OPTIONS.replace(n_threads=1))  # thread count is not an input
    assert results.complete
    _assert_same_bits(copy, reference_store)


def test_unwritable_output_is_a_clear_error(model, session, tmp_path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(ResultsStoreError, match="cannot create the results store .*a-file"):
        fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points),
                     blocker / "results.h5", options=OPTIONS)


def test_load_results_refuses_files_that_are_not_stores(tmp_path) -> None:
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    with pytest.raises(ResultsStoreError, match="not an armo results store"):
        load_results(other)
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(100))
    with pytest.raises(ResultsStoreError, match="not a readable HDF5 file"):
        load_results(garbage)
    with pytest.raises(FileNotFoundError):
        load_results(tmp_path / "missing.h5")


_DISK_LIMIT_CHILD = """
import json, resource, signal, sys
import numpy as np
sys.path.insert(0, sys.argv[4])
from stored_fit_child import OPTIONS
import armo
from armo.results import ArrayObservations, fit_to_store, ResultsStoreError
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails (EFBIG) like a full disk
data = np.load(sys.argv[1])
cameras = armo.CameraGroup.from_dict(json.loads(open(sys.argv[2]).read()))
observations = ArrayObservations(data["keypoints"], [data[f"points_{t}"] for t in range(int(data["n_frames"]))])
limit = int(sys.argv[5])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
try:
    fit_to_store(armo.BodyModel.load(), cameras, observations, sys.argv[3], options=OPTIONS)
except ResultsStoreError as error:
    print(error)
    sys.exit(2)
"""


@pytest.mark.parametrize("limit_share", [0.5, 1.0])
def test_a_full_disk_fails_at_creation_or_not_at_all(saved_session, reference_store, tmp_path, limit_share) -> None:
    """Every byte of a store is allocated when it is created, so a disk that fills up fails
    there, with a clear error and no half file; a store that fits never needs more space."""
    session_npz, cameras_json = saved_session
    size = reference_store.stat().st_size
    store = tmp_path / "results.h5"
    # 1.0: room for the store and the 1 MB the pre-flight check adds for HDF5's own structures.
    limit = int(size * limit_share) + ((2 << 20) if limit_share >= 1.0 else 0)
    run = subprocess.run([sys.executable, "-c", _DISK_LIMIT_CHILD, str(session_npz), str(cameras_json), str(store),
                          str(CHILD.parent), str(limit)], capture_output=True, text=True, timeout=300)
    if limit_share < 1.0:
        assert run.returncode == 2, run.stderr
        assert "cannot create the results store" in run.stdout
        assert not store.exists() and not list(tmp_path.glob("*.creating")), "a half-created store was left behind"
    else:
        assert run.returncode == 0, run.stdout + run.stderr
        _assert_same_bits(store, reference_store)


def test_a_store_can_be_read_while_a_fit_writes_it(saved_session, tmp_path) -> None:
    store = tmp_path / "results.h5"
    child = _run_child(saved_session, store, "slow")
    _wait_for_final_frames(child)
    try:
        results = load_results(store)  # the writer holds the file open
        final = np.flatnonzero(results.frames_done)
        assert 0 < len(final) < results.n_frames
        assert np.isfinite(results.joints(final)).all()
        # Frames not yet final may be mid-write: only the flags say what can be used.
        assert load_results(store).frames_done[final].all()
    finally:
        child.kill()
        child.wait(timeout=60)

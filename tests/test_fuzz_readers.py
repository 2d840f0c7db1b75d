"""Fuzzing the file readers (issue 9, §7; docs/fuzzing.md): damaged copies of valid files may
only raise an :class:`armo.ArmoError` (naming the file), never crash, hang or leak another error.

Every read happens in a child process (``isolated_reads``): a crash fails the example with its
signal, and the damaged file is kept (the failure message says where) for a regression test.
The short default run takes ``ARMO_FUZZ_EXAMPLES=12`` examples per property.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import os
import shutil
import sqlite3
import tomllib
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import corrupt_files as cf
import keypoint_file_writers as writers
from fuzz_mutations import FUZZ, byte_mutations, glb_json_mutations, json_mutations, split_glb
from isolated_reads import IsolatedReader

ROOT = Path(__file__).resolve().parents[1]
MOUSE_GLB = ROOT / "assets" / "mouse.glb"
BAG_V2_57 = Path(__file__).parent / "data" / "realsense_v2.57.7.bag"
_NAMES = itertools.count()


@pytest.fixture(scope="module")
def reader():
    with IsolatedReader(timeout_s=60.0, stall_s=3.0) as isolated:
        yield isolated


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="module")
def failures(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = os.environ.get("ARMO_FUZZ_FAILURES")
    return Path(folder) if folder else tmp_path_factory.mktemp("fuzz_failures")


def check(reader: IsolatedReader, kind: str, path: Path, failures: Path) -> None:
    """The property: ``kind`` reads ``path`` or raises an armo error; else the file is kept."""
    outcome = reader.read(kind, path)
    if outcome["outcome"] == "ok" or (outcome["outcome"] == "error" and outcome["armo"]):
        return
    failures.mkdir(parents=True, exist_ok=True)
    kept = failures / path.name
    shutil.copy(path, kept)
    pytest.fail(f"armo's {kind} reader on {kept}: {outcome}")


def damaged(work: Path, data: bytes, suffix: str) -> Path:
    path = work / f"case{next(_NAMES):05d}{suffix}"
    path.write_bytes(data)
    return path


# --------------------------------------------------------------------------- the model loader
@FUZZ
@given(data=st.data())
def test_a_damaged_glb_is_a_model_error(reader, work, failures, data) -> None:
    seed = MOUSE_GLB.read_bytes()
    mutated = data.draw(st.one_of(byte_mutations(seed), glb_json_mutations(seed)))
    check(reader, "model_bytes", damaged(work, mutated, ".glb"), failures)


@FUZZ
@given(data=st.data())
def test_a_damaged_gltf_is_a_model_error(reader, work, failures, shared_data, data) -> None:
    text = (shared_data / "gltf" / "SimpleSkin.gltf").read_bytes()
    mutated = data.draw(st.one_of(byte_mutations(text), json_mutations(json.loads(text)).map(lambda d: json.dumps(d).encode())))
    check(reader, "model", damaged(work, mutated, ".gltf"), failures)


@FUZZ
@given(data=st.data())
def test_a_damaged_sidecar_is_a_model_error(reader, work, failures, data) -> None:
    metadata = split_glb(MOUSE_GLB.read_bytes())[0]["skins"][0]["extras"]["armo"]
    sidecar = data.draw(st.one_of(json_mutations(metadata).map(lambda d: json.dumps(d).encode()), byte_mutations(json.dumps(metadata).encode())))
    folder = work / f"model{next(_NAMES):05d}"
    folder.mkdir()
    shutil.copy(MOUSE_GLB, folder / "mouse.glb")
    (folder / "mouse.armo.json").write_bytes(sidecar)
    check(reader, "model", folder / "mouse.glb", failures)


# --------------------------------------------------------------------------- keypoint readers
@pytest.fixture(scope="module")
def keypoint_seeds(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One valid file per format: the real DeepLabCut project's tables, and files written by
    sleap-io, pynwb + ndx-pose and NumPy (test writers)."""
    import sleap_io as sio

    folder = tmp_path_factory.mktemp("keypoint_seeds")
    rng = np.random.default_rng(9)
    points = rng.uniform(1, 400, size=(6, 1, 3, 3))
    points[..., 2] = rng.uniform(0.1, 1, size=(6, 1, 3))
    labels = writers.sleap_labels(points[..., :2], points[..., 2], ["nose", "ear", "tail"], ["m1"], frames=[0, 1, 2, 5, 6, 8])
    sio.save_slp(labels, str(folder / "labels.slp"))
    sio.save_analysis_h5(labels, str(folder / "session.analysis.h5"))
    writers.write_nwb(folder / "pose.nwb", points[:, :, :, :].transpose(1, 0, 2, 3), ["nose", "ear", "tail"], rate=30.0)
    np.save(folder / "points.npy", points[:, 0])
    np.savez(folder / "points.npz", keypoints=points[:, 0], names=np.array(["nose", "ear", "tail"]), frame_indices=np.arange(6))
    stem = shared_data / "dlc_openfield" / "labeled-data" / "m4s1" / "CollectedData_Pranav"
    return {
        ".csv": stem.with_suffix(".csv"), ".h5": stem.with_suffix(".h5"), ".slp": folder / "labels.slp",
        ".analysis.h5": folder / "session.analysis.h5", ".nwb": folder / "pose.nwb",
        ".npy": folder / "points.npy", ".npz": folder / "points.npz",
    }


@FUZZ
@given(data=st.data())
def test_a_damaged_keypoint_file_is_a_keypoint_error(reader, work, failures, keypoint_seeds, data) -> None:
    suffix = data.draw(st.sampled_from(sorted(keypoint_seeds)))
    mutated = data.draw(byte_mutations(keypoint_seeds[suffix].read_bytes()))
    check(reader, "keypoints", damaged(work, mutated, suffix), failures)


CELLS = ["", "nan", "inf", "-inf", "1e308", "-1", "abc", "0x10", "1,2", "\ufeff", "1" * 400]


@FUZZ
@given(data=st.data())
def test_a_dlc_csv_with_damaged_cells_and_rows_is_a_keypoint_error(reader, work, failures, keypoint_seeds, data) -> None:
    rows = list(csv.reader(io.StringIO(keypoint_seeds[".csv"].read_text(encoding="utf-8"))))
    for _ in range(data.draw(st.integers(1, 4))):
        row = data.draw(st.integers(0, len(rows) - 1))
        kind = data.draw(st.sampled_from(["cell", "delete", "duplicate", "shorten"]))
        if kind == "cell" and rows[row]:
            rows[row][data.draw(st.integers(0, len(rows[row]) - 1))] = data.draw(st.sampled_from(CELLS) | st.text(max_size=6))
        elif kind == "delete" and len(rows) > 1:
            del rows[row]
        elif kind == "duplicate":
            rows.insert(row, list(rows[row]))
        else:
            rows[row] = rows[row][: data.draw(st.integers(0, len(rows[row])))]
    text = io.StringIO()
    csv.writer(text, lineterminator="\n").writerows(rows)
    check(reader, "keypoints", damaged(work, text.getvalue().encode("utf-8", "surrogatepass"), ".csv"), failures)


# --------------------------------------------------------------------------- calibration readers
ANIPOSE = "anipose_calib/calib/7cam-allen-mouse/calibration.toml"


@FUZZ
@given(data=st.data())
def test_a_damaged_anipose_toml_is_a_calibration_error(reader, work, failures, shared_data, data) -> None:
    import tomli_w

    text = (shared_data / ANIPOSE).read_bytes()
    structured = json_mutations(tomllib.loads(text.decode()), allow_none=False).map(lambda d: tomli_w.dumps(d).encode())
    mutated = data.draw(st.one_of(byte_mutations(text), structured))
    check(reader, "calibration", damaged(work, mutated, ".toml"), failures)


@pytest.fixture(scope="module")
def opencv_seeds(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    import armo

    folder = tmp_path_factory.mktemp("opencv_seeds")
    group = armo.CameraGroup.load(shared_data / ANIPOSE)
    stereo = armo.CameraGroup([group[0], group[1]])
    stereo.save(folder / "stereo.yml", unit="mm")
    stereo.save(folder / "stereo.xml", unit="mm")
    return [shared_data / "stereo" / "left_intrinsics.yml", folder / "stereo.yml", folder / "stereo.xml"]


@FUZZ
@given(data=st.data())
def test_a_damaged_opencv_file_is_a_calibration_error(reader, work, failures, opencv_seeds, data) -> None:
    seed = data.draw(st.sampled_from(opencv_seeds))
    mutated = data.draw(byte_mutations(seed.read_bytes()))
    check(reader, "calibration", damaged(work, mutated, seed.suffix), failures)


@FUZZ
@given(data=st.data())
def test_a_damaged_label3d_mat_is_a_calibration_error(reader, work, failures, shared_data, data) -> None:
    seeds = [cf.label3d_mat(), cf.label3d_mat(compress=True), (shared_data / "dannce_mouse" / "label3d_dannce.mat").read_bytes()]
    mutated = data.draw(byte_mutations(data.draw(st.sampled_from(seeds)), head=8192))
    check(reader, "label3d_mat", damaged(work, mutated, ".mat"), failures)


# --------------------------------------------------------------------------- RealSense recordings
@pytest.fixture(scope="module")
def db3_seed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("pyrealsense2", reason="pyrealsense2 (and the system's libusb-1.0-0) not installed")
    import realsense_files as rf

    if rf.recording_suffix() != ".db3":
        pytest.skip("the installed recorder writes .bag files")
    return rf.write_recording(tmp_path_factory.mktemp("db3_seed") / "seed.db3", rf.RecordingSpec(n_frames=3))


@pytest.fixture(scope="module")
def bag_seed() -> bytes:
    pytest.importorskip("pyrealsense2", reason="pyrealsense2 (and the system's libusb-1.0-0) not installed")
    return BAG_V2_57.read_bytes()


@FUZZ
@given(data=st.data())
def test_a_damaged_bag_is_a_recording_error(reader, work, failures, bag_seed, data) -> None:
    mutated = data.draw(byte_mutations(bag_seed, head=64 * 1024))
    check(reader, "recording", damaged(work, mutated, ".bag"), failures)


@FUZZ
@given(data=st.data())
def test_a_db3_with_damaged_messages_is_a_recording_error(reader, work, failures, db3_seed, data) -> None:
    with closing(sqlite3.connect(db3_seed)) as connection:
        messages = connection.execute("SELECT id, data FROM messages ORDER BY id").fetchall()
    changes = {}
    for _ in range(data.draw(st.integers(1, 3))):
        key, blob = data.draw(st.sampled_from(messages))
        changes[key] = data.draw(byte_mutations(bytes(blob), head=64))

    def edit(connection: sqlite3.Connection) -> None:
        connection.executemany("UPDATE messages SET data = ? WHERE id = ?", [(blob, key) for key, blob in changes.items()])

    path = cf.db3_copy(db3_seed, work / f"case{next(_NAMES):05d}.db3", edit)
    check(reader, "recording", path, failures)

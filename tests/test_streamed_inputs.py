"""Inputs read range by range, so that a fit's memory does not grow with the session (issue 9
§5): the aligned keypoint file equals the in-memory alignment, the chunked initialisation
equals the whole one, and a stored fit never asks its observations for more than a chunk."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

import armo
from armo import _native
from armo.keypoint_files import KeypointTable, camera_keypoints
from armo.keypoint_files import aligned_file
from armo.keypoint_files.aligned_file import AlignedKeypointFile
from armo.errors import KeypointFileError
from armo.results import ArrayObservations, fit_to_store
from armo.results import store as store_module
from armo.results import stored_fit
from armo.synth import make_session

OPTIONS = armo.FitOptions(shape_frames=8, shape_iterations=(6, 6), pose_iterations=(3, 4), batch_size=10, batch_overlap=2,
                          n_threads=2)


@pytest.fixture(scope="module")
def synthetic(model):
    return make_session(n_frames=40, seed=3, model=model)


def _tables(synthetic, frames_per_camera):
    rng = np.random.default_rng(0)
    tables = []
    for c, frames in enumerate(frames_per_camera):
        kp = synthetic.keypoints[frames, c].copy()
        kp[rng.random(kp.shape[:2]) < 0.1] = (np.nan, np.nan, 0.0)
        tables.append(KeypointTable(kp, synthetic.model.keypoint_names, np.asarray(frames), fps=60.0, source=f"cam{c}.csv"))
    return tables


@pytest.mark.parametrize("how", ["exact", "intersection", "union"])
def test_the_aligned_file_equals_camera_keypoints_across_its_chunks(synthetic, tmp_path, monkeypatch, how) -> None:
    monkeypatch.setattr(aligned_file, "CHUNK_FRAMES", 7)
    n = len(synthetic.keypoints)
    frames = [np.arange(n)] * 4 if how == "exact" else [np.arange(0, n), np.arange(3, n), np.arange(0, n, 2), np.arange(5, n - 4)]
    tables = _tables(synthetic, frames[: len(synthetic.cameras)])
    offsets = [0, 0, 1, 0][: len(tables)] if how != "exact" else None
    expected = camera_keypoints(tables, synthetic.model, how=how, offsets=offsets)
    path = tmp_path / "aligned.h5"
    with AlignedKeypointFile.build(path, [lambda t=t: t for t in tables], synthetic.model, how=how, offsets=offsets) as got:
        assert np.array_equal(got.frame_indices, expected.frame_indices)
        assert np.array_equal(got.read(0, got.n_frames), expected.keypoints, equal_nan=True)
        assert np.array_equal(got.read(5, 9), expected.keypoints[5:9], equal_nan=True)
        assert got.fps == expected.fps and got.n_cameras == len(tables)
        assert got.sha256 == hashlib.sha256(np.ascontiguousarray(expected.keypoints).tobytes()).hexdigest()
        assert sorted(p.name for p in tmp_path.iterdir()) == ["aligned.h5"], "the staged rows are gone"
        with pytest.raises(IndexError):
            got.read(0, got.n_frames + 1)
    assert not path.exists(), "closing removes the working copy"


def test_a_failed_build_leaves_no_file_and_names_the_problem(synthetic, tmp_path) -> None:
    n = len(synthetic.keypoints)
    tables = _tables(synthetic, [np.arange(n), np.arange(1, n)] + [np.arange(n)] * (len(synthetic.cameras) - 2))
    with pytest.raises(KeypointFileError, match="different frames"):
        AlignedKeypointFile.build(tmp_path / "a.h5", [lambda t=t: t for t in tables], synthetic.model)
    assert list(tmp_path.iterdir()) == []


def test_the_chunked_initialisation_equals_the_whole_one(synthetic) -> None:
    native = OPTIONS._native()
    cameras = synthetic.cameras._arrays()
    kp = synthetic.keypoints.copy()
    kp[7:12] = np.nan  # frames that cannot be aligned take their neighbours' roots
    kp[7:12, ..., 2] = 0.0
    whole = _native.initial_frame_roots(synthetic.model._native, cameras, kp, native)
    pieces = [_native.initial_frame_roots(synthetic.model._native, cameras, kp[s : s + 9], native) for s in range(0, len(kp), 9)]
    for key in ("root_rotvecs", "scales", "translations"):
        assert np.array_equal(np.concatenate([p[key] for p in pieces]), whole[key], equal_nan=True), key
    assert np.isnan(whole["scales"][7:12]).all() and np.isfinite(whole["scales"][:7]).all()
    roots = _native.initial_roots(whole["root_rotvecs"], whole["scales"], whole["translations"])
    reference = armo.fit(synthetic.model, synthetic.cameras, keypoints=kp, points=synthetic.points, options=OPTIONS).initial
    assert np.array_equal(roots["root_rotvecs"], reference.rotvecs[:, 0])
    assert np.array_equal(roots["translations"], reference.translations)
    assert roots["scale"] == reference.scale
    assert np.array_equal(roots["root_rotvecs"][7:10], np.repeat(roots["root_rotvecs"][6:7], 3, axis=0))


def test_no_frame_aligned_is_a_clear_error(synthetic) -> None:
    nan = np.full(6, np.nan)
    with pytest.raises(armo.errors.ArmoError, match="cannot be initialised"):
        _native.initial_roots(np.zeros((6, 3)), nan, np.zeros((6, 3)))


class _Recording(ArrayObservations):
    """Array observations that remember the largest range of keypoints asked for."""

    largest = 0

    def keypoints(self, start: int, stop: int) -> np.ndarray:
        self.largest = max(self.largest, stop - start)
        return super().keypoints(start, stop)

    def fingerprint(self) -> str:
        return "recorded"


def test_a_stored_fit_reads_its_keypoints_chunk_by_chunk_and_gives_the_same_numbers(synthetic, tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(stored_fit, "INIT_CHUNK_FRAMES", 8)
    monkeypatch.setattr(store_module, "_COPY_CHUNK_FRAMES", 8)
    observations = _Recording(synthetic.keypoints, synthetic.points)
    results = fit_to_store(synthetic.model, synthetic.cameras, observations, tmp_path / "r.h5", options=OPTIONS)
    longest_batch = max(e - s for _, _, s, e in _native.pose_batches(len(synthetic.keypoints), 10, 2))
    assert observations.largest <= max(8, longest_batch) < len(synthetic.keypoints)
    expected = armo.fit(synthetic.model, synthetic.cameras, keypoints=synthetic.keypoints, points=synthetic.points, options=OPTIONS)
    assert results.params() == expected.params
    assert np.array_equal(results.keypoints_2d(), synthetic.keypoints.astype(np.float32), equal_nan=True)


# ---------------------------------------------------------------------------- pieces of files
from armo.keypoint_files.pieces import NotStreamable, read_keypoint_pieces  # noqa: E402
from keypoint_file_writers import dlc_frame, write_dlc, write_lightning_pose  # noqa: E402


def _points(n_frames: int, n_parts: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    points = np.concatenate([rng.uniform(0, 640, (n_frames, n_parts, 2)), rng.uniform(0, 1, (n_frames, n_parts, 1))], axis=-1)
    points[rng.random((n_frames, n_parts)) < 0.1, :2] = np.nan
    return points


def _joined(pieces) -> KeypointTable:
    pieces = list(pieces)
    first = pieces[0]
    return KeypointTable(np.concatenate([p.keypoints for p in pieces]), first.names,
                         np.concatenate([p.frame_indices for p in pieces]), fps=first.fps, source=first.source,
                         format=first.format, individual=first.individual)


def _same(a: KeypointTable, b: KeypointTable) -> None:
    assert a.names == b.names and a.format == b.format and a.individual == b.individual and a.fps == b.fps
    assert np.array_equal(a.frame_indices, b.frame_indices)
    assert np.array_equal(a.keypoints, b.keypoints, equal_nan=True)


@pytest.mark.parametrize("kind", ["dlc.csv", "dlc.h5", "dlc-multi.h5", "lightning-pose.csv", "keypoints.npy"])
def test_files_read_in_pieces_equal_the_whole_table(tmp_path, kind) -> None:
    parts = ["snout", "left_ear", "right_ear", "tail_base"]
    n = 53
    index = np.arange(100, 100 + n)
    path = tmp_path / kind
    if kind == "dlc-multi.h5":
        points = np.stack([_points(n, 4, 1), _points(n, 4, 2)], axis=1)
        write_dlc(path, dlc_frame(points, parts, individuals=["m1", "m2"], index=index))
        individual = "m2"
    elif kind.startswith("dlc"):
        write_dlc(path, dlc_frame(_points(n, 4), parts, index=index))
        individual = None
    elif kind.startswith("lightning"):
        write_lightning_pose(path, _points(n, 4), parts)
        individual = None
    else:
        np.save(path, _points(n, 4))
        individual = None
    pieces = list(read_keypoint_pieces(path, individual=individual, rows=10))
    assert len(pieces) == 6 and max(p.n_frames for p in pieces) == 10
    _same(_joined(pieces), armo.read_keypoints(path, individual=individual))


@pytest.mark.parametrize("name", ["CollectedData_Pranav.csv", "CollectedData_Pranav.h5"])
def test_real_labelled_data_indexed_by_image_names_are_read_whole(shared_data, tmp_path, model, name) -> None:
    # The real DeepLabCut project's labelled frames: rows are image paths, numbered by name.
    from armo.keypoint_files import KeypointMap, KeypointTarget

    table = shared_data / "dlc_openfield" / "labeled-data" / "m4s1" / name
    with pytest.raises(NotStreamable):
        list(read_keypoint_pieces(table, rows=5))
    # ... so the aligned file, given the path, reads it whole instead: the same values.
    whole = armo.read_keypoints(table)
    keymap = KeypointMap({"snout": KeypointTarget("nose"), "leftear": KeypointTarget("left_ear"), "rightear": KeypointTarget("right_ear"),
                        "tailbase": KeypointTarget("tail_base")})
    expected = camera_keypoints([whole], model, keymap)
    with AlignedKeypointFile.build(tmp_path / "a.h5", [table], model, keymap) as got:
        assert np.array_equal(got.read(0, got.n_frames), expected.keypoints, equal_nan=True)
        assert np.array_equal(got.frame_indices, expected.frame_indices)


def test_pieces_out_of_order_fall_back_to_the_whole_file(synthetic, tmp_path, monkeypatch) -> None:
    import armo.keypoint_files.pieces as pieces_module

    monkeypatch.setattr(pieces_module, "ROWS_PER_PIECE", 10)
    n = 30
    index = np.r_[np.arange(15, 30), np.arange(0, 15)]  # a file whose rows are not in frame order
    path = write_dlc(tmp_path / "unordered.h5", dlc_frame(synthetic.keypoints[index, 0], synthetic.model.keypoint_names, index=index))
    assert len(list(read_keypoint_pieces(path))) == 3
    expected = camera_keypoints([armo.read_keypoints(path)], synthetic.model)
    with AlignedKeypointFile.build(tmp_path / "a.h5", [path], synthetic.model) as got:
        assert np.array_equal(got.read(0, got.n_frames), expected.keypoints, equal_nan=True)
        assert np.array_equal(got.frame_indices, np.arange(n))


def test_malloc_arenas_are_limited_in_a_process_of_its_own_unless_the_user_says() -> None:
    import os
    import subprocess
    import sys

    from armo.malloc_arenas import limit_malloc_arenas

    code = "from armo.malloc_arenas import limit_malloc_arenas; print(limit_malloc_arenas())"
    env = {k: v for k, v in os.environ.items() if k != "MALLOC_ARENA_MAX"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert done.stdout.strip() == ("True" if sys.platform.startswith("linux") else "False"), done.stderr
    said = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={**env, "MALLOC_ARENA_MAX": "4"}, timeout=60)
    assert said.stdout.strip() == "False", said.stderr
    with pytest.raises(ValueError, match="at least 1"):
        limit_malloc_arenas(0)


def test_tables_given_out_of_order_are_a_clear_error(synthetic, tmp_path) -> None:
    n = len(synthetic.keypoints)
    later, earlier = _tables(synthetic, [np.arange(n // 2, n)])[0], _tables(synthetic, [np.arange(0, n // 2)])[0]
    with pytest.raises(KeypointFileError, match="not in frame order"):
        AlignedKeypointFile.build(tmp_path / "a.h5", [lambda: [later, earlier]], synthetic.model)
    assert list(tmp_path.iterdir()) == []

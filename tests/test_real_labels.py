"""DANNCE / Label3D hand labels: the reader on the real file and on files written here, its
conventions checked against the real cameras, and the fit on real labels held to its measured
accuracy (bench/real_labels.py measures it in full; issue 8)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import armo
from armo.errors import KeypointFileError
from armo.keypoint_files.label3d import read_label3d_labels

IMAGE_SIZE_PX = (1320, 1048)


@pytest.fixture(scope="module")
def dannce(shared_data: Path):
    folder = shared_data / "dannce_mouse"
    cameras = armo.CameraGroup.load(folder / "label3d_dannce.mat", image_size_px=IMAGE_SIZE_PX)
    labels = read_label3d_labels(folder / "label3d_dannce.mat", skeleton=folder / "mouse22_skeleton.mat")
    return cameras, labels


def test_real_labels_read_with_their_names_frames_and_units(dannce) -> None:
    cameras, labels = dannce
    assert labels.points_2d.shape == (91, 6, 22, 3) and labels.points_3d_m.shape == (91, 22, 3)
    assert labels.names[:3] == ("EarL", "EarR", "Snout") and len(cameras) == 6
    assert np.all(np.diff(labels.frame_indices) > 0) and labels.frame_indices[0] == 307
    seen = np.isfinite(labels.points_3d_m).all(axis=-1)
    assert seen.mean() > 0.9
    # a mouse in an arena: metres, tens of centimetres across
    assert 0.02 < np.nanmax(np.ptp(labels.points_3d_m[seen], axis=0)) < 1.0
    assert set(np.unique(labels.points_2d[..., 2])) <= {0.0, 1.0}


def test_the_real_2d_labels_are_the_cameras_projections_of_the_3d_labels(dannce) -> None:
    # Both conventions at once: the calibration's one-based principal point and the labels'
    # one-based pixels, each moved to zero-based; a one-pixel slip shows as ~1.4 px here.
    cameras, labels = dannce
    projected = cameras.project(labels.points_3d_m)  # (C, T, P, 2)
    error = np.linalg.norm(np.moveaxis(projected, 0, 1) - labels.points_2d[..., :2], axis=-1)
    assert np.nanmax(error) < 0.01
    triangulated = cameras.triangulate(labels.points_2d)
    assert np.nanmax(np.linalg.norm(triangulated - labels.points_3d_m, axis=-1)) < 1e-5


def _write_labels(path: Path, data_2d: list, data_3d: np.ndarray, frames: np.ndarray) -> None:
    from scipy.io import savemat

    structs = np.empty((len(data_2d), 1), dtype=object)
    for c, d in enumerate(data_2d):
        structs[c, 0] = {"data_2d": d, "data_3d": data_3d, "data_frame": frames.reshape(-1, 1).astype(np.float64),
                         "data_sampleID": frames.reshape(-1, 1).astype(np.float64)}
    savemat(path, {"labelData": structs})


def test_a_written_label_file_reads_back_zero_based_in_metres(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    points_mm = rng.uniform(-50, 50, (4, 3, 3))
    points_mm[1, 2] = np.nan
    data_3d = points_mm.reshape(4, 9)
    data_2d = [rng.uniform(1, 640, (4, 6)) for _ in range(2)]
    data_2d[1][2, 0:2] = np.nan
    _write_labels(tmp_path / "x_dannce.mat", data_2d, data_3d, np.array([5, 9, 10, 40]))
    labels = read_label3d_labels(tmp_path / "x_dannce.mat", names=["a", "b", "c"])
    np.testing.assert_array_equal(labels.frame_indices, [5, 9, 10, 40])
    np.testing.assert_allclose(labels.points_2d[:, 0, :, :2], data_2d[0].reshape(4, 3, 2) - 1.0)
    np.testing.assert_allclose(labels.points_3d_m, points_mm / 1000.0)
    assert labels.points_2d[2, 1, 0, 2] == 0.0 and np.isnan(labels.points_2d[2, 1, 0, 0])
    assert [t.n_frames for t in labels.tables()] == [4, 4]


def test_bad_label_files_name_what_is_wrong(tmp_path: Path) -> None:
    from scipy.io import savemat

    savemat(tmp_path / "none.mat", {"params": np.zeros(3)})
    with pytest.raises(KeypointFileError, match="no labelData"):
        read_label3d_labels(tmp_path / "none.mat")
    _write_labels(tmp_path / "odd.mat", [np.zeros((2, 6)), np.zeros((2, 4))], np.zeros((2, 9)), np.array([1, 2]))
    with pytest.raises(KeypointFileError, match=r"labelData\{2\}"):
        read_label3d_labels(tmp_path / "odd.mat")
    _write_labels(tmp_path / "names.mat", [np.zeros((2, 6))], np.zeros((2, 9)), np.array([1, 2]))
    with pytest.raises(KeypointFileError, match="3 labelled points but 2 names"):
        read_label3d_labels(tmp_path / "names.mat", names=["a", "b"])
    (tmp_path / "text.mat").write_text("not a mat file")
    with pytest.raises(KeypointFileError):
        read_label3d_labels(tmp_path / "text.mat")


@pytest.fixture(scope="module")
def held_out_camera0(dannce):
    """bench/real_labels.py (as a module), and its fold that leaves camera 0 out: the five other
    cameras, their labels on the mapped model, and each DANNCE point's keypoint index."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("real_labels", Path(__file__).parents[1] / "bench" / "real_labels.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    cameras, labels = dannce
    names = list(labels.names)
    model, keymap = bench.model_and_map(names)
    kept = [1, 2, 3, 4, 5]
    group = armo.CameraGroup([cameras[c] for c in kept])
    on_model, keypoints, index = bench.on_model(model, keymap, names, labels.points_2d[:, kept], labels.frame_indices)
    return bench, group, on_model, keypoints, index


def test_the_fit_on_real_labels_predicts_a_left_out_camera_as_measured(dannce, held_out_camera0) -> None:
    # Today's accuracy (bench/RESULTS.md, with these small caps): keypoints placed from the data
    # (the default for this mapped set) 2.5 mm mean 3D error on the body points and 4.8 px median
    # in the left-out camera; held at their definitions 4.3 mm and 7.7 px. A change that makes
    # either worse fails.
    cameras, labels = dannce
    names = list(labels.names)
    bench, group, on_model, keypoints, index = held_out_camera0
    assert on_model.keypoints_replaced, "a mapped set is the lab's, so its keypoints are placed by default"
    options = armo.FitOptions(temporal_weight=0.0, n_threads=2, shape_iterations=(40, 60), pose_iterations=(10, 40))
    body = np.array([n not in bench.TAIL_POINTS for n in names])
    measured = {}
    for place, limit_mm, limit_px in ((None, 3.0, 5.8), (False, 5.0, 9.0)):
        fitted = armo.fit(on_model, group, keypoints=keypoints, options=options.replace(place_keypoints=place)).keypoints[:, index]
        assert np.isfinite(fitted).all()
        error_mm = np.nanmean(np.linalg.norm(fitted - labels.points_3d_m, axis=-1)[:, body] * 1000)
        error_px = np.nanmedian(bench.errors_px(armo.CameraGroup([cameras[0]]), fitted, labels.points_2d[:, 0])[:, body])
        measured[place] = (error_mm, error_px)
        assert error_mm < limit_mm and error_px < limit_px, (place, error_mm, error_px)
    assert measured[None][0] < 0.7 * measured[False][0], measured
    # The Levenberg–Marquardt pose stage with the same caps converges where Adam stops at them:
    # measured 1.8 mm and 3.1 px against Adam's 2.5 mm and 4.9 px.
    fitted = armo.fit(on_model, group, keypoints=keypoints, options=options.replace(solver="lm")).keypoints[:, index]
    error_mm = np.nanmean(np.linalg.norm(fitted - labels.points_3d_m, axis=-1)[:, body] * 1000)
    error_px = np.nanmedian(bench.errors_px(armo.CameraGroup([cameras[0]]), fitted, labels.points_2d[:, 0])[:, body])
    assert error_mm < 0.85 * measured[None][0] and error_px < 0.85 * measured[None][1], ((error_mm, error_px), measured)


def test_lm_on_real_labels_names_the_frames_it_stalled_in_and_a_store_keeps_them(dannce, held_out_camera0, tmp_path: Path) -> None:
    # Measured (bench/RESULTS.md, "LM's verdict at its stop"): with the default caps, LM's pose
    # stage stalls in 1–3 of the 91 frames per phase on these labels, each a frame where a line
    # search from its result lowers L by more than LM's tolerance.
    import warnings

    from armo.errors import FitConvergenceWarning
    from armo.results import ArrayObservations, fit_to_store

    _, labels = dannce
    _, group, on_model, keypoints, _ = held_out_camera0
    options = armo.FitOptions(temporal_weight=0.0, n_threads=2, solver="lm")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FitConvergenceWarning)
        result = armo.fit(on_model, group, keypoints=keypoints, options=options)
    pose = [h for h in result.history if h.stage == "pose"]
    stalled = {h.phase: h.stalled_positions for h in pose}
    for h in pose:
        assert len(h.stalled_positions) == h.stalled_frames[-1], (h.phase, h.stalled_positions, h.stalled_frames[-1])
        assert np.all(np.diff(h.stalled_positions) > 0) and np.all(h.stalled_positions < len(labels.frame_indices))
        assert np.isfinite(h.descent_left[-1]) and np.all(np.isnan(h.descent_left[:-1]))
    assert 0 < sum(len(p) for p in stalled.values()) < 20, stalled
    said = [str(w.message) for w in caught if "stopped short of an optimum" in str(w.message)]
    assert len(said) == sum(1 for p in stalled.values() if len(p)), said
    for phase, positions in stalled.items():
        if len(positions):
            (message,) = [m for m in said if f"phase {phase}:" in m]
            assert f"in {len(positions)} of 91 frames" in message, message
    # The results store keeps the positions.
    path = tmp_path / "dannce_lm.h5"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitConvergenceWarning)
        fit_to_store(on_model, group, ArrayObservations(keypoints, None), path, options=options)
    stored = {h.phase: h.stalled_positions for h in armo.load_results(path).history if h.stage == "pose"}
    assert set(stored) == set(stalled)
    for phase in stalled:
        np.testing.assert_array_equal(stored[phase], stalled[phase])

"""armo.Detector on real ONNX models run by onnxruntime (docs/detector.md): decoding, geometry,
contract errors, the detection files of ``armo-fit detect`` on videos and RealSense recordings."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnxruntime", reason="the detector runs on onnxruntime")
import armo  # noqa: E402
from armo.errors import DetectorInputError, DetectorModelError  # noqa: E402
from detector_models import blob_image, colour_channel_model, letterbox_grey_model  # noqa: E402


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("detectors")
    return {"colour": colour_channel_model(folder / "colour.onnx"),
            "colour_seg4": colour_channel_model(folder / "colour_seg4.onnx", seg_stride=4),
            "grey": letterbox_grey_model(folder / "grey.onnx")}


def _disc(width: int, height: int, centre: tuple[float, float], radius: float) -> np.ndarray:
    y, x = np.mgrid[0:height, 0:width]
    return (x - centre[0]) ** 2 + (y - centre[1]) ** 2 <= radius ** 2


def test_gaussian_peaks_are_found_to_a_hundredth_of_a_pixel_where_argmax_is_off_by_a_quarter(models, rng):
    detector = armo.Detector.load(models["colour"], threads=1)
    refined, whole = [], []
    for _ in range(10):
        centres = rng.uniform([8, 8], [93, 75], (3, 2))
        found = detector.detect(blob_image(101, 83, centres, 2.5, channels=3)[None])
        refined.append(np.linalg.norm(found.keypoints[0, :, :2] - centres, axis=1))
        whole.append(np.linalg.norm(np.rint(centres) - centres, axis=1))  # the arg-max cell
    assert np.max(refined) < 0.05, np.max(refined)
    assert np.mean(refined) < 0.1 * np.mean(whole)
    assert found.keypoints.shape == (1, 3, 3) and found.keypoint_names == ("nose", "left_ear", "right_ear")
    # the confidence is the sampled peak: the amplitude seen at most √½ px off the blob's centre
    assert np.all((found.keypoints[0, :, 2] > 250 / 255 * np.exp(-0.5 / (2 * 2.5 ** 2)) - 0.005)
                  & (found.keypoints[0, :, 2] <= 250 / 255 + 1e-6))


@pytest.mark.parametrize("width, height", [(640, 480), (640, 360), (480, 480), (100, 60)])
def test_letterboxed_fixed_size_model_gives_keypoints_in_image_pixels(models, width, height):
    detector = armo.Detector.load(models["grey"], threads=1)
    ratio = min(160 / width, 120 / height)
    # one blob in each half of the network input (heatmap k only sees strip k)
    centres = np.array([[40.3 / ratio, 0.5 * height + 3.3], [min(120.6 / ratio, width - 12.0), 0.45 * height]])
    sigma = 2.0 / ratio
    found = detector.detect(np.stack([blob_image(width, height, centres, sigma)] * 3))  # batch of 3, model batch 1
    cell_px = 2.0 / ratio  # heatmap stride 2 in the input
    error = np.abs(found.keypoints[:, :, :2] - centres).max()
    assert error < 0.05 * cell_px, (error, cell_px)
    assert found.masks.shape == (3, height, width)


def test_masks_are_at_image_resolution_and_unbiased(models):
    width, height, centre, radius = 640, 480, (301.4, 233.7), 60.0
    truth = _disc(width, height, centre, radius)
    image = np.where(truth, 153, 0).astype(np.uint8)  # the test models threshold at 0.3 = 76.5/255: midway
    for name, grey in (("colour_seg4", False), ("grey", True)):
        detector = armo.Detector.load(models[name], threads=1)
        found = detector.detect((image if grey else np.repeat(image[..., None], 3, axis=2))[None])
        mouse = found.mouse_masks()[0]
        assert found.masks.dtype == np.uint8 and set(np.unique(found.masks)) <= {0, 1}
        iou = (mouse & truth).sum() / (mouse | truth).sum()
        assert iou > 0.95, (name, iou)
        ys, xs = np.nonzero(mouse)
        assert abs(xs.mean() - centre[0]) < 1.0 and abs(ys.mean() - centre[1]) < 1.0, (name, xs.mean(), ys.mean())


def test_batches_and_single_images_agree_and_colour_is_converted(models, rng):
    detector = armo.Detector.load(models["colour"], threads=1, batch_size=2)
    images = np.stack([blob_image(64, 48, rng.uniform(8, 40, (3, 2)), 2.0, channels=3) for _ in range(5)])
    together = detector.detect(images)
    alone = np.concatenate([detector.detect(im).keypoints for im in images])  # (H, W, 3): one image
    np.testing.assert_allclose(together.keypoints, alone)
    grey_model = armo.Detector.load(models["grey"], threads=1)
    blobs = blob_image(320, 240, np.array([[60.0, 100.0], [250.0, 130.0]]), 4.0)
    from_grey = grey_model.detect(blobs[None]).keypoints
    from_rgb = grey_model.detect(np.repeat(blobs[None, ..., None], 3, axis=3)).keypoints
    np.testing.assert_allclose(from_rgb, from_grey, atol=1e-6)
    # a grey image goes into all three channels of an RGB model: every heatmap sees the blob
    one = detector.detect(blob_image(64, 48, np.array([[30.2, 20.7]]), 2.0))
    np.testing.assert_allclose(one.keypoints[0, :, :2], [[30.2, 20.7]] * 3, atol=0.05)


def test_sigmoid_heatmaps_and_normalisation_from_the_metadata(tmp_path):
    # logits = (p/255 - 0.5) / 0.05: the peak's sigmoid is the confidence
    path = colour_channel_model(tmp_path / "logits.onnx", mean=[0.5] * 3, std=[0.05] * 3,
                                extra_meta={"armo_heatmap_activation": "sigmoid"})
    detector = armo.Detector.load(path, threads=1)
    centres = np.array([[20.0, 15.0], [41.0, 30.0], [10.0, 35.0]])  # on pixels: the sampled peak is the amplitude
    found = detector.detect(blob_image(64, 48, centres, 3.0, channels=3, amplitude=160)[None])
    np.testing.assert_allclose(found.keypoints[0, :, 2], 1 / (1 + np.exp(-(160 / 255 - 0.5) / 0.05)), atol=0.02)
    assert np.abs(found.keypoints[0, :, :2] - centres).max() < 0.3


def _broken(tmp_path: Path, name: str, **kwargs) -> Path:
    return colour_channel_model(tmp_path / f"{name}.onnx", **kwargs)


@pytest.mark.parametrize("change, message", [
    (dict(names=("snout", "left_ear", "right_ear")), "keypoints ['snout'] are not keypoints of the body model"),
    (dict(names=("nose", "left_ear")), "has 3 channels but armo_keypoints names 2"),
    (dict(names=("nose", "nose", "left_ear")), "names ['nose'] more than once"),
    (dict(outputs_named="keypoint_maps"), "no output named 'heatmaps'"),
    (dict(extra_meta={"armo_contract": "2"}), "armo_contract is '2'"),
    (dict(extra_meta={"armo_contract": None}), "metadata ['armo_contract'] missing"),
    (dict(extra_meta={"armo_keypoints": "[nose"}), "'armo_keypoints' is not valid JSON"),
    (dict(extra_meta={"armo_classes": json.dumps(["background", "mouse"])}), "armo_classes must be"),
    (dict(extra_meta={"armo_heatmap_activation": "softmax"}), "armo_heatmap_activation must be one of"),
    (dict(std=[1.0, 0.0, 1.0]), "'std' must be a list of 3 positive numbers"),
    (dict(mean=[0.0]), "'mean' must be a list of 3 numbers"),
])
def test_a_model_that_breaks_the_contract_is_refused_naming_what_is_wrong(tmp_path, change, message):
    path = _broken(tmp_path, "broken", **change)
    with pytest.raises(DetectorModelError) as error:
        armo.Detector.load(path)
    assert message in str(error.value) and str(path) in str(error.value)


def test_keypoint_names_of_a_lab_are_taken_through_a_keypoint_map(tmp_path):
    path = _broken(tmp_path, "lab", names=("snout", "left_ear", "right_ear"))
    mapping = tmp_path / "map.toml"
    mapping.write_text('[keypoints]\nsnout = "nose"\nleft_ear = "left_ear"\nright_ear = "right_ear"\n')
    assert armo.Detector.load(path, keypoint_map=mapping).keypoint_names == ("snout", "left_ear", "right_ear")
    mapping.write_text('[keypoints]\nsnout = "nose"\nleft_ear = "left_ear"\n')
    with pytest.raises(DetectorModelError, match="do not fit the keypoint map"):
        armo.Detector.load(path, keypoint_map=mapping)


def test_files_that_are_no_model_and_bad_images_are_clear_errors(tmp_path, models):
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"not a protobuf" * 10)
    with pytest.raises(DetectorModelError, match="cannot load it as an ONNX model"):
        armo.Detector.load(garbage)
    with pytest.raises(DetectorModelError, match="does not exist"):
        armo.Detector.load(tmp_path / "absent.onnx")
    with pytest.raises(DetectorModelError, match="no providers"):
        armo.Detector.load(models["colour"], providers=["NoSuchExecutionProvider"])
    detector = armo.Detector.load(models["colour"], threads=1)
    with pytest.raises(DetectorInputError, match="must be uint8"):
        detector.detect(np.zeros((2, 10, 10), np.float32))
    with pytest.raises(DetectorInputError, match=r"\(B, H, W\) grey or \(B, H, W, 3\) RGB"):
        detector.detect(np.zeros((2, 10, 10, 4), np.uint8))
    without = colour_channel_model(tmp_path / "keypoints_only.onnx", segmentation=False)
    found = armo.Detector.load(without).detect(np.zeros((1, 16, 16, 3), np.uint8))
    assert found.masks is None
    with pytest.raises(DetectorInputError, match="no masks"):
        found.mouse_masks()


def test_the_default_detector_ships_with_the_package_and_loads():
    # The model is committed and packaged (python/armo/assets/): an install without it is broken.
    detector = armo.Detector.load()
    assert detector.keypoint_names == tuple(k.name for k in armo.BodyModel.load().keypoints)


def test_detections_feed_the_fit_and_the_cloud_cleaner(models):
    import armo.point_clouds
    import armo.synth

    session = armo.synth.make_session(n_frames=2, seed=3, noise_px=0.0)
    names = ("nose", "left_ear", "right_ear")
    index = [[k.name for k in session.model.keypoints].index(n) for n in names]
    detector = armo.Detector.load(models["colour"], threads=1)
    view = session.depth_views[0]
    width, height = session.views[view].image_size_px
    per_camera = []
    for c in range(len(session.views)):
        w, h = session.views[c].image_size_px
        images = np.stack([blob_image(w, h, session.keypoints[t, c, index, :2], 3.0, channels=3) for t in range(2)])
        per_camera.append(detector.detect(images).keypoints)
    keypoints = np.stack(per_camera, axis=1)  # (T, C, 3, 3)
    truth = session.keypoints[:, :, index]
    seen = np.isfinite(truth[..., 0])
    assert seen.sum() > 20
    np.testing.assert_allclose(keypoints[..., :2][seen], truth[..., :2][seen], atol=0.1)
    assert np.all(keypoints[..., 2][~seen] == 0.0)  # no blob, no confidence: the fit ignores it
    options = armo.FitOptions(shape_iterations=(5, 5), pose_iterations=(5, 5), n_threads=1)
    result = armo.fit(session.model, session.cameras, keypoints=keypoints, keypoint_names=detector.keypoint_names,
                      options=options)
    assert result.params.n_frames == 2
    # the depth pixels a mask selects become the cloud
    depth_m, _, objects = session.render(0, view)
    image = np.where(np.isfinite(depth_m) & (objects == armo.synth.MOUSE), 200, 0).astype(np.uint8)
    mask = detector.detect(np.repeat(image[None, ..., None], 3, axis=3)).mouse_masks()[0]
    depth = np.where(np.isfinite(depth_m), depth_m, 0.0)
    cloud = armo.point_clouds.clean_cloud([(depth, mask)], [session.cameras[view]], max_points=None,
                                          outlier_std_ratio=None)
    assert len(cloud.points) > 50
    assert mask.shape == (height, width)


# ------------------------------------------------------------------------------------ armo-fit detect
def _moving_blob(i: int, width: int = 64, height: int = 48) -> tuple[np.ndarray, np.ndarray]:
    centre = np.array([12.3 + 3.1 * i, 20.6 + 0.7 * i])
    return blob_image(width, height, centre[None], 2.5), centre


def test_detect_command_writes_files_the_keypoint_reader_reads_and_resumes(tmp_path, models, capsys):
    from armo.cli import main
    from armo.detection import detect_source
    from armo.overlays.sources import ArraySource

    frames = [_moving_blob(i) for i in range(12)]
    np.save(tmp_path / "cam0.npy", np.stack([f[0] for f in frames]))
    out = tmp_path / "detections"
    assert main(["detect", str(tmp_path / "cam0.npy"), "--model", str(models["colour"]), "--output", str(out),
                 "--threads", "1", "--batch-size", "5", "--no-progress"]) == 0
    assert "detected 12 frames" in capsys.readouterr().out
    table = armo.read_keypoints(out / "cam0.csv")
    assert table.names == ("nose", "left_ear", "right_ear") and table.format == "deeplabcut-csv"
    np.testing.assert_array_equal(table.frame_indices, np.arange(12))
    np.testing.assert_allclose(table.keypoints[:, 0, :2], np.stack([f[1] for f in frames]), atol=0.01)
    import h5py

    with h5py.File(out / "cam0_masks.h5") as f:
        assert f["masks"].shape == (12, 48, 64) and f["masks"].dtype == np.uint8
        np.testing.assert_array_equal(f["frame_numbers"][:], np.arange(12))
        assert list(f.attrs["classes"]) == list(armo.detection.CLASSES)
        full_masks = f["masks"][:]
    full_csv = (out / "cam0.csv").read_bytes()

    # a run stopped after 5 frames, with a torn last line: the same command detects the other 7
    resumed = tmp_path / "resumed"
    detector = armo.Detector.load(models["colour"], threads=1, batch_size=5)
    detect_source(detector, ArraySource(np.stack([f[0] for f in frames[:5]])), resumed, "cam0")
    with open(resumed / "cam0.csv", "a") as f:
        f.write("5,12.1,2")
    assert main(["detect", str(tmp_path / "cam0.npy"), "--model", str(models["colour"]), "--output", str(resumed),
                 "--threads", "1", "--batch-size", "5", "--no-progress"]) == 0
    assert "detected 7 frames, 5 were already done" in capsys.readouterr().out
    assert (resumed / "cam0.csv").read_bytes() == full_csv
    with h5py.File(resumed / "cam0_masks.h5") as f:
        np.testing.assert_array_equal(f["masks"][:], full_masks)
    # another model's files are not silently extended
    other = colour_channel_model(tmp_path / "other.onnx", names=("nose", "left_eye", "right_eye"))
    assert main(["detect", str(tmp_path / "cam0.npy"), "--model", str(other), "--output", str(resumed), "--no-progress"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(["detect", str(tmp_path / "cam0.npy"), "--model", str(other), "--output", str(resumed), "--no-progress",
                 "--overwrite"]) == 0


def test_detect_command_reads_mp4_videos_and_realsense_recordings(tmp_path, models, capsys):
    from armo.cli import main

    pytest.importorskip("av", reason="MP4 decoding needs PyAV (pip install 'armo[video]')")
    from armo.overlays.video import Mp4Writer

    frames = [_moving_blob(i, 128, 96) for i in range(8)]
    writer = Mp4Writer(tmp_path / "cam1.mp4", 128, 96, 30.0)
    for image, _ in frames:
        writer.write(np.repeat(image[..., None], 3, axis=2))
    writer.close()
    out = tmp_path / "detections"
    assert main(["detect", str(tmp_path / "cam1.mp4"), "--model", str(models["grey"]), "--output", str(out),
                 "--threads", "1", "--no-progress"]) == 0
    table = armo.read_keypoints(out / "cam1.csv")
    assert len(table.frame_indices) == 8
    # lossy video: within half a pixel of the blob drawn
    np.testing.assert_allclose(table.keypoints[:, 0, :2], np.stack([f[1] for f in frames]), atol=0.5)

    pytest.importorskip("pyrealsense2", reason="pyrealsense2 not installed")
    import realsense_files as rf

    path = rf.write_recording(tmp_path / f"rec{rf.recording_suffix()}", rf.RecordingSpec(n_frames=6),
                              infrared=lambda i, index: _moving_blob(i)[0])
    assert main(["detect", str(path), "--model", str(models["colour"]), "--output", str(out), "--no-progress",
                 "--stream", "infrared_1"]) == 0
    table = armo.read_keypoints(out / "rec.csv")
    np.testing.assert_array_equal(table.frame_indices, np.arange(6))
    np.testing.assert_allclose(table.keypoints[:, 0, :2], np.stack([_moving_blob(i)[1] for i in range(6)]), atol=0.01)
    assert main(["detect", str(path), str(path), "--model", str(models["colour"]), "--output", str(out)]) == 2
    assert "share a file name stem" in capsys.readouterr().err


@pytest.mark.parametrize("image_size, fixed", [((50, 37), None), ((90, 40), (64, 48)), ((30, 70), (64, 48))])
def test_mask_decoding_matches_a_per_pixel_bilinear_reference(rng, image_size, fixed) -> None:
    from armo.detection.decoding import class_masks
    from armo.detection.geometry import placement

    width, height = image_size
    place = placement(width, height, input_width=None if fixed is None else fixed[0],
                      input_height=None if fixed is None else fixed[1], size_multiple=8)
    in_w, in_h = place.input_size
    logits = rng.normal(size=(1, 4, in_h // 4, in_w // 4)).astype(np.float32)
    logits[0, 1, 2:6, 3:8] += 3.0  # a blob of one class, so that uniform regions exist too
    got = class_masks(logits, place)[0]
    h, w = logits.shape[2:]
    m = place.image_to_grid_affine(w, h)
    expected = np.empty((height, width), np.uint8)
    for y in range(height):
        for x in range(width):
            u = min(max(m[0, 0] * x + m[0, 2], 0.0), w - 1)
            v = min(max(m[1, 1] * y + m[1, 2], 0.0), h - 1)
            j, i = min(int(np.floor(u)), w - 2), min(int(np.floor(v)), h - 2)
            a, b = u - j, v - i
            z = logits[0].astype(np.float64)
            value = (1 - b) * ((1 - a) * z[:, i, j] + a * z[:, i, j + 1]) + b * ((1 - a) * z[:, i + 1, j] + a * z[:, i + 1, j + 1])
            expected[y, x] = np.argmax(value)
    np.testing.assert_array_equal(got, expected)
    assert got.shape == (height, width) and 0 < np.mean(got == 1) < 1

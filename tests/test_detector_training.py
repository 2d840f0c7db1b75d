"""Training detectors: labelled-frame readers, crops and targets, ONNX export, fine-tuning on a
real DeepLabCut project (armo-fit train-detector)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import armo
from armo.detection.decoding import heatmap_peaks
from armo.detection.training import (CropSettings, LabelledImages, coco_keypoints, deeplabcut_labelled_frames,
                                     heatmap_targets, left_right_pairs, random_crops)
from armo.errors import DetectorInputError
from detector_models import blob_image


def test_heatmap_targets_decode_back_to_their_keypoints_through_the_contracts_geometry(rng) -> None:
    from armo.detection.geometry import placement

    keypoints = rng.uniform([10, 10], [240, 180], (3, 5, 2))
    visible = np.ones((3, 5), bool)
    visible[1, 2] = False
    maps = heatmap_targets(keypoints, visible, 256, 192, 4, 1.5)
    assert maps.shape == (3, 5, 48, 64) and maps[1, 2].max() == 0.0
    cells, peak = heatmap_peaks(maps)
    found = placement(256, 192, input_width=None, input_height=None, size_multiple=16).grid_to_image(cells, 64, 48)
    np.testing.assert_allclose(found[visible], keypoints[visible], atol=1e-6)
    assert np.all(peak[visible] > 0.75)


def test_crops_move_keypoints_with_the_image_and_mirror_left_and_right(rng) -> None:
    names = ("nose", "left_ear", "right_ear")
    centres = np.array([[300.0, 240.0], [330.0, 220.0], [330.0, 262.0]])
    image = blob_image(640, 480, centres, 3.0)
    samples = LabelledImages(image[None], centres[None], np.ones((1, 3), bool), names)
    assert left_right_pairs(names) == [0, 2, 1] and left_right_pairs(["leftear", "rightear", "tailbase"]) == [1, 0, 2]
    settings = CropSettings(noise_std=0.0, brightness_range=(1.0, 1.0), centre_jitter_px=20.0, anywhere_share=0.0)
    images, keypoints, visible, masks = random_crops(samples, rng, 12, settings)
    assert images.shape == (12, 192, 256) and np.all(masks == 255)  # no masks: unknown classes
    for crop, points, seen in zip(images, keypoints, visible):
        for k in np.nonzero(seen)[0]:
            x, y = np.rint(points[k]).astype(int)
            window = crop[max(0, y - 3):y + 4, max(0, x - 3):x + 4]
            assert window.max() > 150  # a blob under every moved keypoint
        # a mirror swaps left and right, so the animal keeps its handedness: the turn from
        # nose→left ear to nose→right ear has the same sign in every crop
        a, b = points[1] - points[0], points[2] - points[0]
        assert a[0] * b[1] - a[1] * b[0] > 0


def test_deeplabcut_labelled_frames_of_the_real_project(shared_data) -> None:
    project = shared_data / "dlc_openfield"
    frames = deeplabcut_labelled_frames(project)
    assert frames.names == ("snout", "leftear", "rightear", "tailbase")
    assert frames.images.shape == (2, 480, 640) and frames.images.dtype == np.uint8
    np.testing.assert_allclose(frames.keypoints_px[0, 0], [21.521, 265.428])
    assert "114 without their image" in frames.source
    with pytest.raises(DetectorInputError, match="is it a DeepLabCut project folder"):
        deeplabcut_labelled_frames(shared_data / "gltf")


def test_coco_keypoints_are_pixel_indices_and_bad_files_are_refused(tmp_path) -> None:
    import cv2

    for i in range(2):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), np.full((48, 64), 40 * i, np.uint8))
    document = {
        "images": [{"id": 1, "file_name": "f0.png"}, {"id": 2, "file_name": "f1.png"}],
        "annotations": [{"id": 10, "image_id": 1, "keypoints": [10.5, 20.5, 2, 0, 0, 0]},
                        {"id": 11, "image_id": 2, "keypoints": [30.0, 5.0, 1, 7.0, 8.0, 2]}],
        "categories": [{"id": 1, "name": "mouse", "keypoints": ["snout", "tailbase"]}],
    }
    (tmp_path / "labels.json").write_text(json.dumps(document))
    frames = coco_keypoints(tmp_path / "labels.json")
    np.testing.assert_allclose(frames.keypoints_px[0, 0], [10.5, 20.5])
    assert np.isnan(frames.keypoints_px[0, 1]).all() and frames.visible.tolist() == [[True, False], [True, True]]
    (tmp_path / "bad.json").write_text('{"images": []}')
    with pytest.raises(DetectorInputError, match="not a COCO keypoint file"):
        coco_keypoints(tmp_path / "bad.json")
    document["annotations"].append({"id": 12, "image_id": 3, "keypoints": [1, 2, 2, 3, 4, 2]})
    (tmp_path / "dangling.json").write_text(json.dumps(document))
    with pytest.raises(DetectorInputError, match="annotation 12 names image 3"):
        coco_keypoints(tmp_path / "dangling.json")
    with pytest.raises(DetectorInputError, match="no annotations with an image in"):
        coco_keypoints(tmp_path / "labels.json", tmp_path / "elsewhere")


def test_a_coco_file_that_sleap_io_writes_from_the_real_deeplabcut_project_reads_as_the_project(shared_data, tmp_path) -> None:
    """A COCO file by another tool (sleap-io's writer) of real labels: the same images and the
    same keypoints, name by name, as the DeepLabCut reader gives for the project itself."""
    sio = pytest.importorskip("sleap_io", reason='the COCO writer is sleap-io\'s (pip install "armo[io]")')
    import pandas as pd

    project = shared_data / "dlc_openfield"
    table_path = next(project.glob("labeled-data/*/CollectedData_*.csv"))
    image_names = [Path(str(name)).name for name in pd.read_csv(table_path, header=[0, 1, 2], index_col=0).index]
    coco_path = tmp_path / "labels.json"
    sio.save_coco(sio.load_dlc(str(table_path)), str(coco_path), image_filenames=image_names)
    from_coco = coco_keypoints(coco_path, table_path.parent)
    from_project = deeplabcut_labelled_frames(project)
    assert len(from_coco) == len(from_project) == 2 and "114 without their image" in from_coco.source
    np.testing.assert_array_equal(from_coco.images, from_project.images)
    order = [from_coco.names.index(name) for name in from_project.names]
    np.testing.assert_allclose(from_coco.keypoints_px[:, order], from_project.keypoints_px, atol=1e-9)
    np.testing.assert_array_equal(from_coco.visible[:, order], from_project.visible)


@pytest.fixture
def torch():
    return pytest.importorskip("torch", reason='training detectors needs PyTorch (pip install "armo[train]")')


def test_the_exported_model_computes_what_the_network_does(tmp_path, torch) -> None:
    import onnxruntime

    from armo.detection.training.network import DetectorNet
    from armo.detection.training.train import export_onnx, load_network, save_weights

    torch.manual_seed(0)
    net = DetectorNet(3).eval()
    names = ("nose", "left_ear", "right_ear")
    path = export_onnx(net, tmp_path / "net.onnx", names, name="test", threads=1)
    x = torch.randn(2, 1, 96, 128)
    with torch.no_grad():
        heat, seg = net(x)
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got_heat, got_seg = session.run(["heatmaps", "segmentation"], {"image": x.numpy()})
    np.testing.assert_allclose(got_heat, heat.numpy(), atol=1e-5)
    np.testing.assert_allclose(got_seg, seg.numpy(), atol=1e-4)
    detector = armo.Detector.load(path, threads=1)
    assert detector.keypoint_names == names and detector.contract.fixed_size is False
    again, again_names = load_network(save_weights(net, tmp_path / "net.npz", names), threads=1)
    with torch.no_grad():
        np.testing.assert_array_equal(again(x)[0].numpy(), heat.numpy())
    assert again_names == names


def test_keypoints_of_a_lab_are_matched_to_the_models_by_name_aliases_and_map() -> None:
    from armo.detection.training.fine_tune import match_keypoints
    from armo.keypoint_files import KeypointMap

    model = [k.name for k in armo.BodyModel.load().keypoints]
    assert [None if m is None else model[m] for m in match_keypoints(["snout", "leftear", "rightear", "tailbase", "belly"], model)] \
        == ["nose", "left_ear", "right_ear", "tail_base", None]
    mapping = KeypointMap.from_dict({"keypoints": {"belly": "tail_base"}})
    assert model[match_keypoints(["belly"], model, mapping)[0]] == "tail_base"


def test_train_detector_fine_tunes_on_the_real_deeplabcut_project(shared_data, tmp_path, capsys, torch) -> None:
    from armo.cli import main
    from armo.detection.training.fine_tune import DEFAULT_WEIGHTS_PATH

    start = ["--start", str(DEFAULT_WEIGHTS_PATH)] if DEFAULT_WEIGHTS_PATH.is_file() else ["--from-scratch"]
    out = tmp_path / "lab.onnx"
    assert main(["train-detector", "--deeplabcut", str(shared_data / "dlc_openfield"), *start, "--held-out", "0.5",
                 "--steps", "150", "--threads", "2", "--output", str(out)]) == 0
    text = capsys.readouterr().out
    before, after = (float(v) for v in
                     __import__("re").search(r"median keypoint error ([0-9.]+) px before, ([0-9.]+) px after", text).groups())
    assert after < before, text
    mapping = tmp_path / "map.toml"
    mapping.write_text('[keypoints]\nsnout = "nose"\nleftear = "left_ear"\nrightear = "right_ear"\ntailbase = "tail_base"\n')
    detector = armo.Detector.load(out, keypoint_map=mapping)
    assert detector.keypoint_names == ("snout", "leftear", "rightear", "tailbase")
    assert out.with_suffix(".npz").is_file()


def test_fine_tuning_mixes_renders_under_the_labs_names(shared_data, tmp_path, torch) -> None:
    from armo.detection.training import rendered_images
    from armo.detection.training.fine_tune import DEFAULT_WEIGHTS_PATH, fine_tune, renamed

    frames = deeplabcut_labelled_frames(shared_data / "dlc_openfield")
    renders = rendered_images(1, 1, seed=5000)
    match = [4 if n == "leftear" else None for n in frames.names]  # the model's left_ear only
    mixed = renamed(renders, frames.names, match)
    assert mixed.names == frames.names and not mixed.visible[:, [0, 2, 3]].any()
    np.testing.assert_array_equal(mixed.keypoints_px[:, 1], renders.keypoints_px[:, 4])
    report = fine_tune(frames, tmp_path / "mixed.onnx", start=DEFAULT_WEIGHTS_PATH if DEFAULT_WEIGHTS_PATH.is_file() else None,
                       from_scratch=not DEFAULT_WEIGHTS_PATH.is_file(), renders=renders, held_out_fraction=0.5,
                       minutes=None, steps=3, threads=1, log=None)
    assert report.output.is_file() and report.n_training == 1 and report.n_held_out == 1
    assert report.matched == {"snout": "nose", "leftear": "left_ear", "rightear": "right_ear", "tailbase": "tail_base"} \
        or not DEFAULT_WEIGHTS_PATH.is_file()

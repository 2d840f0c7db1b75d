"""Small, exactly understood ONNX detectors for the tests, built with onnx's helpers.

- :func:`colour_channel_model`: RGB input of any size; heatmap k is colour channel k (so a test
  draws keypoint k as a Gaussian blob in channel k), segmentation logits say "mouse" where the
  mean of the channels exceeds 0.3 (of 255). Output stride 1 (heatmaps) and ``seg_stride``.
- :func:`letterbox_grey_model`: grey input fixed at 160 × 120 and batch 1; heatmap k is the image
  within the k-th vertical strip of the input, average-pooled to stride 2; segmentation logits
  pooled to stride 4. It checks the letterbox and the strides being undone.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

onnx = __import__("pytest").importorskip("onnx", reason="building test detectors needs onnx (pip install 'armo[test]')")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

CLASSES = ["background", "mouse", "treadmill", "occluder"]


def _metadata(names: Sequence[str], channels: int, *, scale: float = 1 / 255, mean: Optional[list] = None,
              std: Optional[list] = None, extra: Optional[dict] = None) -> dict:
    meta = {
        "armo_contract": "1",
        "armo_keypoints": json.dumps(list(names)),
        "armo_input": json.dumps({"scale": scale, "mean": mean or [0.0] * channels, "std": std or [1.0] * channels,
                                  "size_multiple": 8}),
        "armo_classes": json.dumps(CLASSES),
        "armo_name": "test",
    }
    meta.update(extra or {})
    return {k: v for k, v in meta.items() if v is not None}


def _save(graph, path: Path, meta: dict) -> Path:
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="armo-tests")
    model.ir_version = 8
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _segmentation_nodes(source: str, channels: int, stride: int, threshold: float = 0.3) -> tuple[list, list]:
    weight = np.zeros((4, channels, 1, 1), np.float32)
    weight[0, :, 0, 0], weight[1, :, 0, 0] = -1.0 / channels, 1.0 / channels
    bias = np.array([threshold, -threshold, -1.0, -1.0], np.float32)
    inits = [numpy_helper.from_array(weight, "seg_w"), numpy_helper.from_array(bias, "seg_b")]
    if stride == 1:
        return [helper.make_node("Conv", [source, "seg_w", "seg_b"], ["segmentation"])], inits
    return [helper.make_node("Conv", [source, "seg_w", "seg_b"], ["seg_full"]),
            helper.make_node("AveragePool", ["seg_full"], ["segmentation"], kernel_shape=[stride, stride],
                             strides=[stride, stride])], inits


def colour_channel_model(path: Path, names: Sequence[str] = ("nose", "left_ear", "right_ear"), *, seg_stride: int = 1,
                         segmentation: bool = True, outputs_named: str = "heatmaps", mean: Optional[list] = None,
                         std: Optional[list] = None, extra_meta: Optional[dict] = None) -> Path:
    image = helper.make_tensor_value_info("image", TensorProto.FLOAT, ["n", 3, "h", "w"])
    outs = [helper.make_tensor_value_info(outputs_named, TensorProto.FLOAT, ["n", 3, "h", "w"])]
    nodes, inits = [helper.make_node("Identity", ["image"], [outputs_named])], []
    if segmentation:
        nodes, inits = nodes + _segmentation_nodes("image", 3, seg_stride)[0], _segmentation_nodes("image", 3, seg_stride)[1]
        outs.append(helper.make_tensor_value_info("segmentation", TensorProto.FLOAT, ["n", 4, "hs", "ws"]))
    graph = helper.make_graph(nodes, "colour_channels", [image], outs, initializer=inits)
    return _save(graph, path, _metadata(names, 3, mean=mean, std=std, extra=extra_meta))


def letterbox_grey_model(path: Path, names: Sequence[str] = ("nose", "tail_base"), *, width: int = 160,
                         height: int = 120) -> Path:
    k = len(names)
    strips = np.zeros((1, k, height, width), np.float32)
    edges = np.linspace(0, width, k + 1).round().astype(int)
    for i in range(k):
        strips[0, i, :, edges[i]:edges[i + 1]] = 1.0
    image = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 1, height, width])
    nodes = [
        helper.make_node("Mul", ["image", "strips"], ["masked"]),
        helper.make_node("AveragePool", ["masked"], ["heatmaps"], kernel_shape=[2, 2], strides=[2, 2]),
    ]
    seg_nodes, seg_inits = _segmentation_nodes("image", 1, 4)
    outs = [helper.make_tensor_value_info("heatmaps", TensorProto.FLOAT, [1, k, height // 2, width // 2]),
            helper.make_tensor_value_info("segmentation", TensorProto.FLOAT, [1, 4, height // 4, width // 4])]
    graph = helper.make_graph(nodes + seg_nodes, "letterbox_grey", [image], outs,
                              initializer=[numpy_helper.from_array(strips, "strips")] + seg_inits)
    return _save(graph, path, _metadata(names, 1))


def blob_image(width: int, height: int, centres_xy: np.ndarray, sigma_px: float, *, channels: Optional[int] = None,
               amplitude: float = 250.0) -> np.ndarray:
    """Gaussian blobs; with ``channels`` blob k goes into channel k, else all into one grey image."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    planes = [amplitude * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sigma_px ** 2)) if np.isfinite([cx, cy]).all()
              else np.zeros_like(x) for cx, cy in centres_xy]  # NaN: no blob (an unseen keypoint)
    if channels is None:
        return np.clip(np.rint(np.sum(planes, axis=0)), 0, 255).astype(np.uint8)
    image = np.zeros((height, width, channels))
    for k, plane in enumerate(planes):
        image[..., k] = plane
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)

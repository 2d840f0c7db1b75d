"""The detector contract of docs/detector.md, read and checked from an onnxruntime session.

Everything a model declares (input layout, normalisation, keypoint names, classes) is checked
once, at load time, so that a model which breaks the contract is refused with one clear
:class:`~armo.errors.DetectorModelError` instead of failing or, worse, decoding wrongly later.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Optional

from armo.errors import DetectorModelError

__all__ = ["CLASSES", "CONTRACT_VERSION", "ModelContract", "read_contract"]

#: Segmentation classes, in logit order.
CLASSES = ("background", "mouse", "treadmill", "occluder")
#: The value of the ``armo_contract`` metadata key this armo reads.
CONTRACT_VERSION = "1"
HEATMAPS = "heatmaps"
SEGMENTATION = "segmentation"
ACTIVATIONS = ("none", "sigmoid")


@dataclass(frozen=True)
class ModelContract:
    """What a model declares. Sizes are None where the model leaves them dynamic."""

    source: str
    name: str
    input_name: str
    channels: int
    batch: Optional[int]
    height_px: Optional[int]
    width_px: Optional[int]
    size_multiple: int
    scale: float
    mean: tuple[float, ...]
    std: tuple[float, ...]
    keypoint_names: tuple[str, ...]
    has_segmentation: bool
    heatmap_activation: str

    @property
    def fixed_size(self) -> bool:
        return self.height_px is not None and self.width_px is not None


def _fixed(dim: Any) -> Optional[int]:
    return int(dim) if isinstance(dim, int) and dim > 0 else None


def _json(meta: dict, key: str, source: str) -> Any:
    try:
        return json.loads(meta[key])
    except (TypeError, ValueError) as error:
        raise DetectorModelError(f"{source}: metadata {key!r} is not valid JSON ({error}): {meta[key]!r}") from None


def _numbers(value: Any, count: int, what: str, source: str, *, positive: bool = False) -> tuple[float, ...]:
    if (not isinstance(value, list) or len(value) != count
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            or (positive and not all(v > 0 for v in value))):
        raise DetectorModelError(f"{source}: metadata armo_input {what!r} must be a list of {count} "
                                 f"{'positive ' if positive else ''}numbers (one per input channel), got {value!r}")
    return tuple(float(v) for v in value)


def read_contract(session: Any, source: str) -> ModelContract:
    """Checks an ``onnxruntime.InferenceSession`` against the contract and returns what it declares.

    Raises:
        DetectorModelError: naming what is wrong (inputs, outputs, a metadata key).
    """
    inputs = session.get_inputs()
    if len(inputs) != 1:
        raise DetectorModelError(f"{source}: the model must have exactly one input (N, C, H, W) float32, "
                                 f"it has {len(inputs)}: {[i.name for i in inputs]}")
    image = inputs[0]
    if image.type != "tensor(float)" or len(image.shape) != 4:
        raise DetectorModelError(f"{source}: input {image.name!r} must be a float32 tensor (N, C, H, W), "
                                 f"it is {image.type} of shape {image.shape}")
    channels = _fixed(image.shape[1])
    if channels not in (1, 3):
        raise DetectorModelError(f"{source}: input {image.name!r} must have a fixed channel count of 1 (grey) "
                                 f"or 3 (RGB), it has {image.shape[1]!r}")
    height, width = _fixed(image.shape[2]), _fixed(image.shape[3])
    if (height is None) != (width is None):
        raise DetectorModelError(f"{source}: input {image.name!r} must fix both H and W or neither, "
                                 f"its shape is {image.shape}")

    outputs = {o.name: o for o in session.get_outputs()}
    if HEATMAPS not in outputs:
        raise DetectorModelError(f"{source}: the model has no output named {HEATMAPS!r} (N, K, h, w); "
                                 f"its outputs are {sorted(outputs)}")
    for name in (HEATMAPS, SEGMENTATION):
        if name in outputs and (outputs[name].type != "tensor(float)" or len(outputs[name].shape) != 4):
            raise DetectorModelError(f"{source}: output {name!r} must be a float32 tensor of rank 4, "
                                     f"it is {outputs[name].type} of shape {outputs[name].shape}")
    has_segmentation = SEGMENTATION in outputs
    if has_segmentation:
        classes = outputs[SEGMENTATION].shape[1]
        if _fixed(classes) is not None and classes != len(CLASSES):
            raise DetectorModelError(f"{source}: output {SEGMENTATION!r} must have {len(CLASSES)} class channels "
                                     f"{list(CLASSES)}, it has {classes}")

    meta = dict(session.get_modelmeta().custom_metadata_map)
    missing = [k for k in ("armo_contract", "armo_keypoints", "armo_input") if k not in meta]
    if missing:
        raise DetectorModelError(f"{source}: metadata {missing} missing; an armo detector declares armo_contract, "
                                 f"armo_keypoints and armo_input (docs/detector.md); it has {sorted(meta)}")
    if meta["armo_contract"] != CONTRACT_VERSION:
        raise DetectorModelError(f"{source}: armo_contract is {meta['armo_contract']!r}; this armo reads "
                                 f"contract {CONTRACT_VERSION!r}")
    names = _json(meta, "armo_keypoints", source)
    if (not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names)):
        raise DetectorModelError(f"{source}: armo_keypoints must be a non-empty JSON list of names, got {names!r}")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise DetectorModelError(f"{source}: armo_keypoints names {repeated} more than once")
    k = _fixed(outputs[HEATMAPS].shape[1])
    if k is not None and k != len(names):
        raise DetectorModelError(f"{source}: output {HEATMAPS!r} has {k} channels but armo_keypoints "
                                 f"names {len(names)} keypoints")
    normalisation = _json(meta, "armo_input", source)
    if not isinstance(normalisation, dict):
        raise DetectorModelError(f"{source}: armo_input must be a JSON object, got {normalisation!r}")
    unknown = sorted(set(normalisation) - {"scale", "mean", "std", "size_multiple"})
    if unknown:
        raise DetectorModelError(f"{source}: armo_input has unknown keys {unknown}; it takes scale, mean, std, size_multiple")
    scale = normalisation.get("scale")
    if not isinstance(scale, (int, float)) or isinstance(scale, bool) or not scale > 0:
        raise DetectorModelError(f"{source}: armo_input 'scale' must be a number > 0 (1/255 for [0, 1] inputs), got {scale!r}")
    mean = _numbers(normalisation.get("mean"), channels, "mean", source)
    std = _numbers(normalisation.get("std"), channels, "std", source, positive=True)
    multiple = normalisation.get("size_multiple", 32)
    if not isinstance(multiple, int) or isinstance(multiple, bool) or multiple < 1:
        raise DetectorModelError(f"{source}: armo_input 'size_multiple' must be an integer >= 1, got {multiple!r}")
    if "armo_classes" in meta:
        classes = _json(meta, "armo_classes", source)
        if classes != list(CLASSES):
            raise DetectorModelError(f"{source}: armo_classes must be {list(CLASSES)}, got {classes!r}")
    activation = meta.get("armo_heatmap_activation", "none")
    if activation not in ACTIVATIONS:
        raise DetectorModelError(f"{source}: armo_heatmap_activation must be one of {list(ACTIVATIONS)}, got {activation!r}")
    return ModelContract(
        source=source, name=meta.get("armo_name", "detector"), input_name=image.name, channels=channels,
        batch=_fixed(image.shape[0]), height_px=height, width_px=width, size_multiple=multiple,
        scale=float(scale), mean=mean, std=std, keypoint_names=tuple(names),
        has_segmentation=has_segmentation, heatmap_activation=activation,
    )

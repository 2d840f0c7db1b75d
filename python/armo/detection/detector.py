"""``armo.Detector``: a keypoint and segmentation model (ONNX, docs/detector.md) on onnxruntime."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional, Sequence, Union

import numpy as np

from armo.detection.contract import CLASSES, HEATMAPS, SEGMENTATION, ModelContract, read_contract
from armo.detection.decoding import class_masks, heatmap_peaks
from armo.detection.geometry import Placement, placement
from armo.errors import DetectorInputError, DetectorModelError, KeypointMapError, MissingDependencyError
from armo.optional import require

if TYPE_CHECKING:
    from armo.body_model import BodyModel
    from armo.keypoint_files.keypoint_map import KeypointMap

__all__ = ["Detector", "Detections", "DEFAULT_DETECTOR_PATH"]

PathLike = Union[str, "os.PathLike[str]"]

#: Where the default model lives (trained by assets/train_detector.py; issue 10 §3).
DEFAULT_DETECTOR_PATH = Path(__file__).resolve().parents[1] / "assets" / "detector.onnx"
#: GPU providers used, in this order, when onnxruntime offers them.
GPU_PROVIDERS = ("CUDAExecutionProvider", "ROCMExecutionProvider", "CoreMLExecutionProvider", "DmlExecutionProvider")


@dataclass(frozen=True)
class Detections:
    """What :meth:`Detector.detect` found in B images.

    Attributes:
        keypoints: (B, K, 3) float64: x px, y px (image pixels, OpenCV's convention), confidence in [0, 1].
        masks: (B, H, W) uint8 class labels (0 background, 1 mouse, 2 treadmill, 3 occluder) at
            image resolution, or None for a model without a segmentation output.
        keypoint_names: the K names, in the order of ``keypoints``.
    """

    keypoints: np.ndarray
    masks: Optional[np.ndarray]
    keypoint_names: tuple[str, ...]
    classes: tuple[str, ...] = CLASSES

    def mouse_masks(self) -> np.ndarray:
        """(B, H, W) bool: the mouse's pixels, as ``armo.point_clouds.clean_cloud`` takes them."""
        if self.masks is None:
            raise DetectorInputError("these detections have no masks: the model has no segmentation output")
        return self.masks == CLASSES.index("mouse")


def _providers(ort: Any, requested: Optional[Sequence[str]]) -> list[str]:
    available = list(ort.get_available_providers())
    if requested is not None:
        missing = [p for p in requested if p not in available]
        if missing:
            raise DetectorModelError(f"onnxruntime here has no providers {missing}; it has {available}")
        return list(requested)
    return [p for p in GPU_PROVIDERS if p in available] + ["CPUExecutionProvider"]


class Detector:
    """A loaded keypoint and segmentation model. Load with :meth:`Detector.load`."""

    def __init__(self, session: Any, contract: ModelContract, batch_size: int) -> None:
        self._session = session
        self.contract = contract
        self.batch_size = batch_size

    @classmethod
    def load(cls, path: Optional[PathLike] = None, *, threads: Optional[int] = None,
             providers: Optional[Sequence[str]] = None, batch_size: int = 8,
             model: Optional["BodyModel"] = None, keypoint_map: Union["KeypointMap", PathLike, None] = None,
             check_keypoints: bool = True) -> "Detector":
        """Loads an ONNX model that honours docs/detector.md (``None``: armo's default model).

        Args:
            path: the ``.onnx`` file.
            threads: onnxruntime's intra-op threads (None: onnxruntime's choice, all cores).
            providers: onnxruntime execution providers, in order of preference (None: the GPU
                providers onnxruntime offers here, then the CPU).
            batch_size: images per inference call.
            model: the body model the keypoints must fit (default: the default mouse).
            keypoint_map: a keypoint map (or its TOML file) from the model's keypoint names to
                the body model's; without one the names must be the body model's own.
            check_keypoints: False skips that check (measuring a detector of another animal).

        Raises:
            DetectorModelError: no such file, not an ONNX model, or a model that breaks the contract.
            MissingDependencyError: onnxruntime is not installed.
        """
        ort = require("onnxruntime", "running a detector", MissingDependencyError, "pip install onnxruntime")
        file = Path(DEFAULT_DETECTOR_PATH if path is None else path)
        if not file.is_file():
            if path is None:
                raise DetectorModelError(
                    f"armo's default detector ({file}) is not part of this installation yet; pass the path "
                    f"of an ONNX model that honours docs/detector.md")
            raise DetectorModelError(f"detector model {str(file)!r} does not exist")
        if not (isinstance(batch_size, int) and not isinstance(batch_size, bool) and batch_size >= 1):
            raise DetectorInputError(f"Detector.load: batch_size must be an integer >= 1, got {batch_size!r}")
        options = ort.SessionOptions()
        if threads is not None:
            if not (isinstance(threads, int) and not isinstance(threads, bool) and threads >= 1):
                raise DetectorInputError(f"Detector.load: threads must be an integer >= 1 or None, got {threads!r}")
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
        options.log_severity_level = 3
        source = str(file)
        try:
            session = ort.InferenceSession(source, sess_options=options, providers=_providers(ort, providers))
        except DetectorModelError:
            raise
        except Exception as error:  # onnxruntime raises its own exception types for unreadable models
            raise DetectorModelError(f"{source}: onnxruntime cannot load it as an ONNX model: {error}") from None
        contract = read_contract(session, source)
        if check_keypoints:
            _check_keypoint_names(contract, model, keypoint_map)
        return cls(session, contract, batch_size if contract.batch is None else contract.batch)

    @property
    def keypoint_names(self) -> tuple[str, ...]:
        return self.contract.keypoint_names

    @property
    def providers(self) -> list[str]:
        return list(self._session.get_providers())

    def __repr__(self) -> str:
        c = self.contract
        size = f"{c.width_px}x{c.height_px}" if c.fixed_size else "any size"
        return (f"Detector({c.source!r}: {len(c.keypoint_names)} keypoints, {'grey' if c.channels == 1 else 'RGB'} "
                f"input {size}, {'with' if c.has_segmentation else 'without'} segmentation, {self.providers[0]})")

    def detect(self, images: Any) -> Detections:
        """Keypoints and masks of B images: (B, H, W) grey or (B, H, W, 3) RGB uint8 (one image
        without the B axis is taken as B = 1).

        Raises:
            DetectorInputError: images that are not uint8 (B, H, W) or (B, H, W, 3).
        """
        batch = _checked_images(images)
        keypoints, masks = [], []
        # decoding batch i overlaps inference of batch i + 1 (onnxruntime releases the GIL)
        from concurrent.futures import ThreadPoolExecutor

        def collect(job) -> None:
            k, m = job.result()
            keypoints.append(k)
            masks.extend(m)

        with ThreadPoolExecutor(max_workers=1) as decoder:
            pending = []
            for start in range(0, len(batch), self.batch_size):
                outputs, place, count = self._infer(batch[start:start + self.batch_size])
                pending.append(decoder.submit(self._decode, outputs, place, count))
                if len(pending) > 1:
                    collect(pending.pop(0))
            for job in pending:
                collect(job)
        return Detections(
            keypoints=np.concatenate(keypoints) if keypoints else np.zeros((0, len(self.keypoint_names), 3)),
            masks=(np.stack(masks) if masks else np.zeros((0,) + batch.shape[1:3], np.uint8)) if self.contract.has_segmentation else None,
            keypoint_names=self.keypoint_names,
        )

    # ------------------------------------------------------------------------------------------
    def _prepare(self, images: np.ndarray) -> tuple[np.ndarray, Placement]:
        import cv2

        c = self.contract
        height, width = images.shape[1:3]
        place = placement(width, height, input_width=c.width_px, input_height=c.height_px, size_multiple=c.size_multiple)
        (in_w, in_h), (new_w, new_h) = place.input_size, place.resized_size
        count = len(images) if c.batch is None else c.batch
        tensor = np.zeros((count, c.channels, in_h, in_w), np.float32)
        shrink = new_w < width or new_h < height
        if images.ndim == 4 and c.channels == 1:
            images = np.stack([cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for image in images])
        if (new_w, new_h) != (width, height):
            interpolation = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
            images = np.stack([cv2.resize(image, (new_w, new_h), interpolation=interpolation) for image in images])
        pixels = images.astype(np.float32)
        for ch in range(c.channels):
            source = pixels if pixels.ndim == 3 else pixels[..., ch]  # grey images feed every channel
            # (p·scale − mean)/std as one multiply-add over the batch
            np.multiply(source, np.float32(c.scale / c.std[ch]), out=tensor[:len(images), ch, :new_h, :new_w])
            tensor[:len(images), ch, :new_h, :new_w] -= np.float32(c.mean[ch] / c.std[ch])
        return tensor, place

    def _infer(self, images: np.ndarray) -> tuple[list, Placement, int]:
        c = self.contract
        tensor, place = self._prepare(images)
        wanted = [HEATMAPS] + ([SEGMENTATION] if c.has_segmentation else [])
        try:
            outputs = self._session.run(wanted, {c.input_name: tensor})
        except Exception as error:  # onnxruntime's own exception types
            raise DetectorModelError(f"{c.source}: inference failed on a batch of {tensor.shape} ({error})") from None
        return outputs, place, len(images)

    def _decode(self, outputs: list, place: Placement, n: int) -> tuple[np.ndarray, list[np.ndarray]]:
        c = self.contract
        heatmaps = np.asarray(outputs[0])
        batch = n if c.batch is None else c.batch
        self._check_output(HEATMAPS, heatmaps, batch, len(c.keypoint_names))
        heatmaps = heatmaps[:n]
        if c.heatmap_activation == "sigmoid":
            heatmaps = 1.0 / (1.0 + np.exp(-heatmaps.astype(np.float64)))
        grid_h, grid_w = heatmaps.shape[2:]
        cells, peak = heatmap_peaks(heatmaps)
        keypoints = np.empty((n, heatmaps.shape[1], 3))
        keypoints[..., :2] = place.grid_to_image(cells, grid_w, grid_h)
        keypoints[..., 2] = np.clip(peak, 0.0, 1.0)
        masks: list[np.ndarray] = []
        if c.has_segmentation:
            logits = np.asarray(outputs[1])
            self._check_output(SEGMENTATION, logits, batch, len(CLASSES))
            masks = class_masks(logits[:n], place)
        return keypoints, masks

    def _check_output(self, name: str, value: np.ndarray, batch: int, channels: int) -> None:
        if value.ndim != 4 or value.shape[0] != batch or value.shape[1] != channels or min(value.shape[2:]) < 1:
            raise DetectorModelError(f"{self.contract.source}: output {name!r} has shape {value.shape} for an input batch "
                                     f"of {batch}; the contract wants ({batch}, {channels}, h, w)")
        if not np.all(np.isfinite(value)):
            raise DetectorModelError(f"{self.contract.source}: output {name!r} holds NaN or infinite values")


def _checked_images(images: Any) -> np.ndarray:
    batch = np.asarray(images)
    if batch.dtype != np.uint8:
        raise DetectorInputError(f"Detector.detect: images must be uint8, got {batch.dtype}")
    if batch.ndim == 2 or (batch.ndim == 3 and batch.shape[-1] == 3):
        batch = batch[None]  # one image without the batch axis ((H, W, 3) is colour, never 3-pixel-wide grey)
    if not (batch.ndim == 3 or (batch.ndim == 4 and batch.shape[-1] == 3)):
        raise DetectorInputError(f"Detector.detect: images must be (B, H, W) grey or (B, H, W, 3) RGB, got shape {batch.shape}")
    if batch.shape[1] < 1 or batch.shape[2] < 1:
        raise DetectorInputError(f"Detector.detect: empty images of shape {batch.shape}")
    return batch


def _check_keypoint_names(contract: ModelContract, model: Optional["BodyModel"], keypoint_map: Any) -> None:
    from armo.body_model import BodyModel
    from armo.keypoint_files.keypoint_map import KeypointMap

    body = model if model is not None else BodyModel.load()
    names = list(contract.keypoint_names)
    if keypoint_map is None:
        known = [k.name for k in body.keypoints]
        unknown = [n for n in names if n not in known]
        if unknown:
            raise DetectorModelError(
                f"{contract.source}: keypoints {unknown} are not keypoints of the body model, which has {known}; "
                f"pass keypoint_map= (a keypoint map TOML, see armo.keypoint_files.keypoint_map) to map them")
        return
    mapping = keypoint_map if isinstance(keypoint_map, KeypointMap) else KeypointMap.load(keypoint_map)
    try:
        mapping.check(names, where=f"the detector {contract.source}")
        mapping.model_for(body)
    except KeypointMapError as error:
        raise DetectorModelError(f"{contract.source}: its keypoint names do not fit the keypoint map: {error}") from None

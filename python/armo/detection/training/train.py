"""Training, measuring and exporting detectors (PyTorch: ``pip install "armo[train]"``).

Loss per crop: a weighted binary cross-entropy of the heatmap logits against Gaussian targets
(weight 1 + 10·target, so the few cells near a keypoint are not drowned by the background) plus
the cross-entropy of the segmentation logits, resampled bilinearly to the crop's pixels as the
detector's decoding does, against the true classes (unknown pixels ignored). Adam with a cosine
learning-rate decay over a time or step budget.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from armo.detection.contract import CLASSES
from armo.detection.training.crops import CropSettings, animal_centres, heatmap_targets, random_crops
from armo.detection.training.samples import LabelledImages

__all__ = ["TrainSettings", "train", "export_onnx", "save_weights", "load_network", "measure", "Measurement",
           "INPUT_MEAN", "INPUT_STD"]

INPUT_MEAN, INPUT_STD = 0.2, 0.25
CLASS_WEIGHTS = (1.0, 2.0, 1.0, 2.0)


@dataclass(frozen=True)
class TrainSettings:
    minutes: Optional[float] = 40.0
    max_steps: Optional[int] = None
    batch_size: int = 12
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    threads: int = 2
    seed: int = 0
    crops: CropSettings = field(default_factory=CropSettings)
    segmentation_weight: float = 0.5


def _torch(threads: int):
    import torch

    torch.set_num_threads(threads)
    return torch


def _batch(sets: Sequence[LabelledImages], centres: Sequence[np.ndarray], shares: np.ndarray, rng: np.random.Generator,
           settings: TrainSettings, torch):
    counts = rng.multinomial(settings.batch_size, shares)
    parts = [random_crops(s, rng, int(n), settings.crops, c) for s, c, n in zip(sets, centres, counts) if n > 0]
    images, keypoints, visible, masks = (np.concatenate([p[i] for p in parts]) for i in range(4))
    c = settings.crops
    x = (images.astype(np.float32) / 255.0 - INPUT_MEAN) / INPUT_STD
    heat = heatmap_targets(keypoints, visible, c.width_px, c.height_px, c.stride, c.heatmap_sigma_cells)
    return (torch.from_numpy(x[:, None]), torch.from_numpy(heat), torch.from_numpy(masks.astype(np.int64)))


def train(samples, settings: TrainSettings = TrainSettings(), *, network=None, shares: Optional[Sequence[float]] = None,
          log: Optional[Callable[[str], None]] = print):
    """Trains ``network`` (default: a new :class:`DetectorNet` for the samples' keypoints) on
    random crops of ``samples`` (one :class:`LabelledImages` or several with the same keypoint
    names, drawn in proportion to ``shares``, default equal); returns it in eval mode."""
    sets = [samples] if isinstance(samples, LabelledImages) else list(samples)
    if any(s.names != sets[0].names for s in sets):
        raise ValueError(f"training sets with different keypoint names: {[s.names for s in sets]}")
    share = np.full(len(sets), 1.0 / len(sets)) if shares is None else np.asarray(shares, float) / np.sum(shares)
    centres = [animal_centres(s) for s in sets]
    torch = _torch(settings.threads)
    from torch.nn import functional as F

    from armo.detection.training.network import DetectorNet

    torch.manual_seed(settings.seed)
    rng = np.random.default_rng(settings.seed)
    net = network if network is not None else DetectorNet(len(sets[0].names))
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")  # a GPU where one is present
    net.to(device).train()
    optimiser = torch.optim.AdamW(net.parameters(), lr=settings.learning_rate, weight_decay=settings.weight_decay)
    weights = torch.tensor(CLASS_WEIGHTS, device=device)
    start = time.monotonic()
    budget_s = None if settings.minutes is None else 60.0 * settings.minutes
    step, running = 0, None
    while True:
        elapsed = time.monotonic() - start
        progress = max(elapsed / budget_s if budget_s else 0.0, step / settings.max_steps if settings.max_steps else 0.0)
        if progress >= 1.0:
            break
        for group in optimiser.param_groups:
            group["lr"] = settings.learning_rate * 0.5 * (1.0 + math.cos(math.pi * progress))
        x, heat, masks = (t.to(device) for t in _batch(sets, centres, share, rng, settings, torch))
        logits, seg = net.heatmap_logits(x)
        weight = 1.0 + 10.0 * heat
        loss_kp = (F.binary_cross_entropy_with_logits(logits, heat, reduction="none") * weight).mean()
        loss = loss_kp
        if bool((masks != 255).any()):  # crops of labelled frames without masks carry no class targets
            seg_full = F.interpolate(seg, size=masks.shape[1:], mode="bilinear", align_corners=False)
            loss = loss + settings.segmentation_weight * F.cross_entropy(seg_full, masks, weight=weights, ignore_index=255)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        running = loss.item() if running is None else 0.98 * running + 0.02 * loss.item()
        step += 1
        if log is not None and step % 100 == 0:
            log(f"step {step}, {elapsed / 60:.1f} min: loss {running:.4f} (keypoints {loss_kp.item():.4f}), "
                f"lr {optimiser.param_groups[0]['lr']:.2e}")
    net.cpu().eval()
    if log is not None:
        log(f"trained {step} steps of {settings.batch_size} crops in {(time.monotonic() - start) / 60:.1f} min on {device}")
    return net


def export_onnx(net, path: Path, names: Sequence[str], *, name: str = "armo-default", threads: int = 2) -> Path:
    """Writes ``net`` as an ONNX model honouring docs/detector.md (grey input of any size that
    is a multiple of 16, dynamic batch)."""
    torch = _torch(threads)
    import onnx

    from armo.detection.training.network import SIZE_MULTIPLE

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    example = torch.zeros(1, 1, 192, 256)
    net.eval()
    torch.onnx.export(net, (example,), str(path), input_names=["image"],
                      output_names=["heatmaps", "segmentation"], opset_version=17, dynamo=False,
                      dynamic_axes={"image": {0: "n", 2: "h", 3: "w"}, "heatmaps": {0: "n", 2: "hh", 3: "hw"},
                                    "segmentation": {0: "n", 2: "sh", 3: "sw"}})
    net.eval()  # the exporter restores the mode it found; keep it evaluating
    model = onnx.load(str(path))
    meta = {
        "armo_contract": "1",
        "armo_keypoints": json.dumps(list(names)),
        "armo_input": json.dumps({"scale": 1.0 / 255.0, "mean": [INPUT_MEAN], "std": [INPUT_STD], "size_multiple": SIZE_MULTIPLE}),
        "armo_classes": json.dumps(list(CLASSES)),
        "armo_name": name,
    }
    del model.metadata_props[:]
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, str(path))
    return path


def save_weights(net, path: Path, names: Sequence[str]) -> Path:
    """The network's weights as a NumPy ``.npz`` (no pickled code), with its keypoint names, so
    that it can be fine-tuned again (:func:`load_network`)."""
    arrays = {f"state/{k}": v.detach().cpu().numpy() for k, v in net.state_dict().items()}
    arrays["keypoint_names"] = np.array(list(names))
    np.savez_compressed(path, **arrays)
    return Path(path)


def load_network(path: Path, threads: int = 2):
    """A :class:`DetectorNet` and its keypoint names from :func:`save_weights`'s file."""
    torch = _torch(threads)
    from armo.detection.training.network import DetectorNet

    with np.load(path, allow_pickle=False) as data:
        names = tuple(str(n) for n in data["keypoint_names"])
        state = {k[len("state/"):]: torch.from_numpy(data[k]) for k in data.files if k.startswith("state/")}
    net = DetectorNet(len(names))
    net.load_state_dict(state)
    return net.eval(), names


@dataclass(frozen=True)
class Measurement:
    """A detector measured on labelled images (distances in pixels)."""

    n_images: int
    n_keypoints: int
    median_px: float
    p90_px: float
    per_keypoint_median_px: dict
    mouse_iou: Optional[float]
    images_per_s: float

    def as_dict(self) -> dict:
        return {"n_images": self.n_images, "n_keypoints": self.n_keypoints, "median_px": self.median_px,
                "p90_px": self.p90_px, "per_keypoint_median_px": self.per_keypoint_median_px,
                "mouse_iou": self.mouse_iou, "images_per_s": self.images_per_s}


def measure(detector, samples: LabelledImages) -> Measurement:
    """Runs ``detector`` (an ``armo.Detector``) on every image; errors on the labelled keypoints
    whose names the detector has, IoU of the mouse masks pooled over all images."""
    start = time.perf_counter()
    found = detector.detect(samples.images)
    seconds = time.perf_counter() - start
    columns = [samples.names.index(n) if n in samples.names else -1 for n in detector.keypoint_names]
    errors, per = [], {}
    for k, col in enumerate(columns):
        if col < 0:
            continue
        seen = samples.visible[:, col]
        d = np.linalg.norm(found.keypoints[seen, k, :2] - samples.keypoints_px[seen, col], axis=1)
        errors.append(d)
        per[detector.keypoint_names[k]] = float(np.median(d)) if len(d) else float("nan")
    all_errors = np.concatenate(errors) if errors else np.zeros(0)
    iou = None
    if samples.masks is not None and found.masks is not None:
        truth, mine = samples.masks == 1, found.masks == 1
        iou = float((truth & mine).sum() / max(1, (truth | mine).sum()))
    return Measurement(len(samples), int(all_errors.size), float(np.median(all_errors)) if all_errors.size else float("nan"),
                       float(np.percentile(all_errors, 90)) if all_errors.size else float("nan"), per, iou,
                       len(samples) / seconds)

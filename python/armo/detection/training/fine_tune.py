"""Fine-tuning a detector on a lab's own labelled frames (``armo-fit train-detector``).

The lab's keypoint names become the new model's. Each is matched to a keypoint of the starting
network — through a keypoint map (lab body part → model keypoint), else by name after
normalising case, ``_``/``-`` and a few common aliases (snout → nose, tailbase → tail_base,
leftear → left_ear) — and its heatmap head starts from that keypoint's; unmatched ones start
fresh. Renders of the synthetic world can be mixed in (their matched keypoints, renamed).
The held-out frames are measured with the starting network (its matched keypoints) and with
the fine-tuned one, both run as exported ONNX models through :class:`armo.Detector`.
"""

from __future__ import annotations

import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from armo.detection.training.samples import LabelledImages
from armo.errors import DetectorInputError

__all__ = ["FineTuneReport", "fine_tune", "match_keypoints", "DEFAULT_WEIGHTS_PATH"]

DEFAULT_WEIGHTS_PATH = Path(__file__).resolve().parents[2] / "assets" / "detector_weights.npz"
ALIASES = {"snout": "nose", "tailbase": "tail_base", "tailtip": "tail_tip", "tailend": "tail_tip"}


def _normal(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


def match_keypoints(lab_names: Sequence[str], model_names: Sequence[str], keypoint_map=None) -> list[Optional[int]]:
    """For each lab keypoint, the index of the model keypoint it starts from (or None)."""
    by_normal = {_normal(n): i for i, n in enumerate(model_names)}
    out: list[Optional[int]] = []
    for name in lab_names:
        target = None
        if keypoint_map is not None and name in keypoint_map.keypoints:
            target = keypoint_map.keypoints[name].name
        if target is not None and target in model_names:
            out.append(list(model_names).index(target))
            continue
        key = _normal(name)
        key = _normal(ALIASES.get(key, key))
        out.append(by_normal.get(key))
    return out


def renamed(samples: LabelledImages, lab_names: Sequence[str], match: Sequence[Optional[int]]) -> LabelledImages:
    """Renders (model names) as a set of the lab's keypoints: matched ones copied, others unseen."""
    k = len(lab_names)
    kp = np.full((len(samples), k, 2), np.nan)
    vis = np.zeros((len(samples), k), bool)
    for j, m in enumerate(match):
        if m is not None:
            kp[:, j], vis[:, j] = samples.keypoints_px[:, m], samples.visible[:, m]
    return LabelledImages(samples.images, kp, vis, tuple(lab_names), samples.masks, samples.source)


def _with_head(net, match: Sequence[Optional[int]], threads: int):
    """A copy of ``net`` whose keypoint head has one output per lab keypoint."""
    import copy

    import torch

    torch.set_num_threads(threads)
    new = copy.deepcopy(net)
    old = net.keypoint_head
    head = torch.nn.Conv2d(old.in_channels, len(match), 1)
    torch.nn.init.normal_(head.weight, std=0.01)
    torch.nn.init.constant_(head.bias, -4.0)
    with torch.no_grad():
        for j, m in enumerate(match):
            if m is not None:
                head.weight[j] = old.weight[m]
                head.bias[j] = old.bias[m]
    new.keypoint_head = head
    return new


@dataclass(frozen=True)
class FineTuneReport:
    output: Path
    weights: Path
    names: tuple[str, ...]
    matched: dict
    n_training: int
    n_held_out: int
    before: object  # Measurement
    after: object


def fine_tune(labelled: LabelledImages, output: Path, *, start: Optional[Path] = None, from_scratch: bool = False,
              keypoint_map=None, renders: Optional[LabelledImages] = None, held_out_fraction: float = 0.2,
              minutes: Optional[float] = 5.0, steps: Optional[int] = None, threads: int = 2, seed: int = 0,
              log: Optional[Callable[[str], None]] = print) -> FineTuneReport:
    """Fine-tunes (or trains) a detector on ``labelled`` and exports it to ``output`` (ONNX) with
    its weights beside it (``.npz``); see the module docs."""
    import armo
    from armo.detection.training.network import DetectorNet
    from armo.detection.training.train import TrainSettings, export_onnx, load_network, measure, save_weights, train

    training, held_out = labelled.split(held_out_fraction, seed)
    names = labelled.names
    if from_scratch:
        net, model_names, match = DetectorNet(len(names)), names, [None] * len(names)
    else:
        weights = Path(start) if start is not None else DEFAULT_WEIGHTS_PATH
        if not weights.is_file():
            raise DetectorInputError(f"starting weights {weights} do not exist (a .npz written with a trained detector); "
                                     f"pass --start or --from-scratch")
        base, model_names = load_network(weights, threads)
        match = match_keypoints(names, model_names, keypoint_map)
        net = _with_head(base, match, threads)
    matched = {n: (model_names[m] if m is not None else None) for n, m in zip(names, match)}
    if log is not None:
        log(f"{labelled.source}: {len(training)} training, {len(held_out)} held-out frames; keypoints {matched}")
    with tempfile.TemporaryDirectory() as folder:
        start_model = export_onnx(net, Path(folder) / "start.onnx", names, name="start")
        before = measure(armo.Detector.load(start_model, threads=threads, check_keypoints=False), held_out)
    sets, shares = [training], [1.0]
    if renders is not None:
        sets.append(renamed(renders, names, match))
        shares.append(0.5)
    tuned = train(sets, TrainSettings(minutes=minutes, max_steps=steps, threads=threads, seed=seed, batch_size=8,
                                      learning_rate=1e-3 if not from_scratch else 2e-3),
                  network=net, shares=shares, log=log)
    output = Path(output)
    export_onnx(tuned, output, names, name=output.stem)
    weights_out = save_weights(tuned, output.with_suffix(".npz"), names)
    after = measure(armo.Detector.load(output, threads=threads, check_keypoints=False), held_out)
    return FineTuneReport(output, weights_out, names, matched, len(training), len(held_out), before, after)

"""``armo-fit detect``: keypoints and masks of videos and recordings by an ONNX detector.

::

    armo-fit detect cam_0.mp4 cam_1.mp4 --model my_detector.onnx --output detections/
    armo-fit detect 123456789012.bag --stream infrared_1 --model my_detector.onnx --output detections/

Writes ``<stem>.csv`` (DeepLabCut predictions) and ``<stem>_masks.h5`` per input
(docs/detector.md); the same command continues a stopped run.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from armo.errors import DetectorInputError

__all__ = ["add_detect_parser", "run_detect", "add_train_parser", "run_train"]


def add_detect_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Adds the ``detect`` command to ``armo-fit``'s subparsers (its ``run`` is :func:`run_detect`)."""
    parser = subparsers.add_parser(
        "detect", help="detect keypoints and masks in videos or RealSense recordings with an ONNX model",
        description="Runs a keypoint and segmentation model (ONNX, docs/detector.md) over every frame of each input and "
                    "writes <stem>.csv (DeepLabCut predictions, read by armo.read_keypoints and session files) and "
                    "<stem>_masks.h5 (class labels per pixel) into --output, as it goes; the same command continues a "
                    "stopped run.",
        epilog="Exit status: 0 done, 2 bad input, 130 interrupted (the frames written so far are kept).")
    parser.add_argument("inputs", nargs="+", metavar="INPUT",
                        help="videos (decoded by PyAV: pip install \"armo[video]\"), RealSense recordings (.bag/.db3) "
                             "or .npy arrays (T, H, W[, 3])")
    parser.add_argument("--model", default=None, help="the ONNX model (default: armo's default detector)")
    parser.add_argument("--output", "-o", required=True, help="folder for the detection files")
    parser.add_argument("--stream", default="infrared_1", choices=["infrared_1", "infrared_2", "color"],
                        help="a recording's stream to detect on (default: %(default)s)")
    parser.add_argument("--keypoint-map", default=None, metavar="TOML",
                        help="a keypoint map from the model's keypoint names to the body model's")
    parser.add_argument("--batch-size", type=int, default=8, help="images per inference call (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=None, help="onnxruntime threads (default: all cores)")
    parser.add_argument("--provider", action="append", default=None,
                        help="an onnxruntime execution provider, in order of preference (repeatable; default: GPU if present, then CPU)")
    parser.add_argument("--no-masks", action="store_true", help="keypoints only, no masks file")
    parser.add_argument("--overwrite", action="store_true", help="start afresh instead of continuing existing files")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(run=run_detect)
    return parser


def run_detect(args: argparse.Namespace) -> int:
    """``armo-fit detect``: detects each input, prints what was written; returns 0."""
    import sys

    from tqdm import tqdm

    from armo.detection.detector import Detector
    from armo.detection.over_sources import detect_source
    from armo.overlays.sources import open_source

    if args.batch_size < 1:
        raise DetectorInputError(f"--batch-size must be at least 1, got {args.batch_size}")
    stems = [Path(p).stem for p in args.inputs]
    repeated = sorted({s for s in stems if stems.count(s) > 1})
    if repeated:
        raise DetectorInputError(f"inputs {repeated} share a file name stem; their detection files would collide")
    detector = Detector.load(args.model, threads=args.threads, providers=args.provider, batch_size=args.batch_size,
                             keypoint_map=args.keypoint_map)
    sources = [open_source(p, stream=args.stream) for p in args.inputs]  # every input opens before any work
    for source, stem in zip(sources, stems):
        total = source.frame_numbers
        with tqdm(total=None if total is None else len(total), desc=stem, unit="frame", file=sys.stderr,
                  disable=args.no_progress) as bar:
            done = detect_source(detector, source, Path(args.output), stem, masks=not args.no_masks,
                                 overwrite=args.overwrite, progress=bar.update)
        kept = f", {done.skipped} were already done" if done.skipped else ""
        masks = f" and {done.masks_path}" if done.masks_path is not None else ""
        print(f"{source.name}: detected {done.detected} frames{kept}: {done.csv_path}{masks}")
    return 0


def add_train_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Adds ``train-detector`` (its ``run`` is :func:`run_train`)."""
    parser = subparsers.add_parser(
        "train-detector", help="fine-tune the default detector (or train one) on a lab's labelled frames",
        description="Fine-tunes armo's default detector (or --start weights, or a new network with --from-scratch) on "
                    "labelled frames of a DeepLabCut project and/or a COCO keypoint file, optionally mixed with renders "
                    "of the synthetic world, holding out a share of the frames; prints the held-out error of the starting "
                    "and the trained model and exports an ONNX model with the lab's keypoint names (docs/detector.md) and "
                    "its weights (.npz, to fine-tune again). Needs PyTorch: pip install \"armo[train]\".",
        epilog="Exit status: 0 done, 2 bad input, 130 interrupted.")
    parser.add_argument("--deeplabcut", metavar="PROJECT", help="a DeepLabCut project folder (labeled-data/*/CollectedData_*.csv)")
    parser.add_argument("--coco", metavar="JSON", help="a COCO keypoint file")
    parser.add_argument("--coco-images", metavar="FOLDER", help="the COCO file's images (default: beside it)")
    parser.add_argument("--start", metavar="WEIGHTS.npz", help="weights to start from (default: armo's default detector)")
    parser.add_argument("--from-scratch", action="store_true", help="train a new network instead of fine-tuning")
    parser.add_argument("--keypoint-map", metavar="TOML", help="the lab's body parts -> the starting model's keypoints")
    parser.add_argument("--renders", type=int, default=0, metavar="N", help="mix in renders of N synthetic sessions (default: none)")
    parser.add_argument("--held-out", type=float, default=0.2, help="share of the labelled frames held out (default: %(default)s)")
    parser.add_argument("--minutes", type=float, default=5.0, help="training time budget (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=None, help="stop after this many steps instead")
    parser.add_argument("--threads", type=int, default=2, help="PyTorch and onnxruntime threads (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", "-o", required=True, metavar="MODEL.onnx", help="the ONNX model to write")
    parser.set_defaults(run=run_train)
    return parser


def run_train(args: argparse.Namespace) -> int:
    """``armo-fit train-detector``: fine-tunes, prints the held-out errors; returns 0."""
    from armo.errors import MissingDependencyError
    from armo.optional import require

    require("torch", "training a detector", MissingDependencyError, 'pip install "armo[train]"')
    require("onnx", "exporting a detector", MissingDependencyError, 'pip install "armo[train]"')
    from armo.detection.training.fine_tune import fine_tune
    from armo.detection.training.samples import LabelledImages, coco_keypoints, deeplabcut_labelled_frames, rendered_images
    from armo.keypoint_files import KeypointMap

    if args.deeplabcut is None and args.coco is None:
        raise DetectorInputError("no labelled frames: give --deeplabcut PROJECT and/or --coco FILE.json")
    if not 0.0 < args.held_out < 1.0:
        raise DetectorInputError(f"--held-out must be between 0 and 1, got {args.held_out}")
    sets = []
    if args.deeplabcut is not None:
        sets.append(deeplabcut_labelled_frames(Path(args.deeplabcut)))
    if args.coco is not None:
        sets.append(coco_keypoints(Path(args.coco), None if args.coco_images is None else Path(args.coco_images)))
    labelled = sets[0] if len(sets) == 1 else LabelledImages.concatenate(sets, f"{sets[0].source} and {sets[1].source}")
    keymap = KeypointMap.load(args.keypoint_map) if args.keypoint_map else None
    renders = rendered_images(args.renders, 3, seed=5000) if args.renders > 0 else None
    report = fine_tune(labelled, Path(args.output), start=None if args.start is None else Path(args.start),
                       from_scratch=args.from_scratch, keypoint_map=keymap, renders=renders,
                       held_out_fraction=args.held_out, minutes=None if args.steps else args.minutes, steps=args.steps,
                       threads=args.threads, seed=args.seed)
    b, a = report.before, report.after
    print(f"held-out frames ({report.n_held_out}; {report.n_training} trained on): median keypoint error "
          f"{b.median_px:.2f} px before, {a.median_px:.2f} px after (90th percentile {b.p90_px:.2f} -> {a.p90_px:.2f} px)")
    print("per keypoint after: " + ", ".join(f"{k} {v:.2f}" for k, v in a.per_keypoint_median_px.items()))
    print(f"wrote {report.output} and {report.weights}")
    return 0

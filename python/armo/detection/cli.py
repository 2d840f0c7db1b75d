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

__all__ = ["add_detect_parser", "run_detect"]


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

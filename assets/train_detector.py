#!/usr/bin/env python3
"""Train armo's default detector on renders of the synthetic world and export it to
``python/armo/assets/detector.onnx`` (docs/detector.md; its weights, which ``armo-fit
train-detector`` fine-tunes, beside it as ``detector_weights.npz``), then measure it on renders
it never saw.

Run by the maintainers (``pip install ".[train]"``; about an hour on 2 CPU cores, a GPU is used
where present)::

    python assets/train_detector.py --minutes 40 --sessions 60 --frames 5

Training renders use seeds 1000, 1001, ...; the held-out renders seeds 900000, ..., which no
training session has. The measurement goes to ``bench/results/detector.json``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "python" / "armo" / "assets" / "detector.onnx"
TRAIN_SEED, HELD_OUT_SEED = 1000, 900000


def _render(args):
    from armo.detection.training import rendered_images

    seed, n_sessions, frames = args
    return rendered_images(n_sessions, frames, seed=seed)


def render_parallel(first_seed: int, n_sessions: int, frames: int, processes: int):
    from armo.detection.training import LabelledImages

    chunks = [(first_seed + i, 1, frames) for i in range(n_sessions)]
    with multiprocessing.get_context("spawn").Pool(processes) as pool:
        parts = pool.map(_render, chunks)
    return LabelledImages.concatenate(parts, f"renders of {n_sessions} sessions from seed {first_seed}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=40.0, help="training time budget")
    parser.add_argument("--sessions", type=int, default=60, help="synthetic sessions rendered for training")
    parser.add_argument("--frames", type=int, default=5, help="frames per session (0.1 s apart; 8 views each)")
    parser.add_argument("--held-out-sessions", type=int, default=8)
    parser.add_argument("--processes", type=int, default=2, help="rendering processes")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--start", type=Path, default=None, help="weights (.npz) to continue training from")
    parser.add_argument("--learning-rate", type=float, default=2e-3)
    parser.add_argument("--output", type=Path, default=OUT)
    parser.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "detector.json")
    args = parser.parse_args(argv)

    import armo
    from armo.detection.training.train import TrainSettings, export_onnx, measure, save_weights, train

    t0 = time.monotonic()
    training = render_parallel(TRAIN_SEED, args.sessions, args.frames, args.processes)
    held_out = render_parallel(HELD_OUT_SEED, args.held_out_sessions, 2, args.processes)
    render_min = (time.monotonic() - t0) / 60
    print(f"rendered {len(training)} training and {len(held_out)} held-out images in {render_min:.1f} min", flush=True)
    from armo.detection.training.train import load_network

    start_net = None
    if args.start is not None:
        start_net, start_names = load_network(args.start, args.threads)
        if start_names != training.names:
            raise SystemExit(f"{args.start} has keypoints {start_names}, the renders {training.names}")
    net = train(training, TrainSettings(minutes=args.minutes, threads=args.threads, learning_rate=args.learning_rate),
                network=start_net, log=lambda line: print(line, flush=True))
    export_onnx(net, args.output, training.names)
    save_weights(net, args.output.with_name("detector_weights.npz"), training.names)  # armo-fit train-detector starts here
    size_mb = args.output.stat().st_size / 1e6
    detector = armo.Detector.load(args.output, threads=args.threads)
    result = measure(detector, held_out)
    print(f"held out ({len(held_out)} renders): median {result.median_px:.2f} px, 90th percentile {result.p90_px:.2f} px, "
          f"mouse IoU {result.mouse_iou:.3f}, {result.images_per_s:.1f} images/s; model {size_mb:.2f} MB", flush=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "machine": platform.processor() or platform.machine(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "training_images": len(training), "held_out_images": len(held_out), "render_minutes": render_min,
        "train_minutes": args.minutes, "model_mb": size_mb, "held_out": result.as_dict(),
    }, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The default detector on renders it never saw (issue 10 §3), like the paper's Fig. 3: the
distribution of pixel distances between true and detected keypoints (median, 90th percentile,
per keypoint) over the visible keypoints, the mouse mask's intersection over union, and
throughput at 640×480 on the given threads (inference and decoding, batches of 8), beside the
raw onnxruntime inference alone in the same run. Writes ``bench/results/detector.json``.

    python bench/detector.py [--sessions 8] [--frames 2] [--threads 2] [--model PATH]

Held-out renders use seeds 900000, ... (``assets/train_detector.py`` trains on seeds from 1000).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from fit_accuracy import machine  # noqa: E402

RESULTS_JSON = Path(__file__).parent / "results" / "detector.json"
HELD_OUT_SEED = 900000


def main() -> None:
    import armo
    from armo.detection.training import rendered_images
    from armo.detection.training.train import measure

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sessions", type=int, default=8)
    parser.add_argument("--frames", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--model", type=Path, default=None)
    parser.add_argument("--json", type=Path, default=RESULTS_JSON)
    args = parser.parse_args()
    held_out = rendered_images(args.sessions, args.frames, seed=HELD_OUT_SEED)
    detector = armo.Detector.load(args.model, threads=args.threads, batch_size=8)
    detector.detect(held_out.images[:8])  # warm up
    result = measure(detector, held_out)
    x = np.zeros((8, 1, 480, 640), np.float32)
    start = time.perf_counter()
    for _ in range(8):
        detector._session.run(None, {detector.contract.input_name: x})
    raw = 64 / (time.perf_counter() - start)
    print(f"{len(held_out)} held-out renders ({args.sessions} sessions × {args.frames} frames × 8 views), "
          f"{result.n_keypoints} visible keypoints")
    print(f"keypoint error: median {result.median_px:.2f} px, 90th percentile {result.p90_px:.2f} px")
    print("per keypoint (median px): " + ", ".join(f"{k} {v:.2f}" for k, v in result.per_keypoint_median_px.items()))
    print(f"mouse mask IoU {result.mouse_iou:.3f}")
    print(f"throughput at 640×480, {args.threads} threads: {result.images_per_s:.1f} images/s with decoding, "
          f"{raw:.1f} images/s inference alone")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                                     "threads": args.threads, "held_out": result.as_dict(),
                                     "inference_only_images_per_s": raw}, indent=1))


if __name__ == "__main__":
    main()

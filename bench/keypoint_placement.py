"""Keypoints placed from the data on a synthetic session with known offsets (issue 8 §2).

The session's keypoints sit at known offsets from the model's definitions (each axis drawn from
N(0, 3 mm), seeded), as a lab's points sit off another lab's definitions; the fit gets the plain
model. Fits with the keypoints held at their definitions and placed from the data
(``place_keypoints``), and reports the offsets' recovery error, the joint error against the
truth and the fit's seconds, side by side in one run. ``--options`` adds settings to both.

    python bench/keypoint_placement.py [--frames 200] [--seed 3] [--threads 2] [--options JSON]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings

import numpy as np

import armo
from armo.synth import make_session


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--offset-sd-mm", type=float, default=3.0)
    parser.add_argument("--options", type=json.loads, default={})
    args = parser.parse_args()
    warnings.simplefilter("ignore", armo.errors.FitConvergenceWarning)
    model = armo.BodyModel.load()
    offsets = np.random.default_rng(1).normal(0.0, args.offset_sd_mm / 1000, (model.n_keypoints, 3))
    session = make_session(args.frames, seed=args.seed, model=model.with_keypoint_offsets(offsets))
    base = armo.FitOptions(n_threads=args.threads).replace(**{k: tuple(v) if isinstance(v, list) else v for k, v in args.options.items()})
    print(f"{args.frames} frames, seed {args.seed}, offsets N(0, {args.offset_sd_mm} mm) per axis "
          f"(|δ| mean {1000 * np.linalg.norm(offsets, axis=1).mean():.2f} mm); {platform.processor() or platform.machine()}, "
          f"{time.strftime('%a %b %d %H:%M UTC %Y', time.gmtime())}")
    print("| keypoints | offset error, mm (median / mean) | joint error, mm (mean) | fit, s |")
    print("| --- | --- | --- | ---: |")
    for label, place in (("held at their definitions", False), ("placed from the data", True)):
        start = time.perf_counter()
        result = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points,
                          options=base.replace(place_keypoints=place))
        seconds = time.perf_counter() - start
        error = 1000 * np.linalg.norm(result.keypoint_offsets - offsets, axis=1)
        joints = 1000 * np.linalg.norm(result.joints - session.truth_joints, axis=-1).mean()
        print(f"| {label} | {np.median(error):.2f} / {error.mean():.2f} | {joints:.3f} | {seconds:.1f} |", flush=True)


if __name__ == "__main__":
    main()

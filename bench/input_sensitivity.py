"""How far the fit moves when its input moves by the least a float64 can (issue 8 §1).

A fit that stops short of an optimum follows its iterations' rounding as much as its data: the
issue found an input change of 1e-13 px moving fitted keypoints by up to 2 mm. This fits the
DANNCE labels (all six cameras, the keypoint map and options of ``bench/real_labels.py``) twice
per solver setting: as they are, and with every 2D label moved one unit in the last place
towards +∞ (at most 2.3e-13 px for these pixel values). It reports how far the fitted keypoints
move (median, 99th percentile, max, mm), how far the pose stage's final loss moves, and how many phases
stopped at their caps, and how far the bone scales (max |Δα|) and keypoint offsets move. Two
more settings hold the shape (one shape iteration per phase), so that only the pose stage can
move; ``--shape`` adds settings that show what moves the shape.

    python bench/input_sensitivity.py [--data ../shared/data] [--shape] [--json bench/results/input_sensitivity.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_labels import DEFAULT_DATA, dannce_folder, load_labels, model_and_map, on_model  # noqa: E402

SETTINGS = {
    "adam": {},
    "lm pose stage": {"solver": "lm"},
    "lm pose and shape stages": {"solver": "lm", "shape_solver": "lm"},
    # The shape stage cut to one iteration per phase: both fits pose the same shape, so what
    # moves is the pose stage's own doing.
    "adam, shape held": {"shape_iterations": (1, 1)},
    "lm pose stage, shape held": {"solver": "lm", "shape_iterations": (1, 1)},
}

#: With ``--shape``: what moves the shape. Adam's shape stage run to its stopping test, the
#: keypoints not placed (no offsets to trade against the bone scales), stronger priors.
SHAPE_SETTINGS = {
    "adam, shape to its stopping test": {"shape_iterations": (300, 1000)},
    "adam, keypoints not placed": {"place_keypoints": False},
    "lm pose stage, keypoints not placed": {"solver": "lm", "place_keypoints": False},
    "adam, offset prior 1e5": {"keypoint_offset_weight": 1e5},
    "lm pose stage, offset prior 1e5": {"solver": "lm", "keypoint_offset_weight": 1e5},
    "adam, bone-scale prior 1e3": {"bone_scale_prior_weight": 1e3},
    "lm pose stage, bone-scale prior 1e3": {"solver": "lm", "bone_scale_prior_weight": 1e3},
}


def main() -> None:
    import armo

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--shape", action="store_true", help="also the settings that show what moves the shape")
    parser.add_argument("--json", type=Path, default=Path(__file__).parent / "results" / "input_sensitivity.json")
    args = parser.parse_args()
    cameras, names, labels_2d, _, frames = load_labels(dannce_folder(args.data))
    model, keymap = model_and_map(names)
    fit_model, keypoints, _ = on_model(model, keymap, names, labels_2d, frames)
    moved = keypoints.copy()
    moved[..., :2] = np.nextafter(moved[..., :2], np.inf)
    finite = np.isfinite(keypoints[..., :2])
    step_px = np.abs(moved[..., :2] - keypoints[..., :2])[finite]
    print(f"{len(frames)} frames, {len(cameras)} cameras; labels moved by one ulp: {step_px.min():.2g}-{step_px.max():.2g} px", flush=True)
    warnings.simplefilter("ignore", armo.errors.FitConvergenceWarning)
    rows = {}
    settings = {**SETTINGS, **(SHAPE_SETTINGS if args.shape else {})}
    for label, changes in settings.items():
        options = armo.FitOptions(temporal_weight=0.0, n_threads=args.threads, **changes)
        fits = []
        for data in (keypoints, moved):
            start = time.perf_counter()
            result = armo.fit(fit_model, cameras, keypoints=data, options=options)
            fits.append((result, time.perf_counter() - start))
        (a, seconds_a), (b, seconds_b) = fits
        distance_mm = 1e3 * np.linalg.norm(a.keypoints - b.keypoints, axis=-1).ravel()
        at_cap = sum(1 for phase in a.convergence if not phase.converged)
        bone_scale_shift = float(np.abs(np.asarray(a.params.bone_scales) - np.asarray(b.params.bone_scales)).max())
        offsets = [r.keypoint_offsets for r in (a, b)]
        offset_shift_mm = (float(1e3 * np.linalg.norm(offsets[0] - offsets[1], axis=-1).max())
                           if all(o is not None and len(o) for o in offsets) else 0.0)
        row = {
            "keypoint_shift_mm": {"median": float(np.median(distance_mm)), "p99": float(np.percentile(distance_mm, 99)),
                                  "max": float(distance_mm.max())},
            "final_pose_loss": [float(sum(h.total[-1] for h in r.history if h.stage == "pose" and h.phase == 2)) for r in (a, b)],
            "bone_scale_shift": bone_scale_shift, "keypoint_offset_shift_mm": offset_shift_mm,
            "phases_at_cap": at_cap, "phases": len(a.convergence), "seconds": [seconds_a, seconds_b],
        }
        rows[label] = row
        k = row["keypoint_shift_mm"]
        print(f"{label:>27}: keypoints move median {k['median']:.2g} / p99 {k['p99']:.2g} / max {k['max']:.3g} mm; final pose loss "
              f"{row['final_pose_loss'][0]:.6f} -> {row['final_pose_loss'][1]:.6f}; bone scales move {bone_scale_shift:.2g}, offsets "
              f"{offset_shift_mm:.2g} mm; {at_cap} of {row['phases']} phases at their cap; "
              f"{seconds_a:.1f} s per fit", flush=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "machine": platform.processor() or platform.machine(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "label_step_px": [float(step_px.min()), float(step_px.max())], "settings": rows,
    }, indent=1))


if __name__ == "__main__":
    main()

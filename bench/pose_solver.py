"""The two solvers side by side (issue 8 §1): Adam (the paper's) and Levenberg–Marquardt, on one
synthetic session, in one run.

Three fits: Adam throughout; LM in the pose stage (``solver="lm"``; the shape stage runs Adam in
both, with the same seed, so the shapes are identical); and LM in both stages
(``shape_solver="lm"`` too). Reported per fit: the pose stage's wall time and
frames per second (the core's own clock), joint errors and joint-angle errors against the truth, keypoint reprojection
errors, the objective at the result, iterations per phase and how many phases converged before
their cap, the final projected gradient norms and the frames LM's verdict found stalled; the shape stage's time, iterations, final
objective and bone scales at their bounds. Prints a Markdown table and writes
``bench/results/pose_solver.json``.

    python bench/pose_solver.py [--frames 600] [--seed 1] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

import armo

sys.path.insert(0, str(Path(__file__).parent))
from fit_accuracy import machine, timed_fit  # noqa: E402
from synthetic_session import CachedSession, load_session  # noqa: E402

from armo.convergence import convergence_of  # noqa: E402
from armo.synth.scoring import joint_angle_errors_deg, joint_errors_mm, keypoint_reprojection_errors_px  # noqa: E402

RESULTS_JSON = Path(__file__).parent / "results" / "pose_solver.json"


def evaluate(session: CachedSession, options: armo.FitOptions) -> dict[str, float]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result, fit_s, pose_s = timed_fit(session, options)
    row: dict[str, float] = {"pose_stage_s": pose_s, "pose_stage_frames_per_s": session.n_frames / pose_s, "fit_s": fit_s}
    row.update(joint_errors_mm(session, result))
    row.update(joint_angle_errors_deg(session, result.params.rotvecs, result.joints))
    row.update(keypoint_reprojection_errors_px(session, result))
    objective = armo.Objective(session.model, session.cameras, keypoints=session.keypoints, points=session.points,
                               options=options)
    row["objective_at_result"] = float(objective.evaluate(result.params).value)
    from dataclasses import asdict
    phases = [c for c in convergence_of(result.history, asdict(options)) if c.stage == "pose"]
    for p in (1, 2):
        mine = [c for c in phases if c.phase == p]
        row[f"pose_phase{p}_iterations_mean"] = float(np.mean([c.iterations for c in mine]))
        row[f"pose_phase{p}_converged_fraction"] = float(np.mean([c.converged for c in mine]))
        row[f"pose_phase{p}_final_gradient_norm_median"] = float(np.median([c.gradient_norm for c in mine]))
        row[f"pose_phase{p}_stalled_frames"] = float(sum(c.stalled_frames for c in mine))
    row["convergence_warnings"] = float(sum("cap" in str(w.message) for w in caught))
    shape = [h for h in result.history if h.stage == "shape"]
    row["shape_stalled_frames"] = float(sum(c.stalled_frames for c in convergence_of(result.history, asdict(options))
                                            if c.stage == "shape"))
    row["shape_stage_s"] = float(result.stage_seconds["shape"])
    row["shape_phase2_iterations"] = float(len(shape[-1].total))
    row["shape_objective"] = float(shape[-1].total[-1])
    lower, upper = (np.asarray(b) for b in session.model.bone_scale_bounds)
    alpha = np.asarray(result.params.bone_scales)
    grouped = lower < upper
    row["bone_scales_at_bounds"] = float(np.sum(grouped & ((alpha <= lower + 1e-9) | (alpha >= upper - 1e-9))))
    return row


ROWS = (
    ("pose_stage_s", "pose stage (s)", "{:.1f}"),
    ("pose_stage_frames_per_s", "pose stage (frames/s)", "{:.1f}"),
    ("joint_error_non_tail_mean_mm", "joint error, non-tail, mean (mm)", "{:.3f}"),
    ("joint_error_all_mean_mm", "joint error, all joints, mean (mm)", "{:.3f}"),
    ("rotation_angle_error_mean_deg", "joint rotation angle ‖θ‖ error, non-tail, mean (°)", "{:.2f}"),
    ("local_rotation_error_mean_deg", "local joint rotation error, non-tail, mean (°)", "{:.2f}"),
    ("bend_error_mean_deg", "bend between bones error, non-tail, mean (°)", "{:.2f}"),
    ("keypoint_error_to_truth_median_px", "keypoint error to truth, median (px)", "{:.3f}"),
    ("objective_at_result", "objective L at the result", "{:.4f}"),
    ("pose_phase1_iterations_mean", "phase 1 iterations, mean per batch", "{:.1f}"),
    ("pose_phase2_iterations_mean", "phase 2 iterations, mean per batch", "{:.1f}"),
    ("pose_phase2_converged_fraction", "phase 2 converged before the cap", "{:.2f}"),
    ("pose_phase2_final_gradient_norm_median", "phase 2 final gradient norm, median", "{:.3g}"),
    ("pose_phase1_stalled_frames", "pose phase 1 frames stalled (LM's verdict)", "{:.0f}"),
    ("pose_phase2_stalled_frames", "pose phase 2 frames stalled (LM's verdict)", "{:.0f}"),
    ("shape_stage_s", "shape stage (s)", "{:.2f}"),
    ("shape_phase2_iterations", "shape phase 2 iterations", "{:.0f}"),
    ("shape_objective", "shape stage objective at its end", "{:.3f}"),
    ("shape_stalled_frames", "shape stage frames stalled (LM's verdict)", "{:.0f}"),
    ("bone_scales_at_bounds", "joints whose bone scale is at a bound", "{:.0f}"),
)

#: The fits compared: name → FitOptions changes.
CONFIGS = {"adam": {}, "lm": {"solver": "lm"}, "lm, lm shape": {"solver": "lm", "shape_solver": "lm"}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=None, help="frames per pose batch (default: FitOptions')")
    parser.add_argument("--out", type=Path, default=RESULTS_JSON)
    args = parser.parse_args()
    session = load_session(args.frames, args.seed)
    base = armo.FitOptions(n_threads=args.threads)
    if args.batch_size:
        base = base.replace(batch_size=args.batch_size)
    columns = {}
    for name, changes in CONFIGS.items():
        print(f"fitting {session.n_frames} frames with {changes or 'the defaults'} ...", flush=True)
        columns[name] = evaluate(session, base.replace(**changes))
    ratio = columns["lm"]["pose_stage_frames_per_s"] / columns["adam"]["pose_stage_frames_per_s"]
    print("\n| | " + " | ".join(CONFIGS) + " |\n|---|" + "---|" * len(CONFIGS))
    for key, label, fmt in ROWS:
        print(f"| {label} | " + " | ".join(fmt.format(columns[s][key]) for s in CONFIGS) + " |")
    print(f"\nLM / Adam pose-stage speed: {ratio:.2f}x")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"command": " ".join(["python"] + sys.argv), "n_frames": session.n_frames,
                                    "seed": args.seed, "threads": args.threads, "machine": machine(),
                                    "fits": columns, "lm_over_adam_speed": ratio}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

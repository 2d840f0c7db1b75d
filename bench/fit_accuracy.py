"""Fit accuracy and speed on a synthetic session with known truth (issue 3 §5).

Fits a >= 600-frame ``armo.synth`` session with the default ``armo.FitOptions`` (2 threads) and
again without the point-cloud term (``point_cloud_weight=0``, the paper's ablation), and reports
joint, vertex, keypoint and cloud-to-mesh errors and frames per second. Prints a Markdown table
and writes ``bench/results/fit_accuracy.json``.

    python bench/fit_accuracy.py [--frames 600] [--seed 1] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import armo
import armo.synth

sys.path.insert(0, str(Path(__file__).parent))
from mesh_distance import point_to_mesh_distances_m  # noqa: E402
from synthetic_session import CachedSession, load_session  # noqa: E402

from armo.synth.scoring import joint_angle_errors_deg, joint_errors_mm, keypoint_reprojection_errors_px, vertex_error_mean_mm  # noqa: E402

RESULTS_JSON = Path(__file__).parent / "results" / "fit_accuracy.json"
FRAME_CHUNK = 50


def timed_fit(session: CachedSession, options: armo.FitOptions) -> tuple[armo.FitResult, float, float]:
    """The fit, its wall time (s) and the core's wall time of its pose stage (s)."""
    start = time.perf_counter()
    result = armo.fit(session.model, session.cameras, keypoints=session.keypoints, points=session.points, options=options)
    return result, time.perf_counter() - start, float(result.stage_seconds["pose"])


def cloud_to_mesh_mm(session: CachedSession, params: armo.Params) -> dict[str, float]:
    """RMS (exact, from the core's per-frame term) and median (NumPy, per point) of the distance
    from every cloud point to the fitted mesh surface, and the largest disagreement of the two."""
    core = armo.Objective(session.model, session.cameras, keypoints=session.keypoints, points=session.points,
                          options=armo.FitOptions(n_threads=2)).evaluate(params).frame_losses["point_cloud"]
    distances, worst_relative_gap = [], 0.0
    for start in range(0, session.n_frames, FRAME_CHUNK):
        stop = min(session.n_frames, start + FRAME_CHUNK)
        vertices = session.model.pose(params.frames(start, stop), joints=False, keypoints=False).vertices
        for i, t in enumerate(range(start, stop)):
            d = point_to_mesh_distances_m(session.points[t], vertices[i], session.model.faces)
            if len(d):
                worst_relative_gap = max(worst_relative_gap, abs((d**2).mean() - core[t]) / core[t])
            distances.append(d)
    d = np.concatenate(distances)
    counts = np.array([len(p) for p in session.points])
    return {"cloud_to_mesh_rms_mm": float(np.sqrt((core * counts).sum() / counts.sum()) * 1e3),
            "cloud_to_mesh_median_mm": float(np.median(d) * 1e3),
            "cloud_distance_numpy_vs_core_max_relative_gap": float(worst_relative_gap)}


def evaluate_fit(session: CachedSession, options: armo.FitOptions) -> dict[str, float]:
    result, fit_s, pose_s = timed_fit(session, options)
    row: dict[str, float] = {"fit_s": fit_s, "pose_stage_s": pose_s,
                             "fit_frames_per_s": session.n_frames / fit_s,
                             "pose_stage_frames_per_s": session.n_frames / pose_s}
    row.update(joint_errors_mm(session, result))
    row.update(joint_angle_errors_deg(session, result.params.rotvecs, result.joints))
    row["vertex_error_mean_mm"] = vertex_error_mean_mm(session, result)
    row.update(keypoint_reprojection_errors_px(session, result))
    row.update(cloud_to_mesh_mm(session, result.params))
    return row


ROWS = (  # (json key, table label, format)
    ("joint_error_non_tail_mean_mm", "joint error, non-tail, mean (mm)", "{:.2f}"),
    ("joint_error_non_tail_median_mm", "joint error, non-tail, median (mm)", "{:.2f}"),
    ("joint_error_all_mean_mm", "joint error, all joints, mean (mm)", "{:.2f}"),
    ("joint_error_all_median_mm", "joint error, all joints, median (mm)", "{:.2f}"),
    ("vertex_error_mean_mm", "vertex error, mean (mm)", "{:.2f}"),
    ("keypoint_error_to_detection_median_px", "keypoint reprojection to visible detections, median (px)", "{:.2f}"),
    ("keypoint_error_to_truth_median_px", "keypoint reprojection to true keypoints (visible), median (px)", "{:.2f}"),
    ("cloud_to_mesh_rms_mm", "cloud-to-mesh distance, RMS (mm)", "{:.3f}"),
    ("cloud_to_mesh_median_mm", "cloud-to-mesh distance, median (mm)", "{:.3f}"),
    ("fit_s", "whole fit (s)", "{:.1f}"),
    ("fit_frames_per_s", "whole fit (frames/s)", "{:.1f}"),
    ("pose_stage_s", "pose stage (s)", "{:.1f}"),
    ("pose_stage_frames_per_s", "pose stage (frames/s)", "{:.1f}"),
)


def markdown_table(columns: dict[str, dict[str, float]]) -> str:
    names = list(columns)
    lines = ["| metric | " + " | ".join(names) + " |", "| --- |" + " ---: |" * len(names)]
    for key, label, fmt in ROWS:
        lines.append(f"| {label} | " + " | ".join(fmt.format(columns[n][key]) for n in names) + " |")
    return "\n".join(lines)


def aims(default: dict[str, float], ablation: dict[str, float]) -> list[str]:
    def verdict(ok: bool) -> str:
        return "met" if ok else "NOT met"

    kp_d, kp_a = default["keypoint_error_to_detection_median_px"], ablation["keypoint_error_to_detection_median_px"]
    pc_d, pc_a = default["cloud_to_mesh_rms_mm"], ablation["cloud_to_mesh_rms_mm"]
    md_d, md_a = default["cloud_to_mesh_median_mm"], ablation["cloud_to_mesh_median_mm"]
    return [
        f"mean non-tail joint error < 2 mm: {verdict(default['joint_error_non_tail_mean_mm'] < 2)} "
        f"({default['joint_error_non_tail_mean_mm']:.2f} mm)",
        f"mean vertex error < 1.5 mm: {verdict(default['vertex_error_mean_mm'] < 1.5)} "
        f"({default['vertex_error_mean_mm']:.2f} mm)",
        f"point-cloud term lowers cloud-to-mesh distance: {verdict(pc_d < pc_a and md_d < md_a)} "
        f"(RMS {pc_a:.3f} → {pc_d:.3f} mm, median {md_a:.3f} → {md_d:.3f} mm without → with)",
        f"... while keypoint error barely moves (within 10 % or 0.2 px): "
        f"{verdict(abs(kp_d - kp_a) <= max(0.2, 0.1 * kp_a))} ({kp_a:.2f} → {kp_d:.2f} px)",
        f"pose stage >= 30 frames/s on 2 threads: {verdict(default['pose_stage_frames_per_s'] >= 30)} "
        f"({default['pose_stage_frames_per_s']:.1f} frames/s)",
    ]


def machine() -> dict[str, str]:
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()[:10]
    date = subprocess.run(["date", "-u"], capture_output=True, text=True).stdout.strip()
    return {"date_utc": date, "lscpu_head": "\n".join(lscpu), "python": platform.python_version()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS_JSON)
    args = parser.parse_args()

    session = load_session(args.frames, args.seed)
    options = armo.FitOptions(n_threads=args.threads)
    columns = {}
    for name, opts in (("default", options), ("point_cloud_weight=0", options.replace(point_cloud_weight=0.0))):
        print(f"fitting {session.n_frames} frames: {name} ...", flush=True)
        columns[name] = evaluate_fit(session, opts)
    truth = cloud_to_mesh_mm(session, session.truth)
    table = markdown_table(columns)
    lines = aims(columns["default"], columns["point_cloud_weight=0"])
    print(table)
    print(f"\ntruth mesh: cloud-to-mesh RMS {truth['cloud_to_mesh_rms_mm']:.3f} mm, "
          f"median {truth['cloud_to_mesh_median_mm']:.3f} mm (depth noise and stray points)\n")
    print("\n".join(f"- {line}" for line in lines))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "command": " ".join(["python"] + sys.argv), "n_frames": session.n_frames, "seed": args.seed,
        "threads": args.threads, "machine": machine(), "fits": columns, "truth_cloud_to_mesh": truth,
        "aims": lines, "armo_version": armo.__version__ if hasattr(armo, "__version__") else None,
    }, indent=2))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()

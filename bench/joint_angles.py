"""Joint-angle accuracy on the synthetic session, joint by joint: how well a fit's joint angles
follow the truth, where its joint positions are within a millimetre or two.

Per joint off the tail (the root left out), for each fit: the error of the rotation angle ‖θ_j‖
(what ``Results.joint_angles_deg`` gives and the report plots), of the local rotation (the
angle between fitted and true), and of the bend between the bones into and out of the joint
(from joint positions, blind to a twist about either bone; joints with one child only); beside
them the true ‖θ_j‖'s mean and spread, the signal the error is to be read against. Prints
Markdown tables and writes ``bench/results/joint_angles.json``.

    python bench/joint_angles.py [--frames 600] [--seed 1] [--threads 2] [--options '{"solver": "lm"}' ...]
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
from fit_accuracy import machine  # noqa: E402
from synthetic_session import load_session  # noqa: E402

from armo.synth.scoring import body_joints, joint_angle_errors_deg, joint_angle_errors_per_frame_deg  # noqa: E402

RESULTS_JSON = Path(__file__).parent / "results" / "joint_angles.json"


def per_joint(session, result) -> dict[str, dict[str, float]]:
    """Mean errors per joint off the tail (degrees) and the truth's ‖θ‖ mean and standard deviation."""
    model = session.model
    true_angle = np.degrees(np.linalg.norm(np.asarray(session.truth.rotvecs), axis=-1))
    angle_error, local, bend = joint_angle_errors_per_frame_deg(session, result.params.rotvecs, result.joints)
    rows = {}
    for j in body_joints(model):
        rows[model.joint_names[j]] = {
            "true_angle_mean_deg": float(true_angle[:, j].mean()),
            "true_angle_sd_deg": float(true_angle[:, j].std()),
            "rotation_angle_error_mean_deg": float(angle_error[:, j].mean()),
            "local_rotation_error_mean_deg": float(local[:, j].mean()),
            "bend_error_mean_deg": float(np.nanmean(bend[:, j])) if np.isfinite(bend[:, j]).any() else float("nan"),
        }
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--options", nargs="*", default=["{}", '{"solver": "lm"}'],
                        help="FitOptions changes as JSON, one fit each (default: Adam, and LM in the pose stage)")
    parser.add_argument("--json", type=Path, default=RESULTS_JSON)
    args = parser.parse_args()
    session = load_session(args.frames, args.seed)
    fits = {}
    for spec in args.options:
        options = armo.FitOptions(n_threads=args.threads, **json.loads(spec))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = armo.fit(session.model, session.cameras, keypoints=session.keypoints, points=session.points,
                              options=options)
        fits[spec] = {"summary": joint_angle_errors_deg(session, result.params.rotvecs, result.joints),
                      "joints": per_joint(session, result)}
        summary = fits[spec]["summary"]
        print(f"\n{spec}: non-tail joints, mean errors: ‖θ‖ {summary['rotation_angle_error_mean_deg']:.1f}°, "
              f"local rotation {summary['local_rotation_error_mean_deg']:.1f}° (median "
              f"{summary['local_rotation_error_median_deg']:.1f}°), bend {summary['bend_error_mean_deg']:.1f}° "
              f"(median {summary['bend_error_median_deg']:.1f}°)\n")
        print("| joint | true ‖θ‖ mean ± sd (°) | ‖θ‖ error (°) | local rotation error (°) | bend error (°) |")
        print("| --- | ---: | ---: | ---: | ---: |")
        for name, row in sorted(fits[spec]["joints"].items(), key=lambda item: -item[1]["local_rotation_error_mean_deg"]):
            bend = "—" if np.isnan(row["bend_error_mean_deg"]) else f"{row['bend_error_mean_deg']:.1f}"
            print(f"| {name} | {row['true_angle_mean_deg']:.1f} ± {row['true_angle_sd_deg']:.1f} | "
                  f"{row['rotation_angle_error_mean_deg']:.1f} | {row['local_rotation_error_mean_deg']:.1f} | {bend} |")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "command": "python bench/joint_angles.py " + " ".join(sys.argv[1:]),
        "n_frames": args.frames, "seed": args.seed, "threads": args.threads, "machine": machine(), "fits": fits,
    }, indent=2))


if __name__ == "__main__":
    main()

"""armo's objective against a PyTorch implementation of the same objective (issue 3 §5).

1. Agreement: both evaluated at the same perturbed parameters of a 300-frame batch (float64);
   the keypoint, temporal, bound and rest-pose terms and their gradients must agree, the point-
   cloud term differs by design (torch: nearest of ~10k sampled surface points; armo: exact).
2. Speed: objective+gradient evaluations per second for 1 frame and for 300 frames, torch with
   ``torch.set_num_threads(2)``, armo with ``n_threads=2``, in the same run on the same data.
3. A pose fit of one 300-frame batch: torch Adam for ``sum(FitOptions.pose_iterations)``
   iterations (the paper's way) against ``armo.fit`` of the same frames (its pose stage timed).

Clouds are reduced to ``FitOptions.max_points_per_frame`` points per frame (an even subset), as
the fit does. Writes ``bench/results/torch_baseline.json`` and prints Markdown tables.

    python bench/torch_baseline.py [--frames 300] [--seed 1] [--torch-fit-iterations N] [--skip-fit]

Needs torch (the `bench` extra: `pip install armo[bench]`) and scipy.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

import armo

sys.path.insert(0, str(Path(__file__).parent))
import torch_objective as tob  # noqa: E402
from fit_accuracy import timed_fit  # noqa: E402
from synthetic_session import CachedSession, load_session  # noqa: E402

RESULTS_JSON = Path(__file__).parent / "results" / "torch_baseline.json"
THREADS = 2


def even_subset(points: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` points, evenly spaced through the array."""
    if n <= 0 or len(points) <= n:
        return points
    return points[np.linspace(0, len(points) - 1, n).round().astype(int)]


def batch_of(session: CachedSession, n_frames: int, max_points: int) -> CachedSession:
    """The first ``n_frames`` frames, clouds reduced to ``max_points`` per frame."""
    from dataclasses import replace

    return replace(session, keypoints=session.keypoints[:n_frames], detection_kinds=session.detection_kinds[:n_frames],
                   points=tuple(even_subset(p, max_points) for p in session.points[:n_frames]),
                   point_labels=session.point_labels[:n_frames], truth=session.truth.frames(0, n_frames),
                   truth_joints=session.truth_joints[:n_frames], truth_keypoints=session.truth_keypoints[:n_frames])


def perturbed_truth(session: CachedSession, seed: int = 0) -> armo.Params:
    """The truth with rotation noise (0.1 rad), translation noise (2 mm), and one bone-scale group
    and some rotations pushed out of their bounds, so every term and gradient is non-zero."""
    rng = np.random.default_rng(seed)
    truth, model = session.truth, session.model
    rotvecs = truth.rotvecs + rng.normal(0.0, 0.1, truth.rotvecs.shape)
    lo, hi = model.rotvec_bounds
    rotvecs[::7, 5] = hi[5] + 0.05  # some frames out of bounds at joint 5
    bone_scales = truth.bone_scales.copy()
    group = model.bone_group_index
    bone_scales[group == group[1]] = model.bone_scale_bounds[1][1] + 0.02  # group of joint 1 above α_max
    translations = truth.translations + rng.normal(0.0, 0.002, truth.translations.shape)
    return armo.Params(bone_scales, rotvecs, translations, truth.scale)


def armo_objective(session: CachedSession, options: armo.FitOptions) -> armo.Objective:
    return armo.Objective(session.model, session.cameras, keypoints=session.keypoints, points=session.points,
                          options=options.replace(n_threads=THREADS))


class TorchSetup:
    def __init__(self, session: CachedSession, dtype: torch.dtype) -> None:
        self.model = tob.TorchBodyModel(session.model, dtype=dtype)
        self.cameras = tob.TorchCameras(session.cameras, dtype=dtype)
        self.obs = tob.TorchObservations.of(session.keypoints, session.points, dtype=dtype)

    def value_and_grad(self, params: tob.TorchParams, options: armo.FitOptions) -> tuple[torch.Tensor, dict]:
        for p in params.tensors():
            p.grad = None
        value, terms = tob.objective(self.model, self.cameras, self.obs, params, options)
        value.backward()
        return value, terms


def relative_gap(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-300))


def compare_implementations(session: CachedSession, options: armo.FitOptions) -> dict[str, object]:
    """Term values and gradients of both implementations at the same parameters (float64)."""
    params = perturbed_truth(session)
    setup = TorchSetup(session, torch.float64)
    evaluation = armo_objective(session, options).evaluate(params)
    tp = tob.torch_params(setup.model, params)
    _, terms = setup.value_and_grad(tp, options)
    out: dict[str, object] = {}
    for name in ("keypoints", "rotvec_bounds", "rest_pose"):
        out[name] = {"armo_mean": float(evaluation.frame_losses[name].mean()),
                     "torch_mean": float(terms[name].detach().mean()),
                     "max_relative_gap": relative_gap(evaluation.frame_losses[name], terms[name].detach().numpy())}
    out["temporal"] = {"armo_mean": float(evaluation.temporal.mean()), "torch_mean": float(terms["temporal"].detach().mean()),
                       "max_relative_gap": relative_gap(evaluation.temporal, terms["temporal"].detach().numpy())}
    out["bone_scale_bounds"] = {"armo_mean": evaluation.bone_scale_bounds, "torch_mean": float(terms["bone_scale_bounds"].detach()),
                                "max_relative_gap": relative_gap([evaluation.bone_scale_bounds], [float(terms["bone_scale_bounds"].detach())])}
    pc_armo, pc_torch = evaluation.frame_losses["point_cloud"], terms["point_cloud"].detach().numpy()
    out["point_cloud"] = {"armo_mean": float(pc_armo.mean()), "torch_mean": float(pc_torch.mean()),
                          "armo_rms_mm": float(np.sqrt(pc_armo.mean()) * 1e3), "torch_rms_mm": float(np.sqrt(pc_torch.mean()) * 1e3),
                          "max_relative_gap": relative_gap(pc_armo, pc_torch)}
    # gradients without the point-cloud term (where they must agree)
    no_cloud = options.replace(point_cloud_weight=0.0)
    value_armo, grad = armo_objective(session, no_cloud).value_and_grad(params)
    tp = tob.torch_params(setup.model, params)
    value_torch, _ = setup.value_and_grad(tp, no_cloud)
    out["gradient_without_point_cloud"] = {
        "value_armo": value_armo, "value_torch": float(value_torch.detach()), "value_relative_gap": relative_gap([value_armo], [float(value_torch.detach())]),
        "rotvecs_max_relative_gap": relative_gap(grad.rotvecs, tp.rotvecs.grad.numpy()),
        "translations_max_relative_gap": relative_gap(grad.translations, tp.translations.grad.numpy()),
        "scale_relative_gap": relative_gap([grad.scale], [float(tp.scale.grad)]),
        "bone_scales_max_relative_gap": relative_gap(setup.model.group_scales_of(grad.bone_scales), tp.group_bone_scales.grad.numpy()),
    }
    return out


def evaluations_per_s(call, min_s: float = 3.0, min_calls: int = 3) -> float:
    call()  # warm-up
    n, start = 0, time.perf_counter()
    while n < min_calls or time.perf_counter() - start < min_s:
        call()
        n += 1
    return n / (time.perf_counter() - start)


def time_evaluations(session: CachedSession, options: armo.FitOptions, n_frames: int) -> dict[str, float]:
    """Objective+gradient evaluations per second of armo and of torch (float64 and float32)."""
    batch = batch_of(session, n_frames, 0)
    params = perturbed_truth(batch)
    objective = armo_objective(batch, options)
    out = {"armo": evaluations_per_s(lambda: objective.value_and_grad(params))}
    for threads in (THREADS, 1):  # 1 as well: torch's 2 OpenMP threads suffer badly on a shared machine
        torch.set_num_threads(threads)
        for dtype in (torch.float64, torch.float32):
            setup = TorchSetup(batch, dtype)
            tp = tob.torch_params(setup.model, params)
            out[f"torch_{str(dtype).split('.')[-1]}_{threads}thr"] = evaluations_per_s(
                lambda: setup.value_and_grad(tp, options), min_s=3.0, min_calls=2)
    torch.set_num_threads(THREADS)
    return out


def torch_adam_pose_fit(batch: CachedSession, start: armo.Params, options: armo.FitOptions,
                        dtype: torch.dtype, max_iterations: int) -> tuple[armo.Params, float, int]:
    """Adam on the pose (shape fixed) in armo's two phases, with armo's learning rates and
    iteration counts, no early stop: phase 1 root rotations and γ, phase 2 all rotations and γ.
    Stops after ``max_iterations`` in all (to time a schedule too long to run); returns the
    parameters, the wall time (s) and the iterations run."""
    setup = TorchSetup(batch, dtype)
    fixed = tob.torch_params(setup.model, start, requires_grad=False)
    rotvecs = torch.tensor(start.rotvecs, dtype=dtype)
    root = rotvecs[:, :1].clone().requires_grad_(True)
    joints = rotvecs[:, 1:].clone().requires_grad_(True)
    translations = fixed.translations.clone().requires_grad_(True)
    began, done = time.perf_counter(), 0
    for phase, iterations in enumerate(options.pose_iterations, start=1):
        groups = [{"params": [root], "lr": options.lr_root_rotation_rad},
                  {"params": [translations], "lr": options.lr_translations_m}]
        if phase == 2:
            groups.append({"params": [joints], "lr": options.lr_joint_rotations_rad})
        optimizer = torch.optim.Adam(groups)
        for _ in range(min(iterations, max_iterations - done)):
            done += 1
            optimizer.zero_grad()
            params = tob.TorchParams(fixed.group_bone_scales, torch.cat([root, joints], dim=1), translations, fixed.scale)
            value, _ = tob.objective(setup.model, setup.cameras, setup.obs, params, options)
            value.backward()
            optimizer.step()
    elapsed = time.perf_counter() - began
    fitted = start.replace(rotvecs=torch.cat([root, joints], dim=1).detach().double().numpy(),
                           translations=translations.detach().double().numpy())
    return fitted, elapsed, done


def non_tail_joint_error_mm(session: CachedSession, params: armo.Params) -> float:
    joints = session.model.pose(params, vertices=False, keypoints=False).joints
    body = [j for j, n in enumerate(session.model.joint_names) if not n.startswith("tail")]
    return float((np.linalg.norm(joints - session.truth_joints, axis=-1)[:, body]).mean() * 1e3)


def compare_pose_fits(session: CachedSession, options: armo.FitOptions, n_frames: int, dtype: torch.dtype,
                      torch_threads: int, torch_max_iterations: int) -> dict[str, float]:
    """armo.fit of one batch (pose stage timed) and torch Adam from armo's shape and initialisation."""
    batch = batch_of(session, n_frames, options.max_points_per_frame)
    full = batch_of(session, n_frames, 0)
    result, fit_s, pose_s = timed_fit(full, options.replace(n_threads=THREADS))
    pose_iterations = sum(len(h.total) for h in result.history if h.stage == "pose")
    start = result.initial.replace(bone_scales=result.params.bone_scales, scale=result.params.scale)
    torch.set_num_threads(torch_threads)
    fitted, torch_s, torch_iterations = torch_adam_pose_fit(batch, start, options, dtype, torch_max_iterations)
    torch.set_num_threads(THREADS)
    schedule = sum(options.pose_iterations)
    complete = torch_iterations == schedule
    return {
        "frames": n_frames, "armo_fit_s": fit_s, "armo_pose_stage_s": pose_s,
        "armo_pose_stage_frames_per_s": n_frames / pose_s, "armo_pose_iterations_run": pose_iterations,
        "armo_non_tail_joint_error_mm": non_tail_joint_error_mm(full, result.params),
        "torch_schedule_iterations": schedule, "torch_iterations_run": torch_iterations, "torch_dtype": str(dtype),
        "torch_threads": torch_threads, "torch_s": torch_s, "torch_s_per_iteration": torch_s / torch_iterations,
        "torch_frames_per_s": n_frames / torch_s if complete else None,
        "torch_frames_per_s_projected_full_schedule": n_frames / (torch_s / torch_iterations * schedule),
        "torch_non_tail_joint_error_mm": non_tail_joint_error_mm(full, fitted) if complete else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300, help="frames of the batch")
    parser.add_argument("--session-frames", type=int, default=600)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--skip-fit", action="store_true")
    parser.add_argument("--torch-fit-iterations", type=int, default=None,
                        help="stop torch's Adam after this many iterations (default: the whole schedule)")
    parser.add_argument("--out", type=Path, default=RESULTS_JSON)
    args = parser.parse_args()
    torch.set_num_threads(THREADS)
    # The paper's objective: the torch implementation has no bone-scale prior (armo's addition).
    options = armo.FitOptions(n_threads=THREADS, bone_scale_prior_weight=0.0)
    session = load_session(args.session_frames, args.seed)
    batch = batch_of(session, args.frames, options.max_points_per_frame)

    print("agreement (float64, 300 frames, perturbed truth) ...", flush=True)
    agreement = compare_implementations(batch, options)
    print("| term | armo (mean over frames) | torch | max relative gap |\n| --- | ---: | ---: | ---: |")
    for name in ("keypoints", "temporal", "rotvec_bounds", "rest_pose", "bone_scale_bounds", "point_cloud"):
        a = agreement[name]
        print(f"| {name} | {a['armo_mean']:.6g} | {a['torch_mean']:.6g} | {a['max_relative_gap']:.2e} |")
    print(f"point cloud RMS: armo exact {agreement['point_cloud']['armo_rms_mm']:.3f} mm, "
          f"torch sampled {agreement['point_cloud']['torch_rms_mm']:.3f} mm")
    print("gradient (no point-cloud term):", json.dumps(agreement["gradient_without_point_cloud"]))

    print("\nevaluations per second (objective + gradient, 2 threads) ...", flush=True)
    speed = {f"{n}_frames": time_evaluations(batch, options, n) for n in (1, args.frames)}
    torch_keys = [k for k in speed["1_frames"] if k.startswith("torch")]
    print("| frames | armo 2 thr (eval/s) | " + " | ".join(f"{k[6:]} (eval/s)" for k in torch_keys)
          + " | armo/torch, torch 2 thr (f64, f32) | armo/fastest torch |")
    print("| ---: |" + " ---: |" * (len(torch_keys) + 3))
    for key, s in speed.items():
        fastest = max(torch_keys, key=lambda k: s[k])
        s["fastest_torch"] = fastest
        s["ratio_vs_fastest_torch"] = s["armo"] / s[fastest]
        s["ratio_vs_torch_2thr_float64"] = s["armo"] / s["torch_float64_2thr"]
        s["ratio_vs_torch_2thr_float32"] = s["armo"] / s["torch_float32_2thr"]
        print(f"| {key.split('_')[0]} | {s['armo']:.1f} | " + " | ".join(f"{s[k]:.3g}" for k in torch_keys)
              + f" | {s['ratio_vs_torch_2thr_float64']:.0f}×, {s['ratio_vs_torch_2thr_float32']:.0f}× "
              f"| {s['ratio_vs_fastest_torch']:.0f}× ({fastest[6:]}) |")

    fits = None
    if not args.skip_fit:
        fastest = speed[f"{args.frames}_frames"]["fastest_torch"]
        dtype = torch.float32 if "float32" in fastest else torch.float64
        threads = 1 if fastest.endswith("_1thr") else THREADS
        iterations = args.torch_fit_iterations or sum(options.pose_iterations)
        print(f"\npose fit of one {args.frames}-frame batch (torch {dtype}, {threads} thread(s), "
              f"{iterations} iterations) ...", flush=True)
        fits = compare_pose_fits(session, options, args.frames, dtype, threads, iterations)
        print(json.dumps(fits, indent=1))

    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "command": " ".join(["python"] + sys.argv), "torch_version": torch.__version__, "threads": THREADS,
        "date_utc": subprocess.run(["date", "-u"], capture_output=True, text=True).stdout.strip(),
        "agreement": agreement, "evaluations_per_s": speed, "pose_fit": fits,
    }, indent=2))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()

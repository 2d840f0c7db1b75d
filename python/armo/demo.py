"""The main job on built-in data (``armo-fit demo``): a synthetic session of the treadmill rig
with known truth, fitted end to end, with its accuracy, its speed and pictures."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import numpy as np

__all__ = ["run_demo"]


def _progress_bar(n_frames: int):  # -> callback, close
    """A tqdm bar over frames fitted, advanced by the fit's progress events."""
    from tqdm import tqdm

    bar = tqdm(total=n_frames, unit="frame", desc="fitting pose", leave=True)

    def on_progress(kind: str, frames: int) -> None:
        if kind == "shape":
            bar.set_description("fitting pose (shape done)")
        else:
            bar.update(frames)

    return on_progress, bar.close


def run_demo(output: Path, *, n_frames: int = 240, seed: int = 0, n_threads: Optional[int] = None) -> dict[str, float]:
    """Makes a synthetic session, fits it, prints accuracy and speed, writes pictures to
    ``output``; returns the accuracy figures."""
    import armo
    from armo.plots import plot_loss_history, render_fit_against_truth, render_views
    from armo.poses import example_poses
    from armo.synth import make_session
    from armo.synth.scoring import score_fit

    output.mkdir(parents=True, exist_ok=True)
    model = armo.BodyModel.load()
    print(f"model: {model}")
    for i, (name, params) in enumerate(example_poses(model).items()):
        posed = model.pose(params)
        assert posed.vertices is not None
        render_views(output / f"model_pose_{i}.png", posed.vertices[0], model.faces, title=f"default mouse: {name}")

    start = time.perf_counter()
    session = make_session(n_frames=n_frames, seed=seed, model=model)
    print(
        f"synthetic session: {n_frames} frames at {session.fps:.0f} fps, {len(session.cameras)} views, "
        f"{np.mean([len(p) for p in session.points]):.0f} cloud points per frame "
        f"(made in {time.perf_counter() - start:.1f} s)"
    )
    options = armo.FitOptions(n_threads=n_threads, seed=seed)
    on_progress, close = _progress_bar(n_frames)
    start = time.perf_counter()
    try:
        result = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points, options=options, progress=on_progress)
    finally:
        close()
    seconds = time.perf_counter() - start
    scores = score_fit(session, result)
    scores["frames_per_second"] = n_frames / seconds
    scores["pose_stage_frames_per_second"] = n_frames / result.stage_seconds["pose"]

    print(f"fitted {n_frames} frames in {seconds:.1f} s: {scores['frames_per_second']:.1f} frames/s "
          f"(pose stage {scores['pose_stage_frames_per_second']:.1f} frames/s)")
    print("accuracy against the truth:")
    print(f"  joints (non-tail): mean {scores['joint_error_non_tail_mean_mm']:.2f} mm, median {scores['joint_error_non_tail_median_mm']:.2f} mm")
    print(f"  joints (all):      mean {scores['joint_error_all_mean_mm']:.2f} mm")
    print(f"  vertices:          mean {scores['vertex_error_mean_mm']:.2f} mm")
    print(f"  keypoints:         median reprojection error {scores['keypoint_error_to_truth_median_px']:.2f} px to the truth, "
          f"{scores['keypoint_error_to_detection_median_px']:.2f} px to the detections")
    print(f"  cloud to mesh:     RMS {scores['cloud_to_mesh_rms_mm']:.2f} mm (stray sphere and head-post points included)")

    frames = [int(f) for f in np.linspace(0, n_frames - 1, 3)]
    render_fit_against_truth(output / "fit_vs_truth.png", result.vertices(frames), session.truth_vertices(frames), model.faces,
                             frames=frames, title="armo fit (left) and the truth (right)")
    plot_loss_history(output / "loss_history.png", result.history)
    np.savez(output / "fit_params.npz", bone_scales=result.params.bone_scales, rotvecs=result.params.rotvecs,
             translations=result.params.translations, scale=result.params.scale, joints=result.joints, keypoints=result.keypoints)
    print(f"pictures and fitted parameters are in {output.resolve()}")
    return scores

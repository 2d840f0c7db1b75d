"""The main job on built-in data (``armo-fit demo``): a synthetic session of the treadmill rig
with known truth, written as a lab's files (calibration, DeepLabCut tables, clouds,
``session.toml``), fitted by the same path as ``armo-fit fit``, with its accuracy, its speed and
pictures."""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Optional

import numpy as np

if TYPE_CHECKING:
    import armo
    from armo.synth.session import SyntheticSession

__all__ = ["run_demo"]


def run_demo(output: Path, *, n_frames: int = 240, seed: int = 0, n_threads: Optional[int] = None,
             compare: bool = True, image_frames: int = 24) -> dict[str, float]:
    """Makes a synthetic session, fits it, prints accuracy and speed, writes pictures and the
    report to ``output``; returns the accuracy figures. ``compare`` also fits the session
    without the point-cloud term, for the report's comparison (the paper's Fig. 5);
    ``image_frames`` > 0 ends with the fit from rendered images (:mod:`armo.demo_images`)."""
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
    from armo.cli import main as armo_fit
    from armo.demo_files import write_session_files

    # The synthetic detections sit exactly at the model's own keypoint definitions, so there is
    # nothing to place (placing them anyway costs 1.49 -> 1.76 mm, bench/RESULTS.md); a lab's
    # session with a keypoint map places its keypoints by default.
    session_path = write_session_files(output, session, fit_table={"seed": seed, "place_keypoints": False})
    print(f"session files (calibration, DeepLabCut tables, clouds, keypoint map): {session_path}")
    print(f"fitting it as `armo-fit fit {session_path}` does:")
    start = time.perf_counter()
    threads = [] if n_threads is None else ["--threads", str(n_threads)]
    status = armo_fit(["fit", str(session_path), "--overwrite", *threads])
    if status != 0:
        raise RuntimeError(f"armo-fit fit {session_path} failed with exit status {status}")
    seconds = time.perf_counter() - start
    stored = armo.load_results(output / "results.h5")
    result = SimpleNamespace(
        joints=stored.joints(), keypoints=stored.keypoints(), frame_losses=stored.frame_losses(),
        vertices=stored.vertices, history=stored.history, params=SimpleNamespace(rotvecs=stored.rotvecs()),
    )
    scores = score_fit(session, result)  # type: ignore[arg-type]
    scores["frames_per_second"] = n_frames / seconds
    print(f"fitted {n_frames} frames in {seconds:.1f} s: {scores['frames_per_second']:.1f} frames/s, "
          f"results store {output / 'results.h5'}")
    print("accuracy against the truth:")
    print(f"  joints (non-tail): mean {scores['joint_error_non_tail_mean_mm']:.2f} mm, median {scores['joint_error_non_tail_median_mm']:.2f} mm")
    print(f"  joints (all):      mean {scores['joint_error_all_mean_mm']:.2f} mm")
    print(f"  vertices:          mean {scores['vertex_error_mean_mm']:.2f} mm")
    print(f"  keypoints:         median reprojection error {scores['keypoint_error_to_truth_median_px']:.2f} px to the truth, "
          f"{scores['keypoint_error_to_detection_median_px']:.2f} px to the detections")
    print(f"  cloud to mesh:     RMS {scores['cloud_to_mesh_rms_mm']:.2f} mm (stray sphere and head-post points included)")
    print(f"  joint angles (non-tail): rotation angle ‖θ‖ (as the report plots) mean error {scores['rotation_angle_error_mean_deg']:.1f}°, "
          f"local rotation {scores['local_rotation_error_mean_deg']:.1f}°, bend between bones {scores['bend_error_mean_deg']:.1f}°")

    frames = [int(f) for f in np.linspace(0, n_frames - 1, 3)]
    render_fit_against_truth(output / "fit_vs_truth.png", stored.vertices(frames), session.truth_vertices(frames), model.faces,
                             frames=frames, title="armo fit (left) and the truth (right)")
    plot_loss_history(output / "loss_history.png", stored.history)

    report_argv = ["report", str(output / "results.h5"), "--output", str(output / "report"),
                   "--behaviour", str(output / "behaviour.csv")]
    if compare:
        from armo.demo_files import write_variant

        variant = write_variant(session_path, "session_keypoints_only", output="results_keypoints_only.h5",
                                fit_changes={"point_cloud_weight": 0.0})
        print(f"fitting it again without the point-cloud term, for the report's comparison: armo-fit fit {variant}")
        if armo_fit(["fit", str(variant), "--overwrite", "--no-progress", *threads]) != 0:
            raise RuntimeError(f"armo-fit fit {variant} failed")
        without = armo.load_results(output / "results_keypoints_only.h5")
        keypoints_only = score_fit(session, SimpleNamespace(
            joints=without.joints(), keypoints=without.keypoints(), frame_losses=without.frame_losses(),
            vertices=without.vertices, history=without.history,
            params=SimpleNamespace(rotvecs=without.rotvecs())))  # type: ignore[arg-type]
        scores["joint_error_non_tail_mean_mm_without_clouds"] = keypoints_only["joint_error_non_tail_mean_mm"]
        print(f"  joints (non-tail) without the point-cloud term: mean {keypoints_only['joint_error_non_tail_mean_mm']:.2f} mm")
        report_argv += ["--compare", str(output / "results_keypoints_only.h5")]
    if armo_fit(report_argv) != 0:
        raise RuntimeError(f"armo-fit {' '.join(report_argv)} failed")
    _write_overlays(output, stored, session)
    if image_frames > 0:
        from armo.demo_images import run_image_demo

        from_images = run_image_demo(n_frames=image_frames, seed=seed, n_threads=n_threads)
        scores.update(from_images or {})
    print(f"pictures, the report ({output / 'report' / 'report.html'}) and the results store are in {output.resolve()}; "
          f"re-run the fit with: armo-fit fit {session_path}")
    return scores


def _write_overlays(output: Path, stored: "armo.Results", session: "SyntheticSession") -> None:
    """The fitted mesh over two cameras' images (a PNG grid) and over one camera's video (MP4),
    when PyAV is installed (``pip install "armo[video]"``); the images are the synthetic scene
    rendered by depth (cheaper than the infrared frames of the demo's last stage)."""
    from armo.overlays import SyntheticSource, overlay_grid, spread_frames, write_overlay_video

    cameras = [stored.cameras[0].name, stored.cameras[len(stored.cameras) // 2].name]
    sources = {name: SyntheticSource(session, name) for name in cameras}
    overlay_grid(stored, sources, spread_frames(stored, 3), output / "overlays.png")
    try:
        import av  # noqa: F401
    except ImportError:
        print(f"overlays: {output / 'overlays.png'} (for the MP4: pip install \"armo[video]\")")
        return
    video = write_overlay_video(stored, cameras[0], sources[cameras[0]], output / f"overlay_{cameras[0]}.mp4")
    print(f"overlays: {output / 'overlays.png'} and {video.path} ({video.n_frames} frames)")

"""The demo from images (``armo-fit demo``, last stage): infrared frames of the synthetic world →
the default detector's keypoints and masks → masked depth → cleaned clouds → fit, beside the
fit of the same frames from the synthetic detections (truth plus the session's noise) and its
clouds. Both fits use the same options; both joint errors are printed and returned."""

from __future__ import annotations

import time
from typing import Optional

import numpy as np

__all__ = ["run_image_demo"]


def run_image_demo(*, n_frames: int = 24, seed: int = 0, n_threads: Optional[int] = None,
                   log=print) -> Optional[dict[str, float]]:
    """Runs the comparison (see the module docs); None (and says why) without a default detector."""
    import armo
    from armo.detection.detector import DEFAULT_DETECTOR_PATH
    from armo.point_clouds import clean_cloud
    from armo.synth import make_session
    from armo.synth.scoring import joint_errors_mm

    if not DEFAULT_DETECTOR_PATH.is_file():
        log(f"from images: skipped, armo's default detector ({DEFAULT_DETECTOR_PATH}) is not installed")
        return None
    start = time.perf_counter()
    session = make_session(n_frames=n_frames, seed=seed, images=True, lick_tube=True)
    render_s = time.perf_counter() - start
    detector = armo.Detector.load(threads=n_threads)
    t, c = session.images.shape[:2]
    start = time.perf_counter()
    found = detector.detect(session.images.reshape(t * c, *session.images.shape[2:]))
    detect_s = time.perf_counter() - start
    keypoints = found.keypoints.reshape(t, c, -1, 3)
    masks = found.mouse_masks().reshape(t, c, *session.images.shape[2:])
    rng = np.random.default_rng(seed)
    depth_cameras = [session.cameras[v] for v in session.depth_views]
    # the rig's box, as a lab sets it for `armo-fit pointcloud`: above the treadmill's top,
    # the mouse faces +x, its tail hangs towards −x (the treadmill's centre is the world origin)
    top_m = session.options.sphere_radius_m
    crop_box_m = ([-0.16, -0.06, top_m - 0.04], [0.10, 0.06, top_m + 0.07])
    clouds = []
    for frame in range(t):
        per_camera = []
        for v in session.depth_views:
            depth_m, _, _ = session.render(frame, v)
            finite = np.isfinite(depth_m)
            noisy = np.where(finite, depth_m + rng.normal(0.0, 1.0, depth_m.shape) * session.options.depth_noise_per_m
                             * np.where(finite, depth_m, 0.0) ** 2, 0.0)
            per_camera.append((noisy, masks[frame, v]))
        clouds.append(clean_cloud(per_camera, depth_cameras, crop_box_m=crop_box_m,
                                  max_points=session.options.max_points_per_frame, n_threads=n_threads).points)
    options = armo.FitOptions(n_threads=n_threads, seed=seed, place_keypoints=False)
    start = time.perf_counter()
    from_images = armo.fit(session.model, session.cameras, keypoints=keypoints, points=clouds,
                           keypoint_names=detector.keypoint_names, options=options)
    fit_s = time.perf_counter() - start
    reference = armo.fit(session.model, session.cameras, keypoints=session.keypoints, points=list(session.points),
                         options=options)
    mine = joint_errors_mm(session, from_images)["joint_error_non_tail_mean_mm"]
    theirs = joint_errors_mm(session, reference)["joint_error_non_tail_mean_mm"]
    pixels, visible = session.projected_keypoints()
    error_px = np.linalg.norm(keypoints[..., :2] - pixels, axis=-1)[visible]
    log(f"from images: {t * c} infrared frames ({t} frames × {c} views, rendered in {render_s:.0f} s) → the default "
        f"detector ({len(found.keypoints) / detect_s:.0f} images/s; median keypoint error {np.median(error_px):.2f} px) "
        f"→ masked depth → clouds → fit ({fit_s:.1f} s)")
    log(f"  joints (non-tail): mean {mine:.2f} mm from images, {theirs:.2f} mm from the synthetic detections "
        f"({mine / theirs:.2f}×)")
    return {"joint_error_from_images_mm": mine, "joint_error_from_detections_mm": theirs,
            "ratio": mine / theirs, "detector_median_px": float(np.median(error_px))}

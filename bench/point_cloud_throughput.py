"""Throughput of the per-frame point-cloud cleaning: four cameras' 640×480 depth → one clean cloud.

Depth comes from the synthetic session's exact renders of its four depth sensors (rendered once,
outside the timing) with RealSense-like noise σ_z = 0.004 · z² added. Two masks:

- ``mouse``: the segmentation mask of the mouse (the pipeline's normal case);
- ``scene``: every pixel with depth (mouse, treadmill, head post), cropped to a 12 cm box around
  the mouse: the worst case of a missing or poor segmentation.

Each frame runs ``armo.point_clouds.clean_cloud`` (back-projection and merge in NumPy, crop,
outliers with k = 10 after a 1 mm voxel merge and std ratio 2, voxel 2 mm, at most 5000 points) on ``--threads`` rayon
threads. Usage::

    python bench/point_cloud_throughput.py [--threads 2] [--frames 8] [--repeats 5] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from armo import synth
from armo.point_clouds import clean_cloud


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    session = synth.make_session(n_frames=args.frames, seed=0)
    cameras = [session.cameras[v] for v in session.depth_views]
    rng = np.random.default_rng(0)
    frames: dict[str, list] = {"mouse": [], "scene": []}
    boxes = []
    for t in range(args.frames):
        mouse_inputs, scene_inputs = [], []
        for view in session.depth_views:
            depth, _, objects = session.render(t, view)
            depth = depth + rng.standard_normal(depth.shape) * 0.004 * np.where(np.isfinite(depth), depth, 0) ** 2
            mouse_inputs.append((depth, objects == synth.MOUSE))
            scene_inputs.append((depth, np.isfinite(depth)))
        frames["mouse"].append(mouse_inputs)
        frames["scene"].append(scene_inputs)
        truth = session.truth_vertices(t)
        boxes.append((truth.min(axis=0) - 0.02, truth.max(axis=0) + 0.02))

    results = {}
    for case, inputs in frames.items():
        per_frame_s = []
        sizes = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            for t, frame in enumerate(inputs):
                cloud = clean_cloud(frame, cameras, crop_box_m=boxes[t], voxel_m=0.002, max_points=5000, n_threads=args.threads)
                sizes.append((cloud.n_merged, cloud.n_cropped, cloud.n_inliers, len(cloud.points)))
            per_frame_s.append((time.perf_counter() - start) / len(inputs))
        median = float(np.median(per_frame_s))
        mean_sizes = np.mean(sizes, axis=0)
        results[case] = {
            "ms_per_frame": median * 1e3,
            "fps": 1.0 / median,
            "points_merged": float(mean_sizes[0]),
            "points_cropped": float(mean_sizes[1]),
            "points_inliers": float(mean_sizes[2]),
            "points_out": float(mean_sizes[3]),
        }
        r = results[case]
        print(f"{case:6s}: {r['ms_per_frame']:7.2f} ms/frame = {r['fps']:6.1f} fps on {args.threads} threads; "
              f"points merged {r['points_merged']:.0f} → cropped {r['points_cropped']:.0f} → inliers "
              f"{r['points_inliers']:.0f} → out {r['points_out']:.0f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"threads": args.threads, "frames": args.frames, "repeats": args.repeats, "cases": results}, f, indent=2)


if __name__ == "__main__":
    main()

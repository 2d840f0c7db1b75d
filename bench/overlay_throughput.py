"""Throughput of the overlays: fitted mesh + keypoints drawn over 640×480 camera images, to MP4.

A small fit of a synthetic session (seed 0) gives the results; the stand-in camera images are
the session's depth-shaded renders of camera 0 (:class:`armo.overlays.SyntheticSource`, made
before the timing). Two cameras: camera 0 as it is (pinhole) and the same camera with barrel
distortion (k1 = −0.25, k2 = 0.05, the remap path). For each style (shaded, wireframe) the
stages of one frame are timed apart, each over the same ``--frames`` frames ``--repeats``
times (median per frame):

- ``pose``: the frame's vertices from the results (posed on demand, 32 frames at a time);
- ``rasterize``: ``OverlayRenderer.rasterize`` (core z-buffer in the mesh's window + warp);
- ``draw``: ``OverlayRenderer.draw`` (grey → RGB, shade and blend or visible edges, keypoints
  and detections);
- ``encode``: ``Mp4Writer.write`` (libx264 veryfast, yuv420p);

and end to end, ``write_overlay_video`` from an in-memory source to an MP4 file (the fastest of
the ``--repeats`` runs, each the whole video: encoder start and flush included). Wall time and
this process's CPU time (all its threads) are both kept: on a machine shared with other jobs,
wall time grows with their load while CPU time does not (much).

Baseline, same run and frames: the same mesh drawn with OpenCV alone, the painter's way —
vertices projected (with distortion), faces sorted far to near, Lambert shade per face,
``cv2.fillConvexPoly`` per face, blended with ``cv2.addWeighted``; and for the wireframe,
``cv2.polylines`` of every edge (hidden ones included: less work than visible edges only).

Usage::

    python bench/overlay_throughput.py [--threads 2] [--frames 40] [--repeats 3] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def median_ms(samples: list[float]) -> float:
    return float(np.median(samples) * 1e3)


def painter_shaded(image_rgb, camera, faces, vertices, colour, alpha, ambient):
    """The baseline: OpenCV's fillConvexPoly per face, far to near, then one blend."""
    import cv2

    in_camera = vertices @ camera.rotation_camera_from_world.T + camera.translation_camera_from_world_m
    pixels = camera.project(vertices)
    a, b, c = (in_camera[faces[:, i]] for i in range(3))
    normal = np.cross(b - a, c - a)
    centre = (a + b + c) / 3
    shade = ambient + (1 - ambient) * np.abs((normal * centre).sum(1)) / (np.linalg.norm(normal, axis=1) * np.linalg.norm(centre, axis=1))
    order = np.argsort(-centre[:, 2])
    layer = image_rgb.copy()
    points = np.rint(pixels[faces] * 16).astype(np.int32)
    for f in order:
        cv2.fillConvexPoly(layer, points[f], tuple(float(v) for v in shade[f] * colour), cv2.LINE_8, 4)
    return cv2.addWeighted(layer, alpha, image_rgb, 1 - alpha, 0)


def painter_wireframe(image_rgb, camera, edges, vertices, colour):
    import cv2

    pixels = camera.project(vertices)
    segments = np.rint(pixels[edges] * 16).astype(np.int32)
    out = image_rgb.copy()
    cv2.polylines(out, segments, False, tuple(int(v) for v in colour), 1, cv2.LINE_AA, shift=4)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    # the core's rayon pool is sized when first used; OpenCV and the encoder get the same count
    os.environ.setdefault("RAYON_NUM_THREADS", str(args.threads))

    import cv2

    import armo
    from armo.cameras import Camera
    from armo.overlays import ArraySource, Mp4Writer, OverlayRenderer, SyntheticSource, write_overlay_video
    from armo.overlays.wireframe import mesh_edges
    from armo.synth import make_session

    cv2.setNumThreads(args.threads)
    started = time.perf_counter()
    session = make_session(n_frames=args.frames, seed=0)
    options = armo.FitOptions(shape_frames=min(10, args.frames), shape_iterations=(20, 20), pose_iterations=(5, 10),
                              batch_size=30, n_threads=args.threads)
    fit = armo.fit(session.model, session.cameras, keypoints=session.keypoints, points=session.points, options=options)
    results = armo.Results.from_fit(fit, session.cameras, fps=session.fps, keypoints_2d=session.keypoints)
    source = SyntheticSource(session, 0)
    images = np.stack([image for _, image in source])
    pinhole = results.cameras[0]
    distorted = Camera(pinhole.name, pinhole.image_size_px, pinhole.matrix, [-0.25, 0.05, 0.0, 0.0, 0.0],
                       pinhole.rotvec_camera_from_world, pinhole.translation_camera_from_world_m)
    faces = results.model.faces
    edges, _ = mesh_edges(faces)
    all_vertices = results.vertices()
    keypoints = results.keypoints()
    detections = results.keypoints_2d()[:, 0]
    print(f"setup (session, fit, images): {time.perf_counter() - started:.1f} s; "
          f"{args.frames} frames of {images.shape[2]}×{images.shape[1]}, {len(faces)} faces, {args.threads} threads")

    report: dict = {"load_average_at_start": os.getloadavg()[0], "threads": args.threads, "frames": args.frames, "repeats": args.repeats,
                    "image_size_px": [int(images.shape[2]), int(images.shape[1])], "faces": int(len(faces)), "cases": {}}
    with tempfile.TemporaryDirectory() as folder:
        for camera_label, camera in (("pinhole", pinhole), ("distorted", distorted)):
            t0 = time.perf_counter()
            OverlayRenderer(camera, faces)  # the canvas and its map, once per camera
            map_s = time.perf_counter() - t0
            for style in ("shaded", "wireframe"):
                renderer = OverlayRenderer(camera, faces, style=style)
                names = ("pose", "rasterize", "draw", "encode", "baseline")
                wall: dict[str, list[float]] = {name: [] for name in names}
                cpu: dict[str, list[float]] = {name: [] for name in names}
                with Mp4Writer(Path(folder) / "stages.mp4", 640, 480, 60.0, n_threads=args.threads) as writer:
                    for _ in range(args.repeats):
                        for t in range(args.frames):
                            clock = [(time.perf_counter(), time.process_time())]
                            vertices = results.vertices([t])[0]
                            clock.append((time.perf_counter(), time.process_time()))
                            raster = renderer.rasterize(vertices)
                            clock.append((time.perf_counter(), time.process_time()))
                            rgb = renderer.draw(images[t], raster, keypoints_in_world=keypoints[t], detections_px=detections[t])
                            clock.append((time.perf_counter(), time.process_time()))
                            writer.write(rgb)
                            clock.append((time.perf_counter(), time.process_time()))
                            grey_rgb = cv2.cvtColor(images[t], cv2.COLOR_GRAY2RGB)
                            if style == "shaded":
                                painter_shaded(grey_rgb, camera, faces, all_vertices[t], np.array(renderer.options.mesh_colour_rgb),
                                               renderer.options.alpha, renderer.options.ambient)
                            else:
                                painter_wireframe(grey_rgb, camera, edges, all_vertices[t], renderer.options.mesh_colour_rgb)
                            clock.append((time.perf_counter(), time.process_time()))
                            for i, name in enumerate(names):
                                wall[name].append(clock[i + 1][0] - clock[i][0])
                                cpu[name].append(clock[i + 1][1] - clock[i][1])
                # end to end: the public function, frames streamed from memory into an MP4
                end_to_end, end_to_end_cpu = [], []
                for _ in range(args.repeats):
                    t0, c0 = time.perf_counter(), time.process_time()
                    video = write_overlay_video(dataclass_with_camera(results, camera), 0, ArraySource(images),
                                                Path(folder) / "overlay.mp4", style=style, n_threads=args.threads)
                    end_to_end.append((time.perf_counter() - t0) / video.n_frames)
                    end_to_end_cpu.append((time.process_time() - c0) / video.n_frames)
                # the draw step split through the public API: image → RGB alone, + mesh, + keypoints
                split: dict[str, list[float]] = {"to_rgb": [], "with_mesh": [], "with_keypoints": []}
                for t in range(args.frames):
                    raster = renderer.rasterize(all_vertices[t])
                    for name, call in (("to_rgb", lambda: renderer.draw(images[t], None)),
                                       ("with_mesh", lambda: renderer.draw(images[t], raster)),
                                       ("with_keypoints", lambda: renderer.draw(images[t], None, keypoints_in_world=keypoints[t],
                                                                                detections_px=detections[t]))):
                        c0 = time.process_time()
                        call()
                        split[name].append(time.process_time() - c0)
                split_ms = {name: median_ms(samples) for name, samples in split.items()}
                draw_split_cpu_ms = {"to_rgb": split_ms["to_rgb"], "mesh": split_ms["with_mesh"] - split_ms["to_rgb"],
                                     "keypoints": split_ms["with_keypoints"] - split_ms["to_rgb"]}
                ms = {name: median_ms(samples) for name, samples in wall.items()}
                cpu_ms = {name: median_ms(samples) for name, samples in cpu.items()}
                overlay_ms = ms["rasterize"] + ms["draw"]
                case = {
                    "map_s": map_s,
                    "ms_per_frame": ms,
                    "cpu_ms_per_frame": cpu_ms,
                    "draw_split_cpu_ms": draw_split_cpu_ms,
                    "overlay_ms": overlay_ms,
                    "overlay_fps": 1e3 / overlay_ms,
                    # the least disturbed of the runs (the machine is shared); the median too
                    "end_to_end_ms": float(np.min(end_to_end) * 1e3),
                    "end_to_end_fps": 1.0 / float(np.min(end_to_end)),
                    "end_to_end_median_ms": median_ms(end_to_end),
                    "end_to_end_cpu_ms": float(np.min(end_to_end_cpu) * 1e3),
                    "baseline_ms": ms["baseline"],
                    "baseline_over_overlay": ms["baseline"] / overlay_ms,
                    "baseline_over_overlay_cpu": cpu_ms["baseline"] / (cpu_ms["rasterize"] + cpu_ms["draw"]),
                    "codec": video.codec,
                }
                report["cases"][f"{camera_label}/{style}"] = case
                print(f"{camera_label:9s} {style:9s}: pose {ms['pose']:.2f} + rasterize {ms['rasterize']:.2f} + draw "
                      f"{ms['draw']:.2f} + encode {ms['encode']:.2f} ms/frame (CPU {cpu_ms['pose']:.2f} + "
                      f"{cpu_ms['rasterize']:.2f} + {cpu_ms['draw']:.2f} + {cpu_ms['encode']:.2f}); overlay (rasterize+draw) "
                      f"{case['overlay_fps']:.0f} fps; end to end {case['end_to_end_fps']:.0f} fps "
                      f"({case['end_to_end_cpu_ms']:.1f} ms CPU/frame); cv2 painter's baseline {ms['baseline']:.2f} ms = "
                      f"{case['baseline_over_overlay']:.1f}× the overlay ({case['baseline_over_overlay_cpu']:.1f}× in CPU time); "
                      f"map {map_s:.2f} s once; draw = to RGB {draw_split_cpu_ms['to_rgb']:.2f} + mesh "
                      f"{draw_split_cpu_ms['mesh']:.2f} + keypoints {draw_split_cpu_ms['keypoints']:.2f} ms CPU")
    report["seconds"] = time.perf_counter() - started
    report["load_average_at_end"] = os.getloadavg()[0]
    print(f"total {report['seconds']:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)


def dataclass_with_camera(results, camera):
    """The results with camera 0 replaced by ``camera``."""
    import dataclasses

    from armo.cameras import CameraGroup

    return dataclasses.replace(results, cameras=CameraGroup([camera, *list(results.cameras)[1:]]))


if __name__ == "__main__":
    main()

"""``armo-fit overlay``: a results store's mesh and keypoints drawn over one camera's video.

::

    armo-fit overlay results.h5 --camera cam_0 --video cam_0.mp4 -o cam_0_overlay.mp4
    armo-fit overlay results.h5 --camera 123456789012_infrared_1 --video 123456789012.db3 \\
        --style wireframe --frames 0:600 --grid grid.png --grid-frames 6
"""

from __future__ import annotations

import argparse
from typing import Any

from armo.overlays.errors import OverlayInputError
from armo.overlays.options import STYLES
from armo.session import parse_frame_range

__all__ = ["add_overlay_parser", "run_overlay"]


def add_overlay_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Adds the ``overlay`` command to ``armo-fit``'s subparsers (its ``run`` is :func:`run_overlay`)."""
    parser = subparsers.add_parser(
        "overlay", help="draw the fitted mesh and keypoints over a camera's video (MP4, PNG grid)",
        description="Draws a results store's fitted mesh (shaded or wireframe) and keypoints, with the detected 2D "
                    "keypoints, over one camera's video or RealSense recording, frames matched by recording frame "
                    "number, and writes an MP4 and/or a PNG grid (docs/overlays.md).",
        epilog="Exit status: 0 done, 2 bad input.")
    parser.add_argument("results", help="the results store (.h5)")
    parser.add_argument("--camera", required=True, help="the camera's name in the results' calibration")
    parser.add_argument("--video", required=True, metavar="PATH_OR_RECORDING",
                        help="the camera's images: a video (frames counted from 0), a RealSense recording (.bag/.db3) "
                             "or a .npy array (T, H, W[, 3])")
    parser.add_argument("-o", "--output", default=None, metavar="OUT.mp4", help="the MP4 to write")
    parser.add_argument("--style", choices=list(STYLES), default="shaded", help="how the mesh is drawn (default: %(default)s)")
    parser.add_argument("--frames", metavar="START:STOP", help="only recording frames START <= f < STOP (either may be empty)")
    parser.add_argument("--stream", default="infrared_1", choices=["infrared_1", "infrared_2", "color", "depth"],
                        help="a recording's stream to draw on (default: %(default)s, a D435's left IR imager)")
    parser.add_argument("--alpha", type=float, default=0.6, help="opacity of the mesh, 0..1 (default: %(default)s)")
    parser.add_argument("--no-keypoints", action="store_true", help="do not draw the mesh's keypoints")
    parser.add_argument("--no-detections", action="store_true", help="do not draw the detected 2D keypoints")
    parser.add_argument("--fps", type=float, default=None, help="the video's frame rate (default: the results', else the source's)")
    parser.add_argument("--grid", default=None, metavar="GRID.png", help="also write a PNG of --grid-frames frames")
    parser.add_argument("--grid-frames", type=int, default=6, metavar="N",
                        help="frames in the grid, spread over the chosen frames (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=None, help="encoder threads (default: FFmpeg's choice)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(run=run_overlay)
    return parser


def run_overlay(args: argparse.Namespace) -> int:
    """``armo-fit overlay``: writes the MP4 and/or the grid, prints what was written; returns 0."""
    import armo
    from armo.cli import fit_progress_bars
    from armo.overlays.frames import camera_index
    from armo.overlays.grid import overlay_grid, spread_frames
    from armo.overlays.sources import open_source
    from armo.overlays.video import write_overlay_video

    if args.output is None and args.grid is None:
        raise OverlayInputError("nothing to write: give -o OUT.mp4 and/or --grid GRID.png")
    if args.threads is not None and args.threads < 1:
        raise OverlayInputError(f"--threads must be at least 1, got {args.threads}")
    frames = parse_frame_range(args.frames)
    results = armo.load_results(args.results)
    camera_index(results, args.camera)  # an unknown camera fails before the video is opened
    options = dict(style=args.style, alpha=args.alpha, keypoints=not args.no_keypoints, detections=not args.no_detections)
    source = open_source(args.video, stream=args.stream)
    try:
        if args.output is not None:
            with fit_progress_bars(not args.no_progress) as progress:
                video = write_overlay_video(results, args.camera, source, args.output, frames=frames, fps=args.fps,
                                            n_threads=args.threads, progress=progress, **options)
            print(f"wrote {video.n_frames} frames ({video.width_px}×{video.height_px}, {video.fps:g} fps, {video.codec}): "
                  f"{video.path}")
        if args.grid is not None:
            numbers = spread_frames(results, args.grid_frames, frames=frames)
            grid = overlay_grid(results, {args.camera: source}, numbers, args.grid, **options)
            print(f"wrote a grid of {len(numbers)} frames ({grid.shape[1]}×{grid.shape[0]}): {args.grid}")
    finally:
        close = getattr(source, "close", None)
        if close is not None:
            close()
    return 0

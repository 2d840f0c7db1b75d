"""The ``armo-fit`` command.

``armo-fit demo`` runs the main job on built-in data: it makes a synthetic session of the
treadmill rig (four stereo depth cameras, noisy and occluded keypoints, depth point clouds),
fits shape and pose, prints the accuracy against the truth and the frame rate, and writes
pictures of the fitted meshes beside the truth.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

__all__ = ["main"]


def _demo(args: argparse.Namespace) -> int:
    from armo.demo import run_demo

    if args.frames < 1:
        raise ValueError(f"--frames must be at least 1, got {args.frames}")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be at least 1, got {args.threads}")
    run_demo(Path(args.output), n_frames=args.frames, seed=args.seed, n_threads=args.threads)
    return 0


def _record(args: argparse.Namespace) -> int:
    from armo.realsense import record

    paths = record(
        Path(args.output), duration_s=args.duration, serials=args.serial or None, fps=args.fps,
        emitter=not args.no_emitter, hardware_sync=not args.no_sync,
    )
    for path in paths:
        print(path)
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from armo.calibration.calibrate import run_calibrate

    return run_calibrate(args)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="armo-fit", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="fit a built-in synthetic session end to end and write pictures")
    demo.add_argument("--output", default="armo-demo-output", help="folder for the pictures (default: %(default)s)")
    demo.add_argument("--frames", type=int, default=240, help="frames in the synthetic session (default: %(default)s)")
    demo.add_argument("--seed", type=int, default=0, help="seed of the session and the fit (default: %(default)s)")
    demo.add_argument("--threads", type=int, default=None, help="worker threads (default: one per core)")
    demo.set_defaults(run=_demo)
    rec = sub.add_parser("record", help="record connected RealSense D435s (IR 1, IR 2, depth; one file per serial)")
    rec.add_argument("--output", default="recordings", help="folder for the recordings (default: %(default)s)")
    rec.add_argument("--duration", type=float, default=None, help="seconds to record (default: until Ctrl-C)")
    rec.add_argument("--serial", action="append", help="record only this camera (repeatable; default: all)")
    rec.add_argument("--fps", type=int, default=60, help="frames per second at 640x480 (default: %(default)s)")
    rec.add_argument("--no-emitter", action="store_true", help="turn the IR emitter off")
    rec.add_argument("--no-sync", action="store_true", help="leave the cameras' hardware sync mode alone")
    rec.set_defaults(run=_record)
    cal = sub.add_parser("calibrate", help="calibrate a rig from chessboard or ChArUco images/videos; writes calibration.toml")
    cal.add_argument("--camera", action="append", required=True, metavar="NAME=SOURCE",
                     help="a camera's images: a folder, a glob pattern or a video (repeat per camera; frames match by index)")
    cal.add_argument("--board", choices=["chessboard", "charuco"], required=True, help="the board type")
    cal.add_argument("--board-size", required=True, metavar="COLSxROWS",
                     help="chessboard: inner corners (e.g. 9x6); charuco: squares (e.g. 7x5)")
    cal.add_argument("--square-mm", type=float, required=True, help="square side, millimetres")
    cal.add_argument("--marker-mm", type=float, default=None, help="ChArUco marker side, millimetres")
    cal.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco ArUco dictionary (default: %(default)s)")
    cal.add_argument("--every", type=int, default=1, help="use every n-th frame (default: %(default)s)")
    cal.add_argument("--output", default="calibration.toml", help="the calibration to write (default: %(default)s)")
    cal.set_defaults(run=_calibrate)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``armo-fit``; returns the exit status."""
    from armo.errors import ArmoError

    args = _parser().parse_args(argv)
    try:
        return int(args.run(args))
    except (ArmoError, FileNotFoundError, ValueError) as error:
        print(f"armo-fit: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

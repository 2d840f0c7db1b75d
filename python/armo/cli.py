"""The ``armo-fit`` command: fit mouse meshes to multi-camera keypoints and depth.

Commands:
  demo        make a synthetic session, write it as a lab's files, fit it and show the accuracy
  fit         fit a session (session.toml) into its results store; resumes an interrupted run
  detect      keypoints and masks of videos or recordings by an ONNX detector
  train-detector  fine-tune the detector on a lab's labelled frames (DeepLabCut, COCO)
  pointcloud  turn depth recordings into a cloud file for a session
  export      export a results store (NWB, movement netCDF, CSV, animated glTF, OBJ)
  report      the figures and an HTML page of a results store (losses, errors, PCA, warnings)
  overlay     the fitted mesh drawn over a camera's video (MP4) or a grid of frames (PNG)
  view        a results store in the Rerun 3D viewer
  calibrate   calibrate a rig from chessboard or ChArUco images or videos
  record      record connected RealSense D435s

Exit status: 0 done, 1 the fit failed (it diverged, or a batch failed on the cluster too often), 2 bad input (a wrong session file,
a missing or unreadable file, an unwritable output), 130 interrupted (Ctrl-C or SIGTERM; the
results store keeps every finished batch and the same command resumes it).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import signal
import sys
from pathlib import Path
from typing import Iterator, NoReturn, Optional, Sequence

from armo.session import parse_frame_range

__all__ = ["main", "fit_progress_bars", "EXIT_OK", "EXIT_FIT_FAILED", "EXIT_BAD_INPUT", "EXIT_INTERRUPTED"]

EXIT_OK, EXIT_FIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


@contextlib.contextmanager
def fit_progress_bars(enabled: bool = True) -> Iterator[object]:
    """A ``progress(stage, done, total)`` callback drawing one tqdm bar per stage."""
    from tqdm import tqdm

    bars: dict[str, tqdm] = {}
    labels = {"shape": ("shape stage", "stage"), "pose": ("pose batches", "frame")}

    def progress(stage: str, done: int, total: int, **info: int) -> None:
        if not enabled:
            return
        if stage not in bars:
            desc, unit = labels.get(stage, (stage, "it"))
            bars[stage] = tqdm(total=total, desc=desc, unit=unit, leave=True, file=sys.stderr)
        bar = bars[stage]
        if "batches" in info:
            bar.set_postfix_str(f"batches {info['batches_done']}/{info['batches']} done, {info['running']} running, {info['failed']} failed", refresh=False)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    try:
        yield progress
    finally:
        for bar in bars.values():
            bar.close()


def _fit(args: argparse.Namespace) -> int:
    import armo

    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be at least 1, got {args.threads}")
    session = armo.Session.load(args.session)
    if args.solver is not None:
        session = dataclasses.replace(session, options=session.options.replace(solver=args.solver))
    if args.shape_solver is not None:
        session = dataclasses.replace(session, options=session.options.replace(shape_solver=args.shape_solver))
    output = Path(args.output) if args.output else session.output
    frames = parse_frame_range(args.frames)
    from armo.cluster import connect

    cluster_options = {"config": Path(args.jobqueue_config) if args.jobqueue_config else None, "queue": args.queue,
                       "cores": args.cores, "memory": args.memory, "walltime": args.walltime, "account": args.account}
    with connect(scheduler=args.scheduler, workers=args.workers, cluster=args.cluster, jobs=args.jobs,
                 allowed_failures=args.max_retries + 1, **(cluster_options if args.cluster else {})) as client, \
            fit_progress_bars(not args.no_progress) as progress:
        results = session.fit(frames=frames, output=output, overwrite=args.overwrite, n_threads=args.threads,
                              progress=progress, client=client, retries=args.max_retries)
    print(f"fitted {results.n_frames} frames; results store: {output}")
    return EXIT_OK


def _export(args: argparse.Namespace) -> int:
    import armo
    from armo.exports import export

    results = armo.load_results(args.results)
    options: dict[str, object] = {}
    if args.frames:
        start, stop = parse_frame_range(args.frames) or (None, None)
        import numpy as np

        from armo.session import frames_between

        options["frames"] = np.flatnonzero(frames_between(results.frame_indices, start, stop))
    if args.include_2d:
        options["include_2d"] = True
    written = export(results, args.output, args.format, **options)
    print(f"exported {args.format or 'by suffix'}: {written if not isinstance(written, list) else args.output}")
    return EXIT_OK


def _view(args: argparse.Namespace) -> int:
    import numpy as np

    import armo
    from armo.session import frames_between
    from armo.viewer import ViewOptions, view

    results = armo.load_results(args.results)
    frames = None
    if args.frames:
        start, stop = parse_frame_range(args.frames) or (None, None)
        frames = np.flatnonzero(frames_between(results.frame_indices, start, stop))
    options = ViewOptions(every=args.every, mesh=not args.no_mesh, cloud=not args.no_cloud)
    sent = view(results, frames=frames, save=args.save, connect=args.connect, clouds=args.clouds, options=options)
    print(f"sent {sent} frames to {'the recording ' + args.save if args.save else 'the viewer'}")
    return EXIT_OK


def _demo(args: argparse.Namespace) -> int:
    from armo.demo import run_demo

    if args.frames < 1:
        raise ValueError(f"--frames must be at least 1, got {args.frames}")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be at least 1, got {args.threads}")
    if args.image_frames < 0:
        raise ValueError(f"--image-frames must be at least 0, got {args.image_frames}")
    run_demo(Path(args.output), n_frames=args.frames, seed=args.seed, n_threads=args.threads, compare=not args.no_compare,
             image_frames=args.image_frames)
    return EXIT_OK


def _record(args: argparse.Namespace) -> int:
    from armo.realsense import record

    paths = record(
        Path(args.output), duration_s=args.duration, serials=args.serial or None, fps=args.fps,
        emitter=not args.no_emitter, hardware_sync=not args.no_sync,
    )
    for path in paths:
        print(path)
    return EXIT_OK


def _calibrate(args: argparse.Namespace) -> int:
    from armo.calibration.calibrate import run_calibrate

    return run_calibrate(args)


def _parser() -> argparse.ArgumentParser:
    from armo import __version__

    lines = (__doc__ or "").split("\n\n")
    parser = argparse.ArgumentParser(
        prog="armo-fit", description=lines[0], epilog="\n\n".join(lines[1:]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"armo {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="make a synthetic session, write it as a lab's files, fit it, show the accuracy",
                          description="Makes a synthetic session of the treadmill rig with known truth, writes it as a lab would "
                                      "have it (calibration.toml, DeepLabCut tables, clouds.h5, session.toml) into --output, runs "
                                      "`armo-fit fit` on it (and again without the point-cloud term), prints the accuracy against the "
                                      "truth and writes pictures and the report (`armo-fit report`); last, it detects keypoints and masks in "
                                      "rendered infrared frames with the default detector and fits those, beside the fit of "
                                      "the synthetic detections.")
    demo.add_argument("--output", default="armo-demo-output", help="folder for the session, results and pictures (default: %(default)s)")
    demo.add_argument("--frames", type=int, default=240, help="frames in the synthetic session (default: %(default)s)")
    demo.add_argument("--seed", type=int, default=0, help="seed of the session and the fit (default: %(default)s)")
    demo.add_argument("--threads", type=int, default=None, help="worker threads (default: one per core)")
    demo.add_argument("--no-compare", action="store_true",
                      help="skip the second fit without the point-cloud term (the report's comparison)")
    demo.add_argument("--image-frames", type=int, default=24,
                      help="frames of the last stage, from infrared images through the default detector to the fit "
                           "(0 skips it; default: %(default)s)")
    demo.set_defaults(run=_demo)

    fit = sub.add_parser("fit", help="fit a session (session.toml) into its results store",
                         description="Fits shape and pose to a session (see docs/session-file.md) and writes the results store "
                                     "(HDF5) batch by batch. Run the same command again after an interruption to resume; a "
                                     "store written by other inputs or options is refused (use --overwrite or --output).",
                         epilog="Exit status: 0 done, 1 the fit failed, 2 bad input, 130 interrupted.")
    fit.add_argument("session", help="the session file (session.toml)")
    fit.add_argument("--frames", metavar="START:STOP", help="fit only recording frames START <= f < STOP (either may be empty)")
    fit.add_argument("--output", help="the results store (default: the session's `output`)")
    fit.add_argument("--overwrite", action="store_true", help="start afresh, replacing an existing results store")
    fit.add_argument("--threads", type=int, default=None, help="worker threads (default: the session's, else one per core)")
    fit.add_argument("--solver", choices=["adam", "lm"], default=None,
                     help="pose-stage optimiser: adam, or lm (Levenberg–Marquardt) "
                          "(default: the session's fit.solver, else adam)")
    fit.add_argument("--shape-solver", choices=["adam", "lm"], default=None,
                     help="shape-stage optimiser: adam, or lm (default: the session's fit.shape_solver, else adam)")
    fit.add_argument("--no-progress", action="store_true", help="no progress bars")
    dask = fit.add_argument_group("on a Dask cluster (pip install \"armo[cluster]\"; docs/cluster.md)")
    dask.add_argument("--scheduler", metavar="ADDRESS", help="send pose batches to a running Dask scheduler (tcp://host:8786)")
    dask.add_argument("--workers", type=int, metavar="N", help="start a local cluster of N worker processes")
    dask.add_argument("--cluster", choices=["slurm", "pbs", "sge", "lsf", "htcondor", "moab", "oar"],
                      help="start workers as batch jobs through dask-jobqueue")
    dask.add_argument("--jobs", type=int, default=1, help="--cluster: batch jobs to start, one worker each (default: %(default)s)")
    dask.add_argument("--queue", help="--cluster: queue / partition")
    dask.add_argument("--cores", type=int, help="--cluster: cores per job (one pose batch per core)")
    dask.add_argument("--memory", help="--cluster: memory per job, e.g. 16GB")
    dask.add_argument("--walltime", help="--cluster: walltime per job, e.g. 04:00:00")
    dask.add_argument("--account", help="--cluster: account / project to charge")
    dask.add_argument("--jobqueue-config", metavar="YAML", help="--cluster: a dask config file with a jobqueue: section")
    dask.add_argument("--max-retries", type=int, default=2,
                      help="times a batch is retried after its worker died or it failed (default: %(default)s)")
    fit.set_defaults(run=_fit)

    from armo.point_clouds.from_recordings import add_pointcloud_arguments

    pc = sub.add_parser("pointcloud", help="turn depth recordings into a cloud file (clouds.h5) for a session",
                        description="Reads RealSense recordings (one per depth camera), matches their frames, cleans each "
                                    "frame's cloud (crop, outliers, voxel grid) and writes a cloud file (docs/cloud-file.md).")
    add_pointcloud_arguments(pc)

    exp = sub.add_parser("export", help="export a results store: nwb, movement, csv, gltf, obj",
                         description="Exports a results store (docs/exports.md): NWB with ndx-pose, movement's xarray layout "
                                     "as netCDF, CSV of joint positions and angles, the posed mesh as an animated glTF, or one "
                                     "OBJ per frame.")
    exp.add_argument("results", help="the results store (.h5)")
    exp.add_argument("--format", choices=["nwb", "movement", "csv", "gltf", "obj"], default=None,
                     help="the format (default: from the output's suffix: .nwb, .nc, .csv, .glb; a folder for obj)")
    exp.add_argument("--output", required=True, help="the file (or folder, for obj) to write")
    exp.add_argument("--frames", metavar="START:STOP", help="only recording frames START <= f < STOP")
    exp.add_argument("--include-2d", action="store_true", help="NWB: also the 2D keypoint inputs per camera")
    exp.set_defaults(run=_export)

    view = sub.add_parser("view", help="show a results store in the Rerun 3D viewer (pip install \"armo[viewer]\")",
                          description="Streams the posed meshes, joints, keypoints, triangulated detections, point clouds "
                                      "and cameras of a results store into the Rerun viewer, on the recording's frame and "
                                      "time timelines, to scrub through in 3D.")
    view.add_argument("results", help="the results store (.h5)")
    view.add_argument("--frames", metavar="START:STOP", help="only recording frames START <= f < STOP")
    view.add_argument("--every", type=int, default=1, help="send every n-th frame (default: %(default)s)")
    view.add_argument("--save", metavar="FILE.rrd", help="write a Rerun recording instead of opening the viewer")
    view.add_argument("--connect", metavar="URL", help="send to a running viewer (rerun+http://host:9876/proxy)")
    view.add_argument("--clouds", metavar="CLOUDS.h5", help="the cloud file (default: the session's, if it names one)")
    view.add_argument("--no-mesh", action="store_true", help="joints and keypoints only")
    view.add_argument("--no-cloud", action="store_true", help="leave the point clouds out")
    view.set_defaults(run=_view)

    from armo.detection.cli import add_detect_parser, add_train_parser
    from armo.overlays.cli import add_overlay_parser
    from armo.report.cli import add_report_parser

    add_detect_parser(sub)
    add_train_parser(sub)
    add_report_parser(sub)
    add_overlay_parser(sub)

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
    cal.add_argument("--fix-k3", action="store_true",
                     help="hold the radial distortion coefficient k3 at 0 (few views, or boards far from the image corners)")
    cal.add_argument("--output", default="calibration.toml", help="the calibration to write (default: %(default)s)")
    cal.set_defaults(run=_calibrate)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``armo-fit``; returns the exit status (see the module docs)."""
    from armo.errors import ArmoError, CancelledError, FitDivergedError
    from armo.results.batch_runners import BatchFailedError

    args = _parser().parse_args(argv)
    if argv is None:  # a process of its own: its allocator is ours to set (armo.malloc_arenas)
        from armo.malloc_arenas import limit_malloc_arenas

        limit_malloc_arenas()
    # SIGTERM (a cluster's scheduler, `kill`) stops the fit like Ctrl-C: committed work stays.
    # Both are remembered as well as raised: a library that turns the KeyboardInterrupt into an
    # error of its own (pandas' C reader reports "Calling read(nbytes) on source failed") must
    # not make an interrupted run read as bad input.
    signalled: list[int] = []

    def interrupt(signum: int, frame: object) -> None:
        signalled.append(signum)
        raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)} if _on_main_thread() else {}
    interrupted_message = "armo-fit: interrupted; finished batches are kept, run the same command to resume"
    try:
        return int(args.run(args))
    except (KeyboardInterrupt, CancelledError):
        print(interrupted_message, file=sys.stderr)
        return EXIT_INTERRUPTED
    except (FitDivergedError, BatchFailedError) as error:
        if signalled:
            print(interrupted_message, file=sys.stderr)
            return EXIT_INTERRUPTED
        print(f"armo-fit: the fit failed: {error}", file=sys.stderr)
        return EXIT_FIT_FAILED
    except (ArmoError, OSError, ValueError) as error:
        if signalled:
            print(interrupted_message, file=sys.stderr)
            return EXIT_INTERRUPTED
        print(f"armo-fit: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _on_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def exit_with(status: int) -> NoReturn:
    """Leaves the process with ``status``, under ``python -m armo.cli`` too.

    There CPython (3.8 and later) exits by SIGINT instead, whatever the status, once a
    KeyboardInterrupt has passed through code that ``exec`` ran from a string (dataclasses and
    namedtuples make their methods so), even one that ``main`` handled: ``Py_RunMain`` checks a
    flag that such code sets. An interrupted run therefore leaves at once (``os._exit``) with
    its output flushed; its results store is closed by then.
    """
    if status == EXIT_INTERRUPTED:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(status)
    sys.exit(status)


if __name__ == "__main__":
    exit_with(main())

"""``armo-fit report``: the report of a results store from the command line.

::

    armo-fit report RESULTS.h5 [--output DIR] [--compare OTHER.h5] [--clouds FILE]
                    [--behaviour CSV] [--format png,svg] [--max-frames N] [--threads N]

:func:`add_report_parser` adds the subcommand to ``armo-fit``'s subparsers; :func:`main` runs it
alone (``python -m armo.report.cli RESULTS.h5 ...``) with armo-fit's exit codes: 0 done,
2 bad input (a file that is missing or not a results store, bad options), 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Optional, Sequence

__all__ = ["add_report_parser", "main", "run_report"]

EXIT_OK, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 2, 130


def add_report_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Adds the ``report`` subcommand to an ``argparse`` subparsers object; its ``run`` default
    is :func:`run_report`."""
    parser = subparsers.add_parser(
        "report", help="write the report of a results store: figures and one self-contained HTML page",
        description="Writes the report of a fit (docs/report.md): loss curves, cloud-to-mesh distances, keypoint "
                    "errors, a posture PCA and joint angles as figures, the numbers as report.json, and report.html "
                    "with every figure embedded and the fit's warnings.",
        epilog="Exit status: 0 done, 2 bad input, 130 interrupted.",
    )
    parser.add_argument("results", help="the results store (.h5)")
    parser.add_argument("--output", help="the report's folder (default: RESULTS_report beside the store)")
    parser.add_argument("--compare", metavar="OTHER.h5", help="another fit of the same frames (e.g. without the point-cloud term)")
    parser.add_argument("--clouds", metavar="FILE", help="the cloud file (default: the one the fit's session names)")
    parser.add_argument("--behaviour", metavar="CSV", help="behaviour labels: a CSV with columns frame (recording frame) and behaviour")
    parser.add_argument("--format", default="png,svg", help="figure formats, comma-separated: png, svg, pdf (default: %(default)s)")
    parser.add_argument("--max-frames", type=int, default=None,
                        help="frames whose mesh is posed for cloud-to-mesh distances (default: 200)")
    parser.add_argument("--threads", type=int, default=None, help="threads of the native queries (default: one per core)")
    parser.set_defaults(run=run_report)
    return parser


def run_report(args: argparse.Namespace) -> int:
    """Runs ``armo-fit report`` on parsed arguments; returns the exit status (errors raise)."""
    from armo.report import report
    from armo.report.collect import DEFAULT_MAX_MESH_FRAMES
    from armo.report.inputs import as_results, read_behaviour_csv

    if args.max_frames is not None and args.max_frames < 1:
        raise ValueError(f"--max-frames must be at least 1, got {args.max_frames}")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be at least 1, got {args.threads}")
    store = Path(args.results)
    results, _ = as_results(store)
    behaviour = read_behaviour_csv(args.behaviour, results.frame_indices) if args.behaviour else None
    output = Path(args.output) if args.output else store.with_name(f"{store.stem}_report")
    files = report(
        store, output, compare=args.compare, clouds=args.clouds, behaviour=behaviour,
        formats=[f for f in args.format.split(",") if f.strip()],
        max_frames=args.max_frames or DEFAULT_MAX_MESH_FRAMES, n_threads=args.threads,
    )
    print(f"report: {files.page} ({len(files.figures)} figures, {len(files.warnings)} warnings)")
    return EXIT_OK


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``armo-fit report`` alone: ``argv`` as after the word ``report``; returns the exit status."""
    from armo.errors import ArmoError

    parser = argparse.ArgumentParser(prog="armo-fit")
    add_report_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["report", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.run(args))
    except KeyboardInterrupt:
        print("armo-fit report: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (ArmoError, OSError, ValueError, TypeError) as error:
        print(f"armo-fit report: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())

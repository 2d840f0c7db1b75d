"""The ``armo-fit`` command.

``armo-fit demo`` runs the main job on built-in data: today it loads the default mouse, poses it
and writes pictures; as the fitting lands it grows into the whole pipeline.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

__all__ = ["main"]


def _demo(args: argparse.Namespace) -> int:
    import numpy as np

    from armo.body_model import BodyModel
    from armo.plots import render_views
    from armo.poses import example_poses

    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    model = BodyModel.load(args.model)
    print(f"loaded {model}")
    print(f"  joints: {', '.join(model.joint_names)}")
    print(f"  keypoints: {', '.join(model.keypoint_names)}")
    poses = example_poses(model)
    for i, (name, params) in enumerate(poses.items()):
        posed = model.pose(params)
        assert posed.vertices is not None and posed.joints is not None and posed.keypoints is not None
        path = output / f"pose_{i}_{name.split(',')[0].replace(' ', '_')}.png"
        render_views(path, posed.vertices[0], model.faces, title=name, keypoints=posed.keypoints[0])
        print(f"  wrote {path}")
    # Posing throughput on this machine, to show what the core does.
    rng = np.random.default_rng(0)
    n_frames = 600
    rest = model.rest_params(n_frames)
    params = rest.replace(rotvecs=rng.uniform(-0.2, 0.2, rest.rotvecs.shape) * model.dof_masks)
    start = time.perf_counter()
    model.pose(params)
    seconds = time.perf_counter() - start
    print(f"posed {n_frames} frames (N={model.n_vertices} vertices) in {seconds * 1e3:.1f} ms "
          f"({n_frames / seconds:,.0f} frames/s)")
    print(f"pictures are in {output.resolve()}")
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="armo-fit", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the main job on built-in demo data and write pictures")
    demo.add_argument("--output", default="armo-demo-output", help="folder for the pictures (default: %(default)s)")
    demo.add_argument("--model", default=None, help="a glTF model file instead of the default mouse")
    demo.set_defaults(run=_demo)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``armo-fit``; returns the exit status."""
    from armo.errors import ArmoError

    args = _parser().parse_args(argv)
    try:
        return int(args.run(args))
    except (ArmoError, FileNotFoundError) as error:
        print(f"armo-fit: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

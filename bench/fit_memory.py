"""Peak memory of a fit against the session's length: `armo-fit fit` on a lab's files (session
file, DeepLabCut tables, cloud file, results store) and `armo.fit` on arrays in memory.

Each run is a fresh child process; its peak resident set (``ru_maxrss``) is measured before
the fit (inputs ready: imports, model, the arrays or the written files) and after it, so the
growth is what the fit itself holds. The session path (``Session.fit``, what ``armo-fit fit``
runs) also samples the resident set every 0.25 s: its largest value until the pose stage has
finished 600 frames (6 batches here, "first batches") and its largest value after that, which for a
flat fit are the same. ``session-arenas`` is the session path with glibc's malloc arenas
limited as ``armo-fit`` limits them (:mod:`armo.malloc_arenas`); ``session`` leaves glibc's
default (what a notebook gets). The session is a 30-frame synthetic session tiled to the
length wanted (memory does not depend on what the frames show); iteration caps are small
because memory does not depend on them either.

    python bench/fit_memory.py [--frames 300 1200 3000] [--modes session arrays] [--output bench/results/fit_memory.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import textwrap
import time
from pathlib import Path

CHILD = textwrap.dedent(
    """
    import json, os, resource, sys, tempfile, time
    if sys.argv[2] == "session-arenas":  # what armo-fit does when it starts
        from armo.malloc_arenas import limit_malloc_arenas

        assert limit_malloc_arenas()
    from pathlib import Path
    from types import SimpleNamespace
    import numpy as np
    import armo
    from armo.synth import make_session

    n_frames, mode = int(sys.argv[1]), sys.argv[2]
    model = armo.BodyModel.load()
    base = make_session(n_frames=30, seed=1, model=model)
    reps = -(-n_frames // 30)
    keypoints = np.concatenate([base.keypoints] * reps)[:n_frames]
    points = (list(base.points) * reps)[:n_frames]
    options = dict(shape_frames=10, shape_iterations=(3, 3), pose_iterations=(2, 3), batch_size=100, batch_overlap=5)
    folder = Path(tempfile.mkdtemp())
    if mode.startswith("session"):
        from armo.demo_files import write_session_files

        tiled = SimpleNamespace(cameras=base.cameras, model=model, keypoints=keypoints, points=points, fps=base.fps)
        session_path = write_session_files(folder, tiled, fit_table={**options, "n_threads": 2})
        del tiled, keypoints, points
    before_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    sampled = {"first": 0.0, "after": 0.0}
    if mode.startswith("session"):
        import threading

        phase = ["first"]

        def rss_mib():
            with open("/proc/self/status") as status:
                return next(int(line.split()[1]) / 1024 for line in status if line.startswith("VmRSS"))

        def sample():
            while True:
                sampled[phase[0]] = max(sampled[phase[0]], rss_mib())
                time.sleep(0.25)

        def progress(stage, done, total, **info):
            if stage == "pose" and done >= min(600, total // 2) and phase[0] == "first":
                sampled["first"] = max(sampled["first"], rss_mib())
                phase[0] = "after"

        threading.Thread(target=sample, daemon=True).start()
        armo.Session.load(session_path).fit(progress=progress)
    else:
        armo.fit(model, base.cameras, keypoints=keypoints, points=points, options=armo.FitOptions(**options, n_threads=2))
    seconds = time.perf_counter() - start
    after_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"frames": n_frames, "mode": mode, "before_mib": before_kib / 1024, "peak_mib": after_kib / 1024,
                      "seconds": seconds, "first_batches_mib": sampled["first"], "after_first_batches_mib": sampled["after"]}))
    """
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[300, 1200, 3000])
    parser.add_argument("--modes", nargs="+", choices=["session", "session-arenas", "arrays"],
                        default=["session", "session-arenas", "arrays"])
    parser.add_argument("--output", type=Path, default=Path(__file__).parent / "results" / "fit_memory.json")
    args = parser.parse_args()
    rows = []
    for mode in args.modes:
        for n_frames in args.frames:
            done = subprocess.run([sys.executable, "-c", CHILD, str(n_frames), mode], capture_output=True, text=True, timeout=1800)
            if done.returncode != 0:
                raise SystemExit(f"{mode} {n_frames} failed:\n{done.stderr[-3000:]}")
            row = json.loads(done.stdout.strip().splitlines()[-1])
            row["growth_mib"] = row["peak_mib"] - row["before_mib"]
            rows.append(row)
            print(f"{mode:8s} {n_frames:6d} frames: before {row['before_mib']:7.1f} MiB, peak {row['peak_mib']:7.1f} MiB, "
                  f"growth {row['growth_mib']:7.1f} MiB, {row['seconds']:.1f} s"
                  + (f"; resident: first batches {row['first_batches_mib']:.1f} MiB, after {row['after_first_batches_mib']:.1f} MiB"
                     if mode.startswith("session") else ""), flush=True)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps({"machine": platform.processor() or platform.machine(), "date": time.strftime("%Y-%m-%d"),
                                       "rows": rows}, indent=1))


if __name__ == "__main__":
    main()

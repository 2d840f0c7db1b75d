"""Overhead of writing a results store during the fit, and the time to resume one (issue 7 §5).

On one synthetic session (``armo.synth``, cached by ``synthetic_session.py``), times, interleaved
over ``--repeats`` rounds (the order alternates each round, so drift in the machine's load
falls on both alike):

(a) ``armo.fit`` (results in memory);
(b) ``armo.results.fit_to_store`` into a fresh HDF5 store (``overwrite=True``), returning the
    store read back; the overhead is median(b) / median(a) − 1 (aim: below 5 %);
(c) the same call on the finished store (no overwrite): opens it, checks the fingerprint, finds
    nothing to do and reads it back — the fixed start-up cost of a resume;
(d) an interrupted run resumed: ``fit_to_store`` in a child process, SIGKILLed after
    ``--kill-at`` (default 0.5) of median(b), then the resume timed here until the store is
    complete, against the share of the work left (frames and batches not committed).

Then one more store run with timers around its main-thread parts (fingerprinting, glb bytes,
creating the file, shape/batch/frame writes, flush+fsync, history writes, finalisation's exact
objective and posing, reading back) says where the overhead goes; these parts overlap the
worker threads' fitting, so they bound the overhead from above, except the tail after the last
batch, which adds to the wall time in full.

Prints Markdown tables and writes ``bench/results/store_overhead.json``.

    python bench/store_overhead.py [--frames 600] [--repeats 3] [--resume-repeats R] [--kill-at 0.5]
                                   [--batch-size B] [--seed 0] [--threads 2]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

import armo
import armo.results
import armo.results.batch_runners
import armo.results.reader
import armo.results.store
import armo.results.stored_fit
from armo.results import ArrayObservations, fit_to_store

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_session import CachedSession, load_session  # noqa: E402

RESULTS_JSON = Path(__file__).parent / "results" / "store_overhead.json"
WARM_UP_FRAMES = 60


def time_plain(session: CachedSession, options: armo.FitOptions) -> float:
    start = time.perf_counter()
    armo.fit(session.model, session.cameras, keypoints=session.keypoints, points=session.points, options=options)
    return time.perf_counter() - start


def time_store(session: CachedSession, options: armo.FitOptions, path: Path, *, overwrite: bool = True) -> float:
    """Wall time of ``fit_to_store`` (observations wrapped inside the timing, store read back)."""
    start = time.perf_counter()
    fit_to_store(session.model, session.cameras, ArrayObservations(session.keypoints, session.points), path,
                 options=options, overwrite=overwrite)
    return time.perf_counter() - start


def store_state(path: Path) -> dict[str, Any]:
    import h5py

    with h5py.File(path, "r") as f:
        committed = f["pose/committed"][:].astype(bool)
        done = f["frames/done"][:].astype(bool)
        return {"shape_done": bool(f["shape/done"][()]), "batches": int(committed.size),
                "batches_committed": int(committed.sum()), "frames": int(done.size), "frames_done": int(done.sum())}


def fit_options(args: argparse.Namespace) -> armo.FitOptions:
    options = armo.FitOptions(n_threads=args.threads)
    return options if args.batch_size is None else options.replace(batch_size=args.batch_size)


# ---------------------------------------------------------------------------------- interrupted
def child(args: argparse.Namespace) -> int:
    """``--child STORE``: a fresh store written until the parent kills this process."""
    session = load_session(args.frames, args.seed, verbose=False)
    observations = ArrayObservations(session.keypoints, session.points)
    print("start", flush=True)
    fit_to_store(session.model, session.cameras, observations, args.child,
                 options=fit_options(args))
    print("finished", flush=True)
    return 0


def interrupted_resume(session: CachedSession, options: armo.FitOptions, args: argparse.Namespace,
                       path: Path, kill_after_s: float) -> dict[str, Any]:
    """Kills a child's store run ``kill_after_s`` after it starts fitting, then times the resume."""
    path.unlink(missing_ok=True)
    command = [sys.executable, __file__, "--child", str(path), "--frames", str(args.frames),
               "--seed", str(args.seed), "--threads", str(args.threads)]
    if args.batch_size is not None:
        command += ["--batch-size", str(args.batch_size)]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline().strip()
    if line != "start":
        proc.kill()
        raise RuntimeError(f"the child did not start its fit (said {line!r})")
    started = time.perf_counter()
    time.sleep(kill_after_s)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_after = time.perf_counter() - started
    state = store_state(path)
    resume_s = time_store(session, options, path, overwrite=False)
    final = store_state(path)
    assert final["frames_done"] == final["frames"], final
    return {"killed_after_s": killed_after, "resume_s": resume_s, **state,
            "frames_left_share": 1 - state["frames_done"] / state["frames"],
            "batches_left_share": 1 - state["batches_committed"] / state["batches"]}


# ---------------------------------------------------------------------------------- breakdown
class Timers:
    """Wall seconds and calls per named part, summed; which threads ran them is recorded too."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.lock = threading.Lock()

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*a: Any, **k: Any) -> Any:
            start = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                with self.lock:
                    self.seconds[name] += time.perf_counter() - start
                    self.calls[name] += 1

        return timed


@contextlib.contextmanager
def patched(timers: Timers, observations: ArrayObservations) -> Iterator[None]:
    """Timers around the store run's parts, removed afterwards (no file is changed)."""
    sf, st, rd = armo.results.stored_fit, armo.results.store, armo.results.reader
    runners = armo.results.batch_runners
    Store = st.ResultsStore
    saved: list[tuple[Any, str, Any]] = []

    def patch(owner: Any, attr: str, name: str, *, static: bool = False) -> None:
        original = owner.__dict__[attr] if isinstance(owner, type) else getattr(owner, attr)
        saved.append((owner, attr, original))
        target = getattr(owner, attr)  # bound for classmethods
        wrapped = timers.wrap(name, target)
        setattr(owner, attr, staticmethod(wrapped) if static else wrapped)

    patch(sf, "model_bytes", "model glb bytes (fingerprint + blob)")
    patch(observations, "fingerprint", "observations sha256 (keypoints + clouds)")
    patch(Store, "create", "store create (datasets allocated, keypoints_2d, fsync)", static=True)
    patch(Store, "open_for_resume", "store open_for_resume", static=True)
    patch(Store, "write_shape", "write_shape (incl. its flush+fsync)")
    patch(Store, "write_batch", "write_batch (incl. its flush+fsync)")
    patch(Store, "write_frames", "write_frames (incl. its flush+fsync)")
    patch(Store, "_sync", "flush+fsync (each commit does 2)")
    patch(st, "_write_history", "history writes")
    patch(Store, "read_batch", "read_batch (finalisation)")
    patch(Store, "read_frames", "read_frames (finalisation)")
    patch(Store, "frames_done", "frames_done reads")
    patch(runners, "final_frames", "final frames (objective + pose, on the batch workers)")
    patch(sf, "_temporal", "temporal terms at batch boundaries")
    patch(sf._native, "join_frames", "join_frames")
    patch(sf._native, "fit_shape", "shape stage (native, waits on a worker)")
    patch(rd, "load_results", "load_results (store read back)")
    try:
        yield
    finally:
        for owner, attr, original in reversed(saved):
            setattr(owner, attr, original)


def breakdown(session: CachedSession, options: armo.FitOptions, path: Path) -> dict[str, Any]:
    timers = Timers()
    observations = ArrayObservations(session.keypoints, session.points)
    batch_ends: list[float] = []
    start = time.perf_counter()

    def progress(stage: str, done: int, total: int, **info: int) -> None:
        if stage == "pose":
            batch_ends.append(time.perf_counter() - start)

    with patched(timers, observations):
        start = time.perf_counter()
        fit_to_store(session.model, session.cameras, observations, path, options=options, overwrite=True,
                     progress=progress)
        total = time.perf_counter() - start
    import h5py

    with h5py.File(path, "r") as f:
        batch_seconds = f["pose/seconds"][:]
        shape_seconds = f["shape/seconds"][:]
    parts = {k: {"s": timers.seconds[k], "calls": timers.calls[k]} for k in timers.seconds}
    return {"total_s": total, "parts": parts, "batch_fit_seconds_sum": float(batch_seconds.sum()),
            "shape_core_seconds": shape_seconds.tolist(), "file_bytes": path.stat().st_size}


# ---------------------------------------------------------------------------------- main
def machine() -> dict[str, str]:
    def run(*cmd: str) -> str:
        return subprocess.run(list(cmd), capture_output=True, text=True).stdout.strip()

    return {"date_utc": run("date", "-u"), "lscpu_head": "\n".join(run("lscpu").splitlines()[:20]),
            "nproc": run("nproc"), "uptime_before": run("uptime"), "python": platform.python_version()}


def sliced(session: CachedSession, n: int) -> CachedSession:
    import dataclasses

    return dataclasses.replace(session, keypoints=session.keypoints[:n], points=session.points[:n],
                               truth=session.truth.frames(0, n))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batch-size", type=int, default=None, help="FitOptions.batch_size (default: its default)")
    parser.add_argument("--resume-repeats", type=int, default=None, help="interrupted runs (default: --repeats)")
    parser.add_argument("--kill-at", type=float, default=0.5, help="share of a store run's time before the kill")
    parser.add_argument("--dir", type=Path, default=None, help="folder for the stores (default: a temporary one)")
    parser.add_argument("--out", type=Path, default=RESULTS_JSON)
    parser.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        return child(args)

    info = machine()
    session = load_session(args.frames, args.seed)
    options = fit_options(args)
    folder = Path(tempfile.mkdtemp(prefix="armo_store_overhead_", dir=args.dir))
    path = folder / "results.h5"
    fs = subprocess.run(["df", "-T", str(folder)], capture_output=True, text=True).stdout.strip().splitlines()[-1]
    try:
        print(f"{session.n_frames} frames, {args.threads} threads, batch_size {options.batch_size}, stores in {folder} ({fs.split()[1]})", flush=True)
        warm = sliced(session, min(WARM_UP_FRAMES, session.n_frames))
        time_plain(warm, options)
        time_store(warm, options, path)

        plain, store, finished = [], [], []
        for r in range(args.repeats):
            for which in (("plain", "store") if r % 2 == 0 else ("store", "plain")):
                if which == "plain":
                    plain.append(time_plain(session, options))
                else:
                    store.append(time_store(session, options, path))
                    finished.append(time_store(session, options, path, overwrite=False))
            print(f"round {r + 1}: fit {plain[-1]:.2f} s, fit_to_store {store[-1]:.2f} s "
                  f"({store[-1] / plain[-1] - 1:+.1%}), finished-store resume {finished[-1]:.3f} s", flush=True)
        file_bytes = path.stat().st_size
        a, b, c = (float(np.median(x)) for x in (plain, store, finished))
        pair_ratios = [s / p - 1 for p, s in zip(plain, store)]

        # Fixed costs of a resume's start-up, each alone (median of 5).
        observations = ArrayObservations(session.keypoints, session.points)
        fixed = {
            "observations sha256 (keypoints + clouds)": observations.fingerprint,
            "model glb bytes": lambda: armo.results.stored_fit.model_bytes(session.model),
            "load_results (store read back)": lambda: armo.load_results(path),
        }
        fixed_s = {}
        for name, fn in fixed.items():
            runs = []
            for _ in range(5):
                t0 = time.perf_counter()
                fn()
                runs.append(time.perf_counter() - t0)
            fixed_s[name] = float(np.median(runs))

        resumes = []
        for r in range(args.repeats if args.resume_repeats is None else args.resume_repeats):
            out = interrupted_resume(session, options, args, folder / f"interrupted_{r}.h5", args.kill_at * b)
            resumes.append(out)
            print(f"interrupted run {r + 1}: killed after {out['killed_after_s']:.2f} s with "
                  f"{out['batches_committed']}/{out['batches']} batches, {out['frames_done']}/{out['frames']} frames "
                  f"committed; resume {out['resume_s']:.2f} s", flush=True)

        print("breakdown run ...", flush=True)
        parts = breakdown(session, options, path)
        info["uptime_after"] = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    finally:
        shutil.rmtree(folder, ignore_errors=True)

    resume_s = float(np.median([x["resume_s"] for x in resumes]))
    left = float(np.median([x["batches_left_share"] for x in resumes]))
    summary = {
        "plain_fit_s_median": a, "store_fit_s_median": b, "overhead_median_ratio": b / a - 1,
        "overhead_per_round": pair_ratios, "finished_store_resume_s_median": c,
        "finished_store_resume_share_of_fit": c / b,
        "interrupted_resume_s_median": resume_s, "interrupted_batches_left_share_median": left,
        "interrupted_resume_over_full_run_median": float(np.median([x["resume_s"] / b for x in resumes])),
        "interrupted_resume_over_left_share_of_full_run_median":
            float(np.median([x["resume_s"] / (x["batches_left_share"] * b) for x in resumes if x["batches_left_share"] > 0] or [np.nan])),
        "store_file_mb": file_bytes / 1e6,
    }

    print(f"\n{session.n_frames} frames, FitOptions(n_threads={args.threads}, batch_size={options.batch_size}), median of {args.repeats}, interleaved\n")
    print("| case | median (s) | runs (s) |\n| --- | ---: | --- |")
    for label, xs in (("(a) armo.fit", plain), ("(b) fit_to_store, fresh store", store),
                      ("(c) fit_to_store on the finished store (resume, nothing to do)", finished)):
        print(f"| {label} | {np.median(xs):.3f} | {', '.join(f'{x:.3f}' for x in xs)} |")
    print(f"\noverhead (b)/(a) − 1: {b / a - 1:+.1%} (per round: {', '.join(f'{x:+.1%}' for x in pair_ratios)}); "
          f"aim < 5 %: {'met' if b / a - 1 < 0.05 else 'NOT met'}; store file {file_bytes / 1e6:.1f} MB")
    print(f"finished-store resume: {c:.3f} s = {c / b:.1%} of a store run; alone: "
          + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in fixed_s.items()))
    print("\n| interrupted run | killed after (s) | batches committed | frames committed | resume (s) | resume / full run | batches left |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for i, x in enumerate(resumes):
        print(f"| {i + 1} | {x['killed_after_s']:.2f} | {x['batches_committed']}/{x['batches']} | "
              f"{x['frames_done']}/{x['frames']} | {x['resume_s']:.2f} | {x['resume_s'] / b:.0%} | {x['batches_left_share']:.0%} |")
    print(f"\nbreakdown run: {parts['total_s']:.2f} s in all; main-thread parts (they overlap the workers' fitting):\n")
    print("| part | s | calls | share of (a) |\n| --- | ---: | ---: | ---: |")
    for name, p in sorted(parts["parts"].items(), key=lambda kv: -kv[1]["s"]):
        print(f"| {name} | {p['s']:.3f} | {p['calls']} | {p['s'] / a:.1%} |")
    print(f"\nworkers' batch fits, summed: {parts['batch_fit_seconds_sum']:.2f} s; "
          f"shape stage (core): {sum(parts['shape_core_seconds']):.2f} s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "command": " ".join(["python"] + sys.argv), "n_frames": session.n_frames, "seed": args.seed,
        "threads": args.threads, "batch_size": options.batch_size, "repeats": args.repeats, "kill_at": args.kill_at, "store_filesystem": fs,
        "machine": info, "summary": summary, "plain_fit_s": plain, "store_fit_s": store,
        "finished_store_resume_s": finished, "resume_fixed_parts_s": fixed_s, "interrupted": resumes,
        "breakdown": parts,
    }, indent=2))
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

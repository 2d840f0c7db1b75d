"""Frames per second of the pose stage against the number of local Dask worker processes (issue 12).

On one synthetic session (``armo.synth.make_session(n_frames, seed)``, cached by
``synthetic_session.py``) with ``FitOptions(batch_size=50)`` (so that there are enough pose
batches to spread), times ``armo.results.fit_to_store`` into a fresh store for:

- ``threads``: the in-process threaded run (``client=None``, ``FitOptions(n_threads=2)``), the
  baseline;
- ``dask-N`` for each N of ``--workers`` (default 1 2 4): a
  ``distributed.LocalCluster(n_workers=N, threads_per_worker=1, processes=True,
  dashboard_address=":0")`` and ``client=`` its client. The cluster is started, and every worker
  has imported armo, before the clock starts; its start-up is reported apart.

Configurations are interleaved over ``--repeats`` rounds (the order is reversed every other
round, so drift in the machine's load falls on all alike). Per run: the whole ``fit_to_store``
(wall), the pose stage (progress callback: first call with stage "pose" to the last), the shape
stage and each batch's seconds as the store records them (``shape/seconds``, ``pose/seconds``),
the calling process's CPU seconds and its finalisation time (the exact per-frame losses that the
calling process computes for every batch's frames), and whether the final poses are
bit-identical to the threaded run's. Also the pickled size of one batch's inputs (what each
task sends to a worker besides the model) and the workers' memory; and, after the rounds, one
1-worker run with the default ``batch_size`` 300 (the per-core rate of a full-size batch, a
worker's peak memory) and the calling process's exact-evaluation rate, which bounds how fast it
can finalise the frames that the workers send back.

Prints Markdown and writes ``bench/results/distributed_scaling.json``.

    python bench/distributed_scaling.py [--frames 600] [--repeats 2] [--workers 1 2 4]
                                        [--batch-size 50] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import pickle
import shutil
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np

import armo
import armo.results.stored_fit as stored_fit
from armo.results import ArrayObservations, fit_to_store

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_session import CachedSession, load_session  # noqa: E402

RESULTS_JSON = Path(__file__).parent / "results" / "distributed_scaling.json"


def machine() -> dict[str, str]:
    def run(*command: str) -> str:
        return subprocess.run(command, capture_output=True, text=True).stdout.strip()

    import dask
    import distributed

    return {"date_utc": run("date", "-u"), "lscpu_head": "\n".join(run("lscpu").splitlines()[:20]), "nproc": run("nproc"),
            "uptime": run("uptime"), "python": platform.python_version(), "dask": dask.__version__,
            "distributed": distributed.__version__, "git": run("git", "rev-parse", "--short", "HEAD")}


def start_cluster(n_workers: int) -> tuple[Any, Any, float]:
    """A local cluster of ``n_workers`` processes, each with armo imported; its start-up seconds."""
    import distributed

    start = time.perf_counter()
    cluster = distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                       dashboard_address=":0", silence_logs=40)
    client = distributed.Client(cluster)
    client.wait_for_workers(n_workers)
    client.run(lambda: __import__("armo.results.batch_runners").__name__)
    return cluster, client, time.perf_counter() - start


def _peak_rss_mb() -> float:
    """This process's peak resident memory, MB: VmHWM of /proc/self/status (Linux). Not
    ``ru_maxrss``, which keeps the peak of the process that spawned it across exec."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def worker_memory(client: Any) -> dict[str, dict[str, float]]:
    """Each worker process's resident memory now (as the scheduler last heard it) and its peak, MB."""
    info = client.scheduler_info()["workers"]
    peak = client.run(_peak_rss_mb)
    return {address: {"now_mb": w["metrics"]["memory"] / 1e6, "peak_mb": peak.get(address, float("nan"))}
            for address, w in info.items()}


def default_batch_run(session: CachedSession, path: Path) -> dict[str, Any]:
    """One worker, default options (batch_size 300): per-core pose rate and worker memory of a
    full-size batch, and the calling process's exact evaluation rate (its finalisation work)."""
    from armo.fitting import Objective

    cluster, client, _ = start_cluster(1)
    try:
        idle = worker_memory(client)
        result = one_run(session, armo.FitOptions(), path, client)
        after = worker_memory(client)
    finally:
        client.close()
        cluster.close()
    del result["_final"]
    evaluation = {}
    for n in (1, 2):
        objective = Objective(session.model, session.cameras, keypoints=session.keypoints, points=list(session.points),
                              options=armo.FitOptions(n_threads=n))
        t = time.perf_counter()
        objective.evaluate(session.truth)
        evaluation[f"exact_evaluation_fps_{n}_threads"] = session.n_frames / (time.perf_counter() - t)
    return {**result, "worker_memory_idle": idle, "worker_memory_after": after, **evaluation,
            "caller_finalise_fps": session.n_frames / result["caller_finalise_s"]}


def one_run(session: CachedSession, options: armo.FitOptions, path: Path, client: Any) -> dict[str, Any]:
    pose_calls: list[float] = []
    finalise_s = [0.0]

    def progress(stage: str, done: int, total: int, **info: int) -> None:
        if stage == "pose":
            pose_calls.append(time.perf_counter())

    # What the writing process still does per batch's frames: write and flag them (the posing
    # and the exact losses run where the batches run).
    original = stored_fit.ResultsStore.write_frames

    def timed_final(*args: Any, **kwargs: Any) -> Any:
        t = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            finalise_s[0] += time.perf_counter() - t

    stored_fit.ResultsStore.write_frames = timed_final
    try:
        cpu = time.process_time()
        start = time.perf_counter()
        fit_to_store(session.model, session.cameras, ArrayObservations(session.keypoints, session.points), path,
                     options=options, overwrite=True, progress=progress, client=client)
        wall = time.perf_counter() - start
        cpu = time.process_time() - cpu
    finally:
        stored_fit.ResultsStore.write_frames = original
    with h5py.File(path, "r") as f:
        shape_seconds = f["shape/seconds"][:].tolist()
        batch_seconds = f["pose/seconds"][:].tolist()
        batches = f["pose/batches"][:]
        final = {name: f[f"frames/{name}"][:] for name in ("rotvecs", "translations", "joints")}
    pose_s = pose_calls[-1] - pose_calls[0]
    n = session.n_frames
    return {
        "wall_s": wall, "pose_s": pose_s, "pose_fps": n / pose_s, "whole_fps": n / wall,
        "shape_seconds": shape_seconds, "batch_seconds": batch_seconds,
        "batch_seconds_sum": float(np.sum(batch_seconds)),
        "batch_frames_extended": int(np.sum(batches[:, 3] - batches[:, 2])),
        "per_core_fps": n / float(np.sum(batch_seconds)),
        "caller_cpu_s": cpu, "caller_finalise_s": finalise_s[0], "_final": final,
    }


def batch_sizes(session: CachedSession, batch_size: int, starts: list[int]) -> dict[str, Any]:
    """Pickled bytes of a batch's keypoints and clouds (and of the model, sent with every task)."""
    sizes = {}
    for s in starts:
        e = min(s + batch_size, session.n_frames)
        sizes[f"{s}:{e}"] = len(pickle.dumps((session.keypoints[s:e], list(session.points[s:e]))))
    points = [len(p) for p in session.points]
    return {"batch_frames": batch_size, "inputs_bytes": sizes, "model_bytes": len(pickle.dumps(session.model)),
            "mean_points_per_frame": float(np.mean(points)), "keypoints_shape_per_frame": list(session.keypoints.shape[1:])}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--batch-size", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS_JSON)
    args = parser.parse_args()

    info = machine()
    print(f"{info['date_utc']}; nproc {info['nproc']}; {info['uptime']}", flush=True)
    session = load_session(args.frames, args.seed)
    sizes = {"300": batch_sizes(session, 300, [0, session.n_frames // 2 - 150]),
             str(args.batch_size): batch_sizes(session, args.batch_size, [0, session.n_frames // 2])}
    configs = ["threads"] + [f"dask-{n}" for n in args.workers]
    runs: dict[str, list[dict[str, Any]]] = {c: [] for c in configs}
    startup: dict[str, list[float]] = {c: [] for c in configs if c != "threads"}
    memory: dict[str, list[dict[str, float]]] = {c: [] for c in startup}
    loads: list[str] = [info["uptime"]]
    tmp = Path(tempfile.mkdtemp(prefix="armo_dask_bench_"))

    # Warm-up: one small in-process fit (imports, first allocations).
    warm = load_session(args.frames, args.seed, verbose=False)
    fit_to_store(warm.model, warm.cameras, ArrayObservations(warm.keypoints[:60], warm.points[:60]), tmp / "warm.h5",
                 options=armo.FitOptions(batch_size=args.batch_size, n_threads=2), overwrite=True)
    total_start = time.perf_counter()
    for r in range(args.repeats):
        order = configs if r % 2 == 0 else configs[::-1]
        for config in order:
            path = tmp / f"{config}.h5"
            if config == "threads":
                result = one_run(session, armo.FitOptions(batch_size=args.batch_size, n_threads=2), path, None)
            else:
                n = int(config.split("-")[1])
                cluster, client, up = start_cluster(n)
                try:
                    startup[config].append(up)
                    result = one_run(session, armo.FitOptions(batch_size=args.batch_size), path, client)
                    memory[config].append(worker_memory(client))
                finally:
                    client.close()
                    cluster.close()
            runs[config].append(result)
            print(f"round {r + 1} {config:8s}: whole {result['wall_s']:6.2f} s, pose {result['pose_s']:6.2f} s "
                  f"({result['pose_fps']:6.1f} frames/s), shape {sum(result['shape_seconds']):5.2f} s, "
                  f"caller finalisation {result['caller_finalise_s']:5.2f} s", flush=True)
        loads.append(subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    total_s = time.perf_counter() - total_start
    default = default_batch_run(session, tmp / "default.h5")
    print(f"one worker, default batch_size 300: batch seconds {[round(x, 1) for x in default['batch_seconds']]}, "
          f"{default['per_core_fps']:.1f} frames/s per core; worker peak RSS "
          f"{max(m['peak_mb'] for m in default['worker_memory_idle'].values()):.0f} MB idle -> "
          f"{max(m['peak_mb'] for m in default['worker_memory_after'].values()):.0f} MB after the batch; caller finalisation "
          f"{default['caller_finalise_fps']:.0f} frames/s; exact evaluation {default['exact_evaluation_fps_1_threads']:.0f} "
          f"(1 thread) / {default['exact_evaluation_fps_2_threads']:.0f} (2 threads) frames/s", flush=True)

    # Bit-identity against the threaded run of the same round.
    identical = {c: all(all(np.array_equal(runs[c][r]["_final"][k], runs["threads"][r]["_final"][k])
                            for k in ("rotvecs", "translations", "joints")) for r in range(args.repeats))
                 for c in configs}
    for c in configs:
        for result in runs[c]:
            del result["_final"]

    def med(c: str, key: str) -> float:
        return statistics.median(x[key] for x in runs[c])

    base = "dask-1" if "dask-1" in runs else configs[1]
    summary = {}
    for c in configs:
        summary[c] = {
            "whole_s": med(c, "wall_s"), "pose_s": med(c, "pose_s"), "pose_fps": med(c, "pose_fps"),
            "whole_fps": med(c, "whole_fps"), "shape_s": statistics.median(sum(x["shape_seconds"]) for x in runs[c]),
            "per_core_fps": med(c, "per_core_fps"), "batch_seconds_sum": med(c, "batch_seconds_sum"),
            "caller_cpu_s": med(c, "caller_cpu_s"), "caller_finalise_s": med(c, "caller_finalise_s"),
            "pose_speedup_vs_dask1": med(base, "pose_s") / med(c, "pose_s"),
            "whole_speedup_vs_dask1": med(base, "wall_s") / med(c, "wall_s"),
            "cluster_startup_s": statistics.median(startup[c]) if c in startup else None,
            "worker_peak_rss_mb_max": max((max(w["peak_mb"] for w in m.values()) for m in memory.get(c, [])), default=None),
            "bit_identical_to_threads": identical[c],
        }

    print(f"\n{args.frames} frames, batch_size {args.batch_size} ({len(runs['threads'][0]['batch_seconds'])} batches), "
          f"{args.repeats} rounds, {total_s:.0f} s; nproc {info['nproc']}")
    print("\n| configuration | whole fit (s) | pose stage (s) | pose frames/s | vs dask-1 (pose) | vs dask-1 (whole) "
          "| shape (s) | Σ batch s | frames/s per busy core | caller finalisation (s) | cluster start (s) | bit-identical |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    for c in configs:
        s = summary[c]
        up = f"{s['cluster_startup_s']:.1f}" if s["cluster_startup_s"] is not None else "–"
        print(f"| {c} | {s['whole_s']:.2f} | {s['pose_s']:.2f} | {s['pose_fps']:.1f} | {s['pose_speedup_vs_dask1']:.2f}× "
              f"| {s['whole_speedup_vs_dask1']:.2f}× | {s['shape_s']:.2f} | {s['batch_seconds_sum']:.1f} | {s['per_core_fps']:.1f} "
              f"| {s['caller_finalise_s']:.2f} | {up} | {s['bit_identical_to_threads']} |")
    cores = int(info["nproc"] or 1)
    note = (f"This machine has {cores} cores, so at most {cores} batches can run at once: dask-1 leaves one core to the "
            "calling process (finalisation, the store) and to the machine's other jobs, dask-2 fills both, and dask-4 "
            f"oversubscribes them ({4 / cores:.0f} worker processes per core), so it can only add overhead. "
            "Speed-ups past the core count need more machines; the per-core figure (frames / Σ batch seconds) "
            "is what to scale a cluster estimate by.")
    print("\n" + note)
    for k, v in sizes.items():
        print(f"pickled inputs of a {k}-frame batch: {', '.join(f'{r}: {b / 1e6:.2f} MB' for r, b in v['inputs_bytes'].items())}; "
              f"model {v['model_bytes']} bytes; {v['mean_points_per_frame']:.0f} cloud points per frame")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "command": "python bench/distributed_scaling.py " + " ".join(sys.argv[1:]),
        "frames": args.frames, "repeats": args.repeats, "batch_size": args.batch_size, "seed": args.seed,
        "machine": info, "uptime_after_rounds": loads, "total_s": total_s, "summary": summary, "runs": runs,
        "cluster_startup_s": startup, "worker_memory_mb": memory,
        "default_batch_one_worker": default, "batch_input_sizes": sizes, "note": note,
    }, indent=2) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

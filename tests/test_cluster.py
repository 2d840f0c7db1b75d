"""Pose batches on a real Dask cluster (LocalCluster of worker processes): the same bits as a
local run, a worker killed mid-batch is survived, a killed client resumes, SLURM job scripts."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

distributed = pytest.importorskip("distributed", reason='Dask clusters need pip install "armo[cluster]"')


from armo.results import ArrayObservations, fit_to_store  # noqa: E402
from armo.synth import make_session  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from stored_fit_child import OPTIONS  # noqa: E402


@pytest.fixture(scope="module")
def session(model):
    return make_session(n_frames=40, seed=3, model=model)


@pytest.fixture(scope="module")
def local_store(model, session, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("local") / "results.h5"
    fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), path, options=OPTIONS)
    return path


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=50) as cluster, distributed.Client(cluster) as c:
        yield c


def _values(path: Path) -> dict[str, bytes]:
    out = {}
    with h5py.File(path, "r") as f:
        for name in ("frames/rotvecs", "frames/translations", "frames/joints", "frames/keypoints", "frames/temporal",
                     "frames/losses/keypoints", "frames/losses/point_cloud", "pose/rotvecs", "pose/history", "shape/bone_scales"):
            out[name] = f[name][()].tobytes()
    return out


def test_a_cluster_fit_is_bit_identical_to_a_local_one(model, session, local_store, client, tmp_path) -> None:
    path = tmp_path / "results.h5"
    seen = []
    results = fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), path,
                           options=OPTIONS, client=client, progress=lambda stage, done, total, **info: seen.append(info))
    assert results.complete
    assert _values(path) == _values(local_store)
    assert any(info.get("batches") == 5 for info in seen), seen
    assert seen[-1]["batches_done"] == 5 and seen[-1]["failed"] == 0


def test_a_worker_killed_mid_batch_has_its_batch_retried(model, session, local_store, client, tmp_path) -> None:
    path = tmp_path / "results.h5"
    slow = OPTIONS.replace(pose_iterations=(50, 400), relative_tolerance=0.0)
    expected = tmp_path / "expected.h5"
    fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), expected, options=slow, client=client)
    killed = []

    def kill_a_busy_worker(stage: str, done: int, total: int, **info: int) -> None:
        if stage != "pose" or killed:
            return
        busy = [address for address, keys in client.processing().items() if keys]
        if busy:
            pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
            os.kill(pid, signal.SIGKILL)
            killed.append(busy[0])

    results = fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), path,
                           options=slow, client=client, progress=kill_a_busy_worker)
    assert killed, "no worker was busy when the pose stage started"
    assert results.complete
    assert _values(path) == _values(expected)
    client.wait_for_workers(2, timeout=60)  # the nanny restarted it


def test_a_killed_client_leaves_a_store_the_same_command_resumes(session, local_store, tmp_path) -> None:
    folder = tmp_path / "s"
    folder.mkdir()
    arrays = {f"points_{t}": p for t, p in enumerate(session.points)}
    np.savez(folder / "session.npz", keypoints=session.keypoints, n_frames=len(session.points), **arrays)
    (folder / "cameras.json").write_text(json.dumps(session.cameras.to_dict()))
    script = folder / "run.py"
    script.write_text(
        "import json, sys, numpy as np, armo\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "from stored_fit_child import OPTIONS\n"
        "from armo.cluster import connect\n"
        "from armo.results import ArrayObservations, fit_to_store\n"
        "data = np.load(sys.argv[1]); n = int(data['n_frames'])\n"
        "cameras = armo.CameraGroup.from_dict(json.loads(open(sys.argv[2]).read()))\n"
        "obs = ArrayObservations(data['keypoints'], [data[f'points_{t}'] for t in range(n)])\n"
        "import os, time\n"
        "def show(stage, done, total, batches_done=0, **info):\n"
        "    print(stage, batches_done, flush=True)\n"
        "    if stage == 'pose' and batches_done > 0 and os.environ.get('PAUSE_AFTER_FIRST_COMMIT'):\n"
        "        time.sleep(120)  # holds the commit loop: the kill lands with batches still to commit\n"
        "if __name__ == '__main__':  # worker processes import this module too\n"
        "    with connect(workers=2) as client:\n"
        "        fit_to_store(armo.BodyModel.load(), cameras, obs, sys.argv[3], options=OPTIONS.replace(\n"
        "            pose_iterations=(50, 400), relative_tolerance=0.0), client=client, progress=show)\n"
    )
    store = folder / "results.h5"
    command = [sys.executable, str(script), str(folder / "session.npz"), str(folder / "cameras.json"), str(store)]
    # Between printing a line and this process reading it the client goes on committing (a
    # loaded CI run once saw all 5 batches committed by the kill), so the first run holds its
    # commit loop after the first commit and is killed there.
    child = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True,
                             env={**os.environ, "PAUSE_AFTER_FIRST_COMMIT": "1"})
    assert child.stdout is not None
    for line in child.stdout:
        stage, batches_done = line.split()
        if stage == "pose" and int(batches_done) > 0:
            break
    os.killpg(child.pid, signal.SIGKILL)  # the client and the cluster it started, at once
    child.wait(timeout=60)
    with h5py.File(store, "r") as f:
        committed = int(f["pose/committed"][()].sum())
    assert 0 < committed < 5, f"{committed} of 5 batches were committed when the client was killed"
    rerun = subprocess.run(command, capture_output=True, text=True, timeout=600, start_new_session=True)
    assert rerun.returncode == 0, rerun.stderr
    uninterrupted = folder / "uninterrupted.h5"
    assert subprocess.run(command[:-1] + [str(uninterrupted)], capture_output=True, timeout=600).returncode == 0
    assert _values(store) == _values(uninterrupted)


def test_slurm_cluster_writes_the_job_script_asked_for() -> None:
    pytest.importorskip("dask_jobqueue")
    from armo.cluster import ClusterError, jobqueue_cluster

    with jobqueue_cluster("slurm", queue="short", cores=8, memory="16GB", walltime="02:00:00", account="mouselab") as cluster:
        script = cluster.job_script()
    assert "#SBATCH -p short" in script and "#SBATCH -A mouselab" in script
    assert "#SBATCH -t 02:00:00" in script and "#SBATCH --cpus-per-task=8" in script
    assert "--nthreads 8" in script, "one worker process per job, one pose batch per core"
    with pytest.raises(ClusterError, match="unknown cluster 'kubernetes'"):
        jobqueue_cluster("kubernetes")


def test_cli_refuses_two_ways_of_running_at_once(tmp_path, capsys) -> None:
    from armo import cli

    session = tmp_path / "session.toml"
    session.write_text("calibration = 'nowhere.toml'\n")
    assert cli.main(["fit", str(session), "--workers", "2", "--scheduler", "tcp://localhost:1"]) == 2


def test_a_scheduler_that_goes_away_stops_the_run_and_the_store_resumes(model, session, local_store, tmp_path) -> None:
    from armo.results.batch_runners import BatchFailedError

    path = tmp_path / "results.h5"
    slow = OPTIONS.replace(pose_iterations=(50, 400), relative_tolerance=0.0)
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=50)
    c = distributed.Client(cluster)

    def stop_the_scheduler(stage: str, done: int, total: int, **info: int) -> None:
        if stage == "pose" and info.get("batches_done", 0) >= 1 and cluster.status.name == "running":
            cluster.close()

    try:
        with pytest.raises((BatchFailedError, OSError)):
            fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), path,
                         options=slow, client=c, progress=stop_the_scheduler)
    finally:
        c.close()
        cluster.close()
    with h5py.File(path, "r") as f:
        assert 0 < f["pose/committed"][()].sum() < 5
    expected = tmp_path / "expected.h5"
    fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), expected, options=slow)
    fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), path, options=slow)
    assert _values(path) == _values(expected)


def test_cli_fits_a_session_on_a_running_scheduler_and_on_local_workers(session, client, tmp_path) -> None:
    from armo import cli
    from armo.demo_files import write_session_files

    fit_table = {"shape_frames": 12, "shape_iterations": [20, 30], "pose_iterations": [10, 25], "batch_size": 8, "batch_overlap": 3}
    path = write_session_files(tmp_path / "lab", session, fit_table=fit_table)
    assert cli.main(["fit", str(path), "--no-progress", "--output", str(tmp_path / "local.h5")]) == 0
    address = client.scheduler.address
    assert cli.main(["fit", str(path), "--no-progress", "--scheduler", address, "--output", str(tmp_path / "remote.h5")]) == 0
    assert cli.main(["fit", str(path), "--no-progress", "--workers", "2", "--output", str(tmp_path / "workers.h5")]) == 0
    assert _values(tmp_path / "remote.h5") == _values(tmp_path / "local.h5") == _values(tmp_path / "workers.h5")
    assert cli.main(["fit", str(path), "--no-progress", "--scheduler", "tcp://127.0.0.1:9", "--output", str(tmp_path / "x.h5")]) == 2


def test_a_batch_whose_workers_keep_dying_stops_the_run_naming_it(model, session, tmp_path) -> None:
    """With no failures allowed, the first worker death ends the run: BatchFailedError names
    the batch, and the store keeps what was committed."""
    import dask

    from armo.results.batch_runners import BatchFailedError

    slow = OPTIONS.replace(pose_iterations=(50, 400), relative_tolerance=0.0)
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=50
    ) as cluster, distributed.Client(cluster) as c:
        killed = []

        def kill_a_busy_worker(stage: str, done: int, total: int, **info: int) -> None:
            busy = [address for address, keys in c.processing().items() if keys]
            if stage == "pose" and busy and not killed:
                os.kill(c.run(os.getpid, workers=[busy[0]])[busy[0]], signal.SIGKILL)
                killed.append(busy[0])

        with pytest.raises(BatchFailedError, match=r"pose batch \d+ failed on the cluster \(KilledWorker"):
            fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), tmp_path / "r.h5",
                         options=slow, client=c, progress=kill_a_busy_worker, retries=0)
    assert killed


def test_jobqueue_settings_come_from_a_config_file(tmp_path) -> None:
    pytest.importorskip("dask_jobqueue")
    from armo.cluster import ClusterError, jobqueue_cluster

    config = tmp_path / "jobqueue.yaml"
    config.write_text("jobqueue:\n  slurm:\n    cores: 4\n    memory: 8GB\n    walltime: '01:30:00'\n    queue: long\n")
    with jobqueue_cluster("slurm", config=config) as cluster:
        script = cluster.job_script()
    assert "#SBATCH -p long" in script and "#SBATCH -t 01:30:00" in script and "--nthreads 4" in script
    (tmp_path / "bad.yaml").write_text("jobqueue: [unclosed")
    with pytest.raises(ClusterError, match="not valid YAML"):
        jobqueue_cluster("slurm", config=tmp_path / "bad.yaml")

"""Dask clusters for fitting: a running scheduler, a local cluster of worker processes, or a
batch-system cluster through dask-jobqueue (SLURM, PBS, SGE, LSF, HTCondor, Moab, OAR).

``armo-fit fit SESSION.toml --scheduler tcp://host:8786 | --workers N | --cluster slurm ...``
and ``session.fit(client=...)`` send the pose batches there; the results store is written by
the calling process, as in a local run (docs/cluster.md). Needs ``pip install "armo[cluster]"``.
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Any, Iterator, Optional

from armo.errors import ArmoError

__all__ = ["ClusterError", "JOBQUEUE_CLUSTERS", "connect", "jobqueue_cluster"]

#: ``--cluster`` names and their dask-jobqueue classes.
JOBQUEUE_CLUSTERS = {
    "slurm": "SLURMCluster", "pbs": "PBSCluster", "sge": "SGECluster", "lsf": "LSFCluster",
    "htcondor": "HTCondorCluster", "moab": "MoabCluster", "oar": "OARCluster",
}


class ClusterError(ArmoError):
    """A cluster that cannot be started or reached (the message says which and why)."""


def _distributed() -> Any:
    try:
        import distributed
    except ImportError as error:
        raise ClusterError('fitting on a cluster needs Dask: pip install "armo[cluster]"') from error
    return distributed


def jobqueue_cluster(
    kind: str,
    *,
    config: Optional[Path] = None,
    queue: Optional[str] = None,
    cores: Optional[int] = None,
    memory: Optional[str] = None,
    walltime: Optional[str] = None,
    account: Optional[str] = None,
    **extra: Any,
) -> Any:
    """A dask-jobqueue cluster (not yet scaled). Settings not given come from ``config`` (a
    dask config YAML with a ``jobqueue:`` section) or dask's own (~/.config/dask/jobqueue.yaml).
    Each job runs one worker process with ``cores`` threads: one pose batch per thread."""
    if kind not in JOBQUEUE_CLUSTERS:
        raise ClusterError(f"unknown cluster {kind!r}; armo knows {sorted(JOBQUEUE_CLUSTERS)}")
    _distributed()
    try:
        import dask
        import dask_jobqueue
    except ImportError as error:
        raise ClusterError('batch-system clusters need dask-jobqueue: pip install "armo[cluster]"') from error
    if config is not None:
        import yaml

        if not Path(config).is_file():
            raise ClusterError(f"no dask-jobqueue config file at {config}")
        try:
            dask.config.update(dask.config.config, yaml.safe_load(Path(config).read_text()) or {}, priority="new")
        except yaml.YAMLError as error:
            raise ClusterError(f"{config} is not valid YAML: {error}") from error
    given = {"queue": queue, "cores": cores, "memory": memory, "walltime": walltime, "account": account, **extra}
    settings = {k: v for k, v in given.items() if v is not None}
    try:
        return getattr(dask_jobqueue, JOBQUEUE_CLUSTERS[kind])(processes=1, **settings)
    except (ValueError, TypeError) as error:
        raise ClusterError(f"cannot set up the {kind} cluster: {error} (give --cores and --memory, or a config file)") from error


@contextlib.contextmanager
def connect(
    *,
    scheduler: Optional[str] = None,
    workers: Optional[int] = None,
    cluster: Optional[str] = None,
    jobs: int = 1,
    allowed_failures: int = 3,
    **cluster_options: Any,
) -> Iterator[Optional[Any]]:
    """A ``distributed.Client`` for one of: a running ``scheduler`` address, a local cluster of
    ``workers`` processes, or a batch-system ``cluster`` scaled to ``jobs`` jobs; ``None`` when
    none is asked for (the fit then runs in this process). Closes what it started."""
    chosen = [name for name, value in (("scheduler", scheduler), ("workers", workers), ("cluster", cluster)) if value]
    if len(chosen) > 1:
        raise ClusterError(f"give one of --scheduler, --workers, --cluster; got {', '.join(chosen)}")
    if not chosen:
        yield None
        return
    distributed = _distributed()
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": allowed_failures}):
        if scheduler:
            try:
                client = distributed.Client(scheduler, timeout="30s")
            except (OSError, TimeoutError) as error:
                raise ClusterError(f"cannot reach the Dask scheduler at {scheduler}: {error}") from error
            with client:
                yield client
            return
        if workers:
            if workers < 1:
                raise ClusterError(f"--workers must be at least 1, got {workers}")
            with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                          dashboard_address=":0", silence_logs=40) as local, distributed.Client(local) as client:
                yield client
            return
        assert cluster is not None
        with jobqueue_cluster(cluster, **cluster_options) as batch:
            batch.scale(jobs=jobs)
            with distributed.Client(batch) as client:
                print(f"armo-fit: {cluster} cluster, dashboard {batch.dashboard_link}; job script:\n{batch.job_script()}",
                      file=sys.stderr)
                yield client


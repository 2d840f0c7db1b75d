"""Where pose batches run: worker threads of this process, or a Dask cluster.

A batch is a pure function of its inputs (:func:`run_pose_batch`), so it runs the same — to the
bit — on a thread here or in a worker process elsewhere; the results come back to the one
process that writes the results store. Both runners offer ``submit``, ``wait`` (at most
``timeout`` seconds, so that Ctrl-C is seen), ``result`` and ``cancel``.
"""

from __future__ import annotations

import concurrent.futures as futures
import time
from typing import Any, Optional

from armo import _native
from armo.errors import ArmoError

__all__ = ["BatchFailedError", "LocalRunner", "DaskRunner", "run_pose_batch", "final_frames"]


class BatchFailedError(ArmoError):
    """A pose batch failed on the cluster more often than allowed (the message names it)."""


def run_pose_batch(
    model: Any, camera_arrays: tuple, keypoints: Any, clouds: list, warm_start: dict, native_options: dict,
    batch: int, first_frame: int, cancel: Optional[Any] = None,
) -> tuple[int, dict[str, Any], float]:
    """One pose batch (``_native.fit_pose_batch``): ``(batch, {"params", "history"}, seconds)``."""
    start = time.perf_counter()
    out = _native.fit_pose_batch(model._native, camera_arrays, keypoints, clouds, warm_start, native_options, batch, first_frame, cancel)
    return batch, out, time.perf_counter() - start


def final_frames(
    model: Any, camera_arrays: tuple, keypoints: Any, clouds: list, rotvecs: Any, translations: Any,
    bone_scales: Any, scale: float, weights: dict, n_threads: Optional[int] = None,
) -> dict[str, Any]:
    """The final values of a run of frames from their joined pose: posed joints and keypoints,
    the exact per-frame losses on every cloud point (T', 4) and the temporal terms within (T'−1,)."""
    from armo.params import Params

    objective = _native.Objective(model._native, camera_arrays, keypoints, clouds, weights, n_threads=n_threads)
    _, _, losses, temporal, _, _ = objective.value_and_grad(bone_scales, rotvecs, translations, scale)
    posed = model.pose(Params(bone_scales, rotvecs, translations, scale), vertices=False, n_threads=n_threads)
    return {"rotvecs": rotvecs, "translations": translations, "joints": posed.joints, "keypoints": posed.keypoints,
            "losses": losses, "temporal": temporal}


class LocalRunner:
    """Batches on ``workers`` threads of this process (the core releases the GIL)."""

    def __init__(self, workers: int, token: Any) -> None:
        self.capacity = 2 * workers  # one batch waiting per worker: memory bounded by the work in flight
        self.token = token
        self._pool = futures.ThreadPoolExecutor(max_workers=workers)

    def submit(self, batch: int, args: tuple) -> Any:
        return self._pool.submit(run_pose_batch, *args, self.token)

    def submit_final_frames(self, core: int, args: tuple) -> Any:
        return self._pool.submit(final_frames, *args)

    def wait(self, in_flight: set, timeout: float) -> tuple[set, set]:
        done, pending = futures.wait(in_flight, timeout=timeout, return_when=futures.FIRST_COMPLETED)
        return set(done), set(pending)

    def result(self, future: Any, batch: int) -> tuple[int, dict[str, Any], float]:
        return future.result()

    def status(self, in_flight: set) -> dict[str, int]:
        return {"running": sum(f.running() for f in in_flight), "failed": 0}

    def cancel(self, in_flight: set) -> None:
        self.token.cancel()
        futures.wait(in_flight)

    def close(self) -> None:
        self._pool.shutdown(wait=True)


class DaskRunner:
    """Batches as tasks of a Dask cluster (``distributed.Client``). A worker that dies mid-batch
    has its batch run again elsewhere; after the scheduler's ``allowed-failures`` (or ``retries``
    failures of the batch itself) the run stops naming the batch."""

    def __init__(self, client: Any, retries: int) -> None:
        from distributed import wait

        self.client = client
        self.retries = retries
        self._wait = wait
        nthreads = sum(client.nthreads().values()) or 1
        self.capacity = 2 * nthreads
        self._failed = 0
        self._batch_of: dict[Any, int] = {}

    def submit(self, batch: int, args: tuple) -> Any:
        # One thread per task: the cluster's parallelism is its workers' threads.
        model, cameras, keypoints, clouds, warm, native_options, b, first = args
        native_options = {**native_options, "n_threads": 1}
        try:
            future = self.client.submit(
                run_pose_batch, model, cameras, keypoints, clouds, warm, native_options, b, first,
                key=f"armo-pose-batch-{b}-{id(self)}", retries=self.retries, pure=False,
            )
        except Exception as error:  # the scheduler went away, the client was closed
            raise self._lost(batch, error) from error
        self._batch_of[future.key] = batch
        return future

    def submit_final_frames(self, core: int, args: tuple) -> Any:
        try:
            future = self.client.submit(final_frames, *args, 1, key=f"armo-final-frames-{core}-{id(self)}",
                                        retries=self.retries, pure=False)
        except Exception as error:
            raise self._lost(core, error) from error
        self._batch_of[future.key] = core
        return future

    def wait(self, in_flight: set, timeout: float) -> tuple[set, set]:
        try:
            result = self._wait(list(in_flight), timeout=timeout, return_when="FIRST_COMPLETED")
        except TimeoutError:
            return set(), in_flight
        except Exception as error:
            raise self._lost(min(self._batch_of.get(f.key, -1) for f in in_flight), error) from error
        return set(result.done), set(result.not_done)

    def _lost(self, batch: int, error: Exception) -> BatchFailedError:
        self._failed += 1
        return BatchFailedError(
            f"pose batch {batch} failed on the cluster ({type(error).__name__}: {error}); the store keeps every "
            "finished batch: fix the cluster and run the same command to resume"
        )

    def result(self, future: Any, batch: int) -> tuple[int, dict[str, Any], float]:
        try:
            return future.result()
        except ArmoError:
            raise
        except Exception as error:  # KilledWorker, a lost scheduler, ...
            raise self._lost(batch, error) from error

    def status(self, in_flight: set) -> dict[str, int]:
        return {"running": sum(f.status == "pending" for f in in_flight), "failed": self._failed}

    def cancel(self, in_flight: set) -> None:
        try:
            self.client.cancel(list(in_flight))
        except Exception:  # a scheduler that is gone has nothing left to cancel
            pass

    def close(self) -> None:
        pass

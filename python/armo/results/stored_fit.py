"""A fit that writes its results store as it goes and resumes where it stopped: :func:`fit_to_store`.

The steps are those of :func:`armo.fit` (the same core functions, so the numbers are the same):
initialisation (chunk by chunk) and shape stage, then pose batches in parallel worker threads, each committed to the store the
moment it finishes; the final values of a batch's frames (joined across overlaps, posed joints
and keypoints, exact per-frame losses on every cloud point) are committed as soon as every batch
they depend on is. Observations are read batch by batch from an :class:`Observations` source.
"""

from __future__ import annotations

import concurrent.futures as futures
import hashlib
import json
import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Optional, Protocol, Sequence

import numpy as np

from armo import _native
from armo.errors import ShapeError
from armo.results.store import ResultsStore, StoreLayout

if TYPE_CHECKING:
    from armo.body_model import BodyModel
    from armo.cameras import CameraGroup
    from armo.fitting import FitOptions
    from armo.results.results import Results

__all__ = ["Observations", "ArrayObservations", "fit_to_store", "FitProgress"]


class Observations(Protocol):
    """Where a stored fit reads its observations, range by range: ``keypoints(start, stop)``
    (n, C, K, 3) in the model's keypoint order and the clouds of given frames. Nothing is read
    whole: the initialisation and the store's copy of the keypoints go chunk by chunk.
    """

    n_frames: int
    n_cameras: int

    def keypoints(self, start: int, stop: int) -> np.ndarray: ...

    def clouds(self, positions: Sequence[int]) -> list[np.ndarray]: ...

    def fingerprint(self) -> str: ...


class ArrayObservations:
    """Observations held in memory: keypoints (T, C, K, 3) and T clouds (P, 3) (or None)."""

    def __init__(self, keypoints: np.ndarray, points: Optional[Sequence[np.ndarray]] = None) -> None:
        self._keypoints = np.ascontiguousarray(keypoints, dtype=np.float64)
        if self._keypoints.ndim != 4:
            raise ShapeError(f"keypoints must be (T, C, K, 3); got shape {self._keypoints.shape}")
        self.n_frames = int(self._keypoints.shape[0])
        self.n_cameras = int(self._keypoints.shape[1])
        if points is not None and len(points) != self.n_frames:
            raise ShapeError(f"points holds {len(points)} clouds but keypoints has {self.n_frames} frames")
        self._points = None if points is None else [np.ascontiguousarray(p, dtype=np.float64).reshape(-1, 3) for p in points]

    def keypoints(self, start: int, stop: int) -> np.ndarray:
        return self._keypoints[start:stop]

    def clouds(self, positions: Sequence[int]) -> list[np.ndarray]:
        if self._points is None:
            return [np.zeros((0, 3)) for _ in positions]
        return [self._points[int(t)] for t in positions]

    def fingerprint(self) -> str:
        h = hashlib.sha256(self._keypoints.tobytes())
        for p in self._points or []:
            h.update(len(p).to_bytes(8, "little") + p.tobytes())
        return h.hexdigest()


#: Frames per call of the initialisation (and per write of the store's keypoint copy): memory
#: depends on this, not on the session's length.
INIT_CHUNK_FRAMES = 4096


#: Called as ``progress(stage, done, total, **info)``: stage "shape" (0 or 1 of 1) or "pose"
#: (frames; ``info``: batches_done, batches, running, failed).
FitProgress = Callable[[str, int, int], None]


def _layout(model: "BodyModel", n_frames: int, options: "FitOptions") -> StoreLayout:
    from armo.fitting import FRAME_TERMS

    return StoreLayout(
        n_frames=n_frames,
        n_joints=model.n_joints,
        n_keypoints=model.n_keypoints,
        batches=tuple(tuple(b) for b in _native.pose_batches(n_frames, options.batch_size, options.batch_overlap)),
        n_shape_frames=len(_native.shape_frame_subset(n_frames, options.shape_frames, options.seed)),
        shape_phases=2 * (max(1, options.shape_rounds) + len(options.shape_robust_scales_px)),
        max_shape_iterations=max(1, *options.shape_iterations),
        max_pose_iterations=max(1, *options.pose_iterations),
        frame_terms=FRAME_TERMS,
    )


def model_bytes(model: "BodyModel") -> bytes:
    """The model as the bytes of a .glb file."""
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "model.glb"
        model.save(path)
        return path.read_bytes()


def _fit_options_json(options: "FitOptions") -> str:
    # n_threads does not change the numbers (the fit is deterministic), so it is not an input.
    values = asdict(options)
    values.pop("n_threads")
    return json.dumps(values, sort_keys=True)


def fit_to_store(
    model: "BodyModel",
    cameras: "CameraGroup",
    observations: Observations,
    path: "os.PathLike[str] | str",
    *,
    options: "FitOptions",
    frame_indices: Optional[np.ndarray] = None,
    fps: Optional[float] = None,
    inputs: Optional[Mapping[str, str]] = None,
    metadata: Optional[Mapping[str, str]] = None,
    overwrite: bool = False,
    store_keypoints_2d: bool = True,
    progress: Optional[FitProgress] = None,
    max_workers: Optional[int] = None,
    client: Optional[Any] = None,
    retries: int = 2,
) -> "Results":
    """Fits ``model`` to ``observations`` and writes the results store at ``path`` as it goes.

    An existing store at ``path`` is resumed when it was written by the same inputs (model,
    cameras, observations, options, frames; ``inputs`` adds the session's own, e.g. file
    hashes), and refused otherwise; ``overwrite=True`` starts afresh. Ctrl-C (or an exception
    in ``progress``) stops every running batch at its next iteration; what was committed stays.

    ``client`` (a ``distributed.Client``) runs the pose batches on a Dask cluster instead of
    worker threads here (docs/cluster.md); a batch whose task fails is retried ``retries``
    times (a worker that dies counts against the scheduler's ``allowed-failures``), then the
    run stops naming the batch. The result is bit-identical to a local run.

    Returns:
        the store read back (:func:`armo.load_results`).

    Raises:
        ResultsStoreError: the store cannot be written, or was written by other inputs.
        KeyboardInterrupt: the fit was interrupted (the store holds every finished batch).
    """
    from armo import __version__
    from armo.fitting import FRAME_TERMS
    from armo.results.reader import load_results

    path = Path(path)
    options = options.for_model(model)
    n_frames = observations.n_frames
    first = observations.keypoints(0, min(1, n_frames))
    if first.ndim != 4 or first.shape[1:] != (len(cameras), model.n_keypoints, 3):
        raise ShapeError(
            f"keypoints must be (T, C={len(cameras)}, K={model.n_keypoints}, 3) in the model's keypoint order; "
            f"got ({n_frames}, {', '.join(map(str, first.shape[1:]))})"
        )
    frame_indices = np.arange(n_frames, dtype=np.int64) if frame_indices is None else np.asarray(frame_indices, dtype=np.int64)
    if frame_indices.shape != (n_frames,):
        raise ShapeError(f"frame_indices has shape {frame_indices.shape}, expected ({n_frames},)")
    glb = model_bytes(model)
    calibration = json.dumps(cameras.to_dict(), sort_keys=True)
    options_json = _fit_options_json(options)
    fingerprinted = {
        "software_version": __version__,
        "model_sha256": hashlib.sha256(glb).hexdigest(),
        "calibration": calibration,
        "observations_sha256": observations.fingerprint(),
        "options": options_json,
        "frame_indices_sha256": hashlib.sha256(frame_indices.tobytes()).hexdigest(),
        **(inputs or {}),
    }
    layout = _layout(model, n_frames, options)
    if path.exists() and overwrite:
        path.unlink()
    if path.exists():
        store = ResultsStore.open_for_resume(path, fingerprinted)
    else:
        attributes = {
            "software_version": __version__,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "fps": float("nan") if fps is None else float(fps),
            "metadata": json.dumps(dict(metadata or {}), sort_keys=True),
        }
        blobs = {"model/glb": glb, "calibration/json": calibration.encode(), "options/json": options_json.encode()}
        store = ResultsStore.create(
            path, layout, inputs=fingerprinted, attributes=attributes, blobs=blobs, frame_indices=frame_indices,
            keypoints_2d=observations if store_keypoints_2d else None,
        )
    try:
        _run(model, cameras, observations, store, layout, options, progress, max_workers, FRAME_TERMS, client, retries)
    finally:
        store.close()
    results = load_results(path)
    _warn_about(results, layout)
    return results


#: Frames whose rotations are checked against their bounds after a stored fit (evenly spaced).
WARNING_SAMPLE_FRAMES = 20_000


def _warn_about(results: "Results", layout: StoreLayout) -> None:
    """The convergence warnings of :func:`armo.fit` (armo.convergence), rotations checked on at
    most :data:`WARNING_SAMPLE_FRAMES` frames so that memory does not grow with the session."""
    from armo.convergence import warn_about_fit

    sample = np.unique(np.linspace(0, results.n_frames - 1, min(results.n_frames, WARNING_SAMPLE_FRAMES)).astype(np.int64))
    warn_about_fit(results.model, results.history, results.options, bone_scales=results.bone_scales,
                   rotvecs=results.rotvecs(sample), batches=layout.batches, shape_frames=results.shape_frames,
                   frame_indices=results.frame_indices, rotvec_positions=sample, stacklevel=4)


def _call_cancellable(token: Any, work: Callable[[], Any]) -> Any:
    """Runs ``work`` on a worker thread so that Ctrl-C reaches this (the main) thread."""
    with futures.ThreadPoolExecutor(max_workers=1) as pool:
        future = pool.submit(work)
        try:
            while True:
                try:
                    return future.result(timeout=0.2)
                except futures.TimeoutError:
                    continue
        except KeyboardInterrupt:
            token.cancel()
            futures.wait([future])
            raise


def _run(
    model: "BodyModel",
    cameras: "CameraGroup",
    observations: Observations,
    store: ResultsStore,
    layout: StoreLayout,
    options: "FitOptions",
    progress: Optional[FitProgress],
    max_workers: Optional[int],
    frame_terms: Sequence[str],
    client: Optional[Any],
    retries: int,
) -> None:
    report = progress or (lambda stage, done, total, **info: None)
    native_options = options._native()
    camera_arrays = cameras._arrays()
    token = _native.CancelToken()
    n_frames = layout.n_frames

    # Initialisation (chunk by chunk) and shape stage.
    if not store.shape_done:
        report("shape", 0, 1)
        clock = time.perf_counter()
        initial = _call_cancellable(token, lambda: _initialise(model, camera_arrays, observations, native_options, token))
        init_seconds = time.perf_counter() - clock
        shape_frames = _native.shape_frame_subset(n_frames, options.shape_frames, options.seed)
        shape_keypoints = np.concatenate([observations.keypoints(t, t + 1) for t in shape_frames])
        shape_clouds = observations.clouds(shape_frames)
        stage = _call_cancellable(
            token,
            lambda: _native.fit_shape(model._native, camera_arrays, initial, shape_keypoints, shape_clouds, native_options, token),
        )
        stage["seconds"][0] = init_seconds
        store.write_shape(stage, stage["history"])
    report("shape", 1, 1)
    shape = store.read_shape()
    if shape["keypoint_offsets"] is not None:
        model = model.with_keypoint_offsets(shape["keypoint_offsets"])  # the pose stage fits the placed keypoints

    batches = [tuple(int(x) for x in b) for b in layout.batches]
    committed = store.committed_batches()
    done = store.frames_done()
    # Which batches each batch's core depends on (their extended ranges overlap the core).
    needs = [[d for d, (_, _, s, e) in enumerate(batches) if s < ce and e > cs] for cs, ce, _, _ in batches]

    from armo.results.batch_runners import DaskRunner, LocalRunner

    runner = DaskRunner(client, retries) if client is not None else LocalRunner(
        max_workers or options.n_threads or os.cpu_count() or 1, token
    )
    weights = options._weights()
    temporal_done = store.temporal_done()
    # Futures in flight → ("batch", b) or ("frames", core).
    in_flight: dict[Any, tuple[str, int]] = {}
    finalising: set[int] = set()

    def submit_final_frames(core: int) -> None:
        # The final values of a core: joined here (cheap), posed and evaluated where the
        # batches run, so that the writing process is never the bottleneck.
        cs, ce, _, _ = batches[core]
        fitted = [store.read_batch(d) if d in needs[core] else None for d in range(len(batches))]
        rotvecs, translations = _native.join_frames(batches, fitted, cs, ce, shape["bone_scales"], shape["scale"])
        args = (model, camera_arrays, observations.keypoints(cs, ce), observations.clouds(range(cs, ce)), rotvecs, translations,
                shape["bone_scales"], shape["scale"], weights)
        in_flight[runner.submit_final_frames(core, args)] = ("frames", core)
        finalising.add(core)

    def finalise_ready() -> None:
        for core, (cs, ce, _, _) in enumerate(batches):
            if core not in finalising and not done[cs:ce].all() and all(committed[d] for d in needs[core]):
                submit_final_frames(core)

    def commit_temporal() -> None:
        # Transitions between two final frames that no core's task covered (cores' boundaries).
        for t in np.flatnonzero(done[:-1] & done[1:] & ~temporal_done):
            rot, trans = store.read_frames(int(t), int(t) + 2)
            store.write_temporal(int(t), _temporal(model, camera_arrays, observations.keypoints(int(t), int(t) + 2), rot, trans, shape, weights))
            temporal_done[t] = True

    def batch_args(b: int) -> tuple:
        _, _, s, e = batches[b]
        warm = _native.pose_warm_start(
            shape["bone_scales"], shape["scale"], shape["mean_pose"],
            shape["initial_root_rotvecs"][s:e], shape["initial_translations"][s:e],
        )
        return (model, camera_arrays, observations.keypoints(s, e), observations.clouds(range(s, e)), warm, native_options, b, s)

    queue = [b for b in range(len(batches)) if not committed[b]]
    try:
        finalise_ready()  # a run stopped between a batch's commit and its frames'
        commit_temporal()
        report("pose", int(done.sum()), n_frames)
        while queue or in_flight:
            while queue and len(in_flight) < runner.capacity:
                b = queue.pop(0)
                in_flight[runner.submit(b, batch_args(b))] = ("batch", b)
            finished, _ = runner.wait(set(in_flight), timeout=0.2)
            for future in sorted(finished, key=lambda f: in_flight[f]):
                kind, index = in_flight.pop(future)
                if kind == "batch":
                    b, out, seconds = runner.result(future, index)
                    params = out["params"]
                    store.write_batch(b, params["rotvecs"], params["translations"], out["history"], seconds)
                    committed[b] = True
                else:
                    cs, ce, _, _ = batches[index]
                    final = runner.result(future, index)
                    store.write_frames(cs, final["rotvecs"], final["translations"], final["joints"], final["keypoints"],
                                       {name: final["losses"][:, i] for i, name in enumerate(frame_terms)}, final["temporal"])
                    done[cs:ce] = True
                    temporal_done[cs : ce - 1] = True
                    finalising.discard(index)
                    commit_temporal()
            finalise_ready()
            report("pose", int(done.sum()), n_frames, batches_done=int(committed.sum()), batches=len(batches),
                   **runner.status(set(in_flight)))
    except BaseException:
        runner.cancel(set(in_flight))
        raise
    finally:
        runner.close()


def _initialise(model: "BodyModel", camera_arrays: tuple, observations: Observations, native_options: Mapping[str, Any],
                token: Any) -> dict[str, Any]:
    """The initialisation, :data:`INIT_CHUNK_FRAMES` at a time: each frame's root (a function
    of that frame alone), then σ and the roots of unaligned frames from all frames' roots."""
    pieces = []
    for start in range(0, observations.n_frames, INIT_CHUNK_FRAMES):
        if token.cancelled:
            raise KeyboardInterrupt
        chunk = observations.keypoints(start, min(start + INIT_CHUNK_FRAMES, observations.n_frames))
        pieces.append(_native.initial_frame_roots(model._native, camera_arrays, np.ascontiguousarray(chunk), native_options))
    joined = {key: np.concatenate([p[key] for p in pieces]) for key in ("root_rotvecs", "scales", "translations")}
    return _native.initial_roots(joined["root_rotvecs"], joined["scales"], joined["translations"])


def _temporal(model: "BodyModel", camera_arrays: tuple, keypoints: np.ndarray, rotvecs: np.ndarray, translations: np.ndarray,
              shape: Mapping[str, Any], weights: Mapping[str, float]) -> float:
    """The unweighted temporal term of one transition, by the core's own code."""
    objective = _native.Objective(model._native, camera_arrays, np.ascontiguousarray(keypoints), [np.zeros((0, 3))] * 2, dict(weights))
    return float(objective.value_and_grad(shape["bone_scales"], rotvecs, translations, shape["scale"])[3][0])



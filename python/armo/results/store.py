"""The results store: one HDF5 file per session, written batch by batch, safe to interrupt.

The layout is in docs/results-store.md. How it stays whole when the process dies at any moment
(Ctrl-C, SIGTERM, SIGKILL, a full disk):

1. Every dataset, with its final size, is created when the file is created (contiguous, space
   allocated at once, NaN-filled) and the file is flushed. After that only raw values are
   written in place: no HDF5 metadata (object headers, B-trees, free space, attributes) ever
   changes again, so a write cut short can tear only the values being written, never the file.
2. A unit of work — the shape stage, a pose batch, the final values of a run of frames — is
   written, flushed and fsynced, and only then is its flag (``shape/done``,
   ``pose/committed[b]``, ``frames/done[t]``) set, flushed and fsynced. A unit whose flag is not
   set is redone on resume; one whose flag is set is never redone.
3. Every unit is a pure function of the stored inputs (the shape stage's outcome, stored to the
   bit), so a resumed run writes the same bits as an uninterrupted one.

A store records a fingerprint of everything its numbers depend on (model, calibration,
keypoints, clouds, options, frame range); resuming with other inputs is refused with a message
naming what differs.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Optional, Protocol, Sequence

import numpy as np

from armo.errors import ArmoError
# Stored loss histories have the columns of the native ones: L, the unweighted term means, the
# projected gradient norm, LM's verdict (descent left, stalled frames), named in the file's
# ``history_columns`` attribute, which readers go by (stores written before ``gradient_norm``
# have 7 columns, before the verdict 8).
from armo.fitting import HISTORY_COLUMNS

if TYPE_CHECKING:
    import h5py

__all__ = ["ResultsStore", "ResultsStoreError", "StoreLayout", "FORMAT_VERSION"]

#: Version of the layout written here; readers refuse newer ones. A column added to a named list
#: (``history_columns``: ``gradient_norm``) keeps it: readers go by the names, older ones by position.
FORMAT_VERSION = 1

#: Frames of the input keypoints copied into a new store at a time.
_COPY_CHUNK_FRAMES = 4096


class KeypointRanges(Protocol):
    """(T, C, K, 3) keypoints read range by range (e.g. :class:`armo.results.Observations`)."""

    n_frames: int
    n_cameras: int

    def keypoints(self, start: int, stop: int) -> np.ndarray: ...


class ResultsStoreError(ArmoError):
    """A results store that cannot be written, read or resumed (the message says why)."""


@dataclass(frozen=True)
class StoreLayout:
    """The sizes every dataset of a store is created with.

    Attributes:
        n_frames: T. n_joints: J. n_keypoints: K.
        batches: (B, 4) pose batches (core_start, core_end, extended_start, extended_end).
        n_shape_frames: frames of the shape stage. shape_phases: rounds × 2.
        max_shape_iterations, max_pose_iterations: longest phase of each stage.
        frame_terms: names of the per-frame loss terms.
    """

    n_frames: int
    n_joints: int
    n_keypoints: int
    batches: tuple[tuple[int, int, int, int], ...]
    n_shape_frames: int
    shape_phases: int
    max_shape_iterations: int
    max_pose_iterations: int
    frame_terms: tuple[str, ...]

    @property
    def longest_batch(self) -> int:
        """Frames in the longest extended batch."""
        return max((e - s for _, _, s, e in self.batches), default=0)


def _early_dcpl() -> Any:
    """Dataset creation properties: space allocated and filled when the dataset is created."""
    from h5py import h5d, h5p

    dcpl = h5p.create(h5p.DATASET_CREATE)
    dcpl.set_alloc_time(h5d.ALLOC_TIME_EARLY)
    return dcpl


def fingerprint(parts: Mapping[str, str]) -> str:
    """SHA-256 over the named parts (their names and values, in sorted order)."""
    h = hashlib.sha256()
    for key in sorted(parts):
        h.update(key.encode() + b"\0" + parts[key].encode() + b"\0")
    return h.hexdigest()


class ResultsStore:
    """An open results store (see the module docs). Create with :meth:`create` or reopen with
    :meth:`open_for_resume`; one process writes it."""

    def __init__(self, path: Path, file: "h5py.File") -> None:
        self.path = path
        self.file = file

    # ------------------------------------------------------------------ creation and resuming
    @classmethod
    def create(
        cls,
        path: Path,
        layout: StoreLayout,
        *,
        inputs: Mapping[str, str],
        attributes: Mapping[str, Any],
        blobs: Mapping[str, bytes],
        frame_indices: np.ndarray,
        keypoints_2d: Optional["KeypointRanges"],
    ) -> "ResultsStore":
        """Creates every dataset of ``layout`` at its final size and flushes the file.

        ``inputs``: what the numbers depend on (name → description or hash), fingerprinted;
        ``attributes``: root attributes (version, fps, ...); ``blobs``: byte strings stored as
        uint8 datasets (the model's glb, the calibration and options as JSON);
        ``keypoints_2d``: the (T, C, K, 3) inputs, copied range by range for reports and
        exports (anything with ``n_frames``, ``n_cameras`` and ``keypoints(start, stop)``), or None.
        """
        import h5py

        path = Path(path)
        tmp = path.with_name(path.name + ".creating")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            _check_room(path, _estimated_bytes(layout, blobs, keypoints_2d))
            with h5py.File(tmp, "w") as f:
                cls._write_layout(f, layout, inputs, attributes, blobs, frame_indices, keypoints_2d)
            _fsync(tmp)
            os.replace(tmp, path)
        except OSError as error:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass  # the folder itself is the problem; nothing was written
            raise ResultsStoreError(f"cannot create the results store {path}: {error}") from error
        return cls(path, h5py.File(path, "r+"))

    @staticmethod
    def _write_layout(
        f: "h5py.File",
        layout: StoreLayout,
        inputs: Mapping[str, str],
        attributes: Mapping[str, Any],
        blobs: Mapping[str, bytes],
        frame_indices: np.ndarray,
        keypoints_2d: Optional["KeypointRanges"],
    ) -> None:
        t, j, k = layout.n_frames, layout.n_joints, layout.n_keypoints
        n_batches = len(layout.batches)

        def empty(name: str, shape: tuple[int, ...], dtype: Any = np.float64, fill: Any = np.nan) -> None:
            f.create_dataset(name, shape=shape, dtype=dtype, fillvalue=fill, dcpl=_early_dcpl())

        f.attrs["armo_results_version"] = FORMAT_VERSION
        for key, value in attributes.items():
            f.attrs[key] = value
        f.attrs["fingerprint"] = fingerprint(inputs)
        f.create_dataset("inputs/description", data=np.frombuffer(json.dumps(dict(inputs), indent=1).encode(), np.uint8))
        for name, data in blobs.items():
            f.create_dataset(name, data=np.frombuffer(data, dtype=np.uint8))
        f.create_dataset("frames/frame_indices", data=np.asarray(frame_indices, dtype=np.int64))
        if keypoints_2d is not None:
            c = keypoints_2d.n_cameras
            copy = f.create_dataset("inputs/keypoints_2d", shape=(t, c, k, 3), dtype=np.float32,
                                    chunks=(max(1, min(t, 256)), c, k, 3))
            for start in range(0, t, _COPY_CHUNK_FRAMES):
                stop = min(start + _COPY_CHUNK_FRAMES, t)
                copy[start:stop] = np.asarray(keypoints_2d.keypoints(start, stop), dtype=np.float32)
        # The shape stage.
        empty("shape/done", (), np.uint8, 0)
        empty("shape/bone_scales", (j,))
        empty("shape/scale", ())
        empty("shape/frames", (layout.n_shape_frames,), np.int64, -1)
        empty("shape/rotvecs", (layout.n_shape_frames, j, 3))
        empty("shape/translations", (layout.n_shape_frames, 3))
        empty("shape/mean_pose", (j, 3))
        # Where the shape stage placed the keypoints (FitOptions.place_keypoints); zeros if not.
        empty("shape/keypoint_offsets", (k, 3), np.float64, 0.0)
        empty("shape/initial_root_rotvecs", (t, 3))
        empty("shape/initial_translations", (t, 3))
        empty("shape/initial_scale", ())
        empty("shape/history", (layout.shape_phases, layout.max_shape_iterations, len(HISTORY_COLUMNS)))
        empty("shape/history_lengths", (layout.shape_phases,), np.int64, 0)
        # 1 where LM stalled in a frame (LossHistory.stalled_positions), per phase.
        empty("shape/history_stalled", (layout.shape_phases, max(layout.n_shape_frames, 1)), np.uint8, 0)
        empty("shape/seconds", (2,))
        # The pose batches, as fitted (their overlaps included).
        f.create_dataset("pose/batches", data=np.asarray(layout.batches, dtype=np.int64).reshape(n_batches, 4))
        empty("pose/committed", (n_batches,), np.uint8, 0)
        empty("pose/rotvecs", (n_batches, layout.longest_batch, j, 3))
        empty("pose/translations", (n_batches, layout.longest_batch, 3))
        empty("pose/history", (n_batches, 2, layout.max_pose_iterations, len(HISTORY_COLUMNS)))
        empty("pose/history_lengths", (n_batches, 2), np.int64, 0)
        empty("pose/history_stalled", (n_batches, 2, max(layout.longest_batch, 1)), np.uint8, 0)
        empty("pose/seconds", (n_batches,))
        # The final values per frame.
        empty("frames/done", (t,), np.uint8, 0)
        empty("frames/rotvecs", (t, j, 3))
        empty("frames/translations", (t, 3))
        empty("frames/joints", (t, j, 3))
        empty("frames/keypoints", (t, k, 3))
        for term in layout.frame_terms:
            empty(f"frames/losses/{term}", (t,))
        empty("frames/temporal", (max(t - 1, 0),))
        empty("frames/temporal_done", (max(t - 1, 0),), np.uint8, 0)
        f.attrs["frame_terms"] = json.dumps(list(layout.frame_terms))
        f.attrs["history_columns"] = json.dumps(list(HISTORY_COLUMNS))

    @classmethod
    def open_for_resume(cls, path: Path, inputs: Mapping[str, str]) -> "ResultsStore":
        """Reopens a store written by the same inputs; refuses one written by others."""
        import h5py

        try:
            f = h5py.File(path, "r+")
        except OSError as error:
            raise ResultsStoreError(
                f"cannot open the results store {path} to resume it ({error}); move it away to start afresh"
            ) from error
        try:
            version = int(f.attrs.get("armo_results_version", -1))
            if version != FORMAT_VERSION:
                raise ResultsStoreError(f"{path} is not an armo results store of version {FORMAT_VERSION} (found {version})")
            if f.attrs["fingerprint"] != fingerprint(inputs):
                stored = json.loads(bytes(f["inputs/description"][()]).decode())
                changed = sorted(k for k in set(stored) | set(inputs) if stored.get(k) != inputs.get(k))
                details = "; ".join(f"{k}: stored {_short(stored.get(k))}, now {_short(inputs.get(k))}" for k in changed)
                raise ResultsStoreError(
                    f"{path} was written by other inputs or options, so it cannot be resumed: {details}. "
                    "Give another output path, or pass --overwrite to start afresh."
                )
        except BaseException:
            f.close()
            raise
        return cls(Path(path), f)

    # ------------------------------------------------------------------ committing
    def _sync(self) -> None:
        self.file.flush()
        _fsync(self.path)

    def _commit(self, flag: str, index: Any = ()) -> None:
        """Makes what was written durable, then sets its flag durably."""
        self._sync()
        self.file[flag][index] = 1
        self._sync()

    @property
    def shape_done(self) -> bool:
        return bool(self.file["shape/done"][()])

    def write_shape(self, stage: Mapping[str, Any], history: Sequence[Mapping[str, Any]]) -> None:
        """Commits the shape stage: ``stage`` as returned by ``_native.fit_shape``."""
        f = self.file
        shape = stage["shape"]
        n = len(stage["shape_frames"])
        f["shape/bone_scales"][...] = shape["bone_scales"]
        f["shape/scale"][()] = shape["scale"]
        f["shape/frames"][:n] = stage["shape_frames"]
        f["shape/rotvecs"][:n] = shape["rotvecs"]
        f["shape/translations"][:n] = shape["translations"]
        f["shape/mean_pose"][...] = stage["mean_pose"]
        if len(stage["keypoint_offsets"]):
            f["shape/keypoint_offsets"][...] = stage["keypoint_offsets"]
        f["shape/initial_root_rotvecs"][...] = stage["initial"]["root_rotvecs"]
        f["shape/initial_translations"][...] = stage["initial"]["translations"]
        f["shape/initial_scale"][()] = stage["initial"]["scale"]
        f["shape/seconds"][...] = stage["seconds"]
        _write_history(f["shape/history"], f["shape/history_lengths"], history, lambda h, i: i, f.get("shape/history_stalled"))
        self._commit("shape/done")

    def read_shape(self) -> dict[str, Any]:
        """What the pose batches need from the shape stage, to the bit."""
        f = self.file
        n = int((f["shape/frames"][:] >= 0).sum())
        return {
            "bone_scales": f["shape/bone_scales"][:],
            "scale": float(f["shape/scale"][()]),
            "mean_pose": f["shape/mean_pose"][:],
            "initial_root_rotvecs": f["shape/initial_root_rotvecs"][:],
            "initial_translations": f["shape/initial_translations"][:],
            "shape_frames": f["shape/frames"][:n],
            "keypoint_offsets": read_keypoint_offsets(f),
        }

    def committed_batches(self) -> np.ndarray:
        """(B,) bool: pose batches already committed."""
        return self.file["pose/committed"][:].astype(bool)

    def write_batch(self, b: int, rotvecs: np.ndarray, translations: np.ndarray, history: Sequence[Mapping[str, Any]], seconds: float) -> None:
        """Commits pose batch ``b``: its solution over its extended range and its histories."""
        f = self.file
        n = rotvecs.shape[0]
        f["pose/rotvecs"][b, :n] = rotvecs
        f["pose/translations"][b, :n] = translations
        f["pose/seconds"][b] = seconds
        _write_history(f["pose/history"], f["pose/history_lengths"], history, lambda h, i: (b, int(h["phase"]) - 1),
                       f.get("pose/history_stalled"))
        self._commit("pose/committed", b)

    def read_batch(self, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Batch ``b``'s committed solution (rotvecs (T', J, 3), translations (T', 3))."""
        _, _, s, e = (int(x) for x in self.file["pose/batches"][b])
        return self.file["pose/rotvecs"][b, : e - s], self.file["pose/translations"][b, : e - s]

    def frames_done(self) -> np.ndarray:
        """(T,) bool: frames whose final values are committed."""
        return self.file["frames/done"][:].astype(bool)

    def read_frames(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """Final rotvecs and translations of frames ``start:stop``."""
        return self.file["frames/rotvecs"][start:stop], self.file["frames/translations"][start:stop]

    def write_frames(
        self,
        start: int,
        rotvecs: np.ndarray,
        translations: np.ndarray,
        joints: np.ndarray,
        keypoints: np.ndarray,
        losses: Mapping[str, np.ndarray],
        temporal: np.ndarray,
    ) -> None:
        """Commits the final values of frames ``start:stop`` (``stop = start + len(rotvecs)``)
        and the temporal terms of the transitions between them."""
        f = self.file
        stop = start + rotvecs.shape[0]
        f["frames/rotvecs"][start:stop] = rotvecs
        f["frames/translations"][start:stop] = translations
        f["frames/joints"][start:stop] = joints
        f["frames/keypoints"][start:stop] = keypoints
        for name, values in losses.items():
            f[f"frames/losses/{name}"][start:stop] = values
        if len(temporal):
            f["frames/temporal"][start : stop - 1] = temporal
        self._sync()
        f["frames/done"][start:stop] = 1
        if stop - 1 > start:
            f["frames/temporal_done"][start : stop - 1] = 1
        self._sync()

    def temporal_done(self) -> np.ndarray:
        """(T−1,) bool: transitions whose temporal term is committed."""
        return self.file["frames/temporal_done"][:].astype(bool)

    def write_temporal(self, t: int, value: float) -> None:
        """Commits the temporal term of the transition ``t → t+1``."""
        self.file["frames/temporal"][t] = value
        self._commit("frames/temporal_done", t)

    def close(self) -> None:
        """Flushes and closes the file."""
        if self.file.id.valid:
            self.file.close()


def _estimated_bytes(layout: StoreLayout, blobs: Mapping[str, bytes], keypoints_2d: Optional["KeypointRanges"]) -> int:
    """Bytes of a store of ``layout``: its values plus room for HDF5's own structures."""
    t, j, k, b = layout.n_frames, layout.n_joints, layout.n_keypoints, len(layout.batches)
    floats = (
        t * (6 + 3 * j + 3 * j + 3 + 3 * k + len(layout.frame_terms) + 1)  # shape initial, frames
        + b * layout.longest_batch * (3 * j + 3)  # pose batches
        + (b * 2 * layout.max_pose_iterations + layout.shape_phases * layout.max_shape_iterations) * len(HISTORY_COLUMNS)
        + layout.n_shape_frames * (3 * j + 3)
    )
    extra = sum(len(v) for v in blobs.values()) + (0 if keypoints_2d is None else keypoints_2d.n_frames * keypoints_2d.n_cameras * layout.n_keypoints * 12)
    return 8 * floats + 9 * t + extra + (1 << 20)


def _check_room(path: Path, needed: int) -> None:
    """Refuses, before writing anything, a store the disk (or the process's file-size limit)
    cannot hold: its space is taken at creation, so a run never runs out of it midway."""
    import resource
    import shutil

    free = shutil.disk_usage(path.parent).free
    limit, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    if needed > free:
        raise ResultsStoreError(
            f"cannot create the results store {path}: it needs about {needed / 1e6:.1f} MB and the disk has {free / 1e6:.1f} MB free"
        )
    if limit != resource.RLIM_INFINITY and needed > limit:
        raise ResultsStoreError(
            f"cannot create the results store {path}: it needs about {needed / 1e6:.1f} MB and files are limited to "
            f"{limit / 1e6:.1f} MB (ulimit -f)"
        )


def _write_history(dataset: Any, lengths: Any, history: Sequence[Mapping[str, Any]], slot: Any, stalled: Any = None) -> None:
    """Writes each phase's history into its ``slot`` of ``dataset`` (and its length), and the
    positions of its stalled frames as 1s into ``stalled`` (absent from older stores)."""
    # A store made by an older armo (resumed now) has fewer columns: write those it names.
    attrs = dataset.file.attrs
    stored = json.loads(attrs["history_columns"]) if "history_columns" in attrs else HISTORY_COLUMNS[: dataset.shape[-1]]
    kept = [HISTORY_COLUMNS.index(name) for name in stored if name in HISTORY_COLUMNS]
    for i, h in enumerate(history):
        values = np.asarray(h["values"])
        if kept != list(range(values.shape[1])):
            values = values[:, kept]
        where = slot(h, i)
        n = min(values.shape[0], dataset.shape[-2])
        dataset[where + (slice(0, n),) if isinstance(where, tuple) else (where, slice(0, n))] = values[:n]
        lengths[where] = n
        positions = np.asarray(h.get("stalled_positions", ()), dtype=np.int64)
        if stalled is not None and positions.size:
            mask = np.zeros(stalled.shape[-1], dtype=np.uint8)
            mask[positions[positions < mask.size]] = 1
            stalled[where] = mask


def _fsync(path: Path) -> None:
    """Asks the OS to put the file's written bytes on the disk (power-loss safety)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _short(value: Optional[str]) -> str:
    if value is None:
        return "(none)"
    return value if len(value) <= 80 else value[:77] + "..."


def read_keypoint_offsets(f: "h5py.File") -> Optional[np.ndarray]:
    """(K, 3) metres: where the shape stage placed the keypoints, or None where it did not
    (or in a store from before placement existed)."""
    if "shape/keypoint_offsets" not in f or not int(f["shape/done"][()]):
        return None
    offsets = f["shape/keypoint_offsets"][...]
    return offsets if offsets.any() else None

"""Cloud files: one cleaned point cloud per frame of a session, in one HDF5 file.

The format (version 1, described in ``docs/cloud-file.md``) is ragged:

- ``points`` (P_total, 3) float64, metres, world (calibration) frame: every frame's points, one
  frame after the other;
- ``offsets`` (T + 1,) int64: frame ``t``'s points are ``points[offsets[t]:offsets[t + 1]]``
  (``offsets[0] = 0``, non-decreasing, ``offsets[T] = P_total``; an empty cloud is two equal
  offsets);
- ``frame_indices`` (T,) int64, strictly increasing, ≥ 0: the session's frame number of each
  cloud (the keypoints' frame number of the same capture);
- root attributes ``armo_clouds_version = 1``, ``frame_of_reference = "world (calibration)
  frame, metres"`` and, optionally, ``source`` (free text: what the clouds were made from).

:class:`CloudWriter` (and :func:`write_clouds` over it) appends frames as they come, so a
session's clouds never need to be in memory at once, and writes to ``<path>.tmp`` until it
closes, when ``os.replace`` gives the file its name: a file under the final name is complete.
:class:`CloudFile` reads frame ranges without reading the rest of ``points``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable, Iterator, Optional, Sequence, Union

import numpy as np

from armo.errors import CloudFileError, CloudFileNotFoundError

__all__ = ["FORMAT_VERSION", "FRAME_OF_REFERENCE", "CloudWriter", "CloudFile", "write_clouds"]

PathLike = Union[str, "os.PathLike[str]"]

#: ``armo_clouds_version`` of the files this module writes (and the newest it reads).
FORMAT_VERSION = 1
#: ``frame_of_reference`` attribute: every point is in the calibration's world frame, metres.
FRAME_OF_REFERENCE = "world (calibration) frame, metres"

#: Rows of ``points`` per HDF5 chunk (16,384 × 3 float64 = 384 KiB).
_POINT_CHUNK_ROWS = 16384
#: Points buffered by the writer before they are appended to the file.
_FLUSH_POINTS = 65536
#: Frames per read when a :class:`CloudFile` is iterated.
_ITER_FRAMES = 256


def _h5py() -> Any:
    import h5py

    return h5py


def _temporary_path(path: Path) -> Path:
    return path.with_name(path.name + ".tmp")


def _describe_frames(frames: np.ndarray) -> str:
    if len(frames) == 0:
        return "no frames"
    gaps = int(np.count_nonzero(np.diff(frames) != 1))
    text = f"{len(frames)} frames, {int(frames[0])} to {int(frames[-1])}"
    return text + (f" with {gaps} gaps" if gaps else " without gaps")


def _listed(values: Sequence[int], limit: int = 20) -> str:
    shown = ", ".join(str(int(v)) for v in values[:limit])
    return f"[{shown}{', ...' if len(values) > limit else ''}]"


class CloudWriter:
    """Writes a cloud file frame by frame: ``append`` each frame's cloud, then ``close``.

    Use it as a context manager: leaving the ``with`` block normally finishes the file (written
    as ``<path>.tmp``, then renamed to ``path``); leaving it by an exception deletes the
    temporary file and leaves any existing ``path`` untouched.

    Args:
        path: the file to write (``.h5`` by convention); replaced if it exists.
        source: stored as the ``source`` attribute (what the clouds were made from).

    Raises:
        CloudFileError: the file cannot be created (missing folder, no permission, a folder of
            that name), naming it.
    """

    def __init__(self, path: PathLike, *, source: str = "") -> None:
        self.path = Path(path)
        self._temporary = _temporary_path(self.path)
        if self.path.is_dir():
            raise CloudFileError(f"cannot write the cloud file {str(self.path)!r}: it is a folder")
        if not self.path.parent.is_dir():
            raise CloudFileError(f"cannot write the cloud file {str(self.path)!r}: folder {str(self.path.parent)!r} does not exist")
        h5py = _h5py()
        try:
            self._file = h5py.File(self._temporary, "w")
        except OSError as error:
            raise CloudFileError(f"cannot write the cloud file {str(self.path)!r} (as {str(self._temporary)!r}): {error}") from None
        try:
            self._file.attrs["armo_clouds_version"] = FORMAT_VERSION
            self._file.attrs["frame_of_reference"] = FRAME_OF_REFERENCE
            if source:
                self._file.attrs["source"] = str(source)
            self._points = self._file.create_dataset(
                "points", shape=(0, 3), maxshape=(None, 3), dtype=np.float64, chunks=(_POINT_CHUNK_ROWS, 3)
            )
        except BaseException:
            self._abort()
            raise
        self._offsets: list[int] = [0]
        self._frame_indices: list[int] = []
        self._buffer: list[np.ndarray] = []
        self._buffered = 0
        self._written = 0
        self._open = True

    @property
    def n_frames(self) -> int:
        """Frames appended so far."""
        return len(self._frame_indices)

    @property
    def n_points(self) -> int:
        """Points appended so far."""
        return self._offsets[-1]

    def append(self, frame_index: int, points: np.ndarray) -> None:
        """Adds one frame's cloud.

        Args:
            frame_index: the session's frame number, ≥ 0 and greater than the previous one.
            points: (P, 3) finite float, metres, world frame; P may be 0.

        Raises:
            CloudFileError: a bad shape, a NaN or infinite coordinate, a frame index that is not
                an integer ≥ 0 or does not increase.
        """
        if not self._open:
            raise CloudFileError(f"cloud file {str(self.path)!r}: the writer is closed")
        if isinstance(frame_index, (bool, np.bool_)) or not isinstance(frame_index, (int, np.integer)):
            raise CloudFileError(
                f"cloud file {str(self.path)!r}, cloud {self.n_frames}: frame indices must be integers, "
                f"got {frame_index!r} ({type(frame_index).__name__})"
            )
        frame = int(frame_index)
        where = f"cloud file {str(self.path)!r}, frame {frame} (cloud {self.n_frames})"
        if frame < 0:
            raise CloudFileError(f"{where}: frame indices must be ≥ 0")
        if self._frame_indices and frame <= self._frame_indices[-1]:
            raise CloudFileError(f"{where}: frame indices must increase, and the previous one is {self._frame_indices[-1]}")
        array = np.asarray(points)
        if array.ndim != 2 or array.shape[1] != 3:
            raise CloudFileError(f"{where}: points have shape {array.shape}, expected (P, 3)")
        if array.dtype.kind not in "fiu":
            raise CloudFileError(f"{where}: points must be numbers, got dtype {array.dtype}")
        array = np.array(array, dtype=np.float64, copy=True)
        bad = ~np.isfinite(array).all(axis=1)
        if bad.any():
            rows = np.flatnonzero(bad)
            raise CloudFileError(f"{where}: {len(rows)} points have NaN or infinite coordinates (rows {_listed(rows, 10)})")
        self._frame_indices.append(frame)
        self._offsets.append(self._offsets[-1] + len(array))
        if len(array):
            self._buffer.append(array)
            self._buffered += len(array)
            if self._buffered >= _FLUSH_POINTS:
                self._flush()

    def _flush(self) -> None:
        if not self._buffer:
            return
        block = np.concatenate(self._buffer)
        try:
            self._points.resize(self._written + len(block), axis=0)
            self._points[self._written :] = block
        except OSError as error:
            raise CloudFileError(f"cannot write the cloud file {str(self.path)!r}: {error}") from None
        self._written += len(block)
        self._buffer, self._buffered = [], 0

    def close(self) -> Path:
        """Finishes the file and gives it its name; returns ``path``."""
        if not self._open:
            return self.path
        try:
            self._flush()
            self._file.create_dataset("offsets", data=np.asarray(self._offsets, dtype=np.int64))
            self._file.create_dataset("frame_indices", data=np.asarray(self._frame_indices, dtype=np.int64))
            self._file.close()
            os.replace(self._temporary, self.path)
        except OSError as error:
            self._abort()
            raise CloudFileError(f"cannot write the cloud file {str(self.path)!r}: {error}") from None
        except BaseException:
            self._abort()
            raise
        self._open = False
        return self.path

    def abort(self) -> None:
        """Deletes the temporary file; ``path`` is left as it was."""
        if self._open:
            self._abort()

    def _abort(self) -> None:
        self._open = False
        try:
            self._file.close()
        except Exception:
            pass
        try:
            self._temporary.unlink()
        except OSError:
            pass

    def __enter__(self) -> "CloudWriter":
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_clouds(
    path: PathLike, clouds: Iterable[np.ndarray], frame_indices: Iterable[int], *, source: str = ""
) -> Path:
    """Writes one cloud per frame; ``clouds`` may be a generator (frames are appended as it yields).

    Args:
        path: the file to write (``.h5``); written as ``<path>.tmp`` and renamed when complete.
        clouds: (P_t, 3) finite float arrays, metres, world frame; P_t may be 0.
        frame_indices: T integers ≥ 0, strictly increasing: each cloud's frame number.
        source: free text stored as the ``source`` attribute.

    Returns:
        ``path``.

    Raises:
        CloudFileError: a bad cloud or frame index, as many clouds as frame indices not given,
            or a file that cannot be written; nothing is left under ``path`` then.
    """
    indices = np.asarray(list(frame_indices) if not isinstance(frame_indices, np.ndarray) else frame_indices)
    if indices.ndim != 1:
        raise CloudFileError(f"cloud file {str(path)!r}: frame_indices has shape {indices.shape}, expected (T,)")
    if len(indices) and indices.dtype.kind not in "iu":
        raise CloudFileError(f"cloud file {str(path)!r}: frame_indices must be integers, got dtype {indices.dtype}")
    with CloudWriter(path, source=source) as writer:
        n = 0
        for cloud in clouds:
            if n == len(indices):
                raise CloudFileError(f"cloud file {str(path)!r}: more clouds than the {len(indices)} frame indices given")
            writer.append(indices[n], cloud)
            n += 1
        if n != len(indices):
            raise CloudFileError(f"cloud file {str(path)!r}: {n} clouds for {len(indices)} frame indices")
    return Path(path)


class CloudFile:
    """Reads a cloud file; frames are addressed by **position** ``0..len-1``.

    ``CloudFile(path)`` checks the file's layout and reads its offsets and frame indices (T + 1
    and T integers); ``points`` stays on disk and :meth:`read` reads only the rows of the frames
    asked for. Use it as a context manager, or call :meth:`close`.

    Raises:
        CloudFileNotFoundError: ``path`` does not exist.
        CloudFileError: not an HDF5 file, or one cut short; not an armo cloud file; a newer
            version; inconsistent offsets, shapes or frame indices (the message names the file).
    """

    def __init__(self, path: PathLike) -> None:
        self.path = Path(path)
        name = str(self.path)
        if not self.path.exists():
            raise CloudFileNotFoundError(f"cloud file {name!r} does not exist")
        if not self.path.is_file():
            raise CloudFileError(f"cloud file {name!r} is not a file")
        h5py = _h5py()
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as error:
            raise CloudFileError(
                f"cloud file {name!r} cannot be opened as HDF5 ({error}); it is not an HDF5 file, or it was cut short "
                "(an interrupted copy or write)"
            ) from None
        try:
            self._check()
        except BaseException:
            self._file.close()
            raise

    def _error(self, what: str) -> CloudFileError:
        return CloudFileError(f"cloud file {str(self.path)!r}: {what}")

    def _check(self) -> None:
        h5py = _h5py()
        file = self._file
        if "armo_clouds_version" not in file.attrs:
            raise self._error(
                f"not an armo cloud file: it lacks the root attribute 'armo_clouds_version' (it holds {sorted(file.keys())}); "
                "write cloud files with armo.point_clouds.cloud_file.write_clouds or armo-fit pointcloud"
            )
        version = file.attrs["armo_clouds_version"]
        try:
            version = int(version)
        except (TypeError, ValueError):
            raise self._error(f"armo_clouds_version is {version!r}, expected an integer") from None
        if version < 1 or version > FORMAT_VERSION:
            raise self._error(
                f"armo_clouds_version is {version}; this armo reads version {FORMAT_VERSION}"
                + (" (the file was written by a newer armo: update armo)" if version > FORMAT_VERSION else "")
            )
        datasets = {}
        for key, ndim in (("points", 2), ("offsets", 1), ("frame_indices", 1)):
            item = file.get(key)
            if not isinstance(item, h5py.Dataset):
                raise self._error(f"dataset {key!r} is missing (it holds {sorted(file.keys())})")
            if item.ndim != ndim:
                raise self._error(f"dataset {key!r} has shape {item.shape}, expected {ndim} dimensions")
            datasets[key] = item
        points = datasets["points"]
        if points.shape[1] != 3 or points.dtype.kind != "f":
            raise self._error(f"dataset 'points' has shape {points.shape} and dtype {points.dtype}, expected (P, 3) floats")
        try:
            offsets = datasets["offsets"][()]
            frames = datasets["frame_indices"][()]
        except OSError as error:
            raise self._error(f"cannot read offsets or frame_indices ({error}); the file may be damaged") from None
        if offsets.dtype.kind not in "iu" or frames.dtype.kind not in "iu":
            raise self._error(f"offsets ({offsets.dtype}) and frame_indices ({frames.dtype}) must be integers")
        offsets = offsets.astype(np.int64)
        frames = frames.astype(np.int64)
        if len(offsets) != len(frames) + 1:
            raise self._error(f"{len(offsets)} offsets for {len(frames)} frame indices; expected one more offset than frames")
        if offsets[0] != 0:
            raise self._error(f"offsets[0] is {offsets[0]}, expected 0")
        steps = np.diff(offsets)
        if np.any(steps < 0):
            t = int(np.flatnonzero(steps < 0)[0])
            raise self._error(f"offsets are not monotonic: offsets[{t}] = {offsets[t]} > offsets[{t + 1}] = {offsets[t + 1]}")
        if offsets[-1] != points.shape[0]:
            beyond = "beyond the end of" if offsets[-1] > points.shape[0] else "short of the end of"
            raise self._error(f"the last offset, {offsets[-1]}, lies {beyond} 'points' ({points.shape[0]} rows)")
        if len(frames) and (frames[0] < 0 or np.any(np.diff(frames) <= 0)):
            raise self._error("frame_indices must be ≥ 0 and strictly increasing")
        self._points = points
        self._offsets = offsets
        self._offsets.setflags(write=False)
        frames.setflags(write=False)
        self._frame_indices = frames
        self.version = version
        source = file.attrs.get("source", "")
        self.source: str = source.decode() if isinstance(source, bytes) else str(source)

    @property
    def frame_indices(self) -> np.ndarray:
        """(T,) int64 (read-only): the frame number of each position."""
        return self._frame_indices

    @property
    def offsets(self) -> np.ndarray:
        """(T + 1,) int64 (read-only): frame ``t``'s rows of ``points`` are ``offsets[t]:offsets[t + 1]``."""
        return self._offsets

    @property
    def n_points(self) -> int:
        """Points of all frames together."""
        return int(self._offsets[-1])

    def counts(self) -> np.ndarray:
        """(T,) int64: points per frame."""
        return np.diff(self._offsets)

    def __len__(self) -> int:
        return len(self._frame_indices)

    def _check_open(self) -> None:
        if not self._file:
            raise self._error("the file is closed")

    def _rows(self, start_row: int, stop_row: int) -> np.ndarray:
        try:
            return np.asarray(self._points[start_row:stop_row], dtype=np.float64)
        except OSError as error:
            raise self._error(f"cannot read points rows {start_row}:{stop_row} ({error}); the file may be damaged") from None

    def read(self, start: int = 0, stop: Optional[int] = None) -> list[np.ndarray]:
        """The clouds at positions ``start..stop-1`` ((P_t, 3) float64 arrays, metres, world frame).

        Reads only those frames' rows of ``points``. ``stop`` defaults to ``len(self)``.

        Raises:
            IndexError: ``0 ≤ start ≤ stop ≤ len(self)`` does not hold.
        """
        self._check_open()
        n = len(self)
        stop = n if stop is None else int(stop)
        start = int(start)
        if not 0 <= start <= stop <= n:
            raise IndexError(f"cloud file {str(self.path)!r}: positions {start}:{stop} are outside 0:{n}")
        first, last = int(self._offsets[start]), int(self._offsets[stop])
        block = self._rows(first, last)
        return [block[self._offsets[t] - first : self._offsets[t + 1] - first] for t in range(start, stop)]

    def read_frames(self, positions: Iterable[int]) -> list[np.ndarray]:
        """The clouds at ``positions`` (any order, repeats allowed), in that order.

        Consecutive positions are read together; nothing else of ``points`` is read.

        Raises:
            IndexError: a position outside ``0..len-1``.
        """
        self._check_open()
        wanted = np.asarray(list(positions) if not isinstance(positions, np.ndarray) else positions)
        if wanted.size == 0:
            return []
        if wanted.ndim != 1 or wanted.dtype.kind not in "iu":
            raise TypeError(f"positions must be integers, got {wanted.dtype} of shape {wanted.shape}")
        n = len(self)
        outside = wanted[(wanted < 0) | (wanted >= n)]
        if len(outside):
            raise IndexError(f"cloud file {str(self.path)!r}: positions {_listed(outside)} are outside 0..{n - 1}")
        unique = np.unique(wanted)
        clouds: dict[int, np.ndarray] = {}
        run_starts = np.concatenate([[0], np.flatnonzero(np.diff(unique) != 1) + 1])
        run_stops = np.concatenate([run_starts[1:], [len(unique)]])
        for a, b in zip(run_starts, run_stops):
            first = int(unique[a])
            for t, cloud in enumerate(self.read(first, int(unique[b - 1]) + 1), start=first):
                clouds[t] = cloud
        return [clouds[int(t)] for t in wanted]

    def frame_positions(self, frame_indices: Iterable[int]) -> np.ndarray:
        """(N,) int64: the position of each frame number.

        Raises:
            CloudFileError: frames the file does not hold (all listed, up to 20, and what it holds),
                e.g. a session's keypoint frames that have no cloud.
        """
        asked = np.asarray(list(frame_indices) if not isinstance(frame_indices, np.ndarray) else frame_indices)
        if asked.size == 0:
            return np.zeros(0, dtype=np.int64)
        if asked.dtype.kind not in "iu":
            raise TypeError(f"frame indices must be integers, got dtype {asked.dtype}")
        asked = asked.astype(np.int64).reshape(-1)
        frames = self._frame_indices
        positions = np.searchsorted(frames, asked)
        found = positions < len(frames)
        found[found] = frames[positions[found]] == asked[found]
        if not found.all():
            missing = asked[~found]
            raise self._error(
                f"{len(missing)} of the {len(asked)} frames asked have no cloud: {_listed(missing)}; "
                f"the file holds {_describe_frames(frames)}"
            )
        return positions.astype(np.int64)

    def __iter__(self) -> Iterator[np.ndarray]:
        """The clouds in order, read a few hundred frames at a time."""
        for start in range(0, len(self), _ITER_FRAMES):
            yield from self.read(start, min(start + _ITER_FRAMES, len(self)))

    def close(self) -> None:
        """Closes the file; the frame indices stay readable."""
        if self._file:
            self._file.close()

    def __enter__(self) -> "CloudFile":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"CloudFile({str(self.path)!r}, {_describe_frames(self._frame_indices)}, {self.n_points} points)"

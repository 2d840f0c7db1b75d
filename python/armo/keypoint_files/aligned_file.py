"""A session's aligned keypoints on disk, read range by range: :class:`AlignedKeypointFile`.

An hour at 60 fps from 8 cameras is about 1.7 GB of keypoints (T, C, K, 3): a fit of any
length must not hold them. :meth:`AlignedKeypointFile.build` reads the cameras' files one at a
time, in pieces of rows where the format allows (each mapped onto the model and written to a
staging dataset), then writes the aligned
(T, C, K, 3) float64 array chunk by chunk of common frames, with the rules of
:func:`armo.keypoint_files.align_cameras` (the same values, bit for bit). Memory then holds a
piece of one camera's file while building (the whole file for formats read whole, see
:mod:`armo.keypoint_files.pieces`) and the frame numbers (8 bytes a frame per camera).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Callable, Iterable, Optional, Sequence, Union

import numpy as np

from armo.errors import KeypointFileError
from armo.keypoint_files._common import Individual, NotStreamable
from armo.keypoint_files.alignment import ALIGNMENTS, checked_offsets, common_fps, common_frames
from armo.keypoint_files.keypoint_map import KeypointMap, map_keypoints
from armo.keypoint_files.table import KeypointTable

if TYPE_CHECKING:
    from armo.body_model import BodyModel

__all__ = ["AlignedKeypointFile", "CHUNK_FRAMES"]

#: Common frames written (and staged rows read) at a time while building.
CHUNK_FRAMES = 4096


class AlignedKeypointFile:
    """(T, C, K, 3) x px, y px, confidence on the model's keypoints, in an HDF5 file.

    Attributes:
        path: the file. model: the body model (with the keypoint map's new keypoints).
        frame_indices: (T,) int64 common frame numbers. fps: the files' frame rate or None.
        sources: the keypoint files, one per camera.
    """

    def __init__(self, path: Path, model: "BodyModel", frame_indices: np.ndarray, fps: Optional[float], sources: Sequence[str]) -> None:
        import h5py

        self.path = Path(path)
        self.model = model
        self.frame_indices = frame_indices
        self.fps = fps
        self.sources = tuple(sources)
        self._file = h5py.File(self.path, "r")
        self._aligned = self._file["aligned"]
        #: SHA-256 of the whole aligned array (T, C, K, 3) float64, computed while building.
        self.sha256 = str(self._file.attrs["sha256"])

    @property
    def n_frames(self) -> int:
        return int(self._aligned.shape[0])

    @property
    def n_cameras(self) -> int:
        return int(self._aligned.shape[1])

    def read(self, start: int, stop: int) -> np.ndarray:
        """Frames ``start:stop`` (positions, not frame numbers) as (n, C, K, 3) float64."""
        if not (0 <= start <= stop <= self.n_frames):
            raise IndexError(f"frames {start}:{stop} outside the {self.n_frames} frames of {self.path}")
        return np.asarray(self._aligned[start:stop], dtype=np.float64)

    def close(self, *, remove: bool = True) -> None:
        """Closes the file (and deletes it: it is a working copy of the keypoint files)."""
        if self._file.id.valid:
            self._file.close()
        if remove:
            self.path.unlink(missing_ok=True)

    def __enter__(self) -> "AlignedKeypointFile":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @classmethod
    def build(
        cls,
        path: Union[str, "os.PathLike[str]"],
        sources: Sequence[Source],
        model: "BodyModel",
        keypoint_map: Optional[KeypointMap] = None,
        *,
        individual: Individual = None,
        how: str = "exact",
        offsets: Optional[Sequence[int]] = None,
        ignore_fps: bool = False,
    ) -> "AlignedKeypointFile":
        """Reads each camera's keypoints, one camera at a time, maps them onto ``model`` and
        aligns the cameras (see :func:`armo.keypoint_files.camera_keypoints`), writing the
        result to ``path`` (replaced).

        Args:
            sources: per camera, a keypoint file (read in pieces where its format allows,
                :func:`armo.keypoint_files.pieces.read_keypoint_pieces`, with ``individual``) or
                a callable returning a :class:`KeypointTable` or consecutive ones.

        Raises:
            KeypointFileError: as the readers and :func:`align_cameras` do; nothing is left at ``path``.
        """
        import h5py

        if not sources:
            raise KeypointFileError("an aligned keypoint file needs at least one camera's table")
        if how not in ALIGNMENTS:
            raise KeypointFileError(f"how={how!r}: alignments are {list(ALIGNMENTS)}")
        offsets = checked_offsets(offsets, len(sources))
        path = Path(path)
        tmp = path.with_name(path.name + ".building")
        # Staged rows go to a file of their own, deleted after aligning: HDF5 does not give back
        # the space of deleted datasets, so staging in the aligned file would double its size.
        staging = path.with_name(path.name + ".staging")
        try:
            with h5py.File(staging, "w") as stage, h5py.File(tmp, "w") as f:
                staged, model_out = [], model
                for c, source in enumerate(sources):
                    model_c, staged_c = _stage_camera(stage, f"staging/{c}", source, individual, model, keypoint_map)
                    model_out = model_c if c == 0 else model_out
                    staged.append(staged_c)
                fps = common_fps([SimpleNamespace(source=s, fps=r) for s, r, _ in staged], ignore_fps)
                frames = [rows + o for (_, _, rows), o in zip(staged, offsets)]
                common = common_frames(frames, [s for s, _, _ in staged], how)
                f.attrs["sha256"] = cls._align(stage, f, frames, common, model_out.n_keypoints)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        finally:
            staging.unlink(missing_ok=True)
        return cls(path, model_out, common, fps, [s for s, _, _ in staged])

    @staticmethod
    def _align(stage, f, frames: Sequence[np.ndarray], common: np.ndarray, n_keypoints: int) -> str:
        """Writes ``aligned`` chunk by chunk from the staged rows; returns the SHA-256 of the
        whole (T, C, K, 3) float64 array, hashed as it is written."""
        digest = hashlib.sha256()
        c_total = len(frames)
        chunk = (max(1, min(len(common), 256)), c_total, n_keypoints, 3)
        aligned = f.create_dataset("aligned", shape=(len(common), c_total, n_keypoints, 3), dtype=np.float64, chunks=chunk)
        for start in range(0, len(common), CHUNK_FRAMES):
            wanted = common[start : start + CHUNK_FRAMES]
            out = np.full((len(wanted), c_total, n_keypoints, 3), np.nan)
            out[..., 2] = 0.0
            for c, camera_frames in enumerate(frames):
                # The camera's rows of these frames are contiguous: its frame numbers are sorted.
                lo, hi = np.searchsorted(camera_frames, [wanted[0], wanted[-1] + 1])
                if hi <= lo:
                    continue
                rows = camera_frames[lo:hi]
                where = np.searchsorted(wanted, rows)
                inside = (where < len(wanted)) & (wanted[np.minimum(where, len(wanted) - 1)] == rows)
                out[where[inside], c] = stage[f"staging/{c}"][lo:hi][inside]
            aligned[start : start + len(wanted)] = out
            digest.update(out.tobytes())
        return digest.hexdigest()


#: A camera's keypoints: a file, or a callable giving a table or consecutive tables.
Source = Union[str, "os.PathLike[str]", Callable[[], Union[KeypointTable, Iterable[KeypointTable]]]]


class _OutOfOrder(Exception):
    """A piece whose frames do not follow the previous piece's."""


def _stage_camera(f, name: str, source: Source, individual: Individual, model: "BodyModel",
                  keypoint_map: Optional[KeypointMap]) -> tuple["BodyModel", tuple[str, Optional[float], np.ndarray]]:
    """One camera's keypoints mapped onto the model into dataset ``name``, piece by piece;
    returns the mapped model and (source, fps, frame numbers). A file that cannot be read in
    pieces (or whose pieces are out of order) is staged again, read whole."""
    from armo.keypoint_files import read_keypoints
    from armo.keypoint_files.pieces import read_keypoint_pieces

    if callable(source):
        produced = source()
        pieces = [produced] if isinstance(produced, KeypointTable) else produced
        try:
            return _stage_pieces(f, name, pieces, model, keypoint_map)
        except _OutOfOrder:
            camera = int(name.rsplit("/", 1)[1]) + 1
            raise KeypointFileError(f"camera {camera}: the tables given are not in frame order, one after the other") from None
    try:
        return _stage_pieces(f, name, read_keypoint_pieces(source, individual=individual), model, keypoint_map)
    except (NotStreamable, _OutOfOrder):
        if name in f:
            del f[name]
        return _stage_pieces(f, name, [read_keypoints(source, individual=individual)], model, keypoint_map)


def _stage_pieces(f, name: str, pieces: Iterable[KeypointTable], model: "BodyModel", keypoint_map: Optional[KeypointMap]):
    staged, frames, model_out, first, last_frame = None, [], model, None, None
    for piece in pieces:
        mapped = map_keypoints(piece, model, keypoint_map)
        # Through KeypointTable, as camera_keypoints does: one convention for missing points.
        on_model = KeypointTable(keypoints=mapped.keypoints, names=mapped.names, frame_indices=mapped.frame_indices,
                                 fps=piece.fps, source=piece.source, format=piece.format)
        if staged is None:
            model_out, first = mapped.model, piece
            k = on_model.n_keypoints
            staged = f.create_dataset(name, shape=(0, k, 3), maxshape=(None, k, 3), dtype=np.float64, chunks=(1024, k, 3))
        if on_model.n_frames == 0:
            continue
        if last_frame is not None and on_model.frame_indices[0] <= last_frame:
            raise _OutOfOrder
        last_frame = on_model.frame_indices[-1]
        n = staged.shape[0]
        staged.resize(n + on_model.n_frames, axis=0)
        staged[n:] = on_model.keypoints
        frames.append(on_model.frame_indices)
    if first is None:
        raise KeypointFileError("a keypoint source gave no table")
    return model_out, (first.source, first.fps, np.concatenate(frames) if frames else np.zeros(0, np.int64))

"""What a report reads besides the fitted frames: the results by path, the point clouds,
behaviour labels and the stages' timings."""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Optional, Sequence, Union

import numpy as np

from armo.errors import ShapeError

if TYPE_CHECKING:
    from armo.results.results import Results

__all__ = [
    "ResultsLike",
    "CloudsLike",
    "as_results",
    "behaviour_labels",
    "load_clouds",
    "positions_of_frames",
    "read_behaviour_csv",
]

PathLike = Union[str, "os.PathLike[str]"]
#: A :class:`armo.Results` or the path of a results store.
ResultsLike = Union["Results", PathLike]
#: None (the session's cloud file), a cloud file's path, or one (P_t, 3) array per fitted frame.
CloudsLike = Union[None, PathLike, Sequence[np.ndarray]]


def as_results(results: ResultsLike) -> tuple["Results", Optional[Path]]:
    """``(results, store path or None)``; a path is opened with :func:`armo.load_results`.

    Raises:
        FileNotFoundError: no file at the path.
        ResultsStoreError: the file is not an armo results store.
        TypeError: neither a Results nor a path.
    """
    from armo.results.reader import load_results
    from armo.results.results import Results

    if isinstance(results, Results):
        return results, None
    if isinstance(results, (str, os.PathLike)):
        path = Path(results)
        return load_results(path), path
    raise TypeError(f"expected armo.Results or the path of a results store (.h5), got {type(results).__name__}")


def positions_of_frames(frame_indices: np.ndarray, frame_numbers: np.ndarray) -> np.ndarray:
    """(n,) int64 position of each recording frame number in ``frame_indices``, -1 where absent."""
    frame_indices = np.asarray(frame_indices, dtype=np.int64)
    frame_numbers = np.asarray(frame_numbers, dtype=np.int64)
    if len(frame_indices) == 0:
        return np.full(len(frame_numbers), -1, dtype=np.int64)
    order = np.argsort(frame_indices, kind="stable")
    sorted_frames = frame_indices[order]
    at = np.clip(np.searchsorted(sorted_frames, frame_numbers), 0, len(sorted_frames) - 1)
    return np.where(sorted_frames[at] == frame_numbers, order[at], -1).astype(np.int64)


def load_clouds(
    clouds: CloudsLike, results: "Results", positions: np.ndarray
) -> tuple[np.ndarray, list[np.ndarray], str]:
    """The clouds of the fitted frames at ``positions``, from wherever ``clouds`` says.

    Returns:
        ``(positions kept, clouds (P_t, 3) metres world frame, note)``: positions whose frame has
        a cloud, in order; the note says where the clouds came from, or why there are none.

    Raises:
        ShapeError: a sequence of clouds that is not one per fitted frame.
        CloudFileError: a cloud file that cannot be read.
    """
    from armo.results.clouds import session_cloud_file

    positions = np.asarray(positions, dtype=np.int64)
    if clouds is not None and not isinstance(clouds, (str, os.PathLike)):
        if len(clouds) != results.n_frames:
            raise ShapeError(f"clouds holds {len(clouds)} clouds but the results have {results.n_frames} fitted frames")
        picked = [np.asarray(clouds[int(p)], dtype=np.float64).reshape(-1, 3) for p in positions]
        return positions, picked, "point clouds given as arrays"
    if clouds is None:
        path, why = session_cloud_file(results)
        if path is None:
            return positions[:0], [], why
    else:
        path = Path(clouds)
    from armo.point_clouds.cloud_file import CloudFile

    with CloudFile(path) as cloud_file:
        frame_numbers = results.frame_indices[positions]
        held = np.isin(frame_numbers, cloud_file.frame_indices)
        picked = cloud_file.read_frames(cloud_file.frame_positions(frame_numbers[held]))
    note = f"point clouds from {path}"
    if not held.all():
        note += f" ({(~held).sum()} of the {len(held)} frames sampled have no cloud there)"
    return positions[held], picked, note


def behaviour_labels(
    behaviour: Optional[Sequence[Any]], names: Optional[Union[Sequence[str], Mapping[Any, str]]], n_frames: int
) -> Optional[np.ndarray]:
    """(T,) str labels of the fitted frames ('' where unlabelled), or None without ``behaviour``.

    Args:
        behaviour: (T,) labels, one per fitted frame: integers (negative = unlabelled) named by
            ``names``, or strings ('' = unlabelled).
        names: for integer labels, a sequence (label i → names[i]) or a mapping; without it the
            integers themselves are the names.
    """
    if behaviour is None:
        return None
    labels = np.asarray(behaviour)
    if labels.shape != (n_frames,):
        raise ShapeError(f"behaviour must hold one label per fitted frame, shape ({n_frames},); got {labels.shape}")
    if labels.dtype.kind in "iu":
        lookup = dict(names) if isinstance(names, Mapping) else dict(enumerate(names or []))
        return np.array(["" if v < 0 else str(lookup.get(int(v), int(v))) for v in labels.tolist()], dtype=object)
    return np.array(["" if v is None else str(v) for v in labels.tolist()], dtype=object)


def read_behaviour_csv(path: PathLike, frame_indices: np.ndarray) -> np.ndarray:
    """(T,) str labels of the fitted frames from a CSV with columns ``frame`` (recording frame
    number) and ``behaviour`` (label); fitted frames the file does not list are unlabelled ('').

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: missing columns, or a frame that is not an integer (the line is named).
    """
    path = Path(path)
    labels = np.full(len(frame_indices), "", dtype=object)
    position_of = {int(f): i for i, f in enumerate(np.asarray(frame_indices, dtype=np.int64))}
    with path.open(newline="") as handle:
        reader = csv.DictReader(handle)
        if reader.fieldnames is None or not {"frame", "behaviour"} <= {f.strip() for f in reader.fieldnames}:
            raise ValueError(f"{path}: a behaviour CSV needs the columns 'frame' and 'behaviour', found {reader.fieldnames}")
        for line, row in enumerate(reader, start=2):
            row = {k.strip(): v for k, v in row.items() if k is not None}
            try:
                frame = int(str(row["frame"]).strip())
            except ValueError:
                raise ValueError(f"{path}, line {line}: frame {row['frame']!r} is not an integer frame number") from None
            if frame in position_of:
                labels[position_of[frame]] = (row["behaviour"] or "").strip()
    return labels

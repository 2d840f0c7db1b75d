"""One camera's keypoints in pieces of rows: :func:`read_keypoint_pieces`.

A long session's keypoint files are read a piece at a time where the format allows it, so that
a fit holds a piece, not the file:

- DeepLabCut and Lightning Pose CSVs of predictions (rows indexed by frame number), through
  pandas' chunked reader;
- DeepLabCut HDF5 predictions in pandas' ``table`` format (what DeepLabCut writes), by row range;
- NumPy ``.npy`` (T, K, 2|3), memory-mapped.

Every other file (labelled-data tables indexed by image names, SLEAP, NWB, ``.npz``) is read
whole, as one piece: sleap-io and pynwb build the whole file's objects anyway, and labelled data
are short. The pieces are the rows of :func:`armo.read_keypoints`'s table, in the same order.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator, Optional, Union

import numpy as np

from armo.errors import KeypointFileError, KeypointFileNotFoundError
from armo.keypoint_files._common import Individual, NotStreamable
from armo.keypoint_files.detect import detect_format
from armo.keypoint_files.table import KeypointTable

__all__ = ["read_keypoint_pieces", "ROWS_PER_PIECE", "NotStreamable"]

#: Rows per piece (about 5 MB of keypoints for 20 body parts).
ROWS_PER_PIECE = 32768


def read_keypoint_pieces(
    path: Union[str, "os.PathLike[str]"], *, individual: Individual = None, rows: Optional[int] = None
) -> Iterator[KeypointTable]:
    """The table :func:`armo.read_keypoints` would return, as consecutive tables of at most
    ``rows`` rows (default :data:`ROWS_PER_PIECE`; one table where the format is read whole,
    see the module docs).

    Raises:
        NotStreamable: (possibly after some pieces) the file turned out not to be readable in
            pieces; read it whole with :func:`armo.read_keypoints` instead.
        KeypointFileError: as :func:`armo.read_keypoints`.
    """
    from armo.keypoint_files import read_keypoints

    file = Path(path)
    if not file.is_file():
        if not file.exists():
            raise KeypointFileNotFoundError(f"keypoint file {file} does not exist")
        raise KeypointFileError(f"{file} is a folder, not a keypoint file")
    rows = ROWS_PER_PIECE if rows is None else rows
    if rows < 1:
        raise ValueError(f"rows must be at least 1, got {rows}")
    format = detect_format(file)
    if format in ("deeplabcut-csv", "lightning-pose-csv"):
        from armo.keypoint_files.deeplabcut import deeplabcut_csv_pieces

        yield from deeplabcut_csv_pieces(file, individual, format, rows)
    elif format == "deeplabcut-h5":
        from armo.keypoint_files.deeplabcut import deeplabcut_h5_pieces

        yield from deeplabcut_h5_pieces(file, individual, rows)
    elif format == "numpy" and file.suffix.lower() == ".npy":
        yield from _npy_pieces(file, individual, rows)
    else:
        yield read_keypoints(file, individual=individual, format=format)


def _npy_pieces(path: Path, individual: Individual, rows: int) -> Iterator[KeypointTable]:
    from armo.keypoint_files.numpy_files import _table, load_checked

    mapped = load_checked(path, mmap_mode="r")
    if mapped.ndim < 1 or mapped.shape[0] == 0:
        raise NotStreamable(f"{path}: no rows")
    for start in range(0, mapped.shape[0], rows):
        stop = min(start + rows, mapped.shape[0])
        piece = np.array(mapped[start:stop])
        yield _table(path, {"keypoints": piece, "frame_indices": np.arange(start, stop, dtype=np.int64)}, individual)

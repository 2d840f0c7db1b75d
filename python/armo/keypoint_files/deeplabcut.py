"""DeepLabCut tables (CSV and pandas HDF5) and Lightning Pose CSVs, read with pandas.

DeepLabCut writes its tables with pandas (``DataFrame.to_csv`` / ``to_hdf``), so pandas is the
reader here, used the way DeepLabCut reads them back. (``movement.io.load_poses.from_dlc_file``
drops the row index, i.e. the frame numbers and image names, rejects labelled-data CSVs whose
rows are indexed by three columns, and leaves confidence NaN for human labels.)

Layout: header rows ``scorer``, optionally ``individuals`` (multi-animal projects),
``bodyparts`` and ``coords`` (``x``, ``y`` and, for predictions, ``likelihood``). Rows are indexed
by frame number (predictions on a video), by image path (``labeled-data/<video>/img0042.png``) or,
for labelled data written by DeepLabCut ≥ 2.2, by three columns (``labeled-data``, video,
image name).

Frame numbers: an integer row index is taken as is; image names give the number in the name
(``img0042.png`` → 42) when every name has one and no two are equal; otherwise rows are numbered
0..T-1. Confidence: the ``likelihood`` column, or 1 for every labelled point when there is none.

Lightning Pose writes the same layout with scorer ``<model_type>_tracker`` (e.g.
``heatmap_tracker``), for predictions on labelled frames with an extra ``set`` column
(train/validation/test), which is ignored.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any, Iterator, Optional

import numpy as np

from armo.errors import KeypointFileError
from armo.keypoint_files._common import (
    Individual,
    NotStreamable,
    choose_individual,
    frames_from_image_names,
    integer_frames,
    require,
)
from armo.keypoint_files.table import KeypointTable

__all__ = [
    "read_deeplabcut_csv",
    "read_deeplabcut_h5",
    "deeplabcut_csv_pieces",
    "deeplabcut_h5_pieces",
    "csv_header",
    "is_lightning_pose_scorer",
]

_LEVELS_SINGLE = ["scorer", "bodyparts", "coords"]
_LEVELS_MULTI = ["scorer", "individuals", "bodyparts", "coords"]


def is_lightning_pose_scorer(scorer: str) -> bool:
    """Lightning Pose names its scorer ``<model_type>_tracker`` (DeepLabCut: ``DLC_<net>...``)."""
    return scorer.endswith("_tracker")


def csv_header(text: str) -> Optional[tuple[list[str], int, str]]:
    """``(level names, number of index columns, scorer)`` of a DeepLabCut-style CSV's first
    lines, or None when they are not such a header."""
    try:
        rows = list(csv.reader(io.StringIO(text)))[:5]
    except csv.Error:
        return None
    if len(rows) < 3 or not rows[0] or rows[0][0].strip() != "scorer":
        return None
    firsts = [r[0].strip() if r else "" for r in rows]
    for levels in (_LEVELS_MULTI, _LEVELS_SINGLE):
        if firsts[: len(levels)] == levels:
            break
    else:
        return None
    scorer_row = rows[0]
    n_index = 1
    while n_index < len(scorer_row) and scorer_row[n_index].strip() == "":
        n_index += 1
    if n_index >= len(scorer_row):
        return None
    return levels, n_index, scorer_row[n_index].strip()


def read_deeplabcut_csv(path: Path, individual: Individual, format_name: str) -> KeypointTable:
    """A DeepLabCut or Lightning Pose CSV."""
    pd = require("pandas", "DeepLabCut and Lightning Pose CSV files")
    head, levels, n_index = _csv_header_of(path)
    _check_last_row(path, head, n_levels=len(levels))
    try:
        # no index_col: pandas would take an empty first row ("img0000.png,,,") for index names
        df = pd.read_csv(path, header=list(range(len(levels))), low_memory=False, encoding="utf-8-sig")
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as error:
        raise KeypointFileError(f"{path}: not a readable DeepLabCut-style CSV ({type(error).__name__}: {error})") from error
    return _table_from_frame(path, *_split_csv_index(df, levels, n_index), individual, format_name)


def _csv_header_of(path: Path) -> tuple[str, list[str], int]:
    try:
        with open(path, encoding="utf-8-sig", newline="") as file:
            head = "".join(file.readline() for _ in range(6))
    except UnicodeDecodeError as error:
        raise KeypointFileError(f"{path}: not a text (UTF-8) CSV file ({error})") from error
    header = csv_header(head)
    if header is None:
        raise KeypointFileError(
            f"{path}: not a DeepLabCut-style CSV: the first rows must be 'scorer', optionally "
            f"'individuals', then 'bodyparts' and 'coords' (first column)"
        )
    return head, header[0], header[1]


def _split_csv_index(df, levels: list[str], n_index: int) -> tuple[Any, list]:
    """The table without its index columns (columns on ``levels``) and its row labels."""
    pd = require("pandas", "DeepLabCut and Lightning Pose CSV files")
    index_columns = list(df.columns[:n_index])
    index = df[index_columns]
    df = df.drop(columns=index_columns)
    df.columns = pd.MultiIndex.from_tuples(list(df.columns), names=levels)
    if n_index == 1:
        return df, list(index.iloc[:, 0])
    return df, [str(v) for v in index.iloc[:, -1]]  # the image name


def deeplabcut_csv_pieces(path: Path, individual: Individual, format_name: str, rows: int) -> Iterator[KeypointTable]:
    """A DeepLabCut or Lightning Pose CSV of predictions (rows indexed by frame number) in
    tables of at most ``rows`` rows; :class:`NotStreamable` where rows are not so indexed."""
    pd = require("pandas", "DeepLabCut and Lightning Pose CSV files")
    head, levels, n_index = _csv_header_of(path)
    if n_index != 1:
        raise NotStreamable(f"{path}: rows indexed by image names")
    _check_last_row(path, head, n_levels=len(levels))
    try:
        with pd.read_csv(path, header=list(range(len(levels))), low_memory=False, encoding="utf-8-sig", chunksize=rows) as reader:
            for df in reader:
                yield _table_from_frame(path, *_split_csv_index(df, levels, n_index), individual, format_name, integer_rows=True)
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as error:
        raise KeypointFileError(f"{path}: not a readable DeepLabCut-style CSV ({type(error).__name__}: {error})") from error


def deeplabcut_h5_pieces(path: Path, individual: Individual, rows: int) -> Iterator[KeypointTable]:
    """A DeepLabCut HDF5 table of predictions written in pandas' ``table`` format (as DeepLabCut
    writes them) in tables of at most ``rows`` rows; :class:`NotStreamable` otherwise."""
    pd = require("pandas", "DeepLabCut HDF5 files")
    require("tables", "DeepLabCut HDF5 files (pandas.read_hdf)")
    try:
        with pd.HDFStore(path, mode="r") as store:
            keys = list(store.keys())
            if keys != ["/df_with_missing"] or not store.get_storer("/df_with_missing").is_table:
                raise NotStreamable(f"{path}: not one table-format df_with_missing")
            n_rows = int(store.get_storer("/df_with_missing").nrows)
            for start in range(0, n_rows, rows):
                df = store.select("/df_with_missing", start=start, stop=min(start + rows, n_rows))
                if not isinstance(df.columns, pd.MultiIndex) or isinstance(df.index, pd.MultiIndex):
                    raise NotStreamable(f"{path}: not a table of predictions")
                if list(df.columns.names) not in (_LEVELS_SINGLE, _LEVELS_MULTI):
                    raise NotStreamable(f"{path}: column levels {list(df.columns.names)}")
                yield _table_from_frame(path, df, list(df.index), individual, "deeplabcut-h5", integer_rows=True)
    except (KeypointFileError, NotStreamable):
        raise
    except Exception as error:  # PyTables/pandas raise many types for damaged files
        raise KeypointFileError(f"{path}: not a readable DeepLabCut HDF5 table ({type(error).__name__}: {error})") from error


def read_deeplabcut_h5(path: Path, individual: Individual) -> KeypointTable:
    """A DeepLabCut table saved with ``DataFrame.to_hdf`` (key ``df_with_missing``)."""
    pd = require("pandas", "DeepLabCut HDF5 files")
    require("tables", "DeepLabCut HDF5 files (pandas.read_hdf)")
    try:
        with pd.HDFStore(path, mode="r") as store:
            keys = list(store.keys())
            if not keys:
                raise KeypointFileError(f"{path}: the pandas HDF5 file holds no table")
            key = "/df_with_missing" if "/df_with_missing" in keys else keys[0]
            if len(keys) > 1 and key != "/df_with_missing":
                raise KeypointFileError(f"{path}: several tables {keys} and none named df_with_missing")
            df = store[key]
    except KeypointFileError:
        raise
    except Exception as error:  # PyTables/pandas raise many types for damaged files
        raise KeypointFileError(f"{path}: not a readable DeepLabCut HDF5 table ({type(error).__name__}: {error})") from error
    if not isinstance(df, pd.DataFrame) or not isinstance(df.columns, pd.MultiIndex):
        raise KeypointFileError(f"{path}: the HDF5 table is not a DeepLabCut table (no multi-level columns)")
    names = list(df.columns.names)
    if names not in (_LEVELS_SINGLE, _LEVELS_MULTI):
        raise KeypointFileError(
            f"{path}: column levels {names} are not DeepLabCut's {_LEVELS_SINGLE} or {_LEVELS_MULTI}"
        )
    if isinstance(df.index, pd.MultiIndex):
        row_labels = [str(v) for v in df.index.get_level_values(-1)]
    else:
        row_labels = list(df.index)
    return _table_from_frame(path, df, row_labels, individual, "deeplabcut-h5")


def _check_last_row(path: Path, head: str, n_levels: int) -> None:
    """A truncated CSV ends in a row shorter than the header; pandas would pad it with NaN."""
    n_fields = len(next(csv.reader(io.StringIO(head.splitlines()[n_levels - 1]))))
    size = path.stat().st_size
    with open(path, "rb") as file:
        file.seek(max(0, size - 65536))
        tail = file.read().decode("utf-8", errors="replace")
    lines = [line for line in tail.splitlines() if line.strip()]
    if not lines:
        return
    last = next(csv.reader(io.StringIO(lines[-1])))
    if len(last) != n_fields:
        raise KeypointFileError(
            f"{path}: the last row has {len(last)} fields but the header has {n_fields}; "
            f"the file is truncated or damaged"
        )


def _table_from_frame(path: Path, df, row_labels: list, individual: Individual, format_name: str, *,
                      integer_rows: bool = False) -> KeypointTable:
    """The table of ``df``; ``integer_rows``: a piece of a longer file, whose rows must be
    indexed by frame number (:class:`NotStreamable` otherwise: other rules number rows by
    their place in the whole file)."""
    pd = require("pandas", "DeepLabCut files")
    if df.shape[0] == 0:
        raise KeypointFileError(f"{path}: the table has no rows")
    columns = list(df.columns)
    coords = [c[-1] for c in columns]
    if "z" in coords:
        raise KeypointFileError(f"{path}: the table holds 3D coordinates (x, y, z); armo reads 2D keypoints")
    multi = "individuals" in df.columns.names
    scorers = list(dict.fromkeys(c[0] for c in columns if c[-1] in ("x", "y", "likelihood")))
    if len(scorers) > 1:
        raise KeypointFileError(f"{path}: several scorers {scorers} in one table")
    # individual -> body part -> coord -> column position
    layout: dict[str, dict[str, dict[str, int]]] = {}
    for position, column in enumerate(columns):
        coord = column[-1]
        if coord not in ("x", "y", "likelihood"):
            continue  # e.g. Lightning Pose's ("set", "", "") column
        who = column[1] if multi else ""
        part = column[-2]
        layout.setdefault(who, {}).setdefault(part, {})[coord] = position
    if not layout:
        raise KeypointFileError(f"{path}: no x/y columns (coords row holds {sorted(set(coords))})")
    individuals = list(layout)
    if multi:
        chosen = individuals[choose_individual(path, individuals, individual, kind="individuals")]
    else:
        if individual not in (None, 0, -1):
            raise KeypointFileError(
                f"{path}: a single-animal file (no 'individuals' row); individual={individual!r} "
                f"cannot be chosen, leave it out"
            )
        chosen = ""
    parts = layout[chosen]
    for part, have in parts.items():
        if "x" not in have or "y" not in have:
            raise KeypointFileError(f"{path}: body part {part!r} lacks an x or y column")
    try:
        keep = sorted({p for have in parts.values() for p in have.values()})
        block = df.iloc[:, keep].apply(pd.to_numeric, errors="raise").to_numpy(dtype=np.float64)
    except (ValueError, TypeError) as error:
        raise KeypointFileError(f"{path}: non-numeric coordinates ({error})") from error
    where = {p: i for i, p in enumerate(keep)}
    names = list(parts)
    keypoints = np.full((len(df), len(names), 3), np.nan)
    for k, part in enumerate(names):
        have = parts[part]
        keypoints[:, k, 0] = block[:, where[have["x"]]]
        keypoints[:, k, 1] = block[:, where[have["y"]]]
        if "likelihood" in have:
            keypoints[:, k, 2] = block[:, where[have["likelihood"]]]
    frames = integer_frames(path, row_labels)
    if frames is None and integer_rows:
        raise NotStreamable(f"{path}: rows not indexed by frame number")
    if frames is None:
        frames = frames_from_image_names([str(v) for v in row_labels])
    if frames is None:
        frames = np.arange(len(df), dtype=np.int64)
    return KeypointTable(
        keypoints=keypoints,
        names=tuple(str(n) for n in names),
        frame_indices=frames,
        fps=None,
        source=str(path),
        format=format_name,
        individual=chosen if multi else None,
    )

"""Recognising a keypoint file's format by its content (the extension is not trusted).

- HDF5 (signature ``\\x89HDF\\r\\n\\x1a\\n``): NWB when the root has ``nwb_version``; SLEAP
  ``.slp`` when it has a ``metadata`` group (with ``format_id``/``json``) and ``frames``; SLEAP
  analysis when it has ``tracks`` and ``node_names``; a pandas/PyTables table (DeepLabCut) when
  the root carries ``PYTABLES_FORMAT_VERSION`` or a group a ``pandas_type``.
- NumPy ``.npy`` (``\\x93NUMPY``) and ``.npz`` (a zip of ``.npy`` members).
- Text: a DeepLabCut-style header (first column ``scorer``, [``individuals``], ``bodyparts``,
  ``coords``); Lightning Pose when the scorer is ``<model>_tracker``, else DeepLabCut.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

from armo.errors import KeypointFileError
from armo.keypoint_files._common import require
from armo.keypoint_files.deeplabcut import csv_header, is_lightning_pose_scorer
from armo.keypoint_files.table import FORMATS

__all__ = ["detect_format"]

_HDF5 = b"\x89HDF\r\n\x1a\n"
_NPY = b"\x93NUMPY"
_ZIP = (b"PK\x03\x04", b"PK\x05\x06")


def _known() -> str:
    return "; ".join(f"{name} ({what})" for name, what in FORMATS.items())


def detect_format(path: Path) -> str:
    """The format name (a key of :data:`FORMATS`) of the file at ``path``."""
    with open(path, "rb") as file:
        head = file.read(1 << 16)
    if not head:
        raise KeypointFileError(f"{path}: the file is empty; known formats: {_known()}")
    if any(head[offset : offset + 8] == _HDF5 for offset in (0, 512, 1024, 2048)):
        return _hdf5_kind(path)
    if head.startswith(_NPY):
        return "numpy"
    if head.startswith(_ZIP):
        try:
            with zipfile.ZipFile(path) as archive:
                members = archive.namelist()
        except (zipfile.BadZipFile, OSError) as error:
            raise KeypointFileError(f"{path}: a damaged or truncated zip/.npz file ({error})") from error
        if members and all(m.endswith(".npy") for m in members):
            return "numpy"
        raise KeypointFileError(f"{path}: a zip file that is not an .npz (members {members[:5]}); known formats: {_known()}")
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        text = None
        # a cut in the middle of a multi-byte character at the end of the sample is fine
        for cut in (1, 2, 3):
            try:
                text = head[:-cut].decode("utf-8")
                break
            except UnicodeDecodeError:
                continue
    if text is not None and "\x00" not in text:
        header = csv_header(text.lstrip("\ufeff"))
        if header is not None:
            _, _, scorer = header
            return "lightning-pose-csv" if is_lightning_pose_scorer(scorer) else "deeplabcut-csv"
        first = text.splitlines()[0][:80] if text.strip() else ""
        raise KeypointFileError(
            f"{path}: a text file that is not a DeepLabCut-style CSV (first line {first!r}; expected "
            f"header rows scorer / [individuals] / bodyparts / coords); known formats: {_known()}"
        )
    raise KeypointFileError(f"{path}: unknown file format (not HDF5, NumPy or CSV); known formats: {_known()}")


def _hdf5_kind(path: Path) -> str:
    h5py = require("h5py", "HDF5 keypoint files")
    try:
        with h5py.File(path, "r") as f:
            attrs = set(f.attrs)
            keys = set(f.keys())
            if "nwb_version" in attrs:
                return "nwb-ndx-pose"
            if "metadata" in keys and "frames" in keys:
                meta = f["metadata"]
                if "format_id" in meta.attrs or "json" in meta.attrs:
                    return "sleap-slp"
            if "tracks" in keys and "node_names" in keys:
                return "sleap-analysis"
            if "PYTABLES_FORMAT_VERSION" in attrs or any(
                isinstance(f[k], h5py.Group) and "pandas_type" in f[k].attrs for k in keys
            ):
                return "deeplabcut-h5"
    except (OSError, KeyError, RuntimeError, ValueError) as error:
        raise KeypointFileError(
            f"{path}: not a readable HDF5 file, truncated or damaged ({type(error).__name__}: {error})"
        ) from error
    raise KeypointFileError(
        f"{path}: an HDF5 file of no known keypoint format (top-level {sorted(keys)[:10]}); "
        f"known formats: {_known()}"
    )

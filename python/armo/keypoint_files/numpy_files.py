"""NumPy keypoint files: ``.npy`` (one array) and ``.npz`` (named arrays). Never unpickled.

``.npy``: ``(T, K, 3)`` x px, y px, confidence, or ``(T, K, 2)`` x, y (confidence 1 where
finite); body parts are named ``keypoint_0`` .. ``keypoint_{K-1}``; frames 0..T-1.

``.npz`` keys:

- ``keypoints`` (required): ``(T, K, 3)`` or ``(T, K, 2)`` as above, or with an animal axis
  ``(T, I, K, 3|2)``;
- ``names`` (K,) strings (default ``keypoint_i``);
- ``frame_indices`` (T,) integers (default 0..T-1);
- ``confidence`` (T, K) or (T, I, K): replaces the third column (or adds it to x, y);
- ``individuals`` (I,) strings, names of the animal axis (default ``individual_i``);
- ``fps`` scalar.
"""

from __future__ import annotations

import math
import tokenize
import zipfile
import zlib
from pathlib import Path
from typing import IO, Optional

import numpy as np

from armo.errors import KeypointFileError
from armo.keypoint_files._common import Individual, choose_individual
from armo.keypoint_files.table import KeypointTable

__all__ = ["read_numpy", "NPZ_KEYS"]

NPZ_KEYS = ("keypoints", "names", "frame_indices", "confidence", "individuals", "fps")


#: What NumPy and zipfile raise on damaged files: a header its tokenizer cannot parse raises
#: ``tokenize.TokenError``, a damaged deflate stream ``zlib.error``.
_DAMAGED = (ValueError, OSError, EOFError, zipfile.BadZipFile, tokenize.TokenError, SyntaxError, zlib.error)


def _check_header(path: Path, stream: IO[bytes], size: int, where: str) -> None:
    """An ``.npy`` header whose array fits in the ``size`` bytes there are: NumPy allocates the
    array the header claims before reading it (a damaged shape: "Unable to allocate 393 TiB")."""
    version = np.lib.format.read_magic(stream)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(stream)
    else:
        shape, _, dtype = np.lib.format.read_array_header_2_0(stream)
    needed = math.prod(shape) * dtype.itemsize
    if any(n < 0 for n in shape) or needed > size - stream.tell():
        raise KeypointFileError(f"{path}: {where} claims a {dtype} array of shape {shape} ({needed} bytes) in {size} bytes; the file is damaged")


def _check_headers(path: Path) -> None:
    with open(path, "rb") as file:
        zipped = file.read(4) in (b"PK\x03\x04", b"PK\x05\x06")
        if not zipped:
            file.seek(0)
            _check_header(path, file, path.stat().st_size, "the header")
            return
    with zipfile.ZipFile(path) as archive:
        for member in archive.infolist():
            if member.filename.endswith(".npy"):
                with archive.open(member) as stream:
                    _check_header(path, stream, member.file_size, f"member {member.filename!r}")


def load_checked(path: Path, mmap_mode: Optional[str] = None):
    """``np.load`` (no pickles) after the headers are checked; a damaged file is a KeypointFileError."""
    try:
        _check_headers(path)
        return np.load(path, mmap_mode=mmap_mode, allow_pickle=False)
    except KeypointFileError:
        raise
    except _DAMAGED as error:
        raise KeypointFileError(f"{path}: not a readable NumPy file, or truncated ({type(error).__name__}: {error})") from error


def read_numpy(path: Path, individual: Individual) -> KeypointTable:
    loaded = load_checked(path)
    if isinstance(loaded, np.ndarray):
        return _table(path, {"keypoints": loaded}, individual)
    with loaded:
        keys = set(loaded.files)
        if "keypoints" not in keys:
            raise KeypointFileError(
                f"{path}: an .npz keypoint file needs a 'keypoints' array; it has {sorted(keys)} "
                f"(accepted keys: {list(NPZ_KEYS)})"
            )
        unknown = sorted(keys - set(NPZ_KEYS))
        if unknown:
            raise KeypointFileError(f"{path}: unknown arrays {unknown}; accepted keys: {list(NPZ_KEYS)}")
        try:
            arrays = {key: loaded[key] for key in keys}
        except _DAMAGED as error:
            raise KeypointFileError(f"{path}: a damaged array in the .npz ({type(error).__name__}: {error})") from error
    return _table(path, arrays, individual)


def _table(path: Path, arrays: dict, individual: Individual) -> KeypointTable:
    kp = arrays["keypoints"]
    if kp.dtype.kind not in "fiu":
        raise KeypointFileError(f"{path}: keypoints must be numbers, got dtype {kp.dtype}")
    kp = kp.astype(np.float64)
    if kp.ndim not in (3, 4) or kp.shape[-1] not in (2, 3):
        raise KeypointFileError(f"{path}: keypoints must be (T, K, 3|2) or (T, I, K, 3|2), got shape {kp.shape}")
    chosen_name = None
    confidence = arrays.get("confidence")
    if kp.ndim == 4:
        n_individuals = kp.shape[1]
        names_i = arrays.get("individuals")
        names_i = [f"individual_{i}" for i in range(n_individuals)] if names_i is None else [str(n) for n in np.asarray(names_i).reshape(-1)]
        if len(names_i) != n_individuals:
            raise KeypointFileError(f"{path}: {len(names_i)} individuals named for {n_individuals} in keypoints")
        i = choose_individual(path, names_i, individual, kind="individuals")
        kp = kp[:, i]
        if confidence is not None:
            if confidence.ndim != 3:
                raise KeypointFileError(f"{path}: confidence must be (T, I, K) with (T, I, K, _) keypoints, got {confidence.shape}")
            confidence = confidence[:, i]
        chosen_name = names_i[i] if n_individuals > 1 else None
    elif individual not in (None, 0, -1):
        raise KeypointFileError(f"{path}: one animal (keypoints (T, K, _)); individual={individual!r} cannot be chosen")
    t, k = kp.shape[:2]
    if kp.shape[-1] == 2:
        kp = np.concatenate([kp, np.full((t, k, 1), np.nan)], axis=-1)
    if confidence is not None:
        confidence = np.asarray(confidence, dtype=np.float64)
        if confidence.shape != (t, k):
            raise KeypointFileError(f"{path}: confidence has shape {confidence.shape}, expected {(t, k)}")
        kp[..., 2] = confidence
    names = arrays.get("names")
    if names is None:
        names = [f"keypoint_{j}" for j in range(k)]
    else:
        names = [str(n) for n in np.asarray(names).reshape(-1)]
    frames = arrays.get("frame_indices")
    frames = np.arange(t, dtype=np.int64) if frames is None else np.asarray(frames).reshape(-1)
    fps = arrays.get("fps")
    if fps is not None:
        fps = np.asarray(fps)
        if fps.size != 1 or fps.dtype.kind not in "fiu":
            raise KeypointFileError(f"{path}: fps must be one number, got {fps!r}")
        fps = float(fps.reshape(()))
    return KeypointTable(
        keypoints=kp,
        names=tuple(names),
        frame_indices=frames,
        fps=fps,
        source=str(path),
        format="numpy",
        individual=chosen_name,
    )

"""Helpers shared by the calibration readers: checked fields, unit conversion, unit inference."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Optional, Sequence, Union

import numpy as np

from armo.cameras import Camera
from armo.errors import ArmoError, CalibrationFileError, CalibrationFileNotFoundError

PathLike = Union[str, "os.PathLike[str]"]

#: Metres per unit of the length units a calibration file may use.
METRES_PER_UNIT = {"m": 1.0, "mm": 1e-3}

#: A rig whose median camera distance from the origin is at least this (in the file's unit) is
#: read as millimetres: laboratory rigs put cameras 0.1–5 m from their origin, i.e. 100–5000 mm.
MM_INFERENCE_THRESHOLD = 20.0


def existing_file(path: PathLike) -> Path:
    """``path`` as a :class:`Path`; :class:`CalibrationFileNotFoundError` if it is not a file."""
    file = Path(path)
    if not file.is_file():
        raise CalibrationFileNotFoundError(f"calibration file {str(file)!r} does not exist (or is not a file)")
    return file


def check_unit(unit: Optional[str], file: Path) -> Optional[str]:
    """``unit`` if it is ``None``, "m" or "mm"; else :class:`CalibrationFileError`."""
    if unit is not None and unit not in METRES_PER_UNIT:
        raise CalibrationFileError(f"{file}: unit must be 'm', 'mm' or None (infer), got {unit!r}")
    return unit


def field_array(file: Path, where: str, field: str, value: Any, shapes: Sequence[tuple[int, ...]]) -> np.ndarray:
    """``value`` as a finite float64 array of one of ``shapes``, else :class:`CalibrationFileError`
    naming the file, the table (``where``) and the field."""
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationFileError(f"{file}: {where}: {field} is not numeric, got {value!r}") from None
    if array.shape not in shapes:
        expected = " or ".join(str(s) for s in shapes)
        raise CalibrationFileError(f"{file}: {where}: {field} has shape {array.shape}, expected {expected}")
    if not np.all(np.isfinite(array)):
        raise CalibrationFileError(f"{file}: {where}: {field} must be finite, got {array.tolist()}")
    return array


def infer_unit(translations: np.ndarray, rotations: np.ndarray) -> str:
    """"mm" if the median camera distance from the origin is ≥ :data:`MM_INFERENCE_THRESHOLD`, else "m".

    Args:
        translations: (C, 3) world-to-camera translations, the file's unit.
        rotations: (C, 3, 3) world-to-camera rotations.
    """
    centres = -np.einsum("cji,cj->ci", rotations, translations)
    return "mm" if float(np.median(np.linalg.norm(centres, axis=1))) >= MM_INFERENCE_THRESHOLD else "m"


def make_camera(file: Path, where: str, **fields: Any) -> Camera:
    """A :class:`Camera`, with any error on its values re-raised naming the file and the table."""
    try:
        return Camera(**fields)
    except ArmoError as error:
        raise CalibrationFileError(f"{file}: {where}: {error}") from error

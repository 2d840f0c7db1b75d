"""Helpers shared by the calibration readers: checked fields, unit conversion, unit inference."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Optional, Sequence, Union

import numpy as np

from armo.cameras import Camera, _rotvec_from_rotation
from armo.errors import ArmoError, CalibrationFileError, CalibrationFileNotFoundError

PathLike = Union[str, "os.PathLike[str]"]

#: Metres per unit of the length units a calibration file may use.
METRES_PER_UNIT = {"m": 1.0, "mm": 1e-3}

#: A rig whose median camera distance from the origin is at least this (in the file's unit) is
#: read as millimetres: laboratory rigs put cameras 0.1–5 m from their origin, i.e. 100–5000 mm.
MM_INFERENCE_THRESHOLD = 20.0

#: Largest rotation angle and camera distance a file may hold: the core's limits on poses
#: (``MAX_ROTATION_RAD``, ``MAX_TRANSLATION_M`` in ``crates/armo-core/src/params.rs``).
MAX_ROTATION_RAD = 1e6
MAX_TRANSLATION_M = 1e6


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
    naming the file, the table (``where``) and the field. Text, booleans and dates are refused,
    not converted: ``"640"`` in a file is a mistake, not a number."""
    try:
        kind = np.asarray(value).dtype.kind
        array = np.array(value, dtype=np.float64) if kind in "iuf" or _plain_numbers(value) else None
    except (TypeError, ValueError, OverflowError, RecursionError):
        array = None
    if array is None:
        raise CalibrationFileError(f"{file}: {where}: {field} is not numeric, got {shown(value)}")
    if array.shape not in shapes:
        expected = " or ".join(str(s) for s in shapes)
        raise CalibrationFileError(f"{file}: {where}: {field} has shape {array.shape}, expected {expected}")
    if not np.all(np.isfinite(array)):
        raise CalibrationFileError(f"{file}: {where}: {field} must be finite, got {array.tolist()}")
    return array


def _plain_numbers(value: Any) -> bool:
    """Nested lists of ints and floats (not bools) too large for int64, which NumPy keeps as objects."""
    if isinstance(value, (list, tuple)):
        return all(_plain_numbers(v) for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def shown(value: Any, limit: int = 120) -> str:
    """``repr(value)``, cut to ``limit`` characters (a corrupt file can hold megabytes)."""
    try:
        text = repr(value)
    except RecursionError:
        return f"a {type(value).__name__} nested too deeply to show"
    return text if len(text) <= limit else text[:limit] + "..."


def size_px(file: Path, where: str, field: str, value: Any) -> tuple[float, float]:
    """(width, height) from the file: two finite numbers below 2**31, else :class:`CalibrationFileError`;
    :class:`Camera` then requires positive integers (``1e300 == int(1e300)`` would pass it)."""
    width, height = field_array(file, where, field, value, [(2,)])
    if max(abs(width), abs(height)) >= 2**31:
        raise CalibrationFileError(f"{file}: {where}: {field} must be below 2**31 pixels, got {shown(value)}")
    return (width, height)


def infer_unit(translations: np.ndarray, rotations: np.ndarray) -> str:
    """"mm" if the median camera distance from the origin is ≥ :data:`MM_INFERENCE_THRESHOLD`, else "m".

    Args:
        translations: (C, 3) world-to-camera translations, the file's unit.
        rotations: (C, 3, 3) world-to-camera rotations.
    """
    with np.errstate(over="ignore", invalid="ignore"):  # a 1e300 translation is refused later, by name
        centres = -np.einsum("cji,cj->ci", rotations, translations)
        distance = float(np.median(np.linalg.norm(centres, axis=1)))
    return "mm" if distance >= MM_INFERENCE_THRESHOLD else "m"


def make_camera(file: Path, where: str, **fields: Any) -> Camera:
    """A :class:`Camera`, with any error on its values re-raised naming the file and the table.

    Rotations beyond :data:`MAX_ROTATION_RAD` and translations beyond :data:`MAX_TRANSLATION_M`
    are refused as the core refuses poses beyond them: no rig is that far, and a rotation vector
    of 1e300 rad has no meaningful angle (``sin`` of its norm is a math domain error)."""
    rotvec = np.asarray(fields["rotvec_camera_from_world"], dtype=np.float64)
    translation = np.asarray(fields["translation_camera_from_world_m"], dtype=np.float64)
    check_rotvec(file, where, "rotation", rotvec)
    with np.errstate(over="ignore"):
        distance = float(np.linalg.norm(translation))
    if not distance <= MAX_TRANSLATION_M:
        raise CalibrationFileError(
            f"{file}: {where}: translation {translation.tolist()} m is beyond {MAX_TRANSLATION_M:g} m from the origin; "
            "is the file (or the unit= given) right?"
        )
    try:
        return Camera(**fields)
    except ArmoError as error:
        raise CalibrationFileError(f"{file}: {where}: {error}") from error


def rotvec_from_matrix(file: Path, where: str, matrix: np.ndarray, name: str) -> np.ndarray:
    """The rotation vector of a (3, 3) rotation matrix from a file; :class:`CalibrationFileError`
    naming the file and the table if it is not a rotation."""
    try:
        with np.errstate(over="ignore", invalid="ignore"):  # a matrix of 1e300 is refused, not warned about
            return _rotvec_from_rotation(matrix, name)
    except ArmoError as error:
        raise CalibrationFileError(f"{file}: {where}: {error}") from error


def check_rotvec(file: Path, where: str, field: str, rotvec: np.ndarray) -> np.ndarray:
    """``rotvec`` (3,) radians if its angle is at most :data:`MAX_ROTATION_RAD`, else :class:`CalibrationFileError`."""
    with np.errstate(over="ignore"):
        angle = float(np.linalg.norm(rotvec))
    if not angle <= MAX_ROTATION_RAD:
        raise CalibrationFileError(
            f"{file}: {where}: {field} {rotvec.tolist()} is an angle of {angle:g} rad; a rotation vector must stay within {MAX_ROTATION_RAD:g} rad"
        )
    return rotvec

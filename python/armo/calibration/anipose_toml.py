"""Anipose / aniposelib ``calibration.toml``: one table per camera, then ``[metadata]``.

Each camera table holds ``name``, ``size`` ([width, height], pixels), ``matrix`` (3×3 K, pixels),
``distortions`` (``k1 k2 p1 p2 k3``, OpenCV's order; 4, 5 or 8 values), ``rotation`` (Rodrigues
vector or 3×3 matrix, world to camera) and ``translation`` (world to camera, in the calibration's
length unit, which the file does not state).

Units: ``unit="m"`` or ``"mm"`` says what the translations are in. ``unit=None`` (default) takes
``[metadata] translation_unit`` where the file has one (armo writes it), else infers: the median
distance of the camera centres ``-Rᵀ t`` from the origin is ≥ 20 → millimetres (laboratory rigs
put cameras 0.1–5 m from their origin: 100–5000 in mm, below 5 in m). The returned group is in
metres and records ``metadata["source_unit"]`` (also :attr:`CameraGroup.source_unit`) and
``metadata["unit_inferred"]``.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any, Optional

import numpy as np

from armo.calibration._common import (
    METRES_PER_UNIT,
    PathLike,
    check_rotvec,
    check_unit,
    existing_file,
    field_array,
    infer_unit,
    make_camera,
    rotvec_from_matrix,
    shown,
    size_px,
)
from armo.cameras import CameraGroup, _rotation_from_rotvec
from armo.errors import ArmoError, CalibrationFileError

__all__ = ["read_anipose_toml", "write_anipose_toml"]

_FIELDS = ("size", "matrix", "distortions", "rotation", "translation")


#: ``[cam_<i>]`` tables sort by ``i``: ASCII digits only (``str.isdigit`` takes "²", which ``int``
#: refuses), and few enough that ``int`` reads them.
_NUMBERED = re.compile(r"cam_([0-9]{1,18})")


def _camera_tables(file: Path, document: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """The camera tables in order: ``cam_<i>`` by ``i``, then other tables in file order."""
    tables = [(k, v) for k, v in document.items() if k != "metadata"]
    for key, table in tables:
        if not isinstance(table, dict):
            raise CalibrationFileError(f"{file}: top-level key {key!r} is not a camera table (got {shown(table)})")
    numbered = sorted((int(m.group(1)), k, v) for k, v in tables if (m := _NUMBERED.fullmatch(k)))
    others = [(k, v) for k, v in tables if not _NUMBERED.fullmatch(k)]
    ordered = [(k, v) for _, k, v in numbered] + others
    if not ordered:
        raise CalibrationFileError(f"{file}: no camera tables (expected [cam_0], [cam_1], ...)")
    return ordered


def _name(file: Path, where: str, table: dict[str, Any], key: str) -> str:
    """The camera's ``name`` (text, or a number as aniposelib allows), else the table's key."""
    name = table.get("name", key)
    if isinstance(name, bool) or not isinstance(name, (str, int)):
        raise CalibrationFileError(f"{file}: {where}: name must be text, got {shown(name)}")
    return str(name)


def read_anipose_toml(path: PathLike, *, unit: Optional[str] = None) -> CameraGroup:
    """Reads an Anipose ``calibration.toml`` (see the module doc for units).

    Args:
        path: the file.
        unit: "m", "mm" or ``None`` (the file's ``translation_unit``, else inferred).

    Returns:
        The :class:`CameraGroup`, metres; ``metadata`` holds ``source_path``, ``source_unit``,
        ``unit_inferred`` and the file's own ``[metadata]`` as ``file_metadata``.

    Raises:
        CalibrationFileNotFoundError: no such file.
        CalibrationFileError: bad TOML, a table without a field, a field of the wrong shape or
            NaN (the message names the file, the table and the field).
    """
    file = existing_file(path)
    check_unit(unit, file)
    try:
        document = tomllib.loads(file.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise CalibrationFileError(f"{file}: not valid TOML: {error}") from None
    except RecursionError:  # tomllib parses nested arrays recursively
        raise CalibrationFileError(f"{file}: not valid TOML: arrays or tables nested too deeply for Python's parser") from None
    file_metadata = document.get("metadata", {})
    if not isinstance(file_metadata, dict):
        raise CalibrationFileError(f"{file}: [metadata] must be a table, got {shown(file_metadata)}")
    parsed = []
    for key, table in _camera_tables(file, document):
        where = f"[{key}]"
        missing = [f for f in _FIELDS if f not in table]
        if missing:
            raise CalibrationFileError(f"{file}: {where} lacks {', '.join(missing)} (needs {', '.join(_FIELDS)})")
        name = _name(file, where, table, key)
        size = size_px(file, where, "size", table["size"])
        rotation = field_array(file, where, "rotation", table["rotation"], [(3,), (3, 3)])
        if rotation.shape == (3, 3):
            rotation = rotvec_from_matrix(file, where, rotation, name)
        check_rotvec(file, where, "rotation", rotation)  # before infer_unit turns it into a matrix
        parsed.append(
            {
                "where": where,
                "name": name,
                "size": size,
                "matrix": field_array(file, where, "matrix", table["matrix"], [(3, 3)]),
                "distortions": field_array(file, where, "distortions", table["distortions"], [(4,), (5,), (8,)]),
                "rotvec": rotation,
                "translation": field_array(file, where, "translation", table["translation"], [(3,)]),
            }
        )
    inferred = False
    if unit is None:
        stated = file_metadata.get("translation_unit")
        if stated is not None:
            if not isinstance(stated, str) or stated not in METRES_PER_UNIT:
                raise CalibrationFileError(f"{file}: [metadata] translation_unit must be 'm' or 'mm', got {shown(stated)}")
            unit = str(stated)
        else:
            rotations = np.stack([_rotation_from_rotvec(p["rotvec"]) for p in parsed])
            unit = infer_unit(np.stack([p["translation"] for p in parsed]), rotations)
            inferred = True
    scale = METRES_PER_UNIT[unit]
    cameras = [
        make_camera(
            file,
            p["where"],
            name=p["name"],
            image_size_px=p["size"],
            matrix=p["matrix"],
            distortion=p["distortions"],
            rotvec_camera_from_world=p["rotvec"],
            translation_camera_from_world_m=p["translation"] * scale,
        )
        for p in parsed
    ]
    metadata = {
        "source_path": str(file),
        "source_format": "anipose_toml",
        "source_unit": unit,
        "unit_inferred": inferred,
        "file_metadata": dict(file_metadata),
    }
    try:
        return CameraGroup(cameras, metadata=metadata)
    except ArmoError as error:
        raise CalibrationFileError(f"{file}: {error}") from error


def write_anipose_toml(group: CameraGroup, path: PathLike, *, unit: str = "m") -> None:
    """Writes ``group`` as an Anipose ``calibration.toml`` that aniposelib reads.

    Args:
        group: the cameras (metres inside armo).
        path: the file to write (overwritten).
        unit: "m" (default) or "mm": the unit of the written translations, stated in
            ``[metadata] translation_unit`` (aniposelib ignores the key).
    """
    import tomli_w

    file = Path(path)
    check_unit(unit, file)
    if unit is None:
        raise CalibrationFileError(f"{file}: unit must be 'm' or 'mm' when writing, got None")
    scale = 1.0 / METRES_PER_UNIT[unit]
    document: dict[str, Any] = {}
    for i, camera in enumerate(group):
        distortion = camera.distortion if np.any(camera.distortion[5:]) else camera.distortion[:5]
        document[f"cam_{i}"] = {
            "name": camera.name,
            "size": list(camera.image_size_px),
            "matrix": camera.matrix.tolist(),
            "distortions": distortion.tolist(),
            "rotation": camera.rotvec_camera_from_world.tolist(),
            "translation": (camera.translation_camera_from_world_m * scale).tolist(),
        }
    metadata: dict[str, Any] = {"translation_unit": unit}
    error = group.metadata.get("reprojection_error_px")
    if error is not None:
        metadata["error"] = float(error)
    document["metadata"] = metadata
    file.write_text(tomli_w.dumps(document), encoding="utf-8")

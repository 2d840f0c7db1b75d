"""Exports of fitted results to the formats labs use (see docs/exports.md).

- :func:`to_nwb`: NWB with ndx-pose (3D keypoints and joints, the 2D inputs if asked).
- :func:`to_movement`: a ``movement`` poses dataset (xarray); :func:`to_movement_netcdf` saves it.
- :func:`to_csv`: joint positions and joint angles per frame.
- :func:`to_gltf_animation`: the posed mesh as an animated ``.glb`` (Blender, three.js...).
- :func:`to_obj`: the posed mesh as one OBJ file per frame.
- :func:`export`: any of them by format name (``armo-fit export``).

Every exporter takes an :class:`armo.results.results.Results`, reads it in chunks of frames
where the format allows, creates the output's parent folders and replaces an existing file only
once the new one is complete. ``pynwb``, ``ndx-pose``, ``movement`` and ``xarray`` are imported
when used (``pip install "armo[io]"``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional, Union

from armo.exports._common import ExportError, ExportWriteError, MissingDependencyError
from armo.exports.csv_tables import to_csv
from armo.exports.gltf_animation import to_gltf_animation
from armo.exports.movement_xarray import to_movement, to_movement_netcdf
from armo.exports.nwb import to_nwb
from armo.exports.obj_meshes import to_obj

if TYPE_CHECKING:
    from armo.results.results import Results

__all__ = [
    "FORMATS",
    "ExportError",
    "ExportWriteError",
    "MissingDependencyError",
    "export",
    "format_from_path",
    "to_csv",
    "to_gltf_animation",
    "to_movement",
    "to_movement_netcdf",
    "to_nwb",
    "to_obj",
]

#: Format name → (exporter, default file suffix; "" for a folder).
FORMATS = {
    "nwb": (to_nwb, ".nwb"),
    "movement": (to_movement_netcdf, ".nc"),
    "csv": (to_csv, ".csv"),
    "gltf": (to_gltf_animation, ".glb"),
    "obj": (to_obj, ""),
}

_ALIASES = {"glb": "gltf", "netcdf": "movement", "nc": "movement", "xarray": "movement"}
_SUFFIXES = {".nwb": "nwb", ".nc": "movement", ".csv": "csv", ".glb": "gltf"}


def format_from_path(path: Union[str, "os.PathLike[str]"]) -> str:
    """The format a path's suffix names (``.nwb``, ``.nc``, ``.csv``, ``.glb``; no suffix: OBJ folder)."""
    suffix = Path(path).suffix.lower()
    if suffix in _SUFFIXES:
        return _SUFFIXES[suffix]
    if suffix == "":
        return "obj"
    raise ExportError(
        f"cannot tell the export format of {os.fspath(path)} from its suffix {suffix!r}; "
        f"use one of {sorted(_SUFFIXES)} or name the format ({', '.join(FORMATS)})"
    )


def export(results: "Results", path: Union[str, "os.PathLike[str]"], format: Optional[str] = None, **options: Any) -> Any:
    """Exports ``results`` to ``path`` in ``format`` ("nwb", "movement" (netCDF), "csv", "gltf"
    (animated .glb) or "obj" (a folder of OBJ files); None: from the path's suffix).

    ``options`` go to the format's exporter (e.g. ``include_2d=True`` for NWB, ``what="joints"``
    for movement, ``frames=slice(0, 600)`` for any). Returns what the exporter returns (the
    path written, or the OBJ paths).
    """
    name = format_from_path(path) if format is None else _ALIASES.get(format.lower(), format.lower())
    if name not in FORMATS:
        raise ExportError(f"unknown export format {format!r}; formats are {', '.join(FORMATS)}")
    exporter, _ = FORMATS[name]
    return exporter(results, path, **options)

"""DANNCE / Label3D camera parameters in MATLAB ``.mat`` files (read with ``scipy.io``).

Label3D (``Label3D.m``, ``loadcamParams``: github.com/diegoaldarondo/Label3D) takes one struct per
camera with fields ``K``, ``RDistort``, ``TDistort``, ``r``, ``t`` and builds MATLAB's
``cameraParameters('IntrinsicMatrix', K, 'RadialDistortion', RDistort, 'TangentialDistortion',
TDistort, ...)``; DANNCE's ``*_dannce.mat`` / ``*_Label3D_dannce.mat`` store them as ``params``, a
C×1 cell (or struct) array, with ``camnames``. MATLAB's conventions, all converted here:

- row vectors: ``[u v 1] ∝ [x_d y_d 1] K`` with ``K = [fx 0 0; s fy 0; cx cy 1]`` (the transpose
  of OpenCV's), so armo's matrix is ``Kᵀ`` and the skew ``s`` is kept;
- ``p_cam = p_world r + t`` (row vectors), so armo's rotation is ``rᵀ`` and its translation ``t``;
- ``t`` in millimetres (DANNCE's unit; ``unit=`` overrides) → metres;
- ``RDistort`` = ``k1 k2 [k3]``, ``TDistort`` = ``p1 p2``, the same polynomial as OpenCV's;
- pixel coordinates are 1-based (the centre of the top-left pixel is (1, 1)); armo's, like
  OpenCV's, are 0-based, so ``one_based_pixels=True`` (default) moves the principal point by −1:
  armo's pixel + 1 = Label3D's pixel.

The file stores no image size: pass ``image_size_px`` (one (width, height) or one per camera).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Sequence, Union

import numpy as np

from armo.calibration._common import METRES_PER_UNIT, PathLike, check_unit, existing_file, field_array, make_camera, rotvec_from_matrix
from armo.calibration.mat5_check import load_mat5
from armo.cameras import Camera, CameraGroup
from armo.errors import CalibrationFileError

__all__ = ["read_label3d_mat"]

_FIELDS = ("K", "RDistort", "TDistort", "r", "t")
#: The variables read: the cameras (or one camera's fields at top level) and their names.
_VARIABLES = ("params", "camnames") + _FIELDS


def _structs(file: Path, contents: dict[str, Any]) -> list[Any]:
    """The per-camera structs: ``params`` (cell or struct array), else top-level fields (one camera)."""
    if "params" in contents:
        params = np.asarray(contents["params"], dtype=object).reshape(-1)
        structs = []
        for item in params:
            while isinstance(item, np.ndarray) and item.dtype == object and item.size == 1:
                item = item.reshape(-1)[0]
            structs.append(item)
        return structs
    if all(f in contents for f in _FIELDS):
        return [contents]
    raise CalibrationFileError(f"{file}: lacks params (a cell array of structs with {', '.join(_FIELDS)})")


def _field(file: Path, where: str, struct: Any, name: str) -> Any:
    if isinstance(struct, dict):
        if name not in struct:
            raise CalibrationFileError(f"{file}: {where} lacks {name} (needs {', '.join(_FIELDS)})")
        return struct[name]
    if isinstance(struct, np.ndarray) and struct.dtype.names is not None:
        if name not in struct.dtype.names:
            raise CalibrationFileError(f"{file}: {where} lacks {name} (needs {', '.join(_FIELDS)})")
        value = struct[name]
        while isinstance(value, np.ndarray) and value.dtype == object and value.size == 1:
            value = value.reshape(-1)[0]
        return value
    if hasattr(struct, "_fieldnames"):  # scipy's mat_struct
        if name not in struct._fieldnames:
            raise CalibrationFileError(f"{file}: {where} lacks {name} (needs {', '.join(_FIELDS)})")
        return getattr(struct, name)
    raise CalibrationFileError(f"{file}: {where} is not a struct with {', '.join(_FIELDS)}, got {type(struct).__name__}")


def _names(file: Path, contents: dict[str, Any], count: int, names: Optional[Sequence[str]]) -> list[str]:
    if names is not None:
        if len(names) != count:
            raise CalibrationFileError(f"{file}: {count} cameras but {len(names)} names given")
        return [str(n) for n in names]
    if "camnames" in contents:
        found = [str(np.asarray(n).reshape(-1)[0]) if np.asarray(n).size else "" for n in np.asarray(contents["camnames"], dtype=object).reshape(-1)]
        if len(found) == count and all(found):
            return found
    return [f"Camera{i + 1}" for i in range(count)]


def read_label3d_mat(
    path: PathLike,
    *,
    image_size_px: Union[tuple[int, int], Sequence[tuple[int, int]], None] = None,
    names: Optional[Sequence[str]] = None,
    unit: str = "mm",
    one_based_pixels: bool = True,
) -> CameraGroup:
    """Reads DANNCE/Label3D camera parameters (see the module doc for the conventions).

    Args:
        path: the ``.mat`` file (``params`` cell/struct array, or one camera's fields at top level).
        image_size_px: (width, height), or one per camera; required (the file has none).
        names: camera names (default: ``camnames`` if stored, else Camera1, Camera2, ...).
        unit: the unit of ``t``: "mm" (DANNCE's, default) or "m".
        one_based_pixels: ``K`` uses MATLAB's 1-based pixels (convert to 0-based).

    Returns:
        A :class:`CameraGroup`, metres, 0-based pixels; ``metadata`` records ``source_unit`` and
        ``pixel_origin``.
    """
    file = existing_file(path)
    check_unit(unit, file)
    if unit is None:
        raise CalibrationFileError(f"{file}: unit must be 'mm' or 'm', got None")
    # corrupt files crash scipy's reader: load_mat5 checks them first (see mat5_check)
    contents = load_mat5(file, _VARIABLES, squeeze_me=False, struct_as_record=True)
    structs = _structs(file, contents)
    if image_size_px is None:
        raise CalibrationFileError(f"{file}: a Label3D .mat stores no image size; pass image_size_px=(width, height)")
    sizes = np.asarray(image_size_px)
    sizes = np.broadcast_to(sizes, (len(structs), 2)) if sizes.shape == (2,) else sizes
    if sizes.shape != (len(structs), 2):
        raise CalibrationFileError(f"{file}: image_size_px must be (width, height) or {len(structs)} of them, got shape {sizes.shape}")
    camera_names = _names(file, contents, len(structs), names)
    cameras: list[Camera] = []
    for i, struct in enumerate(structs):
        where = f"params{{{i + 1}}}"
        k_matlab = field_array(file, where, "K", _field(file, where, struct, "K"), [(3, 3)])
        radial = field_array(file, where, "RDistort", np.reshape(_field(file, where, struct, "RDistort"), -1), [(2,), (3,)])
        tangential = field_array(file, where, "TDistort", np.reshape(_field(file, where, struct, "TDistort"), -1), [(2,)])
        r_matlab = field_array(file, where, "r", _field(file, where, struct, "r"), [(3, 3)])
        t = field_array(file, where, "t", np.reshape(_field(file, where, struct, "t"), -1), [(3,)])
        if k_matlab[0, 1] != 0 or k_matlab[0, 2] != 0 or k_matlab[1, 2] != 0 or k_matlab[2, 2] != 1:
            raise CalibrationFileError(
                f"{file}: {where}: K must be MATLAB's [fx 0 0; s fy 0; cx cy 1] (the transpose of OpenCV's), got {k_matlab.tolist()}"
            )
        matrix = k_matlab.T.copy()
        if one_based_pixels:
            matrix[0, 2] -= 1.0
            matrix[1, 2] -= 1.0
        k3 = radial[2] if radial.shape[0] == 3 else 0.0
        rotvec = rotvec_from_matrix(file, f"{where}: r", r_matlab.T, camera_names[i])
        cameras.append(
            make_camera(
                file,
                where,
                name=camera_names[i],
                image_size_px=(int(sizes[i][0]), int(sizes[i][1])),
                matrix=matrix,
                distortion=[radial[0], radial[1], tangential[0], tangential[1], k3],
                rotvec_camera_from_world=rotvec,
                translation_camera_from_world_m=t * METRES_PER_UNIT[unit],
            )
        )
    metadata = {
        "source_path": str(file),
        "source_format": "label3d_mat",
        "source_unit": unit,
        "unit_inferred": False,
        "pixel_origin": "one_based" if one_based_pixels else "zero_based",
    }
    return CameraGroup(cameras, metadata=metadata)

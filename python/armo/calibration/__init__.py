"""Calibration files and calibrating a rig.

Readers and writers (everything inside armo is in metres; each reader records the source's
unit in ``CameraGroup.metadata["source_unit"]``):

- :func:`read_anipose_toml` / :func:`write_anipose_toml`: Anipose/aniposelib ``calibration.toml``;
- :func:`read_opencv_intrinsics`, :func:`read_opencv_stereo`, :func:`write_opencv_stereo`: OpenCV
  FileStorage YAML/XML;
- :func:`read_label3d_mat`: DANNCE/Label3D ``.mat`` camera parameters;
- :func:`load_calibration` / :func:`save_calibration`: dispatch by extension (what
  ``CameraGroup.load`` / ``CameraGroup.save`` call).

Calibrating (``armo-fit calibrate``): :mod:`armo.calibration.boards` (chessboard and ChArUco
boards, corner detection) and :func:`armo.calibration.calibrate.calibrate_cameras` (per-camera
intrinsics, then a bundle adjustment over all cameras and board poses);
:func:`refine_with_detections` (:mod:`armo.calibration.bundle_points`) refines a rig's extrinsics
on keypoint detections.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from armo.calibration._common import PathLike, existing_file
from armo.calibration.bundle_points import RefinementReport, refine_with_detections
from armo.calibration.anipose_toml import read_anipose_toml, write_anipose_toml
from armo.calibration.dannce_mat import read_label3d_mat
from armo.calibration.opencv_storage import read_opencv_intrinsics, read_opencv_stereo, write_opencv_stereo
from armo.cameras import CameraGroup
from armo.errors import CalibrationFileError

__all__ = [
    "load_calibration",
    "save_calibration",
    "read_anipose_toml",
    "write_anipose_toml",
    "read_opencv_intrinsics",
    "read_opencv_stereo",
    "write_opencv_stereo",
    "read_label3d_mat",
    "refine_with_detections",
    "RefinementReport",
]


def load_calibration(path: PathLike, **options: Any) -> CameraGroup:
    """Reads a calibration by its extension: ``.toml`` (Anipose), ``.yml``/``.yaml``/``.xml``
    (OpenCV stereo pair, or one camera's intrinsics if the file has ``camera_matrix``), ``.mat``
    (DANNCE/Label3D), ``.bag``/``.db3`` (a RealSense recording: its IR imagers, world = the
    depth sensor's frame). ``options`` go to the reader (``unit=``, ``image_size_px=``...)."""
    file = existing_file(path)
    suffix = file.suffix.lower()
    if suffix == ".toml":
        return read_anipose_toml(file, **options)
    if suffix in (".yml", ".yaml", ".xml"):
        head = file.read_text(encoding="utf-8", errors="replace")
        if "camera_matrix" in head and "M1" not in head:
            camera = read_opencv_intrinsics(file, **options)
            return CameraGroup([camera], metadata={"source_path": str(file), "source_format": "opencv_intrinsics"})
        return read_opencv_stereo(file, **options)
    if suffix == ".mat":
        return read_label3d_mat(file, **options)
    if suffix in (".bag", ".db3"):
        from armo.realsense import Recording

        with Recording(file) as recording:
            return recording.camera_group()
    raise CalibrationFileError(
        f"{file}: unknown calibration format {suffix!r}; expected .toml, .yml, .yaml, .xml, .mat, .bag or .db3"
    )


def save_calibration(group: CameraGroup, path: PathLike, **options: Any) -> None:
    """Writes ``group``: ``.toml`` as Anipose's ``calibration.toml``, ``.yml``/``.yaml``/``.xml``
    as an OpenCV stereo file (two cameras). ``options``: ``unit="m"`` or ``"mm"``."""
    file = Path(path)
    suffix = file.suffix.lower()
    if suffix == ".toml":
        write_anipose_toml(group, file, **options)
    elif suffix in (".yml", ".yaml", ".xml"):
        write_opencv_stereo(group, file, **options)
    else:
        raise CalibrationFileError(f"{file}: cannot write {suffix!r}; use .toml (Anipose) or .yml/.xml (OpenCV stereo)")

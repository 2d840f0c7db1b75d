"""OpenCV FileStorage calibrations (YAML or XML, read and written with ``cv2.FileStorage``).

Two layouts are read:

- one camera's intrinsics, as OpenCV's ``calibration.cpp`` sample writes them:
  ``camera_matrix`` (3×3), ``distortion_coefficients`` (4, 5, 8, 12 or 14 values; the first 8
  are kept, the rest must be 0), ``image_width``, ``image_height``;
- a stereo pair, named as ``cv2.stereoCalibrate`` returns them (and the ``stereo_calib.cpp``
  sample stores them): ``M1``, ``D1``, ``M2``, ``D2`` (intrinsics) and ``R``, ``T`` (camera 2
  from camera 1: ``p_2 = R p_1 + T``), in one file or split into ``intrinsics.yml`` and
  ``extrinsics.yml``. Camera 1 defines the world frame.

``T`` is in the unit of the board's object points, which the file does not state: ``unit=None``
infers it as :mod:`armo.calibration.anipose_toml` does (a baseline of 20 or more → millimetres),
and the group records ``source_unit``.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Optional, Sequence

import numpy as np

from armo.calibration._common import (
    METRES_PER_UNIT,
    MM_INFERENCE_THRESHOLD,
    PathLike,
    check_unit,
    existing_file,
    field_array,
    make_camera,
    rotvec_from_matrix,
    size_px,
)
from armo.cameras import Camera, CameraGroup
from armo.errors import CalibrationFileError

__all__ = ["read_opencv_intrinsics", "read_opencv_stereo", "write_opencv_stereo"]


def _opencv_message(error: BaseException) -> str:
    """What OpenCV said, without its source path: OpenCV 5 raises ``SystemError`` from the
    ``cv2.FileStorage`` constructor with the ``cv2.error`` chained, and ``cv2.error`` elsewhere."""
    cause = (error.__cause__ or error.__context__) if isinstance(error, SystemError) else error
    text = str(cause if cause is not None else error).strip()
    return text.split(" error: ", 1)[-1]


@contextmanager
def _opencv_errors(file: Path, what: str) -> Iterator[None]:
    """Re-raises OpenCV's errors while ``what`` is read as a :class:`CalibrationFileError`."""
    import cv2

    try:
        yield
    except (cv2.error, SystemError) as error:
        raise CalibrationFileError(f"{file}: OpenCV cannot read {what}: {_opencv_message(error)}") from None


def _open(file: Path) -> Any:
    import cv2

    with _opencv_errors(file, "it as a FileStorage file (YAML/XML)"):
        storage = cv2.FileStorage(str(file), cv2.FILE_STORAGE_READ)
    if not storage.isOpened():
        raise CalibrationFileError(f"{file}: OpenCV could not open it as a FileStorage file (YAML/XML)")
    return storage


def _matrix(file: Path, storage: Any, keys: Sequence[str], shapes: Sequence[tuple[int, ...]]) -> Optional[np.ndarray]:
    """The first of ``keys`` present, checked; ``None`` if none is present."""
    for key in keys:
        with _opencv_errors(file, key):
            node = storage.getNode(key)
            if node.empty():
                continue
            value = node.mat()
        if value is None:
            raise CalibrationFileError(f"{file}: {key} is not an opencv-matrix")
        value = np.asarray(value, dtype=np.float64)
        if len(shapes) and shapes[0] and len(shapes[0]) == 1:
            value = value.reshape(-1)
        return field_array(file, "FileStorage", key, value, shapes)
    return None


def _required(file: Path, storage: Any, keys: Sequence[str], shapes: Sequence[tuple[int, ...]]) -> np.ndarray:
    value = _matrix(file, storage, keys, shapes)
    if value is None:
        raise CalibrationFileError(f"{file}: lacks {' / '.join(keys)}")
    return value


def _distortion(file: Path, storage: Any, keys: Sequence[str]) -> np.ndarray:
    values = _required(file, storage, keys, [(4,), (5,), (8,), (12,), (14,)])
    if np.any(values[8:]):
        raise CalibrationFileError(
            f"{file}: {keys[0]} has non-zero thin-prism/tilt terms {values[8:].tolist()}; armo's model has 8 (k1 k2 p1 p2 k3 k4 k5 k6)"
        )
    return values[:8]


def _image_size(file: Path, storage: Any, image_size_px: Optional[tuple[int, int]]) -> tuple[float, float]:
    """(width, height): ``image_size_px``, else the file's (:class:`Camera` checks they are whole)."""
    if image_size_px is not None:
        return (int(image_size_px[0]), int(image_size_px[1]))
    with _opencv_errors(file, "image_width / image_height / imageSize"):
        width, height = storage.getNode("image_width"), storage.getNode("image_height")
        if not width.empty() and not height.empty():
            return size_px(file, "FileStorage", "image_width / image_height", [width.real(), height.real()])
        size = storage.getNode("imageSize")
        if not size.empty():
            value = size.mat() if size.isMap() else np.array([size.at(i).real() for i in range(min(size.size(), 3))])
            if value is not None and np.asarray(value).size == 2:
                return size_px(file, "FileStorage", "imageSize", np.asarray(value).reshape(-1))
    raise CalibrationFileError(f"{file}: lacks image_width / image_height (or imageSize); pass image_size_px=(width, height)")


def read_opencv_intrinsics(
    path: PathLike, *, name: Optional[str] = None, image_size_px: Optional[tuple[int, int]] = None
) -> Camera:
    """One camera's intrinsics (``camera_matrix``, ``distortion_coefficients``), at the world origin.

    Args:
        path: a ``.yml``/``.yaml``/``.xml`` file.
        name: the camera's name (default: the file's stem).
        image_size_px: (width, height) where the file lacks ``image_width``/``image_height``.
    """
    file = existing_file(path)
    storage = _open(file)
    try:
        matrix = _required(file, storage, ("camera_matrix", "cameraMatrix", "K"), [(3, 3)])
        distortion = _distortion(file, storage, ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D"))
        size = _image_size(file, storage, image_size_px)
    finally:
        storage.release()
    return make_camera(
        file,
        "FileStorage",
        name=name or file.stem,
        image_size_px=size,
        matrix=matrix,
        distortion=distortion,
        rotvec_camera_from_world=np.zeros(3),
        translation_camera_from_world_m=np.zeros(3),
    )


def read_opencv_stereo(
    path: PathLike,
    *,
    extrinsics_path: Optional[PathLike] = None,
    unit: Optional[str] = None,
    names: Sequence[str] = ("left", "right"),
    image_size_px: Optional[tuple[int, int]] = None,
) -> CameraGroup:
    """A stereo pair written by OpenCV (``M1 D1 M2 D2 R T``), camera 1 at the world origin.

    Args:
        path: the file with ``M1, D1, M2, D2`` (and ``R, T`` unless ``extrinsics_path`` is given).
        extrinsics_path: a second file with ``R, T`` (``stereo_calib.cpp`` writes two).
        unit: the unit of ``T``: "m", "mm" or ``None`` (infer; see the module doc).
        names: the two cameras' names.
        image_size_px: (width, height) where the file lacks ``image_width``/``image_height``.

    Returns:
        A :class:`CameraGroup` of two cameras, metres, ``metadata["source_unit"]`` set.
    """
    file = existing_file(path)
    check_unit(unit, file)
    if len(names) != 2:
        raise CalibrationFileError(f"{file}: names must be two camera names, got {list(names)}")
    storage = _open(file)
    try:
        m1 = _required(file, storage, ("M1", "cameraMatrix1", "K1"), [(3, 3)])
        d1 = _distortion(file, storage, ("D1", "distCoeffs1"))
        m2 = _required(file, storage, ("M2", "cameraMatrix2", "K2"), [(3, 3)])
        d2 = _distortion(file, storage, ("D2", "distCoeffs2"))
        size = _image_size(file, storage, image_size_px)
        extrinsics_file, extrinsics = file, storage
        if extrinsics_path is not None:
            extrinsics_file = existing_file(extrinsics_path)
            extrinsics = _open(extrinsics_file)
        try:
            rotation = _required(extrinsics_file, extrinsics, ("R",), [(3, 3), (3,)])
            translation = _required(extrinsics_file, extrinsics, ("T",), [(3,)])
        finally:
            if extrinsics is not storage:
                extrinsics.release()
    finally:
        storage.release()
    if rotation.shape == (3, 3):
        rotation = rotvec_from_matrix(extrinsics_file, "R", rotation, names[1])
    inferred = unit is None
    if unit is None:
        unit = "mm" if float(np.linalg.norm(translation)) >= MM_INFERENCE_THRESHOLD else "m"
    cameras = [
        make_camera(file, "M1/D1", name=names[0], image_size_px=size, matrix=m1, distortion=d1,
                    rotvec_camera_from_world=np.zeros(3), translation_camera_from_world_m=np.zeros(3)),
        make_camera(file, "M2/D2/R/T", name=names[1], image_size_px=size, matrix=m2, distortion=d2,
                    rotvec_camera_from_world=rotation,
                    translation_camera_from_world_m=translation * METRES_PER_UNIT[unit]),
    ]
    metadata = {"source_path": str(file), "source_format": "opencv_stereo", "source_unit": unit, "unit_inferred": inferred}
    return CameraGroup(cameras, metadata=metadata)


def write_opencv_stereo(group: CameraGroup, path: PathLike, *, unit: str = "m") -> None:
    """Writes a two-camera group as ``M1 D1 M2 D2 R T`` (``p_2 = R p_1 + T``, ``T`` in ``unit``)
    with ``image_width``/``image_height``; the format is chosen by the extension (.yml, .xml)."""
    import cv2

    file = Path(path)
    if len(group) != 2:
        raise CalibrationFileError(f"{file}: a stereo file holds two cameras, the group has {len(group)}")
    if unit not in METRES_PER_UNIT:
        raise CalibrationFileError(f"{file}: unit must be 'm' or 'mm', got {unit!r}")
    first, second = group[0], group[1]
    relative = second.camera_from_world @ first.world_from_camera
    storage = cv2.FileStorage(str(file), cv2.FILE_STORAGE_WRITE)
    try:
        storage.write("image_width", int(first.image_size_px[0]))
        storage.write("image_height", int(first.image_size_px[1]))
        storage.write("M1", first.matrix)
        storage.write("D1", first.distortion.reshape(1, -1))
        storage.write("M2", second.matrix)
        storage.write("D2", second.distortion.reshape(1, -1))
        storage.write("R", relative[:3, :3])
        storage.write("T", (relative[:3, 3] / METRES_PER_UNIT[unit]).reshape(3, 1))
    finally:
        storage.release()

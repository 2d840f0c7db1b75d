"""Calibrated cameras: projection and robust triangulation (computed in the Rust core).

A camera follows OpenCV's model with a skew term (see ``crates/armo-core/src/camera.rs``)::

    (X, Y, Z) = R p + t                  R = exp(rotvec_camera_from_world), t in metres
    x = X/Z, y = Y/Z, r² = x² + y²
    q = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)
    x'' = x q + 2 p1 x y + p2 (r² + 2x²),   y'' = y q + p1 (r² + 2y²) + 2 p2 x y
    u = fx x'' + skew y'' + cx,             v = fy y'' + cy

Extrinsics are world-to-camera (OpenCV's convention). ``CameraGroup.to_dict`` and
``CameraGroup.from_dict`` use aniposelib's calibration layout (one table per camera: ``name``,
``size``, ``matrix``, ``distortions``, ``rotation``, ``translation``), with translations in metres.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Iterator, Mapping, NamedTuple, Optional, Sequence, Union, overload

import numpy as np

from armo import _native
from armo.errors import InvalidValueError, ShapeError

__all__ = ["Camera", "CameraGroup", "Triangulation"]

#: Default inlier threshold of :meth:`CameraGroup.triangulate`, pixels.
DEFAULT_THRESHOLD_PX = 15.0


def _rotation_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: (3,) radians → (3, 3)."""
    angle = float(np.linalg.norm(rotvec))
    k = np.array([[0.0, -rotvec[2], rotvec[1]], [rotvec[2], 0.0, -rotvec[0]], [-rotvec[1], rotvec[0], 0.0]])
    if angle < 1e-8:
        return np.eye(3) + k + 0.5 * (k @ k)
    return np.eye(3) + math.sin(angle) / angle * k + (1.0 - math.cos(angle)) / angle**2 * (k @ k)


def _rotvec_from_rotation(rotation: np.ndarray, name: str) -> np.ndarray:
    """The axis-angle vector (radians) of a rotation matrix, robust at 0 and π."""
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3):
        raise ShapeError(f"camera {name!r}: rotation has shape {r.shape}, expected (3,) rotvec or (3, 3) matrix")
    if not np.all(np.isfinite(r)):
        raise InvalidValueError(f"camera {name!r}: rotation must be finite, got {r.tolist()}")
    if np.abs(r.T @ r - np.eye(3)).max() > 1e-6 or np.linalg.det(r) <= 0:
        raise InvalidValueError(f"camera {name!r}: rotation is not a rotation matrix: {r.tolist()}")
    # quaternion (w, x, y, z) by Shepperd's method
    trace = np.trace(r)
    if trace > max(r[0, 0], r[1, 1], r[2, 2]):
        w = 0.5 * math.sqrt(1.0 + trace)
        q = np.array([w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w)])
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + r[i, i] - r[j, j] - r[k, k], 0.0))
        q = np.empty(4)
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    if q[0] < 0:
        q = -q
    sin_half = float(np.linalg.norm(q[1:]))
    if sin_half < 1e-12:
        return 2.0 * q[1:]
    return q[1:] * (2.0 * math.atan2(sin_half, q[0]) / sin_half)


def _readonly_array(name: str, field: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    array = np.array(value, dtype=np.float64)
    if array.shape != shape:
        raise ShapeError(f"camera {name!r}: {field} has shape {array.shape}, expected {shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidValueError(f"camera {name!r}: {field} must be finite, got {array.tolist()}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera (immutable).

    Attributes:
        name: unique within a :class:`CameraGroup`.
        image_size_px: (width, height), pixels.
        matrix: (3, 3) float64 intrinsics ``[[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``, pixels.
        distortion: (8,) float64 ``k1, k2, p1, p2, k3, k4, k5, k6`` (OpenCV's order); given as
            4 (``k1, k2, p1, p2``), 5 (``+ k3``) or 8 values, stored as 8.
        rotvec_camera_from_world: (3,) float64, radians (axis-angle of ``R``).
        translation_camera_from_world_m: (3,) float64, metres (``t``): ``p_camera = R p_world + t``.

    Raises:
        ShapeError: an array of the wrong shape.
        InvalidValueError: a NaN or infinite value, a non-positive focal length or image size,
            or a matrix not of the form above (the message names the camera and the field).
    """

    name: str
    image_size_px: tuple[int, int]
    matrix: np.ndarray
    distortion: np.ndarray
    rotvec_camera_from_world: np.ndarray
    translation_camera_from_world_m: np.ndarray

    def __post_init__(self) -> None:
        name = str(self.name)
        object.__setattr__(self, "name", name)
        size = tuple(self.image_size_px)
        if len(size) != 2 or not all(float(s) == int(s) and int(s) > 0 for s in size):
            raise InvalidValueError(f"camera {name!r}: image_size_px must be two positive integers (width, height), got {size}")
        object.__setattr__(self, "image_size_px", (int(size[0]), int(size[1])))
        matrix = _readonly_array(name, "matrix", self.matrix, (3, 3))
        if matrix[0, 0] <= 0 or matrix[1, 1] <= 0:
            raise InvalidValueError(f"camera {name!r}: matrix focal lengths fx, fy must be positive, got {matrix[0, 0]}, {matrix[1, 1]}")
        if matrix[1, 0] != 0 or matrix[2, 0] != 0 or matrix[2, 1] != 0 or matrix[2, 2] != 1:
            raise InvalidValueError(f"camera {name!r}: matrix must be [[fx, skew, cx], [0, fy, cy], [0, 0, 1]], got {matrix.tolist()}")
        object.__setattr__(self, "matrix", matrix)
        distortion = np.array(self.distortion, dtype=np.float64).reshape(-1)
        if distortion.shape[0] not in (4, 5, 8):
            raise ShapeError(
                f"camera {name!r}: distortion has {distortion.shape[0]} values, expected 4 (k1, k2, p1, p2), "
                "5 (+ k3) or 8 (+ k4, k5, k6)"
            )
        distortion = np.concatenate([distortion, np.zeros(8 - distortion.shape[0])])
        object.__setattr__(self, "distortion", _readonly_array(name, "distortion", distortion, (8,)))
        object.__setattr__(
            self, "rotvec_camera_from_world", _readonly_array(name, "rotvec_camera_from_world", self.rotvec_camera_from_world, (3,))
        )
        object.__setattr__(
            self,
            "translation_camera_from_world_m",
            _readonly_array(name, "translation_camera_from_world_m", self.translation_camera_from_world_m, (3,)),
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return (
            self.name == other.name
            and self.image_size_px == other.image_size_px
            and all(
                np.array_equal(getattr(self, f), getattr(other, f))
                for f in ("matrix", "distortion", "rotvec_camera_from_world", "translation_camera_from_world_m")
            )
        )

    __hash__ = None  # type: ignore[assignment]

    @property
    def rotation_camera_from_world(self) -> np.ndarray:
        """(3, 3) float64 rotation ``R`` of ``p_camera = R p_world + t``."""
        return _rotation_from_rotvec(self.rotvec_camera_from_world)

    @property
    def camera_from_world(self) -> np.ndarray:
        """(4, 4) float64 rigid transform, metres: world point → camera frame."""
        transform = np.eye(4)
        transform[:3, :3] = self.rotation_camera_from_world
        transform[:3, 3] = self.translation_camera_from_world_m
        return transform

    @property
    def world_from_camera(self) -> np.ndarray:
        """(4, 4) float64 rigid transform, metres: camera frame → world (the camera's pose)."""
        r = self.rotation_camera_from_world
        transform = np.eye(4)
        transform[:3, :3] = r.T
        transform[:3, 3] = -r.T @ self.translation_camera_from_world_m
        return transform

    @property
    def position_m(self) -> np.ndarray:
        """(3,) float64 camera centre in the world frame, metres."""
        return -self.rotation_camera_from_world.T @ self.translation_camera_from_world_m

    def project(self, points: np.ndarray, *, n_threads: Optional[int] = None) -> np.ndarray:
        """Pixels of world points.

        Args:
            points: (..., 3) float64, metres, world frame.

        Returns:
            (..., 2) float64 pixels; NaN for points behind the camera.
        """
        return CameraGroup([self]).project(points, n_threads=n_threads)[0]

    def to_dict(self) -> dict[str, Any]:
        """aniposelib's table of one camera (``rotation`` as an axis-angle vector, metres)."""
        return {
            "name": self.name,
            "size": list(self.image_size_px),
            "matrix": self.matrix.tolist(),
            "distortions": self.distortion.tolist(),
            "rotation": self.rotvec_camera_from_world.tolist(),
            "translation": self.translation_camera_from_world_m.tolist(),
        }

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], *, default_name: str = "camera") -> "Camera":
        """A camera from aniposelib's table (``rotation`` a (3,) rotvec or a (3, 3) matrix;
        ``translation`` in metres)."""
        name = str(table.get("name", default_name))
        missing = [key for key in ("size", "matrix", "distortions", "rotation", "translation") if key not in table]
        if missing:
            raise InvalidValueError(f"camera {name!r}: calibration table lacks {', '.join(missing)}")
        rotation = np.asarray(table["rotation"], dtype=np.float64)
        if rotation.shape == (3, 3):
            rotation = _rotvec_from_rotation(rotation, name)
        return cls(name, tuple(table["size"]), table["matrix"], table["distortions"], rotation, table["translation"])


class Triangulation(NamedTuple):
    """Triangulated keypoints (see :meth:`CameraGroup.triangulate_with_errors`).

    Attributes:
        points: (T, K, 3) float64, metres, world frame; NaN where fewer than two views agree.
        reprojection_errors_px: (T, C, K) float64, pixels; NaN for missing views.
        inliers: (T, C, K) bool, the views each point was triangulated from.
    """

    points: np.ndarray
    reprojection_errors_px: np.ndarray
    inliers: np.ndarray


_CAM_KEY = re.compile(r"^cam_(\d+)$")


class CameraGroup(Sequence[Camera]):
    """The C cameras of a rig, in a fixed order (immutable). Index by position or by name."""

    def __init__(self, cameras: Sequence[Camera], *, metadata: Optional[Mapping[str, Any]] = None) -> None:
        cameras = tuple(cameras)
        if not cameras:
            raise InvalidValueError("a CameraGroup needs at least one camera, got none")
        for camera in cameras:
            if not isinstance(camera, Camera):
                raise TypeError(f"CameraGroup takes armo.cameras.Camera objects, got {type(camera).__name__}")
        names = [c.name for c in cameras]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise InvalidValueError(f"camera names must be unique, repeated: {duplicates}")
        self._cameras = cameras
        self._names = tuple(names)
        self._metadata = MappingProxyType(dict(metadata or {}))

    def __reduce__(self) -> tuple[Any, ...]:
        # The read-only metadata view does not pickle; the group is rebuilt from its parts, so it
        # goes to worker processes like every other input.
        return (_rebuild_camera_group, (self._cameras, dict(self._metadata)))

    @property
    def metadata(self) -> Mapping[str, Any]:
        """What the source of the group recorded (read-only), e.g. ``source_unit`` and ``source_path``
        of a loaded calibration file. Not part of equality."""
        return self._metadata

    @property
    def source_unit(self) -> Optional[str]:
        """The length unit of the file the group was loaded from ("m" or "mm"), else ``None``."""
        return self._metadata.get("source_unit")

    @classmethod
    def load(cls, path: Union[str, "os.PathLike[str]"], **options: Any) -> "CameraGroup":
        """Reads a calibration file: Anipose ``.toml``, OpenCV FileStorage ``.yml``/``.yaml``/``.xml``
        (a stereo pair) or DANNCE/Label3D ``.mat``; see :func:`armo.calibration.load_calibration`
        for ``options`` (``unit=``, ``image_size_px=``...). Everything comes back in metres."""
        from armo.calibration import load_calibration

        return load_calibration(path, **options)

    def save(self, path: Union[str, "os.PathLike[str]"], **options: Any) -> None:
        """Writes the group as Anipose's ``calibration.toml`` (see
        :func:`armo.calibration.save_calibration`; ``unit="mm"`` writes millimetres)."""
        from armo.calibration import save_calibration

        save_calibration(self, path, **options)

    @classmethod
    def from_cameras(cls, cameras: Sequence[Camera]) -> "CameraGroup":
        """The group of ``cameras``, in that order."""
        return cls(cameras)

    @property
    def names(self) -> tuple[str, ...]:
        """The cameras' names, in order."""
        return self._names

    def __len__(self) -> int:
        return len(self._cameras)

    @overload
    def __getitem__(self, key: Union[int, str]) -> Camera: ...
    @overload
    def __getitem__(self, key: slice) -> "CameraGroup": ...
    def __getitem__(self, key: Union[int, str, slice]) -> Union[Camera, "CameraGroup"]:
        if isinstance(key, str):
            try:
                return self._cameras[self._names.index(key)]
            except ValueError:
                raise KeyError(f"no camera named {key!r}; cameras: {list(self._names)}") from None
        if isinstance(key, slice):
            return CameraGroup(self._cameras[key])
        return self._cameras[key]

    def __iter__(self) -> Iterator[Camera]:
        return iter(self._cameras)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CameraGroup):
            return NotImplemented
        return self._cameras == other._cameras

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"CameraGroup({list(self._names)})"

    def _arrays(self) -> tuple[Any, ...]:
        """The stacked parameter arrays that armo._native takes."""
        return (
            list(self._names),
            np.array([c.image_size_px for c in self._cameras], dtype=np.float64),
            np.stack([c.matrix for c in self._cameras]),
            np.stack([c.distortion for c in self._cameras]),
            np.stack([c.rotvec_camera_from_world for c in self._cameras]),
            np.stack([c.translation_camera_from_world_m for c in self._cameras]),
        )

    def project(self, points: np.ndarray, *, n_threads: Optional[int] = None) -> np.ndarray:
        """Pixels of world points in every camera.

        Args:
            points: (..., 3) float64, metres, world frame.

        Returns:
            (C, ..., 2) float64 pixels; NaN for points behind a camera (or NaN points).
        """
        points = np.asarray(points, dtype=np.float64)
        if points.ndim == 0 or points.shape[-1] != 3:
            raise ShapeError(f"points has shape {points.shape}, expected (..., 3)")
        flat = np.ascontiguousarray(points.reshape(-1, 3))
        pixels = _native.project_points(self._arrays(), flat, n_threads=n_threads)
        return pixels.reshape((len(self),) + points.shape[:-1] + (2,))

    def triangulate_with_errors(
        self,
        observations: np.ndarray,
        *,
        threshold_px: float = DEFAULT_THRESHOLD_PX,
        n_threads: Optional[int] = None,
    ) -> Triangulation:
        """Robust, confidence-weighted triangulation, with reprojection errors and inliers.

        Args:
            observations: (T, C, K, 3) or (C, K, 3) float64: pixel x, pixel y, confidence. A view
                whose pixel is NaN or whose confidence is NaN or ≤ 0 is missing.
            threshold_px: views reprojecting farther than this (pixels) are outliers.
            n_threads: threads (``None``: every core); results do not depend on it.

        Returns:
            :class:`Triangulation` (without the T axis for (C, K, 3) input).
        """
        observations = np.asarray(observations, dtype=np.float64)
        single = observations.ndim == 3
        batch = observations[None] if single else observations
        if batch.ndim != 4 or batch.shape[1] != len(self) or batch.shape[3] != 3:
            raise ShapeError(
                f"observations has shape {observations.shape}, expected (T, {len(self)}, K, 3) or ({len(self)}, K, 3)"
            )
        points, errors, inliers = _native.triangulate(
            self._arrays(), np.ascontiguousarray(batch), threshold_px=float(threshold_px), n_threads=n_threads
        )
        if single:
            return Triangulation(points[0], errors[0], inliers[0])
        return Triangulation(points, errors, inliers)

    def triangulate(
        self,
        observations: np.ndarray,
        *,
        threshold_px: float = DEFAULT_THRESHOLD_PX,
        n_threads: Optional[int] = None,
    ) -> np.ndarray:
        """Robust, confidence-weighted triangulation (see the Rust core's ``triangulation`` module).

        Args:
            observations: (T, C, K, 3) or (C, K, 3) float64: pixel x, pixel y, confidence. A view
                whose pixel is NaN or whose confidence is NaN or ≤ 0 is missing.
            threshold_px: views reprojecting farther than this (pixels) are outliers.
            n_threads: threads (``None``: every core); results do not depend on it.

        Returns:
            (T, K, 3) float64 points, metres, world frame ((K, 3) for (C, K, 3) input); NaN where
            fewer than two usable views agree.
        """
        return self.triangulate_with_errors(observations, threshold_px=threshold_px, n_threads=n_threads).points

    def to_dict(self) -> dict[str, Any]:
        """aniposelib's calibration layout: ``{"cam_0": {...}, ..., "metadata": {}}``, metres."""
        tables: dict[str, Any] = {f"cam_{i}": camera.to_dict() for i, camera in enumerate(self._cameras)}
        tables["metadata"] = {"translation_unit": "m"}
        return tables

    @classmethod
    def from_dict(cls, tables: Mapping[str, Any]) -> "CameraGroup":
        """The group of aniposelib's calibration layout (translations in metres). Tables named
        ``cam_<i>`` are read in the order of ``i``, others in their order; ``metadata`` is skipped."""
        keys = [k for k in tables if k != "metadata"]
        numbered = sorted((int(m.group(1)), k) for k in keys if (m := _CAM_KEY.match(k)))
        ordered = [k for _, k in numbered] + [k for k in keys if not _CAM_KEY.match(k)]
        return cls([Camera.from_dict(tables[k], default_name=k) for k in ordered])


def _rebuild_camera_group(cameras: tuple[Camera, ...], metadata: dict[str, Any]) -> CameraGroup:
    """Unpickles a :class:`CameraGroup` (see ``CameraGroup.__reduce__``)."""
    return CameraGroup(cameras, metadata=metadata)

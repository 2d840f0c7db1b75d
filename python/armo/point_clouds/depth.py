"""Depth images to points (pinhole back-projection of undistorted depth).

For pixel (u, v) (pixel centres at integer coordinates, OpenCV's convention) with depth z::

    X = (u − cx − skew·(v − cy)/fy) / fx · z,   Y = (v − cy) / fy · z,   Z = z

then ``p_world = world_from_camera · [X, Y, Z, 1]``. Depth is the z coordinate (not the ray
length), metres; pixels with non-finite or non-positive depth are dropped.
"""

from __future__ import annotations

import warnings
from typing import Optional

import numpy as np

from armo.cameras import Camera
from armo.errors import InvalidValueError, ShapeError, UnitWarning

__all__ = ["points_in_camera_from_depth", "points_from_depth", "MAX_DEPTH_M"]

#: Farthest typical depth of a mouse rig's depth camera, metres (a D435's range is about 10 m).
MAX_DEPTH_M = 10.0


def points_in_camera_from_depth(depth_m: np.ndarray, matrix: np.ndarray, mask: Optional[np.ndarray] = None) -> np.ndarray:
    """Back-projects the valid, masked pixels of a depth image.

    Args:
        depth_m: (H, W) float, metres (z); NaN, inf or ≤ 0 = no depth.
        matrix: (3, 3) intrinsics ``[[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``, pixels.
        mask: (H, W) bool, pixels to keep (e.g. the mouse's segmentation); None keeps all.

    Returns:
        (P, 3) float64, metres, camera frame (x right, y down, z forward), in row-major pixel order.
    """
    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        raise ShapeError(f"depth_m has shape {depth.shape}, expected (H, W)")
    if depth.dtype.kind in "iu":
        raise InvalidValueError(
            f"depth_m is {depth.dtype}: raw sensor counts, not metres; multiply by the depth scale first "
            "(RealSense: Recording.depth_scale, 0.001 m on a D435, or use Frameset.depth_m)"
        )
    if depth.dtype.kind != "f":
        raise InvalidValueError(f"depth_m must hold real numbers (metres), got dtype {depth.dtype}")
    k = np.asarray(matrix, dtype=np.float64)
    if k.shape != (3, 3):
        raise ShapeError(f"matrix has shape {k.shape}, expected (3, 3)")
    if not (k[0, 0] > 0 and k[1, 1] > 0):
        raise InvalidValueError(f"matrix focal lengths must be positive, got fx={k[0, 0]}, fy={k[1, 1]}")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != depth.shape:
            raise ShapeError(f"mask has shape {mask.shape}, expected the depth's {depth.shape}")
        # A segmentation keeps few pixels: look only at those.
        v, u = np.nonzero(mask)
        z = depth[v, u].astype(np.float64)
        valid = np.isfinite(z) & (z > 0)
        v, u, z = v[valid], u[valid], z[valid]
    else:
        v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
        z = depth[v, u].astype(np.float64)
    if len(z) and float(np.median(z)) > MAX_DEPTH_M:
        warnings.warn(
            f"depth_m has a median of {float(np.median(z)):.4g} over its valid pixels; a depth camera over a mouse "
            f"sees well under {MAX_DEPTH_M:g} m: is it in millimetres (divide by 1000)?",
            UnitWarning,
            stacklevel=2,
        )
    fx, skew, cx, fy, cy = k[0, 0], k[0, 1], k[0, 2], k[1, 1], k[1, 2]
    y = (v - cy) / fy
    x = (u - cx - skew * y) / fx
    return np.stack([x * z, y * z, z], axis=1)


def points_from_depth(depth_m: np.ndarray, camera: Camera, *, mask: Optional[np.ndarray] = None) -> np.ndarray:
    """Back-projects a depth image of ``camera`` into the world frame.

    The depth must be undistorted (sensor depth is; for stereo use :func:`armo.point_clouds.stereo_depth`).

    Args:
        depth_m: (H, W) float, metres (z in the camera frame), H, W = the camera's image size.
        camera: the sensor; its intrinsics and ``world_from_camera`` are used.
        mask: (H, W) bool or None.

    Returns:
        (P, 3) float64, metres, world frame.
    """
    width, height = camera.image_size_px
    if np.shape(depth_m) != (height, width):
        raise ShapeError(f"depth_m has shape {np.shape(depth_m)}, expected (H, W) = ({height}, {width}) for camera {camera.name!r}")
    points = points_in_camera_from_depth(depth_m, camera.matrix, mask)
    transform = camera.world_from_camera
    return points @ transform[:3, :3].T + transform[:3, 3]

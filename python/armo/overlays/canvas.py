"""The pinhole canvas the rasterizer renders a camera's view into, and its map into the camera's
(distorted) image: :class:`PinholeCanvas`, :func:`pinhole_canvas`.

The core's rasterizer (``armo._native.rasterize``) is an undistorted pinhole camera. A camera with
lens distortion (see :mod:`armo.cameras`) sees the point ``(x, y, 1)`` of its normalised image
plane at pixel ``u = K distort(x, y)``. So the mesh is rasterized in the pinhole camera with the
same focal lengths and principal point, and the triangle-id buffer is then warped into the
camera's image. For each image pixel ``(u, v)``::

    y'' = (v − cy) / fy,  x'' = (u − cx − skew y'') / fx      distorted, normalised (skew removed)
    (x, y) = undistort(x'', y'')                             cv2.undistortPoints, to convergence
    canvas pixel = (fx x + cx − ox, fy y + cy − oy)          the pinhole canvas (origin ox, oy)

and ``image_id(u, v) = canvas_id(round(canvas pixel))`` (``cv2.remap``, nearest neighbour: ids
are labels, never blended). The map is computed once per camera (about 0.3 s at 640×480) and
cached by the camera's intrinsics; per frame only the warp of the mesh's box remains.

OpenCV's undistortion runs 5 iterations by default, which leaves up to 0.1 px of error at the
corners of a typical lens; it is iterated to convergence here, and every pixel is checked by
projecting its ``(x, y, 1)`` again with :meth:`armo.Camera.project` (the core's model, the one
keypoints use): a pixel more than :data:`ROUND_TRIP_TOLERANCE_PX` off (beyond the radius where
a strong distortion polynomial folds back) is left empty.

Barrel distortion (k1 < 0) maps the image's corners outside a pinhole image of the same size,
so the canvas covers the bounding box of the mapped pixels: offset by ``(ox, oy)`` and at most
one image size beyond each side of the image (pixels mapped farther stay empty).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING, Optional

import numpy as np

if TYPE_CHECKING:
    from armo.cameras import Camera

__all__ = ["PinholeCanvas", "pinhole_canvas", "ROUND_TRIP_TOLERANCE_PX"]

#: Largest distance, pixels, between an image pixel and the re-projection of its undistorted point.
ROUND_TRIP_TOLERANCE_PX = 0.01
#: Map entry of an image pixel that has no canvas pixel (far outside any canvas).
_EMPTY = -1e6
#: Canvases kept in the cache (one per distinct camera intrinsics).
_CACHE_SIZE = 32
_CACHE: "OrderedDict[bytes, PinholeCanvas]" = OrderedDict()


@dataclass(frozen=True, eq=False)
class PinholeCanvas:
    """Where the rasterizer renders one camera's view, and how it maps into the camera's image.

    Attributes:
        width_px, height_px: canvas size, pixels.
        fx_px, fy_px, cx_px, cy_px: the canvas's pinhole intrinsics, pixels (the camera's focal
            lengths; its principal point shifted by the canvas origin).
        image_size_px: (width, height) of the camera's image.
        map_px: (H, W, 2) float32 canvas pixel (x, y) of each image pixel, rounded to integers
            (exact in float32), ``-1e6`` where there is none; ``None`` for a camera without
            distortion or skew (canvas = image).
    """

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    image_size_px: tuple[int, int]
    map_px: Optional[np.ndarray]

    @property
    def is_identity(self) -> bool:
        """Whether the canvas is the image itself (no distortion, no skew)."""
        return self.map_px is None

    def pixels_of(self, points_in_camera: np.ndarray) -> np.ndarray:
        """(P, 3) camera-frame points, metres → (P, 2) canvas pixels (pinhole; NaN/inf at z ≤ 0)."""
        p = np.asarray(points_in_camera, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx_px * p[:, 0] / p[:, 2] + self.cx_px
            v = self.fy_px * p[:, 1] / p[:, 2] + self.cy_px
        return np.stack([u, v], axis=1)

    def warp(self, canvas_ids: np.ndarray, origin_px: tuple[int, int], image_box: tuple[int, int, int, int]) -> np.ndarray:
        """Nearest-neighbour warp of a window of canvas ids into a box of the camera's image.

        Args:
            canvas_ids: (h, w) int32 ids of the canvas window whose top-left pixel is ``origin_px``
                (x, y), -1 where empty.
            image_box: (x0, y0, x1, y1) of the image, ends excluded.

        Returns:
            (y1 − y0, x1 − x0) int32 ids, -1 where empty or outside the window.
        """
        x0, y0, x1, y1 = image_box
        if self.map_px is None:
            return _crop(canvas_ids, origin_px, image_box)
        import cv2

        # pre-rounded map: nearest-neighbour lookup, whatever rounding cv2 applies
        local = self.map_px[y0:y1, x0:x1] - np.array(origin_px, dtype=np.float32)
        return cv2.remap(np.ascontiguousarray(canvas_ids, dtype=np.int32), np.ascontiguousarray(local), None,
                         cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=-1)


def _crop(canvas_ids: np.ndarray, origin_px: tuple[int, int], image_box: tuple[int, int, int, int]) -> np.ndarray:
    """``canvas_ids`` (window at ``origin_px``) cut or padded with -1 to ``image_box`` (same pixels)."""
    x0, y0, x1, y1 = image_box
    out = np.full((y1 - y0, x1 - x0), -1, dtype=np.int32)
    ox, oy = origin_px
    h, w = canvas_ids.shape
    sx0, sy0, sx1, sy1 = max(x0, ox), max(y0, oy), min(x1, ox + w), min(y1, oy + h)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = canvas_ids[sy0 - oy:sy1 - oy, sx0 - ox:sx1 - ox]
    return out


def pinhole_canvas(camera: "Camera") -> PinholeCanvas:
    """The :class:`PinholeCanvas` of ``camera``, computed once per distinct intrinsics (cached)."""
    key = b"".join([np.array(camera.image_size_px, dtype=np.int64).tobytes(), camera.matrix.tobytes(),
                    camera.distortion.tobytes()])
    canvas = _CACHE.get(key)
    if canvas is None:
        canvas = _make_canvas(camera)
        _CACHE[key] = canvas
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return canvas


def _make_canvas(camera: "Camera") -> PinholeCanvas:
    width, height = camera.image_size_px
    k = camera.matrix
    fx, fy, cx, cy, skew = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), float(k[0, 1])
    if skew == 0.0 and not np.any(camera.distortion):
        return PinholeCanvas(width, height, fx, fy, cx, cy, (width, height), None)

    x_normalised, y_normalised = _undistorted_normalised(camera)
    u_canvas = fx * x_normalised + cx
    v_canvas = fy * y_normalised + cy
    # the canvas reaches at most one image size beyond each side of the image
    valid = np.isfinite(u_canvas) & np.isfinite(v_canvas)
    valid &= (u_canvas >= -width) & (u_canvas < 2 * width) & (v_canvas >= -height) & (v_canvas < 2 * height)
    if not valid.any():
        # no pixel maps back (a degenerate lens): an empty map over an image-sized canvas
        return PinholeCanvas(width, height, fx, fy, cx, cy, (width, height),
                             np.full((height, width, 2), _EMPTY, dtype=np.float32))
    u_rounded, v_rounded = np.rint(u_canvas[valid]), np.rint(v_canvas[valid])
    origin_x, origin_y = int(u_rounded.min()), int(v_rounded.min())
    canvas_width = int(u_rounded.max()) - origin_x + 1
    canvas_height = int(v_rounded.max()) - origin_y + 1
    map_px = np.full((height, width, 2), _EMPTY, dtype=np.float32)
    map_px[..., 0][valid] = u_rounded - origin_x
    map_px[..., 1][valid] = v_rounded - origin_y
    map_px.setflags(write=False)
    return PinholeCanvas(canvas_width, canvas_height, fx, fy, cx - origin_x, cy - origin_y, (width, height), map_px)


def _undistorted_normalised(camera: "Camera") -> tuple[np.ndarray, np.ndarray]:
    """(H, W) x and y of each image pixel's point on the normalised plane z = 1 (NaN where the
    undistortion does not re-project within :data:`ROUND_TRIP_TOLERANCE_PX`)."""
    import cv2

    from armo.cameras import Camera

    width, height = camera.image_size_px
    k = camera.matrix
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    y_distorted = (v - k[1, 2]) / k[1, 1]
    x_distorted = (u - k[0, 2] - k[0, 1] * y_distorted) / k[0, 0]
    points = np.stack([x_distorted, y_distorted], axis=-1).reshape(-1, 1, 2)
    identity = np.eye(3)
    # iterate to convergence (errors in normalised units here; 1e-12 ≈ 1e-9 px)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4: criteria only through this variant
        undistorted = cv2.undistortPointsIter(points, identity, camera.distortion, identity, identity, criteria)
    else:
        undistorted = cv2.undistortPoints(points, identity, camera.distortion, criteria=criteria)
    x, y = undistorted[:, 0, 0].reshape(height, width), undistorted[:, 0, 1].reshape(height, width)

    # round trip through the core's projection (the one keypoints are drawn with)
    at_origin = Camera(camera.name, camera.image_size_px, camera.matrix, camera.distortion, np.zeros(3), np.zeros(3))
    reprojected = at_origin.project(np.stack([x, y, np.ones_like(x)], axis=-1))
    error_px = np.hypot(reprojected[..., 0] - u, reprojected[..., 1] - v)
    bad = ~(error_px <= ROUND_TRIP_TOLERANCE_PX)
    x[bad] = np.nan
    y[bad] = np.nan
    return x, y

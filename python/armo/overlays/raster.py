"""One frame's mesh rasterized for one camera: :func:`rasterize_mesh`, :class:`MeshRaster`.

The world-frame vertices are moved to the camera frame (``p_camera = R p_world + t``) and the
mesh is drawn by the core's z-buffer (``armo._native.rasterize``) into the camera's pinhole
canvas (:mod:`armo.overlays.canvas`), only over the window the vertices cover: the
rasterizer's cost then depends on the mesh, hardly on the image size. Back faces are culled
by default (see :attr:`OverlayOptions.cull_back_faces`). The triangle-id buffer is warped into
the image (nearest neighbour) over the box the distorted vertices cover, plus a margin.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Optional

import numpy as np

from armo.overlays.canvas import PinholeCanvas

if TYPE_CHECKING:
    from armo.cameras import Camera

__all__ = ["MeshRaster", "rasterize_mesh"]

#: Pixels added around the vertices' box (anti-aliased lines reach 1 px beyond their ends;
#: triangles bend a little under distortion).
_BOX_MARGIN_PX = 3


@dataclass(frozen=True, eq=False)
class MeshRaster:
    """One frame's mesh, rasterized for one camera (:meth:`OverlayRenderer.rasterize`).

    Attributes:
        vertices_in_camera: (N, 3) float64, metres, camera frame.
        vertices_px: (N, 2) float64 pixels of the image (with distortion; NaN behind the camera).
        canvas_ids: (h, w) int32 face ids of the pinhole canvas window, -1 empty.
        canvas_origin_px: (x, y) of the window's top-left pixel in the canvas.
        image_box: (x0, y0, x1, y1) of the image the mesh may cover, ends excluded.
        image_ids: (y1 − y0, x1 − x0) int32 face ids of the image box, -1 empty.
    """

    vertices_in_camera: np.ndarray
    vertices_px: np.ndarray
    canvas_ids: np.ndarray
    canvas_origin_px: tuple[int, int]
    image_box: tuple[int, int, int, int]
    image_ids: np.ndarray

    @property
    def is_empty(self) -> bool:
        """Whether no pixel of the image shows the mesh."""
        return not bool((self.image_ids >= 0).any())


def rasterize_mesh(camera: "Camera", canvas: PinholeCanvas, faces: np.ndarray, vertices_in_world: np.ndarray,
                   *, near_m: float = 1e-3, cull_back_faces: bool = True) -> MeshRaster:
    """Rasterizes a mesh for ``camera`` and warps its id buffer into the camera's image.

    Args:
        canvas: ``camera``'s :func:`armo.overlays.canvas.pinhole_canvas`.
        faces: (F, 3) int64 vertex indices, C-contiguous.
        vertices_in_world: (N, 3) float64, metres, world frame.
    """
    rotation = camera.rotation_camera_from_world
    in_camera = np.ascontiguousarray(vertices_in_world @ rotation.T + camera.translation_camera_from_world_m)
    vertices_px = camera.project(vertices_in_world)
    width, height = camera.image_size_px
    empty = np.full((0, 0), -1, dtype=np.int32)
    window = _canvas_window(canvas, in_camera, near_m)
    if window is None:
        return MeshRaster(in_camera, vertices_px, empty, (0, 0), (0, 0, 0, 0), empty)
    wx0, wy0, wx1, wy1 = window
    from armo import _native

    _, canvas_ids, _ = _native.rasterize(in_camera, faces, np.zeros(len(faces), dtype=np.int64), canvas.fx_px, canvas.fy_px,
                                         canvas.cx_px - wx0, canvas.cy_px - wy0, wx1 - wx0, wy1 - wy0,
                                         near_m=near_m, cull_back_faces=cull_back_faces)
    canvas_ids = canvas_ids.astype(np.int32)
    box = _box_of(vertices_px, width, height)
    if box[2] <= box[0] or box[3] <= box[1]:
        return MeshRaster(in_camera, vertices_px, canvas_ids, (wx0, wy0), (0, 0, 0, 0), empty)
    return MeshRaster(in_camera, vertices_px, canvas_ids, (wx0, wy0), box, canvas.warp(canvas_ids, (wx0, wy0), box))


def _canvas_window(canvas: PinholeCanvas, in_camera: np.ndarray, near_m: float) -> Optional[tuple[int, int, int, int]]:
    """(x0, y0, x1, y1) of the canvas the vertices cover (the whole canvas when some vertex is
    at or behind the near plane); None when it is empty."""
    in_front = in_camera[:, 2] > near_m
    if len(in_camera) == 0 or not in_front.any():
        return None
    if in_front.all():
        pixels = canvas.pixels_of(in_camera)
        lo = np.floor(pixels.min(axis=0)).astype(np.int64) - 1
        hi = np.ceil(pixels.max(axis=0)).astype(np.int64) + 2
        x0, y0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
        x1, y1 = min(int(hi[0]), canvas.width_px), min(int(hi[1]), canvas.height_px)
    else:
        x0, y0, x1, y1 = 0, 0, canvas.width_px, canvas.height_px
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def _box_of(pixels: np.ndarray, width: int, height: int) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of the image around ``pixels`` (N, 2) with a margin; the whole image when
    a pixel is not finite (a vertex behind the camera)."""
    if not np.isfinite(pixels).all():
        return 0, 0, width, height
    lo = np.floor(pixels.min(axis=0)).astype(np.int64) - _BOX_MARGIN_PX
    hi = np.ceil(pixels.max(axis=0)).astype(np.int64) + _BOX_MARGIN_PX + 1
    return max(int(lo[0]), 0), max(int(lo[1]), 0), min(int(hi[0]), width), min(int(hi[1]), height)

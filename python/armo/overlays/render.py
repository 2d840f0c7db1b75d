"""The fitted mesh drawn over one camera's image: :class:`OverlayRenderer`.

One frame, in four steps, each in its own module:

1. **Rasterize** (:mod:`~armo.overlays.raster`): the core's z-buffer (``armo._native.rasterize``)
   in the camera's undistorted pinhole canvas, over the window the mesh covers; the
   triangle-id buffer warped into the distorted image with the camera's cached map
   (:mod:`~armo.overlays.canvas`).
2. **Shade** (``style="shaded"``, :mod:`~armo.overlays.shading`): Lambert's shade per face from
   its camera-frame normal, blended over the image with opacity α.
3. **Wireframe** (``style="wireframe"``, :mod:`~armo.overlays.wireframe`): the edges, or the
   parts of them, that the id buffer shows to be visible, as anti-aliased lines.
4. **Keypoints** (:mod:`~armo.overlays.markers`): the mesh's keypoints, projected by
   :meth:`armo.Camera.project` (with lens distortion), as filled discs in the colour of
   :data:`armo.overlays.palette.KEYPOINT_PALETTE_RGB`; detected 2D keypoints as rings of the
   same colour, with a line from each detection to the mesh's keypoint.

A renderer holds the camera's canvas and map (computed once per camera), the mesh's faces and
edges and the options, so a frame costs one small rasterization, one warp of a box and the
drawing.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, Optional

import numpy as np

from armo.overlays.canvas import PinholeCanvas, pinhole_canvas
from armo.overlays.errors import OverlayInputError
from armo.overlays.images import to_rgb
from armo.overlays.markers import draw_coloured_segments, draw_discs, draw_rings
from armo.overlays.options import OverlayOptions
from armo.overlays.palette import keypoint_colour_rgb
from armo.overlays.raster import MeshRaster, rasterize_mesh
from armo.overlays.shading import draw_shaded
from armo.overlays.wireframe import draw_wireframe, mesh_edges

if TYPE_CHECKING:
    from armo.cameras import Camera

__all__ = ["OverlayRenderer"]


class OverlayRenderer:
    """Draws one camera's view of a mesh (and keypoints) over that camera's images.

    Args:
        camera: the :class:`armo.Camera` whose images are drawn on.
        faces: (F, 3) int vertex indices of the mesh (``model.faces``).
        options: an :class:`OverlayOptions`; keyword arguments replace its fields.

    Example::

        renderer = OverlayRenderer(results.cameras["cam_0"], results.model.faces, style="wireframe")
        rgb = renderer.render(image, results.vertices([t])[0], keypoints_in_world=results.keypoints([t])[0])
    """

    def __init__(self, camera: "Camera", faces: np.ndarray, options: Optional[OverlayOptions] = None, **option_values: Any) -> None:
        self.camera = camera
        self.options = OverlayOptions.make(options, **option_values)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise OverlayInputError(f"faces has shape {self.faces.shape}, expected (F, 3)")
        self._n_vertices_needed = int(self.faces.max()) + 1 if self.faces.size else 0
        self.canvas: PinholeCanvas = pinhole_canvas(camera)
        # the camera moved to the world origin: projects camera-frame rays
        self._camera_at_origin = dataclasses.replace(camera, rotvec_camera_from_world=np.zeros(3),
                                                     translation_camera_from_world_m=np.zeros(3))
        self._edges: Optional[tuple[np.ndarray, np.ndarray]] = None

    def rasterize(self, vertices_in_world: np.ndarray) -> MeshRaster:
        """Step 1: rasterizes the mesh and warps its id buffer into the image.

        Args:
            vertices_in_world: (N, 3) float64, metres, world frame.
        """
        vertices = np.asarray(vertices_in_world, dtype=np.float64)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < self._n_vertices_needed:
            raise OverlayInputError(
                f"vertices_in_world has shape {vertices.shape}, expected (N, 3) with N ≥ {self._n_vertices_needed} for the mesh's faces"
            )
        return rasterize_mesh(self.camera, self.canvas, self.faces, vertices, near_m=self.options.near_m,
                              cull_back_faces=self.options.cull_back_faces)

    def draw(
        self,
        image: np.ndarray,
        raster: Optional[MeshRaster],
        *,
        keypoints_in_world: Optional[np.ndarray] = None,
        detections_px: Optional[np.ndarray] = None,
        where: Optional[str] = None,
    ) -> np.ndarray:
        """Steps 2-4: draws a rasterized mesh (``raster``; None: no mesh) and keypoints over ``image``.

        Args:
            image: the camera's image (see :func:`armo.overlays.images.to_rgb`), its size the camera's.
            keypoints_in_world: (K, 3) float64, metres, world frame: the mesh's keypoints.
            detections_px: (K, 3) float64 detected x px, y px, confidence (NaN or confidence ≤
                ``min_confidence``: not drawn), in the same keypoint order.
            where: what the image is, for messages.

        Returns:
            (H, W, 3) uint8 RGB, a new array.
        """
        options = self.options
        out = to_rgb(image, image_size_px=self.camera.image_size_px, where=where or f"camera {self.camera.name!r}",
                     display_range=options.display_range)
        if raster is not None and not raster.is_empty and options.style == "shaded":
            draw_shaded(out, raster, self.faces, options)
        elif raster is not None and not raster.is_empty and options.style == "wireframe":
            if self._edges is None:
                self._edges = mesh_edges(self.faces)
            draw_wireframe(out, raster, self.canvas, self._camera_at_origin, *self._edges, options)
        self._draw_keypoints(out, keypoints_in_world, detections_px)
        return out

    def render(
        self,
        image: np.ndarray,
        vertices_in_world: Optional[np.ndarray],
        *,
        keypoints_in_world: Optional[np.ndarray] = None,
        detections_px: Optional[np.ndarray] = None,
        where: Optional[str] = None,
    ) -> np.ndarray:
        """:meth:`rasterize` then :meth:`draw`: the overlay of one frame, (H, W, 3) uint8 RGB.

        ``vertices_in_world``: (N, 3) float64, metres, world frame (None: keypoints only).
        """
        needs_mesh = vertices_in_world is not None and self.options.style != "none"
        raster = self.rasterize(vertices_in_world) if needs_mesh else None
        return self.draw(image, raster, keypoints_in_world=keypoints_in_world, detections_px=detections_px, where=where)

    def _draw_keypoints(self, out: np.ndarray, keypoints_in_world: Optional[np.ndarray], detections_px: Optional[np.ndarray]) -> None:
        options = self.options
        keypoints_px = None
        if keypoints_in_world is not None:
            keypoints = np.asarray(keypoints_in_world, dtype=np.float64)
            if keypoints.ndim != 2 or keypoints.shape[1] != 3:
                raise OverlayInputError(f"keypoints_in_world has shape {keypoints.shape}, expected (K, 3)")
            keypoints_px = self.camera.project(keypoints)
        if detections_px is not None and options.detections:
            detections = np.asarray(detections_px, dtype=np.float64)
            if detections.ndim != 2 or detections.shape[1] != 3:
                raise OverlayInputError(f"detections_px has shape {detections.shape}, expected (K, 3) x px, y px, confidence")
            if keypoints_px is not None and len(detections) != len(keypoints_px):
                raise OverlayInputError(f"{len(detections)} detections for {len(keypoints_px)} keypoints; they must match one to one")
            shown = np.isfinite(detections).all(axis=1) & (detections[:, 2] > options.min_confidence)
            colours = _palette(len(detections))
            if keypoints_px is not None and options.keypoints:
                draw_coloured_segments(out, detections[shown, :2], keypoints_px[shown], colours[shown],
                                       thickness_px=int(options.line_width_px))
            draw_rings(out, detections[shown, :2], options.detection_radius_px, colours[shown])
        if keypoints_px is not None and options.keypoints:
            draw_discs(out, keypoints_px, options.keypoint_radius_px, _palette(len(keypoints_px)))


def _palette(count: int) -> np.ndarray:
    """(count, 3) float32 RGB of keypoints 0..count−1."""
    return np.array([keypoint_colour_rgb(k) for k in range(count)], dtype=np.float32).reshape(-1, 3)

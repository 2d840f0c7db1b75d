"""The wireframe: the mesh's visible edges as anti-aliased lines (``style="wireframe"``).

Visibility comes from the rasterizer's triangle-id buffer (in the pinhole canvas). Each edge of
a face that owns a pixel is cut into pieces at most :data:`STEP_PX` canvas pixels long (an
edge is straight in the pinhole canvas, so it is cut there); a piece is visible when one of
the edge's two faces owns the canvas pixel nearest its centre or one of its 8 neighbours — so
silhouette edges count (the pixel may fall just outside), and an edge behind a nearer face does
not. Each run of visible pieces of an edge becomes one line, between the distorted image pixels
of the run's ends (their rays projected by the core's camera model), anti-aliased by OpenCV
and blended with opacity α.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from armo.overlays.canvas import PinholeCanvas
from armo.overlays.markers import draw_segments
from armo.overlays.options import OverlayOptions
from armo.overlays.raster import MeshRaster

if TYPE_CHECKING:
    from armo.cameras import Camera

__all__ = ["mesh_edges", "visible_edge_runs", "draw_wireframe", "STEP_PX"]

#: Wireframe visibility is sampled along each edge at most this far apart, canvas pixels.
STEP_PX = 2.0
#: ... with at most this many samples per edge (an edge across the whole image).
_MAX_PIECES = 64


def mesh_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The unique edges of a triangle mesh and the faces on each side.

    Returns:
        edges: (E, 2) int64 vertex indices, lower first.
        edge_faces: (E, 2) int64 the two faces sharing each edge (the second -1 on a border; an
            edge of more than two faces keeps its first two).
    """
    faces = np.asarray(faces, dtype=np.int64)
    pairs = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    owners = np.tile(np.arange(len(faces), dtype=np.int64), 3)
    pairs = np.sort(pairs, axis=1)
    edges, inverse = np.unique(pairs, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(inverse, kind="stable")
    sorted_edges, sorted_owners = inverse[order], owners[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = sorted_edges[1:] != sorted_edges[:-1]
    edge_faces = np.full((len(edges), 2), -1, dtype=np.int64)
    edge_faces[sorted_edges[first], 0] = sorted_owners[first]
    second = ~first & np.concatenate([[False], first[:-1]])  # the entry right after the first
    edge_faces[sorted_edges[second], 1] = sorted_owners[second]
    return edges, edge_faces


def visible_edge_runs(raster: MeshRaster, canvas: PinholeCanvas, edges: np.ndarray, edge_faces: np.ndarray,
                      near_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The visible stretches of the mesh's edges, in canvas pixels.

    Args:
        edges, edge_faces: from :func:`mesh_edges`.

    Returns:
        starts, ends: (R, 2) float64 canvas pixels (x, y) of each visible run's ends.
    """
    canvas_ids = raster.canvas_ids
    nothing = np.zeros((0, 2))
    seen = np.zeros(int(edge_faces.max(initial=0)) + 2, dtype=bool)  # index -1 (no face) lands on the last entry
    seen[canvas_ids[canvas_ids >= 0]] = True
    in_front = raster.vertices_in_camera[:, 2] > near_m
    # an edge of a face that shows, not through the near plane
    keep = (seen[edge_faces[:, 0]] | seen[edge_faces[:, 1]]) & in_front[edges[:, 0]] & in_front[edges[:, 1]]
    edges, edge_faces = edges[keep], edge_faces[keep]
    if len(edges) == 0:
        return nothing, nothing

    origin = np.array(raster.canvas_origin_px, dtype=np.float64)
    vertices_px = canvas.pixels_of(raster.vertices_in_camera) - origin
    first_px = vertices_px[edges[:, 0]]
    span_px = vertices_px[edges[:, 1]] - first_px
    length_px = np.sqrt(span_px[:, 0] ** 2 + span_px[:, 1] ** 2)
    pieces = np.clip(np.ceil(length_px / STEP_PX), 1, _MAX_PIECES).astype(np.int64)
    edge = np.repeat(np.arange(len(edges)), pieces)
    piece = np.arange(edge.size) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    fraction = (piece + 0.5) / pieces[edge]  # of the way from the edge's first vertex
    visible = _owned_nearby(canvas_ids, first_px[edge] + fraction[:, None] * span_px[edge], edge_faces[edge])

    # runs of visible pieces of one edge
    same_as_previous = np.concatenate([[False], edge[1:] == edge[:-1]])
    same_as_next = np.concatenate([edge[1:] == edge[:-1], [False]])
    previous_visible = np.concatenate([[False], visible[:-1]]) & same_as_previous
    next_visible = np.concatenate([visible[1:], [False]]) & same_as_next
    run_starts, run_ends = np.flatnonzero(visible & ~previous_visible), np.flatnonzero(visible & ~next_visible)
    run_edge = edge[run_starts]
    start_fraction = piece[run_starts] / pieces[run_edge]
    end_fraction = (piece[run_ends] + 1) / pieces[run_edge]
    starts = first_px[run_edge] + start_fraction[:, None] * span_px[run_edge] + origin
    ends = first_px[run_edge] + end_fraction[:, None] * span_px[run_edge] + origin
    return starts, ends


def draw_wireframe(out: np.ndarray, raster: MeshRaster, canvas: PinholeCanvas, camera_at_origin: "Camera",
                   edges: np.ndarray, edge_faces: np.ndarray, options: OverlayOptions) -> None:
    """Draws the visible edges of ``raster`` over ``out`` ((H, W, 3) uint8 RGB, in place).

    ``camera_at_origin``: the camera with an identity pose (projects camera-frame rays).
    """
    starts, ends = visible_edge_runs(raster, canvas, edges, edge_faces, options.near_m)
    if len(starts) == 0:
        return
    ends_px = _image_pixels(canvas, camera_at_origin, np.concatenate([starts, ends]))
    x0, y0, x1, y1 = raster.image_box
    offset = np.array([x0, y0], dtype=np.float64)
    box = np.ascontiguousarray(out[y0:y1, x0:x1])
    lines = box.copy()
    draw_segments(lines, ends_px[:len(starts)] - offset, ends_px[len(starts):] - offset, options.mesh_colour_rgb,
                  thickness_px=int(options.line_width_px))
    if options.alpha < 1.0:
        import cv2

        lines = cv2.addWeighted(lines, options.alpha, box, 1.0 - options.alpha, 0.0)
    out[y0:y1, x0:x1] = lines


def _image_pixels(canvas: PinholeCanvas, camera_at_origin: "Camera", canvas_px: np.ndarray) -> np.ndarray:
    """(P, 2) canvas pixels → (P, 2) image pixels: their rays, projected with distortion."""
    if canvas.is_identity:
        return canvas_px
    rays = np.column_stack([(canvas_px[:, 0] - canvas.cx_px) / canvas.fx_px, (canvas_px[:, 1] - canvas.cy_px) / canvas.fy_px,
                            np.ones(len(canvas_px))])
    return camera_at_origin.project(rays)


def _owned_nearby(canvas_ids: np.ndarray, pixels: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(P,) bool: whether the canvas pixel nearest each point, or one of its 8 neighbours, is
    owned by one of the point's faces.

    Args:
        canvas_ids: (h, w) face ids, -1 empty.
        pixels: (P, 2) x, y in the window.
        faces: (P, 2) the faces that count for each point (-1: none).
    """
    height, width = canvas_ids.shape
    col = np.rint(pixels[:, 0]).astype(np.int64)
    row = np.rint(pixels[:, 1]).astype(np.int64)
    candidates = np.flatnonzero((col >= 0) & (col < width) & (row >= 0) & (row < height))
    padded = np.pad(canvas_ids, 1, constant_values=-1)
    visible = np.zeros(len(pixels), dtype=bool)
    # the pixel itself first (most points), the 8 neighbours only for the others
    for dy, dx in ((1, 1), (0, 0), (0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1), (2, 2)):
        owner = padded[row[candidates] + dy, col[candidates] + dx]
        wanted = faces[candidates]
        hit = (owner >= 0) & ((owner == wanted[:, 0]) | (owner == wanted[:, 1]))
        visible[candidates[hit]] = True
        candidates = candidates[~hit]
        if candidates.size == 0:
            break
    return visible

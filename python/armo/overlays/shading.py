"""The shaded mesh: Lambert's shade per face, blended over the image (``style="shaded"``).

Each face is lit by a light at the camera: with ``n`` the face's normal and ``c`` its centre in
the camera frame, its shade is ``s = a + (1 − a) |n·c| / (|n| |c|)`` (``a`` the ambient part;
the absolute value makes it independent of the winding). Its pixels of the image (the warped
triangle-id buffer) are blended over the image: ``out = (1 − α) image + α s colour``.
"""

from __future__ import annotations

import numpy as np

from armo.overlays.options import OverlayOptions
from armo.overlays.raster import MeshRaster

__all__ = ["face_shades", "draw_shaded"]


def face_shades(vertices_in_camera: np.ndarray, faces: np.ndarray, ambient: float) -> np.ndarray:
    """(F,) float32 Lambert shade of each face under a light at the camera, ``ambient..1``.

    Args:
        vertices_in_camera: (N, 3) float64, metres, camera frame.
        faces: (F, 3) int vertex indices.
    """
    corners = vertices_in_camera[faces]  # (F, 3, 3)
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    centre = corners.sum(axis=1)  # 3 × the centre: the scale cancels in the cosine
    with np.errstate(divide="ignore", invalid="ignore"):
        cosine = np.abs(np.einsum("ij,ij->i", normal, centre)) / np.sqrt(
            np.einsum("ij,ij->i", normal, normal) * np.einsum("ij,ij->i", centre, centre))
    cosine = np.nan_to_num(cosine, nan=0.0)
    return (ambient + (1.0 - ambient) * cosine).astype(np.float32)


def draw_shaded(out: np.ndarray, raster: MeshRaster, faces: np.ndarray, options: OverlayOptions) -> None:
    """Blends the shaded faces of ``raster`` over ``out`` ((H, W, 3) uint8 RGB, in place).

    ``faces``: (F, 3) int vertex indices, the mesh ``raster`` was rasterized from.
    """
    x0, y0, x1, y1 = raster.image_box
    ids = raster.image_ids
    covered = ids >= 0
    face_of_pixel = ids[covered]
    # shade only the faces that show (a third of the mesh or less)
    shown = np.zeros(len(faces), dtype=bool)
    shown[face_of_pixel] = True
    shown_faces = np.flatnonzero(shown)
    shades = np.zeros(len(faces), dtype=np.float32)
    shades[shown_faces] = face_shades(raster.vertices_in_camera, faces[shown_faces], options.ambient)
    colour = np.asarray(options.mesh_colour_rgb, dtype=np.float32)
    box = out[y0:y1, x0:x1]
    under = box[covered].astype(np.float32)
    mesh = shades[face_of_pixel][:, None] * colour
    box[covered] = (under + np.float32(options.alpha) * (mesh - under) + 0.5).astype(np.uint8)

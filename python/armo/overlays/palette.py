"""Colours of the overlays: one fixed colour per keypoint index, the same in every frame, camera
and video, the same as every other picture of armo's (:mod:`armo.colours`)."""

from __future__ import annotations

from armo.colours import keypoint_colours_rgb

__all__ = ["KEYPOINT_PALETTE_RGB", "MESH_COLOUR_RGB", "keypoint_colour_rgb"]

#: RGB of keypoint ``k`` is ``KEYPOINT_PALETTE_RGB[k % 20]``: armo's keypoint colours
#: (:mod:`armo.colours`), the same as in the report's figures and the 3D viewer.
KEYPOINT_PALETTE_RGB: tuple[tuple[int, int, int], ...] = tuple(
    (int(r), int(g), int(b)) for r, g, b in keypoint_colours_rgb(20)
)

#: Default colour of the mesh (a light sky blue: stands out on grey infrared images).
MESH_COLOUR_RGB: tuple[int, int, int] = (64, 196, 255)


def keypoint_colour_rgb(index: int) -> tuple[int, int, int]:
    """The RGB colour (0..255 each) of keypoint ``index`` of the model."""
    return KEYPOINT_PALETTE_RGB[int(index) % len(KEYPOINT_PALETTE_RGB)]

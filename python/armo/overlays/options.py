"""How an overlay is drawn: :class:`OverlayOptions` (style, colours, sizes, the rasterizer's settings)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Optional

from armo.overlays.errors import OverlayInputError
from armo.overlays.palette import MESH_COLOUR_RGB

__all__ = ["OverlayOptions", "STYLES"]

#: Ways of drawing the mesh: Lambert-shaded faces, visible edges, or no mesh (keypoints only).
STYLES = ("shaded", "wireframe", "none")


@dataclass(frozen=True)
class OverlayOptions:
    """How an overlay is drawn.

    Attributes:
        style: ``"shaded"``, ``"wireframe"`` or ``"none"`` (see :data:`STYLES`).
        alpha: opacity of the mesh (faces or lines) over the image, 0..1.
        mesh_colour_rgb: the mesh's colour, 0..255 each.
        ambient: shade of a face seen edge-on, 0..1 (1: flat colour).
        keypoints: draw the mesh's keypoints.
        detections: draw the detected 2D keypoints (when given) and lines to the mesh's keypoints.
        min_confidence: detections with a confidence at or below this are not drawn.
        keypoint_radius_px: radius of the mesh keypoints' discs, pixels.
        detection_radius_px: radius of the detections' rings, pixels.
        line_width_px: width of wireframe lines and detection lines, pixels (integer).
        display_range: (lo, hi) mapped to black and white for 16-bit and float images (None:
            each image's 1st and 99th percentiles).
        near_m: the rasterizer's near plane, metres.
        cull_back_faces: skip faces turned away from the camera when rasterizing (2-3× faster;
            a closed, consistently wound mesh such as armo's models looks the same: the
            nearest face of every pixel faces the camera). Turn off for open meshes.
    """

    style: str = "shaded"
    alpha: float = 0.6
    mesh_colour_rgb: tuple[int, int, int] = MESH_COLOUR_RGB
    ambient: float = 0.3
    keypoints: bool = True
    detections: bool = True
    min_confidence: float = 0.0
    keypoint_radius_px: float = 3.0
    detection_radius_px: float = 5.5
    line_width_px: int = 1
    display_range: Optional[tuple[float, float]] = None
    near_m: float = 1e-3
    cull_back_faces: bool = True

    def __post_init__(self) -> None:
        if self.style not in STYLES:
            raise OverlayInputError(f"style must be one of {', '.join(STYLES)}; got {self.style!r}")
        for name in ("alpha", "ambient"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise OverlayInputError(f"{name} must be between 0 and 1, got {value}")
        colour = tuple(self.mesh_colour_rgb)
        if len(colour) != 3 or not all(0 <= int(c) <= 255 for c in colour):
            raise OverlayInputError(f"mesh_colour_rgb must be three integers 0..255, got {self.mesh_colour_rgb}")
        for name in ("keypoint_radius_px", "detection_radius_px", "near_m"):
            if not getattr(self, name) > 0:
                raise OverlayInputError(f"{name} must be positive, got {getattr(self, name)}")
        if int(self.line_width_px) < 1:
            raise OverlayInputError(f"line_width_px must be at least 1, got {self.line_width_px}")

    @classmethod
    def make(cls, options: Optional["OverlayOptions"] = None, **option_values: Any) -> "OverlayOptions":
        """``options`` (default: the defaults) with the fields of ``option_values`` replaced."""
        options = options or cls()
        if option_values:
            unknown = set(option_values) - {f.name for f in dataclasses.fields(cls)}
            if unknown:
                raise TypeError(f"unknown overlay option(s) {sorted(unknown)}; see armo.overlays.OverlayOptions")
            options = dataclasses.replace(options, **option_values)
        return options

"""Overlays of the fitted mesh on the camera images: per frame, as MP4 videos and as PNG grids.

::

    import armo
    from armo.overlays import VideoSource, write_overlay_video, overlay_grid

    results = armo.load_results("results.h5")
    write_overlay_video(results, "cam_0", VideoSource("cam_0.mp4"), "cam_0_overlay.mp4", style="wireframe")

The mesh is rasterized by the Rust core's z-buffer in each camera's pinhole canvas and warped
into the distorted image (:mod:`~armo.overlays.canvas`, :mod:`~armo.overlays.raster`), shaded
(:mod:`~armo.overlays.shading`) or drawn as visible edges (:mod:`~armo.overlays.wireframe`), with
the mesh's keypoints and the detected 2D keypoints (:mod:`~armo.overlays.render`,
:mod:`~armo.overlays.markers`). Modules:
:mod:`~armo.overlays.sources` (arrays, videos, RealSense recordings, synthetic sessions),
:mod:`~armo.overlays.frames` (matching frames to the results), :mod:`~armo.overlays.video`
(MP4), :mod:`~armo.overlays.grid` (PNG), :mod:`~armo.overlays.cli` (``armo-fit overlay``).
See docs/overlays.md. PyAV and OpenCV are imported when used.
"""

from armo.overlays.errors import OverlayInputError, OverlaySourceNotFoundError
from armo.overlays.frames import overlay_frame, overlay_frames
from armo.overlays.grid import overlay_grid, spread_frames
from armo.overlays.palette import KEYPOINT_PALETTE_RGB, MESH_COLOUR_RGB, keypoint_colour_rgb
from armo.overlays.options import STYLES, OverlayOptions
from armo.overlays.raster import MeshRaster
from armo.overlays.render import OverlayRenderer
from armo.overlays.sources import ArraySource, FrameSource, RecordingSource, SyntheticSource, VideoSource, open_source
from armo.overlays.video import Mp4Writer, OverlayVideo, write_overlay_video

__all__ = [
    "ArraySource",
    "FrameSource",
    "KEYPOINT_PALETTE_RGB",
    "MESH_COLOUR_RGB",
    "MeshRaster",
    "Mp4Writer",
    "OverlayInputError",
    "OverlayOptions",
    "OverlayRenderer",
    "OverlaySourceNotFoundError",
    "OverlayVideo",
    "RecordingSource",
    "STYLES",
    "SyntheticSource",
    "VideoSource",
    "keypoint_colour_rgb",
    "open_source",
    "overlay_frame",
    "overlay_frames",
    "overlay_grid",
    "spread_frames",
    "write_overlay_video",
]

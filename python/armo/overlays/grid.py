"""A PNG of overlays, frames × cameras: :func:`overlay_grid`, :func:`spread_frames`.

Row ``i`` shows frame ``frames[i]``, column ``j`` camera ``j`` of ``sources_by_camera`` (in
its order), each cell the camera's full image, labelled with camera and frame in its corner.
Cameras of different sizes get cells of the largest size, padded with black at the right and
bottom. Each source is read once, keeping only the requested frames.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Optional, Sequence, Union

import numpy as np

from armo.overlays.errors import OverlayInputError
from armo.overlays.frames import camera_index, overlay_frames, select_frames
from armo.overlays.options import OverlayOptions

if TYPE_CHECKING:
    from armo.overlays.sources import FrameSource
    from armo.results import Results

__all__ = ["overlay_grid", "spread_frames"]

PathLike = Union[str, "os.PathLike[str]"]


def spread_frames(results: "Results", count: int, *, frames: Any = None) -> np.ndarray:
    """``count`` recording frame numbers spread evenly over the fitted frames (of ``frames``,
    see :data:`armo.overlays.frames.FrameSelection`), first and last included."""
    if count < 1:
        raise OverlayInputError(f"the grid needs at least 1 frame, got {count}")
    positions = select_frames(results, frames)
    picks = np.unique(np.rint(np.linspace(0, len(positions) - 1, min(count, len(positions)))).astype(np.int64))
    return np.asarray(results.frame_indices, dtype=np.int64)[positions[picks]]


def overlay_grid(
    results: "Results",
    sources_by_camera: Mapping[Union[str, int], "FrameSource"],
    frames: Sequence[int],
    path: PathLike,
    *,
    labels: bool = True,
    options: Optional[OverlayOptions] = None,
    **option_values: Any,
) -> np.ndarray:
    """Writes a PNG grid of overlays: one row per frame, one column per camera.

    Args:
        results: fitted results.
        sources_by_camera: camera name (or index) → that camera's images.
        frames: recording frame numbers (entries of ``results.frame_indices``), one row each.
        path: the PNG to write.
        labels: write "camera, frame N" in each cell's corner.
        options, option_values: :class:`OverlayOptions`.

    Returns:
        the grid, (rows × H, columns × W, 3) uint8 RGB.

    Raises:
        OverlayInputError: an unknown camera or frame, frames a source lacks.
        OSError: the PNG cannot be written.
    """
    import cv2

    if not sources_by_camera:
        raise OverlayInputError("overlay_grid needs at least one camera's source")
    numbers = [int(f) for f in frames]
    if not numbers:
        raise OverlayInputError("overlay_grid needs at least one frame")
    select_frames(results, numbers)  # unknown frames fail before any decoding
    cameras = [camera_index(results, camera) for camera in sources_by_camera]
    sizes = [results.cameras[c].image_size_px for c in cameras]
    cell_width, cell_height = max(s[0] for s in sizes), max(s[1] for s in sizes)
    grid = np.zeros((len(numbers) * cell_height, len(cameras) * cell_width, 3), dtype=np.uint8)
    row_of = {n: i for i, n in enumerate(numbers)}
    for j, (c, source) in enumerate(zip(cameras, sources_by_camera.values())):
        for number, rgb in overlay_frames(results, c, source, frames=numbers, options=options, **option_values):
            if labels:
                _label(rgb, f"{results.cameras.names[c]}, frame {number}")
            i = row_of[number]
            grid[i * cell_height:i * cell_height + rgb.shape[0], j * cell_width:j * cell_width + rgb.shape[1]] = rgb
    path = Path(path)
    if not cv2.imwrite(str(path), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write the grid PNG {str(path)!r} (is the folder there and writable, the suffix .png?)")
    return grid


def _label(rgb: np.ndarray, text: str) -> None:
    """Writes ``text`` in the top-left corner (white on a dark outline, readable on any image)."""
    import cv2

    scale = max(rgb.shape[1] / 1280.0, 0.35)
    origin = (6, 6 + int(round(22 * scale)))
    cv2.putText(rgb, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(rgb, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)

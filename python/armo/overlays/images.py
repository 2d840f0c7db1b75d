"""Camera images made ready to draw on: :func:`to_rgb` (grey, 16-bit, depth or RGB → RGB bytes)."""

from __future__ import annotations

from typing import Optional

import numpy as np

from armo.overlays.errors import OverlayInputError

__all__ = ["to_rgb", "grey_for_display"]

#: Percentiles of the valid pixels mapped to black and white when no display range is given.
_AUTO_RANGE_PERCENTILES = (1.0, 99.0)


def grey_for_display(image: np.ndarray, display_range: Optional[tuple[float, float]] = None) -> np.ndarray:
    """(H, W) uint16 or float (raw depth, metres, 16-bit infrared) → (H, W) uint8, linear.

    Pixels that are 0, NaN or infinite (no depth) stay black; the others map ``lo → 0, hi → 255``
    with ``(lo, hi) = display_range``, or the 1st and 99th percentiles of the valid pixels of this
    image (a video is steadier with a fixed ``display_range``).
    """
    values = np.asarray(image, dtype=np.float32)
    valid = np.isfinite(values) & (values != 0)
    if display_range is None:
        sample = values[::4, ::4][valid[::4, ::4]]  # percentiles of a subsample: 16× cheaper, same range
        if sample.size == 0:
            return np.zeros(values.shape, dtype=np.uint8)
        lo, hi = (float(p) for p in np.percentile(sample, _AUTO_RANGE_PERCENTILES))
    else:
        lo, hi = (float(r) for r in display_range)
    scale = 255.0 / (hi - lo) if hi > lo else 0.0
    grey = np.clip((values - lo) * scale, 0.0, 255.0)
    grey[~valid] = 0.0
    return grey.astype(np.uint8)


def to_rgb(
    image: np.ndarray,
    *,
    image_size_px: Optional[tuple[int, int]] = None,
    where: str = "image",
    display_range: Optional[tuple[float, float]] = None,
) -> np.ndarray:
    """A camera image as a new (H, W, 3) uint8 RGB array to draw on.

    Args:
        image: (H, W) uint8 grey; (H, W) uint16 or float grey or depth (see :func:`grey_for_display`);
            (H, W, 3) uint8 RGB; (H, W, 4) uint8 RGBA (alpha dropped).
        image_size_px: the camera's (width, height); a different size is an error.
        where: what the image is, for messages ("camera 'cam_0', frame 12").
        display_range: (lo, hi) of 16-bit and float images.

    Raises:
        OverlayInputError: an image of another shape, dtype or size.
    """
    array = np.asarray(image)
    if array.ndim == 2:
        height, width = array.shape
    elif array.ndim == 3 and array.shape[2] in (3, 4):
        height, width = array.shape[:2]
        if array.dtype != np.uint8:
            raise OverlayInputError(f"{where}: a colour image must be uint8 RGB, got {array.dtype}")
    else:
        raise OverlayInputError(f"{where}: image has shape {array.shape}, expected (H, W) grey or (H, W, 3) RGB")
    if image_size_px is not None and (width, height) != tuple(image_size_px):
        raise OverlayInputError(
            f"{where}: image is {width}×{height} px, but the camera's image is "
            f"{image_size_px[0]}×{image_size_px[1]} px; is this the right camera's video?"
        )
    if array.ndim == 3:
        return np.array(array[..., :3], dtype=np.uint8, order="C")
    if array.dtype == np.uint8:
        grey = array
    elif array.dtype.kind in "uif":
        grey = grey_for_display(array, display_range)
    else:
        raise OverlayInputError(f"{where}: image dtype {array.dtype} is not an image (uint8, uint16 or float)")
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(grey), cv2.COLOR_GRAY2RGB)

"""Keypoint markers: anti-aliased discs and rings at sub-pixel centres, and line segments.

A marker's coverage of a pixel is computed from the distance ``d`` between the pixel's centre
(integer coordinates, OpenCV's convention) and the marker's centre: ``clip(r + ½ − d, 0, 1)``
for a disc of radius ``r`` (and ``clip(r + 3/2 − d, 0, 1)`` for its 1 px outline),
``clip(w/2 + ½ − |d − r|, 0, 1)`` for a ring of width ``w``. Both are symmetric about the
centre, so a marker's intensity centroid is its centre to a few hundredths of a pixel. The
coverage of all markers is computed at once; they are then blended one after the other, in
order, so later markers lie on top.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

__all__ = ["draw_discs", "draw_rings", "draw_segments", "draw_coloured_segments"]

#: Sub-pixel bits of cv2's line coordinates (1/16 px).
_SHIFT_BITS = 4


def _windows(centres_px: np.ndarray, reach_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Square windows around each centre: (M, 2) int top-left (x, y), (M, S, S) distances of
    their pixel centres to the marker's centre, and the kept rows of ``centres_px``."""
    keep = np.flatnonzero(np.isfinite(centres_px).all(axis=1))
    centres = centres_px[keep]
    half = int(np.ceil(reach_px))
    origin = np.rint(centres).astype(np.int64) - half
    grid = np.arange(2 * half + 1, dtype=np.float64)
    dx = origin[:, 0, None] + grid[None, :] - centres[:, 0, None]  # (M, S)
    dy = origin[:, 1, None] + grid[None, :] - centres[:, 1, None]
    distance = np.sqrt(dy[:, :, None] ** 2 + dx[:, None, :] ** 2)  # (M, S, S): rows y, columns x
    return origin, distance, keep


def _blend(image: np.ndarray, origin: np.ndarray, alpha: np.ndarray, premultiplied: np.ndarray) -> None:
    """``image ← image (1 − alpha) + premultiplied`` in each window, one after the other (later
    markers on top).

    Args:
        origin: (M, 2) int top-left (x, y) of each window.
        alpha: (M, S, S) float32; premultiplied: (M, S, S, 3) float32.
    """
    height, width = image.shape[:2]
    size = alpha.shape[1]
    keep = 1.0 - alpha[..., None]
    for (x, y), kept, added in zip(origin.tolist(), keep, premultiplied):
        x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + size, width), min(y + size, height)
        if x1 <= x0 or y1 <= y0:
            continue
        window = image[y0:y1, x0:x1]
        blended = window * kept[y0 - y:y1 - y, x0 - x:x1 - x] + added[y0 - y:y1 - y, x0 - x:x1 - x]
        window[...] = blended + 0.5  # float → uint8 truncates: + 0.5 rounds


def draw_discs(image: np.ndarray, centres_px: np.ndarray, radius_px: float, colours_rgb: np.ndarray,
               *, outline_rgb: Optional[Sequence[int]] = (0, 0, 0)) -> None:
    """Draws filled discs (in place) on (H, W, 3) uint8 ``image``, each with a 1 px outline.

    Args:
        centres_px: (M, 2) x, y pixels (sub-pixel; pixel centres at integer coordinates); rows
            that are not finite are skipped.
        radius_px: radius of the coloured discs, pixels.
        colours_rgb: (M, 3) colours, 0..255.
        outline_rgb: the colour of the ring around each disc (None: no outline).
    """
    centres = np.asarray(centres_px, dtype=np.float64).reshape(-1, 2)
    r = float(radius_px)
    origin, distance, keep = _windows(centres, r + 2.0)
    if keep.size == 0:
        return
    fill = np.clip(r + 0.5 - distance, 0.0, 1.0).astype(np.float32)[..., None]
    colours = np.asarray(colours_rgb, dtype=np.float32).reshape(-1, 3)[keep][:, None, None, :]
    if outline_rgb is None:
        alpha, premultiplied = fill[..., 0], fill * colours
    else:
        # fill over outline over image, in one blend: 1 − (1 − a_o)(1 − a_f), o a_o (1 − a_f) + f a_f
        outline = np.clip(r + 1.5 - distance, 0.0, 1.0).astype(np.float32)[..., None]
        alpha = (1.0 - (1.0 - outline) * (1.0 - fill))[..., 0]
        premultiplied = np.asarray(outline_rgb, dtype=np.float32) * outline * (1.0 - fill) + colours * fill
    _blend(image, origin, alpha, premultiplied)


def draw_rings(image: np.ndarray, centres_px: np.ndarray, radius_px: float, colours_rgb: np.ndarray,
               *, width_px: float = 1.5) -> None:
    """Draws rings (in place) of mean radius ``radius_px`` and width ``width_px`` centred at
    ``centres_px`` ((M, 2) x, y pixels, sub-pixel) in ``colours_rgb`` ((M, 3), 0..255)."""
    centres = np.asarray(centres_px, dtype=np.float64).reshape(-1, 2)
    r, half = float(radius_px), 0.5 * float(width_px)
    origin, distance, keep = _windows(centres, r + half + 1.0)
    if keep.size == 0:
        return
    alpha = np.clip(half + 0.5 - np.abs(distance - r), 0.0, 1.0).astype(np.float32)
    colours = np.asarray(colours_rgb, dtype=np.float32).reshape(-1, 3)[keep][:, None, None, :]
    _blend(image, origin, alpha, alpha[..., None] * colours)


def _fixed_point(starts_px: np.ndarray, ends_px: np.ndarray, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(S, 2, 2) int32 segments in cv2's fixed point (finite rows only), and the kept rows."""
    starts, ends = np.asarray(starts_px, dtype=np.float64), np.asarray(ends_px, dtype=np.float64)
    keep = np.flatnonzero(np.isfinite(starts).all(axis=1) & np.isfinite(ends).all(axis=1))
    # far-away points would overflow cv2's fixed point: clip to a margin around the image
    bound = np.array([2 * shape[1] + 16, 2 * shape[0] + 16], dtype=np.float64)
    segments = np.clip(np.stack([starts[keep], ends[keep]], axis=1), -bound, bound)
    return np.rint(segments * (1 << _SHIFT_BITS)).astype(np.int32), keep


def draw_segments(image: np.ndarray, starts_px: np.ndarray, ends_px: np.ndarray, colour_rgb: Sequence[int],
                  *, thickness_px: int = 1) -> None:
    """Draws anti-aliased line segments (in place), all in one colour, in one cv2 call.

    Args:
        image: (H, W, 3) uint8, C-contiguous (cv2 draws into it).
        starts_px, ends_px: (S, 2) x, y pixels (sub-pixel, kept to 1/16 px); non-finite rows skipped.
    """
    import cv2

    segments, keep = _fixed_point(starts_px, ends_px, image.shape)
    if keep.size:
        cv2.polylines(image, segments, False, tuple(int(c) for c in colour_rgb), int(thickness_px), cv2.LINE_AA,
                      shift=_SHIFT_BITS)


def draw_coloured_segments(image: np.ndarray, starts_px: np.ndarray, ends_px: np.ndarray, colours_rgb: np.ndarray,
                           *, thickness_px: int = 1) -> None:
    """Draws anti-aliased line segments (in place), segment ``s`` in ``colours_rgb[s]``."""
    import cv2

    segments, keep = _fixed_point(starts_px, ends_px, image.shape)
    colours = np.asarray(colours_rgb).reshape(-1, 3)[keep].tolist()
    for (start, end), colour in zip(segments.tolist(), colours):
        cv2.line(image, tuple(start), tuple(end), tuple(int(c) for c in colour), int(thickness_px), cv2.LINE_AA,
                 shift=_SHIFT_BITS)


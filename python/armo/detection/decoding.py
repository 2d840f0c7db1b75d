"""Heatmaps → sub-pixel keypoints, segmentation logits → class masks (docs/detector.md, "Decoding").

Sub-pixel peaks: with L = log h, g its central-difference gradient and H its Hessian over the
3 × 3 cells around the arg-max, the second-order Taylor expansion L(p + d) ≈ L + gᵀd + ½ dᵀHd
is maximal at d = −H⁻¹g (DARK, Zhang et al., CVPR 2020). A Gaussian heatmap has a quadratic
log, so its peak is found exactly; where H is not negative definite the offset is taken per
axis where that axis is concave, else 0. Offsets are clamped to half a cell: the arg-max cell
already holds the peak to within that.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from armo.detection.geometry import Placement

__all__ = ["heatmap_peaks", "class_masks"]

LOG_FLOOR = 1e-10


def heatmap_peaks(heatmaps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, K, h, w) heatmaps in [0, 1] → ((N, K, 2) sub-pixel peaks (u, v) in grid cells,
    (N, K) peak values). Cells beyond the border repeat the border's."""
    n, k, h, w = heatmaps.shape
    flat = heatmaps.reshape(n, k, h * w)
    best = np.argmax(flat, axis=2)
    peak = np.take_along_axis(flat, best[..., None], axis=2)[..., 0].astype(np.float64)
    v, u = np.divmod(best, w)
    nn, kk = np.meshgrid(np.arange(n), np.arange(k), indexing="ij")

    def at(dv: int, du: int) -> np.ndarray:
        cell = heatmaps[nn, kk, np.clip(v + dv, 0, h - 1), np.clip(u + du, 0, w - 1)]
        return np.log(np.maximum(cell.astype(np.float64), LOG_FLOOR))

    centre = at(0, 0)
    right, left, down, up = at(0, 1), at(0, -1), at(1, 0), at(-1, 0)
    gx, gy = 0.5 * (right - left), 0.5 * (down - up)
    dxx, dyy = right - 2.0 * centre + left, down - 2.0 * centre + up
    dxy = 0.25 * (at(1, 1) - at(1, -1) - at(-1, 1) + at(-1, -1))
    det = dxx * dyy - dxy * dxy
    definite = (dxx < 0) & (det > 0)
    safe_det = np.where(definite, det, 1.0)
    ox = np.where(definite, -(dyy * gx - dxy * gy) / safe_det, np.where(dxx < 0, -gx / np.where(dxx < 0, dxx, -1.0), 0.0))
    oy = np.where(definite, -(dxx * gy - dxy * gx) / safe_det, np.where(dyy < 0, -gy / np.where(dyy < 0, dyy, -1.0), 0.0))
    offsets = np.clip(np.stack([ox, oy], axis=-1), -0.5, 0.5)
    return np.stack([u, v], axis=-1).astype(np.float64) + offsets, peak


def _argmax_classes(values: np.ndarray) -> np.ndarray:
    """(S, ...) → (...) uint8 index of the largest, first on ties, by S − 1 comparisons (several
    times faster than ``np.argmax(axis=0)`` over a short leading axis)."""
    best = values[0].copy()
    index = np.zeros(values.shape[1:], np.uint8)
    for k in range(1, len(values)):
        larger = values[k] > best
        index[larger] = k
        np.maximum(best, values[k], out=best)
    return index


def _axis_samples(scale: float, offset: float, count: int, cells: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bilinear sampling along one axis: grid coordinate of each of ``count`` pixels, clamped
    to the grid (a replicated border), as lower cell, upper cell and the upper cell's weight."""
    coordinate = np.clip(scale * np.arange(count) + offset, 0.0, cells - 1)
    lower = np.minimum(np.floor(coordinate).astype(np.intp), max(cells - 2, 0))
    upper = np.minimum(lower + 1, cells - 1)
    return lower, upper, coordinate - lower


def _pixels_of_cells(cell_rows: np.ndarray, cell_cols: np.ndarray, y0: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The image pixels whose lower sampling cell is one of the given cells. ``y0`` and ``x0``
    do not decrease, so each cell's pixels are a rectangle of rows × columns."""
    row_start = np.searchsorted(y0, cell_rows, side="left")
    row_count = np.searchsorted(y0, cell_rows, side="right") - row_start
    col_start = np.searchsorted(x0, cell_cols, side="left")
    col_count = np.searchsorted(x0, cell_cols, side="right") - col_start
    sizes = row_count * col_count
    which = np.repeat(np.arange(len(sizes)), sizes)
    local = np.arange(int(sizes.sum())) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    return row_start[which] + local // col_count[which], col_start[which] + local % col_count[which]


def class_masks(logits: np.ndarray, place: "Placement") -> list[np.ndarray]:
    """(N, S, h, w) logits of images placed alike (one batch) → N (H, W) uint8 masks at the
    images' resolution: every class's logits resampled bilinearly onto the image's pixel grid,
    then the arg-max class.

    A bilinear sample is a convex combination of four cells' logits, so where the same class wins
    in all four cells it wins in the sample: those pixels take that class without resampling, and
    only pixels between cells of different classes (the boundaries) are interpolated.
    """
    n, s, h, w = logits.shape
    width, height = place.image_size
    affine = place.image_to_grid_affine(w, h)
    x0, x1, fx = _axis_samples(affine[0, 0], affine[0, 2], width, w)  # the same for every image
    y0, y1, fy = _axis_samples(affine[1, 1], affine[1, 2], height, h)
    masks = []
    for i in range(n):
        cells = _argmax_classes(logits[i])  # (h, w)
        # does cell (i, j) agree with its neighbours (i, j+1), (i+1, j), (i+1, j+1)? (the last
        # row and column are their own neighbours, as the clamped samples are)
        right = np.concatenate([cells[:, 1:], cells[:, -1:]], axis=1)
        down = np.concatenate([cells[1:], cells[-1:]], axis=0)
        diagonal = np.concatenate([right[1:], right[-1:]], axis=0)
        agree = (cells == right) & (cells == down) & (cells == diagonal)
        same = cells.take(y0, axis=0).take(x0, axis=1)
        rows, cols = _pixels_of_cells(*np.nonzero(~agree), y0, x0)
        if len(rows):
            top, bottom = y0[rows] * w, y1[rows] * w
            left, right_col = x0[cols], x1[cols]
            wy, wx = fy[rows], fx[cols]
            z = logits[i].reshape(s, h * w).astype(np.float64)
            blended = ((1 - wy) * ((1 - wx) * z.take(top + left, axis=1) + wx * z.take(top + right_col, axis=1))
                       + wy * ((1 - wx) * z.take(bottom + left, axis=1) + wx * z.take(bottom + right_col, axis=1)))
            same[rows, cols] = _argmax_classes(blended)
        masks.append(same)
    return masks

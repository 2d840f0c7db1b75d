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
    (N, K) peak values)."""
    n, k, h, w = heatmaps.shape
    flat = heatmaps.reshape(n, k, h * w)
    best = np.argmax(flat, axis=2)
    peak = np.take_along_axis(flat, best[..., None], axis=2)[..., 0].astype(np.float64)
    v, u = np.divmod(best, w)
    log_h = np.log(np.maximum(np.pad(heatmaps, ((0, 0), (0, 0), (1, 1), (1, 1)), mode="edge").astype(np.float64), LOG_FLOOR))
    nn, kk = np.meshgrid(np.arange(n), np.arange(k), indexing="ij")

    def at(dv: int, du: int) -> np.ndarray:
        return log_h[nn, kk, v + 1 + dv, u + 1 + du]

    centre = at(0, 0)
    gx, gy = 0.5 * (at(0, 1) - at(0, -1)), 0.5 * (at(1, 0) - at(-1, 0))
    dxx, dyy = at(0, 1) - 2.0 * centre + at(0, -1), at(1, 0) - 2.0 * centre + at(-1, 0)
    dxy = 0.25 * (at(1, 1) - at(1, -1) - at(-1, 1) + at(-1, -1))
    det = dxx * dyy - dxy * dxy
    definite = (dxx < 0) & (det > 0)
    safe_det = np.where(definite, det, 1.0)
    ox = np.where(definite, -(dyy * gx - dxy * gy) / safe_det, np.where(dxx < 0, -gx / np.where(dxx < 0, dxx, -1.0), 0.0))
    oy = np.where(definite, -(dxx * gy - dxy * gx) / safe_det, np.where(dyy < 0, -gy / np.where(dyy < 0, dyy, -1.0), 0.0))
    offsets = np.clip(np.stack([ox, oy], axis=-1), -0.5, 0.5)
    return np.stack([u, v], axis=-1).astype(np.float64) + offsets, peak


def class_masks(logits: np.ndarray, places: "list[Placement]") -> list[np.ndarray]:
    """(N, S, h, w) logits → N (H, W) uint8 masks at each image's own resolution: every class's
    logits resampled bilinearly onto the image's pixel grid, then the arg-max class."""
    import cv2

    n, s, h, w = logits.shape
    masks = []
    for i in range(n):
        width, height = places[i].image_size
        affine = places[i].image_to_grid_affine(w, h)
        resampled = np.stack([
            cv2.warpAffine(np.ascontiguousarray(logits[i, c], dtype=np.float32), affine, (width, height),
                           flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
            for c in range(s)
        ])
        masks.append(np.argmax(resampled, axis=0).astype(np.uint8))
    return masks

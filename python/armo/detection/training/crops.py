"""Training crops: a random similarity transform of a labelled image around the animal, and the
targets at the network's stride (NumPy and OpenCV; no PyTorch).

The transform maps an image pixel p to the crop as p' = s·R_flip·(p − c) + (W/2 − 0.5, H/2 − 0.5)
(pixel centres at integers on both sides), with c the animal's centre jittered, s a random
scale and an optional horizontal mirror, which also swaps left and right keypoints. Heatmap
targets are Gaussians of σ cells on the stride-4 grid, whose cell u is centred on crop pixel
(u + 0.5)·4 − 0.5 (docs/detector.md): a keypoint at crop pixel x sits at cell (x + 0.5)/4 − 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from armo.detection.training.samples import LabelledImages, left_right_pairs

__all__ = ["CropSettings", "animal_centres", "random_crops", "heatmap_targets"]


@dataclass(frozen=True)
class CropSettings:
    width_px: int = 256
    height_px: int = 192
    scale_range: tuple[float, float] = (0.75, 1.35)
    centre_jitter_px: float = 50.0
    #: share of crops centred anywhere in the image, not on the animal: the background, treadmill
    #: and props far from the mouse must be classified too
    anywhere_share: float = 0.3
    flip: bool = True
    brightness_range: tuple[float, float] = (0.6, 1.5)
    noise_std: float = 4.0
    heatmap_sigma_cells: float = 1.5
    stride: int = 4


def animal_centres(samples: LabelledImages) -> np.ndarray:
    """The animal's centre per image: the mask's mouse pixels, else the labelled keypoints' mean."""
    centres = np.empty((len(samples), 2))
    for i in range(len(samples)):
        if samples.masks is not None and np.any(samples.masks[i] == 1):
            ys, xs = np.nonzero(samples.masks[i] == 1)
            centres[i] = xs.mean(), ys.mean()
        elif samples.visible[i].any():
            centres[i] = np.nanmean(samples.keypoints_px[i][samples.visible[i]], axis=0)
        else:
            centres[i] = samples.images.shape[2] / 2, samples.images.shape[1] / 2
    return centres


def heatmap_targets(keypoints_px: np.ndarray, visible: np.ndarray, width_px: int, height_px: int,
                    stride: int, sigma_cells: float) -> np.ndarray:
    """(B, K, 2) crop pixels, (B, K) visible → (B, K, H/stride, W/stride) float32 Gaussians."""
    gw, gh = width_px // stride, height_px // stride
    u = np.arange(gw, dtype=np.float32)[None, None, None, :]
    v = np.arange(gh, dtype=np.float32)[None, None, :, None]
    cells = (np.nan_to_num(keypoints_px) + 0.5) / stride - 0.5
    cu, cv = cells[..., 0][..., None, None], cells[..., 1][..., None, None]
    maps = np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2.0 * sigma_cells ** 2)).astype(np.float32)
    maps[~visible] = 0.0
    return maps


def random_crops(samples: LabelledImages, rng: np.random.Generator, count: int,
                 settings: CropSettings = CropSettings(), centres: Optional[np.ndarray] = None,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``count`` random crops: images (B, H, W) uint8, keypoints (B, K, 2) crop px, visible (B, K),
    masks (B, H, W) uint8 (255 where unknown: no mask, or outside the image). ``centres``:
    :func:`animal_centres` of the samples, computed once by callers that crop repeatedly."""
    import cv2

    w, h = settings.width_px, settings.height_px
    partner = np.array(left_right_pairs(samples.names))
    centres = animal_centres(samples) if centres is None else centres
    pick = rng.integers(0, len(samples), count)
    images = np.empty((count, h, w), np.uint8)
    masks = np.full((count, h, w), 255, np.uint8)
    keypoints = np.empty((count, len(samples.names), 2))
    visible = np.empty((count, len(samples.names)), bool)
    for b, i in enumerate(pick):
        scale = float(np.exp(rng.uniform(*np.log(settings.scale_range))))
        if rng.random() < settings.anywhere_share:
            centre = rng.uniform([0.0, 0.0], [samples.images.shape[2] - 1, samples.images.shape[1] - 1])
        else:
            centre = centres[i] + rng.normal(0.0, settings.centre_jitter_px / 2, 2)
        mirror = settings.flip and rng.random() < 0.5
        a = np.array([[-scale if mirror else scale, 0.0], [0.0, scale]])
        offset = np.array([w / 2 - 0.5, h / 2 - 0.5]) - a @ centre
        affine = np.hstack([a, offset[:, None]])
        image = cv2.warpAffine(samples.images[i], affine, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        gain = rng.uniform(*settings.brightness_range)
        noisy = image.astype(np.float32) * gain + rng.normal(0.0, settings.noise_std, image.shape)
        images[b] = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        if samples.masks is not None:
            masks[b] = cv2.warpAffine(samples.masks[i], affine, (w, h), flags=cv2.INTER_NEAREST,
                                      borderMode=cv2.BORDER_CONSTANT, borderValue=255)
        kp = samples.keypoints_px[i] @ a.T + offset
        vis = samples.visible[i].copy()
        if mirror:
            kp, vis = kp[partner], vis[partner]
        inside = (kp[:, 0] >= -0.5) & (kp[:, 0] <= w - 0.5) & (kp[:, 1] >= -0.5) & (kp[:, 1] <= h - 0.5)
        keypoints[b], visible[b] = kp, vis & inside & np.isfinite(kp).all(axis=1)
    return images, keypoints, visible, masks

"""Synthetic 2D keypoint detections: projection, pixel noise, occlusion, dropouts and outliers.

For one frame and view, each keypoint's true position is projected with the view's camera
(``armo.CameraGroup.project``) and then, in this order:

1. **out of view**: a keypoint that projects outside the image (or behind the camera) is missing;
2. **occlusion**: the scene (mouse, treadmill, head post) is rendered from the view; a keypoint
   whose pixel shows a surface nearer to the camera than the keypoint by more than
   ``occlusion_tolerance_m`` is hidden: a fraction ``occluded_report_fraction`` of hidden
   keypoints is reported anyway, with a low confidence and extra noise, the others are missing;
3. **visible** keypoints get Gaussian pixel noise ``noise_px`` and a confidence drawn from
   ``confidence_range``;
4. **gross outliers** (rate ``outlier_rate``): the position is replaced by the left/right
   partner's (``outlier_swap_fraction`` of them, keypoints with a partner only) or by a uniform
   random pixel, with a misleadingly high confidence (``outlier_confidence_range``);
5. **dropouts** (rate ``dropout_rate``): missing at random.

A missing detection is ``(NaN, NaN, 0)``. Every detection's kind is recorded (see
:data:`DETECTION_KINDS`) so that tests and evaluations can tell them apart.
"""

from __future__ import annotations

import numpy as np

from armo.synth.options import SynthOptions

__all__ = [
    "DETECTION_KINDS",
    "VISIBLE",
    "HIDDEN_REPORTED",
    "HIDDEN_MISSING",
    "OUT_OF_VIEW",
    "DROPOUT",
    "OUTLIER_RANDOM",
    "OUTLIER_SWAPPED",
    "left_right_partners",
    "visibility",
    "detect_frame",
]

DETECTION_KINDS = ("visible", "hidden_reported", "hidden_missing", "out_of_view", "dropout",
                   "outlier_random", "outlier_swapped")
"""What each detection is; ``SyntheticSession.detection_kinds`` holds indices into this tuple."""
VISIBLE, HIDDEN_REPORTED, HIDDEN_MISSING, OUT_OF_VIEW, DROPOUT, OUTLIER_RANDOM, OUTLIER_SWAPPED = range(7)


def left_right_partners(names: tuple[str, ...]) -> np.ndarray:
    """(K,) int64: index of each keypoint's mirror partner (``left_x`` ↔ ``right_x``, ``*_l`` ↔
    ``*_r``), -1 for midline keypoints."""
    index = {n: i for i, n in enumerate(names)}
    out = np.full(len(names), -1, dtype=np.int64)
    for i, n in enumerate(names):
        for a, b in (("left_", "right_"), ("right_", "left_")):
            if n.startswith(a) and b + n[len(a):] in index:
                out[i] = index[b + n[len(a):]]
        for a, b in (("_l", "_r"), ("_r", "_l")):
            if n.endswith(a) and n[: -len(a)] + b in index:
                out[i] = index[n[: -len(a)] + b]
    return out


def visibility(pixels: np.ndarray, depth_m: np.ndarray, depth_images: list[np.ndarray], tolerance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Which keypoints each view sees.

    Args:
        pixels: (C, K, 2) float64, projected positions, pixels (NaN where not projectable).
        depth_m: (C, K) float64, the keypoints' camera-frame z, metres.
        depth_images: C rendered depth images (H, W) float64, metres, +inf where empty.
        tolerance_m: the surface may be this much nearer than the keypoint and still count as it.

    Returns:
        in_view (C, K) bool: projects inside the image in front of the camera;
        visible (C, K) bool: in view and not hidden by a nearer surface.
    """
    n_views, n_keypoints = depth_m.shape
    in_view = np.zeros((n_views, n_keypoints), dtype=bool)
    visible = np.zeros((n_views, n_keypoints), dtype=bool)
    for c in range(n_views):
        height, width = depth_images[c].shape
        u, v = pixels[c, :, 0], pixels[c, :, 1]
        ok = np.isfinite(u) & np.isfinite(v) & (depth_m[c] > 0)
        ui = np.where(ok, np.floor(np.nan_to_num(u) + 0.5), -1).astype(np.int64)
        vi = np.where(ok, np.floor(np.nan_to_num(v) + 0.5), -1).astype(np.int64)
        ok &= (ui >= 0) & (ui < width) & (vi >= 0) & (vi < height)
        in_view[c] = ok
        surface = np.full(n_keypoints, np.inf)
        surface[ok] = depth_images[c][vi[ok], ui[ok]]
        visible[c] = ok & (surface >= depth_m[c] - tolerance_m)
    return in_view, visible


def detect_frame(
    rng: np.random.Generator,
    pixels: np.ndarray,
    depth_m: np.ndarray,
    depth_images: list[np.ndarray],
    image_sizes_px: list[tuple[int, int]],
    partners: np.ndarray,
    options: SynthOptions,
) -> tuple[np.ndarray, np.ndarray]:
    """The detections of one frame in every view.

    Args:
        pixels: (C, K, 2) float64, true projections, pixels.
        depth_m: (C, K) float64, keypoints' camera-frame depth, metres.
        depth_images: C rendered depth images, (H, W) float64, metres.
        image_sizes_px: C (width, height).
        partners: (K,) from :func:`left_right_partners`.

    Returns:
        detections (C, K, 3) float64: x px, y px, confidence (NaN, NaN, 0 when missing);
        kinds (C, K) int8, indices into :data:`DETECTION_KINDS`.
    """
    n_views, n_keypoints = depth_m.shape
    in_view, visible = visibility(pixels, depth_m, depth_images, options.occlusion_tolerance_m)
    kinds = np.full((n_views, n_keypoints), OUT_OF_VIEW, dtype=np.int8)
    hidden = in_view & ~visible
    reported = hidden & (rng.random((n_views, n_keypoints)) < options.occluded_report_fraction)
    kinds[visible] = VISIBLE
    kinds[hidden] = HIDDEN_MISSING
    kinds[reported] = HIDDEN_REPORTED

    out = np.full((n_views, n_keypoints, 3), np.nan)
    out[..., 2] = 0.0
    noise = rng.standard_normal((n_views, n_keypoints, 2))
    confidence = rng.uniform(*options.confidence_range, (n_views, n_keypoints))
    low_confidence = rng.uniform(*options.occluded_confidence_range, (n_views, n_keypoints))
    out[visible, :2] = pixels[visible] + options.noise_px * noise[visible]
    out[visible, 2] = confidence[visible]
    sigma_hidden = float(np.hypot(options.noise_px, options.occluded_noise_px))
    out[reported, :2] = pixels[reported] + sigma_hidden * noise[reported]
    out[reported, 2] = low_confidence[reported]

    # gross outliers: any keypoint, visible or not, may be hallucinated somewhere
    outlier = rng.random((n_views, n_keypoints)) < options.outlier_rate
    swap = outlier & (rng.random((n_views, n_keypoints)) < options.outlier_swap_fraction)
    outlier_confidence = rng.uniform(*options.outlier_confidence_range, (n_views, n_keypoints))
    sizes = np.asarray(image_sizes_px, float)  # (C, 2) width, height
    random_pixels = rng.random((n_views, n_keypoints, 2)) * sizes[:, None, :] - 0.5
    for c in range(n_views):
        for k in np.flatnonzero(outlier[c]):
            partner = partners[k]
            if swap[c, k] and partner >= 0 and in_view[c, partner]:
                out[c, k, :2] = pixels[c, partner] + options.noise_px * noise[c, k]
                kinds[c, k] = OUTLIER_SWAPPED
            else:
                out[c, k, :2] = random_pixels[c, k]
                kinds[c, k] = OUTLIER_RANDOM
            out[c, k, 2] = outlier_confidence[c, k]

    dropout = rng.random((n_views, n_keypoints)) < options.dropout_rate
    kinds[dropout] = DROPOUT
    missing = np.isin(kinds, (HIDDEN_MISSING, OUT_OF_VIEW, DROPOUT))
    out[missing, :2] = np.nan
    out[missing, 2] = 0.0
    return out, kinds

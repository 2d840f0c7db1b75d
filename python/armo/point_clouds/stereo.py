"""Stereo IR pairs to depth: rectification, semi-global matching, optional WLS filtering.

Steps (OpenCV; ``cv2`` with ``ximgproc`` for WLS, i.e. ``opencv-contrib-python``):

1. :func:`rectify_stereo`: the right sensor's pose relative to the left one,
   ``R = R_r R_lᵀ``, ``T = t_r − R t_l`` (both ``camera_from_world``), goes to
   ``cv2.stereoRectify`` (``CALIB_ZERO_DISPARITY``, ``alpha=0``) and
   ``cv2.initUndistortRectifyMap``; this also undistorts.
2. :func:`stereo_depth`: ``cv2.remap`` both images, ``cv2.StereoSGBM`` disparity
   (:class:`StereoOptions`), optionally ``cv2.ximgproc`` WLS filtering with the right matcher,
   then ``cv2.reprojectImageTo3D`` with ``Q``: for rectified focal ``f`` and baseline ``B``,
   ``Z = f B / d``.
3. :meth:`StereoDepth.points_in_world`: rectified-left points → left camera frame
   (``R1ᵀ``) → world (the left camera's ``world_from_camera``).

Defaults target 640×480 IR sensors 50 mm apart with fx ≈ 385–425 px viewing a mouse at
0.2–0.4 m: disparities 48–106 px, so ``num_disparities = 128`` from 0 (depth ≥ f B / 128 ≈
0.16 m), 5 px blocks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from armo.cameras import Camera
from armo.errors import InvalidValueError, MissingDependencyError, ShapeError

__all__ = ["StereoOptions", "StereoRectification", "StereoDepth", "rectify_stereo", "stereo_depth"]


def _cv2():
    import cv2  # heavy and optional: imported on use

    return cv2


@dataclass(frozen=True)
class StereoOptions:
    """Semi-global block matching (``cv2.StereoSGBM``) and WLS filter settings.

    Attributes:
        min_disparity: smallest disparity searched, px.
        num_disparities: number searched (a multiple of 16); pixels in the leftmost
            ``min_disparity + num_disparities`` columns get none.
        block_size: odd matching window, px.
        p1_per_pixel, p2_per_pixel: SGBM smoothness penalties per window pixel and channel
            (P1 = p1 · channels · block², OpenCV's recommended 8 and 32).
        disp12_max_diff: left-right consistency tolerance, px.
        uniqueness_ratio: percent margin of the best match over the second.
        speckle_window_size: largest speckle (px) removed; 0 disables.
        speckle_range: disparity variation within a speckle, px.
        pre_filter_cap: clip of the x-derivative prefilter.
        wls: apply the ``cv2.ximgproc`` WLS filter (needs the right matcher; fills holes and
            smooths along image edges; on Middlebury aloe it lowers the 2-px bad-pixel rate).
        wls_lambda, wls_sigma_color: WLS smoothness and edge sensitivity.
    """

    min_disparity: int = 0
    num_disparities: int = 128
    block_size: int = 5
    p1_per_pixel: int = 8
    p2_per_pixel: int = 32
    disp12_max_diff: int = 1
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100
    speckle_range: int = 2
    pre_filter_cap: int = 63
    wls: bool = False
    wls_lambda: float = 2000.0
    wls_sigma_color: float = 0.8

    def __post_init__(self) -> None:
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise InvalidValueError(f"num_disparities must be a positive multiple of 16, got {self.num_disparities}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise InvalidValueError(f"block_size must be odd and positive, got {self.block_size}")

    def matcher(self, n_channels: int = 1):
        """The configured ``cv2.StereoSGBM`` (3-way mode)."""
        cv2 = _cv2()
        area = n_channels * self.block_size**2
        return cv2.StereoSGBM_create(
            minDisparity=self.min_disparity,
            numDisparities=self.num_disparities,
            blockSize=self.block_size,
            P1=self.p1_per_pixel * area,
            P2=self.p2_per_pixel * area,
            disp12MaxDiff=self.disp12_max_diff,
            uniquenessRatio=self.uniqueness_ratio,
            speckleWindowSize=self.speckle_window_size,
            speckleRange=self.speckle_range,
            preFilterCap=self.pre_filter_cap,
            mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
        )


def disparity_px(left_rectified: np.ndarray, right_rectified: np.ndarray, options: StereoOptions = StereoOptions()) -> np.ndarray:
    """SGBM disparity of a rectified pair (left reference), optionally WLS-filtered.

    Args:
        left_rectified, right_rectified: (H, W) uint8 (or (H, W, 3)), already rectified.

    Returns:
        (H, W) float32 disparity, px; NaN where there is none.
    """
    cv2 = _cv2()
    left = np.ascontiguousarray(left_rectified)
    right = np.ascontiguousarray(right_rectified)
    if left.shape != right.shape or left.ndim not in (2, 3):
        raise ShapeError(f"left and right images must share an (H, W) or (H, W, 3) shape, got {left.shape} and {right.shape}")
    if left.dtype != np.uint8 or right.dtype != np.uint8:
        raise InvalidValueError(f"stereo images must be uint8, got {left.dtype} and {right.dtype}")
    matcher = options.matcher(1 if left.ndim == 2 else left.shape[2])
    raw = matcher.compute(left, right)
    if options.wls:
        if not hasattr(getattr(cv2, "ximgproc", None), "createRightMatcher"):
            # Another package's plain opencv-python(-headless) wheel (sleap-io brings one through
            # pyvideoreader) overwrote the contrib build's cv2, which has the WLS filter.
            raise MissingDependencyError(
                "the WLS filter needs OpenCV's contrib modules (cv2.ximgproc), but the installed cv2 is a plain "
                "OpenCV build; another package installed opencv-python(-headless) over opencv-contrib-python-headless. "
                "Reinstall it: pip install --force-reinstall --no-deps opencv-contrib-python-headless"
            )
        right_matcher = cv2.ximgproc.createRightMatcher(matcher)
        raw_right = right_matcher.compute(right, left)
        wls = cv2.ximgproc.createDisparityWLSFilter(matcher)
        wls.setLambda(options.wls_lambda)
        wls.setSigmaColor(options.wls_sigma_color)
        raw = wls.filter(raw, left, disparity_map_right=raw_right)
    disparity = raw.astype(np.float32) / 16.0
    # SGBM marks no-match as (min_disparity - 1); also drop non-positive disparities (no depth)
    disparity[(disparity < options.min_disparity) | (disparity <= 0)] = np.nan
    return disparity


@dataclass(frozen=True)
class StereoRectification:
    """Rectification of a left/right sensor pair (from :func:`rectify_stereo`).

    Attributes:
        left_camera, right_camera: the sensors.
        rectified_from_left: (3, 3) ``R1``: left camera frame → rectified left frame.
        projection_left, projection_right: (3, 4) ``P1``, ``P2`` of the rectified pair.
        disparity_to_depth: (4, 4) ``Q``.
        maps_left, maps_right: ``cv2.remap`` maps (x map, y map), float32 (H, W) each.
        baseline_m: distance between the optical centres, metres.
    """

    left_camera: Camera
    right_camera: Camera
    rectified_from_left: np.ndarray
    projection_left: np.ndarray
    projection_right: np.ndarray
    disparity_to_depth: np.ndarray
    maps_left: tuple[np.ndarray, np.ndarray]
    maps_right: tuple[np.ndarray, np.ndarray]
    baseline_m: float

    def rectify(self, left_image: np.ndarray, right_image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both images remapped into the rectified pair (bilinear)."""
        cv2 = _cv2()
        left = cv2.remap(left_image, *self.maps_left, cv2.INTER_LINEAR)
        right = cv2.remap(right_image, *self.maps_right, cv2.INTER_LINEAR)
        return left, right

    def rectify_mask(self, mask: np.ndarray) -> np.ndarray:
        """A left-image (H, W) bool mask remapped into the rectified left image (nearest)."""
        cv2 = _cv2()
        return cv2.remap(np.asarray(mask).astype(np.uint8), *self.maps_left, cv2.INTER_NEAREST) > 0


def rectify_stereo(left_camera: Camera, right_camera: Camera) -> StereoRectification:
    """Rectification maps for two calibrated sensors (see the module docs).

    Raises:
        InvalidValueError: different image sizes, or the right sensor is not beside the left.
    """
    cv2 = _cv2()
    if left_camera.image_size_px != right_camera.image_size_px:
        raise InvalidValueError(
            f"stereo sensors need one image size, got {left_camera.image_size_px} and {right_camera.image_size_px}"
        )
    r_l, r_r = left_camera.rotation_camera_from_world, right_camera.rotation_camera_from_world
    rotation = r_r @ r_l.T
    translation = right_camera.translation_camera_from_world_m - rotation @ left_camera.translation_camera_from_world_m
    baseline = float(np.linalg.norm(translation))
    if baseline <= 0:
        raise InvalidValueError(f"cameras {left_camera.name!r} and {right_camera.name!r} share an optical centre")
    size = left_camera.image_size_px
    r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(
        left_camera.matrix, left_camera.distortion, right_camera.matrix, right_camera.distortion, size,
        rotation, translation.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=0,
    )
    if p2[0, 3] >= 0:
        raise InvalidValueError(
            f"camera {right_camera.name!r} is not to the right of {left_camera.name!r} (along x); swap them"
        )
    maps_left = cv2.initUndistortRectifyMap(left_camera.matrix, left_camera.distortion, r1, p1, size, cv2.CV_32FC1)
    maps_right = cv2.initUndistortRectifyMap(right_camera.matrix, right_camera.distortion, r2, p2, size, cv2.CV_32FC1)
    return StereoRectification(left_camera, right_camera, r1, p1, p2, q, maps_left, maps_right, baseline)


@dataclass(frozen=True)
class StereoDepth:
    """Depth of a stereo pair, in the rectified left frame.

    Attributes:
        rectification: the :class:`StereoRectification` used.
        disparity_px: (H, W) float32, px, NaN where none.
        depth_m: (H, W) float64, metres, z in the rectified left frame, NaN where none.
        points_in_rectified_m: (H, W, 3) float64, metres, rectified left frame, NaN where none.
    """

    rectification: StereoRectification
    disparity_px: np.ndarray
    depth_m: np.ndarray
    points_in_rectified_m: np.ndarray

    def points_in_left_camera(self, mask: Optional[np.ndarray] = None) -> np.ndarray:
        """(P, 3) float64, metres, the left camera's frame; ``mask`` (H, W) bool is in the
        *original* left image (it is remapped like the image)."""
        valid = np.isfinite(self.depth_m)
        if mask is not None:
            if np.shape(mask) != self.depth_m.shape:
                raise ShapeError(f"mask has shape {np.shape(mask)}, expected {self.depth_m.shape}")
            valid &= self.rectification.rectify_mask(mask)
        points = self.points_in_rectified_m[valid]
        return points @ self.rectification.rectified_from_left  # R1ᵀ p, row-wise

    def points_in_world(self, mask: Optional[np.ndarray] = None) -> np.ndarray:
        """(P, 3) float64, metres, world frame (through the left camera's pose)."""
        transform = self.rectification.left_camera.world_from_camera
        return self.points_in_left_camera(mask) @ transform[:3, :3].T + transform[:3, 3]


def stereo_depth(
    left_image: np.ndarray,
    right_image: np.ndarray,
    left_camera: Camera,
    right_camera: Camera,
    *,
    options: StereoOptions = StereoOptions(),
    rectification: Optional[StereoRectification] = None,
) -> StereoDepth:
    """Rectifies an IR pair, matches it and triangulates every pixel (see the module docs).

    Args:
        left_image, right_image: (H, W) uint8 raw (unrectified) images of the two sensors.
        left_camera, right_camera: their calibration; the right sensor lies along +x of the left.
        options: matcher settings.
        rectification: reuse one from :func:`rectify_stereo` (it depends only on the cameras).

    Returns:
        :class:`StereoDepth`.
    """
    cv2 = _cv2()
    rect = rectification if rectification is not None else rectify_stereo(left_camera, right_camera)
    width, height = left_camera.image_size_px
    for name, image in (("left_image", left_image), ("right_image", right_image)):
        if np.shape(image)[:2] != (height, width):
            raise ShapeError(f"{name} has shape {np.shape(image)}, expected ({height}, {width}) for the cameras")
    left, right = rect.rectify(np.asarray(left_image), np.asarray(right_image))
    disparity = disparity_px(left, right, options)
    points = cv2.reprojectImageTo3D(np.nan_to_num(disparity, nan=-1.0), rect.disparity_to_depth).astype(np.float64)
    points[~np.isfinite(disparity)] = np.nan
    return StereoDepth(rect, disparity, points[..., 2].copy(), points)

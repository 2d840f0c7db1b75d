"""The options of a synthetic session, with their defaults (SI units, radians)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Optional

__all__ = ["SynthOptions"]


@dataclass(frozen=True, kw_only=True)
class SynthOptions:
    """Everything that shapes a synthetic session; every field has a default.

    Rig (``armo.synth.rig``):
        sphere_radius_m: radius of the spherical treadmill (centre at the world origin).
        image_size_px: (width, height) of every IR sensor.
        focal_length_range_px: fx = fy of each camera's two sensors, drawn uniformly.
        principal_point_jitter_px: principal point = image centre ± this (uniform).
        stereo_baseline_m: distance between a camera's left and right IR sensors (along its x).
        camera_distance_range_m: distance from the mouse's body centre to each camera, uniform.
        camera_elevation_range_rad: how far above the horizontal each camera looks down, uniform.
        camera_azimuth_jitter_rad: azimuths are ±45° and ±135° from the nose direction ± this.
        head_post_radius_m, head_post_length_m: the vertical cylinder above the head.
        lick_tube: also a lick tube in front of the mouth (an occluder, with the head post).
        lick_tube_radius_m, lick_tube_length_m: its size.

    Shape (``armo.synth.motion``):
        bone_scale_spread: each group's bone scale is 1 ± this (uniform), clipped to the bounds.
        scale_range: the overall scale σ, uniform.

    Motion (``armo.synth.motion``):
        fps: frames per second.
        behaviour_weights: relative frequency of running, pausing and grooming bouts.
        bout_duration_range_s: duration of one bout, uniform.
        stride_frequency_range_hz: stride frequency at the slowest and fastest running speed.
        turn_amplitude_rad: typical size of the lateral bend of the spine while turning.
        tail_sway_rad: typical total yaw of the tail while it sways.
        posture_noise_rad: smoothed noise added to every free rotation component.
        root_jitter_m: standard deviation of the root translation about its rest position.
        root_jitter_rad: standard deviation of the root rotation about its rest orientation.

    Detections (``armo.synth.detections``):
        noise_px: standard deviation of the Gaussian pixel noise of visible keypoints.
        confidence_range: confidence of a visible, correct detection, uniform.
        dropout_rate: fraction of detections missing at random (NaN position, confidence 0).
        occlusion_tolerance_m: a keypoint is hidden when the rendered surface at its pixel is
            nearer to the camera than the keypoint by more than this.
        occluded_report_fraction: fraction of hidden keypoints that are reported anyway, with
            confidence drawn from ``occluded_confidence_range`` and noise ``occluded_noise_px``;
            the others are missing.
        outlier_rate: fraction of detections replaced by gross outliers, reported with a
            confidence drawn from ``outlier_confidence_range`` (misleadingly high).
        outlier_swap_fraction: of those, the fraction that are the left/right partner's
            position; the others are uniform over the image.

    Point clouds (``armo.synth.depth``):
        depth_noise_per_m: RealSense-like depth noise σ_z = c · z², c in 1/m.
        mask_jitter: erode or dilate the mouse mask by one pixel at random, per camera and frame.
        stray_band_px, stray_probability: sphere and head-post pixels within this many pixels of
            the mouse's silhouette are kept, each with this probability, as stray points.
        voxel_size_m: if set, the merged cloud is first reduced to one point (the mean) per voxel.
        max_points_per_frame: at most this many points are kept per frame (a random subset).
        frame_chunk: frames posed and rendered together (memory: chunk × N × 3 floats).
    Images (``armo.synth.infrared``, ``make_session(images=True)``):
        exposure_spread: standard deviation of the log exposure gain, per frame and view.
        dot_spacing_px: the projector's dots: about one per this many pixels squared.
    """

    # rig
    sphere_radius_m: float = 0.1
    image_size_px: tuple[int, int] = (640, 480)
    focal_length_range_px: tuple[float, float] = (385.0, 425.0)
    principal_point_jitter_px: float = 4.0
    stereo_baseline_m: float = 0.05
    camera_distance_range_m: tuple[float, float] = (0.27, 0.33)
    camera_elevation_range_rad: tuple[float, float] = (0.25, 0.45)
    camera_azimuth_jitter_rad: float = 0.12
    head_post_radius_m: float = 0.002
    head_post_length_m: float = 0.03
    lick_tube: bool = False
    lick_tube_radius_m: float = 0.0008
    lick_tube_length_m: float = 0.025
    # shape
    bone_scale_spread: float = 0.08
    scale_range: tuple[float, float] = (0.9, 1.1)
    # motion
    fps: float = 60.0
    behaviour_weights: tuple[float, float, float] = (0.55, 0.2, 0.25)
    bout_duration_range_s: tuple[float, float] = (0.6, 2.5)
    stride_frequency_range_hz: tuple[float, float] = (3.0, 8.0)
    turn_amplitude_rad: float = 0.2
    tail_sway_rad: float = 0.6
    posture_noise_rad: float = 0.02
    root_jitter_m: float = 0.001
    root_jitter_rad: float = 0.02
    # detections
    noise_px: float = 2.0
    confidence_range: tuple[float, float] = (0.6, 1.0)
    dropout_rate: float = 0.03
    occlusion_tolerance_m: float = 0.003
    occluded_report_fraction: float = 0.3
    occluded_confidence_range: tuple[float, float] = (0.05, 0.35)
    occluded_noise_px: float = 6.0
    outlier_rate: float = 0.02
    outlier_swap_fraction: float = 0.5
    outlier_confidence_range: tuple[float, float] = (0.85, 1.0)
    # point clouds
    depth_noise_per_m: float = 0.004
    mask_jitter: bool = True
    stray_band_px: int = 2
    stray_probability: float = 0.15
    voxel_size_m: Optional[float] = None
    max_points_per_frame: int = 2000
    frame_chunk: int = 64
    # images
    exposure_spread: float = 0.2
    dot_spacing_px: float = 6.0

    def __post_init__(self) -> None:
        def check(ok: bool, what: str) -> None:
            if not ok:
                raise ValueError(f"SynthOptions: {what}")

        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, list):
                object.__setattr__(self, f.name, tuple(value))
        for name in ("noise_px", "dropout_rate", "outlier_rate", "depth_noise_per_m", "root_jitter_m",
                     "root_jitter_rad", "posture_noise_rad", "turn_amplitude_rad", "tail_sway_rad",
                     "occluded_noise_px", "bone_scale_spread", "stray_probability"):
            check(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("dropout_rate", "outlier_rate", "occluded_report_fraction", "outlier_swap_fraction",
                     "stray_probability"):
            check(getattr(self, name) <= 1, f"{name} must be <= 1, got {getattr(self, name)}")
        check(self.fps > 0, f"fps must be > 0, got {self.fps}")
        check(self.max_points_per_frame >= 0, "max_points_per_frame must be >= 0")
        check(self.frame_chunk >= 1, "frame_chunk must be >= 1")
        check(self.voxel_size_m is None or self.voxel_size_m > 0, "voxel_size_m must be > 0 or None")
        check(len(self.behaviour_weights) == 3 and min(self.behaviour_weights) >= 0
              and sum(self.behaviour_weights) > 0, "behaviour_weights: three weights >= 0, not all 0")
        lo, hi = self.stride_frequency_range_hz
        check(0 < lo <= hi, f"stride_frequency_range_hz must satisfy 0 < lo <= hi, got {(lo, hi)}")
        for name in ("focal_length_range_px", "camera_distance_range_m", "camera_elevation_range_rad",
                     "scale_range", "bout_duration_range_s", "confidence_range", "occluded_confidence_range",
                     "outlier_confidence_range"):
            lo, hi = getattr(self, name)
            check(lo <= hi, f"{name} must be (low, high) with low <= high, got {(lo, hi)}")

    def as_dict(self) -> dict[str, object]:
        """The options as a plain dictionary."""
        return asdict(self)

"""Point clouds from depth or stereo, cleaned as in the paper (see ``docs/ARCHITECTURE.md``).

The pipeline per frame::

    depth (H, W) + mask per camera ─► camera-frame points ─► world ─► merge cameras
        ─► crop to the rig's box ─► statistical outliers (k-NN) ─► voxel grid (≤ max_points)

- :func:`points_from_depth`: back-projection of an undistorted depth image.
- :func:`stereo_depth`: rectification, SGBM (optionally WLS-filtered) disparity and depth of an
  IR pair; :meth:`StereoDepth.points_in_world` turns it into a cloud.
- :func:`clean_cloud`: the whole cleaning chain (core k-d tree, outliers and voxel grid).
- :func:`knn`, :func:`statistical_outlier_inliers`, :func:`crop_box`,
  :func:`voxel_downsample`: the core steps on their own (``crates/armo-core/src/point_cloud``).
"""

from armo.point_clouds.cleaning import CleanCloud, clean_cloud
from armo.point_clouds.core import crop_box, knn, mean_neighbour_distances, statistical_outlier_inliers, voxel_downsample
from armo.point_clouds.depth import points_from_depth, points_in_camera_from_depth
from armo.point_clouds.stereo import StereoDepth, StereoOptions, StereoRectification, disparity_px, rectify_stereo, stereo_depth

__all__ = [
    "CleanCloud",
    "StereoDepth",
    "StereoOptions",
    "StereoRectification",
    "clean_cloud",
    "crop_box",
    "disparity_px",
    "knn",
    "mean_neighbour_distances",
    "points_from_depth",
    "points_in_camera_from_depth",
    "rectify_stereo",
    "statistical_outlier_inliers",
    "stereo_depth",
    "voxel_downsample",
]

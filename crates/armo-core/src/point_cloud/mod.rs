//! Point clouds from depth: a k-d tree with exact k-nearest-neighbour queries, statistical
//! outlier removal, axis-aligned box crops and voxel-grid downsampling to a bounded size.
//!
//! These are the core steps of the cleaning pipeline in `docs/ARCHITECTURE.md` ("point cloud per
//! frame … to world, cropped, outliers removed"); the Python package `armo.point_clouds`
//! back-projects depth, merges cameras and calls them in this order:
//! crop ([`crop_box`]) → outliers ([`statistical_outlier_inliers`]) → downsample
//! ([`voxel_downsample`]).
//!
//! # Definitions
//!
//! Points are `(P, 3)` flat `f64`, metres, one frame (world, usually). Let `N_k(i)` be the `k`
//! nearest other points of point `i` (ties broken by the smaller index).
//!
//! - **k nearest neighbours** ([`KdTree::knn`]): for a query `q`, the `k` points with the
//!   smallest `‖x_j − q‖²`, ordered by `(‖x_j − q‖², j)` ascending. Exact: equal to the brute
//!   force over all points, duplicates included.
//! - **Statistical outlier removal** ([`statistical_outlier_inliers`], as PCL's
//!   `StatisticalOutlierRemoval` and Open3D's `remove_statistical_outlier`):
//!   ```text
//!   d̄_i = (1/k) Σ_{j ∈ N_k(i)} ‖x_j − x_i‖
//!   μ = (1/P) Σ_i d̄_i        σ = sqrt( Σ_i (d̄_i − μ)² / (P − 1) )     (sample std, as PCL)
//!   keep i  ⇔  d̄_i ≤ μ + n σ   and   d̄_i ≤ d_max
//!   ```
//!   with `n = std_ratio` (default 2.0, Open3D's usual value; `None` disables the relative
//!   test) and `d_max = max_mean_distance_m` (default `None`: no absolute test). Default
//!   `k = 20` (Open3D's `nb_neighbors` in its tutorial; PCL's example uses 50).
//! - **Box crop** ([`crop_box`]): keep `i` with `min_m ≤ x_i ≤ max_m` per axis (closed box).
//! - **Voxel grid** ([`voxel_downsample`]): voxel of `x` is `⌊(x − o) / s⌋` per axis with
//!   `o` the cloud's minimum corner and `s` the voxel edge; each occupied voxel gives the
//!   centroid (mean) of its points. With `max_points = M` and more than `M` occupied voxels,
//!   the voxel is grown, `s ← s · max(1.05, (V/M)^{1/2})` (`V` the occupied count; a surface
//!   seen by depth cameras fills voxels ∝ 1/s²), until at most `M` remain; the edge actually
//!   used is returned. Growing keeps even coverage of the surface, where a subset would not.
//!
//! # Parallelism and determinism
//!
//! Queries run in parallel (rayon, current pool) over fixed chunks of query points, results are
//! collected in query order and every float sum is serial in point order, so all results are
//! identical for any number of threads.

mod crop;
mod kdtree;
mod outliers;
mod voxel;

pub use crop::crop_box;
pub use kdtree::{KdTree, Neighbours};
pub use outliers::{mean_neighbour_distances, statistical_outlier_inliers, OutlierOptions};
pub use voxel::{voxel_downsample, VoxelGrid};

use crate::error::{ArmoError, Result};

/// Checks a `(P, 3)` flat array: length a multiple of 3, every coordinate finite, and P below
/// 2^32 (indices are stored as u32). Returns P.
pub(crate) fn check_cloud(name: &str, points: &[f64]) -> Result<usize> {
    if points.len() % 3 != 0 {
        return Err(ArmoError::Shape(format!(
            "{name} has {} values, not a multiple of 3: expected (P, 3) flat",
            points.len()
        )));
    }
    let n = points.len() / 3;
    if n >= u32::MAX as usize {
        return Err(ArmoError::Shape(format!("{name} has {n} points; at most 2^32 - 2 are supported")));
    }
    if let Some(i) = points.iter().position(|v| !v.is_finite()) {
        return Err(ArmoError::Value(format!(
            "{name}: point {} has a non-finite coordinate ({}); remove NaN/inf points (e.g. invalid depth) first",
            i / 3,
            points[i]
        )));
    }
    Ok(n)
}

/// The rows `indices` of a `(P, 3)` flat array, as a new `(len, 3)` flat array.
///
/// # Errors
/// [`ArmoError::Shape`] if an index is not below P.
pub fn gather_points(points: &[f64], indices: &[usize]) -> Result<Vec<f64>> {
    let n = points.len() / 3;
    let mut out = Vec::with_capacity(indices.len() * 3);
    for &i in indices {
        if i >= n {
            return Err(ArmoError::Shape(format!("index {i} is out of range for {n} points")));
        }
        out.extend_from_slice(&points[3 * i..3 * i + 3]);
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests;

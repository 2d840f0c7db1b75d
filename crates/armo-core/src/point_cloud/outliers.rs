//! Statistical outlier removal (the definition is in the module docs of [`super`]).

use super::KdTree;
use crate::error::{ArmoError, Result};

/// Options of [`statistical_outlier_inliers`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OutlierOptions {
    /// Neighbours per point `k` (capped at P − 1). Default 20.
    pub k: usize,
    /// `n` of the relative threshold `μ + n σ` of the mean neighbour distance; `None` turns
    /// the relative test off. Default `Some(2.0)`.
    pub std_ratio: Option<f64>,
    /// Absolute threshold of the mean neighbour distance, metres; `None` turns it off.
    /// Default `None`.
    pub max_mean_distance_m: Option<f64>,
}

impl Default for OutlierOptions {
    fn default() -> Self {
        Self { k: 20, std_ratio: Some(2.0), max_mean_distance_m: None }
    }
}

/// Mean distance `d̄_i` (metres) from each point to its `k` nearest other points, in point
/// order (`k` capped at P − 1; 0.0 for every point of a cloud of fewer than 2 points).
///
/// # Errors
/// As [`KdTree::new`], and [`ArmoError::Value`] if `k` is 0.
pub fn mean_neighbour_distances(points: &[f64], k: usize) -> Result<Vec<f64>> {
    if k == 0 {
        return Err(ArmoError::Value("outlier k must be at least 1".into()));
    }
    let tree = KdTree::new(points)?;
    if tree.len() < 2 {
        return Ok(vec![0.0; tree.len()]);
    }
    let neighbours = tree.knn_of_members(k)?;
    let k = neighbours.k;
    Ok(neighbours
        .sq_distances
        .chunks_exact(k)
        .map(|row| row.iter().map(|d| d.sqrt()).sum::<f64>() / k as f64)
        .collect())
}

/// Indices (ascending) of the points kept by statistical outlier removal: `d̄_i ≤ μ + n σ`
/// and `d̄_i ≤ d_max` (see the module docs of [`super`]). A cloud of fewer than 3 points is
/// kept whole by the relative test (σ needs 2 values and one point's own test).
///
/// # Shapes
/// - `points`: `(P, 3)` flat, metres
/// - returns `(P_kept,)` indices into `points`
///
/// # Errors
/// [`ArmoError::Shape`] for a bad `points` length; [`ArmoError::Value`] for a non-finite
/// coordinate, `k` = 0, or a negative or non-finite threshold.
pub fn statistical_outlier_inliers(points: &[f64], options: &OutlierOptions) -> Result<Vec<usize>> {
    if let Some(n) = options.std_ratio {
        if !n.is_finite() || n < 0.0 {
            return Err(ArmoError::Value(format!("outlier std_ratio must be finite and ≥ 0, got {n}")));
        }
    }
    if let Some(d) = options.max_mean_distance_m {
        if !d.is_finite() || d < 0.0 {
            return Err(ArmoError::Value(format!("outlier max_mean_distance_m must be finite and ≥ 0, got {d}")));
        }
    }
    let mean_distances = mean_neighbour_distances(points, options.k)?;
    let p = mean_distances.len();
    let mut threshold = options.max_mean_distance_m.unwrap_or(f64::INFINITY);
    if let (Some(n), true) = (options.std_ratio, p >= 3) {
        // serial sums in point order: the same for any thread count
        let mu = mean_distances.iter().sum::<f64>() / p as f64;
        let var = mean_distances.iter().map(|d| (d - mu) * (d - mu)).sum::<f64>() / (p - 1) as f64;
        threshold = threshold.min(mu + n * var.sqrt());
    }
    Ok(mean_distances.iter().enumerate().filter(|(_, &d)| d <= threshold).map(|(i, _)| i).collect())
}

//! Axis-aligned box crop.

use super::check_cloud;
use crate::error::{ArmoError, Result};

/// Indices of the points inside the closed box `min_m ≤ x ≤ max_m` (per axis), ascending.
///
/// # Shapes
/// - `points`: `(P, 3)` flat, metres, the box's frame
/// - returns `(P_kept,)` indices into `points`
///
/// # Errors
/// [`ArmoError::Shape`] for a bad `points` length; [`ArmoError::Value`] for a non-finite
/// coordinate or box corner, or `min_m` above `max_m` on some axis.
pub fn crop_box(points: &[f64], min_m: [f64; 3], max_m: [f64; 3]) -> Result<Vec<usize>> {
    check_cloud("points", points)?;
    for axis in 0..3 {
        if !min_m[axis].is_finite() || !max_m[axis].is_finite() {
            return Err(ArmoError::Value(format!("crop box corners must be finite, got min {min_m:?}, max {max_m:?}")));
        }
        if min_m[axis] > max_m[axis] {
            return Err(ArmoError::Value(format!(
                "crop box min {min_m:?} is above max {max_m:?} on axis {axis}; give (min, max) corners"
            )));
        }
    }
    Ok(points
        .chunks_exact(3)
        .enumerate()
        .filter(|(_, p)| (0..3).all(|a| p[a] >= min_m[a] && p[a] <= max_m[a]))
        .map(|(i, _)| i)
        .collect())
}

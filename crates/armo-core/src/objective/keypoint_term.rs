//! The keypoint reprojection term of one frame:
//!
//! ```text
//! L_kp = Σ_k Σ_c w_kc ρ(‖Π_c(P_k) − y_kc‖²)       ∂L_kp/∂P_k = Σ_c w_kc ρ'(q_kc) 2 J_ckᵀ (Π_c(P_k) − y_kc)
//! ```
//!
//! with ρ the Geman–McClure function of the squared residual ([`super::robust`]), `J_ck` the
//! 2×3 Jacobian of the projection. Observations with a NaN coordinate, a confidence that is NaN
//! or ≤ 0, or a keypoint behind the camera are skipped: they are missing, not errors.

use super::robust::{geman_mcclure, geman_mcclure_derivative};
use crate::camera::Camera;
use nalgebra::Vector3;

/// Is this observation `(x, y, confidence)` usable?
pub fn is_observed(observation: &[f64]) -> bool {
    observation[0].is_finite() && observation[1].is_finite() && observation[2].is_finite() && observation[2] > 0.0
}

/// L_kp of one frame; adds `weight · ∂L_kp/∂P` into `d_keypoints` when given.
///
/// # Shapes
/// - `keypoints_world`: `(K,)` metres, world frame
/// - `observations`: `(C, K, 3)` flat: x px, y px, confidence
/// - `d_keypoints`: `(K,)`
pub fn keypoint_term(
    cameras: &[Camera],
    keypoints_world: &[Vector3<f64>],
    observations: &[f64],
    scale_px: f64,
    weight: f64,
    mut d_keypoints: Option<&mut [Vector3<f64>]>,
) -> f64 {
    let k_count = keypoints_world.len();
    let mut total = 0.0;
    for (c, camera) in cameras.iter().enumerate() {
        for (k, p) in keypoints_world.iter().enumerate() {
            let obs = &observations[(c * k_count + k) * 3..(c * k_count + k) * 3 + 3];
            if !is_observed(obs) {
                continue;
            }
            let Some((pixel, jacobian)) = camera.project_with_jacobian(p) else { continue };
            let residual = nalgebra::Vector2::new(pixel.x - obs[0], pixel.y - obs[1]);
            let q = residual.norm_squared();
            total += obs[2] * geman_mcclure(q, scale_px);
            if let Some(d) = d_keypoints.as_deref_mut() {
                let slope = weight * obs[2] * geman_mcclure_derivative(q, scale_px) * 2.0;
                d[k] += jacobian.transpose() * residual * slope;
            }
        }
    }
    total
}

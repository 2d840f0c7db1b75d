//! Initialisation from the data: the model's rest keypoints aligned to triangulated keypoints.
//!
//! Weighted Umeyama (1991) alignment: minimise `Σ_k w_k ‖s R a_k + t − b_k‖²` over scale s,
//! rotation R and translation t, with a the model's rest keypoints and b the triangulated ones:
//!
//! ```text
//! μ_a, μ_b weighted means;  Σ = Σ_k w_k (b_k − μ_b)(a_k − μ_a)ᵀ / W = U D Vᵀ;  S = diag(1, 1, det(U V ᵀ))
//! R = U S Vᵀ,   s = tr(D S) / (Σ_k w_k ‖a_k − μ_a‖² / W),   t = μ_b − s R μ_a
//! ```
//!
//! With every joint but the root at rest, the model is `σ (exp(θ_root)(M* − p*) + p*) + γ`
//! (p* the root's rest position), so `θ_root = log R`, `σ = s` and `γ = t − σ (I − R) p*`.
//! Outliers that survived triangulation are trimmed: while the worst keypoint's residual
//! exceeds three times the median (and 5 mm), it is dropped and the alignment repeated.

use crate::body_model::BodyModel;
use crate::rotation::log_so3;
use nalgebra::{Matrix3, Vector3};

/// A similarity transform `b ≈ s R a + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    /// s.
    pub scale: f64,
    /// R.
    pub rotation: Matrix3<f64>,
    /// t, metres.
    pub translation: Vector3<f64>,
}

/// Weighted Umeyama alignment of `source` onto `target`; None with fewer than 3 usable pairs
/// or a degenerate (collinear) configuration.
pub fn align_similarity(source: &[Vector3<f64>], target: &[Vector3<f64>], weights: &[f64]) -> Option<Similarity> {
    let used: Vec<usize> = (0..source.len()).filter(|&i| weights[i] > 0.0).collect();
    if used.len() < 3 {
        return None;
    }
    let w_total: f64 = used.iter().map(|&i| weights[i]).sum();
    let mu_a = used.iter().map(|&i| source[i] * weights[i]).sum::<Vector3<f64>>() / w_total;
    let mu_b = used.iter().map(|&i| target[i] * weights[i]).sum::<Vector3<f64>>() / w_total;
    let mut sigma = Matrix3::zeros();
    let mut var_a = 0.0;
    for &i in &used {
        let da = source[i] - mu_a;
        sigma += (target[i] - mu_b) * da.transpose() * weights[i];
        var_a += weights[i] * da.norm_squared();
    }
    sigma /= w_total;
    var_a /= w_total;
    let svd = sigma.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    // The second-smallest singular value vanishes for collinear points: no unique rotation.
    let mut singular: Vec<f64> = svd.singular_values.iter().copied().collect();
    singular.sort_by(|a, b| b.total_cmp(a));
    if var_a <= 0.0 || singular[1] <= 1e-9 * singular[0].max(1e-300) {
        return None;
    }
    let d = (u * v_t).determinant().signum();
    let s_mat = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d));
    let rotation = u * s_mat * v_t;
    let trace_ds = svd.singular_values[0] * s_mat[(0, 0)] + svd.singular_values[1] * s_mat[(1, 1)] + svd.singular_values[2] * s_mat[(2, 2)];
    let scale = trace_ds / var_a;
    let translation = mu_b - rotation * mu_a * scale;
    Some(Similarity { scale, rotation, translation })
}

/// Alignment with gross residuals trimmed (see the module docs): the worst keypoint is dropped
/// while its residual exceeds three times the median (and 5 mm) and 4 or more remain.
pub fn align_trimmed(source: &[Vector3<f64>], target: &[Vector3<f64>], weights: &[f64]) -> Option<Similarity> {
    let mut weights = weights.to_vec();
    let mut current = align_similarity(source, target, &weights)?;
    loop {
        let residuals: Vec<(usize, f64)> = (0..source.len())
            .filter(|&i| weights[i] > 0.0)
            .map(|i| (i, (current.rotation * source[i] * current.scale + current.translation - target[i]).norm()))
            .collect();
        if residuals.len() < 4 {
            return Some(current);
        }
        let mut sorted: Vec<f64> = residuals.iter().map(|r| r.1).collect();
        sorted.sort_by(f64::total_cmp);
        let cut = (3.0 * sorted[sorted.len() / 2]).max(5e-3);
        let Some(&(worst, r)) = residuals.iter().max_by(|a, b| a.1.total_cmp(&b.1)) else { return Some(current) };
        if r <= cut {
            return Some(current);
        }
        weights[worst] = 0.0;
        match align_similarity(source, target, &weights) {
            Some(next) => current = next,
            None => return Some(current),
        }
    }
}

/// `(θ_root, σ, γ)`: root rotation vector (radians), overall scale, root translation (metres).
pub type RootParams = (Vector3<f64>, f64, Vector3<f64>);

/// The root parameters that place the rest model by a similarity.
pub fn root_params_from_similarity(model: &BodyModel, similarity: &Similarity) -> RootParams {
    let p = model.rest_joint_positions()[0];
    let theta = log_so3(&similarity.rotation);
    let gamma = similarity.translation - (Matrix3::identity() - similarity.rotation) * p * similarity.scale;
    (theta, similarity.scale, gamma)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::exp_so3;

    #[test]
    fn umeyama_recovers_a_known_similarity_and_rejects_collinear_points() {
        let a: Vec<Vector3<f64>> = vec![
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(0.05, 0.0, 0.01),
            Vector3::new(0.0, 0.02, 0.0),
            Vector3::new(0.01, 0.01, 0.03),
            Vector3::new(-0.04, 0.005, 0.0),
            Vector3::new(0.08, -0.01, 0.02),
            Vector3::new(-0.09, 0.0, -0.01),
            Vector3::new(0.03, -0.015, 0.025),
            Vector3::new(-0.02, 0.012, -0.02),
            Vector3::new(0.06, 0.01, 0.0),
        ];
        let r = exp_so3(&Vector3::new(0.3, -1.1, 2.0));
        let t = Vector3::new(0.1, -0.2, 0.05);
        let mut b: Vec<Vector3<f64>> = a.iter().map(|x| r * x * 1.07 + t).collect();
        let w = vec![1.0; a.len()];
        let s = align_similarity(&a, &b, &w).expect("well posed");
        assert!((s.scale - 1.07).abs() < 1e-12 && (s.rotation - r).norm() < 1e-12 && (s.translation - t).norm() < 1e-12);
        // A gross outlier (3 cm, as a left/right swap would make) is trimmed.
        b[4] += Vector3::new(0.0, 0.03, 0.0);
        let s = align_trimmed(&a, &b, &w).expect("well posed");
        assert!((s.rotation - r).norm() < 1e-9, "{}", (s.rotation - r).norm());
        let line: Vec<Vector3<f64>> = (0..4).map(|i| Vector3::new(i as f64 * 0.01, 0.0, 0.0)).collect();
        assert!(align_similarity(&line, &line, &[1.0; 4]).is_none());
    }
}

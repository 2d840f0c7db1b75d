//! Rotations as axis-angle vectors: the Rodrigues formula, its logarithm and its vector-Jacobian
//! product.
//!
//! With `t = ‖θ‖` and `K = [θ]×` (the cross-product matrix),
//!
//! ```text
//! exp(θ) = I + a(t) K + b(t) K²,   a = sin t / t,   b = (1 − cos t) / t².
//! ```
//!
//! For a cotangent `D = ∂L/∂exp(θ)` (3×3) the gradient is, with `K_m = [e_m]×` and
//! `⟨A, B⟩ = Σ A_ij B_ij`,
//!
//! ```text
//! ∂L/∂θ_m = c θ_m ⟨D, K⟩ + a ⟨D, K_m⟩ + d θ_m ⟨D, K²⟩ + b ⟨D, K_m K + K K_m⟩,
//! c = a'(t)/t = (t cos t − sin t)/t³,   d = b'(t)/t = (t sin t − 2(1 − cos t))/t⁴.
//! ```
//!
//! `⟨D, K_m⟩` is the m-th component of `vee(D) = (D₃₂ − D₂₃, D₁₃ − D₃₁, D₂₁ − D₁₂)`, and
//! `⟨D, K_m K + K K_m⟩ = ⟨D Kᵀ + Kᵀ D, K_m⟩ = −vee(D K + K D)_m`.
//! Below `t = 0.1` the four coefficients come from their Taylor series (to t⁸), where the closed
//! forms lose digits to cancellation; near π nothing is singular.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// Below this angle (radians) the coefficients use Taylor series.
const SERIES_BELOW_RAD: f64 = 0.1;

/// The coefficients `(a, b, c, d)` of the module docs at angle `t`.
fn coefficients(t: f64) -> (f64, f64, f64, f64) {
    if t < SERIES_BELOW_RAD {
        let t2 = t * t;
        let a = 1.0 - t2 / 6.0 * (1.0 - t2 / 20.0 * (1.0 - t2 / 42.0 * (1.0 - t2 / 72.0)));
        let b = 0.5 * (1.0 - t2 / 12.0 * (1.0 - t2 / 30.0 * (1.0 - t2 / 56.0 * (1.0 - t2 / 90.0))));
        let c = -1.0 / 3.0 + t2 / 30.0 - t2 * t2 / 840.0 + t2 * t2 * t2 / 45360.0
            - t2 * t2 * t2 * t2 / 3991680.0;
        let d = -1.0 / 12.0 + t2 / 180.0 - t2 * t2 / 6720.0 + t2 * t2 * t2 / 453600.0
            - t2 * t2 * t2 * t2 / 47900160.0;
        (a, b, c, d)
    } else {
        let (s, co) = t.sin_cos();
        let t2 = t * t;
        let a = s / t;
        let b = (1.0 - co) / t2;
        let c = (t * co - s) / (t2 * t);
        let d = (t * s - 2.0 * (1.0 - co)) / (t2 * t2);
        (a, b, c, d)
    }
}

/// The cross-product matrix `[v]×`, so that `[v]× w = v × w`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// `vee(D) = (D₃₂ − D₂₃, D₁₃ − D₃₁, D₂₁ − D₁₂)`, so that `⟨D, [e_m]×⟩ = vee(D)_m`.
pub fn vee_antisymmetric(d: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(d[(2, 1)] - d[(1, 2)], d[(0, 2)] - d[(2, 0)], d[(1, 0)] - d[(0, 1)])
}

/// The rotation matrix `exp(θ)` of an axis-angle vector (radians), by the Rodrigues formula.
pub fn exp_so3(rotvec: &Vector3<f64>) -> Matrix3<f64> {
    let t = rotvec.norm();
    let (a, b, _, _) = coefficients(t);
    let k = skew(rotvec);
    Matrix3::identity() + k * a + k * k * b
}

/// Reverse-mode gradient of [`exp_so3`]: given `d_rotation = ∂L/∂exp(θ)`, returns `∂L/∂θ`.
pub fn exp_so3_vjp(rotvec: &Vector3<f64>, d_rotation: &Matrix3<f64>) -> Vector3<f64> {
    let t = rotvec.norm();
    let (a, b, c, d) = coefficients(t);
    let k = skew(rotvec);
    let k2 = k * k;
    let dk = d_rotation.component_mul(&k).sum();
    let dk2 = d_rotation.component_mul(&k2).sum();
    let sym = -vee_antisymmetric(&(d_rotation * k + k * d_rotation));
    rotvec * (c * dk + d * dk2) + vee_antisymmetric(d_rotation) * a + sym * b
}

/// The axis-angle vector (radians, angle in [0, π]) of a rotation matrix; robust at 0 and π.
/// `rotation` must be orthonormal with determinant +1 (it is re-orthonormalised through a
/// quaternion, so rounding noise is harmless).
pub fn log_so3(rotation: &Matrix3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*rotation));
    q.scaled_axis()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frobenius_dot(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
        a.component_mul(b).sum()
    }

    fn check_vjp_matches_finite_differences(rotvec: Vector3<f64>) {
        let d = Matrix3::new(0.3, -1.2, 0.7, 0.5, 0.1, -0.4, -0.9, 0.8, 0.2);
        let g = exp_so3_vjp(&rotvec, &d);
        let h = 1e-6;
        for m in 0..3 {
            let mut p = rotvec;
            p[m] += h;
            let mut n = rotvec;
            n[m] -= h;
            let fd = (frobenius_dot(&d, &exp_so3(&p)) - frobenius_dot(&d, &exp_so3(&n))) / (2.0 * h);
            assert!((fd - g[m]).abs() < 1e-8 * (1.0 + fd.abs()), "θ={rotvec:?} m={m}: fd {fd} vs {}", g[m]);
        }
    }

    #[test]
    fn exp_vjp_matches_finite_differences_at_moderate_zero_tiny_and_near_pi_angles() {
        for v in [
            Vector3::new(0.3, -0.5, 0.8),
            Vector3::zeros(),
            Vector3::new(1e-9, -2e-9, 5e-10),
            Vector3::new(0.05, 0.02, -0.07),
            Vector3::new(0.0999, 0.0, 0.0),
            Vector3::new(0.1001, 0.0, 0.0),
            Vector3::new(0.0, 0.0, std::f64::consts::PI - 1e-7),
            Vector3::new(1.8, -2.2, 0.9),
        ] {
            check_vjp_matches_finite_differences(v);
        }
    }

    #[test]
    fn exp_is_orthonormal_and_series_branch_is_continuous() {
        for t in [1e-12, 1e-5, 0.0999999, 0.1, 0.1000001, 1.0, 3.1] {
            let r = exp_so3(&Vector3::new(t, 0.0, 0.0));
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-15);
            assert!((r[(1, 1)] - t.cos()).abs() < 1e-15 && (r[(2, 1)] - t.sin()).abs() < 1e-15);
        }
    }

    #[test]
    fn log_inverts_exp_including_near_pi() {
        for v in [
            Vector3::new(0.3, -0.5, 0.8),
            Vector3::new(1e-10, 0.0, 0.0),
            Vector3::new(0.0, std::f64::consts::PI - 1e-9, 0.0),
            Vector3::new(1.0, 1.0, -1.0).normalize() * 3.0,
        ] {
            let back = log_so3(&exp_so3(&v));
            assert!((back - v).norm() < 1e-9, "{v:?} -> {back:?}");
        }
    }
}

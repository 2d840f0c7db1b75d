//! The Geman–McClure robust function, as a function of the squared residual `q = r²`:
//!
//! ```text
//! ρ(q) = s² q / (s² + q)          dρ/dq = s⁴ / (s² + q)²
//! ```
//!
//! `s` is the scale in pixels: ρ ≈ r² for r ≪ s and ρ → s² for r ≫ s, so a gross outlier costs
//! at most s² however far it is.

/// ρ(q) for a squared residual `q` (px²) and scale `scale_px`.
pub fn geman_mcclure(q: f64, scale_px: f64) -> f64 {
    let s2 = scale_px * scale_px;
    s2 * q / (s2 + q)
}

/// dρ/dq.
pub fn geman_mcclure_derivative(q: f64, scale_px: f64) -> f64 {
    let s2 = scale_px * scale_px;
    let d = s2 + q;
    s2 * s2 / (d * d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivative_matches_finite_differences_and_outliers_saturate() {
        for q in [0.0, 0.3, 4.0, 100.0, 1e6] {
            let h = 1e-6 * (1.0 + q);
            let fd = (geman_mcclure(q + h, 5.0) - geman_mcclure((q - h).max(0.0), 5.0)) / (h + h.min(q));
            assert!((fd - geman_mcclure_derivative(q, 5.0)).abs() < 1e-6, "q={q}");
        }
        assert!(geman_mcclure(1e12, 5.0) < 25.0 && geman_mcclure(1e12, 5.0) > 24.99);
        assert!((geman_mcclure(1e-4, 5.0) - 1e-4).abs() < 1e-9);
    }
}

//! The terms that need no data: temporal smoothness, bound penalties and the rest-pose pull.
//!
//! ```text
//! L_time = 1/(T−1) Σ_t ( ‖vec(θ^{t+1} − θ^t)‖₂ + ‖γ^{t+1} − γ^t‖₂ )
//! L_α    = Σ_groups max(0, α − α_max, α_min − α)            (one entry per group)
//! L_θ1^t = Σ_j Σ_c max(0, θ − θ_max, θ_min − θ)            (free components)
//! L_θ2^t = Σ_j Σ_c |θ|                                       (free components)
//! L_α2   = Σ_groups (α − 1)²                                 (one entry per group)
//! ```
//!
//! Gradients: `∂‖d‖/∂d = d/‖d‖` (0 at d = 0), the box penalty's slope is +1 above, −1 below and
//! 0 inside, and `∂|θ|/∂θ = sign(θ)` (0 at 0): subgradients where the terms are not smooth.

use crate::body_model::BodyModel;
use nalgebra::Vector3;

/// Box penalty `max(0, x − hi, lo − x)` and its slope.
pub fn box_penalty(x: f64, lo: f64, hi: f64) -> (f64, f64) {
    if x > hi {
        (x - hi, 1.0)
    } else if x < lo {
        (lo - x, -1.0)
    } else {
        (0.0, 0.0)
    }
}

/// `L_θ1^t` and `L_θ2^t` of one frame, adding `λ_θ1 ∂L_θ1 + λ_θ2 ∂L_θ2` (times `weight`) into
/// `d_rotvecs`. Returns `(L_θ1^t, L_θ2^t)`.
pub fn rotvec_penalties(
    model: &BodyModel,
    rotvecs: &[Vector3<f64>],
    bounds_weight: f64,
    rest_weight: f64,
    d_rotvecs: &mut [Vector3<f64>],
) -> (f64, f64) {
    let bounds = &model.parts().rotvec_bounds;
    let (mut l_bounds, mut l_rest) = (0.0, 0.0);
    for (j, theta) in rotvecs.iter().enumerate() {
        let mask = model.dof_masks()[j];
        let (lo, hi) = bounds[j];
        for c in 0..3 {
            if !mask[c] {
                continue;
            }
            let (p, slope) = box_penalty(theta[c], lo[c], hi[c]);
            l_bounds += p;
            l_rest += theta[c].abs();
            let sign = if theta[c] > 0.0 { 1.0 } else if theta[c] < 0.0 { -1.0 } else { 0.0 };
            d_rotvecs[j][c] += bounds_weight * slope + rest_weight * sign;
        }
    }
    (l_bounds, l_rest)
}

/// `Σ_groups f(α)` over the bone-scale groups (each counted once, through its first member,
/// with that member's index), adding `weight · f'(α)` into `d_bone_scales` for every member (the
/// group's shared-value derivative, as in [`crate::pose`]). `f` returns `(value, slope)`.
fn sum_over_groups(
    model: &BodyModel,
    bone_scales: &[f64],
    weight: f64,
    d_bone_scales: &mut [f64],
    f: impl Fn(usize, f64) -> (f64, f64),
) -> f64 {
    let groups = model.bone_groups();
    let n_groups = model.parts().bone_group_names.len();
    let mut slope_of_group = vec![0.0; n_groups];
    let mut seen = vec![false; n_groups];
    let mut total = 0.0;
    for (j, g) in groups.iter().enumerate() {
        let Some(g) = *g else { continue };
        if seen[g] {
            continue;
        }
        seen[g] = true;
        let (value, slope) = f(j, bone_scales[j]);
        total += value;
        slope_of_group[g] = slope;
    }
    for (j, g) in groups.iter().enumerate() {
        if let Some(g) = *g {
            d_bone_scales[j] += weight * slope_of_group[g];
        }
    }
    total
}

/// `L_α` over groups (each counted once, through its first member), adding `weight ∂L_α` into
/// `d_bone_scales` for every member (the group's shared-value derivative, as in [`crate::pose`]).
pub fn bone_scale_penalty(model: &BodyModel, bone_scales: &[f64], weight: f64, d_bone_scales: &mut [f64]) -> f64 {
    let bounds = &model.parts().bone_scale_bounds;
    sum_over_groups(model, bone_scales, weight, d_bone_scales, |j, a| box_penalty(a, bounds[j].0, bounds[j].1))
}

/// `L_α2` over groups, counted and differentiated as [`bone_scale_penalty`].
pub fn bone_scale_prior(model: &BodyModel, bone_scales: &[f64], weight: f64, d_bone_scales: &mut [f64]) -> f64 {
    sum_over_groups(model, bone_scales, weight, d_bone_scales, |_, a| ((a - 1.0).powi(2), 2.0 * (a - 1.0)))
}

/// `(T−1) L_time` split per transition: returns the (T−1,) values
/// `‖vec(θ^{t+1} − θ^t)‖ + ‖γ^{t+1} − γ^t‖` and adds `scale · ∂/∂(θ, γ)` of their sum into the
/// gradients (so `scale = λ_time / (T−1)` gives the weighted term).
pub fn temporal_smoothness(
    rotvecs: &[Vec<Vector3<f64>>],
    translations: &[Vector3<f64>],
    scale: f64,
    d_rotvecs: &mut [Vec<Vector3<f64>>],
    d_translations: &mut [Vector3<f64>],
) -> Vec<f64> {
    let t_frames = translations.len();
    let mut values = Vec::with_capacity(t_frames.saturating_sub(1));
    for t in 0..t_frames.saturating_sub(1) {
        let rot_norm = rotvecs[t + 1]
            .iter()
            .zip(&rotvecs[t])
            .map(|(a, b)| (a - b).norm_squared())
            .sum::<f64>()
            .sqrt();
        let dg = translations[t + 1] - translations[t];
        let trans_norm = dg.norm();
        values.push(rot_norm + trans_norm);
        if rot_norm > 0.0 {
            for j in 0..rotvecs[t].len() {
                let g = (rotvecs[t + 1][j] - rotvecs[t][j]) * (scale / rot_norm);
                d_rotvecs[t + 1][j] += g;
                d_rotvecs[t][j] -= g;
            }
        }
        if trans_norm > 0.0 {
            let g = dg * (scale / trans_norm);
            d_translations[t + 1] += g;
            d_translations[t] -= g;
        }
    }
    values
}

//! Telling an optimum from a stall, where Levenberg–Marquardt stops before its cap.
//!
//! LM stops when its accepted steps lower L by less than its tolerance, or when no damped step
//! lowers L at all. Both happen at an optimum, and both happen at a stall: where the damped
//! steps cross a kink (the rest-pose pull `|θ|` at θ = 0, the temporal term `‖d‖` at d = 0) or
//! press on a bound, they are rejected, μ grows and the steps shrink to nothing while L could
//! still fall (measured on DANNCE: 24 of 91 frames stopped with μ above 1e-2 of the diagonal).
//! The reported gradient is no judge either: at a kink it holds `±λ` even at the optimum.
//!
//! The judge here is first-order and kink-aware. With `g̃` the gradient of L without the terms
//! whose kinks are within [`KINK`] of the point (the rest-pose pull of a component with
//! `|θ| ≤ KINK`, the temporal term of a transition with `‖d‖ ≤ KINK`), the stationarity
//! vector is the element of least norm of the subdifferential, bounds included:
//!
//! ```text
//! s = argmin ‖g̃ + Σ_i v_i e_i + Σ_t (E_{t+1} − E_t) u_t + Σ_b n_b‖
//!     v_i ∈ [−λ_θ2/T, λ_θ2/T]     (a rotation component at the rest-pose kink)
//!     ‖u_t‖ ≤ λ_time/(T−1)         (a transition at the temporal kink; E_t selects frame t's block)
//!     n_b in the normal cone of the box (a variable on its bound: n ≥ 0 at the upper, ≤ 0 at the lower)
//! ```
//!
//! solved by block coordinate descent (each block's optimum given the others has a closed
//! form: a clamp, a projection onto a ball; the problem is convex with separable constraints,
//! so the sweeps converge; a stopped sweep leaves a valid element of the subdifferential, whose
//! norm bounds the least one from above). s = 0 at a (kink-aware) stationary point.
//!
//! The verdict is then one line search on L itself along `−D⁻¹s` (D = diag(H), LM's damping
//! metric, so that the direction does not depend on the variables' units), from the step the
//! Gauss–Newton model `m(Δ) = gᵀΔ + ½ΔᵀHΔ` puts its minimum at along that line (variables that
//! would reach their bounds first are dropped from the direction, a few rounds), backtracking
//! by 4 until L falls (or until a shorter step's first-order decrease `slope · τ` could no
//! longer exceed the tolerance) and then doubling while it falls more; each trial point is
//! clamped to the box and a rotation component that would cross its kink stops on it. `δ`, the largest
//! decrease found, is 0 when no trial lowers L. A phase that stopped before its cap **stalled**
//! when `δ > tolerance · |L|`, the stop's own per-step tolerance: a single step lowers L by more
//! than LM's stopping test takes for nothing.
//!
//! With a point cloud, each trial point's L is taken on the result's nearest triangles (the
//! closest points on them, not a new search): an upper bound of L there, so `δ` is a lower bound
//! of the decrease along the line, at a seventh of the cost of exact searches.
//!
//! The verdict is one-sided. A stall it reports is a proven one (a point with a lower L was
//! evaluated); an optimum it reports is only a point that this one search cannot improve on.
//! Measured on DANNCE (bench/RESULTS.md), every frame it called stalled was one that Adam,
//! started from LM's result, lowered by more than the tolerance; Adam also lowered others that
//! it did not call stalled, after 100 small steps (by a longer path than one line).

use super::jacobians::FrameColumns;
use super::system::{rotation_change, System};
use crate::body_model::BodyModel;
use crate::error::Result;
use crate::fit::phase::held_at_bound;
use crate::params::Params;

/// Distance from a kink (radians for |θ| and rotation changes, metres for translation changes)
/// within which a point counts as on it: LM's IRLS weights are floored at 0.05 rad (rest pose)
/// and 1e-6 (temporal), and its damped steps leave components this close to the kink when the
/// optimum is there.
pub const KINK: f64 = 1e-3;
/// Block coordinate descent sweeps of the least-norm problem.
const SWEEPS: usize = 30;
/// Rounds that drop variables reaching a bound or kink before the model's step.
const CAUCHY_ROUNDS: usize = 4;
/// Most evaluations of L while backtracking, and while lengthening, in [`descent_left`].
const SEARCH_STEPS: usize = 6;

/// The weights of the terms with kinks, as the objective applies them to one batch.
#[derive(Clone, Copy, Debug)]
pub struct KinkWeights {
    /// `λ_θ2 / T`: the rest-pose pull's slope per rotation component.
    pub rest_pose: f64,
    /// `λ_time / (T − 1)`: the radius of a temporal kink's subdifferential (0 without the term).
    pub temporal: f64,
}

/// The least-norm element `s` of the subdifferential of L at `x` (packed as [`super::Layout`]
/// packs it: `n_shared` shared variables, then the frames' columns), given the objective's
/// `gradient` there (with its `sign(0) = 0`, `d/‖d‖` convention) and the `params` that `x`
/// unpacks to; see the module doc.
pub fn stationarity(
    model: &BodyModel,
    params: &Params,
    columns: &FrameColumns,
    x: &[f64],
    gradient: &[f64],
    bounds: &[(f64, f64)],
    weights: KinkWeights,
) -> Vec<f64> {
    let n_shared = columns.shared.len();
    let n = columns.len();
    let n_t = columns.n_translations();
    let t_frames = params.n_frames();
    let mut s = gradient.to_vec();
    // The rest-pose kinks: remove λ sign(θ), leave an interval block.
    let mut rest_blocks: Vec<(usize, f64)> = Vec::new(); // (packed index, v)
    for t in 0..t_frames {
        for c in 0..columns.rotations.len() {
            let i = n_shared + t * n + n_t + c;
            if x[i].abs() <= KINK && weights.rest_pose > 0.0 {
                let sign = if x[i] > 0.0 { 1.0 } else if x[i] < 0.0 { -1.0 } else { 0.0 }; // the objective's
                s[i] -= weights.rest_pose * sign;
                rest_blocks.push((i, 0.0));
            }
        }
    }
    // The temporal kinks: remove scale d/‖d‖ from both frames, leave a ball block; translations
    // and rotations are separate norms.
    let mut temporal_blocks: Vec<(usize, std::ops::Range<usize>, Vec<f64>)> = Vec::new(); // (t, columns within a frame, u)
    if weights.temporal > 0.0 && t_frames > 1 {
        for t in 0..t_frames - 1 {
            let rotation_change = rotation_change(model, params, t);
            let rotation_norm = rotation_change.iter().map(|d| d.norm_squared()).sum::<f64>().sqrt();
            let translation_change = params.translations[t + 1] - params.translations[t];
            let translation_norm = translation_change.norm();
            // The packed columns' share of d/‖d‖ (0 at d = 0, as the objective's).
            let share = |v: f64, norm: f64| if norm > 0.0 { v / norm } else { 0.0 };
            let rotation_direction: Vec<f64> =
                columns.rotations.iter().map(|&(j, a)| share(rotation_change[j][a], rotation_norm)).collect();
            let translation_direction: Vec<f64> = (0..n_t).map(|a| share(translation_change[a], translation_norm)).collect();
            for (range, norm, direction) in
                [(n_t..n, rotation_norm, rotation_direction), (0..n_t, translation_norm, translation_direction)]
            {
                if range.is_empty() || norm > KINK {
                    continue;
                }
                for (k, i) in range.clone().enumerate() {
                    s[n_shared + (t + 1) * n + i] -= weights.temporal * direction[k];
                    s[n_shared + t * n + i] += weights.temporal * direction[k];
                }
                let width = range.len();
                temporal_blocks.push((t, range, vec![0.0; width]));
            }
        }
    }
    // The box: a normal-cone block per variable on a bound (sign fixed by which bound).
    let mut bound_blocks: Vec<(usize, f64, bool)> = (0..x.len())
        .filter_map(|i| {
            let (lo, hi) = bounds[i];
            if x[i] >= hi {
                Some((i, 0.0, true))
            } else if x[i] <= lo {
                Some((i, 0.0, false))
            } else {
                None
            }
        })
        .collect();
    if rest_blocks.is_empty() && temporal_blocks.is_empty() {
        // Bounds alone: the projected gradient, in closed form.
        for &(i, _, _) in &bound_blocks {
            if held_at_bound(x[i], s[i], bounds[i]) {
                s[i] = 0.0;
            }
        }
        return s;
    }
    for _ in 0..SWEEPS {
        for (i, v) in rest_blocks.iter_mut() {
            let without = s[*i] - *v;
            *v = (-without).clamp(-weights.rest_pose, weights.rest_pose);
            s[*i] = without + *v;
        }
        for (t, range, u) in temporal_blocks.iter_mut() {
            // s_t = a − u, s_{t+1} = b + u: the least ‖·‖² has u = (a − b)/2, held in the ball.
            let (first, second) = (n_shared + *t * n, n_shared + (*t + 1) * n);
            let mut best: Vec<f64> =
                range.clone().enumerate().map(|(k, i)| ((s[first + i] + u[k]) - (s[second + i] - u[k])) / 2.0).collect();
            let norm = best.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm > weights.temporal {
                best.iter_mut().for_each(|v| *v *= weights.temporal / norm);
            }
            for (k, i) in range.clone().enumerate() {
                s[first + i] += u[k] - best[k];
                s[second + i] += best[k] - u[k];
            }
            *u = best;
        }
        for (i, v, upper) in bound_blocks.iter_mut() {
            let without = s[*i] - *v;
            *v = if *upper { (-without).max(0.0) } else { (-without).min(0.0) };
            s[*i] = without + *v;
        }
    }
    s
}

/// The largest decrease of L that one line search along `−D⁻¹s` from `x` finds (D = diag(H),
/// LM's damping metric, so that the direction does not depend on the variables' units), the
/// trial points kept inside the box, a rotation component that would cross its kink stopping
/// on it (see the module doc); 0 when none lowers L. `rotation` tells which packed variables
/// are rotation components; `value_at` is L at a packed point. Backtracking stops once the
/// first-order decrease `slope · τ` of a shorter step is at most `threshold` (the verdict's
/// tolerance: such a step cannot show a stall; 0 searches all [`SEARCH_STEPS`]), which keeps
/// the search at one or two evaluations at an optimum.
#[allow(clippy::too_many_arguments)] // the point, its direction and limits, and how L is evaluated
pub(super) fn descent_left(
    system: &System,
    x: &[f64],
    s: &[f64],
    bounds: &[(f64, f64)],
    rotation: &[bool],
    value: f64,
    threshold: f64,
    mut value_at: impl FnMut(&[f64]) -> Result<f64>,
) -> Result<f64> {
    let scaling = system.damping_diagonal();
    let mut direction: Vec<f64> = s.iter().zip(&scaling).map(|(g, d)| g / d).collect();
    // The step τ at which variable i reaches its bound.
    let limit = |i: usize, d: f64| -> f64 {
        let (lo, hi) = bounds[i];
        if d == 0.0 {
            f64::INFINITY
        } else if d > 0.0 {
            (x[i] - lo) / d
        } else {
            (hi - x[i]) / -d
        }
    };
    // The model's step τ (Gauss–Newton curvature along the direction), then the variables that
    // reach a limit before it are dropped (a few rounds) and τ is held at the nearest limit.
    let (mut tau, mut slope) = (0.0, 0.0);
    for round in 0..=CAUCHY_ROUNDS {
        slope = direction.iter().zip(s).map(|(d, g)| d * g).sum();
        if slope <= 0.0 {
            return Ok(0.0);
        }
        let curvature = system.quadratic_form(&direction);
        let free = if curvature > 0.0 { slope / curvature } else { f64::INFINITY };
        let limits: Vec<f64> = direction.iter().enumerate().map(|(i, &d)| limit(i, d)).collect();
        let nearest = limits.iter().copied().fold(f64::INFINITY, f64::min);
        if nearest >= free || round == CAUCHY_ROUNDS {
            tau = free.min(nearest);
            break;
        }
        for (d, &l) in direction.iter_mut().zip(&limits) {
            if l < free {
                *d = 0.0;
            }
        }
    }
    if !tau.is_finite() || tau <= 0.0 {
        return Ok(0.0);
    }
    let longest = direction.iter().enumerate().map(|(i, &d)| limit(i, d)).fold(f64::INFINITY, f64::min);
    let mut at = |tau: f64| -> Result<f64> {
        // Inside the box, and a rotation component that would cross its kink stops on it (a
        // projected path: every point of it is a point L is defined at).
        let trial: Vec<f64> = (0..x.len())
            .map(|i| {
                let to = (x[i] - tau * direction[i]).clamp(bounds[i].0, bounds[i].1);
                if rotation[i] && x[i].abs() > KINK && to * x[i] < 0.0 { 0.0 } else { to }
            })
            .collect();
        Ok(value - value_at(&trial)?)
    };
    // Backtrack from the model's step until L falls; then lengthen while it falls more.
    let mut best = 0.0_f64;
    let mut step = tau;
    for _ in 0..SEARCH_STEPS {
        let gain = at(step)?;
        if gain > 0.0 {
            best = gain;
            break;
        }
        step /= 4.0;
        if slope * step <= threshold {
            break;
        }
    }
    if best > 0.0 {
        for _ in 0..SEARCH_STEPS {
            let longer = (step * 2.0).min(longest);
            if longer <= step {
                break;
            }
            let gain = at(longer)?;
            if gain <= best {
                break;
            }
            (best, step) = (gain, longer);
        }
    }
    Ok(best)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One frame of three variables, `L = ½‖x − c‖²` (H = I): the first variable's bound stops
    /// it, the second (a rotation) would cross its kink at 0.
    #[test]
    fn the_line_search_drops_variables_at_their_bounds_and_stops_rotations_at_their_kink() {
        let system = System {
            diagonal: vec![faer::Mat::<f64>::identity(3, 3)],
            coupling: Vec::new(),
            cross: vec![faer::Mat::zeros(3, 0)],
            shared: faer::Mat::zeros(0, 0),
        };
        let target = [1.0, -0.5, 0.0];
        let value = |x: &[f64]| 0.5 * x.iter().zip(&target).map(|(a, b)| (a - b) * (a - b)).sum::<f64>();
        let x = [0.5, 0.3, 0.0];
        let s: Vec<f64> = x.iter().zip(&target).map(|(a, b)| a - b).collect();
        let bounds = [(-1.0, 0.6), (-2.0, 2.0), (-2.0, 2.0)];
        let rotation = [false, true, false];
        let mut evaluated = Vec::new();
        let gain = descent_left(&system, &x, &s, &bounds, &rotation, value(&x), 0.0, |p| {
            evaluated.push(p.to_vec());
            Ok(value(p))
        })
        .expect("no evaluation fails");
        // The first variable would reach its bound at a fifth of the model's step, so it is
        // dropped; the rotation stops at 0 instead of going to −0.5.
        assert_eq!(evaluated.first(), Some(&vec![0.5, 0.0, 0.0]));
        assert!((gain - 0.5 * (0.8 * 0.8 - 0.5 * 0.5)).abs() < 1e-12, "gain {gain}");
        assert!(evaluated.iter().all(|p| p[0] == 0.5 && p[1] >= 0.0), "{evaluated:?}");
        // At the optimum nothing is found.
        let gain = descent_left(&system, &target, &[0.0; 3], &bounds, &rotation, 0.0, 0.0, |p| Ok(value(p))).expect("runs");
        assert_eq!(gain, 0.0);
    }
}

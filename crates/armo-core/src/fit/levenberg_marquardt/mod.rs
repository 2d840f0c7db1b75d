//! Levenberg–Marquardt for the pose stage: a second-order solver of the same objective that
//! Adam minimises ([`crate::objective`]), over one batch of contiguous frames.
//!
//! Each iteration linearises the residuals about the current pose and solves
//!
//! ```text
//! (H + μ diag(H)) Δ = −∇L,     x ← Π_box(x + Δ)   if L decreases, else μ ← 4μ and retry
//! ```
//!
//! with `∇L` the exact gradient of [`crate::objective::Objective`] and `H` the Gauss–Newton
//! matrix of the residuals, each term's weight fixed at its current value (iteratively
//! reweighted least squares, IRLS):
//!
//! - keypoints: `r = Π_c(P_k) − y_kc` (2 per observation), weight
//!   `ω = λ_kp/T · conf · ρ'(‖r₀‖²)`; Geman–McClure's ρ is concave in `q = r²`, so
//!   `ρ(q) ≤ ρ(q₀) + ρ'(q₀)(q − q₀)`: the reweighted problem bounds the robust one from above;
//! - cloud points, weight `λ_pc/(T P)`, with `p` the nearest surface point at its current
//!   barycentric coordinates: inside a face point to plane, `r = n·(x − p)` with `n` the unit
//!   direction from p to x (the face normal), so that sliding along the face is free as it is
//!   in the objective; on an edge or a corner, where the distance curves in more than one
//!   direction, point to point, `r = x − p`. Either way the gradient is the exact one of `‖x − p‖²`;
//! - temporal smoothness `‖d‖` (d the frame-to-frame change of all rotations, or of γ): as
//!   `‖d‖²/(2‖d₀‖)` (a majoriser), Hessian `λ_time/((T−1)‖d₀‖)` on both frames and its
//!   negative between them; this is the only coupling of frames, so `H` is block tridiagonal
//!   with diagonal off-diagonal blocks and [`block_tridiagonal`] solves it in time linear in T;
//! - rest-pose pull `|θ|` as `θ²/(2|θ₀|)`, Hessian `λ_θ2/(T |θ₀|)` (|θ₀| at least 1e-3 rad).
//!
//! The Jacobians ([`jacobians`]) are hand-derived and checked against finite differences; the
//! gradient `Σ 2ω Jᵀr` of the data terms is checked against the objective's.
//!
//! Bounds are held exactly (projected Newton): a variable at a bound whose gradient pushes it
//! out is held fixed for the iteration, the others are solved for and the step is clamped to
//! the box. The rotation-bound penalty is then always 0.
//!
//! μ follows Nielsen's rule: after a step that lowered L by a fraction ρ of the decrease the
//! quadratic model predicted, `μ ← μ max(1/3, 1 − (2ρ − 1)³)`; after a rejected one μ grows by
//! 2, 4, 8, … Trial steps are evaluated on the cloud's last nearest triangles (an upper bound of
//! L, as between Adam's refreshes), which are searched again exactly every few iterations.
//!
//! A phase stops when two accepted steps in a row lower L by less than
//! `relative_tolerance / window` of L each (the mean rate at which [`super::phase`] stops Adam
//! over its window; one short step may only be a heavily damped one), the second right after an
//! exact search, when no damped step lowers L any more (L is then stationary to working
//! precision), or at `max_iterations`. Each iteration is one Gauss–Newton system and one or a
//! few evaluations; records are written before each step, as Adam's are.

pub mod block_tridiagonal;
pub mod jacobians;
pub mod normal_equations;

use super::layout::{Layout, VariableKind};
use super::phase::{held_at_bound, project, projected_gradient_norm, IterationRecord, PhaseLimits};
use crate::body_model::BodyModel;
use crate::error::{ArmoError, Result};
use crate::kinematics::masked_rotvec;
use crate::objective::point_cloud_term::NearestTriangles;
use crate::objective::Objective;
use crate::params::Params;
use block_tridiagonal::solve_block_tridiagonal;
use jacobians::FrameColumns;
use normal_equations::frame_system;
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};

/// Smallest |θ| (radians) in the rest-pose pull's IRLS weight.
const REST_POSE_FLOOR_RAD: f64 = 1e-3;
/// Smallest frame-to-frame change (radians or metres) in the temporal term's IRLS weight.
const TEMPORAL_FLOOR: f64 = 1e-6;
/// Initial damping μ, relative to the diagonal of H.
const INITIAL_DAMPING: f64 = 1e-4;
/// Tries per iteration before the phase is declared stationary.
const MAX_TRIES: usize = 12;
/// Iterations between exact nearest-triangle searches (trial steps reuse the last ones).
const REFRESH_EVERY: usize = 4;

/// Runs Levenberg–Marquardt on the per-frame variables of `kinds` (γ and rotations), starting
/// from `params`; returns the history. Arguments as [`super::phase::run_phase`], without
/// learning rates.
#[allow(clippy::too_many_arguments)] // the phase's inputs, each used once
pub fn run_lm_phase(
    model: &BodyModel,
    objective: &Objective<'_>,
    params: &mut Params,
    kinds: &[VariableKind],
    limits: &PhaseLimits,
    label: &str,
    cache: &mut [NearestTriangles],
    cancelled: &AtomicBool,
) -> Result<Vec<IterationRecord>> {
    let t_frames = params.n_frames();
    let layout = Layout::new(model, t_frames, kinds);
    let columns = FrameColumns::new(model, kinds);
    let n = columns.len();
    if layout.len() != t_frames * n {
        return Err(ArmoError::Value(format!(
            "{label}: the Levenberg–Marquardt solver moves per-frame variables only (translations and rotations), not {kinds:?}"
        )));
    }
    let mut history = Vec::new();
    if layout.is_empty() || limits.max_iterations == 0 {
        return Ok(history);
    }
    let bounds = layout.bounds(model);
    let mut x = layout.pack(params);
    project(&mut x, &bounds);
    layout.unpack(&x, params);
    let evaluate = |p: &Params, cache: &mut [NearestTriangles], iteration: usize, refresh: bool| {
        objective.evaluate_cached(p, cache, refresh).map_err(|e| match e {
            ArmoError::Value(m) => ArmoError::Diverged(format!("the fit diverged in {label} at iteration {iteration}: {m}")),
            other => other,
        })
    };
    let mut evaluation = evaluate(params, cache, 0, true)?;
    let mut exact = true; // whether `evaluation` used exact nearest triangles
    let tolerance = limits.relative_tolerance / limits.window.max(1) as f64;
    let mut damping = INITIAL_DAMPING;
    let mut growth = 2.0; // μ's factor at the next rejection (doubles with each one)
    let mut stop = false;
    // A small decrease with cached nearest triangles: refresh them, and stop if the next step
    // is small too.
    let mut settling = false;
    let mut small_steps = 0; // accepted steps in a row that lowered L by less than the tolerance
    for iteration in 0..limits.max_iterations {
        if cancelled.load(Ordering::Relaxed) {
            return Err(ArmoError::Cancelled(format!("the fit was stopped in {label} at iteration {iteration}")));
        }
        if !exact && (iteration % REFRESH_EVERY == 0 || settling) {
            evaluation = evaluate(params, cache, iteration, true)?;
            exact = true;
        }
        let gradient = layout.pack(&evaluation.gradient);
        history.push(IterationRecord::new(iteration, &evaluation, projected_gradient_norm(&x, &gradient, &bounds)));
        if stop || iteration + 1 == limits.max_iterations {
            break;
        }
        let (diagonal, coupling) = gauss_newton_blocks(model, objective, params, &columns, cache)?;
        // Held: at a bound with the gradient pushing out (the rest of the box is free).
        let held: Vec<bool> = x
            .iter()
            .zip(&gradient)
            .zip(&bounds)
            .map(|((&v, &g), &b)| held_at_bound(v, g, b))
            .collect();
        let mut accepted = false;
        for _ in 0..MAX_TRIES {
            let Some((step, predicted)) = damped_step(&diagonal, &coupling, &gradient, &held, damping, n) else {
                damping *= 10.0;
                continue;
            };
            let mut trial_x: Vec<f64> = x.iter().zip(&step).map(|(v, d)| v + d).collect();
            project(&mut trial_x, &bounds);
            if trial_x == x {
                break; // the step is below the resolution of x: stationary
            }
            let mut trial = params.clone();
            layout.unpack(&trial_x, &mut trial);
            match evaluate(&trial, cache, iteration + 1, false) {
                Ok(e) if e.value < evaluation.value => {
                    let decrease = evaluation.value - e.value;
                    let small = decrease <= tolerance * evaluation.value.abs();
                    // Nielsen's update: μ follows how well the quadratic model predicted the decrease.
                    let gain = if predicted > 0.0 { decrease / predicted } else { 0.0 };
                    damping = (damping * (1.0 / 3.0_f64).max(1.0 - (2.0 * gain - 1.0).powi(3))).max(1e-12);
                    growth = 2.0;
                    // One short step may only be a damped one: stop after two in a row, the
                    // last from exact nearest triangles.
                    small_steps = if small { small_steps + 1 } else { 0 };
                    stop = small_steps >= 2 && exact;
                    settling = small && !stop;
                    x = trial_x;
                    *params = trial;
                    evaluation = e;
                    exact = false;
                    accepted = true;
                    break;
                }
                // Worse, or not finite (a step far too long): damp harder.
                Ok(_) | Err(ArmoError::Diverged(_)) => {
                    damping *= growth;
                    growth *= 2.0;
                }
                Err(other) => return Err(other),
            }
        }
        if !accepted {
            // Stationary with these nearest triangles: stop if they were exact, else refresh.
            stop = exact;
            settling = !exact;
            evaluation = evaluate(params, cache, iteration + 1, true)?;
            exact = true;
        }
    }
    Ok(history)
}

/// Per frame `H_t` `(n, n)` and the couplings `c_t` `(T−1,)` of `(n,)`.
type Blocks = (Vec<faer::Mat<f64>>, Vec<Vec<f64>>);

/// The Gauss–Newton blocks at `params`: per frame `H_t` (data terms, rest-pose pull and the
/// temporal term's diagonal) and the temporal couplings `c_t` between frames t and t+1.
fn gauss_newton_blocks(
    model: &BodyModel,
    objective: &Objective<'_>,
    params: &Params,
    columns: &FrameColumns,
    cache: &[NearestTriangles],
) -> Result<Blocks> {
    let t_frames = params.n_frames();
    let inv_t = 1.0 / t_frames as f64;
    let w = objective.weights();
    let mut diagonal: Vec<faer::Mat<f64>> = (0..t_frames)
        .into_par_iter()
        .map(|t| {
            frame_system(model, objective.cameras(), objective.frame_data(t), w, params, t, inv_t, columns, &cache[t])
                .map(|s| s.hessian)
        })
        .collect::<Result<_>>()?;
    let n_t = columns.n_translations();
    for (t, h) in diagonal.iter_mut().enumerate() {
        for (c, &(joint, axis)) in columns.rotations.iter().enumerate() {
            let theta = params.rotvecs[t][joint][axis].abs().max(REST_POSE_FLOOR_RAD);
            h[(n_t + c, n_t + c)] += w.rest_pose * inv_t / theta;
        }
    }
    let mut coupling = Vec::with_capacity(t_frames.saturating_sub(1));
    if w.temporal > 0.0 && t_frames > 1 {
        let scale = w.temporal / (t_frames - 1) as f64;
        for t in 0..t_frames - 1 {
            let rot_norm = (0..model.n_joints())
                .map(|j| {
                    (masked_rotvec(model, j, &params.rotvecs[t + 1][j]) - masked_rotvec(model, j, &params.rotvecs[t][j])).norm_squared()
                })
                .sum::<f64>()
                .sqrt();
            let trans_norm = (params.translations[t + 1] - params.translations[t]).norm();
            let c_rot = scale / rot_norm.max(TEMPORAL_FLOOR);
            let c_trans = scale / trans_norm.max(TEMPORAL_FLOOR);
            let c: Vec<f64> = (0..columns.len()).map(|i| if i < n_t { c_trans } else { c_rot }).collect();
            for (i, &ci) in c.iter().enumerate() {
                diagonal[t][(i, i)] += ci;
                diagonal[t + 1][(i, i)] += ci;
            }
            coupling.push(c);
        }
    } else {
        coupling = vec![vec![0.0; columns.len()]; t_frames.saturating_sub(1)];
    }
    Ok((diagonal, coupling))
}

/// Solves `(H + μ D) Δ = −g` (D = diag(H), floored) with the `held` variables fixed at Δ = 0,
/// returning Δ and the decrease the quadratic model predicts, `½(μ ΔᵀDΔ − gᵀΔ)`; `None` when
/// the damped system is not positive definite.
fn damped_step(
    diagonal: &[faer::Mat<f64>],
    coupling: &[Vec<f64>],
    gradient: &[f64],
    held: &[bool],
    damping: f64,
    n: usize,
) -> Option<(Vec<f64>, f64)> {
    let largest = diagonal.iter().flat_map(|h| (0..n).map(move |i| h[(i, i)])).fold(0.0_f64, f64::max).max(1e-300);
    let mut damping_diagonal = Vec::with_capacity(gradient.len());
    let mut blocks = Vec::with_capacity(diagonal.len());
    let mut rhs = Vec::with_capacity(diagonal.len());
    for (t, h) in diagonal.iter().enumerate() {
        let mut d = h.clone();
        for i in 0..n {
            let dii = h[(i, i)] + 1e-9 * largest;
            d[(i, i)] += damping * dii;
            damping_diagonal.push(dii);
        }
        let mut r: Vec<f64> = gradient[t * n..(t + 1) * n].iter().map(|g| -g).collect();
        for i in (0..n).filter(|&i| held[t * n + i]) {
            for j in 0..n {
                d[(i, j)] = 0.0;
                d[(j, i)] = 0.0;
            }
            d[(i, i)] = 1.0;
            r[i] = 0.0;
        }
        blocks.push(d);
        rhs.push(r);
    }
    let coupling: Vec<Vec<f64>> = coupling
        .iter()
        .enumerate()
        .map(|(t, c)| c.iter().enumerate().map(|(i, &ci)| if held[t * n + i] || held[(t + 1) * n + i] { 0.0 } else { ci }).collect())
        .collect();
    let x = solve_block_tridiagonal(&blocks, &coupling, &rhs).ok()?;
    let step: Vec<f64> = x.into_iter().flatten().collect();
    if !step.iter().all(|v| v.is_finite()) {
        return None;
    }
    let predicted = 0.5
        * step
            .iter()
            .zip(gradient)
            .zip(&damping_diagonal)
            .map(|((&d, &g), &dii)| damping * dii * d * d - g * d)
            .sum::<f64>();
    Some((step, predicted))
}

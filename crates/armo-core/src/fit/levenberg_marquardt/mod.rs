//! Levenberg–Marquardt for the pose and shape stages: a second-order solver of the same
//! objective that Adam minimises ([`crate::objective`]), over one batch of frames (a pose
//! batch's contiguous ones, or the shape stage's subset).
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
//! - rest-pose pull `|θ|` as `θ²/(2|θ₀|)`, Hessian `λ_θ2/(T |θ₀|)` (|θ₀| at least 0.05 rad);
//! - the keypoint-offset prior `λ_δ ‖δ‖²` and the bone-scale prior `λ_α2 (α − 1)²`, exactly
//!   quadratic, Hessians `2λ_δ` and `2λ_α2`.
//!
//! The shape stage also moves variables shared by every frame (σ, the bone-scale groups, the
//! keypoint offsets; their Jacobian columns are in [`jacobians`]). Its temporal weight is 0, so
//! the frames couple only through them: `H` is an arrowhead, and [`arrowhead`] eliminates the
//! frames in parallel and solves the small Schur complement of the shared variables.
//!
//! The Jacobians ([`jacobians`]) are hand-derived and checked against finite differences; the
//! gradient `Σ 2ω Jᵀr` of the data terms is checked against the objective's.
//! `system.rs` assembles a batch's `H` from the frames' normal equations ([`normal_equations`]),
//! and `damped_step.rs` solves the damped, projected step on it.
//!
//! Bounds are held exactly (projected Newton): a variable at a bound whose gradient pushes it
//! out is held fixed for the iteration, the others are solved for and the step is clamped to
//! the box. The rotation-bound penalty is then always 0.
//!
//! μ follows Nielsen's rule: after a step that lowered L by a fraction ρ of the decrease the
//! quadratic model predicted for it (the step as clamped to the box: clamps are not a poor
//! model), `μ ← μ max(1/3, 1 − (2ρ − 1)³)`; after a rejected one μ grows by
//! 2, 4, 8, … A trial step is evaluated on the cloud's last nearest triangles (an upper bound of
//! L) and, unless that clearly lowers L, again on exact ones: judged on the last ones alone,
//! steps that slide cloud points onto other faces read as no better, and LM stalled far from
//! the optimum (measured: the shape stage's test case stopped at an L that Adam then lowered by
//! 0.4 % of the phase's decrease). The nearest triangles are searched exactly at least every
//! few iterations and before every stop.
//!
//! A trust region keeps steps in their basin: each frame's step is shortened until no rotation
//! component moves by more than 0.5 rad. The objective has many minima per frame (Geman–McClure,
//! bounds), and longer steps jumped between them: which optimum LM reached then depended on
//! rounding (an ulp in the input moved keypoints by up to 92 mm; bench/RESULTS.md).
//!
//! Where nothing couples the frames (no shared variables, no temporal term) each frame is
//! solved alone, with its own μ, decisions and stop ([`frame_by_frame`]): with one decision for
//! the batch, one frame's data steered every other frame's path.
//!
//! A phase stops when two accepted steps in a row lower L by less than
//! `relative_tolerance / window` of L each (the mean rate at which [`super::phase`] stops Adam
//! over its window; one short step may only be a heavily damped one), when no damped step
//! lowers L any more (L is then stationary to working precision), or at `max_iterations`. Each
//! iteration is one Gauss–Newton system and one or a few evaluations; records are written before
//! each step, as Adam's are.
//!
//! Stopping before the cap is not yet convergence: damped steps also shrink to nothing at a
//! kink of `|θ|` or `‖d‖` or at a bound while L could still fall. At the stop, one line search
//! along the kink-aware projected gradient ([`mod@stationarity`]) gives the verdict: the phase's
//! last record holds the decrease it found, and, where that exceeds the stopping tolerance, the
//! frames that stalled (all of the batch's, or, solved apart, each frame's own).

pub mod arrowhead;
pub mod block_tridiagonal;
mod damped_step;
pub mod frame_by_frame;
pub mod jacobians;
pub mod normal_equations;
pub mod stationarity;
mod system;

use super::layout::{Layout, VariableKind};
use super::phase::{held_at_bound, project, projected_gradient_norm, IterationRecord, PhaseLimits};
use crate::body_model::BodyModel;
use crate::error::{ArmoError, Result};
use crate::kinematics::masked_rotvec;
use crate::objective::point_cloud_term::NearestTriangles;
use crate::objective::Objective;
use crate::params::Params;
use damped_step::{damped_step, limit_rotation_steps};
use jacobians::FrameColumns;
use stationarity::{descent_left, stationarity, KinkWeights};
use system::{gauss_newton_system, System};
use std::sync::atomic::{AtomicBool, Ordering};

/// Initial damping μ, relative to the diagonal of H.
const INITIAL_DAMPING: f64 = 1e-4;
/// Tries per iteration before the phase is declared stationary.
const MAX_TRIES: usize = 12;
/// Iterations between exact nearest-triangle searches at the current point.
const REFRESH_EVERY: usize = 4;
/// The largest change of one rotation component (radians) in one step, per frame. Measured on
/// the DANNCE labels (bench/RESULTS.md, "How far the fit moves…"): without it an ulp in the
/// labels moved LM's keypoints by up to 92 mm (the shape held), with 0.5 rad by 5 mm, and the
/// fits were more accurate; 0.25 and 0.1 rad ran into the iteration caps.
const MAX_ROTATION_STEP_RAD: f64 = 0.5;

/// Runs Levenberg–Marquardt on the variables of `kinds`, starting from `params`; returns the
/// history. Arguments as [`super::phase::run_phase`], without learning rates. Shared variables
/// (σ, bone scales, keypoint offsets) need `λ_time = 0`, as in the shape stage: they couple
/// every frame, and the frames are then eliminated independently ([`arrowhead`]). With
/// neither shared variables nor the temporal term nothing couples the frames, and each is
/// solved on its own ([`frame_by_frame`]).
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
    let n_shared = columns.shared.len();
    if columns.shared.n_offsets > 0 && params.keypoint_offsets.len() != model.n_keypoints() {
        params.keypoint_offsets = vec![nalgebra::Vector3::zeros(); model.n_keypoints()]; // as Adam starts them
    }
    if layout.len() != n_shared + t_frames * n {
        return Err(ArmoError::Value(format!(
            "{label}: the Levenberg–Marquardt solver's columns ({n_shared} shared, {n} per frame) do not match the {} variables of {kinds:?}",
            layout.len()
        )));
    }
    if n_shared > 0 && t_frames > 1 && objective.weights().temporal > 0.0 {
        return Err(ArmoError::Value(format!(
            "{label}: the Levenberg–Marquardt solver moves shared variables ({kinds:?}) only without the temporal term (λ_time = 0, as in the shape stage)"
        )));
    }
    if layout.is_empty() || limits.max_iterations == 0 {
        return Ok(Vec::new());
    }
    if n_shared == 0 && t_frames > 1 && objective.weights().temporal == 0.0 {
        return frame_by_frame::run_frames_apart(model, objective, params, kinds, limits, label, cache, cancelled);
    }
    run_lm_batch(model, objective, params, kinds, limits, label, cache, cancelled, None)
}

/// The root translation and masked rotations of one frame, as each record saw them.
pub(crate) type Trajectory = Vec<(nalgebra::Vector3<f64>, Vec<nalgebra::Vector3<f64>>)>;

/// [`run_lm_phase`] on the whole batch at once: one μ and one accept-or-reject decision for
/// all its frames. `trajectory`, when given, receives frame 0's pose at every record (for a
/// single-frame batch: see [`frame_by_frame`]).
#[allow(clippy::too_many_arguments)] // run_lm_phase's inputs and the trajectory
pub(crate) fn run_lm_batch(
    model: &BodyModel,
    objective: &Objective<'_>,
    params: &mut Params,
    kinds: &[VariableKind],
    limits: &PhaseLimits,
    label: &str,
    cache: &mut [NearestTriangles],
    cancelled: &AtomicBool,
    mut trajectory: Option<&mut Trajectory>,
) -> Result<Vec<IterationRecord>> {
    let t_frames = params.n_frames();
    let layout = Layout::new(model, t_frames, kinds);
    let columns = FrameColumns::new(model, kinds);
    let n = columns.len();
    let n_shared = columns.shared.len();
    let mut history = Vec::new();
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
    // `cache` holds the nearest triangles of the last exact search; the Gauss–Newton system and
    // the records use those of `params` (searched again every REFRESH_EVERY iterations).
    let mut evaluation = evaluate(params, cache, 0, true)?;
    let mut exact = true; // whether `evaluation` used exact nearest triangles
    let tolerance = limits.relative_tolerance / limits.window.max(1) as f64;
    let mut damping = INITIAL_DAMPING;
    let mut growth = 2.0; // μ's factor at the next rejection (doubles with each one)
    let mut stop = false;
    let mut small_steps = 0; // accepted steps in a row that lowered L by less than the tolerance
    // The last Gauss–Newton system (at the result, or one accepted step before it): the
    // verdict takes its metric and first trial step from it, which need not be exact there.
    let mut last_system: Option<System> = None;
    for iteration in 0..limits.max_iterations {
        if cancelled.load(Ordering::Relaxed) {
            return Err(ArmoError::Cancelled(format!("the fit was stopped in {label} at iteration {iteration}")));
        }
        if !exact && (iteration % REFRESH_EVERY == 0 || small_steps > 0) {
            evaluation = evaluate(params, cache, iteration, true)?;
            exact = true;
        }
        let gradient = layout.pack(&evaluation.gradient);
        history.push(IterationRecord::new(iteration, &evaluation, projected_gradient_norm(&x, &gradient, &bounds)));
        if let Some(poses) = trajectory.as_deref_mut() {
            let masked = params.rotvecs[0].iter().enumerate().map(|(j, r)| masked_rotvec(model, j, r)).collect();
            poses.push((params.translations[0], masked));
        }
        if stop || iteration + 1 == limits.max_iterations {
            break;
        }
        let system = gauss_newton_system(model, objective, params, &columns, cache)?;
        // Held: at a bound with the gradient pushing out (the rest of the box is free).
        let held: Vec<bool> = x
            .iter()
            .zip(&gradient)
            .zip(&bounds)
            .map(|((&v, &g), &b)| held_at_bound(v, g, b))
            .collect();
        let mut accepted = false;
        for _ in 0..MAX_TRIES {
            let Some(mut step) = damped_step(&system, &x, &gradient, &held, &bounds, damping) else {
                damping *= 10.0;
                continue;
            };
            limit_rotation_steps(&mut step, n_shared, n, columns.n_translations(), MAX_ROTATION_STEP_RAD);
            let mut trial_x: Vec<f64> = x.iter().zip(&step).map(|(v, d)| v + d).collect();
            project(&mut trial_x, &bounds);
            if trial_x == x {
                break; // the step is below the resolution of x: stationary
            }
            // The decrease the quadratic model predicts for the step actually taken (clamped to
            // the box): with the unclamped step's, every clamp would read as a poor model and
            // keep μ high.
            let taken: Vec<f64> = trial_x.iter().zip(&x).map(|(a, b)| a - b).collect();
            let predicted = -(taken.iter().zip(&gradient).map(|(d, g)| d * g).sum::<f64>() + 0.5 * system.quadratic_form(&taken));
            let mut trial = params.clone();
            layout.unpack(&trial_x, &mut trial);
            // On the last nearest triangles first (cheap, an upper bound of L); a step that does
            // not clearly lower that bound is judged on exact ones.
            let mut outcome = evaluate(&trial, cache, iteration + 1, false);
            let clear = matches!(&outcome, Ok(e) if evaluation.value - e.value > tolerance * evaluation.value.abs());
            if !clear {
                outcome = evaluate(&trial, cache, iteration + 1, true);
            }
            match outcome {
                Ok(e) if e.value < evaluation.value => {
                    let decrease = evaluation.value - e.value;
                    let small = decrease <= tolerance * evaluation.value.abs();
                    // Nielsen's update: μ follows how well the quadratic model predicted the decrease.
                    let gain = if predicted > 0.0 { decrease / predicted } else { 0.0 };
                    damping = (damping * (1.0 / 3.0_f64).max(1.0 - (2.0 * gain - 1.0).powi(3))).max(1e-12);
                    growth = 2.0;
                    // One short step may only be a damped one: stop after two in a row (a short
                    // one was judged on exact nearest triangles).
                    small_steps = if small { small_steps + 1 } else { 0 };
                    stop = small_steps >= 2;
                    x = trial_x;
                    *params = trial;
                    evaluation = e;
                    exact = !clear;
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
        last_system = Some(system);
        if !accepted {
            // Stationary with these nearest triangles: stop if they were exact, else search again.
            stop = exact;
            evaluation = evaluate(params, cache, iteration + 1, true)?;
            exact = true;
        }
    }
    // The verdict at the last record: an optimum, or a stall (see [`mod@stationarity`]).
    let below_cap = history.len() < limits.max_iterations;
    if let Some(last) = history.last_mut() {
        // The last record's L is the evaluation's: the stop's tolerance, in units of L.
        let threshold = tolerance * evaluation.value.abs();
        last.descent_left = judge(model, objective, params, kinds, cache, &evaluation, last_system.take(), threshold)?;
        if below_cap && last.descent_left > threshold {
            last.stalled_frames = (0..t_frames).collect();
        }
    }
    Ok(history)
}

/// The decrease of L that one kink-aware projected steepest-descent line search from
/// `params` finds over the variables of `kinds` ([`mod@stationarity`]): 0 at a stationary point,
/// above LM's tolerance where it stopped short of one. `cache` holds the nearest triangles at
/// `params` (it is left as it is).
pub fn descent_left_at(
    model: &BodyModel,
    objective: &Objective<'_>,
    params: &Params,
    kinds: &[VariableKind],
    cache: &[NearestTriangles],
) -> Result<f64> {
    let mut scratch = cache.to_vec();
    let evaluation = objective.evaluate_cached(params, &mut scratch, true)?;
    judge(model, objective, params, kinds, &scratch, &evaluation, None, 0.0)
}

/// [`descent_left_at`] with `params`' evaluation, a Gauss–Newton system built there or nearby
/// (one is built when `None`) and the decrease below which a shorter step is not tried. A trial
/// point where L is not finite counts as no decrease.
#[allow(clippy::too_many_arguments)] // the point and what is known at it
fn judge(
    model: &BodyModel,
    objective: &Objective<'_>,
    params: &Params,
    kinds: &[VariableKind],
    cache: &[NearestTriangles],
    evaluation: &crate::objective::Evaluation,
    system: Option<System>,
    threshold: f64,
) -> Result<f64> {
    let t_frames = params.n_frames();
    let layout = Layout::new(model, t_frames, kinds);
    let columns = FrameColumns::new(model, kinds);
    let (n, n_shared) = (columns.len(), columns.shared.len());
    let system = match system {
        Some(system) => system,
        None => gauss_newton_system(model, objective, params, &columns, cache)?,
    };
    let bounds = layout.bounds(model);
    let x = layout.pack(params);
    let gradient = layout.pack(&evaluation.gradient);
    let weights = objective.weights();
    let kink_weights = KinkWeights {
        rest_pose: weights.rest_pose / t_frames as f64,
        temporal: if t_frames > 1 { weights.temporal / (t_frames - 1) as f64 } else { 0.0 },
    };
    let rotation: Vec<bool> = (0..x.len()).map(|i| i >= n_shared && (i - n_shared) % n.max(1) >= columns.n_translations()).collect();
    let s = stationarity(model, params, &columns, &x, &gradient, &bounds, kink_weights);
    let mut scratch = cache.to_vec(); // the phase's nearest triangles stay those of its result
    let mut trial = params.clone();
    // Trial points on the result's nearest triangles: an upper bound of L there, so a decrease
    // found is one that L has too (the verdict stays one-sided), at a seventh of an exact search.
    descent_left(&system, &x, &s, &bounds, &rotation, evaluation.value, threshold, |point| {
        layout.unpack(point, &mut trial);
        match objective.evaluate_cached(&trial, &mut scratch, false) {
            Ok(e) => Ok(e.value),
            Err(ArmoError::Value(_)) => Ok(f64::INFINITY), // not finite there: no decrease
            Err(other) => Err(other),
        }
    })
}

/// For the tests: a reproducible sequence of numbers in [−0.5, 0.5) (a 64-bit linear
/// congruential generator) from `seed`.
#[cfg(test)]
pub(crate) fn uniform_numbers(seed: u64) -> impl FnMut() -> f64 {
    let mut state = seed;
    move || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    }
}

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
pub mod frame_by_frame;
pub mod jacobians;
pub mod normal_equations;
pub mod stationarity;

use super::layout::{Layout, VariableKind};
use super::phase::{held_at_bound, project, projected_gradient_norm, IterationRecord, PhaseLimits};
use crate::body_model::BodyModel;
use crate::error::{ArmoError, Result};
use crate::kinematics::masked_rotvec;
use crate::objective::point_cloud_term::NearestTriangles;
use crate::objective::Objective;
use crate::params::Params;
use arrowhead::ArrowheadFactor;
use block_tridiagonal::solve_block_tridiagonal;
use jacobians::FrameColumns;
use normal_equations::frame_system;
use stationarity::{descent_left, stationarity, KinkWeights};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};

/// Smallest |θ| (radians) in the rest-pose pull's IRLS weight: below it the majoriser's
/// curvature would pin components near 0, which then leave it only geometrically slowly
/// (measured: 1e-3 rad took half as many more iterations in the shape stage and stopped higher).
const REST_POSE_FLOOR_RAD: f64 = 5e-2;
/// Smallest frame-to-frame change (radians or metres) in the temporal term's IRLS weight.
const TEMPORAL_FLOOR: f64 = 1e-6;
/// Initial damping μ, relative to the diagonal of H.
const INITIAL_DAMPING: f64 = 1e-4;
/// Tries per iteration before the phase is declared stationary.
const MAX_TRIES: usize = 12;
/// Iterations between exact nearest-triangle searches at the current point.
const REFRESH_EVERY: usize = 4;
/// Rounds of a damped step that fix the variables it carries across their bounds.
const BOUND_ROUNDS: usize = 4;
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
    descent_left(&system, &x, &s, &bounds, &rotation, evaluation.value, threshold, |point| {
        layout.unpack(point, &mut trial);
        match objective.evaluate_cached(&trial, &mut scratch, true) {
            Ok(e) => Ok(e.value),
            Err(ArmoError::Value(_)) => Ok(f64::INFINITY), // not finite there: no decrease
            Err(other) => Err(other),
        }
    })
}

/// The temporal term's rotation change `θ^{t+1} − θ^t` from frame t to t+1, per joint (masked
/// rotation vectors, as the objective takes them; radians).
fn rotation_change(model: &BodyModel, params: &Params, t: usize) -> Vec<nalgebra::Vector3<f64>> {
    (0..model.n_joints())
        .map(|j| masked_rotvec(model, j, &params.rotvecs[t + 1][j]) - masked_rotvec(model, j, &params.rotvecs[t][j]))
        .collect()
}

/// Shortens each frame's share of `step` (packed: `n_shared` shared variables, then `n` per
/// frame, the first `n_translations` of them translations) so that none of its rotation
/// components moves by more than `radius`; the shared variables shrink with the frame that
/// shrinks most. Each frame keeps its direction, and the box is kept: every point between a
/// point and its projected step is inside it.
fn limit_rotation_steps(step: &mut [f64], n_shared: usize, n: usize, n_translations: usize, radius: f64) {
    let mut smallest = 1.0_f64;
    for block in step[n_shared..].chunks_mut(n.max(1)) {
        let largest = block[n_translations.min(block.len())..].iter().fold(0.0_f64, |m, d| m.max(d.abs()));
        if largest > radius {
            let shrink = radius / largest;
            smallest = smallest.min(shrink);
            block.iter_mut().for_each(|d| *d *= shrink);
        }
    }
    step[..n_shared].iter_mut().for_each(|d| *d *= smallest);
}

/// The Gauss–Newton matrix of a batch, in blocks (n variables per frame, s shared):
///
/// ```text
/// [ H_0  C_0            B_0 ]      C_t = −diag(c_t), the temporal term's coupling of t and t+1
/// [ C_0  H_1  ...       B_1 ]      B_t = ∂²/∂(frame t)∂(shared), H_s = ∂²/∂(shared)²
/// [      ...  ...       ... ]
/// [ B_0ᵀ B_1ᵀ ...       H_s ]      (the couplings are all 0 whenever s > 0)
/// ```
struct System {
    /// `H_t`, `(T,)` of `(n, n)`.
    diagonal: Vec<faer::Mat<f64>>,
    /// `c_t`, `(T−1,)` of `(n,)`.
    coupling: Vec<Vec<f64>>,
    /// `B_t`, `(T,)` of `(n, s)`.
    cross: Vec<faer::Mat<f64>>,
    /// `H_s`, `(s, s)`.
    shared: faer::Mat<f64>,
}

/// The Gauss–Newton [`System`] at `params`: data terms, rest-pose pull, the keypoint-offset and
/// bone-scale priors and the temporal term.
fn gauss_newton_system(
    model: &BodyModel,
    objective: &Objective<'_>,
    params: &Params,
    columns: &FrameColumns,
    cache: &[NearestTriangles],
) -> Result<System> {
    let t_frames = params.n_frames();
    let inv_t = 1.0 / t_frames as f64;
    let w = objective.weights();
    let (n, s) = (columns.len(), columns.shared.len());
    let full: Vec<faer::Mat<f64>> = (0..t_frames)
        .into_par_iter()
        .map(|t| {
            frame_system(model, objective.cameras(), objective.frame_data(t), w, params, t, inv_t, columns, &cache[t])
                .map(|s| s.hessian)
        })
        .collect::<Result<_>>()?;
    let mut shared = faer::Mat::<f64>::zeros(s, s);
    let mut cross = Vec::with_capacity(t_frames);
    let mut diagonal = Vec::with_capacity(t_frames);
    for h in full {
        if s == 0 {
            diagonal.push(h);
            cross.push(faer::Mat::zeros(n, 0));
            continue;
        }
        shared += h.submatrix(n, n, s, s);
        cross.push(h.submatrix(0, n, n, s).to_owned());
        diagonal.push(h.submatrix(0, 0, n, n).to_owned());
    }
    // The priors λ_δ Σ‖δ‖² and λ_α2 Σ (α − 1)² (not divided by T), exactly quadratic.
    let first_offset = s - 3 * columns.shared.n_offsets;
    for i in first_offset..s {
        shared[(i, i)] += 2.0 * w.keypoint_offsets;
    }
    let first_group = usize::from(columns.shared.scale);
    for i in first_group..first_group + columns.shared.groups.len() {
        shared[(i, i)] += 2.0 * w.bone_scale_prior;
    }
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
            let rot_norm = rotation_change(model, params, t).iter().map(|d| d.norm_squared()).sum::<f64>().sqrt();
            let trans_norm = (params.translations[t + 1] - params.translations[t]).norm();
            let c_rot = scale / rot_norm.max(TEMPORAL_FLOOR);
            let c_trans = scale / trans_norm.max(TEMPORAL_FLOOR);
            let c: Vec<f64> = (0..n).map(|i| if i < n_t { c_trans } else { c_rot }).collect();
            for (i, &ci) in c.iter().enumerate() {
                diagonal[t][(i, i)] += ci;
                diagonal[t + 1][(i, i)] += ci;
            }
            coupling.push(c);
        }
    } else {
        coupling = vec![vec![0.0; n]; t_frames.saturating_sub(1)];
    }
    Ok(System { diagonal, coupling, cross, shared })
}

impl System {
    /// `H v`, v packed as [`Layout`] packs it (the s shared variables, then frame by frame).
    fn apply(&self, v: &[f64]) -> Vec<f64> {
        let s = self.shared.nrows();
        let n = self.diagonal.first().map_or(0, |h| h.nrows());
        let (shared, frames) = v.split_at(s);
        // Column by column (faer stores columns contiguously), each entry summed in column order.
        let times = |h: &faer::Mat<f64>, a: &[f64], out: &mut [f64]| {
            for (j, &aj) in a.iter().enumerate().take(h.ncols()) {
                for (o, &hij) in out.iter_mut().zip(h.col_as_slice(j)) {
                    *o += hij * aj;
                }
            }
        };
        let mut out = vec![0.0; v.len()];
        let (out_shared, out_frames) = out.split_at_mut(s);
        times(&self.shared, shared, out_shared);
        for (t, (h, b)) in self.diagonal.iter().zip(&self.cross).enumerate() {
            let frame = &frames[t * n..(t + 1) * n];
            let o = &mut out_frames[t * n..(t + 1) * n];
            times(h, frame, o);
            times(b, shared, o);
            for (j, os) in out_shared.iter_mut().enumerate() {
                *os += b.col_as_slice(j).iter().zip(frame).map(|(bij, fi)| bij * fi).sum::<f64>();
            }
        }
        for (t, c) in self.coupling.iter().enumerate() {
            for (i, ci) in c.iter().enumerate() {
                out_frames[t * n + i] -= ci * frames[(t + 1) * n + i];
                out_frames[(t + 1) * n + i] -= ci * frames[t * n + i];
            }
        }
        out
    }

    /// `ΔᵀHΔ`.
    fn quadratic_form(&self, step: &[f64]) -> f64 {
        step.iter().zip(self.apply(step)).map(|(a, b)| a * b).sum()
    }

    /// The damping's scaling D: diag(H), floored at 1e-9 of its largest entry; packed.
    fn damping_diagonal(&self) -> Vec<f64> {
        let diagonal = || std::iter::once(&self.shared).chain(&self.diagonal).flat_map(|h| (0..h.nrows()).map(move |i| h[(i, i)]));
        let floor = 1e-9 * diagonal().fold(0.0_f64, f64::max).max(1e-300);
        diagonal().map(|d| d + floor).collect()
    }
}

/// The damped step: `(H + μ D) Δ = −g` (D = diag(H), floored) with the `held` variables fixed
/// at Δ = 0, then, as long as the step carries free variables across their bounds (at most a
/// few rounds), those are moved onto the bound and fixed there and the others solved for again
/// (a projected Newton step whose free part is a Newton step: merely clamping it is often no
/// descent direction where variables interact). `None` when the damped system is not positive
/// definite. `x`, `gradient`, `held`, `bounds` and Δ are packed as [`Layout`] packs them: the
/// s shared variables, then frame by frame.
fn damped_step(
    system: &System,
    x: &[f64],
    gradient: &[f64],
    held: &[bool],
    bounds: &[(f64, f64)],
    damping: f64,
) -> Option<Vec<f64>> {
    let scaling = system.damping_diagonal();
    let mut held = held.to_vec();
    let mut fixed = vec![0.0; x.len()]; // the steps of variables fixed on a bound
    let mut step = Vec::new();
    let mut kept = None; // the factorisation, refactored only where a round holds more
    for _ in 0..BOUND_ROUNDS {
        // rhs = −g − (H + μD) Δ_fixed, the free variables' share once the fixed ones have moved.
        // (H + μD)·0 in the first round, before anything is fixed: no product needed.
        let moved = if fixed.iter().any(|&f| f != 0.0) { system.apply(&fixed) } else { vec![0.0; x.len()] };
        let rhs: Vec<f64> = (0..x.len()).map(|i| -gradient[i] - moved[i] - damping * scaling[i] * fixed[i]).collect();
        let free = solve_damped(system, &rhs, &held, &scaling, damping, &mut kept)?;
        step = free.iter().zip(&fixed).map(|(a, b)| a + b).collect();
        let mut crossed = false;
        for i in 0..x.len() {
            let (lo, hi) = bounds[i];
            let to = x[i] + step[i];
            if !held[i] && (to < lo || to > hi) {
                held[i] = true;
                fixed[i] = to.clamp(lo, hi) - x[i];
                crossed = true;
            }
        }
        if !crossed {
            break;
        }
    }
    Some(step)
}

/// An arrowhead factorisation kept across the bound rounds of one damped step (same H and μ),
/// with the held variables it was made with: a round that holds a few more frame variables
/// refactors only their frames.
struct KeptFactor {
    held: Vec<bool>,
    factor: ArrowheadFactor,
}

/// Solves `(H + μ diag(scaling)) Δ = rhs` with the `held` variables at Δ = 0 (packed as
/// [`damped_step`]'s); `None` when not positive definite. `kept` carries the factorisation from
/// one call to the next within a damped step (start it at `None`).
fn solve_damped(
    system: &System,
    rhs: &[f64],
    held: &[bool],
    scaling: &[f64],
    damping: f64,
    kept: &mut Option<KeptFactor>,
) -> Option<Vec<f64>> {
    let s = system.shared.nrows();
    let n = system.diagonal.first().map_or(0, |h| h.nrows());
    let t_frames = system.diagonal.len();
    // Damps block `h` whose variables start at `first` in the packing; holds the held ones.
    let damp = |h: &faer::Mat<f64>, first: usize| -> faer::Mat<f64> {
        let size = h.nrows();
        let mut d = h.clone();
        for i in 0..size {
            d[(i, i)] += damping * scaling[first + i];
        }
        for i in (0..size).filter(|&i| held[first + i]) {
            for j in 0..size {
                d[(i, j)] = 0.0;
                d[(j, i)] = 0.0;
            }
            d[(i, i)] = 1.0;
        }
        d
    };
    // The right-hand side of the variables from `first` on, 0 where held.
    let held_rhs = |first: usize, size: usize| -> Vec<f64> {
        (first..first + size).map(|i| if held[i] { 0.0 } else { rhs[i] }).collect()
    };
    let rhs_shared = held_rhs(0, s);
    let rhs_frames: Vec<Vec<f64>> = (0..t_frames).map(|t| held_rhs(s + t * n, n)).collect();
    let step: Vec<f64> = if s == 0 {
        let blocks: Vec<faer::Mat<f64>> = system.diagonal.iter().enumerate().map(|(t, h)| damp(h, t * n)).collect();
        let coupling: Vec<Vec<f64>> = system
            .coupling
            .iter()
            .enumerate()
            .map(|(t, c)| c.iter().enumerate().map(|(i, &ci)| if held[t * n + i] || held[(t + 1) * n + i] { 0.0 } else { ci }).collect())
            .collect();
        solve_block_tridiagonal(&blocks, &coupling, &rhs_frames).ok()?.into_iter().flatten().collect()
    } else {
        let shared = damp(&system.shared, 0);
        let blocks = |t: usize| -> arrowhead::Blocks {
            let first = s + t * n;
            let b = &system.cross[t];
            (damp(&system.diagonal[t], first), faer::Mat::from_fn(n, s, |i, j| if held[first + i] || held[j] { 0.0 } else { b[(i, j)] }))
        };
        let frame = |t: usize| s + t * n..s + (t + 1) * n;
        match kept.as_mut().filter(|k| k.held[..s] == held[..s]) {
            // The shared variables held as before: refactor the frames that hold more.
            Some(k) => {
                let changed: Vec<usize> = (0..t_frames).filter(|&t| k.held[frame(t)] != held[frame(t)]).collect();
                if !changed.is_empty() {
                    k.factor.refactor(&changed, blocks, &shared).ok()?;
                }
                k.held = held.to_vec();
            }
            None => *kept = Some(KeptFactor { held: held.to_vec(), factor: ArrowheadFactor::new(t_frames, blocks, &shared).ok()? }),
        }
        let (frames, y) = kept.as_ref()?.factor.solve(&rhs_frames, &rhs_shared);
        y.into_iter().chain(frames.into_iter().flatten()).collect()
    };
    if !step.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(step)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_steps_are_limited_frame_by_frame_and_shared_ones_with_the_most_shortened_frame() {
        // 2 shared, then 3 frames of 2 translations + 3 rotations.
        let (n_shared, n, n_t, radius) = (2, 5, 2, 0.5);
        #[rustfmt::skip]
        let original = vec![
            1.0, -2.0,
            0.3, 0.1, 0.2, -0.4, 0.5,   // frame 0: within the radius, kept
            0.2, 0.4, 2.0, -1.0, 0.5,   // frame 1: largest rotation 2.0, shortened by 4
            5.0, 0.0, 0.1, -1.0, 0.25,  // frame 2: a long translation alone is not limited; rotation 1.0, by 2
        ];
        let mut step = original.clone();
        limit_rotation_steps(&mut step, n_shared, n, n_t, radius);
        let expected_factors = [1.0, 0.25, 0.5];
        for (t, factor) in expected_factors.iter().enumerate() {
            for i in 0..n {
                let k = n_shared + t * n + i;
                assert!((step[k] - factor * original[k]).abs() < 1e-15, "frame {t}, variable {i}: {} vs {}", step[k], original[k]);
            }
            let largest = (n_t..n).map(|i| step[n_shared + t * n + i].abs()).fold(0.0, f64::max);
            assert!(largest <= radius + 1e-15);
        }
        assert_eq!(&step[..n_shared], &[0.25, -0.5]);
        // Nothing to shorten: the step is untouched, bit for bit.
        let mut small: Vec<f64> = original.iter().map(|v| v * 0.1).collect();
        let before = small.clone();
        limit_rotation_steps(&mut small, n_shared, n, n_t, radius);
        assert_eq!(small, before);
    }

    #[test]
    fn system_products_match_the_dense_matrix() {
        let (t_frames, n, s) = (4, 3, 2);
        let mut next = super::uniform_numbers(5);
        let shared = faer::Mat::from_fn(s, s, |_, _| next());
        let shared = &shared + shared.transpose();
        let diagonal: Vec<faer::Mat<f64>> = (0..t_frames)
            .map(|_| {
                let h = faer::Mat::from_fn(n, n, |_, _| next());
                &h + h.transpose()
            })
            .collect();
        let cross: Vec<faer::Mat<f64>> = (0..t_frames).map(|_| faer::Mat::from_fn(n, s, |_, _| next())).collect();
        let coupling: Vec<Vec<f64>> = (0..t_frames - 1).map(|_| (0..n).map(|_| next()).collect()).collect();
        let size = s + t_frames * n;
        // Dense, packed shared first: H[t][t] = H_t, H[t][t+1] = −diag(c_t), H[t][s] = B_t.
        let dense = faer::Mat::from_fn(size, size, |i, j| match (i < s, j < s) {
            (true, true) => shared[(i, j)],
            (false, true) => cross[(i - s) / n][((i - s) % n, j)],
            (true, false) => cross[(j - s) / n][((j - s) % n, i)],
            (false, false) => {
                let (ti, tj, a, b) = ((i - s) / n, (j - s) / n, (i - s) % n, (j - s) % n);
                if ti == tj {
                    diagonal[ti][(a, b)]
                } else if ti.abs_diff(tj) == 1 && a == b {
                    -coupling[ti.min(tj)][a]
                } else {
                    0.0
                }
            }
        });
        let system = System { diagonal, coupling, cross, shared };
        let v: Vec<f64> = (0..size).map(|_| next()).collect();
        let product = system.apply(&v);
        for (i, p) in product.iter().enumerate() {
            let want: f64 = (0..size).map(|j| dense[(i, j)] * v[j]).sum();
            assert!((p - want).abs() < 1e-12, "row {i}: {p} vs {want}");
        }
        let form: f64 = (0..size).map(|i| v[i] * (0..size).map(|j| dense[(i, j)] * v[j]).sum::<f64>()).sum();
        assert!((system.quadratic_form(&v) - form).abs() < 1e-12);
    }
}

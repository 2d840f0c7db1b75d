//! One phase of Adam over a set of variables, with early stopping and nearest-triangle reuse.

use super::layout::{Layout, LearningRates, VariableKind};
use crate::body_model::BodyModel;
use crate::error::{ArmoError, Result};
use crate::objective::point_cloud_term::NearestTriangles;
use crate::objective::{Evaluation, Objective};
use crate::adam::Adam;
use crate::params::Params;
use std::sync::atomic::{AtomicBool, Ordering};

/// How long a phase runs.
#[derive(Clone, Debug, PartialEq)]
pub struct PhaseLimits {
    /// Most Adam iterations.
    pub max_iterations: usize,
    /// Stop when the loss fell by less than this fraction over `window` iterations.
    pub relative_tolerance: f64,
    /// Iterations over which the improvement is measured.
    pub window: usize,
    /// Recompute the exact nearest triangles every this many iterations (1: always).
    pub nearest_refresh_every: usize,
}

/// The loss at one iteration of a phase.
#[derive(Clone, Debug, PartialEq)]
pub struct IterationRecord {
    /// Iteration within the phase.
    pub iteration: usize,
    /// The total loss L.
    pub value: f64,
    /// Means over frames of the unweighted per-frame terms: keypoints, point cloud, rotvec bounds, rest pose.
    pub frame_term_means: [f64; 4],
    /// Unweighted L_time (mean over transitions) and L_α.
    pub temporal: f64,
    /// Unweighted L_α.
    pub bone_scale_bounds: f64,
    /// Euclidean norm of the projected gradient of L over the phase's packed variables at this
    /// iteration (components that push a variable at its bound further out read 0): 0 at a
    /// constrained optimum.
    pub gradient_norm: f64,
    /// The decrease of L that Levenberg–Marquardt's verdict, one kink-aware projected
    /// steepest-descent line search from here, found
    /// ([`crate::fit::levenberg_marquardt::stationarity`]): 0 where no trial lowered L. Set on
    /// an LM phase's last record only; NaN on its others and on Adam's.
    pub descent_left: f64,
    /// The frames (positions in the phase's batch) whose solve had stopped short of an
    /// optimum, before its cap, by this record (a stall; see
    /// [`crate::fit::levenberg_marquardt::stationarity`]): for a batch solved at once, all of
    /// its frames or none, on its last record. Empty for Adam's records.
    pub stalled_frames: Vec<usize>,
}

impl IterationRecord {
    /// The record of iteration `iteration` from its evaluation, with the projected gradient
    /// norm of the packed variables (see [`projected_gradient_norm`]).
    pub fn new(iteration: usize, e: &Evaluation, gradient_norm: f64) -> Self {
        let t = e.frame_terms.len().max(1) as f64;
        let mut means = [0.0; 4];
        for f in &e.frame_terms {
            means[0] += f.keypoints / t;
            means[1] += f.point_cloud / t;
            means[2] += f.rotvec_bounds / t;
            means[3] += f.rest_pose / t;
        }
        let temporal = if e.temporal.is_empty() { 0.0 } else { e.temporal.iter().sum::<f64>() / e.temporal.len() as f64 };
        Self { iteration, value: e.value, frame_term_means: means, temporal, bone_scale_bounds: e.bone_scale_bounds, gradient_norm, descent_left: f64::NAN, stalled_frames: Vec::new() }
    }
}

/// Runs Adam on the variables of `kinds`, starting from `params`; returns the history.
/// `label` names the phase in the error raised if the loss stops being finite; `cache` (from
/// [`Objective::new_cache`]) carries the nearest triangles from one phase to the next; the
/// phase stops with [`ArmoError::Cancelled`] as soon as `cancelled` is set.
#[allow(clippy::too_many_arguments)] // the phase's inputs, each used once; a struct would only rename them
pub fn run_phase(
    model: &BodyModel,
    objective: &Objective<'_>,
    params: &mut Params,
    kinds: &[VariableKind],
    rates: &LearningRates,
    limits: &PhaseLimits,
    label: &str,
    cache: &mut [NearestTriangles],
    cancelled: &AtomicBool,
) -> Result<Vec<IterationRecord>> {
    if kinds.contains(&VariableKind::KeypointOffsets)
        && params.keypoint_offsets.len() != model.n_keypoints()
    {
        params.keypoint_offsets = vec![nalgebra::Vector3::zeros(); model.n_keypoints()];
    }
    let layout = Layout::new(model, params.n_frames(), kinds);
    let mut history = Vec::new();
    if layout.is_empty() || limits.max_iterations == 0 {
        return Ok(history);
    }
    let mut adam = Adam::new(layout.learning_rates(rates));
    // Bounds are held exactly: every step is projected onto the box (projected Adam), so the
    // bound penalties of the objective only ever act on a start outside it.
    let bounds = layout.bounds(model);
    let mut x = layout.pack(params);
    project(&mut x, &bounds);
    layout.unpack(&x, params);
    let refresh_every = limits.nearest_refresh_every.max(1);
    for iteration in 0..limits.max_iterations {
        if cancelled.load(Ordering::Relaxed) {
            return Err(ArmoError::Cancelled(format!("the fit was stopped in {label} at iteration {iteration}")));
        }
        let refresh = iteration % refresh_every == 0;
        let evaluation = objective.evaluate_cached(params, cache, refresh).map_err(|e| match e {
            ArmoError::Value(m) => ArmoError::Diverged(format!(
                "the fit diverged in {label} at iteration {iteration}: {m}; try smaller learning rates"
            )),
            other => other,
        })?;
        let g = layout.pack(&evaluation.gradient);
        history.push(IterationRecord::new(iteration, &evaluation, projected_gradient_norm(&x, &g, &bounds)));
        if refresh && history.len() > limits.window {
            let then = history[history.len() - 1 - limits.window].value;
            if then - evaluation.value <= limits.relative_tolerance * then.abs() {
                break;
            }
        }
        adam.step(&mut x, &g);
        project(&mut x, &bounds);
        layout.unpack(&x, params);
    }
    Ok(history)
}

/// Whether a variable at `value` with gradient `gradient` sits at a bound that a descent step
/// would push it past (so a projected method holds it there).
pub fn held_at_bound(value: f64, gradient: f64, (lo, hi): (f64, f64)) -> bool {
    (value <= lo && gradient > 0.0) || (value >= hi && gradient < 0.0)
}

/// The Euclidean norm of the gradient `g` at `x` with the components [`held_at_bound`] set to 0
/// (the first-order optimality measure of a box).
pub fn projected_gradient_norm(x: &[f64], g: &[f64], bounds: &[(f64, f64)]) -> f64 {
    x.iter()
        .zip(g)
        .zip(bounds)
        .map(|((&v, &d), &b)| if held_at_bound(v, d, b) { 0.0 } else { d * d })
        .sum::<f64>()
        .sqrt()
}

/// Clamps each packed variable into its `(lower, upper)` bounds.
pub fn project(x: &mut [f64], bounds: &[(f64, f64)]) {
    for (v, &(lo, hi)) in x.iter_mut().zip(bounds) {
        *v = v.clamp(lo, hi);
    }
}

//! Fitting shape and pose to a session: the two-stage, two-phase procedure of ArMo.
//!
//! 1. **Initialisation** ([`init`]): keypoints are triangulated per frame and the model's rest
//!    keypoints aligned to them (a similarity), giving per-frame root rotation and translation
//!    and a first overall scale (the median over frames).
//! 2. **Shape** on a random, non-contiguous subset of frames with λ_time = 0: phase 1 moves σ, γ
//!    and the root rotations; phase 2 everything but σ (bone scales, all rotations, γ). The two
//!    phases repeat `shape_rounds` times, so that σ is re-estimated once the pose is no longer
//!    the rest pose (one round is the paper's procedure). Optional extra rounds first, at wider
//!    Geman–McClure scales (`shape_robust_scales_px`), make the robust loss graduated. With
//!    `place_keypoints`, phase 2 also estimates each keypoint's offset from its definition.
//! 3. **Pose**, shape fixed, batch by batch of contiguous frames: phase 1 moves γ and the root
//!    rotations, phase 2 γ and all rotations. Batches are independent given the shape (a pure
//!    function of model, shape, cameras, the batch's observations and the options), so they run
//!    in parallel. Each batch is warm-started (root from the initialisation, other joints from
//!    the mean pose of the shape stage) and extended by `batch_overlap` frames on each side;
//!    neighbouring batches are joined by a linear cross-fade over their common frames, so no
//!    seam shows at the boundary.
//!
//! Every random choice comes from `seed`; with rayon's deterministic collection order the result
//! is identical for any number of threads.
//!
//! [`fit`] runs the steps in one call. They are public on their own too — [`fit_shape`],
//! [`fit_pose_batch`] (with [`pose_warm_start`]), [`batches()`] and [`join_frames`] — so that a
//! caller can commit each batch as it finishes (the results store), resume, or ship batches to
//! other machines, and get the same numbers as [`fit`].

pub mod batches;
pub mod init;
pub mod initial;
pub mod layout;
pub mod levenberg_marquardt;
pub mod phase;
pub mod pose_stage;
pub mod segment_lengths;
pub mod shape_stage;

pub use batches::{batches, join_frames};
pub use initial::{frame_roots, initial_params, initial_roots, initialise, InitialRoots, MAX_INITIAL_SCALE, MIN_INITIAL_SCALE};
pub use pose_stage::{fit_pose_batch, pose_warm_start};
pub use shape_stage::{fit_shape, fit_shape_from, shape_frame_subset, ShapeStage};

use crate::body_model::BodyModel;
use crate::camera::Camera;
use crate::error::{ArmoError, Result};
use crate::objective::{FrameData, FrameTerms, Objective, ObjectiveWeights};
use crate::params::Params;
use crate::triangulation::TriangulationOptions;
use layout::LearningRates;
use nalgebra::Vector3;
use batches::join_batches;
use phase::{IterationRecord, PhaseLimits};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};

/// The optimiser of the shape and pose stages.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Solver {
    /// Adam with early stopping, the paper's method ([`phase`]).
    Adam,
    /// Levenberg–Marquardt on the Gauss–Newton normal equations (block tridiagonal over a
    /// pose batch's frames, an arrowhead over the shape stage's), bounds held by projection
    /// ([`levenberg_marquardt`]).
    LevenbergMarquardt,
}

/// Every setting of [`fit`].
#[derive(Clone, Debug, PartialEq)]
pub struct FitOptions {
    /// The optimiser of the pose stage.
    pub solver: Solver,
    /// The optimiser of the shape stage. Levenberg–Marquardt goes to the optimum of the shape
    /// objective, which bone scales that the data hardly determine then leave at their bounds
    /// (measured on the synthetic session, `bench/RESULTS.md`); Adam's small steps from the rest
    /// shape, stopped early, keep them near it. Adam by default.
    pub shape_solver: Solver,
    /// The weights λ and the Geman–McClure scale (λ_time is ignored in the shape stage).
    pub weights: ObjectiveWeights,
    /// Adam learning rates per kind of variable.
    pub learning_rates: LearningRates,
    /// Limits of the shape stage's phases 1 and 2.
    pub shape_phases: [PhaseLimits; 2],
    /// Limits of the pose stage's phases 1 and 2 (per batch).
    pub pose_phases: [PhaseLimits; 2],
    /// Frames in the random subset of the shape stage.
    pub shape_frames: usize,
    /// Whether the shape stage places the keypoints from the data: estimates an offset δ_k
    /// of every keypoint from its definition (carried by its bone), jointly with the bone
    /// scales in phase 2, under the prior λ_δ‖δ‖². The pose stage then fits the model with
    /// the offsets folded in ([`BodyModel::with_keypoint_offsets`]).
    pub place_keypoints: bool,
    /// Whether the shape stage starts from σ and bone scales fitted to the triangulated
    /// lengths of the rigid segments in its frames ([`segment_lengths`]) instead of the rest
    /// shape at the initialisation's σ.
    pub shape_from_segment_lengths: bool,
    /// Times the shape stage runs its two phases (σ is re-estimated with the pose of the
    /// previous round in place of the rest pose); 1 is the paper's procedure.
    pub shape_rounds: usize,
    /// Geman–McClure scales (pixels) of extra shape rounds run first, in this order (widest
    /// first): a graduated robust loss, so that keypoints systematically off the model at the
    /// start shape it instead of being discarded as outliers. Empty: none (the paper's).
    pub shape_robust_scales_px: Vec<f64>,
    /// Contiguous frames per pose batch.
    pub batch_size: usize,
    /// Frames added on each side of a batch and cross-faded with the neighbour.
    pub batch_overlap: usize,
    /// Triangulation used by the initialisation.
    pub triangulation: TriangulationOptions,
    /// Most cloud points used per frame (a deterministic, evenly strided subset); 0 keeps all.
    pub max_points_per_frame: usize,
    /// Seed of every random choice.
    pub seed: u64,
}

impl Default for FitOptions {
    fn default() -> Self {
        let phase = |max_iterations| PhaseLimits { max_iterations, relative_tolerance: 1e-3, window: 20, nearest_refresh_every: 20 };
        Self {
            solver: Solver::Adam,
            shape_solver: Solver::Adam,
            weights: ObjectiveWeights::default(),
            learning_rates: LearningRates::default(),
            shape_phases: [phase(150), phase(300)],
            pose_phases: [phase(30), phase(200)],
            shape_frames: 50,
            place_keypoints: false,
            shape_from_segment_lengths: false,
            shape_rounds: 1,
            shape_robust_scales_px: Vec::new(),
            batch_size: 300,
            batch_overlap: 10,
            triangulation: TriangulationOptions::default(),
            max_points_per_frame: 400,
            seed: 0,
        }
    }
}

impl FitOptions {
    /// Checks the options.
    pub fn validate(&self) -> Result<()> {
        self.weights.validate()?;
        self.triangulation.validate()?;
        if self.batch_size == 0 {
            return Err(ArmoError::Value("batch_size must be at least 1".into()));
        }
        if let Some(bad) = self.shape_robust_scales_px.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return Err(ArmoError::Value(format!("shape_robust_scales_px holds {bad}; each scale must be finite and > 0")));
        }
        if self.shape_frames == 0 {
            return Err(ArmoError::Value("shape_frames must be at least 1".into()));
        }
        for (stage, phases) in [("shape", &self.shape_phases), ("pose", &self.pose_phases)] {
            for (p, phase) in phases.iter().enumerate() {
                if !(phase.relative_tolerance.is_finite() && phase.relative_tolerance >= 0.0) {
                    return Err(ArmoError::Value(format!(
                        "relative_tolerance of {stage} phase {} is {}; it must be finite and >= 0",
                        p + 1,
                        phase.relative_tolerance
                    )));
                }
                if phase.window == 0 || phase.nearest_refresh_every == 0 {
                    return Err(ArmoError::Value(format!(
                        "early_stop_window and nearest_refresh_every of {stage} phase {} must be at least 1, got {} and {}",
                        p + 1,
                        phase.window,
                        phase.nearest_refresh_every
                    )));
                }
            }
        }
        let lr = &self.learning_rates;
        for (name, v) in [
            ("scale", lr.scale),
            ("bone_scales", lr.bone_scales),
            ("translations_m", lr.translations_m),
            ("root_rotation_rad", lr.root_rotation_rad),
            ("joint_rotations_rad", lr.joint_rotations_rad),
            ("keypoint_offsets_m", lr.keypoint_offsets_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ArmoError::Value(format!("learning rate {name} is {v}; it must be finite and >= 0")));
            }
        }
        Ok(())
    }
}

/// Which part of the fit a history entry belongs to.
#[derive(Clone, Debug, PartialEq)]
pub struct StageHistory {
    /// `"shape"` or `"pose"`.
    pub stage: &'static str,
    /// Batch index (the round for the shape stage).
    pub batch: usize,
    /// Phase 1 or 2.
    pub phase: usize,
    /// The loss per iteration.
    pub iterations: Vec<IterationRecord>,
}

/// The outcome of [`fit`].
#[derive(Clone, Debug)]
pub struct FitResult {
    /// Fitted parameters of every frame (shape shared).
    pub params: Params,
    /// Frames of the shape stage's subset, sorted.
    pub shape_frames: Vec<usize>,
    /// Loss histories of every phase of every stage and batch.
    pub history: Vec<StageHistory>,
    /// Unweighted per-frame terms at the result, exact, `(T,)`.
    pub frame_terms: Vec<FrameTerms>,
    /// Unweighted temporal term per transition at the result, `(T−1,)`.
    pub temporal: Vec<f64>,
    /// Initial parameters from the data (before any optimisation).
    pub initial: Params,
    /// `(K,)` offsets of the keypoints placed by the shape stage (empty unless
    /// `place_keypoints`); the pose stage, `params` and `frame_terms` are of the model with
    /// them folded in, `model.with_keypoint_offsets(&keypoint_offsets)`.
    pub keypoint_offsets: Vec<Vector3<f64>>,
    /// Wall-clock seconds of the initialisation, the shape stage, the pose stage and the final
    /// exact per-frame terms.
    pub stage_seconds: [f64; 4],
}

/// Progress events, for a progress bar. The callback returns whether the fit should go on:
/// `false` cancels it ([`ArmoError::Cancelled`]) at the next iteration of every running phase.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Progress {
    /// The shape stage finished.
    ShapeDone,
    /// A pose batch of this many frames finished.
    BatchDone {
        /// Frames the batch owns (its core, without the overlap).
        frames: usize,
    },
}

/// The observations of a session.
#[derive(Clone, Copy, Debug)]
pub struct Session<'a> {
    /// `(T, C, K, 3)` flat: x px, y px, confidence.
    pub keypoints_px: &'a [f64],
    /// `(T,)` clouds, metres, world frame (empty where none).
    pub points: &'a [Vec<Vector3<f64>>],
}

impl<'a> Session<'a> {
    fn frame<'b>(&self, t: usize, per_frame: usize, points: &'b [Vec<Vector3<f64>>]) -> FrameData<'b>
    where
        'a: 'b,
    {
        FrameData { keypoints_px: &self.keypoints_px[t * per_frame..(t + 1) * per_frame], points: &points[t] }
    }
}

/// At most `max` points of a cloud, evenly strided (deterministic); `max = 0` keeps all.
pub fn subsample_cloud(points: &[Vector3<f64>], max: usize) -> Vec<Vector3<f64>> {
    if max == 0 || points.len() <= max {
        return points.to_vec();
    }
    (0..max).map(|i| points[i * points.len() / max]).collect()
}

/// Fits shape and pose to a session. See the module docs for the procedure.
///
/// # Shapes
/// - `cameras`: `(C,)`; `session.keypoints_px`: `(T, C, K, 3)`; `session.points`: `(T,)` clouds
pub fn fit(
    model: &BodyModel,
    cameras: &[Camera],
    session: &Session<'_>,
    options: &FitOptions,
    progress: &(dyn Fn(Progress) -> bool + Sync),
) -> Result<FitResult> {
    fit_cancellable(model, cameras, session, options, progress, &AtomicBool::new(false))
}

/// [`fit`] that also stops ([`ArmoError::Cancelled`]) at the next iteration of every running
/// phase once `cancelled` is set, e.g. by another thread that watches for Ctrl-C.
pub fn fit_cancellable(
    model: &BodyModel,
    cameras: &[Camera],
    session: &Session<'_>,
    options: &FitOptions,
    progress: &(dyn Fn(Progress) -> bool + Sync),
    cancelled: &AtomicBool,
) -> Result<FitResult> {
    let report = |event: Progress| {
        if !progress(event) {
            cancelled.store(true, Ordering::Relaxed);
        }
    };
    options.validate()?;
    let t_frames = session.points.len();
    let per_frame = cameras.len() * model.n_keypoints() * 3;
    if t_frames == 0 {
        return Err(ArmoError::Shape("the session has no frames".into()));
    }
    if session.keypoints_px.len() != t_frames * per_frame {
        return Err(ArmoError::Shape(format!(
            "keypoints have {} values; expected (T={t_frames}, C={}, K={}, 3) to match the {t_frames} point clouds",
            session.keypoints_px.len(),
            cameras.len(),
            model.n_keypoints()
        )));
    }
    let shape_frames = shape_frame_subset(t_frames, options.shape_frames, options.seed);
    let shape_clouds: Vec<Vec<Vector3<f64>>> = shape_frames.iter().map(|&t| session.points[t].clone()).collect();
    let stage = fit_shape(model, cameras, session.keypoints_px, t_frames, &shape_clouds, options, cancelled)?;
    report(Progress::ShapeDone);
    let clock = std::time::Instant::now();
    let placed;
    let model = if stage.shape.keypoint_offsets.is_empty() {
        model
    } else {
        placed = model.with_keypoint_offsets(&stage.shape.keypoint_offsets)?;
        &placed
    };

    // Pose stage, batches in parallel.
    let batch_ranges = batches(t_frames, options.batch_size, options.batch_overlap);
    let results: Vec<Result<(Params, Vec<StageHistory>)>> = batch_ranges
        .par_iter()
        .enumerate()
        .map(|(b, &(core_start, core_end, start, end))| {
            let warm_start = pose_warm_start(
                &stage.shape.bone_scales,
                stage.shape.scale,
                &stage.mean_pose,
                &stage.initial.root_rotvecs[start..end],
                &stage.initial.translations[start..end],
            );
            let fitted = fit_pose_batch(
                model,
                cameras,
                &session.keypoints_px[start * per_frame..end * per_frame],
                &session.points[start..end],
                warm_start,
                options,
                b,
                start,
                cancelled,
            )?;
            report(Progress::BatchDone { frames: core_end - core_start });
            Ok(fitted)
        })
        .collect();
    let mut history = stage.history;
    let mut fitted = Vec::with_capacity(results.len());
    for r in results {
        let (params, h) = r?;
        history.extend(h);
        fitted.push(params);
    }
    let params = join_batches(&batch_ranges, &fitted, &stage.shape)?;
    let pose_seconds = clock.elapsed().as_secs_f64();

    let clock = std::time::Instant::now();
    let (frame_terms, temporal) = exact_frame_terms(model, cameras, session, &params, options)?;
    Ok(FitResult {
        params,
        shape_frames: stage.shape_frames,
        history,
        frame_terms,
        temporal,
        initial: stage.initial.params_of(model.n_joints(), 0..t_frames),
        keypoint_offsets: stage.shape.keypoint_offsets,
        stage_seconds: [
            stage.seconds[0],
            stage.seconds[1],
            pose_seconds,
            clock.elapsed().as_secs_f64(),
        ],
    })
}

/// Frames whose exact terms are evaluated together at the end of a fit: memory then depends
/// on this, not on the session's length (each frame's posed mesh and search tree live only
/// while its chunk is evaluated).
const FINAL_TERMS_CHUNK_FRAMES: usize = 64;

/// The unweighted per-frame terms and per-transition temporal terms at `params`, exact (every
/// cloud point, exact nearest triangles), evaluated chunk by chunk. Each chunk takes one frame
/// more than it owns, for the transition into the next chunk; every value is a function of its
/// own frame (or two frames), so the result equals one evaluation over all frames.
fn exact_frame_terms(
    model: &BodyModel,
    cameras: &[Camera],
    session: &Session<'_>,
    params: &Params,
    options: &FitOptions,
) -> Result<(Vec<FrameTerms>, Vec<f64>)> {
    let t_frames = params.n_frames();
    let per_frame = cameras.len() * model.n_keypoints() * 3;
    let mut frame_terms = Vec::with_capacity(t_frames);
    let mut temporal = Vec::with_capacity(t_frames.saturating_sub(1));
    for start in (0..t_frames).step_by(FINAL_TERMS_CHUNK_FRAMES) {
        let owned_end = (start + FINAL_TERMS_CHUNK_FRAMES).min(t_frames);
        let end = (owned_end + 1).min(t_frames);
        let frames: Vec<FrameData<'_>> = (start..end).map(|t| session.frame(t, per_frame, session.points)).collect();
        let chunk = Params {
            bone_scales: params.bone_scales.clone(),
            rotvecs: params.rotvecs[start..end].to_vec(),
            translations: params.translations[start..end].to_vec(),
            scale: params.scale,
            keypoint_offsets: Vec::new(),
        };
        let evaluation = Objective::new(model, cameras, frames, options.weights.clone())?.evaluate(&chunk)?;
        frame_terms.extend(evaluation.frame_terms.into_iter().take(owned_end - start));
        temporal.extend(evaluation.temporal);
    }
    Ok((frame_terms, temporal))
}

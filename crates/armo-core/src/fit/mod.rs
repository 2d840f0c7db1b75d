//! Fitting shape and pose to a session: the two-stage, two-phase procedure of ArMo.
//!
//! 1. **Initialisation** ([`init`]): keypoints are triangulated per frame and the model's rest
//!    keypoints aligned to them (a similarity), giving per-frame root rotation and translation
//!    and a first overall scale (the median over frames).
//! 2. **Shape** on a random, non-contiguous subset of frames with λ_time = 0: phase 1 moves σ, γ
//!    and the root rotations; phase 2 everything but σ (bone scales, all rotations, γ). The two
//!    phases repeat `shape_rounds` times, so that σ is re-estimated once the pose is no longer
//!    the rest pose (one round is the paper's procedure).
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

mod batches;
pub mod init;
pub mod layout;
pub mod phase;

use crate::body_model::BodyModel;
use crate::camera::Camera;
use crate::error::{ArmoError, Result};
use crate::objective::{FrameData, FrameTerms, Objective, ObjectiveWeights};
use crate::params::Params;
use crate::triangulation::{triangulate_frames, TriangulationOptions};
use layout::{LearningRates, VariableKind};
use nalgebra::Vector3;
use batches::{batches, join_batches};
use phase::{run_phase, IterationRecord, PhaseLimits};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};

/// Every setting of [`fit`].
#[derive(Clone, Debug, PartialEq)]
pub struct FitOptions {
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
    /// Times the shape stage runs its two phases (σ is re-estimated with the pose of the
    /// previous round in place of the rest pose); 1 is the paper's procedure.
    pub shape_rounds: usize,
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
            weights: ObjectiveWeights::default(),
            learning_rates: LearningRates::default(),
            shape_phases: [phase(150), phase(300)],
            pose_phases: [phase(30), phase(200)],
            shape_frames: 50,
            shape_rounds: 1,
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
        if self.shape_frames == 0 {
            return Err(ArmoError::Value("shape_frames must be at least 1".into()));
        }
        let lr = &self.learning_rates;
        for (name, v) in [
            ("scale", lr.scale),
            ("bone_scales", lr.bone_scales),
            ("translations_m", lr.translations_m),
            ("root_rotation_rad", lr.root_rotation_rad),
            ("joint_rotations_rad", lr.joint_rotations_rad),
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
    /// Wall-clock seconds of the initialisation, the shape stage and the pose stage.
    pub stage_seconds: [f64; 3],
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

/// Initial parameters from triangulated keypoints (see [`init`]): root per frame, σ the median.
pub fn initial_params(model: &BodyModel, cameras: &[Camera], session: &Session<'_>, options: &FitOptions) -> Result<Params> {
    let t_frames = session.points.len();
    let k = model.n_keypoints();
    let tri = triangulate_frames(cameras, session.keypoints_px, t_frames, k, &options.triangulation)?;
    let rest = crate::pose::pose(model, &Params::rest(model.n_joints(), 1), crate::pose::PoseRequest::KEYPOINTS)?;
    let source: Vec<Vector3<f64>> = rest.keypoints.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect();
    let per_frame: Vec<Option<init::RootParams>> = (0..t_frames)
        .into_par_iter()
        .map(|t| {
            let target: Vec<Vector3<f64>> = (0..k)
                .map(|i| {
                    let p = &tri.points[(t * k + i) * 3..(t * k + i) * 3 + 3];
                    Vector3::new(p[0], p[1], p[2])
                })
                .collect();
            let weights: Vec<f64> = target.iter().map(|p| if p.iter().all(|x| x.is_finite()) { 1.0 } else { 0.0 }).collect();
            let target: Vec<Vector3<f64>> = target.iter().map(|p| if p.iter().all(|x| x.is_finite()) { *p } else { Vector3::zeros() }).collect();
            init::align_trimmed(&source, &target, &weights).map(|s| init::root_params_from_similarity(model, &s))
        })
        .collect();
    let valid: Vec<usize> = (0..t_frames).filter(|&t| per_frame[t].is_some()).collect();
    if valid.is_empty() {
        return Err(ArmoError::Value(
            "no frame has 3 or more keypoints seen by 2 or more cameras; the fit cannot be initialised \
             (check that the keypoint names match the model and that the cameras are calibrated)"
                .into(),
        ));
    }
    let mut scales: Vec<f64> = valid.iter().filter_map(|&t| per_frame[t].map(|p| p.1)).collect();
    scales.sort_by(f64::total_cmp);
    let mut params = Params::rest(model.n_joints(), t_frames);
    params.scale = scales[scales.len() / 2];
    for t in 0..t_frames {
        // Frames that could not be aligned take the nearest aligned frame's root.
        let source_frame = match valid.binary_search(&t) {
            Ok(_) => t,
            Err(i) => {
                let after = valid.get(i).copied();
                let before = i.checked_sub(1).map(|i| valid[i]);
                match (before, after) {
                    (Some(b), Some(a)) => if t - b <= a - t { b } else { a },
                    (Some(b), None) => b,
                    (None, Some(a)) => a,
                    (None, None) => t,
                }
            }
        };
        if let Some((theta, _, gamma)) = per_frame[source_frame] {
            params.rotvecs[t][0] = theta;
            params.translations[t] = gamma;
        }
    }
    Ok(params)
}

/// Picks `count` distinct frames of `0..n` at random (seeded), sorted.
fn random_subset(n: usize, count: usize, seed: u64) -> Vec<usize> {
    // SplitMix64: small, seedable, and the same everywhere.
    let mut state = seed ^ 0x9E37_79B9_7F4A_7C15;
    let mut next = move || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let mut frames: Vec<usize> = (0..n).collect();
    let count = count.min(n);
    for i in 0..count {
        let j = i + (next() % (n - i) as u64) as usize;
        frames.swap(i, j);
    }
    let mut subset = frames[..count].to_vec();
    subset.sort_unstable();
    subset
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
    let cancelled = AtomicBool::new(false);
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
    let clock = std::time::Instant::now();
    let initial = initial_params(model, cameras, session, options)?;
    let init_seconds = clock.elapsed().as_secs_f64();
    let clouds: Vec<Vec<Vector3<f64>>> =
        session.points.par_iter().map(|p| subsample_cloud(p, options.max_points_per_frame)).collect();
    let mut history = Vec::new();

    // Shape stage.
    let shape_frames = random_subset(t_frames, options.shape_frames, options.seed);
    let shape_weights = ObjectiveWeights { temporal: 0.0, ..options.weights.clone() };
    let frames: Vec<FrameData<'_>> = shape_frames.iter().map(|&t| session.frame(t, per_frame, &clouds)).collect();
    let objective = Objective::new(model, cameras, frames, shape_weights)?.skipping_zero_weight_terms();
    let mut shape = Params {
        bone_scales: initial.bone_scales.clone(),
        rotvecs: shape_frames.iter().map(|&t| initial.rotvecs[t].clone()).collect(),
        translations: shape_frames.iter().map(|&t| initial.translations[t]).collect(),
        scale: initial.scale,
    };
    use VariableKind::*;
    let phase_kinds: [&[VariableKind]; 2] = [&[Scale, Translations, RootRotation], &[BoneScales, Translations, RootRotation, JointRotations]];
    let mut cache = objective.new_cache();
    for round in 0..options.shape_rounds.max(1) {
        for (phase, kinds) in phase_kinds.iter().enumerate() {
            let label = format!("the shape stage, round {}, phase {}", round + 1, phase + 1);
            let iterations =
                run_phase(model, &objective, &mut shape, kinds, &options.learning_rates, &options.shape_phases[phase], &label, &mut cache, &cancelled)?;
            history.push(StageHistory { stage: "shape", batch: round, phase: phase + 1, iterations });
        }
    }
    report(Progress::ShapeDone);
    let shape_seconds = clock.elapsed().as_secs_f64() - init_seconds;
    // The warm start of every non-root joint: the mean pose of the shape stage.
    let mut mean_pose = vec![Vector3::zeros(); model.n_joints()];
    for frame in &shape.rotvecs {
        for (m, r) in mean_pose.iter_mut().zip(frame) {
            *m += r / shape.rotvecs.len() as f64;
        }
    }

    // Pose stage, batches in parallel.
    let batch_ranges = batches(t_frames, options.batch_size, options.batch_overlap);
    let pose_kinds: [&[VariableKind]; 2] = [&[Translations, RootRotation], &[Translations, RootRotation, JointRotations]];
    let results: Vec<Result<(Params, Vec<StageHistory>)>> = batch_ranges
        .par_iter()
        .enumerate()
        .map(|(b, &(core_start, core_end, start, end))| {
            let frames: Vec<FrameData<'_>> = (start..end).map(|t| session.frame(t, per_frame, &clouds)).collect();
            let objective = Objective::new(model, cameras, frames, options.weights.clone())?.skipping_zero_weight_terms();
            let mut params = Params {
                bone_scales: shape.bone_scales.clone(),
                rotvecs: (start..end)
                    .map(|t| {
                        let mut r = mean_pose.clone();
                        r[0] = initial.rotvecs[t][0];
                        r
                    })
                    .collect(),
                translations: (start..end).map(|t| initial.translations[t]).collect(),
                scale: shape.scale,
            };
            let mut batch_history = Vec::new();
            let mut cache = objective.new_cache();
            for (phase, kinds) in pose_kinds.iter().enumerate() {
                let label = format!("pose batch {b} (frames {start}..{end}), phase {}", phase + 1);
                let iterations =
                    run_phase(model, &objective, &mut params, kinds, &options.learning_rates, &options.pose_phases[phase], &label, &mut cache, &cancelled)?;
                batch_history.push(StageHistory { stage: "pose", batch: b, phase: phase + 1, iterations });
            }
            report(Progress::BatchDone { frames: core_end - core_start });
            Ok((params, batch_history))
        })
        .collect();
    let mut fitted = Vec::with_capacity(results.len());
    for r in results {
        let (params, h) = r?;
        history.extend(h);
        fitted.push(params);
    }
    let params = join_batches(&batch_ranges, &fitted, &shape);
    let pose_seconds = clock.elapsed().as_secs_f64() - init_seconds - shape_seconds;

    // Exact per-frame terms at the result.
    let frames: Vec<FrameData<'_>> = (0..t_frames).map(|t| session.frame(t, per_frame, session.points)).collect();
    let final_objective = Objective::new(model, cameras, frames, options.weights.clone())?;
    let evaluation = final_objective.evaluate(&params)?;
    Ok(FitResult {
        params,
        shape_frames,
        history,
        frame_terms: evaluation.frame_terms,
        temporal: evaluation.temporal,
        initial,
        stage_seconds: [init_seconds, shape_seconds, pose_seconds],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_subset_is_seeded_sorted_and_distinct() {
        let a = random_subset(600, 50, 3);
        assert_eq!(a, random_subset(600, 50, 3));
        assert_ne!(a, random_subset(600, 50, 4));
        assert!(a.windows(2).all(|w| w[0] < w[1]) && a.len() == 50);
        assert_eq!(random_subset(5, 50, 1), vec![0, 1, 2, 3, 4]);
    }
}

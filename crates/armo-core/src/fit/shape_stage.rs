//! Step 2 of the fit: shape (σ, α) on a random, non-contiguous subset of frames, λ_time = 0.
//!
//! Its outcome, [`ShapeStage`], is everything the pose batches need besides their own
//! observations: the shape, the initialisation's roots and the mean pose that warm-starts them.

use super::layout::VariableKind;
use super::levenberg_marquardt::run_lm_phase;
use super::phase::run_phase;
use super::{initialise, subsample_cloud, FitOptions, InitialRoots, Solver, StageHistory};
use crate::body_model::BodyModel;
use crate::camera::Camera;
use crate::error::{ArmoError, Result};
use crate::objective::{FrameData, Objective, ObjectiveWeights};
use crate::params::Params;
use nalgebra::Vector3;
use std::sync::atomic::AtomicBool;

/// The outcome of the initialisation and the shape stage.
#[derive(Clone, Debug)]
pub struct ShapeStage {
    /// The initialisation: root rotation and translation per frame, σ the median over frames.
    pub initial: InitialRoots,
    /// Frames of the shape stage's subset, sorted (from [`shape_frame_subset`]).
    pub shape_frames: Vec<usize>,
    /// Fitted parameters of the shape frames: α and σ are the session's shape, and
    /// `keypoint_offsets` the placed keypoints' offsets (empty unless `place_keypoints`).
    pub shape: Params,
    /// `(J,)` mean rotation vectors of the shape frames: the warm start of every non-root joint.
    pub mean_pose: Vec<Vector3<f64>>,
    /// Loss histories of the shape stage's phases.
    pub history: Vec<StageHistory>,
    /// Wall-clock seconds of the initialisation and of the shape stage.
    pub seconds: [f64; 2],
}

/// Picks `count` distinct frames of `0..n_frames` at random (seeded SplitMix64), sorted: the
/// frames of the shape stage.
pub fn shape_frame_subset(n_frames: usize, count: usize, seed: u64) -> Vec<usize> {
    // SplitMix64: small, seedable, and the same everywhere.
    let mut state = seed ^ 0x9E37_79B9_7F4A_7C15;
    let mut next = move || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let mut frames: Vec<usize> = (0..n_frames).collect();
    let count = count.min(n_frames);
    for i in 0..count {
        let j = i + (next() % (n_frames - i) as u64) as usize;
        frames.swap(i, j);
    }
    let mut subset = frames[..count].to_vec();
    subset.sort_unstable();
    subset
}

/// Initialises from the data ([`initialise`]) and fits the shape ([`fit_shape_from`]).
///
/// # Shapes
/// - `keypoints_px`: `(T, C, K, 3)` flat, every frame of the session (the initialisation uses all)
/// - `shape_clouds`: the clouds of the frames `shape_frame_subset(T, options.shape_frames,
///   options.seed)`, in that order, metres, world frame (only these clouds are needed)
pub fn fit_shape(
    model: &BodyModel,
    cameras: &[Camera],
    keypoints_px: &[f64],
    n_frames: usize,
    shape_clouds: &[Vec<Vector3<f64>>],
    options: &FitOptions,
    cancelled: &AtomicBool,
) -> Result<ShapeStage> {
    options.validate()?;
    let per_frame = cameras.len() * model.n_keypoints() * 3;
    if n_frames == 0 {
        return Err(ArmoError::Shape("the session has no frames".into()));
    }
    if keypoints_px.len() != n_frames * per_frame {
        return Err(ArmoError::Shape(format!(
            "keypoints have {} values; expected (T={n_frames}, C={}, K={}, 3)",
            keypoints_px.len(),
            cameras.len(),
            model.n_keypoints()
        )));
    }
    let clock = std::time::Instant::now();
    let initial = initialise(model, cameras, keypoints_px, n_frames, options)?;
    let init_seconds = clock.elapsed().as_secs_f64();
    let shape_frames = shape_frame_subset(n_frames, options.shape_frames, options.seed);
    let shape_keypoints: Vec<f64> =
        shape_frames.iter().flat_map(|&t| keypoints_px[t * per_frame..(t + 1) * per_frame].iter().copied()).collect();
    let mut stage = fit_shape_from(model, cameras, initial, &shape_keypoints, shape_clouds, options, cancelled)?;
    stage.seconds[0] = init_seconds;
    Ok(stage)
}

/// Fits the shape from an initialisation made elsewhere (e.g. chunk by chunk with
/// [`frame_roots`](super::frame_roots)), given the observations of the shape frames only.
/// `seconds[0]` of the outcome (the initialisation's) is 0: the caller timed it.
///
/// # Shapes
/// - `initial`: `T` frames; `shape_keypoints_px`: `(S, C, K, 3)` flat and `shape_clouds`
///   `(S,)`, of the frames `shape_frame_subset(T, options.shape_frames, options.seed)` in order
pub fn fit_shape_from(
    model: &BodyModel,
    cameras: &[Camera],
    initial: InitialRoots,
    shape_keypoints_px: &[f64],
    shape_clouds: &[Vec<Vector3<f64>>],
    options: &FitOptions,
    cancelled: &AtomicBool,
) -> Result<ShapeStage> {
    options.validate()?;
    let per_frame = cameras.len() * model.n_keypoints() * 3;
    if initial.n_frames() == 0 || initial.translations.len() != initial.n_frames() {
        return Err(ArmoError::Shape(format!(
            "the initialisation holds {} root rotations and {} translations; it needs one of each per frame (at least one)",
            initial.n_frames(),
            initial.translations.len()
        )));
    }
    let shape_frames = shape_frame_subset(initial.n_frames(), options.shape_frames, options.seed);
    if shape_keypoints_px.len() != shape_frames.len() * per_frame {
        return Err(ArmoError::Shape(format!(
            "shape keypoints have {} values; expected (S={}, C={}, K={}, 3) for the frames of the shape stage",
            shape_keypoints_px.len(),
            shape_frames.len(),
            cameras.len(),
            model.n_keypoints()
        )));
    }
    if shape_clouds.len() != shape_frames.len() {
        return Err(ArmoError::Shape(format!(
            "{} clouds given for the {} frames of the shape stage",
            shape_clouds.len(),
            shape_frames.len()
        )));
    }
    let clock = std::time::Instant::now();
    let clouds: Vec<Vec<Vector3<f64>>> = shape_clouds.iter().map(|p| subsample_cloud(p, options.max_points_per_frame)).collect();
    let final_scale = options.weights.geman_mcclure_scale_px;
    // The rounds' Geman–McClure scales: the graduated ones first, then the final scale.
    let round_scales: Vec<f64> =
        options.shape_robust_scales_px.iter().copied().chain(std::iter::repeat_n(final_scale, options.shape_rounds.max(1))).collect();
    let frames = || -> Vec<FrameData<'_>> {
        clouds
            .iter()
            .enumerate()
            .map(|(i, points)| FrameData { keypoints_px: &shape_keypoints_px[i * per_frame..(i + 1) * per_frame], points })
            .collect()
    };
    let objective_at = |scale_px: f64| -> Result<Objective<'_>> {
        let weights = ObjectiveWeights { temporal: 0.0, geman_mcclure_scale_px: scale_px, ..options.weights.clone() };
        Ok(Objective::new(model, cameras, frames(), weights)?.skipping_zero_weight_terms())
    };
    let mut shape = initial.params_of(model.n_joints(), shape_frames.iter().copied());
    if options.shape_from_segment_lengths {
        let found = super::segment_lengths::shape_from_segment_lengths(
            model,
            cameras,
            shape_keypoints_px,
            shape_frames.len(),
            &options.triangulation,
            initial.scale,
        )?;
        if let Some((scale, bone_scales)) = found {
            shape.scale = scale;
            shape.bone_scales = bone_scales;
        }
    }
    use VariableKind::*;
    let phase_2: &[VariableKind] = if options.place_keypoints {
        &[
            BoneScales,
            Translations,
            RootRotation,
            JointRotations,
            KeypointOffsets,
        ]
    } else {
        &[BoneScales, Translations, RootRotation, JointRotations]
    };
    let phase_kinds: [&[VariableKind]; 2] = [&[Scale, Translations, RootRotation], phase_2];
    let mut objective = objective_at(round_scales[0])?;
    let mut cache = objective.new_cache();
    let mut history = Vec::new();
    for (round, &scale_px) in round_scales.iter().enumerate() {
        if round > 0 && scale_px != round_scales[round - 1] {
            objective = objective_at(scale_px)?; // the nearest-triangle cache does not depend on the weights
        }
        for (phase, kinds) in phase_kinds.iter().enumerate() {
            let label = format!("the shape stage, round {}, phase {}", round + 1, phase + 1);
            let limits = &options.shape_phases[phase];
            let iterations = match options.shape_solver {
                Solver::Adam => run_phase(
                    model, &objective, &mut shape, kinds, &options.learning_rates, limits, &label, &mut cache, cancelled,
                )?,
                Solver::LevenbergMarquardt => {
                    run_lm_phase(model, &objective, &mut shape, kinds, limits, &label, &mut cache, cancelled)?
                }
            };
            history.push(StageHistory { stage: "shape", batch: round, phase: phase + 1, iterations });
        }
    }
    let mut mean_pose = vec![Vector3::zeros(); model.n_joints()];
    for frame in &shape.rotvecs {
        for (m, r) in mean_pose.iter_mut().zip(frame) {
            *m += r / shape.rotvecs.len() as f64;
        }
    }
    let seconds = [0.0, clock.elapsed().as_secs_f64()];
    Ok(ShapeStage { initial, shape_frames, shape, mean_pose, history, seconds })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shape_frame_subset_is_seeded_sorted_and_distinct() {
        let a = shape_frame_subset(600, 50, 3);
        assert_eq!(a, shape_frame_subset(600, 50, 3));
        assert_ne!(a, shape_frame_subset(600, 50, 4));
        assert!(a.windows(2).all(|w| w[0] < w[1]) && a.len() == 50);
        assert_eq!(shape_frame_subset(5, 50, 1), vec![0, 1, 2, 3, 4]);
    }
}

//! Step 2 of the fit: shape (σ, α) on a random, non-contiguous subset of frames, λ_time = 0.
//!
//! Its outcome, [`ShapeStage`], is everything the pose batches need besides their own
//! observations: the shape, the initialisation's roots and the mean pose that warm-starts them.

use super::layout::VariableKind;
use super::phase::run_phase;
use super::{initial_params, subsample_cloud, FitOptions, StageHistory};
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
    /// Initial parameters of every frame, from the data: root rotation and translation per frame,
    /// σ the median over frames, rest elsewhere.
    pub initial: Params,
    /// Frames of the shape stage's subset, sorted (from [`shape_frame_subset`]).
    pub shape_frames: Vec<usize>,
    /// Fitted parameters of the shape frames: α and σ are the session's shape.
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

/// Initialises from the data and fits the shape.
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
    let shape_frames = shape_frame_subset(n_frames, options.shape_frames, options.seed);
    if shape_clouds.len() != shape_frames.len() {
        return Err(ArmoError::Shape(format!(
            "{} clouds given for the {} frames of the shape stage",
            shape_clouds.len(),
            shape_frames.len()
        )));
    }
    let clock = std::time::Instant::now();
    let initial = initial_params(model, cameras, keypoints_px, n_frames, options)?;
    let init_seconds = clock.elapsed().as_secs_f64();

    let clouds: Vec<Vec<Vector3<f64>>> = shape_clouds.iter().map(|p| subsample_cloud(p, options.max_points_per_frame)).collect();
    let shape_weights = ObjectiveWeights { temporal: 0.0, ..options.weights.clone() };
    let frames: Vec<FrameData<'_>> = shape_frames
        .iter()
        .zip(&clouds)
        .map(|(&t, points)| FrameData { keypoints_px: &keypoints_px[t * per_frame..(t + 1) * per_frame], points })
        .collect();
    let objective = Objective::new(model, cameras, frames, shape_weights)?.skipping_zero_weight_terms();
    let mut shape = Params {
        bone_scales: initial.bone_scales.clone(),
        rotvecs: shape_frames.iter().map(|&t| initial.rotvecs[t].clone()).collect(),
        translations: shape_frames.iter().map(|&t| initial.translations[t]).collect(),
        scale: initial.scale,
    };
    use VariableKind::*;
    let phase_kinds: [&[VariableKind]; 2] =
        [&[Scale, Translations, RootRotation], &[BoneScales, Translations, RootRotation, JointRotations]];
    let mut cache = objective.new_cache();
    let mut history = Vec::new();
    for round in 0..options.shape_rounds.max(1) {
        for (phase, kinds) in phase_kinds.iter().enumerate() {
            let label = format!("the shape stage, round {}, phase {}", round + 1, phase + 1);
            let iterations = run_phase(
                model, &objective, &mut shape, kinds, &options.learning_rates, &options.shape_phases[phase], &label,
                &mut cache, cancelled,
            )?;
            history.push(StageHistory { stage: "shape", batch: round, phase: phase + 1, iterations });
        }
    }
    let mut mean_pose = vec![Vector3::zeros(); model.n_joints()];
    for frame in &shape.rotvecs {
        for (m, r) in mean_pose.iter_mut().zip(frame) {
            *m += r / shape.rotvecs.len() as f64;
        }
    }
    let shape_seconds = clock.elapsed().as_secs_f64() - init_seconds;
    Ok(ShapeStage { initial, shape_frames, shape, mean_pose, history, seconds: [init_seconds, shape_seconds] })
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

//! Step 3 of the fit: pose, shape fixed, one batch of contiguous frames.
//!
//! A batch is a pure function of (model, shape, cameras, the batch's observations, options):
//! the unit that runs in parallel, that a results store commits, and that a cluster can ship.

use super::layout::VariableKind;
use super::levenberg_marquardt::run_lm_phase;
use super::phase::run_phase;
use super::{subsample_cloud, FitOptions, Solver, StageHistory};
use crate::body_model::BodyModel;
use crate::camera::Camera;
use crate::error::{ArmoError, Result};
use crate::objective::{FrameData, Objective};
use crate::params::Params;
use nalgebra::Vector3;
use std::sync::atomic::AtomicBool;

/// The warm start of a batch: shape α and σ, the initialisation's root rotation and translation
/// per frame, every other joint at the mean pose of the shape stage.
///
/// # Shapes
/// - `mean_pose`: `(J,)`; `initial_root_rotvecs`, `initial_translations`: `(T',)` of the batch's frames
pub fn pose_warm_start(
    bone_scales: &[f64],
    scale: f64,
    mean_pose: &[Vector3<f64>],
    initial_root_rotvecs: &[Vector3<f64>],
    initial_translations: &[Vector3<f64>],
) -> Params {
    Params {
        bone_scales: bone_scales.to_vec(),
        rotvecs: initial_root_rotvecs
            .iter()
            .map(|root| {
                let mut r = mean_pose.to_vec();
                r[0] = *root;
                r
            })
            .collect(),
        translations: initial_translations.to_vec(),
        scale,
        keypoint_offsets: Vec::new(),
    }
}

/// Fits the pose of one batch from its warm start: phase 1 moves γ and the root rotations,
/// phase 2 γ and all rotations. `batch` and `first_frame` only label histories and errors.
///
/// # Shapes
/// - `keypoints_px`: `(T', C, K, 3)` flat, the batch's frames (its overlap included)
/// - `clouds`: `(T',)` clouds, metres, world frame (subsampled here to `max_points_per_frame`)
#[allow(clippy::too_many_arguments)] // the batch's inputs, each used once
pub fn fit_pose_batch(
    model: &BodyModel,
    cameras: &[Camera],
    keypoints_px: &[f64],
    clouds: &[Vec<Vector3<f64>>],
    warm_start: Params,
    options: &FitOptions,
    batch: usize,
    first_frame: usize,
    cancelled: &AtomicBool,
) -> Result<(Params, Vec<StageHistory>)> {
    options.validate()?;
    let t_frames = clouds.len();
    let per_frame = cameras.len() * model.n_keypoints() * 3;
    if keypoints_px.len() != t_frames * per_frame || warm_start.n_frames() != t_frames {
        return Err(ArmoError::Shape(format!(
            "pose batch {batch}: {} keypoint values, {t_frames} clouds and a warm start of {} frames; \
             expected (T, C={}, K={}, 3) keypoints for T = {t_frames}",
            keypoints_px.len(),
            warm_start.n_frames(),
            cameras.len(),
            model.n_keypoints()
        )));
    }
    warm_start.validate(model.n_joints())?;
    let clouds: Vec<Vec<Vector3<f64>>> = clouds.iter().map(|p| subsample_cloud(p, options.max_points_per_frame)).collect();
    let frames: Vec<FrameData<'_>> = clouds
        .iter()
        .enumerate()
        .map(|(t, points)| FrameData { keypoints_px: &keypoints_px[t * per_frame..(t + 1) * per_frame], points })
        .collect();
    let objective = Objective::new(model, cameras, frames, options.weights.clone())?.skipping_zero_weight_terms();
    use VariableKind::*;
    let pose_kinds: [&[VariableKind]; 2] = [&[Translations, RootRotation], &[Translations, RootRotation, JointRotations]];
    let mut params = warm_start;
    let mut history = Vec::new();
    let mut cache = objective.new_cache();
    let end = first_frame + t_frames;
    for (phase, kinds) in pose_kinds.iter().enumerate() {
        let label = format!("pose batch {batch} (frames {first_frame}..{end}), phase {}", phase + 1);
        let limits = &options.pose_phases[phase];
        let iterations = match options.solver {
            Solver::Adam => run_phase(
                model, &objective, &mut params, kinds, &options.learning_rates, limits, &label, &mut cache, cancelled,
            )?,
            Solver::LevenbergMarquardt => run_lm_phase(model, &objective, &mut params, kinds, limits, &label, &mut cache, cancelled)?,
        };
        history.push(StageHistory { stage: "pose", batch, phase: phase + 1, iterations });
    }
    Ok((params, history))
}

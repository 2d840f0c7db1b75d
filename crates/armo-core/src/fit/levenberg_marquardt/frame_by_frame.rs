//! Levenberg–Marquardt frame by frame, where nothing couples the frames (no shared variables,
//! no temporal term): each frame has its own μ, its own accept-or-reject decisions and its own
//! stop, exactly as a batch of that frame alone. With one decision for the whole batch, a
//! change in one frame's data steered which steps every other frame took (bench/RESULTS.md,
//! "How far the fit moves…": with the shape held, an ulp in the labels moved keypoints by up to
//! 5.1 mm that way, by 0.43 mm frame by frame). Frames that settle early also stop costing work.
//!
//! The batch's history is assembled from the frames': without the temporal term the batch's L
//! is the mean of its frames' L ([`Objective::single_frame`]), and its gradient for frame t is
//! frame t's divided by T, so the projected gradient norm is `√(Σ_t ‖g_t‖²) / T`. A frame that
//! has stopped keeps its last record; the batch's history is as long as its longest frame's, so
//! the phase reads as stopped at its cap when any frame did. The temporal term (reported
//! unweighted, as a batch's) is recomputed from the frames' poses at each record. The descent
//! left is the mean of the frames' (it is a decrease of L), and a frame is listed as stalled
//! from its verdict, on its last record, on.

use super::{run_lm_batch, Trajectory};
use crate::body_model::BodyModel;
use crate::error::Result;
use crate::fit::layout::VariableKind;
use crate::fit::phase::{IterationRecord, PhaseLimits};
use crate::objective::point_cloud_term::NearestTriangles;
use crate::objective::regularizers::temporal_smoothness;
use crate::objective::Objective;
use crate::params::Params;
use nalgebra::Vector3;
use rayon::prelude::*;
use std::sync::atomic::AtomicBool;

/// [`super::run_lm_phase`] for a batch whose frames do not couple: each frame solved alone,
/// in parallel; `params` receives every frame's result and the batch's history is returned.
#[allow(clippy::too_many_arguments)] // run_lm_phase's inputs
pub(super) fn run_frames_apart(
    model: &BodyModel,
    objective: &Objective<'_>,
    params: &mut Params,
    kinds: &[VariableKind],
    limits: &PhaseLimits,
    label: &str,
    cache: &mut [NearestTriangles],
    cancelled: &AtomicBool,
) -> Result<Vec<IterationRecord>> {
    let runs: Vec<(Params, Vec<IterationRecord>, Trajectory)> = cache
        .par_iter_mut()
        .enumerate()
        .map(|(t, frame_cache)| {
            let single = objective.single_frame(t);
            let mut frame = Params {
                bone_scales: params.bone_scales.clone(),
                rotvecs: vec![params.rotvecs[t].clone()],
                translations: vec![params.translations[t]],
                scale: params.scale,
                keypoint_offsets: params.keypoint_offsets.clone(),
            };
            let mut trajectory = Trajectory::new();
            let frame_label = format!("{label}, the batch's frame {t}");
            let history = run_lm_batch(
                model,
                &single,
                &mut frame,
                kinds,
                limits,
                &frame_label,
                std::slice::from_mut(frame_cache),
                cancelled,
                Some(&mut trajectory),
            )?;
            Ok((frame, history, trajectory))
        })
        .collect::<Result<_>>()?;
    for (t, (frame, _, _)) in runs.iter().enumerate() {
        params.rotvecs[t].clone_from(&frame.rotvecs[0]);
        params.translations[t] = frame.translations[0];
    }
    Ok(batch_history(&runs))
}

/// The batch's records from its frames' (see the module doc). Every frame's history is
/// non-empty, as long as its trajectory.
fn batch_history(runs: &[(Params, Vec<IterationRecord>, Trajectory)]) -> Vec<IterationRecord> {
    let t_frames = runs.len();
    let inv_t = 1.0 / t_frames as f64;
    let length = runs.iter().map(|(_, h, _)| h.len()).max().unwrap_or(0);
    let n_joints = runs.first().map_or(0, |(p, _, _)| p.rotvecs[0].len());
    let mut scratch_rotvecs = vec![vec![Vector3::zeros(); n_joints]; t_frames];
    let mut scratch_translations = vec![Vector3::zeros(); t_frames];
    (0..length)
        .map(|i| {
            let mut record = IterationRecord {
                iteration: i,
                value: 0.0,
                frame_term_means: [0.0; 4],
                temporal: 0.0,
                bone_scale_bounds: runs[0].1[i.min(runs[0].1.len() - 1)].bone_scale_bounds,
                gradient_norm: 0.0,
                descent_left: 0.0,
                stalled_frames: Vec::new(),
            };
            let mut squared_norm = 0.0;
            let mut rotvecs = Vec::with_capacity(t_frames);
            let mut translations = Vec::with_capacity(t_frames);
            for (t, (_, history, trajectory)) in runs.iter().enumerate() {
                let frame = &history[i.min(history.len() - 1)];
                record.value += frame.value * inv_t;
                for (mean, v) in record.frame_term_means.iter_mut().zip(frame.frame_term_means) {
                    *mean += v * inv_t;
                }
                squared_norm += frame.gradient_norm * frame.gradient_norm;
                record.descent_left += frame.descent_left * inv_t;
                // A frame's verdict is on its last record, which it keeps from then on.
                if !frame.stalled_frames.is_empty() {
                    record.stalled_frames.push(t);
                }
                let (translation, masked) = &trajectory[i.min(trajectory.len() - 1)];
                translations.push(*translation);
                rotvecs.push(masked.clone());
            }
            record.gradient_norm = squared_norm.sqrt() * inv_t;
            if t_frames > 1 {
                // Scale 0: only the values are wanted (the scratch gradients stay 0).
                let transitions = temporal_smoothness(&rotvecs, &translations, 0.0, &mut scratch_rotvecs, &mut scratch_translations);
                record.temporal = transitions.iter().sum::<f64>() / transitions.len() as f64;
            }
            record
        })
        .collect()
}

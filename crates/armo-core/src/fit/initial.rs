//! Step 1 of the fit, the initialisation: each frame's root from its triangulated keypoints
//! ([`init`]'s similarity), then the session's σ as the median over frames.
//!
//! The first part is a function of each frame alone, so it runs chunk by chunk
//! ([`frame_roots`] on any range of frames gives the same values as on all of them); the
//! second ([`initial_roots`]) needs only the per-frame roots, 7 numbers a frame. A session of
//! any length is thus initialised without holding its keypoints in memory.

use super::init::{self, RootParams};
use super::FitOptions;
use crate::body_model::BodyModel;
use crate::camera::Camera;
use crate::error::{ArmoError, Result};
use crate::params::Params;
use crate::triangulation::{triangulate_frames, TriangulationOptions};
use nalgebra::Vector3;
use rayon::prelude::*;

/// Bounds of the overall scale σ found by the initialisation: the data are within 20× of the
/// model's size either way, or the fit refuses them (units that disagree).
pub const MIN_INITIAL_SCALE: f64 = 0.05;
/// See [`MIN_INITIAL_SCALE`].
pub const MAX_INITIAL_SCALE: f64 = 20.0;

/// The initialisation of a session: root rotation and translation per frame, one σ.
#[derive(Clone, Debug, PartialEq)]
pub struct InitialRoots {
    /// `(T,)` root rotation vectors, radians.
    pub root_rotvecs: Vec<Vector3<f64>>,
    /// `(T,)` root translations, metres, world frame.
    pub translations: Vec<Vector3<f64>>,
    /// σ: the median of the aligned frames' scales.
    pub scale: f64,
}

impl InitialRoots {
    /// T.
    pub fn n_frames(&self) -> usize {
        self.root_rotvecs.len()
    }

    /// Parameters of `frames`: these roots, every other joint and every bone scale at rest.
    pub fn params_of(&self, n_joints: usize, frames: impl IntoIterator<Item = usize>) -> Params {
        let frames: Vec<usize> = frames.into_iter().collect();
        let mut params = Params::rest(n_joints, frames.len());
        params.scale = self.scale;
        for (i, &t) in frames.iter().enumerate() {
            params.rotvecs[i][0] = self.root_rotvecs[t];
            params.translations[i] = self.translations[t];
        }
        params
    }
}

/// Each frame's root `(θ_root, σ, γ)` from its triangulated keypoints; None where fewer than
/// three keypoints triangulate (or they are collinear).
///
/// # Shapes
/// - `keypoints_px`: `(T, C, K, 3)` flat with `T = t_frames`, any contiguous range of frames
pub fn frame_roots(
    model: &BodyModel,
    cameras: &[Camera],
    keypoints_px: &[f64],
    t_frames: usize,
    triangulation: &TriangulationOptions,
) -> Result<Vec<Option<RootParams>>> {
    let k = model.n_keypoints();
    let tri = triangulate_frames(cameras, keypoints_px, t_frames, k, triangulation)?;
    let rest = crate::pose::pose(model, &Params::rest(model.n_joints(), 1), crate::pose::PoseRequest::KEYPOINTS)?;
    let source: Vec<Vector3<f64>> = rest.keypoints.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect();
    Ok((0..t_frames)
        .into_par_iter()
        .map(|t| {
            let target: Vec<Vector3<f64>> = (0..k)
                .map(|i| {
                    let p = &tri.points[(t * k + i) * 3..(t * k + i) * 3 + 3];
                    Vector3::new(p[0], p[1], p[2])
                })
                .collect();
            let finite = |p: &Vector3<f64>| p.iter().all(|x| x.is_finite());
            let weights: Vec<f64> = target.iter().map(|p| if finite(p) { 1.0 } else { 0.0 }).collect();
            let target: Vec<Vector3<f64>> = target.iter().map(|p| if finite(p) { *p } else { Vector3::zeros() }).collect();
            init::align_trimmed(&source, &target, &weights).map(|s| init::root_params_from_similarity(model, &s))
        })
        .collect())
}

/// The initialisation from every frame's [`frame_roots`]: σ the median of the aligned frames'
/// scales; frames that could not be aligned take the nearest aligned frame's root (the earlier
/// one on a tie).
///
/// # Errors
/// [`ArmoError::Value`] when no frame can be aligned, or σ falls outside
/// [`MIN_INITIAL_SCALE`]..=[`MAX_INITIAL_SCALE`].
pub fn initial_roots(per_frame: &[Option<RootParams>]) -> Result<InitialRoots> {
    let valid: Vec<usize> = (0..per_frame.len()).filter(|&t| per_frame[t].is_some()).collect();
    if valid.is_empty() {
        return Err(ArmoError::Value(
            "no frame has 3 or more keypoints seen by 2 or more cameras; the fit cannot be initialised \
             (check that the keypoint names match the model and that the cameras are calibrated)"
                .into(),
        ));
    }
    let mut scales: Vec<f64> = valid.iter().filter_map(|&t| per_frame[t].map(|p| p.1)).collect();
    scales.sort_by(f64::total_cmp);
    let scale = scales[scales.len() / 2];
    if !(MIN_INITIAL_SCALE..=MAX_INITIAL_SCALE).contains(&scale) {
        // The triangulated keypoints are σ times the size of the model's: so far off, the model
        // and the calibration are in different units (or the model is not of this animal).
        return Err(ArmoError::Value(format!(
            "the triangulated keypoints are {scale:.3e} times the size of the model's rest pose; armo expects a \
             ratio between {MIN_INITIAL_SCALE} and {MAX_INITIAL_SCALE}: are the model and the calibration in the same \
             unit (metres)?"
        )));
    }
    let mut roots = InitialRoots {
        root_rotvecs: Vec::with_capacity(per_frame.len()),
        translations: Vec::with_capacity(per_frame.len()),
        scale,
    };
    for t in 0..per_frame.len() {
        let source_frame = match valid.binary_search(&t) {
            Ok(_) => t,
            Err(i) => match (i.checked_sub(1).map(|i| valid[i]), valid.get(i).copied()) {
                (Some(b), Some(a)) => if t - b <= a - t { b } else { a },
                (Some(b), None) => b,
                (None, Some(a)) => a,
                (None, None) => t,
            },
        };
        let (theta, _, gamma) = per_frame[source_frame].unwrap_or((Vector3::zeros(), scale, Vector3::zeros()));
        roots.root_rotvecs.push(theta);
        roots.translations.push(gamma);
    }
    Ok(roots)
}

/// [`frame_roots`] of every frame and [`initial_roots`] in one call.
///
/// # Shapes
/// - `keypoints_px`: `(T, C, K, 3)` flat with `T = t_frames`
pub fn initialise(model: &BodyModel, cameras: &[Camera], keypoints_px: &[f64], t_frames: usize, options: &FitOptions) -> Result<InitialRoots> {
    initial_roots(&frame_roots(model, cameras, keypoints_px, t_frames, &options.triangulation)?)
}

/// Initial parameters of every frame (see [`initialise`]): the roots, everything else at rest.
///
/// # Shapes
/// - `keypoints_px`: `(T, C, K, 3)` flat with `T = t_frames`
pub fn initial_params(model: &BodyModel, cameras: &[Camera], keypoints_px: &[f64], t_frames: usize, options: &FitOptions) -> Result<Params> {
    Ok(initialise(model, cameras, keypoints_px, t_frames, options)?.params_of(model.n_joints(), 0..t_frames))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn root(x: f64, scale: f64) -> Option<RootParams> {
        Some((Vector3::new(x, 0.0, 0.0), scale, Vector3::new(0.0, x, 0.0)))
    }

    #[test]
    fn unaligned_frames_take_the_nearest_aligned_root_and_scale_is_the_median() {
        let roots = initial_roots(&[None, root(1.0, 0.9), None, None, root(4.0, 1.1), root(5.0, 1.0), None]).unwrap();
        let xs: Vec<f64> = roots.root_rotvecs.iter().map(|r| r.x).collect();
        assert_eq!(xs, vec![1.0, 1.0, 1.0, 4.0, 4.0, 5.0, 5.0]);
        assert_eq!(roots.translations[3].y, 4.0);
        assert_eq!(roots.scale, 1.0);
    }

    #[test]
    fn no_aligned_frame_and_a_wrong_unit_are_errors() {
        assert!(matches!(initial_roots(&[None, None]), Err(ArmoError::Value(_))));
        let error = initial_roots(&[root(0.0, 1000.0)]).unwrap_err().to_string();
        assert!(error.contains("metres"), "{error}");
    }
}

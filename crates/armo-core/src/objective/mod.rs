//! The ArMo objective over T frames, its value per term and frame, and its exact gradient.
//!
//! ```text
//! L = (1/T) Σ_t ( λ_kp L_kp^t + λ_pc L_pc^t + λ_θ1 L_θ1^t + λ_θ2 L_θ2^t ) + λ_time L_time + λ_α L_α
//!     + λ_δ L_δ + λ_α2 L_α2
//! ```
//!
//! - `L_kp^t` ([`keypoint_term`]): Geman–McClure keypoint reprojection, confidence weighted, px².
//! - `L_pc^t` ([`point_cloud_term`]): mean squared distance from each cloud point to the nearest
//!   point of the mesh surface, m²; one-directional, computed exactly.
//! - `L_time`, `L_α`, `L_θ1`, `L_θ2` ([`regularizers`]): temporal smoothness, bone-scale and
//!   rotation bound penalties and the pull towards the rest pose.
//! - `L_δ = Σ_k ‖δ_k‖²`, m²: the prior of keypoint offsets being estimated (only when
//!   [`Params::keypoint_offsets`] is not empty), pulling them towards the model's definitions.
//! - `L_α2 = Σ_groups (α − 1)²` ([`regularizers::bone_scale_prior`]): the pull of the bone
//!   scales towards the rig's proportions. Without it, groups that the data hardly determine
//!   drift to their bounds once a solver reaches the optimum (Levenberg–Marquardt does; Adam's
//!   early stop had hidden it).
//!
//! The gradient chains the terms' cotangents of keypoints and vertices through
//! [`crate::skinning`] and [`crate::kinematics`]. Frames are evaluated in parallel; the shared
//! parameters' gradients are summed serially in frame order, so results do not depend on the
//! number of threads. Frozen rotation components read as 0 and get a gradient of 0.

pub mod keypoint_term;
pub mod point_cloud_term;
pub mod regularizers;
pub mod robust;

use crate::body_model::BodyModel;
use crate::camera::Camera;
use crate::error::{ArmoError, Result};
use crate::kinematics::{forward_kinematics, forward_kinematics_vjp, masked_rotvec};
use crate::params::Params;
use crate::pose::{reduce_bone_scale_gradient, validate_params};
use crate::skinning::{skin_vertices, SkinCotangentSums};
use nalgebra::Vector3;
use point_cloud_term::{NearestTriangles, PointCloudTerm};
use rayon::prelude::*;

/// The weights λ of the terms and the Geman–McClure scale.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectiveWeights {
    /// λ_kp, per px².
    pub keypoints: f64,
    /// λ_pc, per m².
    pub point_cloud: f64,
    /// λ_time (per radian or metre of frame-to-frame change).
    pub temporal: f64,
    /// λ_α.
    pub bone_scale_bounds: f64,
    /// λ_θ1, per radian outside the bounds.
    pub rotvec_bounds: f64,
    /// λ_θ2, per radian away from the rest pose.
    pub rest_pose: f64,
    /// Scale of the Geman–McClure function, pixels.
    pub geman_mcclure_scale_px: f64,
    /// λ_δ, per m² of squared keypoint offset (summed over keypoints).
    pub keypoint_offsets: f64,
    /// λ_α2, per squared relative change of a bone-scale group from 1 (summed over groups): 100
    /// makes a group 10 % off cost 1, against about 1,200 for the keypoint term of a shape stage
    /// (`bench/RESULTS.md`, "The shape stage's solvers").
    pub bone_scale_prior: f64,
}

impl Default for ObjectiveWeights {
    fn default() -> Self {
        Self {
            keypoints: 1.0,
            point_cloud: 1e7,
            temporal: 20.0,
            bone_scale_bounds: 1e3,
            rotvec_bounds: 1e3,
            rest_pose: 0.5,
            geman_mcclure_scale_px: 20.0,
            keypoint_offsets: 1e4,
            bone_scale_prior: 100.0,
        }
    }
}

impl ObjectiveWeights {
    /// Checks that every weight is finite and ≥ 0 and the scale > 0.
    pub fn validate(&self) -> Result<()> {
        for (name, w) in [
            ("keypoints", self.keypoints),
            ("point_cloud", self.point_cloud),
            ("temporal", self.temporal),
            ("bone_scale_bounds", self.bone_scale_bounds),
            ("rotvec_bounds", self.rotvec_bounds),
            ("rest_pose", self.rest_pose),
            ("keypoint offsets", self.keypoint_offsets),
            ("bone-scale prior", self.bone_scale_prior),
        ] {
            if !(w.is_finite() && w >= 0.0) {
                return Err(ArmoError::Value(format!("the weight of the {name} term is {w}; it must be finite and >= 0")));
            }
        }
        if !(self.geman_mcclure_scale_px.is_finite() && self.geman_mcclure_scale_px > 0.0) {
            return Err(ArmoError::Value(format!(
                "geman_mcclure_scale_px is {}; it must be finite and > 0",
                self.geman_mcclure_scale_px
            )));
        }
        Ok(())
    }
}

/// The observations of one frame.
#[derive(Clone, Copy, Debug)]
pub struct FrameData<'a> {
    /// `(C, K, 3)` flat: x px, y px, confidence (NaN or 0 where missing).
    pub keypoints_px: &'a [f64],
    /// `(P,)` cloud points, metres, world frame; may be empty.
    pub points: &'a [Vector3<f64>],
}

/// Unweighted values of the per-frame terms.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameTerms {
    /// L_kp^t, px².
    pub keypoints: f64,
    /// L_pc^t, m² (0 for an empty cloud).
    pub point_cloud: f64,
    /// L_θ1^t, radians.
    pub rotvec_bounds: f64,
    /// L_θ2^t, radians.
    pub rest_pose: f64,
}

/// Value, gradient and terms of one evaluation.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// L.
    pub value: f64,
    /// ∂L/∂params (shaped like the parameters; see [`crate::pose`] for bone scales).
    pub gradient: Params,
    /// Unweighted per-frame terms, `(T,)`.
    pub frame_terms: Vec<FrameTerms>,
    /// Unweighted temporal term per transition, `(T−1,)`; L_time is their mean.
    pub temporal: Vec<f64>,
    /// Unweighted L_α.
    pub bone_scale_bounds: f64,
    /// Unweighted L_δ (0 when no offsets are estimated).
    pub keypoint_offsets: f64,
    /// Unweighted L_α2.
    pub bone_scale_prior: f64,
}

/// What one frame contributes: its terms and its gradient pieces, already weighted.
struct FrameContribution {
    terms: FrameTerms,
    /// ∂θ, `(J,)`.
    d_rotvecs: Vec<Vector3<f64>>,
    /// ∂α per joint, `(J,)`.
    d_bone_scales: Vec<f64>,
    d_translation: Vector3<f64>,
    d_scale: f64,
    /// ∂δ, `(K,)` or empty when no offsets are estimated.
    d_offsets: Vec<Vector3<f64>>,
}

/// The objective over a run of frames (contiguous for the temporal term to mean anything).
pub struct Objective<'a> {
    model: &'a BodyModel,
    cameras: &'a [Camera],
    frames: Vec<FrameData<'a>>,
    weights: ObjectiveWeights,
    point_cloud: PointCloudTerm,
    skip_zero_weight_terms: bool,
}

impl<'a> Objective<'a> {
    /// Builds the objective, checking that the observations agree with the model and cameras.
    pub fn new(
        model: &'a BodyModel,
        cameras: &'a [Camera],
        frames: Vec<FrameData<'a>>,
        weights: ObjectiveWeights,
    ) -> Result<Self> {
        weights.validate()?;
        let expected = cameras.len() * model.n_keypoints() * 3;
        for (t, f) in frames.iter().enumerate() {
            if f.keypoints_px.len() != expected {
                return Err(ArmoError::Shape(format!(
                    "keypoint observations of frame {t} have {} values; expected (C={}, K={}, 3)",
                    f.keypoints_px.len(),
                    cameras.len(),
                    model.n_keypoints()
                )));
            }
            if let Some(i) = f.points.iter().position(|p| !p.iter().all(|x| x.is_finite())) {
                return Err(ArmoError::Value(format!("point {i} of the cloud of frame {t} is not finite")));
            }
        }
        Ok(Self { model, cameras, frames, point_cloud: PointCloudTerm::default(), weights, skip_zero_weight_terms: false })
    }

    /// This objective, not computing the data terms whose weight is 0 (their per-frame values
    /// then read 0): an optimiser needs only the weighted sum. By default every term is
    /// computed and reported unweighted, so that an ablated term can still be inspected.
    pub fn skipping_zero_weight_terms(mut self) -> Self {
        self.skip_zero_weight_terms = true;
        self
    }

    /// Number of frames T.
    pub fn n_frames(&self) -> usize {
        self.frames.len()
    }

    /// The weights.
    pub fn weights(&self) -> &ObjectiveWeights {
        &self.weights
    }

    /// The cameras.
    pub fn cameras(&self) -> &[Camera] {
        self.cameras
    }

    /// The observations of frame `t`.
    pub fn frame_data(&self, t: usize) -> &FrameData<'a> {
        &self.frames[t]
    }

    /// The objective of frame `t` alone, with the same weights and settings (and the same rest
    /// tree of the point-cloud term, built once for all frames). Without the
    /// temporal term a batch's L is the mean of its frames' (the per-frame terms are divided by
    /// T, the shape priors are not and are the same in every frame).
    pub fn single_frame(&self, t: usize) -> Self {
        Self {
            model: self.model,
            cameras: self.cameras,
            frames: vec![self.frames[t]],
            weights: self.weights.clone(),
            point_cloud: self.point_cloud.clone(),
            skip_zero_weight_terms: self.skip_zero_weight_terms,
        }
    }

    /// A fresh nearest-triangle cache for these frames (see [`Objective::evaluate_cached`]).
    pub fn new_cache(&self) -> Vec<NearestTriangles> {
        self.frames.iter().map(|_| NearestTriangles::default()).collect()
    }

    /// Value, gradient and terms at `params`, with exact nearest triangles.
    pub fn evaluate(&self, params: &Params) -> Result<Evaluation> {
        let mut cache = self.new_cache();
        self.evaluate_cached(params, &mut cache, true)
    }

    /// As [`Objective::evaluate`]; with `refresh = false` the point-cloud term reuses the
    /// nearest triangles of the last refresh in `cache` (exact closest points on those
    /// triangles, an upper bound of the exact term), which is much cheaper between refreshes.
    pub fn evaluate_cached(&self, params: &Params, cache: &mut [NearestTriangles], refresh: bool) -> Result<Evaluation> {
        validate_params(self.model, params)?;
        let t_frames = self.frames.len();
        if params.n_frames() != t_frames {
            return Err(ArmoError::Shape(format!(
                "params have {} frames, the objective has {t_frames}",
                params.n_frames()
            )));
        }
        if cache.len() != t_frames {
            return Err(ArmoError::Shape(format!("the cache holds {} frames, expected {t_frames}", cache.len())));
        }
        let inv_t = if t_frames > 0 { 1.0 / t_frames as f64 } else { 0.0 };
        let per_frame: Vec<FrameContribution> = cache
            .par_iter_mut()
            .enumerate()
            .map(|(t, frame_cache)| self.frame(params, t, inv_t, frame_cache, refresh))
            .collect::<Result<_>>()?;

        let j = self.model.n_joints();
        let mut gradient = Params::rest(j, 0);
        gradient.bone_scales = vec![0.0; j];
        gradient.scale = 0.0;
        gradient.keypoint_offsets = vec![Vector3::zeros(); params.keypoint_offsets.len()];
        let mut frame_terms = Vec::with_capacity(t_frames);
        let mut value = 0.0;
        let w = &self.weights;
        for c in per_frame {
            let terms = c.terms;
            value += inv_t
                * (w.keypoints * terms.keypoints
                    + w.point_cloud * terms.point_cloud
                    + w.rotvec_bounds * terms.rotvec_bounds
                    + w.rest_pose * terms.rest_pose);
            for (acc, d) in gradient.bone_scales.iter_mut().zip(&c.d_bone_scales) {
                *acc += d;
            }
            for (acc, d) in gradient.keypoint_offsets.iter_mut().zip(&c.d_offsets) {
                *acc += d;
            }
            gradient.scale += c.d_scale;
            gradient.rotvecs.push(c.d_rotvecs);
            gradient.translations.push(c.d_translation);
            frame_terms.push(terms);
        }
        let keypoint_offsets: f64 = params
            .keypoint_offsets
            .iter()
            .map(|d| d.norm_squared())
            .sum();
        value += w.keypoint_offsets * keypoint_offsets;
        for (acc, d) in gradient
            .keypoint_offsets
            .iter_mut()
            .zip(&params.keypoint_offsets)
        {
            *acc += d * (2.0 * w.keypoint_offsets);
        }
        gradient.bone_scales = reduce_bone_scale_gradient(self.model, &gradient.bone_scales);

        let masked: Vec<Vec<Vector3<f64>>> = params
            .rotvecs
            .iter()
            .map(|f| f.iter().enumerate().map(|(jj, r)| masked_rotvec(self.model, jj, r)).collect())
            .collect();
        let temporal_scale = if t_frames > 1 { w.temporal / (t_frames - 1) as f64 } else { 0.0 };
        let temporal = regularizers::temporal_smoothness(
            &masked,
            &params.translations,
            temporal_scale,
            &mut gradient.rotvecs,
            &mut gradient.translations,
        );
        value += temporal_scale * temporal.iter().sum::<f64>();
        let bone_scale_bounds =
            regularizers::bone_scale_penalty(self.model, &params.bone_scales, w.bone_scale_bounds, &mut gradient.bone_scales);
        value += w.bone_scale_bounds * bone_scale_bounds;
        let bone_scale_prior =
            regularizers::bone_scale_prior(self.model, &params.bone_scales, w.bone_scale_prior, &mut gradient.bone_scales);
        value += w.bone_scale_prior * bone_scale_prior;
        for frame in gradient.rotvecs.iter_mut() {
            for (jj, d) in frame.iter_mut().enumerate() {
                *d = masked_rotvec(self.model, jj, d);
            }
        }
        if !value.is_finite() {
            return Err(ArmoError::Value(format!("the objective is {value} at these parameters")));
        }
        Ok(Evaluation {
            value,
            gradient,
            frame_terms,
            temporal,
            bone_scale_bounds,
            keypoint_offsets,
            bone_scale_prior,
        })
    }

    /// One frame: its terms and its gradient pieces, weighted by `inv_t`.
    fn frame(
        &self,
        params: &Params,
        t: usize,
        inv_t: f64,
        cache: &mut NearestTriangles,
        refresh: bool,
    ) -> Result<FrameContribution> {
        let model = self.model;
        let w = &self.weights;
        let data = &self.frames[t];
        let rotvecs = &params.rotvecs[t];
        let gamma = params.translations[t];
        let transforms = forward_kinematics(model, &params.bone_scales, rotvecs);
        let mut sums = SkinCotangentSums::zeros(model.n_joints());
        let mut terms = FrameTerms::default();
        let offsets = &params.keypoint_offsets;
        let mut d_offsets = Vec::new();

        let wanted = |weight: f64| weight > 0.0 || !self.skip_zero_weight_terms;
        if wanted(w.keypoints) && model.n_keypoints() > 0 {
            let mut flat = vec![0.0; model.n_keypoints() * 3];
            crate::skinning::keypoint_positions(
                model,
                &transforms,
                params.scale,
                &gamma,
                offsets,
                &mut flat,
            );
            let keypoints: Vec<Vector3<f64>> = flat
                .chunks_exact(3)
                .map(|c| Vector3::new(c[0], c[1], c[2]))
                .collect();
            let mut d_keypoints = vec![Vector3::zeros(); keypoints.len()];
            terms.keypoints = keypoint_term::keypoint_term(
                self.cameras,
                &keypoints,
                data.keypoints_px,
                w.geman_mcclure_scale_px,
                w.keypoints * inv_t,
                Some(&mut d_keypoints),
            );
            let d_flat: Vec<f64> = d_keypoints.iter().flat_map(|d| [d.x, d.y, d.z]).collect();
            sums.add_keypoints(model, &d_flat, offsets);
            if !offsets.is_empty() {
                d_offsets =
                    crate::skinning::keypoint_offset_vjp(model, &transforms, params.scale, &d_flat);
            }
        }
        if wanted(w.point_cloud) && !data.points.is_empty() {
            let weight = w.point_cloud * inv_t;
            let cached = if refresh {
                None
            } else {
                self.point_cloud.cached_value_and_vjp(
                    model, &transforms, params.scale, &gamma, data.points, cache, weight, &mut sums,
                )?
            };
            terms.point_cloud = match cached {
                Some(value) => value,
                None => {
                    let mut vertices = vec![0.0; model.n_vertices() * 3];
                    skin_vertices(model, &transforms, params.scale, &gamma, &mut vertices);
                    let (value, d_vertices) = self.point_cloud.value_and_vjp(model, &vertices, data.points, cache, refresh, weight)?;
                    sums.add_vertices(model, &d_vertices);
                    value
                }
            };
        }
        let (cot, d_scale, d_translation) = sums.into_joint_cotangents(&transforms, params.scale, None);
        let (mut d_rotvecs, d_bone_scales) = forward_kinematics_vjp(model, rotvecs, &transforms, cot);
        let masked: Vec<Vector3<f64>> = rotvecs.iter().enumerate().map(|(j, r)| masked_rotvec(model, j, r)).collect();
        let (bounds, rest) =
            regularizers::rotvec_penalties(model, &masked, w.rotvec_bounds * inv_t, w.rest_pose * inv_t, &mut d_rotvecs);
        terms.rotvec_bounds = bounds;
        terms.rest_pose = rest;
        if d_offsets.len() != offsets.len() {
            d_offsets = vec![Vector3::zeros(); offsets.len()]; // the keypoint term was skipped
        }
        Ok(FrameContribution {
            terms,
            d_rotvecs,
            d_bone_scales,
            d_translation,
            d_scale,
            d_offsets,
        })
    }
}

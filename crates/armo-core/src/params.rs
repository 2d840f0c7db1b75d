//! Pose and shape parameters of a body model over T frames.

use crate::body_model::MAX_KEYPOINT_OFFSET_M;
use crate::error::{ArmoError, Result};
use nalgebra::Vector3;

/// Shape (shared over frames) and pose (per frame) parameters.
///
/// # Shapes
/// - `bone_scales`: `(J,)` dimensionless α, one per joint; joints in one symmetry group share a value
/// - `rotvecs`: `(T, J)` axis-angle θ, radians, each relative to the joint's rest rotation and
///   expressed in the parent joint's frame
/// - `translations`: `(T,)` root translation γ, metres, world frame
/// - `scale`: overall scale σ, dimensionless
/// - `keypoint_offsets`: empty, or `(K,)` offsets δ of the keypoints from the model's
///   definitions, metres, rest pose, model frame (see
///   [`Keypoint::offset_m`](crate::body_model::Keypoint::offset_m)): estimated by the shape
///   stage, then folded into the model ([`BodyModel::with_keypoint_offsets`](crate::BodyModel::with_keypoint_offsets))
#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    /// α, `(J,)`.
    pub bone_scales: Vec<f64>,
    /// θ, `(T, J)` rotation vectors in radians.
    pub rotvecs: Vec<Vec<Vector3<f64>>>,
    /// γ, `(T,)` metres.
    pub translations: Vec<Vector3<f64>>,
    /// σ.
    pub scale: f64,
    /// δ, `(K,)` metres, or empty (none).
    pub keypoint_offsets: Vec<Vector3<f64>>,
}

/// Largest rotation angle accepted, radians: at 1e6 rad the angle is still known to about
/// 1e-10 rad; 1e300 rad would make every vertex NaN.
pub const MAX_ROTATION_RAD: f64 = 1e6;
/// Largest root translation component accepted, metres.
pub const MAX_TRANSLATION_M: f64 = 1e6;

impl Params {
    /// Rest parameters for `n_frames` frames and `n_joints` joints: α = 1, θ = 0, γ = 0, σ = 1.
    pub fn rest(n_joints: usize, n_frames: usize) -> Self {
        Self {
            bone_scales: vec![1.0; n_joints],
            rotvecs: vec![vec![Vector3::zeros(); n_joints]; n_frames],
            translations: vec![Vector3::zeros(); n_frames],
            scale: 1.0,
            keypoint_offsets: Vec::new(),
        }
    }

    /// Number of frames T.
    pub fn n_frames(&self) -> usize {
        self.translations.len()
    }

    /// Checks that the shapes agree with `n_joints` and that every value is finite, rotations
    /// within [`MAX_ROTATION_RAD`] and translations within [`MAX_TRANSLATION_M`].
    pub fn validate(&self, n_joints: usize) -> Result<()> {
        if self.bone_scales.len() != n_joints {
            return Err(ArmoError::Shape(format!(
                "bone_scales has {} entries, the model has {} joints",
                self.bone_scales.len(),
                n_joints
            )));
        }
        if self.rotvecs.len() != self.translations.len() {
            return Err(ArmoError::Shape(format!(
                "rotvecs has {} frames but translations has {}",
                self.rotvecs.len(),
                self.translations.len()
            )));
        }
        for (t, frame) in self.rotvecs.iter().enumerate() {
            if frame.len() != n_joints {
                return Err(ArmoError::Shape(format!(
                    "rotvecs[{t}] has {} joints, the model has {n_joints}",
                    frame.len()
                )));
            }
            if let Some(j) = frame.iter().position(|r| !r.iter().all(|x| x.is_finite())) {
                return Err(ArmoError::Value(format!("rotvecs[{t}, {j}] is not finite")));
            }
            if let Some(j) = frame.iter().position(|r| r.norm() > MAX_ROTATION_RAD) {
                let r = frame[j];
                return Err(ArmoError::Value(format!(
                    "rotvecs[{t}, {j}] is [{:e}, {:e}, {:e}] rad; rotation vectors must stay within {MAX_ROTATION_RAD:e} rad \
                     (beyond that sine and cosine lose all precision)",
                    r.x, r.y, r.z
                )));
            }
        }
        if let Some(t) = self.translations.iter().position(|g| !g.iter().all(|x| x.is_finite())) {
            return Err(ArmoError::Value(format!("translations[{t}] is not finite")));
        }
        if let Some(t) = self.translations.iter().position(|g| g.amax() > MAX_TRANSLATION_M) {
            return Err(ArmoError::Value(format!(
                "translations[{t}] is {:?} m; a rig's translations stay within {MAX_TRANSLATION_M:e} m (is it in another unit?)",
                [self.translations[t].x, self.translations[t].y, self.translations[t].z]
            )));
        }
        if let Some(j) = self.bone_scales.iter().position(|a| !a.is_finite()) {
            return Err(ArmoError::Value(format!("bone_scales[{j}] is not finite")));
        }
        if !self.scale.is_finite() {
            return Err(ArmoError::Value(format!("scale is {}", self.scale)));
        }
        if let Some(k) = self
            .keypoint_offsets
            .iter()
            .position(|d| !(d.iter().all(|x| x.is_finite()) && d.norm() <= MAX_KEYPOINT_OFFSET_M))
        {
            return Err(ArmoError::Value(format!(
                "keypoint_offsets[{k}] is {:?} m; offsets must be finite and at most {MAX_KEYPOINT_OFFSET_M} m",
                self.keypoint_offsets[k].as_slice()
            )));
        }
        Ok(())
    }
}

//! Posing many frames at once, and the gradient of anything computed from the posed model.
//!
//! Frames are independent given the shape, so both directions run in parallel over frames
//! (rayon, on the current thread pool). Gradients of the shared parameters (α, σ) are
//! computed per frame, collected in frame order and summed serially, so results are identical
//! for any number of threads.
//!
//! Bone scales: joints in one symmetry group share one scale, so `bone_scales` must hold the
//! same value for every member of a group, and the gradient reported for each member is the
//! derivative with respect to that shared value (the sum over the group). A gradient step on
//! `bone_scales` therefore keeps groups equal. Joints in no group have a fixed scale of 1
//! (their entry is ignored and its gradient is 0), and frozen rotation components likewise
//! read as 0 and get a gradient of 0.

use crate::body_model::BodyModel;
use crate::error::{ArmoError, Result};
use crate::kinematics::{forward_kinematics, forward_kinematics_vjp};
use crate::params::Params;
use crate::skinning::{joint_positions, keypoint_positions, skin_vertices, SkinCotangentSums};
use nalgebra::Vector3;
use rayon::prelude::*;

/// Which outputs [`pose`] computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PoseRequest {
    /// Skinned vertices `(T, N, 3)`.
    pub vertices: bool,
    /// Joint positions `(T, J, 3)`.
    pub joints: bool,
    /// Keypoints `(T, K, 3)`, computed without skinning the mesh.
    pub keypoints: bool,
}

impl PoseRequest {
    /// Everything.
    pub const ALL: Self = Self { vertices: true, joints: true, keypoints: true };
    /// Keypoints only (the cheap path).
    pub const KEYPOINTS: Self = Self { vertices: false, joints: false, keypoints: true };
}

/// Outputs of [`pose`], flat row-major; an output not requested is empty.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Posed {
    /// `(T, N, 3)` metres, world frame.
    pub vertices: Vec<f64>,
    /// `(T, J, 3)` metres, world frame.
    pub joints: Vec<f64>,
    /// `(T, K, 3)` metres, world frame.
    pub keypoints: Vec<f64>,
}

/// Cotangents given to [`pose_vjp`], flat row-major; `None` where the loss does not depend on it.
#[derive(Clone, Copy, Debug, Default)]
pub struct PoseCotangents<'a> {
    /// `∂L/∂vertices`, `(T, N, 3)`.
    pub vertices: Option<&'a [f64]>,
    /// `∂L/∂joints`, `(T, J, 3)`.
    pub joints: Option<&'a [f64]>,
    /// `∂L/∂keypoints`, `(T, K, 3)`.
    pub keypoints: Option<&'a [f64]>,
}

/// Checks `params` against `model`: shapes, finiteness, equal scales within each group.
pub fn validate_params(model: &BodyModel, params: &Params) -> Result<()> {
    params.validate(model.n_joints())?;
    if !params.keypoint_offsets.is_empty() && params.keypoint_offsets.len() != model.n_keypoints() {
        return Err(ArmoError::Shape(format!(
            "keypoint_offsets has {} entries; it must be empty or one per keypoint ({})",
            params.keypoint_offsets.len(),
            model.n_keypoints()
        )));
    }
    let groups = model.bone_groups();
    for j in 0..model.n_joints() {
        let Some(g) = groups[j] else { continue };
        if let Some(first) = (0..j).find(|&i| groups[i] == Some(g)) {
            let (a, b) = (params.bone_scales[first], params.bone_scales[j]);
            if (a - b).abs() > 1e-12 * a.abs().max(1.0) {
                let names = model.joint_names();
                return Err(ArmoError::Value(format!(
                    "bone_scales of {} ({a}) and {} ({b}) differ, but both are in symmetry group \
                     {:?} and must share one value",
                    names[first],
                    names[j],
                    model.parts().bone_group_names[g]
                )));
            }
        }
    }
    if let Some(j) = (0..model.n_joints()).find(|&j| groups[j].is_some() && params.bone_scales[j] <= 0.0) {
        return Err(ArmoError::Value(format!(
            "bone_scales[{j}] ({}) is {}; bone scales must be positive",
            model.joint_names()[j],
            params.bone_scales[j]
        )));
    }
    if params.scale <= 0.0 {
        return Err(ArmoError::Value(format!("scale must be positive, got {}", params.scale)));
    }
    Ok(())
}

fn check_cotangent(what: &str, values: &[f64], frames: usize, per_frame: usize, letter: &str) -> Result<()> {
    let got = values.len();
    if got != frames * per_frame * 3 {
        return Err(ArmoError::Shape(format!(
            "{what} has {got} values; expected (T={frames}, {letter}={per_frame}, 3) = {}",
            frames * per_frame * 3
        )));
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        let (t, rest) = (i / (per_frame * 3), i % (per_frame * 3));
        return Err(ArmoError::Value(format!("{what}[{t}, {}, {}] is {}", rest / 3, rest % 3, values[i])));
    }
    Ok(())
}

/// Poses the model for every frame of `params`.
pub fn pose(model: &BodyModel, params: &Params, request: PoseRequest) -> Result<Posed> {
    validate_params(model, params)?;
    let (n, j, k) = (model.n_vertices(), model.n_joints(), model.n_keypoints());
    let t_frames = params.n_frames();
    let size = |wanted: bool, per_frame: usize| if wanted { t_frames * per_frame * 3 } else { 0 };
    let mut out = Posed {
        vertices: vec![0.0; size(request.vertices, n)],
        joints: vec![0.0; size(request.joints, j)],
        keypoints: vec![0.0; size(request.keypoints, k)],
    };
    // Each frame writes straight into its own rows of the outputs.
    fn rows(values: &mut [f64], per_frame: usize, t_frames: usize) -> Vec<&mut [f64]> {
        if values.is_empty() {
            (0..t_frames).map(|_| <&mut [f64]>::default()).collect()
        } else {
            values.chunks_mut(per_frame * 3).collect()
        }
    }
    type FrameRows<'a> = ((&'a mut [f64], &'a mut [f64]), &'a mut [f64]);
    let frames: Vec<FrameRows<'_>> = rows(&mut out.vertices, n, t_frames)
        .into_iter()
        .zip(rows(&mut out.joints, j, t_frames))
        .zip(rows(&mut out.keypoints, k, t_frames))
        .collect();
    frames
        .into_par_iter()
        .enumerate()
        .for_each(|(t, ((v, jo), kp))| {
            let transforms = forward_kinematics(model, &params.bone_scales, &params.rotvecs[t]);
            let gamma = &params.translations[t];
            if request.vertices {
                skin_vertices(model, &transforms, params.scale, gamma, v);
            }
            if request.joints {
                joint_positions(&transforms, params.scale, gamma, jo);
            }
            if request.keypoints {
                keypoint_positions(
                    model,
                    &transforms,
                    params.scale,
                    gamma,
                    &params.keypoint_offsets,
                    kp,
                );
            }
        });
    Ok(out)
}

/// The gradient of one frame: `(∂θ (J,), ∂α per joint (J,), ∂γ, ∂σ)`.
pub type FrameGradient = (Vec<Vector3<f64>>, Vec<f64>, Vector3<f64>, f64);

/// Gradient of one frame `t` (no validation: callers validate once).
pub fn pose_frame_vjp(
    model: &BodyModel,
    params: &Params,
    t: usize,
    d_vertices: Option<&[f64]>,
    d_joints: Option<&[f64]>,
    d_keypoints: Option<&[f64]>,
) -> FrameGradient {
    let transforms = forward_kinematics(model, &params.bone_scales, &params.rotvecs[t]);
    let mut sums = SkinCotangentSums::zeros(model.n_joints());
    if let Some(d) = d_vertices {
        sums.add_vertices(model, d);
    }
    if let Some(d) = d_keypoints {
        sums.add_keypoints(model, d, &params.keypoint_offsets);
    }
    let (cot, d_scale, d_translation) = sums.into_joint_cotangents(&transforms, params.scale, d_joints);
    let (d_rotvecs, d_bone_scales) = forward_kinematics_vjp(model, &params.rotvecs[t], &transforms, cot);
    (d_rotvecs, d_bone_scales, d_translation, d_scale)
}

/// Sums per-joint bone-scale gradients over each symmetry group and gives every member the sum.
pub fn reduce_bone_scale_gradient(model: &BodyModel, per_joint: &[f64]) -> Vec<f64> {
    let groups = model.bone_groups();
    let mut per_group = vec![0.0; model.parts().bone_group_names.len()];
    for (j, g) in groups.iter().enumerate() {
        if let Some(g) = g {
            per_group[*g] += per_joint[j];
        }
    }
    groups.iter().map(|g| g.map_or(0.0, |g| per_group[g])).collect()
}

/// Reverse-mode gradient of a loss of the posed model: given `∂L/∂(vertices, joints, keypoints)`
/// returns `∂L/∂params`, shaped like `params` (see the module docs for bone scales).
pub fn pose_vjp(model: &BodyModel, params: &Params, cotangents: PoseCotangents<'_>) -> Result<Params> {
    validate_params(model, params)?;
    let t_frames = params.n_frames();
    let (n, j, k) = (model.n_vertices(), model.n_joints(), model.n_keypoints());
    if let Some(d) = cotangents.vertices {
        check_cotangent("d_vertices", d, t_frames, n, "N")?;
    }
    if let Some(d) = cotangents.joints {
        check_cotangent("d_joints", d, t_frames, j, "J")?;
    }
    if let Some(d) = cotangents.keypoints {
        check_cotangent("d_keypoints", d, t_frames, k, "K")?;
    }
    let frames: Vec<FrameGradient> = (0..t_frames)
        .into_par_iter()
        .map(|t| {
            pose_frame_vjp(
                model,
                params,
                t,
                cotangents.vertices.map(|d| &d[t * n * 3..(t + 1) * n * 3]),
                cotangents.joints.map(|d| &d[t * j * 3..(t + 1) * j * 3]),
                cotangents.keypoints.map(|d| &d[t * k * 3..(t + 1) * k * 3]),
            )
        })
        .collect();
    let mut grad = Params::rest(j, 0);
    grad.bone_scales = vec![0.0; j];
    grad.scale = 0.0;
    for (d_rotvecs, d_bone_scales, d_translation, d_scale) in frames {
        for (acc, d) in grad.bone_scales.iter_mut().zip(&d_bone_scales) {
            *acc += d;
        }
        grad.scale += d_scale;
        grad.rotvecs.push(d_rotvecs);
        grad.translations.push(d_translation);
    }
    grad.bone_scales = reduce_bone_scale_gradient(model, &grad.bone_scales);
    Ok(grad)
}

//! Forward kinematics and its reverse-mode gradient.
//!
//! For joint j with parent p (the root has none), with the masked rotation vector θ̃_j (frozen
//! components read as 0) and the effective bone scale α̃_j (1 for a joint in no group):
//!
//! ```text
//! R_j  = exp(θ̃_j) R*_j             t_j  = α̃_j J*_j                 (local, parent frame)
//! RG_j = RG_p R_j                   tG_j = RG_p t_j + tG_p           (model frame)
//! RA_j = RG_j (RG*_j)ᵀ              tA_j = tG_j − RA_j p*_j          (skinning transform G_j (G*_j)⁻¹)
//! ```
//!
//! where `RG*_j, p*_j` are the rotation and translation of the rest transform G*_j.
//! The reverse pass takes cotangents of `RA, tA` and of `tG` and walks the tree leaves first:
//!
//! ```text
//! ∂RG_j += (∂RA_j − ∂tA_j p*_jᵀ) RG*_j      ∂tG_j += ∂tA_j
//! ∂RG_p += ∂RG_j R_jᵀ + ∂tG_j t_jᵀ           ∂tG_p += ∂tG_j
//! ∂R_j   = RG_pᵀ ∂RG_j                       ∂t_j   = RG_pᵀ ∂tG_j       (root: RG_p = I)
//! ∂α̃_j   = ∂t_j · J*_j                       ∂θ_j   = exp_vjp(θ̃_j, ∂R_j R*_jᵀ), masked
//! ```

use crate::body_model::BodyModel;
use crate::rotation::{exp_so3, exp_so3_vjp};
use nalgebra::{Matrix3, Vector3};

/// The transforms of every joint for one frame, before the overall scale σ and translation γ.
///
/// All `(J,)`; rotations are 3×3, translations metres, model frame unless said otherwise.
#[derive(Clone, Debug)]
pub struct JointTransforms {
    /// `R_j = exp(θ̃_j) R*_j`, rotation of joint j's frame in its parent's frame.
    pub local_rotations: Vec<Matrix3<f64>>,
    /// `t_j = α̃_j J*_j`, offset of joint j in its parent's frame.
    pub local_offsets: Vec<Vector3<f64>>,
    /// `RG_j`, rotation of joint j's frame in the model frame.
    pub world_rotations: Vec<Matrix3<f64>>,
    /// `tG_j`, position of joint j in the model frame.
    pub world_translations: Vec<Vector3<f64>>,
    /// `RA_j`, rotation of the skinning transform `G_j (G*_j)⁻¹`.
    pub skin_rotations: Vec<Matrix3<f64>>,
    /// `tA_j`, translation of the skinning transform.
    pub skin_translations: Vec<Vector3<f64>>,
}

/// Cotangents of a frame's [`JointTransforms`] outputs, all `(J,)`.
#[derive(Clone, Debug)]
pub struct JointCotangents {
    /// `∂L/∂RA_j`.
    pub skin_rotations: Vec<Matrix3<f64>>,
    /// `∂L/∂tA_j`.
    pub skin_translations: Vec<Vector3<f64>>,
    /// `∂L/∂tG_j`.
    pub world_translations: Vec<Vector3<f64>>,
}

impl JointCotangents {
    /// All-zero cotangents for `n_joints` joints.
    pub fn zeros(n_joints: usize) -> Self {
        Self {
            skin_rotations: vec![Matrix3::zeros(); n_joints],
            skin_translations: vec![Vector3::zeros(); n_joints],
            world_translations: vec![Vector3::zeros(); n_joints],
        }
    }
}

/// θ̃_j: the rotation vector with its frozen components set to 0.
pub fn masked_rotvec(model: &BodyModel, joint: usize, rotvec: &Vector3<f64>) -> Vector3<f64> {
    let mask = model.dof_masks()[joint];
    Vector3::new(
        if mask[0] { rotvec.x } else { 0.0 },
        if mask[1] { rotvec.y } else { 0.0 },
        if mask[2] { rotvec.z } else { 0.0 },
    )
}

/// α̃_j: the bone scale of a joint in a group, 1 for a joint in none.
pub fn effective_bone_scale(model: &BodyModel, joint: usize, bone_scales: &[f64]) -> f64 {
    if model.bone_groups()[joint].is_some() {
        bone_scales[joint]
    } else {
        1.0
    }
}

/// Computes every joint's transforms for one frame.
///
/// # Shapes
/// - `bone_scales`: `(J,)` α
/// - `rotvecs`: `(J,)` θ, radians, parent frame
pub fn forward_kinematics(model: &BodyModel, bone_scales: &[f64], rotvecs: &[Vector3<f64>]) -> JointTransforms {
    let n = model.n_joints();
    debug_assert_eq!(rotvecs.len(), n);
    let mut out = JointTransforms {
        local_rotations: Vec::with_capacity(n),
        local_offsets: Vec::with_capacity(n),
        world_rotations: Vec::with_capacity(n),
        world_translations: Vec::with_capacity(n),
        skin_rotations: Vec::with_capacity(n),
        skin_translations: Vec::with_capacity(n),
    };
    for j in 0..n {
        let r = exp_so3(&masked_rotvec(model, j, &rotvecs[j])) * model.rest_rotations()[j];
        let t = model.rest_offsets()[j] * effective_bone_scale(model, j, bone_scales);
        let (rg, tg) = match model.parents()[j] {
            None => (r, t),
            Some(p) => {
                let rp = out.world_rotations[p];
                (rp * r, rp * t + out.world_translations[p])
            }
        };
        let ra = rg * model.rest_world_rotations()[j].transpose();
        let ta = tg - ra * model.rest_joint_positions()[j];
        out.local_rotations.push(r);
        out.local_offsets.push(t);
        out.world_rotations.push(rg);
        out.world_translations.push(tg);
        out.skin_rotations.push(ra);
        out.skin_translations.push(ta);
    }
    out
}

/// Reverse pass of [`forward_kinematics`] (see the module docs).
///
/// Returns `(∂L/∂θ (J,), ∂L/∂α (J,))`: the rotvec gradient is 0 in frozen components and the
/// bone-scale gradient is per joint (0 for a joint in no group), not yet summed over groups.
pub fn forward_kinematics_vjp(
    model: &BodyModel,
    rotvecs: &[Vector3<f64>],
    transforms: &JointTransforms,
    mut cotangents: JointCotangents,
) -> (Vec<Vector3<f64>>, Vec<f64>) {
    let n = model.n_joints();
    let mut d_world_rotations = vec![Matrix3::zeros(); n];
    let d_world_translations = &mut cotangents.world_translations;
    for j in 0..n {
        let d_ra = cotangents.skin_rotations[j]
            - cotangents.skin_translations[j] * model.rest_joint_positions()[j].transpose();
        d_world_rotations[j] += d_ra * model.rest_world_rotations()[j];
        d_world_translations[j] += cotangents.skin_translations[j];
    }
    let mut d_rotvecs = vec![Vector3::zeros(); n];
    let mut d_bone_scales = vec![0.0; n];
    for j in (0..n).rev() {
        let (d_local_rotation, d_local_offset) = match model.parents()[j] {
            None => (d_world_rotations[j], d_world_translations[j]),
            Some(p) => {
                let rp_t = transforms.world_rotations[p].transpose();
                let d_rg = d_world_rotations[j];
                let d_tg = d_world_translations[j];
                d_world_rotations[p] += d_rg * transforms.local_rotations[j].transpose()
                    + d_tg * transforms.local_offsets[j].transpose();
                d_world_translations[p] += d_tg;
                (rp_t * d_rg, rp_t * d_tg)
            }
        };
        if model.bone_groups()[j].is_some() {
            d_bone_scales[j] = d_local_offset.dot(&model.rest_offsets()[j]);
        }
        let d_exp = d_local_rotation * model.rest_rotations()[j].transpose();
        let g = exp_so3_vjp(&masked_rotvec(model, j, &rotvecs[j]), &d_exp);
        d_rotvecs[j] = masked_rotvec(model, j, &g);
    }
    (d_rotvecs, d_bone_scales)
}

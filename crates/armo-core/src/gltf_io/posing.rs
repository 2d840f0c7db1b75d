//! Posing a model the glTF way, by node rotations, and mapping glTF skin joint indices to
//! armo's joint order (armo reorders joints parents-first on reading).
//!
//! A joint node with local rotation `q_j` (relative to its parent joint's frame) and
//! translation `J*_j` gives the same skinned mesh as armo with
//! `θ_j = log(R(q_j) R(θ*_j)ᵀ)`, because armo's local transform is
//! `[exp(θ_j) exp(θ*_j) | J*_j]` and glTF's is `[R(q_j) | t_j]`.

use crate::body_model::BodyModel;
use crate::error::{ArmoError, Result};
use crate::rotation::log_so3;
use nalgebra::{UnitQuaternion, Vector3};

/// Armo's rotation vectors θ (radians, `(J,)`, armo's joint order) for glTF-style local joint
/// rotations: `θ_j = log(R(q_j) R(θ*_j)ᵀ)`.
///
/// `local_rotations[j]` is joint j's rotation relative to its parent joint's frame, in armo's
/// joint order (map from the file's order with [`joint_order_from_gltf`]); for the root it is
/// relative to the model (bind) frame, so fold the rotations of any non-joint ancestor nodes
/// into it. At `local_rotations[j] = quat(θ*_j)` (the rest pose) θ_j = 0.
///
/// # Errors
/// [`ArmoError::Shape`] unless there is one rotation per joint; [`ArmoError::Value`] for a
/// non-finite quaternion.
pub fn rotvecs_from_local_rotations(
    model: &BodyModel,
    local_rotations: &[UnitQuaternion<f64>],
) -> Result<Vec<Vector3<f64>>> {
    if local_rotations.len() != model.n_joints() {
        return Err(ArmoError::Shape(format!(
            "{} local rotations given, the model has {} joints",
            local_rotations.len(),
            model.n_joints()
        )));
    }
    let mut out = Vec::with_capacity(local_rotations.len());
    for (j, (q, rest)) in local_rotations.iter().zip(model.rest_rotations()).enumerate() {
        if !q.coords.iter().all(|c| c.is_finite()) {
            return Err(ArmoError::Value(format!(
                "local rotation of joint {j} ({}) is not finite: {:?}",
                model.joint_names()[j],
                q.coords
            )));
        }
        let r = q.to_rotation_matrix().into_inner();
        out.push(log_so3(&(r * rest.transpose())));
    }
    Ok(out)
}

/// For each joint of a glTF skin, in the file's `skin.joints` order, given by node name, its
/// index in `model`'s joint order. Unnamed nodes are named `node_<index>` by the reader.
///
/// # Errors
/// [`ArmoError::InvalidModel`] naming every name the model does not have.
pub fn joint_order_from_gltf<S: AsRef<str>>(model: &BodyModel, gltf_joint_names: &[S]) -> Result<Vec<usize>> {
    let mut out = Vec::with_capacity(gltf_joint_names.len());
    let mut unknown = Vec::new();
    for name in gltf_joint_names {
        match model.joint_index(name.as_ref()) {
            Some(j) => out.push(j),
            None => unknown.push(format!("{:?}", name.as_ref())),
        }
    }
    if !unknown.is_empty() {
        return Err(ArmoError::InvalidModel(format!(
            "the model has no joint named {}; its joints are {:?}",
            unknown.join(", "),
            model.joint_names()
        )));
    }
    Ok(out)
}

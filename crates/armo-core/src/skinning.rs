//! Linear blend skinning, joints and keypoints of one frame, and their reverse-mode gradients.
//!
//! ```text
//! M_i = σ Σ_j W_ij (RA_j M*_i + tA_j) + γ        J_j = σ tG_j + γ
//! P_k = σ Σ_j (RA_j c_kj + tA_j w_kj) + γ        (c, w: the keypoint blend of the model)
//! ```
//!
//! The reverse pass never needs the posed vertices: with `S_j = Σ_i W_ij ∂M_i M*_iᵀ` and
//! `s_j = Σ_i W_ij ∂M_i` (plus the keypoints' `∂P_k c_kjᵀ` and `w_kj ∂P_k`),
//!
//! ```text
//! ∂RA_j = σ S_j    ∂tA_j = σ s_j    ∂σ = Σ_j ⟨RA_j, S_j⟩ + tA_j·s_j + Σ_j ∂J_j·tG_j
//! ∂γ = Σ_i ∂M_i + Σ_j ∂J_j + Σ_k ∂P_k    ∂tG_j = σ ∂J_j
//! ```
//!
//! Keypoint offsets δ_k being estimated (carried by joint b_k) add `σ RA_b δ_k` to `P_k`, so
//! `∂P_k δ_kᵀ` to `S_b` and `∂δ_k = σ RA_bᵀ ∂P_k`.

use crate::body_model::{BodyModel, VertexInfluences};
use crate::kinematics::{JointCotangents, JointTransforms};
use nalgebra::{Matrix3, Vector3};

/// Poses the rest mesh with the joints' transforms (linear blend skinning).
///
/// # Shapes
/// - `out`: `(N, 3)` flat, vertices in metres, world frame
pub fn skin_vertices(
    model: &BodyModel,
    transforms: &JointTransforms,
    scale: f64,
    translation: &Vector3<f64>,
    out: &mut [f64],
) {
    debug_assert_eq!(out.len(), model.n_vertices() * 3);
    for ((rest, influences), o) in model.rest_vertices().iter().zip(model.skin()).zip(out.chunks_exact_mut(3)) {
        o.copy_from_slice(skin_vertex(rest, influences, transforms, scale, translation).as_slice());
    }
}

/// As [`skin_vertices`], for the vertices `indices` only (each below N): the same values, bit
/// for bit, for an evaluation that needs a few of them (the corners of cached nearest triangles).
///
/// # Shapes
/// - `out`: `(len(indices), 3)` flat
pub fn skin_vertex_subset(
    model: &BodyModel,
    transforms: &JointTransforms,
    scale: f64,
    translation: &Vector3<f64>,
    indices: &[u32],
    out: &mut [f64],
) {
    debug_assert_eq!(out.len(), indices.len() * 3);
    let (rest, skin) = (model.rest_vertices(), model.skin());
    for (&i, o) in indices.iter().zip(out.chunks_exact_mut(3)) {
        let i = i as usize;
        o.copy_from_slice(skin_vertex(&rest[i], &skin[i], transforms, scale, translation).as_slice());
    }
}

/// `M_i` of the module docs.
#[inline]
fn skin_vertex(
    rest: &Vector3<f64>,
    influences: &VertexInfluences,
    transforms: &JointTransforms,
    scale: f64,
    translation: &Vector3<f64>,
) -> Vector3<f64> {
    let mut v = Vector3::zeros();
    for (j, w) in influences.iter() {
        v += (transforms.skin_rotations[j] * rest + transforms.skin_translations[j]) * w;
    }
    v * scale + translation
}

/// Joint positions: `(J, 3)` flat, metres, world frame.
pub fn joint_positions(transforms: &JointTransforms, scale: f64, translation: &Vector3<f64>, out: &mut [f64]) {
    for (tg, o) in transforms.world_translations.iter().zip(out.chunks_exact_mut(3)) {
        o.copy_from_slice((tg * scale + translation).as_slice());
    }
}

/// Keypoints, without skinning the whole mesh: `(K, 3)` flat, metres, world frame.
///
/// `offsets`: empty, or `(K,)` offsets δ being estimated, on top of the model's own.
pub fn keypoint_positions(
    model: &BodyModel,
    transforms: &JointTransforms,
    scale: f64,
    translation: &Vector3<f64>,
    offsets: &[Vector3<f64>],
    out: &mut [f64],
) {
    for (k, (blend, o)) in model
        .keypoint_blends()
        .iter()
        .zip(out.chunks_exact_mut(3))
        .enumerate()
    {
        let mut p = Vector3::zeros();
        for (j, c, w) in &blend.terms {
            p += transforms.skin_rotations[*j] * c + transforms.skin_translations[*j] * *w;
        }
        if let Some(d) = offsets.get(k) {
            p += transforms.skin_rotations[blend.carrier] * d;
        }
        o.copy_from_slice((p * scale + translation).as_slice());
    }
}

/// `∂δ_k = σ RA_bᵀ ∂P_k` for every keypoint, from the keypoint cotangents `d_keypoints`
/// (`(K, 3)` flat).
pub fn keypoint_offset_vjp(
    model: &BodyModel,
    transforms: &JointTransforms,
    scale: f64,
    d_keypoints: &[f64],
) -> Vec<Vector3<f64>> {
    model
        .keypoint_blends()
        .iter()
        .zip(d_keypoints.chunks_exact(3))
        .map(|(blend, d)| {
            transforms.skin_rotations[blend.carrier].transpose()
                * Vector3::new(d[0], d[1], d[2])
                * scale
        })
        .collect()
}

/// Sums `S_j`, `s_j` of the module docs over the model's vertices and keypoints.
#[derive(Clone, Debug)]
pub struct SkinCotangentSums {
    /// `S_j`, `(J,)`.
    pub rotation_sums: Vec<Matrix3<f64>>,
    /// `s_j`, `(J,)`.
    pub translation_sums: Vec<Vector3<f64>>,
    /// `∂γ` so far.
    pub d_translation: Vector3<f64>,
}

impl SkinCotangentSums {
    /// Zero sums for `n_joints` joints.
    pub fn zeros(n_joints: usize) -> Self {
        Self {
            rotation_sums: vec![Matrix3::zeros(); n_joints],
            translation_sums: vec![Vector3::zeros(); n_joints],
            d_translation: Vector3::zeros(),
        }
    }

    /// Adds the vertex cotangents `d_vertices`: `(N, 3)` flat, `∂L/∂M`.
    pub fn add_vertices(&mut self, model: &BodyModel, d_vertices: &[f64]) {
        for ((rest, influences), d) in model.rest_vertices().iter().zip(model.skin()).zip(d_vertices.chunks_exact(3)) {
            self.add_vertex(rest, influences, d);
        }
    }

    /// As [`Self::add_vertices`] for the cotangents `d_subset` (`(len(indices), 3)` flat) of the
    /// vertices `indices` (ascending: the same sums, bit for bit, as the dense cotangents).
    pub fn add_vertex_subset(&mut self, model: &BodyModel, indices: &[u32], d_subset: &[f64]) {
        let (rest, skin) = (model.rest_vertices(), model.skin());
        for (&i, d) in indices.iter().zip(d_subset.chunks_exact(3)) {
            self.add_vertex(&rest[i as usize], &skin[i as usize], d);
        }
    }

    #[inline]
    fn add_vertex(&mut self, rest: &Vector3<f64>, influences: &VertexInfluences, d: &[f64]) {
        // Point-cloud cotangents touch only the corners of the nearest triangles.
        if d[0] == 0.0 && d[1] == 0.0 && d[2] == 0.0 {
            return;
        }
        let d = Vector3::new(d[0], d[1], d[2]);
        self.d_translation += d;
        for (j, w) in influences.iter() {
            let dw = d * w;
            self.rotation_sums[j] += dw * rest.transpose();
            self.translation_sums[j] += dw;
        }
    }

    /// Adds the keypoint cotangents `d_keypoints`: `(K, 3)` flat, `∂L/∂P`, of keypoints with
    /// `offsets` being estimated (empty: none).
    pub fn add_keypoints(
        &mut self,
        model: &BodyModel,
        d_keypoints: &[f64],
        offsets: &[Vector3<f64>],
    ) {
        for (k, (blend, d)) in model
            .keypoint_blends()
            .iter()
            .zip(d_keypoints.chunks_exact(3))
            .enumerate()
        {
            let d = Vector3::new(d[0], d[1], d[2]);
            self.d_translation += d;
            for (j, c, w) in &blend.terms {
                self.rotation_sums[*j] += d * c.transpose();
                self.translation_sums[*j] += d * *w;
            }
            if let Some(offset) = offsets.get(k) {
                self.rotation_sums[blend.carrier] += d * offset.transpose();
            }
        }
    }

    /// Turns the sums (and joint cotangents `d_joints`, `(J, 3)` flat, if any) into cotangents
    /// of the joint transforms, returning them with `(∂σ, ∂γ)`.
    pub fn into_joint_cotangents(
        self,
        transforms: &JointTransforms,
        scale: f64,
        d_joints: Option<&[f64]>,
    ) -> (JointCotangents, f64, Vector3<f64>) {
        let mut d_scale = 0.0;
        let mut d_translation = self.d_translation;
        let n = self.rotation_sums.len();
        let mut out = JointCotangents::zeros(n);
        for j in 0..n {
            d_scale += transforms.skin_rotations[j].component_mul(&self.rotation_sums[j]).sum()
                + transforms.skin_translations[j].dot(&self.translation_sums[j]);
            out.skin_rotations[j] = self.rotation_sums[j] * scale;
            out.skin_translations[j] = self.translation_sums[j] * scale;
        }
        if let Some(d_joints) = d_joints {
            for (j, d) in d_joints.chunks_exact(3).enumerate() {
                let d = Vector3::new(d[0], d[1], d[2]);
                d_scale += d.dot(&transforms.world_translations[j]);
                d_translation += d;
                out.world_translations[j] = d * scale;
            }
        }
        (out, d_scale, d_translation)
    }
}

//! Jacobians of skinned points with respect to one frame's pose variables, hand-derived.
//!
//! A skinned point (a keypoint, or a point of the posed surface at fixed barycentric
//! coordinates) is a blend of the joints' skinning transforms `A_j = (RA_j, tA_j)`:
//!
//! ```text
//! P = σ Σ_terms (RA_j c + w tA_j) + γ            (terms (j, c, w), see [`KeypointBlend`])
//! ```
//!
//! Perturbing the free component `e` of joint i's rotation vector turns joint i and all its
//! descendants rigidly about joint i's position `tG_i`, about the model-frame axis
//!
//! ```text
//! a_ie = RG_p J_l(θ̃_i) e            (RG_p = I for the root; J_l the left Jacobian of SO(3))
//! ```
//!
//! because `∂exp(θ)/∂θ_e = [J_l(θ) e]× exp(θ)`. So `∂RA_j = [a]× RA_j` and
//! `∂tA_j = [a]× (tA_j − tG_i)` for every descendant j (bone scales only lengthen offsets, so the
//! transforms stay rigid), and
//!
//! ```text
//! ∂P/∂θ_ie = σ a_ie × (D_i − W_i tG_i),   D_i = Σ_{terms of j ⪰ i} (RA_j c + w tA_j),   W_i = Σ_{terms of j ⪰ i} w
//! ∂P/∂γ = I
//! ```
//!
//! (`j ⪰ i`: j is i or a descendant of i). `J_l(θ) = I + b K + ((1 − a)/t²) K²` with the
//! coefficients a, b of [`crate::rotation`], `K = [θ]×`.
//!
//! The variables shared by every frame (the shape stage's) enter as
//!
//! ```text
//! ∂P/∂σ   = Σ_terms (RA_j c + w tA_j) = (P − γ)/σ
//! ∂P/∂α_g = σ Σ_{i ∈ g} W_i RG_p J*_i      (α_i lengthens t_i = α_i J*_i: joint i and its
//!                                           subtree translate by RG_p J*_i, rotations unchanged)
//! ∂P_k/∂δ_k = σ RA_carrier                 (the offset is carried by keypoint k's bone)
//! ```

use crate::body_model::{BodyModel, KeypointBlend};
use crate::fit::layout::VariableKind;
use crate::kinematics::{masked_rotvec, JointTransforms};
use crate::rotation::skew;
use nalgebra::{Matrix3, Vector3};

/// The variables shared by every frame that a phase moves, in the order
/// [`super::super::layout::Layout`] packs them (before every frame's): σ if moved, one column
/// per bone-scale group, then three per keypoint offset.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct SharedColumns {
    /// Whether σ is moved.
    pub scale: bool,
    /// The member joints of each moved bone-scale group, groups in index order.
    pub groups: Vec<Vec<usize>>,
    /// Number of keypoints whose offsets δ are moved (all K, or 0).
    pub n_offsets: usize,
}

impl SharedColumns {
    /// The shared variables of `kinds`.
    pub fn new(model: &BodyModel, kinds: &[VariableKind]) -> Self {
        let mut groups = Vec::new();
        if kinds.contains(&VariableKind::BoneScales) {
            let n_groups = model.parts().bone_group_names.len();
            for g in 0..n_groups {
                let members: Vec<usize> = (0..model.n_joints()).filter(|&j| model.bone_groups()[j] == Some(g)).collect();
                if !members.is_empty() {
                    groups.push(members);
                }
            }
        }
        let n_offsets = if kinds.contains(&VariableKind::KeypointOffsets) { model.n_keypoints() } else { 0 };
        Self { scale: kinds.contains(&VariableKind::Scale), groups, n_offsets }
    }

    /// Number of shared variables.
    pub fn len(&self) -> usize {
        usize::from(self.scale) + self.groups.len() + 3 * self.n_offsets
    }

    /// Whether no shared variable is moved.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Index of keypoint k's first offset column among the shared ones.
    fn offset_column(&self, k: usize) -> usize {
        usize::from(self.scale) + self.groups.len() + 3 * k
    }
}

/// The variables of one frame's Jacobian: the frame's own, in the order
/// [`super::super::layout::Layout`] packs them within a frame (γ (3) if moved, then the free
/// rotation components, joint by joint), followed by the shared ones.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameColumns {
    /// Whether γ is moved (columns 0..3).
    pub translations: bool,
    /// `(joint, axis)` of each moved rotation component, after γ's columns.
    pub rotations: Vec<(usize, usize)>,
    /// The shared variables, after the frame's own columns.
    pub shared: SharedColumns,
}

impl FrameColumns {
    /// The per-frame and the shared variables of `kinds`.
    pub fn new(model: &BodyModel, kinds: &[VariableKind]) -> Self {
        let mut rotations = Vec::new();
        for joint in 0..model.n_joints() {
            let kind = if joint == 0 { VariableKind::RootRotation } else { VariableKind::JointRotations };
            if !kinds.contains(&kind) {
                continue;
            }
            for axis in 0..3 {
                if model.dof_masks()[joint][axis] {
                    rotations.push((joint, axis));
                }
            }
        }
        Self { translations: kinds.contains(&VariableKind::Translations), rotations, shared: SharedColumns::new(model, kinds) }
    }

    /// Columns of γ.
    pub fn n_translations(&self) -> usize {
        if self.translations {
            3
        } else {
            0
        }
    }

    /// Number of the frame's own variables.
    pub fn len(&self) -> usize {
        self.n_translations() + self.rotations.len()
    }

    /// Whether the frame moves none of its own variables.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of columns of the frame's Jacobian: its own variables and the shared ones.
    pub fn width(&self) -> usize {
        self.len() + self.shared.len()
    }

    /// The keypoint offsets' columns in the frame's Jacobian (the last `3 K` of them).
    pub(crate) fn shared_offsets(&self) -> super::normal_equations::OffsetColumns {
        super::normal_equations::OffsetColumns { first: self.len() + self.shared.offset_column(0), count: self.shared.n_offsets }
    }
}

/// `J_l(θ)`, the left Jacobian of SO(3) at `θ` (radians).
pub fn left_jacobian(rotvec: &Vector3<f64>) -> Matrix3<f64> {
    let t2 = rotvec.norm_squared();
    let (b, c) = if t2 < 1e-4 {
        // (1 − cos t)/t² and (t − sin t)/t³ by their series (to t⁶, exact to 1e-16 below t = 0.01).
        (0.5 - t2 / 24.0 + t2 * t2 / 720.0 - t2 * t2 * t2 / 40320.0, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0)
    } else {
        let t = t2.sqrt();
        let (s, co) = t.sin_cos();
        ((1.0 - co) / t2, (t - s) / (t2 * t))
    };
    let k = skew(rotvec);
    Matrix3::identity() + k * b + k * k * c
}

/// Per-frame kinematic quantities shared by every point's Jacobian: the axes `a_ie`.
pub struct PoseJacobian<'a> {
    model: &'a BodyModel,
    transforms: &'a JointTransforms,
    columns: &'a FrameColumns,
    scale: f64,
    /// `a_ie`, one per rotation column, model frame.
    axes: Vec<Vector3<f64>>,
    /// `RG_p J*_i` per joint (model frame; zero unless the joint is in a moved group).
    bone_axes: Vec<Vector3<f64>>,
    /// Scratch `D_i`, `W_i` per joint, reset after each point.
    sums: Vec<(Vector3<f64>, f64)>,
    /// Scratch `∂P/∂(shared variables)` of the current point, offsets' columns 0.
    shared: Vec<Vector3<f64>>,
}

impl<'a> PoseJacobian<'a> {
    /// For one frame posed with `rotvecs` (`(J,)`, radians) into `transforms`, overall scale σ.
    pub fn new(
        model: &'a BodyModel,
        transforms: &'a JointTransforms,
        rotvecs: &[Vector3<f64>],
        scale: f64,
        columns: &'a FrameColumns,
    ) -> Self {
        let mut jacobians: Vec<Option<Matrix3<f64>>> = vec![None; model.n_joints()];
        let axes = columns
            .rotations
            .iter()
            .map(|&(joint, axis)| {
                let jl = *jacobians[joint].get_or_insert_with(|| left_jacobian(&masked_rotvec(model, joint, &rotvecs[joint])));
                let local = jl.column(axis).into_owned();
                match model.parents()[joint] {
                    None => local,
                    Some(p) => transforms.world_rotations[p] * local,
                }
            })
            .collect();
        let mut bone_axes = vec![Vector3::zeros(); model.n_joints()];
        for &joint in columns.shared.groups.iter().flatten() {
            let offset = model.rest_offsets()[joint];
            bone_axes[joint] = match model.parents()[joint] {
                None => offset,
                Some(p) => transforms.world_rotations[p] * offset,
            };
        }
        Self {
            model,
            transforms,
            columns,
            scale,
            axes,
            bone_axes,
            sums: vec![(Vector3::zeros(), 0.0); model.n_joints()],
            shared: vec![Vector3::zeros(); columns.shared.len()],
        }
    }

    /// Number of columns: the frame's own variables, then the shared ones.
    pub fn n_columns(&self) -> usize {
        self.columns.width()
    }

    /// Accumulates `D_i − W_i tG_i` (model frame) of the point blending `terms` into the
    /// scratch sums: each term into its own joint, then children into parents (joints are
    /// ordered parents first), so every joint holds the sum over itself and its descendants.
    fn accumulate(&mut self, terms: impl IntoIterator<Item = (usize, Vector3<f64>, f64)>) {
        for (j, c, w) in terms {
            let s = &mut self.sums[j];
            s.0 += self.transforms.skin_rotations[j] * c + self.transforms.skin_translations[j] * w;
            s.1 += w;
        }
        let parents = self.model.parents();
        for j in (1..self.sums.len()).rev() {
            if let Some(p) = parents[j] {
                let child = self.sums[j];
                let s = &mut self.sums[p];
                s.0 += child.0;
                s.1 += child.1;
            }
        }
        let shared = &self.columns.shared;
        if !shared.is_empty() {
            let mut column = 0;
            if shared.scale {
                // The roots' sums hold every term: Σ (RA c + w tA) = (P − γ)/σ.
                self.shared[0] = (0..self.sums.len()).filter(|&j| parents[j].is_none()).map(|j| self.sums[j].0).sum();
                column = 1;
            }
            for members in &shared.groups {
                self.shared[column] = members.iter().map(|&j| self.bone_axes[j] * self.sums[j].1).sum::<Vector3<f64>>() * self.scale;
                column += 1;
            }
        }
        for (s, tg) in self.sums.iter_mut().zip(&self.transforms.world_translations) {
            s.0 -= tg * s.1;
        }
    }

    fn reset(&mut self) {
        self.sums.iter_mut().for_each(|s| *s = (Vector3::zeros(), 0.0));
        self.shared.iter_mut().for_each(|s| *s = Vector3::zeros());
    }

    /// `∂P/∂(frame variables)` of the point blending `terms` `(joint, c, w)`, written as one
    /// 3-vector per column into `out` (`(n,)`).
    pub fn point(&mut self, terms: impl IntoIterator<Item = (usize, Vector3<f64>, f64)>, out: &mut [Vector3<f64>]) {
        debug_assert_eq!(out.len(), self.n_columns());
        self.accumulate(terms);
        let n_t = self.columns.n_translations();
        for (axis, o) in out.iter_mut().take(n_t).enumerate() {
            *o = Vector3::ith(axis, 1.0);
        }
        let n = self.columns.len();
        for ((&(joint, _), a), o) in self.columns.rotations.iter().zip(&self.axes).zip(out[n_t..n].iter_mut()) {
            *o = a.cross(&self.sums[joint].0) * self.scale;
        }
        out[n..].copy_from_slice(&self.shared);
        self.reset();
    }

    /// `n · ∂P/∂(frame variables)` (`(n,)` into `out`) of the point blending `terms`: with
    /// `n·(a × v) = a·(v × n)`, one cross product per joint instead of one per column.
    pub fn point_along(&mut self, terms: impl IntoIterator<Item = (usize, Vector3<f64>, f64)>, direction: &Vector3<f64>, out: &mut [f64]) {
        debug_assert_eq!(out.len(), self.n_columns());
        self.accumulate(terms);
        for s in self.sums.iter_mut() {
            s.0 = s.0.cross(direction) * self.scale;
        }
        let n_t = self.columns.n_translations();
        out[..n_t].copy_from_slice(&direction.as_slice()[..n_t]);
        let n = self.columns.len();
        for ((&(joint, _), a), o) in self.columns.rotations.iter().zip(&self.axes).zip(out[n_t..n].iter_mut()) {
            *o = a.dot(&self.sums[joint].0);
        }
        for (o, s) in out[n..].iter_mut().zip(&self.shared) {
            *o = s.dot(direction);
        }
        self.reset();
    }

    /// [`PoseJacobian::point`] of keypoint `k` of the model (blending `blend`), with an extra
    /// offset δ_k (carried by its bone) when `offset` is given.
    pub fn keypoint(&mut self, k: usize, blend: &KeypointBlend, offset: Option<&Vector3<f64>>, out: &mut [Vector3<f64>]) {
        let extra = offset.map(|d| (blend.carrier, *d, 0.0));
        self.point(blend.terms.iter().copied().chain(extra), out);
        let shared = &self.columns.shared;
        if k < shared.n_offsets {
            let first = self.columns.len() + shared.offset_column(k);
            let rotation = self.transforms.skin_rotations[blend.carrier] * self.scale;
            for axis in 0..3 {
                out[first + axis] = rotation.column(axis).into_owned();
            }
        }
    }

    /// The blend terms of the surface point with barycentric coordinates `barycentric` on the
    /// face `face` (vertex indices) of the model's mesh.
    fn surface_terms(model: &BodyModel, face: [u32; 3], barycentric: [f64; 3]) -> impl Iterator<Item = (usize, Vector3<f64>, f64)> + '_ {
        face.into_iter().zip(barycentric).flat_map(move |(v, b)| {
            let rest = model.rest_vertices()[v as usize];
            model.skin()[v as usize].iter().map(move |(j, w)| (j, rest * (b * w), b * w))
        })
    }

    /// [`PoseJacobian::point`] of a surface point (see [`PoseJacobian::surface_point_along`]).
    pub fn surface_point(&mut self, face: [u32; 3], barycentric: [f64; 3], out: &mut [Vector3<f64>]) {
        self.point(Self::surface_terms(self.model, face, barycentric), out);
    }

    /// [`PoseJacobian::point_along`] of the surface point with barycentric coordinates
    /// `barycentric` on the face `face` (vertex indices) of the model's mesh.
    pub fn surface_point_along(&mut self, face: [u32; 3], barycentric: [f64; 3], direction: &Vector3<f64>, out: &mut [f64]) {
        self.point_along(Self::surface_terms(self.model, face, barycentric), direction, out);
    }
}

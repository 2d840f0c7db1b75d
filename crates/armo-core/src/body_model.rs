//! The articulated body model: rest mesh, kinematic tree, skinning weights, keypoints and
//! the metadata that constrains a fit (free rotation components, bounds, symmetry groups).
//!
//! A model is built from [`BodyModelParts`] by [`BodyModel::new`], which validates every
//! invariant once, so that posing never has to check again:
//! - joints are ordered root first, every parent before its child, exactly one root;
//! - every vertex has 1 to [`MAX_INFLUENCES`] influences with weights ≥ 0 that sum to 1;
//! - every face indexes existing vertices and every keypoint an existing vertex or joint;
//! - every number is finite and every lower bound is below its upper bound.

use crate::error::{ArmoError, Result};
use crate::rotation::exp_so3;
use nalgebra::{Matrix3, Vector3};

/// Most joints that may influence one vertex.
pub const MAX_INFLUENCES: usize = 4;

/// Tolerance on the sum of a vertex's skinning weights.
pub const WEIGHT_SUM_TOLERANCE: f64 = 1e-6;

/// What a keypoint is made of.
#[derive(Clone, Debug, PartialEq)]
pub enum KeypointSource {
    /// The centroid of these rest-mesh vertices (indices into the vertex list).
    Vertices(Vec<usize>),
    /// The position of this joint (index into the joint list).
    Joint(usize),
}

/// A named keypoint.
#[derive(Clone, Debug, PartialEq)]
pub struct Keypoint {
    /// Name, e.g. `"nose"`.
    pub name: String,
    /// What the keypoint is made of.
    pub source: KeypointSource,
    /// Displacement from the source, metres, rest pose, model frame, carried rigidly by the
    /// keypoint's carrier joint (see [`KeypointBlend::carrier`]): where a lab's point sits
    /// off the model's definition, e.g. as placed from data by the shape stage.
    pub offset_m: Vector3<f64>,
}

impl Keypoint {
    /// A keypoint at its source, without offset.
    pub fn new(name: impl Into<String>, source: KeypointSource) -> Self {
        Self {
            name: name.into(),
            source,
            offset_m: Vector3::zeros(),
        }
    }
}

/// Largest keypoint offset accepted, metres: a point further than this from its definition
/// is another point.
pub const MAX_KEYPOINT_OFFSET_M: f64 = 1.0;

/// The influences of the joints on one vertex: up to [`MAX_INFLUENCES`] `(joint, weight)` pairs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VertexInfluences {
    /// Joint indices (only the first `count` are meaningful).
    pub joints: [u32; MAX_INFLUENCES],
    /// Weights, summing to 1 over the first `count`.
    pub weights: [f64; MAX_INFLUENCES],
    /// Number of influences in use.
    pub count: u8,
}

impl VertexInfluences {
    /// The `(joint, weight)` pairs in use.
    pub fn iter(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        (0..self.count as usize).map(|s| (self.joints[s] as usize, self.weights[s]))
    }
}

/// Everything needed to build a [`BodyModel`], unvalidated.
#[derive(Clone, Debug, Default)]
pub struct BodyModelParts {
    /// Joint names, `(J,)`, unique.
    pub joint_names: Vec<String>,
    /// Parent of each joint, `None` for the root, `(J,)`.
    pub parents: Vec<Option<usize>>,
    /// Rest rotation θ*_j of each joint relative to its parent, axis-angle, radians, `(J,)`.
    pub rest_rotvecs: Vec<Vector3<f64>>,
    /// Rest offset J*_j of each joint in its parent's frame, metres, `(J,)`.
    pub rest_offsets: Vec<Vector3<f64>>,
    /// Rest mesh vertices M*, metres, model frame, `(N,)`.
    pub rest_vertices: Vec<Vector3<f64>>,
    /// Triangles as vertex indices, counter-clockwise seen from outside, `(F,)`.
    pub faces: Vec<[u32; 3]>,
    /// Skinning weights W, one entry per vertex, `(N,)`.
    pub skin: Vec<VertexInfluences>,
    /// Keypoints, `(K,)`.
    pub keypoints: Vec<Keypoint>,
    /// Which axis-angle components of each joint may move, `(J,)`; frozen ones stay 0.
    pub dof_masks: Vec<[bool; 3]>,
    /// Lower and upper bounds of θ per joint and component, radians, `(J,)`.
    pub rotvec_bounds: Vec<([f64; 3], [f64; 3])>,
    /// Lower and upper bounds of α per joint, `(J,)`.
    pub bone_scale_bounds: Vec<(f64, f64)>,
    /// Names of the bone-scale groups, `(G,)`.
    pub bone_group_names: Vec<String>,
    /// Group of each joint's bone scale, `(J,)`, indices into `bone_group_names`;
    /// `None` for a joint whose scale is not a parameter (it stays 1, e.g. the root).
    pub bone_groups: Vec<Option<usize>>,
}

/// A keypoint as a linear combination of the joints' skinning transforms:
/// `P_k = σ Σ_j A_j [c_kj; w_kj] + γ`, with `A_j = G_j (G*_j)^{-1}`.
///
/// An offset δ_k carried by joint b adds `σ RA_b δ_k`: it is folded into `c_kb`.
#[derive(Clone, Debug, PartialEq)]
pub struct KeypointBlend {
    /// `(joint, c_kj, w_kj)`: c the weighted rest centroid (metres), w the summed weight.
    pub terms: Vec<(usize, Vector3<f64>, f64)>,
    /// The joint that carries the keypoint's offset: the joint itself for a joint keypoint,
    /// the joint of largest summed skinning weight for a vertex set (the bone it sits on).
    pub carrier: usize,
}

/// A validated body model with its precomputed rest transforms. See the module docs.
#[derive(Clone, Debug)]
pub struct BodyModel {
    parts: BodyModelParts,
    rest_rotations: Vec<Matrix3<f64>>,
    /// Rotation of G*_j (rest, model frame).
    rest_world_rotations: Vec<Matrix3<f64>>,
    /// Translation of G*_j: the rest joint positions, metres, model frame.
    rest_joint_positions: Vec<Vector3<f64>>,
    keypoint_blends: Vec<KeypointBlend>,
    /// For each joint, its children (derived from `parents`).
    children: Vec<Vec<usize>>,
}

fn check_finite3(v: &Vector3<f64>, what: &str, i: usize) -> Result<()> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(ArmoError::InvalidModel(format!("{what}[{i}] = {v:?} is not finite")))
    }
}

impl BodyModel {
    /// Validates `parts` and precomputes the rest transforms and keypoint blends.
    pub fn new(parts: BodyModelParts) -> Result<Self> {
        let n_joints = parts.joint_names.len();
        let n_vertices = parts.rest_vertices.len();
        let bad = |m: String| Err(ArmoError::InvalidModel(m));
        if n_joints == 0 {
            return bad("the model has no joints".into());
        }
        for (what, len) in [
            ("parents", parts.parents.len()),
            ("rest_rotvecs", parts.rest_rotvecs.len()),
            ("rest_offsets", parts.rest_offsets.len()),
            ("dof_masks", parts.dof_masks.len()),
            ("rotvec_bounds", parts.rotvec_bounds.len()),
            ("bone_scale_bounds", parts.bone_scale_bounds.len()),
            ("bone_groups", parts.bone_groups.len()),
        ] {
            if len != n_joints {
                return Err(ArmoError::Shape(format!(
                    "{what} has {len} entries but there are {n_joints} joints"
                )));
            }
        }
        if parts.skin.len() != n_vertices {
            return Err(ArmoError::Shape(format!(
                "skinning weights cover {} vertices but the mesh has {n_vertices}",
                parts.skin.len()
            )));
        }
        // Names unique.
        for (j, name) in parts.joint_names.iter().enumerate() {
            if let Some(k) = parts.joint_names[..j].iter().position(|n| n == name) {
                return bad(format!("joints {k} and {j} are both named {name:?}"));
            }
        }
        // Tree: one root, parents before children (this also excludes cycles).
        let roots: Vec<usize> = (0..n_joints).filter(|&j| parts.parents[j].is_none()).collect();
        if roots != [0] {
            return bad(format!(
                "the kinematic tree needs exactly one root, joint 0; roots found: {roots:?}"
            ));
        }
        for (j, p) in parts.parents.iter().enumerate() {
            if let Some(p) = *p {
                if p >= j {
                    return bad(format!(
                        "joint {j} ({}) has parent {p}, which does not come before it \
                         (joints must be ordered root first, parents before children; \
                         a cycle also shows this way)",
                        parts.joint_names[j]
                    ));
                }
            }
        }
        for j in 0..n_joints {
            check_finite3(&parts.rest_rotvecs[j], "rest_rotvecs", j)?;
            check_finite3(&parts.rest_offsets[j], "rest_offsets", j)?;
            let (lo, hi) = parts.rotvec_bounds[j];
            for c in 0..3 {
                if !(lo[c].is_finite() && hi[c].is_finite() && lo[c] <= hi[c]) {
                    return bad(format!(
                        "rotvec bounds of joint {} component {c} are [{}, {}]; \
                         they must be finite with min <= max",
                        parts.joint_names[j], lo[c], hi[c]
                    ));
                }
            }
            let (lo, hi) = parts.bone_scale_bounds[j];
            if !(lo.is_finite() && hi.is_finite() && 0.0 < lo && lo <= 1.0 && 1.0 <= hi) {
                return bad(format!(
                    "bone scale bounds of joint {} are [{lo}, {hi}]; they must be finite \
                     with 0 < min <= 1 <= max",
                    parts.joint_names[j]
                ));
            }
            if let Some(g) = parts.bone_groups[j] {
                if g >= parts.bone_group_names.len() {
                    return bad(format!(
                        "joint {} is in bone group {g}, but there are only {} groups",
                        parts.joint_names[j],
                        parts.bone_group_names.len()
                    ));
                }
            }
        }
        for (i, v) in parts.rest_vertices.iter().enumerate() {
            check_finite3(v, "rest_vertices", i)?;
        }
        for (f, tri) in parts.faces.iter().enumerate() {
            if let Some(&v) = tri.iter().find(|&&v| v as usize >= n_vertices) {
                return bad(format!("face {f} uses vertex {v}, but the mesh has {n_vertices}"));
            }
        }
        for (i, inf) in parts.skin.iter().enumerate() {
            let count = inf.count as usize;
            if count == 0 || count > MAX_INFLUENCES {
                return bad(format!(
                    "vertex {i} has {count} joint influences; it needs 1 to {MAX_INFLUENCES}"
                ));
            }
            let mut sum = 0.0;
            for (j, w) in inf.iter() {
                if j >= n_joints {
                    return bad(format!("vertex {i} is weighted to joint {j}, but there are {n_joints}"));
                }
                if !(w.is_finite() && w >= 0.0) {
                    return bad(format!("vertex {i} has weight {w} for joint {j}; weights must be >= 0"));
                }
                sum += w;
            }
            if (sum - 1.0).abs() > WEIGHT_SUM_TOLERANCE {
                return bad(format!("the skinning weights of vertex {i} sum to {sum}, not 1"));
            }
        }
        for kp in &parts.keypoints {
            match &kp.source {
                KeypointSource::Vertices(vs) => {
                    if vs.is_empty() {
                        return bad(format!("keypoint {:?} has an empty vertex set", kp.name));
                    }
                    if let Some(&v) = vs.iter().find(|&&v| v >= n_vertices) {
                        return bad(format!(
                            "keypoint {:?} uses vertex {v}, but the mesh has {n_vertices}",
                            kp.name
                        ));
                    }
                }
                KeypointSource::Joint(j) => {
                    if *j >= n_joints {
                        return bad(format!(
                            "keypoint {:?} is joint {j}, but there are {n_joints}",
                            kp.name
                        ));
                    }
                }
            }
            if !(kp.offset_m.iter().all(|x| x.is_finite())
                && kp.offset_m.norm() <= MAX_KEYPOINT_OFFSET_M)
            {
                return bad(format!(
                    "keypoint {:?} has offset {:?} m; offsets must be finite and at most {MAX_KEYPOINT_OFFSET_M} m",
                    kp.name,
                    kp.offset_m.as_slice()
                ));
            }
        }

        let rest_rotations: Vec<Matrix3<f64>> = parts.rest_rotvecs.iter().map(exp_so3).collect();
        let mut rest_world_rotations = Vec::with_capacity(n_joints);
        let mut rest_joint_positions = Vec::with_capacity(n_joints);
        for j in 0..n_joints {
            match parts.parents[j] {
                None => {
                    rest_world_rotations.push(rest_rotations[j]);
                    rest_joint_positions.push(parts.rest_offsets[j]);
                }
                Some(p) => {
                    let rp: Matrix3<f64> = rest_world_rotations[p];
                    rest_world_rotations.push(rp * rest_rotations[j]);
                    rest_joint_positions.push(rp * parts.rest_offsets[j] + rest_joint_positions[p]);
                }
            }
        }
        let mut children = vec![Vec::new(); n_joints];
        for (j, p) in parts.parents.iter().enumerate() {
            if let Some(p) = *p {
                children[p].push(j);
            }
        }
        let keypoint_blends = parts
            .keypoints
            .iter()
            .map(|kp| keypoint_blend(&parts, &rest_joint_positions, kp))
            .collect();
        Ok(Self { parts, rest_rotations, rest_world_rotations, rest_joint_positions, keypoint_blends, children })
    }

    /// Returns a copy of this model with its keypoints replaced (validated like [`BodyModel::new`]).
    pub fn with_keypoints(&self, keypoints: Vec<Keypoint>) -> Result<Self> {
        let mut parts = self.parts.clone();
        parts.keypoints = keypoints;
        Self::new(parts)
    }

    /// Returns a copy whose keypoints are moved by `offsets_m` (added to their offsets).
    ///
    /// # Shapes
    /// - `offsets_m`: `(K,)` metres, rest pose, model frame, each carried by its keypoint's carrier
    pub fn with_keypoint_offsets(&self, offsets_m: &[Vector3<f64>]) -> Result<Self> {
        if offsets_m.len() != self.n_keypoints() {
            return Err(ArmoError::Shape(format!(
                "{} keypoint offsets given; the model has {} keypoints",
                offsets_m.len(),
                self.n_keypoints()
            )));
        }
        let keypoints = self
            .parts
            .keypoints
            .iter()
            .zip(offsets_m)
            .map(|(kp, d)| Keypoint {
                offset_m: kp.offset_m + d,
                ..kp.clone()
            })
            .collect();
        self.with_keypoints(keypoints)
    }

    /// The parts this model was built from.
    pub fn parts(&self) -> &BodyModelParts {
        &self.parts
    }
    /// Number of joints J.
    pub fn n_joints(&self) -> usize {
        self.parts.joint_names.len()
    }
    /// Number of vertices N.
    pub fn n_vertices(&self) -> usize {
        self.parts.rest_vertices.len()
    }
    /// Number of faces F.
    pub fn n_faces(&self) -> usize {
        self.parts.faces.len()
    }
    /// Number of keypoints K.
    pub fn n_keypoints(&self) -> usize {
        self.parts.keypoints.len()
    }
    /// Joint names, `(J,)`.
    pub fn joint_names(&self) -> &[String] {
        &self.parts.joint_names
    }
    /// Parents, `(J,)`, `None` for the root.
    pub fn parents(&self) -> &[Option<usize>] {
        &self.parts.parents
    }
    /// Children of each joint, `(J,)`.
    pub fn children(&self) -> &[Vec<usize>] {
        &self.children
    }
    /// Rest rotations exp(θ*_j) relative to the parent, `(J,)`.
    pub fn rest_rotations(&self) -> &[Matrix3<f64>] {
        &self.rest_rotations
    }
    /// Rotations of G*_j, the rest joint frames in the model frame, `(J,)`.
    pub fn rest_world_rotations(&self) -> &[Matrix3<f64>] {
        &self.rest_world_rotations
    }
    /// Rest joint positions (translations of G*_j), metres, model frame, `(J,)`.
    pub fn rest_joint_positions(&self) -> &[Vector3<f64>] {
        &self.rest_joint_positions
    }
    /// Rest offsets J*_j, metres, parent frame, `(J,)`.
    pub fn rest_offsets(&self) -> &[Vector3<f64>] {
        &self.parts.rest_offsets
    }
    /// Rest vertices, metres, model frame, `(N,)`.
    pub fn rest_vertices(&self) -> &[Vector3<f64>] {
        &self.parts.rest_vertices
    }
    /// Faces, `(F,)`.
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.parts.faces
    }
    /// Skinning weights, `(N,)`.
    pub fn skin(&self) -> &[VertexInfluences] {
        &self.parts.skin
    }
    /// Keypoints, `(K,)`.
    pub fn keypoints(&self) -> &[Keypoint] {
        &self.parts.keypoints
    }
    /// Keypoints as blends of joint transforms, `(K,)`.
    pub fn keypoint_blends(&self) -> &[KeypointBlend] {
        &self.keypoint_blends
    }
    /// Free axis-angle components per joint, `(J,)`.
    pub fn dof_masks(&self) -> &[[bool; 3]] {
        &self.parts.dof_masks
    }
    /// Bone-scale group of each joint, `(J,)`.
    pub fn bone_groups(&self) -> &[Option<usize>] {
        &self.parts.bone_groups
    }
    /// Number of free parameters of one frame: free rotation components, one bone scale per
    /// group, root translation (3) and overall scale (1).
    pub fn n_free_params(&self) -> usize {
        let rot: usize = self.parts.dof_masks.iter().map(|m| m.iter().filter(|&&b| b).count()).sum();
        rot + self.parts.bone_group_names.len() + 3 + 1
    }
    /// Index of the joint named `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.parts.joint_names.iter().position(|n| n == name)
    }
}

fn keypoint_blend(
    parts: &BodyModelParts,
    rest_joint_positions: &[Vector3<f64>],
    keypoint: &Keypoint,
) -> KeypointBlend {
    let mut blend = source_blend(parts, rest_joint_positions, &keypoint.source);
    let carrier = blend.carrier;
    if let Some(term) = blend.terms.iter_mut().find(|(j, _, _)| *j == carrier) {
        term.1 += keypoint.offset_m;
    }
    blend
}

fn source_blend(
    parts: &BodyModelParts,
    rest_joint_positions: &[Vector3<f64>],
    source: &KeypointSource,
) -> KeypointBlend {
    match source {
        // A_j applied to the rest joint position gives the posed joint position.
        KeypointSource::Joint(j) => KeypointBlend {
            terms: vec![(*j, rest_joint_positions[*j], 1.0)],
            carrier: *j,
        },
        KeypointSource::Vertices(vs) => {
            let n_joints = parts.joint_names.len();
            let mut c = vec![Vector3::zeros(); n_joints];
            let mut w = vec![0.0; n_joints];
            let inv = 1.0 / vs.len() as f64;
            for &v in vs {
                for (j, wij) in parts.skin[v].iter() {
                    c[j] += parts.rest_vertices[v] * (wij * inv);
                    w[j] += wij * inv;
                }
            }
            let terms: Vec<(usize, Vector3<f64>, f64)> = (0..n_joints)
                .filter(|&j| w[j] != 0.0)
                .map(|j| (j, c[j], w[j]))
                .collect();
            // Ties go to the lowest joint index, so the carrier is deterministic.
            let carrier = terms
                .iter()
                .fold((0, f64::NEG_INFINITY), |best, &(j, _, wj)| {
                    if wj > best.1 {
                        (j, wj)
                    } else {
                        best
                    }
                })
                .0;
            KeypointBlend { terms, carrier }
        }
    }
}

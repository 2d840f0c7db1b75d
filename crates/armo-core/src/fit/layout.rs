//! Which parameters a phase of the fit moves, packed into one flat vector for the optimiser.
//!
//! Bone scales enter once per symmetry group (through the group's first member); their gradient
//! from [`crate::objective`] is already the derivative with respect to the shared value.
//! Keypoint offsets are packed only by phases that move them; their [`Params`] must then hold
//! one offset per keypoint.

use crate::body_model::BodyModel;
use crate::params::Params;

/// The kinds of variables, each with its own learning rate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VariableKind {
    /// σ.
    Scale,
    /// α, one per group.
    BoneScales,
    /// γ per frame.
    Translations,
    /// θ of the root per frame (the body's orientation).
    RootRotation,
    /// θ of every other joint per frame (free components only).
    JointRotations,
    /// δ, the keypoints' offsets from their definitions (shared over frames).
    KeypointOffsets,
}

/// Learning rates of Adam per kind of variable.
#[derive(Clone, Debug, PartialEq)]
pub struct LearningRates {
    /// σ (dimensionless per step).
    pub scale: f64,
    /// α (dimensionless per step).
    pub bone_scales: f64,
    /// γ, metres per step.
    pub translations_m: f64,
    /// Root θ, radians per step.
    pub root_rotation_rad: f64,
    /// Other joints' θ, radians per step.
    pub joint_rotations_rad: f64,
    /// δ, metres per step.
    pub keypoint_offsets_m: f64,
}

impl Default for LearningRates {
    fn default() -> Self {
        Self {
            scale: 0.005,
            bone_scales: 0.005,
            translations_m: 5e-4,
            root_rotation_rad: 0.01,
            joint_rotations_rad: 0.02,
            keypoint_offsets_m: 5e-4,
        }
    }
}

impl LearningRates {
    fn of(&self, kind: VariableKind) -> f64 {
        match kind {
            VariableKind::Scale => self.scale,
            VariableKind::BoneScales => self.bone_scales,
            VariableKind::Translations => self.translations_m,
            VariableKind::RootRotation => self.root_rotation_rad,
            VariableKind::JointRotations => self.joint_rotations_rad,
            VariableKind::KeypointOffsets => self.keypoint_offsets_m,
        }
    }
}

/// Where each packed variable lives in [`Params`].
#[derive(Clone, Copy, Debug)]
enum Slot {
    Scale,
    Group {
        first_joint: usize,
    },
    Translation {
        frame: usize,
        axis: usize,
    },
    Rotvec {
        frame: usize,
        joint: usize,
        axis: usize,
    },
    Offset {
        keypoint: usize,
        axis: usize,
    },
}

/// The packing of the variables a phase moves.
#[derive(Clone, Debug)]
pub struct Layout {
    slots: Vec<(Slot, VariableKind)>,
    group_of_joint: Vec<Option<usize>>,
}

impl Layout {
    /// The variables of `kinds` over `n_frames` frames.
    pub fn new(model: &BodyModel, n_frames: usize, kinds: &[VariableKind]) -> Self {
        let has = |k: VariableKind| kinds.contains(&k);
        let groups = model.bone_groups().to_vec();
        let n_groups = model.parts().bone_group_names.len();
        let mut first_joint_of_group = vec![usize::MAX; n_groups];
        for (j, g) in groups.iter().enumerate() {
            if let Some(g) = *g {
                if first_joint_of_group[g] == usize::MAX {
                    first_joint_of_group[g] = j;
                }
            }
        }
        let mut slots = Vec::new();
        if has(VariableKind::Scale) {
            slots.push((Slot::Scale, VariableKind::Scale));
        }
        if has(VariableKind::BoneScales) {
            for &j in first_joint_of_group.iter().filter(|&&j| j != usize::MAX) {
                slots.push((Slot::Group { first_joint: j }, VariableKind::BoneScales));
            }
        }
        if has(VariableKind::KeypointOffsets) {
            for keypoint in 0..model.n_keypoints() {
                for axis in 0..3 {
                    slots.push((
                        Slot::Offset { keypoint, axis },
                        VariableKind::KeypointOffsets,
                    ));
                }
            }
        }
        for frame in 0..n_frames {
            if has(VariableKind::Translations) {
                for axis in 0..3 {
                    slots.push((Slot::Translation { frame, axis }, VariableKind::Translations));
                }
            }
            for joint in 0..model.n_joints() {
                let kind = if joint == 0 { VariableKind::RootRotation } else { VariableKind::JointRotations };
                if !has(kind) {
                    continue;
                }
                for axis in 0..3 {
                    if model.dof_masks()[joint][axis] {
                        slots.push((Slot::Rotvec { frame, joint, axis }, kind));
                    }
                }
            }
        }
        Self { slots, group_of_joint: groups }
    }

    /// Number of packed variables.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Whether no variable is packed.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// The `(lower, upper)` bounds of each packed variable: the model's bone-scale bounds for a
    /// group (its first member's), its rotation-vector bounds for a rotation component, none
    /// (±∞) for σ, γ and keypoint offsets.
    pub fn bounds(&self, model: &BodyModel) -> Vec<(f64, f64)> {
        let parts = model.parts();
        self.slots
            .iter()
            .map(|(slot, _)| match *slot {
                Slot::Group { first_joint } => parts.bone_scale_bounds[first_joint],
                Slot::Rotvec { joint, axis, .. } => (
                    parts.rotvec_bounds[joint].0[axis],
                    parts.rotvec_bounds[joint].1[axis],
                ),
                Slot::Scale | Slot::Translation { .. } | Slot::Offset { .. } => {
                    (f64::NEG_INFINITY, f64::INFINITY)
                }
            })
            .collect()
    }

    /// The learning rate of each packed variable.
    pub fn learning_rates(&self, rates: &LearningRates) -> Vec<f64> {
        self.slots.iter().map(|(_, k)| rates.of(*k)).collect()
    }

    fn read(slot: Slot, p: &Params) -> f64 {
        match slot {
            Slot::Scale => p.scale,
            Slot::Group { first_joint } => p.bone_scales[first_joint],
            Slot::Translation { frame, axis } => p.translations[frame][axis],
            Slot::Rotvec { frame, joint, axis } => p.rotvecs[frame][joint][axis],
            Slot::Offset { keypoint, axis } => p.keypoint_offsets[keypoint][axis],
        }
    }

    /// The packed values of `params` (or of a gradient shaped like them).
    pub fn pack(&self, params: &Params) -> Vec<f64> {
        self.slots.iter().map(|(s, _)| Self::read(*s, params)).collect()
    }

    /// Writes packed values into `params`; a group's value goes to all its members.
    pub fn unpack(&self, x: &[f64], params: &mut Params) {
        for ((slot, _), &value) in self.slots.iter().zip(x) {
            match *slot {
                Slot::Scale => params.scale = value,
                Slot::Group { first_joint } => {
                    let g = self.group_of_joint[first_joint];
                    for (j, gj) in self.group_of_joint.iter().enumerate() {
                        if *gj == g {
                            params.bone_scales[j] = value;
                        }
                    }
                }
                Slot::Translation { frame, axis } => params.translations[frame][axis] = value,
                Slot::Rotvec { frame, joint, axis } => params.rotvecs[frame][joint][axis] = value,
                Slot::Offset { keypoint, axis } => params.keypoint_offsets[keypoint][axis] = value,
            }
        }
    }
}

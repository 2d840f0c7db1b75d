//! A small random body model for tests: a tree of joints with random rest rotations and
//! offsets, random vertices with up to four influences, keypoints of both kinds, symmetry
//! groups and frozen components.
#![allow(dead_code)]

use armo_core::camera::Camera;
use armo_core::{BodyModel, BodyModelParts, Keypoint, KeypointSource, VertexInfluences};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

pub fn random_vector(rng: &mut ChaCha8Rng, scale: f64) -> Vector3<f64> {
    Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * scale
}

/// parents: 0 root, 1←0, 2←1, 3←1, 4←3, 5←0, 6←5
pub fn random_model(seed: u64) -> BodyModel {
    let mut r = rng(seed);
    let parents = vec![None, Some(0), Some(1), Some(1), Some(3), Some(0), Some(5)];
    let n_joints = parents.len();
    let n_vertices = 40;
    let mut skin = Vec::new();
    for _ in 0..n_vertices {
        let count = r.random_range(1..=4usize);
        let mut inf = VertexInfluences { count: count as u8, ..Default::default() };
        let mut total = 0.0;
        for s in 0..count {
            inf.joints[s] = ((s * 2 + r.random_range(0..2)) % n_joints) as u32;
            inf.weights[s] = r.random_range(0.1..1.0);
            total += inf.weights[s];
        }
        for s in 0..count {
            inf.weights[s] /= total;
        }
        skin.push(inf);
    }
    let parts = BodyModelParts {
        joint_names: (0..n_joints).map(|j| format!("joint_{j}")).collect(),
        rest_rotvecs: (0..n_joints).map(|_| random_vector(&mut r, 1.5)).collect(),
        rest_offsets: (0..n_joints).map(|j| if j == 0 { Vector3::zeros() } else { random_vector(&mut r, 0.02) }).collect(),
        parents,
        rest_vertices: (0..n_vertices).map(|_| random_vector(&mut r, 0.05)).collect(),
        faces: vec![[0, 1, 2], [2, 3, 4]],
        skin,
        keypoints: vec![
            Keypoint::new("a", KeypointSource::Vertices(vec![0, 5, 7])),
            Keypoint::new("b", KeypointSource::Vertices(vec![11])),
            Keypoint::new("c", KeypointSource::Joint(4)),
        ],
        // Joint 2 is a hinge; joint 6 frozen in x.
        dof_masks: (0..n_joints)
            .map(|j| match j {
                2 => [false, true, false],
                6 => [false, true, true],
                _ => [true, true, true],
            })
            .collect(),
        rotvec_bounds: vec![([-3.2; 3], [3.2; 3]); n_joints],
        bone_scale_bounds: vec![(0.5, 2.0); n_joints],
        bone_group_names: vec!["g_a".into(), "g_b".into(), "g_c".into()],
        // Joints 2 and 5 share a group (like left/right); root in none; joint 6 in none.
        bone_groups: vec![None, Some(0), Some(1), Some(2), Some(0), Some(1), None],
    };
    BodyModel::new(parts).expect("the random test model is valid")
}

/// A 640×480 pinhole camera at `position` looking at the origin.
pub fn look_at(name: &str, position: Vector3<f64>, distortion: [f64; 8]) -> Camera {
    let z = (-position).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let k = Matrix3::new(400.0, 0.0, 320.0, 0.0, 410.0, 240.0, 0.0, 0.0, 1.0);
    Camera::new(name, [640, 480], &k, distortion, &r, &(-(r * position))).expect("valid camera")
}

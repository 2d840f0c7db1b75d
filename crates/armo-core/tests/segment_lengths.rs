//! The shape stage's start from segment lengths recovers a known shape from triangulated
//! keypoints (σ times each group's bone scale, which the segments measure).

mod common;

use armo_core::fit::segment_lengths::{rigid_pairs, shape_from_segment_lengths};
use armo_core::pose::{pose, PoseRequest};
use armo_core::triangulation::TriangulationOptions;
use armo_core::{BodyModel, Keypoint, KeypointSource, Params};
use common::{look_at, random_vector, rng};
use nalgebra::Vector3;
use rand::Rng;

#[test]
fn segment_lengths_give_the_true_scale_and_bone_scales() {
    let mouse = BodyModel::default_mouse().expect("loads");
    // A lab's set: a keypoint at every joint, so every bone is a measured segment.
    let keypoints = mouse
        .joint_names()
        .iter()
        .enumerate()
        .map(|(j, n)| Keypoint::new(n.clone(), KeypointSource::Joint(j)))
        .collect();
    let model = mouse.with_keypoints(keypoints).expect("valid");
    assert!(rigid_pairs(&model).len() >= model.n_joints() - 2);
    let mut r = rng(5);
    let n_groups = model.parts().bone_group_names.len();
    let truth: Vec<f64> = (0..n_groups).map(|_| r.random_range(0.9..1.1)).collect();
    let frames = 12;
    let mut params = Params::rest(model.n_joints(), frames);
    params.scale = 0.85;
    for (j, g) in model.bone_groups().iter().enumerate() {
        if let Some(g) = g {
            params.bone_scales[j] = truth[*g];
        }
    }
    for t in 0..frames {
        for j in 1..model.n_joints() {
            params.rotvecs[t][j] = random_vector(&mut r, 0.3);
        }
    }
    let posed = pose(&model, &params, PoseRequest::KEYPOINTS)
        .expect("poses")
        .keypoints;
    let cameras = [
        Vector3::new(0.4, 0.1, 0.2),
        Vector3::new(-0.3, 0.35, 0.15),
        Vector3::new(0.05, -0.45, 0.3),
    ]
    .iter()
    .enumerate()
    .map(|(i, p)| look_at(&format!("c{i}"), *p, [0.0; 8]))
    .collect::<Vec<_>>();
    let k = model.n_keypoints();
    let mut observed = Vec::new();
    for t in 0..frames {
        for cam in &cameras {
            for i in 0..k {
                let p = &posed[(t * k + i) * 3..(t * k + i) * 3 + 3];
                let px = cam
                    .project(&Vector3::new(p[0], p[1], p[2]))
                    .expect("in front");
                observed.extend_from_slice(&[px.x, px.y, 1.0]);
            }
        }
    }
    let (scale, bone_scales) = shape_from_segment_lengths(
        &model,
        &cameras,
        &observed,
        frames,
        &TriangulationOptions::default(),
        1.0,
    )
    .expect("runs")
    .expect("segments triangulate");
    // Each group's segment lengths are σ α_g times the rest lengths; the prior on log α only
    // shares a common factor between σ and the α's, which the root's segments pin down.
    for (j, g) in model.bone_groups().iter().enumerate() {
        if let Some(g) = g {
            let (found, wanted) = (scale * bone_scales[j], params.scale * truth[*g]);
            assert!(
                (found / wanted - 1.0).abs() < 0.03,
                "group {g}: σα {found} vs {wanted}"
            );
        }
    }
    assert!(
        (scale / params.scale - 1.0).abs() < 0.1,
        "σ {scale} vs {}",
        params.scale
    );
}

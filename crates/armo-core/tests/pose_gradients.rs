//! Posing reproduces the rest mesh at rest, and every gradient of `pose_vjp` agrees with
//! central finite differences, including rotations near 0 and near π.

mod common;

use armo_core::pose::{pose, pose_vjp, PoseCotangents, PoseRequest};
use armo_core::Params;
use common::{random_model, random_vector, rng};
use rand::Rng;

fn random_params(model: &armo_core::BodyModel, frames: usize, seed: u64) -> Params {
    let mut r = rng(seed);
    let mut p = Params::rest(model.n_joints(), frames);
    let group_value: Vec<f64> = (0..3).map(|_| r.random_range(0.7..1.4)).collect();
    for j in 0..model.n_joints() {
        if let Some(g) = model.bone_groups()[j] {
            p.bone_scales[j] = group_value[g];
        }
    }
    for t in 0..frames {
        for j in 0..model.n_joints() {
            p.rotvecs[t][j] = random_vector(&mut r, 1.2);
        }
        p.translations[t] = random_vector(&mut r, 0.1);
    }
    // Frame 0: tiny angles; frame 1: angles near π.
    for j in 0..model.n_joints() {
        p.rotvecs[0][j] = random_vector(&mut r, 1e-7);
        let axis = random_vector(&mut r, 1.0).normalize();
        p.rotvecs[1][j] = axis * (std::f64::consts::PI - 1e-4 * (j as f64 + 1.0));
    }
    p.scale = 1.1;
    p
}

/// L = Σ c_v·V + Σ c_j·J + Σ c_k·K with fixed random weights.
struct LinearLoss {
    cv: Vec<f64>,
    cj: Vec<f64>,
    ck: Vec<f64>,
}

impl LinearLoss {
    fn new(model: &armo_core::BodyModel, frames: usize, seed: u64) -> Self {
        let mut r = rng(seed);
        let mut gen = |n: usize| (0..n).map(|_| r.random_range(-1.0..1.0)).collect::<Vec<f64>>();
        Self {
            cv: gen(frames * model.n_vertices() * 3),
            cj: gen(frames * model.n_joints() * 3),
            ck: gen(frames * model.n_keypoints() * 3),
        }
    }
    fn value(&self, model: &armo_core::BodyModel, p: &Params) -> f64 {
        let out = pose(model, p, PoseRequest::ALL).expect("valid params");
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        dot(&out.vertices, &self.cv) + dot(&out.joints, &self.cj) + dot(&out.keypoints, &self.ck)
    }
}

fn assert_close(fd: f64, an: f64, what: &str) {
    let err = (fd - an).abs() / (1e-6 + fd.abs().max(an.abs()));
    assert!(err < 1e-6 || (fd - an).abs() < 1e-9, "{what}: finite difference {fd}, analytic {an}, rel err {err}");
}

#[test]
fn rest_params_give_back_the_rest_mesh_joints_and_keypoints() {
    let model = random_model(1);
    let out = pose(&model, &Params::rest(model.n_joints(), 2), PoseRequest::ALL).expect("valid");
    for t in 0..2 {
        for (i, v) in model.rest_vertices().iter().enumerate() {
            for c in 0..3 {
                assert!((out.vertices[(t * model.n_vertices() + i) * 3 + c] - v[c]).abs() < 1e-12);
            }
        }
        for (j, p) in model.rest_joint_positions().iter().enumerate() {
            for c in 0..3 {
                assert!((out.joints[(t * model.n_joints() + j) * 3 + c] - p[c]).abs() < 1e-12);
            }
        }
    }
    // Keypoint "a" is the centroid of rest vertices 0, 5, 7.
    let centroid = (model.rest_vertices()[0] + model.rest_vertices()[5] + model.rest_vertices()[7]) / 3.0;
    for c in 0..3 {
        assert!((out.keypoints[c] - centroid[c]).abs() < 1e-12);
    }
}

#[test]
fn keypoints_equal_the_centroid_of_their_posed_vertices() {
    let model = random_model(2);
    let p = random_params(&model, 3, 5);
    let out = pose(&model, &p, PoseRequest::ALL).expect("valid");
    let n = model.n_vertices();
    for t in 0..3 {
        for c in 0..3 {
            let v = |i: usize| out.vertices[(t * n + i) * 3 + c];
            let centroid = (v(0) + v(5) + v(7)) / 3.0;
            assert!((out.keypoints[t * 9 + c] - centroid).abs() < 1e-12);
            // Keypoint "c" is joint 4.
            assert!((out.keypoints[t * 9 + 6 + c] - out.joints[(t * 7 + 4) * 3 + c]).abs() < 1e-12);
        }
    }
}

#[test]
fn pose_vjp_matches_central_finite_differences_for_every_parameter() {
    let model = random_model(3);
    let frames = 4;
    let p = random_params(&model, frames, 7);
    let loss = LinearLoss::new(&model, frames, 11);
    let grad = pose_vjp(
        &model,
        &p,
        PoseCotangents { vertices: Some(&loss.cv), joints: Some(&loss.cj), keypoints: Some(&loss.ck) },
    )
    .expect("valid");
    let h = 1e-6;
    let central = |f: &dyn Fn(&mut Params, f64)| {
        let mut plus = p.clone();
        f(&mut plus, h);
        let mut minus = p.clone();
        f(&mut minus, -h);
        (loss.value(&model, &plus) - loss.value(&model, &minus)) / (2.0 * h)
    };
    for t in 0..frames {
        for j in 0..model.n_joints() {
            for c in 0..3 {
                let fd = central(&|q: &mut Params, e| q.rotvecs[t][j][c] += e);
                assert_close(fd, grad.rotvecs[t][j][c], &format!("rotvec t={t} j={j} c={c}"));
            }
        }
        for c in 0..3 {
            let fd = central(&|q: &mut Params, e| q.translations[t][c] += e);
            assert_close(fd, grad.translations[t][c], &format!("translation t={t} c={c}"));
        }
    }
    for j in 0..model.n_joints() {
        // Perturb the whole group of joint j together: the gradient is per shared value.
        let group = model.bone_groups()[j];
        let fd = central(&|q: &mut Params, e| {
            for i in 0..model.n_joints() {
                if group.is_some() && model.bone_groups()[i] == group {
                    q.bone_scales[i] += e;
                }
            }
        });
        assert_close(fd, grad.bone_scales[j], &format!("bone scale j={j}"));
    }
    let fd = central(&|q: &mut Params, e| q.scale += e);
    assert_close(fd, grad.scale, "scale");
    // Frozen components report exactly 0.
    assert_eq!(grad.rotvecs[2][2][0], 0.0);
    assert_eq!(grad.rotvecs[2][2][2], 0.0);
    assert_eq!(grad.rotvecs[2][6][0], 0.0);
    assert_eq!(grad.bone_scales[6], 0.0);
}

#[test]
fn results_do_not_depend_on_the_number_of_threads() {
    let model = random_model(4);
    let p = random_params(&model, 16, 9);
    let loss = LinearLoss::new(&model, 16, 3);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
        pool.install(|| {
            let g = pose_vjp(&model, &p, PoseCotangents { vertices: Some(&loss.cv), joints: None, keypoints: Some(&loss.ck) })
                .expect("valid");
            let out = pose(&model, &p, PoseRequest::ALL).expect("valid");
            (g, out)
        })
    };
    let (g1, o1) = run(1);
    let (g2, o2) = run(2);
    assert_eq!(g1, g2);
    assert_eq!(o1, o2);
}

#[test]
fn unequal_scales_within_a_group_and_wrong_shapes_are_errors() {
    let model = random_model(5);
    let mut p = Params::rest(model.n_joints(), 1);
    p.bone_scales[2] = 1.1; // group g_b also holds joint 5
    let err = pose(&model, &p, PoseRequest::ALL).expect_err("must fail");
    assert!(err.to_string().contains("joint_2") && err.to_string().contains("joint_5"), "{err}");
    let p = Params::rest(model.n_joints() + 1, 1);
    assert!(pose(&model, &p, PoseRequest::ALL).is_err());
    let p = Params::rest(model.n_joints(), 2);
    let short = vec![0.0; 5];
    let err = pose_vjp(&model, &p, PoseCotangents { vertices: Some(&short), ..Default::default() }).expect_err("must fail");
    assert!(err.to_string().contains("d_vertices"), "{err}");
    let mut p = Params::rest(model.n_joints(), 1);
    p.rotvecs[0][3].y = f64::NAN;
    assert!(pose(&model, &p, PoseRequest::ALL).expect_err("nan").to_string().contains("rotvecs[0, 3]"));
}

//! The objective's gradient agrees with central finite differences of its value, term by term
//! and all together; missing data is handled; results do not depend on the thread count.

mod common;

use armo_core::camera::Camera;
use armo_core::objective::{FrameData, Objective, ObjectiveWeights};
use armo_core::pose::{pose, PoseRequest};
use armo_core::{BodyModel, Params};
use common::{look_at, random_model, random_vector, rng};
use nalgebra::Vector3;
use rand::Rng;

struct Problem {
    model: BodyModel,
    cameras: Vec<Camera>,
    keypoints: Vec<Vec<f64>>,
    points: Vec<Vec<Vector3<f64>>>,
    params: Params,
}

fn problem(frames: usize, seed: u64) -> Problem {
    let model = random_model(seed);
    let mut r = rng(seed + 100);
    let cameras = vec![
        look_at("a", Vector3::new(0.4, 0.1, 0.2), [0.05, -0.01, 0.001, 0.0005, 0.0, 0.0, 0.0, 0.0]),
        look_at("b", Vector3::new(-0.3, 0.35, 0.15), [0.0; 8]),
        look_at("c", Vector3::new(0.05, -0.45, 0.3), [-0.02, 0.0, 0.0, 0.0, 0.001, 0.01, 0.0, 0.0]),
    ];
    let mut params = Params::rest(model.n_joints(), frames);
    let groups: Vec<f64> = (0..3).map(|_| r.random_range(0.8..1.2)).collect();
    for j in 0..model.n_joints() {
        if let Some(g) = model.bone_groups()[j] {
            params.bone_scales[j] = groups[g];
        }
    }
    for t in 0..frames {
        for j in 0..model.n_joints() {
            params.rotvecs[t][j] = random_vector(&mut r, 0.6);
        }
        params.translations[t] = random_vector(&mut r, 0.02);
    }
    // One component out of its bounds, one group out of its bounds: the penalties are active.
    params.rotvecs[0][3].y = 3.5;
    params.scale = 1.05;
    // Observations: the truth perturbed, with a missing view, a zero confidence and an outlier.
    let truth = pose(&model, &params, PoseRequest::ALL).expect("valid");
    let k = model.n_keypoints();
    let mut keypoints = Vec::new();
    for t in 0..frames {
        let mut frame = Vec::new();
        for (c, cam) in cameras.iter().enumerate() {
            for i in 0..k {
                let p = &truth.keypoints[(t * k + i) * 3..(t * k + i) * 3 + 3];
                let px = cam.project(&Vector3::new(p[0], p[1], p[2])).expect("in front");
                let noise = random_vector(&mut r, 8.0);
                let mut obs = [px.x + noise.x, px.y + noise.y, r.random_range(0.5..1.0)];
                if c == 1 && i == 0 {
                    obs = [f64::NAN, f64::NAN, 0.0];
                }
                if c == 2 && i == 1 {
                    obs[2] = 0.0;
                }
                if c == 0 && i == 2 {
                    obs[0] += 150.0; // gross outlier: the robust function saturates
                }
                frame.extend_from_slice(&obs);
            }
        }
        keypoints.push(frame);
    }
    let n = model.n_vertices();
    let mut points = Vec::new();
    for t in 0..frames {
        let cloud: Vec<Vector3<f64>> = (0..25)
            .map(|_| {
                let i = r.random_range(0..n);
                let v = &truth.vertices[(t * n + i) * 3..(t * n + i) * 3 + 3];
                Vector3::new(v[0], v[1], v[2]) + random_vector(&mut r, 0.01)
            })
            .collect();
        points.push(if t == 1 { Vec::new() } else { cloud }); // frame 1 has an empty cloud
    }
    // Perturb the parameters away from the truth.
    for t in 0..frames {
        for j in 0..model.n_joints() {
            params.rotvecs[t][j] += random_vector(&mut r, 0.05);
        }
    }
    Problem { model, cameras, keypoints, points, params }
}

fn weights() -> ObjectiveWeights {
    ObjectiveWeights {
        keypoints: 1.0,
        point_cloud: 2e4,
        temporal: 3.0,
        bone_scale_bounds: 50.0,
        rotvec_bounds: 7.0,
        rest_pose: 0.3,
        geman_mcclure_scale_px: 20.0,
        keypoint_offsets: 40.0,
        bone_scale_prior: 25.0,
    }
}

/// Every term off (the Geman–McClure scale must stay > 0), to switch them on one at a time.
fn zero_weights() -> ObjectiveWeights {
    ObjectiveWeights {
        keypoints: 0.0,
        point_cloud: 0.0,
        temporal: 0.0,
        bone_scale_bounds: 0.0,
        rotvec_bounds: 0.0,
        rest_pose: 0.0,
        geman_mcclure_scale_px: 20.0,
        keypoint_offsets: 0.0,
        bone_scale_prior: 0.0,
    }
}

fn objective<'a>(p: &'a Problem, w: ObjectiveWeights) -> Objective<'a> {
    let frames = p.keypoints.iter().zip(&p.points).map(|(k, x)| FrameData { keypoints_px: k, points: x }).collect();
    Objective::new(&p.model, &p.cameras, frames, w).expect("valid objective")
}

fn check_gradient(p: &Problem, w: ObjectiveWeights, label: &str) {
    let obj = objective(p, w);
    let e = obj.evaluate(&p.params).expect("evaluates");
    let h = 1e-6;
    let value = |q: &Params| obj.evaluate(q).expect("evaluates").value;
    let central = |f: &dyn Fn(&mut Params, f64)| {
        let mut a = p.params.clone();
        f(&mut a, h);
        let mut b = p.params.clone();
        f(&mut b, -h);
        (value(&a) - value(&b)) / (2.0 * h)
    };
    let check = |fd: f64, an: f64, what: String| {
        let err = (fd - an).abs() / (1e-6 + fd.abs().max(an.abs()));
        assert!(err < 1e-6 || (fd - an).abs() < 1e-8, "{label}: {what}: fd {fd} vs analytic {an} (rel {err})");
    };
    for t in 0..p.params.n_frames() {
        for j in 0..p.model.n_joints() {
            for c in 0..3 {
                let fd = central(&|q: &mut Params, e| q.rotvecs[t][j][c] += e);
                check(fd, e.gradient.rotvecs[t][j][c], format!("rotvec t={t} j={j} c={c}"));
            }
        }
        for c in 0..3 {
            let fd = central(&|q: &mut Params, e| q.translations[t][c] += e);
            check(fd, e.gradient.translations[t][c], format!("translation t={t} c={c}"));
        }
    }
    for j in 0..p.model.n_joints() {
        let g = p.model.bone_groups()[j];
        let fd = central(&|q: &mut Params, e| {
            for i in 0..q.bone_scales.len() {
                if g.is_some() && p.model.bone_groups()[i] == g {
                    q.bone_scales[i] += e;
                }
            }
        });
        check(fd, e.gradient.bone_scales[j], format!("bone scale j={j}"));
    }
    let fd = central(&|q: &mut Params, e| q.scale += e);
    check(fd, e.gradient.scale, "scale".into());
    assert_eq!(
        e.gradient.keypoint_offsets.len(),
        p.params.keypoint_offsets.len()
    );
    for k in 0..p.params.keypoint_offsets.len() {
        for c in 0..3 {
            let fd = central(&|q: &mut Params, e| q.keypoint_offsets[k][c] += e);
            check(
                fd,
                e.gradient.keypoint_offsets[k][c],
                format!("keypoint offset k={k} c={c}"),
            );
        }
    }
}

fn with_offsets(mut p: Problem, seed: u64) -> Problem {
    let mut r = rng(seed);
    p.params.keypoint_offsets = (0..p.model.n_keypoints())
        .map(|_| random_vector(&mut r, 0.01))
        .collect();
    p
}

#[test]
fn keypoint_offset_gradients_match_finite_differences() {
    let p = with_offsets(problem(3, 1), 7);
    let zero = zero_weights();
    check_gradient(
        &p,
        ObjectiveWeights {
            keypoints: 1.0,
            ..zero.clone()
        },
        "keypoints with offsets",
    );
    check_gradient(
        &p,
        ObjectiveWeights {
            keypoint_offsets: 30.0,
            bone_scale_prior: 7.0,
            ..zero.clone()
        },
        "offset prior",
    );
    check_gradient(&p, weights(), "all terms with offsets");
}

#[test]
fn estimated_offsets_pose_like_the_same_offsets_folded_into_the_model() {
    // Two paths to one number: δ as a parameter (σ RA_b δ added at evaluation) and δ folded
    // into the model's keypoint blends (c_kb += δ), on a model whose keypoints already have offsets.
    let p = with_offsets(problem(3, 2), 8);
    let mut r = rng(9);
    let own: Vec<Vector3<f64>> = (0..p.model.n_keypoints())
        .map(|_| random_vector(&mut r, 0.005))
        .collect();
    let base = p.model.with_keypoint_offsets(&own).expect("valid");
    let folded = base
        .with_keypoint_offsets(&p.params.keypoint_offsets)
        .expect("valid");
    let mut plain = p.params.clone();
    plain.keypoint_offsets.clear();
    let a = pose(&base, &p.params, PoseRequest::ALL).expect("valid");
    let b = pose(&folded, &plain, PoseRequest::ALL).expect("valid");
    let largest = a
        .keypoints
        .iter()
        .zip(&b.keypoints)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(largest < 1e-12, "keypoints differ by {largest} m");
    assert_eq!(a.vertices, b.vertices, "offsets move keypoints only");
    let moved = a
        .keypoints
        .iter()
        .zip(
            &pose(&p.model, &plain, PoseRequest::ALL)
                .expect("valid")
                .keypoints,
        )
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(
        moved > 1e-3,
        "the offsets must move the keypoints (moved {moved} m)"
    );
    fn frames(q: &Problem) -> Vec<FrameData<'_>> {
        q.keypoints
            .iter()
            .zip(&q.points)
            .map(|(k, x)| FrameData {
                keypoints_px: k,
                points: x,
            })
            .collect()
    }
    let w = ObjectiveWeights {
        keypoint_offsets: 0.0,
        bone_scale_prior: 0.0,
        ..weights()
    };
    let ea = Objective::new(&base, &p.cameras, frames(&p), w.clone())
        .expect("valid")
        .evaluate(&p.params)
        .expect("evaluates");
    let eb = Objective::new(&folded, &p.cameras, frames(&p), w)
        .expect("valid")
        .evaluate(&plain)
        .expect("evaluates");
    assert!(
        (ea.value - eb.value).abs() < 1e-9 * ea.value.abs().max(1.0),
        "{} vs {}",
        ea.value,
        eb.value
    );
    assert!(
        base.with_keypoint_offsets(&own[1..]).is_err(),
        "one offset per keypoint"
    );
}

#[test]
fn objective_gradient_matches_finite_differences_for_each_term_and_all_together() {
    let p = problem(3, 1);
    let zero = zero_weights();
    check_gradient(&p, ObjectiveWeights { keypoints: 1.0, ..zero.clone() }, "keypoints");
    check_gradient(&p, ObjectiveWeights { point_cloud: 1e4, ..zero.clone() }, "point cloud");
    check_gradient(&p, ObjectiveWeights { temporal: 2.0, ..zero.clone() }, "temporal");
    check_gradient(&p, ObjectiveWeights { rotvec_bounds: 3.0, rest_pose: 0.7, ..zero.clone() }, "rotvec penalties");
    check_gradient(&p, weights(), "all terms");
}

#[test]
fn bone_scale_bound_penalty_and_its_gradient_are_per_group() {
    let mut p = problem(2, 2);
    for j in 0..p.model.n_joints() {
        if p.model.bone_groups()[j] == Some(1) {
            p.params.bone_scales[j] = 2.3; // above the upper bound 2.0
        }
    }
    let w = ObjectiveWeights { bone_scale_bounds: 10.0, ..weights() };
    let e = objective(&p, w.clone()).evaluate(&p.params).expect("evaluates");
    assert!((e.bone_scale_bounds - 0.3).abs() < 1e-12, "one group 0.3 above its bound: {}", e.bone_scale_bounds);
    check_gradient(&p, w, "bone scale bounds");
}

#[test]
fn per_frame_terms_report_missing_data_as_zero_not_errors() {
    let p = problem(3, 3);
    let e = objective(&p, weights()).evaluate(&p.params).expect("evaluates");
    assert_eq!(e.frame_terms[1].point_cloud, 0.0, "frame 1 has an empty cloud");
    assert!(e.frame_terms[0].point_cloud > 0.0 && e.frame_terms[0].keypoints > 0.0);
    assert_eq!(e.temporal.len(), 2);
    // A camera that sees nothing at all: every observation missing.
    let mut q = problem(2, 4);
    for frame in &mut q.keypoints {
        for v in frame.iter_mut() {
            *v = f64::NAN;
        }
    }
    let e = objective(&q, weights()).evaluate(&q.params).expect("evaluates");
    assert!(e.frame_terms.iter().all(|f| f.keypoints == 0.0));
}

#[test]
fn objective_is_identical_on_one_and_two_threads() {
    let p = problem(6, 5);
    let obj = objective(&p, weights());
    let run = |n| {
        rayon::ThreadPoolBuilder::new().num_threads(n).build().expect("pool").install(|| obj.evaluate(&p.params).expect("ok"))
    };
    let (a, b) = (run(1), run(2));
    assert_eq!(a.value, b.value);
    assert_eq!(a.gradient, b.gradient);
}

#[test]
fn observations_of_the_wrong_shape_are_errors_naming_the_frame() {
    let p = problem(2, 6);
    let short = vec![0.0; 5];
    let frames = vec![FrameData { keypoints_px: &p.keypoints[0], points: &p.points[0] }, FrameData { keypoints_px: &short, points: &[] }];
    let err = Objective::new(&p.model, &p.cameras, frames, weights()).err().expect("must fail");
    assert!(err.to_string().contains("frame 1"), "{err}");
}

/// One frame of the default mouse with every joint rotated by up to `spread_rad` per axis.
fn random_mouse_pose(model: &BodyModel, r: &mut rand_chacha::ChaCha8Rng, spread_rad: f64) -> Params {
    let mut params = Params::rest(model.n_joints(), 1);
    for j in 0..model.n_joints() {
        params.rotvecs[0][j] = random_vector(r, spread_rad);
    }
    params
}

/// Frame 0's joint transforms and posed vertices, `(N, 3)` flat.
fn posed_mesh(model: &BodyModel, p: &Params) -> (armo_core::kinematics::JointTransforms, Vec<f64>) {
    let transforms = armo_core::kinematics::forward_kinematics(model, &p.bone_scales, &p.rotvecs[0]);
    let mut vertices = vec![0.0; model.n_vertices() * 3];
    armo_core::skinning::skin_vertices(model, &transforms, p.scale, &p.translations[0], &mut vertices);
    (transforms, vertices)
}

#[test]
fn cached_cloud_term_poses_only_the_cached_corners_with_the_same_bits() {
    use armo_core::kinematics::forward_kinematics;
    use armo_core::objective::point_cloud_term::{NearestTriangles, PointCloudTerm};
    use armo_core::skinning::SkinCotangentSums;

    // The default mouse (many vertices, few of them corners of the nearest triangles) and a
    // cloud near its surface; the nearest triangles are found at one pose, then the pose moves.
    let model = BodyModel::default_mouse().expect("built-in model");
    let mut r = rng(17);
    let mut params = random_mouse_pose(&model, &mut r, 0.1);
    params.translations[0] = random_vector(&mut r, 0.01);
    let (_, vertices) = posed_mesh(&model, &params);
    let n = model.n_vertices();
    let points: Vec<Vector3<f64>> = (0..150)
        .map(|_| {
            let i = r.random_range(0..n);
            Vector3::new(vertices[3 * i], vertices[3 * i + 1], vertices[3 * i + 2]) + random_vector(&mut r, 0.002)
        })
        .collect();
    let term = PointCloudTerm::default();
    let mut state = NearestTriangles::default();
    let weight = 3.5;
    term.value_and_vjp(&model, &vertices, &points, &mut state, true, weight).expect("exact search");
    for j in 0..model.n_joints() {
        params.rotvecs[0][j] += random_vector(&mut r, 0.02);
    }
    params.scale = 1.03;
    let (transforms, vertices) = posed_mesh(&model, &params);

    let mut dense_sums = SkinCotangentSums::zeros(model.n_joints());
    let mut dense_state = state.clone();
    let (dense, d_vertices) = term.value_and_vjp(&model, &vertices, &points, &mut dense_state, false, weight).expect("cached");
    dense_sums.add_vertices(&model, &d_vertices);
    let mut sums = SkinCotangentSums::zeros(model.n_joints());
    let sparse = term
        .cached_value_and_vjp(&model, &transforms, params.scale, &params.translations[0], &points, &state, weight, &mut sums)
        .expect("finite")
        .expect("the state holds one triangle per point");
    assert!(dense > 0.0);
    assert_eq!(sparse.to_bits(), dense.to_bits());
    assert_eq!(sums.rotation_sums, dense_sums.rotation_sums);
    assert_eq!(sums.translation_sums, dense_sums.translation_sums);
    assert_eq!(sums.d_translation, dense_sums.d_translation);
    // No triangles for these points (another cloud): the caller must search exactly.
    let fewer = &points[..10];
    assert!(term
        .cached_value_and_vjp(&model, &transforms, params.scale, &params.translations[0], fewer, &state, weight, &mut sums)
        .expect("no evaluation")
        .is_none());
    // A pose that is not finite is an error, as on the dense path.
    let broken = forward_kinematics(&model, &params.bone_scales, &vec![Vector3::new(f64::NAN, 0.0, 0.0); model.n_joints()]);
    let error = term
        .cached_value_and_vjp(&model, &broken, params.scale, &params.translations[0], &points, &state, weight, &mut sums)
        .expect_err("non-finite vertices");
    assert!(error.to_string().contains("non-finite coordinate"), "{error}");
}

#[test]
fn cached_evaluations_between_refreshes_match_the_term_on_the_cached_triangles() {
    // The objective between refreshes: an exact evaluation fills the cache, a moved pose is
    // evaluated on it; its gradient matches finite differences of the cached value itself
    // (the cached triangles fixed), which the sparse posing must not change.
    let p = problem(3, 8);
    let mut w = zero_weights();
    w.point_cloud = 2e4;
    let obj = objective(&p, w);
    let mut cache = obj.new_cache();
    obj.evaluate_cached(&p.params, &mut cache, true).expect("exact");
    let mut moved = p.params.clone();
    for t in 0..3 {
        moved.rotvecs[t][2] += Vector3::new(0.01, -0.02, 0.015);
    }
    let e = obj.evaluate_cached(&moved, &mut cache, false).expect("cached");
    let h = 1e-6;
    for (t, j, axis) in [(0, 2, 0), (2, 4, 1), (0, 0, 2)] {
        let mut plus = moved.clone();
        plus.rotvecs[t][j][axis] += h;
        let mut minus = moved.clone();
        minus.rotvecs[t][j][axis] -= h;
        let value = |q: &Params| obj.evaluate_cached(q, &mut cache.clone(), false).expect("cached").value;
        let fd = (value(&plus) - value(&minus)) / (2.0 * h);
        let analytic = e.gradient.rotvecs[t][j][axis];
        assert!((fd - analytic).abs() <= 1e-6 * (1.0 + fd.abs()), "frame {t} joint {j} axis {axis}: fd {fd} vs {analytic}");
    }
}

#[test]
fn a_frames_first_tree_refitted_from_the_rest_mesh_finds_the_exact_nearest_points() {
    use armo_core::objective::point_cloud_term::{NearestTriangles, PointCloudTerm};
    use armo_core::point_mesh::MeshBvh;

    // A pose far from the rest pose, so that the refitted tree suits it badly.
    let model = BodyModel::default_mouse().expect("built-in model");
    let mut r = rng(23);
    let params = random_mouse_pose(&model, &mut r, 0.5);
    let (_, vertices) = posed_mesh(&model, &params);
    let points: Vec<Vector3<f64>> = (0..300).map(|_| random_vector(&mut r, 0.04)).collect();
    let term = PointCloudTerm::default();
    let (value, _) = term.value_and_vjp(&model, &vertices, &points, &mut NearestTriangles::default(), true, 1.0).expect("exact");
    let built = MeshBvh::new(&vertices, model.faces()).expect("tree");
    let brute: f64 = points
        .iter()
        .map(|p| built.nearest_brute_force(p).expect("a face").sq_distance)
        .sum::<f64>()
        / points.len() as f64;
    assert!((value - brute).abs() <= 1e-12 * brute, "{value} vs brute force {brute}");
}

#[test]
fn a_tree_borrowed_after_another_frames_search_gives_the_bits_of_a_fresh_one() {
    use armo_core::objective::point_cloud_term::{NearestTriangles, PointCloudTerm};

    // The term's spare trees carry the pose of whichever frame used them last; a refit must
    // leave nothing of it. One term searches at pose A and then at pose B; a fresh term at pose
    // B alone; exact and cached evaluations must agree bit for bit.
    let model = BodyModel::default_mouse().expect("built-in model");
    let mut r = rng(29);
    let (_, at_a) = posed_mesh(&model, &random_mouse_pose(&model, &mut r, 0.5));
    let (_, at_b) = posed_mesh(&model, &random_mouse_pose(&model, &mut r, 0.3));
    let points: Vec<Vector3<f64>> = (0..200).map(|_| random_vector(&mut r, 0.04)).collect();
    let used = PointCloudTerm::default();
    used.value_and_vjp(&model, &at_a, &points, &mut NearestTriangles::default(), true, 1.0).expect("exact at A");
    let fresh = PointCloudTerm::default();
    let (mut state_used, mut state_fresh) = (NearestTriangles::default(), NearestTriangles::default());
    let (value_used, d_used) = used.value_and_vjp(&model, &at_b, &points, &mut state_used, true, 1.0).expect("exact at B");
    let (value_fresh, d_fresh) = fresh.value_and_vjp(&model, &at_b, &points, &mut state_fresh, true, 1.0).expect("exact at B");
    assert_eq!(value_used.to_bits(), value_fresh.to_bits());
    assert_eq!(d_used, d_fresh);
    assert_eq!(state_used.triangles_for(points.len()), state_fresh.triangles_for(points.len()));
    // Between refreshes, after the tree went back and came out again for pose A.
    used.value_and_vjp(&model, &at_a, &points, &mut NearestTriangles::default(), true, 1.0).expect("exact at A");
    let cached_used = used.value_and_vjp(&model, &at_b, &points, &mut state_used, false, 1.0).expect("cached");
    let cached_fresh = fresh.value_and_vjp(&model, &at_b, &points, &mut state_fresh, false, 1.0).expect("cached");
    assert_eq!(cached_used.0.to_bits(), cached_fresh.0.to_bits());
    assert_eq!(cached_used.1, cached_fresh.1);
}

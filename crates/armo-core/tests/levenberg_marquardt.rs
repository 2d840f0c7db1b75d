//! The Levenberg–Marquardt solver of the pose and shape stages: its Jacobians against finite
//! differences, its data gradient against the objective's, convergence to the optimum a long
//! Adam run approaches, and bounds held exactly.

mod common;

use armo_core::camera::Camera;
use armo_core::fit::layout::{LearningRates, Layout, VariableKind};
use armo_core::fit::levenberg_marquardt::jacobians::{FrameColumns, PoseJacobian};
use armo_core::fit::levenberg_marquardt::normal_equations::frame_system;
use armo_core::fit::levenberg_marquardt::stationarity::{stationarity, KinkWeights, KINK};
use armo_core::fit::levenberg_marquardt::{descent_left_at, run_lm_phase};
use armo_core::fit::phase::{projected_gradient_norm, run_phase, PhaseLimits};
use armo_core::kinematics::{forward_kinematics, masked_rotvec};
use armo_core::objective::{FrameData, Objective, ObjectiveWeights};
use armo_core::pose::{pose, PoseRequest};
use armo_core::skinning::{keypoint_positions, skin_vertices};
use armo_core::{BodyModel, Params};
use common::{look_at, random_model, random_vector, rng};
use nalgebra::Vector3;
use rand::Rng;
use std::sync::atomic::AtomicBool;

const POSE: [VariableKind; 3] = [VariableKind::Translations, VariableKind::RootRotation, VariableKind::JointRotations];
/// The shape stage's phase 1, and its phase 2 with keypoints placed.
const SHAPE_1: [VariableKind; 3] = [VariableKind::Scale, VariableKind::Translations, VariableKind::RootRotation];
const SHAPE_2: [VariableKind; 5] = [
    VariableKind::BoneScales,
    VariableKind::Translations,
    VariableKind::RootRotation,
    VariableKind::JointRotations,
    VariableKind::KeypointOffsets,
];

/// Where the Jacobian's column `c` (frame's own first, then shared) sits in the layout's packing
/// of one frame (shared first).
fn packed_index(columns: &FrameColumns, c: usize) -> usize {
    let (n, s) = (columns.len(), columns.shared.len());
    if c < n {
        s + c
    } else {
        c - n
    }
}

fn random_params(model: &BodyModel, frames: usize, seed: u64) -> Params {
    let mut r = rng(seed);
    let mut params = Params::rest(model.n_joints(), frames);
    for t in 0..frames {
        for j in 0..model.n_joints() {
            params.rotvecs[t][j] = random_vector(&mut r, 0.6);
        }
        params.translations[t] = random_vector(&mut r, 0.02);
    }
    for j in 0..model.n_joints() {
        if model.bone_groups()[j].is_some() {
            params.bone_scales[j] = 1.1;
        }
    }
    params.scale = 1.05;
    params
}

/// World positions of the keypoints (K,) (with the offsets of `p`) and of a point on each face
/// at `barycentric`.
fn points_of(model: &BodyModel, p: &Params, barycentric: [f64; 3]) -> Vec<Vector3<f64>> {
    let tr = forward_kinematics(model, &p.bone_scales, &p.rotvecs[0]);
    let mut kp = vec![0.0; model.n_keypoints() * 3];
    keypoint_positions(model, &tr, p.scale, &p.translations[0], &p.keypoint_offsets, &mut kp);
    let mut v = vec![0.0; model.n_vertices() * 3];
    skin_vertices(model, &tr, p.scale, &p.translations[0], &mut v);
    let vertex = |i: u32| Vector3::new(v[3 * i as usize], v[3 * i as usize + 1], v[3 * i as usize + 2]);
    let mut out: Vec<Vector3<f64>> = kp.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect();
    for f in model.faces() {
        out.push(vertex(f[0]) * barycentric[0] + vertex(f[1]) * barycentric[1] + vertex(f[2]) * barycentric[2]);
    }
    out
}

#[test]
fn point_jacobians_match_central_finite_differences() {
    for seed in [3, 11] {
        let model = random_model(seed);
        let mut params = random_params(&model, 1, seed + 1);
        let mut r = rng(seed + 2);
        params.keypoint_offsets = (0..model.n_keypoints()).map(|_| random_vector(&mut r, 0.01)).collect();
        let barycentric = [0.2, 0.3, 0.5];
        for kinds in [&POSE[..], &POSE[..2], &SHAPE_1[..], &SHAPE_2[..]] {
            let columns = FrameColumns::new(&model, kinds);
            let layout = Layout::new(&model, 1, kinds);
            assert_eq!(layout.len(), columns.width());
            let tr = forward_kinematics(&model, &params.bone_scales, &params.rotvecs[0]);
            let mut jac = PoseJacobian::new(&model, &tr, &params.rotvecs[0], params.scale, &columns);
            let n = columns.width();
            let mut analytic: Vec<Vec<Vector3<f64>>> = Vec::new();
            for (k, blend) in model.keypoint_blends().iter().enumerate() {
                let mut col = vec![Vector3::zeros(); n];
                jac.keypoint(k, blend, Some(&params.keypoint_offsets[k]), &mut col);
                analytic.push(col);
            }
            let direction = Vector3::new(0.3, -0.5, 0.8);
            for face in model.faces() {
                let mut col = vec![Vector3::zeros(); n];
                jac.surface_point(*face, barycentric, &mut col);
                // The projected form agrees with the full one.
                let mut along = vec![0.0; n];
                jac.surface_point_along(*face, barycentric, &direction, &mut along);
                for (a, c) in along.iter().zip(&col) {
                    assert!((a - direction.dot(c)).abs() < 1e-12 * (1.0 + c.norm()), "{a} vs {}", direction.dot(c));
                }
                analytic.push(col);
            }
            let x = layout.pack(&params);
            let h = 1e-6;
            for c in 0..n {
                let shifted = |d: f64| {
                    let mut xs = x.clone();
                    xs[packed_index(&columns, c)] += d;
                    let mut p = params.clone();
                    layout.unpack(&xs, &mut p);
                    points_of(&model, &p, barycentric)
                };
                let (plus, minus) = (shifted(h), shifted(-h));
                for (i, col) in analytic.iter().enumerate() {
                    let fd = (plus[i] - minus[i]) / (2.0 * h);
                    assert!(
                        (fd - col[c]).norm() < 1e-7 * (1.0 + fd.norm()),
                        "seed {seed}, {kinds:?}, point {i}, column {c}: fd {fd:?} vs analytic {:?}",
                        col[c]
                    );
                }
            }
        }
    }
}

struct Scene {
    model: BodyModel,
    cameras: Vec<Camera>,
    keypoints: Vec<Vec<f64>>,
    clouds: Vec<Vec<Vector3<f64>>>,
    truth: Params,
}

/// T frames of `model` seen by four cameras, keypoints with `noise_px` of noise, clouds of
/// noisy surface samples; the true pose moves smoothly.
fn scene(model: BodyModel, frames: usize, noise_px: f64, seed: u64, amplitude: f64) -> Scene {
    let mut r = rng(seed);
    let cameras: Vec<Camera> = [
        Vector3::new(0.35, 0.0, 0.12),
        Vector3::new(-0.35, 0.05, 0.12),
        Vector3::new(0.0, 0.35, 0.15),
        Vector3::new(0.05, -0.35, 0.1),
    ]
    .iter()
    .enumerate()
    .map(|(i, p)| look_at(&format!("cam{i}"), *p, [0.0; 8]))
    .collect();
    let mut truth = Params::rest(model.n_joints(), frames);
    let phase: Vec<Vector3<f64>> = (0..model.n_joints()).map(|_| random_vector(&mut r, 3.0)).collect();
    for t in 0..frames {
        for j in 0..model.n_joints() {
            let (lo, hi) = model.parts().rotvec_bounds[j];
            let s = t as f64 * 0.3;
            truth.rotvecs[t][j] = Vector3::from_fn(|c, _| {
                let mid = 0.5 * (lo[c] + hi[c]);
                let half = 0.5 * (hi[c] - lo[c]).min(6.0);
                mid + amplitude * half * (s + phase[j][c]).sin()
            });
        }
        truth.translations[t] = Vector3::new(0.002 * t as f64, 0.0, 0.0);
    }
    let posed = pose(&model, &truth, PoseRequest::ALL).expect("valid");
    let k = model.n_keypoints();
    let n = model.n_vertices();
    let mut keypoints = Vec::new();
    let mut clouds = Vec::new();
    for t in 0..frames {
        let mut frame = Vec::new();
        for cam in &cameras {
            for i in 0..k {
                let p = &posed.keypoints[(t * k + i) * 3..(t * k + i) * 3 + 3];
                let px = cam.project(&Vector3::new(p[0], p[1], p[2])).expect("in front");
                frame.extend_from_slice(&[px.x + noise_px * r.random_range(-1.0..1.0), px.y + noise_px * r.random_range(-1.0..1.0), 1.0]);
            }
        }
        keypoints.push(frame);
        clouds.push(
            (0..60)
                .map(|_| {
                    let i = r.random_range(0..n);
                    Vector3::new(posed.vertices[(t * n + i) * 3], posed.vertices[(t * n + i) * 3 + 1], posed.vertices[(t * n + i) * 3 + 2])
                        + random_vector(&mut r, 5e-4)
                })
                .collect(),
        );
    }
    Scene { model, cameras, keypoints, clouds, truth }
}

fn objective<'a>(s: &'a Scene, w: ObjectiveWeights) -> Objective<'a> {
    let frames = s.keypoints.iter().zip(&s.clouds).map(|(k, x)| FrameData { keypoints_px: k, points: x }).collect();
    Objective::new(&s.model, &s.cameras, frames, w).expect("valid objective")
}

#[test]
fn data_gradient_of_the_normal_equations_is_the_objectives() {
    let mut s = scene(random_model(5), 3, 3.0, 8, 0.3);
    // Start away from the truth, so that residuals and the robust weights are not trivial.
    let mut r = rng(9);
    let mut params = s.truth.clone();
    for t in 0..3 {
        for j in 0..s.model.n_joints() {
            params.rotvecs[t][j] += random_vector(&mut r, 0.1);
        }
    }
    s.keypoints[0][3] += 200.0; // an outlier, in the saturated part of Geman–McClure
    let w = ObjectiveWeights {
        keypoints: 1.0,
        point_cloud: 3e4,
        temporal: 0.0,
        bone_scale_bounds: 0.0,
        rotvec_bounds: 0.0,
        rest_pose: 0.0,
        geman_mcclure_scale_px: 15.0,
        keypoint_offsets: 0.0,
        bone_scale_prior: 0.0,
    };
    let obj = objective(&s, w.clone());
    let mut cache = obj.new_cache();
    params.keypoint_offsets = (0..s.model.n_keypoints()).map(|_| random_vector(&mut r, 0.005)).collect();
    let e = obj.evaluate_cached(&params, &mut cache, true).expect("evaluates");
    for kinds in [&POSE[..], &SHAPE_1[..], &SHAPE_2[..]] {
        let layout = Layout::new(&s.model, 3, kinds);
        let columns = FrameColumns::new(&s.model, kinds);
        let (n, n_shared) = (columns.len(), columns.shared.len());
        let g = layout.pack(&e.gradient);
        let mut shared = vec![0.0; n_shared];
        for t in 0..3 {
            let system = frame_system(&s.model, &s.cameras, obj.frame_data(t), &w, &params, t, 1.0 / 3.0, &columns, &cache[t])
                .expect("builds");
            for c in 0..n {
                let (mine, want) = (system.gradient[c], g[n_shared + t * n + c]);
                assert!((mine - want).abs() < 1e-9 * (1.0 + want.abs()), "{kinds:?} frame {t} column {c}: {mine} vs {want}");
            }
            for (acc, v) in shared.iter_mut().zip(&system.gradient[n..]) {
                *acc += v;
            }
            // H is symmetric positive semi-definite with a positive diagonal where data reach.
            let width = columns.width();
            for i in 0..width {
                for j in 0..width {
                    assert!((system.hessian[(i, j)] - system.hessian[(j, i)]).abs() < 1e-9 * (1.0 + system.hessian[(i, i)].abs()));
                }
                assert!(system.hessian[(i, i)] >= 0.0);
            }
        }
        // The shared variables' gradient is the sum over frames.
        for (c, (mine, want)) in shared.iter().zip(&g[..n_shared]).enumerate() {
            assert!((mine - want).abs() < 1e-9 * (1.0 + want.abs()), "{kinds:?} shared column {c}: {mine} vs {want}");
        }
    }
}

/// A start away from the truth of `s`: joint rotations halved, with noise, translations moved
/// by a few millimetres (the root rotation kept).
fn halfway_start(s: &Scene, seed: u64) -> Params {
    let mut start = s.truth.clone();
    let mut r = rng(seed);
    for t in 0..start.n_frames() {
        for j in 1..s.model.n_joints() {
            start.rotvecs[t][j] = start.rotvecs[t][j] * 0.5 + random_vector(&mut r, 0.02);
        }
        start.translations[t] += random_vector(&mut r, 0.003);
    }
    start
}

fn limits(max_iterations: usize, relative_tolerance: f64) -> PhaseLimits {
    PhaseLimits { max_iterations, relative_tolerance, window: 20, nearest_refresh_every: 1 }
}

#[test]
fn converges_to_the_optimum_that_a_long_adam_run_approaches() {
    let model = BodyModel::default_mouse().expect("the built-in model loads");
    let s = scene(model, 2, 1.5, 21, 0.15);
    let w = ObjectiveWeights::default();
    let obj = objective(&s, w).skipping_zero_weight_terms();
    let start = halfway_start(&s, 4);
    let no = AtomicBool::new(false);
    let mut lm = start.clone();
    let mut cache = obj.new_cache();
    let lm_history = run_lm_phase(&s.model, &obj, &mut lm, &POSE, &limits(100, 1e-8), "lm", &mut cache, &no).expect("runs");
    let mut adam = start.clone();
    let mut cache = obj.new_cache();
    let rates = LearningRates { translations_m: 1e-4, root_rotation_rad: 2e-3, joint_rotations_rad: 4e-3, ..Default::default() };
    run_phase(&s.model, &obj, &mut adam, &POSE, &rates, &limits(1500, 0.0), "adam", &mut cache, &no).expect("runs");
    let value = |p: &Params| obj.evaluate(p).expect("evaluates").value;
    let (v_start, v_lm, v_adam) = (value(&start), value(&lm), value(&adam));
    let last = lm_history.last().expect("iterations");
    eprintln!("start {v_start}, LM {v_lm} in {} iterations (gradient {:.3e} from {:.3e}), Adam(1500) {v_adam}",
        lm_history.len(), last.gradient_norm, lm_history[0].gradient_norm);
    assert!(lm_history.len() < 100, "LM stopped at its cap");
    assert!(v_lm <= v_adam * (1.0 + 1e-4), "LM {v_lm} above the long Adam run's {v_adam}");
    assert!(v_adam - v_lm < 0.01 * (v_start - v_lm), "the two runs do not reach the same optimum: LM {v_lm}, Adam {v_adam}");
    // The same optimum: keypoints within 0.2 mm (Adam's fixed steps leave it that close).
    let posed = |p: &Params| pose(&s.model, p, PoseRequest::ALL).expect("valid").keypoints;
    let worst = posed(&lm).iter().zip(posed(&adam)).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(worst < 2e-4, "keypoints of the LM and Adam optima differ by {worst} m");
    // The verdict: at LM's result a line search lowers L by a sliver of the phase's decrease
    // (still above this tight tolerance: LM says it stalled, and the verdict goes by it); at
    // the start one lowers it by a good share of the way.
    let tolerance = 1e-8 / 20.0 * v_lm.abs();
    eprintln!("descent left {:.3e} (tolerance {tolerance:.3e}), stalled frames {:?}", last.descent_left, last.stalled_frames);
    assert!(last.descent_left.is_finite() && last.descent_left < 1e-5 * (v_start - v_lm), "descent left at LM's result {}", last.descent_left);
    assert_eq!(last.stalled_frames, if last.descent_left > tolerance { vec![0, 1] } else { vec![] });
    assert!(lm_history[..lm_history.len() - 1].iter().all(|r| r.descent_left.is_nan() && r.stalled_frames.is_empty()));
    let from_start = descent_left_at(&s.model, &obj, &start, &POSE, &obj.new_cache()).expect("judges");
    assert!(from_start > 0.01 * (v_start - v_lm), "a line search from the start lowers L by only {from_start} of {}", v_start - v_lm);
}

#[test]
fn shape_phases_converge_to_the_optimum_that_long_adam_runs_approach() {
    let model = BodyModel::default_mouse().expect("the built-in model loads");
    let s = scene(model, 2, 1.5, 23, 0.15);
    let w = ObjectiveWeights { temporal: 0.0, ..ObjectiveWeights::default() };
    let obj = objective(&s, w).skipping_zero_weight_terms();
    // The truth's pose, a shape 8 % too small and 5 % too short overall, offsets at 0.
    let mut start = s.truth.clone();
    start.scale = 0.95;
    for (j, a) in start.bone_scales.iter_mut().enumerate() {
        if s.model.bone_groups()[j].is_some() {
            *a = 0.92;
        }
    }
    start.keypoint_offsets = vec![Vector3::zeros(); s.model.n_keypoints()];
    let no = AtomicBool::new(false);
    let value = |p: &Params| obj.evaluate(p).expect("evaluates").value;
    let rates = LearningRates { scale: 1e-3, bone_scales: 1e-3, translations_m: 1e-4, root_rotation_rad: 2e-3, joint_rotations_rad: 4e-3, keypoint_offsets_m: 1e-4 };
    let mut phase_start = start;
    for (kinds, adam_iterations) in [(&SHAPE_1[..], 800), (&SHAPE_2[..], 1500)] {
        let mut lm = phase_start.clone();
        let mut cache = obj.new_cache();
        let history = run_lm_phase(&s.model, &obj, &mut lm, kinds, &limits(100, 1e-8), "lm", &mut cache, &no).expect("runs");
        let mut adam = phase_start.clone();
        let mut cache = obj.new_cache();
        run_phase(&s.model, &obj, &mut adam, kinds, &rates, &limits(adam_iterations, 0.0), "adam", &mut cache, &no).expect("runs");
        let (v_start, v_lm, v_adam) = (value(&phase_start), value(&lm), value(&adam));
        eprintln!("{kinds:?}: start {v_start}, LM {v_lm} in {} iterations, Adam({adam_iterations}) {v_adam}", history.len());
        assert!(history.len() < 100, "LM stopped at its cap in {kinds:?}");
        assert!(v_lm <= v_adam * (1.0 + 1e-4), "{kinds:?}: LM {v_lm} above the long Adam run's {v_adam}");
        // An optimum: Adam started from it, with small steps, finds nothing lower.
        let mut polished = lm.clone();
        let mut cache = obj.new_cache();
        let small = LearningRates { scale: 1e-4, bone_scales: 1e-4, translations_m: 1e-5, root_rotation_rad: 2e-4, joint_rotations_rad: 4e-4, keypoint_offsets_m: 1e-5 };
        let polish = run_phase(&s.model, &obj, &mut polished, kinds, &small, &limits(300, 0.0), "polish", &mut cache, &no).expect("runs");
        let lowest = polish.iter().map(|h| h.value).fold(f64::INFINITY, f64::min);
        eprintln!("  Adam from the LM optimum: lowest {lowest} in {} iterations", polish.len());
        assert!(lowest > v_lm - 1e-3 * (v_start - v_lm), "{kinds:?}: Adam lowers LM's end point {v_lm} to {lowest}: not an optimum");
        // Bone scales within their bounds.
        for (j, a) in lm.bone_scales.iter().enumerate() {
            let (lo, hi) = s.model.parts().bone_scale_bounds[j];
            assert!(*a >= lo && *a <= hi, "bone scale {j} = {a} outside [{lo}, {hi}]");
        }
        phase_start = lm;
    }
}

#[test]
fn bounds_are_held_exactly_when_the_data_pull_beyond_them() {
    let model = BodyModel::default_mouse().expect("the built-in model loads");
    // The truth beyond the bounds (amplitude 1.4 of the half range): the fit presses on them.
    let s = scene(model, 3, 0.5, 5, 1.4);
    let obj = objective(&s, ObjectiveWeights::default()).skipping_zero_weight_terms();
    let mut params = Params::rest(s.model.n_joints(), 3);
    params.translations = s.truth.translations.clone();
    for t in 0..3 {
        params.rotvecs[t][0] = s.truth.rotvecs[t][0];
    }
    let mut cache = obj.new_cache();
    run_lm_phase(&s.model, &obj, &mut params, &POSE, &limits(40, 1e-3), "lm", &mut cache, &AtomicBool::new(false)).expect("runs");
    let mut at_bound = 0;
    for t in 0..3 {
        for j in 0..s.model.n_joints() {
            let (lo, hi) = s.model.parts().rotvec_bounds[j];
            for c in 0..3 {
                if !s.model.dof_masks()[j][c] {
                    continue;
                }
                let v = params.rotvecs[t][j][c];
                assert!(v >= lo[c] && v <= hi[c], "frame {t} joint {j}[{c}] = {v} outside [{}, {}]", lo[c], hi[c]);
                at_bound += usize::from(v == lo[c] || v == hi[c]);
            }
        }
    }
    assert!(at_bound > 0, "no component reached its bound: the test does not press on them");
}

#[test]
fn frames_that_nothing_couples_are_solved_apart_and_the_batch_history_is_theirs() {
    let model = BodyModel::default_mouse().expect("the built-in model loads");
    let mut s = scene(model, 3, 1.5, 31, 0.15);
    let w = ObjectiveWeights { temporal: 0.0, ..ObjectiveWeights::default() };
    let start = halfway_start(&s, 6);
    let no = AtomicBool::new(false);
    let solve = |s: &Scene| {
        let obj = objective(s, w.clone()).skipping_zero_weight_terms();
        let mut params = start.clone();
        let mut cache = obj.new_cache();
        let history = run_lm_phase(&s.model, &obj, &mut params, &POSE, &limits(200, 1e-8), "lm", &mut cache, &no).expect("runs");
        (params, history)
    };
    let (first, history) = solve(&s);
    // The batch's last record is the batch objective's at the result (exact nearest triangles:
    // every frame stopped before its cap, and a stop is judged on exact ones).
    eprintln!("{} records, L {} -> {}", history.len(), history[0].value, history.last().map_or(0.0, |h| h.value));
    assert!(history.len() < 200, "a frame stopped at the cap");
    let obj = objective(&s, w.clone()).skipping_zero_weight_terms();
    let e = obj.evaluate(&first).expect("evaluates");
    let last = history.last().expect("records");
    assert!((last.value - e.value).abs() < 1e-12 * e.value.abs(), "history ends at L = {}, the batch's L is {}", last.value, e.value);
    let temporal = e.temporal.iter().sum::<f64>() / e.temporal.len() as f64;
    assert!((last.temporal - temporal).abs() < 1e-12 * temporal, "temporal {} vs {temporal}", last.temporal);
    let layout = Layout::new(&s.model, 3, &POSE);
    let norm = projected_gradient_norm(&layout.pack(&first), &layout.pack(&e.gradient), &layout.bounds(&s.model));
    assert!((last.gradient_norm - norm).abs() < 1e-9 * norm, "gradient norm {} vs the batch's {norm}", last.gradient_norm);
    for pair in history.windows(2) {
        assert!(pair[1].value <= pair[0].value, "the batch's L rose: {} -> {}", pair[0].value, pair[1].value);
    }
    // Frame 2's labels move by a pixel: frames 0 and 1 are fitted to the same bits, frame 2 is not.
    for v in s.keypoints[2].chunks_mut(3) {
        v[0] += 1.0;
    }
    let (second, _) = solve(&s);
    for t in 0..2 {
        assert_eq!(first.rotvecs[t], second.rotvecs[t], "frame {t}'s rotations moved with frame 2's labels");
        assert_eq!(first.translations[t], second.translations[t], "frame {t}'s translation moved with frame 2's labels");
    }
    assert_ne!(first.rotvecs[2], second.rotvecs[2], "frame 2 did not follow its own labels");
}

#[test]
fn keypoint_normal_matrix_is_the_sum_over_observations_of_finite_difference_jacobians() {
    // The naive reference: H = Σ_(k, c) 2ω Jᵀ J with J = ∂(pixel of keypoint k in camera c)/∂x
    // by central differences, one observation at a time.
    let model = BodyModel::default_mouse().expect("the built-in model loads");
    let mut s = scene(model, 1, 4.0, 41, 0.3);
    let mut r = rng(12);
    let mut params = s.truth.clone();
    for j in 0..s.model.n_joints() {
        params.rotvecs[0][j] += random_vector(&mut r, 0.05);
    }
    params.keypoint_offsets = (0..s.model.n_keypoints()).map(|_| random_vector(&mut r, 0.005)).collect();
    s.keypoints[0][5] = f64::NAN; // one observation missing
    s.keypoints[0][3 * 7 + 2] = 0.4; // one with a lower confidence
    s.keypoints[0][3 * 9] += 300.0; // and an outlier
    let w = ObjectiveWeights { point_cloud: 0.0, ..ObjectiveWeights::default() };
    let obj = objective(&s, w.clone());
    let cache = obj.new_cache();
    let k_count = s.model.n_keypoints();
    for kinds in [&POSE[..], &SHAPE_2[..]] {
        let columns = FrameColumns::new(&s.model, kinds);
        let layout = Layout::new(&s.model, 1, kinds);
        let n = columns.width();
        let system = frame_system(&s.model, &s.cameras, obj.frame_data(0), &w, &params, 0, 1.0, &columns, &cache[0]).expect("builds");
        let x = layout.pack(&params);
        let keypoints_at = |c: usize, d: f64| {
            let mut xs = x.clone();
            xs[packed_index(&columns, c)] += d;
            let mut p = params.clone();
            layout.unpack(&xs, &mut p);
            let tr = forward_kinematics(&s.model, &p.bone_scales, &p.rotvecs[0]);
            let mut kp = vec![0.0; k_count * 3];
            keypoint_positions(&s.model, &tr, p.scale, &p.translations[0], &p.keypoint_offsets, &mut kp);
            kp
        };
        let h = 1e-6;
        let shifted: Vec<(Vec<f64>, Vec<f64>)> = (0..n).map(|c| (keypoints_at(c, h), keypoints_at(c, -h))).collect();
        let at = keypoints_at(0, 0.0);
        let mut naive = vec![vec![0.0; n]; n];
        for (ci, camera) in s.cameras.iter().enumerate() {
            for k in 0..k_count {
                let obs = &s.keypoints[0][(ci * k_count + k) * 3..(ci * k_count + k) * 3 + 3];
                if !(obs[0].is_finite() && obs[1].is_finite() && obs[2] > 0.0) {
                    continue;
                }
                let pixel = |kp: &[f64]| camera.project(&Vector3::new(kp[3 * k], kp[3 * k + 1], kp[3 * k + 2])).expect("in front");
                let here = pixel(&at);
                let q = (here.x - obs[0]).powi(2) + (here.y - obs[1]).powi(2);
                let omega = w.keypoints * obs[2] * armo_core::objective::robust::geman_mcclure_derivative(q, w.geman_mcclure_scale_px);
                let jac: Vec<nalgebra::Vector2<f64>> = shifted.iter().map(|(p, m)| (pixel(p) - pixel(m)) / (2.0 * h)).collect();
                for a in 0..n {
                    for b in 0..n {
                        naive[a][b] += 2.0 * omega * jac[a].dot(&jac[b]);
                    }
                }
            }
        }
        let largest = naive.iter().flatten().fold(0.0_f64, |m, v| m.max(v.abs()));
        for a in 0..n {
            for b in 0..n {
                let (mine, want) = (system.hessian[(a, b)], naive[a][b]);
                assert!((mine - want).abs() < 1e-6 * largest, "{kinds:?} H[{a}][{b}] = {mine}, the naive sum gives {want} (largest {largest})");
            }
        }
    }
}

/// The least-norm subgradient of [`stationarity`] against a naive reference: the subdifferential
/// built from the smooth terms' gradient (an objective without the rest-pose and temporal
/// terms) and the kinked terms' slopes and sets, its least element found by projected gradient
/// descent over the sets' variables.
#[test]
fn stationarity_is_the_least_norm_subgradient_at_kinks_and_bounds() {
    let s = scene(random_model(5), 4, 2.0, 31, 0.3);
    let mut r = rng(32);
    let mut params = s.truth.clone();
    for t in 0..4 {
        for j in 0..s.model.n_joints() {
            params.rotvecs[t][j] += random_vector(&mut r, 0.05);
        }
        params.translations[t] += random_vector(&mut r, 0.002);
    }
    let columns = FrameColumns::new(&s.model, &POSE);
    // Kinks: two rotation components at 0 in frames 0 and 1; frame 2 turned as frame 1 (a
    // rotation kink of transition 1); frame 3 where frame 2 is (a translation kink of 2); one
    // component of frame 3 on its upper bound, one 1e-4 rad from 0 (within KINK).
    let (j0, a0) = columns.rotations[0];
    let (j1, a1) = columns.rotations[columns.rotations.len() - 1];
    params.rotvecs[0][j0][a0] = 0.0;
    params.rotvecs[1][j1][a1] = 0.0;
    params.rotvecs[2] = params.rotvecs[1].clone();
    params.translations[3] = params.translations[2];
    let (jb, ab) = columns.rotations[2];
    params.rotvecs[3][jb][ab] = s.model.parts().rotvec_bounds[jb].1[ab];
    let (jk, ak) = columns.rotations[3];
    params.rotvecs[3][jk][ak] = 1e-4;
    // Data weak enough that the kinked terms' slopes are of the gradient's size.
    let w = ObjectiveWeights {
        keypoints: 1e-3,
        point_cloud: 30.0,
        temporal: 5.0,
        bone_scale_bounds: 0.0,
        rotvec_bounds: 0.0,
        rest_pose: 2.0,
        geman_mcclure_scale_px: 20.0,
        keypoint_offsets: 0.0,
        bone_scale_prior: 0.0,
    };
    let smooth_w = ObjectiveWeights { temporal: 0.0, rest_pose: 0.0, ..w.clone() };
    let layout = Layout::new(&s.model, 4, &POSE);
    let bounds = layout.bounds(&s.model);
    let x = layout.pack(&params);
    let full = objective(&s, w.clone()).evaluate(&params).expect("evaluates");
    let g = layout.pack(&full.gradient);
    let g_smooth = layout.pack(&objective(&s, smooth_w).evaluate(&params).expect("evaluates").gradient);
    let weights = KinkWeights { rest_pose: w.rest_pose / 4.0, temporal: w.temporal / 3.0 };
    let mine = stationarity(&s.model, &params, &columns, &x, &g, &bounds, weights);

    // The reference: base = smooth gradient + the slopes of the terms away from their kinks.
    let (n, n_t) = (columns.len(), columns.n_translations());
    let mut base = g_smooth.clone();
    let mut rest_sets = Vec::new(); // packed indices with v ∈ [−w, w]
    for t in 0..4 {
        for c in 0..columns.rotations.len() {
            let i = t * n + n_t + c;
            if x[i].abs() <= KINK {
                rest_sets.push(i);
            } else {
                base[i] += weights.rest_pose * x[i].signum();
            }
        }
    }
    let mut ball_sets = Vec::new(); // (t, packed columns within a frame) with ‖u‖ ≤ λ_time/(T−1)
    for t in 0..3 {
        let d_rot: Vec<f64> = (0..s.model.n_joints())
            .flat_map(|j| {
                let d = masked_rotvec(&s.model, j, &params.rotvecs[t + 1][j]) - masked_rotvec(&s.model, j, &params.rotvecs[t][j]);
                [d.x, d.y, d.z]
            })
            .collect();
        let rot_norm = d_rot.iter().map(|v| v * v).sum::<f64>().sqrt();
        let d_trans = params.translations[t + 1] - params.translations[t];
        let rot_cols: Vec<usize> = (n_t..n).collect();
        let rot_d: Vec<f64> = columns.rotations.iter().map(|&(j, a)| d_rot[3 * j + a]).collect();
        for (cols, d, norm) in [(rot_cols, rot_d, rot_norm), ((0..n_t).collect(), d_trans.as_slice().to_vec(), d_trans.norm())] {
            if norm <= KINK {
                ball_sets.push((t, cols));
            } else {
                for (k, &c) in cols.iter().enumerate() {
                    base[(t + 1) * n + c] += weights.temporal * d[k] / norm;
                    base[t * n + c] -= weights.temporal * d[k] / norm;
                }
            }
        }
    }
    assert!(rest_sets.len() >= 3 && ball_sets.len() == 2, "the kinks set up: {} rest, {} temporal", rest_sets.len(), ball_sets.len());
    let on_bound: Vec<usize> = (0..x.len()).filter(|&i| x[i] >= bounds[i].1 || x[i] <= bounds[i].0).collect();
    assert_eq!(on_bound.len(), 1);
    // Projected gradient descent on ½‖base + A z‖² over the sets' variables z.
    let mut v = vec![0.0; rest_sets.len()];
    let mut u: Vec<Vec<f64>> = ball_sets.iter().map(|(_, cols)| vec![0.0; cols.len()]).collect();
    let mut nb = vec![0.0; on_bound.len()];
    let total = |v: &[f64], u: &[Vec<f64>], nb: &[f64]| {
        let mut out = base.clone();
        for (&i, vi) in rest_sets.iter().zip(v) {
            out[i] += vi;
        }
        for ((t, cols), ui) in ball_sets.iter().zip(u) {
            for (&c, uc) in cols.iter().zip(ui) {
                out[(t + 1) * n + c] += uc;
                out[t * n + c] -= uc;
            }
        }
        for (&i, ni) in on_bound.iter().zip(nb) {
            out[i] += ni;
        }
        out
    };
    let rate = 0.2;
    for _ in 0..20_000 {
        let out = total(&v, &u, &nb);
        for (&i, vi) in rest_sets.iter().zip(v.iter_mut()) {
            *vi = (*vi - rate * out[i]).clamp(-weights.rest_pose, weights.rest_pose);
        }
        for ((t, cols), ui) in ball_sets.iter().zip(u.iter_mut()) {
            for (&c, uc) in cols.iter().zip(ui.iter_mut()) {
                *uc -= rate * (out[(t + 1) * n + c] - out[t * n + c]);
            }
            let norm = ui.iter().map(|a| a * a).sum::<f64>().sqrt();
            if norm > weights.temporal {
                ui.iter_mut().for_each(|a| *a *= weights.temporal / norm);
            }
        }
        for (&i, ni) in on_bound.iter().zip(nb.iter_mut()) {
            let upper = x[i] >= bounds[i].1;
            *ni -= rate * out[i];
            *ni = if upper { ni.max(0.0) } else { ni.min(0.0) };
        }
    }
    let reference = total(&v, &u, &nb);
    let norm = |a: &[f64]| a.iter().map(|b| b * b).sum::<f64>().sqrt();
    let scale = norm(&g);
    for (i, (a, b)) in mine.iter().zip(&reference).enumerate() {
        assert!((a - b).abs() < 1e-6 * scale, "component {i}: {a} vs the reference's {b} (|g| {scale})");
    }
    // The kinks matter: the plain projected gradient is larger than the least subgradient.
    let plain = projected_gradient_norm(&x, &g, &bounds);
    eprintln!("least subgradient {:.4e}, projected gradient {plain:.4e}", norm(&mine));
    assert!(norm(&mine) < 0.97 * plain, "least {} vs projected {plain}", norm(&mine));
}

//! Benchmark of posing the default mouse and of the gradient of posing, per frame.
//!
//! Run: `cargo run --release -p armo-bench --bin bench-skinning`. Prints a Markdown table of
//! microseconds per frame (median of repeats over a batch of frames), on 1 and 2 threads, and
//! the ratio between them. Forward+VJP means posing then the reverse pass, as a fit step does.

use armo_core::kinematics::{forward_kinematics, forward_kinematics_vjp};
use armo_core::pose::{pose, pose_vjp, PoseCotangents, PoseRequest};
use armo_core::skinning::{keypoint_positions, skin_vertices, SkinCotangentSums};
use armo_core::{BodyModel, Params};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

const FRAMES: usize = 2000;
const REPEATS: usize = 7;

fn random_params(model: &BodyModel, frames: usize) -> Params {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut p = Params::rest(model.n_joints(), frames);
    for t in 0..frames {
        for j in 0..model.n_joints() {
            for c in 0..3 {
                p.rotvecs[t][j][c] = rng.random_range(-0.3..0.3);
            }
        }
    }
    p
}

fn median_us_per_frame(mut run: impl FnMut()) -> f64 {
    run(); // warm up
    let mut times: Vec<f64> = (0..REPEATS)
        .map(|_| {
            let start = Instant::now();
            run();
            start.elapsed().as_secs_f64() * 1e6 / FRAMES as f64
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[REPEATS / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let model = BodyModel::default_mouse()?;
    println!(
        "default mouse: N={} vertices, F={} faces, J={} joints, K={} keypoints",
        model.n_vertices(),
        model.n_faces(),
        model.n_joints(),
        model.n_keypoints()
    );
    println!();
    let params = random_params(&model, FRAMES);
    let d_vertices = vec![0.01; FRAMES * model.n_vertices() * 3];
    let d_keypoints = vec![0.01; FRAMES * model.n_keypoints() * 3];
    let vertices_only = PoseRequest { vertices: true, joints: false, keypoints: false };
    let cases: Vec<(&str, Box<dyn Fn() + Sync>)> = vec![
        ("forward, vertices", Box::new(|| drop(pose(&model, &params, vertices_only)))),
        ("forward, keypoints alone", Box::new(|| drop(pose(&model, &params, PoseRequest::KEYPOINTS)))),
        (
            "forward+VJP, vertices",
            Box::new(|| {
                drop(pose(&model, &params, vertices_only));
                drop(pose_vjp(&model, &params, PoseCotangents { vertices: Some(&d_vertices), ..Default::default() }));
            }),
        ),
        (
            "forward+VJP, keypoints alone",
            Box::new(|| {
                drop(pose(&model, &params, PoseRequest::KEYPOINTS));
                drop(pose_vjp(&model, &params, PoseCotangents { keypoints: Some(&d_keypoints), ..Default::default() }));
            }),
        ),
    ];
    // One frame at a time through the frame-level API, as the objective uses it (one core,
    // buffers reused): the cost of one frame without batching.
    let (model, params) = (&model, &params);
    let vertex_buffer = || vec![0.0; model.n_vertices() * 3];
    let keypoint_buffer = || vec![0.0; model.n_keypoints() * 3];
    let d_frame_vertices = &vec![0.01; model.n_vertices() * 3];
    let d_frame_keypoints = &vec![0.01; model.n_keypoints() * 3];
    let frame_cases: Vec<(&str, Box<dyn FnMut(usize)>)> = vec![
        (
            "forward, vertices",
            Box::new({
                let mut vertices = vertex_buffer();
                move |t| {
                let jt = forward_kinematics(model, &params.bone_scales, &params.rotvecs[t]);
                skin_vertices(model, &jt, params.scale, &params.translations[t], &mut vertices);
            }}),
        ),
        (
            "forward, keypoints alone",
            Box::new({
                let mut keypoints = keypoint_buffer();
                move |t| {
                let jt = forward_kinematics(model, &params.bone_scales, &params.rotvecs[t]);
                keypoint_positions(model, &jt, params.scale, &params.translations[t], &[], &mut keypoints);
            }}),
        ),
        (
            "forward+VJP, vertices",
            Box::new({
                let mut vertices = vertex_buffer();
                move |t| {
                let jt = forward_kinematics(model, &params.bone_scales, &params.rotvecs[t]);
                skin_vertices(model, &jt, params.scale, &params.translations[t], &mut vertices);
                let mut sums = SkinCotangentSums::zeros(model.n_joints());
                sums.add_vertices(model, d_frame_vertices);
                let (cot, _, _) = sums.into_joint_cotangents(&jt, params.scale, None);
                drop(forward_kinematics_vjp(model, &params.rotvecs[t], &jt, cot));
            }}),
        ),
        (
            "forward+VJP, keypoints alone",
            Box::new({
                let mut keypoints = keypoint_buffer();
                move |t| {
                let jt = forward_kinematics(model, &params.bone_scales, &params.rotvecs[t]);
                keypoint_positions(model, &jt, params.scale, &params.translations[t], &[], &mut keypoints);
                let mut sums = SkinCotangentSums::zeros(model.n_joints());
                sums.add_keypoints(model, d_frame_keypoints, &[]);
                let (cot, _, _) = sums.into_joint_cotangents(&jt, params.scale, None);
                drop(forward_kinematics_vjp(model, &params.rotvecs[t], &jt, cot));
            }}),
        ),
    ];
    println!("One frame at a time (frame-level API, one core, buffers reused), median of {REPEATS} passes over {FRAMES} frames:");
    println!();
    println!("| case | µs/frame |");
    println!("| --- | ---: |");
    for (name, mut run) in frame_cases {
        let us = median_us_per_frame(|| (0..FRAMES).for_each(&mut run));
        println!("| {name} | {us:.2} |");
    }
    println!();
    println!("Batched API (`pose`, `pose_vjp` over {FRAMES} frames, outputs allocated), rayon pools of 1 and 2 threads:");
    println!();
    let pools: Vec<rayon::ThreadPool> =
        [1, 2].iter().map(|&n| rayon::ThreadPoolBuilder::new().num_threads(n).build()).collect::<Result<_, _>>()?;
    println!("| case | 1 thread (µs/frame) | 2 threads (µs/frame) | speed-up |");
    println!("| --- | ---: | ---: | ---: |");
    for (name, run) in &cases {
        let one = pools[0].install(|| median_us_per_frame(run));
        let two = pools[1].install(|| median_us_per_frame(run));
        println!("| {name} | {one:.2} | {two:.2} | {:.2}× |", one / two);
    }
    Ok(())
}

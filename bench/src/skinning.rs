//! Benchmark of posing the default mouse and of the gradient of posing, per frame.
//!
//! Run: `cargo run --release -p armo-bench --bin bench-skinning`. Prints a Markdown table of
//! microseconds per frame (median of repeats over a batch of frames), on 1 and 2 threads, and
//! the ratio between them. Forward+VJP means posing then the reverse pass, as a fit step does.

use armo_core::pose::{pose, pose_vjp, PoseCotangents, PoseRequest};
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
    let params = random_params(&model, FRAMES);
    let d_vertices = vec![0.01; FRAMES * model.n_vertices() * 3];
    let d_keypoints = vec![0.01; FRAMES * model.n_keypoints() * 3];
    let vertices_only = PoseRequest { vertices: true, joints: false, keypoints: false };
    let cases: Vec<(&str, Box<dyn Fn()>)> = vec![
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
    let pools: Vec<rayon::ThreadPool> =
        [1, 2].iter().map(|&n| rayon::ThreadPoolBuilder::new().num_threads(n).build()).collect::<Result<_, _>>()?;
    println!(
        "default mouse: N={} vertices, F={} faces, J={} joints, K={} keypoints; batch of {FRAMES} frames, median of {REPEATS}",
        model.n_vertices(),
        model.n_faces(),
        model.n_joints(),
        model.n_keypoints()
    );
    println!();
    println!("| case | 1 thread (µs/frame) | 2 threads (µs/frame) | speed-up |");
    println!("| --- | ---: | ---: | ---: |");
    for (name, run) in &cases {
        let one = pools[0].install(|| median_us_per_frame(run));
        let two = pools[1].install(|| median_us_per_frame(run));
        println!("| {name} | {one:.2} | {two:.2} | {:.2}× |", one / two);
    }
    Ok(())
}

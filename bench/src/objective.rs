//! Benchmark of one evaluation of the objective and its gradient (the inner loop of the fit)
//! on the default mouse: 8 cameras × 14 keypoints and a 400-point cloud per frame.
//!
//! Run: `cargo run --release -p armo-bench --bin bench-objective`. Prints µs per frame for an
//! exact evaluation without earlier nearest triangles (the first search of a frame), an exact
//! one that starts from the last nearest triangles (as the fit's refreshes do), a cached one
//! (closest points on the last nearest triangles) and one without the cloud, on one thread.

use armo_core::camera::Camera;
use armo_core::objective::{FrameData, Objective, ObjectiveWeights};
use armo_core::pose::{pose, PoseRequest};
use armo_core::{BodyModel, Params};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

const FRAMES: usize = 64;
const POINTS: usize = 400;
const REPEATS: usize = 9;

fn camera_looking_at_origin(name: &str, position: Vector3<f64>) -> Result<Camera, armo_core::ArmoError> {
    let z = (-position).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let k = Matrix3::new(400.0, 0.0, 320.0, 0.0, 400.0, 240.0, 0.0, 0.0, 1.0);
    Camera::new(name, [640, 480], &k, [0.0; 8], &r, &(-(r * position)))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let model = BodyModel::default_mouse()?;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let cameras: Vec<Camera> = (0..8)
        .map(|c| {
            let azimuth = c as f64 * std::f64::consts::TAU / 8.0;
            camera_looking_at_origin(&format!("cam{c}"), Vector3::new(0.3 * azimuth.cos(), 0.3 * azimuth.sin(), 0.12))
        })
        .collect::<Result<_, _>>()?;
    let mut truth = Params::rest(model.n_joints(), FRAMES);
    for frame in truth.rotvecs.iter_mut() {
        for (j, r) in frame.iter_mut().enumerate() {
            if j > 0 {
                *r = Vector3::new(rng.random_range(-0.2..0.2), rng.random_range(-0.2..0.2), rng.random_range(-0.2..0.2));
            }
        }
    }
    let posed = pose(&model, &truth, PoseRequest::ALL)?;
    let (n, k) = (model.n_vertices(), model.n_keypoints());
    let keypoints: Vec<Vec<f64>> = (0..FRAMES)
        .map(|t| {
            let mut obs = Vec::new();
            for cam in &cameras {
                for i in 0..k {
                    let p = &posed.keypoints[(t * k + i) * 3..(t * k + i) * 3 + 3];
                    let px = cam.project(&Vector3::new(p[0], p[1], p[2])).map_or([f64::NAN; 2], |q| [q.x, q.y]);
                    obs.extend_from_slice(&[px[0] + 1.0, px[1] - 1.0, 0.9]);
                }
            }
            obs
        })
        .collect();
    let clouds: Vec<Vec<Vector3<f64>>> = (0..FRAMES)
        .map(|t| {
            (0..POINTS)
                .map(|_| {
                    let i = rng.random_range(0..n);
                    let v = &posed.vertices[(t * n + i) * 3..(t * n + i) * 3 + 3];
                    Vector3::new(v[0], v[1], v[2] + 5e-4)
                })
                .collect()
        })
        .collect();
    let frames: Vec<FrameData<'_>> =
        keypoints.iter().zip(&clouds).map(|(kp, pts)| FrameData { keypoints_px: kp, points: pts }).collect();
    let no_cloud: Vec<FrameData<'_>> = keypoints.iter().map(|kp| FrameData { keypoints_px: kp, points: &[] }).collect();
    let weights = ObjectiveWeights::default();
    let objective = Objective::new(&model, &cameras, frames, weights.clone())?;
    let keypoints_only = Objective::new(&model, &cameras, no_cloud, weights)?;
    let mut params = truth.clone();
    params.rotvecs.iter_mut().for_each(|f| f[3].y += 0.05);

    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let time = |f: &mut dyn FnMut()| {
        f();
        let mut us: Vec<f64> = (0..REPEATS)
            .map(|_| {
                let start = Instant::now();
                f();
                start.elapsed().as_secs_f64() * 1e6 / FRAMES as f64
            })
            .collect();
        us.sort_by(f64::total_cmp);
        us[REPEATS / 2]
    };
    let mut cache = objective.new_cache();
    let (first, exact, cached, without) = pool.install(|| {
        let first = time(&mut || drop(objective.evaluate(&params)));
        let exact = time(&mut || drop(objective.evaluate_cached(&params, &mut cache, true)));
        let cached = time(&mut || drop(objective.evaluate_cached(&params, &mut cache, false)));
        let without = time(&mut || drop(keypoints_only.evaluate(&params)));
        (first, exact, cached, without)
    });
    println!("objective + gradient, default mouse, 8 cameras × {k} keypoints, {POINTS} cloud points per frame, 1 thread, {FRAMES} frames, median of {REPEATS}:");
    println!();
    println!("| evaluation | µs/frame | evaluations/s (one frame) |");
    println!("| --- | ---: | ---: |");
    for (name, us) in [("exact, no earlier triangles (first search)", first), ("exact (tree search)", exact), ("cached nearest triangles", cached), ("keypoints only (no cloud)", without)] {
        println!("| {name} | {us:.1} | {:.0} |", 1e6 / us);
    }
    println!();
    println!("with a refresh every 10 iterations: {:.1} µs per frame-iteration", (exact + 9.0 * cached) / 10.0);
    Ok(())
}

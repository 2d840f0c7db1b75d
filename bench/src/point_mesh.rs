//! Benchmark of the exact point-to-mesh queries and of the z-buffer rasterizer.
//!
//! Run: `cargo run --release -p armo-bench --bin bench-point-mesh`. Prints a Markdown table of
//! microseconds (median of repeats), on 1 and 2 threads: building and refitting the BVH per
//! frame, the exact query and the cached requery per point, the loss with its gradient per
//! frame, and rendering a 640×480 depth image, all on a sphere-like mesh of 3,600 triangles
//! (1,802 vertices, the size of the mouse) and a cloud of 500 points near its surface.

use armo_core::shapes::uv_sphere;
use armo_core::point_mesh::{MeshBvh, NearestSearch};
use armo_core::rasterizer::{rasterize, rasterize_into, RasterCamera, RasterOptions};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

const REPEATS: usize = 15;
const POINTS: usize = 500;
const RADIUS_M: f64 = 0.02;


/// Median wall time of `run`, µs, divided by `per`.
fn median_us(per: usize, mut run: impl FnMut()) -> f64 {
    run(); // warm up
    let mut times: Vec<f64> = (0..REPEATS)
        .map(|_| {
            let start = Instant::now();
            run();
            start.elapsed().as_secs_f64() * 1e6 / per as f64
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[REPEATS / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (vertices, faces) = uv_sphere(nalgebra::Vector3::zeros(), RADIUS_M, 31, 60);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    // Cloud: points within ±3 mm of the surface, on its +z half (a camera sees one side).
    let mut points = Vec::with_capacity(3 * POINTS);
    while points.len() < 3 * POINTS {
        let d = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(0.0..1.0f64)];
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if norm > 1e-3 && norm <= 1.0 {
            let r = RADIUS_M + rng.random_range(-0.003..0.003);
            points.extend(d.map(|x| x / norm * r));
        }
    }
    // A second pose: every vertex moved by up to 0.5 mm (one optimizer step).
    let moved: Vec<f64> = vertices.iter().map(|x| x + rng.random_range(-5e-4..5e-4)).collect();
    let mesh = MeshBvh::new(&vertices, &faces)?;
    let triangles: Vec<u32> = mesh.query(&points)?.iter().map(|n| n.triangle).collect();
    let mut moved_mesh = mesh.clone();
    moved_mesh.update_vertices(&moved)?;

    let camera = RasterCamera { fx: 600.0, fy: 600.0, cx: 319.5, cy: 239.5, width: 640, height: 480 };
    let in_camera: Vec<f64> = vertices.chunks(3).flat_map(|p| [p[0], p[1], p[2] + 0.1]).collect();
    let (big_sphere, big_faces) = uv_sphere(nalgebra::Vector3::zeros(), 0.05, 31, 60);
    let big_in_camera: Vec<f64> = big_sphere.chunks(3).flat_map(|p| [p[0], p[1], p[2] + 0.09]).collect();
    let options = RasterOptions::default();
    let silhouette_px = |v: &[f64], f: &[[u32; 3]]| -> Result<usize, armo_core::ArmoError> {
        Ok(rasterize(v, f, None, &camera, &options)?.mask.iter().filter(|&&m| m).count())
    };
    let small_px = silhouette_px(&in_camera, &faces)?;
    let big_px = silhouette_px(&big_in_camera, &big_faces)?;

    let mut reused = rasterize(&[], &[], None, &camera, &options)?;
    let mut refit_mesh = mesh.clone();
    let mut frame = 0usize;
    type Case<'a> = (String, Box<dyn FnMut() + Send + 'a>);
    let mut cases: Vec<Case> = vec![
        ("BVH build (µs/frame)".into(), Box::new(|| drop(MeshBvh::new(&vertices, &faces)))),
        (
            "BVH refit (µs/frame)".into(),
            Box::new(|| {
                frame += 1;
                let v = if frame & 1 == 0 { &vertices } else { &moved };
                drop(refit_mesh.update_vertices(v));
            }),
        ),
        ("exact query, BVH (µs/point)".into(), Box::new(|| drop(moved_mesh.query(&points)))),
        ("cached requery (µs/point)".into(), Box::new(|| drop(moved_mesh.requery_cached(&points, &triangles)))),
        (
            format!("loss + VJP, exact, {POINTS} points (µs/frame)"),
            Box::new(|| drop(moved_mesh.point_cloud_loss_and_vjp(&points, NearestSearch::Exact))),
        ),
        (
            format!("loss + VJP, cached, {POINTS} points (µs/frame)"),
            Box::new(|| drop(moved_mesh.point_cloud_loss_and_vjp(&points, NearestSearch::Cached(&triangles)))),
        ),
        ("render 640×480, no faces: fixed cost (µs/image)".into(), Box::new(|| drop(rasterize(&[], &[], None, &camera, &options)))),
        (
            format!("render 640×480, {small_px} px covered (µs/image)"),
            Box::new(|| drop(rasterize(&in_camera, &faces, None, &camera, &options))),
        ),
        (
            format!("render 640×480, {big_px} px covered (µs/image)"),
            Box::new(|| drop(rasterize(&big_in_camera, &big_faces, None, &camera, &options))),
        ),
        (
            format!("render into reused buffers, {small_px} px covered (µs/image)"),
            Box::new(|| drop(rasterize_into(&in_camera, &faces, None, &camera, &options, &mut reused))),
        ),
    ];
    let per = [1, 1, POINTS, POINTS, 1, 1, 1, 1, 1, 1];
    let pools: Vec<rayon::ThreadPool> =
        [1, 2].iter().map(|&n| rayon::ThreadPoolBuilder::new().num_threads(n).build()).collect::<Result<_, _>>()?;
    println!(
        "sphere: N={} vertices, F={} faces, radius {} mm; cloud of {POINTS} points within ±3 mm of the surface; median of {REPEATS}",
        vertices.len() / 3,
        faces.len(),
        RADIUS_M * 1e3
    );
    println!();
    println!("| case | 1 thread | 2 threads | speed-up |");
    println!("| --- | ---: | ---: | ---: |");
    for ((name, run), per) in cases.iter_mut().zip(per) {
        let one = pools[0].install(|| median_us(per, &mut *run));
        let two = pools[1].install(|| median_us(per, &mut *run));
        println!("| {name} | {one:.3} | {two:.3} | {:.2}× |", one / two);
    }
    Ok(())
}

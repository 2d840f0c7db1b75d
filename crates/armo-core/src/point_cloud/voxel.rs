//! Voxel-grid downsampling to a bounded number of points (definition in the module docs of
//! [`super`]).

use super::check_cloud;
use crate::error::{ArmoError, Result};
use rayon::prelude::*;

/// Most voxel growth steps before giving up (unreachable for finite clouds: after enough
/// growth every point shares one voxel).
const MAX_GROWTH_STEPS: usize = 200;

/// The downsampled cloud.
#[derive(Clone, Debug, PartialEq)]
pub struct VoxelGrid {
    /// `(M, 3)` flat: the centroid of each occupied voxel, metres, ordered by voxel
    /// `(x, y, z)` index lexicographically.
    pub centroids: Vec<f64>,
    /// `(M,)` points per voxel.
    pub counts: Vec<usize>,
    /// The voxel edge actually used, metres (≥ the one asked for; larger when grown to meet
    /// `max_points`).
    pub voxel_m: f64,
}

/// Averages the points in each voxel of edge `voxel_m`, growing the voxel until at most
/// `max_points` remain (see the module docs of [`super`]).
///
/// # Shapes
/// - `points`: `(P, 3)` flat, metres
/// - returns `M ≤ max_points` centroids (`M ≤ P`)
///
/// # Errors
/// [`ArmoError::Shape`] for a bad `points` length; [`ArmoError::Value`] for a non-finite
/// coordinate, a `voxel_m` that is not positive and finite, or `max_points` = 0 with points.
pub fn voxel_downsample(points: &[f64], voxel_m: f64, max_points: Option<usize>) -> Result<VoxelGrid> {
    let n = check_cloud("points", points)?;
    if !(voxel_m.is_finite() && voxel_m > 0.0) {
        return Err(ArmoError::Value(format!("voxel_m must be positive and finite, got {voxel_m}")));
    }
    if max_points == Some(0) && n > 0 {
        return Err(ArmoError::Value("max_points must be at least 1".into()));
    }
    if n == 0 {
        return Ok(VoxelGrid { centroids: Vec::new(), counts: Vec::new(), voxel_m });
    }
    let mut origin = [f64::INFINITY; 3];
    for p in points.chunks_exact(3) {
        for a in 0..3 {
            origin[a] = origin[a].min(p[a]);
        }
    }
    let mut edge = voxel_m;
    for _ in 0..MAX_GROWTH_STEPS {
        let grid = grid_at(points, origin, edge)?;
        let occupied = grid.counts.len();
        match max_points {
            Some(m) if occupied > m => {
                edge *= ((occupied as f64) / (m as f64)).sqrt().max(1.05);
            }
            _ => return Ok(grid),
        }
    }
    Err(ArmoError::Value(format!("voxel growth did not reach max_points = {max_points:?} points")))
}

/// One voxel grid of edge `edge` anchored at `origin`.
fn grid_at(points: &[f64], origin: [f64; 3], edge: f64) -> Result<VoxelGrid> {
    let mut keyed: Vec<([i64; 3], u32)> = points
        .par_chunks(3 * 1024)
        .enumerate()
        .flat_map_iter(|(c, chunk)| {
            chunk.chunks_exact(3).enumerate().map(move |(j, p)| {
                let key = [0, 1, 2].map(|a| ((p[a] - origin[a]) / edge).floor() as i64);
                (key, (c * 1024 + j) as u32)
            })
        })
        .collect();
    if keyed.iter().any(|(k, _)| k.iter().any(|&v| !(0..i64::MAX / 4).contains(&v))) {
        return Err(ArmoError::Value(format!("voxel_m = {edge} is too small for the cloud's extent")));
    }
    // (key, index) pairs are unique: an unstable sort is deterministic
    keyed.par_sort_unstable();
    let mut centroids = Vec::new();
    let mut counts = Vec::new();
    let mut start = 0;
    while start < keyed.len() {
        let key = keyed[start].0;
        let mut end = start;
        let mut sum = [0.0f64; 3];
        while end < keyed.len() && keyed[end].0 == key {
            let i = keyed[end].1 as usize;
            for a in 0..3 {
                sum[a] += points[3 * i + a];
            }
            end += 1;
        }
        let count = end - start;
        centroids.extend(sum.map(|s| s / count as f64));
        counts.push(count);
        start = end;
    }
    Ok(VoxelGrid { centroids, counts, voxel_m: edge })
}

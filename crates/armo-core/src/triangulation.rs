//! Confidence-weighted, outlier-robust triangulation of points seen by several cameras.
//!
//! One point, seen in C views with pixels `y_c` and confidences `w_c` (a view is *missing*
//! where its pixel is NaN or `w_c ≤ 0` or not finite), is triangulated in three steps:
//!
//! 1. **Linear candidates.** Each usable pixel is undistorted to normalized coordinates
//!    `(x_c, y_c)` ([`Camera::undistort_normalized`], as `cv2.undistortPoints`); with
//!    `P_c = [R_c | t_c]` the two DLT equations of a view, `x_c P_c³·X̃ − P_c¹·X̃ = 0` and
//!    `y_c P_c³·X̃ − P_c²·X̃ = 0` (`X̃ = (X, 1)`, `Pⁱ` the i-th row), each scaled to a unit
//!    row and weighted by `w_c`, are solved in least squares for `X` (3×3 normal equations).
//! 2. **Robust selection.** The candidate from all usable views is kept if every view
//!    reprojects within `threshold_px`. Otherwise every pair of usable views gives a candidate
//!    (an exhaustive, hence deterministic, RANSAC), scored by the truncated cost
//!    `Σ_c w_c min(e_c², τ²)` (MSAC, `e_c` the reprojection error in pixels, `τ = threshold_px`,
//!    `e_c = ∞` behind the camera); the best one's views with `e_c ≤ τ` are the inliers.
//! 3. **Refinement.** Damped Gauss–Newton (Levenberg–Marquardt) on
//!    `Σ_{c ∈ inliers} w_c ‖Π_c(X) − y_c‖²` with [`Camera::project_with_jacobian`]; the inliers
//!    are then re-selected at the refined point and the refinement repeated until they settle
//!    (at most three rounds).
//!
//! With exactly two usable views both are used (no outlier can be told apart). Fewer than two
//! usable views give no point.

use crate::camera::Camera;
use crate::error::{ArmoError, Result};
use nalgebra::{Matrix3, Vector2, Vector3};
use rayon::prelude::*;

/// Settings of [`triangulate_point`] and [`triangulate_frames`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriangulationOptions {
    /// A view whose reprojection error exceeds this (pixels) is an outlier.
    pub threshold_px: f64,
    /// Most Gauss–Newton steps per refinement round.
    pub max_iterations: usize,
}

impl Default for TriangulationOptions {
    fn default() -> Self {
        Self { threshold_px: 15.0, max_iterations: 20 }
    }
}

impl TriangulationOptions {
    /// Checks that the threshold is finite and positive.
    pub fn validate(&self) -> Result<()> {
        if !(self.threshold_px.is_finite() && self.threshold_px > 0.0) {
            return Err(ArmoError::Value(format!(
                "threshold_px must be finite and positive (pixels), got {}",
                self.threshold_px
            )));
        }
        Ok(())
    }
}

/// A triangulated point.
#[derive(Clone, Debug, PartialEq)]
pub struct TriangulatedPoint {
    /// The point, metres, world frame.
    pub point: Vector3<f64>,
    /// `(C,)` reprojection error of each view, pixels; NaN for a missing view.
    pub reprojection_errors_px: Vec<f64>,
    /// `(C,)` whether each view was used for the point (an inlier).
    pub inliers: Vec<bool>,
}

/// One usable view of a point.
struct View<'a> {
    index: usize,
    camera: &'a Camera,
    pixel: Vector2<f64>,
    weight: f64,
    /// The two unit-norm DLT rows `(a, b)` with `a·X = b`.
    rows: [(Vector3<f64>, f64); 2],
}

impl<'a> View<'a> {
    fn new(index: usize, camera: &'a Camera, pixel: Vector2<f64>, weight: f64) -> Option<Self> {
        let n = camera.undistort_normalized(&pixel)?;
        let r = &camera.rotation_camera_from_world;
        let t = &camera.translation_camera_from_world_m;
        let row = |coordinate: f64, i: usize| {
            let a: Vector3<f64> = (r.row(2) * coordinate - r.row(i)).transpose();
            let b = -(coordinate * t.z - t[i]);
            let norm = (a.norm_squared() + b * b).sqrt();
            (a / norm, b / norm)
        };
        Some(Self { index, camera, pixel, weight, rows: [row(n.x, 0), row(n.y, 1)] })
    }

    /// Reprojection error in pixels, `∞` behind the camera.
    fn error_px(&self, point: &Vector3<f64>) -> f64 {
        self.camera.project(point).map_or(f64::INFINITY, |p| (p - self.pixel).norm())
    }
}

/// The weighted linear (DLT) point of some views, `None` if degenerate.
fn linear_point(views: &[&View<'_>]) -> Option<Vector3<f64>> {
    let mut normal = Matrix3::zeros();
    let mut rhs = Vector3::zeros();
    for view in views {
        for (a, b) in &view.rows {
            normal += a * a.transpose() * view.weight;
            rhs += a * (b * view.weight);
        }
    }
    let point = normal.cholesky()?.solve(&rhs);
    point.iter().all(|v| v.is_finite()).then_some(point)
}

/// `Σ w_c e_c²` over `views`, `∞` if a view sees the point behind it.
fn weighted_cost(views: &[&View<'_>], point: &Vector3<f64>) -> f64 {
    views.iter().map(|v| v.weight * v.error_px(point).powi(2)).sum()
}

/// Levenberg–Marquardt on the weighted reprojection error of `views`, from `start`.
fn refine(views: &[&View<'_>], start: Vector3<f64>, max_iterations: usize) -> Vector3<f64> {
    let mut point = start;
    let mut cost = weighted_cost(views, &point);
    if !cost.is_finite() {
        return point;
    }
    let mut damping = 1e-6;
    for _ in 0..max_iterations {
        let mut h = Matrix3::zeros();
        let mut g = Vector3::zeros();
        for view in views {
            let Some((pixel, jacobian)) = view.camera.project_with_jacobian(&point) else { return point };
            let residual = pixel - view.pixel;
            h += jacobian.transpose() * jacobian * view.weight;
            g += jacobian.transpose() * residual * view.weight;
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut damped = h;
            for i in 0..3 {
                damped[(i, i)] *= 1.0 + damping;
            }
            let Some(step) = damped.cholesky().map(|c| c.solve(&-g)) else { break };
            let candidate = point + step;
            let candidate_cost = weighted_cost(views, &candidate);
            if candidate_cost <= cost {
                let converged = step.norm() <= 1e-13 * (1.0 + point.norm()) || cost - candidate_cost <= 1e-15 * cost;
                point = candidate;
                cost = candidate_cost;
                damping = (damping * 0.1).max(1e-9);
                improved = !converged;
                break;
            }
            damping *= 10.0;
        }
        if !improved {
            break;
        }
    }
    point
}

/// Triangulates one point from its pixels `(C,)` and confidences `(C,)` in `cameras` `(C,)`.
///
/// Returns `None` with fewer than two usable views (module docs) or when they are degenerate
/// (parallel rays). Panics if the three slices differ in length (a bug of the caller).
pub fn triangulate_point(
    cameras: &[Camera],
    pixels: &[Vector2<f64>],
    confidences: &[f64],
    options: &TriangulationOptions,
) -> Option<TriangulatedPoint> {
    assert!(cameras.len() == pixels.len() && pixels.len() == confidences.len(), "one pixel and confidence per camera");
    let views: Vec<View<'_>> = (0..cameras.len())
        .filter(|&c| confidences[c].is_finite() && confidences[c] > 0.0)
        .filter_map(|c| View::new(c, &cameras[c], pixels[c], confidences[c]))
        .collect();
    if views.len() < 2 {
        return None;
    }
    let all: Vec<&View<'_>> = views.iter().collect();
    let tau = options.threshold_px;
    let inliers_at = |point: &Vector3<f64>| -> Vec<&View<'_>> {
        views.iter().filter(|v| v.error_px(point) <= tau).collect()
    };

    let mut point = linear_point(&all).filter(|p| all.iter().all(|v| v.error_px(p).is_finite()));
    let mut inliers = all.clone();
    let all_agree = point.as_ref().is_some_and(|p| inliers_at(p).len() == views.len());
    if !all_agree && views.len() > 2 {
        let mut best: Option<(f64, Vector3<f64>)> = None;
        for i in 0..views.len() {
            for j in i + 1..views.len() {
                let Some(candidate) = linear_point(&[&views[i], &views[j]]) else { continue };
                if !(views[i].error_px(&candidate).is_finite() && views[j].error_px(&candidate).is_finite()) {
                    continue;
                }
                let score: f64 = views.iter().map(|v| v.weight * v.error_px(&candidate).powi(2).min(tau * tau)).sum();
                if best.is_none_or(|(s, _)| score < s) {
                    best = Some((score, candidate));
                }
            }
        }
        let (_, candidate) = best?;
        point = Some(candidate);
        inliers = inliers_at(&candidate);
        if inliers.len() < 2 {
            let mut by_error: Vec<&View<'_>> = views.iter().collect();
            by_error.sort_by(|a, b| a.error_px(&candidate).total_cmp(&b.error_px(&candidate)));
            inliers = by_error[..2].to_vec();
        }
    }
    let mut point = point?;

    for _ in 0..3 {
        point = refine(&inliers, point, options.max_iterations);
        if views.len() == 2 {
            break;
        }
        let next = inliers_at(&point);
        let same = next.len() == inliers.len() && next.iter().zip(&inliers).all(|(a, b)| a.index == b.index);
        if same || next.len() < 2 {
            break;
        }
        inliers = next;
    }

    let mut reprojection_errors_px = vec![f64::NAN; cameras.len()];
    for view in &views {
        reprojection_errors_px[view.index] = view.error_px(&point);
    }
    let mut used = vec![false; cameras.len()];
    for view in &inliers {
        used[view.index] = true;
    }
    point.iter().all(|v| v.is_finite()).then_some(TriangulatedPoint { point, reprojection_errors_px, inliers: used })
}

/// Triangulated keypoints of many frames, flat row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriangulatedFrames {
    /// `(T, K, 3)` metres, world frame; NaN where a point could not be triangulated.
    pub points: Vec<f64>,
    /// `(T, C, K)` pixels; NaN for missing views and untriangulated points.
    pub reprojection_errors_px: Vec<f64>,
    /// `(T, C, K)` whether each view was used.
    pub inliers: Vec<bool>,
}

/// Triangulates every keypoint of every frame, in parallel over frames (rayon, current pool;
/// the result does not depend on the number of threads).
///
/// # Shapes
/// - `cameras`: `(C,)`
/// - `observations`: `(T, C, K, 3)` flat row-major: pixel x, pixel y, confidence
/// - returns `(T, K, 3)` points, `(T, C, K)` errors and inliers ([`TriangulatedFrames`])
pub fn triangulate_frames(
    cameras: &[Camera],
    observations: &[f64],
    n_frames: usize,
    n_keypoints: usize,
    options: &TriangulationOptions,
) -> Result<TriangulatedFrames> {
    options.validate()?;
    let c = cameras.len();
    if c == 0 {
        return Err(ArmoError::Shape("triangulation needs at least one camera, got none".into()));
    }
    let k = n_keypoints;
    if observations.len() != n_frames * c * k * 3 {
        return Err(ArmoError::Shape(format!(
            "observations hold {} values, expected (T, C, K, 3) = ({n_frames}, {c}, {k}, 3) = {}",
            observations.len(),
            n_frames * c * k * 3
        )));
    }
    let per_frame: Vec<(Vec<f64>, Vec<f64>, Vec<bool>)> = (0..n_frames)
        .into_par_iter()
        .map(|t| {
            let frame = &observations[t * c * k * 3..(t + 1) * c * k * 3];
            let mut points = vec![f64::NAN; k * 3];
            let mut errors = vec![f64::NAN; c * k];
            let mut inliers = vec![false; c * k];
            let mut pixels = vec![Vector2::zeros(); c];
            let mut confidences = vec![0.0; c];
            for kk in 0..k {
                for cc in 0..c {
                    let o = &frame[(cc * k + kk) * 3..(cc * k + kk) * 3 + 3];
                    pixels[cc] = Vector2::new(o[0], o[1]);
                    confidences[cc] = o[2];
                }
                if let Some(result) = triangulate_point(cameras, &pixels, &confidences, options) {
                    points[kk * 3..kk * 3 + 3].copy_from_slice(result.point.as_slice());
                    for cc in 0..c {
                        errors[cc * k + kk] = result.reprojection_errors_px[cc];
                        inliers[cc * k + kk] = result.inliers[cc];
                    }
                }
            }
            (points, errors, inliers)
        })
        .collect();
    let mut out = TriangulatedFrames {
        points: Vec::with_capacity(n_frames * k * 3),
        reprojection_errors_px: Vec::with_capacity(n_frames * c * k),
        inliers: Vec::with_capacity(n_frames * c * k),
    };
    for (points, errors, inliers) in per_frame {
        out.points.extend(points);
        out.reprojection_errors_px.extend(errors);
        out.inliers.extend(inliers);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::tests::random_camera;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn rig(rng: &mut ChaCha8Rng, n: usize) -> Vec<Camera> {
        (0..n).map(|c| random_camera(rng, c, 1.0)).collect()
    }

    fn observe(cameras: &[Camera], point: &Vector3<f64>) -> Vec<Vector2<f64>> {
        cameras.iter().map(|c| c.project(point).expect("in front")).collect()
    }

    fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
        // Box–Muller.
        let u: f64 = rng.random_range(1e-12..1.0);
        let v: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }

    #[test]
    fn noiseless_observations_are_recovered_exactly() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let cameras = rig(&mut rng, 6);
        for _ in 0..50 {
            let truth = Vector3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05));
            let pixels = observe(&cameras, &truth);
            let result = triangulate_point(&cameras, &pixels, &[1.0; 6], &TriangulationOptions::default()).expect("point");
            assert!((result.point - truth).norm() < 1e-10, "{:?} vs {truth:?}", result.point);
            assert!(result.inliers.iter().all(|&b| b));
            assert!(result.reprojection_errors_px.iter().all(|&e| e < 1e-7));
        }
    }

    #[test]
    fn two_views_suffice_and_fewer_give_none() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let cameras = rig(&mut rng, 4);
        let truth = Vector3::new(0.01, -0.02, 0.03);
        let pixels = observe(&cameras, &truth);
        let options = TriangulationOptions::default();
        let result = triangulate_point(&cameras, &pixels, &[0.0, 0.9, f64::NAN, 0.5], &options).expect("two views");
        assert!((result.point - truth).norm() < 1e-10);
        assert_eq!(result.inliers, vec![false, true, false, true]);
        assert!(result.reprojection_errors_px[0].is_nan() && result.reprojection_errors_px[2].is_nan());
        assert!(triangulate_point(&cameras, &pixels, &[0.0, 0.9, -1.0, 0.0], &options).is_none());
        let mut nan_pixels = pixels.clone();
        nan_pixels[1] = Vector2::new(f64::NAN, 3.0);
        assert!(triangulate_point(&cameras, &nan_pixels, &[0.0, 0.9, 0.0, 0.5], &options).is_none());
    }

    #[test]
    fn one_gross_outlier_among_eight_views_is_rejected() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let cameras = rig(&mut rng, 8);
        let options = TriangulationOptions { threshold_px: 10.0, ..Default::default() };
        for trial in 0..30 {
            let truth = Vector3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05));
            let mut pixels = observe(&cameras, &truth);
            for p in &mut pixels {
                *p += Vector2::new(gaussian(&mut rng), gaussian(&mut rng)) * 0.5;
            }
            let bad = trial % 8;
            pixels[bad] += Vector2::new(rng.random_range(60.0..200.0), rng.random_range(-200.0..-60.0));
            let result = triangulate_point(&cameras, &pixels, &[1.0; 8], &options).expect("point");
            assert!(!result.inliers[bad], "trial {trial}: outlier view {bad} kept");
            assert_eq!(result.inliers.iter().filter(|&&b| b).count(), 7, "trial {trial}");
            assert!((result.point - truth).norm() < 1e-3, "trial {trial}: off by {:e} m", (result.point - truth).norm());
            assert!(result.reprojection_errors_px[bad] > 50.0);
        }
    }

    #[test]
    fn batched_triangulation_matches_single_points_and_ignores_thread_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let cameras = rig(&mut rng, 5);
        let (t, k, c) = (7, 3, 5);
        let mut observations = vec![0.0; t * c * k * 3];
        for tt in 0..t {
            for kk in 0..k {
                let truth = Vector3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05));
                for (cc, camera) in cameras.iter().enumerate() {
                    let p = camera.project(&truth).expect("in front");
                    let i = ((tt * c + cc) * k + kk) * 3;
                    observations[i..i + 3].copy_from_slice(&[p.x + gaussian(&mut rng), p.y + gaussian(&mut rng), rng.random_range(0.2..1.0)]);
                }
            }
        }
        // Frame 0, keypoint 0: only one view left → NaN.
        for cc in 1..c {
            observations[(cc * k) * 3 + 2] = 0.0;
        }
        let options = TriangulationOptions::default();
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
        let serial = one.install(|| triangulate_frames(&cameras, &observations, t, k, &options)).expect("ok");
        let parallel = triangulate_frames(&cameras, &observations, t, k, &options).expect("ok");
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&serial.points), bits(&parallel.points));
        assert_eq!(bits(&serial.reprojection_errors_px), bits(&parallel.reprojection_errors_px));
        assert_eq!(serial.inliers, parallel.inliers);
        assert!(serial.points[..3].iter().all(|v| v.is_nan()));
        assert!(serial.points[3..].iter().all(|v| v.is_finite()));
        let kk = 2;
        let tt = 4;
        let pixels: Vec<_> = (0..c).map(|cc| {
            let i = ((tt * c + cc) * k + kk) * 3;
            Vector2::new(observations[i], observations[i + 1])
        }).collect();
        let confidences: Vec<_> = (0..c).map(|cc| observations[((tt * c + cc) * k + kk) * 3 + 2]).collect();
        let single = triangulate_point(&cameras, &pixels, &confidences, &options).expect("point");
        assert_eq!(&serial.points[(tt * k + kk) * 3..(tt * k + kk) * 3 + 3], single.point.as_slice());
        assert!(triangulate_frames(&cameras, &observations[1..], t, k, &options).is_err());
        assert!(triangulate_frames(&cameras, &observations, t, k, &TriangulationOptions { threshold_px: f64::NAN, ..options }).is_err());
    }
}

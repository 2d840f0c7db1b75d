//! `armo._native.project_points` and `armo._native.triangulate`: cameras arrive as stacked
//! parameter arrays (Python's `armo.CameraGroup` owns the camera objects).
//!
//! Camera arguments, C cameras:
//! - `names`: `(C,)` str
//! - `image_sizes_px`: `(C, 2)` width, height, pixels
//! - `matrices`: `(C, 3, 3)` intrinsic matrices `[[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`
//! - `distortions`: `(C, 8)` `k1, k2, p1, p2, k3, k4, k5, k6`
//! - `rotvecs_camera_from_world`: `(C, 3)` radians
//! - `translations_camera_from_world_m`: `(C, 3)` metres

use crate::arrays::{flat, to_numpy, vectors};
use crate::error::{IntoPyResult, to_py_err};
use crate::threads::run_with_threads;
use armo_core::camera::Camera;
use armo_core::triangulation::{triangulate_frames, TriangulationOptions};
use armo_core::ArmoError;
use nalgebra::{Matrix3, Vector3};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArrayDyn};
use pyo3::prelude::*;
use rayon::prelude::*;

/// The stacked camera parameters of the module docs, passed from Python as one tuple
/// (`armo.CameraGroup._arrays()`).
#[derive(FromPyObject)]
pub(crate) struct CameraArrays<'py>(
    Vec<String>,
    PyReadonlyArrayDyn<'py, f64>,
    PyReadonlyArrayDyn<'py, f64>,
    PyReadonlyArrayDyn<'py, f64>,
    PyReadonlyArrayDyn<'py, f64>,
    PyReadonlyArrayDyn<'py, f64>,
);

impl CameraArrays<'_> {
    /// Builds and validates the cameras (module docs).
    pub(crate) fn cameras(&self) -> PyResult<Vec<Camera>> {
        let CameraArrays(names, image_sizes_px, matrices, distortions, rotvecs, translations) = self;
        let c = names.len();
        let (_, sizes) = flat("image_sizes_px", image_sizes_px, &[Some(c), Some(2)])?;
        let (_, k) = flat("matrices", matrices, &[Some(c), Some(3), Some(3)])?;
        let (_, d) = flat("distortions", distortions, &[Some(c), Some(8)])?;
        let (_, r) = flat("rotvecs_camera_from_world", rotvecs, &[Some(c), Some(3)])?;
        let (_, t) = flat("translations_camera_from_world_m", translations, &[Some(c), Some(3)])?;
        let (rotvecs, translations) = (vectors(&r), vectors(&t));
        names
            .iter()
            .enumerate()
            .map(|(i, name)| {
                let size = [sizes[2 * i], sizes[2 * i + 1]];
                if size.iter().any(|&s| !(s.is_finite() && s >= 1.0 && s.fract() == 0.0 && s <= f64::from(u32::MAX))) {
                    return Err(to_py_err(ArmoError::Value(format!(
                        "camera {name:?}: image_size_px must be two positive integers (width, height), got {size:?}"
                    ))));
                }
                let matrix = Matrix3::from_row_slice(&k[9 * i..9 * i + 9]);
                let mut distortion = [0.0; 8];
                distortion.copy_from_slice(&d[8 * i..8 * i + 8]);
                Camera::from_rotvec(name.clone(), [size[0] as u32, size[1] as u32], &matrix, distortion, &rotvecs[i], &translations[i])
                    .into_py_result()
            })
            .collect()
    }
}

/// Projects world points `(P, 3)` (metres) into every camera: `(C, P, 2)` pixels, NaN where a
/// point is behind a camera.
#[pyfunction]
#[pyo3(signature = (cameras, points, *, n_threads=None))]
#[allow(clippy::too_many_arguments)]
pub fn project_points<'py>(
    py: Python<'py>,
    cameras: CameraArrays<'py>,
    points: PyReadonlyArrayDyn<'py, f64>,
    n_threads: Option<i64>,
) -> PyResult<Bound<'py, PyAny>> {
    crate::guard::guarded(|| {
        let cameras = cameras.cameras()?;
        let (shape, values) = flat("points", &points, &[None, Some(3)])?;
        let points = vectors(&values);
        let n_points = shape[0];
        let pixels = py.detach(|| {
            run_with_threads(n_threads, || {
                cameras
                    .par_iter()
                    .flat_map_iter(|camera| {
                        points.iter().flat_map(move |p: &Vector3<f64>| {
                            camera.project(p).map_or([f64::NAN; 2], |q| [q.x, q.y])
                        })
                    })
                    .collect::<Vec<f64>>()
            })
        })?;
        to_numpy(py, pixels, &[cameras.len(), n_points, 2])
    })
}

/// Triangulates observations `(T, C, K, 3)` (pixel x, pixel y, confidence; NaN or confidence
/// ≤ 0: missing): returns points `(T, K, 3)` metres (NaN where fewer than two views agree),
/// reprojection errors `(T, C, K)` pixels (NaN for missing views) and inliers `(T, C, K)` bool.
#[pyfunction]
#[pyo3(signature = (cameras, observations, *, threshold_px, n_threads=None))]
#[allow(clippy::too_many_arguments)]
pub fn triangulate<'py>(
    py: Python<'py>,
    cameras: CameraArrays<'py>,
    observations: PyReadonlyArrayDyn<'py, f64>,
    threshold_px: f64,
    n_threads: Option<i64>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    crate::guard::guarded(|| {
        let cameras = cameras.cameras()?;
        let c = cameras.len();
        let (shape, values) = flat("observations", &observations, &[None, Some(c), None, Some(3)])?;
        let (t, k) = (shape[0], shape[2]);
        let options = TriangulationOptions { threshold_px, ..Default::default() };
        let result = py
            .detach(|| run_with_threads(n_threads, || triangulate_frames(&cameras, &values, t, k, &options)))?
            .into_py_result()?;
        let inliers = PyArray1::from_vec(py, result.inliers).reshape(vec![t, c, k])?.into_any();
        Ok((
            to_numpy(py, result.points, &[t, k, 3])?,
            to_numpy(py, result.reprojection_errors_px, &[t, c, k])?,
            inliers,
        ))
    })
}

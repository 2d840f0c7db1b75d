//! `armo._native` point-cloud functions: k-NN, statistical outliers, box crop, voxel grid
//! (core `armo_core::point_cloud`; GIL released, optional thread count).

use crate::arrays::{flat, to_numpy};
use crate::error::IntoPyResult;
use crate::threads::run_with_threads;
use armo_core::point_cloud::{self as core, OutlierOptions};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArrayDyn};
use pyo3::prelude::*;

fn indices_to_numpy<'py>(py: Python<'py>, indices: Vec<usize>, shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    let wide: Vec<i64> = indices.into_iter().map(|i| i as i64).collect();
    Ok(PyArray1::from_vec(py, wide).reshape(shape.to_vec())?.into_any())
}

/// The `k` nearest of `points` (P, 3) to each of `queries` (Q, 3): `(indices (Q, k) int64,
/// distances_m (Q, k) float64)`, nearest first, ties by smaller index; k capped at P.
#[pyfunction]
#[pyo3(signature = (points, queries, k, *, n_threads=None))]
pub fn knn<'py>(
    py: Python<'py>,
    points: PyReadonlyArrayDyn<'py, f64>,
    queries: PyReadonlyArrayDyn<'py, f64>,
    k: usize,
    n_threads: Option<i64>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    crate::guard::guarded(|| {
        let (_, points) = flat("points", &points, &[None, Some(3)])?;
        let (_, queries) = flat("queries", &queries, &[None, Some(3)])?;
        let result = py
            .detach(|| run_with_threads(n_threads, || core::KdTree::new(&points).and_then(|t| t.knn(&queries, k))))?
            .into_py_result()?;
        let q = queries.len() / 3;
        let distances: Vec<f64> = result.sq_distances.iter().map(|d| d.sqrt()).collect();
        Ok((indices_to_numpy(py, result.indices, &[q, result.k])?, to_numpy(py, distances, &[q, result.k])?))
    })
}

/// Mean distance (metres) from each point of (P, 3) to its `k` nearest other points: (P,).
#[pyfunction]
#[pyo3(signature = (points, k, *, n_threads=None))]
pub fn mean_neighbour_distances<'py>(
    py: Python<'py>,
    points: PyReadonlyArrayDyn<'py, f64>,
    k: usize,
    n_threads: Option<i64>,
) -> PyResult<Bound<'py, PyAny>> {
    crate::guard::guarded(|| {
        let (_, points) = flat("points", &points, &[None, Some(3)])?;
        let means = py.detach(|| run_with_threads(n_threads, || core::mean_neighbour_distances(&points, k)))?.into_py_result()?;
        let n = means.len();
        to_numpy(py, means, &[n])
    })
}

/// Indices (ascending, int64) of the points of (P, 3) kept by statistical outlier removal:
/// mean k-NN distance ≤ mean + std_ratio·std of the cloud, and ≤ max_mean_distance_m.
#[pyfunction]
#[pyo3(signature = (points, *, k=20, std_ratio=Some(2.0), max_mean_distance_m=None, n_threads=None))]
pub fn statistical_outlier_inliers<'py>(
    py: Python<'py>,
    points: PyReadonlyArrayDyn<'py, f64>,
    k: usize,
    std_ratio: Option<f64>,
    max_mean_distance_m: Option<f64>,
    n_threads: Option<i64>,
) -> PyResult<Bound<'py, PyAny>> {
    crate::guard::guarded(|| {
        let (_, points) = flat("points", &points, &[None, Some(3)])?;
        let options = OutlierOptions { k, std_ratio, max_mean_distance_m };
        let kept = py.detach(|| run_with_threads(n_threads, || core::statistical_outlier_inliers(&points, &options)))?.into_py_result()?;
        let n = kept.len();
        indices_to_numpy(py, kept, &[n])
    })
}

/// Indices (ascending, int64) of the points of (P, 3) inside the closed box [min_m, max_m].
#[pyfunction]
pub fn crop_box<'py>(
    py: Python<'py>,
    points: PyReadonlyArrayDyn<'py, f64>,
    min_m: [f64; 3],
    max_m: [f64; 3],
) -> PyResult<Bound<'py, PyAny>> {
    crate::guard::guarded(|| {
        let (_, points) = flat("points", &points, &[None, Some(3)])?;
        let kept = py.detach(|| core::crop_box(&points, min_m, max_m)).into_py_result()?;
        let n = kept.len();
        indices_to_numpy(py, kept, &[n])
    })
}

/// Voxel-grid centroids of (P, 3): `(centroids (M, 3) float64, counts (M,) int64, voxel_m used)`,
/// the voxel grown until M ≤ max_points.
#[pyfunction]
#[pyo3(signature = (points, voxel_m, *, max_points=None, n_threads=None))]
pub fn voxel_downsample<'py>(
    py: Python<'py>,
    points: PyReadonlyArrayDyn<'py, f64>,
    voxel_m: f64,
    max_points: Option<usize>,
    n_threads: Option<i64>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>, f64)> {
    crate::guard::guarded(|| {
        let (_, points) = flat("points", &points, &[None, Some(3)])?;
        let grid = py.detach(|| run_with_threads(n_threads, || core::voxel_downsample(&points, voxel_m, max_points)))?.into_py_result()?;
        let m = grid.counts.len();
        Ok((to_numpy(py, grid.centroids, &[m, 3])?, indices_to_numpy(py, grid.counts, &[m])?, grid.voxel_m))
    })
}

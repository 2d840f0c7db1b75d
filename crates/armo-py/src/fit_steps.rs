//! The steps of the fit one by one (`fit_shape`, `fit_pose_batch`, `join_frames`, ...), for
//! callers that commit each batch as it finishes (the results store) or ship batches elsewhere.
//! They give the same numbers as `armo._native.fit`, which runs them in one call.

use crate::arrays::{flat, flatten, to_numpy, vectors};
use crate::camera::CameraArrays;
use crate::error::{to_py_err, IntoPyResult};
use crate::fitting::{clouds_from, fit_options_from, history_list, params_dict};
use crate::model::{params_from_arrays, Model};
use crate::threads::run_with_threads;
use armo_core::fit::{self, ShapeStage};
use armo_core::{ArmoError, Params};
use numpy::PyReadonlyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A flag that stops a running step at its next iteration (set from any thread).
#[pyclass(frozen, module = "armo._native", name = "CancelToken")]
#[derive(Default)]
pub struct CancelToken {
    flag: Arc<AtomicBool>,
}

#[pymethods]
impl CancelToken {
    #[new]
    fn new() -> Self {
        Self::default()
    }
    /// Asks every step holding this token to stop.
    fn cancel(&self) {
        self.flag.store(true, Ordering::Relaxed);
    }
    /// Whether `cancel` was called.
    #[getter]
    fn cancelled(&self) -> bool {
        self.flag.load(Ordering::Relaxed)
    }
}

fn flag_of(cancel: &Option<Py<CancelToken>>) -> Arc<AtomicBool> {
    cancel.as_ref().map_or_else(Default::default, |c| c.get().flag.clone())
}

/// The frames of the shape stage: `count` of `0..n_frames`, seeded, sorted.
#[pyfunction]
pub fn shape_frame_subset(n_frames: usize, count: usize, seed: u64) -> Vec<usize> {
    fit::shape_frame_subset(n_frames, count, seed)
}

/// The pose batches `(core_start, core_end, extended_start, extended_end)` of a session.
#[pyfunction]
pub fn pose_batches(n_frames: usize, batch_size: usize, overlap: usize) -> PyResult<Vec<(usize, usize, usize, usize)>> {
    crate::guard::guarded(|| {
        if batch_size == 0 {
            return Err(to_py_err(ArmoError::Value("batch_size must be at least 1".into())));
        }
        Ok(fit::batches(n_frames, batch_size, overlap))
    })
}

fn shape_stage_dict<'py>(py: Python<'py>, stage: &ShapeStage) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("initial", params_dict(py, &stage.initial)?)?;
    d.set_item("shape", params_dict(py, &stage.shape)?)?;
    d.set_item("shape_frames", stage.shape_frames.clone())?;
    d.set_item("mean_pose", to_numpy(py, flatten(&stage.mean_pose), &[stage.mean_pose.len(), 3])?)?;
    d.set_item("history", history_list(py, &stage.history)?)?;
    d.set_item("seconds", stage.seconds.to_vec())?;
    Ok(d)
}

/// Initialisation and shape stage. `keypoints` (T, C, K, 3) of every frame; `shape_points` the
/// clouds of the frames `shape_frame_subset(T, shape_frames, seed)`, in that order.
#[pyfunction]
#[pyo3(signature = (model, cameras, keypoints, shape_points, options, cancel=None))]
pub fn fit_shape<'py>(
    py: Python<'py>,
    model: &Model,
    cameras: CameraArrays<'py>,
    keypoints: PyReadonlyArrayDyn<'py, f64>,
    shape_points: &Bound<'py, PyList>,
    options: &Bound<'py, PyDict>,
    cancel: Option<Py<CancelToken>>,
) -> PyResult<Bound<'py, PyDict>> {
    crate::guard::guarded(|| {
        let cameras = cameras.cameras()?;
        let m = model.inner.clone();
        let (shape, kp) = flat("keypoints", &keypoints, &[None, Some(cameras.len()), Some(m.n_keypoints()), Some(3)])?;
        let clouds = clouds_from(shape_points)?;
        let (options, n_threads) = fit_options_from(options)?;
        let flag = flag_of(&cancel);
        let stage = py.detach(|| run_with_threads(n_threads, || fit::fit_shape(&m, &cameras, &kp, shape[0], &clouds, &options, &flag)))?;
        shape_stage_dict(py, &stage.into_py_result()?)
    })
}

/// One pose batch from its warm start (`pose_warm_start`). `keypoints` (T', C, K, 3) and
/// `points` (T' clouds) of the batch's extended range; returns `{"params", "history"}`.
#[pyfunction]
#[pyo3(signature = (model, cameras, keypoints, points, warm_start, options, batch, first_frame, cancel=None))]
#[allow(clippy::too_many_arguments)]
pub fn fit_pose_batch<'py>(
    py: Python<'py>,
    model: &Model,
    cameras: CameraArrays<'py>,
    keypoints: PyReadonlyArrayDyn<'py, f64>,
    points: &Bound<'py, PyList>,
    warm_start: &Bound<'py, PyDict>,
    options: &Bound<'py, PyDict>,
    batch: usize,
    first_frame: usize,
    cancel: Option<Py<CancelToken>>,
) -> PyResult<Bound<'py, PyDict>> {
    crate::guard::guarded(|| {
        let cameras = cameras.cameras()?;
        let m = model.inner.clone();
        let (_, kp) = flat("keypoints", &keypoints, &[None, Some(cameras.len()), Some(m.n_keypoints()), Some(3)])?;
        let clouds = clouds_from(points)?;
        let start = params_from_dict(&m, warm_start)?;
        let (options, n_threads) = fit_options_from(options)?;
        let flag = flag_of(&cancel);
        let result = py.detach(|| {
            run_with_threads(n_threads, || fit::fit_pose_batch(&m, &cameras, &kp, &clouds, start, &options, batch, first_frame, &flag))
        })?;
        let (params, history) = result.into_py_result()?;
        let d = PyDict::new(py);
        d.set_item("params", params_dict(py, &params)?)?;
        d.set_item("history", history_list(py, &history)?)?;
        Ok(d)
    })
}

fn params_from_dict(model: &armo_core::BodyModel, d: &Bound<'_, PyDict>) -> PyResult<Params> {
    let get = |key: &str| -> PyResult<Bound<'_, PyAny>> {
        d.get_item(key)?.ok_or_else(|| to_py_err(ArmoError::Value(format!("params lack {key}"))))
    };
    let bone_scales: PyReadonlyArrayDyn<'_, f64> = get("bone_scales")?.extract()?;
    let rotvecs: PyReadonlyArrayDyn<'_, f64> = get("rotvecs")?.extract()?;
    let translations: PyReadonlyArrayDyn<'_, f64> = get("translations")?.extract()?;
    let scale: f64 = get("scale")?.extract()?;
    params_from_arrays(model, &bone_scales, &rotvecs, &translations, scale)
}

/// The warm start of a batch: `{"bone_scales", "rotvecs", "translations", "scale"}` from the
/// shape, the mean pose (J, 3) and the initial roots (T', 3) and translations (T', 3).
#[pyfunction]
pub fn pose_warm_start<'py>(
    py: Python<'py>,
    bone_scales: PyReadonlyArrayDyn<'py, f64>,
    scale: f64,
    mean_pose: PyReadonlyArrayDyn<'py, f64>,
    initial_root_rotvecs: PyReadonlyArrayDyn<'py, f64>,
    initial_translations: PyReadonlyArrayDyn<'py, f64>,
) -> PyResult<Bound<'py, PyDict>> {
    crate::guard::guarded(|| {
        let (_, alpha) = flat("bone_scales", &bone_scales, &[None])?;
        let (_, mean) = flat("mean_pose", &mean_pose, &[Some(alpha.len()), Some(3)])?;
        let (shape, roots) = flat("initial_root_rotvecs", &initial_root_rotvecs, &[None, Some(3)])?;
        let (_, gammas) = flat("initial_translations", &initial_translations, &[Some(shape[0]), Some(3)])?;
        let start = fit::pose_warm_start(&alpha, scale, &vectors(&mean), &vectors(&roots), &vectors(&gammas));
        params_dict(py, &start)
    })
}

/// Joined `(rotvecs (T', J, 3), translations (T', 3))` of frames `start..end` from the batches'
/// solutions: `fitted[b]` is `(rotvecs, translations)` over batch b's extended range, or None.
#[pyfunction]
#[allow(clippy::type_complexity)]
pub fn join_frames<'py>(
    py: Python<'py>,
    ranges: Vec<(usize, usize, usize, usize)>,
    fitted: Vec<Option<(PyReadonlyArrayDyn<'py, f64>, PyReadonlyArrayDyn<'py, f64>)>>,
    start: usize,
    end: usize,
    bone_scales: PyReadonlyArrayDyn<'py, f64>,
    scale: f64,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    crate::guard::guarded(|| {
        let (_, alpha) = flat("bone_scales", &bone_scales, &[None])?;
        let j = alpha.len();
        let mut solutions = Vec::with_capacity(fitted.len());
        for (b, entry) in fitted.iter().enumerate() {
            solutions.push(match entry {
                None => None,
                Some((rotvecs, translations)) => {
                    let (shape, theta) = flat(&format!("fitted[{b}] rotvecs"), rotvecs, &[None, Some(j), Some(3)])?;
                    let (_, gamma) = flat(&format!("fitted[{b}] translations"), translations, &[Some(shape[0]), Some(3)])?;
                    Some(Params {
                        bone_scales: alpha.clone(),
                        rotvecs: theta.chunks_exact(j * 3).map(vectors).collect(),
                        translations: vectors(&gamma),
                        scale,
                    })
                }
            });
        }
        let refs: Vec<Option<&Params>> = solutions.iter().map(Option::as_ref).collect();
        let joined = fit::join_frames(&ranges, &refs, start, end, &alpha, scale).into_py_result()?;
        let t = joined.n_frames();
        Ok((
            to_numpy(py, joined.rotvecs.iter().flat_map(|f| flatten(f)).collect(), &[t, j, 3])?,
            to_numpy(py, flatten(&joined.translations), &[t, 3])?,
        ))
    })
}

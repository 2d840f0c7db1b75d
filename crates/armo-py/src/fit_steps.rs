//! The steps of the fit one by one (`fit_shape`, `fit_pose_batch`, `join_frames`, ...), for
//! callers that commit each batch as it finishes (the results store) or ship batches elsewhere.
//! They give the same numbers as `armo._native.fit`, which runs them in one call.

use crate::arrays::{flat, flatten, to_numpy, vectors};
use crate::camera::CameraArrays;
use crate::error::{to_py_err, IntoPyResult};
use crate::fitting::{clouds_from, fit_options_from, history_list, params_dict};
use crate::model::{params_from_arrays, Model};
use crate::threads::run_with_threads;
use armo_core::fit::init::RootParams;
use armo_core::fit::{self, InitialRoots, ShapeStage};
use armo_core::{ArmoError, Params};
use nalgebra::Vector3;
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

fn initial_roots_dict<'py>(py: Python<'py>, roots: &InitialRoots) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let t = roots.n_frames();
    d.set_item("root_rotvecs", to_numpy(py, flatten(&roots.root_rotvecs), &[t, 3])?)?;
    d.set_item("translations", to_numpy(py, flatten(&roots.translations), &[t, 3])?)?;
    d.set_item("scale", roots.scale)?;
    Ok(d)
}

fn shape_stage_dict<'py>(py: Python<'py>, stage: &ShapeStage) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("initial", initial_roots_dict(py, &stage.initial)?)?;
    d.set_item("shape", params_dict(py, &stage.shape)?)?;
    d.set_item(
        "keypoint_offsets",
        crate::fitting::offsets_array(py, &stage.shape.keypoint_offsets)?,
    )?;
    d.set_item("shape_frames", stage.shape_frames.clone())?;
    d.set_item("mean_pose", to_numpy(py, flatten(&stage.mean_pose), &[stage.mean_pose.len(), 3])?)?;
    d.set_item("history", history_list(py, &stage.history)?)?;
    d.set_item("seconds", stage.seconds.to_vec())?;
    Ok(d)
}

/// The initialisation's first part, on any range of frames: each frame's root from its
/// triangulated keypoints `(T', C, K, 3)`. Returns `{"root_rotvecs" (T', 3), "scales" (T',),
/// "translations" (T', 3)}`, NaN in every value of a frame that could not be aligned.
#[pyfunction]
pub fn initial_frame_roots<'py>(
    py: Python<'py>,
    model: &Model,
    cameras: CameraArrays<'py>,
    keypoints: PyReadonlyArrayDyn<'py, f64>,
    options: &Bound<'py, PyDict>,
) -> PyResult<Bound<'py, PyDict>> {
    crate::guard::guarded(|| {
        let cameras = cameras.cameras()?;
        let m = model.inner.clone();
        let (shape, kp) = flat("keypoints", &keypoints, &[None, Some(cameras.len()), Some(m.n_keypoints()), Some(3)])?;
        let (options, n_threads) = fit_options_from(options)?;
        options.validate().into_py_result()?;
        let roots = py.detach(|| run_with_threads(n_threads, || fit::frame_roots(&m, &cameras, &kp, shape[0], &options.triangulation)))?;
        let roots = roots.into_py_result()?;
        let none = (Vector3::repeat(f64::NAN), f64::NAN, Vector3::repeat(f64::NAN));
        let (thetas, rest): (Vec<Vector3<f64>>, Vec<(f64, Vector3<f64>)>) =
            roots.iter().map(|r| r.unwrap_or(none)).map(|(theta, sigma, gamma)| (theta, (sigma, gamma))).unzip();
        let (scales, gammas): (Vec<f64>, Vec<Vector3<f64>>) = rest.into_iter().unzip();
        let d = PyDict::new(py);
        d.set_item("root_rotvecs", to_numpy(py, flatten(&thetas), &[roots.len(), 3])?)?;
        d.set_item("scales", to_numpy(py, scales, &[roots.len()])?)?;
        d.set_item("translations", to_numpy(py, flatten(&gammas), &[roots.len(), 3])?)?;
        Ok(d)
    })
}

/// The initialisation's second part: every frame's `initial_frame_roots` (concatenated) →
/// `{"root_rotvecs" (T, 3), "translations" (T, 3), "scale"}` (σ the median; unaligned frames
/// take the nearest aligned frame's root).
#[pyfunction]
pub fn initial_roots<'py>(
    py: Python<'py>,
    root_rotvecs: PyReadonlyArrayDyn<'py, f64>,
    scales: PyReadonlyArrayDyn<'py, f64>,
    translations: PyReadonlyArrayDyn<'py, f64>,
) -> PyResult<Bound<'py, PyDict>> {
    crate::guard::guarded(|| {
        let (shape, thetas) = flat("root_rotvecs", &root_rotvecs, &[None, Some(3)])?;
        let (_, sigmas) = flat("scales", &scales, &[Some(shape[0])])?;
        let (_, gammas) = flat("translations", &translations, &[Some(shape[0]), Some(3)])?;
        let per_frame: Vec<Option<RootParams>> = vectors(&thetas)
            .into_iter()
            .zip(sigmas)
            .zip(vectors(&gammas))
            .map(|((theta, sigma), gamma)| sigma.is_finite().then_some((theta, sigma, gamma)))
            .collect();
        initial_roots_dict(py, &fit::initial_roots(&per_frame).into_py_result()?)
    })
}

/// The shape stage from an initialisation (`initial_roots`' dict, T frames), given the
/// keypoints `(S, C, K, 3)` and clouds of the frames `shape_frame_subset(T, shape_frames, seed)`
/// only, in that order.
#[pyfunction]
#[pyo3(signature = (model, cameras, initial, shape_keypoints, shape_points, options, cancel=None))]
#[allow(clippy::too_many_arguments)]
pub fn fit_shape<'py>(
    py: Python<'py>,
    model: &Model,
    cameras: CameraArrays<'py>,
    initial: &Bound<'py, PyDict>,
    shape_keypoints: PyReadonlyArrayDyn<'py, f64>,
    shape_points: &Bound<'py, PyList>,
    options: &Bound<'py, PyDict>,
    cancel: Option<Py<CancelToken>>,
) -> PyResult<Bound<'py, PyDict>> {
    crate::guard::guarded(|| {
        let cameras = cameras.cameras()?;
        let m = model.inner.clone();
        let (_, kp) = flat("shape_keypoints", &shape_keypoints, &[None, Some(cameras.len()), Some(m.n_keypoints()), Some(3)])?;
        let initial = initial_roots_from_dict(initial)?;
        let clouds = clouds_from(shape_points)?;
        let (options, n_threads) = fit_options_from(options)?;
        let flag = flag_of(&cancel);
        let stage =
            py.detach(|| run_with_threads(n_threads, || fit::fit_shape_from(&m, &cameras, initial, &kp, &clouds, &options, &flag)))?;
        shape_stage_dict(py, &stage.into_py_result()?)
    })
}

fn initial_roots_from_dict(d: &Bound<'_, PyDict>) -> PyResult<InitialRoots> {
    let get = |key: &str| -> PyResult<Bound<'_, PyAny>> {
        d.get_item(key)?.ok_or_else(|| to_py_err(ArmoError::Value(format!("the initialisation lacks {key}"))))
    };
    let thetas: PyReadonlyArrayDyn<'_, f64> = get("root_rotvecs")?.extract()?;
    let gammas: PyReadonlyArrayDyn<'_, f64> = get("translations")?.extract()?;
    let (shape, thetas) = flat("root_rotvecs", &thetas, &[None, Some(3)])?;
    let (_, gammas) = flat("translations", &gammas, &[Some(shape[0]), Some(3)])?;
    let scale: f64 = get("scale")?.extract()?;
    if !(scale.is_finite() && scale > 0.0) {
        return Err(to_py_err(ArmoError::Value(format!("the initialisation's scale must be finite and > 0, got {scale}"))));
    }
    Ok(InitialRoots { root_rotvecs: vectors(&thetas), translations: vectors(&gammas), scale })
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
                        keypoint_offsets: Vec::new(),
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

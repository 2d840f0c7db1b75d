//! `armo._native.Objective` and `armo._native.fit`: the objective and the fit of the core.
//!
//! Cameras arrive as the stacked arrays of [`crate::camera`] (one tuple); options as a dict whose keys are
//! exactly the fields that `armo.FitOptions` sends (an unknown or missing key is an error, so
//! the two sides cannot drift apart silently).

use crate::arrays::{flat, flatten, to_numpy, vectors};
use crate::camera::CameraArrays;
use crate::error::{to_py_err, IntoPyResult};
use crate::model::Model;
use crate::threads::run_with_threads;
use armo_core::camera::Camera;
use armo_core::fit::layout::LearningRates;
use armo_core::fit::phase::PhaseLimits;
use armo_core::fit::{fit_cancellable as core_fit, FitOptions, Progress, Session, Solver};
use armo_core::objective::point_cloud_term::NearestTriangles;
use armo_core::objective::{FrameData, FrameTerms, Objective as CoreObjective, ObjectiveWeights};
use armo_core::triangulation::TriangulationOptions;
use armo_core::{ArmoError, BodyModel, Params};
use nalgebra::Vector3;
use numpy::PyReadonlyArrayDyn;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::collections::HashSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// How often a running fit looks for Ctrl-C (and other signals) on the calling thread.
const SIGNAL_POLL: std::time::Duration = std::time::Duration::from_millis(10);

/// Reads the keys of `dict` exactly once each; reports unknown and missing keys.
struct Fields<'a, 'py> {
    dict: &'a Bound<'py, PyDict>,
    seen: HashSet<String>,
}

impl<'a, 'py> Fields<'a, 'py> {
    fn new(dict: &'a Bound<'py, PyDict>) -> Self {
        Self { dict, seen: HashSet::new() }
    }
    fn get<T: for<'b> FromPyObject<'b, 'py>>(&mut self, key: &str) -> PyResult<T> {
        self.seen.insert(key.to_string());
        match self.dict.get_item(key)? {
            Some(v) => v.extract::<T>().map_err(|e| {
                let e: PyErr = e.into();
                to_py_err(ArmoError::Value(format!("option {key}: {e}")))
            }),
            None => Err(to_py_err(ArmoError::Value(format!("option {key} is missing")))),
        }
    }
    fn finish(self) -> PyResult<()> {
        for key in self.dict.keys() {
            let key: String = key.extract()?;
            if !self.seen.contains(&key) {
                return Err(to_py_err(ArmoError::Value(format!("unknown option {key:?}"))));
            }
        }
        Ok(())
    }
}

fn weights_from(fields: &mut Fields<'_, '_>) -> PyResult<ObjectiveWeights> {
    Ok(ObjectiveWeights {
        keypoints: fields.get("keypoint_weight")?,
        point_cloud: fields.get("point_cloud_weight")?,
        temporal: fields.get("temporal_weight")?,
        bone_scale_bounds: fields.get("bone_scale_bounds_weight")?,
        rotvec_bounds: fields.get("rotvec_bounds_weight")?,
        rest_pose: fields.get("rest_pose_weight")?,
        geman_mcclure_scale_px: fields.get("geman_mcclure_scale_px")?,
        keypoint_offsets: fields.get("keypoint_offset_weight")?,
        bone_scale_prior: fields.get("bone_scale_prior_weight")?,
    })
}

fn phase(fields: &mut Fields<'_, '_>, iterations: usize) -> PyResult<PhaseLimits> {
    Ok(PhaseLimits {
        max_iterations: iterations,
        relative_tolerance: fields.get("relative_tolerance")?,
        window: fields.get("early_stop_window")?,
        nearest_refresh_every: fields.get("nearest_refresh_every")?,
    })
}

pub(crate) fn fit_options_from(dict: &Bound<'_, PyDict>) -> PyResult<(FitOptions, Option<i64>)> {
    let mut f = Fields::new(dict);
    let weights = weights_from(&mut f)?;
    let learning_rates = LearningRates {
        scale: f.get("lr_scale")?,
        bone_scales: f.get("lr_bone_scales")?,
        translations_m: f.get("lr_translations_m")?,
        root_rotation_rad: f.get("lr_root_rotation_rad")?,
        joint_rotations_rad: f.get("lr_joint_rotations_rad")?,
        keypoint_offsets_m: f.get("lr_keypoint_offsets_m")?,
    };
    let shape: (usize, usize) = f.get("shape_iterations")?;
    let pose: (usize, usize) = f.get("pose_iterations")?;
    let solver_of = |name: &str, value: String| match value.as_str() {
        "adam" => Ok(Solver::Adam),
        "lm" => Ok(Solver::LevenbergMarquardt),
        other => Err(PyValueError::new_err(format!("{name} is {other:?}; it must be \"adam\" or \"lm\""))),
    };
    let solver = solver_of("solver", f.get("solver")?)?;
    let shape_solver = solver_of("shape_solver", f.get("shape_solver")?)?;
    let options = FitOptions {
        solver,
        shape_solver,
        weights,
        learning_rates,
        shape_phases: [phase(&mut f, shape.0)?, phase(&mut f, shape.1)?],
        pose_phases: [phase(&mut f, pose.0)?, phase(&mut f, pose.1)?],
        shape_frames: f.get("shape_frames")?,
        place_keypoints: f.get("place_keypoints")?,
        shape_from_segment_lengths: f.get("shape_from_segment_lengths")?,
        shape_rounds: f.get("shape_rounds")?,
        shape_robust_scales_px: f.get("shape_robust_scales_px")?,
        batch_size: f.get("batch_size")?,
        batch_overlap: f.get("batch_overlap")?,
        triangulation: TriangulationOptions { threshold_px: f.get("triangulation_threshold_px")?, ..Default::default() },
        max_points_per_frame: f.get("max_points_per_frame")?,
        seed: f.get("seed")?,
    };
    let n_threads: Option<i64> = f.get("n_threads")?;
    f.finish()?;
    Ok((options, n_threads))
}

/// Keypoints `(T, C, K, 3)` flat and T clouds.
type SessionData = (Vec<f64>, Vec<Vec<Vector3<f64>>>);

/// The observations: keypoints `(T, C, K, 3)` and a list of T clouds `(P, 3)`.
fn session_from(
    model: &BodyModel,
    cameras: &[Camera],
    keypoints: &PyReadonlyArrayDyn<'_, f64>,
    points: &Bound<'_, PyList>,
) -> PyResult<SessionData> {
    let (shape, kp) = flat("keypoints", keypoints, &[None, Some(cameras.len()), Some(model.n_keypoints()), Some(3)])?;
    if points.len() != shape[0] {
        return Err(to_py_err(ArmoError::Shape(format!(
            "points has {} clouds but keypoints has {} frames",
            points.len(),
            shape[0]
        ))));
    }
    Ok((kp, clouds_from(points)?))
}

/// A list of clouds `(P, 3)` float64.
pub(crate) fn clouds_from(points: &Bound<'_, PyList>) -> PyResult<Vec<Vec<Vector3<f64>>>> {
    let mut clouds = Vec::with_capacity(points.len());
    for (t, cloud) in points.iter().enumerate() {
        let array: PyReadonlyArrayDyn<'_, f64> = cloud.extract().map_err(|_| {
            to_py_err(ArmoError::Shape(format!("points[{t}] must be a float64 array of shape (P, 3)")))
        })?;
        let (_, values) = flat(&format!("points[{t}]"), &array, &[None, Some(3)])?;
        clouds.push(vectors(&values));
    }
    Ok(clouds)
}

/// Loss histories as a list of dicts: `stage`, `batch`, `phase`, `values` (I, 10): L then the
/// unweighted term means (keypoints, point cloud, rotvec bounds, rest pose, temporal, bone-scale bounds),
/// then the projected gradient norm, LM's descent left and its number of stalled frames (the
/// columns of `armo.fitting.HISTORY_COLUMNS`); `stalled_positions`: the stalled frames'
/// positions in the phase's batch (or the shape stage's frames), at the phase's end.
pub(crate) fn history_list<'py>(py: Python<'py>, histories: &[armo_core::fit::StageHistory]) -> PyResult<Bound<'py, PyList>> {
    let history = PyList::empty(py);
    for h in histories {
        let entry = PyDict::new(py);
        entry.set_item("stage", h.stage)?;
        entry.set_item("batch", h.batch)?;
        entry.set_item("phase", h.phase)?;
        let n = h.iterations.len();
        let mut terms = Vec::with_capacity(n * 10);
        for r in &h.iterations {
            terms.extend_from_slice(&[r.value, r.frame_term_means[0], r.frame_term_means[1], r.frame_term_means[2], r.frame_term_means[3], r.temporal, r.bone_scale_bounds, r.gradient_norm, r.descent_left, r.stalled_frames.len() as f64]);
        }
        entry.set_item("values", to_numpy(py, terms, &[n, 10])?)?;
        let stalled: Vec<i64> = h.iterations.last().map_or_else(Vec::new, |r| r.stalled_frames.iter().map(|&t| t as i64).collect());
        entry.set_item("stalled_positions", stalled)?;
        history.append(entry)?;
    }
    Ok(history)
}

pub(crate) fn frame_terms_array<'py>(py: Python<'py>, terms: &[FrameTerms]) -> PyResult<Bound<'py, PyAny>> {
    let values: Vec<f64> =
        terms.iter().flat_map(|f| [f.keypoints, f.point_cloud, f.rotvec_bounds, f.rest_pose]).collect();
    crate::arrays::to_numpy(py, values, &[terms.len(), 4])
}

pub(crate) fn params_dict<'py>(py: Python<'py>, p: &Params) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let (t, j) = (p.n_frames(), p.bone_scales.len());
    d.set_item("bone_scales", to_numpy(py, p.bone_scales.clone(), &[j])?)?;
    d.set_item("rotvecs", to_numpy(py, p.rotvecs.iter().flat_map(|f| flatten(f)).collect(), &[t, j, 3])?)?;
    d.set_item("translations", to_numpy(py, flatten(&p.translations), &[t, 3])?)?;
    d.set_item("scale", p.scale)?;
    Ok(d)
}

/// Keypoint offsets `(K, 3)` metres (`(0, 3)` when none were estimated).
pub(crate) fn offsets_array<'py>(
    py: Python<'py>,
    offsets: &[Vector3<f64>],
) -> PyResult<Bound<'py, PyAny>> {
    to_numpy(py, flatten(offsets), &[offsets.len(), 3])
}

/// The objective over a session, for inspection and for other optimisers.
#[pyclass(frozen, module = "armo._native", name = "Objective")]
pub struct Objective {
    model: Arc<BodyModel>,
    cameras: Vec<Camera>,
    keypoints: Vec<f64>,
    points: Vec<Vec<Vector3<f64>>>,
    weights: ObjectiveWeights,
    n_threads: Option<i64>,
    /// Trees and nearest triangles of the last evaluation: every evaluation is exact, but one
    /// near the last starts its search from the last answers (much faster for an optimiser).
    cache: Mutex<Vec<NearestTriangles>>,
}

#[pymethods]
impl Objective {
    #[new]
    #[pyo3(signature = (model, cameras, keypoints, points, weights, *, n_threads=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        model: &Model,
        cameras: CameraArrays<'_>,
        keypoints: PyReadonlyArrayDyn<'_, f64>,
        points: &Bound<'_, PyList>,
        weights: &Bound<'_, PyDict>,
        n_threads: Option<i64>,
    ) -> PyResult<Self> {
        crate::guard::guarded(|| {
            let cameras = cameras.cameras()?;
            let (keypoints, points) = session_from(&model.inner, &cameras, &keypoints, points)?;
            let mut f = Fields::new(weights);
            let weights = weights_from(&mut f)?;
            f.finish()?;
            let n_frames = points.len();
            let cache = Mutex::new((0..n_frames).map(|_| NearestTriangles::default()).collect());
            let this = Self { model: model.inner.clone(), cameras, keypoints, points, weights, n_threads, cache };
            this.objective()?; // validates once, here
            Ok(this)
        })
    }

    /// `(value, d_bone_scales (J,), d_rotvecs (T,J,3), d_translations (T,3), d_scale,
    /// frame_terms (T,4): keypoints px², point cloud m², rotvec bounds, rest pose; temporal (T−1,),
    /// bone_scale_bounds, bone_scale_prior)`.
    #[allow(clippy::type_complexity)]
    fn value_and_grad<'py>(
        &self,
        py: Python<'py>,
        bone_scales: PyReadonlyArrayDyn<'py, f64>,
        rotvecs: PyReadonlyArrayDyn<'py, f64>,
        translations: PyReadonlyArrayDyn<'py, f64>,
        scale: f64,
    ) -> PyResult<(f64, Bound<'py, PyDict>, Bound<'py, PyAny>, Bound<'py, PyAny>, f64, f64)> {
        crate::guard::guarded(|| {
            let params = crate::model::params_from_arrays(&self.model, &bone_scales, &rotvecs, &translations, scale)?;
            let objective = self.objective()?;
            // The cache lock is taken without the GIL: a thread waiting for it must not hold the
            // GIL that the thread holding it needs to return (two threads sharing one Objective
            // take turns instead of deadlocking).
            let result = py.detach(|| {
                let mut cache = self
                    .cache
                    .lock()
                    .map_err(|_| PyValueError::new_err("the objective's cache is poisoned (an earlier call failed inside it)"))?;
                let cache: &mut Vec<NearestTriangles> = &mut cache;
                run_with_threads(self.n_threads, || objective.evaluate_cached(&params, cache, true))
            });
            let e = result?.into_py_result()?;
            let t = e.temporal.len();
            Ok((
                e.value,
                params_dict(py, &e.gradient)?,
                frame_terms_array(py, &e.frame_terms)?,
                to_numpy(py, e.temporal, &[t])?,
                e.bone_scale_bounds,
                e.bone_scale_prior,
            ))
        })
    }
}

impl Objective {
    fn objective(&self) -> PyResult<CoreObjective<'_>> {
        let per_frame = self.cameras.len() * self.model.n_keypoints() * 3;
        let frames = self
            .points
            .iter()
            .enumerate()
            .map(|(t, p)| FrameData { keypoints_px: &self.keypoints[t * per_frame..(t + 1) * per_frame], points: p })
            .collect();
        CoreObjective::new(&self.model, &self.cameras, frames, self.weights.clone()).into_py_result()
    }
}

/// Fits a session; returns a dict of the result (see `armo.fit`). `progress(kind, frames)` is
/// called with `("shape", 0)` and `("batch", frames)` as stages finish.
#[pyfunction]
#[pyo3(signature = (model, cameras, keypoints, points, options, progress=None))]
#[allow(clippy::too_many_arguments)]
pub fn fit<'py>(
    py: Python<'py>,
    model: &Model,
    cameras: CameraArrays<'py>,
    keypoints: PyReadonlyArrayDyn<'py, f64>,
    points: &Bound<'py, PyList>,
    options: &Bound<'py, PyDict>,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    crate::guard::guarded(|| {
        let cameras = cameras.cameras()?;
        let m = model.inner.clone();
        let (keypoints, points) = session_from(&m, &cameras, &keypoints, points)?;
        let (options, n_threads) = fit_options_from(options)?;
        // An exception in the callback, or Ctrl-C, cancels the fit (at the next iteration of
        // every running phase) and is raised once the fit has stopped. Signals are seen only by
        // the thread that holds the Python call, so the fit runs on a worker thread while this
        // one checks for them.
        let callback_error: Mutex<Option<PyErr>> = Mutex::new(None);
        let keep = |e: PyErr| {
            if let Ok(mut slot) = callback_error.lock() {
                slot.get_or_insert(e);
            }
        };
        let cancelled = AtomicBool::new(false);
        let report = |event: Progress| -> bool {
            let Some(callback) = &progress else { return true };
            Python::attach(|py| {
                let (kind, frames) = match event {
                    Progress::ShapeDone => ("shape", 0),
                    Progress::BatchDone { frames } => ("batch", frames),
                };
                match callback.call1(py, (kind, frames)) {
                    Ok(_) => true,
                    Err(e) => {
                        keep(e);
                        false
                    }
                }
            })
        };
        let session = Session { keypoints_px: &keypoints, points: &points };
        let result = std::thread::scope(|scope| {
            let worker = scope.spawn(|| {
                run_with_threads(n_threads, || core_fit(&m, &cameras, &session, &options, &report, &cancelled))
            });
            while !worker.is_finished() {
                py.detach(|| std::thread::sleep(SIGNAL_POLL));
                if let Err(e) = py.check_signals() {
                    keep(e);
                    cancelled.store(true, Ordering::Relaxed);
                }
            }
            worker.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic))
        })?;
        if let Some(e) = callback_error.lock().ok().and_then(|mut slot| slot.take()) {
            return Err(e);
        }
        let result = result.into_py_result()?;
        let d = PyDict::new(py);
        d.set_item("params", params_dict(py, &result.params)?)?;
        d.set_item("initial", params_dict(py, &result.initial)?)?;
        d.set_item("shape_frames", result.shape_frames.clone())?;
        d.set_item("frame_terms", frame_terms_array(py, &result.frame_terms)?)?;
        let t = result.temporal.len();
        d.set_item("temporal", to_numpy(py, result.temporal, &[t])?)?;
        d.set_item("history", history_list(py, &result.history)?)?;
        d.set_item("stage_seconds", result.stage_seconds.to_vec())?;
        d.set_item(
            "keypoint_offsets",
            offsets_array(py, &result.keypoint_offsets)?,
        )?;
        Ok(d)
    })
}

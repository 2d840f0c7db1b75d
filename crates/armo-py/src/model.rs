//! `armo._native.Model`: the body model, posing and its gradients.

use crate::arrays::{flat, flatten, to_numpy, vectors};
use crate::error::{IntoPyResult, to_py_err};
use crate::threads::run_with_threads;
use armo_core::pose::{pose, pose_vjp, PoseCotangents, PoseRequest};
use armo_core::{gltf_io, ArmoError, BodyModel, KeypointSource, Params};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use numpy::{PyArrayMethods, PyReadonlyArrayDyn};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;
use std::sync::Arc;

/// `(vertices, joints, keypoints)`, each a NumPy array or None when not asked for.
type PosedArrays<'py> = (Option<Bound<'py, PyAny>>, Option<Bound<'py, PyAny>>, Option<Bound<'py, PyAny>>);

/// `(d_bone_scales, d_rotvecs, d_translations, d_scale)`.
type ParamGradients<'py> = (Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>, f64);

/// A validated body model (immutable).
#[pyclass(frozen, module = "armo._native", name = "Model")]
pub struct Model {
    pub(crate) inner: Arc<BodyModel>,
}

pub(crate) fn params_from_arrays(
    model: &BodyModel,
    bone_scales: &PyReadonlyArrayDyn<'_, f64>,
    rotvecs: &PyReadonlyArrayDyn<'_, f64>,
    translations: &PyReadonlyArrayDyn<'_, f64>,
    scale: f64,
) -> PyResult<Params> {
    let j = model.n_joints();
    let (_, alpha) = flat("bone_scales", bone_scales, &[Some(j)])?;
    let (shape, theta) = flat("rotvecs", rotvecs, &[None, Some(j), Some(3)])?;
    let t = shape[0];
    let (_, gamma) = flat("translations", translations, &[Some(t), Some(3)])?;
    let rotvecs = theta.chunks_exact(j * 3).map(vectors).collect();
    Ok(Params {
        bone_scales: alpha,
        rotvecs,
        translations: vectors(&gamma),
        scale,
        keypoint_offsets: Vec::new(),
    })
}

/// Largest array a binding allocates for its output, bytes: far beyond any real call, and an
/// error instead of an allocation that aborts the process (or swaps the machine to a halt).
const MAX_OUTPUT_BYTES: usize = 8 << 30;

/// Refuses `frames` × `values_per_frame` float64 outputs above [`MAX_OUTPUT_BYTES`], saying how
/// many frames fit.
fn check_output_size(what: &str, frames: usize, values_per_frame: usize) -> PyResult<()> {
    let bytes = frames.saturating_mul(values_per_frame).saturating_mul(8);
    if bytes > MAX_OUTPUT_BYTES {
        let fit = MAX_OUTPUT_BYTES / (8 * values_per_frame.max(1));
        return Err(to_py_err(ArmoError::Value(format!(
            "{what} {frames} frames would need {:.1} GB of output; pass at most {fit} frames at a time",
            bytes as f64 / 1e9
        ))));
    }
    Ok(())
}

#[pymethods]
impl Model {
    /// Loads a glTF model file (`.glb`/`.gltf`); `None` loads the default mouse.
    #[staticmethod]
    #[pyo3(signature = (path=None))]
    fn load(py: Python<'_>, path: Option<PathBuf>) -> PyResult<Self> {
        crate::guard::guarded(|| {
            let model = py.detach(|| match path {
                None => BodyModel::default_mouse(),
                Some(p) => gltf_io::read_model(&p),
            });
            Ok(Self { inner: Arc::new(model.into_py_result()?) })
        })
    }

    /// A built-in rig of the default mouse by name (`head_fixed`, `freely_moving`).
    #[staticmethod]
    fn builtin(py: Python<'_>, name: &str) -> PyResult<Self> {
        crate::guard::guarded(|| {
            let model = py.detach(|| BodyModel::builtin_rig(name));
            Ok(Self { inner: Arc::new(model.into_py_result()?) })
        })
    }

    /// The names of the built-in rigs.
    #[staticmethod]
    fn builtin_names() -> Vec<&'static str> {
        armo_core::default_model::BUILTIN_RIGS.iter().map(|(n, _, _)| *n).collect()
    }

    /// Loads a model from the bytes of a `.glb` or `.gltf` file.
    #[staticmethod]
    #[pyo3(signature = (data, name="<bytes>"))]
    fn from_bytes(data: &[u8], name: &str) -> PyResult<Self> {
        crate::guard::guarded(|| {
            Ok(Self { inner: Arc::new(gltf_io::read_model_bytes(data, name, None).into_py_result()?) })
        })
    }

    /// Writes the model as a `.glb` file.
    fn write_glb(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        crate::guard::guarded(|| {
            py.detach(|| gltf_io::write_glb(&self.inner, &path)).into_py_result()
        })
    }

    /// A copy with the keypoints replaced by those of a JSON text
    /// (`{"keypoints": [{"name": .., "vertices": [..]} | {"name": .., "joint": ..}]}`).
    fn with_keypoints_json(&self, json: &str) -> PyResult<Self> {
        crate::guard::guarded(|| {
            let value: serde_json::Value = serde_json::from_str(json)
                .map_err(|e| to_py_err(ArmoError::Value(format!("keypoint set is not valid JSON: {e}"))))?;
            let keypoints = gltf_io::keypoints_from_json(&self.inner, &value).into_py_result()?;
            Ok(Self { inner: Arc::new(self.inner.with_keypoints(keypoints).into_py_result()?) })
        })
    }

    /// Everything about the model as plain Python values and float64 arrays.
    fn describe<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        crate::guard::guarded(|| {
            let m = &self.inner;
            let parts = m.parts();
            let (n, j, f) = (m.n_vertices(), m.n_joints(), m.n_faces());
            let d = PyDict::new(py);
            d.set_item("joint_names", m.joint_names().to_vec())?;
            d.set_item("parents", m.parents().iter().map(|p| p.map_or(-1, |p| p as i64)).collect::<Vec<_>>())?;
            d.set_item("rest_vertices", to_numpy(py, flatten(m.rest_vertices()), &[n, 3])?)?;
            let faces: Vec<i64> = m.faces().iter().flat_map(|t| t.map(i64::from)).collect();
            d.set_item("faces", numpy::PyArray1::from_vec(py, faces).reshape(vec![f, 3])?)?;
            let mut weights = vec![0.0; n * j];
            for (i, inf) in m.skin().iter().enumerate() {
                for (jj, w) in inf.iter() {
                    weights[i * j + jj] += w;
                }
            }
            d.set_item("skin_weights", to_numpy(py, weights, &[n, j])?)?;
            d.set_item("rest_rotvecs", to_numpy(py, flatten(&parts.rest_rotvecs), &[j, 3])?)?;
            d.set_item("rest_offsets", to_numpy(py, flatten(m.rest_offsets()), &[j, 3])?)?;
            d.set_item("rest_joint_positions", to_numpy(py, flatten(m.rest_joint_positions()), &[j, 3])?)?;
            d.set_item("dof_masks", m.dof_masks().iter().map(|x| x.to_vec()).collect::<Vec<_>>())?;
            let lo: Vec<f64> = parts.rotvec_bounds.iter().flat_map(|b| b.0).collect();
            let hi: Vec<f64> = parts.rotvec_bounds.iter().flat_map(|b| b.1).collect();
            d.set_item("rotvec_min", to_numpy(py, lo, &[j, 3])?)?;
            d.set_item("rotvec_max", to_numpy(py, hi, &[j, 3])?)?;
            let alo: Vec<f64> = parts.bone_scale_bounds.iter().map(|b| b.0).collect();
            let ahi: Vec<f64> = parts.bone_scale_bounds.iter().map(|b| b.1).collect();
            d.set_item("bone_scale_min", to_numpy(py, alo, &[j])?)?;
            d.set_item("bone_scale_max", to_numpy(py, ahi, &[j])?)?;
            d.set_item("bone_group_names", parts.bone_group_names.clone())?;
            d.set_item("bone_groups", m.bone_groups().iter().map(|g| g.map_or(-1, |g| g as i64)).collect::<Vec<_>>())?;
            let keypoints: Vec<(String, Option<Vec<usize>>, Option<usize>)> = m
                .keypoints()
                .iter()
                .map(|k| match &k.source {
                    KeypointSource::Vertices(v) => (k.name.clone(), Some(v.clone()), None),
                    KeypointSource::Joint(jj) => (k.name.clone(), None, Some(*jj)),
                })
                .collect();
            d.set_item("keypoints", keypoints)?;
            let k = m.n_keypoints();
            let offsets: Vec<Vector3<f64>> = m.keypoints().iter().map(|kp| kp.offset_m).collect();
            d.set_item(
                "keypoint_offsets_m",
                to_numpy(py, flatten(&offsets), &[k, 3])?,
            )?;
            let carriers: Vec<usize> = m.keypoint_blends().iter().map(|b| b.carrier).collect();
            d.set_item("keypoint_carriers", carriers)?;
            d.set_item("n_free_params", m.n_free_params())?;
            Ok(d)
        })
    }

    /// Poses the model: returns `(vertices (T,N,3) | None, joints (T,J,3) | None, keypoints (T,K,3) | None)`.
    #[pyo3(signature = (bone_scales, rotvecs, translations, scale, *, vertices=true, joints=true, keypoints=true, n_threads=None))]
    #[allow(clippy::too_many_arguments)]
    fn pose<'py>(
        &self,
        py: Python<'py>,
        bone_scales: PyReadonlyArrayDyn<'py, f64>,
        rotvecs: PyReadonlyArrayDyn<'py, f64>,
        translations: PyReadonlyArrayDyn<'py, f64>,
        scale: f64,
        vertices: bool,
        joints: bool,
        keypoints: bool,
        n_threads: Option<i64>,
    ) -> PyResult<PosedArrays<'py>> {
        crate::guard::guarded(|| {
            let m = self.inner.clone();
            let p = params_from_arrays(&m, &bone_scales, &rotvecs, &translations, scale)?;
            let t = p.n_frames();
            let per_frame = 3 * (usize::from(vertices) * m.n_vertices() + usize::from(joints) * m.n_joints() + usize::from(keypoints) * m.n_keypoints());
            check_output_size("posing", t, per_frame)?;
            let request = PoseRequest { vertices, joints, keypoints };
            let posed = py.detach(|| run_with_threads(n_threads, || pose(&m, &p, request)))?.into_py_result()?;
            let out = |want: bool, values: Vec<f64>, count: usize| -> PyResult<Option<Bound<'py, PyAny>>> {
                if want { Ok(Some(to_numpy(py, values, &[t, count, 3])?)) } else { Ok(None) }
            };
            Ok((
                out(vertices, posed.vertices, m.n_vertices())?,
                out(joints, posed.joints, m.n_joints())?,
                out(keypoints, posed.keypoints, m.n_keypoints())?,
            ))
        })
    }

    /// Gradient of a loss of the posed model: returns `(d_bone_scales (J,), d_rotvecs (T,J,3),
    /// d_translations (T,3), d_scale)`.
    #[pyo3(signature = (bone_scales, rotvecs, translations, scale, *, d_vertices=None, d_joints=None, d_keypoints=None, n_threads=None))]
    #[allow(clippy::too_many_arguments)]
    fn pose_vjp<'py>(
        &self,
        py: Python<'py>,
        bone_scales: PyReadonlyArrayDyn<'py, f64>,
        rotvecs: PyReadonlyArrayDyn<'py, f64>,
        translations: PyReadonlyArrayDyn<'py, f64>,
        scale: f64,
        d_vertices: Option<PyReadonlyArrayDyn<'py, f64>>,
        d_joints: Option<PyReadonlyArrayDyn<'py, f64>>,
        d_keypoints: Option<PyReadonlyArrayDyn<'py, f64>>,
        n_threads: Option<i64>,
    ) -> PyResult<ParamGradients<'py>> {
        crate::guard::guarded(|| {
            let m = self.inner.clone();
            let p = params_from_arrays(&m, &bone_scales, &rotvecs, &translations, scale)?;
            let t = p.n_frames();
            let (n, j, k) = (m.n_vertices(), m.n_joints(), m.n_keypoints());
            let cot = |name: &str, a: &Option<PyReadonlyArrayDyn<'py, f64>>, count: usize| -> PyResult<Option<Vec<f64>>> {
                a.as_ref().map(|a| flat(name, a, &[Some(t), Some(count), Some(3)]).map(|x| x.1)).transpose()
            };
            let dv = cot("d_vertices", &d_vertices, n)?;
            let dj = cot("d_joints", &d_joints, j)?;
            let dk = cot("d_keypoints", &d_keypoints, k)?;
            let grad = py
                .detach(|| {
                    run_with_threads(n_threads, || {
                        pose_vjp(
                            &m,
                            &p,
                            PoseCotangents { vertices: dv.as_deref(), joints: dj.as_deref(), keypoints: dk.as_deref() },
                        )
                    })
                })?
                .into_py_result()?;
            let d_rotvecs: Vec<f64> = grad.rotvecs.iter().flat_map(|f| flatten(f)).collect();
            Ok((
                to_numpy(py, grad.bone_scales, &[j])?,
                to_numpy(py, d_rotvecs, &[t, j, 3])?,
                to_numpy(py, flatten(&grad.translations), &[t, 3])?,
                grad.scale,
            ))
        })
    }

    /// Rotation vectors `(J, 3)` that pose the model like glTF node rotations `(J, 4)`
    /// (quaternions x, y, z, w, in armo's joint order).
    fn rotvecs_from_local_rotations<'py>(
        &self,
        py: Python<'py>,
        quaternions_xyzw: PyReadonlyArrayDyn<'py, f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        crate::guard::guarded(|| {
            let j = self.inner.n_joints();
            let (_, q) = flat("quaternions_xyzw", &quaternions_xyzw, &[Some(j), Some(4)])?;
            let quats: Vec<UnitQuaternion<f64>> =
                q.chunks_exact(4).map(|c| UnitQuaternion::from_quaternion(Quaternion::new(c[3], c[0], c[1], c[2]))).collect();
            let rotvecs = gltf_io::rotvecs_from_local_rotations(&self.inner, &quats).into_py_result()?;
            to_numpy(py, flatten(&rotvecs), &[j, 3])
        })
    }
}

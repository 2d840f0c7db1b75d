//! `armo._native.rasterize`: the core's z-buffer for `armo.synth` (GIL released).

use crate::arrays::{flat, to_numpy};
use crate::error::{to_py_err, IntoPyResult};
use armo_core::rasterizer::{rasterize as core_rasterize, RasterCamera, RasterOptions};
use armo_core::ArmoError;
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// Face indices or ids as u32, naming the argument when one is negative or too large.
fn indices(name: &str, array: &PyReadonlyArrayDyn<'_, i64>, columns: Option<usize>) -> PyResult<Vec<u32>> {
    let shape = array.shape();
    let ok = match columns {
        Some(c) => shape.len() == 2 && shape[1] == c,
        None => shape.len() == 1,
    };
    if !ok {
        return Err(to_py_err(ArmoError::Shape(format!(
            "{name} has shape {shape:?}, expected {}",
            if columns.is_some() { "(F, 3)" } else { "(F,)" }
        ))));
    }
    array
        .as_array()
        .iter()
        .map(|&v| {
            u32::try_from(v).map_err(|_| to_py_err(ArmoError::Value(format!("{name} holds {v}, not an index in 0..2^32"))))
        })
        .collect()
}

/// Renders `(V, 3)` camera-frame vertices (metres; x right, y down, z forward) and `(F, 3)`
/// faces with per-face object ids `(F,)`: returns `(depth (H, W) metres, +inf empty; triangle
/// id (H, W) int64, -1 empty; object id (H, W) int64, -1 empty)`.
#[pyfunction]
#[pyo3(signature = (vertices_in_camera, faces, object_ids, fx, fy, cx, cy, width, height, *, near_m=1e-3, cull_back_faces=false))]
#[allow(clippy::too_many_arguments)]
pub fn rasterize<'py>(
    py: Python<'py>,
    vertices_in_camera: PyReadonlyArrayDyn<'py, f64>,
    faces: PyReadonlyArrayDyn<'py, i64>,
    object_ids: PyReadonlyArrayDyn<'py, i64>,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    width: usize,
    height: usize,
    near_m: f64,
    cull_back_faces: bool,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    crate::guard::guarded(|| {
        let (_, vertices) = flat("vertices_in_camera", &vertices_in_camera, &[None, Some(3)])?;
        let face_list: Vec<[u32; 3]> = indices("faces", &faces, Some(3))?.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let objects = indices("object_ids", &object_ids, None)?;
        if objects.len() != face_list.len() {
            return Err(to_py_err(ArmoError::Shape(format!(
                "object_ids has {} entries for {} faces",
                objects.len(),
                face_list.len()
            ))));
        }
        let camera = RasterCamera { fx, fy, cx, cy, width, height };
        let options = RasterOptions { near_m, cull_back_faces };
        let render = py.detach(|| core_rasterize(&vertices, &face_list, Some(&objects), &camera, &options)).into_py_result()?;
        let ids = |values: Vec<i32>| -> PyResult<Bound<'py, PyAny>> {
            let wide: Vec<i64> = values.into_iter().map(i64::from).collect();
            Ok(PyArray1::from_vec(py, wide).reshape(vec![height, width])?.into_any())
        };
        Ok((to_numpy(py, render.depth, &[height, width])?, ids(render.triangle)?, ids(render.object)?))
    })
}

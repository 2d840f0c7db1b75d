//! Conversions between NumPy arrays and the core's types, with shape checks that name the
//! argument.

use crate::error::to_py_err;
use armo_core::ArmoError;
use nalgebra::Vector3;
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// Checks that `array` has `shape` (`None` entries match any length) and returns its values
/// in row-major order.
pub fn flat(name: &str, array: &PyReadonlyArrayDyn<'_, f64>, shape: &[Option<usize>]) -> PyResult<(Vec<usize>, Vec<f64>)> {
    let got = array.shape().to_vec();
    let ok = got.len() == shape.len() && got.iter().zip(shape).all(|(g, s)| s.is_none_or(|s| s == *g));
    if !ok {
        let want: Vec<String> = shape.iter().map(|s| s.map_or("*".to_string(), |s| s.to_string())).collect();
        return Err(to_py_err(ArmoError::Shape(format!(
            "{name} has shape {got:?}, expected ({})",
            want.join(", ")
        ))));
    }
    let values = array.as_array().iter().copied().collect();
    Ok((got, values))
}

/// Rows of 3 as vectors.
pub fn vectors(values: &[f64]) -> Vec<Vector3<f64>> {
    values.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect()
}

/// Vectors as a flat list.
pub fn flatten(vectors: &[Vector3<f64>]) -> Vec<f64> {
    vectors.iter().flat_map(|v| [v.x, v.y, v.z]).collect()
}

/// A flat vector reshaped into a NumPy array.
pub fn to_numpy<'py>(py: Python<'py>, values: Vec<f64>, shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray1::from_vec(py, values).reshape(shape.to_vec())?.into_any())
}

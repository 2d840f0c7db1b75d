//! Python bindings of armo-core: array conversion, error mapping and releasing the GIL around
//! heavy work. The module is `armo._native`; users import `armo`, never this.

mod arrays;
mod camera;
mod error;
mod fitting;
mod model;
mod rasterizer;
mod threads;

use pyo3::prelude::*;

/// The native module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<model::Model>()?;
    m.add_function(wrap_pyfunction!(camera::project_points, m)?)?;
    m.add_function(wrap_pyfunction!(camera::triangulate, m)?)?;
    m.add_class::<fitting::Objective>()?;
    m.add_function(wrap_pyfunction!(fitting::fit, m)?)?;
    m.add_function(wrap_pyfunction!(rasterizer::rasterize, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}

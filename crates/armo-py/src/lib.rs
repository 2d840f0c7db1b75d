//! Python bindings of armo-core: array conversion, error mapping and releasing the GIL around
//! heavy work. The module is `armo._native`; users import `armo`, never this.

mod arrays;
mod camera;
mod error;
mod fit_steps;
mod fitting;
mod guard;
mod model;
mod point_cloud;
mod point_mesh;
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
    m.add_class::<fit_steps::CancelToken>()?;
    m.add_function(wrap_pyfunction!(fit_steps::shape_frame_subset, m)?)?;
    m.add_function(wrap_pyfunction!(fit_steps::pose_batches, m)?)?;
    m.add_function(wrap_pyfunction!(fit_steps::initial_frame_roots, m)?)?;
    m.add_function(wrap_pyfunction!(fit_steps::initial_roots, m)?)?;
    m.add_function(wrap_pyfunction!(fit_steps::fit_shape, m)?)?;
    m.add_function(wrap_pyfunction!(fit_steps::fit_pose_batch, m)?)?;
    m.add_function(wrap_pyfunction!(fit_steps::pose_warm_start, m)?)?;
    m.add_function(wrap_pyfunction!(fit_steps::join_frames, m)?)?;
    m.add_function(wrap_pyfunction!(rasterizer::rasterize, m)?)?;
    m.add_function(wrap_pyfunction!(point_mesh::nearest_on_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(guard::_panic_inside_guard, m)?)?;
    m.add_function(wrap_pyfunction!(point_cloud::knn, m)?)?;
    m.add_function(wrap_pyfunction!(point_cloud::mean_neighbour_distances, m)?)?;
    m.add_function(wrap_pyfunction!(point_cloud::statistical_outlier_inliers, m)?)?;
    m.add_function(wrap_pyfunction!(point_cloud::crop_box, m)?)?;
    m.add_function(wrap_pyfunction!(point_cloud::voxel_downsample, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}

//! `armo._native.nearest_on_mesh`: exact nearest surface points of a triangle mesh (core
//! `armo_core::point_mesh::MeshBvh`; GIL released, optional thread count), for reports that
//! measure cloud-to-mesh distances point by point.

use crate::arrays::{flat, to_numpy};
use crate::error::{to_py_err, IntoPyResult};
use crate::threads::run_with_threads;
use armo_core::point_mesh::MeshBvh;
use armo_core::ArmoError;
use numpy::{PyArray1, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// Faces `(F, 3)` int64 as u32 triples, each index checked against `n_vertices`.
fn face_triples(faces: &PyReadonlyArrayDyn<'_, i64>, n_vertices: usize) -> PyResult<Vec<[u32; 3]>> {
    let shape = faces.shape();
    if shape.len() != 2 || shape[1] != 3 {
        return Err(to_py_err(ArmoError::Shape(format!("faces has shape {shape:?}, expected (F, 3)"))));
    }
    let mut triples = Vec::with_capacity(shape[0]);
    for (f, row) in faces.as_array().rows().into_iter().enumerate() {
        let mut triple = [0u32; 3];
        for (slot, &index) in triple.iter_mut().zip(row.iter()) {
            *slot = u32::try_from(index)
                .ok()
                .filter(|&i| (i as usize) < n_vertices)
                .ok_or_else(|| to_py_err(ArmoError::Value(format!("faces[{f}] holds {index}, not a vertex index in 0..{n_vertices}"))))?;
        }
        triples.push(triple);
    }
    Ok(triples)
}

/// Nearest points on the mesh `vertices` (N, 3) metres / `faces` (F, 3) to each of `points`
/// (P, 3): `(distances_m (P,), nearest_m (P, 3), triangles (P,) int64)`, exact (BVH search,
/// then the closest point of the face by Voronoi regions).
#[pyfunction]
#[pyo3(signature = (points, vertices, faces, *, n_threads=None))]
pub fn nearest_on_mesh<'py>(
    py: Python<'py>,
    points: PyReadonlyArrayDyn<'py, f64>,
    vertices: PyReadonlyArrayDyn<'py, f64>,
    faces: PyReadonlyArrayDyn<'py, i64>,
    n_threads: Option<i64>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    crate::guard::guarded(|| {
        let (_, points) = flat("points", &points, &[None, Some(3)])?;
        let (_, vertices) = flat("vertices", &vertices, &[None, Some(3)])?;
        let faces = face_triples(&faces, vertices.len() / 3)?;
        let nearest = py
            .detach(|| run_with_threads(n_threads, || MeshBvh::new(&vertices, &faces).and_then(|bvh| bvh.query(&points))))?
            .into_py_result()?;
        let p = nearest.len();
        let distances: Vec<f64> = nearest.iter().map(|n| n.sq_distance.sqrt()).collect();
        let positions: Vec<f64> = nearest.iter().flat_map(|n| [n.point.x, n.point.y, n.point.z]).collect();
        let triangles: Vec<i64> = nearest.iter().map(|n| i64::from(n.triangle)).collect();
        Ok((to_numpy(py, distances, &[p])?, to_numpy(py, positions, &[p, 3])?, PyArray1::from_vec(py, triangles).into_any()))
    })
}

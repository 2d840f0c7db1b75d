//! The point-cloud term of one frame, `L_pc = (1/P) Σ_x min_{v ∈ M} ‖x − v‖²`, exactly, through
//! [`crate::point_mesh`], with the frame's tree and nearest triangles kept between evaluations.
//!
//! An optimiser moves the mesh a little per iteration, so each frame keeps its [`MeshBvh`]
//! (refitted, not rebuilt, when the vertices move) and the nearest triangle of every point.
//! A refresh searches the tree (exact); in between, the closest point on the cached triangle
//! is used (exact on that triangle, an upper bound of the true term).

use crate::body_model::BodyModel;
use crate::error::Result;
use crate::point_mesh::{MeshBvh, NearestSearch};
use nalgebra::Vector3;

/// Per-frame state kept between evaluations.
#[derive(Clone, Debug, Default)]
pub struct NearestTriangles {
    tree: Option<MeshBvh>,
    triangles: Vec<u32>,
}

impl NearestTriangles {
    /// The nearest triangle of each of `n_points` points as of the last exact refresh, if the
    /// cache holds that many.
    pub fn triangles_for(&self, n_points: usize) -> Option<&[u32]> {
        (self.triangles.len() == n_points).then_some(&self.triangles[..])
    }
}

/// The term, for one model's topology.
#[derive(Clone, Debug)]
pub struct PointCloudTerm {
    faces: Vec<[u32; 3]>,
}

impl PointCloudTerm {
    /// For the faces of `model`.
    pub fn new(model: &BodyModel) -> Self {
        Self { faces: model.faces().to_vec() }
    }

    /// `L_pc` and `weight · ∂L_pc/∂vertices` (`(N, 3)` flat) for posed `vertices` (`(N, 3)` flat).
    pub fn value_and_vjp(
        &self,
        vertices: &[f64],
        points: &[Vector3<f64>],
        state: &mut NearestTriangles,
        refresh: bool,
        weight: f64,
    ) -> Result<(f64, Vec<f64>)> {
        let flat: Vec<f64> = points.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
        let have_cache = state.triangles.len() == points.len();
        let exact = refresh || !have_cache;
        let tree = match state.tree.as_mut() {
            // Between refreshes only the cached triangles are needed: no refit.
            Some(tree) if !exact => {
                tree.move_vertices(vertices)?;
                tree
            }
            Some(tree) => {
                tree.update_vertices(vertices)?;
                tree
            }
            None => state.tree.insert(MeshBvh::new(vertices, &self.faces)?),
        };
        let search = match (exact, have_cache) {
            (false, _) => NearestSearch::Cached(&state.triangles),
            // The last nearest triangles bound the exact search: same result, much faster.
            (true, true) => NearestSearch::ExactFromHints(&state.triangles),
            (true, false) => NearestSearch::Exact,
        };
        let result = tree.point_cloud_loss_and_vjp(&flat, search)?;
        if exact {
            state.triangles = result.nearest.iter().map(|n| n.triangle).collect();
        }
        let d = result.d_vertices.iter().map(|x| x * weight).collect();
        Ok((result.loss, d))
    }
}

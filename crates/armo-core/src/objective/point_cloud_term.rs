//! The point-cloud term of one frame, `L_pc = (1/P) Σ_x min_{v ∈ M} ‖x − v‖²`, exactly, through
//! [`crate::point_mesh`], with the frame's nearest triangles kept between evaluations.
//!
//! An optimiser moves the mesh a little per iteration, so each frame keeps the nearest triangle
//! of every point. A refresh searches a [`MeshBvh`] refitted to the frame's pose (exact); in
//! between, the closest point on the cached triangle is used (exact on that triangle, an upper
//! bound of the true term), and only those triangles' corners are posed
//! ([`PointCloudTerm::cached_value_and_vjp`]: the same bits as posing every vertex, for about a
//! third of the skinning).
//!
//! The trees are not kept per frame: a refit recomputes every box from the vertices alone, so a
//! frame's tree refitted from any other pose is the same tree. The term keeps a few spare trees
//! (as many as searches ran at once, about one per thread) and each search borrows one. A batch of 300 frames had held 300
//! trees of about 0.6 MB each (measured on the 600-frame synthetic session: peak resident set
//! 512 → 142 MB, Adam's pose stage about 1.1× faster, the same bits).

use crate::body_model::BodyModel;
use crate::error::{ArmoError, Result};
use crate::kinematics::JointTransforms;
use crate::point_mesh::{closest_point_on_triangle, loss_and_vertex_pulls, MeshBvh, NearestPoint, NearestSearch};
use crate::skinning::{skin_vertex_subset, SkinCotangentSums};
use nalgebra::Vector3;
use std::sync::{Arc, Mutex, OnceLock};

/// Per-frame state kept between evaluations.
#[derive(Clone, Debug, Default)]
pub struct NearestTriangles {
    triangles: Vec<u32>,
    /// The corners of `triangles`, ascending, each once.
    corners: Vec<u32>,
    /// Each point's triangle as three indices into `corners`.
    local_faces: Vec<[u32; 3]>,
}

impl NearestTriangles {
    /// The nearest triangle of each of `n_points` points as of the last exact refresh, if the
    /// cache holds that many.
    pub fn triangles_for(&self, n_points: usize) -> Option<&[u32]> {
        (self.triangles.len() == n_points).then_some(&self.triangles[..])
    }

    /// The corners of the cached triangles, ascending, each once, and each point's triangle as
    /// three indices into them (empty before the first exact search).
    pub fn corners(&self) -> (&[u32], &[[u32; 3]]) {
        (&self.corners, &self.local_faces)
    }

    /// Keeps `triangles` (of `faces`) and the corners they need.
    fn set_triangles(&mut self, triangles: Vec<u32>, faces: &[[u32; 3]]) {
        let mut corners: Vec<u32> = triangles.iter().flat_map(|&t| faces[t as usize]).collect();
        corners.sort_unstable();
        corners.dedup();
        // Every corner is in the list just built: the search finds it.
        let local = |v: u32| corners.binary_search(&v).unwrap_or_else(|i| i) as u32;
        self.local_faces = triangles.iter().map(|&t| faces[t as usize].map(local)).collect();
        self.corners = corners;
        self.triangles = triangles;
    }
}

/// The term, for one model: every call takes that model (its faces, its rest mesh); a new
/// term is `PointCloudTerm::default()`. Its clones share one rest tree (built once for them all)
/// and one set of spare trees.
#[derive(Clone, Debug, Default)]
pub struct PointCloudTerm {
    /// A tree of the model's rest mesh, built at the first need: every tree the searches use is
    /// a copy of it refitted to a frame's pose, for a small part of a build's time (measured: a
    /// build took about as long as the rest of a frame's first evaluation). Queries stay exact;
    /// only their speed depends on how well the tree suits the pose.
    rest_tree: Arc<OnceLock<MeshBvh>>,
    /// Copies of the rest tree not in use, each refitted to whichever pose used it last.
    spare_trees: Arc<Mutex<Vec<MeshBvh>>>,
}

impl PointCloudTerm {
    /// A copy of the rest tree to refit (a spare one where there is one).
    fn borrow_tree(&self, model: &BodyModel) -> Result<MeshBvh> {
        // A panic elsewhere while the list was held leaves it whole: take it as it is.
        if let Some(tree) = self.spare_trees.lock().unwrap_or_else(|e| e.into_inner()).pop() {
            return Ok(tree);
        }
        let rest = match self.rest_tree.get() {
            Some(tree) => tree,
            // Frames evaluated in parallel may each build it; every build is the same tree.
            None => {
                let rest_vertices: Vec<f64> = model.rest_vertices().iter().flat_map(|v| [v.x, v.y, v.z]).collect();
                let tree = MeshBvh::new(&rest_vertices, model.faces())?;
                self.rest_tree.get_or_init(|| tree)
            }
        };
        Ok(rest.clone())
    }

    /// Returns a borrowed tree to the spares.
    fn give_back(&self, tree: MeshBvh) {
        self.spare_trees.lock().unwrap_or_else(|e| e.into_inner()).push(tree);
    }

    /// `L_pc` and `weight · ∂L_pc/∂vertices` (`(N, 3)` flat) for posed `vertices` (`(N, 3)` flat).
    pub fn value_and_vjp(
        &self,
        model: &BodyModel,
        vertices: &[f64],
        points: &[Vector3<f64>],
        state: &mut NearestTriangles,
        refresh: bool,
        weight: f64,
    ) -> Result<(f64, Vec<f64>)> {
        let flat: Vec<f64> = points.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
        let have_cache = state.triangles.len() == points.len();
        let exact = refresh || !have_cache;
        let mut tree = self.borrow_tree(model)?;
        let search = match (exact, have_cache) {
            (false, _) => NearestSearch::Cached(&state.triangles),
            // The last nearest triangles bound the exact search: same result, much faster.
            (true, true) => NearestSearch::ExactFromHints(&state.triangles),
            (true, false) => NearestSearch::Exact,
        };
        // Between refreshes only the cached triangles are needed: no refit.
        let moved = if exact { tree.update_vertices(vertices) } else { tree.move_vertices(vertices) };
        let result = moved.and_then(|()| tree.point_cloud_loss_and_vjp(&flat, search));
        self.give_back(tree);
        let result = result?;
        if exact {
            state.set_triangles(result.nearest.iter().map(|n| n.triangle).collect(), model.faces());
        }
        let d = result.d_vertices.iter().map(|x| x * weight).collect();
        Ok((result.loss, d))
    }

    /// Between refreshes, without posing the whole mesh: `L_pc` on the cached triangles of
    /// `state`, posing only their corners, with `weight · ∂L_pc/∂vertices` added to `sums`.
    /// The same values, bit for bit, as [`Self::value_and_vjp`] with `refresh = false` followed
    /// by [`SkinCotangentSums::add_vertices`] (same operations, same order). `None` when
    /// `state` holds no triangles for these points (the caller searches exactly).
    ///
    /// # Errors
    /// [`ArmoError::Value`] if a posed corner is not finite, as the dense path.
    #[allow(clippy::too_many_arguments)] // the frame's pose and the term's inputs
    pub fn cached_value_and_vjp(
        &self,
        model: &BodyModel,
        transforms: &JointTransforms,
        scale: f64,
        translation: &Vector3<f64>,
        points: &[Vector3<f64>],
        state: &NearestTriangles,
        weight: f64,
        sums: &mut SkinCotangentSums,
    ) -> Result<Option<f64>> {
        if points.is_empty() || state.triangles.len() != points.len() || state.local_faces.len() != points.len() {
            return Ok(None);
        }
        let mut posed = vec![0.0; state.corners.len() * 3];
        skin_vertex_subset(model, transforms, scale, translation, &state.corners, &mut posed);
        if let Some(i) = posed.iter().position(|v| !v.is_finite()) {
            return Err(ArmoError::Value(format!(
                "vertex {} has a non-finite coordinate ({})",
                state.corners[i / 3],
                posed[i]
            )));
        }
        let corner = |i: u32| Vector3::new(posed[3 * i as usize], posed[3 * i as usize + 1], posed[3 * i as usize + 2]);
        let nearest: Vec<NearestPoint> = points
            .iter()
            .zip(&state.local_faces)
            .zip(&state.triangles)
            .map(|((x, face), &t)| {
                NearestPoint::from_projection(t, &closest_point_on_triangle(x, &corner(face[0]), &corner(face[1]), &corner(face[2])))
            })
            .collect();
        let mut d_corners = vec![0.0; posed.len()];
        let loss = loss_and_vertex_pulls(points.iter().copied(), &nearest, state.local_faces.iter().copied(), &mut d_corners);
        d_corners.iter_mut().for_each(|d| *d *= weight);
        sums.add_vertex_subset(model, &state.corners, &d_corners);
        Ok(Some(loss))
    }
}

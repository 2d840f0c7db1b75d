//! Exact distances from points to a triangle mesh, and the point-cloud loss with its gradient.
//!
//! The point-cloud term of the objective is one-directional: each cloud point is pulled to the
//! nearest point of the posed mesh surface `S(M)`,
//!
//! ```text
//! L_pc = (1/P) Σ_x d(x)²,    d(x)² = min_{v ∈ S(M)} ‖x − v‖² = min_f min_{b ∈ Δ} ‖x − Σ_m b_m v_{f,m}‖²
//! ```
//!
//! with `Δ` the simplex of barycentric coordinates `b = (b0, b1, b2)`, `b_m ≥ 0`, `Σ b_m = 1`,
//! and `v_{f,m}` the corners of face `f`. It is computed exactly: the nearest face through a
//! BVH ([`MeshBvh`]), and on it the exact closest point by Voronoi regions
//! ([`closest_point_on_triangle`]).
//!
//! # Gradient (envelope theorem)
//!
//! Let `g(b, V) = ‖x − Σ_m b_m v_m‖²` on the nearest face, minimised at `b*` with closest point
//! `q = Σ_m b*_m v_m`. Then
//!
//! ```text
//! d d(x)²/d v_m = ∂g/∂v_m (b*) + ∇_b g(b*) · ∂b*/∂v_m = −2 b*_m (x − q) + 0
//! ```
//!
//! The second term vanishes: generically the set of active simplex constraints at `b*` (which
//! of the `b_m` are 0) does not change under a small motion of the vertices, so `∂b*/∂v_m`
//! lies in the face of the simplex that `b*` lies in, and on that face `b*` is a stationary
//! point of `g` (first-order optimality), i.e. `∇_b g(b*)` is orthogonal to it. The outer
//! minimum over faces is a minimum of smooth functions, differentiable wherever the minimiser
//! is unique; so the barycentric coordinates' own variation contributes nothing, and
//!
//! ```text
//! ∂L_pc/∂v_n = −(2/P) Σ_x Σ_{m : v_{f(x),m} = n} b*_m(x) (x − q(x))
//! ```
//!
//! The gradient is exact wherever the nearest point is unique (everywhere but a set of
//! measure zero: points equidistant from two surface points, e.g. on the medial axis). On a
//! degenerate face (zero area) `b*` is the closest point of its edges and the same formula
//! holds.
//!
//! # Between exact refreshes
//!
//! An optimizer moves the vertices a little per iteration. [`MeshBvh::requery_cached`]
//! recomputes the closest point on each point's previously found face only (no tree search):
//! the result is the exact distance to that face, an upper bound of `d(x)²`, and its gradient
//! is the exact gradient of that bound. Refresh with [`MeshBvh::query`] every few iterations.
//!
//! # Parallelism
//!
//! Points are processed in fixed chunks in parallel (rayon, current pool), results collected
//! in point order, and the loss and the gradient summed serially in point order, so results
//! are identical for any number of threads.

mod bvh;
mod point_triangle;

pub use bvh::MeshBvh;
pub use point_triangle::{closest_point_on_triangle, TriangleProjection};

use crate::error::{ArmoError, Result};
use nalgebra::Vector3;

/// The nearest surface point of a mesh to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NearestPoint {
    /// Index of the face it lies on, in `0..F`.
    pub triangle: u32,
    /// Barycentric coordinates `(b0, b1, b2)` on that face's corners, in `[0, 1]`, summing to 1.
    pub barycentric: [f64; 3],
    /// The point itself, metres, the mesh's frame.
    pub point: Vector3<f64>,
    /// Squared distance to the query point, m².
    pub sq_distance: f64,
}

impl NearestPoint {
    /// Placeholder for a point with no surface to go to (never returned for valid input).
    pub(crate) const NONE: Self = Self {
        triangle: u32::MAX,
        barycentric: [f64::NAN; 3],
        point: Vector3::new(f64::NAN, f64::NAN, f64::NAN),
        sq_distance: f64::INFINITY,
    };

    pub(crate) fn from_projection(triangle: u32, projection: &TriangleProjection) -> Self {
        Self {
            triangle,
            barycentric: projection.barycentric,
            point: projection.point,
            sq_distance: projection.sq_distance,
        }
    }
}

/// How [`MeshBvh::point_cloud_loss_and_vjp`] finds each point's face.
#[derive(Clone, Copy, Debug)]
pub enum NearestSearch<'a> {
    /// Exact: through the BVH.
    Exact,
    /// Exact, through the BVH, each search bounded by a hint triangle per point, `(P,)`
    /// (see [`MeshBvh::query_from_hints`]).
    ExactFromHints(&'a [u32]),
    /// On the given faces only, `(P,)` (see [`MeshBvh::requery_cached`]).
    Cached(&'a [u32]),
}

/// [`point_cloud_loss_and_vjp`]'s result.
#[derive(Clone, Debug, PartialEq)]
pub struct PointCloudLoss {
    /// `L_pc = (1/P) Σ_x d(x)²`, m²; 0 for an empty cloud.
    pub loss: f64,
    /// `∂L_pc/∂vertices`, `(N, 3)` flat, m.
    pub d_vertices: Vec<f64>,
    /// `d(x)²` per point, `(P,)`, m².
    pub sq_distances: Vec<f64>,
    /// The nearest surface point per point, `(P,)`; its `triangle`s can be given back as
    /// [`NearestSearch::Cached`].
    pub nearest: Vec<NearestPoint>,
}

/// The point-cloud loss `L_pc` and its gradient with respect to the vertices, exact (a BVH is
/// built for this one call; an optimizer keeps a [`MeshBvh`] instead and calls
/// [`MeshBvh::point_cloud_loss_and_vjp`]).
///
/// # Shapes
/// - `vertices`: `(N, 3)` flat, metres, world frame
/// - `faces`: `(F, 3)` vertex indices
/// - `points`: `(P, 3)` flat, metres, world frame; may be empty (loss 0, zero gradient)
///
/// # Errors
/// [`ArmoError::Shape`] for bad lengths or face indices, or a non-empty cloud and no faces;
/// [`ArmoError::Value`] for non-finite coordinates.
///
/// # Example
/// ```
/// use armo_core::point_mesh::point_cloud_loss_and_vjp;
/// let vertices = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
/// let result = point_cloud_loss_and_vjp(&vertices, &[[0, 1, 2]], &[0.25, 0.25, 0.5]).unwrap();
/// assert!((result.loss - 0.25).abs() < 1e-15);
/// // ∂L/∂v_m = −2 b_m (x − q): the plane is pulled up, towards the point.
/// assert!((result.d_vertices[2] + 2.0 * 0.5 * 0.5).abs() < 1e-15);
/// ```
pub fn point_cloud_loss_and_vjp(vertices: &[f64], faces: &[[u32; 3]], points: &[f64]) -> Result<PointCloudLoss> {
    MeshBvh::new(vertices, faces)?.point_cloud_loss_and_vjp(points, NearestSearch::Exact)
}

impl MeshBvh {
    /// The point-cloud loss `L_pc` of `points` against this mesh and its gradient with respect
    /// to the vertices (see the module docs), with each point's face found by `search`.
    ///
    /// # Shapes
    /// - `points`: `(P, 3)` flat, metres, the mesh's frame; may be empty
    ///
    /// # Errors
    /// As [`Self::query`] and [`Self::requery_cached`].
    pub fn point_cloud_loss_and_vjp(&self, points: &[f64], search: NearestSearch<'_>) -> Result<PointCloudLoss> {
        let nearest = match search {
            NearestSearch::Exact => self.query(points)?,
            NearestSearch::ExactFromHints(hints) => self.query_from_hints(points, hints)?,
            NearestSearch::Cached(triangles) => self.requery_cached(points, triangles)?,
        };
        Ok(self.point_cloud_loss_vjp_from_nearest(points, nearest))
    }

    /// Loss and gradient from nearest points already found for these vertices (serial sums in
    /// point order).
    fn point_cloud_loss_vjp_from_nearest(&self, points: &[f64], nearest: Vec<NearestPoint>) -> PointCloudLoss {
        let mut d_vertices = vec![0.0; self.n_vertices() * 3];
        let sq_distances: Vec<f64> = nearest.iter().map(|n| n.sq_distance).collect();
        let faces = nearest.iter().map(|n| self.faces()[n.triangle as usize]);
        let loss = loss_and_vertex_pulls(points.chunks_exact(3).map(point_at), &nearest, faces, &mut d_vertices);
        PointCloudLoss { loss, d_vertices, sq_distances, nearest }
    }
}

/// `L_pc = (1/P) Σ_x d(x)²` of points with their `nearest` surface points (0 for none), and its
/// gradient added to `d_vertices` (`(·, 3)` flat): each point's pull `−2 (x − p)/P` spread over
/// the corners of its face (`faces`, indices into `d_vertices`) by barycentric weight. Serial
/// sums in point order, so a caller that indexes a subset of the vertices gets the same bits.
pub(crate) fn loss_and_vertex_pulls(
    points: impl Iterator<Item = Vector3<f64>>,
    nearest: &[NearestPoint],
    faces: impl Iterator<Item = [u32; 3]>,
    d_vertices: &mut [f64],
) -> f64 {
    if nearest.is_empty() {
        return 0.0;
    }
    let inv_p = 1.0 / nearest.len() as f64;
    let loss = nearest.iter().map(|n| n.sq_distance).sum::<f64>() * inv_p;
    for ((x, n), face) in points.zip(nearest).zip(faces) {
        let pull = (x - n.point) * (-2.0 * inv_p);
        for (&vertex, &b) in face.iter().zip(&n.barycentric) {
            let d = &mut d_vertices[3 * vertex as usize..3 * vertex as usize + 3];
            for k in 0..3 {
                d[k] += b * pull[k];
            }
        }
    }
    loss
}

/// A point from 3 values.
pub(crate) fn point_at(p: &[f64]) -> Vector3<f64> {
    Vector3::new(p[0], p[1], p[2])
}

/// `(P, 3)` flat, finite.
pub(crate) fn check_points(points: &[f64]) -> Result<()> {
    if points.len() % 3 != 0 {
        return Err(ArmoError::Shape(format!(
            "points has {} values, not a multiple of 3: expected (P, 3) flat",
            points.len()
        )));
    }
    if let Some(i) = points.iter().position(|v| !v.is_finite()) {
        return Err(ArmoError::Value(format!("point {} has a non-finite coordinate ({})", i / 3, points[i])));
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests;

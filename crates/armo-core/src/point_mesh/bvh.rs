//! Nearest triangle of a mesh through a bounding volume hierarchy (parry's [`Bvh`]).
//!
//! parry 0.25 replaced its `Qbvh` with this binary [`Bvh`], which supports in-place leaf
//! updates ([`Bvh::insert_or_update_partially`]), refits and a best-first search
//! ([`Bvh::find_best`]) with caller-supplied box and leaf costs, so no tree of armo's own is
//! needed.
//!
//! The tree is built once for a topology over the triangles' axis-aligned bounding boxes
//! (AABBs). When the vertices move (every optimizer iteration), the leaves' boxes are
//! recomputed and the internal nodes refitted bottom-up ([`Bvh::refit_without_opt`]): the
//! topology of the tree is kept, so a refit costs one pass over the triangles and the nodes,
//! with no allocation. A refitted tree stays exact (every node still bounds its leaves); only
//! its quality (how much boxes overlap) drifts if the mesh deforms far from the pose it was
//! built in, which [`MeshBvh::rebuild`] resets.
//!
//! Queries are best-first ([`Bvh::find_best`]): children are visited nearest box first and a
//! subtree is pruned when the squared distance from the point to its box is not below the best
//! squared distance found so far. Leaves use armo's exact
//! [`closest_point_on_triangle`] rather than parry's triangle projection (see
//! [`super::point_triangle`]). Because a triangle's box contains the triangle, the box distance
//! is a lower bound of the triangle distance and the search is exact: the result equals the
//! brute-force minimum over all triangles (ties between equally near triangles may pick either).

use super::point_triangle::closest_point_on_triangle;
use super::{check_points, point_at, NearestPoint};
use crate::error::{ArmoError, Result};
use nalgebra::{Point3, Vector3};
use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::partitioning::{Bvh, BvhBuildStrategy, BvhNode};
use rayon::prelude::*;

/// Points per rayon task in the queries.
const POINTS_PER_TASK: usize = 32;

/// A triangle mesh with fixed topology and moving vertices, and a BVH over its triangles.
#[derive(Clone)]
pub struct MeshBvh {
    faces: Vec<[u32; 3]>,
    vertices: Vec<Vector3<f64>>,
    bvh: Bvh,
    /// False after [`MeshBvh::move_vertices`] until the next refit: exact queries are refused.
    tree_is_current: bool,
}

impl std::fmt::Debug for MeshBvh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MeshBvh")
            .field("n_vertices", &self.vertices.len())
            .field("n_faces", &self.faces.len())
            .finish_non_exhaustive()
    }
}

impl MeshBvh {
    /// Builds the tree for a mesh.
    ///
    /// # Shapes
    /// - `vertices`: `(N, 3)` flat, metres, any frame (queries use the same frame)
    /// - `faces`: `(F, 3)` vertex indices; degenerate triangles are allowed
    ///
    /// # Errors
    /// [`ArmoError::Shape`] if `vertices` is not a multiple of 3 long or a face indexes past
    /// `N`; [`ArmoError::Value`] if a coordinate is not finite.
    pub fn new(vertices: &[f64], faces: &[[u32; 3]]) -> Result<Self> {
        let vertices = check_vertices(vertices)?;
        check_faces(faces, vertices.len())?;
        let mut mesh = Self { faces: faces.to_vec(), vertices, bvh: Bvh::new(), tree_is_current: true };
        mesh.rebuild();
        Ok(mesh)
    }

    /// Moves the vertices (same topology) and refits the tree (see the module docs).
    ///
    /// # Errors
    /// [`ArmoError::Shape`] if `vertices` is not `(N, 3)` for this mesh's `N`;
    /// [`ArmoError::Value`] if a coordinate is not finite. The mesh is unchanged on error.
    pub fn update_vertices(&mut self, vertices: &[f64]) -> Result<()> {
        self.vertices = self.checked_same_shape(vertices)?;
        for (i, face) in self.faces.iter().enumerate() {
            self.bvh.insert_or_update_partially(triangle_aabb(&self.vertices, face), i as u32, 0.0);
        }
        self.bvh.refit_without_opt();
        self.tree_is_current = true;
        Ok(())
    }

    /// Moves the vertices without refitting the tree, for [`Self::requery_cached`] only, which
    /// needs no tree (an optimiser between exact refreshes saves the refit). Exact queries
    /// fail until [`Self::update_vertices`] refits the tree.
    ///
    /// # Errors
    /// As [`Self::update_vertices`].
    pub fn move_vertices(&mut self, vertices: &[f64]) -> Result<()> {
        self.vertices = self.checked_same_shape(vertices)?;
        self.tree_is_current = false;
        Ok(())
    }

    /// Refuses exact queries on a tree left stale by [`Self::move_vertices`].
    fn check_tree_is_current(&self) -> Result<()> {
        if self.tree_is_current {
            Ok(())
        } else {
            Err(ArmoError::Value(
                "the tree is out of date after move_vertices; call update_vertices before an exact query".into(),
            ))
        }
    }

    /// One face index (a `what`: hint or cached triangle) per point, each below F.
    fn check_one_face_per_point(&self, points: &[f64], faces: &[u32], what: &str) -> Result<()> {
        if faces.len() * 3 != points.len() {
            return Err(ArmoError::Shape(format!(
                "{} {what}s for {} points; give one per point",
                faces.len(),
                points.len() / 3
            )));
        }
        if let Some((i, t)) = faces.iter().enumerate().find(|(_, &t)| t as usize >= self.faces.len()) {
            return Err(ArmoError::Shape(format!(
                "{what} {t} of point {i} is out of range: the mesh has {} faces",
                self.faces.len()
            )));
        }
        Ok(())
    }

    /// `vertices` as points, if they are `(N, 3)` for this mesh's N and finite.
    fn checked_same_shape(&self, vertices: &[f64]) -> Result<Vec<Vector3<f64>>> {
        if vertices.len() != self.vertices.len() * 3 {
            return Err(ArmoError::Shape(format!(
                "vertices has {} values, but this mesh has {} vertices and needs {} (N, 3)",
                vertices.len(),
                self.vertices.len(),
                self.vertices.len() * 3
            )));
        }
        check_vertices(vertices)
    }

    /// Rebuilds the tree from scratch for the current vertices (restores its quality after
    /// large deformations; [`Self::update_vertices`] is enough for correctness).
    pub fn rebuild(&mut self) {
        let aabbs: Vec<Aabb> = self.faces.iter().map(|face| triangle_aabb(&self.vertices, face)).collect();
        self.bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &aabbs);
        self.tree_is_current = true;
    }

    /// Number of vertices N.
    pub fn n_vertices(&self) -> usize {
        self.vertices.len()
    }

    /// Number of faces F.
    pub fn n_faces(&self) -> usize {
        self.faces.len()
    }

    /// The faces, `(F, 3)`.
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }

    /// The current vertices, `(N,)` points, metres.
    pub fn vertices(&self) -> &[Vector3<f64>] {
        &self.vertices
    }

    /// The corners of triangle `f`.
    fn corners(&self, f: usize) -> [&Vector3<f64>; 3] {
        let [i, j, k] = self.faces[f];
        [&self.vertices[i as usize], &self.vertices[j as usize], &self.vertices[k as usize]]
    }

    /// Exact nearest point of the mesh surface to `point` (`None` for a mesh without faces).
    /// `point` must be finite.
    pub fn nearest(&self, point: &Vector3<f64>) -> Option<NearestPoint> {
        let p = Point3::from(*point);
        let (triangle, projection) = self.bvh.find_best(
            f64::INFINITY,
            |node: &BvhNode, _best| sq_distance_to_box(&p, node),
            |leaf, _best| {
                let [a, b, c] = self.corners(leaf as usize);
                let projection = closest_point_on_triangle(point, a, b, c);
                Some((projection.sq_distance, projection))
            },
        )?;
        Some(NearestPoint::from_projection(triangle, &projection.1))
    }

    /// Exact nearest point, with the search bounded from the start by the distance to `hint`
    /// (a triangle that is probably near, e.g. the nearest one of the last refresh): the same
    /// answer as [`Self::nearest`] (up to ties), with less of the tree visited.
    pub fn nearest_from_hint(&self, point: &Vector3<f64>, hint: u32) -> Option<NearestPoint> {
        let [a, b, c] = self.corners(hint as usize);
        let hinted = NearestPoint::from_projection(hint, &closest_point_on_triangle(point, a, b, c));
        // Strictly below the bound is searched; the hint itself must stay a candidate.
        let bound = hinted.sq_distance * (1.0 + 1e-9) + f64::MIN_POSITIVE;
        let p = Point3::from(*point);
        let found = self.bvh.find_best(
            bound,
            |node: &BvhNode, _best| sq_distance_to_box(&p, node),
            |leaf, _best| {
                let [a, b, c] = self.corners(leaf as usize);
                let projection = closest_point_on_triangle(point, a, b, c);
                Some((projection.sq_distance, projection))
            },
        );
        Some(match found {
            Some((triangle, projection)) if projection.1.sq_distance < hinted.sq_distance => {
                NearestPoint::from_projection(triangle, &projection.1)
            }
            _ => hinted,
        })
    }

    /// [`Self::query`] with one hint triangle per point ([`Self::nearest_from_hint`]): exact.
    ///
    /// # Errors
    /// As [`Self::query`] and [`Self::requery_cached`].
    pub fn query_from_hints(&self, points: &[f64], hints: &[u32]) -> Result<Vec<NearestPoint>> {
        check_points(points)?;
        self.check_tree_is_current()?;
        self.check_one_face_per_point(points, hints, "hint")?;
        Ok(points
            .par_chunks(3 * POINTS_PER_TASK)
            .zip(hints.par_chunks(POINTS_PER_TASK))
            .flat_map_iter(|(chunk, hs)| {
                chunk.chunks_exact(3).zip(hs).map(|(p, &h)| self.nearest_from_hint(&point_at(p), h).unwrap_or(NearestPoint::NONE))
            })
            .collect())
    }

    /// The nearest point of the mesh surface to each point, through the tree: exact.
    ///
    /// # Shapes
    /// - `points`: `(P, 3)` flat, metres, the mesh's frame
    /// - returns `(P,)`, in the order of `points`
    ///
    /// # Errors
    /// [`ArmoError::Shape`] for a bad `points` length, or points given to a mesh without
    /// faces; [`ArmoError::Value`] for a non-finite coordinate.
    pub fn query(&self, points: &[f64]) -> Result<Vec<NearestPoint>> {
        check_points(points)?;
        self.check_tree_is_current()?;
        if self.faces.is_empty() && !points.is_empty() {
            return Err(ArmoError::Shape(
                "the mesh has no faces, so points have no nearest surface point".into(),
            ));
        }
        Ok(points
            .par_chunks(3 * POINTS_PER_TASK)
            .flat_map_iter(|chunk| {
                chunk.chunks_exact(3).map(|p| {
                    // With faces and a finite point the search always finds a face; the brute
                    // force covers squared distances that overflow to infinity.
                    let p = point_at(p);
                    self.nearest(&p).or_else(|| self.nearest_brute_force(&p)).unwrap_or(NearestPoint::NONE)
                })
            })
            .collect())
    }

    /// The closest point on a previously found triangle per point, without searching the
    /// tree: cheap, exact for the given triangles, an upper bound of the true distance. The
    /// optimizer calls it between exact refreshes ([`Self::query`]), while the vertices move
    /// little.
    ///
    /// # Shapes
    /// - `points`: `(P, 3)` flat, metres
    /// - `triangles`: `(P,)` face indices, e.g. the `triangle` fields of an earlier query
    ///
    /// # Errors
    /// [`ArmoError::Shape`] if the lengths disagree or a triangle index is not below F;
    /// [`ArmoError::Value`] for a non-finite coordinate.
    pub fn requery_cached(&self, points: &[f64], triangles: &[u32]) -> Result<Vec<NearestPoint>> {
        check_points(points)?;
        self.check_one_face_per_point(points, triangles, "cached triangle")?;
        Ok(points
            .par_chunks(3 * POINTS_PER_TASK)
            .zip(triangles.par_chunks(POINTS_PER_TASK))
            .flat_map_iter(|(chunk, tris)| {
                chunk.chunks_exact(3).zip(tris).map(|(p, &t)| {
                    let [a, b, c] = self.corners(t as usize);
                    NearestPoint::from_projection(t, &closest_point_on_triangle(&point_at(p), a, b, c))
                })
            })
            .collect())
    }

    /// The nearest point by testing every triangle (no tree): the reference for tests, and
    /// the fallback for tiny meshes. Ties go to the lowest face index.
    pub fn nearest_brute_force(&self, point: &Vector3<f64>) -> Option<NearestPoint> {
        let mut best: Option<NearestPoint> = None;
        for f in 0..self.faces.len() {
            let [a, b, c] = self.corners(f);
            let projection = closest_point_on_triangle(point, a, b, c);
            if best.is_none_or(|b| projection.sq_distance < b.sq_distance) {
                best = Some(NearestPoint::from_projection(f as u32, &projection));
            }
        }
        best
    }
}

/// Squared distance from `p` to a node's box (0 inside).
fn sq_distance_to_box(p: &Point3<f64>, node: &BvhNode) -> f64 {
    let (mins, maxs) = (node.mins(), node.maxs());
    let mut sq = 0.0;
    for k in 0..3 {
        let d = (mins[k] - p[k]).max(p[k] - maxs[k]).max(0.0);
        sq += d * d;
    }
    sq
}

fn triangle_aabb(vertices: &[Vector3<f64>], face: &[u32; 3]) -> Aabb {
    let [a, b, c] = face.map(|i| vertices[i as usize]);
    Aabb::new(Point3::from(a.inf(&b).inf(&c)), Point3::from(a.sup(&b).sup(&c)))
}

/// `(N, 3)` flat → points, checking length and finiteness.
pub(crate) fn check_vertices(vertices: &[f64]) -> Result<Vec<Vector3<f64>>> {
    if vertices.len() % 3 != 0 {
        return Err(ArmoError::Shape(format!(
            "vertices has {} values, not a multiple of 3: expected (N, 3) flat",
            vertices.len()
        )));
    }
    if let Some(i) = vertices.iter().position(|v| !v.is_finite()) {
        return Err(ArmoError::Value(format!(
            "vertex {} has a non-finite coordinate ({})",
            i / 3,
            vertices[i]
        )));
    }
    Ok(vertices.chunks_exact(3).map(point_at).collect())
}

/// Every face index must be below `n_vertices`.
pub(crate) fn check_faces(faces: &[[u32; 3]], n_vertices: usize) -> Result<()> {
    if let Some((f, face)) = faces.iter().enumerate().find(|(_, face)| face.iter().any(|&i| i as usize >= n_vertices)) {
        return Err(ArmoError::Shape(format!(
            "face {f} is {face:?}, but there are only {n_vertices} vertices (indices must be below {n_vertices})"
        )));
    }
    Ok(())
}

//! The Gauss–Newton normal equations of one frame's data terms (see [`super`] for the
//! residuals and their weights).

use super::jacobians::{FrameColumns, PoseJacobian};
use crate::body_model::BodyModel;
use crate::camera::Camera;
use crate::error::Result;
use crate::kinematics::forward_kinematics;
use crate::objective::keypoint_term::is_observed;
use crate::objective::point_cloud_term::NearestTriangles;
use crate::objective::robust::geman_mcclure_derivative;
use crate::objective::{FrameData, ObjectiveWeights};
use crate::params::Params;
use crate::point_mesh::closest_point_on_triangle;
use crate::skinning::{keypoint_positions, skin_vertex_subset};
use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::{Accum, Mat, Par};
use nalgebra::Vector3;

/// One frame's `H_t = Σ ω Jᵀ J` of the keypoint and point-cloud residuals, and the gradient
/// `Σ 2 ω Jᵀ r` of the same terms (the exact gradient of the objective's data terms, which the
/// tests compare with [`crate::objective`]), over the columns of [`FrameColumns`]: the frame's
/// own n variables, then the s shared ones (w = n + s).
pub struct FrameSystem {
    /// `H_t`, `(w, w)`, already including the factor 2 of `∂(ω r²)`.
    pub hessian: Mat<f64>,
    /// `∂(λ_kp L_kp + λ_pc L_pc)/T` with respect to the columns' variables, `(w,)`.
    pub gradient: Vec<f64>,
}

/// Builds frame `t`'s [`FrameSystem`]: the objective's keypoint and point-cloud terms weighted by
/// `inv_t = 1/T`; `nearest` must hold the nearest triangles of the frame's cloud at `params`
/// (an exact refresh of [`crate::objective::Objective::evaluate_cached`] leaves them there).
#[allow(clippy::too_many_arguments)] // the frame's inputs, each used once
pub fn frame_system(
    model: &BodyModel,
    cameras: &[Camera],
    frame: &FrameData<'_>,
    weights: &ObjectiveWeights,
    params: &Params,
    t: usize,
    inv_t: f64,
    columns: &FrameColumns,
    nearest: &NearestTriangles,
) -> Result<FrameSystem> {
    let n = columns.width();
    let rotvecs = &params.rotvecs[t];
    let gamma = params.translations[t];
    let transforms = forward_kinematics(model, &params.bone_scales, rotvecs);
    let mut jacobian = PoseJacobian::new(model, &transforms, rotvecs, params.scale, columns);
    let mut column = vec![Vector3::zeros(); n];
    let mut along = vec![0.0; n];
    // Rows of √(2ω) J and the matching √(2ω) r, one per scalar residual.
    let mut rows: Vec<f64> = Vec::new();
    let mut residuals: Vec<f64> = Vec::new();
    // Per row, the keypoint whose offset columns it touches (NO_KEYPOINT for cloud rows).
    let mut row_keypoints: Vec<usize> = Vec::new();

    let k_count = model.n_keypoints();
    if weights.keypoints > 0.0 && k_count > 0 {
        let mut flat = vec![0.0; k_count * 3];
        keypoint_positions(model, &transforms, params.scale, &gamma, &params.keypoint_offsets, &mut flat);
        for (k, blend) in model.keypoint_blends().iter().enumerate() {
            let p = Vector3::new(flat[3 * k], flat[3 * k + 1], flat[3 * k + 2]);
            let mut filled = false;
            for (c, camera) in cameras.iter().enumerate() {
                let obs = &frame.keypoints_px[(c * k_count + k) * 3..(c * k_count + k) * 3 + 3];
                if !is_observed(obs) {
                    continue;
                }
                let Some((pixel, projection)) = camera.project_with_jacobian(&p) else { continue };
                if !filled {
                    jacobian.keypoint(k, blend, params.keypoint_offsets.get(k), &mut column);
                    filled = true;
                }
                let r = [pixel.x - obs[0], pixel.y - obs[1]];
                let q = r[0] * r[0] + r[1] * r[1];
                // IRLS: ρ(q) ≤ ρ(q₀) + ρ'(q₀)(q − q₀), so the weight of r² is ρ'(q₀).
                let omega = weights.keypoints * inv_t * obs[2] * geman_mcclure_derivative(q, weights.geman_mcclure_scale_px);
                let root = (2.0 * omega).sqrt();
                for (axis, &ra) in r.iter().enumerate() {
                    let row = projection.row(axis);
                    rows.extend(column.iter().map(|col| root * row.dot(&col.transpose())));
                    residuals.push(root * ra);
                    row_keypoints.push(k);
                }
            }
        }
    }
    if weights.point_cloud > 0.0 && !frame.points.is_empty() {
        if let Some(triangles) = nearest.triangles_for(frame.points.len()) {
            // Only the corners of the nearest triangles are posed.
            let (corners, local_faces) = nearest.corners();
            let mut posed = vec![0.0; corners.len() * 3];
            skin_vertex_subset(model, &transforms, params.scale, &gamma, corners, &mut posed);
            let corner = |i: u32| Vector3::new(posed[3 * i as usize], posed[3 * i as usize + 1], posed[3 * i as usize + 2]);
            let omega = weights.point_cloud * inv_t / frame.points.len() as f64;
            let root = (2.0 * omega).sqrt();
            for ((x, &tri), local) in frame.points.iter().zip(triangles).zip(local_faces) {
                let face = model.faces()[tri as usize];
                let (a, b, c) = (corner(local[0]), corner(local[1]), corner(local[2]));
                let projection = closest_point_on_triangle(x, &a, &b, &c);
                let e = x - projection.point;
                let distance = e.norm();
                // Point to plane: the residual along the direction to the nearest point (the
                // face normal inside the face) has value `distance` and the exact gradient.
                let normal = if distance > 1e-12 {
                    e / distance
                } else {
                    match (b - a).cross(&(c - a)).try_normalize(1e-300) {
                        Some(nrm) => nrm,
                        None => continue,
                    }
                };
                if projection.barycentric.iter().any(|&b| b <= 0.0) {
                    jacobian.surface_point(face, projection.barycentric, &mut column);
                    // On an edge or a corner the distance curves in more than one direction
                    // (to a line, to a point): point to point, r = x − p, ∂r = −∂p.
                    for axis in 0..3 {
                        rows.extend(column.iter().map(|col| -root * col[axis]));
                        residuals.push(root * e[axis]);
                        row_keypoints.push(NO_KEYPOINT);
                    }
                } else {
                    // r = n·(x − p): ∂r = −n·∂p.
                    jacobian.surface_point_along(face, projection.barycentric, &(normal * -root), &mut along);
                    rows.extend_from_slice(&along);
                    residuals.push(root * distance);
                    row_keypoints.push(NO_KEYPOINT);
                }
            }
        }
    }
    let hessian = gram_of_rows(&rows, n, columns.shared_offsets(), &row_keypoints);
    let mut gradient = vec![0.0; n];
    for (i, &r) in residuals.iter().enumerate() {
        for (g, &jv) in gradient.iter_mut().zip(&rows[i * n..(i + 1) * n]) {
            *g += jv * r;
        }
    }
    Ok(FrameSystem { hessian, gradient })
}

/// [`frame_system`]'s row tag of a residual that no keypoint offset moves.
const NO_KEYPOINT: usize = usize::MAX;

/// `JᵀJ`, `(w, w)`, of the residual rows `rows` (`(m, w)` row-major). The keypoint offsets' 3K
/// columns, the last ones (from `offsets.first`), are zero in every row but those of their own
/// keypoint (`row_keypoints`, one per row): the dense columns' block is one triangular product,
/// and each keypoint row adds its three offset entries' products alone, instead of a dense
/// product over all 3K columns, which most of the shape stage's time went into.
pub(crate) fn gram_of_rows(rows: &[f64], w: usize, offsets: OffsetColumns, row_keypoints: &[usize]) -> Mat<f64> {
    let m = rows.len() / w.max(1);
    let dense = offsets.first.min(w);
    // rows is (m, w) row-major; as a faer matrix (w, m) column-major it is Jᵀ.
    let jt = faer::MatRef::from_column_major_slice(rows, w, m);
    let jt_dense = jt.subrows(0, dense);
    let mut hessian = Mat::<f64>::zeros(w, w);
    // JᵀJ is symmetric: its lower half by a triangular product, mirrored below.
    triangular::matmul(
        hessian.as_mut().submatrix_mut(0, 0, dense, dense),
        BlockStructure::TriangularLower,
        Accum::Replace,
        jt_dense,
        BlockStructure::Rectangular,
        jt_dense.transpose(),
        BlockStructure::Rectangular,
        1.0,
        Par::Seq,
    );
    if offsets.count > 0 {
        // The offset rows of H against the dense columns, row-major (contiguous per row here),
        // copied into the column-major H after.
        let mut cross = vec![0.0; 3 * offsets.count * dense];
        for (row, &k) in rows.chunks_exact(w).zip(row_keypoints) {
            if k >= offsets.count {
                continue;
            }
            let first = offsets.first + 3 * k;
            for a in 0..3 {
                let va = row[first + a];
                let out = &mut cross[(3 * k + a) * dense..(3 * k + a + 1) * dense];
                for (o, &vj) in out.iter_mut().zip(&row[..dense]) {
                    *o += va * vj;
                }
                for b in 0..=a {
                    hessian[(first + a, first + b)] += va * row[first + b];
                }
            }
        }
        for (r, values) in cross.chunks_exact(dense.max(1)).enumerate() {
            for (j, &v) in values.iter().enumerate() {
                hessian[(offsets.first + r, j)] = v;
            }
        }
    }
    for j in 0..w {
        for i in j + 1..w {
            hessian[(j, i)] = hessian[(i, j)];
        }
    }
    hessian
}

/// Where the keypoint offsets' columns start in a frame's Jacobian, and how many keypoints have
/// them (three columns each, the last ones).
#[derive(Clone, Copy, Debug)]
pub(crate) struct OffsetColumns {
    pub first: usize,
    pub count: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gram_matrix_of_rows_with_offset_columns_is_the_dense_product() {
        let mut next = crate::fit::levenberg_marquardt::uniform_numbers(3);
        let (dense, keypoints) = (7, 4);
        let w = dense + 3 * keypoints;
        // Keypoint rows touch their own keypoint's three offset columns; cloud rows none.
        let tags: Vec<usize> = vec![0, 0, 3, NO_KEYPOINT, 1, 3, NO_KEYPOINT, 2, 2, 0];
        let mut rows = Vec::new();
        for &k in &tags {
            for c in 0..w {
                let own = c < dense || (k != NO_KEYPOINT && (c - dense) / 3 == k);
                rows.push(if own { next() } else { 0.0 });
            }
        }
        let got = gram_of_rows(&rows, w, OffsetColumns { first: dense, count: keypoints }, &tags);
        for a in 0..w {
            for b in 0..w {
                let want: f64 = rows.chunks_exact(w).map(|r| r[a] * r[b]).sum();
                assert!((got[(a, b)] - want).abs() < 1e-14, "H[{a}][{b}] = {}, the dense product gives {want}", got[(a, b)]);
            }
        }
    }
}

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
                    }
                } else {
                    // r = n·(x − p): ∂r = −n·∂p.
                    jacobian.surface_point_along(face, projection.barycentric, &(normal * -root), &mut along);
                    rows.extend_from_slice(&along);
                    residuals.push(root * distance);
                }
            }
        }
    }
    let m = residuals.len();
    // rows is (m, n) row-major; as a faer matrix (n, m) column-major it is Jᵀ.
    let jt = faer::MatRef::from_column_major_slice(&rows, n, m);
    // JᵀJ is symmetric: its lower half by a triangular product, mirrored.
    let mut hessian = Mat::<f64>::zeros(n, n);
    triangular::matmul(
        hessian.as_mut(),
        BlockStructure::TriangularLower,
        Accum::Replace,
        jt,
        BlockStructure::Rectangular,
        jt.transpose(),
        BlockStructure::Rectangular,
        1.0,
        Par::Seq,
    );
    for j in 0..n {
        for i in j + 1..n {
            hessian[(j, i)] = hessian[(i, j)];
        }
    }
    let mut gradient = vec![0.0; n];
    for (i, &r) in residuals.iter().enumerate() {
        for (g, &jv) in gradient.iter_mut().zip(&rows[i * n..(i + 1) * n]) {
            *g += jv * r;
        }
    }
    Ok(FrameSystem { hessian, gradient })
}

//! The Gauss–Newton system of a batch (see [`super`] for the residuals and their weights): each
//! frame's normal equations ([`super::normal_equations`]), the rest-pose pull's and the priors'
//! curvatures and the temporal term's coupling of neighbouring frames, and the products with it
//! that the damped steps and the verdict need.

use super::jacobians::FrameColumns;
use super::normal_equations::frame_system;
use crate::body_model::BodyModel;
use crate::error::Result;
use crate::kinematics::masked_rotvec;
use crate::objective::point_cloud_term::NearestTriangles;
use crate::objective::Objective;
use crate::params::Params;
use rayon::prelude::*;

/// Smallest |θ| (radians) in the rest-pose pull's IRLS weight: below it the majoriser's
/// curvature would pin components near 0, which then leave it only geometrically slowly
/// (measured: 1e-3 rad took half as many more iterations in the shape stage and stopped higher).
const REST_POSE_FLOOR_RAD: f64 = 5e-2;
/// Smallest frame-to-frame change (radians or metres) in the temporal term's IRLS weight.
const TEMPORAL_FLOOR: f64 = 1e-6;

/// The temporal term's rotation change `θ^{t+1} − θ^t` from frame t to t+1, per joint (masked
/// rotation vectors, as the objective takes them; radians).
pub(super) fn rotation_change(model: &BodyModel, params: &Params, t: usize) -> Vec<nalgebra::Vector3<f64>> {
    (0..model.n_joints())
        .map(|j| masked_rotvec(model, j, &params.rotvecs[t + 1][j]) - masked_rotvec(model, j, &params.rotvecs[t][j]))
        .collect()
}

/// The Gauss–Newton matrix of a batch, in blocks (n variables per frame, s shared):
///
/// ```text
/// [ H_0  C_0            B_0 ]      C_t = −diag(c_t), the temporal term's coupling of t and t+1
/// [ C_0  H_1  ...       B_1 ]      B_t = ∂²/∂(frame t)∂(shared), H_s = ∂²/∂(shared)²
/// [      ...  ...       ... ]
/// [ B_0ᵀ B_1ᵀ ...       H_s ]      (the couplings are all 0 whenever s > 0)
/// ```
pub(super) struct System {
    /// `H_t`, `(T,)` of `(n, n)`.
    pub(super) diagonal: Vec<faer::Mat<f64>>,
    /// `c_t`, `(T−1,)` of `(n,)`.
    pub(super) coupling: Vec<Vec<f64>>,
    /// `B_t`, `(T,)` of `(n, s)`.
    pub(super) cross: Vec<faer::Mat<f64>>,
    /// `H_s`, `(s, s)`.
    pub(super) shared: faer::Mat<f64>,
}

/// The Gauss–Newton [`System`] at `params`: data terms, rest-pose pull, the keypoint-offset and
/// bone-scale priors and the temporal term.
pub(super) fn gauss_newton_system(
    model: &BodyModel,
    objective: &Objective<'_>,
    params: &Params,
    columns: &FrameColumns,
    cache: &[NearestTriangles],
) -> Result<System> {
    let t_frames = params.n_frames();
    let inv_t = 1.0 / t_frames as f64;
    let w = objective.weights();
    let (n, s) = (columns.len(), columns.shared.len());
    let full: Vec<faer::Mat<f64>> = (0..t_frames)
        .into_par_iter()
        .map(|t| {
            frame_system(model, objective.cameras(), objective.frame_data(t), w, params, t, inv_t, columns, &cache[t])
                .map(|s| s.hessian)
        })
        .collect::<Result<_>>()?;
    let mut shared = faer::Mat::<f64>::zeros(s, s);
    let mut cross = Vec::with_capacity(t_frames);
    let mut diagonal = Vec::with_capacity(t_frames);
    for h in full {
        if s == 0 {
            diagonal.push(h);
            cross.push(faer::Mat::zeros(n, 0));
            continue;
        }
        shared += h.submatrix(n, n, s, s);
        cross.push(h.submatrix(0, n, n, s).to_owned());
        diagonal.push(h.submatrix(0, 0, n, n).to_owned());
    }
    // The priors λ_δ Σ‖δ‖² and λ_α2 Σ (α − 1)² (not divided by T), exactly quadratic.
    let first_offset = s - 3 * columns.shared.n_offsets;
    for i in first_offset..s {
        shared[(i, i)] += 2.0 * w.keypoint_offsets;
    }
    let first_group = usize::from(columns.shared.scale);
    for i in first_group..first_group + columns.shared.groups.len() {
        shared[(i, i)] += 2.0 * w.bone_scale_prior;
    }
    let n_t = columns.n_translations();
    for (t, h) in diagonal.iter_mut().enumerate() {
        for (c, &(joint, axis)) in columns.rotations.iter().enumerate() {
            let theta = params.rotvecs[t][joint][axis].abs().max(REST_POSE_FLOOR_RAD);
            h[(n_t + c, n_t + c)] += w.rest_pose * inv_t / theta;
        }
    }
    let mut coupling = Vec::with_capacity(t_frames.saturating_sub(1));
    if w.temporal > 0.0 && t_frames > 1 {
        let scale = w.temporal / (t_frames - 1) as f64;
        for t in 0..t_frames - 1 {
            let rot_norm = rotation_change(model, params, t).iter().map(|d| d.norm_squared()).sum::<f64>().sqrt();
            let trans_norm = (params.translations[t + 1] - params.translations[t]).norm();
            let c_rot = scale / rot_norm.max(TEMPORAL_FLOOR);
            let c_trans = scale / trans_norm.max(TEMPORAL_FLOOR);
            let c: Vec<f64> = (0..n).map(|i| if i < n_t { c_trans } else { c_rot }).collect();
            for (i, &ci) in c.iter().enumerate() {
                diagonal[t][(i, i)] += ci;
                diagonal[t + 1][(i, i)] += ci;
            }
            coupling.push(c);
        }
    } else {
        coupling = vec![vec![0.0; n]; t_frames.saturating_sub(1)];
    }
    Ok(System { diagonal, coupling, cross, shared })
}

impl System {
    /// `H v`, v packed as [`crate::fit::layout::Layout`] packs it (the s shared variables, then frame by frame).
    pub(super) fn apply(&self, v: &[f64]) -> Vec<f64> {
        let s = self.shared.nrows();
        let n = self.diagonal.first().map_or(0, |h| h.nrows());
        let (shared, frames) = v.split_at(s);
        // Column by column (faer stores columns contiguously), each entry summed in column order.
        let times = |h: &faer::Mat<f64>, a: &[f64], out: &mut [f64]| {
            for (j, &aj) in a.iter().enumerate().take(h.ncols()) {
                for (o, &hij) in out.iter_mut().zip(h.col_as_slice(j)) {
                    *o += hij * aj;
                }
            }
        };
        let mut out = vec![0.0; v.len()];
        let (out_shared, out_frames) = out.split_at_mut(s);
        times(&self.shared, shared, out_shared);
        for (t, (h, b)) in self.diagonal.iter().zip(&self.cross).enumerate() {
            let frame = &frames[t * n..(t + 1) * n];
            let o = &mut out_frames[t * n..(t + 1) * n];
            times(h, frame, o);
            times(b, shared, o);
            for (j, os) in out_shared.iter_mut().enumerate() {
                *os += b.col_as_slice(j).iter().zip(frame).map(|(bij, fi)| bij * fi).sum::<f64>();
            }
        }
        for (t, c) in self.coupling.iter().enumerate() {
            for (i, ci) in c.iter().enumerate() {
                out_frames[t * n + i] -= ci * frames[(t + 1) * n + i];
                out_frames[(t + 1) * n + i] -= ci * frames[t * n + i];
            }
        }
        out
    }

    /// `ΔᵀHΔ`.
    pub(super) fn quadratic_form(&self, step: &[f64]) -> f64 {
        step.iter().zip(self.apply(step)).map(|(a, b)| a * b).sum()
    }

    /// The damping's scaling D: diag(H), floored at 1e-9 of its largest entry; packed.
    pub(super) fn damping_diagonal(&self) -> Vec<f64> {
        let diagonal = || std::iter::once(&self.shared).chain(&self.diagonal).flat_map(|h| (0..h.nrows()).map(move |i| h[(i, i)]));
        let floor = 1e-9 * diagonal().fold(0.0_f64, f64::max).max(1e-300);
        diagonal().map(|d| d + floor).collect()
    }
}


#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn system_products_match_the_dense_matrix() {
        let (t_frames, n, s) = (4, 3, 2);
        let mut next = super::super::uniform_numbers(5);
        let shared = faer::Mat::from_fn(s, s, |_, _| next());
        let shared = &shared + shared.transpose();
        let diagonal: Vec<faer::Mat<f64>> = (0..t_frames)
            .map(|_| {
                let h = faer::Mat::from_fn(n, n, |_, _| next());
                &h + h.transpose()
            })
            .collect();
        let cross: Vec<faer::Mat<f64>> = (0..t_frames).map(|_| faer::Mat::from_fn(n, s, |_, _| next())).collect();
        let coupling: Vec<Vec<f64>> = (0..t_frames - 1).map(|_| (0..n).map(|_| next()).collect()).collect();
        let size = s + t_frames * n;
        // Dense, packed shared first: H[t][t] = H_t, H[t][t+1] = −diag(c_t), H[t][s] = B_t.
        let dense = faer::Mat::from_fn(size, size, |i, j| match (i < s, j < s) {
            (true, true) => shared[(i, j)],
            (false, true) => cross[(i - s) / n][((i - s) % n, j)],
            (true, false) => cross[(j - s) / n][((j - s) % n, i)],
            (false, false) => {
                let (ti, tj, a, b) = ((i - s) / n, (j - s) / n, (i - s) % n, (j - s) % n);
                if ti == tj {
                    diagonal[ti][(a, b)]
                } else if ti.abs_diff(tj) == 1 && a == b {
                    -coupling[ti.min(tj)][a]
                } else {
                    0.0
                }
            }
        });
        let system = System { diagonal, coupling, cross, shared };
        let v: Vec<f64> = (0..size).map(|_| next()).collect();
        let product = system.apply(&v);
        for (i, p) in product.iter().enumerate() {
            let want: f64 = (0..size).map(|j| dense[(i, j)] * v[j]).sum();
            assert!((p - want).abs() < 1e-12, "row {i}: {p} vs {want}");
        }
        let form: f64 = (0..size).map(|i| v[i] * (0..size).map(|j| dense[(i, j)] * v[j]).sum::<f64>()).sum();
        assert!((system.quadratic_form(&v) - form).abs() < 1e-12);
    }
}

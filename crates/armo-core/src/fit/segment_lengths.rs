//! The shape stage's starting shape from triangulated segment lengths.
//!
//! Two keypoints on one rigid body of the skeleton keep their distance in every pose: a joint
//! keypoint sits at the origin of its joint's frame, rigid with that frame and its parent's; a
//! vertex keypoint whose carrier holds at least [`RIGID_WEIGHT`] of its skinning weight is (close
//! to) rigid with the carrier's frame; joints without a free rotation join their parent's body.
//! For every such pair the median over the shape frames of the triangulated distance `d_p` is a
//! segment length of this mouse, and the model's rest distance `m_p(σ, α)` (posed at rest with
//! the scales) must match it. With `u = (log σ, log α_g)` over the groups the pairs touch,
//!
//! ```text
//! min_u  Σ_p (log d_p − log m_p(u))² + λ Σ_g (log α_g)²        (λ = BONE_SCALE_PRIOR)
//! ```
//!
//! solved by damped Gauss–Newton on a central-difference Jacobian (a handful of variables, an
//! initialisation: not a gradient of the objective), then clamped into the bounds. The prior
//! settles what the pairs leave open (σ against a common factor of the α's).

use crate::body_model::BodyModel;
use crate::camera::Camera;
use crate::error::Result;
use crate::params::Params;
use crate::pose::{pose, PoseRequest};
use crate::triangulation::{triangulate_frames, TriangulationOptions};
use nalgebra::{DMatrix, DVector, Vector3};

/// Share of a vertex keypoint's skinning weight its carrier must hold for the keypoint to count
/// as rigid with the carrier's bone.
pub const RIGID_WEIGHT: f64 = 0.9;
/// λ of the log-α prior.
pub const BONE_SCALE_PRIOR: f64 = 0.1;
/// Shortest rest segment used, metres: shorter ones are mostly triangulation noise.
pub const MIN_SEGMENT_M: f64 = 0.003;
/// Frames in which both ends of a segment must triangulate for its length to count.
pub const MIN_SEGMENT_FRAMES: usize = 3;

/// The rigid bodies of the skeleton: joint `j`'s body is its own, or its parent's when it has
/// no free rotation component.
fn bodies(model: &BodyModel) -> Vec<usize> {
    let mut body: Vec<usize> = (0..model.n_joints()).collect();
    for j in 0..model.n_joints() {
        if let Some(p) = model.parents()[j] {
            if model.dof_masks()[j].iter().all(|free| !free) {
                body[j] = body[p]; // parents come first, so body[p] is final
            }
        }
    }
    body
}

/// Pairs of keypoints `(a, b)`, `a < b`, on one rigid body: their distance does not depend on the pose.
pub fn rigid_pairs(model: &BodyModel) -> Vec<(usize, usize)> {
    let body = bodies(model);
    let on: Vec<Vec<usize>> = model
        .keypoint_blends()
        .iter()
        .zip(model.keypoints())
        .map(|(blend, kp)| match kp.source {
            crate::body_model::KeypointSource::Joint(j) => {
                let mut b = vec![body[j]];
                if let Some(p) = model.parents()[j] {
                    b.push(body[p]);
                }
                b
            }
            crate::body_model::KeypointSource::Vertices(_) => {
                let total: f64 = blend.terms.iter().map(|t| t.2).sum();
                let carried: f64 = blend
                    .terms
                    .iter()
                    .filter(|t| body[t.0] == body[blend.carrier])
                    .map(|t| t.2)
                    .sum();
                if carried >= RIGID_WEIGHT * total {
                    vec![body[blend.carrier]]
                } else {
                    Vec::new()
                }
            }
        })
        .collect();
    let mut pairs = Vec::new();
    for a in 0..on.len() {
        for b in a + 1..on.len() {
            if on[a].iter().any(|x| on[b].contains(x)) {
                pairs.push((a, b));
            }
        }
    }
    pairs
}

/// The rest distances `m_p` of `pairs` at overall scale `scale` and bone scales `bone_scales`.
fn model_lengths(
    model: &BodyModel,
    pairs: &[(usize, usize)],
    bone_scales: &[f64],
    scale: f64,
) -> Result<Vec<f64>> {
    let mut params = Params::rest(model.n_joints(), 1);
    params.bone_scales = bone_scales.to_vec();
    params.scale = scale;
    let posed = pose(model, &params, PoseRequest::KEYPOINTS)?.keypoints;
    let at = |k: usize| Vector3::new(posed[3 * k], posed[3 * k + 1], posed[3 * k + 2]);
    Ok(pairs.iter().map(|&(a, b)| (at(a) - at(b)).norm()).collect())
}

/// σ and the bone scales (`(J,)`, groups shared) from the triangulated segment lengths of the
/// frames in `keypoints_px` (`(S, C, K, 3)` flat), starting from `initial_scale`; None when no
/// rigid segment triangulates in enough frames (the caller keeps its own start).
pub fn shape_from_segment_lengths(
    model: &BodyModel,
    cameras: &[Camera],
    keypoints_px: &[f64],
    n_frames: usize,
    triangulation: &TriangulationOptions,
    initial_scale: f64,
) -> Result<Option<(f64, Vec<f64>)>> {
    let k = model.n_keypoints();
    let candidates = rigid_pairs(model);
    let rest = model_lengths(model, &candidates, &vec![1.0; model.n_joints()], 1.0)?;
    let tri = triangulate_frames(cameras, keypoints_px, n_frames, k, triangulation)?;
    let point = |t: usize, i: usize| {
        let p = &tri.points[(t * k + i) * 3..(t * k + i) * 3 + 3];
        Vector3::new(p[0], p[1], p[2])
    };
    // Each usable segment with the median of its triangulated lengths.
    let mut pairs = Vec::new();
    let mut measured = Vec::new();
    let mut base = Vec::new(); // rest lengths of the kept pairs
    for (&(a, b), &m) in candidates.iter().zip(&rest) {
        if m < MIN_SEGMENT_M {
            continue;
        }
        let mut lengths: Vec<f64> = (0..n_frames)
            .map(|t| (point(t, a) - point(t, b)).norm())
            .filter(|d| d.is_finite() && *d > 0.0)
            .collect();
        if lengths.len() < MIN_SEGMENT_FRAMES {
            continue;
        }
        lengths.sort_by(f64::total_cmp);
        pairs.push((a, b));
        base.push(m);
        measured.push(lengths[lengths.len() / 2].ln());
    }
    if pairs.is_empty() {
        return Ok(None);
    }
    // The groups whose scale some segment's rest length depends on.
    let n_groups = model.parts().bone_group_names.len();
    let groups = model.bone_groups();
    let with_group = |values: &[f64]| -> Vec<f64> {
        // values: (log σ, log α per group)
        groups
            .iter()
            .map(|g| g.map_or(1.0, |g| values[1 + g].exp()))
            .collect()
    };
    let mut touched = vec![false; n_groups];
    for (g, flag) in touched.iter_mut().enumerate() {
        let mut u = vec![0.0; 1 + n_groups];
        u[1 + g] = 0.1;
        let moved = model_lengths(model, &pairs, &with_group(&u), 1.0)?;
        *flag = moved
            .iter()
            .zip(&base)
            .any(|(x, y)| (x - y).abs() > 1e-9 * y.max(1e-9));
    }
    let free: Vec<usize> = std::iter::once(0)
        .chain((0..n_groups).filter(|&g| touched[g]).map(|g| 1 + g))
        .collect();
    let residuals = |u: &[f64]| -> Result<DVector<f64>> {
        let lengths = model_lengths(model, &pairs, &with_group(u), u[0].exp())?;
        let data = lengths.iter().zip(&measured).map(|(m, d)| d - m.ln());
        let prior = (0..n_groups)
            .filter(|&g| touched[g])
            .map(|g| -BONE_SCALE_PRIOR.sqrt() * u[1 + g]);
        Ok(DVector::from_iterator(
            pairs.len() + free.len() - 1,
            data.chain(prior),
        ))
    };
    let mut u = vec![0.0; 1 + n_groups];
    u[0] = initial_scale.ln();
    let mut r = residuals(&u)?;
    let mut damping = 1e-3;
    for _ in 0..50 {
        let h = 1e-6;
        let mut jac = DMatrix::zeros(r.len(), free.len());
        for (c, &i) in free.iter().enumerate() {
            let (mut up, mut down) = (u.clone(), u.clone());
            up[i] += h;
            down[i] -= h;
            jac.set_column(c, &((residuals(&down)? - residuals(&up)?) / (2.0 * h)));
            // ∂(−r)/∂u
        }
        let normal = jac.transpose() * &jac + DMatrix::identity(free.len(), free.len()) * damping;
        let Some(step) = normal.lu().solve(&(jac.transpose() * &r)) else {
            break;
        };
        let mut trial = u.clone();
        for (c, &i) in free.iter().enumerate() {
            trial[i] += step[c];
        }
        let r_trial = residuals(&trial)?;
        if r_trial.norm_squared() < r.norm_squared() {
            let gain = r.norm_squared() - r_trial.norm_squared();
            u = trial;
            r = r_trial;
            damping = (damping * 0.3).max(1e-9);
            if gain < 1e-14 {
                break;
            }
        } else {
            damping *= 10.0;
            if damping > 1e6 {
                break;
            }
        }
    }
    let scale = u[0]
        .exp()
        .clamp(super::MIN_INITIAL_SCALE, super::MAX_INITIAL_SCALE);
    let bounds = &model.parts().bone_scale_bounds;
    let bone_scales = with_group(&u)
        .iter()
        .zip(bounds)
        .map(|(a, (lo, hi))| a.clamp(*lo, *hi))
        .collect();
    Ok(Some((scale, bone_scales)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rigid_pairs_of_the_default_mouse_keep_their_length_in_any_pose() {
        let model = BodyModel::default_mouse().expect("loads");
        let pairs = rigid_pairs(&model);
        assert!(!pairs.is_empty());
        let mut params = Params::rest(model.n_joints(), 2);
        for (j, r) in params.rotvecs[1].iter_mut().enumerate() {
            *r = Vector3::new(0.3, -0.2, 0.25) * (1.0 + j as f64 * 0.01);
        }
        let posed = pose(&model, &params, PoseRequest::KEYPOINTS)
            .expect("poses")
            .keypoints;
        let k = model.n_keypoints();
        let at = |t: usize, i: usize| {
            Vector3::from_column_slice(&posed[(t * k + i) * 3..(t * k + i) * 3 + 3])
        };
        for &(a, b) in &pairs {
            let (rest, moved) = ((at(0, a) - at(0, b)).norm(), (at(1, a) - at(1, b)).norm());
            // Vertex keypoints are rigid to RIGID_WEIGHT: lengths keep to a few per cent.
            assert!(
                (rest - moved).abs() < 0.05 * rest,
                "{a}-{b}: {rest} m at rest, {moved} m posed"
            );
        }
    }
}

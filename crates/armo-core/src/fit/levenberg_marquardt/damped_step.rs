//! One damped, projected step of Levenberg–Marquardt on a batch's [`System`]: the damped
//! normal equations with the variables held at their bounds fixed, solved by the batch's
//! structure (block tridiagonal, or arrowhead with the factorisation kept across rounds), and
//! the trust region on rotations.

use super::arrowhead::{self, ArrowheadFactor};
use super::block_tridiagonal::solve_block_tridiagonal;
use super::system::System;

/// Rounds of a damped step that fix the variables it carries across their bounds.
const BOUND_ROUNDS: usize = 4;

/// Shortens each frame's share of `step` (packed: `n_shared` shared variables, then `n` per
/// frame, the first `n_translations` of them translations) so that none of its rotation
/// components moves by more than `radius`; the shared variables shrink with the frame that
/// shrinks most. Each frame keeps its direction, and the box is kept: every point between a
/// point and its projected step is inside it.
pub(super) fn limit_rotation_steps(step: &mut [f64], n_shared: usize, n: usize, n_translations: usize, radius: f64) {
    let mut smallest = 1.0_f64;
    for block in step[n_shared..].chunks_mut(n.max(1)) {
        let largest = block[n_translations.min(block.len())..].iter().fold(0.0_f64, |m, d| m.max(d.abs()));
        if largest > radius {
            let shrink = radius / largest;
            smallest = smallest.min(shrink);
            block.iter_mut().for_each(|d| *d *= shrink);
        }
    }
    step[..n_shared].iter_mut().for_each(|d| *d *= smallest);
}

/// The damped step: `(H + μ D) Δ = −g` (D = diag(H), floored) with the `held` variables fixed
/// at Δ = 0, then, as long as the step carries free variables across their bounds (at most a
/// few rounds), those are moved onto the bound and fixed there and the others solved for again
/// (a projected Newton step whose free part is a Newton step: merely clamping it is often no
/// descent direction where variables interact). `None` when the damped system is not positive
/// definite. `x`, `gradient`, `held`, `bounds` and Δ are packed as [`crate::fit::layout::Layout`] packs them: the
/// s shared variables, then frame by frame.
pub(super) fn damped_step(
    system: &System,
    x: &[f64],
    gradient: &[f64],
    held: &[bool],
    bounds: &[(f64, f64)],
    damping: f64,
) -> Option<Vec<f64>> {
    let scaling = system.damping_diagonal();
    let mut held = held.to_vec();
    let mut fixed = vec![0.0; x.len()]; // the steps of variables fixed on a bound
    let mut step = Vec::new();
    let mut kept = None; // the factorisation, refactored only where a round holds more
    for _ in 0..BOUND_ROUNDS {
        // rhs = −g − (H + μD) Δ_fixed, the free variables' share once the fixed ones have moved.
        // (H + μD)·0 in the first round, before anything is fixed: no product needed.
        let moved = if fixed.iter().any(|&f| f != 0.0) { system.apply(&fixed) } else { vec![0.0; x.len()] };
        let rhs: Vec<f64> = (0..x.len()).map(|i| -gradient[i] - moved[i] - damping * scaling[i] * fixed[i]).collect();
        let free = solve_damped(system, &rhs, &held, &scaling, damping, &mut kept)?;
        step = free.iter().zip(&fixed).map(|(a, b)| a + b).collect();
        let mut crossed = false;
        for i in 0..x.len() {
            let (lo, hi) = bounds[i];
            let to = x[i] + step[i];
            if !held[i] && (to < lo || to > hi) {
                held[i] = true;
                fixed[i] = to.clamp(lo, hi) - x[i];
                crossed = true;
            }
        }
        if !crossed {
            break;
        }
    }
    Some(step)
}

/// An arrowhead factorisation kept across the bound rounds of one damped step (same H and μ),
/// with the held variables it was made with: a round that holds a few more frame variables
/// refactors only their frames.
struct KeptFactor {
    held: Vec<bool>,
    factor: ArrowheadFactor,
}

/// Solves `(H + μ diag(scaling)) Δ = rhs` with the `held` variables at Δ = 0 (packed as
/// [`damped_step`]'s); `None` when not positive definite. `kept` carries the factorisation from
/// one call to the next within a damped step (start it at `None`).
fn solve_damped(
    system: &System,
    rhs: &[f64],
    held: &[bool],
    scaling: &[f64],
    damping: f64,
    kept: &mut Option<KeptFactor>,
) -> Option<Vec<f64>> {
    let s = system.shared.nrows();
    let n = system.diagonal.first().map_or(0, |h| h.nrows());
    let t_frames = system.diagonal.len();
    // Damps block `h` whose variables start at `first` in the packing; holds the held ones.
    let damp = |h: &faer::Mat<f64>, first: usize| -> faer::Mat<f64> {
        let size = h.nrows();
        let mut d = h.clone();
        for i in 0..size {
            d[(i, i)] += damping * scaling[first + i];
        }
        for i in (0..size).filter(|&i| held[first + i]) {
            for j in 0..size {
                d[(i, j)] = 0.0;
                d[(j, i)] = 0.0;
            }
            d[(i, i)] = 1.0;
        }
        d
    };
    // The right-hand side of the variables from `first` on, 0 where held.
    let held_rhs = |first: usize, size: usize| -> Vec<f64> {
        (first..first + size).map(|i| if held[i] { 0.0 } else { rhs[i] }).collect()
    };
    let rhs_shared = held_rhs(0, s);
    let rhs_frames: Vec<Vec<f64>> = (0..t_frames).map(|t| held_rhs(s + t * n, n)).collect();
    let step: Vec<f64> = if s == 0 {
        let blocks: Vec<faer::Mat<f64>> = system.diagonal.iter().enumerate().map(|(t, h)| damp(h, t * n)).collect();
        let coupling: Vec<Vec<f64>> = system
            .coupling
            .iter()
            .enumerate()
            .map(|(t, c)| c.iter().enumerate().map(|(i, &ci)| if held[t * n + i] || held[(t + 1) * n + i] { 0.0 } else { ci }).collect())
            .collect();
        solve_block_tridiagonal(&blocks, &coupling, &rhs_frames).ok()?.into_iter().flatten().collect()
    } else {
        let shared = damp(&system.shared, 0);
        let blocks = |t: usize| -> arrowhead::Blocks {
            let first = s + t * n;
            let b = &system.cross[t];
            (damp(&system.diagonal[t], first), faer::Mat::from_fn(n, s, |i, j| if held[first + i] || held[j] { 0.0 } else { b[(i, j)] }))
        };
        let frame = |t: usize| s + t * n..s + (t + 1) * n;
        match kept.as_mut().filter(|k| k.held[..s] == held[..s]) {
            // The shared variables held as before: refactor the frames that hold more.
            Some(k) => {
                let changed: Vec<usize> = (0..t_frames).filter(|&t| k.held[frame(t)] != held[frame(t)]).collect();
                if !changed.is_empty() {
                    k.factor.refactor(&changed, blocks, &shared).ok()?;
                }
                k.held = held.to_vec();
            }
            None => *kept = Some(KeptFactor { held: held.to_vec(), factor: ArrowheadFactor::new(t_frames, blocks, &shared).ok()? }),
        }
        let (frames, y) = kept.as_ref()?.factor.solve(&rhs_frames, &rhs_shared);
        y.into_iter().chain(frames.into_iter().flatten()).collect()
    };
    if !step.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(step)
}


#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_steps_are_limited_frame_by_frame_and_shared_ones_with_the_most_shortened_frame() {
        // 2 shared, then 3 frames of 2 translations + 3 rotations.
        let (n_shared, n, n_t, radius) = (2, 5, 2, 0.5);
        #[rustfmt::skip]
        let original = vec![
            1.0, -2.0,
            0.3, 0.1, 0.2, -0.4, 0.5,   // frame 0: within the radius, kept
            0.2, 0.4, 2.0, -1.0, 0.5,   // frame 1: largest rotation 2.0, shortened by 4
            5.0, 0.0, 0.1, -1.0, 0.25,  // frame 2: a long translation alone is not limited; rotation 1.0, by 2
        ];
        let mut step = original.clone();
        limit_rotation_steps(&mut step, n_shared, n, n_t, radius);
        let expected_factors = [1.0, 0.25, 0.5];
        for (t, factor) in expected_factors.iter().enumerate() {
            for i in 0..n {
                let k = n_shared + t * n + i;
                assert!((step[k] - factor * original[k]).abs() < 1e-15, "frame {t}, variable {i}: {} vs {}", step[k], original[k]);
            }
            let largest = (n_t..n).map(|i| step[n_shared + t * n + i].abs()).fold(0.0, f64::max);
            assert!(largest <= radius + 1e-15);
        }
        assert_eq!(&step[..n_shared], &[0.25, -0.5]);
        // Nothing to shorten: the step is untouched, bit for bit.
        let mut small: Vec<f64> = original.iter().map(|v| v * 0.1).collect();
        let before = small.clone();
        limit_rotation_steps(&mut small, n_shared, n, n_t, radius);
        assert_eq!(small, before);
    }

}

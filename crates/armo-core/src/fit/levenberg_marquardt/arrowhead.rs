//! Symmetric positive definite arrowhead systems: independent frames that share a few
//! variables (the shape stage's σ, bone scales and keypoint offsets), solved through the Schur
//! complement of the frames in time linear in their number:
//!
//! ```text
//! [ D_0          B_0 ] [x_0]   [r_0]
//! [      D_1     B_1 ] [x_1] = [r_1]         X_t = D_t⁻¹ B_t,  z_t = D_t⁻¹ r_t
//! [          ... ... ] [...]   [...]         S = H − Σ B_tᵀ X_t,  S y = r_s − Σ B_tᵀ z_t
//! [ B_0ᵀ B_1ᵀ ...  H ] [ y ]   [r_s]         x_t = z_t − X_t y
//! ```
//!
//! Each `D_t` and `S` is factored with faer's dense Cholesky; frames are eliminated in parallel.

use super::block_tridiagonal::NotPositiveDefinite;
use faer::linalg::solvers::Solve;
use faer::{Mat, Side};
use rayon::prelude::*;

/// Solves the system of the module docs; returns `(x_t per frame, y)`. A failed factorisation
/// names its block (`T` for the Schur complement).
///
/// # Shapes
/// - `diagonal`: `(T,)` of `(n, n)`; `cross`: `(T,)` of `(n, s)`; `shared`: `(s, s)`
/// - `rhs`: `(T,)` of `(n,)`; `rhs_shared`: `(s,)`
pub fn solve_arrowhead(
    diagonal: &[Mat<f64>],
    cross: &[Mat<f64>],
    shared: &Mat<f64>,
    rhs: &[Vec<f64>],
    rhs_shared: &[f64],
) -> Result<(Vec<Vec<f64>>, Vec<f64>), NotPositiveDefinite> {
    let t_blocks = diagonal.len();
    let s = shared.nrows();
    // Per frame: its factor, X_t and z_t.
    let eliminated: Vec<_> = diagonal
        .par_iter()
        .zip(cross)
        .zip(rhs)
        .enumerate()
        .map(|(t, ((d, b), r))| {
            let factor = d.llt(Side::Lower).map_err(|_| NotPositiveDefinite { block: t })?;
            let x = factor.solve(b);
            let z = factor.solve(&Mat::from_fn(r.len(), 1, |i, _| r[i]));
            Ok((x, z))
        })
        .collect::<Result<_, _>>()?;
    let mut schur = shared.clone();
    let mut rhs_schur = Mat::from_fn(s, 1, |i, _| rhs_shared[i]);
    for (b, (x, z)) in cross.iter().zip(&eliminated) {
        schur -= b.transpose() * x;
        rhs_schur -= b.transpose() * z;
    }
    // Symmetric in exact arithmetic; the lower half is what the factorisation reads.
    let factor = schur.llt(Side::Lower).map_err(|_| NotPositiveDefinite { block: t_blocks })?;
    let y = factor.solve(&rhs_schur);
    let frames = eliminated
        .iter()
        .map(|(x, z)| {
            let xt = z - x * &y;
            (0..xt.nrows()).map(|i| xt[(i, 0)]).collect()
        })
        .collect();
    Ok((frames, (0..s).map(|i| y[(i, 0)]).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_a_dense_cholesky_solve() {
        let mut state = 17_u64;
        let mut next = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        for (t_blocks, n, s) in [(1, 3, 2), (5, 4, 3), (12, 2, 5)] {
            let size = t_blocks * n + s;
            // JᵀJ + I/2 with each row of J touching one frame and the shared variables: SPD
            // with the arrowhead pattern.
            let rows_per_frame = n + s + 2;
            let j = Mat::from_fn(t_blocks * rows_per_frame, size, |row, col| {
                let frame = row / rows_per_frame;
                if col >= t_blocks * n || col / n == frame {
                    next()
                } else {
                    0.0
                }
            });
            let dense = j.transpose() * &j + Mat::<f64>::identity(size, size) * 0.5;
            let offset = t_blocks * n;
            let diagonal: Vec<Mat<f64>> = (0..t_blocks).map(|t| Mat::from_fn(n, n, |i, j| dense[(t * n + i, t * n + j)])).collect();
            let cross: Vec<Mat<f64>> = (0..t_blocks).map(|t| Mat::from_fn(n, s, |i, j| dense[(t * n + i, offset + j)])).collect();
            let shared = Mat::from_fn(s, s, |i, j| dense[(offset + i, offset + j)]);
            let rhs: Vec<Vec<f64>> = (0..t_blocks).map(|_| (0..n).map(|_| next()).collect()).collect();
            let rhs_shared: Vec<f64> = (0..s).map(|_| next()).collect();
            let (x, y) = solve_arrowhead(&diagonal, &cross, &shared, &rhs, &rhs_shared).expect("SPD");
            let b = Mat::from_fn(size, 1, |i, _| if i < offset { rhs[i / n][i % n] } else { rhs_shared[i - offset] });
            let want = dense.llt(Side::Lower).expect("SPD").solve(&b);
            for i in 0..size {
                let got = if i < offset { x[i / n][i % n] } else { y[i - offset] };
                assert!((got - want[(i, 0)]).abs() < 1e-9 * (1.0 + want[(i, 0)].abs()), "T={t_blocks} n={n} s={s}, {i}: {got} vs {}", want[(i, 0)]);
            }
        }
    }

    #[test]
    fn an_indefinite_schur_complement_is_refused() {
        let diagonal = vec![Mat::<f64>::identity(2, 2)];
        let cross = vec![Mat::from_fn(2, 1, |_, _| 1.0)];
        let shared = Mat::from_fn(1, 1, |_, _| 1.0); // 1 − [1 1]·[1 1]ᵀ = −1
        let err = solve_arrowhead(&diagonal, &cross, &shared, &[vec![1.0, 0.0]], &[0.0]).unwrap_err();
        assert_eq!(err, NotPositiveDefinite { block: 1 });
    }
}

//! Symmetric positive definite block-tridiagonal systems whose off-diagonal blocks are
//! diagonal, solved by block Cholesky (the block Thomas algorithm) in time linear in the
//! number of blocks:
//!
//! ```text
//! [ D_0  B_0              ] [x_0]   [r_0]       B_t = −diag(c_t) couples frame t with t+1
//! [ B_0  D_1  B_1         ] [x_1] = [r_1]       (the temporal term's IRLS weights)
//! [      B_1  D_2  ...    ] [...]   [...]
//!
//! S_0 = D_0,  S_t = D_t − diag(c_{t−1}) S_{t−1}⁻¹ diag(c_{t−1})
//! y_0 = r_0,  y_t = r_t + diag(c_{t−1}) S_{t−1}⁻¹ y_{t−1}
//! x_{T−1} = S_{T−1}⁻¹ y_{T−1},  x_t = S_t⁻¹ (y_t + diag(c_t) x_{t+1})
//! ```
//!
//! Each `S_t` is factored once with faer's dense Cholesky.

use faer::linalg::solvers::Solve;
use faer::{Mat, Side};
use rayon::prelude::*;

/// The system could not be factored: a Schur complement is not positive definite.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NotPositiveDefinite {
    /// The block whose Schur complement failed.
    pub block: usize,
}

/// Solves the system of the module docs.
///
/// # Shapes
/// - `diagonal`: `(T,)` blocks `(n, n)`; `coupling`: `(T−1,)` of `(n,)` (`c_t`); `rhs`: `(T,)` of `(n,)`
pub fn solve_block_tridiagonal(
    diagonal: &[Mat<f64>],
    coupling: &[Vec<f64>],
    rhs: &[Vec<f64>],
) -> Result<Vec<Vec<f64>>, NotPositiveDefinite> {
    let t_blocks = diagonal.len();
    debug_assert_eq!(rhs.len(), t_blocks);
    debug_assert_eq!(coupling.len(), t_blocks.saturating_sub(1));
    if coupling.iter().all(|c| c.iter().all(|&x| x == 0.0)) {
        // Block diagonal (no temporal term): independent blocks, solved in parallel.
        return diagonal
            .par_iter()
            .zip(rhs)
            .enumerate()
            .map(|(t, (d, r))| {
                let factor = d.llt(Side::Lower).map_err(|_| NotPositiveDefinite { block: t })?;
                let solved = factor.solve(&Mat::from_fn(r.len(), 1, |i, _| r[i]));
                Ok((0..r.len()).map(|i| solved[(i, 0)]).collect())
            })
            .collect();
    }
    let mut factors = Vec::with_capacity(t_blocks);
    // z_t = S_t⁻¹ y_t, kept for the forward sweep and the back substitution.
    let mut y: Vec<Mat<f64>> = Vec::with_capacity(t_blocks);
    for t in 0..t_blocks {
        let n = diagonal[t].nrows();
        let mut s = diagonal[t].clone();
        let mut yt = Mat::from_fn(n, 1, |i, _| rhs[t][i]);
        // Frames whose change is held (a coupling of 0) need no elimination.
        if t > 0 && coupling[t - 1].iter().any(|&c| c != 0.0) {
            let c = &coupling[t - 1];
            let previous: &faer::linalg::solvers::Llt<f64> = &factors[t - 1];
            let scaled = Mat::from_fn(n, n, |i, j| if i == j { c[i] } else { 0.0 });
            let x = previous.solve(&scaled);
            let z = previous.solve(&y[t - 1]);
            for j in 0..n {
                for i in 0..n {
                    s[(i, j)] -= c[i] * x[(i, j)];
                }
                yt[(j, 0)] += c[j] * z[(j, 0)];
            }
        }
        let factor = s.llt(Side::Lower).map_err(|_| NotPositiveDefinite { block: t })?;
        factors.push(factor);
        y.push(yt);
    }
    let mut x: Vec<Vec<f64>> = vec![Vec::new(); t_blocks];
    for t in (0..t_blocks).rev() {
        let n = diagonal[t].nrows();
        let mut b = y[t].clone();
        if t + 1 < t_blocks {
            for i in 0..n {
                b[(i, 0)] += coupling[t][i] * x[t + 1][i];
            }
        }
        let solved = factors[t].solve(&b);
        x[t] = (0..n).map(|i| solved[(i, 0)]).collect();
    }
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dense form, diagonal blocks, couplings and right-hand sides.
    type System = (Mat<f64>, Vec<Mat<f64>>, Vec<Vec<f64>>, Vec<Vec<f64>>);

    /// A random SPD block-tridiagonal system.
    fn system(t_blocks: usize, n: usize, seed: u64) -> System {
        let mut next = crate::fit::levenberg_marquardt::uniform_numbers(seed);
        let coupling: Vec<Vec<f64>> = (0..t_blocks.saturating_sub(1)).map(|_| (0..n).map(|_| next().abs() * 3.0).collect()).collect();
        let diagonal: Vec<Mat<f64>> = (0..t_blocks)
            .map(|t| {
                let a = Mat::from_fn(n, n, |_, _| next());
                let mut d = &a * a.transpose();
                for i in 0..n {
                    // Diagonally dominant over the couplings: SPD overall.
                    let c = if t > 0 { coupling[t - 1][i] } else { 0.0 } + if t + 1 < t_blocks { coupling[t][i] } else { 0.0 };
                    d[(i, i)] += c + 0.1;
                }
                d
            })
            .collect();
        let rhs: Vec<Vec<f64>> = (0..t_blocks).map(|_| (0..n).map(|_| next()).collect()).collect();
        (dense(&diagonal, &coupling), diagonal, coupling, rhs)
    }

    /// The dense matrix of the blocks and couplings (`B_t = −diag(c_t)`).
    fn dense(diagonal: &[Mat<f64>], coupling: &[Vec<f64>]) -> Mat<f64> {
        let n = diagonal.first().map_or(0, |d| d.nrows());
        let size = diagonal.len() * n;
        Mat::from_fn(size, size, |i, j| {
            let (ti, tj) = (i / n, j / n);
            if ti == tj {
                diagonal[ti][(i % n, j % n)]
            } else if ti.abs_diff(tj) == 1 && i % n == j % n {
                -coupling[ti.min(tj)][i % n]
            } else {
                0.0
            }
        })
    }

    /// The block solve of the system against a dense Cholesky solve of `dense`, entry by entry.
    fn assert_matches_dense(dense: &Mat<f64>, diagonal: &[Mat<f64>], coupling: &[Vec<f64>], rhs: &[Vec<f64>], label: &str) {
        let n = diagonal.first().map_or(0, |d| d.nrows());
        let size = diagonal.len() * n;
        let x = solve_block_tridiagonal(diagonal, coupling, rhs).expect("the system is SPD");
        let b = Mat::from_fn(size, 1, |i, _| rhs[i / n][i % n]);
        let reference = dense.llt(Side::Lower).expect("the system is SPD").solve(&b);
        for i in 0..size {
            let (got, want) = (x[i / n][i % n], reference[(i, 0)]);
            assert!((got - want).abs() < 1e-9 * (1.0 + want.abs()), "{label} i={i}: {got} vs {want}");
        }
    }

    #[test]
    fn matches_a_dense_cholesky_solve() {
        for (t_blocks, n, coupled) in [(1, 4, true), (2, 3, true), (7, 5, true), (30, 2, true), (6, 4, false)] {
            let (dense, diagonal, mut coupling, rhs) = system(t_blocks, n, 7 + t_blocks as u64);
            let dense = if coupled {
                dense
            } else {
                coupling.iter_mut().for_each(|c| c.iter_mut().for_each(|x| *x = 0.0));
                Mat::from_fn(t_blocks * n, t_blocks * n, |i, j| if i / n == j / n { dense[(i, j)] } else { 0.0 })
            };
            assert_matches_dense(&dense, &diagonal, &coupling, &rhs, &format!("T={t_blocks} n={n}"));
        }
    }

    #[test]
    fn couplings_held_in_part_or_whole_match_a_dense_cholesky_solve() {
        // Held changes zero some couplings' entries, or every entry of one (the block after it
        // then has nothing to eliminate), at the start, in the middle and near the end.
        for (t_blocks, n, cut) in [(8, 6, 3), (9, 6, 4), (9, 6, 5), (2, 5, 0), (3, 5, 1)] {
            let (_, diagonal, mut coupling, rhs) = system(t_blocks, n, 40 + t_blocks as u64 + cut as u64);
            coupling[cut].iter_mut().for_each(|c| *c = 0.0);
            for (t, c) in coupling.iter_mut().enumerate() {
                c[(t + 1) % n] = 0.0;
            }
            let dense = dense(&diagonal, &coupling);
            assert_matches_dense(&dense, &diagonal, &coupling, &rhs, &format!("T={t_blocks} n={n} cut={cut}"));
        }
    }

    #[test]
    fn the_same_bits_on_any_number_of_threads() {
        let (_, diagonal, coupling, rhs) = system(41, 72, 3); // the pose stage's block size
        let on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a thread pool");
            pool.install(|| solve_block_tridiagonal(&diagonal, &coupling, &rhs).expect("the system is SPD"))
        };
        let one = on(1);
        assert_eq!(one, on(2));
        assert_eq!(one, on(3));
    }

    #[test]
    fn an_indefinite_system_is_refused_not_solved() {
        let (_, mut diagonal, coupling, rhs) = system(3, 2, 1);
        diagonal[2][(0, 0)] = -10.0;
        assert_eq!(solve_block_tridiagonal(&diagonal, &coupling, &rhs), Err(NotPositiveDefinite { block: 2 }));
        // A block inside the recursion, with Schur terms from the one before it.
        let (_, mut diagonal, coupling, rhs) = system(5, 2, 1);
        diagonal[2][(1, 1)] = -10.0;
        assert_eq!(solve_block_tridiagonal(&diagonal, &coupling, &rhs), Err(NotPositiveDefinite { block: 2 }));
    }
}

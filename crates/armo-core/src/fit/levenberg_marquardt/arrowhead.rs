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
//! With `D_t = L_t L_tᵀ` (faer's dense Cholesky), `W_t = L_t⁻¹ B_t` and `v_t = L_t⁻¹ r_t`:
//!
//! ```text
//! B_tᵀ X_t = W_tᵀ W_t,   B_tᵀ z_t = W_tᵀ v_t,   x_t = L_t⁻ᵀ (v_t − W_t y)
//! ```
//!
//! one triangular solve per frame and the lower half of the symmetric `W_tᵀ W_t`, half the
//! work of forming `X_t` and `B_tᵀ X_t` in full. Frames are eliminated in parallel, in fixed
//! chunks whose sums are added in chunk order, so the result is the same for any number of
//! threads; `S` is factored with the same Cholesky.
//!
//! [`ArrowheadFactor`] keeps the elimination, so that systems differing in a few frames' blocks
//! (the rounds of a projected step that fix a few more variables on their bounds) refactor only
//! those frames and `S`, with the same bits as a factorisation from scratch.

use super::block_tridiagonal::NotPositiveDefinite;
use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{matmul as triangular_matmul, BlockStructure};
use faer::linalg::solvers::{Llt, Solve};
use faer::linalg::triangular_solve::{solve_lower_triangular_in_place, solve_upper_triangular_in_place};
use faer::{Accum, Mat, Par, Side};
use rayon::prelude::*;

/// Frames per parallel task of the elimination (fixed, for the summation order).
const FRAMES_PER_TASK: usize = 4;

/// One frame after elimination: its Cholesky factor `L_t` and `W_t = L_t⁻¹ B_t`.
struct Eliminated {
    factor: Mat<f64>,
    w: Mat<f64>,
}

/// The factorisation of an arrowhead system (module docs): each frame's `L_t` and `W_t`, each
/// chunk's `Σ W_tᵀ W_t` and the Cholesky factor of `S`.
pub struct ArrowheadFactor {
    frames: Vec<Eliminated>,
    /// Per chunk of [`FRAMES_PER_TASK`] frames, the lower half of `Σ W_tᵀ W_t`, `(s, s)`.
    grams: Vec<Mat<f64>>,
    schur: Llt<f64>,
}

/// Frame `t`'s damped diagonal block `D_t` and cross block `B_t`.
pub type Blocks = (Mat<f64>, Mat<f64>);

fn eliminate(t: usize, (d, b): Blocks) -> Result<Eliminated, NotPositiveDefinite> {
    let factor = d.llt(Side::Lower).map_err(|_| NotPositiveDefinite { block: t })?.L().to_owned();
    let mut w = b;
    solve_lower_triangular_in_place(factor.as_ref(), w.as_mut(), Par::Seq);
    Ok(Eliminated { factor, w })
}

/// The lower half of `Σ W_tᵀ W_t` over `frames`, added in their order.
fn gram(frames: &[Eliminated], s: usize) -> Mat<f64> {
    let mut sum = Mat::<f64>::zeros(s, s);
    for e in frames {
        triangular_matmul(sum.as_mut(), BlockStructure::TriangularLower, Accum::Add, e.w.transpose(), BlockStructure::Rectangular,
                          e.w.as_ref(), BlockStructure::Rectangular, 1.0, Par::Seq);
    }
    sum
}

/// The Cholesky factor of `S = H − Σ_chunks gram` (lower halves; `t_blocks` names it on failure).
fn factor_schur(shared: &Mat<f64>, grams: &[Mat<f64>], t_blocks: usize) -> Result<Llt<f64>, NotPositiveDefinite> {
    let s = shared.nrows();
    let mut schur = shared.clone();
    for g in grams {
        for j in 0..s {
            for i in j..s {
                schur[(i, j)] -= g[(i, j)];
            }
        }
    }
    // The factorisation reads only the lower half, the one formed.
    schur.llt(Side::Lower).map_err(|_| NotPositiveDefinite { block: t_blocks })
}

impl ArrowheadFactor {
    /// Factors the system of `t_blocks` frames whose blocks `blocks(t)` gives and whose shared
    /// block is `shared` (`(s, s)`). A failed factorisation names its block (`T` for `S`).
    pub fn new(t_blocks: usize, blocks: impl Fn(usize) -> Blocks + Sync, shared: &Mat<f64>) -> Result<Self, NotPositiveDefinite> {
        let s = shared.nrows();
        let chunks: Vec<(Vec<Eliminated>, Mat<f64>)> = (0..t_blocks)
            .collect::<Vec<_>>()
            .par_chunks(FRAMES_PER_TASK)
            .map(|chunk| {
                let frames = chunk.iter().map(|&t| eliminate(t, blocks(t))).collect::<Result<Vec<_>, _>>()?;
                let g = gram(&frames, s);
                Ok((frames, g))
            })
            .collect::<Result<_, _>>()?;
        let (frames, grams): (Vec<Vec<Eliminated>>, Vec<Mat<f64>>) = chunks.into_iter().unzip();
        let schur = factor_schur(shared, &grams, t_blocks)?;
        Ok(Self { frames: frames.into_iter().flatten().collect(), grams, schur })
    }

    /// Factors again after the blocks of the frames in `changed` (and `shared`) changed; the
    /// other frames' blocks must be those of the last factorisation. The same bits as
    /// [`Self::new`] on the new blocks.
    pub fn refactor(&mut self, changed: &[usize], blocks: impl Fn(usize) -> Blocks + Sync, shared: &Mat<f64>) -> Result<(), NotPositiveDefinite> {
        let s = shared.nrows();
        let t_blocks = self.frames.len();
        let fresh: Vec<(usize, Eliminated)> =
            changed.par_iter().map(|&t| eliminate(t, blocks(t)).map(|e| (t, e))).collect::<Result<_, _>>()?;
        let mut stale_chunks: Vec<usize> = Vec::with_capacity(fresh.len());
        for (t, e) in fresh {
            self.frames[t] = e;
            stale_chunks.push(t / FRAMES_PER_TASK);
        }
        stale_chunks.dedup(); // `changed` is sorted, so equal chunks are neighbours
        let frames = &self.frames;
        let regrams: Vec<(usize, Mat<f64>)> = stale_chunks
            .par_iter()
            .map(|&c| (c, gram(&frames[c * FRAMES_PER_TASK..((c + 1) * FRAMES_PER_TASK).min(t_blocks)], s)))
            .collect();
        for (c, g) in regrams {
            self.grams[c] = g;
        }
        self.schur = factor_schur(shared, &self.grams, t_blocks)?;
        Ok(())
    }

    /// Solves for the right-hand sides `rhs` (`(T,)` of `(n,)`) and `rhs_shared` (`(s,)`);
    /// returns `(x_t per frame, y)`.
    pub fn solve(&self, rhs: &[Vec<f64>], rhs_shared: &[f64]) -> (Vec<Vec<f64>>, Vec<f64>) {
        let s = rhs_shared.len();
        // Per chunk: v_t = L_t⁻¹ r_t and Σ W_tᵀ v_t.
        let chunks: Vec<(Vec<Mat<f64>>, Mat<f64>)> = self
            .frames
            .par_chunks(FRAMES_PER_TASK)
            .zip(rhs.par_chunks(FRAMES_PER_TASK))
            .map(|(frames, rhs)| {
                let mut projected = Mat::<f64>::zeros(s, 1);
                let vs = frames
                    .iter()
                    .zip(rhs)
                    .map(|(e, r)| {
                        let mut v = Mat::from_fn(r.len(), 1, |i, _| r[i]);
                        solve_lower_triangular_in_place(e.factor.as_ref(), v.as_mut(), Par::Seq);
                        matmul(projected.as_mut(), Accum::Add, e.w.transpose(), v.as_ref(), 1.0, Par::Seq);
                        v
                    })
                    .collect();
                (vs, projected)
            })
            .collect();
        let mut rhs_schur = Mat::from_fn(s, 1, |i, _| rhs_shared[i]);
        for (_, projected) in &chunks {
            rhs_schur -= projected;
        }
        let y = self.schur.solve(&rhs_schur);
        let vs: Vec<Mat<f64>> = chunks.into_iter().flat_map(|(vs, _)| vs).collect();
        let frames = vs
            .into_par_iter()
            .zip(self.frames.par_iter())
            .map(|(mut x, e)| {
                matmul(x.as_mut(), Accum::Add, e.w.as_ref(), y.as_ref(), -1.0, Par::Seq);
                solve_upper_triangular_in_place(e.factor.transpose(), x.as_mut(), Par::Seq);
                (0..x.nrows()).map(|i| x[(i, 0)]).collect()
            })
            .collect();
        (frames, (0..s).map(|i| y[(i, 0)]).collect())
    }
}

/// Solves the system of the module docs once ([`ArrowheadFactor`]); returns `(x_t per frame,
/// y)`. A failed factorisation names its block (`T` for the Schur complement).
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
    let factor = ArrowheadFactor::new(diagonal.len(), |t| (diagonal[t].clone(), cross[t].clone()), shared)?;
    Ok(factor.solve(rhs, rhs_shared))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_a_dense_cholesky_solve() {
        let mut next = crate::fit::levenberg_marquardt::uniform_numbers(17);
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
    fn the_solution_is_the_same_bits_on_any_number_of_threads() {
        let mut next = crate::fit::levenberg_marquardt::uniform_numbers(5);
        let (t_blocks, n, s) = (23, 6, 9); // several chunks of FRAMES_PER_TASK, the last one short
        let diagonal: Vec<Mat<f64>> = (0..t_blocks)
            .map(|_| {
                let a = Mat::from_fn(n, n, |_, _| next());
                &a * a.transpose() + Mat::<f64>::identity(n, n)
            })
            .collect();
        let cross: Vec<Mat<f64>> = (0..t_blocks).map(|_| Mat::from_fn(n, s, |_, _| 0.1 * next())).collect();
        let shared = Mat::<f64>::identity(s, s) * (t_blocks as f64);
        let rhs: Vec<Vec<f64>> = (0..t_blocks).map(|_| (0..n).map(|_| next()).collect()).collect();
        let rhs_shared: Vec<f64> = (0..s).map(|_| next()).collect();
        let solve_on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a pool");
            pool.install(|| solve_arrowhead(&diagonal, &cross, &shared, &rhs, &rhs_shared).expect("SPD"))
        };
        assert_eq!(solve_on(1), solve_on(2));
        assert_eq!(solve_on(1), solve_on(3));
    }

    #[test]
    fn refactoring_changed_frames_gives_the_bits_of_a_fresh_factorisation() {
        let mut next = crate::fit::levenberg_marquardt::uniform_numbers(9);
        let (t_blocks, n, s) = (11, 5, 4);
        let mut spd = |size: usize| {
            let a = Mat::from_fn(size, size, |_, _| next());
            &a * a.transpose() + Mat::<f64>::identity(size, size)
        };
        let cross = |t: usize| Mat::from_fn(n, s, |i, j| 0.1 * ((t + i + 2 * j) as f64).sin());
        // Two factorisations whose frames differ in the diagonal blocks of `changed` only.
        let first: Vec<Blocks> = (0..t_blocks).map(|t| (spd(n), cross(t))).collect();
        let mut after = first.clone();
        let changed = [2, 3, 9]; // two in one chunk, one in another
        for &t in &changed {
            after[t].0 = spd(n);
        }
        let shared = spd(s) * (t_blocks as f64);
        let rhs: Vec<Vec<f64>> = (0..t_blocks).map(|t| (0..n).map(|i| ((t * n + i) as f64).cos()).collect()).collect();
        let rhs_shared: Vec<f64> = (0..s).map(|i| i as f64 - 1.5).collect();
        let mut kept = ArrowheadFactor::new(t_blocks, |t| first[t].clone(), &shared).expect("SPD");
        kept.refactor(&changed, |t| after[t].clone(), &shared).expect("SPD");
        let fresh = ArrowheadFactor::new(t_blocks, |t| after[t].clone(), &shared).expect("SPD");
        assert_eq!(kept.solve(&rhs, &rhs_shared), fresh.solve(&rhs, &rhs_shared));
        // And the factorisation is of the new system, not the old one.
        let old = ArrowheadFactor::new(t_blocks, |t| first[t].clone(), &shared).expect("SPD");
        assert_ne!(kept.solve(&rhs, &rhs_shared), old.solve(&rhs, &rhs_shared));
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

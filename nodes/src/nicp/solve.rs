//! Solving the damped normal equations: damping, the numeric sparse Cholesky on the fixed symbolic analysis,
//! conjugate gradients preconditioned with an earlier factor, the update of the node transforms, and one
//! Levenberg–Marquardt step.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::LltRef;
use faer::sparse::SparseColMatRef;
use faer::{Conj, Par, Side};
use nalgebra::Rotation3;

use super::correspond::Corrs;
use super::{NicpParams, NodeTransforms, Problem, M6};
use crate::types::V3;

/// Relative residual at which a preconditioned conjugate-gradient solve is accepted (an inexact Gauss–Newton
/// step: the correspondences move more than this between iterations).
const PCG_TOLERANCE: f64 = 1e-2;
/// Conjugate-gradient iterations before a solve falls back to a fresh factorisation.
const PCG_MAX_ITERATIONS: usize = 12;

/// Why a damped solve gave no step (the step is then retried with more damping).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub(super) enum SolveError {
    /// faer refused: no memory for the scratch, or a factorisation that failed (its error, `Debug`-formatted).
    #[error("{0}")]
    Faer(String),
    #[error("non-finite step")]
    NonFinite,
}

impl<'a> Problem<'a> {
    /// The diagonal shift of the damped system `A + λ D`: λ·max(A_ii, floor) + floor per unknown (the floor keeps
    /// nodes without data or edges solvable).
    fn damping(&self, blocks: &[M6], lambda: f64) -> Vec<f64> {
        let nn = self.n_nodes();
        let diag = |c: usize| &blocks[self.col_block_start[c + 1] - 1];
        let max_diag = (0..nn)
            .flat_map(|c| (0..6).map(move |a| diag(c)[(a, a)]))
            .fold(0.0f64, f64::max);
        let floor = 1e-9 * max_diag + 1e-15;
        (0..6 * nn)
            .map(|i| lambda * diag(i / 6)[(i % 6, i % 6)].max(floor) + floor)
            .collect()
    }

    /// Numeric Cholesky factor (the values of L) of `A + diag(shift)`, on the fixed symbolic analysis.
    fn factorize(&self, blocks: &[M6], shift: &[f64]) -> Result<Vec<f64>, SolveError> {
        let nn = self.n_nodes();
        let mut vals = Vec::with_capacity(self.symbolic.row_idx().len());
        for c in 0..nn {
            for b in 0..6 {
                for (bi, &(r, _)) in self.blocks
                    [self.col_block_start[c]..self.col_block_start[c + 1]]
                    .iter()
                    .enumerate()
                {
                    let blk = &blocks[self.col_block_start[c] + bi];
                    if r as usize == c {
                        for a in 0..=b {
                            let shifted = if a == b { shift[6 * c + b] } else { 0.0 };
                            vals.push(blk[(a, b)] + shifted);
                        }
                    } else {
                        for a in 0..6 {
                            vals.push(blk[(a, b)]);
                        }
                    }
                }
            }
        }
        let mat = SparseColMatRef::new(self.symbolic.as_ref(), &vals);
        // Sequential: the system is small (6 × nodes) and rayon's fork/join costs more than it saves here.
        let sym = &self.llt_symbolic;
        let mut mem = MemBuffer::try_new(
            sym.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()),
        )
        .map_err(|e| SolveError::Faer(format!("{e:?}")))?;
        let mut l_values = vec![0.0f64; sym.len_val()];
        sym.factorize_numeric_llt(
            &mut l_values,
            mat,
            Side::Upper,
            Default::default(),
            Par::Seq,
            MemStack::new(&mut mem),
            Default::default(),
        )
        .map_err(|e| SolveError::Faer(format!("{e:?}")))?;
        Ok(l_values)
    }

    /// `rhs ← (L Lᵀ)⁻¹ rhs` with the factor values `l`, using the scratch `mem` (from [`Problem::solve_scratch`]).
    fn solve_factor(&self, l: &[f64], rhs: &mut [f64], mem: &mut MemBuffer) {
        let llt = LltRef::<usize, f64>::new(&self.llt_symbolic, l);
        let n = rhs.len();
        let mut m = faer::MatMut::from_column_major_slice_mut(rhs, n, 1);
        llt.solve_in_place_with_conj(Conj::No, m.as_mut(), Par::Seq, MemStack::new(mem));
    }

    /// Scratch for [`Problem::solve_factor`].
    fn solve_scratch(&self) -> Result<MemBuffer, SolveError> {
        MemBuffer::try_new(self.llt_symbolic.solve_in_place_scratch::<f64>(1, Par::Seq))
            .map_err(|e| SolveError::Faer(format!("{e:?}")))
    }

    /// `(A + diag(shift)) x` from the upper-triangle blocks.
    fn matvec(&self, blocks: &[M6], shift: &[f64], x: &[f64]) -> Vec<f64> {
        let mut y: Vec<f64> = x.iter().zip(shift).map(|(x, s)| x * s).collect();
        for c in 0..self.n_nodes() {
            let xc = nalgebra::Vector6::from_column_slice(&x[6 * c..6 * c + 6]);
            #[allow(clippy::needless_range_loop)] // bi indexes both self.blocks and blocks
            for bi in self.col_block_start[c]..self.col_block_start[c + 1] {
                let r = self.blocks[bi].0 as usize;
                let blk = &blocks[bi];
                let yr = blk * xc;
                for d in 0..6 {
                    y[6 * r + d] += yr[d];
                }
                if r != c {
                    let xr = nalgebra::Vector6::from_column_slice(&x[6 * r..6 * r + 6]);
                    let yc = blk.transpose() * xr;
                    for d in 0..6 {
                        y[6 * c + d] += yc[d];
                    }
                }
            }
        }
        y
    }

    /// Solve (A + λ D) δ = −g. With a factor from an earlier iteration of the frame (`factor`), by conjugate
    /// gradients preconditioned with it: between iterations the matrix changes little (correspondences creep), so
    /// a few triangular solves replace a new factorisation. When that does not reach the tolerance (or there is no
    /// factor yet) the matrix is factorised afresh, solved directly, and the factor kept.
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(pap > 0.0)` also stops on NaN
    fn solve(
        &self,
        blocks: &[M6],
        grad: &[f64],
        lambda: f64,
        factor: &mut Option<Vec<f64>>,
    ) -> Result<Vec<f64>, SolveError> {
        let shift = self.damping(blocks, lambda);
        let mut mem = self.solve_scratch()?;
        let b: Vec<f64> = grad.iter().map(|g| -g).collect();
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let finite = |v: Vec<f64>| {
            if v.iter().all(|v| v.is_finite()) {
                Ok(v)
            } else {
                Err(SolveError::NonFinite)
            }
        };
        if let Some(l) = factor.as_deref() {
            let bb = dot(&b, &b);
            let tol2 = PCG_TOLERANCE * PCG_TOLERANCE * bb;
            let mut x = vec![0.0; b.len()];
            let mut r = b.clone();
            let mut z = r.clone();
            self.solve_factor(l, &mut z, &mut mem);
            let mut p = z.clone();
            let mut rz = dot(&r, &z);
            for _ in 0..PCG_MAX_ITERATIONS {
                let ap = self.matvec(blocks, &shift, &p);
                let pap = dot(&p, &ap);
                if !(pap > 0.0) || !rz.is_finite() {
                    break;
                }
                let alpha = rz / pap;
                for i in 0..x.len() {
                    x[i] += alpha * p[i];
                    r[i] -= alpha * ap[i];
                }
                if dot(&r, &r) <= tol2 {
                    return finite(x);
                }
                z.copy_from_slice(&r);
                self.solve_factor(l, &mut z, &mut mem);
                let rz_new = dot(&r, &z);
                let beta = rz_new / rz;
                rz = rz_new;
                for i in 0..p.len() {
                    p[i] = z[i] + beta * p[i];
                }
            }
        }
        let l = self.factorize(blocks, &shift)?;
        let mut x = b;
        self.solve_factor(&l, &mut x, &mut mem);
        *factor = Some(l);
        finite(x)
    }

    pub(super) fn apply(&self, x: &NodeTransforms, delta: &[f64]) -> NodeTransforms {
        let mut out = x.clone();
        for k in 0..self.n_nodes() {
            let w = V3::new(delta[6 * k], delta[6 * k + 1], delta[6 * k + 2]);
            let t = V3::new(delta[6 * k + 3], delta[6 * k + 4], delta[6 * k + 5]);
            let r = Rotation3::new(w).into_inner() * x.rotations[k];
            // Re-orthonormalise against drift.
            out.rotations[k] = crate::geom::rotation_from_covariance(&r.transpose());
            out.translations[k] += t;
        }
        out
    }

    /// One Levenberg–Marquardt step for fixed correspondences: solve the damped normal equations, and accept the
    /// step if the energy does not rise (λ ÷ 3), else retry with λ × 8 (up to 8 times). Returns the new transforms,
    /// the step, and the energies before and after; None when no step lowers the energy.
    pub(super) fn lm_step(
        &self,
        x: &NodeTransforms,
        corr: &Corrs,
        p: &NicpParams,
        lambda: &mut f64,
        factor: &mut Option<Vec<f64>>,
    ) -> Option<(NodeTransforms, Vec<f64>, f64, f64)> {
        let (blocks, grad) = self.assemble(x, corr, p);
        let e0 = self.energy(x, corr, p);
        for _ in 0..8 {
            if let Ok(delta) = self.solve(&blocks, &grad, *lambda, factor) {
                let xn = self.apply(x, &delta);
                let e1 = self.energy(&xn, corr, p);
                if e1 <= e0 {
                    *lambda = (*lambda / 3.0).max(1e-12);
                    return Some((xn, delta, e0, e1));
                }
            }
            *lambda *= 8.0;
        }
        None
    }
}

//! SSDR's weights block, paper Eq. 12–13 (Transfer4D Sec. 4.3; Dem Bones' weights update): per vertex a convex
//! QP on the simplex with at most `max_influences` non-zero weights, regularised toward the implicitly smoothed
//! weights of the motion-aware smoothness graph.

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::transforms::Rt;
use super::SsdrOptions;
use crate::skeleton::model_size;
use crate::types::{SparseWeights, M3, V3};

/// Row-normalised motion-aware smoothness weights over a graph (Dem Bones `computeSmoothSolver`):
/// edge (i, j) weighs 1 / (RMS_t(‖v_i^t − v_j^t‖ − ‖u_i − u_j‖) + ε).
pub fn smoothness_weights(
    rest: &[V3],
    frames: &[Vec<V3>],
    adj: &[Vec<u32>],
) -> Vec<Vec<(u32, f64)>> {
    let (mut total, mut count) = (0.0, 0usize);
    for (i, a) in adj.iter().enumerate() {
        for &j in a {
            total += (rest[i] - rest[j as usize]).norm();
            count += 1;
        }
    }
    let eps = 1e-6 * total / count.max(1) as f64 + 1e-300;
    let nf = frames.len().max(1) as f64;
    adj.par_iter()
        .enumerate()
        .map(|(i, a)| {
            let mut row: Vec<(u32, f64)> = a
                .iter()
                .map(|&j| {
                    let du = (rest[i] - rest[j as usize]).norm();
                    let dev: f64 = frames
                        .iter()
                        .map(|f| ((f[i] - f[j as usize]).norm() - du).powi(2))
                        .sum();
                    (j, 1.0 / ((dev / nf).sqrt() + eps))
                })
                .collect();
            let s: f64 = row.iter().map(|x| x.1).sum();
            if s > 0.0 {
                for x in &mut row {
                    x.1 /= s;
                }
            }
            row
        })
        .collect()
}

/// Implicit Laplacian smoothing (I + step·(I − P))⁻¹ of dense per-vertex weights (`w[i][j]`), then clipped and
/// renormalised per vertex.
///
/// P is row-normalised from symmetric edge weights, so it is similar to a symmetric matrix with spectrum in
/// [−1, 1] and the Jacobi map x ↦ (w + step·P x)/(1 + step) has real spectrum in [−ρ, ρ], ρ = step/(1 + step).
/// Chebyshev semi-iteration on it (Golub & Varga 1961) shrinks the error by 1/T_k(1/ρ) after k sweeps, against
/// ρ^k for plain Jacobi: 8 sweeps instead of 14 for the default step 1, both run to 1e-4.
pub fn smooth_dense(w: &[Vec<f64>], lap: &[Vec<(u32, f64)>], step: f64) -> Vec<Vec<f64>> {
    let nb = w.first().map_or(0, Vec::len);
    let flat: Vec<f64> = w.iter().flat_map(|r| r.iter().copied()).collect();
    let mut x = smooth_flat(&flat, nb, &StepGraph::new(lap, step), step);
    clip_rows(&mut x, &flat, nb);
    x.chunks(nb.max(1)).map(<[f64]>::to_vec).collect()
}

/// The smoothness graph in compressed rows, each edge weight p premultiplied by the smoothing step: the
/// products `step · p` that [`smooth_flat`] would otherwise form in every sweep (the same values, so the same
/// results bit for bit).
pub(super) struct StepGraph {
    /// Row i's edges are `start[i]..start[i + 1]`.
    start: Vec<usize>,
    col: Vec<usize>,
    sp: Vec<f64>,
}

impl StepGraph {
    pub(super) fn new(lap: &[Vec<(u32, f64)>], step: f64) -> Self {
        let mut start = Vec::with_capacity(lap.len() + 1);
        start.push(0);
        let m: usize = lap.iter().map(Vec::len).sum();
        let (mut col, mut sp) = (Vec::with_capacity(m), Vec::with_capacity(m));
        for row in lap {
            for &(j, p) in row {
                col.push(j as usize);
                sp.push(step * p);
            }
            start.push(col.len());
        }
        StepGraph { start, col, sp }
    }
}

/// [`smooth_dense`]'s Chebyshev iteration on row-major `n × nb` weights, before the clipping ([`clip_rows`]).
pub(super) fn smooth_flat(flat: &[f64], nb: usize, g: &StepGraph, step: f64) -> Vec<f64> {
    let n = g.start.len().saturating_sub(1);
    let rho = step / (1.0 + step);
    let iters = if rho <= 0.0 || nb == 0 || !rho.is_finite() {
        0
    } else {
        // Smallest k with T_k(1/ρ) = cosh(k·acosh(1/ρ)) ≥ 1e4.
        ((2e4f64).ln() / (1.0 / rho).acosh())
            .ceil()
            .clamp(1.0, 100.0) as usize
    };
    let mut prev = flat.to_vec();
    let mut x = flat.to_vec();
    let mut next = vec![0.0; n * nb];
    let mut omega = 1.0;
    for k in 0..iters {
        omega = match k {
            0 => 1.0,
            1 => 1.0 / (1.0 - rho * rho / 2.0),
            _ => 1.0 / (1.0 - rho * rho * omega / 4.0),
        };
        next.par_chunks_mut(nb)
            .enumerate()
            .with_min_len(256)
            .for_each(|(i, acc)| {
                let row = i * nb..(i + 1) * nb;
                acc.copy_from_slice(&flat[row.clone()]);
                let edges = g.start[i]..g.start[i + 1];
                for (&j, &sp) in g.col[edges.clone()].iter().zip(&g.sp[edges]) {
                    let xj = &x[j * nb..(j + 1) * nb];
                    for (a, v) in acc.iter_mut().zip(xj) {
                        *a += sp * v;
                    }
                }
                for (a, q) in acc.iter_mut().zip(&prev[row]) {
                    *a = q + omega * (*a / (1.0 + step) - q);
                }
            });
        std::mem::swap(&mut prev, &mut x);
        std::mem::swap(&mut x, &mut next);
    }
    x
}

/// Clip smoothed rows (`x`, row-major with `nb` columns) at zero and renormalise each; a row whose sum is below
/// 0.1 gets its unsmoothed weights (`w`) back.
pub(super) fn clip_rows(x: &mut [f64], w: &[f64], nb: usize) {
    for (xi, wi) in x.chunks_mut(nb.max(1)).zip(w.chunks(nb.max(1))) {
        for v in xi.iter_mut() {
            *v = v.max(0.0);
        }
        let s: f64 = xi.iter().sum();
        if s < 0.1 {
            xi.copy_from_slice(wi);
        } else {
            for v in xi.iter_mut() {
                *v /= s;
            }
        }
    }
}

/// Minimise ½ xᵀQx − cᵀx subject to x ≥ 0, Σ x = 1 (primal active-set method, exact for small dense problems).
/// `x0` is a starting guess (projected onto the simplex).
pub fn simplex_qp(q: &DMatrix<f64>, c: &DVector<f64>, x0: &DVector<f64>) -> DVector<f64> {
    let n = c.len();
    if n == 0 {
        return DVector::zeros(0);
    }
    let mut x = x0.map(|v| if v.is_finite() { v.max(0.0) } else { 0.0 });
    let s = x.sum();
    if s > 1e-12 {
        x /= s;
    } else {
        x.fill(1.0 / n as f64);
    }
    let mut free: Vec<bool> = x.iter().map(|v| *v > 0.0).collect();
    for _ in 0..(10 * n + 20) {
        let idx: Vec<usize> = (0..n).filter(|&i| free[i]).collect();
        let m = idx.len();
        // KKT system [Q_FF 1; 1ᵀ 0] [z; ν] = [c_F; 1]; built again (the same values) with a jitter on Q_FF's
        // diagonal for the retry, rather than cloned before the first LU.
        let kkt = |jitter: bool| {
            let mut k = DMatrix::zeros(m + 1, m + 1);
            for (a, &i) in idx.iter().enumerate() {
                for (b, &j) in idx.iter().enumerate() {
                    k[(a, b)] = q[(i, j)];
                }
                if jitter {
                    k[(a, a)] += 1e-12 * (1.0 + q[(i, i)].abs());
                }
                k[(a, m)] = 1.0;
                k[(m, a)] = 1.0;
            }
            k
        };
        let mut rhs = DVector::zeros(m + 1);
        for (a, &i) in idx.iter().enumerate() {
            rhs[a] = c[i];
        }
        rhs[m] = 1.0;
        let sol = kkt(false)
            .lu()
            .solve(&rhs)
            .or_else(|| kkt(true).lu().solve(&rhs));
        let Some(sol) = sol else {
            return x;
        };
        let z: Vec<f64> = (0..m).map(|a| sol[a]).collect();
        if z.iter().all(|v| *v >= -1e-14) {
            for (a, &i) in idx.iter().enumerate() {
                x[i] = z[a].max(0.0);
            }
            // Multipliers of the bound constraints: λ_i = g_i − μ with g = Qx − c, μ = g on the free set.
            let g = q * &x - c;
            let mu = idx.iter().map(|&i| g[i]).sum::<f64>() / m as f64;
            let scale = 1e-12 * (1.0 + c.amax() + q.amax());
            let worst = (0..n)
                .filter(|&i| !free[i])
                .map(|i| (i, g[i] - mu))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            match worst {
                Some((i, l)) if l < -scale => free[i] = true,
                _ => break,
            }
        } else {
            // Step from x toward z until the first free variable hits zero.
            let mut alpha = 1.0;
            let mut block = None;
            for (a, &i) in idx.iter().enumerate() {
                if z[a] < 0.0 {
                    let r = x[i] / (x[i] - z[a]);
                    if r < alpha {
                        alpha = r;
                        block = Some(i);
                    }
                }
            }
            for (a, &i) in idx.iter().enumerate() {
                x[i] += alpha * (z[a] - x[i]);
            }
            if let Some(i) = block {
                x[i] = 0.0;
                free[i] = false;
            }
            for &i in &idx {
                if x[i] <= 1e-15 {
                    x[i] = 0.0;
                    free[i] = false;
                }
            }
            if !free.iter().any(|f| *f) {
                return x0.clone();
            }
        }
    }
    let s = x.sum();
    if s > 0.0 {
        x /= s;
    }
    x
}

/// Σ_t over the frames of the products of two bones' transforms, so that Σ_t (M_a^t u)·(M_b^t u) =
/// uᵀ G u + u·(h_ab + h_ba) + s costs O(1) per vertex instead of O(frames).
#[derive(Clone, Copy, Debug)]
pub(super) struct PairGram {
    /// Σ_t R_aᵀ R_b.
    rr: M3,
    /// Σ_t R_aᵀ t_b + R_bᵀ t_a.
    rt: V3,
    /// Σ_t t_a · t_b.
    tt: f64,
}

impl PairGram {
    pub(super) fn quadratic(&self, u: &V3) -> f64 {
        u.dot(&(self.rr * u)) + u.dot(&self.rt) + self.tt
    }
}

/// [`PairGram`] of every pair of bones a ≤ b (upper triangle, row-major).
pub(super) struct BoneGram {
    n: usize,
    pairs: Vec<PairGram>,
}

impl BoneGram {
    pub(super) fn new(transforms: &[Vec<Rt>], n: usize) -> Self {
        let pairs = (0..n)
            .into_par_iter()
            .flat_map_iter(|a| (a..n).map(move |b| (a, b)))
            .map(|(a, b)| {
                let mut g = PairGram {
                    rr: M3::zeros(),
                    rt: V3::zeros(),
                    tt: 0.0,
                };
                for f in transforms {
                    let (ma, mb) = (&f[a], &f[b]);
                    g.rr += ma.r.transpose() * mb.r;
                    g.rt += ma.r.transpose() * mb.t + mb.r.transpose() * ma.t;
                    g.tt += ma.t.dot(&mb.t);
                }
                g
            })
            .collect();
        BoneGram { n, pairs }
    }
    pub(super) fn get(&self, a: usize, b: usize) -> &PairGram {
        let (a, b) = if a <= b { (a, b) } else { (b, a) };
        // Row r holds the n − r pairs (r, r..n).
        &self.pairs[a * self.n - a * a.saturating_sub(1) / 2 + (b - a)]
    }
}

/// Bones sharing a joint with each bone.
pub fn bone_neighbours(bones: &[[u32; 2]]) -> Vec<Vec<u32>> {
    let mut out = vec![Vec::new(); bones.len()];
    for a in 0..bones.len() {
        for b in 0..bones.len() {
            if a != b && bones[a].iter().any(|j| bones[b].contains(j)) {
                out[a].push(b as u32);
            }
        }
    }
    out
}

/// One weights block: `weights_iters` rounds of smoothing + per-vertex constrained least squares.
#[allow(clippy::too_many_arguments)]
pub fn update_weights(
    rest: &[V3],
    frames: &[Vec<V3>],
    transforms: &[Vec<Rt>],
    weights: &SparseWeights,
    lap: &[Vec<(u32, f64)>],
    neighbours: Option<&[Vec<u32>]>,
    n_bones: usize,
    opt: &SsdrOptions,
) -> SparseWeights {
    let nf = frames.len();
    let ms = model_size(rest).max(1e-12);
    let solver = VertexSolver {
        rest,
        frames,
        transforms,
        neighbours,
        n_bones,
        opt,
        reg_scale: ms * ms * nf as f64,
        lambda: opt.weights_smooth,
        gram: BoneGram::new(transforms, n_bones),
    };
    // c_a(i) = Σ_t (M_a^t u_i)·v_i^t costs O(frames) and does not change across the weights rounds: computed once
    // per (vertex, candidate bone) and kept.
    let mut c_cache: Vec<Vec<(usize, f64)>> = vec![Vec::new(); rest.len()];
    let mut w = weights.clone();
    let (n, nb) = (rest.len(), n_bones);
    let graph = StepGraph::new(lap, opt.weights_smooth_step);
    let mut dense = vec![0.0; n * nb];
    for _ in 0..opt.weights_iters.max(1) {
        dense.fill(0.0);
        for (d, wi) in dense.chunks_mut(nb.max(1)).zip(&w) {
            for &(j, x) in wi {
                if (j as usize) < nb {
                    d[j as usize] += x;
                }
            }
        }
        let mut ws = smooth_flat(&dense, nb, &graph, opt.weights_smooth_step);
        clip_rows(&mut ws, &dense, nb);
        w = c_cache
            .par_iter_mut()
            .enumerate()
            .map(|(i, c_known)| solver.vertex(i, &w[i], &ws[i * nb..(i + 1) * nb], c_known))
            .collect();
    }
    w
}

/// The weights above 1e-9 of a QP solution `x` on the bones `bones`, largest first.
fn nonzero_weights(bones: &[usize], x: &DVector<f64>) -> Vec<(u32, f64)> {
    let mut out: Vec<(u32, f64)> = bones
        .iter()
        .zip(x.iter())
        .filter(|(_, v)| **v > 1e-9)
        .map(|(&j, &v)| (j as u32, v))
        .collect();
    out.sort_by(|a, b| b.1.total_cmp(&a.1));
    out
}

/// The per-vertex step of [`update_weights`] (Eq. 12–13), with what it reads.
struct VertexSolver<'a> {
    rest: &'a [V3],
    frames: &'a [Vec<V3>],
    transforms: &'a [Vec<Rt>],
    neighbours: Option<&'a [Vec<u32>]>,
    n_bones: usize,
    opt: &'a SsdrOptions,
    /// ‖model‖² · frames: the scale of the data term.
    reg_scale: f64,
    /// The weight of the smoothness regulariser.
    lambda: f64,
    gram: BoneGram,
}

impl VertexSolver<'_> {
    /// The new weights of vertex `i` from its weights `wi` and smoothed weights `wsi`: the QP on its candidate
    /// bones, re-solved on the `max_influences` largest when it keeps more. `c_known` caches its c_a.
    fn vertex(
        &self,
        i: usize,
        wi: &[(u32, f64)],
        wsi: &[f64],
        c_known: &mut Vec<(usize, f64)>,
    ) -> Vec<(u32, f64)> {
        let opt = self.opt;
        let (dom, cand) = self.candidates(wi, wsi);
        let u = self.rest[i];
        // The missing c_a, all in one pass over the frames (each still summed over t in order, from −0.0 as
        // `Iterator::sum` does).
        let first_new = c_known.len();
        for &a in &cand {
            if !c_known.iter().any(|x| x.0 == a) {
                c_known.push((a, -0.0));
            }
        }
        if c_known.len() > first_new {
            for (f, v) in self.transforms.iter().zip(self.frames) {
                let vi = &v[i];
                for e in &mut c_known[first_new..] {
                    e.1 += f[e.0].apply(&u).dot(vi);
                }
            }
        }
        let c_known = &*c_known;
        let solve = |cand: &[usize]| self.solve(&u, cand, wi, wsi, c_known);
        let mut out = nonzero_weights(&cand, &solve(&cand));
        if out.len() > opt.max_influences.max(1) {
            out.truncate(opt.max_influences.max(1));
            let keep: Vec<usize> = out.iter().map(|x| x.0 as usize).collect();
            out = nonzero_weights(&keep, &solve(&keep));
        }
        normalise(&mut out);
        if out.is_empty() {
            out.push((dom as u32, 1.0));
        }
        out
    }

    /// The dominant bone of a vertex (its largest weight, else the largest smoothed weight) and its candidate
    /// bones, dominant first, then by decreasing smoothed weight, at most `nnz`.
    fn candidates(&self, wi: &[(u32, f64)], wsi: &[f64]) -> (usize, Vec<usize>) {
        let dom = wi
            .first()
            .map(|x| x.0 as usize)
            .unwrap_or_else(|| argmax(wsi));
        let mut cand: Vec<usize> = match self.neighbours {
            Some(nb) => {
                let mut c = vec![dom];
                if let Some(list) = nb.get(dom) {
                    c.extend(list.iter().map(|&b| b as usize));
                }
                c.extend(wi.iter().map(|x| x.0 as usize));
                c
            }
            None => (0..self.n_bones)
                .filter(|&j| wsi[j] > 1e-12 || j == dom)
                .collect(),
        };
        cand.sort_unstable();
        cand.dedup();
        cand.sort_by(|&a, &b| wsi[b].total_cmp(&wsi[a]).then(a.cmp(&b)));
        if let Some(p) = cand.iter().position(|&b| b == dom) {
            cand.remove(p);
            cand.insert(0, dom);
        }
        cand.truncate(self.opt.nnz.max(1));
        (dom, cand)
    }

    /// The QP of Eq. 12–13 for rest vertex `u` on the bones `cand`, started from its current weights `wi`.
    fn solve(
        &self,
        u: &V3,
        cand: &[usize],
        wi: &[(u32, f64)],
        wsi: &[f64],
        c_known: &[(usize, f64)],
    ) -> DVector<f64> {
        let (reg_scale, lambda) = (self.reg_scale, self.lambda);
        let c_of = |a: usize| c_known.iter().find(|x| x.0 == a).map_or(0.0, |x| x.1);
        let m = cand.len();
        // Q_ab = Σ_t (M_a^t u)·(M_b^t u) from the bone-pair moments; c_a = Σ_t (M_a^t u)·v^t.
        let mut q = DMatrix::zeros(m, m);
        let mut c = DVector::zeros(m);
        for a in 0..m {
            for b in a..m {
                let v = self.gram.get(cand[a], cand[b]).quadratic(u);
                q[(a, b)] = v / reg_scale;
                q[(b, a)] = v / reg_scale;
            }
            q[(a, a)] += lambda;
            c[a] = c_of(cand[a]) / reg_scale + lambda * wsi[cand[a]];
        }
        let x0 = DVector::from_iterator(
            m,
            cand.iter()
                .map(|&j| wi.iter().find(|x| x.0 as usize == j).map_or(0.0, |x| x.1)),
        );
        simplex_qp(&q, &c, &x0)
    }
}

fn argmax(v: &[f64]) -> usize {
    (0..v.len())
        .max_by(|&a, &b| v[a].total_cmp(&v[b]))
        .unwrap_or(0)
}

/// Normalise sparse weights to sum 1 (dropping non-positive entries).
pub fn normalise(w: &mut Vec<(u32, f64)>) {
    w.retain(|x| x.1 > 0.0 && x.1.is_finite());
    let s: f64 = w.iter().map(|x| x.1).sum();
    if s > 0.0 {
        for x in w.iter_mut() {
            x.1 /= s;
        }
    }
}

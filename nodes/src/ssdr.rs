//! SSDR refinement of a skeleton: skinning weights (paper Eq. 10–13) alternating with bone transforms, then the
//! skeleton motion of Eq. 14.
//!
//! Transfer4D (Maheshwari & Narain), Sec. 4.3, refines the bones found by `SplitBones` with a modified Dem Bones
//! (Le & Deng 2012, "Smooth skinning decomposition with rigid bones"; reference: electronicarts/dem-bones
//! `DemBones.h`). Given rest vertices u_i and their tracked positions v_i^t we minimise
//!
//! E = Σ_t Σ_i ‖v_i^t − Σ_j w_ij (R_j^t u_i + T_j^t)‖²                                   (Eq. 10–11)
//!
//! subject to w_ij ≥ 0, Σ_j w_ij = 1 and at most `max_influences` (4) non-zero weights per vertex (Eq. 12–13),
//! alternating two blocks, as Dem Bones does:
//!
//! - **Transforms** ([`update_transforms`]): for every frame (in parallel) and bone in turn (Gauss–Seidel), the
//!   weighted Kabsch solution for the residual q_i = v_i − Σ_{k≠j} w_ik M_k u_i, i.e. minimising
//!   Σ_i ‖q_i − w_ij M_j u_i‖², plus Dem Bones' translation-affinity soft constraint (`trans_affine` 10, p-norm
//!   `trans_affine_norm` 4: the bone also fits its core vertices, weighted by w^p).
//! - **Weights** ([`update_weights`]): per vertex (in parallel) a small convex QP min ‖A x − b‖²/s + λ‖x − x̃‖²,
//!   x ≥ 0, Σ x = 1 ([`simplex_qp`], an exact primal active-set method), where A's columns are the vertex moved
//!   by each candidate bone over all frames, s = model size² · T, λ = `weights_smooth` (1e-4) and x̃ are the
//!   weights after implicit Laplacian smoothing (I + L)⁻¹ w with Dem Bones' motion-aware edge weights
//!   1 / RMS_t(‖v_i − v_j‖ − ‖u_i − u_j‖). Candidates: the vertex's dominant bone, its skeleton neighbours (bones
//!   sharing a joint) and bones it already uses, ranked by x̃, at most `nnz`; if more than `max_influences`
//!   come out non-zero, the largest are kept and the QP is solved again on them.
//! - Stop after `iterations` (paper code: 5) or when the relative RMSE change stays below `tolerance` (1e-2) for
//!   `patience` (1) iterations.
//!
//! Unlike Dem Bones, the smoothness graph is **not** the mesh: it is the symmetric k-nearest-neighbour graph of
//! the rest vertices ([`knn_graph`]) with its connected components joined by nearest-vertex edges, so depth meshes
//! made of many pieces are smoothed across pieces (Dem Bones' known failure on multi-shell input).
//!
//! Skeleton motion (Eq. 14, as in the paper's code `get_joint_motion`): joint j at frame t is
//! j + mean_{v ∈ S_j}(AM_v^t − AM_v^0), with AM the LBS reconstruction and S_j the vertex set of joint j: the
//! partition set of the curve-skeleton node at the joint when the optional `curve` input is connected, else the
//! `joint_vertices` rest vertices nearest to the joint ([`joint_motion`]). The root is re-chosen as the junction
//! nearest the vertex centroid ([`choose_root`]); the skeleton topology and bone indices are those of the input.

use nalgebra::{DMatrix, DVector, Rotation3, Translation3, UnitQuaternion};
use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::skeleton::{
    check_trajectory, kd_tree, knn_graph, model_size, nearest_n, nearest_points, orient_tree,
};
use crate::types::{CurveSkeleton, Iso3, MotionSkeleton, SparseWeights, Trajectory, M3, V3};

// ---------------------------------------------------------------------------------------------------------------
// Small shared helpers (also used by `split_bones`, `zhang`, `le`).

/// A rigid transform as a matrix pair (faster to apply than a quaternion).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rt {
    pub r: M3,
    pub t: V3,
}

impl Rt {
    pub fn identity() -> Self {
        Rt {
            r: M3::identity(),
            t: V3::zeros(),
        }
    }
    #[inline]
    pub fn apply(&self, u: &V3) -> V3 {
        self.r * u + self.t
    }
    pub fn from_iso(m: &Iso3) -> Self {
        Rt {
            r: m.rotation.to_rotation_matrix().into_inner(),
            t: m.translation.vector,
        }
    }
    pub fn to_iso(&self) -> Iso3 {
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(self.r));
        Iso3::from_parts(Translation3::from(self.t), q)
    }
}

/// Per-frame rigid fit (Kabsch, Eq. 8) of every cluster: `out[t][c]` maps rest positions to frame t. Clusters with
/// fewer than 3 vertices get the identity (callers replace it). Fails (naming node `who`) when a fit is not finite
/// (positions so large that the covariance overflows).
pub fn cluster_transforms(
    rest: &[V3],
    frames: &[Vec<V3>],
    labels: &[u32],
    n_clusters: usize,
    who: &str,
) -> Result<Vec<Vec<Rt>>, NodeError> {
    let mut members = vec![Vec::new(); n_clusters];
    for (i, &l) in labels.iter().enumerate() {
        if (l as usize) < n_clusters {
            members[l as usize].push(i);
        }
    }
    frames
        .par_iter()
        .enumerate()
        .map(|(t, f)| {
            members
                .iter()
                .enumerate()
                .map(|(c, m)| {
                    if m.len() < 3 {
                        return Ok(Rt::identity());
                    }
                    let src: Vec<V3> = m.iter().map(|&i| rest[i]).collect();
                    let dst: Vec<V3> = m.iter().map(|&i| f[i]).collect();
                    let fit = crate::geom::kabsch(&src, &dst, None).ok_or_else(|| {
                        NodeError::invalid(format!(
                            "{who}: the rigid fit of cluster {c} in frame {t} is not finite (positions too large?)"
                        ))
                    })?;
                    Ok(Rt::from_iso(&fit))
                })
                .collect()
        })
        .collect()
}

/// Linear blend skinning of the rest vertices at every frame.
pub fn reconstruct(rest: &[V3], weights: &SparseWeights, transforms: &[Vec<Rt>]) -> Vec<Vec<V3>> {
    transforms
        .par_iter()
        .map(|m| {
            rest.iter()
                .zip(weights)
                .map(|(u, w)| {
                    if w.is_empty() {
                        return *u;
                    }
                    w.iter().map(|&(j, x)| x * m[j as usize].apply(u)).sum()
                })
                .collect()
        })
        .collect()
}

/// RMS distance between two sequences of frames.
pub fn sequence_rmse(a: &[Vec<V3>], b: &[Vec<V3>]) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for (fa, fb) in a.iter().zip(b) {
        for (p, q) in fa.iter().zip(fb) {
            s += (p - q).norm_squared();
            n += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        (s / n as f64).sqrt()
    }
}

/// The root joint: the junction (degree ≥ 3) nearest `centroid`; a leaf if there is no junction; any joint last.
pub fn choose_root(joints: &[V3], edges: &[[u32; 2]], centroid: &V3) -> usize {
    let mut deg = vec![0usize; joints.len()];
    for &[a, b] in edges {
        if let Some(d) = deg.get_mut(a as usize) {
            *d += 1;
        }
        if let Some(d) = deg.get_mut(b as usize) {
            *d += 1;
        }
    }
    let nearest = |ok: &dyn Fn(usize) -> bool| {
        (0..joints.len()).filter(|&j| ok(j)).min_by(|&a, &b| {
            (joints[a] - centroid)
                .norm()
                .total_cmp(&(joints[b] - centroid).norm())
        })
    };
    nearest(&|j| deg[j] >= 3)
        .or_else(|| nearest(&|j| deg[j] == 1))
        .or_else(|| nearest(&|_| true))
        .unwrap_or(0)
}

// ---------------------------------------------------------------------------------------------------------------
// Eq. 14.

/// Vertex sets of joints from a curve skeleton's partition: the set of the curve node at each joint (matched by
/// rest position); empty sets fall back to the union of the adjacent nodes' sets.
pub fn joint_vertex_sets_from_curve(joints: &[V3], curve: &CurveSkeleton) -> Vec<Vec<u32>> {
    let mut sets = vec![Vec::new(); curve.nodes.len()];
    for (v, &n) in curve.vertex_node.iter().enumerate() {
        if let Some(s) = sets.get_mut(n as usize) {
            s.push(v as u32);
        }
    }
    let mut nbr = vec![Vec::new(); curve.nodes.len()];
    for &[a, b] in &curve.edges {
        if (a as usize) < nbr.len() && (b as usize) < nbr.len() {
            nbr[a as usize].push(b as usize);
            nbr[b as usize].push(a as usize);
        }
    }
    joints
        .iter()
        .map(|j| {
            let Some(node) = (0..curve.nodes.len()).min_by(|&a, &b| {
                (curve.nodes[a] - j)
                    .norm()
                    .total_cmp(&(curve.nodes[b] - j).norm())
            }) else {
                return Vec::new();
            };
            if !sets[node].is_empty() {
                return sets[node].clone();
            }
            nbr[node]
                .iter()
                .flat_map(|&m| sets[m].iter().copied())
                .collect()
        })
        .collect()
}

/// Eq. 14: joint j at frame t = j + mean over S_j of (AM^t − AM^0). Joints with an empty set use the `k_fallback`
/// nearest rest vertices.
pub fn joint_motion(
    joints: &[V3],
    sets: &[Vec<u32>],
    rest: &[V3],
    recon: &[Vec<V3>],
    k_fallback: usize,
) -> Result<Vec<Vec<V3>>, NodeError> {
    let near = nearest_points(rest, joints, k_fallback.max(1))?;
    let sets: Vec<&[u32]> = (0..joints.len())
        .map(|j| match sets.get(j) {
            Some(s) if !s.is_empty() => s.as_slice(),
            _ => near[j].as_slice(),
        })
        .collect();
    Ok(recon
        .par_iter()
        .map(|frame| {
            joints
                .iter()
                .zip(&sets)
                .map(|(j, s)| {
                    if s.is_empty() {
                        return *j;
                    }
                    let d: V3 = s
                        .iter()
                        .map(|&v| frame[v as usize] - recon[0][v as usize])
                        .sum();
                    j + d / s.len() as f64
                })
                .collect()
        })
        .collect())
}

// ---------------------------------------------------------------------------------------------------------------
// The SSDR core.

/// Options of the SSDR solver (defaults: the paper's code and Dem Bones).
#[derive(Clone, Debug, PartialEq)]
pub struct SsdrOptions {
    pub iterations: usize,
    pub tolerance: f64,
    pub patience: usize,
    pub trans_iters: usize,
    pub trans_affine: f64,
    pub trans_affine_norm: f64,
    pub weights_iters: usize,
    pub nnz: usize,
    pub max_influences: usize,
    pub weights_smooth: f64,
    pub weights_smooth_step: f64,
    pub knn: usize,
}

impl Default for SsdrOptions {
    fn default() -> Self {
        SsdrOptions {
            iterations: 5,
            tolerance: 1e-2,
            patience: 1,
            trans_iters: 5,
            trans_affine: 10.0,
            trans_affine_norm: 4.0,
            weights_iters: 3,
            nnz: 8,
            max_influences: 4,
            weights_smooth: 1e-4,
            weights_smooth_step: 1.0,
            knn: 8,
        }
    }
}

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

/// Implicit Laplacian smoothing (I + step·(I − P))⁻¹ of dense per-vertex weights (`w[i][j]`), by Jacobi iterations
/// (contraction factor step/(1+step), run to 1e-4), then clipped and renormalised per vertex.
pub fn smooth_dense(w: &[Vec<f64>], lap: &[Vec<(u32, f64)>], step: f64) -> Vec<Vec<f64>> {
    let nb = w.first().map_or(0, Vec::len);
    let n = w.len();
    let flat: Vec<f64> = w.iter().flat_map(|r| r.iter().copied()).collect();
    let mut x = flat.clone();
    let mut next = vec![0.0; n * nb];
    let rate = step / (1.0 + step);
    let iters = if rate <= 0.0 || nb == 0 {
        0
    } else {
        ((1e-4f64).ln() / rate.ln()).ceil().clamp(1.0, 100.0) as usize
    };
    for _ in 0..iters {
        next.par_chunks_mut(nb).enumerate().for_each(|(i, acc)| {
            acc.copy_from_slice(&flat[i * nb..(i + 1) * nb]);
            for &(j, p) in &lap[i] {
                let xj = &x[j as usize * nb..(j as usize + 1) * nb];
                for (a, v) in acc.iter_mut().zip(xj) {
                    *a += step * p * v;
                }
            }
            for a in acc.iter_mut() {
                *a /= 1.0 + step;
            }
        });
        std::mem::swap(&mut x, &mut next);
    }
    x.chunks(nb.max(1))
        .zip(w)
        .map(|(xi, wi)| {
            let mut xi: Vec<f64> = xi.iter().map(|v| v.max(0.0)).collect();
            let s: f64 = xi.iter().sum();
            if s < 0.1 {
                xi.clone_from(wi);
            } else {
                for v in xi.iter_mut() {
                    *v /= s;
                }
            }
            xi
        })
        .collect()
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
        // KKT system [Q_FF 1; 1ᵀ 0] [z; ν] = [c_F; 1].
        let mut k = DMatrix::zeros(m + 1, m + 1);
        let mut rhs = DVector::zeros(m + 1);
        for (a, &i) in idx.iter().enumerate() {
            for (b, &j) in idx.iter().enumerate() {
                k[(a, b)] = q[(i, j)];
            }
            k[(a, m)] = 1.0;
            k[(m, a)] = 1.0;
            rhs[a] = c[i];
        }
        rhs[m] = 1.0;
        let sol = k.clone().lu().solve(&rhs).or_else(|| {
            for a in 0..m {
                k[(a, a)] += 1e-12 * (1.0 + q[(idx[a], idx[a])].abs());
            }
            k.lu().solve(&rhs)
        });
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
    let reg_scale = ms * ms * nf as f64;
    let lambda = opt.weights_smooth;
    let mut w = weights.clone();
    for _ in 0..opt.weights_iters.max(1) {
        let dense: Vec<Vec<f64>> = w
            .iter()
            .map(|wi| {
                let mut d = vec![0.0; n_bones];
                for &(j, x) in wi {
                    if (j as usize) < n_bones {
                        d[j as usize] += x;
                    }
                }
                d
            })
            .collect();
        let ws = smooth_dense(&dense, lap, opt.weights_smooth_step);
        w = (0..rest.len())
            .into_par_iter()
            .map(|i| {
                // Candidate bones.
                let dom = w[i]
                    .first()
                    .map(|x| x.0 as usize)
                    .unwrap_or_else(|| argmax(&ws[i]));
                let mut cand: Vec<usize> = match neighbours {
                    Some(nb) => {
                        let mut c = vec![dom];
                        if let Some(list) = nb.get(dom) {
                            c.extend(list.iter().map(|&b| b as usize));
                        }
                        c.extend(w[i].iter().map(|x| x.0 as usize));
                        c
                    }
                    None => (0..n_bones)
                        .filter(|&j| ws[i][j] > 1e-12 || j == dom)
                        .collect(),
                };
                cand.sort_unstable();
                cand.dedup();
                cand.sort_by(|&a, &b| ws[i][b].total_cmp(&ws[i][a]).then(a.cmp(&b)));
                if let Some(p) = cand.iter().position(|&b| b == dom) {
                    cand.remove(p);
                    cand.insert(0, dom);
                }
                cand.truncate(opt.nnz.max(1));
                let solve = |cand: &[usize]| -> DVector<f64> {
                    let m = cand.len();
                    // y[j][t] = M_j^t u_i.
                    let y: Vec<Vec<V3>> = cand
                        .iter()
                        .map(|&j| transforms.iter().map(|f| f[j].apply(&rest[i])).collect())
                        .collect();
                    let mut q = DMatrix::zeros(m, m);
                    let mut c = DVector::zeros(m);
                    for a in 0..m {
                        for b in a..m {
                            let v: f64 = (0..nf).map(|t| y[a][t].dot(&y[b][t])).sum();
                            q[(a, b)] = v / reg_scale;
                            q[(b, a)] = v / reg_scale;
                        }
                        q[(a, a)] += lambda;
                        let v: f64 = (0..nf).map(|t| y[a][t].dot(&frames[t][i])).sum();
                        c[a] = v / reg_scale + lambda * ws[i][cand[a]];
                    }
                    let x0 = DVector::from_iterator(
                        m,
                        cand.iter()
                            .map(|&j| w[i].iter().find(|x| x.0 as usize == j).map_or(0.0, |x| x.1)),
                    );
                    simplex_qp(&q, &c, &x0)
                };
                let x = solve(&cand);
                let mut out: Vec<(u32, f64)> = cand
                    .iter()
                    .zip(x.iter())
                    .filter(|(_, v)| **v > 1e-9)
                    .map(|(&j, &v)| (j as u32, v))
                    .collect();
                out.sort_by(|a, b| b.1.total_cmp(&a.1));
                if out.len() > opt.max_influences.max(1) {
                    out.truncate(opt.max_influences.max(1));
                    let keep: Vec<usize> = out.iter().map(|x| x.0 as usize).collect();
                    let x = solve(&keep);
                    out = keep
                        .iter()
                        .zip(x.iter())
                        .filter(|(_, v)| **v > 1e-9)
                        .map(|(&j, &v)| (j as u32, v))
                        .collect();
                    out.sort_by(|a, b| b.1.total_cmp(&a.1));
                }
                normalise(&mut out);
                if out.is_empty() {
                    out.push((dom as u32, 1.0));
                }
                out
            })
            .collect();
    }
    w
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

/// One transforms block: `trans_iters` Gauss–Seidel sweeps over the bones, every frame in parallel. Bones with no
/// weight keep their transforms.
pub fn update_transforms(
    rest: &[V3],
    frames: &[Vec<V3>],
    weights: &SparseWeights,
    transforms: &mut [Vec<Rt>],
    n_bones: usize,
    opt: &SsdrOptions,
) {
    let mut members: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n_bones];
    for (i, w) in weights.iter().enumerate() {
        for &(j, x) in w {
            if (j as usize) < n_bones && x > 0.0 {
                members[j as usize].push((i, x));
            }
        }
    }
    let p = opt.trans_affine_norm;
    // λ'_j = trans_affine · Σw / Σw^p.
    let affine: Vec<f64> = members
        .iter()
        .map(|m| {
            let s1: f64 = m.iter().map(|x| x.1).sum();
            let sp: f64 = m.iter().map(|x| x.1.powf(p)).sum();
            if sp > 0.0 {
                opt.trans_affine * s1 / sp
            } else {
                0.0
            }
        })
        .collect();
    // The affine term's weight of each member, λ'_j w^p: the same for every frame and sweep, so computed once
    // (powf dominated the sweeps' time).
    let affine_w: Vec<Vec<f64>> = members
        .iter()
        .zip(&affine)
        .map(|(m, &a)| m.iter().map(|&(_, w)| a * w.powf(p)).collect())
        .collect();
    transforms
        .par_iter_mut()
        .zip(frames.par_iter())
        .for_each(|(m, f)| {
            let mut r: Vec<V3> = rest
                .iter()
                .zip(weights)
                .map(|(u, w)| w.iter().map(|&(j, x)| x * m[j as usize].apply(u)).sum())
                .collect();
            for _ in 0..opt.trans_iters.max(1) {
                for j in 0..n_bones {
                    if members[j].is_empty() {
                        continue;
                    }
                    let old = m[j];
                    let (mut tl, mut tr, mut bl, mut br) =
                        (M3::zeros(), V3::zeros(), V3::zeros(), 0.0);
                    for (&(i, w), &c) in members[j].iter().zip(&affine_w[j]) {
                        let u = &rest[i];
                        let q = f[i] - r[i] + w * old.apply(u);
                        tl += w * q * u.transpose();
                        tr += w * q;
                        bl += w * w * u;
                        br += w * w;
                        if affine[j] > 0.0 {
                            tl += c * f[i] * u.transpose();
                            tr += c * f[i];
                            bl += c * u;
                            br += c;
                        }
                    }
                    if br <= 1e-300 {
                        continue;
                    }
                    let (a, b, c) = (tl / br, tr / br, bl / br);
                    let cov = a - b * c.transpose();
                    let rot = crate::geom::rotation_from_covariance(&cov.transpose());
                    let new = Rt {
                        r: rot,
                        t: b - rot * c,
                    };
                    m[j] = new;
                    for &(i, w) in &members[j] {
                        let u = &rest[i];
                        r[i] += w * (new.apply(u) - old.apply(u));
                    }
                }
            }
        });
}

/// Result of [`ssdr`].
#[derive(Clone, Debug)]
pub struct SsdrResult {
    pub weights: SparseWeights,
    pub transforms: Vec<Vec<Rt>>,
    /// RMSE after each global iteration (index 0: the input).
    pub rmse: Vec<f64>,
}

/// SSDR from given initial weights and transforms (Dem Bones `compute()` with the paper's stopping rule).
/// `neighbours`: bone adjacency restricting each vertex's candidate bones (None: any bone).
#[allow(clippy::too_many_arguments)]
pub fn ssdr(
    rest: &[V3],
    frames: &[Vec<V3>],
    weights: SparseWeights,
    transforms: Vec<Vec<Rt>>,
    n_bones: usize,
    neighbours: Option<&[Vec<u32>]>,
    opt: &SsdrOptions,
    cancel: &dyn Fn() -> Result<(), NodeError>,
) -> Result<SsdrResult, NodeError> {
    let adj = knn_graph(rest, opt.knn.max(1))?;
    let lap = smoothness_weights(rest, frames, &adj);
    ssdr_with_laplacian(
        rest, frames, weights, transforms, n_bones, neighbours, &lap, opt, cancel,
    )
}

/// [`ssdr`] with a precomputed smoothness graph.
#[allow(clippy::too_many_arguments)]
pub fn ssdr_with_laplacian(
    rest: &[V3],
    frames: &[Vec<V3>],
    mut weights: SparseWeights,
    mut transforms: Vec<Vec<Rt>>,
    n_bones: usize,
    neighbours: Option<&[Vec<u32>]>,
    lap: &[Vec<(u32, f64)>],
    opt: &SsdrOptions,
    cancel: &dyn Fn() -> Result<(), NodeError>,
) -> Result<SsdrResult, NodeError> {
    let mut hist = vec![sequence_rmse(
        &reconstruct(rest, &weights, &transforms),
        frames,
    )];
    let mut patience = opt.patience.max(1);
    for _ in 0..opt.iterations {
        cancel()?;
        update_transforms(rest, frames, &weights, &mut transforms, n_bones, opt);
        weights = update_weights(
            rest,
            frames,
            &transforms,
            &weights,
            lap,
            neighbours,
            n_bones,
            opt,
        );
        let e = sequence_rmse(&reconstruct(rest, &weights, &transforms), frames);
        let prev = *hist.last().unwrap_or(&e);
        hist.push(e);
        if prev <= 1e-300 || (prev - e).abs() / prev < opt.tolerance {
            patience -= 1;
            if patience == 0 {
                break;
            }
        } else {
            patience = opt.patience.max(1);
        }
    }
    Ok(SsdrResult {
        weights,
        transforms,
        rmse: hist,
    })
}

/// Refine a [`MotionSkeleton`] (from `SplitBones`) against a trajectory: SSDR weights and transforms, Eq. 14
/// joint motion, root re-chosen as the junction nearest the vertex centroid. `curve` (optional) gives the joint
/// vertex sets of Eq. 14.
pub fn refine_skeleton(
    skel: &MotionSkeleton,
    traj: &Trajectory,
    curve: Option<&CurveSkeleton>,
    opt: &SsdrOptions,
    joint_vertices: usize,
    cancel: &dyn Fn() -> Result<(), NodeError>,
) -> Result<(MotionSkeleton, Vec<f64>), NodeError> {
    let who = "SSDR";
    let n = check_trajectory(traj, 0, who)?;
    let frames = &traj.positions;
    let rest: Vec<V3> = if skel.rest_vertices.is_empty() {
        frames[0].clone()
    } else {
        skel.rest_vertices.clone()
    };
    if rest.len() != n {
        return Err(NodeError::invalid(format!(
            "{who}: skeleton has {} rest vertices but the trajectory has {n}",
            rest.len()
        )));
    }
    let nb = skel.bones.len();
    let nj = skel.joints.len();
    if nb == 0 || nj < 2 {
        return Err(NodeError::invalid(format!(
            "{who}: input skeleton has no bones"
        )));
    }
    if skel.bones.iter().flatten().any(|&j| j as usize >= nj) {
        return Err(NodeError::invalid(format!(
            "{who}: skeleton bone refers to a missing joint"
        )));
    }
    if skel.weights.len() != n {
        return Err(NodeError::invalid(format!(
            "{who}: skeleton has weights for {} vertices, expected {n}",
            skel.weights.len()
        )));
    }
    if let Some(c) = curve {
        if c.vertex_node.len() != n {
            return Err(NodeError::invalid(format!(
                "{who}: curve partition covers {} vertices, expected {n}",
                c.vertex_node.len()
            )));
        }
    }
    let mut weights = skel.weights.clone();
    for w in &mut weights {
        w.retain(|x| (x.0 as usize) < nb);
        normalise(w);
    }
    let transforms: Vec<Vec<Rt>> = if skel.bone_transforms.len() == frames.len()
        && skel.bone_transforms.iter().all(|f| f.len() == nb)
    {
        skel.bone_transforms
            .iter()
            .map(|f| f.iter().map(Rt::from_iso).collect())
            .collect()
    } else {
        let labels: Vec<u32> = weights
            .iter()
            .map(|w| w.first().map_or(u32::MAX, |x| x.0))
            .collect();
        cluster_transforms(&rest, frames, &labels, nb, who)?
    };
    // Vertices without weights: give them the bone of the nearest weighted vertex.
    if weights.iter().any(Vec::is_empty) {
        let ok: Vec<usize> = (0..n).filter(|&i| !weights[i].is_empty()).collect();
        if ok.is_empty() {
            return Err(NodeError::invalid(format!(
                "{who}: skeleton has no skinning weights"
            )));
        }
        let pts: Vec<V3> = ok.iter().map(|&i| rest[i]).collect();
        let tree = kd_tree(&pts)?;
        for i in 0..n {
            if weights[i].is_empty() {
                if let Some(&(k, _)) = nearest_n(&tree, &rest[i], 1).first() {
                    weights[i] = weights[ok[k as usize]].clone();
                }
            }
        }
    }
    let nbrs = bone_neighbours(&skel.bones);
    let res = ssdr(
        &rest,
        frames,
        weights,
        transforms,
        nb,
        Some(&nbrs),
        opt,
        cancel,
    )?;
    let recon = reconstruct(&rest, &res.weights, &res.transforms);
    let sets = match curve {
        Some(c) => joint_vertex_sets_from_curve(&skel.joints, c),
        None => nearest_points(&rest, &skel.joints, joint_vertices)?,
    };
    let joint_positions = joint_motion(&skel.joints, &sets, &rest, &recon, joint_vertices)?;
    let centroid = rest.iter().sum::<V3>() / n as f64;
    let root = choose_root(&skel.joints, &skel.bones, &centroid);
    let (parents, bones) = orient_tree(nj, &skel.bones, root).ok_or_else(|| {
        NodeError::invalid(format!(
            "{who}: the input skeleton's bones do not form a tree"
        ))
    })?;
    let out = MotionSkeleton {
        joints: skel.joints.clone(),
        parents,
        bones,
        joint_positions,
        bone_transforms: res
            .transforms
            .iter()
            .map(|f| f.iter().map(Rt::to_iso).collect())
            .collect(),
        weights: res.weights,
        rest_vertices: rest,
        fps: if traj.fps > 0.0 { traj.fps } else { skel.fps },
    };
    Ok((out, res.rmse))
}

// ---------------------------------------------------------------------------------------------------------------
// Node adapter.

t4d_runtime::params! {
    /// Parameters of [`Ssdr`].
    pub struct SsdrParams {
        iterations: u32 = 5, "global iterations (weights + transforms)", range(0.0, 100.0);
        tolerance: f64 = 1e-2, "stop when the relative RMSE change is below this", range(0.0, 1.0);
        patience: u32 = 1, "iterations below the tolerance before stopping", range(1.0, 10.0);
        trans_iters: u32 = 5, "transform sweeps per global iteration", range(1.0, 50.0);
        trans_affine: f64 = 10.0, "translation-affinity soft constraint (Dem Bones)", range(0.0, 1000.0);
        trans_affine_norm: f64 = 4.0, "p-norm of the translation-affinity constraint", range(1.0, 16.0);
        weights_iters: u32 = 3, "weight solves per global iteration", range(1.0, 20.0);
        nnz: u32 = 8, "candidate bones per vertex", range(1.0, 32.0);
        max_influences: u32 = 4, "maximum non-zero weights per vertex", range(1.0, 4.0);
        weights_smooth: f64 = 1e-4, "weights smoothness soft constraint", range(0.0, 1.0);
        weights_smooth_step: f64 = 1.0, "step of the implicit Laplacian smoothing", range(0.0, 100.0);
        knn: u32 = 8, "neighbours per vertex in the smoothness graph", range(1.0, 64.0);
        joint_vertices: u32 = 16, "rest vertices per joint for Eq. 14 when no curve is connected", range(1.0, 1000.0);
    }
}

impl SsdrParams {
    pub fn options(&self) -> SsdrOptions {
        SsdrOptions {
            iterations: self.iterations as usize,
            tolerance: self.tolerance,
            patience: self.patience as usize,
            trans_iters: self.trans_iters as usize,
            trans_affine: self.trans_affine,
            trans_affine_norm: self.trans_affine_norm,
            weights_iters: self.weights_iters as usize,
            nnz: self.nnz as usize,
            max_influences: self.max_influences as usize,
            weights_smooth: self.weights_smooth,
            weights_smooth_step: self.weights_smooth_step,
            knn: self.knn as usize,
        }
    }
}

/// SSDR refinement of a `SplitBones` skeleton (paper Sec. 4.3, Eq. 10–14).
pub struct Ssdr;

impl Node for Ssdr {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "SSDR",
            1,
            "Skeleton",
            "Skinning weights and bone transforms by SSDR (Dem Bones), then the skeleton motion (Eq. 10–14).",
        )
        .input("skeleton", PortType::MotionSkeleton, "skeleton from SplitBones")
        .input("trajectory", PortType::Trajectory, "tracked vertex positions")
        .optional_input(
            "curve",
            PortType::CurveSkeleton,
            "curve skeleton whose partition gives the joint vertex sets of Eq. 14",
        )
        .output("skeleton", PortType::MotionSkeleton, "refined skeleton")
        .params::<SsdrParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: SsdrParams = ctx.params()?;
        let skel = inputs.get::<MotionSkeleton>("skeleton")?;
        let traj = inputs.get::<Trajectory>("trajectory")?;
        let curve = inputs.get_opt::<CurveSkeleton>("curve")?;
        let cancel = || ctx.check_cancel();
        let (out, hist) = refine_skeleton(
            &skel,
            &traj,
            curve.as_deref(),
            &p.options(),
            p.joint_vertices as usize,
            &cancel,
        )?;
        ctx.progress(
            1.0,
            format!(
                "RMSE {:.5} → {:.5}",
                hist.first().copied().unwrap_or(0.0),
                hist.last().copied().unwrap_or(0.0)
            ),
        );
        Outputs::new().with("skeleton", out)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(Ssdr);
}

// ---------------------------------------------------------------------------------------------------------------
// Synthetic data shared by the tests of split_bones, ssdr, zhang and le.

#[cfg(test)]
pub(crate) mod synth {
    use super::*;

    /// An articulated chain along +x: `segments` rigid segments of length `len`, points on a tube of radius
    /// `radius` around the axis, hinged about z at the segment ends; segment s bends by `angle_s(t)` relative to
    /// its parent.
    pub struct Chain {
        pub rest: Vec<V3>,
        pub frames: Vec<Vec<V3>>,
        /// True hinge positions at rest (segment starts, excluding the base) and the tip.
        pub hinges: Vec<V3>,
        /// Per frame, per segment: the true rigid transform.
        pub transforms: Vec<Vec<Rt>>,
        /// Segment of each vertex (by rest x).
        pub segment: Vec<u32>,
        pub len: f64,
    }

    /// Transforms of each segment at angles `angles` (one per segment, relative to the parent; segment 0 about
    /// the base).
    pub fn chain_transforms(angles: &[f64], len: f64) -> Vec<Rt> {
        let mut out = Vec::new();
        let mut acc = Rt::identity();
        for (s, a) in angles.iter().enumerate() {
            let pivot = V3::new(s as f64 * len, 0.0, 0.0);
            let rot = *Rotation3::from_axis_angle(&V3::z_axis(), *a).matrix();
            // Rotate about the pivot (in the parent's rest frame), then apply the parent.
            let local = Rt {
                r: rot,
                t: pivot - rot * pivot,
            };
            acc = Rt {
                r: acc.r * local.r,
                t: acc.r * local.t + acc.t,
            };
            out.push(acc);
        }
        out
    }

    /// A chain whose vertices move rigidly with their segment; angles grow over time.
    pub fn chain(segments: usize, per_segment: usize, frames: usize, max_angle: f64) -> Chain {
        let len = 1.0;
        let radius = 0.12;
        let mut rest = Vec::new();
        let mut segment = Vec::new();
        let total = segments * per_segment;
        for k in 0..total {
            // Deterministic low-discrepancy layout along x and around the tube.
            let x = (k as f64 + 0.5) / total as f64 * segments as f64 * len;
            let phi = k as f64 * 2.399_963;
            let rr = radius * (0.6 + 0.4 * ((k * 7 % 13) as f64 / 12.0));
            rest.push(V3::new(x, rr * phi.cos(), rr * phi.sin()));
            segment.push(((x / len) as usize).min(segments - 1) as u32);
        }
        let mut all = Vec::new();
        let mut transforms = Vec::new();
        for t in 0..frames {
            let s = t as f64 / (frames.max(2) - 1) as f64;
            let angles: Vec<f64> = (0..segments)
                .map(|g| {
                    if g == 0 {
                        0.3 * s * max_angle
                    } else {
                        max_angle
                            * s
                            * if g % 2 == 0 { -1.0 } else { 1.0 }
                            * (1.0 + 0.3 * (t as f64 * 0.7 + g as f64).sin())
                    }
                })
                .collect();
            let m = chain_transforms(&angles, len);
            all.push(
                rest.iter()
                    .zip(&segment)
                    .map(|(u, &g)| m[g as usize].apply(u))
                    .collect(),
            );
            transforms.push(m);
        }
        let hinges = (1..=segments)
            .map(|s| V3::new(s as f64 * len, 0.0, 0.0))
            .collect();
        Chain {
            rest,
            frames: all,
            hinges,
            transforms,
            segment,
            len,
        }
    }

    /// Smooth LBS weights for a chain: across each hinge a smoothstep of half-width `width`.
    pub fn chain_weights(c: &Chain, width: f64) -> SparseWeights {
        let segs = c.hinges.len();
        c.rest
            .iter()
            .map(|u| {
                let mut w = vec![0.0; segs];
                let g = ((u.x / c.len) as usize).min(segs - 1);
                w[g] = 1.0;
                // Blend with the neighbouring segment near each interior hinge.
                for h in 1..segs {
                    let d = (u.x - h as f64 * c.len) / width;
                    if d.abs() < 1.0 {
                        let s = 0.5 + 0.5 * (d * std::f64::consts::FRAC_PI_2).sin();
                        w = vec![0.0; segs];
                        w[h - 1] = 1.0 - s;
                        w[h] = s;
                    }
                }
                let mut out: Vec<(u32, f64)> = w
                    .iter()
                    .enumerate()
                    .filter(|x| *x.1 > 1e-12)
                    .map(|(j, &x)| (j as u32, x))
                    .collect();
                out.sort_by(|a, b| b.1.total_cmp(&a.1));
                out
            })
            .collect()
    }

    /// Frames of `rest` skinned by `weights` with `transforms`.
    pub fn skin(rest: &[V3], weights: &SparseWeights, transforms: &[Vec<Rt>]) -> Vec<Vec<V3>> {
        reconstruct(rest, weights, transforms)
    }

    pub fn trajectory(frames: Vec<Vec<V3>>) -> Trajectory {
        Trajectory {
            positions: frames,
            fps: 30.0,
            ..Default::default()
        }
    }

    /// A straight curve skeleton along the chain's axis with nodes every `spacing`, partitioned by nearest node.
    pub fn chain_curve(c: &Chain, spacing: f64) -> CurveSkeleton {
        let total = c.hinges.len() as f64 * c.len;
        let n = (total / spacing).round() as usize + 1;
        let nodes: Vec<V3> = (0..n)
            .map(|k| V3::new(k as f64 * spacing, 0.0, 0.0))
            .collect();
        let edges = (0..n - 1).map(|k| [k as u32, k as u32 + 1]).collect();
        let vertex_node = c
            .rest
            .iter()
            .map(|u| ((u.x / spacing).round() as usize).min(n - 1) as u32)
            .collect();
        CurveSkeleton {
            nodes,
            edges,
            vertex_node,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::synth::*;
    use super::*;
    use crate::skeleton::{graph_components, validate_skeleton};

    fn no_cancel() -> Result<(), NodeError> {
        Ok(())
    }

    #[test]
    fn per_frame_kabsch_recovers_every_bone() {
        let c = chain(3, 120, 8, 0.9);
        let m = cluster_transforms(&c.rest, &c.frames, &c.segment, 3, "test").unwrap();
        for (t, f) in m.iter().enumerate() {
            for (b, rt) in f.iter().enumerate() {
                let truth = c.transforms[t][b];
                assert!((rt.r - truth.r).norm() < 1e-9, "frame {t} bone {b}");
                assert!((rt.t - truth.t).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn simplex_qp_matches_known_solutions() {
        // Unconstrained optimum inside the simplex.
        let q = DMatrix::from_row_slice(2, 2, &[2.0, 0.0, 0.0, 2.0]);
        let c = DVector::from_vec(vec![0.6 * 2.0, 0.4 * 2.0]);
        let x = simplex_qp(&q, &c, &DVector::from_vec(vec![0.5, 0.5]));
        assert!((x[0] - 0.6).abs() < 1e-12 && (x[1] - 0.4).abs() < 1e-12);
        // Optimum outside: target (1.5, -0.5, 0) → projection onto the simplex is (1, 0, 0).
        let q = DMatrix::identity(3, 3);
        let c = DVector::from_vec(vec![1.5, -0.5, 0.0]);
        let x = simplex_qp(&q, &c, &DVector::from_vec(vec![0.0, 0.0, 1.0]));
        assert!(
            (x[0] - 1.0).abs() < 1e-12 && x[1].abs() < 1e-12 && x[2].abs() < 1e-12,
            "{x}"
        );
    }

    #[test]
    fn ssdr_recovers_known_lbs_weights() {
        let mut c = chain(3, 150, 10, 0.8);
        let truth = chain_weights(&c, 0.25);
        c.frames = skin(&c.rest, &truth, &c.transforms);
        // Start from hard labels and the per-cluster Kabsch fits.
        let hard: SparseWeights = c.segment.iter().map(|&g| vec![(g, 1.0)]).collect();
        let m0 = cluster_transforms(&c.rest, &c.frames, &c.segment, 3, "test").unwrap();
        let e0 = sequence_rmse(&reconstruct(&c.rest, &hard, &m0), &c.frames);
        let bones = [[0u32, 1], [1, 2], [2, 3]];
        let nb = bone_neighbours(&bones);
        let run = |opt: &SsdrOptions| {
            let r = ssdr(
                &c.rest,
                &c.frames,
                hard.clone(),
                m0.clone(),
                3,
                Some(&nb),
                opt,
                &no_cancel,
            )
            .unwrap();
            let mean: f64 = r
                .weights
                .iter()
                .zip(&truth)
                .map(|(w, t)| (w[0].1 - t[0].1).abs())
                .sum::<f64>()
                / truth.len() as f64;
            let mut worst: f64 = 0.0;
            for (w, t) in r.weights.iter().zip(&truth) {
                assert!(w.len() <= 4);
                for b in 0..3u32 {
                    let x = w.iter().find(|x| x.0 == b).map_or(0.0, |x| x.1);
                    let y = t.iter().find(|x| x.0 == b).map_or(0.0, |x| x.1);
                    worst = worst.max((x - y).abs());
                }
            }
            (*r.rmse.last().unwrap(), mean, worst)
        };
        // Pure LBS objective (no translation-affinity prior): converges to the true weights.
        let exact = SsdrOptions {
            iterations: 30,
            tolerance: 0.0,
            trans_affine: 0.0,
            ..Default::default()
        };
        let (e, mean, worst) = run(&exact);
        assert!(e < 1e-4 && e < 0.02 * e0, "rmse {e0} → {e}");
        assert!(
            mean < 0.005 && worst < 0.1,
            "weight errors mean {mean} worst {worst}"
        );
        // Defaults (Dem Bones' affinity prior biases slightly toward rigid cores).
        let (e, mean, worst) = run(&SsdrOptions::default());
        assert!(e < 1.5e-3 && e < 0.2 * e0, "rmse {e0} → {e}");
        assert!(
            mean < 0.02 && worst < 0.25,
            "weight errors mean {mean} worst {worst}"
        );
    }

    #[test]
    fn knn_graph_joins_components() {
        let mut pts: Vec<V3> = (0..30)
            .map(|i| V3::new(i as f64 * 0.01, 0.0, 0.0))
            .collect();
        pts.extend((0..30).map(|i| V3::new(5.0 + i as f64 * 0.01, 0.0, 0.0)));
        pts.extend((0..30).map(|i| V3::new(0.0, 9.0 + i as f64 * 0.01, 0.0)));
        let adj = knn_graph(&pts, 4).unwrap();
        assert_eq!(graph_components(&adj).1, 1);
    }

    #[test]
    fn refine_keeps_topology_and_gives_valid_skeleton() {
        let mut c = chain(2, 150, 12, 0.9);
        let truth = chain_weights(&c, 0.2);
        c.frames = skin(&c.rest, &truth, &c.transforms);
        let hard: SparseWeights = c.segment.iter().map(|&g| vec![(g, 1.0)]).collect();
        let skel = MotionSkeleton {
            joints: vec![V3::zeros(), c.hinges[0], c.hinges[1]],
            parents: vec![None, Some(0), Some(1)],
            bones: vec![[0, 1], [1, 2]],
            weights: hard,
            rest_vertices: c.rest.clone(),
            ..Default::default()
        };
        let traj = trajectory(c.frames.clone());
        let (out, hist) =
            refine_skeleton(&skel, &traj, None, &SsdrOptions::default(), 16, &no_cancel).unwrap();
        validate_skeleton(&out).unwrap();
        assert!(hist.last().unwrap() < &(0.5 * hist[0]), "{hist:?}");
        // Hinge joint follows the true hinge within a few percent of the segment length.
        for (t, f) in out.joint_positions.iter().enumerate() {
            let truth = c.transforms[t][0].apply(&c.hinges[0]);
            assert!(
                (f[1] - truth).norm() < 0.06,
                "frame {t}: {:?} vs {truth:?}",
                f[1]
            );
        }
    }

    #[test]
    fn errors_on_bad_input() {
        let c = chain(2, 50, 3, 0.5);
        let skel = MotionSkeleton {
            joints: vec![V3::zeros(), c.hinges[0], c.hinges[1]],
            parents: vec![None, Some(0), Some(1)],
            bones: vec![[0, 1], [1, 2]],
            weights: c.segment.iter().map(|&g| vec![(g, 1.0)]).collect(),
            rest_vertices: c.rest.clone(),
            ..Default::default()
        };
        let opt = SsdrOptions::default();
        let empty = trajectory(vec![]);
        assert!(refine_skeleton(&skel, &empty, None, &opt, 8, &no_cancel).is_err());
        let short = trajectory(vec![c.rest[..10].to_vec()]);
        assert!(refine_skeleton(&skel, &short, None, &opt, 8, &no_cancel).is_err());
        let mut nan = c.frames.clone();
        nan[1][3].x = f64::NAN;
        assert!(refine_skeleton(&skel, &trajectory(nan), None, &opt, 8, &no_cancel).is_err());
    }

    #[test]
    fn node_cooks() {
        let c = chain(2, 60, 4, 0.5);
        let skel = MotionSkeleton {
            joints: vec![V3::zeros(), c.hinges[0], c.hinges[1]],
            parents: vec![None, Some(0), Some(1)],
            bones: vec![[0, 1], [1, 2]],
            weights: c.segment.iter().map(|&g| vec![(g, 1.0)]).collect(),
            rest_vertices: c.rest.clone(),
            ..Default::default()
        };
        let mut m = std::collections::BTreeMap::new();
        m.insert(
            "skeleton".to_string(),
            t4d_runtime::Value::encode(skel).unwrap().0,
        );
        m.insert(
            "trajectory".to_string(),
            t4d_runtime::Value::encode(trajectory(c.frames.clone()))
                .unwrap()
                .0,
        );
        let ctx = CookCtx::standalone("ssdr", Default::default());
        assert!(Ssdr.cook(&ctx, &Inputs::from_values(m)).is_ok());
    }
}

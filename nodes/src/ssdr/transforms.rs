//! SSDR's transforms block and the LBS model, paper Eq. 10–11 (Transfer4D Sec. 4.3; Dem Bones' transforms
//! update): rigid bone transforms, their per-cluster Kabsch initialisation, the linear blend skinning
//! reconstruction and its RMSE.

use nalgebra::{Rotation3, Translation3, UnitQuaternion};
use rayon::prelude::*;
use t4d_runtime::prelude::*;

use super::SsdrOptions;
use crate::types::{Iso3, SparseWeights, M3, V3};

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

/// `sequence_rmse(&reconstruct(rest, weights, transforms), frames)` without storing the reconstruction: frames in
/// parallel.
pub fn reconstruction_rmse(
    rest: &[V3],
    weights: &SparseWeights,
    transforms: &[Vec<Rt>],
    frames: &[Vec<V3>],
) -> f64 {
    let (s, n) = transforms
        .par_iter()
        .zip(frames)
        .map(|(m, f)| {
            let mut s = 0.0;
            for ((u, w), v) in rest.iter().zip(weights).zip(f) {
                let p: V3 = if w.is_empty() {
                    *u
                } else {
                    w.iter().map(|&(j, x)| x * m[j as usize].apply(u)).sum()
                };
                s += (p - v).norm_squared();
            }
            (s, rest.len().min(f.len()))
        })
        .reduce(|| (0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    if n == 0 {
        0.0
    } else {
        (s / n as f64).sqrt()
    }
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

/// Second moments of the rest vertices shared by bone `j` and bone `k` (k ≠ j), weighted by w_ij w_ik:
/// Σ w_ij w_ik u uᵀ, Σ w_ij w_ik u and Σ w_ij w_ik. They do not depend on the frame.
#[derive(Clone, Copy, Debug)]
struct PairMoment {
    k: usize,
    uu: M3,
    u: V3,
    s: f64,
}

/// One transforms block: `trans_iters` Gauss–Seidel sweeps over the bones, every frame in parallel. Bones with no
/// weight keep their transforms.
///
/// Bone j's weighted Kabsch problem is built from sums over its member vertices i (weight w_i = w_ij, affine
/// weight c_i = λ'_j w_i^p, target f_i, residual q_i = f_i − Σ_{k≠j} w_ik M_k u_i):
///
/// H = Σ w_i q_i u_iᵀ + Σ c_i f_i u_iᵀ,  h = Σ w_i q_i + Σ c_i f_i,  Σ (w_i² + c_i) u_i,  Σ (w_i² + c_i).
///
/// q_i is linear in the other bones' transforms, so H = Σ (w_i + c_i) f_i u_iᵀ − Σ_{k≠j} (R_k P_jk + t_k p_jkᵀ)
/// and h = Σ (w_i + c_i) f_i − Σ_{k≠j} (R_k p_jk + t_k s_jk), with the frame-independent [`PairMoment`]s
/// P_jk, p_jk, s_jk. So one pass over the vertices per frame sets up every sweep, and a sweep costs
/// O(bone pairs) instead of O(vertices): the same Gauss–Seidel iterates as summing over the vertices in every
/// sweep, up to rounding (test `moment_sweeps_match_vertex_sweeps`).
pub fn update_transforms(
    rest: &[V3],
    frames: &[Vec<V3>],
    weights: &SparseWeights,
    transforms: &mut [Vec<Rt>],
    n_bones: usize,
    opt: &SsdrOptions,
) {
    let bones_of = |w: &Vec<(u32, f64)>| -> Vec<(usize, f64)> {
        let mut b: Vec<(usize, f64)> = Vec::with_capacity(w.len());
        for &(j, x) in w {
            if (j as usize) < n_bones && x > 0.0 {
                match b.iter_mut().find(|e| e.0 == j as usize) {
                    Some(e) => e.1 += x,
                    None => b.push((j as usize, x)),
                }
            }
        }
        b
    };
    let per_vertex: Vec<Vec<(usize, f64)>> = weights.iter().map(bones_of).collect();
    let p = opt.trans_affine_norm;
    // λ'_j = trans_affine · Σw / Σw^p.
    let (mut s1, mut sp) = (vec![0.0; n_bones], vec![0.0; n_bones]);
    for b in &per_vertex {
        for &(j, x) in b {
            s1[j] += x;
            sp[j] += x.powf(p);
        }
    }
    let affine: Vec<f64> = (0..n_bones)
        .map(|j| {
            if sp[j] > 0.0 {
                opt.trans_affine * s1[j] / sp[j]
            } else {
                0.0
            }
        })
        .collect();
    // Per vertex and bone: (bone, w + c) with c = λ'_j w^p, the weight of f_i in H and h. Per bone: Σ (w² + c) u
    // and Σ (w² + c). Per ordered bone pair: the moments.
    let mut fw: Vec<Vec<(usize, f64)>> = Vec::with_capacity(per_vertex.len());
    let (mut bl, mut br) = (vec![V3::zeros(); n_bones], vec![0.0; n_bones]);
    let mut pairs: std::collections::BTreeMap<(usize, usize), PairMoment> = Default::default();
    for (b, u) in per_vertex.iter().zip(rest) {
        let mut row = Vec::with_capacity(b.len());
        for &(j, w) in b {
            let c = affine[j] * w.powf(p);
            row.push((j, w + c));
            bl[j] += (w * w + c) * u;
            br[j] += w * w + c;
            for &(k, wk) in b {
                if k != j {
                    let e = pairs.entry((j, k)).or_insert(PairMoment {
                        k,
                        uu: M3::zeros(),
                        u: V3::zeros(),
                        s: 0.0,
                    });
                    let ww = w * wk;
                    e.uu += ww * u * u.transpose();
                    e.u += ww * u;
                    e.s += ww;
                }
            }
        }
        fw.push(row);
    }
    let mut coupled: Vec<Vec<PairMoment>> = vec![Vec::new(); n_bones];
    for ((j, _), m) in pairs {
        coupled[j].push(m);
    }
    transforms
        .par_iter_mut()
        .zip(frames.par_iter())
        .for_each(|(m, f)| {
            // Σ (w + c) f uᵀ and Σ (w + c) f per bone: the only sums over the vertices, once per frame.
            let (mut fu, mut fs) = (vec![M3::zeros(); n_bones], vec![V3::zeros(); n_bones]);
            for ((row, u), v) in fw.iter().zip(rest).zip(f) {
                for &(j, a) in row {
                    let av = a * v;
                    fu[j] += av * u.transpose();
                    fs[j] += av;
                }
            }
            for _ in 0..opt.trans_iters.max(1) {
                for j in 0..n_bones {
                    if br[j] <= 1e-300 {
                        continue;
                    }
                    let (mut tl, mut tr) = (fu[j], fs[j]);
                    for e in &coupled[j] {
                        let mk = &m[e.k];
                        tl -= mk.r * e.uu + mk.t * e.u.transpose();
                        tr -= mk.r * e.u + mk.t * e.s;
                    }
                    let (a, b, c) = (tl / br[j], tr / br[j], bl[j] / br[j]);
                    let cov = a - b * c.transpose();
                    let rot = crate::geom::rotation_from_covariance(&cov.transpose());
                    m[j] = Rt {
                        r: rot,
                        t: b - rot * c,
                    };
                }
            }
        });
}

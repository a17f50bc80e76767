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

//! Step 2 of the retargeting: how the source frame relates to the target frame. The rotation `A` (Kabsch of
//! the embedded joints), the size ratio `k` and the rest similarity of the embedding.

use nalgebra::SVD;

use crate::geom;
use crate::types::{Quat, Rig, M3, V3};

/// Rotation of the Kabsch fit `src → dst`, or `None` when the points span fewer than two dimensions.
pub(super) fn fitted_rotation(src: &[V3], dst: &[V3]) -> Option<Quat> {
    let n = src.len().min(dst.len());
    if n < 3 {
        return None;
    }
    let cs = src[..n].iter().sum::<V3>() / n as f64;
    let cd = dst[..n].iter().sum::<V3>() / n as f64;
    let mut h = M3::zeros();
    for i in 0..n {
        h += (src[i] - cs) * (dst[i] - cd).transpose();
    }
    if !h.iter().all(|x| x.is_finite()) {
        return None;
    }
    let sv = SVD::new(h, false, false).singular_values;
    let mut s: Vec<f64> = sv.iter().copied().collect();
    s.sort_by(|a, b| b.total_cmp(a));
    if s[0].is_nan() || s[0] <= 0.0 || s[1] <= 1e-9 * s[0] {
        return None;
    }
    geom::rotation_from_matrix(&geom::rotation_from_covariance(&h))
}

pub(super) fn is_embedded(rig: &Rig, source_joint: usize) -> bool {
    rig.embedded.get(source_joint).copied().unwrap_or(true)
}

/// The source→target frame rotation `A`: Kabsch of the embedded joints' source rest positions onto the rig
/// joints (identity when they span fewer than two dimensions).
pub fn fit_frame(rig: &Rig, source_rest: &[V3]) -> Quat {
    let (src, dst): (Vec<V3>, Vec<V3>) = (0..rig.joints.len())
        .filter_map(|j| {
            let s = rig.source_joint[j] as usize;
            (is_embedded(rig, s) && s < source_rest.len()).then(|| (source_rest[s], rig.joints[j]))
        })
        .unzip();
    fitted_rotation(&src, &dst).unwrap_or_else(Quat::identity)
}

/// Size ratio target / source: Σ rig bone lengths over Σ lengths of the same source bones at rest (embedded rig
/// bones only); bbox diagonals of the same joints as a fallback; 1 when both are degenerate.
pub fn size_ratio(rig: &Rig, source_rest: &[V3]) -> f64 {
    let (mut lt, mut ls) = (0.0, 0.0);
    let mut pts_t = Vec::new();
    let mut pts_s = Vec::new();
    for j in 0..rig.joints.len() {
        let sj = rig.source_joint[j] as usize;
        if !is_embedded(rig, sj) {
            continue;
        }
        pts_t.push(rig.joints[j]);
        pts_s.push(source_rest[sj]);
        if let Some(p) = rig.parents[j] {
            let sp = rig.source_joint[p as usize] as usize;
            lt += (rig.joints[j] - rig.joints[p as usize]).norm();
            ls += (source_rest[sj] - source_rest[sp]).norm();
        }
    }
    if lt > 0.0 && ls > 0.0 {
        return lt / ls;
    }
    let (dt, ds) = (geom::bbox_diagonal(&pts_t), geom::bbox_diagonal(&pts_s));
    if dt > 0.0 && ds > 0.0 {
        dt / ds
    } else {
        1.0
    }
}

/// The source-frame point standing for target point `x` under the rest similarity of the embedding:
/// `c_s + A⁻¹ (x − c_t) / k`, with `c_s`, `c_t` the centroids of the embedded joints (source rest / rig) and `A`,
/// `k` the frame rotation and size ratio.
#[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(ratio > 0.0)` also rejects NaN
pub fn source_point(rig: &Rig, source_rest: &[V3], align: &Quat, ratio: f64, x: &V3) -> V3 {
    let (mut cs, mut ct, mut n) = (V3::zeros(), V3::zeros(), 0usize);
    for j in 0..rig.joints.len() {
        let sj = rig.source_joint[j] as usize;
        if is_embedded(rig, sj) && sj < source_rest.len() {
            cs += source_rest[sj];
            ct += rig.joints[j];
            n += 1;
        }
    }
    if n == 0 || !(ratio > 0.0) {
        return *x;
    }
    let (cs, ct) = (cs / n as f64, ct / n as f64);
    cs + align.inverse() * (x - ct) / ratio
}

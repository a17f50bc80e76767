//! Quaternion helpers of the retargeting: minimal swing, sign continuity, weighted mean.

use nalgebra::Quaternion;

use crate::types::{Quat, V3};

/// The minimal rotation taking direction `a` to direction `b` (identity if either is zero; π about an axis
/// perpendicular to `a` when they are opposite). Exact identity for `a ∥ b`.
pub fn swing_between(a: &V3, b: &V3) -> Quat {
    let (Some(a), Some(b)) = (a.try_normalize(1e-300), b.try_normalize(1e-300)) else {
        return Quat::identity();
    };
    let w = 1.0 + a.dot(&b);
    if w < 1e-12 {
        let helper = if a.x.abs() < 0.9 { V3::x() } else { V3::y() };
        let axis = nalgebra::Unit::new_normalize(a.cross(&helper));
        return Quat::from_axis_angle(&axis, std::f64::consts::PI);
    }
    let v = a.cross(&b);
    Quat::new_normalize(Quaternion::new(w, v.x, v.y, v.z))
}

/// Flip quaternion signs so that consecutive quaternions have a non-negative dot product (first one: w ≥ 0).
pub fn make_continuous(seq: &mut [Quat]) {
    let mut prev: Option<Quat> = None;
    for q in seq.iter_mut() {
        let flip = match prev {
            None => q.w < 0.0,
            Some(p) => q.coords.dot(&p.coords) < 0.0,
        };
        if flip {
            *q = Quat::new_unchecked(-q.into_inner());
        }
        prev = Some(*q);
    }
}

/// Normalised, sign-aligned (to the first) weighted mean of quaternions; identity for none.
pub fn mean_rotation(qs: &[(Quat, f64)]) -> Quat {
    let Some((first, _)) = qs.first() else {
        return Quat::identity();
    };
    let mut acc = nalgebra::Vector4::zeros();
    for (q, w) in qs {
        let s = if q.coords.dot(&first.coords) < 0.0 {
            -1.0
        } else {
            1.0
        };
        acc += q.coords * (s * w);
    }
    if acc.norm() < 1e-300 {
        return *first;
    }
    Quat::new_normalize(Quaternion::from(acc))
}

//! Orientation of the source skeleton by registering the captured surface to the target (not in Pinocchio, whose
//! skeleton is a template in the target's frame).
//!
//! The capture's up direction is known (camera extrinsics / gravity; a `RenderDepth` video back-projects into the
//! +Y-up frame), but not which way the creature faces. Instead of trying quarter turns and mirrors and keeping
//! the embedding with the lowest Pinocchio penalty (which only sees the skeleton's shape, and turned the Fox by
//! 177°), the skeleton's own rest vertices (the incomplete source mesh it was built from, in the same frame) are
//! fitted onto the target's surface: yaw about up, scale and translation, minimising a robust sum of squared
//! signed distances (the target's distance field) by Gauss–Newton from several yaw starts. A proper rotation
//! only: a capture and a target of the same kind of creature are both right-handed, so no mirror is needed.
//!
//! Only the captured surface and the target mesh are used (both pipeline inputs), never the true motion.

use super::distance_field::DistanceField;
use crate::types::{M3, V3};
use nalgebra::Unit;

/// One registration: `y = scale · R(up, yaw) · (p − centre) + shift`.
#[derive(Clone, Debug)]
pub struct YawFit {
    pub centre: V3,
    pub yaw: f64,
    pub scale: f64,
    pub shift: V3,
    /// Robust mean squared distance (truncated at `cutoff`²), in target units².
    pub residual: f64,
    /// Fraction of points within `cutoff` of the target's surface.
    pub inliers: f64,
}

fn rot(up: &V3, yaw: f64) -> M3 {
    *nalgebra::Rotation3::from_axis_angle(&Unit::new_normalize(*up), yaw).matrix()
}

fn grad(df: &DistanceField, p: &V3) -> V3 {
    let e = 0.5 * df.h;
    let mut g = V3::zeros();
    for a in 0..3 {
        let mut d = V3::zeros();
        d[a] = e;
        g[a] = (df.eval(&(p + d)) - df.eval(&(p - d))) / (2.0 * e);
    }
    g
}

fn percentile_span(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len() - 1;
    let lo = v[((q * n as f64).round() as usize).min(n)];
    let hi = v[(((1.0 - q) * n as f64).round() as usize).min(n)];
    hi - lo
}

/// Fit `points` (source frame, already rotated so its up is `up`) onto the surface of `df` (target frame,
/// up = `up`), from `starts` yaw starts. `target` = the target's vertices (for the initial scale and centre).
/// `cutoff` = robust distance scale. Best fit first.
pub fn register_yaw(
    points: &[V3],
    target: &[V3],
    up: &V3,
    df: &DistanceField,
    starts: usize,
    cutoff: f64,
) -> Vec<YawFit> {
    if points.len() < 10 || target.is_empty() {
        return Vec::new();
    }
    let stride = points.len().div_ceil(1500).max(1);
    let pts: Vec<V3> = points.iter().step_by(stride).copied().collect();
    let centre = pts.iter().sum::<V3>() / pts.len() as f64;
    let q: Vec<V3> = pts.iter().map(|p| p - centre).collect();
    // Initial scale: the extent along up (a view sees nearly the whole height); bounded to ±40 % after.
    let mut hs: Vec<f64> = q.iter().map(|p| p.dot(up)).collect();
    let hsrc = percentile_span(&mut hs, 0.005);
    let mut ht: Vec<f64> = target.iter().map(|p| p.dot(up)).collect();
    let htgt = percentile_span(&mut ht, 0.0);
    if hsrc <= 0.0 || htgt <= 0.0 {
        return Vec::new();
    }
    let s0 = htgt / hsrc;
    let (tlo, thi) = crate::geom::bbox(target).unwrap_or((V3::zeros(), V3::zeros()));
    let tmid = (tlo + thi) * 0.5;
    let c2 = cutoff * cutoff;
    let mut fits: Vec<YawFit> = (0..starts.max(1))
        .map(|k| {
            let mut yaw = k as f64 * std::f64::consts::TAU / starts.max(1) as f64;
            let mut s = s0;
            // Initial shift: the rotated cloud's bbox centre on the target's (along up: bottoms level).
            let r = rot(up, yaw);
            let y: Vec<V3> = q.iter().map(|p| r * p * s).collect();
            let (ylo, yhi) = crate::geom::bbox(&y).unwrap_or((V3::zeros(), V3::zeros()));
            let mut t = tmid - (ylo + yhi) * 0.5;
            for it in 0..60 {
                // Annealed robust scale: wide at first (the partial surface's bbox centre is off the
                // target's by up to half its depth), down to `cutoff`.
                let c = (8.0 * cutoff * 0.85f64.powi(it)).max(cutoff);
                let c2 = c * c;
                let r = rot(up, yaw);
                let mut jtj = nalgebra::Matrix5::<f64>::zeros();
                let mut jtr = nalgebra::Vector5::<f64>::zeros();
                for p in &q {
                    let rp = r * p;
                    let y = rp * s + t;
                    let d = df.eval(&y);
                    let w = 1.0 / (1.0 + d * d / c2).powi(2);
                    let g = grad(df, &y);
                    let j = nalgebra::Vector5::new(
                        g.dot(&up.cross(&(rp * s))),
                        g.dot(&rp),
                        g.x,
                        g.y,
                        g.z,
                    );
                    jtj += j * j.transpose() * w;
                    jtr += j * (w * d);
                }
                let lambda = 1e-4 * jtj.trace().max(1e-12) / 5.0;
                for i in 0..5 {
                    jtj[(i, i)] += lambda;
                }
                let Some(delta) = jtj.lu().solve(&(-jtr)) else {
                    break;
                };
                let step = delta[0].clamp(-0.3, 0.3);
                yaw += step;
                s = (s + delta[1]).clamp(0.6 * s0, 1.4 * s0);
                t += V3::new(delta[2], delta[3], delta[4]);
                if c <= cutoff && step.abs() < 1e-5 && delta.fixed_rows::<3>(2).norm() < 1e-3 * df.h
                {
                    break;
                }
            }
            let r = rot(up, yaw);
            let (mut res, mut inl) = (0.0, 0.0);
            for p in &q {
                let d = df.eval(&(r * p * s + t));
                res += (d * d).min(c2);
                if d * d < c2 {
                    inl += 1.0;
                }
            }
            YawFit {
                yaw: yaw.rem_euclid(std::f64::consts::TAU),
                scale: s,
                centre,
                shift: t,
                residual: res / q.len() as f64,
                inliers: inl / q.len() as f64,
            }
        })
        .collect();
    fits.sort_by(|a, b| a.residual.total_cmp(&b.residual));
    fits
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::embed::test_meshes::quadruped;

    /// The visible half (z > 0) of the toy quadruped, turned by 100° about up, shifted and scaled, registers back
    /// to a heading of −100° (mod 360°) within 10°. (On this box-like toy the fit stops about 6.5° off: flat faces
    /// let the half slide; on the quality suite's captures every fit is within 0.5°.)
    #[test]
    fn partial_quadruped_registers_to_its_yaw() {
        let mesh = quadruped(true);
        let (welded, _) = crate::geom::weld(&mesh, 1e-7);
        let (lo, hi) = crate::geom::bbox(&welded.positions).unwrap();
        let s = 0.9 / (hi - lo).max();
        let npos: Vec<V3> = welded.positions.iter().map(|v| (v - lo) * s).collect();
        let df = DistanceField::build(&npos, &welded.triangles, 128).unwrap();
        let up = V3::y();
        let turn = rot(&up, 100f64.to_radians());
        let src: Vec<V3> = welded
            .positions
            .iter()
            .filter(|p| p.z > 0.0)
            .map(|p| turn * p * 2.5 + V3::new(3.0, -1.0, 7.0))
            .collect();
        let fits = register_yaw(&src, &npos, &up, &df, 12, 0.03);
        let best = &fits[0];
        let want = (-100f64).to_radians().rem_euclid(std::f64::consts::TAU);
        let err = (best.yaw - want + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        assert!(err.abs() < 10f64.to_radians(), "{fits:?}");
        assert!(best.inliers > 0.9, "{best:?}");
    }
}

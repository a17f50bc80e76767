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
    /// Robust mean squared distance (truncated at `cutoff`², area-weighted) of the target surface the capture's
    /// camera would see under this fit to the nearest fitted captured point ([`rank_by_coverage`]); `None`
    /// until ranked.
    pub coverage: Option<f64>,
}

impl YawFit {
    /// The ranking score: the residual, plus the coverage cost once ranked (a symmetric chamfer).
    pub fn score(&self) -> f64 {
        self.residual + self.coverage.unwrap_or(0.0)
    }
    fn describe(&self) -> String {
        format!(
            "yaw {:.1}°, scale {:.4}, residual {:.5}, coverage {:.5}, inliers {:.3}",
            self.yaw.to_degrees(),
            self.scale,
            self.residual.sqrt(),
            self.coverage.unwrap_or(f64::NAN).sqrt(),
            self.inliers
        )
    }
    /// `x` (source frame, up-aligned) under this fit.
    pub fn apply(&self, up: &V3, x: &V3) -> V3 {
        rot(up, self.yaw) * (x - self.centre) * self.scale + self.shift
    }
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
/// `cutoff` = robust distance scale. `eye` = the capture's camera centre (same frame as `points`): each yaw
/// then also starts with the captured surface on the side of the target that faces the camera (a head-on capture
/// of a face starts at the front, not inside the body at the target's centre). Best fit first.
pub fn register_yaw(
    points: &[V3],
    target: &[V3],
    up: &V3,
    df: &DistanceField,
    starts: usize,
    cutoff: f64,
    eye: Option<&V3>,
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
    // With a camera, every yaw starts twice: centred, and on the camera's side.
    let kinds = if eye.is_some() { 2 } else { 1 };
    let mut fits: Vec<YawFit> = (0..starts.max(1) * kinds)
        .map(|ks| {
            let (k, camera_side) = (ks / kinds, ks % kinds == 1);
            let mut yaw = k as f64 * std::f64::consts::TAU / starts.max(1) as f64;
            let mut s = s0;
            // Initial shift: the rotated cloud's bbox centre on the target's (along up: bottoms level).
            let r = rot(up, yaw);
            let y: Vec<V3> = q.iter().map(|p| r * p * s).collect();
            let (ylo, yhi) = crate::geom::bbox(&y).unwrap_or((V3::zeros(), V3::zeros()));
            let mut t = tmid - (ylo + yhi) * 0.5;
            if let Some(e) = eye.filter(|_| camera_side) {
                // Front on front: slide along the horizontal direction to the camera until the captured
                // surface's nearest point to the camera is level with the target's.
                let d = r * (e - centre);
                let d = d - up * up.dot(&d);
                if d.norm() > 1e-12 {
                    let d = d.normalize();
                    let tfront = target
                        .iter()
                        .map(|p| (p - tmid).dot(&d))
                        .fold(f64::MIN, f64::max);
                    let yfront = y
                        .iter()
                        .map(|p| (p + t - tmid).dot(&d))
                        .fold(f64::MIN, f64::max);
                    t += d * (tfront - yfront);
                }
            }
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
                coverage: None,
            }
        })
        .collect();
    fits.sort_by(|a, b| a.residual.total_cmp(&b.residual));
    fits
}

/// Embed's registration (step 3): the rest vertices (the captured surface), turned by `base` (source up → target
/// up), fitted onto the normalised target `npos` (distance field `df`) from 12 yaw starts, with `eye` (the
/// capture's camera centre, source frame; ignored unless finite) for the camera-side starts. The best fit by
/// residual, logged. Ranked by the residual alone: [`rank_by_coverage`] fixes one more view of the registration
/// sweep but turns the main job's Fox in the Horse by 177° (docs/quality.md, "Embed v15").
pub fn orient_capture(
    rest: &[V3],
    base: &M3,
    eye: Option<&V3>,
    npos: &[V3],
    up: &V3,
    df: &DistanceField,
) -> Option<YawFit> {
    if rest.is_empty() {
        return None;
    }
    let pts: Vec<V3> = rest.iter().map(|v| base * v).collect();
    let eye = eye
        .filter(|e| e.iter().all(|c| c.is_finite()))
        .map(|e| base * e);
    let fits = register_yaw(&pts, npos, up, df, 12, 0.03, eye.as_ref());
    for f in &fits {
        log::trace!("embed: fit {}", f.describe());
    }
    let best = fits.into_iter().next()?;
    log::debug!("embed: registered {}", best.describe());
    Some(best)
}

/// Whether the straight path from the surface point `x` to `eye` stays outside the target (positive depth =
/// inside): sphere tracing from half a cell off the surface, by steps of at least half a cell, until the path
/// leaves the grid or reaches `eye`.
fn sees(df: &DistanceField, x: &V3, eye: &V3) -> bool {
    let d = eye - x;
    let len = d.norm();
    if len <= df.h {
        return true;
    }
    let dir = d / len;
    let hi = df.origin + V3::new(df.dims[0] as f64, df.dims[1] as f64, df.dims[2] as f64) * df.h;
    let mut s = 0.5 * df.h;
    while s < len {
        let p = x + dir * s;
        if (0..3).any(|a| p[a] < df.origin[a] - df.h || p[a] > hi[a] + df.h) {
            return true;
        }
        let v = df.eval(&p);
        if v > 0.25 * df.h {
            return false;
        }
        s += v.abs().max(0.5 * df.h);
    }
    true
}

/// Area-weighted surface samples of the target (triangle centroids, at most `max` triangles by stride).
pub fn surface_samples(positions: &[V3], triangles: &[[u32; 3]], max: usize) -> Vec<(V3, f64)> {
    let stride = triangles.len().div_ceil(max.max(1)).max(1);
    triangles
        .iter()
        .step_by(stride)
        .filter_map(|t| {
            let [a, b, c] = t.map(|i| positions.get(i as usize).copied());
            let (a, b, c) = (a?, b?, c?);
            let area = 0.5 * (b - a).cross(&(c - a)).norm();
            (area > 0.0 && area.is_finite()).then(|| ((a + b + c) / 3.0, area))
        })
        .collect()
}

/// Rank registrations by a symmetric chamfer (a diagnostic: `Embed` ranks by the residual alone, because on the
/// main job's cross-species fit, the Fox in the Horse, every fit's coverage is near the cutoff and this ranking
/// chose a fit turned by 177°; docs/quality.md "Embed v15"). A fit of a partial surface scores its residual (the
/// captured points onto the target) plus the coverage cost, the truncated mean squared distance from the target
/// surface that the capture's camera would see under the fit (`eye`, source frame, up-aligned, moved by the fit)
/// to the nearest fitted captured point. The one-sided residual cannot tell a head-on capture of a face from the
/// same patch laid on the rump: both lie on the surface. Under the wrong fit the camera looks at a surface
/// (the tail, a side) that nothing captured explains. `samples` = [`surface_samples`] of the target. Best first.
pub fn rank_by_coverage(
    fits: &mut [YawFit],
    points: &[V3],
    eye: &V3,
    up: &V3,
    df: &DistanceField,
    samples: &[(V3, f64)],
    cutoff: f64,
) {
    let stride = points.len().div_ceil(3000).max(1);
    let pts: Vec<V3> = points.iter().step_by(stride).copied().collect();
    let c2 = cutoff * cutoff;
    for f in fits.iter_mut() {
        let y: Vec<[f64; 3]> = pts
            .iter()
            .map(|p| {
                let q = f.apply(up, p);
                [q.x, q.y, q.z]
            })
            .collect();
        let Ok(tree) = kiddo::ImmutableKdTree::<f64, 3>::new_from_slice(&y) else {
            continue;
        };
        let cam = f.apply(up, eye);
        let (mut cost, mut area) = (0.0, 0.0);
        for (x, a) in samples {
            if !sees(df, x, &cam) {
                continue;
            }
            let r = tree
                .query(&[x.x, x.y, x.z])
                .nearest_one::<kiddo::SquaredEuclidean<f64>>()
                .execute();
            cost += a * r.distance.min(c2);
            area += a;
        }
        f.coverage = Some(if area > 0.0 { cost / area } else { c2 });
    }
    fits.sort_by(|a, b| a.score().total_cmp(&b.score()));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::embed::test_meshes::quadruped;
    use crate::types::Mesh;

    /// The toy quadruped as Embed sees a target: welded, normalised (largest side 0.9), with its distance field.
    struct Toy {
        welded: Mesh,
        lo: V3,
        s: f64,
        npos: Vec<V3>,
        df: DistanceField,
    }

    fn toy() -> Toy {
        let (welded, _) = crate::geom::weld(&quadruped(true), 1e-7);
        let (lo, hi) = crate::geom::bbox(&welded.positions).unwrap();
        let s = 0.9 / (hi - lo).max();
        let npos: Vec<V3> = welded.positions.iter().map(|v| (v - lo) * s).collect();
        let df = DistanceField::build(&npos, &welded.triangles, 128).unwrap();
        Toy {
            welded,
            lo,
            s,
            npos,
            df,
        }
    }

    /// |yaw − want| wrapped to [0, π].
    fn yaw_error(yaw: f64, want: f64) -> f64 {
        ((yaw - want + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI)
            .abs()
    }

    /// The visible half (z > 0) of the toy quadruped, turned by 100° about up, shifted and scaled, registers back
    /// to a heading of −100° (mod 360°) within 10°. (On this box-like toy the fit stops about 6.5° off: flat faces
    /// let the half slide; on the quality suite's captures every fit is within 0.5°.)
    #[test]
    fn partial_quadruped_registers_to_its_yaw() {
        let Toy {
            welded, npos, df, ..
        } = toy();
        let up = V3::y();
        let turn = rot(&up, 100f64.to_radians());
        let src: Vec<V3> = welded
            .positions
            .iter()
            .filter(|p| p.z > 0.0)
            .map(|p| turn * p * 2.5 + V3::new(3.0, -1.0, 7.0))
            .collect();
        let fits = register_yaw(&src, &npos, &up, &df, 12, 0.03, None);
        let best = &fits[0];
        assert!(
            yaw_error(best.yaw, (-100f64).to_radians()) < 10f64.to_radians(),
            "{fits:?}"
        );
        assert!(best.inliers > 0.9, "{best:?}");
    }

    /// The coverage ranking keeps the right fit first and scores it far below the fit turned by 180° (the
    /// captured front half laid on the back half): under the turned fit the camera sees the back, which nothing
    /// captured explains.
    #[test]
    fn coverage_prefers_the_side_the_camera_saw() {
        let Toy {
            welded, npos, df, ..
        } = toy();
        let up = V3::y();
        let turn = rot(&up, 100f64.to_radians());
        let to_src = |p: &V3| turn * p * 2.5 + V3::new(3.0, -1.0, 7.0);
        let src: Vec<V3> = welded
            .positions
            .iter()
            .filter(|p| p.z > 0.0)
            .map(to_src)
            .collect();
        let eye = to_src(&V3::new(0.1, 0.5, 3.0));
        let mut fits = register_yaw(&src, &npos, &up, &df, 12, 0.03, Some(&eye));
        let samples = surface_samples(&npos, &welded.triangles, 3000);
        rank_by_coverage(&mut fits, &src, &eye, &up, &df, &samples, 0.03);
        assert!(
            yaw_error(fits[0].yaw, (-100f64).to_radians()) < 10f64.to_radians(),
            "{fits:?}"
        );
        let mut flipped = fits[0].clone();
        flipped.yaw += std::f64::consts::PI;
        flipped.coverage = None;
        let mut one = [flipped];
        rank_by_coverage(&mut one, &src, &eye, &up, &df, &samples, 0.03);
        let (right, wrong) = (fits[0].coverage.unwrap(), one[0].coverage.unwrap());
        assert!(right < 0.2 * 0.03 * 0.03, "right fit's coverage {right}");
        assert!(wrong > 4.0 * right, "right {right}, turned {wrong}");
    }

    /// A head-on capture (what a camera in front of the toy quadruped's head sees of it) registers to its
    /// heading with the camera-side starts, ranked by the residual as Embed ranks them. This toy does not need
    /// those starts: it registers as well without the camera (six camera positions tried), so the guard of the
    /// camera-side starts is the registration sweep (`tests/tests/register_diag.rs`), not this test.
    #[test]
    fn head_on_capture_registers_with_the_camera() {
        let Toy {
            lo, s, npos, df, ..
        } = toy();
        let up = V3::y();
        // The camera in front of the head (+x), a little above it and to the side.
        let eye_n = (V3::new(2.5, 0.9, 0.4) - lo) * s;
        let seen: Vec<V3> = npos
            .iter()
            .filter(|x| sees(&df, x, &eye_n))
            .copied()
            .collect();
        assert!(
            seen.len() > 50 && seen.len() < npos.len() / 2,
            "{} of {}",
            seen.len(),
            npos.len()
        );
        let turn = rot(&up, 40f64.to_radians());
        let to_src = |p: &V3| turn * p * 1.7 + V3::new(-2.0, 0.5, 1.0);
        let src: Vec<V3> = seen.iter().map(to_src).collect();
        let eye = to_src(&eye_n);
        // Ranked by the residual alone, as Embed ranks them (`rank_by_coverage` is not used there).
        let fits = register_yaw(&src, &npos, &up, &df, 12, 0.03, Some(&eye));
        assert!(
            yaw_error(fits[0].yaw, (-40f64).to_radians()) < 5f64.to_radians(),
            "{fits:?}"
        );
        // The box-like toy lets the fit slide on its flat faces (scale 0.89 of the truth here); on the suite's
        // renders the fits are within 0.1° and 2 % (tests/tests/register_diag.rs).
        assert!((fits[0].scale * 1.7 - 1.0).abs() < 0.15, "{:?}", fits[0]);
        assert!(fits[0].inliers > 0.9, "{:?}", fits[0]);
    }
}

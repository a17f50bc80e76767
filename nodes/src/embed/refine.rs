//! Continuous refinement of the embedding (Baran & Popović 2007 §3.3; Pinocchio `refinement.cpp`): minimise
//! 15000·surface + 0.25·length + 2·angle per bone (no symmetry term: custom skeleton) by gradient descent with
//! Pinocchio's doubling line search; 10 outer iterations, each two global steps then one step per bone on its
//! two end joints. Gradients by central finite differences.
//!
//! Two bounds keep the refinement near what the search chose (Embed v16, docs/quality.md "Embed v16"):
//! - `radius` (`refine_radius`, 0.1 of the medial extent): every trial point of the line search is projected onto
//!   the ball of that radius around the joint's discrete placement. Pinocchio's surface term (× 15000) dominates
//!   the others, and where the source bones at a joint run outside the target it drags the joint as far as it
//!   takes: the Fox seen from behind had its root pulled 0.2 of the extent (0.9) off its placement, and every
//!   chained rotation went with it (RE× 1.60 with oracle tracking; 0.83 without refinement);
//! - `w_prior` (`refine_prior`, the search's `offset_prior`): each bone also pays the search's bone-offset prior
//!   ([`super::astar::W_POS`]), w_prior · (|placed bone − given bone| / extent)², so that the refinement minimises
//!   what the search ranked by.

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use super::distance_field::DistanceField;
use super::error::EmbedError;
use crate::types::V3;

pub struct Refiner<'a> {
    pub df: &'a DistanceField,
    pub medial: ImmutableKdTree<f64, 3>,
    pub medial_pts: Vec<V3>,
    /// Bones (child, parent) over full joints.
    pub bones: Vec<(usize, usize)>,
    /// Skeleton (given) positions.
    pub given: &'a [V3],
    /// Weight of the bone-offset prior (0 = Pinocchio's energy alone).
    pub w_prior: f64,
    /// Unit of the prior: the medial structure's largest side.
    pub extent: f64,
    /// How far a joint may move from where the refinement started (∞ = anywhere, as Pinocchio).
    pub radius: f64,
}

impl<'a> Refiner<'a> {
    pub fn new(
        df: &'a DistanceField,
        medial_pts: Vec<V3>,
        bones: Vec<(usize, usize)>,
        given: &'a [V3],
    ) -> Result<Self, EmbedError> {
        let pts: Vec<[f64; 3]> = medial_pts.iter().map(|p| [p.x, p.y, p.z]).collect();
        if pts.is_empty() {
            return Err(EmbedError::NoMedialSamples);
        }
        let medial = ImmutableKdTree::new_from_slice(&pts)
            .map_err(|e| EmbedError::KdTree(format!("{e:?}")))?;
        Ok(Refiner {
            df,
            medial,
            medial_pts,
            bones,
            given,
            w_prior: 0.0,
            extent: 1.0,
            radius: f64::INFINITY,
        })
    }

    fn bone_energy(&self, x: &[V3], b: usize) -> f64 {
        let t = self.bone_terms(x, b);
        t[0] + t[1] + t[2] + t[3]
    }

    /// (surface, length, angle, prior) terms of bone `b`, weighted.
    fn bone_terms(&self, x: &[V3], b: usize) -> [f64; 4] {
        let (i, p) = self.bones[b];
        let mut surf = 0.0;
        const SAMPLES: usize = 10;
        for k in 0..SAMPLES {
            let f = k as f64 / SAMPLES as f64;
            let cur = x[i] * (1.0 - f) + x[p] * f;
            let near = self
                .medial
                .query(&[cur.x, cur.y, cur.z])
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute();
            let med = (self.medial_pts[near.item as usize] - cur).norm();
            let surf_dist = self.df.eval(&cur);
            let pen = med.min(0.001 + (0.05 - surf_dist).max(0.0)).powi(2);
            if pen > 0.003 * 0.003 {
                surf += pen / SAMPLES as f64;
            }
        }
        let sdir = self.given[i] - self.given[p];
        let opt = sdir.norm_squared();
        let d = x[i] - x[p];
        let dist_sq = (d.dot(&sdir)).max(-10.0).powi(2) / opt.max(1e-300);
        let len = ((0.0001 + opt) / (0.0001 + dist_sq)).max(0.5);
        let mut angle = 0.0;
        if dist_sq > 1e-16 && opt > 0.0 && d.norm_squared() > 0.0 {
            let dot = d.normalize().dot(&sdir.normalize()).clamp(-1.0, 1.0);
            let mut a = 0.0;
            if dot < 1.0 - 1e-8 {
                a = 0.5 * dot.acos();
            }
            angle = (0.3 + a).powi(3);
            if dot < 0.0 {
                angle *= 10.0;
            }
        }
        let prior = if self.w_prior > 0.0 {
            self.w_prior * ((d - sdir).norm() / self.extent).powi(2)
        } else {
            0.0
        };
        [15000.0 * surf, 0.25 * len, 2.0 * angle, prior]
    }

    pub fn energy(&self, x: &[V3]) -> f64 {
        (0..self.bones.len()).map(|b| self.bone_energy(x, b)).sum()
    }

    fn energy_of(&self, x: &[V3], bones: &[usize]) -> f64 {
        bones.iter().map(|&b| self.bone_energy(x, b)).sum()
    }

    /// Gradient w.r.t. the joints in `vars` of the energy (only the bones incident to each variable).
    fn gradient(&self, x: &mut [V3], vars: &[usize], incident: &[Vec<usize>]) -> Vec<V3> {
        let eps = 1e-5;
        let mut g = vec![V3::zeros(); x.len()];
        for &v in vars {
            let bones = &incident[v];
            for a in 0..3 {
                let orig = x[v][a];
                x[v][a] = orig + eps;
                let ep = self.energy_of(x, bones);
                x[v][a] = orig - eps;
                let em = self.energy_of(x, bones);
                x[v][a] = orig;
                g[v][a] = (ep - em) / (2.0 * eps);
            }
        }
        g
    }

    /// Pinocchio's `optimizeEmbedding1D`: step along −gradient, doubling while the energy drops. With a finite
    /// `radius`, every trial point is first projected onto the balls of that radius around `home`.
    fn line_search(&self, x: &mut [V3], dir: &[V3], bones: &[usize], home: &[V3]) {
        let mut step = 0.001 + dir.iter().map(|d| d.norm_squared()).sum::<f64>();
        step = 0.0005 / step.sqrt();
        let start = x.to_vec();
        let mut best = self.energy_of(x, bones);
        let mut travelled = 0.0;
        let mut trial = start.clone();
        for _ in 1..60 {
            step *= 2.0;
            travelled += step;
            for ((t, s), (d, h)) in trial.iter_mut().zip(&start).zip(dir.iter().zip(home)) {
                *t = s + d * travelled;
                if self.radius.is_finite() {
                    let off = *t - h;
                    let n = off.norm();
                    if n > self.radius {
                        *t = h + off * (self.radius / n);
                    }
                }
            }
            let e = self.energy_of(&trial, bones);
            if e < best {
                best = e;
                x.copy_from_slice(&trial);
            } else {
                break;
            }
        }
    }

    /// Run the refinement in place on the positions of `joints` (full-joint indices in `x`).
    pub fn refine(&self, x: &mut [V3], joints: &[usize], iterations: usize) {
        if self.bones.is_empty() {
            return;
        }
        let all: Vec<usize> = (0..self.bones.len()).collect();
        let home = x.to_vec();
        let mut incident: Vec<Vec<usize>> = vec![Vec::new(); x.len()];
        for (b, &(i, p)) in self.bones.iter().enumerate() {
            incident[i].push(b);
            incident[p].push(b);
        }
        for _ in 0..iterations {
            for _ in 0..2 {
                let g = self.gradient(x, joints, &incident);
                let dir: Vec<V3> = g.iter().map(|v| -v).collect();
                self.line_search(x, &dir, &all, &home);
            }
            for b in 0..self.bones.len() {
                let (i, p) = self.bones[b];
                let mut local: Vec<usize> = incident[i].clone();
                for &q in &incident[p] {
                    if !local.contains(&q) {
                        local.push(q);
                    }
                }
                let g = self.gradient(x, &[i, p], &incident);
                let dir: Vec<V3> = g.iter().map(|v| -v).collect();
                self.line_search(x, &dir, &local, &home);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::embed::distance_field::tests::box_mesh;
    use crate::embed::spheres::medial_samples;

    /// A bar 0.9 long along x, 0.2 × 0.2 across; a two-bone chain whose middle joint starts near the bar's
    /// wall, off the medial axis, so the surface term pulls it inward.
    type Setup = (DistanceField, Vec<V3>, Vec<(usize, usize)>, Vec<V3>);

    fn setup() -> Setup {
        let (p, t) = box_mesh(V3::new(0.0, 0.0, 0.0), V3::new(0.9, 0.2, 0.2));
        let df = DistanceField::build(&p, &t, 64).unwrap();
        let medial: Vec<V3> = medial_samples(&df, 0.75 * df.h)
            .iter()
            .map(|s| s.center)
            .collect();
        let given = vec![
            V3::new(0.1, 0.1, 0.1),
            V3::new(0.45, 0.185, 0.1),
            V3::new(0.8, 0.1, 0.1),
        ];
        (df, medial, vec![(1, 0), (2, 1)], given)
    }

    #[test]
    fn refinement_lowers_the_energy_and_pulls_a_joint_off_the_wall() {
        let (df, medial, bones, given) = setup();
        let r = Refiner::new(&df, medial, bones, &given).unwrap();
        let mut x = given.clone();
        let e0 = r.energy(&x);
        r.refine(&mut x, &[0, 1, 2], 10);
        assert!(r.energy(&x) < e0, "{} !< {e0}", r.energy(&x));
        assert!(
            x[1].y < 0.17,
            "the middle joint stays at the wall: {:?}",
            x[1]
        );
    }

    #[test]
    fn refinement_radius_bounds_every_move() {
        let (df, medial, bones, given) = setup();
        let mut r = Refiner::new(&df, medial, bones, &given).unwrap();
        let mut free = given.clone();
        r.refine(&mut free, &[0, 1, 2], 10);
        let far = (free[1] - given[1]).norm();
        r.radius = 0.3 * far;
        let mut x = given.clone();
        r.refine(&mut x, &[0, 1, 2], 10);
        for (a, b) in x.iter().zip(&given) {
            assert!(
                (a - b).norm() <= r.radius + 1e-12,
                "{a:?} moved {} > {}",
                (a - b).norm(),
                r.radius
            );
        }
        assert!(
            (x[1] - given[1]).norm() > 0.5 * r.radius,
            "the bounded joint still moves toward the axis"
        );
    }

    #[test]
    fn offset_prior_costs_a_bent_bone_and_nothing_for_the_given_one() {
        let (df, medial, bones, given) = setup();
        let mut r = Refiner::new(&df, medial, bones, &given).unwrap();
        r.w_prior = 8.0;
        r.extent = 0.9;
        assert_eq!(r.bone_terms(&given, 0)[3], 0.0);
        let mut x = given.clone();
        x[1].y -= 0.09;
        let want = 8.0 * (0.09f64 / 0.9).powi(2);
        assert!((r.bone_terms(&x, 0)[3] - want).abs() < 1e-12);
    }
}

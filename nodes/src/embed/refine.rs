//! Continuous refinement of the embedding (Baran & Popović 2007 §3.3; Pinocchio `refinement.cpp`): minimise
//! 15000·surface + 0.25·length + 2·angle per bone (no symmetry term: custom skeleton) by gradient descent with
//! Pinocchio's doubling line search; 10 outer iterations, each two global steps then one step per bone on its
//! two end joints. Gradients by central finite differences.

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
        })
    }

    fn bone_energy(&self, x: &[V3], b: usize) -> f64 {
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
        15000.0 * surf + 0.25 * len + 2.0 * angle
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

    /// Pinocchio's `optimizeEmbedding1D`: step along −gradient, doubling while the energy drops.
    fn line_search(&self, x: &mut [V3], dir: &[V3], bones: &[usize]) {
        let mut step = 0.001 + dir.iter().map(|d| d.norm_squared()).sum::<f64>();
        step = 0.0005 / step.sqrt();
        let mut prev = f64::NAN;
        let mut count = 0;
        loop {
            count += 1;
            let cur = self.energy_of(x, bones);
            if (prev.is_nan() || cur < prev) && count < 60 {
                step *= 2.0;
                for (p, d) in x.iter_mut().zip(dir) {
                    *p += d * step;
                }
                prev = cur;
            } else {
                if count > 1 && cur >= prev {
                    for (p, d) in x.iter_mut().zip(dir) {
                        *p -= d * step;
                    }
                }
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
        let mut incident: Vec<Vec<usize>> = vec![Vec::new(); x.len()];
        for (b, &(i, p)) in self.bones.iter().enumerate() {
            incident[i].push(b);
            incident[p].push(b);
        }
        for _ in 0..iterations {
            for _ in 0..2 {
                let g = self.gradient(x, joints, &incident);
                let dir: Vec<V3> = g.iter().map(|v| -v).collect();
                self.line_search(x, &dir, &all);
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
                self.line_search(x, &dir, &local);
            }
        }
    }
}

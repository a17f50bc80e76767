//! Registering one frame: Levenberg–Marquardt with correspondences refreshed every iteration (coarse to fine), the
//! rescue of `rescue_trigger` scored by a truncated symmetric chamfer distance, and diagnostics.

use kiddo::SquaredEuclidean;
use rayon::prelude::*;
use t4d_runtime::prelude::*;

use super::correspond::{Corr, Corrs};
use super::{extrapolate, NicpParams, NodeTransforms, Problem, Target};
use crate::types::{FrameStats, V3};

impl<'a> Problem<'a> {
    /// Register one frame starting from `init` (the previous frame's result).
    pub fn register_frame(
        &self,
        target: &Target,
        init: &NodeTransforms,
        p: &NicpParams,
    ) -> (NodeTransforms, FrameStats) {
        let mut x = init.clone();
        if p.rigid_iterations > 0 {
            self.rigid_align(target, &mut x, p);
        }
        let mut lambda = p.lm_lambda;
        let mut iterations = 0;
        let mut converged = false;
        let mut last_corr = None;
        let mut factor = None;
        let tol_t = 1e-4 * self.graph.sigma;
        for it in 0..p.iterations {
            // Coarse to fine: the correspondence gate starts at 3 × max_distance and shrinks to it by the third
            // iteration, so that parts that moved farther than the gate are still caught.
            let gate = NicpParams {
                max_distance: p.max_distance * (3.0 - it as f64).max(1.0),
                ..p.clone()
            };
            let corr = self.correspondences_from(target, &x, Some(init), &gate);
            if corr.fwd.iter().all(Option::is_none) && corr.back.is_empty() && corr.free.is_empty()
            {
                last_corr = Some(corr.fwd);
                break;
            }
            iterations += 1;
            let accepted =
                self.lm_step(&x, &corr, p, &mut lambda, &mut factor)
                    .map(|(xn, delta, e0, e1)| {
                        let (mut rot, mut tra) = (0.0f64, 0.0f64);
                        for (i, v) in delta.iter().enumerate() {
                            if i % 6 < 3 {
                                rot = rot.max(v.abs());
                            } else {
                                tra = tra.max(v.abs());
                            }
                        }
                        let small = (rot < 1e-4 && tra < tol_t) || e0 - e1 < p.tolerance * e0;
                        (xn, small)
                    });
            last_corr = Some(corr.fwd);
            match accepted {
                None => {
                    converged = true;
                    break;
                }
                Some((xn, small)) => {
                    x = xn;
                    if small {
                        converged = true;
                        break;
                    }
                }
            }
        }
        // Stats over the last correspondence set, evaluated at the final transforms (saves a kd-tree pass).
        let corr = match last_corr {
            Some(c) => c,
            None => self.correspond(target, &x, p),
        };
        let stats = self.stats_for(&x, &corr, p, iterations, converged);
        (x, stats)
    }

    /// Truncated symmetric chamfer distance between the deformed samples and the frame's points (a strided subset
    /// of `backward_samples`), each distance capped at `tau`: the mean of min(d, τ)² over the samples plus the
    /// same over the frame points; and the fraction of the frame points farther than τ from every sample
    /// (unexplained). Gate-free, so poses reached from different starts compare fairly.
    pub fn chamfer_score(
        &self,
        target: &Target,
        x: &NodeTransforms,
        tau: f64,
        backward_samples: usize,
    ) -> (f64, f64) {
        let def: Vec<V3> = self.deformed_samples(x).into_iter().map(|d| d.0).collect();
        if def.is_empty() || target.points.is_empty() {
            return (0.0, 0.0);
        }
        let cap = |d: f64| d.min(tau).powi(2);
        let fwd: f64 = def
            .par_iter()
            .with_min_len(256)
            .map(|v| cap(target.nearest(v).1))
            .sum::<f64>()
            / def.len() as f64;
        let Ok(tree) = crate::skeleton::kd_tree(&def) else {
            return (fwd, 0.0);
        };
        let stride = (target.points.len() / backward_samples.max(1)).max(1);
        let back: Vec<f64> = (0..target.points.len())
            .into_par_iter()
            .step_by(stride)
            .map(|j| {
                let q = target.points[j];
                tree.query(&[q.x, q.y, q.z])
                    .nearest_one::<SquaredEuclidean<f64>>()
                    .execute()
                    .distance
                    .max(0.0)
                    .sqrt()
            })
            .collect();
        let n = back.len().max(1) as f64;
        let unexplained = back.iter().filter(|&&d| d > tau).count() as f64 / n;
        (
            fwd + back.iter().map(|&d| cap(d)).sum::<f64>() / n,
            unexplained,
        )
    }

    /// Register one frame from the previous one (`prev`; `prev2` the one before, for the prediction), with the
    /// rescue of `rescue_trigger`: when the registered pose leaves too much of the frame unexplained, the
    /// constant-velocity prediction and a pass with a far-reaching backward term are registered too, and the
    /// pose with the lowest [`Problem::chamfer_score`] is kept.
    pub fn register_frame_rescued(
        &self,
        target: &Target,
        prev: &NodeTransforms,
        prev2: Option<&NodeTransforms>,
        p: &NicpParams,
    ) -> Result<(NodeTransforms, FrameStats), NodeError> {
        let first = self.register_frame(target, prev, p);
        if p.rescue_trigger <= 0.0 {
            return Ok(first);
        }
        let score =
            |x: &NodeTransforms| self.chamfer_score(target, x, p.max_distance, p.backward_samples);
        let (s0, unexplained) = score(&first.0);
        if unexplained <= p.rescue_trigger {
            return Ok(first);
        }
        let mut best = (s0, first);
        let mut tries = Vec::new();
        if p.rescue_gate > 0.0 {
            let far = NicpParams {
                backward_gate: p.rescue_gate,
                ..p.clone()
            };
            tries.push(self.register_frame(target, &best.1 .0, &far));
        }
        if let Some(p2) = prev2 {
            tries.push(self.register_frame(target, &extrapolate(p2, prev)?, p));
        }
        for t in tries {
            let s = score(&t.0).0;
            if s < best.0 {
                best = (s, t);
            }
        }
        Ok(best.1)
    }

    /// Eq. 4 at `x` with correspondences found at `x` (diagnostics: compare the energy of two poses).
    pub fn icp_energy(&self, target: &Target, x: &NodeTransforms, p: &NicpParams) -> f64 {
        self.energy(x, &self.correspondences(target, x, p), p)
    }

    /// Fit the node transforms to known target positions of the mesh vertices (`targets[v]`, None: no target),
    /// point-to-point with a uniform ARAP weight `w_arap`: the best the deformation graph can do with perfect
    /// correspondences (diagnostics: the representation floor of a tracking error).
    pub fn fit_known(
        &self,
        init: &NodeTransforms,
        targets: &[Option<V3>],
        w_arap: f64,
        iterations: u32,
    ) -> NodeTransforms {
        let p = NicpParams {
            w_point: 1.0,
            w_plane: 0.0,
            ..Default::default()
        };
        let corr = Corrs {
            anchors: Vec::new(),
            fwd: self
                .samples
                .iter()
                .map(|s| {
                    targets
                        .get(s.vertex as usize)
                        .copied()
                        .flatten()
                        .map(|q| Corr {
                            q,
                            m: V3::zeros(),
                            psi: 1.0,
                        })
                })
                .collect(),
            back: Vec::new(),
            free: Vec::new(),
            arap: self.uniform_weights(w_arap),
        };
        let mut x = init.clone();
        let mut lambda = p.lm_lambda;
        let mut factor = None;
        for _ in 0..iterations {
            let next = self
                .lm_step(&x, &corr, &p, &mut lambda, &mut factor)
                .map(|r| r.0);
            match next {
                Some(xn) => x = xn,
                None => break,
            }
        }
        x
    }
}

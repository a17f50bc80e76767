//! Trimmed rigid ICP (Kabsch on the closest half of the samples), run before the non-rigid iterations when the
//! frame moved far.

use rayon::prelude::*;

use super::{quantile, NicpParams, NodeTransforms, Problem, Target};
use crate::types::{M3, V3};

impl<'a> Problem<'a> {
    /// Compose a rigid motion (Q, s) onto every node: v'' = Q v' + s.
    fn compose_rigid(&self, x: &mut NodeTransforms, q: &M3, s: &V3) {
        for k in 0..self.n_nodes() {
            let g = self.graph.nodes[k];
            x.rotations[k] = q * x.rotations[k];
            x.translations[k] = q * (g + x.translations[k]) + s - g;
        }
    }

    /// Trimmed rigid ICP (closest half of the samples, Kabsch) when the frame moved far.
    pub(super) fn rigid_align(&self, target: &Target, x: &mut NodeTransforms, p: &NicpParams) {
        let sigma = self.graph.sigma;
        // A subset of the samples is plenty for 6 unknowns.
        let stride = (self.samples.len() / 1500).max(1);
        for it in 0..p.rigid_iterations {
            let def: Vec<V3> = self
                .samples
                .par_iter()
                .step_by(stride)
                .map(|s| self.deform(&s.rest, &self.influences[s.lo..s.hi], x))
                .collect();
            let near: Vec<(V3, V3, f64)> = def
                .par_iter()
                .with_min_len(256)
                .map(|v| {
                    let (i, d) = target.nearest(v);
                    (*v, target.points[i], d)
                })
                .collect();
            let mut ds: Vec<f64> = near.iter().map(|n| n.2).collect();
            let q25 = quantile(&mut ds, 0.25);
            if it == 0 && q25 <= p.rigid_trigger * sigma {
                return;
            }
            let med = quantile(&mut ds, 0.5);
            let (src, dst): (Vec<V3>, Vec<V3>) = near
                .iter()
                .filter(|n| n.2 <= med)
                .map(|n| (n.0, n.1))
                .unzip();
            if src.len() < 3 {
                return;
            }
            // A fit that is not finite (overflowing points) leaves the transforms as they are.
            let Some(t) = crate::geom::kabsch(&src, &dst, None) else {
                return;
            };
            let q = t.rotation.to_rotation_matrix().into_inner();
            let s = t.translation.vector;
            self.compose_rigid(x, &q, &s);
            if t.rotation.angle() < 1e-5 && s.norm() < 1e-4 * sigma {
                return;
            }
        }
    }
}

//! The energy of Eq. 4 for fixed correspondences (data terms and ARAP, with the per-edge ARAP weights) and its
//! normal equations JᵀWJ δ = −JᵀWr ([`Problem::assemble`]).

use rayon::prelude::*;

use super::correspond::{Corr, Corrs};
use super::problem::Edge;
use super::{NicpParams, NodeTransforms, Problem, M36, M6};
use crate::types::{M3, V3};

/// `blk += α [(r₁·r₂) I − r₂ r₁ᵀ, [r₁]×; −[r₂]×, I] + β u₁ u₂ᵀ`: one sample's J₁ᵀ M J₂ (see [`Problem::assemble`]).
fn add_data_block(
    blk: &mut M6,
    r1: &V3,
    r2: &V3,
    u1: &nalgebra::Vector6<f64>,
    u2: &nalgebra::Vector6<f64>,
    al: f64,
    be: f64,
) {
    for j in 0..6 {
        for i in 0..6 {
            blk[(i, j)] += be * u1[i] * u2[j];
        }
    }
    let d = al * r1.dot(r2);
    for j in 0..3 {
        for i in 0..3 {
            blk[(i, j)] -= al * r2[i] * r1[j];
        }
        blk[(j, j)] += d;
        blk[(3 + j, 3 + j)] += al;
    }
    // [r₁]× in the top right, −[r₂]× in the bottom left.
    let (s1, s2) = (skew(r1), skew(r2));
    for j in 0..3 {
        for i in 0..3 {
            blk[(i, 3 + j)] += al * s1[(i, j)];
            blk[(3 + i, j)] -= al * s2[(i, j)];
        }
    }
}

fn skew(a: &V3) -> M3 {
    M3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

impl<'a> Problem<'a> {
    fn data_matrix(&self, c: &Corr, p: &NicpParams) -> M3 {
        let s = c.psi / self.samples.len() as f64;
        s * (p.w_point * M3::identity() + p.w_plane * c.m * c.m.transpose())
    }

    /// Energy of Eq. 4 for fixed correspondences.
    pub(super) fn energy(&self, x: &NodeTransforms, corr: &Corrs, p: &NicpParams) -> f64 {
        let back: Vec<f64> = corr
            .back
            .par_iter()
            .chain(corr.free.par_iter())
            .with_min_len(256)
            .map(|(i, c)| {
                let s = &self.samples[*i as usize];
                let r = self.deform(&s.rest, &self.influences[s.lo..s.hi], x) - c.q;
                r.dot(&(self.data_matrix(c, p) * r))
            })
            .collect();
        back.iter().sum::<f64>()
            + self.data_fwd(x, &corr.fwd, p)
            + self.arap_energy(x, &corr.arap)
            + self.anchor_energy(x, &corr.anchors)
    }

    /// Energy with the forward correspondences and the uniform ARAP weight (frame statistics).
    pub(super) fn energy_fwd(
        &self,
        x: &NodeTransforms,
        corr: &[Option<Corr>],
        p: &NicpParams,
    ) -> f64 {
        let w = self.uniform_weights(p.w_arap);
        self.data_fwd(x, corr, p) + self.arap_energy(x, &w)
    }

    /// `w` on every edge, 0 on the island links (they hold only at unseen nodes).
    pub(super) fn uniform_weights(&self, w: f64) -> Vec<f64> {
        self.edges
            .iter()
            .map(|e| if e.island.is_some() { 0.0 } else { w })
            .collect()
    }

    /// Σ_e w_e c_e ‖r_e‖² with per-edge ARAP weights `w`.
    fn arap_energy(&self, x: &NodeTransforms, w: &[f64]) -> f64 {
        self.edges
            .iter()
            .zip(w)
            .map(|(e, w)| w * e.c * self.arap_residual(e, x).norm_squared())
            .sum()
    }

    /// Per-edge ARAP weights from the nodes' data support: the fraction of a node's sample weight that has a
    /// forward correspondence. Edges between well-seen nodes get `w_arap`, edges at unseen nodes `w_arap_unseen`.
    /// An island link gets `w_island` × (1 − its island's support)², the island's support being the seen
    /// fraction of the sample weight of all its nodes: a part the frame does not show at all follows its
    /// surroundings, a part it shows even in part is left to its data.
    pub(super) fn arap_weights(&self, fwd: &[Option<Corr>], p: &NicpParams) -> Vec<f64> {
        let (seen, all) = self.node_support(fwd);
        let support: Vec<f64> = seen
            .iter()
            .zip(&all)
            .map(|(s, a)| if *a > 0.0 { s / a } else { 0.0 })
            .collect();
        let (island_seen, island_all) = self.component_support(&seen, &all);
        self.edges
            .iter()
            .map(|e| match e.island {
                Some(c) => {
                    let (s, a) = (island_seen[c as usize], island_all[c as usize]);
                    let u = 1.0 - if a > 0.0 { s / a } else { 0.0 };
                    p.w_island * u * u
                }
                None => {
                    let u = 1.0 - support[e.j as usize].min(support[e.k as usize]);
                    p.w_arap + (p.w_arap_unseen - p.w_arap) * u * u
                }
            })
            .collect()
    }

    /// Per node: the sample weight with a forward correspondence, and all its sample weight.
    fn node_support(&self, fwd: &[Option<Corr>]) -> (Vec<f64>, Vec<f64>) {
        self.node_support_by(|i| Some(fwd[i].is_some()))
    }

    /// Per node: the sample weight of the samples `seen(i)` calls seen, and of all it does not leave out (None).
    pub(super) fn node_support_by(
        &self,
        seen: impl Fn(usize) -> Option<bool>,
    ) -> (Vec<f64>, Vec<f64>) {
        let nn = self.n_nodes();
        let (mut seen_w, mut all) = (vec![0.0f64; nn], vec![0.0f64; nn]);
        for (i, s) in self.samples.iter().enumerate() {
            let Some(is_seen) = seen(i) else { continue };
            for &(k, w) in &self.influences[s.lo..s.hi] {
                all[k as usize] += w;
                if is_seen {
                    seen_w[k as usize] += w;
                }
            }
        }
        (seen_w, all)
    }

    /// [`Self::node_support`] summed per component of the graph's edges.
    pub(super) fn component_support(&self, seen: &[f64], all: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let (mut cs, mut ca) = (
            vec![0.0f64; self.n_components],
            vec![0.0f64; self.n_components],
        );
        for (k, &c) in self.component.iter().enumerate() {
            cs[c as usize] += seen[k];
            ca[c as usize] += all[k];
        }
        (cs, ca)
    }

    /// Anchors that carry hidden islands with the body (`w_island_body`): the body (the largest component of the
    /// graph's edges) moves by the rigid transform T that best fits its seen nodes' current positions (weighted
    /// Kabsch, weights their support); each node k of another component is pulled towards T(g_k) with weight
    /// `w_island_body` × (1 − f / `island_body_seen`)₊² / (number of nodes), f the island's seen fraction. A part the frame does not show
    /// moves with the body as a whole instead of staying where it was; one it shows is left to its data.
    /// With `from` (`island_body_from_previous`), T is the body's motion since that pose (the frame's start) and
    /// node k is pulled towards T(g_k + t_k(from)): an island keeps the pose relative to the body it had when the
    /// frame began, not the one of frame 0.
    /// `visible`, when given, is each component's depth-tested visibility (`island_visibility`): f is then the larger
    /// of the two, so an island counts as unseen only when its samples neither match nor show in the depth image.
    pub(super) fn island_anchors(
        &self,
        x: &NodeTransforms,
        from: Option<&NodeTransforms>,
        fwd: &[Option<Corr>],
        visible: Option<&[f64]>,
        p: &NicpParams,
    ) -> Vec<(u32, V3, f64)> {
        if p.w_island_body <= 0.0 || self.n_components < 2 {
            return Vec::new();
        }
        let (seen, all) = self.node_support(fwd);
        let (cs, ca) = self.component_support(&seen, &all);
        let mut size = vec![0usize; self.n_components];
        for &c in &self.component {
            size[c as usize] += 1;
        }
        let main = (0..self.n_components)
            .max_by_key(|&c| (size[c], std::cmp::Reverse(c)))
            .unwrap_or(0) as u32;
        let (mut src, mut dst, mut w) = (Vec::new(), Vec::new(), Vec::new());
        for (k, &c) in self.component.iter().enumerate() {
            if c == main && all[k] > 0.0 && seen[k] > 0.0 {
                let g = self.graph.nodes[k];
                src.push(g + from.map_or(V3::zeros(), |f| f.translations[k]));
                dst.push(g + x.translations[k]);
                w.push(seen[k] / all[k]);
            }
        }
        if src.len() < 3 {
            return Vec::new();
        }
        let Some(body) = crate::geom::kabsch(&src, &dst, Some(&w)) else {
            return Vec::new();
        };
        let nn = self.n_nodes() as f64;
        self.component
            .iter()
            .enumerate()
            .filter(|&(_, &c)| c != main)
            .filter_map(|(k, &c)| {
                let a = ca[c as usize];
                let matched = if a > 0.0 { cs[c as usize] / a } else { 0.0 };
                let f = visible.map_or(matched, |v| matched.max(v[c as usize]));
                log::trace!(
                    "island anchor: node {k} component {c}: matched {matched:.3}, visible {:.3}",
                    visible.map_or(f64::NAN, |v| v[c as usize])
                );
                let u = (1.0 - f / p.island_body_seen.max(1e-9)).max(0.0);
                let weight = p.w_island_body * u * u / nn;
                let g = self.graph.nodes[k];
                let start = g + from.map_or(V3::zeros(), |f| f.translations[k]);
                let target = body.transform_point(&start.into()).coords - g;
                (weight > 0.0).then_some((k as u32, target, weight))
            })
            .collect()
    }

    /// Index of node k's diagonal block (the last of its column).
    fn diagonal_block(&self, k: usize) -> usize {
        self.col_block_start[k + 1] - 1
    }

    /// Σ w ‖t_k − target‖² over the island anchors.
    fn anchor_energy(&self, x: &NodeTransforms, anchors: &[(u32, V3, f64)]) -> f64 {
        anchors
            .iter()
            .map(|(k, q, w)| w * (x.translations[*k as usize] - q).norm_squared())
            .sum()
    }

    fn data_fwd(&self, x: &NodeTransforms, corr: &[Option<Corr>], p: &NicpParams) -> f64 {
        // Collected, then summed in order: a deterministic result whatever rayon's splitting.
        let terms: Vec<f64> = self
            .samples
            .par_iter()
            .zip(corr.par_iter())
            .with_min_len(256)
            .map(|(s, c)| match c {
                None => 0.0,
                Some(c) => {
                    let r = self.deform(&s.rest, &self.influences[s.lo..s.hi], x) - c.q;
                    r.dot(&(self.data_matrix(c, p) * r))
                }
            })
            .collect();
        terms.iter().sum()
    }

    fn arap_residual(&self, e: &Edge, x: &NodeTransforms) -> V3 {
        let (j, k) = (e.j as usize, e.k as usize);
        x.rotations[j] * e.d + self.graph.nodes[j] + x.translations[j]
            - self.graph.nodes[k]
            - x.translations[k]
    }

    /// Normal equations JᵀWJ (blocks) and JᵀWr, and the energy at `x`.
    pub(super) fn assemble(
        &self,
        x: &NodeTransforms,
        corr: &Corrs,
        p: &NicpParams,
    ) -> (Vec<M6>, Vec<f64>) {
        let nb = self.blocks.len();
        let nn = self.n_nodes();
        let all: Vec<(u32, Corr)> = corr
            .fwd
            .iter()
            .enumerate()
            .filter_map(|(i, c)| c.map(|c| (i as u32, c)))
            .chain(corr.back.iter().copied())
            .chain(corr.free.iter().copied())
            .collect();
        let ns = all.len();
        // One accumulator per thread (each is a full set of blocks: more parts would cost more zeroing and merging).
        let parts = rayon::current_num_threads()
            .max(1)
            .min(ns.div_ceil(512).max(1));
        let chunk = ns.div_ceil(parts);
        let accum = |range: std::ops::Range<usize>| {
            let mut blocks = vec![M6::zeros(); nb];
            let mut grad = vec![0.0; 6 * nn];
            // Per influence a: r_a = R_a (v − g_a) and u_a = [r_a × m; m].
            let mut ru: Vec<(V3, nalgebra::Vector6<f64>)> = Vec::with_capacity(8);
            for &(i, ref c) in &all[range] {
                let i = i as usize;
                let s = &self.samples[i];
                let infl = &self.influences[s.lo..s.hi];
                let v = self.deform(&s.rest, infl, x);
                let r = v - c.q;
                // M = σ (α I + β m mᵀ) with σ = ψ / S; J_a = w_a [−[r_a]× | I], so
                // J_aᵀ M J_b = w_a w_b σ (α [(r_a·r_b) I − r_b r_aᵀ, [r_a]×; −[r_b]×, I] + β u_a u_bᵀ) and
                // J_aᵀ M r = w_a σ (α [r_a × r; r] + β (m·r) u_a).
                let sig = c.psi / self.samples.len() as f64;
                let (al, be) = (sig * p.w_point, sig * p.w_plane);
                let mr = c.m.dot(&r);
                ru.clear();
                for &(k, _) in infl {
                    let g = self.graph.nodes[k as usize];
                    let ra = x.rotations[k as usize] * (s.rest - g);
                    let u = ra.cross(&c.m);
                    ru.push((
                        ra,
                        nalgebra::Vector6::new(u.x, u.y, u.z, c.m.x, c.m.y, c.m.z),
                    ));
                }
                let ids = &self.sample_blocks[i];
                let mut q = 0;
                for a in 0..infl.len() {
                    let wa = infl[a].1;
                    let (ra, ua) = &ru[a];
                    let ga = ra.cross(&r);
                    let base = 6 * infl[a].0 as usize;
                    for d in 0..3 {
                        grad[base + d] += wa * (al * ga[d] + be * mr * ua[d]);
                        grad[base + 3 + d] += wa * (al * r[d] + be * mr * ua[d + 3]);
                    }
                    for b in a..infl.len() {
                        let ww = wa * infl[b].1;
                        let (rb, ub) = &ru[b];
                        let id = ids[q] as usize;
                        q += 1;
                        // The block is stored for (row node ≤ column node): transpose when a's node is the larger.
                        let (r1, r2, u1, u2) = if infl[a].0 <= infl[b].0 {
                            (ra, rb, ua, ub)
                        } else {
                            (rb, ra, ub, ua)
                        };
                        add_data_block(&mut blocks[id], r1, r2, u1, u2, ww * al, ww * be);
                    }
                }
            }
            (blocks, grad)
        };
        let ranges: Vec<_> = (0..parts)
            .map(|t| (t * chunk).min(ns)..((t + 1) * chunk).min(ns))
            .collect();
        let mut results: Vec<(Vec<M6>, Vec<f64>)> = ranges.into_par_iter().map(accum).collect();
        let (mut blocks, mut grad) = results
            .pop()
            .unwrap_or_else(|| (vec![M6::zeros(); nb], vec![0.0; 6 * nn]));
        for (b2, g2) in results {
            for (a, b) in blocks.iter_mut().zip(b2) {
                *a += b;
            }
            for (a, b) in grad.iter_mut().zip(g2) {
                *a += b;
            }
        }
        // ARAP edges.
        for (e, w) in self.edges.iter().zip(&corr.arap) {
            let c = w * e.c;
            let (j, k) = (e.j as usize, e.k as usize);
            let r = self.arap_residual(e, x);
            let bj = x.rotations[j] * e.d;
            let mut jj = M36::zeros();
            jj.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&bj)));
            jj.fixed_view_mut::<3, 3>(0, 3).copy_from(&M3::identity());
            let mut jk = M36::zeros();
            jk.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&(-M3::identity()));
            let gj = c * (jj.transpose() * r);
            let gk = c * (jk.transpose() * r);
            for d in 0..6 {
                grad[6 * j + d] += gj[d];
                grad[6 * k + d] += gk[d];
            }
            blocks[e.jj as usize] += c * (jj.transpose() * jj);
            blocks[e.kk as usize] += c * (jk.transpose() * jk);
            let cross = c * (jj.transpose() * jk);
            if j < k {
                blocks[e.jk as usize] += cross;
            } else {
                blocks[e.jk as usize] += cross.transpose();
            }
        }
        // Island anchors: residual t_k − target, Jacobian [0 I] on node k's (rotation, translation) increment.
        for &(k, q, w) in &corr.anchors {
            let k = k as usize;
            let r = x.translations[k] - q;
            for d in 0..3 {
                grad[6 * k + 3 + d] += w * r[d];
                blocks[self.diagonal_block(k)][(3 + d, 3 + d)] += w;
            }
        }
        (blocks, grad)
    }
}

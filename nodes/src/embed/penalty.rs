//! Pinocchio's penalty terms for the discrete embedding ([`super::astar`]; Baran & Popović 2007 §3.2, Pinocchio
//! `embedding.cpp`): the weighted terms of placing one compressed joint at one sphere given the placements so far,
//! the bone-offset and anchor priors, and the diagnostics of the local terms.

use super::astar::Problem;
use crate::types::V3;

const NOMATCH: f64 = 1e10;
const DIST_PLAY: f64 = 0.7;
const W_DIST: f64 = 0.027;
const W_GLOBAL_DOT: f64 = 0.023;
const W_DOUBLE: f64 = 0.046;
const W_DUP: f64 = 0.012;
const W_DOT: f64 = 0.072;
const W_EXTREM: f64 = 0.005;
const W_DISJOINT: f64 = 0.033;

fn smooth_interp(v: f64, lo: f64, at_lo: f64, hi: f64, at_hi: f64) -> f64 {
    if v < lo {
        return at_lo;
    }
    if v > hi {
        return at_hi;
    }
    let w = (v - lo) / (hi - lo);
    w * at_hi + (1.0 - w) * at_lo
}

impl Problem<'_> {
    fn dist_pf(&self, m: &[u16], next: usize, idx: usize) -> f64 {
        let pm = m[self.skel.prev[idx]] as usize;
        let d = self.paths.dist(next, pm);
        if !d.is_finite() {
            return NOMATCH;
        }
        let play = DIST_PLAY * (self.r(next) + self.r(pm));
        let opt = self.skel.length[idx];
        if d + play < 0.5 * opt {
            return NOMATCH;
        }
        smooth_interp(opt / (d + play), 0.5, 0.0, 2.0, 3.0).powi(3)
    }

    /// Offset prior: squared difference between the placed bone (parent's sphere → sphere `next`) and the given
    /// bone (parent's given position → joint `idx`'s), in units of the medial extent. Relative to the parent, so
    /// an overall shift or an extra part of the source skeleton (which changes its bounding box) costs nothing.
    fn pos_pf(&self, m: &[u16], next: usize, idx: usize) -> f64 {
        let prev = self.skel.prev[idx];
        let pm = m[prev] as usize;
        let placed = self.c(next) - self.c(pm);
        let given = self.skel.pos[idx] - self.skel.pos[prev];
        ((placed - given).norm() / self.extent).powi(2)
    }

    /// Anchor prior: squared distance of sphere `next` from joint `idx`'s given position, per medial extent².
    fn anchor_pf(&self, next: usize, idx: usize) -> f64 {
        ((self.c(next) - self.skel.pos[idx]).norm() / self.extent).powi(2)
    }

    fn dot_pf(&self, m: &[u16], next: usize, idx: usize) -> f64 {
        let prev = self.skel.prev[idx];
        let pm = m[prev] as usize;
        if next == pm {
            return 0.0;
        }
        let chain = &self.skel.chain[idx];
        let one = |sdir: V3, dir: V3| {
            let dot = sdir.normalize().dot(&dir.normalize());
            let p = (1.0 - dot) * smooth_interp(dot, -0.5, 6.0, 0.0, 1.0);
            sdir.norm_squared() * 50.0 * p * p
        };
        if chain.len() == 1 {
            return one(
                self.skel.pos[idx] - self.skel.pos[prev],
                self.c(next) - self.c(pm),
            );
        }
        let pts = self.split_path(idx, next, pm);
        let mut out = 0.0;
        let mut a = self.full_pos[self.skel.full[prev]];
        for (k, &j) in chain.iter().enumerate() {
            let b = self.full_pos[j];
            let d = pts[k + 1] - pts[k];
            if d.norm_squared() > 0.0 {
                out += one(b - a, d);
            }
            a = b;
        }
        out
    }

    fn global_dot_pf(&self, m: &[u16], next: usize, idx: usize) -> f64 {
        let prev = self.skel.prev[idx];
        let mut out = 0.0;
        for (i, &mi) in m.iter().enumerate() {
            if i != prev && self.skel.prev[i] != prev {
                continue;
            }
            let ours = self.c(next) - self.c(mi as usize);
            if ours.norm_squared() < 1e-16 {
                continue;
            }
            let given = (self.skel.pos[idx] - self.skel.pos[i]).normalize();
            let dot = ours.normalize().dot(&given);
            if i == prev {
                if dot < 0.0 {
                    return NOMATCH;
                }
                out += 0.5 * (((1.0 - dot) * 4.0).powi(2) - 0.1).max(0.0);
            } else {
                if dot < -0.5 {
                    return NOMATCH;
                }
                out += 0.5 * (((1.0 - dot) * 2.0).powi(2) - 0.5).max(0.0);
            }
        }
        out
    }

    fn double_pf(&self, m: &[u16], taken: &[u64], next: usize, idx: usize) -> f64 {
        let pm = m[self.skel.prev[idx]] as usize;
        let path = self.paths.path(next, pm);
        let mut out = 0.0;
        for i in (0..path.len().saturating_sub(1)).rev() {
            let v = path[i];
            if taken[v / 64] >> (v % 64) & 1 == 1 {
                if self.r(v) < 0.02 {
                    return NOMATCH;
                }
                out += 0.5 / ((i + 1) as f64).powi(2);
            }
        }
        if out == 0.0 {
            0.0
        } else {
            out + 0.5
        }
    }

    fn dup_pf(&self, m: &[u16], next: usize, idx: usize) -> f64 {
        if next == m[self.skel.prev[idx]] as usize {
            1.0
        } else {
            0.0
        }
    }

    fn extrem_pf(&self, m: &[u16], next: usize, idx: usize) -> f64 {
        let pm = m[self.skel.prev[idx]] as usize;
        if self.skel.degree[idx] != 1 || next == pm {
            return 0.0;
        }
        let big = (self.c(next) - self.c(pm)).normalize();
        let rad = self.r(next);
        for &o in &self.adj[next] {
            let o = o as usize;
            if rad > 2.0 * self.r(o) {
                continue;
            }
            let d1 = (self.c(o) - self.c(pm)).normalize();
            let d2 = (self.c(o) - self.c(next)).normalize();
            if d1.dot(&big) > 0.95 && d2.dot(&big) > 0.8 {
                return 1.0;
            }
        }
        0.0
    }

    fn disjoint_pf(&self, m: &[u16], next: usize, idx: usize) -> f64 {
        let prev = self.skel.prev[idx];
        let mut out = 0.0;
        for (i, &mi) in m.iter().enumerate() {
            if i == idx || i == prev {
                continue;
            }
            let (mut a1, mut a2) = (idx, i);
            while a1 != a2 {
                if a1 < a2 {
                    a2 = self.skel.prev[a2];
                } else {
                    a1 = self.skel.prev[a1];
                }
            }
            let mi = mi as usize;
            let ma = m[a1] as usize;
            let s = self.r(next) + self.r(mi);
            let g = self.paths.dist(next, mi);
            let b = self.paths.dist(next, ma) + self.paths.dist(ma, mi);
            if (b + s) / (g + s) > 2.0 {
                out += 1.0;
            }
        }
        out
    }

    /// Weighted penalty of the terms that only depend on the parent's sphere: (total, the prior's part if it is
    /// outside the budget, else 0).
    pub(super) fn local_penalty2(&self, m: &[u16], next: usize, idx: usize) -> (f64, f64) {
        let mut out = 0.0;
        for (w, v) in [
            (W_DIST, self.dist_pf(m, next, idx)),
            (W_DUP, self.dup_pf(m, next, idx)),
            (W_EXTREM, self.extrem_pf(m, next, idx)),
        ] {
            let p = w * v;
            if p > 1.0 {
                return (f64::INFINITY, 0.0);
            }
            out += p;
        }
        let p = W_DOT * self.dot_pf(m, next, idx);
        if p > 1.0 {
            return (f64::INFINITY, 0.0);
        }
        out += p;
        let anchor = if self.w_anchor > 0.0 {
            self.w_anchor * self.anchor_pf(next, idx)
        } else {
            0.0
        };
        if self.w_pos == 0.0 {
            return (out + anchor, anchor);
        }
        let prior = self.w_pos * self.pos_pf(m, next, idx);
        if self.prior_in_budget {
            if prior > 1.0 {
                return (f64::INFINITY, 0.0);
            }
            (out + prior + anchor, anchor)
        } else {
            (out + prior + anchor, prior + anchor)
        }
    }

    /// Weighted total penalty of placing compressed joint `idx` at sphere `next` (∞ when one term exceeds 1),
    /// and the part of it outside the budget.
    pub(super) fn penalty(&self, m: &[u16], taken: &[u64], next: usize, idx: usize) -> (f64, f64) {
        if idx == 0 {
            let anchor = if self.w_anchor > 0.0 {
                self.w_anchor * self.anchor_pf(next, 0)
            } else {
                0.0
            };
            return (anchor, anchor);
        }
        let (local, free) = self.local_penalty2(m, next, idx);
        if !local.is_finite() {
            return (local, 0.0);
        }
        let mut out = local;
        for (w, v) in [
            (W_GLOBAL_DOT, self.global_dot_pf(m, next, idx)),
            (W_DOUBLE, self.double_pf(m, taken, next, idx)),
            (W_DISJOINT, self.disjoint_pf(m, next, idx)),
        ] {
            let p = w * v;
            if p > 1.0 {
                return (f64::INFINITY, 0.0);
            }
            out += p;
        }
        (out, free)
    }

    /// Diagnostics: for compressed joint `j`, over the parent spheres tried, the smallest weighted value of each
    /// local term (dist, dup, extrem, dot) and of their sum.
    pub fn explain(&self, j: usize) -> String {
        let pms: Vec<usize> = self
            .memo
            .borrow()
            .keys()
            .filter(|k| k.0 == j)
            .map(|k| k.1)
            .collect();
        let mut mins = [f64::INFINITY; 5];
        let mut m = vec![0u16; self.skel.len()];
        for &pm in &pms {
            m[self.skel.prev[j]] = pm as u16;
            for &c in &self.possibilities[j] {
                let t = [
                    W_DIST * self.dist_pf(&m, c, j),
                    W_DUP * self.dup_pf(&m, c, j),
                    W_EXTREM * self.extrem_pf(&m, c, j),
                    W_DOT * self.dot_pf(&m, c, j),
                ];
                for k in 0..4 {
                    mins[k] = mins[k].min(t[k]);
                }
                mins[4] = mins[4].min(t.iter().sum());
            }
        }
        format!(
            "joint {j}: {} parent spheres, {} candidates, min dist {:.3} dup {:.3} extrem {:.3} dot {:.3} sum {:.3}; length {:.3}",
            pms.len(),
            self.possibilities[j].len(),
            mins[0],
            mins[1],
            mins[2],
            mins[3],
            mins[4],
            self.skel.length[j]
        )
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::embed::astar::CompressedSkeleton;
    use crate::embed::spheres::{ShortestPaths, Sphere};

    /// Five spheres on a line at x = 0, 0.5, …, 2 (extent 2), each linked to its neighbours.
    fn sphere_line() -> (Vec<V3>, Vec<Sphere>, Vec<Vec<u32>>) {
        let centers: Vec<V3> = (0..5).map(|i| V3::new(0.5 * i as f64, 0.0, 0.0)).collect();
        let spheres = centers
            .iter()
            .map(|&c| Sphere {
                center: c,
                radius: 0.05,
            })
            .collect();
        let adj = (0..5u32)
            .map(|i| {
                [i.checked_sub(1), (i < 4).then_some(i + 1)]
                    .into_iter()
                    .flatten()
                    .collect()
            })
            .collect();
        (centers, spheres, adj)
    }

    /// Five spheres on a line at x = 0, 0.5, …, 2 (extent 2) and a two-joint skeleton whose bone is +1 along x:
    /// the offset prior is 0 where the placed bone equals the given one and ((placed − given) / extent)²
    /// elsewhere (placing the bone's end at x = 1.5 costs (0.5 / 2)², at x = 2 costs (1 / 2)²).
    #[test]
    fn offset_prior_is_the_squared_bone_mismatch() {
        let (centers, spheres, adj) = sphere_line();
        let paths = ShortestPaths::new(&centers, &adj);
        let given = vec![V3::new(0.0, 0.0, 0.0), V3::new(1.0, 0.0, 0.0)];
        let parents = vec![None, Some(0)];
        let cs = CompressedSkeleton::new(&given, &parents, &[true, true], false).unwrap();
        let prob = Problem::new(&spheres, &adj, &paths, &cs, &given);
        let root = cs.full.iter().position(|&f| f == 0).unwrap();
        let child = 1 - root;
        let mut m = vec![0u16; 2];
        m[root] = 0;
        for (s, want) in [(2usize, 0.0), (3, 0.0625), (4, 0.25), (1, 0.0625)] {
            let got = prob.pos_pf(&m, s, child);
            assert!((got - want).abs() < 1e-12, "sphere {s}: {got} ≠ {want}");
        }
        assert_eq!(prob.extent, 2.0);
    }

    /// The same five spheres: the anchor prior is ((sphere − given joint) / extent)², zero on the given joint.
    /// Weighted, it is the root's whole penalty and lies outside the budget: 0 on its given sphere, 4 · 0.25
    /// two spheres away.
    #[test]
    fn anchor_prior_pulls_joints_to_their_given_positions() {
        let (centers, spheres, adj) = sphere_line();
        let paths = ShortestPaths::new(&centers, &adj);
        let given = vec![V3::new(1.0, 0.0, 0.0), V3::new(2.0, 0.0, 0.0)];
        let parents = vec![None, Some(0)];
        let cs = CompressedSkeleton::new(&given, &parents, &[true, true], false).unwrap();
        let mut prob = Problem::new(&spheres, &adj, &paths, &cs, &given);
        let root = cs.full.iter().position(|&f| f == 0).unwrap();
        assert_eq!(root, 0, "the compressed root is joint 0");
        for (s, want) in [(2usize, 0.0), (3, 0.0625), (0, 0.25)] {
            let got = prob.anchor_pf(s, root);
            assert!((got - want).abs() < 1e-12, "sphere {s}: {got} ≠ {want}");
        }
        prob.w_pos = 0.0;
        prob.w_anchor = 4.0;
        let m = vec![0u16; 2];
        let (at_given, outside) = prob.penalty(&m, &[0], 2, root);
        let (off_given, off_outside) = prob.penalty(&m, &[0], 0, root);
        assert_eq!(at_given, 0.0);
        assert_eq!(outside, 0.0);
        assert!((off_given - 1.0).abs() < 1e-12, "{off_given}");
        assert_eq!(off_given, off_outside);
    }
}

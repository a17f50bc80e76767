//! Step 3 of [`super::split_bones`]: the reconstruction cost of a cluster (Eq. 8), RC = sqrt((1/T) Σ_t Σ_{v∈C}
//! ‖v^t − (R_t v^0 + T_t)‖² / |C|) with the per-frame Kabsch fit, from additive per-node sufficient statistics.

use rayon::prelude::*;

use super::splits::Piece;
use crate::types::{M3, V3};

/// Additive sufficient statistics of a vertex set at one frame for the rigid-fit cost.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Stats {
    pub(super) n: f64,
    pub(super) su: V3,
    pub(super) sx: V3,
    pub(super) suu: f64,
    pub(super) sxx: f64,
    pub(super) sxu: M3,
}

impl Stats {
    pub(super) fn add(&mut self, u: &V3, x: &V3) {
        self.n += 1.0;
        self.su += u;
        self.sx += x;
        self.suu += u.norm_squared();
        self.sxx += x.norm_squared();
        self.sxu += x * u.transpose();
    }
    pub(super) fn plus(&self, o: &Stats) -> Stats {
        Stats {
            n: self.n + o.n,
            su: self.su + o.su,
            sx: self.sx + o.sx,
            suu: self.suu + o.suu,
            sxx: self.sxx + o.sxx,
            sxu: self.sxu + o.sxu,
        }
    }
    pub(super) fn minus(&self, o: &Stats) -> Stats {
        Stats {
            n: self.n - o.n,
            su: self.su - o.su,
            sx: self.sx - o.sx,
            suu: self.suu - o.suu,
            sxx: self.sxx - o.sxx,
            sxu: self.sxu - o.sxu,
        }
    }
    /// min over rigid (R, T) of Σ ‖x − (R u + T)‖².
    pub(super) fn cost(&self) -> f64 {
        if self.n < 0.5 {
            return 0.0;
        }
        let h = self.sxu - self.sx * self.su.transpose() / self.n;
        let sv = h.singular_values();
        let mut s = [sv[0], sv[1], sv[2]];
        s.sort_by(|a, b| b.total_cmp(a));
        let sign = if h.determinant() < 0.0 { -1.0 } else { 1.0 };
        let tr = s[0] + s[1] + sign * s[2];
        let c = self.sxx - self.sx.norm_squared() / self.n + self.suu
            - self.su.norm_squared() / self.n
            - 2.0 * tr;
        c.max(0.0)
    }
}

/// A candidate split of a piece: (position, relative drop, RC before, RC after).
pub(super) type Candidate = (usize, f64, f64, f64);

/// Step 3: the reconstruction cost (Eq. 8) of any range of a curve's units, from prefix sums of their per-frame
/// sufficient statistics.
pub(super) struct CurveCosts {
    /// `prefix[c][t][i]` = Σ of the statistics of the units < i of curve c at frame t.
    pub(super) prefix: Vec<Vec<Vec<Stats>>>,
    /// `counts[c][i]` = the number of vertices in the units < i of curve c.
    pub(super) counts: Vec<Vec<usize>>,
    pub(super) frames: usize,
    /// RC below which a piece counts as exactly rigid (1e-6 of the model's extent).
    pub(super) floor: f64,
    /// Minimum vertices on each side of a split.
    pub(super) min: usize,
}

impl CurveCosts {
    pub(super) fn new(
        units: &[Vec<Vec<u32>>],
        frames: &[Vec<V3>],
        rest: &[V3],
        min_cluster_size: usize,
    ) -> Self {
        let prefix: Vec<Vec<Vec<Stats>>> = units
            .par_iter()
            .map(|us| {
                frames
                    .iter()
                    .map(|f| {
                        let mut acc = vec![Stats::default()];
                        for u in us {
                            let mut s = Stats::default();
                            for &v in u {
                                s.add(&rest[v as usize], &f[v as usize]);
                            }
                            let last = acc[acc.len() - 1];
                            acc.push(last.plus(&s));
                        }
                        acc
                    })
                    .collect()
            })
            .collect();
        let counts: Vec<Vec<usize>> = units
            .iter()
            .map(|us| {
                let mut acc = vec![0];
                for u in us {
                    acc.push(acc[acc.len() - 1] + u.len());
                }
                acc
            })
            .collect();
        CurveCosts {
            prefix,
            counts,
            frames: frames.len(),
            floor: 1e-6 * crate::geom::bbox_diagonal(rest).max(1e-12),
            min: min_cluster_size.max(1),
        }
    }

    /// Vertices of units `lo..=hi` of curve `c`.
    pub(super) fn count(&self, c: usize, lo: usize, hi: usize) -> usize {
        self.counts[c][hi + 1] - self.counts[c][lo]
    }

    /// Σ_t of the rigid-fit residual of units `lo..=hi` of curve `c`.
    pub(super) fn energy(&self, c: usize, lo: usize, hi: usize) -> f64 {
        self.prefix[c]
            .iter()
            .map(|p| p[hi + 1].minus(&p[lo]).cost())
            .sum()
    }

    /// RC of Eq. 8 (Eq. 9 for two sides) from an energy and a vertex count.
    pub(super) fn rc(&self, e: f64, n: usize) -> f64 {
        if n == 0 {
            0.0
        } else {
            (e / (self.frames as f64 * n as f64)).sqrt()
        }
    }

    /// Step 4: the best split of a piece by Eq. 9, if both sides can have `min` vertices and the piece is not
    /// already exactly rigid.
    pub(super) fn best(&self, p: &Piece) -> Option<Candidate> {
        let total = self.count(p.curve, p.lo, p.hi);
        if total < 2 * self.min {
            return None;
        }
        let old = self.rc(self.energy(p.curve, p.lo, p.hi), total);
        if old <= self.floor {
            return None;
        }
        let mut out: Option<(usize, f64)> = None;
        for i in (p.s + 1)..p.e {
            if i < p.lo || i >= p.hi {
                continue;
            }
            let (na, nb) = (
                self.count(p.curve, p.lo, i),
                self.count(p.curve, i + 1, p.hi),
            );
            if na < self.min || nb < self.min {
                continue;
            }
            let new = self.rc(
                self.energy(p.curve, p.lo, i) + self.energy(p.curve, i + 1, p.hi),
                na + nb,
            );
            if out.is_none_or(|o| new < o.1) {
                out = Some((i, new));
            }
        }
        out.map(|(i, new)| (i, 1.0 - new / old, old, new))
    }
}

//! Discrete embedding (Baran & Popović 2007 §3.2; Pinocchio `embedding.cpp`): the skeleton is compressed
//! (degree-2 joints removed), then an A* search over joint → sphere assignments minimises the sum of
//! Pinocchio's penalty terms (DistPF 0.027, GlobalDotPF 0.023, DoublePF 0.046, DupPF 0.012, DotPF 0.072,
//! ExtremPF 0.005, DisjointPF 0.033; no symmetry or foot terms: the source skeleton is custom). A branch is
//! kept while its total penalty stays below the budget (Pinocchio: 1).
//!
//! The A* heuristic (the cost still to pay for the pending children of matched joints) only uses the terms
//! that depend on a joint's parent placement alone (Dist, Dot, Dup, Extrem), memoised per (joint, parent
//! sphere): a lower bound of Pinocchio's full-penalty heuristic, so the search stays admissible.
//!
//! The penalty terms and their weights are in [`super::penalty`].

use std::cell::RefCell;
use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};

use super::error::SkeletonProblem;
use super::spheres::{ShortestPaths, Sphere};
use crate::types::V3;

/// Weight of the bone-offset prior (not in Pinocchio, whose skeleton is a generic template): the squared
/// difference between a placed bone vector and the oriented, scaled source bone, in units of the medial extent.
/// Transfer4D's source skeleton comes from a shape like the target's (paper §5.2: similar shape and global
/// orientation), so its joint positions are evidence the topology-only terms lack: without it, similar limbs
/// (front/hind legs, head/tail chains) can swap, which no later step repairs.
///
/// On by default (8 since Embed v11, with `placement = "registered"`; 1 before), outside the penalty budget (`Problem::prior_in_budget` false) and with the skeleton
/// oriented by registration (`Embed`'s `register`): inside the budget and with the yaw search (Embed v5) it
/// improved the quality suite's tuning half but not its check half (it cost joints, and the variant it ranked
/// was often turned). At 8 with the registered placement it halved the main job's edge strain and kept the
/// suite's RE level; see docs/quality.md.
pub const W_POS: f64 = 8.0;

/// A skeleton with degree-2 joints removed.
#[derive(Clone, Debug)]
pub struct CompressedSkeleton {
    /// Full joint of each compressed joint (DFS preorder; index 0 = root).
    pub full: Vec<usize>,
    /// Compressed parent (`usize::MAX` for the root).
    pub prev: Vec<usize>,
    pub pos: Vec<V3>,
    /// Length of the chain from the parent.
    pub length: Vec<f64>,
    /// Full joints of the chain from the parent (exclusive) to this joint (inclusive).
    pub chain: Vec<Vec<usize>>,
    /// Arc-length fraction of each chain joint.
    pub frac: Vec<Vec<f64>>,
    /// Degree in the compressed graph.
    pub degree: Vec<usize>,
    pub fat: Vec<bool>,
}

impl CompressedSkeleton {
    /// Compress the active joints of a rooted tree (`active[root]` must hold; inactive joints are ignored).
    pub fn new(
        pos: &[V3],
        parents: &[Option<u32>],
        active: &[bool],
        fat_root: bool,
    ) -> Result<Self, SkeletonProblem> {
        let n = pos.len();
        let mut children = vec![Vec::new(); n];
        let mut root = None;
        for j in 0..n {
            if !active[j] {
                continue;
            }
            match parents[j] {
                None => root = Some(j),
                Some(p) if active[p as usize] => children[p as usize].push(j),
                Some(_) => return Err(SkeletonProblem::OrphanJoint(j)),
            }
        }
        let root = root.ok_or(SkeletonProblem::NoRoot)?;
        let mut cs = CompressedSkeleton {
            full: vec![root],
            prev: vec![usize::MAX],
            pos: vec![pos[root]],
            length: vec![0.0],
            chain: vec![vec![]],
            frac: vec![vec![]],
            degree: vec![children[root].len()],
            fat: vec![fat_root],
        };
        // DFS: (joint, compressed ancestor, chain so far)
        let mut stack: Vec<(usize, usize, Vec<usize>)> = children[root]
            .iter()
            .rev()
            .map(|&c| (c, 0usize, vec![c]))
            .collect();
        while let Some((j, anc, chain)) = stack.pop() {
            let deg = children[j].len() + 1;
            if deg == 2 {
                let c = children[j][0];
                let mut ch = chain;
                ch.push(c);
                stack.push((c, anc, ch));
                continue;
            }
            let idx = cs.full.len();
            let mut prevp = pos[cs.full[anc]];
            let mut cum = Vec::with_capacity(chain.len());
            let mut total = 0.0;
            for &c in &chain {
                total += (pos[c] - prevp).norm();
                cum.push(total);
                prevp = pos[c];
            }
            let frac = cum.iter().map(|c| c / total.max(1e-300)).collect();
            cs.full.push(j);
            cs.prev.push(anc);
            cs.pos.push(pos[j]);
            cs.length.push(total);
            cs.chain.push(chain);
            cs.frac.push(frac);
            cs.degree.push(deg);
            cs.fat.push(false);
            for &c in children[j].iter().rev() {
                stack.push((c, idx, vec![c]));
            }
        }
        Ok(cs)
    }
    pub fn len(&self) -> usize {
        self.full.len()
    }
    pub fn is_empty(&self) -> bool {
        self.full.is_empty()
    }
}

/// Everything the penalty functions look at.
pub struct Problem<'a> {
    pub spheres: &'a [Sphere],
    pub adj: &'a [Vec<u32>],
    pub paths: &'a ShortestPaths,
    pub skel: &'a CompressedSkeleton,
    pub full_pos: &'a [V3],
    pub possibilities: Vec<Vec<usize>>,
    /// Largest side of the sphere centres' bounding box (the unit of the position prior).
    pub(super) extent: f64,
    /// Weight of the bone-offset prior (default [`W_POS`]).
    pub w_pos: f64,
    /// Whether the prior counts toward the budget (and its per-term cap of 1). When false it only ranks the
    /// branches (A* priority, final penalty) and never prunes one, so it cannot cost joints.
    pub prior_in_budget: bool,
    /// Weight of the anchor prior: the squared distance of a placed joint from its given position, in units of
    /// the medial extent (0 = off). Meaningful only when the given skeleton is placed in the target's frame
    /// (`Embed`'s `placement = "registered"`); always outside the budget.
    pub w_anchor: f64,
    /// (joint, parent sphere) → (lowest local penalty, lowest budgeted local penalty).
    pub(super) memo: RefCell<HashMap<(usize, usize), (f64, f64)>>,
}

#[derive(Clone)]
struct Partial {
    m: Vec<u16>,
    taken: Vec<u64>,
    penalty: f64,
    /// The part of `penalty` that counts toward the budget.
    budgeted: f64,
    heuristic: f64,
}
impl PartialEq for Partial {
    fn eq(&self, o: &Self) -> bool {
        self.heuristic == o.heuristic
    }
}
impl Eq for Partial {}
impl PartialOrd for Partial {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Partial {
    fn cmp(&self, o: &Self) -> Ordering {
        o.heuristic.total_cmp(&self.heuristic) // smallest first
    }
}

/// Outcome of one search.
pub struct SearchResult {
    /// Sphere of every compressed joint, and the total penalty, if a full match was found.
    pub matched: Option<(Vec<usize>, f64)>,
    /// The compressed joint to drop: the one no explored parent placement could fit (if any), else the first
    /// one that was never matched.
    pub deepest: usize,
    /// Longest partial match popped from the queue.
    pub reached: usize,
    pub expansions: usize,
}

impl<'a> Problem<'a> {
    pub fn new(
        spheres: &'a [Sphere],
        adj: &'a [Vec<u32>],
        paths: &'a ShortestPaths,
        skel: &'a CompressedSkeleton,
        full_pos: &'a [V3],
    ) -> Self {
        let n = spheres.len();
        // Extremity spheres: no neighbour continues straight on past this one.
        let mut limb = Vec::new();
        for i in 0..n {
            let c = spheres[i].center;
            let rad = spheres[i].radius;
            let e = &adj[i];
            let is_limb = e.iter().any(|&e1| {
                let d1 = (c - spheres[e1 as usize].center).normalize();
                !e.iter().any(|&e2| {
                    rad <= 2.0 * spheres[e2 as usize].radius
                        && (spheres[e2 as usize].center - c).normalize().dot(&d1) > 0.8
                })
            });
            if is_limb {
                limb.push(i);
            }
        }
        let mut rads: Vec<f64> = spheres.iter().map(|s| s.radius).collect();
        rads.sort_by(|a, b| a.total_cmp(b));
        let cutoff = if rads.len() < 50 {
            0.0
        } else {
            rads[rads.len() - 50]
        };
        let fat: Vec<usize> = (0..n).filter(|&i| spheres[i].radius >= cutoff).collect();
        let all: Vec<usize> = (0..n).collect();
        let possibilities = (0..skel.len())
            .map(|i| {
                if skel.fat[i] {
                    fat.clone()
                } else if skel.degree[i] == 1 && !limb.is_empty() {
                    limb.clone()
                } else {
                    all.clone()
                }
            })
            .collect();
        let extent = crate::geom::bbox(&spheres.iter().map(|s| s.center).collect::<Vec<_>>())
            .map_or(1.0, |(lo, hi)| (hi - lo).max())
            .max(1e-12);
        Problem {
            spheres,
            adj,
            paths,
            skel,
            full_pos,
            possibilities,
            extent,
            w_pos: W_POS,
            prior_in_budget: false,
            w_anchor: 0.0,
            memo: RefCell::new(HashMap::new()),
        }
    }

    pub(super) fn c(&self, s: usize) -> V3 {
        self.spheres[s].center
    }
    pub(super) fn r(&self, s: usize) -> f64 {
        self.spheres[s].radius
    }

    /// Points of the chain of compressed joint `idx` placed along the graph path from `pm` to `next` by arc
    /// length (first = centre of `pm`).
    pub fn split_path(&self, idx: usize, next: usize, pm: usize) -> Vec<V3> {
        let fr = &self.skel.frac[idx];
        let mut pts = vec![self.c(pm); fr.len() + 1];
        let path = self.paths.path(pm, next);
        if path.len() < 2 {
            return pts;
        }
        let dist = self.paths.dist(pm, next);
        let mut so_far = 0.0;
        let mut k = 1;
        let mut s = 1;
        while k < pts.len() && s < path.len() {
            let (a, b) = (self.c(path[s - 1]), self.c(path[s]));
            let len = (b - a).norm();
            let target = fr[k - 1] * dist;
            if len + so_far + 1e-9 <= target {
                so_far += len;
                s += 1;
                continue;
            }
            let ratio = if len > 0.0 {
                ((target - so_far) / len).clamp(0.0, 1.0)
            } else {
                0.0
            };
            pts[k] = a + (b - a) * ratio;
            k += 1;
        }
        for p in pts.iter_mut().skip(k) {
            *p = self.c(next);
        }
        pts
    }

    /// Lower bounds of the cost of placing joint j given its parent's sphere: (total, budgeted).
    fn min_local(&self, m: &[u16], j: usize) -> (f64, f64) {
        let pm = m[self.skel.prev[j]] as usize;
        if let Some(v) = self.memo.borrow().get(&(j, pm)) {
            return *v;
        }
        let v = self.possibilities[j]
            .iter()
            .map(|&c| {
                let (t, f) = self.local_penalty2(m, c, j);
                (t, t - f)
            })
            .fold((f64::INFINITY, f64::INFINITY), |a, b| {
                (a.0.min(b.0), a.1.min(b.1))
            });
        self.memo.borrow_mut().insert((j, pm), v);
        v
    }

    /// A* over joint placements.
    ///
    /// `depth_bonus` is subtracted per matched joint from the queue priority: 0 is plain A* (optimal, but it
    /// explores every cheap shallow combination first); a small bonus goes deeper first among near-equal
    /// partial matches (weighted A*-style, no longer guaranteed optimal).
    pub fn search(
        &self,
        budget: f64,
        max_queue: usize,
        max_expansions: usize,
        depth_bonus: f64,
    ) -> SearchResult {
        let n = self.skel.len();
        let words = self.spheres.len().div_ceil(64);
        let mut heap = BinaryHeap::new();
        heap.push(Partial {
            m: Vec::new(),
            taken: vec![0; words],
            penalty: 0.0,
            budgeted: 0.0,
            heuristic: 0.0,
        });
        let mut deepest = 0;
        let mut expansions = 0;
        while let Some(cur) = heap.pop() {
            let idx = cur.m.len();
            deepest = deepest.max(idx);
            if idx == n {
                return SearchResult {
                    matched: Some((cur.m.iter().map(|&v| v as usize).collect(), cur.penalty)),
                    deepest: n,
                    reached: n,
                    expansions,
                };
            }
            expansions += 1;
            if expansions > max_expansions {
                break;
            }
            for &cand in &self.possibilities[idx] {
                let (extra, free) = self.penalty(&cur.m, &cur.taken, cand, idx);
                if cur.budgeted + extra - free >= budget {
                    continue;
                }
                let mut next = cur.clone();
                next.m.push(cand as u16);
                next.penalty += extra;
                next.budgeted += extra - free;
                if idx > 0 {
                    let pm = cur.m[self.skel.prev[idx]] as usize;
                    for v in self.paths.path(cand, pm) {
                        next.taken[v / 64] |= 1 << (v % 64);
                    }
                } else {
                    next.taken[cand / 64] |= 1 << (cand % 64);
                }
                let (mut h, mut hb) = (next.penalty, next.budgeted);
                for j in idx + 1..n {
                    if self.skel.prev[j] > idx {
                        continue;
                    }
                    let (t, b) = self.min_local(&next.m, j);
                    h += t;
                    hb += b;
                    if hb >= budget {
                        break;
                    }
                }
                if hb >= budget {
                    continue;
                }
                next.heuristic = h - depth_bonus * (idx + 1) as f64;
                heap.push(next);
            }
            if heap.len() > max_queue {
                let mut v = std::mem::take(&mut heap).into_sorted_vec();
                // into_sorted_vec is ascending by Ord, i.e. worst heuristic first.
                let drop = v.len() - max_queue * 3 / 4;
                v.drain(..drop);
                heap = BinaryHeap::from(v);
            }
        }
        // A joint that fits nowhere from any parent placement the search tried is the culprit.
        let mut best_local = vec![f64::INFINITY; n];
        let mut seen = vec![false; n];
        for (&(j, _), &(_, v)) in self.memo.borrow().iter() {
            seen[j] = true;
            best_local[j] = best_local[j].min(v);
        }
        let culprit = (0..n)
            .filter(|&j| seen[j] && best_local[j] >= budget)
            .min_by(|&a, &b| best_local[b].total_cmp(&best_local[a]).then(a.cmp(&b)));
        SearchResult {
            matched: None,
            deepest: culprit.unwrap_or(deepest),
            reached: deepest,
            expansions,
        }
    }

    /// Full-skeleton positions (indexed like `full_pos`; joints not in the compressed skeleton's chains keep
    /// NaN) of a compressed match, degree-2 joints reinserted by arc length along the graph paths.
    pub fn expand(&self, matched: &[usize]) -> Vec<V3> {
        let mut out = vec![V3::repeat(f64::NAN); self.full_pos.len()];
        out[self.skel.full[0]] = self.c(matched[0]);
        for i in 1..self.skel.len() {
            let pm = matched[self.skel.prev[i]];
            let pts = self.split_path(i, matched[i], pm);
            for (k, &j) in self.skel.chain[i].iter().enumerate() {
                out[j] = pts[k + 1];
            }
            out[self.skel.full[i]] = self.c(matched[i]);
        }
        out
    }
}

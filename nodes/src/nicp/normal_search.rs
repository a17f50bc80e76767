//! The normal-augmented closest point of a forward correspondence (`normal_search` κ): the frame point nearest to a
//! sample in position + κ·normal space, the one a 6-D kd-tree (f32) over `[p, κ·n]` finds, but searched in 3-D.
//!
//! kiddo splits its dimensions in turn, so a 6-D tree spends half of its splits on the normal dimensions, which are
//! short (|κ·n| ≤ κ) and separate the points little. A 6-D squared distance is the 3-D one plus the normal part,
//! so the 6-D nearest point lies within the 6-D distance of any point by position. The search:
//! 1. finds the nearest frame point by position (a 3-D tree over the same f32 coordinates) and its 6-D squared
//!    distance `u`, computed as the 6-D tree computes it (f32, summed in axis order, the position part first, so
//!    that no point's 6-D distance is below its 3-D one, rounding included);
//! 2. visits every frame point within `u` by position (a little more: [`TIE`]); the 6-D nearest point is among
//!    them. The radius is capped where the points are surely beyond the gate by position;
//! 3. answers with the best point visited when no other comes near it (relative [`TIE`]) and the visit was
//!    complete. The 6-D tree finds that same point: its pruning is exact up to rounding, far below [`TIE`];
//! 4. answers "beyond the gate" when every point the 6-D tree might return (the points near the best one and,
//!    when the radius was capped, every point not visited) is beyond the gate by position;
//! 5. otherwise asks the 6-D tree (built on first use), so that ties and near-ties are broken as before.

use std::sync::OnceLock;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::types::V3;

/// Relative margin within which two squared 6-D distances count as a near-tie that only the 6-D tree decides.
const TIE: f64 = 1e-4;

/// A frame's points prepared for the position + κ·normal search.
pub(super) struct NormalSearch {
    kappa: f64,
    /// `[p, κ·n]` in f32, the coordinates of the 6-D tree (f32 as before: the search was twice as fast as in
    /// f64; the distance of the answer is recomputed in f64).
    pts6: Vec<[f32; 6]>,
    /// The positions of `pts6`.
    tree3: ImmutableKdTree<f32, 3>,
    /// The 6-D tree, for near-ties (None only if it cannot be built, which the 3-D tree's success rules out).
    tree6: OnceLock<Option<ImmutableKdTree<f32, 6>>>,
}

impl NormalSearch {
    /// The search over `points` with (unit or zero) `normals`, scaled by `kappa` > 0.
    pub(super) fn new(
        points: &[V3],
        normals: &[V3],
        kappa: f64,
    ) -> Result<Self, kiddo::kd_tree::ConstructionError> {
        let pts6: Vec<[f32; 6]> = points
            .iter()
            .zip(normals)
            .map(|(p, n)| {
                let n = n.try_normalize(1e-12).unwrap_or_else(V3::zeros) * kappa;
                [p.x, p.y, p.z, n.x, n.y, n.z].map(|c| c as f32)
            })
            .collect();
        let pts3: Vec<[f32; 3]> = pts6.iter().map(|c| [c[0], c[1], c[2]]).collect();
        Ok(NormalSearch {
            kappa,
            tree3: ImmutableKdTree::new_from_slice(&pts3)?,
            pts6,
            tree6: OnceLock::new(),
        })
    }

    /// The point the 6-D tree returns for `p` with normal `n`, with its distance by position (f64), or None when
    /// that distance exceeds `gate`.
    pub(super) fn nearest(&self, points: &[V3], p: &V3, n: &V3, gate: f64) -> Option<(usize, f64)> {
        let k = self.kappa;
        let q = [p.x, p.y, p.z, k * n.x, k * n.y, k * n.z].map(|c| c as f32);
        let q3 = [q[0], q[1], q[2]];
        let gated = |i: usize| {
            let d = (points[i] - p).norm();
            if d > gate {
                None
            } else {
                Some((i, d))
            }
        };
        // An f32 squared distance by position above `g` is, in f64, surely beyond the gate (the f32 rounding of
        // the coordinates is below 1e-6 of the query's distance from the origin and of the distance itself).
        let g = ((gate + 1e-6 * p.norm()) / (1.0 - 1e-6)).powi(2);
        // 1. (The 3-D tree's pruning is exact up to rounding: no point is nearer than `d0` by much.)
        let r0 = self
            .tree3
            .query(&q3)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        let d0 = r0.distance as f64;
        if d0 * (1.0 - TIE) > g {
            return None;
        }
        let u = dist6(&self.pts6[r0.item as usize], &q) as f64;
        if !u.is_finite() {
            return gated(self.nearest6(&q));
        }
        // 2. Every point not visited is farther than `reach` by position (up to the tree's rounding): farther in
        // 6-D than the best point (≤ u) beyond its tie margin, or surely beyond the gate when capped.
        let capped = u * (1.0 + TIE) > g;
        let reach = if capped { g } else { u * (1.0 + TIE) };
        let mut seen: Vec<(u32, f32)> = Vec::new();
        self.tree3
            .query(&q3)
            .within::<SquaredEuclidean<f32>>((reach / (1.0 - TIE)) as f32)
            .unsorted()
            .visit(|r| seen.push((r.item, dist6(&self.pts6[r.item as usize], &q))));
        let best = seen.iter().map(|c| c.1).fold(f32::INFINITY, f32::min) as f64;
        let lim = best * (1.0 + TIE);
        let mut near = seen
            .iter()
            .filter(|c| c.1 as f64 <= lim)
            .map(|c| c.0 as usize);
        // 3. The visit holds every point within the best one's tie margin.
        let complete = reach >= lim;
        if complete {
            let mut two = near.clone();
            if let (Some(i), None) = (two.next(), two.next()) {
                return gated(i);
            }
        }
        // 4. Every point the 6-D tree might return is beyond the gate: so is the one it returns.
        if (complete || capped) && near.all(|i| gated(i).is_none()) {
            return None;
        }
        // 5.
        gated(self.nearest6(&q))
    }

    /// The 6-D tree's answer.
    fn nearest6(&self, q: &[f32; 6]) -> usize {
        let tree = self
            .tree6
            .get_or_init(|| ImmutableKdTree::new_from_slice(&self.pts6).ok());
        match tree {
            Some(t) => {
                t.query(q)
                    .nearest_one::<SquaredEuclidean<f32>>()
                    .execute()
                    .item as usize
            }
            None => (0..self.pts6.len())
                .min_by(|&a, &b| dist6(&self.pts6[a], q).total_cmp(&dist6(&self.pts6[b], q)))
                .unwrap_or(0),
        }
    }
}

/// The squared 6-D distance as kiddo's `SquaredEuclidean<f32>` sums it: component by component, in axis order.
fn dist6(a: &[f32; 6], q: &[f32; 6]) -> f32 {
    let mut d = 0.0f32;
    for (a, q) in a.iter().zip(q) {
        let e = a - q;
        d += e * e;
    }
    d
}

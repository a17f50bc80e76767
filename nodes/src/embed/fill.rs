//! Step 3b of [`super::embed`] (`fill_dropped`, not in Pinocchio or Transfer4D): the joints a partial match left
//! out are put back.
//!
//! The A* search drops a joint mostly because it runs out of expansions, not because the target has no place
//! for the limb (docs/quality.md, "Embed v14"). So each dropped joint whose parent is placed goes, parents
//! first, to its parent's placed position plus its bone in the given (oriented, scaled) skeleton. That position
//! is kept when it is inside the target and *free*; otherwise the joint moves to the nearest free medial sample.
//! A point is taken when it lies within 1.5 × its depth (distance to the surface, at least one cell) of a placed
//! bone that is not on the joint's own chain: not a bone ending at one of its ancestors, nor a bone leaving its
//! parent. Inside another limb that bone is the limb's own, at about the limb's radius or less; in a free limb
//! of the same thickness the nearest other bone is at least a limb's width away. A joint with no free place
//! stays out, with its subtree. A moved joint also keeps at least half its bone's length from its parent, so no
//! bone collapses onto one sample.

use super::distance_field::DistanceField;
use super::spheres::Sphere;
use crate::types::V3;

/// Distance from `p` to the segment a–b.
fn segment_distance(p: &V3, a: &V3, b: &V3) -> f64 {
    let ab = b - a;
    let l2 = ab.norm_squared();
    let t = if l2 > 0.0 {
        ((p - a).dot(&ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).norm()
}

/// Joints placed so far and the bones between them.
pub(super) struct Placed<'a> {
    pub parents: &'a [Option<u32>],
    pub active: &'a mut [bool],
    pub embedded: &'a mut [V3],
}

impl Placed<'_> {
    /// The placed bones off `j`'s chain (see the module docs): not ending at one of its ancestors, not leaving
    /// its parent.
    fn other_bones(&self, j: usize) -> Vec<(V3, V3)> {
        let parent = self.parents[j].map(|q| q as usize);
        let mut chain = vec![false; self.parents.len()];
        let mut a = parent;
        while let Some(k) = a {
            if chain[k] {
                break;
            }
            chain[k] = true;
            a = self.parents[k].map(|q| q as usize);
        }
        self.parents
            .iter()
            .enumerate()
            .filter_map(|(k, par)| {
                let a = par.map(|q| q as usize)?;
                (self.active[k] && self.active[a] && !chain[k] && Some(a) != parent)
                    .then(|| (self.embedded[a], self.embedded[k]))
            })
            .collect()
    }
}

/// True when `y` (at `depth` inside the target) lies in the region of one of `bones`.
fn taken(bones: &[(V3, V3)], y: &V3, depth: f64) -> bool {
    let reach = 1.5 * depth;
    bones.iter().any(|(a, b)| segment_distance(y, a, b) < reach)
}

/// Puts back the dropped joints of `placed` whose parent is placed (parents first), at `given` offsets from their
/// parents, moved to the nearest free medial sample when outside the target or in another limb. Returns how many
/// joints were put back.
pub(super) fn fill_dropped(
    placed: &mut Placed,
    given: &[V3],
    df: &DistanceField,
    medial: &[Sphere],
) -> usize {
    let n = placed.parents.len();
    if placed.embedded.len() != n
        || placed.active.len() != n
        || given.len() != n
        || medial.is_empty()
    {
        return 0;
    }
    let depth = |y: &V3| df.eval(y).max(df.h);
    let mut stuck = vec![false; n];
    let mut filled = 0;
    loop {
        let mut changed = false;
        for j in 0..n {
            let Some(pp) = placed.parents[j].map(|q| q as usize) else {
                continue;
            };
            if placed.active[j] || stuck[j] || !placed.active[pp] {
                continue;
            }
            let from = placed.embedded[pp];
            let x = from + (given[j] - given[pp]);
            // A moved joint keeps at least half its bone's length from its parent (no collapsed bones).
            let min2 = 0.25 * (given[j] - given[pp]).norm_squared();
            let others = placed.other_bones(j);
            let dx = df.eval(&x);
            let keep = dx >= 0.1 * df.h && !taken(&others, &x, dx.max(df.h));
            let at = if keep {
                Some(x)
            } else {
                medial
                    .iter()
                    .map(|m| m.center)
                    .filter(|c| (c - from).norm_squared() >= min2 && !taken(&others, c, depth(c)))
                    .min_by(|a, b| (a - x).norm_squared().total_cmp(&(b - x).norm_squared()))
            };
            match at {
                Some(y) => {
                    placed.embedded[j] = y;
                    placed.active[j] = true;
                    filled += 1;
                    changed = true;
                }
                None => stuck[j] = true,
            }
        }
        if !changed {
            break;
        }
    }
    filled
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_distance_is_to_the_nearest_point() {
        let (a, b) = (V3::zeros(), V3::new(2.0, 0.0, 0.0));
        assert!((segment_distance(&V3::new(1.0, 1.0, 0.0), &a, &b) - 1.0).abs() < 1e-12);
        assert!((segment_distance(&V3::new(-3.0, 4.0, 0.0), &a, &b) - 5.0).abs() < 1e-12);
        assert!((segment_distance(&V3::new(5.0, 0.0, 4.0), &a, &b) - 5.0).abs() < 1e-12);
        assert!((segment_distance(&V3::new(1.0, 2.0, 0.0), &a, &a) - 5f64.sqrt()).abs() < 1e-12);
    }

    /// A point beside another limb's bone is taken; the same point is free for that limb's own chain and for a
    /// sibling's first bone, and a point a limb's width away is free.
    #[test]
    fn another_limbs_region_is_taken() {
        // 0 root, 1 and 2 hips (children of 0), 3 below 1 (a placed leg), 4 below 2 (to be filled).
        let parents = [None, Some(0), Some(0), Some(1), Some(2)];
        let mut active = [true, true, true, true, false];
        let mut embedded = [
            V3::new(0.0, 1.0, 0.0),
            V3::new(-0.2, 1.0, 0.0),
            V3::new(0.2, 1.0, 0.0),
            V3::new(-0.2, 0.0, 0.0),
            V3::zeros(),
        ];
        let placed = Placed {
            parents: &parents,
            active: &mut active,
            embedded: &mut embedded,
        };
        let in_leg = V3::new(-0.2, 0.5, 0.0);
        assert!(
            taken(&placed.other_bones(4), &in_leg, 0.08),
            "inside leg 1→3"
        );
        assert!(
            !taken(&placed.other_bones(4), &V3::new(0.2, 0.5, 0.0), 0.08),
            "a leg's width away"
        );
        // For joint 3 itself the bone 1→3 is its own (it leaves its parent).
        assert!(!taken(&placed.other_bones(3), &in_leg, 0.08));
        // Bone 0→1 leaves the root, the parent of hip 2: free for joint 2, taken for joint 4 (not its chain).
        let near_hip = V3::new(-0.1, 1.0, 0.0);
        // (0.1 from the leg's bone 1→3: free at depth 0.05, reach 0.075.)
        assert!(!taken(&placed.other_bones(2), &near_hip, 0.05));
        assert!(taken(&placed.other_bones(4), &near_hip, 0.05));
    }
}

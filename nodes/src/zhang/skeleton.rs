//! Steps 6 and 7 of [`super::zhang_skeleton`]: joints from the cluster tree ([`skeleton_from_cluster_tree`]) and
//! the weights softened near cluster boundaries.

use t4d_runtime::prelude::*;

use crate::skeleton::nearest_points;
use crate::ssdr::transforms::Rt;
use crate::ssdr::weights::normalise;
use crate::types::{MotionSkeleton, SparseWeights, V3};

/// Weight of the prior in [`joint_between`], relative to the mean squared relative rotation.
pub const JOINT_REG: f64 = 0.01;

/// Least-squares point moving rigidly with both transforms (see module docs), and its motion.
pub fn joint_between(ta: &[Rt], tb: &[Rt], prior: &V3, reg: f64) -> (V3, Vec<V3>) {
    let mut a = nalgebra::Matrix3::<f64>::zeros();
    let mut b = V3::zeros();
    for (x, y) in ta.iter().zip(tb) {
        let dr = x.r - y.r;
        let dt = x.t - y.t;
        a += dr.transpose() * dr;
        b -= dr.transpose() * dt;
    }
    let lambda = reg * a.trace() / 3.0 + 1e-12 * ta.len() as f64;
    a += nalgebra::Matrix3::identity() * lambda;
    b += lambda * prior;
    let p = a.lu().solve(&b).unwrap_or(*prior);
    let motion = ta
        .iter()
        .zip(tb)
        .map(|(x, y)| 0.5 * (x.apply(&p) + y.apply(&p)))
        .collect();
    (p, motion)
}

/// Build a [`MotionSkeleton`] from clusters arranged in a tree (see module docs, step 6).
///
/// `cluster_parent[c]`: parent cluster (None for the root); `transforms[t][c]`; `weights` over clusters;
/// `adj`: vertex neighbour graph (for boundary centroids).
pub fn skeleton_from_cluster_tree(
    rest: &[V3],
    transforms: &[Vec<Rt>],
    labels: &[u32],
    cluster_parent: &[Option<u32>],
    weights: &SparseWeights,
    adj: &[Vec<u32>],
    fps: f64,
) -> Result<MotionSkeleton, NodeError> {
    let k = cluster_parent.len();
    let nf = transforms.len();
    let root = cluster_parent
        .iter()
        .position(|p| p.is_none())
        .ok_or_else(|| NodeError::Other("cluster tree has no root".into()))?;
    let order = crate::geom::topological_joints(cluster_parent)
        .ok_or_else(|| NodeError::Other("cluster parents are not a tree".into()))?;
    let tree = ClusterTree {
        rest,
        transforms,
        labels,
        cluster_parent,
        adj,
        members: cluster_members(labels, k),
    };
    let cj = tree.joints(root, &order)?;
    if cj.joints.len() < 2 {
        return Err(NodeError::invalid("the clustering produced no bone"));
    }
    let (bones, bone_cluster, rep) = cluster_bones(&cj, cluster_parent, &order);
    let bone_transforms = (0..nf)
        .map(|t| {
            bone_cluster
                .iter()
                .map(|&c| transforms[t][c.min(k - 1)].to_iso())
                .collect()
        })
        .collect();
    let weights = bone_weights(weights, &rep);
    let joint_positions = (0..nf)
        .map(|t| cj.motion.iter().map(|m| m[t]).collect())
        .collect();
    Ok(MotionSkeleton {
        joints: cj.joints,
        parents: cj.parents,
        bones,
        joint_positions,
        bone_transforms,
        weights,
        rest_vertices: rest.to_vec(),
        fps,
    })
}

/// The vertices of each of `k` clusters (labels ≥ k are left out).
pub(super) fn cluster_members(labels: &[u32], k: usize) -> Vec<Vec<usize>> {
    let mut members = vec![Vec::new(); k];
    for (i, &l) in labels.iter().enumerate() {
        if (l as usize) < k {
            members[l as usize].push(i);
        }
    }
    members
}

/// The inputs of [`skeleton_from_cluster_tree`] that its step-6 joint placement reads.
pub(super) struct ClusterTree<'a> {
    pub(super) rest: &'a [V3],
    pub(super) transforms: &'a [Vec<Rt>],
    pub(super) labels: &'a [u32],
    pub(super) cluster_parent: &'a [Option<u32>],
    pub(super) adj: &'a [Vec<u32>],
    pub(super) members: Vec<Vec<usize>>,
}

/// Step 6's joints: positions, per-frame motion, parents, and the entry joint of every cluster
/// (`u32::MAX`: none).
pub(super) struct ClusterJoints {
    pub(super) joints: Vec<V3>,
    pub(super) motion: Vec<Vec<V3>>,
    pub(super) parents: Vec<Option<u32>>,
    pub(super) entry: Vec<u32>,
}

impl ClusterTree<'_> {
    pub(super) fn centroid(&self, c: usize) -> V3 {
        let members = &self.members;
        if members[c].is_empty() {
            V3::zeros()
        } else {
            members[c].iter().map(|&i| self.rest[i]).sum::<V3>() / members[c].len() as f64
        }
    }

    pub(super) fn series(&self, c: usize) -> Vec<Rt> {
        self.transforms.iter().map(|f| f[c]).collect()
    }

    /// Step 6: the root cluster's centroid, the joint of every tree edge (in topological `order`), and a virtual
    /// end joint for every leaf cluster (and a lone root) at its vertex farthest from its entry joint.
    pub(super) fn joints(&self, root: usize, order: &[usize]) -> Result<ClusterJoints, NodeError> {
        let (rest, transforms) = (self.rest, self.transforms);
        let k = self.cluster_parent.len();
        let mut cj = ClusterJoints {
            joints: Vec::new(),
            motion: Vec::new(),
            parents: Vec::new(),
            entry: vec![u32::MAX; k],
        };
        let mut children = vec![Vec::new(); k];
        for (c, p) in self.cluster_parent.iter().enumerate() {
            if let Some(p) = p {
                children[*p as usize].push(c);
            }
        }
        // Root joint.
        let c0 = self.centroid(root);
        cj.joints.push(c0);
        cj.motion
            .push(transforms.iter().map(|f| f[root].apply(&c0)).collect());
        cj.parents.push(None);
        cj.entry[root] = 0;
        for &c in order {
            let Some(p) = self.cluster_parent[c] else {
                continue;
            };
            let p = p as usize;
            let prior = self.boundary_prior(p, c)?;
            let (pos, m) = joint_between(&self.series(p), &self.series(c), &prior, JOINT_REG);
            cj.joints.push(pos);
            cj.motion.push(m);
            cj.parents.push(Some(cj.entry[p]));
            cj.entry[c] = (cj.joints.len() - 1) as u32;
        }
        // Virtual end joints of leaf clusters (and of a lone root).
        for c in 0..k {
            let members = &self.members[c];
            if !children[c].is_empty() || members.is_empty() {
                continue;
            }
            let e = cj.joints[cj.entry[c] as usize];
            let Some(&far) = members
                .iter()
                .max_by(|&&a, &&b| (rest[a] - e).norm().total_cmp(&(rest[b] - e).norm()))
            else {
                continue;
            };
            let v = rest[far];
            cj.joints.push(v);
            cj.motion
                .push(transforms.iter().map(|f| f[c].apply(&v)).collect());
            cj.parents.push(Some(cj.entry[c]));
        }
        Ok(cj)
    }

    /// Step 6: the prior c of the joint between parent cluster `p` and child `c`: the centroid of their boundary
    /// vertices, or, when they do not touch, the midpoint of their closest vertex pair.
    pub(super) fn boundary_prior(&self, p: usize, c: usize) -> Result<V3, NodeError> {
        let (rest, labels, members) = (self.rest, self.labels, &self.members);
        let mut bsum = V3::zeros();
        let mut bn = 0usize;
        for &i in members[c].iter().chain(&members[p]) {
            let other = if labels[i] as usize == c { p } else { c };
            if self.adj[i]
                .iter()
                .any(|&j| labels[j as usize] as usize == other)
            {
                bsum += rest[i];
                bn += 1;
            }
        }
        Ok(if bn > 0 {
            bsum / bn as f64
        } else {
            // Not touching: midpoint of the closest vertex pair.
            let near = nearest_points(
                &members[p].iter().map(|&i| rest[i]).collect::<Vec<_>>(),
                &members[c].iter().map(|&i| rest[i]).collect::<Vec<_>>(),
                1,
            )?;
            let mut best: Option<(f64, V3)> = None;
            for (a, n) in members[c].iter().zip(&near) {
                if let Some(&b) = n.first() {
                    let q = rest[members[p][b as usize]];
                    let d = (rest[*a] - q).norm();
                    if best.is_none_or(|x| d < x.0) {
                        best = Some((d, 0.5 * (rest[*a] + q)));
                    }
                }
            }
            best.map_or(0.5 * (self.centroid(p) + self.centroid(c)), |b| b.1)
        })
    }
}

/// Step 6's bones: one per non-root joint, owned by the cluster its parent joint is the entry of; and per
/// cluster the bone that carries its motion (a cluster without a bone hands it to its parent's bone).
pub(super) fn cluster_bones(
    cj: &ClusterJoints,
    cluster_parent: &[Option<u32>],
    order: &[usize],
) -> (Vec<[u32; 2]>, Vec<usize>, Vec<u32>) {
    let k = cluster_parent.len();
    let (joints, parents, entry) = (&cj.joints, &cj.parents, &cj.entry);
    // Owner cluster of every joint: the cluster it is the entry of (root joint → root cluster).
    let mut owner = vec![usize::MAX; joints.len()];
    for c in 0..k {
        if entry[c] != u32::MAX {
            owner[entry[c] as usize] = c;
        }
    }
    let mut bones = Vec::new();
    let mut bone_cluster = Vec::new();
    #[allow(clippy::needless_range_loop)]
    // j is the joint id stored in the bones, not only an index
    for j in 0..joints.len() {
        if let Some(p) = parents[j] {
            bones.push([p, j as u32]);
            bone_cluster.push(owner[p as usize]);
        }
    }
    let mut rep = vec![u32::MAX; k];
    for (b, &c) in bone_cluster.iter().enumerate() {
        if c < k && rep[c] == u32::MAX {
            rep[c] = b as u32;
        }
    }
    // A cluster without a bone (empty) hands its weight to its parent's bone.
    for &c in order {
        if rep[c] == u32::MAX {
            rep[c] = cluster_parent[c].map_or(0, |p| rep[p as usize]);
        }
    }
    (bones, bone_cluster, rep)
}

/// Step 7: weights over clusters mapped to the bones `rep` that carry the clusters' motion, ≤ 4, normalised.
pub(super) fn bone_weights(weights: &SparseWeights, rep: &[u32]) -> SparseWeights {
    weights
        .iter()
        .map(|w| {
            let mut out: Vec<(u32, f64)> = Vec::new();
            for &(c, x) in w {
                let b = rep.get(c as usize).copied().unwrap_or(0);
                match out.iter_mut().find(|e| e.0 == b) {
                    Some(e) => e.1 += x,
                    None => out.push((b, x)),
                }
            }
            out.sort_by(|a, b| b.1.total_cmp(&a.1));
            out.truncate(4);
            normalise(&mut out);
            if out.is_empty() {
                out.push((0, 1.0));
            }
            out
        })
        .collect()
}

/// Step 7: each vertex's label histogram over its 8 nearest neighbours (self included), restricted to its own
/// cluster and the clusters adjacent to it in the tree `parent`, ≤ 4, normalised.
pub(super) fn boundary_weights(
    rest: &[V3],
    labels: &[u32],
    parent: &[Option<u32>],
) -> Result<SparseWeights, NodeError> {
    let n = rest.len();
    let tree_adj =
        |a: u32, b: u32| a == b || parent[a as usize] == Some(b) || parent[b as usize] == Some(a);
    let near8 = nearest_points(rest, rest, 8.min(n))?;
    Ok((0..n)
        .map(|i| {
            let own = labels[i];
            let mut h: Vec<(u32, f64)> = Vec::new();
            for &q in &near8[i] {
                let l = labels[q as usize];
                if !tree_adj(own, l) {
                    continue;
                }
                match h.iter_mut().find(|v| v.0 == l) {
                    Some(v) => v.1 += 1.0,
                    None => h.push((l, 1.0)),
                }
            }
            if h.is_empty() {
                h.push((own, 1.0));
            }
            h.sort_by(|a, b| b.1.total_cmp(&a.1));
            h.truncate(4);
            normalise(&mut h);
            h
        })
        .collect())
}

//! Generic helpers of the skeletonizers (Transfer4D Sec. 4.2–4.3: `split_bones`, `ssdr`; the Zhang and Le
//! baselines) and of `embed`, with no paper equation of their own: trajectory checks, nearest-neighbour queries,
//! the symmetric k-nearest-neighbour graph with its components joined (SSDR's smoothness graph), the model size,
//! tree orientation and the invariants of a [`MotionSkeleton`].

use std::num::NonZero;

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::types::{MotionSkeleton, Trajectory, V3};

/// Check a trajectory: at least one frame, every frame with `n` finite positions (`n = 0`: take frame 0's size).
pub fn check_trajectory(traj: &Trajectory, n: usize, who: &str) -> Result<usize, NodeError> {
    let frames = &traj.positions;
    if frames.is_empty() {
        return Err(NodeError::invalid(format!(
            "{who}: input `trajectory` has no frames"
        )));
    }
    let n = if n == 0 { frames[0].len() } else { n };
    if n == 0 {
        return Err(NodeError::invalid(format!(
            "{who}: input `trajectory` has no vertices"
        )));
    }
    for (t, f) in frames.iter().enumerate() {
        if f.len() != n {
            return Err(NodeError::invalid(format!(
                "{who}: trajectory frame {t} has {} vertices, expected {n}",
                f.len()
            )));
        }
        if f.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(NodeError::invalid(format!(
                "{who}: trajectory frame {t} has a non-finite position"
            )));
        }
    }
    Ok(n)
}

pub(crate) fn kd_tree(points: &[V3]) -> Result<kiddo::ImmutableKdTree<f64, 3>, NodeError> {
    let pts: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
    kiddo::ImmutableKdTree::<f64, 3>::new_from_slice(&pts)
        .map_err(|e| NodeError::Other(format!("kd-tree construction failed: {e}")))
}

pub(crate) fn nearest_n(
    tree: &kiddo::ImmutableKdTree<f64, 3>,
    p: &V3,
    k: usize,
) -> Vec<(u32, f64)> {
    let Some(k) = NonZero::new(k.max(1)) else {
        return Vec::new();
    };
    tree.query(&[p.x, p.y, p.z])
        .nearest_n::<kiddo::SquaredEuclidean<f64>>(k)
        .execute()
        .into_iter()
        .map(|r| (r.item, r.distance))
        .collect()
}

/// The `k` nearest points (indices) of each query point among `points`.
pub fn nearest_points(points: &[V3], queries: &[V3], k: usize) -> Result<Vec<Vec<u32>>, NodeError> {
    if points.is_empty() {
        return Ok(vec![Vec::new(); queries.len()]);
    }
    let tree = kd_tree(points)?;
    Ok(queries
        .par_iter()
        .map(|q| nearest_n(&tree, q, k).into_iter().map(|r| r.0).collect())
        .collect())
}

/// Symmetric k-nearest-neighbour graph of `points` whose connected components are then joined by nearest-vertex
/// edges (Borůvka rounds), so that the graph is connected. Adjacency lists are sorted.
pub fn knn_graph(points: &[V3], k: usize) -> Result<Vec<Vec<u32>>, NodeError> {
    let n = points.len();
    let mut adj = vec![Vec::new(); n];
    if n < 2 {
        return Ok(adj);
    }
    let tree = kd_tree(points)?;
    let nn: Vec<Vec<(u32, f64)>> = points
        .par_iter()
        .map(|p| nearest_n(&tree, p, (k + 1).min(n)))
        .collect();
    for (i, list) in nn.iter().enumerate() {
        for &(j, _) in list {
            if j as usize != i {
                adj[i].push(j);
                adj[j as usize].push(i as u32);
            }
        }
    }
    for a in &mut adj {
        a.sort_unstable();
        a.dedup();
    }
    join_components(points, &mut adj)?;
    Ok(adj)
}

/// Connected components of an adjacency-list graph: (component per vertex, count).
pub fn graph_components(adj: &[Vec<u32>]) -> (Vec<u32>, usize) {
    let n = adj.len();
    let mut comp = vec![u32::MAX; n];
    let mut count = 0u32;
    let mut stack = Vec::new();
    for s in 0..n {
        if comp[s] != u32::MAX {
            continue;
        }
        comp[s] = count;
        stack.push(s);
        while let Some(x) = stack.pop() {
            for &y in &adj[x] {
                if comp[y as usize] == u32::MAX {
                    comp[y as usize] = count;
                    stack.push(y as usize);
                }
            }
        }
        count += 1;
    }
    (comp, count as usize)
}

/// Add nearest-vertex edges between components until the graph is connected.
pub fn join_components(points: &[V3], adj: &mut [Vec<u32>]) -> Result<(), NodeError> {
    loop {
        let (comp, count) = graph_components(adj);
        if count <= 1 {
            return Ok(());
        }
        let mut members = vec![Vec::new(); count];
        for (i, c) in comp.iter().enumerate() {
            members[*c as usize].push(i as u32);
        }
        // For every component, the closest vertex pair to any other component.
        let links: Vec<Option<(u32, u32)>> = members
            .par_iter()
            .enumerate()
            .map(|(c, mine)| {
                let others: Vec<u32> = (0..points.len() as u32)
                    .filter(|&i| comp[i as usize] as usize != c)
                    .collect();
                let pts: Vec<V3> = others.iter().map(|&i| points[i as usize]).collect();
                let tree = kd_tree(&pts).ok()?;
                let mut best: Option<(f64, u32, u32)> = None;
                for &a in mine {
                    if let Some(&(b, d)) = nearest_n(&tree, &points[a as usize], 1).first() {
                        if best.is_none_or(|x| d < x.0) {
                            best = Some((d, a, others[b as usize]));
                        }
                    }
                }
                best.map(|b| (b.1, b.2))
            })
            .collect();
        let mut added = false;
        for (a, b) in links.into_iter().flatten() {
            if !adj[a as usize].contains(&b) {
                adj[a as usize].push(b);
                adj[b as usize].push(a);
                added = true;
            }
        }
        if !added {
            return Err(NodeError::Other(
                "could not join the components of the neighbour graph".into(),
            ));
        }
    }
}

/// RMS distance of the rest vertices to their centroid (Dem Bones' model size).
pub fn model_size(rest: &[V3]) -> f64 {
    if rest.is_empty() {
        return 0.0;
    }
    let c = rest.iter().sum::<V3>() / rest.len() as f64;
    (rest.iter().map(|p| (p - c).norm_squared()).sum::<f64>() / rest.len() as f64).sqrt()
}

// ---------------------------------------------------------------------------------------------------------------
// Tree helpers.

/// A rooted tree: (parent per joint, edges as [parent, child]).
pub type OrientedTree = (Vec<Option<u32>>, Vec<[u32; 2]>);

/// Orient an undirected edge list as a tree rooted at `root`: (parents, edges as [parent, child] in the input
/// order). `None` if the edges do not form a spanning tree of `n` joints.
pub fn orient_tree(n: usize, edges: &[[u32; 2]], root: usize) -> Option<OrientedTree> {
    if root >= n || edges.len() + 1 != n {
        return None;
    }
    let mut inc = vec![Vec::new(); n];
    for (e, &[a, b]) in edges.iter().enumerate() {
        if a as usize >= n || b as usize >= n || a == b {
            return None;
        }
        inc[a as usize].push(e);
        inc[b as usize].push(e);
    }
    let mut parents = vec![None; n];
    let mut seen = vec![false; n];
    let mut out = edges.to_vec();
    seen[root] = true;
    let mut stack = vec![root];
    while let Some(x) = stack.pop() {
        for &e in &inc[x] {
            let [a, b] = edges[e];
            let y = if a as usize == x { b } else { a } as usize;
            if seen[y] {
                continue;
            }
            seen[y] = true;
            parents[y] = Some(x as u32);
            out[e] = [x as u32, y as u32];
            stack.push(y);
        }
    }
    seen.iter().all(|s| *s).then_some((parents, out))
}

/// A broken invariant of a [`MotionSkeleton`] ([`validate_skeleton`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SkeletonError {
    #[error("no joints")]
    NoJoints,
    #[error("parents size")]
    ParentsSize,
    #[error("not exactly one root")]
    Roots,
    #[error("parents are not a tree")]
    NotATree,
    #[error("{bones} bones for {joints} joints")]
    BoneCount { bones: usize, joints: usize },
    #[error("bone [{parent}, {child}] is not parent→child")]
    NotParentChild { parent: u32, child: u32 },
    #[error("frame counts")]
    FrameCounts,
    #[error("per-frame sizes")]
    PerFrameSizes,
    #[error("weights size")]
    WeightsSize,
    #[error("bad weights at vertex {vertex}: {weights:?}")]
    BadWeights {
        vertex: usize,
        weights: Vec<(u32, f64)>,
    },
}

/// Check the invariants of a [`MotionSkeleton`]: one root, parents acyclic, every joint reachable, one bone per
/// non-root joint ([parent, child]), per-frame sizes, weights (≤ 4, ≥ 0, sum 1, valid bones).
#[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(x >= 0.0)` also rejects NaN weights
pub fn validate_skeleton(s: &MotionSkeleton) -> Result<(), SkeletonError> {
    let nj = s.joints.len();
    if nj == 0 {
        return Err(SkeletonError::NoJoints);
    }
    if s.parents.len() != nj {
        return Err(SkeletonError::ParentsSize);
    }
    if s.parents.iter().filter(|p| p.is_none()).count() != 1 {
        return Err(SkeletonError::Roots);
    }
    if crate::geom::topological_joints(&s.parents).is_none() {
        return Err(SkeletonError::NotATree);
    }
    if s.bones.len() != nj - 1 {
        return Err(SkeletonError::BoneCount {
            bones: s.bones.len(),
            joints: nj,
        });
    }
    for &[p, c] in &s.bones {
        if s.parents.get(c as usize).copied().flatten() != Some(p) {
            return Err(SkeletonError::NotParentChild {
                parent: p,
                child: c,
            });
        }
    }
    let t = s.joint_positions.len();
    if s.bone_transforms.len() != t || t == 0 {
        return Err(SkeletonError::FrameCounts);
    }
    if s.joint_positions.iter().any(|f| f.len() != nj)
        || s.bone_transforms.iter().any(|f| f.len() != s.bones.len())
    {
        return Err(SkeletonError::PerFrameSizes);
    }
    if s.weights.len() != s.rest_vertices.len() {
        return Err(SkeletonError::WeightsSize);
    }
    for (i, w) in s.weights.iter().enumerate() {
        let sum: f64 = w.iter().map(|x| x.1).sum();
        if w.is_empty()
            || w.len() > 4
            || (sum - 1.0).abs() > 1e-6
            || w.iter()
                .any(|&(b, x)| b as usize >= s.bones.len() || !(x >= 0.0))
            || w.windows(2).any(|p| p[0].1 < p[1].1)
        {
            return Err(SkeletonError::BadWeights {
                vertex: i,
                weights: w.clone(),
            });
        }
    }
    Ok(())
}

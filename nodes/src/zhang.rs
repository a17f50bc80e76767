//! Baseline: unsupervised skeleton extraction by spectral clustering of vertex trajectories (Zhang et al. 2013,
//! "Unsupervised skeleton extraction and motion capture from 3D deformable matching"), as re-implemented for the
//! Transfer4D comparison (`Code/BaselineZhangetal/spectral_clustering.py`).
//!
//! 1. Farthest-point sample ≤ `samples` vertices; build their symmetric k-NN graph at rest (components joined).
//! 2. Affinity of an edge (a, b): exp(−σ_ab / (s · σ̄)), σ_ab the temporal standard deviation of ‖x_a^t − x_b^t‖
//!    (pairs on one rigid part keep their distance), σ̄ its mean over the edges, s = `affinity_scale`.
//! 3. Normalised Laplacian I − D^{-1/2} A D^{-1/2}; its `clusters` smallest eigenvectors (nalgebra symmetric
//!    eigen-decomposition of the dense sample Laplacian), rows normalised (Ng–Jordan–Weiss); k-means with
//!    deterministic farthest-first seeding.
//! 4. Every vertex takes the majority label of its 5 nearest samples; clusters are split into connected pieces of
//!    the vertex k-NN graph and pieces under 1 % of the vertices are merged into their most connected neighbour.
//! 5. Per-cluster rigid motion by per-frame Kabsch; the cluster graph is the minimum spanning tree (petgraph) of
//!    the inter-cluster distance max_t min_{a∈i, b∈j} ‖x_a^t − x_b^t‖ (the paper's code), rooted at the cluster
//!    whose centroid is nearest the vertex centroid.
//! 6. Joints ([`skeleton_from_cluster_tree`]): the root cluster's centroid; for every tree edge the least-squares
//!    point that moves rigidly with both clusters (min Σ_t ‖(R_a − R_b) p + t_a − t_b‖² + λ‖p − c‖², c the
//!    centroid of the clusters' boundary vertices, λ = 0.01 · mean ‖R_a − R_b‖²_F / 3 · T); for every leaf cluster a
//!    virtual end joint at its vertex farthest from its entry joint.
//! 7. Weights: each vertex's hard label softened near boundaries — the label histogram of its 8 nearest
//!    neighbours (self included), restricted to its own cluster and the clusters adjacent to it in the tree, ≤ 4,
//!    normalised — mapped to the bone that carries each cluster's motion.

use petgraph::graph::UnGraph;
use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::skeleton::{check_trajectory, knn_graph, nearest_points};
use crate::ssdr::transforms::{cluster_transforms, Rt};
use crate::ssdr::weights::normalise;
use crate::types::{Mesh, MotionSkeleton, SparseWeights, Trajectory, V3};

/// Farthest-point sampling of `k` indices (deterministic, starting at the point farthest from the centroid).
pub fn farthest_point_sample(points: &[V3], k: usize) -> Vec<u32> {
    let n = points.len();
    if n == 0 || k == 0 {
        return Vec::new();
    }
    if k >= n {
        return (0..n as u32).collect();
    }
    let c = points.iter().sum::<V3>() / n as f64;
    let first = (0..n)
        .max_by(|&a, &b| (points[a] - c).norm().total_cmp(&(points[b] - c).norm()))
        .unwrap_or(0);
    let mut out = vec![first as u32];
    let mut d: Vec<f64> = points.iter().map(|p| (p - points[first]).norm()).collect();
    while out.len() < k {
        let Some(next) = (0..n).max_by(|&a, &b| d[a].total_cmp(&d[b])) else {
            break;
        };
        if d[next] <= 0.0 {
            break;
        }
        out.push(next as u32);
        let q = points[next];
        d.par_iter_mut()
            .zip(points.par_iter())
            .for_each(|(x, p)| *x = x.min((p - q).norm()));
    }
    out
}

/// k-means with farthest-first seeding on the rows of `y` (n × d); returns labels.
pub fn kmeans(y: &[Vec<f64>], k: usize, iters: usize) -> Vec<u32> {
    let n = y.len();
    if n == 0 || k == 0 {
        return vec![0; n];
    }
    let dist = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, z)| (x - z).powi(2)).sum::<f64>();
    let mut centres = vec![y[0].clone()];
    let mut dmin: Vec<f64> = y.iter().map(|r| dist(r, &y[0])).collect();
    while centres.len() < k.min(n) {
        let Some(i) = (0..n).max_by(|&a, &b| dmin[a].total_cmp(&dmin[b])) else {
            break;
        };
        if dmin[i] <= 0.0 {
            break;
        }
        centres.push(y[i].clone());
        for (j, d) in dmin.iter_mut().enumerate() {
            *d = d.min(dist(&y[j], &y[i]));
        }
    }
    let mut labels = vec![0u32; n];
    for _ in 0..iters.max(1) {
        let new: Vec<u32> = y
            .par_iter()
            .map(|r| {
                (0..centres.len())
                    .min_by(|&a, &b| dist(r, &centres[a]).total_cmp(&dist(r, &centres[b])))
                    .unwrap_or(0) as u32
            })
            .collect();
        let changed = new != labels;
        labels = new;
        let d = y[0].len();
        let mut sums = vec![vec![0.0; d]; centres.len()];
        let mut cnt = vec![0usize; centres.len()];
        for (r, &l) in y.iter().zip(&labels) {
            cnt[l as usize] += 1;
            for (s, v) in sums[l as usize].iter_mut().zip(r) {
                *s += v;
            }
        }
        for c in 0..centres.len() {
            if cnt[c] > 0 {
                centres[c] = sums[c].iter().map(|s| s / cnt[c] as f64).collect();
            }
        }
        if !changed {
            break;
        }
    }
    labels
}

/// Split labels into connected pieces of `adj`, merge pieces smaller than `min_size` into the neighbouring piece
/// they share most edges with, and renumber labels 0..K. Returns (labels, K).
pub fn clean_labels(labels: &[u32], adj: &[Vec<u32>], min_size: usize) -> (Vec<u32>, usize) {
    let n = labels.len();
    let mut lab = labels.to_vec();
    let pieces_of = |lab: &[u32]| {
        let mut piece = vec![u32::MAX; n];
        let mut sizes: Vec<usize> = Vec::new();
        for s in 0..n {
            if piece[s] != u32::MAX {
                continue;
            }
            let id = sizes.len() as u32;
            piece[s] = id;
            let mut stack = vec![s];
            let mut size = 0;
            while let Some(x) = stack.pop() {
                size += 1;
                for &y in &adj[x] {
                    let y = y as usize;
                    if piece[y] == u32::MAX && lab[y] == lab[x] {
                        piece[y] = id;
                        stack.push(y);
                    }
                }
            }
            sizes.push(size);
        }
        (piece, sizes)
    };
    for _ in 0..20 {
        let (piece, sizes) = pieces_of(&lab);
        if !sizes.iter().any(|&s| s >= min_size) {
            break;
        }
        let mut votes: std::collections::HashMap<(u32, u32), usize> = Default::default();
        for x in 0..n {
            if sizes[piece[x] as usize] < min_size {
                for &y in &adj[x] {
                    if piece[y as usize] != piece[x] {
                        *votes.entry((piece[x], piece[y as usize])).or_default() += 1;
                    }
                }
            }
        }
        let mut best: std::collections::HashMap<u32, (usize, u32)> = Default::default();
        for (&(a, b), &v) in &votes {
            let e = best.entry(a).or_insert((0, u32::MAX));
            if v > e.0 || (v == e.0 && b < e.1) {
                *e = (v, b);
            }
        }
        if best.is_empty() {
            break;
        }
        // Label of a representative vertex of every piece.
        let mut rep_label = vec![0u32; sizes.len()];
        for x in 0..n {
            rep_label[piece[x] as usize] = lab[x];
        }
        for x in 0..n {
            if let Some(&(_, t)) = best.get(&piece[x]) {
                lab[x] = rep_label[t as usize];
            }
        }
    }
    let (piece, _) = pieces_of(&lab);
    let mut map = std::collections::HashMap::new();
    let out: Vec<u32> = piece
        .iter()
        .map(|l| {
            let k = map.len() as u32;
            *map.entry(*l).or_insert(k)
        })
        .collect();
    (out, map.len())
}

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
fn cluster_members(labels: &[u32], k: usize) -> Vec<Vec<usize>> {
    let mut members = vec![Vec::new(); k];
    for (i, &l) in labels.iter().enumerate() {
        if (l as usize) < k {
            members[l as usize].push(i);
        }
    }
    members
}

/// The inputs of [`skeleton_from_cluster_tree`] that its step-6 joint placement reads.
struct ClusterTree<'a> {
    rest: &'a [V3],
    transforms: &'a [Vec<Rt>],
    labels: &'a [u32],
    cluster_parent: &'a [Option<u32>],
    adj: &'a [Vec<u32>],
    members: Vec<Vec<usize>>,
}

/// Step 6's joints: positions, per-frame motion, parents, and the entry joint of every cluster
/// (`u32::MAX`: none).
struct ClusterJoints {
    joints: Vec<V3>,
    motion: Vec<Vec<V3>>,
    parents: Vec<Option<u32>>,
    entry: Vec<u32>,
}

impl ClusterTree<'_> {
    fn centroid(&self, c: usize) -> V3 {
        let members = &self.members;
        if members[c].is_empty() {
            V3::zeros()
        } else {
            members[c].iter().map(|&i| self.rest[i]).sum::<V3>() / members[c].len() as f64
        }
    }

    fn series(&self, c: usize) -> Vec<Rt> {
        self.transforms.iter().map(|f| f[c]).collect()
    }

    /// Step 6: the root cluster's centroid, the joint of every tree edge (in topological `order`), and a virtual
    /// end joint for every leaf cluster (and a lone root) at its vertex farthest from its entry joint.
    fn joints(&self, root: usize, order: &[usize]) -> Result<ClusterJoints, NodeError> {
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
    fn boundary_prior(&self, p: usize, c: usize) -> Result<V3, NodeError> {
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
fn cluster_bones(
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
fn bone_weights(weights: &SparseWeights, rep: &[u32]) -> SparseWeights {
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

/// Options of [`zhang_skeleton`].
#[derive(Clone, Debug, PartialEq)]
pub struct ZhangOptions {
    pub clusters: usize,
    pub samples: usize,
    pub knn: usize,
    pub affinity_scale: f64,
    pub min_cluster_fraction: f64,
}

impl Default for ZhangOptions {
    fn default() -> Self {
        ZhangOptions {
            clusters: 12,
            samples: 800,
            knn: 10,
            affinity_scale: 1.0,
            min_cluster_fraction: 0.01,
        }
    }
}

/// Zhang et al. 2013 skeleton from a trajectory (see module docs). `mesh` (optional) must match the vertex count.
pub fn zhang_skeleton(
    mesh: Option<&Mesh>,
    traj: &Trajectory,
    opt: &ZhangOptions,
) -> Result<MotionSkeleton, NodeError> {
    let who = "ZhangSkeleton";
    let n = check_trajectory(traj, mesh.map_or(0, |m| m.positions.len()), who)?;
    let frames = &traj.positions;
    let rest = &frames[0];
    if n < 4 {
        return Err(NodeError::invalid(format!(
            "{who}: need at least 4 vertices"
        )));
    }
    // 1–2. Samples, graph, affinities.
    let samples = farthest_point_sample(rest, opt.samples.clamp(opt.clusters.max(2), n));
    let s = samples.len();
    let spos: Vec<V3> = samples.iter().map(|&i| rest[i as usize]).collect();
    let sadj = knn_graph(&spos, opt.knn.max(2))?;
    let edge_std = edge_deviations(frames, &samples, &sadj);
    let count: usize = edge_std.iter().map(Vec::len).sum();
    let mean = edge_std.iter().flatten().map(|e| e.1).sum::<f64>() / count.max(1) as f64;
    let sigma = (mean * opt.affinity_scale).max(1e-12 * crate::geom::bbox_diagonal(rest) + 1e-300);
    // 3. Spectral clustering of the samples.
    let slabels = spectral_labels(&edge_std, sigma, opt.clusters.clamp(1, s));
    // 4. Labels of all vertices; cleanup.
    let near = nearest_points(&spos, rest, 5.min(s))?;
    let raw: Vec<u32> = near
        .iter()
        .map(|nb| {
            let mut votes: Vec<(u32, usize)> = Vec::new();
            for &q in nb {
                let l = slabels[q as usize];
                match votes.iter_mut().find(|v| v.0 == l) {
                    Some(v) => v.1 += 1,
                    None => votes.push((l, 1)),
                }
            }
            votes.iter().max_by_key(|v| v.1).map_or(0, |v| v.0)
        })
        .collect();
    let adj = knn_graph(rest, 8)?;
    let min_size = ((opt.min_cluster_fraction * n as f64).ceil() as usize).max(3);
    let (labels, kc) = clean_labels(&raw, &adj, min_size);
    // 5. Motion and cluster tree.
    let transforms = cluster_transforms(rest, frames, &labels, kc, who)?;
    let parent = cluster_mst(rest, frames, &labels, kc)?;
    // 7. Soft weights near boundaries.
    let weights = boundary_weights(rest, &labels, &parent)?;
    skeleton_from_cluster_tree(
        rest,
        &transforms,
        &labels,
        &parent,
        &weights,
        &adj,
        traj.fps,
    )
}

/// Step 2: per sample edge (a, b) of the k-NN graph `sadj`, σ_ab, the temporal standard deviation of
/// ‖x_a^t − x_b^t‖.
fn edge_deviations(frames: &[Vec<V3>], samples: &[u32], sadj: &[Vec<u32>]) -> Vec<Vec<(u32, f64)>> {
    let nf = frames.len();
    let std_of = |a: usize, b: usize| -> f64 {
        let (ia, ib) = (samples[a] as usize, samples[b] as usize);
        let d: Vec<f64> = frames.iter().map(|f| (f[ia] - f[ib]).norm()).collect();
        let m = d.iter().sum::<f64>() / nf as f64;
        (d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / nf as f64).sqrt()
    };
    (0..samples.len())
        .into_par_iter()
        .map(|a| {
            sadj[a]
                .iter()
                .map(|&b| (b, std_of(a, b as usize)))
                .collect()
        })
        .collect()
}

/// Step 3: the affinities exp(−σ_ab / σ), the normalised Laplacian, its `k` smallest eigenvectors with rows
/// normalised, and their k-means labels (one per sample).
fn spectral_labels(edge_std: &[Vec<(u32, f64)>], sigma: f64, k: usize) -> Vec<u32> {
    let s = edge_std.len();
    let mut a = nalgebra::DMatrix::<f64>::zeros(s, s);
    for (i, row) in edge_std.iter().enumerate() {
        for &(j, sd) in row {
            a[(i, j as usize)] = (-sd / sigma).exp();
        }
    }
    let deg: Vec<f64> = (0..s).map(|i| a.row(i).sum().max(1e-300)).collect();
    let mut l = nalgebra::DMatrix::<f64>::identity(s, s);
    for i in 0..s {
        for j in 0..s {
            if a[(i, j)] != 0.0 {
                l[(i, j)] -= a[(i, j)] / (deg[i] * deg[j]).sqrt();
            }
        }
    }
    let eig = nalgebra::SymmetricEigen::new(l);
    let mut idx: Vec<usize> = (0..s).collect();
    idx.sort_by(|&x, &y| eig.eigenvalues[x].total_cmp(&eig.eigenvalues[y]));
    let y: Vec<Vec<f64>> = (0..s)
        .map(|i| {
            let r: Vec<f64> = idx[..k].iter().map(|&c| eig.eigenvectors[(i, c)]).collect();
            let nrm = r.iter().map(|v| v * v).sum::<f64>().sqrt();
            if nrm > 0.0 {
                r.iter().map(|v| v / nrm).collect()
            } else {
                r
            }
        })
        .collect();
    kmeans(&y, k, 100)
}

/// Step 7: each vertex's label histogram over its 8 nearest neighbours (self included), restricted to its own
/// cluster and the clusters adjacent to it in the tree `parent`, ≤ 4, normalised.
fn boundary_weights(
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

/// Minimum spanning tree of clusters under max_t min distance (on ≤ 64 samples per cluster), rooted at the
/// cluster whose centroid is nearest the vertex centroid. Returns cluster parents.
pub fn cluster_mst(
    rest: &[V3],
    frames: &[Vec<V3>],
    labels: &[u32],
    k: usize,
) -> Result<Vec<Option<u32>>, NodeError> {
    let mut members = vec![Vec::new(); k];
    for (i, &l) in labels.iter().enumerate() {
        members[l as usize].push(i);
    }
    let sub: Vec<Vec<usize>> = members
        .iter()
        .map(|m| {
            let pts: Vec<V3> = m.iter().map(|&i| rest[i]).collect();
            farthest_point_sample(&pts, 64)
                .into_iter()
                .map(|q| m[q as usize])
                .collect()
        })
        .collect();
    let pairs: Vec<(usize, usize)> = (0..k)
        .flat_map(|a| (a + 1..k).map(move |b| (a, b)))
        .collect();
    let dist: Vec<f64> = pairs
        .par_iter()
        .map(|&(a, b)| {
            frames
                .iter()
                .map(|f| {
                    let mut m = f64::INFINITY;
                    for &i in &sub[a] {
                        for &j in &sub[b] {
                            m = m.min((f[i] - f[j]).norm_squared());
                        }
                    }
                    m.sqrt()
                })
                .fold(0.0, f64::max)
        })
        .collect();
    let mut g = UnGraph::<(), f64>::new_undirected();
    let nodes: Vec<_> = (0..k).map(|_| g.add_node(())).collect();
    for (&(a, b), &d) in pairs.iter().zip(&dist) {
        g.add_edge(nodes[a], nodes[b], d);
    }
    let mut edges = Vec::new();
    for e in petgraph::algo::min_spanning_tree(&g) {
        if let petgraph::data::Element::Edge { source, target, .. } = e {
            edges.push([source as u32, target as u32]);
        }
    }
    let c = rest.iter().sum::<V3>() / rest.len().max(1) as f64;
    let cent = |m: &Vec<usize>| m.iter().map(|&i| rest[i]).sum::<V3>() / m.len().max(1) as f64;
    let root = (0..k)
        .min_by(|&a, &b| {
            (cent(&members[a]) - c)
                .norm()
                .total_cmp(&(cent(&members[b]) - c).norm())
        })
        .unwrap_or(0);
    let (parents, _) = crate::skeleton::orient_tree(k, &edges, root)
        .ok_or_else(|| NodeError::Other("cluster spanning tree is not connected".into()))?;
    Ok(parents)
}

// ---------------------------------------------------------------------------------------------------------------
// Node adapter.

t4d_runtime::params! {
    /// Parameters of [`ZhangSkeleton`].
    pub struct ZhangParams {
        clusters: u32 = 12, "number of spectral clusters (rigid parts)", range(1.0, 100.0);
        samples: u32 = 800, "vertices sampled for the spectral embedding", range(10.0, 3000.0);
        knn: u32 = 10, "neighbours per sample in the affinity graph", range(2.0, 64.0);
        affinity_scale: f64 = 1.0, "affinity bandwidth relative to the mean edge std", range(0.01, 100.0);
        min_cluster_fraction: f64 = 0.01, "pieces smaller than this fraction of the vertices are merged", range(0.0, 0.5);
    }
}

/// Baseline skeletonizer of Zhang et al. 2013.
pub struct ZhangSkeleton;

impl Node for ZhangSkeleton {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "ZhangSkeleton",
            1,
            "Baselines",
            "Skeleton by spectral clustering of vertex trajectories (Zhang et al. 2013).",
        )
        .input(
            "mesh",
            PortType::Mesh,
            "source mesh (frame 0 of the trajectory)",
        )
        .input(
            "trajectory",
            PortType::Trajectory,
            "tracked vertex positions",
        )
        .output("skeleton", PortType::MotionSkeleton, "skeleton")
        .params::<ZhangParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: ZhangParams = ctx.params()?;
        let mesh = inputs.get::<Mesh>("mesh")?;
        let traj = inputs.get::<Trajectory>("trajectory")?;
        let opt = ZhangOptions {
            clusters: p.clusters as usize,
            samples: p.samples as usize,
            knn: p.knn as usize,
            affinity_scale: p.affinity_scale,
            min_cluster_fraction: p.min_cluster_fraction,
        };
        let skel = zhang_skeleton(Some(&mesh), &traj, &opt)?;
        Outputs::new().with("skeleton", skel)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(ZhangSkeleton);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::validate_skeleton;
    use crate::ssdr::tests::synth::*;

    #[test]
    fn joint_between_recovers_a_hinge() {
        let c = chain(2, 50, 8, 1.0);
        let ta: Vec<Rt> = c.transforms.iter().map(|f| f[0]).collect();
        let tb: Vec<Rt> = c.transforms.iter().map(|f| f[1]).collect();
        let (p, m) = joint_between(&ta, &tb, &V3::new(0.9, 0.05, 0.1), JOINT_REG);
        // The hinge axis is z: x, y are determined, z stays near the prior.
        assert!((p.x - 1.0).abs() < 1e-3 && p.y.abs() < 1e-3, "{p:?}");
        for (t, q) in m.iter().enumerate() {
            assert!((q - c.transforms[t][0].apply(&p)).norm() < 1e-3);
        }
    }

    #[test]
    fn three_segment_arm_gives_a_valid_tree_with_joints_at_the_hinges() {
        let c = chain(3, 200, 12, 1.0);
        let opt = ZhangOptions {
            clusters: 3,
            samples: 300,
            ..Default::default()
        };
        let skel = zhang_skeleton(None, &trajectory(c.frames.clone()), &opt).unwrap();
        validate_skeleton(&skel).unwrap();
        for h in &c.hinges[..2] {
            let d = skel
                .joints
                .iter()
                .map(|j| (j - h).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(d < 0.15, "no joint near the hinge {h:?}: {:?}", skel.joints);
        }
    }

    #[test]
    fn errors_on_bad_input() {
        let c = chain(2, 50, 3, 0.5);
        let opt = ZhangOptions::default();
        assert!(zhang_skeleton(None, &trajectory(vec![]), &opt).is_err());
        let mesh = Mesh {
            positions: c.rest[..10].to_vec(),
            ..Default::default()
        };
        assert!(zhang_skeleton(Some(&mesh), &trajectory(c.frames.clone()), &opt).is_err());
    }
}

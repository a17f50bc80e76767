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

mod mst;
mod skeleton;
mod spectral;

use t4d_runtime::prelude::*;

use crate::skeleton::{check_trajectory, knn_graph, nearest_points};
use crate::ssdr::transforms::cluster_transforms;
use crate::types::{Mesh, MotionSkeleton, Trajectory, V3};
pub use mst::cluster_mst;
use skeleton::boundary_weights;
pub use skeleton::{joint_between, skeleton_from_cluster_tree, JOINT_REG};
pub use spectral::{clean_labels, farthest_point_sample, kmeans};
use spectral::{edge_deviations, spectral_labels};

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
mod tests;

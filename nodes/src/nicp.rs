//! Non-rigid ICP of the incomplete source mesh through every frame (Transfer4D, Maheshwari & Narain, Sec. 3.1).
//!
//! The source mesh (frame 0) is deformed by an embedded deformation graph (Sumner et al. 2007): each node k has a
//! rotation R_k and translation t_k, and a vertex moves by Eq. 2,
//! `v' = Σ_k w_k (R_k (v − g_k) + g_k + t_k)`, with the weights of Eq. 3 ([`crate::deform_graph`]).
//! For every frame t the node transforms minimise Eq. 4, a data term to the point cloud P^t plus an ARAP term over
//! the graph edges:
//!
//! `E = (1/S) Σ_i ψ_i (w_point ‖v'_i − q_i‖² + w_plane (m_iᵀ(v'_i − q_i))²)
//!    + w_arap / Σα Σ_(j,k) α_jk ‖R_j (g_k − g_j) + g_j + t_j − (g_k + t_k)‖²`
//!
//! over `S` sampled source vertices, with q_i the closest point of P^t (kiddo kd-tree) and m_i its normal.
//!
//! Three additions to the paper's energy make single-view tracking hold when parts overlap in the view (the near
//! and far legs of a walking animal seen from the side):
//! - a **backward data term** (`w_backward`): sampled frame points that no deformed sample lies near (farther than
//!   `backward_min_spacing` × the samples' spacing) pull their closest sample, with the same point/plane form and
//!   gates. Closest-point terms alone only pull the source onto the data; when a leg was carried onto the other
//!   leg, the observed leg it left is explained by nothing and nothing pulls it back. Well-explained points are
//!   left out, as they would only add sampling bias;
//! - **visibility-aware stiffness**: an edge's ARAP weight blends from `w_arap` (both nodes have data) to
//!   `w_arap_unseen` (a node whose samples found no correspondence) by (1 − the less-seen node's data
//!   support)², so parts hidden in a frame keep their shape while seen parts may bend freely;
//! - **normal-augmented closest points** (`normal_search` κ): a sample's correspondence is its nearest frame
//!   point in position + κ·normal space (a 6-D kd-tree), so that on curved surfaces it matches where the normals
//!   agree; plain closest points let the tracked surface slide around its curvature, which on the Fox was most
//!   of the remaining error.
//! Correspondences farther than `max_distance` (3× in the first iteration, 2× in the second: coarse to fine) or
//! whose normals disagree by more than `max_normal_angle_deg` are dropped; the rest are Huber-weighted (ψ). Unlike the paper's code (Adam on a GPU, 100 iterations per frame, ~30 s
//! per frame) we solve it like NeuralTracking / DynamicFusion: Levenberg–Marquardt on the sparse normal equations
//! with 6 unknowns per node (a local axis-angle increment, R ← exp([ω]×) R, and a translation increment),
//! `(JᵀJ + λ diag(JᵀJ)) δ = −Jᵀr`, factored by faer's sparse Cholesky (symbolic analysis once per sequence, the
//! sparsity pattern being fixed). The first iteration of a frame factorises; later ones, whose matrices differ
//! only by the creeping correspondences, solve by conjugate gradients preconditioned with that factor (an inexact
//! Gauss–Newton step, refactorising when it does not converge). Correspondences are refreshed every
//! iteration; each frame is warm-started from the previous one, and a trimmed rigid ICP (Kabsch) runs first when
//! the frame moved far.
//!
//! An optional **rescue** (`rescue_trigger`, off by default: it tracks better on average but did not transfer
//! better on the quality suite's tuning half, docs/quality.md): when a registered frame leaves too much of the
//! frame unexplained, a pass with a far-reaching backward term and the constant-velocity prediction are
//! registered too, and the pose with the lowest truncated symmetric chamfer distance is kept.
//!
//! Per-frame results are memoised in the node sub-cache, keyed on the previous frame's key, so that appending
//! frames to a capture registers only the new frames ([`track_memo`]).

use std::num::NonZeroUsize;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{factorize_symbolic_cholesky, LltRef, SymbolicCholesky};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, Par, Side};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix6, Rotation3, SMatrix, SymmetricEigen};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use t4d_runtime::prelude::*;
use t4d_runtime::{Digest, KeyHasher};

use crate::types::{
    Camera, DeformGraph, FrameStats, Mesh, PointCloud, PointClouds, Trajectory, M3, V3,
};

type M36 = SMatrix<f64, 3, 6>;
type M6 = Matrix6<f64>;

t4d_runtime::params! {
    /// Parameters of [`Nicp`].
    pub struct NicpParams {
        iterations: u32 = 20, "Levenberg–Marquardt iterations per frame (correspondences refreshed each)", range(1.0, 200.0);
        samples: usize = 5000, "source vertices sampled for the data term (all if fewer)", range(1.0, 1e7);
        w_point: f64 = 0.1, "weight of the point-to-point data term", range(0.0, 1e6);
        w_plane: f64 = 1.0, "weight of the point-to-plane data term", range(0.0, 1e6);
        w_arap: f64 = 0.01, "weight of the ARAP term (per mean edge, relative to the mean data term) between nodes the frame sees", range(0.0, 1e6);
        w_arap_unseen: f64 = 3.0, "ARAP weight of edges at nodes without data (occluded parts keep their shape); edges blend by (1 − the less-seen node's support)²", range(0.0, 1e6);
        max_distance: f64 = 0.05, "correspondences farther than this are rejected", range(1e-9, 1e9), unit("scene units");
        max_normal_angle_deg: f64 = 45.0, "correspondences whose normals differ more are rejected", range(0.0, 180.0), unit("deg");
        huber: f64 = 0.01, "Huber threshold of the data residual", range(1e-9, 1e9), unit("scene units");
        rigid_trigger: f64 = 0.5, "run rigid ICP first when the 25th-percentile distance exceeds this × σ", range(0.0, 1e6);
        rigid_iterations: u32 = 20, "maximum rigid ICP iterations for large motion", range(0.0, 1000.0);
        lm_lambda: f64 = 1e-4, "initial Levenberg–Marquardt damping (relative to the diagonal)", range(1e-12, 1e6);
        w_backward: f64 = 3.0, "weight of the backward data term: sampled frame points pull their closest deformed source sample, so observed parts no source vertex explains (a leg the tracker lost) are claimed (0 = off)", range(0.0, 1e6);
        backward_min_spacing: f64 = 3.0, "only frame points farther than this × the samples' median spacing from every deformed sample take part in the backward term (well-explained points would add nothing but sampling bias)", range(0.0, 1e6);
        backward_samples: usize = 3000, "frame points sampled for the backward term", range(1.0, 1e7);
        tolerance: f64 = 0.0, "a frame stops early when an iteration lowers the energy by less than this fraction of it (0: only when the steps vanish)", range(0.0, 1.0);
        normal_search: f64 = 0.02, "closest points are searched in position + this × normal (6-D), so that on curved surfaces a sample matches where the normals agree and the surface cannot slide around its curvature (0: by position only)", range(0.0, 1e6), unit("scene units");
        predict: bool = false, "warm start by constant-velocity extrapolation of the two previous frames (else the previous frame)";
        w_free_space: f64 = 0.0, "weight of the free-space term: samples the camera would have seen but did not (in front of the observed depth, or outside the silhouette) are pulled onto the observed depth along their ray, or onto the nearest silhouette pixel; no distance gate (needs the capture's camera and pixels; 0 = off)", range(0.0, 1e6);
        occlusion_gate: bool = false, "samples behind the observed surface (hidden in this frame) take no closest-point correspondence, so they count as unseen and keep their shape (needs the capture's camera and pixels)";
        visibility_margin: f64 = 0.02, "depth tolerance of the occlusion gate and the free-space term", range(0.0, 1e9), unit("scene units");
        silhouette_margin_px: f64 = 2.0, "how far outside the silhouette a sample may project before the free-space term pulls it", range(0.0, 1e6), unit("px");
        backward_gate: f64 = 1.0, "backward correspondences reach this × the forward gate (`max_distance`, widened in the first iterations)", range(0.0, 1e6);
        rescue_trigger: f64 = 0.0, "when a registered frame leaves more than this fraction of its points unexplained (farther than `max_distance` from every deformed sample), two more poses are tried, the constant-velocity prediction and a pass whose backward term reaches `rescue_gate` × the gate, and the pose with the lowest truncated symmetric chamfer distance is kept (0 = off)", range(0.0, 1.0);
        w_island: f64 = 3.0, "ARAP weight of the deformation graph's island links (`DeformGraph::links`) at an unseen node, blended by (1 − the less-seen node's support)² like `w_arap_unseen`; nothing between seen nodes", range(0.0, 1e6);
        rescue_gate: f64 = 4.0, "reach of the backward term in the rescue pass, × the forward gate (0: no such pass)", range(0.0, 1e6);
    }
}

/// Node transforms of one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NodeTransforms {
    pub rotations: Vec<M3>,
    pub translations: Vec<V3>,
}

impl NodeTransforms {
    pub fn identity(n: usize) -> Self {
        NodeTransforms {
            rotations: vec![M3::identity(); n],
            translations: vec![V3::zeros(); n],
        }
    }
}

/// Constant-velocity prediction of the next frame's node transforms from the last two:
/// R = (R₁ R₀ᵀ) R₁, t = 2 t₁ − t₀. Fails when a node's rotation is not finite.
pub fn extrapolate(t0: &NodeTransforms, t1: &NodeTransforms) -> Result<NodeTransforms, NodeError> {
    let rotations = t0
        .rotations
        .iter()
        .zip(&t1.rotations)
        .enumerate()
        .map(|(k, (r0, r1))| {
            let r = r1 * r0.transpose() * r1;
            // Re-orthonormalise (products drift slightly).
            crate::geom::nearest_rotation(&r)
                .map(|r| r.into_inner())
                .ok_or_else(|| {
                    NodeError::Other(format!(
                        "NICP: the predicted rotation of graph node {k} is not finite"
                    ))
                })
        })
        .collect::<Result<_, _>>()?;
    let translations = t0
        .translations
        .iter()
        .zip(&t1.translations)
        .map(|(a, b)| 2.0 * b - a)
        .collect();
    Ok(NodeTransforms {
        rotations,
        translations,
    })
}

/// One memoised frame: node transforms and stats.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct FrameRecord {
    transforms: NodeTransforms,
    stats: FrameStats,
}

/// Bump when the registration result for the same inputs changes (part of the per-frame keys).
const NODE_VERSION: u32 = 5;

/// Relative residual at which a preconditioned conjugate-gradient solve is accepted (an inexact Gauss–Newton
/// step: the correspondences move more than this between iterations).
const PCG_TOLERANCE: f64 = 1e-2;
/// Conjugate-gradient iterations before a solve falls back to a fresh factorisation.
const PCG_MAX_ITERATIONS: usize = 12;

fn err(msg: impl Into<String>) -> NodeError {
    NodeError::invalid(format!("NICP: {}", msg.into()))
}

fn finite(p: &V3) -> bool {
    p.iter().all(|c| c.is_finite())
}

/// Check that `graph` was built on `mesh` and is well formed.
pub fn validate_inputs(mesh: &Mesh, graph: &DeformGraph) -> Result<(), NodeError> {
    let n = mesh.positions.len();
    if n == 0 {
        return Err(err("the mesh has no vertices"));
    }
    if let Some(i) = mesh.positions.iter().position(|p| !finite(p)) {
        return Err(err(format!("mesh vertex {i} is not finite")));
    }
    let nn = graph.nodes.len();
    if nn == 0 {
        return Err(err("the deformation graph has no nodes"));
    }
    if !(graph.sigma.is_finite() && graph.sigma > 0.0) {
        return Err(err(format!(
            "the graph's node coverage σ = {} is not positive",
            graph.sigma
        )));
    }
    if let Some(i) = graph.nodes.iter().position(|p| !finite(p)) {
        return Err(err(format!("graph node {i} is not finite")));
    }
    if graph.vertex_weights.len() != n {
        return Err(err(format!(
            "graph/mesh size mismatch: the graph weights {} vertices, the mesh has {n}",
            graph.vertex_weights.len()
        )));
    }
    if graph.edges.len() != nn {
        return Err(err(format!(
            "the graph has {} edge lists for {nn} nodes",
            graph.edges.len()
        )));
    }
    for (v, w) in graph.vertex_weights.iter().enumerate() {
        if w.is_empty() {
            return Err(err(format!("mesh vertex {v} has no node weights")));
        }
        if w.iter()
            .any(|&(k, x)| k as usize >= nn || !x.is_finite() || x < 0.0)
        {
            return Err(err(format!(
                "mesh vertex {v} has an invalid node weight (node ≥ {nn}, or a weight that is negative/NaN)"
            )));
        }
    }
    if !graph.links.is_empty() && graph.links.len() != nn {
        return Err(err(format!(
            "the graph has {} island link lists for {nn} nodes",
            graph.links.len()
        )));
    }
    for (what, lists) in [("edge", &graph.edges), ("island link", &graph.links)] {
        for (k, e) in lists.iter().enumerate() {
            if e.iter()
                .any(|&(o, x)| o as usize >= nn || o as usize == k || !x.is_finite() || x < 0.0)
            {
                return Err(err(format!("graph node {k} has an invalid {what}")));
            }
        }
    }
    Ok(())
}

fn validate_cloud(t: usize, c: &PointCloud) -> Result<(), NodeError> {
    if c.points.is_empty() {
        return Err(err(format!("point cloud of frame {t} is empty")));
    }
    if let Some(i) = c.points.iter().position(|p| !finite(p)) {
        return Err(err(format!(
            "point {i} of frame {t} is not finite ({:?})",
            c.points[i]
        )));
    }
    if !c.normals.is_empty() && c.normals.len() != c.points.len() {
        return Err(err(format!(
            "frame {t} has {} normals for {} points",
            c.normals.len(),
            c.points.len()
        )));
    }
    if let Some(i) = c.normals.iter().position(|p| !finite(p)) {
        return Err(err(format!("normal {i} of frame {t} is not finite")));
    }
    Ok(())
}

/// A frame's point cloud prepared for closest-point queries.
pub struct Target<'a> {
    points: &'a [V3],
    normals: Vec<V3>,
    /// Whether the normals have a consistent orientation (given, or estimated and turned to the camera).
    oriented: bool,
    tree: ImmutableKdTree<f64, 3>,
    /// Position + κ·normal tree for the normal-augmented search (oriented normals and κ > 0 only), with κ.
    tree6: Option<(ImmutableKdTree<f32, 6>, f64)>,
    /// The frame's depth image (occlusion gate, free-space term); see [`Target::with_view`].
    view: Option<visibility::DepthView>,
}

impl<'a> Target<'a> {
    pub fn new(
        cloud: &'a PointCloud,
        camera_center: Option<V3>,
        frame: usize,
        normal_search: f64,
    ) -> Result<Self, NodeError> {
        validate_cloud(frame, cloud)?;
        let pts: Vec<[f64; 3]> = cloud.points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&pts)
            .map_err(|e| err(format!("kd-tree of frame {frame}: {e:?}")))?;
        let (normals, oriented) = if cloud.normals.len() == cloud.points.len() {
            (cloud.normals.clone(), true)
        } else {
            estimate_normals(&cloud.points, &tree, camera_center)
        };
        let tree6 = if oriented && normal_search > 0.0 {
            // f32: twice as fast to search; the distance is recomputed in f64.
            let pts6: Vec<[f32; 6]> = cloud
                .points
                .iter()
                .zip(&normals)
                .map(|(p, n)| {
                    let n = n.try_normalize(1e-12).unwrap_or_else(V3::zeros) * normal_search;
                    [p.x, p.y, p.z, n.x, n.y, n.z].map(|c| c as f32)
                })
                .collect();
            let t6 = ImmutableKdTree::new_from_slice(&pts6)
                .map_err(|e| err(format!("6-D kd-tree of frame {frame}: {e:?}")))?;
            Some((t6, normal_search))
        } else {
            None
        };
        Ok(Target {
            points: &cloud.points,
            normals,
            oriented,
            tree,
            tree6,
            view: None,
        })
    }

    /// Rebuild the frame's depth image from the cloud's pixels, for the occlusion gate and the free-space term
    /// (no effect without a camera or pixel indices).
    pub fn with_view(mut self, cloud: &PointCloud, camera: Option<&Camera>) -> Self {
        self.view = camera.and_then(|c| visibility::DepthView::new(cloud, c));
        self
    }

    /// Closest point in position + κ·normal space to `p` with (target-oriented) normal `n`; plain closest point
    /// without the 6-D tree or a normal.
    fn nearest_with_normal(&self, p: &V3, n: Option<V3>) -> (usize, f64) {
        match (&self.tree6, n) {
            (Some((t6, k)), Some(n)) if n.norm_squared() > 0.0 => {
                let q = [p.x, p.y, p.z, k * n.x, k * n.y, k * n.z].map(|c| c as f32);
                let r = t6
                    .query(&q)
                    .nearest_one::<SquaredEuclidean<f32>>()
                    .execute();
                let i = r.item as usize;
                (i, (self.points[i] - p).norm())
            }
            _ => self.nearest(p),
        }
    }

    fn nearest(&self, p: &V3) -> (usize, f64) {
        let r = self
            .tree
            .query(&[p.x, p.y, p.z])
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        (r.item as usize, r.distance.max(0.0).sqrt())
    }
}

/// PCA normals over the 10 nearest points, turned toward the camera when its centre is known.
fn estimate_normals(
    points: &[V3],
    tree: &ImmutableKdTree<f64, 3>,
    camera_center: Option<V3>,
) -> (Vec<V3>, bool) {
    let k = NonZeroUsize::new(10.min(points.len()).max(1)).unwrap_or(NonZeroUsize::MIN);
    let normals = points
        .par_iter()
        .map(|p| {
            let nb = tree
                .query(&[p.x, p.y, p.z])
                .nearest_n::<SquaredEuclidean<f64>>(k)
                .execute();
            if nb.len() < 3 {
                return V3::zeros();
            }
            let c = nb.iter().map(|r| points[r.item as usize]).sum::<V3>() / nb.len() as f64;
            let mut cov = M3::zeros();
            for r in &nb {
                let d = points[r.item as usize] - c;
                cov += d * d.transpose();
            }
            let eig = SymmetricEigen::new(cov);
            let mut i = 0;
            for j in 1..3 {
                if eig.eigenvalues[j] < eig.eigenvalues[i] {
                    i = j;
                }
            }
            let mut n: V3 = eig.eigenvectors.column(i).into_owned();
            if let Some(cc) = camera_center {
                if n.dot(&(cc - p)) < 0.0 {
                    n = -n;
                }
            }
            n
        })
        .collect();
    (normals, camera_center.is_some())
}

/// A sampled source vertex.
struct Sample {
    /// Mesh vertex id.
    vertex: u32,
    rest: V3,
    normal: V3,
    /// Range into `Problem::influences`.
    lo: usize,
    hi: usize,
}

/// An ARAP edge j → k with its weight (already divided by Σα and multiplied by w_arap).
struct Edge {
    j: u32,
    k: u32,
    c: f64,
    /// An island link (`DeformGraph::links`): held only while one of its nodes is unseen.
    link: bool,
    d: V3,
    jj: u32,
    kk: u32,
    jk: u32,
}

/// Everything fixed over a sequence: samples, block-sparse pattern, symbolic Cholesky.
pub struct Problem<'a> {
    graph: &'a DeformGraph,
    rest: &'a [V3],
    samples: Vec<Sample>,
    /// (node, weight, node − rest offsets are recomputed) per sample influence.
    influences: Vec<(u32, f64)>,
    /// Block ids per sample, for the pairs (a, b), a ≤ b, of its influence list (row-major upper triangle).
    sample_blocks: Vec<Vec<u32>>,
    edges: Vec<Edge>,
    /// Blocks (row node, column node), row ≤ column, ordered by column then row (the diagonal block last).
    blocks: Vec<(u32, u32)>,
    col_block_start: Vec<usize>,
    symbolic: SymbolicSparseColMat<usize>,
    llt_symbolic: SymbolicCholesky<usize>,
    /// Source normal sign relative to the clouds' (None: unknown, compare |cos|).
    normal_sign: Option<f64>,
    /// Median distance from a sample to its nearest other sample (rest pose).
    spacing: f64,
}

/// Median nearest-neighbour distance among the samples' rest positions (0 for fewer than 2).
fn median_spacing(samples: &[Sample]) -> f64 {
    let pts: Vec<[f64; 3]> = samples
        .iter()
        .map(|s| [s.rest.x, s.rest.y, s.rest.z])
        .collect();
    if pts.len() < 2 {
        return 0.0;
    }
    let Ok(tree) = ImmutableKdTree::<f64, 3>::new_from_slice(&pts) else {
        return 0.0;
    };
    let two = NonZeroUsize::new(2).unwrap_or(NonZeroUsize::MIN);
    let mut d: Vec<f64> = pts
        .par_iter()
        .map(|p| {
            tree.query(p)
                .nearest_n::<SquaredEuclidean<f64>>(two)
                .execute()
                .iter()
                .map(|r| r.distance.max(0.0).sqrt())
                .fold(0.0, f64::max)
        })
        .collect();
    quantile(&mut d, 0.5)
}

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
    /// Precompute the samples and the sparsity pattern (`graph` must have been validated against `mesh`).
    pub fn new(
        mesh: &'a Mesh,
        graph: &'a DeformGraph,
        n_samples: usize,
    ) -> Result<Self, NodeError> {
        let n = mesh.positions.len();
        let nn = graph.nodes.len();
        let rest_normals = if mesh.normals.len() == n && mesh.normals.iter().all(finite) {
            mesh.normals.clone()
        } else {
            crate::geom::vertex_normals(mesh)
        };
        let mut ids: Vec<u32> = (0..n as u32).collect();
        if n > n_samples.max(1) {
            crate::deform_graph::shuffle(&mut ids, 0x6e69_6370);
            ids.truncate(n_samples.max(1));
            ids.sort_unstable();
        }
        // Block pattern: node pairs sharing a sample, plus graph edges.
        let mut pairs: Vec<(u32, u32)> = (0..nn as u32).map(|k| (k, k)).collect();
        for &v in &ids {
            let w = &graph.vertex_weights[v as usize];
            for a in 0..w.len() {
                for b in a + 1..w.len() {
                    let (x, y) = (w[a].0.min(w[b].0), w[a].0.max(w[b].0));
                    pairs.push((x, y));
                }
            }
        }
        for (j, e) in graph.edges.iter().chain(&graph.links).enumerate() {
            let j = j % nn;
            for &(k, _) in e {
                let (x, y) = ((j as u32).min(k), (j as u32).max(k));
                pairs.push((x, y));
            }
        }
        // Order by column, then row.
        pairs.sort_unstable_by_key(|&(r, c)| (c, r));
        pairs.dedup();
        let mut col_block_start = vec![0usize; nn + 1];
        for &(_, c) in &pairs {
            col_block_start[c as usize + 1] += 1;
        }
        for i in 0..nn {
            col_block_start[i + 1] += col_block_start[i];
        }
        let block_id = |r: u32, c: u32| -> u32 {
            let (r, c) = (r.min(c), r.max(c));
            let s = &pairs[col_block_start[c as usize]..col_block_start[c as usize + 1]];
            let p = s.partition_point(|&(x, _)| x < r);
            (col_block_start[c as usize] + p) as u32
        };
        let mut samples = Vec::with_capacity(ids.len());
        let mut influences = Vec::new();
        let mut sample_blocks = Vec::with_capacity(ids.len());
        for &v in &ids {
            let w = &graph.vertex_weights[v as usize];
            let lo = influences.len();
            influences.extend(w.iter().copied());
            let mut b = Vec::with_capacity(w.len() * (w.len() + 1) / 2);
            for x in 0..w.len() {
                for y in x..w.len() {
                    b.push(block_id(w[x].0, w[y].0));
                }
            }
            sample_blocks.push(b);
            samples.push(Sample {
                vertex: v,
                rest: mesh.positions[v as usize],
                normal: rest_normals[v as usize],
                lo,
                hi: influences.len(),
            });
        }
        // Σα over the edges only: the links leave the ARAP term of a connected graph as it is.
        let alpha_sum: f64 = graph.edges.iter().flatten().map(|e| e.1).sum();
        let mut edges = Vec::new();
        if alpha_sum > 0.0 {
            let lists = graph.edges.iter().map(|e| (e, false));
            for (j, (e, link)) in lists
                .chain(graph.links.iter().map(|e| (e, true)))
                .enumerate()
            {
                for &(k, a) in e {
                    let j = (j % nn) as u32;
                    edges.push(Edge {
                        j,
                        k,
                        c: a / alpha_sum,
                        link,
                        d: graph.nodes[k as usize] - graph.nodes[j as usize],
                        jj: block_id(j, j),
                        kk: block_id(k, k),
                        jk: block_id(j, k),
                    });
                }
            }
        }
        // Scalar CSC pattern of the upper triangle.
        let dim = 6 * nn;
        let mut col_ptr = Vec::with_capacity(dim + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0usize);
        for c in 0..nn {
            for b in 0..6 {
                for &(r, _) in &pairs[col_block_start[c]..col_block_start[c + 1]] {
                    let r = r as usize;
                    let rows = if r == c { b + 1 } else { 6 };
                    for a in 0..rows {
                        row_idx.push(6 * r + a);
                    }
                }
                col_ptr.push(row_idx.len());
            }
        }
        let symbolic = SymbolicSparseColMat::new_checked(dim, dim, col_ptr, None, row_idx);
        let llt_symbolic = factorize_symbolic_cholesky(
            symbolic.as_ref(),
            Side::Upper,
            Default::default(),
            Default::default(),
        )
        .map_err(|e| NodeError::Other(format!("NICP: symbolic Cholesky: {e:?}")))?;
        let spacing = median_spacing(&samples);
        Ok(Problem {
            graph,
            rest: &mesh.positions,
            samples,
            influences,
            sample_blocks,
            edges,
            blocks: pairs,
            col_block_start,
            symbolic,
            llt_symbolic,
            normal_sign: None,
            spacing,
        })
    }

    fn n_nodes(&self) -> usize {
        self.graph.nodes.len()
    }

    /// Eq. 2 for a point with its influences.
    fn deform(&self, rest: &V3, infl: &[(u32, f64)], x: &NodeTransforms) -> V3 {
        infl.iter()
            .map(|&(k, w)| {
                let g = self.graph.nodes[k as usize];
                w * (x.rotations[k as usize] * (rest - g) + g + x.translations[k as usize])
            })
            .sum()
    }

    fn deform_normal(&self, n: &V3, infl: &[(u32, f64)], x: &NodeTransforms) -> V3 {
        let m: V3 = infl
            .iter()
            .map(|&(k, w)| w * (x.rotations[k as usize] * n))
            .sum();
        m.try_normalize(1e-12).unwrap_or_else(V3::zeros)
    }

    /// All mesh vertices deformed by `x` (Eq. 2).
    pub fn deform_all(&self, x: &NodeTransforms) -> Vec<V3> {
        self.rest
            .par_iter()
            .zip(self.graph.vertex_weights.par_iter())
            .map(|(v, w)| self.deform(v, w, x))
            .collect()
    }

    fn deformed_samples(&self, x: &NodeTransforms) -> Vec<(V3, V3)> {
        self.samples
            .par_iter()
            .with_min_len(256)
            .map(|s| {
                let infl = &self.influences[s.lo..s.hi];
                (
                    self.deform(&s.rest, infl, x),
                    self.deform_normal(&s.normal, infl, x),
                )
            })
            .collect()
    }

    /// Decide the sign between the source normals and the (oriented) normals of the source frame's cloud.
    pub fn orient_normals(&mut self, target: &Target, max_distance: f64) {
        self.normal_sign = None;
        if !target.oriented {
            return;
        }
        let (mut agree, mut disagree) = (0usize, 0usize);
        for s in &self.samples {
            let (i, d) = target.nearest(&s.rest);
            if d > max_distance {
                continue;
            }
            let c = s.normal.dot(&target.normals[i]);
            if c > 0.5 {
                agree += 1;
            } else if c < -0.5 {
                disagree += 1;
            }
        }
        let tot = agree + disagree;
        if tot >= 10 {
            let f = agree as f64 / tot as f64;
            if f > 0.75 {
                self.normal_sign = Some(1.0);
            } else if f < 0.25 {
                self.normal_sign = Some(-1.0);
            }
        }
    }

    /// The sign between source and frame normals to compare with (None: compare |cos|).
    fn sign_for(&self, target: &Target) -> Option<f64> {
        if target.oriented {
            self.normal_sign
        } else {
            None
        }
    }

    /// Closest-point correspondences with distance / normal gating and Huber weights.
    fn correspond(&self, target: &Target, x: &NodeTransforms, p: &NicpParams) -> Vec<Option<Corr>> {
        self.correspond_at(target, &self.deformed_samples(x), p)
    }

    /// [`Problem::correspond`] for already deformed samples `def` (position, normal).
    fn correspond_at(
        &self,
        target: &Target,
        def: &[(V3, V3)],
        p: &NicpParams,
    ) -> Vec<Option<Corr>> {
        let sign = self.sign_for(target);
        let gate = NormalGate::new(sign, p);
        let view = target.view.as_ref().filter(|_| p.occlusion_gate);
        def.par_iter()
            .with_min_len(256)
            .map(|(v, n)| {
                if let Some(view) = view {
                    if view.classify(v, p.visibility_margin, f64::INFINITY)
                        == visibility::Seen::Occluded
                    {
                        return None;
                    }
                }
                let (i, d) = target.nearest_with_normal(v, sign.map(|s| s * n));
                if d > p.max_distance {
                    return None;
                }
                gate.corr(target.points[i], target.normals[i], n, d, p.huber)
            })
            .collect()
    }

    /// Forward and backward correspondences at `x` (the samples deformed once, both searches in parallel) and the
    /// per-edge ARAP weights they imply.
    fn correspondences(&self, target: &Target, x: &NodeTransforms, p: &NicpParams) -> Corrs {
        let def = self.deformed_samples(x);
        let ((fwd, back), free) = rayon::join(
            || {
                rayon::join(
                    || self.correspond_at(target, &def, p),
                    || self.correspond_backward(target, &def, p),
                )
            },
            || self.correspond_free_space(target, &def, p),
        );
        Corrs {
            arap: self.arap_weights(&fwd, p),
            back,
            free,
            fwd,
        }
    }

    /// Free-space correspondences ([`visibility`]): every sample the frame's camera would have seen where it saw
    /// nothing (in front of the observed depth, or outside the silhouette) is pulled to the nearest place it may
    /// be, along the pull's direction; Huber-weighted, no distance gate. `psi` carries `w_free_space`.
    fn correspond_free_space(
        &self,
        target: &Target,
        def: &[(V3, V3)],
        p: &NicpParams,
    ) -> Vec<(u32, Corr)> {
        let Some(view) = target.view.as_ref().filter(|_| p.w_free_space > 0.0) else {
            return Vec::new();
        };
        def.par_iter()
            .enumerate()
            .with_min_len(256)
            .filter_map(|(i, (v, _))| {
                match view.classify(v, p.visibility_margin, p.silhouette_margin_px) {
                    visibility::Seen::FreeSpace { q } => {
                        let d = (q - v).norm();
                        let m = (q - v).try_normalize(1e-12)?;
                        let psi = if d <= p.huber { 1.0 } else { p.huber / d };
                        Some((
                            i as u32,
                            Corr {
                                q,
                                m,
                                psi: psi * p.w_free_space,
                            },
                        ))
                    }
                    _ => None,
                }
            })
            .collect()
    }

    /// Backward correspondences: a strided subset of the frame's points, each matched to its closest deformed
    /// sample (same gates as the forward ones, the frame point's normal in the plane term). `psi` carries the
    /// term's weight relative to the forward term.
    fn correspond_backward(
        &self,
        target: &Target,
        def: &[(V3, V3)],
        p: &NicpParams,
    ) -> Vec<(u32, Corr)> {
        if p.w_backward <= 0.0 || def.is_empty() || target.points.is_empty() {
            return Vec::new();
        }
        let pts: Vec<[f64; 3]> = def.iter().map(|(v, _)| [v.x, v.y, v.z]).collect();
        let Ok(tree) = ImmutableKdTree::<f64, 3>::new_from_slice(&pts) else {
            return Vec::new();
        };
        let gate = NormalGate::new(self.sign_for(target), p);
        let stride = (target.points.len() / p.backward_samples.max(1)).max(1);
        let n_back = target.points.len().div_ceil(stride);
        let scale = p.w_backward * self.samples.len() as f64 / n_back.max(1) as f64;
        (0..target.points.len())
            .into_par_iter()
            .step_by(stride)
            .filter_map(|j| {
                let q = target.points[j];
                let r = tree
                    .query(&[q.x, q.y, q.z])
                    .nearest_one::<SquaredEuclidean<f64>>()
                    .execute();
                let d = r.distance.max(0.0).sqrt();
                if d > p.max_distance * p.backward_gate || d < p.backward_min_spacing * self.spacing
                {
                    return None;
                }
                let (_, n) = def[r.item as usize];
                let c = gate.corr(q, target.normals[j], &n, d, p.huber)?;
                Some((
                    r.item as u32,
                    Corr {
                        psi: c.psi * scale,
                        ..c
                    },
                ))
            })
            .collect()
    }

    fn data_matrix(&self, c: &Corr, p: &NicpParams) -> M3 {
        let s = c.psi / self.samples.len() as f64;
        s * (p.w_point * M3::identity() + p.w_plane * c.m * c.m.transpose())
    }

    /// Energy of Eq. 4 for fixed correspondences.
    fn energy(&self, x: &NodeTransforms, corr: &Corrs, p: &NicpParams) -> f64 {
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
        back.iter().sum::<f64>() + self.data_fwd(x, &corr.fwd, p) + self.arap_energy(x, &corr.arap)
    }

    /// Energy with the forward correspondences and the uniform ARAP weight (frame statistics).
    fn energy_fwd(&self, x: &NodeTransforms, corr: &[Option<Corr>], p: &NicpParams) -> f64 {
        let w = self.uniform_weights(p.w_arap);
        self.data_fwd(x, corr, p) + self.arap_energy(x, &w)
    }

    /// `w` on every edge, 0 on the island links (they hold only at unseen nodes).
    fn uniform_weights(&self, w: f64) -> Vec<f64> {
        self.edges
            .iter()
            .map(|e| if e.link { 0.0 } else { w })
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
    /// forward correspondence. Edges between well-seen nodes get `w_arap`, edges at unseen nodes `w_arap_unseen`;
    /// island links get `w_island` at an unseen node and nothing between seen ones.
    fn arap_weights(&self, fwd: &[Option<Corr>], p: &NicpParams) -> Vec<f64> {
        let nn = self.n_nodes();
        let (mut seen, mut all) = (vec![0.0f64; nn], vec![0.0f64; nn]);
        for (s, c) in self.samples.iter().zip(fwd) {
            for &(k, w) in &self.influences[s.lo..s.hi] {
                all[k as usize] += w;
                if c.is_some() {
                    seen[k as usize] += w;
                }
            }
        }
        let support: Vec<f64> = seen
            .iter()
            .zip(&all)
            .map(|(s, a)| if *a > 0.0 { s / a } else { 0.0 })
            .collect();
        self.edges
            .iter()
            .map(|e| {
                let u = 1.0 - support[e.j as usize].min(support[e.k as usize]);
                if e.link {
                    p.w_island * u * u
                } else {
                    p.w_arap + (p.w_arap_unseen - p.w_arap) * u * u
                }
            })
            .collect()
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
    fn assemble(&self, x: &NodeTransforms, corr: &Corrs, p: &NicpParams) -> (Vec<M6>, Vec<f64>) {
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
        (blocks, grad)
    }

    /// The diagonal shift of the damped system `A + λ D`: λ·max(A_ii, floor) + floor per unknown (the floor keeps
    /// nodes without data or edges solvable).
    fn damping(&self, blocks: &[M6], lambda: f64) -> Vec<f64> {
        let nn = self.n_nodes();
        let diag = |c: usize| &blocks[self.col_block_start[c + 1] - 1];
        let max_diag = (0..nn)
            .flat_map(|c| (0..6).map(move |a| diag(c)[(a, a)]))
            .fold(0.0f64, f64::max);
        let floor = 1e-9 * max_diag + 1e-15;
        (0..6 * nn)
            .map(|i| lambda * diag(i / 6)[(i % 6, i % 6)].max(floor) + floor)
            .collect()
    }

    /// Numeric Cholesky factor (the values of L) of `A + diag(shift)`, on the fixed symbolic analysis.
    fn factorize(&self, blocks: &[M6], shift: &[f64]) -> Result<Vec<f64>, String> {
        let nn = self.n_nodes();
        let mut vals = Vec::with_capacity(self.symbolic.row_idx().len());
        for c in 0..nn {
            for b in 0..6 {
                for (bi, &(r, _)) in self.blocks
                    [self.col_block_start[c]..self.col_block_start[c + 1]]
                    .iter()
                    .enumerate()
                {
                    let blk = &blocks[self.col_block_start[c] + bi];
                    if r as usize == c {
                        for a in 0..=b {
                            let shifted = if a == b { shift[6 * c + b] } else { 0.0 };
                            vals.push(blk[(a, b)] + shifted);
                        }
                    } else {
                        for a in 0..6 {
                            vals.push(blk[(a, b)]);
                        }
                    }
                }
            }
        }
        let mat = SparseColMatRef::new(self.symbolic.as_ref(), &vals);
        // Sequential: the system is small (6 × nodes) and rayon's fork/join costs more than it saves here.
        let sym = &self.llt_symbolic;
        let mut mem = MemBuffer::try_new(
            sym.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()),
        )
        .map_err(|e| format!("{e:?}"))?;
        let mut l_values = vec![0.0f64; sym.len_val()];
        sym.factorize_numeric_llt(
            &mut l_values,
            mat,
            Side::Upper,
            Default::default(),
            Par::Seq,
            MemStack::new(&mut mem),
            Default::default(),
        )
        .map_err(|e| format!("{e:?}"))?;
        Ok(l_values)
    }

    /// `rhs ← (L Lᵀ)⁻¹ rhs` with the factor values `l`, using the scratch `mem` (from [`Problem::solve_scratch`]).
    fn solve_factor(&self, l: &[f64], rhs: &mut [f64], mem: &mut MemBuffer) {
        let llt = LltRef::<usize, f64>::new(&self.llt_symbolic, l);
        let n = rhs.len();
        let mut m = faer::MatMut::from_column_major_slice_mut(rhs, n, 1);
        llt.solve_in_place_with_conj(Conj::No, m.as_mut(), Par::Seq, MemStack::new(mem));
    }

    /// Scratch for [`Problem::solve_factor`].
    fn solve_scratch(&self) -> Result<MemBuffer, String> {
        MemBuffer::try_new(self.llt_symbolic.solve_in_place_scratch::<f64>(1, Par::Seq))
            .map_err(|e| format!("{e:?}"))
    }

    /// `(A + diag(shift)) x` from the upper-triangle blocks.
    fn matvec(&self, blocks: &[M6], shift: &[f64], x: &[f64]) -> Vec<f64> {
        let mut y: Vec<f64> = x.iter().zip(shift).map(|(x, s)| x * s).collect();
        for c in 0..self.n_nodes() {
            let xc = nalgebra::Vector6::from_column_slice(&x[6 * c..6 * c + 6]);
            for bi in self.col_block_start[c]..self.col_block_start[c + 1] {
                let r = self.blocks[bi].0 as usize;
                let blk = &blocks[bi];
                let yr = blk * xc;
                for d in 0..6 {
                    y[6 * r + d] += yr[d];
                }
                if r != c {
                    let xr = nalgebra::Vector6::from_column_slice(&x[6 * r..6 * r + 6]);
                    let yc = blk.transpose() * xr;
                    for d in 0..6 {
                        y[6 * c + d] += yc[d];
                    }
                }
            }
        }
        y
    }

    /// Solve (A + λ D) δ = −g. With a factor from an earlier iteration of the frame (`factor`), by conjugate
    /// gradients preconditioned with it: between iterations the matrix changes little (correspondences creep), so
    /// a few triangular solves replace a new factorisation. When that does not reach the tolerance (or there is no
    /// factor yet) the matrix is factorised afresh, solved directly, and the factor kept.
    fn solve(
        &self,
        blocks: &[M6],
        grad: &[f64],
        lambda: f64,
        factor: &mut Option<Vec<f64>>,
    ) -> Result<Vec<f64>, String> {
        let shift = self.damping(blocks, lambda);
        let mut mem = self.solve_scratch()?;
        let b: Vec<f64> = grad.iter().map(|g| -g).collect();
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let finite = |v: Vec<f64>| {
            if v.iter().all(|v| v.is_finite()) {
                Ok(v)
            } else {
                Err("non-finite step".to_string())
            }
        };
        if let Some(l) = factor.as_deref() {
            let bb = dot(&b, &b);
            let tol2 = PCG_TOLERANCE * PCG_TOLERANCE * bb;
            let mut x = vec![0.0; b.len()];
            let mut r = b.clone();
            let mut z = r.clone();
            self.solve_factor(l, &mut z, &mut mem);
            let mut p = z.clone();
            let mut rz = dot(&r, &z);
            for _ in 0..PCG_MAX_ITERATIONS {
                let ap = self.matvec(blocks, &shift, &p);
                let pap = dot(&p, &ap);
                if !(pap > 0.0) || !rz.is_finite() {
                    break;
                }
                let alpha = rz / pap;
                for i in 0..x.len() {
                    x[i] += alpha * p[i];
                    r[i] -= alpha * ap[i];
                }
                if dot(&r, &r) <= tol2 {
                    return finite(x);
                }
                z.copy_from_slice(&r);
                self.solve_factor(l, &mut z, &mut mem);
                let rz_new = dot(&r, &z);
                let beta = rz_new / rz;
                rz = rz_new;
                for i in 0..p.len() {
                    p[i] = z[i] + beta * p[i];
                }
            }
        }
        let l = self.factorize(blocks, &shift)?;
        let mut x = b;
        self.solve_factor(&l, &mut x, &mut mem);
        *factor = Some(l);
        finite(x)
    }

    fn apply(&self, x: &NodeTransforms, delta: &[f64]) -> NodeTransforms {
        let mut out = x.clone();
        for k in 0..self.n_nodes() {
            let w = V3::new(delta[6 * k], delta[6 * k + 1], delta[6 * k + 2]);
            let t = V3::new(delta[6 * k + 3], delta[6 * k + 4], delta[6 * k + 5]);
            let r = Rotation3::new(w).into_inner() * x.rotations[k];
            // Re-orthonormalise against drift.
            out.rotations[k] = crate::geom::rotation_from_covariance(&r.transpose());
            out.translations[k] += t;
        }
        out
    }

    /// Compose a rigid motion (Q, s) onto every node: v'' = Q v' + s.
    fn compose_rigid(&self, x: &mut NodeTransforms, q: &M3, s: &V3) {
        for k in 0..self.n_nodes() {
            let g = self.graph.nodes[k];
            x.rotations[k] = q * x.rotations[k];
            x.translations[k] = q * (g + x.translations[k]) + s - g;
        }
    }

    /// Trimmed rigid ICP (closest half of the samples, Kabsch) when the frame moved far.
    fn rigid_align(&self, target: &Target, x: &mut NodeTransforms, p: &NicpParams) {
        let sigma = self.graph.sigma;
        // A subset of the samples is plenty for 6 unknowns.
        let stride = (self.samples.len() / 1500).max(1);
        for it in 0..p.rigid_iterations {
            let def: Vec<V3> = self
                .samples
                .par_iter()
                .step_by(stride)
                .map(|s| self.deform(&s.rest, &self.influences[s.lo..s.hi], x))
                .collect();
            let near: Vec<(V3, V3, f64)> = def
                .par_iter()
                .with_min_len(256)
                .map(|v| {
                    let (i, d) = target.nearest(v);
                    (*v, target.points[i], d)
                })
                .collect();
            let mut ds: Vec<f64> = near.iter().map(|n| n.2).collect();
            let q25 = quantile(&mut ds, 0.25);
            if it == 0 && q25 <= p.rigid_trigger * sigma {
                return;
            }
            let med = quantile(&mut ds, 0.5);
            let (src, dst): (Vec<V3>, Vec<V3>) = near
                .iter()
                .filter(|n| n.2 <= med)
                .map(|n| (n.0, n.1))
                .unzip();
            if src.len() < 3 {
                return;
            }
            // A fit that is not finite (overflowing points) leaves the transforms as they are.
            let Some(t) = crate::geom::kabsch(&src, &dst, None) else {
                return;
            };
            let q = t.rotation.to_rotation_matrix().into_inner();
            let s = t.translation.vector;
            self.compose_rigid(x, &q, &s);
            if t.rotation.angle() < 1e-5 && s.norm() < 1e-4 * sigma {
                return;
            }
        }
    }

    /// One Levenberg–Marquardt step for fixed correspondences: solve the damped normal equations, and accept the
    /// step if the energy does not rise (λ ÷ 3), else retry with λ × 8 (up to 8 times). Returns the new transforms,
    /// the step, and the energies before and after; None when no step lowers the energy.
    fn lm_step(
        &self,
        x: &NodeTransforms,
        corr: &Corrs,
        p: &NicpParams,
        lambda: &mut f64,
        factor: &mut Option<Vec<f64>>,
    ) -> Option<(NodeTransforms, Vec<f64>, f64, f64)> {
        let (blocks, grad) = self.assemble(x, corr, p);
        let e0 = self.energy(x, corr, p);
        for _ in 0..8 {
            if let Ok(delta) = self.solve(&blocks, &grad, *lambda, factor) {
                let xn = self.apply(x, &delta);
                let e1 = self.energy(&xn, corr, p);
                if e1 <= e0 {
                    *lambda = (*lambda / 3.0).max(1e-12);
                    return Some((xn, delta, e0, e1));
                }
            }
            *lambda *= 8.0;
        }
        None
    }

    /// Register one frame starting from `init` (the previous frame's result).
    pub fn register_frame(
        &self,
        target: &Target,
        init: &NodeTransforms,
        p: &NicpParams,
    ) -> (NodeTransforms, FrameStats) {
        let mut x = init.clone();
        if p.rigid_iterations > 0 {
            self.rigid_align(target, &mut x, p);
        }
        let mut lambda = p.lm_lambda;
        let mut iterations = 0;
        let mut converged = false;
        let mut last_corr = None;
        let mut factor = None;
        let tol_t = 1e-4 * self.graph.sigma;
        for it in 0..p.iterations {
            // Coarse to fine: the correspondence gate starts at 3 × max_distance and shrinks to it by the third
            // iteration, so that parts that moved farther than the gate are still caught.
            let gate = NicpParams {
                max_distance: p.max_distance * (3.0 - it as f64).max(1.0),
                ..p.clone()
            };
            let corr = self.correspondences(target, &x, &gate);
            if corr.fwd.iter().all(Option::is_none) && corr.back.is_empty() && corr.free.is_empty()
            {
                last_corr = Some(corr.fwd);
                break;
            }
            iterations += 1;
            let accepted =
                self.lm_step(&x, &corr, p, &mut lambda, &mut factor)
                    .map(|(xn, delta, e0, e1)| {
                        let (mut rot, mut tra) = (0.0f64, 0.0f64);
                        for (i, v) in delta.iter().enumerate() {
                            if i % 6 < 3 {
                                rot = rot.max(v.abs());
                            } else {
                                tra = tra.max(v.abs());
                            }
                        }
                        let small = (rot < 1e-4 && tra < tol_t) || e0 - e1 < p.tolerance * e0;
                        (xn, small)
                    });
            last_corr = Some(corr.fwd);
            match accepted {
                None => {
                    converged = true;
                    break;
                }
                Some((xn, small)) => {
                    x = xn;
                    if small {
                        converged = true;
                        break;
                    }
                }
            }
        }
        // Stats over the last correspondence set, evaluated at the final transforms (saves a kd-tree pass).
        let corr = match last_corr {
            Some(c) => c,
            None => self.correspond(target, &x, p),
        };
        let stats = self.stats_for(&x, &corr, p, iterations, converged);
        (x, stats)
    }

    /// Truncated symmetric chamfer distance between the deformed samples and the frame's points (a strided subset
    /// of `backward_samples`), each distance capped at `tau`: the mean of min(d, τ)² over the samples plus the
    /// same over the frame points; and the fraction of the frame points farther than τ from every sample
    /// (unexplained). Gate-free, so poses reached from different starts compare fairly.
    pub fn chamfer_score(
        &self,
        target: &Target,
        x: &NodeTransforms,
        tau: f64,
        backward_samples: usize,
    ) -> (f64, f64) {
        let def: Vec<V3> = self.deformed_samples(x).into_iter().map(|d| d.0).collect();
        if def.is_empty() || target.points.is_empty() {
            return (0.0, 0.0);
        }
        let cap = |d: f64| d.min(tau).powi(2);
        let fwd: f64 = def
            .par_iter()
            .with_min_len(256)
            .map(|v| cap(target.nearest(v).1))
            .sum::<f64>()
            / def.len() as f64;
        let Ok(tree) = crate::skeleton::kd_tree(&def) else {
            return (fwd, 0.0);
        };
        let stride = (target.points.len() / backward_samples.max(1)).max(1);
        let back: Vec<f64> = (0..target.points.len())
            .into_par_iter()
            .step_by(stride)
            .map(|j| {
                let q = target.points[j];
                tree.query(&[q.x, q.y, q.z])
                    .nearest_one::<SquaredEuclidean<f64>>()
                    .execute()
                    .distance
                    .max(0.0)
                    .sqrt()
            })
            .collect();
        let n = back.len().max(1) as f64;
        let unexplained = back.iter().filter(|&&d| d > tau).count() as f64 / n;
        (
            fwd + back.iter().map(|&d| cap(d)).sum::<f64>() / n,
            unexplained,
        )
    }

    /// Register one frame from the previous one (`prev`; `prev2` the one before, for the prediction), with the
    /// rescue of `rescue_trigger`: when the registered pose leaves too much of the frame unexplained, the
    /// constant-velocity prediction and a pass with a far-reaching backward term are registered too, and the
    /// pose with the lowest [`Problem::chamfer_score`] is kept.
    pub fn register_frame_rescued(
        &self,
        target: &Target,
        prev: &NodeTransforms,
        prev2: Option<&NodeTransforms>,
        p: &NicpParams,
    ) -> Result<(NodeTransforms, FrameStats), NodeError> {
        let first = self.register_frame(target, prev, p);
        if p.rescue_trigger <= 0.0 {
            return Ok(first);
        }
        let score =
            |x: &NodeTransforms| self.chamfer_score(target, x, p.max_distance, p.backward_samples);
        let (s0, unexplained) = score(&first.0);
        if unexplained <= p.rescue_trigger {
            return Ok(first);
        }
        let mut best = (s0, first);
        let mut tries = Vec::new();
        if p.rescue_gate > 0.0 {
            let far = NicpParams {
                backward_gate: p.rescue_gate,
                ..p.clone()
            };
            tries.push(self.register_frame(target, &best.1 .0, &far));
        }
        if let Some(p2) = prev2 {
            tries.push(self.register_frame(target, &extrapolate(p2, prev)?, p));
        }
        for t in tries {
            let s = score(&t.0).0;
            if s < best.0 {
                best = (s, t);
            }
        }
        Ok(best.1)
    }

    /// Eq. 4 at `x` with correspondences found at `x` (diagnostics: compare the energy of two poses).
    pub fn icp_energy(&self, target: &Target, x: &NodeTransforms, p: &NicpParams) -> f64 {
        self.energy(x, &self.correspondences(target, x, p), p)
    }

    /// Fit the node transforms to known target positions of the mesh vertices (`targets[v]`, None: no target),
    /// point-to-point with a uniform ARAP weight `w_arap`: the best the deformation graph can do with perfect
    /// correspondences (diagnostics: the representation floor of a tracking error).
    pub fn fit_known(
        &self,
        init: &NodeTransforms,
        targets: &[Option<V3>],
        w_arap: f64,
        iterations: u32,
    ) -> NodeTransforms {
        let p = NicpParams {
            w_point: 1.0,
            w_plane: 0.0,
            ..Default::default()
        };
        let corr = Corrs {
            fwd: self
                .samples
                .iter()
                .map(|s| {
                    targets
                        .get(s.vertex as usize)
                        .copied()
                        .flatten()
                        .map(|q| Corr {
                            q,
                            m: V3::zeros(),
                            psi: 1.0,
                        })
                })
                .collect(),
            back: Vec::new(),
            free: Vec::new(),
            arap: self.uniform_weights(w_arap),
        };
        let mut x = init.clone();
        let mut lambda = p.lm_lambda;
        let mut factor = None;
        for _ in 0..iterations {
            let next = self
                .lm_step(&x, &corr, &p, &mut lambda, &mut factor)
                .map(|r| r.0);
            match next {
                Some(xn) => x = xn,
                None => break,
            }
        }
        x
    }

    fn frame_stats(
        &self,
        target: &Target,
        x: &NodeTransforms,
        p: &NicpParams,
        iterations: u32,
        converged: bool,
    ) -> FrameStats {
        let corr = self.correspond(target, x, p);
        self.stats_for(x, &corr, p, iterations, converged)
    }

    fn stats_for(
        &self,
        x: &NodeTransforms,
        corr: &[Option<Corr>],
        p: &NicpParams,
        iterations: u32,
        converged: bool,
    ) -> FrameStats {
        let d2: Vec<f64> = self
            .samples
            .par_iter()
            .zip(corr.par_iter())
            .with_min_len(256)
            .filter_map(|(s, c)| {
                c.as_ref().map(|c| {
                    (self.deform(&s.rest, &self.influences[s.lo..s.hi], x) - c.q).norm_squared()
                })
            })
            .collect();
        let residual = if d2.is_empty() {
            0.0
        } else {
            (d2.iter().sum::<f64>() / d2.len() as f64).sqrt()
        };
        FrameStats {
            residual,
            energy: self.energy_fwd(x, corr, p),
            iterations,
            inlier_fraction: d2.len() as f64 / self.samples.len().max(1) as f64,
            converged,
        }
    }
}

/// The normal-compatibility test shared by forward and backward correspondences.
struct NormalGate {
    sign: Option<f64>,
    cos_max: f64,
}

impl NormalGate {
    fn new(sign: Option<f64>, p: &NicpParams) -> Self {
        NormalGate {
            sign,
            cos_max: p.max_normal_angle_deg.to_radians().cos(),
        }
    }

    /// The correspondence to frame point `q` (normal `m`) of a sample with normal `n` at distance `d`, unless the
    /// normals disagree; Huber-weighted with threshold `huber`.
    fn corr(&self, q: V3, m: V3, n: &V3, d: f64, huber: f64) -> Option<Corr> {
        if n.norm_squared() > 0.0 && m.norm_squared() > 0.0 {
            let c = n.dot(&m) / m.norm();
            let c = match self.sign {
                Some(s) => s * c,
                None => c.abs(),
            };
            if c < self.cos_max {
                return None;
            }
        }
        Some(Corr {
            q,
            m: m.try_normalize(1e-12).unwrap_or_else(V3::zeros),
            psi: if d <= huber { 1.0 } else { huber / d },
        })
    }
}

/// Forward correspondences (one per sample, if any) and backward ones (sample, correspondence).
struct Corrs {
    fwd: Vec<Option<Corr>>,
    back: Vec<(u32, Corr)>,
    /// Free-space pulls (sample, correspondence); empty unless `w_free_space` > 0 and the frame has a view.
    free: Vec<(u32, Corr)>,
    /// ARAP weight per edge.
    arap: Vec<f64>,
}

#[derive(Clone, Copy, Debug)]
struct Corr {
    q: V3,
    m: V3,
    psi: f64,
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    let (_, m, _) = v.select_nth_unstable_by(i, |a, b| a.total_cmp(b));
    *m
}

fn digest_of<T: Serialize>(v: &T) -> Result<Digest, NodeError> {
    bincode::serialize(v)
        .map(|b| Digest::of(&b))
        .map_err(|e| NodeError::Other(format!("NICP: encoding for the cache key: {e}")))
}

/// What [`track_memo`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MemoReport {
    /// Frames registered in this call.
    pub computed: usize,
    /// Frames taken from the memo.
    pub reused: usize,
}

/// Track `mesh` through `clouds` (no memo).
pub fn track(
    mesh: &Mesh,
    graph: &DeformGraph,
    clouds: &PointClouds,
    p: &NicpParams,
) -> Result<Trajectory, NodeError> {
    track_memo(
        mesh,
        graph,
        clouds,
        p,
        &|_| None,
        &|_, _| {},
        &mut |_, _| Ok(()),
    )
    .map(|r| r.0)
}

/// Track `mesh` through `clouds`, memoising each frame through `get`/`put` under a key chained on the previous
/// frame's key: hash(node version, params, mesh, graph, this frame's cloud, previous key). `on_frame(t, T)` is
/// called before each frame (progress, cancellation).
pub fn track_memo(
    mesh: &Mesh,
    graph: &DeformGraph,
    clouds: &PointClouds,
    p: &NicpParams,
    get: &dyn Fn(&Digest) -> Option<Vec<u8>>,
    put: &dyn Fn(&Digest, &[u8]),
    on_frame: &mut dyn FnMut(usize, usize) -> Result<(), NodeError>,
) -> Result<(Trajectory, MemoReport), NodeError> {
    validate_inputs(mesh, graph)?;
    if clouds.frames.is_empty() {
        return Err(err("no point-cloud frames"));
    }
    for (t, c) in clouds.frames.iter().enumerate() {
        validate_cloud(t, c)?;
    }
    let check = |name: &str, v: f64| {
        if v.is_finite() {
            Ok(())
        } else {
            Err(err(format!("param `{name}` is not finite")))
        }
    };
    check("w_point", p.w_point)?;
    check("w_plane", p.w_plane)?;
    check("w_arap", p.w_arap)?;
    check("max_distance", p.max_distance)?;
    check("huber", p.huber)?;
    let camera_center = clouds.camera.as_ref().map(|c| {
        V3::new(
            c.cam_to_world[(0, 3)],
            c.cam_to_world[(1, 3)],
            c.cam_to_world[(2, 3)],
        )
    });
    let nn = graph.nodes.len();
    let mut base = KeyHasher::new();
    base.str("t4d/NICP").u64(NODE_VERSION as u64);
    // Every param, by name: a new param can never be left out of the per-frame keys.
    base.digest(&digest_of(&p.to_map())?)
        .digest(&digest_of(mesh)?)
        .digest(&digest_of(graph)?);

    let n_frames = clouds.frames.len();
    let mut problem: Option<Problem> = None;
    let mut report = MemoReport::default();
    let mut prev_key = Digest([0; 32]);
    let mut prev = NodeTransforms::identity(nn);
    let mut prev2: Option<NodeTransforms> = None;
    let mut traj = Trajectory {
        fps: clouds.fps,
        ..Default::default()
    };
    for (t, cloud) in clouds.frames.iter().enumerate() {
        on_frame(t, n_frames)?;
        let mut h = KeyHasher::new();
        h.digest(&base.finish())
            .digest(&digest_of(cloud)?)
            .digest(&prev_key);
        let key = h.finish();
        let cached = get(&key)
            .and_then(|b| bincode::deserialize::<FrameRecord>(&b).ok())
            .filter(|r| {
                r.transforms.rotations.len() == nn && r.transforms.translations.len() == nn
            });
        let rec = match cached {
            Some(r) => {
                report.reused += 1;
                r
            }
            None => {
                if problem.is_none() {
                    let mut pr = Problem::new(mesh, graph, p.samples)?;
                    let t0 = Target::new(&clouds.frames[0], camera_center, 0, 0.0)?;
                    pr.orient_normals(&t0, p.max_distance);
                    problem = Some(pr);
                }
                let pr = problem
                    .as_ref()
                    .ok_or_else(|| NodeError::Other("NICP: setup failed".into()))?;
                let mut target = Target::new(cloud, camera_center, t, p.normal_search)?;
                if p.w_free_space > 0.0 || p.occlusion_gate {
                    target = target.with_view(cloud, clouds.camera.as_ref());
                }
                let rec = if t == 0 {
                    // Frame 0 is the source frame: identity transforms, stats against its cloud.
                    let x = NodeTransforms::identity(nn);
                    let stats = pr.frame_stats(&target, &x, p, 0, true);
                    FrameRecord {
                        transforms: x,
                        stats,
                    }
                } else {
                    let (x, stats) = match (&prev2, p.predict) {
                        (Some(p2), true) => pr.register_frame(&target, &extrapolate(p2, &prev)?, p),
                        _ => pr.register_frame_rescued(&target, &prev, prev2.as_ref(), p)?,
                    };
                    FrameRecord {
                        transforms: x,
                        stats,
                    }
                };
                if let Ok(b) = bincode::serialize(&rec) {
                    put(&key, &b);
                }
                report.computed += 1;
                rec
            }
        };
        prev2 = Some(std::mem::replace(&mut prev, rec.transforms.clone()));
        prev_key = key;
        traj.stats.push(rec.stats);
        traj.node_rotations.push(rec.transforms.rotations);
        traj.node_translations.push(rec.transforms.translations);
    }
    // Vertex positions (Eq. 2) for every frame.
    let weights = &graph.vertex_weights;
    let deform_all = |t: usize| -> Vec<V3> {
        let (rs, ts) = (&traj.node_rotations[t], &traj.node_translations[t]);
        mesh.positions
            .par_iter()
            .zip(weights.par_iter())
            .map(|(v, w)| {
                w.iter()
                    .map(|&(k, wt)| {
                        let g = graph.nodes[k as usize];
                        wt * (rs[k as usize] * (v - g) + g + ts[k as usize])
                    })
                    .sum()
            })
            .collect()
    };
    traj.positions = (0..n_frames).map(deform_all).collect();
    Ok((traj, report))
}

/// Non-rigid ICP node.
pub struct Nicp;

impl Node for Nicp {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "NICP",
            NODE_VERSION,
            "Registration",
            "Tracks the source mesh through every frame: embedded deformation graph, point-to-point + \
             point-to-plane data term with ARAP (Eq. 4), Levenberg–Marquardt with a sparse Cholesky, warm start; \
             memoised per frame.",
        )
        .input("mesh", PortType::Mesh, "source mesh (frame 0)")
        .input("graph", PortType::DeformGraph, "deformation graph of the mesh")
        .input("clouds", PortType::PointClouds, "one point cloud per frame (frame 0 = source frame)")
        .output("trajectory", PortType::Trajectory, "tracked vertex positions and node transforms")
        .params::<NicpParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: NicpParams = ctx.params()?;
        let mesh = inputs.get::<Mesh>("mesh")?;
        let graph = inputs.get::<DeformGraph>("graph")?;
        let clouds = inputs.get::<PointClouds>("clouds")?;
        let (traj, _) = track_memo(
            &mesh,
            &graph,
            &clouds,
            &p,
            &|k| ctx.sub_get(k),
            &|k, b| ctx.sub_put(k, b),
            &mut |t, n| {
                ctx.check_cancel()?;
                ctx.progress(t as f64 / n as f64, format!("frame {t}/{n}"));
                Ok(())
            },
        )
        .map_err(|e| match e {
            NodeError::Invalid(m) => NodeError::Invalid(format!("node `{}`: {m}", ctx.node_id())),
            e => e,
        })?;
        ctx.progress(1.0, "done");
        Outputs::new().with("trajectory", traj)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(Nicp);
}

pub mod synthetic;
#[cfg(test)]
mod tests;
pub mod visibility;

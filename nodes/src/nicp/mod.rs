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
//!   point in position + κ·normal space (the point a 6-D kd-tree finds, searched in 3-D: `normal_search.rs`),
//!   so that on curved surfaces it matches where the normals agree; plain closest points let the tracked surface
//!   slide around its curvature, which on the Fox was most of the remaining error;
//! - **island anchors** (`w_island_body`, `island_visibility`; on since NICP v7): a part of the deformation graph
//!   that frame 0 shows detached from the body (a far leg) and that a frame neither matches nor shows in its
//!   depth image is pulled along with the body's rigid motion, so it keeps its frame-0 pose relative to the body
//!   instead of folding where nothing pulls it (docs/quality.md, "NICP v7").
//!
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

mod correspond;
mod energy;
mod memo;
mod normal_search;
mod problem;
mod register;
mod rigid;
mod solve;
pub mod synthetic;
pub mod visibility;

use nalgebra::{Matrix6, SMatrix};
use serde::{Deserialize, Serialize};
use t4d_runtime::prelude::*;

use crate::types::{DeformGraph, Mesh, PointCloud, PointClouds, M3, V3};
pub use correspond::Target;
pub use memo::{track, track_memo, MemoReport};
pub use problem::Problem;

// In scope for the unit tests (`tests.rs` imports `super::*`).
#[cfg(test)]
use correspond::{Corr, Corrs};
#[cfg(test)]
use nalgebra::Rotation3;
#[cfg(test)]
use t4d_runtime::Digest;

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
        w_island: f64 = 3.0, "ARAP weight of the deformation graph's island links (`DeformGraph::links`) while their island is unseen, × (1 − the seen fraction of the island's samples)²: a detached part the frame does not show follows its surroundings, one it shows is left to its data", range(0.0, 1e6);
        w_island_body: f64 = 0.1, "weight of the anchors that carry the deformation graph's islands (components apart from the largest: a far leg the frame-0 view shows detached) with the body's rigid motion while the frame does not show them, × (1 − the island's seen fraction)² (0 = off; 0.1 since NICP v7, docs/quality.md)", range(0.0, 1e6);
        island_visibility: bool = true, "with `w_island_body` (on since NICP v7): an island's seen fraction is depth-tested (the share of its camera-facing samples not hidden behind the observed surface) instead of its share of matched samples, so a far leg hidden behind the near one counts as unseen although its samples match the near leg (needs the capture's camera and pixels)";
        island_body_from_previous: bool = false, "with `w_island_body`: an island keeps the pose relative to the body that it had when the frame's registration began (the previous frame's result), not its frame-0 pose";
        island_body_seen: f64 = 1.0, "an island whose seen fraction of samples reaches this gets no body anchor; below, the anchor's weight falls as (1 − seen / this)²", range(1e-6, 1.0);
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
                        "the predicted rotation of graph node {k} is not finite"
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

/// Bump when the registration result for the same inputs changes (part of the per-frame keys).
/// 7: the island anchors are on by default (`w_island_body` 0.1, `island_visibility`); same result for the same
/// params. 6: no change of the result. The bump makes every NICP entry recompute once. Until the runtime namespaced sub-results by
/// code fingerprint, a frame memoised by older code could be served after a code change, and a node-level entry
/// cooked from such frames still carries them.
const NODE_VERSION: u32 = 7;

fn finite(p: &V3) -> bool {
    p.iter().all(|c| c.is_finite())
}

/// Check that `graph` was built on `mesh` and is well formed.
pub fn validate_inputs(mesh: &Mesh, graph: &DeformGraph) -> Result<(), NodeError> {
    let n = mesh.positions.len();
    if n == 0 {
        return Err(NodeError::invalid("the mesh has no vertices"));
    }
    if let Some(i) = mesh.positions.iter().position(|p| !finite(p)) {
        return Err(NodeError::invalid(format!("mesh vertex {i} is not finite")));
    }
    let nn = graph.nodes.len();
    if nn == 0 {
        return Err(NodeError::invalid("the deformation graph has no nodes"));
    }
    if !(graph.sigma.is_finite() && graph.sigma > 0.0) {
        return Err(NodeError::invalid(format!(
            "the graph's node coverage σ = {} is not positive",
            graph.sigma
        )));
    }
    if let Some(i) = graph.nodes.iter().position(|p| !finite(p)) {
        return Err(NodeError::invalid(format!("graph node {i} is not finite")));
    }
    if graph.vertex_weights.len() != n {
        return Err(NodeError::invalid(format!(
            "graph/mesh size mismatch: the graph weights {} vertices, the mesh has {n}",
            graph.vertex_weights.len()
        )));
    }
    if graph.edges.len() != nn {
        return Err(NodeError::invalid(format!(
            "the graph has {} edge lists for {nn} nodes",
            graph.edges.len()
        )));
    }
    for (v, w) in graph.vertex_weights.iter().enumerate() {
        if w.is_empty() {
            return Err(NodeError::invalid(format!(
                "mesh vertex {v} has no node weights"
            )));
        }
        if w.iter()
            .any(|&(k, x)| k as usize >= nn || !x.is_finite() || x < 0.0)
        {
            return Err(NodeError::invalid(format!(
                "mesh vertex {v} has an invalid node weight (node ≥ {nn}, or a weight that is negative/NaN)"
            )));
        }
    }
    if !graph.links.is_empty() && graph.links.len() != nn {
        return Err(NodeError::invalid(format!(
            "the graph has {} island link lists for {nn} nodes",
            graph.links.len()
        )));
    }
    for (what, lists) in [("edge", &graph.edges), ("island link", &graph.links)] {
        for (k, e) in lists.iter().enumerate() {
            if e.iter()
                .any(|&(o, x)| o as usize >= nn || o as usize == k || !x.is_finite() || x < 0.0)
            {
                return Err(NodeError::invalid(format!(
                    "graph node {k} has an invalid {what}"
                )));
            }
        }
    }
    Ok(())
}

fn validate_cloud(t: usize, c: &PointCloud) -> Result<(), NodeError> {
    if c.points.is_empty() {
        return Err(NodeError::invalid(format!(
            "point cloud of frame {t} is empty"
        )));
    }
    if let Some(i) = c.points.iter().position(|p| !finite(p)) {
        return Err(NodeError::invalid(format!(
            "point {i} of frame {t} is not finite ({:?})",
            c.points[i]
        )));
    }
    if !c.normals.is_empty() && c.normals.len() != c.points.len() {
        return Err(NodeError::invalid(format!(
            "frame {t} has {} normals for {} points",
            c.normals.len(),
            c.points.len()
        )));
    }
    if let Some(i) = c.normals.iter().position(|p| !finite(p)) {
        return Err(NodeError::invalid(format!(
            "normal {i} of frame {t} is not finite"
        )));
    }
    Ok(())
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    let (_, m, _) = v.select_nth_unstable_by(i, |a, b| a.total_cmp(b));
    *m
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
        )?;
        ctx.progress(1.0, "done");
        Outputs::new().with("trajectory", traj)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(Nicp);
}

#[cfg(test)]
mod tests;

//! SSDR refinement of a skeleton: skinning weights (paper Eq. 10–13) alternating with bone transforms, then the
//! skeleton motion of Eq. 14.
//!
//! Transfer4D (Maheshwari & Narain), Sec. 4.3, refines the bones found by `SplitBones` with a modified Dem Bones
//! (Le & Deng 2012, "Smooth skinning decomposition with rigid bones"; reference: electronicarts/dem-bones
//! `DemBones.h`). Given rest vertices u_i and their tracked positions v_i^t we minimise
//!
//! E = Σ_t Σ_i ‖v_i^t − Σ_j w_ij (R_j^t u_i + T_j^t)‖²                                   (Eq. 10–11)
//!
//! subject to w_ij ≥ 0, Σ_j w_ij = 1 and at most `max_influences` (4) non-zero weights per vertex (Eq. 12–13),
//! alternating two blocks, as Dem Bones does:
//!
//! - **Transforms** ([`update_transforms`]): for every frame (in parallel) and bone in turn (Gauss–Seidel), the
//!   weighted Kabsch solution for the residual q_i = v_i − Σ_{k≠j} w_ik M_k u_i, i.e. minimising
//!   Σ_i ‖q_i − w_ij M_j u_i‖², plus Dem Bones' translation-affinity soft constraint (`trans_affine` 10, p-norm
//!   `trans_affine_norm` 4: the bone also fits its core vertices, weighted by w^p). The weighted second moments
//!   of the rest vertices per pair of bones do not depend on the frame, so they are summed once and every sweep
//!   costs O(bone pairs) per frame instead of O(vertices).
//! - **Weights** ([`update_weights`]): per vertex (in parallel) a small convex QP min ‖A x − b‖²/s + λ‖x − x̃‖²,
//!   x ≥ 0, Σ x = 1 ([`simplex_qp`], an exact primal active-set method), where A's columns are the vertex moved
//!   by each candidate bone over all frames, s = model size² · T, λ = `weights_smooth` (1e-4) and x̃ are the
//!   weights after implicit Laplacian smoothing (I + L)⁻¹ w with Dem Bones' motion-aware edge weights
//!   1 / RMS_t(‖v_i − v_j‖ − ‖u_i − u_j‖) (Chebyshev-accelerated Jacobi, [`smooth_dense`]). AᵀA comes from
//!   per-bone-pair frame sums of the transforms (`weights::BoneGram`), Aᵀb is computed once per weights block.
//!   Candidates: the vertex's dominant bone, its skeleton neighbours (bones
//!   sharing a joint) and bones it already uses, ranked by x̃, at most `nnz`; if more than `max_influences`
//!   come out non-zero, the largest are kept and the QP is solved again on them.
//! - Stop after `iterations` (paper code: 5) or when the relative RMSE change stays below `tolerance` (1e-2) for
//!   `patience` (1) iterations.
//!
//! Unlike Dem Bones, the smoothness graph is **not** the mesh: it is the symmetric k-nearest-neighbour graph of
//! the rest vertices ([`knn_graph`]) with its connected components joined by nearest-vertex edges, so depth meshes
//! made of many pieces are smoothed across pieces (Dem Bones' known failure on multi-shell input).
//!
//! Skeleton motion (Eq. 14, as in the paper's code `get_joint_motion`): joint j at frame t is
//! j + mean_{v ∈ S_j}(AM_v^t − AM_v^0), with AM the LBS reconstruction and S_j the vertex set of joint j: the
//! partition set of the curve-skeleton node at the joint when the optional `curve` input is connected, else the
//! `joint_vertices` rest vertices nearest to the joint ([`joint_motion`]). The root is re-chosen as the junction
//! nearest the vertex centroid ([`choose_root`]); the skeleton topology and bone indices are those of the input.
//!
//! [`simplex_qp`]: weights::simplex_qp
//! [`smooth_dense`]: weights::smooth_dense

pub mod motion;
pub mod transforms;
pub mod weights;

use t4d_runtime::prelude::*;

use crate::skeleton::{
    check_trajectory, kd_tree, knn_graph, nearest_n, nearest_points, orient_tree,
};
use crate::types::{CurveSkeleton, MotionSkeleton, SparseWeights, Trajectory, V3};
use motion::{choose_root, joint_motion, joint_vertex_sets_from_curve};
use transforms::{cluster_transforms, reconstruct, reconstruction_rmse, update_transforms, Rt};
use weights::{bone_neighbours, normalise, smoothness_weights, update_weights};

// ---------------------------------------------------------------------------------------------------------------
// The SSDR core.

/// Options of the SSDR solver (defaults: the paper's code and Dem Bones).
#[derive(Clone, Debug, PartialEq)]
pub struct SsdrOptions {
    pub iterations: usize,
    pub tolerance: f64,
    pub patience: usize,
    pub trans_iters: usize,
    pub trans_affine: f64,
    pub trans_affine_norm: f64,
    pub weights_iters: usize,
    pub nnz: usize,
    pub max_influences: usize,
    pub weights_smooth: f64,
    pub weights_smooth_step: f64,
    pub knn: usize,
}

impl Default for SsdrOptions {
    fn default() -> Self {
        SsdrOptions {
            iterations: 5,
            tolerance: 1e-2,
            patience: 1,
            trans_iters: 5,
            trans_affine: 10.0,
            trans_affine_norm: 4.0,
            weights_iters: 3,
            nnz: 8,
            max_influences: 4,
            weights_smooth: 1e-4,
            weights_smooth_step: 1.0,
            knn: 8,
        }
    }
}

/// Result of [`ssdr`].
#[derive(Clone, Debug)]
pub struct SsdrResult {
    pub weights: SparseWeights,
    pub transforms: Vec<Vec<Rt>>,
    /// RMSE after each global iteration (index 0: the input).
    pub rmse: Vec<f64>,
}

/// SSDR from given initial weights and transforms (Dem Bones `compute()` with the paper's stopping rule).
/// `neighbours`: bone adjacency restricting each vertex's candidate bones (None: any bone).
#[allow(clippy::too_many_arguments)]
pub fn ssdr(
    rest: &[V3],
    frames: &[Vec<V3>],
    weights: SparseWeights,
    transforms: Vec<Vec<Rt>>,
    n_bones: usize,
    neighbours: Option<&[Vec<u32>]>,
    opt: &SsdrOptions,
    cancel: &dyn Fn() -> Result<(), NodeError>,
) -> Result<SsdrResult, NodeError> {
    let adj = knn_graph(rest, opt.knn.max(1))?;
    let lap = smoothness_weights(rest, frames, &adj);
    ssdr_with_laplacian(
        rest, frames, weights, transforms, n_bones, neighbours, &lap, opt, cancel,
    )
}

/// [`ssdr`] with a precomputed smoothness graph.
#[allow(clippy::too_many_arguments)]
pub fn ssdr_with_laplacian(
    rest: &[V3],
    frames: &[Vec<V3>],
    mut weights: SparseWeights,
    mut transforms: Vec<Vec<Rt>>,
    n_bones: usize,
    neighbours: Option<&[Vec<u32>]>,
    lap: &[Vec<(u32, f64)>],
    opt: &SsdrOptions,
    cancel: &dyn Fn() -> Result<(), NodeError>,
) -> Result<SsdrResult, NodeError> {
    let mut hist = vec![reconstruction_rmse(rest, &weights, &transforms, frames)];
    let mut patience = opt.patience.max(1);
    for _ in 0..opt.iterations {
        cancel()?;
        update_transforms(rest, frames, &weights, &mut transforms, n_bones, opt);
        weights = update_weights(
            rest,
            frames,
            &transforms,
            &weights,
            lap,
            neighbours,
            n_bones,
            opt,
        );
        let e = reconstruction_rmse(rest, &weights, &transforms, frames);
        let prev = *hist.last().unwrap_or(&e);
        hist.push(e);
        if prev <= 1e-300 || (prev - e).abs() / prev < opt.tolerance {
            patience -= 1;
            if patience == 0 {
                break;
            }
        } else {
            patience = opt.patience.max(1);
        }
    }
    Ok(SsdrResult {
        weights,
        transforms,
        rmse: hist,
    })
}

/// Refine a [`MotionSkeleton`] (from `SplitBones`) against a trajectory: SSDR weights and transforms, Eq. 14
/// joint motion, root re-chosen as the junction nearest the vertex centroid. `curve` (optional) gives the joint
/// vertex sets of Eq. 14.
pub fn refine_skeleton(
    skel: &MotionSkeleton,
    traj: &Trajectory,
    curve: Option<&CurveSkeleton>,
    opt: &SsdrOptions,
    joint_vertices: usize,
    cancel: &dyn Fn() -> Result<(), NodeError>,
) -> Result<(MotionSkeleton, Vec<f64>), NodeError> {
    let who = "SSDR";
    let n = check_trajectory(traj, 0, who)?;
    let frames = &traj.positions;
    let rest: Vec<V3> = if skel.rest_vertices.is_empty() {
        frames[0].clone()
    } else {
        skel.rest_vertices.clone()
    };
    check_skeleton(skel, curve, rest.len(), n, who)?;
    let nb = skel.bones.len();
    let nj = skel.joints.len();
    let mut weights = skel.weights.clone();
    for w in &mut weights {
        w.retain(|x| (x.0 as usize) < nb);
        normalise(w);
    }
    let transforms = initial_transforms(skel, frames, &rest, &weights, who)?;
    fill_missing_weights(&mut weights, &rest, who)?;
    let nbrs = bone_neighbours(&skel.bones);
    let res = ssdr(
        &rest,
        frames,
        weights,
        transforms,
        nb,
        Some(&nbrs),
        opt,
        cancel,
    )?;
    let recon = reconstruct(&rest, &res.weights, &res.transforms);
    let sets = match curve {
        Some(c) => joint_vertex_sets_from_curve(&skel.joints, c),
        None => nearest_points(&rest, &skel.joints, joint_vertices)?,
    };
    let joint_positions = joint_motion(&skel.joints, &sets, &rest, &recon, joint_vertices)?;
    let centroid = rest.iter().sum::<V3>() / n as f64;
    let root = choose_root(&skel.joints, &skel.bones, &centroid);
    let (parents, bones) = orient_tree(nj, &skel.bones, root).ok_or_else(|| {
        NodeError::invalid(format!(
            "{who}: the input skeleton's bones do not form a tree"
        ))
    })?;
    let out = MotionSkeleton {
        joints: skel.joints.clone(),
        parents,
        bones,
        joint_positions,
        bone_transforms: res
            .transforms
            .iter()
            .map(|f| f.iter().map(Rt::to_iso).collect())
            .collect(),
        weights: res.weights,
        rest_vertices: rest,
        fps: if traj.fps > 0.0 { traj.fps } else { skel.fps },
    };
    Ok((out, res.rmse))
}

/// Check the input skeleton (and curve) of [`refine_skeleton`] against the trajectory's `n` vertices: as many
/// rest vertices (`n_rest`) and weights, at least one bone, bones on existing joints, a matching curve partition.
fn check_skeleton(
    skel: &MotionSkeleton,
    curve: Option<&CurveSkeleton>,
    n_rest: usize,
    n: usize,
    who: &str,
) -> Result<(), NodeError> {
    if n_rest != n {
        return Err(NodeError::invalid(format!(
            "{who}: skeleton has {n_rest} rest vertices but the trajectory has {n}"
        )));
    }
    let nb = skel.bones.len();
    let nj = skel.joints.len();
    if nb == 0 || nj < 2 {
        return Err(NodeError::invalid(format!(
            "{who}: input skeleton has no bones"
        )));
    }
    if skel.bones.iter().flatten().any(|&j| j as usize >= nj) {
        return Err(NodeError::invalid(format!(
            "{who}: skeleton bone refers to a missing joint"
        )));
    }
    if skel.weights.len() != n {
        return Err(NodeError::invalid(format!(
            "{who}: skeleton has weights for {} vertices, expected {n}",
            skel.weights.len()
        )));
    }
    if let Some(c) = curve {
        if c.vertex_node.len() != n {
            return Err(NodeError::invalid(format!(
                "{who}: curve partition covers {} vertices, expected {n}",
                c.vertex_node.len()
            )));
        }
    }
    Ok(())
}

/// The initial bone transforms: the skeleton's own when it has one per frame and bone, else the per-frame Kabsch
/// fits of the clusters of the vertices' largest weights.
fn initial_transforms(
    skel: &MotionSkeleton,
    frames: &[Vec<V3>],
    rest: &[V3],
    weights: &SparseWeights,
    who: &str,
) -> Result<Vec<Vec<Rt>>, NodeError> {
    let nb = skel.bones.len();
    Ok(
        if skel.bone_transforms.len() == frames.len()
            && skel.bone_transforms.iter().all(|f| f.len() == nb)
        {
            skel.bone_transforms
                .iter()
                .map(|f| f.iter().map(Rt::from_iso).collect())
                .collect()
        } else {
            let labels: Vec<u32> = weights
                .iter()
                .map(|w| w.first().map_or(u32::MAX, |x| x.0))
                .collect();
            cluster_transforms(rest, frames, &labels, nb, who)?
        },
    )
}

/// Vertices without weights: give them the weights of the nearest weighted vertex.
fn fill_missing_weights(
    weights: &mut SparseWeights,
    rest: &[V3],
    who: &str,
) -> Result<(), NodeError> {
    let n = rest.len();
    if weights.iter().any(Vec::is_empty) {
        let ok: Vec<usize> = (0..n).filter(|&i| !weights[i].is_empty()).collect();
        if ok.is_empty() {
            return Err(NodeError::invalid(format!(
                "{who}: skeleton has no skinning weights"
            )));
        }
        let pts: Vec<V3> = ok.iter().map(|&i| rest[i]).collect();
        let tree = kd_tree(&pts)?;
        for i in 0..n {
            if weights[i].is_empty() {
                if let Some(&(k, _)) = nearest_n(&tree, &rest[i], 1).first() {
                    weights[i] = weights[ok[k as usize]].clone();
                }
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------------------------
// Node adapter.

t4d_runtime::params! {
    /// Parameters of [`Ssdr`].
    pub struct SsdrParams {
        iterations: u32 = 5, "global iterations (weights + transforms)", range(0.0, 100.0);
        tolerance: f64 = 1e-2, "stop when the relative RMSE change is below this", range(0.0, 1.0);
        patience: u32 = 1, "iterations below the tolerance before stopping", range(1.0, 10.0);
        trans_iters: u32 = 5, "transform sweeps per global iteration", range(1.0, 50.0);
        trans_affine: f64 = 10.0, "translation-affinity soft constraint (Dem Bones)", range(0.0, 1000.0);
        trans_affine_norm: f64 = 4.0, "p-norm of the translation-affinity constraint", range(1.0, 16.0);
        weights_iters: u32 = 3, "weight solves per global iteration", range(1.0, 20.0);
        nnz: u32 = 8, "candidate bones per vertex", range(1.0, 32.0);
        max_influences: u32 = 4, "maximum non-zero weights per vertex", range(1.0, 4.0);
        weights_smooth: f64 = 1e-4, "weights smoothness soft constraint", range(0.0, 1.0);
        weights_smooth_step: f64 = 1.0, "step of the implicit Laplacian smoothing", range(0.0, 100.0);
        knn: u32 = 8, "neighbours per vertex in the smoothness graph", range(1.0, 64.0);
        joint_vertices: u32 = 16, "rest vertices per joint for Eq. 14 when no curve is connected", range(1.0, 1000.0);
    }
}

impl SsdrParams {
    pub fn options(&self) -> SsdrOptions {
        SsdrOptions {
            iterations: self.iterations as usize,
            tolerance: self.tolerance,
            patience: self.patience as usize,
            trans_iters: self.trans_iters as usize,
            trans_affine: self.trans_affine,
            trans_affine_norm: self.trans_affine_norm,
            weights_iters: self.weights_iters as usize,
            nnz: self.nnz as usize,
            max_influences: self.max_influences as usize,
            weights_smooth: self.weights_smooth,
            weights_smooth_step: self.weights_smooth_step,
            knn: self.knn as usize,
        }
    }
}

/// SSDR refinement of a `SplitBones` skeleton (paper Sec. 4.3, Eq. 10–14).
pub struct Ssdr;

impl Node for Ssdr {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "SSDR",
            2,
            "Skeleton",
            "Skinning weights and bone transforms by SSDR (Dem Bones), then the skeleton motion (Eq. 10–14).",
        )
        .input("skeleton", PortType::MotionSkeleton, "skeleton from SplitBones")
        .input("trajectory", PortType::Trajectory, "tracked vertex positions")
        .optional_input(
            "curve",
            PortType::CurveSkeleton,
            "curve skeleton whose partition gives the joint vertex sets of Eq. 14",
        )
        .output("skeleton", PortType::MotionSkeleton, "refined skeleton")
        .params::<SsdrParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: SsdrParams = ctx.params()?;
        let skel = inputs.get::<MotionSkeleton>("skeleton")?;
        let traj = inputs.get::<Trajectory>("trajectory")?;
        let curve = inputs.get_opt::<CurveSkeleton>("curve")?;
        let cancel = || ctx.check_cancel();
        let (out, hist) = refine_skeleton(
            &skel,
            &traj,
            curve.as_deref(),
            &p.options(),
            p.joint_vertices as usize,
            &cancel,
        )?;
        ctx.progress(
            1.0,
            format!(
                "RMSE {:.5} → {:.5}",
                hist.first().copied().unwrap_or(0.0),
                hist.last().copied().unwrap_or(0.0)
            ),
        );
        Outputs::new().with("skeleton", out)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(Ssdr);
}

#[cfg(test)]
pub(crate) mod tests;

//! Bones from a curve skeleton, split where the motion is not rigid (Transfer4D Sec. 4.2, Eq. 8–9).
//!
//! Following the paper and its code (`detailed_clustering_ssdr.py`, `subdivide_LS_coarse_labels`):
//!
//! 1. The curve skeleton is decomposed into *curves*: maximal paths between key nodes (leaves and junctions;
//!    a pure cycle or a loop back to the same node is cut at its middle node). One bone per curve.
//! 2. The vertex cluster of a curve is the union of the partition sets S_i of its nodes; the set of a key node
//!    (shared by its incident curves) is divided among them, each vertex going to the curve whose node next to
//!    the key node is nearest.
//! 3. Reconstruction cost of a cluster C (Eq. 8): RC = sqrt((1/T) Σ_t Σ_{v∈C} ‖v^t − (R_t v^0 + T_t)‖² / |C|) with
//!    the per-frame Kabsch fit. It is evaluated in O(T) per range from additive per-node sufficient statistics
//!    (count, Σu, Σx, Σ‖u‖², Σ‖x‖², Σ x uᵀ), the optimal rotation's trace being σ1 + σ2 + sign(det H) σ3.
//! 4. A piece of a curve is split at the interior node minimising Eq. 9, sqrt((E_A + E_B) / (T(|A| + |B|))), where A
//!    holds the nodes up to and including the split node (as in the paper's code), if the relative drop
//!    1 − RC_new/RC_old ≥ `epsilon_split` (0.2), both sides have ≥ `min_cluster_size` (20) vertices, the curve has
//!    had fewer than `max_splits_per_curve` (3) splits and there are fewer than `max_bones` (30) bones. Splits
//!    are applied greedily, largest drop first (the paper's code sweeps all pieces in up to 3 rounds; the greedy
//!    order matters only when `max_bones` binds). A piece whose RC is already below 1e-6 of the model's extent
//!    (exactly rigid) is not split: its relative drop would be numerical noise.
//! 5. Joints = curve endpoints + split nodes (at their curve-node positions). Root = the junction nearest the
//!    vertex centroid (a leaf if there is no junction); parents by DFS. Should the curve skeleton still contain a
//!    cycle, the bone closing it is dropped and its vertices go to the nearest bone; separate components are
//!    linked by a vertex-less bone between their nearest joints (its motion is that of its parent bone).
//! 6. Initial weights: each vertex hard-assigned to its bone; bone transforms: per-frame Kabsch of the clusters;
//!    joint motion by Eq. 14 (j + mean over the joint's curve-node set of AM^t − AM^0, AM the rigid
//!    reconstruction), as the paper's `get_joint_motion` does.

mod cost;
mod curves;
mod splits;
mod tree;

use t4d_runtime::prelude::*;

use crate::skeleton::check_trajectory;
use crate::ssdr::motion::joint_motion;
use crate::ssdr::transforms::{cluster_transforms, reconstruct, Rt};
use crate::types::{CurveSkeleton, MotionSkeleton, Trajectory};
use cost::CurveCosts;
use curves::curve_units;
pub use curves::decompose_curves;
use splits::split_pieces;
use tree::{bone_tree, borrow_parent_motion, hard_labels, joint_sets};

/// Options of [`split_bones`].
#[derive(Clone, Debug, PartialEq)]
pub struct SplitOptions {
    pub epsilon_split: f64,
    pub max_splits_per_curve: usize,
    pub min_cluster_size: usize,
    pub max_bones: usize,
}

impl Default for SplitOptions {
    fn default() -> Self {
        SplitOptions {
            epsilon_split: 0.2,
            max_splits_per_curve: 3,
            min_cluster_size: 20,
            max_bones: 30,
        }
    }
}

/// Result of [`split_bones`] besides the skeleton.
#[derive(Clone, Debug, Default)]
pub struct SplitReport {
    pub curves: usize,
    pub splits: usize,
    /// Splits undone by the merge pass.
    pub merges: usize,
    /// (RC before, RC after) of every accepted split.
    pub drops: Vec<(f64, f64)>,
}

/// SplitBones: curve skeleton + trajectory → skeleton with hard weights (see the module docs).
pub fn split_bones(
    curve: &CurveSkeleton,
    traj: &Trajectory,
    opt: &SplitOptions,
) -> Result<(MotionSkeleton, SplitReport), NodeError> {
    let who = "SplitBones";
    let n = check_trajectory(traj, 0, who)?;
    let frames = &traj.positions;
    let rest = &frames[0];
    check_curve(curve, n, who)?;
    // 1. Curves between key nodes.
    let curves = decompose_curves(curve.nodes.len(), &curve.edges);
    if curves.is_empty() {
        return Err(NodeError::invalid(format!(
            "{who}: the curve skeleton has no edges"
        )));
    }
    // 2. The vertex units of every curve.
    let units = curve_units(curve, &curves, rest);
    // 3. Reconstruction cost (Eq. 8) of any range of units.
    let costs = CurveCosts::new(&units, frames, rest, opt.min_cluster_size);
    // 4. Splits (Eq. 9), then the merge pass.
    let (pieces, report) = split_pieces(&curves, &costs, opt);
    // 5. Joints, root and bone tree.
    let tree = bone_tree(curve, &curves, &pieces, rest);
    // 6. Hard weights, bone transforms, joint motion (Eq. 14).
    let label = hard_labels(&tree, &pieces, &units, rest);
    let mut transforms = cluster_transforms(rest, frames, &label, tree.bones.len(), who)?;
    borrow_parent_motion(&mut transforms, &label, &tree);
    let weights: Vec<Vec<(u32, f64)>> = label.iter().map(|&l| vec![(l, 1.0)]).collect();
    let recon = reconstruct(rest, &weights, &transforms);
    let sets = joint_sets(curve, &tree);
    let joint_positions = joint_motion(&tree.joints, &sets, rest, &recon, 8)?;
    let skel = MotionSkeleton {
        joints: tree.joints,
        parents: tree.parents,
        bones: tree.bones,
        joint_positions,
        bone_transforms: transforms
            .iter()
            .map(|f| f.iter().map(Rt::to_iso).collect())
            .collect(),
        weights,
        rest_vertices: rest.clone(),
        fps: traj.fps,
    };
    Ok((skel, report))
}

/// Check that the curve skeleton's partition covers the trajectory's `n` vertices and refers to existing,
/// finite nodes.
fn check_curve(curve: &CurveSkeleton, n: usize, who: &str) -> Result<(), NodeError> {
    let nn = curve.nodes.len();
    if curve.vertex_node.len() != n {
        return Err(NodeError::invalid(format!(
            "{who}: curve partition covers {} vertices but the trajectory has {n}",
            curve.vertex_node.len()
        )));
    }
    if let Some(bad) = curve.vertex_node.iter().find(|&&k| k as usize >= nn) {
        return Err(NodeError::invalid(format!(
            "{who}: curve partition refers to node {bad} of {nn}"
        )));
    }
    if curve.edges.iter().flatten().any(|&k| k as usize >= nn) {
        return Err(NodeError::invalid(format!(
            "{who}: curve edge refers to a missing node"
        )));
    }
    if curve.nodes.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(NodeError::invalid(format!(
            "{who}: curve node is not finite"
        )));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------------------------
// Node adapter.

t4d_runtime::params! {
    /// Parameters of [`SplitBones`].
    pub struct SplitBonesParams {
        epsilon_split: f64 = 0.2, "minimum relative drop 1 − RC_new/RC_old to accept a split (Eq. 9)", range(0.0, 1.0);
        max_splits_per_curve: u32 = 3, "maximum splits of one curve", range(0.0, 16.0);
        min_cluster_size: u32 = 20, "minimum vertices on each side of a split", range(1.0, 100000.0);
        max_bones: u32 = 30, "maximum number of bones", range(1.0, 1000.0);
    }
}

/// Bones from a curve skeleton, split by the Kabsch reconstruction cost (Sec. 4.2).
pub struct SplitBones;

impl Node for SplitBones {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "SplitBones",
            1,
            "Skeleton",
            "One bone per curve of the curve skeleton, split where the per-frame rigid fit is poor (Eq. 8–9).",
        )
        .input("curve", PortType::CurveSkeleton, "curve skeleton with its vertex partition")
        .input("trajectory", PortType::Trajectory, "tracked vertex positions")
        .output("skeleton", PortType::MotionSkeleton, "skeleton with hard weights")
        .params::<SplitBonesParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: SplitBonesParams = ctx.params()?;
        let curve = inputs.get::<CurveSkeleton>("curve")?;
        let traj = inputs.get::<Trajectory>("trajectory")?;
        let opt = SplitOptions {
            epsilon_split: p.epsilon_split,
            max_splits_per_curve: p.max_splits_per_curve as usize,
            min_cluster_size: p.min_cluster_size as usize,
            max_bones: p.max_bones as usize,
        };
        let (skel, rep) = split_bones(&curve, &traj, &opt)?;
        ctx.progress(
            1.0,
            format!(
                "{} curves, {} splits, {} bones",
                rep.curves,
                rep.splits,
                skel.bones.len()
            ),
        );
        Outputs::new().with("skeleton", skel)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(SplitBones);
}

#[cfg(test)]
mod tests;

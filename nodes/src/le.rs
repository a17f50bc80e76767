//! Baseline: skeletal rigging from a mesh sequence by SSDR with bone pruning (Le & Deng 2014, "Robust and accurate
//! skeletal rigging from mesh sequences"), as used for the Transfer4D comparison
//! (`Code/src/BaselineLetal/skinning_decomposition.py`).
//!
//! 1. Initial rigid clustering with `initial_bones` (30) bones: farthest-point seeds at rest, then
//!    `init_iters` rounds of per-cluster Kabsch ([`cluster_transforms`]) and Dem Bones' region-growing relabelling
//!    ([`compute_labels`]: from each bone's best-fitting vertex, a best-first flood over the vertex k-NN graph by
//!    the rigid-fit error; unreached vertices take their best bone), dropping clusters of < 3 vertices.
//! 2. SSDR (the shared core of [`crate::ssdr`], no skeleton restriction) on the hard clustering.
//! 3. Pruning: repeatedly remove the least influential bone (smallest Σ_i w_ij, as the paper's code does),
//!    re-solve a few SSDR iterations, and stop before the RMSE exceeds max(`error_threshold` · bbox diagonal,
//!    1.5 · RMSE with all bones), at `target_bones` or at `min_bones`.
//! 4. Bone graph: minimum spanning tree (petgraph) with edge cost 1 / S_ij, S_ij = Σ_v min(w_vi, w_vj) (shared
//!    influence) + 10⁻³ · (k-NN edges between the bones' hard clusters); pairs with nothing shared cost 10¹² + their
//!    rest distance. Root: the bone whose cluster centroid is nearest the vertex centroid.
//! 5. Joints ([`skeleton_from_cluster_tree`]): the least-squares point that both neighbouring bone transforms move
//!    alike over all frames (regularised toward the clusters' boundary centroid), virtual end joints for leaf
//!    bones, the root bone's centroid as root joint; weights are the SSDR weights.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use petgraph::graph::UnGraph;
use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::skeleton::{check_trajectory, knn_graph, nearest_points};
use crate::ssdr::transforms::{cluster_transforms, reconstruct, sequence_rmse, Rt};
use crate::ssdr::weights::{normalise, smoothness_weights};
use crate::ssdr::{ssdr_with_laplacian, SsdrOptions, SsdrResult};
use crate::types::{Mesh, MotionSkeleton, SparseWeights, Trajectory, V3};
use crate::zhang::{farthest_point_sample, skeleton_from_cluster_tree};

fn vertex_bone_error(u: &V3, frames: &[Vec<V3>], i: usize, m: &[Vec<Rt>], j: usize) -> f64 {
    frames
        .iter()
        .zip(m)
        .map(|(f, mt)| (mt[j].apply(u) - f[i]).norm_squared())
        .sum()
}

#[derive(PartialEq)]
struct Item(f64, u32, u32);
impl Eq for Item {}
impl PartialOrd for Item {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Item {
    fn cmp(&self, o: &Self) -> Ordering {
        // Min-heap on the error.
        o.0.total_cmp(&self.0).then(o.2.cmp(&self.2))
    }
}

/// Dem Bones `computeLabel`: region growing of bone labels by rigid-fit error over the graph `adj`.
pub fn compute_labels(
    rest: &[V3],
    frames: &[Vec<V3>],
    adj: &[Vec<u32>],
    labels: &[u32],
    m: &[Vec<Rt>],
    nb: usize,
) -> Vec<u32> {
    let n = rest.len();
    let ei: Vec<f64> = (0..n)
        .into_par_iter()
        .map(|i| {
            let j = labels[i] as usize;
            if j < nb {
                vertex_bone_error(&rest[i], frames, i, m, j)
            } else {
                f64::INFINITY
            }
        })
        .collect();
    let mut seed: Vec<Option<usize>> = vec![None; nb];
    for i in 0..n {
        let j = labels[i] as usize;
        if j < nb && seed[j].is_none_or(|s| ei[i] < ei[s]) {
            seed[j] = Some(i);
        }
    }
    let mut heap = BinaryHeap::new();
    for (j, s) in seed.iter().enumerate() {
        if let Some(s) = s {
            heap.push(Item(ei[*s], j as u32, *s as u32));
        }
    }
    let mut out = vec![u32::MAX; n];
    while let Some(Item(_, j, i)) = heap.pop() {
        let i = i as usize;
        if out[i] != u32::MAX {
            continue;
        }
        out[i] = j;
        for &i2 in &adj[i] {
            let i2 = i2 as usize;
            if out[i2] == u32::MAX {
                let e = if labels[i2] == j {
                    ei[i2]
                } else {
                    vertex_bone_error(&rest[i2], frames, i2, m, j as usize)
                };
                heap.push(Item(e, j, i2 as u32));
            }
        }
    }
    out.par_iter_mut().enumerate().for_each(|(i, l)| {
        if *l == u32::MAX {
            *l = (0..nb)
                .min_by(|&a, &b| {
                    vertex_bone_error(&rest[i], frames, i, m, a)
                        .total_cmp(&vertex_bone_error(&rest[i], frames, i, m, b))
                })
                .unwrap_or(0) as u32;
        }
    });
    out
}

/// Renumber labels, dropping clusters smaller than `min` (their vertices get `u32::MAX`). Returns the count.
fn prune_small(labels: &mut [u32], min: usize) -> usize {
    let k = labels
        .iter()
        .filter(|&&l| l != u32::MAX)
        .map(|&l| l + 1)
        .max()
        .unwrap_or(0) as usize;
    let mut size = vec![0usize; k];
    for &l in labels.iter() {
        if (l as usize) < k {
            size[l as usize] += 1;
        }
    }
    let mut map = vec![u32::MAX; k];
    let mut c = 0;
    for j in 0..k {
        if size[j] >= min {
            map[j] = c;
            c += 1;
        }
    }
    for l in labels.iter_mut() {
        *l = if (*l as usize) < k {
            map[*l as usize]
        } else {
            u32::MAX
        };
    }
    c as usize
}

/// (labels, bone count, per-bone per-frame transforms).
pub type Clusters = (Vec<u32>, usize, Vec<Vec<Rt>>);

/// Initial rigid clustering (step 1). Returns (labels, bone count, transforms).
pub fn init_clusters(
    rest: &[V3],
    frames: &[Vec<V3>],
    adj: &[Vec<u32>],
    k: usize,
    iters: usize,
) -> Result<Clusters, NodeError> {
    let seeds = farthest_point_sample(rest, k.max(1));
    let spos: Vec<V3> = seeds.iter().map(|&i| rest[i as usize]).collect();
    let mut labels: Vec<u32> = nearest_points(&spos, rest, 1)?
        .into_iter()
        .map(|v| v.first().copied().unwrap_or(0))
        .collect();
    let mut nb = prune_small(&mut labels, 3).max(1);
    let mut m = cluster_transforms(rest, frames, &labels, nb, "LeSkeleton")?;
    for _ in 0..iters.max(1) {
        labels = compute_labels(rest, frames, adj, &labels, &m, nb);
        let before = nb;
        nb = prune_small(&mut labels, 3).max(1);
        if nb != before || labels.contains(&u32::MAX) {
            m = cluster_transforms(rest, frames, &labels, nb, "LeSkeleton")?;
            labels = compute_labels(rest, frames, adj, &labels, &m, nb);
        }
        m = cluster_transforms(rest, frames, &labels, nb, "LeSkeleton")?;
    }
    Ok((labels, nb, m))
}

/// Options of [`le_skeleton`].
#[derive(Clone, Debug, PartialEq)]
pub struct LeOptions {
    pub initial_bones: usize,
    pub init_iters: usize,
    pub min_bones: usize,
    pub target_bones: usize,
    pub error_threshold: f64,
    pub prune_iters: usize,
    pub ssdr: SsdrOptions,
}

impl Default for LeOptions {
    fn default() -> Self {
        LeOptions {
            initial_bones: 30,
            init_iters: 10,
            min_bones: 2,
            target_bones: 0,
            error_threshold: 0.01,
            prune_iters: 3,
            ssdr: SsdrOptions::default(),
        }
    }
}

/// Le & Deng 2014 skeleton (see module docs). `mesh` (optional) must match the vertex count.
pub fn le_skeleton(
    mesh: Option<&Mesh>,
    traj: &Trajectory,
    opt: &LeOptions,
    cancel: &dyn Fn() -> Result<(), NodeError>,
) -> Result<MotionSkeleton, NodeError> {
    let who = "LeSkeleton";
    let n = check_trajectory(traj, mesh.map_or(0, |m| m.positions.len()), who)?;
    if n < 4 {
        return Err(NodeError::invalid(format!(
            "{who}: need at least 4 vertices"
        )));
    }
    let frames = &traj.positions;
    let rest = &frames[0];
    let adj = knn_graph(rest, opt.ssdr.knn.max(1))?;
    let lap = smoothness_weights(rest, frames, &adj);
    let (labels, nb, m) = init_clusters(
        rest,
        frames,
        &adj,
        opt.initial_bones.min(n / 3).max(1),
        opt.init_iters,
    )?;
    cancel()?;
    let hard: SparseWeights = labels
        .iter()
        .map(|&l| vec![(l.min(nb as u32 - 1), 1.0)])
        .collect();
    let cur = ssdr_with_laplacian(rest, frames, hard, m, nb, None, &lap, &opt.ssdr, cancel)?;
    let (cur, active) = prune_bones(rest, frames, &lap, cur, nb, opt, cancel)?;
    let (weights, transforms, kb) = compact_bones(&cur, &active);
    let labels: Vec<u32> = weights.iter().map(|w| w[0].0).collect();
    let parent = bone_tree(rest, &weights, &labels, &adj, kb)?;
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

/// Step 3: remove the least influential bone while the re-solved RMSE stays within max(`error_threshold` ·
/// bbox diagonal, 1.5 · RMSE with all bones); returns the last accepted solution and which bones are left (of `nb`).
fn prune_bones(
    rest: &[V3],
    frames: &[Vec<V3>],
    lap: &[Vec<(u32, f64)>],
    mut cur: SsdrResult,
    nb: usize,
    opt: &LeOptions,
    cancel: &dyn Fn() -> Result<(), NodeError>,
) -> Result<(SsdrResult, Vec<bool>), NodeError> {
    let full = cur.rmse.last().copied().unwrap_or(0.0);
    let allowed = (opt.error_threshold * crate::geom::bbox_diagonal(rest)).max(1.5 * full);
    let mut active: Vec<bool> = vec![true; nb];
    let prune_opt = SsdrOptions {
        iterations: opt.prune_iters,
        ..opt.ssdr.clone()
    };
    loop {
        let count = active.iter().filter(|a| **a).count();
        if count <= opt.min_bones.max(1) || (opt.target_bones > 0 && count <= opt.target_bones) {
            break;
        }
        cancel()?;
        let mut infl = vec![0.0; nb];
        for w in &cur.weights {
            for &(j, x) in w {
                infl[j as usize] += x;
            }
        }
        let Some(rm) = (0..nb)
            .filter(|&j| active[j])
            .min_by(|&a, &b| infl[a].total_cmp(&infl[b]))
        else {
            break;
        };
        let w = weights_without(&cur, rm, &active, rest, frames);
        let trial = ssdr_with_laplacian(
            rest,
            frames,
            w,
            cur.transforms.clone(),
            nb,
            None,
            lap,
            &prune_opt,
            cancel,
        )?;
        let e = sequence_rmse(
            &reconstruct(rest, &trial.weights, &trial.transforms),
            frames,
        );
        if e > allowed {
            break;
        }
        active[rm] = false;
        cur = trial;
    }
    Ok((cur, active))
}

/// Step 3: the weights of `cur` without bone `rm`, renormalised; a vertex left without weights goes to the
/// active bone that fits it best.
fn weights_without(
    cur: &SsdrResult,
    rm: usize,
    active: &[bool],
    rest: &[V3],
    frames: &[Vec<V3>],
) -> SparseWeights {
    let nb = active.len();
    let mut w = cur.weights.clone();
    w.par_iter_mut().enumerate().for_each(|(i, wi)| {
        wi.retain(|x| x.0 as usize != rm);
        normalise(wi);
        if wi.is_empty() {
            let best = (0..nb)
                .filter(|&j| active[j] && j != rm)
                .min_by(|&a, &b| {
                    vertex_bone_error(&rest[i], frames, i, &cur.transforms, a)
                        .total_cmp(&vertex_bone_error(&rest[i], frames, i, &cur.transforms, b))
                })
                .unwrap_or(0);
            wi.push((best as u32, 1.0));
        }
    });
    w
}

/// The weights and transforms of the bones left by the pruning, renumbered, and their count.
fn compact_bones(cur: &SsdrResult, active: &[bool]) -> (SparseWeights, Vec<Vec<Rt>>, usize) {
    let nb = active.len();
    let keep: Vec<usize> = (0..nb).filter(|&j| active[j]).collect();
    let mut newid = vec![u32::MAX; nb];
    for (k, &j) in keep.iter().enumerate() {
        newid[j] = k as u32;
    }
    let kb = keep.len();
    let weights: SparseWeights = cur
        .weights
        .iter()
        .map(|w| {
            let mut o: Vec<(u32, f64)> = w
                .iter()
                .filter(|x| newid[x.0 as usize] != u32::MAX)
                .map(|x| (newid[x.0 as usize], x.1))
                .collect();
            normalise(&mut o);
            if o.is_empty() {
                o.push((0, 1.0));
            }
            o
        })
        .collect();
    let transforms: Vec<Vec<Rt>> = cur
        .transforms
        .iter()
        .map(|f| keep.iter().map(|&j| f[j]).collect())
        .collect();
    (weights, transforms, kb)
}

/// Bone tree by shared influence (step 4).
pub fn bone_tree(
    rest: &[V3],
    weights: &SparseWeights,
    labels: &[u32],
    adj: &[Vec<u32>],
    k: usize,
) -> Result<Vec<Option<u32>>, NodeError> {
    let mut shared = vec![vec![0.0; k]; k];
    for w in weights {
        for a in 0..w.len() {
            for b in a + 1..w.len() {
                let (i, j) = (w[a].0 as usize, w[b].0 as usize);
                let s = w[a].1.min(w[b].1);
                shared[i][j] += s;
                shared[j][i] += s;
            }
        }
    }
    for (i, a) in adj.iter().enumerate() {
        for &j in a {
            let (x, y) = (labels[i] as usize, labels[j as usize] as usize);
            if x != y {
                shared[x][y] += 1e-3;
            }
        }
    }
    let mut members = vec![Vec::new(); k];
    for (i, &l) in labels.iter().enumerate() {
        members[l as usize].push(rest[i]);
    }
    let cent: Vec<V3> = members
        .iter()
        .map(|m| m.iter().sum::<V3>() / m.len().max(1) as f64)
        .collect();
    let mut g = UnGraph::<(), f64>::new_undirected();
    let nodes: Vec<_> = (0..k).map(|_| g.add_node(())).collect();
    for a in 0..k {
        for b in a + 1..k {
            let cost = if shared[a][b] > 0.0 {
                1.0 / shared[a][b]
            } else {
                1e12 + (cent[a] - cent[b]).norm()
            };
            g.add_edge(nodes[a], nodes[b], cost);
        }
    }
    let mut edges = Vec::new();
    for e in petgraph::algo::min_spanning_tree(&g) {
        if let petgraph::data::Element::Edge { source, target, .. } = e {
            edges.push([source as u32, target as u32]);
        }
    }
    let c = rest.iter().sum::<V3>() / rest.len().max(1) as f64;
    let root = (0..k)
        .filter(|&j| !members[j].is_empty())
        .min_by(|&a, &b| (cent[a] - c).norm().total_cmp(&(cent[b] - c).norm()))
        .unwrap_or(0);
    let (parents, _) = crate::skeleton::orient_tree(k, &edges, root)
        .ok_or_else(|| NodeError::Other("bone spanning tree is not connected".into()))?;
    Ok(parents)
}

// ---------------------------------------------------------------------------------------------------------------
// Node adapter.

t4d_runtime::params! {
    /// Parameters of [`LeSkeleton`].
    pub struct LeParams {
        initial_bones: u32 = 30, "bones of the initial SSDR", range(1.0, 200.0);
        init_iters: u32 = 10, "clustering rounds of the initialisation", range(1.0, 100.0);
        min_bones: u32 = 2, "never prune below this many bones", range(1.0, 200.0);
        target_bones: u32 = 0, "stop pruning at this many bones (0: by the error threshold only)", range(0.0, 200.0);
        error_threshold: f64 = 0.01, "stop pruning before the RMSE exceeds this fraction of the bbox diagonal", range(0.0, 1.0);
        prune_iters: u32 = 3, "SSDR iterations after each removal", range(1.0, 30.0);
        iterations: u32 = 5, "SSDR iterations of the initial solve", range(1.0, 100.0);
        weights_smooth: f64 = 1e-4, "weights smoothness soft constraint", range(0.0, 1.0);
        max_influences: u32 = 4, "maximum non-zero weights per vertex", range(1.0, 4.0);
    }
}

/// Baseline skeletonizer of Le & Deng 2014.
pub struct LeSkeleton;

impl Node for LeSkeleton {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "LeSkeleton",
            // 2: SSDR v2 (its rearranged sums move Le's pruned bone sets; docs/quality.md "Embed v14").
            2,
            "Baselines",
            "Skeleton by SSDR with bone pruning and least-squares joints (Le & Deng 2014).",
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
        .params::<LeParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: LeParams = ctx.params()?;
        let mesh = inputs.get::<Mesh>("mesh")?;
        let traj = inputs.get::<Trajectory>("trajectory")?;
        let opt = LeOptions {
            initial_bones: p.initial_bones as usize,
            init_iters: p.init_iters as usize,
            min_bones: p.min_bones as usize,
            target_bones: p.target_bones as usize,
            error_threshold: p.error_threshold,
            prune_iters: p.prune_iters as usize,
            ssdr: SsdrOptions {
                iterations: p.iterations as usize,
                weights_smooth: p.weights_smooth,
                max_influences: p.max_influences as usize,
                ..Default::default()
            },
        };
        let cancel = || ctx.check_cancel();
        let skel = le_skeleton(Some(&mesh), &traj, &opt, &cancel)?;
        Outputs::new().with("skeleton", skel)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(LeSkeleton);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::validate_skeleton;
    use crate::ssdr::tests::synth::*;

    fn ok() -> Result<(), NodeError> {
        Ok(())
    }

    #[test]
    fn three_segment_arm_prunes_to_three_bones_with_joints_at_the_hinges() {
        let c = chain(3, 150, 10, 1.0);
        let opt = LeOptions {
            initial_bones: 12,
            ..Default::default()
        };
        let skel = le_skeleton(None, &trajectory(c.frames.clone()), &opt, &ok).unwrap();
        validate_skeleton(&skel).unwrap();
        let used: std::collections::BTreeSet<u32> = skel
            .weights
            .iter()
            .flat_map(|w| w.iter().map(|x| x.0))
            .collect();
        assert!(used.len() <= 4, "{} bones in use", used.len());
        for h in &c.hinges[..2] {
            let d = skel
                .joints
                .iter()
                .map(|j| (j - h).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(d < 0.15, "no joint near the hinge {h:?}: {:?}", skel.joints);
        }
        // Reconstruction with the skeleton's weights and transforms stays accurate.
        let m: Vec<Vec<Rt>> = skel
            .bone_transforms
            .iter()
            .map(|f| f.iter().map(Rt::from_iso).collect())
            .collect();
        let e = sequence_rmse(&reconstruct(&c.rest, &skel.weights, &m), &c.frames);
        assert!(e < 0.03, "rmse {e}");
    }

    #[test]
    fn region_growing_labels_recover_rigid_parts() {
        let c = chain(2, 100, 6, 1.0);
        let adj = knn_graph(&c.rest, 8).unwrap();
        let wrong: Vec<u32> = c.rest.iter().map(|u| u32::from(u.x > 0.7)).collect();
        let l = compute_labels(&c.rest, &c.frames, &adj, &wrong, &c.transforms, 2);
        let agree = l.iter().zip(&c.segment).filter(|(a, b)| a == b).count();
        assert!(
            agree as f64 > 0.97 * l.len() as f64,
            "{agree} of {}",
            l.len()
        );
    }

    #[test]
    fn errors_on_bad_input() {
        let c = chain(2, 50, 3, 0.5);
        let opt = LeOptions::default();
        assert!(le_skeleton(None, &trajectory(vec![]), &opt, &ok).is_err());
        let mesh = Mesh {
            positions: c.rest[..10].to_vec(),
            ..Default::default()
        };
        assert!(le_skeleton(Some(&mesh), &trajectory(c.frames.clone()), &opt, &ok).is_err());
    }

    /// Timings on ~3000 vertices × 60 frames (run with `--ignored --nocapture`).
    #[test]
    #[ignore]
    fn timing_3000_vertices_60_frames() {
        use std::time::Instant;
        let mut c = chain(3, 1000, 60, 0.8);
        let truth = chain_weights(&c, 0.2);
        c.frames = skin(&c.rest, &truth, &c.transforms);
        let traj = trajectory(c.frames.clone());
        let curve = chain_curve(&c, 0.05);
        let t = Instant::now();
        let (sb, rep) =
            crate::split_bones::split_bones(&curve, &traj, &Default::default()).unwrap();
        eprintln!(
            "SplitBones: {:?}, {} bones, {rep:?} joints {:?}",
            t.elapsed(),
            sb.bones.len(),
            sb.joints.iter().map(|j| j.x).collect::<Vec<_>>()
        );
        let t = Instant::now();
        let (ss, hist) = crate::ssdr::refine_skeleton(
            &sb,
            &traj,
            Some(&curve),
            &SsdrOptions::default(),
            16,
            &ok,
        )
        .unwrap();
        eprintln!("SSDR: {:?}, rmse {hist:?}", t.elapsed());
        validate_skeleton(&ss).unwrap();
        let t = Instant::now();
        let z = crate::zhang::zhang_skeleton(None, &traj, &Default::default()).unwrap();
        eprintln!("Zhang: {:?}, {} joints", t.elapsed(), z.joints.len());
        let t = Instant::now();
        let l = le_skeleton(None, &traj, &LeOptions::default(), &ok).unwrap();
        eprintln!("Le: {:?}, {} joints", t.elapsed(), l.joints.len());
    }
}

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

use std::collections::HashMap;

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::skeleton::check_trajectory;
use crate::ssdr::motion::{choose_root, joint_motion, joint_vertex_sets_from_curve};
use crate::ssdr::transforms::{cluster_transforms, reconstruct, Rt};
use crate::types::{CurveSkeleton, MotionSkeleton, Trajectory, M3, V3};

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

/// Additive sufficient statistics of a vertex set at one frame for the rigid-fit cost.
#[derive(Clone, Copy, Debug, Default)]
struct Stats {
    n: f64,
    su: V3,
    sx: V3,
    suu: f64,
    sxx: f64,
    sxu: M3,
}

impl Stats {
    fn add(&mut self, u: &V3, x: &V3) {
        self.n += 1.0;
        self.su += u;
        self.sx += x;
        self.suu += u.norm_squared();
        self.sxx += x.norm_squared();
        self.sxu += x * u.transpose();
    }
    fn plus(&self, o: &Stats) -> Stats {
        Stats {
            n: self.n + o.n,
            su: self.su + o.su,
            sx: self.sx + o.sx,
            suu: self.suu + o.suu,
            sxx: self.sxx + o.sxx,
            sxu: self.sxu + o.sxu,
        }
    }
    fn minus(&self, o: &Stats) -> Stats {
        Stats {
            n: self.n - o.n,
            su: self.su - o.su,
            sx: self.sx - o.sx,
            suu: self.suu - o.suu,
            sxx: self.sxx - o.sxx,
            sxu: self.sxu - o.sxu,
        }
    }
    /// min over rigid (R, T) of Σ ‖x − (R u + T)‖².
    fn cost(&self) -> f64 {
        if self.n < 0.5 {
            return 0.0;
        }
        let h = self.sxu - self.sx * self.su.transpose() / self.n;
        let sv = h.singular_values();
        let mut s = [sv[0], sv[1], sv[2]];
        s.sort_by(|a, b| b.total_cmp(a));
        let sign = if h.determinant() < 0.0 { -1.0 } else { 1.0 };
        let tr = s[0] + s[1] + sign * s[2];
        let c = self.sxx - self.sx.norm_squared() / self.n + self.suu
            - self.su.norm_squared() / self.n
            - 2.0 * tr;
        c.max(0.0)
    }
}

/// Maximal paths between key nodes (degree ≠ 2) of an undirected graph; loops are cut at their middle node.
pub fn decompose_curves(n_nodes: usize, edges: &[[u32; 2]]) -> Vec<Vec<u32>> {
    let mut adj = vec![Vec::new(); n_nodes];
    for &[a, b] in edges {
        if a != b && (a as usize) < n_nodes && (b as usize) < n_nodes {
            adj[a as usize].push(b);
            adj[b as usize].push(a);
        }
    }
    for a in &mut adj {
        a.sort_unstable();
        a.dedup();
    }
    let key = |k: usize| adj[k].len() != 2 && !adj[k].is_empty();
    let mut visited = std::collections::HashSet::new();
    let ekey = |a: u32, b: u32| (a.min(b), a.max(b));
    let mut curves = Vec::new();
    let walk = |start: usize,
                first: u32,
                visited: &mut std::collections::HashSet<(u32, u32)>,
                is_key: &dyn Fn(usize) -> bool| {
        let mut path = vec![start as u32, first];
        visited.insert(ekey(start as u32, first));
        let (mut prev, mut cur) = (start as u32, first);
        while !is_key(cur as usize) && cur as usize != start {
            let Some(&next) = adj[cur as usize].iter().find(|&&m| m != prev) else {
                break;
            };
            if !visited.insert(ekey(cur, next)) {
                break;
            }
            path.push(next);
            prev = cur;
            cur = next;
        }
        path
    };
    let mut raw = Vec::new();
    #[allow(clippy::needless_range_loop)]
    // k is the node id passed to key/ekey/walk, not only an index
    for k in 0..n_nodes {
        if key(k) {
            for &m in &adj[k] {
                if !visited.contains(&ekey(k as u32, m)) {
                    raw.push(walk(k, m, &mut visited, &key));
                }
            }
        }
    }
    // Pure cycles (every node of degree 2): start anywhere.
    #[allow(clippy::needless_range_loop)] // k is the node id passed to ekey/walk, not only an index
    for k in 0..n_nodes {
        for &m in &adj[k].clone() {
            if !visited.contains(&ekey(k as u32, m)) {
                let start = k;
                raw.push(walk(start, m, &mut visited, &|x| x == start));
            }
        }
    }
    for p in raw {
        if p.len() >= 3 && p[0] == p[p.len() - 1] {
            let mid = p.len() / 2;
            curves.push(p[..=mid].to_vec());
            curves.push(p[mid..].to_vec());
        } else if p.len() >= 2 && p[0] != p[p.len() - 1] {
            curves.push(p);
        }
    }
    curves
}

#[derive(Clone, Copy, Debug)]
struct Piece {
    curve: usize,
    /// Joint positions (indices into the curve path).
    s: usize,
    e: usize,
    /// Owned node positions (inclusive).
    lo: usize,
    hi: usize,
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

/// Step 2: the vertex units of every curve, one per curve node: `units[c][i]` is the set S of node `i` of curve
/// `c`, and at the two ends that curve's share of the key node's set (each vertex of a key node goes to the
/// incident curve whose node next to the key node is nearest).
fn curve_units(curve: &CurveSkeleton, curves: &[Vec<u32>], rest: &[V3]) -> Vec<Vec<Vec<u32>>> {
    let mut sets = vec![Vec::new(); curve.nodes.len()];
    for (v, &k) in curve.vertex_node.iter().enumerate() {
        sets[k as usize].push(v as u32);
    }
    // Shares of key-node sets: (curve, end 0/1) → vertices.
    let mut incident: HashMap<u32, Vec<(usize, usize, u32)>> = HashMap::new();
    for (c, p) in curves.iter().enumerate() {
        incident.entry(p[0]).or_default().push((c, 0, p[1]));
        incident
            .entry(p[p.len() - 1])
            .or_default()
            .push((c, 1, p[p.len() - 2]));
    }
    let mut share: HashMap<(usize, usize), Vec<u32>> = HashMap::new();
    for (&k, inc) in &incident {
        for &v in &sets[k as usize] {
            let u = rest[v as usize];
            if let Some(&(c, end, _)) = inc.iter().min_by(|a, b| {
                (curve.nodes[a.2 as usize] - u)
                    .norm()
                    .total_cmp(&(curve.nodes[b.2 as usize] - u).norm())
            }) {
                share.entry((c, end)).or_default().push(v);
            }
        }
    }
    curves
        .iter()
        .enumerate()
        .map(|(c, p)| {
            (0..p.len())
                .map(|i| {
                    if i == 0 {
                        share.get(&(c, 0)).cloned().unwrap_or_default()
                    } else if i == p.len() - 1 {
                        share.get(&(c, 1)).cloned().unwrap_or_default()
                    } else {
                        sets[p[i] as usize].clone()
                    }
                })
                .collect()
        })
        .collect()
}

/// A candidate split of a piece: (position, relative drop, RC before, RC after).
type Candidate = (usize, f64, f64, f64);

/// Step 3: the reconstruction cost (Eq. 8) of any range of a curve's units, from prefix sums of their per-frame
/// sufficient statistics.
struct CurveCosts {
    /// `prefix[c][t][i]` = Σ of the statistics of the units < i of curve c at frame t.
    prefix: Vec<Vec<Vec<Stats>>>,
    /// `counts[c][i]` = the number of vertices in the units < i of curve c.
    counts: Vec<Vec<usize>>,
    frames: usize,
    /// RC below which a piece counts as exactly rigid (1e-6 of the model's extent).
    floor: f64,
    /// Minimum vertices on each side of a split.
    min: usize,
}

impl CurveCosts {
    fn new(
        units: &[Vec<Vec<u32>>],
        frames: &[Vec<V3>],
        rest: &[V3],
        min_cluster_size: usize,
    ) -> Self {
        let prefix: Vec<Vec<Vec<Stats>>> = units
            .par_iter()
            .map(|us| {
                frames
                    .iter()
                    .map(|f| {
                        let mut acc = vec![Stats::default()];
                        for u in us {
                            let mut s = Stats::default();
                            for &v in u {
                                s.add(&rest[v as usize], &f[v as usize]);
                            }
                            let last = acc[acc.len() - 1];
                            acc.push(last.plus(&s));
                        }
                        acc
                    })
                    .collect()
            })
            .collect();
        let counts: Vec<Vec<usize>> = units
            .iter()
            .map(|us| {
                let mut acc = vec![0];
                for u in us {
                    acc.push(acc[acc.len() - 1] + u.len());
                }
                acc
            })
            .collect();
        CurveCosts {
            prefix,
            counts,
            frames: frames.len(),
            floor: 1e-6 * crate::geom::bbox_diagonal(rest).max(1e-12),
            min: min_cluster_size.max(1),
        }
    }

    /// Vertices of units `lo..=hi` of curve `c`.
    fn count(&self, c: usize, lo: usize, hi: usize) -> usize {
        self.counts[c][hi + 1] - self.counts[c][lo]
    }

    /// Σ_t of the rigid-fit residual of units `lo..=hi` of curve `c`.
    fn energy(&self, c: usize, lo: usize, hi: usize) -> f64 {
        self.prefix[c]
            .iter()
            .map(|p| p[hi + 1].minus(&p[lo]).cost())
            .sum()
    }

    /// RC of Eq. 8 (Eq. 9 for two sides) from an energy and a vertex count.
    fn rc(&self, e: f64, n: usize) -> f64 {
        if n == 0 {
            0.0
        } else {
            (e / (self.frames as f64 * n as f64)).sqrt()
        }
    }

    /// Step 4: the best split of a piece by Eq. 9, if both sides can have `min` vertices and the piece is not
    /// already exactly rigid.
    fn best(&self, p: &Piece) -> Option<Candidate> {
        let total = self.count(p.curve, p.lo, p.hi);
        if total < 2 * self.min {
            return None;
        }
        let old = self.rc(self.energy(p.curve, p.lo, p.hi), total);
        if old <= self.floor {
            return None;
        }
        let mut out: Option<(usize, f64)> = None;
        for i in (p.s + 1)..p.e {
            if i < p.lo || i >= p.hi {
                continue;
            }
            let (na, nb) = (
                self.count(p.curve, p.lo, i),
                self.count(p.curve, i + 1, p.hi),
            );
            if na < self.min || nb < self.min {
                continue;
            }
            let new = self.rc(
                self.energy(p.curve, p.lo, i) + self.energy(p.curve, i + 1, p.hi),
                na + nb,
            );
            if out.is_none_or(|o| new < o.1) {
                out = Some((i, new));
            }
        }
        out.map(|(i, new)| (i, 1.0 - new / old, old, new))
    }
}

/// Step 4: split the curves greedily, largest drop first, then undo the splits the merge pass finds useless.
fn split_pieces(
    curves: &[Vec<u32>],
    costs: &CurveCosts,
    opt: &SplitOptions,
) -> (Vec<Piece>, SplitReport) {
    let mut pieces: Vec<Piece> = curves
        .iter()
        .enumerate()
        .map(|(c, p)| Piece {
            curve: c,
            s: 0,
            e: p.len() - 1,
            lo: 0,
            hi: p.len() - 1,
        })
        .collect();
    let mut cand: Vec<Option<Candidate>> = pieces.par_iter().map(|p| costs.best(p)).collect();
    let mut splits = vec![0usize; curves.len()];
    let mut report = SplitReport {
        curves: curves.len(),
        ..Default::default()
    };
    while pieces.len() < opt.max_bones {
        let pick = (0..pieces.len())
            .filter(|&k| splits[pieces[k].curve] < opt.max_splits_per_curve)
            .filter_map(|k| cand[k].map(|c| (k, c)))
            .filter(|(_, c)| c.1 >= opt.epsilon_split)
            .max_by(|a, b| a.1 .1.total_cmp(&b.1 .1));
        let Some((k, (i, _, old, new))) = pick else {
            break;
        };
        let p = pieces[k];
        let a = Piece { e: i, hi: i, ..p };
        let b = Piece {
            s: i,
            lo: i + 1,
            ..p
        };
        pieces[k] = a;
        pieces.push(b);
        cand[k] = costs.best(&a);
        cand.push(costs.best(&b));
        splits[p.curve] += 1;
        report.splits += 1;
        report.drops.push((old, new));
    }
    merge_pieces(&mut pieces, &mut splits, &mut report, costs, opt);
    (pieces, report)
}

/// Step 4, merge pass: undo a split when the same criterion would not split the merged piece at all (greedy
/// splitting of a curve with several hinges can first cut a rigid part in the middle).
fn merge_pieces(
    pieces: &mut Vec<Piece>,
    splits: &mut [usize],
    report: &mut SplitReport,
    costs: &CurveCosts,
    opt: &SplitOptions,
) {
    loop {
        let mut best_merge: Option<(usize, usize, f64)> = None;
        for a in 0..pieces.len() {
            for b in 0..pieces.len() {
                let (pa, pb) = (pieces[a], pieces[b]);
                if a == b || pa.curve != pb.curve || pa.e != pb.s || pa.hi + 1 != pb.lo {
                    continue;
                }
                let merged = Piece {
                    e: pb.e,
                    hi: pb.hi,
                    ..pa
                };
                let drop = costs.best(&merged).map_or(0.0, |c| c.1);
                if drop < opt.epsilon_split && best_merge.is_none_or(|m| drop < m.2) {
                    best_merge = Some((a, b, drop));
                }
            }
        }
        let Some((a, b, _)) = best_merge else { break };
        let pb = pieces[b];
        pieces[a].e = pb.e;
        pieces[a].hi = pb.hi;
        pieces.remove(b);
        splits[pb.curve] -= 1;
        report.splits -= 1;
        report.merges += 1;
    }
}

/// Step 5's result: the joints and the bone tree over them.
struct BoneTree {
    joints: Vec<V3>,
    /// The curve node of each joint.
    joint_node: Vec<u32>,
    parents: Vec<Option<u32>>,
    bones: Vec<[u32; 2]>,
    /// The piece of each bone (`None`: a vertex-less bone linking two components).
    bone_piece: Vec<Option<usize>>,
}

/// Step 5: joints at the pieces' end nodes, the root nearest the vertex centroid, and a spanning tree over the
/// pieces (BFS from the root), separate components linked by a bone between their nearest joints.
fn bone_tree(
    curve: &CurveSkeleton,
    curves: &[Vec<u32>],
    pieces: &[Piece],
    rest: &[V3],
) -> BoneTree {
    let mut joint_of: HashMap<u32, u32> = HashMap::new();
    let mut joints = Vec::new();
    let mut joint_node = Vec::new();
    let mut piece_edges = Vec::new();
    for p in pieces {
        let path = &curves[p.curve];
        let mut j = |node: u32| {
            *joint_of.entry(node).or_insert_with(|| {
                joints.push(curve.nodes[node as usize]);
                joint_node.push(node);
                (joints.len() - 1) as u32
            })
        };
        let (a, b) = (j(path[p.s]), j(path[p.e]));
        piece_edges.push([a, b]);
    }
    let nj = joints.len();
    let centroid = rest.iter().sum::<V3>() / rest.len() as f64;
    let root = choose_root(&joints, &piece_edges, &centroid);
    let mut tree = BoneTree {
        joints,
        joint_node,
        parents: vec![None; nj],
        bones: Vec::new(),
        bone_piece: Vec::new(),
    };
    let mut inc = vec![Vec::new(); nj];
    for (e, &[a, b]) in piece_edges.iter().enumerate() {
        inc[a as usize].push(e);
        inc[b as usize].push(e);
    }
    let mut reached = vec![false; nj];
    let mut used_piece = vec![false; pieces.len()];
    let mut grow = |start: usize, reached: &mut Vec<bool>, tree: &mut BoneTree| {
        reached[start] = true;
        let mut queue = std::collections::VecDeque::from([start]);
        while let Some(x) = queue.pop_front() {
            for &e in &inc[x] {
                if used_piece[e] {
                    continue;
                }
                let [a, b] = piece_edges[e];
                let y = if a as usize == x { b } else { a } as usize;
                if reached[y] {
                    continue;
                }
                used_piece[e] = true;
                reached[y] = true;
                tree.parents[y] = Some(x as u32);
                tree.bones.push([x as u32, y as u32]);
                tree.bone_piece.push(Some(e));
                queue.push_back(y);
            }
        }
    };
    grow(root, &mut reached, &mut tree);
    while let Some(_first) = reached.iter().position(|r| !r) {
        let mut link: Option<(f64, usize, usize)> = None;
        for a in (0..nj).filter(|&a| reached[a]) {
            for b in (0..nj).filter(|&b| !reached[b]) {
                let d = (tree.joints[a] - tree.joints[b]).norm();
                if link.is_none_or(|l| d < l.0) {
                    link = Some((d, a, b));
                }
            }
        }
        let Some((_, a, b)) = link else { break };
        tree.parents[b] = Some(a as u32);
        tree.bones.push([a as u32, b as u32]);
        tree.bone_piece.push(None);
        grow(b, &mut reached, &mut tree);
    }
    tree
}

/// Step 6: each vertex hard-assigned to the bone of its piece; vertices of no bone's piece (the bone closing a
/// cycle was dropped) go to the nearest bone with data.
fn hard_labels(
    tree: &BoneTree,
    pieces: &[Piece],
    units: &[Vec<Vec<u32>>],
    rest: &[V3],
) -> Vec<u32> {
    let n = rest.len();
    let nb = tree.bones.len();
    let mut label = vec![u32::MAX; n];
    for (b, p) in tree.bone_piece.iter().enumerate() {
        if let Some(e) = p {
            let pc = pieces[*e];
            for unit in &units[pc.curve][pc.lo..=pc.hi] {
                for &v in unit {
                    label[v as usize] = b as u32;
                }
            }
        }
    }
    if label.contains(&u32::MAX) {
        let (joints, bones) = (&tree.joints, &tree.bones);
        let seg = |b: usize, u: &V3| {
            let (a, c) = (joints[bones[b][0] as usize], joints[bones[b][1] as usize]);
            let d = c - a;
            let s = if d.norm_squared() > 0.0 {
                ((u - a).dot(&d) / d.norm_squared()).clamp(0.0, 1.0)
            } else {
                0.0
            };
            (u - (a + s * d)).norm()
        };
        let with_data: Vec<usize> = (0..nb).filter(|&b| tree.bone_piece[b].is_some()).collect();
        let pool: Vec<usize> = if with_data.is_empty() {
            (0..nb).collect()
        } else {
            with_data
        };
        for v in 0..n {
            if label[v] == u32::MAX {
                let u = rest[v];
                if let Some(&b) = pool
                    .iter()
                    .min_by(|&&a, &&b| seg(a, &u).total_cmp(&seg(b, &u)))
                {
                    label[v] = b as u32;
                }
            }
        }
    }
    label
}

/// Step 6: bones with too few vertices take the motion of their parent bone (or of the nearest bone with data).
fn borrow_parent_motion(transforms: &mut [Vec<Rt>], label: &[u32], tree: &BoneTree) {
    let (joints, bones) = (&tree.joints, &tree.bones);
    let nb = bones.len();
    let mut size = vec![0usize; nb];
    for &l in label {
        if (l as usize) < nb {
            size[l as usize] += 1;
        }
    }
    let bone_of_child: HashMap<u32, usize> =
        bones.iter().enumerate().map(|(b, e)| (e[1], b)).collect();
    let mid = |b: usize| (joints[bones[b][0] as usize] + joints[bones[b][1] as usize]) / 2.0;
    for b in 0..nb {
        if size[b] >= 3 {
            continue;
        }
        let src = bone_of_child
            .get(&bones[b][0])
            .copied()
            .filter(|&pb| pb < b || size[pb] >= 3)
            .or_else(|| {
                (0..nb).filter(|&o| size[o] >= 3).min_by(|&x, &y| {
                    (mid(x) - mid(b))
                        .norm()
                        .total_cmp(&(mid(y) - mid(b)).norm())
                })
            });
        if let Some(s) = src {
            for f in transforms.iter_mut() {
                f[b] = f[s];
            }
        }
    }
}

/// Step 6: the curve-node vertex set of every joint for its motion (Eq. 14): exactly the joint's node (the
/// matching by position of [`joint_vertex_sets_from_curve`] can tie for coincident nodes), or that matching's
/// set when the node has no vertices.
fn joint_sets(curve: &CurveSkeleton, tree: &BoneTree) -> Vec<Vec<u32>> {
    let sets = joint_vertex_sets_from_curve(&tree.joints, curve);
    tree.joint_node
        .iter()
        .zip(sets)
        .map(|(&k, s)| {
            if sets_nonempty(curve, k) {
                curve
                    .vertex_node
                    .iter()
                    .enumerate()
                    .filter(|(_, &x)| x == k)
                    .map(|(v, _)| v as u32)
                    .collect()
            } else {
                s
            }
        })
        .collect()
}

fn sets_nonempty(curve: &CurveSkeleton, k: u32) -> bool {
    curve.vertex_node.contains(&k)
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
mod tests {
    use super::*;
    use crate::skeleton::validate_skeleton;
    use crate::ssdr::tests::synth::*;

    #[test]
    fn decomposes_a_star_and_a_cycle() {
        // Star: centre 0 with three arms of 2 nodes each.
        let edges = [[0, 1], [1, 2], [0, 3], [3, 4], [0, 5], [5, 6]];
        let c = decompose_curves(7, &edges);
        assert_eq!(c.len(), 3);
        assert!(c.iter().all(|p| p.len() == 3 && (p[0] == 0 || p[2] == 0)));
        // A pure 6-cycle becomes two curves.
        let ring: Vec<[u32; 2]> = (0..6).map(|k| [k, (k + 1) % 6]).collect();
        let c = decompose_curves(6, &ring);
        assert_eq!(c.len(), 2);
        assert_eq!(c.iter().map(|p| p.len() - 1).sum::<usize>(), 6);
    }

    #[test]
    fn rigid_cost_from_statistics_matches_kabsch() {
        let c = chain(2, 100, 3, 0.8);
        let f = &c.frames[2];
        let mut s = Stats::default();
        for (u, x) in c.rest.iter().zip(f) {
            s.add(u, x);
        }
        let m = crate::geom::kabsch(&c.rest, f, None).unwrap();
        let direct: f64 = c
            .rest
            .iter()
            .zip(f)
            .map(|(u, x)| ((m * nalgebra::Point3::from(*u)).coords - x).norm_squared())
            .sum();
        assert!(
            (s.cost() - direct).abs() < 1e-9 * (1.0 + direct),
            "{} vs {direct}",
            s.cost()
        );
    }

    #[test]
    fn hinge_chain_is_split_at_the_hinge() {
        let c = chain(2, 200, 12, 1.0);
        let curve = chain_curve(&c, 0.05);
        let traj = trajectory(c.frames.clone());
        let (skel, rep) = split_bones(&curve, &traj, &SplitOptions::default()).unwrap();
        validate_skeleton(&skel).unwrap();
        assert_eq!(rep.curves, 1);
        assert_eq!(skel.bones.len(), 2, "{rep:?}");
        // The middle joint (degree 2) is at the hinge.
        let mid = (0..3)
            .find(|&j| {
                skel.bones
                    .iter()
                    .filter(|b| b.contains(&(j as u32)))
                    .count()
                    == 2
            })
            .unwrap();
        assert!(
            (skel.joints[mid] - c.hinges[0]).norm() <= 0.051,
            "{:?}",
            skel.joints[mid]
        );
        // Root: no junction → a leaf.
        let root = skel.root().unwrap();
        assert_ne!(root, mid);
        // Joint motion follows the hinge.
        for (t, f) in skel.joint_positions.iter().enumerate() {
            let truth = c.transforms[t][0].apply(&c.hinges[0]);
            assert!((f[mid] - truth).norm() < 0.08, "frame {t}");
        }
    }

    #[test]
    fn three_segment_chain_gets_three_bones_and_rigid_parts_stay_whole() {
        let c = chain(3, 150, 10, 0.9);
        let curve = chain_curve(&c, 0.05);
        let (skel, _) = split_bones(
            &curve,
            &trajectory(c.frames.clone()),
            &SplitOptions::default(),
        )
        .unwrap();
        validate_skeleton(&skel).unwrap();
        assert_eq!(skel.bones.len(), 3);
        for h in &c.hinges[..2] {
            assert!(
                skel.joints.iter().any(|j| (j - h).norm() <= 0.051),
                "no joint at {h:?}"
            );
        }
        // A rigid (non-moving) sequence is not split.
        let still = trajectory(vec![c.rest.clone(); 4]);
        let (skel, rep) = split_bones(&curve, &still, &SplitOptions::default()).unwrap();
        assert_eq!((skel.bones.len(), rep.splits), (1, 0));
    }

    #[test]
    fn star_root_is_the_junction() {
        // Three straight arms from the origin; vertices along each arm, moving rigidly.
        let dirs = [V3::x(), V3::y(), -V3::x()];
        let mut nodes = vec![V3::zeros()];
        let mut edges = Vec::new();
        for d in &dirs {
            for k in 1..=10 {
                nodes.push(d * (k as f64 * 0.1));
                let id = nodes.len() as u32 - 1;
                edges.push([if k == 1 { 0 } else { id - 1 }, id]);
            }
        }
        let mut rest = Vec::new();
        let mut vn = Vec::new();
        for (k, p) in nodes.iter().enumerate() {
            for s in 0..6 {
                let a = s as f64;
                rest.push(p + V3::new(0.02 * a.cos(), 0.02 * a.sin(), 0.01 * a));
                vn.push(k as u32);
            }
        }
        let curve = CurveSkeleton {
            nodes,
            edges,
            vertex_node: vn,
        };
        let frames = vec![
            rest.clone(),
            rest.iter().map(|p| p + V3::new(0.1, 0.0, 0.0)).collect(),
        ];
        let (skel, _) = split_bones(&curve, &trajectory(frames), &SplitOptions::default()).unwrap();
        validate_skeleton(&skel).unwrap();
        assert_eq!(skel.bones.len(), 3);
        assert!(skel.joints[skel.root().unwrap()].norm() < 1e-12);
    }

    #[test]
    fn errors_on_bad_input() {
        let c = chain(2, 50, 3, 0.5);
        let curve = chain_curve(&c, 0.1);
        let opt = SplitOptions::default();
        assert!(split_bones(&curve, &trajectory(vec![]), &opt).is_err());
        let short = trajectory(vec![c.rest[..10].to_vec()]);
        assert!(split_bones(&curve, &short, &opt).is_err());
        let mut bad = curve.clone();
        bad.vertex_node[0] = 999;
        assert!(split_bones(&bad, &trajectory(c.frames.clone()), &opt).is_err());
        let mut none = curve.clone();
        none.edges.clear();
        assert!(split_bones(&none, &trajectory(c.frames.clone()), &opt).is_err());
    }

    #[test]
    fn node_cooks() {
        let c = chain(2, 60, 4, 0.5);
        let mut m = std::collections::BTreeMap::new();
        m.insert(
            "curve".to_string(),
            t4d_runtime::Value::encode(chain_curve(&c, 0.1)).unwrap().0,
        );
        m.insert(
            "trajectory".to_string(),
            t4d_runtime::Value::encode(trajectory(c.frames.clone()))
                .unwrap()
                .0,
        );
        let ctx = CookCtx::standalone("split", Default::default());
        assert!(SplitBones.cook(&ctx, &Inputs::from_values(m)).is_ok());
    }
}

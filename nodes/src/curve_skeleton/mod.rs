//! Curve skeleton of an incomplete, tracked mesh: paper Sec. 4.1 (Transfer4D, Maheshwari & Narain), following
//! the paper's code (`run_pygel.py`, `find_connected_components2.py`, `estimate_joint_location.py`).
//!
//! 1. Split the frame-0 mesh into connected components; simplify components above `max_vertices` (vertex
//!    clustering on a grid; the paper uses quadric simplification to ≤ 8000 vertices).
//! 2. Skeletonize each component with local separators (Bærentzen & Rotenberg 2021; see
//!    [`local_separators`]); drop components whose skeleton has ≤ `min_component_nodes` nodes.
//! 3. Collapse every cycle into one node at the mean of its nodes.
//! 4. Prune leaf branches: a leaf whose path (through degree-2 nodes) reaches a junction within
//!    `prune_length` nodes, junction included, is removed and its vertices go to the junction.
//! 5. Place the nodes by Eq. 7 (ROSA-style, [`placement`]) instead of at set centroids.
//! 6. Link the separate skeleton pieces: candidate links join the nodes of vertices that are among each other's
//!    25 nearest neighbours in pixel space (camera given) or 3D; links are taken by increasing bone-length
//!    variation max_t ‖J_a(t) − J_b(t)‖ / min_t ‖J_a(t) − J_b(t)‖ over the trajectory (J(t) = node + mean
//!    displacement of its vertices), Kruskal-style, rejecting links with variation ≥ `max_link_variation` (4).
//! 7. Merge adjacent nodes closer than `merge_distance`.
//!
//! The output partitions every mesh vertex among the skeleton nodes (`vertex_node`, the sets S_i).

pub mod local_separators;
pub mod placement;

use std::collections::{BTreeSet, BinaryHeap, HashMap, HashSet};

use t4d_runtime::prelude::*;

use crate::types::{Camera, CurveSkeleton, Mesh, Trajectory, V3};
use local_separators::{ls_skeleton, LsParams, PosGraph};
use placement::{place_nodes, PlacementWeights};

/// Options of [`curve_skeleton`] (the node's params).
#[derive(Clone, Debug)]
pub struct SkeletonOptions {
    pub quality_noise_level: f64,
    pub min_component_nodes: usize,
    pub prune_length: usize,
    pub merge_distance: f64,
    pub max_vertices: usize,
    pub max_link_variation: f64,
    pub link_neighbours: usize,
    pub placement: Option<PlacementWeights>,
    pub seed: u64,
}

impl Default for SkeletonOptions {
    fn default() -> Self {
        SkeletonOptions {
            quality_noise_level: 0.09,
            min_component_nodes: 6,
            prune_length: 3,
            merge_distance: 0.05,
            max_vertices: 8000,
            max_link_variation: 4.0,
            link_neighbours: 25,
            placement: Some(PlacementWeights::default()),
            seed: 1,
        }
    }
}

/// Working skeleton: positions, adjacency, liveness, and a forward pointer for killed nodes.
#[derive(Clone, Debug, Default)]
struct Skel {
    pos: Vec<V3>,
    adj: Vec<BTreeSet<u32>>,
    alive: Vec<bool>,
    fwd: Vec<u32>,
}

impl Skel {
    fn add(&mut self, p: V3) -> u32 {
        self.pos.push(p);
        self.adj.push(BTreeSet::new());
        self.alive.push(true);
        self.fwd.push(u32::MAX);
        (self.pos.len() - 1) as u32
    }
    fn connect(&mut self, a: u32, b: u32) {
        if a != b {
            self.adj[a as usize].insert(b);
            self.adj[b as usize].insert(a);
        }
    }
    fn deg(&self, a: u32) -> usize {
        self.adj[a as usize].len()
    }
    /// Kill `a`, sending its vertices to `to`.
    fn kill(&mut self, a: u32, to: u32) {
        let nb: Vec<u32> = self.adj[a as usize].iter().copied().collect();
        for b in nb {
            self.adj[b as usize].remove(&a);
        }
        self.adj[a as usize].clear();
        self.alive[a as usize] = false;
        self.fwd[a as usize] = to;
    }
    fn resolve(&self, mut a: u32) -> u32 {
        let mut guard = 0;
        while (a as usize) < self.fwd.len() && !self.alive[a as usize] && guard < self.fwd.len() {
            a = self.fwd[a as usize];
            guard += 1;
        }
        a
    }
    /// Renumber the live nodes; labels are resolved and remapped.
    fn compact(&self, labels: &mut [u32]) -> Skel {
        let mut map = vec![u32::MAX; self.pos.len()];
        let mut out = Skel::default();
        #[allow(clippy::needless_range_loop)] // i indexes alive, pos and map together
        for i in 0..self.pos.len() {
            if self.alive[i] {
                map[i] = out.add(self.pos[i]);
            }
        }
        for i in 0..self.pos.len() {
            if self.alive[i] {
                for &j in &self.adj[i] {
                    if map[j as usize] != u32::MAX {
                        out.connect(map[i], map[j as usize]);
                    }
                }
            }
        }
        for l in labels.iter_mut() {
            if *l != u32::MAX {
                let r = self.resolve(*l);
                *l = map.get(r as usize).copied().unwrap_or(u32::MAX);
            }
        }
        out
    }
    fn edges(&self) -> Vec<[u32; 2]> {
        let mut e = Vec::new();
        for (a, l) in self.adj.iter().enumerate() {
            if self.alive[a] {
                for &b in l {
                    if (a as u32) < b {
                        e.push([a as u32, b]);
                    }
                }
            }
        }
        e
    }
    /// Connected component id of every node (dead nodes: u32::MAX).
    fn components(&self) -> (Vec<u32>, usize) {
        let mut c = vec![u32::MAX; self.pos.len()];
        let mut k = 0;
        for s in 0..self.pos.len() {
            if !self.alive[s] || c[s] != u32::MAX {
                continue;
            }
            let mut st = vec![s as u32];
            c[s] = k;
            while let Some(u) = st.pop() {
                for &w in &self.adj[u as usize] {
                    if c[w as usize] == u32::MAX {
                        c[w as usize] = k;
                        st.push(w);
                    }
                }
            }
            k += 1;
        }
        (c, k as usize)
    }
}

/// Vertex clustering on a uniform grid, with the cell size chosen (bisection) so that at most `max_v` cells
/// are occupied. Returns cluster positions (means) and the cluster of every vertex.
pub fn cluster_vertices(pos: &[V3], max_v: usize) -> (Vec<V3>, Vec<u32>) {
    let Some((lo, hi)) = crate::geom::bbox(pos) else {
        return (Vec::new(), vec![0; pos.len()]);
    };
    let diag = (hi - lo).norm().max(1e-12);
    let key = |p: &V3, h: f64| {
        let q = (p - lo) / h;
        (q.x.floor() as i64, q.y.floor() as i64, q.z.floor() as i64)
    };
    let count = |h: f64| {
        let mut s = HashSet::new();
        for p in pos {
            s.insert(key(p, h));
        }
        s.len()
    };
    let (mut a, mut b) = (diag * 1e-5, diag);
    for _ in 0..30 {
        let m = (a * b).sqrt();
        if count(m) > max_v.max(1) {
            a = m;
        } else {
            b = m;
        }
    }
    let mut ids: HashMap<(i64, i64, i64), u32> = HashMap::new();
    let mut sum: Vec<V3> = Vec::new();
    let mut cnt: Vec<f64> = Vec::new();
    let map = pos
        .iter()
        .map(|p| {
            let k = key(p, b);
            let id = *ids.entry(k).or_insert_with(|| {
                sum.push(V3::zeros());
                cnt.push(0.0);
                (sum.len() - 1) as u32
            });
            sum[id as usize] += p;
            cnt[id as usize] += 1.0;
            id
        })
        .collect();
    let centres = sum.iter().zip(&cnt).map(|(s, c)| s / *c).collect();
    (centres, map)
}

fn finite(p: &V3) -> bool {
    p.iter().all(|c| c.is_finite())
}

/// Check the inputs (clear errors instead of panics).
pub fn validate(mesh: &Mesh, traj: &Trajectory) -> Result<(), NodeError> {
    let n = mesh.positions.len();
    if n == 0 {
        return Err(NodeError::invalid("input `mesh` has no vertices"));
    }
    if mesh.triangles.is_empty() {
        return Err(NodeError::invalid("input `mesh` has no triangles"));
    }
    if let Some(t) = mesh
        .triangles
        .iter()
        .find(|t| t.iter().any(|&i| i as usize >= n))
    {
        return Err(NodeError::invalid(format!(
            "triangle {t:?} of `mesh` refers to a vertex ≥ {n}"
        )));
    }
    if mesh.positions.iter().any(|p| !finite(p)) {
        return Err(NodeError::invalid("`mesh` has non-finite vertex positions"));
    }
    if traj.positions.is_empty() {
        return Err(NodeError::invalid("input `trajectory` has no frames"));
    }
    for (t, f) in traj.positions.iter().enumerate() {
        if f.len() != n {
            return Err(NodeError::invalid(format!(
                "trajectory frame {t} has {} positions but the mesh has {n} vertices",
                f.len()
            )));
        }
        if f.iter().any(|p| !finite(p)) {
            return Err(NodeError::invalid(format!(
                "trajectory frame {t} has non-finite positions"
            )));
        }
    }
    Ok(())
}

/// Local-separator skeletons of every mesh component (steps 1–2). Returns the joined skeleton and a label per
/// vertex (`u32::MAX` for vertices of dropped components).
fn component_skeletons(mesh: &Mesh, o: &SkeletonOptions) -> (Skel, Vec<u32>) {
    let n = mesh.positions.len();
    let (comp, ncomp) = crate::geom::components(n, &mesh.triangles);
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); ncomp];
    for v in 0..n {
        members[comp[v] as usize].push(v as u32);
    }
    let mut tris: Vec<Vec<[u32; 3]>> = vec![Vec::new(); ncomp];
    for t in &mesh.triangles {
        tris[comp[t[0] as usize] as usize].push(*t);
    }
    let mut local = vec![0u32; n];
    let mut skel = Skel::default();
    let mut labels = vec![u32::MAX; n];
    let mut candidates: Vec<(Skel, Vec<(u32, u32)>)> = Vec::new();
    for c in 0..ncomp {
        let mem = &members[c];
        if mem.len() < 3 {
            continue;
        }
        for (i, &v) in mem.iter().enumerate() {
            local[v as usize] = i as u32;
        }
        let pos: Vec<V3> = mem.iter().map(|&v| mesh.positions[v as usize]).collect();
        let (gpos, gmap) = if mem.len() > o.max_vertices {
            cluster_vertices(&pos, o.max_vertices)
        } else {
            (pos, (0..mem.len() as u32).collect())
        };
        let edges: Vec<[u32; 2]> = tris[c]
            .iter()
            .flat_map(|t| {
                let l = t.map(|v| gmap[local[v as usize] as usize]);
                [[l[0], l[1]], [l[1], l[2]], [l[2], l[0]]]
            })
            .collect();
        let g = PosGraph::new(gpos, &edges);
        let lp = LsParams {
            quality_noise_level: o.quality_noise_level,
            seed: o.seed.wrapping_add(c as u64),
            ..Default::default()
        };
        let s = ls_skeleton(&g, &lp);
        let mut cs = Skel::default();
        for p in &s.nodes {
            cs.add(*p);
        }
        for e in &s.edges {
            cs.connect(e[0], e[1]);
        }
        let lab: Vec<(u32, u32)> = mem
            .iter()
            .enumerate()
            .map(|(i, &v)| (v, s.node_of[gmap[i] as usize]))
            .collect();
        candidates.push((cs, lab));
    }
    // Drop small components; if all are small, keep the largest one so that there is a skeleton.
    let keep_any = candidates
        .iter()
        .any(|(s, _)| s.pos.len() > o.min_component_nodes);
    let largest = candidates
        .iter()
        .enumerate()
        .max_by_key(|(_, (s, _))| s.pos.len())
        .map(|(i, _)| i);
    for (i, (cs, lab)) in candidates.into_iter().enumerate() {
        let keep = if keep_any {
            cs.pos.len() > o.min_component_nodes
        } else {
            Some(i) == largest && !cs.pos.is_empty()
        };
        if !keep {
            continue;
        }
        let off = skel.pos.len() as u32;
        for p in &cs.pos {
            skel.add(*p);
        }
        for (a, l) in cs.adj.iter().enumerate() {
            for &b in l {
                skel.connect(a as u32 + off, b + off);
            }
        }
        for (v, l) in lab {
            if l != u32::MAX {
                labels[v as usize] = l + off;
            }
        }
    }
    (skel, labels)
}

/// Give every unlabelled vertex the label of its nearest labelled vertex.
fn fill_labels(points: &[V3], labels: &mut [u32]) {
    let known: Vec<u32> = (0..labels.len() as u32)
        .filter(|&v| labels[v as usize] != u32::MAX)
        .collect();
    if known.is_empty() || known.len() == labels.len() {
        return;
    }
    let pts: Vec<[f64; 3]> = known.iter().map(|&v| points[v as usize].into()).collect();
    let unknown: Vec<u32> = (0..labels.len() as u32)
        .filter(|&v| labels[v as usize] == u32::MAX)
        .collect();
    let nn = knn(
        &pts,
        &unknown
            .iter()
            .map(|&v| points[v as usize].into())
            .collect::<Vec<[f64; 3]>>(),
        1,
    );
    for (i, &v) in unknown.iter().enumerate() {
        if let Some(&j) = nn[i].first() {
            labels[v as usize] = labels[known[j as usize] as usize];
        }
    }
}

/// k nearest points of `pts` for each query (indices, nearest first). kiddo, with a brute-force fallback.
fn knn<const K: usize>(pts: &[[f64; K]], queries: &[[f64; K]], k: usize) -> Vec<Vec<u32>> {
    use kiddo::{ImmutableKdTree, SquaredEuclidean};
    let k = k.min(pts.len()).max(1);
    if pts.is_empty() {
        return vec![Vec::new(); queries.len()];
    }
    match ImmutableKdTree::<f64, K>::new_from_slice(pts) {
        Ok(tree) => {
            let kk = std::num::NonZero::new(k).unwrap_or(std::num::NonZero::<usize>::MIN);
            use rayon::prelude::*;
            queries
                .par_iter()
                .map(|q| {
                    tree.query(q)
                        .nearest_n::<SquaredEuclidean<f64>>(kk)
                        .execute()
                        .into_iter()
                        .map(|r| r.item)
                        .collect()
                })
                .collect()
        }
        Err(_) => queries
            .iter()
            .map(|q| {
                let mut d: Vec<(f64, u32)> = pts
                    .iter()
                    .enumerate()
                    .map(|(i, p)| ((0..K).map(|c| (p[c] - q[c]).powi(2)).sum::<f64>(), i as u32))
                    .collect();
                d.sort_by(|a, b| a.0.total_cmp(&b.0));
                d.into_iter().take(k).map(|x| x.1).collect()
            })
            .collect(),
    }
}

/// Step 3: collapse every cycle into one node at the mean of its nodes (repeated until acyclic).
fn collapse_cycles(s: &mut Skel) -> usize {
    let mut collapsed = 0;
    while let Some(cycle) = find_cycle(s) {
        let mean = cycle.iter().map(|&c| s.pos[c as usize]).sum::<V3>() / cycle.len() as f64;
        let inside: HashSet<u32> = cycle.iter().copied().collect();
        let mut outside = BTreeSet::new();
        for &c in &cycle {
            for &b in &s.adj[c as usize] {
                if !inside.contains(&b) {
                    outside.insert(b);
                }
            }
        }
        let new = s.add(mean);
        for &c in &cycle {
            s.kill(c, new);
        }
        for b in outside {
            s.connect(new, b);
        }
        collapsed += 1;
    }
    collapsed
}

fn find_cycle(s: &Skel) -> Option<Vec<u32>> {
    let k = s.pos.len();
    let mut state = vec![0u8; k];
    let mut parent = vec![u32::MAX; k];
    for root in 0..k {
        if !s.alive[root] || state[root] != 0 {
            continue;
        }
        let mut stack: Vec<(u32, Vec<u32>, usize)> =
            vec![(root as u32, s.adj[root].iter().copied().collect(), 0)];
        state[root] = 1;
        while let Some(top) = stack.last_mut() {
            let u = top.0;
            if top.2 < top.1.len() {
                let w = top.1[top.2];
                top.2 += 1;
                if w == parent[u as usize] {
                    continue;
                }
                match state[w as usize] {
                    1 => {
                        let at = stack.iter().rposition(|e| e.0 == w).unwrap_or(0);
                        return Some(stack[at..].iter().map(|e| e.0).collect());
                    }
                    0 => {
                        parent[w as usize] = u;
                        state[w as usize] = 1;
                        let nb = s.adj[w as usize].iter().copied().collect();
                        stack.push((w, nb, 0));
                    }
                    _ => {}
                }
            } else {
                state[u as usize] = 2;
                stack.pop();
            }
        }
    }
    None
}

/// Step 4: prune leaf branches whose path to a junction has ≤ `len` nodes (junction included).
fn prune_leaves(s: &mut Skel, len: usize) -> usize {
    let mut removed = 0;
    loop {
        let mut changed = false;
        for leaf in 0..s.pos.len() as u32 {
            if !s.alive[leaf as usize] || s.deg(leaf) != 1 {
                continue;
            }
            let mut path = vec![leaf];
            let mut prev = leaf;
            let Some(&first) = s.adj[leaf as usize].iter().next() else {
                continue;
            };
            let mut cur = first;
            while s.deg(cur) == 2 && path.len() < len {
                path.push(cur);
                let next = s.adj[cur as usize].iter().copied().find(|&x| x != prev);
                prev = cur;
                match next {
                    Some(nx) => cur = nx,
                    None => break,
                }
            }
            if s.deg(cur) > 2 && path.len() < len {
                for &p in &path {
                    s.kill(p, cur);
                }
                removed += path.len();
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    removed
}

/// Step 6: link skeleton pieces (see the module doc). Returns the number of links added.
fn link_components(
    s: &mut Skel,
    labels: &[u32],
    traj: &Trajectory,
    link_points: &LinkSpace,
    o: &SkeletonOptions,
) -> usize {
    let k = s.pos.len();
    let (comp, ncomp) = s.components();
    if ncomp < 2 {
        return 0;
    }
    // Node motion J_j(t) = x_j + mean displacement of its vertices.
    let frames = traj.positions.len();
    let mut disp = vec![vec![V3::zeros(); k]; frames];
    let mut cnt = vec![0.0f64; k];
    for &l in labels {
        if (l as usize) < k {
            cnt[l as usize] += 1.0;
        }
    }
    #[allow(clippy::needless_range_loop)] // t indexes disp and traj.positions together
    for t in 0..frames {
        for (v, &l) in labels.iter().enumerate() {
            if (l as usize) < k {
                disp[t][l as usize] += traj.positions[t][v] - traj.positions[0][v];
            }
        }
        for j in 0..k {
            if cnt[j] > 0.0 {
                disp[t][j] /= cnt[j];
            }
        }
        for j in 0..k {
            if cnt[j] == 0.0 {
                let nb: Vec<u32> = s.adj[j]
                    .iter()
                    .copied()
                    .filter(|&b| cnt[b as usize] > 0.0)
                    .collect();
                if !nb.is_empty() {
                    disp[t][j] =
                        nb.iter().map(|&b| disp[t][b as usize]).sum::<V3>() / nb.len() as f64;
                }
            }
        }
    }
    let variation = |a: usize, b: usize| {
        let (mut mn, mut mx) = (f64::INFINITY, 0.0f64);
        for dt in &disp[..frames] {
            let d = ((s.pos[a] + dt[a]) - (s.pos[b] + dt[b])).norm();
            mn = mn.min(d);
            mx = mx.max(d);
        }
        mx / (1e-6 + mn)
    };
    // Boundary candidates from k-NN of vertices.
    let nn = match link_points {
        LinkSpace::Pixel(p) => knn(p, p, o.link_neighbours + 1),
        LinkSpace::Space(p) => knn(p, p, o.link_neighbours + 1),
    };
    let mut boundary: HashSet<(u32, u32)> = HashSet::new();
    for (v, list) in nn.iter().enumerate() {
        let a = labels[v];
        if a as usize >= k {
            continue;
        }
        for &u in list {
            let b = labels[u as usize];
            if (b as usize) < k && comp[a as usize] != comp[b as usize] {
                boundary.insert((a.min(b), a.max(b)));
            }
        }
    }
    // Fallback candidates: the 8 nearest nodes of other pieces.
    let mut fallback: HashSet<(u32, u32)> = HashSet::new();
    let live: Vec<u32> = (0..k as u32).filter(|&j| s.alive[j as usize]).collect();
    for &a in &live {
        let mut d: Vec<(f64, u32)> = live
            .iter()
            .copied()
            .filter(|&b| comp[b as usize] != comp[a as usize])
            .map(|b| ((s.pos[a as usize] - s.pos[b as usize]).norm_squared(), b))
            .collect();
        d.sort_by(|x, y| x.0.total_cmp(&y.0));
        for &(_, b) in d.iter().take(8) {
            fallback.insert((a.min(b), a.max(b)));
        }
    }
    let mut uf: Vec<usize> = (0..ncomp).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    let lists: Vec<Vec<(f64, u32, u32)>> = [boundary, fallback]
        .into_iter()
        .map(|set| {
            let mut cands: Vec<(f64, u32, u32)> = set
                .into_iter()
                .map(|(a, b)| (variation(a as usize, b as usize), a, b))
                .collect();
            cands.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
            cands
        })
        .collect();
    let mut added = 0;
    for cands in lists {
        for (var, a, b) in cands {
            if var >= o.max_link_variation {
                break;
            }
            let (ra, rb) = (
                find(&mut uf, comp[a as usize] as usize),
                find(&mut uf, comp[b as usize] as usize),
            );
            if ra != rb {
                uf[ra] = rb;
                s.connect(a, b);
                added += 1;
            }
        }
    }
    added
}

/// Points used for link candidates.
enum LinkSpace {
    Pixel(Vec<[f64; 2]>),
    Space(Vec<[f64; 3]>),
}

/// Step 7: merge adjacent nodes closer than `d` (shortest edge first, into the midpoint).
fn merge_close(s: &mut Skel, d: f64) -> usize {
    #[derive(PartialEq)]
    struct E(f64, u32, u32);
    impl Eq for E {}
    impl PartialOrd for E {
        fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
            Some(self.cmp(o))
        }
    }
    impl Ord for E {
        fn cmp(&self, o: &Self) -> std::cmp::Ordering {
            o.0.total_cmp(&self.0)
        }
    }
    let mut heap = BinaryHeap::new();
    for e in s.edges() {
        heap.push(E(
            (s.pos[e[0] as usize] - s.pos[e[1] as usize]).norm(),
            e[0],
            e[1],
        ));
    }
    let mut merged = 0;
    while let Some(E(len, a, b)) = heap.pop() {
        if len > d {
            break;
        }
        if !s.alive[a as usize] || !s.alive[b as usize] || !s.adj[a as usize].contains(&b) {
            continue;
        }
        let mid = (s.pos[a as usize] + s.pos[b as usize]) * 0.5;
        let nb: Vec<u32> = s.adj[b as usize]
            .iter()
            .copied()
            .filter(|&x| x != a)
            .collect();
        s.kill(b, a);
        s.pos[a as usize] = mid;
        for x in nb {
            s.connect(a, x);
        }
        for &x in &s.adj[a as usize] {
            heap.push(E((s.pos[a as usize] - s.pos[x as usize]).norm(), a, x));
        }
        merged += 1;
    }
    merged
}

/// The curve skeleton of a tracked (possibly incomplete, multi-component) mesh. See the module doc.
pub fn curve_skeleton(
    mesh: &Mesh,
    traj: &Trajectory,
    camera: Option<&Camera>,
    o: &SkeletonOptions,
) -> Result<CurveSkeleton, NodeError> {
    validate(mesh, traj)?;
    let n = mesh.positions.len();
    let (skel, mut labels) = component_skeletons(mesh, o);
    if skel.pos.is_empty() {
        return Err(NodeError::invalid(
            "no local separator found in any component of `mesh` (closed blob-like surface?)",
        ));
    }
    fill_labels(&mesh.positions, &mut labels);
    let mut s = skel;
    collapse_cycles(&mut s);
    prune_leaves(&mut s, o.prune_length);
    let mut s = s.compact(&mut labels);
    if let Some(w) = &o.placement {
        let normals = if mesh.normals.len() == n {
            mesh.normals.clone()
        } else {
            crate::geom::vertex_normals(mesh)
        };
        let edges = s.edges();
        s.pos = place_nodes(&s.pos, &edges, &mesh.positions, &normals, &labels, w);
    }
    let space = match camera {
        Some(cam) if mesh.pixel.len() == n && cam.width > 0 => LinkSpace::Pixel(
            mesh.pixel
                .iter()
                .map(|&p| [(p % cam.width) as f64, (p / cam.width) as f64])
                .collect(),
        ),
        Some(cam) => {
            let inv = cam
                .cam_to_world
                .try_inverse()
                .unwrap_or_else(crate::types::M4::identity);
            LinkSpace::Pixel(
                mesh.positions
                    .iter()
                    .map(|p| {
                        let q = inv.transform_point(&nalgebra::Point3::from(*p)).coords;
                        let (u, v, _) = cam.project(&q);
                        if u.is_finite() && v.is_finite() {
                            [u, v]
                        } else {
                            [0.0, 0.0]
                        }
                    })
                    .collect(),
            )
        }
        None => LinkSpace::Space(mesh.positions.iter().map(|p| (*p).into()).collect()),
    };
    link_components(&mut s, &labels, traj, &space, o);
    merge_close(&mut s, o.merge_distance);
    let s = s.compact(&mut labels);
    if labels.iter().any(|&l| l as usize >= s.pos.len()) {
        return Err(NodeError::Other(
            "internal error, a vertex lost its skeleton node".into(),
        ));
    }
    Ok(CurveSkeleton {
        edges: s.edges(),
        nodes: s.pos,
        vertex_node: labels,
    })
}

t4d_runtime::params! {
    /// Parameters of [`CurveSkeletonNode`].
    pub struct CurveSkeletonParams {
        quality_noise_level: f64 = 0.09, "local separators: min/max front component size ratio that counts as a split", range(0.001, 1.0);
        min_component_nodes: u32 = 6, "drop mesh components whose skeleton has at most this many nodes", range(0.0, 1000.0);
        prune_length: u32 = 3, "prune leaf branches of at most this many nodes (junction included)", range(0.0, 100.0);
        merge_distance: f64 = 0.05, "merge adjacent skeleton nodes closer than this", range(0.0, 100.0), unit("m");
        max_vertices: u32 = 8000, "simplify (vertex clustering) components with more vertices than this", range(100.0, 10000000.0);
        max_link_variation: f64 = 4.0, "reject component links whose length max/min ratio over time reaches this", range(1.0, 1000.0);
        link_neighbours: u32 = 25, "nearest neighbours (pixel space, or 3D without camera) for link candidates", range(1.0, 200.0);
        placement: bool = true, "place nodes by Eq. 7 (ROSA-style) instead of at set centroids";
        lambda_cpp: f64 = 0.8, "Eq. 7 weight of the closest-point-projection term", range(0.0, 1000.0);
        lambda_eucl: f64 = 0.2, "Eq. 7 weight of the Euclidean (centroid) term", range(0.0, 1000.0);
        lambda_smooth: f64 = 200.0, "Eq. 7 weight of the smoothness (edge length) term", range(0.0, 100000.0);
        reference_set_size: f64 = 1000.0, "Eq. 7 edge term divided by nodes × this instead of by vertices (0 = paper's literal 1/N)", range(0.0, 1000000.0);
        seed: u32 = 1, "seed of the separator seed shuffle and sampling", range(0.0, 4294967295.0);
    }
}

/// Node adapter of [`curve_skeleton`].
pub struct CurveSkeletonNode;

impl Node for CurveSkeletonNode {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "CurveSkeleton",
            1,
            "Skeleton",
            "Curve skeleton by local separators, with cycles collapsed, short branches pruned, components linked and ROSA-style placement (Sec. 4.1).",
        )
        .input("mesh", PortType::Mesh, "source mesh of frame 0 (may be incomplete and have several components)")
        .input("trajectory", PortType::Trajectory, "tracked vertex positions (frame 0 = the mesh)")
        .optional_input("camera", PortType::Camera, "camera of the capture: link candidates in pixel space")
        .output("skeleton", PortType::CurveSkeleton, "nodes, edges and the vertex partition")
        .params::<CurveSkeletonParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: CurveSkeletonParams = ctx.params()?;
        let mesh = inputs.get::<Mesh>("mesh")?;
        let traj = inputs.get::<Trajectory>("trajectory")?;
        let cam = inputs.get_opt::<Camera>("camera")?;
        let o = SkeletonOptions {
            quality_noise_level: p.quality_noise_level,
            min_component_nodes: p.min_component_nodes as usize,
            prune_length: p.prune_length as usize,
            merge_distance: p.merge_distance,
            max_vertices: p.max_vertices as usize,
            max_link_variation: p.max_link_variation,
            link_neighbours: p.link_neighbours as usize,
            placement: p.placement.then_some(PlacementWeights {
                cpp: p.lambda_cpp,
                eucl: p.lambda_eucl,
                smooth: p.lambda_smooth,
                reference_set_size: p.reference_set_size,
                ..Default::default()
            }),
            seed: p.seed as u64,
        };
        ctx.progress(0.0, "local separators");
        let s = curve_skeleton(&mesh, &traj, cam.as_deref(), &o)?;
        Outputs::new().with("skeleton", s)
    }
}

/// Register this module's node types.
pub fn register(r: &mut t4d_runtime::Registry) {
    r.register(CurveSkeletonNode);
}

#[cfg(test)]
mod tests;

//! Local separators of a graph (Bærentzen & Rotenberg 2021, "Skeletonization via local separators", ACM TOG),
//! the skeletonizer behind the paper's Sec. 4.1 (it calls PyGEL's `graph.LS_skeleton_and_map`).
//!
//! For a seed node, a set Σ is grown by repeatedly moving the front node (a neighbour of Σ not in Σ) that is
//! closest to the centre of Σ's enclosing sphere into Σ, until the front splits into ≥ 2 connected components
//! whose smallest/largest size ratio reaches `quality_noise_level`. Σ is then thinned to a minimal separator
//! (nodes touching only one front component are released, farthest from the sphere centre first). Seeds are
//! visited in a shuffled order and skipped with probability 1 − 2^(−times touched by earlier separators);
//! the separators are packed greedily by quality / opportunity cost into a non-overlapping set, every node is
//! assigned to a separator by multi-source Dijkstra, and each set becomes a skeleton node (edges between
//! adjacent sets, 3-cliques merged into a branch node).
//!
//! Speed: per growth step we pop the closest front node from a binary heap (lazily re-keyed as the sphere
//! centre moves) instead of scanning the whole front, and the front's connected components are recounted only
//! every ~|F|/8 steps (the thinning removes the small overshoot). Separators of one batch of seeds are grown in
//! parallel with rayon; the "touched" counts are updated between batches.

use std::cmp::Ordering;
use std::collections::{BTreeSet, BinaryHeap, HashMap};

use rayon::prelude::*;

use crate::types::V3;

/// An undirected graph in compressed adjacency form with node positions (a mesh's vertices and edges).
#[derive(Clone, Debug, Default)]
pub struct PosGraph {
    pub pos: Vec<V3>,
    offsets: Vec<usize>,
    adj: Vec<u32>,
}

impl PosGraph {
    /// Build from positions and undirected edges (duplicates and self loops are removed).
    pub fn new(pos: Vec<V3>, edges: &[[u32; 2]]) -> Self {
        let n = pos.len();
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); n];
        for &[a, b] in edges {
            if a != b && (a as usize) < n && (b as usize) < n {
                lists[a as usize].push(b);
                lists[b as usize].push(a);
            }
        }
        let mut offsets = Vec::with_capacity(n + 1);
        let mut adj = Vec::new();
        offsets.push(0);
        for l in &mut lists {
            l.sort_unstable();
            l.dedup();
            adj.extend_from_slice(l);
            offsets.push(adj.len());
        }
        PosGraph { pos, offsets, adj }
    }

    /// Graph of a triangle mesh's edges.
    pub fn from_triangles(pos: Vec<V3>, triangles: &[[u32; 3]]) -> Self {
        let edges: Vec<[u32; 2]> = triangles
            .iter()
            .flat_map(|t| [[t[0], t[1]], [t[1], t[2]], [t[2], t[0]]])
            .collect();
        Self::new(pos, &edges)
    }

    pub fn len(&self) -> usize {
        self.pos.len()
    }
    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }
    pub fn neighbors(&self, v: u32) -> &[u32] {
        &self.adj[self.offsets[v as usize]..self.offsets[v as usize + 1]]
    }
    pub fn edge_count(&self) -> usize {
        self.adj.len() / 2
    }
}

/// A (minimal) local separator: its nodes and its quality (smallest / largest front component size).
#[derive(Clone, Debug, PartialEq)]
pub struct Separator {
    pub quality: f64,
    pub nodes: Vec<u32>,
}

/// Parameters of the separator search.
#[derive(Clone, Debug)]
pub struct LsParams {
    /// Front split is accepted when min/max component size ≥ this (GEL default 0.09).
    pub quality_noise_level: f64,
    /// Seeds are skipped with probability 1 − 2^(−touched) (GEL's "sampling"); false = grow from every node.
    pub sampling: bool,
    /// Seed of the shuffle and the sampling.
    pub seed: u64,
    /// Give up a separator when Σ grows beyond this many nodes (0 = no limit).
    pub max_growth: usize,
    /// Sampling counts every node of the grown Σ as touched, not only the minimal separator (GEL). This bounds
    /// the number of separators grown over a region by its size over the growth size, making the search
    /// near-linear in the mesh size; false = GEL's sampling.
    pub touch_grown: bool,
}

impl Default for LsParams {
    fn default() -> Self {
        LsParams {
            quality_noise_level: 0.09,
            sampling: true,
            seed: 1,
            max_growth: 0,
            touch_grown: true,
        }
    }
}

const NONE: u8 = 0;
const SIGMA: u8 = 1;
const FRONT: u8 = 2;

/// Per-thread scratch arrays, valid where `stamp == gen`.
struct Scratch {
    gen: u32,
    stamp: Vec<u32>,
    state: Vec<u8>,
    label: Vec<u32>,
    fpos: Vec<u32>,
    stamp2: Vec<u32>,
    gen2: u32,
}

impl Scratch {
    fn new(n: usize) -> Self {
        Scratch {
            gen: 0,
            stamp: vec![0; n],
            state: vec![NONE; n],
            label: vec![u32::MAX; n],
            fpos: vec![0; n],
            stamp2: vec![0; n],
            gen2: 0,
        }
    }
    fn reset(&mut self) {
        self.gen = self.gen.wrapping_add(1);
        if self.gen == 0 {
            self.stamp.iter_mut().for_each(|s| *s = 0);
            self.gen = 1;
        }
    }
    fn next_gen2(&mut self) -> u32 {
        self.gen2 = self.gen2.wrapping_add(1);
        if self.gen2 == 0 {
            self.stamp2.iter_mut().for_each(|s| *s = 0);
            self.gen2 = 1;
        }
        self.gen2
    }
    #[inline]
    fn st(&self, v: u32) -> u8 {
        if self.stamp[v as usize] == self.gen {
            self.state[v as usize]
        } else {
            NONE
        }
    }
    #[inline]
    fn set(&mut self, v: u32, s: u8) {
        self.stamp[v as usize] = self.gen;
        self.state[v as usize] = s;
    }
}

#[derive(PartialEq)]
struct Key(f64, u32);
impl Eq for Key {}
impl PartialOrd for Key {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Key {
    // Min-heap on distance.
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0).then_with(|| o.1.cmp(&self.1))
    }
}

/// Label the connected components of `nodes` (edges among them only); returns component sizes and writes
/// `s.label`. Membership is `stamp2 == gen2` (set by the caller).
fn label_components(g: &PosGraph, nodes: &[u32], s: &mut Scratch, member_gen: u32) -> Vec<usize> {
    let mut sizes = Vec::new();
    let visit_gen = s.next_gen2();
    // Members carry member_gen in stamp2; visiting overwrites with visit_gen, so members not yet visited are
    // exactly those with stamp2 == member_gen.
    let mut stack = Vec::new();
    for &v in nodes {
        if s.stamp2[v as usize] != member_gen {
            continue;
        }
        let c = sizes.len() as u32;
        let mut size = 0;
        s.stamp2[v as usize] = visit_gen;
        stack.push(v);
        while let Some(u) = stack.pop() {
            s.label[u as usize] = c;
            size += 1;
            for &w in g.neighbors(u) {
                if s.stamp2[w as usize] == member_gen {
                    s.stamp2[w as usize] = visit_gen;
                    stack.push(w);
                }
            }
        }
        sizes.push(size);
    }
    sizes
}

fn ratio(sizes: &[usize]) -> f64 {
    if sizes.len() < 2 {
        return 0.0;
    }
    let mn = sizes.iter().copied().min().unwrap_or(0) as f64;
    let mx = sizes.iter().copied().max().unwrap_or(1).max(1) as f64;
    mn / mx
}

/// Grow one local separator from `seed` and thin it to a minimal one. `None` when the growth swallowed the
/// whole component (no split) or exceeded `max_growth`.
fn grow_separator(
    g: &PosGraph,
    seed: u32,
    p: &LsParams,
    s: &mut Scratch,
) -> Option<(Separator, Vec<u32>)> {
    let nb = g.neighbors(seed);
    if nb.is_empty() {
        return None;
    }
    if nb.len() == 1 {
        return Some((
            Separator {
                quality: 0.0,
                nodes: vec![seed],
            },
            vec![seed],
        ));
    }
    s.reset();
    let mut sigma = vec![seed];
    s.set(seed, SIGMA);
    let mut centre = g.pos[seed as usize];
    let mut radius = 0.0f64;
    let mut front: Vec<u32> = Vec::new();
    let mut heap = BinaryHeap::new();
    let add_front =
        |v: u32, s: &mut Scratch, front: &mut Vec<u32>, heap: &mut BinaryHeap<Key>, c: &V3| {
            s.set(v, FRONT);
            s.fpos[v as usize] = front.len() as u32;
            front.push(v);
            heap.push(Key((g.pos[v as usize] - c).norm_squared(), v));
        };
    for &v in nb {
        add_front(v, s, &mut front, &mut heap, &centre);
    }
    let mut since_check = usize::MAX / 2;
    loop {
        // Split test (amortised: every ~|F|/8 growth steps).
        if since_check >= (front.len() / 8).max(1) {
            since_check = 0;
            let mg = s.next_gen2();
            for &v in &front {
                s.stamp2[v as usize] = mg;
            }
            let sizes = label_components(g, &front, s, mg);
            if ratio(&sizes) >= p.quality_noise_level {
                break;
            }
        }
        if p.max_growth > 0 && sigma.len() >= p.max_growth {
            return None;
        }
        // Closest front node to the current centre (lazy re-keying of stale heap entries).
        let n = loop {
            let Key(d, v) = heap.pop()?;
            if s.st(v) != FRONT {
                continue;
            }
            let dn = (g.pos[v as usize] - centre).norm_squared();
            if dn > d * (1.0 + 1e-12) + 1e-300 {
                if let Some(top) = heap.peek() {
                    if top.0 < dn {
                        heap.push(Key(dn, v));
                        continue;
                    }
                }
            }
            break v;
        };
        // Enclosing sphere update.
        let pn = g.pos[n as usize];
        let l = (centre - pn).norm();
        if l > radius {
            radius = 0.5 * (radius + l);
            centre = pn + radius * (centre - pn) / (1e-30 + l);
        }
        // Move n from the front into Σ.
        let i = s.fpos[n as usize] as usize;
        front.swap_remove(i);
        if i < front.len() {
            let moved = front[i];
            s.fpos[moved as usize] = i as u32;
        }
        s.set(n, SIGMA);
        sigma.push(n);
        for &m in g.neighbors(n) {
            if s.st(m) == NONE {
                add_front(m, s, &mut front, &mut heap, &centre);
            }
        }
        if front.is_empty() {
            return None;
        }
        since_check += 1;
    }
    let grown = if p.touch_grown {
        sigma.clone()
    } else {
        Vec::new()
    };
    Some((shrink(g, sigma, &centre, s), grown))
}

/// Thin Σ to a minimal separator: release nodes adjacent to a single front component, farthest from the
/// sphere centre first, until none can be released. `s.label` holds the front components.
fn shrink(g: &PosGraph, mut sigma: Vec<u32>, centre: &V3, s: &mut Scratch) -> Separator {
    sigma.sort_by(|a, b| {
        let da = (g.pos[*a as usize] - centre).norm_squared();
        let db = (g.pos[*b as usize] - centre).norm_squared();
        db.total_cmp(&da)
    });
    loop {
        let mut changed = false;
        for &n in &sigma {
            if s.st(n) != SIGMA {
                continue;
            }
            let mut comp = u32::MAX;
            let mut unique = true;
            for &m in g.neighbors(n) {
                if s.st(m) == FRONT {
                    let c = s.label[m as usize];
                    if comp == u32::MAX {
                        comp = c;
                    } else if comp != c {
                        unique = false;
                        break;
                    }
                }
            }
            if unique && comp != u32::MAX {
                s.set(n, FRONT);
                s.label[n as usize] = comp;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    sigma.retain(|&n| s.st(n) == SIGMA);
    // Quality from the front of the minimal separator.
    let mg = s.next_gen2();
    let mut f = Vec::new();
    for &n in &sigma {
        for &m in g.neighbors(n) {
            if s.st(m) != SIGMA && s.stamp2[m as usize] != mg {
                s.stamp2[m as usize] = mg;
                f.push(m);
            }
        }
    }
    let sizes = label_components(g, &f, s, mg);
    sigma.sort_unstable();
    Separator {
        quality: ratio(&sizes),
        nodes: sigma,
    }
}

/// SplitMix64: a tiny deterministic PRNG (shuffle and sampling).
fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn unit(x: u64) -> f64 {
    (splitmix(x) >> 11) as f64 / (1u64 << 53) as f64
}

/// All local separators found from (sampled) seeds, before packing.
pub fn find_separators(g: &PosGraph, p: &LsParams) -> Vec<Separator> {
    let n = g.len();
    let mut order: Vec<u32> = (0..n as u32).collect();
    // Fisher–Yates with SplitMix.
    let mut state = splitmix(p.seed ^ 0x5EED);
    for i in (1..n).rev() {
        state = splitmix(state);
        let j = (state % (i as u64 + 1)) as usize;
        order.swap(i, j);
    }
    let mut touched = vec![0u32; n];
    let mut out = Vec::new();
    let batch = 256usize;
    for chunk in order.chunks(batch) {
        let seeds: Vec<u32> = chunk
            .iter()
            .copied()
            .filter(|&v| {
                !p.sampling
                    || unit(p.seed.wrapping_mul(0x1000_0001) ^ v as u64)
                        < 0.5f64.powi(touched[v as usize].min(60) as i32)
            })
            .collect();
        let found: Vec<(Separator, Vec<u32>)> = seeds
            .par_iter()
            .map_init(|| Scratch::new(n), |s, &v| grow_separator(g, v, p, s))
            .flatten()
            .collect();
        for (sep, grown) in &found {
            for &m in if p.touch_grown { grown } else { &sep.nodes } {
                touched[m as usize] += 1;
            }
        }
        out.extend(
            found
                .into_iter()
                .map(|f| f.0)
                .filter(|s| !s.nodes.is_empty()),
        );
    }
    out
}

/// Greedy packing by quality normalised by opportunity cost (sum of the qualities of overlapping separators).
pub fn pack_separators(n: usize, mut seps: Vec<Separator>) -> Vec<Separator> {
    let mut incidence: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (i, s) in seps.iter().enumerate() {
        for &v in &s.nodes {
            incidence[v as usize].push(i as u32);
        }
    }
    let mut mark = vec![u32::MAX; seps.len()];
    let mut weight = Vec::with_capacity(seps.len());
    for (i, s) in seps.iter().enumerate() {
        let mut cost = 0.0;
        for &v in &s.nodes {
            for &j in &incidence[v as usize] {
                if j as usize != i && mark[j as usize] != i as u32 {
                    mark[j as usize] = i as u32;
                    cost += seps[j as usize].quality;
                }
            }
        }
        let w = if cost > 0.0 {
            s.quality / cost
        } else if s.quality > 0.0 {
            f64::INFINITY
        } else {
            0.0
        };
        weight.push((w, i));
    }
    weight.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut used = vec![false; n];
    let mut keep = vec![false; seps.len()];
    for &(_, i) in &weight {
        if seps[i].nodes.iter().all(|&v| !used[v as usize]) {
            for &v in &seps[i].nodes {
                used[v as usize] = true;
            }
            keep[i] = true;
        }
    }
    let mut k = keep.into_iter();
    seps.retain(|_| k.next().unwrap_or(false));
    seps
}

/// A skeleton graph from packed separators: node positions, weights (set sizes), undirected edges, and for
/// every graph node its skeleton node (`u32::MAX` if unreachable from any separator).
#[derive(Clone, Debug, Default)]
pub struct SetSkeleton {
    pub nodes: Vec<V3>,
    pub weight: Vec<f64>,
    pub edges: Vec<[u32; 2]>,
    pub node_of: Vec<u32>,
}

/// Multi-source Dijkstra from the separators (edge lengths), then one node per set, edges between adjacent
/// sets, and every 3-clique (merged with cliques sharing an edge) replaced by a branch node joined to its
/// members.
pub fn skeleton_from_separators(g: &PosGraph, seps: &[Separator]) -> SetSkeleton {
    let node_of = nearest_separator(g, seps);
    let k = seps.len();
    let (mut nodes, mut weight) = set_nodes(g, &node_of, k);
    let mut adj = set_adjacency(g, &node_of, k);
    for members in clique_groups(&adj, k) {
        add_branch_node(members, &mut nodes, &mut weight, &mut adj);
    }
    let mut edges = Vec::new();
    for (a, l) in adj.iter().enumerate() {
        for &b in l {
            if (a as u32) < b {
                edges.push([a as u32, b]);
            }
        }
    }
    SetSkeleton {
        nodes,
        weight,
        edges,
        node_of,
    }
}

/// The multi-source Dijkstra of [`skeleton_from_separators`]: per graph node, the separator nearest along the
/// graph's edges (`u32::MAX` if none reaches it).
fn nearest_separator(g: &PosGraph, seps: &[Separator]) -> Vec<u32> {
    let n = g.len();
    let mut node_of = vec![u32::MAX; n];
    let mut dist = vec![f64::INFINITY; n];
    let mut heap = BinaryHeap::new();
    for (i, s) in seps.iter().enumerate() {
        for &v in &s.nodes {
            node_of[v as usize] = i as u32;
            dist[v as usize] = 0.0;
            heap.push(Key(0.0, v));
        }
    }
    while let Some(Key(d, v)) = heap.pop() {
        if d > dist[v as usize] {
            continue;
        }
        for &w in g.neighbors(v) {
            let nd = d + (g.pos[v as usize] - g.pos[w as usize]).norm();
            if nd < dist[w as usize] {
                dist[w as usize] = nd;
                node_of[w as usize] = node_of[v as usize];
                heap.push(Key(nd, w));
            }
        }
    }
    node_of
}

/// One skeleton node per set: its position (the mean of its graph nodes) and weight (their count).
fn set_nodes(g: &PosGraph, node_of: &[u32], k: usize) -> (Vec<V3>, Vec<f64>) {
    let mut sum = vec![V3::zeros(); k];
    let mut cnt = vec![0.0f64; k];
    #[allow(clippy::needless_range_loop)] // v indexes node_of and g.pos together
    for v in 0..g.len() {
        let c = node_of[v];
        if c != u32::MAX {
            sum[c as usize] += g.pos[v];
            cnt[c as usize] += 1.0;
        }
    }
    let nodes: Vec<V3> = (0..k).map(|i| sum[i] / cnt[i].max(1.0)).collect();
    (nodes, cnt)
}

/// The sets adjacent to each set (joined by a graph edge).
fn set_adjacency(g: &PosGraph, node_of: &[u32], k: usize) -> Vec<BTreeSet<u32>> {
    let mut adj: Vec<BTreeSet<u32>> = vec![Default::default(); k];
    for v in 0..g.len() as u32 {
        let a = node_of[v as usize];
        if a == u32::MAX {
            continue;
        }
        for &w in g.neighbors(v) {
            let b = node_of[w as usize];
            if b != u32::MAX && b != a {
                adj[a as usize].insert(b);
                adj[b as usize].insert(a);
            }
        }
    }
    adj
}

/// The 3-cliques of the set graph, grouped when they share an edge: per group the members of its cliques (with
/// repeats), the groups sorted.
fn clique_groups(adj: &[BTreeSet<u32>], k: usize) -> Vec<Vec<u32>> {
    let mut cliques: Vec<[u32; 3]> = Vec::new();
    for s0 in 0..k as u32 {
        for &s1 in adj[s0 as usize].range(s0 + 1..) {
            for &s2 in adj[s1 as usize].range(s1 + 1..) {
                if adj[s0 as usize].contains(&s2) {
                    cliques.push([s0, s1, s2]);
                }
            }
        }
    }
    if cliques.is_empty() {
        return Vec::new();
    }
    let mut parent: Vec<usize> = (0..cliques.len()).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    let mut by_edge: HashMap<(u32, u32), usize> = HashMap::new();
    for (ci, c) in cliques.iter().enumerate() {
        for (a, b) in [(c[0], c[1]), (c[0], c[2]), (c[1], c[2])] {
            if let Some(&o) = by_edge.get(&(a, b)) {
                let (ra, rb) = (find(&mut parent, ci), find(&mut parent, o));
                if ra != rb {
                    parent[ra] = rb;
                }
            } else {
                by_edge.insert((a, b), ci);
            }
        }
    }
    let mut groups: HashMap<usize, Vec<u32>> = HashMap::new();
    for (ci, c) in cliques.iter().enumerate() {
        let r = find(&mut parent, ci);
        groups.entry(r).or_default().extend_from_slice(c);
    }
    let mut groups: Vec<Vec<u32>> = groups.into_values().collect();
    groups.sort();
    groups
}

/// Replace a clique group by a branch node at its members' weighted mean, joined to each member; the edges
/// among the members are removed.
fn add_branch_node(
    mut members: Vec<u32>,
    nodes: &mut Vec<V3>,
    weight: &mut Vec<f64>,
    adj: &mut Vec<BTreeSet<u32>>,
) {
    members.sort_unstable();
    members.dedup();
    let wsum: f64 = members.iter().map(|&m| weight[m as usize]).sum();
    let pos = if wsum > 0.0 {
        members
            .iter()
            .map(|&m| nodes[m as usize] * weight[m as usize])
            .sum::<V3>()
            / wsum
    } else {
        members.iter().map(|&m| nodes[m as usize]).sum::<V3>() / members.len() as f64
    };
    let b = nodes.len() as u32;
    nodes.push(pos);
    weight.push(wsum / members.len() as f64);
    adj.push(Default::default());
    for &a in &members {
        for &c in &members {
            adj[a as usize].remove(&c);
        }
    }
    for &a in &members {
        adj[a as usize].insert(b);
        adj[b as usize].insert(a);
    }
}

/// The whole local-separator skeletonization of one graph (PyGEL `LS_skeleton_and_map`).
pub fn ls_skeleton(g: &PosGraph, p: &LsParams) -> SetSkeleton {
    let seps = find_separators(g, p);
    let packed = pack_separators(g.len(), seps);
    skeleton_from_separators(g, &packed)
}

//! Embedded deformation graph (Sumner, Schmid & Pauly, "Embedded Deformation for Shape Manipulation", 2007) over
//! the incomplete source mesh, as used by Transfer4D (Maheshwari & Narain) Sec. 3.1 for non-rigid tracking.
//!
//! - **Nodes**: greedy sampling as in the paper's code / NeuralTracking (`sample_nodes`): vertices are visited in a
//!   shuffled order (fixed seed, so the graph is reproducible and cacheable) and a vertex becomes a node when no
//!   existing node lies within the node coverage σ. A uniform hash grid of cell σ makes this O(|V|).
//! - **Edges**: each node's `neighbors` (8) nearest nodes *along the mesh* (Dijkstra over mesh edges, as
//!   NeuralTracking's `compute_edges_geodesic`), weight exp(−d²/2σ²). A node with fewer than 2 geodesic neighbours
//!   (a small connected component) is linked to its Euclidean nearest nodes instead, so the graph spans meshes with
//!   several components and every node is constrained by the ARAP term.
//! - **Islands** ([`link_islands`]): a part the capture shows apart from the body (a far leg seen between the
//!   near ones, a hand in front of the chest) is a component of its own, held by nothing but its data. While it
//!   is hidden nothing moves it, so it stays where it was in frame 0 while the body walks on. Each node of every
//!   component but the largest is linked (both ways) to its `island_links` Euclidean nearest nodes outside it,
//!   until the graph is connected. The links are kept apart from the edges (`DeformGraph::links`): NICP holds
//!   them only while a node of theirs is unseen, so a hidden part keeps following its surroundings rigidly and a
//!   seen one is not dragged along by a neighbour it is not attached to (the near leg).
//! - **Vertex weights** (Eq. 3): each vertex is bound to its ≤ `max_weights` (4) geodesically nearest nodes with
//!   w = exp(−d²/2σ²), normalised to sum 1 (Euclidean nearest nodes for vertices that no node reaches along the mesh).

use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};
use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::skeleton::{graph_components, kd_tree, nearest_n};
use crate::types::{DeformGraph, Mesh, V3};

/// Build the embedded deformation graph of `mesh` (see the module docs).
///
/// `node_coverage` is σ in scene units; `neighbors` the number of graph neighbours per node; `max_weights` the
/// number of nodes each vertex is bound to.
pub fn build_deform_graph(
    mesh: &Mesh,
    node_coverage: f64,
    neighbors: usize,
    max_weights: usize,
) -> Result<DeformGraph, NodeError> {
    check_graph_input(mesh, node_coverage, neighbors, max_weights)?;
    let sigma = node_coverage;
    let adj = mesh_adjacency(mesh);

    // 1. Greedy node sampling (no two nodes within σ).
    let node_vertex = sample_nodes(&mesh.positions, sigma);
    let nodes: Vec<V3> = node_vertex
        .iter()
        .map(|&v| mesh.positions[v as usize])
        .collect();

    // 2. Per-node Dijkstra over the mesh: geodesic neighbour nodes and node-to-vertex distances.
    let per_node = geodesic_reach(&adj, &node_vertex, mesh.positions.len(), neighbors, sigma);

    // Euclidean kd-tree over the nodes for the fallbacks.
    let tree = NodeTree::new(&nodes)?;

    // 3. Edges.
    let edges = node_edges(&nodes, &per_node, &tree, neighbors, sigma);

    // 4. Vertex weights (Eq. 3).
    let vertex_weights = vertex_weights(mesh, &per_node, &tree, max_weights, sigma);

    Ok(DeformGraph {
        nodes,
        node_vertex,
        edges,
        links: Vec::new(),
        vertex_weights,
        sigma,
    })
}

/// Check the mesh (vertices, finite, triangles in range) and the params of [`build_deform_graph`].
fn check_graph_input(
    mesh: &Mesh,
    node_coverage: f64,
    neighbors: usize,
    max_weights: usize,
) -> Result<(), NodeError> {
    let n = mesh.positions.len();
    if n == 0 {
        return Err(NodeError::invalid("the mesh has no vertices"));
    }
    if !(node_coverage.is_finite() && node_coverage > 0.0) {
        return Err(NodeError::invalid(format!(
            "param `node_coverage` must be a positive number, got {node_coverage}"
        )));
    }
    if neighbors == 0 || max_weights == 0 {
        return Err(NodeError::invalid(
            "params `neighbors` and `max_weights` must be at least 1",
        ));
    }
    if let Some(i) = mesh
        .positions
        .iter()
        .position(|p| !p.iter().all(|c| c.is_finite()))
    {
        return Err(NodeError::invalid(format!(
            "mesh vertex {i} is not finite ({:?})",
            mesh.positions[i]
        )));
    }
    if let Some(t) = mesh
        .triangles
        .iter()
        .position(|t| t.iter().any(|&i| i as usize >= n))
    {
        return Err(NodeError::invalid(format!(
            "triangle {t} refers to a vertex beyond the {n} vertices"
        )));
    }
    Ok(())
}

/// Step 2: per node, a Dijkstra over the mesh from its vertex: its geodesic neighbour nodes (at least
/// `neighbors`, then up to 2σ) and the vertices it reaches, with their distances.
fn geodesic_reach(
    adj: &Adjacency,
    node_vertex: &[u32],
    n: usize,
    neighbors: usize,
    sigma: f64,
) -> Vec<(Reached, Reached)> {
    let mut vertex_node = vec![u32::MAX; n];
    for (k, &v) in node_vertex.iter().enumerate() {
        vertex_node[v as usize] = k as u32;
    }
    let reach = 2.0 * sigma;
    node_vertex
        .par_iter()
        .enumerate()
        .map_init(
            || DijkstraScratch::new(n),
            |scratch, (k, &src)| {
                scratch.run(
                    adj,
                    src,
                    |v, d, found| {
                        let other = vertex_node[v as usize];
                        let is_neighbor = other != u32::MAX && other as usize != k;
                        let stop = found >= neighbors && d > reach;
                        (is_neighbor.then_some(other), stop)
                    },
                    neighbors,
                )
            },
        )
        .collect()
}

/// Euclidean kd-tree over the graph nodes, for the fallbacks of steps 3 and 4.
struct NodeTree {
    tree: ImmutableKdTree<f64, 3>,
    n_nodes: usize,
}

impl NodeTree {
    fn new(nodes: &[V3]) -> Result<Self, NodeError> {
        let node_pts: Vec<[f64; 3]> = nodes.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&node_pts)
            .map_err(|e| NodeError::Other(format!("kd-tree over nodes: {e:?}")))?;
        Ok(NodeTree {
            tree,
            n_nodes: nodes.len(),
        })
    }

    /// The `k` nearest nodes of `p` with their distances.
    fn knn(&self, p: &V3, k: usize) -> Vec<(u32, f64)> {
        let Some(k) = NonZeroUsize::new(k.min(self.n_nodes)) else {
            return vec![];
        };
        self.tree
            .query(&[p.x, p.y, p.z])
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .execute()
            .into_iter()
            .map(|r| (r.item, r.distance.max(0.0).sqrt()))
            .collect()
    }
}

/// The edge weight exp(−d²/2σ²).
fn gauss(d: f64, sigma: f64) -> f64 {
    (-(d * d) / (2.0 * sigma * sigma)).exp()
}

/// Step 3: each node's edges to its geodesic neighbours; a node with fewer than 2 of them is linked to its
/// Euclidean nearest nodes instead.
fn node_edges(
    nodes: &[V3],
    per_node: &[(Reached, Reached)],
    tree: &NodeTree,
    neighbors: usize,
    sigma: f64,
) -> Vec<Vec<(u32, f64)>> {
    let n_nodes = nodes.len();
    let want = neighbors.min(n_nodes.saturating_sub(1));
    (0..n_nodes)
        .into_par_iter()
        .map(|k| {
            let geo = &per_node[k].0;
            let mut e: Vec<(u32, f64)> = geo.iter().map(|&(m, d)| (m, gauss(d, sigma))).collect();
            if geo.len() < 2 && want > geo.len() {
                // Small component: link to the Euclidean nearest nodes (weight floored so that the ARAP term
                // still ties the component to the rest of the graph).
                for (m, d) in tree.knn(&nodes[k], want + 1) {
                    if e.len() >= want {
                        break;
                    }
                    if m as usize != k && !e.iter().any(|&(o, _)| o == m) {
                        e.push((m, gauss(d, sigma).max(1e-2)));
                    }
                }
            }
            e
        })
        .collect()
}

/// Step 4 (Eq. 3): invert the node → vertex distances; each vertex is bound to its ≤ `max_weights` nearest
/// nodes (Euclidean when no node reaches it along the mesh).
fn vertex_weights(
    mesh: &Mesh,
    per_node: &[(Reached, Reached)],
    tree: &NodeTree,
    max_weights: usize,
    sigma: f64,
) -> Vec<Vec<(u32, f64)>> {
    let mut per_vertex: Vec<Vec<(u32, f64)>> = vec![Vec::new(); mesh.positions.len()];
    for (k, (_, reached)) in per_node.iter().enumerate() {
        for &(v, d) in reached {
            per_vertex[v as usize].push((k as u32, d));
        }
    }
    per_vertex
        .into_par_iter()
        .enumerate()
        .map(|(v, mut cands)| {
            if cands.is_empty() {
                cands = tree.knn(&mesh.positions[v], max_weights);
            }
            cands.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
            cands.truncate(max_weights);
            normalised_weights(&cands, sigma)
        })
        .collect()
}

/// Link the components of the node graph (see the module docs): every node of each component other than the
/// largest gains links (`g.links`), both ways, to its `links` Euclidean nearest nodes outside its component
/// (weight exp(−d²/2σ²), floored at 10⁻² like the small-component fallback), repeated until edges and links
/// connect the graph. `links` = 0 leaves the graph as it is.
pub fn link_islands(g: &mut DeformGraph, links: usize) -> Result<(), NodeError> {
    let n = g.nodes.len();
    if links == 0 || n < 2 {
        return Ok(());
    }
    let sigma = g.sigma;
    let gauss = |d2: f64| (-d2 / (2.0 * sigma * sigma)).exp().max(1e-2);
    if g.links.len() != n {
        g.links = vec![Vec::new(); n];
    }
    loop {
        let mut adj = vec![Vec::new(); n];
        for (k, e) in g.edges.iter().chain(&g.links).enumerate() {
            let k = k % n;
            for &(m, _) in e {
                adj[k].push(m);
                adj[m as usize].push(k as u32);
            }
        }
        let (comp, count) = graph_components(&adj);
        if count <= 1 {
            return Ok(());
        }
        let mut members = vec![Vec::new(); count];
        for (k, &c) in comp.iter().enumerate() {
            members[c as usize].push(k as u32);
        }
        // The largest component (the lowest index among equals) stays as it is.
        let main = (0..count)
            .max_by_key(|&c| (members[c].len(), std::cmp::Reverse(c)))
            .unwrap_or(0);
        let mut added: Vec<(u32, u32, f64)> = Vec::new();
        for (c, mine) in members.iter().enumerate() {
            if c == main {
                continue;
            }
            let others: Vec<u32> = (0..n as u32)
                .filter(|&k| comp[k as usize] as usize != c)
                .collect();
            let pts: Vec<V3> = others.iter().map(|&k| g.nodes[k as usize]).collect();
            let tree = kd_tree(&pts)?;
            for &a in mine {
                for (o, d2) in nearest_n(&tree, &g.nodes[a as usize], links.min(others.len())) {
                    added.push((a, others[o as usize], gauss(d2)));
                }
            }
        }
        for (a, b, w) in added {
            for (x, y) in [(a, b), (b, a)] {
                let e = &mut g.links[x as usize];
                if !e.iter().any(|&(o, _)| o == y) {
                    e.push((y, w));
                }
            }
        }
    }
}

/// exp(−d²/2σ²) weights of candidates sorted by increasing distance, normalised to sum 1 (computed relative to
/// the nearest one, so that far-away candidates never underflow to an all-zero row).
fn normalised_weights(cands: &[(u32, f64)], sigma: f64) -> Vec<(u32, f64)> {
    let Some(&(_, d0)) = cands.first() else {
        return vec![];
    };
    let s2 = 2.0 * sigma * sigma;
    let raw: Vec<f64> = cands
        .iter()
        .map(|&(_, d)| (-(d * d - d0 * d0) / s2).exp())
        .collect();
    let sum: f64 = raw.iter().sum();
    cands
        .iter()
        .zip(raw)
        .map(|(&(k, _), w)| (k, w / sum))
        .filter(|&(_, w)| w > 0.0)
        .collect()
}

/// Mesh edges as a CSR adjacency with Euclidean lengths.
pub(crate) struct Adjacency {
    pub offsets: Vec<usize>,
    pub targets: Vec<(u32, f64)>,
}

pub(crate) fn mesh_adjacency(mesh: &Mesh) -> Adjacency {
    let n = mesh.positions.len();
    let mut pairs: Vec<(u32, u32)> = Vec::with_capacity(mesh.triangles.len() * 6);
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            if a != b {
                pairs.push((a, b));
                pairs.push((b, a));
            }
        }
    }
    pairs.par_sort_unstable();
    pairs.dedup();
    let mut offsets = vec![0usize; n + 1];
    for &(a, _) in &pairs {
        offsets[a as usize + 1] += 1;
    }
    for i in 0..n {
        offsets[i + 1] += offsets[i];
    }
    let targets = pairs
        .iter()
        .map(|&(a, b)| {
            (
                b,
                (mesh.positions[a as usize] - mesh.positions[b as usize]).norm(),
            )
        })
        .collect();
    Adjacency { offsets, targets }
}

/// Greedy sampling: vertices in a fixed pseudo-random order; a vertex becomes a node when no node is within σ.
pub fn sample_nodes(positions: &[V3], sigma: f64) -> Vec<u32> {
    let mut order: Vec<u32> = (0..positions.len() as u32).collect();
    shuffle(&mut order, 0x7472_616e_7366_3464);
    let cell = |p: &V3| {
        (
            (p.x / sigma).floor() as i64,
            (p.y / sigma).floor() as i64,
            (p.z / sigma).floor() as i64,
        )
    };
    let s2 = sigma * sigma;
    let mut grid: HashMap<(i64, i64, i64), Vec<u32>> = HashMap::new();
    let mut out = Vec::new();
    for v in order {
        let p = positions[v as usize];
        let (cx, cy, cz) = cell(&p);
        let mut covered = false;
        'search: for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(list) = grid.get(&(cx + dx, cy + dy, cz + dz)) {
                        if list
                            .iter()
                            .any(|&o| (positions[o as usize] - p).norm_squared() <= s2)
                        {
                            covered = true;
                            break 'search;
                        }
                    }
                }
            }
        }
        if !covered {
            grid.entry((cx, cy, cz)).or_default().push(v);
            out.push(v);
        }
    }
    out
}

/// Fisher–Yates shuffle driven by SplitMix64 (deterministic for a seed).
pub(crate) fn shuffle(v: &mut [u32], seed: u64) {
    let mut s = seed;
    let mut next = || {
        s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    for i in (1..v.len()).rev() {
        let j = (next() % (i as u64 + 1)) as usize;
        v.swap(i, j);
    }
}

#[derive(PartialEq)]
struct HeapItem(f64, u32);
impl Eq for HeapItem {}
impl PartialOrd for HeapItem {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for HeapItem {
    fn cmp(&self, other: &Self) -> Ordering {
        // Min-heap on distance.
        other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
    }
}

/// Reusable dense Dijkstra state (reset through the touched list, so a bounded search costs only its region).
struct DijkstraScratch {
    dist: Vec<f64>,
    done: Vec<bool>,
    touched: Vec<u32>,
    heap: BinaryHeap<HeapItem>,
}

/// Vertices or nodes reached by [`DijkstraScratch::run`], with their geodesic distances.
type Reached = Vec<(u32, f64)>;

impl DijkstraScratch {
    fn new(n: usize) -> Self {
        DijkstraScratch {
            dist: vec![f64::INFINITY; n],
            done: vec![false; n],
            touched: Vec::new(),
            heap: BinaryHeap::new(),
        }
    }

    /// Dijkstra from `src`. `visit(v, d, found)` is called once per settled vertex and returns (a neighbour node
    /// found at v, stop now). Returns (up to `max_found` neighbour nodes with distances, all settled vertices with
    /// distances).
    fn run(
        &mut self,
        adj: &Adjacency,
        src: u32,
        mut visit: impl FnMut(u32, f64, usize) -> (Option<u32>, bool),
        max_found: usize,
    ) -> (Reached, Reached) {
        let mut found = Vec::new();
        let mut settled = Vec::new();
        self.dist[src as usize] = 0.0;
        self.touched.push(src);
        self.heap.push(HeapItem(0.0, src));
        while let Some(HeapItem(d, v)) = self.heap.pop() {
            if self.done[v as usize] {
                continue;
            }
            let (node, stop) = visit(v, d, found.len());
            if stop {
                break;
            }
            self.done[v as usize] = true;
            settled.push((v, d));
            if let Some(m) = node {
                if found.len() < max_found {
                    found.push((m, d));
                }
            }
            for &(u, len) in &adj.targets[adj.offsets[v as usize]..adj.offsets[v as usize + 1]] {
                let nd = d + len;
                if nd < self.dist[u as usize] {
                    if self.dist[u as usize].is_infinite() {
                        self.touched.push(u);
                    }
                    self.dist[u as usize] = nd;
                    self.heap.push(HeapItem(nd, u));
                }
            }
        }
        for &v in &self.touched {
            self.dist[v as usize] = f64::INFINITY;
            self.done[v as usize] = false;
        }
        self.touched.clear();
        self.heap.clear();
        (found, settled)
    }
}

t4d_runtime::params! {
    /// Parameters of [`DeformGraphBuild`].
    pub struct DeformGraphBuildParams {
        node_coverage: f64 = 0.05, "node coverage σ: minimum node spacing and weight falloff", range(1e-6, 1e6), unit("scene units");
        neighbors: usize = 8, "graph neighbours per node (geodesic, Euclidean fallback for small components)", range(1.0, 64.0);
        max_weights: usize = 4, "nodes that influence each vertex (Eq. 3)", range(1.0, 16.0);
        island_links: usize = 0, "each node of a graph component apart from the largest (a part the capture shows detached, such as a far leg) is linked both ways to this many Euclidean nearest nodes outside it, so that while hidden it follows its surroundings instead of staying put (0 = off)", range(0.0, 64.0);
    }
}

/// Builds the embedded deformation graph of a mesh.
pub struct DeformGraphBuild;

impl Node for DeformGraphBuild {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "DeformGraphBuild",
            2,
            "Registration",
            "Embedded deformation graph (Sumner 2007): greedy σ-spaced nodes, 8 geodesic neighbours, \
             4 node weights per vertex (Eq. 3).",
        )
        .input("mesh", PortType::Mesh, "source mesh (may have several components)")
        .output("graph", PortType::DeformGraph, "the deformation graph")
        .params::<DeformGraphBuildParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: DeformGraphBuildParams = ctx.params()?;
        let mesh = inputs.get::<Mesh>("mesh")?;
        let mut g = build_deform_graph(&mesh, p.node_coverage, p.neighbors, p.max_weights)?;
        link_islands(&mut g, p.island_links)?;
        Outputs::new().with("graph", g)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(DeformGraphBuild);
}

#[cfg(test)]
pub(crate) mod tests;

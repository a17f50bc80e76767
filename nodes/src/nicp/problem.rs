//! What is fixed over a sequence ([`Problem`], [`Problem::new`]): the sampled source vertices, the ARAP edges, the
//! block-sparse pattern of the normal equations and its symbolic Cholesky; and Eq. 2 for the samples.

use std::num::NonZeroUsize;

use faer::sparse::linalg::cholesky::{factorize_symbolic_cholesky, SymbolicCholesky};
use faer::sparse::SymbolicSparseColMat;
use faer::Side;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use t4d_runtime::prelude::*;

use super::{finite, quantile, NodeTransforms};
use crate::types::{DeformGraph, Mesh, V3};

/// A sampled source vertex.
pub(super) struct Sample {
    /// Mesh vertex id.
    pub(super) vertex: u32,
    pub(super) rest: V3,
    pub(super) normal: V3,
    /// Range into `Problem::influences`.
    pub(super) lo: usize,
    pub(super) hi: usize,
}

/// An ARAP edge j → k with its weight (already divided by Σα and multiplied by w_arap).
pub(super) struct Edge {
    pub(super) j: u32,
    pub(super) k: u32,
    pub(super) c: f64,
    /// For an island link (`DeformGraph::links`): the component (of the edges alone) of its smaller side, whose
    /// data support sets the link's weight. None for an edge.
    pub(super) island: Option<u32>,
    pub(super) d: V3,
    pub(super) jj: u32,
    pub(super) kk: u32,
    pub(super) jk: u32,
}

/// Everything fixed over a sequence: samples, block-sparse pattern, symbolic Cholesky.
pub struct Problem<'a> {
    pub(super) graph: &'a DeformGraph,
    pub(super) rest: &'a [V3],
    pub(super) samples: Vec<Sample>,
    /// (node, weight, node − rest offsets are recomputed) per sample influence.
    pub(super) influences: Vec<(u32, f64)>,
    /// Block ids per sample, for the pairs (a, b), a ≤ b, of its influence list (row-major upper triangle).
    pub(super) sample_blocks: Vec<Vec<u32>>,
    pub(super) edges: Vec<Edge>,
    /// Per node, its component of the graph's edges alone (the links join these), and their count.
    pub(super) component: Vec<u32>,
    pub(super) n_components: usize,
    /// Blocks (row node, column node), row ≤ column, ordered by column then row (the diagonal block last).
    pub(super) blocks: Vec<(u32, u32)>,
    pub(super) col_block_start: Vec<usize>,
    pub(super) symbolic: SymbolicSparseColMat<usize>,
    pub(super) llt_symbolic: SymbolicCholesky<usize>,
    /// Source normal sign relative to the clouds' (None: unknown, compare |cos|).
    pub(super) normal_sign: Option<f64>,
    /// Median distance from a sample to its nearest other sample (rest pose).
    pub(super) spacing: f64,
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

impl<'a> Problem<'a> {
    /// Precompute the samples and the sparsity pattern (`graph` must have been validated against `mesh`).
    pub fn new(
        mesh: &'a Mesh,
        graph: &'a DeformGraph,
        n_samples: usize,
    ) -> Result<Self, NodeError> {
        let nn = graph.nodes.len();
        let ids = sample_ids(mesh.positions.len(), n_samples);
        let pattern = BlockPattern::new(graph, &ids);
        let (samples, influences, sample_blocks) = gather_samples(mesh, graph, &ids, &pattern);
        let (component, n_components) = edge_components(graph);
        let edges = arap_edges(graph, &component, n_components, &pattern);
        let symbolic = scalar_pattern(nn, &pattern);
        let llt_symbolic = factorize_symbolic_cholesky(
            symbolic.as_ref(),
            Side::Upper,
            Default::default(),
            Default::default(),
        )
        .map_err(|e| NodeError::Other(format!("symbolic Cholesky: {e:?}")))?;
        let spacing = median_spacing(&samples);
        Ok(Problem {
            graph,
            rest: &mesh.positions,
            samples,
            influences,
            sample_blocks,
            edges,
            component,
            n_components,
            blocks: pattern.pairs,
            col_block_start: pattern.col_block_start,
            symbolic,
            llt_symbolic,
            normal_sign: None,
            spacing,
        })
    }

    pub(super) fn n_nodes(&self) -> usize {
        self.graph.nodes.len()
    }

    /// Eq. 2 for a point with its influences.
    pub(super) fn deform(&self, rest: &V3, infl: &[(u32, f64)], x: &NodeTransforms) -> V3 {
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

    pub(super) fn deformed_samples(&self, x: &NodeTransforms) -> Vec<(V3, V3)> {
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
}

/// The sampled vertex ids: all of them, or `n_samples` of them by a fixed shuffle, in order.
fn sample_ids(n: usize, n_samples: usize) -> Vec<u32> {
    let mut ids: Vec<u32> = (0..n as u32).collect();
    if n > n_samples.max(1) {
        crate::deform_graph::shuffle(&mut ids, 0x6e69_6370);
        ids.truncate(n_samples.max(1));
        ids.sort_unstable();
    }
    ids
}

/// The block pattern of the normal equations: node pairs sharing a sample, plus graph edges; blocks (row,
/// column), row ≤ column, ordered by column then row, and where each column's blocks start.
struct BlockPattern {
    pairs: Vec<(u32, u32)>,
    col_block_start: Vec<usize>,
}

impl BlockPattern {
    fn new(graph: &DeformGraph, ids: &[u32]) -> Self {
        let nn = graph.nodes.len();
        let mut pairs: Vec<(u32, u32)> = (0..nn as u32).map(|k| (k, k)).collect();
        for &v in ids {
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
        BlockPattern {
            pairs,
            col_block_start,
        }
    }

    /// The id of block (r, c) (either order).
    fn block_id(&self, r: u32, c: u32) -> u32 {
        let col_block_start = &self.col_block_start;
        let (r, c) = (r.min(c), r.max(c));
        let s = &self.pairs[col_block_start[c as usize]..col_block_start[c as usize + 1]];
        let p = s.partition_point(|&(x, _)| x < r);
        (col_block_start[c as usize] + p) as u32
    }
}

/// The samples, their influences and, per sample, the block ids of its influence pairs.
type Gathered = (Vec<Sample>, Vec<(u32, f64)>, Vec<Vec<u32>>);

/// The samples with their influences and, per sample, the block ids of its influence pairs.
fn gather_samples(
    mesh: &Mesh,
    graph: &DeformGraph,
    ids: &[u32],
    pattern: &BlockPattern,
) -> Gathered {
    let n = mesh.positions.len();
    let rest_normals = if mesh.normals.len() == n && mesh.normals.iter().all(finite) {
        mesh.normals.clone()
    } else {
        crate::geom::vertex_normals(mesh)
    };
    let mut samples = Vec::with_capacity(ids.len());
    let mut influences = Vec::new();
    let mut sample_blocks = Vec::with_capacity(ids.len());
    for &v in ids {
        let w = &graph.vertex_weights[v as usize];
        let lo = influences.len();
        influences.extend(w.iter().copied());
        let mut b = Vec::with_capacity(w.len() * (w.len() + 1) / 2);
        for x in 0..w.len() {
            for y in x..w.len() {
                b.push(pattern.block_id(w[x].0, w[y].0));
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
    (samples, influences, sample_blocks)
}

/// Components of the edges alone (the islands that the links join), and their count.
fn edge_components(graph: &DeformGraph) -> (Vec<u32>, usize) {
    let nn = graph.nodes.len();
    let mut adj = vec![Vec::new(); nn];
    for (j, e) in graph.edges.iter().enumerate() {
        for &(k, _) in e {
            adj[j].push(k);
            adj[k as usize].push(j as u32);
        }
    }
    crate::skeleton::graph_components(&adj)
}

/// The ARAP edges and island links, each weight divided by Σα over the edges only (the links leave the ARAP
/// term of a connected graph as it is); a link's island is the smaller of the components it joins.
fn arap_edges(
    graph: &DeformGraph,
    component: &[u32],
    n_components: usize,
    pattern: &BlockPattern,
) -> Vec<Edge> {
    let nn = graph.nodes.len();
    let mut component_size = vec![0usize; n_components];
    for &c in component {
        component_size[c as usize] += 1;
    }
    let smaller = |j: u32, k: u32| {
        let (a, b) = (component[j as usize], component[k as usize]);
        if (component_size[a as usize], a) <= (component_size[b as usize], b) {
            a
        } else {
            b
        }
    };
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
                    island: link.then(|| smaller(j, k)),
                    d: graph.nodes[k as usize] - graph.nodes[j as usize],
                    jj: pattern.block_id(j, j),
                    kk: pattern.block_id(k, k),
                    jk: pattern.block_id(j, k),
                });
            }
        }
    }
    edges
}

/// Scalar CSC pattern of the upper triangle (6 unknowns per node).
fn scalar_pattern(nn: usize, pattern: &BlockPattern) -> SymbolicSparseColMat<usize> {
    let (pairs, col_block_start) = (&pattern.pairs, &pattern.col_block_start);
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
    SymbolicSparseColMat::new_checked(dim, dim, col_ptr, None, row_idx)
}

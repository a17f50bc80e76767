//! Step 5 of [`super::zhang_skeleton`]: the minimum spanning tree of the clusters under the inter-cluster
//! distance max_t min_{a∈i, b∈j} ‖x_a^t − x_b^t‖, rooted at the cluster whose centroid is nearest the vertex
//! centroid.

use petgraph::graph::UnGraph;
use rayon::prelude::*;
use t4d_runtime::prelude::*;

use super::spectral::farthest_point_sample;
use crate::types::V3;

/// Minimum spanning tree of clusters under max_t min distance (on ≤ 64 samples per cluster), rooted at the
/// cluster whose centroid is nearest the vertex centroid. Returns cluster parents.
pub fn cluster_mst(
    rest: &[V3],
    frames: &[Vec<V3>],
    labels: &[u32],
    k: usize,
) -> Result<Vec<Option<u32>>, NodeError> {
    let mut members = vec![Vec::new(); k];
    for (i, &l) in labels.iter().enumerate() {
        members[l as usize].push(i);
    }
    let sub: Vec<Vec<usize>> = members
        .iter()
        .map(|m| {
            let pts: Vec<V3> = m.iter().map(|&i| rest[i]).collect();
            farthest_point_sample(&pts, 64)
                .into_iter()
                .map(|q| m[q as usize])
                .collect()
        })
        .collect();
    let pairs: Vec<(usize, usize)> = (0..k)
        .flat_map(|a| (a + 1..k).map(move |b| (a, b)))
        .collect();
    let dist: Vec<f64> = pairs
        .par_iter()
        .map(|&(a, b)| {
            frames
                .iter()
                .map(|f| {
                    let mut m = f64::INFINITY;
                    for &i in &sub[a] {
                        for &j in &sub[b] {
                            m = m.min((f[i] - f[j]).norm_squared());
                        }
                    }
                    m.sqrt()
                })
                .fold(0.0, f64::max)
        })
        .collect();
    let mut g = UnGraph::<(), f64>::new_undirected();
    let nodes: Vec<_> = (0..k).map(|_| g.add_node(())).collect();
    for (&(a, b), &d) in pairs.iter().zip(&dist) {
        g.add_edge(nodes[a], nodes[b], d);
    }
    let mut edges = Vec::new();
    for e in petgraph::algo::min_spanning_tree(&g) {
        if let petgraph::data::Element::Edge { source, target, .. } = e {
            edges.push([source as u32, target as u32]);
        }
    }
    let c = rest.iter().sum::<V3>() / rest.len().max(1) as f64;
    let cent = |m: &Vec<usize>| m.iter().map(|&i| rest[i]).sum::<V3>() / m.len().max(1) as f64;
    let root = (0..k)
        .min_by(|&a, &b| {
            (cent(&members[a]) - c)
                .norm()
                .total_cmp(&(cent(&members[b]) - c).norm())
        })
        .unwrap_or(0);
    let (parents, _) = crate::skeleton::orient_tree(k, &edges, root)
        .ok_or_else(|| NodeError::Other("cluster spanning tree is not connected".into()))?;
    Ok(parents)
}

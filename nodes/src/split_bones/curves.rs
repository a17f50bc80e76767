//! Steps 1 and 2 of [`super::split_bones`]: the curves between key nodes, and the vertex units of every curve.

use std::collections::HashMap;

use crate::types::{CurveSkeleton, V3};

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

/// Step 2: the vertex units of every curve, one per curve node: `units[c][i]` is the set S of node `i` of curve
/// `c`, and at the two ends that curve's share of the key node's set (each vertex of a key node goes to the
/// incident curve whose node next to the key node is nearest).
pub(super) fn curve_units(
    curve: &CurveSkeleton,
    curves: &[Vec<u32>],
    rest: &[V3],
) -> Vec<Vec<Vec<u32>>> {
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

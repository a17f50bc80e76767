//! Steps 1–2 of the curve skeleton: split the mesh into components, simplify the large ones (vertex
//! clustering), skeletonize each by local separators and drop the small ones; label every vertex with its node.

use std::collections::{HashMap, HashSet};

use crate::types::{Mesh, V3};

use super::local_separators::{ls_skeleton, LsParams, PosGraph};
use super::skel::Skel;
use super::SkeletonOptions;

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

/// Local-separator skeletons of every mesh component (steps 1–2). Returns the joined skeleton and a label per
/// vertex (`u32::MAX` for vertices of dropped components).
pub(super) fn component_skeletons(mesh: &Mesh, o: &SkeletonOptions) -> (Skel, Vec<u32>) {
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
pub(super) fn fill_labels(points: &[V3], labels: &mut [u32]) {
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
pub(super) fn knn<const K: usize>(
    pts: &[[f64; K]],
    queries: &[[f64; K]],
    k: usize,
) -> Vec<Vec<u32>> {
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

//! Discretisation of the interior (Baran & Popović 2007 §3.1; Pinocchio `discretization.cpp`): medial samples
//! where the distance-field gradients disagree, greedy sphere packing by radius, a graph over the sphere
//! centres (intersecting spheres, or Gabriel pairs whose segment stays inside by half the smaller radius), and
//! all-pairs shortest paths on it.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::num::NonZeroUsize;

use super::distance_field::DistanceField;
use super::error::EmbedError;
use crate::types::V3;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sphere {
    pub center: V3,
    pub radius: f64,
}

/// Medial samples: interior grid points where the 8 one-sided gradients (forward/backward differences per
/// axis, i.e. the gradients of the 8 cells meeting at the point) contain a pair with a non-positive dot
/// product. Sorted by decreasing radius.
pub fn medial_samples(df: &DistanceField, min_depth: f64) -> Vec<Sphere> {
    let [nx, ny, nz] = df.dims;
    let mut out: Vec<Sphere> = (1..nz.saturating_sub(1))
        .into_par_iter()
        .flat_map_iter(|k| {
            let mut v = Vec::new();
            for j in 1..ny - 1 {
                for i in 1..nx - 1 {
                    let d = df.depth[df.index(i, j, k)];
                    if d <= min_depth {
                        continue;
                    }
                    let f = [
                        df.depth[df.index(i + 1, j, k)] - d,
                        df.depth[df.index(i, j + 1, k)] - d,
                        df.depth[df.index(i, j, k + 1)] - d,
                    ];
                    let b = [
                        d - df.depth[df.index(i - 1, j, k)],
                        d - df.depth[df.index(i, j - 1, k)],
                        d - df.depth[df.index(i, j, k - 1)],
                    ];
                    let mut g = [V3::zeros(); 8];
                    for (c, gc) in g.iter_mut().enumerate() {
                        let pick = |a: usize| if (c >> a) & 1 == 1 { f[a] } else { b[a] };
                        let x = V3::new(pick(0), pick(1), pick(2));
                        let n = x.norm();
                        *gc = if n > 0.0 { x / n } else { x };
                    }
                    let mut min_dot: f64 = 1.0;
                    for a in 1..8 {
                        for c in 0..a {
                            min_dot = min_dot.min(g[a].dot(&g[c]));
                        }
                    }
                    if min_dot <= 0.0 {
                        v.push(Sphere {
                            center: df.point(i, j, k),
                            radius: d,
                        });
                    }
                }
            }
            v
        })
        .collect();
    out.sort_by(|a, b| b.radius.total_cmp(&a.radius));
    out
}

/// Greedy packing: take samples by decreasing radius, skipping those inside an already taken sphere.
pub fn pack_spheres(samples: &[Sphere], max_spheres: usize) -> Vec<Sphere> {
    let mut out: Vec<Sphere> = Vec::new();
    for s in samples {
        if out
            .iter()
            .all(|o| (o.center - s.center).norm_squared() >= o.radius * o.radius)
        {
            out.push(*s);
            if out.len() >= max_spheres {
                break;
            }
        }
    }
    out
}

/// Edges of the sphere graph (adjacency lists).
pub fn connect_spheres(
    df: &DistanceField,
    spheres: &[Sphere],
) -> Result<Vec<Vec<u32>>, EmbedError> {
    let n = spheres.len();
    if n == 0 {
        return Err(EmbedError::NoMedialSpheres);
    }
    let pts: Vec<[f64; 3]> = spheres
        .iter()
        .map(|s| [s.center.x, s.center.y, s.center.z])
        .collect();
    let tree: ImmutableKdTree<f64, 3> =
        ImmutableKdTree::new_from_slice(&pts).map_err(|e| EmbedError::KdTree(format!("{e:?}")))?;
    let k3 = NonZeroUsize::new(3.min(n)).ok_or(EmbedError::NoMedialSpheres)?;
    let pairs: Vec<(u32, u32)> = (1..n)
        .into_par_iter()
        .flat_map_iter(|i| {
            let mut v = Vec::new();
            for j in 0..i {
                let (a, b) = (&spheres[i], &spheres[j]);
                let d2 = (a.center - b.center).norm_squared();
                if d2 < (a.radius + b.radius).powi(2) {
                    v.push((i as u32, j as u32));
                    continue;
                }
                let ctr = (a.center + b.center) * 0.5;
                let radsq = d2 * 0.25;
                let near = tree
                    .query(&[ctr.x, ctr.y, ctr.z])
                    .nearest_n::<SquaredEuclidean<f64>>(k3)
                    .execute();
                if near.iter().any(|r| {
                    let k = r.item as usize;
                    k != i && k != j && r.distance < radsq * (1.0 - 1e-9)
                }) {
                    continue; // Gabriel condition violated
                }
                let min_depth = 0.5 * a.radius.min(b.radius);
                if df.segment_inside(&a.center, &b.center, min_depth) {
                    v.push((i as u32, j as u32));
                }
            }
            v
        })
        .collect();
    let mut adj = vec![Vec::new(); n];
    for (i, j) in pairs {
        adj[i as usize].push(j);
        adj[j as usize].push(i);
    }
    Ok(adj)
}

/// All-pairs shortest paths on the sphere graph (Dijkstra from every vertex, Euclidean edge lengths).
pub struct ShortestPaths {
    pub n: usize,
    /// `dist[s * n + v]`; infinite when unreachable.
    pub dist: Vec<f64>,
    /// `next[s * n + v]`: the vertex after `v` on the path from `v` to `s` (u32::MAX at `s` or unreachable).
    pub next: Vec<u32>,
}

/// Link the sphere graph's connected components into one (a character built of separate pieces has a gap
/// between pieces that no inside segment crosses): Kruskal over the components, each pair joined by its two
/// spheres with the smallest surface gap |c_a − c_b| − r_a − r_b. Returns the number of edges added.
pub fn bridge_components(spheres: &[Sphere], adj: &mut [Vec<u32>]) -> usize {
    let n = spheres.len().min(adj.len());
    let (comp, count) = crate::skeleton::graph_components(&adj[..n]);
    if count <= 1 {
        return 0;
    }
    // Closest pair per pair of components.
    let k = count;
    let mut best: std::collections::HashMap<(usize, usize), (f64, u32, u32)> =
        std::collections::HashMap::new();
    for i in 0..n {
        for j in 0..i {
            let (ci, cj) = (comp[i] as usize, comp[j] as usize);
            if ci == cj {
                continue;
            }
            let gap = (spheres[i].center - spheres[j].center).norm()
                - spheres[i].radius
                - spheres[j].radius;
            let e = best
                .entry((ci.min(cj), ci.max(cj)))
                .or_insert((f64::INFINITY, 0, 0));
            if gap < e.0 {
                *e = (gap, i as u32, j as u32);
            }
        }
    }
    let mut cand: Vec<(f64, u32, u32, usize, usize)> = best
        .into_iter()
        .filter(|(_, v)| v.0.is_finite())
        .map(|((a, b), (g, i, j))| (g, i, j, a, b))
        .collect();
    // Deterministic order: by gap, then by the component pair.
    cand.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.3, x.4).cmp(&(y.3, y.4))));
    let mut root: Vec<usize> = (0..k).collect();
    fn find(r: &mut [usize], mut x: usize) -> usize {
        while r[x] != x {
            r[x] = r[r[x]];
            x = r[x];
        }
        x
    }
    let mut added = 0;
    for (_, i, j, a, b) in cand {
        let (ra, rb) = (find(&mut root, a), find(&mut root, b));
        if ra != rb {
            root[ra] = rb;
            adj[i as usize].push(j);
            adj[j as usize].push(i);
            added += 1;
        }
    }
    added
}

#[derive(PartialEq)]
struct Item(f64, u32);
impl Eq for Item {}
impl PartialOrd for Item {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Item {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0)
    }
}

impl ShortestPaths {
    pub fn new(centers: &[V3], adj: &[Vec<u32>]) -> Self {
        let n = centers.len();
        let rows: Vec<(Vec<f64>, Vec<u32>)> = (0..n)
            .into_par_iter()
            .map(|s| {
                let mut dist = vec![f64::INFINITY; n];
                let mut next = vec![u32::MAX; n];
                let mut heap = BinaryHeap::new();
                dist[s] = 0.0;
                heap.push(Item(0.0, s as u32));
                while let Some(Item(d, v)) = heap.pop() {
                    let v = v as usize;
                    if d > dist[v] {
                        continue;
                    }
                    for &w in &adj[v] {
                        let nd = d + (centers[v] - centers[w as usize]).norm();
                        if nd < dist[w as usize] {
                            dist[w as usize] = nd;
                            next[w as usize] = v as u32;
                            heap.push(Item(nd, w));
                        }
                    }
                }
                (dist, next)
            })
            .collect();
        let mut dist = Vec::with_capacity(n * n);
        let mut next = Vec::with_capacity(n * n);
        for (d, p) in rows {
            dist.extend(d);
            next.extend(p);
        }
        ShortestPaths { n, dist, next }
    }

    #[inline]
    pub fn dist(&self, a: usize, b: usize) -> f64 {
        self.dist[b * self.n + a]
    }

    /// Vertices of the shortest path from `a` to `b` (inclusive); just `[a]` when a == b or unreachable.
    pub fn path(&self, a: usize, b: usize) -> Vec<usize> {
        let mut out = vec![a];
        let mut v = a;
        while v != b {
            let nx = self.next[b * self.n + v];
            if nx == u32::MAX || out.len() > self.n {
                break;
            }
            v = nx as usize;
            out.push(v);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere(x: f64, r: f64) -> Sphere {
        Sphere {
            center: V3::new(x, 0.0, 0.0),
            radius: r,
        }
    }

    #[test]
    fn bridges_join_components_at_their_closest_spheres() {
        // Three groups along x: {0, 1}, {2}, {3, 4}; gaps 2→3 smallest between group 2 and 3.
        let sph = [
            sphere(0.0, 0.1),
            sphere(0.2, 0.1),
            sphere(1.0, 0.1),
            sphere(1.5, 0.2),
            sphere(3.0, 0.1),
        ];
        let mut adj = vec![vec![1], vec![0], vec![], vec![4], vec![3]];
        assert_eq!(bridge_components(&sph, &mut adj), 2);
        assert!(adj[1].contains(&2) && adj[2].contains(&1), "{adj:?}");
        assert!(adj[2].contains(&3) && adj[3].contains(&2), "{adj:?}");
        assert_eq!(adj.iter().map(Vec::len).sum::<usize>(), 2 * 4);
        // Already connected: nothing added.
        assert_eq!(bridge_components(&sph, &mut adj), 0);
    }
}

//! Skeleton node placement, paper Eq. 7 (ROSA-style, after Tagliasacchi et al. 2009), as in the paper's code
//! (`estimate_joint_location.py`):
//!
//! E(x) = λ_cpp · mean_v w_{s(v)} ‖(v − x_{s(v)}) × n_v‖ + λ_eucl · mean_v w_{s(v)} ‖x_{s(v)} − v‖
//!        + λ_smooth · Σ_{(i,j)} ‖x_i − x_j‖ / N,
//!
//! where s(v) is the node of vertex v, n_v its normal (the first term is the distance from x to the normal
//! line through v: the closest-point-projection term of ROSA), w = 2 for leaf nodes and 1 otherwise, and the
//! edge sum runs over both directions of every skeleton edge. With N = all vertices the balance between data
//! and edge terms depends on the number of vertices per node (|S_j| ≲ 2 λ_smooth makes branches retract into
//! their neighbours); by default the edge term is therefore divided by J · 1000 instead of N (equal to the
//! paper's at ~1000 vertices per node), see [`PlacementWeights::reference_set_size`]. The paper minimises it with 100 Adam steps; we
//! minimise the same energy by iteratively reweighted least squares (each step: a sparse SPD system solved by
//! preconditioned conjugate gradients).

use crate::types::V3;
use nalgebra::Matrix3;

/// Weights of Eq. 7.
#[derive(Clone, Copy, Debug)]
pub struct PlacementWeights {
    pub cpp: f64,
    pub eucl: f64,
    pub smooth: f64,
    pub leaf_weight: f64,
    /// Density normalisation of the edge term: it is divided by J · `reference_set_size` (J = number of nodes)
    /// instead of by N, which equals the paper's form at its typical density of this many vertices per node
    /// (full-resolution depth meshes, ~70k vertices, ~100 nodes). 0 = the paper's literal 1/N.
    pub reference_set_size: f64,
    pub iterations: usize,
}

impl Default for PlacementWeights {
    fn default() -> Self {
        PlacementWeights {
            cpp: 0.8,
            eucl: 0.2,
            smooth: 200.0,
            leaf_weight: 2.0,
            reference_set_size: 1000.0,
            iterations: 30,
        }
    }
}

/// Minimise Eq. 7 starting from `init`. `label[v]` is the node of vertex v (`u32::MAX` = none), `edges` the
/// undirected skeleton edges. Nodes with no vertices are moved by the smoothness term only.
pub fn place_nodes(
    init: &[V3],
    edges: &[[u32; 2]],
    vertices: &[V3],
    normals: &[V3],
    label: &[u32],
    w: &PlacementWeights,
) -> Vec<V3> {
    let k = init.len();
    let nv = vertices.len().max(1) as f64;
    let ns = smooth_norm(k, nv, w);
    let mut deg = vec![0usize; k];
    for e in edges {
        deg[e[0] as usize] += 1;
        deg[e[1] as usize] += 1;
    }
    let scale = crate::geom::bbox_diagonal(vertices).max(1e-9);
    let eps = 1e-6 * scale;
    let mut has_data = vec![false; k];
    for &l in label {
        if (l as usize) < k {
            has_data[l as usize] = true;
        }
    }
    let mut x = init.to_vec();
    for _ in 0..w.iterations {
        // Reweighted quadratic: per-node 3×3 blocks and rhs, edge weights.
        let mut m = vec![Matrix3::<f64>::zeros(); k];
        let mut rhs = vec![V3::zeros(); k];
        for (v, p) in vertices.iter().enumerate() {
            let j = label[v] as usize;
            if j >= k {
                continue;
            }
            let wj = if deg[j] == 1 { w.leaf_weight } else { 1.0 };
            let n = normals.get(v).copied().unwrap_or_else(V3::zeros);
            let proj = Matrix3::identity() - n * n.transpose();
            let d = x[j] - p;
            let a = (proj * d).norm().max(eps);
            let b = d.norm().max(eps);
            let blk =
                proj * (wj * w.cpp / (a * nv)) + Matrix3::identity() * (wj * w.eucl / (b * nv));
            m[j] += blk;
            rhs[j] += blk * p;
        }
        let ew: Vec<f64> = edges
            .iter()
            .map(|e| {
                let c = (x[e[0] as usize] - x[e[1] as usize]).norm().max(eps);
                2.0 * w.smooth / (ns * c)
            })
            .collect();
        // Nodes in a skeleton component without data get a tiny anchor to their current position.
        for j in 0..k {
            let tr = m[j].trace();
            let anchor = if has_data[j] {
                1e-9 * tr.max(1e-12)
            } else {
                1e-9 / (nv * eps)
            };
            m[j] += Matrix3::identity() * anchor;
            rhs[j] += x[j] * anchor;
        }
        let apply = |xs: &[V3]| -> Vec<V3> {
            let mut out: Vec<V3> = (0..k).map(|j| m[j] * xs[j]).collect();
            for (e, &we) in edges.iter().zip(&ew) {
                let (a, b) = (e[0] as usize, e[1] as usize);
                let d = (xs[a] - xs[b]) * we;
                out[a] += d;
                out[b] -= d;
            }
            out
        };
        // Block-Jacobi preconditioner.
        let mut diag = m.clone();
        for (e, &we) in edges.iter().zip(&ew) {
            diag[e[0] as usize] += Matrix3::identity() * we;
            diag[e[1] as usize] += Matrix3::identity() * we;
        }
        let pinv: Vec<Matrix3<f64>> = diag
            .iter()
            .map(|d| d.try_inverse().unwrap_or_else(Matrix3::identity))
            .collect();
        let dot = |a: &[V3], b: &[V3]| a.iter().zip(b).map(|(p, q)| p.dot(q)).sum::<f64>();
        let ax = apply(&x);
        let mut r: Vec<V3> = (0..k).map(|j| rhs[j] - ax[j]).collect();
        let mut z: Vec<V3> = (0..k).map(|j| pinv[j] * r[j]).collect();
        let mut pdir = z.clone();
        let mut rz = dot(&r, &z);
        let r0 = dot(&rhs, &rhs).sqrt().max(1e-300);
        for _ in 0..(6 * k).clamp(50, 2000) {
            if dot(&r, &r).sqrt() < 1e-12 * r0 {
                break;
            }
            let ap = apply(&pdir);
            let pap = dot(&pdir, &ap);
            if pap <= 0.0 || !pap.is_finite() {
                break;
            }
            let alpha = rz / pap;
            for j in 0..k {
                x[j] += pdir[j] * alpha;
                r[j] -= ap[j] * alpha;
            }
            for j in 0..k {
                z[j] = pinv[j] * r[j];
            }
            let rz2 = dot(&r, &z);
            let beta = rz2 / rz.max(1e-300);
            rz = rz2;
            for j in 0..k {
                pdir[j] = z[j] + pdir[j] * beta;
            }
        }
        if x.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
            return init.to_vec();
        }
    }
    x
}

fn smooth_norm(k: usize, nv: f64, w: &PlacementWeights) -> f64 {
    if w.reference_set_size > 0.0 {
        k.max(1) as f64 * w.reference_set_size
    } else {
        nv
    }
}

/// Value of Eq. 7 (for tests and diagnostics).
pub fn energy(
    x: &[V3],
    edges: &[[u32; 2]],
    vertices: &[V3],
    normals: &[V3],
    label: &[u32],
    w: &PlacementWeights,
) -> f64 {
    let k = x.len();
    let nv = vertices.len().max(1) as f64;
    let ns = smooth_norm(k, nv, w);
    let mut deg = vec![0usize; k];
    for e in edges {
        deg[e[0] as usize] += 1;
        deg[e[1] as usize] += 1;
    }
    let mut e = 0.0;
    for (v, p) in vertices.iter().enumerate() {
        let j = label[v] as usize;
        if j >= k {
            continue;
        }
        let wj = if deg[j] == 1 { w.leaf_weight } else { 1.0 };
        let n = normals.get(v).copied().unwrap_or_else(V3::zeros);
        e += wj * (w.cpp * (p - x[j]).cross(&n).norm() + w.eucl * (x[j] - p).norm()) / nv;
    }
    for ed in edges {
        e += 2.0 * w.smooth * (x[ed[0] as usize] - x[ed[1] as usize]).norm() / ns;
    }
    e
}

//! Steps 1 to 4 of [`super::zhang_skeleton`]: farthest-point samples, the edge deviations σ_ab, the spectral
//! clustering (normalised Laplacian, eigenvectors, k-means) and the cleaned vertex labels.

use rayon::prelude::*;

use crate::types::V3;

/// Farthest-point sampling of `k` indices (deterministic, starting at the point farthest from the centroid).
pub fn farthest_point_sample(points: &[V3], k: usize) -> Vec<u32> {
    let n = points.len();
    if n == 0 || k == 0 {
        return Vec::new();
    }
    if k >= n {
        return (0..n as u32).collect();
    }
    let c = points.iter().sum::<V3>() / n as f64;
    let first = (0..n)
        .max_by(|&a, &b| (points[a] - c).norm().total_cmp(&(points[b] - c).norm()))
        .unwrap_or(0);
    let mut out = vec![first as u32];
    let mut d: Vec<f64> = points.iter().map(|p| (p - points[first]).norm()).collect();
    while out.len() < k {
        let Some(next) = (0..n).max_by(|&a, &b| d[a].total_cmp(&d[b])) else {
            break;
        };
        if d[next] <= 0.0 {
            break;
        }
        out.push(next as u32);
        let q = points[next];
        d.par_iter_mut()
            .zip(points.par_iter())
            .for_each(|(x, p)| *x = x.min((p - q).norm()));
    }
    out
}

/// k-means with farthest-first seeding on the rows of `y` (n × d); returns labels.
pub fn kmeans(y: &[Vec<f64>], k: usize, iters: usize) -> Vec<u32> {
    let n = y.len();
    if n == 0 || k == 0 {
        return vec![0; n];
    }
    let dist = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, z)| (x - z).powi(2)).sum::<f64>();
    let mut centres = vec![y[0].clone()];
    let mut dmin: Vec<f64> = y.iter().map(|r| dist(r, &y[0])).collect();
    while centres.len() < k.min(n) {
        let Some(i) = (0..n).max_by(|&a, &b| dmin[a].total_cmp(&dmin[b])) else {
            break;
        };
        if dmin[i] <= 0.0 {
            break;
        }
        centres.push(y[i].clone());
        for (j, d) in dmin.iter_mut().enumerate() {
            *d = d.min(dist(&y[j], &y[i]));
        }
    }
    let mut labels = vec![0u32; n];
    for _ in 0..iters.max(1) {
        let new: Vec<u32> = y
            .par_iter()
            .map(|r| {
                (0..centres.len())
                    .min_by(|&a, &b| dist(r, &centres[a]).total_cmp(&dist(r, &centres[b])))
                    .unwrap_or(0) as u32
            })
            .collect();
        let changed = new != labels;
        labels = new;
        let d = y[0].len();
        let mut sums = vec![vec![0.0; d]; centres.len()];
        let mut cnt = vec![0usize; centres.len()];
        for (r, &l) in y.iter().zip(&labels) {
            cnt[l as usize] += 1;
            for (s, v) in sums[l as usize].iter_mut().zip(r) {
                *s += v;
            }
        }
        for c in 0..centres.len() {
            if cnt[c] > 0 {
                centres[c] = sums[c].iter().map(|s| s / cnt[c] as f64).collect();
            }
        }
        if !changed {
            break;
        }
    }
    labels
}

/// Split labels into connected pieces of `adj`, merge pieces smaller than `min_size` into the neighbouring piece
/// they share most edges with, and renumber labels 0..K. Returns (labels, K).
pub fn clean_labels(labels: &[u32], adj: &[Vec<u32>], min_size: usize) -> (Vec<u32>, usize) {
    let n = labels.len();
    let mut lab = labels.to_vec();
    let pieces_of = |lab: &[u32]| {
        let mut piece = vec![u32::MAX; n];
        let mut sizes: Vec<usize> = Vec::new();
        for s in 0..n {
            if piece[s] != u32::MAX {
                continue;
            }
            let id = sizes.len() as u32;
            piece[s] = id;
            let mut stack = vec![s];
            let mut size = 0;
            while let Some(x) = stack.pop() {
                size += 1;
                for &y in &adj[x] {
                    let y = y as usize;
                    if piece[y] == u32::MAX && lab[y] == lab[x] {
                        piece[y] = id;
                        stack.push(y);
                    }
                }
            }
            sizes.push(size);
        }
        (piece, sizes)
    };
    for _ in 0..20 {
        let (piece, sizes) = pieces_of(&lab);
        if !sizes.iter().any(|&s| s >= min_size) {
            break;
        }
        let mut votes: std::collections::HashMap<(u32, u32), usize> = Default::default();
        for x in 0..n {
            if sizes[piece[x] as usize] < min_size {
                for &y in &adj[x] {
                    if piece[y as usize] != piece[x] {
                        *votes.entry((piece[x], piece[y as usize])).or_default() += 1;
                    }
                }
            }
        }
        let mut best: std::collections::HashMap<u32, (usize, u32)> = Default::default();
        for (&(a, b), &v) in &votes {
            let e = best.entry(a).or_insert((0, u32::MAX));
            if v > e.0 || (v == e.0 && b < e.1) {
                *e = (v, b);
            }
        }
        if best.is_empty() {
            break;
        }
        // Label of a representative vertex of every piece.
        let mut rep_label = vec![0u32; sizes.len()];
        for x in 0..n {
            rep_label[piece[x] as usize] = lab[x];
        }
        for x in 0..n {
            if let Some(&(_, t)) = best.get(&piece[x]) {
                lab[x] = rep_label[t as usize];
            }
        }
    }
    let (piece, _) = pieces_of(&lab);
    let mut map = std::collections::HashMap::new();
    let out: Vec<u32> = piece
        .iter()
        .map(|l| {
            let k = map.len() as u32;
            *map.entry(*l).or_insert(k)
        })
        .collect();
    (out, map.len())
}

/// Step 2: per sample edge (a, b) of the k-NN graph `sadj`, σ_ab, the temporal standard deviation of
/// ‖x_a^t − x_b^t‖.
pub(super) fn edge_deviations(
    frames: &[Vec<V3>],
    samples: &[u32],
    sadj: &[Vec<u32>],
) -> Vec<Vec<(u32, f64)>> {
    let nf = frames.len();
    let std_of = |a: usize, b: usize| -> f64 {
        let (ia, ib) = (samples[a] as usize, samples[b] as usize);
        let d: Vec<f64> = frames.iter().map(|f| (f[ia] - f[ib]).norm()).collect();
        let m = d.iter().sum::<f64>() / nf as f64;
        (d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / nf as f64).sqrt()
    };
    (0..samples.len())
        .into_par_iter()
        .map(|a| {
            sadj[a]
                .iter()
                .map(|&b| (b, std_of(a, b as usize)))
                .collect()
        })
        .collect()
}

/// Step 3: the affinities exp(−σ_ab / σ), the normalised Laplacian, its `k` smallest eigenvectors with rows
/// normalised, and their k-means labels (one per sample).
pub(super) fn spectral_labels(edge_std: &[Vec<(u32, f64)>], sigma: f64, k: usize) -> Vec<u32> {
    let s = edge_std.len();
    let mut a = nalgebra::DMatrix::<f64>::zeros(s, s);
    for (i, row) in edge_std.iter().enumerate() {
        for &(j, sd) in row {
            a[(i, j as usize)] = (-sd / sigma).exp();
        }
    }
    let deg: Vec<f64> = (0..s).map(|i| a.row(i).sum().max(1e-300)).collect();
    let mut l = nalgebra::DMatrix::<f64>::identity(s, s);
    for i in 0..s {
        for j in 0..s {
            if a[(i, j)] != 0.0 {
                l[(i, j)] -= a[(i, j)] / (deg[i] * deg[j]).sqrt();
            }
        }
    }
    let eig = nalgebra::SymmetricEigen::new(l);
    let mut idx: Vec<usize> = (0..s).collect();
    idx.sort_by(|&x, &y| eig.eigenvalues[x].total_cmp(&eig.eigenvalues[y]));
    let y: Vec<Vec<f64>> = (0..s)
        .map(|i| {
            let r: Vec<f64> = idx[..k].iter().map(|&c| eig.eigenvectors[(i, c)]).collect();
            let nrm = r.iter().map(|v| v * v).sum::<f64>().sqrt();
            if nrm > 0.0 {
                r.iter().map(|v| v / nrm).collect()
            } else {
                r
            }
        })
        .collect();
    kmeans(&y, k, 100)
}

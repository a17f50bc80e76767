//! Step 6 of the retargeting: Gaussian temporal smoothing of the tracks (σ in frames); frame 0 stays the rest
//! pose.

use crate::types::{Quat, V3};

use super::rotation::mean_rotation;

/// Gaussian temporal smoothing (σ in frames) of quaternion and vector tracks; frame 0 is kept.
pub(super) fn smooth_tracks(rot: &mut [Vec<Quat>], trans: &mut [V3], sigma: f64) {
    let nf = trans.len();
    if sigma <= 0.0 || nf < 3 {
        return;
    }
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f64> = (-radius..=radius)
        .map(|k| (-(k as f64).powi(2) / (2.0 * sigma * sigma)).exp())
        .collect();
    let src_rot = rot.to_vec();
    let src_tr = trans.to_vec();
    let nj = rot.first().map_or(0, Vec::len);
    for t in 1..nf {
        let window: Vec<(usize, f64)> = (-radius..=radius)
            .zip(&kernel)
            .filter_map(|(k, &w)| {
                let u = t as isize + k;
                (0..nf as isize).contains(&u).then_some((u as usize, w))
            })
            .collect();
        let wsum: f64 = window.iter().map(|(_, w)| w).sum();
        trans[t] = window.iter().map(|&(u, w)| src_tr[u] * w).sum::<V3>() / wsum;
        for j in 0..nj {
            let mut qs = vec![(src_rot[t][j], 0.0)];
            qs.extend(window.iter().map(|&(u, w)| (src_rot[u][j], w)));
            rot[t][j] = mean_rotation(&qs);
        }
    }
}

/// Gaussian temporal smoothing (σ in frames) of per-frame, per-joint vectors; frame 0 is kept.
pub(super) fn smooth_vectors(tracks: &mut [Vec<V3>], sigma: f64) {
    let nf = tracks.len();
    if sigma <= 0.0 || nf < 3 {
        return;
    }
    let radius = (3.0 * sigma).ceil() as isize;
    let src = tracks.to_vec();
    for t in 1..nf {
        let (mut acc, mut wsum) = (vec![V3::zeros(); src[t].len()], 0.0);
        for k in -radius..=radius {
            let u = t as isize + k;
            if !(0..nf as isize).contains(&u) {
                continue;
            }
            let w = (-(k as f64).powi(2) / (2.0 * sigma * sigma)).exp();
            for (a, v) in acc.iter_mut().zip(&src[u as usize]) {
                *a += v * w;
            }
            wsum += w;
        }
        tracks[t] = acc.into_iter().map(|a| a / wsum).collect();
    }
}

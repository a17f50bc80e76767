//! Step 6 of the curve skeleton: link the separate skeleton pieces by the bone-length variation of the
//! candidate links over the trajectory (Kruskal-style).

use std::collections::HashSet;

use crate::types::{Trajectory, V3};

use super::components::knn;
use super::skel::Skel;
use super::SkeletonOptions;

/// Step 6: link skeleton pieces (see the module doc). Returns the number of links added.
pub(super) fn link_components(
    s: &mut Skel,
    labels: &[u32],
    traj: &Trajectory,
    link_points: &LinkSpace,
    o: &SkeletonOptions,
) -> usize {
    let (comp, ncomp) = s.components();
    if ncomp < 2 {
        return 0;
    }
    let disp = node_displacements(s, labels, traj);
    let variation = |a: usize, b: usize| {
        let (mut mn, mut mx) = (f64::INFINITY, 0.0f64);
        for dt in &disp[..] {
            let d = ((s.pos[a] + dt[a]) - (s.pos[b] + dt[b])).norm();
            mn = mn.min(d);
            mx = mx.max(d);
        }
        mx / (1e-6 + mn)
    };
    let boundary = boundary_candidates(s.pos.len(), labels, link_points, &comp, o);
    let fallback = fallback_candidates(s, &comp);
    let mut uf: Vec<usize> = (0..ncomp).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    let lists: Vec<Vec<(f64, u32, u32)>> = [boundary, fallback]
        .into_iter()
        .map(|set| {
            let mut cands: Vec<(f64, u32, u32)> = set
                .into_iter()
                .map(|(a, b)| (variation(a as usize, b as usize), a, b))
                .collect();
            cands.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
            cands
        })
        .collect();
    let mut added = 0;
    for cands in lists {
        for (var, a, b) in cands {
            if var >= o.max_link_variation {
                break;
            }
            let (ra, rb) = (
                find(&mut uf, comp[a as usize] as usize),
                find(&mut uf, comp[b as usize] as usize),
            );
            if ra != rb {
                uf[ra] = rb;
                s.connect(a, b);
                added += 1;
            }
        }
    }
    added
}

/// Node motion J_j(t) = x_j + `disp[t][j]`, the mean displacement of its vertices (of its neighbours with
/// vertices, for a node without).
fn node_displacements(s: &Skel, labels: &[u32], traj: &Trajectory) -> Vec<Vec<V3>> {
    let k = s.pos.len();
    let frames = traj.positions.len();
    let mut disp = vec![vec![V3::zeros(); k]; frames];
    let mut cnt = vec![0.0f64; k];
    for &l in labels {
        if (l as usize) < k {
            cnt[l as usize] += 1.0;
        }
    }
    #[allow(clippy::needless_range_loop)] // t indexes disp and traj.positions together
    for t in 0..frames {
        for (v, &l) in labels.iter().enumerate() {
            if (l as usize) < k {
                disp[t][l as usize] += traj.positions[t][v] - traj.positions[0][v];
            }
        }
        for j in 0..k {
            if cnt[j] > 0.0 {
                disp[t][j] /= cnt[j];
            }
        }
        for j in 0..k {
            if cnt[j] == 0.0 {
                let nb: Vec<u32> = s.adj[j]
                    .iter()
                    .copied()
                    .filter(|&b| cnt[b as usize] > 0.0)
                    .collect();
                if !nb.is_empty() {
                    disp[t][j] =
                        nb.iter().map(|&b| disp[t][b as usize]).sum::<V3>() / nb.len() as f64;
                }
            }
        }
    }
    disp
}

/// Boundary candidates: the node pairs of different pieces (`comp`) whose vertices are among each other's
/// `link_neighbours` nearest in the link space.
fn boundary_candidates(
    k: usize,
    labels: &[u32],
    link_points: &LinkSpace,
    comp: &[u32],
    o: &SkeletonOptions,
) -> HashSet<(u32, u32)> {
    let nn = match link_points {
        LinkSpace::Pixel(p) => knn(p, p, o.link_neighbours + 1),
        LinkSpace::Space(p) => knn(p, p, o.link_neighbours + 1),
    };
    let mut boundary: HashSet<(u32, u32)> = HashSet::new();
    for (v, list) in nn.iter().enumerate() {
        let a = labels[v];
        if a as usize >= k {
            continue;
        }
        for &u in list {
            let b = labels[u as usize];
            if (b as usize) < k && comp[a as usize] != comp[b as usize] {
                boundary.insert((a.min(b), a.max(b)));
            }
        }
    }
    boundary
}

/// Fallback candidates: each live node with the 8 nearest nodes of other pieces.
fn fallback_candidates(s: &Skel, comp: &[u32]) -> HashSet<(u32, u32)> {
    let k = s.pos.len();
    let mut fallback: HashSet<(u32, u32)> = HashSet::new();
    let live: Vec<u32> = (0..k as u32).filter(|&j| s.alive[j as usize]).collect();
    for &a in &live {
        let mut d: Vec<(f64, u32)> = live
            .iter()
            .copied()
            .filter(|&b| comp[b as usize] != comp[a as usize])
            .map(|b| ((s.pos[a as usize] - s.pos[b as usize]).norm_squared(), b))
            .collect();
        d.sort_by(|x, y| x.0.total_cmp(&y.0));
        for &(_, b) in d.iter().take(8) {
            fallback.insert((a.min(b), a.max(b)));
        }
    }
    fallback
}

/// Points used for link candidates.
pub(super) enum LinkSpace {
    Pixel(Vec<[f64; 2]>),
    Space(Vec<[f64; 3]>),
}

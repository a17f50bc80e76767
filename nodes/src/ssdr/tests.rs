//! Tests of SSDR (Transfer4D Sec. 4.3, Eq. 10–14), and the synthetic articulated chain (`synth`) shared by the
//! tests of split_bones, ssdr, zhang and le.
// #[cfg(test)]: this whole file is test code (declared `#[cfg(test)] pub(crate) mod tests;` in its parent).

use nalgebra::{DMatrix, DVector, Rotation3};
use t4d_runtime::prelude::*;

use super::transforms::{
    cluster_transforms, reconstruct, reconstruction_rmse, sequence_rmse, update_transforms, Rt,
};
use super::weights::{bone_neighbours, simplex_qp, smooth_dense, BoneGram};
use super::{refine_skeleton, ssdr, Ssdr, SsdrOptions};
use crate::skeleton::{graph_components, knn_graph, validate_skeleton};
use crate::types::{CurveSkeleton, MotionSkeleton, SparseWeights, Trajectory, M3, V3};
use synth::*;

pub(crate) mod synth {
    use super::*;

    /// An articulated chain along +x: `segments` rigid segments of length `len`, points on a tube of radius
    /// `radius` around the axis, hinged about z at the segment ends; segment s bends by `angle_s(t)` relative to
    /// its parent.
    pub struct Chain {
        pub rest: Vec<V3>,
        pub frames: Vec<Vec<V3>>,
        /// True hinge positions at rest (segment starts, excluding the base) and the tip.
        pub hinges: Vec<V3>,
        /// Per frame, per segment: the true rigid transform.
        pub transforms: Vec<Vec<Rt>>,
        /// Segment of each vertex (by rest x).
        pub segment: Vec<u32>,
        pub len: f64,
    }

    /// Transforms of each segment at angles `angles` (one per segment, relative to the parent; segment 0 about
    /// the base).
    pub fn chain_transforms(angles: &[f64], len: f64) -> Vec<Rt> {
        let mut out = Vec::new();
        let mut acc = Rt::identity();
        for (s, a) in angles.iter().enumerate() {
            let pivot = V3::new(s as f64 * len, 0.0, 0.0);
            let rot = *Rotation3::from_axis_angle(&V3::z_axis(), *a).matrix();
            // Rotate about the pivot (in the parent's rest frame), then apply the parent.
            let local = Rt {
                r: rot,
                t: pivot - rot * pivot,
            };
            acc = Rt {
                r: acc.r * local.r,
                t: acc.r * local.t + acc.t,
            };
            out.push(acc);
        }
        out
    }

    /// A chain whose vertices move rigidly with their segment; angles grow over time.
    pub fn chain(segments: usize, per_segment: usize, frames: usize, max_angle: f64) -> Chain {
        let len = 1.0;
        let radius = 0.12;
        let mut rest = Vec::new();
        let mut segment = Vec::new();
        let total = segments * per_segment;
        for k in 0..total {
            // Deterministic low-discrepancy layout along x and around the tube.
            let x = (k as f64 + 0.5) / total as f64 * segments as f64 * len;
            let phi = k as f64 * 2.399_963;
            let rr = radius * (0.6 + 0.4 * ((k * 7 % 13) as f64 / 12.0));
            rest.push(V3::new(x, rr * phi.cos(), rr * phi.sin()));
            segment.push(((x / len) as usize).min(segments - 1) as u32);
        }
        let mut all = Vec::new();
        let mut transforms = Vec::new();
        for t in 0..frames {
            let s = t as f64 / (frames.max(2) - 1) as f64;
            let angles: Vec<f64> = (0..segments)
                .map(|g| {
                    if g == 0 {
                        0.3 * s * max_angle
                    } else {
                        max_angle
                            * s
                            * if g % 2 == 0 { -1.0 } else { 1.0 }
                            * (1.0 + 0.3 * (t as f64 * 0.7 + g as f64).sin())
                    }
                })
                .collect();
            let m = chain_transforms(&angles, len);
            all.push(
                rest.iter()
                    .zip(&segment)
                    .map(|(u, &g)| m[g as usize].apply(u))
                    .collect(),
            );
            transforms.push(m);
        }
        let hinges = (1..=segments)
            .map(|s| V3::new(s as f64 * len, 0.0, 0.0))
            .collect();
        Chain {
            rest,
            frames: all,
            hinges,
            transforms,
            segment,
            len,
        }
    }

    /// Smooth LBS weights for a chain: across each hinge a smoothstep of half-width `width`.
    pub fn chain_weights(c: &Chain, width: f64) -> SparseWeights {
        let segs = c.hinges.len();
        c.rest
            .iter()
            .map(|u| {
                let mut w = vec![0.0; segs];
                let g = ((u.x / c.len) as usize).min(segs - 1);
                w[g] = 1.0;
                // Blend with the neighbouring segment near each interior hinge.
                for h in 1..segs {
                    let d = (u.x - h as f64 * c.len) / width;
                    if d.abs() < 1.0 {
                        let s = 0.5 + 0.5 * (d * std::f64::consts::FRAC_PI_2).sin();
                        w = vec![0.0; segs];
                        w[h - 1] = 1.0 - s;
                        w[h] = s;
                    }
                }
                let mut out: Vec<(u32, f64)> = w
                    .iter()
                    .enumerate()
                    .filter(|x| *x.1 > 1e-12)
                    .map(|(j, &x)| (j as u32, x))
                    .collect();
                out.sort_by(|a, b| b.1.total_cmp(&a.1));
                out
            })
            .collect()
    }

    /// Frames of `rest` skinned by `weights` with `transforms`.
    pub fn skin(rest: &[V3], weights: &SparseWeights, transforms: &[Vec<Rt>]) -> Vec<Vec<V3>> {
        reconstruct(rest, weights, transforms)
    }

    pub fn trajectory(frames: Vec<Vec<V3>>) -> Trajectory {
        Trajectory {
            positions: frames,
            fps: 30.0,
            ..Default::default()
        }
    }

    /// A straight curve skeleton along the chain's axis with nodes every `spacing`, partitioned by nearest node.
    pub fn chain_curve(c: &Chain, spacing: f64) -> CurveSkeleton {
        let total = c.hinges.len() as f64 * c.len;
        let n = (total / spacing).round() as usize + 1;
        let nodes: Vec<V3> = (0..n)
            .map(|k| V3::new(k as f64 * spacing, 0.0, 0.0))
            .collect();
        let edges = (0..n - 1).map(|k| [k as u32, k as u32 + 1]).collect();
        let vertex_node = c
            .rest
            .iter()
            .map(|u| ((u.x / spacing).round() as usize).min(n - 1) as u32)
            .collect();
        CurveSkeleton {
            nodes,
            edges,
            vertex_node,
        }
    }
}

fn no_cancel() -> Result<(), NodeError> {
    Ok(())
}

#[test]
fn per_frame_kabsch_recovers_every_bone() {
    let c = chain(3, 120, 8, 0.9);
    let m = cluster_transforms(&c.rest, &c.frames, &c.segment, 3, "test").unwrap();
    for (t, f) in m.iter().enumerate() {
        for (b, rt) in f.iter().enumerate() {
            let truth = c.transforms[t][b];
            assert!((rt.r - truth.r).norm() < 1e-9, "frame {t} bone {b}");
            assert!((rt.t - truth.t).norm() < 1e-9);
        }
    }
}

#[test]
fn simplex_qp_matches_known_solutions() {
    // Unconstrained optimum inside the simplex.
    let q = DMatrix::from_row_slice(2, 2, &[2.0, 0.0, 0.0, 2.0]);
    let c = DVector::from_vec(vec![0.6 * 2.0, 0.4 * 2.0]);
    let x = simplex_qp(&q, &c, &DVector::from_vec(vec![0.5, 0.5]));
    assert!((x[0] - 0.6).abs() < 1e-12 && (x[1] - 0.4).abs() < 1e-12);
    // Optimum outside: target (1.5, -0.5, 0) → projection onto the simplex is (1, 0, 0).
    let q = DMatrix::identity(3, 3);
    let c = DVector::from_vec(vec![1.5, -0.5, 0.0]);
    let x = simplex_qp(&q, &c, &DVector::from_vec(vec![0.0, 0.0, 1.0]));
    assert!(
        (x[0] - 1.0).abs() < 1e-12 && x[1].abs() < 1e-12 && x[2].abs() < 1e-12,
        "{x}"
    );
}

/// The transforms block written the direct way (Dem Bones' sweep): every bone's Kabsch sums are taken over its
/// member vertices in every sweep, against the residual left by the other bones. The reference for
/// [`update_transforms`], which takes the same sums from frame-independent moments.
fn update_transforms_by_vertices(
    rest: &[V3],
    frames: &[Vec<V3>],
    weights: &SparseWeights,
    transforms: &mut [Vec<Rt>],
    n_bones: usize,
    opt: &SsdrOptions,
) {
    let mut members: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n_bones];
    for (i, w) in weights.iter().enumerate() {
        for &(j, x) in w {
            members[j as usize].push((i, x));
        }
    }
    let p = opt.trans_affine_norm;
    let affine: Vec<f64> = members
        .iter()
        .map(|m| {
            let s1: f64 = m.iter().map(|x| x.1).sum();
            let sp: f64 = m.iter().map(|x| x.1.powf(p)).sum();
            if sp > 0.0 {
                opt.trans_affine * s1 / sp
            } else {
                0.0
            }
        })
        .collect();
    for (m, f) in transforms.iter_mut().zip(frames) {
        let mut r: Vec<V3> = rest
            .iter()
            .zip(weights)
            .map(|(u, w)| w.iter().map(|&(j, x)| x * m[j as usize].apply(u)).sum())
            .collect();
        for _ in 0..opt.trans_iters {
            for j in 0..n_bones {
                let old = m[j];
                let (mut tl, mut tr, mut bl, mut br) = (M3::zeros(), V3::zeros(), V3::zeros(), 0.0);
                for &(i, w) in &members[j] {
                    let (u, c) = (&rest[i], affine[j] * w.powf(p));
                    let q = f[i] - r[i] + w * old.apply(u);
                    tl += w * q * u.transpose() + c * f[i] * u.transpose();
                    tr += w * q + c * f[i];
                    bl += (w * w + c) * u;
                    br += w * w + c;
                }
                if br <= 1e-300 {
                    continue;
                }
                let (a, b, c) = (tl / br, tr / br, bl / br);
                let rot =
                    crate::geom::rotation_from_covariance(&(a - b * c.transpose()).transpose());
                m[j] = Rt {
                    r: rot,
                    t: b - rot * c,
                };
                for &(i, w) in &members[j] {
                    r[i] += w * (m[j].apply(&rest[i]) - old.apply(&rest[i]));
                }
            }
        }
    }
}

#[test]
fn moment_sweeps_match_vertex_sweeps() {
    // Soft weights over three bones, noisy frames away from the origin (as a depth capture is), transforms
    // started from the identity: both forms must give the same iterates.
    let mut c = chain(3, 120, 6, 0.9);
    let truth = chain_weights(&c, 0.3);
    let shift = V3::new(0.4, -0.2, 2.5);
    c.rest.iter_mut().for_each(|u| *u += shift);
    let mut frames = skin(&c.rest, &truth, &c.transforms);
    for (t, f) in frames.iter_mut().enumerate() {
        for (i, v) in f.iter_mut().enumerate() {
            let h = ((i * 7919 + t * 104_729) % 1000) as f64 / 1000.0 - 0.5;
            *v += V3::new(h, -h * 0.7, h * 0.3) * 0.02;
        }
    }
    for opt in [
        SsdrOptions::default(),
        SsdrOptions {
            trans_affine: 0.0,
            trans_iters: 3,
            ..Default::default()
        },
    ] {
        let mut fast = vec![vec![Rt::identity(); 3]; frames.len()];
        let mut direct = fast.clone();
        update_transforms(&c.rest, &frames, &truth, &mut fast, 3, &opt);
        update_transforms_by_vertices(&c.rest, &frames, &truth, &mut direct, 3, &opt);
        let mut worst: f64 = 0.0;
        for (a, b) in fast.iter().flatten().zip(direct.iter().flatten()) {
            worst = worst.max((a.r - b.r).amax()).max((a.t - b.t).amax());
        }
        assert!(worst < 1e-9, "moment and vertex sweeps differ by {worst:e}");
        // And the sweep did something: the first frames bend, so the identity was not kept.
        let moved = fast
            .iter()
            .flatten()
            .any(|m| (m.r - M3::identity()).amax() > 1e-3);
        assert!(moved);
    }
}

#[test]
fn bone_gram_gives_the_frame_sums_of_two_bones() {
    // Four bones with different rotations and translations over five frames.
    let frames: Vec<Vec<Rt>> = (0..5)
        .map(|t| {
            (0..4)
                .map(|b| Rt {
                    r: *Rotation3::from_euler_angles(
                        0.3 * t as f64,
                        0.2 * b as f64,
                        -0.1 * (t + b) as f64,
                    )
                    .matrix(),
                    t: V3::new(b as f64, 0.5 * t as f64, 2.0 - b as f64),
                })
                .collect()
        })
        .collect();
    let g = BoneGram::new(&frames, 4);
    let u = V3::new(0.3, -1.2, 2.5);
    for a in 0..4 {
        for b in 0..4 {
            let direct: f64 = frames
                .iter()
                .map(|f| f[a].apply(&u).dot(&f[b].apply(&u)))
                .sum();
            let fast = g.get(a, b).quadratic(&u);
            assert!(
                (direct - fast).abs() < 1e-12 * direct.abs().max(1.0),
                "({a}, {b}): {direct} vs {fast}"
            );
        }
    }
}

#[test]
fn chebyshev_smoothing_matches_the_direct_solve() {
    // A ring of 24 vertices with chords, symmetric edge weights, row-normalised: P = D⁻¹W.
    let n = 24;
    let mut w_sym = DMatrix::<f64>::zeros(n, n);
    for i in 0..n {
        for d in [1, 5] {
            let j = (i + d) % n;
            let x = 0.5 + ((i * 7 + d * 3) % 5) as f64;
            w_sym[(i, j)] = x;
            w_sym[(j, i)] = x;
        }
    }
    let lap: Vec<Vec<(u32, f64)>> = w_sym
        .row_iter()
        .map(|row| {
            let s: f64 = row.sum();
            (0..n)
                .filter(|&j| row[j] > 0.0)
                .map(|j| (j as u32, row[j] / s))
                .collect()
        })
        .collect();
    // Three bones; each vertex starts on one bone, so the smoothed weights spread along the ring.
    let weights: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            let mut r = vec![0.0; 3];
            r[i * 3 / n] = 1.0;
            r
        })
        .collect();
    for step in [1.0, 4.0] {
        let mut a = DMatrix::<f64>::identity(n, n) * (1.0 + step);
        for (i, row) in lap.iter().enumerate() {
            for &(j, p) in row {
                a[(i, j as usize)] -= step * p;
            }
        }
        let rhs = DMatrix::from_fn(n, 3, |i, b| weights[i][b]);
        let exact = a.lu().solve(&rhs).unwrap();
        let got = smooth_dense(&weights, &lap, step);
        let mut worst: f64 = 0.0;
        for i in 0..n {
            for b in 0..3 {
                worst = worst.max((got[i][b] - exact[(i, b)]).abs());
            }
        }
        assert!(worst < 1e-4, "step {step}: worst error {worst}");
        // The smoothing did something: a vertex next to a boundary between bones is mixed.
        assert!(got[0][2] > 0.01, "step {step}: {:?}", got[0]);
    }
}

#[test]
fn ssdr_recovers_known_lbs_weights() {
    let mut c = chain(3, 150, 10, 0.8);
    let truth = chain_weights(&c, 0.25);
    c.frames = skin(&c.rest, &truth, &c.transforms);
    // Start from hard labels and the per-cluster Kabsch fits.
    let hard: SparseWeights = c.segment.iter().map(|&g| vec![(g, 1.0)]).collect();
    let m0 = cluster_transforms(&c.rest, &c.frames, &c.segment, 3, "test").unwrap();
    let e0 = sequence_rmse(&reconstruct(&c.rest, &hard, &m0), &c.frames);
    let fused = reconstruction_rmse(&c.rest, &hard, &m0, &c.frames);
    assert!(
        e0 > 1e-3 && (fused - e0).abs() < 1e-12 * e0,
        "{fused} vs {e0}"
    );
    let bones = [[0u32, 1], [1, 2], [2, 3]];
    let nb = bone_neighbours(&bones);
    let run = |opt: &SsdrOptions| {
        let r = ssdr(
            &c.rest,
            &c.frames,
            hard.clone(),
            m0.clone(),
            3,
            Some(&nb),
            opt,
            &no_cancel,
        )
        .unwrap();
        let mean: f64 = r
            .weights
            .iter()
            .zip(&truth)
            .map(|(w, t)| (w[0].1 - t[0].1).abs())
            .sum::<f64>()
            / truth.len() as f64;
        let mut worst: f64 = 0.0;
        for (w, t) in r.weights.iter().zip(&truth) {
            assert!(w.len() <= 4);
            for b in 0..3u32 {
                let x = w.iter().find(|x| x.0 == b).map_or(0.0, |x| x.1);
                let y = t.iter().find(|x| x.0 == b).map_or(0.0, |x| x.1);
                worst = worst.max((x - y).abs());
            }
        }
        (*r.rmse.last().unwrap(), mean, worst)
    };
    // Pure LBS objective (no translation-affinity prior): converges to the true weights.
    let exact = SsdrOptions {
        iterations: 30,
        tolerance: 0.0,
        trans_affine: 0.0,
        ..Default::default()
    };
    let (e, mean, worst) = run(&exact);
    assert!(e < 1e-4 && e < 0.02 * e0, "rmse {e0} → {e}");
    assert!(
        mean < 0.005 && worst < 0.1,
        "weight errors mean {mean} worst {worst}"
    );
    // Defaults (Dem Bones' affinity prior biases slightly toward rigid cores).
    let (e, mean, worst) = run(&SsdrOptions::default());
    assert!(e < 1.5e-3 && e < 0.2 * e0, "rmse {e0} → {e}");
    assert!(
        mean < 0.02 && worst < 0.25,
        "weight errors mean {mean} worst {worst}"
    );
}

#[test]
fn knn_graph_joins_components() {
    let mut pts: Vec<V3> = (0..30)
        .map(|i| V3::new(i as f64 * 0.01, 0.0, 0.0))
        .collect();
    pts.extend((0..30).map(|i| V3::new(5.0 + i as f64 * 0.01, 0.0, 0.0)));
    pts.extend((0..30).map(|i| V3::new(0.0, 9.0 + i as f64 * 0.01, 0.0)));
    let adj = knn_graph(&pts, 4).unwrap();
    assert_eq!(graph_components(&adj).1, 1);
}

#[test]
fn refine_keeps_topology_and_gives_valid_skeleton() {
    let mut c = chain(2, 150, 12, 0.9);
    let truth = chain_weights(&c, 0.2);
    c.frames = skin(&c.rest, &truth, &c.transforms);
    let hard: SparseWeights = c.segment.iter().map(|&g| vec![(g, 1.0)]).collect();
    let skel = MotionSkeleton {
        joints: vec![V3::zeros(), c.hinges[0], c.hinges[1]],
        parents: vec![None, Some(0), Some(1)],
        bones: vec![[0, 1], [1, 2]],
        weights: hard,
        rest_vertices: c.rest.clone(),
        ..Default::default()
    };
    let traj = trajectory(c.frames.clone());
    let (out, hist) =
        refine_skeleton(&skel, &traj, None, &SsdrOptions::default(), 16, &no_cancel).unwrap();
    validate_skeleton(&out).unwrap();
    assert!(hist.last().unwrap() < &(0.5 * hist[0]), "{hist:?}");
    // Hinge joint follows the true hinge within a few percent of the segment length.
    for (t, f) in out.joint_positions.iter().enumerate() {
        let truth = c.transforms[t][0].apply(&c.hinges[0]);
        assert!(
            (f[1] - truth).norm() < 0.06,
            "frame {t}: {:?} vs {truth:?}",
            f[1]
        );
    }
}

#[test]
fn errors_on_bad_input() {
    let c = chain(2, 50, 3, 0.5);
    let skel = MotionSkeleton {
        joints: vec![V3::zeros(), c.hinges[0], c.hinges[1]],
        parents: vec![None, Some(0), Some(1)],
        bones: vec![[0, 1], [1, 2]],
        weights: c.segment.iter().map(|&g| vec![(g, 1.0)]).collect(),
        rest_vertices: c.rest.clone(),
        ..Default::default()
    };
    let opt = SsdrOptions::default();
    let empty = trajectory(vec![]);
    assert!(refine_skeleton(&skel, &empty, None, &opt, 8, &no_cancel).is_err());
    let short = trajectory(vec![c.rest[..10].to_vec()]);
    assert!(refine_skeleton(&skel, &short, None, &opt, 8, &no_cancel).is_err());
    let mut nan = c.frames.clone();
    nan[1][3].x = f64::NAN;
    assert!(refine_skeleton(&skel, &trajectory(nan), None, &opt, 8, &no_cancel).is_err());
}

#[test]
fn node_cooks() {
    let c = chain(2, 60, 4, 0.5);
    let skel = MotionSkeleton {
        joints: vec![V3::zeros(), c.hinges[0], c.hinges[1]],
        parents: vec![None, Some(0), Some(1)],
        bones: vec![[0, 1], [1, 2]],
        weights: c.segment.iter().map(|&g| vec![(g, 1.0)]).collect(),
        rest_vertices: c.rest.clone(),
        ..Default::default()
    };
    let mut m = std::collections::BTreeMap::new();
    m.insert(
        "skeleton".to_string(),
        t4d_runtime::Value::encode(skel).unwrap().0,
    );
    m.insert(
        "trajectory".to_string(),
        t4d_runtime::Value::encode(trajectory(c.frames.clone()))
            .unwrap()
            .0,
    );
    let ctx = CookCtx::standalone("ssdr", Default::default());
    assert!(Ssdr.cook(&ctx, &Inputs::from_values(m)).is_ok());
}

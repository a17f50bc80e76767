//! Diagnostic (ignored): where the self-transfer error is lost in the downstream chain (issue 12).
//! Evaluates an eval graph (default `graphs/eval_oracle.ron`) with its disk cache and prints RE ratios (RE over
//! the frozen-frame-0 floor, as `Evaluate`) of:
//!   1. the SSDR motion skeleton's own LBS reconstruction of the source trajectory;
//!   2. "nearest": every target vertex moved by the SSDR LBS transform of its nearest source rest vertex
//!      (the skeleton's motion without Embed/Retarget, identity frame);
//!   3. "rigid": every target vertex moved by the rigid transforms of the source bones its rig joints stand for
//!      (Embed's joint mapping + bone heat weights, no hierarchy, identity frame);
//!   4. Retarget as configured, and with frame = identity / bone_twist = false.
//!
//! With `ORACLE=1` it also prints quantiles of the per-vertex tracking error (against a TrueTrajectory it adds
//! to the graph), and `GAP` (default 0.02) sets how near a captured vertex a target vertex must be to count as
//! seen in step 2's split.
//!
//!   GRAPH=graphs/eval_oracle.ron SETS='render.azimuth_deg=90;render.elevation_deg=10' TRAJ=oracle \
//!   cargo test --release -p t4d-tests --test chain_diag -- --ignored --nocapture

// Test helpers panic on a failure, as the tests that call them do (clippy's allow-unwrap-in-tests covers only
// the #[test] functions themselves).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use t4d_nodes::geom;
use t4d_nodes::retarget::{self, FrameAlign, RetargetOptions};
use t4d_nodes::types::{Animation, MeshSequence, MotionSkeleton, Rig, Trajectory, V3};

fn ratio(pred: &[Vec<V3>], truth: &[Vec<V3>], s: f64) -> (f64, f64) {
    let n = pred.len().min(truth.len());
    let (mut e, mut f) = (0.0, 0.0);
    for t in 0..n {
        e += (s * geom::rms(&pred[t], &truth[t])).powi(2);
        f += (s * geom::rms(&truth[0], &truth[t])).powi(2);
    }
    ((e / n as f64).sqrt(), (e / f.max(1e-300)).sqrt())
}

/// What the chain produced: the graph's outputs, the error scale `s` (2 / the truth's diagonal) and the render's
/// world frame: (model − cc) / dd over the clip (object_size_m = 1).
struct Chain {
    anim: Animation,
    skel: MotionSkeleton,
    rig: Rig,
    truth: MeshSequence,
    traj: Trajectory,
    s: f64,
    nf: usize,
    cc: V3,
    dd: f64,
}

impl Chain {
    fn to_s(&self, p: &V3) -> V3 {
        (p - self.cc) / self.dd
    }
    fn to_t(&self, x: V3) -> V3 {
        x * self.dd + self.cc
    }
    /// The SSDR LBS of source vertex i (rest `u`) at frame t.
    fn lbs(&self, t: usize, i: usize, u: &V3) -> V3 {
        let skel = &self.skel;
        skel.weights[i]
            .iter()
            .map(|&(b, w)| {
                w * {
                    let m = &skel.bone_transforms[t][b as usize];
                    m.rotation * u + m.translation.vector
                }
            })
            .sum()
    }
}

#[test]
#[ignore]
fn chain_decomposition() {
    let traj_node = std::env::var("TRAJ").unwrap_or_else(|_| "oracle".into());
    let (g, ev, c) = evaluate_chain(&traj_node);
    if std::env::var("ORACLE").is_ok() {
        print_tracking_error(&g, &ev, &c.traj);
    }
    let recon = ssdr_reconstruction(&c);
    let (nearest, near) = nearest_source(&c);
    seen_split(&c, &nearest, &near, &recon);
    let jb = rigid_via_rig(&c, &nearest, &near);
    retarget_variants(&c);
    heads_vs_bones(&c, &jb);
    pivots(&c);
    root_motion_error(&c, &jb);
}

/// Evaluate the graph (`GRAPH`, default `graphs/eval_oracle.ron`) up to the retarget, the tracker `traj_node`.
fn evaluate_chain(traj_node: &str) -> (t4d_runtime::Graph, t4d_runtime::Evaluator, Chain) {
    let (g, ev) = t4d_tests::diag_graph("graphs/eval_oracle.ron");
    let targets: Vec<String> = ["retarget", "skeleton", "embed", "target", traj_node]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let r = ev.evaluate(&g, &targets).unwrap_or_else(|e| panic!("{e}"));
    for (id, n) in &r.nodes {
        assert!(n.status.ok(), "node `{id}`: {:?}", n.status);
    }
    let anim = ev
        .value(&r, "retarget", "animation")
        .unwrap_or_else(|e| panic!("{e}"))
        .get::<Animation>()
        .cloned()
        .expect("the output's type");
    let skel = ev
        .value(&r, "skeleton", "skeleton")
        .unwrap_or_else(|e| panic!("{e}"))
        .get::<MotionSkeleton>()
        .cloned()
        .expect("the output's type");
    let rig = ev
        .value(&r, "embed", "rig")
        .unwrap_or_else(|e| panic!("{e}"))
        .get::<Rig>()
        .cloned()
        .expect("the output's type");
    let truth = ev
        .value(&r, "target", "sequence")
        .unwrap_or_else(|e| panic!("{e}"))
        .get::<MeshSequence>()
        .cloned()
        .expect("the output's type");
    let traj = ev
        .value(&r, traj_node, "trajectory")
        .unwrap_or_else(|e| panic!("{e}"))
        .get::<Trajectory>()
        .cloned()
        .expect("the output's type");
    let s = 2.0 / geom::bbox_diagonal(&truth.frames[0]);
    let nf = skel.frames().min(truth.frames.len());
    // The render's world frame: (model − c) / diag over the clip (object_size_m = 1).
    let all: Vec<V3> = truth.frames.iter().flatten().copied().collect();
    let (lo, hi) = geom::bbox(&all).unwrap();
    let (cc, dd) = ((lo + hi) / 2.0, geom::bbox_diagonal(&all));
    let c = Chain {
        anim,
        skel,
        rig,
        truth,
        traj,
        s,
        nf,
        cc,
        dd,
    };
    (g, ev, c)
}

/// Step 0: per-vertex tracking error against the render's truth (a TrueTrajectory node added beside the tracker).
fn print_tracking_error(g: &t4d_runtime::Graph, ev: &t4d_runtime::Evaluator, traj: &Trajectory) {
    // Per-vertex tracking error against the render's truth (a TrueTrajectory node added beside the
    // tracker), in % of the capture's diagonal: the mean hides lost limbs, the upper quantiles show them.
    let mut g2 = g.clone();
    g2.nodes.insert(
        "chain_diag_truth".into(),
        t4d_runtime::graph::NodeDecl {
            type_name: "TrueTrajectory".into(),
            params: Default::default(),
            bypass: false,
        },
    );
    for (from, to) in [
        ("backproject.mesh", "chain_diag_truth.mesh"),
        ("render.video", "chain_diag_truth.video"),
        ("source.sequence", "chain_diag_truth.truth"),
    ] {
        g2.wires.push(t4d_runtime::graph::Wire {
            from: t4d_runtime::graph::PortRef::parse(from).unwrap(),
            to: t4d_runtime::graph::PortRef::parse(to).unwrap(),
        });
    }
    let r2 = ev
        .evaluate(&g2, &["chain_diag_truth".to_string()])
        .unwrap_or_else(|e| panic!("{e}"));
    let orc = r2
        .output("chain_diag_truth", "trajectory")
        .and_then(|v| v.get::<Trajectory>())
        .cloned()
        .unwrap();
    let d = geom::bbox_diagonal(&orc.positions[0]);
    let mut all = Vec::new();
    for t in 0..orc.positions.len().min(traj.positions.len()) {
        let mut e: Vec<f64> = orc.positions[t]
            .iter()
            .zip(&traj.positions[t])
            .map(|(a, b)| 100.0 * (a - b).norm() / d)
            .collect();
        e.sort_by(f64::total_cmp);
        let q = |f: f64| e[((e.len() - 1) as f64 * f) as usize];
        if t % 5 == 0 {
            println!(
                "   tracking frame {t}: mean {:.2} p50 {:.2} p90 {:.2} p99 {:.2} % of the diagonal",
                e.iter().sum::<f64>() / e.len() as f64,
                q(0.5),
                q(0.9),
                q(0.99)
            );
        }
        all.extend(e);
    }
    all.sort_by(f64::total_cmp);
    let q = |f: f64| all[((all.len() - 1) as f64 * f) as usize];
    println!(
        "0. tracking over all frames: p50 {:.2} p90 {:.2} p95 {:.2} p99 {:.2} %",
        q(0.5),
        q(0.9),
        q(0.95),
        q(0.99)
    );
}

/// Step 1: SSDR reconstruction of the source trajectory.
fn ssdr_reconstruction(c: &Chain) -> Vec<Vec<V3>> {
    let (skel, traj) = (&c.skel, &c.traj);
    let (s, nf) = (c.s, c.nf);
    // 1. SSDR reconstruction of the source trajectory.
    let lbs = |t: usize, i: usize, u: &V3| c.lbs(t, i, u);
    let recon: Vec<Vec<V3>> = (0..nf)
        .map(|t| {
            skel.rest_vertices
                .iter()
                .enumerate()
                .map(|(i, u)| lbs(t, i, u))
                .collect()
        })
        .collect();
    let (re, rr) = ratio(&recon, &traj.positions[..nf], s);
    println!(
        "1. SSDR LBS vs trajectory:   RE {re:.4}  ratio {rr:.3}   ({} bones, {} joints)",
        skel.bones.len(),
        skel.joints.len()
    );

    recon
}

/// Step 2: nearest source vertex transfer: per target vertex its nearest source rest vertex, and the target moved by
/// their LBS.
fn nearest_source(c: &Chain) -> (Vec<usize>, Vec<Vec<V3>>) {
    let (skel, truth) = (&c.skel, &c.truth);
    let (s, nf) = (c.s, c.nf);
    let lbs = |t: usize, i: usize, u: &V3| c.lbs(t, i, u);
    // 2. nearest source vertex transfer.
    let tgt0: Vec<V3> = truth.frames[0].iter().map(|p| c.to_s(p)).collect();
    let tgt0 = &tgt0;
    let nearest: Vec<usize> = tgt0
        .iter()
        .map(|p| {
            (0..skel.rest_vertices.len())
                .min_by(|&a, &b| {
                    (skel.rest_vertices[a] - p)
                        .norm_squared()
                        .total_cmp(&(skel.rest_vertices[b] - p).norm_squared())
                })
                .unwrap()
        })
        .collect();
    let near: Vec<Vec<V3>> = (0..nf)
        .map(|t| {
            tgt0.iter()
                .zip(&nearest)
                .map(|(p, &i)| c.to_t(lbs(t, i, p)))
                .collect()
        })
        .collect();
    let (re, rr) = ratio(&near, &truth.frames[..nf], s);
    println!("2. nearest-source LBS:       RE {re:.4}  ratio {rr:.3}");
    (nearest, near)
}

fn seen_split(c: &Chain, nearest: &[usize], near: &[Vec<V3>], recon: &[Vec<V3>]) {
    let (anim, skel, truth, traj) = (&c.anim, &c.skel, &c.truth, &c.traj);
    let (s, nf) = (c.s, c.nf);
    let tgt0: Vec<V3> = truth.frames[0].iter().map(|p| c.to_s(p)).collect();
    let tgt0 = &tgt0;
    // 2b. The same split by whether the target vertex was seen (its nearest captured rest vertex within
    //     `gap` of it): the seen part's error, and the hidden part moved like its nearest source vertex, kept
    //     static, or moved rigidly with the root's bones.
    let gap = std::env::var("GAP")
        .ok()
        .and_then(|g| g.parse().ok())
        .unwrap_or(0.02);
    let seen: Vec<bool> = tgt0
        .iter()
        .zip(nearest)
        .map(|(p, &i)| (skel.rest_vertices[i] - p).norm() < gap)
        .collect();
    let root_bones: Vec<usize> = (0..skel.bones.len())
        .filter(|&b| skel.parents[skel.bones[b][0] as usize].is_none())
        .collect();
    let root_motion = |t: usize, p: &V3| -> V3 {
        root_bones
            .iter()
            .map(|&b| {
                let m = &skel.bone_transforms[t][b];
                m.rotation * p + m.translation.vector
            })
            .sum::<V3>()
            / root_bones.len().max(1) as f64
    };
    let sub_rms = |pred: &dyn Fn(usize, usize) -> V3, keep: bool| -> f64 {
        let (mut e, mut n) = (0.0, 0usize);
        for t in 0..nf {
            #[allow(clippy::needless_range_loop)]
            // i indexes seen, the prediction and truth.frames together
            for i in 0..tgt0.len() {
                if seen[i] == keep {
                    e += (s * (pred(t, i) - truth.frames[t][i])).norm_squared();
                    n += 1;
                }
            }
        }
        (e / n.max(1) as f64).sqrt()
    };
    let nearest_pred = |t: usize, i: usize| near[t][i];
    let static_pred = |_t: usize, i: usize| truth.frames[0][i];
    let traj_pred = |t: usize, i: usize| {
        let j = nearest[i];
        c.to_t(tgt0[i] + traj.positions[t][j] - traj.positions[0][j])
    };
    let true_src = |t: usize, i: usize| {
        // the captured vertex's own error: trajectory vs the SSDR reconstruction
        c.to_t(tgt0[i] + recon[t][nearest[i]] - recon[0][nearest[i]])
    };
    for t in (0..nf).step_by(5) {
        let (mut e, mut n, mut worst) = (0.0, 0usize, (0.0f64, 0usize));
        #[allow(clippy::needless_range_loop)]
        // i indexes seen, the prediction and truth.frames together
        for i in 0..tgt0.len() {
            if seen[i] {
                let d = (s * (traj_pred(t, i) - truth.frames[t][i])).norm();
                e += d * d;
                n += 1;
                if d > worst.0 {
                    worst = (d, i);
                }
            }
        }
        println!(
            "   frame {t}: seen RMS (trajectory) {:.4}, worst {:.4} at target vertex {}",
            (e / n.max(1) as f64).sqrt(),
            worst.0,
            worst.1
        );
    }
    println!(
        "2a. seen RMS, moved by the nearest captured vertex's trajectory {:.4}, by its SSDR reconstruction {:.4}; hidden: trajectory {:.4}",
        sub_rms(&traj_pred, true),
        sub_rms(&true_src, true),
        sub_rms(&traj_pred, false)
    );
    let root_pred = |t: usize, i: usize| c.to_t(root_motion(t, &tgt0[i]));
    println!(
        "2b. seen {} / hidden {} target vertices (gap {gap}): seen RMS nearest {:.4} static {:.4}; hidden RMS nearest {:.4} static {:.4} root {:.4}",
        seen.iter().filter(|&&x| x).count(),
        seen.iter().filter(|&&x| !x).count(),
        sub_rms(&nearest_pred, true),
        sub_rms(&static_pred, true),
        sub_rms(&nearest_pred, false),
        sub_rms(&static_pred, false),
        sub_rms(&root_pred, false),
    );
    let anim_pred = |t: usize, i: usize| anim.vertices[t][i];
    println!(
        "2d. the result (Retarget): seen RMS {:.4}, hidden RMS {:.4}",
        sub_rms(&anim_pred, true),
        sub_rms(&anim_pred, false)
    );
    for (name, hidden) in [("static", 0), ("root", 1)] {
        let mixed: Vec<Vec<V3>> = (0..nf)
            .map(|t| {
                (0..tgt0.len())
                    .map(|i| match (seen[i], hidden) {
                        (true, _) => near[t][i],
                        (false, 0) => truth.frames[0][i],
                        _ => c.to_t(root_motion(t, &tgt0[i])),
                    })
                    .collect()
            })
            .collect();
        let (re, rr) = ratio(&mixed, &truth.frames[..nf], s);
        println!("2c. seen nearest, hidden {name}: RE {re:.4}  ratio {rr:.3}");
    }
}

/// Step 3: rigid transforms through the rig mapping; returns each rig joint's source bone.
fn rigid_via_rig(c: &Chain, nearest: &[usize], near: &[Vec<V3>]) -> Vec<Option<usize>> {
    let (skel, rig, truth) = (&c.skel, &c.rig, &c.truth);
    let (s, nf) = (c.s, c.nf);
    // 3. rigid transforms through the rig mapping.
    let bone_of = |j: usize| -> Option<usize> {
        let c = rig.source_joint[j] as usize;
        match rig.parents[j] {
            None => skel.bones.iter().position(|b| b[0] as usize == c),
            Some(p) => {
                let a = rig.source_joint[p as usize] as usize;
                skel.bones
                    .iter()
                    .position(|b| b[0] as usize == a && b[1] as usize == c)
                    .or_else(|| skel.bones.iter().position(|b| b[1] as usize == c))
            }
        }
    };
    let jb: Vec<Option<usize>> = (0..rig.joints.len()).map(bone_of).collect();
    let rigid: Vec<Vec<V3>> = (0..nf)
        .map(|t| {
            rig.mesh
                .positions
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let p = &c.to_s(p);
                    c.to_t(
                        rig.weights[i]
                            .iter()
                            .map(|&(j, w)| match jb[j as usize] {
                                Some(b) => {
                                    w * {
                                        let m = &skel.bone_transforms[t][b];
                                        m.rotation * p + m.translation.vector
                                    }
                                }
                                None => w * p,
                            })
                            .sum(),
                    )
                })
                .collect()
        })
        .collect();
    let (re, rr) = ratio(&rigid, &truth.frames[..nf], s);
    // per dominant rig joint: count, RMS error of rigid and nearest; the nearest source vertex's dominant bone.
    let nj = rig.joints.len();
    let mut acc = vec![
        (
            0usize,
            0.0f64,
            0.0f64,
            std::collections::BTreeMap::<u32, usize>::new()
        );
        nj
    ];
    for i in 0..rig.mesh.positions.len() {
        let Some(&(j, _)) = rig.weights[i].iter().max_by(|a, b| a.1.total_cmp(&b.1)) else {
            continue;
        };
        let e = &mut acc[j as usize];
        e.0 += 1;
        for t in 0..nf {
            e.1 += (s * (rigid[t][i] - truth.frames[t][i]).norm()).powi(2) / nf as f64;
            e.2 += (s * (near[t][i] - truth.frames[t][i]).norm()).powi(2) / nf as f64;
        }
        if let Some(&(b, _)) = skel.weights[nearest[i]]
            .iter()
            .max_by(|a, b| a.1.total_cmp(&b.1))
        {
            *e.3.entry(b).or_default() += 1;
        }
    }
    for (j, e) in acc.iter().enumerate() {
        let top: Vec<_> = {
            let mut v: Vec<_> = e.3.iter().map(|(b, n)| (*n, *b)).collect();
            v.sort();
            v.reverse();
            v.truncate(3);
            v
        };
        println!(
            "   joint {j}: {} verts, rigid {:.3} nearest {:.3}, nearest's bones (count, bone) {:?}",
            e.0,
            (e.1 / e.0.max(1) as f64).sqrt(),
            (e.2 / e.0.max(1) as f64).sqrt(),
            top
        );
    }
    println!("   skel bones {:?} parents {:?}", skel.bones, skel.parents);
    println!(
        "3. rigid via rig mapping:    RE {re:.4}  ratio {rr:.3}  (unmapped joints: {})",
        jb.iter().filter(|b| b.is_none()).count()
    );

    jb
}

/// Step 4: retarget variants.
fn retarget_variants(c: &Chain) {
    let (anim, skel, rig, truth) = (&c.anim, &c.skel, &c.rig, &c.truth);
    let (s, nf) = (c.s, c.nf);
    // 4. Retarget variants.
    let (re, rr) = ratio(&anim.vertices, &truth.frames[..nf], s);
    println!("4. retarget (graph):         RE {re:.4}  ratio {rr:.3}");
    let rest = &skel.joint_positions[0];
    let a = retarget::fit_frame(rig, rest);
    println!(
        "   fit frame angle {:.2}°, size ratio {:.3}, embedded {}/{}",
        a.angle().to_degrees(),
        retarget::size_ratio(rig, rest),
        rig.embedded.iter().filter(|&&e| e).count(),
        rig.embedded.len()
    );
    for (name, opts) in [
        (
            "identity",
            RetargetOptions {
                frame: FrameAlign::Identity,
                ..Default::default()
            },
        ),
        (
            "no twist",
            RetargetOptions {
                bone_twist: false,
                ..Default::default()
            },
        ),
        ("fit", RetargetOptions::default()),
        (
            "root bones",
            RetargetOptions {
                root_from_bones: true,
                ..Default::default()
            },
        ),
        (
            "rootb notw",
            RetargetOptions {
                root_from_bones: true,
                bone_twist: false,
                ..Default::default()
            },
        ),
    ] {
        let an = retarget::retarget(rig, skel, &opts).unwrap();
        let (re, rr) = ratio(&an.vertices, &truth.frames[..nf], s);
        println!("   {name:9}                 RE {re:.4}  ratio {rr:.3}");
    }
}

fn heads_vs_bones(c: &Chain, jb: &[Option<usize>]) {
    let (anim, skel, rig) = (&c.anim, &c.skel, &c.rig);
    let (s, nf) = (c.s, c.nf);
    // Per rig joint: FK head position vs the head moved by the joint's own source bone (stage 3).
    #[allow(clippy::needless_range_loop)] // j indexes jb, rig.parents and rig.joints together
    for j in 0..rig.joints.len() {
        let Some(b) = jb[j] else { continue };
        let h = match rig.parents[j] {
            Some(p) => rig.joints[p as usize],
            None => rig.joints[j],
        };
        let mut e = 0.0;
        let mut er = 0.0;
        for t in 0..nf {
            let m = &skel.bone_transforms[t][b];
            let rigid_h = c.to_t(m.rotation * c.to_s(&h) + m.translation.vector);
            let fk_h = match rig.parents[j] {
                Some(p) => anim.joint_positions[t][p as usize],
                None => anim.joint_positions[t][j] - (rig.joints[j] - h),
            };
            e += (s * (rigid_h - fk_h).norm()).powi(2);
            // rotation difference: FK global rotation vs bone rotation
            let _ = &mut er;
        }
        let mut et = 0.0;
        let mut ang: f64 = 0.0;
        for t in 0..nf {
            let m = &skel.bone_transforms[t][b];
            let rigid_t = c.to_t(m.rotation * c.to_s(&rig.joints[j]) + m.translation.vector);
            et += (s * (rigid_t - anim.joint_positions[t][j]).norm()).powi(2);
            ang = ang.max(m.rotation.angle().to_degrees());
        }
        let hl = match rig.parents[j] {
            Some(p) => s * (rig.joints[j] - rig.joints[p as usize]).norm(),
            None => 0.0,
        };
        println!("   head {j}: FK vs own bone RMS {:.4}, tail {:.4}, bone len {hl:.3}, max angle {ang:.0}°, bone verts {}", (e / nf as f64).sqrt(), (et / nf as f64).sqrt(), skel.weights.iter().filter(|w| w.iter().any(|&(bb, x)| bb as usize == b && x > 0.5)).count());
    }
}

/// Pivots: the source rest joints, and fitted to the bone motions.
fn pivots(c: &Chain) {
    let (skel, rig, truth) = (&c.skel, &c.rig, &c.truth);
    let (s, nf) = (c.s, c.nf);
    let rest = &skel.joint_positions[0];
    let dd = c.dd;
    // Pivots: the rig's joints replaced by the source rest joints (render frame → target frame).
    let mut rig2 = rig.clone();
    for j in 0..rig2.joints.len() {
        rig2.joints[j] = c.to_t(rest[rig.source_joint[j] as usize]);
    }
    let an = retarget::retarget(&rig2, skel, &RetargetOptions::default()).unwrap();
    let (re, rr) = ratio(&an.vertices, &truth.frames[..nf], s);
    println!("   source pivots             RE {re:.4}  ratio {rr:.3}");
    // Pivots fitted to the bone motions: each source joint at the point its parent bone and child bones move
    // alike (least squares over frames, weak pull to the rest joint).
    let nsj = skel.joints.len();
    let mut centers = rest.clone();
    for c in 0..nsj {
        let parent_b = skel.bones.iter().position(|b| b[1] as usize == c);
        let kids: Vec<usize> = (0..skel.bones.len())
            .filter(|&b| skel.bones[b][0] as usize == c)
            .collect();
        let mut pairs: Vec<(usize, usize)> = Vec::new();
        if let Some(pb) = parent_b {
            for &k in &kids {
                pairs.push((pb, k));
            }
        }
        if pairs.is_empty() {
            continue;
        }
        let lam: f64 = std::env::var("LAM")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(1e-4)
            * nf as f64;
        let mut a = t4d_nodes::types::M3::identity() * lam;
        let mut rhs = rest[c] * lam;
        for t in 0..nf {
            for &(p, k) in &pairs {
                let mp = &skel.bone_transforms[t][p];
                let mk = &skel.bone_transforms[t][k];
                let dr = mp.rotation.to_rotation_matrix().matrix()
                    - mk.rotation.to_rotation_matrix().matrix();
                let dt = mp.translation.vector - mk.translation.vector;
                a += dr.transpose() * dr;
                rhs -= dr.transpose() * dt;
            }
        }
        if let Some(x) = a.lu().solve(&rhs) {
            centers[c] = x;
        }
    }
    for c in 0..nsj {
        println!(
            "   pivot {c}: moved {:.4}",
            s * dd * (centers[c] - rest[c]).norm()
        );
    }
    let mut rig3 = rig.clone();
    for j in 0..rig3.joints.len() {
        rig3.joints[j] = c.to_t(centers[rig.source_joint[j] as usize]);
    }
    for (name, r, o) in [
        (
            "rig pivots, pure Q",
            rig,
            RetargetOptions {
                joint_swing: false,
                root_from_bones: true,
                ..Default::default()
            },
        ),
        ("fitted pivots", &rig3, RetargetOptions::default()),
        (
            "rig dirs",
            rig,
            RetargetOptions {
                rig_directions: true,
                ..Default::default()
            },
        ),
        (
            "rig dirs, rootb",
            rig,
            RetargetOptions {
                rig_directions: true,
                root_from_bones: true,
                ..Default::default()
            },
        ),
        (
            "fitted, pure Q, rootb",
            &rig3,
            RetargetOptions {
                joint_swing: false,
                root_from_bones: true,
                ..Default::default()
            },
        ),
        (
            "src pivots, pure Q, rootb",
            &rig2,
            RetargetOptions {
                joint_swing: false,
                root_from_bones: true,
                ..Default::default()
            },
        ),
    ] {
        let an = retarget::retarget(r, skel, &o).unwrap();
        let (re, rr) = ratio(&an.vertices, &truth.frames[..nf], s);
        println!("   {name:26} RE {re:.4}  ratio {rr:.3}");
    }
}

fn root_motion_error(c: &Chain, jb: &[Option<usize>]) {
    let (anim, skel, rig, truth) = (&c.anim, &c.skel, &c.rig, &c.truth);
    let (s, nf) = (c.s, c.nf);
    let rest = &skel.joint_positions[0];
    // Root motion: truth centroid vs animation centroid.
    let centroid = |f: &[V3]| f.iter().sum::<V3>() / f.len() as f64;
    let mut dc = 0.0;
    for t in 0..nf {
        let e = (centroid(&anim.vertices[t]) - centroid(&anim.vertices[0]))
            - (centroid(&truth.frames[t]) - centroid(&truth.frames[0]));
        dc += (s * e.norm()).powi(2);
    }
    println!(
        "   centroid-motion error RMS {:.4}",
        (dc / nf as f64).sqrt()
    );
    #[allow(clippy::needless_range_loop)]
    // j indexes rig.source_joint, rig.parents, jb and rig.joints together
    for j in 0..rig.joints.len() {
        let sj = rig.source_joint[j] as usize;
        println!(
            "   rig {j} parent {:?} src {sj} bone {:?} d={:.3}",
            rig.parents[j],
            jb[j],
            s * (rig.joints[j] - c.to_t(rest[sj])).norm()
        );
    }
}

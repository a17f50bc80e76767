// #[cfg(test)]: this whole file is test code (declared `#[cfg(test)] mod tests;` in its parent).
use std::cell::RefCell;
use std::collections::HashMap;

use super::synthetic::{bend, tube, tube_cloud};
use super::*;
use crate::deform_graph::build_deform_graph;

fn rigid(axis: V3, angle: f64, shift: V3) -> impl Fn(&V3) -> V3 {
    let r = Rotation3::new(axis.normalize() * angle).into_inner();
    move |p: &V3| r * p + shift
}

fn mean_err(a: &[V3], b: &[V3]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).norm()).sum::<f64>() / a.len() as f64
}

const R: f64 = 0.06;
const L: f64 = 0.6;

fn bend_clouds(frames: usize, total: f64, keep: &dyn Fn(&V3, &V3) -> bool) -> PointClouds {
    PointClouds {
        frames: (0..frames)
            .map(|t| {
                let phi = total * t as f64 / (frames - 1) as f64;
                tube_cloud(R, L, 150, 110, V3::zeros(), &bend(phi, L), keep)
            })
            .collect(),
        fps: 30.0,
        camera: None,
    }
}

fn all(_: &V3, _: &V3) -> bool {
    true
}

/// Track a bend and return the worst per-frame mean vertex error relative to the bbox diagonal.
fn bend_error(clouds: &PointClouds, total: f64, p: &NicpParams) -> f64 {
    let mesh = tube(R, L, 40, 31, V3::zeros());
    let graph = build_deform_graph(&mesh, 0.05, 8, 4).unwrap();
    let traj = track(&mesh, &graph, clouds, p).unwrap();
    let diag = crate::geom::bbox_diagonal(&mesh.positions);
    let frames = clouds.frames.len();
    let mut worst: f64 = 0.0;
    for t in 0..frames {
        let f = bend(total * t as f64 / (frames - 1) as f64, L);
        let truth: Vec<V3> = mesh.positions.iter().map(&f).collect();
        let e = mean_err(&traj.positions[t], &truth) / diag;
        eprintln!(
            "frame {t}: mean error {:.3} % of diag, residual {:.5}, inliers {:.2}, iterations {}",
            100.0 * e,
            traj.stats[t].residual,
            traj.stats[t].inlier_fraction,
            traj.stats[t].iterations
        );
        worst = worst.max(e);
    }
    worst
}

#[test]
fn rigid_motion_is_recovered() {
    let mesh = tube(R, L, 40, 31, V3::zeros());
    let graph = build_deform_graph(&mesh, 0.05, 8, 4).unwrap();
    let axis = V3::new(0.3, 1.0, 0.2);
    let (angle, shift) = (0.15, V3::new(0.03, -0.02, 0.04));
    let f = rigid(axis, angle, shift);
    let clouds = PointClouds {
        frames: vec![
            tube_cloud(R, L, 150, 110, V3::zeros(), &|p| *p, &all),
            tube_cloud(R, L, 150, 110, V3::zeros(), &f, &all),
        ],
        fps: 30.0,
        camera: None,
    };
    // Point-to-plane only: the point-to-point term slows tangential convergence (classic ICP) and biases toward
    // the discrete cloud points.
    let p = NicpParams {
        iterations: 20,
        w_point: 0.0,
        ..Default::default()
    };
    let traj = track(&mesh, &graph, &clouds, &p).unwrap();
    let truth: Vec<V3> = mesh.positions.iter().map(&f).collect();
    let diag = crate::geom::bbox_diagonal(&mesh.positions);
    let e = mean_err(&traj.positions[1], &truth);
    eprintln!(
        "rigid: mean vertex error {e:.2e} ({:.3} % of diag)",
        100.0 * e / diag
    );
    assert!(e < 2e-3 * diag, "{e}");
    let rt = Rotation3::new(axis.normalize() * angle).into_inner();
    for k in 0..graph.nodes.len() {
        let rk = traj.node_rotations[1][k];
        let ang = Rotation3::from_matrix_unchecked(rk.transpose() * rt).angle();
        assert!(ang < 0.02, "node {k}: rotation off by {ang}");
        let g = graph.nodes[k];
        let tt = rt * g + shift - g;
        assert!((traj.node_translations[1][k] - tt).norm() < 2e-3);
    }
    // Frame 0 is the source itself.
    assert!(mean_err(&traj.positions[0], &mesh.positions) < 1e-12);
    assert!(traj.stats[1].inlier_fraction > 0.9);
}

#[test]
fn smooth_bend_is_tracked() {
    let total = 40f64.to_radians();
    let clouds = bend_clouds(8, total, &all);
    let e = bend_error(&clouds, total, &NicpParams::default());
    assert!(
        e < 0.01,
        "mean vertex error {:.3} % of the bbox diagonal",
        100.0 * e
    );
}

#[test]
fn partial_visibility_front_half() {
    let total = 40f64.to_radians();
    // Camera on +z: only surface facing +z is seen.
    let clouds = bend_clouds(8, total, &|_, n| n.z > 0.05);
    assert!(clouds.frames[1].points.len() < 150 * 110 * 6 / 10);
    let e = bend_error(&clouds, total, &NicpParams::default());
    assert!(
        e < 0.025,
        "mean vertex error {:.3} % of the bbox diagonal",
        100.0 * e
    );
}

#[test]
fn outliers_are_rejected() {
    let total = 40f64.to_radians();
    let mut clouds = bend_clouds(8, total, &all);
    // 20 % outliers: uniform in an enlarged box, plus a far cluster.
    let mut s: u64 = 12345;
    let mut rnd = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    for c in &mut clouds.frames {
        let n = c.points.len() / 5;
        for i in 0..n {
            let p = if i % 2 == 0 {
                V3::new(rnd() * 0.8 - 0.3, rnd() * 0.8 - 0.1, rnd() * 0.5 - 0.25)
            } else {
                V3::new(2.0 + rnd(), rnd(), rnd())
            };
            let nv = V3::new(rnd() - 0.5, rnd() - 0.5, rnd() - 0.5).normalize();
            c.points.push(p);
            c.normals.push(nv);
        }
    }
    let e = bend_error(&clouds, total, &NicpParams::default());
    assert!(
        e < 0.01,
        "mean vertex error {:.3} % of the bbox diagonal",
        100.0 * e
    );
}

#[test]
fn several_components_move_independently() {
    let a = tube(R, L, 32, 25, V3::zeros());
    let b0 = V3::new(0.5, 0.0, 0.0);
    let b = tube(R, L, 32, 25, b0);
    let mut mesh = a.clone();
    let o = a.positions.len() as u32;
    mesh.positions.extend(b.positions.iter().copied());
    mesh.triangles
        .extend(b.triangles.iter().map(|t| [t[0] + o, t[1] + o, t[2] + o]));
    let graph = build_deform_graph(&mesh, 0.05, 8, 4).unwrap();
    let (_, ncomp) = crate::geom::components(mesh.positions.len(), &mesh.triangles);
    assert_eq!(ncomp, 2);
    // No edge crosses between the tubes.
    let on_b = |k: usize| graph.node_vertex[k] >= o;
    assert!(graph
        .edges
        .iter()
        .enumerate()
        .all(|(k, e)| e.iter().all(|&(m, _)| on_b(m as usize) == on_b(k))));
    let fa = rigid(V3::z(), 0.04, V3::new(0.0, 0.01, 0.0));
    let fb = move |p: &V3| p + V3::new(0.0, -0.015, 0.01);
    let mut c0 = tube_cloud(R, L, 60, 48, V3::zeros(), &|p| *p, &all);
    let c0b = tube_cloud(R, L, 60, 48, b0, &|p| *p, &all);
    c0.points.extend(c0b.points);
    c0.normals.extend(c0b.normals);
    let mut c1 = tube_cloud(R, L, 60, 48, V3::zeros(), &fa, &all);
    let c1b = tube_cloud(R, L, 60, 48, b0, &fb, &all);
    c1.points.extend(c1b.points);
    c1.normals.extend(c1b.normals);
    let clouds = PointClouds {
        frames: vec![c0, c1],
        fps: 30.0,
        camera: None,
    };
    let p = NicpParams {
        w_point: 0.0,
        ..Default::default()
    };
    let traj = track(&mesh, &graph, &clouds, &p).unwrap();
    let truth: Vec<V3> = mesh
        .positions
        .iter()
        .enumerate()
        .map(|(i, v)| if (i as u32) < o { fa(v) } else { fb(v) })
        .collect();
    let diag = crate::geom::bbox_diagonal(&mesh.positions);
    let e = mean_err(&traj.positions[1], &truth) / diag;
    eprintln!("two components: mean error {:.3} % of diag", 100.0 * e);
    assert!(e < 0.005);
}

#[test]
fn bad_inputs_are_errors() {
    let mesh = tube(R, L, 16, 9, V3::zeros());
    let graph = build_deform_graph(&mesh, 0.05, 8, 4).unwrap();
    let good = tube_cloud(R, L, 20, 10, V3::zeros(), &|p| *p, &all);
    let p = NicpParams::default();
    let mk = |frames: Vec<PointCloud>| PointClouds {
        frames,
        fps: 30.0,
        camera: None,
    };
    // An empty frame.
    let e = track(
        &mesh,
        &graph,
        &mk(vec![good.clone(), PointCloud::default()]),
        &p,
    )
    .unwrap_err();
    assert!(e.to_string().contains("frame 1 is empty"), "{e}");
    // No frames.
    assert!(track(&mesh, &graph, &mk(vec![]), &p).is_err());
    // NaN point.
    let mut bad = good.clone();
    bad.points[3].y = f64::NAN;
    let e = track(&mesh, &graph, &mk(vec![good.clone(), bad]), &p).unwrap_err();
    assert!(e.to_string().contains("not finite"), "{e}");
    // Graph of another mesh.
    let other = tube(R, L, 20, 9, V3::zeros());
    let e = track(&other, &graph, &mk(vec![good.clone()]), &p).unwrap_err();
    assert!(e.to_string().contains("mismatch"), "{e}");
    // NaN in the mesh.
    let mut m2 = mesh.clone();
    m2.positions[0].x = f64::NAN;
    assert!(track(&m2, &graph, &mk(vec![good]), &p).is_err());
}

#[test]
fn appending_frames_registers_only_the_new_ones() {
    let mesh = tube(R, L, 24, 16, V3::zeros());
    let graph = build_deform_graph(&mesh, 0.05, 8, 4).unwrap();
    let total = 30f64.to_radians();
    let all6 = bend_clouds(6, total, &all);
    let first4 = PointClouds {
        frames: all6.frames[..4].to_vec(),
        ..all6.clone()
    };
    let store: RefCell<HashMap<Digest, Vec<u8>>> = RefCell::new(HashMap::new());
    let get = |k: &Digest| store.borrow().get(k).cloned();
    let put = |k: &Digest, b: &[u8]| {
        store.borrow_mut().insert(*k, b.to_vec());
    };
    let p = NicpParams::default();
    let mut seen = Vec::new();
    let (t4, r4) = track_memo(&mesh, &graph, &first4, &p, &get, &put, &mut |t, _| {
        seen.push(t);
        Ok(())
    })
    .unwrap();
    assert_eq!(
        r4,
        MemoReport {
            computed: 4,
            reused: 0
        }
    );
    assert_eq!(seen, vec![0, 1, 2, 3]);
    let (t6, r6) = track_memo(&mesh, &graph, &all6, &p, &get, &put, &mut |_, _| Ok(())).unwrap();
    assert_eq!(
        r6,
        MemoReport {
            computed: 2,
            reused: 4
        }
    );
    assert_eq!(&t6.positions[..4], &t4.positions[..]);
    assert_eq!(t6.positions.len(), 6);
    // Same as without the memo.
    let plain = track(&mesh, &graph, &all6, &p).unwrap();
    assert_eq!(plain.node_rotations, t6.node_rotations);
    // A changed param invalidates every frame; a changed frame 2 invalidates frames 2.. only.
    let p2 = NicpParams {
        w_arap: 2.0,
        ..p.clone()
    };
    let (_, r) = track_memo(&mesh, &graph, &all6, &p2, &get, &put, &mut |_, _| Ok(())).unwrap();
    assert_eq!(r.computed, 6);
    let mut edited = all6.clone();
    edited.frames[2].points[0].x += 1e-3;
    let (_, r) = track_memo(&mesh, &graph, &edited, &p, &get, &put, &mut |_, _| Ok(())).unwrap();
    assert_eq!(
        r,
        MemoReport {
            computed: 4,
            reused: 2
        }
    );
    // Cancellation between frames.
    let e = track_memo(&mesh, &graph, &edited, &p2, &get, &put, &mut |t, _| {
        if t == 1 {
            Err(NodeError::Cancelled)
        } else {
            Ok(())
        }
    });
    assert!(matches!(e, Err(NodeError::Cancelled)));
}

#[test]
fn adapter_cooks() {
    use std::collections::BTreeMap;
    let mesh = tube(R, L, 16, 9, V3::zeros());
    let graph = build_deform_graph(&mesh, 0.05, 8, 4).unwrap();
    let clouds = bend_clouds(2, 0.1, &all);
    let ctx = CookCtx::standalone("nicp", Default::default());
    let mut vals = BTreeMap::new();
    vals.insert(
        "mesh".to_string(),
        t4d_runtime::Value::encode(mesh).unwrap().0,
    );
    vals.insert(
        "graph".to_string(),
        t4d_runtime::Value::encode(graph).unwrap().0,
    );
    vals.insert(
        "clouds".to_string(),
        t4d_runtime::Value::encode(clouds).unwrap().0,
    );
    assert!(Nicp.cook(&ctx, &Inputs::from_values(vals)).is_ok());
}

#[test]
fn gradient_matches_finite_differences() {
    let mesh = tube(R, L, 16, 9, V3::zeros());
    let graph = build_deform_graph(&mesh, 0.05, 8, 4).unwrap();
    let pr = Problem::new(&mesh, &graph, 5000).unwrap();
    let nn = graph.nodes.len();
    let mut x = NodeTransforms::identity(nn);
    for k in 0..nn {
        let a = k as f64;
        x.rotations[k] = Rotation3::new(V3::new(0.3 * a.sin(), 0.2 * a.cos(), 0.1)).into_inner();
        x.translations[k] = V3::new(0.01 * a.cos(), 0.02, -0.01 * a.sin());
    }
    let corr = |i: usize, b: f64| Corr {
        q: pr.samples[i].rest + V3::new(0.01 * (i as f64 + b).sin(), 0.0, 0.01 * b),
        m: V3::new((i as f64 + b).cos(), 1.0, (i as f64).sin()).normalize(),
        psi: 1.0 + b,
    };
    // Forward correspondences for every sample, and backward ones (several per sample for some).
    let corr = Corrs {
        fwd: (0..pr.samples.len()).map(|i| Some(corr(i, 0.0))).collect(),
        back: (0..pr.samples.len())
            .step_by(3)
            .flat_map(|i| [(i as u32, corr(i, 0.5)), (i as u32, corr(i, 1.5))])
            .collect(),
        // Free-space pulls on every fifth sample.
        free: (0..pr.samples.len())
            .step_by(5)
            .map(|i| (i as u32, corr(i, 2.5)))
            .collect(),
        arap: (0..pr.edges.len()).map(|e| 0.1 + 0.01 * e as f64).collect(),
        // Anchors on every seventh node.
        anchors: (0..pr.graph.nodes.len())
            .step_by(7)
            .map(|k| {
                (
                    k as u32,
                    V3::new(0.01, -0.02 * k as f64, 0.005),
                    0.3 + 0.1 * k as f64,
                )
            })
            .collect(),
    };
    let p = NicpParams {
        w_point: 0.3,
        ..Default::default()
    };
    let (_, grad) = pr.assemble(&x, &corr, &p);
    let e = 1e-6;
    for i in 0..6 * nn {
        let mut d = vec![0.0; 6 * nn];
        d[i] = e;
        let ep = pr.energy(&pr.apply(&x, &d), &corr, &p);
        d[i] = -e;
        let em = pr.energy(&pr.apply(&x, &d), &corr, &p);
        let fd = (ep - em) / (2.0 * e);
        assert!(
            (fd - 2.0 * grad[i]).abs() < 1e-6 + 1e-4 * fd.abs(),
            "unknown {i}: fd {fd} vs 2g {}",
            2.0 * grad[i]
        );
    }
}

/// Parameter sweep on the bend cases (full and front-half visibility):
/// `SWEEP='w_arap: 0.01, iterations: 20;w_arap: 0.3' cargo test --release --workspace sweep_bend -- --ignored --nocapture`.
#[test]
#[ignore]
fn sweep_bend() {
    let total = 40f64.to_radians();
    let full = bend_clouds(8, total, &all);
    let half = bend_clouds(8, total, &|_, n| n.z > 0.05);
    for spec in std::env::var("SWEEP").unwrap_or_default().split(';') {
        use t4d_runtime::{ParamMap, ParamValue, Params};
        let map: ParamMap = spec
            .split(',')
            .filter(|kv| kv.contains(':'))
            .map(|kv| {
                let (k, v) = kv.split_once(':').unwrap();
                let v = v.trim();
                let pv = v
                    .parse::<i64>()
                    .map(ParamValue::Int)
                    .unwrap_or_else(|_| ParamValue::Float(v.parse().unwrap()));
                (k.trim().to_string(), pv)
            })
            .collect();
        let p = NicpParams::from_map(&map).unwrap();
        let a = bend_error(&full, total, &p);
        let b = bend_error(&half, total, &p);
        eprintln!(
            "SWEEP {spec}: full {:.3} % half {:.3} %",
            100.0 * a,
            100.0 * b
        );
    }
}

#[test]
fn normal_augmented_search_matches_where_normals_agree() {
    // Two parallel sheets 1 cm apart facing opposite ways, and a point 4 mm above the lower one whose normal
    // agrees with the upper one: by position the lower sheet is nearer, in position + κ·normal the upper one.
    let mut cloud = PointCloud::default();
    for i in 0..20 {
        for j in 0..20 {
            let (x, z) = (i as f64 * 0.002, j as f64 * 0.002);
            cloud.points.push(V3::new(x, 0.0, z));
            cloud.normals.push(V3::new(0.0, -1.0, 0.0));
            cloud.points.push(V3::new(x, 0.01, z));
            cloud.normals.push(V3::new(0.0, 1.0, 0.0));
        }
    }
    let p = V3::new(0.02, 0.004, 0.02);
    let n = Some(V3::new(0.0, 1.0, 0.0));
    let plain = Target::new(&cloud, None, 0, 0.0).unwrap();
    let (i, d) = plain.nearest_with_normal(&p, n, f64::INFINITY).unwrap();
    assert!(
        cloud.points[i].y == 0.0 && (d - 0.004).abs() < 1e-9,
        "{:?} {d}",
        cloud.points[i]
    );
    let aug = Target::new(&cloud, None, 0, 0.02).unwrap();
    let (i, d) = aug.nearest_with_normal(&p, n, f64::INFINITY).unwrap();
    assert!(
        cloud.points[i].y == 0.01 && (d - 0.006).abs() < 1e-9,
        "{:?} {d}",
        cloud.points[i]
    );
    // Without a normal the search is by position.
    let (i, _) = aug.nearest_with_normal(&p, None, f64::INFINITY).unwrap();
    assert_eq!(cloud.points[i].y, 0.0);
}

/// The normal-augmented search as it was (one 6-D kiddo tree, f32, then the gate on the f64 distance by position):
/// the reference [`Target::nearest_with_normal`] must reproduce exactly.
fn nearest_by_6d_tree(
    tree: &kiddo::ImmutableKdTree<f32, 6>,
    points: &[V3],
    kappa: f64,
    p: &V3,
    n: &V3,
    gate: f64,
) -> Option<(usize, f64)> {
    let q = [p.x, p.y, p.z, kappa * n.x, kappa * n.y, kappa * n.z].map(|c| c as f32);
    let i = tree
        .query(&q)
        .nearest_one::<kiddo::SquaredEuclidean<f32>>()
        .execute()
        .item as usize;
    let d = (points[i] - p).norm();
    (d <= gate).then_some((i, d))
}

#[test]
fn normal_search_is_the_6d_trees_and_the_brute_force_nearest() {
    // A bumpy sheet with noisy normals, 1 in 50 points duplicated (same normal: exact ties) and 1 in 50 repeated
    // with another normal; queries off the sheet, some exactly near the gate of a point.
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    let mut rnd = move || {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    let unit = |r: &mut dyn FnMut() -> f64| {
        V3::new(r() - 0.5, r() - 0.5, r() - 0.5)
            .try_normalize(1e-9)
            .unwrap_or_else(V3::y)
    };
    let mut cloud = PointCloud::default();
    for i in 0..6000 {
        let (x, z) = (rnd() * 0.4, rnd() * 0.4);
        let y = 0.03 * (20.0 * x).sin() * (15.0 * z).cos() + 0.002 * rnd();
        let n = (V3::y() + 0.3 * unit(&mut rnd)).normalize();
        cloud
            .points
            .push(V3::new(x, y, z) + V3::new(0.1, 1.5, -0.3));
        cloud.normals.push(n);
        if i % 50 == 0 {
            cloud.points.push(*cloud.points.last().unwrap());
            cloud.normals.push(n);
        }
        if i % 50 == 25 {
            cloud.points.push(*cloud.points.last().unwrap());
            cloud.normals.push(unit(&mut rnd));
        }
    }
    let kappa = 0.02;
    let target = Target::new(&cloud, None, 0, kappa).unwrap();
    let pts6: Vec<[f32; 6]> = cloud
        .points
        .iter()
        .zip(&cloud.normals)
        .map(|(p, n)| {
            let n = n.normalize() * kappa;
            [p.x, p.y, p.z, n.x, n.y, n.z].map(|c| c as f32)
        })
        .collect();
    let tree6 = kiddo::ImmutableKdTree::new_from_slice(&pts6).unwrap();
    let (mut found, mut gated, mut unique) = (0, 0, 0);
    for j in 0..20000 {
        let gate = [0.01, 0.05, 0.15][j % 3];
        let (p, n) = if j % 4 == 0 {
            // At the gate (just inside or just outside) of a point, with a normal near its own.
            let i = (rnd() * cloud.points.len() as f64) as usize % cloud.points.len();
            let s = 1.0 + (rnd() - 0.5) * 1e-6;
            let p = cloud.points[i] + unit(&mut rnd) * gate * s;
            (p, (cloud.normals[i] + 0.2 * unit(&mut rnd)).normalize())
        } else {
            let p = V3::new(rnd() * 0.5 - 0.05, 0.1 * rnd() - 0.05, rnd() * 0.5 - 0.05);
            (p + V3::new(0.1, 1.5, -0.3), unit(&mut rnd))
        };
        let got = target.nearest_with_normal(&p, Some(n), gate);
        let want = nearest_by_6d_tree(&tree6, &cloud.points, kappa, &p, &n, gate);
        assert_eq!(got, want, "query {j}: {p:?} {n:?} gate {gate}");
        // The brute-force 6-D minimum, where it is unique.
        let q = [p.x, p.y, p.z, kappa * n.x, kappa * n.y, kappa * n.z].map(|c| c as f32);
        let d6 = |c: &[f32; 6]| {
            c.iter()
                .zip(&q)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f32>()
        };
        let (mut first, mut second) = ((f32::INFINITY, 0), f32::INFINITY);
        for (i, c) in pts6.iter().enumerate() {
            let d = d6(c);
            if d < first.0 {
                second = first.0;
                first = (d, i);
            } else if d < second {
                second = d;
            }
        }
        if first.0 < second {
            unique += 1;
            let i = first.1;
            let d = (cloud.points[i] - p).norm();
            assert_eq!(got, (d <= gate).then_some((i, d)), "query {j}: brute force");
        }
        match got {
            Some(_) => found += 1,
            None => gated += 1,
        }
    }
    assert!(
        found > 5000 && gated > 3000 && unique > 15000,
        "{found} {gated} {unique}"
    );
}

/// The 64 × 64 px pinhole camera at the origin, looking along +z, of the patch scenes.
fn patch_camera() -> crate::types::Camera {
    crate::types::Camera {
        width: 64,
        height: 64,
        fx: 100.0,
        fy: 100.0,
        cx: 32.0,
        cy: 32.0,
        cam_to_world: crate::types::M4::identity(),
    }
}

/// The pixels of a square patch (half size `half`, centre `off` in x / y, at depth `depth`) facing the camera,
/// as a point cloud with pixel indices; pixels where `hidden` holds are left out (something nearer covers them).
fn patch_cloud(off: V3, half: f64, depth: f64, hidden: &dyn Fn(u32) -> bool) -> PointCloud {
    let cam = patch_camera();
    let mut c = PointCloud::default();
    for v in 0..64u32 {
        for u in 0..64u32 {
            let p = cam.back_project(u as f64, v as f64, depth);
            if (p.x - off.x).abs() <= half && (p.y - off.y).abs() <= half && !hidden(v * 64 + u) {
                c.points.push(p);
                c.normals.push(V3::new(0.0, 0.0, -1.0));
                c.pixel.push(v * 64 + u);
            }
        }
    }
    c
}

/// A cloud's pixels as a grid mesh (neighbouring pixels joined), appended to `mesh`.
fn append_grid(mesh: &mut Mesh, c: &PointCloud) {
    let o = mesh.positions.len() as u32;
    let index: HashMap<u32, u32> = c
        .pixel
        .iter()
        .enumerate()
        .map(|(i, &px)| (px, o + i as u32))
        .collect();
    for &px in &c.pixel {
        let (r, d, rd) = (
            index.get(&(px + 1)),
            index.get(&(px + 64)),
            index.get(&(px + 65)),
        );
        if let (Some(&r), Some(&d), Some(&rd)) = (r, d, rd) {
            let a = index[&px];
            mesh.triangles.push([a, d, r]);
            mesh.triangles.push([r, d, rd]);
        }
    }
    mesh.positions.extend(c.points.iter().copied());
    mesh.normals.extend(c.normals.iter().copied());
}

/// A flat patch facing a pinhole camera (64 × 64 px) that jumps sideways by `shift` = 0.3 between frames 0 and 1:
/// the source mesh (the frame-0 pixels as a grid), its deformation graph, the two clouds and the shift.
fn jump_scene() -> (Mesh, DeformGraph, PointClouds, V3) {
    let (half, shift) = (0.06, V3::new(0.3, 0.0, 0.0));
    let c0 = patch_cloud(V3::zeros(), half, 1.0, &|_| false);
    let mut mesh = Mesh::default();
    append_grid(&mut mesh, &c0);
    let graph = build_deform_graph(&mesh, 0.05, 8, 4).unwrap();
    let clouds = PointClouds {
        frames: vec![c0, patch_cloud(shift, half, 1.0, &|_| false)],
        fps: 30.0,
        camera: Some(patch_camera()),
    };
    (mesh, graph, clouds, shift)
}

/// `island_visibility`'s depth test, known values: a body patch at depth 1 with a small island patch 0.04
/// behind its middle. Hidden there, the island's samples still all find the body within the gate (a match count
/// calls it seen), but the depth test calls it unseen (fraction 0) and the body seen (1); moved beside the body,
/// in view, both are seen, and so it is where the camera saw nothing (lost, not hidden); turned away from the camera, the island's samples are not tested (fraction 1).
#[test]
fn island_visibility_is_depth_tested() {
    let body_cloud = patch_cloud(V3::zeros(), 0.15, 1.0, &|_| false);
    let visibility = |island_off: V3, island_normal: V3, frame: &PointCloud| {
        let mut island = patch_cloud(island_off, 0.05, 1.04, &|_| false);
        for n in &mut island.normals {
            *n = island_normal;
        }
        let mut mesh = Mesh::default();
        append_grid(&mut mesh, &body_cloud);
        append_grid(&mut mesh, &island);
        let graph = build_deform_graph(&mesh, 0.02, 8, 4).unwrap();
        let pr = Problem::new(&mesh, &graph, 100_000).unwrap();
        assert_eq!(pr.n_components, 2);
        let target = Target::new(frame, None, 0, 0.0)
            .unwrap()
            .with_view(frame, Some(&patch_camera()));
        let p = NicpParams {
            w_island_body: 0.3,
            island_visibility: true,
            ..Default::default()
        };
        let x = NodeTransforms::identity(graph.nodes.len());
        let def = pr.deformed_samples(&x);
        let matched = pr
            .correspond_at(&target, &def, &p)
            .iter()
            .zip(&pr.samples)
            .filter(|(c, s)| c.is_some() && s.vertex as usize >= body_cloud.points.len())
            .count();
        let v = pr.island_visibility(&target, &def, &p).unwrap();
        // Component ids are in vertex order: the body first.
        (v, matched)
    };
    let toward = V3::new(0.0, 0.0, -1.0);
    let (hidden, matched) = visibility(V3::zeros(), toward, &body_cloud);
    assert!(matched > 0, "the hidden island's samples match the body");
    assert_eq!(hidden, vec![1.0, 0.0], "hidden behind the body");
    let beside = V3::new(0.22, 0.0, 0.0);
    let mut frame = body_cloud.clone();
    let island_seen = patch_cloud(beside, 0.05, 1.04, &|_| false);
    frame.points.extend(island_seen.points.iter().copied());
    frame.normals.extend(island_seen.normals.iter().copied());
    frame.pixel.extend(island_seen.pixel.iter().copied());
    assert_eq!(
        visibility(beside, toward, &frame).0,
        vec![1.0, 1.0],
        "in view"
    );
    // Where the camera saw nothing (lost in free space, not hidden); farther out than `beside`, whose edge
    // samples lie within the depth test's 2 pixels of the body's edge.
    let away = V3::new(-0.24, 0.0, 0.0);
    assert_eq!(
        visibility(away, toward, &body_cloud).0,
        vec![1.0, 1.0],
        "in free space"
    );
    // Turned away from the camera, its samples are not tested: nothing says it is hidden.
    assert_eq!(
        visibility(beside, -toward, &frame).0,
        vec![1.0, 1.0],
        "turned away"
    );
    assert_eq!(
        visibility(V3::zeros(), -toward, &body_cloud).0,
        vec![1.0, 1.0],
        "hidden, turned away"
    );
}

/// NICP on [`jump_scene`] with rigid ICP off (to isolate the terms), 30 iterations.
fn jump_base() -> NicpParams {
    NicpParams {
        rigid_iterations: 0,
        iterations: 30,
        ..Default::default()
    }
}

/// The mean vertex error of frame 1 of [`jump_scene`] tracked with `p`.
fn jump_error(p: &NicpParams) -> f64 {
    let (mesh, graph, clouds, shift) = jump_scene();
    let traj = track(&mesh, &graph, &clouds, p).unwrap();
    let truth: Vec<V3> = mesh.positions.iter().map(|v| v + shift).collect();
    mean_err(&traj.positions[1], &truth)
}

/// A flat patch facing a pinhole camera jumps sideways, farther than every correspondence gate (0.18 between the
/// old and the new patch, the widest gate is 3 × 0.05): closest points and the backward term find nothing, so the
/// patch stays; the free-space term pulls the samples that project outside the new silhouette onto it, so the
/// patch follows (rigid ICP off in both runs, to isolate the term).
#[test]
fn free_space_term_follows_a_jump_closest_points_cannot() {
    let base = jump_base();
    let without = jump_error(&base);
    let with = jump_error(&NicpParams {
        w_free_space: 1.0,
        occlusion_gate: true,
        ..base.clone()
    });
    eprintln!("mean error: closest points {without:.4}, with free space {with:.4}");
    // Measured: 0.300 (the patch did not move) against 0.026 (what is left is the sideways slide of a textureless
    // plane, which no depth term sees).
    assert!(
        without > 0.25,
        "closest points alone follow the jump ({without})"
    );
    assert!(
        with < 0.15 * without,
        "free space {with}, without {without}"
    );
}

/// The rescue's score, known values: a pose on its cloud scores 0 with nothing unexplained; a pose moved farther
/// than τ from every point scores τ² on each side (2τ²) with everything unexplained.
#[test]
fn chamfer_score_known_values() {
    let (mesh, graph, clouds, _) = jump_scene();
    let pr = Problem::new(&mesh, &graph, 5000).unwrap();
    let target = Target::new(&clouds.frames[0], None, 0, 0.0).unwrap();
    let n = graph.nodes.len();
    let id = NodeTransforms::identity(n);
    let (s, u) = pr.chamfer_score(&target, &id, 0.05, 100_000);
    assert!(s < 1e-20 && u == 0.0, "on the cloud: {s} {u}");
    let far = NodeTransforms {
        rotations: vec![M3::identity(); n],
        translations: vec![V3::new(0.0, 0.0, 1.0); n],
    };
    let (s, u) = pr.chamfer_score(&target, &far, 0.05, 100_000);
    assert!(
        (s - 2.0 * 0.05f64.powi(2)).abs() < 1e-12 && u == 1.0,
        "far: {s} {u}"
    );
}

/// The same jump (0.3, twice the widest forward gate): closest points stay; with the rescue, the frame leaves
/// the new patch unexplained, so a pass whose backward term reaches 4 × the gate is tried and kept.
#[test]
fn rescue_follows_a_jump_closest_points_cannot() {
    let base = jump_base();
    let without = jump_error(&base);
    let with = jump_error(&NicpParams {
        rescue_trigger: 0.01,
        ..base.clone()
    });
    eprintln!("mean error: closest points {without:.4}, with the rescue {with:.4}");
    // Measured: 0.300 (the patch did not move) against 0.026.
    assert!(without > 0.25, "closest points alone follow ({without})");
    assert!(with < 0.2 * without, "rescue {with}, without {without}");
}

/// A detached part that the camera never sees (a far leg apart from the body in the frame-0 mesh) follows the
/// body when the deformation graph links its island to its surroundings, or when NICP anchors it to the body's
/// rigid motion (`w_island_body`); with neither, nothing moves it.
#[test]
fn hidden_island_follows_the_body_when_linked() {
    let body = tube(R, L, 40, 31, V3::zeros());
    let island = tube(0.03, 0.15, 16, 8, V3::new(0.25, 0.2, 0.0));
    let mut mesh = body.clone();
    let o = body.positions.len() as u32;
    mesh.positions.extend(island.positions.iter().copied());
    mesh.triangles.extend(
        island
            .triangles
            .iter()
            .map(|t| [t[0] + o, t[1] + o, t[2] + o]),
    );
    let frames = 6;
    let motion = |t: usize| {
        let a = t as f64 / (frames - 1) as f64;
        rigid(V3::z(), 0.25 * a, V3::new(0.03, 0.01, -0.02) * a)
    };
    // Only the body is observed.
    let clouds = PointClouds {
        frames: (0..frames)
            .map(|t| tube_cloud(R, L, 150, 110, V3::zeros(), &motion(t), &all))
            .collect(),
        fps: 30.0,
        camera: None,
    };
    // Point-to-plane only, as in `rigid_motion_is_recovered`: the tube itself is then tracked exactly.
    let p = NicpParams {
        w_point: 0.0,
        ..Default::default()
    };
    let island_error = |links: usize, w_island_body: f64, island_body_from_previous: bool| {
        let mut graph = build_deform_graph(&mesh, 0.05, 8, 4).unwrap();
        crate::deform_graph::link_islands(&mut graph, links).unwrap();
        let p = NicpParams {
            w_island_body,
            island_body_from_previous,
            ..p.clone()
        };
        let traj = track(&mesh, &graph, &clouds, &p).unwrap();
        let f = motion(frames - 1);
        let truth: Vec<V3> = mesh.positions[o as usize..].iter().map(&f).collect();
        mean_err(&traj.positions[frames - 1][o as usize..], &truth)
    };
    let diag = crate::geom::bbox_diagonal(&mesh.positions);
    let (linked, unlinked, anchored, from_previous) = (
        island_error(2, 0.0, false),
        island_error(0, 0.0, false),
        island_error(0, 3.0, false),
        island_error(0, 3.0, true),
    );
    eprintln!(
        "hidden island, last frame: mean error {:.4} % of diag linked, {:.4} % anchored to the body ({:.4} % from the previous frame), {:.2} % neither",
        100.0 * linked / diag,
        100.0 * anchored / diag,
        100.0 * from_previous / diag,
        100.0 * unlinked / diag
    );
    assert!(linked < 1e-3 * diag, "linked {linked}");
    assert!(anchored < 1e-3 * diag, "anchored {anchored}");
    // Anchored frame to frame (the pose relative to the body at each frame's start), the same rigid motion.
    assert!(
        from_previous < 1e-3 * diag,
        "anchored from the previous frame {from_previous}"
    );
    assert!(unlinked > 0.05 * diag, "unlinked {unlinked}");
}

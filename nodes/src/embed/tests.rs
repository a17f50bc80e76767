use super::test_meshes::*;
use super::*;

fn skeleton(joints: Vec<V3>, parents: Vec<Option<u32>>) -> MotionSkeleton {
    let bones = parents
        .iter()
        .enumerate()
        .filter_map(|(j, p)| p.map(|p| [p, j as u32]))
        .collect();
    MotionSkeleton {
        joints,
        parents,
        bones,
        ..Default::default()
    }
}

fn check_weights(rig: &Rig) {
    assert_eq!(rig.weights.len(), rig.mesh.positions.len());
    for w in &rig.weights {
        assert!(!w.is_empty() && w.len() <= 4);
        assert!(w
            .iter()
            .all(|&(j, x)| x >= 0.0 && (j as usize) < rig.joints.len()));
        assert!((w.iter().map(|x| x.1).sum::<f64>() - 1.0).abs() < 1e-9);
    }
}

/// Quadruped skeleton: 0 root (body), 1 front spine, 2 back spine, legs 3-5 (front left hip, knee, foot),
/// 6-8 front right, 9-11 back left, 12-14 back right; 15 neck, 16 head.
fn quadruped_skeleton(with_head: bool) -> MotionSkeleton {
    let mut j = vec![
        V3::new(0.0, 0.5, 0.0),
        V3::new(0.4, 0.5, 0.0),
        V3::new(-0.4, 0.5, 0.0),
    ];
    let mut par = vec![None, Some(0), Some(0)];
    for (x, z, spine) in [
        (0.4, -0.1, 1),
        (0.4, 0.1, 1),
        (-0.4, -0.1, 2),
        (-0.4, 0.1, 2),
    ] {
        let b = j.len() as u32;
        j.push(V3::new(x, 0.45, z));
        j.push(V3::new(x, 0.25, z));
        j.push(V3::new(x, 0.05, z));
        par.extend([Some(spine), Some(b), Some(b + 1)]);
    }
    if with_head {
        j.push(V3::new(0.6, 0.6, 0.0));
        j.push(V3::new(0.6, 0.8, 0.0));
        par.extend([Some(1), Some(15)]);
    }
    skeleton(j, par)
}

#[test]
fn chain_lands_on_cylinder_axis() {
    let mesh = cylinder(1.0, 0.1, 0.02);
    // A 3-joint chain in other units (×3) and offset, along the axis.
    let sk = skeleton(
        vec![
            V3::new(10.3, 2.0, 1.0),
            V3::new(11.5, 2.0, 1.0),
            V3::new(12.7, 2.0, 1.0),
        ],
        vec![None, Some(0), Some(1)],
    );
    let (rig, rep) = embed(&sk, &mesh, &EmbedParams::default()).unwrap();
    assert_eq!(rep.joints_embedded, 3);
    for j in &rig.joints {
        let off = (j.y * j.y + j.z * j.z).sqrt();
        assert!(off < 0.05, "joint {j} is {off} off the axis");
        assert!(j.x > -0.02 && j.x < 1.02);
    }
    assert!(
        (rig.joints[0].x - rig.joints[2].x).abs() > 0.5,
        "{:?}",
        rig.joints
    );
    check_weights(&rig);
}

#[test]
fn quadruped_leaves_end_in_their_limbs() {
    let mesh = quadruped(true);
    let sk = quadruped_skeleton(true);
    let p = EmbedParams {
        yaw_search: false,
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let (rig, rep) = embed(&sk, &mesh, &p).unwrap();
    eprintln!("quadruped: {:?} in {:?}", rep, t.elapsed());
    assert_eq!(rep.joints_embedded, 17);
    for (foot, x, z) in [
        (5, 0.4, -0.1),
        (8, 0.4, 0.1),
        (11, -0.4, -0.1),
        (14, -0.4, 0.1),
    ] {
        let q = rig.joints[foot];
        assert!(
            in_box(&q, [x - 0.07, -0.01, z - 0.07], [x + 0.07, 0.3, z + 0.07]),
            "foot {foot} at {q}"
        );
    }
    assert!(
        rig.joints[16].y > 0.6 && rig.joints[16].x > 0.4,
        "head at {}",
        rig.joints[16]
    );
    check_weights(&rig);
}

#[test]
fn quadruped_yaw_search_recovers_rotated_skeleton() {
    let mesh = quadruped(true);
    let mut sk = quadruped_skeleton(true);
    // Skeleton facing −z instead of +x.
    let r = nalgebra::Rotation3::from_axis_angle(&V3::y_axis(), std::f64::consts::FRAC_PI_2);
    for j in &mut sk.joints {
        *j = r * *j;
    }
    let (rig, rep) = embed(&sk, &mesh, &EmbedParams::default()).unwrap();
    assert_eq!(rep.joints_embedded, 17);
    assert!(
        rig.joints[16].y > 0.6 && rig.joints[16].x > 0.4,
        "head at {}",
        rig.joints[16]
    );
    let mut legs: Vec<(i32, i32)> = [5, 8, 11, 14]
        .iter()
        .map(|&f| {
            let q = rig.joints[f];
            assert!(q.y < 0.3, "foot {f} at {q}");
            (q.x.signum() as i32, q.z.signum() as i32)
        })
        .collect();
    legs.sort();
    legs.dedup();
    assert_eq!(legs.len(), 4, "feet share a leg: {:?}", rig.joints);
}

#[test]
fn extra_limb_is_dropped() {
    let mesh = quadruped(false);
    let mut sk = quadruped_skeleton(false);
    // A long limb straight up from the back: the target has nothing there.
    sk.joints.push(V3::new(-0.4, 0.9, 0.0));
    sk.joints.push(V3::new(-0.4, 1.3, 0.0));
    sk.parents.extend([Some(2), Some(15)]);
    let p = EmbedParams {
        yaw_search: false,
        max_expansions: 20000,
        fill_dropped: false,
        // The vertical limb can only lie along the body (GlobalDot and Dot penalties ≈ 0.4): with a tighter
        // budget than the rest needs (≈ 0.13) it does not fit anywhere.
        budget: 0.35,
        ..Default::default()
    };
    let (rig, rep) = embed(&sk, &mesh, &p).unwrap();
    assert!(!rig.embedded[15] && !rig.embedded[16], "{:?}", rig.embedded);
    assert!(rig.embedded[..15].iter().all(|e| *e), "{:?}", rig.embedded);
    assert_eq!(rep.joints_embedded, 15);
    assert_eq!(rig.joints.len(), 15);
    check_weights(&rig);
}

/// With `fill_dropped` (and a registered orientation), the limb the search leaves out is put back: every joint is in the rig, the dropped
/// ones inside the target (nothing is outside it there, so they go to the medial samples) and no further from
/// their parent than the source bone allows after refinement; the rest is placed as without it.
#[test]
fn fill_dropped_puts_the_extra_limb_back_inside() {
    let mesh = quadruped(false);
    let mut sk = quadruped_skeleton(false);
    sk.joints.push(V3::new(-0.4, 0.9, 0.0));
    sk.joints.push(V3::new(-0.4, 1.3, 0.0));
    sk.parents.extend([Some(2), Some(15)]);
    // The captured surface: the target's own (fill needs a registered orientation).
    sk.rest_vertices = mesh.positions.clone();
    let base = EmbedParams {
        yaw_search: false,
        max_expansions: 20000,
        budget: 0.35,
        fill_dropped: false,
        ..Default::default()
    };
    let (dropped, _) = embed(&sk, &mesh, &base).unwrap();
    let p = EmbedParams {
        fill_dropped: true,
        ..base
    };
    let (rig, rep) = embed(&sk, &mesh, &p).unwrap();
    assert!(rig.embedded.iter().all(|e| *e), "{:?}", rig.embedded);
    assert_eq!(rep.joints_embedded, 17);
    assert_eq!(rig.joints.len(), 17);
    assert_eq!(rig.parents[15], Some(2));
    assert_eq!(rig.parents[16], Some(15));
    // Inside the quadruped's body or one of its legs (`quadruped`'s boxes, one voxel of slack).
    let inside = |p: &V3| {
        in_box(p, [-0.52, 0.38, -0.17], [0.52, 0.62, 0.17])
            || [(-0.4, -0.1), (-0.4, 0.1), (0.4, -0.1), (0.4, 0.1)]
                .iter()
                .any(|&(x, z)| in_box(p, [x - 0.07, -0.02, z - 0.07], [x + 0.07, 0.47, z + 0.07]))
    };
    for j in [15, 16] {
        let x = rig.joints[j];
        assert!(inside(&x), "joint {j} at {x:?} is outside the target");
        let b = (x - rig.joints[rig.parents[j].unwrap() as usize]).norm();
        assert!(b < 0.6, "joint {j}: bone {b}");
    }
    // The joints the search placed move by the refinement only (all bones take part in it).
    for j in 0..15 {
        let d = (rig.joints[j] - dropped.joints[j]).norm();
        assert!(d < 0.1, "joint {j} moved by {d}");
    }
    check_weights(&rig);
}

#[test]
fn two_component_target_embeds() {
    // A limb of two separate pieces with a gap between them (how RobotExpressive is built): the skeleton
    // embeds across both, and the far piece is weighted to the bone inside it, not to the near piece's.
    let mut mesh = cylinder(1.0, 0.1, 0.02);
    let far = voxel_mesh(
        V3::new(1.0, -0.14, -0.14),
        V3::new(2.1, 0.14, 0.14),
        0.02,
        |p| p.x > 1.06 && p.x < 2.0 && p.y * p.y + p.z * p.z < 0.01,
    );
    let off = mesh.positions.len() as u32;
    mesh.positions.extend(far.positions);
    mesh.triangles
        .extend(far.triangles.iter().map(|t| t.map(|i| i + off)));
    assert_eq!(
        crate::geom::components(mesh.positions.len(), &mesh.triangles).1,
        2
    );
    let sk = skeleton(
        vec![V3::zeros(), V3::x(), V3::new(2.0, 0.0, 0.0)],
        vec![None, Some(0), Some(1)],
    );
    let (rig, rep) = embed(&sk, &mesh, &EmbedParams::default()).unwrap();
    assert_eq!(rep.joints_embedded, 3);
    // Either way round (the target is symmetric), the joints span both pieces.
    let xs: Vec<f64> = rig.joints.iter().map(|j| j.x).collect();
    assert!(
        xs.iter().any(|&x| x > 1.7) && xs.iter().any(|&x| x < 0.3),
        "{xs:?}"
    );
    check_weights(&rig);
    // Every vertex follows a bone that runs through its own stretch of the limb.
    for (v, w) in mesh.positions.iter().zip(&rig.weights) {
        let j = w[0].0 as usize;
        let p = rig.parents[j].expect("weights name bones") as usize;
        let (a, b) = (
            rig.joints[p].x.min(rig.joints[j].x),
            rig.joints[p].x.max(rig.joints[j].x),
        );
        assert!(
            v.x > a - 0.2 && v.x < b + 0.2,
            "vertex {v:?} on bone {a:.2}..{b:.2}"
        );
    }
}

#[test]
fn bad_input_is_an_error() {
    let mesh = cylinder(1.0, 0.1, 0.05);
    let empty = skeleton(vec![], vec![]);
    assert!(embed(&empty, &mesh, &EmbedParams::default()).is_err());
    let sk = skeleton(vec![V3::zeros(), V3::x()], vec![None, Some(0)]);
    assert!(embed(&sk, &Mesh::default(), &EmbedParams::default()).is_err());
    let mut nan = mesh.clone();
    nan.positions[0].x = f64::NAN;
    assert!(embed(&sk, &nan, &EmbedParams::default()).is_err());
    let cyc = skeleton(vec![V3::zeros(), V3::x()], vec![Some(1), Some(0)]);
    assert!(embed(&cyc, &mesh, &EmbedParams::default()).is_err());
}

#[test]
fn node_cooks() {
    use std::collections::BTreeMap;
    use t4d_runtime::Value;
    let mesh = cylinder(1.0, 0.1, 0.04);
    let sk = skeleton(vec![V3::zeros(), V3::x()], vec![None, Some(0)]);
    let mut m = BTreeMap::new();
    m.insert("skeleton".to_string(), Value::encode(sk).unwrap().0);
    m.insert("target".to_string(), Value::encode(mesh).unwrap().0);
    let inputs = Inputs::from_values(m);
    let mut params = t4d_runtime::params::ParamMap::new();
    for s in EmbedParams::specs() {
        params.insert(s.name.to_string(), s.default.clone());
    }
    let ctx = CookCtx::standalone("embed", params);
    assert!(Embed.cook(&ctx, &inputs).is_ok());
}

fn read_off(path: &str) -> Option<Mesh> {
    let s = std::fs::read_to_string(path).ok()?;
    let mut it = s
        .lines()
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .filter(|l| !l.is_empty());
    let head = it.next()?;
    let counts = if head == "OFF" {
        it.next()?
    } else {
        head.trim_start_matches("OFF")
    };
    let c: Vec<usize> = counts
        .split_whitespace()
        .filter_map(|x| x.parse().ok())
        .collect();
    let mut m = Mesh::default();
    for _ in 0..c[0] {
        let v: Vec<f64> = it
            .next()?
            .split_whitespace()
            .filter_map(|x| x.parse().ok())
            .collect();
        m.positions.push(V3::new(v[0], v[1], v[2]));
    }
    for _ in 0..c[1] {
        let f: Vec<u32> = it
            .next()?
            .split_whitespace()
            .filter_map(|x| x.parse().ok())
            .collect();
        for k in 2..f[0] as usize {
            m.triangles.push([f[1], f[k], f[k + 1]]);
        }
    }
    Some(m)
}

/// A hand-made quadruped skeleton fitted to a bounding box: `fwd` = head direction axis (0 x, 2 z) and
/// sign, `up` = 1 (y).
fn box_quadruped(lo: V3, hi: V3, fwd: usize, sign: f64) -> MotionSkeleton {
    let side = 2 - fwd; // the remaining horizontal axis (x↔z)
    let c = (lo + hi) * 0.5;
    let e = hi - lo;
    let at = |f: f64, u: f64, s: f64| {
        let mut p = c;
        p[fwd] = c[fwd] + sign * f * e[fwd];
        p[1] = lo.y + u * e.y;
        p[side] = c[side] + s * e[side];
        p
    };
    let mut j = vec![at(0.0, 0.6, 0.0), at(0.3, 0.6, 0.0), at(-0.3, 0.6, 0.0)];
    let mut par = vec![None, Some(0), Some(0)];
    for (f, s, spine) in [
        (0.3, -0.2, 1),
        (0.3, 0.2, 1),
        (-0.3, -0.2, 2),
        (-0.3, 0.2, 2),
    ] {
        let b = j.len() as u32;
        j.push(at(f, 0.5, s));
        j.push(at(f, 0.28, s));
        j.push(at(f, 0.06, s));
        par.extend([Some(spine), Some(b), Some(b + 1)]);
    }
    j.push(at(0.42, 0.75, 0.0));
    j.push(at(0.48, 0.88, 0.0));
    par.extend([Some(1), Some(15)]);
    skeleton(j, par)
}

/// Feet (joints 5, 8, 11, 14 of [`box_quadruped`]) in the lower part of the mesh, head in the upper half,
/// and the four feet in four distinct legs (quadrants around the root).
fn check_quadruped(rig: &Rig, what: &str) {
    let (lo, hi) = crate::geom::bbox(&rig.mesh.positions).unwrap();
    let rel = |p: &V3| (p.y - lo.y) / (hi.y - lo.y);
    let src: Vec<usize> = rig.source_joint.iter().map(|&j| j as usize).collect();
    let at = |j: usize| src.iter().position(|&s| s == j).map(|r| rig.joints[r]);
    let root = rig.joints[0];
    let mut quads = Vec::new();
    for f in [5, 8, 11, 14] {
        if let Some(q) = at(f) {
            eprintln!("{what}: foot {f} at height {:.2}", rel(&q));
            assert!(rel(&q) < 0.4, "{what}: foot {f} at height {:.2}", rel(&q));
            quads.push((
                (q.x - root.x).signum() as i32,
                (q.z - root.z).signum() as i32,
            ));
        }
    }
    if let Some(h) = at(16) {
        eprintln!("{what}: head at height {:.2}", rel(&h));
        assert!(rel(&h) > 0.5, "{what}: head at height {:.2}", rel(&h));
    }
    let n = quads.len();
    quads.sort();
    quads.dedup();
    assert_eq!(quads.len(), n, "{what}: two feet in one leg");
}

#[test]
fn real_cow_embeds() {
    // T4D_SHARED_DATA overrides the location (e.g. from a worktree that has no shared/ beside it).
    let dir = std::env::var("T4D_SHARED_DATA")
        .unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data").into());
    let path = &format!("{dir}/libigl-static-meshes/cow.off");
    let Some(mesh) = read_off(path) else {
        eprintln!("skipping: {path} absent");
        return;
    };
    let (lo, hi) = crate::geom::bbox(&mesh.positions).unwrap();
    eprintln!("cow bbox {lo} {hi}, {} v", mesh.positions.len());
    let fwd = if (hi - lo).x > (hi - lo).z { 0 } else { 2 };
    let sk = box_quadruped(lo, hi, fwd, 1.0);
    let t = std::time::Instant::now();
    let (rig, rep) = embed(&sk, &mesh, &EmbedParams::default()).unwrap();
    eprintln!(
        "cow: {:?} in {:?}, embedded {:?}",
        rep,
        t.elapsed(),
        rig.embedded
    );
    assert!(rep.joints_embedded >= 9);
    check_weights(&rig);
    check_quadruped(&rig, "cow");
}

#[test]
fn real_horse_embeds() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/horse/Horse.glb");
    let Ok((doc, buffers, _)) = gltf::import(path) else {
        eprintln!("skipping: {path} absent");
        return;
    };
    let mut mesh = Mesh::default();
    for m in doc.meshes() {
        for prim in m.primitives() {
            let r = prim.reader(|b| Some(&buffers[b.index()]));
            let off = mesh.positions.len() as u32;
            let Some(ps) = r.read_positions() else {
                continue;
            };
            mesh.positions
                .extend(ps.map(|p| V3::new(p[0] as f64, p[1] as f64, p[2] as f64)));
            let n = mesh.positions.len() as u32 - off;
            let idx: Vec<u32> = match r.read_indices() {
                Some(i) => i.into_u32().collect(),
                None => (0..n).collect(),
            };
            for t in idx.chunks_exact(3) {
                mesh.triangles.push([t[0] + off, t[1] + off, t[2] + off]);
            }
        }
    }
    let (lo, hi) = crate::geom::bbox(&mesh.positions).unwrap();
    let sk = box_quadruped(lo, hi, 2, 1.0);
    let t = std::time::Instant::now();
    let (rig, rep) = embed(&sk, &mesh, &EmbedParams::default()).unwrap();
    eprintln!(
        "horse: {:?} in {:?}, embedded {:?}",
        rep,
        t.elapsed(),
        rig.embedded
    );
    assert!(rep.joints_embedded >= 9);
    check_weights(&rig);
    check_quadruped(&rig, "horse");
}

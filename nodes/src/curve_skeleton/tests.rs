// #[cfg(test)]: this whole file is test code (declared `#[cfg(test)] mod tests;` in its parent).
//! Tests on synthetic articulated shapes (voxelised unions of capsules / tori, with known joints).

use std::collections::HashMap;

use super::local_separators::*;
use super::skel::Skel;
use super::*;

/// Boundary surface of the voxels (size h) inside an implicit shape `inside`, within the box [lo, hi].
fn voxel_surface(inside: &dyn Fn(&V3) -> bool, lo: V3, hi: V3, h: f64) -> Mesh {
    let dims = ((hi - lo) / h).map(|x| x.ceil() as i64 + 2);
    let occ = |i: i64, j: i64, k: i64| {
        if i < 0 || j < 0 || k < 0 || i >= dims.x || j >= dims.y || k >= dims.z {
            return false;
        }
        inside(&(lo + V3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * h))
    };
    let mut ids: HashMap<(i64, i64, i64), u32> = HashMap::new();
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    let mut vid = |c: (i64, i64, i64), positions: &mut Vec<V3>| {
        *ids.entry(c).or_insert_with(|| {
            positions.push(lo + V3::new(c.0 as f64, c.1 as f64, c.2 as f64) * h);
            (positions.len() - 1) as u32
        })
    };
    for i in 0..dims.x {
        for j in 0..dims.y {
            for k in 0..dims.z {
                if !occ(i, j, k) {
                    continue;
                }
                // (axis, direction): the face's 4 corners, ordered so that the normal points outwards.
                for axis in 0..3 {
                    for dir in [-1i64, 1] {
                        let mut nb = [i, j, k];
                        nb[axis] += dir;
                        if occ(nb[0], nb[1], nb[2]) {
                            continue;
                        }
                        let (u, w) = ((axis + 1) % 3, (axis + 2) % 3);
                        let mut base = [i, j, k];
                        if dir > 0 {
                            base[axis] += 1;
                        }
                        let corner = |du: i64, dw: i64| {
                            let mut c = base;
                            c[u] += du;
                            c[w] += dw;
                            (c[0], c[1], c[2])
                        };
                        let q = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)];
                        let q: Vec<u32> = q.iter().map(|&c| vid(c, &mut positions)).collect();
                        if dir > 0 {
                            triangles.push([q[0], q[1], q[2]]);
                            triangles.push([q[0], q[2], q[3]]);
                        } else {
                            triangles.push([q[0], q[2], q[1]]);
                            triangles.push([q[0], q[3], q[2]]);
                        }
                    }
                }
            }
        }
    }
    let mut m = Mesh {
        positions,
        triangles,
        ..Default::default()
    };
    m.normals = crate::geom::vertex_normals(&m);
    m
}

fn seg_dist(p: &V3, a: &V3, b: &V3) -> f64 {
    let ab = b - a;
    let t = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
    (p - (a + ab * t)).norm()
}

type Capsule = (V3, V3, f64);

fn capsules_mesh(caps: &[Capsule], h: f64) -> Mesh {
    let lo = caps
        .iter()
        .map(|c| c.0.inf(&c.1) - V3::repeat(c.2))
        .fold(V3::repeat(f64::INFINITY), |a, b| a.inf(&b))
        - V3::repeat(h);
    let hi = caps
        .iter()
        .map(|c| c.0.sup(&c.1) + V3::repeat(c.2))
        .fold(V3::repeat(f64::NEG_INFINITY), |a, b| a.sup(&b));
    let inside = |p: &V3| caps.iter().any(|(a, b, r)| seg_dist(p, a, b) < *r);
    voxel_surface(&inside, lo, hi, h)
}

fn still(mesh: &Mesh, frames: usize) -> Trajectory {
    Trajectory {
        positions: vec![mesh.positions.clone(); frames],
        ..Default::default()
    }
}

fn degrees(s: &CurveSkeleton) -> Vec<usize> {
    let mut d = vec![0; s.nodes.len()];
    for e in &s.edges {
        d[e[0] as usize] += 1;
        d[e[1] as usize] += 1;
    }
    d
}

fn n_components(s: &CurveSkeleton) -> usize {
    let mut sk = Skel::default();
    for p in &s.nodes {
        sk.add(*p);
    }
    for e in &s.edges {
        sk.connect(e[0], e[1]);
    }
    sk.components().1
}

fn check_partition(mesh: &Mesh, s: &CurveSkeleton) {
    assert_eq!(s.vertex_node.len(), mesh.positions.len());
    assert!(s.vertex_node.iter().all(|&l| (l as usize) < s.nodes.len()));
}

/// Keep only the triangles facing a camera on the −z side (what one depth view sees).
fn front_half(m: &Mesh) -> Mesh {
    // Voxel faces are axis-aligned: judge visibility by vertex normals smoothed over the surface.
    let g = PosGraph::from_triangles(m.positions.clone(), &m.triangles);
    let mut nrm = crate::geom::vertex_normals(m);
    for _ in 0..4 {
        nrm = (0..g.len() as u32)
            .map(|v| {
                let s: V3 =
                    g.neighbors(v).iter().map(|&w| nrm[w as usize]).sum::<V3>() + nrm[v as usize];
                s.normalize()
            })
            .collect();
    }
    let tris: Vec<[u32; 3]> = m
        .triangles
        .iter()
        .copied()
        .filter(|t| t.iter().map(|&i| nrm[i as usize].z).sum::<f64>() < 0.0)
        .collect();
    let mut used = vec![u32::MAX; m.positions.len()];
    let mut pos = Vec::new();
    let triangles = tris
        .iter()
        .map(|t| {
            t.map(|i| {
                if used[i as usize] == u32::MAX {
                    used[i as usize] = pos.len() as u32;
                    pos.push(m.positions[i as usize]);
                }
                used[i as usize]
            })
        })
        .collect();
    let mut out = Mesh {
        positions: pos,
        triangles,
        ..Default::default()
    };
    out.normals = crate::geom::vertex_normals(&out);
    out
}

fn four_legged() -> (Vec<Capsule>, Vec<V3>, usize) {
    let body = (V3::new(-0.5, 0.0, 0.0), V3::new(0.5, 0.0, 0.0), 0.15);
    let mut caps = vec![body];
    for x in [-0.38, 0.38] {
        for z in [-0.1, 0.1] {
            caps.push((V3::new(x, -0.05, z), V3::new(x, -0.6, z), 0.055));
        }
    }
    caps.push((V3::new(0.5, 0.0, 0.0), V3::new(0.75, 0.25, 0.0), 0.1)); // head
    caps.push((V3::new(-0.5, 0.0, 0.0), V3::new(-0.85, 0.12, 0.0), 0.055)); // tail
    let hips = vec![V3::new(-0.38, -0.05, 0.0), V3::new(0.38, -0.05, 0.0)];
    (caps, hips, 6)
}

#[test]
fn capsule_gives_one_chain_along_the_axis() {
    let m = capsules_mesh(
        &[(V3::new(-0.6, 0.0, 0.0), V3::new(0.6, 0.0, 0.0), 0.1)],
        0.025,
    );
    let s = curve_skeleton(&m, &still(&m, 2), None, &SkeletonOptions::default()).unwrap();
    check_partition(&m, &s);
    let d = degrees(&s);
    assert!(s.nodes.len() >= 5, "{} nodes", s.nodes.len());
    assert!(d.iter().all(|&x| x <= 2), "branching: {d:?}");
    assert_eq!(d.iter().filter(|&&x| x == 1).count(), 2);
    assert_eq!(s.edges.len(), s.nodes.len() - 1);
    for p in &s.nodes {
        assert!(p.yz().norm() < 0.05, "node off axis: {p}");
    }
    let (mn, mx) = s
        .nodes
        .iter()
        .fold((1e9, -1e9), |(a, b), p| (p.x.min(a), p.x.max(b)));
    assert!(mx - mn > 0.8, "skeleton spans only {}", mx - mn);
}

#[test]
fn bent_chain_has_no_branches() {
    let a = V3::new(0.0, 0.0, 0.0);
    let b = V3::new(0.6, 0.0, 0.0);
    let c = V3::new(0.9, 0.5, 0.0);
    let d = V3::new(0.9, 0.5, 0.6);
    let m = capsules_mesh(&[(a, b, 0.09), (b, c, 0.09), (c, d, 0.09)], 0.025);
    let s = curve_skeleton(&m, &still(&m, 2), None, &SkeletonOptions::default()).unwrap();
    check_partition(&m, &s);
    let deg = degrees(&s);
    assert!(deg.iter().all(|&x| x <= 2), "branching: {deg:?}");
    assert_eq!(deg.iter().filter(|&&x| x == 1).count(), 2);
    // Both bends are near skeleton nodes.
    for k in [b, c] {
        let near = s.nodes.iter().map(|p| (p - k).norm()).fold(1e9, f64::min);
        assert!(near < 0.12, "bend {k} is {near} from the skeleton");
    }
}

fn check_four_legged(m: &Mesh, hips: &[V3], leaves: usize, tol: f64) -> CurveSkeleton {
    let s = curve_skeleton(m, &still(m, 2), None, &SkeletonOptions::default()).unwrap();
    check_partition(m, &s);
    let d = degrees(&s);
    let nl = d.iter().filter(|&&x| x == 1).count();
    assert_eq!(nl, leaves, "leaves: degrees {d:?}");
    assert_eq!(n_components(&s), 1);
    assert_eq!(s.edges.len(), s.nodes.len() - 1, "not a tree");
    for h in hips {
        let near = (0..s.nodes.len())
            .filter(|&j| d[j] >= 3)
            .map(|j| (s.nodes[j] - h).norm())
            .fold(1e9, f64::min);
        assert!(near < tol, "no junction within {tol} of hip {h}: {near}");
    }
    s
}

#[test]
fn four_legged_toy_has_six_leaves_and_hip_junctions() {
    let (caps, hips, leaves) = four_legged();
    let m = capsules_mesh(&caps, 0.025);
    check_four_legged(&m, &hips, leaves, 0.2);
}

#[test]
fn front_half_of_four_legged_toy_still_works() {
    let (caps, hips, leaves) = four_legged();
    let m = front_half(&capsules_mesh(&caps, 0.025));
    check_four_legged(&m, &hips, leaves, 0.25);
}

#[test]
fn half_capsule_surface_gives_a_chain() {
    let m = front_half(&capsules_mesh(
        &[(V3::new(-0.6, 0.0, 0.0), V3::new(0.6, 0.0, 0.0), 0.1)],
        0.025,
    ));
    let s = curve_skeleton(&m, &still(&m, 2), None, &SkeletonOptions::default()).unwrap();
    check_partition(&m, &s);
    let d = degrees(&s);
    assert!(d.iter().all(|&x| x <= 2), "branching: {d:?}");
    let (mn, mx) = s
        .nodes
        .iter()
        .fold((1e9, -1e9), |(a, b), p| (p.x.min(a), p.x.max(b)));
    assert!(mx - mn > 0.8, "skeleton spans only {}", mx - mn);
}

#[test]
fn torus_loop_is_collapsed() {
    // A ring (torus, R 0.4, r 0.08) with a handle stick.
    let inside = |p: &V3| {
        let q = V3::new(p.x, 0.0, p.z);
        let ring = q.norm() > 1e-9 && (p - q.normalize() * 0.4).norm() < 0.08;
        ring || seg_dist(p, &V3::new(0.4, 0.0, 0.0), &V3::new(1.0, 0.0, 0.0)) < 0.08
    };
    let m = voxel_surface(
        &inside,
        V3::new(-0.55, -0.15, -0.55),
        V3::new(1.15, 0.15, 0.55),
        0.025,
    );
    let s = curve_skeleton(&m, &still(&m, 2), None, &SkeletonOptions::default()).unwrap();
    check_partition(&m, &s);
    assert_eq!(n_components(&s), 1);
    assert_eq!(s.edges.len(), s.nodes.len() - 1, "a cycle survived");
    // The collapsed ring sits near its centre and the handle reaches out to x ≈ 1.
    let near = s.nodes.iter().map(|p| p.norm()).fold(1e9, f64::min);
    assert!(near < 0.15, "no node near the ring centre: {near}");
    let far = s.nodes.iter().map(|p| p.x).fold(-1e9, f64::max);
    assert!(far > 0.8, "handle missing: {far}");
}

/// Two capsules with a gap (an occluded joint), moving as one articulated limb.
fn two_pieces(bend_far: bool) -> (Mesh, Trajectory) {
    let m1 = capsules_mesh(
        &[(V3::new(-0.8, 0.0, 0.0), V3::new(-0.1, 0.0, 0.0), 0.09)],
        0.025,
    );
    let m2 = capsules_mesh(
        &[(V3::new(0.1, 0.0, 0.0), V3::new(0.8, 0.0, 0.0), 0.09)],
        0.025,
    );
    let off = m1.positions.len() as u32;
    let mut m = m1.clone();
    m.positions.extend(m2.positions.iter().copied());
    m.triangles
        .extend(m2.triangles.iter().map(|t| t.map(|i| i + off)));
    m.normals = crate::geom::vertex_normals(&m);
    let frames = 5;
    let positions = (0..frames)
        .map(|t| {
            let ang = 0.15 * t as f64;
            let rot = nalgebra::Rotation3::from_axis_angle(&V3::z_axis(), ang);
            m.positions
                .iter()
                .enumerate()
                .map(|(v, p)| {
                    if v < off as usize {
                        *p
                    } else if bend_far {
                        // The second piece flies away: link length varies by far more than 4×.
                        p + V3::new(3.0 * t as f64, 0.0, 0.0)
                    } else {
                        rot * p
                    }
                })
                .collect()
        })
        .collect();
    (
        m,
        Trajectory {
            positions,
            ..Default::default()
        },
    )
}

#[test]
fn separated_components_get_linked() {
    let (m, traj) = two_pieces(false);
    let s = curve_skeleton(&m, &traj, None, &SkeletonOptions::default()).unwrap();
    check_partition(&m, &s);
    assert_eq!(n_components(&s), 1);
    let d = degrees(&s);
    assert!(d.iter().all(|&x| x <= 2), "branching: {d:?}");
}

#[test]
fn link_with_large_length_variation_is_rejected() {
    let (m, traj) = two_pieces(true);
    let s = curve_skeleton(&m, &traj, None, &SkeletonOptions::default()).unwrap();
    check_partition(&m, &s);
    assert_eq!(n_components(&s), 2);
}

#[test]
fn linking_in_pixel_space_with_camera() {
    // Shift the scene 3 m in front of the default camera; pixel indices from the projection.
    let (mut m, mut traj) = two_pieces(false);
    let cam = Camera::transfer4d_default();
    let shift = V3::new(0.0, 0.0, 3.0);
    for p in &mut m.positions {
        *p += shift;
    }
    for f in &mut traj.positions {
        for p in f.iter_mut() {
            *p += shift;
        }
    }
    m.pixel = m
        .positions
        .iter()
        .map(|p| {
            let (u, v, _) = cam.project(p);
            (v.round() as u32) * cam.width + u.round() as u32
        })
        .collect();
    let s = curve_skeleton(&m, &traj, Some(&cam), &SkeletonOptions::default()).unwrap();
    check_partition(&m, &s);
    assert_eq!(n_components(&s), 1);
}

#[test]
fn simplified_large_component_maps_every_vertex() {
    let m = capsules_mesh(
        &[(V3::new(-0.6, 0.0, 0.0), V3::new(0.6, 0.0, 0.0), 0.1)],
        0.025,
    );
    let o = SkeletonOptions {
        max_vertices: m.positions.len() / 3,
        ..Default::default()
    };
    let s = curve_skeleton(&m, &still(&m, 2), None, &o).unwrap();
    check_partition(&m, &s);
    assert!(degrees(&s).iter().all(|&x| x <= 2));
    let (c, map) = cluster_vertices(&m.positions, 500);
    assert!(c.len() <= 500 && c.len() > 250, "{} clusters", c.len());
    assert!(map.iter().all(|&i| (i as usize) < c.len()));
}

#[test]
fn errors_for_empty_mesh_and_mismatched_trajectory() {
    let e = curve_skeleton(
        &Mesh::default(),
        &Trajectory::default(),
        None,
        &SkeletonOptions::default(),
    );
    assert!(matches!(e, Err(NodeError::Invalid(m)) if m.contains("no vertices")));
    let m = capsules_mesh(&[(V3::zeros(), V3::x(), 0.1)], 0.05);
    let mut t = still(&m, 2);
    t.positions[1].pop();
    let e = curve_skeleton(&m, &t, None, &SkeletonOptions::default());
    assert!(matches!(e, Err(NodeError::Invalid(m)) if m.contains("frame 1")));
    let e = curve_skeleton(
        &m,
        &Trajectory::default(),
        None,
        &SkeletonOptions::default(),
    );
    assert!(matches!(e, Err(NodeError::Invalid(m)) if m.contains("no frames")));
}

#[test]
fn separator_on_a_cylinder_is_a_ring() {
    let m = capsules_mesh(
        &[(V3::new(-0.6, 0.0, 0.0), V3::new(0.6, 0.0, 0.0), 0.1)],
        0.025,
    );
    let g = PosGraph::from_triangles(m.positions.clone(), &m.triangles);
    let seed = (0..g.len() as u32)
        .min_by(|&a, &b| {
            g.pos[a as usize]
                .x
                .abs()
                .total_cmp(&g.pos[b as usize].x.abs())
        })
        .unwrap();
    let seps = find_separators(
        &g,
        &LsParams {
            sampling: false,
            ..Default::default()
        },
    );
    let sep = seps.iter().find(|s| s.nodes.contains(&seed)).unwrap();
    // Minimal separator of a tube: a thin ring around the axis.
    let xs: Vec<f64> = sep.nodes.iter().map(|&v| g.pos[v as usize].x).collect();
    let span = xs.iter().cloned().fold(-1e9, f64::max) - xs.iter().cloned().fold(1e9, f64::min);
    assert!(span < 0.1, "separator spans {span} along the axis");
    assert!(sep.quality > 0.5, "quality {}", sep.quality);
}

#[test]
fn placement_lowers_eq7_energy() {
    let m = capsules_mesh(
        &[(V3::new(-0.6, 0.0, 0.0), V3::new(0.6, 0.0, 0.0), 0.1)],
        0.025,
    );
    let k = 6;
    let label: Vec<u32> = m
        .positions
        .iter()
        .map(|p| (((p.x + 0.71) / 1.42 * k as f64) as u32).min(k as u32 - 1))
        .collect();
    let init: Vec<V3> = (0..k)
        .map(|j| V3::new(-0.6 + 0.24 * j as f64, 0.05, 0.03))
        .collect();
    let edges: Vec<[u32; 2]> = (0..k as u32 - 1).map(|j| [j, j + 1]).collect();
    let w = placement::PlacementWeights::default();
    let x = placement::place_nodes(&init, &edges, &m.positions, &m.normals, &label, &w);
    let e0 = placement::energy(&init, &edges, &m.positions, &m.normals, &label, &w);
    let e1 = placement::energy(&x, &edges, &m.positions, &m.normals, &label, &w);
    assert!(e1 < e0, "{e1} ≥ {e0}");
    // The cpp term pulls nodes onto the axis.
    for p in &x[1..k - 1] {
        assert!(p.yz().norm() < 0.02, "{p}");
    }
}

#[test]
fn node_adapter_cooks() {
    let m = capsules_mesh(
        &[(V3::new(-0.6, 0.0, 0.0), V3::new(0.6, 0.0, 0.0), 0.1)],
        0.03,
    );
    let t = still(&m, 2);
    let mut vals = std::collections::BTreeMap::new();
    vals.insert("mesh".to_string(), t4d_runtime::Value::encode(m).unwrap().0);
    vals.insert(
        "trajectory".to_string(),
        t4d_runtime::Value::encode(t).unwrap().0,
    );
    let ctx = CookCtx::standalone("skel", Default::default());
    assert!(CurveSkeletonNode
        .cook(&ctx, &Inputs::from_values(vals))
        .is_ok());
}

/// Writes /tmp/t4d_four_legged_skeleton.png (x–y projection: mesh vertices grey, nodes red, edges black).
#[test]
#[ignore]
fn plot_four_legged() {
    let (caps, _, _) = four_legged();
    let m = capsules_mesh(&caps, 0.025);
    let s = curve_skeleton(&m, &still(&m, 2), None, &SkeletonOptions::default()).unwrap();
    let d = degrees(&s);
    for (j, p) in s.nodes.iter().enumerate() {
        println!(
            "node {j}: ({:.3}, {:.3}, {:.3}) degree {}",
            p.x, p.y, p.z, d[j]
        );
    }
    let (w, h) = (800usize, 600usize);
    let mut img = vec![255u8; w * h * 3];
    let to = |p: &V3| {
        (
            ((p.x + 1.0) / 2.0 * w as f64) as i64,
            ((0.5 - p.y) / 1.5 * h as f64) as i64,
        )
    };
    let put = |img: &mut Vec<u8>, x: i64, y: i64, c: [u8; 3]| {
        if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
            let i = (y as usize * w + x as usize) * 3;
            img[i..i + 3].copy_from_slice(&c);
        }
    };
    for p in &m.positions {
        let (x, y) = to(p);
        put(&mut img, x, y, [190, 190, 190]);
    }
    for e in &s.edges {
        let (a, b) = (s.nodes[e[0] as usize], s.nodes[e[1] as usize]);
        for i in 0..=200 {
            let (x, y) = to(&(a + (b - a) * (i as f64 / 200.0)));
            put(&mut img, x, y, [0, 0, 0]);
        }
    }
    for p in &s.nodes {
        let (x, y) = to(p);
        for dx in -3..=3 {
            for dy in -3..=3 {
                put(&mut img, x + dx, y + dy, [220, 0, 0]);
            }
        }
    }
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w as u32, h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header().unwrap();
        wr.write_image_data(&img).unwrap();
    }
    std::fs::write("/tmp/t4d_four_legged_skeleton.png", bytes).unwrap();
}

fn read_off_obj(path: &str) -> Option<Mesh> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    if path.ends_with(".off") {
        let mut toks = text
            .lines()
            .filter(|l| !l.trim_start().starts_with('#'))
            .flat_map(|l| l.split_whitespace())
            .skip(1);
        let nv: usize = toks.next()?.parse().ok()?;
        let nf: usize = toks.next()?.parse().ok()?;
        toks.next();
        for _ in 0..nv {
            let c: Vec<f64> = (0..3).filter_map(|_| toks.next()?.parse().ok()).collect();
            positions.push(V3::new(c[0], c[1], c[2]));
        }
        for _ in 0..nf {
            let k: usize = toks.next()?.parse().ok()?;
            let f: Vec<u32> = (0..k).filter_map(|_| toks.next()?.parse().ok()).collect();
            for i in 1..k - 1 {
                triangles.push([f[0], f[i], f[i + 1]]);
            }
        }
    } else {
        for l in text.lines() {
            let mut it = l.split_whitespace();
            match it.next() {
                Some("v") => {
                    let c: Vec<f64> = it.take(3).filter_map(|x| x.parse().ok()).collect();
                    positions.push(V3::new(c[0], c[1], c[2]));
                }
                Some("f") => {
                    let f: Vec<u32> = it
                        .filter_map(|x| x.split('/').next()?.parse::<u32>().ok())
                        .map(|i| i - 1)
                        .collect();
                    for i in 1..f.len() - 1 {
                        triangles.push([f[0], f[i], f[i + 1]]);
                    }
                }
                _ => {}
            }
        }
    }
    let m = Mesh {
        positions,
        triangles,
        ..Default::default()
    };
    Some(crate::geom::weld(&m, 1e-7).0)
}

/// Times our local separators against pygel3d's `graph.LS_skeleton` on the same graphs (written to /tmp as
/// GEL `.graph` files; run `python3 nodes/src/curve_skeleton/bench_pygel.py` on them).
#[test]
#[ignore]
fn bench_vs_pygel() {
    let mut root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data").to_string();
    if !std::path::Path::new(&root).exists() {
        // Git worktrees live one level deeper than the main clone.
        root = std::env::var("T4D_SHARED_DATA").unwrap_or_else(|_| "/work/shared/data".into());
    }
    let files = [
        "libigl-static-meshes/cow.off",
        "libigl-static-meshes/camel_b.obj",
        "libigl-elephant/elephant.obj",
        "libigl-static-meshes/armadillo.obj",
    ];
    for f in files {
        let path = format!("{root}/{f}");
        let Some(m) = read_off_obj(&path) else {
            eprintln!("skipping {path}: not found");
            continue;
        };
        let g = PosGraph::from_triangles(m.positions.clone(), &m.triangles);
        let name = f.rsplit('/').next().unwrap_or(f);
        let mut out = String::new();
        for p in &g.pos {
            out += &format!("n {} {} {}\n", p.x, p.y, p.z);
        }
        for v in 0..g.len() as u32 {
            for &w in g.neighbors(v) {
                if v < w {
                    out += &format!("c {v} {w}\n");
                }
            }
        }
        std::fs::write(format!("/tmp/t4d_bench_{name}.graph"), out).unwrap();
        for touch_grown in [true, false] {
            let t0 = std::time::Instant::now();
            let p = LsParams {
                touch_grown,
                ..Default::default()
            };
            let seps = find_separators(&g, &p);
            let nseps = seps.len();
            let s = skeleton_from_separators(&g, &pack_separators(g.len(), seps));
            let dt = t0.elapsed().as_secs_f64();
            println!(
                "BENCH {name}: {} vertices, {} edges, touch_grown {touch_grown}: ours {:.3} s, {nseps} separators grown, {} skeleton nodes, {} edges, {} threads",
                g.len(),
                g.edge_count(),
                dt,
                s.nodes.len(),
                s.edges.len(),
                rayon::current_num_threads()
            );
        }
    }
}

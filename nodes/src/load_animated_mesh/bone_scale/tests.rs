use super::super::gltf_scene::{clips, open, read_scene, sample_clip, world_matrices};
use super::super::{load_animated_mesh, load_animated_mesh_variant, open_edge_count};
use super::*;
use crate::geom;
use crate::test_data::shared;
use crate::types::MeshSequence;
use std::path::PathBuf;
use t4d_runtime::prelude::*;

fn fox() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/fox/Fox.glb"))
}
fn horse() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/horse/Horse.glb"
    ))
}
fn load_variant(path: &Path, spec: &str) -> (Scene, Variant, Vec<Clip>) {
    let asset = open(path).unwrap();
    let scene = read_scene(&asset).unwrap();
    let v = Variant::from_spec(&scene, &node_names(&asset), spec, path).unwrap();
    (scene, v, clips(&asset).unwrap())
}
fn node_index(path: &Path, name: &str) -> usize {
    let asset = open(path).unwrap();
    node_names(&asset)
        .iter()
        .position(|n| n.as_deref() == Some(name))
        .unwrap()
}
/// Nodes of the subtree rooted at `root` (inclusive).
fn subtree(parents: &[Option<usize>], root: usize) -> Vec<bool> {
    (0..parents.len())
        .map(|mut j| loop {
            if j == root {
                break true;
            }
            match parents[j] {
                Some(p) => j = p,
                None => break false,
            }
        })
        .collect()
}
/// Per stored vertex (primitives concatenated, as the unwelded sequence): its (joint node, weight) pairs.
fn vertex_joints(scene: &Scene) -> Vec<Vec<(usize, f64)>> {
    scene
        .primitives
        .iter()
        .flat_map(|p| {
            p.skin_weights.iter().map(move |sw| {
                sw.iter()
                    .filter_map(|&(k, w)| {
                        let s = &scene.skins[p.skin?];
                        Some((*s.joints.get(k as usize)?, w))
                    })
                    .collect::<Vec<_>>()
            })
        })
        .collect()
}
fn origin_of(m: &M4) -> V3 {
    origin(m)
}
fn assert_finite(seq: &MeshSequence) {
    assert!(seq
        .frames
        .iter()
        .flatten()
        .all(|p| p.iter().all(|c| c.is_finite())));
}

#[test]
fn parse_entries_and_last_entry_wins() {
    let e = parse(" Leg = 1.5, ,#12=0.8,Tail=2e-1,").unwrap();
    assert_eq!(
        e,
        vec![
            Entry {
                key: JointKey::Name("Leg".into()),
                factor: 1.5
            },
            Entry {
                key: JointKey::Index(12),
                factor: 0.8
            },
            Entry {
                key: JointKey::Name("Tail".into()),
                factor: 0.2
            },
        ]
    );
    assert!(parse("").unwrap().is_empty() && parse(" , ").unwrap().is_empty());
    let asset = open(&fox()).unwrap();
    let scene = read_scene(&asset).unwrap();
    let names = node_names(&asset);
    let f = resolve(
        &parse("Leg=1.5,LeftLeg02=1,#4=0.9").unwrap(),
        &scene,
        &names,
        &fox(),
    )
    .unwrap();
    let at = |n: &str| f[node_index(&fox(), n)];
    assert_eq!(at("b_LeftLeg01_015"), 1.5);
    assert_eq!(at("b_RightLeg02_020"), 1.5);
    assert_eq!(at("b_LeftLeg02_016"), 1.0);
    assert_eq!(at("b_Hip_01"), 0.9);
    assert_eq!(at("b_LeftFoot01_017"), 1.0);
    // Case-sensitive.
    assert!(resolve(&parse("leg=2").unwrap(), &scene, &names, &fox()).is_err());
}

#[test]
fn all_ones_reproduces_the_original_exactly() {
    let a = load_animated_mesh(&fox(), "Walk", 30.0, 0, 1.0, true).unwrap();
    let b = load_animated_mesh_variant(&fox(), "Walk", 30.0, 0, 1.0, true, "Leg=1.0").unwrap();
    assert_eq!(a, b);
    let a = load_animated_mesh(&fox(), "Run", 30.0, 8, 2.0, false).unwrap();
    let b = load_animated_mesh_variant(
        &fox(),
        "Run",
        30.0,
        8,
        2.0,
        false,
        "b_LeftLeg01=1, Tail=1.0, #4=1",
    )
    .unwrap();
    assert_eq!(a, b);
    // A factor a hair from 1 stays a hair from the original.
    let c =
        load_animated_mesh_variant(&fox(), "Run", 30.0, 8, 2.0, false, "Leg=1.000000001").unwrap();
    let ext = geom::bbox_diagonal(&a.mesh.positions);
    for (fa, fc) in a.frames.iter().zip(&c.frames) {
        let d = fa
            .iter()
            .zip(fc)
            .map(|(x, y)| (x - y).norm())
            .fold(0.0, f64::max);
        assert!(d < 1e-6 * ext, "{d}");
    }
    let dir = tempfile::tempdir().unwrap();
    let path = super::super::tests::two_joint_gltf(dir.path());
    let a = load_animated_mesh(&path, "bend", 4.0, 5, 1.0, false).unwrap();
    let b = load_animated_mesh_variant(&path, "bend", 4.0, 5, 1.0, false, "#0=1,#1=1").unwrap();
    assert_eq!(a, b);
}

#[test]
fn analytic_two_joint_root_and_leaf_stretch() {
    let dir = tempfile::tempdir().unwrap();
    let path = super::super::tests::two_joint_gltf(dir.path());
    let close = |a: &V3, b: V3| (a - b).norm() < 1e-6;
    // Root joint 0 × 2: its child joint 1 moves from y = 1 to y = 2, the mesh part of joint 0 stretches 2× in y.
    let s = load_animated_mesh_variant(&path, "bend", 4.0, 5, 1.0, false, "#0=2").unwrap();
    let f0 = &s.frames[0];
    assert!(close(&f0[0], V3::new(0.0, 1.0, 0.0)), "{:?}", f0[0]);
    assert!(close(&f0[1], V3::new(0.0, 3.0, 0.0)), "{:?}", f0[1]);
    assert!(close(&f0[2], V3::new(1.0, 2.0, 0.0)), "{:?}", f0[2]);
    // t = 0.25: joint 1 (now at y = 2) rotated 22.5° about z.
    let a = std::f64::consts::PI / 8.0;
    assert!(close(
        &s.frames[1][1],
        V3::new(-a.sin(), 2.0 + a.cos(), 0.0)
    ));
    // t = 1: joint 1 at 90°, the root stepped to z = 3 (root translation unchanged).
    let f4 = &s.frames[4];
    assert!(close(&f4[0], V3::new(0.0, 1.0, 3.0)), "{:?}", f4[0]);
    assert!(close(&f4[1], V3::new(-1.0, 2.0, 3.0)), "{:?}", f4[1]);
    assert!(close(&f4[2], V3::new(0.5, 2.5, 3.0)), "{:?}", f4[2]);
    // Leaf joint 1 × 2: stretched along the direction from its parent (y), about its own origin y = 1.
    let s = load_animated_mesh_variant(&path, "bend", 4.0, 5, 1.0, false, "#1=2").unwrap();
    let f0 = &s.frames[0];
    assert!(close(&f0[0], V3::new(0.0, 0.5, 0.0)) && close(&f0[1], V3::new(0.0, 3.0, 0.0)));
    assert!(close(&f0[2], V3::new(1.0, 1.0, 0.0)), "{:?}", f0[2]);
    let f4 = &s.frames[4];
    assert!(close(&f4[1], V3::new(-2.0, 1.0, 3.0)), "{:?}", f4[1]);
    assert!(close(&f4[0], V3::new(0.0, 0.5, 3.0)), "{:?}", f4[0]);
}

#[test]
fn fox_stretched_leg_is_longer_with_the_same_local_rotations() {
    let (scene, v, clips) = load_variant(&fox(), "b_LeftLeg01=1.5");
    let c = clips.iter().find(|c| c.name == "Walk").unwrap();
    let leg = node_index(&fox(), "b_LeftLeg01_015");
    let knee = node_index(&fox(), "b_LeftLeg02_016");
    assert_eq!(scene.parents[knee], Some(leg));
    let below = subtree(&scene.parents, knee);
    let vj = vertex_joints(&scene);
    let carried: Vec<usize> = (0..vj.len())
        .filter(|&i| !vj[i].is_empty() && vj[i].iter().all(|&(j, _)| below[j]))
        .collect();
    assert!(carried.len() > 10, "{}", carried.len());
    let ext = geom::bbox_diagonal(&scene.stored_positions());
    let n = super::super::clip_frame_count(c.duration(), 30.0);
    for i in 0..n {
        let t = c.start + i as f64 / 30.0;
        let pose = sample_clip(c, &scene.rest, t);
        let w = world_matrices(&scene.parents, &pose);
        let vpose = v.sample(c, t);
        let w2 = v.world(&vpose);
        let d = (origin_of(&w[knee]) - origin_of(&w[leg])).norm();
        let d2 = (origin_of(&w2[knee]) - origin_of(&w2[leg])).norm();
        assert!(
            (d2 - 1.5 * d).abs() < 1e-9 * d,
            "frame {i}: {d2} vs 1.5 × {d}"
        );
        // Every joint's rotation relative to its parent is the original's.
        for j in skin_joints(&scene) {
            let Some(p) = scene.parents[j] else { continue };
            let r = linear(&(w[p].try_inverse().unwrap() * w[j]));
            let r2 = linear(&(w2[p].try_inverse().unwrap() * w2[j]));
            assert!((r - r2).norm() < 1e-9, "frame {i} joint {j}");
        }
        // The leg's descendants (and the mesh they carry) moved rigidly along: shifted by the knee's shift.
        let shift = origin_of(&w2[knee]) - origin_of(&w[knee]);
        assert!(shift.norm() > 0.1 * d, "{shift:?}");
        let x = gltf_scene::evaluate(&scene, &pose);
        let x2 = v.evaluate(&vpose);
        for &k in &carried {
            assert!(
                (x2[k] - x[k] - shift).norm() < 1e-5 * ext,
                "frame {i} vertex {k}"
            );
        }
    }
    // Rest mesh: relative to the leg's bone line (joint origin, axis towards the knee), every vertex keeps its
    // perpendicular offset, and its axial coordinate `s` grows by Σ_j w_j c_j with c = 0.5 s for the leg joint
    // (stretched about its origin), 0.5 L for the joints below the knee (shifted by the longer segment), 0 else.
    let w = world_matrices(&scene.parents, &scene.rest);
    let o = origin_of(&w[leg]);
    let bone = origin_of(&w[knee]) - o;
    let (len, axis) = (bone.norm(), bone.normalize());
    let x = gltf_scene::evaluate(&scene, &scene.rest);
    let x2 = v.evaluate(&v.scene.rest);
    let perp = |p: V3| p - axis * p.dot(&axis);
    let (mut on_leg, mut grown) = (0, 0.0f64);
    for k in 0..vj.len() {
        let (a, b) = (x[k] - o, x2[k] - o);
        assert!((perp(b) - perp(a)).norm() < 1e-4 * ext, "vertex {k}");
        let total: f64 = vj[k].iter().map(|&(_, wt)| wt).sum();
        let expected: f64 = vj[k]
            .iter()
            .map(|&(j, wt)| {
                wt / total
                    * if j == leg {
                        0.5 * a.dot(&axis)
                    } else if below[j] {
                        0.5 * len
                    } else {
                        0.0
                    }
            })
            .sum();
        assert!(
            (b.dot(&axis) - a.dot(&axis) - expected).abs() < 1e-4 * ext,
            "vertex {k}"
        );
        // (The low-poly Fox gives the leg joint at most half of a vertex.)
        if vj[k].iter().any(|&(j, wt)| j == leg && wt >= 0.4 * total) {
            on_leg += 1;
            grown = grown.max(b.dot(&axis) - a.dot(&axis));
        }
    }
    assert!(on_leg > 5 && grown > 0.1 * len, "{on_leg} {grown}");
}

#[test]
fn fox_leg_stretch_keeps_topology_and_the_unscaled_body() {
    let a = load_animated_mesh(&fox(), "Walk", 30.0, 0, 1.0, true).unwrap();
    let b =
        load_animated_mesh_variant(&fox(), "Walk", 30.0, 0, 1.0, true, "b_LeftLeg01=1.5").unwrap();
    assert_finite(&b);
    assert_eq!(a.mesh.triangles, b.mesh.triangles);
    assert_eq!(a.frames.len(), b.frames.len());
    assert_eq!(b.mesh.positions.len(), 290);
    assert_eq!(b.frames[0], b.mesh.positions);
    assert_eq!(open_edge_count(&b.mesh.triangles), 0);
    assert_eq!(geom::components(290, &b.mesh.triangles).1, 1);
    let (ea, eb) = (
        geom::bbox_diagonal(&a.mesh.positions),
        geom::bbox_diagonal(&b.mesh.positions),
    );
    assert!(eb > ea && eb < 1.5 * ea, "{ea} {eb}");
    // Unwelded, vertex by vertex: everything not skinned to the leg subtree is untouched (so the head keeps its
    // shape and place); the leg moved.
    let (scene, v, clips) = load_variant(&fox(), "b_LeftLeg01=1.5");
    let c = clips.iter().find(|c| c.name == "Walk").unwrap();
    let leg = node_index(&fox(), "b_LeftLeg01_015");
    let head = node_index(&fox(), "b_Head_05");
    let legs = subtree(&scene.parents, leg);
    let vj = vertex_joints(&scene);
    let outside: Vec<usize> = (0..vj.len())
        .filter(|&i| vj[i].iter().all(|&(j, _)| !legs[j]))
        .collect();
    let head_v: Vec<usize> = (0..vj.len())
        .filter(|&i| vj[i].iter().all(|&(j, _)| j == head))
        .collect();
    assert!(head_v.len() > 5, "{}", head_v.len());
    let mut moved = 0.0f64;
    for i in 0..10 {
        let t = c.start + i as f64 / 15.0;
        let x = gltf_scene::evaluate(&scene, &sample_clip(c, &scene.rest, t));
        let x2 = v.evaluate(&v.sample(c, t));
        for &k in &outside {
            assert_eq!(x[k], x2[k], "frame {i} vertex {k}");
        }
        for (p, q) in head_v.iter().zip(head_v.iter().skip(1)) {
            assert_eq!((x[*p] - x[*q]).norm(), (x2[*p] - x2[*q]).norm());
        }
        moved = moved.max(
            x.iter()
                .zip(&x2)
                .map(|(p, q)| (p - q).norm())
                .fold(0.0, f64::max),
        );
    }
    assert!(moved > 0.05 * ea, "{moved}");
}

#[test]
fn bone_scale_errors_name_the_param() {
    let e = |path: &Path, spec: &str| {
        load_animated_mesh_variant(path, "0", 30.0, 2, 1.0, true, spec)
            .unwrap_err()
            .to_string()
    };
    let m = e(&fox(), "Wing=1.5");
    assert!(
        m.contains("bone_scale") && m.contains("Wing") && m.contains("#4 b_Hip_01"),
        "{m}"
    );
    assert!(m.contains("b_LeftLeg01_015"), "{m}");
    for bad in [
        "Leg=0", "Leg=-1", "Leg=abc", "Leg=inf", "Leg=NaN", "Leg", "=2", "#x=2",
    ] {
        let m = e(&fox(), bad);
        assert!(m.contains("param `bone_scale`"), "{bad}: {m}");
    }
    // #1 is the mesh node, #99 no node: neither is a skin joint.
    for bad in ["#1=2", "#99=2"] {
        let m = e(&fox(), bad);
        assert!(m.contains("matches no skin joint"), "{bad}: {m}");
    }
    let m = e(&horse(), "Leg=1.5");
    assert!(m.contains("bone_scale") && m.contains("no skin"), "{m}");
    // .anime
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tet.anime");
    let a = super::super::Anime {
        triangles: vec![[0, 1, 2]],
        frames: vec![vec![V3::zeros(), V3::x(), V3::y()]; 2],
    };
    std::fs::write(&path, super::super::encode_anime(&a).unwrap()).unwrap();
    let m = e(&path, "Leg=1.5");
    assert!(m.contains("bone_scale") && m.contains("no skin"), "{m}");
    assert!(load_animated_mesh_variant(&path, "0", 30.0, 2, 1.0, true, " ").is_ok());
    // Through the node.
    let mut pm = t4d_runtime::ParamMap::new();
    pm.insert(
        "path".into(),
        t4d_runtime::ParamValue::Str(fox().to_string_lossy().into()),
    );
    pm.insert("frames".into(), t4d_runtime::ParamValue::Int(2));
    pm.insert(
        "bone_scale".into(),
        t4d_runtime::ParamValue::Str("Leg=1.5,Tail=0.6".into()),
    );
    let node = super::super::LoadAnimatedMesh;
    assert!(node
        .cook(&CookCtx::standalone("load", pm.clone()), &Inputs::default())
        .is_ok());
    pm.insert(
        "bone_scale".into(),
        t4d_runtime::ParamValue::Str("Leg=0".into()),
    );
    let m = node
        .cook(&CookCtx::standalone("load", pm), &Inputs::default())
        .err()
        .unwrap()
        .to_string();
    assert!(m.contains("bone_scale"), "{m}");
    assert!(node.info().params.iter().any(|p| p.name == "bone_scale"));
}

/// The unnamed skeletons of CesiumMan and RiggedFigure: pelvis #2; legs #3→#4→#5→#6 and #7→#8→#9→#10 (upper
/// leg, lower leg, foot, toes); spine #11→#12 (chest) → neck #19→#20; arms from the chest #13→#14→#15 and
/// #16→#17→#18 (upper arm, forearm, hand).
#[test]
fn cesium_man_and_rigged_figure_limb_joints() {
    for rel in [
        "khronos-cesiumman/CesiumMan.glb",
        "khronos-riggedfigure/RiggedFigure.glb",
    ] {
        let Some(p) = shared(rel) else { continue };
        let asset = open(&p).unwrap();
        let scene = read_scene(&asset).unwrap();
        let par = |j: usize| scene.parents[j];
        for (chain, from) in [
            ([3usize, 4, 5, 6], 2usize),
            ([7, 8, 9, 10], 2),
            ([13, 14, 15, 15], 12),
            ([16, 17, 18, 18], 12),
        ] {
            assert_eq!(par(chain[0]), Some(from), "{rel}");
            for k in 1..3 {
                assert_eq!(par(chain[k]), Some(chain[k - 1]), "{rel}");
            }
        }
        assert_eq!(par(11), Some(2));
        assert_eq!(par(12), Some(11));
        let w = world_matrices(&scene.parents, &scene.rest);
        let y = |j: usize| origin_of(&w[j]).y;
        // Hip above knee above ankle; shoulder above elbow above wrist.
        for (a, b, c) in [(3, 4, 5), (7, 8, 9), (13, 14, 15), (16, 17, 18)] {
            assert!(y(a) > y(b) && y(b) > y(c), "{rel}: {a} {b} {c}");
        }
        let len = |a: usize, b: usize| (origin_of(&w[a]) - origin_of(&w[b])).norm();
        eprintln!(
            "{rel}: upper leg {:.3} lower leg {:.3} upper arm {:.3} forearm {:.3}",
            len(3, 4),
            len(4, 5),
            len(13, 14),
            len(14, 15)
        );
    }
}

/// Suggested cross-character variants: each loads, stays finite, and changes the bbox plausibly.
#[test]
fn suggested_variants_load_sane() {
    let mut cases: Vec<(PathBuf, &str, &str, f64)> = vec![
        (fox(), "Walk", "Leg=1.4,Foot01=1.4,Arm=1.4,Tail=0.6", 1.0),
        (fox(), "Walk", "Leg=0.7,Foot01=0.7,Arm=0.7", 1.0),
    ];
    if let Some(p) = shared("khronos-cesiumman/CesiumMan.glb") {
        cases.push((p, "0", "#3=1.3,#4=1.3,#7=1.3,#8=1.3", 1.0));
    }
    if let Some(p) = shared("khronos-riggedfigure/RiggedFigure.glb") {
        cases.push((p, "0", "#13=1.4,#14=1.4,#16=1.4,#17=1.4", 1.0));
    }
    if let Some(p) = shared("threejs-robotexpressive/RobotExpressive.glb") {
        cases.push((p, "Walking", "UpperArm=1.4,LowerArm=1.4", 1.0));
    }
    for (path, clip, spec, scale) in cases {
        let a = load_animated_mesh(&path, clip, 30.0, 20, scale, true).unwrap();
        let b = load_animated_mesh_variant(&path, clip, 30.0, 20, scale, true, spec).unwrap();
        assert_finite(&b);
        assert_eq!(a.mesh.triangles, b.mesh.triangles);
        let (lo, hi) = geom::bbox(&a.mesh.positions).unwrap();
        let (lo2, hi2) = geom::bbox(&b.mesh.positions).unwrap();
        let (ea, eb) = ((hi - lo).norm(), (hi2 - lo2).norm());
        let rms = a
            .frames
            .iter()
            .zip(&b.frames)
            .map(|(x, y)| geom::rms(x, y))
            .fold(0.0, f64::max);
        let (ca, nc) = geom::components(a.mesh.positions.len(), &a.mesh.triangles);
        let _ = ca;
        eprintln!(
            "{} `{spec}`: bbox {:.3?} → {:.3?} (diag {ea:.3} → {eb:.3}), max rms change {rms:.3}, {} vertices, {nc} components",
            path.file_name().unwrap().to_string_lossy(),
            hi - lo,
            hi2 - lo2,
            b.mesh.positions.len()
        );
        assert!(eb > 0.6 * ea && eb < 1.6 * ea, "{spec}: {ea} → {eb}");
        assert!(rms > 0.01 * ea, "{spec}: the variant should differ ({rms})");
        // Any single frame's extent stays within the same plausible range.
        for f in &b.frames {
            let e = geom::bbox_diagonal(f);
            assert!(e > 0.5 * ea && e < 2.0 * ea, "{spec}: frame extent {e}");
        }
    }
}

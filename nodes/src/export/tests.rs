// #[cfg(test)]: this whole file is test code (declared `#[cfg(test)] mod tests;` in its parent).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::Translation3;

use super::bvh::{euler_angles, euler_matrix, skeleton_swing_rotations};
use super::gltf_skin::{evaluate_gltf_skin, parse_gltf, rig_from_gltf_skin};
use super::*;
use crate::geom::pose_rig;
use crate::types::{Iso3, Mesh, Quat, Rig, V3};

/// A 3-joint chain along +y (root at 0, joints at y = 1, 2) with a small box-ish mesh around it.
fn chain_animation() -> Animation {
    let positions = vec![
        V3::new(0.1, 0.2, 0.0),
        V3::new(-0.1, 0.5, 0.1),
        V3::new(0.0, 1.5, 0.0),
        V3::new(0.1, 1.2, -0.1),
        V3::new(0.0, 1.8, 0.1),
        V3::new(0.3, 0.0, 0.0), // unweighted: stays put
    ];
    let rig = Rig {
        mesh: Mesh {
            positions,
            triangles: vec![[0, 1, 2], [2, 3, 4], [1, 3, 5]],
            ..Default::default()
        },
        joints: vec![V3::zeros(), V3::y(), V3::new(0.0, 2.0, 0.0)],
        parents: vec![None, Some(0), Some(1)],
        source_joint: vec![0, 1, 2],
        embedded: vec![true; 3],
        weights: vec![
            vec![(1, 0.7), (0, 0.3)],
            vec![(1, 1.0)],
            vec![(2, 1.0)],
            vec![(2, 0.6), (1, 0.4)],
            vec![(2, 1.0)],
            vec![],
        ],
    };
    let frames = 5;
    let mut local_rotations = Vec::new();
    let mut root_translation = Vec::new();
    for t in 0..frames {
        let s = t as f64 / (frames - 1) as f64;
        local_rotations.push(vec![
            Quat::from_axis_angle(&V3::y_axis(), 0.4 * s),
            Quat::from_axis_angle(&V3::z_axis(), std::f64::consts::FRAC_PI_2 * s),
            Quat::from_axis_angle(&V3::x_axis(), -0.8 * s),
        ]);
        root_translation.push(V3::new(0.5 * s, 0.0, -0.2 * s));
    }
    let (joint_positions, vertices) = local_rotations
        .iter()
        .zip(&root_translation)
        .map(|(r, t)| pose_rig(&rig, r, t))
        .unzip();
    Animation {
        rig,
        fps: 10.0,
        local_rotations,
        root_translation,
        joint_offsets: Vec::new(),
        joint_positions,
        vertices,
    }
}

fn max_err(a: &[V3], b: &[V3]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).norm())
        .fold(0.0, f64::max)
}

#[test]
fn glb_of_three_joint_rig_evaluates_to_the_lbs_frames() {
    let anim = chain_animation();
    let bytes = glb_bytes(&anim).unwrap();
    assert_eq!(&bytes[0..4], b"glTF");
    assert_eq!(bytes.len() % 4, 0);
    let data = parse_gltf(&bytes, None, "test").unwrap();
    let doc = &data.document;
    // Structure: one skin with the 3 joints + the armature (a vertex is unweighted), IBM = T(−head).
    let skin = doc.skins().next().unwrap();
    assert_eq!(skin.joints().count(), 4);
    let anim_j = doc.animations().next().unwrap();
    assert_eq!(anim_j.channels().count(), 3 + 1);
    for (t, rots) in anim.local_rotations.iter().enumerate() {
        let time = t as f64 / anim.fps;
        let got = evaluate_gltf_skin(&data, Some(0), time).unwrap();
        assert!(
            max_err(&got, &anim.vertices[t]) < 1e-5,
            "frame {t}: {}",
            max_err(&got, &anim.vertices[t])
        );
        let _ = rots;
    }
    // Known rotations, by hand: vertex 2 = (0, 1.5, 0) follows bone 1→2 (head (0, 1, 0)), turned −0.8 rad about
    // x, then bone 0→1 turned 90° about z, then the root turned 0.4 rad about y and moved by (0.5, 0, −0.2).
    let last = evaluate_gltf_skin(&data, Some(0), 0.4).unwrap();
    let (c, s) = (0.8f64.cos(), 0.8f64.sin());
    let in_root = V3::new(-(1.0 + 0.5 * c), 0.0, -0.5 * s);
    let expect = Quat::from_axis_angle(&V3::y_axis(), 0.4) * in_root + V3::new(0.5, 0.0, -0.2);
    assert!(
        (last[2] - expect).norm() < 1e-5,
        "{:?} vs {expect:?}",
        last[2]
    );
    // The unweighted vertex stays put.
    assert!((last[5] - V3::new(0.3, 0.0, 0.0)).norm() < 1e-6);
}

#[test]
fn glb_and_bvh_carry_joint_offsets() {
    // Retarget's rigid mode: joints 1 and 2 also translate (a bone leaving its joint).
    let mut anim = chain_animation();
    let frames = anim.local_rotations.len();
    anim.joint_offsets = (0..frames)
        .map(|t| {
            let s = t as f64 / (frames - 1) as f64;
            vec![
                V3::zeros(),
                V3::new(0.0, 0.0, 0.2 * s),
                V3::new(0.1 * s, -0.05 * s, 0.0),
            ]
        })
        .collect();
    let (joint_positions, vertices) = (0..frames)
        .map(|t| {
            crate::geom::pose_rig_offset(
                &anim.rig,
                &anim.local_rotations[t],
                &anim.root_translation[t],
                &anim.joint_offsets[t],
            )
        })
        .unzip();
    anim.joint_positions = joint_positions;
    anim.vertices = vertices;
    assert!(
        max_err(
            &anim.vertices[frames - 1],
            &chain_animation().vertices[frames - 1]
        ) > 0.05
    );
    let bytes = glb_bytes(&anim).unwrap();
    let data = parse_gltf(&bytes, None, "test").unwrap();
    let anim_j = data.document.animations().next().unwrap();
    assert_eq!(anim_j.channels().count(), 3 + 1 + 2);
    for t in 0..frames {
        let got = evaluate_gltf_skin(&data, Some(0), t as f64 / anim.fps).unwrap();
        let e = max_err(&got, &anim.vertices[t]);
        assert!(e < 1e-5, "frame {t}: {e}");
    }
    for order in [EulerOrder::Zxy, EulerOrder::Xyz] {
        let text = bvh_from_animation(&anim, order).unwrap();
        assert_eq!(
            text.matches("CHANNELS 6").count(),
            3,
            "root and the two moved joints"
        );
        for (t, f) in bvh_joint_tips(&text, order).iter().enumerate() {
            for j in 0..3 {
                let (got, want) = (f[&format!("joint_{j}")], anim.joint_positions[t][j]);
                assert!(
                    (got - want).norm() < 1e-5,
                    "t {t} j {j}: {got:?} vs {want:?}"
                );
            }
        }
    }
    // Offsets of the wrong shape are an error, not a panic.
    anim.joint_offsets.pop();
    assert!(glb_bytes(&anim).is_err());
    assert!(bvh_from_animation(&anim, EulerOrder::Zxy).is_err());
}

/// Parse a BVH file written by [`bvh_text`] and return the world position of every joint's tip per frame.
fn bvh_joint_tips(text: &str, order: EulerOrder) -> Vec<BTreeMap<String, V3>> {
    struct J {
        name: String,
        parent: Option<usize>,
        offset: V3,
        end: Option<V3>,
        nch: usize,
    }
    let mut joints: Vec<J> = Vec::new();
    let mut stack: Vec<usize> = Vec::new();
    let mut in_end = false;
    let mut lines = text.lines();
    for l in lines.by_ref() {
        let w: Vec<&str> = l.split_whitespace().collect();
        match w.first().copied() {
            Some("ROOT") | Some("JOINT") => {
                joints.push(J {
                    name: w[1].into(),
                    parent: stack.last().copied(),
                    offset: V3::zeros(),
                    end: None,
                    nch: 0,
                });
                stack.push(joints.len() - 1);
            }
            Some("End") => in_end = true,
            Some("OFFSET") => {
                let v = V3::new(
                    w[1].parse().unwrap(),
                    w[2].parse().unwrap(),
                    w[3].parse().unwrap(),
                );
                let j = *stack.last().unwrap();
                if in_end {
                    joints[j].end = Some(v);
                } else {
                    joints[j].offset = v;
                }
            }
            Some("CHANNELS") => {
                let j = *stack.last().unwrap();
                joints[j].nch = w[1].parse().unwrap();
            }
            Some("}") => {
                if in_end {
                    in_end = false;
                } else {
                    stack.pop();
                }
            }
            Some("MOTION") => break,
            _ => {}
        }
    }
    let _frames = lines.next();
    let _ft = lines.next();
    let mut out = Vec::new();
    for l in lines {
        let vals: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
        let mut k = 0;
        let mut world: Vec<Iso3> = Vec::new();
        for j in &joints {
            let mut tr = j.offset;
            if j.nch == 6 {
                tr = V3::new(vals[k], vals[k + 1], vals[k + 2]);
                k += 3;
            }
            let a = [vals[k], vals[k + 1], vals[k + 2]].map(f64::to_radians);
            k += 3;
            let r = Quat::from_matrix(&euler_matrix(a, order));
            let local = Iso3::from_parts(Translation3::from(tr), r);
            world.push(match j.parent {
                Some(p) => world[p] * local,
                None => local,
            });
        }
        let mut tips = BTreeMap::new();
        for (i, j) in joints.iter().enumerate() {
            // Tip: End Site, or any child's offset (all children of a BVH joint share its tip).
            let tip = j.end.or_else(|| {
                joints
                    .iter()
                    .find(|c| c.parent == Some(i))
                    .map(|c| c.offset)
            });
            if let Some(tip) = tip {
                tips.insert(
                    j.name.clone(),
                    (world[i] * nalgebra::Point3::from(tip)).coords,
                );
            }
        }
        out.push(tips);
    }
    out
}

#[test]
fn euler_angles_round_trip_both_orders_and_gimbal() {
    let mut qs: Vec<Quat> = (0..50)
        .map(|i| {
            let f = i as f64;
            Quat::from_euler_angles((f * 0.37).sin() * 3.0, (f * 0.91).cos() * 1.5, f * 0.53)
        })
        .collect();
    qs.push(Quat::from_axis_angle(
        &V3::x_axis(),
        std::f64::consts::FRAC_PI_2,
    )); // ZXY gimbal
    qs.push(Quat::from_axis_angle(
        &V3::y_axis(),
        -std::f64::consts::FRAC_PI_2,
    )); // XYZ gimbal
    for order in [EulerOrder::Zxy, EulerOrder::Xyz] {
        for q in &qs {
            let r = q.to_rotation_matrix().into_inner();
            let back = euler_matrix(euler_angles(&r, order), order);
            assert!((back - r).norm() < 1e-9, "{order:?}: {}", (back - r).norm());
        }
    }
}

#[test]
fn bvh_of_animation_reproduces_joint_positions() {
    let anim = chain_animation();
    for order in [EulerOrder::Zxy, EulerOrder::Xyz] {
        let text = bvh_from_animation(&anim, order).unwrap();
        assert!(text.contains("Frame Time: 0.10000000"));
        assert!(text.contains("Frames: 5"));
        let tips = bvh_joint_tips(&text, order);
        assert_eq!(tips.len(), 5);
        for (t, f) in tips.iter().enumerate() {
            for j in 0..3 {
                let got = f[&format!("joint_{j}")];
                let want = anim.joint_positions[t][j];
                // Root "tip" is the root itself (zero offset to its child).
                assert!(
                    (got - want).norm() < 1e-5,
                    "t {t} j {j}: {got:?} vs {want:?}"
                );
            }
        }
    }
}

#[test]
fn bvh_of_skeleton_is_swing_only_and_follows_bone_directions() {
    // A chain 0→1→2 along +x whose second bone bends up over time (with stretching: lengths are not kept).
    let joints = vec![V3::zeros(), V3::x(), V3::new(2.0, 0.0, 0.0)];
    let mut jp = Vec::new();
    for t in 0..4 {
        let a = t as f64 * 0.4;
        let base = V3::new(0.1 * t as f64, 0.0, 0.0);
        jp.push(vec![
            base,
            base + V3::new(a.cos(), 0.0, -a.sin()),
            base + V3::new(a.cos(), 0.0, -a.sin()) + 1.3 * V3::new(0.0, 1.0, 0.0),
        ]);
    }
    let sk = MotionSkeleton {
        joints: joints.clone(),
        parents: vec![None, Some(0), Some(1)],
        bones: vec![[0, 1], [1, 2]],
        joint_positions: jp.clone(),
        fps: 30.0,
        ..Default::default()
    };
    let rots = skeleton_swing_rotations(&sk).unwrap();
    for t in 0..4 {
        let w = crate::geom::rig_world_transforms(
            &joints,
            &sk.parents,
            &rots[t],
            &(jp[t][0] - joints[0]),
        );
        for j in 1..3 {
            let p = sk.parents[j].unwrap() as usize;
            let dir = w[j].rotation * (joints[j] - joints[p]);
            let want = jp[t][j] - jp[t][p];
            assert!(
                (dir.normalize() - want.normalize()).norm() < 1e-9,
                "t {t} bone {p}->{j}"
            );
            // Swing-only: the rotation axis of each world rotation is perpendicular to the rest bone.
            if let Some(axis) = w[j].rotation.axis() {
                assert!(axis.dot(&(joints[j] - joints[p]).normalize()).abs() < 1e-9);
            }
        }
    }
    // .skel + attachment from the skeleton: weights name bones, which map to their child joints.
    let sk_w = MotionSkeleton {
        weights: vec![vec![(1, 0.5), (0, 0.5)], vec![(0, 1.0)]],
        ..sk.clone()
    };
    let dir = tempfile::tempdir().unwrap();
    let p = ExportParams {
        path: "".into(),
        skel_path: dir.path().join("s.skel"),
        ..Default::default()
    };
    let files = export_files(&p, None, Some(&sk_w), None).unwrap();
    assert_eq!(files.len(), 2);
    assert_eq!(
        String::from_utf8(files[1].1.clone()).unwrap(),
        "0.5 0.5 \n1 0 \n"
    );
    let text = bvh_from_skeleton(&sk, EulerOrder::Zxy).unwrap();
    let tips = bvh_joint_tips(&text, EulerOrder::Zxy);
    // Tip of joint 1's bone: rest length 1, so exact here; the root position channel is the frame's root.
    for t in 0..4 {
        assert!((tips[t]["joint_1"] - jp[t][1]).norm() < 1e-5);
        assert!((tips[t]["joint_0"] - jp[t][0]).norm() < 1e-5);
    }
}

#[test]
fn skel_and_attachment_files_follow_pinocchio_layout() {
    // Root is joint 2 here, so the file must reorder (root first, parents before children).
    let joints = vec![V3::new(1.0, 0.0, 0.0), V3::new(2.0, 0.0, 0.0), V3::zeros()];
    let parents = vec![Some(2), Some(0), None];
    let order = skel::file_order(&parents).unwrap();
    assert_eq!(order, vec![2, 0, 1]);
    let s = skel::skel_text(&joints, &parents, &order);
    let lines: Vec<&str> = s.lines().collect();
    assert_eq!(lines, vec!["0 0 0 0 -1", "1 1 0 0 0", "2 2 0 0 1"]);
    let weights = vec![
        vec![(1, 0.75), (0, 0.25)],
        vec![(2, 1.0)],
        vec![(0, 0.123456)],
    ];
    let a = skel::attachment_text(&weights, &parents, &order).unwrap();
    let rows: Vec<&str> = a.lines().collect();
    // Columns: bone of file joint 1 (our 0), bone of file joint 2 (our 1). Root weight → root's first child.
    assert_eq!(rows, vec!["0.25 0.75 ", "1 0 ", "0.1235 0 "]);
    assert_eq!(
        skel::attachment_path(Path::new("out/3_target.skel")),
        Path::new("out/3_attachment.out")
    );
    assert_eq!(
        skel::attachment_path(Path::new("rig.skel")),
        Path::new("rig_attachment.out")
    );
}

/// The world bind pose of Fox evaluated our way vs. directly from the file.
fn fox_path() -> &'static str {
    concat!(env!("CARGO_MANIFEST_DIR"), "/../data/fox/Fox.glb")
}

#[test]
fn fox_walk_reexport_matches_the_original_skinning() {
    let path = Path::new(fox_path());
    if !path.exists() {
        eprintln!("skipping: {} not found", path.display());
        return;
    }
    let anim = rig_from_gltf_skin(path, Some("Walk"), None).unwrap();
    assert_eq!(anim.fps, 24.0);
    assert_eq!(anim.local_rotations.len(), 18); // 0 … 0.7083 s at 24 fps
    assert!(anim.rig.joints.len() >= 24);
    let original = gltf_skin::load_gltf(path).unwrap();
    let walk = original
        .document
        .animations()
        .position(|a| a.name() == Some("Walk"))
        .unwrap();
    let bytes = glb_bytes(&anim).unwrap();
    let exported = parse_gltf(&bytes, None, "export").unwrap();
    let diag = crate::geom::bbox_diagonal(&anim.rig.mesh.positions);
    let mut worst_conv: f64 = 0.0;
    let mut worst_glb: f64 = 0.0;
    let mut motion: f64 = 0.0;
    for t in 0..anim.local_rotations.len() {
        let time = t as f64 / anim.fps;
        let want = evaluate_gltf_skin(&original, Some(walk), time).unwrap();
        let got = evaluate_gltf_skin(&exported, Some(0), time).unwrap();
        worst_conv = worst_conv.max(max_err(&anim.vertices[t], &want) / diag);
        worst_glb = worst_glb.max(max_err(&got, &want) / diag);
        motion = motion.max(max_err(&want, &anim.rig.mesh.positions) / diag);
    }
    eprintln!(
        "Fox Walk: {} rig joints, max error / bbox: convention {worst_conv:.2e}, glb {worst_glb:.2e} (motion {motion:.3})",
        anim.rig.joints.len()
    );
    assert!(motion > 0.05, "the clip should move the fox");
    assert!(worst_conv < 1e-6, "convention error {worst_conv}");
    assert!(worst_glb < 1e-6, "glb error {worst_glb}");
}

#[test]
fn export_node_writes_all_files_and_names_missing_inputs() {
    use t4d_runtime::{CookCtx, Inputs, ParamValue, Value};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = |p: &Path| ParamValue::Str(p.to_string_lossy().into_owned());
    let mut params = t4d_runtime::ParamMap::new();
    params.insert("path".into(), s(&d.join("a/b/r.glb")));
    params.insert("bvh_path".into(), s(&d.join("r.bvh")));
    params.insert("obj_dir".into(), s(&d.join("objs")));
    params.insert("skel_path".into(), s(&d.join("r.skel")));
    let anim = chain_animation();
    let mut vals = BTreeMap::new();
    vals.insert(
        "animation".to_string(),
        Value::encode(anim.clone()).unwrap().0,
    );
    let ctx = CookCtx::standalone("export", params.clone());
    Export.cook(&ctx, &Inputs::from_values(vals)).unwrap();
    for f in [
        "a/b/r.glb",
        "r.bvh",
        "objs/frame_000000.obj",
        "objs/frame_000004.obj",
        "r.skel",
        "r_attachment.out",
    ] {
        assert!(d.join(f).is_file(), "{f} missing");
    }
    let obj = std::fs::read_to_string(d.join("objs/frame_000004.obj")).unwrap();
    assert_eq!(obj.lines().filter(|l| l.starts_with("v ")).count(), 6);
    assert!(obj.contains("f 1 2 3"));
    // Nothing connected: the error names the glb param.
    let ctx = CookCtx::standalone("export", params);
    let e = Export
        .cook(&ctx, &Inputs::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("`path`") && e.contains("animation"), "{e}");
    // Only a sequence: OBJ frames work, a BVH request names its param.
    let p = ExportParams {
        path: "".into(),
        bvh_path: d.join("x.bvh"),
        ..Default::default()
    };
    let e = export_files(&p, None, None, None)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("`bvh_path`"), "{e}");
    let seq = MeshSequence {
        mesh: anim.rig.mesh.clone(),
        frames: anim.vertices.clone(),
        fps: 10.0,
    };
    let p = ExportParams {
        path: "".into(),
        obj_dir: d.join("seq"),
        ..Default::default()
    };
    assert_eq!(export_files(&p, None, None, Some(&seq)).unwrap().len(), 5);
}

#[test]
fn bad_animations_give_errors_not_panics() {
    let mut a = chain_animation();
    a.local_rotations[2].pop();
    assert!(glb_bytes(&a).is_err());
    let mut a = chain_animation();
    a.fps = f64::NAN;
    assert!(glb_bytes(&a).is_err());
    let mut a = chain_animation();
    a.rig.parents = vec![Some(1), Some(0), None];
    assert!(glb_bytes(&a).is_err() && bvh_from_animation(&a, EulerOrder::Zxy).is_err());
    let mut a = chain_animation();
    a.rig.weights[0] = vec![(9, 1.0)];
    assert!(glb_bytes(&a).is_err());
    assert!(glb_bytes(&Animation::default()).is_err());
}

/// Writes sample exports for `.ci/check_exports.sh` (Fox "Walk" re-exported as glb + BVH, and the synthetic
/// chain) into `$T4D_EXPORT_OUT` (default `target/export_samples`). Run with `--ignored`.
#[test]
#[ignore]
fn write_sample_exports() {
    let out = std::env::var("T4D_EXPORT_OUT").unwrap_or_else(|_| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/../target/export_samples").to_string()
    });
    let out = Path::new(&out);
    let anim = rig_from_gltf_skin(Path::new(fox_path()), Some("Walk"), None).unwrap();
    let p = ExportParams {
        path: out.join("fox_walk.glb"),
        bvh_path: out.join("fox_walk.bvh"),
        skel_path: out.join("fox_walk.skel"),
        obj_dir: out.join("fox_walk_obj"),
        ..Default::default()
    };
    for (path, bytes) in export_files(&p, Some(&anim), None, None).unwrap() {
        t4d_runtime::write_atomic(&path, &bytes).unwrap();
        eprintln!("wrote {}", path.display());
    }
    // Posed joint positions per frame, for comparing with the BVH as posed by Blender.
    let jp: Vec<Vec<[f64; 3]>> = anim
        .joint_positions
        .iter()
        .map(|f| f.iter().map(|p| [p.x, p.y, p.z]).collect())
        .collect();
    t4d_runtime::write_atomic(
        &out.join("fox_walk_joints.json"),
        serde_json::to_string(&jp).unwrap().as_bytes(),
    )
    .unwrap();
    let chain = chain_animation();
    t4d_runtime::write_atomic(&out.join("chain.glb"), &glb_bytes(&chain).unwrap()).unwrap();
    t4d_runtime::write_atomic(
        &out.join("chain.bvh"),
        bvh_from_animation(&chain, EulerOrder::Zxy)
            .unwrap()
            .as_bytes(),
    )
    .unwrap();
}

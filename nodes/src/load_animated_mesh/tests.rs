use super::gltf_scene::*;
use super::*;
use crate::types::Quat;
use std::path::PathBuf;

fn fox() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/fox/Fox.glb"))
}
fn horse() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/horse/Horse.glb"
    ))
}
use crate::test_data::shared;
fn max_motion(seq: &MeshSequence) -> f64 {
    seq.frames
        .iter()
        .flat_map(|f| f.iter().zip(&seq.frames[0]).map(|(a, b)| (a - b).norm()))
        .fold(0.0, f64::max)
}

#[test]
fn fox_walk_welded_watertight_and_moving() {
    let seq = load_animated_mesh(&fox(), "Walk", 30.0, 0, 1.0, true).unwrap();
    assert_eq!(seq.mesh.positions.len(), 290);
    // Walk lasts ≈ 0.71 s: 21–22 samples at 30 fps.
    assert!(
        (21..=22).contains(&seq.frames.len()),
        "{}",
        seq.frames.len()
    );
    assert_eq!(seq.frames[0], seq.mesh.positions);
    assert_eq!(geom::components(290, &seq.mesh.triangles).1, 1);
    assert_eq!(open_edge_count(&seq.mesh.triangles), 0);
    let ext = geom::bbox_diagonal(&seq.mesh.positions);
    assert!(ext > 50.0 && ext < 500.0, "extent {ext}");
    assert!(max_motion(&seq) > 0.02 * ext, "motion {}", max_motion(&seq));
    assert_eq!(seq.mesh.normals.len(), 290);
    let clips = clips(&open(&fox()).unwrap()).unwrap();
    let walk = clips.iter().find(|c| c.name == "Walk").unwrap();
    assert!((walk.duration() - 0.71).abs() < 0.01, "{}", walk.duration());
}

#[test]
fn fox_unwelded_keeps_stored_layout() {
    let seq = load_animated_mesh(&fox(), "Run", 30.0, 3, 2.0, false).unwrap();
    assert_eq!(seq.mesh.positions.len(), 1728);
    assert_eq!(seq.frames.len(), 3);
    assert_eq!(seq.mesh.triangles.len(), 576);
}

#[test]
fn fox_rest_pose_with_ibms_reproduces_stored_positions() {
    let asset = open(&fox()).unwrap();
    let scene = read_scene(&asset).unwrap();
    let rest = evaluate(&scene, &scene.rest);
    let stored = scene.stored_positions();
    let ext = geom::bbox_diagonal(&stored);
    let err = rest
        .iter()
        .zip(&stored)
        .map(|(a, b)| (a - b).norm())
        .fold(0.0, f64::max);
    assert!(err < 1e-4 * ext, "bind-pose error {err} (extent {ext})");
    // A posed frame differs from the rest.
    let clips = clips(&asset).unwrap();
    let posed = evaluate(&scene, &sample_clip(&clips[2], &scene.rest, 0.3));
    assert!(geom::rms(&posed, &rest) > 1e-3 * ext);
}

#[test]
fn clip_by_name_equals_clip_by_index_and_unknown_lists_names() {
    let a = load_animated_mesh(&fox(), "Walk", 30.0, 5, 1.0, true).unwrap();
    let b = load_animated_mesh(&fox(), "1", 30.0, 5, 1.0, true).unwrap();
    assert_eq!(a, b);
    let c = load_animated_mesh(&fox(), "0", 30.0, 5, 1.0, true).unwrap();
    assert_ne!(a.frames[3], c.frames[3]);
    let e = load_animated_mesh(&fox(), "Gallop", 30.0, 5, 1.0, true)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("Survey") && e.contains("Walk") && e.contains("Run"),
        "{e}"
    );
    assert!(load_animated_mesh(&fox(), "7", 30.0, 5, 1.0, true).is_err());
}

#[test]
fn horse_morph_animation_moves() {
    let seq = load_animated_mesh(&horse(), "0", 30.0, 0, 1.0, true).unwrap();
    assert_eq!(seq.mesh.positions.len(), 494);
    assert!(seq.frames.len() > 5);
    assert_eq!(geom::components(494, &seq.mesh.triangles).1, 1);
    let ext = geom::bbox_diagonal(&seq.mesh.positions);
    assert!(max_motion(&seq) > 0.02 * ext, "motion {}", max_motion(&seq));
}

#[test]
fn sampler_interpolation_modes() {
    let q90 = Quat::from_axis_angle(&V3::z_axis(), std::f64::consts::FRAC_PI_2);
    let c = q90.coords;
    let mut ch = Channel {
        node: 0,
        path: Path3::Rotation,
        interp: Interp::Linear,
        times: vec![0.0, 1.0],
        values: vec![vec![0.0, 0.0, 0.0, 1.0], vec![c.x, c.y, c.z, c.w]],
    };
    let v = sample_channel(&ch, 0.5);
    let q = Quat::new_normalize(nalgebra::Quaternion::new(v[3], v[0], v[1], v[2]));
    assert!((q.angle() - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    // Outside the key range the ends are held.
    assert_eq!(sample_channel(&ch, -1.0), vec![0.0, 0.0, 0.0, 1.0]);
    ch.interp = Interp::Step;
    assert_eq!(sample_channel(&ch, 0.99), vec![0.0, 0.0, 0.0, 1.0]);
    // Cubic Hermite with zero tangents: value at u = 0.5 is the midpoint; with tangents it bends.
    let mut cub = Channel {
        node: 0,
        path: Path3::Translation,
        interp: Interp::CubicSpline,
        times: vec![0.0, 2.0],
        values: vec![
            [0.0; 3]
                .iter()
                .chain(&[0.0; 3])
                .chain(&[0.0; 3])
                .copied()
                .collect(),
            [0.0; 3]
                .iter()
                .chain(&[4.0, 0.0, 0.0])
                .chain(&[0.0; 3])
                .copied()
                .collect(),
        ],
    };
    assert!((sample_channel(&cub, 1.0)[0] - 2.0).abs() < 1e-12);
    cub.values[0][6] = 1.0; // out-tangent at key 0: +1/s in x
                            // h10(0.5) = 0.125, × dt 2 × tangent 1 = 0.25.
    assert!((sample_channel(&cub, 1.0)[0] - 2.25).abs() < 1e-12);
    // Antipodal quaternions do not panic.
    let qn = [-c.x, -c.y, -c.z, -c.w];
    let q = slerp(
        &q90,
        &Quat::from_quaternion(nalgebra::Quaternion::new(qn[3], qn[0], qn[1], qn[2])),
        0.5,
    );
    assert!(q.angle_to(&q90) < 1e-9);
}

#[test]
fn anime_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tet.anime");
    let base = [V3::zeros(), V3::x(), V3::y(), V3::z()];
    let tris = vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
    let frames: Vec<Vec<V3>> = (0..4)
        .map(|k| {
            base.iter()
                .map(|p| p * (1.0 + 0.25 * k as f64) + V3::new(0.5 * k as f64, 0.0, 0.0))
                .collect()
        })
        .collect();
    let a = Anime {
        triangles: tris.clone(),
        frames: frames.clone(),
    };
    write_atomic(&path, &encode_anime(&a).unwrap()).unwrap();
    let b = read_anime(&path).unwrap();
    assert_eq!(b.triangles, tris);
    for (fa, fb) in frames.iter().zip(&b.frames) {
        assert!(geom::rms(fa, fb) < 1e-6);
    }
    let seq = load_animated_mesh(&path, "ignored", 25.0, 0, 2.0, true).unwrap();
    assert_eq!(seq.frames.len(), 4);
    assert_eq!(seq.fps, 25.0);
    assert!((seq.frames[3][1] - (V3::x() * 1.75 + V3::new(1.5, 0.0, 0.0)) * 2.0).norm() < 1e-5);
    assert_eq!(open_edge_count(&seq.mesh.triangles), 0);
    // Truncated file → error naming it.
    let bytes = encode_anime(&a).unwrap();
    let bad = dir.path().join("bad.anime");
    std::fs::write(&bad, &bytes[..bytes.len() - 5]).unwrap();
    let e = read_anime(&bad).unwrap_err().to_string();
    assert!(e.contains("bad.anime"), "{e}");
    // Out-of-range triangle index.
    let mut bytes2 = bytes.clone();
    let toff = 12 + 4 * 12;
    bytes2[toff..toff + 4].copy_from_slice(&9i32.to_le_bytes());
    std::fs::write(&bad, &bytes2).unwrap();
    assert!(read_anime(&bad).unwrap_err().to_string().contains("index"));
}

#[test]
fn missing_and_corrupt_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.glb");
    let e = load_animated_mesh(&missing, "0", 30.0, 0, 1.0, true)
        .unwrap_err()
        .to_string();
    assert!(e.contains("nope.glb"), "{e}");
    let corrupt = dir.path().join("corrupt.glb");
    let mut bytes = std::fs::read(fox()).unwrap();
    bytes.truncate(bytes.len() / 2);
    std::fs::write(&corrupt, &bytes).unwrap();
    let e = load_animated_mesh(&corrupt, "0", 30.0, 0, 1.0, true)
        .unwrap_err()
        .to_string();
    assert!(e.contains("corrupt.glb"), "{e}");
    std::fs::write(&corrupt, b"garbage, not a model").unwrap();
    assert!(load_animated_mesh(&corrupt, "0", 30.0, 0, 1.0, true).is_err());
    assert!(load_animated_mesh(&fox(), "0", 0.0, 0, 1.0, true).is_err());
}

#[test]
fn cesium_man_and_robot_expressive() {
    if let Some(p) = shared("khronos-cesiumman/CesiumMan.glb") {
        let seq = load_animated_mesh(&p, "0", 30.0, 0, 1.0, true).unwrap();
        assert_eq!(seq.mesh.positions.len(), 2338);
        assert_eq!(geom::components(2338, &seq.mesh.triangles).1, 1);
        let (lo, hi) = geom::bbox(&seq.mesh.positions).unwrap();
        let size = hi - lo;
        eprintln!("CesiumMan: {} frames, bbox {size:?}", seq.frames.len());
        // A ~1.5 m tall person standing along +Y.
        assert!(
            size.y > 1.0 && size.y < 2.5 && size.y > size.x && size.y > size.z,
            "{size:?}"
        );
        assert!(max_motion(&seq) > 0.05);
    }
    if let Some(p) = shared("threejs-flamingo/Flamingo.glb") {
        let seq = load_animated_mesh(&p, "0", 30.0, 0, 1.0, true).unwrap();
        let ext = geom::bbox_diagonal(&seq.mesh.positions);
        eprintln!(
            "Flamingo: {} frames of {} welded vertices",
            seq.frames.len(),
            seq.mesh.positions.len()
        );
        assert!(seq.frames.len() > 5 && max_motion(&seq) > 0.05 * ext);
    }
    if let Some(p) = shared("khronos-simpleskin/SimpleSkin.gltf") {
        let seq = load_animated_mesh(&p, "0", 30.0, 0, 1.0, false).unwrap();
        assert_eq!(seq.mesh.positions.len(), 10);
        assert!(max_motion(&seq) > 0.1);
    }
    if let Some(p) = shared("threejs-robotexpressive/RobotExpressive.glb") {
        let seq = load_animated_mesh(&p, "Dance", 30.0, 10, 1.0, true).unwrap();
        let (lo, hi) = geom::bbox(&seq.mesh.positions).unwrap();
        let (comp, nc) = geom::components(seq.mesh.positions.len(), &seq.mesh.triangles);
        eprintln!(
            "RobotExpressive: {} welded vertices, {} components, bbox {:?}",
            seq.mesh.positions.len(),
            nc,
            hi - lo
        );
        let _ = comp;
        assert_eq!(seq.mesh.positions.len(), 1820);
        assert!(max_motion(&seq) > 0.0);
    }
}

fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for c in bytes.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= c.len() {
                out.push(A[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// A two-joint skinned triangle with a rotating child joint (LINEAR) and a stepping root (STEP); the skinned
/// mesh node's own translation must be ignored (glTF spec).
pub(super) fn two_joint_gltf(dir: &Path) -> PathBuf {
    let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let mut buf = Vec::new();
    buf.extend(f32s(&[0.0, 0.5, 0.0, 0.0, 2.0, 0.0, 1.0, 1.0, 0.0])); // 0: positions
    buf.extend([0u8, 0, 1, 0, 2, 0, 0, 0]); // 36: indices + pad
    buf.extend([0u8, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0]); // 44: joints
    buf.extend(f32s(&[
        1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.0, 0.0,
    ])); // 56: weights
    let mut ibm = [0f32; 32];
    for k in 0..4 {
        ibm[5 * k] = 1.0;
        ibm[16 + 5 * k] = 1.0;
    }
    ibm[16 + 13] = -1.0; // column-major translation y of IBM1
    buf.extend(f32s(&ibm)); // 104: IBMs
    let h = std::f32::consts::FRAC_1_SQRT_2;
    buf.extend(f32s(&[0.0, 1.0])); // 232: rotation times
    buf.extend(f32s(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, h, h])); // 240: rotations
    buf.extend(f32s(&[0.0, 0.5])); // 272: translation times
    buf.extend(f32s(&[0.0, 0.0, 0.0, 0.0, 0.0, 3.0])); // 280: translations
    assert_eq!(buf.len(), 304);
    let views: Vec<serde_json::Value> = [
        (0, 36),
        (36, 6),
        (44, 12),
        (56, 48),
        (104, 128),
        (232, 8),
        (240, 32),
        (272, 8),
        (280, 24),
    ]
    .iter()
    .map(|(o, l)| serde_json::json!({"buffer": 0, "byteOffset": o, "byteLength": l}))
    .collect();
    let json = serde_json::json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 2]}],
        "nodes": [
            {"children": [1]},
            {"translation": [0.0, 1.0, 0.0]},
            {"mesh": 0, "skin": 0, "translation": [5.0, 0.0, 0.0]}
        ],
        "skins": [{"joints": [0, 1], "inverseBindMatrices": 4}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "JOINTS_0": 2, "WEIGHTS_0": 3}, "indices": 1}]}],
        "animations": [{"name": "bend", "samplers": [
            {"input": 5, "output": 6, "interpolation": "LINEAR"},
            {"input": 7, "output": 8, "interpolation": "STEP"}
        ], "channels": [
            {"sampler": 0, "target": {"node": 1, "path": "rotation"}},
            {"sampler": 1, "target": {"node": 0, "path": "translation"}}
        ]}],
        "buffers": [{"byteLength": 304, "uri": format!("data:application/octet-stream;base64,{}", base64(&buf))}],
        "bufferViews": views,
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0.0, 0.5, 0.0], "max": [1.0, 2.0, 0.0]},
            {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"},
            {"bufferView": 2, "componentType": 5121, "count": 3, "type": "VEC4"},
            {"bufferView": 3, "componentType": 5126, "count": 3, "type": "VEC4"},
            {"bufferView": 4, "componentType": 5126, "count": 2, "type": "MAT4"},
            {"bufferView": 5, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [0.0], "max": [1.0]},
            {"bufferView": 6, "componentType": 5126, "count": 2, "type": "VEC4"},
            {"bufferView": 7, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [0.0], "max": [0.5]},
            {"bufferView": 8, "componentType": 5126, "count": 2, "type": "VEC3"}
        ]
    });
    let path = dir.join("bend.gltf");
    std::fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
    path
}

#[test]
fn gltf_buffers_are_recorded_and_frame_memory_is_bounded() {
    let dir = tempfile::tempdir().unwrap();
    // The two-joint file with its buffer moved from a data URI to `skin.bin`.
    let embedded = two_joint_gltf(dir.path());
    let bin = gltf_scene::open(&embedded).unwrap().buffers[0].0.clone();
    std::fs::write(dir.path().join("skin.bin"), &bin).unwrap();
    let mut json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&embedded).unwrap()).unwrap();
    json["buffers"][0]["uri"] = "skin.bin".into();
    let path = dir.path().join("skin.gltf");
    std::fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
    let (seq, files) = load_animated_mesh_files(&path, "bend", 4.0, 3, 1.0, false, "").unwrap();
    assert_eq!(seq.frames.len(), 3);
    assert_eq!(files, vec![dir.path().join("skin.bin")]);
    assert_eq!(
        seq,
        load_animated_mesh(&embedded, "bend", 4.0, 3, 1.0, false).unwrap()
    );
    std::fs::remove_file(dir.path().join("skin.bin")).unwrap();
    let e = load_animated_mesh(&path, "bend", 4.0, 3, 1.0, false).unwrap_err();
    assert!(e.to_string().contains("skin.bin"), "{e}");
    // 100 000 frames of the bundled fox's 1728 vertices: 8 GB asked for by params in range.
    let e = load_animated_mesh(&fox(), "Walk", 1000.0, 100_000, 1.0, true).unwrap_err();
    let e = e.to_string();
    assert!(
        e.starts_with("100000 frames (params `frames` 100000") && e.contains("GB"),
        "{e}"
    );
}

#[test]
fn analytic_two_joint_skin() {
    let dir = tempfile::tempdir().unwrap();
    let path = two_joint_gltf(dir.path());
    let seq = load_animated_mesh(&path, "bend", 4.0, 5, 1.0, false).unwrap();
    assert_eq!(seq.frames.len(), 5);
    let close = |a: &V3, b: V3| (a - b).norm() < 1e-6;
    // t = 0: the bind pose (the mesh node's translation (5, 0, 0) is ignored).
    let f0 = &seq.frames[0];
    assert!(close(&f0[0], V3::new(0.0, 0.5, 0.0)) && close(&f0[1], V3::new(0.0, 2.0, 0.0)));
    assert!(close(&f0[2], V3::new(1.0, 1.0, 0.0)));
    // t = 0.25: joint 1 rotated 22.5° about z, the root not yet stepped.
    let a = std::f64::consts::PI / 8.0;
    assert!(
        close(&seq.frames[1][1], V3::new(-a.sin(), 1.0 + a.cos(), 0.0)),
        "{:?}",
        seq.frames[1][1]
    );
    // t = 1: joint 1 at 90°, the root stepped to z = 3; the half/half vertex blends both.
    let f4 = &seq.frames[4];
    assert!(close(&f4[0], V3::new(0.0, 0.5, 3.0)), "{:?}", f4[0]);
    assert!(close(&f4[1], V3::new(-1.0, 1.0, 3.0)), "{:?}", f4[1]);
    assert!(close(&f4[2], V3::new(0.5, 1.5, 3.0)), "{:?}", f4[2]);
    // STEP holds the first key until t = 0.5 exactly.
    assert!(seq.frames[1][0].z.abs() < 1e-12 && (seq.frames[2][0].z - 3.0).abs() < 1e-12);
}

#[test]
fn node_adapter_cooks() {
    let mut m = t4d_runtime::ParamMap::new();
    m.insert(
        "path".into(),
        t4d_runtime::ParamValue::Str(fox().to_string_lossy().into()),
    );
    m.insert("frames".into(), t4d_runtime::ParamValue::Int(2));
    let ctx = CookCtx::standalone("load", m);
    assert!(LoadAnimatedMesh.cook(&ctx, &Inputs::default()).is_ok());
}

use super::plot::{glyph, label, nice_ceil, LPE_COLOR, RE_COLOR};
use super::*;
use crate::types::{Mesh, Quat, Rig};

fn truth_seq(frames: usize) -> MeshSequence {
    let base: Vec<V3> = (0..50)
        .map(|i| {
            let f = i as f64;
            V3::new(
                (f * 0.7).sin() * 3.0,
                (f * 0.3).cos() * 2.0,
                (f * 1.3).sin(),
            )
        })
        .collect();
    let frames: Vec<Vec<V3>> = (0..frames)
        .map(|t| {
            let a = 0.1 * t as f64;
            base.iter()
                .map(|p| V3::new(p.x, p.y + a * p.x * p.x * 0.1, p.z + a)) // non-rigid motion
                .collect()
        })
        .collect();
    MeshSequence {
        mesh: Mesh {
            positions: frames[0].clone(),
            ..Default::default()
        },
        frames,
        fps: 30.0,
    }
}

fn anim_of(vertices: Vec<Vec<V3>>, embedded: Vec<bool>) -> Animation {
    Animation {
        rig: Rig {
            embedded,
            ..Default::default()
        },
        fps: 30.0,
        vertices,
        ..Default::default()
    }
}

fn skel(n: usize) -> MotionSkeleton {
    MotionSkeleton {
        joints: vec![V3::zeros(); n],
        ..Default::default()
    }
}

#[test]
fn perfect_prediction_scores_zero() {
    let truth = truth_seq(6);
    let anim = anim_of(truth.frames.clone(), vec![true, true, false, true, false]);
    let r = evaluate(&anim, &truth, &skel(5), true).unwrap();
    assert!(r.re < 1e-12 && r.lpe < 1e-9, "{r:?}");
    assert_eq!((r.joints_embedded, r.joints_source, r.frames), (3, 5, 6));
    assert!((r.pje - 0.6).abs() < 1e-12);
}

#[test]
fn rigid_motion_is_removed_by_procrustes() {
    let truth = truth_seq(5);
    let pred: Vec<Vec<V3>> = truth
        .frames
        .iter()
        .enumerate()
        .map(|(t, f)| {
            let q = Quat::from_axis_angle(&V3::y_axis(), 0.2 * t as f64 + 0.1);
            f.iter()
                .map(|p| q * p + V3::new(0.5, -0.2, t as f64 * 0.1))
                .collect()
        })
        .collect();
    for scale in [true, false] {
        let r = evaluate(&anim_of(pred.clone(), vec![]), &truth, &skel(3), scale).unwrap();
        assert!(r.re > 0.05, "{r:?}");
        assert!(r.lpe < 1e-9, "{r:?}");
    }
    // A uniformly scaled prediction is aligned only with the similarity variant.
    let scaled: Vec<Vec<V3>> = truth
        .frames
        .iter()
        .map(|f| f.iter().map(|p| p * 1.3).collect())
        .collect();
    let sim = evaluate(&anim_of(scaled.clone(), vec![]), &truth, &skel(3), true).unwrap();
    let rig = evaluate(&anim_of(scaled, vec![]), &truth, &skel(3), false).unwrap();
    assert!(sim.lpe < 1e-9 && rig.lpe > 0.01, "{sim:?} {rig:?}");
}

#[test]
fn constant_offset_gives_analytic_re() {
    let truth = truth_seq(4);
    let c = V3::new(0.3, -0.4, 1.2); // ‖c‖ = 1.3
    let pred: Vec<Vec<V3>> = truth
        .frames
        .iter()
        .map(|f| f.iter().map(|p| p + c).collect())
        .collect();
    let r = evaluate(&anim_of(pred, vec![]), &truth, &skel(3), true).unwrap();
    let s = 2.0 / geom::bbox_diagonal(&truth.frames[0]);
    assert!((r.re - s * 1.3).abs() < 1e-12, "{} vs {}", r.re, s * 1.3);
    assert!(r.per_frame_re.iter().all(|e| (e - s * 1.3).abs() < 1e-12));
    assert!(r.lpe < 1e-9);
}

#[test]
fn fps_mismatch_resamples_truth() {
    // Truth at 30 fps moving linearly; animation at 15 fps = every second truth frame.
    let truth = truth_seq(9);
    let pred: Vec<Vec<V3>> = (0..6)
        .map(|k| truth.frames[(2 * k).min(8)].clone())
        .collect();
    let mut anim = anim_of(pred, vec![]);
    anim.fps = 15.0;
    let r = evaluate(&anim, &truth, &skel(1), true).unwrap();
    assert_eq!(r.frames, 5); // frames 0..=8 of the truth cover animation frames 0..=4
    assert!(r.re < 1e-12);
    // Halfway in time between two truth frames is interpolated.
    let pairs = frame_pairs(3, 20.0, 5, 30.0);
    assert_eq!(pairs[1], (1, 2, 0.5));
}

/// Triangles over the 50 points of `truth_seq` (a strip).
fn strip() -> Vec<[u32; 3]> {
    (0..48).map(|i| [i, i + 1, i + 2]).collect()
}

#[test]
fn frozen_result_has_floor_ratio_one() {
    let truth = truth_seq(7);
    let frozen = vec![truth.frames[0].clone(); 7];
    let r = evaluate(&anim_of(frozen, vec![]), &truth, &skel(3), true).unwrap();
    assert!(r.re_static > 0.01 && r.lpe_static > 0.0, "{r:?}");
    assert_eq!((r.re, r.lpe), (r.re_static, r.lpe_static));
    assert_eq!((r.re_ratio, r.lpe_ratio), (Some(1.0), Some(1.0)));
    let m = r.metrics();
    assert_eq!((m.values["re_ratio"], m.values["lpe_ratio"]), (1.0, 1.0));
    assert_eq!(m.series["re_static"], r.per_frame_re);
    assert_eq!(r.per_frame_re_static[0], 0.0);
    // The perfect prediction is far below the floor.
    let perfect = evaluate(
        &anim_of(truth.frames.clone(), vec![]),
        &truth,
        &skel(3),
        true,
    )
    .unwrap();
    assert_eq!(perfect.re_static, r.re_static);
    assert!(perfect.re_ratio.unwrap() < 1e-9 && perfect.lpe_ratio.unwrap() < 1e-6);
    // With resampling the floor uses the same frame pairs: 15 fps animation of a 30 fps truth.
    let mut half = anim_of(vec![truth.frames[0].clone(); 4], vec![]);
    half.fps = 15.0;
    let h = evaluate(&half, &truth, &skel(3), true).unwrap();
    assert_eq!(h.frames, 4);
    assert_eq!((h.re_ratio, h.lpe_ratio), (Some(1.0), Some(1.0)));
}

#[test]
fn still_truth_has_no_ratio() {
    let mut truth = truth_seq(4);
    truth.frames = vec![truth.frames[0].clone(); 4];
    let moved: Vec<Vec<V3>> = truth
        .frames
        .iter()
        .map(|f| f.iter().map(|p| p + V3::new(0.1, 0.0, 0.0)).collect())
        .collect();
    for anim in [
        anim_of(truth.frames.clone(), vec![]),
        anim_of(moved, vec![]),
    ] {
        let r = evaluate(&anim, &truth, &skel(2), true).unwrap();
        assert_eq!(r.re_static, 0.0);
        assert!(r.lpe_static <= ZERO_FLOOR, "{}", r.lpe_static); // Procrustes round-off
        assert_eq!((r.re_ratio, r.lpe_ratio), (None, None));
        let m = r.metrics();
        assert!(!m.values.contains_key("re_ratio") && !m.values.contains_key("lpe_ratio"));
        assert!(m.values.values().all(|v| v.is_finite()));
        let json = r.to_json();
        assert!(json.get("re_ratio").is_none() && json.get("lpe_ratio").is_none());
        assert_eq!(json["re_static"], 0.0);
    }
}

#[test]
fn strain_of_animation_and_truth() {
    let truth = truth_seq(6);
    // No triangles anywhere: no strain keys.
    let r = evaluate(
        &anim_of(truth.frames.clone(), vec![]),
        &truth,
        &skel(2),
        true,
    )
    .unwrap();
    assert!(r.strain.is_none() && r.truth_strain.is_none());
    let m = r.metrics();
    assert!(!m.values.keys().any(|k| k.contains("strain")), "{m:?}");
    assert!(r.to_json().get("strain_p99_mean").is_none());

    // The rig mesh's triangles: the truth (which has none) is measured over them too.
    let mut anim = anim_of(truth.frames.clone(), vec![]);
    anim.rig.mesh = Mesh {
        positions: truth.frames[0].clone(),
        triangles: strip(),
        ..Default::default()
    };
    let r = evaluate(&anim, &truth, &skel(2), true).unwrap();
    let (a, t) = (r.strain.clone().unwrap(), r.truth_strain.clone().unwrap());
    assert_eq!(a, t);
    assert_eq!(a.per_frame.len(), 6);
    assert_eq!(a.edges, 48 * 2 + 1);
    assert!(
        a.max > 0.0 && a.worst_frame == 5 && a.per_frame[0] == 0.0,
        "{a:?}"
    );
    let m = r.metrics();
    for k in [
        "strain_p99_mean",
        "strain_p99_max",
        "strain_p99_worst_frame",
        "strain_edges",
        "truth_strain_p99_mean",
        "truth_strain_p99_max",
        "truth_strain_p99_worst_frame",
        "truth_strain_edges",
    ] {
        assert!(m.values.contains_key(k), "missing {k}");
    }
    assert_eq!(m.series["strain_p99"], a.per_frame);
    assert_eq!(m.series["truth_strain_p99"], t.per_frame);
    let json = r.to_json();
    assert_eq!(json["strain_p99_max"], a.max);
    assert_eq!(json["truth_strain_p99"].as_array().unwrap().len(), 6);

    // A rigidly moved animation has no strain; the truth keeps its own.
    let rigid: Vec<Vec<V3>> = (0..6)
        .map(|k| {
            let q = Quat::from_axis_angle(&V3::z_axis(), 0.3 * k as f64);
            truth.frames[0]
                .iter()
                .map(|p| q * p + V3::new(0.0, 0.1 * k as f64, 0.0))
                .collect()
        })
        .collect();
    anim.vertices = rigid;
    let r = evaluate(&anim, &truth, &skel(2), true).unwrap();
    assert!(r.strain.unwrap().max < 1e-12);
    assert_eq!(r.truth_strain.unwrap(), t);

    // The truth's own triangles take precedence; out-of-range rig triangles are an error.
    let mut truth2 = truth.clone();
    truth2.mesh.triangles = vec![[0, 1, 2]];
    let r = evaluate(&anim, &truth2, &skel(2), true).unwrap();
    assert_eq!(r.truth_strain.unwrap().edges, 3);
    anim.rig.mesh.triangles.push([0, 1, 50]);
    let e = evaluate(&anim, &truth, &skel(2), true)
        .unwrap_err()
        .to_string();
    assert!(e.contains("rig mesh") && e.contains("50"), "{e}");
}

#[test]
fn mismatches_and_empty_inputs_are_errors() {
    let truth = truth_seq(3);
    let mut pred = truth.frames.clone();
    pred[1].pop();
    let e = evaluate(&anim_of(pred, vec![]), &truth, &skel(2), true).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("49") && msg.contains("50"), "{msg}");
    assert!(evaluate(&anim_of(vec![], vec![]), &truth, &skel(2), true).is_err());
    let empty = MeshSequence::default();
    assert!(evaluate(
        &anim_of(truth.frames.clone(), vec![]),
        &empty,
        &skel(2),
        true
    )
    .is_err());
    assert!(evaluate(
        &anim_of(truth.frames.clone(), vec![]),
        &truth,
        &skel(0),
        true
    )
    .is_err());
}

#[test]
fn node_writes_json_and_png() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sub").join("eval.json");
    let truth = truth_seq(12);
    let pred: Vec<Vec<V3>> = truth
        .frames
        .iter()
        .enumerate()
        .map(|(t, f)| {
            f.iter()
                .map(|p| p + V3::new(0.02 * t as f64, 0.0, 0.0))
                .collect()
        })
        .collect();
    let anim = anim_of(pred, vec![true, true, false]);
    let mut values = std::collections::BTreeMap::new();
    values.insert(
        "animation".to_string(),
        t4d_runtime::Value::encode(anim).unwrap().0,
    );
    values.insert(
        "truth".to_string(),
        t4d_runtime::Value::encode(truth).unwrap().0,
    );
    values.insert(
        "skeleton".to_string(),
        t4d_runtime::Value::encode(skel(3)).unwrap().0,
    );
    let mut params = t4d_runtime::ParamMap::new();
    params.insert(
        "out".into(),
        t4d_runtime::ParamValue::Str(out.display().to_string()),
    );
    params.insert("plot_width".into(), t4d_runtime::ParamValue::Int(320));
    params.insert("plot_height".into(), t4d_runtime::ParamValue::Int(200));
    let ctx = CookCtx::standalone("eval", params);
    assert!(Evaluate.cook(&ctx, &Inputs::from_values(values)).is_ok());

    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    for key in [
        "pje",
        "re",
        "lpe",
        "frames",
        "joints_source",
        "joints_embedded",
        "re_static",
        "lpe_static",
        "re_ratio",
        "lpe_ratio",
        "per_frame",
    ] {
        assert!(json.get(key).is_some(), "missing {key}");
    }
    assert_eq!(json["frames"], 12);
    assert_eq!(json["per_frame"].as_array().unwrap().len(), 12);
    assert!(json["per_frame"][0].get("lpe").is_some());
    assert!(json["per_frame"][0].get("re_static").is_some());
    assert!((json["pje"].as_f64().unwrap() - 2.0 / 3.0).abs() < 1e-12);

    let bytes = std::fs::read(dir.path().join("sub").join("eval.png")).unwrap();
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (320, 200));
    // Both curve colours were drawn.
    let px: Vec<[u8; 3]> = buf[..info.buffer_size()]
        .chunks(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    assert!(px.contains(&RE_COLOR) && px.contains(&LPE_COLOR));
}

/// Self-transfer end to end: a skinned cylinder (3 bones) moved by known bone rotations with twist is the
/// truth; its skeleton is embedded as itself; `Retarget` then `evaluate` recover it (RE ≈ 0), and dropping
/// the twist (swing only) is measurably worse.
#[test]
fn self_transfer_of_a_skinned_cylinder() {
    use crate::retarget::{retarget, RetargetOptions};
    use crate::types::{Iso3, MotionSkeleton};
    let joints = vec![
        V3::zeros(),
        V3::y(),
        V3::new(0.0, 2.0, 0.0),
        V3::new(0.0, 3.0, 0.0),
    ];
    let parents = vec![None, Some(0), Some(1), Some(2)];
    let (mut positions, mut weights) = (Vec::new(), Vec::new());
    for i in 0..=30 {
        let y = 0.1 * i as f64;
        for k in 0..8 {
            let a = k as f64 * std::f64::consts::FRAC_PI_4;
            positions.push(V3::new(0.3 * a.cos(), y, 0.3 * a.sin()));
            let b = ((y.floor() as u32) + 1).min(3);
            let f = y - y.floor();
            weights.push(if f < 0.2 && b > 1 {
                vec![(b, 0.5 + 2.5 * f), (b - 1, 0.5 - 2.5 * f)]
            } else {
                vec![(b, 1.0)]
            });
        }
    }
    let rig = Rig {
        mesh: Mesh {
            positions,
            ..Default::default()
        },
        joints: joints.clone(),
        parents: parents.clone(),
        source_joint: vec![0, 1, 2, 3],
        embedded: vec![true; 4],
        weights,
    };
    let n = 12;
    let (mut frames, mut jp, mut bt) = (Vec::new(), Vec::new(), Vec::new());
    for t in 0..n {
        let a = 0.07 * t as f64;
        let local = vec![
            Quat::identity(),
            Quat::from_axis_angle(&V3::z_axis(), a),
            Quat::from_axis_angle(&V3::y_axis(), 2.0 * a) * Quat::from_axis_angle(&V3::x_axis(), a),
            Quat::from_axis_angle(&V3::y_axis(), -3.0 * a),
        ];
        let rt = V3::new(0.05 * t as f64, 0.0, 0.0);
        let w = geom::rig_world_transforms(&joints, &parents, &local, &rt);
        let (j, v) = geom::pose_rig(&rig, &local, &rt);
        // Bone b = joint b+1's bone: x ↦ W_j · (x − head(j)).
        bt.push(
            (1..4)
                .map(|j| {
                    w[j] * Iso3::translation(-joints[j - 1].x, -joints[j - 1].y, -joints[j - 1].z)
                })
                .collect::<Vec<_>>(),
        );
        jp.push(j);
        frames.push(v);
    }
    let truth = MeshSequence {
        mesh: rig.mesh.clone(),
        frames,
        fps: 24.0,
    };
    let skel = MotionSkeleton {
        joints: joints.clone(),
        parents: parents.clone(),
        bones: vec![[0, 1], [1, 2], [2, 3]],
        joint_positions: jp,
        bone_transforms: bt,
        fps: 24.0,
        ..Default::default()
    };
    let anim = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
    let r = evaluate(&anim, &truth, &skel, true).unwrap();
    assert!(r.re < 1e-9 && r.lpe < 1e-9 && r.pje == 1.0, "{r:?}");
    let opts = RetargetOptions {
        bone_twist: false,
        ..Default::default()
    };
    let swing = evaluate(&retarget(&rig, &skel, &opts).unwrap(), &truth, &skel, true).unwrap();
    assert!(swing.re > 1e-3 && swing.lpe > 1e-3, "{swing:?}");
    eprintln!(
        "self-transfer: RE {:.2e} LPE {:.2e}; swing only: RE {:.4} LPE {:.4}",
        r.re, r.lpe, swing.re, swing.lpe
    );
}

#[test]
fn labels_are_short_and_drawable() {
    assert_eq!(label(0.0), "0");
    assert_eq!(label(0.25), "0.25");
    assert_eq!(label(120.0), "120");
    assert_eq!(label(0.0012), "1.2E-3");
    assert_eq!(nice_ceil(0.37), 0.5);
    assert_eq!(nice_ceil(3.0), 5.0);
    for s in ["0.363", "1.2E-3", "RE", "LPE", "-4"] {
        assert!(s.chars().all(|c| glyph(c).is_some()));
    }
}

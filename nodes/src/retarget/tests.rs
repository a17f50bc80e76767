// #[cfg(test)]: this whole file is test code (declared `#[cfg(test)] mod tests;` in its parent).
use super::*;
use crate::types::{Iso3, Mesh};
use nalgebra::{Translation3, Unit};
use std::f64::consts::PI;

fn rz(a: f64) -> Quat {
    Quat::from_axis_angle(&V3::z_axis(), a)
}

/// Source skeleton: root 0 at the origin, 1 at y=1, 2 at y=2 (bone 1→2), 3 at (1,1,0) (bone 1→3).
fn base_skeleton() -> MotionSkeleton {
    MotionSkeleton {
        joints: vec![
            V3::zeros(),
            V3::y(),
            V3::new(0.0, 2.0, 0.0),
            V3::new(1.0, 1.0, 0.0),
        ],
        parents: vec![None, Some(0), Some(1), Some(1)],
        bones: vec![[0, 1], [1, 2], [1, 3]],
        fps: 30.0,
        ..Default::default()
    }
}

/// The identity-embedded rig of `skel`, scaled by `k`, with a few vertices on each bone.
fn rig_of(skel: &MotionSkeleton, k: f64) -> Rig {
    let joints: Vec<V3> = skel.joints.iter().map(|p| p * k).collect();
    let mut positions = Vec::new();
    let mut weights = Vec::new();
    for j in 1..joints.len() {
        let p = skel.parents[j].map_or(0, |p| p as usize);
        let (h, e) = (joints[p], joints[j]);
        let dir = (e - h).normalize();
        let side = if dir.x.abs() < 0.9 { V3::x() } else { V3::y() };
        let off = dir.cross(&side).normalize() * 0.1 * k;
        for s in [0.25, 0.5, 0.75] {
            positions.push(h + (e - h) * s + off);
            weights.push(vec![(j as u32, 1.0)]);
        }
    }
    Rig {
        mesh: Mesh {
            positions,
            ..Default::default()
        },
        joints,
        parents: skel.parents.clone(),
        source_joint: (0..skel.joints.len() as u32).collect(),
        embedded: vec![true; skel.joints.len()],
        weights,
    }
}

/// Fill joint positions and bone transforms from per-bone world motions (rigid about each bone's head).
fn animate(skel: &mut MotionSkeleton, frames: usize, motion: impl Fn(usize) -> (V3, Vec<Quat>)) {
    skel.joint_positions.clear();
    skel.bone_transforms.clear();
    for t in 0..frames {
        let (root_t, g) = motion(t); // g[j]: global rotation of joint j's bone (g[0] = root)
        let mut pos = vec![V3::zeros(); skel.joints.len()];
        pos[0] = skel.joints[0] + root_t;
        for j in 1..skel.joints.len() {
            let p = skel.parents[j].map_or(0, |p| p as usize);
            pos[j] = pos[p] + g[j] * (skel.joints[j] - skel.joints[p]);
        }
        let bt = skel
            .bones
            .iter()
            .map(|b| {
                let (h, c) = (b[0] as usize, b[1] as usize);
                let r = g[c];
                // x ↦ pos[h] + r (x − rest[h])
                Iso3::from_parts(Translation3::from(pos[h] - r * skel.joints[h]), r)
            })
            .collect();
        skel.joint_positions.push(pos);
        skel.bone_transforms.push(bt);
    }
}

/// Bone 1→2 slides along x by 0.3·t/n while bone 1→3 and the rest stand still: a motion no rotation of a
/// jointed chain reproduces (the bone leaves its joint), as SSDR bones fitted to a partial view may.
fn sliding_skeleton(n: usize, slide: f64) -> MotionSkeleton {
    let mut skel = base_skeleton();
    animate(&mut skel, n, |_| (V3::zeros(), vec![Quat::identity(); 4]));
    for t in 0..n {
        let d = V3::new(slide * t as f64 / n as f64, 0.0, 0.0);
        skel.bone_transforms[t][1] = Iso3::from_parts(Translation3::from(d), Quat::identity());
    }
    skel
}

#[test]
fn rigid_mode_moves_every_bone_by_its_source_bone() {
    let n = 10;
    let skel = sliding_skeleton(n, 0.3);
    let rig = rig_of(&skel, 1.0);
    let rigid = RetargetOptions {
        rigid: true,
        ..Default::default()
    };
    let anim = retarget(&rig, &skel, &rigid).unwrap();
    assert_eq!(anim.joint_offsets.len(), n);
    let rot = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
    assert!(rot.joint_offsets.is_empty());
    for t in 0..n {
        let d = 0.3 * t as f64 / n as f64;
        for (i, x) in rig.mesh.positions.iter().enumerate() {
            let j = rig.weights[i][0].0;
            // Vertices of bone 1→2 (rig joint 2) slide; the others stay (exactly, both modes for them).
            let want = if j == 2 { x + V3::new(d, 0.0, 0.0) } else { *x };
            let e = (anim.vertices[t][i] - want).norm();
            assert!(e < 1e-9, "frame {t} vertex {i}: {e}");
            assert!(
                (rot.vertices[t][i] - x).norm() < 1e-9,
                "rotations mode moved {i}"
            );
        }
        // The joint itself moves with its bone: an offset of d along x at rig joint 2, none elsewhere.
        assert!((anim.joint_offsets[t][2] - V3::new(d, 0.0, 0.0)).norm() < 1e-9);
        assert!(anim.joint_offsets[t][3].norm() < 1e-9);
    }
}

#[test]
fn rigid_blend_and_tolerance_fall_back_to_the_rotations_mode() {
    let n = 10;
    let skel = sliding_skeleton(n, 0.3);
    let rig = rig_of(&skel, 1.0);
    let rot = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
    let with = |blend: f64, tolerance: f64| {
        retarget(
            &rig,
            &skel,
            &RetargetOptions {
                rigid: true,
                rigid_blend: blend,
                rigid_tolerance: tolerance,
                ..Default::default()
            },
        )
        .unwrap()
    };
    // Blend 0 is the rotations mode exactly.
    let zero = with(0.0, 0.0);
    for t in 0..n {
        for (a, b) in zero.vertices[t].iter().zip(&rot.vertices[t]) {
            assert!((a - b).norm() < 1e-12);
        }
    }
    // Half way: the sliding bone's vertices move half the slide.
    let half = with(0.5, 0.0);
    let t = n - 1;
    let d = 0.3 * t as f64 / n as f64;
    let i = rig.weights.iter().position(|w| w[0].0 == 2).unwrap();
    let got = half.vertices[t][i] - rig.mesh.positions[i];
    assert!((got - V3::new(0.5 * d, 0.0, 0.0)).norm() < 1e-9, "{got:?}");
    // Tolerance: the slide (0.27 at the last frame) against a bone of length 1. At tolerance 1 the blend is
    // exp(−0.27²); at 0.01 the rigid motion is far outside the tolerance and the bone keeps its rotations.
    let tol = with(1.0, 1.0);
    let a = (-(d * d)).exp();
    let got = tol.vertices[t][i] - rig.mesh.positions[i];
    assert!(
        (got - V3::new(a * d, 0.0, 0.0)).norm() < 1e-9,
        "{got:?} vs {}",
        a * d
    );
    let tight = with(1.0, 0.01);
    assert!((tight.vertices[t][i] - rig.mesh.positions[i]).norm() < 1e-9);
}

#[test]
fn identity_embedding_reproduces_rotation_with_twist() {
    let mut skel = base_skeleton();
    let n = 20;
    let swing = |t: usize| 0.08 * t as f64;
    let twist = |t: usize| 0.05 * t as f64;
    animate(&mut skel, n, |t| {
        let g2 = rz(swing(t)) * Quat::from_axis_angle(&V3::y_axis(), twist(t));
        (
            V3::new(0.01 * t as f64, 0.0, 0.0),
            vec![Quat::identity(), Quat::identity(), g2, Quat::identity()],
        )
    });
    let rig = rig_of(&skel, 1.0);
    let anim = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
    assert_eq!(anim.local_rotations.len(), n);
    for t in 0..n {
        for j in 0..4 {
            let e = (anim.joint_positions[t][j] - skel.joint_positions[t][j]).norm();
            assert!(e < 1e-9, "frame {t} joint {j}: {e}");
        }
        let want = rz(swing(t)) * Quat::from_axis_angle(&V3::y_axis(), twist(t));
        assert!(
            anim.local_rotations[t][2].angle_to(&want) < 1e-9,
            "twist of frame {t}"
        );
        // An off-axis vertex of bone 1→2 follows swing and twist.
        let v = rig.mesh.positions[3];
        let expect = skel.joint_positions[t][1] + want * (v - skel.joints[1]);
        assert!((anim.vertices[t][3] - expect).norm() < 1e-9);
    }
    // Frame 0 is exactly the rest pose.
    for q in &anim.local_rotations[0] {
        assert!(q.angle() < 1e-12);
    }
    for (a, b) in anim.vertices[0].iter().zip(&rig.mesh.positions) {
        assert!((a - b).norm() < 1e-12);
    }
    // Without bone transforms the twist is lost but the joints still follow.
    let opts = RetargetOptions {
        bone_twist: false,
        ..Default::default()
    };
    let swing_only = retarget(&rig, &skel, &opts).unwrap();
    let t = n - 1;
    assert!(swing_only.local_rotations[t][2].angle_to(&rz(swing(t))) < 1e-9);
    assert!((swing_only.joint_positions[t][2] - skel.joint_positions[t][2]).norm() < 1e-9);
}

#[test]
fn slow_rotation_has_no_sign_flips() {
    let mut skel = base_skeleton();
    skel.bone_transforms.clear();
    let n = 90;
    animate(&mut skel, n, |t| {
        let a = 0.09 * t as f64; // passes π and 2π
        (
            V3::zeros(),
            vec![rz(0.3 * a), Quat::identity(), rz(a), rz(-0.5 * a)],
        )
    });
    for with_bones in [true, false] {
        let mut s = skel.clone();
        if !with_bones {
            s.bone_transforms.clear();
        }
        let anim = retarget(&rig_of(&s, 1.0), &s, &RetargetOptions::default()).unwrap();
        for t in 1..n {
            for j in 0..4 {
                let d = anim.local_rotations[t][j]
                    .coords
                    .dot(&anim.local_rotations[t - 1][j].coords);
                assert!(d >= 0.0, "sign flip at frame {t} joint {j}");
                let e = (anim.joint_positions[t][j] - s.joint_positions[t][j]).norm();
                assert!(e < 1e-9, "frame {t} joint {j}: {e}");
            }
        }
    }
}

#[test]
fn swing_only_has_no_twist_flip_near_antiparallel() {
    // Bone 1→2 swings to near −y, then sweeps across −y at 0.02 rad: the minimal swing from rest would
    // twist by ~160° in a few frames; the transported rotation changes only as much as the direction.
    let mut skel = base_skeleton();
    let mut dirs: Vec<V3> = (0..=30)
        .map(|i| rz(PI * 0.95 * i as f64 / 30.0) * V3::y())
        .collect();
    let last = dirs[30];
    let start = V3::new(-0.16, -1.0, 0.02).normalize();
    dirs.extend((1..=10).map(|i| last.lerp(&start, i as f64 / 10.0).normalize()));
    dirs.extend((0..=32).map(|i| V3::new(-0.16 + 0.01 * i as f64, -1.0, 0.02).normalize()));
    // Back to rest through +x (below TRANSPORT_ANGLE), then hold: the leftover twist relaxes away.
    let swept = *dirs.last().unwrap();
    let side = V3::new(1.0, 0.0, 0.3).normalize();
    dirs.extend((1..=20).map(|i| swept.lerp(&side, i as f64 / 20.0).normalize()));
    dirs.extend((1..=20).map(|i| side.lerp(&V3::y(), i as f64 / 20.0).normalize()));
    dirs.extend((0..80).map(|_| V3::y()));
    let n = dirs.len();
    skel.joint_positions = (0..n)
        .map(|t| {
            let mut p = skel.joints.clone();
            p[2] = p[1] + dirs[t];
            p
        })
        .collect();
    let anim = retarget(&rig_of(&skel, 1.0), &skel, &RetargetOptions::default()).unwrap();
    for t in 1..n {
        let step = anim.local_rotations[t][2].angle_to(&anim.local_rotations[t - 1][2]);
        let dstep = dirs[t].angle(&dirs[t - 1]);
        assert!(
            step < dstep + TWIST_RELAX + 1e-9,
            "frame {t}: rotation step {step} for direction step {dstep}"
        );
        assert!((anim.joint_positions[t][2] - skel.joint_positions[t][2]).norm() < 1e-9);
    }
    assert!(anim.local_rotations[n - 1][2].angle() < 1e-9);
}

/// A whole-body rigid motion M(t) of the source, retargeted onto the rig scaled by 2, rotated by A and moved
/// by c: every rig vertex x (source counterpart x_s = `source_point(x)`) must move to c + 2A·M(t)·x_s exactly,
/// including the translation that the rotation about the rig root implies.
#[test]
fn whole_body_rigid_motion_is_reproduced_in_a_similar_frame() {
    let mut skel = base_skeleton();
    let motions: Vec<(Quat, V3)> = (0..6)
        .map(|t| {
            let a = 0.2 * t as f64;
            (
                Quat::from_axis_angle(&Unit::new_normalize(V3::new(0.3, 1.0, -0.2)), a),
                V3::new(0.5 * a, -0.1 * a, 0.3 * a),
            )
        })
        .collect();
    // Whole-body motion x ↦ R x + T, i.e. about the root at the origin: root displacement T, all bones R.
    animate(&mut skel, motions.len(), |t| {
        (motions[t].1, vec![motions[t].0; 4])
    });
    let a = Quat::from_axis_angle(&Unit::new_normalize(V3::new(1.0, -0.5, 0.4)), 0.9);
    let c = V3::new(3.0, -2.0, 7.0);
    let mut rig = rig_of(&skel, 1.0);
    for p in rig.joints.iter_mut().chain(rig.mesh.positions.iter_mut()) {
        *p = c + a * (*p * 2.0);
    }
    let opts = RetargetOptions {
        root_from_bones: true,
        ..Default::default()
    };
    let anim = retarget(&rig, &skel, &opts).unwrap();
    let rest = &skel.joint_positions[0];
    let (fa, k) = (fit_frame(&rig, rest), size_ratio(&rig, rest));
    assert!(fa.angle_to(&a) < 1e-9 && (k - 2.0).abs() < 1e-9);
    for (t, (r, tr)) in motions.iter().enumerate() {
        for (i, x) in rig.mesh.positions.iter().enumerate() {
            let xs = source_point(&rig, rest, &fa, k, x);
            let want = c + a * ((r * xs + tr) * 2.0);
            let got = anim.vertices[t][i];
            assert!(
                (got - want).norm() < 1e-9,
                "frame {t} vertex {i}: {got} ≠ {want}"
            );
        }
    }
}

#[test]
fn root_translation_scales_with_target_size() {
    let mut skel = base_skeleton();
    let n = 10;
    animate(&mut skel, n, |t| {
        (
            V3::new(0.1 * t as f64, 0.05 * t as f64, 0.0),
            vec![
                Quat::identity(),
                rz(0.02 * t as f64),
                rz(0.1 * t as f64),
                Quat::identity(),
            ],
        )
    });
    let rig = rig_of(&skel, 2.0);
    assert!((size_ratio(&rig, &skel.joint_positions[0]) - 2.0).abs() < 1e-12);
    let anim = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
    for t in 0..n {
        let want = (skel.joint_positions[t][0] - skel.joint_positions[0][0]) * 2.0;
        assert!((anim.root_translation[t] - want).norm() < 1e-12);
        for j in 0..4 {
            let e = (anim.joint_positions[t][j] - skel.joint_positions[t][j] * 2.0).norm();
            assert!(e < 1e-9, "frame {t} joint {j}: {e}");
        }
    }
}

#[test]
fn frame_fit_expresses_motion_in_the_target_frame() {
    // The target rig is the source rotated by A (e.g. camera → glTF): the target's motion is A · source.
    let mut skel = base_skeleton();
    skel.joints[0] = V3::new(0.0, 0.0, 0.3); // make the joints span 3-D
    let n = 8;
    animate(&mut skel, n, |t| {
        (
            V3::new(0.0, 0.0, 0.05 * t as f64),
            vec![
                Quat::identity(),
                rz(0.05 * t as f64),
                rz(0.2 * t as f64),
                Quat::identity(),
            ],
        )
    });
    let a = Quat::from_axis_angle(&Unit::new_normalize(V3::new(1.0, 0.2, -0.4)), 2.0);
    let mut rig = rig_of(&skel, 1.0);
    rig.joints = rig.joints.iter().map(|p| a * p).collect();
    rig.mesh.positions = rig.mesh.positions.iter().map(|p| a * p).collect();
    assert!(fit_frame(&rig, &skel.joint_positions[0]).angle_to(&a) < 1e-9);
    let anim = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
    for t in 0..n {
        for j in 0..4 {
            let e = (anim.joint_positions[t][j] - a * skel.joint_positions[t][j]).norm();
            assert!(e < 1e-9, "frame {t} joint {j}: {e}");
        }
    }
}

#[test]
fn dropped_joints_follow_their_parent() {
    let mut skel = base_skeleton();
    let n = 6;
    animate(&mut skel, n, |t| {
        let a = 0.1 * t as f64;
        (
            V3::zeros(),
            vec![Quat::identity(), rz(a), rz(-a), rz(2.0 * a)],
        )
    });
    let mut rig = rig_of(&skel, 1.0);
    rig.embedded[3] = false;
    let anim = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
    for t in 0..n {
        assert!(anim.local_rotations[t][3].angle() < 1e-12);
        // Joint 3 moves rigidly with bone 0→1 (global rotation rz(a) about the root).
        let want = rz(0.1 * t as f64) * skel.joints[3];
        assert!((anim.joint_positions[t][3] - want).norm() < 1e-9);
        assert!((anim.joint_positions[t][2] - skel.joint_positions[t][2]).norm() < 1e-9);
    }
}

#[test]
fn smoothing_keeps_rest_and_reduces_jitter() {
    let mut skel = base_skeleton();
    let n = 30;
    animate(&mut skel, n, |t| {
        let jitter = if t % 2 == 0 { 0.05 } else { -0.05 };
        (
            V3::zeros(),
            vec![
                Quat::identity(),
                Quat::identity(),
                rz(0.02 * t as f64 + jitter * (t > 0) as u8 as f64),
                Quat::identity(),
            ],
        )
    });
    let rig = rig_of(&skel, 1.0);
    let raw = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
    let opts = RetargetOptions {
        smooth: 2.0,
        ..Default::default()
    };
    let sm = retarget(&rig, &skel, &opts).unwrap();
    assert!(sm.local_rotations[0][2].angle() < 1e-12);
    let rough = |a: &Animation| -> f64 {
        (2..n - 1)
            .map(|t| a.local_rotations[t][2].angle_to(&a.local_rotations[t - 1][2]))
            .sum()
    };
    assert!(rough(&sm) < 0.5 * rough(&raw));
}

#[test]
fn bad_inputs_give_errors() {
    let skel = base_skeleton(); // no frames
    let rig = rig_of(&skel, 1.0);
    assert!(retarget(&rig, &skel, &RetargetOptions::default()).is_err());
    let mut skel = base_skeleton();
    animate(&mut skel, 2, |_| (V3::zeros(), vec![Quat::identity(); 4]));
    let mut bad = rig.clone();
    bad.source_joint[2] = 9;
    let e = retarget(&bad, &skel, &RetargetOptions::default()).unwrap_err();
    assert!(e.to_string().contains("source joint 9"));
    skel.joint_positions[1][2].x = f64::NAN;
    assert!(retarget(&rig, &skel, &RetargetOptions::default()).is_err());
}

#[test]
fn node_cooks() {
    let mut skel = base_skeleton();
    animate(&mut skel, 3, |t| {
        (
            V3::zeros(),
            vec![
                Quat::identity(),
                Quat::identity(),
                rz(0.1 * t as f64),
                Quat::identity(),
            ],
        )
    });
    let rig = rig_of(&skel, 1.0);
    let mut values = std::collections::BTreeMap::new();
    values.insert(
        "rig".to_string(),
        t4d_runtime::Value::encode(rig).unwrap().0,
    );
    values.insert(
        "skeleton".to_string(),
        t4d_runtime::Value::encode(skel).unwrap().0,
    );
    let ctx = CookCtx::standalone("retarget", Default::default());
    assert!(Retarget.cook(&ctx, &Inputs::from_values(values)).is_ok());
}

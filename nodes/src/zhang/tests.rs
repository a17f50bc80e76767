use super::*;
use crate::skeleton::validate_skeleton;
use crate::ssdr::tests::synth::*;
use crate::ssdr::transforms::Rt;

#[test]
fn joint_between_recovers_a_hinge() {
    let c = chain(2, 50, 8, 1.0);
    let ta: Vec<Rt> = c.transforms.iter().map(|f| f[0]).collect();
    let tb: Vec<Rt> = c.transforms.iter().map(|f| f[1]).collect();
    let (p, m) = joint_between(&ta, &tb, &V3::new(0.9, 0.05, 0.1), JOINT_REG);
    // The hinge axis is z: x, y are determined, z stays near the prior.
    assert!((p.x - 1.0).abs() < 1e-3 && p.y.abs() < 1e-3, "{p:?}");
    for (t, q) in m.iter().enumerate() {
        assert!((q - c.transforms[t][0].apply(&p)).norm() < 1e-3);
    }
}

#[test]
fn three_segment_arm_gives_a_valid_tree_with_joints_at_the_hinges() {
    let c = chain(3, 200, 12, 1.0);
    let opt = ZhangOptions {
        clusters: 3,
        samples: 300,
        ..Default::default()
    };
    let skel = zhang_skeleton(None, &trajectory(c.frames.clone()), &opt).unwrap();
    validate_skeleton(&skel).unwrap();
    for h in &c.hinges[..2] {
        let d = skel
            .joints
            .iter()
            .map(|j| (j - h).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(d < 0.15, "no joint near the hinge {h:?}: {:?}", skel.joints);
    }
}

#[test]
fn errors_on_bad_input() {
    let c = chain(2, 50, 3, 0.5);
    let opt = ZhangOptions::default();
    assert!(zhang_skeleton(None, &trajectory(vec![]), &opt).is_err());
    let mesh = Mesh {
        positions: c.rest[..10].to_vec(),
        ..Default::default()
    };
    assert!(zhang_skeleton(Some(&mesh), &trajectory(c.frames.clone()), &opt).is_err());
}

use super::cost::Stats;
use super::*;
use crate::skeleton::validate_skeleton;
use crate::ssdr::tests::synth::*;
use crate::types::V3;

#[test]
fn decomposes_a_star_and_a_cycle() {
    // Star: centre 0 with three arms of 2 nodes each.
    let edges = [[0, 1], [1, 2], [0, 3], [3, 4], [0, 5], [5, 6]];
    let c = decompose_curves(7, &edges);
    assert_eq!(c.len(), 3);
    assert!(c.iter().all(|p| p.len() == 3 && (p[0] == 0 || p[2] == 0)));
    // A pure 6-cycle becomes two curves.
    let ring: Vec<[u32; 2]> = (0..6).map(|k| [k, (k + 1) % 6]).collect();
    let c = decompose_curves(6, &ring);
    assert_eq!(c.len(), 2);
    assert_eq!(c.iter().map(|p| p.len() - 1).sum::<usize>(), 6);
}

#[test]
fn rigid_cost_from_statistics_matches_kabsch() {
    let c = chain(2, 100, 3, 0.8);
    let f = &c.frames[2];
    let mut s = Stats::default();
    for (u, x) in c.rest.iter().zip(f) {
        s.add(u, x);
    }
    let m = crate::geom::kabsch(&c.rest, f, None).unwrap();
    let direct: f64 = c
        .rest
        .iter()
        .zip(f)
        .map(|(u, x)| ((m * nalgebra::Point3::from(*u)).coords - x).norm_squared())
        .sum();
    assert!(
        (s.cost() - direct).abs() < 1e-9 * (1.0 + direct),
        "{} vs {direct}",
        s.cost()
    );
}

#[test]
fn hinge_chain_is_split_at_the_hinge() {
    let c = chain(2, 200, 12, 1.0);
    let curve = chain_curve(&c, 0.05);
    let traj = trajectory(c.frames.clone());
    let (skel, rep) = split_bones(&curve, &traj, &SplitOptions::default()).unwrap();
    validate_skeleton(&skel).unwrap();
    assert_eq!(rep.curves, 1);
    assert_eq!(skel.bones.len(), 2, "{rep:?}");
    // The middle joint (degree 2) is at the hinge.
    let mid = (0..3)
        .find(|&j| {
            skel.bones
                .iter()
                .filter(|b| b.contains(&(j as u32)))
                .count()
                == 2
        })
        .unwrap();
    assert!(
        (skel.joints[mid] - c.hinges[0]).norm() <= 0.051,
        "{:?}",
        skel.joints[mid]
    );
    // Root: no junction → a leaf.
    let root = skel.root().unwrap();
    assert_ne!(root, mid);
    // Joint motion follows the hinge.
    for (t, f) in skel.joint_positions.iter().enumerate() {
        let truth = c.transforms[t][0].apply(&c.hinges[0]);
        assert!((f[mid] - truth).norm() < 0.08, "frame {t}");
    }
}

#[test]
fn three_segment_chain_gets_three_bones_and_rigid_parts_stay_whole() {
    let c = chain(3, 150, 10, 0.9);
    let curve = chain_curve(&c, 0.05);
    let (skel, _) = split_bones(
        &curve,
        &trajectory(c.frames.clone()),
        &SplitOptions::default(),
    )
    .unwrap();
    validate_skeleton(&skel).unwrap();
    assert_eq!(skel.bones.len(), 3);
    for h in &c.hinges[..2] {
        assert!(
            skel.joints.iter().any(|j| (j - h).norm() <= 0.051),
            "no joint at {h:?}"
        );
    }
    // A rigid (non-moving) sequence is not split.
    let still = trajectory(vec![c.rest.clone(); 4]);
    let (skel, rep) = split_bones(&curve, &still, &SplitOptions::default()).unwrap();
    assert_eq!((skel.bones.len(), rep.splits), (1, 0));
}

#[test]
fn star_root_is_the_junction() {
    // Three straight arms from the origin; vertices along each arm, moving rigidly.
    let dirs = [V3::x(), V3::y(), -V3::x()];
    let mut nodes = vec![V3::zeros()];
    let mut edges = Vec::new();
    for d in &dirs {
        for k in 1..=10 {
            nodes.push(d * (k as f64 * 0.1));
            let id = nodes.len() as u32 - 1;
            edges.push([if k == 1 { 0 } else { id - 1 }, id]);
        }
    }
    let mut rest = Vec::new();
    let mut vn = Vec::new();
    for (k, p) in nodes.iter().enumerate() {
        for s in 0..6 {
            let a = s as f64;
            rest.push(p + V3::new(0.02 * a.cos(), 0.02 * a.sin(), 0.01 * a));
            vn.push(k as u32);
        }
    }
    let curve = CurveSkeleton {
        nodes,
        edges,
        vertex_node: vn,
    };
    let frames = vec![
        rest.clone(),
        rest.iter().map(|p| p + V3::new(0.1, 0.0, 0.0)).collect(),
    ];
    let (skel, _) = split_bones(&curve, &trajectory(frames), &SplitOptions::default()).unwrap();
    validate_skeleton(&skel).unwrap();
    assert_eq!(skel.bones.len(), 3);
    assert!(skel.joints[skel.root().unwrap()].norm() < 1e-12);
}

#[test]
fn errors_on_bad_input() {
    let c = chain(2, 50, 3, 0.5);
    let curve = chain_curve(&c, 0.1);
    let opt = SplitOptions::default();
    assert!(split_bones(&curve, &trajectory(vec![]), &opt).is_err());
    let short = trajectory(vec![c.rest[..10].to_vec()]);
    assert!(split_bones(&curve, &short, &opt).is_err());
    let mut bad = curve.clone();
    bad.vertex_node[0] = 999;
    assert!(split_bones(&bad, &trajectory(c.frames.clone()), &opt).is_err());
    let mut none = curve.clone();
    none.edges.clear();
    assert!(split_bones(&none, &trajectory(c.frames.clone()), &opt).is_err());
}

#[test]
fn node_cooks() {
    let c = chain(2, 60, 4, 0.5);
    let mut m = std::collections::BTreeMap::new();
    m.insert(
        "curve".to_string(),
        t4d_runtime::Value::encode(chain_curve(&c, 0.1)).unwrap().0,
    );
    m.insert(
        "trajectory".to_string(),
        t4d_runtime::Value::encode(trajectory(c.frames.clone()))
            .unwrap()
            .0,
    );
    let ctx = CookCtx::standalone("split", Default::default());
    assert!(SplitBones.cook(&ctx, &Inputs::from_values(m)).is_ok());
}

//! Issue 4 measurement on real data: NICP from frame 0 to frame 110 of DeepDeform seq258 (a shirt), against
//! its ground-truth scene flow. Skips cleanly when `../shared` is absent (the data may not ship).

use std::path::Path;
use std::sync::Arc;

use t4d_nodes::types::{Mesh, Trajectory};
use t4d_runtime::{Cache, Evaluator, Graph};

fn read_sflow(path: &Path) -> Option<(usize, usize, Vec<f32>)> {
    let b = std::fs::read(path).ok()?;
    let u = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]) as usize;
    let (w, h, c) = (u(0), u(4), u(8));
    if c != 3 || b.len() != 12 + 4 * w * h * c {
        return None;
    }
    let data = b[12..]
        .chunks_exact(4)
        .map(|q| f32::from_le_bytes([q[0], q[1], q[2], q[3]]))
        .collect();
    Some((w, h, data))
}

#[test]
fn deepdeform_seq258_end_point_error() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/deepdeform-seq258");
    if !data.is_dir() {
        eprintln!("skipping: {} not found", data.display());
        return;
    }
    let Some((w, h, flow)) = read_sflow(&data.join("scene_flow/shirt_000000_000110.sflow")) else {
        panic!("cannot read the scene flow file");
    };
    let text = format!(
        r#"(version: 1, nodes: {{
            "depth": (type: "DepthLoader", params: {{ "path": "{}", "partial_masks": true }}),
            "bp": (type: "BackProject", params: {{ "world_frame": false }}),
            "graph": (type: "DeformGraphBuild"),
            "nicp": (type: "NICP"),
        }}, wires: [("depth.video", "bp.video"), ("bp.mesh", "graph.mesh"), ("bp.mesh", "nicp.mesh"),
                    ("graph.graph", "nicp.graph"), ("bp.clouds", "nicp.clouds")])"#,
        data.display()
    );
    let dir = tempfile::tempdir().unwrap();
    let g = Graph::parse(
        &text,
        Some(&dir.path().join("dd.ron")),
        dir.path().to_path_buf(),
    )
    .unwrap();
    let ev = Evaluator::new(
        Arc::new(t4d_nodes::registry()),
        Arc::new(Cache::memory_only()),
    );
    let r = ev.evaluate(&g, &[]).unwrap();
    for (id, n) in &r.nodes {
        assert!(n.status.ok(), "node {id}: {:?}", n.status);
    }
    let mesh = r
        .output("bp", "mesh")
        .and_then(|v| v.get::<Mesh>())
        .unwrap();
    let traj = r
        .output("nicp", "trajectory")
        .and_then(|v| v.get::<Trajectory>())
        .unwrap();
    assert_eq!(traj.positions.len(), 2);
    let (mut sum, mut sum0, mut n) = (0.0, 0.0, 0usize);
    for (v, &px) in mesh.pixel.iter().enumerate() {
        let px = px as usize;
        let f = [flow[px], flow[w * h + px], flow[2 * w * h + px]];
        if f.iter().any(|x| !x.is_finite()) {
            continue;
        }
        let truth = t4d_nodes::types::V3::new(f[0] as f64, f[1] as f64, f[2] as f64);
        let ours = traj.positions[1][v] - traj.positions[0][v];
        sum += (ours - truth).norm();
        sum0 += truth.norm();
        n += 1;
    }
    assert!(n > 1000, "only {n} vertices have ground-truth flow");
    let epe = sum / n as f64;
    eprintln!(
        "DeepDeform seq258 0→110: mean end-point error {:.4} m over {n} vertices (zero-motion baseline {:.4} m)",
        epe,
        sum0 / n as f64
    );
    // Measured this session: EPE 0.208 m against 0.234 m for standing still. The shirt moves ~23 cm between
    // the two frames, beyond what closest-point NICP recovers in one step (issue 4 stays open); this guards that
    // tracking at least beats standing still.
    assert!(
        epe < sum0 / n as f64,
        "EPE {epe:.4} m is no better than standing still"
    );
}

//! Diagnostic (ignored): where the main job's target mesh stretches. Evaluates `graphs/transfer4d.ron` with its
//! disk cache and prints, for the worst frame, the most strained edges with the dominant rig joints of their ends.
//!   cargo test --release -p t4d-tests --test strain_diag -- --ignored --nocapture

use std::path::{Path, PathBuf};
use std::sync::Arc;

use t4d_nodes::types::Animation;
use t4d_runtime::{Cache, Evaluator, Graph};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
#[ignore]
fn strain_of_the_main_job() {
    let graph = std::env::var("GRAPH")
        .map(PathBuf::from)
        .unwrap_or_else(|_| repo().join("graphs/transfer4d.ron"));
    let reg = Arc::new(t4d_nodes::registry());
    let g = Graph::load(&graph).unwrap_or_else(|e| panic!("{e}"));
    let cache = Cache::with_disk(graph.parent().unwrap().join(".t4d-cache"));
    let ev = Evaluator::new(reg, Arc::new(cache));
    let r = ev
        .evaluate(&g, &["retarget".to_string()])
        .unwrap_or_else(|e| panic!("{e}"));
    let anim = r
        .output("retarget", "animation")
        .and_then(|v| v.get::<Animation>())
        .cloned()
        .expect("animation");
    let mesh = &anim.rig.mesh;
    let edges = t4d_nodes::distortion::welded_edges(&mesh.positions, &mesh.triangles).unwrap();
    let per = t4d_nodes::distortion::strain_p99_per_frame(&anim.vertices, &edges).unwrap();
    println!(
        "per-frame p99: {:?}",
        per.iter()
            .map(|x| (x * 100.0).round() / 100.0)
            .collect::<Vec<_>>()
    );
    let (wf, _) = per
        .iter()
        .enumerate()
        .fold((0, 0.0), |a, (i, &x)| if x > a.1 { (i, x) } else { a });
    let f0 = &anim.vertices[0];
    let ft = &anim.vertices[wf];
    let mut s: Vec<(f64, [u32; 2])> = edges
        .iter()
        .map(|&[a, b]| {
            let l0 = (f0[a as usize] - f0[b as usize]).norm();
            let lt = (ft[a as usize] - ft[b as usize]).norm();
            ((lt / l0.max(1e-12) - 1.0).abs(), [a, b])
        })
        .collect();
    s.sort_by(|x, y| y.0.total_cmp(&x.0));
    let dom = |v: u32| -> Vec<(u32, f64)> {
        let w = &anim.rig.weights;
        w[v as usize]
            .iter()
            .map(|&(j, x)| (j, (x * 100.0).round() / 100.0))
            .collect()
    };
    println!("worst frame {wf}; joints: {}", anim.rig.joints.len());
    for (j, p) in anim.rig.joints.iter().enumerate() {
        println!(
            "  joint {j} parent {:?} src {} at {:.1?}",
            anim.rig.parents[j],
            anim.rig.source_joint[j],
            p.as_slice()
        );
    }
    for (x, [a, b]) in s.iter().take(25) {
        println!(
            "strain {x:.2}: {a} {:?} — {b} {:?}  at {:.1?}",
            dom(*a),
            dom(*b),
            f0[*a as usize].as_slice()
        );
    }
}

//! CI guard of the quality suite (issue 12): one short case on the bundled data through `graphs/eval.ron`, with
//! thresholds on the ratios to the no-motion floor, PJE, tracking and strain; and the same capture transferred
//! onto a re-proportioned Fox (cross-character ground truth). The full suite is `t4d-graph suite
//! suites/quality.ron` (docs/quality.md); these thresholds sit a margin above what it measures on these cases.

// Test helpers panic on a failure, as the tests that call them do (clippy's allow-unwrap-in-tests covers only
// the #[test] functions themselves).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use t4d_nodes::types::Metrics;
use t4d_runtime::{Cache, EvalResult, Evaluator, Graph};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn run(ev: &Evaluator, dir: &Path, sets: &[String]) -> EvalResult {
    let reg = t4d_nodes::registry();
    let path = repo().join("graphs/eval.ron");
    let mut g = Graph::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let cwd = std::env::current_dir().unwrap();
    let mut all: Vec<String> = sets.to_vec();
    all.push(format!("evaluate.out={}", dir.join("eval.json").display()));
    for s in &all {
        g.set_param_cli(&reg, s, &cwd)
            .unwrap_or_else(|e| panic!("{e}"));
    }
    let r = ev
        .evaluate(&g, &["evaluate".to_string(), "tracking".to_string()])
        .unwrap_or_else(|e| panic!("{e}"));
    for (id, n) in &r.nodes {
        assert!(n.status.ok(), "node {id} ({}): {:?}", n.type_name, n.status);
    }
    r
}

fn metrics(r: &EvalResult, node: &str) -> Metrics {
    r.output(node, "metrics")
        .and_then(|v| v.get::<Metrics>())
        .cloned()
        .expect("metrics output")
}

#[test]
fn fox_walk_side_and_a_long_legged_fox_beat_the_floor() {
    let dir = tempfile::tempdir().unwrap();
    let ev = Evaluator::new(
        Arc::new(t4d_nodes::registry()),
        Arc::new(Cache::memory_only()),
    );
    // self-transfer: the paper's protocol (graphs/eval.ron as it is: Fox Walk, 60 frames, side view)
    let r = run(&ev, dir.path(), &[]);
    let m = metrics(&r, "evaluate");
    let t = metrics(&r, "tracking");
    let v = |k: &str| m.values[k];
    eprintln!(
        "self: pje {:.3} re {:.4} re_ratio {:.3} lpe_ratio {:.3} strain {:.3}; tracking {:.3} / {:.3} %",
        v("pje"),
        v("re"),
        v("re_ratio"),
        v("lpe_ratio"),
        v("strain_p99_mean"),
        t.values["mean_error_pct"],
        t.values["worst_frame_error_pct"]
    );
    assert!(
        t.values["worst_frame_error_pct"] <= 1.0,
        "tracking worst frame"
    );
    assert!(v("pje") >= 0.9, "pje {}", v("pje"));
    assert!(v("re") <= 0.09, "re {}", v("re"));
    assert!(v("re_ratio") <= GUARD_RATIO, "re_ratio {}", v("re_ratio"));
    assert!(
        v("lpe_ratio") <= GUARD_RATIO,
        "lpe_ratio {}",
        v("lpe_ratio")
    );
    assert!(
        v("strain_p99_mean") <= GUARD_STRAIN,
        "strain {}",
        v("strain_p99_mean")
    );

    // cross-character: the same capture (NICP is cached in `ev`) onto a Fox with longer legs and a shorter tail
    let r = run(
        &ev,
        dir.path(),
        &["target.bone_scale=Leg=1.4,Foot01=1.4,Arm=1.4,Tail=0.6".to_string()],
    );
    let m = metrics(&r, "evaluate");
    let v = |k: &str| m.values[k];
    eprintln!(
        "cross: pje {:.3} re_ratio {:.3} lpe_ratio {:.3} strain {:.3}",
        v("pje"),
        v("re_ratio"),
        v("lpe_ratio"),
        v("strain_p99_mean")
    );
    assert!(v("re_static") > 0.0 && v("lpe_static") > 0.0);
    assert!(
        v("re_ratio") <= GUARD_CROSS_RATIO,
        "cross re_ratio {}",
        v("re_ratio")
    );
    assert!(
        v("lpe_ratio") <= GUARD_CROSS_RATIO,
        "cross lpe_ratio {}",
        v("lpe_ratio")
    );
}

const GUARD_RATIO: f64 = 0.75;
const GUARD_STRAIN: f64 = 1.0;
const GUARD_CROSS_RATIO: f64 = 1.0;

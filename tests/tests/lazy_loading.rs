//! Issue 14 on the real pipeline: a disk-cache hit loads no value. A new process with nothing changed loads
//! nothing; after an SSDR edit exactly the cached inputs of the nodes that must cook are loaded (never the depth
//! video or the point clouds, which only the cached NICP reads). The event log tells.

// Test helpers panic on a failure, as the tests that call them do (clippy's allow-unwrap-in-tests covers only
// the #[test] functions themselves).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use t4d_runtime::{Cache, CacheLevel, EvalResult, Evaluator, EventLog, Graph};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// graphs/eval.ron on 8 frames, its outputs in `out`, with `sets` applied.
fn graph(reg: &t4d_runtime::Registry, out: &Path, sets: &[String]) -> Graph {
    let path = repo().join("graphs/eval.ron");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut g = Graph::parse(&text, Some(&path), repo().join("graphs")).unwrap();
    let cwd = std::env::current_dir().unwrap();
    let mut all = vec![
        "source.frames=8".to_string(),
        format!("evaluate.out={}", out.join("eval.json").display()),
        format!("export.path={}", out.join("eval.glb").display()),
    ];
    all.extend(sets.iter().cloned());
    for s in &all {
        g.set_param_cli(reg, s, &cwd)
            .unwrap_or_else(|e| panic!("{s}: {e}"));
    }
    g
}

/// One process, as `t4d-graph eval` runs: a fresh evaluator and cache handle, reporting only.
fn process(g: &Graph, cache: &Path) -> (EvalResult, EventLog) {
    let reg = Arc::new(t4d_nodes::registry());
    let log = EventLog::new();
    let ev = Evaluator::new(reg, Arc::new(Cache::with_disk(cache)))
        .with_target_loading(false)
        .with_events(log.sink());
    let r = ev.evaluate(g, &[]).unwrap_or_else(|e| panic!("{e}"));
    for (id, n) in &r.nodes {
        assert!(n.status.ok(), "node {id}: {:?}", n.status);
    }
    (r, log)
}

#[test]
fn a_no_op_loads_nothing_and_an_ssdr_edit_loads_only_what_cooking_nodes_need() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join(".t4d-cache");
    let reg = t4d_nodes::registry();
    let g = graph(&reg, dir.path(), &[]);
    let (r1, l1) = process(&g, &cache);
    assert!(l1.cooked().contains(&"nicp".to_string()));
    let metrics = |r: &EvalResult| {
        t4d_nodes::types::Metrics::from_meta(r.meta("evaluate", "metrics").unwrap()).unwrap()
    };
    let re = metrics(&r1).values["re"];

    // Nothing changed: every node a disk hit, no value loaded, the metrics known from the manifests.
    let (r2, l2) = process(&g, &cache);
    assert!(l2.cooked().is_empty(), "{:?}", l2.cooked());
    assert_eq!(l2.hits(CacheLevel::Disk).len(), l1.cooked().len());
    assert!(l2.loaded().is_empty(), "a no-op loaded {:?}", l2.loaded());
    assert_eq!(metrics(&r2).values["re"], re);

    // An SSDR edit: SSDR and what its new skeleton feeds cook; the values loaded are exactly the cached
    // outputs wired into those nodes.
    let g3 = graph(&reg, dir.path(), &["skeleton.ssdr_iterations=3".into()]);
    let (_, l3) = process(&g3, &cache);
    let cooked: BTreeSet<String> = l3.cooked().into_iter().collect();
    assert!(cooked.contains("skeleton/ssdr"), "{cooked:?}");
    assert!(
        !cooked.contains("nicp") && !cooked.contains("render"),
        "{cooked:?}"
    );
    let flat = g3.flatten(&reg).unwrap().graph;
    let expected: BTreeSet<String> = flat
        .wires
        .iter()
        .filter(|w| cooked.contains(&w.to.node) && !cooked.contains(&w.from.node))
        .map(|w| format!("{}.{}", w.from.node, w.from.port))
        .collect();
    let loaded: BTreeSet<String> = l3.loaded().into_iter().collect();
    assert_eq!(loaded, expected);
    assert_eq!(l3.loaded().len(), loaded.len(), "each value loaded once");
    assert!(loaded.contains("nicp.trajectory"), "{loaded:?}");
    for big in ["render.video", "backproject.clouds"] {
        assert!(!loaded.contains(big), "{big} loaded: {loaded:?}");
    }
}

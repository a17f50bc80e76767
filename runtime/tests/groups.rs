//! Scenario tests of node groups (issue 18): a graph used as a node gives exactly what the same graph inlined by
//! hand gives, an edit inside a group file re-cooks exactly the changed inner node and its downstream, and
//! problems inside or across a group are located.
// Tests may panic on failure: unwrap/expect in the helpers outside #[test] too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::sync::Arc;

use t4d_runtime::{Cache, EventLog, Graph};

mod common;
use common::*;

/// `x → b (Clamp, max 100) → c (Add, offset 2) → y`; `offset` is exposed as the group's param `shift`.
const CHAIN: &str = r#"
(
    version: 1,
    doc: "clamp, then shift",
    inputs: { "x": ["b.a"] },
    outputs: { "y": "c.out" },
    params: { "shift": "c.offset" },
    nodes: {
        "b": (type: "Clamp", params: { "max": 100.0 }),
        "c": (type: "Add", params: { "offset": 2.0 }),
    },
    wires: [("b.out", "c.a")],
)
"#;

/// The outer graph: `a (Const 1) → g (the chain) → d (Add, offset 10)`, and `e` beside.
const OUTER: &str = r#"
(
    version: 1,
    nodes: {
        "a": (type: "Const", params: { "value": 1.0 }),
        "g": (type: "group:chain.ron", params: { "shift": 3.0 }),
        "d": (type: "Add", params: { "offset": 10.0 }),
        "e": (type: "Const", params: { "value": 7.0 }),
    },
    wires: [("a.out", "g.x"), ("g.y", "d.a")],
)
"#;

/// The same, inlined by hand.
const INLINED: &str = r#"
(
    version: 1,
    nodes: {
        "a": (type: "Const", params: { "value": 1.0 }),
        "b": (type: "Clamp", params: { "max": 100.0 }),
        "c": (type: "Add", params: { "offset": 3.0 }),
        "d": (type: "Add", params: { "offset": 10.0 }),
        "e": (type: "Const", params: { "value": 7.0 }),
    },
    wires: [("a.out", "b.a"), ("b.out", "c.a"), ("c.out", "d.a")],
)
"#;

/// `dir/g.ron` (OUTER, or `outer`) with `dir/groups/chain.ron` (CHAIN, or `chain`); loaded.
fn setup(dir: &Path, outer: &str, chain: &str) -> Graph {
    std::fs::create_dir_all(dir.join("groups")).unwrap();
    std::fs::write(dir.join("groups/chain.ron"), chain).unwrap();
    std::fs::write(dir.join("g.ron"), outer).unwrap();
    Graph::load(&dir.join("g.ron")).expect("graph loads")
}

fn sorted(mut v: Vec<String>) -> Vec<String> {
    v.sort();
    v
}

fn messages(g: &Graph) -> Vec<String> {
    let reg = registry();
    match g.validate(&reg) {
        Ok(()) => vec![],
        Err(e) => e.0.iter().map(|e| e.to_string()).collect(),
    }
}

#[test]
fn a_group_gives_the_outputs_digests_and_cache_entries_of_the_graph_inlined() {
    let dir = tempfile::tempdir().unwrap();
    let reg = registry();
    let grouped = setup(dir.path(), OUTER, CHAIN);
    let inlined = Graph::parse(INLINED, None, dir.path().to_path_buf()).unwrap();
    let cache = Arc::new(Cache::memory_only());
    let log = EventLog::new();
    let r1 = ev(&reg, cache.clone(), &log)
        .evaluate(&inlined, &[])
        .unwrap();
    assert_eq!(v(&r1, "d"), 1.0 + 3.0 + 10.0);
    log.clear();
    let r2 = ev(&reg, cache, &log).evaluate(&grouped, &[]).unwrap();
    // Every inner node is keyed as if inlined: the grouped graph finds every entry the inlined one made.
    assert!(log.cooked().is_empty(), "cooked: {:?}", log.cooked());
    assert_eq!(
        sorted(log.hits(t4d_runtime::CacheLevel::Memory)),
        ["a", "d", "e", "g/b", "g/c"]
    );
    for (flat, hand) in [("a", "a"), ("g/b", "b"), ("g/c", "c"), ("d", "d")] {
        assert_eq!(r2.nodes[flat].key, r1.nodes[hand].key, "{flat}");
        let (o1, o2) = (
            r1.output(hand, "out").unwrap(),
            r2.output(flat, "out").unwrap(),
        );
        assert_eq!(o1.digest(), o2.digest(), "{flat}");
    }
    // The group node itself reports its outputs (the inner c's) and its members' status.
    let g = &r2.nodes["g"];
    assert_eq!(g.type_name, "group:chain.ron");
    assert!(g.status.ok());
    assert_eq!(
        r2.output("g", "y").unwrap().digest(),
        r1.output("c", "out").unwrap().digest()
    );
    assert!(r2
        .input_files
        .contains(&dir.path().join("groups/chain.ron")));
    // A target that is a group evaluates its members (and what they need), nothing else.
    log.clear();
    let cache = Arc::new(Cache::memory_only());
    ev(&reg, cache, &log)
        .evaluate(&grouped, &["g".into()])
        .unwrap();
    assert_eq!(sorted(log.cooked()), ["a", "g/b", "g/c"]);
}

#[test]
fn an_edit_inside_the_group_file_recooks_exactly_that_node_and_its_downstream() {
    let dir = tempfile::tempdir().unwrap();
    let reg = registry();
    let cache = Arc::new(Cache::memory_only());
    let log = EventLog::new();
    let g = setup(dir.path(), OUTER, CHAIN);
    ev(&reg, cache.clone(), &log).evaluate(&g, &[]).unwrap();
    assert_eq!(sorted(log.cooked()), ["a", "d", "e", "g/b", "g/c"]);

    // The clamp's bound changes but stays above the input: b re-cooks to the same value, and early cutoff keeps
    // everything after it (inside and outside the group) cached.
    log.clear();
    let g = setup(dir.path(), OUTER, &CHAIN.replace("100.0", "50.0"));
    let r = ev(&reg, cache.clone(), &log).evaluate(&g, &[]).unwrap();
    assert_eq!(log.cooked(), ["g/b"]);
    assert_eq!(v(&r, "d"), 14.0);

    // The clamp now cuts the input: b and everything downstream of it re-cook, across the boundary.
    log.clear();
    let g = setup(dir.path(), OUTER, &CHAIN.replace("100.0", "0.5"));
    let r = ev(&reg, cache.clone(), &log).evaluate(&g, &[]).unwrap();
    assert_eq!(sorted(log.cooked()), ["d", "g/b", "g/c"]);
    assert_eq!(v(&r, "d"), 0.5 + 3.0 + 10.0);

    // The outer graph's exposed param re-cooks the inner node it sets, and downstream.
    log.clear();
    let g = setup(
        dir.path(),
        &OUTER.replace("\"shift\": 3.0", "\"shift\": 4.0"),
        &CHAIN.replace("100.0", "0.5"),
    );
    let r = ev(&reg, cache, &log).evaluate(&g, &[]).unwrap();
    assert_eq!(sorted(log.cooked()), ["d", "g/c"]);
    assert_eq!(v(&r, "d"), 0.5 + 4.0 + 10.0);
}

#[test]
fn a_group_that_includes_itself_is_a_located_cycle_error() {
    let dir = tempfile::tempdir().unwrap();
    // chain.ron uses chain.ron.
    let selfish = CHAIN.replace(
        "\"c\": (type: \"Add\", params: { \"offset\": 2.0 }),",
        "\"c\": (type: \"Add\", params: { \"offset\": 2.0 }),\n        \"again\": (type: \"group:chain.ron\"),",
    );
    let g = setup(dir.path(), OUTER, &selfish);
    let m = messages(&g);
    assert_eq!(m.len(), 1, "{m:?}");
    let chain = dir.path().join("groups/chain.ron");
    // Located in the group file, at the node that includes it again, naming the outer node and where it is.
    assert!(
        m[0].starts_with(&format!("{}:11:", chain.display())),
        "{m:?}"
    );
    assert!(m[0].contains("node `g` (group:chain.ron, at "), "{m:?}");
    assert!(m[0].contains("group cycle"), "{m:?}");
    // Two groups that include each other.
    std::fs::write(
        dir.path().join("groups/other.ron"),
        CHAIN
            .replace(
                "(type: \"Clamp\", params: { \"max\": 100.0 })",
                "(type: \"group:chain.ron\")",
            )
            .replace(
                "inputs: { \"x\": [\"b.a\"] },",
                "inputs: { \"x\": [\"b.x\"] },",
            )
            .replace("(\"b.out\", \"c.a\")", "(\"b.y\", \"c.a\")"),
    )
    .unwrap();
    let mutual = CHAIN
        .replace(
            "(type: \"Clamp\", params: { \"max\": 100.0 })",
            "(type: \"group:other.ron\")",
        )
        .replace(
            "inputs: { \"x\": [\"b.a\"] },",
            "inputs: { \"x\": [\"b.x\"] },",
        )
        .replace("(\"b.out\", \"c.a\")", "(\"b.y\", \"c.a\")");
    let g = setup(dir.path(), OUTER, &mutual);
    let m = messages(&g);
    assert_eq!(m.len(), 1, "{m:?}");
    assert!(m[0].contains("group cycle"), "{m:?}");
    assert!(m[0].contains("other.ron"), "{m:?}");
    // Evaluating it is the same error, never a stack overflow.
    let e = ev(
        &registry(),
        Arc::new(Cache::memory_only()),
        &EventLog::new(),
    );
    assert!(e.evaluate(&g, &[]).is_err());
}

#[test]
fn a_type_mismatch_across_the_boundary_and_errors_inside_are_located() {
    let dir = tempfile::tempdir().unwrap();
    // A Files output wired into the group's Scalar input.
    let outer = OUTER
        .replace(
            "\"e\": (type: \"Const\", params: { \"value\": 7.0 }),",
            "\"e\": (type: \"Const\", params: { \"value\": 7.0 }),\n        \"w\": (type: \"WriteNum\"),",
        )
        .replace("(\"a.out\", \"g.x\")", "(\"a.out\", \"w.a\"), (\"w.files\", \"g.x\")");
    let g = setup(dir.path(), &outer, CHAIN);
    let m = messages(&g);
    assert_eq!(m.len(), 1, "{m:?}");
    let outer_file = dir.path().join("g.ron");
    assert!(
        m[0].starts_with(&format!("{}:", outer_file.display())),
        "{m:?}"
    );
    assert!(
        m[0].contains("type mismatch, w.files carries Files but g.x expects Scalar"),
        "{m:?}"
    );
    let chain = dir.path().join("groups/chain.ron");
    assert!(
        m[0].contains(&format!(
            "the group input `x` feeds b.a in {}:5:",
            chain.display()
        )),
        "{m:?}"
    );
    // Inside: an unknown param of an inner node and an output that names no port, located in the group file.
    let bad = CHAIN
        .replace("\"max\": 100.0", "\"maxx\": 100.0")
        .replace("\"c.out\"", "\"c.outt\"");
    let g = setup(dir.path(), OUTER, &bad);
    let m = messages(&g);
    assert_eq!(m.len(), 2, "{m:?}");
    assert!(
        m[0].starts_with(&format!("{}:6:", chain.display())),
        "{m:?}"
    );
    assert!(m[0].contains("group output `y` ← c.outt"), "{m:?}");
    assert!(
        m[1].starts_with(&format!("{}:9:", chain.display())),
        "{m:?}"
    );
    assert!(m[1].contains("node `g` (group:chain.ron, at "), "{m:?}");
    assert!(
        m[1].contains("unknown param `maxx`, did you mean `max`?"),
        "{m:?}"
    );
    // A group file that is missing.
    let g = setup(dir.path(), &OUTER.replace("chain.ron", "nope.ron"), CHAIN);
    let m = messages(&g);
    assert!(m[0].contains("group file `nope.ron` not found"), "{m:?}");
}

#[test]
fn the_command_line_swaps_a_group_and_sets_inner_params() {
    let dir = tempfile::tempdir().unwrap();
    let reg = registry();
    let mut g = setup(dir.path(), OUTER, CHAIN);
    // A second group with the same ports: y = x + 100.
    std::fs::write(
        dir.path().join("groups/plus.ron"),
        r#"(version: 1, inputs: { "x": ["p.a"] }, outputs: { "y": "p.out" },
            nodes: { "p": (type: "Add", params: { "offset": 100.0 }) })"#,
    )
    .unwrap();
    let cwd = dir.path();
    // An inner param, by `node.param` and by `group/node.param`.
    g.set_param_cli(&reg, "g.b.max=0.25", cwd).unwrap();
    let e = ev(&reg, Arc::new(Cache::memory_only()), &EventLog::new());
    assert_eq!(v(&e.evaluate(&g, &[]).unwrap(), "d"), 0.25 + 3.0 + 10.0);
    g.set_param_cli(&reg, "g/b.max=0.5", cwd).unwrap();
    assert_eq!(v(&e.evaluate(&g, &[]).unwrap(), "d"), 0.5 + 3.0 + 10.0);
    let err = g
        .set_param_cli(&reg, "g.b.maxx=1", cwd)
        .unwrap_err()
        .to_string();
    assert!(err.contains("has no param `b.maxx`"), "{err}");
    // The swap candidates of `g` include the other group; its short name resolves to it.
    assert!(g
        .swap_candidates(&reg, "g")
        .contains(&"group:plus.ron".to_string()));
    assert_eq!(g.resolve_swap(&reg, "g", "plus").unwrap(), "group:plus.ron");
    g.set_param_cli(&reg, "g.type=group:plus.ron", cwd).unwrap();
    // `shift` and `b.max` do not exist on the new group and are dropped.
    assert!(g.nodes["g"].params.is_empty(), "{:?}", g.nodes["g"].params);
    assert_eq!(v(&e.evaluate(&g, &[]).unwrap(), "d"), 1.0 + 100.0 + 10.0);
    let err = g
        .set_param_cli(&reg, "g.type=group:missing.ron", cwd)
        .unwrap_err()
        .to_string();
    assert!(err.contains("not found"), "{err}");
    assert_eq!(g.nodes["g"].type_name, "group:plus.ron");
    // Saving keeps the group node (and the interface of a group file round-trips).
    let text = g.to_ron(&reg);
    assert!(text.contains("group:plus.ron"), "{text}");
    let chain = Graph::load(&dir.path().join("groups/chain.ron")).unwrap();
    let again = Graph::parse(&chain.to_ron(&reg), None, dir.path().join("groups")).unwrap();
    assert_eq!(again.interface, chain.interface);
}

#[test]
fn an_inner_sink_of_a_group_runs_by_default() {
    let dir = tempfile::tempdir().unwrap();
    let reg = registry();
    // The chain also writes b's value to a file: w feeds none of the group's outputs.
    let chain = CHAIN
        .replace(
            "\"c\": (type: \"Add\", params: { \"offset\": 2.0 }),",
            "\"c\": (type: \"Add\", params: { \"offset\": 2.0 }),\n        \"w\": (type: \"WriteNum\", params: { \"path\": \"b.txt\" }),",
        )
        .replace("wires: [(\"b.out\", \"c.a\")]", "wires: [(\"b.out\", \"c.a\"), (\"b.out\", \"w.a\")]");
    let g = setup(dir.path(), OUTER, &chain);
    let log = EventLog::new();
    ev(&reg, Arc::new(Cache::memory_only()), &log)
        .evaluate(&g, &[])
        .unwrap();
    assert_eq!(sorted(log.cooked()), ["a", "d", "e", "g/b", "g/c", "g/w"]);
    // The relative path set in the group file names a file beside the group file.
    let written = std::fs::read_to_string(dir.path().join("groups/b.txt")).unwrap();
    assert_eq!(written.trim(), "1");
}

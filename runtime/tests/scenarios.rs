//! Scenario tests in the style of salsa's: each asserts exactly which nodes re-ran, from the event log.

use std::path::Path;
use std::sync::Arc;

use t4d_runtime::{Cache, CacheLevel, EventLog, Graph, NodeStatus};

mod common;
use common::*;

const DIAMOND: &str = r#"
// a → b → d, a → c → d, e (independent)
(
    version: 1,
    nodes: {
        "a": (type: "Const", params: { "value": 1.0 }),
        "b": (type: "Add", params: { "offset": 1.0 }),
        "c": (type: "Add", params: { "offset": 2.0 }),
        "d": (type: "Add"),
        "e": (type: "Const", params: { "value": 7.0 }),
    },
    wires: [("a.out", "b.a"), ("a.out", "c.a"), ("b.out", "d.a"), ("c.out", "d.b")],
    layout: { "a": (0.0, 0.0) },
)
"#;

#[test]
fn param_change_recomputes_exactly_that_node_and_downstream() {
    let dir = tempfile::tempdir().unwrap();
    let reg = registry();
    let log = EventLog::new();
    let e = ev(&reg, Arc::new(Cache::memory_only()), &log);
    let mut g = parse(DIAMOND, dir.path());
    let r = e.evaluate(&g, &[]).unwrap();
    assert_eq!(v(&r, "d"), 1.0 + 1.0 + 1.0 + 2.0);
    assert_eq!(log.cooked(), ["a", "b", "c", "d", "e"]);

    log.clear();
    let r = e.evaluate(&g, &[]).unwrap();
    assert!(log.cooked().is_empty());
    assert_eq!(log.hits(CacheLevel::Memory), ["a", "b", "c", "d", "e"]);
    assert!(r.ok());

    log.clear();
    g.set_param_cli(&reg, "c.offset=5", dir.path()).unwrap();
    let r = e.evaluate(&g, &[]).unwrap();
    assert_eq!(log.cooked(), ["c", "d"]);
    assert_eq!(log.hits(CacheLevel::Memory), ["a", "b", "e"]);
    assert_eq!(v(&r, "d"), 2.0 + 6.0);

    // Layout never changes a key.
    log.clear();
    g.layout.insert("b".into(), [10.0, 20.0]);
    e.evaluate(&g, &[]).unwrap();
    assert!(log.cooked().is_empty());
}

#[test]
fn targets_pull_only_what_they_need() {
    let dir = tempfile::tempdir().unwrap();
    let reg = registry();
    let log = EventLog::new();
    let e = ev(&reg, Arc::new(Cache::memory_only()), &log);
    let g = parse(DIAMOND, dir.path());
    let r = e.evaluate(&g, &["b".to_string()]).unwrap();
    assert_eq!(log.cooked(), ["a", "b"]);
    assert_eq!(r.nodes.len(), 2);
    assert!(e.evaluate(&g, &["zz".to_string()]).is_err());
}

#[test]
fn early_cutoff_keeps_downstream_cached() {
    let dir = tempfile::tempdir().unwrap();
    let reg = registry();
    let log = EventLog::new();
    let e = ev(&reg, Arc::new(Cache::memory_only()), &log);
    let text = r#"(version: 1, nodes: {
        "a": (type: "Const", params: { "value": 0.5 }),
        "clamp": (type: "Clamp", params: { "max": 5.0 }),
        "down": (type: "Add", params: { "offset": 1.0 }),
        "down2": (type: "Add"),
    }, wires: [("a.out", "clamp.a"), ("clamp.out", "down.a"), ("down.out", "down2.a")])"#;
    let mut g = parse(text, dir.path());
    e.evaluate(&g, &[]).unwrap();
    log.clear();
    g.set_param_cli(&reg, "clamp.max=6", dir.path()).unwrap();
    let r = e.evaluate(&g, &[]).unwrap();
    assert_eq!(
        log.cooked(),
        ["clamp"],
        "clamp recomputes to the same 0.5; downstream stays cached"
    );
    assert_eq!(log.hits(CacheLevel::Memory), ["a", "down", "down2"]);
    assert_eq!(v(&r, "down2"), 1.5);
}

#[test]
fn second_process_finds_everything_on_disk_and_corruption_is_recomputed() {
    let dir = tempfile::tempdir().unwrap();
    let cache_dir = dir.path().join(".t4d-cache");
    let reg = registry();
    let g = parse(DIAMOND, dir.path());
    let log = EventLog::new();
    let r1 = ev(&reg, Arc::new(Cache::with_disk(&cache_dir)), &log)
        .evaluate(&g, &[])
        .unwrap();
    assert_eq!(log.cooked().len(), 5);

    // "Second process": fresh memory, same disk.
    log.clear();
    let r2 = ev(&reg, Arc::new(Cache::with_disk(&cache_dir)), &log)
        .evaluate(&g, &[])
        .unwrap();
    assert!(log.cooked().is_empty());
    assert_eq!(log.hits(CacheLevel::Disk), ["a", "b", "c", "d", "e"]);
    assert_eq!(v(&r2, "d"), v(&r1, "d"));

    // Corrupt c's entry (flip a payload byte) and truncate d's: both recompute, nothing else does.
    let cache = Cache::with_disk(&cache_dir);
    let pc = cache.disk_entry_path(&r1.nodes["c"].key.unwrap()).unwrap();
    let mut b = std::fs::read(&pc).unwrap();
    let n = b.len();
    b[n - 3] ^= 0xff;
    std::fs::write(&pc, &b).unwrap();
    let pd = cache.disk_entry_path(&r1.nodes["d"].key.unwrap()).unwrap();
    let b = std::fs::read(&pd).unwrap();
    std::fs::write(&pd, &b[..b.len() / 2]).unwrap();
    log.clear();
    let cache = Arc::new(cache);
    let r3 = ev(&reg, cache.clone(), &log).evaluate(&g, &[]).unwrap();
    assert_eq!(log.cooked(), ["c", "d"]);
    assert_eq!(cache.corrupt_seen.lock().unwrap().len(), 2);
    assert_eq!(v(&r3, "d"), v(&r1, "d"));
}

#[test]
fn failures_block_downstream_but_not_independent_branches_and_panics_are_caught() {
    let dir = tempfile::tempdir().unwrap();
    let reg = registry();
    let log = EventLog::new();
    let e = ev(&reg, Arc::new(Cache::with_disk(dir.path().join("c"))), &log);
    let text = r#"(version: 1, nodes: {
        "a": (type: "Const"),
        "bad": (type: "Fail"),
        "after": (type: "Add"),
        "boom": (type: "Fail", params: { "panic": true }),
        "ok": (type: "Add"),
    }, wires: [("a.out", "bad.a"), ("bad.out", "after.a"), ("a.out", "boom.a"), ("a.out", "ok.a")])"#;
    let g = parse(text, dir.path());
    let r = e.evaluate(&g, &[]).unwrap();
    assert!(!r.ok());
    assert!(
        matches!(&r.nodes["bad"].status, NodeStatus::Failed { error } if error.contains("on purpose"))
    );
    assert!(
        matches!(&r.nodes["boom"].status, NodeStatus::Failed { error } if error.contains("panicked: boom"))
    );
    assert_eq!(
        r.nodes["after"].status,
        NodeStatus::Blocked { by: "bad".into() }
    );
    assert!(r.nodes["ok"].status.ok());
    // Failures are not cached as successes.
    log.clear();
    e.evaluate(&g, &[]).unwrap();
    let mut cooked_or_failed: Vec<String> = log
        .events()
        .iter()
        .filter_map(|ev| match ev {
            t4d_runtime::Event::Failed { node, .. } => Some(node.clone()),
            _ => None,
        })
        .collect();
    cooked_or_failed.sort();
    assert_eq!(cooked_or_failed, ["bad", "boom"]);
}

#[test]
fn file_inputs_are_keyed_by_content_and_outputs_are_checked() {
    let dir = tempfile::tempdir().unwrap();
    let reg = registry();
    let log = EventLog::new();
    let e = ev(&reg, Arc::new(Cache::memory_only()), &log);
    std::fs::write(dir.path().join("in.txt"), "3").unwrap();
    let text = r#"(version: 1, nodes: {
        "read": (type: "ReadNum", params: { "path": "in.txt" }),
        "write": (type: "WriteNum", params: { "path": "out/o.txt" }),
    }, wires: [("read.out", "write.a")])"#;
    let g = parse(text, dir.path());
    let r = e.evaluate(&g, &[]).unwrap();
    assert!(r.ok(), "{:?}", r.nodes);
    assert_eq!(
        std::fs::read_to_string(dir.path().join("out/o.txt")).unwrap(),
        "3"
    );
    assert!(r.input_files.contains(&dir.path().join("in.txt")));
    // Same content rewritten: still cached.
    std::fs::write(dir.path().join("in.txt"), "3").unwrap();
    log.clear();
    e.evaluate(&g, &[]).unwrap();
    assert!(log.cooked().is_empty());
    // New content: read and write recompute.
    std::thread::sleep(std::time::Duration::from_millis(20));
    std::fs::write(dir.path().join("in.txt"), "4.5").unwrap();
    log.clear();
    e.evaluate(&g, &[]).unwrap();
    assert_eq!(log.cooked(), ["read", "write"]);
    // The written file removed: the sink re-runs even though its key is unchanged.
    std::fs::remove_file(dir.path().join("out/o.txt")).unwrap();
    log.clear();
    e.evaluate(&g, &[]).unwrap();
    assert_eq!(log.cooked(), ["write"]);
    assert_eq!(
        std::fs::read_to_string(dir.path().join("out/o.txt")).unwrap(),
        "4.5"
    );
    // A missing input file is a clear failure naming the file.
    std::fs::remove_file(dir.path().join("in.txt")).unwrap();
    let r = e.evaluate(&g, &[]).unwrap();
    assert!(
        matches!(&r.nodes["read"].status, NodeStatus::Failed { error } if error.contains("in.txt"))
    );
}

#[test]
fn cancellation_stops_evaluation() {
    let dir = tempfile::tempdir().unwrap();
    let reg = registry();
    let log = EventLog::new();
    let e = ev(&reg, Arc::new(Cache::memory_only()), &log);
    e.cancel_token().cancel();
    let r = e.evaluate(&parse(DIAMOND, dir.path()), &[]).unwrap();
    assert!(r.nodes.values().all(|n| n.status == NodeStatus::Cancelled));
    assert!(log.cooked().is_empty());
}

fn errors(text: &str) -> Vec<String> {
    let reg = registry();
    match Graph::parse(text, Some(Path::new("g.ron")), ".".into()) {
        Err(e) => e.0.iter().map(|e| e.to_string()).collect(),
        Ok(g) => match g.validate(&reg) {
            Ok(()) => vec![],
            Err(e) => e.0.iter().map(|e| e.to_string()).collect(),
        },
    }
}

#[test]
fn validation_errors_have_locations() {
    let e = errors("(version: 1, nodes: { \"a\": (type: \"Const\" ");
    assert!(
        e[0].starts_with("g.ron:1:") && e[0].contains("syntax"),
        "{e:?}"
    );

    let e = errors("(version: 1,\n nodes: {\n  \"a\": (type: \"Konst\"),\n })");
    assert_eq!(
        e,
        ["g.ron:3:15: node `a`: unknown node type `Konst`, did you mean `Const`?"]
    );

    let e = errors(
        "(version: 1,\n nodes: {\n  \"a\": (type: \"Const\", params: { \"valu\": 1.0 }),\n })",
    );
    assert_eq!(
        e,
        ["g.ron:3:34: node `a` (Const): unknown param `valu`, did you mean `value`?"]
    );

    let e =
        errors("(version: 1, nodes: { \"a\": (type: \"Const\", params: { \"value\": \"x\" }) })");
    assert!(e[0].contains("param `value`: expected float"), "{e:?}");
    let e =
        errors("(version: 1, nodes: { \"a\": (type: \"Const\", params: { \"value\": 1e12 }) })");
    assert!(e[0].contains("above the maximum"), "{e:?}");

    let e = errors("(version: 1, nodes: { \"a\": (type: \"Const\"), \"b\": (type: \"Add\") },\n wires: [(\"a.outt\", \"b.a\")])");
    assert_eq!(
        e,
        ["g.ron:2:11: wire a.outt → b.a: `a` (Const) has no output `outt`, did you mean `out`?"]
    );

    let e = errors("(version: 1, nodes: { \"w\": (type: \"WriteNum\"), \"a\": (type: \"Const\"), \"t\": (type: \"TakeFiles\"), \"b\": (type: \"Add\") },\n wires: [(\"a.out\", \"w.a\"), (\"w.files\", \"b.a\"), (\"a.out\", \"t.files\")])");
    assert!(
        e.iter()
            .any(|m| m.contains("type mismatch, w.files carries Files but b.a expects Scalar")),
        "{e:?}"
    );
    assert!(
        e.iter()
            .any(|m| m.contains("a.out carries Scalar but t.files expects Files")),
        "{e:?}"
    );

    let e = errors("(version: 1,\n nodes: {\n  \"b\": (type: \"Add\"),\n })");
    assert_eq!(
        e,
        ["g.ron:3:3: node `b` (Add): required input `a` (Scalar) is not connected"]
    );

    let e = errors("(version: 1, nodes: { \"x\": (type: \"Add\"), \"y\": (type: \"Add\") }, wires: [(\"x.out\", \"y.a\"), (\"y.out\", \"x.a\")])");
    assert!(
        e.iter().any(|m| m.contains("cycle through nodes x → y")),
        "{e:?}"
    );

    let e = errors(
        "(version: 1, nodes: { \"a\": (type: \"Const\") }, wires: [(\"a.out\", \"nobody.a\")])",
    );
    assert!(e[0].contains("no node `nobody`"), "{e:?}");

    let e = errors("(version: 2, nodes: {})");
    assert!(e[0].contains("version 2 is not supported"), "{e:?}");

    let e = errors("(version: 1, nodez: {})");
    assert!(e[0].contains("syntax"), "{e:?}");
}

#[test]
fn save_keeps_meaning_and_drops_defaults() {
    let dir = tempfile::tempdir().unwrap();
    let reg = registry();
    let mut g = parse(DIAMOND, dir.path());
    g.nodes
        .get_mut("d")
        .unwrap()
        .params
        .insert("offset".into(), t4d_runtime::ParamValue::Float(0.0));
    let text = g.to_ron(&reg);
    assert!(!text.contains("\"d\": (type: \"Add\", params"), "{text}");
    let g2 = parse(&text, dir.path());
    assert_eq!(g2.wires, g.wires);
    assert_eq!(g2.layout, g.layout);
    assert_eq!(g2.nodes["c"], g.nodes["c"]);
}

/// Issue 14: a disk hit reads only its entry's manifest. A new process with nothing changed loads no value; an
/// edit loads exactly the cached inputs of the nodes that must cook; a caller asking for a value loads it.
#[test]
fn disk_hits_load_only_what_a_cooking_node_or_the_caller_needs() {
    let dir = tempfile::tempdir().unwrap();
    let cache_dir = dir.path().join(".t4d-cache");
    let reg = registry();
    let mut g = parse(DIAMOND, dir.path());
    let process = |load_targets: bool| {
        let log = EventLog::new();
        let e = t4d_runtime::Evaluator::new(reg.clone(), Arc::new(Cache::with_disk(&cache_dir)))
            .with_target_loading(load_targets)
            .with_events(log.sink());
        (e, log)
    };
    let (e1, l1) = process(false);
    assert_eq!(v(&e1.evaluate(&g, &[]).unwrap(), "d"), 5.0);
    assert_eq!(l1.cooked(), ["a", "b", "c", "d", "e"]);
    assert!(l1.loaded().is_empty(), "cooked values are not loaded");

    // Nothing changed, a new process that reports only (the CLI): every node a disk hit, nothing loaded, and
    // what a report shows is known without the data.
    let (e2, l2) = process(false);
    let r = e2.evaluate(&g, &[]).unwrap();
    assert!(r.ok());
    assert!(l2.cooked().is_empty());
    assert_eq!(l2.hits(CacheLevel::Disk), ["a", "b", "c", "d", "e"]);
    assert!(
        l2.loaded().is_empty(),
        "a no-op loads nothing: {:?}",
        l2.loaded()
    );
    assert!(r.output("d", "out").is_none(), "not loaded");
    assert_eq!(&*r.meta("d", "out").unwrap().summary, "5");
    assert_eq!(
        r.meta("d", "out").unwrap().digest,
        e1.evaluate(&g, &[]).unwrap().nodes["d"].meta["out"].digest
    );
    // The caller asks: loaded then, once.
    let d = e2.value(&r, "d", "out").unwrap();
    assert_eq!(d.get::<t4d_runtime::Scalar>().unwrap().0, 5.0);
    e2.value(&r, "d", "out").unwrap();
    assert_eq!(l2.loaded(), ["d.out"]);

    // By default the targets' values are loaded (here the sinks d and e), and nothing else.
    let (e3, l3) = process(true);
    let r = e3.evaluate(&g, &[]).unwrap();
    assert_eq!(v(&r, "d"), 5.0);
    assert_eq!(l3.loaded(), ["d.out", "e.out"]);

    // An edit of c: c and d cook; c needs a, d needs b (both disk hits): those two values are loaded.
    g.set_param_cli(&reg, "c.offset=5", dir.path()).unwrap();
    let (e4, l4) = process(false);
    let r = e4.evaluate(&g, &[]).unwrap();
    assert_eq!(l4.cooked(), ["c", "d"]);
    assert_eq!(l4.hits(CacheLevel::Disk), ["a", "b", "e"]);
    assert_eq!(l4.loaded(), ["a.out", "b.out"], "a is loaded once for c");
    assert_eq!(v(&r, "d"), 2.0 + 6.0);
}

/// A value that a lazy disk hit promised but that cannot be read when a cooking node needs it (its entry's data
/// corrupted after the manifest was written) is recomputed: the evaluation runs again, loading and checking every
/// disk hit, and reports the corrupt entry.
#[test]
fn an_unreadable_promised_value_is_recomputed() {
    let dir = tempfile::tempdir().unwrap();
    let cache_dir = dir.path().join(".t4d-cache");
    let reg = registry();
    let mut g = parse(DIAMOND, dir.path());
    let e1 = t4d_runtime::Evaluator::new(reg.clone(), Arc::new(Cache::with_disk(&cache_dir)));
    let r1 = e1.evaluate(&g, &[]).unwrap();
    let key_a = r1.nodes["a"].key.unwrap();
    let p = Cache::with_disk(&cache_dir)
        .disk_entry_path(&key_a)
        .unwrap();
    let mut b = std::fs::read(&p).unwrap();
    let last = b.len() - 1;
    b[last] ^= 0x40;
    std::fs::write(&p, &b).unwrap();
    // b and c need a's value.
    g.set_param_cli(&reg, "b.offset=3", dir.path()).unwrap();
    g.set_param_cli(&reg, "c.offset=4", dir.path()).unwrap();
    let log = EventLog::new();
    let e2 = t4d_runtime::Evaluator::new(reg, Arc::new(Cache::with_disk(&cache_dir)))
        .with_target_loading(false)
        .with_events(log.sink());
    let r = e2.evaluate(&g, &[]).unwrap();
    assert!(r.ok());
    assert_eq!(
        e2.value(&r, "d", "out")
            .unwrap()
            .get::<t4d_runtime::Scalar>()
            .unwrap()
            .0,
        1.0 + 3.0 + 1.0 + 4.0
    );
    assert!(
        log.cooked().contains(&"a".to_string()),
        "a recomputed: {:?}",
        log.cooked()
    );
    let warnings: Vec<String> = log
        .events()
        .iter()
        .filter_map(|e| match e {
            t4d_runtime::Event::Warning { message, .. } => Some(message.clone()),
            _ => None,
        })
        .collect();
    assert!(
        warnings.iter().any(|m| m.contains("checksum")),
        "{warnings:?}"
    );
}

/// A bypassed node passes its upstream's output through without loading it; a node that cooks on it loads the
/// upstream's value (no warning, no second pass), and a caller asking the bypassed node gets the same value.
#[test]
fn a_bypass_over_a_lazy_disk_hit_loads_from_its_upstream() {
    let dir = tempfile::tempdir().unwrap();
    let cache_dir = dir.path().join(".t4d-cache");
    let reg = registry();
    let mut g = parse(DIAMOND, dir.path());
    let e1 = t4d_runtime::Evaluator::new(reg.clone(), Arc::new(Cache::with_disk(&cache_dir)));
    e1.evaluate(&g, &[]).unwrap();
    g.nodes.get_mut("b").unwrap().bypass = true;
    let log = EventLog::new();
    let e2 = t4d_runtime::Evaluator::new(reg, Arc::new(Cache::with_disk(&cache_dir)))
        .with_target_loading(false)
        .with_events(log.sink());
    let r = e2.evaluate(&g, &[]).unwrap();
    assert!(r.ok());
    assert_eq!(
        log.cooked(),
        ["d"],
        "b passes a through, so d's input changed"
    );
    assert_eq!(log.loaded(), ["a.out", "c.out"]);
    let warned = log
        .events()
        .iter()
        .any(|e| matches!(e, t4d_runtime::Event::Warning { .. }));
    assert!(!warned, "{:?}", log.events());
    let scalar = |n: &str| {
        e2.value(&r, n, "out")
            .unwrap()
            .get::<t4d_runtime::Scalar>()
            .unwrap()
            .0
    };
    assert_eq!(scalar("b"), 1.0);
    assert_eq!(scalar("d"), 1.0 + 1.0 + 2.0);
}

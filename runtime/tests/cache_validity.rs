//! Issue 13: a cache hit is never stale. Scenario tests in the style of `scenarios.rs`: each edits one thing a
//! node depends on and asserts, from the event log, exactly which nodes re-cooked.
// Tests may panic on failure: unwrap/expect in the helpers outside #[test] too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use t4d_runtime::prelude::*;
use t4d_runtime::{params, Cache, CacheLevel, Digest, Evaluator, Event, EventLog, Graph};

params! {
    struct SideP { path: PathBuf = "in.txt".into(), "file to read", input_file(); }
}
/// Reads a number from `path`, plus an optional offset from `offset.txt` in the parent of `path`'s folder (the
/// way DepthLoader finds intrinsics beside a capture), recorded with `CookCtx::read`.
struct ReadWithSidecar;
impl Node for ReadWithSidecar {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "ReadWithSidecar",
            1,
            "Test",
            "number + offset from a sidecar",
        )
        .output("out", PortType::Scalar, "")
        .params::<SideP>()
    }
    fn cook(&self, ctx: &CookCtx, _: &Inputs) -> Result<Outputs, NodeError> {
        let p = ctx.params::<SideP>()?.path;
        let num = |t: &str| t.trim().parse::<f64>().unwrap_or(f64::NAN);
        let v = num(&std::fs::read_to_string(&p).map_err(|e| NodeError::io(&p, e))?);
        let side = p
            .parent()
            .and_then(Path::parent)
            .unwrap_or(Path::new("."))
            .join("offset.txt");
        let off = match ctx.read_file(&side) {
            Ok(b) => num(&String::from_utf8_lossy(&b)),
            Err(_) => 0.0,
        };
        Outputs::new().with("out", Scalar(v + off))
    }
}

params! {
    struct ExtP { path: PathBuf = "in.txt".into(), "file to read", input_file(); }
}
/// Parses by extension: `.num` is a number, anything else fails (like LoadMesh choosing OBJ or OFF).
struct ByExtension;
impl Node for ByExtension {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("ByExtension", 1, "Test", "parser chosen by extension")
            .output("out", PortType::Scalar, "")
            .params::<ExtP>()
    }
    fn cook(&self, ctx: &CookCtx, _: &Inputs) -> Result<Outputs, NodeError> {
        let p = ctx.params::<ExtP>()?.path;
        if p.extension().is_none_or(|e| e != "num") {
            return Err(NodeError::invalid(format!(
                "{}: not a .num file",
                p.display()
            )));
        }
        let t = std::fs::read_to_string(&p).map_err(|e| NodeError::io(&p, e))?;
        Outputs::new().with("out", Scalar(t.trim().parse().unwrap_or(f64::NAN)))
    }
}

params! {
    struct CountP { path: PathBuf = "dir".into(), "folder", input_file(); }
}
/// Counts the entries of a folder (for the symlink-loop test).
struct CountDir;
impl Node for CountDir {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("CountDir", 1, "Test", "entries in a folder")
            .output("out", PortType::Scalar, "")
            .params::<CountP>()
    }
    fn cook(&self, ctx: &CookCtx, _: &Inputs) -> Result<Outputs, NodeError> {
        let p = ctx.params::<CountP>()?.path;
        let n = std::fs::read_dir(&p)
            .map_err(|e| NodeError::io(&p, e))?
            .count();
        Outputs::new().with("out", Scalar(n as f64))
    }
}

params! {
    struct ItemsP { n: u32 = 1, "items", range(0.0, 100.0); }
}
/// Memoises one sub-result per item `0..n` (the way NICP memoises frames, under keys it makes itself) and outputs
/// how many it had to compute.
struct PerItem;
impl Node for PerItem {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("PerItem", 1, "Test", "memoised items")
            .output("out", PortType::Scalar, "")
            .params::<ItemsP>()
    }
    fn cook(&self, ctx: &CookCtx, _: &Inputs) -> Result<Outputs, NodeError> {
        let n = ctx.params::<ItemsP>()?.n;
        let mut computed = 0;
        for i in 0..n {
            let key = Digest::of(format!("item {i}").as_bytes());
            if ctx.sub_get(&key).is_none() {
                computed += 1;
                ctx.sub_put(&key, &[i as u8]);
            }
        }
        Outputs::new().with("out", Scalar(computed as f64))
    }
}

fn registry_with(code: Option<u8>) -> Arc<Registry> {
    let mut r = Registry::new();
    r.register(PerItem);
    r.register(ReadWithSidecar);
    r.register(ByExtension);
    r.register(CountDir);
    if let Some(c) = code {
        r.set_code_fingerprints(|_| Some(Digest([c; 32])));
    }
    Arc::new(r)
}

fn graph(dir: &Path, ty: &str, path: &str) -> Graph {
    let text = format!(
        r#"( version: 1, nodes: {{ "n": (type: "{ty}", params: {{ "path": "{path}" }}) }}, wires: [] )"#
    );
    Graph::parse(&text, Some(&dir.join("g.ron")), dir.to_path_buf()).expect("graph parses")
}

fn out(res: &t4d_runtime::EvalResult) -> f64 {
    res.output("n", "out")
        .and_then(|v| v.get::<Scalar>())
        .map(|s| s.0)
        .unwrap_or(f64::NAN)
}

fn warnings(log: &EventLog) -> Vec<String> {
    log.events()
        .into_iter()
        .filter_map(|e| match e {
            Event::Warning { message, .. } => Some(message),
            _ => None,
        })
        .collect()
}

/// A file found beside the capture (not under the `path` param) is in the key: editing it, creating it or
/// deleting it re-cooks the node, in the same process (memory cache) and in a new one (disk cache).
#[test]
fn a_file_read_outside_the_path_param_invalidates_the_entry() {
    let dir = tempfile::tempdir().unwrap();
    let cap = dir.path().join("capture");
    std::fs::create_dir_all(&cap).unwrap();
    std::fs::write(cap.join("in.txt"), "1").unwrap();
    let cache_dir = dir.path().join(".t4d-cache");
    let reg = registry_with(None);
    let g = graph(dir.path(), "ReadWithSidecar", "capture/in.txt");
    let log = EventLog::new();
    let e =
        Evaluator::new(reg.clone(), Arc::new(Cache::with_disk(&cache_dir))).with_events(log.sink());
    // The sidecar is missing: looked for, recorded as missing.
    assert_eq!(out(&e.evaluate(&g, &[]).unwrap()), 1.0);
    assert_eq!(log.cooked(), ["n"]);
    log.clear();
    assert_eq!(out(&e.evaluate(&g, &[]).unwrap()), 1.0);
    assert!(log.cooked().is_empty(), "unchanged: a hit");
    // Created where the node looked: a miss.
    std::fs::write(dir.path().join("offset.txt"), "10").unwrap();
    log.clear();
    let r = e.evaluate(&g, &[]).unwrap();
    assert_eq!(log.cooked(), ["n"]);
    assert_eq!(out(&r), 11.0);
    assert!(
        r.input_files.contains(&dir.path().join("offset.txt")),
        "watched"
    );
    // Edited (same size, so the memo by mtime and size must not hide it if mtime differs): a miss.
    std::thread::sleep(std::time::Duration::from_millis(20));
    std::fs::write(dir.path().join("offset.txt"), "20").unwrap();
    log.clear();
    assert_eq!(out(&e.evaluate(&g, &[]).unwrap()), 21.0);
    assert_eq!(log.cooked(), ["n"]);
    // A new process with the disk cache: a hit while unchanged, a miss after an edit.
    let log2 = EventLog::new();
    let e2 = Evaluator::new(reg.clone(), Arc::new(Cache::with_disk(&cache_dir)))
        .with_events(log2.sink());
    assert_eq!(out(&e2.evaluate(&g, &[]).unwrap()), 21.0);
    assert_eq!(log2.hits(CacheLevel::Disk), ["n"]);
    std::fs::remove_file(dir.path().join("offset.txt")).unwrap();
    let log3 = EventLog::new();
    let e3 = Evaluator::new(reg, Arc::new(Cache::with_disk(&cache_dir))).with_events(log3.sink());
    assert_eq!(out(&e3.evaluate(&g, &[]).unwrap()), 1.0);
    assert_eq!(log3.cooked(), ["n"]);
}

/// A node's code fingerprint is in its key: the same graph, inputs and cache re-cook after a code change.
#[test]
fn a_code_fingerprint_change_recooks() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("in.txt"), "3").unwrap();
    let cache_dir = dir.path().join(".t4d-cache");
    let g = graph(dir.path(), "ReadWithSidecar", "in.txt");
    let run = |code| {
        let log = EventLog::new();
        let e = Evaluator::new(
            registry_with(Some(code)),
            Arc::new(Cache::with_disk(&cache_dir)),
        )
        .with_events(log.sink());
        e.evaluate(&g, &[]).unwrap();
        log.cooked()
    };
    assert_eq!(run(1), ["n"]);
    assert!(run(1).is_empty(), "same code: a disk hit");
    assert_eq!(run(2), ["n"], "other code: cooked again");
}

/// A node's sub-results (NICP's memoised frames) are namespaced by its code fingerprint: after a code change, not
/// one of them is served, although the node's own keys for them are the same.
#[test]
fn a_code_fingerprint_change_invalidates_sub_results() {
    let dir = tempfile::tempdir().unwrap();
    let cache_dir = dir.path().join(".t4d-cache");
    let run = |code, n| {
        let text = format!(
            r#"( version: 1, nodes: {{ "n": (type: "PerItem", params: {{ "n": {n} }}) }}, wires: [] )"#
        );
        let g = Graph::parse(
            &text,
            Some(&dir.path().join("g.ron")),
            dir.path().to_path_buf(),
        )
        .expect("graph parses");
        let e = Evaluator::new(
            registry_with(Some(code)),
            Arc::new(Cache::with_disk(&cache_dir)),
        );
        out(&e.evaluate(&g, &[]).unwrap())
    };
    assert_eq!(run(1, 2), 2.0);
    assert_eq!(run(1, 3), 1.0, "same code: the first two items are reused");
    assert_eq!(run(2, 4), 4.0, "other code: every item is computed again");
    assert_eq!(run(2, 5), 1.0);
}

/// The extension picks the parser, so it is in the key: a byte-identical copy under another extension does not
/// hit the first file's entry.
#[test]
fn the_extension_is_in_the_key() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("a.num"), "5").unwrap();
    std::fs::write(dir.path().join("a.txt"), "5").unwrap();
    let reg = registry_with(None);
    let e = Evaluator::new(reg, Arc::new(Cache::memory_only()));
    let ok = e
        .evaluate(&graph(dir.path(), "ByExtension", "a.num"), &[])
        .unwrap();
    assert_eq!(out(&ok), 5.0);
    let bad = e
        .evaluate(&graph(dir.path(), "ByExtension", "a.txt"), &[])
        .unwrap();
    assert!(!bad.ok(), "the .txt copy must fail as an uncached run does");
}

/// An entry copied over another key's file is a miss, reported as a warning, and recomputed.
#[test]
fn an_entry_under_another_key_is_a_reported_miss() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("one.num"), "1").unwrap();
    std::fs::write(dir.path().join("two.num"), "2").unwrap();
    let cache_dir = dir.path().join(".t4d-cache");
    let reg = registry_with(None);
    let g1 = graph(dir.path(), "ByExtension", "one.num");
    let g2 = graph(dir.path(), "ByExtension", "two.num");
    let e = Evaluator::new(reg.clone(), Arc::new(Cache::with_disk(&cache_dir)));
    let k1 = e.evaluate(&g1, &[]).unwrap().nodes["n"].key.unwrap();
    let k2 = e.evaluate(&g2, &[]).unwrap().nodes["n"].key.unwrap();
    let c = Cache::with_disk(&cache_dir);
    let (p1, p2) = (
        c.disk_entry_path(&k1).unwrap(),
        c.disk_entry_path(&k2).unwrap(),
    );
    std::fs::copy(&p1, &p2).unwrap();
    let log = EventLog::new();
    let e2 = Evaluator::new(reg, Arc::new(Cache::with_disk(&cache_dir))).with_events(log.sink());
    let r = e2.evaluate(&g2, &[]).unwrap();
    assert_eq!(out(&r), 2.0, "never the copied entry's value");
    assert_eq!(log.cooked(), ["n"]);
    let w = warnings(&log);
    assert!(w.iter().any(|m| m.contains("another key")), "warned: {w:?}");
}

/// A corrupt entry is recomputed and reported.
#[test]
fn a_corrupt_entry_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("one.num"), "1").unwrap();
    let cache_dir = dir.path().join(".t4d-cache");
    let reg = registry_with(None);
    let g = graph(dir.path(), "ByExtension", "one.num");
    let e = Evaluator::new(reg.clone(), Arc::new(Cache::with_disk(&cache_dir)));
    let k = e.evaluate(&g, &[]).unwrap().nodes["n"].key.unwrap();
    let p = Cache::with_disk(&cache_dir).disk_entry_path(&k).unwrap();
    let mut b = std::fs::read(&p).unwrap();
    let last = b.len() - 1;
    b[last] ^= 0x40;
    std::fs::write(&p, &b).unwrap();
    let log = EventLog::new();
    let e2 = Evaluator::new(reg, Arc::new(Cache::with_disk(&cache_dir))).with_events(log.sink());
    assert_eq!(out(&e2.evaluate(&g, &[]).unwrap()), 1.0);
    assert_eq!(log.cooked(), ["n"]);
    assert!(
        warnings(&log).iter().any(|m| m.contains("checksum")),
        "{:?}",
        warnings(&log)
    );
}

/// A folder with symbolic links back to itself is digested in bounded time (each real folder once).
#[cfg(unix)]
#[test]
fn a_symlink_loop_in_a_folder_param_terminates() {
    let dir = tempfile::tempdir().unwrap();
    let cap = dir.path().join("cap");
    std::fs::create_dir_all(cap.join("mask")).unwrap();
    std::fs::create_dir_all(cap.join("depth")).unwrap();
    std::fs::write(cap.join("depth/0.txt"), "x").unwrap();
    std::os::unix::fs::symlink(&cap, cap.join("mask/back")).unwrap();
    std::os::unix::fs::symlink(&cap, cap.join("depth/back")).unwrap();
    let e = Evaluator::new(registry_with(None), Arc::new(Cache::memory_only()));
    let t0 = std::time::Instant::now();
    let r = e
        .evaluate(&graph(dir.path(), "CountDir", "cap"), &[])
        .unwrap();
    assert!(r.ok());
    assert_eq!(out(&r), 2.0);
    assert!(t0.elapsed().as_secs() < 10);
}

/// A disk cache that cannot be written (its folder is a file) is reported once; the evaluation still succeeds.
#[test]
fn an_unusable_cache_folder_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("one.num"), "1").unwrap();
    let not_a_dir = dir.path().join("cache-is-a-file");
    std::fs::write(&not_a_dir, "").unwrap();
    let cache = Cache::with_disk(&not_a_dir);
    assert!(cache.check_disk().is_err());
    let log = EventLog::new();
    let e = Evaluator::new(registry_with(None), Arc::new(cache)).with_events(log.sink());
    let r = e
        .evaluate(&graph(dir.path(), "ByExtension", "one.num"), &[])
        .unwrap();
    assert!(r.ok());
    let w = warnings(&log);
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(w[0].contains("disk cache is unusable"));
}

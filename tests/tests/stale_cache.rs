//! Issue 13 on the real nodes: editing any file a node reads re-cooks it, with a disk cache, in a new process
//! (a new evaluator), exactly as `t4d-graph eval` runs twice. Each test asserts which nodes cooked.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use t4d_runtime::{Cache, CacheLevel, EvalResult, Evaluator, EventLog, Graph};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// One "process": a fresh registry, evaluator and cache object over the same cache folder.
fn run(graph: &str, dir: &Path, cache: &Path) -> (EvalResult, EventLog) {
    let reg = Arc::new(t4d_nodes::registry());
    let g = Graph::parse(graph, Some(&dir.join("g.ron")), dir.to_path_buf())
        .unwrap_or_else(|e| panic!("{e}"));
    let log = EventLog::new();
    let ev = Evaluator::new(reg, Arc::new(Cache::with_disk(cache))).with_events(log.sink());
    let r = ev.evaluate(&g, &[]).unwrap_or_else(|e| panic!("{e}"));
    (r, log)
}

/// A capture whose intrinsics sit in the parent folder (DeepDeform's layout): editing them re-cooks DepthLoader.
#[test]
fn intrinsics_in_the_parent_folder_are_in_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("seq");
    let cap = seq.join("take1");
    // Two frames of the bundled capture, intrinsics one folder up.
    std::fs::create_dir_all(cap.join("depth")).unwrap();
    std::fs::create_dir_all(cap.join("mask")).unwrap();
    let src = repo().join("data/fox_capture");
    for sub in ["depth", "mask"] {
        let mut names: Vec<_> = std::fs::read_dir(src.join(sub))
            .unwrap()
            .flatten()
            .map(|e| e.file_name())
            .collect();
        names.sort();
        for n in names.iter().take(2) {
            std::fs::copy(src.join(sub).join(n), cap.join(sub).join(n)).unwrap();
        }
    }
    let k = std::fs::read_to_string(src.join("intrinsics.txt")).unwrap();
    std::fs::write(seq.join("intrinsics.txt"), &k).unwrap();
    let graph = r#"(version: 1, nodes: { "depth": (type: "DepthLoader", params: { "path": "seq/take1" }) })"#;
    let cache = dir.path().join(".t4d-cache");
    let (r1, l1) = run(graph, dir.path(), &cache);
    assert!(r1.ok(), "{:?}", r1.nodes["depth"].status);
    assert_eq!(l1.cooked(), ["depth"]);
    assert!(
        r1.input_files.contains(&seq.join("intrinsics.txt")),
        "watched: {:?}",
        r1.input_files
    );
    let (_, l2) = run(graph, dir.path(), &cache);
    assert_eq!(
        l2.hits(CacheLevel::Disk),
        ["depth"],
        "unchanged: a disk hit"
    );
    // Edit the focal length in the parent folder's intrinsics.
    let edited = k.replacen(|c: char| c.is_ascii_digit(), "9", 1);
    assert_ne!(edited, k);
    std::fs::write(seq.join("intrinsics.txt"), edited).unwrap();
    let (r3, l3) = run(graph, dir.path(), &cache);
    assert_eq!(
        l3.cooked(),
        ["depth"],
        "the edited intrinsics re-cook the loader"
    );
    // The key is the same (params and the `path` folder are unchanged); the entry's recorded reads made the
    // disk entry a miss, and the new depth video was cooked from the new intrinsics.
    assert_eq!(r1.nodes["depth"].key, r3.nodes["depth"].key);
}

/// A `.gltf` whose buffer is an external `.bin`: editing the `.bin` re-cooks LoadMesh.
#[test]
fn a_gltf_external_buffer_is_in_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let positions: Vec<f32> = vec![0., 0., 0., 1., 0., 0., 0., 1., 0.];
    let write_bin = |scale: f32| {
        let bytes: Vec<u8> = positions
            .iter()
            .flat_map(|x| (x * scale).to_le_bytes())
            .collect();
        std::fs::write(dir.path().join("tri.bin"), bytes).unwrap();
    };
    write_bin(1.0);
    std::fs::write(
        dir.path().join("tri.gltf"),
        r#"{"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[0]}],"nodes":[{"mesh":0}],
"meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}],
"buffers":[{"uri":"tri.bin","byteLength":36}],
"bufferViews":[{"buffer":0,"byteOffset":0,"byteLength":36}],
"accessors":[{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[2,2,0]}]}"#,
    )
    .unwrap();
    let graph =
        r#"(version: 1, nodes: { "mesh": (type: "LoadMesh", params: { "path": "tri.gltf" }) })"#;
    let cache = dir.path().join(".t4d-cache");
    let extent = |r: &EvalResult| {
        r.output("mesh", "mesh")
            .and_then(|v| v.get::<t4d_nodes::types::Mesh>())
            .map(|m| m.positions.iter().map(|p| p.x).fold(0.0, f64::max))
            .unwrap_or(f64::NAN)
    };
    let (r1, l1) = run(graph, dir.path(), &cache);
    assert_eq!(l1.cooked(), ["mesh"]);
    assert_eq!(extent(&r1), 1.0);
    assert!(
        r1.input_files.contains(&dir.path().join("tri.bin")),
        "watched: {:?}",
        r1.input_files
    );
    let (_, l2) = run(graph, dir.path(), &cache);
    assert_eq!(l2.hits(CacheLevel::Disk), ["mesh"]);
    write_bin(2.0);
    let (r3, l3) = run(graph, dir.path(), &cache);
    assert_eq!(l3.cooked(), ["mesh"], "the edited .bin re-cooks LoadMesh");
    assert_eq!(extent(&r3), 2.0, "with the new positions");
}

/// A byte-identical OBJ copied to `.off` is parsed as OFF (and fails), as an uncached run does.
#[test]
fn the_extension_that_picks_the_parser_is_in_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let obj = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
    std::fs::write(dir.path().join("cube.obj"), obj).unwrap();
    std::fs::write(dir.path().join("cube.off"), obj).unwrap();
    let cache = dir.path().join(".t4d-cache");
    let g = |p: &str| {
        format!(
            r#"(version: 1, nodes: {{ "mesh": (type: "LoadMesh", params: {{ "path": "{p}" }}) }})"#
        )
    };
    let (r1, _) = run(&g("cube.obj"), dir.path(), &cache);
    assert!(r1.ok());
    let (r2, _) = run(&g("cube.off"), dir.path(), &cache);
    assert!(!r2.ok(), "the .off copy must fail as an uncached run does");
    let (r3, _) = run(
        &g("cube.off"),
        dir.path(),
        Path::new("/nonexistent-t4d-cache"),
    );
    assert_eq!(r2.ok(), r3.ok());
}

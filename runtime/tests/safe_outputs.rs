//! Issue 13: graphs that would destroy a file, or that say one thing twice, are rejected before anything runs.
// Tests may panic on failure: unwrap/expect in the helpers outside #[test] too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use t4d_runtime::prelude::*;
use t4d_runtime::{params, Graph};

params! {
    struct ReadP { path: PathBuf = PathBuf::new(), "file to read", input_file(); }
}
struct Read;
impl Node for Read {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("Read", 1, "Test", "reads a file")
            .output("out", PortType::Scalar, "")
            .params::<ReadP>()
    }
    fn cook(&self, _: &CookCtx, _: &Inputs) -> Result<Outputs, NodeError> {
        Outputs::new().with("out", Scalar(0.0))
    }
}

params! {
    struct WriteP {
        path: PathBuf = PathBuf::new(), "main output", output_file();
        side_path: PathBuf = PathBuf::new(), "second output", output_file();
        gain: f64 = 1.0, "an unranged float";
    }
}
struct Write;
impl Node for Write {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("Write", 1, "Test", "writes files")
            .input("a", PortType::Scalar, "")
            .output("files", PortType::Files, "")
            .params::<WriteP>()
    }
    fn cook(&self, _: &CookCtx, _: &Inputs) -> Result<Outputs, NodeError> {
        Outputs::new().with("files", Files::default())
    }
}

fn registry() -> Arc<Registry> {
    let mut r = Registry::new();
    r.register(Read);
    r.register(Write);
    Arc::new(r)
}

/// The validation error text of a graph with a reader of `input` and a writer with `write_params`.
fn errors(dir: &Path, input: &str, write_params: &str) -> String {
    let text = format!(
        r#"(
    version: 1,
    nodes: {{
        "src": (type: "Read", params: {{ "path": "{input}" }}),
        "out": (type: "Write", params: {{ {write_params} }}),
    }},
    wires: [("src.out", "out.a")],
)"#
    );
    let g = Graph::parse(&text, Some(&dir.join("g.ron")), dir.to_path_buf()).expect("parses");
    match g.validate(&registry()) {
        Ok(()) => String::new(),
        Err(e) => e.to_string(),
    }
}

fn setup() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("g.ron"), "").unwrap();
    std::fs::write(dir.path().join("mesh.obj"), "v 0 0 0").unwrap();
    std::fs::create_dir_all(dir.path().join("capture")).unwrap();
    dir
}

#[test]
fn an_output_that_is_an_input_is_refused() {
    let d = setup();
    let e = errors(d.path(), "mesh.obj", r#""path": "mesh.obj""#);
    assert!(
        e.contains("node `out`: param `path`") && e.contains("input of node `src`"),
        "{e}"
    );
    // Another spelling of the same file.
    let e = errors(d.path(), "mesh.obj", r#""path": "capture/../mesh.obj""#);
    assert!(e.contains("input of node `src`"), "{e}");
}

#[test]
fn an_output_that_is_the_graph_file_is_refused() {
    let d = setup();
    let e = errors(d.path(), "mesh.obj", r#""path": "g.ron""#);
    assert!(e.contains("the graph file itself"), "{e}");
}

#[test]
fn two_outputs_on_one_path_are_refused() {
    let d = setup();
    let e = errors(
        d.path(),
        "mesh.obj",
        r#""path": "out/a.glb", "side_path": "out/a.glb""#,
    );
    assert!(
        e.contains("also written by node `out` (param `path`)"),
        "{e}"
    );
}

#[test]
fn an_output_inside_an_input_folder_is_refused() {
    let d = setup();
    let e = errors(d.path(), "capture", r#""path": "capture/x.glb""#);
    assert!(e.contains("inside the input folder of node `src`"), "{e}");
}

#[test]
fn distinct_paths_are_fine() {
    let d = setup();
    let e = errors(
        d.path(),
        "mesh.obj",
        r#""path": "out/a.glb", "side_path": "out/a.bvh""#,
    );
    assert_eq!(e, "");
}

#[test]
fn infinite_floats_are_refused() {
    let d = setup();
    for lit in ["1e309", "inf", "-inf"] {
        let e = errors(d.path(), "mesh.obj", &format!(r#""gain": {lit}"#));
        assert!(
            e.contains("param `gain`") && e.contains("not a finite number"),
            "{lit}: {e}"
        );
    }
}

#[test]
fn duplicate_ids_and_params_are_located_errors() {
    let d = setup();
    let dup_node = r#"(
    version: 1,
    nodes: {
        "a": (type: "Read"),
        "a": (type: "Read"),
    },
)"#;
    let e = Graph::parse(
        dup_node,
        Some(&d.path().join("g.ron")),
        d.path().to_path_buf(),
    )
    .err()
    .map(|e| e.to_string())
    .unwrap_or_default();
    assert!(
        e.contains("duplicate key \"a\"") && e.contains("g.ron:5:"),
        "{e}"
    );
    let dup_param = r#"(
    version: 1,
    nodes: {
        "a": (type: "Read", params: { "path": "x", "path": "y" }),
    },
)"#;
    let e = Graph::parse(
        dup_param,
        Some(&d.path().join("g.ron")),
        d.path().to_path_buf(),
    )
    .err()
    .map(|e| e.to_string())
    .unwrap_or_default();
    assert!(e.contains("duplicate key \"path\""), "{e}");
}

#[test]
fn a_param_of_the_wrong_shape_says_so_in_plain_words() {
    let d = setup();
    let text = r#"( version: 1, nodes: { "a": (type: "Read", params: { "path": [1, 2] }) } )"#;
    let e = Graph::parse(text, Some(&d.path().join("g.ron")), d.path().to_path_buf())
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(!e.contains("untagged") && !e.contains("RawParam"), "{e}");
    assert!(e.contains("a param value"), "{e}");
}

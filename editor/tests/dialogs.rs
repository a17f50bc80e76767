//! File dialogs (issue 17): Open… picks a graph, a path param's "…" lists only files with the param's extension
//! and sets the param to the pick, relative to the graph's folder. Driven through the dialog's own widgets.

use std::sync::Arc;

use egui_kittest::kittest::Queryable;
use t4d_editor::model::UpdateMode;
use t4d_editor::{AppOptions, EditorApp};
use t4d_runtime::ParamValue;

mod common;
use common::harness;

/// Let the dialog list its folder (it reads it on a thread) until `name` shows.
fn wait_for(h: &mut egui_kittest::Harness<'static, EditorApp>, name: &str) {
    for _ in 0..100 {
        h.run_steps(1);
        if h.query_by_label_contains(name).is_some() {
            return;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    panic!("the dialog never listed {name}");
}

fn pick(h: &mut egui_kittest::Harness<'static, EditorApp>, name: &str, button: &str) {
    wait_for(h, name);
    // An entry's label is its icon and its name.
    h.get_by_label_contains(name).click();
    h.run_steps(2);
    h.get_by_label(button).click();
    h.run_steps(3);
}

#[test]
fn open_picks_a_graph_and_a_path_param_gets_a_filtered_pick() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("g.ron"),
        r#"(version: 1, nodes: { "m": (type: "LoadMesh", params: { "path": "old.glb" }) })"#,
    )
    .unwrap();
    std::fs::write(dir.path().join("horse.glb"), b"not really a glb").unwrap();
    std::fs::write(dir.path().join("notes.txt"), b"x").unwrap();
    let mut a = EditorApp::new(Arc::new(t4d_nodes::registry()), AppOptions::default());
    a.model.mode = UpdateMode::Manual;
    a.dialog_dir = Some(dir.path().to_path_buf());
    let mut h = harness(a);
    h.run_steps(2);
    // Open… → the dialog lists the graph (and only *.ron files) → pick it.
    h.get_by_label("Open…").click();
    h.run_steps(3);
    assert!(
        h.query_by_label_contains("Open File").is_some(),
        "the dialog is shown"
    );
    wait_for(&mut h, "g.ron");
    assert!(
        h.query_by_label_contains("notes.txt").is_none(),
        "filtered to *.ron"
    );
    pick(&mut h, "g.ron", "🗀  Open");
    assert_eq!(
        h.state().model.path.as_deref(),
        Some(dir.path().join("g.ron").as_path())
    );
    assert!(h.state().model.graph.nodes.contains_key("m"));
    // The path param's "…": *.glb files only; the pick is stored relative to the graph's folder.
    h.state_mut().model.selected = Some("m".into());
    h.run_steps(2);
    h.get_by_label("…").click();
    wait_for(&mut h, "horse.glb");
    assert!(
        h.query_by_label_contains("notes.txt").is_none(),
        "filtered to *.glb"
    );
    pick(&mut h, "horse.glb", "🗀  Open");
    assert_eq!(
        h.state().model.param("m", "path"),
        Some(ParamValue::Str("horse.glb".into()))
    );
}

#[test]
fn recent_files_list_reopens_a_graph() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("g.ron");
    std::fs::write(&g, r#"(version: 1, nodes: { "a": (type: "Constant") })"#).unwrap();
    let list = dir.path().join("cfg/recent.txt");
    let mut a = EditorApp::new(
        Arc::new(t4d_nodes::registry()),
        AppOptions {
            recent_file: Some(list.clone()),
            ..AppOptions::default()
        },
    );
    a.open(&g);
    assert!(std::fs::read_to_string(&list).unwrap().contains("g.ron"));
    // A new editor lists it and reopens it from the Recent menu.
    let b = EditorApp::new(
        Arc::new(t4d_nodes::registry()),
        AppOptions {
            recent_file: Some(list),
            ..AppOptions::default()
        },
    );
    let mut h = harness(b);
    h.run_steps(2);
    assert!(h.state().model.path.is_none());
    h.get_by_label("Recent").click();
    h.run_steps(2);
    h.get_by_label_contains("g.ron").click();
    h.run_steps(3);
    assert_eq!(
        h.state()
            .model
            .path
            .as_deref()
            .map(|p| std::fs::canonicalize(p).unwrap()),
        Some(std::fs::canonicalize(&g).unwrap())
    );
}

//! egui_kittest tests driving the editor's key interactions headless (no GPU, no display): add a node from the
//! palette, connect two pins by dragging, refuse a mismatched wire, open a file holding a bad wire, and change
//! a param and see that only the downstream nodes re-cooked.

use std::sync::Arc;
use std::time::Duration;

use egui::accesskit::{Action, ActionData, ActionRequest};
use egui_kittest::kittest::{NodeT, Queryable};

use t4d_editor::model::{Badge, UpdateMode};
use t4d_editor::{AppOptions, EditorApp};

mod common;
use common::{drag_wire, empty_dir, harness, settle};

fn app() -> EditorApp {
    EditorApp::new(Arc::new(t4d_nodes::registry()), AppOptions::default())
}

#[test]
fn add_node_from_palette() {
    let mut h = harness(app());
    h.run_steps(2);
    h.get_by_label("Constant").click();
    h.run_steps(2);
    let m = &h.state().model;
    assert_eq!(m.graph.nodes.len(), 1);
    assert_eq!(m.graph.nodes["constant"].type_name, "Constant");
    assert_eq!(m.selected.as_deref(), Some("constant"));
    // Search filters the palette.
    h.get_by_label("search").click();
    h.run_steps(1);
    h.get_by_label("search").type_text("nicp");
    h.run_steps(2);
    assert!(h.query_by_label("NICP").is_some());
    assert!(h.query_by_label("Add").is_none());
}

#[test]
fn connect_by_dragging_pins() {
    let mut a = app();
    a.model
        .open_text(
            r#"(version: 1, nodes: { "c": (type: "Constant", params: { "value": 2.0 }), "s": (type: "Add") },
                layout: { "c": (0.0, 0.0), "s": (300.0, 0.0) })"#,
            empty_dir(),
        )
        .unwrap();
    let mut h = harness(a);
    settle(&mut h);
    drag_wire(&mut h, ("c", "out"), ("s", "a"));
    assert_eq!(
        h.state().model.graph.wires.len(),
        1,
        "message: {:?}",
        h.state().model.message
    );
    settle(&mut h);
    let out = h.state().model.outputs["s"]["out"].clone();
    assert_eq!(out.summary(), "2");
    assert!(matches!(
        h.state().model.states["s"].badge,
        Badge::Cooked { .. }
    ));
}

#[test]
fn mismatched_wire_is_refused() {
    let mut a = app();
    a.model
        .open_text(
            r#"(version: 1, nodes: { "m": (type: "LoadMesh"), "s": (type: "Add") },
                layout: { "m": (0.0, 0.0), "s": (320.0, 0.0) })"#,
            empty_dir(),
        )
        .unwrap();
    a.model.mode = UpdateMode::Manual;
    let mut h = harness(a);
    h.run_steps(3);
    drag_wire(&mut h, ("m", "mesh"), ("s", "a"));
    let m = &h.state().model;
    assert!(m.graph.wires.is_empty());
    let (msg, err) = m.message.clone().unwrap_or_default();
    assert!(
        err && msg.contains("refused") && msg.contains("Mesh"),
        "{msg}"
    );
    assert_eq!(h.state().canvas.snarl.wires().count(), 0);
    // The message is on screen.
    assert!(h.query_by_label_contains("refused").is_some());
}

#[test]
fn bad_wire_in_file_opens_and_shows_red() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.ron");
    std::fs::write(
        &path,
        r#"(version: 1, nodes: { "m": (type: "LoadMesh"), "s": (type: "Add") },
            wires: [("m.mesh", "s.a")])"#,
    )
    .unwrap();
    let mut a = app();
    a.model.mode = UpdateMode::Manual;
    a.open(&path);
    let mut h = harness(a);
    h.run_steps(3);
    let st = h.state();
    assert_eq!(st.model.graph.wires.len(), 1);
    assert_eq!(st.canvas.snarl.wires().count(), 1);
    assert!(st
        .model
        .problems
        .iter()
        .any(|p| p.contains("type mismatch")));
    // The bad wire is marked on the canvas and the problem is listed with its file position.
    assert!(h.query_by_label("✖ bad wire").is_some());
    assert!(h.query_by_label_contains("bad.ron:2:").is_some());
}

#[test]
fn param_change_recooks_only_downstream() {
    let mut a = app();
    a.model
        .open_text(
            r#"(version: 1,
                nodes: {
                    "a": (type: "Constant", params: { "value": 1.0 }),
                    "b": (type: "Constant", params: { "value": 2.0 }),
                    "s": (type: "Add"),
                    "t": (type: "Add", params: { "offset": 10.0 }),
                    "u": (type: "Add"),
                },
                wires: [("a.out", "s.a"), ("b.out", "s.b"), ("s.out", "t.a"), ("a.out", "u.a")])"#,
            empty_dir(),
        )
        .unwrap();
    let mut h = harness(a);
    settle(&mut h);
    {
        let st = h.state();
        let mut all = st.cooked_log.clone();
        all.sort();
        assert_eq!(all, ["a", "b", "s", "t", "u"]);
        assert_eq!(st.model.outputs["t"]["out"].summary(), "13");
    }
    h.state_mut().cooked_log.clear();
    h.state_mut().model.selected = Some("b".into());
    h.run_steps(2);
    // Set b.value to 5 through its drag-value widget.
    let (target_node, target_tree) = h.get_by_label("value").accesskit_node().locate();
    h.event(egui::Event::AccessKitActionRequest(ActionRequest {
        target_node,
        target_tree,
        action: Action::SetValue,
        data: Some(ActionData::NumericValue(5.0)),
    }));
    h.run_steps(2);
    assert_eq!(
        h.state().model.param("b", "value"),
        Some(t4d_runtime::ParamValue::Float(5.0))
    );
    settle(&mut h);
    let st = h.state();
    let mut cooked = st.cooked_log.clone();
    cooked.sort();
    assert_eq!(cooked, ["b", "s", "t"]);
    assert_eq!(st.model.last_cooked, ["b", "s", "t"]);
    assert!(matches!(st.model.states["a"].badge, Badge::Cached { .. }));
    assert!(matches!(st.model.states["u"].badge, Badge::Cached { .. }));
    assert_eq!(st.model.outputs["t"]["out"].summary(), "16");
}

#[test]
fn edit_cancels_stale_work_and_bypass_passes_through() {
    let mut a = app();
    a.model
        .open_text(
            r#"(version: 1,
                nodes: { "a": (type: "Constant", params: { "value": 1.0 }), "s": (type: "Add", params: { "offset": 4.0 }) },
                wires: [("a.out", "s.a")])"#,
            empty_dir(),
        )
        .unwrap();
    let mut h = harness(a);
    // Several edits in a row: only the last generation's result counts.
    for v in [2.0, 3.0, 7.0] {
        h.state_mut()
            .model
            .set_param("a", "value", t4d_runtime::ParamValue::Float(v))
            .unwrap();
        h.run_steps(1);
    }
    settle(&mut h);
    assert_eq!(h.state().model.outputs["s"]["out"].summary(), "11");
    // Bypass s: its Scalar input passes through to its Scalar output.
    assert!(h.state().model.can_bypass("s"));
    h.state_mut().model.set_bypass("s", true).unwrap();
    settle(&mut h);
    assert_eq!(h.state().model.outputs["s"]["out"].summary(), "7");
    // A node whose outputs have no input of the same type cannot be bypassed.
    let id = h
        .state_mut()
        .model
        .add_node("LoadMesh", [0.0, 300.0])
        .unwrap();
    assert!(h.state_mut().model.set_bypass(&id, true).is_err());
}

#[test]
fn reloads_when_the_graph_file_changes_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.ron");
    std::fs::write(
        &path,
        r#"(version: 1, nodes: { "a": (type: "Constant", params: { "value": 1.0 }) })"#,
    )
    .unwrap();
    let mut a = EditorApp::new(
        Arc::new(t4d_nodes::registry()),
        AppOptions {
            watch: true,
            ..AppOptions::default()
        },
    );
    a.open(&path);
    assert!(a.wait_idle(Duration::from_secs(10)));
    assert_eq!(a.model.outputs["a"]["out"].summary(), "1");
    // Saving from the editor itself does not reload.
    a.save_as(&path);
    // An outside edit reloads and re-evaluates.
    std::fs::write(
        &path,
        r#"(version: 1, nodes: { "a": (type: "Constant", params: { "value": 4.0 }), "s": (type: "Add") },
            wires: [("a.out", "s.a")])"#,
    )
    .unwrap();
    let end = std::time::Instant::now() + Duration::from_secs(10);
    while !a.model.graph.nodes.contains_key("s") && std::time::Instant::now() < end {
        std::thread::sleep(Duration::from_millis(50));
        a.pump();
    }
    assert!(a.model.graph.nodes.contains_key("s"), "not reloaded");
    assert!(a.wait_idle(Duration::from_secs(10)));
    assert_eq!(a.model.outputs["s"]["out"].summary(), "4");
}

#[test]
fn manual_mode_waits_for_run() {
    let mut a = app();
    a.model.mode = UpdateMode::Manual;
    a.model
        .open_text(
            r#"(version: 1, nodes: { "a": (type: "Constant", params: { "value": 3.0 }) })"#,
            empty_dir(),
        )
        .unwrap();
    let mut h = harness(a);
    h.run_steps(3);
    assert_eq!(h.state().submitted_gen, 0);
    assert!(h.state().model.outputs.is_empty());
    h.get_by_label("Run ●").click();
    settle(&mut h);
    assert_eq!(h.state().submitted_gen, 1);
    assert_eq!(h.state().model.outputs["a"]["out"].summary(), "3");
    // Switching to auto evaluates after each edit.
    h.get_by_label("auto").click();
    h.run_steps(1);
    h.state_mut()
        .model
        .set_param("a", "value", t4d_runtime::ParamValue::Float(8.0))
        .unwrap();
    settle(&mut h);
    assert_eq!(h.state().model.outputs["a"]["out"].summary(), "8");
}

//! Undo/redo (issue 17), driven through the real UI with egui_kittest: every kind of edit undoes and redoes to
//! the exact graph (compared by its saved RON), a drag is one step, undoing a param edit re-cooks nothing, and
//! the unsaved-changes marker follows the history across a save.
// Tests may panic on failure: unwrap/expect in the helpers outside #[test] too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::sync::Arc;

use egui::{Key, Modifiers};
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;
use t4d_editor::model::UpdateMode;
use t4d_editor::{AppOptions, EditorApp};

mod common;
use common::{drag_wire, harness, pointer_drag, set_value_widget, settle};
use t4d_runtime::{ParamValue, PortRef};

fn app(text: &str) -> EditorApp {
    let mut a = EditorApp::new(Arc::new(t4d_nodes::registry()), AppOptions::default());
    a.model.open_text(text, std::env::temp_dir()).unwrap();
    a
}

/// The document as Save would write it.
fn ron(h: &Harness<'static, EditorApp>) -> String {
    let m = &h.state().model;
    m.graph.to_ron(&m.registry)
}

fn ctrl_z(h: &mut Harness<'static, EditorApp>) {
    h.key_press_modifiers(Modifiers::COMMAND, Key::Z);
    h.run_steps(2);
}

fn ctrl_shift_z(h: &mut Harness<'static, EditorApp>) {
    h.key_press_modifiers(Modifiers::COMMAND | Modifiers::SHIFT, Key::Z);
    h.run_steps(2);
}

fn port(s: &str) -> PortRef {
    let (n, p) = s.split_once('.').unwrap();
    PortRef {
        node: n.into(),
        port: p.into(),
    }
}

const TWO: &str = r#"(version: 1,
    nodes: { "a": (type: "Constant", params: { "value": 1.0 }), "s": (type: "Add", params: { "offset": 4.0 }) },
    layout: { "a": (0.0, 0.0), "s": (320.0, 0.0) })"#;

#[test]
fn every_kind_of_edit_undoes_and_redoes_exactly() {
    let mut a = app(TWO);
    a.model.mode = UpdateMode::Manual;
    let mut h = harness(a);
    h.run_steps(3);
    let mut states = vec![ron(&h)];
    // 1. connect, by dragging pins
    drag_wire(&mut h, ("a", "out"), ("s", "a"));
    assert_eq!(h.state().model.graph.wires.len(), 1);
    states.push(ron(&h));
    // 2. a param, through its widget
    h.state_mut().model.selected = Some("a".into());
    h.run_steps(2);
    set_value_widget(&mut h, "value", 6.0);
    assert_eq!(
        h.state().model.param("a", "value"),
        Some(ParamValue::Float(6.0))
    );
    states.push(ron(&h));
    // 3. add a node from the palette
    h.get_by_label("Distortion").click();
    h.run_steps(2);
    assert!(h.state().model.graph.nodes.contains_key("distortion"));
    states.push(ron(&h));
    // 4. move it
    h.state_mut()
        .model
        .set_position("distortion", [40.0, 500.0]);
    h.run_steps(2);
    states.push(ron(&h));
    // 5. bypass
    h.state_mut().model.set_bypass("s", true).unwrap();
    h.run_steps(2);
    states.push(ron(&h));
    // 6. disconnect
    h.state_mut().model.disconnect_input(&port("s.a"));
    h.run_steps(2);
    states.push(ron(&h));
    // 7. remove a node
    h.state_mut().model.remove_node("a");
    h.run_steps(2);
    states.push(ron(&h));
    for w in states.windows(2) {
        assert_ne!(w[0], w[1], "every step changed the document");
    }
    // Undo back to the start, one step at a time (keyboard, then the toolbar button).
    for (k, want) in states.iter().enumerate().rev().skip(1) {
        if k % 2 == 0 {
            ctrl_z(&mut h);
        } else {
            h.get_by_label("Undo").click();
            h.run_steps(2);
        }
        assert_eq!(&ron(&h), want, "undo to state {k}");
    }
    assert!(!h.state().model.can_undo());
    // The canvas follows: the moved node is back where it was, the removed node is back.
    assert_eq!(h.state().canvas.snarl.wires().count(), 0);
    // Redo forward to the end.
    for (k, want) in states.iter().enumerate().skip(1) {
        if k % 2 == 0 {
            ctrl_shift_z(&mut h);
        } else {
            h.get_by_label("Redo").click();
            h.run_steps(2);
        }
        assert_eq!(&ron(&h), want, "redo to state {k}");
    }
    assert!(!h.state().model.can_redo());
    // Redo of a move keeps the node there: the canvas does not push its old position back.
    h.run_steps(3);
    assert_eq!(&ron(&h), states.last().unwrap());
    assert_eq!(h.state().model.graph.layout["distortion"], [40.0, 500.0]);
}

#[test]
fn a_drag_is_one_step() {
    let mut a = app(TWO);
    a.model.mode = UpdateMode::Manual;
    a.model.selected = Some("a".into());
    let mut h = harness(a);
    h.run_steps(3);
    let before = ron(&h);
    // Drag the value widget with the pointer, over several frames.
    let r = h.get_by_label("value").rect();
    let p = r.center();
    pointer_drag(&mut h, p, p + egui::vec2(72.0, 0.0), 6);
    let v = h.state().model.param("a", "value");
    assert_ne!(
        v,
        Some(ParamValue::Float(1.0)),
        "the drag changed the value"
    );
    assert_eq!(
        h.state().model.history.undo.len(),
        1,
        "one step for the drag"
    );
    ctrl_z(&mut h);
    assert_eq!(ron(&h), before);
    // After the release, a new edit of the same param is a new step.
    set_value_widget(&mut h, "value", 3.0);
    set_value_widget(&mut h, "value", 4.0);
    assert_eq!(h.state().model.history.undo.len(), 2);
}

#[test]
fn undoing_a_param_edit_recooks_nothing() {
    let mut a = app(r#"(version: 1,
            nodes: {
                "a": (type: "Constant", params: { "value": 1.0 }),
                "b": (type: "Constant", params: { "value": 2.0 }),
                "s": (type: "Add"),
                "t": (type: "Add", params: { "offset": 10.0 }),
            },
            wires: [("a.out", "s.a"), ("b.out", "s.b"), ("s.out", "t.a")])"#);
    a.model.selected = Some("b".into());
    let mut h = harness(a);
    settle(&mut h);
    assert_eq!(h.state().model.outputs["t"]["out"].summary(), "13");
    set_value_widget(&mut h, "value", 5.0);
    settle(&mut h);
    assert_eq!(h.state().model.outputs["t"]["out"].summary(), "16");
    h.state_mut().cooked_log.clear();
    ctrl_z(&mut h);
    settle(&mut h);
    let st = h.state();
    assert_eq!(st.model.param("b", "value"), Some(ParamValue::Float(2.0)));
    assert_eq!(st.model.outputs["t"]["out"].summary(), "13");
    assert!(
        st.cooked_log.is_empty(),
        "undo re-cooked {:?}: everything should come from the cache",
        st.cooked_log
    );
    assert!(st.model.last_cooked.is_empty());
}

#[test]
fn the_unsaved_marker_follows_the_history_across_a_save() {
    let dir = tempfile::tempdir().unwrap();
    let path: PathBuf = dir.path().join("g.ron");
    let mut a = app(TWO);
    a.model.mode = UpdateMode::Manual;
    let mut h = harness(a);
    h.run_steps(2);
    h.state_mut()
        .model
        .set_param("a", "value", ParamValue::Float(2.0))
        .unwrap();
    h.run_steps(1);
    h.state_mut().save_as(&path);
    h.run_steps(2);
    assert!(!h.state().model.dirty);
    assert!(h.query_by_label("Save").is_some());
    h.state_mut()
        .model
        .set_param("a", "value", ParamValue::Float(3.0))
        .unwrap();
    h.run_steps(2);
    assert!(h.state().model.dirty);
    assert!(h.query_by_label("Save*").is_some());
    // Undo to the saved state: clean again; undo past it: dirty; redo back: clean.
    ctrl_z(&mut h);
    assert!(!h.state().model.dirty);
    ctrl_z(&mut h);
    assert!(h.state().model.dirty);
    ctrl_shift_z(&mut h);
    assert!(!h.state().model.dirty);
    assert_eq!(
        std::fs::read_to_string(&path).unwrap(),
        format!("// Saved by t4d-editor.\n{}\n", ron(&h))
    );
}

#[test]
fn a_slider_drag_is_one_step() {
    // NICP's `iterations` (1–200) is a slider.
    let mut a = app(r#"(version: 1, nodes: { "nicp": (type: "NICP") })"#);
    a.model.mode = UpdateMode::Manual;
    a.model.selected = Some("nicp".into());
    let mut h = harness(a);
    h.run_steps(3);
    let before = ron(&h);
    let slider = h
        .get_all_by_label("iterations")
        .max_by(|x, y| x.rect().width().total_cmp(&y.rect().width()))
        .expect("the iterations slider")
        .rect();
    let p = slider.left_center() + egui::vec2(8.0, 0.0);
    pointer_drag(&mut h, p, p + egui::vec2(60.0, 0.0), 6);
    let v = h.state().model.param("nicp", "iterations");
    assert!(
        matches!(v, Some(ParamValue::Int(i)) if i != 20),
        "the drag moved the slider: {v:?}"
    );
    assert_eq!(
        h.state().model.history.undo.len(),
        1,
        "one step for the drag"
    );
    ctrl_z(&mut h);
    assert_eq!(ron(&h), before);
}

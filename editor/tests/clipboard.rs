//! Copy, paste, duplicate and delete of nodes (issue 17), through the real UI's shortcuts.
// Tests may panic on failure: unwrap/expect in the helpers outside #[test] too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;

use egui::{Key, Modifiers};
use t4d_editor::model::UpdateMode;
use t4d_editor::{AppOptions, EditorApp};

mod common;
use common::harness;

const GRAPH: &str = r#"(version: 1,
    nodes: {
        "c": (type: "Constant", params: { "value": 2.5 }),
        "s": (type: "Add", params: { "offset": 4.0 }),
        "other": (type: "Add"),
    },
    wires: [("c.out", "s.a"), ("s.out", "other.a")],
    layout: { "c": (0.0, 0.0), "s": (300.0, 0.0), "other": (600.0, 0.0) })"#;

fn app() -> EditorApp {
    let mut a = EditorApp::new(Arc::new(t4d_nodes::registry()), AppOptions::default());
    a.model.open_text(GRAPH, std::env::temp_dir()).unwrap();
    a.model.mode = UpdateMode::Manual;
    a
}

#[test]
fn copy_paste_of_two_wired_nodes_makes_two_new_wired_nodes() {
    let mut h = harness(app());
    h.run_steps(3);
    // Select c and s with a Shift+drag box on the canvas background, then Ctrl+C, Ctrl+V.
    let c_out = h.state().canvas.pin_screen_pos("c", true, "out").unwrap();
    let s_in = h.state().canvas.pin_screen_pos("s", false, "a").unwrap();
    let from = egui::pos2(s_in.x + 30.0, s_in.y + 160.0);
    let to = egui::pos2(c_out.x - 20.0, c_out.y - 100.0);
    let shift = Modifiers::SHIFT;
    h.event(egui::Event::ModifiersChanged(shift));
    h.hover_at(from);
    h.run_steps(1);
    h.event(egui::Event::PointerButton {
        pos: from,
        button: egui::PointerButton::Primary,
        pressed: true,
        modifiers: shift,
    });
    h.run_steps(1);
    for k in 1..=5 {
        h.hover_at(from + (to - from) * (k as f32 / 5.0));
        h.run_steps(1);
    }
    h.event(egui::Event::PointerButton {
        pos: to,
        button: egui::PointerButton::Primary,
        pressed: false,
        modifiers: shift,
    });
    h.event(egui::Event::ModifiersChanged(Modifiers::NONE));
    h.run_steps(2);
    let mut sel = h.state().selection();
    sel.sort();
    assert_eq!(sel, ["c", "s"]);
    let layout_before = h.state().model.graph.layout.clone();
    h.key_press_modifiers(Modifiers::COMMAND, Key::C);
    h.run_steps(2);
    h.key_press_modifiers(Modifiers::COMMAND, Key::V);
    h.run_steps(3);
    let g = &h.state().model.graph;
    assert_eq!(g.nodes.len(), 5);
    assert_eq!(g.nodes["c2"].type_name, "Constant");
    assert_eq!(g.nodes["c2"].params, g.nodes["c"].params);
    assert_eq!(g.nodes["s2"].params, g.nodes["s"].params);
    let wires: Vec<String> = g
        .wires
        .iter()
        .map(|w| format!("{}>{}", w.from, w.to))
        .collect();
    assert!(wires.contains(&"c2.out>s2.a".to_string()), "{wires:?}");
    // Only the wire between the copied nodes comes along, not the one out to `other`.
    assert_eq!(wires.len(), 3, "{wires:?}");
    assert_eq!(
        g.layout["c2"],
        [layout_before["c"][0] + 60.0, layout_before["c"][1] + 60.0]
    );
    assert_eq!(
        h.state().canvas.ids.len(),
        5,
        "the canvas shows the pasted nodes"
    );
    // One undo step removes both.
    h.key_press_modifiers(Modifiers::COMMAND, Key::Z);
    h.run_steps(2);
    assert_eq!(h.state().model.graph.nodes.len(), 3);
}

#[test]
fn duplicate_and_delete() {
    let mut h = harness(app());
    h.run_steps(3);
    h.state_mut().model.selected = Some("s".into());
    h.run_steps(1);
    h.key_press_modifiers(Modifiers::COMMAND, Key::D);
    h.run_steps(3);
    let g = &h.state().model.graph;
    assert_eq!(g.nodes["s2"].params, g.nodes["s"].params);
    assert_eq!(h.state().model.selected.as_deref(), Some("s2"));
    // Delete removes the selected node (and only it).
    let before = h.state().model.graph.nodes.len();
    h.key_press(Key::Delete);
    h.run_steps(3);
    assert_eq!(h.state().model.graph.nodes.len(), before - 1);
    assert!(!h.state().model.graph.nodes.contains_key("s2"));
    assert!(h.state().model.graph.nodes.contains_key("s"));
}

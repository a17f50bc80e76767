//! Helpers shared by the editor's kittest suites.
#![allow(dead_code)]

use std::path::PathBuf;
use std::time::Duration;

use egui::accesskit::{Action, ActionData, ActionRequest};
use egui_kittest::kittest::{NodeT, Queryable};
use egui_kittest::Harness;
use t4d_editor::EditorApp;

pub fn harness(app: EditorApp) -> Harness<'static, EditorApp> {
    Harness::builder()
        .with_size(egui::vec2(1400.0, 900.0))
        .build_ui_state(|ui, app: &mut EditorApp| app.ui(ui), app)
}

/// Let the worker finish and the UI catch up.
pub fn settle(h: &mut Harness<'static, EditorApp>) {
    h.run_steps(2);
    assert!(
        h.state_mut().wait_idle(Duration::from_secs(20)),
        "evaluation did not finish"
    );
    h.run_steps(3);
}

/// A folder that holds none of the files the nodes' default paths name, so file-reading nodes fail fast.
pub fn empty_dir() -> PathBuf {
    std::env::temp_dir()
}

/// Drag from one pin to another with the pointer, as a user would.
pub fn drag_wire(h: &mut Harness<'static, EditorApp>, from: (&str, &str), to: (&str, &str)) {
    let a = h
        .state()
        .canvas
        .pin_screen_pos(from.0, true, from.1)
        .unwrap_or_else(|| panic!("no pin {}.{}", from.0, from.1));
    let b = h
        .state()
        .canvas
        .pin_screen_pos(to.0, false, to.1)
        .unwrap_or_else(|| panic!("no pin {}.{}", to.0, to.1));
    pointer_drag(h, a, b, 4);
    h.run_steps(1);
}

/// Press the primary button at `a`, move to `b` over `steps` frames and release, as a user's drag.
pub fn pointer_drag(
    h: &mut Harness<'static, EditorApp>,
    a: egui::Pos2,
    b: egui::Pos2,
    steps: usize,
) {
    h.hover_at(a);
    h.run_steps(1);
    h.drag_at(a);
    h.run_steps(1);
    for k in 1..=steps {
        h.hover_at(a + (b - a) * (k as f32 / steps as f32));
        h.run_steps(1);
    }
    h.drop_at(b);
    h.run_steps(2);
}

/// Set a numeric widget (found by its label) through AccessKit, as a screen reader or a typed value would.
pub fn set_value_widget(h: &mut Harness<'static, EditorApp>, label: &str, v: f64) {
    let (target_node, target_tree) = h.get_by_label(label).accesskit_node().locate();
    h.event(egui::Event::AccessKitActionRequest(ActionRequest {
        target_node,
        target_tree,
        action: Action::SetValue,
        data: Some(ActionData::NumericValue(v)),
    }));
    h.run_steps(2);
}

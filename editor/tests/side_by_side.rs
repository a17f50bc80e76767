//! Side-by-side viewports (issue 17): pin one node's view, select another, and both are shown with one camera
//! and one timeline frame.

use std::sync::Arc;

use egui_kittest::kittest::Queryable;
use t4d_editor::{AppOptions, EditorApp};

mod common;
use common::{harness, pointer_drag, settle};

#[test]
fn a_pinned_view_and_the_selected_view_share_camera_and_frame() {
    let fox = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/fox/Fox.glb");
    let mut a = EditorApp::new(Arc::new(t4d_nodes::registry()), AppOptions::default());
    a.model
        .open_text(
            &format!(
                r#"(version: 1, nodes: {{
                    "walk": (type: "LoadAnimatedMesh", params: {{ "path": "{p}", "clip": "Walk", "frames": 8 }}),
                    "run": (type: "LoadAnimatedMesh", params: {{ "path": "{p}", "clip": "Run", "frames": 8 }}),
                }})"#,
                p = fox.display()
            ),
            std::env::temp_dir(),
        )
        .unwrap();
    a.model.selected = Some("walk".into());
    let mut h = harness(a);
    settle(&mut h);
    h.get_by_label("pin").click();
    h.run_steps(2);
    assert_eq!(
        h.state().pinned.as_ref().map(|p| p.0.as_str()),
        Some("walk")
    );
    h.state_mut().model.selected = Some("run".into());
    h.run_steps(3);
    assert!(h.query_by_label("pinned `walk`").is_some());
    assert!(h.query_by_label("`run`").is_some());
    // Orbit the pinned view with the pointer: the selected view follows, and the reverse.
    let r = h.get_by_label("pinned `walk`").rect();
    let p = egui::pos2(r.center().x, r.bottom() + 160.0);
    pointer_drag(&mut h, p, p + egui::vec2(60.0, 20.0), 4);
    let st = h.state();
    let pv = &st.pinned.as_ref().unwrap().1;
    assert_eq!(pv.orbit, st.viewport.orbit, "one camera");
    assert_ne!(
        pv.orbit.yaw,
        t4d_editor::viewport::Orbit::default().yaw,
        "the drag orbited"
    );
    h.state_mut().viewport.frame = 5;
    h.state_mut().viewport.playing = false;
    h.run_steps(2);
    assert_eq!(
        h.state().pinned.as_ref().unwrap().1.frame,
        5,
        "one timeline"
    );
    // Unpin: one view again.
    h.get_by_label("unpin `walk`").click();
    h.run_steps(2);
    assert!(h.state().pinned.is_none());
    assert!(h.query_by_label("pinned `walk`").is_none());
}

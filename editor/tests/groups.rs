//! Node groups in the editor (issue 18), driven through the real UI with egui_kittest on cheap groups (Add
//! nodes), so each test runs in seconds: a group is one node whose badge follows its members; swapping it from
//! the node's "Swap type" menu cooks exactly the new group's members and what is downstream; double-clicking it
//! shows its inside with the outer evaluation's badges, a save there re-evaluates the graph, and the breadcrumb
//! goes back out; "Group selected" and "Ungroup" are single undo steps that keep the graph's meaning.
// Tests may panic on failure: unwrap/expect in the helpers outside #[test] too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;
use t4d_editor::model::Badge;
use t4d_editor::{AppOptions, EditorApp};
use t4d_runtime::{Graph, ParamValue};

mod common;
use common::{harness, settle};

/// Two groups with one signature (`in` → `out`, Scalar): `slow` is two Adds (+1, +2), `fast` one (+10).
const SLOW: &str = r#"(version: 1,
    doc: "two adds",
    inputs: { "in": ["p.a"] },
    outputs: { "out": "q.out" },
    params: { "last": "q.offset" },
    nodes: { "p": (type: "Add", params: { "offset": 1.0 }), "q": (type: "Add", params: { "offset": 2.0 }) },
    wires: [("p.out", "q.a")],
    layout: { "p": (0.0, 0.0), "q": (240.0, 0.0) },
)"#;
const FAST: &str = r#"(version: 1,
    inputs: { "in": ["r.a"] },
    outputs: { "out": "r.out" },
    nodes: { "r": (type: "Add", params: { "offset": 10.0 }) },
)"#;
/// x → up → g (a group) → down, and up → side (upstream of the group, not downstream).
const GRAPH: &str = r#"(version: 1,
    nodes: {
        "x": (type: "Constant", params: { "value": 1.0 }),
        "up": (type: "Add", params: { "offset": 0.5 }),
        "g": (type: "group:slow.ron"),
        "down": (type: "Add", params: { "offset": 100.0 }),
        "side": (type: "Add"),
    },
    wires: [("x.out", "up.a"), ("up.out", "g.in"), ("g.out", "down.a"), ("up.out", "side.a")],
    layout: { "x": (0.0, 0.0), "up": (240.0, 0.0), "g": (480.0, 0.0), "down": (760.0, 0.0), "side": (480.0, 260.0) },
)"#;

fn setup() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("groups")).unwrap();
    std::fs::write(dir.path().join("groups/slow.ron"), SLOW).unwrap();
    std::fs::write(dir.path().join("groups/fast.ron"), FAST).unwrap();
    let path = dir.path().join("graph.ron");
    std::fs::write(&path, GRAPH).unwrap();
    (dir, path)
}

fn open(path: &Path) -> Harness<'static, EditorApp> {
    let mut a = EditorApp::new(Arc::new(t4d_nodes::registry()), AppOptions::default());
    a.open(path);
    let mut h = harness(a);
    settle(&mut h);
    h
}

/// The nodes that cooked since the log was last cleared, sorted.
fn cooked(h: &Harness<'static, EditorApp>) -> Vec<String> {
    let mut c = h.state().cooked_log.clone();
    c.sort();
    c
}

fn scalar(h: &Harness<'static, EditorApp>, flat_id: &str) -> f64 {
    h.state().model.outputs[flat_id]["out"]
        .get::<t4d_runtime::Scalar>()
        .unwrap()
        .0
}

/// Where a label on the canvas is on screen: AccessKit reports canvas widgets in graph space.
fn canvas_label_pos(h: &Harness<'static, EditorApp>, label: &str) -> egui::Pos2 {
    let r = h.get_by_label(label).rect();
    h.state().canvas.to_global * r.center()
}

fn click_at(
    h: &mut Harness<'static, EditorApp>,
    at: egui::Pos2,
    button: egui::PointerButton,
    n: usize,
) {
    h.hover_at(at);
    h.run_steps(1);
    for _ in 0..n {
        for pressed in [true, false] {
            h.event(egui::Event::PointerButton {
                pos: at,
                button,
                pressed,
                modifiers: egui::Modifiers::NONE,
            });
        }
    }
    // The clicks of a double-click in one frame.
    h.run_steps(2);
}

/// Right-click a node's frame (its header's top-right corner, where no label takes the click: labels are
/// selectable) to open its menu.
fn node_menu(h: &mut Harness<'static, EditorApp>, id: &str) {
    let r = h
        .state()
        .canvas
        .node_screen_rect(id)
        .unwrap_or_else(|| panic!("node {id} not drawn"));
    click_at(
        h,
        egui::pos2(r.right() - 12.0, r.top() + 8.0),
        egui::PointerButton::Secondary,
        1,
    );
}

#[test]
fn a_group_is_one_node_with_its_members_badges_and_outputs() {
    let (_dir, path) = setup();
    let mut h = open(&path);
    // Selected, the viewport shows its outputs (the group's own result entry).
    h.state_mut().model.selected = Some("g".into());
    h.run_steps(2);
    assert!(h.query_by_label_contains("has no output").is_none());
    assert!(h.query_by_label("output").is_some());
    let m = &h.state().model;
    assert!(m.problems.is_empty(), "{:?}", m.problems);
    // Its ports and exposed param come from the group file.
    let info = m.info("g").expect("the group's node type");
    assert_eq!(info.category, "Groups");
    assert_eq!(info.inputs[0].name, "in");
    assert_eq!(info.outputs[0].name, "out");
    assert_eq!(m.param("g", "last"), Some(ParamValue::Float(2.0)));
    // Its badge is its members' (both cooked), its outputs the group's (1 + 0.5 + 1 + 2).
    assert!(
        matches!(m.state("g").unwrap().badge, Badge::Cooked { .. }),
        "{:?}",
        m.state("g").unwrap().badge
    );
    assert!(m.states.contains_key("g/p") && m.states.contains_key("g/q"));
    assert_eq!(scalar(&h, "g"), 4.5);
    assert_eq!(scalar(&h, "down"), 104.5);
    // The canvas shows it as one node with its pins.
    assert!(h.state().canvas.pin_screen_pos("g", false, "in").is_some());
    assert!(h.state().canvas.pin_screen_pos("g", true, "out").is_some());
    // The palette lists both groups.
    let pal = m.palette("");
    assert_eq!(pal["Groups"], ["group:fast.ron", "group:slow.ron"]);
    assert_eq!(m.swap_candidates("g"), ["group:fast.ron"]);
}

#[test]
fn swapping_a_group_from_its_menu_cooks_its_new_members_and_downstream_only() {
    let (_dir, path) = setup();
    let mut h = open(&path);
    h.state_mut().cooked_log.clear();
    node_menu(&mut h, "g");
    h.get_by_label_contains("Swap type").click();
    h.run_steps(2);
    h.get_by_label("swap to group:fast.ron").click();
    settle(&mut h);
    let m = &h.state().model;
    assert_eq!(m.graph.nodes["g"].type_name, "group:fast.ron");
    // Exactly the new group's member and the node downstream of it: nothing upstream (x, up, side).
    assert_eq!(cooked(&h), ["down", "g/r"]);
    assert_eq!(scalar(&h, "g"), 11.5);
    assert_eq!(scalar(&h, "down"), 111.5);
    assert!(matches!(m.state("g").unwrap().badge, Badge::Cooked { .. }));
    assert!(!m.states.contains_key("g/p"), "the old members are gone");
    // One undo step back to the old group, which is still cached: nothing cooks.
    h.state_mut().cooked_log.clear();
    assert!(h.state_mut().model.undo());
    settle(&mut h);
    assert_eq!(h.state().model.graph.nodes["g"].type_name, "group:slow.ron");
    assert!(!h.state().model.can_undo());
    assert_eq!(cooked(&h), Vec::<String>::new());
    assert_eq!(scalar(&h, "down"), 104.5);
    assert!(matches!(
        h.state().model.state("g").unwrap().badge,
        Badge::Cached { .. }
    ));
}

#[test]
fn an_inner_failure_is_the_groups_error_naming_the_member() {
    let (dir, path) = setup();
    // A member whose required input is fed by a group input that is not wired: the group is incomplete; a
    // member that fails at cook time: a path that does not exist.
    std::fs::write(
        dir.path().join("groups/bad.ron"),
        r#"(version: 1, inputs: { "in": ["p.a"] }, outputs: { "out": "p.out" },
            nodes: { "p": (type: "Add"), "m": (type: "LoadMesh", params: { "path": "nope.obj" }) })"#,
    )
    .unwrap();
    let mut h = open(&path);
    h.state_mut().model.refresh_available_groups();
    h.state_mut().model.swap_type("g", "group:bad.ron").unwrap();
    settle(&mut h);
    let b = h.state().model.state("g").unwrap().badge.clone();
    match b {
        Badge::Error(e) => assert!(e.contains("`g/m` failed"), "{e}"),
        b => panic!("{b:?}"),
    }
}

#[test]
fn double_click_opens_the_inside_and_the_breadcrumb_goes_back() {
    let (dir, path) = setup();
    let mut h = open(&path);
    let before = Graph::load(&dir.path().join("groups/slow.ron")).unwrap();
    // Double-click the group's name on the canvas. The harness splits a click over frames of 0.25 s each, so
    // its two clicks are 0.5 s apart: allow that as a double-click.
    h.ctx
        .options_mut(|o| o.input_options.max_double_click_delay = 1.0);
    let at = canvas_label_pos(&h, "g");
    click_at(&mut h, at, egui::PointerButton::Primary, 2);
    h.run_steps(1);
    {
        let m = &h.state().model;
        assert_eq!(
            m.outer.len(),
            1,
            "inside the group: {:?} {:?}",
            m.message,
            m.selected
        );
        assert_eq!(
            m.graph.nodes.keys().collect::<Vec<_>>(),
            ["p", "q"],
            "the group file's graph"
        );
        assert_eq!(m.breadcrumb(), ["graph.ron", "g (slow.ron)"]);
        // Badges are the outer evaluation's, by flat id; inner inputs fed by the group's input are no problem.
        assert!(matches!(m.state("p").unwrap().badge, Badge::Cooked { .. }));
        assert_eq!(m.outputs_of("q").unwrap().len(), 1);
        assert!(m.problems.is_empty(), "{:?}", m.problems);
    }
    assert!(h.state().canvas.pin_screen_pos("q", true, "out").is_some());
    h.get_by_label("g (slow.ron)");
    // Edit a param inside and save: the group file is written, the graph re-evaluates that member and downstream.
    h.state_mut()
        .model
        .set_param("q", "offset", ParamValue::Float(5.0))
        .unwrap();
    h.run_steps(2);
    h.state_mut().cooked_log.clear();
    h.get_by_label("Save*").click();
    settle(&mut h);
    assert!(!h.state().model.dirty);
    assert_eq!(cooked(&h), ["down", "g/q"]);
    assert_eq!(scalar(&h, "g"), 7.5);
    let after = Graph::load(&dir.path().join("groups/slow.ron")).unwrap();
    assert_eq!(
        after.interface, before.interface,
        "the interface survives a save"
    );
    assert_eq!(after.nodes["q"].params["offset"], ParamValue::Float(5.0));
    assert_eq!(after.nodes["p"], before.nodes["p"]);
    assert_eq!(after.layout, before.layout);
    // Unsaved edits keep us inside until saved or discarded.
    h.state_mut()
        .model
        .set_param("p", "offset", ParamValue::Float(9.0))
        .unwrap();
    h.run_steps(2);
    h.get_by_label("graph.ron").click();
    h.run_steps(2);
    assert_eq!(h.state().model.outer.len(), 1, "refused with unsaved edits");
    h.get_by_label("Discard and go back").click();
    h.run_steps(2);
    let m = &h.state().model;
    assert!(m.outer.is_empty(), "back out");
    assert!(m.graph.nodes.contains_key("g") && m.graph.nodes.contains_key("down"));
    assert_eq!(m.selected.as_deref(), Some("g"));
    assert_eq!(m.path.as_deref(), Some(path.as_path()));
    let on_disk = Graph::load(&dir.path().join("groups/slow.ron")).unwrap();
    assert_eq!(on_disk.nodes["p"], before.nodes["p"], "discarded");
    // In again through the inspector's button, and out through the breadcrumb.
    h.run_steps(2);
    h.get_by_label("open").click();
    h.run_steps(2);
    assert_eq!(h.state().model.outer.len(), 1);
    h.get_by_label("graph.ron").click();
    h.run_steps(2);
    assert!(h.state().model.outer.is_empty());
    assert_eq!(h.state().canvas.ids.len(), 5);
}

#[test]
fn group_selected_and_ungroup_are_single_steps_that_keep_the_result() {
    let (dir, path) = setup();
    let mut h = open(&path);
    let original = h.state().model.graph.clone();
    // Group `up` and `side` (a boundary with one input and two outputs).
    let id = h
        .state_mut()
        .model
        .group_selected(&["up".to_string(), "side".to_string()])
        .unwrap();
    assert_eq!(id, "up");
    assert!(dir.path().join("groups/up.ron").is_file());
    h.state_mut().cooked_log.clear();
    settle(&mut h);
    let m = &h.state().model;
    assert!(m.problems.is_empty(), "{:?}", m.problems);
    assert_eq!(m.graph.nodes["up"].type_name, "group:up.ron");
    assert_eq!(scalar(&h, "down"), 104.5);
    // Members are keyed as if written by hand: the moved nodes are still cached, nothing cooks.
    assert_eq!(cooked(&h), Vec::<String>::new());
    // Undo: the graph as it was.
    assert!(h.state_mut().model.undo());
    assert_eq!(h.state().model.graph, original);
    assert!(h.state_mut().model.redo());
    // Ungroup: the inner nodes back as up_up and up_side, wired as before.
    let ids = h.state_mut().model.ungroup("up").unwrap();
    assert_eq!(ids, ["up_side", "up_up"]);
    settle(&mut h);
    let m = &h.state().model;
    assert!(m.problems.is_empty(), "{:?}", m.problems);
    assert_eq!(scalar(&h, "down"), 104.5);
    let mut wires: Vec<String> = m
        .graph
        .wires
        .iter()
        .map(|w| format!("{} > {}", w.from, w.to))
        .collect();
    wires.sort();
    assert_eq!(
        wires,
        [
            "g.out > down.a",
            "up_up.out > g.in",
            "up_up.out > up_side.a",
            "x.out > up_up.a"
        ]
    );
    assert!(h.state_mut().model.undo());
    assert_eq!(h.state().model.graph.nodes["up"].type_name, "group:up.ron");
    // A second group of the same first id gets a fresh file.
    h.state_mut().model.undo();
    let id2 = h
        .state_mut()
        .model
        .group_selected(&["up".to_string()])
        .unwrap();
    assert_eq!(id2, "up");
    assert_eq!(h.state().model.graph.nodes["up"].type_name, "group:up2.ron");
}

#[test]
fn group_selected_from_the_canvas_menu_nests_a_group() {
    let (dir, path) = setup();
    let mut h = open(&path);
    node_menu(&mut h, "g");
    h.get_by_label("Group selected").click();
    settle(&mut h);
    let m = &h.state().model;
    assert!(m.problems.is_empty(), "{:?}", m.problems);
    assert_eq!(m.graph.nodes["g"].type_name, "group:g.ron");
    let inner = Graph::load(&dir.path().join("groups/g.ron")).unwrap();
    assert_eq!(inner.nodes["g"].type_name, "group:slow.ron");
    assert_eq!(scalar(&h, "g"), 4.5);
    assert_eq!(scalar(&h, "down"), 104.5);
    assert!(m.states.contains_key("g/g/p"), "nested members by flat id");
    assert!(matches!(m.state("g").unwrap().badge, Badge::Cached { .. }));
}

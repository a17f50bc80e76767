//! The profiler panel (issue 17), through the real UI: its rows match the evaluator's events, it sorts, and a
//! click on a row selects the node.

use std::sync::Arc;

use egui_kittest::kittest::Queryable;
use t4d_editor::profiler::{CacheState, Column};
use t4d_editor::{AppOptions, EditorApp};
use t4d_runtime::{CacheLevel, Event};

mod common;
use common::{harness, set_value_widget, settle};

fn count(events: &[Event], node: &str, f: impl Fn(&Event) -> bool) -> u32 {
    events.iter().filter(|e| e.node() == node && f(e)).count() as u32
}

#[test]
fn rows_match_the_events_and_sort_and_select() {
    let mut a = EditorApp::new(Arc::new(t4d_nodes::registry()), AppOptions::default());
    a.model
        .open_text(
            r#"(version: 1,
                nodes: {
                    "a": (type: "Constant", params: { "value": 1.0 }),
                    "b": (type: "Constant", params: { "value": 2.0 }),
                    "s": (type: "Add"),
                    "t": (type: "Add", params: { "offset": 10.0 }),
                },
                wires: [("a.out", "s.a"), ("b.out", "s.b"), ("s.out", "t.a")])"#,
            std::env::temp_dir(),
        )
        .unwrap();
    a.model.selected = Some("b".into());
    let mut h = harness(a);
    settle(&mut h);
    h.get_by_label("Profiler").click();
    h.run_steps(2);
    // A second evaluation after an edit of b: b, s, t cook again, a comes from memory.
    set_value_widget(&mut h, "value", 5.0);
    settle(&mut h);
    let st = h.state();
    let rows = st.profiler.sorted_rows(&st.model);
    assert_eq!(rows.len(), 4);
    for r in &rows {
        let cooks = count(&st.event_log, &r.id, |e| matches!(e, Event::Cooked { .. }));
        let hits = count(&st.event_log, &r.id, |e| {
            matches!(e, Event::CacheHit { .. })
        });
        assert_eq!((r.cooks, r.hits), (cooks, hits), "row {}", r.id);
        let last = st
            .event_log
            .iter()
            .rev()
            .find(|e| e.node() == r.id)
            .expect("an event per node");
        let want = match last {
            Event::Cooked { .. } => CacheState::Cooked,
            Event::CacheHit {
                level: CacheLevel::Memory,
                ..
            } => CacheState::Memory,
            Event::CacheHit {
                level: CacheLevel::Disk,
                ..
            } => CacheState::Disk,
            other => panic!("unexpected last event {other:?}"),
        };
        assert_eq!(r.cache, want, "row {}", r.id);
        assert!(r.output_bytes > 0, "row {}", r.id);
    }
    let by_id = |id: &str| rows.iter().find(|r| r.id == id).unwrap().clone();
    assert_eq!(
        (by_id("a").cooks, by_id("a").cache),
        (1, CacheState::Memory)
    );
    assert_eq!(
        (by_id("t").cooks, by_id("t").cache),
        (2, CacheState::Cooked)
    );
    // Sorted by total cook time, largest first (the default).
    assert!(rows.windows(2).all(|w| w[0].total_ms >= w[1].total_ms));
    // The rows are on screen; clicking a header sorts by it, clicking a row selects the node.
    h.get_by_label("cooks").click();
    h.run_steps(2);
    assert_eq!(h.state().profiler.sort_by, Column::Cooks);
    let rows = h.state().profiler.sorted_rows(&h.state().model);
    assert!(rows.windows(2).all(|w| w[0].cooks >= w[1].cooks));
    h.state_mut().model.selected = Some("t".into());
    h.run_steps(2);
    // (the window is drawn last: its row is the last widget labelled `a`)
    h.get_all_by_label("a")
        .last()
        .expect("a row for node a")
        .click();
    h.run_steps(2);
    assert_eq!(h.state().model.selected.as_deref(), Some("a"));
}

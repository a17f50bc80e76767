//! Undo/redo of model edits: snapshots of the graph document (nodes, params, wires, layout) and the selection.
//!
//! Every edit of [`crate::model::EditorModel`] records the state before it, unless it continues the step that
//! is still open: the same kind of edit on the same thing (a param, a node's position) while a pointer button
//! is held, so that a slider drag or a node drag is one step, not one per frame. A saved state is remembered
//! by its id, so the unsaved-changes marker follows undo and redo across a save.

use t4d_runtime::Graph;

/// Most steps kept; older ones are dropped.
pub const MAX_STEPS: usize = 500;

/// One undoable state.
#[derive(Clone, Debug)]
pub struct Snapshot {
    pub graph: Graph,
    pub selected: Option<String>,
    /// Id of this state (see [`History::current`]).
    pub state: u64,
}

/// The undo and redo stacks.
#[derive(Clone, Debug, Default)]
pub struct History {
    pub undo: Vec<Snapshot>,
    pub redo: Vec<Snapshot>,
    /// Id of the current state; every recorded edit makes a new one.
    pub current: u64,
    /// Id of the state last saved or opened.
    pub saved: u64,
    /// The step still open for coalescing (its edit key), while `gesture` holds.
    open: Option<String>,
    /// A pointer button is held (set by the UI every frame).
    pub gesture: bool,
    next: u64,
}

impl History {
    /// Before an edit keyed `key` (e.g. `param:nicp.iterations`, `move:nicp`): push the state `graph` /
    /// `selected` unless the edit continues the open step. Returns whether a step was recorded.
    pub fn record(&mut self, key: &str, graph: &Graph, selected: &Option<String>) -> bool {
        if self.gesture && self.open.as_deref() == Some(key) {
            return false;
        }
        self.undo.push(Snapshot {
            graph: graph.clone(),
            selected: selected.clone(),
            state: self.current,
        });
        if self.undo.len() > MAX_STEPS {
            self.undo.remove(0);
        }
        self.redo.clear();
        self.next += 1;
        self.current = self.next;
        self.open = Some(key.to_string());
        true
    }

    /// Close the open step: the next edit starts a new one.
    pub fn close(&mut self) {
        self.open = None;
    }

    /// Set whether a pointer button is held; releasing it closes the open step.
    pub fn set_gesture(&mut self, held: bool) {
        if !held {
            self.open = None;
        }
        self.gesture = held;
    }

    /// Step back: the snapshot to restore, given the current state (which goes on the redo stack).
    pub fn undo(&mut self, graph: Graph, selected: Option<String>) -> Option<Snapshot> {
        let (from, to) = (&mut self.undo, &mut self.redo);
        Self::step(from, to, &mut self.current, &mut self.open, graph, selected)
    }

    /// Step forward again.
    pub fn redo(&mut self, graph: Graph, selected: Option<String>) -> Option<Snapshot> {
        let (from, to) = (&mut self.redo, &mut self.undo);
        Self::step(from, to, &mut self.current, &mut self.open, graph, selected)
    }

    /// Pop a snapshot off `from`, pushing the current state onto `to`.
    fn step(
        from: &mut Vec<Snapshot>,
        to: &mut Vec<Snapshot>,
        current: &mut u64,
        open: &mut Option<String>,
        graph: Graph,
        selected: Option<String>,
    ) -> Option<Snapshot> {
        let s = from.pop()?;
        to.push(Snapshot {
            graph,
            selected,
            state: *current,
        });
        *current = s.state;
        *open = None;
        Some(s)
    }

    /// The current state is what is on disk.
    pub fn mark_saved(&mut self) {
        self.saved = self.current;
        self.open = None;
    }

    pub fn is_saved(&self) -> bool {
        self.saved == self.current
    }

    /// Forget everything (a new document).
    pub fn reset(&mut self) {
        let gesture = self.gesture;
        *self = History::default();
        self.gesture = gesture;
    }

    /// Every stored snapshot's graph (to rebase paths when the document moves).
    pub fn graphs_mut(&mut self) -> impl Iterator<Item = &mut Graph> {
        self.undo
            .iter_mut()
            .chain(self.redo.iter_mut())
            .map(|s| &mut s.graph)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn g(n: usize) -> Graph {
        let mut g = Graph::new(".");
        for i in 0..n {
            g.layout.insert(format!("n{i}"), [i as f32, 0.0]);
        }
        g
    }

    #[test]
    fn steps_undo_redo_and_the_saved_marker() {
        let mut h = History::default();
        assert!(h.is_saved());
        assert!(h.record("a", &g(0), &None));
        assert!(!h.is_saved());
        h.mark_saved();
        assert!(h.record("b", &g(1), &None));
        let s = h.undo(g(2), None).unwrap();
        assert_eq!(s.graph, g(1));
        assert!(h.is_saved(), "back at the saved state");
        let s = h.undo(g(1), None).unwrap();
        assert_eq!(s.graph, g(0));
        assert!(!h.is_saved());
        assert!(h.undo(g(0), None).is_none());
        let s = h.redo(g(0), None).unwrap();
        assert_eq!(s.graph, g(1));
        assert!(h.is_saved());
        // A new edit drops the redo stack.
        h.record("c", &g(1), &None);
        assert!(h.redo(g(3), None).is_none());
    }

    #[test]
    fn a_held_gesture_on_one_key_is_one_step() {
        let mut h = History::default();
        h.set_gesture(true);
        assert!(h.record("param:x", &g(0), &None));
        assert!(!h.record("param:x", &g(1), &None));
        assert!(
            h.record("param:y", &g(2), &None),
            "another key is another step"
        );
        h.set_gesture(false);
        assert!(h.record("param:y", &g(3), &None), "released: a new step");
        assert_eq!(h.undo.len(), 3);
        // Without a gesture every edit is a step.
        assert!(h.record("param:y", &g(4), &None));
    }
}

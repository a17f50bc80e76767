//! The editor's plain-Rust model: the graph document, its problems, the selection and the per-node status of
//! the latest evaluation. Everything the UI does goes through these methods, so the logic is testable without
//! a window.

use crate::history::{History, Snapshot};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use t4d_runtime::{
    EvalResult, Event, Graph, NodeDecl, NodeStatus, ParamKind, ParamValue, PortRef, PortType,
    Registry, Value, Wire,
};

/// What a node shows as its badge.
#[derive(Clone, Debug, PartialEq)]
pub enum Badge {
    /// Not evaluated yet (or waiting for the worker).
    Pending,
    /// Cannot be evaluated: an unconnected required input, a bad wire, a bad param or an unknown type.
    Incomplete(String),
    /// Cooking now, with the latest progress report.
    Cooking {
        fraction: f64,
        message: String,
    },
    /// Cooked in this evaluation, in `ms`.
    Cooked {
        ms: f64,
    },
    /// Served from the cache.
    Cached {
        disk: bool,
    },
    Error(String),
    Blocked {
        by: String,
    },
    Cancelled,
}

impl Badge {
    pub fn label(&self) -> String {
        match self {
            Badge::Pending => "pending".into(),
            Badge::Incomplete(_) => "incomplete".into(),
            Badge::Cooking { fraction, .. } => format!("cooking {:.0}%", fraction * 100.0),
            Badge::Cooked { ms } => format!("cooked {}", fmt_ms(*ms)),
            Badge::Cached { disk: false } => "cached".into(),
            Badge::Cached { disk: true } => "cached (disk)".into(),
            Badge::Error(_) => "error".into(),
            Badge::Blocked { .. } => "blocked".into(),
            Badge::Cancelled => "cancelled".into(),
        }
    }
    /// Longer text for a hover tooltip.
    pub fn detail(&self) -> Option<String> {
        match self {
            Badge::Incomplete(m) | Badge::Error(m) => Some(m.clone()),
            Badge::Blocked { by } => Some(format!("blocked by `{by}`")),
            Badge::Cooking { message, .. } if !message.is_empty() => Some(message.clone()),
            _ => None,
        }
    }
    pub fn color(&self) -> [u8; 3] {
        match self {
            Badge::Pending | Badge::Cancelled => [150, 150, 150],
            Badge::Incomplete(_) => [200, 160, 60],
            Badge::Cooking { .. } => [90, 160, 255],
            Badge::Cooked { .. } => [90, 210, 110],
            Badge::Cached { .. } => [60, 170, 150],
            Badge::Error(_) => [240, 70, 70],
            Badge::Blocked { .. } => [220, 130, 60],
        }
    }
}

/// `12 ms`, `3.4 s`.
pub fn fmt_ms(ms: f64) -> String {
    if ms < 1000.0 {
        format!("{ms:.0} ms")
    } else {
        format!("{:.1} s", ms / 1000.0)
    }
}

/// When the graph is evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpdateMode {
    /// After every edit.
    Auto,
    /// Only when asked.
    Manual,
}

/// The status of one node.
#[derive(Clone, Debug)]
pub struct NodeState {
    pub badge: Badge,
    /// Time of the latest real cook of this node (kept across cache hits).
    pub last_cook_ms: Option<f64>,
    /// Whether the badge belongs to an evaluation older than the current graph.
    pub stale: bool,
    /// Warnings of the latest evaluation (an unusable cache, a recomputed corrupt entry, …).
    pub warnings: Vec<String>,
    /// Real cooks since the document was opened, and their total time.
    pub cooks: u32,
    pub total_cook_ms: f64,
    /// Cache hits since the document was opened.
    pub hits: u32,
}

impl Default for NodeState {
    fn default() -> Self {
        NodeState {
            badge: Badge::Pending,
            last_cook_ms: None,
            stale: false,
            warnings: Vec::new(),
            cooks: 0,
            total_cook_ms: 0.0,
            hits: 0,
        }
    }
}

/// The editor model.
pub struct EditorModel {
    pub registry: Arc<Registry>,
    pub graph: Graph,
    /// The file the graph came from / is saved to.
    pub path: Option<PathBuf>,
    /// Unsaved changes.
    pub dirty: bool,
    /// Problems that stopped the file from loading at all (syntax), shown in the problems panel.
    pub load_errors: Vec<String>,
    /// Validation problems of the current graph (`file:line:col: message` where known).
    pub problems: Vec<String>,
    /// The last user-facing message (e.g. a refused wire) and whether it is an error.
    pub message: Option<(String, bool)>,
    pub selected: Option<String>,
    pub states: BTreeMap<String, NodeState>,
    /// Output values of the latest finished evaluation, per node.
    pub outputs: BTreeMap<String, BTreeMap<String, Value>>,
    /// Bumped when anything that evaluation depends on changes.
    pub eval_rev: u64,
    /// Bumped when nodes or wires are added or removed (the canvas re-syncs).
    pub structure_rev: u64,
    /// Nodes that cooked (not cache hits) in the latest finished evaluation, sorted.
    pub last_cooked: Vec<String>,
    /// Generation of the latest finished evaluation.
    pub finished_gen: u64,
    pub mode: UpdateMode,
    /// Undo/redo of every edit of the document.
    pub history: History,
}

impl EditorModel {
    pub fn new(registry: Arc<Registry>) -> Self {
        EditorModel {
            registry,
            graph: Graph::new("."),
            path: None,
            dirty: false,
            load_errors: Vec::new(),
            problems: Vec::new(),
            message: None,
            selected: None,
            states: BTreeMap::new(),
            outputs: BTreeMap::new(),
            eval_rev: 1,
            structure_rev: 1,
            last_cooked: Vec::new(),
            finished_gen: 0,
            mode: UpdateMode::Auto,
            history: History::default(),
        }
    }

    /// Open a graph file. A file that does not parse opens as an empty graph with its errors listed; a file
    /// that parses but does not validate (bad wires, unknown types) opens as it is, with its problems shown.
    pub fn open(&mut self, path: &Path) {
        self.load_errors.clear();
        match Graph::load(path) {
            Ok(g) => self.graph = g,
            Err(e) => {
                self.load_errors = e.0.iter().map(ToString::to_string).collect();
                let base = path
                    .parent()
                    .filter(|p| !p.as_os_str().is_empty())
                    .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
                let mut g = Graph::new(base);
                g.file = Some(path.to_path_buf());
                self.graph = g;
            }
        }
        self.path = Some(path.to_path_buf());
        self.dirty = false;
        self.history.reset();
        self.selected = None;
        self.states.clear();
        self.outputs.clear();
        self.auto_layout();
        self.changed(true);
        self.message = Some((format!("opened {}", path.display()), false));
    }

    /// Parse graph text (for tests and new documents).
    pub fn open_text(&mut self, text: &str, base_dir: PathBuf) -> Result<(), String> {
        let g = Graph::parse(text, None, base_dir).map_err(|e| e.to_string())?;
        self.graph = g;
        self.history.reset();
        self.dirty = false;
        self.load_errors.clear();
        self.states.clear();
        self.outputs.clear();
        self.selected = None;
        self.auto_layout();
        self.changed(true);
        Ok(())
    }

    /// Save to `path` (RON; params equal to their defaults dropped; positions only in `layout`).
    pub fn save_as(&mut self, path: &Path) -> Result<(), String> {
        let new_base = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        let mut graph = self.graph.clone();
        let moved = absolute(&new_base) != absolute(&graph.base_dir);
        if moved {
            rebase_paths(&mut graph, &self.registry, &new_base);
        }
        let text = graph.to_ron(&self.registry);
        let text = format!("// Saved by t4d-editor.\n{text}\n");
        t4d_runtime::write_atomic(path, text.as_bytes())
            .map_err(|e| format!("saving {}: {e}", path.display()))?;
        if self.path.as_deref() != Some(path) {
            // Relative paths now resolve against the new file's folder (and were rebased to keep their targets).
            graph.base_dir = new_base.clone();
            graph.file = Some(path.to_path_buf());
            self.graph = graph;
            // The history follows the document: its graphs' relative paths resolve against the new folder too.
            for g in self.history.graphs_mut() {
                if moved {
                    rebase_paths(g, &self.registry, &new_base);
                }
                g.base_dir = new_base.clone();
                g.file = Some(path.to_path_buf());
            }
            self.path = Some(path.to_path_buf());
            self.changed(false);
        }
        self.history.mark_saved();
        self.dirty = false;
        self.message = Some((format!("saved {}", path.display()), false));
        Ok(())
    }

    /// Give every node without a position one (a simple layered layout by topological depth).
    fn auto_layout(&mut self) {
        let mut depth: BTreeMap<String, usize> = BTreeMap::new();
        let order = self
            .graph
            .topological_order()
            .unwrap_or_else(|_| self.graph.nodes.keys().cloned().collect());
        for id in &order {
            let d = self
                .graph
                .wires
                .iter()
                .filter(|w| &w.to.node == id)
                .filter_map(|w| depth.get(&w.from.node))
                .map(|d| d + 1)
                .max()
                .unwrap_or(0);
            depth.insert(id.clone(), d);
        }
        let mut per_col: BTreeMap<usize, usize> = BTreeMap::new();
        for id in order {
            if self.graph.layout.contains_key(&id) {
                continue;
            }
            let d = depth.get(&id).copied().unwrap_or(0);
            let row = per_col.entry(d).or_default();
            self.graph
                .layout
                .insert(id, [d as f32 * 240.0, *row as f32 * 160.0]);
            *row += 1;
        }
    }

    /// Re-validate and bump revisions after an edit.
    fn changed(&mut self, structure: bool) {
        self.eval_rev += 1;
        if structure {
            self.structure_rev += 1;
        }
        self.problems = match self.graph.validate(&self.registry) {
            Ok(()) => Vec::new(),
            Err(e) => e.0.iter().map(ToString::to_string).collect(),
        };
        for s in self.states.values_mut() {
            s.stale = true;
        }
        self.states
            .retain(|id, _| self.graph.nodes.contains_key(id.as_str()));
        self.outputs
            .retain(|id, _| self.graph.nodes.contains_key(id.as_str()));
    }

    fn edited(&mut self, structure: bool) {
        self.dirty = !self.history.is_saved();
        self.changed(structure);
    }

    /// Record the state before an edit keyed `key` (see [`History::record`]).
    fn record(&mut self, key: &str) {
        self.history.record(key, &self.graph, &self.selected);
    }

    pub fn can_undo(&self) -> bool {
        !self.history.undo.is_empty()
    }

    pub fn can_redo(&self) -> bool {
        !self.history.redo.is_empty()
    }

    /// Undo the last edit; returns whether there was one. Evaluation catches up incrementally (what was
    /// computed before the edit is still cached).
    pub fn undo(&mut self) -> bool {
        self.step(false)
    }

    /// Redo the last undone edit; returns whether there was one.
    pub fn redo(&mut self) -> bool {
        self.step(true)
    }

    fn step(&mut self, redo: bool) -> bool {
        if !(if redo {
            self.can_redo()
        } else {
            self.can_undo()
        }) {
            return false;
        }
        let (g, sel) = (std::mem::take(&mut self.graph), self.selected.take());
        let s = if redo {
            self.history.redo(g, sel)
        } else {
            self.history.undo(g, sel)
        };
        let Some(s) = s else {
            return false;
        };
        self.restore(s);
        let what = if redo { "redone" } else { "undone" };
        self.message = Some((what.into(), false));
        true
    }

    fn restore(&mut self, s: Snapshot) {
        self.graph = s.graph;
        self.selected = s
            .selected
            .filter(|id| self.graph.nodes.contains_key(id.as_str()));
        self.dirty = !self.history.is_saved();
        self.changed(true);
    }

    /// Node types by palette category, filtered by a case-insensitive search of name, category and doc.
    pub fn palette(&self, search: &str) -> BTreeMap<&'static str, Vec<&'static str>> {
        let q = search.trim().to_lowercase();
        let mut out: BTreeMap<&'static str, Vec<&'static str>> = BTreeMap::new();
        for info in self.registry.infos() {
            let hay = format!("{} {} {}", info.type_name, info.category, info.doc).to_lowercase();
            if q.is_empty() || hay.contains(&q) {
                out.entry(info.category).or_default().push(info.type_name);
            }
        }
        out
    }

    /// Add a node of `type_name` at `pos`; returns its new id.
    pub fn add_node(&mut self, type_name: &str, pos: [f32; 2]) -> Result<String, String> {
        if self.registry.info(type_name).is_none() {
            return Err(format!("unknown node type `{type_name}`"));
        }
        let stem = type_name.to_lowercase();
        let id = (1..)
            .map(|i| {
                if i == 1 {
                    stem.clone()
                } else {
                    format!("{stem}{i}")
                }
            })
            .find(|id| !self.graph.nodes.contains_key(id))
            .unwrap_or(stem);
        self.record(&format!("add:{id}"));
        self.graph.nodes.insert(
            id.clone(),
            NodeDecl {
                type_name: type_name.to_string(),
                params: BTreeMap::new(),
                bypass: false,
            },
        );
        self.graph.layout.insert(id.clone(), pos);
        self.selected = Some(id.clone());
        self.edited(true);
        self.message = Some((format!("added `{id}` ({type_name})"), false));
        Ok(id)
    }

    pub fn remove_node(&mut self, id: &str) {
        if !self.graph.nodes.contains_key(id) {
            return;
        }
        self.record(&format!("remove:{id}"));
        self.graph.nodes.remove(id);
        self.graph
            .wires
            .retain(|w| w.from.node != id && w.to.node != id);
        self.graph.layout.remove(id);
        if self.selected.as_deref() == Some(id) {
            self.selected = None;
        }
        self.edited(true);
    }

    /// Remove several nodes (and their wires) as one undoable step.
    pub fn remove_nodes(&mut self, ids: &[String]) {
        let ids: Vec<&String> = ids
            .iter()
            .filter(|id| self.graph.nodes.contains_key(id.as_str()))
            .collect();
        if ids.is_empty() {
            return;
        }
        self.record(&format!("remove:{}", ids.len()));
        for id in ids {
            self.graph.nodes.remove(id.as_str());
            self.graph
                .wires
                .retain(|w| &w.from.node != id && &w.to.node != id);
            self.graph.layout.remove(id.as_str());
            if self.selected.as_ref() == Some(id) {
                self.selected = None;
            }
        }
        self.edited(true);
    }

    /// The nodes `ids` with their params, the wires between them and their positions, as graph RON (what Copy
    /// puts on the clipboard). `None` when none of them exists.
    pub fn copy_nodes(&self, ids: &[String]) -> Option<String> {
        let mut g = Graph::new(self.graph.base_dir.clone());
        for id in ids {
            if let Some(n) = self.graph.nodes.get(id) {
                g.nodes.insert(id.clone(), n.clone());
                if let Some(p) = self.graph.layout.get(id) {
                    g.layout.insert(id.clone(), *p);
                }
            }
        }
        if g.nodes.is_empty() {
            return None;
        }
        g.wires = self
            .graph
            .wires
            .iter()
            .filter(|w| g.nodes.contains_key(&w.from.node) && g.nodes.contains_key(&w.to.node))
            .cloned()
            .collect();
        Some(g.to_ron(&self.registry))
    }

    /// Paste graph RON (from [`Self::copy_nodes`]) as new nodes, moved by `offset`: fresh ids, the same params,
    /// the wires between the pasted nodes. One undoable step; the pasted nodes' new ids are returned and the last
    /// one is selected.
    pub fn paste_nodes(&mut self, text: &str, offset: [f32; 2]) -> Result<Vec<String>, String> {
        let g = Graph::parse(text, None, self.graph.base_dir.clone())
            .map_err(|e| format!("paste: not a graph: {e}"))?;
        if g.nodes.is_empty() {
            return Err("paste: no nodes".into());
        }
        if let Some((id, n)) = g
            .nodes
            .iter()
            .find(|(_, n)| self.registry.info(&n.type_name).is_none())
        {
            return Err(format!(
                "paste: `{id}` has an unknown type `{}`",
                n.type_name
            ));
        }
        self.record("paste");
        let mut new_id: BTreeMap<String, String> = BTreeMap::new();
        for (id, n) in &g.nodes {
            let stem = id.trim_end_matches(|c: char| c.is_ascii_digit());
            let stem = if stem.is_empty() { id.as_str() } else { stem };
            let fresh = (2..)
                .map(|i| format!("{stem}{i}"))
                .find(|c| !self.graph.nodes.contains_key(c) && !new_id.values().any(|v| v == c))
                .unwrap_or_else(|| format!("{stem}_copy"));
            self.graph.nodes.insert(fresh.clone(), n.clone());
            let p = g.layout.get(id).copied().unwrap_or([0.0, 0.0]);
            self.graph
                .layout
                .insert(fresh.clone(), [p[0] + offset[0], p[1] + offset[1]]);
            new_id.insert(id.clone(), fresh);
        }
        for w in &g.wires {
            if let (Some(f), Some(t)) = (new_id.get(&w.from.node), new_id.get(&w.to.node)) {
                self.graph.wires.push(Wire {
                    from: PortRef {
                        node: f.clone(),
                        port: w.from.port.clone(),
                    },
                    to: PortRef {
                        node: t.clone(),
                        port: w.to.port.clone(),
                    },
                });
            }
        }
        let ids: Vec<String> = new_id.into_values().collect();
        self.selected = ids.last().cloned();
        self.edited(true);
        self.message = Some((format!("pasted {} node(s)", ids.len()), false));
        Ok(ids)
    }

    /// Copy and paste in one step (Ctrl+D).
    pub fn duplicate_nodes(&mut self, ids: &[String]) -> Result<Vec<String>, String> {
        let text = self
            .copy_nodes(ids)
            .ok_or_else(|| "duplicate: nothing selected".to_string())?;
        self.paste_nodes(&text, [40.0, 40.0])
    }

    /// Port type of `node.port` as an output (`output = true`) or input.
    pub fn port_type(&self, port: &PortRef, output: bool) -> Option<PortType> {
        let info = self
            .registry
            .info(&self.graph.nodes.get(&port.node)?.type_name)?;
        let spec = if output {
            info.output_spec(&port.port)
        } else {
            info.input_spec(&port.port)
        }?;
        Some(spec.ty)
    }

    /// Why a wire is bad (unknown node or port, type mismatch), if it is.
    pub fn wire_problem(&self, w: &Wire) -> Option<String> {
        let Some(from) = self.port_type(&w.from, true) else {
            return Some(format!("{}: no such output", w.from));
        };
        let Some(to) = self.port_type(&w.to, false) else {
            return Some(format!("{}: no such input", w.to));
        };
        (from != to).then(|| {
            format!(
                "type mismatch: {} carries {from} but {} expects {to}",
                w.from, w.to
            )
        })
    }

    /// Would a wire from `from` to `to` close a cycle?
    fn reaches(&self, from: &str, to: &str) -> bool {
        let mut stack = vec![from.to_string()];
        let mut seen = BTreeSet::new();
        while let Some(n) = stack.pop() {
            if n == to {
                return true;
            }
            if seen.insert(n.clone()) {
                for w in &self.graph.wires {
                    if w.from.node == n {
                        stack.push(w.to.node.clone());
                    }
                }
            }
        }
        false
    }

    /// Connect an output to an input, replacing any wire into that input. A wire between different port types
    /// (or one that would close a cycle) is refused with a message.
    pub fn connect(&mut self, from: PortRef, to: PortRef) -> Result<(), String> {
        let res = self.try_connect(from, to);
        match &res {
            Ok(()) => {}
            Err(e) => self.message = Some((e.clone(), true)),
        }
        res
    }

    fn try_connect(&mut self, from: PortRef, to: PortRef) -> Result<(), String> {
        let ft = self
            .port_type(&from, true)
            .ok_or_else(|| format!("{from} is not an output"))?;
        let tt = self
            .port_type(&to, false)
            .ok_or_else(|| format!("{to} is not an input"))?;
        if ft != tt {
            return Err(format!(
                "refused: {from} carries {ft} but {to} expects {tt}"
            ));
        }
        if from.node == to.node || self.reaches(&to.node, &from.node) {
            return Err(format!("refused: {from} → {to} would make a cycle"));
        }
        let w = Wire { from, to };
        if self.graph.wires.contains(&w) {
            return Ok(());
        }
        self.record(&format!("connect:{}", w.to));
        self.graph.wires.retain(|x| x.to != w.to);
        self.message = Some((format!("connected {} → {}", w.from, w.to), false));
        self.graph.wires.push(w);
        self.edited(true);
        Ok(())
    }

    /// Remove every wire into `to`.
    pub fn disconnect_input(&mut self, to: &PortRef) {
        if !self.graph.wires.iter().any(|w| &w.to == to) {
            return;
        }
        self.record(&format!("disconnect:{to}"));
        let n = self.graph.wires.len();
        self.graph.wires.retain(|w| &w.to != to);
        if self.graph.wires.len() != n {
            self.edited(true);
        }
    }

    /// Remove every wire out of `from`.
    pub fn disconnect_output(&mut self, from: &PortRef) {
        if !self.graph.wires.iter().any(|w| &w.from == from) {
            return;
        }
        self.record(&format!("disconnect:{from}"));
        let n = self.graph.wires.len();
        self.graph.wires.retain(|w| &w.from != from);
        if self.graph.wires.len() != n {
            self.edited(true);
        }
    }

    pub fn disconnect(&mut self, from: &PortRef, to: &PortRef) {
        if !self
            .graph
            .wires
            .iter()
            .any(|w| &w.from == from && &w.to == to)
        {
            return;
        }
        self.record(&format!("disconnect:{from}>{to}"));
        let n = self.graph.wires.len();
        self.graph
            .wires
            .retain(|w| !(&w.from == from && &w.to == to));
        if self.graph.wires.len() != n {
            self.edited(true);
        }
    }

    /// The current value of a param (its override or its default).
    pub fn param(&self, id: &str, name: &str) -> Option<ParamValue> {
        let n = self.graph.nodes.get(id)?;
        if let Some(v) = n.params.get(name) {
            return Some(v.clone());
        }
        let info = self.registry.info(&n.type_name)?;
        Some(info.param_spec(name)?.default.clone())
    }

    /// Set a param (checked against its range/choices; a value equal to the default removes the override).
    pub fn set_param(&mut self, id: &str, name: &str, value: ParamValue) -> Result<(), String> {
        let Some(n) = self.graph.nodes.get(id) else {
            return Err(format!("no node `{id}`"));
        };
        let info = self
            .registry
            .info(&n.type_name)
            .ok_or_else(|| format!("unknown node type `{}`", n.type_name))?;
        let spec = info
            .param_spec(name)
            .ok_or_else(|| format!("`{id}` has no param `{name}`"))?;
        let v = spec
            .check(value)
            .map_err(|e| format!("`{id}`.{name}: {e}"))?;
        let default = spec.default.clone();
        let old = n
            .params
            .get(name)
            .cloned()
            .unwrap_or_else(|| default.clone());
        if old == v {
            return Ok(());
        }
        self.record(&format!("param:{id}.{name}"));
        let Some(n) = self.graph.nodes.get_mut(id) else {
            return Err(format!("no node `{id}`"));
        };
        if v == default {
            n.params.remove(name);
        } else {
            n.params.insert(name.to_string(), v);
        }
        self.edited(false);
        Ok(())
    }

    /// Whether the node can be bypassed: every output has an input of the same type to pass through.
    pub fn can_bypass(&self, id: &str) -> bool {
        let Some(info) = self
            .graph
            .nodes
            .get(id)
            .and_then(|n| self.registry.info(&n.type_name))
        else {
            return false;
        };
        !info.outputs.is_empty()
            && info
                .outputs
                .iter()
                .all(|o| info.inputs.iter().any(|i| i.ty == o.ty))
    }

    pub fn set_bypass(&mut self, id: &str, on: bool) -> Result<(), String> {
        if on && !self.can_bypass(id) {
            return Err(format!(
                "`{id}` cannot be bypassed: its outputs have no input of the same type"
            ));
        }
        match self.graph.nodes.get(id) {
            None => return Err(format!("no node `{id}`")),
            Some(n) if n.bypass == on => return Ok(()),
            Some(_) => {}
        }
        self.record(&format!("bypass:{id}"));
        if let Some(n) = self.graph.nodes.get_mut(id) {
            n.bypass = on;
        }
        self.edited(false);
        Ok(())
    }

    /// Move a node (layout only: no re-evaluation).
    pub fn set_position(&mut self, id: &str, pos: [f32; 2]) {
        let moved = match self.graph.layout.get(id) {
            Some(p) => (p[0] - pos[0]).abs() > 0.01 || (p[1] - pos[1]).abs() > 0.01,
            None => self.graph.nodes.contains_key(id),
        };
        if moved {
            self.record(&format!("move:{id}"));
            self.graph.layout.insert(id.to_string(), pos);
            self.dirty = !self.history.is_saved();
        }
    }

    /// The part of the graph that can be evaluated now, and why each other node cannot.
    ///
    /// A node is evaluable when its type is known, its params are valid, every required input has a good wire
    /// and every wired input comes from an evaluable node. Wires with a problem are left out.
    pub fn evaluable(&self) -> (Graph, BTreeMap<String, String>) {
        let good: Vec<&Wire> = {
            let mut seen = BTreeSet::new();
            let mut dup = BTreeSet::new();
            for w in &self.graph.wires {
                if !seen.insert(&w.to) {
                    dup.insert(&w.to);
                }
            }
            self.graph
                .wires
                .iter()
                .filter(|w| self.wire_problem(w).is_none() && !dup.contains(&w.to))
                .collect()
        };
        let mut why: BTreeMap<String, String> = BTreeMap::new();
        let mut ok: BTreeSet<String> = BTreeSet::new();
        for (id, n) in &self.graph.nodes {
            let Some(info) = self.registry.info(&n.type_name) else {
                why.insert(id.clone(), format!("unknown node type `{}`", n.type_name));
                continue;
            };
            for (k, v) in &n.params {
                match info.param_spec(k) {
                    None => {
                        why.insert(id.clone(), format!("unknown param `{k}`"));
                    }
                    Some(s) => {
                        if let Err(e) = s.check(v.clone()) {
                            why.insert(id.clone(), format!("param `{k}`: {e}"));
                        }
                    }
                }
            }
            for p in &info.inputs {
                let wired = good.iter().any(|w| &w.to.node == id && w.to.port == p.name);
                if !p.optional && !wired && !why.contains_key(id) {
                    let bad = self
                        .graph
                        .wires
                        .iter()
                        .find(|w| &w.to.node == id && w.to.port == p.name)
                        .and_then(|w| self.wire_problem(w));
                    why.insert(
                        id.clone(),
                        bad.unwrap_or_else(|| {
                            format!("input `{}` ({}) is not connected", p.name, p.ty)
                        }),
                    );
                }
            }
        }
        loop {
            let mut grew = false;
            for id in self.graph.nodes.keys() {
                if ok.contains(id) || why.contains_key(id) {
                    continue;
                }
                let ready = good
                    .iter()
                    .filter(|w| &w.to.node == id)
                    .all(|w| ok.contains(&w.from.node));
                if ready {
                    ok.insert(id.clone());
                    grew = true;
                }
            }
            if !grew {
                break;
            }
        }
        for id in self.graph.nodes.keys() {
            if !ok.contains(id) && !why.contains_key(id) {
                let up = good
                    .iter()
                    .find(|w| &w.to.node == id && !ok.contains(&w.from.node))
                    .map(|w| w.from.node.clone());
                why.insert(
                    id.clone(),
                    match up {
                        Some(u) => format!("waiting for `{u}`, which cannot be evaluated"),
                        None => "on a cycle".into(),
                    },
                );
            }
        }
        let mut g = Graph::new(self.graph.base_dir.clone());
        g.file = self.graph.file.clone();
        g.nodes = self
            .graph
            .nodes
            .iter()
            .filter(|(k, _)| ok.contains(*k))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        g.wires = good
            .into_iter()
            .filter(|w| ok.contains(&w.from.node) && ok.contains(&w.to.node))
            .cloned()
            .collect();
        (g, why)
    }

    /// Mark the start of an evaluation: incomplete nodes get their reason, the rest go pending unless cached.
    pub fn begin_evaluation(&mut self, incomplete: &BTreeMap<String, String>) {
        for id in self.graph.nodes.keys() {
            let s = self.states.entry(id.clone()).or_default();
            s.warnings.clear();
            if let Some(why) = incomplete.get(id) {
                s.badge = Badge::Incomplete(why.clone());
                s.stale = false;
            }
        }
        self.outputs.retain(|id, _| !incomplete.contains_key(id));
    }

    /// Apply a live event of the evaluation in progress.
    pub fn apply_event(&mut self, e: &Event) {
        let s = self.states.entry(e.node().to_string()).or_default();
        if let Event::Warning { message, .. } = e {
            s.warnings.push(message.clone());
            return;
        }
        s.stale = false;
        match e {
            Event::WillCook { .. } => {
                s.badge = Badge::Cooking {
                    fraction: 0.0,
                    message: String::new(),
                }
            }
            Event::Progress {
                fraction, message, ..
            } => {
                s.badge = Badge::Cooking {
                    fraction: *fraction,
                    message: message.clone(),
                }
            }
            Event::Cooked { ms, .. } => {
                s.badge = Badge::Cooked { ms: *ms };
                s.last_cook_ms = Some(*ms);
                s.cooks += 1;
                s.total_cook_ms += *ms;
            }
            Event::CacheHit { level, .. } => {
                s.hits += 1;
                s.badge = Badge::Cached {
                    disk: matches!(level, t4d_runtime::CacheLevel::Disk),
                }
            }
            Event::Failed { error, .. } => s.badge = Badge::Error(error.clone()),
            Event::Blocked { by, .. } => s.badge = Badge::Blocked { by: by.clone() },
            Event::Cancelled { .. } => s.badge = Badge::Cancelled,
            Event::Warning { .. } => {}
        }
    }

    /// Apply a finished evaluation.
    pub fn finish_evaluation(&mut self, gen: u64, res: Result<EvalResult, String>) {
        self.finished_gen = gen;
        match res {
            Ok(r) => {
                let mut cooked = Vec::new();
                for (id, nr) in r.nodes {
                    let s = self.states.entry(id.clone()).or_default();
                    s.stale = false;
                    s.badge = match &nr.status {
                        NodeStatus::Computed { ms } => {
                            cooked.push(id.clone());
                            s.last_cook_ms = Some(*ms);
                            Badge::Cooked { ms: *ms }
                        }
                        NodeStatus::Cached { level } => Badge::Cached {
                            disk: matches!(level, t4d_runtime::CacheLevel::Disk),
                        },
                        NodeStatus::Failed { error } => Badge::Error(error.clone()),
                        NodeStatus::Blocked { by } => Badge::Blocked { by: by.clone() },
                        NodeStatus::Cancelled => Badge::Cancelled,
                    };
                    if nr.status.ok() {
                        self.outputs.insert(id, nr.outputs);
                    } else {
                        self.outputs.remove(&id);
                    }
                }
                cooked.sort();
                self.last_cooked = cooked;
            }
            Err(e) => {
                self.message = Some((format!("evaluation failed: {e}"), true));
            }
        }
    }

    /// The kind of widget a param gets.
    pub fn param_kind(&self, id: &str, name: &str) -> Option<ParamKind> {
        let n = self.graph.nodes.get(id)?;
        Some(self.registry.info(&n.type_name)?.param_spec(name)?.kind)
    }
}

/// `p` made absolute: canonical when it exists, else joined to the working directory with `.` and `..` resolved
/// lexically (output files often do not exist yet).
fn absolute(p: &Path) -> PathBuf {
    if let Ok(c) = std::fs::canonicalize(p) {
        return c;
    }
    let joined = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir()
            .map(|d| d.join(p))
            .unwrap_or_else(|_| p.to_path_buf())
    };
    let mut out = PathBuf::new();
    for c in joined.components() {
        match c {
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir => {
                out.pop();
            }
            c => out.push(c),
        }
    }
    out
}

/// `target` relative to the folder `from` (both absolute), with `..` as needed.
fn relative_to(target: &Path, from: &Path) -> PathBuf {
    let t: Vec<_> = target.components().collect();
    let f: Vec<_> = from.components().collect();
    let common = t.iter().zip(&f).take_while(|(a, b)| a == b).count();
    let mut out = PathBuf::new();
    for _ in common..f.len() {
        out.push("..");
    }
    for c in &t[common..] {
        out.push(c.as_os_str());
    }
    out
}

/// Rewrite the relative path params (set or default) of `g` so that they name the same files when the graph is
/// saved into `new_base`: saving elsewhere keeps the graph's meaning.
fn rebase_paths(g: &mut Graph, registry: &Registry, new_base: &Path) {
    let old_base = absolute(&g.base_dir);
    let new_base = absolute(new_base);
    for n in g.nodes.values_mut() {
        let Some(info) = registry.info(&n.type_name) else {
            continue;
        };
        for spec in &info.params {
            if !matches!(spec.kind, ParamKind::InputPath | ParamKind::OutputPath) {
                continue;
            }
            let v = n.params.get(spec.name).unwrap_or(&spec.default);
            let Some(s) = v.as_str() else { continue };
            if s.is_empty() || Path::new(s).is_absolute() {
                continue;
            }
            let target = old_base.join(s);
            let rel = relative_to(&target, &new_base);
            n.params.insert(
                spec.name.to_string(),
                ParamValue::Str(rel.to_string_lossy().into_owned()),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> EditorModel {
        EditorModel::new(Arc::new(t4d_nodes::registry()))
    }

    fn pr(s: &str) -> PortRef {
        PortRef::parse(s).unwrap()
    }

    #[test]
    fn connect_checks_types_and_cycles() {
        let mut m = model();
        let a = m.add_node("Constant", [0.0, 0.0]).unwrap();
        let s = m.add_node("Add", [200.0, 0.0]).unwrap();
        let l = m.add_node("LoadMesh", [0.0, 200.0]).unwrap();
        assert_eq!((a.as_str(), s.as_str()), ("constant", "add"));
        m.connect(pr("constant.out"), pr("add.a")).unwrap();
        let e = m.connect(pr("loadmesh.mesh"), pr("add.b")).unwrap_err();
        assert!(e.contains("Mesh") && e.contains("Scalar"), "{e}");
        assert_eq!(m.graph.wires.len(), 1);
        assert!(m.connect(pr("add.out"), pr("add.b")).is_err());
        let _ = l;
    }

    #[test]
    fn evaluable_part_skips_incomplete_nodes() {
        let mut m = model();
        m.add_node("Constant", [0.0, 0.0]).unwrap();
        m.add_node("Add", [0.0, 0.0]).unwrap();
        m.add_node("Add", [0.0, 0.0]).unwrap();
        m.connect(pr("constant.out"), pr("add.a")).unwrap();
        m.connect(pr("add.out"), pr("add2.b")).unwrap();
        let (g, why) = m.evaluable();
        assert_eq!(g.nodes.keys().collect::<Vec<_>>(), ["add", "constant"]);
        assert!(why["add2"].contains("input `a`"), "{why:?}");
    }

    #[test]
    fn bad_wire_in_file_still_opens() {
        let mut m = model();
        let text = r#"(version: 1, nodes: { "m": (type: "LoadMesh"), "s": (type: "Add") },
                       wires: [("m.mesh", "s.a")])"#;
        m.open_text(text, PathBuf::from(".")).unwrap();
        assert_eq!(m.graph.wires.len(), 1);
        assert!(m.wire_problem(&m.graph.wires[0]).is_some());
        assert!(m.problems.iter().any(|p| p.contains("type mismatch")));
        let (g, why) = m.evaluable();
        assert!(g.nodes.contains_key("m") && !g.nodes.contains_key("s"));
        assert!(why["s"].contains("type mismatch"));
    }

    #[test]
    fn save_keeps_meaning_and_layout() {
        let mut m = model();
        let path = PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../graphs/transfer4d.ron"
        ));
        m.open(&path);
        assert!(
            m.load_errors.is_empty() && m.problems.is_empty(),
            "{:?}",
            m.problems
        );
        m.set_position("nicp", [900.0, 40.0]);
        let dir = tempfile::tempdir().unwrap();
        // Same folder depth as graphs/, so relative paths keep their meaning only when rewritten; here we
        // compare the document itself.
        let out = dir.path().join("t.ron");
        m.save_as(&out).unwrap();
        let text = std::fs::read_to_string(&out).unwrap();
        let g2 = Graph::load(&out).unwrap();
        let g1 = Graph::load(&path).unwrap();
        assert_eq!(
            g1.nodes.keys().collect::<Vec<_>>(),
            g2.nodes.keys().collect::<Vec<_>>()
        );
        // Saved elsewhere, every path param still names the same file.
        let reg = t4d_nodes::registry();
        for (id, n1) in &g1.nodes {
            let n2 = &g2.nodes[id];
            assert_eq!(n1.type_name, n2.type_name);
            for spec in &reg.info(&n1.type_name).unwrap().params {
                let v1 = n1.params.get(spec.name).unwrap_or(&spec.default);
                let v2 = n2.params.get(spec.name).unwrap_or(&spec.default);
                if matches!(spec.kind, ParamKind::InputPath | ParamKind::OutputPath) {
                    let (p1, p2) = (
                        g1.resolve_path(v1.as_str().unwrap()),
                        g2.resolve_path(v2.as_str().unwrap()),
                    );
                    assert_eq!(absolute(&p1), absolute(&p2), "{id}.{}", spec.name);
                } else {
                    assert_eq!(v1, v2, "{id}.{}", spec.name);
                }
            }
        }
        // Saved in place, the document is unchanged.
        let same = dir.path().join("copy.ron");
        std::fs::copy(&path, &same).unwrap();
        let mut m2 = model();
        m2.open(&same);
        m2.save_as(&same).unwrap();
        let g3 = Graph::load(&same).unwrap();
        assert_eq!(g1.nodes, g3.nodes);
        assert_eq!(g1.layout, g3.layout);
        let mut w1 = g1.wires.clone();
        let mut w2 = g2.wires.clone();
        w1.sort();
        w2.sort();
        assert_eq!(w1, w2);
        assert_eq!(g2.layout["nicp"], [900.0, 40.0]);
        // Positions appear only in the layout section.
        let layout_at = text.find("layout").unwrap();
        assert!(!text[..layout_at].contains("900"));
    }
}

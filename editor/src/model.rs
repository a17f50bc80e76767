//! The editor's plain-Rust model: the graph document, its problems, the selection and the per-node status of
//! the latest evaluation. Everything the UI does goes through these methods, so the logic is testable without
//! a window.

use crate::history::{History, Snapshot};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use t4d_runtime::group::GROUP_CATEGORY;
use t4d_runtime::{
    is_group_type, EvalResult, Event, Graph, NodeDecl, NodeInfo, NodeStatus, ParamKind, ParamSpec,
    ParamValue, PortRef, PortType, Registry, Value, Wire, GROUP_PREFIX,
};

use crate::grouping::{absolute, relative_to};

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

/// A document the editor went into a group from (see [`EditorModel::enter_group`]).
#[derive(Clone, Debug)]
pub struct Outer {
    pub graph: Graph,
    pub path: Option<PathBuf>,
    pub dirty: bool,
    pub history: History,
    pub selected: Option<String>,
    /// The group node of this document that was opened.
    pub node: String,
}

/// A group found near the document (for the palette and the swap menu): its type name, file and node type (or
/// why it does not load).
#[derive(Clone, Debug)]
pub struct AvailableGroup {
    pub type_name: String,
    pub file: PathBuf,
    pub info: Result<NodeInfo, String>,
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
    /// Inside a group: the documents around it, outermost (the graph that is evaluated) first. `graph`, `path`,
    /// `history` and `selected` are then the group file's; badges and outputs use flat ids (`group/node`).
    pub outer: Vec<Outer>,
    /// Groups found in the `groups/` folders near the document (refreshed on open, save, group, enter, leave).
    pub available_groups: Vec<AvailableGroup>,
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
            outer: Vec::new(),
            available_groups: Vec::new(),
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
        self.outer.clear();
        self.dirty = false;
        self.history.reset();
        self.selected = None;
        self.refresh_available_groups();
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
        self.outer.clear();
        self.refresh_available_groups();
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
        if !self.outer.is_empty() {
            return self.save_group(path);
        }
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
        self.refresh_available_groups();
        self.message = Some((format!("saved {}", path.display()), false));
        Ok(())
    }

    /// Inside a group, Save writes the group file (in place only), then every document around it reloads its
    /// groups and the outermost one evaluates again.
    fn save_group(&mut self, path: &Path) -> Result<(), String> {
        let Some(file) = self.path.clone() else {
            return Err("inside a group without a file".into());
        };
        if absolute(path) != absolute(&file) {
            return Err(format!(
                "inside a group, Save writes its file {} (go back out to save the graph elsewhere)",
                file.display()
            ));
        }
        let text = self.graph.to_ron(&self.registry);
        let text = format!("// Saved by t4d-editor.\n{text}\n");
        t4d_runtime::write_atomic(&file, text.as_bytes())
            .map_err(|e| format!("saving {}: {e}", file.display()))?;
        self.history.mark_saved();
        self.dirty = false;
        for o in &mut self.outer {
            o.graph.reload_groups();
        }
        self.eval_rev += 1;
        self.message = Some((
            format!("saved {} (the graph re-evaluates)", file.display()),
            false,
        ));
        Ok(())
    }

    /// After a group file changed on disk: every open document loads its groups again (the evaluated graph
    /// then evaluates the new inside).
    pub fn reload_root_groups(&mut self) {
        if !self.root().has_groups() {
            return;
        }
        for o in &mut self.outer {
            o.graph.reload_groups();
        }
        if self.outer.is_empty() {
            self.graph.reload_groups();
            self.structure_rev += 1;
        }
        self.eval_rev += 1;
    }

    /// Look for groups near the document again (palette, swap menu).
    pub fn refresh_available_groups(&mut self) {
        let base = self.graph.base_dir.clone();
        self.available_groups = t4d_runtime::group::discover_near(&base)
            .into_iter()
            .map(|(type_name, file)| {
                let info = t4d_runtime::group::load_info(&type_name, &base, &self.registry)
                    .map_err(|e| e.to_string());
                AvailableGroup {
                    type_name,
                    file,
                    info,
                }
            })
            .collect();
    }

    /// The graph that is evaluated: the outermost document.
    pub fn root(&self) -> &Graph {
        self.outer.first().map_or(&self.graph, |o| &o.graph)
    }

    /// The file of the outermost document.
    pub fn root_path(&self) -> Option<&Path> {
        match self.outer.first() {
            Some(o) => o.path.as_deref(),
            None => self.path.as_deref(),
        }
    }

    /// The flat-id prefix of the document shown: empty outside groups, `skeleton/` inside the node `skeleton`.
    pub fn prefix(&self) -> String {
        self.outer.iter().map(|o| format!("{}/", o.node)).collect()
    }

    /// The flat id (as evaluation reports it) of node `id` of the document shown.
    pub fn flat_id(&self, id: &str) -> String {
        format!("{}{id}", self.prefix())
    }

    /// The status of node `id` of the document shown.
    pub fn state(&self, id: &str) -> Option<&NodeState> {
        self.states.get(&self.flat_id(id))
    }

    /// The outputs of node `id` of the document shown, from the latest evaluation.
    pub fn outputs_of(&self, id: &str) -> Option<&BTreeMap<String, Value>> {
        self.outputs.get(&self.flat_id(id))
    }

    /// What node `id` of the document is: a registered type or a loaded group.
    pub fn info(&self, id: &str) -> Option<&NodeInfo> {
        let n = self.graph.nodes.get(id)?;
        self.graph.node_info(&self.registry, &n.type_name)
    }

    /// What a node type is, for palettes: a registered type or an available group.
    pub fn type_info(&self, type_name: &str) -> Option<&NodeInfo> {
        if is_group_type(type_name) {
            if let Some(i) = self.graph.node_info(&self.registry, type_name) {
                return Some(i);
            }
            self.available_groups
                .iter()
                .find(|g| g.type_name == type_name)
                .and_then(|g| g.info.as_ref().ok())
        } else {
            self.registry.info(type_name)
        }
    }

    /// The spec of param `name` of node `id` (for a group: exposed or inner `node.param`).
    pub fn param_spec(&self, id: &str, name: &str) -> Option<&ParamSpec> {
        let n = self.graph.nodes.get(id)?;
        self.graph.param_spec_of(&self.registry, &n.type_name, name)
    }

    /// Whether node `id` of the document is a group node.
    pub fn is_group(&self, id: &str) -> bool {
        self.graph
            .nodes
            .get(id)
            .is_some_and(|n| is_group_type(&n.type_name))
    }

    /// The breadcrumb of the document shown: the outermost file's name, then each group opened, as
    /// `node (group file)`.
    pub fn breadcrumb(&self) -> Vec<String> {
        let name = |p: Option<&Path>| {
            p.and_then(|p| p.file_name()).map_or_else(
                || "(unsaved graph)".to_string(),
                |f| f.to_string_lossy().into_owned(),
            )
        };
        let mut out = vec![name(self.root_path())];
        for o in &self.outer {
            let t = o
                .graph
                .nodes
                .get(&o.node)
                .map(|n| n.type_name.trim_start_matches(GROUP_PREFIX).to_string())
                .unwrap_or_default();
            out.push(format!("{} ({t})", o.node));
        }
        out
    }

    /// Open the group node `id`: its group file's graph becomes the document shown (its own history; Save writes
    /// the group file), while the outermost graph keeps being the one evaluated.
    pub fn enter_group(&mut self, id: &str) -> Result<(), String> {
        let n = self
            .graph
            .nodes
            .get(id)
            .ok_or_else(|| format!("no node `{id}`"))?;
        let def = self.graph.group(&n.type_name).ok_or_else(|| {
            format!(
                "`{id}` ({}) is not a group that loads; see the problems",
                n.type_name
            )
        })?;
        let file = def.file.clone();
        let inner = Graph::load(&file).map_err(|e| e.to_string())?;
        let outer = Outer {
            graph: std::mem::replace(&mut self.graph, inner),
            path: self.path.replace(file.clone()),
            dirty: self.dirty,
            history: std::mem::take(&mut self.history),
            selected: self.selected.take(),
            node: id.to_string(),
        };
        self.outer.push(outer);
        self.dirty = false;
        self.auto_layout();
        self.refresh_available_groups();
        self.changed(true);
        self.message = Some((
            format!(
                "inside `{id}` ({}): edits take effect when saved",
                file.display()
            ),
            false,
        ));
        Ok(())
    }

    /// Go back out of the group shown. Unsaved edits inside are refused unless `discard`.
    pub fn leave_group(&mut self, discard: bool) -> Result<(), String> {
        if self.outer.is_empty() {
            return Ok(());
        }
        if self.dirty && !discard {
            return Err(format!(
                "unsaved edits in {}: save them or discard them",
                self.path
                    .as_deref()
                    .map_or_else(String::new, |p| p.display().to_string())
            ));
        }
        let Some(o) = self.outer.pop() else {
            return Ok(());
        };
        self.graph = o.graph;
        self.graph.reload_groups();
        self.path = o.path;
        self.dirty = o.dirty;
        self.history = o.history;
        self.selected = Some(o.node);
        self.refresh_available_groups();
        self.changed(true);
        self.message = None;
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
        self.graph.refresh_groups();
        if self.outer.is_empty() {
            // Inside a group, edits reach the evaluated graph when saved.
            self.eval_rev += 1;
            for s in self.states.values_mut() {
                s.stale = true;
            }
        }
        if structure {
            self.structure_rev += 1;
        }
        self.problems = self.validate_doc();
        let ids: BTreeSet<String> = self
            .root()
            .flat_ids()
            .into_iter()
            .map(|(id, _)| id)
            .collect();
        self.states.retain(|id, _| ids.contains(id));
        self.outputs.retain(|id, _| ids.contains(id));
    }

    /// The document's problems; for a group file, its inner inputs fed by the group's inputs count as connected.
    fn validate_doc(&self) -> Vec<String> {
        let Err(e) = self.graph.validate(&self.registry) else {
            return Vec::new();
        };
        let fed: Vec<(String, String)> = self
            .graph
            .interface
            .inputs
            .values()
            .flat_map(|gi| gi.to.iter().map(|r| (r.node.clone(), r.port.clone())))
            .collect();
        e.0.iter()
            .filter(|x| {
                !fed.iter().any(|(n, p)| {
                    x.message.starts_with(&format!("node `{n}` ("))
                        && x.message.contains(&format!("required input `{p}` ("))
                })
            })
            .map(ToString::to_string)
            .collect()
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
        // A group file may have changed since the snapshot was taken.
        self.graph.reload_groups();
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
        let groups = self
            .available_groups
            .iter()
            .filter_map(|g| g.info.as_ref().ok());
        for info in self.registry.infos().chain(groups) {
            let hay = format!("{} {} {}", info.type_name, info.category, info.doc).to_lowercase();
            if q.is_empty() || hay.contains(&q) {
                out.entry(info.category).or_default().push(info.type_name);
            }
        }
        if let Some(g) = out.get_mut(GROUP_CATEGORY) {
            g.sort_unstable();
            g.dedup();
        }
        out
    }

    /// Add a node of `type_name` at `pos`; returns its new id.
    pub fn add_node(&mut self, type_name: &str, pos: [f32; 2]) -> Result<String, String> {
        let stem = if is_group_type(type_name) {
            t4d_runtime::group::load_info(type_name, &self.graph.base_dir, &self.registry)
                .map_err(|e| format!("group `{type_name}`: {e}"))?;
            group_stem(type_name)
        } else {
            if self.registry.info(type_name).is_none() {
                return Err(format!("unknown node type `{type_name}`"));
            }
            type_name.to_lowercase()
        };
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
            .find(|(_, n)| g.node_info(&self.registry, &n.type_name).is_none())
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
        port_type_in(&self.graph, &self.registry, port, output)
    }

    /// Why a wire is bad (unknown node or port, type mismatch), if it is.
    pub fn wire_problem(&self, w: &Wire) -> Option<String> {
        wire_problem_in(&self.graph, &self.registry, w)
    }
}

/// Port type of `node.port` of `g` as an output (`output = true`) or input.
fn port_type_in(g: &Graph, registry: &Registry, port: &PortRef, output: bool) -> Option<PortType> {
    {
        let info = g.node_info(registry, &g.nodes.get(&port.node)?.type_name)?;
        let spec = if output {
            info.output_spec(&port.port)
        } else {
            info.input_spec(&port.port)
        }?;
        Some(spec.ty)
    }
}

/// Why a wire of `g` is bad (unknown node or port, type mismatch), if it is.
fn wire_problem_in(g: &Graph, registry: &Registry, w: &Wire) -> Option<String> {
    let Some(from) = port_type_in(g, registry, &w.from, true) else {
        return Some(format!("{}: no such output", w.from));
    };
    let Some(to) = port_type_in(g, registry, &w.to, false) else {
        return Some(format!("{}: no such input", w.to));
    };
    (from != to).then(|| {
        format!(
            "type mismatch: {} carries {from} but {} expects {to}",
            w.from, w.to
        )
    })
}

impl EditorModel {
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
        Some(self.param_spec(id, name)?.default.clone())
    }

    /// Set a param (checked against its range/choices; a value equal to the default removes the override).
    pub fn set_param(&mut self, id: &str, name: &str, value: ParamValue) -> Result<(), String> {
        let Some(n) = self.graph.nodes.get(id) else {
            return Err(format!("no node `{id}`"));
        };
        if self.graph.node_info(&self.registry, &n.type_name).is_none() {
            return Err(format!("unknown node type `{}`", n.type_name));
        }
        let spec = self
            .param_spec(id, name)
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
        // A group cannot be bypassed (bypass the nodes inside it).
        if self.is_group(id) {
            return false;
        }
        let Some(info) = self.info(id) else {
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
        evaluable_of(self.root(), &self.registry)
    }
    /// Mark the start of an evaluation: incomplete nodes get their reason, the rest go pending unless cached.
    pub fn begin_evaluation(&mut self, incomplete: &BTreeMap<String, String>) {
        let ids: Vec<String> = self.root().nodes.keys().cloned().collect();
        for id in &ids {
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
        self.apply_node_event(e);
        // The member `g/x` of a group node `g` (`g/h/x` of a nested one): each group around it shows its members'
        // state taken together.
        let id = e.node();
        for (i, _) in id.match_indices('/').collect::<Vec<_>>().into_iter().rev() {
            self.aggregate(&id[..i]);
        }
    }

    /// The badge of the group node at flat id `fid` from its members' (those updated in this evaluation): an
    /// inner failure is the group's error naming the member; a member cooking, or some done and some not yet,
    /// is cooking (the fraction of members done); all done is cooked (their total time) or cached.
    fn aggregate(&mut self, fid: &str) {
        let members = leaf_members(self.root(), fid);
        let n = members.len();
        let (mut fresh, mut done, mut ms, mut any_cooked, mut disk, mut cancelled) =
            (0usize, 0usize, 0.0, false, false, false);
        let (mut error, mut cooking, mut blocked) = (None, None, None);
        for m in &members {
            let Some(s) = self.states.get(m).filter(|s| !s.stale) else {
                continue;
            };
            fresh += 1;
            match &s.badge {
                Badge::Error(e) => {
                    error.get_or_insert_with(|| format!("`{m}` failed: {e}"));
                }
                Badge::Cooking { fraction, message } => {
                    cooking.get_or_insert_with(|| {
                        let msg = if message.is_empty() {
                            format!("`{m}` cooking")
                        } else {
                            format!("`{m}`: {message}")
                        };
                        (*fraction, msg)
                    });
                }
                Badge::Blocked { by } => {
                    blocked.get_or_insert_with(|| by.clone());
                }
                Badge::Cancelled => cancelled = true,
                Badge::Cooked { ms: t } => {
                    done += 1;
                    any_cooked = true;
                    ms += t;
                }
                Badge::Cached { disk: d } => {
                    done += 1;
                    disk |= d;
                }
                Badge::Pending | Badge::Incomplete(_) => {}
            }
        }
        if fresh == 0 {
            return;
        }
        let part = |f: f64| (done as f64 + f) / n.max(1) as f64;
        let badge = if let Some(e) = error {
            Badge::Error(e)
        } else if let Some((f, message)) = cooking {
            Badge::Cooking {
                fraction: part(f),
                message,
            }
        } else if let Some(by) = blocked {
            Badge::Blocked { by }
        } else if cancelled {
            Badge::Cancelled
        } else if done == n {
            if any_cooked {
                Badge::Cooked { ms }
            } else {
                Badge::Cached { disk }
            }
        } else {
            Badge::Cooking {
                fraction: part(0.0),
                message: format!("{done} of {n} members done"),
            }
        };
        let s = self.states.entry(fid.to_string()).or_default();
        s.badge = badge;
        s.stale = false;
    }

    fn apply_node_event(&mut self, e: &Event) {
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
            Event::Warning { .. } | Event::Loaded { .. } => {}
        }
    }

    /// Apply a finished evaluation.
    pub fn finish_evaluation(&mut self, gen: u64, res: Result<EvalResult, String>) {
        self.finished_gen = gen;
        match res {
            Ok(r) => {
                let mut cooked = Vec::new();
                let failed: BTreeMap<String, String> = r
                    .nodes
                    .iter()
                    .filter_map(|(id, nr)| match &nr.status {
                        NodeStatus::Failed { error } => Some((id.clone(), error.clone())),
                        _ => None,
                    })
                    .collect();
                let groups: BTreeSet<String> = self
                    .root()
                    .flat_ids()
                    .into_iter()
                    .filter_map(|(id, is_group)| is_group.then_some(id))
                    .collect();
                for (id, nr) in r.nodes {
                    let group = groups.contains(&id);
                    let s = self.states.entry(id.clone()).or_default();
                    s.stale = false;
                    s.badge = match &nr.status {
                        // A group blocked by one of its members: that member's failure is the group's error.
                        NodeStatus::Blocked { by }
                            if group && by.starts_with(&format!("{id}/")) =>
                        {
                            Badge::Error(format!(
                                "`{by}` failed: {}",
                                failed.get(by).map_or("", String::as_str)
                            ))
                        }
                        NodeStatus::Computed { ms } => {
                            if !group {
                                cooked.push(id.clone());
                            }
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
        Some(self.param_spec(id, name)?.kind)
    }

    /// The types node `id` can be swapped for: every registered type and every group found near the document
    /// with the same ports (names and types, in order), its own type excluded.
    pub fn swap_candidates(&self, id: &str) -> Vec<String> {
        let groups = self
            .available_groups
            .iter()
            .filter_map(|g| Some((g.type_name.as_str(), g.info.as_ref().ok()?)));
        self.graph.swap_candidates_among(&self.registry, id, groups)
    }

    /// Swap node `id` to `type_name` (one of [`Self::swap_candidates`]), keeping its wires and the params the
    /// new type has. One undoable step.
    pub fn swap_type(&mut self, id: &str, type_name: &str) -> Result<(), String> {
        if !self.swap_candidates(id).iter().any(|t| t == type_name) {
            return Err(format!(
                "`{id}` cannot be swapped for `{type_name}`: not the same ports"
            ));
        }
        let old = self
            .graph
            .nodes
            .get(id)
            .map(|n| n.type_name.clone())
            .ok_or_else(|| format!("no node `{id}`"))?;
        self.record(&format!("swap:{id}"));
        self.graph
            .set_type(&self.registry, id, type_name)
            .map_err(|e| e.to_string())?;
        self.edited(true);
        self.message = Some((format!("`{id}`: {old} → {type_name}"), false));
        Ok(())
    }

    /// "Group selected": the nodes `ids` become a new group file `groups/<name>.ron` beside the graph (the name
    /// from the first id, made unique), replaced by one group node `<first id>` wired the same way. One undoable
    /// step (the file stays on disk after an undo). Returns the group node's id.
    pub fn group_selected(&mut self, ids: &[String]) -> Result<String, String> {
        let ids: Vec<String> = ids
            .iter()
            .filter(|id| self.graph.nodes.contains_key(id.as_str()))
            .cloned()
            .collect();
        let Some(first) = ids.first().cloned() else {
            return Err("group: select the nodes to group first".into());
        };
        let base = self.graph.base_dir.clone();
        let dir = base.join("groups");
        let stem: String = first
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let name = (1..)
            .map(|i| {
                if i == 1 {
                    format!("{stem}.ron")
                } else {
                    format!("{stem}{i}.ron")
                }
            })
            .find(|f| !dir.join(f).exists() && t4d_runtime::group::find_group(f, &base).is_err())
            .unwrap_or_else(|| format!("{stem}.ron"));
        let type_name = format!("{GROUP_PREFIX}{name}");
        let res = crate::grouping::group_nodes(
            &self.graph,
            &self.registry,
            &ids,
            &first,
            &type_name,
            &dir,
        )?;
        let file = dir.join(&name);
        std::fs::create_dir_all(&dir).map_err(|e| format!("group: {}: {e}", dir.display()))?;
        let text = format!(
            "// Written by t4d-editor's \"Group selected\".\n{}\n",
            res.inner.to_ron(&self.registry)
        );
        t4d_runtime::write_atomic(&file, text.as_bytes())
            .map_err(|e| format!("group: writing {}: {e}", file.display()))?;
        self.record("group");
        self.graph = res.outer;
        self.graph.refresh_groups();
        self.selected = Some(first.clone());
        self.refresh_available_groups();
        self.edited(true);
        self.message = Some((
            format!(
                "grouped {} node(s) into `{first}` ({})",
                ids.len(),
                file.display()
            ),
            false,
        ));
        Ok(first)
    }

    /// "Ungroup": the group node `id` is replaced by its inner nodes (`<id>_<inner id>`), with its param
    /// overrides applied and its wires restored. One undoable step; returns the new ids.
    pub fn ungroup(&mut self, id: &str) -> Result<Vec<String>, String> {
        let n = self
            .graph
            .nodes
            .get(id)
            .ok_or_else(|| format!("no node `{id}`"))?;
        let def = self
            .graph
            .group(&n.type_name)
            .ok_or_else(|| format!("ungroup: `{id}` is not a group that loads"))?;
        let (g, ids) = crate::grouping::ungroup_node(&self.graph, &self.registry, id, &def.graph)?;
        self.record(&format!("ungroup:{id}"));
        self.graph = g;
        self.selected = ids.first().cloned();
        self.edited(true);
        self.message = Some((
            format!("ungrouped `{id}` into {} node(s)", ids.len()),
            false,
        ));
        Ok(ids)
    }
}

/// The node id a new group node of type `group:<path>` gets: its file's stem.
fn group_stem(type_name: &str) -> String {
    let rel = type_name.trim_start_matches(GROUP_PREFIX);
    let stem = Path::new(rel).file_stem().map_or_else(
        || "group".to_string(),
        |s| s.to_string_lossy().to_lowercase(),
    );
    let stem: String = stem
        .chars()
        .map(|c| if c == '.' || c == '/' { '_' } else { c })
        .collect();
    if stem.is_empty() {
        "group".into()
    } else {
        stem
    }
}

/// The evaluated members (flat ids, nested groups' members included) of the group node at flat id `fid`.
pub fn leaf_members(root: &Graph, fid: &str) -> Vec<String> {
    let prefix = format!("{fid}/");
    let mut out: Vec<String> = root
        .flat_ids()
        .into_iter()
        .filter(|(id, is_group)| !is_group && id.starts_with(&prefix))
        .map(|(id, _)| id)
        .collect();
    out.sort();
    out
}

/// The part of `graph` that can be evaluated now, and why each other node cannot (see
/// [`EditorModel::evaluable`]).
fn evaluable_of(graph: &Graph, registry: &Registry) -> (Graph, BTreeMap<String, String>) {
    let good: Vec<&Wire> = {
        let mut seen = BTreeSet::new();
        let mut dup = BTreeSet::new();
        for w in &graph.wires {
            if !seen.insert(&w.to) {
                dup.insert(&w.to);
            }
        }
        graph
            .wires
            .iter()
            .filter(|w| wire_problem_in(graph, registry, w).is_none() && !dup.contains(&w.to))
            .collect()
    };
    let mut why: BTreeMap<String, String> = BTreeMap::new();
    let mut ok: BTreeSet<String> = BTreeSet::new();
    for (id, n) in &graph.nodes {
        let Some(info) = graph.node_info(registry, &n.type_name) else {
            let why_not = if is_group_type(&n.type_name) {
                format!("group `{}` does not load (see the problems)", n.type_name)
            } else {
                format!("unknown node type `{}`", n.type_name)
            };
            why.insert(id.clone(), why_not);
            continue;
        };
        for (k, v) in &n.params {
            match graph.param_spec_of(registry, &n.type_name, k) {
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
                let bad = graph
                    .wires
                    .iter()
                    .find(|w| &w.to.node == id && w.to.port == p.name)
                    .and_then(|w| wire_problem_in(graph, registry, w));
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
        for id in graph.nodes.keys() {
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
    for id in graph.nodes.keys() {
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
    // A clone keeps the loaded groups.
    let mut g = graph.clone();
    g.interface = Default::default();
    g.layout.clear();
    g.nodes.retain(|k, _| ok.contains(k));
    g.wires = good
        .into_iter()
        .filter(|w| ok.contains(&w.from.node) && ok.contains(&w.to.node))
        .cloned()
        .collect();
    (g, why)
}

/// Rewrite the relative path params (set or default) of `g` so that they name the same files when the graph is
/// saved into `new_base`: saving elsewhere keeps the graph's meaning.
fn rebase_paths(g: &mut Graph, registry: &Registry, new_base: &Path) {
    let old_base = absolute(&g.base_dir);
    let new_base = absolute(new_base);
    // A group node: only the path params set on it resolve against this graph's folder (the group file's own
    // values resolve against its folder).
    let mut group_changes = Vec::new();
    for (id, n) in &g.nodes {
        if !is_group_type(&n.type_name) {
            continue;
        }
        for (k, v) in &n.params {
            let is_path = g
                .param_spec_of(registry, &n.type_name, k)
                .is_some_and(|s| matches!(s.kind, ParamKind::InputPath | ParamKind::OutputPath));
            match v.as_str() {
                Some(s) if is_path && !s.is_empty() && Path::new(s).is_relative() => {
                    let rel = relative_to(&absolute(&old_base.join(s)), &new_base);
                    group_changes.push((id.clone(), k.clone(), rel));
                }
                _ => {}
            }
        }
    }
    for (id, k, rel) in group_changes {
        if let Some(n) = g.nodes.get_mut(&id) {
            n.params
                .insert(k, ParamValue::Str(rel.to_string_lossy().into_owned()));
        }
    }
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
    fn the_skeleton_groups_of_eval_ron_swap_for_each_other() {
        let mut m = model();
        m.open(&PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../graphs/eval.ron"
        )));
        assert!(m.problems.is_empty(), "{:?}", m.problems);
        let info = m.info("skeleton").unwrap();
        assert_eq!(info.category, GROUP_CATEGORY);
        assert!(info.params.iter().any(|p| p.name == "split_epsilon"));
        assert_eq!(
            m.swap_candidates("skeleton"),
            ["group:skeleton/le.ron", "group:skeleton/zhang.ron"]
        );
        let pal = m.palette("skeleton");
        assert_eq!(
            pal[GROUP_CATEGORY],
            [
                "group:skeleton/le.ron",
                "group:skeleton/ours.ron",
                "group:skeleton/zhang.ron"
            ]
        );
        m.swap_type("skeleton", "group:skeleton/zhang.ron").unwrap();
        assert!(m.problems.is_empty(), "{:?}", m.problems);
        assert_eq!(
            m.info("skeleton").unwrap().type_name,
            "group:skeleton/zhang.ron"
        );
        // The evaluated part keeps the group and its wires.
        let (g, why) = m.evaluable();
        assert!(!why.contains_key("skeleton"), "{why:?}");
        assert!(g.group("group:skeleton/zhang.ron").is_some());
        assert!(m.undo());
        assert_eq!(
            m.graph.nodes["skeleton"].type_name,
            "group:skeleton/ours.ron"
        );
        // Its members are known by flat id.
        assert_eq!(
            leaf_members(m.root(), "skeleton"),
            ["skeleton/curve", "skeleton/split", "skeleton/ssdr"]
        );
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
            for spec in &g1.node_info(&reg, &n1.type_name).unwrap().params {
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

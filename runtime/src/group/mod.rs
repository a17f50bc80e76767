//! Node groups: a graph used as a node (Houdini's subnetworks, Blender's node groups).
//!
//! A graph file becomes a group by declaring its interface beside its nodes:
//!
//! ```ron
//! (
//!     version: 1,
//!     doc: "Transfer4D's skeletonizer: CurveSkeleton → SplitBones → SSDR.",
//!     // Each group input feeds one or more inner inputs; one that feeds none gives its type.
//!     inputs: {
//!         "mesh": ["curve.mesh"],
//!         "trajectory": ["curve.trajectory", "split.trajectory", "ssdr.trajectory"],
//!         "camera": (type: "Camera", to: [], optional: true),
//!     },
//!     // Each group output is one inner output.
//!     outputs: { "skeleton": "ssdr.skeleton" },
//!     // Params shown on the group node, each an inner node's param (its default is the group file's value).
//!     params: { "split_epsilon": "split.epsilon_split" },
//!     nodes: { ... }, wires: [ ... ],
//! )
//! ```
//!
//! Another graph uses it as a node of type `group:skeleton/ours.ron`. The path is looked up, in order, beside the
//! graph that uses it, in a `groups/` folder beside that graph or beside any of its parent folders, and in the
//! folders of `T4D_GROUP_PATH` (separated by `:`). Besides the exposed params, a group node takes any inner param
//! as `"node.param"` (`--set skeleton.split.epsilon_split=0.3`, or `--set skeleton/split.epsilon_split=0.3`).
//!
//! Evaluation inlines every group ([`Graph::flatten`]): an inner node `n` of the group node `g` becomes the node
//! `g/n`, cached by itself and keyed exactly as if it had been written into the graph by hand, so an edit inside a
//! group file re-cooks only what changed, and early cutoff works across the boundary. Validation reaches inside:
//! an error in a group file names the outer node and the group file's `file:line:col`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use crate::graph::{Graph, GraphError, GraphErrors, PortRef, Wire};
use crate::node::{NodeInfo, PortSpec};
use crate::params::{ParamKind, ParamSpec, ParamValue};
use crate::port::PortType;
use crate::registry::Registry;

/// The type-name prefix of a group node: `group:<path of the group file>`.
pub const GROUP_PREFIX: &str = "group:";

/// The palette category of every group.
pub const GROUP_CATEGORY: &str = "Groups";

/// Whether a node type names a group.
pub fn is_group_type(type_name: &str) -> bool {
    type_name.starts_with(GROUP_PREFIX)
}

/// One input of a group's interface.
#[derive(Clone, Debug, PartialEq)]
pub struct GroupInput {
    /// The inner inputs it feeds.
    pub to: Vec<PortRef>,
    /// Declared type (needed when `to` is empty; otherwise it must agree with the inner ports).
    pub ty: Option<PortType>,
    /// Declared optionality (default: optional when every inner input it feeds is).
    pub optional: Option<bool>,
    pub doc: String,
}

/// A graph's interface as a group: empty for a plain graph.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Interface {
    pub doc: String,
    pub inputs: BTreeMap<String, GroupInput>,
    pub outputs: BTreeMap<String, PortRef>,
    /// Exposed param name → inner `node.param`.
    pub params: BTreeMap<String, PortRef>,
}

impl Interface {
    /// Whether the graph declares itself a group.
    pub fn is_group(&self) -> bool {
        !self.inputs.is_empty() || !self.outputs.is_empty()
    }
}

/// A loaded group file.
#[derive(Debug)]
pub struct GroupDef {
    /// The type name it was referenced by (`group:skeleton/ours.ron`).
    pub type_name: String,
    /// The group file as found.
    pub file: PathBuf,
    /// Its graph (with its own groups resolved).
    pub graph: Graph,
    info: OnceLock<Result<NodeInfo, GraphErrors>>,
}

impl GroupDef {
    /// The node type the group presents (ports, exposed params), after validating its inside. Computed once.
    pub fn info(&self, registry: &Registry) -> Result<&NodeInfo, &GraphErrors> {
        self.info
            .get_or_init(|| build_info(self, registry))
            .as_ref()
    }

    /// The spec of a param of the group node: an exposed name or an inner `node.param` (recursively).
    pub fn param_spec<'a>(&'a self, registry: &'a Registry, key: &str) -> Option<&'a ParamSpec> {
        if let Some(s) = self.info(registry).ok().and_then(|i| i.param_spec(key)) {
            return Some(s);
        }
        let (node, rest) = key.split_once('.')?;
        let decl = self.graph.nodes.get(node)?;
        self.graph.param_spec_of(registry, &decl.type_name, rest)
    }

    /// The inner `(node, param)` a group-node param sets: the exposed mapping, or the key split at its first dot.
    pub fn target_of(&self, key: &str) -> Option<(String, String)> {
        if let Some(r) = self.graph.interface.params.get(key) {
            return Some((r.node.clone(), r.port.clone()));
        }
        key.split_once('.')
            .map(|(n, p)| (n.to_string(), p.to_string()))
    }
}

/// The groups a graph's nodes refer to, by type name: each loaded, or the errors of loading it. Derived from the
/// nodes and the files, so two graphs with the same document compare equal whatever their groups hold.
#[derive(Clone, Debug, Default)]
pub struct Groups(pub(crate) BTreeMap<String, Arc<Result<GroupDef, GraphErrors>>>);

impl PartialEq for Groups {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl Groups {
    pub fn get(&self, type_name: &str) -> Option<&Result<GroupDef, GraphErrors>> {
        self.0.get(type_name).map(|a| a.as_ref())
    }
}

/// A `&'static str` for a name built at run time (group port and param names), leaked once per distinct name.
pub fn intern(s: &str) -> &'static str {
    static NAMES: OnceLock<Mutex<BTreeSet<&'static str>>> = OnceLock::new();
    let names = NAMES.get_or_init(Mutex::default);
    let Ok(mut names) = names.lock() else {
        return Box::leak(s.to_string().into_boxed_str());
    };
    if let Some(n) = names.get(s) {
        return n;
    }
    let n: &'static str = Box::leak(s.to_string().into_boxed_str());
    names.insert(n);
    n
}

/// Folders searched for a group referenced from a graph in `base_dir`, in order: `base_dir`, then `groups/` in it
/// and in each of its parent folders, then the folders of `T4D_GROUP_PATH`.
pub fn search_dirs(base_dir: &Path) -> Vec<PathBuf> {
    let abs = std::path::absolute(base_dir).unwrap_or_else(|_| base_dir.to_path_buf());
    let mut dirs = vec![base_dir.to_path_buf()];
    dirs.extend(abs.ancestors().map(|a| a.join("groups")));
    if let Some(extra) = std::env::var_os("T4D_GROUP_PATH") {
        dirs.extend(std::env::split_paths(&extra).filter(|p| !p.as_os_str().is_empty()));
    }
    dirs
}

/// The group file `rel` as seen from a graph in `base_dir`, or the folders searched.
pub fn find_group(rel: &str, base_dir: &Path) -> Result<PathBuf, Vec<PathBuf>> {
    let dirs = search_dirs(base_dir);
    for d in &dirs {
        let p = d.join(rel);
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(dirs)
}

/// Every group file (`*.ron` declaring inputs or outputs) under `dir`, as (type name, path), sorted.
pub fn discover(dir: &Path) -> Vec<(String, PathBuf)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "ron") {
                let is_group = std::fs::read_to_string(&p)
                    .ok()
                    .and_then(|t| Graph::parse(&t, Some(&p), PathBuf::new()).ok())
                    .is_some_and(|g| g.interface.is_group());
                if let (true, Ok(rel)) = (is_group, p.strip_prefix(dir)) {
                    let rel = rel.to_string_lossy().replace('\\', "/");
                    out.push((format!("{GROUP_PREFIX}{rel}"), p));
                }
            }
        }
    }
    out.sort();
    out
}

/// Every group found in the `groups/` folders a graph in `base_dir` would search (and `T4D_GROUP_PATH`).
pub fn discover_near(base_dir: &Path) -> Vec<(String, PathBuf)> {
    let mut seen = BTreeSet::new();
    let mut out = Vec::new();
    for d in search_dirs(base_dir).into_iter().skip(1) {
        for (t, p) in discover(&d) {
            if seen.insert(t.clone()) {
                out.push((t, p));
            }
        }
    }
    out
}

/// The node type a group presents, as a graph in `base_dir` would load it (for palettes and swap menus).
pub fn load_info(
    type_name: &str,
    base_dir: &Path,
    registry: &Registry,
) -> Result<NodeInfo, GraphErrors> {
    let mut probe = Graph::new(base_dir);
    probe.nodes.insert(
        "group".into(),
        crate::graph::NodeDecl {
            type_name: type_name.to_string(),
            params: BTreeMap::new(),
            bypass: false,
        },
    );
    probe.refresh_groups();
    match probe.groups.get(type_name) {
        Some(Ok(def)) => def.info(registry).cloned().map_err(Clone::clone),
        Some(Err(e)) => Err(e.clone()),
        None => Err(GraphErrors(vec![])),
    }
}

impl Graph {
    /// Load every group the nodes refer to that is not loaded yet, and forget the ones no node uses.
    pub fn refresh_groups(&mut self) {
        let stack: Vec<PathBuf> = self
            .file
            .as_deref()
            .and_then(|f| std::fs::canonicalize(f).ok())
            .into_iter()
            .collect();
        self.resolve_groups(&stack);
    }

    /// Load every group again from its file (after a group file changed).
    pub fn reload_groups(&mut self) {
        self.groups.0.clear();
        self.refresh_groups();
    }

    pub(crate) fn resolve_groups(&mut self, stack: &[PathBuf]) {
        let used: BTreeSet<String> = self
            .nodes
            .values()
            .filter(|n| is_group_type(&n.type_name))
            .map(|n| n.type_name.clone())
            .collect();
        self.groups.0.retain(|k, _| used.contains(k));
        for t in used {
            if self.groups.0.contains_key(&t) {
                continue;
            }
            let loaded = self.load_group(&t, stack);
            self.groups.0.insert(t, Arc::new(loaded));
        }
    }

    fn load_group(&self, type_name: &str, stack: &[PathBuf]) -> Result<GroupDef, GraphErrors> {
        let user = self
            .nodes
            .iter()
            .find(|(_, n)| n.type_name == type_name)
            .map(|(id, _)| id.clone())
            .unwrap_or_default();
        let here = |msg: String| {
            GraphErrors(vec![self.error_at(
                &["nodes", &format!("\"{user}\""), &format!("\"{type_name}\"")],
                format!("node `{user}` ({type_name}): {msg}"),
            )])
        };
        let rel = type_name.strip_prefix(GROUP_PREFIX).unwrap_or_default();
        if rel.is_empty() {
            return Err(here(
                "a group type names its file: `group:<path>.ron`".into(),
            ));
        }
        let file = find_group(rel, &self.base_dir).map_err(|dirs| {
            let dirs: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
            here(format!(
                "group file `{rel}` not found (searched {})",
                dirs.join(", ")
            ))
        })?;
        let canonical = std::fs::canonicalize(&file).unwrap_or_else(|_| file.clone());
        if stack.contains(&canonical) {
            let mut chain: Vec<String> = stack.iter().map(|p| p.display().to_string()).collect();
            chain.push(canonical.display().to_string());
            return Err(here(format!(
                "group cycle: {} (a group cannot contain itself)",
                chain.join(" → ")
            )));
        }
        let text = std::fs::read_to_string(&file)
            .map_err(|e| here(format!("reading group file {}: {e}", file.display())))?;
        let base = file.parent().map(Path::to_path_buf).unwrap_or_default();
        let mut inner_stack = stack.to_vec();
        inner_stack.push(canonical);
        let graph = Graph::parse_nested(&text, Some(&file), base, &inner_stack)
            .map_err(|e| self.within(&user, type_name, e))?;
        if !graph.interface.is_group() {
            return Err(here(format!(
                "{} declares no `inputs` or `outputs`, so it cannot be used as a group",
                file.display()
            )));
        }
        Ok(GroupDef {
            type_name: type_name.to_string(),
            file,
            graph,
            info: OnceLock::new(),
        })
    }

    /// Errors found inside a group file, each prefixed with the outer node that uses it and where.
    pub(crate) fn within(&self, user: &str, type_name: &str, e: GraphErrors) -> GraphErrors {
        let at = self.error_at(
            &["nodes", &format!("\"{user}\""), &format!("\"{type_name}\"")],
            String::new(),
        );
        let loc = if at.line > 0 {
            format!("{}:{}:{}", at.file, at.line, at.col)
        } else {
            at.file
        };
        GraphErrors(
            e.0.into_iter()
                .map(|mut x| {
                    x.message = format!("node `{user}` ({type_name}, at {loc}): {}", x.message);
                    x
                })
                .collect(),
        )
    }

    /// The group loaded for a node type, if it is a group and loaded.
    pub fn group(&self, type_name: &str) -> Option<&GroupDef> {
        self.groups.get(type_name).and_then(|r| r.as_ref().ok())
    }

    /// What the runtime knows about a node type of this graph: a registered type, or a loaded, valid group.
    pub fn node_info<'a>(
        &'a self,
        registry: &'a Registry,
        type_name: &str,
    ) -> Option<&'a NodeInfo> {
        if is_group_type(type_name) {
            self.group(type_name)?.info(registry).ok()
        } else {
            registry.info(type_name)
        }
    }

    /// The spec of param `key` on a node of type `type_name` (for a group: exposed or inner `node.param`).
    pub fn param_spec_of<'a>(
        &'a self,
        registry: &'a Registry,
        type_name: &str,
        key: &str,
    ) -> Option<&'a ParamSpec> {
        if is_group_type(type_name) {
            self.group(type_name)?.param_spec(registry, key)
        } else {
            registry.info(type_name)?.param_spec(key)
        }
    }

    /// Every group file this graph uses, nested ones included.
    pub fn group_files(&self) -> BTreeSet<PathBuf> {
        let mut out = BTreeSet::new();
        for g in self.groups.0.values() {
            if let Ok(def) = g.as_ref() {
                out.insert(def.file.clone());
                out.extend(def.graph.group_files());
            }
        }
        out
    }

    /// Types that can replace node `id` (same port names and types): registered types, and the groups found
    /// from this graph's folder ([`discover_near`]). Sorted, the node's own type excluded.
    pub fn swap_candidates(&self, registry: &Registry, id: &str) -> Vec<String> {
        let found: Vec<(String, NodeInfo)> = discover_near(&self.base_dir)
            .into_iter()
            .filter_map(|(t, _)| Some((t.clone(), load_info(&t, &self.base_dir, registry).ok()?)))
            .collect();
        self.swap_candidates_among(registry, id, found.iter().map(|(t, i)| (t.as_str(), i)))
    }

    /// [`Graph::swap_candidates`] among registered types and the given groups (type name, node type), for a
    /// caller that keeps the groups it found (the editor).
    pub fn swap_candidates_among<'a>(
        &self,
        registry: &Registry,
        id: &str,
        groups: impl IntoIterator<Item = (&'a str, &'a NodeInfo)>,
    ) -> Vec<String> {
        let Some(n) = self.nodes.get(id) else {
            return vec![];
        };
        let Some(sig) = self
            .node_info(registry, &n.type_name)
            .map(NodeInfo::signature)
        else {
            return vec![];
        };
        let mut out: Vec<String> = registry
            .infos()
            .filter(|i| i.signature() == sig)
            .map(|i| i.type_name.to_string())
            .chain(
                groups
                    .into_iter()
                    .filter(|(_, i)| i.signature() == sig)
                    .map(|(t, _)| t.to_string()),
            )
            .collect();
        out.retain(|t| t != &n.type_name);
        out.sort();
        out.dedup();
        out
    }

    /// The ids evaluation gives this graph's nodes, each with whether it is a group: a group node `g`'s members
    /// are `g/x` (`g/h/x` inside a nested group `h`), as [`Graph::flatten`] names them. A group that did not load
    /// contributes only its own id.
    pub fn flat_ids(&self) -> Vec<(String, bool)> {
        let mut out = Vec::new();
        for (id, n) in &self.nodes {
            let is_group = is_group_type(&n.type_name);
            if let Some(def) = self.group(&n.type_name) {
                out.extend(
                    def.graph
                        .flat_ids()
                        .into_iter()
                        .map(|(m, g)| (format!("{id}/{m}"), g)),
                );
            }
            out.push((id.clone(), is_group));
        }
        out
    }

    /// The type a swap of node `id` to `name` means: `name` itself when it is a registered type, a group type
    /// (`group:…`) or the node's own type; else the candidate group ([`Graph::swap_candidates`]) whose file is
    /// named `name` (`zhang` → `group:skeleton/zhang.ron`), preferring the folder of the node's own group.
    pub fn resolve_swap(
        &self,
        registry: &Registry,
        id: &str,
        name: &str,
    ) -> Result<String, String> {
        let Some(n) = self.nodes.get(id) else {
            return Err(format!(
                "no node `{id}`{}",
                crate::graph::suggest(id, self.nodes.keys().map(String::as_str))
            ));
        };
        if registry.info(name).is_some() || is_group_type(name) {
            return Ok(name.to_string());
        }
        let stem = |t: &str| {
            Path::new(t.strip_prefix(GROUP_PREFIX).unwrap_or(t))
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
        };
        let folder = |t: &str| Path::new(t).parent().map(Path::to_path_buf);
        let mut cands: Vec<String> = self.swap_candidates(registry, id);
        cands.push(n.type_name.clone());
        let mut hits: Vec<&String> = cands
            .iter()
            .filter(|t| is_group_type(t) && stem(t).as_deref() == Some(name))
            .collect();
        hits.sort_by_key(|t| folder(t) != folder(&n.type_name));
        match hits.first() {
            Some(t) => Ok((*t).clone()),
            None => Err(format!(
                "`{name}` is no node type and no group with the ports of `{id}` ({}); candidates: {}",
                n.type_name,
                cands.join(", ")
            )),
        }
    }

    /// Whether any node is a group.
    pub fn has_groups(&self) -> bool {
        self.nodes.values().any(|n| is_group_type(&n.type_name))
    }

    /// The graph with every group inlined (see the module doc); the graph must be valid.
    pub fn flatten(&self, registry: &Registry) -> Result<Flat, GraphErrors> {
        let mut out = self.clone();
        let mut groups = BTreeMap::new();
        if self.has_groups() {
            out.nodes.clear();
            out.wires.clear();
            out.layout.clear();
            out.groups = Groups::default();
            out.interface = Interface::default();
            inline(self, "", registry, &mut out, &mut groups)?;
        }
        Ok(Flat { graph: out, groups })
    }

    /// Path params set in this (group) file, made absolute against its folder, so that they keep their meaning
    /// once inlined into a graph elsewhere.
    fn absolutize_paths(&mut self, registry: &Registry) {
        let mut changes = Vec::new();
        for (id, n) in &self.nodes {
            for (k, v) in &n.params {
                let ParamValue::Str(s) = v else { continue };
                let is_path = self
                    .param_spec_of(registry, &n.type_name, k)
                    .is_some_and(|s| {
                        matches!(s.kind, ParamKind::InputPath | ParamKind::OutputPath)
                    });
                if is_path && !s.is_empty() && Path::new(s).is_relative() {
                    let p = self.base_dir.join(s);
                    let p = std::path::absolute(&p).unwrap_or(p);
                    changes.push((id.clone(), k.clone(), p.to_string_lossy().into_owned()));
                }
            }
        }
        for (id, k, s) in changes {
            if let Some(n) = self.nodes.get_mut(&id) {
                n.params.insert(k, ParamValue::Str(s));
            }
        }
    }

    /// Checks of a group's interface against its nodes (the inside itself is checked by `validate_with`).
    pub(crate) fn interface_errors(&self, registry: &Registry) -> Vec<GraphError> {
        let mut errors = Vec::new();
        let iface = &self.interface;
        for (name, gi) in &iface.inputs {
            let at = |msg: String| self.error_at(&["inputs", &format!("\"{name}\"")], msg);
            let mut ty = gi.ty;
            let mut unknown = false;
            for r in &gi.to {
                let Some(n) = self.nodes.get(&r.node) else {
                    errors.push(at(format!(
                        "group input `{name}` → {r}: no node `{}`",
                        r.node
                    )));
                    unknown = true;
                    continue;
                };
                let Some(info) = self.node_info(registry, &n.type_name) else {
                    // Unknown or invalid type: reported at the node.
                    unknown = true;
                    continue;
                };
                let Some(p) = info.input_spec(&r.port) else {
                    errors.push(at(format!(
                        "group input `{name}` → {r}: `{}` ({}) has no input `{}`{}",
                        r.node,
                        n.type_name,
                        r.port,
                        crate::graph::suggest(&r.port, info.inputs.iter().map(|p| p.name))
                    )));
                    continue;
                };
                match ty {
                    Some(t) if t != p.ty => errors.push(at(format!(
                        "group input `{name}`: type mismatch, it is {t} but {r} expects {}",
                        p.ty
                    ))),
                    _ => ty = Some(p.ty),
                }
                if let Some(w) = self.wires.iter().find(|w| &w.to == r) {
                    errors.push(at(format!(
                        "input {r} is fed by the group input `{name}` and by the wire from {}",
                        w.from
                    )));
                }
            }
            if ty.is_none() && !unknown {
                errors.push(at(format!(
                    "group input `{name}` feeds no inner input, so it needs a `type`"
                )));
            }
        }
        for (name, r) in &iface.outputs {
            let at = |msg: String| self.error_at(&["outputs", &format!("\"{name}\"")], msg);
            let Some(n) = self.nodes.get(&r.node) else {
                errors.push(at(format!(
                    "group output `{name}` ← {r}: no node `{}`",
                    r.node
                )));
                continue;
            };
            if let Some(info) = self.node_info(registry, &n.type_name) {
                if info.output_spec(&r.port).is_none() {
                    errors.push(at(format!(
                        "group output `{name}` ← {r}: `{}` ({}) has no output `{}`{}",
                        r.node,
                        n.type_name,
                        r.port,
                        crate::graph::suggest(&r.port, info.outputs.iter().map(|p| p.name))
                    )));
                }
            }
        }
        for (name, r) in &iface.params {
            let at = |msg: String| self.error_at(&["params", &format!("\"{name}\"")], msg);
            let Some(n) = self.nodes.get(&r.node) else {
                errors.push(at(format!(
                    "group param `{name}` → {r}: no node `{}`",
                    r.node
                )));
                continue;
            };
            if self
                .param_spec_of(registry, &n.type_name, &r.port)
                .is_none()
                && self.node_info(registry, &n.type_name).is_some()
            {
                errors.push(at(format!(
                    "group param `{name}` → {r}: `{}` ({}) has no param `{}`",
                    r.node, n.type_name, r.port
                )));
            }
        }
        errors
    }

    /// The inner inputs a group's interface feeds (they count as connected inside).
    pub(crate) fn fed_from_outside(&self) -> BTreeSet<(String, String)> {
        self.interface
            .inputs
            .values()
            .flat_map(|gi| gi.to.iter().map(|r| (r.node.clone(), r.port.clone())))
            .collect()
    }
}

/// A graph with its groups inlined, and where each group's members and outputs went.
#[derive(Clone, Debug)]
pub struct Flat {
    pub graph: Graph,
    /// Flat id of each group node (`g`, `g/h` for a group inside `g`) → what became of it.
    pub groups: BTreeMap<String, FlatGroup>,
}

/// One inlined group node.
#[derive(Clone, Debug)]
pub struct FlatGroup {
    pub type_name: String,
    /// Its inner nodes (flat ids, nested groups' members included).
    pub members: Vec<String>,
    /// Each group output → the flat port that produces it.
    pub outputs: BTreeMap<String, PortRef>,
}

#[derive(Default)]
struct LocalPorts {
    inputs: BTreeMap<String, Vec<PortRef>>,
    outputs: BTreeMap<String, PortRef>,
}

fn flat_ref(prefix: &str, r: &PortRef) -> PortRef {
    PortRef {
        node: format!("{prefix}{}", r.node),
        port: r.port.clone(),
    }
}

fn resolve_in(local: &BTreeMap<String, LocalPorts>, prefix: &str, r: &PortRef) -> Vec<PortRef> {
    match local.get(&r.node) {
        Some(p) => p.inputs.get(&r.port).cloned().unwrap_or_default(),
        None => vec![flat_ref(prefix, r)],
    }
}

fn resolve_out(local: &BTreeMap<String, LocalPorts>, prefix: &str, r: &PortRef) -> Option<PortRef> {
    match local.get(&r.node) {
        Some(p) => p.outputs.get(&r.port).cloned(),
        None => Some(flat_ref(prefix, r)),
    }
}

fn inline(
    g: &Graph,
    prefix: &str,
    registry: &Registry,
    out: &mut Graph,
    groups: &mut BTreeMap<String, FlatGroup>,
) -> Result<BTreeMap<String, LocalPorts>, GraphErrors> {
    let mut local: BTreeMap<String, LocalPorts> = BTreeMap::new();
    for (id, decl) in &g.nodes {
        let fid = format!("{prefix}{id}");
        if !is_group_type(&decl.type_name) {
            out.nodes.insert(fid, decl.clone());
            continue;
        }
        let def = match g.groups.get(&decl.type_name) {
            Some(Ok(def)) => def,
            Some(Err(e)) => return Err(e.clone()),
            None => {
                return Err(GraphErrors(vec![g.error_at(
                    &["nodes", &format!("\"{id}\"")],
                    format!("node `{id}` ({}): group not loaded", decl.type_name),
                )]))
            }
        };
        let mut inner = def.graph.clone();
        inner.absolutize_paths(registry);
        for (k, v) in &decl.params {
            if let Some((n, p)) = def.target_of(k) {
                if let Some(nd) = inner.nodes.get_mut(&n) {
                    nd.params.insert(p, v.clone());
                }
            }
        }
        let before: BTreeSet<String> = out.nodes.keys().cloned().collect();
        let sub_prefix = format!("{fid}/");
        let sub = inline(&inner, &sub_prefix, registry, out, groups)?;
        let mut ports = LocalPorts::default();
        for (name, gi) in &inner.interface.inputs {
            let v = gi
                .to
                .iter()
                .flat_map(|r| resolve_in(&sub, &sub_prefix, r))
                .collect();
            ports.inputs.insert(name.clone(), v);
        }
        for (name, r) in &inner.interface.outputs {
            if let Some(f) = resolve_out(&sub, &sub_prefix, r) {
                ports.outputs.insert(name.clone(), f);
            }
        }
        let members = out
            .nodes
            .keys()
            .filter(|k| !before.contains(*k))
            .cloned()
            .collect();
        groups.insert(
            fid,
            FlatGroup {
                type_name: decl.type_name.clone(),
                members,
                outputs: ports.outputs.clone(),
            },
        );
        local.insert(id.clone(), ports);
    }
    for w in &g.wires {
        let Some(from) = resolve_out(&local, prefix, &w.from) else {
            continue;
        };
        for to in resolve_in(&local, prefix, &w.to) {
            out.wires.push(Wire {
                from: from.clone(),
                to,
            });
        }
    }
    Ok(local)
}

/// Validate a group's inside and build the node type it presents.
fn build_info(def: &GroupDef, registry: &Registry) -> Result<NodeInfo, GraphErrors> {
    let g = &def.graph;
    let mut errors = g.validate_with(registry, &g.fed_from_outside());
    errors.extend(g.interface_errors(registry));
    if !errors.is_empty() {
        errors.sort_by_key(|e| (e.line, e.col));
        return Err(GraphErrors(errors));
    }
    let doc = if g.interface.doc.is_empty() {
        format!("group {}", def.file.display())
    } else {
        g.interface.doc.clone()
    };
    let mut info = NodeInfo::new(intern(&def.type_name), 0, GROUP_CATEGORY, intern(&doc));
    for (name, gi) in &g.interface.inputs {
        let specs: Vec<&PortSpec> = gi
            .to
            .iter()
            .filter_map(|r| {
                let n = g.nodes.get(&r.node)?;
                g.node_info(registry, &n.type_name)?.input_spec(&r.port)
            })
            .collect();
        let Some(ty) = gi.ty.or_else(|| specs.first().map(|s| s.ty)) else {
            continue;
        };
        let doc = if gi.doc.is_empty() {
            specs.first().map_or("", |s| s.doc)
        } else {
            intern(&gi.doc)
        };
        info.inputs.push(PortSpec {
            name: intern(name),
            ty,
            optional: gi
                .optional
                .unwrap_or_else(|| specs.iter().all(|s| s.optional)),
            doc,
        });
    }
    for (name, r) in &g.interface.outputs {
        let Some(spec) = g
            .nodes
            .get(&r.node)
            .and_then(|n| g.node_info(registry, &n.type_name))
            .and_then(|i| i.output_spec(&r.port))
        else {
            continue;
        };
        info.outputs.push(PortSpec {
            name: intern(name),
            ty: spec.ty,
            optional: false,
            doc: spec.doc,
        });
    }
    for (name, r) in &g.interface.params {
        let Some(n) = g.nodes.get(&r.node) else {
            continue;
        };
        let Some(spec) = g.param_spec_of(registry, &n.type_name, &r.port) else {
            continue;
        };
        let mut spec = spec.clone();
        spec.name = intern(name);
        if let Some(v) = n.params.get(&r.port) {
            spec.default = v.clone();
        }
        info.params.push(spec);
    }
    Ok(info)
}

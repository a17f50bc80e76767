//! The graph model and its RON file format.
//!
//! ```ron
//! // Comments are allowed.
//! (
//!     version: 1,
//!     nodes: {
//!         "a": (type: "Constant", params: { "value": 2.0 }),
//!         "sum": (type: "Add"),
//!     },
//!     wires: [ ("a.out", "sum.a") ],
//!     // Editor positions; evaluation ignores them and they never change a cache key.
//!     layout: { "a": (0.0, 0.0), "sum": (200.0, 0.0) },
//! )
//! ```
//!
//! Nodes are keyed by a string id and list only the params that differ from their defaults. Relative paths in
//! a graph resolve against the graph file's folder; paths set on the command line resolve against the working
//! directory. Loading validates everything and reports each problem with `file:line:col`.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::group::{is_group_type, GroupInput, Groups, Interface};
use crate::params::{ParamKind, ParamValue};
use crate::port::PortType;
use crate::registry::Registry;

/// The graph-file format version this runtime reads and writes.
pub const GRAPH_VERSION: u32 = 1;

/// A reference to a node's port: `"node.port"`.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct PortRef {
    pub node: String,
    pub port: String,
}

impl PortRef {
    pub fn parse(s: &str) -> Option<PortRef> {
        let (node, port) = s.rsplit_once('.')?;
        (!node.is_empty() && !port.is_empty()).then(|| PortRef {
            node: node.to_string(),
            port: port.to_string(),
        })
    }
}

impl fmt::Display for PortRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{}", self.node, self.port)
    }
}

/// A wire from an output port to an input port.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Wire {
    pub from: PortRef,
    pub to: PortRef,
}

/// One node instance.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeDecl {
    pub type_name: String,
    /// Params that differ from the defaults.
    pub params: BTreeMap<String, ParamValue>,
    /// Bypassed: the node passes its first input of the same type through to each output.
    pub bypass: bool,
}

/// A graph document.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Graph {
    pub nodes: BTreeMap<String, NodeDecl>,
    pub wires: Vec<Wire>,
    /// Editor positions (ignored by evaluation).
    pub layout: BTreeMap<String, [f32; 2]>,
    /// Folder against which relative paths in the graph resolve.
    pub base_dir: PathBuf,
    /// The file it was loaded from, if any (for messages).
    pub file: Option<PathBuf>,
    /// The source text, for locating errors.
    source: Option<String>,
    /// Its interface, when the graph is a group (see [`crate::group`]).
    pub interface: Interface,
    /// The groups its nodes use, loaded ([`Graph::refresh_groups`]).
    pub(crate) groups: Groups,
}

/// A problem found while loading or validating a graph.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GraphError {
    pub file: String,
    pub line: usize,
    pub col: usize,
    pub message: String,
}

impl fmt::Display for GraphError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line > 0 {
            write!(
                f,
                "{}:{}:{}: {}",
                self.file, self.line, self.col, self.message
            )
        } else {
            write!(f, "{}: {}", self.file, self.message)
        }
    }
}

/// All problems found in a graph.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GraphErrors(pub Vec<GraphError>);

impl fmt::Display for GraphErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for GraphErrors {}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct FileNode {
    #[serde(rename = "type")]
    type_name: String,
    #[serde(
        default,
        skip_serializing_if = "BTreeMap::is_empty",
        deserialize_with = "unique_map"
    )]
    params: BTreeMap<String, RawParam>,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    bypass: bool,
}

#[derive(Serialize, Clone, Debug)]
#[serde(untagged)]
enum RawParam {
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
}

impl<'de> Deserialize<'de> for RawParam {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visit;
        impl serde::de::Visitor<'_> for Visit {
            type Value = RawParam;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a param value: true/false, a number or a \"string\"")
            }
            fn visit_bool<E>(self, b: bool) -> Result<RawParam, E> {
                Ok(RawParam::Bool(b))
            }
            fn visit_i64<E>(self, i: i64) -> Result<RawParam, E> {
                Ok(RawParam::Int(i))
            }
            fn visit_u64<E: serde::de::Error>(self, u: u64) -> Result<RawParam, E> {
                i64::try_from(u)
                    .map(RawParam::Int)
                    .map_err(|_| E::custom(format!("integer {u} is too large")))
            }
            fn visit_f64<E>(self, x: f64) -> Result<RawParam, E> {
                Ok(RawParam::Float(x))
            }
            fn visit_str<E>(self, s: &str) -> Result<RawParam, E> {
                Ok(RawParam::Str(s.to_string()))
            }
            fn visit_string<E>(self, s: String) -> Result<RawParam, E> {
                Ok(RawParam::Str(s))
            }
        }
        d.deserialize_any(Visit)
    }
}

/// A group input in the file: one inner port, a list, or the full form with a type.
#[derive(Deserialize, Serialize)]
#[serde(untagged)]
enum FileGroupInput {
    One(String),
    Many(Vec<String>),
    Full(FileGroupPort),
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct FileGroupPort {
    #[serde(default)]
    to: Vec<String>,
    #[serde(rename = "type", default, skip_serializing_if = "Option::is_none")]
    ty: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    optional: Option<bool>,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    doc: String,
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct FileGraph {
    version: u32,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    doc: String,
    #[serde(
        default,
        skip_serializing_if = "BTreeMap::is_empty",
        deserialize_with = "unique_map"
    )]
    inputs: BTreeMap<String, FileGroupInput>,
    #[serde(
        default,
        skip_serializing_if = "BTreeMap::is_empty",
        deserialize_with = "unique_map"
    )]
    outputs: BTreeMap<String, String>,
    #[serde(
        default,
        skip_serializing_if = "BTreeMap::is_empty",
        deserialize_with = "unique_map"
    )]
    params: BTreeMap<String, String>,
    #[serde(default)]
    #[serde(deserialize_with = "unique_map")]
    nodes: BTreeMap<String, FileNode>,
    #[serde(default)]
    wires: Vec<(String, String)>,
    #[serde(
        default,
        skip_serializing_if = "BTreeMap::is_empty",
        deserialize_with = "unique_map"
    )]
    layout: BTreeMap<String, (f32, f32)>,
}

/// A map whose keys must be unique: a duplicate node id, param or layout key is an error (located by RON at the
/// duplicate), never "the last one wins".
fn unique_map<'de, D, V>(d: D) -> Result<BTreeMap<String, V>, D::Error>
where
    D: serde::Deserializer<'de>,
    V: Deserialize<'de>,
{
    struct Visit<V>(std::marker::PhantomData<V>);
    impl<'de, V: Deserialize<'de>> serde::de::Visitor<'de> for Visit<V> {
        type Value = BTreeMap<String, V>;
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("a map with unique keys")
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(
            self,
            mut m: A,
        ) -> Result<Self::Value, A::Error> {
            let mut out = BTreeMap::new();
            while let Some(k) = m.next_key::<String>()? {
                if out.contains_key(&k) {
                    return Err(serde::de::Error::custom(format!(
                        "duplicate key {k:?} (each node id and param may appear once)"
                    )));
                }
                let v = m.next_value()?;
                out.insert(k, v);
            }
            Ok(out)
        }
    }
    d.deserialize_map(Visit(std::marker::PhantomData))
}

impl Graph {
    /// An empty graph whose relative paths resolve against `base_dir`.
    pub fn new(base_dir: impl Into<PathBuf>) -> Self {
        Graph {
            base_dir: base_dir.into(),
            ..Default::default()
        }
    }

    /// Read and parse a graph file (syntax and structure only; see [`Graph::validate`]).
    pub fn load(path: &Path) -> Result<Graph, GraphErrors> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            GraphErrors(vec![GraphError {
                file: path.display().to_string(),
                line: 0,
                col: 0,
                message: e.to_string(),
            }])
        })?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let base = if base.as_os_str().is_empty() {
            PathBuf::from(".")
        } else {
            base
        };
        Graph::parse(&text, Some(path), base)
    }

    /// Parse graph text, and load the groups its nodes use (see [`crate::group`]; their problems are reported
    /// by [`Graph::validate`]).
    pub fn parse(text: &str, file: Option<&Path>, base_dir: PathBuf) -> Result<Graph, GraphErrors> {
        let stack: Vec<PathBuf> = file
            .and_then(|f| std::fs::canonicalize(f).ok())
            .into_iter()
            .collect();
        Graph::parse_nested(text, file, base_dir, &stack)
    }

    /// [`Graph::parse`] inside the group files `stack` (outermost first), to catch a group that contains itself.
    pub(crate) fn parse_nested(
        text: &str,
        file: Option<&Path>,
        base_dir: PathBuf,
        stack: &[PathBuf],
    ) -> Result<Graph, GraphErrors> {
        let fname = file.map_or_else(|| "<graph>".to_string(), |f| f.display().to_string());
        let fg: FileGraph = ron::Options::default().from_str(text).map_err(|e| {
            let (line, col) = (e.span.start.line, e.span.start.col);
            GraphErrors(vec![GraphError {
                file: fname.clone(),
                line,
                col,
                message: format!("syntax: {}", e.code),
            }])
        })?;
        let mut errors = Vec::new();
        let mut g = Graph {
            base_dir,
            file: file.map(Path::to_path_buf),
            source: Some(text.to_string()),
            ..Default::default()
        };
        if fg.version != GRAPH_VERSION {
            errors.push(g.error_at(
                &["version"],
                format!(
                    "graph version {} is not supported (expected {GRAPH_VERSION})",
                    fg.version
                ),
            ));
        }
        for (id, n) in fg.nodes {
            let params = n
                .params
                .into_iter()
                .map(|(k, v)| {
                    let v = match v {
                        RawParam::Bool(b) => ParamValue::Bool(b),
                        RawParam::Int(i) => ParamValue::Int(i),
                        RawParam::Float(x) => ParamValue::Float(x),
                        RawParam::Str(s) => ParamValue::Str(s),
                    };
                    (k, v)
                })
                .collect();
            g.nodes.insert(
                id,
                NodeDecl {
                    type_name: n.type_name,
                    params,
                    bypass: n.bypass,
                },
            );
        }
        for (from, to) in fg.wires {
            match (PortRef::parse(&from), PortRef::parse(&to)) {
                (Some(f), Some(t)) => g.wires.push(Wire { from: f, to: t }),
                (None, _) => errors.push(g.error_at(
                    &["wires", &format!("\"{from}\"")],
                    format!("wire source {from:?} is not of the form \"node.port\""),
                )),
                (_, None) => errors.push(g.error_at(
                    &["wires", &format!("\"{to}\"")],
                    format!("wire target {to:?} is not of the form \"node.port\""),
                )),
            }
        }
        g.layout = fg
            .layout
            .into_iter()
            .map(|(k, (x, y))| (k, [x, y]))
            .collect();
        g.interface.doc = fg.doc;
        for (name, fi) in fg.inputs {
            let (to, ty, optional, doc) = match fi {
                FileGroupInput::One(s) => (vec![s], None, None, String::new()),
                FileGroupInput::Many(v) => (v, None, None, String::new()),
                FileGroupInput::Full(p) => (p.to, p.ty, p.optional, p.doc),
            };
            let ty = match ty {
                None => None,
                Some(t) => match PortType::ALL.iter().find(|p| p.name() == t) {
                    Some(p) => Some(*p),
                    None => {
                        errors.push(g.error_at(
                            &["inputs", &format!("\"{name}\"")],
                            format!(
                                "group input `{name}`: unknown port type `{t}`{}",
                                suggest(&t, PortType::ALL.iter().map(|p| p.name()))
                            ),
                        ));
                        None
                    }
                },
            };
            let mut refs = Vec::new();
            for r in to {
                match PortRef::parse(&r) {
                    Some(p) => refs.push(p),
                    None => errors.push(g.error_at(
                        &["inputs", &format!("\"{name}\"")],
                        format!("group input `{name}`: {r:?} is not of the form \"node.port\""),
                    )),
                }
            }
            g.interface.inputs.insert(
                name,
                GroupInput {
                    to: refs,
                    ty,
                    optional,
                    doc,
                },
            );
        }
        for (section, map) in [("outputs", fg.outputs), ("params", fg.params)] {
            for (name, r) in map {
                match PortRef::parse(&r) {
                    Some(p) if section == "outputs" => {
                        g.interface.outputs.insert(name, p);
                    }
                    Some(p) => {
                        g.interface.params.insert(name, p);
                    }
                    None => errors.push(g.error_at(
                        &[section, &format!("\"{name}\"")],
                        format!(
                            "group {} `{name}`: {r:?} is not of the form \"node.{}\"",
                            &section[..section.len() - 1],
                            if section == "outputs" {
                                "port"
                            } else {
                                "param"
                            }
                        ),
                    )),
                }
            }
        }
        g.resolve_groups(stack);
        if errors.is_empty() {
            Ok(g)
        } else {
            Err(GraphErrors(errors))
        }
    }

    /// Load and validate.
    pub fn load_valid(path: &Path, registry: &Registry) -> Result<Graph, GraphErrors> {
        let g = Graph::load(path)?;
        g.validate(registry)?;
        Ok(g)
    }

    /// Serialise to RON (params that equal their defaults are dropped; layout last).
    pub fn to_ron(&self, registry: &Registry) -> String {
        let nodes = self
            .nodes
            .iter()
            .map(|(id, n)| {
                let exposed = self.node_info(registry, &n.type_name);
                let params = n
                    .params
                    .iter()
                    .filter(|(k, v)| {
                        // A group's inner `node.param` has no default of its own here: always written.
                        exposed
                            .and_then(|i| i.param_spec(k))
                            .is_none_or(|s| &s.default != *v)
                    })
                    .map(|(k, v)| {
                        let raw = match v {
                            ParamValue::Bool(b) => RawParam::Bool(*b),
                            ParamValue::Int(i) => RawParam::Int(*i),
                            ParamValue::Float(x) => RawParam::Float(*x),
                            ParamValue::Str(s) => RawParam::Str(s.clone()),
                        };
                        (k.clone(), raw)
                    })
                    .collect();
                (
                    id.clone(),
                    FileNode {
                        type_name: n.type_name.clone(),
                        params,
                        bypass: n.bypass,
                    },
                )
            })
            .collect();
        let iface = &self.interface;
        let fg = FileGraph {
            version: GRAPH_VERSION,
            doc: iface.doc.clone(),
            inputs: iface
                .inputs
                .iter()
                .map(|(k, gi)| {
                    let to: Vec<String> = gi.to.iter().map(PortRef::to_string).collect();
                    let v = if gi.ty.is_none() && gi.optional.is_none() && gi.doc.is_empty() {
                        FileGroupInput::Many(to)
                    } else {
                        FileGroupInput::Full(FileGroupPort {
                            to,
                            ty: gi.ty.map(|t| t.name().to_string()),
                            optional: gi.optional,
                            doc: gi.doc.clone(),
                        })
                    };
                    (k.clone(), v)
                })
                .collect(),
            outputs: iface
                .outputs
                .iter()
                .map(|(k, r)| (k.clone(), r.to_string()))
                .collect(),
            params: iface
                .params
                .iter()
                .map(|(k, r)| (k.clone(), r.to_string()))
                .collect(),
            nodes,
            wires: self
                .wires
                .iter()
                .map(|w| (w.from.to_string(), w.to.to_string()))
                .collect(),
            layout: self
                .layout
                .iter()
                .map(|(k, p)| (k.clone(), (p[0], p[1])))
                .collect(),
        };
        let cfg = ron::ser::PrettyConfig::new().struct_names(false);
        ron::ser::to_string_pretty(&fg, cfg).unwrap_or_default()
    }

    fn file_name(&self) -> String {
        self.file
            .as_ref()
            .map_or_else(|| "<graph>".to_string(), |f| f.display().to_string())
    }

    /// An error located at the first occurrence of `needles[last]` after the previous needles, in order.
    pub(crate) fn error_at(&self, needles: &[&str], message: String) -> GraphError {
        let (line, col) = self
            .source
            .as_deref()
            .map_or((0, 0), |s| locate(s, needles));
        GraphError {
            file: self.file_name(),
            line,
            col,
            message,
        }
    }

    /// Check the graph against the registry: node types, params, ports, wire types, required inputs, cycles.
    pub fn validate(&self, registry: &Registry) -> Result<(), GraphErrors> {
        let mut errors = self.validate_with(registry, &BTreeSet::new());
        if errors.is_empty() {
            Ok(())
        } else {
            errors.sort_by_key(|e| (e.line, e.col));
            Err(GraphErrors(errors))
        }
    }

    /// Problems of a group node's type: its file could not be loaded, or its inside is invalid. `None` when the
    /// node is no group or a valid one.
    fn group_errors(
        &self,
        registry: &Registry,
        id: &str,
        type_name: &str,
    ) -> Option<Vec<GraphError>> {
        if !is_group_type(type_name) {
            return None;
        }
        match self.groups.get(type_name) {
            None => Some(vec![self.error_at(
                &["nodes", &format!("\"{id}\"")],
                format!("node `{id}` ({type_name}): group not loaded (internal: refresh_groups was not called)"),
            )]),
            // Located at the first node that uses the group: reported there only.
            Some(Err(e)) => Some(
                if self.nodes.iter().find(|(_, n)| n.type_name == type_name).map(|(k, _)| k.as_str())
                    == Some(id)
                {
                    e.0.clone()
                } else {
                    vec![]
                },
            ),
            Some(Ok(def)) => match def.info(registry) {
                Ok(_) => None,
                Err(e) => Some(self.within(id, type_name, e.clone()).0),
            },
        }
    }

    /// [`Graph::validate`]'s checks; `external` lists inner inputs fed from outside (a group's inputs).
    pub(crate) fn validate_with(
        &self,
        registry: &Registry,
        external: &BTreeSet<(String, String)>,
    ) -> Vec<GraphError> {
        let mut errors = Vec::new();
        for (id, n) in &self.nodes {
            let node_key = format!("\"{id}\"");
            if id.contains('/') || id.contains('.') {
                errors.push(self.error_at(
                    &["nodes", &node_key],
                    format!(
                        "node `{id}`: a node id cannot contain `/` (the members of a group are `group/node`) or `.` \
                         (wires are `node.port`)"
                    ),
                ));
            }
            if let Some(e) = self.group_errors(registry, id, &n.type_name) {
                errors.extend(e);
                continue;
            }
            if n.bypass && is_group_type(&n.type_name) {
                errors.push(self.error_at(
                    &["nodes", &node_key],
                    format!(
                        "node `{id}` ({}): a group cannot be bypassed (bypass the nodes inside it)",
                        n.type_name
                    ),
                ));
            }
            let Some(info) = self.node_info(registry, &n.type_name) else {
                let hint = suggest(&n.type_name, registry.type_names().iter().copied());
                errors.push(self.error_at(
                    &["nodes", &node_key, &format!("\"{}\"", n.type_name)],
                    format!("node `{id}`: unknown node type `{}`{hint}", n.type_name),
                ));
                continue;
            };
            for (k, v) in &n.params {
                match self.param_spec_of(registry, &n.type_name, k) {
                    None => {
                        let hint = suggest(k, info.params.iter().map(|p| p.name));
                        errors.push(self.error_at(
                            &["nodes", &node_key, &format!("\"{k}\"")],
                            format!("node `{id}` ({}): unknown param `{k}`{hint}", n.type_name),
                        ));
                    }
                    Some(spec) => {
                        if let Err(e) = spec.check(v.clone()) {
                            errors.push(self.error_at(
                                &["nodes", &node_key, &format!("\"{k}\"")],
                                format!("node `{id}` ({}): param `{k}`: {e}", n.type_name),
                            ));
                        }
                    }
                }
            }
        }
        let mut connected: BTreeMap<(&str, &str), usize> = BTreeMap::new();
        for (wi, w) in self.wires.iter().enumerate() {
            let at =
                |port: &PortRef| self.error_at(&["wires", &format!("\"{port}\"")], String::new());
            let mut err = |port: &PortRef, msg: String| {
                let mut e = at(port);
                e.message = msg;
                errors.push(e);
            };
            let from_info = self
                .nodes
                .get(&w.from.node)
                .and_then(|n| self.node_info(registry, &n.type_name));
            let to_info = self
                .nodes
                .get(&w.to.node)
                .and_then(|n| self.node_info(registry, &n.type_name));
            if !self.nodes.contains_key(&w.from.node) {
                err(
                    &w.from,
                    format!("wire {} → {}: no node `{}`", w.from, w.to, w.from.node),
                );
                continue;
            }
            if !self.nodes.contains_key(&w.to.node) {
                err(
                    &w.to,
                    format!("wire {} → {}: no node `{}`", w.from, w.to, w.to.node),
                );
                continue;
            }
            let Some(ti) = to_info else {
                continue;
            };
            let Some(fi) = from_info else {
                // The source's type is unknown or invalid (reported there): the input still counts as connected.
                if ti.input_spec(&w.to.port).is_some() {
                    connected.insert((&w.to.node, &w.to.port), wi);
                }
                continue;
            };
            let Some(inp) = ti.input_spec(&w.to.port) else {
                let hint = suggest(&w.to.port, ti.inputs.iter().map(|p| p.name));
                err(
                    &w.to,
                    format!(
                        "wire {} → {}: `{}` ({}) has no input `{}`{hint}",
                        w.from, w.to, w.to.node, ti.type_name, w.to.port
                    ),
                );
                continue;
            };
            if let Some(prev) = connected.insert((&w.to.node, &w.to.port), wi) {
                let p = &self.wires[prev];
                err(
                    &w.to,
                    format!(
                        "input {} has two wires (from {} and {})",
                        w.to, p.from, w.from
                    ),
                );
            }
            let Some(out) = fi.output_spec(&w.from.port) else {
                let hint = suggest(&w.from.port, fi.outputs.iter().map(|p| p.name));
                err(
                    &w.from,
                    format!(
                        "wire {} → {}: `{}` ({}) has no output `{}`{hint}",
                        w.from, w.to, w.from.node, fi.type_name, w.from.port
                    ),
                );
                continue;
            };
            if out.ty != inp.ty {
                err(
                    &w.to,
                    format!(
                        "wire {} → {}: type mismatch, {} carries {} but {} expects {}{}",
                        w.from,
                        w.to,
                        w.from,
                        out.ty,
                        w.to,
                        inp.ty,
                        self.across_boundary(&w.to)
                    ),
                );
            }
            if external.contains(&(w.to.node.clone(), w.to.port.clone())) {
                err(
                    &w.to,
                    format!(
                        "input {} has a wire (from {}) and is also fed by a group input",
                        w.to, w.from
                    ),
                );
            }
        }
        for (id, n) in &self.nodes {
            let Some(info) = self.node_info(registry, &n.type_name) else {
                continue;
            };
            for p in &info.inputs {
                if !p.optional
                    && !connected.contains_key(&(id.as_str(), p.name))
                    && !external.contains(&(id.clone(), p.name.to_string()))
                {
                    errors.push(self.error_at(
                        &["nodes", &format!("\"{id}\"")],
                        format!(
                            "node `{id}` ({}): required input `{}` ({}) is not connected",
                            n.type_name, p.name, p.ty
                        ),
                    ));
                }
            }
        }
        errors.extend(self.check_output_paths(registry));
        if let Err(cycle) = self.topological_order() {
            let first = cycle.first().cloned().unwrap_or_default();
            errors.push(self.error_at(
                &["nodes", &format!("\"{first}\"")],
                format!("cycle through nodes {}", cycle.join(" → ")),
            ));
        }
        errors
    }

    /// For an input of a group node: which inner inputs it feeds, for messages.
    fn across_boundary(&self, to: &PortRef) -> String {
        let Some(def) = self
            .nodes
            .get(&to.node)
            .and_then(|n| self.group(&n.type_name))
        else {
            return String::new();
        };
        let Some(gi) = def.graph.interface.inputs.get(&to.port) else {
            return String::new();
        };
        let inner: Vec<String> = gi.to.iter().map(PortRef::to_string).collect();
        let at = def
            .graph
            .error_at(&["inputs", &format!("\"{}\"", to.port)], String::new());
        format!(
            " (the group input `{}` feeds {} in {}:{}:{})",
            to.port,
            inner.join(", "),
            at.file,
            at.line,
            at.col
        )
    }

    /// Output paths that would destroy something: the graph file itself, an input of the graph (or a file inside
    /// an input folder), or another output. Each is an error naming both nodes and params.
    fn check_output_paths(&self, registry: &Registry) -> Vec<GraphError> {
        let mut inputs: Vec<(&str, &str, PathBuf)> = Vec::new();
        let mut outputs: Vec<(&str, &str, PathBuf)> = Vec::new();
        for (id, n) in &self.nodes {
            let Some(info) = self.node_info(registry, &n.type_name) else {
                continue;
            };
            for spec in &info.params {
                let v = n.params.get(spec.name).unwrap_or(&spec.default);
                let ParamValue::Str(s) = v else { continue };
                if s.is_empty() {
                    continue;
                }
                let p = normalised(&self.resolve_path(s));
                match spec.kind {
                    ParamKind::InputPath => inputs.push((id, spec.name, p)),
                    ParamKind::OutputPath => outputs.push((id, spec.name, p)),
                    _ => {}
                }
            }
        }
        let graph_file = self.file.as_deref().map(normalised);
        let mut errors = Vec::new();
        for (i, (id, param, out)) in outputs.iter().enumerate() {
            let at = |msg: String| {
                self.error_at(
                    &["nodes", &format!("\"{id}\""), &format!("\"{param}\"")],
                    format!("node `{id}`: param `{param}`: {msg}"),
                )
            };
            if graph_file.as_ref() == Some(out) {
                errors.push(at(format!(
                    "output {} is the graph file itself; choose another path",
                    out.display()
                )));
            }
            for (in_id, in_param, inp) in &inputs {
                if out == inp {
                    errors.push(at(format!(
                        "output {} is also the input of node `{in_id}` (param `{in_param}`); writing it \
                         would destroy that input",
                        out.display()
                    )));
                } else if out.starts_with(inp) && inp.is_dir() {
                    errors.push(at(format!(
                        "output {} is inside the input folder of node `{in_id}` (param `{in_param}`, {}); \
                         writing it would change that input",
                        out.display(),
                        inp.display()
                    )));
                }
            }
            for (o_id, o_param, other) in &outputs[..i] {
                if out == other {
                    errors.push(at(format!(
                        "output {} is also written by node `{o_id}` (param `{o_param}`); give each output \
                         its own path",
                        out.display()
                    )));
                }
            }
        }
        errors
    }

    /// Node ids in dependency order, or the nodes on a cycle.
    pub fn topological_order(&self) -> Result<Vec<String>, Vec<String>> {
        let mut indeg: BTreeMap<&str, usize> = self.nodes.keys().map(|k| (k.as_str(), 0)).collect();
        let mut out: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
        for w in &self.wires {
            if self.nodes.contains_key(&w.from.node) && self.nodes.contains_key(&w.to.node) {
                *indeg.entry(&w.to.node).or_default() += 1;
                out.entry(&w.from.node).or_default().push(&w.to.node);
            }
        }
        let mut queue: VecDeque<&str> = indeg
            .iter()
            .filter(|(_, d)| **d == 0)
            .map(|(k, _)| *k)
            .collect();
        let mut order = Vec::new();
        while let Some(n) = queue.pop_front() {
            order.push(n.to_string());
            for m in out.get(n).into_iter().flatten() {
                if let Some(d) = indeg.get_mut(m) {
                    *d -= 1;
                    if *d == 0 {
                        queue.push_back(m);
                    }
                }
            }
        }
        if order.len() == self.nodes.len() {
            Ok(order)
        } else {
            let done: BTreeSet<&str> = order.iter().map(String::as_str).collect();
            Err(self
                .nodes
                .keys()
                .filter(|k| !done.contains(k.as_str()))
                .cloned()
                .collect())
        }
    }

    /// Nodes none of whose outputs are wired anywhere (the default evaluation targets).
    pub fn sinks(&self) -> Vec<String> {
        let used: BTreeSet<&str> = self.wires.iter().map(|w| w.from.node.as_str()).collect();
        self.nodes
            .keys()
            .filter(|k| !used.contains(k.as_str()))
            .cloned()
            .collect()
    }

    /// Set a param from a command-line string, parsed by the param's type. Relative paths resolve against
    /// `cwd`. `ID.type=TYPE` swaps the node's type (keeping the params the new type has); on a group node, a
    /// param is an exposed one or any inner `node.param`, also written `ID/node.param`.
    pub fn set_param_cli(
        &mut self,
        registry: &Registry,
        assignment: &str,
        cwd: &Path,
    ) -> Result<(), String> {
        let (lhs, value) = assignment
            .split_once('=')
            .ok_or_else(|| format!("--set {assignment:?}: expected ID.PARAM=VALUE"))?;
        let (id, param) = match lhs.split_once('/') {
            // `group/node.param` is the group node's param `node.param`.
            Some((g, rest)) if rest.contains('.') => (g.to_string(), rest.replace('/', ".")),
            _ => {
                let (id, param) = lhs
                    .split_once('.')
                    .ok_or_else(|| format!("--set {assignment:?}: expected ID.PARAM=VALUE"))?;
                (id.to_string(), param.to_string())
            }
        };
        let id = id.as_str();
        let param = param.as_str();
        let Some(node) = self.nodes.get(id) else {
            return Err(format!(
                "--set {lhs}: no node `{id}`{}",
                suggest(id, self.nodes.keys().map(String::as_str))
            ));
        };
        let type_name = node.type_name.clone();
        let info = self
            .node_info(registry, &type_name)
            .ok_or_else(|| format!("--set {lhs}: unknown or invalid node type `{type_name}`"))?;
        if param == "type" && info.param_spec("type").is_none() {
            return self
                .set_type(registry, id, value)
                .map_err(|e| format!("--set {lhs}={value}: {e}"));
        }
        let spec = self
            .param_spec_of(registry, &type_name, param)
            .ok_or_else(|| {
                format!(
                    "--set {lhs}: node `{id}` ({}) has no param `{param}`{}",
                    info.type_name,
                    suggest(param, info.params.iter().map(|p| p.name))
                )
            })?;
        let mut v = spec
            .parse_cli(value)
            .map_err(|e| format!("--set {lhs}: {e}"))?;
        if matches!(spec.kind, ParamKind::InputPath | ParamKind::OutputPath) {
            if let ParamValue::Str(s) = &v {
                let p = Path::new(s);
                if p.is_relative() && !s.is_empty() {
                    v = ParamValue::Str(cwd.join(p).to_string_lossy().into_owned());
                }
            }
        }
        if let Some(node) = self.nodes.get_mut(id) {
            node.params.insert(param.to_string(), v);
        }
        Ok(())
    }

    /// Swap node `id` to `type_name` (a registered type or a group), keeping the params the new type has (and
    /// dropping `bypass` for a group, which cannot be bypassed). On error the node is left as it was.
    pub fn set_type(
        &mut self,
        registry: &Registry,
        id: &str,
        type_name: &str,
    ) -> Result<(), String> {
        let Some(node) = self.nodes.get_mut(id) else {
            return Err(format!("no node `{id}`"));
        };
        let old = std::mem::replace(&mut node.type_name, type_name.to_string());
        self.refresh_groups();
        let known = if is_group_type(type_name) {
            match self.groups.get(type_name) {
                Some(Ok(def)) => def.info(registry).map(|_| ()).map_err(|e| e.to_string()),
                Some(Err(e)) => Err(e.to_string()),
                None => Err("not loaded".into()),
            }
        } else if registry.info(type_name).is_some() {
            Ok(())
        } else {
            Err(format!(
                "unknown node type{}",
                suggest(type_name, registry.type_names().into_iter())
            ))
        };
        if let Err(e) = known {
            if let Some(node) = self.nodes.get_mut(id) {
                node.type_name = old;
            }
            self.refresh_groups();
            return Err(e);
        }
        let keep: BTreeMap<String, ParamValue> = self.nodes[id]
            .params
            .iter()
            .filter(|(k, _)| self.param_spec_of(registry, type_name, k).is_some())
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        if let Some(node) = self.nodes.get_mut(id) {
            node.params = keep;
            node.bypass &= !is_group_type(type_name);
        }
        Ok(())
    }

    /// Resolve a path param against the graph's folder.
    pub fn resolve_path(&self, s: &str) -> PathBuf {
        let p = Path::new(s);
        if p.is_absolute() || s.is_empty() {
            p.to_path_buf()
        } else {
            self.base_dir.join(p)
        }
    }
}

/// An absolute path with `.`/`..` and symbolic links of its existing part resolved (the part that does not exist
/// yet is appended as written), so that two spellings of one file compare equal.
fn normalised(p: &Path) -> PathBuf {
    let abs = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(p)
    };
    // Lexically first (`a/b/../c` → `a/c`), so that the ancestor walk below sees only plain names.
    let mut lex = PathBuf::new();
    for c in abs.components() {
        match c {
            std::path::Component::ParentDir => {
                lex.pop();
            }
            std::path::Component::CurDir => {}
            c => lex.push(c),
        }
    }
    let abs = lex;
    if let Ok(c) = std::fs::canonicalize(&abs) {
        return c;
    }
    // Canonicalise the longest existing ancestor, then append the rest lexically.
    let mut rest = Vec::new();
    let mut cur = abs.as_path();
    while let Some(parent) = cur.parent() {
        if let Some(name) = cur.file_name() {
            rest.push(name.to_os_string());
        }
        if let Ok(c) = std::fs::canonicalize(parent) {
            let mut out = c;
            for r in rest.iter().rev() {
                out.push(r);
            }
            return out;
        }
        cur = parent;
    }
    abs
}

/// 1-based (line, col) of the last needle, each searched after the previous one; (0, 0) if not found.
fn locate(text: &str, needles: &[&str]) -> (usize, usize) {
    let mut pos = 0;
    let mut found = None;
    for n in needles {
        match text[pos..].find(n) {
            Some(i) => {
                found = Some(pos + i);
                pos += i + n.len();
            }
            None => break,
        }
    }
    let Some(at) = found else { return (0, 0) };
    let before = &text[..at];
    let line = before.matches('\n').count() + 1;
    let col = at - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, col)
}

/// `", did you mean `x`?"` for the closest candidate within a small edit distance.
pub fn suggest<'a>(word: &str, candidates: impl Iterator<Item = &'a str>) -> String {
    let best = candidates
        .map(|c| (edit_distance(&word.to_lowercase(), &c.to_lowercase()), c))
        .min_by_key(|(d, _)| *d);
    match best {
        Some((d, c)) if d <= (word.len() / 3).max(2) => format!(", did you mean `{c}`?"),
        _ => String::new(),
    }
}

fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, cb) in b.iter().enumerate() {
            cur[j + 1] = (prev[j] + usize::from(ca != *cb))
                .min(prev[j + 1] + 1)
                .min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locate_and_suggest() {
        let t = "(\n  nodes: {\n    \"a\": (type: \"X\"),\n  },\n)";
        assert_eq!(locate(t, &["nodes", "\"a\"", "\"X\""]), (3, 17));
        assert_eq!(
            suggest("sigmaa", ["sigma", "iterations"].into_iter()),
            ", did you mean `sigma`?"
        );
        assert_eq!(suggest("zzzzzz", ["sigma"].into_iter()), "");
    }
}

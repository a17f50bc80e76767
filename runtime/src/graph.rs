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

use crate::params::{ParamKind, ParamValue};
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

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct FileGraph {
    version: u32,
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

    /// Parse graph text.
    pub fn parse(text: &str, file: Option<&Path>, base_dir: PathBuf) -> Result<Graph, GraphErrors> {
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
                let info = registry.info(&n.type_name);
                let params = n
                    .params
                    .iter()
                    .filter(|(k, v)| {
                        info.and_then(|i| i.param_spec(k))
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
        let fg = FileGraph {
            version: GRAPH_VERSION,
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
    fn error_at(&self, needles: &[&str], message: String) -> GraphError {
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
        let mut errors = Vec::new();
        for (id, n) in &self.nodes {
            let node_key = format!("\"{id}\"");
            let Some(info) = registry.info(&n.type_name) else {
                let hint = suggest(&n.type_name, registry.type_names().iter().copied());
                errors.push(self.error_at(
                    &["nodes", &node_key, &format!("\"{}\"", n.type_name)],
                    format!("node `{id}`: unknown node type `{}`{hint}", n.type_name),
                ));
                continue;
            };
            for (k, v) in &n.params {
                match info.param_spec(k) {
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
                .and_then(|n| registry.info(&n.type_name));
            let to_info = self
                .nodes
                .get(&w.to.node)
                .and_then(|n| registry.info(&n.type_name));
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
            let (Some(fi), Some(ti)) = (from_info, to_info) else {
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
                        "wire {} → {}: type mismatch, {} carries {} but {} expects {}",
                        w.from, w.to, w.from, out.ty, w.to, inp.ty
                    ),
                );
            }
        }
        for (id, n) in &self.nodes {
            let Some(info) = registry.info(&n.type_name) else {
                continue;
            };
            for p in &info.inputs {
                if !p.optional && !connected.contains_key(&(id.as_str(), p.name)) {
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
        if errors.is_empty() {
            Ok(())
        } else {
            errors.sort_by_key(|e| (e.line, e.col));
            Err(GraphErrors(errors))
        }
    }

    /// Output paths that would destroy something: the graph file itself, an input of the graph (or a file inside
    /// an input folder), or another output. Each is an error naming both nodes and params.
    fn check_output_paths(&self, registry: &Registry) -> Vec<GraphError> {
        let mut inputs: Vec<(&str, &str, PathBuf)> = Vec::new();
        let mut outputs: Vec<(&str, &str, PathBuf)> = Vec::new();
        for (id, n) in &self.nodes {
            let Some(info) = registry.info(&n.type_name) else {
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
    /// `cwd`.
    pub fn set_param_cli(
        &mut self,
        registry: &Registry,
        assignment: &str,
        cwd: &Path,
    ) -> Result<(), String> {
        let (lhs, value) = assignment
            .split_once('=')
            .ok_or_else(|| format!("--set {assignment:?}: expected ID.PARAM=VALUE"))?;
        let (id, param) = lhs
            .split_once('.')
            .ok_or_else(|| format!("--set {assignment:?}: expected ID.PARAM=VALUE"))?;
        if !self.nodes.contains_key(id) {
            return Err(format!(
                "--set {lhs}: no node `{id}`{}",
                suggest(id, self.nodes.keys().map(String::as_str))
            ));
        }
        let Some(node) = self.nodes.get_mut(id) else {
            return Err(format!("--set {lhs}: no node `{id}`"));
        };
        let info = registry
            .info(&node.type_name)
            .ok_or_else(|| format!("--set {lhs}: unknown node type `{}`", node.type_name))?;
        let spec = info.param_spec(param).ok_or_else(|| {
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
        node.params.insert(param.to_string(), v);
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

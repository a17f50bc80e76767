//! The RON file format of a graph (see the module doc of [`crate::graph`]): the file's structure, parsing it
//! into the model (every problem located at `file:line:col`), loading a file, and serialising a graph back.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{suggest, Graph, GraphError, GraphErrors, NodeDecl, PortRef, Wire, GRAPH_VERSION};
use crate::group::GroupInput;
use crate::params::ParamValue;
use crate::port::PortType;
use crate::registry::Registry;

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

impl FileNode {
    /// The node as the model holds it.
    fn into_decl(self) -> NodeDecl {
        let params = self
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
        NodeDecl {
            type_name: self.type_name,
            params,
            bypass: self.bypass,
        }
    }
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
            g.nodes.insert(id, n.into_decl());
        }
        g.add_wires(fg.wires, &mut errors);
        g.layout = fg
            .layout
            .into_iter()
            .map(|(k, (x, y))| (k, [x, y]))
            .collect();
        g.interface.doc = fg.doc;
        for (name, fi) in fg.inputs {
            g.add_group_input(name, fi, &mut errors);
        }
        for (section, map) in [("outputs", fg.outputs), ("params", fg.params)] {
            g.add_group_refs(section, map, &mut errors);
        }
        g.resolve_groups(stack);
        if errors.is_empty() {
            Ok(g)
        } else {
            Err(GraphErrors(errors))
        }
    }

    /// The wires of the file, each `"node.port"` checked.
    fn add_wires(&mut self, wires: Vec<(String, String)>, errors: &mut Vec<GraphError>) {
        for (from, to) in wires {
            match (PortRef::parse(&from), PortRef::parse(&to)) {
                (Some(f), Some(t)) => self.wires.push(Wire { from: f, to: t }),
                (None, _) => errors.push(self.error_at(
                    &["wires", &format!("\"{from}\"")],
                    format!("wire source {from:?} is not of the form \"node.port\""),
                )),
                (_, None) => errors.push(self.error_at(
                    &["wires", &format!("\"{to}\"")],
                    format!("wire target {to:?} is not of the form \"node.port\""),
                )),
            }
        }
    }

    /// One input of the group interface: its type name and inner ports checked.
    fn add_group_input(&mut self, name: String, fi: FileGroupInput, errors: &mut Vec<GraphError>) {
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
                    errors.push(self.error_at(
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
                None => errors.push(self.error_at(
                    &["inputs", &format!("\"{name}\"")],
                    format!("group input `{name}`: {r:?} is not of the form \"node.port\""),
                )),
            }
        }
        self.interface.inputs.insert(
            name,
            GroupInput {
                to: refs,
                ty,
                optional,
                doc,
            },
        );
    }

    /// The group interface's `outputs` or `params` (`section`): each an inner `"node.port"` or `"node.param"`.
    fn add_group_refs(
        &mut self,
        section: &str,
        map: BTreeMap<String, String>,
        errors: &mut Vec<GraphError>,
    ) {
        for (name, r) in map {
            match PortRef::parse(&r) {
                Some(p) if section == "outputs" => {
                    self.interface.outputs.insert(name, p);
                }
                Some(p) => {
                    self.interface.params.insert(name, p);
                }
                None => errors.push(self.error_at(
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
}

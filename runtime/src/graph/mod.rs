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
//!
//! The files of this module: the model and its queries (here: ports, wires, nodes, the graph, dependency order,
//! paths), the RON file format (`file.rs`: parse, load, serialise), validation against a registry
//! (`validate.rs`), edits from the command line (`edit.rs`: `--set`, type swaps), and how problems are reported
//! (`errors.rs`: `file:line:col`, "did you mean").

mod edit;
mod errors;
mod file;
mod validate;

#[cfg(test)]
mod tests;

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::fmt;
use std::path::{Path, PathBuf};

use crate::group::{Groups, Interface};
use crate::params::ParamValue;

pub use edit::EditError;
pub use errors::{suggest, GraphError, GraphErrors};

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

impl Graph {
    /// An empty graph whose relative paths resolve against `base_dir`.
    pub fn new(base_dir: impl Into<PathBuf>) -> Self {
        Graph {
            base_dir: base_dir.into(),
            ..Default::default()
        }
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

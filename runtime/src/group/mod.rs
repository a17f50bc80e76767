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
//!
//! The files of this module: the interface and the loaded groups (here, with what a graph knows of the groups its
//! nodes use), finding group files (`find.rs`), loading them (`load.rs`), checking an interface and building the
//! node type it presents (`interface.rs`), inlining groups for evaluation (`flatten.rs`), and the types that can
//! replace a node (`swap.rs`).

mod find;
mod flatten;
mod interface;
mod load;
mod swap;

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, OnceLock};

use crate::graph::{Graph, GraphErrors, PortRef};
use crate::node::NodeInfo;
use crate::params::ParamSpec;
use crate::port::PortType;
use crate::registry::Registry;

pub use find::{discover, discover_near, find_group, load_info, search_dirs};
pub use flatten::{Flat, FlatGroup};

use interface::build_info;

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

impl Graph {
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

    /// Whether any node is a group.
    pub fn has_groups(&self) -> bool {
        self.nodes.values().any(|n| is_group_type(&n.type_name))
    }
}

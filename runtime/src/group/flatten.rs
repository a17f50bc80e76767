//! Inlining groups for evaluation ([`Graph::flatten`]): an inner node `n` of the group node `g` becomes `g/n`,
//! its path params made absolute, the group node's params set on the inner nodes, and the wires joined across
//! the boundary.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use super::{is_group_type, Groups, Interface};
use crate::graph::{Graph, GraphErrors, PortRef, Wire};
use crate::params::{ParamKind, ParamValue};
use crate::registry::Registry;

impl Graph {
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

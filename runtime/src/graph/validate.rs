//! Validation of a graph against a registry: node types (a group's inside included), params, wires and their
//! types, required inputs, output paths that would destroy something, cycles.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::{suggest, Graph, GraphError, GraphErrors, PortRef};
use crate::group::is_group_type;
use crate::params::{ParamKind, ParamValue};
use crate::registry::Registry;

impl Graph {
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
        let mut errors = self.node_errors(registry);
        let connected = self.check_wires(registry, external, &mut errors);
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

    /// Each node: its id, its type (the inside of a group included), its params.
    fn node_errors(&self, registry: &Registry) -> Vec<GraphError> {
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
        errors
    }

    /// Each wire: both ends exist, the ports exist and carry one type, an input has one source. Returns the
    /// connected inputs, each with the index of its wire.
    fn check_wires<'a>(
        &'a self,
        registry: &Registry,
        external: &BTreeSet<(String, String)>,
        errors: &mut Vec<GraphError>,
    ) -> BTreeMap<(&'a str, &'a str), usize> {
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
        connected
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

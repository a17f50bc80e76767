//! A group's interface checked against its nodes, and the node type it presents (its ports and exposed params).

use std::collections::BTreeSet;

use super::{intern, GroupDef, GROUP_CATEGORY};
use crate::graph::{Graph, GraphError, GraphErrors};
use crate::node::{NodeInfo, PortSpec};
use crate::registry::Registry;

impl Graph {
    /// Checks of a group's interface against its nodes (the inside itself is checked by `validate_with`).
    fn interface_errors(&self, registry: &Registry) -> Vec<GraphError> {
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
    fn fed_from_outside(&self) -> BTreeSet<(String, String)> {
        self.interface
            .inputs
            .values()
            .flat_map(|gi| gi.to.iter().map(|r| (r.node.clone(), r.port.clone())))
            .collect()
    }
}

/// Validate a group's inside and build the node type it presents.
pub(super) fn build_info(def: &GroupDef, registry: &Registry) -> Result<NodeInfo, GraphErrors> {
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

//! Edits of a graph from the command line and the editor: `--set ID.PARAM=VALUE` (paths against the working
//! directory), and swapping a node's type.

use std::collections::BTreeMap;
use std::path::Path;

use super::{suggest, Graph, GraphErrors};
use crate::group::is_group_type;
use crate::params::{ParamError, ParamKind, ParamValue};
use crate::registry::Registry;

/// Why an edit of a graph was refused: a `--set` ([`Graph::set_param_cli`]), a type swap ([`Graph::set_type`],
/// [`Graph::resolve_swap`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum EditError {
    /// A `--set` that is not `ID.PARAM=VALUE`.
    #[error("--set {0:?}: expected ID.PARAM=VALUE")]
    Syntax(String),
    /// A `--set ID.PARAM` (`lhs`) that failed.
    #[error("--set {lhs}: {error}")]
    Set { lhs: String, error: Box<EditError> },
    /// `hint` is a "did you mean" ([`suggest`]), or empty.
    #[error("no node `{id}`{hint}")]
    NoNode { id: String, hint: String },
    #[error("unknown or invalid node type `{0}`")]
    InvalidType(String),
    #[error("unknown node type{hint}")]
    UnknownType { hint: String },
    #[error("node `{id}` ({type_name}) has no param `{param}`{hint}")]
    NoParam {
        id: String,
        type_name: String,
        param: String,
        hint: String,
    },
    #[error("{0}")]
    Param(ParamError),
    /// The group a node was swapped to does not load.
    #[error("{0}")]
    Group(GraphErrors),
    #[error("not loaded")]
    NotLoaded,
    /// A swap by name that names no type and no group with the node's ports.
    #[error("`{name}` is no node type and no group with the ports of `{id}` ({type_name}); candidates: {}", candidates.join(", "))]
    NoSwap {
        name: String,
        id: String,
        type_name: String,
        candidates: Vec<String>,
    },
}

impl Graph {
    /// Set a param from a command-line string, parsed by the param's type. Relative paths resolve against
    /// `cwd`. `ID.type=TYPE` swaps the node's type (keeping the params the new type has); on a group node, a
    /// param is an exposed one or any inner `node.param`, also written `ID/node.param`.
    pub fn set_param_cli(
        &mut self,
        registry: &Registry,
        assignment: &str,
        cwd: &Path,
    ) -> Result<(), EditError> {
        let (lhs, value) = assignment
            .split_once('=')
            .ok_or_else(|| EditError::Syntax(assignment.to_string()))?;
        let (id, param) = match lhs.split_once('/') {
            // `group/node.param` is the group node's param `node.param`.
            Some((g, rest)) if rest.contains('.') => (g.to_string(), rest.replace('/', ".")),
            _ => {
                let (id, param) = lhs
                    .split_once('.')
                    .ok_or_else(|| EditError::Syntax(assignment.to_string()))?;
                (id.to_string(), param.to_string())
            }
        };
        let id = id.as_str();
        let param = param.as_str();
        let at = |lhs: String, error: EditError| EditError::Set {
            lhs,
            error: Box::new(error),
        };
        let Some(node) = self.nodes.get(id) else {
            return Err(at(
                lhs.to_string(),
                EditError::NoNode {
                    id: id.to_string(),
                    hint: suggest(id, self.nodes.keys().map(String::as_str)),
                },
            ));
        };
        let type_name = node.type_name.clone();
        let info = self
            .node_info(registry, &type_name)
            .ok_or_else(|| at(lhs.to_string(), EditError::InvalidType(type_name.clone())))?;
        if param == "type" && info.param_spec("type").is_none() {
            return self
                .set_type(registry, id, value)
                .map_err(|e| at(format!("{lhs}={value}"), e));
        }
        let spec = self
            .param_spec_of(registry, &type_name, param)
            .ok_or_else(|| {
                at(
                    lhs.to_string(),
                    EditError::NoParam {
                        id: id.to_string(),
                        type_name: info.type_name.to_string(),
                        param: param.to_string(),
                        hint: suggest(param, info.params.iter().map(|p| p.name)),
                    },
                )
            })?;
        let mut v = spec
            .parse_cli(value)
            .map_err(|e| at(lhs.to_string(), EditError::Param(e)))?;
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
    ) -> Result<(), EditError> {
        let Some(node) = self.nodes.get_mut(id) else {
            return Err(EditError::NoNode {
                id: id.to_string(),
                hint: String::new(),
            });
        };
        let old = std::mem::replace(&mut node.type_name, type_name.to_string());
        self.refresh_groups();
        let known = if is_group_type(type_name) {
            match self.groups.get(type_name) {
                Some(Ok(def)) => def
                    .info(registry)
                    .map(|_| ())
                    .map_err(|e| EditError::Group(e.clone())),
                Some(Err(e)) => Err(EditError::Group(e.clone())),
                None => Err(EditError::NotLoaded),
            }
        } else if registry.info(type_name).is_some() {
            Ok(())
        } else {
            Err(EditError::UnknownType {
                hint: suggest(type_name, registry.type_names().into_iter()),
            })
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
}

//! The types that can replace a node: registered types and groups with the same ports, and the type a swap by
//! name means.

use std::path::Path;

use super::{discover_near, is_group_type, load_info, GROUP_PREFIX};
use crate::graph::{EditError, Graph};
use crate::node::NodeInfo;
use crate::registry::Registry;

impl Graph {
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

    /// The type a swap of node `id` to `name` means: `name` itself when it is a registered type, a group type
    /// (`group:…`) or the node's own type; else the candidate group ([`Graph::swap_candidates`]) whose file is
    /// named `name` (`zhang` → `group:skeleton/zhang.ron`), preferring the folder of the node's own group.
    pub fn resolve_swap(
        &self,
        registry: &Registry,
        id: &str,
        name: &str,
    ) -> Result<String, EditError> {
        let Some(n) = self.nodes.get(id) else {
            return Err(EditError::NoNode {
                id: id.to_string(),
                hint: crate::graph::suggest(id, self.nodes.keys().map(String::as_str)),
            });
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
            None => Err(EditError::NoSwap {
                name: name.to_string(),
                id: id.to_string(),
                type_name: n.type_name.clone(),
                candidates: cands,
            }),
        }
    }
}

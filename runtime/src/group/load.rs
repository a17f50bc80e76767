//! Loading the groups a graph's nodes use: each group file found, parsed (a group that contains itself is an
//! error), and its errors located at the outer node that uses it.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use super::{find_group, is_group_type, GroupDef, GROUP_PREFIX};
use crate::graph::{Graph, GraphErrors};

impl Graph {
    /// Load every group the nodes refer to that is not loaded yet, and forget the ones no node uses.
    pub fn refresh_groups(&mut self) {
        let stack: Vec<PathBuf> = self
            .file
            .as_deref()
            .and_then(|f| std::fs::canonicalize(f).ok())
            .into_iter()
            .collect();
        self.resolve_groups(&stack);
    }

    /// Load every group again from its file (after a group file changed).
    pub fn reload_groups(&mut self) {
        self.groups.0.clear();
        self.refresh_groups();
    }

    pub(crate) fn resolve_groups(&mut self, stack: &[PathBuf]) {
        let used: BTreeSet<String> = self
            .nodes
            .values()
            .filter(|n| is_group_type(&n.type_name))
            .map(|n| n.type_name.clone())
            .collect();
        self.groups.0.retain(|k, _| used.contains(k));
        for t in used {
            if self.groups.0.contains_key(&t) {
                continue;
            }
            let loaded = self.load_group(&t, stack);
            self.groups.0.insert(t, Arc::new(loaded));
        }
    }

    fn load_group(&self, type_name: &str, stack: &[PathBuf]) -> Result<GroupDef, GraphErrors> {
        let user = self
            .nodes
            .iter()
            .find(|(_, n)| n.type_name == type_name)
            .map(|(id, _)| id.clone())
            .unwrap_or_default();
        let here = |msg: String| {
            GraphErrors(vec![self.error_at(
                &["nodes", &format!("\"{user}\""), &format!("\"{type_name}\"")],
                format!("node `{user}` ({type_name}): {msg}"),
            )])
        };
        let rel = type_name.strip_prefix(GROUP_PREFIX).unwrap_or_default();
        if rel.is_empty() {
            return Err(here(
                "a group type names its file: `group:<path>.ron`".into(),
            ));
        }
        let file = find_group(rel, &self.base_dir).map_err(|dirs| {
            let dirs: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
            here(format!(
                "group file `{rel}` not found (searched {})",
                dirs.join(", ")
            ))
        })?;
        let canonical = std::fs::canonicalize(&file).unwrap_or_else(|_| file.clone());
        if stack.contains(&canonical) {
            let mut chain: Vec<String> = stack.iter().map(|p| p.display().to_string()).collect();
            chain.push(canonical.display().to_string());
            return Err(here(format!(
                "group cycle: {} (a group cannot contain itself)",
                chain.join(" → ")
            )));
        }
        let text = std::fs::read_to_string(&file)
            .map_err(|e| here(format!("reading group file {}: {e}", file.display())))?;
        let base = file.parent().map(Path::to_path_buf).unwrap_or_default();
        let mut inner_stack = stack.to_vec();
        inner_stack.push(canonical);
        let graph = Graph::parse_nested(&text, Some(&file), base, &inner_stack)
            .map_err(|e| self.within(&user, type_name, e))?;
        if !graph.interface.is_group() {
            return Err(here(format!(
                "{} declares no `inputs` or `outputs`, so it cannot be used as a group",
                file.display()
            )));
        }
        Ok(GroupDef {
            type_name: type_name.to_string(),
            file,
            graph,
            info: OnceLock::new(),
        })
    }

    /// Errors found inside a group file, each prefixed with the outer node that uses it and where.
    pub(crate) fn within(&self, user: &str, type_name: &str, e: GraphErrors) -> GraphErrors {
        let at = self.error_at(
            &["nodes", &format!("\"{user}\""), &format!("\"{type_name}\"")],
            String::new(),
        );
        let loc = if at.line > 0 {
            format!("{}:{}:{}", at.file, at.line, at.col)
        } else {
            at.file
        };
        GraphErrors(
            e.0.into_iter()
                .map(|mut x| {
                    x.message = format!("node `{user}` ({type_name}, at {loc}): {}", x.message);
                    x
                })
                .collect(),
        )
    }
}

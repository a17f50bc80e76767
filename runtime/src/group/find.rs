//! Finding group files: the folders searched from a graph's folder, one group file by its path, and every group
//! in a folder (for palettes and swap menus).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::GROUP_PREFIX;
use crate::graph::{Graph, GraphErrors};
use crate::node::NodeInfo;
use crate::registry::Registry;

/// Folders searched for a group referenced from a graph in `base_dir`, in order: `base_dir`, then `groups/` in it
/// and in each of its parent folders, then the folders of `T4D_GROUP_PATH`.
pub fn search_dirs(base_dir: &Path) -> Vec<PathBuf> {
    let abs = std::path::absolute(base_dir).unwrap_or_else(|_| base_dir.to_path_buf());
    let mut dirs = vec![base_dir.to_path_buf()];
    dirs.extend(abs.ancestors().map(|a| a.join("groups")));
    if let Some(extra) = std::env::var_os("T4D_GROUP_PATH") {
        dirs.extend(std::env::split_paths(&extra).filter(|p| !p.as_os_str().is_empty()));
    }
    dirs
}

/// The group file `rel` as seen from a graph in `base_dir`, or the folders searched.
pub fn find_group(rel: &str, base_dir: &Path) -> Result<PathBuf, Vec<PathBuf>> {
    let dirs = search_dirs(base_dir);
    for d in &dirs {
        let p = d.join(rel);
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(dirs)
}

/// Every group file (`*.ron` declaring inputs or outputs) under `dir`, as (type name, path), sorted.
pub fn discover(dir: &Path) -> Vec<(String, PathBuf)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "ron") {
                let is_group = std::fs::read_to_string(&p)
                    .ok()
                    .and_then(|t| Graph::parse(&t, Some(&p), PathBuf::new()).ok())
                    .is_some_and(|g| g.interface.is_group());
                if let (true, Ok(rel)) = (is_group, p.strip_prefix(dir)) {
                    let rel = rel.to_string_lossy().replace('\\', "/");
                    out.push((format!("{GROUP_PREFIX}{rel}"), p));
                }
            }
        }
    }
    out.sort();
    out
}

/// Every group found in the `groups/` folders a graph in `base_dir` would search (and `T4D_GROUP_PATH`).
pub fn discover_near(base_dir: &Path) -> Vec<(String, PathBuf)> {
    let mut seen = BTreeSet::new();
    let mut out = Vec::new();
    for d in search_dirs(base_dir).into_iter().skip(1) {
        for (t, p) in discover(&d) {
            if seen.insert(t.clone()) {
                out.push((t, p));
            }
        }
    }
    out
}

/// The node type a group presents, as a graph in `base_dir` would load it (for palettes and swap menus).
pub fn load_info(
    type_name: &str,
    base_dir: &Path,
    registry: &Registry,
) -> Result<NodeInfo, GraphErrors> {
    let mut probe = Graph::new(base_dir);
    probe.nodes.insert(
        "group".into(),
        crate::graph::NodeDecl {
            type_name: type_name.to_string(),
            params: BTreeMap::new(),
            bypass: false,
        },
    );
    probe.refresh_groups();
    match probe.groups.get(type_name) {
        Some(Ok(def)) => def.info(registry).cloned().map_err(Clone::clone),
        Some(Err(e)) => Err(e.clone()),
        None => Err(GraphErrors(vec![])),
    }
}

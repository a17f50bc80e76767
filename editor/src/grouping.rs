//! "Group selected" and "Ungroup" as pure graph transformations (the model writes the file and records the undo
//! step).
//!
//! Grouping moves the selected nodes into a new group graph whose interface comes from the wires crossing the
//! selection's boundary: each source outside that feeds nodes inside becomes one group input (feeding every inner
//! port it fed), each source inside that feeds nodes outside becomes one group output. The selection is replaced
//! by one group node wired the same way. Ungrouping is the inverse: the group node is replaced by its inner nodes
//! (ids `<group id>_<inner id>`), its param overrides applied and its wires restored.
//!
//! Relative path params set on the moved nodes are rewritten so that they keep naming the same files from the
//! group file's folder (and back), as evaluation resolves them (see `t4d_runtime::group`).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use t4d_runtime::group::{find_group, GroupInput};
use t4d_runtime::{is_group_type, Graph, NodeDecl, ParamKind, ParamValue, PortRef, Registry, Wire};

/// The result of grouping: the outer graph with the group node, and the group's own graph.
#[derive(Clone, Debug)]
pub struct Grouped {
    pub outer: Graph,
    pub inner: Graph,
}

/// `p` made absolute: canonical when it exists, else joined to the working directory with `.` and `..` resolved
/// lexically (output files often do not exist yet).
pub fn absolute(p: &Path) -> PathBuf {
    if let Ok(c) = std::fs::canonicalize(p) {
        return c;
    }
    let joined = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir()
            .map(|d| d.join(p))
            .unwrap_or_else(|_| p.to_path_buf())
    };
    let mut out = PathBuf::new();
    for c in joined.components() {
        match c {
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir => {
                out.pop();
            }
            c => out.push(c),
        }
    }
    out
}

/// `target` relative to the folder `from` (both absolute), with `..` as needed.
pub fn relative_to(target: &Path, from: &Path) -> PathBuf {
    let t: Vec<_> = target.components().collect();
    let f: Vec<_> = from.components().collect();
    let common = t.iter().zip(&f).take_while(|(a, b)| a == b).count();
    let mut out = PathBuf::new();
    for _ in common..f.len() {
        out.push("..");
    }
    for c in &t[common..] {
        out.push(c.as_os_str());
    }
    out
}

/// The relative path `s` (resolved against `from`) rewritten to resolve against `to` to the same file.
fn rebase(s: &str, from: &Path, to: &Path) -> String {
    let target = absolute(&from.join(s));
    relative_to(&target, &absolute(to))
        .to_string_lossy()
        .into_owned()
}

/// Rewrite the relative path params *set* on `decl` (a node of `g`) from `from` to `to`.
fn rebase_set_paths(g: &Graph, registry: &Registry, decl: &mut NodeDecl, from: &Path, to: &Path) {
    if absolute(from) == absolute(to) {
        return;
    }
    for (k, v) in decl.params.iter_mut() {
        let ParamValue::Str(s) = v else { continue };
        let is_path = g
            .param_spec_of(registry, &decl.type_name, k)
            .is_some_and(|sp| matches!(sp.kind, ParamKind::InputPath | ParamKind::OutputPath));
        if is_path && !s.is_empty() && Path::new(s.as_str()).is_relative() {
            *s = rebase(s, from, to);
        }
    }
}

/// The group file a group type names, as seen from `base`, canonical.
fn group_file(type_name: &str, base: &Path) -> Option<PathBuf> {
    let rel = type_name.strip_prefix(t4d_runtime::GROUP_PREFIX)?;
    find_group(rel, base)
        .ok()
        .map(|p| std::fs::canonicalize(&p).unwrap_or(p))
}

/// A group node inside the moved nodes must name the same file from its new folder.
fn check_nested(nodes: &BTreeMap<String, NodeDecl>, from: &Path, to: &Path) -> Result<(), String> {
    for (id, n) in nodes {
        if !is_group_type(&n.type_name) {
            continue;
        }
        let (a, b) = (group_file(&n.type_name, from), group_file(&n.type_name, to));
        if a.is_some() && a != b {
            return Err(format!(
                "`{id}` ({}) would name another file (or none) from {}",
                n.type_name,
                to.display()
            ));
        }
    }
    Ok(())
}

/// One unique name per interface port: its preferred name where no other port shares it, else `node_port` of
/// its source (numbered if that collides too).
fn port_names(items: &[(String, &PortRef)]) -> Vec<String> {
    let mut count: BTreeMap<&str, usize> = BTreeMap::new();
    for (name, _) in items {
        *count.entry(name.as_str()).or_default() += 1;
    }
    let mut used = BTreeSet::new();
    items
        .iter()
        .map(|(name, r)| {
            let base = if count[name.as_str()] == 1 {
                name.clone()
            } else {
                format!("{}_{}", r.node, r.port)
            };
            let name = (1..)
                .map(|i| {
                    if i == 1 {
                        base.clone()
                    } else {
                        format!("{base}{i}")
                    }
                })
                .find(|n| !used.contains(n))
                .unwrap_or(base);
            used.insert(name.clone());
            name
        })
        .collect()
}

/// Move the nodes `ids` of `graph` into a group of type `type_name` (its file in `group_dir`), replaced by the
/// node `group_id`. Nothing is written.
pub fn group_nodes(
    graph: &Graph,
    registry: &Registry,
    ids: &[String],
    group_id: &str,
    type_name: &str,
    group_dir: &Path,
) -> Result<Grouped, String> {
    let sel: BTreeSet<String> = ids
        .iter()
        .filter(|id| graph.nodes.contains_key(id.as_str()))
        .cloned()
        .collect();
    if sel.is_empty() {
        return Err("group: no nodes selected".into());
    }
    if graph.nodes.contains_key(group_id) && !sel.contains(group_id) {
        return Err(format!("group: there is already a node `{group_id}`"));
    }
    let mut inner = Graph::new(group_dir);
    for id in &sel {
        let mut decl = graph.nodes[id].clone();
        rebase_set_paths(graph, registry, &mut decl, &graph.base_dir, group_dir);
        inner.nodes.insert(id.clone(), decl);
        if let Some(p) = graph.layout.get(id) {
            inner.layout.insert(id.clone(), *p);
        }
    }
    check_nested(&inner.nodes, &graph.base_dir, group_dir)?;
    let b = boundary(graph, registry, &sel, &mut inner);
    if !inner.interface.is_group() {
        return Err("group: the selection has no wire in or out and no output to expose".into());
    }
    inner.refresh_groups();
    let outer = outer_graph(graph, &sel, group_id, type_name, &b)?;
    Ok(Grouped { outer, inner })
}

/// The wires crossing the selection's boundary, as the group's interface: its inputs (each outside source and
/// the inner ports it feeds) and outputs (each inside source and the outer ports it feeds).
struct Boundary {
    /// The outside sources feeding the selection, and the group input of each.
    sources: Vec<PortRef>,
    in_names: Vec<String>,
    /// The inside sources exposed as outputs, and the group output of each.
    out_srcs: Vec<PortRef>,
    out_names: Vec<String>,
    /// Per inside source: the outer ports it feeds.
    outgoing: BTreeMap<PortRef, Vec<PortRef>>,
}

/// Sort the wires of `graph` by the selection `sel`: those inside go into `inner`, those crossing its boundary
/// make the group's inputs and outputs (written into `inner`'s interface). When nothing leaves the selection,
/// the outputs nothing inside uses are exposed, so the group still has a result.
fn boundary(
    graph: &Graph,
    registry: &Registry,
    sel: &BTreeSet<String>,
    inner: &mut Graph,
) -> Boundary {
    let mut incoming: BTreeMap<PortRef, Vec<PortRef>> = BTreeMap::new();
    let mut outgoing: BTreeMap<PortRef, Vec<PortRef>> = BTreeMap::new();
    for w in &graph.wires {
        match (sel.contains(&w.from.node), sel.contains(&w.to.node)) {
            (true, true) => inner.wires.push(w.clone()),
            (false, true) => incoming
                .entry(w.from.clone())
                .or_default()
                .push(w.to.clone()),
            (true, false) => outgoing
                .entry(w.from.clone())
                .or_default()
                .push(w.to.clone()),
            (false, false) => {}
        }
    }
    let sources: Vec<PortRef> = incoming.keys().cloned().collect();
    // An input is named after the inner port it feeds (when all it feeds share a name), else its source port.
    let in_names = port_names(
        &sources
            .iter()
            .map(|src| {
                let to = &incoming[src];
                let name = if to.iter().all(|t| t.port == to[0].port) {
                    to[0].port.clone()
                } else {
                    src.port.clone()
                };
                (name, src)
            })
            .collect::<Vec<_>>(),
    );
    for (name, src) in in_names.iter().zip(&sources) {
        inner.interface.inputs.insert(
            name.clone(),
            GroupInput {
                to: incoming[src].clone(),
                ty: None,
                optional: None,
                doc: String::new(),
            },
        );
    }
    let mut out_srcs: Vec<PortRef> = outgoing.keys().cloned().collect();
    if out_srcs.is_empty() {
        // Nothing leaves the selection: expose the outputs nothing inside uses, so the group still has a result.
        for (id, n) in &inner.nodes {
            let Some(info) = graph.node_info(registry, &n.type_name) else {
                continue;
            };
            for o in &info.outputs {
                let r = PortRef {
                    node: id.clone(),
                    port: o.name.to_string(),
                };
                if !inner.wires.iter().any(|w| w.from == r) {
                    out_srcs.push(r);
                }
            }
        }
    }
    let out_names = port_names(
        &out_srcs
            .iter()
            .map(|r| (r.port.clone(), r))
            .collect::<Vec<_>>(),
    );
    for (name, src) in out_names.iter().zip(&out_srcs) {
        inner.interface.outputs.insert(name.clone(), src.clone());
    }
    Boundary {
        sources,
        in_names,
        out_srcs,
        out_names,
        outgoing,
    }
}

/// The outer graph: the selection replaced by the group node `group_id` (at the mean of the selection's
/// positions), wired as the boundary `b` says; an error when that makes a cycle.
fn outer_graph(
    graph: &Graph,
    sel: &BTreeSet<String>,
    group_id: &str,
    type_name: &str,
    b: &Boundary,
) -> Result<Graph, String> {
    let mut outer = graph.clone();
    let pos: Vec<[f32; 2]> = sel
        .iter()
        .filter_map(|id| graph.layout.get(id))
        .copied()
        .collect();
    for id in sel {
        outer.nodes.remove(id);
        outer.layout.remove(id);
    }
    outer
        .wires
        .retain(|w| !sel.contains(&w.from.node) && !sel.contains(&w.to.node));
    outer.nodes.insert(
        group_id.to_string(),
        NodeDecl {
            type_name: type_name.to_string(),
            params: BTreeMap::new(),
            bypass: false,
        },
    );
    if !pos.is_empty() {
        let n = pos.len() as f32;
        let c = pos
            .iter()
            .fold([0.0, 0.0], |a, p| [a[0] + p[0] / n, a[1] + p[1] / n]);
        outer.layout.insert(group_id.to_string(), c);
    }
    for (name, src) in b.in_names.iter().zip(&b.sources) {
        outer.wires.push(Wire {
            from: src.clone(),
            to: PortRef {
                node: group_id.to_string(),
                port: name.clone(),
            },
        });
    }
    for (name, src) in b.out_names.iter().zip(&b.out_srcs) {
        for dst in b.outgoing.get(src).into_iter().flatten() {
            outer.wires.push(Wire {
                from: PortRef {
                    node: group_id.to_string(),
                    port: name.clone(),
                },
                to: dst.clone(),
            });
        }
    }
    if let Err(cycle) = outer.topological_order() {
        return Err(format!(
            "group: a path leaves the selection and comes back into it (through {}); select the nodes on it too",
            cycle
                .iter()
                .filter(|c| c.as_str() != group_id)
                .cloned()
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    Ok(outer)
}

/// Replace the group node `id` of `graph` by the nodes of its group graph `inner` (ids `<id>_<inner id>`, made
/// unique), with the node's param overrides applied, its wires restored and the inner layout placed at the
/// group's position. Returns the new graph and the new ids (in the inner graph's order).
pub fn ungroup_node(
    graph: &Graph,
    registry: &Registry,
    id: &str,
    inner: &Graph,
) -> Result<(Graph, Vec<String>), String> {
    let decl = graph
        .nodes
        .get(id)
        .ok_or_else(|| format!("ungroup: no node `{id}`"))?;
    if !is_group_type(&decl.type_name) {
        return Err(format!("ungroup: `{id}` is not a group"));
    }
    check_nested(&inner.nodes, &inner.base_dir, &graph.base_dir)?;
    let mut rename: BTreeMap<String, String> = BTreeMap::new();
    for k in inner.nodes.keys() {
        let base = format!("{id}_{k}");
        let fresh = (1..)
            .map(|i| {
                if i == 1 {
                    base.clone()
                } else {
                    format!("{base}{i}")
                }
            })
            .find(|c| (c == id || !graph.nodes.contains_key(c)) && !rename.values().any(|v| v == c))
            .unwrap_or(base);
        rename.insert(k.clone(), fresh);
    }
    let re = |r: &PortRef| -> Option<PortRef> {
        Some(PortRef {
            node: rename.get(&r.node)?.clone(),
            port: r.port.clone(),
        })
    };
    let mut nodes: BTreeMap<String, NodeDecl> = BTreeMap::new();
    for (k, n) in &inner.nodes {
        let mut n = n.clone();
        rebase_set_paths(inner, registry, &mut n, &inner.base_dir, &graph.base_dir);
        nodes.insert(rename[k].clone(), n);
    }
    for (k, v) in &decl.params {
        let target = match inner.interface.params.get(k) {
            Some(r) => Some((r.node.clone(), r.port.clone())),
            None => k
                .split_once('.')
                .map(|(n, p)| (n.to_string(), p.to_string())),
        };
        let Some((n, p)) = target else {
            return Err(format!(
                "ungroup: `{id}` has a param `{k}` the group does not have"
            ));
        };
        let Some(nd) = rename.get(&n).and_then(|r| nodes.get_mut(r)) else {
            return Err(format!("ungroup: `{id}`.{k} names no node of the group"));
        };
        nd.params.insert(p, v.clone());
    }
    let mut out = graph.clone();
    out.nodes.remove(id);
    let at = out.layout.remove(id).unwrap_or([0.0, 0.0]);
    let min = inner
        .layout
        .values()
        .fold([f32::INFINITY, f32::INFINITY], |m, p| {
            [m[0].min(p[0]), m[1].min(p[1])]
        });
    let min = if min[0].is_finite() { min } else { [0.0, 0.0] };
    for (k, (old, new)) in rename.iter().enumerate() {
        let p = inner
            .layout
            .get(old)
            .map_or([at[0], at[1] + 40.0 * k as f32], |p| {
                [at[0] + p[0] - min[0], at[1] + p[1] - min[1]]
            });
        out.layout.insert(new.clone(), p);
    }
    out.nodes.extend(nodes);
    let old_wires = std::mem::take(&mut out.wires);
    for w in old_wires {
        if w.to.node == id {
            let gi = inner.interface.inputs.get(&w.to.port);
            for r in gi.into_iter().flat_map(|gi| &gi.to) {
                if let Some(to) = re(r) {
                    out.wires.push(Wire {
                        from: w.from.clone(),
                        to,
                    });
                }
            }
        } else if w.from.node == id {
            if let Some(from) = inner.interface.outputs.get(&w.from.port).and_then(re) {
                out.wires.push(Wire { from, to: w.to });
            }
        } else {
            out.wires.push(w);
        }
    }
    for w in &inner.wires {
        if let (Some(from), Some(to)) = (re(&w.from), re(&w.to)) {
            out.wires.push(Wire { from, to });
        }
    }
    out.refresh_groups();
    Ok((out, rename.into_values().collect()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use t4d_runtime::{Cache, Evaluator};

    fn reg() -> Registry {
        t4d_nodes::registry()
    }

    const SMALL: &str = r#"(version: 1,
        nodes: {
            "x": (type: "Constant", params: { "value": 2.0 }),
            "a": (type: "Add", params: { "offset": 1.0 }),
            "b": (type: "Add", params: { "offset": 10.0 }),
            "out": (type: "Add"),
        },
        wires: [("x.out", "a.a"), ("a.out", "b.a"), ("x.out", "b.b"), ("b.out", "out.a")],
        layout: { "x": (0.0, 0.0), "a": (200.0, 0.0), "b": (400.0, 0.0), "out": (600.0, 0.0) },
    )"#;

    fn eval_out(g: &Graph, node: &str) -> t4d_runtime::Digest {
        let reg = Arc::new(reg());
        let ev = Evaluator::new(reg, Arc::new(Cache::memory_only()));
        let r = ev.evaluate(g, &[]).unwrap();
        let st = &r.nodes[node];
        assert!(st.status.ok(), "{node}: {:?}", st.status);
        st.outputs["out"].digest()
    }

    /// (type, params, bypass) per node and the wires, with ids mapped by `map` (identity where absent).
    fn canon(
        g: &Graph,
        map: &dyn Fn(&str) -> String,
    ) -> (BTreeMap<String, NodeDecl>, BTreeSet<(String, String)>) {
        let nodes = g.nodes.iter().map(|(k, v)| (map(k), v.clone())).collect();
        let wires = g
            .wires
            .iter()
            .map(|w| {
                (
                    format!("{}.{}", map(&w.from.node), w.from.port),
                    format!("{}.{}", map(&w.to.node), w.to.port),
                )
            })
            .collect();
        (nodes, wires)
    }

    #[test]
    fn group_writes_an_interface_from_the_boundary_and_evaluates_the_same() {
        let reg = reg();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("g.ron");
        std::fs::write(&path, SMALL).unwrap();
        let g = Graph::load(&path).unwrap();
        let want = eval_out(&g, "out");
        let gdir = dir.path().join("groups");
        let ids = vec!["a".to_string(), "b".to_string()];
        let res = group_nodes(&g, &reg, &ids, "a", "group:a.ron", &gdir).unwrap();
        // x.out fed a.a and b.b: one input; b.out fed out.a: one output.
        let iface = &res.inner.interface;
        assert_eq!(iface.inputs.len(), 1);
        let mut to: Vec<String> = iface.inputs["out"]
            .to
            .iter()
            .map(|r| r.to_string())
            .collect();
        to.sort();
        assert_eq!(to, ["a.a", "b.b"]);
        assert_eq!(iface.outputs["out"].to_string(), "b.out");
        assert_eq!(res.inner.wires.len(), 1);
        let mut w: Vec<String> = res
            .outer
            .wires
            .iter()
            .map(|w| format!("{} > {}", w.from, w.to))
            .collect();
        w.sort();
        assert_eq!(w, ["a.out > out.a", "x.out > a.out"]);
        // Written and loaded, it evaluates to the same value.
        std::fs::create_dir_all(&gdir).unwrap();
        std::fs::write(gdir.join("a.ron"), res.inner.to_ron(&reg)).unwrap();
        let outer_path = dir.path().join("grouped.ron");
        std::fs::write(&outer_path, res.outer.to_ron(&reg)).unwrap();
        let grouped = Graph::load(&outer_path).unwrap();
        grouped.validate(&reg).unwrap();
        assert_eq!(eval_out(&grouped, "out"), want);
        // Ungrouped again: the same graph up to renaming, and the same value.
        let def = grouped.group("group:a.ron").unwrap();
        let (back, new_ids) = ungroup_node(&grouped, &reg, "a", &def.graph).unwrap();
        assert_eq!(new_ids, ["a_a", "a_b"]);
        back.validate(&reg).unwrap();
        let strip = |s: &str| s.strip_prefix("a_").unwrap_or(s).to_string();
        assert_eq!(canon(&back, &strip), canon(&g, &|s| s.to_string()));
        assert_eq!(eval_out(&back, "out"), want);
        // Placed around the group's position.
        let p = grouped.layout["a"];
        assert_eq!(back.layout["a_a"], p);
        assert_eq!(back.layout["a_b"], [p[0] + 200.0, p[1]]);
    }

    #[test]
    fn ungroup_applies_overrides_and_the_exposed_params() {
        let reg = reg();
        let dir = tempfile::tempdir().unwrap();
        let gdir = dir.path().join("groups");
        std::fs::create_dir_all(&gdir).unwrap();
        std::fs::write(
            gdir.join("two.ron"),
            r#"(version: 1, inputs: { "in": ["p.a"] }, outputs: { "out": "q.out" },
                params: { "first": "p.offset" },
                nodes: { "p": (type: "Add", params: { "offset": 1.0 }), "q": (type: "Add", params: { "offset": 2.0 }) },
                wires: [("p.out", "q.a")])"#,
        )
        .unwrap();
        let path = dir.path().join("g.ron");
        std::fs::write(
            &path,
            r#"(version: 1, nodes: {
                "x": (type: "Constant", params: { "value": 5.0 }),
                "g": (type: "group:two.ron", params: { "first": 100.0, "q.offset": 1000.0 }),
                "g_p": (type: "Add"),
                "out": (type: "Add") },
              wires: [("x.out", "g.in"), ("g.out", "out.a"), ("x.out", "g_p.a")])"#,
        )
        .unwrap();
        let g = Graph::load(&path).unwrap();
        g.validate(&reg).unwrap();
        let want = eval_out(&g, "out");
        let def = g.group("group:two.ron").unwrap();
        let (u, ids) = ungroup_node(&g, &reg, "g", &def.graph).unwrap();
        assert_eq!(ids, ["g_p2", "g_q"], "g_p is taken");
        assert_eq!(u.nodes["g_p2"].params["offset"], ParamValue::Float(100.0));
        assert_eq!(u.nodes["g_q"].params["offset"], ParamValue::Float(1000.0));
        u.validate(&reg).unwrap();
        assert_eq!(eval_out(&u, "out"), want);
    }

    #[test]
    fn a_selection_that_a_path_leaves_and_reenters_is_refused() {
        let reg = reg();
        let g = Graph::parse(SMALL, None, PathBuf::from(".")).unwrap();
        // x → a → b and x → b: grouping x and b leaves a outside on a path from x to b.
        let ids = vec!["x".to_string(), "b".to_string()];
        let e = group_nodes(&g, &reg, &ids, "x", "group:x.ron", Path::new("groups")).unwrap_err();
        assert!(e.contains("comes back"), "{e}");
    }

    /// A part of graphs/eval.ron (the skeleton group, Embed, Retarget and Export with its relative output path):
    /// grouped and ungrouped, it is the same graph up to renaming, flattened too.
    #[test]
    fn group_then_ungroup_of_part_of_eval_ron_is_the_same_graph() {
        let reg = reg();
        let path = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../graphs/eval.ron"));
        let g = Graph::load(&path).unwrap();
        g.validate(&reg).unwrap();
        let sel: Vec<String> = ["skeleton", "embed", "retarget", "export"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let gdir = g.base_dir.join("groups");
        let res =
            group_nodes(&g, &reg, &sel, "skeleton", "group:skeleton_part.ron", &gdir).unwrap();
        // The output path now resolves from graphs/groups/ to the same file.
        assert_eq!(
            res.inner.nodes["export"].params["path"],
            ParamValue::Str("../../out/eval.glb".into())
        );
        let ins: BTreeSet<&str> = res
            .inner
            .interface
            .inputs
            .keys()
            .map(|s| s.as_str())
            .collect();
        assert_eq!(
            ins,
            BTreeSet::from(["camera", "mesh", "target", "trajectory"])
        );
        let outs: BTreeSet<&str> = res
            .inner
            .interface
            .outputs
            .keys()
            .map(|s| s.as_str())
            .collect();
        assert_eq!(outs, BTreeSet::from(["animation", "skeleton"]));
        assert!(
            res.inner.group("group:skeleton/ours.ron").is_some(),
            "the nested group resolves from groups/"
        );
        let (back, _) = ungroup_node(&res.outer, &reg, "skeleton", &res.inner).unwrap();
        let strip = |s: &str| {
            s.strip_prefix("skeleton_")
                .map_or_else(|| s.to_string(), str::to_string)
        };
        assert_eq!(canon(&back, &strip), canon(&g, &|s| s.to_string()));
        back.validate(&reg).unwrap();
        let (f1, f2) = (g.flatten(&reg).unwrap(), back.flatten(&reg).unwrap());
        let strip_flat = |s: &str| {
            s.strip_prefix("skeleton_")
                .map_or_else(|| s.to_string(), str::to_string)
        };
        assert_eq!(
            canon(&f2.graph, &strip_flat),
            canon(&f1.graph, &|s| s.to_string())
        );
    }
}

//! `t4d-graph nodes [TYPE]` (node types and groups, or one type's ports and params) and `t4d-graph dot GRAPH`
//! (Graphviz).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Result};
use t4d_runtime::{Graph, Registry};

/// `(a: A, b?: B) → c: C`: a node type's ports on one line.
fn port_line(i: &t4d_runtime::NodeInfo) -> String {
    let ports = |v: &[t4d_runtime::PortSpec]| {
        v.iter()
            .map(|p| {
                format!(
                    "{}{}: {}",
                    p.name,
                    if p.optional { "?" } else { "" },
                    p.ty.name()
                )
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    format!("({}) → {}", ports(&i.inputs), ports(&i.outputs))
}

pub fn print_nodes(registry: &Registry, type_name: Option<&str>, groups_dir: &Path) -> Result<()> {
    let groups = t4d_runtime::group::discover_near(groups_dir);
    match type_name {
        None => {
            let mut by_cat: BTreeMap<&str, Vec<&t4d_runtime::NodeInfo>> = BTreeMap::new();
            for i in registry.infos() {
                by_cat.entry(i.category).or_default().push(i);
            }
            for (cat, infos) in by_cat {
                println!("{cat}:");
                for i in infos {
                    println!(
                        "  {:<20} {}",
                        i.type_name,
                        i.doc.lines().next().unwrap_or("")
                    );
                }
            }
            println!(
                "{} (from {}):",
                t4d_runtime::group::GROUP_CATEGORY,
                groups_dir.display()
            );
            if groups.is_empty() {
                println!("  (none found)");
            }
            for (t, path) in &groups {
                match t4d_runtime::group::load_info(t, groups_dir, registry) {
                    Ok(i) => println!(
                        "  {t:<32} {}  {}",
                        port_line(&i),
                        i.doc.lines().next().unwrap_or("")
                    ),
                    Err(e) => println!("  {t:<32} invalid ({}): {e}", path.display()),
                }
            }
        }
        Some(t) => {
            let group_info;
            let i = if t4d_runtime::is_group_type(t) {
                group_info = t4d_runtime::group::load_info(t, groups_dir, registry)
                    .map_err(anyhow::Error::new)?;
                &group_info
            } else {
                let Some(i) = registry.info(t) else {
                    let names = registry
                        .type_names()
                        .into_iter()
                        .chain(groups.iter().map(|(g, _)| g.as_str()));
                    bail!(
                        "unknown node type `{t}`{}",
                        t4d_runtime::graph::suggest(t, names)
                    );
                };
                i
            };
            println!(
                "{} (v{}, {})\n  {}",
                i.type_name, i.version, i.category, i.doc
            );
            println!("inputs:");
            for p in &i.inputs {
                println!(
                    "  {:<14} {:<14}{} {}",
                    p.name,
                    p.ty.name(),
                    if p.optional { " (optional)" } else { "" },
                    p.doc
                );
            }
            println!("outputs:");
            for p in &i.outputs {
                println!("  {:<14} {:<14} {}", p.name, p.ty.name(), p.doc);
            }
            println!("params:");
            for p in &i.params {
                let mut extra = String::new();
                if let (Some(a), Some(b)) = (p.min, p.max) {
                    extra += &format!(" [{a} .. {b}]");
                } else if let Some(a) = p.min {
                    extra += &format!(" [>= {a}]");
                }
                if !p.choices.is_empty() {
                    extra += &format!(" {{{}}}", p.choices.join(", "));
                }
                if !p.unit.is_empty() {
                    extra += &format!(" {}", p.unit);
                }
                println!(
                    "  {:<22} {:<12} = {}{}  {}",
                    p.name,
                    p.kind.to_string(),
                    p.default,
                    extra,
                    p.doc
                );
            }
            let mut swaps: Vec<String> = registry
                .swappable_with(t)
                .into_iter()
                .map(String::from)
                .collect();
            let sig = i.signature();
            for (g, _) in &groups {
                if g != t
                    && t4d_runtime::group::load_info(g, groups_dir, registry)
                        .is_ok_and(|gi| gi.signature() == sig)
                {
                    swaps.push(g.clone());
                }
            }
            if !swaps.is_empty() {
                println!("can be swapped for: {}", swaps.join(", "));
            }
        }
    }
    Ok(())
}

pub fn dot(g: &Graph, registry: &Registry) -> String {
    let mut s = String::from(
        "digraph t4d {\n  rankdir=LR;\n  node [shape=record, fontname=\"Helvetica\"];\n",
    );
    for (id, n) in &g.nodes {
        let (ins, outs) = g
            .node_info(registry, &n.type_name)
            .map_or((vec![], vec![]), |i| {
                (
                    i.inputs.iter().map(|p| p.name).collect::<Vec<_>>(),
                    i.outputs.iter().map(|p| p.name).collect::<Vec<_>>(),
                )
            });
        let ports = |v: &[&str]| {
            v.iter()
                .map(|p| format!("<{p}> {p}"))
                .collect::<Vec<_>>()
                .join("|")
        };
        s += &format!(
            "  \"{id}\" [label=\"{{{{{}}}|{id}\\n({})|{{{}}}}}\"];\n",
            ports(&ins),
            n.type_name,
            ports(&outs)
        );
    }
    for w in &g.wires {
        let color = g
            .nodes
            .get(&w.from.node)
            .and_then(|n| g.node_info(registry, &n.type_name))
            .and_then(|i| i.output_spec(&w.from.port))
            .map(|p| p.ty.color())
            .unwrap_or([0, 0, 0]);
        s += &format!(
            "  \"{}\":\"{}\" -> \"{}\":\"{}\" [color=\"#{:02x}{:02x}{:02x}\"];\n",
            w.from.node, w.from.port, w.to.node, w.to.port, color[0], color[1], color[2]
        );
    }
    s + "}\n"
}

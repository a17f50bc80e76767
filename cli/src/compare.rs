//! `t4d-graph compare GRAPH... [--swap ID=A,B,C]`: several graphs (or one graph with a node swapped) through
//! one shared cache, and a Table-1 style comparison (PJE, RE, LPE, time).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use t4d_runtime::{Graph, NodeStatus, Registry};

use crate::eval::{evaluate, evaluator, load_graph};
use crate::{common, EvalArgs};

/// The graphs `compare` evaluates: each file as it is, or (with `--swap`) one graph per swapped type.
fn compare_variants(
    graphs: &[PathBuf],
    registry: &Registry,
    args: &EvalArgs,
    swap: Option<&str>,
) -> Result<Vec<(String, Graph)>> {
    let Some(swap) = swap else {
        return graphs
            .iter()
            .map(|p| Ok((p.display().to_string(), load_graph(p, registry, args)?)))
            .collect();
    };
    let [path] = graphs else {
        bail!("--swap takes exactly one graph ({} given)", graphs.len());
    };
    let (id, names) = swap
        .split_once('=')
        .with_context(|| format!("--swap {swap:?}: expected ID=A,B,…"))?;
    let base = load_graph(path, registry, args)?;
    let mut out = Vec::new();
    for name in names.split(',').map(str::trim).filter(|n| !n.is_empty()) {
        let ty = base
            .resolve_swap(registry, id, name)
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("--swap {id}={name}"))?;
        let mut g = base.clone();
        g.set_param_cli(registry, &format!("{id}.type={ty}"), Path::new("."))
            .map_err(anyhow::Error::msg)?;
        common::suffix_output_paths(&mut g, registry, name);
        g.validate(registry)
            .map_err(anyhow::Error::new)
            .with_context(|| format!("--swap {id}={name}"))?;
        out.push((format!("{} [{id}={name}]", path.display()), g));
    }
    if out.is_empty() {
        bail!("--swap {swap:?}: no types given");
    }
    Ok(out)
}

pub fn compare(
    graphs: &[PathBuf],
    registry: &Arc<Registry>,
    args: &EvalArgs,
    json: bool,
    swap: Option<&str>,
) -> Result<i32> {
    if graphs.is_empty() {
        bail!("compare needs at least one graph");
    }
    let first = &graphs[0];
    let shared = evaluator(registry, first, args);
    let mut rows = Vec::new();
    let mut code = 0;
    for (label, g) in compare_variants(graphs, registry, args, swap)? {
        let t0 = Instant::now();
        let res = evaluate(
            &shared,
            &g,
            &EvalArgs {
                quiet: true,
                ..args.clone()
            },
        )?;
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        if !res.ok() {
            code = 1;
            for (id, n) in &res.nodes {
                if let NodeStatus::Failed { error } = &n.status {
                    eprintln!("error: {label}: node `{id}` ({}): {error}", n.type_name);
                }
            }
        }
        let metrics = res
            .nodes
            .values()
            .filter(|n| n.type_name == "Evaluate")
            .find_map(|n| {
                n.meta
                    .get("metrics")
                    .and_then(t4d_nodes::types::Metrics::from_meta)
            });
        let get = |k: &str| metrics.as_ref().and_then(|m| m.values.get(k).copied());
        let computed: Vec<&str> = res
            .nodes
            .iter()
            .filter(|(_, n)| matches!(n.status, NodeStatus::Computed { .. }))
            .map(|(k, _)| k.as_str())
            .collect();
        rows.push(serde_json::json!({
            "graph": label,
            "pje": get("pje"), "re": get("re"), "lpe": get("lpe"),
            "ms": ms, "computed": computed,
        }));
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        let f = |v: &serde_json::Value| v.as_f64().map_or("-".to_string(), |x| format!("{x:.3}"));
        println!("| graph | PJE | RE | LPE | time (s) |\n|---|---|---|---|---|");
        for r in &rows {
            println!(
                "| {} | {} | {} | {} | {:.1} |",
                r["graph"].as_str().unwrap_or(""),
                f(&r["pje"]),
                f(&r["re"]),
                f(&r["lpe"]),
                r["ms"].as_f64().unwrap_or(0.0) / 1e3
            );
        }
    }
    Ok(code)
}

//! `t4d-graph eval GRAPH`: load a graph with its `--set` overrides, evaluate it with progress bars, print the
//! table, write the report. Shared by `watch` and `compare`, and `batch` uses [`warning_line`].

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use t4d_runtime::{EvalResult, Evaluator, Event, EventSink, Graph, NodeStatus, Registry};

use crate::{common, EvalArgs};

pub fn load_graph(path: &Path, registry: &Registry, args: &EvalArgs) -> Result<Graph> {
    let mut g = Graph::load(path).map_err(anyhow::Error::new)?;
    let cwd = std::env::current_dir().unwrap_or_default();
    for s in &args.set {
        g.set_param_cli(registry, s, &cwd)
            .map_err(anyhow::Error::msg)?;
    }
    g.validate(registry).map_err(anyhow::Error::new)?;
    Ok(g)
}

pub fn evaluator(registry: &Arc<Registry>, graph: &Path, args: &EvalArgs) -> Evaluator {
    let dir = (!args.no_cache).then(|| {
        args.cache_dir
            .clone()
            .unwrap_or_else(|| graph.parent().unwrap_or(Path::new(".")).join(".t4d-cache"))
    });
    // The report needs only what a disk hit knows without loading (summaries, metrics): load nothing else.
    Evaluator::new(registry.clone(), Arc::new(common::open_cache(dir))).with_target_loading(false)
}

/// Progress bars for cooking nodes, driven by runtime events.
pub fn progress_sink(quiet: bool) -> (EventSink, Arc<Mutex<BTreeMap<String, ProgressBar>>>) {
    let bars: Arc<Mutex<BTreeMap<String, ProgressBar>>> = Arc::default();
    if quiet {
        // Warnings are shown even when quiet.
        let sink = EventSink::new(|e| {
            if let Event::Warning { node, message } = e {
                eprintln!("{}", warning_line(node, message));
            }
        });
        return (sink, bars);
    }
    let multi = MultiProgress::new();
    let style = ProgressStyle::with_template(
        "{spinner} {prefix:>16} [{bar:30}] {percent:>3}% {msg} ({elapsed})",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("=> ");
    let b2 = bars.clone();
    let sink = EventSink::new(move |e| {
        let Ok(mut bars) = b2.lock() else { return };
        match e {
            Event::WillCook { node } => {
                let pb = multi.add(ProgressBar::new(1000));
                pb.set_style(style.clone());
                pb.set_prefix(node.clone());
                pb.enable_steady_tick(Duration::from_millis(200));
                bars.insert(node.clone(), pb);
            }
            Event::Progress {
                node,
                fraction,
                message,
            } => {
                if let Some(pb) = bars.get(node) {
                    pb.set_position((fraction * 1000.0) as u64);
                    pb.set_message(message.clone());
                }
            }
            Event::Warning { node, message } => {
                multi.suspend(|| eprintln!("{}", warning_line(node, message)));
            }
            Event::Cooked { node, .. } | Event::Failed { node, .. } | Event::Cancelled { node } => {
                if let Some(pb) = bars.remove(node) {
                    pb.finish_and_clear();
                }
            }
            _ => {}
        }
    });
    (sink, bars)
}

pub fn warning_line(node: &str, message: &str) -> String {
    if node.is_empty() {
        format!("warning: {message}")
    } else {
        format!("warning: node `{node}`: {message}")
    }
}

pub fn evaluate(ev: &Evaluator, g: &Graph, args: &EvalArgs) -> Result<EvalResult> {
    let (sink, _bars) = progress_sink(args.quiet);
    let mut ev2 =
        Evaluator::new(ev.registry().clone(), ev.cache().clone()).with_target_loading(false);
    ev2.set_events(sink);
    ev2.evaluate(g, &args.target).map_err(anyhow::Error::new)
}

pub fn finish(res: &EvalResult, args: &EvalArgs) -> Result<i32> {
    if !args.quiet {
        print_table(res);
    }
    if let Some(path) = &args.report {
        let text = serde_json::to_string_pretty(&res.report_json())?;
        t4d_runtime::write_atomic(path, text.as_bytes())
            .with_context(|| format!("writing report {}", path.display()))?;
    }
    for (id, n) in &res.nodes {
        if let NodeStatus::Failed { error } = &n.status {
            eprintln!("error: node `{id}` ({}): {error}", n.type_name);
        }
    }
    Ok(if res.ok() { 0 } else { 1 })
}

fn print_table(res: &EvalResult) {
    let w = res.nodes.keys().map(String::len).max().unwrap_or(4).max(4);
    let tw = res
        .nodes
        .values()
        .map(|n| n.type_name.len())
        .max()
        .unwrap_or(4)
        .max(4);
    println!(
        "{:<w$}  {:<tw$}  {:<14} {:>10}  output",
        "node", "type", "status", "ms"
    );
    for (id, n) in &res.nodes {
        let ms = match n.status {
            NodeStatus::Computed { ms } => format!("{ms:.1}"),
            _ => "-".into(),
        };
        let detail = match &n.status {
            NodeStatus::Failed { error } => error.clone(),
            NodeStatus::Blocked { by } => format!("blocked by `{by}`"),
            _ => n
                .meta
                .iter()
                .map(|(k, v)| format!("{k}: {}", v.summary))
                .collect::<Vec<_>>()
                .join("; "),
        };
        println!(
            "{:<w$}  {:<tw$}  {:<14} {:>10}  {}",
            id,
            n.type_name,
            n.status.label(),
            ms,
            detail
        );
    }
    let t = res.timing();
    println!(
        "total {:.1} ms (node times: hashing {:.1} ms, loading {:.1} ms, cooking {:.1} ms)",
        res.total_ms, t.hash_ms, t.load_ms, t.cook_ms
    );
}

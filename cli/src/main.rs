//! `t4d-graph`: evaluate, watch, validate and inspect t4d node graphs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use t4d_runtime::{Cache, EvalResult, Evaluator, Event, EventSink, Graph, NodeStatus, Registry};

mod batch;
mod bench;
mod common;
mod suite;

#[derive(Parser)]
#[command(
    name = "t4d-graph",
    version,
    about = "Evaluate and inspect t4d node graphs (Transfer4D in Rust)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Args, Clone)]
struct EvalArgs {
    /// Override a param: ID.PARAM=VALUE (parsed by the param's type; strings and paths need no quotes).
    #[arg(long = "set", value_name = "ID.PARAM=VALUE")]
    set: Vec<String>,
    /// Evaluate only this node and what it needs (repeatable). Default: every sink node.
    #[arg(long)]
    target: Vec<String>,
    /// Disk cache folder (default: `.t4d-cache/` beside the graph).
    #[arg(long, conflicts_with = "no_cache")]
    cache_dir: Option<PathBuf>,
    /// Do not read or write the disk cache.
    #[arg(long)]
    no_cache: bool,
    /// Write a JSON report (per node id, type, status, ms, output summaries; total_ms).
    #[arg(long)]
    report: Option<PathBuf>,
    /// No progress bars or table.
    #[arg(short, long)]
    quiet: bool,
}

#[derive(Subcommand)]
enum Cmd {
    /// Evaluate a graph (all sinks, or --target nodes).
    Eval {
        graph: PathBuf,
        #[command(flatten)]
        args: EvalArgs,
    },
    /// Re-evaluate whenever the graph file or an input file it reads changes.
    Watch {
        graph: PathBuf,
        #[command(flatten)]
        args: EvalArgs,
    },
    /// Check a graph without evaluating it.
    Validate { graph: PathBuf },
    /// List node types and groups, or show one type's (or group's) ports and params.
    Nodes {
        type_name: Option<String>,
        /// Where groups are looked for: the `groups/` folders a graph in this folder would search (and
        /// `T4D_GROUP_PATH`). Default: `graphs/` if the working directory has one, else the working directory.
        #[arg(long, value_name = "DIR")]
        groups: Option<PathBuf>,
    },
    /// Print the graph in Graphviz dot format.
    Dot { graph: PathBuf },
    /// Evaluate several graphs with one shared cache and print a Table-1 style comparison (PJE, RE, LPE, time).
    Compare {
        graphs: Vec<PathBuf>,
        #[command(flatten)]
        args: EvalArgs,
        /// Evaluate the (one) graph once per type of node ID: `ID=A,B,C`, each a node type, a group
        /// (`group:skeleton/zhang.ron`) or the short name of a group with the node's ports (`zhang`), e.g.
        /// `--swap skeleton=ours,zhang,le`. Output paths get `_A`, `_B` … added to their file names.
        #[arg(long, value_name = "ID=A,B,…")]
        swap: Option<String>,
        /// Print JSON instead of markdown.
        #[arg(long)]
        json: bool,
    },
    /// The quality suite: every case of SUITE (a RON file, e.g. suites/quality.ron) through every method's graph,
    /// one shared cache; prints the table and writes OUT/table.md, OUT/results.json and OUT/plot.png.
    Suite {
        suite: PathBuf,
        /// Only this half (`tuning` or `check`).
        #[arg(long, value_parser = ["tuning", "check"])]
        half: Option<String>,
        /// Only these cases (repeatable).
        #[arg(long = "case")]
        cases: Vec<String>,
        /// Only these methods (repeatable).
        #[arg(long = "method")]
        methods: Vec<String>,
        /// Add a method NAME=GRAPH (path from the working directory), e.g. `oracle=graphs/eval_oracle.ron`
        /// (repeatable; a variant's graph must keep eval.ron's node ids).
        #[arg(long = "with", value_name = "NAME=GRAPH")]
        with: Vec<String>,
        /// Output folder (default: out/suite/<suite name>/).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Disk cache folder (default: `.t4d-cache/` beside the suite file).
        #[arg(long, conflicts_with = "no_cache")]
        cache_dir: Option<PathBuf>,
        /// Do not read or write the disk cache.
        #[arg(long)]
        no_cache: bool,
    },
    /// A dataset: every case of MANIFEST (a RON list of graphs and overrides) into OUT/<case-id>/, several at once
    /// with one shared cache, then OUT/summary.csv, summary.md and plot.png; or one case (--index, for a cluster's
    /// array task), the summary alone (--collect), or a Slurm job array (--slurm [--submit]).
    /// Exit codes: 0 ok, 1 a case failed on bad input, 2 invalid manifest or usage, 75 transient (retry).
    Batch(batch::BatchArgs),
    /// Benchmarks (median, min and max over repetitions): `overhead` (runtime cost of a cached 200-node graph),
    /// `nicp` (NICP frames per second on a synthetic 12k-vertex bend: ~300 nodes, 5000 samples, default params),
    /// `noop` (a new process on an unchanged disk cache, and after an SSDR edit; graphs/eval.ron at 40 frames),
    /// `ssdr` (SSDR alone on the main job's trajectories) or `e2e` (graphs/eval.ron at 120 frames, cold).
    Bench {
        #[arg(default_value = "overhead")]
        what: String,
        /// Number of nodes for `overhead` (at least 1).
        #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..100_000))]
        nodes: u64,
        /// Repetitions (default: 20 for `overhead`, 3 for `nicp`, 5 for `noop` and `ssdr`, 1 for `e2e`).
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
        reps: Option<u64>,
        /// Frames: registered per repetition for `nicp` (default 20); the source clip's length for `noop` (40),
        /// `ssdr` (the graph's own) and `e2e` (120).
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..100_000))]
        frames: Option<u64>,
        /// The graph for `noop`, `ssdr` and `e2e` (defaults: graphs/eval.ron, graphs/transfer4d.ron,
        /// graphs/eval.ron).
        #[arg(long)]
        graph: Option<PathBuf>,
        /// Also print the figures as one JSON object.
        #[arg(long)]
        json: bool,
    },
}

fn main() {
    let cli = Cli::parse();
    let code = match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            2
        }
    };
    std::process::exit(code);
}

fn run(cli: Cli) -> Result<i32> {
    let registry = Arc::new(t4d_nodes::registry());
    match cli.cmd {
        Cmd::Eval { graph, args } => {
            let g = load_graph(&graph, &registry, &args)?;
            let ev = evaluator(&registry, &graph, &args);
            let res = evaluate(&ev, &g, &args)?;
            finish(&res, &args)
        }
        Cmd::Watch { graph, args } => watch(&graph, &registry, &args),
        Cmd::Validate { graph } => {
            let g = Graph::load(&graph).map_err(anyhow::Error::new)?;
            g.validate(&registry).map_err(anyhow::Error::new)?;
            println!(
                "{}: ok ({} nodes, {} wires)",
                graph.display(),
                g.nodes.len(),
                g.wires.len()
            );
            Ok(0)
        }
        Cmd::Nodes { type_name, groups } => {
            let dir = groups.unwrap_or_else(|| {
                let g = PathBuf::from("graphs");
                if g.is_dir() {
                    g
                } else {
                    PathBuf::from(".")
                }
            });
            print_nodes(&registry, type_name.as_deref(), &dir)?;
            Ok(0)
        }
        Cmd::Dot { graph } => {
            let g = Graph::load(&graph).map_err(anyhow::Error::new)?;
            print!("{}", dot(&g, &registry));
            Ok(0)
        }
        Cmd::Compare {
            graphs,
            args,
            json,
            swap,
        } => compare(&graphs, &registry, &args, json, swap.as_deref()),
        Cmd::Batch(args) => Ok(batch::run(&registry, &args)),
        Cmd::Suite {
            suite,
            half,
            cases,
            methods,
            with,
            out,
            cache_dir,
            no_cache,
        } => {
            let out = out.unwrap_or_else(|| {
                let stem = suite.file_stem().map(|s| s.to_string_lossy().into_owned());
                PathBuf::from("out/suite").join(stem.unwrap_or_else(|| "suite".into()))
            });
            let out = std::env::current_dir().unwrap_or_default().join(out);
            let mut extra = Vec::new();
            for w in &with {
                let (name, g) = w
                    .split_once('=')
                    .with_context(|| format!("--with {w:?}: expected NAME=GRAPH"))?;
                let g = std::path::absolute(g).with_context(|| format!("--with {w:?}"))?;
                extra.push((name.to_string(), g));
            }
            let s = suite::Suite::load(&suite, &registry, &out, &extra)?;
            let cache = if no_cache {
                Cache::memory_only()
            } else {
                Cache::with_disk(cache_dir.unwrap_or_else(|| s.dir.join(".t4d-cache")))
            };
            let sel = suite::Selection {
                half: half.map(|h| {
                    if h == "check" {
                        suite::Half::Check
                    } else {
                        suite::Half::Tuning
                    }
                }),
                cases,
                methods,
            };
            let rows = s.run(&registry, Arc::new(cache), &sel)?;
            let table = suite::markdown(&s.file, &rows);
            println!("{table}");
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let mut legend = String::new();
            for ((m, _), (_, colour)) in s.file.methods.iter().zip(common::COLOURS.iter().cycle()) {
                legend += &format!("{m} {colour}, ");
            }
            for (key, name) in [("re_ratio", "plot_re.png"), ("lpe_ratio", "plot_lpe.png")] {
                let png = suite::plot(&s.file, &rows, key, 2.0)?;
                t4d_runtime::write_atomic(&out.join(name), &png)?;
            }
            let md = format!(
                "# {}\n\n{}\n\n## Cases\n\n{}\n## Results\n{table}\n## Plots\n\nRE and LPE over the no-motion floor \
                 per case (numbered in table order; tuning half, then check half) and method ({}): the dashed lines \
                 are the floor (1) and the goal (0.5); bars are clipped at 2.\n\n![RE / floor](plot_re.png)\n\n\
                 ![LPE / floor](plot_lpe.png)\n",
                suite.display(),
                s.file.description,
                suite::case_table(&s.file),
                legend.trim_end_matches(", ")
            );
            t4d_runtime::write_atomic(&out.join("table.md"), md.as_bytes())?;
            t4d_runtime::write_atomic(
                &out.join("results.json"),
                serde_json::to_string_pretty(&rows)?.as_bytes(),
            )?;
            println!(
                "wrote {}/table.md, results.json, plot_re.png and plot_lpe.png",
                out.display()
            );
            Ok(if rows.iter().all(|r| r.ok) { 0 } else { 1 })
        }
        Cmd::Bench {
            what,
            nodes,
            reps,
            frames,
            graph,
            json,
        } => bench::run(
            &registry,
            &bench::BenchArgs {
                what,
                nodes: nodes as usize,
                reps: reps.map(|r| r as usize),
                frames: frames.map(|f| f as usize),
                graph,
                json,
            },
        ),
    }
}

fn load_graph(path: &Path, registry: &Registry, args: &EvalArgs) -> Result<Graph> {
    let mut g = Graph::load(path).map_err(anyhow::Error::new)?;
    let cwd = std::env::current_dir().unwrap_or_default();
    for s in &args.set {
        g.set_param_cli(registry, s, &cwd)
            .map_err(anyhow::Error::msg)?;
    }
    g.validate(registry).map_err(anyhow::Error::new)?;
    Ok(g)
}

fn evaluator(registry: &Arc<Registry>, graph: &Path, args: &EvalArgs) -> Evaluator {
    let dir = (!args.no_cache).then(|| {
        args.cache_dir
            .clone()
            .unwrap_or_else(|| graph.parent().unwrap_or(Path::new(".")).join(".t4d-cache"))
    });
    // The report needs only what a disk hit knows without loading (summaries, metrics): load nothing else.
    Evaluator::new(registry.clone(), Arc::new(common::open_cache(dir))).with_target_loading(false)
}

/// Progress bars for cooking nodes, driven by runtime events.
fn progress_sink(quiet: bool) -> (EventSink, Arc<Mutex<BTreeMap<String, ProgressBar>>>) {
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

fn warning_line(node: &str, message: &str) -> String {
    if node.is_empty() {
        format!("warning: {message}")
    } else {
        format!("warning: node `{node}`: {message}")
    }
}

fn evaluate(ev: &Evaluator, g: &Graph, args: &EvalArgs) -> Result<EvalResult> {
    let (sink, _bars) = progress_sink(args.quiet);
    let mut ev2 =
        Evaluator::new(ev.registry().clone(), ev.cache().clone()).with_target_loading(false);
    ev2.set_events(sink);
    ev2.evaluate(g, &args.target).map_err(anyhow::Error::new)
}

fn finish(res: &EvalResult, args: &EvalArgs) -> Result<i32> {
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

fn watch(path: &Path, registry: &Arc<Registry>, args: &EvalArgs) -> Result<i32> {
    let ev = evaluator(registry, path, args);
    let (tx, rx) = std::sync::mpsc::channel::<Vec<PathBuf>>();
    let mut watcher = notify::recommended_watcher(move |r: notify::Result<notify::Event>| {
        if let Ok(e) = r {
            if !matches!(e.kind, notify::EventKind::Access(_)) {
                let _ = tx.send(e.paths);
            }
        }
    })
    .context("starting the file watcher")?;
    let abs = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    // Files are watched through their folder, so that editors that save by rename keep being seen.
    let mut wanted: Vec<PathBuf> = vec![abs(path)];
    let mut watched: Vec<PathBuf> = Vec::new();
    let mut last_good = false;
    let is_hit = |paths: &[PathBuf], wanted: &[PathBuf]| {
        paths.iter().any(|p| {
            let p = abs(p);
            wanted
                .iter()
                .any(|w| p == *w || (w.is_dir() && p.starts_with(w)))
        })
    };
    loop {
        match load_graph(path, registry, args) {
            Ok(g) => {
                // Evaluate on a worker; an edit of a watched file meanwhile cancels it (a long NICP is not
                // finished for inputs that are already stale) and starts over.
                t4d_runtime::watch::rearm(
                    &mut watched,
                    &t4d_runtime::watch::watch_targets(&wanted),
                    |op| apply_watch(&mut watcher, op),
                );
                let (sink, _bars) = progress_sink(args.quiet);
                let mut ev2 = Evaluator::new(ev.registry().clone(), ev.cache().clone())
                    .with_target_loading(false);
                ev2.set_events(sink);
                let cancel = ev2.cancel_token();
                let mut superseded = false;
                let outcome = std::thread::scope(|s| {
                    let job = s.spawn(|| ev2.evaluate(&g, &args.target));
                    while !job.is_finished() {
                        if let Ok(paths) = rx.recv_timeout(Duration::from_millis(100)) {
                            if is_hit(&paths, &wanted) && !superseded {
                                superseded = true;
                                cancel.cancel();
                            }
                        }
                    }
                    job.join()
                });
                if superseded {
                    println!("inputs changed during the evaluation: cancelled, starting over");
                    std::thread::sleep(Duration::from_millis(300));
                    while rx.try_recv().is_ok() {}
                    continue;
                }
                let outcome = match outcome {
                    Ok(r) => r.map_err(anyhow::Error::new),
                    Err(_) => Err(anyhow::anyhow!("internal: the evaluation thread panicked")),
                };
                match outcome {
                    Ok(res) => {
                        // A failed report write is an error to show, not a reason to stop watching.
                        if let Err(e) = finish(&res, args) {
                            eprintln!("error: {e:#}");
                        }
                        wanted = res.input_files.iter().map(|p| abs(p)).collect();
                        wanted.push(abs(path));
                    }
                    Err(e) => eprintln!("error: {e:#}"),
                }
                last_good = true;
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                if last_good {
                    eprintln!("(keeping the last good result; fix the graph and save)");
                }
            }
        }
        t4d_runtime::watch::rearm(
            &mut watched,
            &t4d_runtime::watch::watch_targets(&wanted),
            |op| apply_watch(&mut watcher, op),
        );
        println!(
            "watching {} input(s) for changes (Ctrl-C to stop)",
            wanted.len()
        );
        // Block until a wanted file changes, then debounce.
        loop {
            let Ok(paths) = rx.recv() else { return Ok(0) };
            if is_hit(&paths, &wanted) {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(300));
        while rx.try_recv().is_ok() {}
    }
}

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

fn print_nodes(registry: &Registry, type_name: Option<&str>, groups_dir: &Path) -> Result<()> {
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

fn dot(g: &Graph, registry: &Registry) -> String {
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

fn compare(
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

/// Carry out one [`t4d_runtime::watch::WatchOp`] on a notify watcher; true when it succeeded.
fn apply_watch(w: &mut impl notify::Watcher, op: t4d_runtime::watch::WatchOp) -> bool {
    match op {
        t4d_runtime::watch::WatchOp::Unwatch(p) => w.unwatch(p).is_ok(),
        t4d_runtime::watch::WatchOp::Watch(p, true) => {
            w.watch(p, notify::RecursiveMode::Recursive).is_ok()
        }
        t4d_runtime::watch::WatchOp::Watch(p, false) => {
            w.watch(p, notify::RecursiveMode::NonRecursive).is_ok()
        }
    }
}

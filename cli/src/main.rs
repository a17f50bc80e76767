//! `t4d-graph`: evaluate, watch, validate and inspect t4d node graphs.
//!
//! This file holds the command line (clap) and the dispatch; each subcommand lives in its module: `eval`
//! (also what `watch` and `compare` share), `watch`, `inspect` (`nodes`, `dot`), `compare`, `suite`, `batch`, `bench`.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;
use clap::{Parser, Subcommand};
use t4d_runtime::Graph;

mod batch;
mod bench;
mod common;
mod compare;
mod eval;
mod inspect;
mod suite;
mod watch;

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

// The `suite` subcommand's arguments (no doc comment here: the subcommand's help is the variant's).
#[derive(clap::Args)]
struct SuiteArgs {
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
    Suite(SuiteArgs),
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
    // Library diagnostics go through `log`: `T4D_LOG=debug` (or `embed=debug`, env_logger's filter syntax)
    // prints them; warnings by default.
    env_logger::Builder::new()
        .filter_level(log::LevelFilter::Warn)
        .parse_env("T4D_LOG")
        .format_timestamp(None)
        .init();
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
            let g = eval::load_graph(&graph, &registry, &args)?;
            let ev = eval::evaluator(&registry, &graph, &args);
            let res = eval::evaluate(&ev, &g, &args)?;
            eval::finish(&res, &args)
        }
        Cmd::Watch { graph, args } => watch::watch(&graph, &registry, &args),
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
            inspect::print_nodes(&registry, type_name.as_deref(), &dir)?;
            Ok(0)
        }
        Cmd::Dot { graph } => {
            let g = Graph::load(&graph).map_err(anyhow::Error::new)?;
            print!("{}", inspect::dot(&g, &registry));
            Ok(0)
        }
        Cmd::Compare {
            graphs,
            args,
            json,
            swap,
        } => compare::compare(&graphs, &registry, &args, json, swap.as_deref()),
        Cmd::Batch(args) => Ok(batch::run(&registry, &args)),
        Cmd::Suite(args) => suite::command(&registry, args),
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

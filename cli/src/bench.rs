//! `t4d-graph bench …`: benchmarks, not timed tests (issue 14). Each prints the median, min and max over its
//! repetitions and, with `--json`, one machine-readable object on stdout.
//!
//! - `overhead`: the runtime's own cost on a cached graph of trivial nodes.
//! - `nicp`: NICP frames per second on a synthetic bend.
//! - `noop`: a new process (fresh evaluator and cache handle) on an unchanged disk cache, and the re-evaluation
//!   after an `ssdr_iterations` edit as a fraction of a cold run.
//! - `ssdr`: SSDR alone on the main job's trajectories (its inputs loaded once, the cook timed).
//! - `e2e`: a whole graph cold, without a cache (default: `graphs/eval.ron` at 120 frames), with peak RSS.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{anyhow, bail, ensure, Result};
use t4d_runtime::{
    Cache, CookCtx, EvalResult, Evaluator, EventLog, Graph, Inputs, NodeStatus, ParamMap, Registry,
};

/// With `--json` the human-readable lines go to stderr, so that stdout holds the JSON object alone.
static JSON: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

macro_rules! out {
    ($($t:tt)*) => {
        if JSON.load(std::sync::atomic::Ordering::Relaxed) {
            eprintln!($($t)*)
        } else {
            println!($($t)*)
        }
    };
}

/// Median, min and max of some samples.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Stats {
    pub median: f64,
    pub min: f64,
    pub max: f64,
    pub n: usize,
}

impl Stats {
    pub fn of(v: &[f64]) -> Stats {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        Stats {
            median: s.get(s.len() / 2).copied().unwrap_or(f64::NAN),
            min: s.first().copied().unwrap_or(f64::NAN),
            max: s.last().copied().unwrap_or(f64::NAN),
            n: s.len(),
        }
    }
    fn line(&self, unit: &str) -> String {
        format!(
            "median {:.2} {unit} (min {:.2}, max {:.2}, {} repetitions)",
            self.median, self.min, self.max, self.n
        )
    }
}

/// What the `bench` subcommand was given.
pub struct BenchArgs {
    pub what: String,
    pub nodes: usize,
    pub reps: Option<usize>,
    pub frames: Option<usize>,
    pub graph: Option<PathBuf>,
    pub json: bool,
}

pub fn run(registry: &Arc<Registry>, a: &BenchArgs) -> Result<i32> {
    JSON.store(a.json, std::sync::atomic::Ordering::Relaxed);
    let report = match a.what.as_str() {
        "overhead" => overhead(registry, a.nodes, a.reps.unwrap_or(20))?,
        "nicp" => nicp(a.frames.unwrap_or(20), a.reps.unwrap_or(3))?,
        "noop" => noop(
            registry,
            &graph_or(a, "graphs/eval.ron"),
            a.frames.unwrap_or(40),
            a.reps.unwrap_or(5),
        )?,
        "ssdr" => ssdr(
            registry,
            &graph_or(a, "graphs/transfer4d.ron"),
            a.frames,
            a.reps.unwrap_or(5),
        )?,
        "e2e" => e2e(
            registry,
            &graph_or(a, "graphs/eval.ron"),
            a.frames.unwrap_or(120),
            a.reps.unwrap_or(1),
        )?,
        other => bail!("unknown benchmark `{other}` (available: overhead, nicp, noop, ssdr, e2e)"),
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(0)
}

fn graph_or(a: &BenchArgs, default: &str) -> PathBuf {
    a.graph.clone().unwrap_or_else(|| PathBuf::from(default))
}

/// Load a graph, set its source's frame count, and move its outputs into `out` (a benchmark never writes over
/// the user's results).
fn bench_graph(
    registry: &Registry,
    path: &Path,
    frames: Option<usize>,
    out: &Path,
) -> Result<Graph> {
    let mut g = Graph::load_valid(path, registry).map_err(anyhow::Error::new)?;
    if let Some(f) = frames {
        ensure!(
            g.nodes.contains_key("source"),
            "{}: --frames needs a node `source`",
            path.display()
        );
        g.set_param_cli(registry, &format!("source.frames={f}"), Path::new("."))
            .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    }
    crate::batch::manifest::redirect_outputs(&mut g, registry, out);
    Ok(g)
}

fn must_succeed(r: &EvalResult, what: &str) -> Result<()> {
    for (id, n) in &r.nodes {
        if let NodeStatus::Failed { error } = &n.status {
            bail!("{what}: node `{id}` ({}): {error}", n.type_name);
        }
    }
    ensure!(r.ok(), "{what}: the evaluation did not succeed");
    Ok(())
}

/// A benchmark's scratch folder, removed when it goes out of scope (on errors too).
struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = PathBuf;
    fn deref(&self) -> &PathBuf {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn temp_dir(tag: &str) -> Result<Scratch> {
    let dir = std::env::temp_dir().join(format!("t4d-bench-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    Ok(Scratch(dir))
}

/// A new "process" on the cache folder: a fresh evaluator and cache handle (no memory cache, no file-digest
/// memo), reporting only, as `t4d-graph eval` does.
fn fresh(registry: &Arc<Registry>, cache_dir: &Path, log: &EventLog) -> Evaluator {
    Evaluator::new(registry.clone(), Arc::new(Cache::with_disk(cache_dir)))
        .with_target_loading(false)
        .with_events(log.sink())
}

fn noop(
    registry: &Arc<Registry>,
    path: &Path,
    frames: usize,
    reps: usize,
) -> Result<serde_json::Value> {
    let dir = temp_dir("noop")?;
    let cache_dir = dir.join(".t4d-cache");
    let g = bench_graph(registry, path, Some(frames), &dir)?;
    let log = EventLog::new();
    let t0 = Instant::now();
    let r = fresh(registry, &cache_dir, &log).evaluate(&g, &[])?;
    let cold_ms = t0.elapsed().as_secs_f64() * 1e3;
    must_succeed(&r, "cold run")?;
    let ssdr_iterations = ssdr_iterations_of(&g, registry)?;

    let (mut noop_ms, mut edit_ms) = (Vec::new(), Vec::new());
    let (mut loaded, mut loaded_edit, mut cooked_edit) = (0, 0, Vec::new());
    for rep in 0..reps.max(1) {
        // Nothing changed: load, validate and evaluate the graph file in a new process.
        let log = EventLog::new();
        let t0 = Instant::now();
        let g2 = bench_graph(registry, path, Some(frames), &dir)?;
        let r = fresh(registry, &cache_dir, &log).evaluate(&g2, &[])?;
        noop_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        must_succeed(&r, "no-op run")?;
        ensure!(
            log.cooked().is_empty(),
            "no-op run cooked {:?}",
            log.cooked()
        );
        loaded = log.loaded().len();
        // An SSDR edit (a new iteration count each time, so never cached).
        let log = EventLog::new();
        // Its outputs go elsewhere: written over the unchanged graph's, they would (rightly) make its next
        // run cook the sinks again.
        let mut g3 = bench_graph(registry, path, Some(frames), &dir.join("edit"))?;
        g3.set_param_cli(
            registry,
            &format!(
                "skeleton.ssdr_iterations={}",
                ssdr_iterations + 1 + rep as i64
            ),
            Path::new("."),
        )
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
        let t0 = Instant::now();
        let r = fresh(registry, &cache_dir, &log).evaluate(&g3, &[])?;
        edit_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        must_succeed(&r, "ssdr edit")?;
        loaded_edit = log.loaded().len();
        cooked_edit = log.cooked();
    }
    let (n, e) = (Stats::of(&noop_ms), Stats::of(&edit_ms));
    out!(
        "noop benchmark: {} ({frames} frames), cold {cold_ms:.0} ms",
        path.display()
    );
    out!(
        "  new process, nothing changed: {} ; values loaded: {loaded}",
        n.line("ms")
    );
    out!(
        "  new process, skeleton.ssdr_iterations edited: {} = {:.1} % of cold; values loaded: {loaded_edit}; cooked: {}",
        e.line("ms"),
        100.0 * e.median / cold_ms,
        cooked_edit.join(", ")
    );
    Ok(serde_json::json!({
        "bench": "noop", "graph": path, "frames": frames, "cold_ms": cold_ms,
        "noop_ms": n, "noop_values_loaded": loaded,
        "ssdr_edit_ms": e, "ssdr_edit_fraction_of_cold": e.median / cold_ms,
        "ssdr_edit_values_loaded": loaded_edit, "ssdr_edit_cooked": cooked_edit,
    }))
}

/// The graph's SSDR iteration count (the skeleton group's `ssdr_iterations`, else SSDR's default).
fn ssdr_iterations_of(g: &Graph, registry: &Registry) -> Result<i64> {
    let flat = g.flatten(registry).map_err(anyhow::Error::new)?;
    let decl = flat
        .graph
        .nodes
        .get("skeleton/ssdr")
        .ok_or_else(|| anyhow!("the graph has no `skeleton` group with an SSDR node `ssdr`"))?;
    let info = registry
        .info("SSDR")
        .ok_or_else(|| anyhow!("SSDR is not registered"))?;
    let spec = info
        .params
        .iter()
        .find(|p| p.name == "iterations")
        .ok_or_else(|| anyhow!("SSDR has no param `iterations`"))?;
    match decl.params.get("iterations").unwrap_or(&spec.default) {
        t4d_runtime::ParamValue::Int(i) => Ok(*i),
        other => bail!("SSDR `iterations` is {other:?}"),
    }
}

fn ssdr(
    registry: &Arc<Registry>,
    path: &Path,
    frames: Option<usize>,
    reps: usize,
) -> Result<serde_json::Value> {
    let dir = temp_dir("ssdr")?;
    let g = bench_graph(registry, path, frames, &dir)?;
    let flat = g.flatten(registry).map_err(anyhow::Error::new)?;
    let id = "skeleton/ssdr";
    let decl = flat
        .graph
        .nodes
        .get(id)
        .ok_or_else(|| anyhow!("{}: no SSDR node `{id}`", path.display()))?;
    let ev = Evaluator::new(registry.clone(), Arc::new(Cache::memory_only()));
    let t0 = Instant::now();
    let r = ev.evaluate(&g, &[id.to_string()])?;
    must_succeed(&r, "upstream of SSDR")?;
    let upstream_ms = t0.elapsed().as_secs_f64() * 1e3;
    let mut values = BTreeMap::new();
    for w in flat.graph.wires.iter().filter(|w| w.to.node == id) {
        let v = ev
            .value(&r, &w.from.node, &w.from.port)
            .map_err(|e| anyhow!("{e}"))?;
        values.insert(w.to.port.clone(), v);
    }
    let (node, info) = registry
        .get(&decl.type_name)
        .ok_or_else(|| anyhow!("SSDR is not registered"))?;
    let mut params = ParamMap::new();
    for spec in &info.params {
        let v = decl.params.get(spec.name).unwrap_or(&spec.default).clone();
        params.insert(spec.name.to_string(), v);
    }
    let mut ms = Vec::new();
    let mut summary = String::new();
    for _ in 0..reps.max(1) {
        let ctx = CookCtx::standalone(id, params.clone());
        let inputs = Inputs::from_values(values.clone());
        let t0 = Instant::now();
        let out = node.cook(&ctx, &inputs).map_err(|e| anyhow!("SSDR: {e}"))?;
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
        summary = out
            .iter()
            .map(|(_, v)| v.summary().to_string())
            .collect::<Vec<_>>()
            .join("; ");
    }
    let s = Stats::of(&ms);
    let traj = values
        .get("trajectory")
        .map(|v| v.summary().to_string())
        .unwrap_or_default();
    out!(
        "ssdr benchmark: {} (upstream evaluated once in {upstream_ms:.0} ms), {} threads",
        path.display(),
        rayon::current_num_threads()
    );
    out!("  input: {traj}");
    out!("  SSDR cook: {}", s.line("ms"));
    out!("  output: {summary}");
    Ok(
        serde_json::json!({ "bench": "ssdr", "graph": path, "ssdr_ms": s, "input": traj, "output": summary }),
    )
}

/// Peak resident set of this process so far, in MB (Linux; NaN elsewhere).
fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn e2e(
    registry: &Arc<Registry>,
    path: &Path,
    frames: usize,
    reps: usize,
) -> Result<serde_json::Value> {
    let dir = temp_dir("e2e")?;
    let g = bench_graph(registry, path, Some(frames), &dir)?;
    let mut ms = Vec::new();
    let mut per_node: BTreeMap<String, f64> = BTreeMap::new();
    for _ in 0..reps.max(1) {
        let ev = Evaluator::new(registry.clone(), Arc::new(Cache::memory_only()));
        let t0 = Instant::now();
        let r = ev.evaluate(&g, &[])?;
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
        must_succeed(&r, "cold run")?;
        for (id, n) in r
            .nodes
            .iter()
            .filter(|(_, n)| !t4d_runtime::is_group_type(&n.type_name))
        {
            *per_node.entry(id.clone()).or_default() += n.timing.cook_ms;
        }
    }
    let s = Stats::of(&ms);
    let rss = peak_rss_mb();
    let n = ms.len() as f64;
    let mut top: Vec<(String, f64)> = per_node.into_iter().map(|(k, v)| (k, v / n)).collect();
    top.sort_by(|a, b| b.1.total_cmp(&a.1));
    out!(
        "e2e benchmark: {} at {frames} frames, cold, no cache, {} threads",
        path.display(),
        rayon::current_num_threads()
    );
    out!("  end to end: {}", s.line("ms"));
    out!("  peak RSS: {rss:.0} MB");
    let shown: Vec<String> = top
        .iter()
        .take(6)
        .map(|(k, v)| format!("{k} {v:.0} ms"))
        .collect();
    out!("  slowest nodes (mean cook): {}", shown.join(", "));
    Ok(
        serde_json::json!({ "bench": "e2e", "graph": path, "frames": frames, "ms": s, "peak_rss_mb": rss,
        "cook_ms": top.into_iter().collect::<BTreeMap<_, _>>() }),
    )
}

/// NICP throughput: register `frames` frames of the synthetic bend (`t4d_nodes::nicp::synthetic::bench_sequence`)
/// with the default params, `reps` times; frames per second of the median repetition (kd-trees, normals, solve and
/// the output positions included; the deformation graph is built once, outside the timing).
fn nicp(frames: usize, reps: usize) -> Result<serde_json::Value> {
    use t4d_nodes::nicp::{synthetic::bench_sequence, track, NicpParams};
    let (mesh, clouds) = bench_sequence(frames + 1);
    let graph = t4d_nodes::deform_graph::build_deform_graph(&mesh, 0.05, 8, 4)
        .map_err(|e| anyhow!("DeformGraphBuild: {e}"))?;
    let p = NicpParams::default();
    let mut secs = Vec::new();
    let mut last = None;
    for _ in 0..reps.max(1) {
        let t0 = Instant::now();
        let traj = track(&mesh, &graph, &clouds, &p).map_err(|e| anyhow!("NICP: {e}"))?;
        secs.push(t0.elapsed().as_secs_f64());
        last = traj.stats.last().cloned();
    }
    secs.sort_by(f64::total_cmp);
    let med = secs[secs.len() / 2];
    let diag = t4d_nodes::geom::bbox_diagonal(&mesh.positions);
    out!(
        "nicp benchmark: {} vertices, {} nodes, {} samples, {} points/frame, {} threads, {} iterations/frame",
        mesh.positions.len(),
        graph.nodes.len(),
        p.samples.min(mesh.positions.len()),
        clouds.frames[1].points.len(),
        rayon::current_num_threads(),
        p.iterations
    );
    out!(
        "  {frames} frames: median {med:.3} s = {:.1} fps (best {:.1} fps, {} repetitions)",
        frames as f64 / med,
        frames as f64 / secs[0],
        secs.len()
    );
    if let Some(s) = &last {
        out!(
            "  last frame: residual {:.2e} ({:.3} % of the diagonal), {} iterations, inliers {:.1} %",
            s.residual,
            100.0 * s.residual / diag,
            s.iterations,
            100.0 * s.inlier_fraction
        );
    }
    let fps: Vec<f64> = secs.iter().map(|s| frames as f64 / s).collect();
    Ok(
        serde_json::json!({ "bench": "nicp", "frames": frames, "vertices": mesh.positions.len(),
        "nodes": graph.nodes.len(), "fps": Stats::of(&fps), "seconds": Stats::of(&secs),
        "last_residual_pct": last.map(|s| 100.0 * s.residual / diag) }),
    )
}

/// Runtime overhead: a graph of `n` trivial nodes (a binary tree of Add over Constants), all cached.
fn overhead(registry: &Arc<Registry>, n: usize, reps: usize) -> Result<serde_json::Value> {
    let dir = temp_dir("overhead")?;
    let path = dir.join("overhead.ron");
    std::fs::write(&path, overhead_graph(n))?;
    let cache_dir = dir.join(".t4d-cache");
    let cold = {
        let t0 = Instant::now();
        let g = Graph::load_valid(&path, registry).map_err(anyhow::Error::new)?;
        let ev = Evaluator::new(registry.clone(), Arc::new(Cache::with_disk(&cache_dir)));
        let r = ev.evaluate(&g, &[]).map_err(anyhow::Error::new)?;
        if !r.ok() {
            bail!("benchmark graph failed");
        }
        t0.elapsed().as_secs_f64() * 1e3
    };
    let mut mem = Vec::new();
    let mut disk = Vec::new();
    let ev = Evaluator::new(registry.clone(), Arc::new(Cache::with_disk(&cache_dir)));
    ev.evaluate(
        &Graph::load_valid(&path, registry).map_err(anyhow::Error::new)?,
        &[],
    )
    .map_err(anyhow::Error::new)?;
    for _ in 0..reps {
        let t0 = Instant::now();
        let g = Graph::load_valid(&path, registry).map_err(anyhow::Error::new)?;
        let r = ev.evaluate(&g, &[]).map_err(anyhow::Error::new)?;
        mem.push(t0.elapsed().as_secs_f64() * 1e3);
        ensure!(
            r.nodes
                .values()
                .all(|n| matches!(n.status, NodeStatus::Cached { .. })),
            "not all cached"
        );
        let t0 = Instant::now();
        let g = Graph::load_valid(&path, registry).map_err(anyhow::Error::new)?;
        let ev2 = Evaluator::new(registry.clone(), Arc::new(Cache::with_disk(&cache_dir)));
        let r = ev2.evaluate(&g, &[]).map_err(anyhow::Error::new)?;
        disk.push(t0.elapsed().as_secs_f64() * 1e3);
        ensure!(
            r.nodes
                .values()
                .all(|n| matches!(n.status, NodeStatus::Cached { .. })),
            "not all cached"
        );
    }
    let (mem, disk) = (Stats::of(&mem), Stats::of(&disk));
    out!("overhead benchmark: {n} nodes, {reps} repetitions (graph load + validate + evaluate)");
    out!("  cold (all computed, disk writes): {cold:.2} ms");
    out!("  all cached, memory: {}", mem.line("ms"));
    out!("  all cached, new process / disk: {}", disk.line("ms"));
    Ok(
        serde_json::json!({ "bench": "overhead", "nodes": n, "cold_ms": cold, "memory_ms": mem, "disk_ms": disk }),
    )
}

fn overhead_graph(n: usize) -> String {
    let leaves = n.div_ceil(2).max(1);
    let mut nodes = String::new();
    let mut wires = String::new();
    for i in 0..leaves {
        nodes += &format!("    \"c{i}\": (type: \"Constant\", params: {{ \"value\": {i}.0 }}),\n");
    }
    // Sum the leaves pairwise into a tree of Add nodes.
    let mut level: Vec<String> = (0..leaves).map(|i| format!("c{i}")).collect();
    let mut k = 0;
    let mut total = leaves;
    while total < n {
        let mut next = Vec::new();
        let mut i = 0;
        while i < level.len() && total < n {
            let id = format!("add{k}");
            k += 1;
            total += 1;
            nodes += &format!("    \"{id}\": (type: \"Add\", params: {{ \"offset\": 1.0 }}),\n");
            wires += &format!("    (\"{}.out\", \"{id}.a\"),\n", level[i]);
            if i + 1 < level.len() {
                wires += &format!("    (\"{}.out\", \"{id}.b\"),\n", level[i + 1]);
            }
            next.push(id);
            i += 2;
        }
        next.extend(level[i.min(level.len())..].iter().cloned());
        if next.len() == level.len() {
            break;
        }
        level = next;
    }
    format!("// generated by t4d-graph bench overhead\n(\n  version: 1,\n  nodes: {{\n{nodes}  }},\n  wires: [\n{wires}  ],\n)\n")
}

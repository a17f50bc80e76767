//! Pull-based, parallel, cached evaluation.
//!
//! Only the nodes that the requested targets need are evaluated; independent branches cook in parallel
//! (rayon); every node runs at most once per evaluation. A node's cache key is the hash of its type, version,
//! params (files it reads by *content*) and the content digests of its input values, so a node that
//! recomputes to an identical output leaves everything downstream cached (early cutoff).
//!
//! One evaluation, step by step, and the file that holds each step:
//!
//! 1. Validate, inline the groups and check the targets ([`Evaluator::evaluate`], here); a pass that finds a
//!    promised disk value unreadable is run again eagerly ([`Evaluator::evaluate_flat`]).
//! 2. Schedule: the needed nodes in dependency order, each run as soon as its inputs are done (`schedule.rs`).
//! 3. Run one node (`run.rs`, `Evaluator::run_node`), in these steps:
//!    1. inputs: what is known of each upstream output, its data if loaded (`inputs.rs`);
//!    2. key: resolve the params and hash the cache key (`key.rs`); a bypassed node passes its inputs through
//!       (`run.rs`);
//!    3. lookup: the memory cache, then the disk cache's manifest (`lookup.rs`);
//!    4. cook: load the inputs' data (`inputs.rs`), run the node's `cook` and check its outputs (`cook.rs`);
//!    5. store: the outputs in both caches, with the files the cook wrote and read (`store.rs`).
//! 4. Sum up each group node from its members (`groups.rs`).
//!
//! Files: the content digests of the files and folders a key reads, and the sweep of killed runs' temporaries
//! (`files.rs`).

mod cook;
mod files;
mod groups;
mod inputs;
mod key;
mod lookup;
mod run;
mod schedule;
mod store;

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Instant, SystemTime};

use crate::cache::Cache;
use crate::digest::Digest;
use crate::events::{CacheLevel, EventSink};
use crate::graph::{Graph, GraphErrors};
use crate::node::CancelToken;
use crate::port::{OutputMeta, Value};
use crate::registry::Registry;

pub use files::{file_state, TooManyFiles, MAX_FOLDER_FILES};
pub use lookup::LoadError;

use groups::group_result;

/// How a node ended in one evaluation.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub enum NodeStatus {
    Computed { ms: f64 },
    Cached { level: CacheLevel },
    Failed { error: String },
    Blocked { by: String },
    Cancelled,
}

impl NodeStatus {
    pub fn label(&self) -> &'static str {
        match self {
            NodeStatus::Computed { .. } => "computed",
            NodeStatus::Cached {
                level: CacheLevel::Memory,
            } => "cached",
            NodeStatus::Cached {
                level: CacheLevel::Disk,
            } => "cached (disk)",
            NodeStatus::Failed { .. } => "failed",
            NodeStatus::Blocked { .. } => "blocked",
            NodeStatus::Cancelled => "cancelled",
        }
    }
    pub fn ok(&self) -> bool {
        matches!(
            self,
            NodeStatus::Computed { .. } | NodeStatus::Cached { .. }
        )
    }
}

/// The outcome of one node.
#[derive(Clone, Debug)]
pub struct NodeResult {
    pub type_name: String,
    pub status: NodeStatus,
    /// For a failed node: whether the failure may pass on a retry ([`NodeError::is_transient`]: the system
    /// refused to read or write a file), as opposed to bad input or params that fail the same way every time.
    pub transient: bool,
    pub key: Option<Digest>,
    /// The outputs whose data is loaded (every output of a node that cooked or hit the memory cache; of a disk
    /// hit, only those a cooking node or a caller needed: [`Evaluator::value`] loads the others).
    pub outputs: BTreeMap<String, Value>,
    /// What is known of every output, loaded or not: type, digest, summary, details.
    pub meta: BTreeMap<String, OutputMeta>,
    /// Of a group node: the member output behind each of its outputs.
    pub from: BTreeMap<String, (String, String)>,
    pub timing: Timing,
}

/// Where one node's time went, in milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Timing {
    /// Computing the cache key: params, input files' contents, input digests.
    pub hash_ms: f64,
    /// Reading the disk cache: its entry's manifest on a hit, and the values decoded (its inputs' before a
    /// cook, its own when they are loaded).
    pub load_ms: f64,
    /// Running the node's `cook`.
    pub cook_ms: f64,
}

/// The outcome of an evaluation.
#[derive(Clone, Debug, Default)]
pub struct EvalResult {
    pub nodes: BTreeMap<String, NodeResult>,
    /// Input files and folders read by the evaluated nodes (for watching).
    pub input_files: BTreeSet<PathBuf>,
    pub total_ms: f64,
}

impl EvalResult {
    pub fn ok(&self) -> bool {
        self.nodes.values().all(|n| n.status.ok())
    }
    /// A *loaded* output ([`Evaluator::value`] also loads one that a disk hit left on disk).
    pub fn output(&self, node: &str, port: &str) -> Option<&Value> {
        self.nodes.get(node)?.outputs.get(port)
    }
    /// What is known of an output, loaded or not.
    pub fn meta(&self, node: &str, port: &str) -> Option<&OutputMeta> {
        self.nodes.get(node)?.meta.get(port)
    }
    /// Time spent hashing, loading and cooking, summed over the nodes (a group node's, its members' sum, is not
    /// counted again).
    pub fn timing(&self) -> Timing {
        let mut t = Timing::default();
        for r in self
            .nodes
            .values()
            .filter(|r| !crate::group::is_group_type(&r.type_name))
        {
            t.hash_ms += r.timing.hash_ms;
            t.load_ms += r.timing.load_ms;
            t.cook_ms += r.timing.cook_ms;
        }
        t
    }
    /// JSON report: per node id, type, status, ms and output summaries, plus total_ms.
    pub fn report_json(&self) -> serde_json::Value {
        let nodes: Vec<serde_json::Value> = self
            .nodes
            .iter()
            .map(|(id, r)| {
                let ms = match &r.status {
                    NodeStatus::Computed { ms } => *ms,
                    _ => 0.0,
                };
                let mut o = serde_json::json!({ "id": id, "type": r.type_name, "status": r.status.label(), "ms": ms,
                    "hash_ms": r.timing.hash_ms, "load_ms": r.timing.load_ms });
                if let NodeStatus::Failed { error } = &r.status {
                    o["error"] = serde_json::Value::String(error.clone());
                    o["transient"] = serde_json::Value::Bool(r.transient);
                }
                if let NodeStatus::Blocked { by } = &r.status {
                    o["blocked_by"] = serde_json::Value::String(by.clone());
                }
                let outs: serde_json::Map<String, serde_json::Value> =
                    r.meta.iter().map(|(k, v)| (k.clone(), serde_json::Value::String(v.summary.to_string()))).collect();
                o["outputs"] = serde_json::Value::Object(outs);
                let details: serde_json::Map<String, serde_json::Value> =
                    r.meta.iter().filter_map(|(k, v)| v.details.as_ref().map(|d| (k.clone(), d.as_ref().clone()))).collect();
                if !details.is_empty() {
                    o["details"] = serde_json::Value::Object(details);
                }
                o
            })
            .collect();
        let t = self.timing();
        serde_json::json!({ "nodes": nodes, "total_ms": self.total_ms, "ok": self.ok(),
            "hash_ms": t.hash_ms, "load_ms": t.load_ms, "cook_ms": t.cook_ms })
    }
}

/// Evaluates graphs against a registry and a cache; reusable across evaluations (the editor keeps one).
pub struct Evaluator {
    registry: Arc<Registry>,
    cache: Arc<Cache>,
    events: EventSink,
    cancel: CancelToken,
    file_digests: Mutex<HashMap<PathBuf, (SystemTime, u64, Digest)>>,
    /// Folders already swept of killed writers' temporaries by this evaluator.
    swept: Mutex<BTreeSet<PathBuf>>,
    /// Load every disk hit's outputs (else only those a cooking node or a caller needs).
    eager: bool,
    /// Load the targets' outputs on a disk hit (the caller asked for them).
    load_targets: bool,
}

impl Evaluator {
    pub fn new(registry: Arc<Registry>, cache: Arc<Cache>) -> Self {
        Evaluator {
            registry,
            cache,
            events: EventSink::none(),
            cancel: CancelToken::new(),
            file_digests: Mutex::default(),
            swept: Mutex::default(),
            eager: false,
            load_targets: true,
        }
    }
    /// Whether a disk hit of a target loads its outputs (the default: the caller asked for them). A caller that
    /// needs only what is known without the data (summaries, digests, metrics' details: the CLI's report) turns
    /// it off, and a no-op re-evaluation then reads no value at all; [`Evaluator::value`] still loads any.
    pub fn with_target_loading(mut self, load: bool) -> Self {
        self.load_targets = load;
        self
    }
    /// Load the outputs of every disk hit, as a cook would need them (the default loads only the outputs that a
    /// node which must cook reads; [`Evaluator::value`] loads the others on demand).
    pub fn with_eager_loading(mut self, eager: bool) -> Self {
        self.eager = eager;
        self
    }
    pub fn with_events(mut self, events: EventSink) -> Self {
        self.events = events;
        self
    }
    pub fn set_events(&mut self, events: EventSink) {
        self.events = events;
    }
    pub fn events(&self) -> &EventSink {
        &self.events
    }
    /// The token that cancels the evaluation in progress (and later ones, until reset).
    pub fn cancel_token(&self) -> CancelToken {
        self.cancel.clone()
    }
    pub fn reset_cancel(&mut self) {
        self.cancel = CancelToken::new();
    }
    pub fn cache(&self) -> &Arc<Cache> {
        &self.cache
    }
    pub fn registry(&self) -> &Arc<Registry> {
        &self.registry
    }

    /// Validate and evaluate `targets` (all sinks when empty). Groups are inlined first
    /// ([`Graph::flatten`]): their members report as `group/node`, and each group node gets a result of its own
    /// (its outputs, and the status of its members taken together).
    pub fn evaluate(&self, graph: &Graph, targets: &[String]) -> Result<EvalResult, GraphErrors> {
        graph.validate(&self.registry)?;
        let start = Instant::now();
        let flat = graph.flatten(&self.registry)?;
        // All sinks by default: those of the flat graph, so that an inner node of a group that feeds none of its
        // outputs (an inner Export) runs too.
        let targets: Vec<String> = if targets.is_empty() {
            flat.graph.sinks()
        } else {
            targets.to_vec()
        };
        let mut bad = Vec::new();
        let mut flat_targets = Vec::new();
        for t in &targets {
            if let Some(g) = flat.groups.get(t) {
                flat_targets.extend(g.members.iter().cloned());
            } else if flat.graph.nodes.contains_key(t) {
                flat_targets.push(t.clone());
            } else {
                bad.push(crate::graph::GraphError {
                    file: graph
                        .file
                        .as_ref()
                        .map_or_else(|| "<graph>".into(), |f| f.display().to_string()),
                    line: 0,
                    col: 0,
                    message: format!(
                        "--target {t}: no such node{}",
                        crate::graph::suggest(t, graph.nodes.keys().map(String::as_str))
                    ),
                });
            }
        }
        if !bad.is_empty() {
            return Err(GraphErrors(bad));
        }
        let mut res = self.evaluate_flat(&flat.graph, &flat_targets, start);
        res.input_files.extend(graph.group_files());
        for (id, g) in &flat.groups {
            if let Some(r) = group_result(g, &res.nodes) {
                res.nodes.insert(id.clone(), r);
            }
        }
        Ok(res)
    }

    /// Evaluate a validated graph without groups. A pass that finds a disk entry it trusted unreadable when its
    /// data is needed (corrupt or removed meanwhile) is run again eagerly, loading every disk hit, so the entry is
    /// checked and recomputed like any corrupt one.
    fn evaluate_flat(&self, graph: &Graph, targets: &[String], start: Instant) -> EvalResult {
        self.sweep_temps(graph);
        let restart = AtomicBool::new(false);
        let mut res = self.evaluate_pass(graph, targets, start, self.eager, &restart);
        if restart.load(Ordering::SeqCst) {
            let again = AtomicBool::new(false);
            res = self.evaluate_pass(graph, targets, start, true, &again);
        }
        res
    }

    /// The data of one output of an evaluated node: the loaded value, else read from the cache (a disk hit keeps
    /// its outputs on disk until they are needed). Follows a group's outputs to its members.
    pub fn value(&self, res: &EvalResult, node: &str, port: &str) -> Result<Value, LoadError> {
        let (mut node, mut port) = (node.to_string(), port.to_string());
        for _ in 0..64 {
            let r = res
                .nodes
                .get(&node)
                .ok_or_else(|| LoadError::NotEvaluated(node.clone()))?;
            if let Some(v) = r.outputs.get(&port) {
                return Ok(v.clone());
            }
            if let Some((n, p)) = r.from.get(&port) {
                (node, port) = (n.clone(), p.clone());
                continue;
            }
            if !r.status.ok() {
                return Err(LoadError::Failed(node));
            }
            if !r.meta.contains_key(&port) {
                return Err(LoadError::NoOutput { node, port });
            }
            let key = r.key.ok_or_else(|| LoadError::NodeNoKey(node.clone()))?;
            return self
                .load_by_key(&node, &r.type_name, key, &port)
                .map_err(|e| LoadError::Unreadable {
                    node: node.clone(),
                    port: port.clone(),
                    error: Box::new(e),
                });
        }
        Err(LoadError::TooDeep { node, port })
    }
}

/// A node's result before its timing is known: `meta` is that of the loaded `outputs`.
fn node_result(
    type_name: &str,
    status: NodeStatus,
    key: Option<Digest>,
    outputs: BTreeMap<String, Value>,
) -> NodeResult {
    NodeResult {
        type_name: type_name.to_string(),
        status,
        transient: false,
        key,
        meta: outputs.iter().map(|(k, v)| (k.clone(), v.meta())).collect(),
        outputs,
        from: BTreeMap::new(),
        timing: Timing::default(),
    }
}

//! Pull-based, parallel, cached evaluation.
//!
//! Only the nodes that the requested targets need are evaluated; independent branches cook in parallel
//! (rayon); every node runs at most once per evaluation. A node's cache key is the hash of its type, version,
//! params (files it reads by *content*) and the content digests of its input values, so a node that
//! recomputes to an identical output leaves everything downstream cached (early cutoff).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Instant, SystemTime};

use crate::cache::{Cache, DiskMiss, Entry};
use crate::digest::{Digest, KeyHasher};
use crate::events::{CacheLevel, Event, EventSink};
use crate::graph::{Graph, GraphErrors};
use crate::node::{CancelToken, CookCtx, Inputs, NodeError};
use crate::params::{ParamKind, ParamMap, ParamValue};
use crate::port::{OutputMeta, Value};
use crate::registry::Registry;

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

/// One input of a node: what is known of the upstream output, its data if loaded, and where to load it from.
struct InputRef {
    meta: OutputMeta,
    value: Option<Value>,
    from: String,
    from_port: String,
    from_type: String,
    from_key: Option<Digest>,
}

/// The shared state of one evaluation pass.
struct Pass<'a> {
    ev: &'a Evaluator,
    graph: &'a Graph,
    inputs_of: BTreeMap<&'a str, Vec<(&'a str, &'a str, &'a str)>>,
    dependents: HashMap<&'a str, Vec<&'a str>>,
    state: Mutex<HashMap<&'a str, usize>>,
    results: Mutex<BTreeMap<String, NodeResult>>,
    input_files: Mutex<BTreeSet<PathBuf>>,
    /// Load every disk hit's outputs.
    eager: bool,
    /// Nodes whose outputs a disk hit loads (the targets, when the caller wants them).
    load: BTreeSet<&'a str>,
    /// Set when a value a lazy disk hit promised cannot be read: the pass is run again, eagerly.
    restart: &'a AtomicBool,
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

    fn evaluate_pass(
        &self,
        graph: &Graph,
        targets: &[String],
        start: Instant,
        eager: bool,
        restart: &AtomicBool,
    ) -> EvalResult {
        // Needed set: the targets and everything upstream of them.
        let mut inputs_of: BTreeMap<&str, Vec<(&str, &str, &str)>> = BTreeMap::new(); // to_node -> (to_port, from_node, from_port)
        for w in &graph.wires {
            inputs_of
                .entry(&w.to.node)
                .or_default()
                .push((&w.to.port, &w.from.node, &w.from.port));
        }
        let mut needed: BTreeSet<&str> = BTreeSet::new();
        let mut stack: Vec<&str> = targets.iter().map(String::as_str).collect();
        while let Some(n) = stack.pop() {
            if needed.insert(n) {
                for (_, from, _) in inputs_of.get(n).into_iter().flatten() {
                    stack.push(from);
                }
            }
        }
        let order: Vec<String> = graph
            .topological_order()
            .unwrap_or_default()
            .into_iter()
            .filter(|n| needed.contains(n.as_str()))
            .collect();

        // Dependency-driven parallel scheduling.
        let mut deps_left: HashMap<&str, usize> = HashMap::new();
        let mut dependents: HashMap<&str, Vec<&str>> = HashMap::new();
        for n in &order {
            let ups: BTreeSet<&str> = inputs_of
                .get(n.as_str())
                .into_iter()
                .flatten()
                .map(|(_, f, _)| *f)
                .collect();
            deps_left.insert(n.as_str(), ups.len());
            for u in ups {
                dependents.entry(u).or_default().push(n.as_str());
            }
        }
        let ready: Vec<&str> = order
            .iter()
            .map(String::as_str)
            .filter(|n| inputs_of.get(n).is_none_or(|v| v.is_empty()))
            .collect();
        let pass = Pass {
            ev: self,
            graph,
            inputs_of,
            dependents,
            state: Mutex::new(deps_left),
            results: Mutex::new(BTreeMap::new()),
            input_files: Mutex::new(BTreeSet::new()),
            eager,
            load: if self.load_targets {
                targets.iter().map(String::as_str).collect()
            } else {
                BTreeSet::new()
            },
            restart,
        };

        fn run<'a>(pass: &'a Pass<'a>, node: &'a str, scope: &rayon::Scope<'a>) {
            let wires = pass.inputs_of.get(node).map(Vec::as_slice).unwrap_or(&[]);
            let res = pass.ev.run_node(pass, node, wires);
            if let Ok(mut r) = pass.results.lock() {
                r.insert(node.to_string(), res);
            }
            let mut now_ready = Vec::new();
            if let Ok(mut st) = pass.state.lock() {
                for d in pass.dependents.get(node).into_iter().flatten() {
                    if let Some(c) = st.get_mut(d) {
                        *c -= 1;
                        if *c == 0 {
                            now_ready.push(*d);
                        }
                    }
                }
            }
            for d in now_ready {
                scope.spawn(move |s| run(pass, d, s));
            }
        }

        rayon::scope(|s| {
            for n in ready {
                let pass = &pass;
                s.spawn(move |s| run(pass, n, s));
            }
        });
        EvalResult {
            nodes: pass
                .results
                .lock()
                .map(|mut r| std::mem::take(&mut *r))
                .unwrap_or_default(),
            input_files: pass
                .input_files
                .lock()
                .map(|mut f| std::mem::take(&mut *f))
                .unwrap_or_default(),
            total_ms: start.elapsed().as_secs_f64() * 1e3,
        }
    }

    fn run_node(&self, pass: &Pass, id: &str, wires: &[(&str, &str, &str)]) -> NodeResult {
        let decl = &pass.graph.nodes[id];
        let type_name = decl.type_name.clone();
        let result = |status, key, outputs: BTreeMap<String, Value>| NodeResult {
            type_name: type_name.clone(),
            status,
            transient: false,
            key,
            meta: outputs.iter().map(|(k, v)| (k.clone(), v.meta())).collect(),
            outputs,
            from: BTreeMap::new(),
            timing: Timing::default(),
        };
        let Some((node, info)) = self.registry.get(&decl.type_name) else {
            return result(
                NodeStatus::Failed {
                    error: format!("unknown node type `{}`", decl.type_name),
                },
                None,
                BTreeMap::new(),
            );
        };
        let stop = |status: NodeStatus| {
            self.events.emit(match &status {
                NodeStatus::Blocked { by } => Event::Blocked {
                    node: id.to_string(),
                    by: by.clone(),
                },
                _ => Event::Cancelled {
                    node: id.to_string(),
                },
            });
            result(status, None, BTreeMap::new())
        };
        // A pass that will be run again says nothing more.
        if pass.restart.load(Ordering::SeqCst) {
            return result(NodeStatus::Cancelled, None, BTreeMap::new());
        }
        let mut ins = match self.gather_inputs(pass, wires) {
            Ok(ins) => ins,
            Err(status) => return stop(status),
        };
        if self.cancel.is_cancelled() {
            return stop(NodeStatus::Cancelled);
        }
        let t_hash = Instant::now();
        let keyed = self.node_key(pass, decl, info, &ins);
        let hash_ms = t_hash.elapsed().as_secs_f64() * 1e3;
        let (key, params) = match keyed {
            Ok(k) => k,
            Err(error) => {
                self.events.emit(Event::Failed {
                    node: id.to_string(),
                    error: error.clone(),
                });
                let mut r = result(NodeStatus::Failed { error }, None, BTreeMap::new());
                r.timing.hash_ms = hash_ms;
                return r;
            }
        };
        let hit = |level: CacheLevel, outputs: BTreeMap<String, Value>| {
            self.events.emit(Event::CacheHit {
                node: id.to_string(),
                level,
            });
            result(NodeStatus::Cached { level }, Some(key), outputs)
        };

        // Bypass: pass the first input of each output's type through.
        if decl.bypass {
            let mut r = result(
                NodeStatus::Cached {
                    level: CacheLevel::Memory,
                },
                Some(key),
                BTreeMap::new(),
            );
            for o in &info.outputs {
                match info
                    .inputs
                    .iter()
                    .find(|i| i.ty == o.ty)
                    .and_then(|i| ins.get(i.name))
                {
                    Some(i) => {
                        r.meta.insert(o.name.to_string(), i.meta.clone());
                        match &i.value {
                            Some(v) => {
                                r.outputs.insert(o.name.to_string(), v.clone());
                            }
                            // Not loaded: its data is the upstream output's, loaded from there.
                            None => {
                                r.from.insert(
                                    o.name.to_string(),
                                    (i.from.clone(), i.from_port.clone()),
                                );
                            }
                        }
                    }
                    None => {
                        let error = format!(
                            "cannot bypass: no connected input of type {} for output `{}`",
                            o.ty, o.name
                        );
                        self.events.emit(Event::Failed {
                            node: id.to_string(),
                            error: error.clone(),
                        });
                        return result(NodeStatus::Failed { error }, Some(key), BTreeMap::new());
                    }
                }
            }
            self.events.emit(Event::CacheHit {
                node: id.to_string(),
                level: CacheLevel::Memory,
            });
            r.timing.hash_ms = hash_ms;
            return r;
        }

        let note_reads = |read: &[(PathBuf, Digest)]| {
            if let Ok(mut f) = pass.input_files.lock() {
                f.extend(read.iter().map(|(p, _)| p.clone()));
            }
        };
        if let Some(e) = self
            .cache
            .get_memory(&key)
            .filter(|e| e.files_intact() && self.reads_intact(&e.read))
        {
            note_reads(&e.read);
            let mut r = hit(CacheLevel::Memory, e.outputs);
            r.timing.hash_ms = hash_ms;
            return r;
        }
        let t_load = Instant::now();
        if let Some((outputs, meta)) = self.disk_hit(pass, id, info, key, &note_reads) {
            let mut r = hit(CacheLevel::Disk, outputs);
            r.meta = meta;
            r.timing = Timing {
                hash_ms,
                load_ms: t_load.elapsed().as_secs_f64() * 1e3,
                cook_ms: 0.0,
            };
            return r;
        }

        // Cook: every input's data is needed now.
        for (port, i) in ins.iter_mut() {
            if i.value.is_none() {
                match self.load_upstream(i) {
                    Ok(v) => i.value = Some(v),
                    Err(why) => {
                        self.events.emit(Event::Warning {
                            node: id.to_string(),
                            message: format!(
                                "input `{port}`: the cached value of `{}` is unreadable ({why}); evaluating again",
                                i.from
                            ),
                        });
                        pass.restart.store(true, Ordering::SeqCst);
                        return result(NodeStatus::Cancelled, None, BTreeMap::new());
                    }
                }
            }
        }
        let load_ms = t_load.elapsed().as_secs_f64() * 1e3;
        let values = ins
            .into_iter()
            .filter_map(|(port, i)| i.value.map(|v| (port, v)))
            .collect();
        let mut r = self.cook_and_store(pass, id, node, info, key, params, values);
        r.timing.hash_ms = hash_ms;
        r.timing.load_ms = load_ms;
        r
    }

    /// The inputs of a node from its upstream results (meta always, data when loaded); Err with the status to
    /// end with when an upstream node did not succeed.
    fn gather_inputs(
        &self,
        pass: &Pass,
        wires: &[(&str, &str, &str)],
    ) -> Result<BTreeMap<String, InputRef>, NodeStatus> {
        let Ok(r) = pass.results.lock() else {
            return Err(NodeStatus::Failed {
                error: "internal: poisoned lock".into(),
            });
        };
        let mut ins = BTreeMap::new();
        for (port, from, from_port) in wires {
            match r.get(*from) {
                Some(up) if up.status.ok() => {
                    if let Some(meta) = up.meta.get(*from_port) {
                        // A bypassed node passes an upstream output through: its data is that node's.
                        let (mut node, mut out, mut res) =
                            (from.to_string(), from_port.to_string(), up);
                        for _ in 0..64 {
                            let Some((n, p)) = res.from.get(&out) else {
                                break;
                            };
                            let Some(next) = r.get(n) else {
                                break;
                            };
                            (node, out, res) = (n.clone(), p.clone(), next);
                        }
                        ins.insert(
                            port.to_string(),
                            InputRef {
                                meta: meta.clone(),
                                value: up.outputs.get(*from_port).cloned(),
                                from: node,
                                from_port: out,
                                from_type: res.type_name.clone(),
                                from_key: res.key,
                            },
                        );
                    }
                }
                Some(up) => {
                    let by = match &up.status {
                        NodeStatus::Blocked { by } => by.clone(),
                        _ => from.to_string(),
                    };
                    let cancelled = matches!(up.status, NodeStatus::Cancelled);
                    drop(r);
                    if cancelled || self.cancel.is_cancelled() {
                        return Err(NodeStatus::Cancelled);
                    }
                    return Err(NodeStatus::Blocked { by });
                }
                None => {}
            }
        }
        Ok(ins)
    }

    /// Resolve params (defaults + overrides; paths against the graph folder) and hash the cache key: type,
    /// version, code fingerprint, bypass, params (input files by content) and the inputs' digests.
    fn node_key(
        &self,
        pass: &Pass,
        decl: &crate::graph::NodeDecl,
        info: &crate::node::NodeInfo,
        ins: &BTreeMap<String, InputRef>,
    ) -> Result<(Digest, ParamMap), String> {
        let mut params = ParamMap::new();
        let mut h = KeyHasher::new();
        h.str(info.type_name)
            .u64(info.version as u64)
            .digest(
                &self
                    .registry
                    .code_fingerprint(info.type_name)
                    .unwrap_or(Digest([0; 32])),
            )
            .u64(decl.bypass as u64);
        let mut key_error: Option<String> = None;
        for spec in &info.params {
            let mut v = decl
                .params
                .get(spec.name)
                .cloned()
                .unwrap_or_else(|| spec.default.clone());
            if matches!(spec.kind, ParamKind::InputPath | ParamKind::OutputPath) {
                if let ParamValue::Str(s) = &v {
                    v = ParamValue::Str(pass.graph.resolve_path(s).to_string_lossy().into_owned());
                }
            }
            h.str(spec.name);
            match (&v, spec.kind) {
                (ParamValue::Str(s), ParamKind::InputPath) if !s.is_empty() => {
                    let p = PathBuf::from(s);
                    // The content, and what of the path selects behaviour: its kind and its extension
                    // (`cube.obj` and a byte-identical `cube.off` are parsed differently).
                    match self.path_digest(&p) {
                        Ok(d) => {
                            h.str("content").digest(&d);
                        }
                        Err(e) => {
                            key_error.get_or_insert(format!("param `{}`: {e}", spec.name));
                        }
                    }
                    h.str(path_kind(&p)).str(&extension_of(&p));
                    if let Ok(mut f) = pass.input_files.lock() {
                        f.insert(p);
                    }
                }
                (ParamValue::Bool(b), _) => {
                    h.u64(*b as u64);
                }
                (ParamValue::Int(i), _) => {
                    h.u64(*i as u64);
                }
                (ParamValue::Float(x), _) => {
                    h.f64(*x);
                }
                (ParamValue::Str(s), _) => {
                    h.str(s);
                }
            }
            params.insert(spec.name.to_string(), v);
        }
        for (port, i) in ins {
            h.str(port).digest(&i.meta.digest);
        }
        match key_error {
            Some(e) => Err(e),
            None => Ok((h.finish(), params)),
        }
    }

    /// A disk hit: None on a miss (a warning for an unusable entry); Some((loaded outputs, meta)) on a hit.
    /// A lazy pass loads nothing (the outputs stay on disk until someone needs them); an eager one loads and
    /// checks every output, and an entry that fails is a miss.
    #[allow(clippy::type_complexity)]
    fn disk_hit(
        &self,
        pass: &Pass,
        id: &str,
        info: &crate::node::NodeInfo,
        key: Digest,
        note_reads: &dyn Fn(&[(PathBuf, Digest)]),
    ) -> Option<(BTreeMap<String, Value>, BTreeMap<String, OutputMeta>)> {
        let warn = |why: String| {
            self.events.emit(Event::Warning {
                node: id.to_string(),
                message: format!("disk cache entry unusable ({why}); recomputing"),
            });
        };
        let m = match self
            .cache
            .get_manifest(&key, info.type_name, info.version, &self.registry)
        {
            Ok(m) => m,
            Err(DiskMiss::Absent | DiskMiss::Legacy(_)) => return None,
            Err(DiskMiss::Corrupt(why)) => {
                warn(why);
                return None;
            }
        };
        let complete = info
            .outputs
            .iter()
            .all(|o| m.outputs.get(o.name).is_some_and(|v| v.ty == o.ty));
        if !complete {
            self.events.emit(Event::Warning {
                node: id.to_string(),
                message: "disk cache entry lacks a declared output; recomputing".into(),
            });
            return None;
        }
        if !m.files_intact() || !self.reads_intact(&m.read) {
            return None;
        }
        let mut outputs = BTreeMap::new();
        if !m.loaded.is_empty() {
            // An entry of the older format, decoded (and rewritten) while reading it.
            for (port, v) in &m.loaded {
                self.events.emit(Event::Loaded {
                    node: id.to_string(),
                    port: port.clone(),
                    bytes: v.encoded_bytes(),
                });
            }
            self.cache.put_memory(
                key,
                Entry {
                    outputs: m.loaded.clone(),
                    written: m.written.clone(),
                    read: m.read.clone(),
                },
            );
            outputs = m.loaded.clone();
        } else if pass.eager || pass.load.contains(id) {
            match self
                .cache
                .get_disk(&key, info.type_name, info.version, &self.registry)
            {
                Ok(e) => {
                    for (port, v) in &e.outputs {
                        self.events.emit(Event::Loaded {
                            node: id.to_string(),
                            port: port.clone(),
                            bytes: v.encoded_bytes(),
                        });
                    }
                    self.cache.put_memory(key, e.clone());
                    outputs = e.outputs;
                }
                Err(DiskMiss::Absent | DiskMiss::Legacy(_)) => return None,
                Err(DiskMiss::Corrupt(why)) => {
                    warn(why);
                    return None;
                }
            }
        }
        note_reads(&m.read);
        Some((outputs, m.outputs))
    }

    /// The data of an upstream output that a disk hit left on disk: from the memory cache, else decoded from its
    /// entry (checked against its digest). Err when it cannot be read.
    fn load_upstream(&self, i: &InputRef) -> Result<Value, String> {
        let key = i
            .from_key
            .ok_or_else(|| format!("`{}` has no cache key", i.from))?;
        self.load_by_key(&i.from, &i.from_type, key, &i.from_port)
    }

    fn load_by_key(
        &self,
        node: &str,
        type_name: &str,
        key: Digest,
        port: &str,
    ) -> Result<Value, String> {
        if let Some(v) = self.cache.get_memory_output(&key, port) {
            return Ok(v);
        }
        let info = self
            .registry
            .info(type_name)
            .ok_or_else(|| format!("unknown node type `{type_name}`"))?;
        let v = self
            .cache
            .load_output(&key, info.type_name, info.version, port, &self.registry)
            .map_err(|e| match e {
                DiskMiss::Absent | DiskMiss::Legacy(_) => "the entry is gone".to_string(),
                DiskMiss::Corrupt(why) => why,
            })?;
        self.events.emit(Event::Loaded {
            node: node.to_string(),
            port: port.to_string(),
            bytes: v.encoded_bytes(),
        });
        self.cache.put_memory_output(key, port, v.clone());
        Ok(v)
    }

    /// The data of one output of an evaluated node: the loaded value, else read from the cache (a disk hit keeps
    /// its outputs on disk until they are needed). Follows a group's outputs to its members.
    pub fn value(&self, res: &EvalResult, node: &str, port: &str) -> Result<Value, String> {
        let (mut node, mut port) = (node.to_string(), port.to_string());
        for _ in 0..64 {
            let r = res
                .nodes
                .get(&node)
                .ok_or_else(|| format!("node `{node}` was not evaluated"))?;
            if let Some(v) = r.outputs.get(&port) {
                return Ok(v.clone());
            }
            if let Some((n, p)) = r.from.get(&port) {
                (node, port) = (n.clone(), p.clone());
                continue;
            }
            if !r.status.ok() {
                return Err(format!("node `{node}` did not succeed"));
            }
            if !r.meta.contains_key(&port) {
                return Err(format!("node `{node}` has no output `{port}`"));
            }
            let key = r
                .key
                .ok_or_else(|| format!("node `{node}` has no cache key"))?;
            return self
                .load_by_key(&node, &r.type_name, key, &port)
                .map_err(|e| format!("node `{node}`, output `{port}`: {e}; evaluate again"));
        }
        Err(format!(
            "output `{port}` of `{node}`: group outputs nest too deeply"
        ))
    }

    /// Run a node's cook, check its outputs against its declaration, and store them in both caches.
    #[allow(clippy::too_many_arguments)]
    fn cook_and_store(
        &self,
        pass: &Pass,
        id: &str,
        node: &Arc<dyn crate::node::Node>,
        info: &crate::node::NodeInfo,
        key: Digest,
        params: ParamMap,
        values: BTreeMap<String, Value>,
    ) -> NodeResult {
        let result = |status, outputs: BTreeMap<String, Value>| NodeResult {
            type_name: info.type_name.to_string(),
            status,
            transient: false,
            key: Some(key),
            meta: outputs.iter().map(|(k, v)| (k.clone(), v.meta())).collect(),
            outputs,
            from: BTreeMap::new(),
            timing: Timing::default(),
        };
        self.events.emit(Event::WillCook {
            node: id.to_string(),
        });
        let ctx = CookCtx {
            node_id: id.to_string(),
            params,
            events: self.events.clone(),
            cancel: self.cancel.clone(),
            cache: Some(self.cache.clone()),
            key,
            written: Mutex::new(Vec::new()),
            read: Mutex::new(Vec::new()),
        };

        let inputs = Inputs { values };
        let t0 = Instant::now();
        let cooked = catch_unwind(AssertUnwindSafe(|| node.cook(&ctx, &inputs)));
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let fail = |error: String| {
            self.events.emit(Event::Failed {
                node: id.to_string(),
                error: error.clone(),
            });
            let mut r = result(NodeStatus::Failed { error }, BTreeMap::new());
            r.timing.cook_ms = ms;
            r
        };
        let outs = match cooked {
            Ok(Ok(o)) => o,
            Ok(Err(NodeError::Cancelled)) => {
                self.events.emit(Event::Cancelled {
                    node: id.to_string(),
                });
                return result(NodeStatus::Cancelled, BTreeMap::new());
            }
            Ok(Err(e)) => {
                return NodeResult {
                    transient: e.is_transient(),
                    ..fail(e.to_string())
                }
            }
            Err(panic) => {
                let msg = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "unknown panic".into());
                return fail(format!("panicked: {msg}"));
            }
        };
        for o in &info.outputs {
            match outs.values.get(o.name) {
                None => {
                    return fail(format!(
                        "internal: node did not produce output `{}`",
                        o.name
                    ))
                }
                Some((v, _)) if v.port_type() != o.ty => {
                    return fail(format!(
                        "internal: output `{}` is {} but declared {}",
                        o.name,
                        v.port_type(),
                        o.ty
                    ))
                }
                _ => {}
            }
        }
        let written: Vec<(PathBuf, Digest)> = ctx
            .written
            .lock()
            .map(|w| {
                w.iter()
                    .filter_map(|p| std::fs::read(p).ok().map(|b| (p.clone(), Digest::of(&b))))
                    .collect()
            })
            .unwrap_or_default();
        let disk: Vec<(String, OutputMeta, &[u8])> = outs
            .values
            .iter()
            .map(|(k, (v, b))| (k.clone(), v.meta(), b.as_slice()))
            .collect();
        let mut read: Vec<(PathBuf, Digest)> = ctx
            .read
            .lock()
            .map(|r| r.iter().map(|p| (p.clone(), file_state(p))).collect())
            .unwrap_or_default();
        read.sort();
        read.dedup();
        if let Ok(mut f) = pass.input_files.lock() {
            f.extend(read.iter().map(|(p, _)| p.clone()));
        }
        if let Err(e) =
            self.cache
                .put_disk(&key, info.type_name, info.version, &disk, &written, &read)
        {
            if self.cache.first_write_failure() {
                self.events.emit(Event::Warning {
                    node: id.to_string(),
                    message: format!(
                        "the disk cache is unusable ({e}); results are kept in memory only"
                    ),
                });
            }
        }
        let outputs: BTreeMap<String, Value> = outs
            .values
            .iter()
            .map(|(k, (v, _))| (k.clone(), v.clone()))
            .collect();
        self.cache.put_memory(
            key,
            Entry {
                outputs: outputs.clone(),
                written,
                read,
            },
        );
        self.events.emit(Event::Cooked {
            node: id.to_string(),
            ms,
        });
        let mut r = result(NodeStatus::Computed { ms }, outputs);
        r.timing.cook_ms = ms;
        r
    }

    /// Remove the temporaries that killed runs left in the cache folder and in the graph's output folders (only
    /// our own `.<name>.tmp<pid>-<n>@<host>` pattern, only of dead writers), once per folder and evaluator.
    fn sweep_temps(&self, graph: &Graph) {
        let mut dirs: Vec<(PathBuf, usize)> = Vec::new();
        if let Some(d) = self.cache.disk_dir() {
            dirs.push((d.to_path_buf(), 1));
        }
        for n in graph.nodes.values() {
            let Some(info) = self.registry.info(&n.type_name) else {
                continue;
            };
            for spec in info
                .params
                .iter()
                .filter(|s| s.kind == ParamKind::OutputPath)
            {
                if let Some(ParamValue::Str(s)) = n.params.get(spec.name).or(Some(&spec.default)) {
                    if !s.is_empty() {
                        let p = graph.resolve_path(s);
                        // A folder output (OBJ frames) holds its files; a file output sits in its parent.
                        let d = if p.is_dir() {
                            p
                        } else {
                            p.parent().map(Path::to_path_buf).unwrap_or_default()
                        };
                        dirs.push((d, 0));
                    }
                }
            }
        }
        let mut removed = 0;
        for (d, depth) in dirs {
            let fresh = self
                .swept
                .lock()
                .map(|mut s| s.insert(d.clone()))
                .unwrap_or(false);
            if fresh {
                removed += crate::cache::sweep_temps(&d, depth).len();
            }
        }
        if removed > 0 {
            self.events.emit(Event::Warning {
                node: String::new(),
                message: format!("removed {removed} temporary file(s) left by an interrupted run"),
            });
        }
    }

    /// Whether every file an entry's cook read (beyond its path params) is unchanged, or still missing.
    fn reads_intact(&self, read: &[(PathBuf, Digest)]) -> bool {
        read.iter().all(|(p, d)| self.file_digest(p) == *d)
    }

    /// Content digest of a file, or of a folder (relative names and contents of every file, recursively;
    /// symbolic links to folders already visited are not followed again; at most [`MAX_FOLDER_FILES`] files).
    /// Memoised by (mtime, size) per file.
    pub fn path_digest(&self, path: &Path) -> Result<Digest, String> {
        let mut h = KeyHasher::new();
        if path.is_dir() {
            let mut files = Vec::new();
            let mut visited = BTreeSet::new();
            collect_files(path, &mut files, &mut visited)?;
            files.sort();
            for f in files {
                let rel = f
                    .strip_prefix(path)
                    .unwrap_or(&f)
                    .to_string_lossy()
                    .into_owned();
                h.str(&rel).digest(&self.file_digest(&f));
            }
        } else {
            h.digest(&self.file_digest(path));
        }
        Ok(h.finish())
    }

    /// [`file_state`], memoised by (mtime, size).
    fn file_digest(&self, path: &Path) -> Digest {
        let Ok(meta) = std::fs::metadata(path) else {
            return file_state(path);
        };
        if meta.is_dir() {
            return file_state(path);
        }
        let mtime = meta.modified().unwrap_or(SystemTime::UNIX_EPOCH);
        if let Ok(m) = self.file_digests.lock() {
            if let Some((t, len, d)) = m.get(path) {
                if *t == mtime && *len == meta.len() {
                    return *d;
                }
            }
        }
        let d = file_state(path);
        if let Ok(mut m) = self.file_digests.lock() {
            m.insert(path.to_path_buf(), (mtime, meta.len(), d));
        }
        d
    }
}

/// The result of a group node: its outputs, and its members' statuses taken together (failed or blocked inside:
/// blocked by that member; else computed if any member cooked, the sum of their times; else cached). `None` when
/// none of its members was evaluated.
fn group_result(
    g: &crate::group::FlatGroup,
    nodes: &BTreeMap<String, NodeResult>,
) -> Option<NodeResult> {
    let members: Vec<(&String, &NodeResult)> = g
        .members
        .iter()
        .filter_map(|m| nodes.get(m).map(|r| (m, r)))
        .collect();
    if members.is_empty() {
        return None;
    }
    let mut status = NodeStatus::Cached {
        level: CacheLevel::Memory,
    };
    let mut cooked_ms = None;
    for (id, r) in &members {
        match &r.status {
            NodeStatus::Failed { .. } => {
                status = NodeStatus::Blocked { by: id.to_string() };
                break;
            }
            NodeStatus::Blocked { by } => {
                status = NodeStatus::Blocked { by: by.clone() };
                break;
            }
            NodeStatus::Cancelled => {
                status = NodeStatus::Cancelled;
                break;
            }
            NodeStatus::Computed { ms } => *cooked_ms.get_or_insert(0.0) += ms,
            NodeStatus::Cached {
                level: CacheLevel::Disk,
            } => {
                status = NodeStatus::Cached {
                    level: CacheLevel::Disk,
                }
            }
            NodeStatus::Cached { .. } => {}
        }
    }
    if let (Some(ms), NodeStatus::Cached { .. }) = (cooked_ms, &status) {
        status = NodeStatus::Computed { ms };
    }
    let mut outputs = BTreeMap::new();
    let mut meta = BTreeMap::new();
    let mut from = BTreeMap::new();
    let mut timing = Timing::default();
    for (_, r) in &members {
        timing.hash_ms += r.timing.hash_ms;
        timing.load_ms += r.timing.load_ms;
        timing.cook_ms += r.timing.cook_ms;
    }
    for (name, r) in &g.outputs {
        let Some(m) = nodes.get(&r.node) else {
            continue;
        };
        if let Some(v) = m.outputs.get(&r.port) {
            outputs.insert(name.clone(), v.clone());
        }
        if let Some(v) = m.meta.get(&r.port) {
            meta.insert(name.clone(), v.clone());
            from.insert(name.clone(), (r.node.clone(), r.port.clone()));
        }
    }
    Some(NodeResult {
        type_name: g.type_name.clone(),
        status,
        transient: members.iter().any(|(_, r)| r.transient),
        key: None,
        outputs,
        meta,
        from,
        timing,
    })
}

/// The most files a folder param may hold (recursively) before its digest is refused.
pub const MAX_FOLDER_FILES: usize = 200_000;

/// The content state of one file: the digest of its bytes, or a marker for a missing, unreadable or folder path
/// (so that a file that appears where a node looked for it changes the state).
pub fn file_state(path: &Path) -> Digest {
    match std::fs::metadata(path) {
        Ok(m) if m.is_dir() => KeyHasher::new().str("t4d:folder").finish(),
        Ok(_) => match std::fs::read(path) {
            Ok(b) => Digest::of(&b),
            Err(_) => KeyHasher::new().str("t4d:unreadable").finish(),
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            KeyHasher::new().str("t4d:missing").finish()
        }
        Err(_) => KeyHasher::new().str("t4d:unreadable").finish(),
    }
}

fn path_kind(p: &Path) -> &'static str {
    match std::fs::metadata(p) {
        Ok(m) if m.is_dir() => "folder",
        Ok(_) => "file",
        Err(_) => "missing",
    }
}

fn extension_of(p: &Path) -> String {
    p.extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default()
}

/// Every non-hidden file under `dir`, following symbolic links but never into a folder already visited
/// (a link back to an ancestor would otherwise recurse without end).
fn collect_files(
    dir: &Path,
    out: &mut Vec<PathBuf>,
    visited: &mut BTreeSet<PathBuf>,
) -> Result<(), String> {
    let real = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
    if !visited.insert(real) {
        return Ok(());
    }
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    for e in rd.flatten() {
        let p = e.path();
        let hidden = p
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with('.'));
        if hidden {
            continue;
        }
        if p.is_dir() {
            collect_files(&p, out, visited)?;
        } else {
            out.push(p);
            if out.len() > MAX_FOLDER_FILES {
                return Err(format!(
                    "folder {} holds more than {MAX_FOLDER_FILES} files; point the param at the capture itself",
                    dir.display()
                ));
            }
        }
    }
    Ok(())
}

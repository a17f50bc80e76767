//! Step 2 of an evaluation: the needed nodes, in dependency order, each run on rayon as soon as the nodes it
//! reads are done.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Mutex;
use std::time::Instant;

use super::{EvalResult, Evaluator, NodeResult};
use crate::digest::Digest;
use crate::graph::Graph;

/// The shared state of one evaluation pass.
pub(super) struct Pass<'a> {
    ev: &'a Evaluator,
    pub(super) graph: &'a Graph,
    inputs_of: BTreeMap<&'a str, Vec<(&'a str, &'a str, &'a str)>>,
    dependents: HashMap<&'a str, Vec<&'a str>>,
    state: Mutex<HashMap<&'a str, usize>>,
    pub(super) results: Mutex<BTreeMap<String, NodeResult>>,
    pub(super) input_files: Mutex<BTreeSet<PathBuf>>,
    /// Load every disk hit's outputs.
    pub(super) eager: bool,
    /// Nodes whose outputs a disk hit loads (the targets, when the caller wants them).
    pub(super) load: BTreeSet<&'a str>,
    /// Set when a value a lazy disk hit promised cannot be read: the pass is run again, eagerly.
    pub(super) restart: &'a AtomicBool,
}

impl Pass<'_> {
    /// Add the files a cook read (beyond its path params) to those the evaluation reports for watching.
    pub(super) fn note_reads(&self, read: &[(PathBuf, Digest)]) {
        if let Ok(mut f) = self.input_files.lock() {
            f.extend(read.iter().map(|(p, _)| p.clone()));
        }
    }
}

impl Evaluator {
    pub(super) fn evaluate_pass(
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
}

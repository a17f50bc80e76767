//! Step 3 of an evaluation: one node, through its steps (inputs, key, lookup, cook, store; see the module doc),
//! and a bypassed node, which passes its inputs through instead of cooking.

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::time::Instant;

use super::inputs::InputRef;
use super::schedule::Pass;
use super::{node_result, Evaluator, NodeResult, NodeStatus, Timing};
use crate::digest::Digest;
use crate::events::{CacheLevel, Event};
use crate::graph::NodeDecl;
use crate::node::NodeInfo;

impl Evaluator {
    pub(super) fn run_node(
        &self,
        pass: &Pass,
        id: &str,
        wires: &[(&str, &str, &str)],
    ) -> NodeResult {
        let decl = &pass.graph.nodes[id];
        let type_name = decl.type_name.as_str();
        let Some((node, info)) = self.registry.get(&decl.type_name) else {
            return node_result(
                type_name,
                NodeStatus::Failed {
                    error: format!("unknown node type `{}`", decl.type_name),
                },
                None,
                BTreeMap::new(),
            );
        };
        // A pass that will be run again says nothing more.
        if pass.restart.load(Ordering::SeqCst) {
            return node_result(type_name, NodeStatus::Cancelled, None, BTreeMap::new());
        }
        // 1. Inputs.
        let ins = match self.gather_inputs(pass, wires) {
            Ok(ins) => ins,
            Err(status) => return self.stop(id, type_name, status),
        };
        if self.cancel.is_cancelled() {
            return self.stop(id, type_name, NodeStatus::Cancelled);
        }
        // 2. Key.
        let t_hash = Instant::now();
        let keyed = self.node_key(pass, decl, info, &ins);
        let hash_ms = t_hash.elapsed().as_secs_f64() * 1e3;
        let (key, params) = match keyed {
            Ok(k) => k,
            Err(error) => {
                let mut r = self.failed(id, type_name, None, error.to_string());
                r.timing.hash_ms = hash_ms;
                return r;
            }
        };
        if decl.bypass {
            return self.bypass(id, decl, info, key, &ins, hash_ms);
        }

        // 3. Lookup: the memory cache, then the disk cache.
        if let Some(mut r) = self.memory_hit(pass, id, type_name, key) {
            r.timing.hash_ms = hash_ms;
            return r;
        }
        let t_load = Instant::now();
        if let Some((outputs, meta)) = self.disk_hit(pass, id, info, key) {
            let mut r = self.cache_hit(id, type_name, CacheLevel::Disk, key, outputs);
            r.meta = meta;
            r.timing = Timing {
                hash_ms,
                load_ms: t_load.elapsed().as_secs_f64() * 1e3,
                cook_ms: 0.0,
            };
            return r;
        }

        // 4. Cook: every input's data is needed now. 5. Store.
        let Some(values) = self.load_inputs(pass, id, ins) else {
            return node_result(type_name, NodeStatus::Cancelled, None, BTreeMap::new());
        };
        let load_ms = t_load.elapsed().as_secs_f64() * 1e3;
        let mut r = self.cook_and_store(pass, id, node, info, key, params, values);
        r.timing.hash_ms = hash_ms;
        r.timing.load_ms = load_ms;
        r
    }

    /// End a node that cannot run: blocked by an upstream node, or cancelled.
    fn stop(&self, id: &str, type_name: &str, status: NodeStatus) -> NodeResult {
        self.events.emit(match &status {
            NodeStatus::Blocked { by } => Event::Blocked {
                node: id.to_string(),
                by: by.clone(),
            },
            _ => Event::Cancelled {
                node: id.to_string(),
            },
        });
        node_result(type_name, status, None, BTreeMap::new())
    }

    /// End a node that failed with `error`, reporting it.
    pub(super) fn failed(
        &self,
        id: &str,
        type_name: &str,
        key: Option<Digest>,
        error: String,
    ) -> NodeResult {
        self.events.emit(Event::Failed {
            node: id.to_string(),
            error: error.clone(),
        });
        node_result(
            type_name,
            NodeStatus::Failed { error },
            key,
            BTreeMap::new(),
        )
    }

    /// Bypass: pass the first input of each output's type through.
    fn bypass(
        &self,
        id: &str,
        decl: &NodeDecl,
        info: &NodeInfo,
        key: Digest,
        ins: &BTreeMap<String, InputRef>,
        hash_ms: f64,
    ) -> NodeResult {
        let mut r = node_result(
            &decl.type_name,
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
                            r.from
                                .insert(o.name.to_string(), (i.from.clone(), i.from_port.clone()));
                        }
                    }
                }
                None => {
                    let error = format!(
                        "cannot bypass: no connected input of type {} for output `{}`",
                        o.ty, o.name
                    );
                    return self.failed(id, &decl.type_name, Some(key), error);
                }
            }
        }
        self.events.emit(Event::CacheHit {
            node: id.to_string(),
            level: CacheLevel::Memory,
        });
        r.timing.hash_ms = hash_ms;
        r
    }
}

//! Steps 3.1 and 3.4 of an evaluation: a node's inputs from its upstream results (what is known of each, its
//! data if loaded), and their data when the node must cook.

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;

use super::schedule::Pass;
use super::{Evaluator, LoadError, NodeStatus};
use crate::digest::Digest;
use crate::events::Event;
use crate::port::{OutputMeta, Value};

/// One input of a node: what is known of the upstream output, its data if loaded, and where to load it from.
pub(super) struct InputRef {
    pub(super) meta: OutputMeta,
    pub(super) value: Option<Value>,
    pub(super) from: String,
    pub(super) from_port: String,
    pub(super) from_type: String,
    pub(super) from_key: Option<Digest>,
}

impl Evaluator {
    /// The inputs of a node from its upstream results (meta always, data when loaded); Err with the status to
    /// end with when an upstream node did not succeed.
    pub(super) fn gather_inputs(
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

    /// The data of every input, loading what a disk hit left on disk. None when one cannot be read: the pass is
    /// then marked to run again (eagerly), and the node ends cancelled.
    pub(super) fn load_inputs(
        &self,
        pass: &Pass,
        id: &str,
        mut ins: BTreeMap<String, InputRef>,
    ) -> Option<BTreeMap<String, Value>> {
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
                        return None;
                    }
                }
            }
        }
        Some(
            ins.into_iter()
                .filter_map(|(port, i)| i.value.map(|v| (port, v)))
                .collect(),
        )
    }

    /// The data of an upstream output that a disk hit left on disk: from the memory cache, else decoded from its
    /// entry (checked against its digest). Err when it cannot be read.
    fn load_upstream(&self, i: &InputRef) -> Result<Value, LoadError> {
        let key = i.from_key.ok_or_else(|| LoadError::NoKey(i.from.clone()))?;
        self.load_by_key(&i.from, &i.from_type, key, &i.from_port)
    }
}

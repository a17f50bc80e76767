//! Step 3.4 of an evaluation: a node's `cook` run (panics caught), and its outputs checked against its
//! declaration before they are stored (`store.rs`).

use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use super::schedule::Pass;
use super::{node_result, Evaluator, NodeResult, NodeStatus};
use crate::digest::Digest;
use crate::events::Event;
use crate::node::{CookCtx, Inputs, Node, NodeError, NodeInfo, Outputs};
use crate::params::ParamMap;
use crate::port::{PortType, Value};

/// A cook's outputs that are not what its node declared (a bug in the node).
#[derive(Debug, thiserror::Error)]
enum OutputError {
    #[error("internal: node did not produce output `{0}`")]
    Missing(&'static str),
    #[error("internal: output `{port}` is {got} but declared {declared}")]
    WrongType {
        port: &'static str,
        got: PortType,
        declared: PortType,
    },
}

impl Evaluator {
    /// Run a node's cook, check its outputs against its declaration, and store them in both caches.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn cook_and_store(
        &self,
        pass: &Pass,
        id: &str,
        node: &Arc<dyn Node>,
        info: &NodeInfo,
        key: Digest,
        params: ParamMap,
        values: BTreeMap<String, Value>,
    ) -> NodeResult {
        self.events.emit(Event::WillCook {
            node: id.to_string(),
        });
        let code = self.registry.code_identity(info.type_name);
        let ctx = CookCtx {
            node_id: id.to_string(),
            params,
            events: self.events.clone(),
            cancel: self.cancel.clone(),
            cache: Some(self.cache.clone()),
            key,
            code,
            written: Mutex::new(Vec::new()),
            read: Mutex::new(Vec::new()),
        };

        let inputs = Inputs { values };
        let t0 = Instant::now();
        let cooked = catch_unwind(AssertUnwindSafe(|| node.cook(&ctx, &inputs)));
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let fail = |error: String| {
            let mut r = self.failed(id, info.type_name, Some(key), error);
            r.timing.cook_ms = ms;
            r
        };
        let outs = match cooked {
            Ok(Ok(o)) => o,
            Ok(Err(NodeError::Cancelled)) => {
                self.events.emit(Event::Cancelled {
                    node: id.to_string(),
                });
                return node_result(
                    info.type_name,
                    NodeStatus::Cancelled,
                    Some(key),
                    BTreeMap::new(),
                );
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
        if let Err(error) = check_outputs(info, &outs) {
            return fail(error.to_string());
        }
        self.store(pass, info, &ctx, &outs, ms)
    }
}

/// Whether a cook produced every declared output, each of its declared type.
fn check_outputs(info: &NodeInfo, outs: &Outputs) -> Result<(), OutputError> {
    for o in &info.outputs {
        match outs.values.get(o.name) {
            None => return Err(OutputError::Missing(o.name)),
            Some((v, _)) if v.port_type() != o.ty => {
                return Err(OutputError::WrongType {
                    port: o.name,
                    got: v.port_type(),
                    declared: o.ty,
                })
            }
            _ => {}
        }
    }
    Ok(())
}

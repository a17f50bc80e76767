//! Step 3.5 of an evaluation: a cooked node's outputs stored in both caches, with the files its cook wrote
//! (their content) and read (their state).

use std::collections::BTreeMap;
use std::path::PathBuf;

use super::files::file_state;
use super::schedule::Pass;
use super::{node_result, Evaluator, NodeResult, NodeStatus};
use crate::cache::Entry;
use crate::digest::Digest;
use crate::events::Event;
use crate::node::{CookCtx, NodeInfo, Outputs};
use crate::port::{OutputMeta, Value};

impl Evaluator {
    /// Store the checked outputs of the cook of `ctx` (its node and key), which took `ms`: on disk (a failure is
    /// reported once, the result stays in memory), then in memory.
    pub(super) fn store(
        &self,
        pass: &Pass,
        info: &NodeInfo,
        ctx: &CookCtx,
        outs: &Outputs,
        ms: f64,
    ) -> NodeResult {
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
        pass.note_reads(&read);
        if let Err(e) = self.cache.put_disk(
            &ctx.key,
            info.type_name,
            info.version,
            &disk,
            &written,
            &read,
        ) {
            if self.cache.first_write_failure() {
                self.events.emit(Event::Warning {
                    node: ctx.node_id.clone(),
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
            ctx.key,
            Entry {
                outputs: outputs.clone(),
                written,
                read,
            },
        );
        self.events.emit(Event::Cooked {
            node: ctx.node_id.clone(),
            ms,
        });
        let mut r = node_result(
            info.type_name,
            NodeStatus::Computed { ms },
            Some(ctx.key),
            outputs,
        );
        r.timing.cook_ms = ms;
        r
    }
}

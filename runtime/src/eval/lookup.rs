//! Step 3.3 of an evaluation: a node's key looked up in the memory cache, then in the disk cache (its entry's
//! manifest, the outputs' data only when needed), and one output's data loaded by key.

use std::collections::BTreeMap;

use super::schedule::Pass;
use super::{node_result, Evaluator, NodeResult, NodeStatus};
use crate::cache::{DiskMiss, Entry};
use crate::digest::Digest;
use crate::events::{CacheLevel, Event};
use crate::node::NodeInfo;
use crate::port::{OutputMeta, Value};

/// Why the data of an output could not be had: one a disk hit left on disk ([`Evaluator::value`], and the
/// input of a node that must cook).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LoadError {
    #[error("unknown node type `{0}`")]
    UnknownType(String),
    #[error("the entry is gone")]
    Gone,
    /// The entry is corrupt (why).
    #[error("{0}")]
    Corrupt(String),
    /// The upstream node (id) of an input has no key.
    #[error("`{0}` has no cache key")]
    NoKey(String),
    #[error("node `{0}` was not evaluated")]
    NotEvaluated(String),
    #[error("node `{0}` did not succeed")]
    Failed(String),
    #[error("node `{node}` has no output `{port}`")]
    NoOutput { node: String, port: String },
    #[error("node `{0}` has no cache key")]
    NodeNoKey(String),
    /// The output's entry could not be read.
    #[error("node `{node}`, output `{port}`: {error}; evaluate again")]
    Unreadable {
        node: String,
        port: String,
        error: Box<LoadError>,
    },
    #[error("output `{port}` of `{node}`: group outputs nest too deeply")]
    TooDeep { node: String, port: String },
}

impl Evaluator {
    /// A hit, reported: `outputs` are those loaded.
    pub(super) fn cache_hit(
        &self,
        id: &str,
        type_name: &str,
        level: CacheLevel,
        key: Digest,
        outputs: BTreeMap<String, Value>,
    ) -> NodeResult {
        self.events.emit(Event::CacheHit {
            node: id.to_string(),
            level,
        });
        node_result(type_name, NodeStatus::Cached { level }, Some(key), outputs)
    }

    /// A memory hit: an entry whose written files are intact and whose read files are unchanged.
    pub(super) fn memory_hit(
        &self,
        pass: &Pass,
        id: &str,
        type_name: &str,
        key: Digest,
    ) -> Option<NodeResult> {
        let e = self
            .cache
            .get_memory(&key)
            .filter(|e| e.files_intact() && self.reads_intact(&e.read))?;
        pass.note_reads(&e.read);
        Some(self.cache_hit(id, type_name, CacheLevel::Memory, key, e.outputs))
    }

    /// A disk hit: None on a miss (a warning for an unusable entry); Some((loaded outputs, meta)) on a hit.
    /// A lazy pass loads nothing (the outputs stay on disk until someone needs them); an eager one loads and
    /// checks every output, and an entry that fails is a miss.
    #[allow(clippy::type_complexity)]
    pub(super) fn disk_hit(
        &self,
        pass: &Pass,
        id: &str,
        info: &NodeInfo,
        key: Digest,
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
        pass.note_reads(&m.read);
        Some((outputs, m.outputs))
    }

    pub(super) fn load_by_key(
        &self,
        node: &str,
        type_name: &str,
        key: Digest,
        port: &str,
    ) -> Result<Value, LoadError> {
        if let Some(v) = self.cache.get_memory_output(&key, port) {
            return Ok(v);
        }
        let info = self
            .registry
            .info(type_name)
            .ok_or_else(|| LoadError::UnknownType(type_name.to_string()))?;
        let v = self
            .cache
            .load_output(&key, info.type_name, info.version, port, &self.registry)
            .map_err(|e| match e {
                DiskMiss::Absent | DiskMiss::Legacy(_) => LoadError::Gone,
                DiskMiss::Corrupt(why) => LoadError::Corrupt(why),
            })?;
        self.events.emit(Event::Loaded {
            node: node.to_string(),
            port: port.to_string(),
            bytes: v.encoded_bytes(),
        });
        self.cache.put_memory_output(key, port, v.clone());
        Ok(v)
    }
}

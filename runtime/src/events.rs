//! Typed evaluation events. One stream feeds the CLI, the editor and the tests.

use std::sync::{Arc, Mutex};

/// Where a cache hit came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum CacheLevel {
    Memory,
    Disk,
}

/// Something that happened during an evaluation.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub enum Event {
    /// The node's inputs are ready and it is about to cook.
    WillCook { node: String },
    /// The node's outputs were found in a cache.
    CacheHit { node: String, level: CacheLevel },
    /// An output's data was read from the disk cache and decoded (a disk hit by itself reads only the entry's
    /// manifest).
    Loaded {
        node: String,
        port: String,
        bytes: u64,
    },
    /// The node cooked successfully.
    Cooked { node: String, ms: f64 },
    /// The node failed.
    Failed { node: String, error: String },
    /// The node was not run because an upstream node failed.
    Blocked { node: String, by: String },
    /// The node was not run (or stopped) because the evaluation was cancelled.
    Cancelled { node: String },
    /// Something the user should know that is not a failure: an unusable cache folder, a corrupt cache entry
    /// that was recomputed, a suspicious input.
    Warning { node: String, message: String },
    /// Progress from inside a cooking node.
    Progress {
        node: String,
        fraction: f64,
        message: String,
    },
}

impl Event {
    pub fn node(&self) -> &str {
        match self {
            Event::WillCook { node }
            | Event::CacheHit { node, .. }
            | Event::Loaded { node, .. }
            | Event::Cooked { node, .. }
            | Event::Failed { node, .. }
            | Event::Blocked { node, .. }
            | Event::Cancelled { node }
            | Event::Warning { node, .. }
            | Event::Progress { node, .. } => node,
        }
    }
}

type SinkFn = dyn Fn(&Event) + Send + Sync;

/// A cloneable event consumer.
#[derive(Clone)]
pub struct EventSink(Option<Arc<SinkFn>>);

impl EventSink {
    pub fn none() -> Self {
        EventSink(None)
    }
    pub fn new(f: impl Fn(&Event) + Send + Sync + 'static) -> Self {
        EventSink(Some(Arc::new(f)))
    }
    pub fn emit(&self, e: Event) {
        if let Some(f) = &self.0 {
            f(&e);
        }
    }
}

/// An event sink that records everything (for tests and reports).
#[derive(Clone, Default)]
pub struct EventLog(Arc<Mutex<Vec<Event>>>);

impl EventLog {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn sink(&self) -> EventSink {
        let log = self.0.clone();
        EventSink::new(move |e| {
            if let Ok(mut l) = log.lock() {
                l.push(e.clone());
            }
        })
    }
    pub fn events(&self) -> Vec<Event> {
        self.0.lock().map(|l| l.clone()).unwrap_or_default()
    }
    pub fn clear(&self) {
        if let Ok(mut l) = self.0.lock() {
            l.clear();
        }
    }
    /// Ids of the nodes that cooked, sorted.
    pub fn cooked(&self) -> Vec<String> {
        let mut v: Vec<String> = self
            .events()
            .iter()
            .filter_map(|e| match e {
                Event::Cooked { node, .. } => Some(node.clone()),
                _ => None,
            })
            .collect();
        v.sort();
        v
    }
    /// The outputs read from the disk cache and decoded, as `node.port`, sorted.
    pub fn loaded(&self) -> Vec<String> {
        let mut v: Vec<String> = self
            .events()
            .iter()
            .filter_map(|e| match e {
                Event::Loaded { node, port, .. } => Some(format!("{node}.{port}")),
                _ => None,
            })
            .collect();
        v.sort();
        v
    }
    /// Ids of the nodes served from a cache at `level`, sorted.
    pub fn hits(&self, level: CacheLevel) -> Vec<String> {
        let mut v: Vec<String> = self
            .events()
            .iter()
            .filter_map(|e| match e {
                Event::CacheHit { node, level: l } if *l == level => Some(node.clone()),
                _ => None,
            })
            .collect();
        v.sort();
        v
    }
}

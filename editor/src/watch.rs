//! Watching the graph file and the files the graph reads, as `t4d-graph watch` does: files are watched
//! through their folder (so editors that save by rename keep being seen), folders recursively, and access
//! events are ignored.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{channel, Receiver};
use std::sync::Arc;

use notify::{RecommendedWatcher, RecursiveMode, Watcher};
use t4d_runtime::watch::{rearm, watch_targets, WatchOp};

/// What changed on disk since the last poll.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct Changes {
    pub graph: bool,
    pub inputs: bool,
}

pub struct FileWatch {
    watcher: Option<RecommendedWatcher>,
    rx: Receiver<Vec<PathBuf>>,
    watched: Vec<PathBuf>,
    graph: Option<PathBuf>,
    inputs: BTreeSet<PathBuf>,
}

fn abs(p: &Path) -> PathBuf {
    std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf())
}

impl FileWatch {
    /// A watcher that calls `wake` when something changes (no-op if the platform watcher cannot start).
    pub fn new(wake: Arc<dyn Fn() + Send + Sync>) -> FileWatch {
        let (tx, rx) = channel::<Vec<PathBuf>>();
        let watcher = notify::recommended_watcher(move |r: notify::Result<notify::Event>| {
            if let Ok(e) = r {
                if !matches!(e.kind, notify::EventKind::Access(_)) {
                    let _ = tx.send(e.paths);
                    wake();
                }
            }
        });
        if let Err(e) = &watcher {
            eprintln!("t4d-editor: file watching is off: {e}");
        }
        FileWatch {
            watcher: watcher.ok(),
            rx,
            watched: Vec::new(),
            graph: None,
            inputs: BTreeSet::new(),
        }
    }

    /// Watch `graph` and the input files/folders of the latest evaluation.
    pub fn set(&mut self, graph: Option<&Path>, inputs: &BTreeSet<PathBuf>) {
        self.graph = graph.map(abs);
        self.inputs = inputs.iter().map(|p| abs(p)).collect();
        let targets = watch_targets(self.graph.iter().chain(self.inputs.iter()));
        let Some(w) = self.watcher.as_mut() else {
            return;
        };
        rearm(&mut self.watched, &targets, |op| match op {
            WatchOp::Unwatch(p) => w.unwatch(p).is_ok(),
            WatchOp::Watch(p, recursive) => {
                let mode = if recursive {
                    RecursiveMode::Recursive
                } else {
                    RecursiveMode::NonRecursive
                };
                w.watch(p, mode).is_ok()
            }
        });
    }

    /// Drain pending events.
    pub fn poll(&self) -> Changes {
        let mut c = Changes::default();
        for paths in self.rx.try_iter() {
            for p in paths {
                let p = abs(&p);
                if self.graph.as_ref() == Some(&p) {
                    c.graph = true;
                } else if self
                    .inputs
                    .iter()
                    .any(|i| &p == i || (i.is_dir() && p.starts_with(i)))
                {
                    c.inputs = true;
                }
            }
        }
        c
    }
}

//! Cross-crate integration tests live in `tests/tests/`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use t4d_runtime::{Cache, Evaluator, Graph};

/// The graph and evaluator of an `*_diag` test: `GRAPH` (default `default`, relative to the repository) with
/// the `;`-separated `SETS` overrides applied, and a disk cache in `CACHE` (default `.t4d-cache` beside the
/// graph). Panics with the error: these are developer diagnostics, not tests of input handling.
pub fn diag_graph(default: &str) -> (Graph, Evaluator) {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let graph = std::env::var("GRAPH")
        .map(PathBuf::from)
        .unwrap_or_else(|_| repo.join(default));
    let reg = Arc::new(t4d_nodes::registry());
    let mut g = Graph::load(&graph).unwrap_or_else(|e| panic!("{e}"));
    let cwd = std::env::current_dir().unwrap_or_else(|e| panic!("{e}"));
    if let Ok(sets) = std::env::var("SETS") {
        for a in sets.split(';').filter(|s| !s.is_empty()) {
            g.set_param_cli(&reg, a, &cwd)
                .unwrap_or_else(|e| panic!("{e}"));
        }
    }
    let cache_dir = std::env::var("CACHE")
        .map(PathBuf::from)
        .unwrap_or_else(|_| {
            graph
                .parent()
                .unwrap_or_else(|| Path::new("."))
                .join(".t4d-cache")
        });
    (
        g,
        Evaluator::new(reg, Arc::new(Cache::with_disk(cache_dir))),
    )
}

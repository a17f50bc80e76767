//! `t4d-graph watch GRAPH`: re-evaluate whenever the graph file or an input file it reads changes; an edit
//! during an evaluation cancels it and starts over.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use t4d_runtime::{Evaluator, Registry};

use crate::eval::{evaluator, finish, load_graph, progress_sink};
use crate::EvalArgs;

pub fn watch(path: &Path, registry: &Arc<Registry>, args: &EvalArgs) -> Result<i32> {
    let ev = evaluator(registry, path, args);
    let (tx, rx) = std::sync::mpsc::channel::<Vec<PathBuf>>();
    let mut watcher = notify::recommended_watcher(move |r: notify::Result<notify::Event>| {
        if let Ok(e) = r {
            if !matches!(e.kind, notify::EventKind::Access(_)) {
                let _ = tx.send(e.paths);
            }
        }
    })
    .context("starting the file watcher")?;
    let abs = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    // Files are watched through their folder, so that editors that save by rename keep being seen.
    let mut wanted: Vec<PathBuf> = vec![abs(path)];
    let mut watched: Vec<PathBuf> = Vec::new();
    let mut last_good = false;
    let is_hit = |paths: &[PathBuf], wanted: &[PathBuf]| {
        paths.iter().any(|p| {
            let p = abs(p);
            wanted
                .iter()
                .any(|w| p == *w || (w.is_dir() && p.starts_with(w)))
        })
    };
    loop {
        match load_graph(path, registry, args) {
            Ok(g) => {
                // Evaluate on a worker; an edit of a watched file meanwhile cancels it (a long NICP is not
                // finished for inputs that are already stale) and starts over.
                t4d_runtime::watch::rearm(
                    &mut watched,
                    &t4d_runtime::watch::watch_targets(&wanted),
                    |op| apply_watch(&mut watcher, op),
                );
                let (sink, _bars) = progress_sink(args.quiet);
                let mut ev2 = Evaluator::new(ev.registry().clone(), ev.cache().clone())
                    .with_target_loading(false);
                ev2.set_events(sink);
                let cancel = ev2.cancel_token();
                let mut superseded = false;
                let outcome = std::thread::scope(|s| {
                    let job = s.spawn(|| ev2.evaluate(&g, &args.target));
                    while !job.is_finished() {
                        if let Ok(paths) = rx.recv_timeout(Duration::from_millis(100)) {
                            if is_hit(&paths, &wanted) && !superseded {
                                superseded = true;
                                cancel.cancel();
                            }
                        }
                    }
                    job.join()
                });
                if superseded {
                    println!("inputs changed during the evaluation: cancelled, starting over");
                    std::thread::sleep(Duration::from_millis(300));
                    while rx.try_recv().is_ok() {}
                    continue;
                }
                let outcome = match outcome {
                    Ok(r) => r.map_err(anyhow::Error::new),
                    Err(_) => Err(anyhow::anyhow!("internal: the evaluation thread panicked")),
                };
                match outcome {
                    Ok(res) => {
                        // A failed report write is an error to show, not a reason to stop watching.
                        if let Err(e) = finish(&res, args) {
                            eprintln!("error: {e:#}");
                        }
                        wanted = res.input_files.iter().map(|p| abs(p)).collect();
                        wanted.push(abs(path));
                    }
                    Err(e) => eprintln!("error: {e:#}"),
                }
                last_good = true;
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                if last_good {
                    eprintln!("(keeping the last good result; fix the graph and save)");
                }
            }
        }
        t4d_runtime::watch::rearm(
            &mut watched,
            &t4d_runtime::watch::watch_targets(&wanted),
            |op| apply_watch(&mut watcher, op),
        );
        println!(
            "watching {} input(s) for changes (Ctrl-C to stop)",
            wanted.len()
        );
        // Block until a wanted file changes, then debounce.
        loop {
            let Ok(paths) = rx.recv() else { return Ok(0) };
            if is_hit(&paths, &wanted) {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(300));
        while rx.try_recv().is_ok() {}
    }
}

/// Carry out one [`t4d_runtime::watch::WatchOp`] on a notify watcher; true when it succeeded.
fn apply_watch(w: &mut impl notify::Watcher, op: t4d_runtime::watch::WatchOp) -> bool {
    match op {
        t4d_runtime::watch::WatchOp::Unwatch(p) => w.unwatch(p).is_ok(),
        t4d_runtime::watch::WatchOp::Watch(p, true) => {
            w.watch(p, notify::RecursiveMode::Recursive).is_ok()
        }
        t4d_runtime::watch::WatchOp::Watch(p, false) => {
            w.watch(p, notify::RecursiveMode::NonRecursive).is_ok()
        }
    }
}

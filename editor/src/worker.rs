//! The evaluation worker: one thread that owns an [`Evaluator`] (whose memory cache persists across runs, so
//! each re-evaluation only cooks what changed and its downstream) and a dedicated rayon pool. The UI sends
//! graph snapshots tagged with a generation; a newer snapshot cancels the one in progress. Events and results
//! come back over a channel, each tagged with its generation, and wake the UI.

use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::thread;

use t4d_runtime::{Cache, CancelToken, EvalResult, Evaluator, Event, EventSink, Graph, Registry};

/// A message from the worker to the UI.
#[derive(Debug)]
pub enum FromWorker {
    /// The worker started evaluating generation `gen`.
    Started(u64),
    Event(u64, Event),
    Done(u64, Result<EvalResult, String>),
}

struct Job {
    gen: u64,
    graph: Graph,
}

/// Handle to the worker thread.
pub struct Worker {
    jobs: Option<Sender<Job>>,
    results: Receiver<FromWorker>,
    current: Arc<Mutex<CancelToken>>,
}

/// How many threads the worker's pool gets: all cores but one (the UI's), at least one;
/// `T4D_EDITOR_THREADS` overrides.
pub fn worker_threads() -> usize {
    if let Some(n) = std::env::var("T4D_EDITOR_THREADS")
        .ok()
        .and_then(|s| s.parse::<usize>().ok())
        .filter(|n| *n > 0)
    {
        return n;
    }
    let cores = thread::available_parallelism().map_or(1, usize::from);
    cores.saturating_sub(1).max(1)
}

impl Worker {
    /// Start the worker. `wake` is called (from the worker thread) whenever there is something to receive.
    pub fn spawn(
        registry: Arc<Registry>,
        cache: Arc<Cache>,
        wake: Arc<dyn Fn() + Send + Sync>,
    ) -> Worker {
        let (jobs_tx, jobs_rx) = channel::<Job>();
        let (res_tx, res_rx) = channel::<FromWorker>();
        let current = Arc::new(Mutex::new(CancelToken::new()));
        let cur = current.clone();
        let spawned = thread::Builder::new()
            .name("t4d-eval".into())
            .spawn(move || run(registry, cache, jobs_rx, res_tx, cur, wake));
        if let Err(e) = spawned {
            eprintln!("t4d-editor: cannot start the evaluation thread: {e}");
        }
        Worker {
            jobs: Some(jobs_tx),
            results: res_rx,
            current,
        }
    }

    /// Evaluate `graph` as generation `gen`, cancelling whatever is running.
    pub fn submit(&self, gen: u64, graph: Graph) {
        self.cancel();
        if let Some(tx) = &self.jobs {
            let _ = tx.send(Job { gen, graph });
        }
    }

    /// Cancel the evaluation in progress.
    pub fn cancel(&self) {
        if let Ok(c) = self.current.lock() {
            c.cancel();
        }
    }

    /// Everything the worker sent since the last call.
    pub fn poll(&self) -> Vec<FromWorker> {
        self.results.try_iter().collect()
    }

    /// Block until the next message (tests), up to `timeout`.
    pub fn recv_timeout(&self, timeout: std::time::Duration) -> Option<FromWorker> {
        self.results.recv_timeout(timeout).ok()
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.cancel();
        self.jobs.take();
    }
}

fn run(
    registry: Arc<Registry>,
    cache: Arc<Cache>,
    jobs: Receiver<Job>,
    out: Sender<FromWorker>,
    current: Arc<Mutex<CancelToken>>,
    wake: Arc<dyn Fn() + Send + Sync>,
) {
    lower_priority();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(worker_threads())
        .thread_name(|i| format!("t4d-eval-{i}"))
        .start_handler(|_| lower_priority())
        .build();
    let mut ev = Evaluator::new(registry, cache);
    while let Ok(mut job) = jobs.recv() {
        // Only the newest snapshot matters.
        while let Ok(newer) = jobs.try_recv() {
            job = newer;
        }
        ev.reset_cancel();
        if let Ok(mut c) = current.lock() {
            *c = ev.cancel_token();
        }
        // A snapshot that arrived while we swapped tokens supersedes this one.
        while let Ok(newer) = jobs.try_recv() {
            job = newer;
        }
        let gen = job.gen;
        let tx = out.clone();
        let w = wake.clone();
        ev.set_events(EventSink::new(move |e| {
            let _ = tx.send(FromWorker::Event(gen, e.clone()));
            w();
        }));
        let _ = out.send(FromWorker::Started(gen));
        wake();
        // All sinks of the graph with its groups inlined (a group's members that feed none of its outputs too).
        let res = match &pool {
            Ok(p) => p.install(|| ev.evaluate(&job.graph, &[])),
            Err(_) => ev.evaluate(&job.graph, &[]),
        }
        .map(|r| load_outputs(&ev, r));
        let _ = out.send(FromWorker::Done(gen, res.map_err(|e| e.to_string())));
        wake();
    }
}

/// The viewport shows any node's outputs: load those a disk-cache hit left on disk, here on the worker thread
/// (the evaluation itself reads only what cooking nodes need). An output that cannot be read is left out (its
/// node shows its summary only) and reported as a warning event.
fn load_outputs(ev: &Evaluator, mut res: EvalResult) -> EvalResult {
    let missing: Vec<(String, String)> = res
        .nodes
        .iter()
        .flat_map(|(id, n)| {
            n.meta
                .keys()
                .filter(|p| !n.outputs.contains_key(*p))
                .map(move |p| (id.clone(), p.clone()))
        })
        .collect();
    for (id, port) in missing {
        match ev.value(&res, &id, &port) {
            Ok(v) => {
                if let Some(n) = res.nodes.get_mut(&id) {
                    n.outputs.insert(port, v);
                }
            }
            Err(e) => ev.events().emit(Event::Warning {
                node: id,
                message: e.to_string(),
            }),
        }
    }
    res
}

/// Give the calling thread the lowest CPU priority (nice 19), so that on a machine with few cores the UI
/// thread and the GL driver win whenever they compete with evaluation. Linux only, best effort: the
/// thread's id is read from `/proc/thread-self` and handed to `renice`, which sets per-thread niceness.
/// `T4D_EDITOR_NICE=0` turns it off.
fn lower_priority() {
    if std::env::var("T4D_EDITOR_NICE").is_ok_and(|v| v == "0") {
        return;
    }
    let Ok(link) = std::fs::read_link("/proc/thread-self") else {
        return;
    };
    let Some(tid) = link
        .file_name()
        .and_then(|t| t.to_str())
        .map(str::to_string)
    else {
        return;
    };
    let _ = std::process::Command::new("renice")
        .args(["-n", "19", "-p", &tid])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status();
}

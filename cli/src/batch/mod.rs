//! `t4d-graph batch MANIFEST`: a dataset of cases, each one graph evaluation with a shared content-addressed
//! cache. Locally several cases run at once (each a child process running `--index I`); on a cluster each case
//! is one task of a Slurm job array (`--slurm`), a Kubernetes Indexed Job or an AWS Batch array job, all through
//! the same `--index` path. Every case writes its outputs and `report.json` into `OUT/<case-id>/`; `--collect`
//! (and the end of a local run) writes `OUT/summary.csv`, `OUT/summary.md` and `OUT/plot.png`.
//!
//! Exit codes (the README's "Datasets and clusters" section): 0 every case succeeded; 1 a case failed on bad
//! input (permanent: do not retry); 2 the manifest or the command line is invalid (permanent); 75 a transient
//! failure (a file could not be read or written, the evaluation was cancelled: retry). A task killed by a
//! signal exits 128 + the signal (transient too).

pub(crate) mod manifest;
mod slurm;
mod summary;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use t4d_runtime::{Cache, CacheLevel, Evaluator, Event, EventSink, Registry};

use crate::common::{open_cache, progress_bar, Outcome};
pub use manifest::Manifest;
use manifest::{file_digest, Case};

/// Every case succeeded (or was already complete).
pub const EXIT_OK: i32 = 0;
/// A case failed on bad input or params: it fails the same way every time, do not retry.
pub const EXIT_FAILED: i32 = 1;
/// The manifest or the command line is invalid: nothing ran.
pub const EXIT_INVALID: i32 = 2;
/// A transient failure (a file could not be read or written, the run was cancelled): retry.
pub const EXIT_TRANSIENT: i32 = 75;

/// The environment variables that carry an array index, in the order they are looked up.
pub const INDEX_VARS: [&str; 3] = [
    "SLURM_ARRAY_TASK_ID",
    "JOB_COMPLETION_INDEX",
    "AWS_BATCH_JOB_ARRAY_INDEX",
];

#[derive(clap::Args, Clone, Debug)]
pub struct BatchArgs {
    /// The manifest (RON), e.g. graphs/batch/quality.ron.
    pub manifest: PathBuf,
    /// Output folder (default: out/batch/<manifest name>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Disk cache folder shared by every case (default: `.t4d-cache/` beside the manifest). On a cluster it
    /// must be on storage that every node sees.
    #[arg(long, conflicts_with = "no_cache")]
    pub cache_dir: Option<PathBuf>,
    /// Do not read or write the disk cache.
    #[arg(long)]
    pub no_cache: bool,
    /// Cases at once (default: half the cores, at least 1).
    #[arg(short, long, value_parser = clap::value_parser!(u32).range(1..=256))]
    pub jobs: Option<u32>,
    /// Skip the cases whose outputs and report are complete and valid.
    #[arg(long)]
    pub resume: bool,
    /// Run exactly one case, the I-th (from 0). Without a value the index comes from the scheduler:
    /// SLURM_ARRAY_TASK_ID, JOB_COMPLETION_INDEX (Kubernetes) or AWS_BATCH_JOB_ARRAY_INDEX.
    #[arg(long, value_name = "I", num_args = 0..=1, conflicts_with_all = ["collect", "slurm"])]
    pub index: Option<Option<usize>>,
    /// Only build the summary from the per-case folders.
    #[arg(long, conflicts_with = "slurm")]
    pub collect: bool,
    /// Print the Slurm job array script (and write it to OUT/slurm/).
    #[arg(long)]
    pub slurm: bool,
    /// With --slurm: submit the array and the collecting job with sbatch.
    #[arg(long, requires = "slurm")]
    pub submit: bool,
    /// With --slurm: CPUs per array task (default: the manifest's `slurm.cpus_per_task`, else 2).
    #[arg(long, requires = "slurm", value_parser = clap::value_parser!(u32).range(1..=1024))]
    pub cpus_per_task: Option<u32>,
    /// With --slurm: time limit per task, e.g. 00:30:00 (default: the manifest's, else 00:30:00).
    #[arg(long, requires = "slurm")]
    pub time: Option<String>,
    /// With --slurm: at most K tasks at once (`--array=0-(N-1)%K`; default: the manifest's, else all).
    #[arg(long, requires = "slurm", value_parser = clap::value_parser!(u32).range(1..))]
    pub max_parallel: Option<u32>,
    /// With --slurm: the partition.
    #[arg(long, requires = "slurm")]
    pub partition: Option<String>,
    /// No progress bar, no table.
    #[arg(short, long)]
    pub quiet: bool,
}

/// A transient failure (exit 75): retrying may succeed.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Transient(pub String);

/// An I/O error as a transient failure.
pub fn transient(what: impl std::fmt::Display, e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::Error::new(Transient(format!("{what}: {e}")))
}

/// Run the batch command; errors are printed here and mapped to [`EXIT_TRANSIENT`] or [`EXIT_INVALID`].
pub fn run(registry: &Arc<Registry>, args: &BatchArgs) -> i32 {
    match run_inner(registry, args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.chain().any(|c| c.is::<Transient>()) {
                EXIT_TRANSIENT
            } else {
                EXIT_INVALID
            }
        }
    }
}

fn run_inner(registry: &Arc<Registry>, args: &BatchArgs) -> Result<i32> {
    let cwd = std::env::current_dir().map_err(|e| transient("the working directory", e))?;
    let out = match &args.out {
        Some(o) => cwd.join(o),
        None => {
            let stem = args
                .manifest
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned());
            cwd.join("out/batch")
                .join(stem.unwrap_or_else(|| "batch".into()))
        }
    };
    let m = Manifest::load(&args.manifest, registry, &out)?;
    let cache_dir = (!args.no_cache).then(|| match &args.cache_dir {
        Some(d) => cwd.join(d),
        None => m.path.parent().unwrap_or(Path::new("/")).join(".t4d-cache"),
    });
    if args.collect {
        let s = summary::collect(&m);
        s.write(&m)?;
        if !args.quiet {
            println!("{}", s.table);
        }
        println!("wrote {}", s.written(&m));
        return Ok(s.exit_code());
    }
    if args.slurm {
        return slurm::script(&m, args, cache_dir.as_deref());
    }
    if let Some(index) = args.index {
        let i = match index {
            Some(i) => i,
            None => index_from_env()?,
        };
        let Some(case) = m.cases.get(i) else {
            bail!(
                "--index {i}: the manifest {} has {} cases (0 to {})",
                m.path.display(),
                m.cases.len(),
                m.cases.len() - 1
            );
        };
        if args.resume && complete(case).is_ok() {
            println!("case `{}` ({i}) is complete: skipped", case.id);
            return Ok(EXIT_OK);
        }
        let cache = open_cache(cache_dir);
        return run_case(registry, &m, i, Arc::new(cache), args.quiet);
    }
    run_local(&m, args, cache_dir.as_deref())
}

/// The array index from the first of [`INDEX_VARS`] that is set.
fn index_from_env() -> Result<usize> {
    for var in INDEX_VARS {
        if let Ok(v) = std::env::var(var) {
            return v
                .trim()
                .parse()
                .with_context(|| format!("--index: {var}={v:?} is not an index"));
        }
    }
    bail!(
        "--index without a value takes the index from {}, and none is set",
        INDEX_VARS.join(", ")
    )
}

/// What a case wrote into `OUT/<id>/report.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CaseReport {
    pub case: String,
    pub index: usize,
    /// "ok" or "failed".
    pub status: String,
    /// For a failed case: "permanent" (bad input) or "transient" (retry).
    #[serde(default)]
    pub failure: Option<String>,
    #[serde(default)]
    pub error: Option<String>,
    pub ms: f64,
    pub fingerprint: String,
    pub graph: String,
    #[serde(default)]
    pub host: String,
    /// Evaluate's, TrackingError's and other nodes' metrics.
    #[serde(default)]
    pub metrics: std::collections::BTreeMap<String, f64>,
    /// Every file the case wrote (path relative to its folder) with its blake3 digest.
    #[serde(default)]
    pub files: std::collections::BTreeMap<String, String>,
    /// Per node: id, type, status (computed, cached (disk), …), ms, outputs.
    #[serde(default)]
    pub nodes: serde_json::Value,
}

pub const REPORT: &str = "report.json";

/// The case's report, if it says the case succeeded with this manifest's graph and every file it lists is
/// there with the same content; else why not.
pub fn complete(case: &Case) -> Result<CaseReport, String> {
    let p = case.dir.join(REPORT);
    let text = std::fs::read_to_string(&p).map_err(|e| format!("{}: {e}", p.display()))?;
    let r: CaseReport = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))?;
    if r.status != "ok" {
        return Err(format!("failed: {}", r.error.as_deref().unwrap_or("")));
    }
    if r.fingerprint != case.fingerprint {
        return Err("the case changed since it ran".into());
    }
    for (rel, digest) in &r.files {
        let f = case.dir.join(rel);
        match file_digest(&f) {
            Ok(d) if d == *digest => {}
            Ok(_) => return Err(format!("{} changed since the case ran", f.display())),
            Err(e) => return Err(format!("{}: {e}", f.display())),
        }
    }
    Ok(r)
}

/// Files below `dir` (relative paths), except the report and temporaries (names starting with `.`).
fn case_files(dir: &Path, rel: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for e in std::fs::read_dir(dir.join(rel))? {
        let e = e?;
        let name = e.file_name();
        if name.to_string_lossy().starts_with('.') || (rel.as_os_str().is_empty() && name == REPORT)
        {
            continue;
        }
        let r = rel.join(&name);
        if e.file_type()?.is_dir() {
            case_files(dir, &r, out)?;
        } else {
            out.push(r);
        }
    }
    Ok(())
}

/// Event lines of one case for its log: which node cooked, came from the cache, failed; warnings.
fn log_sink(id: &str, quiet: bool) -> EventSink {
    let id = id.to_string();
    EventSink::new(move |e| {
        let line = match e {
            Event::Cooked { node, ms } if !quiet => format!("node `{node}` cooked in {ms:.0} ms"),
            Event::CacheHit { node, level } if !quiet => {
                let level = match level {
                    CacheLevel::Memory => "memory",
                    CacheLevel::Disk => "disk",
                };
                format!("node `{node}` cached ({level})")
            }
            Event::Failed { node, error } => format!("node `{node}` failed: {error}"),
            Event::Warning { node, message } => crate::eval::warning_line(node, message),
            _ => return,
        };
        eprintln!("[{id}] {line}");
    })
}

/// Evaluate case `i` into its folder and write its report; the exit code says how it went.
pub fn run_case(
    registry: &Arc<Registry>,
    m: &Manifest,
    i: usize,
    cache: Arc<Cache>,
    quiet: bool,
) -> Result<i32> {
    let case = &m.cases[i];
    let at = m.at(case);
    let host = std::env::var("HOSTNAME")
        .ok()
        .or_else(|| std::fs::read_to_string("/proc/sys/kernel/hostname").ok())
        .unwrap_or_default()
        .trim()
        .to_string();
    let attempt =
        std::env::var("SLURM_RESTART_COUNT").map_or(String::new(), |n| format!(", restart {n}"));
    eprintln!(
        "[{}] case {} of {} (index {i}): {} on {host}{attempt}",
        case.id,
        i + 1,
        m.cases.len(),
        case.graph_path.display()
    );
    std::fs::create_dir_all(&case.dir).map_err(|e| transient(case.dir.display(), e))?;
    // A report left by an earlier run must not vouch for what this one writes.
    match std::fs::remove_file(case.dir.join(REPORT)) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(transient(case.dir.join(REPORT).display(), e))
        }
        _ => {}
    }
    let ev = Evaluator::new(registry.clone(), cache)
        .with_target_loading(false)
        .with_events(log_sink(&case.id, quiet));
    let t0 = Instant::now();
    let res = ev
        .evaluate(&case.graph, &[])
        .map_err(|e| anyhow::anyhow!("{at}{e}"))?;
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    let o = Outcome::of(&res);
    let mut rels = Vec::new();
    case_files(&case.dir, Path::new(""), &mut rels)
        .map_err(|e| transient(case.dir.display(), e))?;
    let mut files = std::collections::BTreeMap::new();
    for r in rels {
        let d = file_digest(&case.dir.join(&r)).map_err(|e| transient(r.display(), e))?;
        files.insert(r.to_string_lossy().into_owned(), d);
    }
    let report = CaseReport {
        case: case.id.clone(),
        index: i,
        status: if o.ok { "ok" } else { "failed" }.into(),
        failure: (!o.ok).then(|| {
            if o.transient {
                "transient"
            } else {
                "permanent"
            }
            .into()
        }),
        error: o
            .error
            .clone()
            .or_else(|| (!o.ok).then(|| "cancelled".into())),
        ms,
        fingerprint: case.fingerprint.clone(),
        graph: case.graph_path.display().to_string(),
        host,
        metrics: o.values,
        files,
        nodes: res.report_json()["nodes"].clone(),
    };
    let text = serde_json::to_string_pretty(&report)?;
    let p = case.dir.join(REPORT);
    t4d_runtime::write_atomic(&p, text.as_bytes()).map_err(|e| transient(p.display(), e))?;
    if o.ok {
        eprintln!("[{}] ok in {:.1} s", case.id, ms / 1e3);
        Ok(EXIT_OK)
    } else {
        let kind = report.failure.as_deref().unwrap_or("permanent");
        eprintln!(
            "error: {at}failed ({kind}): {}",
            report.error.as_deref().unwrap_or("")
        );
        Ok(if o.transient {
            EXIT_TRANSIENT
        } else {
            EXIT_FAILED
        })
    }
}

struct Running {
    index: usize,
    child: Child,
    log: PathBuf,
}

/// Run every case on this machine, `--jobs` at once, each as a child process `batch MANIFEST --index I` (so one
/// case's crash never takes the others with it) sharing the disk cache; then write the summary.
fn run_local(m: &Manifest, args: &BatchArgs, cache_dir: Option<&Path>) -> Result<i32> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = args.jobs.map_or((cores / 2).max(1), |j| j as usize);
    let threads = (cores / jobs).max(1);
    let exe = std::env::current_exe().map_err(|e| transient("locating t4d-graph", e))?;
    let logs = m.out.join("logs");
    std::fs::create_dir_all(&logs).map_err(|e| transient(logs.display(), e))?;
    let t0 = Instant::now();
    let mut pending: Vec<usize> = Vec::new();
    let mut skipped = 0;
    for (i, c) in m.cases.iter().enumerate() {
        if args.resume && complete(c).is_ok() {
            skipped += 1;
        } else {
            pending.push(i);
        }
    }
    let total = pending.len();
    if !args.quiet && skipped > 0 {
        println!("{skipped} of {} cases complete: skipped", m.cases.len());
    }
    let pb = if args.quiet || total == 0 {
        indicatif::ProgressBar::hidden()
    } else {
        progress_bar(total as u64, "cases")
    };
    pb.enable_steady_tick(Duration::from_millis(250));
    pending.reverse();
    let spawner = Spawner {
        m,
        exe: &exe,
        logs: &logs,
        cache_dir,
        threads,
    };
    let mut running: Vec<Running> = Vec::new();
    let mut tally = Tally::default();
    while !pending.is_empty() || !running.is_empty() {
        while running.len() < jobs {
            let Some(i) = pending.pop() else { break };
            running.push(spawner.spawn(i)?);
        }
        let ids: Vec<&str> = running
            .iter()
            .map(|r| m.cases[r.index].id.as_str())
            .collect();
        pb.set_message(format!(
            "{} failed, {} running: {}",
            tally.failed,
            running.len(),
            ids.join(", ")
        ));
        std::thread::sleep(Duration::from_millis(50));
        reap(m, &mut running, &pb, &mut tally)?;
    }
    pb.finish_and_clear();
    let Tally {
        done,
        failed,
        failed_transient,
    } = tally;
    let s = summary::collect(m);
    let changed = s.write(m)?;
    if !args.quiet {
        if total > 0 || changed {
            println!("{}", s.table);
        }
        println!(
            "{done} case(s) run, {failed} failed, {skipped} skipped in {:.1} s; {} {}",
            t0.elapsed().as_secs_f64(),
            if changed { "wrote" } else { "unchanged:" },
            s.written(m)
        );
    }
    Ok(if failed == 0 {
        s.exit_code()
    } else if failed == failed_transient {
        EXIT_TRANSIENT
    } else {
        EXIT_FAILED
    })
}

/// The cases run so far by [`run_local`]: finished, failed, and failed with a transient exit.
#[derive(Default)]
struct Tally {
    done: usize,
    failed: usize,
    failed_transient: usize,
}

/// What [`run_local`] starts each case's child process with.
struct Spawner<'a> {
    m: &'a Manifest,
    exe: &'a Path,
    logs: &'a Path,
    cache_dir: Option<&'a Path>,
    threads: usize,
}

impl Spawner<'_> {
    /// Start case `i` as `batch MANIFEST --index I`, its output going to its log.
    fn spawn(&self, i: usize) -> Result<Running> {
        let (m, exe) = (self.m, self.exe);
        let case = &m.cases[i];
        let log = self.logs.join(format!("{}.log", case.id));
        let f = std::fs::File::create(&log).map_err(|e| transient(log.display(), e))?;
        let f2 = f.try_clone().map_err(|e| transient(log.display(), e))?;
        let mut cmd = Command::new(exe);
        cmd.arg("batch")
            .arg(&m.path)
            .arg("--index")
            .arg(i.to_string())
            .arg("--out")
            .arg(&m.out);
        match self.cache_dir {
            Some(d) => cmd.arg("--cache-dir").arg(d),
            None => cmd.arg("--no-cache"),
        };
        if std::env::var_os("RAYON_NUM_THREADS").is_none() {
            cmd.env("RAYON_NUM_THREADS", self.threads.to_string());
        }
        let child = cmd
            .stdin(Stdio::null())
            .stdout(f)
            .stderr(f2)
            .spawn()
            .map_err(|e| transient(format!("starting {}", exe.display()), e))?;
        Ok(Running {
            index: i,
            child,
            log,
        })
    }
}

/// Collect the cases of `running` that have exited: count them, and print why each failed one failed (its
/// report's error, else the last error of its log) and whether that is transient.
fn reap(
    m: &Manifest,
    running: &mut Vec<Running>,
    pb: &indicatif::ProgressBar,
    tally: &mut Tally,
) -> Result<()> {
    let mut k = 0;
    while k < running.len() {
        let status = running[k]
            .child
            .try_wait()
            .map_err(|e| transient("waiting for a case", e))?;
        let Some(status) = status else {
            k += 1;
            continue;
        };
        let r = running.swap_remove(k);
        let case = &m.cases[r.index];
        tally.done += 1;
        pb.inc(1);
        if status.success() {
            continue;
        }
        tally.failed += 1;
        let code = status.code();
        let transient_exit = code.is_none_or(|c| c == EXIT_TRANSIENT);
        tally.failed_transient += transient_exit as usize;
        let why = std::fs::read_to_string(case.dir.join(REPORT))
            .ok()
            .and_then(|t| serde_json::from_str::<CaseReport>(&t).ok())
            .and_then(|rep| rep.error)
            .unwrap_or_else(|| match code {
                Some(c) => last_error(&r.log).unwrap_or_else(|| format!("exit code {c}")),
                None => "killed by a signal".into(),
            });
        let kind = if transient_exit {
            "transient"
        } else {
            "permanent"
        };
        pb.suspend(|| {
            eprintln!(
                "error: {}failed ({kind}): {why} (log: {})",
                m.at(case),
                r.log.display()
            )
        });
    }
    Ok(())
}

/// The last `error:` line of a log.
fn last_error(log: &Path) -> Option<String> {
    let text = std::fs::read_to_string(log).ok()?;
    text.lines()
        .rev()
        .find_map(|l| l.strip_prefix("error: "))
        .map(str::to_string)
}

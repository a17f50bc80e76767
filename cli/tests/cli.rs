//! The `t4d-graph` command line: exit codes, error messages, --set, --report, caching across processes.
// Tests may panic on failure: unwrap/expect in the helpers outside #[test] too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

mod common;
use common::{bin, run, G};

#[test]
fn eval_report_set_and_second_process_cache() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("g.ron");
    std::fs::write(&g, G).unwrap();
    let (code, out, err) = run(&["eval", "g.ron", "--report", "r.json"], dir.path());
    assert_eq!(code, 0, "{out}\n{err}");
    assert!(out.contains("sum") && out.contains("computed"), "{out}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("r.json")).unwrap()).unwrap();
    let sum = r["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["id"] == "sum")
        .unwrap()
        .clone();
    assert_eq!(sum["type"], "Add");
    assert_eq!(sum["status"], "computed");
    assert_eq!(sum["outputs"]["out"], "5");
    assert!(r["total_ms"].as_f64().is_some());
    assert!(dir.path().join(".t4d-cache").is_dir());

    // A second process finds everything on disk.
    let (code, out, _) = run(&["eval", "g.ron", "--report", "r.json"], dir.path());
    assert_eq!(code, 0);
    assert_eq!(out.matches("cached (disk)").count(), 3, "{out}");

    // --set changes one node and its downstream only.
    let (code, _, _) = run(
        &["eval", "g.ron", "--set", "y.value=10", "--report", "r.json"],
        dir.path(),
    );
    assert_eq!(code, 0);
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("r.json")).unwrap()).unwrap();
    let status = |id: &str| {
        r["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|n| n["id"] == id)
            .unwrap()["status"]
            .clone()
    };
    assert_eq!(status("x"), "cached (disk)");
    assert_eq!(status("y"), "computed");
    assert_eq!(status("sum"), "computed");

    // --no-cache computes everything; --target restricts.
    let (code, out, _) = run(
        &["eval", "g.ron", "--no-cache", "--target", "x"],
        dir.path(),
    );
    assert_eq!(code, 0);
    assert!(out.contains("computed") && !out.contains("sum"), "{out}");
}

#[test]
fn bad_input_gives_located_errors_and_nonzero_exit() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    std::fs::write(p.join("bad.ron"), G.replace("\"Add\"", "\"Ad\"")).unwrap();
    let (code, _, err) = run(&["eval", "bad.ron"], p);
    assert_ne!(code, 0);
    assert!(
        err.contains("bad.ron:7:") && err.contains("unknown node type `Ad`, did you mean `Add`?"),
        "{err}"
    );

    let (code, _, err) = run(&["eval", "g.ron"], p);
    assert_ne!(code, 0);
    assert!(err.contains("g.ron"), "{err}");

    std::fs::write(p.join("g.ron"), G).unwrap();
    let (code, _, err) = run(&["eval", "g.ron", "--set", "x.valeu=1"], p);
    assert_ne!(code, 0);
    assert!(
        err.contains("no param `valeu`, did you mean `value`?"),
        "{err}"
    );
    let (code, _, err) = run(&["eval", "g.ron", "--set", "x.value=abc"], p);
    assert_ne!(code, 0);
    assert!(err.contains("expected a number"), "{err}");
    let (code, _, err) = run(&["validate", "bad.ron"], p);
    assert_ne!(code, 0);
    assert!(err.contains("Ad"), "{err}");
    let (code, out, _) = run(&["validate", "g.ron"], p);
    assert_eq!(code, 0);
    assert!(out.contains("ok"));
}

#[test]
fn nodes_and_dot() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("g.ron"), G).unwrap();
    let (code, out, _) = run(&["nodes"], dir.path());
    assert_eq!(code, 0);
    assert!(out.contains("Constant"));
    let (code, out, _) = run(&["nodes", "Add"], dir.path());
    assert_eq!(code, 0);
    assert!(out.contains("offset") && out.contains("Scalar"), "{out}");
    let (code, _, err) = run(&["nodes", "Addd"], dir.path());
    assert_ne!(code, 0);
    assert!(err.contains("did you mean `Add`"), "{err}");
    let (code, out, _) = run(&["dot", "g.ron"], dir.path());
    assert_eq!(code, 0);
    assert!(
        out.starts_with("digraph") && out.contains("\"x\":\"out\" -> \"sum\":\"a\""),
        "{out}"
    );
}

#[test]
fn overhead_bench_runs() {
    let dir = tempfile::tempdir().unwrap();
    let (code, out, err) = run(
        &["bench", "overhead", "--nodes", "50", "--reps", "2"],
        dir.path(),
    );
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("all cached"), "{out}");
}

#[test]
fn nicp_bench_runs() {
    let dir = tempfile::tempdir().unwrap();
    let (code, out, err) = run(
        &["bench", "nicp", "--frames", "1", "--reps", "1"],
        dir.path(),
    );
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("308 nodes") && out.contains("fps"), "{out}");
    let (code, _, err) = run(&["bench", "nope"], dir.path());
    assert_eq!(code, 2);
    assert!(err.contains("available: overhead, nicp"), "{err}");
}

#[test]
fn watch_re_evaluates_on_change_and_survives_a_bad_edit() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("g.ron");
    std::fs::write(&g, G).unwrap();
    let mut w = Watch::start(&["watch", "g.ron", "--no-cache"], dir.path());
    let ok1 = w.wait_for(20, &|l| l.starts_with("sum") && l.contains("out: 5"));
    let ok1b = ok1 && w.wait_for(20, &|l| l.starts_with("watching"));
    std::fs::write(&g, G.replace("3.0", "4.0")).unwrap();
    let ok2 = ok1b
        && w.wait_for(20, &|l| l.starts_with("sum") && l.contains("out: 6"))
        && w.wait_for(20, &|l| l.starts_with("watching"));
    std::fs::write(&g, "(version: 1, nodes: { oops").unwrap();
    // stdout and stderr are read by two threads, so "watching" may arrive before or after the error line.
    let ok3 = ok2 && w.wait_for(20, &|l| l.starts_with("ERR") && l.contains("g.ron"));
    std::thread::sleep(std::time::Duration::from_millis(500));
    std::fs::write(&g, G.replace("3.0", "5.0")).unwrap();
    let ok4 = ok3 && w.wait_for(20, &|l| l.starts_with("sum") && l.contains("out: 7"));
    assert!(ok1 && ok1b, "first evaluation");
    assert!(ok2, "re-evaluation after an edit");
    assert!(ok3, "a bad edit is reported; output: {:#?}", w.seen);
    assert!(ok4, "watching goes on after a bad edit");
}

#[test]
fn bench_rejects_zero_repetitions_without_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    for args in [
        ["bench", "overhead", "--reps", "0"],
        ["bench", "overhead", "--nodes", "0"],
        ["bench", "nicp", "--frames", "0"],
    ] {
        let (code, _, err) = run(&args, dir.path());
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains("is not in 1.."), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

/// A running `t4d-graph watch`: its stdout and stderr lines (stderr prefixed `ERR `) read by two threads.
struct Watch {
    child: std::process::Child,
    lines: std::sync::mpsc::Receiver<String>,
    seen: Vec<String>,
}

impl Watch {
    fn start(args: &[&str], cwd: &Path) -> Watch {
        use std::io::{BufRead, BufReader};
        let mut child = Command::new(bin())
            .args(args)
            .current_dir(cwd)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let (tx, lines) = std::sync::mpsc::channel::<String>();
        let (out, err) = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
        let tx2 = tx.clone();
        std::thread::spawn(move || {
            BufReader::new(out)
                .lines()
                .map_while(Result::ok)
                .for_each(|l| drop(tx.send(l)))
        });
        std::thread::spawn(move || {
            BufReader::new(err)
                .lines()
                .map_while(Result::ok)
                .for_each(|l| drop(tx2.send(format!("ERR {l}"))))
        });
        Watch {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    /// Whether a line matching `pred` arrives within `secs`.
    fn wait_for(&mut self, secs: u64, pred: &dyn Fn(&str) -> bool) -> bool {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(secs);
        while std::time::Instant::now() < deadline {
            if let Ok(l) = self
                .lines
                .recv_timeout(std::time::Duration::from_millis(200))
            {
                self.seen.push(l.clone());
                if pred(&l) {
                    return true;
                }
            }
        }
        false
    }
}

impl Drop for Watch {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A `--report` that cannot be written is an error to show; `watch` goes on and re-evaluates the next edit.
#[test]
fn watch_survives_a_failed_report_write() {
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("g.ron");
    std::fs::write(&g, G).unwrap();
    std::fs::write(
        dir.path().join("blocker"),
        "a file, so no folder can be made here",
    )
    .unwrap();
    let mut w = Watch::start(
        &["watch", "g.ron", "--no-cache", "--report", "blocker/r.json"],
        dir.path(),
    );
    let reported = w.wait_for(20, &|l| {
        l.starts_with("ERR") && l.contains("blocker/r.json")
    });
    // stdout and stderr are read by two threads: "watching" may come before or after the error line.
    let watching = reported
        && (w.seen.iter().any(|l| l.starts_with("watching"))
            || w.wait_for(20, &|l| l.starts_with("watching")));
    std::thread::sleep(std::time::Duration::from_millis(300));
    std::fs::write(&g, G.replace("3.0", "4.0")).unwrap();
    let again = watching && w.wait_for(20, &|l| l.starts_with("sum") && l.contains("out: 6"));
    assert!(reported, "the failed write is reported: {:#?}", w.seen);
    assert!(watching && again, "watch goes on: {:#?}", w.seen);
}

/// An edit during a long evaluation (NICP on 30 frames) cancels it and starts over with the new graph, instead of
/// finishing the stale one first.
#[test]
fn watch_cancels_an_evaluation_whose_inputs_changed() {
    let dir = tempfile::tempdir().unwrap();
    let fox = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/fox/Fox.glb");
    let graph = |frames: u32| {
        format!(
            r#"(version: 1, nodes: {{
    "source": (type: "LoadAnimatedMesh", params: {{ "path": "{}", "clip": "Walk", "frames": {frames} }}),
    "render": (type: "RenderDepth"), "bp": (type: "BackProject"), "graph": (type: "DeformGraphBuild"),
    "nicp": (type: "NICP"),
}}, wires: [("source.sequence", "render.sequence"), ("render.video", "bp.video"), ("bp.mesh", "graph.mesh"),
    ("bp.mesh", "nicp.mesh"), ("graph.graph", "nicp.graph"), ("bp.clouds", "nicp.clouds")])"#,
            fox.display()
        )
    };
    let g = dir.path().join("g.ron");
    std::fs::write(&g, graph(30)).unwrap();
    let mut w = Watch::start(&["watch", "g.ron", "--no-cache"], dir.path());
    std::thread::sleep(std::time::Duration::from_millis(1500));
    std::fs::write(&g, graph(2)).unwrap();
    let cancelled = w.wait_for(60, &|l| l.contains("cancelled, starting over"));
    let redone = cancelled && w.wait_for(120, &|l| l.starts_with("nicp") && l.contains("2 frames"));
    assert!(
        cancelled,
        "the stale evaluation is cancelled: {:#?}",
        w.seen
    );
    assert!(redone, "the new graph is evaluated: {:#?}", w.seen);
    assert!(
        !w.seen
            .iter()
            .any(|l| l.starts_with("nicp") && l.contains("30 frames")),
        "the stale NICP never finished: {:#?}",
        w.seen
    );
}

/// Groups on the command line (issue 18): `nodes` lists the skeletonizer groups with their ports, and
/// `compare --swap` gives one row per swapped group from one graph; its `ours` row is the graph as it is.
#[test]
fn nodes_lists_groups_and_compare_swaps_the_skeletonizer() {
    let repo = common::repo();
    let (code, out, err) = run(&["nodes"], &repo);
    assert_eq!(code, 0, "{err}");
    for g in ["ours", "zhang", "le"] {
        let line = out
            .lines()
            .find(|l| l.contains(&format!("group:skeleton/{g}.ron")))
            .unwrap_or_else(|| panic!("no group {g} in {out}"));
        assert!(
            line.contains(
                "(camera?: Camera, mesh: Mesh, trajectory: Trajectory) → skeleton: MotionSkeleton"
            ),
            "{line}"
        );
    }
    let (code, out, err) = run(&["nodes", "group:skeleton/ours.ron"], &repo);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("split_epsilon") && out.contains("can be swapped for: group:skeleton/le.ron"),
        "{out}"
    );

    let dir = tempfile::tempdir().unwrap();
    let out_json = dir.path().join("eval.json");
    let sets = [
        "--set",
        "source.frames=8",
        "--set",
        "target.frames=8",
        "--set",
        &format!("evaluate.out={}", out_json.display()),
        "--set",
        &format!("export.path={}", dir.path().join("eval.glb").display()),
    ];
    let cache = dir.path().join("cache");
    let cache = cache.to_str().unwrap();
    let mut args = vec![
        "compare",
        "graphs/eval.ron",
        "--json",
        "-q",
        "--cache-dir",
        cache,
    ];
    args.extend(sets);
    let (code, plain, err) = run(&args, &repo);
    assert_eq!(code, 0, "{err}");
    args.extend(["--swap", "skeleton=ours,zhang"]);
    let (code, swapped, err) = run(&args, &repo);
    assert_eq!(code, 0, "{err}");
    let plain: serde_json::Value = serde_json::from_str(&plain).unwrap();
    let swapped: serde_json::Value = serde_json::from_str(&swapped).unwrap();
    assert_eq!(swapped.as_array().unwrap().len(), 2, "{swapped}");
    assert_eq!(swapped[0]["graph"], "graphs/eval.ron [skeleton=ours]");
    assert_eq!(swapped[1]["graph"], "graphs/eval.ron [skeleton=zhang]");
    for k in ["pje", "re", "lpe"] {
        assert!(plain[0][k].is_f64(), "{plain}");
        assert_eq!(swapped[0][k], plain[0][k], "{k}");
        assert!(swapped[1][k].is_f64(), "{swapped}");
    }
    assert_ne!(swapped[0]["re"], swapped[1]["re"]);
    // Each variant wrote its own report (output paths get the variant's name), and ours re-cooked nothing
    // (keyed as the plain graph's, apart from the renamed outputs).
    assert!(
        dir.path().join("eval_ours.json").is_file() && dir.path().join("eval_zhang.json").is_file()
    );
    let computed: Vec<&str> = swapped[0]["computed"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|v| v.as_str())
        .collect();
    assert!(
        computed.iter().all(|n| ["evaluate", "export"].contains(n)),
        "{computed:?}"
    );
    // A name that is no group with the node's ports.
    let (code, _, err) = run(
        &[
            "compare",
            "graphs/eval.ron",
            "--swap",
            "skeleton=nope",
            "--no-cache",
            "-q",
        ],
        &repo,
    );
    assert_ne!(code, 0);
    assert!(
        err.contains("`nope` is no node type and no group with the ports of `skeleton`"),
        "{err}"
    );
}

//! `t4d-graph batch`: manifest validation, a local batch with a broken case, --resume, --index from the
//! schedulers' variables, exit codes, the Slurm scripts and their submission (with a stand-in `sbatch`), and
//! four processes evaluating one graph into one cache folder at once.
// Tests may panic on failure: unwrap/expect in the helpers outside #[test] too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

mod common;
use common::{bin, repo, run, run_env, G};

/// A manifest of cheap cases over `g.ron` (the sum graph) in `dir`.
fn sum_manifest(dir: &Path, cases: &str) -> PathBuf {
    std::fs::write(dir.join("g.ron"), G).unwrap();
    let p = dir.join("m.ron");
    std::fs::write(
        &p,
        format!("(\n    graph: \"g.ron\",\n    cases: [\n{cases}\n    ],\n)\n"),
    )
    .unwrap();
    p
}

fn report(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

#[test]
fn invalid_manifests_are_refused_before_anything_runs_naming_case_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    let bad = [
        (
            "        (id: \"a\"),\n        (id: \"a\"),",
            vec!["m.ron:5: case `a`", "appears twice (first at line 4)"],
        ),
        (
            "        (id: \"a\"),\n        (id: \"b\", set: [\"x.valeu=1\"]),",
            vec![
                "m.ron:5: case `b`",
                "no param `valeu`, did you mean `value`?",
            ],
        ),
        (
            "        (id: \"a/b\"),",
            vec!["m.ron:4: case `a/b`", "letters, digits"],
        ),
        ("        (id: \"logs\"),", vec!["case `logs`", "reserved"]),
        (
            "        (id: \"a\", graph: \"nope.ron\"),",
            vec!["m.ron:4: case `a`", "nope.ron"],
        ),
        (
            "        (id: \"a\", colour: 3),",
            vec!["m.ron:4:", "colour"],
        ),
    ];
    for (cases, want) in bad {
        let m = sum_manifest(p, cases);
        let (code, out, err) = run(&["batch", m.to_str().unwrap(), "--out", "o"], p);
        assert_eq!(code, 2, "{cases}\n{out}\n{err}");
        for w in want {
            assert!(err.contains(w), "{cases}: want {w:?} in {err}");
        }
        assert!(!p.join("o").join("a").exists(), "nothing may run: {cases}");
    }
    // An input that does not exist, named with its node and param.
    std::fs::write(
        p.join("m.ron"),
        format!(
            "(graph: \"{}\", cases: [(id: \"gone\", set: [\"source.path=missing.glb\"])])",
            repo().join("graphs/eval.ron").display()
        ),
    )
    .unwrap();
    let (code, _, err) = run(&["batch", "m.ron"], p);
    assert_eq!(code, 2);
    assert!(
        err.contains("m.ron:1: case `gone`: node `source`: param `path`")
            && err.contains("missing.glb does not exist"),
        "{err}"
    );
}

#[test]
fn index_from_the_schedulers_environment_runs_one_case() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    let m = sum_manifest(
        p,
        "(id: \"a\"), (id: \"b\", set: [\"y.value=10\"]), (id: \"c\", set: [\"y.value=20\"])",
    );
    let m = m.to_str().unwrap();
    for (var, i, id) in [
        ("SLURM_ARRAY_TASK_ID", "1", "b"),
        ("JOB_COMPLETION_INDEX", "2", "c"),
        ("AWS_BATCH_JOB_ARRAY_INDEX", "0", "a"),
    ] {
        let out = p.join(format!("out_{var}"));
        let (code, o, e) = run_env(
            &["batch", m, "--index", "--out", out.to_str().unwrap()],
            p,
            &[(var, i)],
        );
        assert_eq!(code, 0, "{o}\n{e}");
        let dirs: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n != "logs")
            .collect();
        assert_eq!(dirs, vec![id.to_string()], "{var}");
        let r = report(&out.join(id));
        assert_eq!(r["status"], "ok");
        assert_eq!(r["index"], i.parse::<u64>().unwrap());
    }
    // An explicit index; out of range; no variable; a bad variable.
    let (code, _, _) = run(&["batch", m, "--index", "2", "--out", "o"], p);
    assert_eq!(code, 0);
    let sum = |id: &str| {
        let r = report(&p.join("o").join(id));
        r["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|n| n["id"] == "sum")
            .unwrap()["outputs"]["out"]
            .clone()
    };
    assert_eq!(sum("c"), "22");
    let (code, _, err) = run(&["batch", m, "--index", "3"], p);
    assert_eq!(code, 2);
    assert!(err.contains("has 3 cases (0 to 2)"), "{err}");
    let (code, _, err) = run(&["batch", m, "--index"], p);
    assert_eq!(code, 2);
    assert!(err.contains("SLURM_ARRAY_TASK_ID"), "{err}");
    let (code, _, err) = run_env(&["batch", m, "--index"], p, &[("SLURM_ARRAY_TASK_ID", "x")]);
    assert_eq!(code, 2);
    assert!(
        err.contains("SLURM_ARRAY_TASK_ID=\"x\" is not an index"),
        "{err}"
    );
    // A case folder that cannot be created is a transient failure (75): retry.
    std::fs::write(p.join("blocked"), "").unwrap();
    std::fs::create_dir_all(p.join("blocked_out")).unwrap();
    std::fs::write(
        p.join("blocked_out").join("a"),
        "a file where the folder goes",
    )
    .unwrap();
    let (code, _, err) = run(&["batch", m, "--index", "0", "--out", "blocked_out"], p);
    assert_eq!(code, 75, "{err}");
}

/// A manifest of real cases over graphs/eval.ron on the bundled Fox (few frames), plus one whose model is a
/// corrupt file.
fn fox_manifest(dir: &Path, with_broken: bool) -> PathBuf {
    let fox = repo().join("data/fox/Fox.glb");
    std::fs::write(dir.join("broken.glb"), b"glTF this is not").unwrap();
    let broken = if with_broken {
        "(id: \"broken\", set: [\"source.path=broken.glb\"]),"
    } else {
        ""
    };
    let text = format!(
        r#"(
    description: "test batch",
    graph: "{g}",
    set: ["source.path={fox}", "target.path={fox}", "source.frames=6", "target.frames=6"],
    cases: [
        (id: "walk", set: ["render.azimuth_deg=90"]),
        {broken}
        (id: "run", set: ["source.clip=Run", "target.clip=Run"]),
    ],
)
"#,
        g = repo().join("graphs/eval.ron").display(),
        fox = fox.display(),
    );
    let p = dir.join("fox.ron");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn local_batch_isolates_a_broken_case_writes_the_summary_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    let m = fox_manifest(p, true);
    let m = m.to_str().unwrap();
    let (code, out, err) = run(&["batch", m, "--out", "o", "--jobs", "2"], p);
    assert_eq!(code, 1, "{out}\n{err}");
    // The broken case fails alone, with its line, node and file; the others finish.
    assert!(
        err.contains("fox.ron:7: case `broken`: failed (permanent)")
            && err.contains("node `source`")
            && err.contains("broken.glb"),
        "{err}"
    );
    let o = p.join("o");
    for id in ["walk", "run"] {
        let r = report(&o.join(id));
        assert_eq!(r["status"], "ok", "{id}: {r}");
        assert!(o.join(id).join("eval.glb").is_file(), "{id}");
        assert!(o.join(id).join("eval.json").is_file(), "{id}");
        let files = r["files"].as_object().unwrap();
        assert!(
            files.contains_key("eval.glb") && files.contains_key("eval.png"),
            "{r}"
        );
        assert!(r["metrics"]["re"].as_f64().is_some(), "{r}");
    }
    assert_eq!(report(&o.join("broken"))["failure"], "permanent");
    let csv = std::fs::read_to_string(o.join("summary.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 4, "{csv}");
    assert!(
        lines[0].starts_with("id,status,ms,") && lines[0].contains(",re_ratio,"),
        "{csv}"
    );
    assert!(
        lines[1].starts_with("walk,ok,") && lines[3].starts_with("run,ok,"),
        "{csv}"
    );
    assert!(
        lines[2].starts_with("broken,failed,") && lines[2].contains("broken.glb"),
        "{csv}"
    );
    let md = std::fs::read_to_string(o.join("summary.md")).unwrap();
    assert!(
        md.contains("3 cases: 2 ok, 1 failed") && md.contains("![RE and LPE / floor](plot.png)"),
        "{md}"
    );
    let png = std::fs::read(o.join("plot.png")).unwrap();
    assert!(png.starts_with(&[0x89, b'P', b'N', b'G']));
    assert!(o.join("logs").join("broken.log").is_file());

    // Resume: the complete cases are skipped; the broken one runs again (and fails again).
    let (code, out, err) = run(&["batch", m, "--out", "o", "--resume"], p);
    assert_eq!(code, 1, "{out}\n{err}");
    assert!(
        out.contains("2 of 3 cases complete: skipped") && out.contains("1 case(s) run"),
        "{out}"
    );
    // Without the broken case, and with one output damaged: only that case runs again, from the cache.
    let m = fox_manifest(p, false);
    let m = m.to_str().unwrap();
    std::fs::write(o.join("run").join("eval.glb"), b"damaged").unwrap();
    let (code, out, err) = run(&["batch", m, "--out", "o", "--resume"], p);
    assert_eq!(code, 0, "{out}\n{err}");
    assert!(
        out.contains("1 of 2 cases complete: skipped") && out.contains("1 case(s) run"),
        "{out}"
    );
    let r = report(&o.join("run"));
    assert!(
        r["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .any(|n| n["status"] == "cached (disk)"),
        "{r}"
    );
    // And now there is nothing to do, quickly; the summary is left as it is.
    let before = std::fs::metadata(o.join("summary.md"))
        .unwrap()
        .modified()
        .unwrap();
    let t0 = Instant::now();
    let (code, out, _) = run(&["batch", m, "--out", "o", "--resume"], p);
    let secs = t0.elapsed().as_secs_f64();
    assert_eq!(code, 0);
    assert!(
        out.contains("2 of 2 cases complete: skipped") && out.contains("0 case(s) run"),
        "{out}"
    );
    assert!(secs < 5.0, "resume with nothing to do took {secs:.2} s");
    let after = std::fs::metadata(o.join("summary.md"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(before, after);
    // --collect agrees.
    let (code, out, _) = run(&["batch", m, "--out", "o", "--collect"], p);
    assert_eq!(code, 0);
    assert!(out.contains("| 1 | walk | ok |"), "{out}");
}

#[test]
fn slurm_scripts_and_submission() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    let m = sum_manifest(p, "(id: \"a\"), (id: \"b\"), (id: \"c\")");
    let m = m.to_str().unwrap();
    let (code, out, err) = run(
        &[
            "batch",
            m,
            "--out",
            "o",
            "--slurm",
            "--cpus-per-task",
            "3",
            "--time",
            "01:00:00",
            "--max-parallel",
            "2",
        ],
        p,
    );
    assert_eq!(code, 0, "{err}");
    let o = std::fs::canonicalize(p.join("o")).unwrap();
    for want in [
        "#SBATCH --array=0-2%2".to_string(),
        "#SBATCH --cpus-per-task=3".into(),
        "#SBATCH --time=01:00:00".into(),
        format!("#SBATCH --output={}/logs/%A_%a.out", o.display()),
        "#SBATCH --requeue".into(),
        "batch ".into(),
        " --index --out ".into(),
        "--resume".into(),
        "scontrol requeue".into(),
    ] {
        assert!(out.contains(&want), "want {want:?} in\n{out}");
    }
    assert!(err.contains("--dependency=afterany:$jid"), "{err}");
    let collect = std::fs::read_to_string(o.join("slurm/collect.sbatch")).unwrap();
    assert!(collect.contains("--collect --out"), "{collect}");
    let (code, _, err) = run(&["batch", m, "--slurm", "--time", "soon"], p);
    assert_eq!(code, 2);
    assert!(err.contains("--time \"soon\""), "{err}");

    // --submit with a stand-in sbatch that records its arguments and answers with job ids.
    let fake = p.join("fakebin");
    std::fs::create_dir_all(&fake).unwrap();
    let log = p.join("sbatch.log");
    let script = format!(
        "#!/bin/sh\necho \"$@\" >> {log}\nn=$(wc -l < {log})\necho \"$((100 + n));cluster\"\n",
        log = log.display()
    );
    std::fs::write(fake.join("sbatch"), script).unwrap();
    Command::new("chmod")
        .arg("+x")
        .arg(fake.join("sbatch"))
        .status()
        .unwrap();
    let path = format!(
        "{}:{}",
        fake.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let (code, out, err) = run_env(
        &["batch", m, "--out", "o", "--slurm", "--submit"],
        p,
        &[("PATH", &path)],
    );
    assert_eq!(code, 0, "{out}\n{err}");
    assert!(
        out.contains("array job: 101") && out.contains("collect job: 102"),
        "{out}"
    );
    let calls = std::fs::read_to_string(&log).unwrap();
    let calls: Vec<&str> = calls.lines().collect();
    assert_eq!(calls.len(), 2, "{calls:?}");
    assert!(calls[0].ends_with("slurm/array.sbatch"), "{calls:?}");
    assert!(
        calls[1].contains("--dependency=afterany:101")
            && calls[1].ends_with("slurm/collect.sbatch"),
        "{calls:?}"
    );
    // No sbatch at all: a transient failure.
    let (code, _, err) = run_env(
        &["batch", m, "--out", "o", "--slurm", "--submit"],
        p,
        &[("PATH", "/nonexistent")],
    );
    assert_eq!(code, 75, "{err}");
}

/// Issue 15: four processes evaluating one graph into one cache folder at once end with identical, valid
/// outputs and no corrupt entry.
#[test]
fn four_processes_share_one_cache_folder() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    let fox = repo().join("data/fox/Fox.glb");
    let g = repo().join("graphs/eval.ron");
    let cache = p.join("cache");
    let start = |i: usize| {
        let out = p.join(format!("o{i}"));
        Command::new(bin())
            .arg("eval")
            .arg(&g)
            .args(["-q", "--cache-dir", cache.to_str().unwrap(), "--report"])
            .arg(out.join("report.json"))
            .args(["--set", &format!("source.path={}", fox.display())])
            .args(["--set", &format!("target.path={}", fox.display())])
            .args(["--set", "source.frames=8", "--set", "target.frames=8"])
            .args([
                "--set",
                &format!("export.path={}", out.join("r.glb").display()),
            ])
            .args([
                "--set",
                &format!("evaluate.out={}", out.join("r.json").display()),
            ])
            .current_dir(p)
            .output()
    };
    let outs: Vec<_> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..4).map(|i| s.spawn(move || start(i))).collect();
        hs.into_iter().map(|h| h.join().unwrap().unwrap()).collect()
    });
    for (i, o) in outs.iter().enumerate() {
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "process {i}: {err}");
        assert!(!err.contains("warning"), "process {i}: {err}");
    }
    for f in ["r.glb", "r.json", "r.png"] {
        let first = std::fs::read(p.join("o0").join(f)).unwrap();
        assert!(!first.is_empty());
        for i in 1..4 {
            assert_eq!(
                std::fs::read(p.join(format!("o{i}")).join(f)).unwrap(),
                first,
                "{f} of {i}"
            );
        }
    }
    // No temporary left; every entry valid: a fifth process finds every node on disk, with no warning.
    let mut temps = Vec::new();
    for d in std::fs::read_dir(&cache).unwrap().flatten() {
        for f in std::fs::read_dir(d.path()).into_iter().flatten().flatten() {
            if f.file_name().to_string_lossy().starts_with('.') {
                temps.push(f.path());
            }
        }
    }
    assert!(temps.is_empty(), "{temps:?}");
    let o = start(4).unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success() && !err.contains("warning"), "{err}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(p.join("o4/report.json")).unwrap()).unwrap();
    let nodes = r["nodes"].as_array().unwrap();
    assert!(nodes.len() >= 10);
    // Export writes o4/r.glb (a new path), so it cooks; everything upstream comes from the disk cache.
    for n in nodes
        .iter()
        .filter(|n| !matches!(n["type"].as_str(), Some("Export" | "Evaluate")))
    {
        // (`target` loads what `source` loads: a memory hit within the evaluation)
        assert!(
            n["status"].as_str().unwrap_or("").starts_with("cached"),
            "{n}"
        );
    }
}

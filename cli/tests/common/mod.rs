//! What the command-line tests share: the binary, running it, and a small graph.
// Tests may panic on failure: unwrap/expect in the helpers outside #[test] too.
#![allow(clippy::unwrap_used, clippy::expect_used)]
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_t4d-graph"))
}

/// The repository's root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Run t4d-graph in `cwd` with extra environment variables (the schedulers' index variables removed first);
/// exit code, stdout, stderr.
pub fn run_env(args: &[&str], cwd: &Path, env: &[(&str, &str)]) -> (i32, String, String) {
    let mut c = Command::new(bin());
    c.args(args).current_dir(cwd);
    for v in [
        "SLURM_ARRAY_TASK_ID",
        "JOB_COMPLETION_INDEX",
        "AWS_BATCH_JOB_ARRAY_INDEX",
    ] {
        c.env_remove(v);
    }
    for (k, v) in env {
        c.env(k, v);
    }
    let out = c.output().expect("run t4d-graph");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

pub fn run(args: &[&str], cwd: &Path) -> (i32, String, String) {
    run_env(args, cwd, &[])
}

/// Two constants and a sum.
pub const G: &str = r#"// two constants and a sum
(
    version: 1,
    nodes: {
        "x": (type: "Constant", params: { "value": 2.0 }),
        "y": (type: "Constant", params: { "value": 3.0 }),
        "sum": (type: "Add"),
    },
    wires: [("x.out", "sum.a"), ("y.out", "sum.b")],
)
"#;

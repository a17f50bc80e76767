//! `batch MANIFEST --slurm [--submit]`: the Slurm job array (`sbatch --array=0-(N-1)%K`, one case per task,
//! through `--index`) and the job that collects the summary once every task has ended
//! (`--dependency=afterany`).

use std::path::Path;
use std::process::Command;

use anyhow::{bail, Result};

use super::{transient, BatchArgs, Manifest, EXIT_INVALID, EXIT_OK, EXIT_TRANSIENT};

/// A word for a shell script, quoted when needed.
fn sh(s: &str) -> String {
    let plain = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,@%".contains(c));
    if plain {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

fn shp(p: &Path) -> String {
    sh(&p.to_string_lossy())
}

/// The two scripts: the array and the collecting job.
pub struct Scripts {
    pub array: String,
    pub collect: String,
}

pub fn scripts(m: &Manifest, args: &BatchArgs, cache_dir: Option<&Path>) -> Result<Scripts> {
    let s = &m.file.slurm;
    let n = m.cases.len();
    let cpus = args.cpus_per_task.or(s.cpus_per_task).unwrap_or(2);
    let time = args
        .time
        .clone()
        .or_else(|| s.time.clone())
        .unwrap_or_else(|| "00:30:00".into());
    if time.is_empty()
        || !time
            .chars()
            .all(|c| c.is_ascii_digit() || c == ':' || c == '-')
    {
        bail!("--time {time:?}: expected a Slurm time such as 30, 00:30:00 or 1-00:00:00");
    }
    let k = args
        .max_parallel
        .map(|k| k as usize)
        .or(s.max_parallel)
        .unwrap_or(n)
        .clamp(1, n);
    let retries = s.retries.unwrap_or(2);
    let partition = args.partition.clone().or_else(|| s.partition.clone());
    let exe = std::env::current_exe().map_err(|e| transient("locating t4d-graph", e))?;
    let cwd = std::env::current_dir().map_err(|e| transient("the working directory", e))?;
    let logs = m.out.join("logs");
    let name = m
        .path
        .file_stem()
        .map_or_else(|| "batch".into(), |s| s.to_string_lossy().into_owned());
    let cache = match cache_dir {
        Some(d) => format!("--cache-dir {}", shp(d)),
        None => "--no-cache".into(),
    };
    let mut head = String::new();
    if let Some(p) = &partition {
        head += &format!("#SBATCH --partition={}\n", sh(p));
    }
    for a in &s.sbatch_args {
        head += &format!("#SBATCH {}\n", sh(a));
    }
    let array = format!(
        "#!/bin/bash
# t4d-graph batch {manifest} --slurm: one array task per case ({n} cases), at most {k} at once.
# Submit: jid=$(sbatch --parsable {array_file}) && sbatch --dependency=afterany:$jid {collect_file}
#SBATCH --job-name=t4d-{name_sh}
#SBATCH --array=0-{last}%{k}
#SBATCH --ntasks=1
#SBATCH --cpus-per-task={cpus}
#SBATCH --time={time}
#SBATCH --output={logs_sh}/%A_%a.out
#SBATCH --open-mode=append
#SBATCH --requeue
#SBATCH --chdir={cwd_sh}
{head}
# Exit codes: 0 ok, 1 bad input (permanent), 2 invalid manifest (permanent), 75 transient (retry).
export RAYON_NUM_THREADS=\"${{SLURM_CPUS_PER_TASK:-{cpus}}}\"
{exe_sh} batch {manifest_sh} --index --out {out_sh} {cache} --resume
rc=$?
# A transient failure requeues the task (at most {retries} times); its finished nodes come from the cache.
if [ \"$rc\" -eq {transient} ] && [ \"${{SLURM_RESTART_COUNT:-0}}\" -lt {retries} ]; then
  echo \"transient failure (exit $rc): requeueing ${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}\"
  scontrol requeue \"$SLURM_JOB_ID\"
fi
exit \"$rc\"
",
        manifest = m.path.display(),
        array_file = shp(&m.out.join("slurm/array.sbatch")),
        collect_file = shp(&m.out.join("slurm/collect.sbatch")),
        name_sh = sh(&name),
        last = n - 1,
        logs_sh = shp(&logs),
        cwd_sh = shp(&cwd),
        exe_sh = shp(&exe),
        manifest_sh = shp(&m.path),
        out_sh = shp(&m.out),
        transient = EXIT_TRANSIENT,
    );
    let collect = format!(
        "#!/bin/bash
# Collects the summary of {manifest} once every array task has ended (submit with --dependency=afterany:JOBID).
#SBATCH --job-name=t4d-{name_sh}-collect
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
#SBATCH --time=00:10:00
#SBATCH --output={logs_sh}/collect_%j.out
#SBATCH --chdir={cwd_sh}
{head}
exec {exe_sh} batch {manifest_sh} --collect --out {out_sh}
",
        manifest = m.path.display(),
        name_sh = sh(&name),
        logs_sh = shp(&logs),
        cwd_sh = shp(&cwd),
        exe_sh = shp(&exe),
        manifest_sh = shp(&m.path),
        out_sh = shp(&m.out),
    );
    Ok(Scripts { array, collect })
}

/// Run `sbatch --parsable ARGS…`; the job id it prints.
fn sbatch(args: &[&str]) -> Result<String> {
    let out = Command::new("sbatch")
        .arg("--parsable")
        .args(args)
        .output()
        .map_err(|e| transient("running sbatch (is Slurm installed and on PATH?)", e))?;
    if !out.status.success() {
        bail!(
            "sbatch {} failed ({}): {}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        bail!("sbatch printed no job id: {text:?}");
    }
    Ok(id)
}

/// `--slurm`: write OUT/slurm/array.sbatch and collect.sbatch; print the array script, or with `--submit`
/// submit both.
pub fn script(m: &Manifest, args: &BatchArgs, cache_dir: Option<&Path>) -> Result<i32> {
    let s = scripts(m, args, cache_dir)?;
    let dir = m.out.join("slurm");
    let (array, collect) = (dir.join("array.sbatch"), dir.join("collect.sbatch"));
    std::fs::create_dir_all(m.out.join("logs")).map_err(|e| transient(m.out.display(), e))?;
    t4d_runtime::write_atomic_all(&[
        (array.as_path(), s.array.as_bytes()),
        (collect.as_path(), s.collect.as_bytes()),
    ])
    .map_err(|e| transient(dir.display(), e))?;
    if !args.submit {
        print!("{}", s.array);
        eprintln!(
            "wrote {} and {}; submit with:\n  jid=$(sbatch --parsable {}) && sbatch --dependency=afterany:$jid {}",
            array.display(),
            collect.display(),
            shp(&array),
            shp(&collect)
        );
        return Ok(EXIT_OK);
    }
    let a = array.to_string_lossy();
    let jid = sbatch(&[&a]).map_err(|e| e.context("submitting the array"))?;
    let dep = format!("--dependency=afterany:{jid}");
    let c = collect.to_string_lossy();
    let cid = match sbatch(&[&dep, &c]) {
        Ok(id) => id,
        Err(e) => {
            eprintln!("error: submitting the collecting job: {e:#} (the array {jid} is submitted)");
            return Ok(EXIT_INVALID);
        }
    };
    println!("array job: {jid}");
    println!("collect job: {cid}");
    println!(
        "{} cases; logs in {}/logs; summary in {}/summary.md once job {cid} has run",
        m.cases.len(),
        m.out.display(),
        m.out.display()
    );
    Ok(EXIT_OK)
}

#[cfg(test)]
mod tests {
    use super::sh;

    #[test]
    fn shell_words_are_quoted_when_needed() {
        assert_eq!(sh("/a/b-c_d.ron"), "/a/b-c_d.ron");
        assert_eq!(sh("a b"), "'a b'");
        assert_eq!(sh("it's"), "'it'\\''s'");
        assert_eq!(sh(""), "''");
        assert_eq!(sh("$(rm -rf /)"), "'$(rm -rf /)'");
    }
}

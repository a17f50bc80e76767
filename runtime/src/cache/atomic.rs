//! Atomic writes (a temporary file in the same folder, then rename) and the sweep of the temporaries that killed
//! writers left.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Write `bytes` to `path` atomically: a temporary file in the same folder, then rename. The temporary name is
/// unique per write and machine (`.<name>.tmp<pid>-<n>@<host>`), so two writers of one path never share it, even
/// on storage that several machines share (a cluster's cache folder), and it is removed on any error (a full disk
/// leaves nothing behind). Temporaries of killed processes are removed by [`sweep_temps`].
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = temp_path(path)?;
    let written = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all().ok();
        fs::rename(&tmp, path)
    })();
    if written.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    written
}

/// Write several files so that they appear together: every temporary is written first, then all are renamed.
/// If any write fails, none of the files is replaced. (A kill between two renames can still leave the set
/// mixed; a cache hit checks every written file's content, so the next run writes them again.)
pub fn write_atomic_all(files: &[(&Path, &[u8])]) -> std::io::Result<()> {
    let mut temps: Vec<PathBuf> = Vec::new();
    let staged = (|| {
        for (path, bytes) in files {
            let tmp = temp_path(path)?;
            temps.push(tmp.clone());
            let mut f = fs::File::create(&tmp)?;
            f.write_all(bytes)?;
            f.sync_all().ok();
        }
        Ok::<(), std::io::Error>(())
    })();
    // A rename onto a folder would fail half-way: refuse before replacing anything.
    let staged = staged.and_then(|()| match files.iter().find(|(p, _)| p.is_dir()) {
        Some((p, _)) => Err(std::io::Error::other(format!(
            "{} is a folder",
            p.display()
        ))),
        None => Ok(()),
    });
    if let Err(e) = staged {
        for t in &temps {
            let _ = fs::remove_file(t);
        }
        return Err(e);
    }
    for (i, ((path, _), tmp)) in files.iter().zip(&temps).enumerate() {
        if let Err(e) = fs::rename(tmp, path) {
            for t in &temps[i..] {
                let _ = fs::remove_file(t);
            }
            return Err(e);
        }
    }
    Ok(())
}

static TEMP_SEQ: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

pub(super) fn temp_path(path: &Path) -> std::io::Result<PathBuf> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    fs::create_dir_all(dir)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let n = TEMP_SEQ.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
    Ok(dir.join(format!(
        ".{name}.tmp{}-{n}@{}",
        std::process::id(),
        this_host()
    )))
}

/// This machine's host name as it goes into temporary names (letters, digits, `-`, `_` and `.` only; `localhost`
/// when unknown).
pub(super) fn this_host() -> &'static str {
    static HOST: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    HOST.get_or_init(|| {
        let raw = fs::read_to_string("/proc/sys/kernel/hostname")
            .or_else(|_| fs::read_to_string("/etc/hostname"))
            .ok()
            .or_else(|| std::env::var("HOSTNAME").ok())
            .or_else(|| std::env::var("COMPUTERNAME").ok())
            .unwrap_or_default();
        let h: String = raw
            .trim()
            .chars()
            .filter(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
            .collect();
        if h.is_empty() {
            "localhost".into()
        } else {
            h
        }
    })
}

/// The writer's process id and host, if `name` is one of our temporaries (`.<name>.tmp<pid>`,
/// `.<name>.tmp<pid>-<n>` or `.<name>.tmp<pid>-<n>@<host>`; no host: written by an older version on this machine).
pub(super) fn temp_owner(name: &str) -> Option<(u32, Option<&str>)> {
    if !name.starts_with('.') {
        return None;
    }
    // The host has no `@` (see `this_host`); the file's own name may.
    let (stem, host) = match name.rsplit_once('@') {
        Some((_, "")) => return None,
        Some((s, h)) if s.contains(".tmp") => (s, Some(h)),
        _ => (name, None),
    };
    let i = stem.rfind(".tmp")?;
    let tail = &stem[i + 4..];
    let pid = tail.split('-').next()?;
    let seq_ok = tail
        .split_once('-')
        .is_none_or(|(_, n)| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()));
    if pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) || !seq_ok || i <= 1 {
        return None;
    }
    Some((pid.parse().ok()?, host))
}

/// Whether process `pid` on `host` may still be writing. On this machine under Linux: whether it exists. On
/// another machine (a shared cache folder) or another system: assumed alive unless the file is older than a day,
/// so that one machine never removes a temporary that another is still writing.
fn writer_alive(pid: u32, host: Option<&str>, path: &Path) -> bool {
    let local = host.is_none_or(|h| h == this_host());
    if local && pid == std::process::id() {
        return true;
    }
    if local && cfg!(target_os = "linux") {
        return Path::new(&format!("/proc/{pid}")).exists();
    }
    fs::metadata(path)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.elapsed().ok())
        .is_none_or(|age| age.as_secs() < 86_400)
}

/// Remove the temporaries that killed writers left in `dir` (and, with `depth > 0`, in its sub-folders to that
/// depth). Only our own pattern is touched, and only when its writer is gone. Returns the files removed.
pub fn sweep_temps(dir: &Path, depth: usize) -> Vec<PathBuf> {
    let mut removed = Vec::new();
    let Ok(rd) = fs::read_dir(dir) else {
        return removed;
    };
    for e in rd.flatten() {
        let p = e.path();
        let Ok(ft) = e.file_type() else { continue };
        if ft.is_dir() {
            if depth > 0 {
                removed.extend(sweep_temps(&p, depth - 1));
            }
            continue;
        }
        if !ft.is_file() {
            continue;
        }
        let name = e.file_name().to_string_lossy().into_owned();
        if let Some((pid, host)) = temp_owner(&name) {
            if !writer_alive(pid, host, &p) && fs::remove_file(&p).is_ok() {
                removed.push(p);
            }
        }
    }
    removed
}

//! Two-level cache of node outputs: in memory (shared values) and on disk (content-checked files).
//!
//! Disk entries are `<dir>/<k0k1>/<key>.t4d` with a header (magic, format, entry kind, the full key, node type,
//! node version, payload length, blake3 checksum) followed by the payload. An entry whose key is not the one
//! looked up (a file copied over another's) is a miss, reported as such. They are written to a temporary file and renamed,
//! so a reader never sees half an entry; an entry whose header, length or checksum does not match is ignored
//! (and so recomputed), never trusted.

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::digest::Digest;
use crate::port::{PortType, Value};
use crate::registry::Registry;

const MAGIC: &[u8; 8] = b"T4DCACHE";
/// Bumped when the on-disk layout changes.
pub const DISK_FORMAT: u32 = 2;
const KIND_OUTPUTS: u8 = 0;
const KIND_BLOB: u8 = 1;

/// The cached result of one node cook.
#[derive(Clone, Debug)]
pub struct Entry {
    pub outputs: BTreeMap<String, Value>,
    /// Files the cook wrote, with their content digests at the time.
    pub written: Vec<(PathBuf, Digest)>,
    /// Files the cook read beyond its path params ([`crate::CookCtx::read`]), with their state at the time
    /// (`eval::file_state`): a hit needs every one unchanged.
    pub read: Vec<(PathBuf, Digest)>,
}

impl Entry {
    /// Whether every file the cook wrote is still there with the same content.
    pub fn files_intact(&self) -> bool {
        self.written
            .iter()
            .all(|(p, d)| fs::read(p).map(|b| Digest::of(&b) == *d).unwrap_or(false))
    }
}

#[derive(serde::Serialize, serde::Deserialize)]
struct DiskOutputs {
    outputs: Vec<(String, PortType, Vec<u8>)>,
    written: Vec<(String, Digest)>,
    read: Vec<(String, Digest)>,
}

/// Why a disk entry was not used.
#[derive(Debug, PartialEq, Eq)]
pub enum DiskMiss {
    Absent,
    Corrupt(String),
}

/// The cache shared by evaluations (and by the editor's re-evaluations).
pub struct Cache {
    memory: Mutex<HashMap<Digest, Entry>>,
    blobs: Mutex<HashMap<Digest, Arc<Vec<u8>>>>,
    disk: Option<PathBuf>,
    /// Corrupt disk entries seen (for reports and tests).
    pub corrupt_seen: Mutex<Vec<PathBuf>>,
    write_failures: std::sync::atomic::AtomicUsize,
}

impl Cache {
    /// A cache in memory only.
    pub fn memory_only() -> Self {
        Cache {
            memory: Mutex::default(),
            blobs: Mutex::default(),
            disk: None,
            corrupt_seen: Mutex::default(),
            write_failures: Default::default(),
        }
    }

    /// A cache in memory backed by a folder on disk (created on first write).
    pub fn with_disk(dir: impl Into<PathBuf>) -> Self {
        Cache {
            disk: Some(dir.into()),
            ..Cache::memory_only()
        }
    }

    pub fn disk_dir(&self) -> Option<&Path> {
        self.disk.as_deref()
    }

    pub fn get_memory(&self, key: &Digest) -> Option<Entry> {
        self.memory.lock().ok()?.get(key).cloned()
    }

    pub fn put_memory(&self, key: Digest, entry: Entry) {
        if let Ok(mut m) = self.memory.lock() {
            m.insert(key, entry);
        }
    }

    /// Drop all in-memory entries (the disk stays).
    pub fn clear_memory(&self) {
        if let Ok(mut m) = self.memory.lock() {
            m.clear();
        }
        if let Ok(mut b) = self.blobs.lock() {
            b.clear();
        }
    }

    fn entry_path(&self, key: &Digest) -> Option<PathBuf> {
        let hex = key.hex();
        self.disk
            .as_ref()
            .map(|d| d.join(&hex[..2]).join(format!("{hex}.t4d")))
    }

    /// Path of a node's disk entry (for tests that corrupt it on purpose).
    pub fn disk_entry_path(&self, key: &Digest) -> Option<PathBuf> {
        self.entry_path(key)
    }

    /// Whether a folder can hold the disk cache: created if absent, and a probe file written and removed.
    pub fn check_disk(&self) -> Result<(), String> {
        let Some(dir) = &self.disk else {
            return Ok(());
        };
        let probe = dir.join(format!(".probe{}", std::process::id()));
        fs::create_dir_all(dir)
            .and_then(|_| fs::write(&probe, b"t4d"))
            .and_then(|_| fs::remove_file(&probe))
            .map_err(|e| format!("cache folder {}: {e}", dir.display()))
    }

    /// Counts a failed disk write; true for the first one (so that it is reported once, not per node).
    pub fn first_write_failure(&self) -> bool {
        self.write_failures
            .fetch_add(1, std::sync::atomic::Ordering::SeqCst)
            == 0
    }

    /// Write a node's outputs to disk. An error is returned for the caller to report; the memory cache still
    /// holds the result, so the evaluation goes on.
    pub fn put_disk(
        &self,
        key: &Digest,
        type_name: &str,
        version: u32,
        outputs: &[(String, PortType, &[u8])],
        written: &[(PathBuf, Digest)],
        read: &[(PathBuf, Digest)],
    ) -> Result<(), String> {
        let Some(path) = self.entry_path(key) else {
            return Ok(());
        };
        let payload = DiskOutputs {
            outputs: outputs
                .iter()
                .map(|(n, t, b)| (n.clone(), *t, b.to_vec()))
                .collect(),
            written: written
                .iter()
                .map(|(p, d)| (p.to_string_lossy().into_owned(), *d))
                .collect(),
            read: read
                .iter()
                .map(|(p, d)| (p.to_string_lossy().into_owned(), *d))
                .collect(),
        };
        let bytes = bincode::serialize(&payload).map_err(|e| e.to_string())?;
        write_entry(&path, KIND_OUTPUTS, key, type_name, version, &bytes)
            .map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Read a node's outputs from disk, decoding each value with the registry's codecs.
    pub fn get_disk(
        &self,
        key: &Digest,
        type_name: &str,
        version: u32,
        registry: &Registry,
    ) -> Result<Entry, DiskMiss> {
        let Some(path) = self.entry_path(key) else {
            return Err(DiskMiss::Absent);
        };
        let payload = match read_entry(&path, KIND_OUTPUTS, key, type_name, version) {
            Ok(p) => p,
            Err(DiskMiss::Absent) => return Err(DiskMiss::Absent),
            Err(e) => {
                self.note_corrupt(&path);
                return Err(e);
            }
        };
        let decoded: Result<DiskOutputs, _> = bincode::deserialize(&payload);
        let d = match decoded {
            Ok(d) => d,
            Err(e) => {
                self.note_corrupt(&path);
                return Err(DiskMiss::Corrupt(e.to_string()));
            }
        };
        let mut outputs = BTreeMap::new();
        for (name, ty, bytes) in d.outputs {
            match registry.decode(ty, &bytes) {
                Ok(v) => {
                    outputs.insert(name, v);
                }
                Err(e) => {
                    self.note_corrupt(&path);
                    return Err(DiskMiss::Corrupt(e.to_string()));
                }
            }
        }
        let paths = |v: Vec<(String, Digest)>| {
            v.into_iter()
                .map(|(p, dg)| (PathBuf::from(p), dg))
                .collect()
        };
        Ok(Entry {
            outputs,
            written: paths(d.written),
            read: paths(d.read),
        })
    }

    fn note_corrupt(&self, path: &Path) {
        if let Ok(mut c) = self.corrupt_seen.lock() {
            c.push(path.to_path_buf());
        }
    }

    /// A node-managed blob (memory first, then disk).
    pub fn get_blob(&self, key: &Digest) -> Option<Vec<u8>> {
        if let Some(b) = self.blobs.lock().ok()?.get(key) {
            return Some(b.as_ref().clone());
        }
        let path = self.entry_path(key)?;
        match read_entry(&path, KIND_BLOB, key, "blob", 0) {
            Ok(b) => {
                if let Ok(mut m) = self.blobs.lock() {
                    m.insert(*key, Arc::new(b.clone()));
                }
                Some(b)
            }
            Err(DiskMiss::Absent) => None,
            Err(_) => {
                self.note_corrupt(&path);
                None
            }
        }
    }

    /// Store a node-managed blob in memory and on disk; a disk error is returned (the memory copy stays).
    pub fn put_blob(&self, key: &Digest, bytes: &[u8]) -> Result<(), String> {
        if let Ok(mut m) = self.blobs.lock() {
            m.insert(*key, Arc::new(bytes.to_vec()));
        }
        match self.entry_path(key) {
            Some(path) => write_entry(&path, KIND_BLOB, key, "blob", 0, bytes)
                .map_err(|e| format!("{}: {e}", path.display())),
            None => Ok(()),
        }
    }
}

fn write_entry(
    path: &Path,
    kind: u8,
    key: &Digest,
    type_name: &str,
    version: u32,
    payload: &[u8],
) -> std::io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir)?;
    let mut buf = Vec::with_capacity(payload.len() + 96);
    buf.extend_from_slice(MAGIC);
    buf.extend_from_slice(&DISK_FORMAT.to_le_bytes());
    buf.push(kind);
    buf.extend_from_slice(&key.0);
    buf.extend_from_slice(&(type_name.len() as u32).to_le_bytes());
    buf.extend_from_slice(type_name.as_bytes());
    buf.extend_from_slice(&version.to_le_bytes());
    buf.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    buf.extend_from_slice(&Digest::of(payload).0);
    buf.extend_from_slice(payload);
    crate::write_atomic(path, &buf)
}

fn read_entry(
    path: &Path,
    kind: u8,
    key: &Digest,
    type_name: &str,
    version: u32,
) -> Result<Vec<u8>, DiskMiss> {
    let bytes = match fs::read(path) {
        Ok(b) => b,
        Err(e)
            if matches!(
                e.kind(),
                std::io::ErrorKind::NotFound | std::io::ErrorKind::NotADirectory
            ) =>
        {
            return Err(DiskMiss::Absent)
        }
        Err(e) => return Err(DiskMiss::Corrupt(e.to_string())),
    };
    let bad = |m: &str| DiskMiss::Corrupt(m.to_string());
    let mut r = Reader(&bytes);
    if r.take(8).ok_or_else(|| bad("truncated header"))? != MAGIC {
        return Err(bad("bad magic"));
    }
    if r.u32().ok_or_else(|| bad("truncated header"))? != DISK_FORMAT {
        return Err(bad("other disk format"));
    }
    if r.take(1).ok_or_else(|| bad("truncated header"))?[0] != kind {
        return Err(bad("other entry kind"));
    }
    if r.take(32).ok_or_else(|| bad("truncated header"))? != key.0.as_slice() {
        return Err(bad("the entry holds another key (copied over?)"));
    }
    let n = r.u32().ok_or_else(|| bad("truncated header"))? as usize;
    if r.take(n).ok_or_else(|| bad("truncated header"))? != type_name.as_bytes() {
        return Err(bad("other node type"));
    }
    if r.u32().ok_or_else(|| bad("truncated header"))? != version {
        return Err(bad("other node version"));
    }
    let len = r.u64().ok_or_else(|| bad("truncated header"))? as usize;
    let sum = r.take(32).ok_or_else(|| bad("truncated header"))?.to_vec();
    let payload = r.0;
    if payload.len() != len {
        return Err(bad("truncated payload"));
    }
    if Digest::of(payload).0.as_slice() != sum.as_slice() {
        return Err(bad("checksum mismatch"));
    }
    Ok(payload.to_vec())
}

struct Reader<'a>(&'a [u8]);

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if self.0.len() < n {
            return None;
        }
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        Some(a)
    }
    fn u32(&mut self) -> Option<u32> {
        self.take(4)
            .and_then(|b| b.try_into().ok())
            .map(u32::from_le_bytes)
    }
    fn u64(&mut self) -> Option<u64> {
        self.take(8)
            .and_then(|b| b.try_into().ok())
            .map(u64::from_le_bytes)
    }
}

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

fn temp_path(path: &Path) -> std::io::Result<PathBuf> {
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
fn this_host() -> &'static str {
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
fn temp_owner(name: &str) -> Option<(u32, Option<&str>)> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_names_are_recognised_and_swept() {
        assert_eq!(temp_owner(".a.glb.tmp123-4"), Some((123, None)));
        assert_eq!(temp_owner(".a.glb.tmp123"), Some((123, None)));
        assert_eq!(
            temp_owner(".a.glb.tmp123-4@node-7"),
            Some((123, Some("node-7")))
        );
        assert_eq!(temp_owner(".a.glb.tmp123-4@"), None);
        assert_eq!(
            temp_owner(".a@b.glb.tmp12-4@h.tmp"),
            Some((12, Some("h.tmp")))
        );
        assert_eq!(temp_owner(".a@b.glb.tmp12-4"), Some((12, None)));
        assert_eq!(temp_owner("a.glb.tmp123"), None);
        assert_eq!(temp_owner(".a.glb.tmpx"), None);
        assert_eq!(temp_owner(".a.glb.tmp1-"), None);
        assert_eq!(temp_owner(".tmp12"), None);
        let dir = tempfile::tempdir().unwrap();
        // A pid far above any real one (Linux's maximum is 2^22), here and in the old format (dead: removed); our
        // own (alive: kept); and a dead pid on another machine sharing the folder (its writer may be alive: kept).
        let dead = dir
            .path()
            .join(format!(".x.glb.tmp4294967-0@{}", this_host()));
        let dead_old = dir.path().join(".y.glb.tmp4294967-0");
        let mine = dir.path().join(format!(
            ".x.glb.tmp{}-9@{}",
            std::process::id(),
            this_host()
        ));
        let remote = dir.path().join(".x.glb.tmp4294967-3@another-node");
        let other = dir.path().join("x.glb");
        for p in [&dead, &dead_old, &mine, &remote, &other] {
            fs::write(p, b"t").unwrap();
        }
        let sub = dir.path().join("ab");
        fs::create_dir_all(&sub).unwrap();
        fs::write(sub.join(".k.t4d.tmp4294967-1"), b"t").unwrap();
        let removed = sweep_temps(dir.path(), 1);
        assert_eq!(removed.len(), 3, "{removed:?}");
        assert!(!dead.exists() && !dead_old.exists());
        assert!(mine.exists() && remote.exists() && other.exists());
        // Our own temporaries carry this host, and are recognised as ours.
        let t = temp_path(&dir.path().join("z.bin")).unwrap();
        let name = t.file_name().unwrap().to_string_lossy().into_owned();
        assert_eq!(
            temp_owner(&name),
            Some((std::process::id(), Some(this_host())))
        );
    }

    #[test]
    fn a_failed_write_leaves_no_temp_and_two_writes_do_not_collide() {
        let dir = tempfile::tempdir().unwrap();
        // Renaming onto an existing folder fails: the temporary must go.
        let target = dir.path().join("occupied");
        fs::create_dir_all(target.join("inner")).unwrap();
        assert!(write_atomic(&target, b"x").is_err());
        let names: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .flatten()
            .map(|e| e.file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        // Many concurrent writers of one path all succeed.
        let p = dir.path().join("same.bin");
        std::thread::scope(|s| {
            for i in 0..8u8 {
                let p = &p;
                s.spawn(move || write_atomic(p, &[i; 1000]).unwrap());
            }
        });
        assert_eq!(fs::read(&p).unwrap().len(), 1000);
        // Several files at once.
        let (a, b) = (dir.path().join("a.glb"), dir.path().join("a.bvh"));
        write_atomic_all(&[(&a, b"glb"), (&b, b"bvh")]).unwrap();
        assert_eq!(fs::read(&a).unwrap(), b"glb");
        assert_eq!(fs::read(&b).unwrap(), b"bvh");
        assert!(write_atomic_all(&[(&a, b"new"), (&target, b"x")]).is_err());
        assert_eq!(
            fs::read(&a).unwrap(),
            b"glb",
            "nothing replaced when one write fails"
        );
    }

    /// Writers of one entry at once (here: threads with caches of their own, as processes on a cluster sharing
    /// the folder) never let a reader see half an entry: every read is a miss or the whole, checked value.
    #[test]
    fn concurrent_writers_and_readers_of_one_entry() {
        let dir = tempfile::tempdir().unwrap();
        let key = Digest::of(b"shared node");
        let payload: Vec<u8> = (0..200_000u32).map(|i| (i % 251) as u8).collect();
        let bad = std::sync::atomic::AtomicUsize::new(0);
        std::thread::scope(|s| {
            for _ in 0..4 {
                s.spawn(|| {
                    let c = Cache::with_disk(dir.path());
                    for _ in 0..20 {
                        c.put_blob(&key, &payload).unwrap();
                    }
                });
            }
            for _ in 0..4 {
                s.spawn(|| {
                    for _ in 0..50 {
                        let c = Cache::with_disk(dir.path());
                        match c.get_blob(&key) {
                            Some(b) if b == payload => {}
                            Some(_) => {
                                bad.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                            }
                            None => {}
                        }
                        if !c.corrupt_seen.lock().unwrap().is_empty() {
                            bad.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                        }
                    }
                });
            }
        });
        assert_eq!(bad.into_inner(), 0);
        let fresh = Cache::with_disk(dir.path());
        assert_eq!(fresh.get_blob(&key).as_deref(), Some(payload.as_slice()));
        // No temporary is left behind, and exactly one entry exists.
        let mut files = Vec::new();
        for d in fs::read_dir(dir.path()).unwrap().flatten() {
            for f in fs::read_dir(d.path()).unwrap().flatten() {
                files.push(f.file_name().to_string_lossy().into_owned());
            }
        }
        assert_eq!(files, vec![format!("{}.t4d", key.hex())], "{files:?}");
    }

    /// NICP's per-frame blobs carry their key: one copied over another's file is a miss, not the other frame.
    #[test]
    fn a_blob_copied_over_another_is_a_miss() {
        let dir = tempfile::tempdir().unwrap();
        let c = Cache::with_disk(dir.path());
        let (k1, k2) = (Digest::of(b"frame 1"), Digest::of(b"frame 2"));
        c.put_blob(&k1, b"one").unwrap();
        c.put_blob(&k2, b"two").unwrap();
        fs::copy(
            c.disk_entry_path(&k1).unwrap(),
            c.disk_entry_path(&k2).unwrap(),
        )
        .unwrap();
        let fresh = Cache::with_disk(dir.path());
        assert_eq!(fresh.get_blob(&k2), None);
        assert_eq!(fresh.get_blob(&k1).as_deref(), Some(&b"one"[..]));
        assert_eq!(fresh.corrupt_seen.lock().unwrap().len(), 1);
    }

    #[test]
    fn blob_roundtrip_and_corruption() {
        let dir = tempfile::tempdir().unwrap();
        let c = Cache::with_disk(dir.path());
        let k = Digest::of(b"k");
        c.put_blob(&k, b"hello").unwrap();
        let c2 = Cache::with_disk(dir.path());
        assert_eq!(c2.get_blob(&k).as_deref(), Some(&b"hello"[..]));
        let p = c2.disk_entry_path(&k).unwrap();
        let mut b = fs::read(&p).unwrap();
        let last = b.len() - 1;
        b[last] ^= 1;
        fs::write(&p, &b).unwrap();
        let c3 = Cache::with_disk(dir.path());
        assert_eq!(c3.get_blob(&k), None);
        assert_eq!(c3.corrupt_seen.lock().unwrap().len(), 1);
    }
}

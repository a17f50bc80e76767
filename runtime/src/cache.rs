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

/// Write `bytes` to `path` atomically: a temporary file in the same folder, then rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    fs::create_dir_all(dir)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all().ok();
    }
    fs::rename(&tmp, path).inspect_err(|_| {
        let _ = fs::remove_file(&tmp);
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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

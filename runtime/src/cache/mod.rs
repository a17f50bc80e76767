//! Two-level cache of node outputs: in memory (shared values) and on disk (content-checked files).
//!
//! Disk entries are `<dir>/<k0k1>/<key>.t4d`. A header (magic, format, entry kind, the full key, node type,
//! node version, section length, blake3 checksum of the section) is followed by the section and, for node
//! outputs, the outputs' encodings. The section of a node entry is its *manifest*: per output its port type,
//! content digest, summary, details and byte range, plus the files the cook wrote and read. A hit needs only the
//! manifest ([`Cache::get_manifest`]); an output's bytes are read when it is needed ([`Cache::load_output`]) and
//! checked against the digest in the manifest. An entry whose key is not the one looked up (a file copied over
//! another's) is a miss, reported as such. Entries are written to a temporary file and renamed, so a reader
//! never sees half an entry; an entry whose header, length or checksum does not match is ignored (and so
//! recomputed), never trusted.
//!
//! The files of this module: the memory cache (here: entries, manifests, the cache and its in-memory maps), the
//! disk cache of node entries (`disk.rs`: write, manifest, load, migrate the older format), node-managed blobs
//! (`blob.rs`), the encoding of an entry file (`entry.rs`: header, checksummed section, data), and atomic writes
//! with the sweep of the temporaries killed writers left (`atomic.rs`).

mod atomic;
mod blob;
mod disk;
mod entry;

#[cfg(test)]
mod tests;

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::digest::Digest;
use crate::port::{OutputMeta, Value};

pub use atomic::{sweep_temps, write_atomic, write_atomic_all};
pub use entry::DISK_FORMAT;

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
        written_intact(&self.written)
    }
}

fn written_intact(written: &[(PathBuf, Digest)]) -> bool {
    written
        .iter()
        .all(|(p, d)| fs::read(p).map(|b| Digest::of(&b) == *d).unwrap_or(false))
}

/// A disk entry's manifest: what a node's cook produced, without the data.
#[derive(Clone, Debug)]
pub struct Manifest {
    pub outputs: BTreeMap<String, OutputMeta>,
    /// Files the cook wrote, with their content digests at the time.
    pub written: Vec<(PathBuf, Digest)>,
    /// Files the cook read beyond its path params, with their state at the time.
    pub read: Vec<(PathBuf, Digest)>,
    /// Outputs decoded while reading the entry (an entry of the older format, which holds no summaries, is
    /// decoded whole and rewritten in the current one).
    pub loaded: BTreeMap<String, Value>,
}

impl Manifest {
    /// Whether every file the cook wrote is still there with the same content.
    pub fn files_intact(&self) -> bool {
        written_intact(&self.written)
    }
}

/// Why a disk entry was not used.
#[derive(Debug, PartialEq, Eq)]
pub enum DiskMiss {
    Absent,
    Corrupt(String),
    /// An entry of the older format (its section), which [`Cache::get_manifest`] migrates.
    Legacy(Vec<u8>),
}

/// Why the disk cache could not be written (the memory cache still holds the result).
#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    /// The cache folder cannot be created or written ([`Cache::check_disk`]).
    #[error("cache folder {}: {error}", dir.display())]
    Folder { dir: PathBuf, error: std::io::Error },
    /// An entry could not be written.
    #[error("{}: {error}", path.display())]
    Write {
        path: PathBuf,
        error: std::io::Error,
    },
    /// A manifest could not be encoded.
    #[error("{0}")]
    Encode(String),
}

/// The cache shared by evaluations (and by the editor's re-evaluations).
pub struct Cache {
    memory: Mutex<HashMap<Digest, Entry>>,
    /// Single outputs loaded from disk entries that hit without loading (by entry key and port).
    loaded: Mutex<HashMap<(Digest, String), Value>>,
    blobs: Mutex<HashMap<Digest, Arc<Vec<u8>>>>,
    disk: Option<PathBuf>,
    /// Corrupt disk entries seen, each once (for reports and tests).
    pub corrupt_seen: Mutex<Vec<PathBuf>>,
    write_failures: std::sync::atomic::AtomicUsize,
}

impl Cache {
    /// A cache in memory only.
    pub fn memory_only() -> Self {
        Cache {
            memory: Mutex::default(),
            loaded: Mutex::default(),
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

    /// One output of an entry, if it is in memory (a whole entry, or an output loaded on its own).
    pub fn get_memory_output(&self, key: &Digest, port: &str) -> Option<Value> {
        if let Some(v) = self
            .memory
            .lock()
            .ok()?
            .get(key)
            .and_then(|e| e.outputs.get(port).cloned())
        {
            return Some(v);
        }
        self.loaded
            .lock()
            .ok()?
            .get(&(*key, port.to_string()))
            .cloned()
    }

    /// Keep one output loaded from disk in memory.
    pub fn put_memory_output(&self, key: Digest, port: &str, value: Value) {
        if let Ok(mut m) = self.loaded.lock() {
            m.insert((key, port.to_string()), value);
        }
    }

    /// Drop all in-memory entries (the disk stays).
    pub fn clear_memory(&self) {
        if let Ok(mut m) = self.memory.lock() {
            m.clear();
        }
        if let Ok(mut m) = self.loaded.lock() {
            m.clear();
        }
        if let Ok(mut b) = self.blobs.lock() {
            b.clear();
        }
    }
}

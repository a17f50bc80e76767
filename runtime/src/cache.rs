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

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::digest::Digest;
use crate::port::{OutputMeta, PortType, Value};
use crate::registry::Registry;

const MAGIC: &[u8; 8] = b"T4DCACHE";
/// Bumped when the on-disk layout changes.
pub const DISK_FORMAT: u32 = 3;
/// The layout before manifests (one bincode payload of every output's bytes): still read, and migrated on its
/// first hit. Blobs are laid out the same in both.
const LEGACY_FORMAT: u32 = 2;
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

/// A format-2 node entry's payload.
#[derive(serde::Deserialize)]
struct LegacyOutputs {
    outputs: Vec<(String, PortType, Vec<u8>)>,
    written: Vec<(String, Digest)>,
    read: Vec<(String, Digest)>,
}

/// One output in a manifest; its bytes are `[offset, offset + len)` after the manifest.
#[derive(serde::Serialize, serde::Deserialize)]
struct DiskOutput {
    name: String,
    ty: PortType,
    digest: Digest,
    summary: String,
    /// JSON text (bincode cannot carry a `serde_json::Value`).
    details: Option<String>,
    offset: u64,
    len: u64,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct DiskManifest {
    outputs: Vec<DiskOutput>,
    written: Vec<(String, Digest)>,
    read: Vec<(String, Digest)>,
}

/// Why a disk entry was not used.
#[derive(Debug, PartialEq, Eq)]
pub enum DiskMiss {
    Absent,
    Corrupt(String),
    /// An entry of the older format (its section), which [`Cache::get_manifest`] migrates.
    Legacy(Vec<u8>),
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

    /// Write a node's outputs to disk: the manifest (meta of each output, the files written and read), then the
    /// encodings. An error is returned for the caller to report; the memory cache still holds the result, so the
    /// evaluation goes on.
    pub fn put_disk(
        &self,
        key: &Digest,
        type_name: &str,
        version: u32,
        outputs: &[(String, OutputMeta, &[u8])],
        written: &[(PathBuf, Digest)],
        read: &[(PathBuf, Digest)],
    ) -> Result<(), String> {
        let Some(path) = self.entry_path(key) else {
            return Ok(());
        };
        let mut offset = 0u64;
        let mut disk_outputs = Vec::with_capacity(outputs.len());
        for (name, meta, bytes) in outputs {
            disk_outputs.push(DiskOutput {
                name: name.clone(),
                ty: meta.ty,
                digest: meta.digest,
                summary: meta.summary.to_string(),
                details: match &meta.details {
                    Some(d) => Some(serde_json::to_string(d.as_ref()).map_err(|e| e.to_string())?),
                    None => None,
                },
                offset,
                len: bytes.len() as u64,
            });
            offset += bytes.len() as u64;
        }
        let paths = |v: &[(PathBuf, Digest)]| -> Vec<(String, Digest)> {
            v.iter()
                .map(|(p, d)| (p.to_string_lossy().into_owned(), *d))
                .collect()
        };
        let manifest = DiskManifest {
            outputs: disk_outputs,
            written: paths(written),
            read: paths(read),
        };
        let section = bincode::serialize(&manifest).map_err(|e| e.to_string())?;
        let data: Vec<&[u8]> = outputs.iter().map(|(_, _, b)| *b).collect();
        write_entry(
            &path,
            KIND_OUTPUTS,
            key,
            type_name,
            version,
            &section,
            &data,
        )
        .map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Read a node entry's manifest (not its data): enough for a cache hit. An entry of the older format is
    /// decoded whole (its values are in [`Manifest::loaded`]) and rewritten in the current one.
    pub fn get_manifest(
        &self,
        key: &Digest,
        type_name: &str,
        version: u32,
        registry: &Registry,
    ) -> Result<Manifest, DiskMiss> {
        let (m, _, _) = match self.read_manifest(key, type_name, version) {
            Err(DiskMiss::Legacy(section)) => {
                return self.migrate(key, type_name, version, &section, registry)
            }
            r => r?,
        };
        let outputs = m
            .outputs
            .iter()
            .map(|o| {
                let details = match &o.details {
                    Some(text) => Some(Arc::new(serde_json::from_str(text).map_err(|e| {
                        DiskMiss::Corrupt(format!("details of output `{}`: {e}", o.name))
                    })?)),
                    None => None,
                };
                Ok((
                    o.name.clone(),
                    OutputMeta {
                        ty: o.ty,
                        digest: o.digest,
                        summary: o.summary.as_str().into(),
                        details,
                        bytes: o.len,
                    },
                ))
            })
            .collect::<Result<BTreeMap<_, _>, DiskMiss>>()?;
        let paths = |v: Vec<(String, Digest)>| {
            v.into_iter()
                .map(|(p, dg)| (PathBuf::from(p), dg))
                .collect()
        };
        Ok(Manifest {
            outputs,
            written: paths(m.written),
            read: paths(m.read),
            loaded: BTreeMap::new(),
        })
    }

    /// Decode a format-2 entry and write it again in the current format.
    fn migrate(
        &self,
        key: &Digest,
        type_name: &str,
        version: u32,
        section: &[u8],
        registry: &Registry,
    ) -> Result<Manifest, DiskMiss> {
        let path = self.entry_path(key).unwrap_or_default();
        let corrupt = |why: String| {
            self.note_corrupt(&path);
            DiskMiss::Corrupt(why)
        };
        let old: LegacyOutputs =
            bincode::deserialize(section).map_err(|e| corrupt(e.to_string()))?;
        let mut loaded = BTreeMap::new();
        for (name, ty, bytes) in &old.outputs {
            let v = registry
                .decode(*ty, bytes)
                .map_err(|e| corrupt(e.to_string()))?;
            loaded.insert(name.clone(), v);
        }
        let paths = |v: Vec<(String, Digest)>| -> Vec<(PathBuf, Digest)> {
            v.into_iter()
                .map(|(p, dg)| (PathBuf::from(p), dg))
                .collect()
        };
        let (written, read) = (paths(old.written), paths(old.read));
        let outs: Vec<(String, OutputMeta, &[u8])> = old
            .outputs
            .iter()
            .filter_map(|(name, _, bytes)| {
                Some((name.clone(), loaded.get(name)?.meta(), bytes.as_slice()))
            })
            .collect();
        // Best effort: an entry that cannot be rewritten is read the old way again next time.
        let _ = self.put_disk(key, type_name, version, &outs, &written, &read);
        Ok(Manifest {
            outputs: loaded.iter().map(|(k, v)| (k.clone(), v.meta())).collect(),
            written,
            read,
            loaded,
        })
    }

    /// The manifest, the open file and the offset of the data after it.
    fn read_manifest(
        &self,
        key: &Digest,
        type_name: &str,
        version: u32,
    ) -> Result<(DiskManifest, fs::File, u64), DiskMiss> {
        let Some(path) = self.entry_path(key) else {
            return Err(DiskMiss::Absent);
        };
        let read = open_entry(&path, KIND_OUTPUTS, key, type_name, version).and_then(
            |(format, section, file, data_start)| {
                if format == LEGACY_FORMAT {
                    return Err(DiskMiss::Legacy(section));
                }
                bincode::deserialize::<DiskManifest>(&section)
                    .map(|m| (m, file, data_start))
                    .map_err(|e| DiskMiss::Corrupt(e.to_string()))
            },
        );
        if let Err(DiskMiss::Corrupt(_)) = &read {
            self.note_corrupt(&path);
        }
        read
    }

    /// Read and decode one output of a node entry, checking its bytes against the manifest's digest.
    pub fn load_output(
        &self,
        key: &Digest,
        type_name: &str,
        version: u32,
        port: &str,
        registry: &Registry,
    ) -> Result<Value, DiskMiss> {
        let (m, mut file, data_start) = self.read_manifest(key, type_name, version)?;
        let path = self.entry_path(key).unwrap_or_default();
        let corrupt = |why: String| {
            self.note_corrupt(&path);
            DiskMiss::Corrupt(why)
        };
        let Some(o) = m.outputs.iter().find(|o| o.name == port) else {
            return Err(DiskMiss::Absent);
        };
        let len = usize::try_from(o.len).map_err(|e| corrupt(e.to_string()))?;
        let mut bytes = vec![0u8; len];
        file.seek(SeekFrom::Start(data_start + o.offset))
            .and_then(|_| file.read_exact(&mut bytes))
            .map_err(|e| corrupt(format!("output `{port}`: {e}")))?;
        let v = registry
            .decode(o.ty, &bytes)
            .map_err(|e| corrupt(e.to_string()))?;
        if v.digest() != o.digest {
            return Err(corrupt(format!(
                "checksum mismatch: output `{port}` does not match its digest"
            )));
        }
        Ok(v)
    }

    /// Read and decode every output of a node entry.
    pub fn get_disk(
        &self,
        key: &Digest,
        type_name: &str,
        version: u32,
        registry: &Registry,
    ) -> Result<Entry, DiskMiss> {
        let m = self.get_manifest(key, type_name, version, registry)?;
        let mut outputs = m.loaded.clone();
        for name in m.outputs.keys().filter(|n| !m.loaded.contains_key(*n)) {
            let v = self
                .load_output(key, type_name, version, name, registry)
                .map_err(|e| match e {
                    DiskMiss::Absent => DiskMiss::Corrupt(format!("output `{name}` vanished")),
                    e => e,
                })?;
            outputs.insert(name.clone(), v);
        }
        Ok(Entry {
            outputs,
            written: m.written,
            read: m.read,
        })
    }

    fn note_corrupt(&self, path: &Path) {
        if let Ok(mut c) = self.corrupt_seen.lock() {
            if !c.iter().any(|p| p == path) {
                c.push(path.to_path_buf());
            }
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
            Some(path) => write_entry(&path, KIND_BLOB, key, "blob", 0, bytes, &[])
                .map_err(|e| format!("{}: {e}", path.display())),
            None => Ok(()),
        }
    }
}

/// Write an entry: header, `section` (length and checksum in the header), then `data` (checked by the section's
/// own digests, if any).
fn write_entry(
    path: &Path,
    kind: u8,
    key: &Digest,
    type_name: &str,
    version: u32,
    section: &[u8],
    data: &[&[u8]],
) -> std::io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir)?;
    let data_len: usize = data.iter().map(|d| d.len()).sum();
    let mut buf = Vec::with_capacity(section.len() + data_len + 96);
    buf.extend_from_slice(MAGIC);
    buf.extend_from_slice(&DISK_FORMAT.to_le_bytes());
    buf.push(kind);
    buf.extend_from_slice(&key.0);
    buf.extend_from_slice(&(type_name.len() as u32).to_le_bytes());
    buf.extend_from_slice(type_name.as_bytes());
    buf.extend_from_slice(&version.to_le_bytes());
    buf.extend_from_slice(&(section.len() as u64).to_le_bytes());
    buf.extend_from_slice(&Digest::of(section).0);
    buf.extend_from_slice(section);
    for d in data {
        buf.extend_from_slice(d);
    }
    crate::write_atomic(path, &buf)
}

/// Open an entry and check its header and section: the section, the file, and the offset after the section.
fn open_entry(
    path: &Path,
    kind: u8,
    key: &Digest,
    type_name: &str,
    version: u32,
) -> Result<(u32, Vec<u8>, fs::File, u64), DiskMiss> {
    let mut file = match fs::File::open(path) {
        Ok(f) => f,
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
    // The fixed part and the type name, then the section length and checksum.
    let fixed = 8 + 4 + 1 + 32 + 4;
    let mut head = vec![0u8; fixed];
    file.read_exact(&mut head)
        .map_err(|_| bad("truncated header"))?;
    let mut r = Reader(&head);
    if r.take(8).ok_or_else(|| bad("truncated header"))? != MAGIC {
        return Err(bad("bad magic"));
    }
    let format = r.u32().ok_or_else(|| bad("truncated header"))?;
    if format != DISK_FORMAT && format != LEGACY_FORMAT {
        return Err(bad("other disk format"));
    }
    if r.take(1).ok_or_else(|| bad("truncated header"))?[0] != kind {
        return Err(bad("other entry kind"));
    }
    if r.take(32).ok_or_else(|| bad("truncated header"))? != key.0.as_slice() {
        return Err(bad("the entry holds another key (copied over?)"));
    }
    let n = r.u32().ok_or_else(|| bad("truncated header"))? as usize;
    if n != type_name.len() {
        return Err(bad("other node type"));
    }
    let mut rest = vec![0u8; n + 4 + 8 + 32];
    file.read_exact(&mut rest)
        .map_err(|_| bad("truncated header"))?;
    let mut r = Reader(&rest);
    if r.take(n).ok_or_else(|| bad("truncated header"))? != type_name.as_bytes() {
        return Err(bad("other node type"));
    }
    if r.u32().ok_or_else(|| bad("truncated header"))? != version {
        return Err(bad("other node version"));
    }
    let len = r.u64().ok_or_else(|| bad("truncated header"))?;
    let sum = r.take(32).ok_or_else(|| bad("truncated header"))?.to_vec();
    let file_len = file.metadata().map(|m| m.len()).unwrap_or(0);
    let start = (fixed + rest.len()) as u64;
    if start.saturating_add(len) > file_len {
        return Err(bad("truncated section"));
    }
    let mut section = vec![0u8; len as usize];
    file.read_exact(&mut section)
        .map_err(|_| bad("truncated section"))?;
    if Digest::of(&section).0.as_slice() != sum.as_slice() {
        return Err(bad("checksum mismatch"));
    }
    Ok((format, section, file, start + len))
}

/// Read a whole-section entry (a blob): the section, with nothing after it.
fn read_entry(
    path: &Path,
    kind: u8,
    key: &Digest,
    type_name: &str,
    version: u32,
) -> Result<Vec<u8>, DiskMiss> {
    let (_, section, file, end) = open_entry(path, kind, key, type_name, version)?;
    if file.metadata().map(|m| m.len()).unwrap_or(0) != end {
        return Err(DiskMiss::Corrupt("trailing bytes".into()));
    }
    Ok(section)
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

    /// An entry of the older format (no manifest) is still a hit: decoded whole, then rewritten so that the
    /// next hit reads the manifest only.
    #[test]
    fn a_format_2_entry_is_read_and_migrated() {
        #[derive(serde::Serialize)]
        struct Old {
            outputs: Vec<(String, PortType, Vec<u8>)>,
            written: Vec<(String, Digest)>,
            read: Vec<(String, Digest)>,
        }
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::with_disk(dir.path());
        let reg = Registry::new();
        let key = Digest::of(b"k");
        let (v, bytes) = Value::encode(crate::port::Scalar(2.5)).unwrap();
        let payload = bincode::serialize(&Old {
            outputs: vec![("out".into(), PortType::Scalar, bytes)],
            written: vec![],
            read: vec![],
        })
        .unwrap();
        let path = cache.disk_entry_path(&key).unwrap();
        write_entry(&path, KIND_OUTPUTS, &key, "Const", 1, &payload, &[]).unwrap();
        let mut b = fs::read(&path).unwrap();
        b[8..12].copy_from_slice(&LEGACY_FORMAT.to_le_bytes());
        fs::write(&path, &b).unwrap();

        let m = cache.get_manifest(&key, "Const", 1, &reg).unwrap();
        assert_eq!(m.outputs["out"].digest, v.digest());
        assert_eq!(m.loaded["out"].get::<crate::port::Scalar>().unwrap().0, 2.5);
        // Rewritten: now a manifest, and the value loads on its own.
        let m = cache.get_manifest(&key, "Const", 1, &reg).unwrap();
        assert!(m.loaded.is_empty());
        assert_eq!(&*m.outputs["out"].summary, "2.5");
        let back = cache.load_output(&key, "Const", 1, "out", &reg).unwrap();
        assert_eq!(back.digest(), v.digest());
        assert!(cache.corrupt_seen.lock().unwrap().is_empty());
    }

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

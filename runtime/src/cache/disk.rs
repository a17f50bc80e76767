//! The disk cache of node entries: a node's outputs written with their manifest, the manifest read for a hit,
//! one output loaded and checked against its digest, and an entry of the older format migrated.

use std::collections::BTreeMap;
use std::fs;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::entry::{open_entry, write_entry, KIND_OUTPUTS, LEGACY_FORMAT};
use super::{Cache, CacheError, DiskMiss, Entry, Manifest};
use crate::digest::Digest;
use crate::port::{OutputMeta, PortType, Value};
use crate::registry::Registry;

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

impl Cache {
    pub(super) fn entry_path(&self, key: &Digest) -> Option<PathBuf> {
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
    pub fn check_disk(&self) -> Result<(), CacheError> {
        let Some(dir) = &self.disk else {
            return Ok(());
        };
        let probe = dir.join(format!(".probe{}", std::process::id()));
        fs::create_dir_all(dir)
            .and_then(|_| fs::write(&probe, b"t4d"))
            .and_then(|_| fs::remove_file(&probe))
            .map_err(|error| CacheError::Folder {
                dir: dir.clone(),
                error,
            })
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
    ) -> Result<(), CacheError> {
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
                    Some(d) => Some(
                        serde_json::to_string(d.as_ref())
                            .map_err(|e| CacheError::Encode(e.to_string()))?,
                    ),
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
        let section =
            bincode::serialize(&manifest).map_err(|e| CacheError::Encode(e.to_string()))?;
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
        .map_err(|error| CacheError::Write { path, error })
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

    pub(super) fn note_corrupt(&self, path: &Path) {
        if let Ok(mut c) = self.corrupt_seen.lock() {
            if !c.iter().any(|p| p == path) {
                c.push(path.to_path_buf());
            }
        }
    }
}

//! The encoding of an entry file: a header (magic, format, entry kind, the full key, node type, node version,
//! section length, blake3 checksum of the section), the section, then the data.

use std::fs;
use std::io::Read;
use std::path::Path;

use super::DiskMiss;
use crate::digest::Digest;

const MAGIC: &[u8; 8] = b"T4DCACHE";
/// Bumped when the on-disk layout changes.
pub const DISK_FORMAT: u32 = 3;
/// The layout before manifests (one bincode payload of every output's bytes): still read, and migrated on its
/// first hit. Blobs are laid out the same in both.
pub(super) const LEGACY_FORMAT: u32 = 2;
pub(super) const KIND_OUTPUTS: u8 = 0;
pub(super) const KIND_BLOB: u8 = 1;

/// Write an entry: header, `section` (length and checksum in the header), then `data` (checked by the section's
/// own digests, if any).
pub(super) fn write_entry(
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
pub(super) fn open_entry(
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
pub(super) fn read_entry(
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

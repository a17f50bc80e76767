//! Node-managed blobs (NICP's per-frame results): in memory first, then on disk, each entry carrying its key.

use std::sync::Arc;

use super::entry::{read_entry, write_entry, KIND_BLOB};
use super::{Cache, CacheError, DiskMiss};
use crate::digest::Digest;

impl Cache {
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
    pub fn put_blob(&self, key: &Digest, bytes: &[u8]) -> Result<(), CacheError> {
        if let Ok(mut m) = self.blobs.lock() {
            m.insert(*key, Arc::new(bytes.to_vec()));
        }
        match self.entry_path(key) {
            Some(path) => write_entry(&path, KIND_BLOB, key, "blob", 0, bytes, &[])
                .map_err(|error| CacheError::Write { path, error }),
            None => Ok(()),
        }
    }
}

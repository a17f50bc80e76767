//! The files an evaluation reads and cleans: the content digests of files and folders (memoised by mtime and
//! size), the state of the files a cook read, and the sweep of the temporaries killed runs left.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use super::Evaluator;
use crate::digest::{Digest, KeyHasher};
use crate::events::Event;
use crate::graph::Graph;
use crate::params::{ParamKind, ParamValue};

/// A folder param that holds more than [`MAX_FOLDER_FILES`] files, so its digest is refused (`dir` is the
/// folder where the count went over).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("folder {} holds more than {MAX_FOLDER_FILES} files; point the param at the capture itself", dir.display())]
pub struct TooManyFiles {
    pub dir: PathBuf,
}

impl Evaluator {
    /// Remove the temporaries that killed runs left in the cache folder and in the graph's output folders (only
    /// our own `.<name>.tmp<pid>-<n>@<host>` pattern, only of dead writers), once per folder and evaluator.
    pub(super) fn sweep_temps(&self, graph: &Graph) {
        let mut dirs: Vec<(PathBuf, usize)> = Vec::new();
        if let Some(d) = self.cache.disk_dir() {
            dirs.push((d.to_path_buf(), 1));
        }
        for n in graph.nodes.values() {
            let Some(info) = self.registry.info(&n.type_name) else {
                continue;
            };
            for spec in info
                .params
                .iter()
                .filter(|s| s.kind == ParamKind::OutputPath)
            {
                if let Some(ParamValue::Str(s)) = n.params.get(spec.name).or(Some(&spec.default)) {
                    if !s.is_empty() {
                        let p = graph.resolve_path(s);
                        // A folder output (OBJ frames) holds its files; a file output sits in its parent.
                        let d = if p.is_dir() {
                            p
                        } else {
                            p.parent().map(Path::to_path_buf).unwrap_or_default()
                        };
                        dirs.push((d, 0));
                    }
                }
            }
        }
        let mut removed = 0;
        for (d, depth) in dirs {
            let fresh = self
                .swept
                .lock()
                .map(|mut s| s.insert(d.clone()))
                .unwrap_or(false);
            if fresh {
                removed += crate::cache::sweep_temps(&d, depth).len();
            }
        }
        if removed > 0 {
            self.events.emit(Event::Warning {
                node: String::new(),
                message: format!("removed {removed} temporary file(s) left by an interrupted run"),
            });
        }
    }

    /// Whether every file an entry's cook read (beyond its path params) is unchanged, or still missing.
    pub(super) fn reads_intact(&self, read: &[(PathBuf, Digest)]) -> bool {
        read.iter().all(|(p, d)| self.file_digest(p) == *d)
    }

    /// Content digest of a file, or of a folder (relative names and contents of every file, recursively;
    /// symbolic links to folders already visited are not followed again; at most [`MAX_FOLDER_FILES`] files).
    /// Memoised by (mtime, size) per file.
    pub fn path_digest(&self, path: &Path) -> Result<Digest, TooManyFiles> {
        let mut h = KeyHasher::new();
        if path.is_dir() {
            let mut files = Vec::new();
            let mut visited = BTreeSet::new();
            collect_files(path, &mut files, &mut visited)?;
            files.sort();
            for f in files {
                let rel = f
                    .strip_prefix(path)
                    .unwrap_or(&f)
                    .to_string_lossy()
                    .into_owned();
                h.str(&rel).digest(&self.file_digest(&f));
            }
        } else {
            h.digest(&self.file_digest(path));
        }
        Ok(h.finish())
    }

    /// [`file_state`], memoised by (mtime, size).
    fn file_digest(&self, path: &Path) -> Digest {
        let Ok(meta) = std::fs::metadata(path) else {
            return file_state(path);
        };
        if meta.is_dir() {
            return file_state(path);
        }
        let mtime = meta.modified().unwrap_or(SystemTime::UNIX_EPOCH);
        if let Ok(m) = self.file_digests.lock() {
            if let Some((t, len, d)) = m.get(path) {
                if *t == mtime && *len == meta.len() {
                    return *d;
                }
            }
        }
        let d = file_state(path);
        if let Ok(mut m) = self.file_digests.lock() {
            m.insert(path.to_path_buf(), (mtime, meta.len(), d));
        }
        d
    }
}

/// The most files a folder param may hold (recursively) before its digest is refused.
pub const MAX_FOLDER_FILES: usize = 200_000;

/// The content state of one file: the digest of its bytes, or a marker for a missing, unreadable or folder path
/// (so that a file that appears where a node looked for it changes the state).
pub fn file_state(path: &Path) -> Digest {
    match std::fs::metadata(path) {
        Ok(m) if m.is_dir() => KeyHasher::new().str("t4d:folder").finish(),
        Ok(_) => match std::fs::read(path) {
            Ok(b) => Digest::of(&b),
            Err(_) => KeyHasher::new().str("t4d:unreadable").finish(),
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            KeyHasher::new().str("t4d:missing").finish()
        }
        Err(_) => KeyHasher::new().str("t4d:unreadable").finish(),
    }
}

/// Every non-hidden file under `dir`, following symbolic links but never into a folder already visited
/// (a link back to an ancestor would otherwise recurse without end).
fn collect_files(
    dir: &Path,
    out: &mut Vec<PathBuf>,
    visited: &mut BTreeSet<PathBuf>,
) -> Result<(), TooManyFiles> {
    let real = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
    if !visited.insert(real) {
        return Ok(());
    }
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    for e in rd.flatten() {
        let p = e.path();
        let hidden = p
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with('.'));
        if hidden {
            continue;
        }
        if p.is_dir() {
            collect_files(&p, out, visited)?;
        } else {
            out.push(p);
            if out.len() > MAX_FOLDER_FILES {
                return Err(TooManyFiles {
                    dir: dir.to_path_buf(),
                });
            }
        }
    }
    Ok(())
}

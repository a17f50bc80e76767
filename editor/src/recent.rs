//! The recent-files list: graphs opened or saved, newest first, kept in a small text file (one path per line)
//! under the user's config folder (`$XDG_CONFIG_HOME/t4d-editor/recent.txt`, else `~/.config/…`).

use std::path::{Path, PathBuf};

/// Most entries kept.
pub const MAX_RECENT: usize = 10;

#[derive(Clone, Debug, Default)]
pub struct Recent {
    /// Where the list is kept; `None` = in memory only.
    pub file: Option<PathBuf>,
    pub paths: Vec<PathBuf>,
}

/// The default place of the list.
pub fn default_file() -> Option<PathBuf> {
    let base = std::env::var_os("XDG_CONFIG_HOME")
        .map(PathBuf::from)
        .filter(|p| p.is_absolute())
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".config")))?;
    Some(base.join("t4d-editor").join("recent.txt"))
}

impl Recent {
    /// Load the list from `file` (a missing or unreadable file is an empty list; entries that no longer exist
    /// are dropped).
    pub fn load(file: Option<PathBuf>) -> Recent {
        let paths = file
            .as_ref()
            .and_then(|f| std::fs::read_to_string(f).ok())
            .map(|t| {
                t.lines()
                    .map(str::trim)
                    .filter(|l| !l.is_empty())
                    .map(PathBuf::from)
                    .filter(|p| p.exists())
                    .take(MAX_RECENT)
                    .collect()
            })
            .unwrap_or_default();
        Recent { file, paths }
    }

    /// Put `path` first (absolute), and write the list. Returns the write error, if any (the list in memory is
    /// updated regardless).
    pub fn add(&mut self, path: &Path) -> Result<(), String> {
        let p = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        self.paths.retain(|x| x != &p);
        self.paths.insert(0, p);
        self.paths.truncate(MAX_RECENT);
        let Some(f) = &self.file else {
            return Ok(());
        };
        if let Some(d) = f.parent() {
            std::fs::create_dir_all(d)
                .map_err(|e| format!("recent files: {}: {e}", d.display()))?;
        }
        let text: String = self
            .paths
            .iter()
            .map(|p| format!("{}\n", p.display()))
            .collect();
        t4d_runtime::write_atomic(f, text.as_bytes())
            .map_err(|e| format!("recent files: {}: {e}", f.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn newest_first_no_duplicates_persisted() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("cfg/recent.txt");
        let (a, b) = (dir.path().join("a.ron"), dir.path().join("b.ron"));
        std::fs::write(&a, "").unwrap();
        std::fs::write(&b, "").unwrap();
        let mut r = Recent::load(Some(f.clone()));
        assert!(r.paths.is_empty());
        r.add(&a).unwrap();
        r.add(&b).unwrap();
        r.add(&a).unwrap();
        let names: Vec<_> = r
            .paths
            .iter()
            .map(|p| p.file_name().unwrap().to_owned())
            .collect();
        assert_eq!(names, ["a.ron", "b.ron"]);
        // Reloaded from disk; a vanished file is dropped.
        std::fs::remove_file(&b).unwrap();
        let r2 = Recent::load(Some(f));
        assert_eq!(r2.paths.len(), 1);
        assert_eq!(r2.paths[0].file_name().unwrap(), "a.ron");
    }
}

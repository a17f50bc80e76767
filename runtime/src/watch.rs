//! What to watch so that a change to a graph or its inputs is seen: the path logic shared by `t4d-graph watch`
//! and the editor (the file-system watcher itself is theirs).

use std::path::{Path, PathBuf};

/// Folders to watch for `paths`: a folder itself, recursively (`true`), a file's parent folder, not recursively
/// (`false`); each folder once, in first-seen order.
pub fn watch_targets<'a>(paths: impl IntoIterator<Item = &'a PathBuf>) -> Vec<(PathBuf, bool)> {
    let mut targets: Vec<(PathBuf, bool)> = Vec::new();
    for p in paths {
        let t = if p.is_dir() {
            (p.clone(), true)
        } else {
            (
                p.parent()
                    .map_or_else(|| PathBuf::from("."), Path::to_path_buf),
                false,
            )
        };
        if !targets.iter().any(|(q, _)| *q == t.0) {
            targets.push(t);
        }
    }
    targets
}

/// One watcher call asked for by [`rearm`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WatchOp<'a> {
    Unwatch(&'a Path),
    /// Watch the folder, recursively when the flag is set.
    Watch(&'a Path, bool),
}

/// Re-arm a watcher on `targets` touching only what changed, so that no event is missed between an unwatch and a
/// watch: unwatch what `watched` holds but `targets` does not, watch what is new (kept in `watched` when `op`
/// returns true).
pub fn rearm(
    watched: &mut Vec<PathBuf>,
    targets: &[(PathBuf, bool)],
    mut op: impl FnMut(WatchOp) -> bool,
) {
    watched.retain(|p| {
        let keep = targets.iter().any(|(q, _)| q == p);
        if !keep {
            op(WatchOp::Unwatch(p));
        }
        keep
    });
    for (p, recursive) in targets {
        if !watched.contains(p) && op(WatchOp::Watch(p, *recursive)) {
            watched.push(p.clone());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folders_once_and_only_changes_rearmed() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("frames");
        std::fs::create_dir(&sub).unwrap();
        let (a, b) = (dir.path().join("a.ron"), dir.path().join("b.png"));
        let t = watch_targets([&a, &b, &sub]);
        assert_eq!(
            t,
            vec![(dir.path().to_path_buf(), false), (sub.clone(), true)]
        );

        let mut watched = vec![dir.path().to_path_buf(), PathBuf::from("/gone")];
        let mut ops = Vec::new();
        rearm(&mut watched, &t, |op| {
            ops.push(format!("{op:?}"));
            true
        });
        assert_eq!(
            ops,
            [
                format!("{:?}", WatchOp::Unwatch(Path::new("/gone"))),
                format!("{:?}", WatchOp::Watch(&sub, true)),
            ]
        );
        assert_eq!(watched, vec![dir.path().to_path_buf(), sub]);
    }
}

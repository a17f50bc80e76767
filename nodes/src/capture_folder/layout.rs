//! Where the files of a capture folder are: the names and patterns of each layout, one description shared by the
//! reader ([`find_depth_files`], [`find_mask_files`], [`find_camera_file`]) and the writer
//! ([`write_transfer4d_folder`](super::write_transfer4d_folder)); frame numbers; finding a folder's depth, mask and
//! camera files. The layouts are listed in the [module doc](super).

use std::path::{Path, PathBuf};

use t4d_runtime::prelude::*;

/// Transfer4D layout: the sub-folder of the depth frames.
pub const DEPTH_DIR: &str = "depth";
/// Transfer4D layout: the sub-folder of the masks the writer writes.
pub const MASK_DIR: &str = "mask";
/// Transfer4D layout: the sub-folders masks are read from, in this order.
pub const MASK_DIRS: [&str; 2] = [MASK_DIR, "masks"];
/// Digits of a frame number in a written file name (`000000.png`).
pub const FRAME_DIGITS: usize = 6;
/// Depth files of a flat folder (KillingFusion / TUM `depth_%06d.png`, OpenEXR), tried in this order before a
/// folder of bare PNGs.
pub const FLAT_DEPTH_PATTERNS: [&str; 4] = ["depth_*.png", "depth*.png", "depth*.exr", "*.exr"];
/// Name prefixes (lower case) of the bare PNGs of a flat folder that are not depth: colour images and masks.
pub const NOT_DEPTH_PREFIXES: [&str; 5] = ["color", "colour", "rgb", "mask", "omask"];
/// Masks of a flat folder whose depth files are named `depth*` (KillingFusion / TUM): the first pattern that
/// matches a file.
pub const FLAT_MASK_PATTERNS: [&str; 2] = ["omask_*.png", "mask_*.png"];
/// The intrinsics file the writer writes (3×3 K), the first name the reader looks for.
pub const INTRINSICS_FILE: &str = "intrinsics.txt";
/// The camera-to-world file the writer writes (4×4), the first name the reader looks for.
pub const CAM_TO_WORLD_FILE: &str = "cam_to_world.txt";

/// How the reader finds a camera file of a folder ([`find_camera_file`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CameraFileNames {
    /// Names looked for in this order (the first is the one the writer writes).
    pub names: &'static [&'static str],
    /// Else any `*.txt` whose name contains this (`intr` for `cam1intr.txt`).
    pub key: &'static str,
}

/// Intrinsics files: 3×3 K, 4×4 or 3×4 with K upper-left, or `fx fy cx cy`.
pub const INTRINSICS_NAMES: CameraFileNames = CameraFileNames {
    names: &[
        INTRINSICS_FILE,
        "cam_intr.txt",
        "camera_intrinsics.txt",
        "intrinsic.txt",
        "K.txt",
    ],
    key: "intr",
};
/// Extrinsics files: 4×4 (or 3×4) camera-to-world.
pub const EXTRINSICS_NAMES: CameraFileNames = CameraFileNames {
    names: &[
        CAM_TO_WORLD_FILE,
        "extrinsics.txt",
        "cam_extr.txt",
        "camera_extrinsics.txt",
    ],
    key: "extr",
};

/// The file name of frame `f` as the writer names it: `000000.png`.
pub fn frame_file_name(f: usize) -> String {
    format!("{f:0FRAME_DIGITS$}.png")
}

/// The frame index of a file name as [`frame_file_name`] writes it (`000007.png` → 7), else `None`.
pub fn written_frame(name: &str) -> Option<usize> {
    name.strip_suffix(".png")
        .filter(|s| s.len() == FRAME_DIGITS && s.bytes().all(|b| b.is_ascii_digit()))
        .and_then(|s| s.parse::<usize>().ok())
}

/// Whether a file name matches a glob with `*` (any run) and `?` (one character).
pub fn glob_match(pattern: &str, name: &str) -> bool {
    let (p, n): (Vec<char>, Vec<char>) = (pattern.chars().collect(), name.chars().collect());
    let (mut pi, mut ni) = (0, 0);
    let (mut star, mut mark) = (None, 0);
    while ni < n.len() {
        if pi < p.len() && (p[pi] == '?' || p[pi] == n[ni]) {
            pi += 1;
            ni += 1;
        } else if pi < p.len() && p[pi] == '*' {
            star = Some(pi);
            mark = ni;
            pi += 1;
        } else if let Some(s) = star {
            pi = s + 1;
            mark += 1;
            ni = mark;
        } else {
            return false;
        }
    }
    while pi < p.len() && p[pi] == '*' {
        pi += 1;
    }
    pi == p.len()
}

/// Replace printf-style `%d` / `%06d` by `*`.
pub(super) fn printf_to_glob(p: &str) -> String {
    let mut out = String::new();
    let mut it = p.chars().peekable();
    while let Some(c) = it.next() {
        if c == '%' {
            let mut spec = String::new();
            while let Some(&d) = it.peek() {
                if d.is_ascii_digit() {
                    spec.push(d);
                    it.next();
                } else {
                    break;
                }
            }
            if it.peek() == Some(&'d') {
                it.next();
                out.push('*');
                continue;
            }
            out.push('%');
            out.push_str(&spec);
        } else {
            out.push(c);
        }
    }
    out
}

/// The frame number of a file: the last run of digits in its stem.
pub fn frame_number(path: &Path) -> Option<u64> {
    let stem = path.file_stem()?.to_string_lossy().into_owned();
    let b = stem.as_bytes();
    let end = b.iter().rposition(|c| c.is_ascii_digit())? + 1;
    let start = b[..end]
        .iter()
        .rposition(|c| !c.is_ascii_digit())
        .map_or(0, |i| i + 1);
    stem[start..end].parse().ok()
}

fn sort_numeric(files: &mut [PathBuf]) {
    files.sort_by(|a, b| (frame_number(a), a.file_name()).cmp(&(frame_number(b), b.file_name())));
}

/// Files under `dir` matching `pattern` (which may start with sub-folders, e.g. `depth/*.png`), sorted by
/// frame number.
pub fn list_pattern(dir: &Path, pattern: &str) -> Result<Vec<PathBuf>, NodeError> {
    let pattern = printf_to_glob(pattern);
    let (sub, name_pat) = match pattern.rsplit_once('/') {
        Some((s, n)) => (dir.join(s), n.to_string()),
        None => (dir.to_path_buf(), pattern.clone()),
    };
    if !sub.is_dir() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for e in std::fs::read_dir(&sub).map_err(|e| NodeError::io(&sub, e))? {
        let e = e.map_err(|e| NodeError::io(&sub, e))?;
        let p = e.path();
        if p.is_file() && glob_match(&name_pat, &e.file_name().to_string_lossy()) {
            out.push(p);
        }
    }
    sort_numeric(&mut out);
    Ok(out)
}

fn lower_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().to_lowercase())
        .unwrap_or_default()
}

/// The depth files of a folder (see the module doc for the automatic layouts).
pub fn find_depth_files(dir: &Path, pattern: &str) -> Result<Vec<PathBuf>, NodeError> {
    if !dir.is_dir() {
        return Err(NodeError::io(dir, "not a folder"));
    }
    if pattern != "auto" {
        return list_pattern(dir, pattern);
    }
    if dir.join(DEPTH_DIR).is_dir() {
        let mut f = list_pattern(dir, &format!("{DEPTH_DIR}/*.png"))?;
        f.extend(list_pattern(dir, &format!("{DEPTH_DIR}/*.exr"))?);
        if !f.is_empty() {
            sort_numeric(&mut f);
            return Ok(f);
        }
    }
    for pat in FLAT_DEPTH_PATTERNS {
        let f = list_pattern(dir, pat)?;
        if !f.is_empty() {
            return Ok(f);
        }
    }
    // A folder of bare PNGs (not colour images or masks).
    let f: Vec<PathBuf> = list_pattern(dir, "*.png")?
        .into_iter()
        .filter(|p| {
            let n = lower_name(p);
            !NOT_DEPTH_PREFIXES.iter().any(|x| n.starts_with(x))
        })
        .collect();
    Ok(f)
}

/// The mask files of a folder for the given depth files (`auto` / `none` / a pattern).
pub fn find_mask_files(
    dir: &Path,
    pattern: &str,
    depth: &[PathBuf],
) -> Result<Vec<PathBuf>, NodeError> {
    match pattern {
        "none" | "" => Ok(Vec::new()),
        "auto" => {
            let in_depth_dir = depth
                .first()
                .and_then(|p| p.parent())
                .map(|p| p.file_name().map(|n| n == DEPTH_DIR).unwrap_or(false))
                .unwrap_or(false);
            if in_depth_dir {
                let root = depth
                    .first()
                    .and_then(|p| p.parent())
                    .and_then(|p| p.parent())
                    .unwrap_or(dir);
                let mut m = Vec::new();
                for sub in MASK_DIRS {
                    m.extend(list_pattern(root, &format!("{sub}/*.png"))?);
                }
                return Ok(m);
            }
            let first = depth.first().map(|p| lower_name(p)).unwrap_or_default();
            if first.starts_with("depth") {
                for pat in FLAT_MASK_PATTERNS {
                    let m = list_pattern(dir, pat)?;
                    if !m.is_empty() {
                        return Ok(m);
                    }
                }
                return Ok(Vec::new());
            }
            Ok(Vec::new())
        }
        p => list_pattern(dir, p),
    }
}

/// Masks of one depth frame: same frame number (or, without numbers, the same stem).
pub(crate) fn masks_for(depth: &Path, masks: &[PathBuf]) -> Vec<PathBuf> {
    match frame_number(depth) {
        Some(k) => masks
            .iter()
            .filter(|m| frame_number(m) == Some(k))
            .cloned()
            .collect(),
        None => masks
            .iter()
            .filter(|m| m.file_stem() == depth.file_stem())
            .cloned()
            .collect(),
    }
}

/// A camera file (intrinsics or extrinsics, `which`) of a folder whose first depth frame is `first_depth`: one of
/// `which.names`, else the `*{which.key}*.txt` whose name starts with the depth file's prefix (`cam1intr.txt` for
/// `cam1_0009.png`), else the first `*{which.key}*.txt` by name; in `dir`, then in its parent. Every candidate
/// looked at is pushed on `probed`.
pub fn find_camera_file(
    dir: &Path,
    which: &CameraFileNames,
    first_depth: &Path,
    probed: &mut Vec<PathBuf>,
) -> Result<Option<PathBuf>, NodeError> {
    let (names, key, prefix) = (which.names, which.key, depth_prefix(first_depth));
    let mut dirs = vec![dir.to_path_buf()];
    if let Some(p) = dir.parent() {
        dirs.push(p.to_path_buf());
    }
    for d in &dirs {
        for n in names {
            let p = d.join(n);
            probed.push(p.clone());
            if p.is_file() {
                return Ok(Some(p));
            }
        }
        let mut cands: Vec<PathBuf> = list_pattern(d, "*.txt")?
            .into_iter()
            .filter(|p| lower_name(p).contains(key))
            .collect();
        cands.sort();
        if cands.is_empty() {
            continue;
        }
        let pre = prefix.to_lowercase();
        let found = cands
            .iter()
            .find(|p| !pre.is_empty() && lower_name(p).starts_with(&pre))
            .unwrap_or(&cands[0])
            .clone();
        probed.push(found.clone());
        return Ok(Some(found));
    }
    Ok(None)
}

/// The name prefix of a depth file before its first `_` or digit (`cam1_0009` → `cam1`, `depth_000001` →
/// `depth`), used to pick `cam1intr.txt` over `cam2intr.txt`.
fn depth_prefix(p: &Path) -> String {
    let stem = p
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    match stem.split_once('_') {
        Some((a, _)) => a.to_string(),
        None => stem
            .trim_end_matches(|c: char| c.is_ascii_digit())
            .to_string(),
    }
}

/// The first two files of `files` (sorted) that `key` maps to the same value, if any.
pub(crate) fn same_key<K: Ord>(
    files: &[PathBuf],
    key: impl Fn(&Path) -> Option<K>,
) -> Option<(&PathBuf, &PathBuf)> {
    let mut keyed: Vec<(K, &PathBuf)> = files.iter().filter_map(|f| Some((key(f)?, f))).collect();
    keyed.sort_by(|a, b| a.0.cmp(&b.0));
    keyed
        .windows(2)
        .find(|w| w[0].0 == w[1].0)
        .map(|w| (w[0].1, w[1].1))
}

/// A mask's identity within its frame: its name with the frame number's digits removed and its extension
/// (`000001_shirt.png` → `_shirt`), so `0001.png` and `1.png` collide but `0001_shirt.png` and `0001_arm.png`
/// (two objects of one frame, united) do not.
pub(crate) fn mask_key(p: &Path) -> Option<(u64, String)> {
    let k = frame_number(p)?;
    let stem = p.file_stem()?.to_string_lossy().into_owned();
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end]
        .rfind(|c: char| !c.is_ascii_digit())
        .map_or(0, |i| i + 1);
    Some((k, format!("{}#{}", &stem[..start], &stem[end..])))
}

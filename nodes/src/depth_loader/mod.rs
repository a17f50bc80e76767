//! `DepthLoader`: a folder of depth frames plus intrinsics → a [`DepthVideo`] (metres, 0 = invalid) and its
//! [`Camera`] — the input of Transfer4D (Maheshwari & Narain, §3: "a monocular depth video"; Eq. 1 back-projects
//! each pixel through the pinhole intrinsics K).
//!
//! Layouts found automatically (`depth_pattern` = "auto"), all frames sorted by the *number* in their names
//! (the last run of digits, so `2.png` comes before `10.png`):
//! - Transfer4D / DeepDeform / DeformingThings4D: `depth/*.png` (16-bit), `intrinsics.txt` or `cam_intr.txt`
//!   (3×3 K or a 4×4 matrix whose upper-left 3×3 is K), optional `mask/` with the same numbers
//!   (`000000.png` or `000000_shirt.png`), optional `cam_to_world.txt` (as RenderDepth writes) / `extrinsics.txt` / `cam_extr.txt` (4×4 camera-to-world);
//! - KillingFusion / TUM style: `depth_%06d.png`, `omask_%06d.png`, `intrinsics_kinect1.txt` in one folder;
//! - OpenEXR float depth in metres (`*.exr`; channel Z, depth, Y or R, else the first). NaN/inf = invalid.
//!
//! Explicit patterns are relative to `path`, with `*`/`?` wildcards and printf-style `%06d` standing for the
//! frame number. PNG depth is `raw · depth_scale` metres; depths outside `(near, far]` become 0. Masks are
//! stored as 255 (object) / 0. Frames are decoded in parallel (rayon).
//!
//! Two depth files with one frame number (`0001.png` and `1.png`, or `0001.png` and `0001.exr`) are an error, as
//! are two masks of one frame that differ only in how the number is written; masks of several objects of a frame
//! (`0001_shirt.png`, `0001_arm.png`) are united. When masks are found, a frame without one is an error unless
//! `partial_masks` is set. Intrinsics must be plausible (focal lengths and principal point within the ranges of
//! [`check_intrinsics`](crate::render_depth::check_intrinsics)).

use std::io::Cursor;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::types::{Camera, DepthFrame, DepthVideo, M4};

t4d_runtime::params! {
    /// Parameters of [`DepthLoader`].
    pub struct DepthLoaderParams {
        path: PathBuf = "depth".into(), "folder holding the depth frames and intrinsics", input_file();
        depth_pattern: String = "auto".to_string(), "depth files relative to `path` (`*` wildcard, `%06d` = number): auto | depth/*.png | depth_*.png | *.exr";
        mask_pattern: String = "auto".to_string(), "mask files, matched to depth frames by number: auto | none | mask/*.png | omask_*.png";
        intrinsics: String = "auto".to_string(), "intrinsics text file in `path` (3×3 K, 4×4 matrix or fx fy cx cy): auto | file name";
        use_extrinsics: bool = false, "use a camera-to-world 4×4 extrinsics file when one is found";
        extrinsics: String = "auto".to_string(), "extrinsics text file (4×4 camera-to-world): auto | file name";
        depth_scale: f64 = 0.001, "metres per PNG depth unit (0.001 = millimetres; EXR depth is already metres)", range(1e-9, 1e3), unit("m");
        near: f64 = 0.0, "depths at or below this become invalid (0)", range(0.0, 1e4), unit("m");
        far: f64 = 10.0, "depths beyond this become invalid (0)", range(0.0, 1e4), unit("m");
        first_frame: u32 = 0, "index of the first frame to load (in sorted order)", range(0.0, 1e7);
        last_frame: i64 = -1, "index of the last frame to load (inclusive; -1 = all)", range(-1.0, 1e7);
        stride: u32 = 1, "load every n-th frame", range(1.0, 1e4);
        fps: f64 = 30.0, "frame rate of the video", range(0.01, 1000.0), unit("Hz");
        partial_masks: bool = false, "allow depth frames without a mask when others have one (DeepDeform masks only its annotated frames); those frames keep every pixel";
    }
}

/// The files of one loaded folder (for reports and tests).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DepthFiles {
    pub depth: Vec<PathBuf>,
    /// Per selected depth frame: the mask files with its number.
    pub masks: Vec<Vec<PathBuf>>,
    pub intrinsics: PathBuf,
    pub extrinsics: Option<PathBuf>,
    /// Files read or looked for that the `path` folder's own hash does not cover: intrinsics / extrinsics
    /// candidates (found or not, here and in the parent folder) and depth or mask files outside `path`. The node
    /// records them for the cache (creating a missing candidate re-cooks).
    pub read: Vec<PathBuf>,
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
fn printf_to_glob(p: &str) -> String {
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
    if dir.join("depth").is_dir() {
        let mut f = list_pattern(dir, "depth/*.png")?;
        f.extend(list_pattern(dir, "depth/*.exr")?);
        if !f.is_empty() {
            sort_numeric(&mut f);
            return Ok(f);
        }
    }
    for pat in ["depth_*.png", "depth*.png", "depth*.exr", "*.exr"] {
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
            !["color", "colour", "rgb", "mask", "omask"]
                .iter()
                .any(|x| n.starts_with(x))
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
                .map(|p| p.file_name().map(|n| n == "depth").unwrap_or(false))
                .unwrap_or(false);
            if in_depth_dir {
                let root = depth
                    .first()
                    .and_then(|p| p.parent())
                    .and_then(|p| p.parent())
                    .unwrap_or(dir);
                let mut m = list_pattern(root, "mask/*.png")?;
                m.extend(list_pattern(root, "masks/*.png")?);
                return Ok(m);
            }
            let first = depth.first().map(|p| lower_name(p)).unwrap_or_default();
            if first.starts_with("depth") {
                let mut m = list_pattern(dir, "omask_*.png")?;
                if m.is_empty() {
                    m = list_pattern(dir, "mask_*.png")?;
                }
                return Ok(m);
            }
            Ok(Vec::new())
        }
        p => list_pattern(dir, p),
    }
}

/// Masks of one depth frame: same frame number (or, without numbers, the same stem).
fn masks_for(depth: &Path, masks: &[PathBuf]) -> Vec<PathBuf> {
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

/// Find an auxiliary text file (intrinsics / extrinsics) in `dir` and its parent.
/// Every candidate looked at is pushed on `probed`.
fn find_text_file(
    dir: &Path,
    names: &[&str],
    key: &str,
    prefix: &str,
    probed: &mut Vec<PathBuf>,
) -> Result<Option<PathBuf>, NodeError> {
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

/// All numbers in a text file.
pub fn read_numbers(path: &Path) -> Result<Vec<f64>, NodeError> {
    let text = std::fs::read_to_string(path).map_err(|e| NodeError::io(path, e))?;
    text.split(|c: char| c.is_whitespace() || ",;[]()".contains(c))
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f64>()
                .map_err(|_| NodeError::io(path, format!("`{t}` is not a number")))
        })
        .collect()
}

/// Parse intrinsics text: 9 numbers (3×3 K), 16 (4×4 with K upper-left), 12 (3×4) or 4 (fx fy cx cy).
/// Returns (fx, fy, cx, cy).
pub fn parse_intrinsics(path: &Path) -> Result<(f64, f64, f64, f64), NodeError> {
    let v = read_numbers(path)?;
    let (fx, fy, cx, cy) = match v.len() {
        4 => (v[0], v[1], v[2], v[3]),
        9 => (v[0], v[4], v[2], v[5]),
        12 => (v[0], v[5], v[2], v[6]),
        16 => (v[0], v[5], v[2], v[6]),
        n => {
            return Err(NodeError::io(
                path,
                format!(
                    "intrinsics: expected a 3×3 or 4×4 matrix (or fx fy cx cy), found {n} numbers"
                ),
            ))
        }
    };
    crate::render_depth::check_intrinsics(fx, fy, cx, cy)
        .map_err(|m| NodeError::io(path, format!("intrinsics: {m}")))?;
    Ok((fx, fy, cx, cy))
}

/// Parse a 4×4 (or 3×4) row-major camera-to-world matrix.
pub fn parse_extrinsics(path: &Path) -> Result<M4, NodeError> {
    let v = read_numbers(path)?;
    let mut m = M4::identity();
    match v.len() {
        12 | 16 => {
            for r in 0..v.len() / 4 {
                for c in 0..4 {
                    m[(r, c)] = v[4 * r + c];
                }
            }
        }
        n => {
            return Err(NodeError::io(
                path,
                format!("extrinsics: expected a 4×4 matrix, found {n} numbers"),
            ))
        }
    }
    let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if m.iter().any(|x| !x.is_finite())
        || (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-6
    {
        return Err(NodeError::io(
            path,
            "extrinsics: not a finite rigid transform (last row must be 0 0 0 1)",
        ));
    }
    let r = m.fixed_view::<3, 3>(0, 0).into_owned();
    if ((r * r.transpose()) - crate::types::M3::identity())
        .abs()
        .max()
        > 1e-3
    {
        return Err(NodeError::io(
            path,
            "extrinsics: the rotation part is not orthonormal",
        ));
    }
    Ok(m)
}

/// Decode a PNG: (width, height, samples per pixel, bit depth 8 or 16, raw big-endian sample bytes).
fn decode_png(path: &Path, expand_to_8: bool) -> Result<(u32, u32, usize, u8, Vec<u8>), NodeError> {
    let bytes = std::fs::read(path).map_err(|e| NodeError::io(path, e))?;
    let mut dec = png::Decoder::new(Cursor::new(bytes));
    if expand_to_8 {
        dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    } else {
        dec.set_transformations(png::Transformations::IDENTITY);
    }
    let mut reader = dec
        .read_info()
        .map_err(|e| NodeError::io(path, format!("cannot read PNG: {e}")))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| NodeError::io(path, "PNG too large"))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| NodeError::io(path, format!("corrupt PNG: {e}")))?;
    let samples = info.color_type.samples();
    let bits = info.bit_depth as u8;
    let row = info.width as usize * samples * (bits as usize).div_ceil(8);
    if info.line_size == row {
        buf.truncate(row * info.height as usize);
        return Ok((info.width, info.height, samples, bits, buf));
    }
    // Pack rows tightly when the decoder's lines are longer than the pixel data.
    let mut out = Vec::with_capacity(row * info.height as usize);
    for y in 0..info.height as usize {
        let s = y * info.line_size;
        out.extend_from_slice(
            buf.get(s..s + row)
                .ok_or_else(|| NodeError::io(path, "short PNG rows"))?,
        );
    }
    Ok((info.width, info.height, samples, bits, out))
}

/// Read a 16-bit single-channel depth PNG as raw values.
pub fn read_depth_png(path: &Path) -> Result<(u32, u32, Vec<u16>), NodeError> {
    let (w, h, samples, bits, data) = decode_png(path, false)?;
    if bits != 16 || samples != 1 {
        return Err(NodeError::io(
            path,
            format!("expected a 16-bit single-channel depth PNG, found {samples} channel(s) of {bits} bits"),
        ));
    }
    Ok((
        w,
        h,
        data.chunks_exact(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect(),
    ))
}

/// Read a mask PNG (any bit depth / colour type): 255 where any colour channel is non-zero.
pub fn read_mask_png(path: &Path) -> Result<(u32, u32, Vec<u8>), NodeError> {
    let (w, h, samples, _, data) = decode_png(path, true)?;
    // Alpha (the last channel of GA / RGBA) does not mark the object.
    let colour = match samples {
        2 => 1,
        4 => 3,
        s => s,
    };
    Ok((
        w,
        h,
        data.chunks_exact(samples)
            .map(|px| {
                if px[..colour].iter().any(|&c| c != 0) {
                    255
                } else {
                    0
                }
            })
            .collect(),
    ))
}

/// Largest depth frame (pixels) read; cameras are limited to the same size.
pub const MAX_FRAME_PIXELS: usize = 1 << 26;

/// Read float depth (metres) from an OpenEXR file: channel Z, depth, D, Y or R (else the first).
pub fn read_depth_exr(path: &Path) -> Result<(u32, u32, Vec<f32>), NodeError> {
    // The header's size before any pixel is allocated: a few bytes may claim gigapixels.
    let meta = exr::meta::MetaData::read_from_file(path, false)
        .map_err(|e| NodeError::io(path, format!("cannot read OpenEXR: {e}")))?;
    for h in meta.headers.iter() {
        let px = h.layer_size.width() as u128 * h.layer_size.height() as u128;
        if px > MAX_FRAME_PIXELS as u128 {
            return Err(NodeError::io(
                path,
                format!(
                    "OpenEXR layer of {}×{} pixels is larger than {MAX_FRAME_PIXELS} pixels",
                    h.layer_size.width(),
                    h.layer_size.height()
                ),
            ));
        }
    }
    let img = exr::prelude::read_first_flat_layer_from_file(path)
        .map_err(|e| NodeError::io(path, format!("cannot read OpenEXR: {e}")))?;
    let layer = &img.layer_data;
    let (w, h) = (layer.size.width(), layer.size.height());
    let chans = &layer.channel_data.list;
    let pick = ["Z", "depth", "D", "Y", "R"]
        .iter()
        .find_map(|want| {
            chans.iter().find(|c| {
                let n = c.name.to_string();
                n.eq_ignore_ascii_case(want)
                    || n.to_lowercase()
                        .ends_with(&format!(".{}", want.to_lowercase()))
            })
        })
        .or_else(|| chans.first())
        .ok_or_else(|| NodeError::io(path, "OpenEXR file has no channel"))?;
    let values: Vec<f32> = pick.sample_data.values_as_f32().collect();
    if values.len() != w * h {
        return Err(NodeError::io(
            path,
            format!(
                "OpenEXR channel has {} samples for {w}×{h} pixels",
                values.len()
            ),
        ));
    }
    Ok((w as u32, h as u32, values))
}

fn is_exr(p: &Path) -> bool {
    p.extension()
        .map(|e| e.eq_ignore_ascii_case("exr"))
        .unwrap_or(false)
}

/// Load one frame: depth in metres (outside (near, far] → 0) and its masks' union.
fn load_frame(
    depth: &Path,
    masks: &[PathBuf],
    depth_scale: f64,
    near: f64,
    far: f64,
) -> Result<(u32, u32, DepthFrame), NodeError> {
    let clip = |d: f64| -> f32 {
        if d.is_finite() && d > 0.0 && d > near && d <= far {
            d as f32
        } else {
            0.0
        }
    };
    let (w, h, d, any_raw) = if is_exr(depth) {
        let (w, h, v) = read_depth_exr(depth)?;
        let any = v.iter().any(|x| x.is_finite() && *x > 0.0);
        (
            w,
            h,
            v.into_iter().map(|x| clip(x as f64)).collect::<Vec<f32>>(),
            any,
        )
    } else {
        let (w, h, v) = read_depth_png(depth)?;
        let any = v.iter().any(|x| *x > 0);
        (
            w,
            h,
            v.into_iter()
                .map(|x| clip(x as f64 * depth_scale))
                .collect(),
            any,
        )
    };
    if !any_raw {
        return Err(NodeError::io(
            depth,
            "frame has no valid depth pixel (all zero / NaN / inf)",
        ));
    }
    if !d.iter().any(|x| *x > 0.0) {
        // EXR depth is metres as stored: only near/far apply to it.
        let hint = if is_exr(depth) {
            "check params `near` and `far`".to_string()
        } else {
            format!("check params `depth_scale` {depth_scale} m per unit, `near` and `far`")
        };
        return Err(NodeError::io(
            depth,
            format!("frame has no depth within near {near} m .. far {far} m ({hint})"),
        ));
    }
    let mut mask: Option<Vec<u8>> = None;
    for m in masks {
        let (mw, mh, mv) = read_mask_png(m)?;
        if (mw, mh) != (w, h) {
            return Err(NodeError::io(
                m,
                format!("mask is {mw}×{mh} but depth {} is {w}×{h}", depth.display()),
            ));
        }
        match &mut mask {
            None => mask = Some(mv),
            Some(acc) => acc.iter_mut().zip(&mv).for_each(|(a, b)| *a = (*a).max(*b)),
        }
    }
    Ok((w, h, DepthFrame { depth: d, mask }))
}

/// The first two files of `files` (sorted) that `key` maps to the same value, if any.
fn same_key<K: Ord>(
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
fn mask_key(p: &Path) -> Option<(u64, String)> {
    let k = frame_number(p)?;
    let stem = p.file_stem()?.to_string_lossy().into_owned();
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end]
        .rfind(|c: char| !c.is_ascii_digit())
        .map_or(0, |i| i + 1);
    Some((k, format!("{}#{}", &stem[..start], &stem[end..])))
}

/// Whether `file` lies inside `dir` by name (no `..` after the prefix): files outside are not covered by the
/// `path` folder's hash.
fn inside(dir: &Path, file: &Path) -> bool {
    file.strip_prefix(dir).is_ok_and(|rel| {
        rel.components()
            .all(|c| matches!(c, std::path::Component::Normal(_)))
    })
}

/// Locate the files of a depth folder for the given params (selection by first/last/stride applied).
pub fn find_files(p: &DepthLoaderParams) -> Result<DepthFiles, NodeError> {
    let dir = p.path.as_path();
    let all = find_depth_files(dir, &p.depth_pattern)?;
    if all.is_empty() {
        return Err(NodeError::io(
            dir,
            format!(
                "no depth frames found (depth_pattern `{}`)",
                p.depth_pattern
            ),
        ));
    }
    if let Some((a, b)) = same_key(&all, frame_number) {
        return Err(NodeError::io(
            dir,
            format!(
                "depth files {} and {} have the same frame number; keep one, or select one kind \
                 with `depth_pattern`",
                a.display(),
                b.display()
            ),
        ));
    }
    let last = if p.last_frame < 0 {
        all.len() - 1
    } else {
        (p.last_frame as usize).min(all.len() - 1)
    };
    let first = p.first_frame as usize;
    if first > last {
        return Err(NodeError::invalid(format!(
            "param `first_frame` {first} is beyond the last frame {last} ({} depth files in {})",
            all.len(),
            dir.display()
        )));
    }
    let depth: Vec<PathBuf> = all[first..=last]
        .iter()
        .step_by(p.stride.max(1) as usize)
        .cloned()
        .collect();
    let mask_files = find_mask_files(dir, &p.mask_pattern, &all)?;
    if let Some((a, b)) = same_key(&mask_files, mask_key) {
        return Err(NodeError::io(
            dir,
            format!(
                "mask files {} and {} are for the same frame; keep one",
                a.display(),
                b.display()
            ),
        ));
    }
    let masks: Vec<Vec<PathBuf>> = depth.iter().map(|d| masks_for(d, &mask_files)).collect();
    if !mask_files.is_empty() && !p.partial_masks {
        if let Some(k) = masks.iter().position(Vec::is_empty) {
            return Err(NodeError::io(
                &depth[k],
                format!(
                    "this depth frame has no mask, but {} mask files were found (e.g. {}); add its \
                     mask, set `mask_pattern` to `none`, or set `partial_masks` to keep every pixel of frames \
                     without one",
                    mask_files.len(),
                    mask_files[0].display()
                ),
            ));
        }
    }
    let mut read: Vec<PathBuf> = depth
        .iter()
        .chain(masks.iter().flatten())
        .filter(|f| !inside(dir, f))
        .cloned()
        .collect();
    let prefix = depth_prefix(&depth[0]);
    let intrinsics = if p.intrinsics == "auto" {
        find_text_file(
            dir,
            &[
                "intrinsics.txt",
                "cam_intr.txt",
                "camera_intrinsics.txt",
                "intrinsic.txt",
                "K.txt",
            ],
            "intr",
            &prefix,
            &mut read,
        )?
        .ok_or_else(|| {
            NodeError::io(
                dir,
                "no intrinsics file found (tried intrinsics.txt, cam_intr.txt, *intr*.txt here and \
                 in the parent folder); set `intrinsics`",
            )
        })?
    } else {
        let f = dir.join(&p.intrinsics);
        read.push(f.clone());
        if !f.is_file() {
            return Err(NodeError::io(
                &f,
                "intrinsics file not found (param `intrinsics`)",
            ));
        }
        f
    };
    let extrinsics = if !p.use_extrinsics {
        None
    } else if p.extrinsics == "auto" {
        find_text_file(
            dir,
            &[
                "cam_to_world.txt",
                "extrinsics.txt",
                "cam_extr.txt",
                "camera_extrinsics.txt",
            ],
            "extr",
            &prefix,
            &mut read,
        )?
    } else {
        let f = dir.join(&p.extrinsics);
        read.push(f.clone());
        if !f.is_file() {
            return Err(NodeError::io(
                &f,
                "extrinsics file not found (param `extrinsics`)",
            ));
        }
        Some(f)
    };
    read.sort();
    read.dedup();
    Ok(DepthFiles {
        depth,
        masks,
        intrinsics,
        extrinsics,
        read,
    })
}

/// Load a depth folder: the video (truth `None`) and its camera.
pub fn load_depth_folder(
    p: &DepthLoaderParams,
) -> Result<(DepthVideo, Camera, DepthFiles), NodeError> {
    if !(p.depth_scale.is_finite() && p.depth_scale > 0.0) {
        return Err(NodeError::invalid(format!(
            "param `depth_scale` {} must be > 0",
            p.depth_scale
        )));
    }
    if p.far.is_nan() || p.near.is_nan() || p.far <= p.near {
        return Err(NodeError::invalid(format!(
            "param `far` {} must exceed `near` {}",
            p.far, p.near
        )));
    }
    if !(p.fps.is_finite() && p.fps > 0.0) {
        return Err(NodeError::invalid(format!(
            "param `fps` {} must be > 0",
            p.fps
        )));
    }
    let files = find_files(p)?;
    let (fx, fy, cx, cy) = parse_intrinsics(&files.intrinsics)?;
    let cam_to_world = match &files.extrinsics {
        Some(e) => parse_extrinsics(e)?,
        None => M4::identity(),
    };
    // The first frame alone gives the size: check the whole video's memory before decoding the rest.
    let first = load_frame(
        &files.depth[0],
        &files.masks[0],
        p.depth_scale,
        p.near,
        p.far,
    )?;
    let has_mask = u128::from(first.2.mask.is_some());
    crate::geom::check_memory(
        files.depth.len() as u128 * u128::from(first.0) * u128::from(first.1) * (4 + has_mask),
        || {
            format!(
                "{} frames of {}×{} in {} (params `first_frame`, `last_frame`, `stride`)",
                files.depth.len(),
                first.0,
                first.1,
                p.path.display()
            )
        },
    )?;
    let rest: Vec<(u32, u32, DepthFrame)> = files.depth[1..]
        .par_iter()
        .zip(files.masks[1..].par_iter())
        .map(|(d, m)| load_frame(d, m, p.depth_scale, p.near, p.far))
        .collect::<Result<_, _>>()?;
    let loaded: Vec<(u32, u32, DepthFrame)> = std::iter::once(first).chain(rest).collect();
    let (w, h) = (loaded[0].0, loaded[0].1);
    for (i, (fw, fh, _)) in loaded.iter().enumerate() {
        if (*fw, *fh) != (w, h) {
            return Err(NodeError::io(
                &files.depth[i],
                format!(
                    "frame is {fw}×{fh} but {} is {w}×{h}",
                    files.depth[0].display()
                ),
            ));
        }
    }
    let camera = Camera {
        width: w,
        height: h,
        fx,
        fy,
        cx,
        cy,
        cam_to_world,
    };
    let video = DepthVideo {
        camera: camera.clone(),
        fps: p.fps,
        frames: loaded.into_iter().map(|(_, _, f)| f).collect(),
        truth: None,
    };
    Ok((video, camera, files))
}

/// Loads a folder of depth frames with intrinsics.
pub struct DepthLoader;

impl Node for DepthLoader {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "DepthLoader",
            3,
            "Sources",
            "A folder of depth frames (16-bit PNG or EXR) plus intrinsics → depth video in metres and its camera.",
        )
        .output("video", PortType::DepthVideo, "depth frames in metres (0 = invalid), masks if present")
        .output("camera", PortType::Camera, "pinhole intrinsics (and camera-to-world if extrinsics are used)")
        .params::<DepthLoaderParams>()
    }
    fn cook(&self, ctx: &CookCtx, _inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: DepthLoaderParams = ctx.params()?;
        ctx.progress(0.0, "decoding depth frames");
        let (video, camera, files) = load_depth_folder(&p)?;
        for f in &files.read {
            ctx.read(f);
        }
        ctx.progress(1.0, format!("{} frames", files.depth.len()));
        Outputs::new().with("video", video)?.with("camera", camera)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(DepthLoader);
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::types::V3;

    fn write_png16(path: &Path, w: u32, h: u32, data: &[u16]) {
        let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
        let mut e = png::Encoder::new(f, w, h);
        e.set_color(png::ColorType::Grayscale);
        e.set_depth(png::BitDepth::Sixteen);
        let mut wr = e.write_header().unwrap();
        let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_be_bytes()).collect();
        wr.write_image_data(&bytes).unwrap();
    }
    fn write_png8(path: &Path, w: u32, h: u32, data: &[u8]) {
        let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
        let mut e = png::Encoder::new(f, w, h);
        e.set_color(png::ColorType::Grayscale);
        e.set_depth(png::BitDepth::Eight);
        e.write_header().unwrap().write_image_data(data).unwrap();
    }
    fn write_exr(path: &Path, w: usize, h: usize, data: Vec<f32>) {
        use exr::prelude::*;
        let ch = AnyChannel::new("Z", FlatSamples::F32(data));
        let layer = Layer::new(
            (w, h),
            LayerAttributes::named("depth"),
            Encoding::FAST_LOSSLESS,
            AnyChannels::sort(SmallVec::from_vec(vec![ch])),
        );
        Image::from_layer(layer).write().to_file(path).unwrap();
    }
    /// A w×h frame: a box of depth `mm` in the middle, background 0.
    fn box_frame(w: u32, h: u32, mm: u16) -> Vec<u16> {
        (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                if x >= w / 4 && x < 3 * w / 4 && y >= h / 4 && y < 3 * h / 4 {
                    mm
                } else {
                    0
                }
            })
            .collect()
    }
    fn params(dir: &Path) -> DepthLoaderParams {
        DepthLoaderParams {
            path: dir.to_path_buf(),
            ..Default::default()
        }
    }
    const K3: &str = "100 0 8\n0 110 6\n0 0 1\n";
    fn load_err(p: &DepthLoaderParams) -> String {
        load_depth_folder(p).unwrap_err().to_string()
    }

    #[test]
    fn glob_and_numbers() {
        assert!(glob_match("depth_*.png", "depth_000001.png"));
        assert!(!glob_match("depth_*.png", "omask_000001.png"));
        assert!(glob_match("*.p?g", "a.png"));
        assert!(glob_match("*_shirt.png", "000000_shirt.png"));
        assert_eq!(printf_to_glob("depth_%06d.png"), "depth_*.png");
        assert_eq!(frame_number(Path::new("cam1_0009.png")), Some(9));
        assert_eq!(frame_number(Path::new("000000_shirt.png")), Some(0));
        assert_eq!(frame_number(Path::new("abc.png")), None);
    }

    #[test]
    fn transfer4d_layout_numeric_order_masks_and_metres() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir(d.join("depth")).unwrap();
        std::fs::create_dir(d.join("mask")).unwrap();
        // Names whose lexicographic order differs from the numeric one.
        for (name, mm) in [("10", 1000u16), ("2", 1200), ("1", 1500)] {
            write_png16(
                &d.join(format!("depth/{name}.png")),
                16,
                12,
                &box_frame(16, 12, mm),
            );
        }
        let mut m = vec![0u8; 16 * 12];
        m[5 * 16 + 7] = 1;
        write_png8(&d.join("mask/000002_shirt.png"), 16, 12, &m);
        std::fs::write(d.join("intrinsics.txt"), K3).unwrap();
        // Frames 1 and 10 have no mask: allowed with `partial_masks` only.
        assert!(load_depth_folder(&params(d)).is_err());
        let params = |d: &Path| DepthLoaderParams {
            partial_masks: true,
            ..params(d)
        };
        let (v, cam, files) = load_depth_folder(&params(d)).unwrap();
        assert_eq!(v.frames.len(), 3);
        let names: Vec<String> = files.depth.iter().map(|p| lower_name(p)).collect();
        assert_eq!(names, ["1.png", "2.png", "10.png"]);
        assert_eq!(
            (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy),
            (16, 12, 100.0, 110.0, 8.0, 6.0)
        );
        assert_eq!(cam.cam_to_world, M4::identity());
        assert!((v.frames[0].depth[6 * 16 + 8] - 1.5).abs() < 1e-6);
        assert_eq!(v.frames[0].depth[0], 0.0);
        assert!((v.frames[2].depth[6 * 16 + 8] - 1.0).abs() < 1e-6);
        // The mask named 000002_shirt.png belongs to frame "2" only.
        assert!(v.frames[0].mask.is_none() && v.frames[2].mask.is_none());
        let mk = v.frames[1].mask.as_ref().unwrap();
        assert_eq!(mk.iter().filter(|x| **x == 255).count(), 1);
        assert_eq!(mk[5 * 16 + 7], 255);
        assert!(v.truth.is_none());
        // Selection: first 1, stride 1, last 1 → just "2".
        let p = DepthLoaderParams {
            first_frame: 1,
            last_frame: 1,
            ..params(d)
        };
        assert_eq!(
            load_depth_folder(&p).unwrap().2.depth,
            vec![d.join("depth/2.png")]
        );
        let p = DepthLoaderParams {
            stride: 2,
            ..params(d)
        };
        assert_eq!(load_depth_folder(&p).unwrap().0.frames.len(), 2);
        let p = DepthLoaderParams {
            first_frame: 5,
            ..params(d)
        };
        assert!(load_depth_folder(&p).is_err());
    }

    #[test]
    fn killingfusion_layout_with_pattern_and_4x4_intrinsics() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        for i in 0..3 {
            write_png16(
                &d.join(format!("depth_{i:06}.png")),
                10,
                8,
                &box_frame(10, 8, 800 + i as u16),
            );
            write_png8(&d.join(format!("omask_{i:06}.png")), 10, 8, &[255; 80]);
            write_png8(&d.join(format!("color_{i:06}.png")), 10, 8, &[7; 80]);
        }
        std::fs::write(
            d.join("intrinsics_kinect1.txt"),
            "517 0 5 0\n0 518 4 0\n0 0 1 0\n0 0 0 1\n",
        )
        .unwrap();
        for pat in ["auto", "depth_%06d.png", "depth_*.png"] {
            let p = DepthLoaderParams {
                depth_pattern: pat.into(),
                ..params(d)
            };
            let (v, cam, _) = load_depth_folder(&p).unwrap();
            assert_eq!(v.frames.len(), 3, "{pat}");
            assert_eq!((cam.fx, cam.fy, cam.cx, cam.cy), (517.0, 518.0, 5.0, 4.0));
            assert!(v
                .frames
                .iter()
                .all(|f| f.mask.as_ref().map(|m| m.iter().all(|x| *x == 255)) == Some(true)));
            assert!((v.frames[2].depth[4 * 10 + 5] - 0.802).abs() < 1e-6);
        }
        let p = DepthLoaderParams {
            mask_pattern: "none".into(),
            ..params(d)
        };
        assert!(load_depth_folder(&p).unwrap().0.frames[0].mask.is_none());
    }

    #[test]
    fn dt4d_layout_with_extrinsics_and_clipping() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir(d.join("depth")).unwrap();
        let mut f = box_frame(8, 8, 2000);
        f[0] = 20000; // 20 m: beyond `far`
        write_png16(&d.join("depth/cam1_0009.png"), 8, 8, &f);
        write_png16(&d.join("depth/cam1_0015.png"), 8, 8, &box_frame(8, 8, 2500));
        std::fs::write(d.join("cam1intr.txt"), "443.677 0 4\n0 443.677 4\n0 0 1").unwrap();
        std::fs::write(d.join("cam2intr.txt"), "1 0 0\n0 1 0\n0 0 1").unwrap();
        std::fs::write(
            d.join("cam1extr.txt"),
            "0 -1 0 1\n1 0 0 2\n0 0 1 3\n0 0 0 1\n",
        )
        .unwrap();
        let (v, cam, files) = load_depth_folder(&params(d)).unwrap();
        assert_eq!(files.intrinsics, d.join("cam1intr.txt"));
        assert_eq!(cam.fx, 443.677);
        assert_eq!(cam.cam_to_world, M4::identity());
        assert_eq!(v.frames[0].depth[0], 0.0);
        let p = DepthLoaderParams {
            use_extrinsics: true,
            ..params(d)
        };
        let (_, cam, _) = load_depth_folder(&p).unwrap();
        assert_eq!(cam.cam_to_world[(0, 3)], 1.0);
        assert_eq!(cam.cam_to_world[(1, 0)], 1.0);
        // far clips the 2.5 m frame to nothing → error naming that file.
        let p = DepthLoaderParams {
            far: 2.2,
            ..params(d)
        };
        let e = load_depth_folder(&p).unwrap_err().to_string();
        assert!(e.contains("cam1_0015.png") && e.contains("far"), "{e}");
        let p = DepthLoaderParams {
            near: 2.1,
            ..params(d)
        };
        let e = load_depth_folder(&p).unwrap_err().to_string();
        assert!(e.contains("cam1_0009.png") && e.contains("near"), "{e}");
    }

    #[test]
    fn exr_depth_in_metres_nan_invalid() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let mut v = vec![1.25f32; 6 * 4];
        v[0] = f32::NAN;
        v[1] = f32::INFINITY;
        write_exr(&d.join("frame_0001.exr"), 6, 4, v);
        std::fs::write(d.join("intrinsics.txt"), "50 50 3 2").unwrap();
        let (video, cam, _) = load_depth_folder(&params(d)).unwrap();
        assert_eq!((cam.width, cam.height), (6, 4));
        let f = &video.frames[0].depth;
        assert_eq!((f[0], f[1]), (0.0, 0.0));
        assert!((f[2] - 1.25).abs() < 1e-6);
        // A frame of only NaN is an error naming it.
        write_exr(&d.join("frame_0002.exr"), 6, 4, vec![f32::NAN; 24]);
        let e = load_err(&params(d));
        assert!(
            e.contains("frame_0002.exr") && e.contains("no valid depth"),
            "{e}"
        );
    }

    #[test]
    fn error_cases_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        // Empty folder.
        let e = load_err(&params(d));
        assert!(e.contains("no depth frames"), "{e}");
        // Missing intrinsics.
        std::fs::create_dir(d.join("depth")).unwrap();
        write_png16(&d.join("depth/000000.png"), 8, 6, &box_frame(8, 6, 1000));
        let e = load_err(&params(d));
        assert!(e.contains("intrinsics"), "{e}");
        std::fs::write(d.join("intrinsics.txt"), "1 2 3").unwrap();
        let e = load_err(&params(d));
        assert!(e.contains("intrinsics.txt"), "{e}");
        std::fs::write(d.join("intrinsics.txt"), K3).unwrap();
        assert!(load_depth_folder(&params(d)).is_ok());
        // Frames of different sizes.
        write_png16(&d.join("depth/000001.png"), 9, 6, &box_frame(9, 6, 1000));
        let e = load_err(&params(d));
        assert!(e.contains("000001.png") && e.contains("9×6"), "{e}");
        // Corrupt file.
        std::fs::write(d.join("depth/000001.png"), b"\x89PNG\r\n\x1a\nbroken").unwrap();
        let e = load_err(&params(d));
        assert!(e.contains("000001.png"), "{e}");
        // All-zero frame.
        write_png16(&d.join("depth/000001.png"), 8, 6, &[0; 48]);
        let e = load_err(&params(d));
        assert!(
            e.contains("000001.png") && e.contains("no valid depth"),
            "{e}"
        );
        // 8-bit depth is refused.
        write_png8(&d.join("depth/000001.png"), 8, 6, &[3; 48]);
        let e = load_err(&params(d));
        assert!(e.contains("16-bit"), "{e}");
        // Mask of the wrong size.
        write_png16(&d.join("depth/000001.png"), 8, 6, &box_frame(8, 6, 900));
        std::fs::create_dir(d.join("mask")).unwrap();
        write_png8(&d.join("mask/000000.png"), 8, 6, &[1; 48]);
        write_png8(&d.join("mask/000001.png"), 4, 4, &[1; 16]);
        let e = load_err(&params(d));
        assert!(e.contains("mask") && e.contains("000001.png"), "{e}");
        // A folder that does not exist.
        assert!(load_depth_folder(&params(&d.join("nope"))).is_err());
    }

    #[test]
    fn absurd_intrinsics_are_rejected_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        write_png16(&d.join("depth_000000.png"), 8, 6, &box_frame(8, 6, 1000));
        // Finite but absurd: BackProject used to emit infinite positions from it ("extent inf", exit 0).
        std::fs::write(d.join("intrinsics.txt"), "443 0 1e300\n0 443 250\n0 0 1\n").unwrap();
        let e = load_err(&params(d));
        assert!(
            e.contains("intrinsics.txt") && e.contains("intrinsics: principal point"),
            "{e}"
        );
        std::fs::write(d.join("intrinsics.txt"), "1e300 0 4\n0 443 3\n0 0 1\n").unwrap();
        let e = load_err(&params(d));
        assert!(e.contains("focal lengths"), "{e}");
    }

    #[test]
    fn exr_header_size_is_checked_before_pixels() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("0001.exr");
        write_exr(&path, 4, 4, vec![1.0; 16]);
        let mut bytes = std::fs::read(&path).unwrap();
        // Patch the dataWindow box2i (xMin yMin xMax yMax) to claim 100000 × 100000 pixels.
        let at = bytes.windows(10).position(|w| w == b"dataWindow").unwrap();
        let v = at + b"dataWindow\0box2i\0".len() + 4;
        bytes[v + 8..v + 12].copy_from_slice(&99_999i32.to_le_bytes());
        bytes[v + 12..v + 16].copy_from_slice(&99_999i32.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let e = read_depth_exr(&path).unwrap_err().to_string();
        assert!(e.contains("0001.exr") && e.contains("100000×100000"), "{e}");
    }

    #[test]
    fn exr_range_error_gives_exr_advice() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        write_exr(&d.join("0001.exr"), 4, 4, vec![50.0; 16]);
        std::fs::write(d.join("intrinsics.txt"), K3).unwrap();
        let e = load_err(&params(d));
        assert!(e.contains("near") && !e.contains("depth_scale"), "{e}");
        write_png16(&d.join("0001.png"), 4, 4, &[50000; 16]);
        std::fs::remove_file(d.join("0001.exr")).unwrap();
        let e = load_err(&params(d));
        assert!(e.contains("depth_scale"), "{e}");
    }

    #[test]
    fn missing_masks_and_repeated_frame_numbers_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir(d.join("depth")).unwrap();
        std::fs::create_dir(d.join("mask")).unwrap();
        std::fs::write(d.join("intrinsics.txt"), K3).unwrap();
        for i in 0..3 {
            write_png16(
                &d.join(format!("depth/{i:04}.png")),
                8,
                6,
                &box_frame(8, 6, 1000),
            );
        }
        write_png8(&d.join("mask/0000.png"), 8, 6, &[255; 48]);
        write_png8(&d.join("mask/0002.png"), 8, 6, &[255; 48]);
        // Frame 1 has no mask: the old loader used every pixel of it silently.
        let e = load_err(&params(d));
        assert!(
            e.contains("0001.png") && e.contains("no mask") && e.contains("partial_masks"),
            "{e}"
        );
        let partial = DepthLoaderParams {
            partial_masks: true,
            ..params(d)
        };
        let (v, _, _) = load_depth_folder(&partial).unwrap();
        assert!(v.frames[0].mask.is_some() && v.frames[1].mask.is_none());
        write_png8(&d.join("mask/0001.png"), 8, 6, &[255; 48]);
        assert!(load_depth_folder(&params(d)).is_ok());
        // Two objects of one frame are united; the same mask under two spellings of its number is an error.
        write_png8(&d.join("mask/0001_arm.png"), 8, 6, &[255; 48]);
        assert!(load_depth_folder(&params(d)).is_ok());
        write_png8(&d.join("mask/1.png"), 8, 6, &[255; 48]);
        let e = load_err(&params(d));
        assert!(
            e.contains("0001.png") && e.contains("1.png") && e.contains("same frame"),
            "{e}"
        );
        std::fs::remove_file(d.join("mask/1.png")).unwrap();
        // Depth frames: `0001.png` and `1.png`, or `0001.png` and `0001.exr`.
        write_png16(&d.join("depth/1.png"), 8, 6, &box_frame(8, 6, 1000));
        let e = load_err(&params(d));
        assert!(
            e.contains("depth/0001.png") && e.contains("depth/1.png"),
            "{e}"
        );
        std::fs::remove_file(d.join("depth/1.png")).unwrap();
        write_exr(&d.join("depth/0001.exr"), 8, 6, vec![1.0; 48]);
        let e = load_err(&params(d));
        assert!(
            e.contains("0001.exr") && e.contains("same frame number"),
            "{e}"
        );
    }

    #[test]
    fn files_outside_the_folder_are_recorded() {
        let root = tempfile::tempdir().unwrap();
        let cap = root.path().join("capture");
        std::fs::create_dir_all(cap.join("depth")).unwrap();
        write_png16(&cap.join("depth/0000.png"), 8, 6, &box_frame(8, 6, 1000));
        // Intrinsics in the parent folder; no extrinsics anywhere.
        std::fs::write(root.path().join("intrinsics.txt"), K3).unwrap();
        let p = DepthLoaderParams {
            use_extrinsics: true,
            ..params(&cap)
        };
        let (_, _, files) = load_depth_folder(&p).unwrap();
        assert_eq!(files.intrinsics, root.path().join("intrinsics.txt"));
        for f in [
            root.path().join("intrinsics.txt"),
            cap.join("intrinsics.txt"),
            root.path().join("cam_to_world.txt"),
            root.path().join("extrinsics.txt"),
        ] {
            assert!(files.read.contains(&f), "{f:?} not in {:?}", files.read);
        }
        assert!(!files.read.contains(&cap.join("depth/0000.png")));
        // Depth frames named outside `path`, an intrinsics file named outside it.
        let other = root.path().join("other");
        std::fs::create_dir(&other).unwrap();
        write_png16(&other.join("0005.png"), 8, 6, &box_frame(8, 6, 1000));
        let p = DepthLoaderParams {
            depth_pattern: "../other/*.png".into(),
            intrinsics: "../intrinsics.txt".into(),
            ..params(&cap)
        };
        let (_, _, files) = load_depth_folder(&p).unwrap();
        assert!(
            files.read.contains(&cap.join("../other/0005.png")),
            "{:?}",
            files.read
        );
        assert!(
            files.read.contains(&cap.join("../intrinsics.txt")),
            "{:?}",
            files.read
        );
    }

    #[test]
    fn node_adapter_cooks() {
        let dir = tempfile::tempdir().unwrap();
        write_png16(&dir.path().join("depth_000000.png"), 4, 4, &[1000; 16]);
        std::fs::write(dir.path().join("intrinsics.txt"), K3).unwrap();
        let mut m = t4d_runtime::ParamMap::new();
        m.insert(
            "path".into(),
            t4d_runtime::ParamValue::Str(dir.path().to_string_lossy().into()),
        );
        let ctx = CookCtx::standalone("depth", m);
        assert!(DepthLoader.cook(&ctx, &Inputs::default()).is_ok());
    }

    use crate::test_data::shared;

    /// Back-project the valid (and, if present, masked) pixels of a frame: (count, robust extent = diagonal of
    /// the per-axis 2–98 % range, median depth). Raw bbox diagonals are dominated by a few mask-edge pixels
    /// that see the background.
    fn cloud_stats(cam: &Camera, f: &DepthFrame, use_mask: bool) -> (usize, f64, f64) {
        let mut pts = Vec::new();
        for (i, &d) in f.depth.iter().enumerate() {
            let inside = !use_mask || f.mask.as_ref().is_none_or(|m| m[i] != 0);
            if d > 0.0 && inside {
                let (u, v) = ((i as u32 % cam.width) as f64, (i as u32 / cam.width) as f64);
                pts.push(cam.back_project(u, v, d as f64));
            }
        }
        if pts.is_empty() {
            return (0, 0.0, 0.0);
        }
        let q = |k: usize, f: f64| {
            let mut c: Vec<f64> = pts.iter().map(|p: &V3| p[k]).collect();
            c.sort_by(f64::total_cmp);
            c[((c.len() - 1) as f64 * f) as usize]
        };
        let ext = V3::new(
            q(0, 0.98) - q(0, 0.02),
            q(1, 0.98) - q(1, 0.02),
            q(2, 0.98) - q(2, 0.02),
        );
        (pts.len(), ext.norm(), q(2, 0.5))
    }

    #[test]
    fn real_killingfusion_snoopy() {
        for set in ["A", "B", "C"] {
            let Some(dir) = shared(&format!("killingfusion-snoopy-{set}")) else {
                continue;
            };
            let (v, cam, files) = load_depth_folder(&params(&dir)).unwrap();
            assert_eq!(v.frames.len(), 2);
            assert_eq!(
                (cam.width, cam.height, cam.fx, cam.cx, cam.cy),
                (640, 480, 517.0, 320.0, 240.0)
            );
            assert!(files.intrinsics.ends_with("intrinsics_kinect1.txt"));
            for f in &v.frames {
                assert!(f.mask.is_some());
                let (n, ext, z) = cloud_stats(&cam, f, true);
                eprintln!("snoopy-{set}: {n} masked valid pixels, extent {ext:.3} m, median depth {z:.3} m");
                // A toy of tens of centimetres at about 1 m.
                assert!(n > 2000, "{n}");
                assert!(ext > 0.15 && ext < 0.8, "extent {ext}");
                assert!(z > 0.4 && z < 1.5, "depth {z}");
            }
        }
    }

    #[test]
    fn real_deepdeform() {
        if let Some(dir) = shared("deepdeform-seq258") {
            // Only frame 0 is annotated with a mask.
            assert!(load_depth_folder(&params(&dir))
                .unwrap_err()
                .to_string()
                .contains("partial_masks"));
            let p = DepthLoaderParams {
                partial_masks: true,
                ..params(&dir)
            };
            let (v, cam, files) = load_depth_folder(&p).unwrap();
            assert_eq!(v.frames.len(), 2);
            assert!((cam.fx - 575.548).abs() < 1e-3 && (cam.fy - 577.46).abs() < 1e-3);
            assert_eq!(files.masks[0].len(), 1);
            assert!(v.frames[0].mask.is_some() && v.frames[1].mask.is_none());
            let (n, ext, z) = cloud_stats(&cam, &v.frames[0], true);
            eprintln!(
                "seq258 shirt: {n} masked valid pixels, extent {ext:.3} m, median depth {z:.3} m"
            );
            assert!(n > 5000 && ext > 0.2 && ext < 2.0 && z > 0.3 && z < 3.0);
        }
        if let Some(dir) = shared("deepdeform-seq017") {
            let (v, cam, _) = load_depth_folder(&params(&dir)).unwrap();
            assert_eq!(v.frames.len(), 2);
            for f in &v.frames {
                let (n, ext, z) = cloud_stats(&cam, f, false);
                eprintln!("seq017: {n} valid pixels, extent {ext:.3} m, median depth {z:.3} m");
                assert!(n > 30_000 && ext > 0.3 && ext < 15.0 && z > 0.3 && z < 10.0);
            }
        }
        if let Some(dir) = shared("transfer4d-moose-demo") {
            let p = DepthLoaderParams {
                use_extrinsics: true,
                ..params(&dir)
            };
            let (v, cam, files) = load_depth_folder(&p).unwrap();
            assert_eq!((cam.width, cam.height), (512, 500));
            assert!(files.intrinsics.ends_with("cam1intr.txt"));
            assert!(files.extrinsics.as_ref().unwrap().ends_with("cam1extr.txt"));
            assert!((cam.fx - 443.677).abs() < 1e-3);
            let (n, ext, z) = cloud_stats(&cam, &v.frames[0], false);
            eprintln!("moose: {n} valid pixels, extent {ext:.3} m, median depth {z:.3} m");
            assert!(n > 1000 && z > 0.5 && z < 10.0);
        }
        if let Some(dir) = shared("deformingthings4d-example") {
            let (v, cam, _) = load_depth_folder(&params(&dir)).unwrap();
            assert_eq!(v.frames.len(), 5);
            assert_eq!((cam.width, cam.height), (600, 500));
            assert!((cam.fx - 519.934).abs() < 1e-2);
        }
    }

    /// Timing of a 120-frame 512×500 folder (run with `--ignored --nocapture`).
    #[test]
    #[ignore]
    fn bench_120_frames_512x500() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir(d.join("depth")).unwrap();
        (0..120u16).into_par_iter().for_each(|i| {
            // A smooth synthetic surface (compresses like a real render, not like noise).
            let data: Vec<u16> = (0..512 * 500u32)
                .map(|k| {
                    let (x, y) = ((k % 512) as f32, (k / 512) as f32);
                    let r = ((x - 256.0).powi(2) + (y - 250.0).powi(2)).sqrt();
                    if r < 180.0 {
                        1500 + (r * 2.0) as u16 + i
                    } else {
                        0
                    }
                })
                .collect();
            write_png16(&d.join(format!("depth/{i:04}.png")), 512, 500, &data);
        });
        std::fs::write(
            d.join("intrinsics.txt"),
            "443.677 0 256\n0 443.677 250\n0 0 1",
        )
        .unwrap();
        let t = std::time::Instant::now();
        let (v, _, _) = load_depth_folder(&params(d)).unwrap();
        let dt = t.elapsed().as_secs_f64();
        eprintln!("120 frames 512×500: {dt:.3} s");
        assert_eq!(v.frames.len(), 120);
        assert!(dt < 1.0, "{dt} s");
    }
}

//! `DepthLoader`: a folder of depth frames plus intrinsics → a [`DepthVideo`] (metres, 0 = invalid) and its
//! [`Camera`] — the input of Transfer4D (Maheshwari & Narain, §3: "a monocular depth video"; Eq. 1 back-projects
//! each pixel through the pinhole intrinsics K).
//!
//! The folder layouts it finds automatically (`depth_pattern`, `mask_pattern`, `intrinsics`, `extrinsics` =
//! "auto") and the file formats are those of [`capture_folder`](crate::capture_folder), which also writes them:
//! Transfer4D / DeepDeform / DeformingThings4D (`depth/*.png`, `mask/`, `intrinsics.txt`, `cam_to_world.txt`),
//! KillingFusion / TUM (`depth_%06d.png`, `omask_%06d.png`, `intrinsics_kinect1.txt`) and OpenEXR depth in metres.
//!
//! Explicit patterns are relative to `path`, with `*`/`?` wildcards and printf-style `%06d` standing for the
//! frame number. PNG depth is `raw · depth_scale` metres; depths outside `(near, far]` become 0. Masks are
//! stored as 255 (object) / 0. Frames are decoded in parallel (rayon).
//!
//! Two depth files with one frame number (`0001.png` and `1.png`, or `0001.png` and `0001.exr`) are an error, as
//! are two masks of one frame that differ only in how the number is written; masks of several objects of a frame
//! (`0001_shirt.png`, `0001_arm.png`) are united. When masks are found, a frame without one is an error unless
//! `partial_masks` is set. Intrinsics must be plausible (focal lengths and principal point within the ranges of
//! [`check_intrinsics`](crate::capture_folder::check_intrinsics)).

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::capture_folder::{
    find_camera_file, load_frame, mask_key, masks_for, same_key, EXTRINSICS_NAMES, INTRINSICS_NAMES,
};
use crate::types::{Camera, DepthFrame, DepthVideo, M4};

// The folder formats live in `capture_folder`; their paths under `depth_loader` stay.
pub use crate::capture_folder::{
    find_depth_files, find_mask_files, frame_number, glob_match, list_pattern, parse_extrinsics,
    parse_intrinsics, read_depth_exr, read_depth_png, read_mask_png, read_numbers,
    MAX_FRAME_PIXELS,
};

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
/// Whether `file` lies inside `dir` by name (no `..` after the prefix): files outside are not covered by the
/// `path` folder's hash.
fn inside(dir: &Path, file: &Path) -> bool {
    file.strip_prefix(dir).is_ok_and(|rel| {
        rel.components()
            .all(|c| matches!(c, std::path::Component::Normal(_)))
    })
}

/// The camera file that param `param` names (relative to `dir`), pushed on `read`; an error when it is missing.
fn named_file(
    dir: &Path,
    name: &str,
    param: &str,
    read: &mut Vec<PathBuf>,
) -> Result<PathBuf, NodeError> {
    let f = dir.join(name);
    read.push(f.clone());
    if !f.is_file() {
        return Err(NodeError::io(
            &f,
            format!("{param} file not found (param `{param}`)"),
        ));
    }
    Ok(f)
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
    let intrinsics = if p.intrinsics == "auto" {
        find_camera_file(dir, &INTRINSICS_NAMES, &depth[0], &mut read)?.ok_or_else(|| {
            NodeError::io(
                dir,
                "no intrinsics file found (tried intrinsics.txt, cam_intr.txt, *intr*.txt here and \
                 in the parent folder); set `intrinsics`",
            )
        })?
    } else {
        named_file(dir, &p.intrinsics, "intrinsics", &mut read)?
    };
    let extrinsics = if !p.use_extrinsics {
        None
    } else if p.extrinsics == "auto" {
        find_camera_file(dir, &EXTRINSICS_NAMES, &depth[0], &mut read)?
    } else {
        Some(named_file(dir, &p.extrinsics, "extrinsics", &mut read)?)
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
mod tests;

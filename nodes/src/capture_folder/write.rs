//! Writing a depth video as a capture folder in the Transfer4D layout (the layout's names are in
//! [`layout`](super::layout), the camera files' text in [`camera`](super::camera)).

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use super::camera::{cam_to_world_text, check_camera, intrinsics_text};
use super::layout::{
    frame_file_name, written_frame, CAM_TO_WORLD_FILE, DEPTH_DIR, INTRINSICS_FILE, MASK_DIR,
};
use crate::types::DepthVideo;

/// Quantise a depth in metres to 16-bit millimetres (0 = no measurement or out of range).
pub fn quantize_mm(z: f64) -> u16 {
    let mm = (z * 1000.0).round();
    if mm >= 1.0 && mm <= u16::MAX as f64 {
        mm as u16
    } else {
        0
    }
}

fn encode_png(w: u32, h: u32, depth16: bool, data: &[u8]) -> Result<Vec<u8>, png::EncodingError> {
    let mut buf = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut buf, w, h);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(if depth16 {
            png::BitDepth::Sixteen
        } else {
            png::BitDepth::Eight
        });
        enc.set_compression(png::Compression::Fast);
        let mut wr = enc.write_header()?;
        wr.write_image_data(data)?;
        wr.finish()?;
    }
    Ok(buf)
}

/// Write `bytes` to `path` atomically: (path, content digest).
fn write_file(path: PathBuf, bytes: &[u8]) -> Result<(PathBuf, String), NodeError> {
    write_atomic(&path, bytes).map_err(|e| NodeError::io(&path, e))?;
    let digest = t4d_runtime::Digest::of(bytes).hex();
    Ok((path, digest))
}

/// Write a grayscale PNG (16-bit big-endian samples if `depth16`, else 8-bit) atomically: (path, content digest).
fn write_png(
    path: PathBuf,
    w: u32,
    h: u32,
    depth16: bool,
    data: &[u8],
) -> Result<(PathBuf, String), NodeError> {
    let png = encode_png(w, h, depth16, data)
        .map_err(|e| NodeError::Other(format!("PNG encoding: {e}")))?;
    write_file(path, &png)
}

/// Write a depth video as a folder in the Transfer4D layout: `depth/000000.png`… (16-bit grayscale, mm),
/// `mask/000000.png`… (8-bit 0/255, when the frame has a mask), `intrinsics.txt` (3×3 K, one row per line) and
/// `cam_to_world.txt` (4×4). Every file is written atomically; stale `NNNNNN.png` frames beyond the video's
/// length (from an earlier, longer render into the same folder) are removed. Returns (path, content) digests.
pub fn write_transfer4d_folder(
    dir: &Path,
    video: &DepthVideo,
) -> Result<Vec<(PathBuf, String)>, NodeError> {
    let cam = &video.camera;
    check_camera(cam)?;
    let (w, h) = (cam.width, cam.height);
    let per_frame: Vec<Vec<(PathBuf, String)>> = video
        .frames
        .par_iter()
        .enumerate()
        .map(|(f, fr)| {
            let mut out = Vec::new();
            if fr.depth.len() != cam.pixels() {
                return Err(NodeError::invalid(format!(
                    "frame {f} has {} depth values for a {w}×{h} image",
                    fr.depth.len()
                )));
            }
            let bytes: Vec<u8> = fr
                .depth
                .iter()
                .flat_map(|d| quantize_mm(*d as f64).to_be_bytes())
                .collect();
            let path = dir.join(DEPTH_DIR).join(frame_file_name(f));
            out.push(write_png(path, w, h, true, &bytes)?);
            if let Some(m) = &fr.mask {
                let bytes: Vec<u8> = m.iter().map(|&v| if v != 0 { 255 } else { 0 }).collect();
                let path = dir.join(MASK_DIR).join(frame_file_name(f));
                out.push(write_png(path, w, h, false, &bytes)?);
            }
            Ok(out)
        })
        .collect::<Result<_, _>>()?;
    let mut files: Vec<(PathBuf, String)> = per_frame.into_iter().flatten().collect();
    let texts = [
        (INTRINSICS_FILE, intrinsics_text(cam)),
        (CAM_TO_WORLD_FILE, cam_to_world_text(cam)),
    ];
    for (name, text) in texts {
        files.push(write_file(dir.join(name), text.as_bytes())?);
    }
    for sub in [DEPTH_DIR, MASK_DIR] {
        let Ok(entries) = std::fs::read_dir(dir.join(sub)) else {
            continue;
        };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let stale = written_frame(&name).is_some_and(|i| i >= video.frames.len());
            if stale {
                std::fs::remove_file(e.path()).map_err(|err| NodeError::io(e.path(), err))?;
            }
        }
    }
    Ok(files)
}

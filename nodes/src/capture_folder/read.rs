//! Reading the frames of a capture folder: 16-bit depth PNGs (raw units), OpenEXR float depth (metres), mask PNGs
//! (255 where any colour channel is set), and one frame in metres with its masks united.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use t4d_runtime::prelude::*;

use crate::types::DepthFrame;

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
pub(crate) fn load_frame(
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

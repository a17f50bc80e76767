//! The camera files of a capture folder: intrinsics (3×3 K, 4×4 or 3×4 with K upper-left, or `fx fy cx cy`) and
//! extrinsics (4×4 camera-to-world, row-major) as text, read and written, and the plausibility checks every camera
//! passes (a camera read from a folder, rendered or written).

use std::path::Path;

use t4d_runtime::prelude::*;

use super::read::MAX_FRAME_PIXELS;
use crate::types::{Camera, M3, M4};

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
    check_intrinsics(fx, fy, cx, cy)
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
/// Check intrinsics: positive size and finite positive focal lengths.
pub fn check_camera(cam: &Camera) -> Result<(), NodeError> {
    if cam.width == 0 || cam.height == 0 {
        return Err(NodeError::invalid(format!(
            "image size {}×{} is empty",
            cam.width, cam.height
        )));
    }
    if cam.pixels() > MAX_FRAME_PIXELS {
        return Err(NodeError::invalid(format!(
            "image size {}×{} is too large",
            cam.width, cam.height
        )));
    }
    check_intrinsics(cam.fx, cam.fy, cam.cx, cam.cy).map_err(|e| NodeError::invalid(e.to_string()))
}

/// Largest principal-point coordinate (px) of a plausible camera.
pub const MAX_PRINCIPAL_POINT: f64 = 1e7;
/// Range of plausible focal lengths (px).
pub const FOCAL_RANGE: (f64, f64) = (1e-6, 1e9);

/// Implausible pinhole intrinsics ([`check_intrinsics`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum IntrinsicsError {
    #[error(
        "focal lengths fx {} fy {} must be finite and in [{:e}, {:e}] px",
        intrinsic(*fx),
        intrinsic(*fy),
        FOCAL_RANGE.0,
        FOCAL_RANGE.1
    )]
    Focal { fx: f64, fy: f64 },
    #[error(
        "principal point ({}, {}) must be finite and within ±{MAX_PRINCIPAL_POINT:e} px",
        intrinsic(*cx),
        intrinsic(*cy)
    )]
    PrincipalPoint { cx: f64, cy: f64 },
}

/// An intrinsic for a message: huge values in scientific notation (1e300 would print 301 digits).
fn intrinsic(x: f64) -> String {
    if x.abs() < 1e7 {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// Whether pinhole intrinsics are finite and plausible: focal lengths in [`FOCAL_RANGE`], principal point within
/// ±[`MAX_PRINCIPAL_POINT`]. Absurd but finite values (a principal point of 1e300) would back-project to infinite
/// points.
pub fn check_intrinsics(fx: f64, fy: f64, cx: f64, cy: f64) -> Result<(), IntrinsicsError> {
    let (lo, hi) = FOCAL_RANGE;
    if !(fx >= lo && fx <= hi && fy >= lo && fy <= hi) {
        return Err(IntrinsicsError::Focal { fx, fy });
    }
    if !(cx.abs() <= MAX_PRINCIPAL_POINT && cy.abs() <= MAX_PRINCIPAL_POINT) {
        return Err(IntrinsicsError::PrincipalPoint { cx, cy });
    }
    Ok(())
}

/// `rows`×`cols` numbers, one row per line, each as `{:.17e}` (enough digits for every f64 to read back exactly).
fn matrix_text(rows: usize, cols: usize, at: impl Fn(usize, usize) -> f64) -> String {
    let mut s = String::new();
    for r in 0..rows {
        let row: Vec<String> = (0..cols).map(|c| format!("{:.17e}", at(r, c))).collect();
        s.push_str(&row.join(" "));
        s.push('\n');
    }
    s
}

/// The intrinsics text the writer writes: 3×3 K, one row per line.
pub fn intrinsics_text(cam: &Camera) -> String {
    let k = M3::new(cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0);
    matrix_text(3, 3, |r, c| k[(r, c)])
}

/// The camera-to-world text the writer writes: the 4×4 matrix, one row per line.
pub fn cam_to_world_text(cam: &Camera) -> String {
    matrix_text(4, 4, |r, c| cam.cam_to_world[(r, c)])
}

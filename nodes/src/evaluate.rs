//! Evaluation of a motion transfer against ground truth: the protocol of Transfer4D's Table 1 (Maheshwari &
//! Narain, supplement "Metrics").
//!
//! The evaluation is a *self-transfer*: the target mesh is the complete source model at frame 0, so the
//! retargeted animation can be compared vertex by vertex with the model's true motion.
//!
//! - Scale: both prediction and truth are scaled by `s = 2 / diag(truth frame 0)` (bounding-box diagonal 2).
//! - PJE (proportion of joints embedded) = embedded joints / joints of the motion skeleton (`Rig::embedded`).
//! - RE (reconstruction error) = `sqrt((1/TN) Σ_t Σ_v ‖GT_v(t) − RM_v(t)‖²)` over the compared frames and all
//!   vertices.
//! - LPE (local pose error) = RE after a per-frame Procrustes alignment of the prediction to the truth. The
//!   supplement names Procrustes without detail; we follow the usual Procrustes analysis (as in PA-MPJPE): a
//!   similarity (rotation via [`geom::kabsch`], translation, and the optimal uniform scale of Umeyama 1991)
//!   per frame; `procrustes_scale = false` gives the rigid variant.
//! - Frames: when both sequences have an fps and they differ, the truth is resampled at the animation's frame
//!   times by linear interpolation between its frames; animation frames past the end of the truth are dropped.
//!   With equal (or unknown) fps the first `min(len)` frames are compared index by index.
//! - Floors (issue 12): `re_static` and `lpe_static` are RE and LPE of a result that never moves, the target
//!   frozen in the truth's frame-0 pose (prediction = truth frame 0 for every compared frame, same frame
//!   pairing and scale). `re_ratio = re / re_static` and `lpe_ratio = lpe / lpe_static` say how much of the
//!   motion a transfer explains (1 = no better than standing still). When a floor is 0 (the truth never
//!   moves; at most [`ZERO_FLOOR`], which absorbs round-off) the ratio is undefined and left out of the
//!   metrics and the JSON report (never NaN / ∞).
//! - Distortion (issue 12): the edge strain of [`crate::distortion`], per frame the 99th percentile of
//!   `|ℓ_t/ℓ_0 − 1|` over the welded edges, for the animation (`anim.vertices` over `anim.rig.mesh`'s
//!   triangles, all its frames) and, as a reference, for the truth (all its frames; its own triangles, or the
//!   rig mesh's when it has none and the vertex counts match). Left out when there are no edges.
//!
//! The `Evaluate` node writes a JSON report and a PNG plot of the per-frame RE and LPE (drawn here: axes,
//! grid, two polylines, a legend, and small digit glyphs for the axis labels).

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::distortion::{self, StrainSummary};
use crate::geom;
use crate::types::{Animation, MeshSequence, Metrics, MotionSkeleton, Rig, V3};

/// Result of [`evaluate`]; distances in the normalised scale (truth frame 0 has bbox diagonal 2).
#[derive(Clone, Debug, PartialEq)]
pub struct EvalReport {
    pub pje: f64,
    pub re: f64,
    pub lpe: f64,
    pub frames: usize,
    pub joints_source: usize,
    pub joints_embedded: usize,
    pub per_frame_re: Vec<f64>,
    pub per_frame_lpe: Vec<f64>,
    /// RE and LPE of the target frozen in the truth's frame-0 pose (module docs).
    pub re_static: f64,
    pub lpe_static: f64,
    pub per_frame_re_static: Vec<f64>,
    pub per_frame_lpe_static: Vec<f64>,
    /// `re / re_static`, `lpe / lpe_static`; `None` when the floor is 0 (undefined ratio).
    pub re_ratio: Option<f64>,
    pub lpe_ratio: Option<f64>,
    /// Edge strain of the animation (`None` without edges).
    pub strain: Option<StrainSummary>,
    /// Edge strain of the truth, for reference (`None` without edges).
    pub truth_strain: Option<StrainSummary>,
}

/// A floor at most this (normalised units: truth frame 0 has bbox diagonal 2) counts as zero: a truth that
/// never moves still leaves ~1e-16 of round-off in the Procrustes alignment, and a ratio over that is noise.
pub const ZERO_FLOOR: f64 = 1e-12;

/// `num / den`, or `None` when the floor `den` is (numerically) zero and the ratio undefined.
fn ratio(num: f64, den: f64) -> Option<f64> {
    let r = num / den;
    (den > ZERO_FLOOR && r.is_finite()).then_some(r)
}

/// RMS distance after aligning `pred` to `truth` by a similarity (`with_scale`) or rigid transform.
pub fn procrustes_rms(pred: &[V3], truth: &[V3], with_scale: bool) -> f64 {
    let n = pred.len().min(truth.len());
    if n == 0 {
        return 0.0;
    }
    let (pred, truth) = (&pred[..n], &truth[..n]);
    // Non-finite (or overflowing) points have no alignment: their error is undefined.
    let Some(fit) = geom::kabsch(pred, truth, None) else {
        return f64::NAN;
    };
    let r = fit.rotation;
    let cp = pred.iter().sum::<V3>() / n as f64;
    let ct = truth.iter().sum::<V3>() / n as f64;
    let rotated: Vec<V3> = pred.iter().map(|p| r * (p - cp)).collect();
    let c = if with_scale {
        let num: f64 = rotated
            .iter()
            .zip(truth)
            .map(|(q, t)| q.dot(&(t - ct)))
            .sum();
        let den: f64 = rotated.iter().map(|q| q.norm_squared()).sum();
        if den > 0.0 && num > 0.0 {
            num / den
        } else {
            1.0
        }
    } else {
        1.0
    };
    let aligned: Vec<V3> = rotated.iter().map(|q| q * c + ct).collect();
    geom::rms(&aligned, truth)
}

/// The truth frames to compare with each animation frame: (index pairs with interpolation weight).
/// Returns, per compared frame k, `(i0, i1, w)` so that truth(k) = (1−w)·truth[i0] + w·truth[i1].
fn frame_pairs(
    n_anim: usize,
    fps_anim: f64,
    n_truth: usize,
    fps_truth: f64,
) -> Vec<(usize, usize, f64)> {
    let resample = fps_anim > 0.0
        && fps_truth > 0.0
        && ((fps_anim - fps_truth).abs() > 1e-9 * fps_anim.max(fps_truth));
    if !resample {
        return (0..n_anim.min(n_truth)).map(|k| (k, k, 0.0)).collect();
    }
    let mut out = Vec::new();
    for k in 0..n_anim {
        let u = k as f64 * fps_truth / fps_anim;
        let i0 = u.floor() as usize;
        if i0 >= n_truth {
            break;
        }
        let w = u - i0 as f64;
        if i0 + 1 >= n_truth {
            if w > 1e-9 {
                break;
            }
            out.push((i0, i0, 0.0));
        } else {
            out.push((i0, i0 + 1, w));
        }
    }
    out
}

/// The paper's Table 1 metrics of a self-transfer (module docs).
pub fn evaluate(
    anim: &Animation,
    truth: &MeshSequence,
    skel: &MotionSkeleton,
    procrustes_scale: bool,
) -> Result<EvalReport, NodeError> {
    let nv = check_sequences(anim, truth, skel)?;
    let diag = geom::bbox_diagonal(&truth.frames[0]);
    if !(diag.is_finite() && diag > 0.0) {
        return Err(NodeError::invalid(format!(
            "truth frame 0 has a degenerate bounding box (diagonal {diag})"
        )));
    }
    let s = 2.0 / diag;
    let pairs = frame_pairs(anim.vertices.len(), anim.fps, truth.frames.len(), truth.fps);
    if pairs.is_empty() {
        return Err(NodeError::invalid("no frames to compare"));
    }
    let per = frame_errors(anim, truth, &pairs, s, procrustes_scale)?;
    let mean_sq = |i: usize| -> f64 {
        (per.iter().map(|p| p[i].powi(2)).sum::<f64>() / per.len() as f64).sqrt()
    };
    let column = |i: usize| -> Vec<f64> { per.iter().map(|p| p[i]).collect() };
    let (re, lpe, re_static, lpe_static) = (mean_sq(0), mean_sq(1), mean_sq(2), mean_sq(3));
    let (strain, truth_strain) = strains(anim, truth, nv)?;
    let joints_embedded = embedded_joints(&anim.rig);
    let joints_source = skel.joints.len();
    Ok(EvalReport {
        pje: joints_embedded as f64 / joints_source as f64,
        re,
        lpe,
        frames: per.len(),
        joints_source,
        joints_embedded,
        per_frame_re: column(0),
        per_frame_lpe: column(1),
        re_static,
        lpe_static,
        per_frame_re_static: column(2),
        per_frame_lpe_static: column(3),
        re_ratio: ratio(re, re_static),
        lpe_ratio: ratio(lpe, lpe_static),
        strain,
        truth_strain,
    })
}

/// Check that the animation, the truth and the skeleton are not empty and that every frame has the truth's
/// vertex count, which is returned.
fn check_sequences(
    anim: &Animation,
    truth: &MeshSequence,
    skel: &MotionSkeleton,
) -> Result<usize, NodeError> {
    if anim.vertices.is_empty() {
        return Err(NodeError::invalid("animation has no frames"));
    }
    if truth.frames.is_empty() {
        return Err(NodeError::invalid("truth has no frames"));
    }
    if skel.joints.is_empty() {
        return Err(NodeError::invalid("skeleton has no joints"));
    }
    let nv = truth.frames[0].len();
    if nv == 0 {
        return Err(NodeError::invalid("truth has no vertices"));
    }
    for (t, f) in truth.frames.iter().enumerate() {
        if f.len() != nv {
            return Err(NodeError::invalid(format!(
                "truth frame {t} has {} vertices, frame 0 has {nv}",
                f.len()
            )));
        }
    }
    for (t, f) in anim.vertices.iter().enumerate() {
        if f.len() != nv {
            return Err(NodeError::invalid(format!(
                "vertex count mismatch: animation frame {t} has {} vertices, truth has {nv}",
                f.len()
            )));
        }
    }
    Ok(nv)
}

/// Per compared frame (`pairs` of [`frame_pairs`]), scaled by `s`: (RE, LPE) of the animation, then of the
/// frozen frame-0 pose (the floors); an error when any is not finite.
fn frame_errors(
    anim: &Animation,
    truth: &MeshSequence,
    pairs: &[(usize, usize, f64)],
    s: f64,
    procrustes_scale: bool,
) -> Result<Vec<[f64; 4]>, NodeError> {
    let frozen = &truth.frames[0];
    let per: Vec<[f64; 4]> = pairs
        .par_iter()
        .enumerate()
        .map(|(k, &(i0, i1, w))| {
            let gt: Vec<V3> = truth.frames[i0]
                .iter()
                .zip(&truth.frames[i1])
                .map(|(a, b)| a * (1.0 - w) + b * w)
                .collect();
            let pred = &anim.vertices[k];
            [
                s * geom::rms(pred, &gt),
                s * procrustes_rms(pred, &gt, procrustes_scale),
                s * geom::rms(frozen, &gt),
                s * procrustes_rms(frozen, &gt, procrustes_scale),
            ]
        })
        .collect();
    if let Some(k) = per
        .iter()
        .position(|p| !p[2].is_finite() || !p[3].is_finite())
    {
        return Err(NodeError::invalid(format!(
            "truth frame {k} (as compared) has non-finite vertices"
        )));
    }
    if let Some(k) = per
        .iter()
        .position(|p| !p[0].is_finite() || !p[1].is_finite())
    {
        return Err(NodeError::invalid(format!(
            "animation frame {k} has non-finite vertices"
        )));
    }
    Ok(per)
}

/// The edge strain of the animation and of the truth.
type Strains = (Option<StrainSummary>, Option<StrainSummary>);

/// Edge strain of the animation and of the truth (module docs); the truth uses its own triangles, or the rig
/// mesh's when it has none and the vertex counts match (`nv`).
fn strains(anim: &Animation, truth: &MeshSequence, nv: usize) -> Result<Strains, NodeError> {
    let strain = distortion::sequence_strain(
        &anim.vertices,
        &anim.rig.mesh.triangles,
        distortion::WELD_TOL,
    )
    .map_err(|e| NodeError::invalid(format!("strain of the animation's rig mesh: {e}")))?;
    let truth_triangles = if !truth.mesh.triangles.is_empty() {
        &truth.mesh.triangles
    } else if anim.rig.mesh.positions.len() == nv {
        &anim.rig.mesh.triangles
    } else {
        &truth.mesh.triangles
    };
    let truth_strain =
        distortion::sequence_strain(&truth.frames, truth_triangles, distortion::WELD_TOL)
            .map_err(|e| NodeError::invalid(format!("strain of the truth: {e}")))?;
    Ok((strain, truth_strain))
}

/// PJE's numerator: the rig's embedded joints (its distinct source joints when it does not say).
fn embedded_joints(rig: &Rig) -> usize {
    if rig.embedded.is_empty() {
        let mut s: Vec<u32> = rig.source_joint.clone();
        s.sort_unstable();
        s.dedup();
        s.len()
    } else {
        rig.embedded.iter().filter(|e| **e).count()
    }
}

impl EvalReport {
    pub fn metrics(&self) -> Metrics {
        let mut m = Metrics::default();
        for (k, v) in [
            ("pje", self.pje),
            ("re", self.re),
            ("lpe", self.lpe),
            ("frames", self.frames as f64),
            ("joints_source", self.joints_source as f64),
            ("joints_embedded", self.joints_embedded as f64),
            ("re_static", self.re_static),
            ("lpe_static", self.lpe_static),
        ] {
            m.values.insert(k.to_string(), v);
        }
        for (k, v) in [("re_ratio", self.re_ratio), ("lpe_ratio", self.lpe_ratio)] {
            if let Some(v) = v {
                m.values.insert(k.to_string(), v);
            }
        }
        m.series.insert("re".into(), self.per_frame_re.clone());
        m.series.insert("lpe".into(), self.per_frame_lpe.clone());
        m.series
            .insert("re_static".into(), self.per_frame_re_static.clone());
        m.series
            .insert("lpe_static".into(), self.per_frame_lpe_static.clone());
        if let Some(st) = &self.strain {
            st.insert_into(&mut m, "");
        }
        if let Some(st) = &self.truth_strain {
            st.insert_into(&mut m, "truth_");
        }
        m
    }

    pub fn to_json(&self) -> serde_json::Value {
        let per_frame: Vec<serde_json::Value> = (0..self.per_frame_re.len())
            .map(|k| {
                let at = |v: &[f64]| v.get(k).copied();
                serde_json::json!({
                    "re": at(&self.per_frame_re),
                    "lpe": at(&self.per_frame_lpe),
                    "re_static": at(&self.per_frame_re_static),
                    "lpe_static": at(&self.per_frame_lpe_static),
                })
            })
            .collect();
        let mut obj = serde_json::Map::new();
        for (k, v) in [
            ("pje", self.pje.into()),
            ("re", self.re.into()),
            ("lpe", self.lpe.into()),
            ("frames", self.frames.into()),
            ("joints_source", self.joints_source.into()),
            ("joints_embedded", self.joints_embedded.into()),
            ("re_static", self.re_static.into()),
            ("lpe_static", self.lpe_static.into()),
        ] {
            obj.insert(k.to_string(), v);
        }
        for (k, v) in [("re_ratio", self.re_ratio), ("lpe_ratio", self.lpe_ratio)] {
            if let Some(v) = v {
                obj.insert(k.to_string(), v.into());
            }
        }
        if let Some(st) = &self.strain {
            st.insert_json(&mut obj, "");
        }
        if let Some(st) = &self.truth_strain {
            st.insert_json(&mut obj, "truth_");
        }
        obj.insert("per_frame".into(), per_frame.into());
        serde_json::Value::Object(obj)
    }
}

// ---------------------------------------------------------------------------------------------------------
// Plot.

const RE_COLOR: [u8; 3] = [214, 39, 40];
const LPE_COLOR: [u8; 3] = [31, 119, 180];

/// 3×5 glyphs (rows top to bottom, 3 bits each, MSB = left column).
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        'E' => [7, 4, 7, 4, 7],
        'R' => [6, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'P' => [6, 5, 6, 4, 4],
        _ => return None,
    })
}

/// A small RGB raster for the plots (white background): rectangles, lines and 3×5-pixel digit/label text.
/// Also used by `t4d-graph suite`'s bar charts.
pub struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    pub fn new(w: usize, h: usize) -> Self {
        Canvas {
            w,
            h,
            px: vec![255; w * h * 3],
        }
    }
    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = (y as usize * self.w + x as usize) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }
    pub fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
        for y in y0..=y1 {
            for x in x0..=x1 {
                self.set(x, y, c);
            }
        }
    }
    fn line(&mut self, a: (f64, f64), b: (f64, f64), c: [u8; 3], thick: i64) {
        let steps = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as usize;
        for i in 0..=steps {
            let t = i as f64 / steps as f64;
            let x = (a.0 + (b.0 - a.0) * t).round() as i64;
            let y = (a.1 + (b.1 - a.1) * t).round() as i64;
            for dy in 0..thick {
                for dx in 0..thick {
                    self.set(x + dx - thick / 2, y + dy - thick / 2, c);
                }
            }
        }
    }
    /// Text with glyph scale `k`; returns its width.
    pub fn text(&mut self, x: i64, y: i64, s: &str, k: i64, c: [u8; 3]) -> i64 {
        let mut cx = x;
        for ch in s.chars() {
            if let Some(g) = glyph(ch) {
                for (row, bits) in g.iter().enumerate() {
                    for col in 0..3 {
                        if bits & (4 >> col) != 0 {
                            let (px, py) = (cx + col * k, y + row as i64 * k);
                            self.rect(px, py, px + k - 1, py + k - 1, c);
                        }
                    }
                }
            }
            cx += 4 * k;
        }
        cx - x
    }
    /// The raster as an 8-bit RGB PNG.
    pub fn png(&self) -> Result<Vec<u8>, NodeError> {
        let mut buf = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut buf, self.w as u32, self.h as u32);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let err = |e: png::EncodingError| NodeError::Other(format!("PNG encoding: {e}"));
            let mut writer = enc.write_header().map_err(err)?;
            writer.write_image_data(&self.px).map_err(err)?;
            writer.finish().map_err(err)?;
        }
        Ok(buf)
    }
}

fn text_width(s: &str, k: i64) -> i64 {
    s.chars().count() as i64 * 4 * k - k
}

/// Short label of an axis value (≤ 3 significant digits, `E` notation for very small or large values).
fn label(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if (0.01..10000.0).contains(&a) {
        let decimals = (2 - a.log10().floor() as i64).clamp(0, 4) as usize;
        let s = format!("{v:.decimals$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    } else {
        format!("{v:.1E}")
    }
}

/// The smallest of 1, 2, 5 × 10^k that is ≥ `m`.
fn nice_ceil(m: f64) -> f64 {
    if !(m.is_finite() && m > 0.0) {
        return 1.0;
    }
    let p = 10f64.powf(m.log10().floor());
    for f in [1.0, 2.0, 5.0, 10.0] {
        if f * p >= m * (1.0 - 1e-12) {
            return f * p;
        }
    }
    10.0 * p
}

/// PNG (RGB8) of the per-frame RE and LPE curves.
pub fn plot_png(re: &[f64], lpe: &[f64], width: u32, height: u32) -> Result<Vec<u8>, NodeError> {
    let (w, h) = (width as usize, height as usize);
    let mut cv = Canvas::new(w, h);
    let k = 2; // glyph scale
    let (left, right, top, bottom) = (64i64, 16i64, 16i64, 36i64);
    let (x0, x1, y0, y1) = (left, w as i64 - right, top, h as i64 - bottom);
    let ymax = nice_ceil(
        re.iter()
            .chain(lpe)
            .copied()
            .filter(|v| v.is_finite())
            .fold(0.0, f64::max),
    );
    let n = re.len().max(lpe.len());
    let xmax = n.saturating_sub(1).max(1) as f64;
    let px = |i: f64| x0 as f64 + (x1 - x0) as f64 * i / xmax;
    let py = |v: f64| y1 as f64 - (y1 - y0) as f64 * (v / ymax).clamp(0.0, 1.05);
    let grey = [225, 225, 225];
    let black = [0, 0, 0];
    // Grid and y labels.
    for i in 0..=4 {
        let v = ymax * i as f64 / 4.0;
        let y = py(v).round() as i64;
        cv.line((x0 as f64, y as f64), (x1 as f64, y as f64), grey, 1);
        cv.line(((x0 - 4) as f64, y as f64), (x0 as f64, y as f64), black, 1);
        if i % 2 == 0 {
            let s = label(v);
            cv.text(x0 - 8 - text_width(&s, k), y - 5, &s, k, black);
        }
    }
    // x ticks and labels: first, middle, last frame.
    let last = n.saturating_sub(1);
    let mut ticks = vec![0, last / 2, last];
    ticks.dedup();
    for t in ticks {
        let x = px(t as f64).round() as i64;
        cv.line((x as f64, y1 as f64), (x as f64, (y1 + 4) as f64), black, 1);
        let s = label(t as f64);
        cv.text(x - text_width(&s, k) / 2, y1 + 10, &s, k, black);
    }
    // Axes.
    cv.line((x0 as f64, y0 as f64), (x0 as f64, y1 as f64), black, 1);
    cv.line((x0 as f64, y1 as f64), (x1 as f64, y1 as f64), black, 1);
    // Curves.
    for (series, color) in [(re, RE_COLOR), (lpe, LPE_COLOR)] {
        let pts: Vec<(f64, f64)> = series
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .map(|(i, v)| (px(i as f64), py(*v)))
            .collect();
        if pts.len() == 1 {
            let (x, y) = (pts[0].0.round() as i64, pts[0].1.round() as i64);
            cv.rect(x - 2, y - 2, x + 2, y + 2, color);
        }
        for p in pts.windows(2) {
            cv.line(p[0], p[1], color, 2);
        }
    }
    // Legend box (top right).
    let (lw, lh) = (4 + 24 + 6 + text_width("LPE", k) + 6, 2 * 16 + 8);
    let (bx1, by0) = (x1 - 6, y0 + 6);
    let bx0 = bx1 - lw;
    cv.rect(bx0, by0, bx1, by0 + lh, [255, 255, 255]);
    for (x, y) in [(bx0, by0), (bx1, by0)] {
        cv.line((x as f64, y as f64), (x as f64, (y + lh) as f64), black, 1);
    }
    for y in [by0, by0 + lh] {
        cv.line((bx0 as f64, y as f64), (bx1 as f64, y as f64), black, 1);
    }
    for (row, (name, color)) in [("RE", RE_COLOR), ("LPE", LPE_COLOR)].iter().enumerate() {
        let cy = by0 + 12 + row as i64 * 16;
        cv.line(
            ((bx0 + 4) as f64, cy as f64),
            ((bx0 + 28) as f64, cy as f64),
            *color,
            3,
        );
        cv.text(bx0 + 34, cy - 5, name, k, black);
    }
    cv.png()
}

/// The plot's path beside the JSON: same stem, `.png` (`.plot.png` if the report itself is a `.png`).
pub fn plot_path(out: &Path) -> PathBuf {
    if out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        out.with_extension("plot.png")
    } else {
        out.with_extension("png")
    }
}

t4d_runtime::params! {
    /// Parameters of [`Evaluate`].
    pub struct EvaluateParams {
        out: PathBuf = "out/eval.json".into(), "JSON report to write (the per-frame plot goes beside it, same stem, .png)", output_file();
        procrustes_scale: bool = true, "LPE: align each frame by a similarity (rotation, translation, uniform scale); false = rigid only";
        plot_width: u32 = 640, "width of the PNG plot", range(160.0, 4096.0), unit("px");
        plot_height: u32 = 360, "height of the PNG plot", range(120.0, 4096.0), unit("px");
    }
}

/// PJE, RE and LPE of a self-transfer (paper Table 1), floors, ratios and strain, with a JSON report and a PNG
/// plot.
pub struct Evaluate;

impl Node for Evaluate {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "Evaluate",
            2,
            "Evaluation",
            "PJE, RE and LPE (Transfer4D Table 1) of a retargeted self-transfer against the true motion, their frozen-pose floors and ratios, and the edge strain of animation and truth; writes a JSON report and a PNG plot.",
        )
        .input("animation", PortType::Animation, "retargeted motion of the target (= the source model at frame 0)")
        .input("truth", PortType::MeshSequence, "true motion of the source model (same vertices and frame as the target)")
        .input("skeleton", PortType::MotionSkeleton, "the source motion skeleton (its joint count is PJE's denominator)")
        .output("metrics", PortType::Metrics, "pje, re, lpe, re_static, lpe_static, re_ratio, lpe_ratio, strain_p99_* and truth_strain_p99_* (when there are edges), frames, joint counts; per-frame re, lpe, re_static, lpe_static, strain_p99, truth_strain_p99 series")
        .output("files", PortType::Files, "the JSON report and the PNG plot")
        .params::<EvaluateParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: EvaluateParams = ctx.params()?;
        let anim = inputs.get::<Animation>("animation")?;
        let truth = inputs.get::<MeshSequence>("truth")?;
        let skel = inputs.get::<MotionSkeleton>("skeleton")?;
        let report = evaluate(&anim, &truth, &skel, p.procrustes_scale)?;
        let json = serde_json::to_vec_pretty(&report.to_json())
            .map_err(|e| NodeError::Other(format!("JSON encoding: {e}")))?;
        let png = plot_png(
            &report.per_frame_re,
            &report.per_frame_lpe,
            p.plot_width,
            p.plot_height,
        )?;
        let png_path = plot_path(&p.out);
        let mut files = Files::default();
        for (path, bytes) in [(&p.out, &json), (&png_path, &png)] {
            write_atomic(path, bytes).map_err(|e| NodeError::io(path, e))?;
            ctx.wrote(path.clone());
            files.files.push((
                path.display().to_string(),
                t4d_runtime::Digest::of(bytes).hex(),
            ));
        }
        Outputs::new()
            .with("metrics", report.metrics())?
            .with("files", files)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(Evaluate);
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::types::{Mesh, Quat, Rig};

    fn truth_seq(frames: usize) -> MeshSequence {
        let base: Vec<V3> = (0..50)
            .map(|i| {
                let f = i as f64;
                V3::new(
                    (f * 0.7).sin() * 3.0,
                    (f * 0.3).cos() * 2.0,
                    (f * 1.3).sin(),
                )
            })
            .collect();
        let frames: Vec<Vec<V3>> = (0..frames)
            .map(|t| {
                let a = 0.1 * t as f64;
                base.iter()
                    .map(|p| V3::new(p.x, p.y + a * p.x * p.x * 0.1, p.z + a)) // non-rigid motion
                    .collect()
            })
            .collect();
        MeshSequence {
            mesh: Mesh {
                positions: frames[0].clone(),
                ..Default::default()
            },
            frames,
            fps: 30.0,
        }
    }

    fn anim_of(vertices: Vec<Vec<V3>>, embedded: Vec<bool>) -> Animation {
        Animation {
            rig: Rig {
                embedded,
                ..Default::default()
            },
            fps: 30.0,
            vertices,
            ..Default::default()
        }
    }

    fn skel(n: usize) -> MotionSkeleton {
        MotionSkeleton {
            joints: vec![V3::zeros(); n],
            ..Default::default()
        }
    }

    #[test]
    fn perfect_prediction_scores_zero() {
        let truth = truth_seq(6);
        let anim = anim_of(truth.frames.clone(), vec![true, true, false, true, false]);
        let r = evaluate(&anim, &truth, &skel(5), true).unwrap();
        assert!(r.re < 1e-12 && r.lpe < 1e-9, "{r:?}");
        assert_eq!((r.joints_embedded, r.joints_source, r.frames), (3, 5, 6));
        assert!((r.pje - 0.6).abs() < 1e-12);
    }

    #[test]
    fn rigid_motion_is_removed_by_procrustes() {
        let truth = truth_seq(5);
        let pred: Vec<Vec<V3>> = truth
            .frames
            .iter()
            .enumerate()
            .map(|(t, f)| {
                let q = Quat::from_axis_angle(&V3::y_axis(), 0.2 * t as f64 + 0.1);
                f.iter()
                    .map(|p| q * p + V3::new(0.5, -0.2, t as f64 * 0.1))
                    .collect()
            })
            .collect();
        for scale in [true, false] {
            let r = evaluate(&anim_of(pred.clone(), vec![]), &truth, &skel(3), scale).unwrap();
            assert!(r.re > 0.05, "{r:?}");
            assert!(r.lpe < 1e-9, "{r:?}");
        }
        // A uniformly scaled prediction is aligned only with the similarity variant.
        let scaled: Vec<Vec<V3>> = truth
            .frames
            .iter()
            .map(|f| f.iter().map(|p| p * 1.3).collect())
            .collect();
        let sim = evaluate(&anim_of(scaled.clone(), vec![]), &truth, &skel(3), true).unwrap();
        let rig = evaluate(&anim_of(scaled, vec![]), &truth, &skel(3), false).unwrap();
        assert!(sim.lpe < 1e-9 && rig.lpe > 0.01, "{sim:?} {rig:?}");
    }

    #[test]
    fn constant_offset_gives_analytic_re() {
        let truth = truth_seq(4);
        let c = V3::new(0.3, -0.4, 1.2); // ‖c‖ = 1.3
        let pred: Vec<Vec<V3>> = truth
            .frames
            .iter()
            .map(|f| f.iter().map(|p| p + c).collect())
            .collect();
        let r = evaluate(&anim_of(pred, vec![]), &truth, &skel(3), true).unwrap();
        let s = 2.0 / geom::bbox_diagonal(&truth.frames[0]);
        assert!((r.re - s * 1.3).abs() < 1e-12, "{} vs {}", r.re, s * 1.3);
        assert!(r.per_frame_re.iter().all(|e| (e - s * 1.3).abs() < 1e-12));
        assert!(r.lpe < 1e-9);
    }

    #[test]
    fn fps_mismatch_resamples_truth() {
        // Truth at 30 fps moving linearly; animation at 15 fps = every second truth frame.
        let truth = truth_seq(9);
        let pred: Vec<Vec<V3>> = (0..6)
            .map(|k| truth.frames[(2 * k).min(8)].clone())
            .collect();
        let mut anim = anim_of(pred, vec![]);
        anim.fps = 15.0;
        let r = evaluate(&anim, &truth, &skel(1), true).unwrap();
        assert_eq!(r.frames, 5); // frames 0..=8 of the truth cover animation frames 0..=4
        assert!(r.re < 1e-12);
        // Halfway in time between two truth frames is interpolated.
        let pairs = frame_pairs(3, 20.0, 5, 30.0);
        assert_eq!(pairs[1], (1, 2, 0.5));
    }

    /// Triangles over the 50 points of `truth_seq` (a strip).
    fn strip() -> Vec<[u32; 3]> {
        (0..48).map(|i| [i, i + 1, i + 2]).collect()
    }

    #[test]
    fn frozen_result_has_floor_ratio_one() {
        let truth = truth_seq(7);
        let frozen = vec![truth.frames[0].clone(); 7];
        let r = evaluate(&anim_of(frozen, vec![]), &truth, &skel(3), true).unwrap();
        assert!(r.re_static > 0.01 && r.lpe_static > 0.0, "{r:?}");
        assert_eq!((r.re, r.lpe), (r.re_static, r.lpe_static));
        assert_eq!((r.re_ratio, r.lpe_ratio), (Some(1.0), Some(1.0)));
        let m = r.metrics();
        assert_eq!((m.values["re_ratio"], m.values["lpe_ratio"]), (1.0, 1.0));
        assert_eq!(m.series["re_static"], r.per_frame_re);
        assert_eq!(r.per_frame_re_static[0], 0.0);
        // The perfect prediction is far below the floor.
        let perfect = evaluate(
            &anim_of(truth.frames.clone(), vec![]),
            &truth,
            &skel(3),
            true,
        )
        .unwrap();
        assert_eq!(perfect.re_static, r.re_static);
        assert!(perfect.re_ratio.unwrap() < 1e-9 && perfect.lpe_ratio.unwrap() < 1e-6);
        // With resampling the floor uses the same frame pairs: 15 fps animation of a 30 fps truth.
        let mut half = anim_of(vec![truth.frames[0].clone(); 4], vec![]);
        half.fps = 15.0;
        let h = evaluate(&half, &truth, &skel(3), true).unwrap();
        assert_eq!(h.frames, 4);
        assert_eq!((h.re_ratio, h.lpe_ratio), (Some(1.0), Some(1.0)));
    }

    #[test]
    fn still_truth_has_no_ratio() {
        let mut truth = truth_seq(4);
        truth.frames = vec![truth.frames[0].clone(); 4];
        let moved: Vec<Vec<V3>> = truth
            .frames
            .iter()
            .map(|f| f.iter().map(|p| p + V3::new(0.1, 0.0, 0.0)).collect())
            .collect();
        for anim in [
            anim_of(truth.frames.clone(), vec![]),
            anim_of(moved, vec![]),
        ] {
            let r = evaluate(&anim, &truth, &skel(2), true).unwrap();
            assert_eq!(r.re_static, 0.0);
            assert!(r.lpe_static <= ZERO_FLOOR, "{}", r.lpe_static); // Procrustes round-off
            assert_eq!((r.re_ratio, r.lpe_ratio), (None, None));
            let m = r.metrics();
            assert!(!m.values.contains_key("re_ratio") && !m.values.contains_key("lpe_ratio"));
            assert!(m.values.values().all(|v| v.is_finite()));
            let json = r.to_json();
            assert!(json.get("re_ratio").is_none() && json.get("lpe_ratio").is_none());
            assert_eq!(json["re_static"], 0.0);
        }
    }

    #[test]
    fn strain_of_animation_and_truth() {
        let truth = truth_seq(6);
        // No triangles anywhere: no strain keys.
        let r = evaluate(
            &anim_of(truth.frames.clone(), vec![]),
            &truth,
            &skel(2),
            true,
        )
        .unwrap();
        assert!(r.strain.is_none() && r.truth_strain.is_none());
        let m = r.metrics();
        assert!(!m.values.keys().any(|k| k.contains("strain")), "{m:?}");
        assert!(r.to_json().get("strain_p99_mean").is_none());

        // The rig mesh's triangles: the truth (which has none) is measured over them too.
        let mut anim = anim_of(truth.frames.clone(), vec![]);
        anim.rig.mesh = Mesh {
            positions: truth.frames[0].clone(),
            triangles: strip(),
            ..Default::default()
        };
        let r = evaluate(&anim, &truth, &skel(2), true).unwrap();
        let (a, t) = (r.strain.clone().unwrap(), r.truth_strain.clone().unwrap());
        assert_eq!(a, t);
        assert_eq!(a.per_frame.len(), 6);
        assert_eq!(a.edges, 48 * 2 + 1);
        assert!(
            a.max > 0.0 && a.worst_frame == 5 && a.per_frame[0] == 0.0,
            "{a:?}"
        );
        let m = r.metrics();
        for k in [
            "strain_p99_mean",
            "strain_p99_max",
            "strain_p99_worst_frame",
            "strain_edges",
            "truth_strain_p99_mean",
            "truth_strain_p99_max",
            "truth_strain_p99_worst_frame",
            "truth_strain_edges",
        ] {
            assert!(m.values.contains_key(k), "missing {k}");
        }
        assert_eq!(m.series["strain_p99"], a.per_frame);
        assert_eq!(m.series["truth_strain_p99"], t.per_frame);
        let json = r.to_json();
        assert_eq!(json["strain_p99_max"], a.max);
        assert_eq!(json["truth_strain_p99"].as_array().unwrap().len(), 6);

        // A rigidly moved animation has no strain; the truth keeps its own.
        let rigid: Vec<Vec<V3>> = (0..6)
            .map(|k| {
                let q = Quat::from_axis_angle(&V3::z_axis(), 0.3 * k as f64);
                truth.frames[0]
                    .iter()
                    .map(|p| q * p + V3::new(0.0, 0.1 * k as f64, 0.0))
                    .collect()
            })
            .collect();
        anim.vertices = rigid;
        let r = evaluate(&anim, &truth, &skel(2), true).unwrap();
        assert!(r.strain.unwrap().max < 1e-12);
        assert_eq!(r.truth_strain.unwrap(), t);

        // The truth's own triangles take precedence; out-of-range rig triangles are an error.
        let mut truth2 = truth.clone();
        truth2.mesh.triangles = vec![[0, 1, 2]];
        let r = evaluate(&anim, &truth2, &skel(2), true).unwrap();
        assert_eq!(r.truth_strain.unwrap().edges, 3);
        anim.rig.mesh.triangles.push([0, 1, 50]);
        let e = evaluate(&anim, &truth, &skel(2), true)
            .unwrap_err()
            .to_string();
        assert!(e.contains("rig mesh") && e.contains("50"), "{e}");
    }

    #[test]
    fn mismatches_and_empty_inputs_are_errors() {
        let truth = truth_seq(3);
        let mut pred = truth.frames.clone();
        pred[1].pop();
        let e = evaluate(&anim_of(pred, vec![]), &truth, &skel(2), true).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("49") && msg.contains("50"), "{msg}");
        assert!(evaluate(&anim_of(vec![], vec![]), &truth, &skel(2), true).is_err());
        let empty = MeshSequence::default();
        assert!(evaluate(
            &anim_of(truth.frames.clone(), vec![]),
            &empty,
            &skel(2),
            true
        )
        .is_err());
        assert!(evaluate(
            &anim_of(truth.frames.clone(), vec![]),
            &truth,
            &skel(0),
            true
        )
        .is_err());
    }

    #[test]
    fn node_writes_json_and_png() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("sub").join("eval.json");
        let truth = truth_seq(12);
        let pred: Vec<Vec<V3>> = truth
            .frames
            .iter()
            .enumerate()
            .map(|(t, f)| {
                f.iter()
                    .map(|p| p + V3::new(0.02 * t as f64, 0.0, 0.0))
                    .collect()
            })
            .collect();
        let anim = anim_of(pred, vec![true, true, false]);
        let mut values = std::collections::BTreeMap::new();
        values.insert(
            "animation".to_string(),
            t4d_runtime::Value::encode(anim).unwrap().0,
        );
        values.insert(
            "truth".to_string(),
            t4d_runtime::Value::encode(truth).unwrap().0,
        );
        values.insert(
            "skeleton".to_string(),
            t4d_runtime::Value::encode(skel(3)).unwrap().0,
        );
        let mut params = t4d_runtime::ParamMap::new();
        params.insert(
            "out".into(),
            t4d_runtime::ParamValue::Str(out.display().to_string()),
        );
        params.insert("plot_width".into(), t4d_runtime::ParamValue::Int(320));
        params.insert("plot_height".into(), t4d_runtime::ParamValue::Int(200));
        let ctx = CookCtx::standalone("eval", params);
        assert!(Evaluate.cook(&ctx, &Inputs::from_values(values)).is_ok());

        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
        for key in [
            "pje",
            "re",
            "lpe",
            "frames",
            "joints_source",
            "joints_embedded",
            "re_static",
            "lpe_static",
            "re_ratio",
            "lpe_ratio",
            "per_frame",
        ] {
            assert!(json.get(key).is_some(), "missing {key}");
        }
        assert_eq!(json["frames"], 12);
        assert_eq!(json["per_frame"].as_array().unwrap().len(), 12);
        assert!(json["per_frame"][0].get("lpe").is_some());
        assert!(json["per_frame"][0].get("re_static").is_some());
        assert!((json["pje"].as_f64().unwrap() - 2.0 / 3.0).abs() < 1e-12);

        let bytes = std::fs::read(dir.path().join("sub").join("eval.png")).unwrap();
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (320, 200));
        // Both curve colours were drawn.
        let px: Vec<[u8; 3]> = buf[..info.buffer_size()]
            .chunks(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        assert!(px.contains(&RE_COLOR) && px.contains(&LPE_COLOR));
    }

    /// Self-transfer end to end: a skinned cylinder (3 bones) moved by known bone rotations with twist is the
    /// truth; its skeleton is embedded as itself; `Retarget` then `evaluate` recover it (RE ≈ 0), and dropping
    /// the twist (swing only) is measurably worse.
    #[test]
    fn self_transfer_of_a_skinned_cylinder() {
        use crate::retarget::{retarget, RetargetOptions};
        use crate::types::{Iso3, MotionSkeleton};
        let joints = vec![
            V3::zeros(),
            V3::y(),
            V3::new(0.0, 2.0, 0.0),
            V3::new(0.0, 3.0, 0.0),
        ];
        let parents = vec![None, Some(0), Some(1), Some(2)];
        let (mut positions, mut weights) = (Vec::new(), Vec::new());
        for i in 0..=30 {
            let y = 0.1 * i as f64;
            for k in 0..8 {
                let a = k as f64 * std::f64::consts::FRAC_PI_4;
                positions.push(V3::new(0.3 * a.cos(), y, 0.3 * a.sin()));
                let b = ((y.floor() as u32) + 1).min(3);
                let f = y - y.floor();
                weights.push(if f < 0.2 && b > 1 {
                    vec![(b, 0.5 + 2.5 * f), (b - 1, 0.5 - 2.5 * f)]
                } else {
                    vec![(b, 1.0)]
                });
            }
        }
        let rig = Rig {
            mesh: Mesh {
                positions,
                ..Default::default()
            },
            joints: joints.clone(),
            parents: parents.clone(),
            source_joint: vec![0, 1, 2, 3],
            embedded: vec![true; 4],
            weights,
        };
        let n = 12;
        let (mut frames, mut jp, mut bt) = (Vec::new(), Vec::new(), Vec::new());
        for t in 0..n {
            let a = 0.07 * t as f64;
            let local = vec![
                Quat::identity(),
                Quat::from_axis_angle(&V3::z_axis(), a),
                Quat::from_axis_angle(&V3::y_axis(), 2.0 * a)
                    * Quat::from_axis_angle(&V3::x_axis(), a),
                Quat::from_axis_angle(&V3::y_axis(), -3.0 * a),
            ];
            let rt = V3::new(0.05 * t as f64, 0.0, 0.0);
            let w = geom::rig_world_transforms(&joints, &parents, &local, &rt);
            let (j, v) = geom::pose_rig(&rig, &local, &rt);
            // Bone b = joint b+1's bone: x ↦ W_j · (x − head(j)).
            bt.push(
                (1..4)
                    .map(|j| {
                        w[j] * Iso3::translation(
                            -joints[j - 1].x,
                            -joints[j - 1].y,
                            -joints[j - 1].z,
                        )
                    })
                    .collect::<Vec<_>>(),
            );
            jp.push(j);
            frames.push(v);
        }
        let truth = MeshSequence {
            mesh: rig.mesh.clone(),
            frames,
            fps: 24.0,
        };
        let skel = MotionSkeleton {
            joints: joints.clone(),
            parents: parents.clone(),
            bones: vec![[0, 1], [1, 2], [2, 3]],
            joint_positions: jp,
            bone_transforms: bt,
            fps: 24.0,
            ..Default::default()
        };
        let anim = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
        let r = evaluate(&anim, &truth, &skel, true).unwrap();
        assert!(r.re < 1e-9 && r.lpe < 1e-9 && r.pje == 1.0, "{r:?}");
        let opts = RetargetOptions {
            bone_twist: false,
            ..Default::default()
        };
        let swing = evaluate(&retarget(&rig, &skel, &opts).unwrap(), &truth, &skel, true).unwrap();
        assert!(swing.re > 1e-3 && swing.lpe > 1e-3, "{swing:?}");
        eprintln!(
            "self-transfer: RE {:.2e} LPE {:.2e}; swing only: RE {:.4} LPE {:.4}",
            r.re, r.lpe, swing.re, swing.lpe
        );
    }

    #[test]
    fn labels_are_short_and_drawable() {
        assert_eq!(label(0.0), "0");
        assert_eq!(label(0.25), "0.25");
        assert_eq!(label(120.0), "120");
        assert_eq!(label(0.0012), "1.2E-3");
        assert_eq!(nice_ceil(0.37), 0.5);
        assert_eq!(nice_ceil(3.0), 5.0);
        for s in ["0.363", "1.2E-3", "RE", "LPE", "-4"] {
            assert!(s.chars().all(|c| glyph(c).is_some()));
        }
    }
}

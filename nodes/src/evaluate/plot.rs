//! The PNG plot of the `Evaluate` node: per-frame RE and LPE drawn on a [`Canvas`] (axes, grid, two polylines, a
//! legend, and small digit glyphs for the axis labels).

use std::path::{Path, PathBuf};

use t4d_runtime::prelude::*;

pub(super) const RE_COLOR: [u8; 3] = [214, 39, 40];
pub(super) const LPE_COLOR: [u8; 3] = [31, 119, 180];

/// 3×5 glyphs (rows top to bottom, 3 bits each, MSB = left column).
pub(super) fn glyph(c: char) -> Option<[u8; 5]> {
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
    pub(super) w: usize,
    pub(super) h: usize,
    pub(super) px: Vec<u8>,
}

impl Canvas {
    pub fn new(w: usize, h: usize) -> Self {
        Canvas {
            w,
            h,
            px: vec![255; w * h * 3],
        }
    }
    pub(super) fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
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
    pub(super) fn line(&mut self, a: (f64, f64), b: (f64, f64), c: [u8; 3], thick: i64) {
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

pub(super) fn text_width(s: &str, k: i64) -> i64 {
    s.chars().count() as i64 * 4 * k - k
}

/// Short label of an axis value (≤ 3 significant digits, `E` notation for very small or large values).
pub(super) fn label(v: f64) -> String {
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
pub(super) fn nice_ceil(m: f64) -> f64 {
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

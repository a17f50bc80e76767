//! # RenderDepth — a synthetic single-view depth video of an animated mesh
//!
//! Transfer4D (Maheshwari & Narain) evaluates on DeformingThings4D sequences rendered to single-view depth videos
//! (they used Blender Eevee at 512×500, fx = fy = 443.677, cx = 256, cy = 250, depth stored as 16-bit mm PNGs).
//! This module builds that data generation in: a z-buffer rasteriser with perspective-correct depth, 16-bit
//! millimetre quantisation like a real sensor, optional seeded sensor noise, and per-pixel ground truth (which
//! triangle each pixel sees, with its perspective-correct barycentric coordinates) for measuring registration
//! accuracy.
//!
//! ## Frames and conventions
//! - **World frame** = the model frame after the `object_size_m` normalisation:
//!   `world = s · (model − c)`, where `c` is the centre of the bounding box of the whole clip (all frames) and
//!   `s = object_size_m / diagonal`. So the world origin is the centre of the motion, +Y is up (glTF), units are
//!   metres. `Camera::cam_to_world` maps camera points to this world frame (`world = cam_to_world · camera`), so a
//!   `BackProject` with `world_frame` yields points with +Y up around the origin.
//! - The camera looks at the world origin from direction
//!   `(cos el · sin az, sin el, cos el · cos az)`: azimuth about +Y measured from +Z toward +X, elevation above the
//!   horizontal plane. Azimuth 0 sees the model's +Z face, azimuth 90 its +X face, elevation 90 looks straight
//!   down (image right is then world `(cos az, 0, −sin az)`, as in the limit el → 90°).
//! - Camera space is pinhole: +X right, +Y down, +Z forward; pixel `(x, y)` samples the ray through `u = x`,
//!   `v = y` exactly (the convention of [`Camera::back_project`], Eq. 1 of the paper).
//! - `RenderTruth::model_to_camera` maps the *source* MeshSequence's positions (model units) to camera space, so
//!   [`truth_point`] recovers the exact camera-space surface point of a pixel.
//!
//! ## Sensor model
//! Depth is `round(z · 1000)` mm as u16 (0 = no measurement, also when beyond 65.535 m), stored in metres as the
//! nearest f32 to `mm / 1000` (so `round(d · 1000)` recovers the integer exactly). With `noise_mm > 0` Gaussian
//! noise of std `noise_mm · (z / 1 m)²` mm is added before quantisation (the quadratic growth of structured-light
//! / ToF sensors); `dropout` removes that fraction of *edge* pixels (object pixels next to the background or to a
//! depth jump of more than 2 % of the object size), like the flying-pixel filtering of real sensors. Noise is a
//! pure function of (`seed`, frame, pixel), so it does not depend on thread scheduling.
//!
//! Triangles with a vertex closer than 1 mm to the camera plane (or behind it) are skipped rather than clipped;
//! with the default fitted distance this never happens.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::types::{
    Camera, DepthFrame, DepthVideo, MeshSequence, PixelTruth, RenderTruth, M3, M4, V3,
};

/// Triangles with a vertex at camera depth below this (metres) are skipped.
pub const Z_NEAR: f64 = 1e-3;
/// Fraction of the image kept free on each side when the camera distance is fitted.
pub const FIT_MARGIN: f64 = 0.05;
/// Background marker in [`PixelTruth::triangle`].
pub const NO_TRIANGLE: u32 = u32::MAX;

/// Everything that defines a render besides the sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderSettings {
    /// Intrinsics (its `cam_to_world` is ignored: the pose comes from the angles below).
    pub camera: Camera,
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
    /// Camera distance from the motion's centre in metres; 0 = fit the whole motion in view.
    pub distance_m: f64,
    /// Bounding-box diagonal of the whole clip after scaling, metres.
    pub object_size_m: f64,
    /// Frame rate of the video; 0 = the sequence's.
    pub fps: f64,
    pub noise_mm: f64,
    pub dropout: f64,
    pub seed: u64,
    /// Attach per-pixel ground truth.
    pub ground_truth: bool,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            camera: Camera::transfer4d_default(),
            azimuth_deg: 90.0,
            elevation_deg: 10.0,
            distance_m: 0.0,
            object_size_m: 1.0,
            fps: 0.0,
            noise_mm: 0.0,
            dropout: 0.0,
            seed: 0,
            ground_truth: true,
        }
    }
}

/// A rendered depth video and its camera (with `cam_to_world` set; `video.camera` is the same camera).
#[derive(Clone, Debug, PartialEq)]
pub struct Render {
    pub video: DepthVideo,
    pub camera: Camera,
    /// `world = model_to_world · model` (the object-size normalisation).
    pub model_to_world: M4,
    /// The camera distance used (fitted or given), metres.
    pub distance_m: f64,
}

/// The noiseless z-buffer of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameRaster {
    /// Camera-space depth (metres) of the nearest surface; `0` for background.
    pub depth: Vec<f64>,
    /// Triangle seen at each pixel ([`NO_TRIANGLE`] = background).
    pub triangle: Vec<u32>,
    /// Perspective-correct barycentrics (w1, w2) of the surface point in that triangle.
    pub bary: Vec<[f32; 2]>,
}

/// 4×4 affine matrix from a 3×3 linear part and a translation.
pub fn affine(r: &M3, t: &V3) -> M4 {
    let mut m = M4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(t);
    m
}

/// Apply a 4×4 affine matrix to a point.
pub fn transform_point(m: &M4, p: &V3) -> V3 {
    m.fixed_view::<3, 3>(0, 0) * p + m.fixed_view::<3, 1>(0, 3)
}

/// Centre of the bounding box of all frames and its diagonal; errors on empty input or non-finite positions.
pub fn motion_bounds(seq: &MeshSequence) -> Result<(V3, f64), NodeError> {
    let mut lo = V3::repeat(f64::INFINITY);
    let mut hi = V3::repeat(f64::NEG_INFINITY);
    for (f, frame) in seq.frames.iter().enumerate() {
        for (v, p) in frame.iter().enumerate() {
            if !p.iter().all(|c| c.is_finite()) {
                return Err(NodeError::invalid(format!(
                    "vertex {v} of frame {f} of the MeshSequence is not finite ({p:?})"
                )));
            }
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
    }
    if !lo.x.is_finite() {
        return Err(NodeError::invalid("the MeshSequence has no vertices"));
    }
    let diag = (hi - lo).norm();
    if diag <= 0.0 || !diag.is_finite() {
        return Err(NodeError::invalid(format!(
            "the MeshSequence's bounding box has diagonal {diag}: nothing to scale"
        )));
    }
    Ok(((lo + hi) * 0.5, diag))
}

/// Rotation camera → world of a camera at azimuth/elevation looking at the origin: columns right, down, forward.
pub fn orbit_rotation(azimuth_deg: f64, elevation_deg: f64) -> M3 {
    let (az, el) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    let dir = V3::new(el.cos() * az.sin(), el.sin(), el.cos() * az.cos());
    let forward = -dir;
    // forward × up(+Y), normalised; independent of the elevation, which keeps el = ±90° well defined.
    let right = V3::new(az.cos(), 0.0, -az.sin());
    let down = forward.cross(&right);
    M3::from_columns(&[right, down, forward])
}

/// Camera distance at which every point (world frame, camera rotation `r_cw`) projects inside the image with a
/// margin of [`FIT_MARGIN`] on every side, and lies at least 10 % of `size` in front of the camera.
pub fn fit_distance(
    points: impl Iterator<Item = V3>,
    r_cw: &M3,
    cam: &Camera,
    size: f64,
) -> Result<f64, NodeError> {
    let (w, h) = (cam.width as f64, cam.height as f64);
    let (u_lo, u_hi) = (FIT_MARGIN * w, (w - 1.0) - FIT_MARGIN * w);
    let (v_lo, v_hi) = (FIT_MARGIN * h, (h - 1.0) - FIT_MARGIN * h);
    if !(cam.cx > u_lo && cam.cx < u_hi && cam.cy > v_lo && cam.cy < v_hi) {
        return Err(NodeError::invalid(format!(
            "principal point ({}, {}) is outside the usable image, cannot fit the camera distance \
             (set distance_m)",
            cam.cx, cam.cy
        )));
    }
    let (right, down, fwd) = (r_cw.column(0), r_cw.column(1), r_cw.column(2));
    let mut d = f64::NEG_INFINITY;
    for p in points {
        let (a, b, c) = (right.dot(&p), down.dot(&p), fwd.dot(&p));
        // camera coordinates at distance D: (a, b, c + D).
        let need_u = if a >= 0.0 {
            cam.fx * a / (u_hi - cam.cx)
        } else {
            cam.fx * -a / (cam.cx - u_lo)
        };
        let need_v = if b >= 0.0 {
            cam.fy * b / (v_hi - cam.cy)
        } else {
            cam.fy * -b / (cam.cy - v_lo)
        };
        let need_z = need_u.max(need_v).max(0.1 * size);
        d = d.max(need_z - c);
    }
    if !d.is_finite() {
        return Err(NodeError::invalid("no points to fit the camera to"));
    }
    Ok(d)
}

/// Check intrinsics: positive size and finite positive focal lengths.
pub fn check_camera(cam: &Camera) -> Result<(), NodeError> {
    if cam.width == 0 || cam.height == 0 {
        return Err(NodeError::invalid(format!(
            "image size {}×{} is empty",
            cam.width, cam.height
        )));
    }
    if cam.pixels() > (1 << 26) {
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

/// Z-buffer rasterisation of camera-space triangles: bounding-box traversal with incremental edge functions,
/// samples at integer pixel coordinates, perspective-correct depth `1/z = Σ λᵢ/zᵢ` and barycentrics
/// `bᵢ = (λᵢ/zᵢ)·z`. Both faces are drawn (no culling). Ties on shared edges are inclusive (the z-buffer resolves
/// the double hit), so closed meshes have no cracks.
pub fn rasterize(cam_points: &[V3], triangles: &[[u32; 3]], cam: &Camera) -> FrameRaster {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut zbuf = vec![f64::INFINITY; w * h];
    let mut tri = vec![NO_TRIANGLE; w * h];
    let mut bary = vec![[0f32; 2]; w * h];
    // Screen position and 1/z of every vertex (NaN when in front of the near plane fails).
    let proj: Vec<[f64; 3]> = cam_points
        .iter()
        .map(|p| {
            if p.z > Z_NEAR {
                let (u, v, z) = cam.project(p);
                [u, v, 1.0 / z]
            } else {
                [f64::NAN; 3]
            }
        })
        .collect();
    const EPS: f64 = -1e-10;
    for (ti, t) in triangles.iter().enumerate() {
        let (Some(a), Some(b), Some(c)) = (
            proj.get(t[0] as usize),
            proj.get(t[1] as usize),
            proj.get(t[2] as usize),
        ) else {
            continue;
        };
        if !(a[2] > 0.0 && b[2] > 0.0 && c[2] > 0.0) {
            continue;
        }
        let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if area.is_nan() || area.abs() <= 1e-12 {
            continue;
        }
        let inv = 1.0 / area;
        let xmin = a[0].min(b[0]).min(c[0]).ceil().max(0.0);
        let xmax = a[0].max(b[0]).max(c[0]).floor().min(w as f64 - 1.0);
        let ymin = a[1].min(b[1]).min(c[1]).ceil().max(0.0);
        let ymax = a[1].max(b[1]).max(c[1]).floor().min(h as f64 - 1.0);
        if xmin > xmax || ymin > ymax {
            continue;
        }
        let (x0, x1, y0, y1) = (xmin as usize, xmax as usize, ymin as usize, ymax as usize);
        // λ0 = edge(b, c, p)/area etc.; each is affine in (x, y).
        let (d0x, d1x, d2x) = (
            -(c[1] - b[1]) * inv,
            -(a[1] - c[1]) * inv,
            -(b[1] - a[1]) * inv,
        );
        for y in y0..=y1 {
            let (px, py) = (x0 as f64, y as f64);
            let mut l0 = ((c[0] - b[0]) * (py - b[1]) - (c[1] - b[1]) * (px - b[0])) * inv;
            let mut l1 = ((a[0] - c[0]) * (py - c[1]) - (a[1] - c[1]) * (px - c[0])) * inv;
            let mut l2 = ((b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0])) * inv;
            let row = y * w;
            for x in x0..=x1 {
                if l0 >= EPS && l1 >= EPS && l2 >= EPS {
                    let (q0, q1, q2) = (l0.max(0.0), l1.max(0.0), l2.max(0.0));
                    let iz = q0 * a[2] + q1 * b[2] + q2 * c[2];
                    let z = 1.0 / iz;
                    let i = row + x;
                    if z < zbuf[i] {
                        zbuf[i] = z;
                        tri[i] = ti as u32;
                        bary[i] = [(q1 * b[2] * z) as f32, (q2 * c[2] * z) as f32];
                    }
                }
                l0 += d0x;
                l1 += d1x;
                l2 += d2x;
            }
        }
    }
    for z in &mut zbuf {
        if !z.is_finite() {
            *z = 0.0;
        }
    }
    FrameRaster {
        depth: zbuf,
        triangle: tri,
        bary,
    }
}

fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A uniform number in (0, 1), a pure function of its arguments.
fn uniform(seed: u64, frame: usize, pixel: usize, stream: u64) -> f64 {
    let h = splitmix(seed ^ splitmix((frame as u64) ^ splitmix((pixel as u64) * 4 + stream)));
    ((h >> 11) as f64 + 0.5) / (1u64 << 53) as f64
}

/// Quantise a depth in metres to 16-bit millimetres (0 = no measurement or out of range).
pub fn quantize_mm(z: f64) -> u16 {
    let mm = (z * 1000.0).round();
    if mm >= 1.0 && mm <= u16::MAX as f64 {
        mm as u16
    } else {
        0
    }
}

/// Sensor model on one noiseless frame: (quantised depth in metres, object mask 0/255).
pub fn sensor_frame(
    raster: &FrameRaster,
    cam: &Camera,
    frame: usize,
    noise_mm: f64,
    dropout: f64,
    seed: u64,
    edge_jump: f64,
) -> DepthFrame {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let obj = |i: usize| raster.triangle[i] != NO_TRIANGLE;
    let mut depth = vec![0f32; w * h];
    let mut mask = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !obj(i) {
                continue;
            }
            mask[i] = 255;
            let z = raster.depth[i];
            if dropout > 0.0 {
                let mut edge = false;
                for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        edge = true;
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if !obj(j) || (raster.depth[j] - z).abs() > edge_jump {
                        edge = true;
                    }
                }
                if edge && uniform(seed, frame, i, 2) < dropout {
                    continue;
                }
            }
            let zn = if noise_mm > 0.0 {
                let (u1, u2) = (uniform(seed, frame, i, 0), uniform(seed, frame, i, 1));
                let g = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                z + g * noise_mm * 1e-3 * z * z
            } else {
                z
            };
            depth[i] = quantize_mm(zn) as f32 / 1000.0;
        }
    }
    DepthFrame {
        depth,
        mask: Some(mask),
    }
}

/// Validate a MeshSequence for rendering.
pub fn check_sequence(seq: &MeshSequence) -> Result<usize, NodeError> {
    if seq.frames.is_empty() {
        return Err(NodeError::invalid("the MeshSequence has no frames"));
    }
    let n = seq.frames[0].len();
    if n == 0 {
        return Err(NodeError::invalid("the MeshSequence has no vertices"));
    }
    if seq.mesh.triangles.is_empty() {
        return Err(NodeError::invalid("the MeshSequence has no triangles"));
    }
    if let Some((f, fr)) = seq.frames.iter().enumerate().find(|(_, f)| f.len() != n) {
        return Err(NodeError::invalid(format!(
            "frame {f} has {} vertices, frame 0 has {n}",
            fr.len()
        )));
    }
    if let Some((i, t)) = seq
        .mesh
        .triangles
        .iter()
        .enumerate()
        .find(|(_, t)| t.iter().any(|&v| v as usize >= n))
    {
        return Err(NodeError::invalid(format!(
            "triangle {i} {t:?} refers to a vertex beyond the {n} vertices"
        )));
    }
    Ok(n)
}

/// Render a MeshSequence to a depth video (see the module docs for frames, camera and sensor model).
pub fn render_depth(seq: &MeshSequence, s: &RenderSettings) -> Result<Render, NodeError> {
    check_sequence(seq)?;
    check_camera(&s.camera)?;
    let finite = [
        s.azimuth_deg,
        s.elevation_deg,
        s.distance_m,
        s.object_size_m,
        s.fps,
        s.noise_mm,
        s.dropout,
    ];
    if finite.iter().any(|x| !x.is_finite()) {
        return Err(NodeError::invalid("a parameter is not finite"));
    }
    if s.object_size_m <= 0.0 {
        return Err(NodeError::invalid("object_size_m must be positive"));
    }
    if s.elevation_deg.abs() > 90.0 {
        return Err(NodeError::invalid(format!(
            "elevation_deg {} is outside [−90, 90]",
            s.elevation_deg
        )));
    }
    if s.distance_m < 0.0 || s.noise_mm < 0.0 || !(0.0..=1.0).contains(&s.dropout) {
        return Err(NodeError::invalid(
            "distance_m and noise_mm must be ≥ 0 and dropout in [0, 1]",
        ));
    }
    let fps = if s.fps > 0.0 { s.fps } else { seq.fps };
    if !(fps.is_finite() && fps > 0.0) {
        return Err(NodeError::invalid(format!(
            "the MeshSequence has no frame rate ({}); set `fps`",
            seq.fps
        )));
    }
    // Output depth and mask per pixel and frame, plus a z-buffer, triangle and barycentric image per frame in
    // flight (ground truth, sparse, comes on top of it).
    let px = s.camera.pixels() as u128;
    let nf = seq.frames.len() as u128;
    let in_flight = nf.min(rayon::current_num_threads() as u128);
    crate::geom::check_memory(nf * px * 5 + in_flight * px * 20, || {
        format!(
            "{} frames at {}×{} (params `width`, `height`; the sequence's frame count)",
            nf, s.camera.width, s.camera.height
        )
    })?;
    let (centre, diag) = motion_bounds(seq)?;
    let scale = s.object_size_m / diag;
    let model_to_world = affine(&(M3::identity() * scale), &(-centre * scale));
    let r_cw = orbit_rotation(s.azimuth_deg, s.elevation_deg);
    let distance = if s.distance_m > 0.0 {
        s.distance_m
    } else {
        let pts = seq
            .frames
            .iter()
            .flat_map(|f| f.iter().map(|p| (p - centre) * scale));
        fit_distance(pts, &r_cw, &s.camera, s.object_size_m)?
    };
    let position: V3 = r_cw.column(2).into_owned() * -distance;
    let cam_to_world = affine(&r_cw, &position);
    let r_wc = r_cw.transpose();
    let world_to_cam = affine(&r_wc, &(-(r_wc * position)));
    let model_to_camera = world_to_cam * model_to_world;
    let mut camera = s.camera.clone();
    camera.cam_to_world = cam_to_world;

    let lin: M3 = model_to_camera.fixed_view::<3, 3>(0, 0).into_owned();
    let off: V3 = model_to_camera.fixed_view::<3, 1>(0, 3).into_owned();
    let triangles = &seq.mesh.triangles;
    let edge_jump = 0.02 * s.object_size_m;
    let frames: Vec<(DepthFrame, Option<PixelTruth>)> = seq
        .frames
        .par_iter()
        .enumerate()
        .map(|(f, pos)| {
            let cam_pts: Vec<V3> = pos.iter().map(|p| lin * p + off).collect();
            let raster = rasterize(&cam_pts, triangles, &camera);
            let frame = sensor_frame(
                &raster, &camera, f, s.noise_mm, s.dropout, s.seed, edge_jump,
            );
            let truth = s
                .ground_truth
                .then(|| PixelTruth::from_dense(&raster.triangle, &raster.bary));
            (frame, truth)
        })
        .collect();
    let mut depth_frames = Vec::with_capacity(frames.len());
    let mut pixels = Vec::with_capacity(frames.len());
    for (f, t) in frames {
        depth_frames.push(f);
        if let Some(t) = t {
            pixels.push(t);
        }
    }
    let truth = s.ground_truth.then(|| RenderTruth {
        pixels,
        triangles: triangles.clone(),
        model_to_camera,
    });
    Ok(Render {
        video: DepthVideo {
            camera: camera.clone(),
            fps,
            frames: depth_frames,
            truth,
        },
        camera,
        model_to_world,
        distance_m: distance,
    })
}

/// The true camera-space point of the surface seen at `pixel` (row-major) of `frame`, from the render's ground
/// truth and that frame's source positions (`MeshSequence::frames[frame]`). `None` for background pixels or
/// out-of-range indices.
pub fn truth_point(
    seq_frame_positions: &[V3],
    truth: &RenderTruth,
    frame: usize,
    pixel: usize,
) -> Option<V3> {
    let (t, bary) = truth.pixels.get(frame)?.at(pixel)?;
    let tri = truth.triangles.get(t as usize)?;
    let [b1, b2] = bary.map(f64::from);
    let b0 = 1.0 - b1 - b2;
    let p = |k: usize| seq_frame_positions.get(tri[k] as usize).copied();
    let model = p(0)? * b0 + p(1)? * b1 + p(2)? * b2;
    Some(transform_point(&truth.model_to_camera, &model))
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

fn matrix_text(rows: usize, cols: usize, at: impl Fn(usize, usize) -> f64) -> String {
    let mut s = String::new();
    for r in 0..rows {
        let row: Vec<String> = (0..cols).map(|c| format!("{:.17e}", at(r, c))).collect();
        s.push_str(&row.join(" "));
        s.push('\n');
    }
    s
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
            let png = encode_png(w, h, true, &bytes)
                .map_err(|e| NodeError::Other(format!("PNG encoding: {e}")))?;
            let path = dir.join("depth").join(format!("{f:06}.png"));
            write_atomic(&path, &png).map_err(|e| NodeError::io(&path, e))?;
            out.push((path, t4d_runtime::Digest::of(&png).hex()));
            if let Some(m) = &fr.mask {
                let bytes: Vec<u8> = m.iter().map(|&v| if v != 0 { 255 } else { 0 }).collect();
                let png = encode_png(w, h, false, &bytes)
                    .map_err(|e| NodeError::Other(format!("PNG encoding: {e}")))?;
                let path = dir.join("mask").join(format!("{f:06}.png"));
                write_atomic(&path, &png).map_err(|e| NodeError::io(&path, e))?;
                out.push((path, t4d_runtime::Digest::of(&png).hex()));
            }
            Ok(out)
        })
        .collect::<Result<_, _>>()?;
    let mut files: Vec<(PathBuf, String)> = per_frame.into_iter().flatten().collect();
    let k = M3::new(cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0);
    let texts = [
        ("intrinsics.txt", matrix_text(3, 3, |r, c| k[(r, c)])),
        (
            "cam_to_world.txt",
            matrix_text(4, 4, |r, c| cam.cam_to_world[(r, c)]),
        ),
    ];
    for (name, text) in texts {
        let path = dir.join(name);
        write_atomic(&path, text.as_bytes()).map_err(|e| NodeError::io(&path, e))?;
        files.push((path, t4d_runtime::Digest::of(text.as_bytes()).hex()));
    }
    for sub in ["depth", "mask"] {
        let Ok(entries) = std::fs::read_dir(dir.join(sub)) else {
            continue;
        };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let stale = name
                .strip_suffix(".png")
                .filter(|s| s.len() == 6 && s.bytes().all(|b| b.is_ascii_digit()))
                .and_then(|s| s.parse::<usize>().ok())
                .is_some_and(|i| i >= video.frames.len());
            if stale {
                std::fs::remove_file(e.path()).map_err(|err| NodeError::io(e.path(), err))?;
            }
        }
    }
    Ok(files)
}

t4d_runtime::params! {
    /// Parameters of [`RenderDepthNode`].
    pub struct RenderDepthParams {
        azimuth_deg: f64 = 90.0, "camera azimuth about +Y, from the model's +Z axis toward +X", range(-360.0, 360.0), unit("deg");
        elevation_deg: f64 = 10.0, "camera elevation above the horizontal plane (90 = looking down)", range(-90.0, 90.0), unit("deg");
        distance_m: f64 = 0.0, "camera distance from the motion's centre (0 = fit the whole motion in view)", range(0.0, 1.0e4), unit("m");
        object_size_m: f64 = 1.0, "bounding-box diagonal of the whole clip after uniform scaling", range(1.0e-4, 1.0e4), unit("m");
        width: u32 = 512, "image width", range(1.0, 8192.0), unit("px");
        height: u32 = 500, "image height", range(1.0, 8192.0), unit("px");
        fx: f64 = 443.677, "horizontal focal length", range(1.0e-3, 1.0e6), unit("px");
        fy: f64 = 443.677, "vertical focal length", range(1.0e-3, 1.0e6), unit("px");
        cx: f64 = 256.0, "principal point x", range(-1.0e5, 1.0e5), unit("px");
        cy: f64 = 250.0, "principal point y", range(-1.0e5, 1.0e5), unit("px");
        fps: f64 = 0.0, "frame rate of the video (0 = the sequence's)", range(0.0, 1.0e4), unit("Hz");
        noise_mm: f64 = 0.0, "std of Gaussian depth noise at 1 m (scales with z²)", range(0.0, 1000.0), unit("mm");
        dropout: f64 = 0.0, "fraction of edge pixels removed (flying-pixel filtering)", range(0.0, 1.0);
        seed: u64 = 0, "seed of the sensor noise", range(0.0, 1.0e15);
        ground_truth: bool = true, "attach per-pixel ground truth (triangle + barycentrics) to the video";
        out_dir: PathBuf = PathBuf::new(), "folder to write in the Transfer4D layout (depth/, mask/, intrinsics.txt, cam_to_world.txt); empty = don't write", output_file();
    }
}

/// Node adapter of [`render_depth`].
pub struct RenderDepthNode;

impl Node for RenderDepthNode {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "RenderDepth",
            1,
            "Sources",
            "Single-view depth video of a MeshSequence (z-buffer, 16-bit mm), with per-pixel ground truth.",
        )
        .input("sequence", PortType::MeshSequence, "the animated mesh to render")
        .output(
            "video",
            PortType::DepthVideo,
            "depth frames (m, mm-quantised) with object masks and ground truth",
        )
        .output(
            "camera",
            PortType::Camera,
            "intrinsics and cam_to_world (world = model scaled to object_size_m about the motion's centre, +Y up)",
        )
        .output("files", PortType::Files, "files written to out_dir")
        .params::<RenderDepthParams>()
    }

    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: RenderDepthParams = ctx.params()?;
        let seq = inputs.get::<MeshSequence>("sequence")?;
        let settings = RenderSettings {
            camera: Camera {
                width: p.width,
                height: p.height,
                fx: p.fx,
                fy: p.fy,
                cx: p.cx,
                cy: p.cy,
                cam_to_world: M4::identity(),
            },
            azimuth_deg: p.azimuth_deg,
            elevation_deg: p.elevation_deg,
            distance_m: p.distance_m,
            object_size_m: p.object_size_m,
            fps: p.fps,
            noise_mm: p.noise_mm,
            dropout: p.dropout,
            seed: p.seed,
            ground_truth: p.ground_truth,
        };
        ctx.progress(0.0, format!("rendering {} frames", seq.frames.len()));
        let render = render_depth(&seq, &settings)?;
        ctx.check_cancel()?;
        let mut files = Files::default();
        if !p.out_dir.as_os_str().is_empty() {
            ctx.progress(0.6, "writing frames");
            for (path, digest) in write_transfer4d_folder(&p.out_dir, &render.video)? {
                ctx.wrote(&path);
                files
                    .files
                    .push((path.to_string_lossy().into_owned(), digest));
            }
        }
        ctx.progress(1.0, "done");
        Outputs::new()
            .with("video", render.video)?
            .with("camera", render.camera)?
            .with("files", files)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(RenderDepthNode);
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::types::Mesh;

    /// Fox's bind pose read straight from the bundled glb (positions + indices of every primitive), welded.
    pub(crate) fn fox_mesh() -> Mesh {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/fox/Fox.glb");
        let g = gltf::Gltf::open(path).unwrap();
        let buffers = gltf::import_buffers(&g.document, None, g.blob.clone()).unwrap();
        let (mut positions, mut triangles) = (Vec::new(), Vec::new());
        for mesh in g.document.meshes() {
            for prim in mesh.primitives() {
                let reader = prim.reader(|b| Some(&buffers[b.index()].0[..]));
                let base = positions.len() as u32;
                let pos: Vec<V3> = reader
                    .read_positions()
                    .unwrap()
                    .map(|p| V3::new(p[0] as f64, p[1] as f64, p[2] as f64))
                    .collect();
                let idx: Vec<u32> = match reader.read_indices() {
                    Some(i) => i.into_u32().collect(),
                    None => (0..pos.len() as u32).collect(),
                };
                positions.extend(pos);
                triangles.extend(
                    idx.chunks_exact(3)
                        .map(|t| [base + t[0], base + t[1], base + t[2]]),
                );
            }
        }
        let m = Mesh {
            positions,
            triangles,
            ..Default::default()
        };
        crate::geom::weld(&m, 1e-6).0
    }

    /// Fox with a synthetic smooth non-rigid motion (a travelling bend about +Y plus a bob), `n` frames.
    pub(crate) fn fox_sequence(n: usize) -> MeshSequence {
        let mesh = fox_mesh();
        let (lo, hi) = crate::geom::bbox(&mesh.positions).unwrap();
        let len = (hi - lo).norm();
        let frames = (0..n)
            .map(|t| {
                let ph = t as f64 * 0.15;
                mesh.positions
                    .iter()
                    .map(|p| {
                        let s = (p.z - lo.z) / (hi.z - lo.z).max(1e-9);
                        let ang = 0.4 * ph.sin() * (s - 0.5);
                        let (c, sn) = (ang.cos(), ang.sin());
                        V3::new(
                            c * p.x + sn * p.z,
                            p.y + 0.03 * len * (ph + 3.0 * s).sin(),
                            -sn * p.x + c * p.z,
                        )
                    })
                    .collect()
            })
            .collect();
        MeshSequence {
            mesh,
            frames,
            fps: 30.0,
        }
    }

    fn quad(z: f64, half: f64) -> MeshSequence {
        let pos = vec![
            V3::new(-half, -half, z),
            V3::new(half, -half, z),
            V3::new(half, half, z),
            V3::new(-half, half, z),
        ];
        MeshSequence {
            mesh: Mesh {
                positions: pos.clone(),
                triangles: vec![[0, 1, 2], [0, 2, 3]],
                ..Default::default()
            },
            frames: vec![pos],
            fps: 30.0,
        }
    }

    /// A UV sphere of radius `r` at the origin.
    fn sphere(r: f64, nu: usize, nv: usize) -> MeshSequence {
        let mut pos = vec![V3::new(0.0, r, 0.0)];
        for i in 1..nv {
            let th = std::f64::consts::PI * i as f64 / nv as f64;
            for j in 0..nu {
                let ph = std::f64::consts::TAU * j as f64 / nu as f64;
                pos.push(r * V3::new(th.sin() * ph.cos(), th.cos(), th.sin() * ph.sin()));
            }
        }
        pos.push(V3::new(0.0, -r, 0.0));
        let last = pos.len() as u32 - 1;
        let ring = |i: usize, j: usize| (1 + (i - 1) * nu + j % nu) as u32;
        let mut tris = Vec::new();
        for j in 0..nu {
            tris.push([0, ring(1, j + 1), ring(1, j)]);
            tris.push([last, ring(nv - 1, j), ring(nv - 1, j + 1)]);
        }
        for i in 1..nv - 1 {
            for j in 0..nu {
                tris.push([ring(i, j), ring(i, j + 1), ring(i + 1, j)]);
                tris.push([ring(i, j + 1), ring(i + 1, j + 1), ring(i + 1, j)]);
            }
        }
        MeshSequence {
            mesh: Mesh {
                positions: pos.clone(),
                triangles: tris,
                ..Default::default()
            },
            frames: vec![pos],
            fps: 30.0,
        }
    }

    /// An axis-aligned box [-a, a]³ with 12 triangles; returns (sequence, face normal of each triangle).
    fn cube(a: f64) -> (MeshSequence, Vec<V3>) {
        let mut pos = Vec::new();
        let mut tris = Vec::new();
        let mut normals = Vec::new();
        for axis in 0..3 {
            for sign in [-1.0, 1.0] {
                let mut n = V3::zeros();
                n[axis] = sign;
                let (u, v) = (V3::ith((axis + 1) % 3, 1.0), V3::ith((axis + 2) % 3, 1.0));
                let base = pos.len() as u32;
                for (su, sv) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                    pos.push(a * (n + su * u + sv * v));
                }
                tris.push([base, base + 1, base + 2]);
                tris.push([base, base + 2, base + 3]);
                normals.extend([n, n]);
            }
        }
        let seq = MeshSequence {
            mesh: Mesh {
                positions: pos.clone(),
                triangles: tris,
                ..Default::default()
            },
            frames: vec![pos],
            fps: 30.0,
        };
        (seq, normals)
    }

    fn settings(az: f64, el: f64, dist: f64, size: f64) -> RenderSettings {
        RenderSettings {
            azimuth_deg: az,
            elevation_deg: el,
            distance_m: dist,
            object_size_m: size,
            ..Default::default()
        }
    }

    #[test]
    fn huge_render_is_an_error_not_an_abort() {
        // 8192×8192 × 60 frames: every param in range, 20 GB of output; the old code aborted in `rasterize`.
        let mut seq = quad(0.0, 0.5);
        seq.frames = vec![seq.frames[0].clone(); 60];
        let mut s = settings(0.0, 0.0, 2.0, 1.0);
        s.camera.width = 8192;
        s.camera.height = 8192;
        s.camera.cx = 4096.0;
        s.camera.cy = 4096.0;
        let e = render_depth(&seq, &s).unwrap_err().to_string();
        assert!(
            e.starts_with("60 frames at 8192×8192") && e.contains("GB"),
            "{e}"
        );
    }

    #[test]
    fn plane_at_known_depth_and_mask() {
        // A 1×1 square in the XY plane: bbox diagonal √2, so object_size √2 keeps the scale 1. Camera on +Z at 2 m.
        let seq = quad(0.0, 0.5);
        let r = render_depth(&seq, &settings(0.0, 0.0, 2.0, 2f64.sqrt())).unwrap();
        let cam = &r.camera;
        let f = &r.video.frames[0];
        let mask = f.mask.as_ref().unwrap();
        let (mut inside, mut checked) = (0, 0);
        for y in 0..cam.height as usize {
            for x in 0..cam.width as usize {
                let i = y * cam.width as usize + x;
                // Camera at +Z looking −Z: world x = (u − cx)/fx·d, world y = −(v − cy)/fy·d.
                let wx = (x as f64 - cam.cx) / cam.fx * 2.0;
                let wy = -(y as f64 - cam.cy) / cam.fy * 2.0;
                let expect = wx.abs() < 0.5 && wy.abs() < 0.5;
                assert_eq!(mask[i] != 0, expect, "pixel ({x}, {y})");
                if expect {
                    assert_eq!(f.depth[i], 2.0f32);
                    inside += 1;
                } else {
                    assert_eq!(f.depth[i], 0.0);
                }
                checked += 1;
            }
        }
        // 1 m at 2 m spans ±110.92 px about the principal point: 221 columns × 221 rows.
        assert_eq!(inside, 221 * 221);
        assert_eq!(checked, 512 * 500);
        assert!((r.distance_m - 2.0).abs() < 1e-12);
    }

    #[test]
    fn sphere_depth_and_silhouette_match_analytic() {
        let rad = 0.5;
        let seq = sphere(rad, 96, 48);
        // Diagonal of the bbox of a sphere is 2r√3: keep scale 1.
        let r = render_depth(&seq, &settings(30.0, 20.0, 3.0, 2.0 * rad * 3f64.sqrt())).unwrap();
        let cam = &r.camera;
        let f = &r.video.frames[0];
        let mask = f.mask.as_ref().unwrap();
        // Sphere centre in camera space is (0, 0, 3). Max gap between the inscribed mesh and the sphere (sagitta).
        let sag = rad * (1.0 - (std::f64::consts::PI / 48.0).cos()) * 2.0;
        let mut n_obj = 0;
        for y in 0..cam.height as usize {
            for x in 0..cam.width as usize {
                let i = y * cam.width as usize + x;
                let dir = cam.back_project(x as f64, y as f64, 1.0).normalize();
                let c = V3::new(0.0, 0.0, 3.0);
                let tc = dir.dot(&c);
                let dist = (c - dir * tc).norm();
                if dist > rad {
                    assert_eq!(mask[i], 0, "({x},{y}) outside the sphere");
                    continue;
                }
                if dist < rad * 0.98 {
                    assert_ne!(mask[i], 0, "({x},{y}) inside the sphere");
                }
                if dist < rad * 0.9 {
                    let t = tc - (rad * rad - dist * dist).sqrt();
                    let z = (dir * t).z;
                    let d = f.depth[i] as f64;
                    // The mesh lies inside the sphere: deeper by at most the sagitta along the ray.
                    assert!(
                        d >= z - 0.0005 - 1e-6 && d <= z + sag * 3.0 + 0.0006,
                        "({x},{y}): {d} vs {z}"
                    );
                    n_obj += 1;
                }
            }
        }
        assert!(n_obj > 1000);
    }

    #[test]
    fn depth_is_quantised_to_millimetres() {
        let seq = fox_sequence(2);
        let r = render_depth(&seq, &RenderSettings::default()).unwrap();
        let truth = r.video.truth.as_ref().unwrap();
        let mut n = 0;
        for (fi, f) in r.video.frames.iter().enumerate() {
            for (i, &d) in f.depth.iter().enumerate() {
                if d == 0.0 {
                    continue;
                }
                let mm = d as f64 * 1000.0;
                assert!(
                    (mm - mm.round()).abs() < 1e-3,
                    "{d} is not a multiple of 1 mm"
                );
                let tz = truth_point(&seq.frames[fi], truth, fi, i).unwrap().z * 1000.0;
                assert!((mm.round() - tz).abs() <= 0.5 + 1e-3);
                n += 1;
            }
        }
        assert!(n > 10_000, "{n} object pixels");
    }

    #[test]
    fn camera_convention_azimuth_and_elevation() {
        let (seq, normals) = cube(0.5);
        let size = 3f64.sqrt(); // bbox diagonal of the unit cube: scale 1
        let centre_face = |az: f64, el: f64| {
            let r = render_depth(&seq, &settings(az, el, 4.0, size)).unwrap();
            let cam = &r.camera;
            let i = cam.cy.round() as usize * cam.width as usize + cam.cx.round() as usize;
            let t = r.video.truth.as_ref().unwrap().pixels[0].at(i).unwrap().0;
            // The centre pixel sees the face 0.5 m in front of the centre.
            assert!((r.video.frames[0].depth[i] - 3.5).abs() < 1e-6);
            (normals[t as usize], r.camera)
        };
        let (n, cam) = centre_face(0.0, 0.0);
        assert_eq!(n, V3::z());
        // World +X appears on the right, +Y up (smaller v).
        let to_cam = cam.cam_to_world.try_inverse().unwrap();
        let (u, v, _) = cam.project(&transform_point(&to_cam, &V3::new(0.3, 0.2, 0.0)));
        assert!(u > cam.cx && v < cam.cy);
        assert_eq!(centre_face(90.0, 0.0).0, V3::x());
        assert_eq!(centre_face(180.0, 0.0).0, -V3::z());
        assert_eq!(centre_face(-90.0, 0.0).0, -V3::x());
        let (n, cam) = centre_face(0.0, 90.0);
        assert_eq!(n, V3::y());
        // Looking down with azimuth 0: image right is world +X, image up is world −Z.
        let to_cam = cam.cam_to_world.try_inverse().unwrap();
        let (u, v, _) = cam.project(&transform_point(&to_cam, &V3::new(0.3, 0.0, -0.2)));
        assert!(u > cam.cx && v < cam.cy, "{u} {v}");
        assert_eq!(centre_face(0.0, -90.0).0, -V3::y());
        // cam_to_world is a rigid transform placing the camera at distance 4 along +Z for az 0.
        let c = settings(0.0, 0.0, 4.0, size);
        let r = render_depth(&seq, &c).unwrap();
        let pos = r.camera.cam_to_world.fixed_view::<3, 1>(0, 3).into_owned();
        assert!((pos - V3::new(0.0, 0.0, 4.0)).norm() < 1e-12);
        let rot = r.camera.cam_to_world.fixed_view::<3, 3>(0, 0).into_owned();
        assert!(
            (rot.transpose() * rot - M3::identity()).norm() < 1e-12
                && (rot.determinant() - 1.0).abs() < 1e-12
        );
    }

    #[test]
    fn scaling_and_fitted_distance_keep_the_motion_in_view() {
        let seq = fox_sequence(12);
        let r = render_depth(&seq, &settings(45.0, 30.0, 0.0, 1.0)).unwrap();
        // World points: bbox diagonal of the clip is 1 m, centred at the origin.
        let pts: Vec<V3> = seq
            .frames
            .iter()
            .flatten()
            .map(|p| transform_point(&r.model_to_world, p))
            .collect();
        let (lo, hi) = crate::geom::bbox(&pts).unwrap();
        assert!(((hi - lo).norm() - 1.0).abs() < 1e-9);
        assert!(((lo + hi) * 0.5).norm() < 1e-9);
        // Every vertex projects inside the image with the margin, and one touches it.
        let cam = &r.camera;
        let to_cam = cam.cam_to_world.try_inverse().unwrap();
        let mut tight = f64::INFINITY;
        for p in &pts {
            let (u, v, z) = cam.project(&transform_point(&to_cam, p));
            assert!(z > 0.0);
            let mu = (u.min(cam.width as f64 - 1.0 - u)) / cam.width as f64;
            let mv = (v.min(cam.height as f64 - 1.0 - v)) / cam.height as f64;
            assert!(mu >= FIT_MARGIN - 1e-9 && mv >= FIT_MARGIN - 1e-9);
            tight = tight.min(mu.min(mv));
        }
        assert!((tight - FIT_MARGIN).abs() < 1e-6, "fit not tight: {tight}");
        // Every frame has object pixels, and no object pixel touches the image border.
        for f in &r.video.frames {
            let m = f.mask.as_ref().unwrap();
            assert!(m.iter().any(|&v| v != 0));
            assert!(m[..cam.width as usize].iter().all(|&v| v == 0));
        }
    }

    #[test]
    fn barycentric_truth_reproduces_rendered_depth() {
        let seq = fox_sequence(3);
        let r = render_depth(&seq, &settings(120.0, 15.0, 0.0, 1.0)).unwrap();
        let truth = r.video.truth.as_ref().unwrap();
        let cam = &r.camera;
        let mut worst = 0.0f64;
        let mut worst_px = 0.0f64;
        for (fi, f) in r.video.frames.iter().enumerate() {
            for (i, &d) in f.depth.iter().enumerate() {
                let m = f.mask.as_ref().unwrap()[i] != 0;
                let tp = truth_point(&seq.frames[fi], truth, fi, i);
                assert_eq!(m, tp.is_some());
                let Some(tp) = tp else { continue };
                worst = worst.max((tp.z - d as f64).abs());
                let (u, v, _) = cam.project(&tp);
                let (x, y) = (
                    (i % cam.width as usize) as f64,
                    (i / cam.width as usize) as f64,
                );
                worst_px = worst_px.max((u - x).abs().max((v - y).abs()));
            }
        }
        assert!(worst <= 0.0005 + 1e-6, "depth vs truth {worst}");
        assert!(worst_px < 1e-3, "truth point off its pixel by {worst_px}");
    }

    #[test]
    fn noise_is_seeded_and_has_the_requested_std() {
        let seq = quad(0.0, 0.5);
        let mut s = settings(0.0, 0.0, 2.0, 2f64.sqrt());
        s.noise_mm = 1.0;
        s.seed = 7;
        let a = render_depth(&seq, &s).unwrap();
        let b = render_depth(&seq, &s).unwrap();
        assert_eq!(a.video, b.video);
        s.seed = 8;
        let c = render_depth(&seq, &s).unwrap();
        assert_ne!(a.video.frames[0].depth, c.video.frames[0].depth);
        // std at 2 m: 1 mm · 2² = 4 mm (plus 1/12 mm² of quantisation).
        let d: Vec<f64> = a.video.frames[0]
            .depth
            .iter()
            .filter(|&&d| d > 0.0)
            .map(|&d| d as f64 - 2.0)
            .collect();
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64).sqrt();
        assert!(
            mean.abs() < 1e-4 && (sd - 0.004).abs() < 0.0002,
            "mean {mean} sd {sd}"
        );
        // Dropout removes about half of the edge pixels (the square's 4·221 − 4 border pixels), nothing inside.
        let mut s = settings(0.0, 0.0, 2.0, 2f64.sqrt());
        s.dropout = 0.5;
        let r = render_depth(&seq, &s).unwrap();
        let f = &r.video.frames[0];
        let mask = f.mask.as_ref().unwrap();
        let dropped = (0..f.depth.len())
            .filter(|&i| mask[i] != 0 && f.depth[i] == 0.0)
            .count();
        let border = 4 * 221 - 4;
        assert!(
            dropped > border * 2 / 5 && dropped < border * 3 / 5,
            "{dropped} of {border}"
        );
        let w = r.camera.width as usize;
        let centre = 250 * w + 256;
        assert_eq!(f.depth[centre], 2.0);
    }

    #[test]
    fn folder_round_trips_depth_exactly() {
        let seq = fox_sequence(3);
        let s = RenderSettings {
            noise_mm: 2.0,
            ..Default::default()
        };
        let r = render_depth(&seq, &s).unwrap();
        let dir = tempfile::tempdir().unwrap();
        // A stale frame from an earlier, longer render is removed.
        std::fs::create_dir_all(dir.path().join("depth")).unwrap();
        std::fs::write(dir.path().join("depth/000007.png"), b"old").unwrap();
        let files = write_transfer4d_folder(dir.path(), &r.video).unwrap();
        assert_eq!(files.len(), 3 * 2 + 2);
        assert!(!dir.path().join("depth/000007.png").exists());
        for (fi, f) in r.video.frames.iter().enumerate() {
            let read = |sub: &str| {
                let file =
                    std::fs::File::open(dir.path().join(format!("{sub}/{fi:06}.png"))).unwrap();
                let mut rd = png::Decoder::new(std::io::BufReader::new(file))
                    .read_info()
                    .unwrap();
                let mut buf = vec![0; rd.output_buffer_size().unwrap()];
                let info = rd.next_frame(&mut buf).unwrap();
                assert_eq!((info.width, info.height), (512, 500));
                (info.bit_depth, buf)
            };
            let (bd, buf) = read("depth");
            assert_eq!(bd, png::BitDepth::Sixteen);
            for (i, ch) in buf.chunks_exact(2).enumerate() {
                let mm = u16::from_be_bytes([ch[0], ch[1]]);
                assert_eq!(mm as f32 / 1000.0, f.depth[i]);
            }
            let (bd, buf) = read("mask");
            assert_eq!(bd, png::BitDepth::Eight);
            assert_eq!(&buf, f.mask.as_ref().unwrap());
        }
        let k: Vec<f64> = std::fs::read_to_string(dir.path().join("intrinsics.txt"))
            .unwrap()
            .split_whitespace()
            .map(|t| t.parse().unwrap())
            .collect();
        assert_eq!(
            k,
            vec![443.677, 0.0, 256.0, 0.0, 443.677, 250.0, 0.0, 0.0, 1.0]
        );
        let m: Vec<f64> = std::fs::read_to_string(dir.path().join("cam_to_world.txt"))
            .unwrap()
            .split_whitespace()
            .map(|t| t.parse().unwrap())
            .collect();
        assert_eq!(m.len(), 16);
        for (i, x) in m.iter().enumerate() {
            assert_eq!(*x, r.camera.cam_to_world[(i / 4, i % 4)]);
        }
    }

    #[test]
    fn bad_input_gives_errors() {
        let s = RenderSettings::default();
        assert!(render_depth(&MeshSequence::default(), &s).is_err());
        let mut seq = quad(0.0, 0.5);
        seq.frames[0][2].x = f64::NAN;
        let e = render_depth(&seq, &s).unwrap_err().to_string();
        assert!(e.contains("not finite"), "{e}");
        let seq = quad(0.0, 0.5);
        let mut z = s.clone();
        z.camera.width = 0;
        assert!(render_depth(&seq, &z).is_err());
        let mut z = s.clone();
        z.camera.height = 0;
        assert!(render_depth(&seq, &z).is_err());
        let mut bad = quad(0.0, 0.5);
        bad.mesh.triangles.push([0, 1, 9]);
        assert!(render_depth(&bad, &s).is_err());
        let mut nofps = quad(0.0, 0.5);
        nofps.fps = 0.0;
        assert!(render_depth(&nofps, &s).is_err());
        let mut ragged = quad(0.0, 0.5);
        ragged.frames.push(vec![V3::zeros()]);
        assert!(render_depth(&ragged, &s).is_err());
    }

    #[test]
    fn node_adapter_cooks() {
        use t4d_runtime::{ParamMap, ParamValue, Value};
        let seq = quad(0.0, 0.5);
        let mut params = ParamMap::new();
        params.insert("width".into(), ParamValue::Int(64));
        params.insert("height".into(), ParamValue::Int(48));
        params.insert("cx".into(), ParamValue::Float(32.0));
        params.insert("cy".into(), ParamValue::Float(24.0));
        params.insert("fx".into(), ParamValue::Float(50.0));
        params.insert("fy".into(), ParamValue::Float(50.0));
        let ctx = CookCtx::standalone("render", params.clone());
        let mut inputs = std::collections::BTreeMap::new();
        inputs.insert("sequence".to_string(), Value::encode(seq).unwrap().0);
        let out = RenderDepthNode.cook(&ctx, &Inputs::from_values(inputs.clone()));
        assert!(out.is_ok());
        // With out_dir the node writes the folder and records every file it wrote.
        let dir = tempfile::tempdir().unwrap();
        params.insert(
            "out_dir".into(),
            ParamValue::Str(dir.path().join("cap").to_string_lossy().into_owned()),
        );
        let ctx = CookCtx::standalone("render", params);
        assert!(RenderDepthNode
            .cook(&ctx, &Inputs::from_values(inputs))
            .is_ok());
        for f in [
            "depth/000000.png",
            "mask/000000.png",
            "intrinsics.txt",
            "cam_to_world.txt",
        ] {
            assert!(dir.path().join("cap").join(f).is_file(), "{f}");
        }
        let info = RenderDepthNode.info();
        assert_eq!(info.type_name, "RenderDepth");
        assert!(info.output_spec("files").is_some());
    }

    /// 120 frames of Fox at 512×500 (the paper's clip length and resolution).
    #[test]
    fn fox_120_frames_timing() {
        let seq = fox_sequence(120);
        let t = std::time::Instant::now();
        let r = render_depth(&seq, &RenderSettings::default()).unwrap();
        let dt = t.elapsed().as_secs_f64();
        let px: usize = r.video.frames[0]
            .mask
            .as_ref()
            .unwrap()
            .iter()
            .filter(|&&m| m != 0)
            .count();
        eprintln!(
            "RenderDepth: 120 frames of Fox ({} triangles) at 512×500 in {dt:.3} s, {px} object pixels in frame 0",
            seq.mesh.triangles.len()
        );
        assert_eq!(r.video.frames.len(), 120);
        assert!(dt < 10.0);
    }

    /// Process CPU time (user + system, all threads) in seconds, from /proc/self/stat (Linux).
    fn cpu_seconds() -> f64 {
        let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
        let rest = s.rsplit(')').next().unwrap_or("");
        let f: Vec<f64> = rest
            .split_whitespace()
            .map(|t| t.parse().unwrap_or(0.0))
            .collect();
        // Fields 14 and 15 of the stat line (utime, stime) are the 12th and 13th after the `)`.
        (f.get(11).unwrap_or(&0.0) + f.get(12).unwrap_or(&0.0)) / 100.0
    }

    fn timed<T>(f: impl FnOnce() -> T) -> (T, f64, f64) {
        let (c, t) = (cpu_seconds(), std::time::Instant::now());
        let out = f();
        (out, t.elapsed().as_secs_f64(), cpu_seconds() - c)
    }

    /// Whole-node costs on 120 Fox frames: render, value encoding (digest), folder writing, back-projection.
    /// Wall and CPU seconds (the CPU time is the meaningful one on a loaded machine).
    /// Run with `cargo test --workspace fox_120_frames_pipeline_bench -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn fox_120_frames_pipeline_bench() {
        let seq = fox_sequence(120);
        let (r, w1, c1) = timed(|| render_depth(&seq, &RenderSettings::default()).unwrap());
        let no_truth = RenderSettings {
            ground_truth: false,
            ..Default::default()
        };
        let (r2, w2, c2) = timed(|| render_depth(&seq, &no_truth).unwrap());
        let ((_, bytes), w3, c3) = timed(|| t4d_runtime::Value::encode(r.video.clone()).unwrap());
        let ((_, bytes2), w4, c4) = timed(|| t4d_runtime::Value::encode(r2.video.clone()).unwrap());
        let dir = tempfile::tempdir().unwrap();
        let (_, w5, c5) = timed(|| write_transfer4d_folder(dir.path(), &r2.video).unwrap());
        let ((mesh, clouds), w6, c6) =
            timed(|| crate::back_project::back_project(&r.video, &Default::default()).unwrap());
        eprintln!(
            "wall/CPU s: render {w1:.3}/{c1:.2} (no truth {w2:.3}/{c2:.2}); encode {w3:.3}/{c3:.2} ({} MB; no \
             truth {w4:.3}/{c4:.2}, {} MB); write folder {w5:.3}/{c5:.2}; back-project {w6:.3}/{c6:.2} ({} mesh \
             vertices, {} points in frame 0)",
            bytes.len() / 1_000_000,
            bytes2.len() / 1_000_000,
            mesh.positions.len(),
            clouds.frames[0].points.len()
        );
    }
}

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

use std::path::PathBuf;

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::types::{
    Camera, DepthFrame, DepthVideo, MeshSequence, PixelTruth, RenderTruth, M3, M4, V3,
};

// The camera checks, the millimetre quantisation and the folder writer live in `capture_folder` (one description
// of the layouts for the reader and the writer); their paths under `render_depth` stay.
pub use crate::capture_folder::{
    check_camera, check_intrinsics, quantize_mm, write_transfer4d_folder, IntrinsicsError,
    FOCAL_RANGE, MAX_PRINCIPAL_POINT,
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
pub(crate) mod tests;

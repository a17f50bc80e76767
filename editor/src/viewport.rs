//! The 3D viewport for the selected node's output. Drawing is done on the CPU with an orbit camera and
//! egui's painter (portable, no GPU needed): triangles as one flat-shaded mesh sorted back to front, lines for
//! skeletons and graph edges, small quads for points, depth frames as an image. Animated values get a
//! timeline (scrub, play, loop).

use std::sync::Arc;

use egui::{Color32, Mesh, Pos2, Rect, Sense, Shape, Stroke, Ui, Vec2};
use t4d_nodes::types::{
    Animation, CurveSkeleton, DeformGraph, DepthVideo, Mesh as TMesh, MeshSequence, Metrics,
    MotionSkeleton, PointClouds, Rig, Trajectory, V3,
};
use t4d_runtime::{PortType, Value};

/// Largest number of triangles / points drawn per frame (larger inputs are subsampled).
const MAX_TRIANGLES: usize = 400_000;
const MAX_POINTS: usize = 20_000;

/// Orbit camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Orbit {
    pub yaw: f32,
    pub pitch: f32,
    pub distance: f32,
    pub target: [f32; 3],
    pub fov_y: f32,
}

impl Default for Orbit {
    fn default() -> Self {
        Orbit {
            yaw: 0.6,
            pitch: 0.25,
            distance: 3.0,
            target: [0.0; 3],
            fov_y: 0.8,
        }
    }
}

type P3 = [f32; 3];

fn sub(a: P3, b: P3) -> P3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: P3, b: P3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: P3, b: P3) -> P3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn norm(a: P3) -> P3 {
    let l = dot(a, a).sqrt();
    if l > 1e-12 {
        [a[0] / l, a[1] / l, a[2] / l]
    } else {
        [0.0, 0.0, 1.0]
    }
}

/// A projector for one frame of drawing.
pub struct View {
    eye: P3,
    right: P3,
    up: P3,
    fwd: P3,
    center: Pos2,
    scale: f32,
}

impl View {
    pub fn new(o: &Orbit, rect: Rect) -> View {
        let (cy, sy) = (o.yaw.cos(), o.yaw.sin());
        let (cp, sp) = (o.pitch.cos(), o.pitch.sin());
        let dir = [sy * cp, sp, cy * cp];
        let eye = [
            o.target[0] + dir[0] * o.distance,
            o.target[1] + dir[1] * o.distance,
            o.target[2] + dir[2] * o.distance,
        ];
        let fwd = norm(sub(o.target, eye));
        let right = norm(cross(fwd, [0.0, 1.0, 0.0]));
        let up = cross(right, fwd);
        let scale = 0.5 * rect.height().min(rect.width()) / (o.fov_y * 0.5).tan();
        View {
            eye,
            right,
            up,
            fwd,
            center: rect.center(),
            scale,
        }
    }
    /// Screen position and depth, or `None` behind the camera.
    pub fn project(&self, p: P3) -> Option<(Pos2, f32)> {
        let r = sub(p, self.eye);
        let z = dot(r, self.fwd);
        if z < 1e-3 {
            return None;
        }
        let x = dot(r, self.right) / z;
        let y = dot(r, self.up) / z;
        Some((
            Pos2::new(
                self.center.x + self.scale * x,
                self.center.y - self.scale * y,
            ),
            z,
        ))
    }
}

/// What can be drawn for one frame.
#[derive(Default)]
pub struct Frame3 {
    pub triangles: Vec<[P3; 3]>,
    pub mesh_color: Option<Color32>,
    pub lines: Vec<(P3, P3, Color32)>,
    pub points: Vec<(P3, Color32)>,
}

/// A previewable output.
#[derive(Clone)]
pub enum Preview {
    Mesh(Arc<TMesh>),
    MeshSequence(Arc<MeshSequence>),
    PointClouds(Arc<PointClouds>),
    Depth(Arc<DepthVideo>),
    DeformGraph(Arc<DeformGraph>),
    Trajectory(Arc<Trajectory>),
    CurveSkeleton(Arc<CurveSkeleton>),
    MotionSkeleton(Arc<MotionSkeleton>),
    Rig(Arc<Rig>),
    Animation(Arc<Animation>),
    Metrics(Arc<Metrics>),
    Text(String),
}

impl Preview {
    pub fn of(v: &Value) -> Preview {
        let text = || Preview::Text(format!("{}: {}", v.port_type(), v.summary()));
        match v.port_type() {
            PortType::Mesh => v.get_arc().map_or_else(text, Preview::Mesh),
            PortType::MeshSequence => v.get_arc().map_or_else(text, Preview::MeshSequence),
            PortType::PointClouds => v.get_arc().map_or_else(text, Preview::PointClouds),
            PortType::DepthVideo => v.get_arc().map_or_else(text, Preview::Depth),
            PortType::DeformGraph => v.get_arc().map_or_else(text, Preview::DeformGraph),
            PortType::Trajectory => v.get_arc().map_or_else(text, Preview::Trajectory),
            PortType::CurveSkeleton => v.get_arc().map_or_else(text, Preview::CurveSkeleton),
            PortType::MotionSkeleton => v.get_arc().map_or_else(text, Preview::MotionSkeleton),
            PortType::Rig => v.get_arc().map_or_else(text, Preview::Rig),
            PortType::Animation => v.get_arc().map_or_else(text, Preview::Animation),
            PortType::Metrics => v.get_arc().map_or_else(text, Preview::Metrics),
            _ => text(),
        }
    }

    /// Number of frames (1 for static values).
    pub fn frames(&self) -> usize {
        match self {
            Preview::MeshSequence(s) => s.frames.len(),
            Preview::PointClouds(c) => c.frames.len(),
            Preview::Depth(d) => d.frames.len(),
            Preview::Trajectory(t) => t.positions.len(),
            Preview::MotionSkeleton(m) => m.frames(),
            Preview::Animation(a) => a.vertices.len().max(a.joint_positions.len()),
            _ => 1,
        }
        .max(1)
    }

    pub fn fps(&self) -> f64 {
        let f = match self {
            Preview::MeshSequence(s) => s.fps,
            Preview::PointClouds(c) => c.fps,
            Preview::Depth(d) => d.fps,
            Preview::Trajectory(t) => t.fps,
            Preview::MotionSkeleton(m) => m.fps,
            Preview::Animation(a) => a.fps,
            _ => 30.0,
        };
        if f.is_finite() && f > 0.0 {
            f
        } else {
            30.0
        }
    }

    /// Geometry of frame `f`. `surface` is the mesh feeding the node (if any): a trajectory is drawn as that
    /// mesh deforming, and skeletons and deformation graphs are drawn over it.
    pub fn frame(&self, f: usize, surface: Option<&TMesh>) -> Frame3 {
        let mut out = Frame3::default();
        let ghost = Color32::from_rgba_unmultiplied(150, 150, 170, 70);
        let under = |out: &mut Frame3| {
            if let Some(m) = surface {
                add_mesh(out, &m.positions, &m.triangles);
                out.mesh_color = Some(ghost);
            }
        };
        let bone = Color32::from_rgb(255, 200, 40);
        let joint = Color32::from_rgb(255, 90, 40);
        match self {
            Preview::Mesh(m) => add_mesh(&mut out, &m.positions, &m.triangles),
            Preview::MeshSequence(s) => {
                let pos = s.frames.get(f).unwrap_or(&s.mesh.positions);
                add_mesh(&mut out, pos, &s.mesh.triangles);
            }
            Preview::PointClouds(c) => {
                if let Some(fr) = c.frames.get(f) {
                    add_points(&mut out, &fr.points, Color32::from_rgb(120, 200, 255));
                }
            }
            Preview::DeformGraph(g) => {
                under(&mut out);
                add_points(&mut out, &g.nodes, Color32::from_rgb(120, 255, 160));
                for (i, es) in g.edges.iter().enumerate() {
                    for (j, _) in es {
                        let j = *j as usize;
                        if i < j {
                            if let (Some(a), Some(b)) = (g.nodes.get(i), g.nodes.get(j)) {
                                out.lines
                                    .push((p3(a), p3(b), Color32::from_rgb(80, 180, 120)));
                            }
                        }
                    }
                }
            }
            Preview::Trajectory(t) => {
                if let Some(p) = t.positions.get(f) {
                    match surface
                        .filter(|m| m.positions.len() == p.len() && !m.triangles.is_empty())
                    {
                        Some(m) => add_mesh(&mut out, p, &m.triangles),
                        None => add_points(&mut out, p, Color32::from_rgb(200, 160, 255)),
                    }
                }
            }
            Preview::CurveSkeleton(c) => {
                under(&mut out);
                add_points(&mut out, &c.nodes, joint);
                for e in &c.edges {
                    if let (Some(a), Some(b)) =
                        (c.nodes.get(e[0] as usize), c.nodes.get(e[1] as usize))
                    {
                        out.lines.push((p3(a), p3(b), bone));
                    }
                }
            }
            Preview::MotionSkeleton(m) => {
                // The source vertices skinned by the skeleton's own weights and bone motions (LBS).
                let step = m.rest_vertices.len().div_ceil(MAX_POINTS).max(1);
                let bt = m.bone_transforms.get(f);
                for (i, v) in m.rest_vertices.iter().enumerate().step_by(step) {
                    let p = match (bt, m.weights.get(i)) {
                        (Some(bt), Some(ws)) if !ws.is_empty() => {
                            let mut acc = V3::zeros();
                            let mut wsum = 0.0;
                            for (b, w) in ws {
                                if let Some(t) = bt.get(*b as usize) {
                                    acc += (t * nalgebra::Point3::from(*v)).coords * *w;
                                    wsum += *w;
                                }
                            }
                            if wsum > 1e-12 {
                                acc / wsum
                            } else {
                                *v
                            }
                        }
                        _ => *v,
                    };
                    out.points.push((p3(&p), Color32::from_gray(110)));
                }
                let j = m.joint_positions.get(f).unwrap_or(&m.joints);
                add_skeleton(&mut out, j, &m.parents, bone, joint);
            }
            Preview::Rig(r) => {
                add_mesh(&mut out, &r.mesh.positions, &r.mesh.triangles);
                add_skeleton(&mut out, &r.joints, &r.parents, bone, joint);
            }
            Preview::Animation(a) => {
                let v = a.vertices.get(f).unwrap_or(&a.rig.mesh.positions);
                add_mesh(&mut out, v, &a.rig.mesh.triangles);
                let j = a.joint_positions.get(f).unwrap_or(&a.rig.joints);
                add_skeleton(&mut out, j, &a.rig.parents, bone, joint);
            }
            Preview::Depth(_) | Preview::Metrics(_) | Preview::Text(_) => {}
        }
        out
    }

    /// Bounds over all frames' geometry (for framing the camera).
    pub fn bounds(&self) -> Option<(P3, P3)> {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        let n = self.frames();
        let step = (n / 3).max(1);
        for f in (0..n).step_by(step) {
            let fr = self.frame(f, None);
            let pts = fr
                .triangles
                .iter()
                .flat_map(|t| t.iter().copied())
                .chain(fr.points.iter().map(|p| p.0))
                .chain(fr.lines.iter().flat_map(|l| [l.0, l.1]));
            for p in pts {
                if p.iter().all(|x| x.is_finite()) {
                    for k in 0..3 {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                }
            }
        }
        (lo[0] <= hi[0]).then_some((lo, hi))
    }
}

fn p3(v: &V3) -> P3 {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn add_mesh(out: &mut Frame3, pos: &[V3], tris: &[[u32; 3]]) {
    let step = tris.len().div_ceil(MAX_TRIANGLES).max(1);
    for t in tris.iter().step_by(step) {
        let (Some(a), Some(b), Some(c)) = (
            pos.get(t[0] as usize),
            pos.get(t[1] as usize),
            pos.get(t[2] as usize),
        ) else {
            continue;
        };
        out.triangles.push([p3(a), p3(b), p3(c)]);
    }
    if tris.is_empty() {
        add_points(out, pos, Color32::from_gray(200));
    }
}

fn add_points(out: &mut Frame3, pts: &[V3], c: Color32) {
    let step = pts.len().div_ceil(MAX_POINTS).max(1);
    out.points
        .extend(pts.iter().step_by(step).map(|p| (p3(p), c)));
}

fn add_skeleton(
    out: &mut Frame3,
    j: &[V3],
    parents: &[Option<u32>],
    bone: Color32,
    joint: Color32,
) {
    for (i, p) in parents.iter().enumerate() {
        if let (Some(p), Some(a)) = (p, j.get(i)) {
            if let Some(b) = j.get(*p as usize) {
                out.lines.push((p3(b), p3(a), bone));
            }
        }
    }
    for p in j {
        out.points.push((p3(p), joint));
    }
}

/// Which output a node's viewport shows first (lower is better): the richest geometry.
fn rank(t: PortType) -> usize {
    const ORDER: [PortType; 14] = [
        PortType::Animation,
        PortType::MotionSkeleton,
        PortType::Rig,
        PortType::Trajectory,
        PortType::MeshSequence,
        PortType::CurveSkeleton,
        PortType::DeformGraph,
        PortType::Mesh,
        PortType::DepthVideo,
        PortType::PointClouds,
        PortType::Metrics,
        PortType::Camera,
        PortType::Scalar,
        PortType::Files,
    ];
    ORDER.iter().position(|x| *x == t).unwrap_or(ORDER.len())
}

/// The viewport's state between frames.
#[derive(Clone)]
pub struct Viewport {
    pub orbit: Orbit,
    pub frame: usize,
    pub playing: bool,
    pub looping: bool,
    pub flip_y: bool,
    /// Fractional frame clock for playback.
    clock: f64,
    /// Which value is framed (node, port, digest) so a new one re-frames the camera.
    framed: Option<(String, String, t4d_runtime::Digest)>,
    depth_tex: Option<((t4d_runtime::Digest, usize), egui::TextureHandle)>,
    /// The rasterised surface of the current frame.
    surface_tex: Option<egui::TextureHandle>,
    pub port: Option<String>,
    /// Distinguishes the widgets of two viewports side by side.
    pub salt: &'static str,
}

impl Default for Viewport {
    fn default() -> Self {
        Viewport {
            orbit: Orbit::default(),
            frame: 0,
            playing: true,
            looping: true,
            flip_y: false,
            clock: 0.0,
            framed: None,
            depth_tex: None,
            surface_tex: None,
            port: None,
            salt: "viewport",
        }
    }
}

impl Viewport {
    /// Frame the camera on `p`'s bounds.
    pub fn frame_on(&mut self, p: &Preview) {
        if let Some((lo, hi)) = p.bounds() {
            let mut c = [
                (lo[0] + hi[0]) * 0.5,
                (lo[1] + hi[1]) * 0.5,
                (lo[2] + hi[2]) * 0.5,
            ];
            if self.flip_y {
                c[1] = -c[1];
                c[2] = -c[2];
            }
            let r = 0.5 * dot(sub(hi, lo), sub(hi, lo)).sqrt();
            self.orbit.target = c;
            self.orbit.distance = (r / (self.orbit.fov_y * 0.5).tan() * 0.8).max(1e-3);
        }
    }

    /// Draw the viewport for node `node`'s outputs.
    pub fn show(
        &mut self,
        ui: &mut Ui,
        node: &str,
        outputs: &std::collections::BTreeMap<String, Value>,
        surface: Option<Arc<TMesh>>,
    ) {
        if outputs.is_empty() {
            ui.label(format!("`{node}` has no output to show yet."));
            return;
        }
        let port = self.port_picker(ui, outputs);
        self.port = Some(port.clone());
        let Some(v) = outputs.get(&port) else {
            return;
        };
        ui.label(egui::RichText::new(v.summary()).small());
        let preview = Preview::of(v);
        let key = (node.to_string(), port.clone(), v.digest());
        if self.framed.as_ref() != Some(&key) {
            self.frame_on(&preview);
            self.framed = Some(key);
            self.frame = self.frame.min(preview.frames() - 1);
        }
        let n = preview.frames();
        if n > 1 {
            self.timeline(ui, n, preview.fps());
        }
        match &preview {
            Preview::Text(t) => {
                ui.label(t);
                return;
            }
            Preview::Metrics(m) => {
                egui::Grid::new("metrics").striped(true).show(ui, |ui| {
                    for (k, x) in &m.values {
                        ui.label(k);
                        ui.label(format!("{x:.6}"));
                        ui.end_row();
                    }
                    for (k, s) in &m.series {
                        ui.label(k);
                        ui.label(format!("{} values", s.len()));
                        ui.end_row();
                    }
                });
                return;
            }
            Preview::Depth(d) => {
                self.show_depth(ui, d, v.digest());
                return;
            }
            _ => {}
        }
        self.show_3d(ui, &preview, surface.as_deref(), n);
    }

    /// The output picker (the remembered port, else the most viewable one), the "frame" button and the flip
    /// checkbox; returns the port to show.
    fn port_picker(
        &mut self,
        ui: &mut Ui,
        outputs: &std::collections::BTreeMap<String, Value>,
    ) -> String {
        let mut port = self
            .port
            .clone()
            .filter(|p| outputs.contains_key(p))
            .or_else(|| {
                outputs
                    .iter()
                    .min_by_key(|(_, v)| rank(v.port_type()))
                    .map(|(k, _)| k.clone())
            })
            .or_else(|| outputs.keys().next().cloned())
            .unwrap_or_default();
        ui.horizontal(|ui| {
            ui.label("output");
            egui::ComboBox::from_id_salt((self.salt, "port"))
                .selected_text(&port)
                .show_ui(ui, |ui| {
                    for k in outputs.keys() {
                        ui.selectable_value(&mut port, k.clone(), k);
                    }
                });
            if ui
                .button("frame")
                .on_hover_text("re-frame the camera")
                .clicked()
            {
                self.framed = None;
            }
            ui.checkbox(&mut self.flip_y, "flip")
                .on_hover_text("turn the data 180° about x (for y-down camera coordinates)");
        });
        port
    }

    /// The timeline of `n` frames (play / pause, loop, frame slider) and the playback clock at `fps`.
    fn timeline(&mut self, ui: &mut Ui, n: usize, fps: f64) {
        ui.horizontal(|ui| {
            if ui
                .button(if self.playing { "⏸" } else { "▶" })
                .on_hover_text("play / pause")
                .clicked()
            {
                self.playing = !self.playing;
            }
            ui.checkbox(&mut self.looping, "loop");
            let mut f = self.frame;
            if ui
                .add(egui::Slider::new(&mut f, 0..=n - 1).text("frame"))
                .changed()
            {
                self.frame = f;
                self.clock = f as f64;
                self.playing = false;
            }
        });
        if self.playing {
            let dt = ui.input(|i| i.stable_dt).min(0.1) as f64;
            self.clock += dt * fps;
            if self.clock >= n as f64 {
                if self.looping {
                    self.clock %= n as f64;
                } else {
                    self.clock = (n - 1) as f64;
                    self.playing = false;
                }
            }
            self.frame = (self.clock as usize).min(n - 1);
            ui.ctx().request_repaint();
        }
    }

    /// The 3D view of the current frame of `preview` (of `n` frames): orbit by dragging, zoom by scrolling,
    /// re-frame by double-clicking.
    fn show_3d(&mut self, ui: &mut Ui, preview: &Preview, surface: Option<&TMesh>, n: usize) {
        let size = ui.available_size().max(Vec2::new(100.0, 100.0));
        let (rect, resp) = ui.allocate_exact_size(size, Sense::click_and_drag());
        if resp.dragged() {
            let d = resp.drag_delta();
            self.orbit.yaw -= d.x * 0.01;
            self.orbit.pitch = (self.orbit.pitch + d.y * 0.01).clamp(-1.5, 1.5);
        }
        if resp.hovered() {
            let s = ui.input(|i| i.smooth_scroll_delta.y);
            if s != 0.0 {
                self.orbit.distance *= (-s * 0.002).exp();
            }
        }
        if resp.double_clicked() {
            self.framed = None;
        }
        let painter = ui.painter_at(rect);
        painter.rect_filled(rect, 4.0, Color32::from_gray(28));
        let mut fr = preview.frame(self.frame, surface);
        if self.flip_y {
            flip(&mut fr);
        }
        self.paint_surface(ui, &painter, rect, &mut fr);
        let view = View::new(&self.orbit, rect);
        paint(&painter, &view, &fr);
        if n > 1 {
            painter.text(
                rect.left_top() + Vec2::new(6.0, 4.0),
                egui::Align2::LEFT_TOP,
                format!("frame {} / {}", self.frame, n - 1),
                egui::FontId::monospace(12.0),
                Color32::from_gray(200),
            );
        }
    }

    /// Surfaces go through a CPU z-buffer into one texture (cheap for any GL, exact occlusion), painted into
    /// `rect`; the frame's triangles are then cleared, so that its lines and points are painted over it.
    fn paint_surface(&mut self, ui: &Ui, painter: &egui::Painter, rect: Rect, fr: &mut Frame3) {
        let ppp = ui.ctx().pixels_per_point();
        let (w, h) = (
            (rect.width() * ppp).round().max(1.0) as usize,
            (rect.height() * ppp).round().max(1.0) as usize,
        );
        if !fr.triangles.is_empty() {
            let pix_view = View::new(
                &self.orbit,
                Rect::from_min_size(Pos2::ZERO, Vec2::new(w as f32, h as f32)),
            );
            let img = rasterize(&pix_view, w, h, fr);
            match &mut self.surface_tex {
                Some(t) => t.set(img, egui::TextureOptions::LINEAR),
                None => {
                    self.surface_tex = Some(ui.ctx().load_texture(
                        "viewport-surface",
                        img,
                        egui::TextureOptions::LINEAR,
                    ))
                }
            }
            if let Some(t) = &self.surface_tex {
                painter.image(
                    t.id(),
                    rect,
                    Rect::from_min_max(Pos2::ZERO, Pos2::new(1.0, 1.0)),
                    Color32::WHITE,
                );
            }
            fr.triangles.clear();
        }
    }

    fn show_depth(&mut self, ui: &mut Ui, d: &DepthVideo, digest: t4d_runtime::Digest) {
        let (w, h) = (d.camera.width as usize, d.camera.height as usize);
        let Some(fr) = d.frames.get(self.frame) else {
            return;
        };
        if w == 0 || h == 0 || fr.depth.len() != w * h {
            ui.label("depth frame has the wrong size");
            return;
        }
        let key = (digest, self.frame);
        if self.depth_tex.as_ref().map(|t| t.0) != Some(key) {
            let valid = fr.depth.iter().filter(|z| z.is_finite() && **z > 0.0);
            let (lo, hi) = valid.fold((f32::INFINITY, 0.0f32), |(a, b), z| (a.min(*z), b.max(*z)));
            let span = (hi - lo).max(1e-6);
            let px: Vec<Color32> = fr
                .depth
                .iter()
                .map(|z| {
                    if z.is_finite() && *z > 0.0 {
                        let t = 1.0 - (z - lo) / span;
                        Color32::from_gray((40.0 + 215.0 * t) as u8)
                    } else {
                        Color32::from_rgb(10, 10, 30)
                    }
                })
                .collect();
            let img = egui::ColorImage::new([w, h], px);
            let tex = ui
                .ctx()
                .load_texture("depth-frame", img, egui::TextureOptions::NEAREST);
            self.depth_tex = Some((key, tex));
        }
        if let Some((_, t)) = &self.depth_tex {
            let avail = ui.available_size();
            let s = (avail.x / w as f32).min(avail.y / h as f32).max(0.05);
            ui.image((t.id(), Vec2::new(w as f32 * s, h as f32 * s)));
        }
    }
}

/// Turn a frame 180° about x (the viewport's "flip", for y-down camera coordinates).
fn flip(fr: &mut Frame3) {
    let f = |p: &mut P3| {
        p[1] = -p[1];
        p[2] = -p[2];
    };
    for t in &mut fr.triangles {
        t.iter_mut().for_each(f);
    }
    for l in &mut fr.lines {
        f(&mut l.0);
        f(&mut l.1);
    }
    for p in &mut fr.points {
        f(&mut p.0);
    }
}

/// Rasterise the frame's triangles into a `w` × `h` image with a z-buffer and flat two-sided Lambert shading
/// from a head light. A translucent mesh colour (e.g. a ghost surface under a skeleton) is blended without
/// writing depth.
pub fn rasterize(view: &View, w: usize, h: usize, fr: &Frame3) -> egui::ColorImage {
    let bg = Color32::from_gray(28);
    let mut color = vec![bg; w * h];
    let mut zbuf = vec![f32::INFINITY; w * h];
    let base = fr.mesh_color.unwrap_or(Color32::from_rgb(190, 170, 150));
    let opaque = base.a() == 255;
    for t in &fr.triangles {
        let (Some(a), Some(b), Some(c)) =
            (view.project(t[0]), view.project(t[1]), view.project(t[2]))
        else {
            continue;
        };
        let n = norm(cross(sub(t[1], t[0]), sub(t[2], t[0])));
        let shade = 0.25 + 0.75 * dot(n, view.fwd).abs();
        let (p0, p1, p2) = (a.0, b.0, c.0);
        let area = (p1.x - p0.x) * (p2.y - p0.y) - (p1.y - p0.y) * (p2.x - p0.x);
        if area.abs() < 1e-9 {
            continue;
        }
        let x0 = p0.x.min(p1.x).min(p2.x).floor().max(0.0) as usize;
        let x1 = (p0.x.max(p1.x).max(p2.x).ceil() as isize).min(w as isize - 1);
        let y0 = p0.y.min(p1.y).min(p2.y).floor().max(0.0) as usize;
        let y1 = (p0.y.max(p1.y).max(p2.y).ceil() as isize).min(h as isize - 1);
        if x1 < 0 || y1 < 0 {
            continue;
        }
        let (x1, y1) = (x1 as usize, y1 as usize);
        let r = (base.r() as f32 * shade) as u8;
        let g = (base.g() as f32 * shade) as u8;
        let bl = (base.b() as f32 * shade) as u8;
        let inv = 1.0 / area;
        for y in y0..=y1 {
            let py = y as f32 + 0.5;
            for x in x0..=x1 {
                let px = x as f32 + 0.5;
                let w0 = ((p1.x - px) * (p2.y - py) - (p1.y - py) * (p2.x - px)) * inv;
                let w1 = ((p2.x - px) * (p0.y - py) - (p2.y - py) * (p0.x - px)) * inv;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let z = w0 * a.1 + w1 * b.1 + w2 * c.1;
                let i = y * w + x;
                if z >= zbuf[i] {
                    continue;
                }
                if opaque {
                    zbuf[i] = z;
                    color[i] = Color32::from_rgb(r, g, bl);
                } else {
                    let al = base.a() as f32 / 255.0;
                    let d = color[i];
                    let mix = |s: u8, d: u8| (s as f32 * shade * al + d as f32 * (1.0 - al)) as u8;
                    color[i] = Color32::from_rgb(
                        mix(base.r(), d.r()),
                        mix(base.g(), d.g()),
                        mix(base.b(), d.b()),
                    );
                }
            }
        }
    }
    egui::ColorImage::new([w, h], color)
}

/// Paint one frame: triangles back to front with two-sided Lambert shading from a head light, then points,
/// then lines (skeletons stay visible over point clouds).
pub fn paint(painter: &egui::Painter, view: &View, fr: &Frame3) {
    let base = fr.mesh_color.unwrap_or(Color32::from_rgb(190, 170, 150));
    let mut tris: Vec<(f32, [Pos2; 3], f32)> = Vec::with_capacity(fr.triangles.len());
    for t in &fr.triangles {
        let (Some(a), Some(b), Some(c)) =
            (view.project(t[0]), view.project(t[1]), view.project(t[2]))
        else {
            continue;
        };
        let n = norm(cross(sub(t[1], t[0]), sub(t[2], t[0])));
        let lambert = dot(n, view.fwd).abs();
        let shade = 0.25 + 0.75 * lambert;
        tris.push(((a.1 + b.1 + c.1) / 3.0, [a.0, b.0, c.0], shade));
    }
    tris.sort_by(|x, y| y.0.total_cmp(&x.0));
    let mut mesh = Mesh::default();
    for (_, p, s) in &tris {
        let c = Color32::from_rgba_premultiplied(
            (base.r() as f32 * s) as u8,
            (base.g() as f32 * s) as u8,
            (base.b() as f32 * s) as u8,
            base.a(),
        );
        let i = mesh.vertices.len() as u32;
        for q in p {
            mesh.colored_vertex(*q, c);
        }
        mesh.add_triangle(i, i + 1, i + 2);
        if mesh.vertices.len() > 60_000 {
            painter.add(Shape::mesh(std::mem::take(&mut mesh)));
        }
    }
    if !mesh.vertices.is_empty() {
        painter.add(Shape::mesh(mesh));
    }
    let mut pts = Mesh::default();
    for (p, c) in &fr.points {
        if let Some((q, _)) = view.project(*p) {
            let r = 1.5;
            pts.add_colored_rect(Rect::from_center_size(q, Vec2::splat(2.0 * r)), *c);
            if pts.vertices.len() > 60_000 {
                painter.add(Shape::mesh(std::mem::take(&mut pts)));
            }
        }
    }
    if !pts.vertices.is_empty() {
        painter.add(Shape::mesh(pts));
    }
    for (a, b, c) in &fr.lines {
        if let (Some(a), Some(b)) = (view.project(*a), view.project(*b)) {
            painter.line_segment([a.0, b.0], Stroke::new(2.5, *c));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_puts_target_at_centre() {
        let o = Orbit {
            target: [1.0, 2.0, 3.0],
            ..Orbit::default()
        };
        let rect = Rect::from_min_size(Pos2::ZERO, Vec2::new(200.0, 100.0));
        let v = View::new(&o, rect);
        let (p, z) = v.project([1.0, 2.0, 3.0]).unwrap();
        assert!((p - rect.center()).length() < 1e-3);
        assert!((z - o.distance).abs() < 1e-4);
        // A point above the target projects above the centre.
        let (q, _) = v.project([1.0, 2.5, 3.0]).unwrap();
        assert!(q.y < rect.center().y);
    }

    #[test]
    fn rasterizer_keeps_the_nearest_surface() {
        let o = Orbit {
            yaw: 0.0,
            pitch: 0.0,
            distance: 5.0,
            ..Orbit::default()
        };
        let v = View::new(&o, Rect::from_min_size(Pos2::ZERO, Vec2::new(64.0, 64.0)));
        // A big far triangle and a small near one, both facing the camera.
        let mut fr = Frame3::default();
        fr.triangles
            .push([[-3.0, -3.0, -1.0], [3.0, -3.0, -1.0], [0.0, 3.0, -1.0]]);
        fr.triangles
            .push([[-0.5, -0.5, 1.0], [0.5, -0.5, 1.0], [0.0, 0.5, 1.0]]);
        fr.mesh_color = Some(Color32::from_rgb(200, 100, 50));
        let img = rasterize(&v, 64, 64, &fr);
        let c = img.pixels[32 * 64 + 32];
        assert_eq!((c.r(), c.g(), c.b()), (200, 100, 50));
        // The background shows outside both.
        assert_eq!(img.pixels[0], Color32::from_gray(28));
        // Both are drawn, front first then back, in either order the near one wins.
        fr.triangles.reverse();
        assert_eq!(rasterize(&v, 64, 64, &fr).pixels[32 * 64 + 32], c);
    }

    #[test]
    fn animation_preview_has_frames_and_geometry() {
        let mut a = Animation {
            fps: 30.0,
            ..Default::default()
        };
        a.rig.mesh.positions = vec![V3::zeros(), V3::x(), V3::y()];
        a.rig.mesh.triangles = vec![[0, 1, 2]];
        a.rig.joints = vec![V3::zeros(), V3::y()];
        a.rig.parents = vec![None, Some(0)];
        a.vertices = vec![a.rig.mesh.positions.clone(); 5];
        a.joint_positions = vec![a.rig.joints.clone(); 5];
        let p = Preview::Animation(Arc::new(a));
        assert_eq!(p.frames(), 5);
        let f = p.frame(3, None);
        assert_eq!(f.triangles.len(), 1);
        assert_eq!(f.lines.len(), 1);
        assert!(p.bounds().is_some());
    }
}

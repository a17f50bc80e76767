//! `t4d-editor [GRAPH]`: the visual graph editor.
//!
//! Options: `t4d-editor --help` (the `Args` struct below).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use t4d_editor::app::FrameStats;
use t4d_editor::{AppOptions, EditorApp};
use t4d_runtime::Cache;

/// Window size `WxH` in points.
fn parse_size(v: &str) -> Result<(f32, f32), String> {
    let (w, h) = v
        .split_once('x')
        .ok_or_else(|| format!("{v}: expected WxH"))?;
    let w: f32 = w.parse().map_err(|_| format!("{v}: bad width"))?;
    let h: f32 = h.parse().map_err(|_| format!("{v}: bad height"))?;
    if !(w.is_finite() && h.is_finite() && w > 0.0 && h > 0.0) {
        return Err(format!("{v}: width and height must be positive"));
    }
    Ok((w, h))
}

/// The visual graph editor.
#[derive(clap::Parser, Debug)]
#[command(name = "t4d-editor", version)]
struct Args {
    /// Graph file (.ron) to open
    graph: Option<PathBuf>,
    /// Keep the cache in memory only (default: `.t4d-cache` beside the graph, as the CLI)
    #[arg(long)]
    no_cache: bool,
    /// Do not reload when the graph file or its inputs change on disk
    #[arg(long)]
    no_watch: bool,
    /// Select a node (its output shows in the viewport)
    #[arg(long, value_name = "NODE")]
    select: Option<String>,
    /// Pin NODE's viewport beside the selected node's (side by side)
    #[arg(long, value_name = "NODE")]
    pin: Option<String>,
    /// Open the profiler panel
    #[arg(long)]
    profiler: bool,
    /// Window size in points
    #[arg(long, value_name = "WxH", value_parser = parse_size, default_value = "1600x900")]
    size: (f32, f32),
    /// Repaint continuously and report frame rates on stderr (overall and while NICP cooks), then quit when the
    /// evaluation is done or after SECS
    #[arg(long, value_name = "SECS")]
    measure_fps: Option<f64>,
    /// When the evaluation is done, wait --delay seconds, save a screenshot and quit
    #[arg(long, value_name = "PNG")]
    screenshot: Option<PathBuf>,
    /// Seconds to wait before the screenshot
    #[arg(long, value_name = "SECS", default_value_t = 2.0)]
    delay: f64,
    /// Take the screenshot this many seconds after start, done or not
    #[arg(long = "screenshot-at", value_name = "SECS")]
    shot_at: Option<f64>,
}

struct Shell {
    app: EditorApp,
    args: Args,
    start: Instant,
    done_at: Option<Instant>,
    shot_requested: bool,
    finished: bool,
    /// CPU time of each frame's UI code (without painting).
    ui_secs: Vec<f64>,
}

impl Shell {
    fn report_fps(&self) {
        let Some(s) = &self.app.stats else { return };
        for (busy, what) in [(true, "while NICP cooks"), (false, "otherwise")] {
            match s.summary(busy) {
                Some((n, min, med, p5)) => eprintln!(
                    "fps {what}: {n} frames, min {min:.1}, 5th percentile {p5:.1}, median {med:.1}, \
                     {:.1}% of frames at >= 30 fps",
                    100.0 * s.share_at_least(busy, 30.0)
                ),
                None => eprintln!("fps {what}: no frames"),
            }
        }
        if let Some(csv) = std::env::var_os("T4D_EDITOR_FRAMES_CSV") {
            let mut text = String::from("frame_s,nicp_cooking,ui_s\n");
            for (i, (dt, busy)) in s.samples.iter().enumerate() {
                let ui = self.ui_secs.get(i + 1).copied().unwrap_or(0.0);
                text.push_str(&format!("{dt:.5},{},{ui:.5}\n", u8::from(*busy)));
            }
            if let Err(e) = std::fs::write(&csv, text) {
                eprintln!("error: writing {}: {e}", csv.to_string_lossy());
            }
        }
        let mut u = self.ui_secs.clone();
        u.sort_by(f64::total_cmp);
        if let (Some(med), Some(max)) = (u.get(u.len() / 2), u.last()) {
            eprintln!(
                "UI code per frame (before painting): median {:.1} ms, max {:.1} ms",
                med * 1e3,
                max * 1e3
            );
        }
    }
}

impl eframe::App for Shell {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let t0 = Instant::now();
        self.app.ui(ui);
        self.ui_secs.push(t0.elapsed().as_secs_f64());
        let ctx = ui.ctx().clone();
        if self.finished {
            return;
        }
        if self.app.busy() {
            self.done_at = None;
        } else if self.done_at.is_none() {
            self.done_at = Some(Instant::now());
        }
        if let Some(limit) = self.args.measure_fps {
            ctx.request_repaint();
            let elapsed = self.start.elapsed().as_secs_f64();
            let done = self.done_at.is_some() && elapsed > 1.0;
            if done || elapsed > limit {
                self.report_fps();
                self.finished = true;
                ctx.send_viewport_cmd(egui::ViewportCommand::Close);
            }
        }
        if let Some(path) = self.args.screenshot.clone() {
            ctx.request_repaint_after(Duration::from_millis(50));
            let ready = match self.args.shot_at {
                Some(at) => self.start.elapsed().as_secs_f64() > at,
                None => self
                    .done_at
                    .is_some_and(|t| t.elapsed().as_secs_f64() > self.args.delay),
            };
            if ready && !self.shot_requested {
                self.shot_requested = true;
                ctx.send_viewport_cmd(egui::ViewportCommand::Screenshot(Default::default()));
            }
            let image = ui.input(|i| {
                i.raw.events.iter().find_map(|e| match e {
                    egui::Event::Screenshot { image, .. } => Some(image.clone()),
                    _ => None,
                })
            });
            if let Some(img) = image {
                match save_png(&path, &img) {
                    Ok(()) => eprintln!("saved {}", path.display()),
                    Err(e) => eprintln!("error: saving {}: {e}", path.display()),
                }
                self.finished = true;
                ctx.send_viewport_cmd(egui::ViewportCommand::Close);
            }
        }
    }
}

fn save_png(path: &std::path::Path, img: &egui::ColorImage) -> Result<(), String> {
    let [w, h] = img.size;
    let mut bytes = Vec::with_capacity(w * h * 3);
    for c in &img.pixels {
        bytes.extend_from_slice(&[c.r(), c.g(), c.b()]);
    }
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w as u32, h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::High);
        let mut wr = enc.write_header().map_err(|e| e.to_string())?;
        wr.write_image_data(&bytes).map_err(|e| e.to_string())?;
    }
    t4d_runtime::write_atomic(path, &out).map_err(|e| e.to_string())
}

fn main() {
    env_logger::Builder::new()
        .filter_level(log::LevelFilter::Warn)
        .parse_env("T4D_LOG")
        .format_timestamp(None)
        .init();
    // clap prints usage errors and exits with 2, --help and --version with 0.
    let args = <Args as clap::Parser>::parse();
    let registry = Arc::new(t4d_nodes::registry());
    let cache = if args.no_cache {
        Cache::memory_only()
    } else {
        let dir = args
            .graph
            .as_ref()
            .and_then(|g| g.parent())
            .map_or_else(
                || PathBuf::from("."),
                |p| {
                    if p.as_os_str().is_empty() {
                        PathBuf::from(".")
                    } else {
                        p.to_path_buf()
                    }
                },
            )
            .join(".t4d-cache");
        Cache::with_disk(dir)
    };
    let mut app = EditorApp::new(
        registry,
        AppOptions {
            cache: Arc::new(cache),
            watch: !args.no_watch,
            recent_file: recent_file(),
        },
    );
    if let Some(g) = &args.graph {
        app.open(g);
    }
    if let Some(s) = &args.select {
        if app.model.graph.nodes.contains_key(s) {
            app.model.selected = Some(s.clone());
        } else {
            eprintln!("warning: --select {s}: no such node");
        }
    }
    if let Some(p) = &args.pin {
        if app.model.graph.nodes.contains_key(p) {
            let mut v = app.viewport.clone();
            v.salt = "pinned";
            app.pinned = Some((p.clone(), v));
        } else {
            eprintln!("warning: --pin {p}: no such node");
        }
    }
    app.profiler.open = args.profiler;
    if args.measure_fps.is_some() {
        app.stats = Some(FrameStats::default());
    }
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("t4d-editor")
            .with_inner_size([args.size.0, args.size.1]),
        ..Default::default()
    };
    let shell = Shell {
        app,
        args,
        start: Instant::now(),
        done_at: None,
        shot_requested: false,
        finished: false,
        ui_secs: Vec::new(),
    };
    if let Err(e) = eframe::run_native(
        "t4d-editor",
        options,
        Box::new(move |_cc| Ok(Box::new(shell))),
    ) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

/// The recent-files list's place (`T4D_EDITOR_RECENT` overrides it; empty = keep none).
fn recent_file() -> Option<std::path::PathBuf> {
    match std::env::var_os("T4D_EDITOR_RECENT") {
        Some(v) if v.is_empty() => None,
        Some(v) => Some(v.into()),
        None => t4d_editor::recent::default_file(),
    }
}

//! The editor window: toolbar, palette, canvas, inspector, viewport and problems, wired to the model, the
//! evaluation worker and the file watcher.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use egui::{Color32, RichText, Ui};
use t4d_runtime::{Cache, Registry};

use crate::canvas::Canvas;
use crate::model::{Badge, EditorModel, UpdateMode};
use crate::viewport::Viewport;
use crate::watch::FileWatch;
use crate::worker::{FromWorker, Worker};

/// How the app is set up.
pub struct AppOptions {
    pub cache: Arc<Cache>,
    /// Watch the graph file and its inputs for changes.
    pub watch: bool,
    /// Where the recent-files list is kept (`None`: in memory only, e.g. tests).
    pub recent_file: Option<PathBuf>,
}

impl Default for AppOptions {
    fn default() -> Self {
        AppOptions {
            cache: Arc::new(Cache::memory_only()),
            watch: false,
            recent_file: None,
        }
    }
}

/// Frame-time statistics (for `--measure-fps`).
#[derive(Default, Clone, Debug)]
pub struct FrameStats {
    pub last: Option<Instant>,
    /// (frame time in s, whether a NICP node was cooking during the frame).
    pub samples: Vec<(f64, bool)>,
}

impl FrameStats {
    pub fn tick(&mut self, busy: bool) {
        let now = Instant::now();
        if let Some(t) = self.last {
            self.samples
                .push((now.duration_since(t).as_secs_f64(), busy));
        }
        self.last = Some(now);
    }
    /// Share of the frames (where `busy` matches) that took at most `1 / fps`.
    pub fn share_at_least(&self, busy: bool, fps: f64) -> f64 {
        let (mut n, mut ok) = (0usize, 0usize);
        for s in self.samples.iter().filter(|s| s.1 == busy) {
            n += 1;
            ok += usize::from(s.0 <= 1.0 / fps);
        }
        ok as f64 / n.max(1) as f64
    }

    /// (frames, min fps, median fps, 5th-percentile fps) over the samples where `busy` matches.
    pub fn summary(&self, busy: bool) -> Option<(usize, f64, f64, f64)> {
        let mut dts: Vec<f64> = self
            .samples
            .iter()
            .filter(|s| s.1 == busy)
            .map(|s| s.0)
            .collect();
        if dts.is_empty() {
            return None;
        }
        dts.sort_by(f64::total_cmp);
        let n = dts.len();
        let max_dt = dts[n - 1];
        let med = dts[n / 2];
        let p95 = dts[((n as f64 * 0.95) as usize).min(n - 1)];
        Some((n, 1.0 / max_dt, 1.0 / med, 1.0 / p95))
    }
}

type Wake = Arc<Mutex<Option<egui::Context>>>;

/// The editor application (usable from eframe and from egui_kittest).
pub struct EditorApp {
    pub model: EditorModel,
    pub canvas: Canvas,
    pub viewport: Viewport,
    worker: Worker,
    watch: Option<FileWatch>,
    wake: Wake,
    /// Generation of the latest submitted evaluation.
    pub submitted_gen: u64,
    submitted_rev: u64,
    running: bool,
    search: String,
    open_path: String,
    save_path: String,
    /// Text of the file as last loaded or saved (so our own saves do not trigger a reload).
    disk_text: Option<String>,
    /// The file changed on disk while there were unsaved edits.
    disk_changed: bool,
    pub stats: Option<FrameStats>,
    /// Every node id that cooked since this was last cleared (tests).
    pub cooked_log: Vec<String>,
    /// Every event the evaluator sent since this was last cleared (tests).
    pub event_log: Vec<t4d_runtime::Event>,
    pub profiler: crate::profiler::Profiler,
    /// The last copied nodes (graph RON), also put on the system clipboard.
    pub clipboard: Option<String>,
    /// A pinned viewport (node id and its view), shown beside the selected node's.
    pub pinned: Option<(String, Viewport)>,
    /// The file dialog (pure egui) and what its pick is for.
    pub dialog: egui_file_dialog::FileDialog,
    pub dialog_for: Option<DialogFor>,
    /// The folder dialogs open in (default: the graph's folder).
    pub dialog_dir: Option<PathBuf>,
    pub recent: crate::recent::Recent,
}

/// `path` relative to `base` when it lies inside it (so the graph stays movable), else as given.
pub fn relative_to(base: &Path, path: &Path) -> String {
    // A file to be written need not exist yet: canonicalise its folder.
    let abs = |p: &Path| {
        std::fs::canonicalize(p).unwrap_or_else(|_| match (p.parent(), p.file_name()) {
            (Some(d), Some(f)) => {
                std::fs::canonicalize(d).map_or_else(|_| p.to_path_buf(), |d| d.join(f))
            }
            _ => p.to_path_buf(),
        })
    };
    let (b, p) = (abs(base), abs(path));
    match p.strip_prefix(&b) {
        Ok(r) if !r.as_os_str().is_empty() => r.display().to_string(),
        _ => path.display().to_string(),
    }
}

/// What a file dialog's pick is for.
#[derive(Clone, Debug, PartialEq)]
pub enum DialogFor {
    Open,
    SaveAs,
    /// A path param (node id, param name).
    Param(String, String),
}

/// Under a view: the evaluation metrics among the outputs (PJE, RE, LPE and their ratios to the floor, strain).
fn metrics_line(ui: &mut Ui, outs: &std::collections::BTreeMap<String, t4d_runtime::Value>) {
    const KEYS: [&str; 6] = [
        "pje",
        "re",
        "lpe",
        "re_ratio",
        "lpe_ratio",
        "strain_p99_mean",
    ];
    for v in outs.values() {
        let Some(m) = v.get::<t4d_nodes::types::Metrics>() else {
            continue;
        };
        let shown: Vec<String> = KEYS
            .iter()
            .filter_map(|k| m.values.get(*k).map(|x| format!("{k} {x:.3}")))
            .collect();
        if !shown.is_empty() {
            ui.label(RichText::new(shown.join("  ")).small());
        }
    }
}

impl EditorApp {
    pub fn new(registry: Arc<Registry>, opts: AppOptions) -> EditorApp {
        let wake: Wake = Arc::new(Mutex::new(None));
        let w = wake.clone();
        let wake_fn: Arc<dyn Fn() + Send + Sync> = Arc::new(move || {
            if let Ok(c) = w.lock() {
                if let Some(c) = c.as_ref() {
                    c.request_repaint();
                }
            }
        });
        let worker = Worker::spawn(registry.clone(), opts.cache.clone(), wake_fn.clone());
        let watch = opts.watch.then(|| FileWatch::new(wake_fn));
        EditorApp {
            model: EditorModel::new(registry),
            canvas: Canvas::new(),
            viewport: Viewport::default(),
            worker,
            watch,
            wake,
            submitted_gen: 0,
            submitted_rev: 0,
            running: false,
            search: String::new(),
            open_path: String::new(),
            save_path: String::new(),
            disk_text: None,
            disk_changed: false,
            stats: None,
            cooked_log: Vec::new(),
            event_log: Vec::new(),
            profiler: crate::profiler::Profiler::default(),
            clipboard: None,
            pinned: None,
            dialog: egui_file_dialog::FileDialog::new(),
            dialog_for: None,
            dialog_dir: None,
            recent: crate::recent::Recent::load(opts.recent_file.clone()),
        }
    }

    /// Open a graph file (errors are shown in the problems panel, never fatal).
    pub fn open(&mut self, path: &Path) {
        self.model.open(path);
        self.disk_text = std::fs::read_to_string(path).ok();
        self.disk_changed = false;
        self.open_path = path.display().to_string();
        self.save_path = self.open_path.clone();
        self.canvas.reset();
        self.rewatch(&Default::default());
        if self.model.load_errors.is_empty() {
            self.remember(path);
        }
    }

    fn remember(&mut self, path: &Path) {
        if let Err(e) = self.recent.add(path) {
            self.model.message = Some((e, true));
        }
    }

    pub fn save_as(&mut self, path: &Path) {
        let inside = !self.model.outer.is_empty();
        match self.model.save_as(path) {
            Ok(()) if inside => {
                // The group file is among the evaluated graph's inputs: the watcher would see our own save.
                self.submitted_rev = 0;
            }
            Ok(()) => {
                self.disk_text = std::fs::read_to_string(path).ok();
                self.disk_changed = false;
                self.rewatch(&Default::default());
                self.remember(path);
            }
            Err(e) => self.model.message = Some((e, true)),
        }
    }

    /// Show the inside of the group node `id` (see [`EditorModel::enter_group`]).
    pub fn enter_group(&mut self, id: &str) {
        match self.model.enter_group(id) {
            Ok(()) => self.show_level(),
            Err(e) => self.model.message = Some((e, true)),
        }
    }

    /// After moving into or out of a group: a fresh canvas, and the save box shows the file now edited.
    fn show_level(&mut self) {
        self.canvas.reset();
        self.save_path = self
            .model
            .path
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_default();
    }

    /// Go back out to breadcrumb level `depth` (0: the outermost graph). Refused while the group shown has
    /// unsaved edits, unless `discard`.
    pub fn leave_to(&mut self, depth: usize, discard: bool) {
        while self.model.outer.len() > depth {
            if let Err(e) = self.model.leave_group(discard) {
                self.model.message = Some((e, true));
                break;
            }
        }
        self.show_level();
    }

    /// The breadcrumb bar over the canvas inside a group: `graph.ron › skeleton (skeleton/ours.ron)`.
    fn breadcrumb(&mut self, ui: &mut Ui) {
        let crumbs = self.model.breadcrumb();
        let mut go = None;
        ui.horizontal(|ui| {
            for (k, c) in crumbs.iter().enumerate() {
                if k > 0 {
                    ui.label("›");
                }
                if k + 1 == crumbs.len() {
                    ui.label(RichText::new(c).strong());
                } else if ui.link(c).on_hover_text("go back out").clicked() {
                    go = Some(k);
                }
            }
            if self.model.dirty {
                ui.separator();
                ui.colored_label(Color32::YELLOW, "unsaved: Save writes the group file");
                if ui
                    .button("Discard and go back")
                    .on_hover_text("drop the unsaved edits inside this group")
                    .clicked()
                {
                    self.leave_to(crumbs.len() - 2, true);
                }
            } else {
                ui.label(
                    RichText::new("edits inside take effect when saved")
                        .small()
                        .weak(),
                );
            }
        });
        if let Some(k) = go {
            self.leave_to(k, false);
        }
    }

    fn rewatch(&mut self, inputs: &std::collections::BTreeSet<PathBuf>) {
        if let Some(w) = self.watch.as_mut() {
            w.set(self.model.root_path(), inputs);
        }
    }

    /// Whether an evaluation is in flight.
    pub fn busy(&self) -> bool {
        self.running
    }

    /// Send the evaluable part of the graph to the worker.
    pub fn evaluate_now(&mut self) {
        let (g, why) = self.model.evaluable();
        self.model.begin_evaluation(&why);
        self.submitted_gen += 1;
        self.submitted_rev = self.model.eval_rev;
        self.running = true;
        self.worker.submit(self.submitted_gen, g);
    }

    fn handle(&mut self, m: FromWorker) {
        match m {
            FromWorker::Started(_) => {}
            FromWorker::Event(g, e) => {
                if g == self.submitted_gen {
                    if let t4d_runtime::Event::Cooked { node, .. } = &e {
                        self.cooked_log.push(node.clone());
                    }
                    self.model.apply_event(&e);
                    self.event_log.push(e);
                }
            }
            FromWorker::Done(g, r) => {
                if g == self.submitted_gen {
                    self.running = false;
                    let inputs = r
                        .as_ref()
                        .map(|r| r.input_files.clone())
                        .unwrap_or_default();
                    self.model.finish_evaluation(g, r);
                    self.rewatch(&inputs);
                }
            }
        }
    }

    /// Apply worker messages and file changes; submit an evaluation when auto mode sees a change.
    pub fn pump(&mut self) {
        for m in self.worker.poll() {
            self.handle(m);
        }
        if let Some(w) = &self.watch {
            let c = w.poll();
            if c.graph {
                self.on_graph_file_changed();
            }
            if c.inputs {
                // Input files changed: the evaluator re-hashes them, so re-submitting re-cooks what they feed.
                // A group file may be among them: the graph loads its groups again.
                self.model.reload_root_groups();
                self.submitted_rev = 0;
            }
        }
        if self.model.mode == UpdateMode::Auto && self.submitted_rev != self.model.eval_rev {
            self.evaluate_now();
        }
    }

    fn on_graph_file_changed(&mut self) {
        let Some(path) = self.model.root_path().map(Path::to_path_buf) else {
            return;
        };
        let text = std::fs::read_to_string(&path).ok();
        if text.is_none() || text == self.disk_text {
            return;
        }
        if self.model.dirty || !self.model.outer.is_empty() {
            self.disk_changed = true;
            self.model.message = Some((
                format!(
                    "{} changed on disk (you have unsaved edits)",
                    path.display()
                ),
                true,
            ));
        } else {
            let sel = self.model.selected.clone();
            self.open(&path);
            if sel
                .as_ref()
                .is_some_and(|s| self.model.graph.nodes.contains_key(s))
            {
                self.model.selected = sel;
            }
            self.model.message = Some((format!("reloaded {}", path.display()), false));
        }
    }

    /// Wait (pumping) until no evaluation is in flight, up to `timeout`. For tests and batch modes.
    pub fn wait_idle(&mut self, timeout: Duration) -> bool {
        let end = Instant::now() + timeout;
        self.pump();
        while self.running {
            let left = end.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return false;
            }
            if let Some(m) = self
                .worker
                .recv_timeout(left.min(Duration::from_millis(50)))
            {
                self.handle(m);
            }
            self.pump();
        }
        true
    }

    /// The mesh feeding node `id` (its first wired input carrying a Mesh), for drawing under its output.
    fn input_mesh(&self, id: &str) -> Option<Arc<t4d_nodes::types::Mesh>> {
        self.model
            .graph
            .wires
            .iter()
            .filter(|w| w.to.node == id)
            .find_map(|w| {
                self.model
                    .outputs_of(&w.from.node)?
                    .get(&w.from.port)?
                    .get_arc::<t4d_nodes::types::Mesh>()
            })
    }

    /// Is any NICP node cooking right now?
    pub fn nicp_cooking(&self) -> bool {
        self.model.states.iter().any(|(id, s)| {
            matches!(s.badge, Badge::Cooking { .. })
                && self
                    .model
                    .graph
                    .nodes
                    .get(id)
                    .is_some_and(|n| n.type_name == "NICP")
        })
    }

    /// One frame of UI.
    pub fn ui(&mut self, ui: &mut Ui) {
        if let Ok(mut w) = self.wake.lock() {
            if w.is_none() {
                *w = Some(ui.ctx().clone());
            }
        }
        self.pump();
        if let Some(s) = self.stats.as_mut() {
            let busy = self.running
                && self.model.states.iter().any(|(id, st)| {
                    matches!(st.badge, Badge::Cooking { .. })
                        && self
                            .model
                            .graph
                            .nodes
                            .get(id)
                            .is_some_and(|n| n.type_name == "NICP")
                });
            s.tick(busy);
        }
        // Undo/redo: a held pointer button keeps a drag (slider, node) one step.
        let held = ui.input(|i| i.pointer.any_down());
        self.model.history.set_gesture(held);
        // Not while a text field has the keyboard: it has its own undo.
        let typing = ui.memory(|m| m.focused().is_some());
        let (undo, redo) = if typing {
            (false, false)
        } else {
            ui.input_mut(|i| {
                let redo = i.consume_key(
                    egui::Modifiers::COMMAND | egui::Modifiers::SHIFT,
                    egui::Key::Z,
                ) || i.consume_key(egui::Modifiers::COMMAND, egui::Key::Y);
                let undo = i.consume_key(egui::Modifiers::COMMAND, egui::Key::Z);
                (undo, redo)
            })
        };
        if redo {
            self.model.redo();
        } else if undo {
            self.model.undo();
        }
        if !typing {
            self.clipboard_keys(ui);
        }
        egui::Panel::top("toolbar").show(ui, |ui| self.toolbar(ui));
        self.file_dialogs(ui);
        egui::Panel::bottom("status")
            .resizable(true)
            .default_size(90.0)
            .show(ui, |ui| self.status(ui));
        egui::Panel::left("palette")
            .resizable(true)
            .default_size(190.0)
            .show(ui, |ui| self.palette(ui));
        egui::Panel::right("inspector")
            .resizable(true)
            .default_size(480.0)
            .show(ui, |ui| {
                let h = ui.available_height();
                egui::ScrollArea::vertical()
                    .id_salt("inspector-scroll")
                    .max_height(h * 0.42)
                    .show(ui, |ui| crate::inspector::show(ui, &mut self.model));
                ui.separator();
                self.viewports(ui);
            });
        let open_key = crate::inspector::open_group_key();
        if let Some(id) = ui.ctx().data_mut(|d| d.remove_temp::<String>(open_key)) {
            self.enter_group(&id);
        }
        egui::CentralPanel::default().show(ui, |ui| {
            if !self.model.outer.is_empty() {
                self.breadcrumb(ui);
                ui.separator();
            }
            self.canvas.show(ui, &mut self.model);
        });
        if let Some(id) = self.canvas.open_request.take() {
            self.enter_group(&id);
        }
        let mut open = self.profiler.open;
        egui::Window::new("Profiler")
            .open(&mut open)
            .default_size([620.0, 320.0])
            .show(ui.ctx(), |ui| self.profiler.show(ui, &mut self.model));
        self.profiler.open = open;
        if self.running {
            // Keep badges moving while the worker reports progress.
            ui.ctx().request_repaint_after(Duration::from_millis(100));
        }
    }

    /// The viewport of the selected node, and beside it the pinned one (same camera, same timeline frame).
    fn viewports(&mut self, ui: &mut Ui) {
        let selected = self.model.selected.clone();
        ui.horizontal(|ui| {
            ui.label(RichText::new("Viewport").strong());
            match (&self.pinned, &selected) {
                (Some((p, _)), _)
                    if ui
                        .button(format!("unpin `{p}`"))
                        .on_hover_text("back to one view")
                        .clicked() =>
                {
                    self.pinned = None;
                }
                (None, Some(id))
                    if ui
                        .button("pin")
                        .on_hover_text(
                            "keep this view; select another node to see both side by side",
                        )
                        .clicked() =>
                {
                    let mut v = self.viewport.clone();
                    v.salt = "pinned";
                    self.pinned = Some((id.clone(), v));
                }
                _ => {}
            }
        });
        let Some(id) = selected else {
            ui.label("Select a node to see its output.");
            return;
        };
        let outs = self.model.outputs_of(&id).cloned().unwrap_or_default();
        let surface = self.input_mesh(&id);
        let pinned_id = self.pinned.as_ref().map(|p| p.0.clone());
        match pinned_id {
            Some(pid) if pid != id => {
                let pouts = self.model.outputs_of(&pid).cloned().unwrap_or_default();
                let psurface = self.input_mesh(&pid);
                let Some((_, pv)) = self.pinned.as_mut() else {
                    return;
                };
                pv.playing = false; // one clock: the selected view's
                let main = &mut self.viewport;
                ui.columns(2, |cols| {
                    // The selected view first (it advances the timeline), then the pinned one in step with it;
                    // whichever view the user moves leads, the other follows.
                    cols[1].label(format!("`{id}`"));
                    let (o, f) = (main.orbit, main.frame);
                    main.show(&mut cols[1], &id, &outs, surface);
                    metrics_line(&mut cols[1], &outs);
                    if main.orbit != o {
                        pv.orbit = main.orbit;
                    }
                    if main.frame != f {
                        pv.frame = main.frame;
                    }
                    cols[0].label(format!("pinned `{pid}`"));
                    let (o, f) = (pv.orbit, pv.frame);
                    pv.show(&mut cols[0], &pid, &pouts, psurface);
                    metrics_line(&mut cols[0], &pouts);
                    if pv.orbit != o {
                        main.orbit = pv.orbit;
                    } else {
                        pv.orbit = main.orbit;
                    }
                    if pv.frame != f {
                        main.frame = pv.frame;
                    } else {
                        pv.frame = main.frame;
                    }
                });
            }
            _ => {
                self.viewport.show(ui, &id, &outs, surface);
                metrics_line(ui, &outs);
            }
        }
    }

    /// The nodes an edit command applies to: the canvas selection, else the inspected node.
    pub fn selection(&self) -> Vec<String> {
        let s = self.canvas.selected_ids();
        if s.is_empty() {
            self.model.selected.iter().cloned().collect()
        } else {
            s
        }
    }

    /// Ctrl+C / Ctrl+V / Ctrl+D and Delete on the selected nodes (the platform's copy and paste events too).
    fn clipboard_keys(&mut self, ui: &mut Ui) {
        let (copy, paste, dup, del) = ui.input_mut(|i| {
            let mut copy = i.consume_key(egui::Modifiers::COMMAND, egui::Key::C);
            let mut paste: Option<Option<String>> = i
                .consume_key(egui::Modifiers::COMMAND, egui::Key::V)
                .then_some(None);
            i.events.retain(|e| match e {
                egui::Event::Copy => {
                    copy = true;
                    false
                }
                egui::Event::Paste(t) if t.trim_start().starts_with('(') => {
                    paste = Some(Some(t.clone()));
                    false
                }
                _ => true,
            });
            let dup = i.consume_key(egui::Modifiers::COMMAND, egui::Key::D);
            let del = i.consume_key(egui::Modifiers::NONE, egui::Key::Delete);
            (copy, paste, dup, del)
        });
        let sel = self.selection();
        if copy {
            if let Some(t) = self.model.copy_nodes(&sel) {
                ui.ctx().copy_text(t.clone());
                self.model.message = Some((format!("copied {} node(s)", sel.len()), false));
                self.clipboard = Some(t);
            }
        }
        if let Some(text) = paste {
            if let Some(t) = text.or_else(|| self.clipboard.clone()) {
                if let Err(e) = self.model.paste_nodes(&t, [60.0, 60.0]) {
                    self.model.message = Some((e, true));
                }
            }
        }
        if dup {
            if let Err(e) = self.model.duplicate_nodes(&sel) {
                self.model.message = Some((e, true));
            }
        }
        if del {
            self.model.remove_nodes(&sel);
        }
    }

    /// Open a file dialog for `what`: graph files for Open / Save As; for a path param, files with the
    /// extension of its current value (inputs) or a save dialog (outputs).
    pub fn open_dialog(&mut self, what: DialogFor) {
        let dir = self.dialog_dir.clone().unwrap_or_else(|| {
            let b = self.model.graph.base_dir.clone();
            if b.as_os_str().is_empty() {
                PathBuf::from(".")
            } else {
                b
            }
        });
        let mut d = egui_file_dialog::FileDialog::new().initial_directory(dir);
        let save = match &what {
            DialogFor::Open => {
                d = d
                    .add_file_filter_extensions("graphs (*.ron)", vec!["ron"])
                    .default_file_filter("graphs (*.ron)");
                false
            }
            DialogFor::SaveAs => {
                d = d
                    .add_save_extension("graph (*.ron)", "ron")
                    .default_save_extension("graph (*.ron)");
                true
            }
            DialogFor::Param(node, param) => {
                let cur = match self.model.param(node, param) {
                    Some(t4d_runtime::ParamValue::Str(s)) => s,
                    _ => String::new(),
                };
                let output =
                    self.model.param_kind(node, param) == Some(t4d_runtime::ParamKind::OutputPath);
                let ext = Path::new(&cur)
                    .extension()
                    .and_then(|e| e.to_str())
                    .map(str::to_lowercase);
                if let Some(e) = ext {
                    let name = format!("*.{e}");
                    d = if output {
                        d.add_save_extension(&name, &e)
                            .default_save_extension(&name)
                    } else {
                        let filter = egui_file_dialog::Filter::new(move |p: &Path| {
                            p.extension()
                                .and_then(|x| x.to_str())
                                .is_some_and(|x| x.eq_ignore_ascii_case(&e))
                        });
                        d.add_file_filter(&name, filter).default_file_filter(&name)
                    };
                }
                if let Some(f) = Path::new(&cur).file_name().and_then(|f| f.to_str()) {
                    d = d.default_file_name(f);
                }
                output
            }
        };
        self.dialog = d;
        if save {
            self.dialog.save_file();
        } else {
            self.dialog.pick_file();
        }
        self.dialog_for = Some(what);
    }

    /// Show the open dialog, take requests from the inspector, and apply a pick.
    fn file_dialogs(&mut self, ui: &mut Ui) {
        let key = crate::inspector::path_dialog_key();
        if let Some((node, param)) = ui
            .ctx()
            .data_mut(|d| d.remove_temp::<(String, String)>(key))
        {
            self.open_dialog(DialogFor::Param(node, param));
        }
        self.dialog.update(ui.ctx());
        let Some(path) = self.dialog.take_picked() else {
            return;
        };
        match self.dialog_for.take() {
            Some(DialogFor::Open) => {
                self.open_path = path.display().to_string();
                self.open(&path);
            }
            Some(DialogFor::SaveAs) => {
                self.save_path = path.display().to_string();
                self.save_as(&path);
            }
            Some(DialogFor::Param(node, param)) => {
                let v =
                    t4d_runtime::ParamValue::Str(relative_to(&self.model.graph.base_dir, &path));
                if let Err(e) = self.model.set_param(&node, &param, v) {
                    self.model.message = Some((e, true));
                }
            }
            None => {}
        }
    }

    fn toolbar(&mut self, ui: &mut Ui) {
        ui.horizontal(|ui| {
            ui.label("graph");
            ui.add(egui::TextEdit::singleline(&mut self.open_path).desired_width(260.0));
            if ui.button("Open").clicked() {
                let p = PathBuf::from(self.open_path.trim());
                self.open(&p);
            }
            if ui
                .button("Open…")
                .on_hover_text("choose a graph file")
                .clicked()
            {
                self.open_dialog(DialogFor::Open);
            }
            let mut reopen = None;
            ui.add_enabled_ui(!self.recent.paths.is_empty(), |ui| {
                ui.menu_button("Recent", |ui| {
                    for p in &self.recent.paths {
                        if ui.button(p.display().to_string()).clicked() {
                            reopen = Some(p.clone());
                        }
                    }
                });
            });
            if let Some(p) = reopen {
                self.open(&p);
            }
            if ui
                .add_enabled(self.model.path.is_some(), egui::Button::new("Reload"))
                .clicked()
            {
                if let Some(p) = self.model.root_path().map(Path::to_path_buf) {
                    self.open(&p);
                }
            }
            ui.separator();
            ui.add(egui::TextEdit::singleline(&mut self.save_path).desired_width(220.0));
            let save = ui.button(if self.model.dirty { "Save*" } else { "Save" });
            if save.clicked() && !self.save_path.trim().is_empty() {
                let p = PathBuf::from(self.save_path.trim());
                self.save_as(&p);
            }
            if ui
                .button("Save As…")
                .on_hover_text("choose where to save")
                .clicked()
            {
                self.open_dialog(DialogFor::SaveAs);
            }
            ui.separator();
            if ui
                .add_enabled(self.model.can_undo(), egui::Button::new("Undo"))
                .on_hover_text("undo the last edit (Ctrl+Z)")
                .clicked()
            {
                self.model.undo();
            }
            if ui
                .add_enabled(self.model.can_redo(), egui::Button::new("Redo"))
                .on_hover_text("redo (Ctrl+Shift+Z or Ctrl+Y)")
                .clicked()
            {
                self.model.redo();
            }
            ui.separator();
            ui.label("update");
            ui.selectable_value(&mut self.model.mode, UpdateMode::Auto, "auto");
            ui.selectable_value(&mut self.model.mode, UpdateMode::Manual, "manual");
            let stale = self.submitted_rev != self.model.eval_rev;
            if ui
                .add(egui::Button::new(if stale { "Run ●" } else { "Run" }))
                .on_hover_text("evaluate now")
                .clicked()
            {
                self.evaluate_now();
            }
            if ui
                .add_enabled(self.running, egui::Button::new("Cancel"))
                .clicked()
            {
                self.worker.cancel();
            }
            ui.toggle_value(&mut self.profiler.open, "Profiler")
                .on_hover_text("per-node cook counts, times, cache state and output sizes");
            if ui
                .button("Fit")
                .on_hover_text("fit the graph in view")
                .clicked()
            {
                self.canvas.fit_requested = true;
            }
            if self.running {
                ui.spinner();
                ui.label("evaluating…");
            }
        });
    }

    fn palette(&mut self, ui: &mut Ui) {
        ui.label(RichText::new("Nodes").strong());
        ui.horizontal(|ui| {
            let l = ui.label("search");
            ui.add(
                egui::TextEdit::singleline(&mut self.search)
                    .hint_text("name, category, doc")
                    .desired_width(f32::INFINITY),
            )
            .labelled_by(l.id);
        });
        let pal = self.model.palette(&self.search);
        egui::ScrollArea::vertical().show(ui, |ui| {
            for (cat, types) in pal {
                egui::CollapsingHeader::new(cat)
                    .default_open(true)
                    .show(ui, |ui| {
                        for t in types {
                            let doc = self.model.type_info(t).map_or("", |i| i.doc);
                            let label = crate::canvas::type_label(t);
                            if ui.button(label).on_hover_text(doc).clicked() {
                                // Drop new nodes to the right of the existing ones.
                                let x = self
                                    .model
                                    .graph
                                    .layout
                                    .values()
                                    .map(|p| p[0])
                                    .fold(0.0f32, f32::max);
                                let n = self.model.graph.nodes.len() as f32;
                                let pos = if self.model.graph.nodes.is_empty() {
                                    [0.0, 0.0]
                                } else {
                                    [x + 240.0, (n % 4.0) * 60.0]
                                };
                                if let Err(e) = self.model.add_node(t, pos) {
                                    self.model.message = Some((e, true));
                                }
                            }
                        }
                    });
            }
        });
    }

    fn status(&mut self, ui: &mut Ui) {
        if let Some((m, err)) = &self.model.message {
            let c = if *err {
                Color32::from_rgb(255, 110, 110)
            } else {
                Color32::from_gray(200)
            };
            ui.colored_label(c, m);
        }
        if self.disk_changed {
            ui.horizontal(|ui| {
                ui.colored_label(Color32::YELLOW, "the file changed on disk");
                if ui.button("Reload from disk").clicked() {
                    if let Some(p) = self.model.root_path().map(Path::to_path_buf) {
                        self.open(&p);
                    }
                }
            });
        }
        let n = self.model.load_errors.len() + self.model.problems.len();
        if n == 0 {
            ui.label(RichText::new("no problems").small().weak());
            return;
        }
        egui::ScrollArea::vertical()
            .id_salt("problems")
            .show(ui, |ui| {
                for p in self.model.load_errors.iter().chain(&self.model.problems) {
                    ui.colored_label(Color32::from_rgb(255, 140, 100), p);
                }
            });
    }
}

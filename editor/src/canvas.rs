//! The node canvas: a thin egui-snarl adapter over [`EditorModel`]. The model is the single source of truth;
//! the snarl mirrors its nodes and wires (re-synced whenever the model's structure revision moves) and every
//! edit made on the canvas (connect, disconnect, add, remove, bypass, move) goes through the model.

use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};
use std::rc::Rc;

use egui::emath::TSTransform;
use egui::{Color32, Pos2, Rect, RichText, Stroke, Ui};
use egui_snarl::ui::{
    AnyPins, PinInfo, PinShape, PinWireInfo, SnarlPin, SnarlStyle, SnarlViewer, SnarlWidget,
};
use egui_snarl::{InPin, InPinId, NodeId, OutPin, OutPinId, Snarl};
use t4d_runtime::{PortRef, PortType, Wire};

use crate::model::{Badge, EditorModel};

/// One node as the canvas shows it.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeView {
    pub id: String,
    pub type_name: String,
    pub known: bool,
    pub inputs: Vec<(String, PortType, bool)>,
    pub outputs: Vec<(String, PortType)>,
}

/// Which pin a recorded rectangle belongs to: (node id, is output, port name).
pub type PinKey = (String, bool, String);

/// Canvas state kept between frames.
pub struct Canvas {
    pub snarl: Snarl<NodeView>,
    pub ids: BTreeMap<String, NodeId>,
    synced_rev: u64,
    /// Pin rectangles in graph space, recorded while drawing (tests use them to drag wires).
    pub pins: Rc<RefCell<HashMap<PinKey, Rect>>>,
    /// Graph space → screen transform of the last frame.
    pub to_global: TSTransform,
    /// Fit the whole graph into view on the next frame.
    pub fit_requested: bool,
    /// Frames left in which the fit is (re)applied, as real node sizes become known.
    fit_frames: u32,
    /// Node rectangles in graph space from the last frame.
    rects: Rc<RefCell<HashMap<String, Rect>>>,
    last_selection: Vec<NodeId>,
    widget: SnarlWidget,
    /// A group node the user asked to open (double-click on its name, its menu): the app enters it.
    pub open_request: Option<String>,
}

impl Default for Canvas {
    fn default() -> Self {
        Self::new()
    }
}

pub fn color(ty: PortType) -> Color32 {
    let [r, g, b] = ty.color();
    Color32::from_rgb(r, g, b)
}

fn badge_color(b: &Badge) -> Color32 {
    let [r, g, bl] = b.color();
    Color32::from_rgb(r, g, bl)
}

const BAD: Color32 = Color32::from_rgb(235, 40, 40);

impl Canvas {
    pub fn new() -> Self {
        Canvas {
            snarl: Snarl::new(),
            ids: BTreeMap::new(),
            synced_rev: 0,
            pins: Rc::default(),
            to_global: TSTransform::IDENTITY,
            fit_requested: true,
            fit_frames: 0,
            rects: Rc::default(),
            last_selection: Vec::new(),
            widget: SnarlWidget::new().id_salt("t4d-canvas").style(style()),
            open_request: None,
        }
    }

    /// Forget everything shown (after opening a file): the next frame rebuilds from the model and fits it.
    pub fn reset(&mut self) {
        self.snarl = Snarl::new();
        self.ids.clear();
        self.synced_rev = 0;
        self.last_selection.clear();
        self.pins.borrow_mut().clear();
        self.rects.borrow_mut().clear();
        self.fit_requested = true;
        self.open_request = None;
    }

    /// Screen rectangle of a node as drawn in the last frame.
    pub fn node_screen_rect(&self, id: &str) -> Option<Rect> {
        let r = *self.rects.borrow().get(id)?;
        Some(self.to_global * r)
    }

    /// Screen position of a pin's centre as drawn in the last frame.
    pub fn pin_screen_pos(&self, node: &str, output: bool, port: &str) -> Option<Pos2> {
        let r = *self
            .pins
            .borrow()
            .get(&(node.to_string(), output, port.to_string()))?;
        Some(self.to_global * r.center())
    }

    /// Ids of the nodes selected on the canvas (click, Ctrl+click, Shift+drag for a box).
    pub fn selected_ids(&self) -> Vec<String> {
        self.last_selection
            .iter()
            .filter_map(|n| self.snarl.get_node(*n).map(|v| v.id.clone()))
            .collect()
    }

    /// Bring the snarl in line with the model.
    pub fn sync(&mut self, model: &EditorModel) {
        if self.synced_rev == model.structure_rev {
            return;
        }
        self.synced_rev = model.structure_rev;
        // Nodes.
        let gone: Vec<String> = self
            .ids
            .keys()
            .filter(|id| !model.graph.nodes.contains_key(*id))
            .cloned()
            .collect();
        for id in gone {
            if let Some(n) = self.ids.remove(&id) {
                self.snarl.remove_node(n);
            }
        }
        for id in model.graph.nodes.keys() {
            let view = view_of(model, id);
            // A swapped type or changed ports (a group file edited) make a new snarl node.
            let stale = self
                .ids
                .get(id)
                .is_some_and(|n| self.snarl.get_node(*n).is_none_or(|v| *v != view));
            if stale {
                if let Some(n) = self.ids.remove(id) {
                    self.snarl.remove_node(n);
                }
            }
            if self.ids.contains_key(id) {
                continue;
            }
            let p = model.graph.layout.get(id).copied().unwrap_or([0.0, 0.0]);
            let n = self.snarl.insert_node(Pos2::new(p[0], p[1]), view);
            self.ids.insert(id.clone(), n);
        }
        // Wires (bad ones included, so they show in red).
        let mut want = Vec::new();
        for w in &model.graph.wires {
            let (Some(a), Some(b)) = (self.ids.get(&w.from.node), self.ids.get(&w.to.node)) else {
                continue;
            };
            let (Some(va), Some(vb)) = (self.snarl.get_node(*a), self.snarl.get_node(*b)) else {
                continue;
            };
            let (Some(o), Some(i)) = (
                va.outputs.iter().position(|p| p.0 == w.from.port),
                vb.inputs.iter().position(|p| p.0 == w.to.port),
            ) else {
                continue;
            };
            want.push((
                OutPinId {
                    node: *a,
                    output: o,
                },
                InPinId { node: *b, input: i },
            ));
        }
        let have: Vec<(OutPinId, InPinId)> = self.snarl.wires().collect();
        for (o, i) in &have {
            if !want.contains(&(*o, *i)) {
                self.snarl.disconnect(*o, *i);
            }
        }
        for (o, i) in want {
            self.snarl.connect(o, i);
        }
    }

    /// Draw the canvas and apply the user's edits to the model.
    pub fn show(&mut self, ui: &mut Ui, model: &mut EditorModel) {
        self.sync(model);
        // The layout is the truth (an undo may have moved a node); what the user drags changes it below.
        let mut shown: Vec<(String, NodeId, Pos2)> = Vec::with_capacity(self.ids.len());
        for (id, &n) in &self.ids {
            if let Some(node) = self.snarl.get_node_info_mut(n) {
                if let Some(l) = model.graph.layout.get(id) {
                    node.pos = Pos2::new(l[0], l[1]);
                }
                shown.push((id.clone(), n, node.pos));
            }
        }
        if self.fit_requested {
            self.fit_requested = false;
            self.fit_frames = 3;
        }
        let fit = (self.fit_frames > 0)
            .then(|| fit_transform(model, ui.max_rect(), &self.rects.borrow()));
        self.fit_frames = self.fit_frames.saturating_sub(1);
        let selection = self.selected_ids();
        let mut viewer = Viewer {
            model,
            pins: self.pins.clone(),
            rects: self.rects.clone(),
            to_global: None,
            fit,
            selection,
            open: None,
        };
        self.widget.show(&mut self.snarl, &mut viewer, ui);
        if let Some(t) = viewer.to_global {
            self.to_global = t;
        }
        if let Some(id) = viewer.open.take() {
            self.open_request = Some(id);
        }
        self.show_bad_wires(ui, model);
        // The user's moves (and nodes without a position yet) into the layout.
        for (id, n, before) in shown {
            if let Some(node) = self.snarl.get_node_info(n) {
                if node.pos != before || !model.graph.layout.contains_key(&id) {
                    model.set_position(&id, [node.pos.x, node.pos.y]);
                }
            }
        }
        // Selection.
        let sel = self.widget.get_selected_nodes(ui);
        if sel != self.last_selection {
            if let Some(n) = sel.last().and_then(|n| self.snarl.get_node(*n)) {
                model.selected = Some(n.id.clone());
            }
            self.last_selection = sel;
        }
        self.sync(model);
    }
}

impl Canvas {
    /// Wires with a problem (e.g. a type mismatch read from a file) are drawn over in red with a marker
    /// whose tooltip says what is wrong.
    fn show_bad_wires(&self, ui: &mut Ui, model: &EditorModel) {
        let clip = ui.max_rect();
        let painter = ui
            .ctx()
            .layer_painter(egui::LayerId::new(
                egui::Order::Foreground,
                egui::Id::new("t4d-bad-wires"),
            ))
            .with_clip_rect(clip);
        for w in &model.graph.wires {
            let Some(problem) = model.wire_problem(w) else {
                continue;
            };
            let (Some(a), Some(b)) = (
                self.pin_screen_pos(&w.from.node, true, &w.from.port),
                self.pin_screen_pos(&w.to.node, false, &w.to.port),
            ) else {
                continue;
            };
            let dx = ((b.x - a.x).abs() * 0.5).max(40.0 * self.to_global.scaling);
            let bez = egui::epaint::CubicBezierShape::from_points_stroke(
                [a, a + egui::vec2(dx, 0.0), b - egui::vec2(dx, 0.0), b],
                false,
                Color32::TRANSPARENT,
                Stroke::new(3.5 * self.to_global.scaling.max(0.5), BAD),
            );
            painter.add(bez);
            let mid = bez_mid(a, b, dx);
            let r = Rect::from_center_size(mid, egui::vec2(92.0, 18.0));
            if clip.contains_rect(r) {
                ui.put(
                    r,
                    egui::Label::new(RichText::new("✖ bad wire").color(BAD).strong()),
                )
                .on_hover_text(problem);
            }
        }
    }
}

/// How the canvas shows node `id` of the model's document (ports from the runtime, groups included).
fn view_of(model: &EditorModel, id: &str) -> NodeView {
    let type_name = model
        .graph
        .nodes
        .get(id)
        .map(|n| n.type_name.clone())
        .unwrap_or_default();
    let info = model.info(id);
    NodeView {
        id: id.to_string(),
        type_name,
        known: info.is_some(),
        inputs: info.map_or_else(Vec::new, |i| {
            i.inputs
                .iter()
                .map(|p| (p.name.to_string(), p.ty, p.optional))
                .collect()
        }),
        outputs: info.map_or_else(Vec::new, |i| {
            i.outputs
                .iter()
                .map(|p| (p.name.to_string(), p.ty))
                .collect()
        }),
    }
}

fn bez_mid(a: Pos2, b: Pos2, dx: f32) -> Pos2 {
    // Point at t = 0.5 of the cubic through a, a + dx, b - dx, b.
    let p1 = a + egui::vec2(dx, 0.0);
    let p2 = b - egui::vec2(dx, 0.0);
    Pos2::new(
        0.125 * a.x + 0.375 * p1.x + 0.375 * p2.x + 0.125 * b.x,
        0.125 * a.y + 0.375 * p1.y + 0.375 * p2.y + 0.125 * b.y,
    )
}

fn style() -> SnarlStyle {
    let mut s = SnarlStyle::new();
    s.collapsible = Some(false);
    s.pin_size = Some(9.0);
    s.min_scale = Some(0.2);
    s.max_scale = Some(2.0);
    s
}

/// A transform showing every node's position inside `rect`.
fn fit_transform(model: &EditorModel, rect: Rect, known: &HashMap<String, Rect>) -> TSTransform {
    let mut bb = Rect::NOTHING;
    for id in model.graph.nodes.keys() {
        if let Some(r) = known.get(id) {
            bb = bb.union(*r);
        } else if let Some(p) = model.graph.layout.get(id) {
            // Nodes are roughly 190 × 150 points.
            bb = bb.union(Rect::from_min_size(
                Pos2::new(p[0], p[1]),
                egui::vec2(190.0, 150.0),
            ));
        }
    }
    if !bb.is_positive() || !rect.is_positive() {
        return TSTransform::from_translation(rect.min.to_vec2() + egui::vec2(20.0, 20.0));
    }
    let margin = 20.0;
    let s = ((rect.width() - 2.0 * margin) / bb.width())
        .min((rect.height() - 2.0 * margin) / bb.height())
        .clamp(0.2, 1.5);
    TSTransform {
        scaling: s,
        translation: rect.center().to_vec2() - bb.center().to_vec2() * s,
    }
}

/// A pin that records where it was drawn, then draws like [`PinInfo`].
struct RecPin {
    info: PinInfo,
    key: PinKey,
    sink: Rc<RefCell<HashMap<PinKey, Rect>>>,
}

impl SnarlPin for RecPin {
    fn draw(
        self,
        snarl_style: &SnarlStyle,
        style: &egui::Style,
        rect: Rect,
        painter: &egui::Painter,
    ) -> PinWireInfo {
        self.sink.borrow_mut().insert(self.key, rect);
        self.info.draw(snarl_style, style, rect, painter)
    }
}

struct Viewer<'a> {
    model: &'a mut EditorModel,
    pins: Rc<RefCell<HashMap<PinKey, Rect>>>,
    rects: Rc<RefCell<HashMap<String, Rect>>>,
    to_global: Option<TSTransform>,
    fit: Option<TSTransform>,
    /// The canvas selection (for "Group selected").
    selection: Vec<String>,
    /// A group node to open.
    open: Option<String>,
}

impl Viewer<'_> {
    fn port_refs(
        &self,
        from: &OutPin,
        to: &InPin,
        snarl: &Snarl<NodeView>,
    ) -> Option<(PortRef, PortRef)> {
        let a = snarl.get_node(from.id.node)?;
        let b = snarl.get_node(to.id.node)?;
        Some((
            PortRef {
                node: a.id.clone(),
                port: a.outputs.get(from.id.output)?.0.clone(),
            },
            PortRef {
                node: b.id.clone(),
                port: b.inputs.get(to.id.input)?.0.clone(),
            },
        ))
    }

    fn badge(&self, id: &str) -> Badge {
        self.model
            .state(id)
            .map_or(Badge::Pending, |s| s.badge.clone())
    }
}

impl SnarlViewer<NodeView> for Viewer<'_> {
    fn title(&mut self, node: &NodeView) -> String {
        format!("{} ({})", node.id, node.type_name)
    }

    fn final_node_rect(
        &mut self,
        node: NodeId,
        rect: Rect,
        _ui: &mut Ui,
        snarl: &mut Snarl<NodeView>,
    ) {
        if let Some(v) = snarl.get_node(node) {
            self.rects.borrow_mut().insert(v.id.clone(), rect);
        }
    }

    fn current_transform(&mut self, to_global: &mut TSTransform, _snarl: &mut Snarl<NodeView>) {
        if let Some(f) = self.fit.take() {
            *to_global = f;
        }
        self.to_global = Some(*to_global);
    }

    fn node_frame(
        &mut self,
        default: egui::Frame,
        node: NodeId,
        _inputs: &[InPin],
        _outputs: &[OutPin],
        snarl: &Snarl<NodeView>,
    ) -> egui::Frame {
        let Some(v) = snarl.get_node(node) else {
            return default;
        };
        let b = self.badge(&v.id);
        let mut f = default;
        let selected = self.model.selected.as_deref() == Some(v.id.as_str());
        f.stroke = Stroke::new(if selected { 3.0 } else { 1.5 }, badge_color(&b));
        f
    }

    fn show_header(
        &mut self,
        node: NodeId,
        _inputs: &[InPin],
        _outputs: &[OutPin],
        ui: &mut Ui,
        snarl: &mut Snarl<NodeView>,
    ) {
        let Some(v) = snarl.get_node(node) else {
            return;
        };
        let bypass = self.model.graph.nodes.get(&v.id).is_some_and(|n| n.bypass);
        let group = t4d_runtime::is_group_type(&v.type_name);
        ui.vertical(|ui| {
            let r =
                ui.add(egui::Label::new(RichText::new(&v.id).strong()).sense(egui::Sense::click()));
            if r.clicked() {
                self.model.selected = Some(v.id.clone());
            }
            if group && r.double_clicked() {
                self.open = Some(v.id.clone());
            }
            if group {
                r.on_hover_text("double-click to open the group");
            }
            let t = if group && v.known {
                RichText::new(format!(
                    "group {}",
                    v.type_name.trim_start_matches(t4d_runtime::GROUP_PREFIX)
                ))
                .small()
                .color(Color32::from_rgb(170, 150, 240))
            } else if group {
                RichText::new(format!("broken group {}", v.type_name))
                    .small()
                    .color(BAD)
            } else if v.known {
                RichText::new(format!(
                    "{}{}",
                    v.type_name,
                    if bypass { " · bypassed" } else { "" }
                ))
                .small()
            } else {
                RichText::new(format!("unknown type {}", v.type_name))
                    .small()
                    .color(BAD)
            };
            ui.label(t);
        });
    }

    fn inputs(&mut self, node: &NodeView) -> usize {
        node.inputs.len()
    }

    fn outputs(&mut self, node: &NodeView) -> usize {
        node.outputs.len()
    }

    fn show_input(
        &mut self,
        pin: &InPin,
        ui: &mut Ui,
        snarl: &mut Snarl<NodeView>,
    ) -> impl SnarlPin + 'static {
        let (id, name, ty, optional) = snarl
            .get_node(pin.id.node)
            .and_then(|v| {
                v.inputs
                    .get(pin.id.input)
                    .map(|(n, t, o)| (v.id.clone(), n.clone(), *t, *o))
            })
            .unwrap_or_else(|| (String::new(), String::new(), PortType::Scalar, true));
        let to = PortRef {
            node: id.clone(),
            port: name.clone(),
        };
        let problem = self
            .model
            .graph
            .wires
            .iter()
            .filter(|w| w.to == to)
            .find_map(|w| self.model.wire_problem(w));
        let text = if optional {
            RichText::new(format!("{name}?"))
        } else {
            RichText::new(&name)
        };
        let r = ui.label(text.color(color(ty)));
        r.on_hover_text(format!(
            "input `{name}`: {ty}{}",
            if optional { " (optional)" } else { "" }
        ));
        let mut info = PinInfo::default()
            .with_shape(PinShape::Circle)
            .with_fill(color(ty));
        if problem.is_some() {
            info = info.with_wire_color(BAD).with_stroke(Stroke::new(2.0, BAD));
        }
        RecPin {
            info,
            key: (id, false, name),
            sink: self.pins.clone(),
        }
    }

    fn show_output(
        &mut self,
        pin: &OutPin,
        ui: &mut Ui,
        snarl: &mut Snarl<NodeView>,
    ) -> impl SnarlPin + 'static {
        let (id, name, ty) = snarl
            .get_node(pin.id.node)
            .and_then(|v| {
                v.outputs
                    .get(pin.id.output)
                    .map(|(n, t)| (v.id.clone(), n.clone(), *t))
            })
            .unwrap_or_else(|| (String::new(), String::new(), PortType::Scalar));
        let summary = self
            .model
            .outputs_of(&id)
            .and_then(|o| o.get(&name))
            .map(|v| v.summary().to_string());
        let r = ui.label(RichText::new(&name).color(color(ty)));
        r.on_hover_text(match summary {
            Some(s) => format!("output `{name}`: {ty}\n{s}"),
            None => format!("output `{name}`: {ty}"),
        });
        let from = PortRef {
            node: id.clone(),
            port: name.clone(),
        };
        let outs: Vec<&Wire> = self
            .model
            .graph
            .wires
            .iter()
            .filter(|w| w.from == from)
            .collect();
        let all_bad = !outs.is_empty() && outs.iter().all(|w| self.model.wire_problem(w).is_some());
        let mut info = PinInfo::default()
            .with_shape(PinShape::Circle)
            .with_fill(color(ty));
        if all_bad {
            info = info.with_wire_color(BAD);
        }
        RecPin {
            info,
            key: (id, true, name),
            sink: self.pins.clone(),
        }
    }

    fn has_footer(&mut self, _node: &NodeView) -> bool {
        true
    }

    fn show_footer(
        &mut self,
        node: NodeId,
        _inputs: &[InPin],
        _outputs: &[OutPin],
        ui: &mut Ui,
        snarl: &mut Snarl<NodeView>,
    ) {
        let Some(v) = snarl.get_node(node) else {
            return;
        };
        let st = self.model.state(&v.id).cloned().unwrap_or_default();
        let b = st.badge.clone();
        ui.vertical(|ui| {
            let mut text = b.label();
            if matches!(b, Badge::Cached { .. }) {
                if let Some(ms) = st.last_cook_ms {
                    text = format!("{text} · cooked in {}", crate::model::fmt_ms(ms));
                }
            }
            if st.stale {
                text = format!("{text} (stale)");
            }
            let r = ui.label(RichText::new(text).small().color(badge_color(&b)));
            if let Some(d) = b.detail() {
                r.on_hover_text(d);
            }
            if let Badge::Cooking { fraction, .. } = b {
                ui.add(
                    egui::ProgressBar::new(fraction as f32)
                        .desired_width(140.0)
                        .desired_height(6.0),
                );
            }
        });
    }

    fn connect(&mut self, from: &OutPin, to: &InPin, snarl: &mut Snarl<NodeView>) {
        if let Some((f, t)) = self.port_refs(from, to, snarl) {
            // Refusals are reported through the model's message; the canvas re-syncs from the model.
            let _ = self.model.connect(f, t);
        }
    }

    fn disconnect(&mut self, from: &OutPin, to: &InPin, snarl: &mut Snarl<NodeView>) {
        if let Some((f, t)) = self.port_refs(from, to, snarl) {
            self.model.disconnect(&f, &t);
        }
    }

    fn drop_outputs(&mut self, pin: &OutPin, snarl: &mut Snarl<NodeView>) {
        if let Some(v) = snarl.get_node(pin.id.node) {
            if let Some(p) = v.outputs.get(pin.id.output) {
                let r = PortRef {
                    node: v.id.clone(),
                    port: p.0.clone(),
                };
                self.model.disconnect_output(&r);
            }
        }
    }

    fn drop_inputs(&mut self, pin: &InPin, snarl: &mut Snarl<NodeView>) {
        if let Some(v) = snarl.get_node(pin.id.node) {
            if let Some(p) = v.inputs.get(pin.id.input) {
                let r = PortRef {
                    node: v.id.clone(),
                    port: p.0.clone(),
                };
                self.model.disconnect_input(&r);
            }
        }
    }

    fn has_graph_menu(&mut self, _pos: Pos2, _snarl: &mut Snarl<NodeView>) -> bool {
        true
    }

    fn show_graph_menu(&mut self, pos: Pos2, ui: &mut Ui, _snarl: &mut Snarl<NodeView>) {
        ui.label("Add node");
        let palette = self.model.palette("");
        for (cat, types) in palette {
            ui.menu_button(cat, |ui| {
                for t in types {
                    if ui.button(type_label(t)).clicked() {
                        if let Err(e) = self.model.add_node(t, [pos.x, pos.y]) {
                            self.model.message = Some((e, true));
                        }
                        ui.close();
                    }
                }
            });
        }
        if self.selection.len() > 1 {
            ui.separator();
            self.group_selected_button(ui);
        }
    }

    fn has_dropped_wire_menu(&mut self, _src: AnyPins, _snarl: &mut Snarl<NodeView>) -> bool {
        false
    }

    fn has_node_menu(&mut self, _node: &NodeView) -> bool {
        true
    }

    fn show_node_menu(
        &mut self,
        node: NodeId,
        _inputs: &[InPin],
        _outputs: &[OutPin],
        ui: &mut Ui,
        snarl: &mut Snarl<NodeView>,
    ) {
        let Some(v) = snarl.get_node(node) else {
            return;
        };
        let id = v.id.clone();
        let bypassed = self.model.graph.nodes.get(&id).is_some_and(|n| n.bypass);
        if ui
            .add_enabled(
                self.model.can_bypass(&id) || bypassed,
                egui::Button::new(if bypassed { "Un-bypass" } else { "Bypass" }),
            )
            .clicked()
        {
            if let Err(e) = self.model.set_bypass(&id, !bypassed) {
                self.model.message = Some((e, true));
            }
            ui.close();
        }
        let swaps = self.model.swap_candidates(&id);
        ui.add_enabled_ui(!swaps.is_empty(), |ui| {
            ui.menu_button("Swap type", |ui| {
                for t in &swaps {
                    if ui.button(format!("swap to {t}")).clicked() {
                        if let Err(e) = self.model.swap_type(&id, t) {
                            self.model.message = Some((e, true));
                        }
                        ui.close();
                    }
                }
            })
            .response
            .on_disabled_hover_text("no other node type or group has the same ports");
        });
        if self.model.is_group(&id) {
            if ui.button("Open group").clicked() {
                self.open = Some(id.clone());
                ui.close();
            }
            if ui.button("Ungroup").clicked() {
                if let Err(e) = self.model.ungroup(&id) {
                    self.model.message = Some((e, true));
                }
                ui.close();
            }
        }
        if !self.selection.contains(&id) {
            self.selection = vec![id.clone()];
        }
        self.group_selected_button(ui);
        if ui.button("Remove").clicked() {
            self.model.remove_node(&id);
            ui.close();
        }
    }
}

impl Viewer<'_> {
    fn group_selected_button(&mut self, ui: &mut Ui) {
        let n = self.selection.len();
        let label = if n > 1 {
            format!("Group selected ({n})")
        } else {
            "Group selected".to_string()
        };
        if ui
            .button(label)
            .on_hover_text("move the selected nodes into a new group file groups/<name>.ron")
            .clicked()
        {
            let sel = self.selection.clone();
            if let Err(e) = self.model.group_selected(&sel) {
                self.model.message = Some((e, true));
            }
            ui.close();
        }
    }
}

/// A node type as palettes list it: a group by its file (`skeleton/ours.ron`).
pub fn type_label(t: &str) -> &str {
    t.strip_prefix(t4d_runtime::GROUP_PREFIX).unwrap_or(t)
}

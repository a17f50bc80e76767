//! The inspector: the selected node's status, inputs (with a source picker) and param widgets generated from
//! the param metadata (sliders for ranged numbers, drag values otherwise, combo boxes for choices, text fields
//! for strings and paths).

use egui::{Color32, RichText, Ui};
use t4d_runtime::{NodeDecl, NodeInfo, ParamKind, ParamSpec, ParamValue, PortRef, PortSpec};

use crate::canvas::color;
use crate::model::{fmt_ms, Badge, EditorModel};

/// Draw the inspector of the selected node.
pub fn show(ui: &mut Ui, model: &mut EditorModel) {
    let Some(id) = model.selected.clone() else {
        ui.label("Select a node to edit its params.");
        return;
    };
    let Some(decl) = model.graph.nodes.get(&id).cloned() else {
        model.selected = None;
        return;
    };
    let Some(info) = model.info(&id).cloned() else {
        let what = if t4d_runtime::is_group_type(&decl.type_name) {
            format!(
                "`{id}`: the group `{}` does not load (see the problems)",
                decl.type_name
            )
        } else {
            format!("`{id}`: unknown node type `{}`", decl.type_name)
        };
        ui.colored_label(Color32::RED, what);
        return;
    };
    header(ui, model, &id, &decl, &info);
    status(ui, model, &id);
    bypass_toggle(ui, model, &id, &decl);
    ui.separator();
    if !info.inputs.is_empty() {
        inputs(ui, model, &id, &info);
        ui.separator();
    }
    params(ui, model, &id, &decl, &info);
}

/// The node's id, type, doc and, for a group, its file with an "open" button.
fn header(ui: &mut Ui, model: &EditorModel, id: &str, decl: &NodeDecl, info: &NodeInfo) {
    ui.heading(id);
    ui.label(RichText::new(format!("{} · {}", info.type_name, info.category)).italics());
    ui.label(RichText::new(info.doc).small());
    if let Some(file) = model.graph.group(&decl.type_name).map(|d| d.file.clone()) {
        ui.horizontal(|ui| {
            ui.label(RichText::new(format!("group file {}", file.display())).small());
            if ui
                .small_button("open")
                .on_hover_text("show the group's inside (or double-click its name on the canvas)")
                .clicked()
            {
                request_open_group(ui.ctx(), id);
            }
        });
    }
}

/// The node's badge, its detail and its warnings.
fn status(ui: &mut Ui, model: &EditorModel, id: &str) {
    if let Some(st) = model.state(id) {
        let [r, g, b] = st.badge.color();
        let mut t = st.badge.label();
        if let Some(ms) = st.last_cook_ms {
            if !matches!(st.badge, Badge::Cooked { .. }) {
                t = format!("{t} (last cook {})", fmt_ms(ms));
            }
        }
        ui.colored_label(Color32::from_rgb(r, g, b), t);
        if let Some(d) = st.badge.detail() {
            ui.label(RichText::new(d).small().color(Color32::from_rgb(r, g, b)));
        }
        for w in &st.warnings {
            ui.label(
                RichText::new(format!("warning: {w}"))
                    .small()
                    .color(Color32::from_rgb(230, 170, 40)),
            );
        }
    }
}

/// The bypass checkbox (enabled when the node can be bypassed, or to turn a bypass off).
fn bypass_toggle(ui: &mut Ui, model: &mut EditorModel, id: &str, decl: &NodeDecl) {
    let can = model.can_bypass(id);
    let mut bypass = decl.bypass;
    let r = ui.add_enabled(can || bypass, egui::Checkbox::new(&mut bypass, "bypass"));
    let r = if can {
        r.on_hover_text("pass the first input of each output's type through")
    } else {
        r.on_disabled_hover_text("only nodes whose outputs have an input of the same type")
    };
    if r.changed() {
        if let Err(e) = model.set_bypass(id, bypass) {
            model.message = Some((e, true));
        }
    }
}

/// The inputs: per input port its source, picked from the other nodes' outputs.
fn inputs(ui: &mut Ui, model: &mut EditorModel, id: &str, info: &NodeInfo) {
    ui.label(RichText::new("Inputs").strong());
    let outputs: Vec<(PortRef, t4d_runtime::PortType)> = model
        .graph
        .nodes
        .iter()
        .filter(|(k, _)| **k != id)
        .filter_map(|(k, n)| {
            model
                .graph
                .node_info(&model.registry, &n.type_name)
                .map(|i| (k, i))
        })
        .flat_map(|(k, i)| {
            i.outputs.iter().map(move |o| {
                (
                    PortRef {
                        node: k.clone(),
                        port: o.name.to_string(),
                    },
                    o.ty,
                )
            })
        })
        .collect();
    egui::Grid::new("inputs").num_columns(2).show(ui, |ui| {
        for p in &info.inputs {
            input_row(ui, model, id, p, &outputs);
        }
    });
}

/// One input's row: its name, a combo box of the possible sources (the current one red when its wire has a
/// problem, the problem below it), and the change the user picked.
fn input_row(
    ui: &mut Ui,
    model: &mut EditorModel,
    id: &str,
    p: &PortSpec,
    outputs: &[(PortRef, t4d_runtime::PortType)],
) {
    let to = PortRef {
        node: id.to_string(),
        port: p.name.to_string(),
    };
    ui.label(RichText::new(p.name).color(color(p.ty)))
        .on_hover_text(format!("{}: {}", p.ty, p.doc));
    let cur = model.graph.wires.iter().find(|w| w.to == to).cloned();
    // Inside a group, an inner input may be fed by one of the group's inputs.
    let fed = model
        .graph
        .interface
        .inputs
        .iter()
        .find(|(_, gi)| gi.to.contains(&to))
        .map(|(name, _)| format!("(group input `{name}`)"));
    let cur_text = cur.as_ref().map_or_else(
        || fed.unwrap_or_else(|| "(not connected)".to_string()),
        |w| w.from.to_string(),
    );
    let bad = cur.as_ref().and_then(|w| model.wire_problem(w));
    let mut pick: Option<Option<PortRef>> = None;
    egui::ComboBox::from_id_salt(("src", p.name))
        .selected_text(if bad.is_some() {
            RichText::new(&cur_text).color(Color32::RED)
        } else {
            RichText::new(&cur_text)
        })
        .show_ui(ui, |ui| {
            if ui
                .selectable_label(cur.is_none(), "(not connected)")
                .clicked()
            {
                pick = Some(None);
            }
            for (o, ty) in outputs {
                let text = RichText::new(format!("{o} ({ty})"));
                let text = if *ty == p.ty {
                    text.color(color(*ty))
                } else {
                    text.weak()
                };
                let sel = cur.as_ref().is_some_and(|w| &w.from == o);
                if ui.selectable_label(sel, text).clicked() {
                    pick = Some(Some(o.clone()));
                }
            }
        });
    if let Some(b) = bad {
        ui.end_row();
        ui.label("");
        ui.colored_label(Color32::RED, b);
    }
    match pick {
        Some(Some(from)) => {
            let _ = model.connect(from, to);
        }
        Some(None) => model.disconnect_input(&to),
        None => {}
    }
    ui.end_row();
}

/// The params: per param its name (strong when overridden, its doc, unit and default on hover) and its widget.
fn params(ui: &mut Ui, model: &mut EditorModel, id: &str, decl: &NodeDecl, info: &NodeInfo) {
    if info.params.is_empty() {
        ui.label("No params.");
        return;
    }
    ui.label(RichText::new("Params").strong());
    egui::Grid::new("params")
        .num_columns(2)
        .striped(true)
        .show(ui, |ui| {
            for spec in &info.params {
                let value = model
                    .param(id, spec.name)
                    .unwrap_or_else(|| spec.default.clone());
                let overridden = decl.params.contains_key(spec.name);
                let mut name = RichText::new(spec.name);
                if overridden {
                    name = name.strong();
                }
                let label = ui.label(name);
                let hover = format!(
                    "{}{}\ndefault: {}",
                    spec.doc,
                    if spec.unit.is_empty() {
                        String::new()
                    } else {
                        format!(" [{}]", spec.unit)
                    },
                    spec.default
                );
                let label = label.on_hover_text(hover);
                if let Some(v) = param_widget(ui, spec, &value, label.id, model, id) {
                    if let Err(e) = model.set_param(id, spec.name, v) {
                        model.message = Some((e, true));
                    }
                }
                ui.end_row();
            }
        });
}

/// One param's widget; returns the new value when the user changed it.
fn param_widget(
    ui: &mut Ui,
    spec: &ParamSpec,
    value: &ParamValue,
    label: egui::Id,
    model: &EditorModel,
    id: &str,
) -> Option<ParamValue> {
    let unit = if spec.unit.is_empty() {
        String::new()
    } else {
        format!(" {}", spec.unit)
    };
    match (spec.kind, value) {
        (ParamKind::Bool, ParamValue::Bool(b)) => {
            let mut b = *b;
            ui.checkbox(&mut b, "")
                .labelled_by(label)
                .changed()
                .then_some(ParamValue::Bool(b))
        }
        (ParamKind::Int, ParamValue::Int(i)) => int_widget(ui, spec, *i, unit, label),
        (ParamKind::Float, ParamValue::Float(x)) => float_widget(ui, spec, *x, unit, label),
        (ParamKind::Choice, ParamValue::Str(s)) => {
            let mut pick = None;
            egui::ComboBox::from_id_salt(("choice", spec.name))
                .selected_text(s.as_str())
                .show_ui(ui, |ui| {
                    for c in spec.choices {
                        if ui.selectable_label(s == c, *c).clicked() && s != c {
                            pick = Some(ParamValue::Str(c.to_string()));
                        }
                    }
                });
            pick
        }
        (ParamKind::InputPath | ParamKind::OutputPath, ParamValue::Str(s)) => {
            path_widget(ui, spec, s, label, model, id)
        }
        (_, ParamValue::Str(s)) => {
            let mut t = s.clone();
            let r = ui.add(egui::TextEdit::singleline(&mut t).desired_width(200.0));
            r.labelled_by(label).changed().then_some(ParamValue::Str(t))
        }
        (k, v) => {
            ui.label(format!("{v} ({k})"));
            None
        }
    }
}

/// An int param: a slider over its range (logarithmic for a wide non-negative one), a drag value otherwise.
fn int_widget(
    ui: &mut Ui,
    spec: &ParamSpec,
    mut i: i64,
    unit: String,
    label: egui::Id,
) -> Option<ParamValue> {
    let r = match (spec.min, spec.max) {
        (Some(lo), Some(hi)) if hi - lo <= 1e6 => ui.add(
            egui::Slider::new(&mut i, lo as i64..=hi as i64)
                .suffix(unit)
                .logarithmic(lo >= 0.0 && hi - lo > 1000.0),
        ),
        (lo, hi) => ui.add(
            egui::DragValue::new(&mut i)
                .range(lo.map_or(i64::MIN, |x| x as i64)..=hi.map_or(i64::MAX, |x| x as i64))
                .suffix(unit),
        ),
    };
    r.labelled_by(label).changed().then_some(ParamValue::Int(i))
}

/// A float param: a slider over its range (logarithmic for a positive one spanning over 100×), a drag value
/// otherwise.
fn float_widget(
    ui: &mut Ui,
    spec: &ParamSpec,
    mut x: f64,
    unit: String,
    label: egui::Id,
) -> Option<ParamValue> {
    let r = match (spec.min, spec.max) {
        (Some(lo), Some(hi)) if hi > lo => ui.add(
            egui::Slider::new(&mut x, lo..=hi)
                .suffix(unit)
                .logarithmic(lo > 0.0 && hi / lo > 100.0),
        ),
        (lo, hi) => ui.add(
            egui::DragValue::new(&mut x)
                .speed(0.01)
                .range(lo.unwrap_or(f64::NEG_INFINITY)..=hi.unwrap_or(f64::INFINITY))
                .suffix(unit),
        ),
    };
    r.labelled_by(label)
        .changed()
        .then_some(ParamValue::Float(x))
}

/// A path param: a text field applied on Enter or when it loses focus, a "…" button for the file dialog, and for
/// an input path whether the file exists.
fn path_widget(
    ui: &mut Ui,
    spec: &ParamSpec,
    s: &str,
    label: egui::Id,
    model: &EditorModel,
    id: &str,
) -> Option<ParamValue> {
    // Paths are edited in a buffer and applied on Enter or when the field loses focus.
    let key = egui::Id::new(("path-edit", id, spec.name));
    let mut t: String = ui
        .ctx()
        .data(|d| d.get_temp::<String>(key))
        .unwrap_or_else(|| s.to_string());
    let mut out = None;
    ui.horizontal(|ui| {
        let r = ui.add(egui::TextEdit::singleline(&mut t).desired_width(200.0));
        let r = r.labelled_by(label);
        if r.lost_focus() {
            ui.ctx().data_mut(|d| d.remove::<String>(key));
            if t != *s {
                out = Some(ParamValue::Str(t.clone()));
            }
        } else if r.has_focus() {
            ui.ctx().data_mut(|d| d.insert_temp(key, t.clone()));
        }
        if ui
            .small_button("…")
            .on_hover_text(if spec.kind == ParamKind::InputPath {
                "choose a file"
            } else {
                "choose where to write"
            })
            .clicked()
        {
            request_path_dialog(ui.ctx(), id, spec.name);
        }
        if spec.kind == ParamKind::InputPath && !s.is_empty() {
            let full = model.graph.resolve_path(s);
            if full.exists() {
                ui.colored_label(Color32::GREEN, "✔")
                    .on_hover_text(full.display().to_string());
            } else {
                ui.colored_label(Color32::RED, "✖")
                    .on_hover_text(format!("{} does not exist", full.display()));
            }
        }
    });
    out
}

/// Where the inspector asks the app for a file dialog on a path param: (node id, param name).
pub fn path_dialog_key() -> egui::Id {
    egui::Id::new("t4d-path-dialog-request")
}

/// Where the inspector asks the app to open a group node: its id.
pub fn open_group_key() -> egui::Id {
    egui::Id::new("t4d-open-group-request")
}

fn request_open_group(ctx: &egui::Context, node: &str) {
    ctx.data_mut(|d| d.insert_temp(open_group_key(), node.to_string()));
}

fn request_path_dialog(ctx: &egui::Context, node: &str, param: &str) {
    ctx.data_mut(|d| d.insert_temp(path_dialog_key(), (node.to_string(), param.to_string())));
}

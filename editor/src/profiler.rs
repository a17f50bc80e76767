//! The profiler panel: one sortable table with a row per node (status, cache state, cooks, cache hits, last and
//! total cook time, output size), as Houdini's performance monitor and Blender's node timings give. Clicking a
//! row selects the node.

use egui::{RichText, Ui};

use crate::model::{fmt_ms, Badge, EditorModel};

/// Where a node's current value came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum CacheState {
    Memory,
    Disk,
    Cooked,
    /// The graph changed since this node's latest result.
    Stale,
    Failed,
    /// Not evaluated (pending, incomplete, blocked, cancelled or cooking now).
    None,
}

impl CacheState {
    pub fn label(self) -> &'static str {
        match self {
            CacheState::Memory => "memory",
            CacheState::Disk => "disk",
            CacheState::Cooked => "cooked",
            CacheState::Stale => "stale",
            CacheState::Failed => "failed",
            CacheState::None => "—",
        }
    }
}

/// One row of the table.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub id: String,
    pub type_name: String,
    pub status: String,
    pub cache: CacheState,
    pub cooks: u32,
    pub hits: u32,
    pub last_ms: Option<f64>,
    pub total_ms: f64,
    /// Encoded size of the node's outputs in the latest finished evaluation.
    pub output_bytes: u64,
}

/// Sort columns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Column {
    Node,
    Status,
    Cache,
    Cooks,
    Hits,
    Last,
    Total,
    Size,
}

const COLUMNS: [(Column, &str); 8] = [
    (Column::Node, "node"),
    (Column::Status, "status"),
    (Column::Cache, "cache"),
    (Column::Cooks, "cooks"),
    (Column::Hits, "hits"),
    (Column::Last, "last"),
    (Column::Total, "total"),
    (Column::Size, "output"),
];

/// The rows of the current document, in node-id order.
pub fn rows(model: &EditorModel) -> Vec<Row> {
    model
        .graph
        .nodes
        .iter()
        .map(|(id, decl)| {
            let st = model.state(id).cloned().unwrap_or_default();
            let cache = if st.stale {
                CacheState::Stale
            } else {
                match st.badge {
                    Badge::Cached { disk: false } => CacheState::Memory,
                    Badge::Cached { disk: true } => CacheState::Disk,
                    Badge::Cooked { .. } => CacheState::Cooked,
                    Badge::Error(_) => CacheState::Failed,
                    _ => CacheState::None,
                }
            };
            let output_bytes = model
                .outputs_of(id)
                .map(|o| o.values().map(|v| v.encoded_bytes()).sum())
                .unwrap_or(0);
            Row {
                id: id.clone(),
                type_name: decl.type_name.clone(),
                status: st.badge.label(),
                cache,
                cooks: st.cooks,
                hits: st.hits,
                last_ms: st.last_cook_ms,
                total_ms: st.total_cook_ms,
                output_bytes,
            }
        })
        .collect()
}

/// Sort rows by a column (descending puts the largest first; text columns sort alphabetically when ascending).
pub fn sort(rows: &mut [Row], by: Column, descending: bool) {
    rows.sort_by(|a, b| {
        let o = match by {
            Column::Node => a.id.cmp(&b.id),
            Column::Status => a.status.cmp(&b.status),
            Column::Cache => a.cache.cmp(&b.cache),
            Column::Cooks => a.cooks.cmp(&b.cooks),
            Column::Hits => a.hits.cmp(&b.hits),
            Column::Last => a
                .last_ms
                .unwrap_or(-1.0)
                .total_cmp(&b.last_ms.unwrap_or(-1.0)),
            Column::Total => a.total_ms.total_cmp(&b.total_ms),
            Column::Size => a.output_bytes.cmp(&b.output_bytes),
        }
        .then_with(|| a.id.cmp(&b.id));
        if descending {
            o.reverse()
        } else {
            o
        }
    });
}

/// `1.2 MB`.
pub fn fmt_bytes(b: u64) -> String {
    let b = b as f64;
    if b < 1e3 {
        format!("{b:.0} B")
    } else if b < 1e6 {
        format!("{:.1} kB", b / 1e3)
    } else if b < 1e9 {
        format!("{:.1} MB", b / 1e6)
    } else {
        format!("{:.2} GB", b / 1e9)
    }
}

/// The panel's state: its sort order.
#[derive(Clone, Debug)]
pub struct Profiler {
    pub open: bool,
    pub sort_by: Column,
    pub descending: bool,
}

impl Default for Profiler {
    fn default() -> Self {
        Profiler {
            open: false,
            sort_by: Column::Total,
            descending: true,
        }
    }
}

impl Profiler {
    /// The table, in the current order.
    pub fn sorted_rows(&self, model: &EditorModel) -> Vec<Row> {
        let mut r = rows(model);
        sort(&mut r, self.sort_by, self.descending);
        r
    }

    pub fn show(&mut self, ui: &mut Ui, model: &mut EditorModel) {
        let rows = self.sorted_rows(model);
        let total: f64 = rows.iter().map(|r| r.total_ms).sum();
        ui.label(format!(
            "{} nodes, {} cooks, {} total",
            rows.len(),
            rows.iter().map(|r| r.cooks).sum::<u32>(),
            fmt_ms(total)
        ));
        egui::ScrollArea::vertical()
            .id_salt("profiler-scroll")
            .show(ui, |ui| {
                egui::Grid::new("profiler")
                    .num_columns(COLUMNS.len())
                    .striped(true)
                    .show(ui, |ui| {
                        for (c, name) in COLUMNS {
                            let arrow = match (self.sort_by == c, self.descending) {
                                (true, true) => " ⏷",
                                (true, false) => " ⏶",
                                _ => "",
                            };
                            if ui
                                .button(RichText::new(format!("{name}{arrow}")).strong())
                                .on_hover_text("sort by this column (again: reverse)")
                                .clicked()
                            {
                                if self.sort_by == c {
                                    self.descending = !self.descending;
                                } else {
                                    self.sort_by = c;
                                    self.descending = !matches!(c, Column::Node | Column::Status);
                                }
                            }
                        }
                        ui.end_row();
                        for r in &rows {
                            let sel = model.selected.as_deref() == Some(r.id.as_str());
                            if ui
                                .selectable_label(sel, &r.id)
                                .on_hover_text(&r.type_name)
                                .clicked()
                            {
                                model.selected = Some(r.id.clone());
                            }
                            ui.label(&r.status);
                            ui.label(r.cache.label());
                            ui.label(r.cooks.to_string());
                            ui.label(r.hits.to_string());
                            ui.label(r.last_ms.map_or_else(|| "—".into(), fmt_ms));
                            ui.label(if r.cooks > 0 {
                                fmt_ms(r.total_ms)
                            } else {
                                "—".into()
                            });
                            ui.label(if r.output_bytes > 0 {
                                fmt_bytes(r.output_bytes)
                            } else {
                                "—".into()
                            });
                            ui.end_row();
                        }
                    });
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(id: &str, total: f64, bytes: u64) -> Row {
        Row {
            id: id.into(),
            type_name: "T".into(),
            status: "cooked".into(),
            cache: CacheState::Cooked,
            cooks: 1,
            hits: 0,
            last_ms: Some(total),
            total_ms: total,
            output_bytes: bytes,
        }
    }

    #[test]
    fn sorts_by_any_column_both_ways() {
        let mut r = vec![row("b", 5.0, 10), row("a", 50.0, 1), row("c", 0.5, 100)];
        sort(&mut r, Column::Total, true);
        assert_eq!(
            r.iter().map(|r| r.id.as_str()).collect::<Vec<_>>(),
            ["a", "b", "c"]
        );
        sort(&mut r, Column::Size, true);
        assert_eq!(
            r.iter().map(|r| r.id.as_str()).collect::<Vec<_>>(),
            ["c", "b", "a"]
        );
        sort(&mut r, Column::Node, false);
        assert_eq!(
            r.iter().map(|r| r.id.as_str()).collect::<Vec<_>>(),
            ["a", "b", "c"]
        );
        assert_eq!(fmt_bytes(1_500_000), "1.5 MB");
    }
}

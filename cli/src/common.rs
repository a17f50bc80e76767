//! What `eval`, `suite` and `batch` share: the cache folder, the outcome of one evaluation as a row of a table (ok, error, metrics), the
//! progress bar over many evaluations, and the bar chart of a metric per case.

use std::collections::BTreeMap;

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use t4d_nodes::types::Metrics;
use t4d_runtime::{Cache, EvalResult, NodeStatus};

/// The disk cache in `dir` (memory only for `None`); an unusable folder is a warning, and the memory cache is
/// used instead.
pub fn open_cache(dir: Option<std::path::PathBuf>) -> Cache {
    let Some(dir) = dir else {
        return Cache::memory_only();
    };
    let c = Cache::with_disk(dir);
    match c.check_disk() {
        Ok(()) => c,
        Err(e) => {
            eprintln!(
                "warning: the disk cache is unusable ({e}); running with a memory cache only"
            );
            Cache::memory_only()
        }
    }
}

/// Add `_<tag>` to the file name of every output path the graph's nodes write (`out/eval.json` →
/// `out/eval_zhang.json`), so that variants of one graph do not overwrite each other's files.
pub fn suffix_output_paths(
    g: &mut t4d_runtime::Graph,
    registry: &t4d_runtime::Registry,
    tag: &str,
) {
    let mut changes = Vec::new();
    for (id, n) in &g.nodes {
        let Some(info) = g.node_info(registry, &n.type_name) else {
            continue;
        };
        for spec in &info.params {
            if spec.kind != t4d_runtime::ParamKind::OutputPath {
                continue;
            }
            let v = n.params.get(spec.name).unwrap_or(&spec.default);
            let t4d_runtime::ParamValue::Str(s) = v else {
                continue;
            };
            if s.is_empty() {
                continue;
            }
            let p = std::path::Path::new(s);
            let stem = p
                .file_stem()
                .map(|x| x.to_string_lossy().into_owned())
                .unwrap_or_default();
            let name = match p.extension() {
                Some(e) => format!("{stem}_{tag}.{}", e.to_string_lossy()),
                None => format!("{stem}_{tag}"),
            };
            changes.push((id.clone(), spec.name, p.with_file_name(name)));
        }
    }
    for (id, k, p) in changes {
        if let Some(n) = g.nodes.get_mut(&id) {
            n.params.insert(
                k.to_string(),
                t4d_runtime::ParamValue::Str(p.to_string_lossy().into_owned()),
            );
        }
    }
}

/// One evaluation, summarised: whether every node succeeded, the failures, and the metrics.
#[derive(Clone, Debug, Default)]
pub struct Outcome {
    pub ok: bool,
    /// `node `id`: error` of every failed node, joined by `; `.
    pub error: Option<String>,
    /// Every failure may pass on a retry (a file could not be read or written), or a node was cancelled.
    pub transient: bool,
    /// Evaluate's metrics (pje, re, lpe, re_static, …), TrackingError's as `track_mean_pct` and
    /// `track_worst_pct`, and those of any other node with a `metrics` output (e.g. Distortion) that do not clash.
    pub values: BTreeMap<String, f64>,
}

impl Outcome {
    pub fn of(res: &EvalResult) -> Outcome {
        let mut failed = Vec::new();
        let mut transient = true;
        let mut cancelled = false;
        for (id, n) in &res.nodes {
            match &n.status {
                NodeStatus::Failed { error } => {
                    failed.push(format!("node `{id}` ({}): {error}", n.type_name));
                    transient &= n.transient;
                }
                NodeStatus::Cancelled => cancelled = true,
                _ => {}
            }
        }
        let mut values = BTreeMap::new();
        fn metrics<'a>(
            res: &'a EvalResult,
            type_name: &'a str,
        ) -> impl Iterator<Item = Metrics> + 'a {
            res.nodes
                .values()
                .filter(move |n| n.type_name == type_name)
                .filter_map(|n| Metrics::from_meta(n.meta.get("metrics")?))
        }
        for m in metrics(res, "Evaluate") {
            values.extend(m.values.iter().map(|(k, v)| (k.clone(), *v)));
        }
        for m in metrics(res, "TrackingError") {
            for (k, out) in [
                ("mean_error_pct", "track_mean_pct"),
                ("worst_frame_error_pct", "track_worst_pct"),
                ("p90_error_pct", "track_p90_pct"),
            ] {
                if let Some(v) = m.values.get(k) {
                    values.insert(out.into(), *v);
                }
            }
        }
        for (_, n) in res
            .nodes
            .iter()
            .filter(|(_, n)| !matches!(n.type_name.as_str(), "Evaluate" | "TrackingError"))
        {
            if let Some(m) = n.meta.get("metrics").and_then(Metrics::from_meta) {
                for (k, v) in &m.values {
                    values.entry(k.clone()).or_insert(*v);
                }
            }
        }
        let ok = failed.is_empty() && !cancelled;
        Outcome {
            ok,
            transient: !ok && (failed.is_empty() || transient),
            error: (!failed.is_empty()).then(|| failed.join("; ")),
            values,
        }
    }
}

/// A progress bar over `len` evaluations: `{pos}/{len} <what>`, elapsed time, ETA and a message.
pub fn progress_bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{{bar:30}} {{pos}}/{{len}} {what}, {{elapsed}} elapsed, ETA {{eta}} {{msg}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

/// Colours of the series in the plots, in table order (blue, orange, green, grey, purple).
pub const COLOURS: [([u8; 3], &str); 5] = [
    ([31, 119, 180], "blue"),
    ([255, 127, 14], "orange"),
    ([44, 160, 44], "green"),
    ([127, 127, 127], "grey"),
    ([148, 103, 189], "purple"),
];

/// One group of bars (a case): one value per series, drawn left to right in [`COLOURS`].
pub struct BarGroup {
    pub values: Vec<Option<f64>>,
    /// Draw a separator and a gap before this group (e.g. between the halves of a suite).
    pub gap_before: bool,
}

/// A bar chart: per group (numbered 1… below the axis) one coloured bar per series, dashed lines at 1 (the
/// no-motion floor) and 0.5 (the goal), a grid every 0.5 up to `ymax`. Bars are clipped at `ymax` (a clipped bar
/// gets a black cap); missing and non-finite values are left out.
pub fn bar_chart(groups: &[BarGroup], series: usize, ymax: f64) -> Result<Vec<u8>> {
    let nm = series.max(1) as i64;
    let bar = 6i64;
    let group = nm * bar + 6;
    let gap = 24i64;
    let (left, right, top, bottom) = (50i64, 16i64, 16i64, 40i64);
    let n = groups.len() as i64;
    let w = (left + right + n * group + gap).max(200);
    let h = 360i64;
    let mut cv = t4d_nodes::evaluate::Canvas::new(w as usize, h as usize);
    let plot_h = h - top - bottom;
    let y_of = |v: f64| top + plot_h - ((v / ymax).clamp(0.0, 1.0) * plot_h as f64).round() as i64;
    // grid and labels every 0.5
    let mut g = 0.0;
    while g <= ymax + 1e-9 {
        let y = y_of(g);
        let dash = (g - 1.0).abs() < 1e-9 || (g - 0.5).abs() < 1e-9;
        let c = if dash { [90, 90, 90] } else { [225, 225, 225] };
        let mut x = left;
        while x < w - right {
            let len = if dash { 6 } else { w };
            cv.rect(x, y, (x + len - 1).min(w - right), y, c);
            x += if dash { 10 } else { w };
        }
        cv.text(6, y - 5, &format!("{g:.1}"), 2, [0, 0, 0]);
        g += 0.5;
    }
    cv.rect(left, top, left, top + plot_h, [0, 0, 0]);
    cv.rect(left, top + plot_h, w - right, top + plot_h, [0, 0, 0]);
    let mut x = left + 4;
    for (i, grp) in groups.iter().enumerate() {
        if grp.gap_before {
            cv.rect(
                x + gap / 2 - 1,
                top,
                x + gap / 2,
                top + plot_h,
                [160, 160, 160],
            );
            x += gap;
        }
        for (k, v) in grp.values.iter().enumerate() {
            if let Some(v) = v.filter(|v| v.is_finite()) {
                let x0 = x + k as i64 * bar;
                cv.rect(
                    x0,
                    y_of(v),
                    x0 + bar - 2,
                    top + plot_h - 1,
                    COLOURS[k % COLOURS.len()].0,
                );
                if v > ymax {
                    cv.rect(x0, top, x0 + bar - 2, top + 2, [0, 0, 0]);
                }
            }
        }
        let label = format!("{}", i + 1);
        let tw = label.len() as i64 * 4 * 2;
        cv.text(
            x + (nm * bar - tw) / 2,
            top + plot_h + 8,
            &label,
            2,
            [0, 0, 0],
        );
        x += group;
    }
    Ok(cv.png()?)
}

//! The suite's outputs: the markdown table (per half, per case and method, the means and the wins), the case
//! table, and the bar charts.

use anyhow::Result;

use super::{Case, Half, Row, SuiteFile};
use crate::common::{bar_chart, BarGroup};

fn fmt(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.digits$}"),
        _ => "–".into(),
    }
}

fn mean(xs: impl Iterator<Item = f64>) -> Option<f64> {
    let v: Vec<f64> = xs.filter(|x| x.is_finite()).collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// The file's methods that have rows, in table order.
fn methods_run<'a>(file: &'a SuiteFile, rows: &[Row]) -> Vec<&'a str> {
    file.methods
        .iter()
        .map(|(m, _)| m.as_str())
        .filter(|m| rows.iter().any(|r| r.method == *m))
        .collect()
}

/// Metric keys of a row that the table shows per method.
const PER_METHOD: [(&str, &str, usize); 4] = [
    ("pje", "PJE", 2),
    ("re_ratio", "RE×", 2),
    ("lpe_ratio", "LPE×", 2),
    ("strain_p99_mean", "strain", 2),
];

/// Markdown: per half, a row per case (tracking, then per method PJE, RE and LPE over the floor, strain), the
/// mean over the half, and how often the first method beats all others on both RE and LPE.
pub fn markdown(file: &SuiteFile, rows: &[Row]) -> String {
    let methods = methods_run(file, rows);
    let mut s = String::new();
    for half in [Half::Tuning, Half::Check] {
        let cases: Vec<&Case> = file
            .cases
            .iter()
            .filter(|c| c.half == half && rows.iter().any(|r| r.case == c.id))
            .collect();
        if cases.is_empty() {
            continue;
        }
        s += &format!("\n### {} half ({} cases)\n\n", half.name(), cases.len());
        s += &table_header(&methods);
        for c in &cases {
            s += &case_row(rows, &methods, c);
        }
        s += &mean_row(rows, &methods, &cases);
        s += &half_summary(rows, &methods, &cases);
    }
    s
}

/// Metric `key` of the successful row of `case` and `method`.
fn get(rows: &[Row], case: &str, method: &str, key: &str) -> Option<f64> {
    rows.iter()
        .find(|r| r.case == case && r.method == method && r.ok)
        .and_then(|r| r.values.get(key).copied())
}

/// The total time of `rows` in seconds.
fn seconds<'r>(rows: impl Iterator<Item = &'r Row>) -> f64 {
    rows.map(|r| r.ms).sum::<f64>() / 1e3
}

/// The header and separator lines of a half's table.
fn table_header(methods: &[&str]) -> String {
    let mut s = String::from("| case | track mean / worst / p90 % |");
    for m in methods {
        for (_, h, _) in PER_METHOD {
            s += &format!(" {m} {h} |");
        }
    }
    s += " time s |\n|---|---|";
    for _ in methods {
        s += &"---|".repeat(PER_METHOD.len());
    }
    s += "---|\n";
    s
}

/// A case's line: its tracking error, the per-method metrics and the time of all its rows.
fn case_row(rows: &[Row], methods: &[&str], c: &Case) -> String {
    let track = rows
        .iter()
        .find(|r| r.case == c.id && r.values.contains_key("track_mean_pct"))
        .map(|r| {
            format!(
                "{} / {} / {}",
                fmt(r.values.get("track_mean_pct").copied(), 2),
                fmt(r.values.get("track_worst_pct").copied(), 2),
                fmt(r.values.get("track_p90_pct").copied(), 2)
            )
        })
        .unwrap_or_else(|| "–".into());
    let mut s = format!("| {} | {track} |", c.id);
    for m in methods {
        for (k, _, d) in PER_METHOD {
            s += &format!(" {} |", fmt(get(rows, &c.id, m, k), d));
        }
    }
    let secs = seconds(rows.iter().filter(|r| r.case == c.id));
    s += &format!(" {secs:.1} |\n");
    s
}

/// The half's mean line: the first method's tracking (mean / max of worst / mean p90), the per-method means
/// and the total time.
fn mean_row(rows: &[Row], methods: &[&str], cases: &[&Case]) -> String {
    let first = methods.first().copied().unwrap_or("");
    let track_mean = mean(
        cases
            .iter()
            .filter_map(|c| get(rows, &c.id, first, "track_mean_pct")),
    );
    let track_worst = cases
        .iter()
        .filter_map(|c| get(rows, &c.id, first, "track_worst_pct"))
        .fold(None, |a: Option<f64>, b| Some(a.map_or(b, |a| a.max(b))));
    let track_p90 = mean(
        cases
            .iter()
            .filter_map(|c| get(rows, &c.id, first, "track_p90_pct")),
    );
    let mut s = format!(
        "| **mean** (track: mean / max of worst / mean p90) | {} / {} / {} |",
        fmt(track_mean, 2),
        fmt(track_worst, 2),
        fmt(track_p90, 2)
    );
    for m in methods {
        for (k, _, d) in PER_METHOD {
            s += &format!(
                " **{}** |",
                fmt(mean(cases.iter().filter_map(|c| get(rows, &c.id, m, k))), d)
            );
        }
    }
    let secs = seconds(rows.iter().filter(|r| cases.iter().any(|c| c.id == r.case)));
    s += &format!(" {secs:.0} |\n");
    s
}

/// The line under a half's table: how often the first method beats all others on both RE and LPE, how often
/// tracking stays within 1.5 %, and the failed rows.
fn half_summary(rows: &[Row], methods: &[&str], cases: &[&Case]) -> String {
    let first = methods.first().copied().unwrap_or("");
    let mut s = String::new();
    let failed: Vec<String> = rows
        .iter()
        .filter(|r| !r.ok && cases.iter().any(|c| c.id == r.case))
        .map(|r| format!("{}/{}", r.case, r.method))
        .collect();
    if methods.len() > 1 {
        let wins = cases
            .iter()
            .filter(|c| {
                let (Some(re), Some(lpe)) = (
                    get(rows, &c.id, first, "re"),
                    get(rows, &c.id, first, "lpe"),
                ) else {
                    return false;
                };
                methods[1..].iter().all(|m| {
                    get(rows, &c.id, m, "re").is_none_or(|x| re < x)
                        && get(rows, &c.id, m, "lpe").is_none_or(|x| lpe < x)
                })
            })
            .count();
        s += &format!(
            "\n{first} beats {} on both RE and LPE in {wins} of {} cases ({:.0} %).",
            methods[1..].join(" and "),
            cases.len(),
            100.0 * wins as f64 / cases.len() as f64
        );
    }
    let track_ok = cases
        .iter()
        .filter(|c| get(rows, &c.id, first, "track_worst_pct").is_some_and(|w| w <= 1.5))
        .count();
    s += &format!(
        " Tracking ≤ 1.5 % at every frame in {track_ok} of {} cases.",
        cases.len()
    );
    if !failed.is_empty() {
        s += &format!(" Failed: {}.", failed.join(", "));
    }
    s += "\n";
    s
}

/// Case descriptions (model, clip, camera, sensor) as a markdown table.
pub fn case_table(file: &SuiteFile) -> String {
    let mut s = String::from(
        "| case | half | model | clip | frames @ fps | azimuth / elevation ° | noise mm | target |\n|---|---|---|---|---|---|---|---|\n",
    );
    for c in &file.cases {
        s += &format!(
            "| {} | {} | {} | {} | {} @ {} | {} / {} | {} | {} |\n",
            c.id,
            c.half.name(),
            c.model,
            if c.clip.is_empty() {
                "(first)"
            } else {
                &c.clip
            },
            c.frames,
            c.fps,
            c.azimuth,
            c.elevation,
            c.noise_mm,
            if c.target_bone_scale.is_empty() {
                "self".to_string()
            } else {
                format!("`{}`", c.target_bone_scale)
            }
        );
    }
    s
}

/// A bar chart of one metric (e.g. `re_ratio`) per case (numbered 1… in table order, tuning half then check
/// half, the halves separated by a gap) and method (coloured bars, [`crate::common::COLOURS`]), with dashed lines at 1 (the
/// no-motion floor) and 0.5 (the goal). Bars are clipped at `ymax` (a clipped bar gets a black cap).
pub fn plot(file: &SuiteFile, rows: &[Row], key: &str, ymax: f64) -> Result<Vec<u8>> {
    let methods = methods_run(file, rows);
    let mut groups: Vec<BarGroup> = Vec::new();
    for half in [Half::Tuning, Half::Check] {
        let mut first = true;
        for c in file
            .cases
            .iter()
            .filter(|c| c.half == half && rows.iter().any(|r| r.case == c.id))
        {
            let values = methods
                .iter()
                .map(|m| {
                    rows.iter()
                        .find(|r| r.case == c.id && r.method == *m && r.ok)
                        .and_then(|r| r.values.get(key).copied())
                })
                .collect();
            groups.push(BarGroup {
                values,
                gap_before: first && half == Half::Check && !groups.is_empty(),
            });
            first = false;
        }
    }
    bar_chart(&groups, methods.len(), ymax)
}

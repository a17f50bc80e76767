//! The batch summary, built from the per-case folders: `OUT/summary.csv` (id, status, ms, every metric, error),
//! `OUT/summary.md` (a table of the main metrics, the failures, and a plot where the graphs have `Evaluate`) and
//! `OUT/plot.png`.

use std::collections::BTreeSet;
use std::path::PathBuf;

use anyhow::Result;

use super::{complete, manifest::Manifest, transient, CaseReport, EXIT_FAILED, EXIT_OK, REPORT};
use crate::common::{bar_chart, BarGroup, COLOURS};

/// One case's line of the summary.
pub struct Row {
    pub id: String,
    /// ok, failed, incomplete (its report or files are not valid) or missing (not run).
    pub status: String,
    pub ms: Option<f64>,
    pub metrics: std::collections::BTreeMap<String, f64>,
    pub error: Option<String>,
}

pub struct Summary {
    pub rows: Vec<Row>,
    /// The markdown table (also printed).
    pub table: String,
    csv: String,
    md: String,
    png: Option<Vec<u8>>,
}

/// Metrics of the markdown table, when any case has them: key, header, digits.
const COLUMNS: [(&str, &str, usize); 6] = [
    ("pje", "PJE", 2),
    ("re_ratio", "RE×", 2),
    ("lpe_ratio", "LPE×", 2),
    ("strain_p99_mean", "strain", 2),
    ("track_mean_pct", "track mean %", 2),
    ("track_worst_pct", "track worst %", 2),
];

/// The plot's series: key and name.
const PLOTTED: [(&str, &str); 2] = [("re_ratio", "RE"), ("lpe_ratio", "LPE")];

fn read_row(m: &Manifest, i: usize) -> Row {
    let case = &m.cases[i];
    let report = std::fs::read_to_string(case.dir.join(REPORT))
        .ok()
        .and_then(|t| serde_json::from_str::<CaseReport>(&t).ok());
    let mut row = Row {
        id: case.id.clone(),
        status: "missing".into(),
        ms: None,
        metrics: Default::default(),
        error: None,
    };
    let Some(r) = report else {
        if case.dir.join(REPORT).exists() {
            row.status = "incomplete".into();
            row.error = Some(format!("{} is not a valid report", REPORT));
        }
        return row;
    };
    row.ms = Some(r.ms);
    row.metrics = r.metrics.clone();
    if r.status != "ok" {
        row.status = "failed".into();
        let kind = r.failure.as_deref().unwrap_or("permanent");
        row.error = Some(format!("{kind}: {}", r.error.unwrap_or_default()));
    } else {
        match complete(case) {
            Ok(_) => row.status = "ok".into(),
            Err(why) => {
                row.status = "incomplete".into();
                row.error = Some(why);
            }
        }
    }
    row
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn num(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.digits$}"),
        _ => "–".into(),
    }
}

/// Read every case's folder and build the summary.
pub fn collect(m: &Manifest) -> Summary {
    let rows: Vec<Row> = (0..m.cases.len()).map(|i| read_row(m, i)).collect();
    let keys: BTreeSet<&str> = rows
        .iter()
        .flat_map(|r| r.metrics.keys().map(String::as_str))
        .collect();
    // CSV: every metric.
    let mut csv = String::from("id,status,ms");
    for k in &keys {
        csv += &format!(",{}", csv_field(k));
    }
    csv += ",error\n";
    for r in &rows {
        csv += &format!(
            "{},{},{}",
            csv_field(&r.id),
            r.status,
            r.ms.map_or(String::new(), |ms| format!("{ms:.1}"))
        );
        for k in &keys {
            csv += &format!(
                ",{}",
                r.metrics.get(*k).map_or(String::new(), |v| v.to_string())
            );
        }
        csv += &format!(",{}\n", csv_field(r.error.as_deref().unwrap_or("")));
    }
    // Markdown: the main metrics that any case has.
    let cols: Vec<_> = COLUMNS
        .iter()
        .filter(|(k, _, _)| keys.contains(k))
        .collect();
    let mut table = String::from("| # | case | status | time s |");
    for (_, h, _) in &cols {
        table += &format!(" {h} |");
    }
    table += &format!("\n|---|---|---|---|{}\n", "---|".repeat(cols.len()));
    for (i, r) in rows.iter().enumerate() {
        table += &format!(
            "| {} | {} | {} | {} |",
            i + 1,
            r.id,
            r.status,
            num(r.ms.map(|ms| ms / 1e3), 1)
        );
        for (k, _, d) in &cols {
            table += &format!(" {} |", num(r.metrics.get(*k).copied(), *d));
        }
        table += "\n";
    }
    let count = |s: &str| rows.iter().filter(|r| r.status == s).count();
    let mut md = format!("# Batch {}\n\n", m.path.display());
    if !m.file.description.is_empty() {
        md += &format!("{}\n\n", m.file.description);
    }
    md += &format!(
        "{} cases: {} ok, {} failed, {} incomplete, {} missing; {:.1} s of evaluation in all.\n\n{table}",
        rows.len(),
        count("ok"),
        count("failed"),
        count("incomplete"),
        count("missing"),
        rows.iter().filter_map(|r| r.ms).sum::<f64>() / 1e3
    );
    let plotted = PLOTTED.iter().any(|(k, _)| keys.contains(k));
    let png = plotted
        .then(|| {
            let groups: Vec<BarGroup> = rows
                .iter()
                .map(|r| BarGroup {
                    values: PLOTTED
                        .iter()
                        .map(|(k, _)| r.metrics.get(*k).copied())
                        .collect(),
                    gap_before: false,
                })
                .collect();
            bar_chart(&groups, PLOTTED.len(), 2.0)
        })
        .and_then(|p| p.ok());
    if png.is_some() {
        let legend: Vec<String> = PLOTTED
            .iter()
            .zip(COLOURS)
            .map(|((_, name), (_, colour))| format!("{name} {colour}"))
            .collect();
        md += &format!(
            "\n## Plot\n\nRE and LPE over the no-motion floor per case (numbered as in the table; {}): the dashed \
             lines are the floor (1) and the goal (0.5); bars are clipped at 2.\n\n![RE and LPE / floor](plot.png)\n",
            legend.join(", ")
        );
    } else {
        md += "\nNo case has an `Evaluate` node: no plot.\n";
    }
    let problems: Vec<&Row> = rows.iter().filter(|r| r.status != "ok").collect();
    if !problems.is_empty() {
        md += "\n## Not ok\n\n";
        for r in problems {
            md += &format!(
                "- `{}`: {}{}\n",
                r.id,
                r.status,
                r.error
                    .as_deref()
                    .map_or(String::new(), |e| format!(": {e}"))
            );
        }
    }
    Summary {
        rows,
        table,
        csv,
        md,
        png,
    }
}

impl Summary {
    fn files(&self, m: &Manifest) -> Vec<(PathBuf, &[u8])> {
        let mut f = vec![
            (m.out.join("summary.csv"), self.csv.as_bytes()),
            (m.out.join("summary.md"), self.md.as_bytes()),
        ];
        if let Some(p) = &self.png {
            f.push((m.out.join("plot.png"), p.as_slice()));
        }
        f
    }

    /// Write the summary files together (atomically), unless they already hold exactly this; true if written.
    pub fn write(&self, m: &Manifest) -> Result<bool> {
        let files = self.files(m);
        let same = files
            .iter()
            .all(|(p, b)| std::fs::read(p).is_ok_and(|old| old == *b));
        if same {
            return Ok(false);
        }
        let refs: Vec<(&std::path::Path, &[u8])> =
            files.iter().map(|(p, b)| (p.as_path(), *b)).collect();
        t4d_runtime::write_atomic_all(&refs).map_err(|e| transient(m.out.display(), e))?;
        if self.png.is_none() {
            let _ = std::fs::remove_file(m.out.join("plot.png"));
        }
        Ok(true)
    }

    /// The files, for messages.
    pub fn written(&self, m: &Manifest) -> String {
        let names: Vec<String> = self
            .files(m)
            .iter()
            .map(|(p, _)| p.display().to_string())
            .collect();
        names.join(", ")
    }

    /// 0 when every case is ok, else 1.
    pub fn exit_code(&self) -> i32 {
        if self.rows.iter().all(|r| r.status == "ok") {
            EXIT_OK
        } else {
            EXIT_FAILED
        }
    }
}

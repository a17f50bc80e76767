//! `t4d-graph suite SUITE.ron`: the quality suite. Every case (a model, a clip, a camera, a sensor, optionally a
//! re-proportioned target) runs through every method's graph (ours, Zhang 2013, Le 2014) with one shared cache,
//! and one table reports, per case and method: tracking error, PJE, RE and LPE as ratios to the no-motion floor,
//! the target's edge strain and the time; then the means over the *tuning* and the *check* half.
//!
//! A case is turned into `--set` overrides of the method graphs, which must have the node ids of
//! `graphs/eval.ron`: `source` and `target` (LoadAnimatedMesh), `render` (RenderDepth), `tracking`
//! (TrackingError) and `evaluate` (Evaluate). Paths in the suite file resolve against its folder.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use t4d_runtime::{Cache, Evaluator, Graph, Registry};

use crate::common::{bar_chart, progress_bar, BarGroup, Outcome};

/// Which half of the suite a case belongs to. Tune on `Tuning` only; `Check` measures generalisation.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq, PartialOrd, Ord)]
pub enum Half {
    Tuning,
    Check,
}

impl Half {
    fn name(self) -> &'static str {
        match self {
            Half::Tuning => "tuning",
            Half::Check => "check",
        }
    }
}

fn one() -> f64 {
    1.0
}
fn thirty() -> f64 {
    30.0
}

/// An animated model the cases refer to by name.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Model {
    pub path: PathBuf,
    /// LoadAnimatedMesh's `scale` (RobotExpressive: 100).
    #[serde(default = "one")]
    pub scale: f64,
}

/// One case of the suite.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Case {
    pub id: String,
    pub half: Half,
    pub model: String,
    /// glTF animation name or index ("" = the first).
    #[serde(default)]
    pub clip: String,
    pub frames: usize,
    #[serde(default = "thirty")]
    pub fps: f64,
    pub azimuth: f64,
    pub elevation: f64,
    #[serde(default)]
    pub noise_mm: f64,
    /// Re-proportion the target (LoadAnimatedMesh `bone_scale`): a cross-character case. "" = self-transfer.
    #[serde(default)]
    pub target_bone_scale: String,
    /// Further `ID.PARAM=VALUE` overrides for every method's graph.
    #[serde(default)]
    pub set: Vec<String>,
}

/// The suite file (RON).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuiteFile {
    #[serde(default)]
    pub description: String,
    /// (name, graph) in table order; the first is "ours", compared against the others.
    pub methods: Vec<(String, PathBuf)>,
    /// Overrides of one method's graph, applied after the case's (e.g. `"zhang":
    /// ["skeleton.type=group:skeleton/zhang.ron"]`: one graph, the skeletonizer group swapped).
    #[serde(default)]
    pub method_set: BTreeMap<String, Vec<String>>,
    pub models: BTreeMap<String, Model>,
    /// Overrides applied to every case before its own `set`.
    #[serde(default)]
    pub set: Vec<String>,
    pub cases: Vec<Case>,
}

/// A loaded, validated suite: every case's graph per method, ready to evaluate.
pub struct Suite {
    pub file: SuiteFile,
    pub dir: PathBuf,
    /// graphs[case][method]
    graphs: Vec<Vec<Graph>>,
}

/// Which cases to run.
#[derive(Clone, Debug, Default)]
pub struct Selection {
    pub half: Option<Half>,
    pub cases: Vec<String>,
    pub methods: Vec<String>,
}

/// The result of one (case, method).
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub case: String,
    pub half: Half,
    pub method: String,
    pub ok: bool,
    pub error: Option<String>,
    pub ms: f64,
    /// Evaluate's metrics (pje, re, lpe, re_static, …) and TrackingError's (`track_mean_pct`, `track_worst_pct`).
    pub values: BTreeMap<String, f64>,
}

fn case_sets(case: &Case, model: &Model, dir: &Path, index: usize) -> Vec<String> {
    let path = dir.join(&model.path);
    let mut sets = Vec::new();
    for node in ["source", "target"] {
        sets.push(format!("{node}.path={}", path.display()));
        // "" = the first clip (the method graphs may name another one)
        let clip = if case.clip.is_empty() {
            "0"
        } else {
            case.clip.as_str()
        };
        sets.push(format!("{node}.clip={clip}"));
        sets.push(format!("{node}.frames={}", case.frames));
        sets.push(format!("{node}.fps={}", case.fps));
        sets.push(format!("{node}.scale={}", model.scale));
    }
    if !case.target_bone_scale.is_empty() {
        sets.push(format!("target.bone_scale={}", case.target_bone_scale));
    }
    sets.push(format!("render.azimuth_deg={}", case.azimuth));
    sets.push(format!("render.elevation_deg={}", case.elevation));
    sets.push(format!("render.noise_mm={}", case.noise_mm));
    sets.push(format!("render.seed={}", index + 1));
    sets
}

impl Suite {
    /// Parse and validate the whole suite before anything runs: unique ids, known models, existing files, and
    /// every case's overrides applied to every method's graph and validated. Errors name the case.
    pub fn load(
        path: &Path,
        registry: &Registry,
        out: &Path,
        extra: &[(String, PathBuf)],
    ) -> Result<Suite> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading suite {}", path.display()))?;
        let mut file: SuiteFile = ron::Options::default()
            .from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}:{e}", path.display()))?;
        file.methods.extend(extra.iter().cloned());
        // Absolute, so that the paths given to the graphs do not resolve against the graphs' own folders.
        let dir = std::path::absolute(path.parent().unwrap_or(Path::new(".")))
            .with_context(|| format!("resolving the folder of {}", path.display()))?;
        if file.methods.is_empty() {
            bail!("{}: `methods` is empty", path.display());
        }
        let mut ids = BTreeSet::new();
        for c in &file.cases {
            if !ids.insert(c.id.as_str()) {
                bail!("{}: case `{}` appears twice", path.display(), c.id);
            }
            if c.id.is_empty() || c.id.contains(['/', '\\']) {
                bail!(
                    "{}: case id `{}` must be non-empty and have no slashes",
                    path.display(),
                    c.id
                );
            }
        }
        for (name, m) in &file.models {
            let p = dir.join(&m.path);
            if !p.is_file() {
                bail!(
                    "{}: model `{name}`: file {} does not exist",
                    path.display(),
                    p.display()
                );
            }
        }
        let mut methods = BTreeSet::new();
        for (name, _) in &file.methods {
            if !methods.insert(name.as_str()) {
                bail!("{}: method `{name}` appears twice", path.display());
            }
        }
        for name in file.method_set.keys() {
            if !methods.contains(name.as_str()) {
                bail!(
                    "{}: method_set: no method `{name}` (methods: {})",
                    path.display(),
                    methods.iter().copied().collect::<Vec<_>>().join(", ")
                );
            }
        }
        let mut graphs = Vec::new();
        for (i, c) in file.cases.iter().enumerate() {
            let model = file.models.get(&c.model).with_context(|| {
                format!(
                    "{}: case `{}`: unknown model `{}` (models: {})",
                    path.display(),
                    c.id,
                    c.model,
                    file.models.keys().cloned().collect::<Vec<_>>().join(", ")
                )
            })?;
            let mut per = Vec::new();
            for (name, gpath) in &file.methods {
                let gpath = dir.join(gpath);
                let mut g = Graph::load(&gpath).map_err(|e| {
                    anyhow::anyhow!("suite {} method `{name}`: {e}", path.display())
                })?;
                let json = out.join(&c.id).join(format!("{name}.json"));
                let mut sets = case_sets(c, model, &dir, i);
                sets.extend(file.set.iter().cloned());
                sets.extend(c.set.iter().cloned());
                sets.extend(file.method_set.get(name).into_iter().flatten().cloned());
                sets.push(format!("evaluate.out={}", json.display()));
                for s in &sets {
                    g.set_param_cli(registry, s, &dir).map_err(|e| {
                        anyhow::anyhow!(
                            "{}: case `{}`, method `{name}` ({}): {e}",
                            path.display(),
                            c.id,
                            gpath.display()
                        )
                    })?;
                }
                g.validate(registry).map_err(|e| {
                    anyhow::anyhow!("{}: case `{}`, method `{name}`: {e}", path.display(), c.id)
                })?;
                for node in ["evaluate", "tracking"] {
                    if !g.nodes.contains_key(node) {
                        bail!(
                            "{}: method `{name}`: graph {} has no node `{node}`",
                            path.display(),
                            gpath.display()
                        );
                    }
                }
                per.push(g);
            }
            graphs.push(per);
        }
        Ok(Suite { file, dir, graphs })
    }

    fn selected(&self, sel: &Selection) -> Result<Vec<usize>> {
        for c in &sel.cases {
            if !self.file.cases.iter().any(|k| &k.id == c) {
                bail!("--case {c}: no such case");
            }
        }
        for m in &sel.methods {
            if !self.file.methods.iter().any(|(k, _)| k == m) {
                bail!("--method {m}: no such method");
            }
        }
        Ok((0..self.file.cases.len())
            .filter(|&i| {
                let c = &self.file.cases[i];
                sel.half.is_none_or(|h| h == c.half)
                    && (sel.cases.is_empty() || sel.cases.contains(&c.id))
            })
            .collect())
    }

    /// Evaluate the selected cases (sequentially; each evaluation is parallel inside), one shared cache.
    pub fn run(
        &self,
        registry: &Arc<Registry>,
        cache: Arc<Cache>,
        sel: &Selection,
    ) -> Result<Vec<Row>> {
        let cases = self.selected(sel)?;
        let methods: Vec<usize> = (0..self.file.methods.len())
            .filter(|&m| sel.methods.is_empty() || sel.methods.contains(&self.file.methods[m].0))
            .collect();
        let total = (cases.len() * methods.len()) as u64;
        let pb = progress_bar(total, "cases×methods");
        let ev = Evaluator::new(registry.clone(), cache).with_target_loading(false);
        let targets = vec!["evaluate".to_string(), "tracking".to_string()];
        let mut rows = Vec::new();
        for &ci in &cases {
            let case = &self.file.cases[ci];
            for &mi in &methods {
                let method = &self.file.methods[mi].0;
                pb.set_message(format!("{} / {method}", case.id));
                let t0 = Instant::now();
                let res = ev.evaluate(&self.graphs[ci][mi], &targets);
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                let mut row = Row {
                    case: case.id.clone(),
                    half: case.half,
                    method: method.clone(),
                    ok: false,
                    error: None,
                    ms,
                    values: BTreeMap::new(),
                };
                match res {
                    Err(e) => row.error = Some(e.to_string()),
                    Ok(res) => {
                        let o = Outcome::of(&res);
                        (row.ok, row.error, row.values) = (o.ok, o.error, o.values);
                    }
                }
                if let Some(e) = &row.error {
                    pb.suspend(|| eprintln!("error: case `{}`, method `{method}`: {e}", case.id));
                }
                rows.push(row);
                pb.inc(1);
            }
        }
        pb.finish_and_clear();
        Ok(rows)
    }
}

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
    let get = |case: &str, method: &str, key: &str| -> Option<f64> {
        rows.iter()
            .find(|r| r.case == case && r.method == method && r.ok)
            .and_then(|r| r.values.get(key).copied())
    };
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
        s += "| case | track mean / worst % |";
        for m in &methods {
            for (_, h, _) in PER_METHOD {
                s += &format!(" {m} {h} |");
            }
        }
        s += " time s |\n|---|---|";
        for _ in &methods {
            s += &"---|".repeat(PER_METHOD.len());
        }
        s += "---|\n";
        let first = methods.first().copied().unwrap_or("");
        for c in &cases {
            let track = rows
                .iter()
                .find(|r| r.case == c.id && r.values.contains_key("track_mean_pct"))
                .map(|r| {
                    format!(
                        "{} / {}",
                        fmt(r.values.get("track_mean_pct").copied(), 2),
                        fmt(r.values.get("track_worst_pct").copied(), 2)
                    )
                })
                .unwrap_or_else(|| "–".into());
            s += &format!("| {} | {track} |", c.id);
            for m in &methods {
                for (k, _, d) in PER_METHOD {
                    s += &format!(" {} |", fmt(get(&c.id, m, k), d));
                }
            }
            let secs: f64 = rows
                .iter()
                .filter(|r| r.case == c.id)
                .map(|r| r.ms)
                .sum::<f64>()
                / 1e3;
            s += &format!(" {secs:.1} |\n");
        }
        // mean row
        let track_mean = mean(
            cases
                .iter()
                .filter_map(|c| get(&c.id, first, "track_mean_pct")),
        );
        let track_worst = cases
            .iter()
            .filter_map(|c| get(&c.id, first, "track_worst_pct"))
            .fold(None, |a: Option<f64>, b| Some(a.map_or(b, |a| a.max(b))));
        s += &format!(
            "| **mean** (track: mean / max of worst) | {} / {} |",
            fmt(track_mean, 2),
            fmt(track_worst, 2)
        );
        for m in &methods {
            for (k, _, d) in PER_METHOD {
                s += &format!(
                    " **{}** |",
                    fmt(mean(cases.iter().filter_map(|c| get(&c.id, m, k))), d)
                );
            }
        }
        let secs: f64 = rows
            .iter()
            .filter(|r| cases.iter().any(|c| c.id == r.case))
            .map(|r| r.ms)
            .sum::<f64>()
            / 1e3;
        s += &format!(" {secs:.0} |\n");
        let failed: Vec<String> = rows
            .iter()
            .filter(|r| !r.ok && cases.iter().any(|c| c.id == r.case))
            .map(|r| format!("{}/{}", r.case, r.method))
            .collect();
        if methods.len() > 1 {
            let wins = cases
                .iter()
                .filter(|c| {
                    let (Some(re), Some(lpe)) = (get(&c.id, first, "re"), get(&c.id, first, "lpe"))
                    else {
                        return false;
                    };
                    methods[1..].iter().all(|m| {
                        get(&c.id, m, "re").is_none_or(|x| re < x)
                            && get(&c.id, m, "lpe").is_none_or(|x| lpe < x)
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
            .filter(|c| get(&c.id, first, "track_worst_pct").is_some_and(|w| w <= 1.5))
            .count();
        s += &format!(
            " Tracking ≤ 1.5 % at every frame in {track_ok} of {} cases.",
            cases.len()
        );
        if !failed.is_empty() {
            s += &format!(" Failed: {}.", failed.join(", "));
        }
        s += "\n";
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn repo() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
    }

    /// A suite over the bundled Fox, written into `dir`, with the given cases.
    fn write_suite(dir: &Path, cases: &str) -> PathBuf {
        let text = format!(
            r#"(
                methods: [("ours", "{g}/eval.ron"), ("zhang", "{g}/eval.ron")],
                method_set: {{ "zhang": ["skeleton.type=group:skeleton/zhang.ron"] }},
                models: {{ "fox": (path: "{fox}") }},
                cases: [{cases}],
            )"#,
            g = repo().join("graphs").display(),
            fox = repo().join("data/fox/Fox.glb").display(),
        );
        let p = dir.join("s.ron");
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn load_validates_every_case_and_names_it() {
        let reg = t4d_nodes::registry();
        let dir = tempfile::tempdir().unwrap();
        let ok = r#"(id: "a", half: Tuning, model: "fox", clip: "Walk", frames: 10, azimuth: 90.0, elevation: 10.0),
                    (id: "b", half: Check, model: "fox", clip: "Run", frames: 10, azimuth: 0.0, elevation: 0.0,
                     target_bone_scale: "Leg=1.2")"#;
        let s = Suite::load(&write_suite(dir.path(), ok), &reg, dir.path(), &[]).unwrap();
        assert_eq!(s.graphs.len(), 2);
        assert_eq!(s.graphs[0].len(), 2);
        let bad = [
            (
                r#"(id: "a", half: Tuning, model: "fox", frames: 10, azimuth: 0.0, elevation: 0.0),
                (id: "a", half: Check, model: "fox", frames: 10, azimuth: 0.0, elevation: 0.0)"#,
                "appears twice",
            ),
            (
                r#"(id: "a", half: Tuning, model: "cow", frames: 10, azimuth: 0.0, elevation: 0.0)"#,
                "unknown model `cow`",
            ),
            (
                r#"(id: "a", half: Tuning, model: "fox", frames: 10, azimuth: 0.0, elevation: 0.0, set: ["render.nope=1"])"#,
                "case `a`",
            ),
            (
                r#"(id: "a", half: Tuning, model: "fox", frames: 10, azimuth: 0.0, elevation: 0.0, noise_mm: 1e9)"#,
                "case `a`",
            ),
            (
                r#"(id: "a", half: Middle, model: "fox", frames: 10, azimuth: 0.0, elevation: 0.0)"#,
                "s.ron",
            ),
        ];
        for (cases, want) in bad {
            let e = Suite::load(&write_suite(dir.path(), cases), &reg, dir.path(), &[])
                .err()
                .map(|e| format!("{e:#}"))
                .unwrap_or_default();
            assert!(e.contains(want), "{cases}: {e}");
        }
    }

    fn row(case: &str, half: Half, method: &str, re: f64, lpe: f64) -> Row {
        let mut values = BTreeMap::new();
        for (k, v) in [
            ("re", re),
            ("lpe", lpe),
            ("re_ratio", re / 0.2),
            ("lpe_ratio", lpe / 0.2),
            ("pje", 1.0),
        ] {
            values.insert(k.to_string(), v);
        }
        values.insert("track_mean_pct".into(), 0.5);
        values.insert(
            "track_worst_pct".into(),
            if case == "c2" { 2.0 } else { 1.0 },
        );
        Row {
            case: case.into(),
            half,
            method: method.into(),
            ok: true,
            error: None,
            ms: 1000.0,
            values,
        }
    }

    #[test]
    fn markdown_means_and_wins_per_half() {
        let file = SuiteFile {
            description: String::new(),
            methods: vec![
                ("ours".into(), "a.ron".into()),
                ("zhang".into(), "b.ron".into()),
            ],
            method_set: BTreeMap::new(),
            models: BTreeMap::new(),
            set: vec![],
            cases: ["c1", "c2", "c3"]
                .iter()
                .map(|id| Case {
                    id: id.to_string(),
                    half: if *id == "c3" {
                        Half::Check
                    } else {
                        Half::Tuning
                    },
                    model: "fox".into(),
                    clip: String::new(),
                    frames: 10,
                    fps: 30.0,
                    azimuth: 0.0,
                    elevation: 0.0,
                    noise_mm: 0.0,
                    target_bone_scale: String::new(),
                    set: vec![],
                })
                .collect(),
        };
        let rows = vec![
            row("c1", Half::Tuning, "ours", 0.1, 0.1),
            row("c1", Half::Tuning, "zhang", 0.2, 0.2),
            row("c2", Half::Tuning, "ours", 0.1, 0.3),
            row("c2", Half::Tuning, "zhang", 0.2, 0.2),
            row("c3", Half::Check, "ours", 0.3, 0.3),
            row("c3", Half::Check, "zhang", 0.2, 0.2),
        ];
        let md = markdown(&file, &rows);
        assert!(md.contains("### tuning half (2 cases)"), "{md}");
        assert!(
            md.contains("ours beats zhang on both RE and LPE in 1 of 2 cases (50 %)"),
            "{md}"
        );
        assert!(
            md.contains("ours beats zhang on both RE and LPE in 0 of 1 cases (0 %)"),
            "{md}"
        );
        assert!(
            md.contains("Tracking ≤ 1.5 % at every frame in 1 of 2 cases"),
            "{md}"
        );
        // tuning mean of ours: RE× (0.5 + 0.5) / 2 = 0.50, LPE× (0.5 + 1.5) / 2 = 1.00
        assert!(md.contains("| **1.00** | **0.50** | **1.00** |"), "{md}");
        let png = plot(&file, &rows, "re_ratio", 2.0).unwrap();
        assert!(png.starts_with(&[0x89, b'P', b'N', b'G']));
    }
}

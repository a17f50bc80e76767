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

use crate::common::{progress_bar, Outcome, COLOURS};
use crate::SuiteArgs;

mod report;
pub use report::{case_table, markdown, plot};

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

/// `t4d-graph suite`: run the selection, print the table, write OUT/table.md, results.json and the two plots.
/// Exit code 0 when every evaluation succeeded, else 1.
pub fn command(registry: &Arc<Registry>, a: SuiteArgs) -> Result<i32> {
    let out = a.out.unwrap_or_else(|| {
        let stem = a
            .suite
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned());
        PathBuf::from("out/suite").join(stem.unwrap_or_else(|| "suite".into()))
    });
    let out = std::env::current_dir().unwrap_or_default().join(out);
    let mut extra = Vec::new();
    for w in &a.with {
        let (name, g) = w
            .split_once('=')
            .with_context(|| format!("--with {w:?}: expected NAME=GRAPH"))?;
        let g = std::path::absolute(g).with_context(|| format!("--with {w:?}"))?;
        extra.push((name.to_string(), g));
    }
    let s = Suite::load(&a.suite, registry, &out, &extra)?;
    let cache = if a.no_cache {
        Cache::memory_only()
    } else {
        Cache::with_disk(a.cache_dir.unwrap_or_else(|| s.dir.join(".t4d-cache")))
    };
    let sel = Selection {
        half: a.half.map(|h| {
            if h == "check" {
                Half::Check
            } else {
                Half::Tuning
            }
        }),
        cases: a.cases,
        methods: a.methods,
    };
    let rows = s.run(registry, Arc::new(cache), &sel)?;
    let table = markdown(&s.file, &rows);
    println!("{table}");
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut legend = String::new();
    for ((m, _), (_, colour)) in s.file.methods.iter().zip(COLOURS.iter().cycle()) {
        legend += &format!("{m} {colour}, ");
    }
    for (key, name) in [("re_ratio", "plot_re.png"), ("lpe_ratio", "plot_lpe.png")] {
        let png = plot(&s.file, &rows, key, 2.0)?;
        t4d_runtime::write_atomic(&out.join(name), &png)?;
    }
    let md = format!(
        "# {}\n\n{}\n\n## Cases\n\n{}\n## Results\n{table}\n## Plots\n\nRE and LPE over the no-motion floor \
         per case (numbered in table order; tuning half, then check half) and method ({}): the dashed lines \
         are the floor (1) and the goal (0.5); bars are clipped at 2.\n\n![RE / floor](plot_re.png)\n\n\
         ![LPE / floor](plot_lpe.png)\n",
        a.suite.display(),
        s.file.description,
        case_table(&s.file),
        legend.trim_end_matches(", ")
    );
    t4d_runtime::write_atomic(&out.join("table.md"), md.as_bytes())?;
    t4d_runtime::write_atomic(
        &out.join("results.json"),
        serde_json::to_string_pretty(&rows)?.as_bytes(),
    )?;
    println!(
        "wrote {}/table.md, results.json, plot_re.png and plot_lpe.png",
        out.display()
    );
    Ok(if rows.iter().all(|r| r.ok) { 0 } else { 1 })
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

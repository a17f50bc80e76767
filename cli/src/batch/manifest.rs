//! The batch manifest: a RON file listing the cases (an id, a graph, `--set` overrides), with defaults shared by
//! all. Loading validates the whole manifest before anything runs, and every error names the manifest, the
//! case's line and the case.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Deserialize;
use t4d_runtime::{Digest, Graph, KeyHasher, ParamKind, ParamValue, Registry};

/// Slurm settings of the manifest (each may be overridden on the command line).
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlurmSettings {
    /// CPUs per array task (`--cpus-per-task`; default 2).
    pub cpus_per_task: Option<u32>,
    /// Time limit per array task (`--time`, e.g. "00:30:00"; default 30 minutes).
    pub time: Option<String>,
    /// At most this many tasks at once (`--array=0-(N-1)%K`; default: all).
    pub max_parallel: Option<usize>,
    /// Partition (`--partition`; default: the cluster's default).
    pub partition: Option<String>,
    /// How often a task that failed transiently (exit 75) requeues itself (default 2).
    pub retries: Option<u32>,
    /// Further `#SBATCH` lines' arguments, e.g. "--mem=4G".
    pub sbatch_args: Vec<String>,
}

/// The manifest file as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestFile {
    #[serde(default)]
    pub description: String,
    /// The graph of every case that names none.
    #[serde(default)]
    pub graph: Option<PathBuf>,
    /// Overrides applied to every case before its own `set` (unless the case says `defaults: false`).
    #[serde(default)]
    pub set: Vec<String>,
    #[serde(default)]
    pub slurm: SlurmSettings,
    pub cases: Vec<CaseSpec>,
}

/// One case as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaseSpec {
    pub id: String,
    #[serde(default)]
    pub graph: Option<PathBuf>,
    /// `ID.PARAM=VALUE` overrides (paths resolve against the manifest's folder).
    #[serde(default)]
    pub set: Vec<String>,
    /// Apply the manifest's `set` before the case's own (default true).
    #[serde(default = "yes")]
    pub defaults: bool,
}

fn yes() -> bool {
    true
}

/// One validated case, ready to evaluate: its outputs redirected into `out/<id>/`.
pub struct Case {
    pub id: String,
    /// Line of the case in the manifest (1-based; 0 when not found).
    pub line: usize,
    pub graph_path: PathBuf,
    pub graph: Graph,
    /// `out/<id>/`.
    pub dir: PathBuf,
    /// Digest of the graph file's path and the case's graph after overrides: a finished case whose report
    /// carries another fingerprint is out of date.
    pub fingerprint: String,
}

/// A loaded, validated manifest.
pub struct Manifest {
    /// The manifest file, absolute.
    pub path: PathBuf,
    pub file: ManifestFile,
    pub cases: Vec<Case>,
    /// The output folder, absolute.
    pub out: PathBuf,
}

/// Names in the output folder that are not cases.
pub const RESERVED: [&str; 5] = ["logs", "slurm", "summary.csv", "summary.md", "plot.png"];

impl Manifest {
    /// `path:line: case `id`: ` for messages about one case.
    pub fn at(&self, case: &Case) -> String {
        located(&self.path, case.line, &case.id)
    }

    /// Parse and validate the whole manifest: unique, file-safe ids; every graph loads; every override applies;
    /// every graph validates with its outputs in `out/<id>/`; every input file exists.
    pub fn load(path: &Path, registry: &Registry, out: &Path) -> Result<Manifest> {
        let path = std::path::absolute(path)
            .with_context(|| format!("resolving manifest path {}", path.display()))?;
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading manifest {}", path.display()))?;
        // `graph: "a.ron"` rather than `graph: Some("a.ron")`.
        let file: ManifestFile = ron::Options::default()
            .with_default_extension(ron::extensions::Extensions::IMPLICIT_SOME)
            .from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}:{e}", path.display()))?;
        let dir = path.parent().unwrap_or(Path::new("/")).to_path_buf();
        if file.cases.is_empty() {
            bail!("{}: `cases` is empty", path.display());
        }
        let lines = case_lines(&text, &file.cases);
        let mut seen: BTreeMap<&str, usize> = BTreeMap::new();
        for (c, &line) in file.cases.iter().zip(&lines) {
            let at = located(&path, line, &c.id);
            if let Some(first) = seen.insert(c.id.as_str(), line) {
                bail!("{at}the id appears twice (first at line {first})");
            }
            let safe =
                c.id.chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || matches!(ch, '_' | '-' | '.'));
            if c.id.is_empty() || !safe || c.id.starts_with('.') {
                bail!(
                    "{at}an id must be non-empty, use only letters, digits, `_`, `-` and `.`, and not start \
                     with `.` (it names the case's output folder)"
                );
            }
            if RESERVED.contains(&c.id.as_str()) {
                bail!(
                    "{at}`{}` is reserved in the output folder ({})",
                    c.id,
                    RESERVED.join(", ")
                );
            }
        }
        let mut cases = Vec::new();
        for (c, &line) in file.cases.iter().zip(&lines) {
            let at = located(&path, line, &c.id);
            let case_dir = out.join(&c.id);
            let rel = c.graph.as_ref().or(file.graph.as_ref()).with_context(|| {
                format!("{at}no graph (give `graph` in the case, or a default `graph` at the top)")
            })?;
            let graph_path = dir.join(rel);
            let mut g = Graph::load(&graph_path).map_err(|e| anyhow::anyhow!("{at}{e}"))?;
            let defaults: &[String] = if c.defaults { &file.set } else { &[] };
            for s in defaults.iter().chain(&c.set) {
                g.set_param_cli(registry, s, &dir)
                    .map_err(|e| anyhow::anyhow!("{at}{e}"))?;
            }
            redirect_outputs(&mut g, registry, &case_dir);
            g.validate(registry)
                .map_err(|e| anyhow::anyhow!("{at}graph {}: {e}", graph_path.display()))?;
            check_inputs(&g, registry).map_err(|e| anyhow::anyhow!("{at}{e}"))?;
            let fingerprint = case_fingerprint(&g, &graph_path, registry)
                .map_err(|e| anyhow::anyhow!("{at}{e}"))?;
            cases.push(Case {
                id: c.id.clone(),
                line,
                graph_path,
                graph: g,
                dir: case_dir,
                fingerprint,
            });
        }
        Ok(Manifest {
            path,
            file,
            cases,
            out: out.to_path_buf(),
        })
    }
}

/// `path:line: case `id`: ` (without the line when it is unknown).
pub fn located(path: &Path, line: usize, id: &str) -> String {
    if line > 0 {
        format!("{}:{line}: case `{id}`: ", path.display())
    } else {
        format!("{}: case `{id}`: ", path.display())
    }
}

/// Every path param of `kind` (set or default, non-empty): node id, param name, value.
fn path_params(
    g: &Graph,
    registry: &Registry,
    kind: ParamKind,
) -> Vec<(String, &'static str, String)> {
    let mut v = Vec::new();
    for (id, n) in &g.nodes {
        let Some(info) = registry.info(&n.type_name) else {
            continue;
        };
        for spec in info.params.iter().filter(|s| s.kind == kind) {
            match n.params.get(spec.name).unwrap_or(&spec.default) {
                ParamValue::Str(s) if !s.is_empty() => v.push((id.clone(), spec.name, s.clone())),
                _ => {}
            }
        }
    }
    v
}

/// Every output path param of every node, moved into `dir` with its file name, so that a case writes only into
/// its own folder.
pub(crate) fn redirect_outputs(g: &mut Graph, registry: &Registry, dir: &Path) {
    for (id, param, s) in path_params(g, registry, ParamKind::OutputPath) {
        let name = Path::new(&s)
            .file_name()
            .map_or_else(|| param.into(), |f| f.to_os_string());
        let to = dir.join(name).to_string_lossy().into_owned();
        if let Some(n) = g.nodes.get_mut(&id) {
            n.params.insert(param.to_string(), ParamValue::Str(to));
        }
    }
}

/// A case's fingerprint: the graph file's path, the case's graph after overrides with its groups inlined (so an
/// edit to a group file counts), and the code of every node type it uses (type, version and code fingerprint), so
/// that a case finished by an older build of a node it uses is out of date. Input data edits are not covered: a
/// case whose capture changed is run again by a run without `--resume`.
fn case_fingerprint(g: &Graph, graph_path: &Path, registry: &Registry) -> Result<String> {
    let mut h = KeyHasher::new();
    h.str(env!("CARGO_PKG_VERSION"))
        .str(&graph_path.to_string_lossy());
    let flat = g
        .flatten(registry)
        .map_err(|e| anyhow::anyhow!("graph {}: {e}", graph_path.display()))?
        .graph;
    h.str(&flat.to_ron(registry));
    let types: std::collections::BTreeSet<&str> =
        flat.nodes.values().map(|n| n.type_name.as_str()).collect();
    for t in types {
        h.digest(&registry.code_identity(t));
    }
    Ok(h.finish().hex())
}

/// Every input path param names a file or folder that exists.
fn check_inputs(g: &Graph, registry: &Registry) -> Result<()> {
    for (id, param, s) in path_params(g, registry, ParamKind::InputPath) {
        let p = g.resolve_path(&s);
        if !p.exists() {
            bail!(
                "node `{id}`: param `{param}`: input {} does not exist",
                p.display()
            );
        }
    }
    Ok(())
}

/// The line of each case's `id: "…"` in the manifest text, in order (0 where not found).
fn case_lines(text: &str, cases: &[CaseSpec]) -> Vec<usize> {
    let mut from = 0;
    let mut lines = Vec::new();
    for c in cases {
        let needle = format!("\"{}\"", c.id);
        let mut found = None;
        let mut k = from;
        while let Some(off) = text.get(k..).and_then(|t| t.find(&needle)) {
            let at = k + off;
            let before = text[..at].trim_end();
            let key = before.strip_suffix(':').map(str::trim_end);
            let is_id = key.is_some_and(|b| {
                b.strip_suffix("id").is_some_and(|r| {
                    !r.ends_with(|ch: char| ch.is_ascii_alphanumeric() || ch == '_')
                })
            });
            if is_id {
                found = Some(at);
                break;
            }
            k = at + needle.len();
        }
        match found {
            Some(at) => {
                lines.push(text[..at].matches('\n').count() + 1);
                from = at + needle.len();
            }
            None => lines.push(0),
        }
    }
    lines
}

/// The content digest of a file, as hex (for the case report's file list).
pub fn file_digest(path: &Path) -> std::io::Result<String> {
    Ok(Digest::of(&std::fs::read(path)?).hex())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_of_cases_skip_comments_and_other_keys() {
        let text = "(\n  // case \"a\" is first\n  cases: [\n    (id: \"a\"), // grid: \"b\"\n\n    (id:\"b\"),\n    (  id :  \"a\"),\n  ],\n)";
        let cases: Vec<CaseSpec> = ["a", "b", "a", "zz"]
            .iter()
            .map(|id| CaseSpec {
                id: id.to_string(),
                graph: None,
                set: vec![],
                defaults: true,
            })
            .collect();
        assert_eq!(case_lines(text, &cases), vec![4, 6, 7, 0]);
    }

    /// A case finished by another build of a node it uses is out of date; one of a node it does not use is not.
    #[test]
    fn the_fingerprint_covers_the_code_of_the_nodes_used() {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let path = repo.join("graphs/eval.ron");
        let g = Graph::load(&path).expect("graphs/eval.ron loads");
        let with = |code: &dyn Fn(&str) -> Option<Digest>| {
            let mut r = t4d_nodes::registry();
            r.set_code_fingerprints(code);
            case_fingerprint(&g, &path, &r).expect("eval.ron flattens")
        };
        let base = with(&|_| Some(Digest([1; 32])));
        assert_eq!(base, with(&|_| Some(Digest([1; 32]))));
        let nicp_changed = with(&|t| Some(Digest([if t.contains("nicp") { 2 } else { 1 }; 32])));
        assert_ne!(base, nicp_changed, "NICP is in eval.ron");
        let zhang_changed = with(&|t| Some(Digest([if t.contains("zhang") { 2 } else { 1 }; 32])));
        assert_eq!(base, zhang_changed, "eval.ron uses ours, not Zhang");
        // SSDR is inside the `skeleton` group (graphs/groups/skeleton/ours.ron): the group is inlined.
        let ssdr_changed = with(&|t| Some(Digest([if t.contains("ssdr") { 2 } else { 1 }; 32])));
        assert_ne!(
            base, ssdr_changed,
            "SSDR is a member of eval.ron's skeleton group"
        );
    }
}

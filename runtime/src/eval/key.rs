//! Step 3.2 of an evaluation: a node's params (defaults and overrides, paths against the graph's folder) and
//! its cache key.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::files::TooManyFiles;
use super::inputs::InputRef;
use super::schedule::Pass;
use super::Evaluator;
use crate::digest::{Digest, KeyHasher};
use crate::graph::NodeDecl;
use crate::node::NodeInfo;
use crate::params::{ParamKind, ParamMap, ParamValue};

/// Why a node's key could not be made: an input path param whose content cannot be hashed.
#[derive(Debug, thiserror::Error)]
#[error("param `{param}`: {error}")]
pub(super) struct KeyError {
    param: &'static str,
    error: TooManyFiles,
}

impl Evaluator {
    /// Resolve params (defaults + overrides; paths against the graph folder) and hash the cache key: type,
    /// version, code fingerprint, bypass, params (input files by content) and the inputs' digests.
    pub(super) fn node_key(
        &self,
        pass: &Pass,
        decl: &NodeDecl,
        info: &NodeInfo,
        ins: &BTreeMap<String, InputRef>,
    ) -> Result<(Digest, ParamMap), KeyError> {
        let mut params = ParamMap::new();
        let mut h = KeyHasher::new();
        h.str(info.type_name)
            .u64(info.version as u64)
            .digest(
                &self
                    .registry
                    .code_fingerprint(info.type_name)
                    .unwrap_or(Digest([0; 32])),
            )
            .u64(decl.bypass as u64);
        let mut key_error: Option<KeyError> = None;
        for spec in &info.params {
            let mut v = decl
                .params
                .get(spec.name)
                .cloned()
                .unwrap_or_else(|| spec.default.clone());
            if matches!(spec.kind, ParamKind::InputPath | ParamKind::OutputPath) {
                if let ParamValue::Str(s) = &v {
                    v = ParamValue::Str(pass.graph.resolve_path(s).to_string_lossy().into_owned());
                }
            }
            h.str(spec.name);
            match (&v, spec.kind) {
                (ParamValue::Str(s), ParamKind::InputPath) if !s.is_empty() => {
                    let p = PathBuf::from(s);
                    // The content, and what of the path selects behaviour: its kind and its extension
                    // (`cube.obj` and a byte-identical `cube.off` are parsed differently).
                    match self.path_digest(&p) {
                        Ok(d) => {
                            h.str("content").digest(&d);
                        }
                        Err(error) => {
                            key_error.get_or_insert(KeyError {
                                param: spec.name,
                                error,
                            });
                        }
                    }
                    h.str(path_kind(&p)).str(&extension_of(&p));
                    if let Ok(mut f) = pass.input_files.lock() {
                        f.insert(p);
                    }
                }
                (ParamValue::Bool(b), _) => {
                    h.u64(*b as u64);
                }
                (ParamValue::Int(i), _) => {
                    h.u64(*i as u64);
                }
                (ParamValue::Float(x), _) => {
                    h.f64(*x);
                }
                (ParamValue::Str(s), _) => {
                    h.str(s);
                }
            }
            params.insert(spec.name.to_string(), v);
        }
        for (port, i) in ins {
            h.str(port).digest(&i.meta.digest);
        }
        match key_error {
            Some(e) => Err(e),
            None => Ok((h.finish(), params)),
        }
    }
}

fn path_kind(p: &Path) -> &'static str {
    match std::fs::metadata(p) {
        Ok(m) if m.is_dir() => "folder",
        Ok(_) => "file",
        Err(_) => "missing",
    }
}

fn extension_of(p: &Path) -> String {
    p.extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default()
}

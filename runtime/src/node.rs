//! The node model: a node type declares its name, version, ports and params ([`NodeInfo`]) and cooks input
//! values into output values ([`Node::cook`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use crate::cache::Cache;
use crate::digest::Digest;
use crate::events::{Event, EventSink};
use crate::params::{ParamMap, ParamSpec, Params};
use crate::port::{PortType, PortValue, Value, ValueError};

/// One input or output port.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PortSpec {
    pub name: &'static str,
    pub ty: PortType,
    /// An optional input may be left unconnected.
    pub optional: bool,
    pub doc: &'static str,
}

/// Everything the runtime and the editor know about a node type.
/// Port names and types in order, one side of [`NodeInfo::signature`].
pub type PortSignature = Vec<(&'static str, PortType)>;

#[derive(Clone, Debug, serde::Serialize)]
pub struct NodeInfo {
    /// Stable type name used in graph files (`NICP`, `SSDR`, ...).
    pub type_name: &'static str,
    /// Bumped when the node's output for the same inputs changes; part of the cache key.
    pub version: u32,
    /// Palette category (`Sources`, `Registration`, ...).
    pub category: &'static str,
    pub doc: &'static str,
    pub inputs: Vec<PortSpec>,
    pub outputs: Vec<PortSpec>,
    pub params: Vec<ParamSpec>,
}

impl NodeInfo {
    pub fn new(
        type_name: &'static str,
        version: u32,
        category: &'static str,
        doc: &'static str,
    ) -> Self {
        NodeInfo {
            type_name,
            version,
            category,
            doc,
            inputs: vec![],
            outputs: vec![],
            params: vec![],
        }
    }
    pub fn input(mut self, name: &'static str, ty: PortType, doc: &'static str) -> Self {
        self.inputs.push(PortSpec {
            name,
            ty,
            optional: false,
            doc,
        });
        self
    }
    pub fn optional_input(mut self, name: &'static str, ty: PortType, doc: &'static str) -> Self {
        self.inputs.push(PortSpec {
            name,
            ty,
            optional: true,
            doc,
        });
        self
    }
    pub fn output(mut self, name: &'static str, ty: PortType, doc: &'static str) -> Self {
        self.outputs.push(PortSpec {
            name,
            ty,
            optional: false,
            doc,
        });
        self
    }
    pub fn params<P: Params>(mut self) -> Self {
        self.params = P::specs();
        self
    }
    pub fn input_spec(&self, name: &str) -> Option<&PortSpec> {
        self.inputs.iter().find(|p| p.name == name)
    }
    pub fn output_spec(&self, name: &str) -> Option<&PortSpec> {
        self.outputs.iter().find(|p| p.name == name)
    }
    pub fn param_spec(&self, name: &str) -> Option<&ParamSpec> {
        self.params.iter().find(|p| p.name == name)
    }
    /// Signature used to decide whether one node type can replace another: (inputs, outputs).
    pub fn signature(&self) -> (PortSignature, PortSignature) {
        (
            self.inputs.iter().map(|p| (p.name, p.ty)).collect(),
            self.outputs.iter().map(|p| (p.name, p.ty)).collect(),
        )
    }
}

/// A node type. Implementations are stateless: all state is in the params, inputs and outputs.
pub trait Node: Send + Sync + 'static {
    fn info(&self) -> NodeInfo;
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError>;
}

/// Why a node failed.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// Bad input data or params; the message names the file / param.
    #[error("{0}")]
    Invalid(String),
    /// Reading or writing a file failed: the system refused (see [`NodeError::is_transient`]), or the file's
    /// content is not what the node reads.
    #[error("{path}: {msg}")]
    Io { path: PathBuf, msg: String },
    /// The evaluation was cancelled.
    #[error("cancelled")]
    Cancelled,
    /// Anything else.
    #[error("{0}")]
    Other(String),
}

impl NodeError {
    pub fn invalid(msg: impl Into<String>) -> Self {
        NodeError::Invalid(msg.into())
    }
    pub fn io(path: impl AsRef<Path>, e: impl std::fmt::Display) -> Self {
        NodeError::Io {
            path: path.as_ref().to_path_buf(),
            msg: e.to_string(),
        }
    }
    /// Whether the same cook may succeed on a retry: the operating system refused to read or write a file (an
    /// `std::io::Error` from the system, shown as `… (os error N)`: a full disk, a network file system that went
    /// away, a file removed meanwhile), as opposed to bad content or params, which fail the same way every time.
    pub fn is_transient(&self) -> bool {
        matches!(self, NodeError::Io { msg, .. } if msg.contains("(os error "))
    }
}

impl From<ValueError> for NodeError {
    fn from(e: ValueError) -> Self {
        NodeError::Other(e.to_string())
    }
}

/// Input values of one cook, by port name.
#[derive(Default, Clone)]
pub struct Inputs {
    pub(crate) values: BTreeMap<String, Value>,
}

impl Inputs {
    pub fn from_values(values: BTreeMap<String, Value>) -> Self {
        Inputs { values }
    }
    /// The value on input `name`, which must be connected.
    pub fn get<T: PortValue>(&self, name: &str) -> Result<Arc<T>, NodeError> {
        self.get_opt(name)?
            .ok_or_else(|| NodeError::invalid(format!("input `{name}` is not connected")))
    }
    /// The value on an optional input.
    pub fn get_opt<T: PortValue>(&self, name: &str) -> Result<Option<Arc<T>>, NodeError> {
        match self.values.get(name) {
            None => Ok(None),
            Some(v) => v.get_arc::<T>().map(Some).ok_or_else(|| {
                NodeError::Other(format!(
                    "input `{name}` carries a {} value, expected {}",
                    v.port_type(),
                    T::PORT
                ))
            }),
        }
    }
    pub fn value(&self, name: &str) -> Option<&Value> {
        self.values.get(name)
    }
}

/// Output values of one cook, by port name.
#[derive(Default)]
pub struct Outputs {
    pub(crate) values: BTreeMap<String, (Value, Vec<u8>)>,
}

impl Outputs {
    pub fn new() -> Self {
        Self::default()
    }
    /// Add an output value (encodes it once for its digest).
    pub fn with<T: PortValue>(mut self, name: &str, v: T) -> Result<Self, NodeError> {
        self.set(name, v)?;
        Ok(self)
    }
    /// A produced value by port name.
    pub fn get(&self, name: &str) -> Option<&Value> {
        self.values.get(name).map(|(v, _)| v)
    }
    /// Every produced value, by port name.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &Value)> {
        self.values.iter().map(|(k, (v, _))| (k.as_str(), v))
    }
    pub fn set<T: PortValue>(&mut self, name: &str, v: T) -> Result<(), NodeError> {
        let enc = Value::encode(v)?;
        self.values.insert(name.to_string(), enc);
        Ok(())
    }
}

/// Cancellation flag shared by an evaluation and the nodes it cooks.
#[derive(Clone, Default, Debug)]
pub struct CancelToken(Arc<AtomicBool>);

impl CancelToken {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn cancel(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// What a node sees while cooking: its params, progress and cancellation, a keyed sub-cache, file bookkeeping.
pub struct CookCtx {
    pub(crate) node_id: String,
    pub(crate) params: ParamMap,
    pub(crate) events: EventSink,
    pub(crate) cancel: CancelToken,
    pub(crate) cache: Option<Arc<Cache>>,
    pub(crate) key: Digest,
    /// The node's code identity (type, version, code fingerprint): it namespaces the node's sub-results
    /// ([`CookCtx::sub_get`]), whose keys the node makes itself, so that a change to the node's code can never
    /// serve a sub-result of the old code.
    pub(crate) code: Digest,
    pub(crate) written: Mutex<Vec<PathBuf>>,
    /// Files the cook read (or looked for), beyond its `InputPath` params: checked on every cache hit.
    pub(crate) read: Mutex<Vec<PathBuf>>,
}

impl CookCtx {
    /// A context for calling a node directly (tests, tools): no cache, events dropped.
    pub fn standalone(node_id: &str, params: ParamMap) -> Self {
        CookCtx {
            node_id: node_id.to_string(),
            params,
            events: EventSink::none(),
            cancel: CancelToken::new(),
            cache: None,
            key: Digest([0; 32]),
            code: Digest([0; 32]),
            written: Mutex::new(Vec::new()),
            read: Mutex::new(Vec::new()),
        }
    }

    pub fn node_id(&self) -> &str {
        &self.node_id
    }

    /// The typed params (defaults filled in; paths already resolved against the graph file's folder). The error
    /// names the param; the caller names the node.
    pub fn params<P: Params>(&self) -> Result<P, NodeError> {
        P::from_map(&self.params).map_err(|e| NodeError::invalid(e.to_string()))
    }

    /// Report progress in [0, 1] with a short message.
    pub fn progress(&self, fraction: f64, message: impl Into<String>) {
        self.events.emit(Event::Progress {
            node: self.node_id.clone(),
            fraction: fraction.clamp(0.0, 1.0),
            message: message.into(),
        });
    }

    pub fn is_cancelled(&self) -> bool {
        self.cancel.is_cancelled()
    }

    /// `Err(Cancelled)` if the evaluation was cancelled; call between iterations of long loops.
    pub fn check_cancel(&self) -> Result<(), NodeError> {
        if self.is_cancelled() {
            Err(NodeError::Cancelled)
        } else {
            Ok(())
        }
    }

    /// The cache key of this cook (hash of type, version, params and input digests).
    pub fn key(&self) -> Digest {
        self.key
    }

    /// A sub-result's key: the node's key for it within the node's code identity.
    fn sub_key(&self, key: &Digest) -> Digest {
        let mut h = crate::digest::KeyHasher::new();
        h.str("t4d/sub-result").digest(&self.code).digest(key);
        h.finish()
    }

    /// Look up a node-managed sub-result (e.g. one registered frame) in the memory/disk cache. `key` is the
    /// node's own; the entry is stored under it combined with the node's code identity (type, version, code
    /// fingerprint), so the node's key needs to cover only its inputs and params.
    pub fn sub_get(&self, key: &Digest) -> Option<Vec<u8>> {
        let key = self.sub_key(key);
        self.cache.as_ref().and_then(|c| c.get_blob(&key))
    }

    /// Store a node-managed sub-result (see [`CookCtx::sub_get`]).
    pub fn sub_put(&self, key: &Digest, bytes: &[u8]) {
        let key = self.sub_key(key);
        if let Some(c) = &self.cache {
            if let Err(e) = c.put_blob(&key, bytes) {
                if c.first_write_failure() {
                    self.warn(format!(
                        "the disk cache is unusable ({e}); results are kept in memory only"
                    ));
                }
            }
        }
    }

    /// Report a warning (shown by the CLI and the editor; the cook goes on).
    pub fn warn(&self, message: impl Into<String>) {
        self.events.emit(Event::Warning {
            node: self.node_id.clone(),
            message: message.into(),
        });
    }

    /// Record a file this node read, or looked for and did not find, beyond the files and folders named by its
    /// `InputPath` params (e.g. intrinsics found in a capture's parent folder, a `.gltf`'s external buffers).
    /// A cache hit then requires every recorded file to have the same content (or to be still missing), and
    /// `watch` watches them. Record *before* reading, so that an edit during the cook is caught next time.
    pub fn read(&self, path: impl Into<PathBuf>) {
        if let Ok(mut r) = self.read.lock() {
            r.push(path.into());
        }
    }

    /// Read a whole file and record it (see [`CookCtx::read`]).
    pub fn read_file(&self, path: impl AsRef<Path>) -> std::io::Result<Vec<u8>> {
        self.read(path.as_ref());
        std::fs::read(path)
    }

    /// Record a file this node wrote, so that a cache hit checks it still exists with the same content.
    pub fn wrote(&self, path: impl Into<PathBuf>) {
        if let Ok(mut w) = self.written.lock() {
            w.push(path.into());
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn only_system_io_errors_are_transient() {
        let full = std::io::Error::from_raw_os_error(28);
        assert!(super::NodeError::io("/out/a.glb", full).is_transient());
        assert!(!super::NodeError::io("/in/a.glb", "not a valid glTF/glb file").is_transient());
        assert!(!super::NodeError::invalid("bad").is_transient());
    }
}

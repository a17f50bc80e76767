//! # t4d-runtime
//!
//! The dataflow engine of t4d: the graph model and its RON file format, the [`Node`] trait and the
//! [`Registry`], typed shared values ([`Value`]), a pull-based parallel evaluator with a two-level
//! content-addressed cache, and typed events. It knows nothing about geometry; node types and the data they
//! exchange live in `t4d-nodes`.

pub mod cache;
pub mod digest;
pub mod eval;
pub mod events;
pub mod graph;
pub mod group;
pub mod node;
pub mod params;
pub mod port;
pub mod registry;
pub mod watch;

pub use cache::{sweep_temps, write_atomic, write_atomic_all, Cache, CacheError};
pub use digest::{Digest, KeyHasher};
pub use eval::{file_state, EvalResult, Evaluator, NodeResult, NodeStatus, MAX_FOLDER_FILES};
pub use events::{CacheLevel, Event, EventLog, EventSink};
pub use graph::{EditError, Graph, GraphError, GraphErrors, NodeDecl, PortRef, Wire};
pub use group::{is_group_type, Flat, FlatGroup, GroupDef, Interface, GROUP_PREFIX};
pub use node::{CancelToken, CookCtx, Inputs, Node, NodeError, NodeInfo, Outputs, PortSpec};
pub use params::{
    NoParams, ParamError, ParamKind, ParamMap, ParamSpec, ParamType, ParamValue, Params,
};
pub use port::{Files, OutputMeta, PortType, PortValue, Scalar, Value};
pub use registry::Registry;

/// Everything a node implementation needs.
pub mod prelude {
    pub use crate::node::{CookCtx, Inputs, Node, NodeError, NodeInfo, Outputs};
    pub use crate::params::{NoParams, Params};
    pub use crate::port::{Files, PortType, PortValue, Scalar};
    pub use crate::registry::Registry;
    pub use crate::{write_atomic, write_atomic_all};
}

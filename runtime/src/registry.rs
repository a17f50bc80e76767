//! The registry: node type names → node implementations, port types → value decoders.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::digest::Digest;
use crate::node::{Node, NodeInfo};
use crate::port::{PortType, PortValue, Value, ValueError};

type Decoder = fn(&[u8]) -> Result<Value, ValueError>;

/// Known node types and value codecs.
#[derive(Clone, Default)]
pub struct Registry {
    nodes: BTreeMap<&'static str, (Arc<dyn Node>, NodeInfo)>,
    /// The Rust type path of each node's implementation (`t4d_nodes::nicp::Nicp`), for code fingerprints.
    rust_types: BTreeMap<&'static str, &'static str>,
    /// Code fingerprint per node type: part of every cache key (see [`Registry::set_code_fingerprints`]).
    codes: BTreeMap<&'static str, Digest>,
    decoders: BTreeMap<PortType, Decoder>,
}

impl Registry {
    /// An empty registry with the runtime's own value types (Scalar, Files) registered.
    pub fn new() -> Self {
        let mut r = Registry::default();
        r.register_value::<crate::port::Scalar>();
        r.register_value::<crate::port::Files>();
        r
    }

    /// Register a node type; a later registration of the same name replaces the earlier one.
    pub fn register(&mut self, node: impl Node) {
        let info = node.info();
        self.rust_types
            .insert(info.type_name, std::any::type_name_of_val(&node));
        self.codes.remove(info.type_name);
        self.nodes.insert(info.type_name, (Arc::new(node), info));
    }

    /// Give each node type a fingerprint of its code, looked up by the Rust type path of its implementation
    /// (e.g. a build-time hash of the module that defines it). The fingerprint goes into every cache key of the
    /// node, so a change to its code can never be served a result cooked by the old code. Returns the node
    /// types `lookup` knew nothing about (they keep only their VERSION in the key).
    pub fn set_code_fingerprints(
        &mut self,
        lookup: impl Fn(&str) -> Option<Digest>,
    ) -> Vec<&'static str> {
        let mut unknown = Vec::new();
        for (&name, &rust) in &self.rust_types {
            match lookup(rust) {
                Some(d) => {
                    self.codes.insert(name, d);
                }
                None => unknown.push(name),
            }
        }
        unknown
    }

    /// The code identity of a node type: hash(type name, version, code fingerprint). It namespaces the node's
    /// sub-results ([`crate::CookCtx::sub_get`]) and a batch case's fingerprint; a change to the node's code or
    /// version changes it.
    pub fn code_identity(&self, type_name: &str) -> Digest {
        let mut h = crate::digest::KeyHasher::new();
        h.str(type_name)
            .u64(self.info(type_name).map_or(0, |i| i.version as u64))
            .digest(&self.code_fingerprint(type_name).unwrap_or(Digest([0; 32])));
        h.finish()
    }

    /// The code fingerprint of a node type, if one was set.
    pub fn code_fingerprint(&self, type_name: &str) -> Option<Digest> {
        self.codes.get(type_name).copied()
    }

    /// The Rust type path of a node type's implementation.
    pub fn rust_type(&self, type_name: &str) -> Option<&'static str> {
        self.rust_types.get(type_name).copied()
    }

    /// Register the Rust type carried by one port type (used to decode disk-cache entries).
    pub fn register_value<T: PortValue>(&mut self) {
        self.decoders.insert(T::PORT, Value::decode::<T>);
    }

    pub fn get(&self, type_name: &str) -> Option<(&Arc<dyn Node>, &NodeInfo)> {
        self.nodes.get(type_name).map(|(n, i)| (n, i))
    }

    pub fn info(&self, type_name: &str) -> Option<&NodeInfo> {
        self.nodes.get(type_name).map(|(_, i)| i)
    }

    /// All node types, sorted by name.
    pub fn infos(&self) -> impl Iterator<Item = &NodeInfo> {
        self.nodes.values().map(|(_, i)| i)
    }

    pub fn type_names(&self) -> Vec<&'static str> {
        self.nodes.keys().copied().collect()
    }

    pub fn decode(&self, ty: PortType, bytes: &[u8]) -> Result<Value, ValueError> {
        match self.decoders.get(&ty) {
            Some(d) => d(bytes),
            None => Err(ValueError::Decode {
                ty,
                msg: "no decoder registered".into(),
            }),
        }
    }

    /// Node types that can replace `type_name` (same port names and types).
    pub fn swappable_with(&self, type_name: &str) -> Vec<&'static str> {
        let Some(info) = self.info(type_name) else {
            return vec![];
        };
        let sig = info.signature();
        self.infos()
            .filter(|i| i.type_name != type_name && i.signature() == sig)
            .map(|i| i.type_name)
            .collect()
    }
}

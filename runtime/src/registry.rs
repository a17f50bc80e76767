//! The registry: node type names → node implementations, port types → value decoders.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::node::{Node, NodeInfo};
use crate::port::{PortType, PortValue, Value, ValueError};

type Decoder = fn(&[u8]) -> Result<Value, ValueError>;

/// Known node types and value codecs.
#[derive(Clone, Default)]
pub struct Registry {
    nodes: BTreeMap<&'static str, (Arc<dyn Node>, NodeInfo)>,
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
        self.nodes.insert(info.type_name, (Arc::new(node), info));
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

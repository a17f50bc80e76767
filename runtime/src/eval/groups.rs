//! Step 4 of an evaluation: a group node's result, summed up from its members'.

use std::collections::BTreeMap;

use super::{NodeResult, NodeStatus, Timing};
use crate::events::CacheLevel;
use crate::group::FlatGroup;

/// The result of a group node: its outputs, and its members' statuses taken together (failed or blocked inside:
/// blocked by that member; else computed if any member cooked, the sum of their times; else cached). `None` when
/// none of its members was evaluated.
pub(super) fn group_result(
    g: &FlatGroup,
    nodes: &BTreeMap<String, NodeResult>,
) -> Option<NodeResult> {
    let members: Vec<(&String, &NodeResult)> = g
        .members
        .iter()
        .filter_map(|m| nodes.get(m).map(|r| (m, r)))
        .collect();
    if members.is_empty() {
        return None;
    }
    let mut status = NodeStatus::Cached {
        level: CacheLevel::Memory,
    };
    let mut cooked_ms = None;
    for (id, r) in &members {
        match &r.status {
            NodeStatus::Failed { .. } => {
                status = NodeStatus::Blocked { by: id.to_string() };
                break;
            }
            NodeStatus::Blocked { by } => {
                status = NodeStatus::Blocked { by: by.clone() };
                break;
            }
            NodeStatus::Cancelled => {
                status = NodeStatus::Cancelled;
                break;
            }
            NodeStatus::Computed { ms } => *cooked_ms.get_or_insert(0.0) += ms,
            NodeStatus::Cached {
                level: CacheLevel::Disk,
            } => {
                status = NodeStatus::Cached {
                    level: CacheLevel::Disk,
                }
            }
            NodeStatus::Cached { .. } => {}
        }
    }
    if let (Some(ms), NodeStatus::Cached { .. }) = (cooked_ms, &status) {
        status = NodeStatus::Computed { ms };
    }
    let mut outputs = BTreeMap::new();
    let mut meta = BTreeMap::new();
    let mut from = BTreeMap::new();
    let mut timing = Timing::default();
    for (_, r) in &members {
        timing.hash_ms += r.timing.hash_ms;
        timing.load_ms += r.timing.load_ms;
        timing.cook_ms += r.timing.cook_ms;
    }
    for (name, r) in &g.outputs {
        let Some(m) = nodes.get(&r.node) else {
            continue;
        };
        if let Some(v) = m.outputs.get(&r.port) {
            outputs.insert(name.clone(), v.clone());
        }
        if let Some(v) = m.meta.get(&r.port) {
            meta.insert(name.clone(), v.clone());
            from.insert(name.clone(), (r.node.clone(), r.port.clone()));
        }
    }
    Some(NodeResult {
        type_name: g.type_name.clone(),
        status,
        transient: members.iter().any(|(_, r)| r.transient),
        key: None,
        outputs,
        meta,
        from,
        timing,
    })
}

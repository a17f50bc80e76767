//! The Transfer4D / Pinocchio text formats of a rig.
//!
//! `.skel` (Pinocchio `FileSkeleton`, Transfer4D `read_skel`/`write_skel`): one line `i x y z parent` per joint,
//! parent −1 for the root; the root is joint 0 and every parent comes before its children (Pinocchio resolves
//! the parent name when it reads the line), so joints are written in breadth-first order.
//!
//! Attachment (Pinocchio `AttachWeights` `attachment.out`): one line per vertex, one weight per bone, each rounded
//! to 4 decimals and followed by a space. Pinocchio's bone `k − 1` is the bone ending at file joint `k`
//! (`prev[k] → k`), which is exactly what rig joint `k` stands for in our bone convention. The root has no bone
//! there, so weight on the root joint (a rigid part moving with the root) goes to the root's first child bone,
//! which has the same head.

use std::fmt::Write;
use std::path::{Path, PathBuf};

use t4d_runtime::NodeError;

use crate::geom::topological_joints;
use crate::types::{SparseWeights, V3};

/// Breadth-first joint order with the (single) root first: `order[file index] = our joint`.
pub fn file_order(parents: &[Option<u32>]) -> Result<Vec<usize>, NodeError> {
    let roots = parents.iter().filter(|p| p.is_none()).count();
    if roots != 1 {
        return Err(NodeError::invalid(format!(
            "a .skel needs exactly one root joint, found {roots}"
        )));
    }
    topological_joints(parents)
        .ok_or_else(|| NodeError::invalid("joint parents do not form a tree"))
}

/// `.skel` text for joints in file order.
pub fn skel_text(joints: &[V3], parents: &[Option<u32>], order: &[usize]) -> String {
    let mut pos = vec![0usize; joints.len()];
    for (f, &j) in order.iter().enumerate() {
        pos[j] = f;
    }
    let mut s = String::new();
    for (f, &j) in order.iter().enumerate() {
        let p = joints[j];
        let parent = parents[j].map_or(-1, |p| pos[p as usize] as i64);
        let _ = writeln!(s, "{f} {} {} {} {parent}", p.x, p.y, p.z);
    }
    s
}

/// Attachment text: `weights[v]` are (our joint, weight) pairs; `order` as from [`file_order`].
pub fn attachment_text(
    weights: &SparseWeights,
    parents: &[Option<u32>],
    order: &[usize],
) -> Result<String, NodeError> {
    let n = parents.len();
    if n < 2 {
        return Err(NodeError::invalid(
            "an attachment file needs at least one bone (two joints)",
        ));
    }
    let mut pos = vec![0usize; n];
    for (f, &j) in order.iter().enumerate() {
        pos[j] = f;
    }
    let root = order[0];
    // First child of the root in file order: it receives the root's weight.
    let root_child = order
        .iter()
        .copied()
        .find(|&j| parents[j] == Some(root as u32))
        .unwrap_or(order[1]);
    let bones = n - 1;
    let mut s = String::with_capacity(weights.len() * bones * 4);
    let mut row = vec![0.0f64; bones];
    for (v, ws) in weights.iter().enumerate() {
        row.iter_mut().for_each(|x| *x = 0.0);
        for &(j, w) in ws {
            let j = j as usize;
            if j >= n || !w.is_finite() {
                return Err(NodeError::invalid(format!(
                    "weight ({j}, {w}) of vertex {v} is invalid"
                )));
            }
            let j = if j == root { root_child } else { j };
            row[pos[j] - 1] += w;
        }
        for &w in &row {
            let d = (0.5 + w * 10000.0).floor() / 10000.0;
            let _ = write!(s, "{d} ");
        }
        s.push('\n');
    }
    Ok(s)
}

/// The attachment file beside a `.skel`: `dir/<stem>_attachment.out`, with a trailing `_target` dropped from the
/// stem (Transfer4D names them `<id>_target.skel` and `<id>_attachment.out`).
pub fn attachment_path(skel_path: &Path) -> PathBuf {
    let stem = skel_path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let stem = stem.strip_suffix("_target").unwrap_or(&stem);
    let name = if stem.is_empty() {
        "attachment.out".to_string()
    } else {
        format!("{stem}_attachment.out")
    };
    skel_path.with_file_name(name)
}

//! The node hierarchy: local TRS transforms (glTF §3.5), the rest pose, parents and world matrices.

use nalgebra::{Quaternion, Translation3, UnitQuaternion};
use t4d_runtime::NodeError;

use super::asset::GltfAsset;
use crate::types::{Quat, M4, V3};

/// A local transform: translation, rotation, non-uniform scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trs {
    pub t: V3,
    pub r: Quat,
    pub s: V3,
}

impl Default for Trs {
    fn default() -> Self {
        Trs {
            t: V3::zeros(),
            r: Quat::identity(),
            s: V3::repeat(1.0),
        }
    }
}

impl Trs {
    /// `T · R · S` as a 4×4 matrix.
    pub fn matrix(&self) -> M4 {
        Translation3::from(self.t).to_homogeneous()
            * self.r.to_homogeneous()
            * M4::new_nonuniform_scaling(&self.s)
    }
}

/// The animatable state of every node: local TRS and morph weights (empty = use the mesh's defaults).
#[derive(Clone, Debug, PartialEq)]
pub struct Pose {
    pub local: Vec<Trs>,
    pub weights: Vec<Vec<f64>>,
}

/// The rest pose: every node's TRS as stored (a `matrix` is decomposed) and its stored morph weights.
pub fn rest_pose(doc: &gltf::Document) -> Pose {
    let mut local = Vec::new();
    let mut weights = Vec::new();
    for n in doc.nodes() {
        let (t, r, s) = n.transform().decomposed();
        local.push(Trs {
            t: V3::new(t[0] as f64, t[1] as f64, t[2] as f64),
            r: UnitQuaternion::from_quaternion(Quaternion::new(
                r[3] as f64,
                r[0] as f64,
                r[1] as f64,
                r[2] as f64,
            )),
            s: V3::new(s[0] as f64, s[1] as f64, s[2] as f64),
        });
        weights.push(
            n.weights()
                .map(|w| w.iter().map(|x| *x as f64).collect())
                .unwrap_or_default(),
        );
    }
    Pose { local, weights }
}

/// Parent of every node (`None` for roots). Errors if a node has two parents or the hierarchy has a cycle.
pub fn node_parents(asset: &GltfAsset) -> Result<Vec<Option<usize>>, NodeError> {
    let n = asset.doc.nodes().len();
    let mut parents = vec![None; n];
    for node in asset.doc.nodes() {
        for c in node.children() {
            if parents[c.index()].is_some() {
                return Err(asset.err(format!("node {} has two parents", c.index())));
            }
            parents[c.index()] = Some(node.index());
        }
    }
    // Cycle check: walking up from any node must end within n steps.
    for start in 0..n {
        let (mut j, mut steps) = (start, 0);
        while let Some(p) = parents[j] {
            j = p;
            steps += 1;
            if steps > n {
                return Err(asset.err("the node hierarchy has a cycle"));
            }
        }
    }
    Ok(parents)
}

/// World matrices of every node for a pose (parents must come from [`node_parents`]).
pub fn world_matrices(parents: &[Option<usize>], pose: &Pose) -> Vec<M4> {
    let n = parents.len();
    let mut world: Vec<Option<M4>> = vec![None; n];
    for start in 0..n {
        // Collect the unresolved chain up to a resolved ancestor or a root, then resolve downwards.
        let mut chain = vec![start];
        let mut j = start;
        while world[j].is_none() && chain.len() <= n {
            match parents[j] {
                Some(p) if p < n && world[p].is_none() => {
                    chain.push(p);
                    j = p;
                }
                _ => break,
            }
        }
        for &k in chain.iter().rev() {
            if world[k].is_some() {
                continue;
            }
            let local = pose.local.get(k).copied().unwrap_or_default().matrix();
            world[k] = Some(
                match parents[k].and_then(|p| world.get(p).copied().flatten()) {
                    Some(pw) => pw * local,
                    None => local,
                },
            );
        }
    }
    world
        .into_iter()
        .map(|m| m.unwrap_or_else(M4::identity))
        .collect()
}

//! Skeleton motion, paper Eq. 14 (Transfer4D Sec. 4.3, the paper's code `get_joint_motion`): the joint vertex
//! sets, the joints' motion from the LBS reconstruction, and the root joint.

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::skeleton::nearest_points;
use crate::types::{CurveSkeleton, V3};

/// Vertex sets of joints from a curve skeleton's partition: the set of the curve node at each joint (matched by
/// rest position); empty sets fall back to the union of the adjacent nodes' sets.
pub fn joint_vertex_sets_from_curve(joints: &[V3], curve: &CurveSkeleton) -> Vec<Vec<u32>> {
    let mut sets = vec![Vec::new(); curve.nodes.len()];
    for (v, &n) in curve.vertex_node.iter().enumerate() {
        if let Some(s) = sets.get_mut(n as usize) {
            s.push(v as u32);
        }
    }
    let mut nbr = vec![Vec::new(); curve.nodes.len()];
    for &[a, b] in &curve.edges {
        if (a as usize) < nbr.len() && (b as usize) < nbr.len() {
            nbr[a as usize].push(b as usize);
            nbr[b as usize].push(a as usize);
        }
    }
    joints
        .iter()
        .map(|j| {
            let Some(node) = (0..curve.nodes.len()).min_by(|&a, &b| {
                (curve.nodes[a] - j)
                    .norm()
                    .total_cmp(&(curve.nodes[b] - j).norm())
            }) else {
                return Vec::new();
            };
            if !sets[node].is_empty() {
                return sets[node].clone();
            }
            nbr[node]
                .iter()
                .flat_map(|&m| sets[m].iter().copied())
                .collect()
        })
        .collect()
}

/// Eq. 14: joint j at frame t = j + mean over S_j of (AM^t − AM^0). Joints with an empty set use the `k_fallback`
/// nearest rest vertices.
pub fn joint_motion(
    joints: &[V3],
    sets: &[Vec<u32>],
    rest: &[V3],
    recon: &[Vec<V3>],
    k_fallback: usize,
) -> Result<Vec<Vec<V3>>, NodeError> {
    let near = nearest_points(rest, joints, k_fallback.max(1))?;
    let sets: Vec<&[u32]> = (0..joints.len())
        .map(|j| match sets.get(j) {
            Some(s) if !s.is_empty() => s.as_slice(),
            _ => near[j].as_slice(),
        })
        .collect();
    Ok(recon
        .par_iter()
        .map(|frame| {
            joints
                .iter()
                .zip(&sets)
                .map(|(j, s)| {
                    if s.is_empty() {
                        return *j;
                    }
                    let d: V3 = s
                        .iter()
                        .map(|&v| frame[v as usize] - recon[0][v as usize])
                        .sum();
                    j + d / s.len() as f64
                })
                .collect()
        })
        .collect())
}

/// The root joint: the junction (degree ≥ 3) nearest `centroid`; a leaf if there is no junction; any joint last.
pub fn choose_root(joints: &[V3], edges: &[[u32; 2]], centroid: &V3) -> usize {
    let mut deg = vec![0usize; joints.len()];
    for &[a, b] in edges {
        if let Some(d) = deg.get_mut(a as usize) {
            *d += 1;
        }
        if let Some(d) = deg.get_mut(b as usize) {
            *d += 1;
        }
    }
    let nearest = |ok: &dyn Fn(usize) -> bool| {
        (0..joints.len()).filter(|&j| ok(j)).min_by(|&a, &b| {
            (joints[a] - centroid)
                .norm()
                .total_cmp(&(joints[b] - centroid).norm())
        })
    };
    nearest(&|j| deg[j] >= 3)
        .or_else(|| nearest(&|j| deg[j] == 1))
        .or_else(|| nearest(&|_| true))
        .unwrap_or(0)
}

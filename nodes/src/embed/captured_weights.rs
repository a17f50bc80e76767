//! Step 5b of [`super::embed`]: skinning weights from the captured surface where the target was seen.
//!
//! Bone heat (§4 of Baran & Popović) sees only the embedded joints, so where Pinocchio's discrete embedding
//! puts a joint between two limbs, a limb's vertices are skinned to the wrong bone although the capture showed
//! which bone moves them. When the captured surface was registered onto the target (`register`), each target
//! vertex near it gets as a prior the SSDR weights (Transfer4D Eq. 10–13) of its nearest registered captured
//! vertex, mapped from source bones to the rig joints that stand for them (a bone whose child joint was not
//! embedded maps to its nearest embedded ancestor), trusted fully within gap/2 and linearly less up to gap.
//! The prior replaces the nearest-visible-bone indicator as bone heat's source term
//! ([`crate::bone_heat::bone_heat_weights_with_prior`]), so the diffusion keeps the weights smooth: taking the
//! captured weights vertex by vertex tore the mesh (strain p99 0.41 → 1.26 on the tuning half).

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::bone_heat::WeightPrior;
use crate::types::{SparseWeights, V3};

/// Source bone → rig joint standing for it: the bone's child joint if it was embedded, else its nearest
/// embedded ancestor (`rig_index[j]` = the rig joint of source joint j, `u32::MAX` when not embedded).
pub fn bone_rig_joints(
    bones: &[[u32; 2]],
    parents: &[Option<u32>],
    rig_index: &[u32],
) -> Vec<Option<u32>> {
    bones
        .iter()
        .map(|b| {
            let mut j = Some(b[1]);
            while let Some(k) = j {
                match rig_index.get(k as usize) {
                    Some(&r) if r != u32::MAX => return Some(r),
                    _ => j = parents.get(k as usize).copied().flatten(),
                }
            }
            None
        })
        .collect()
}

/// The bone-heat prior of every target vertex near the captured surface (see the module doc): the SSDR weights
/// of its nearest captured vertex, mapped to rig joints, trusted fully within gap/2 and not at all beyond gap.
/// `targets` and `captured` are in one frame; `gap` in its units.
#[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(gap > 0.0)` also rejects NaN
pub fn priors(
    targets: &[V3],
    captured: &[V3],
    captured_weights: &SparseWeights,
    bone_joint: &[Option<u32>],
    gap: f64,
) -> WeightPrior {
    let none = || vec![None; targets.len()];
    if captured.is_empty() || captured.len() != captured_weights.len() || !(gap > 0.0) {
        return none();
    }
    let pts: Vec<[f64; 3]> = captured.iter().map(|p| [p.x, p.y, p.z]).collect();
    let Ok(tree) = ImmutableKdTree::<f64, 3>::new_from_slice(&pts) else {
        return none();
    };
    targets
        .iter()
        .map(|p| {
            let r = tree
                .query(&[p.x, p.y, p.z])
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute();
            let a = (2.0 * (1.0 - r.distance.max(0.0).sqrt() / gap)).clamp(0.0, 1.0);
            if a <= 0.0 {
                return None;
            }
            let mut w: Vec<(u32, f64)> = Vec::new();
            for &(b, x) in &captured_weights[r.item as usize] {
                if let Some(Some(j)) = bone_joint.get(b as usize) {
                    match w.iter_mut().find(|e| e.0 == *j) {
                        Some(e) => e.1 += x,
                        None => w.push((*j, x)),
                    }
                }
            }
            (!w.is_empty()).then_some((a, w))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dropped_joints_map_to_their_embedded_ancestor() {
        // 0 → 1 → 2, 0 → 3; joint 2 not embedded.
        let parents = [None, Some(0), Some(1), Some(0)];
        let bones = [[0, 1], [1, 2], [0, 3]];
        let rig_index = [0, 1, u32::MAX, 2];
        assert_eq!(
            bone_rig_joints(&bones, &parents, &rig_index),
            vec![Some(1), Some(1), Some(2)]
        );
    }

    #[test]
    fn near_vertices_get_the_captured_weights_far_ones_none() {
        let captured = vec![V3::new(0.0, 0.0, 0.0), V3::new(1.0, 0.0, 0.0)];
        let cw: SparseWeights = vec![vec![(0, 1.0)], vec![(1, 0.5), (0, 0.5)]];
        let bone_joint = vec![Some(5), Some(7)];
        let targets = vec![
            V3::new(0.0, 0.01, 0.0),  // within gap/2: trusted fully
            V3::new(1.0, 0.075, 0.0), // three quarters of gap: half trusted
            V3::new(0.5, 0.5, 0.0),   // beyond gap: no prior
        ];
        let pr = priors(&targets, &captured, &cw, &bone_joint, 0.1);
        assert_eq!(pr[0], Some((1.0, vec![(5, 1.0)])));
        let (a, w) = pr[1].clone().unwrap();
        assert!((a - 0.5).abs() < 1e-12, "{a}");
        assert_eq!(w, vec![(7, 0.5), (5, 0.5)]);
        assert_eq!(pr[2], None);
    }
}

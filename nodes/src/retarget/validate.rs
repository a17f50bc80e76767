//! Step 1 of the retargeting: the checks of the inputs (clear errors instead of panics).

use t4d_runtime::prelude::*;

use crate::geom;
use crate::types::{MotionSkeleton, Rig, V3};

fn finite(v: &V3) -> bool {
    v.iter().all(|c| c.is_finite())
}

/// Check the inputs; returns whether the bone transforms are usable.
pub(super) fn validate(rig: &Rig, skel: &MotionSkeleton) -> Result<bool, NodeError> {
    let nf = skel.frames();
    let ns = skel.joints.len();
    if nf == 0 || ns == 0 {
        return Err(NodeError::invalid(format!(
            "skeleton is empty ({ns} joints, {nf} frames)"
        )));
    }
    for (t, f) in skel.joint_positions.iter().enumerate() {
        if f.len() != ns {
            return Err(NodeError::invalid(format!(
                "skeleton frame {t} has {} joint positions, expected {ns}",
                f.len()
            )));
        }
        if !f.iter().all(finite) {
            return Err(NodeError::invalid(format!(
                "skeleton frame {t} has a non-finite joint position"
            )));
        }
    }
    let nj = rig.joints.len();
    if nj == 0 {
        return Err(NodeError::invalid("rig has no joints"));
    }
    if rig.parents.len() != nj || rig.source_joint.len() != nj {
        return Err(NodeError::invalid(format!(
            "rig has {nj} joints but {} parents and {} source joints",
            rig.parents.len(),
            rig.source_joint.len()
        )));
    }
    if geom::topological_joints(&rig.parents).is_none() {
        return Err(NodeError::invalid("rig parents do not form a tree"));
    }
    if let Some(j) = rig.source_joint.iter().position(|&s| s as usize >= ns) {
        return Err(NodeError::invalid(format!(
            "rig joint {j} stands for source joint {}, but the skeleton has {ns} joints",
            rig.source_joint[j]
        )));
    }
    if !rig.joints.iter().all(finite) {
        return Err(NodeError::invalid("rig has a non-finite joint position"));
    }
    if let Some(b) = skel
        .bones
        .iter()
        .position(|b| b.iter().any(|&k| k as usize >= ns))
    {
        return Err(NodeError::invalid(format!(
            "skeleton bone {b} refers to a joint ≥ {ns}"
        )));
    }
    if skel.bone_transforms.is_empty() {
        return Ok(false);
    }
    if skel.bone_transforms.len() != nf
        || skel
            .bone_transforms
            .iter()
            .any(|f| f.len() != skel.bones.len())
    {
        return Err(NodeError::invalid(format!(
            "skeleton has {} frames of bone transforms for {nf} frames of {} bones",
            skel.bone_transforms.len(),
            skel.bones.len()
        )));
    }
    Ok(true)
}

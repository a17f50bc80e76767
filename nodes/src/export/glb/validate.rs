//! What the exporters need of an [`Animation`]: sizes, finiteness, a joint forest, weights in range.

use t4d_runtime::NodeError;

use crate::geom::topological_joints;
use crate::types::Animation;

/// Check an [`Animation`] for what the exporters need: sizes, finiteness, a joint forest, weights in range.
pub fn validate_animation(anim: &Animation) -> Result<(), NodeError> {
    let rig = &anim.rig;
    let n = rig.joints.len();
    let nv = rig.mesh.positions.len();
    let bad = |m: String| Err(NodeError::invalid(format!("animation {m}")));
    if n == 0 {
        return bad("has a rig with no joints".into());
    }
    if rig.parents.len() != n {
        return bad(format!(
            "rig has {} parents for {n} joints",
            rig.parents.len()
        ));
    }
    if topological_joints(&rig.parents).is_none() {
        return bad("rig parents do not form a tree (cycle or index out of range)".into());
    }
    if rig.joints.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
        return bad("rig has non-finite joint positions".into());
    }
    if rig
        .mesh
        .positions
        .iter()
        .any(|p| !p.iter().all(|c| c.is_finite()))
    {
        return bad("rig mesh has non-finite vertex positions".into());
    }
    if let Some(t) = rig
        .mesh
        .triangles
        .iter()
        .find(|t| t.iter().any(|&i| i as usize >= nv))
    {
        return bad(format!(
            "rig mesh triangle {t:?} indexes past {nv} vertices"
        ));
    }
    if !rig.weights.is_empty() && rig.weights.len() != nv {
        return bad(format!(
            "rig has weights for {} vertices, mesh has {nv}",
            rig.weights.len()
        ));
    }
    for (v, ws) in rig.weights.iter().enumerate() {
        for &(j, w) in ws {
            if j as usize >= n || !w.is_finite() || w < 0.0 {
                return bad(format!("rig weight ({j}, {w}) of vertex {v} is invalid"));
            }
        }
    }
    let frames = anim.local_rotations.len();
    if let Some((t, r)) = anim
        .local_rotations
        .iter()
        .enumerate()
        .find(|(_, r)| r.len() != n)
    {
        return bad(format!(
            "frame {t} has {} rotations for {n} joints",
            r.len()
        ));
    }
    if anim
        .local_rotations
        .iter()
        .flatten()
        .any(|q| !q.coords.iter().all(|c| c.is_finite()))
    {
        return bad("has non-finite rotations".into());
    }
    if !anim.root_translation.is_empty() && anim.root_translation.len() != frames {
        return bad(format!(
            "has {} root translations for {frames} frames",
            anim.root_translation.len()
        ));
    }
    if anim
        .root_translation
        .iter()
        .any(|p| !p.iter().all(|c| c.is_finite()))
    {
        return bad("has non-finite root translations".into());
    }
    if !anim.joint_offsets.is_empty()
        && (anim.joint_offsets.len() != frames || anim.joint_offsets.iter().any(|o| o.len() != n))
    {
        return bad(format!(
            "has {} frames of joint offsets for {frames} frames of {n} joints",
            anim.joint_offsets.len()
        ));
    }
    if anim
        .joint_offsets
        .iter()
        .flatten()
        .any(|p| !p.iter().all(|c| c.is_finite()))
    {
        return bad("has non-finite joint offsets".into());
    }
    if frames > 0 && !(anim.fps.is_finite() && anim.fps > 0.0) {
        return bad(format!("has an invalid frame rate {}", anim.fps));
    }
    Ok(())
}

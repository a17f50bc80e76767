//! Step 3 of the retargeting, Eq. 5: the global rotation of every rig joint over all frames, in the source
//! frame (module docs of [`super`]).

use crate::types::{MotionSkeleton, Quat, V3};

use super::frame::fitted_rotation;
use super::rotation::{mean_rotation, swing_between};

/// Angle from the rest direction (radians, 150°) beyond which the swing-only rotation is transported from the
/// previous frame instead of taken as the minimal swing from rest.
pub const TRANSPORT_ANGLE: f64 = 150.0 * std::f64::consts::PI / 180.0;

/// Largest twist correction (radians per frame) when a swing-only rotation returns from transport to the
/// minimal swing, so that the switch is continuous.
pub const TWIST_RELAX: f64 = 0.05;

/// Rotation of source bone `b` from frame 0 to frame t.
pub(super) fn bone_rotation(skel: &MotionSkeleton, t: usize, b: usize) -> Quat {
    skel.bone_transforms[t][b].rotation * skel.bone_transforms[0][b].rotation.inverse()
}

/// Global rotations (source frame) of one non-root rig joint over all frames; `None` = follows its parent.
pub(super) fn bone_globals(
    skel: &MotionSkeleton,
    a: usize,
    c: usize,
    bone: Option<usize>,
    eps: f64,
    joint_swing: bool,
    dirs: Option<&[V3]>,
) -> Option<Vec<Quat>> {
    let nf = skel.frames();
    let pos = &skel.joint_positions;
    let dir = |t: usize| match dirs {
        Some(d) => d[t],
        None => pos[t][c] - pos[t][a],
    };
    let d0 = dir(0);
    let degenerate_rest = d0.norm() <= eps;
    if degenerate_rest && bone.is_none() {
        return None;
    }
    let mut out = Vec::with_capacity(nf);
    let mut prev = Quat::identity();
    for t in 0..nf {
        let d = dir(t);
        let g = match bone {
            Some(b) => {
                let q = bone_rotation(skel, t, b);
                if degenerate_rest || d.norm() <= eps || !joint_swing {
                    q
                } else {
                    swing_between(&(q * d0), &d) * q
                }
            }
            None if d.norm() <= eps => prev,
            None if t == 0 => swing_between(&d0, &d),
            None => {
                let transported = swing_between(&(prev * d0), &d) * prev;
                let cos = d0.dot(&d) / (d0.norm() * d.norm());
                if cos.clamp(-1.0, 1.0).acos() > TRANSPORT_ANGLE {
                    transported
                } else {
                    // Back in the well-conditioned range: relax the twist left over from transport (a
                    // rotation about d) toward the minimal swing by at most TWIST_RELAX per frame.
                    let minimal = swing_between(&d0, &d);
                    let offset = transported * minimal.inverse();
                    match offset.axis_angle() {
                        Some((axis, angle)) if angle > TWIST_RELAX => {
                            Quat::from_axis_angle(&axis, angle - TWIST_RELAX) * minimal
                        }
                        _ => minimal,
                    }
                }
            }
        };
        out.push(g);
        prev = g;
    }
    Some(out)
}

/// Global rotations (source frame) of a rig root standing for source joint `r`.
pub(super) fn root_globals(skel: &MotionSkeleton, r: usize, use_bones: bool) -> Vec<Quat> {
    let nf = skel.frames();
    let root_bones: Vec<usize> = (0..skel.bones.len())
        .filter(|&b| skel.bones[b][0] as usize == r)
        .collect();
    if use_bones && !root_bones.is_empty() {
        return (0..nf)
            .map(|t| {
                let qs: Vec<(Quat, f64)> = root_bones
                    .iter()
                    .map(|&b| (bone_rotation(skel, t, b), 1.0))
                    .collect();
                mean_rotation(&qs)
            })
            .collect();
    }
    let mut idx = vec![r];
    idx.extend((0..skel.parents.len()).filter(|&k| skel.parents[k] == Some(r as u32)));
    let rest: Vec<V3> = idx.iter().map(|&k| skel.joint_positions[0][k]).collect();
    let mut prev = Quat::identity();
    (0..nf)
        .map(|t| {
            let cur: Vec<V3> = idx.iter().map(|&k| skel.joint_positions[t][k]).collect();
            if let Some(q) = fitted_rotation(&rest, &cur) {
                prev = q;
            }
            prev
        })
        .collect()
}

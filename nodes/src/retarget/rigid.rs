//! Step 5 of the retargeting: the `rigid` mode, every rig bone moved by its source bone's rigid motion.

use crate::geom;
use crate::types::{MotionSkeleton, Quat, Rig, V3};

use super::frame::{is_embedded, source_point};

/// The `rigid` mode: every rig joint with a source bone moves by that bone's rigid motion from frame 0,
/// conjugated into the target frame by the rest similarity `x ↦ c_t + k·A·(x − c_s)` (see [`source_point`]);
/// the root keeps its rotation and translation from the default mode; joints without a bone follow their
/// parent. Returns the local rotations, the joint offsets and the root translation that pose these transforms
/// in the bone convention of [`Rig`].
#[allow(clippy::too_many_arguments)]
pub(super) fn rigid_tracks(
    rig: &Rig,
    skel: &MotionSkeleton,
    bones: &[Option<usize>],
    order: &[usize],
    (align, ratio): (&Quat, f64),
    (blend, tolerance): (f64, f64),
    local: &[Vec<Quat>],
    root_translation: &[V3],
) -> (Vec<Vec<Quat>>, Vec<Vec<V3>>, Vec<V3>) {
    use crate::types::Iso3;
    use nalgebra::Translation3;
    let nf = skel.frames();
    let nj = rig.joints.len();
    let rest = &skel.joint_positions[0];
    // Centroids of the similarity: source_point(c_t) = c_s.
    let ct = {
        let e: Vec<V3> = (0..nj)
            .filter(|&j| is_embedded(rig, rig.source_joint[j] as usize))
            .map(|j| rig.joints[j])
            .collect();
        if e.is_empty() {
            V3::zeros()
        } else {
            e.iter().sum::<V3>() / e.len() as f64
        }
    };
    let cs = source_point(rig, rest, align, ratio, &ct);
    let heads: Vec<V3> = (0..nj)
        .map(|j| geom::rig_head(&rig.joints, &rig.parents, j))
        .collect();
    let rest_off: Vec<V3> = (0..nj)
        .map(|j| match rig.parents[j] {
            Some(p) => heads[j] - heads[p as usize],
            None => V3::zeros(),
        })
        .collect();
    let mut out_local = local.to_vec();
    let mut out_off = vec![vec![V3::zeros(); nj]; nf];
    let out_root = root_translation.to_vec();
    for t in 0..nf {
        // World transforms of the nodes (node j sits at head(j)): W_j = K_j · T(head(j)), K_j the skinning
        // transform acting on rest positions.
        let default_w =
            geom::rig_world_transforms(&rig.joints, &rig.parents, &local[t], &root_translation[t]);
        let mut w = vec![Iso3::identity(); nj];
        for &j in order {
            w[j] = match (rig.parents[j], bones[j]) {
                (None, _) => default_w[j],
                (Some(_), Some(b)) => {
                    let m = skel.bone_transforms[t][b] * skel.bone_transforms[0][b].inverse();
                    let r = align * m.rotation * align.inverse();
                    // K(x) = R'(x − c_t) + c_t + k·A·(M(c_s) − c_s).
                    let moved = (m * nalgebra::Point3::from(cs)).coords;
                    let shift = ct + align * ((moved - cs) * ratio);
                    let k = Iso3::from_parts(Translation3::from(shift - r * ct), r);
                    let kf =
                        default_w[j] * Iso3::translation(-heads[j].x, -heads[j].y, -heads[j].z);
                    let c = nalgebra::Point3::from((heads[j] + rig.joints[j]) * 0.5);
                    let a = if tolerance > 0.0 {
                        let len = (rig.joints[j] - heads[j]).norm().max(1e-12);
                        let d = ((k * c) - (kf * c)).norm() / (tolerance * len);
                        blend * (-d * d).exp()
                    } else {
                        blend
                    };
                    let k = if a < 1.0 {
                        // Toward the rotations-mode skinning transform, about the bone's centre.
                        let img = (kf * c).coords * (1.0 - a) + (k * c).coords * a;
                        let rot = kf.rotation.slerp(&k.rotation, a);
                        Iso3::from_parts(Translation3::from(img - rot * c.coords), rot)
                    } else {
                        k
                    };
                    k * Iso3::translation(heads[j].x, heads[j].y, heads[j].z)
                }
                (Some(p), None) => {
                    w[p as usize]
                        * Iso3::from_parts(Translation3::from(rest_off[j]), Quat::identity())
                }
            };
        }
        for j in 0..nj {
            if let Some(p) = rig.parents[j] {
                let l = w[p as usize].inverse() * w[j];
                out_local[t][j] = l.rotation;
                out_off[t][j] = l.translation.vector - rest_off[j];
            }
        }
    }
    (out_local, out_off, out_root)
}

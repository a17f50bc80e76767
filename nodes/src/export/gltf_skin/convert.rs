//! The steps of [`super::rig_from_gltf_data`] (see the module doc of [`super`]): bind positions, the skin
//! hierarchy, the rig root, the rig joints and weights, the sample times and the motion.

use nalgebra::{Matrix3, Matrix4, Point3};
use t4d_runtime::NodeError;

use super::clip::{node_parents, node_world_matrices, read_clip, Clip};
use super::{GltfData, Influences};
use crate::geom::topological_joints;
use crate::types::{Quat, Rig, V3};

/// The world bind positions `b_k = IBM_k⁻¹·0` of the skin joints.
pub(super) fn bind_positions(ibm: &[Matrix4<f64>], what: &str) -> Result<Vec<V3>, NodeError> {
    let bind: Vec<Matrix4<f64>> = ibm
        .iter()
        .enumerate()
        .map(|(k, m)| {
            m.try_inverse().ok_or_else(|| {
                NodeError::invalid(format!("{what}: inverse bind matrix {k} is singular"))
            })
        })
        .collect::<Result<_, _>>()?;
    Ok(bind
        .iter()
        .map(|m| m.fixed_view::<3, 1>(0, 3).into_owned())
        .collect())
}

/// Skin hierarchy: the parent of each skin joint is its nearest ancestor node that is a skin joint.
pub(super) fn skin_parents(doc: &gltf::Document, joint_nodes: &[usize]) -> Vec<Option<usize>> {
    let node_par = node_parents(doc);
    let mut slot = vec![None; doc.nodes().len()];
    for (k, &n) in joint_nodes.iter().enumerate() {
        slot[n] = Some(k);
    }
    joint_nodes
        .iter()
        .map(|&n| {
            let mut cur = node_par[n];
            let mut guard = 0;
            while let Some(c) = cur {
                if let Some(k) = slot[c] {
                    return Some(k);
                }
                cur = node_par[c];
                guard += 1;
                if guard > 100_000 {
                    break;
                }
            }
            None
        })
        .collect()
}

/// The one root of the skin joints and the children of every skin joint (in topological order); an error if
/// they do not form a single tree.
pub(super) fn skin_children(
    kpar: &[Option<usize>],
    what: &str,
) -> Result<(usize, Vec<Vec<usize>>), NodeError> {
    let nk = kpar.len();
    let kpar_u32: Vec<Option<u32>> = kpar.iter().map(|p| p.map(|p| p as u32)).collect();
    let korder = topological_joints(&kpar_u32)
        .ok_or_else(|| NodeError::invalid(format!("{what}: skin joints do not form a tree")))?;
    let roots: Vec<usize> = (0..nk).filter(|&k| kpar[k].is_none()).collect();
    if roots.len() != 1 {
        return Err(NodeError::invalid(format!(
            "{what}: the skin has {} root joints; one is needed for a single rig root",
            roots.len()
        )));
    }
    let mut kchildren = vec![Vec::new(); nk];
    for k in &korder {
        if let Some(p) = kpar[*k] {
            kchildren[p].push(*k);
        }
    }
    Ok((roots[0], kchildren))
}

/// The skin joint that becomes the rig root, the skin joints below it (breadth first from it) and which skin
/// joints are kept.
///
/// A leading chain of unweighted joints is dropped (e.g. Fox's `_rootJoint → b_Root_00` above the hip, whose child
/// has an animated translation): the first branching or weighted joint becomes the rig root, and its world
/// motion (which includes theirs) is carried by the root rotation and translation, exactly.
pub(super) fn rig_root(
    root: usize,
    kchildren: &[Vec<usize>],
    infl: &Influences,
) -> (usize, Vec<usize>, Vec<bool>) {
    let nk = kchildren.len();
    let mut weighted = vec![false; nk];
    for ws in infl {
        for &(k, w) in ws {
            if let Some(x) = weighted.get_mut(k as usize) {
                *x |= w > 0.0;
            }
        }
    }
    let mut r = root;
    while kchildren[r].len() == 1 && !weighted[r] {
        r = kchildren[r][0];
    }
    let mut korder = vec![r];
    let mut i = 0;
    while i < korder.len() {
        let k = korder[i];
        korder.extend(kchildren[k].iter().copied());
        i += 1;
    }
    let kept = {
        let mut v = vec![false; nk];
        for &k in &korder {
            v[k] = true;
        }
        v
    };
    (r, korder, kept)
}

/// The rig joints made from the skin joints (see the module doc).
pub(super) struct RigJoints {
    pub(super) joints: Vec<V3>,
    pub(super) parents: Vec<Option<u32>>,
    /// The skin joint each rig joint stands for.
    pub(super) source: Vec<u32>,
    /// The skin joint at each rig joint's head.
    pub(super) head_of: Vec<usize>,
    /// The rig joint that skin joint k's weights go to (`usize::MAX`: a dropped joint).
    pub(super) weight_joint: Vec<usize>,
}

/// Rig joints: the root at `b_r`, a bone `p→c` per skin joint `p` with child `c` (rig joint at `b_c`), and a
/// virtual leaf along the parent bone for a skin leaf.
pub(super) fn rig_joints(
    b: &[V3],
    kpar: &[Option<usize>],
    kchildren: &[Vec<usize>],
    korder: &[usize],
    r: usize,
    diag: f64,
) -> RigJoints {
    let nk = kchildren.len();
    let mut joints: Vec<V3> = Vec::new();
    let mut parents: Vec<Option<u32>> = Vec::new();
    let mut source: Vec<u32> = Vec::new();
    let mut head_of: Vec<usize> = Vec::new();
    let mut ending_at = vec![usize::MAX; nk]; // rig joint of the bone ending at skin joint k (root: the rig root)
    let mut weight_joint = vec![usize::MAX; nk];
    joints.push(b[r]);
    parents.push(None);
    source.push(r as u32);
    head_of.push(r);
    ending_at[r] = 0;
    weight_joint[r] = 0;
    for &p in korder {
        let from = ending_at[p];
        for &c in &kchildren[p] {
            joints.push(b[c]);
            parents.push(Some(from as u32));
            source.push(c as u32);
            head_of.push(p);
            ending_at[c] = joints.len() - 1;
            if weight_joint[p] == usize::MAX {
                weight_joint[p] = joints.len() - 1;
            }
        }
        if weight_joint[p] == usize::MAX {
            // glTF leaf: a virtual rig leaf along the parent bone.
            let dir = match kpar[p] {
                Some(pp) if (b[p] - b[pp]).norm() > 1e-9 * diag => 0.5 * (b[p] - b[pp]),
                _ => V3::new(0.0, 0.05 * diag, 0.0),
            };
            joints.push(b[p] + dir);
            parents.push(Some(from as u32));
            source.push(p as u32);
            head_of.push(p);
            weight_joint[p] = joints.len() - 1;
        }
    }
    RigJoints {
        joints,
        parents,
        source,
        head_of,
        weight_joint,
    }
}

/// The rig's weights: each skin joint's weights moved to its rig joint, summed per rig joint, sorted by weight
/// and normalised.
pub(super) fn rig_weights(
    infl: &Influences,
    weight_joint: &[usize],
    what: &str,
) -> Result<Vec<Vec<(u32, f64)>>, NodeError> {
    let nk = weight_joint.len();
    infl.iter()
        .map(|ws| {
            let mut acc: Vec<(u32, f64)> = Vec::new();
            for &(k, w) in ws {
                let j = *weight_joint.get(k as usize).ok_or_else(|| {
                    NodeError::invalid(format!(
                        "{what}: joint index {k} past the skin's {nk} joints"
                    ))
                })?;
                if j == usize::MAX {
                    continue; // weight 0 to a dropped joint (weighted joints are never dropped)
                }
                let j = j as u32;
                match acc.iter_mut().find(|e| e.0 == j) {
                    Some(e) => e.1 += w as f64,
                    None => acc.push((j, w as f64)),
                }
            }
            acc.sort_by(|a, b| b.1.total_cmp(&a.1));
            let s: f64 = acc.iter().map(|e| e.1).sum();
            if s > 0.0 {
                for e in &mut acc {
                    e.1 /= s;
                }
            }
            Ok(acc)
        })
        .collect::<Result<Vec<_>, NodeError>>()
}

/// The sample times, the frame rate and the clip of the motion: the rest pose (one frame) without a clip, else
/// the clip named `clip` sampled at `fps` (`None`: its key rate, rounded when within 1e-3 of a whole number).
pub(super) fn sample_times(
    data: &GltfData,
    clip: Option<&str>,
    fps: Option<f64>,
    nk: usize,
    nv: usize,
    what: &str,
) -> Result<(Vec<f64>, f64, Option<Clip>), NodeError> {
    let doc = &data.document;
    Ok(match clip {
        None => (vec![0.0], fps.unwrap_or(30.0), None),
        Some(name) => {
            let idx = doc
                .animations()
                .position(|a| a.name() == Some(name))
                .ok_or_else(|| {
                    let names: Vec<String> = doc
                        .animations()
                        .map(|a| a.name().unwrap_or("").to_string())
                        .collect();
                    NodeError::invalid(format!("{what}: no animation {name:?} (has {names:?})"))
                })?;
            let c = read_clip(data, idx)?;
            let fps = match fps {
                Some(f) => f,
                None if c.min_step > 0.0 => {
                    let f = 1.0 / c.min_step;
                    if (f - f.round()).abs() < 1e-3 * f {
                        f.round()
                    } else {
                        f
                    }
                }
                None => 30.0,
            };
            if !(fps.is_finite() && fps > 0.0) {
                return Err(NodeError::invalid(format!(
                    "{what}: invalid frame rate {fps}"
                )));
            }
            let frames = (((c.end - c.start) * fps).round() as usize).saturating_add(1);
            // Rotations, positions and skinned vertices of every frame.
            crate::geom::check_memory(
                frames as u128 * (nk as u128 * 80 + nv as u128 * 24),
                || format!("{what}: animation {name:?} sampled at {fps} fps ({frames} frames)"),
            )?;
            let times = (0..frames)
                .map(|k| (c.start + k as f64 / fps).min(c.end))
                .collect::<Vec<_>>();
            (times, fps, Some(c))
        }
    })
}

/// The skin joints: their nodes, inverse bind matrices and bind positions.
pub(super) struct SkinJoints<'a> {
    pub(super) nodes: &'a [usize],
    pub(super) ibm: &'a [Matrix4<f64>],
    pub(super) bind: &'a [V3],
    /// The skin joint of the rig root.
    pub(super) root: usize,
}

/// Motion at every sample time: the rig joints' local rotations (from `M_k(t) = G_k(t)·IBM_k` of the skin joint
/// at their head) and the root translation `M_r(t)·b_r − b_r`.
pub(super) fn sample_motion(
    doc: &gltf::Document,
    clip: Option<&Clip>,
    times: &[f64],
    skin: &SkinJoints,
    rig: &Rig,
    head_of: &[usize],
    what: &str,
) -> Result<(Vec<Vec<Quat>>, Vec<V3>), NodeError> {
    let nk = skin.nodes.len();
    let n = rig.joints.len();
    let (b, r) = (skin.bind, skin.root);
    let mut local_rotations = Vec::with_capacity(times.len());
    let mut root_translation = Vec::with_capacity(times.len());
    for &t in times {
        let world = node_world_matrices(doc, clip, t);
        let mut q = Vec::with_capacity(nk);
        let mut pos = Vec::with_capacity(nk);
        for k in 0..nk {
            let m = world[skin.nodes[k]] * skin.ibm[k];
            let lin: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
            q.push(crate::geom::rotation_from_matrix(&lin).ok_or_else(|| {
                NodeError::invalid(format!(
                    "{what}: joint {k} at time {t} s has a non-finite transform"
                ))
            })?);
            pos.push(m.transform_point(&Point3::from(b[k])).coords);
        }
        let rots: Vec<Quat> = (0..n)
            .map(|j| match rig.parents[j] {
                None => q[head_of[j]],
                Some(p) => q[head_of[p as usize]].inverse() * q[head_of[j]],
            })
            .collect();
        local_rotations.push(rots);
        root_translation.push(pos[r] - b[r]);
    }
    Ok((local_rotations, root_translation))
}

//! Motion retargeting (Transfer4D, Maheshwari & Narain, Eq. 5–6): the per-bone rotations of the source motion
//! skeleton, transferred to the rig that `Embed` placed in the target mesh.
//!
//! The paper (Eq. 5) rotates each target bone so that it points along the source bone at frame t, and skins the
//! target with it (Eq. 6). Its code (`motion_retargeting.py`) does this with the minimal rotation from the
//! *target* rest bone to the *source* bone of frame t, i.e. swing only and not relative to the source rest pose,
//! so frame 0 does not reproduce the target's rest pose when the embedding is imperfect. Here the transferred
//! rotation is relative to the source rest pose, and carries twist:
//!
//! - For rig joint `j` (bone p→j, source joints a = `source_joint[p]`, c = `source_joint[j]`), with source bone
//!   directions `d(t) = x_c(t) − x_a(t)` and `d0 = d(0)`, the global rotation is
//!   - with per-bone rigid transforms (`MotionSkeleton::bone_transforms`, the Kabsch fit of the bone's own
//!     vertices): `G_j(t) = S(Q(t)·d0 → d(t)) · Q(t)`, `Q(t) = rot(B_b(t)) · rot(B_b(0))⁻¹` for the source bone
//!     b = a→c (or the bone ending at c). `Q` gives swing *and* twist; the small swing `S` corrects `Q` so that
//!     the bone points exactly along the joint positions (which Eq. 14 computes separately from the vertices).
//!   - without them (swing only): `G_j(t) = S(d0 → d(t))`, the minimal swing from the rest direction. Beyond
//!     [`TRANSPORT_ANGLE`] from rest the minimal swing's twist becomes ill-defined (it flips when d passes near
//!     −d0), so there the rotation is transported from the previous frame, `G(t) = S(G(t−1)·d0 → d(t))·G(t−1)`,
//!     which keeps the twist continuous; back below that angle, the twist left over from transport relaxes
//!     to the minimal swing by at most [`TWIST_RELAX`] per frame.
//! - The source rest pose is frame 0 of the motion (`joint_positions[0]`, `bone_transforms[0]`).
//! - The root's rotation is the (sign-aligned, normalised) mean of the rigid rotations of the source bones that
//!   start at the source root, or, without bone transforms, the Kabsch rotation of the root and its child joints.
//!   It positions the root's children and moves the (few) target vertices weighted to the root joint itself,
//!   which stands for no source bone.
//! - Rig joints standing for dropped (not embedded) source joints, and bones of zero rest length without a rigid
//!   transform, follow their parent: `G_j = G_p`.
//! - Local rotations of the bone convention on [`Rig`]: `R_root = G_root`, `R_j = G_p⁻¹ G_j`. Quaternion signs
//!   are made continuous over time (`q(t)·q(t−1) ≥ 0`), and frame 0 is the rest pose exactly (identity).
//! - Frames: the source skeleton lives in the capture frame and the rig in the target mesh's frame. With
//!   `frame = "fit"` the source→target rotation `A` is the Kabsch rotation of the embedded joints (source rest
//!   positions onto rig joints); rotations are conjugated, `A G A⁻¹`. `frame = "identity"` assumes the two frames
//!   agree (the self-transfer of the paper's evaluation).
//! - Root translation (`root_motion = "joint"`, default): `A · (x_root(t) − x_root(0)) · k`, with the size ratio
//!   `k` = Σ rig bone lengths / Σ lengths of the same source bones at rest (over embedded rig bones; bbox
//!   diagonals of the same joints as fallback). With `root_motion = "bones"` (and bone transforms):
//!   `A · (M(t) p − p) · k`, `M(t)` the mean rigid motion (frame 0 → t) of the source bones starting at the
//!   source root and `p = c_s + A⁻¹ (r − c_t) / k` the rig root's counterpart in the source frame (centroids of
//!   the embedded joints), so the rig root moves as the source body moves at that place even when the embedding
//!   put it away from the source root. Measured on the quality suite's tuning half (issue 12) it is neutral
//!   (oracle RE ratio 0.78 → 0.79, NICP 0.90 → 0.90), hence not the default.
//! - Temporal smoothing (`smooth` = Gaussian σ in frames, 1 by default, 0 = off) of the local rotations and root
//!   translation; frame 0 stays the rest pose. On the quality suite's tuning half σ = 1 lowers RE× 0.611 → 0.604
//!   and strain 0.350 → 0.336 (σ = 2: 0.607, σ = 4: 0.635, the lag then costs more than the jitter).
//!
//! The posed joints and LBS vertices per frame come from [`geom::pose_rig`].

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::geom;
use crate::types::{Animation, MotionSkeleton, Quat, Rig, M3, V3};

use nalgebra::{Quaternion, SVD};

/// Angle from the rest direction (radians, 150°) beyond which the swing-only rotation is transported from the
/// previous frame instead of taken as the minimal swing from rest.
pub const TRANSPORT_ANGLE: f64 = 150.0 * std::f64::consts::PI / 180.0;

/// Largest twist correction (radians per frame) when a swing-only rotation returns from transport to the
/// minimal swing, so that the switch is continuous.
pub const TWIST_RELAX: f64 = 0.05;

/// How the source frame is related to the target frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameAlign {
    /// Kabsch rotation of the embedded joints (source rest → rig joints).
    Fit,
    /// The skeleton and the rig share one frame.
    Identity,
}

/// Options of [`retarget`]. `Default` is the paper's rotations mode (Eq. 5–6); the [`Retarget`] node's defaults
/// select the rigid mode (`rigid`, tolerance 1), which the quality suite measured as better (docs/quality.md).
#[derive(Clone, Debug, PartialEq)]
pub struct RetargetOptions {
    /// Gaussian σ (frames) of temporal smoothing; 0 = off.
    pub smooth: f64,
    pub frame: FrameAlign,
    /// Use the per-bone rigid transforms (swing + twist) when the skeleton has them.
    pub bone_twist: bool,
    /// Root translation from the rigid motion of the root's bones applied to the rig root's source-frame
    /// counterpart (else from the source root joint's position alone).
    pub root_from_bones: bool,
    /// With bone transforms: correct each bone's rotation by the small swing that points it along the source
    /// joint positions (Eq. 14); false = the bone's rigid rotation alone.
    pub joint_swing: bool,
    /// With bone transforms: bone directions from the rig's own joints, carried into the source frame and moved
    /// by the source bones' rigid motions (the tail by the bone, the head by the parent's bone), instead of the
    /// source joint positions (Eq. 14).
    pub rig_directions: bool,
    /// Move every rig bone by the rigid motion of its source bone (rotation and translation, carried into the
    /// target frame by the embedding's rest similarity) instead of by rotations down the joint tree; the joints'
    /// translations are animated too (`Animation::joint_offsets`). Needs bone transforms.
    pub rigid: bool,
    /// With `rigid`: how far each bone goes from its rotations-mode transform toward its source bone's rigid
    /// motion (slerp of the rotation, lerp of the bone centre's image; 1 = fully rigid).
    pub rigid_blend: f64,
    /// With `rigid`: where a bone's rigid motion puts its centre farther than this × the bone's length from
    /// where the rotations mode puts it, the blend falls off as exp(−(distance / (tolerance · length))²), so a
    /// bone whose transform disagrees wildly with the joint tree (a tracking blunder) keeps the rotations mode;
    /// 0 = no fall-off.
    pub rigid_tolerance: f64,
}

impl Default for RetargetOptions {
    fn default() -> Self {
        RetargetOptions {
            smooth: 0.0,
            frame: FrameAlign::Fit,
            bone_twist: true,
            root_from_bones: false,
            joint_swing: true,
            rig_directions: false,
            rigid: false,
            rigid_blend: 1.0,
            rigid_tolerance: 0.0,
        }
    }
}

/// The minimal rotation taking direction `a` to direction `b` (identity if either is zero; π about an axis
/// perpendicular to `a` when they are opposite). Exact identity for `a ∥ b`.
pub fn swing_between(a: &V3, b: &V3) -> Quat {
    let (Some(a), Some(b)) = (a.try_normalize(1e-300), b.try_normalize(1e-300)) else {
        return Quat::identity();
    };
    let w = 1.0 + a.dot(&b);
    if w < 1e-12 {
        let helper = if a.x.abs() < 0.9 { V3::x() } else { V3::y() };
        let axis = nalgebra::Unit::new_normalize(a.cross(&helper));
        return Quat::from_axis_angle(&axis, std::f64::consts::PI);
    }
    let v = a.cross(&b);
    Quat::new_normalize(Quaternion::new(w, v.x, v.y, v.z))
}

/// Flip quaternion signs so that consecutive quaternions have a non-negative dot product (first one: w ≥ 0).
pub fn make_continuous(seq: &mut [Quat]) {
    let mut prev: Option<Quat> = None;
    for q in seq.iter_mut() {
        let flip = match prev {
            None => q.w < 0.0,
            Some(p) => q.coords.dot(&p.coords) < 0.0,
        };
        if flip {
            *q = Quat::new_unchecked(-q.into_inner());
        }
        prev = Some(*q);
    }
}

/// Normalised, sign-aligned (to the first) weighted mean of quaternions; identity for none.
pub fn mean_rotation(qs: &[(Quat, f64)]) -> Quat {
    let Some((first, _)) = qs.first() else {
        return Quat::identity();
    };
    let mut acc = nalgebra::Vector4::zeros();
    for (q, w) in qs {
        let s = if q.coords.dot(&first.coords) < 0.0 {
            -1.0
        } else {
            1.0
        };
        acc += q.coords * (s * w);
    }
    if acc.norm() < 1e-300 {
        return *first;
    }
    Quat::new_normalize(Quaternion::from(acc))
}

/// Rotation of the Kabsch fit `src → dst`, or `None` when the points span fewer than two dimensions.
fn fitted_rotation(src: &[V3], dst: &[V3]) -> Option<Quat> {
    let n = src.len().min(dst.len());
    if n < 3 {
        return None;
    }
    let cs = src[..n].iter().sum::<V3>() / n as f64;
    let cd = dst[..n].iter().sum::<V3>() / n as f64;
    let mut h = M3::zeros();
    for i in 0..n {
        h += (src[i] - cs) * (dst[i] - cd).transpose();
    }
    if !h.iter().all(|x| x.is_finite()) {
        return None;
    }
    let sv = SVD::new(h, false, false).singular_values;
    let mut s: Vec<f64> = sv.iter().copied().collect();
    s.sort_by(|a, b| b.total_cmp(a));
    if s[0].is_nan() || s[0] <= 0.0 || s[1] <= 1e-9 * s[0] {
        return None;
    }
    geom::rotation_from_matrix(&geom::rotation_from_covariance(&h))
}

fn is_embedded(rig: &Rig, source_joint: usize) -> bool {
    rig.embedded.get(source_joint).copied().unwrap_or(true)
}

/// The source→target frame rotation `A`: Kabsch of the embedded joints' source rest positions onto the rig
/// joints (identity when they span fewer than two dimensions).
pub fn fit_frame(rig: &Rig, source_rest: &[V3]) -> Quat {
    let (src, dst): (Vec<V3>, Vec<V3>) = (0..rig.joints.len())
        .filter_map(|j| {
            let s = rig.source_joint[j] as usize;
            (is_embedded(rig, s) && s < source_rest.len()).then(|| (source_rest[s], rig.joints[j]))
        })
        .unzip();
    fitted_rotation(&src, &dst).unwrap_or_else(Quat::identity)
}

/// Size ratio target / source: Σ rig bone lengths over Σ lengths of the same source bones at rest (embedded rig
/// bones only); bbox diagonals of the same joints as a fallback; 1 when both are degenerate.
pub fn size_ratio(rig: &Rig, source_rest: &[V3]) -> f64 {
    let (mut lt, mut ls) = (0.0, 0.0);
    let mut pts_t = Vec::new();
    let mut pts_s = Vec::new();
    for j in 0..rig.joints.len() {
        let sj = rig.source_joint[j] as usize;
        if !is_embedded(rig, sj) {
            continue;
        }
        pts_t.push(rig.joints[j]);
        pts_s.push(source_rest[sj]);
        if let Some(p) = rig.parents[j] {
            let sp = rig.source_joint[p as usize] as usize;
            lt += (rig.joints[j] - rig.joints[p as usize]).norm();
            ls += (source_rest[sj] - source_rest[sp]).norm();
        }
    }
    if lt > 0.0 && ls > 0.0 {
        return lt / ls;
    }
    let (dt, ds) = (geom::bbox_diagonal(&pts_t), geom::bbox_diagonal(&pts_s));
    if dt > 0.0 && ds > 0.0 {
        dt / ds
    } else {
        1.0
    }
}

/// The source-frame point standing for target point `x` under the rest similarity of the embedding:
/// `c_s + A⁻¹ (x − c_t) / k`, with `c_s`, `c_t` the centroids of the embedded joints (source rest / rig) and `A`,
/// `k` the frame rotation and size ratio.
#[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(ratio > 0.0)` also rejects NaN
pub fn source_point(rig: &Rig, source_rest: &[V3], align: &Quat, ratio: f64, x: &V3) -> V3 {
    let (mut cs, mut ct, mut n) = (V3::zeros(), V3::zeros(), 0usize);
    for j in 0..rig.joints.len() {
        let sj = rig.source_joint[j] as usize;
        if is_embedded(rig, sj) && sj < source_rest.len() {
            cs += source_rest[sj];
            ct += rig.joints[j];
            n += 1;
        }
    }
    if n == 0 || !(ratio > 0.0) {
        return *x;
    }
    let (cs, ct) = (cs / n as f64, ct / n as f64);
    cs + align.inverse() * (x - ct) / ratio
}

fn finite(v: &V3) -> bool {
    v.iter().all(|c| c.is_finite())
}

/// Check the inputs; returns whether the bone transforms are usable.
fn validate(rig: &Rig, skel: &MotionSkeleton) -> Result<bool, NodeError> {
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

/// Rotation of source bone `b` from frame 0 to frame t.
fn bone_rotation(skel: &MotionSkeleton, t: usize, b: usize) -> Quat {
    skel.bone_transforms[t][b].rotation * skel.bone_transforms[0][b].rotation.inverse()
}

/// Global rotations (source frame) of one non-root rig joint over all frames; `None` = follows its parent.
fn bone_globals(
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
fn root_globals(skel: &MotionSkeleton, r: usize, use_bones: bool) -> Vec<Quat> {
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

/// Gaussian temporal smoothing (σ in frames) of quaternion and vector tracks; frame 0 is kept.
fn smooth_tracks(rot: &mut [Vec<Quat>], trans: &mut [V3], sigma: f64) {
    let nf = trans.len();
    if sigma <= 0.0 || nf < 3 {
        return;
    }
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f64> = (-radius..=radius)
        .map(|k| (-(k as f64).powi(2) / (2.0 * sigma * sigma)).exp())
        .collect();
    let src_rot = rot.to_vec();
    let src_tr = trans.to_vec();
    let nj = rot.first().map_or(0, Vec::len);
    for t in 1..nf {
        let window: Vec<(usize, f64)> = (-radius..=radius)
            .zip(&kernel)
            .filter_map(|(k, &w)| {
                let u = t as isize + k;
                (0..nf as isize).contains(&u).then_some((u as usize, w))
            })
            .collect();
        let wsum: f64 = window.iter().map(|(_, w)| w).sum();
        trans[t] = window.iter().map(|&(u, w)| src_tr[u] * w).sum::<V3>() / wsum;
        for j in 0..nj {
            let mut qs = vec![(src_rot[t][j], 0.0)];
            qs.extend(window.iter().map(|&(u, w)| (src_rot[u][j], w)));
            rot[t][j] = mean_rotation(&qs);
        }
    }
}

/// Retarget the source motion onto the rig (module docs). Returns the animated rig.
pub fn retarget(
    rig: &Rig,
    skel: &MotionSkeleton,
    opts: &RetargetOptions,
) -> Result<Animation, NodeError> {
    let use_bones = validate(rig, skel)? && opts.bone_twist;
    let nf = skel.frames();
    let nj = rig.joints.len();
    let rest = &skel.joint_positions[0];
    let eps = 1e-9 * geom::bbox_diagonal(rest).max(1e-300);
    let order = geom::topological_joints(&rig.parents)
        .ok_or_else(|| NodeError::invalid("rig parents do not form a tree"))?;

    let align = match opts.frame {
        FrameAlign::Fit => fit_frame(rig, rest),
        FrameAlign::Identity => Quat::identity(),
    };
    let ratio = size_ratio(rig, rest);

    // Source bone matching each rig joint: a→c, else the bone ending at c.
    let find_bone = |a: usize, c: usize| -> Option<usize> {
        if !use_bones {
            return None;
        }
        let exact = skel
            .bones
            .iter()
            .position(|b| b[0] as usize == a && b[1] as usize == c);
        exact.or_else(|| skel.bones.iter().position(|b| b[1] as usize == c))
    };

    // Bone directions carried by the source bones (`rig_directions`): rig joint j's source-frame counterpart
    // moved by its bone, its head's by the parent rig joint's bone.
    let rig_bone = |j: usize| -> Option<usize> {
        let c = rig.source_joint[j] as usize;
        let a = rig.source_joint[rig.parents[j]? as usize] as usize;
        find_bone(a, c)
    };
    let carried: Vec<Option<Vec<V3>>> = if use_bones && opts.rig_directions {
        let counterpart: Vec<V3> = rig
            .joints
            .iter()
            .map(|x| source_point(rig, rest, &align, ratio, x))
            .collect();
        let moved = |b: usize, t: usize, x: &V3| -> V3 {
            let m = skel.bone_transforms[t][b] * skel.bone_transforms[0][b].inverse();
            (m * nalgebra::Point3::from(*x)).coords
        };
        (0..nj)
            .map(|j| {
                let p = rig.parents[j]? as usize;
                let b = rig_bone(j)?;
                let bp = rig_bone(p).unwrap_or(b);
                Some(
                    (0..nf)
                        .map(|t| moved(b, t, &counterpart[j]) - moved(bp, t, &counterpart[p]))
                        .collect(),
                )
            })
            .collect()
    } else {
        vec![None; nj]
    };

    // Global rotations per rig joint, in the source frame (None = follows parent).
    let globals: Vec<Option<Vec<Quat>>> = (0..nj)
        .into_par_iter()
        .map(|j| {
            let c = rig.source_joint[j] as usize;
            match rig.parents[j] {
                None => Some(root_globals(skel, c, use_bones)),
                Some(_) if !is_embedded(rig, c) => None,
                Some(p) => {
                    let a = rig.source_joint[p as usize] as usize;
                    bone_globals(
                        skel,
                        a,
                        c,
                        find_bone(a, c),
                        eps,
                        opts.joint_swing,
                        carried[j].as_deref(),
                    )
                }
            }
        })
        .collect();

    // Into the target frame, resolve followers, then local rotations R_j = G_p⁻¹ G_j.
    let a_inv = align.inverse();
    let mut world: Vec<Vec<Quat>> = vec![Vec::new(); nj];
    for &j in &order {
        world[j] = match (&globals[j], rig.parents[j]) {
            (Some(g), _) => g.iter().map(|q| align * q * a_inv).collect(),
            (None, Some(p)) => world[p as usize].clone(),
            (None, None) => vec![Quat::identity(); nf],
        };
    }
    let mut local: Vec<Vec<Quat>> = (0..nf)
        .map(|t| {
            (0..nj)
                .map(|j| match rig.parents[j] {
                    None => world[j][t],
                    Some(p) => world[p as usize][t].inverse() * world[j][t],
                })
                .collect()
        })
        .collect();

    let root_src = order
        .first()
        .map(|&r| rig.source_joint[r] as usize)
        .unwrap_or(0);
    let root_bones: Vec<usize> = if use_bones && opts.root_from_bones {
        (0..skel.bones.len())
            .filter(|&b| skel.bones[b][0] as usize == root_src)
            .collect()
    } else {
        Vec::new()
    };
    let mut root_translation: Vec<V3> = if root_bones.is_empty() {
        (0..nf)
            .map(|t| align * ((skel.joint_positions[t][root_src] - rest[root_src]) * ratio))
            .collect()
    } else {
        // The rig root's counterpart in the source frame (inverse of the rest similarity fitted to the embedded
        // joints), moved by the mean rigid motion of the root's bones.
        let root_rig = order.first().copied().unwrap_or(0);
        let p = source_point(rig, rest, &align, ratio, &rig.joints[root_rig]);
        (0..nf)
            .map(|t| {
                let moved = root_bones
                    .iter()
                    .map(|&b| {
                        let m = skel.bone_transforms[t][b] * skel.bone_transforms[0][b].inverse();
                        (m * nalgebra::Point3::from(p)).coords
                    })
                    .sum::<V3>()
                    / root_bones.len() as f64;
                align * ((moved - p) * ratio)
            })
            .collect()
    };

    let mut offsets: Vec<Vec<V3>> = Vec::new();
    if use_bones && opts.rigid {
        let bone_of = |j: usize| -> Option<usize> {
            let c = rig.source_joint[j] as usize;
            match rig.parents[j] {
                None => None,
                Some(_) if !is_embedded(rig, c) => None,
                Some(p) => find_bone(rig.source_joint[p as usize] as usize, c),
            }
        };
        let bones: Vec<Option<usize>> = (0..nj).map(bone_of).collect();
        let (l, o, r) = rigid_tracks(
            rig,
            skel,
            &bones,
            &order,
            (&align, ratio),
            (opts.rigid_blend, opts.rigid_tolerance),
            &local,
            &root_translation,
        );
        local = l;
        offsets = o;
        root_translation = r;
    }
    smooth_tracks(&mut local, &mut root_translation, opts.smooth);
    smooth_vectors(&mut offsets, opts.smooth);
    for j in 0..nj {
        let mut track: Vec<Quat> = local.iter().map(|f| f[j]).collect();
        make_continuous(&mut track);
        for (t, q) in track.into_iter().enumerate() {
            local[t][j] = q;
        }
    }

    let posed: Vec<(Vec<V3>, Vec<V3>)> = (0..nf)
        .into_par_iter()
        .map(|t| {
            let off = offsets.get(t).map_or(&[][..], Vec::as_slice);
            geom::pose_rig_offset(rig, &local[t], &root_translation[t], off)
        })
        .collect();
    let (joint_positions, vertices) = posed.into_iter().unzip();
    Ok(Animation {
        rig: rig.clone(),
        fps: skel.fps,
        local_rotations: local,
        root_translation,
        joint_offsets: offsets,
        joint_positions,
        vertices,
    })
}

/// Gaussian temporal smoothing (σ in frames) of per-frame, per-joint vectors; frame 0 is kept.
fn smooth_vectors(tracks: &mut [Vec<V3>], sigma: f64) {
    let nf = tracks.len();
    if sigma <= 0.0 || nf < 3 {
        return;
    }
    let radius = (3.0 * sigma).ceil() as isize;
    let src = tracks.to_vec();
    for t in 1..nf {
        let (mut acc, mut wsum) = (vec![V3::zeros(); src[t].len()], 0.0);
        for k in -radius..=radius {
            let u = t as isize + k;
            if !(0..nf as isize).contains(&u) {
                continue;
            }
            let w = (-(k as f64).powi(2) / (2.0 * sigma * sigma)).exp();
            for (a, v) in acc.iter_mut().zip(&src[u as usize]) {
                *a += v * w;
            }
            wsum += w;
        }
        tracks[t] = acc.into_iter().map(|a| a / wsum).collect();
    }
}

/// The `rigid` mode: every rig joint with a source bone moves by that bone's rigid motion from frame 0,
/// conjugated into the target frame by the rest similarity `x ↦ c_t + k·A·(x − c_s)` (see [`source_point`]);
/// the root keeps its rotation and translation from the default mode; joints without a bone follow their
/// parent. Returns the local rotations, the joint offsets and the root translation that pose these transforms
/// in the bone convention of [`Rig`].
#[allow(clippy::too_many_arguments)]
fn rigid_tracks(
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

t4d_runtime::params! {
    /// Parameters of [`Retarget`].
    pub struct RetargetParams {
        smooth: f64 = 1.0, "Gaussian σ (frames) of temporal smoothing of rotations and root translation (1 since Retarget v4: it takes the capture's frame-to-frame jitter out; docs/quality.md); 0 = off", range(0.0, 30.0);
        frame: String = "fit".to_string(), "source→target frame: Kabsch of the embedded joints, or identity (same frame)", choices(&["fit", "identity"]);
        bone_twist: bool = true, "use the per-bone rigid transforms for swing + twist (else swing only)";
        mode: String = "rigid".to_string(), "rotations: bone rotations down the joint tree (Eq. 5–6, bones keep their lengths); rigid: every bone moves by its source bone's rigid motion (joint translations animated too)", choices(&["rotations", "rigid"]);
        rigid_blend: f64 = 1.0, "mode rigid: how far each bone goes from its rotations-mode motion toward its source bone's rigid motion (0 = rotations, 1 = rigid)", range(0.0, 1.0);
        rigid_tolerance: f64 = 1.0, "mode rigid: the blend falls off as exp(−(d / (tolerance · bone length))²), d = distance between the bone centre's rigid and rotations-mode images (0 = no fall-off)", range(0.0, 100.0);
        root_motion: String = "joint".to_string(), "root translation: rigid motion of the root's bones at the rig root's source counterpart, or the source root joint's displacement", choices(&["bones", "joint"]);
    }
}

/// Transfers the source skeleton's motion to the embedded rig (Eq. 5–6, relative to the source rest pose).
pub struct Retarget;

impl Node for Retarget {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "Retarget",
            4,
            "Retarget",
            "Source motion applied to the embedded rig: per-bone rotations down the joint tree (Eq. 5–6, swing + twist relative to the source rest pose), or (mode rigid, the default) every bone moved by its source bone's rigid motion.",
        )
        .input("rig", PortType::Rig, "source skeleton embedded in the target mesh")
        .input("skeleton", PortType::MotionSkeleton, "source skeleton with per-frame joint positions and bone transforms")
        .output("animation", PortType::Animation, "the target rig animated by the source motion")
        .params::<RetargetParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: RetargetParams = ctx.params()?;
        let rig = inputs.get::<Rig>("rig")?;
        let skel = inputs.get::<MotionSkeleton>("skeleton")?;
        let opts = RetargetOptions {
            smooth: p.smooth,
            frame: if p.frame == "identity" {
                FrameAlign::Identity
            } else {
                FrameAlign::Fit
            },
            bone_twist: p.bone_twist,
            root_from_bones: p.root_motion == "bones",
            joint_swing: true,
            rig_directions: false,
            rigid: p.mode == "rigid",
            rigid_blend: p.rigid_blend,
            rigid_tolerance: p.rigid_tolerance,
        };
        let anim = retarget(&rig, &skel, &opts)?;
        Outputs::new().with("animation", anim)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(Retarget);
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::types::{Iso3, Mesh};
    use nalgebra::{Translation3, Unit};
    use std::f64::consts::PI;

    fn rz(a: f64) -> Quat {
        Quat::from_axis_angle(&V3::z_axis(), a)
    }

    /// Source skeleton: root 0 at the origin, 1 at y=1, 2 at y=2 (bone 1→2), 3 at (1,1,0) (bone 1→3).
    fn base_skeleton() -> MotionSkeleton {
        MotionSkeleton {
            joints: vec![
                V3::zeros(),
                V3::y(),
                V3::new(0.0, 2.0, 0.0),
                V3::new(1.0, 1.0, 0.0),
            ],
            parents: vec![None, Some(0), Some(1), Some(1)],
            bones: vec![[0, 1], [1, 2], [1, 3]],
            fps: 30.0,
            ..Default::default()
        }
    }

    /// The identity-embedded rig of `skel`, scaled by `k`, with a few vertices on each bone.
    fn rig_of(skel: &MotionSkeleton, k: f64) -> Rig {
        let joints: Vec<V3> = skel.joints.iter().map(|p| p * k).collect();
        let mut positions = Vec::new();
        let mut weights = Vec::new();
        for j in 1..joints.len() {
            let p = skel.parents[j].map_or(0, |p| p as usize);
            let (h, e) = (joints[p], joints[j]);
            let dir = (e - h).normalize();
            let side = if dir.x.abs() < 0.9 { V3::x() } else { V3::y() };
            let off = dir.cross(&side).normalize() * 0.1 * k;
            for s in [0.25, 0.5, 0.75] {
                positions.push(h + (e - h) * s + off);
                weights.push(vec![(j as u32, 1.0)]);
            }
        }
        Rig {
            mesh: Mesh {
                positions,
                ..Default::default()
            },
            joints,
            parents: skel.parents.clone(),
            source_joint: (0..skel.joints.len() as u32).collect(),
            embedded: vec![true; skel.joints.len()],
            weights,
        }
    }

    /// Fill joint positions and bone transforms from per-bone world motions (rigid about each bone's head).
    fn animate(
        skel: &mut MotionSkeleton,
        frames: usize,
        motion: impl Fn(usize) -> (V3, Vec<Quat>),
    ) {
        skel.joint_positions.clear();
        skel.bone_transforms.clear();
        for t in 0..frames {
            let (root_t, g) = motion(t); // g[j]: global rotation of joint j's bone (g[0] = root)
            let mut pos = vec![V3::zeros(); skel.joints.len()];
            pos[0] = skel.joints[0] + root_t;
            for j in 1..skel.joints.len() {
                let p = skel.parents[j].map_or(0, |p| p as usize);
                pos[j] = pos[p] + g[j] * (skel.joints[j] - skel.joints[p]);
            }
            let bt = skel
                .bones
                .iter()
                .map(|b| {
                    let (h, c) = (b[0] as usize, b[1] as usize);
                    let r = g[c];
                    // x ↦ pos[h] + r (x − rest[h])
                    Iso3::from_parts(Translation3::from(pos[h] - r * skel.joints[h]), r)
                })
                .collect();
            skel.joint_positions.push(pos);
            skel.bone_transforms.push(bt);
        }
    }

    /// Bone 1→2 slides along x by 0.3·t/n while bone 1→3 and the rest stand still: a motion no rotation of a
    /// jointed chain reproduces (the bone leaves its joint), as SSDR bones fitted to a partial view may.
    fn sliding_skeleton(n: usize, slide: f64) -> MotionSkeleton {
        let mut skel = base_skeleton();
        animate(&mut skel, n, |_| (V3::zeros(), vec![Quat::identity(); 4]));
        for t in 0..n {
            let d = V3::new(slide * t as f64 / n as f64, 0.0, 0.0);
            skel.bone_transforms[t][1] = Iso3::from_parts(Translation3::from(d), Quat::identity());
        }
        skel
    }

    #[test]
    fn rigid_mode_moves_every_bone_by_its_source_bone() {
        let n = 10;
        let skel = sliding_skeleton(n, 0.3);
        let rig = rig_of(&skel, 1.0);
        let rigid = RetargetOptions {
            rigid: true,
            ..Default::default()
        };
        let anim = retarget(&rig, &skel, &rigid).unwrap();
        assert_eq!(anim.joint_offsets.len(), n);
        let rot = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
        assert!(rot.joint_offsets.is_empty());
        for t in 0..n {
            let d = 0.3 * t as f64 / n as f64;
            for (i, x) in rig.mesh.positions.iter().enumerate() {
                let j = rig.weights[i][0].0;
                // Vertices of bone 1→2 (rig joint 2) slide; the others stay (exactly, both modes for them).
                let want = if j == 2 { x + V3::new(d, 0.0, 0.0) } else { *x };
                let e = (anim.vertices[t][i] - want).norm();
                assert!(e < 1e-9, "frame {t} vertex {i}: {e}");
                assert!(
                    (rot.vertices[t][i] - x).norm() < 1e-9,
                    "rotations mode moved {i}"
                );
            }
            // The joint itself moves with its bone: an offset of d along x at rig joint 2, none elsewhere.
            assert!((anim.joint_offsets[t][2] - V3::new(d, 0.0, 0.0)).norm() < 1e-9);
            assert!(anim.joint_offsets[t][3].norm() < 1e-9);
        }
    }

    #[test]
    fn rigid_blend_and_tolerance_fall_back_to_the_rotations_mode() {
        let n = 10;
        let skel = sliding_skeleton(n, 0.3);
        let rig = rig_of(&skel, 1.0);
        let rot = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
        let with = |blend: f64, tolerance: f64| {
            retarget(
                &rig,
                &skel,
                &RetargetOptions {
                    rigid: true,
                    rigid_blend: blend,
                    rigid_tolerance: tolerance,
                    ..Default::default()
                },
            )
            .unwrap()
        };
        // Blend 0 is the rotations mode exactly.
        let zero = with(0.0, 0.0);
        for t in 0..n {
            for (a, b) in zero.vertices[t].iter().zip(&rot.vertices[t]) {
                assert!((a - b).norm() < 1e-12);
            }
        }
        // Half way: the sliding bone's vertices move half the slide.
        let half = with(0.5, 0.0);
        let t = n - 1;
        let d = 0.3 * t as f64 / n as f64;
        let i = rig.weights.iter().position(|w| w[0].0 == 2).unwrap();
        let got = half.vertices[t][i] - rig.mesh.positions[i];
        assert!((got - V3::new(0.5 * d, 0.0, 0.0)).norm() < 1e-9, "{got:?}");
        // Tolerance: the slide (0.27 at the last frame) against a bone of length 1. At tolerance 1 the blend is
        // exp(−0.27²); at 0.01 the rigid motion is far outside the tolerance and the bone keeps its rotations.
        let tol = with(1.0, 1.0);
        let a = (-(d * d)).exp();
        let got = tol.vertices[t][i] - rig.mesh.positions[i];
        assert!(
            (got - V3::new(a * d, 0.0, 0.0)).norm() < 1e-9,
            "{got:?} vs {}",
            a * d
        );
        let tight = with(1.0, 0.01);
        assert!((tight.vertices[t][i] - rig.mesh.positions[i]).norm() < 1e-9);
    }

    #[test]
    fn identity_embedding_reproduces_rotation_with_twist() {
        let mut skel = base_skeleton();
        let n = 20;
        let swing = |t: usize| 0.08 * t as f64;
        let twist = |t: usize| 0.05 * t as f64;
        animate(&mut skel, n, |t| {
            let g2 = rz(swing(t)) * Quat::from_axis_angle(&V3::y_axis(), twist(t));
            (
                V3::new(0.01 * t as f64, 0.0, 0.0),
                vec![Quat::identity(), Quat::identity(), g2, Quat::identity()],
            )
        });
        let rig = rig_of(&skel, 1.0);
        let anim = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
        assert_eq!(anim.local_rotations.len(), n);
        for t in 0..n {
            for j in 0..4 {
                let e = (anim.joint_positions[t][j] - skel.joint_positions[t][j]).norm();
                assert!(e < 1e-9, "frame {t} joint {j}: {e}");
            }
            let want = rz(swing(t)) * Quat::from_axis_angle(&V3::y_axis(), twist(t));
            assert!(
                anim.local_rotations[t][2].angle_to(&want) < 1e-9,
                "twist of frame {t}"
            );
            // An off-axis vertex of bone 1→2 follows swing and twist.
            let v = rig.mesh.positions[3];
            let expect = skel.joint_positions[t][1] + want * (v - skel.joints[1]);
            assert!((anim.vertices[t][3] - expect).norm() < 1e-9);
        }
        // Frame 0 is exactly the rest pose.
        for q in &anim.local_rotations[0] {
            assert!(q.angle() < 1e-12);
        }
        for (a, b) in anim.vertices[0].iter().zip(&rig.mesh.positions) {
            assert!((a - b).norm() < 1e-12);
        }
        // Without bone transforms the twist is lost but the joints still follow.
        let opts = RetargetOptions {
            bone_twist: false,
            ..Default::default()
        };
        let swing_only = retarget(&rig, &skel, &opts).unwrap();
        let t = n - 1;
        assert!(swing_only.local_rotations[t][2].angle_to(&rz(swing(t))) < 1e-9);
        assert!((swing_only.joint_positions[t][2] - skel.joint_positions[t][2]).norm() < 1e-9);
    }

    #[test]
    fn slow_rotation_has_no_sign_flips() {
        let mut skel = base_skeleton();
        skel.bone_transforms.clear();
        let n = 90;
        animate(&mut skel, n, |t| {
            let a = 0.09 * t as f64; // passes π and 2π
            (
                V3::zeros(),
                vec![rz(0.3 * a), Quat::identity(), rz(a), rz(-0.5 * a)],
            )
        });
        for with_bones in [true, false] {
            let mut s = skel.clone();
            if !with_bones {
                s.bone_transforms.clear();
            }
            let anim = retarget(&rig_of(&s, 1.0), &s, &RetargetOptions::default()).unwrap();
            for t in 1..n {
                for j in 0..4 {
                    let d = anim.local_rotations[t][j]
                        .coords
                        .dot(&anim.local_rotations[t - 1][j].coords);
                    assert!(d >= 0.0, "sign flip at frame {t} joint {j}");
                    let e = (anim.joint_positions[t][j] - s.joint_positions[t][j]).norm();
                    assert!(e < 1e-9, "frame {t} joint {j}: {e}");
                }
            }
        }
    }

    #[test]
    fn swing_only_has_no_twist_flip_near_antiparallel() {
        // Bone 1→2 swings to near −y, then sweeps across −y at 0.02 rad: the minimal swing from rest would
        // twist by ~160° in a few frames; the transported rotation changes only as much as the direction.
        let mut skel = base_skeleton();
        let mut dirs: Vec<V3> = (0..=30)
            .map(|i| rz(PI * 0.95 * i as f64 / 30.0) * V3::y())
            .collect();
        let last = dirs[30];
        let start = V3::new(-0.16, -1.0, 0.02).normalize();
        dirs.extend((1..=10).map(|i| last.lerp(&start, i as f64 / 10.0).normalize()));
        dirs.extend((0..=32).map(|i| V3::new(-0.16 + 0.01 * i as f64, -1.0, 0.02).normalize()));
        // Back to rest through +x (below TRANSPORT_ANGLE), then hold: the leftover twist relaxes away.
        let swept = *dirs.last().unwrap();
        let side = V3::new(1.0, 0.0, 0.3).normalize();
        dirs.extend((1..=20).map(|i| swept.lerp(&side, i as f64 / 20.0).normalize()));
        dirs.extend((1..=20).map(|i| side.lerp(&V3::y(), i as f64 / 20.0).normalize()));
        dirs.extend((0..80).map(|_| V3::y()));
        let n = dirs.len();
        skel.joint_positions = (0..n)
            .map(|t| {
                let mut p = skel.joints.clone();
                p[2] = p[1] + dirs[t];
                p
            })
            .collect();
        let anim = retarget(&rig_of(&skel, 1.0), &skel, &RetargetOptions::default()).unwrap();
        for t in 1..n {
            let step = anim.local_rotations[t][2].angle_to(&anim.local_rotations[t - 1][2]);
            let dstep = dirs[t].angle(&dirs[t - 1]);
            assert!(
                step < dstep + TWIST_RELAX + 1e-9,
                "frame {t}: rotation step {step} for direction step {dstep}"
            );
            assert!((anim.joint_positions[t][2] - skel.joint_positions[t][2]).norm() < 1e-9);
        }
        assert!(anim.local_rotations[n - 1][2].angle() < 1e-9);
    }

    /// A whole-body rigid motion M(t) of the source, retargeted onto the rig scaled by 2, rotated by A and moved
    /// by c: every rig vertex x (source counterpart x_s = `source_point(x)`) must move to c + 2A·M(t)·x_s exactly,
    /// including the translation that the rotation about the rig root implies.
    #[test]
    fn whole_body_rigid_motion_is_reproduced_in_a_similar_frame() {
        let mut skel = base_skeleton();
        let motions: Vec<(Quat, V3)> = (0..6)
            .map(|t| {
                let a = 0.2 * t as f64;
                (
                    Quat::from_axis_angle(&Unit::new_normalize(V3::new(0.3, 1.0, -0.2)), a),
                    V3::new(0.5 * a, -0.1 * a, 0.3 * a),
                )
            })
            .collect();
        // Whole-body motion x ↦ R x + T, i.e. about the root at the origin: root displacement T, all bones R.
        animate(&mut skel, motions.len(), |t| {
            (motions[t].1, vec![motions[t].0; 4])
        });
        let a = Quat::from_axis_angle(&Unit::new_normalize(V3::new(1.0, -0.5, 0.4)), 0.9);
        let c = V3::new(3.0, -2.0, 7.0);
        let mut rig = rig_of(&skel, 1.0);
        for p in rig.joints.iter_mut().chain(rig.mesh.positions.iter_mut()) {
            *p = c + a * (*p * 2.0);
        }
        let opts = RetargetOptions {
            root_from_bones: true,
            ..Default::default()
        };
        let anim = retarget(&rig, &skel, &opts).unwrap();
        let rest = &skel.joint_positions[0];
        let (fa, k) = (fit_frame(&rig, rest), size_ratio(&rig, rest));
        assert!(fa.angle_to(&a) < 1e-9 && (k - 2.0).abs() < 1e-9);
        for (t, (r, tr)) in motions.iter().enumerate() {
            for (i, x) in rig.mesh.positions.iter().enumerate() {
                let xs = source_point(&rig, rest, &fa, k, x);
                let want = c + a * ((r * xs + tr) * 2.0);
                let got = anim.vertices[t][i];
                assert!(
                    (got - want).norm() < 1e-9,
                    "frame {t} vertex {i}: {got} ≠ {want}"
                );
            }
        }
    }

    #[test]
    fn root_translation_scales_with_target_size() {
        let mut skel = base_skeleton();
        let n = 10;
        animate(&mut skel, n, |t| {
            (
                V3::new(0.1 * t as f64, 0.05 * t as f64, 0.0),
                vec![
                    Quat::identity(),
                    rz(0.02 * t as f64),
                    rz(0.1 * t as f64),
                    Quat::identity(),
                ],
            )
        });
        let rig = rig_of(&skel, 2.0);
        assert!((size_ratio(&rig, &skel.joint_positions[0]) - 2.0).abs() < 1e-12);
        let anim = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
        for t in 0..n {
            let want = (skel.joint_positions[t][0] - skel.joint_positions[0][0]) * 2.0;
            assert!((anim.root_translation[t] - want).norm() < 1e-12);
            for j in 0..4 {
                let e = (anim.joint_positions[t][j] - skel.joint_positions[t][j] * 2.0).norm();
                assert!(e < 1e-9, "frame {t} joint {j}: {e}");
            }
        }
    }

    #[test]
    fn frame_fit_expresses_motion_in_the_target_frame() {
        // The target rig is the source rotated by A (e.g. camera → glTF): the target's motion is A · source.
        let mut skel = base_skeleton();
        skel.joints[0] = V3::new(0.0, 0.0, 0.3); // make the joints span 3-D
        let n = 8;
        animate(&mut skel, n, |t| {
            (
                V3::new(0.0, 0.0, 0.05 * t as f64),
                vec![
                    Quat::identity(),
                    rz(0.05 * t as f64),
                    rz(0.2 * t as f64),
                    Quat::identity(),
                ],
            )
        });
        let a = Quat::from_axis_angle(&Unit::new_normalize(V3::new(1.0, 0.2, -0.4)), 2.0);
        let mut rig = rig_of(&skel, 1.0);
        rig.joints = rig.joints.iter().map(|p| a * p).collect();
        rig.mesh.positions = rig.mesh.positions.iter().map(|p| a * p).collect();
        assert!(fit_frame(&rig, &skel.joint_positions[0]).angle_to(&a) < 1e-9);
        let anim = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
        for t in 0..n {
            for j in 0..4 {
                let e = (anim.joint_positions[t][j] - a * skel.joint_positions[t][j]).norm();
                assert!(e < 1e-9, "frame {t} joint {j}: {e}");
            }
        }
    }

    #[test]
    fn dropped_joints_follow_their_parent() {
        let mut skel = base_skeleton();
        let n = 6;
        animate(&mut skel, n, |t| {
            let a = 0.1 * t as f64;
            (
                V3::zeros(),
                vec![Quat::identity(), rz(a), rz(-a), rz(2.0 * a)],
            )
        });
        let mut rig = rig_of(&skel, 1.0);
        rig.embedded[3] = false;
        let anim = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
        for t in 0..n {
            assert!(anim.local_rotations[t][3].angle() < 1e-12);
            // Joint 3 moves rigidly with bone 0→1 (global rotation rz(a) about the root).
            let want = rz(0.1 * t as f64) * skel.joints[3];
            assert!((anim.joint_positions[t][3] - want).norm() < 1e-9);
            assert!((anim.joint_positions[t][2] - skel.joint_positions[t][2]).norm() < 1e-9);
        }
    }

    #[test]
    fn smoothing_keeps_rest_and_reduces_jitter() {
        let mut skel = base_skeleton();
        let n = 30;
        animate(&mut skel, n, |t| {
            let jitter = if t % 2 == 0 { 0.05 } else { -0.05 };
            (
                V3::zeros(),
                vec![
                    Quat::identity(),
                    Quat::identity(),
                    rz(0.02 * t as f64 + jitter * (t > 0) as u8 as f64),
                    Quat::identity(),
                ],
            )
        });
        let rig = rig_of(&skel, 1.0);
        let raw = retarget(&rig, &skel, &RetargetOptions::default()).unwrap();
        let opts = RetargetOptions {
            smooth: 2.0,
            ..Default::default()
        };
        let sm = retarget(&rig, &skel, &opts).unwrap();
        assert!(sm.local_rotations[0][2].angle() < 1e-12);
        let rough = |a: &Animation| -> f64 {
            (2..n - 1)
                .map(|t| a.local_rotations[t][2].angle_to(&a.local_rotations[t - 1][2]))
                .sum()
        };
        assert!(rough(&sm) < 0.5 * rough(&raw));
    }

    #[test]
    fn bad_inputs_give_errors() {
        let skel = base_skeleton(); // no frames
        let rig = rig_of(&skel, 1.0);
        assert!(retarget(&rig, &skel, &RetargetOptions::default()).is_err());
        let mut skel = base_skeleton();
        animate(&mut skel, 2, |_| (V3::zeros(), vec![Quat::identity(); 4]));
        let mut bad = rig.clone();
        bad.source_joint[2] = 9;
        let e = retarget(&bad, &skel, &RetargetOptions::default()).unwrap_err();
        assert!(e.to_string().contains("source joint 9"));
        skel.joint_positions[1][2].x = f64::NAN;
        assert!(retarget(&rig, &skel, &RetargetOptions::default()).is_err());
    }

    #[test]
    fn node_cooks() {
        let mut skel = base_skeleton();
        animate(&mut skel, 3, |t| {
            (
                V3::zeros(),
                vec![
                    Quat::identity(),
                    Quat::identity(),
                    rz(0.1 * t as f64),
                    Quat::identity(),
                ],
            )
        });
        let rig = rig_of(&skel, 1.0);
        let mut values = std::collections::BTreeMap::new();
        values.insert(
            "rig".to_string(),
            t4d_runtime::Value::encode(rig).unwrap().0,
        );
        values.insert(
            "skeleton".to_string(),
            t4d_runtime::Value::encode(skel).unwrap().0,
        );
        let ctx = CookCtx::standalone("retarget", Default::default());
        assert!(Retarget.cook(&ctx, &Inputs::from_values(values)).is_ok());
    }
}

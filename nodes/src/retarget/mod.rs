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
//!
//! The steps of [`retarget`]:
//!
//! 1. Check the inputs (`validate.rs`); the bone transforms are used when they are present and `bone_twist` is on.
//! 2. Relate the frames (`frame.rs`): the source→target rotation `A` ([`fit_frame`]), the size ratio `k`
//!    ([`size_ratio`]) and the rest similarity of the embedding ([`source_point`]).
//! 3. Global rotations of every rig joint in the source frame, Eq. 5 (`globals.rs`): swing + twist from the bone
//!    transforms, or swing only with transport; the root's from its bones or by Kabsch. Quaternion helpers
//!    ([`swing_between`], [`mean_rotation`], [`make_continuous`]) are in `rotation.rs`.
//! 4. Into the target frame (`A G A⁻¹`), followers resolved, local rotations `R_j = G_p⁻¹ G_j`, and the root
//!    translation (`root_motion`).
//! 5. Mode `rigid`: every bone moved by its source bone's rigid motion (`rigid.rs`).
//! 6. Temporal smoothing of the tracks (`smooth.rs`); quaternion signs made continuous.
//! 7. Pose the joints and skin the vertices of every frame (Eq. 6).

mod frame;
mod globals;
mod rigid;
mod rotation;
mod smooth;
mod validate;

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::geom;
use crate::types::{Animation, MotionSkeleton, Quat, Rig, V3};

pub use frame::{fit_frame, size_ratio, source_point};
pub use globals::{TRANSPORT_ANGLE, TWIST_RELAX};
pub use rotation::{make_continuous, mean_rotation, swing_between};

use frame::is_embedded;
use globals::{bone_globals, root_globals};
use rigid::rigid_tracks;
use smooth::{smooth_tracks, smooth_vectors};
use validate::validate;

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

/// Retarget the source motion onto the rig (module docs). Returns the animated rig.
pub fn retarget(
    rig: &Rig,
    skel: &MotionSkeleton,
    opts: &RetargetOptions,
) -> Result<Animation, NodeError> {
    // 1. Check the inputs.
    let use_bones = validate(rig, skel)? && opts.bone_twist;
    let rest = &skel.joint_positions[0];
    let order = geom::topological_joints(&rig.parents)
        .ok_or_else(|| NodeError::invalid("rig parents do not form a tree"))?;

    // 2. Relate the frames.
    let align = match opts.frame {
        FrameAlign::Fit => fit_frame(rig, rest),
        FrameAlign::Identity => Quat::identity(),
    };
    let ratio = size_ratio(rig, rest);
    let cx = Transfer {
        rig,
        skel,
        opts,
        use_bones,
        nf: skel.frames(),
        nj: rig.joints.len(),
        rest,
        order,
        align,
        ratio,
    };

    // 3. Global rotations in the source frame; 4. into the target frame, local rotations, root translation.
    let globals = cx.global_rotations();
    let mut local = cx.local_rotations(&globals);
    let mut root_translation = cx.root_translation();
    // 5. Mode `rigid`.
    let mut offsets: Vec<Vec<V3>> = Vec::new();
    if use_bones && opts.rigid {
        let (l, o, r) = cx.rigid_mode(&local, &root_translation);
        local = l;
        offsets = o;
        root_translation = r;
    }
    // 6. Temporal smoothing; quaternion signs made continuous.
    smooth_tracks(&mut local, &mut root_translation, opts.smooth);
    smooth_vectors(&mut offsets, opts.smooth);
    continuous_signs(&mut local, cx.nj);

    // 7. Pose and skin every frame.
    let posed: Vec<(Vec<V3>, Vec<V3>)> = (0..cx.nf)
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

/// What one [`retarget`] call relates: the rig, the source motion, the options, and the frames' relation
/// (step 2).
struct Transfer<'a> {
    rig: &'a Rig,
    skel: &'a MotionSkeleton,
    opts: &'a RetargetOptions,
    /// The bone transforms are used (present and `bone_twist`).
    use_bones: bool,
    nf: usize,
    nj: usize,
    /// The source rest pose (frame 0).
    rest: &'a [V3],
    /// Rig joints, parents first.
    order: Vec<usize>,
    /// The source→target rotation `A` and the size ratio `k`.
    align: Quat,
    ratio: f64,
}

impl Transfer<'_> {
    /// Source bone matching each rig joint: a→c, else the bone ending at c.
    fn find_bone(&self, a: usize, c: usize) -> Option<usize> {
        if !self.use_bones {
            return None;
        }
        let skel = self.skel;
        let exact = skel
            .bones
            .iter()
            .position(|b| b[0] as usize == a && b[1] as usize == c);
        exact.or_else(|| skel.bones.iter().position(|b| b[1] as usize == c))
    }

    /// The source bone of rig joint j's bone (parent → j).
    fn rig_bone(&self, j: usize) -> Option<usize> {
        let rig = self.rig;
        let c = rig.source_joint[j] as usize;
        let a = rig.source_joint[rig.parents[j]? as usize] as usize;
        self.find_bone(a, c)
    }

    /// Bone directions carried by the source bones (`rig_directions`): rig joint j's source-frame counterpart
    /// moved by its bone, its head's by the parent rig joint's bone.
    fn carried_directions(&self) -> Vec<Option<Vec<V3>>> {
        let (rig, skel, rest, nj, nf) = (self.rig, self.skel, self.rest, self.nj, self.nf);
        if !(self.use_bones && self.opts.rig_directions) {
            return vec![None; nj];
        }
        let counterpart: Vec<V3> = rig
            .joints
            .iter()
            .map(|x| source_point(rig, rest, &self.align, self.ratio, x))
            .collect();
        let moved = |b: usize, t: usize, x: &V3| -> V3 {
            let m = skel.bone_transforms[t][b] * skel.bone_transforms[0][b].inverse();
            (m * nalgebra::Point3::from(*x)).coords
        };
        (0..nj)
            .map(|j| {
                let p = rig.parents[j]? as usize;
                let b = self.rig_bone(j)?;
                let bp = self.rig_bone(p).unwrap_or(b);
                Some(
                    (0..nf)
                        .map(|t| moved(b, t, &counterpart[j]) - moved(bp, t, &counterpart[p]))
                        .collect(),
                )
            })
            .collect()
    }

    /// Step 3: global rotations per rig joint, in the source frame (None = follows parent), Eq. 5.
    fn global_rotations(&self) -> Vec<Option<Vec<Quat>>> {
        let (rig, skel) = (self.rig, self.skel);
        let eps = 1e-9 * geom::bbox_diagonal(self.rest).max(1e-300);
        let carried = self.carried_directions();
        (0..self.nj)
            .into_par_iter()
            .map(|j| {
                let c = rig.source_joint[j] as usize;
                match rig.parents[j] {
                    None => Some(root_globals(skel, c, self.use_bones)),
                    Some(_) if !is_embedded(rig, c) => None,
                    Some(p) => {
                        let a = rig.source_joint[p as usize] as usize;
                        bone_globals(
                            skel,
                            a,
                            c,
                            self.find_bone(a, c),
                            eps,
                            self.opts.joint_swing,
                            carried[j].as_deref(),
                        )
                    }
                }
            })
            .collect()
    }

    /// Step 4: into the target frame, resolve followers, then local rotations R_j = G_p⁻¹ G_j (per frame, per joint).
    fn local_rotations(&self, globals: &[Option<Vec<Quat>>]) -> Vec<Vec<Quat>> {
        let (rig, nj, nf, align) = (self.rig, self.nj, self.nf, self.align);
        let a_inv = align.inverse();
        let mut world: Vec<Vec<Quat>> = vec![Vec::new(); nj];
        for &j in &self.order {
            world[j] = match (&globals[j], rig.parents[j]) {
                (Some(g), _) => g.iter().map(|q| align * q * a_inv).collect(),
                (None, Some(p)) => world[p as usize].clone(),
                (None, None) => vec![Quat::identity(); nf],
            };
        }
        (0..nf)
            .map(|t| {
                (0..nj)
                    .map(|j| match rig.parents[j] {
                        None => world[j][t],
                        Some(p) => world[p as usize][t].inverse() * world[j][t],
                    })
                    .collect()
            })
            .collect()
    }

    /// Step 4: the root translation per frame (`root_motion`).
    fn root_translation(&self) -> Vec<V3> {
        let (rig, skel, rest, nf, align, ratio) = (
            self.rig, self.skel, self.rest, self.nf, self.align, self.ratio,
        );
        let order = &self.order;
        let root_src = order
            .first()
            .map(|&r| rig.source_joint[r] as usize)
            .unwrap_or(0);
        let root_bones: Vec<usize> = if self.use_bones && self.opts.root_from_bones {
            (0..skel.bones.len())
                .filter(|&b| skel.bones[b][0] as usize == root_src)
                .collect()
        } else {
            Vec::new()
        };
        if root_bones.is_empty() {
            (0..nf)
                .map(|t| align * ((skel.joint_positions[t][root_src] - rest[root_src]) * ratio))
                .collect()
        } else {
            // The rig root's counterpart in the source frame (inverse of the rest similarity fitted to the
            // embedded joints), moved by the mean rigid motion of the root's bones.
            let root_rig = order.first().copied().unwrap_or(0);
            let p = source_point(rig, rest, &align, ratio, &rig.joints[root_rig]);
            (0..nf)
                .map(|t| {
                    let moved = root_bones
                        .iter()
                        .map(|&b| {
                            let m =
                                skel.bone_transforms[t][b] * skel.bone_transforms[0][b].inverse();
                            (m * nalgebra::Point3::from(p)).coords
                        })
                        .sum::<V3>()
                        / root_bones.len() as f64;
                    align * ((moved - p) * ratio)
                })
                .collect()
        }
    }

    /// Step 5, mode `rigid`: every bone moved by its source bone's rigid motion; returns the local rotations, the
    /// joint offsets and the root translation.
    #[allow(clippy::type_complexity)]
    fn rigid_mode(
        &self,
        local: &[Vec<Quat>],
        root_translation: &[V3],
    ) -> (Vec<Vec<Quat>>, Vec<Vec<V3>>, Vec<V3>) {
        let rig = self.rig;
        let bone_of = |j: usize| -> Option<usize> {
            let c = rig.source_joint[j] as usize;
            match rig.parents[j] {
                None => None,
                Some(_) if !is_embedded(rig, c) => None,
                Some(p) => self.find_bone(rig.source_joint[p as usize] as usize, c),
            }
        };
        let bones: Vec<Option<usize>> = (0..self.nj).map(bone_of).collect();
        rigid_tracks(
            rig,
            self.skel,
            &bones,
            &self.order,
            (&self.align, self.ratio),
            (self.opts.rigid_blend, self.opts.rigid_tolerance),
            local,
            root_translation,
        )
    }
}

/// Step 6: quaternion signs made continuous over time, per joint (`q(t)·q(t−1) ≥ 0`).
fn continuous_signs(local: &mut [Vec<Quat>], nj: usize) {
    for j in 0..nj {
        let mut track: Vec<Quat> = local.iter().map(|f| f[j]).collect();
        make_continuous(&mut track);
        for (t, q) in track.into_iter().enumerate() {
            local[t][j] = q;
        }
    }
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
mod tests;

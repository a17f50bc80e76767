//! BVH motion files in the bone convention of [`Rig`](crate::types::Rig).
//!
//! One BVH joint `joint_<j>` per rig joint, placed at `head(j)`: OFFSET `head(j) − head(parent)`; the root has
//! OFFSET 0 and absolute position channels `head(root) + root_translation[t]` (the usual mocap layout, read the
//! same way by readers that add or replace the offset); a joint the animation moves (`joint_offsets`, Retarget's
//! `rigid` mode) also gets position channels, `OFFSET + joint_offsets[t][j]`; leaves get an End Site at `joints[j] − head(j)`. The
//! rotation channels of joint j are the Euler angles of `R_j(t)` (BVH composes
//! `M = T(offset) · R_a(α) · R_b(β) · R_c(γ)` for channels listed `a b c`, which is exactly
//! `W_j = W_p · T(head(j) − head(p)) · R_j`). Angles are unwrapped frame to frame. Frame time `1/fps`.
//!
//! From a [`MotionSkeleton`] alone (no rotations in it) the rotations are **swing-only**: the world rotation of
//! the bone p→j at frame t is the minimal rotation taking its rest direction `joints[j] − joints[p]` to its
//! frame-t direction; the root's is identity; they are made local down the tree. Twist about a bone is lost and
//! bone lengths keep their rest values.

use std::fmt::Write;

use nalgebra::{Matrix3, Rotation3};
use t4d_runtime::NodeError;

use crate::geom::{rig_head, topological_joints};
use crate::types::{Animation, MotionSkeleton, Quat, V3};

/// Euler channel order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EulerOrder {
    /// `Zrotation Xrotation Yrotation`: `R = Rz · Rx · Ry` (the common mocap order).
    Zxy,
    /// `Xrotation Yrotation Zrotation`: `R = Rx · Ry · Rz`.
    Xyz,
}

impl EulerOrder {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "ZXY" => Some(EulerOrder::Zxy),
            "XYZ" => Some(EulerOrder::Xyz),
            _ => None,
        }
    }
    fn channels(self) -> &'static str {
        match self {
            EulerOrder::Zxy => "Zrotation Xrotation Yrotation",
            EulerOrder::Xyz => "Xrotation Yrotation Zrotation",
        }
    }
}

/// Euler angles (radians, in channel order) of a rotation.
pub fn euler_angles(r: &Matrix3<f64>, order: EulerOrder) -> [f64; 3] {
    let m = |i: usize, j: usize| r[(i, j)];
    match order {
        EulerOrder::Zxy => {
            // R = Rz(z) Rx(x) Ry(y): m21 = sx, m20 = −cx sy, m22 = cx cy, m01 = −sz cx, m11 = cz cx.
            let x = m(2, 1).clamp(-1.0, 1.0).asin();
            if x.cos() > 1e-9 {
                [(-m(0, 1)).atan2(m(1, 1)), x, (-m(2, 0)).atan2(m(2, 2))]
            } else {
                [m(1, 0).atan2(m(0, 0)), x, 0.0]
            }
        }
        EulerOrder::Xyz => {
            // R = Rx(x) Ry(y) Rz(z): m02 = sy, m01 = −cy sz, m00 = cy cz, m12 = −sx cy, m22 = cx cy.
            let y = m(0, 2).clamp(-1.0, 1.0).asin();
            if y.cos() > 1e-9 {
                [(-m(1, 2)).atan2(m(2, 2)), y, (-m(0, 1)).atan2(m(0, 0))]
            } else {
                [m(2, 1).atan2(m(1, 1)), y, 0.0]
            }
        }
    }
}

/// The rotation matrix of Euler angles (radians, channel order).
pub fn euler_matrix(a: [f64; 3], order: EulerOrder) -> Matrix3<f64> {
    let rx = |t: f64| Rotation3::from_axis_angle(&V3::x_axis(), t).into_inner();
    let ry = |t: f64| Rotation3::from_axis_angle(&V3::y_axis(), t).into_inner();
    let rz = |t: f64| Rotation3::from_axis_angle(&V3::z_axis(), t).into_inner();
    match order {
        EulerOrder::Zxy => rz(a[0]) * rx(a[1]) * ry(a[2]),
        EulerOrder::Xyz => rx(a[0]) * ry(a[1]) * rz(a[2]),
    }
}

/// Move `a` by a multiple of 2π to be closest to `prev`.
fn unwrap(a: f64, prev: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    a + tau * ((prev - a) / tau).round()
}

/// A joint tree with per-frame local rotations and root positions: what a BVH file holds.
pub struct BvhMotion<'a> {
    /// Rest positions of the joints (bone convention: joint j's BVH node sits at head(j)).
    pub joints: &'a [V3],
    pub parents: &'a [Option<u32>],
    /// `rotations[t][j]` = `R_j(t)`.
    pub rotations: Vec<Vec<Quat>>,
    /// Absolute root position per frame (`head(root) + root_translation[t]`).
    pub root_position: Vec<V3>,
    /// `offsets[t][j]`: translation added to joint j's OFFSET at frame t (empty = none). Joints with a non-zero
    /// offset in some frame get position channels `OFFSET + offsets[t][j]` (Retarget's `rigid` mode).
    pub offsets: Vec<Vec<V3>>,
    pub fps: f64,
}

/// BVH text of a motion.
pub fn bvh_text(m: &BvhMotion, order: EulerOrder) -> Result<String, NodeError> {
    let root = check_motion(m)?;
    let n = m.joints.len();
    let moved: Vec<bool> = (0..n)
        .map(|j| m.parents[j].is_some() && m.offsets.iter().any(|f| f[j] != V3::zeros()))
        .collect();
    let heads: Vec<V3> = (0..n).map(|j| rig_head(m.joints, m.parents, j)).collect();
    let mut s = String::from("HIERARCHY\n");
    let order_out = write_hierarchy(&mut s, m, order, &heads, &moved, root);
    write_motion(&mut s, m, order, &heads, &moved, &order_out);
    Ok(s)
}

/// Check that a motion is a single-rooted joint tree with at least one frame, a valid frame rate and rotations,
/// positions and offsets for every joint and frame; returns the root.
fn check_motion(m: &BvhMotion) -> Result<usize, NodeError> {
    let n = m.joints.len();
    if n == 0 || m.parents.len() != n {
        return Err(NodeError::invalid(format!(
            "BVH needs a joint tree ({} joints, {} parents)",
            n,
            m.parents.len()
        )));
    }
    let roots: Vec<usize> = (0..n).filter(|&j| m.parents[j].is_none()).collect();
    if roots.len() != 1 || topological_joints(m.parents).is_none() {
        return Err(NodeError::invalid(format!(
            "BVH needs a single-rooted joint tree (found {} roots)",
            roots.len()
        )));
    }
    let frames = m.rotations.len();
    if frames == 0 {
        return Err(NodeError::invalid("BVH needs at least one frame"));
    }
    if !(m.fps.is_finite() && m.fps > 0.0) {
        return Err(NodeError::invalid(format!(
            "invalid frame rate {} for BVH",
            m.fps
        )));
    }
    if m.rotations.iter().any(|r| r.len() != n) || m.root_position.len() != frames {
        return Err(NodeError::invalid(
            "BVH rotations/positions do not match the joints and frames",
        ));
    }
    if !m.offsets.is_empty()
        && (m.offsets.len() != frames || m.offsets.iter().any(|o| o.len() != n))
    {
        return Err(NodeError::invalid(
            "BVH joint offsets do not match the joints and frames",
        ));
    }
    Ok(roots[0])
}

/// Write the HIERARCHY section (an iterative DFS from `root`); returns the joints in the channel order of the
/// MOTION lines. Writing to a `String` cannot fail, hence the ignored `writeln!` results.
fn write_hierarchy(
    s: &mut String,
    m: &BvhMotion,
    order: EulerOrder,
    heads: &[V3],
    moved: &[bool],
    root: usize,
) -> Vec<usize> {
    let n = m.joints.len();
    let mut children = vec![Vec::new(); n];
    for (j, p) in m.parents.iter().enumerate() {
        if let Some(p) = p {
            children[*p as usize].push(j);
        }
    }
    let mut order_out = Vec::with_capacity(n);
    enum Step {
        Open(usize, usize),
        Close(usize),
    }
    let mut stack = vec![Step::Open(root, 0)];
    while let Some(step) = stack.pop() {
        match step {
            Step::Open(j, depth) => {
                let ind = "  ".repeat(depth);
                let off = match m.parents[j] {
                    None => V3::zeros(),
                    Some(p) => heads[j] - heads[p as usize],
                };
                let kw = if m.parents[j].is_none() {
                    "ROOT"
                } else {
                    "JOINT"
                };
                let _ = writeln!(s, "{ind}{kw} joint_{j}\n{ind}{{");
                let _ = writeln!(s, "{ind}  OFFSET {:.6} {:.6} {:.6}", off.x, off.y, off.z);
                if m.parents[j].is_none() || moved[j] {
                    let _ = writeln!(
                        s,
                        "{ind}  CHANNELS 6 Xposition Yposition Zposition {}",
                        order.channels()
                    );
                } else {
                    let _ = writeln!(s, "{ind}  CHANNELS 3 {}", order.channels());
                }
                order_out.push(j);
                stack.push(Step::Close(depth));
                if children[j].is_empty() {
                    let e = m.joints[j] - heads[j];
                    let _ = writeln!(
                        s,
                        "{ind}  End Site\n{ind}  {{\n{ind}    OFFSET {:.6} {:.6} {:.6}\n{ind}  }}",
                        e.x, e.y, e.z
                    );
                }
                for &c in children[j].iter().rev() {
                    stack.push(Step::Open(c, depth + 1));
                }
            }
            Step::Close(depth) => {
                let _ = writeln!(s, "{}}}", "  ".repeat(depth));
            }
        }
    }
    order_out
}

/// Write the MOTION section: per frame the root position, then per joint in `order_out` its position channels
/// (moved joints) and its Euler angles in degrees, unwrapped frame to frame. Writing to a `String` cannot fail.
fn write_motion(
    s: &mut String,
    m: &BvhMotion,
    order: EulerOrder,
    heads: &[V3],
    moved: &[bool],
    order_out: &[usize],
) {
    let n = m.joints.len();
    let frames = m.rotations.len();
    let _ = writeln!(
        s,
        "MOTION\nFrames: {frames}\nFrame Time: {:.8}",
        1.0 / m.fps
    );
    let mut prev: Vec<[f64; 3]> = vec![[0.0; 3]; n];
    for t in 0..frames {
        let mut line = Vec::with_capacity(3 + 3 * n);
        let p = m.root_position[t];
        line.extend([p.x, p.y, p.z]);
        for &j in order_out {
            if moved[j] {
                let p = heads[j] - heads[m.parents[j].map_or(j, |p| p as usize)] + m.offsets[t][j];
                line.extend([p.x, p.y, p.z]);
            }
            let r = m.rotations[t][j].to_rotation_matrix().into_inner();
            let raw = euler_angles(&r, order);
            let a: [f64; 3] = std::array::from_fn(|k| unwrap(raw[k], prev[j][k]));
            prev[j] = a;
            line.extend(a.map(f64::to_degrees));
        }
        let txt: Vec<String> = line.iter().map(|x| format!("{x:.6}")).collect();
        let _ = writeln!(s, "{}", txt.join(" "));
    }
}

/// BVH of an [`Animation`] (exact in the bone convention).
pub fn bvh_from_animation(anim: &Animation, order: EulerOrder) -> Result<String, NodeError> {
    super::glb::validate_animation(anim)?;
    let rig = &anim.rig;
    let root = rig.parents.iter().position(|p| p.is_none()).unwrap_or(0);
    let root_position = (0..anim.local_rotations.len())
        .map(|t| rig.joints[root] + anim.root_translation.get(t).copied().unwrap_or_default())
        .collect();
    bvh_text(
        &BvhMotion {
            joints: &rig.joints,
            parents: &rig.parents,
            rotations: anim.local_rotations.clone(),
            root_position,
            offsets: anim.joint_offsets.clone(),
            fps: anim.fps,
        },
        order,
    )
}

/// Swing-only local rotations of a [`MotionSkeleton`] (see the module doc), `[t][j]`.
pub fn skeleton_swing_rotations(sk: &MotionSkeleton) -> Result<Vec<Vec<Quat>>, NodeError> {
    let n = sk.joints.len();
    if sk.parents.len() != n {
        return Err(NodeError::invalid(format!(
            "skeleton has {} parents for {n} joints",
            sk.parents.len()
        )));
    }
    let order = topological_joints(&sk.parents).ok_or_else(|| {
        NodeError::invalid("skeleton parents do not form a tree (cycle or bad index)")
    })?;
    sk.joint_positions
        .iter()
        .enumerate()
        .map(|(t, jp)| {
            if jp.len() != n {
                return Err(NodeError::invalid(format!(
                    "skeleton frame {t} has {} joint positions for {n} joints",
                    jp.len()
                )));
            }
            if jp.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
                return Err(NodeError::invalid(format!(
                    "skeleton frame {t} has non-finite joint positions"
                )));
            }
            let mut world = vec![Quat::identity(); n];
            let mut local = vec![Quat::identity(); n];
            for &j in &order {
                let Some(p) = sk.parents[j] else {
                    continue;
                };
                let p = p as usize;
                let rest = sk.joints[j] - sk.joints[p];
                let now = jp[j] - jp[p];
                world[j] = if rest.norm() > 0.0 && now.norm() > 0.0 {
                    Quat::rotation_between(&rest, &now).unwrap_or_else(|| {
                        // Opposite directions: a half turn about any axis perpendicular to the bone.
                        let axis = rest.cross(&V3::x());
                        let axis = if axis.norm() > 1e-9 * rest.norm() {
                            axis
                        } else {
                            rest.cross(&V3::y())
                        };
                        Quat::from_axis_angle(
                            &nalgebra::Unit::new_normalize(axis),
                            std::f64::consts::PI,
                        )
                    })
                } else {
                    Quat::identity()
                };
                // The parent rig joint of j (bone pp→p) carries world[p]; the root carries identity.
                local[j] = world[p].inverse() * world[j];
            }
            Ok(local)
        })
        .collect()
}

/// BVH of a [`MotionSkeleton`] (swing-only rotations, see the module doc).
pub fn bvh_from_skeleton(sk: &MotionSkeleton, order: EulerOrder) -> Result<String, NodeError> {
    let rotations = skeleton_swing_rotations(sk)?;
    let root = sk
        .root()
        .ok_or_else(|| NodeError::invalid("skeleton has no root joint"))?;
    let root_position = sk.joint_positions.iter().map(|jp| jp[root]).collect();
    bvh_text(
        &BvhMotion {
            joints: &sk.joints,
            parents: &sk.parents,
            rotations,
            root_position,
            offsets: Vec::new(),
            fps: sk.fps,
        },
        order,
    )
}

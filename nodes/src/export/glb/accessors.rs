//! The binary chunk of the glb: buffer views and accessors of the mesh (skinned by the vertex influences), of
//! the skin and of the animation `capture`.

use std::collections::BTreeMap;

use gltf_json as json;
use json::accessor::{ComponentType as C, Type as Ty};
use json::buffer::Target;
use json::validation::{Checked::Valid, USize64};

use t4d_runtime::NodeError;

use super::{armature, joint_node};
use crate::geom::vertex_normals;
use crate::types::{Animation, Quat, V3};

/// Collects the binary chunk: buffer views (4-byte aligned) and accessors.
pub(super) struct Bin {
    pub(super) data: Vec<u8>,
    pub(super) views: Vec<json::buffer::View>,
    pub(super) accessors: Vec<json::Accessor>,
}

impl Bin {
    pub(super) fn view(
        &mut self,
        bytes: &[u8],
        target: Option<json::buffer::Target>,
    ) -> json::Index<json::buffer::View> {
        while self.data.len() & 3 != 0 {
            self.data.push(0);
        }
        let offset = self.data.len();
        self.data.extend_from_slice(bytes);
        self.views.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64::from(bytes.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            name: None,
            target: target.map(Valid),
            extensions: None,
            extras: Default::default(),
        });
        json::Index::new(self.views.len() as u32 - 1)
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn accessor(
        &mut self,
        bytes: &[u8],
        target: Option<json::buffer::Target>,
        count: usize,
        component: json::accessor::ComponentType,
        ty: json::accessor::Type,
        min_max: Option<(Vec<f32>, Vec<f32>)>,
        name: &str,
    ) -> json::Index<json::Accessor> {
        let view = self.view(bytes, target);
        let (min, max) = match min_max {
            Some((lo, hi)) => (Some(json::Value::from(lo)), Some(json::Value::from(hi))),
            None => (None, None),
        };
        self.accessors.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64::from(count),
            component_type: Valid(json::accessor::GenericComponentType(component)),
            extensions: None,
            extras: Default::default(),
            type_: Valid(ty),
            min,
            max,
            name: Some(name.to_string()),
            normalized: false,
            sparse: None,
        });
        json::Index::new(self.accessors.len() as u32 - 1)
    }
}

pub(super) fn f32_bytes(v: impl IntoIterator<Item = f32>) -> Vec<u8> {
    v.into_iter().flat_map(f32::to_le_bytes).collect()
}

pub(super) fn v3f(v: &V3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

pub(super) fn min_max3(points: impl Iterator<Item = [f32; 3]>) -> (Vec<f32>, Vec<f32>) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points {
        lo = std::array::from_fn(|k| lo[k].min(p[k]));
        hi = std::array::from_fn(|k| hi[k].max(p[k]));
    }
    (lo.to_vec(), hi.to_vec())
}

/// Per vertex: up to 4 (joint, weight) pairs, weights normalised in f32 so that they sum to 1 there.
/// Vertices with no weights get the static joint `static_joint` (returned flag says whether it is used).
pub(super) fn vertex_influences(
    anim: &Animation,
    static_joint: u32,
) -> (Vec<[(u32, f32); 4]>, bool) {
    let nv = anim.rig.mesh.positions.len();
    let mut used_static = false;
    let out = (0..nv)
        .map(|v| {
            let mut ws: Vec<(u32, f64)> = anim
                .rig
                .weights
                .get(v)
                .map(|w| w.iter().copied().filter(|&(_, w)| w > 0.0).collect())
                .unwrap_or_default();
            ws.sort_by(|a, b| b.1.total_cmp(&a.1));
            ws.truncate(4);
            let total: f64 = ws.iter().map(|w| w.1).sum();
            let mut slots = [(0u32, 0f32); 4];
            if ws.is_empty() || total <= 0.0 {
                used_static = true;
                slots[0] = (static_joint, 1.0);
                return slots;
            }
            for (k, &(j, w)) in ws.iter().enumerate() {
                slots[k] = (j, (w / total) as f32);
            }
            // Put the f32 rounding residue on the largest weight so the sum is 1 in f32.
            let s: f32 = slots.iter().map(|s| s.1).sum();
            slots[0].1 += 1.0 - s;
            slots
        })
        .collect();
    (out, used_static)
}

/// The mesh of the layout: the accessors of its attributes (POSITION, NORMAL, JOINTS_0, WEIGHTS_0) and of its
/// indices, none when the rig has no vertices.
pub(super) type MeshAccessors = (
    BTreeMap<json::validation::Checked<json::mesh::Semantic>, json::Index<json::Accessor>>,
    Option<json::Index<json::Accessor>>,
);

/// The mesh's accessors (see [`MeshAccessors`]), skinned by the vertex influences `infl`.
pub(super) fn mesh_accessors(
    bin: &mut Bin,
    anim: &Animation,
    infl: &[[(u32, f32); 4]],
    used_static: bool,
) -> Result<MeshAccessors, NodeError> {
    let rig = &anim.rig;
    let n = rig.joints.len();
    let nv = rig.mesh.positions.len();
    let mut attributes = BTreeMap::new();
    let mut indices = None;
    if nv > 0 {
        let pos: Vec<[f32; 3]> = rig.mesh.positions.iter().map(v3f).collect();
        let mm = min_max3(pos.iter().copied());
        let a = bin.accessor(
            &f32_bytes(pos.iter().flatten().copied()),
            Some(Target::ArrayBuffer),
            nv,
            C::F32,
            Ty::Vec3,
            Some(mm),
            "POSITION",
        );
        attributes.insert(Valid(json::mesh::Semantic::Positions), a);

        let a = bin.accessor(
            &f32_bytes(unit_normals(anim)),
            Some(Target::ArrayBuffer),
            nv,
            C::F32,
            Ty::Vec3,
            None,
            "NORMAL",
        );
        attributes.insert(Valid(json::mesh::Semantic::Normals), a);

        let (jbytes, jtype) = joint_index_bytes(infl, n + usize::from(used_static))?;
        let a = bin.accessor(
            &jbytes,
            Some(Target::ArrayBuffer),
            nv,
            jtype,
            Ty::Vec4,
            None,
            "JOINTS_0",
        );
        attributes.insert(Valid(json::mesh::Semantic::Joints(0)), a);
        let a = bin.accessor(
            &f32_bytes(infl.iter().flat_map(|s| s.map(|(_, w)| w))),
            Some(Target::ArrayBuffer),
            nv,
            C::F32,
            Ty::Vec4,
            None,
            "WEIGHTS_0",
        );
        attributes.insert(Valid(json::mesh::Semantic::Weights(0)), a);

        if !rig.mesh.triangles.is_empty() {
            let idx: Vec<u8> = rig
                .mesh
                .triangles
                .iter()
                .flatten()
                .flat_map(|i| i.to_le_bytes())
                .collect();
            indices = Some(bin.accessor(
                &idx,
                Some(Target::ElementArrayBuffer),
                rig.mesh.triangles.len() * 3,
                C::U32,
                Ty::Scalar,
                None,
                "indices",
            ));
        }
    }
    Ok((attributes, indices))
}

/// The NORMAL attribute: the mesh's normals (or its vertex normals) normalised in f32, `(0, 1, 0)` where that
/// is not possible.
pub(super) fn unit_normals(anim: &Animation) -> Vec<f32> {
    let rig = &anim.rig;
    let normals = if rig.mesh.normals.len() == rig.mesh.positions.len() {
        rig.mesh.normals.clone()
    } else {
        vertex_normals(&rig.mesh)
    };
    normals
        .iter()
        .flat_map(|v| {
            let f = [v.x as f32, v.y as f32, v.z as f32];
            let l = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
            if l.is_finite() && l > 1e-12 {
                [f[0] / l, f[1] / l, f[2] / l]
            } else {
                [0.0, 1.0, 0.0]
            }
        })
        .collect()
}

/// The JOINTS_0 attribute for a skin of `skin_joints` joints: u8 indices up to 256 joints, u16 up to 65536.
pub(super) fn joint_index_bytes(
    infl: &[[(u32, f32); 4]],
    skin_joints: usize,
) -> Result<(Vec<u8>, C), NodeError> {
    if skin_joints <= 256 {
        Ok((
            infl.iter().flat_map(|s| s.map(|(j, _)| j as u8)).collect(),
            C::U8,
        ))
    } else if skin_joints <= 65536 {
        Ok((
            infl.iter()
                .flat_map(|s| s.map(|(j, _)| j as u16))
                .flat_map(u16::to_le_bytes)
                .collect(),
            C::U16,
        ))
    } else {
        Err(NodeError::invalid(format!(
            "{skin_joints} joints exceed glTF's 65536-joint limit"
        )))
    }
}

/// The skin: its inverse bind matrices `T(−head(j))` (identity for the armature when it is the static joint)
/// and its joint nodes.
pub(super) fn skin_accessor(
    bin: &mut Bin,
    heads: &[V3],
    used_static: bool,
) -> (json::Index<json::Accessor>, Vec<json::Index<json::Node>>) {
    let n = heads.len();
    let mut ibm: Vec<f32> = Vec::with_capacity((n + 1) * 16);
    for h in heads {
        ibm.extend_from_slice(&[
            1.0,
            0.0,
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
            -h.x as f32,
            -h.y as f32,
            -h.z as f32,
            1.0,
        ]);
    }
    let mut skin_joints: Vec<json::Index<json::Node>> = (0..n).map(joint_node).collect();
    if used_static {
        ibm.extend_from_slice(&[
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ]);
        skin_joints.push(armature());
    }
    let ibm_acc = bin.accessor(
        &f32_bytes(ibm),
        None,
        skin_joints.len(),
        C::F32,
        Ty::Mat4,
        None,
        "inverseBindMatrices",
    );
    (ibm_acc, skin_joints)
}

/// The animation `capture` (none without frames): the key times, a rotation channel per joint and the
/// translation channels of the roots and of the joints the animation moves.
pub(super) fn animation_accessors(
    bin: &mut Bin,
    anim: &Animation,
    heads: &[V3],
) -> Result<Vec<json::Animation>, NodeError> {
    let rig = &anim.rig;
    let n = heads.len();
    let frames = anim.local_rotations.len();
    let mut animations = Vec::new();
    if frames > 0 {
        let times: Vec<f32> = (0..frames).map(|t| (t as f64 / anim.fps) as f32).collect();
        if times.windows(2).any(|w| w[1] <= w[0]) {
            return Err(NodeError::invalid(format!(
                "frame rate {} gives key times that are not increasing in f32",
                anim.fps
            )));
        }
        let input = bin.accessor(
            &f32_bytes(times.iter().copied()),
            None,
            frames,
            C::F32,
            Ty::Scalar,
            Some((vec![times[0]], vec![times[frames - 1]])),
            "time",
        );
        let mut samplers = Vec::new();
        let mut channels = Vec::new();
        let mut add = |samplers: &mut Vec<json::animation::Sampler>,
                       out: json::Index<json::Accessor>,
                       node: json::Index<json::Node>,
                       path: json::animation::Property| {
            samplers.push(json::animation::Sampler {
                extensions: None,
                extras: Default::default(),
                input,
                interpolation: Valid(json::animation::Interpolation::Linear),
                output: out,
            });
            channels.push(json::animation::Channel {
                sampler: json::Index::new(samplers.len() as u32 - 1),
                target: json::animation::Target {
                    extensions: None,
                    extras: Default::default(),
                    node,
                    path: Valid(path),
                },
                extensions: None,
                extras: Default::default(),
            });
        };
        for j in 0..n {
            let out = bin.accessor(
                &f32_bytes(rotation_keys(anim, j)),
                None,
                frames,
                C::F32,
                Ty::Vec4,
                None,
                &format!("rotation_{j}"),
            );
            add(
                &mut samplers,
                out,
                joint_node(j),
                json::animation::Property::Rotation,
            );
        }
        // Translation channels: the roots (rest head + root translation) and the joints the animation moves
        // (Retarget's `rigid` mode: rest offset from the parent + offset(t)).
        let moved = |j: usize| anim.joint_offsets.iter().any(|f| f[j] != V3::zeros());
        for j in (0..n).filter(|&j| rig.parents[j].is_none() || moved(j)) {
            let tr: Vec<f32> = (0..frames)
                .flat_map(|t| match rig.parents[j] {
                    None => {
                        let d = anim.root_translation.get(t).copied().unwrap_or_default();
                        v3f(&(heads[j] + d))
                    }
                    Some(p) => v3f(&(heads[j] - heads[p as usize] + anim.joint_offsets[t][j])),
                })
                .collect();
            let out = bin.accessor(
                &f32_bytes(tr),
                None,
                frames,
                C::F32,
                Ty::Vec3,
                None,
                &format!("translation_{j}"),
            );
            add(
                &mut samplers,
                out,
                joint_node(j),
                json::animation::Property::Translation,
            );
        }
        animations.push(json::Animation {
            extensions: None,
            extras: Default::default(),
            channels,
            name: Some("capture".into()),
            samplers,
        });
    }
    Ok(animations)
}

/// The rotation keys of joint `j`, (x, y, z, w) normalised in f32, consecutive keys in one hemisphere so that
/// slerp between them takes the short way.
pub(super) fn rotation_keys(anim: &Animation, j: usize) -> Vec<f32> {
    let frames = anim.local_rotations.len();
    let mut prev: Option<Quat> = None;
    let mut q4 = Vec::with_capacity(frames * 4);
    for t in 0..frames {
        let mut q = anim.local_rotations[t][j];
        if let Some(p) = prev {
            if p.coords.dot(&q.coords) < 0.0 {
                q = Quat::new_unchecked(-q.into_inner());
            }
        }
        prev = Some(q);
        let c = q.coords; // (x, y, z, w)
        let f = [c[0] as f32, c[1] as f32, c[2] as f32, c[3] as f32];
        let l = f.iter().map(|x| x * x).sum::<f32>().sqrt();
        q4.extend(f.iter().map(|x| x / l));
    }
    q4
}

//! glTF 2.0 binary (`.glb`) of a rigged, animated mesh, in the bone convention documented on
//! [`Rig`](crate::types::Rig).
//!
//! Layout of the document:
//! - node 0: the mesh (skinned, untransformed, a scene root as the spec recommends for skinned meshes);
//! - node 1: `Armature`, an identity-transform parent of the root joint(s) and the skin's `skeleton`; it is also
//!   the skin's last joint when some vertex has no weights (such vertices stay put, like in
//!   [`pose_rig`](crate::geom::pose_rig));
//! - node 2 + j: rig joint `j` (`joint_<j>`), at `head(j)`: translation `head(j) − head(p)` (the root: `head(root)`),
//!   rest rotation identity, inverse bind matrix `T(−head(j))`.
//!
//! One animation `capture`: per joint a LINEAR rotation channel `R_j(t)`, per root a LINEAR translation channel
//! `head(root) + root_translation[t]`, and, when the animation moves joints (`joint_offsets`, Retarget's
//! `rigid` mode), per such non-root joint a LINEAR translation channel `head(j) − head(p) + joint_offsets[t][j]`;
//! keyframes at `t / fps`. Evaluated the glTF way
//! (`Σ_j w_j · G_j(t) · IBM_j · v`), frame t reproduces the convention's LBS exactly (up to f32 rounding):
//! `G_j(t) = W_j(t)` and `IBM_j = T(−head(j))`.

mod accessors;
mod validate;

use gltf_json as json;
use json::validation::{Checked::Valid, USize64};
use t4d_runtime::NodeError;

use crate::geom::rig_head;
use crate::types::{Animation, V3};
use accessors::{animation_accessors, mesh_accessors, skin_accessor, v3f, vertex_influences, Bin};
pub use validate::validate_animation;

/// The glb bytes of an animated rig (see the module doc for the layout).
pub fn glb_bytes(anim: &Animation) -> Result<Vec<u8>, NodeError> {
    validate_animation(anim)?;
    let rig = &anim.rig;
    let n = rig.joints.len();
    let nv = rig.mesh.positions.len();
    let heads: Vec<V3> = (0..n)
        .map(|j| rig_head(&rig.joints, &rig.parents, j))
        .collect();
    let mut bin = Bin {
        data: Vec::new(),
        views: Vec::new(),
        accessors: Vec::new(),
    };
    let static_joint = n as u32; // the armature node, used only when some vertex has no weights
    let (infl, used_static) = vertex_influences(anim, static_joint);
    let (attributes, indices) = mesh_accessors(&mut bin, anim, &infl, used_static)?;
    let (ibm_acc, skin_joints) = skin_accessor(&mut bin, &heads, used_static);
    let nodes = scene_nodes(anim, &heads);
    let animations = animation_accessors(&mut bin, anim, &heads)?;

    while bin.data.len() & 3 != 0 {
        bin.data.push(0);
    }
    let root = json::Root {
        accessors: bin.accessors,
        animations,
        asset: json::Asset {
            generator: Some("t4d Export".into()),
            ..Default::default()
        },
        buffers: vec![json::Buffer {
            byte_length: USize64::from(bin.data.len()),
            name: None,
            uri: None,
            extensions: None,
            extras: Default::default(),
        }],
        buffer_views: bin.views,
        meshes: if nv > 0 {
            vec![json::Mesh {
                extensions: None,
                extras: Default::default(),
                name: Some("mesh".into()),
                primitives: vec![json::mesh::Primitive {
                    attributes,
                    extensions: None,
                    extras: Default::default(),
                    indices,
                    material: None,
                    mode: Valid(json::mesh::Mode::Triangles),
                    targets: None,
                }],
                weights: None,
            }]
        } else {
            vec![]
        },
        nodes,
        scene: Some(json::Index::new(0)),
        scenes: vec![json::Scene {
            extensions: None,
            extras: Default::default(),
            name: Some("scene".into()),
            nodes: vec![json::Index::new(0), armature()],
        }],
        skins: if nv > 0 {
            vec![json::Skin {
                extensions: None,
                extras: Default::default(),
                inverse_bind_matrices: Some(ibm_acc),
                joints: skin_joints,
                name: Some("rig".into()),
                skeleton: Some(armature()),
            }]
        } else {
            vec![]
        },
        ..Default::default()
    };
    let json_bytes = json::serialize::to_vec(&root)
        .map_err(|e| NodeError::Other(format!("glTF JSON serialisation failed: {e}")))?;
    Ok(glb_container(&json_bytes, &bin.data))
}

/// Node 1 of the layout: the armature.
pub(super) fn armature() -> json::Index<json::Node> {
    json::Index::<json::Node>::new(1)
}

/// Node of rig joint `j` (node 2 + j of the layout).
pub(super) fn joint_node(j: usize) -> json::Index<json::Node> {
    json::Index::<json::Node>::new(2 + j as u32)
}

/// The nodes of the layout: the mesh, the armature (parent of the roots) and one node per joint at its rest
/// offset from its parent.
fn scene_nodes(anim: &Animation, heads: &[V3]) -> Vec<json::Node> {
    let rig = &anim.rig;
    let n = heads.len();
    let nv = rig.mesh.positions.len();
    let mut children: Vec<Vec<json::Index<json::Node>>> = vec![Vec::new(); n];
    let mut roots = Vec::new();
    for (j, p) in rig.parents.iter().enumerate() {
        match p {
            Some(p) => children[*p as usize].push(joint_node(j)),
            None => roots.push(joint_node(j)),
        }
    }
    let mut nodes = vec![
        json::Node {
            mesh: (nv > 0).then(|| json::Index::new(0)),
            skin: (nv > 0).then(|| json::Index::new(0)),
            name: Some("mesh".into()),
            ..Default::default()
        },
        json::Node {
            children: Some(roots),
            name: Some("Armature".into()),
            ..Default::default()
        },
    ];
    for j in 0..n {
        let t = match rig.parents[j] {
            Some(p) => heads[j] - heads[p as usize],
            None => heads[j],
        };
        let ch = std::mem::take(&mut children[j]);
        nodes.push(json::Node {
            children: (!ch.is_empty()).then_some(ch),
            name: Some(format!("joint_{j}")),
            translation: (t != V3::zeros()).then(|| v3f(&t)),
            ..Default::default()
        });
    }
    nodes
}

/// Wrap a JSON chunk and a BIN chunk into a GLB container (both chunks padded to 4 bytes).
pub fn glb_container(json_bytes: &[u8], bin: &[u8]) -> Vec<u8> {
    let pad = |n: usize| (4 - n % 4) % 4;
    let jl = json_bytes.len() + pad(json_bytes.len());
    let bl = bin.len() + pad(bin.len());
    let total = 12 + 8 + jl + if bl > 0 { 8 + bl } else { 0 };
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(jl as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(json_bytes);
    out.extend(std::iter::repeat_n(b' ', jl - json_bytes.len()));
    if bl > 0 {
        out.extend_from_slice(&(bl as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(bin);
        out.extend(std::iter::repeat_n(0u8, bl - bin.len()));
    }
    out
}

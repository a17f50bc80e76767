//! Reading skinned glTF: a direct glTF-way skinning evaluator ([`evaluate_gltf_skin`]) and the converter of a
//! glTF skin + clip into our bone convention ([`rig_from_gltf_skin`]).
//!
//! Conversion (bone convention on [`Rig`](crate::types::Rig)): the rig's joints are the world bind positions
//! `b_p = IBM_p⁻¹·0` of the skin's joints (mesh space, so the mesh keeps its raw POSITIONs); parents come from the
//! node hierarchy (nearest ancestor that is a skin joint). Every glTF joint `p` with children `c` becomes the head
//! of rig bones `p→c` (rig joint at `b_c` whose parent is the rig joint ending at `p`); the top glTF joint becomes
//! the rig root at its own position, after dropping a leading chain of unweighted single-child joints (Fox's
//! `_rootJoint → b_Root_00`, above a hip whose translation is animated: the hip becomes the root, so its moving
//! offset is the root translation instead of an unrepresentable bone stretch); a glTF leaf gets a virtual rig leaf at `b_p + ½(b_p − b_parent)`. Weights to
//! glTF joint `p` go to one rig joint whose head is `b_p` (the first bone leaving `p`, the virtual leaf, or the
//! root). Motion: `M_p(t) = G_p(t)·IBM_p`; the world rotation of every rig joint with head `b_p` is the nearest
//! rotation to the linear part of `M_p(t)` ("`p`'s world rotation at t relative to bind"), `R_j(t)` is it made local
//! to the parent rig joint, and the root translation is `M_r(t)·b_r − b_r`. This is exact when the glTF joints keep
//! their bind-pose offsets to their parents (only rotations animated below the root, no scale), as in Fox.

mod clip;
mod convert;

use std::path::Path;

use nalgebra::{Matrix4, Point3};
use t4d_runtime::NodeError;

use crate::geom::{bbox_diagonal, pose_rig, vertex_normals};
use crate::load_animated_mesh::gltf_scene;
use crate::types::{Animation, Mesh, Rig, V3};
use clip::{node_world_matrices, read_clip};
use convert::{
    bind_positions, rig_joints, rig_root, rig_weights, sample_motion, sample_times, skin_children,
    skin_parents, SkinJoints,
};

/// A parsed glTF document with its buffers.
pub struct GltfData {
    pub document: gltf::Document,
    pub buffers: Vec<gltf::buffer::Data>,
}

/// Parse glTF/glb bytes; external buffers are resolved inside `base` only (see
/// [`gltf_scene::import_buffers`](crate::load_animated_mesh::gltf_scene::import_buffers)).
pub fn parse_gltf(bytes: &[u8], base: Option<&Path>, what: &str) -> Result<GltfData, NodeError> {
    let g = gltf::Gltf::from_slice(bytes)
        .map_err(|e| NodeError::invalid(format!("{what}: not a valid glTF file: {e}")))?;
    let mut files = Vec::new();
    let buffers = gltf_scene::import_buffers(&g.document, base, g.blob, &mut files)
        .map_err(|e| NodeError::invalid(format!("{what}: cannot load glTF buffers: {e}")))?;
    Ok(GltfData {
        document: g.document,
        buffers,
    })
}

/// Read and parse a glTF/glb file.
pub fn load_gltf(path: &Path) -> Result<GltfData, NodeError> {
    let bytes = crate::load_mesh::read_regular_file(path)?;
    parse_gltf(&bytes, path.parent(), &path.display().to_string())
}

/// The first node that has both a mesh and a skin.
fn skinned_node(doc: &gltf::Document) -> Option<gltf::Node<'_>> {
    doc.nodes()
        .find(|n| n.mesh().is_some() && n.skin().is_some())
}

fn inverse_binds(data: &GltfData, skin: &gltf::Skin) -> Vec<Matrix4<f64>> {
    let n = skin.joints().len();
    let reader = skin.reader(|b| data.buffers.get(b.index()).map(|d| &d[..]));
    let mut out: Vec<Matrix4<f64>> = match reader.read_inverse_bind_matrices() {
        Some(it) => it
            .map(|m| Matrix4::from_fn(|r, c| m[c][r] as f64))
            .collect(),
        None => Vec::new(),
    };
    out.resize(n, Matrix4::identity());
    out
}

/// Per vertex: (skin joint, weight) pairs with positive weight.
pub(super) type Influences = Vec<Vec<(u16, f32)>>;

/// Skinned mesh of a node: (mesh, per-vertex skin-joint influences).
fn skinned_mesh(
    data: &GltfData,
    node: &gltf::Node,
    what: &str,
) -> Result<(Mesh, Influences), NodeError> {
    let mut mesh = Mesh::default();
    let mut infl = Vec::new();
    let Some(m) = node.mesh() else {
        return Ok((mesh, infl));
    };
    for prim in m.primitives() {
        if prim.mode() != gltf::mesh::Mode::Triangles {
            return Err(NodeError::invalid(format!(
                "{what}: primitive {} of mesh {} is not a triangle list",
                prim.index(),
                m.index()
            )));
        }
        let reader = prim.reader(|b| data.buffers.get(b.index()).map(|d| &d[..]));
        let base = mesh.positions.len() as u32;
        let pos: Vec<V3> = reader
            .read_positions()
            .ok_or_else(|| NodeError::invalid(format!("{what}: primitive without POSITION")))?
            .map(|p| V3::new(p[0] as f64, p[1] as f64, p[2] as f64))
            .collect();
        let nv = pos.len();
        let joints: Vec<[u16; 4]> = reader
            .read_joints(0)
            .ok_or_else(|| {
                NodeError::invalid(format!("{what}: skinned primitive without JOINTS_0"))
            })?
            .into_u16()
            .collect();
        let weights: Vec<[f32; 4]> = reader
            .read_weights(0)
            .ok_or_else(|| {
                NodeError::invalid(format!("{what}: skinned primitive without WEIGHTS_0"))
            })?
            .into_f32()
            .collect();
        if joints.len() != nv || weights.len() != nv {
            return Err(NodeError::invalid(format!(
                "{what}: JOINTS_0/WEIGHTS_0 sizes differ from POSITION"
            )));
        }
        let tris: Vec<u32> = match reader.read_indices() {
            Some(i) => i.into_u32().collect(),
            None => (0..nv as u32).collect(),
        };
        if tris.iter().any(|&i| i as usize >= nv) {
            return Err(NodeError::invalid(format!(
                "{what}: index past the vertex count"
            )));
        }
        mesh.triangles.extend(
            tris.chunks_exact(3)
                .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
        );
        let nrm: Option<Vec<V3>> = reader.read_normals().map(|it| {
            it.map(|n| V3::new(n[0] as f64, n[1] as f64, n[2] as f64))
                .collect()
        });
        mesh.positions.extend(pos);
        match nrm {
            Some(n) if n.len() == nv => mesh.normals.extend(n),
            _ => mesh.normals.extend(std::iter::repeat_n(V3::zeros(), nv)),
        }
        infl.extend(joints.iter().zip(&weights).map(|(j, w)| {
            (0..4)
                .filter(|&k| w[k] > 0.0)
                .map(|k| (j[k], w[k]))
                .collect::<Vec<_>>()
        }));
    }
    // Fill missing normals from the geometry.
    if mesh.normals.iter().any(|n| n.norm() == 0.0) {
        let computed = vertex_normals(&mesh);
        for (n, c) in mesh.normals.iter_mut().zip(computed) {
            if n.norm() == 0.0 {
                *n = c;
            }
        }
    }
    Ok((mesh, infl))
}

/// Skin the first skinned mesh of a document the glTF way at time `t` of animation `animation`
/// (`Σ_k w_k · G_{joint k}(t) · IBM_k · v`; the mesh node's own transform is ignored, as the spec says).
pub fn evaluate_gltf_skin(
    data: &GltfData,
    animation: Option<usize>,
    t: f64,
) -> Result<Vec<V3>, NodeError> {
    let node = skinned_node(&data.document)
        .ok_or_else(|| NodeError::invalid("glTF has no skinned mesh node"))?;
    let skin = node
        .skin()
        .ok_or_else(|| NodeError::invalid("glTF has no skin"))?;
    let (mesh, infl) = skinned_mesh(data, &node, "glTF")?;
    let clip = animation.map(|a| read_clip(data, a)).transpose()?;
    let world = node_world_matrices(&data.document, clip.as_ref(), t);
    let ibm = inverse_binds(data, &skin);
    let joint_nodes: Vec<usize> = skin.joints().map(|j| j.index()).collect();
    let mats: Vec<Matrix4<f64>> = joint_nodes
        .iter()
        .zip(&ibm)
        .map(|(&n, ibm)| world[n] * ibm)
        .collect();
    mesh.positions
        .iter()
        .zip(&infl)
        .map(|(v, ws)| {
            let mut acc = V3::zeros();
            for &(j, w) in ws {
                let m = mats.get(j as usize).ok_or_else(|| {
                    NodeError::invalid(format!("glTF: joint index {j} past the skin's joints"))
                })?;
                acc += w as f64 * m.transform_point(&Point3::from(*v)).coords;
            }
            Ok(acc)
        })
        .collect()
}

/// Convert the first skin of a glTF file and its clip `clip` (by name; `None` = rest pose, one frame) into an
/// [`Animation`] in our bone convention (see the module doc), sampled at `fps` (`None`: the clip's key rate).
pub fn rig_from_gltf_skin(
    path: &Path,
    clip: Option<&str>,
    fps: Option<f64>,
) -> Result<Animation, NodeError> {
    let data = load_gltf(path)?;
    rig_from_gltf_data(&data, clip, fps, &path.display().to_string())
}

/// [`rig_from_gltf_skin`] on an already parsed document.
pub fn rig_from_gltf_data(
    data: &GltfData,
    clip: Option<&str>,
    fps: Option<f64>,
    what: &str,
) -> Result<Animation, NodeError> {
    let doc = &data.document;
    let node = skinned_node(doc)
        .ok_or_else(|| NodeError::invalid(format!("{what}: no node with a skinned mesh")))?;
    let skin = node
        .skin()
        .ok_or_else(|| NodeError::invalid(format!("{what}: no skin")))?;
    let joint_nodes: Vec<usize> = skin.joints().map(|j| j.index()).collect();
    let nk = joint_nodes.len();
    if nk == 0 {
        return Err(NodeError::invalid(format!(
            "{what}: the skin has no joints"
        )));
    }
    let ibm = inverse_binds(data, &skin);
    let b = bind_positions(&ibm, what)?;
    let kpar = skin_parents(doc, &joint_nodes);
    let (root, kchildren) = skin_children(&kpar, what)?;
    let (mesh, infl) = skinned_mesh(data, &node, what)?;
    let (r, korder, kept) = rig_root(root, &kchildren, &infl);
    let diag = bbox_diagonal(&mesh.positions)
        .max(bbox_diagonal(&b))
        .max(1e-9);
    let rj = rig_joints(&b, &kpar, &kchildren, &korder, r, diag);
    let weights = rig_weights(&infl, &rj.weight_joint, what)?;
    let rig = Rig {
        mesh,
        joints: rj.joints,
        parents: rj.parents,
        source_joint: rj.source,
        embedded: kept,
        weights,
    };
    let (times, fps, clip_data) =
        sample_times(data, clip, fps, nk, rig.mesh.positions.len(), what)?;
    let skin_joints = SkinJoints {
        nodes: &joint_nodes,
        ibm: &ibm,
        bind: &b,
        root: r,
    };
    let (local_rotations, root_translation) = sample_motion(
        doc,
        clip_data.as_ref(),
        &times,
        &skin_joints,
        &rig,
        &rj.head_of,
        what,
    )?;
    let mut joint_positions = Vec::with_capacity(times.len());
    let mut vertices = Vec::with_capacity(times.len());
    for (rots, tr) in local_rotations.iter().zip(&root_translation) {
        let (j, v) = pose_rig(&rig, rots, tr);
        joint_positions.push(j);
        vertices.push(v);
    }
    Ok(Animation {
        rig,
        fps,
        local_rotations,
        root_translation,
        joint_offsets: Vec::new(),
        joint_positions,
        vertices,
    })
}

//! The merged scene: mesh primitives and skins read into memory, then morphing and linear blend skinning
//! (glTF §3.7.3) for any pose.

use nalgebra::Point3;
use t4d_runtime::NodeError;

use super::asset::GltfAsset;
use super::hierarchy::{node_parents, rest_pose, world_matrices, Pose};
use crate::types::{Mesh, M4, V3};

/// One primitive of one mesh instance, read into memory.
#[derive(Clone, Debug, Default)]
pub struct Primitive {
    /// The node that instantiates the mesh.
    pub node: usize,
    pub mesh: usize,
    /// Positions as stored (mesh space / bind space).
    pub positions: Vec<V3>,
    /// Triangles, indices into `positions`.
    pub triangles: Vec<[u32; 3]>,
    /// Per vertex: up to 4·sets (joint slot, weight) pairs with non-zero weight (slots index the skin's joints).
    pub skin_weights: Vec<Vec<(u16, f64)>>,
    /// Morph target position displacements (`[target][vertex]`).
    pub targets: Vec<Vec<V3>>,
    /// The mesh's default morph weights.
    pub default_weights: Vec<f64>,
    /// The skin of the instancing node.
    pub skin: Option<usize>,
}

/// A skin: joint nodes and inverse bind matrices.
#[derive(Clone, Debug)]
pub struct Skin {
    pub joints: Vec<usize>,
    pub inverse_bind: Vec<M4>,
}

/// Everything needed to evaluate the merged mesh of a file for any pose.
#[derive(Clone, Debug)]
pub struct Scene {
    pub parents: Vec<Option<usize>>,
    pub rest: Pose,
    pub primitives: Vec<Primitive>,
    pub skins: Vec<Skin>,
    pub node_names: Vec<String>,
}

impl Scene {
    /// Total vertex count of the merged mesh.
    pub fn vertex_count(&self) -> usize {
        self.primitives.iter().map(|p| p.positions.len()).sum()
    }
    /// Triangles of the merged mesh (indices into the concatenated primitive vertices).
    pub fn triangles(&self) -> Vec<[u32; 3]> {
        let mut out = Vec::new();
        let mut off = 0u32;
        for p in &self.primitives {
            out.extend(p.triangles.iter().map(|t| t.map(|i| i + off)));
            off += p.positions.len() as u32;
        }
        out
    }
    /// The stored positions of all primitives, concatenated (no transforms applied).
    pub fn stored_positions(&self) -> Vec<V3> {
        self.primitives
            .iter()
            .flat_map(|p| p.positions.iter().copied())
            .collect()
    }
}

/// Read the scene: the nodes reachable from the default scene (all roots when there is none), their mesh
/// primitives in triangle modes (points and lines are skipped), skins and the rest pose.
pub fn read_scene(asset: &GltfAsset) -> Result<Scene, NodeError> {
    crate::load_animated_mesh::accessors::check_scene_accessors(asset).map_err(|e| asset.err(e))?;
    let parents = node_parents(asset)?;
    let rest = rest_pose(&asset.doc);
    let nodes: Vec<gltf::Node<'_>> = asset.doc.nodes().collect();
    let order = node_order(asset, &parents, &nodes);
    let skins = read_skins(asset)?;
    let mut primitives = Vec::new();
    for &ni in &order {
        let node = &nodes[ni];
        let Some(mesh) = node.mesh() else { continue };
        let skin = node.skin().map(|s| s.index());
        let default_weights: Vec<f64> = mesh
            .weights()
            .map(|w| w.iter().map(|x| *x as f64).collect())
            .unwrap_or_default();
        for prim in mesh.primitives() {
            let instance = Instance {
                node: ni,
                mesh: &mesh,
                skin,
                default_weights: &default_weights,
            };
            if let Some(p) = read_primitive(asset, &instance, &prim)? {
                primitives.push(p);
            }
        }
    }
    if primitives.is_empty() {
        return Err(asset.err("the scene has no triangle mesh"));
    }
    let node_names = nodes
        .iter()
        .map(|n| {
            n.name()
                .map(str::to_string)
                .unwrap_or_else(|| format!("node{}", n.index()))
        })
        .collect();
    Ok(Scene {
        parents,
        rest,
        primitives,
        skins,
        node_names,
    })
}

/// The nodes in a deterministic depth-first order from the scene roots.
fn node_order(
    asset: &GltfAsset,
    parents: &[Option<usize>],
    nodes: &[gltf::Node<'_>],
) -> Vec<usize> {
    let roots: Vec<usize> = match asset
        .doc
        .default_scene()
        .or_else(|| asset.doc.scenes().next())
    {
        Some(s) => s.nodes().map(|n| n.index()).collect(),
        None => (0..parents.len())
            .filter(|&i| parents[i].is_none())
            .collect(),
    };
    let mut order = Vec::new();
    let mut stack: Vec<usize> = roots.into_iter().rev().collect();
    let mut seen = vec![false; nodes.len()];
    while let Some(i) = stack.pop() {
        if i >= nodes.len() || seen[i] {
            continue;
        }
        seen[i] = true;
        order.push(i);
        let ch: Vec<usize> = nodes[i].children().map(|c| c.index()).collect();
        stack.extend(ch.into_iter().rev());
    }
    order
}

/// The skins: joint nodes and finite inverse bind matrices (identities when the skin has none).
fn read_skins(asset: &GltfAsset) -> Result<Vec<Skin>, NodeError> {
    let get = asset.buffer_data();
    let mut skins = Vec::new();
    for skin in asset.doc.skins() {
        let joints: Vec<usize> = skin.joints().map(|j| j.index()).collect();
        let inverse_bind: Vec<M4> = match skin.reader(get.clone()).read_inverse_bind_matrices() {
            Some(it) => it
                .map(|m| {
                    // glTF matrices are column-major: m[col][row].
                    M4::from_fn(|r, c| m[c][r] as f64)
                })
                .collect(),
            None => vec![M4::identity(); joints.len()],
        };
        if inverse_bind
            .iter()
            .any(|m| m.iter().any(|x| !x.is_finite()))
        {
            return Err(asset.err(format!(
                "skin {}: non-finite inverse bind matrix",
                skin.index()
            )));
        }
        if inverse_bind.len() < joints.len() {
            return Err(asset.err(format!(
                "skin {}: {} inverse bind matrices for {} joints",
                skin.index(),
                inverse_bind.len(),
                joints.len()
            )));
        }
        skins.push(Skin {
            joints,
            inverse_bind,
        });
    }
    Ok(skins)
}

/// A mesh instance: the node, its mesh, its skin and the mesh's default morph weights.
struct Instance<'m, 'a> {
    node: usize,
    mesh: &'m gltf::Mesh<'a>,
    skin: Option<usize>,
    default_weights: &'m [f64],
}

/// One primitive of a mesh instance, `None` when it is not in a triangle mode.
fn read_primitive(
    asset: &GltfAsset,
    instance: &Instance,
    prim: &gltf::Primitive<'_>,
) -> Result<Option<Primitive>, NodeError> {
    use gltf::mesh::Mode;
    let mesh = instance.mesh;
    let mode = prim.mode();
    if !matches!(
        mode,
        Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
    ) {
        return Ok(None);
    }
    let reader = prim.reader(asset.buffer_data());
    let positions: Vec<V3> = reader
        .read_positions()
        .ok_or_else(|| {
            asset.err(format!(
                "mesh {} primitive {}: no readable POSITION",
                mesh.index(),
                prim.index()
            ))
        })?
        .map(|p| V3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        .collect();
    if positions.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(asset.err(format!(
            "mesh {} primitive {}: non-finite positions",
            mesh.index(),
            prim.index()
        )));
    }
    let nv = positions.len();
    let idx: Vec<u32> = match reader.read_indices() {
        Some(it) => it.into_u32().collect(),
        None => (0..nv as u32).collect(),
    };
    let triangles = mode_triangles(mode, &idx);
    if triangles.iter().flatten().any(|&i| i as usize >= nv) {
        return Err(asset.err(format!(
            "mesh {} primitive {}: index out of range ({} vertices)",
            mesh.index(),
            prim.index(),
            nv
        )));
    }
    let mut skin_weights: Vec<Vec<(u16, f64)>> = vec![Vec::new(); nv];
    if instance.skin.is_some() {
        let mut set = 0;
        while let (Some(j), Some(w)) = (reader.read_joints(set), reader.read_weights(set)) {
            for (v, (jj, ww)) in j.into_u16().zip(w.into_f32()).enumerate().take(nv) {
                for k in 0..4 {
                    let wk = ww[k] as f64;
                    if wk > 0.0 && wk.is_finite() {
                        skin_weights[v].push((jj[k], wk));
                    }
                }
            }
            set += 1;
        }
    }
    let mut targets = Vec::new();
    for (pos, _, _) in reader.read_morph_targets() {
        let d: Vec<V3> = match pos {
            Some(it) => it
                .map(|p| V3::new(p[0] as f64, p[1] as f64, p[2] as f64))
                .collect(),
            None => vec![V3::zeros(); nv],
        };
        if d.len() != nv {
            return Err(asset.err(format!(
                "mesh {} primitive {}: morph target has {} of {} vertices",
                mesh.index(),
                prim.index(),
                d.len(),
                nv
            )));
        }
        targets.push(d);
    }
    Ok(Some(Primitive {
        node: instance.node,
        mesh: mesh.index(),
        positions,
        triangles,
        skin_weights,
        targets,
        default_weights: instance.default_weights.to_vec(),
        skin: instance.skin,
    }))
}

/// The triangles of a primitive's indices in a triangle mode (list, strip or fan).
fn mode_triangles(mode: gltf::mesh::Mode, idx: &[u32]) -> Vec<[u32; 3]> {
    use gltf::mesh::Mode;
    let mut triangles = Vec::new();
    match mode {
        Mode::Triangles => {
            for c in idx.chunks_exact(3) {
                triangles.push([c[0], c[1], c[2]]);
            }
        }
        Mode::TriangleStrip => {
            for i in 2..idx.len() {
                triangles.push(if i % 2 == 0 {
                    [idx[i - 2], idx[i - 1], idx[i]]
                } else {
                    [idx[i - 1], idx[i - 2], idx[i]]
                });
            }
        }
        _ => {
            for i in 2..idx.len() {
                triangles.push([idx[0], idx[i - 1], idx[i]]);
            }
        }
    }
    triangles
}

fn transform_point(m: &M4, p: &V3) -> V3 {
    m.transform_point(&Point3::from(*p)).coords
}

/// World-space positions of the merged mesh for a pose (morph, then skin or the node transform).
pub fn evaluate(scene: &Scene, pose: &Pose) -> Vec<V3> {
    let world = world_matrices(&scene.parents, pose);
    let joint_mats: Vec<Vec<M4>> = scene
        .skins
        .iter()
        .map(|s| {
            s.joints
                .iter()
                .zip(&s.inverse_bind)
                .map(|(&j, ibm)| world.get(j).copied().unwrap_or_else(M4::identity) * ibm)
                .collect()
        })
        .collect();
    let mut out = Vec::with_capacity(scene.vertex_count());
    for p in &scene.primitives {
        let node_w = world.get(p.node).copied().unwrap_or_else(M4::identity);
        let weights: &[f64] = match pose.weights.get(p.node) {
            Some(w) if !w.is_empty() => w,
            _ => &p.default_weights,
        };
        let joints = p.skin.and_then(|s| joint_mats.get(s));
        for (v, base) in p.positions.iter().enumerate() {
            let mut x = *base;
            for (k, t) in p.targets.iter().enumerate() {
                let w = weights.get(k).copied().unwrap_or(0.0);
                if w != 0.0 {
                    x += t[v] * w;
                }
            }
            let sw = &p.skin_weights[v];
            let total: f64 = sw.iter().map(|(_, w)| w).sum();
            let pos = match joints {
                Some(jm) if total > 0.0 => {
                    let mut acc = V3::zeros();
                    let mut used = 0.0;
                    for &(j, w) in sw {
                        if let Some(m) = jm.get(j as usize) {
                            acc += transform_point(m, &x) * w;
                            used += w;
                        }
                    }
                    if used > 0.0 {
                        acc / used
                    } else {
                        transform_point(&node_w, &x)
                    }
                }
                _ => transform_point(&node_w, &x),
            };
            out.push(pos);
        }
    }
    out
}

/// The merged mesh at rest (rest TRS, stored morph weights), without normals.
pub fn rest_mesh(scene: &Scene) -> Mesh {
    Mesh {
        positions: evaluate(scene, &scene.rest),
        triangles: scene.triangles(),
        normals: vec![],
        pixel: vec![],
    }
}

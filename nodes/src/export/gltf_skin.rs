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

use std::path::Path;

use nalgebra::{Matrix3, Matrix4, Point3, UnitQuaternion, Vector3};
use t4d_runtime::NodeError;

use crate::geom::{bbox_diagonal, pose_rig, topological_joints, vertex_normals};
use crate::load_animated_mesh::gltf_scene;
use crate::types::{Animation, Mesh, Quat, Rig, V3};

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

#[derive(Clone, Copy, PartialEq)]
enum Prop {
    T,
    R,
    S,
}

#[derive(Clone, Copy, PartialEq)]
enum Interp {
    Linear,
    Step,
    Cubic,
}

/// One animation channel, read into memory. For CUBICSPLINE `values` holds (in-tangent, value, out-tangent) per key.
struct Track {
    node: usize,
    prop: Prop,
    interp: Interp,
    times: Vec<f32>,
    values: Vec<[f32; 4]>,
}

/// The channels of one animation, ready to sample.
pub struct Clip {
    tracks: Vec<Track>,
    /// First and last key time.
    pub start: f64,
    pub end: f64,
    /// Smallest positive gap between key times (0 if there is a single key).
    pub min_step: f64,
}

/// Read animation `index` of a document.
pub fn read_clip(data: &GltfData, index: usize) -> Result<Clip, NodeError> {
    use gltf::animation::util::ReadOutputs;
    let anim = data
        .document
        .animations()
        .nth(index)
        .ok_or_else(|| NodeError::invalid(format!("glTF has no animation {index}")))?;
    let mut tracks = Vec::new();
    let mut all_times: Vec<f32> = Vec::new();
    for ch in anim.channels() {
        let reader = ch.reader(|b| data.buffers.get(b.index()).map(|d| &d[..]));
        let times: Vec<f32> = match reader.read_inputs() {
            Some(i) => i.collect(),
            None => continue,
        };
        let (prop, values): (Prop, Vec<[f32; 4]>) = match reader.read_outputs() {
            Some(ReadOutputs::Translations(it)) => {
                (Prop::T, it.map(|v| [v[0], v[1], v[2], 0.0]).collect())
            }
            Some(ReadOutputs::Scales(it)) => {
                (Prop::S, it.map(|v| [v[0], v[1], v[2], 0.0]).collect())
            }
            Some(ReadOutputs::Rotations(r)) => (Prop::R, r.into_f32().collect()),
            _ => continue, // morph weights: not part of skinning
        };
        let interp = match ch.sampler().interpolation() {
            gltf::animation::Interpolation::Linear => Interp::Linear,
            gltf::animation::Interpolation::Step => Interp::Step,
            gltf::animation::Interpolation::CubicSpline => Interp::Cubic,
        };
        let per_key = if interp == Interp::Cubic { 3 } else { 1 };
        if times.is_empty() || values.len() != times.len() * per_key {
            return Err(NodeError::invalid(format!(
                "glTF animation {index}: channel on node {} has {} keys and {} values",
                ch.target().node().index(),
                times.len(),
                values.len()
            )));
        }
        all_times.extend_from_slice(&times);
        tracks.push(Track {
            node: ch.target().node().index(),
            prop,
            interp,
            times,
            values,
        });
    }
    all_times.sort_by(f32::total_cmp);
    all_times.dedup();
    let min_step = all_times
        .windows(2)
        .map(|w| (w[1] - w[0]) as f64)
        .filter(|d| *d > 1e-6)
        .fold(f64::INFINITY, f64::min);
    Ok(Clip {
        tracks,
        start: all_times.first().copied().unwrap_or(0.0) as f64,
        end: all_times.last().copied().unwrap_or(0.0) as f64,
        min_step: if min_step.is_finite() { min_step } else { 0.0 },
    })
}

fn sample_track(tr: &Track, t: f64) -> [f64; 4] {
    let n = tr.times.len();
    let val = |k: usize| -> [f64; 4] {
        let v = if tr.interp == Interp::Cubic {
            tr.values[3 * k + 1]
        } else {
            tr.values[k]
        };
        v.map(f64::from)
    };
    let t = t as f32;
    if t <= tr.times[0] || n == 1 {
        return val(0);
    }
    if t >= tr.times[n - 1] {
        return val(n - 1);
    }
    let k = tr
        .times
        .partition_point(|&x| x <= t)
        .saturating_sub(1)
        .min(n - 2);
    let (t0, t1) = (tr.times[k] as f64, tr.times[k + 1] as f64);
    let dt = t1 - t0;
    let s = if dt > 0.0 { (t as f64 - t0) / dt } else { 0.0 };
    let (a, b) = (val(k), val(k + 1));
    let mut out = match tr.interp {
        Interp::Step => a,
        Interp::Linear if tr.prop == Prop::R => {
            let qa =
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(a[3], a[0], a[1], a[2]));
            let qb =
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(b[3], b[0], b[1], b[2]));
            let q = qa.try_slerp(&qb, s, 1e-12).unwrap_or(qa);
            [q.i, q.j, q.k, q.w]
        }
        Interp::Linear => std::array::from_fn(|i| a[i] + s * (b[i] - a[i])),
        Interp::Cubic => {
            let out_a = tr.values[3 * k + 2].map(f64::from);
            let in_b = tr.values[3 * (k + 1)].map(f64::from);
            let (s2, s3) = (s * s, s * s * s);
            std::array::from_fn(|i| {
                (2.0 * s3 - 3.0 * s2 + 1.0) * a[i]
                    + (s3 - 2.0 * s2 + s) * dt * out_a[i]
                    + (-2.0 * s3 + 3.0 * s2) * b[i]
                    + (s3 - s2) * dt * in_b[i]
            })
        }
    };
    if tr.prop == Prop::R {
        let l = out.iter().map(|x| x * x).sum::<f64>().sqrt();
        if l > 0.0 {
            out = out.map(|x| x / l);
        }
    }
    out
}

/// Parent node of every node (`None` for roots of the node forest).
fn node_parents(doc: &gltf::Document) -> Vec<Option<usize>> {
    let mut parents = vec![None; doc.nodes().len()];
    for n in doc.nodes() {
        for c in n.children() {
            parents[c.index()] = Some(n.index());
        }
    }
    parents
}

/// World matrices of all nodes at time `t` of `clip` (rest transforms when `clip` is `None`).
pub fn node_world_matrices(doc: &gltf::Document, clip: Option<&Clip>, t: f64) -> Vec<Matrix4<f64>> {
    let mut trs: Vec<([f64; 3], [f64; 4], [f64; 3])> = doc
        .nodes()
        .map(|n| {
            let (t, r, s) = n.transform().decomposed();
            (t.map(f64::from), r.map(f64::from), s.map(f64::from))
        })
        .collect();
    if let Some(c) = clip {
        for tr in &c.tracks {
            let Some(e) = trs.get_mut(tr.node) else {
                continue;
            };
            let v = sample_track(tr, t);
            match tr.prop {
                Prop::T => e.0 = [v[0], v[1], v[2]],
                Prop::R => e.1 = v,
                Prop::S => e.2 = [v[0], v[1], v[2]],
            }
        }
    }
    let local: Vec<Matrix4<f64>> = trs
        .iter()
        .map(|(t, r, s)| {
            let q =
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(r[3], r[0], r[1], r[2]));
            Matrix4::new_translation(&Vector3::from(*t))
                * q.to_homogeneous()
                * Matrix4::new_nonuniform_scaling(&Vector3::from(*s))
        })
        .collect();
    let parents = node_parents(doc);
    let mut world: Vec<Option<Matrix4<f64>>> = vec![None; local.len()];
    fn resolve(
        i: usize,
        local: &[Matrix4<f64>],
        parents: &[Option<usize>],
        world: &mut [Option<Matrix4<f64>>],
        depth: usize,
    ) -> Matrix4<f64> {
        if let Some(w) = world[i] {
            return w;
        }
        let w = match parents[i] {
            Some(p) if depth < 1_000 => resolve(p, local, parents, world, depth + 1) * local[i],
            _ => local[i],
        };
        world[i] = Some(w);
        w
    }
    (0..local.len())
        .map(|i| resolve(i, &local, &parents, &mut world, 0))
        .collect()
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
type Influences = Vec<Vec<(u16, f32)>>;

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

/// The world bind positions `b_k = IBM_k⁻¹·0` of the skin joints.
fn bind_positions(ibm: &[Matrix4<f64>], what: &str) -> Result<Vec<V3>, NodeError> {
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
fn skin_parents(doc: &gltf::Document, joint_nodes: &[usize]) -> Vec<Option<usize>> {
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
fn skin_children(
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
fn rig_root(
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
struct RigJoints {
    joints: Vec<V3>,
    parents: Vec<Option<u32>>,
    /// The skin joint each rig joint stands for.
    source: Vec<u32>,
    /// The skin joint at each rig joint's head.
    head_of: Vec<usize>,
    /// The rig joint that skin joint k's weights go to (`usize::MAX`: a dropped joint).
    weight_joint: Vec<usize>,
}

/// Rig joints: the root at `b_r`, a bone `p→c` per skin joint `p` with child `c` (rig joint at `b_c`), and a
/// virtual leaf along the parent bone for a skin leaf.
fn rig_joints(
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
fn rig_weights(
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
fn sample_times(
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
struct SkinJoints<'a> {
    nodes: &'a [usize],
    ibm: &'a [Matrix4<f64>],
    bind: &'a [V3],
    /// The skin joint of the rig root.
    root: usize,
}

/// Motion at every sample time: the rig joints' local rotations (from `M_k(t) = G_k(t)·IBM_k` of the skin joint
/// at their head) and the root translation `M_r(t)·b_r − b_r`.
fn sample_motion(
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

//! Re-proportioning a skinned glTF character (`LoadAnimatedMesh`'s `bone_scale` param): stretch chosen bones of
//! the skin to get a *different* character that performs the same motion — cross-character ground truth.
//!
//! # The param
//!
//! `bone_scale` is a comma-separated list of `KEY=FACTOR` entries (spaces around items are ignored, empty
//! items are skipped; `""` = off):
//! - `KEY` selects every skin joint (a joint of any skin of the file) whose glTF node *name* contains `KEY`
//!   (case-sensitive substring; unnamed nodes have no name to match), or, when `KEY` is `#N`, the node with
//!   index `N` (which must be a skin joint) — CesiumMan and RiggedFigure have unnamed joints;
//! - `FACTOR` is a finite number > 0; 1 leaves the joint as it is;
//! - when several entries select the same joint, **the last one wins** (`"Leg=1.5,LeftLeg02=1"` stretches every
//!   leg joint but `LeftLeg02`);
//! - a key that selects no joint, a malformed entry, or a bad factor is an error naming the param (the error
//!   lists the joints); so is a non-empty `bone_scale` on a file without a skin (morph animation, `.anime`).
//!
//! # What a factor does
//!
//! Stretching joint `J` by `f` (its *bone* is the segment from `J` to its child joints):
//! - in the rest pose **every child node of `J`** (joints and any other node) has its local translation
//!   multiplied by `f`, so `J`'s segment is `f` times longer and the descendants move rigidly along; in every
//!   frame the children's animated (or rest) local translations are multiplied by `f` in the same way. Local
//!   rotations and scales are never changed, and neither is the translation of a node whose parent is not
//!   stretched (the root's motion stays);
//! - the mesh part `J` carries is stretched by `f` along the bone axis `a_J` in `J`'s local frame, about `J`'s
//!   origin: `S_J = I + (f − 1) a_J a_Jᵀ`. `a_J` is the direction of the child joint's rest local translation,
//!   or, with several child joints, the normalised mean of their unit directions (when those cancel out, the
//!   mesh is not stretched, only the children move). A **leaf joint** (no child joint) is stretched along the
//!   direction from its parent node's origin to its own origin (its segment is taken as continuing its
//!   parent's); with no parent, or a parent at the same place, it is not stretched.
//!
//! With `W_j` / `W'_j` the original / stretched rest world matrices and `IBM_j` the inverse bind matrices, the
//! new rest vertex is `x' = Σ_j w_j · W'_j · S_j · IBM_j · v` (the skin's own blend, `S_j = I` for unstretched
//! joints): each joint's part is deformed by `D_j = W'_j · S_j · W_j⁻¹`. That stretched pose is the character's
//! **new rest pose**: the new inverse bind matrices are `W'_j⁻¹ · (W_j · IBM_j)` and the bind-space vertex is
//! moved by `δ = L_v⁻¹ (x' − x)` (`L_v` the blended linear part of `W_j · IBM_j`), so that a frame with the
//! stretched world matrices `W'_j(t)` is `Σ_j w_j W'_j(t) W'_j⁻¹ x'` — standard linear blend skinning of the
//! new rest mesh — whenever the file's bind pose is its rest pose (`W_j · IBM_j` the same for all joints, as in
//! every sample file up to float rounding). Keeping the factor `W_j · IBM_j` in the new bind matrices keeps a
//! file's own bind offsets, and makes an all-ones `bone_scale` reproduce the original sequence bit for bit.
//! Morph-target displacements of skinned meshes are kept as stored.
//!
//! Mesh nodes that are *not* skinned but hang below a joint (RobotExpressive's arms and legs are rigid parts
//! parented to the joints) are carried by their nearest joint ancestor `J` (the node itself when it is a
//! joint): when `J` is stretched, such a part becomes skinned to `J` alone with the rest vertex
//! `x' = D_J · W_node · v` (its morph displacements mapped by the linear part), so it stretches with the bone;
//! parts below unstretched joints keep being placed by their node's world matrix, which follows the stretched
//! hierarchy rigidly. Skinned vertices whose weights are all zero also keep following their mesh node.

use std::path::Path;

use nalgebra::Point3;
use t4d_runtime::NodeError;

use super::gltf_scene::{self, Clip, Pose, Scene, Skin};
use crate::types::{M3, M4, V3};

/// The param's name, used in every error message.
pub const PARAM: &str = "bone_scale";

fn param_err(msg: impl std::fmt::Display) -> NodeError {
    NodeError::invalid(format!("param `{PARAM}`: {msg}"))
}

/// How an entry selects joints.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum JointKey {
    /// Every skin joint whose node name contains this (case-sensitive).
    Name(String),
    /// The node with this index (`#N`).
    Index(usize),
}

/// One `KEY=FACTOR` entry.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    pub key: JointKey,
    pub factor: f64,
}

/// Parse a `bone_scale` string (see the module docs). `""` (or only spaces and commas) gives no entries.
pub fn parse(spec: &str) -> Result<Vec<Entry>, NodeError> {
    let mut out = Vec::new();
    for item in spec.split(',') {
        let item = item.trim();
        if item.is_empty() {
            continue;
        }
        let Some((k, f)) = item.rsplit_once('=') else {
            return Err(param_err(format!(
                "entry `{item}` is not KEY=FACTOR (e.g. `Leg=1.5` or `#12=0.8`)"
            )));
        };
        let (k, f) = (k.trim(), f.trim());
        if k.is_empty() {
            return Err(param_err(format!("entry `{item}` has an empty key")));
        }
        let factor: f64 = f
            .parse()
            .map_err(|_| param_err(format!("entry `{item}`: factor `{f}` is not a number")))?;
        if !(factor.is_finite() && factor > 0.0) {
            return Err(param_err(format!(
                "entry `{item}`: factor {factor} must be finite and > 0"
            )));
        }
        let key = match k.strip_prefix('#') {
            Some(n) => JointKey::Index(n.trim().parse().map_err(|_| {
                param_err(format!(
                    "entry `{item}`: `#` must be followed by a node index (e.g. `#12`)"
                ))
            })?),
            None => JointKey::Name(k.to_string()),
        };
        out.push(Entry { key, factor });
    }
    Ok(out)
}

/// Every joint of every skin, sorted and deduplicated.
pub fn skin_joints(scene: &Scene) -> Vec<usize> {
    let n = scene.parents.len();
    let mut j: Vec<usize> = scene
        .skins
        .iter()
        .flat_map(|s| s.joints.iter().copied())
        .filter(|&j| j < n)
        .collect();
    j.sort_unstable();
    j.dedup();
    j
}

/// `#index name` of every skin joint (`#index (unnamed)` for unnamed ones), for error messages and reports.
pub fn joint_list(scene: &Scene, names: &[Option<String>]) -> String {
    skin_joints(scene)
        .iter()
        .map(|&j| match names.get(j).and_then(|n| n.as_deref()) {
            Some(n) => format!("#{j} {n}"),
            None => format!("#{j} (unnamed)"),
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Per node: the factor its bone is stretched by (1 = not stretched). `names` are the glTF node names (`None`
/// when unnamed), indexed like the scene's nodes.
pub fn resolve(
    entries: &[Entry],
    scene: &Scene,
    names: &[Option<String>],
    file: &Path,
) -> Result<Vec<f64>, NodeError> {
    let joints = skin_joints(scene);
    let mut factor = vec![1.0; scene.parents.len()];
    for e in entries {
        let matched: Vec<usize> = joints
            .iter()
            .copied()
            .filter(|&j| match &e.key {
                JointKey::Index(i) => j == *i,
                JointKey::Name(k) => names
                    .get(j)
                    .and_then(|n| n.as_deref())
                    .is_some_and(|n| n.contains(k.as_str())),
            })
            .collect();
        if matched.is_empty() {
            let key = match &e.key {
                JointKey::Index(i) => format!("#{i}"),
                JointKey::Name(k) => k.clone(),
            };
            return Err(param_err(format!(
                "`{key}` matches no skin joint of {}; its joints: {}",
                file.display(),
                joint_list(scene, names)
            )));
        }
        // The last entry that selects a joint wins.
        for j in matched {
            factor[j] = e.factor;
        }
    }
    Ok(factor)
}

/// Multiply the local translation of every child of a stretched node by its parent's factor.
pub fn scale_pose(parents: &[Option<usize>], factor: &[f64], pose: &Pose) -> Pose {
    let mut out = pose.clone();
    for (c, l) in out.local.iter_mut().enumerate() {
        if let Some(f) = parents
            .get(c)
            .copied()
            .flatten()
            .and_then(|p| factor.get(p).copied())
        {
            if f != 1.0 {
                l.t *= f;
            }
        }
    }
    out
}

fn transform_point(m: &M4, p: &V3) -> V3 {
    m.transform_point(&Point3::from(*p)).coords
}

fn linear(m: &M4) -> M3 {
    m.fixed_view::<3, 3>(0, 0).into_owned()
}

fn origin(m: &M4) -> V3 {
    V3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)])
}

/// The inverse of node `j`'s rest world matrix `m`, an error naming the param when there is none.
fn inverse(m: &M4, j: usize) -> Result<M4, NodeError> {
    m.try_inverse().ok_or_else(|| {
        param_err(format!(
            "the rest world matrix of node {j} is not invertible (a zero scale?)"
        ))
    })
}

/// World matrix `j` of `m`, the identity past its end.
fn world_of(m: &[M4], j: usize) -> M4 {
    m.get(j).copied().unwrap_or_else(M4::identity)
}

/// Per node: whether it is a skin joint, and its child nodes that are skin joints.
fn joints_and_children(scene: &Scene) -> (Vec<bool>, Vec<Vec<usize>>) {
    let n = scene.parents.len();
    let mut is_joint = vec![false; n];
    for j in skin_joints(scene) {
        is_joint[j] = true;
    }
    let mut child_joints = vec![Vec::new(); n];
    for (c, p) in scene.parents.iter().enumerate() {
        if let Some(p) = *p {
            if p < n && is_joint[c] {
                child_joints[p].push(c);
            }
        }
    }
    (is_joint, child_joints)
}

/// Per node: the stretch `S_J = I + (f − 1) a_J a_Jᵀ` along its bone axis in its local frame (`None` = identity:
/// not a stretched joint, or no axis), the axis as in the module doc.
fn bone_stretches(
    scene: &Scene,
    factor: &[f64],
    is_joint: &[bool],
    child_joints: &[Vec<usize>],
    w: &[M4],
) -> Result<Vec<Option<M4>>, NodeError> {
    let n = scene.parents.len();
    let parents = &scene.parents;
    let mut stretch: Vec<Option<M4>> = vec![None; n];
    for j in 0..n {
        if !(factor[j] != 1.0 && is_joint[j]) {
            continue;
        }
        let axis = if child_joints[j].is_empty() {
            match parents[j] {
                Some(p) if p < n => {
                    // Parent's origin in j's local frame; the bone continues away from it.
                    let q = transform_point(&inverse(&w[j], j)?, &origin(&w[p]));
                    (q.norm() > 0.0 && q.norm().is_finite()).then(|| -q.normalize())
                }
                _ => None,
            }
        } else {
            let units: Vec<V3> = child_joints[j]
                .iter()
                .map(|&c| scene.rest.local.get(c).map_or(V3::zeros(), |l| l.t))
                .filter(|t| t.norm() > 0.0)
                .map(|t| t.normalize())
                .collect();
            let sum: V3 = units.iter().sum();
            (!units.is_empty() && sum.norm() > 1e-6 * units.len() as f64).then(|| sum.normalize())
        };
        if let Some(a) = axis {
            let s3 = M3::identity() + (a * a.transpose()) * (factor[j] - 1.0);
            let mut s = M4::identity();
            s.fixed_view_mut::<3, 3>(0, 0).copy_from(&s3);
            stretch[j] = Some(s);
        }
    }
    Ok(stretch)
}

/// Per skin and joint: the matrices B_k (original rest) and E_k (stretched rest) of [`Rests::rebind_skins`].
type SkinRests = (Vec<Vec<M4>>, Vec<Vec<M4>>);

/// What the steps of [`Variant::new`] read: the scene, its factors, and its original and stretched rest.
struct Rests<'s> {
    scene: &'s Scene,
    factor: &'s [f64],
    is_joint: Vec<bool>,
    /// Original rest world matrices `W_j`.
    w: Vec<M4>,
    /// Stretched rest world matrices `W'_j`.
    w2: Vec<M4>,
    /// Per node: its stretch `S_j` (`None` = identity), from [`bone_stretches`].
    stretch: Vec<Option<M4>>,
}

impl Rests<'_> {
    fn stretched(&self, j: usize) -> bool {
        self.factor[j] != 1.0
    }

    /// Rest deformation of joint-local coordinates: W'_j · S_j (W'_j alone when not stretched).
    fn deform(&self, j: usize) -> M4 {
        match &self.stretch[j] {
            Some(s) => world_of(&self.w2, j) * s,
            None => world_of(&self.w2, j),
        }
    }

    /// Nearest joint ancestor of a node (itself when it is a joint).
    fn carrier(&self, mut m: usize) -> Option<usize> {
        let n = self.scene.parents.len();
        for _ in 0..=n {
            if m >= n {
                return None;
            }
            if self.is_joint[m] {
                return Some(m);
            }
            m = self.scene.parents[m]?;
        }
        None
    }

    /// Skins: per skin the matrices B_k = W_j IBM_k (original rest) and E_k = W'_j S_j IBM_k (stretched rest);
    /// the new IBMs `W'_j⁻¹ · (W_j · IBM_j)` go into `out`.
    fn rebind_skins(&self, out: &mut Scene) -> Result<SkinRests, NodeError> {
        let mut bind: Vec<Vec<M4>> = Vec::new();
        let mut rest_def: Vec<Vec<M4>> = Vec::new();
        for (si, skin) in self.scene.skins.iter().enumerate() {
            let mut b = Vec::new();
            let mut e = Vec::new();
            for (k, (&j, ibm)) in skin.joints.iter().zip(&skin.inverse_bind).enumerate() {
                let (wj, w2j) = (world_of(&self.w, j), world_of(&self.w2, j));
                b.push(wj * ibm);
                e.push(self.deform(j) * ibm);
                if w2j != wj {
                    out.skins[si].inverse_bind[k] = inverse(&w2j, j)? * (wj * ibm);
                }
            }
            bind.push(b);
            rest_def.push(e);
        }
        Ok((bind, rest_def))
    }

    /// Skinned primitive `pi`: each (rest-morphed) bind-space vertex moved by `δ = L_v⁻¹ (x' − x)`, with its
    /// skin's matrices `b` (B_k) and `e` (E_k).
    fn move_skinned_vertices(
        &self,
        pi: usize,
        b: &[M4],
        e: &[M4],
        out: &mut Scene,
    ) -> Result<(), NodeError> {
        let p = &self.scene.primitives[pi];
        let rest_weights: &[f64] = match self.scene.rest.weights.get(p.node) {
            Some(wt) if !wt.is_empty() => wt,
            _ => &p.default_weights,
        };
        let morphed = |v: usize| -> V3 {
            let mut x = p.positions[v];
            for (k, t) in p.targets.iter().enumerate() {
                let wk = rest_weights.get(k).copied().unwrap_or(0.0);
                if wk != 0.0 {
                    x += t[v] * wk;
                }
            }
            x
        };
        for v in 0..p.positions.len() {
            let x = morphed(v);
            let (mut xr, mut xn, mut lin, mut used) = (V3::zeros(), V3::zeros(), M3::zeros(), 0.0);
            for &(j, wt) in p.skin_weights.get(v).map_or(&[][..], |s| &s[..]) {
                if let (Some(bj), Some(ej)) = (b.get(j as usize), e.get(j as usize)) {
                    xr += transform_point(bj, &x) * wt;
                    xn += transform_point(ej, &x) * wt;
                    lin += linear(bj) * wt;
                    used += wt;
                }
            }
            if used > 0.0 && xn != xr {
                let l = lin / used;
                let li = l.try_inverse().ok_or_else(|| {
                    param_err(format!(
                        "primitive {pi} vertex {v}: the blended bind matrix is singular"
                    ))
                })?;
                out.primitives[pi].positions[v] += li * ((xn - xr) / used);
            }
        }
        Ok(())
    }

    /// Unskinned primitive `pi` below a stretched joint j: the rigid part becomes skinned to j alone (one new
    /// skin per such joint, remembered in `rigid_skin`) at x' = W'_j S_j W_j⁻¹ W_node x.
    fn carry_rigid_part(
        &self,
        pi: usize,
        rigid_skin: &mut Vec<(usize, usize)>,
        out: &mut Scene,
    ) -> Result<(), NodeError> {
        let p = &self.scene.primitives[pi];
        let Some(j) = self.carrier(p.node) else {
            return Ok(());
        };
        if !self.stretched(j) {
            return Ok(());
        }
        let (w, w2) = (&self.w, &self.w2);
        let a = self.deform(j) * inverse(&world_of(w, j), j)? * world_of(w, p.node);
        let la = linear(&a);
        let skin_index = match rigid_skin.iter().find(|(jj, _)| *jj == j) {
            Some(&(_, s)) => s,
            None => {
                out.skins.push(Skin {
                    joints: vec![j],
                    inverse_bind: vec![inverse(&world_of(w2, j), j)?],
                });
                rigid_skin.push((j, out.skins.len() - 1));
                out.skins.len() - 1
            }
        };
        let q = &mut out.primitives[pi];
        for x in q.positions.iter_mut() {
            *x = transform_point(&a, x);
        }
        for t in q.targets.iter_mut() {
            for d in t.iter_mut() {
                *d = la * *d;
            }
        }
        q.skin = Some(skin_index);
        q.skin_weights = vec![vec![(0u16, 1.0)]; q.positions.len()];
        Ok(())
    }
}

/// A re-proportioned character: its scene (new rest pose, bind-space vertices, inverse bind matrices) and the
/// per-node factors that map the original clip's poses onto it.
#[derive(Clone, Debug)]
pub struct Variant {
    /// The stretched scene; `scene.rest` is the new rest pose.
    pub scene: Scene,
    /// Per node: its bone's factor (1 = not stretched).
    pub factor: Vec<f64>,
    /// The original file's rest pose (clips are sampled from it).
    pub original_rest: Pose,
}

impl Variant {
    /// Build the variant of a skinned scene from a `bone_scale` string. Errors (naming the param) when the scene
    /// has no skinned mesh, on a malformed string, an unknown key, or a degenerate joint matrix.
    pub fn from_spec(
        scene: &Scene,
        names: &[Option<String>],
        spec: &str,
        file: &Path,
    ) -> Result<Variant, NodeError> {
        let skinned = scene
            .primitives
            .iter()
            .any(|p| p.skin.is_some_and(|s| s < scene.skins.len()));
        if !skinned {
            return Err(param_err(format!(
                "{} has no skin (a morph-target animation or a rigid scene); bone_scale needs a skinned glTF",
                file.display()
            )));
        }
        let entries = parse(spec)?;
        let factor = resolve(&entries, scene, names, file)?;
        Variant::new(scene, factor)
    }

    /// Build the variant for per-node factors (see the module docs for the construction).
    pub fn new(scene: &Scene, factor: Vec<f64>) -> Result<Variant, NodeError> {
        let n = scene.parents.len();
        if factor.len() != n || factor.iter().any(|f| !(f.is_finite() && *f > 0.0)) {
            return Err(param_err(format!(
                "needs one finite factor > 0 per node ({n} nodes)"
            )));
        }
        let parents = &scene.parents;
        let original_rest = scene.rest.clone();
        let new_rest = scale_pose(parents, &factor, &scene.rest);
        let w = gltf_scene::world_matrices(parents, &scene.rest);
        let w2 = gltf_scene::world_matrices(parents, &new_rest);
        let (is_joint, child_joints) = joints_and_children(scene);
        let stretch = bone_stretches(scene, &factor, &is_joint, &child_joints, &w)?;
        let rests = Rests {
            scene,
            factor: &factor,
            is_joint,
            w,
            w2,
            stretch,
        };
        let mut out = scene.clone();
        out.rest = new_rest;
        let (bind, rest_def) = rests.rebind_skins(&mut out)?;
        let mut rigid_skin: Vec<(usize, usize)> = Vec::new(); // (joint, skin index in out.skins)
        for (pi, p) in scene.primitives.iter().enumerate() {
            match p.skin {
                Some(si) if si < scene.skins.len() => {
                    rests.move_skinned_vertices(pi, &bind[si], &rest_def[si], &mut out)?;
                }
                _ => rests.carry_rigid_part(pi, &mut rigid_skin, &mut out)?,
            }
        }
        if out
            .primitives
            .iter()
            .flat_map(|p| p.positions.iter())
            .any(|x| !x.iter().all(|c| c.is_finite()))
        {
            return Err(param_err(
                "the stretched rest mesh has non-finite positions",
            ));
        }
        Ok(Variant {
            scene: out,
            factor,
            original_rest,
        })
    }

    /// The variant's pose for an original pose (children of stretched joints get scaled translations).
    pub fn pose(&self, original: &Pose) -> Pose {
        scale_pose(&self.scene.parents, &self.factor, original)
    }

    /// The variant's pose at absolute time `t` of a clip of the original file.
    pub fn sample(&self, clip: &Clip, t: f64) -> Pose {
        self.pose(&gltf_scene::sample_clip(clip, &self.original_rest, t))
    }

    /// World-space vertices of the variant for one of its poses (from [`Variant::pose`] / [`Variant::sample`]).
    pub fn evaluate(&self, pose: &Pose) -> Vec<V3> {
        gltf_scene::evaluate(&self.scene, pose)
    }

    /// World matrices of every node for one of the variant's poses.
    pub fn world(&self, pose: &Pose) -> Vec<M4> {
        gltf_scene::world_matrices(&self.scene.parents, pose)
    }
}

/// The glTF node names of a file (`None` for unnamed nodes), indexed like [`Scene`]'s nodes.
pub fn node_names(asset: &gltf_scene::GltfAsset) -> Vec<Option<String>> {
    asset
        .doc
        .nodes()
        .map(|n| n.name().map(str::to_string))
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests;

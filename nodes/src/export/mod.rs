//! Export: the sink of the Transfer4D pipeline (Maheshwari & Narain, "Transfer4D", §3.5: the retargeted rig is
//! exported as a skinned, animated character). Writes
//! - a glTF 2.0 binary of the rigged, animated target mesh ([`glb`]),
//! - a BVH of the motion ([`bvh`]: exact from an [`Animation`]; swing-only from a bare [`MotionSkeleton`]),
//! - an OBJ sequence of the deformed vertices ([`obj`]),
//! - the Transfer4D/Pinocchio `.skel` + `attachment.out` text files ([`skel`]).
//!
//! Every file follows the bone convention documented on [`Rig`](crate::types::Rig). The tests read the exports
//! back with a second, test-only glTF reader (`gltf_skin`, under `#[cfg(test)]`): a glTF-way skinning evaluator
//! and a converter of a glTF skin and clip (e.g. Fox's "Walk") into our convention, an oracle independent of
//! `load_animated_mesh`'s reader.

pub mod bvh;
pub mod glb;
#[cfg(test)]
pub(crate) mod gltf_skin;
pub mod obj;
pub mod skel;

use std::path::{Path, PathBuf};

use t4d_runtime::prelude::*;
use t4d_runtime::Digest;

use crate::types::{Animation, MeshSequence, MotionSkeleton};

pub use bvh::{bvh_from_animation, bvh_from_skeleton, EulerOrder};
pub use glb::glb_bytes;

t4d_runtime::params! {
    /// Parameters of [`Export`].
    pub struct ExportParams {
        path: PathBuf = "out/result.glb".into(), "glb of the rigged, animated mesh (needs `animation`; empty = skip)", output_file();
        bvh_path: PathBuf = PathBuf::new(), "BVH of the motion, from `animation` or else `skeleton` (empty = skip)", output_file();
        bvh_order: String = "ZXY".to_string(), "Euler channel order of the BVH rotations", choices(&["ZXY", "XYZ"]);
        obj_dir: PathBuf = PathBuf::new(), "folder for frame_000000.obj… of `animation.vertices` or else `sequence` (empty = skip)", output_file();
        skel_path: PathBuf = PathBuf::new(), "Pinocchio .skel of the rig (or else the skeleton), with <stem>_attachment.out beside it (empty = skip)", output_file();
    }
}

fn missing(param: &str, input: &str) -> NodeError {
    NodeError::invalid(format!(
        "param `{param}` is set but input `{input}` is not connected (connect it or set `{param}` to \"\")"
    ))
}

/// Everything the node writes, as (path, bytes), in order.
pub fn export_files(
    p: &ExportParams,
    animation: Option<&Animation>,
    skeleton: Option<&MotionSkeleton>,
    sequence: Option<&MeshSequence>,
) -> Result<Vec<(PathBuf, Vec<u8>)>, NodeError> {
    let mut out = Vec::new();
    if !p.path.as_os_str().is_empty() {
        let a = animation.ok_or_else(|| missing("path", "animation"))?;
        out.push((p.path.clone(), glb_bytes(a)?));
    }
    if !p.bvh_path.as_os_str().is_empty() {
        let order = EulerOrder::parse(&p.bvh_order).ok_or_else(|| {
            NodeError::invalid(format!(
                "param `bvh_order` must be ZXY or XYZ, got {:?}",
                p.bvh_order
            ))
        })?;
        let text = match (animation, skeleton) {
            (Some(a), _) => bvh_from_animation(a, order)?,
            (None, Some(s)) => bvh_from_skeleton(s, order)?,
            (None, None) => return Err(missing("bvh_path", "animation` or `skeleton")),
        };
        out.push((p.bvh_path.clone(), text.into_bytes()));
    }
    if !p.obj_dir.as_os_str().is_empty() {
        let (frames, triangles) = match (animation, sequence) {
            (Some(a), _) => (&a.vertices, &a.rig.mesh.triangles),
            (None, Some(s)) => (&s.frames, &s.mesh.triangles),
            (None, None) => return Err(missing("obj_dir", "animation` or `sequence")),
        };
        if frames.is_empty() {
            return Err(NodeError::invalid(
                "param `obj_dir` is set but the input has no frames",
            ));
        }
        for (t, f) in frames.iter().enumerate() {
            out.push((
                p.obj_dir.join(obj::frame_name(t)),
                obj::obj_text(f, triangles)?.into_bytes(),
            ));
        }
    }
    if !p.skel_path.as_os_str().is_empty() {
        let (joints, parents, weights) = match (animation, skeleton) {
            (Some(a), _) => (
                &a.rig.joints,
                &a.rig.parents,
                std::borrow::Cow::Borrowed(&a.rig.weights),
            ),
            (None, Some(s)) => {
                // Skeleton weights refer to bones; bone b stands for its child joint bones[b][1].
                let w = s
                    .weights
                    .iter()
                    .map(|ws| {
                        ws.iter()
                            .map(|&(b, w)| {
                                s.bones.get(b as usize).map(|bn| (bn[1], w)).ok_or_else(|| {
                                    NodeError::invalid(format!(
                                        "skeleton weight names bone {b} of {}",
                                        s.bones.len()
                                    ))
                                })
                            })
                            .collect::<Result<Vec<_>, _>>()
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                (&s.joints, &s.parents, std::borrow::Cow::Owned(w))
            }
            (None, None) => return Err(missing("skel_path", "animation` or `skeleton")),
        };
        if parents.len() != joints.len() {
            return Err(NodeError::invalid("joints and parents differ in length"));
        }
        let order = skel::file_order(parents)?;
        out.push((
            p.skel_path.clone(),
            skel::skel_text(joints, parents, &order).into_bytes(),
        ));
        out.push((
            skel::attachment_path(&p.skel_path),
            skel::attachment_text(&weights, parents, &order)?.into_bytes(),
        ));
    }
    Ok(out)
}

/// The Export node: writes glb / BVH / OBJ sequence / .skel + attachment files.
pub struct Export;

impl Node for Export {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "Export",
            2,
            "Sinks",
            "Writes the animated rig as glb (skin + animation), BVH, OBJ frames and Pinocchio .skel/attachment files.",
        )
        .optional_input(
            "animation",
            PortType::Animation,
            "the retargeted rig and its motion",
        )
        .optional_input(
            "skeleton",
            PortType::MotionSkeleton,
            "a skeleton with motion (BVH / .skel when no animation is connected)",
        )
        .optional_input(
            "sequence",
            PortType::MeshSequence,
            "a mesh sequence (OBJ frames when no animation is connected)",
        )
        .output("files", PortType::Files, "the files written")
        .params::<ExportParams>()
    }

    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: ExportParams = ctx.params()?;
        let animation = inputs.get_opt::<Animation>("animation")?;
        let skeleton = inputs.get_opt::<MotionSkeleton>("skeleton")?;
        let sequence = inputs.get_opt::<MeshSequence>("sequence")?;
        let todo = export_files(
            &p,
            animation.as_deref(),
            skeleton.as_deref(),
            sequence.as_deref(),
        )?;
        ctx.check_cancel()?;
        // All files are staged first and renamed together: a failure (a full disk) replaces none of them, and
        // the glb never appears beside a BVH of another run.
        let staged: Vec<(&Path, &[u8])> = todo
            .iter()
            .map(|(p, b)| (p.as_path(), b.as_slice()))
            .collect();
        write_atomic_all(&staged).map_err(|e| {
            let names: Vec<String> = todo.iter().map(|(p, _)| p.display().to_string()).collect();
            NodeError::invalid(format!("writing {}: {e}", names.join(", ")))
        })?;
        let mut files = Files::default();
        for (path, bytes) in &todo {
            ctx.wrote(path);
            files
                .files
                .push((path.display().to_string(), Digest::of(bytes).hex()));
        }
        ctx.progress(1.0, format!("wrote {} file(s)", todo.len()));
        Outputs::new().with("files", files)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(Export);
}

#[cfg(test)]
mod tests;

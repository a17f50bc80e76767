//! glTF 2.0 scene evaluation shared by the loaders and the exporter: reading a file and its buffers, the node
//! hierarchy with local TRS transforms, animation clips (STEP / LINEAR / CUBICSPLINE samplers, slerp for
//! rotations), morph targets and linear blend skinning with inverse bind matrices.
//!
//! Conventions follow the glTF 2.0 specification (§3.5 nodes, §3.7.3 skins, §3.8 animations):
//! - a node's local matrix is `T · R · S`; its world matrix is the product along the path from the scene root;
//! - a skinned vertex is `Σ_i w_i · (W(joint_i) · IBM_i) · v` — the skinned mesh node's own transform is
//!   ignored (the spec's rule); a vertex whose skin weights are all zero falls back to the mesh node's world
//!   transform;
//! - morphed positions are `base + Σ_k weight_k · Δ_k`, with the node's (animated) weights, else the mesh's
//!   default weights; morphing is applied before skinning.
//!
//! Every primitive of every mesh instance in the default scene (or all root nodes when the file has no scene) is
//! merged into one [`Mesh`](crate::types::Mesh) in world space, in a fixed order, so one topology serves all frames.
//!
//! Files: `asset.rs` (the file and its buffers, URI resolution), `hierarchy.rs` (TRS, poses, world matrices),
//! `animation.rs` (clips and their sampling), `scene.rs` (primitives, skins, morphing and skinning).

mod animation;
mod asset;
mod hierarchy;
mod scene;

pub use animation::{clips, sample_channel, sample_clip, slerp, Channel, Clip, Interp, Path3};
pub use asset::{import_buffers, open, resolve_uri, BufferError, GltfAsset, UriError};
pub use hierarchy::{node_parents, rest_pose, world_matrices, Pose, Trs};
pub use scene::{evaluate, read_scene, rest_mesh, Primitive, Scene, Skin};

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
pub(crate) mod tests;

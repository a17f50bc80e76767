//! Curve skeleton of an incomplete, tracked mesh: paper Sec. 4.1 (Transfer4D, Maheshwari & Narain), following
//! the paper's code (`run_pygel.py`, `find_connected_components2.py`, `estimate_joint_location.py`).
//!
//! 1. Split the frame-0 mesh into connected components; simplify components above `max_vertices` (vertex
//!    clustering on a grid; the paper uses quadric simplification to ≤ 8000 vertices).
//! 2. Skeletonize each component with local separators (Bærentzen & Rotenberg 2021; see
//!    [`local_separators`]); drop components whose skeleton has ≤ `min_component_nodes` nodes.
//! 3. Collapse every cycle into one node at the mean of its nodes.
//! 4. Prune leaf branches: a leaf whose path (through degree-2 nodes) reaches a junction within
//!    `prune_length` nodes, junction included, is removed and its vertices go to the junction.
//! 5. Place the nodes by Eq. 7 (ROSA-style, [`placement`]) instead of at set centroids.
//! 6. Link the separate skeleton pieces: candidate links join the nodes of vertices that are among each other's
//!    25 nearest neighbours in pixel space (camera given) or 3D; links are taken by increasing bone-length
//!    variation max_t ‖J_a(t) − J_b(t)‖ / min_t ‖J_a(t) − J_b(t)‖ over the trajectory (J(t) = node + mean
//!    displacement of its vertices), Kruskal-style, rejecting links with variation ≥ `max_link_variation` (4).
//! 7. Merge adjacent nodes closer than `merge_distance`.
//!
//! The output partitions every mesh vertex among the skeleton nodes (`vertex_node`, the sets S_i).
//!
//! Steps 1–2 are in `components.rs`, 3 in `cycles.rs`, 4 in `prune.rs`, 6 in `link.rs` and 7 in `merge.rs`; they
//! edit the working skeleton of `skel.rs`.

pub mod local_separators;
pub mod placement;

mod components;
mod cycles;
mod link;
mod merge;
mod prune;
mod skel;

use t4d_runtime::prelude::*;

use crate::types::{Camera, CurveSkeleton, Mesh, Trajectory, V3};
use components::{component_skeletons, fill_labels};
use cycles::collapse_cycles;
use link::{link_components, LinkSpace};
use merge::merge_close;
use placement::{place_nodes, PlacementWeights};
use prune::prune_leaves;

pub use components::cluster_vertices;

/// Options of [`curve_skeleton`] (the node's params).
#[derive(Clone, Debug)]
pub struct SkeletonOptions {
    pub quality_noise_level: f64,
    pub min_component_nodes: usize,
    pub prune_length: usize,
    pub merge_distance: f64,
    pub max_vertices: usize,
    pub max_link_variation: f64,
    pub link_neighbours: usize,
    pub placement: Option<PlacementWeights>,
    pub seed: u64,
}

impl Default for SkeletonOptions {
    fn default() -> Self {
        SkeletonOptions {
            quality_noise_level: 0.09,
            min_component_nodes: 6,
            prune_length: 3,
            merge_distance: 0.05,
            max_vertices: 8000,
            max_link_variation: 4.0,
            link_neighbours: 25,
            placement: Some(PlacementWeights::default()),
            seed: 1,
        }
    }
}

fn finite(p: &V3) -> bool {
    p.iter().all(|c| c.is_finite())
}

/// Check the inputs (clear errors instead of panics).
pub fn validate(mesh: &Mesh, traj: &Trajectory) -> Result<(), NodeError> {
    let n = mesh.positions.len();
    if n == 0 {
        return Err(NodeError::invalid("input `mesh` has no vertices"));
    }
    if mesh.triangles.is_empty() {
        return Err(NodeError::invalid("input `mesh` has no triangles"));
    }
    if let Some(t) = mesh
        .triangles
        .iter()
        .find(|t| t.iter().any(|&i| i as usize >= n))
    {
        return Err(NodeError::invalid(format!(
            "triangle {t:?} of `mesh` refers to a vertex ≥ {n}"
        )));
    }
    if mesh.positions.iter().any(|p| !finite(p)) {
        return Err(NodeError::invalid("`mesh` has non-finite vertex positions"));
    }
    if traj.positions.is_empty() {
        return Err(NodeError::invalid("input `trajectory` has no frames"));
    }
    for (t, f) in traj.positions.iter().enumerate() {
        if f.len() != n {
            return Err(NodeError::invalid(format!(
                "trajectory frame {t} has {} positions but the mesh has {n} vertices",
                f.len()
            )));
        }
        if f.iter().any(|p| !finite(p)) {
            return Err(NodeError::invalid(format!(
                "trajectory frame {t} has non-finite positions"
            )));
        }
    }
    Ok(())
}

/// The curve skeleton of a tracked (possibly incomplete, multi-component) mesh. See the module doc.
pub fn curve_skeleton(
    mesh: &Mesh,
    traj: &Trajectory,
    camera: Option<&Camera>,
    o: &SkeletonOptions,
) -> Result<CurveSkeleton, NodeError> {
    validate(mesh, traj)?;
    let n = mesh.positions.len();
    let (skel, mut labels) = component_skeletons(mesh, o);
    if skel.pos.is_empty() {
        return Err(NodeError::invalid(
            "no local separator found in any component of `mesh` (closed blob-like surface?)",
        ));
    }
    fill_labels(&mesh.positions, &mut labels);
    let mut s = skel;
    collapse_cycles(&mut s);
    prune_leaves(&mut s, o.prune_length);
    let mut s = s.compact(&mut labels);
    if let Some(w) = &o.placement {
        let normals = if mesh.normals.len() == n {
            mesh.normals.clone()
        } else {
            crate::geom::vertex_normals(mesh)
        };
        let edges = s.edges();
        s.pos = place_nodes(&s.pos, &edges, &mesh.positions, &normals, &labels, w);
    }
    let space = match camera {
        Some(cam) if mesh.pixel.len() == n && cam.width > 0 => LinkSpace::Pixel(
            mesh.pixel
                .iter()
                .map(|&p| [(p % cam.width) as f64, (p / cam.width) as f64])
                .collect(),
        ),
        Some(cam) => {
            let inv = cam
                .cam_to_world
                .try_inverse()
                .unwrap_or_else(crate::types::M4::identity);
            LinkSpace::Pixel(
                mesh.positions
                    .iter()
                    .map(|p| {
                        let q = inv.transform_point(&nalgebra::Point3::from(*p)).coords;
                        let (u, v, _) = cam.project(&q);
                        if u.is_finite() && v.is_finite() {
                            [u, v]
                        } else {
                            [0.0, 0.0]
                        }
                    })
                    .collect(),
            )
        }
        None => LinkSpace::Space(mesh.positions.iter().map(|p| (*p).into()).collect()),
    };
    link_components(&mut s, &labels, traj, &space, o);
    merge_close(&mut s, o.merge_distance);
    let s = s.compact(&mut labels);
    if labels.iter().any(|&l| l as usize >= s.pos.len()) {
        return Err(NodeError::Other(
            "internal error, a vertex lost its skeleton node".into(),
        ));
    }
    Ok(CurveSkeleton {
        edges: s.edges(),
        nodes: s.pos,
        vertex_node: labels,
    })
}

t4d_runtime::params! {
    /// Parameters of [`CurveSkeletonNode`].
    pub struct CurveSkeletonParams {
        quality_noise_level: f64 = 0.09, "local separators: min/max front component size ratio that counts as a split", range(0.001, 1.0);
        min_component_nodes: u32 = 6, "drop mesh components whose skeleton has at most this many nodes", range(0.0, 1000.0);
        prune_length: u32 = 3, "prune leaf branches of at most this many nodes (junction included)", range(0.0, 100.0);
        merge_distance: f64 = 0.05, "merge adjacent skeleton nodes closer than this", range(0.0, 100.0), unit("m");
        max_vertices: u32 = 8000, "simplify (vertex clustering) components with more vertices than this", range(100.0, 10000000.0);
        max_link_variation: f64 = 4.0, "reject component links whose length max/min ratio over time reaches this", range(1.0, 1000.0);
        link_neighbours: u32 = 25, "nearest neighbours (pixel space, or 3D without camera) for link candidates", range(1.0, 200.0);
        placement: bool = true, "place nodes by Eq. 7 (ROSA-style) instead of at set centroids";
        lambda_cpp: f64 = 0.8, "Eq. 7 weight of the closest-point-projection term", range(0.0, 1000.0);
        lambda_eucl: f64 = 0.2, "Eq. 7 weight of the Euclidean (centroid) term", range(0.0, 1000.0);
        lambda_smooth: f64 = 200.0, "Eq. 7 weight of the smoothness (edge length) term", range(0.0, 100000.0);
        reference_set_size: f64 = 1000.0, "Eq. 7 edge term divided by nodes × this instead of by vertices (0 = paper's literal 1/N)", range(0.0, 1000000.0);
        seed: u32 = 1, "seed of the separator seed shuffle and sampling", range(0.0, 4294967295.0);
    }
}

/// Node adapter of [`curve_skeleton`].
pub struct CurveSkeletonNode;

impl Node for CurveSkeletonNode {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "CurveSkeleton",
            1,
            "Skeleton",
            "Curve skeleton by local separators, with cycles collapsed, short branches pruned, components linked and ROSA-style placement (Sec. 4.1).",
        )
        .input("mesh", PortType::Mesh, "source mesh of frame 0 (may be incomplete and have several components)")
        .input("trajectory", PortType::Trajectory, "tracked vertex positions (frame 0 = the mesh)")
        .optional_input("camera", PortType::Camera, "camera of the capture: link candidates in pixel space")
        .output("skeleton", PortType::CurveSkeleton, "nodes, edges and the vertex partition")
        .params::<CurveSkeletonParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: CurveSkeletonParams = ctx.params()?;
        let mesh = inputs.get::<Mesh>("mesh")?;
        let traj = inputs.get::<Trajectory>("trajectory")?;
        let cam = inputs.get_opt::<Camera>("camera")?;
        let o = SkeletonOptions {
            quality_noise_level: p.quality_noise_level,
            min_component_nodes: p.min_component_nodes as usize,
            prune_length: p.prune_length as usize,
            merge_distance: p.merge_distance,
            max_vertices: p.max_vertices as usize,
            max_link_variation: p.max_link_variation,
            link_neighbours: p.link_neighbours as usize,
            placement: p.placement.then_some(PlacementWeights {
                cpp: p.lambda_cpp,
                eucl: p.lambda_eucl,
                smooth: p.lambda_smooth,
                reference_set_size: p.reference_set_size,
                ..Default::default()
            }),
            seed: p.seed as u64,
        };
        ctx.progress(0.0, "local separators");
        let s = curve_skeleton(&mesh, &traj, cam.as_deref(), &o)?;
        Outputs::new().with("skeleton", s)
    }
}

/// Register this module's node types.
pub fn register(r: &mut t4d_runtime::Registry) {
    r.register(CurveSkeletonNode);
}

#[cfg(test)]
mod tests;

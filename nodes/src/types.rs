//! The data that flows along t4d's wires: one Rust type per [`PortType`].
//!
//! Conventions (every node follows them):
//! - Scene units are metres for anything that came from a depth camera or `RenderDepth` (which rescales
//!   models to `object_size_m`); loaded models keep their file's units until a node rescales them.
//! - glTF conventions: +Y up, right-handed. Camera space is the usual pinhole one: +X right, +Y down, +Z forward
//!   (depth), so a pixel (u, v) with depth d back-projects to d·K⁻¹[u, v, 1].
//! - `f64` everywhere ([`V3`]); per-frame data is indexed `[frame][item]`.
//! - Skinning weights are sparse per vertex, sorted by decreasing weight, summing to 1.

use nalgebra::{Isometry3, Matrix3, Matrix4, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use t4d_runtime::{PortType, PortValue};

pub type V3 = Vector3<f64>;
pub type M3 = Matrix3<f64>;
pub type M4 = Matrix4<f64>;
pub type Iso3 = Isometry3<f64>;
pub type Quat = UnitQuaternion<f64>;

/// Pinhole intrinsics, plus an optional camera-to-world transform.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Camera-to-world transform (identity when the world is the camera frame).
    pub cam_to_world: M4,
}

impl Camera {
    /// The paper's DT4D render intrinsics: 512×500, fx = fy = 443.677, cx = 256, cy = 250.
    pub fn transfer4d_default() -> Self {
        Camera {
            width: 512,
            height: 500,
            fx: 443.677,
            fy: 443.677,
            cx: 256.0,
            cy: 250.0,
            cam_to_world: M4::identity(),
        }
    }
    /// Eq. 1: the camera-space point of pixel (u, v) at depth `d` (metres).
    pub fn back_project(&self, u: f64, v: f64, d: f64) -> V3 {
        V3::new((u - self.cx) / self.fx * d, (v - self.cy) / self.fy * d, d)
    }
    /// Pixel coordinates and depth of a camera-space point.
    pub fn project(&self, p: &V3) -> (f64, f64, f64) {
        (
            self.fx * p.x / p.z + self.cx,
            self.fy * p.y / p.z + self.cy,
            p.z,
        )
    }
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// One depth frame: row-major depth in metres (0 = no measurement) and an optional object mask.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthFrame {
    pub depth: Vec<f32>,
    /// Object mask (non-zero = object), same size as `depth`.
    pub mask: Option<Vec<u8>>,
}

/// Per-pixel ground truth of one frame of a synthetic render, stored sparsely for object pixels only: pixel
/// `pixel[i]` (row-major, increasing) sees triangle `triangle[i]` of the rendered mesh at barycentric
/// coordinates `bary[i]` = (w1, w2), w0 = 1 − w1 − w2.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PixelTruth {
    pub pixel: Vec<u32>,
    pub triangle: Vec<u32>,
    pub bary: Vec<[f32; 2]>,
}

impl PixelTruth {
    /// Sparse truth from dense per-pixel arrays (`u32::MAX` = background).
    pub fn from_dense(triangle: &[u32], bary: &[[f32; 2]]) -> Self {
        let mut t = PixelTruth::default();
        for (i, (&tri, &b)) in triangle.iter().zip(bary).enumerate() {
            if tri != u32::MAX {
                t.pixel.push(i as u32);
                t.triangle.push(tri);
                t.bary.push(b);
            }
        }
        t
    }

    /// (triangle, barycentrics) seen at a pixel, `None` for background.
    pub fn at(&self, pixel: usize) -> Option<(u32, [f32; 2])> {
        let i = self.pixel.binary_search(&(pixel as u32)).ok()?;
        Some((self.triangle[i], self.bary[i]))
    }
}

/// Ground truth that `RenderDepth` attaches to its video.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RenderTruth {
    /// Per frame, per pixel.
    pub pixels: Vec<PixelTruth>,
    /// The rendered mesh's triangles (indices into the source MeshSequence's vertices).
    pub triangles: Vec<[u32; 3]>,
    /// Model-to-camera transform applied to the source MeshSequence (scale to `object_size_m`, then camera pose).
    pub model_to_camera: M4,
}

/// A depth video: frames, intrinsics, frame rate, and (for renders) ground truth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthVideo {
    pub camera: Camera,
    pub fps: f64,
    pub frames: Vec<DepthFrame>,
    pub truth: Option<RenderTruth>,
}

/// A triangle mesh.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Mesh {
    pub positions: Vec<V3>,
    pub triangles: Vec<[u32; 3]>,
    /// Per-vertex normals, if known.
    pub normals: Vec<V3>,
    /// For meshes back-projected from depth: the pixel (row-major index y·width + x) of each vertex.
    pub pixel: Vec<u32>,
}

/// A fixed-topology animated mesh (also the ground truth for evaluation).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeshSequence {
    /// Topology and the frame-0 positions.
    pub mesh: Mesh,
    /// Vertex positions per frame (`frames[0]` equals `mesh.positions`).
    pub frames: Vec<Vec<V3>>,
    pub fps: f64,
}

/// One point cloud per frame, in the camera/world frame of the capture.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PointCloud {
    pub points: Vec<V3>,
    pub normals: Vec<V3>,
    /// Pixel index of each point (row-major), when it came from a depth image.
    pub pixel: Vec<u32>,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PointClouds {
    pub frames: Vec<PointCloud>,
    pub fps: f64,
    /// Camera of the capture (for pixel-space reasoning); `None` for clouds not from a depth camera.
    pub camera: Option<Camera>,
}

/// Sparse per-vertex weights: `(index, weight)` sorted by decreasing weight, summing to 1.
pub type SparseWeights = Vec<Vec<(u32, f64)>>;

/// Embedded deformation graph (Sumner et al. 2007) over a mesh.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DeformGraph {
    /// Node positions (rest pose).
    pub nodes: Vec<V3>,
    /// The mesh vertex each node was sampled at.
    pub node_vertex: Vec<u32>,
    /// Per node: neighbour nodes with edge weights.
    pub edges: Vec<Vec<(u32, f64)>>,
    /// Per node (or empty): links to nodes of other components of the graph, with weights. Unlike `edges` they
    /// only hold while one of their nodes is unseen, so that a part the capture shows detached (a far leg)
    /// follows its surroundings while hidden and moves freely while seen
    /// ([`crate::deform_graph::link_islands`]).
    #[serde(default)]
    pub links: Vec<Vec<(u32, f64)>>,
    /// Per mesh vertex: ≤ 4 nodes with normalised weights (Eq. 3).
    pub vertex_weights: SparseWeights,
    /// Node coverage σ used for the weights.
    pub sigma: f64,
}

/// Registration statistics of one frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FrameStats {
    /// RMS point-to-point distance of accepted correspondences after the last iteration.
    pub residual: f64,
    /// Final value of the energy.
    pub energy: f64,
    pub iterations: u32,
    /// Fraction of sampled source vertices with an accepted correspondence.
    pub inlier_fraction: f64,
    pub converged: bool,
}

/// Tracked positions of the source mesh's vertices over time (Eq. 2), plus per-frame node transforms.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// `positions[t][v]`; frame 0 is the source mesh itself.
    pub positions: Vec<Vec<V3>>,
    /// `node_rotations[t][n]`, `node_translations[t][n]`: deformation-graph node transforms per frame.
    pub node_rotations: Vec<Vec<M3>>,
    pub node_translations: Vec<Vec<V3>>,
    pub stats: Vec<FrameStats>,
    pub fps: f64,
}

/// A curve skeleton: nodes, edges, and the vertex partition S_i (vertex → node).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CurveSkeleton {
    pub nodes: Vec<V3>,
    pub edges: Vec<[u32; 2]>,
    /// Per mesh vertex: the skeleton node whose set it belongs to.
    pub vertex_node: Vec<u32>,
}

/// A rooted joint tree with motion and skinning: the common output of every skeletonizer.
///
/// Bone `b` goes from joint `bones[b][0]` (the parent end) to joint `bones[b][1]`; every non-root joint is the
/// child end of exactly one bone. Skinning weights refer to bones.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MotionSkeleton {
    /// Joint positions at frame 0 (rest).
    pub joints: Vec<V3>,
    /// Parent joint of each joint; `None` for the root.
    pub parents: Vec<Option<u32>>,
    pub bones: Vec<[u32; 2]>,
    /// `joint_positions[t][j]` (Eq. 14).
    pub joint_positions: Vec<Vec<V3>>,
    /// `bone_transforms[t][b]`: rigid motion of bone `b` from frame 0 to frame t.
    pub bone_transforms: Vec<Vec<Iso3>>,
    /// Per source vertex: bone weights (≤ 4, non-negative, sum 1).
    pub weights: SparseWeights,
    /// The source vertices at rest (frame 0), which the weights refer to.
    pub rest_vertices: Vec<V3>,
    pub fps: f64,
}

impl MotionSkeleton {
    pub fn root(&self) -> Option<usize> {
        self.parents.iter().position(|p| p.is_none())
    }
    pub fn frames(&self) -> usize {
        self.joint_positions.len()
    }
}

/// A skeleton embedded in a target mesh, with skinning weights.
///
/// Bone convention (shared by `Embed`, `Retarget`, `Export`): rig joint `j` with parent `p` stands for the
/// *bone* p→j. Its head is `head(j) = joints[p]` (for the root, `joints[root]`). Joint `j` carries the rotation
/// of that bone about its head, so the children of a junction rotate independently. At frame t:
///
/// `W_root(t) = T(joints[root] + root_translation[t]) · R_root(t)`,
/// `W_j(t) = W_p(t) · T(head(j) − head(p)) · R_j(t)`,
///
/// a vertex weighted to `j` moves by `W_j(t) · T(−head(j))` (LBS over its ≤ 4 joints), and the position of joint
/// `j` at frame t is `W_j(t) · (joints[j] − head(j))`. In glTF, node `j` sits at `head(j)` (translation
/// `head(j) − head(p)`), its inverse bind matrix is `T(−head(j))`, and its animated rotation is `R_j(t)`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Rig {
    /// The target mesh (as given: not welded, so that export keeps its layout).
    pub mesh: Mesh,
    /// Embedded joint positions in the target mesh's frame.
    pub joints: Vec<V3>,
    pub parents: Vec<Option<u32>>,
    /// For each rig joint, the source MotionSkeleton joint it stands for.
    pub source_joint: Vec<u32>,
    /// Source joints that were embedded (true) or dropped by partial matching (false).
    pub embedded: Vec<bool>,
    /// Per target vertex: rig-joint weights (the vertex follows joint j's bone, see above), ≤ 4, sum 1.
    pub weights: SparseWeights,
}

/// A rig animated over frames.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Animation {
    pub rig: Rig,
    pub fps: f64,
    /// `local_rotations[t][j]`: `R_j(t)` of the bone convention on [`Rig`] (identity = rest pose).
    pub local_rotations: Vec<Vec<Quat>>,
    /// Root translation per frame, relative to rest.
    pub root_translation: Vec<V3>,
    /// `joint_offsets[t][j]`: translation added to joint j's rest offset `head(j) − head(p)` (in the parent's
    /// frame) at frame t; empty = none (a rotations-only rig, the default of `Retarget`). Retarget's `rigid`
    /// mode moves every bone by its source bone's rigid motion, which needs them.
    #[serde(default)]
    pub joint_offsets: Vec<Vec<V3>>,
    /// World joint positions per frame.
    pub joint_positions: Vec<Vec<V3>>,
    /// Deformed target vertices per frame (LBS).
    pub vertices: Vec<Vec<V3>>,
}

/// Named numbers and series.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub values: std::collections::BTreeMap<String, f64>,
    pub series: std::collections::BTreeMap<String, Vec<f64>>,
}

fn extent(points: &[V3]) -> f64 {
    crate::geom::bbox_diagonal(points)
}

impl PortValue for Camera {
    const PORT: PortType = PortType::Camera;
    fn summary(&self) -> String {
        format!(
            "{}×{} fx {:.1} fy {:.1}",
            self.width, self.height, self.fx, self.fy
        )
    }
}
impl PortValue for DepthVideo {
    const PORT: PortType = PortType::DepthVideo;
    fn summary(&self) -> String {
        format!(
            "{} frames {}×{} @ {} fps{}",
            self.frames.len(),
            self.camera.width,
            self.camera.height,
            self.fps,
            if self.truth.is_some() {
                ", with ground truth"
            } else {
                ""
            }
        )
    }
}
impl PortValue for Mesh {
    const PORT: PortType = PortType::Mesh;
    fn summary(&self) -> String {
        format!(
            "{} vertices, {} triangles, extent {:.3}",
            self.positions.len(),
            self.triangles.len(),
            extent(&self.positions)
        )
    }
}
impl PortValue for MeshSequence {
    const PORT: PortType = PortType::MeshSequence;
    fn summary(&self) -> String {
        format!(
            "{} frames of {} vertices @ {} fps",
            self.frames.len(),
            self.mesh.positions.len(),
            self.fps
        )
    }
}
impl PortValue for PointClouds {
    const PORT: PortType = PortType::PointClouds;
    fn summary(&self) -> String {
        let n: usize = self.frames.iter().map(|f| f.points.len()).sum();
        format!(
            "{} frames, {} points on average",
            self.frames.len(),
            n / self.frames.len().max(1)
        )
    }
}
impl PortValue for DeformGraph {
    const PORT: PortType = PortType::DeformGraph;
    fn summary(&self) -> String {
        let e: usize = self.edges.iter().map(Vec::len).sum();
        let l: usize = self.links.iter().map(Vec::len).sum();
        let links = if l > 0 {
            format!(", {} island links", l / 2)
        } else {
            String::new()
        };
        format!(
            "{} nodes, {} edges{links}, σ {}",
            self.nodes.len(),
            e / 2,
            self.sigma
        )
    }
}
impl PortValue for Trajectory {
    const PORT: PortType = PortType::Trajectory;
    fn summary(&self) -> String {
        let worst = self.stats.iter().map(|s| s.residual).fold(0.0, f64::max);
        format!(
            "{} frames of {} vertices, worst residual {:.4}",
            self.positions.len(),
            self.positions.first().map_or(0, Vec::len),
            worst
        )
    }
}
impl PortValue for CurveSkeleton {
    const PORT: PortType = PortType::CurveSkeleton;
    fn summary(&self) -> String {
        format!("{} nodes, {} edges", self.nodes.len(), self.edges.len())
    }
}
impl PortValue for MotionSkeleton {
    const PORT: PortType = PortType::MotionSkeleton;
    fn summary(&self) -> String {
        format!(
            "{} joints, {} bones, {} frames",
            self.joints.len(),
            self.bones.len(),
            self.frames()
        )
    }
}
impl PortValue for Rig {
    const PORT: PortType = PortType::Rig;
    fn summary(&self) -> String {
        let e = self.embedded.iter().filter(|b| **b).count();
        format!(
            "{} joints ({} of {} source joints embedded), {} vertices",
            self.joints.len(),
            e,
            self.embedded.len(),
            self.mesh.positions.len()
        )
    }
}
impl PortValue for Animation {
    const PORT: PortType = PortType::Animation;
    fn summary(&self) -> String {
        format!(
            "{} frames @ {} fps, {} joints",
            self.local_rotations.len(),
            self.fps,
            self.rig.joints.len()
        )
    }
}
impl PortValue for Metrics {
    const PORT: PortType = PortType::Metrics;
    fn summary(&self) -> String {
        self.values
            .iter()
            .map(|(k, v)| format!("{k} {v:.4}"))
            .collect::<Vec<_>>()
            .join(", ")
    }
    /// The values by name (not the series): reports, and a disk-cache hit (which keeps them in its manifest),
    /// read them without decoding the value. A value that is not finite is `null`.
    fn details(&self) -> Option<serde_json::Value> {
        serde_json::to_value(&self.values).ok()
    }
}

impl Metrics {
    /// The values of a metrics output from what is known of it without its data ([`PortValue::details`]; the
    /// series stay empty).
    pub fn from_meta(meta: &t4d_runtime::OutputMeta) -> Option<Metrics> {
        if meta.ty != PortType::Metrics {
            return None;
        }
        let values = meta
            .details
            .as_deref()?
            .as_object()?
            .iter()
            .map(|(k, v)| (k.clone(), v.as_f64().unwrap_or(f64::NAN)))
            .collect();
        Some(Metrics {
            values,
            series: Default::default(),
        })
    }
}

/// Register every value type with the runtime (for disk-cache decoding).
pub fn register(r: &mut t4d_runtime::Registry) {
    r.register_value::<Camera>();
    r.register_value::<DepthVideo>();
    r.register_value::<Mesh>();
    r.register_value::<MeshSequence>();
    r.register_value::<PointClouds>();
    r.register_value::<DeformGraph>();
    r.register_value::<Trajectory>();
    r.register_value::<CurveSkeleton>();
    r.register_value::<MotionSkeleton>();
    r.register_value::<Rig>();
    r.register_value::<Animation>();
    r.register_value::<Metrics>();
}

//! Registration accuracy against a synthetic render's ground truth.
//!
//! Every vertex of the source mesh was back-projected from a pixel of the source frame; the render's per-pixel
//! truth (triangle + barycentrics of the model surface seen there) gives that surface point, and evaluating the
//! same triangle and barycentrics on frame t of the rendered MeshSequence gives where the point truly is at frame
//! t. The error of a frame is the mean distance between tracked ([`Trajectory`]) and true positions, reported
//! in scene units and as a percentage of the object's bounding-box diagonal (issue 4's acceptance measure).

use t4d_runtime::prelude::*;

use crate::geom::bbox_diagonal;
use crate::render_depth::{transform_point, truth_point};
use crate::types::{DepthVideo, Mesh, MeshSequence, Metrics, RenderTruth, Trajectory, M4, V3};

/// Per-frame mean and max tracking error (scene units) and the object's bbox diagonal.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackingErrors {
    pub mean: Vec<f64>,
    pub max: Vec<f64>,
    /// Per-frame 90th percentile of the vertices' errors: a lost limb is a few per cent of the captured pixels,
    /// so it hardly moves the mean, but it shows here.
    pub p90: Vec<f64>,
    pub diagonal: f64,
    /// Vertices with a ground-truth surface point (the others are skipped).
    pub vertices_measured: usize,
}

/// The render's truth for the vertices of a back-projected mesh: the surface point each vertex was
/// back-projected from, at any frame of the rendered sequence, in the mesh's frame.
struct VertexTruth<'a> {
    truth: &'a RenderTruth,
    mesh: &'a Mesh,
    cam_to_world: Option<&'a M4>,
    source_frame: usize,
}

impl<'a> VertexTruth<'a> {
    fn new(
        mesh: &'a Mesh,
        video: &'a DepthVideo,
        source_frame: usize,
        world_frame: bool,
    ) -> Result<Self, NodeError> {
        let truth = video.truth.as_ref().ok_or_else(|| {
            NodeError::invalid(
                "the depth video has no render ground truth (connect a RenderDepth video)",
            )
        })?;
        if mesh.pixel.len() != mesh.positions.len() {
            return Err(NodeError::invalid(
                "the source mesh has no pixel indices (it must come from BackProject)",
            ));
        }
        Ok(VertexTruth {
            truth,
            mesh,
            cam_to_world: world_frame.then_some(&video.camera.cam_to_world),
            source_frame,
        })
    }

    /// Where vertex `v`'s surface point is in `frame` (a frame of the rendered sequence), if it has one.
    fn point(&self, frame: &[V3], v: usize) -> Option<V3> {
        truth_point(
            frame,
            self.truth,
            self.source_frame,
            self.mesh.pixel[v] as usize,
        )
        .map(|p| self.scene(p))
    }

    /// A camera-frame point in the mesh's frame.
    fn scene(&self, p: V3) -> V3 {
        match self.cam_to_world {
            Some(m) => transform_point(m, &p),
            None => p,
        }
    }
}

/// Compare a trajectory of a back-projected source mesh with the render's ground truth. `source_frame` is the
/// frame the mesh was back-projected from; positions are compared in the frame the mesh lives in (world when
/// `world_frame`, i.e. through `video.camera.cam_to_world`, else camera).
pub fn tracking_errors(
    traj: &Trajectory,
    mesh: &Mesh,
    video: &DepthVideo,
    seq: &MeshSequence,
    source_frame: usize,
    world_frame: bool,
) -> Result<TrackingErrors, NodeError> {
    let vt = VertexTruth::new(mesh, video, source_frame, world_frame)?;
    let n_frames = traj
        .positions
        .len()
        .min(seq.frames.len().saturating_sub(source_frame));
    if n_frames == 0 {
        return Err(NodeError::invalid("no frames to compare"));
    }
    let verts: Vec<usize> = (0..mesh.positions.len())
        .filter(|&v| vt.point(&seq.frames[source_frame], v).is_some())
        .collect();
    if verts.is_empty() {
        return Err(NodeError::invalid(
            "no source vertex has a ground-truth surface point",
        ));
    }
    let frame0: Vec<V3> = seq.frames[source_frame]
        .iter()
        .map(|p| vt.scene(transform_point(&vt.truth.model_to_camera, p)))
        .collect();
    let diagonal = bbox_diagonal(&frame0);
    let mut mean = Vec::with_capacity(n_frames);
    let mut max = Vec::with_capacity(n_frames);
    let mut p90 = Vec::with_capacity(n_frames);
    let mut errors = Vec::with_capacity(verts.len());
    for t in 0..n_frames {
        let tracked = &traj.positions[t];
        if tracked.len() != mesh.positions.len() {
            return Err(NodeError::invalid(format!(
                "trajectory frame {t} has {} vertices, the mesh {}",
                tracked.len(),
                mesh.positions.len()
            )));
        }
        let (mut sum, mut worst) = (0.0, 0.0f64);
        errors.clear();
        for &v in &verts {
            let Some(p) = vt.point(&seq.frames[source_frame + t], v) else {
                continue;
            };
            let d = (tracked[v] - p).norm();
            sum += d;
            worst = worst.max(d);
            errors.push(d);
        }
        mean.push(sum / verts.len() as f64);
        max.push(worst);
        p90.push(quantile(&mut errors, 0.9));
    }
    Ok(TrackingErrors {
        mean,
        max,
        p90,
        diagonal,
        vertices_measured: verts.len(),
    })
}

/// The `q` quantile (nearest rank, 0 ≤ q ≤ 1) of `v` (reordered); 0 when empty.
fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    let (_, x, _) = v.select_nth_unstable_by(k, f64::total_cmp);
    *x
}

t4d_runtime::params! {
    /// Parameters of [`TrackingError`].
    pub struct TrackingErrorParams {
        source_frame: u32 = 0, "frame the source mesh was back-projected from (BackProject's source_frame)", range(0.0, 1e6);
        world_frame: bool = true, "the mesh is in world coordinates (BackProject's world_frame)";
    }
}

/// Mean distance between tracked and true source-vertex positions per frame (needs a RenderDepth video).
pub struct TrackingError;

impl Node for TrackingError {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "TrackingError",
            2,
            "Evaluation",
            "Registration accuracy: per-frame mean distance between tracked and true source-vertex positions, from a render's ground truth.",
        )
        .input("trajectory", PortType::Trajectory, "tracked source vertices (NICP)")
        .input("mesh", PortType::Mesh, "the source mesh (BackProject)")
        .input("video", PortType::DepthVideo, "the rendered depth video with ground truth (RenderDepth)")
        .input("truth", PortType::MeshSequence, "the rendered MeshSequence")
        .output("metrics", PortType::Metrics, "mean_error, worst_frame_error, p90_error (mean over frames of the per-frame 90th percentile), worst_frame_p90; *_pct of the bbox diagonal; per-frame series")
        .params::<TrackingErrorParams>()
    }

    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: TrackingErrorParams = ctx.params()?;
        let traj = inputs.get::<Trajectory>("trajectory")?;
        let mesh = inputs.get::<Mesh>("mesh")?;
        let video = inputs.get::<DepthVideo>("video")?;
        let seq = inputs.get::<MeshSequence>("truth")?;
        let e = tracking_errors(
            &traj,
            &mesh,
            &video,
            &seq,
            p.source_frame as usize,
            p.world_frame,
        )?;
        let pct: Vec<f64> = e
            .mean
            .iter()
            .map(|m| 100.0 * m / e.diagonal.max(f64::MIN_POSITIVE))
            .collect();
        let mut m = Metrics::default();
        let mean_all = e.mean.iter().sum::<f64>() / e.mean.len() as f64;
        let worst = e.mean.iter().copied().fold(0.0, f64::max);
        m.values.insert("mean_error".into(), mean_all);
        m.values.insert("worst_frame_error".into(), worst);
        m.values.insert(
            "mean_error_pct".into(),
            100.0 * mean_all / e.diagonal.max(f64::MIN_POSITIVE),
        );
        m.values.insert(
            "worst_frame_error_pct".into(),
            100.0 * worst / e.diagonal.max(f64::MIN_POSITIVE),
        );
        let p90_all = e.p90.iter().sum::<f64>() / e.p90.len() as f64;
        let p90_worst = e.p90.iter().copied().fold(0.0, f64::max);
        for (name, v) in [("p90_error", p90_all), ("worst_frame_p90", p90_worst)] {
            m.values.insert(name.into(), v);
            m.values.insert(
                format!("{name}_pct"),
                100.0 * v / e.diagonal.max(f64::MIN_POSITIVE),
            );
        }
        m.values.insert("diagonal".into(), e.diagonal);
        m.values
            .insert("vertices_measured".into(), e.vertices_measured as f64);
        m.series.insert("error".into(), e.mean);
        m.series.insert("max_error".into(), e.max);
        m.series.insert("error_pct".into(), pct);
        m.series.insert("p90_error".into(), e.p90);
        Outputs::new().with("metrics", m)
    }
}

/// The true trajectory of a back-projected source mesh: each vertex follows the model surface point it was
/// back-projected from (the render's truth). It stands in for NICP to split a transfer's error into what
/// tracking costs and what the skeleton, embedding and retargeting cost (an oracle, for evaluation only).
/// Vertices without a truth point (none, in a noiseless render) follow the displacement of their nearest
/// vertex that has one.
pub fn true_trajectory(
    mesh: &Mesh,
    video: &DepthVideo,
    seq: &MeshSequence,
    source_frame: usize,
    world_frame: bool,
) -> Result<Trajectory, NodeError> {
    let vt = VertexTruth::new(mesh, video, source_frame, world_frame)?;
    let n_frames = video
        .frames
        .len()
        .min(seq.frames.len())
        .saturating_sub(source_frame);
    if n_frames == 0 {
        return Err(NodeError::invalid(
            "no frames: the video or the truth is shorter than source_frame",
        ));
    }
    let has: Vec<bool> = (0..mesh.positions.len())
        .map(|v| vt.point(&seq.frames[source_frame], v).is_some())
        .collect();
    let valid: Vec<usize> = (0..has.len()).filter(|&v| has[v]).collect();
    if valid.is_empty() {
        return Err(NodeError::invalid(
            "no source vertex has a ground-truth surface point",
        ));
    }
    // nearest vertex with a truth point, for the others
    let donor: Vec<usize> = if valid.len() == has.len() {
        (0..has.len()).collect()
    } else {
        let pts: Vec<[f64; 3]> = valid
            .iter()
            .map(|&v| {
                [
                    mesh.positions[v].x,
                    mesh.positions[v].y,
                    mesh.positions[v].z,
                ]
            })
            .collect();
        let tree: kiddo::ImmutableKdTree<f64, 3> = kiddo::ImmutableKdTree::new_from_slice(&pts)
            .map_err(|e| NodeError::Other(format!("kd-tree: {e:?}")))?;
        (0..has.len())
            .map(|v| {
                if has[v] {
                    v
                } else {
                    let p = mesh.positions[v];
                    let r = tree
                        .query(&[p.x, p.y, p.z])
                        .nearest_one::<kiddo::SquaredEuclidean<f64>>()
                        .execute();
                    valid[r.item as usize]
                }
            })
            .collect()
    };
    let mut positions = Vec::with_capacity(n_frames);
    for t in 0..n_frames {
        let frame = &seq.frames[source_frame + t];
        let pos: Vec<V3> = (0..has.len())
            .map(|v| {
                let d = donor[v];
                match vt.point(frame, d) {
                    Some(p) if d == v => p,
                    Some(p) => mesh.positions[v] + (p - mesh.positions[d]),
                    None => mesh.positions[v],
                }
            })
            .collect();
        positions.push(pos);
    }
    Ok(Trajectory {
        stats: vec![Default::default(); positions.len()],
        positions,
        node_rotations: Vec::new(),
        node_translations: Vec::new(),
        fps: video.fps,
    })
}

/// The render's true trajectory of the source mesh, in place of NICP (an oracle for evaluation).
pub struct TrueTrajectory;

impl Node for TrueTrajectory {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "TrueTrajectory",
            1,
            "Evaluation",
            "Oracle tracking: every back-projected source vertex follows its true surface point (render ground truth), in place of NICP, to tell tracking error from skeleton/retarget error.",
        )
        .input("mesh", PortType::Mesh, "the source mesh (BackProject)")
        .input("video", PortType::DepthVideo, "the rendered depth video with ground truth (RenderDepth)")
        .input("truth", PortType::MeshSequence, "the rendered MeshSequence")
        .output("trajectory", PortType::Trajectory, "true source-vertex positions per frame")
        .params::<TrackingErrorParams>()
    }

    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: TrackingErrorParams = ctx.params()?;
        let mesh = inputs.get::<Mesh>("mesh")?;
        let video = inputs.get::<DepthVideo>("video")?;
        let seq = inputs.get::<MeshSequence>("truth")?;
        let traj = true_trajectory(&mesh, &video, &seq, p.source_frame as usize, p.world_frame)?;
        Outputs::new().with("trajectory", traj)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(TrackingError);
    r.register(TrueTrajectory);
}

#[cfg(test)]
mod tests {
    use super::quantile;

    #[test]
    fn quantile_is_the_nearest_rank() {
        let mut v: Vec<f64> = (0..=10).rev().map(f64::from).collect();
        assert_eq!(quantile(&mut v, 0.9), 9.0);
        assert_eq!(quantile(&mut v, 0.0), 0.0);
        assert_eq!(quantile(&mut v, 1.0), 10.0);
        assert_eq!(quantile(&mut [], 0.5), 0.0);
    }
}

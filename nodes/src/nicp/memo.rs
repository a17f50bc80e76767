//! Tracking a sequence ([`track`], [`track_memo`]): each frame's result memoised under a key chained on the
//! previous frame's key, and the per-frame statistics.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use t4d_runtime::prelude::*;
use t4d_runtime::{Digest, KeyHasher};

use super::correspond::Corr;
use super::{
    extrapolate, validate_cloud, validate_inputs, NicpParams, NodeTransforms, Problem, Target,
    NODE_VERSION,
};
use crate::types::{DeformGraph, FrameStats, Mesh, PointClouds, Trajectory, V3};

/// One memoised frame: node transforms and stats.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct FrameRecord {
    transforms: NodeTransforms,
    stats: FrameStats,
}

fn digest_of<T: Serialize>(v: &T) -> Result<Digest, NodeError> {
    bincode::serialize(v)
        .map(|b| Digest::of(&b))
        .map_err(|e| NodeError::Other(format!("encoding for the cache key: {e}")))
}

/// What [`track_memo`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MemoReport {
    /// Frames registered in this call.
    pub computed: usize,
    /// Frames taken from the memo.
    pub reused: usize,
}

/// Track `mesh` through `clouds` (no memo).
pub fn track(
    mesh: &Mesh,
    graph: &DeformGraph,
    clouds: &PointClouds,
    p: &NicpParams,
) -> Result<Trajectory, NodeError> {
    track_memo(
        mesh,
        graph,
        clouds,
        p,
        &|_| None,
        &|_, _| {},
        &mut |_, _| Ok(()),
    )
    .map(|r| r.0)
}

/// Track `mesh` through `clouds`, memoising each frame through `get`/`put` under a key chained on the previous
/// frame's key: hash(node version, params, mesh, graph, this frame's cloud, previous key). `on_frame(t, T)` is
/// called before each frame (progress, cancellation).
pub fn track_memo(
    mesh: &Mesh,
    graph: &DeformGraph,
    clouds: &PointClouds,
    p: &NicpParams,
    get: &dyn Fn(&Digest) -> Option<Vec<u8>>,
    put: &dyn Fn(&Digest, &[u8]),
    on_frame: &mut dyn FnMut(usize, usize) -> Result<(), NodeError>,
) -> Result<(Trajectory, MemoReport), NodeError> {
    validate_tracking(mesh, graph, clouds, p)?;
    let camera_center = clouds.camera.as_ref().map(|c| {
        V3::new(
            c.cam_to_world[(0, 3)],
            c.cam_to_world[(1, 3)],
            c.cam_to_world[(2, 3)],
        )
    });
    let seq = Sequence {
        mesh,
        graph,
        clouds,
        p,
        camera_center,
    };
    let nn = graph.nodes.len();
    let mut base = KeyHasher::new();
    base.str("t4d/NICP").u64(NODE_VERSION as u64);
    // Every param, by name: a new param can never be left out of the per-frame keys.
    base.digest(&digest_of(&p.to_map())?)
        .digest(&digest_of(mesh)?)
        .digest(&digest_of(graph)?);

    let n_frames = clouds.frames.len();
    let mut problem: Option<Problem> = None;
    let mut report = MemoReport::default();
    let mut prev_key = Digest([0; 32]);
    let mut prev = NodeTransforms::identity(nn);
    let mut prev2: Option<NodeTransforms> = None;
    let mut traj = Trajectory {
        fps: clouds.fps,
        ..Default::default()
    };
    for (t, cloud) in clouds.frames.iter().enumerate() {
        on_frame(t, n_frames)?;
        let mut h = KeyHasher::new();
        h.digest(&base.finish())
            .digest(&digest_of(cloud)?)
            .digest(&prev_key);
        let key = h.finish();
        let cached = get(&key)
            .and_then(|b| bincode::deserialize::<FrameRecord>(&b).ok())
            .filter(|r| {
                r.transforms.rotations.len() == nn && r.transforms.translations.len() == nn
            });
        let rec = match cached {
            Some(r) => {
                report.reused += 1;
                r
            }
            None => {
                let rec = seq.register(&mut problem, t, &prev, prev2.as_ref())?;
                if let Ok(b) = bincode::serialize(&rec) {
                    put(&key, &b);
                }
                report.computed += 1;
                rec
            }
        };
        prev2 = Some(std::mem::replace(&mut prev, rec.transforms.clone()));
        prev_key = key;
        traj.stats.push(rec.stats);
        traj.node_rotations.push(rec.transforms.rotations);
        traj.node_translations.push(rec.transforms.translations);
    }
    traj.positions = deform_frames(mesh, graph, &traj);
    Ok((traj, report))
}

/// Check the inputs of [`track_memo`]: the mesh and graph, every frame's cloud, the finite params.
fn validate_tracking(
    mesh: &Mesh,
    graph: &DeformGraph,
    clouds: &PointClouds,
    p: &NicpParams,
) -> Result<(), NodeError> {
    validate_inputs(mesh, graph)?;
    if clouds.frames.is_empty() {
        return Err(NodeError::invalid("no point-cloud frames"));
    }
    for (t, c) in clouds.frames.iter().enumerate() {
        validate_cloud(t, c)?;
    }
    let check = |name: &str, v: f64| {
        if v.is_finite() {
            Ok(())
        } else {
            Err(NodeError::invalid(format!("param `{name}` is not finite")))
        }
    };
    check("w_point", p.w_point)?;
    check("w_plane", p.w_plane)?;
    check("w_arap", p.w_arap)?;
    check("max_distance", p.max_distance)?;
    check("huber", p.huber)?;
    Ok(())
}

/// What a tracked sequence is: the source mesh and graph, the clouds, the params and the camera's centre.
struct Sequence<'a> {
    mesh: &'a Mesh,
    graph: &'a DeformGraph,
    clouds: &'a PointClouds,
    p: &'a NicpParams,
    camera_center: Option<V3>,
}

impl<'a> Sequence<'a> {
    /// Register frame `t` (not in the memo), from the previous frames' transforms. The [`Problem`] is set up
    /// on the first frame registered.
    fn register(
        &self,
        problem: &mut Option<Problem<'a>>,
        t: usize,
        prev: &NodeTransforms,
        prev2: Option<&NodeTransforms>,
    ) -> Result<FrameRecord, NodeError> {
        let (clouds, p, camera_center) = (self.clouds, self.p, self.camera_center);
        let nn = self.graph.nodes.len();
        let cloud = &clouds.frames[t];
        if problem.is_none() {
            let mut pr = Problem::new(self.mesh, self.graph, p.samples)?;
            let t0 = Target::new(&clouds.frames[0], camera_center, 0, 0.0)?;
            pr.orient_normals(&t0, p.max_distance);
            *problem = Some(pr);
        }
        let pr = problem
            .as_ref()
            .ok_or_else(|| NodeError::Other("setup failed".into()))?;
        let mut target = Target::new(cloud, camera_center, t, p.normal_search)?;
        if p.w_free_space > 0.0
            || p.occlusion_gate
            || (p.island_visibility && p.w_island_body > 0.0)
        {
            target = target.with_view(cloud, clouds.camera.as_ref());
        }
        let rec = if t == 0 {
            // Frame 0 is the source frame: identity transforms, stats against its cloud.
            let x = NodeTransforms::identity(nn);
            let stats = pr.frame_stats(&target, &x, p, 0, true);
            FrameRecord {
                transforms: x,
                stats,
            }
        } else {
            let (x, stats) = match (prev2, p.predict) {
                (Some(p2), true) => pr.register_frame(&target, &extrapolate(p2, prev)?, p),
                _ => pr.register_frame_rescued(&target, prev, prev2, p)?,
            };
            FrameRecord {
                transforms: x,
                stats,
            }
        };
        Ok(rec)
    }
}

/// Vertex positions (Eq. 2) for every frame.
fn deform_frames(mesh: &Mesh, graph: &DeformGraph, traj: &Trajectory) -> Vec<Vec<V3>> {
    let weights = &graph.vertex_weights;
    let deform_all = |t: usize| -> Vec<V3> {
        let (rs, ts) = (&traj.node_rotations[t], &traj.node_translations[t]);
        mesh.positions
            .par_iter()
            .zip(weights.par_iter())
            .map(|(v, w)| {
                w.iter()
                    .map(|&(k, wt)| {
                        let g = graph.nodes[k as usize];
                        wt * (rs[k as usize] * (v - g) + g + ts[k as usize])
                    })
                    .sum()
            })
            .collect()
    };
    (0..traj.node_rotations.len()).map(deform_all).collect()
}

impl<'a> Problem<'a> {
    fn frame_stats(
        &self,
        target: &Target,
        x: &NodeTransforms,
        p: &NicpParams,
        iterations: u32,
        converged: bool,
    ) -> FrameStats {
        let corr = self.correspond(target, x, p);
        self.stats_for(x, &corr, p, iterations, converged)
    }

    pub(super) fn stats_for(
        &self,
        x: &NodeTransforms,
        corr: &[Option<Corr>],
        p: &NicpParams,
        iterations: u32,
        converged: bool,
    ) -> FrameStats {
        let d2: Vec<f64> = self
            .samples
            .par_iter()
            .zip(corr.par_iter())
            .with_min_len(256)
            .filter_map(|(s, c)| {
                c.as_ref().map(|c| {
                    (self.deform(&s.rest, &self.influences[s.lo..s.hi], x) - c.q).norm_squared()
                })
            })
            .collect();
        let residual = if d2.is_empty() {
            0.0
        } else {
            (d2.iter().sum::<f64>() / d2.len() as f64).sqrt()
        };
        FrameStats {
            residual,
            energy: self.energy_fwd(x, corr, p),
            iterations,
            inlier_fraction: d2.len() as f64 / self.samples.len().max(1) as f64,
            converged,
        }
    }
}

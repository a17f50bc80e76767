//! Animation clips of a glTF document read into memory ([`read_clip`]), sampled per channel, and the world
//! matrices of all nodes at a time ([`node_world_matrices`]).

use nalgebra::{Matrix4, UnitQuaternion, Vector3};
use t4d_runtime::NodeError;

use super::GltfData;

#[derive(Clone, Copy, PartialEq)]
pub(super) enum Prop {
    T,
    R,
    S,
}

#[derive(Clone, Copy, PartialEq)]
pub(super) enum Interp {
    Linear,
    Step,
    Cubic,
}

/// One animation channel, read into memory. For CUBICSPLINE `values` holds (in-tangent, value, out-tangent) per key.
pub(super) struct Track {
    pub(super) node: usize,
    pub(super) prop: Prop,
    pub(super) interp: Interp,
    pub(super) times: Vec<f32>,
    pub(super) values: Vec<[f32; 4]>,
}

/// The channels of one animation, ready to sample.
pub struct Clip {
    pub(super) tracks: Vec<Track>,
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

pub(super) fn sample_track(tr: &Track, t: f64) -> [f64; 4] {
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
pub(super) fn node_parents(doc: &gltf::Document) -> Vec<Option<usize>> {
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
    pub(super) fn resolve(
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

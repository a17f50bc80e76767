//! Animation clips (glTF §3.8): channels read into memory, STEP / LINEAR / CUBICSPLINE sampling, slerp for
//! rotations.

use nalgebra::{Quaternion, UnitQuaternion};
use t4d_runtime::NodeError;

use super::asset::GltfAsset;
use super::hierarchy::Pose;
use crate::types::{Quat, V3};

/// Which property a channel animates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Path3 {
    Translation,
    Rotation,
    Scale,
    Weights,
}

/// Keyframe interpolation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interp {
    Step,
    Linear,
    CubicSpline,
}

/// One animation channel with its keyframes read into memory.
#[derive(Clone, Debug)]
pub struct Channel {
    pub node: usize,
    pub path: Path3,
    pub interp: Interp,
    pub times: Vec<f64>,
    /// Per key: the value's components (3 for T/S, 4 for rotation as x, y, z, w, n for weights). For cubic
    /// splines each key holds `[in_tangent, value, out_tangent]` concatenated.
    pub values: Vec<Vec<f64>>,
}

/// An animation clip.
#[derive(Clone, Debug)]
pub struct Clip {
    pub name: String,
    pub channels: Vec<Channel>,
    pub start: f64,
    pub end: f64,
}

impl Clip {
    pub fn duration(&self) -> f64 {
        (self.end - self.start).max(0.0)
    }
}

/// Read every animation of the file.
pub fn clips(asset: &GltfAsset) -> Result<Vec<Clip>, NodeError> {
    use gltf::animation::util::ReadOutputs;
    use gltf::animation::{Interpolation, Property};
    crate::load_animated_mesh::accessors::check_animation_accessors(asset)
        .map_err(|e| asset.err(e))?;
    let get = asset.buffer_data();
    let mut out = Vec::new();
    for anim in asset.doc.animations() {
        let name = anim
            .name()
            .map(str::to_string)
            .unwrap_or_else(|| format!("animation{}", anim.index()));
        let mut channels = Vec::new();
        let (mut start, mut end) = (f64::INFINITY, f64::NEG_INFINITY);
        for ch in anim.channels() {
            let reader = ch.reader(get.clone());
            let times: Vec<f64> = reader
                .read_inputs()
                .ok_or_else(|| asset.err(format!("animation `{name}`: unreadable input times")))?
                .map(|t| t as f64)
                .collect();
            if times.is_empty() || times.iter().any(|t| !t.is_finite()) {
                return Err(asset.err(format!("animation `{name}`: empty or non-finite times")));
            }
            if times.windows(2).any(|w| w[1] < w[0]) {
                return Err(asset.err(format!("animation `{name}`: times are not increasing")));
            }
            let flat: Vec<Vec<f64>> = match reader.read_outputs() {
                Some(ReadOutputs::Translations(it)) => {
                    it.map(|v| v.iter().map(|x| *x as f64).collect()).collect()
                }
                Some(ReadOutputs::Scales(it)) => {
                    it.map(|v| v.iter().map(|x| *x as f64).collect()).collect()
                }
                Some(ReadOutputs::Rotations(it)) => it
                    .into_f32()
                    .map(|v| v.iter().map(|x| *x as f64).collect())
                    .collect(),
                Some(ReadOutputs::MorphTargetWeights(it)) => {
                    it.into_f32().map(|x| vec![x as f64]).collect()
                }
                None => {
                    return Err(asset.err(format!("animation `{name}`: unreadable output values")))
                }
            };
            let interp = match ch.sampler().interpolation() {
                Interpolation::Step => Interp::Step,
                Interpolation::Linear => Interp::Linear,
                Interpolation::CubicSpline => Interp::CubicSpline,
            };
            let path = match ch.target().property() {
                Property::Translation => Path3::Translation,
                Property::Rotation => Path3::Rotation,
                Property::Scale => Path3::Scale,
                Property::MorphTargetWeights => Path3::Weights,
            };
            let per_key_elems = if interp == Interp::CubicSpline { 3 } else { 1 };
            // Group the flat output elements into one Vec per key.
            let elems_per_key = flat.len() / times.len();
            if elems_per_key == 0
                || !flat.len().is_multiple_of(times.len())
                || !elems_per_key.is_multiple_of(per_key_elems)
            {
                return Err(asset.err(format!(
                    "animation `{name}`: {} output values for {} keys",
                    flat.len(),
                    times.len()
                )));
            }
            let values: Vec<Vec<f64>> = flat
                .chunks(elems_per_key)
                .map(|c| c.iter().flatten().copied().collect())
                .collect();
            if values.iter().flatten().any(|x| !x.is_finite()) {
                return Err(asset.err(format!("animation `{name}`: non-finite output values")));
            }
            start = start.min(times[0]);
            end = end.max(times[times.len() - 1]);
            channels.push(Channel {
                node: ch.target().node().index(),
                path,
                interp,
                times,
                values,
            });
        }
        if channels.is_empty() {
            start = 0.0;
            end = 0.0;
        }
        out.push(Clip {
            name,
            channels,
            start,
            end,
        });
    }
    Ok(out)
}

/// Shortest-path spherical linear interpolation of unit quaternions (never panics; falls back to nlerp when
/// nearly parallel).
pub fn slerp(a: &Quat, b: &Quat, u: f64) -> Quat {
    let (qa, mut qb) = (a.into_inner(), b.into_inner());
    let mut dot = qa.dot(&qb);
    if dot < 0.0 {
        qb = -qb;
        dot = -dot;
    }
    if dot > 0.9995 {
        return UnitQuaternion::new_normalize(qa * (1.0 - u) + qb * u);
    }
    let theta = dot.clamp(-1.0, 1.0).acos();
    let s = theta.sin();
    let q = qa * (((1.0 - u) * theta).sin() / s) + qb * ((u * theta).sin() / s);
    UnitQuaternion::new_normalize(q)
}

/// Sample one channel at time `t`: the value components (rotation as x, y, z, w).
pub fn sample_channel(ch: &Channel, t: f64) -> Vec<f64> {
    let n = ch.times.len();
    if n == 0 || ch.values.len() != n || ch.values.iter().any(|v| v.len() != ch.values[0].len()) {
        return Vec::new();
    }
    let cubic = ch.interp == Interp::CubicSpline;
    let width = if cubic {
        ch.values[0].len() / 3
    } else {
        ch.values[0].len()
    };
    let value = |k: usize| -> Vec<f64> {
        if cubic {
            ch.values[k][width..2 * width].to_vec()
        } else {
            ch.values[k].clone()
        }
    };
    if n == 1 || t <= ch.times[0] {
        return value(0);
    }
    if t >= ch.times[n - 1] {
        return value(n - 1);
    }
    // The last key with time <= t.
    let k = ch
        .times
        .partition_point(|&x| x <= t)
        .saturating_sub(1)
        .min(n - 2);
    let (t0, t1) = (ch.times[k], ch.times[k + 1]);
    let dt = t1 - t0;
    let u = if dt > 0.0 { (t - t0) / dt } else { 0.0 };
    let (a, b) = (value(k), value(k + 1));
    let mut out = match ch.interp {
        Interp::Step => a,
        Interp::Linear => {
            if ch.path == Path3::Rotation && a.len() == 4 {
                let q = slerp(&quat_xyzw(&a), &quat_xyzw(&b), u);
                let c = q.coords;
                return vec![c.x, c.y, c.z, c.w];
            }
            a.iter().zip(&b).map(|(x, y)| x + (y - x) * u).collect()
        }
        Interp::CubicSpline => {
            let out_tan = &ch.values[k][2 * width..3 * width];
            let in_tan = &ch.values[k + 1][..width];
            let (u2, u3) = (u * u, u * u * u);
            let (h00, h10, h01, h11) = (
                2.0 * u3 - 3.0 * u2 + 1.0,
                u3 - 2.0 * u2 + u,
                -2.0 * u3 + 3.0 * u2,
                u3 - u2,
            );
            (0..width)
                .map(|i| h00 * a[i] + h10 * dt * out_tan[i] + h01 * b[i] + h11 * dt * in_tan[i])
                .collect()
        }
    };
    if ch.path == Path3::Rotation && out.len() == 4 {
        let q = quat_xyzw(&out);
        let c = q.coords;
        out = vec![c.x, c.y, c.z, c.w];
    }
    out
}

fn quat_xyzw(v: &[f64]) -> Quat {
    UnitQuaternion::new_normalize(Quaternion::new(v[3], v[0], v[1], v[2]))
}

/// The pose of a clip at absolute time `t` (seconds, in the clip's own time line), starting from `rest`.
pub fn sample_clip(clip: &Clip, rest: &Pose, t: f64) -> Pose {
    let mut pose = rest.clone();
    for ch in &clip.channels {
        if ch.node >= pose.local.len() {
            continue;
        }
        let v = sample_channel(ch, t);
        let l = &mut pose.local[ch.node];
        match ch.path {
            Path3::Translation if v.len() >= 3 => l.t = V3::new(v[0], v[1], v[2]),
            Path3::Scale if v.len() >= 3 => l.s = V3::new(v[0], v[1], v[2]),
            Path3::Rotation if v.len() >= 4 => l.r = quat_xyzw(&v),
            Path3::Weights => pose.weights[ch.node] = v,
            _ => {}
        }
    }
    pose
}

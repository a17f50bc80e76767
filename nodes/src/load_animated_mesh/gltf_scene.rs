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
//! merged into one [`Mesh`] in world space, in a fixed order, so one topology serves all frames.

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Quaternion, Translation3, UnitQuaternion};
use t4d_runtime::NodeError;

use crate::types::{Mesh, Quat, M4, V3};

/// Why a URI of a glTF file may not be read ([`resolve_uri`]).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum UriError {
    #[error("URI `{0}`: only relative file names inside the asset's folder and data: URIs are supported")]
    Scheme(String),
    #[error("URI `{0}` is not valid UTF-8")]
    NotUtf8(String),
    #[error("URI `{0}` climbs out of the asset's folder")]
    ClimbsOut(String),
    #[error("URI `{0}` is an absolute path; only files inside the asset's folder are read")]
    Absolute(String),
    #[error("URI `{0}` names no file")]
    NoFile(String),
}

/// Why a buffer of a glTF document could not be loaded ([`import_buffers`]); `buffer` is its index.
#[derive(Debug, thiserror::Error)]
pub enum BufferError {
    #[error("buffer {0} refers to the glb BIN chunk, which is missing")]
    NoBinChunk(usize),
    #[error("buffer {buffer}: bad data URI: {error}")]
    DataUri { buffer: usize, error: gltf::Error },
    #[error("buffer {buffer}: external file `{uri}` needs the asset's folder")]
    NoFolder { buffer: usize, uri: String },
    #[error("buffer {buffer}: {error}")]
    Uri { buffer: usize, error: UriError },
    #[error("buffer {buffer}: cannot open `{uri}` ({}): {error}", file.display())]
    Open {
        buffer: usize,
        uri: String,
        file: PathBuf,
        error: std::io::Error,
    },
    #[error("buffer {buffer}: `{uri}` ({}) leads out of the asset's folder through a link", file.display())]
    Link {
        buffer: usize,
        uri: String,
        file: PathBuf,
    },
    #[error("buffer {buffer}: `{uri}`: {error}")]
    Read {
        buffer: usize,
        uri: String,
        error: NodeError,
    },
    #[error("buffer {buffer}: `{uri}` ({}) has {len} bytes but byteLength is {byte_length}", file.display())]
    ShortFile {
        buffer: usize,
        uri: String,
        file: PathBuf,
        len: u64,
        byte_length: usize,
    },
    #[error("buffer {buffer} has {len} bytes but byteLength is {byte_length}")]
    Short {
        buffer: usize,
        len: usize,
        byte_length: usize,
    },
}

/// A glTF document with its buffers loaded (images are not decoded).
pub struct GltfAsset {
    pub doc: gltf::Document,
    pub buffers: Vec<gltf::buffer::Data>,
    pub path: PathBuf,
    /// External files read (or looked for) besides `path`: the `.bin` buffers.
    pub files: Vec<PathBuf>,
}

/// Open a `.gltf` or `.glb` file and load its buffers (embedded, `.bin` beside it, or data URIs).
pub fn open(path: &Path) -> Result<GltfAsset, NodeError> {
    let bytes = crate::load_mesh::read_regular_file(path)?;
    // gltf-json 1.4's validator indexes `accessors[POSITION]` before checking the index exists, so a file whose
    // POSITION names a missing accessor panics inside the crate (found by tests/tests/fuzz.rs): check that first
    // on the unvalidated JSON, and contain any other panic of the validator.
    if position_names_a_missing_accessor(&bytes) {
        return Err(NodeError::io(
            path,
            "not a valid glTF/glb file: a POSITION attribute names an accessor that does not exist",
        ));
    }
    let parsed = std::panic::catch_unwind(|| gltf::Gltf::from_slice(&bytes)).map_err(|_| {
        NodeError::io(
            path,
            "not a valid glTF/glb file: a POSITION attribute names an accessor that does not exist",
        )
    })?;
    let g = parsed.map_err(|e| NodeError::io(path, format!("not a valid glTF/glb file: {e}")))?;
    let mut files = Vec::new();
    let buffers = import_buffers(&g.document, path.parent(), g.blob, &mut files)
        .map_err(|m| NodeError::io(path, m))?;
    Ok(GltfAsset {
        doc: g.document,
        buffers,
        path: path.to_path_buf(),
        files,
    })
}

/// Whether some primitive's POSITION names an accessor index beyond the file's accessors (JSON not validated).
fn position_names_a_missing_accessor(bytes: &[u8]) -> bool {
    let json: std::borrow::Cow<'_, [u8]> = if bytes.starts_with(b"glTF") {
        match gltf::Glb::from_slice(bytes) {
            Ok(glb) => glb.json,
            Err(_) => return false,
        }
    } else {
        std::borrow::Cow::Borrowed(bytes)
    };
    let Ok(root) = gltf::json::Root::from_slice(&json) else {
        return false;
    };
    let positions = gltf::json::validation::Checked::Valid(gltf::json::mesh::Semantic::Positions);
    root.meshes.iter().flat_map(|m| &m.primitives).any(|p| {
        p.attributes
            .get(&positions)
            .is_some_and(|i| i.value() >= root.accessors.len())
    })
}

/// Decode `%XX` escapes of a URI reference (glTF URIs are percent-encoded).
fn percent_decode(uri: &str) -> Option<String> {
    let b = uri.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = |c: u8| (c as char).to_digit(16);
        match (
            b[i],
            b.get(i + 1).copied().and_then(hex),
            b.get(i + 2).copied().and_then(hex),
        ) {
            (b'%', Some(h), Some(l)) => {
                out.push((h * 16 + l) as u8);
                i += 3;
            }
            (c, _, _) => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8(out).ok()
}

/// The file a relative URI names inside `base`, or why it may not be read: absolute paths, schemes other than
/// `data:`, and `..` climbing out of the asset's folder (also through symlinks) are refused.
pub fn resolve_uri(base: &Path, uri: &str) -> Result<PathBuf, UriError> {
    use std::path::Component;
    if uri.contains(':') {
        return Err(UriError::Scheme(uri.to_string()));
    }
    let rel = percent_decode(uri).ok_or_else(|| UriError::NotUtf8(uri.to_string()))?;
    let mut parts: Vec<&std::ffi::OsStr> = Vec::new();
    for c in Path::new(&rel).components() {
        match c {
            Component::Normal(n) => parts.push(n),
            Component::CurDir => {}
            Component::ParentDir => {
                if parts.pop().is_none() {
                    return Err(UriError::ClimbsOut(uri.to_string()));
                }
            }
            Component::RootDir | Component::Prefix(_) => {
                return Err(UriError::Absolute(uri.to_string()))
            }
        }
    }
    if parts.is_empty() {
        return Err(UriError::NoFile(uri.to_string()));
    }
    Ok(parts.iter().fold(base.to_path_buf(), |p, n| p.join(n)))
}

/// Load the buffers of a glTF document: the glb's BIN chunk, data URIs, or regular files inside `base` (the
/// asset's folder) holding at least the declared `byteLength`. Every external file is pushed on `files` before it
/// is read, found or not. The errors are for the asset's path to be added.
pub fn import_buffers(
    doc: &gltf::Document,
    base: Option<&Path>,
    mut blob: Option<Vec<u8>>,
    files: &mut Vec<PathBuf>,
) -> Result<Vec<gltf::buffer::Data>, BufferError> {
    let mut out = Vec::new();
    for buffer in doc.buffers() {
        let i = buffer.index();
        let mut data = match buffer.source() {
            gltf::buffer::Source::Bin => blob.take().ok_or(BufferError::NoBinChunk(i))?,
            gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
                gltf::buffer::Data::from_source(buffer.source(), None)
                    .map_err(|error| BufferError::DataUri { buffer: i, error })?
                    .0
            }
            gltf::buffer::Source::Uri(uri) => {
                let base = base.ok_or_else(|| BufferError::NoFolder {
                    buffer: i,
                    uri: uri.to_string(),
                })?;
                let file = resolve_uri(base, uri)
                    .map_err(|error| BufferError::Uri { buffer: i, error })?;
                files.push(file.clone());
                let folder = if base.as_os_str().is_empty() {
                    Path::new(".")
                } else {
                    base
                };
                let inside = match (file.canonicalize(), folder.canonicalize()) {
                    (Ok(f), Ok(b)) => f.starts_with(b),
                    (Err(error), _) | (_, Err(error)) => {
                        return Err(BufferError::Open {
                            buffer: i,
                            uri: uri.to_string(),
                            file,
                            error,
                        })
                    }
                };
                if !inside {
                    return Err(BufferError::Link {
                        buffer: i,
                        uri: uri.to_string(),
                        file,
                    });
                }
                let read = |error| BufferError::Read {
                    buffer: i,
                    uri: uri.to_string(),
                    error,
                };
                let len = crate::load_mesh::regular_file_len(&file).map_err(read)?;
                if len < buffer.length() as u64 {
                    return Err(BufferError::ShortFile {
                        buffer: i,
                        uri: uri.to_string(),
                        file,
                        len,
                        byte_length: buffer.length(),
                    });
                }
                crate::load_mesh::read_regular_file(&file).map_err(read)?
            }
        };
        if data.len() < buffer.length() {
            return Err(BufferError::Short {
                buffer: i,
                len: data.len(),
                byte_length: buffer.length(),
            });
        }
        // As gltf::import_buffers does: pad to a multiple of 4.
        while data.len() % 4 != 0 {
            data.push(0);
        }
        out.push(gltf::buffer::Data(data));
    }
    Ok(out)
}

impl GltfAsset {
    pub(crate) fn err(&self, msg: impl std::fmt::Display) -> NodeError {
        NodeError::io(&self.path, msg)
    }
    /// Buffer lookup closure for gltf readers.
    pub fn buffer_data<'s>(&'s self) -> impl Clone + Fn(gltf::Buffer<'_>) -> Option<&'s [u8]> + 's {
        move |b: gltf::Buffer<'_>| self.buffers.get(b.index()).map(|d| &d.0[..])
    }
}

/// A local transform: translation, rotation, non-uniform scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trs {
    pub t: V3,
    pub r: Quat,
    pub s: V3,
}

impl Default for Trs {
    fn default() -> Self {
        Trs {
            t: V3::zeros(),
            r: Quat::identity(),
            s: V3::repeat(1.0),
        }
    }
}

impl Trs {
    /// `T · R · S` as a 4×4 matrix.
    pub fn matrix(&self) -> M4 {
        Translation3::from(self.t).to_homogeneous()
            * self.r.to_homogeneous()
            * M4::new_nonuniform_scaling(&self.s)
    }
}

/// The animatable state of every node: local TRS and morph weights (empty = use the mesh's defaults).
#[derive(Clone, Debug, PartialEq)]
pub struct Pose {
    pub local: Vec<Trs>,
    pub weights: Vec<Vec<f64>>,
}

/// The rest pose: every node's TRS as stored (a `matrix` is decomposed) and its stored morph weights.
pub fn rest_pose(doc: &gltf::Document) -> Pose {
    let mut local = Vec::new();
    let mut weights = Vec::new();
    for n in doc.nodes() {
        let (t, r, s) = n.transform().decomposed();
        local.push(Trs {
            t: V3::new(t[0] as f64, t[1] as f64, t[2] as f64),
            r: UnitQuaternion::from_quaternion(Quaternion::new(
                r[3] as f64,
                r[0] as f64,
                r[1] as f64,
                r[2] as f64,
            )),
            s: V3::new(s[0] as f64, s[1] as f64, s[2] as f64),
        });
        weights.push(
            n.weights()
                .map(|w| w.iter().map(|x| *x as f64).collect())
                .unwrap_or_default(),
        );
    }
    Pose { local, weights }
}

/// Parent of every node (`None` for roots). Errors if a node has two parents or the hierarchy has a cycle.
pub fn node_parents(asset: &GltfAsset) -> Result<Vec<Option<usize>>, NodeError> {
    let n = asset.doc.nodes().len();
    let mut parents = vec![None; n];
    for node in asset.doc.nodes() {
        for c in node.children() {
            if parents[c.index()].is_some() {
                return Err(asset.err(format!("node {} has two parents", c.index())));
            }
            parents[c.index()] = Some(node.index());
        }
    }
    // Cycle check: walking up from any node must end within n steps.
    for start in 0..n {
        let (mut j, mut steps) = (start, 0);
        while let Some(p) = parents[j] {
            j = p;
            steps += 1;
            if steps > n {
                return Err(asset.err("the node hierarchy has a cycle"));
            }
        }
    }
    Ok(parents)
}

/// World matrices of every node for a pose (parents must come from [`node_parents`]).
pub fn world_matrices(parents: &[Option<usize>], pose: &Pose) -> Vec<M4> {
    let n = parents.len();
    let mut world: Vec<Option<M4>> = vec![None; n];
    for start in 0..n {
        // Collect the unresolved chain up to a resolved ancestor or a root, then resolve downwards.
        let mut chain = vec![start];
        let mut j = start;
        while world[j].is_none() && chain.len() <= n {
            match parents[j] {
                Some(p) if p < n && world[p].is_none() => {
                    chain.push(p);
                    j = p;
                }
                _ => break,
            }
        }
        for &k in chain.iter().rev() {
            if world[k].is_some() {
                continue;
            }
            let local = pose.local.get(k).copied().unwrap_or_default().matrix();
            world[k] = Some(
                match parents[k].and_then(|p| world.get(p).copied().flatten()) {
                    Some(pw) => pw * local,
                    None => local,
                },
            );
        }
    }
    world
        .into_iter()
        .map(|m| m.unwrap_or_else(M4::identity))
        .collect()
}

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
    super::accessors::check_animation_accessors(asset).map_err(|e| asset.err(e))?;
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

/// One primitive of one mesh instance, read into memory.
#[derive(Clone, Debug, Default)]
pub struct Primitive {
    /// The node that instantiates the mesh.
    pub node: usize,
    pub mesh: usize,
    /// Positions as stored (mesh space / bind space).
    pub positions: Vec<V3>,
    /// Triangles, indices into `positions`.
    pub triangles: Vec<[u32; 3]>,
    /// Per vertex: up to 4·sets (joint slot, weight) pairs with non-zero weight (slots index the skin's joints).
    pub skin_weights: Vec<Vec<(u16, f64)>>,
    /// Morph target position displacements (`[target][vertex]`).
    pub targets: Vec<Vec<V3>>,
    /// The mesh's default morph weights.
    pub default_weights: Vec<f64>,
    /// The skin of the instancing node.
    pub skin: Option<usize>,
}

/// A skin: joint nodes and inverse bind matrices.
#[derive(Clone, Debug)]
pub struct Skin {
    pub joints: Vec<usize>,
    pub inverse_bind: Vec<M4>,
}

/// Everything needed to evaluate the merged mesh of a file for any pose.
#[derive(Clone, Debug)]
pub struct Scene {
    pub parents: Vec<Option<usize>>,
    pub rest: Pose,
    pub primitives: Vec<Primitive>,
    pub skins: Vec<Skin>,
    pub node_names: Vec<String>,
}

impl Scene {
    /// Total vertex count of the merged mesh.
    pub fn vertex_count(&self) -> usize {
        self.primitives.iter().map(|p| p.positions.len()).sum()
    }
    /// Triangles of the merged mesh (indices into the concatenated primitive vertices).
    pub fn triangles(&self) -> Vec<[u32; 3]> {
        let mut out = Vec::new();
        let mut off = 0u32;
        for p in &self.primitives {
            out.extend(p.triangles.iter().map(|t| t.map(|i| i + off)));
            off += p.positions.len() as u32;
        }
        out
    }
    /// The stored positions of all primitives, concatenated (no transforms applied).
    pub fn stored_positions(&self) -> Vec<V3> {
        self.primitives
            .iter()
            .flat_map(|p| p.positions.iter().copied())
            .collect()
    }
}

/// Read the scene: the nodes reachable from the default scene (all roots when there is none), their mesh
/// primitives in triangle modes (points and lines are skipped), skins and the rest pose.
pub fn read_scene(asset: &GltfAsset) -> Result<Scene, NodeError> {
    super::accessors::check_scene_accessors(asset).map_err(|e| asset.err(e))?;
    let parents = node_parents(asset)?;
    let rest = rest_pose(&asset.doc);
    let get = asset.buffer_data();
    // Nodes in a deterministic depth-first order from the scene roots.
    let roots: Vec<usize> = match asset
        .doc
        .default_scene()
        .or_else(|| asset.doc.scenes().next())
    {
        Some(s) => s.nodes().map(|n| n.index()).collect(),
        None => (0..parents.len())
            .filter(|&i| parents[i].is_none())
            .collect(),
    };
    let nodes: Vec<gltf::Node<'_>> = asset.doc.nodes().collect();
    let mut order = Vec::new();
    let mut stack: Vec<usize> = roots.into_iter().rev().collect();
    let mut seen = vec![false; nodes.len()];
    while let Some(i) = stack.pop() {
        if i >= nodes.len() || seen[i] {
            continue;
        }
        seen[i] = true;
        order.push(i);
        let ch: Vec<usize> = nodes[i].children().map(|c| c.index()).collect();
        stack.extend(ch.into_iter().rev());
    }
    let mut skins = Vec::new();
    for skin in asset.doc.skins() {
        let joints: Vec<usize> = skin.joints().map(|j| j.index()).collect();
        let inverse_bind: Vec<M4> = match skin.reader(get.clone()).read_inverse_bind_matrices() {
            Some(it) => it
                .map(|m| {
                    // glTF matrices are column-major: m[col][row].
                    M4::from_fn(|r, c| m[c][r] as f64)
                })
                .collect(),
            None => vec![M4::identity(); joints.len()],
        };
        if inverse_bind
            .iter()
            .any(|m| m.iter().any(|x| !x.is_finite()))
        {
            return Err(asset.err(format!(
                "skin {}: non-finite inverse bind matrix",
                skin.index()
            )));
        }
        if inverse_bind.len() < joints.len() {
            return Err(asset.err(format!(
                "skin {}: {} inverse bind matrices for {} joints",
                skin.index(),
                inverse_bind.len(),
                joints.len()
            )));
        }
        skins.push(Skin {
            joints,
            inverse_bind,
        });
    }
    let mut primitives = Vec::new();
    for &ni in &order {
        let node = &nodes[ni];
        let Some(mesh) = node.mesh() else { continue };
        let skin = node.skin().map(|s| s.index());
        let default_weights: Vec<f64> = mesh
            .weights()
            .map(|w| w.iter().map(|x| *x as f64).collect())
            .unwrap_or_default();
        for prim in mesh.primitives() {
            use gltf::mesh::Mode;
            let mode = prim.mode();
            if !matches!(
                mode,
                Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
            ) {
                continue;
            }
            let reader = prim.reader(get.clone());
            let positions: Vec<V3> = reader
                .read_positions()
                .ok_or_else(|| {
                    asset.err(format!(
                        "mesh {} primitive {}: no readable POSITION",
                        mesh.index(),
                        prim.index()
                    ))
                })?
                .map(|p| V3::new(p[0] as f64, p[1] as f64, p[2] as f64))
                .collect();
            if positions.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
                return Err(asset.err(format!(
                    "mesh {} primitive {}: non-finite positions",
                    mesh.index(),
                    prim.index()
                )));
            }
            let nv = positions.len();
            let idx: Vec<u32> = match reader.read_indices() {
                Some(it) => it.into_u32().collect(),
                None => (0..nv as u32).collect(),
            };
            let mut triangles = Vec::new();
            match mode {
                Mode::Triangles => {
                    for c in idx.chunks_exact(3) {
                        triangles.push([c[0], c[1], c[2]]);
                    }
                }
                Mode::TriangleStrip => {
                    for i in 2..idx.len() {
                        triangles.push(if i % 2 == 0 {
                            [idx[i - 2], idx[i - 1], idx[i]]
                        } else {
                            [idx[i - 1], idx[i - 2], idx[i]]
                        });
                    }
                }
                _ => {
                    for i in 2..idx.len() {
                        triangles.push([idx[0], idx[i - 1], idx[i]]);
                    }
                }
            }
            if triangles.iter().flatten().any(|&i| i as usize >= nv) {
                return Err(asset.err(format!(
                    "mesh {} primitive {}: index out of range ({} vertices)",
                    mesh.index(),
                    prim.index(),
                    nv
                )));
            }
            let mut skin_weights: Vec<Vec<(u16, f64)>> = vec![Vec::new(); nv];
            if skin.is_some() {
                let mut set = 0;
                while let (Some(j), Some(w)) = (reader.read_joints(set), reader.read_weights(set)) {
                    for (v, (jj, ww)) in j.into_u16().zip(w.into_f32()).enumerate().take(nv) {
                        for k in 0..4 {
                            let wk = ww[k] as f64;
                            if wk > 0.0 && wk.is_finite() {
                                skin_weights[v].push((jj[k], wk));
                            }
                        }
                    }
                    set += 1;
                }
            }
            let mut targets = Vec::new();
            for (pos, _, _) in reader.read_morph_targets() {
                let d: Vec<V3> = match pos {
                    Some(it) => it
                        .map(|p| V3::new(p[0] as f64, p[1] as f64, p[2] as f64))
                        .collect(),
                    None => vec![V3::zeros(); nv],
                };
                if d.len() != nv {
                    return Err(asset.err(format!(
                        "mesh {} primitive {}: morph target has {} of {} vertices",
                        mesh.index(),
                        prim.index(),
                        d.len(),
                        nv
                    )));
                }
                targets.push(d);
            }
            primitives.push(Primitive {
                node: ni,
                mesh: mesh.index(),
                positions,
                triangles,
                skin_weights,
                targets,
                default_weights: default_weights.clone(),
                skin,
            });
        }
    }
    if primitives.is_empty() {
        return Err(asset.err("the scene has no triangle mesh"));
    }
    let node_names = nodes
        .iter()
        .map(|n| {
            n.name()
                .map(str::to_string)
                .unwrap_or_else(|| format!("node{}", n.index()))
        })
        .collect();
    Ok(Scene {
        parents,
        rest,
        primitives,
        skins,
        node_names,
    })
}

fn transform_point(m: &M4, p: &V3) -> V3 {
    m.transform_point(&Point3::from(*p)).coords
}

/// World-space positions of the merged mesh for a pose (morph, then skin or the node transform).
pub fn evaluate(scene: &Scene, pose: &Pose) -> Vec<V3> {
    let world = world_matrices(&scene.parents, pose);
    let joint_mats: Vec<Vec<M4>> = scene
        .skins
        .iter()
        .map(|s| {
            s.joints
                .iter()
                .zip(&s.inverse_bind)
                .map(|(&j, ibm)| world.get(j).copied().unwrap_or_else(M4::identity) * ibm)
                .collect()
        })
        .collect();
    let mut out = Vec::with_capacity(scene.vertex_count());
    for p in &scene.primitives {
        let node_w = world.get(p.node).copied().unwrap_or_else(M4::identity);
        let weights: &[f64] = match pose.weights.get(p.node) {
            Some(w) if !w.is_empty() => w,
            _ => &p.default_weights,
        };
        let joints = p.skin.and_then(|s| joint_mats.get(s));
        for (v, base) in p.positions.iter().enumerate() {
            let mut x = *base;
            for (k, t) in p.targets.iter().enumerate() {
                let w = weights.get(k).copied().unwrap_or(0.0);
                if w != 0.0 {
                    x += t[v] * w;
                }
            }
            let sw = &p.skin_weights[v];
            let total: f64 = sw.iter().map(|(_, w)| w).sum();
            let pos = match joints {
                Some(jm) if total > 0.0 => {
                    let mut acc = V3::zeros();
                    let mut used = 0.0;
                    for &(j, w) in sw {
                        if let Some(m) = jm.get(j as usize) {
                            acc += transform_point(m, &x) * w;
                            used += w;
                        }
                    }
                    if used > 0.0 {
                        acc / used
                    } else {
                        transform_point(&node_w, &x)
                    }
                }
                _ => transform_point(&node_w, &x),
            };
            out.push(pos);
        }
    }
    out
}

/// The merged mesh at rest (rest TRS, stored morph weights), without normals.
pub fn rest_mesh(scene: &Scene) -> Mesh {
    Mesh {
        positions: evaluate(scene, &scene.rest),
        triangles: scene.triangles(),
        normals: vec![],
        pixel: vec![],
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
pub(crate) mod tests {
    use super::*;

    /// One triangle whose buffer is the external file `uri` (written as `bin` when given) with `byte_length`.
    pub(crate) fn triangle_gltf(
        dir: &Path,
        uri: &str,
        bin: Option<&str>,
        byte_length: usize,
    ) -> PathBuf {
        let mut buf: Vec<u8> = [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        buf.extend([0u8, 0, 1, 0, 2, 0, 0, 0]);
        if let Some(name) = bin {
            std::fs::write(dir.join(name), &buf).unwrap();
        }
        let json = serde_json::json!({
            "asset": {"version": "2.0"},
            "scene": 0,
            "scenes": [{"nodes": [0]}],
            "nodes": [{"mesh": 0}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
            "buffers": [{"uri": uri, "byteLength": byte_length}],
            "bufferViews": [
                {"buffer": 0, "byteOffset": 0, "byteLength": 36},
                {"buffer": 0, "byteOffset": 36, "byteLength": 6}
            ],
            "accessors": [
                {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                 "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 0.0]},
                {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}
            ]
        });
        let path = dir.join("tri.gltf");
        std::fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
        path
    }

    fn open_err(path: &Path) -> String {
        match open(path) {
            Ok(_) => panic!("{} opened", path.display()),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn external_buffer_is_read_and_recorded() {
        let dir = tempfile::tempdir().unwrap();
        let path = triangle_gltf(
            dir.path(),
            "sub/../tri%20data.bin",
            Some("tri data.bin"),
            44,
        );
        let asset = open(&path).unwrap();
        assert_eq!(asset.files, vec![dir.path().join("tri data.bin")]);
        assert_eq!(read_scene(&asset).unwrap().vertex_count(), 3);
    }

    #[test]
    fn buffer_uris_stay_inside_the_assets_folder() {
        let dir = tempfile::tempdir().unwrap();
        let inner = dir.path().join("asset");
        std::fs::create_dir(&inner).unwrap();
        std::fs::write(dir.path().join("outside.bin"), [0u8; 44]).unwrap();
        // An absolute path to a device: refused before it is opened (the old loader read it without end).
        let e = open_err(&triangle_gltf(&inner, "/dev/zero", None, 44));
        assert!(e.contains("tri.gltf") && e.contains("absolute"), "{e}");
        let e = open_err(&triangle_gltf(&inner, "file:///dev/zero", None, 44));
        assert!(e.contains("only relative"), "{e}");
        let e = open_err(&triangle_gltf(&inner, "../outside.bin", None, 44));
        assert!(e.contains("climbs out"), "{e}");
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink("/dev/zero", inner.join("zero.bin")).unwrap();
            let e = open_err(&triangle_gltf(&inner, "zero.bin", None, 44));
            assert!(e.contains("link"), "{e}");
            std::os::unix::fs::symlink(dir.path().join("outside.bin"), inner.join("out.bin"))
                .unwrap();
            let e = open_err(&triangle_gltf(&inner, "out.bin", None, 44));
            assert!(e.contains("out of the asset's folder"), "{e}");
        }
        std::fs::create_dir(inner.join("folder.bin")).unwrap();
        let e = open_err(&triangle_gltf(&inner, "folder.bin", None, 44));
        assert!(e.contains("not a regular file"), "{e}");
    }

    #[test]
    fn missing_or_short_buffer_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = triangle_gltf(dir.path(), "mesh.bin", None, 44);
        let e = open_err(&path);
        assert!(e.contains("tri.gltf") && e.contains("mesh.bin"), "{e}");
        // Looked for, not found: still recorded (through the loaders' lists), so that creating it re-cooks.
        let mut files = Vec::new();
        let g = gltf::Gltf::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert!(import_buffers(&g.document, Some(dir.path()), None, &mut files).is_err());
        assert_eq!(files, vec![dir.path().join("mesh.bin")]);
        let path = triangle_gltf(dir.path(), "mesh.bin", Some("mesh.bin"), 1 << 40);
        let e = open_err(&path);
        assert!(
            e.contains("has 44 bytes but byteLength is 1099511627776"),
            "{e}"
        );
    }
}

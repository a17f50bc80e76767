//! `LoadAnimatedMesh`: an animated character as a fixed-topology [`MeshSequence`] — the motion source of the
//! Transfer4D evaluation protocol (Maheshwari & Narain, §5: animated meshes are rendered to depth, and the
//! character's own rest mesh is the target of the self-transfer whose error RE/LPE is measured).
//!
//! Formats:
//! - glTF 2.0 / glb skinned animation: the node hierarchy's animated TRS is sampled (STEP / LINEAR with slerp /
//!   CUBICSPLINE) and the skin evaluated per frame by linear blend skinning with the inverse bind matrices
//!   (see [`gltf_scene`]); every mesh primitive of the scene is merged in world space;
//! - glTF morph-target animation (weights channels, e.g. three.js Horse, Flamingo);
//! - DeformingThings4D `.anime`: little-endian `i32 nf, nv, nt`, `f32` frame-0 vertices `nv×3`, `i32` triangles
//!   `nt×3`, `f32` offsets `(nf−1)×nv×3` relative to frame 0.
//!
//! glTF stores split vertices (per-face normals/UVs); with `weld` they are merged by their rest position
//! ([`geom::weld`]) so the topology is a proper mesh graph, and every frame takes the position of each welded
//! vertex's first original vertex.
//!
//! `bone_scale` re-proportions a skinned glTF character (longer legs, a shorter tail, …): the variant performs
//! the clip with the same local rotations, a different character with its true motion (see [`bone_scale`]).

pub mod accessors;
pub mod bone_scale;
pub mod gltf_scene;

use std::path::Path;

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::geom;
use crate::types::{Mesh, MeshSequence, V3};

/// Relative tolerance (to the bbox diagonal) used to weld split vertices.
pub const WELD_TOL: f64 = 1e-6;

/// A loaded animation before welding: topology and per-frame positions of the stored vertices.
#[derive(Clone, Debug, Default)]
pub struct RawSequence {
    pub triangles: Vec<[u32; 3]>,
    /// Positions used as weld keys (the rest / bind pose; frame 0 for `.anime`).
    pub rest: Vec<V3>,
    pub frames: Vec<Vec<V3>>,
    /// Name and duration (s) of the sampled clip (`.anime`: file name and nf / fps).
    pub clip: String,
    pub duration: f64,
    /// Files read (or looked for) besides the loaded file: a `.gltf`'s buffers.
    pub files: Vec<std::path::PathBuf>,
}

/// Find a clip by exact name, else by index. The error lists the available clips.
pub fn resolve_clip(
    clips: &[gltf_scene::Clip],
    clip: &str,
    file: &Path,
) -> Result<usize, NodeError> {
    if let Some(i) = clips.iter().position(|c| c.name == clip) {
        return Ok(i);
    }
    if let Ok(i) = clip.trim().parse::<usize>() {
        if i < clips.len() {
            return Ok(i);
        }
    }
    let list = if clips.is_empty() {
        "the file has no animations".to_string()
    } else {
        clips
            .iter()
            .enumerate()
            .map(|(i, c)| format!("{i} \"{}\" ({:.2} s)", c.name, c.duration()))
            .collect::<Vec<_>>()
            .join(", ")
    };
    Err(NodeError::invalid(format!(
        "{}: no clip `{clip}`; clips: {list}",
        file.display()
    )))
}

/// Number of samples of a clip of `duration` seconds at `fps`: every sample time `i / fps` within the clip
/// (both ends included).
pub fn clip_frame_count(duration: f64, fps: f64) -> usize {
    ((duration * fps + 1e-6).floor() as usize).saturating_add(1)
}

/// Sample a glTF clip: `frames` frames at `fps` from the clip's start (0 = the clip's length).
pub fn load_gltf(
    path: &Path,
    clip: &str,
    fps: f64,
    frames: usize,
) -> Result<RawSequence, NodeError> {
    load_gltf_variant(path, clip, fps, frames, "")
}

/// [`load_gltf`] of the character re-proportioned by a `bone_scale` string (`""` = the file as it is; see
/// [`bone_scale`]). The weld keys (`rest`) stay the original rest positions, so the topology is the original's.
pub fn load_gltf_variant(
    path: &Path,
    clip: &str,
    fps: f64,
    frames: usize,
    bone_scale: &str,
) -> Result<RawSequence, NodeError> {
    let asset = gltf_scene::open(path)?;
    let scene = gltf_scene::read_scene(&asset)?;
    let variant = if bone_scale.trim().is_empty() {
        None
    } else {
        let names = bone_scale::node_names(&asset);
        Some(bone_scale::Variant::from_spec(
            &scene, &names, bone_scale, path,
        )?)
    };
    let clips = gltf_scene::clips(&asset)?;
    let ci = resolve_clip(&clips, clip, path)?;
    let c = &clips[ci];
    let n = if frames == 0 {
        clip_frame_count(c.duration(), fps)
    } else {
        frames
    };
    // Raw frames, then the welded copy (24 bytes a vertex each).
    geom::check_memory(n as u128 * scene.vertex_count() as u128 * 48, || {
        format!(
                "{n} frames (params `frames` {frames}, `fps` {fps}, clip `{}` of {:.3} s) of {} vertices of {}",
                c.name,
                c.duration(),
                scene.vertex_count(),
                path.display()
            )
    })?;
    let rest = gltf_scene::evaluate(&scene, &scene.rest);
    let out: Vec<Vec<V3>> = (0..n)
        .into_par_iter()
        .map(|i| {
            // Frames beyond the clip's end loop it (a walk cycle becomes a longer capture).
            let mut local = i as f64 / fps;
            let d = c.duration();
            if d > 0.0 && local > d + 1e-9 {
                local %= d;
            }
            let t = c.start + local;
            match &variant {
                None => gltf_scene::evaluate(&scene, &gltf_scene::sample_clip(c, &scene.rest, t)),
                Some(v) => v.evaluate(&v.sample(c, t)),
            }
        })
        .collect();
    Ok(RawSequence {
        triangles: scene.triangles(),
        rest,
        frames: out,
        clip: c.name.clone(),
        duration: c.duration(),
        files: asset.files.clone(),
    })
}

/// Contents of a DeformingThings4D `.anime` file.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Anime {
    pub triangles: Vec<[u32; 3]>,
    /// Absolute vertex positions per frame (frame 0 first).
    pub frames: Vec<Vec<V3>>,
}

/// Why bytes are not a valid `.anime` file.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum AnimeError {
    #[error("truncated")]
    Truncated,
    #[error("bad header nf {nf}, nv {nv}, nt {nt}")]
    BadHeader { nf: i32, nv: i32, nt: i32 },
    #[error("header nf {nf}, nv {nv}, nt {nt} needs {needs} bytes, the file has {has}")]
    Size {
        nf: usize,
        nv: usize,
        nt: usize,
        needs: u128,
        has: usize,
    },
    #[error("triangle {triangle} has vertex index {index} (nv {nv})")]
    Index {
        triangle: usize,
        index: i32,
        nv: usize,
    },
    #[error("non-finite vertex positions")]
    NonFinite,
}

/// Read a DeformingThings4D `.anime` file.
pub fn read_anime(path: &Path) -> Result<Anime, NodeError> {
    let bytes = crate::load_mesh::read_regular_file(path)?;
    parse_anime(&bytes).map_err(|m| NodeError::io(path, format!("not a valid .anime file: {m}")))
}

fn parse_anime(b: &[u8]) -> Result<Anime, AnimeError> {
    let word = |i: usize| -> Result<[u8; 4], AnimeError> {
        b.get(4 * i..4 * i + 4)
            .and_then(|s| s.try_into().ok())
            .ok_or(AnimeError::Truncated)
    };
    let nf = i32::from_le_bytes(word(0)?);
    let nv = i32::from_le_bytes(word(1)?);
    let nt = i32::from_le_bytes(word(2)?);
    if nf < 1 || nv < 1 || nt < 0 {
        return Err(AnimeError::BadHeader { nf, nv, nt });
    }
    let (nf, nv, nt) = (nf as usize, nv as usize, nt as usize);
    let words = 3u128 + 3 * nv as u128 + 3 * nt as u128 + 3 * (nf as u128 - 1) * nv as u128;
    if words * 4 != b.len() as u128 {
        return Err(AnimeError::Size {
            nf,
            nv,
            nt,
            needs: words * 4,
            has: b.len(),
        });
    }
    let f = |i: usize| -> Result<f64, AnimeError> { Ok(f32::from_le_bytes(word(i)?) as f64) };
    let mut frame0 = Vec::with_capacity(nv);
    for v in 0..nv {
        let o = 3 + 3 * v;
        frame0.push(V3::new(f(o)?, f(o + 1)?, f(o + 2)?));
    }
    let mut triangles = Vec::with_capacity(nt);
    let toff = 3 + 3 * nv;
    for t in 0..nt {
        let mut tri = [0u32; 3];
        for (k, slot) in tri.iter_mut().enumerate() {
            let i = i32::from_le_bytes(word(toff + 3 * t + k)?);
            if i < 0 || i as usize >= nv {
                return Err(AnimeError::Index {
                    triangle: t,
                    index: i,
                    nv,
                });
            }
            *slot = i as u32;
        }
        triangles.push(tri);
    }
    let ooff = toff + 3 * nt;
    let mut frames = vec![frame0.clone()];
    for k in 0..nf - 1 {
        let mut fr = Vec::with_capacity(nv);
        for (v, p0) in frame0.iter().enumerate() {
            let o = ooff + 3 * (k * nv + v);
            fr.push(p0 + V3::new(f(o)?, f(o + 1)?, f(o + 2)?));
        }
        frames.push(fr);
    }
    if frames
        .iter()
        .flatten()
        .any(|p| !p.iter().all(|c| c.is_finite()))
    {
        return Err(AnimeError::NonFinite);
    }
    Ok(Anime { triangles, frames })
}

/// Encode a `.anime` file (offsets relative to frame 0). Errors if frames differ in size.
pub fn encode_anime(a: &Anime) -> Result<Vec<u8>, NodeError> {
    let nv = a.frames.first().map_or(0, Vec::len);
    if a.frames.is_empty() || a.frames.iter().any(|f| f.len() != nv) {
        return Err(NodeError::invalid(
            ".anime: needs at least one frame, all of the same size",
        ));
    }
    let mut out = Vec::new();
    for x in [a.frames.len(), nv, a.triangles.len()] {
        out.extend_from_slice(&(x as i32).to_le_bytes());
    }
    for p in &a.frames[0] {
        for c in p.iter() {
            out.extend_from_slice(&(*c as f32).to_le_bytes());
        }
    }
    for t in &a.triangles {
        for i in t {
            out.extend_from_slice(&(*i as i32).to_le_bytes());
        }
    }
    for fr in &a.frames[1..] {
        for (p, p0) in fr.iter().zip(&a.frames[0]) {
            for c in (p - p0).iter() {
                out.extend_from_slice(&(*c as f32).to_le_bytes());
            }
        }
    }
    Ok(out)
}

/// Load a `.anime` file as a raw sequence (the first `frames` frames; 0 = all).
pub fn load_anime(path: &Path, fps: f64, frames: usize) -> Result<RawSequence, NodeError> {
    let mut a = read_anime(path)?;
    if frames > 0 {
        a.frames.truncate(frames);
    }
    let n = a.frames.len();
    Ok(RawSequence {
        triangles: a.triangles,
        rest: a.frames[0].clone(),
        frames: a.frames,
        clip: path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default(),
        duration: (n.saturating_sub(1)) as f64 / fps,
        files: Vec::new(),
    })
}

/// Scale, optionally weld (by rest position), and build the sequence with frame-0 normals.
pub fn finish_sequence(raw: &RawSequence, fps: f64, scale: f64, weld: bool) -> MeshSequence {
    let scaled = |v: &[V3]| -> Vec<V3> { v.iter().map(|p| p * scale).collect() };
    let (triangles, frames) = if weld {
        let key = Mesh {
            positions: raw.rest.clone(),
            triangles: raw.triangles.clone(),
            ..Default::default()
        };
        let (welded, remap) = geom::weld(&key, WELD_TOL);
        let mut rep = vec![u32::MAX; welded.positions.len()];
        for (orig, &w) in remap.iter().enumerate() {
            if rep[w as usize] == u32::MAX {
                rep[w as usize] = orig as u32;
            }
        }
        let frames: Vec<Vec<V3>> = raw
            .frames
            .par_iter()
            .map(|f| rep.iter().map(|&o| f[o as usize] * scale).collect())
            .collect();
        (welded.triangles, frames)
    } else {
        (
            raw.triangles.clone(),
            raw.frames.iter().map(|f| scaled(f)).collect(),
        )
    };
    let mut mesh = Mesh {
        positions: frames.first().cloned().unwrap_or_default(),
        triangles,
        normals: vec![],
        pixel: vec![],
    };
    mesh.normals = geom::vertex_normals(&mesh);
    MeshSequence { mesh, frames, fps }
}

/// Which loader a path needs, from its extension (or its first bytes).
fn is_anime(path: &Path) -> bool {
    path.extension()
        .map(|e| e.eq_ignore_ascii_case("anime"))
        .unwrap_or(false)
}

/// Load an animated mesh file (glTF/glb or `.anime`) as a [`MeshSequence`].
pub fn load_animated_mesh(
    path: &Path,
    clip: &str,
    fps: f64,
    frames: usize,
    scale: f64,
    weld: bool,
) -> Result<MeshSequence, NodeError> {
    load_animated_mesh_variant(path, clip, fps, frames, scale, weld, "")
}

/// [`load_animated_mesh`] of the character re-proportioned by a `bone_scale` string (`""` = off; a skinned
/// glTF is needed otherwise, see [`bone_scale`]).
pub fn load_animated_mesh_variant(
    path: &Path,
    clip: &str,
    fps: f64,
    frames: usize,
    scale: f64,
    weld: bool,
    bone_scale: &str,
) -> Result<MeshSequence, NodeError> {
    load_animated_mesh_files(path, clip, fps, frames, scale, weld, bone_scale).map(|(s, _)| s)
}

/// [`load_animated_mesh_variant`] and the files it read besides `path` (a `.gltf`'s buffers), for the cache.
pub fn load_animated_mesh_files(
    path: &Path,
    clip: &str,
    fps: f64,
    frames: usize,
    scale: f64,
    weld: bool,
    bone_scale: &str,
) -> Result<(MeshSequence, Vec<std::path::PathBuf>), NodeError> {
    if !(fps.is_finite() && fps > 0.0) {
        return Err(NodeError::invalid(format!(
            "param `fps`: {fps} must be > 0"
        )));
    }
    if !(scale.is_finite() && scale != 0.0) {
        return Err(NodeError::invalid(format!(
            "param `scale`: {scale} must be finite and non-zero"
        )));
    }
    let raw = if is_anime(path) {
        if !bone_scale.trim().is_empty() {
            return Err(NodeError::invalid(format!(
                "param `{}`: {} is a .anime vertex animation and has no skin; bone_scale needs a skinned glTF",
                bone_scale::PARAM,
                path.display()
            )));
        }
        load_anime(path, fps, frames)?
    } else {
        load_gltf_variant(path, clip, fps, frames, bone_scale)?
    };
    for (t, f) in raw.frames.iter().enumerate() {
        crate::load_mesh::check_positions(f)
            .map_err(|m| NodeError::io(path, format!("frame {t}: {m}")))?;
    }
    Ok((finish_sequence(&raw, fps, scale, weld), raw.files))
}

t4d_runtime::params! {
    /// Parameters of [`LoadAnimatedMesh`].
    pub struct LoadAnimatedMeshParams {
        path: std::path::PathBuf = "data/fox/Fox.glb".into(), "animated glTF/glb or DeformingThings4D .anime file", input_file();
        clip: String = "0".to_string(), "glTF animation: its name, or its index";
        fps: f64 = 30.0, "sampling rate of the sequence", range(0.1, 1000.0), unit("Hz");
        frames: u32 = 0, "frames to sample (0 = the clip's whole length; more frames loop the clip)", range(0.0, 100000.0);
        scale: f64 = 1.0, "multiplies all positions (RobotExpressive: 100)", range(1e-6, 1e6);
        weld: bool = true, "weld split glTF vertices by position so the topology is a proper mesh graph";
        bone_scale: String = String::new(), "re-proportion a skinned glTF (\"\" = off): comma-separated KEY=FACTOR, e.g. `Leg=1.5,Tail=0.6`; KEY selects the skin joints whose node name contains it (case-sensitive) or, as `#N`, node index N; the bone from each to its child joints is FACTOR (> 0) times longer, its mesh part stretched along it, the descendants moved rigidly; the clip plays with the same local rotations; the last entry selecting a joint wins";
    }
}

/// Loads an animated character as a fixed-topology mesh sequence.
pub struct LoadAnimatedMesh;

impl Node for LoadAnimatedMesh {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "LoadAnimatedMesh",
            2,
            "Sources",
            "An animated character (glTF skin or morph animation, DeformingThings4D .anime) sampled as a \
             fixed-topology mesh sequence.",
        )
        .output("sequence", PortType::MeshSequence, "vertex positions per frame")
        .output(
            "frame0",
            PortType::Mesh,
            "the first sampled frame with normals (target of the self-transfer evaluation)",
        )
        .params::<LoadAnimatedMeshParams>()
    }
    fn cook(&self, ctx: &CookCtx, _inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: LoadAnimatedMeshParams = ctx.params()?;
        ctx.progress(0.0, "loading");
        let (seq, files) = load_animated_mesh_files(
            &p.path,
            &p.clip,
            p.fps,
            p.frames as usize,
            p.scale,
            p.weld,
            &p.bone_scale,
        )?;
        for f in files {
            ctx.read(f);
        }
        let frame0 = seq.mesh.clone();
        ctx.progress(1.0, "loaded");
        Outputs::new().with("sequence", seq)?.with("frame0", frame0)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(LoadAnimatedMesh);
}

/// Number of edges not shared by exactly two triangles (0 = watertight, manifold).
pub fn open_edge_count(triangles: &[[u32; 3]]) -> usize {
    let mut count = std::collections::HashMap::new();
    for t in triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *count.entry((a.min(b), a.max(b))).or_insert(0u32) += 1;
        }
    }
    count.values().filter(|&&c| c != 2).count()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests;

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
mod tests {
    use super::gltf_scene::*;
    use super::*;
    use crate::types::Quat;
    use std::path::PathBuf;

    fn fox() -> PathBuf {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/fox/Fox.glb"))
    }
    fn horse() -> PathBuf {
        PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../data/horse/Horse.glb"
        ))
    }
    use crate::test_data::shared;
    fn max_motion(seq: &MeshSequence) -> f64 {
        seq.frames
            .iter()
            .flat_map(|f| f.iter().zip(&seq.frames[0]).map(|(a, b)| (a - b).norm()))
            .fold(0.0, f64::max)
    }

    #[test]
    fn fox_walk_welded_watertight_and_moving() {
        let seq = load_animated_mesh(&fox(), "Walk", 30.0, 0, 1.0, true).unwrap();
        assert_eq!(seq.mesh.positions.len(), 290);
        // Walk lasts ≈ 0.71 s: 21–22 samples at 30 fps.
        assert!(
            (21..=22).contains(&seq.frames.len()),
            "{}",
            seq.frames.len()
        );
        assert_eq!(seq.frames[0], seq.mesh.positions);
        assert_eq!(geom::components(290, &seq.mesh.triangles).1, 1);
        assert_eq!(open_edge_count(&seq.mesh.triangles), 0);
        let ext = geom::bbox_diagonal(&seq.mesh.positions);
        assert!(ext > 50.0 && ext < 500.0, "extent {ext}");
        assert!(max_motion(&seq) > 0.02 * ext, "motion {}", max_motion(&seq));
        assert_eq!(seq.mesh.normals.len(), 290);
        let clips = clips(&open(&fox()).unwrap()).unwrap();
        let walk = clips.iter().find(|c| c.name == "Walk").unwrap();
        assert!((walk.duration() - 0.71).abs() < 0.01, "{}", walk.duration());
    }

    #[test]
    fn fox_unwelded_keeps_stored_layout() {
        let seq = load_animated_mesh(&fox(), "Run", 30.0, 3, 2.0, false).unwrap();
        assert_eq!(seq.mesh.positions.len(), 1728);
        assert_eq!(seq.frames.len(), 3);
        assert_eq!(seq.mesh.triangles.len(), 576);
    }

    #[test]
    fn fox_rest_pose_with_ibms_reproduces_stored_positions() {
        let asset = open(&fox()).unwrap();
        let scene = read_scene(&asset).unwrap();
        let rest = evaluate(&scene, &scene.rest);
        let stored = scene.stored_positions();
        let ext = geom::bbox_diagonal(&stored);
        let err = rest
            .iter()
            .zip(&stored)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0, f64::max);
        assert!(err < 1e-4 * ext, "bind-pose error {err} (extent {ext})");
        // A posed frame differs from the rest.
        let clips = clips(&asset).unwrap();
        let posed = evaluate(&scene, &sample_clip(&clips[2], &scene.rest, 0.3));
        assert!(geom::rms(&posed, &rest) > 1e-3 * ext);
    }

    #[test]
    fn clip_by_name_equals_clip_by_index_and_unknown_lists_names() {
        let a = load_animated_mesh(&fox(), "Walk", 30.0, 5, 1.0, true).unwrap();
        let b = load_animated_mesh(&fox(), "1", 30.0, 5, 1.0, true).unwrap();
        assert_eq!(a, b);
        let c = load_animated_mesh(&fox(), "0", 30.0, 5, 1.0, true).unwrap();
        assert_ne!(a.frames[3], c.frames[3]);
        let e = load_animated_mesh(&fox(), "Gallop", 30.0, 5, 1.0, true)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("Survey") && e.contains("Walk") && e.contains("Run"),
            "{e}"
        );
        assert!(load_animated_mesh(&fox(), "7", 30.0, 5, 1.0, true).is_err());
    }

    #[test]
    fn horse_morph_animation_moves() {
        let seq = load_animated_mesh(&horse(), "0", 30.0, 0, 1.0, true).unwrap();
        assert_eq!(seq.mesh.positions.len(), 494);
        assert!(seq.frames.len() > 5);
        assert_eq!(geom::components(494, &seq.mesh.triangles).1, 1);
        let ext = geom::bbox_diagonal(&seq.mesh.positions);
        assert!(max_motion(&seq) > 0.02 * ext, "motion {}", max_motion(&seq));
    }

    #[test]
    fn sampler_interpolation_modes() {
        let q90 = Quat::from_axis_angle(&V3::z_axis(), std::f64::consts::FRAC_PI_2);
        let c = q90.coords;
        let mut ch = Channel {
            node: 0,
            path: Path3::Rotation,
            interp: Interp::Linear,
            times: vec![0.0, 1.0],
            values: vec![vec![0.0, 0.0, 0.0, 1.0], vec![c.x, c.y, c.z, c.w]],
        };
        let v = sample_channel(&ch, 0.5);
        let q = Quat::new_normalize(nalgebra::Quaternion::new(v[3], v[0], v[1], v[2]));
        assert!((q.angle() - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        // Outside the key range the ends are held.
        assert_eq!(sample_channel(&ch, -1.0), vec![0.0, 0.0, 0.0, 1.0]);
        ch.interp = Interp::Step;
        assert_eq!(sample_channel(&ch, 0.99), vec![0.0, 0.0, 0.0, 1.0]);
        // Cubic Hermite with zero tangents: value at u = 0.5 is the midpoint; with tangents it bends.
        let mut cub = Channel {
            node: 0,
            path: Path3::Translation,
            interp: Interp::CubicSpline,
            times: vec![0.0, 2.0],
            values: vec![
                [0.0; 3]
                    .iter()
                    .chain(&[0.0; 3])
                    .chain(&[0.0; 3])
                    .copied()
                    .collect(),
                [0.0; 3]
                    .iter()
                    .chain(&[4.0, 0.0, 0.0])
                    .chain(&[0.0; 3])
                    .copied()
                    .collect(),
            ],
        };
        assert!((sample_channel(&cub, 1.0)[0] - 2.0).abs() < 1e-12);
        cub.values[0][6] = 1.0; // out-tangent at key 0: +1/s in x
                                // h10(0.5) = 0.125, × dt 2 × tangent 1 = 0.25.
        assert!((sample_channel(&cub, 1.0)[0] - 2.25).abs() < 1e-12);
        // Antipodal quaternions do not panic.
        let qn = [-c.x, -c.y, -c.z, -c.w];
        let q = slerp(
            &q90,
            &Quat::from_quaternion(nalgebra::Quaternion::new(qn[3], qn[0], qn[1], qn[2])),
            0.5,
        );
        assert!(q.angle_to(&q90) < 1e-9);
    }

    #[test]
    fn anime_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tet.anime");
        let base = [V3::zeros(), V3::x(), V3::y(), V3::z()];
        let tris = vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
        let frames: Vec<Vec<V3>> = (0..4)
            .map(|k| {
                base.iter()
                    .map(|p| p * (1.0 + 0.25 * k as f64) + V3::new(0.5 * k as f64, 0.0, 0.0))
                    .collect()
            })
            .collect();
        let a = Anime {
            triangles: tris.clone(),
            frames: frames.clone(),
        };
        write_atomic(&path, &encode_anime(&a).unwrap()).unwrap();
        let b = read_anime(&path).unwrap();
        assert_eq!(b.triangles, tris);
        for (fa, fb) in frames.iter().zip(&b.frames) {
            assert!(geom::rms(fa, fb) < 1e-6);
        }
        let seq = load_animated_mesh(&path, "ignored", 25.0, 0, 2.0, true).unwrap();
        assert_eq!(seq.frames.len(), 4);
        assert_eq!(seq.fps, 25.0);
        assert!((seq.frames[3][1] - (V3::x() * 1.75 + V3::new(1.5, 0.0, 0.0)) * 2.0).norm() < 1e-5);
        assert_eq!(open_edge_count(&seq.mesh.triangles), 0);
        // Truncated file → error naming it.
        let bytes = encode_anime(&a).unwrap();
        let bad = dir.path().join("bad.anime");
        std::fs::write(&bad, &bytes[..bytes.len() - 5]).unwrap();
        let e = read_anime(&bad).unwrap_err().to_string();
        assert!(e.contains("bad.anime"), "{e}");
        // Out-of-range triangle index.
        let mut bytes2 = bytes.clone();
        let toff = 12 + 4 * 12;
        bytes2[toff..toff + 4].copy_from_slice(&9i32.to_le_bytes());
        std::fs::write(&bad, &bytes2).unwrap();
        assert!(read_anime(&bad).unwrap_err().to_string().contains("index"));
    }

    #[test]
    fn missing_and_corrupt_files_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nope.glb");
        let e = load_animated_mesh(&missing, "0", 30.0, 0, 1.0, true)
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope.glb"), "{e}");
        let corrupt = dir.path().join("corrupt.glb");
        let mut bytes = std::fs::read(fox()).unwrap();
        bytes.truncate(bytes.len() / 2);
        std::fs::write(&corrupt, &bytes).unwrap();
        let e = load_animated_mesh(&corrupt, "0", 30.0, 0, 1.0, true)
            .unwrap_err()
            .to_string();
        assert!(e.contains("corrupt.glb"), "{e}");
        std::fs::write(&corrupt, b"garbage, not a model").unwrap();
        assert!(load_animated_mesh(&corrupt, "0", 30.0, 0, 1.0, true).is_err());
        assert!(load_animated_mesh(&fox(), "0", 0.0, 0, 1.0, true).is_err());
    }

    #[test]
    fn cesium_man_and_robot_expressive() {
        if let Some(p) = shared("khronos-cesiumman/CesiumMan.glb") {
            let seq = load_animated_mesh(&p, "0", 30.0, 0, 1.0, true).unwrap();
            assert_eq!(seq.mesh.positions.len(), 2338);
            assert_eq!(geom::components(2338, &seq.mesh.triangles).1, 1);
            let (lo, hi) = geom::bbox(&seq.mesh.positions).unwrap();
            let size = hi - lo;
            eprintln!("CesiumMan: {} frames, bbox {size:?}", seq.frames.len());
            // A ~1.5 m tall person standing along +Y.
            assert!(
                size.y > 1.0 && size.y < 2.5 && size.y > size.x && size.y > size.z,
                "{size:?}"
            );
            assert!(max_motion(&seq) > 0.05);
        }
        if let Some(p) = shared("threejs-flamingo/Flamingo.glb") {
            let seq = load_animated_mesh(&p, "0", 30.0, 0, 1.0, true).unwrap();
            let ext = geom::bbox_diagonal(&seq.mesh.positions);
            eprintln!(
                "Flamingo: {} frames of {} welded vertices",
                seq.frames.len(),
                seq.mesh.positions.len()
            );
            assert!(seq.frames.len() > 5 && max_motion(&seq) > 0.05 * ext);
        }
        if let Some(p) = shared("khronos-simpleskin/SimpleSkin.gltf") {
            let seq = load_animated_mesh(&p, "0", 30.0, 0, 1.0, false).unwrap();
            assert_eq!(seq.mesh.positions.len(), 10);
            assert!(max_motion(&seq) > 0.1);
        }
        if let Some(p) = shared("threejs-robotexpressive/RobotExpressive.glb") {
            let seq = load_animated_mesh(&p, "Dance", 30.0, 10, 1.0, true).unwrap();
            let (lo, hi) = geom::bbox(&seq.mesh.positions).unwrap();
            let (comp, nc) = geom::components(seq.mesh.positions.len(), &seq.mesh.triangles);
            eprintln!(
                "RobotExpressive: {} welded vertices, {} components, bbox {:?}",
                seq.mesh.positions.len(),
                nc,
                hi - lo
            );
            let _ = comp;
            assert_eq!(seq.mesh.positions.len(), 1820);
            assert!(max_motion(&seq) > 0.0);
        }
    }

    fn base64(bytes: &[u8]) -> String {
        const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let mut out = String::new();
        for c in bytes.chunks(3) {
            let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
            let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
            for k in 0..4 {
                if k <= c.len() {
                    out.push(A[(n >> (18 - 6 * k) & 63) as usize] as char);
                } else {
                    out.push('=');
                }
            }
        }
        out
    }

    /// A two-joint skinned triangle with a rotating child joint (LINEAR) and a stepping root (STEP); the skinned
    /// mesh node's own translation must be ignored (glTF spec).
    pub(super) fn two_joint_gltf(dir: &Path) -> PathBuf {
        let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let mut buf = Vec::new();
        buf.extend(f32s(&[0.0, 0.5, 0.0, 0.0, 2.0, 0.0, 1.0, 1.0, 0.0])); // 0: positions
        buf.extend([0u8, 0, 1, 0, 2, 0, 0, 0]); // 36: indices + pad
        buf.extend([0u8, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0]); // 44: joints
        buf.extend(f32s(&[
            1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.0, 0.0,
        ])); // 56: weights
        let mut ibm = [0f32; 32];
        for k in 0..4 {
            ibm[5 * k] = 1.0;
            ibm[16 + 5 * k] = 1.0;
        }
        ibm[16 + 13] = -1.0; // column-major translation y of IBM1
        buf.extend(f32s(&ibm)); // 104: IBMs
        let h = std::f32::consts::FRAC_1_SQRT_2;
        buf.extend(f32s(&[0.0, 1.0])); // 232: rotation times
        buf.extend(f32s(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, h, h])); // 240: rotations
        buf.extend(f32s(&[0.0, 0.5])); // 272: translation times
        buf.extend(f32s(&[0.0, 0.0, 0.0, 0.0, 0.0, 3.0])); // 280: translations
        assert_eq!(buf.len(), 304);
        let views: Vec<serde_json::Value> = [
            (0, 36),
            (36, 6),
            (44, 12),
            (56, 48),
            (104, 128),
            (232, 8),
            (240, 32),
            (272, 8),
            (280, 24),
        ]
        .iter()
        .map(|(o, l)| serde_json::json!({"buffer": 0, "byteOffset": o, "byteLength": l}))
        .collect();
        let json = serde_json::json!({
            "asset": {"version": "2.0"},
            "scene": 0,
            "scenes": [{"nodes": [0, 2]}],
            "nodes": [
                {"children": [1]},
                {"translation": [0.0, 1.0, 0.0]},
                {"mesh": 0, "skin": 0, "translation": [5.0, 0.0, 0.0]}
            ],
            "skins": [{"joints": [0, 1], "inverseBindMatrices": 4}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "JOINTS_0": 2, "WEIGHTS_0": 3}, "indices": 1}]}],
            "animations": [{"name": "bend", "samplers": [
                {"input": 5, "output": 6, "interpolation": "LINEAR"},
                {"input": 7, "output": 8, "interpolation": "STEP"}
            ], "channels": [
                {"sampler": 0, "target": {"node": 1, "path": "rotation"}},
                {"sampler": 1, "target": {"node": 0, "path": "translation"}}
            ]}],
            "buffers": [{"byteLength": 304, "uri": format!("data:application/octet-stream;base64,{}", base64(&buf))}],
            "bufferViews": views,
            "accessors": [
                {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0.0, 0.5, 0.0], "max": [1.0, 2.0, 0.0]},
                {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"},
                {"bufferView": 2, "componentType": 5121, "count": 3, "type": "VEC4"},
                {"bufferView": 3, "componentType": 5126, "count": 3, "type": "VEC4"},
                {"bufferView": 4, "componentType": 5126, "count": 2, "type": "MAT4"},
                {"bufferView": 5, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [0.0], "max": [1.0]},
                {"bufferView": 6, "componentType": 5126, "count": 2, "type": "VEC4"},
                {"bufferView": 7, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [0.0], "max": [0.5]},
                {"bufferView": 8, "componentType": 5126, "count": 2, "type": "VEC3"}
            ]
        });
        let path = dir.join("bend.gltf");
        std::fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
        path
    }

    #[test]
    fn gltf_buffers_are_recorded_and_frame_memory_is_bounded() {
        let dir = tempfile::tempdir().unwrap();
        // The two-joint file with its buffer moved from a data URI to `skin.bin`.
        let embedded = two_joint_gltf(dir.path());
        let bin = gltf_scene::open(&embedded).unwrap().buffers[0].0.clone();
        std::fs::write(dir.path().join("skin.bin"), &bin).unwrap();
        let mut json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&embedded).unwrap()).unwrap();
        json["buffers"][0]["uri"] = "skin.bin".into();
        let path = dir.path().join("skin.gltf");
        std::fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
        let (seq, files) = load_animated_mesh_files(&path, "bend", 4.0, 3, 1.0, false, "").unwrap();
        assert_eq!(seq.frames.len(), 3);
        assert_eq!(files, vec![dir.path().join("skin.bin")]);
        assert_eq!(
            seq,
            load_animated_mesh(&embedded, "bend", 4.0, 3, 1.0, false).unwrap()
        );
        std::fs::remove_file(dir.path().join("skin.bin")).unwrap();
        let e = load_animated_mesh(&path, "bend", 4.0, 3, 1.0, false).unwrap_err();
        assert!(e.to_string().contains("skin.bin"), "{e}");
        // 100 000 frames of the bundled fox's 1728 vertices: 8 GB asked for by params in range.
        let e = load_animated_mesh(&fox(), "Walk", 1000.0, 100_000, 1.0, true).unwrap_err();
        let e = e.to_string();
        assert!(
            e.starts_with("100000 frames (params `frames` 100000") && e.contains("GB"),
            "{e}"
        );
    }

    #[test]
    fn analytic_two_joint_skin() {
        let dir = tempfile::tempdir().unwrap();
        let path = two_joint_gltf(dir.path());
        let seq = load_animated_mesh(&path, "bend", 4.0, 5, 1.0, false).unwrap();
        assert_eq!(seq.frames.len(), 5);
        let close = |a: &V3, b: V3| (a - b).norm() < 1e-6;
        // t = 0: the bind pose (the mesh node's translation (5, 0, 0) is ignored).
        let f0 = &seq.frames[0];
        assert!(close(&f0[0], V3::new(0.0, 0.5, 0.0)) && close(&f0[1], V3::new(0.0, 2.0, 0.0)));
        assert!(close(&f0[2], V3::new(1.0, 1.0, 0.0)));
        // t = 0.25: joint 1 rotated 22.5° about z, the root not yet stepped.
        let a = std::f64::consts::PI / 8.0;
        assert!(
            close(&seq.frames[1][1], V3::new(-a.sin(), 1.0 + a.cos(), 0.0)),
            "{:?}",
            seq.frames[1][1]
        );
        // t = 1: joint 1 at 90°, the root stepped to z = 3; the half/half vertex blends both.
        let f4 = &seq.frames[4];
        assert!(close(&f4[0], V3::new(0.0, 0.5, 3.0)), "{:?}", f4[0]);
        assert!(close(&f4[1], V3::new(-1.0, 1.0, 3.0)), "{:?}", f4[1]);
        assert!(close(&f4[2], V3::new(0.5, 1.5, 3.0)), "{:?}", f4[2]);
        // STEP holds the first key until t = 0.5 exactly.
        assert!(seq.frames[1][0].z.abs() < 1e-12 && (seq.frames[2][0].z - 3.0).abs() < 1e-12);
    }

    #[test]
    fn node_adapter_cooks() {
        let mut m = t4d_runtime::ParamMap::new();
        m.insert(
            "path".into(),
            t4d_runtime::ParamValue::Str(fox().to_string_lossy().into()),
        );
        m.insert("frames".into(), t4d_runtime::ParamValue::Int(2));
        let ctx = CookCtx::standalone("load", m);
        assert!(LoadAnimatedMesh.cook(&ctx, &Inputs::default()).is_ok());
    }
}

//! `LoadMesh`: a static target mesh — the character that Transfer4D retargets the captured motion onto
//! (Maheshwari & Narain, §4: the target is rigged by embedding the motion skeleton with Pinocchio, which needs
//! a welded, ideally watertight, single-component mesh).
//!
//! Formats: Wavefront OBJ (tobj, polygons triangulated), OFF (own parser: `#` comments, optional colour
//! columns, polygon faces fan-triangulated) and glTF/glb (the rest / bind pose via
//! [`gltf_scene`](crate::load_animated_mesh::gltf_scene), every mesh merged in world space).
//! With `weld` coincident vertices are merged ([`geom::weld`]). The `info` output reports vertex, triangle and
//! component counts, open edges and the extent.

use std::path::{Path, PathBuf};

use t4d_runtime::prelude::*;

use crate::geom;
use crate::load_animated_mesh::{gltf_scene, open_edge_count, WELD_TOL};
use crate::types::{Mesh, Metrics, V3};

/// Largest coordinate a mesh file may hold. Larger (finite) values are certainly corrupt data, and one such vertex
/// makes the extent so large that welding collapses the whole mesh.
pub const MAX_COORDINATE: f64 = 1e15;

/// Whether every coordinate of `p` is finite and within ±[`MAX_COORDINATE`].
pub fn sane_position(p: &V3) -> bool {
    p.iter().all(|c| c.is_finite() && c.abs() <= MAX_COORDINATE)
}

/// A vertex that is not [`sane_position`] ([`check_positions`]; the caller adds which file or frame).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error(
    "vertex {vertex} at ({}, {}, {}) is not finite or beyond ±{MAX_COORDINATE:e}",
    coordinate(position.x),
    coordinate(position.y),
    coordinate(position.z)
)]
pub struct PositionError {
    pub vertex: usize,
    pub position: V3,
}

/// A coordinate for a message: huge values in scientific notation.
fn coordinate(x: f64) -> String {
    if x.abs() < 1e6 {
        x.to_string()
    } else {
        format!("{x:e}")
    }
}

/// An error for the first vertex that is not [`sane_position`], if any (the caller adds which file or frame).
pub fn check_positions(positions: &[V3]) -> Result<(), PositionError> {
    match positions
        .iter()
        .enumerate()
        .find(|(_, p)| !sane_position(p))
    {
        None => Ok(()),
        Some((i, p)) => Err(PositionError {
            vertex: i,
            position: *p,
        }),
    }
}

/// The size of a regular file, or an error naming it (a device such as `/dev/zero` or a folder would be read
/// without end).
pub fn regular_file_len(path: &Path) -> Result<u64, NodeError> {
    let m = std::fs::metadata(path).map_err(|e| NodeError::io(path, e))?;
    if !m.is_file() {
        return Err(NodeError::io(path, "not a regular file"));
    }
    Ok(m.len())
}

/// Read a whole regular file (see [`regular_file_len`]).
pub fn read_regular_file(path: &Path) -> Result<Vec<u8>, NodeError> {
    use std::io::Read;
    let len = regular_file_len(path)?;
    let f = std::fs::File::open(path).map_err(|e| NodeError::io(path, e))?;
    let mut bytes = Vec::with_capacity(usize::try_from(len).unwrap_or(0).saturating_add(1));
    // Never more than the size the file had when it was checked, should it grow meanwhile.
    f.take(len)
        .read_to_end(&mut bytes)
        .map_err(|e| NodeError::io(path, e))?;
    Ok(bytes)
}

/// What is wrong with an OFF file ([`parse_off`]); line numbers are 1-based.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum OffError {
    #[error("empty file")]
    Empty,
    #[error("line {line}: expected an OFF header, found `{found}`")]
    Header { line: usize, found: String },
    #[error("missing vertex/face counts")]
    MissingCounts,
    #[error("missing {0} count")]
    MissingCount(&'static str),
    #[error("bad {0} count")]
    BadCount(&'static str),
    #[error("file ends after {read} of {total} vertices")]
    EndsInVertices { read: usize, total: usize },
    #[error("line {0}: bad vertex")]
    BadVertex(usize),
    #[error("line {0}: a vertex needs 3 finite coordinates within ±{MAX_COORDINATE:e}")]
    VertexRange(usize),
    #[error("file ends after {read} of {total} faces")]
    EndsInFaces { read: usize, total: usize },
    #[error("line {0}: bad face")]
    BadFace(usize),
    #[error("line {0}: a face needs at least 3 vertex indices")]
    ShortFace(usize),
    #[error("line {0}: bad vertex index")]
    BadIndex(usize),
    #[error("line {line}: vertex index {index} out of range ({vertices} vertices)")]
    IndexRange {
        line: usize,
        index: u32,
        vertices: usize,
    },
}

/// Parse OFF text (`OFF`, `COFF`, `NOFF`, … header; counts on the header line or the next one).
pub fn parse_off(text: &str) -> Result<Mesh, OffError> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.split('#').next().unwrap_or("").trim()))
        .filter(|(_, l)| !l.is_empty());
    let (hl, header) = lines.next().ok_or(OffError::Empty)?;
    let mut toks = header.split_whitespace();
    let magic = toks.next().unwrap_or("");
    if !magic.ends_with("OFF") {
        return Err(OffError::Header {
            line: hl,
            found: magic.to_string(),
        });
    }
    let mut counts: Vec<&str> = toks.collect();
    if counts.is_empty() {
        let (_, l) = lines.next().ok_or(OffError::MissingCounts)?;
        counts = l.split_whitespace().collect();
    }
    let parse_count = |s: Option<&&str>, what: &'static str| -> Result<usize, OffError> {
        s.ok_or(OffError::MissingCount(what))?
            .parse::<usize>()
            .map_err(|_| OffError::BadCount(what))
    };
    let nv = parse_count(counts.first(), "vertex")?;
    let nf = parse_count(counts.get(1), "face")?;
    // A header's counts only bound the reservation by what the text could hold (a vertex line has at least 6
    // bytes, a face line 8): a 26-byte file claiming 10¹¹ vertices fails at its end, not on allocation.
    let mut positions = Vec::with_capacity(nv.min(text.len() / 6));
    for k in 0..nv {
        let (ln, l) = lines
            .next()
            .ok_or(OffError::EndsInVertices { read: k, total: nv })?;
        let c: Vec<f64> = l
            .split_whitespace()
            .take(3)
            .map(|t| t.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| OffError::BadVertex(ln))?;
        if c.len() < 3
            || c.iter()
                .any(|x| !(x.is_finite() && x.abs() <= MAX_COORDINATE))
        {
            return Err(OffError::VertexRange(ln));
        }
        positions.push(V3::new(c[0], c[1], c[2]));
    }
    let mut triangles = Vec::with_capacity(nf.min(text.len() / 8));
    for k in 0..nf {
        let (ln, l) = lines
            .next()
            .ok_or(OffError::EndsInFaces { read: k, total: nf })?;
        let t: Vec<&str> = l.split_whitespace().collect();
        let n: usize = t
            .first()
            .and_then(|s| s.parse().ok())
            .ok_or(OffError::BadFace(ln))?;
        if n < 3 || t.len() < n + 1 {
            return Err(OffError::ShortFace(ln));
        }
        let idx: Vec<u32> = t[1..=n]
            .iter()
            .map(|s| s.parse::<u32>())
            .collect::<Result<_, _>>()
            .map_err(|_| OffError::BadIndex(ln))?;
        if let Some(bad) = idx.iter().find(|&&i| i as usize >= nv) {
            return Err(OffError::IndexRange {
                line: ln,
                index: *bad,
                vertices: nv,
            });
        }
        for i in 2..n {
            triangles.push([idx[0], idx[i - 1], idx[i]]);
        }
    }
    Ok(Mesh {
        positions,
        triangles,
        normals: vec![],
        pixel: vec![],
    })
}

/// Read an OBJ file: every model merged, polygons triangulated.
pub fn read_obj(path: &Path) -> Result<Mesh, NodeError> {
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ignore_points: true,
        ignore_lines: true,
    };
    let bytes = read_regular_file(path)?;
    // Materials (`mtllib`) are not used and not opened: a hostile `mtllib /dev/zero` would be read without end.
    let (models, _) = tobj::load_obj_buf(&mut std::io::Cursor::new(bytes), &opts, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .map_err(|e| NodeError::io(path, format!("cannot read OBJ: {e}")))?;
    let mut mesh = Mesh::default();
    for m in models {
        let off = mesh.positions.len() as u32;
        let p = &m.mesh.positions;
        let nv = p.len() / 3;
        mesh.positions.extend(
            (0..nv).map(|i| V3::new(p[3 * i] as f64, p[3 * i + 1] as f64, p[3 * i + 2] as f64)),
        );
        for t in m.mesh.indices.chunks_exact(3) {
            if t.iter().any(|&i| i as usize >= nv) {
                return Err(NodeError::io(
                    path,
                    format!("model `{}`: vertex index out of range", m.name),
                ));
            }
            mesh.triangles.push([t[0] + off, t[1] + off, t[2] + off]);
        }
    }
    Ok(mesh)
}

/// Read a mesh file by extension: `.obj`, `.off`, `.gltf` / `.glb` (rest pose, merged in world space).
pub fn read_mesh_file(path: &Path) -> Result<Mesh, NodeError> {
    read_mesh_file_recording(path, &mut Vec::new())
}

/// [`read_mesh_file`], pushing on `files` every other file it reads or looks for (a `.gltf`'s buffers).
pub fn read_mesh_file_recording(path: &Path, files: &mut Vec<PathBuf>) -> Result<Mesh, NodeError> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    let mesh = match ext.as_str() {
        "obj" => read_obj(path)?,
        "off" => {
            let text = String::from_utf8(read_regular_file(path)?)
                .map_err(|_| NodeError::io(path, "bad OFF file: not UTF-8 text"))?;
            parse_off(&text).map_err(|m| NodeError::io(path, format!("bad OFF file: {m}")))?
        }
        "gltf" | "glb" => {
            let asset = gltf_scene::open(path)?;
            files.extend(asset.files.iter().cloned());
            gltf_scene::rest_mesh(&gltf_scene::read_scene(&asset)?)
        }
        _ => {
            return Err(NodeError::io(
                path,
                "unknown mesh format (expected .obj, .off, .gltf or .glb)",
            ))
        }
    };
    check_positions(&mesh.positions).map_err(|m| NodeError::io(path, m))?;
    if mesh.positions.is_empty() || mesh.triangles.is_empty() {
        return Err(NodeError::io(path, "the mesh has no triangles"));
    }
    Ok(mesh)
}

/// Load, scale and optionally weld a mesh; normals are computed. Returns the mesh and its metrics.
pub fn load_mesh(path: &Path, weld: bool, scale: f64) -> Result<(Mesh, Metrics), NodeError> {
    load_mesh_recording(path, weld, scale, &mut Vec::new())
}

/// [`load_mesh`], pushing on `files` every other file it reads or looks for (see [`read_mesh_file_recording`]).
pub fn load_mesh_recording(
    path: &Path,
    weld: bool,
    scale: f64,
    files: &mut Vec<PathBuf>,
) -> Result<(Mesh, Metrics), NodeError> {
    if !(scale.is_finite() && scale != 0.0) {
        return Err(NodeError::invalid(format!(
            "param `scale`: {scale} must be finite and non-zero"
        )));
    }
    let mut mesh = read_mesh_file_recording(path, files)?;
    for p in &mut mesh.positions {
        *p *= scale;
    }
    if weld {
        mesh = geom::weld(&mesh, WELD_TOL).0;
        if mesh.triangles.is_empty() {
            return Err(NodeError::io(
                path,
                format!(
                    "no triangle is left after welding (extent {:e}: is a vertex far from the rest?)",
                    geom::bbox_diagonal(&mesh.positions)
                ),
            ));
        }
    } else {
        // Drop triangles that repeat a vertex; they carry no area and break mesh graphs.
        mesh.triangles
            .retain(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2]);
        mesh.normals = geom::vertex_normals(&mesh);
    }
    let metrics = mesh_metrics(&mesh);
    Ok((mesh, metrics))
}

/// Vertex, triangle and component counts, open (non-2-manifold) edges and the bbox diagonal.
pub fn mesh_metrics(mesh: &Mesh) -> Metrics {
    let mut m = Metrics::default();
    let (_, nc) = geom::components(mesh.positions.len(), &mesh.triangles);
    m.values
        .insert("vertices".into(), mesh.positions.len() as f64);
    m.values
        .insert("triangles".into(), mesh.triangles.len() as f64);
    m.values.insert("components".into(), nc as f64);
    m.values
        .insert("open_edges".into(), open_edge_count(&mesh.triangles) as f64);
    m.values
        .insert("extent".into(), geom::bbox_diagonal(&mesh.positions));
    m
}

t4d_runtime::params! {
    /// Parameters of [`LoadMesh`].
    pub struct LoadMeshParams {
        path: std::path::PathBuf = "data/horse/Horse.glb".into(), "mesh file: .obj, .off, .gltf or .glb", input_file();
        weld: bool = true, "merge coincident vertices (glTF stores split vertices)";
        scale: f64 = 1.0, "multiplies all positions", range(1e-6, 1e6);
    }
}

/// Loads a static target mesh.
pub struct LoadMesh;

impl Node for LoadMesh {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "LoadMesh",
            1,
            "Sources",
            "A static target mesh from OBJ, OFF or glTF/glb (rest pose, all meshes merged in world space).",
        )
        .output("mesh", PortType::Mesh, "the mesh with vertex normals")
        .output(
            "info",
            PortType::Metrics,
            "vertices, triangles, components, open_edges, extent",
        )
        .params::<LoadMeshParams>()
    }
    fn cook(&self, ctx: &CookCtx, _inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: LoadMeshParams = ctx.params()?;
        let mut files = Vec::new();
        let loaded = load_mesh_recording(&p.path, p.weld, p.scale, &mut files);
        // Recorded on failure too: creating a missing `.bin` must re-cook.
        for f in files {
            ctx.read(f);
        }
        let (mesh, info) = loaded?;
        Outputs::new().with("mesh", mesh)?.with("info", info)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(LoadMesh);
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    use crate::test_data::shared;
    fn v(m: &Metrics, k: &str) -> f64 {
        m.values[k]
    }

    /// A unit cube as 6 quads with comments, a colour column and duplicated corner vertices.
    const CUBE_OFF: &str = "# a cube\nOFF\n# counts\n10 6 0\n\
        0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n1 0 1\n1 1 1\n0 1 1 # trailing comment\n\
        1 0 0 0.5 0.5 0.5\n0 0 0\n\
        4 0 3 2 1\n4 4 5 6 7\n4 0 1 5 4\n4 1 2 6 5\n4 2 3 7 6\n4 3 0 4 7\n";

    #[test]
    fn off_parser_fans_polygons_and_skips_comments() {
        let m = parse_off(CUBE_OFF).unwrap();
        assert_eq!(m.positions.len(), 10);
        assert_eq!(m.triangles.len(), 12);
        assert_eq!(m.triangles[0], [0, 3, 2]);
        assert_eq!(m.triangles[1], [0, 2, 1]);
        // Counts on the header line.
        let m = parse_off("OFF 3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
        assert!(parse_off("OFF 3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
            .unwrap_err()
            .to_string()
            .contains("out of range"));
        assert!(parse_off("PLY\n").is_err());
        assert!(parse_off("OFF\n3 1 0\n0 0 0\n1 0\n").is_err());
        assert!(parse_off("OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").is_err());
    }

    #[test]
    fn off_and_obj_files_load_welded_watertight() {
        let dir = tempfile::tempdir().unwrap();
        let off = dir.path().join("cube.off");
        std::fs::write(&off, CUBE_OFF).unwrap();
        let (m, info) = load_mesh(&off, true, 2.0).unwrap();
        // The two unused extra vertices coincide with corners and weld away.
        assert_eq!(v(&info, "vertices"), 8.0);
        assert_eq!(v(&info, "triangles"), 12.0);
        assert_eq!(v(&info, "components"), 1.0);
        assert_eq!(v(&info, "open_edges"), 0.0);
        assert!((v(&info, "extent") - 2.0 * 3f64.sqrt()).abs() < 1e-12);
        assert_eq!(m.normals.len(), 8);
        // Outward normals: the corner (2,2,2) points along +(1,1,1).
        let i = m
            .positions
            .iter()
            .position(|p| *p == V3::repeat(2.0))
            .unwrap();
        assert!(m.normals[i].dot(&V3::repeat(1.0)) > 0.0);

        let obj = dir.path().join("quads.obj");
        std::fs::write(
            &obj,
            "# two quads sharing an edge, two objects\no a\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n\
             f 1 2 3 4\no b\nv 1 0 0\nv 2 0 0\nv 2 1 0\nv 1 1 0\nf 5 6 7 8\n",
        )
        .unwrap();
        let (_, info) = load_mesh(&obj, true, 1.0).unwrap();
        assert_eq!(v(&info, "vertices"), 6.0);
        assert_eq!(v(&info, "triangles"), 4.0);
        assert_eq!(v(&info, "components"), 1.0);
        let (_, info) = load_mesh(&obj, false, 1.0).unwrap();
        assert_eq!(v(&info, "vertices"), 8.0);
        assert_eq!(v(&info, "components"), 2.0);
    }

    #[test]
    fn errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.obj");
        assert!(load_mesh(&missing, true, 1.0)
            .unwrap_err()
            .to_string()
            .contains("missing.obj"));
        let bad = dir.path().join("bad.off");
        std::fs::write(&bad, "OFF\n1 1 0\n0 0 0\n3 0 0 5\n").unwrap();
        let e = load_mesh(&bad, true, 1.0).unwrap_err().to_string();
        assert!(e.contains("bad.off") && e.contains("out of range"), "{e}");
        let unknown = dir.path().join("mesh.stl");
        std::fs::write(&unknown, "solid").unwrap();
        assert!(load_mesh(&unknown, true, 1.0)
            .unwrap_err()
            .to_string()
            .contains("unknown mesh format"));
        let glb = dir.path().join("broken.glb");
        std::fs::write(&glb, b"glTF\x02\x00\x00\x00").unwrap();
        assert!(load_mesh(&glb, true, 1.0)
            .unwrap_err()
            .to_string()
            .contains("broken.glb"));
        let empty = dir.path().join("empty.obj");
        std::fs::write(&empty, "# nothing\n").unwrap();
        assert!(load_mesh(&empty, true, 1.0).is_err());
    }

    #[test]
    fn header_counts_never_allocate_beyond_the_file() {
        // 26 bytes claiming 10¹¹ vertices: the old parser reserved 2.4 TB and aborted.
        let text = "OFF\n99999999999 1 0\n0 0 0\n";
        assert_eq!(text.len(), 26);
        let e = parse_off(text).unwrap_err().to_string();
        assert!(
            e.contains("file ends after 1 of 99999999999 vertices"),
            "{e}"
        );
        let e = parse_off("OFF 3 99999999999 0\n0 0 0\n1 0 0\n0 1 0\n").unwrap_err();
        assert_eq!(
            e,
            OffError::EndsInFaces {
                read: 0,
                total: 99999999999
            }
        );
        let e = e.to_string();
        assert!(e.contains("file ends after 0 of 99999999999 faces"), "{e}");
    }

    #[test]
    fn far_or_infinite_vertices_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let obj = |w: &str| format!("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 {w}\nf 1 2 3\nf 1 2 4\n");
        let cases = [
            (
                "far.off",
                "OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1e38\n3 0 1 2\n3 0 1 3\n".to_string(),
                "line 6: a vertex needs 3 finite coordinates within ±1e15",
            ),
            ("inf.obj", obj("inf"), "inf.obj: vertex 3 at (0, 0, inf)"),
            ("far.obj", obj("1e38"), "vertex 3 at (0, 0, 9.99"),
            // Far but allowed: welding collapses the mesh; an error naming the file, not an empty mesh later.
            ("weld.obj", obj("1e14"), "no triangle is left after welding"),
        ];
        for (name, text, want) in cases {
            let path = dir.path().join(name);
            std::fs::write(&path, text).unwrap();
            let e = load_mesh(&path, true, 1.0).unwrap_err().to_string();
            assert!(e.contains(name) && e.contains(want), "{e}");
        }
    }

    #[cfg(unix)]
    #[test]
    fn devices_and_material_files_are_not_read() {
        let dir = tempfile::tempdir().unwrap();
        let dev = dir.path().join("zero.off");
        std::os::unix::fs::symlink("/dev/zero", &dev).unwrap();
        let e = load_mesh(&dev, true, 1.0).unwrap_err().to_string();
        assert!(
            e.contains("zero.off") && e.contains("not a regular file"),
            "{e}"
        );
        let obj = dir.path().join("tri.obj");
        std::fs::write(
            &obj,
            "mtllib /dev/zero\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
        )
        .unwrap();
        let (m, _) = load_mesh(&obj, false, 1.0).unwrap();
        assert_eq!(m.triangles.len(), 1);
    }

    #[test]
    fn gltf_buffers_are_recorded() {
        let dir = tempfile::tempdir().unwrap();
        let path = crate::load_animated_mesh::gltf_scene::tests::triangle_gltf(
            dir.path(),
            "tri.bin",
            Some("tri.bin"),
            44,
        );
        let mut files = Vec::new();
        let (m, _) = load_mesh_recording(&path, false, 1.0, &mut files).unwrap();
        assert_eq!(m.triangles.len(), 1);
        assert_eq!(files, vec![dir.path().join("tri.bin")]);
        std::fs::remove_file(dir.path().join("tri.bin")).unwrap();
        let e = load_mesh(&path, false, 1.0).unwrap_err().to_string();
        assert!(e.contains("tri.bin"), "{e}");
    }

    #[test]
    fn bundled_horse_and_fox_rest_pose() {
        let horse = PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../data/horse/Horse.glb"
        ));
        let (m, info) = load_mesh(&horse, true, 1.0).unwrap();
        assert_eq!(v(&info, "vertices"), 494.0);
        assert_eq!(v(&info, "components"), 1.0);
        assert_eq!(v(&info, "open_edges"), 0.0);
        assert_eq!(m.normals.len(), 494);
        let (_, raw) = load_mesh(&horse, false, 1.0).unwrap();
        assert_eq!(v(&raw, "vertices"), 796.0);
        let fox = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/fox/Fox.glb"));
        let (_, info) = load_mesh(&fox, true, 0.01).unwrap();
        assert_eq!(v(&info, "vertices"), 290.0);
        assert_eq!(v(&info, "open_edges"), 0.0);
        assert!(v(&info, "extent") > 0.5 && v(&info, "extent") < 5.0);
    }

    #[test]
    fn libigl_cow_and_camel() {
        if let Some(p) = shared("libigl-static-meshes/cow.off") {
            let (_, info) = load_mesh(&p, true, 1.0).unwrap();
            eprintln!("cow: {info:?}");
            // cow.off stores vertex 2761 as an exact duplicate of vertex 621 (both used): welding merges it.
            assert_eq!(v(&info, "vertices"), 2761.0);
            assert_eq!(v(&info, "components"), 1.0);
            let (_, raw) = load_mesh(&p, false, 1.0).unwrap();
            assert_eq!(v(&raw, "vertices"), 2762.0);
            assert_eq!(v(&raw, "triangles"), 5520.0);
        }
        if let Some(p) = shared("libigl-static-meshes/camel_b.obj") {
            let (_, info) = load_mesh(&p, true, 1.0).unwrap();
            eprintln!("camel_b: {info:?}");
            // 2032 stored vertices, 1789 distinct positions (the count Pinocchio reports): watertight once welded.
            assert_eq!(v(&info, "vertices"), 1789.0);
            assert_eq!(v(&info, "components"), 1.0);
            assert_eq!(v(&info, "open_edges"), 0.0);
            let (_, raw) = load_mesh(&p, false, 1.0).unwrap();
            assert_eq!(v(&raw, "vertices"), 2032.0);
        }
        if let Some(p) = shared("libigl-static-meshes/horse_quad.obj") {
            let (_, info) = load_mesh(&p, true, 1.0).unwrap();
            assert_eq!(v(&info, "vertices"), 2400.0);
            // Quads become two triangles each: twice as many triangles as vertices on a closed genus-0 mesh.
            assert!((v(&info, "triangles") - 2.0 * 2400.0).abs() <= 4.0);
        }
    }

    #[test]
    fn node_adapter_cooks() {
        let mut m = t4d_runtime::ParamMap::new();
        let horse = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/horse/Horse.glb");
        m.insert("path".into(), t4d_runtime::ParamValue::Str(horse.into()));
        let ctx = CookCtx::standalone("mesh", m);
        assert!(LoadMesh.cook(&ctx, &Inputs::default()).is_ok());
    }
}

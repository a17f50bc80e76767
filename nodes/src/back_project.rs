//! # BackProject — depth frames to point clouds and the incomplete source mesh
//!
//! Transfer4D (Maheshwari & Narain), Sec. 3.1, Eq. 1: each pixel `(u, v)` of depth `D(u, v)` back-projects to the
//! camera-space point `p = D(u, v) · K⁻¹ [u, v, 1]ᵀ`. The object is segmented by the video's mask (or by a depth
//! range). The *incomplete mesh* of the source frame joins adjacent pixels: each 2×2 pixel quad is split into two
//! triangles along its shorter 3D diagonal (the paper's code, from NeuralTracking's `compute_mesh_from_depth`,
//! always uses the same diagonal), and a triangle is kept when all its edges are at most `max_edge` (0.05 m in the
//! paper). The boundary is then eroded exactly as their `erode_mesh` does: in each iteration, count the faces
//! incident to every vertex and keep only the faces whose three vertices each lie in at least
//! `erosion_min_neighbors` faces (1 iteration, 3 faces in the paper). Vertices left without a face are dropped; each
//! remaining vertex records its pixel in `Mesh::pixel`. (Their pipeline only uses the erosion to choose where graph
//! nodes may be sampled; here the eroded mesh itself is the output, so ragged one-pixel boundary fringes do not
//! reach the later steps.)
//!
//! Vertex normals are area-weighted ([`geom::vertex_normals`](crate::geom::vertex_normals)); cloud normals come
//! from the depth image's 4-neighbours (central differences, one-sided at gaps, never across a jump larger than
//! `max_edge`); both are oriented toward the camera. With `normal_window` k > 1, both come from the neighbours k
//! pixels away instead (the nearest valid one within the jump limit where that one is not): sensor noise tilts
//! tangents that span k pixels k times less (off by default; docs/quality.md, session 37). Where no tangent exists (an isolated pixel) the cloud normal is
//! the direction to the camera.
//!
//! With `world_frame`, points and normals are mapped by the camera's `cam_to_world` (normals by its inverse
//! transpose): a `RenderDepth` video then comes out in the scaled model frame (+Y up), a real capture (identity
//! `cam_to_world`) stays in camera space. `PointClouds::camera` keeps the full camera, so pixel-space reasoning
//! maps world points back with the inverse of `cam_to_world`.

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::types::{Camera, DepthFrame, DepthVideo, Mesh, PointCloud, PointClouds, M3, M4, V3};

/// Everything that defines a back-projection besides the video.
#[derive(Clone, Debug, PartialEq)]
pub struct BackProjectSettings {
    /// Segment by the video's mask when it has one.
    pub use_mask: bool,
    /// Depth range kept (metres); applies with or without a mask.
    pub near: f64,
    pub far: f64,
    pub source_frame: usize,
    /// Longest triangle edge joining adjacent pixels (scene units).
    pub max_edge: f64,
    pub erosion_iterations: u32,
    pub erosion_min_neighbors: u32,
    /// Map points and normals by `camera.cam_to_world`.
    pub world_frame: bool,
    /// Normals from the neighbours this many pixels away (1 = the 4-neighbours).
    pub normal_window: u32,
}

impl Default for BackProjectSettings {
    fn default() -> Self {
        BackProjectSettings {
            use_mask: true,
            near: 0.0,
            far: 10.0,
            source_frame: 0,
            max_edge: 0.05,
            erosion_iterations: 1,
            erosion_min_neighbors: 3,
            world_frame: true,
            normal_window: 1,
        }
    }
}

/// Eq. 1 over a frame: the camera-space point of every object pixel; `V3::zeros()` (z = 0) marks pixels that are
/// not object or have no valid depth (non-finite, ≤ 0, outside [near, far], or outside the mask).
pub fn point_image(frame: &DepthFrame, cam: &Camera, s: &BackProjectSettings) -> Vec<V3> {
    let w = cam.width as usize;
    let mask = if s.use_mask {
        frame.mask.as_deref()
    } else {
        None
    };
    frame
        .depth
        .iter()
        .enumerate()
        .map(|(i, &d)| {
            let d = d as f64;
            let in_mask = mask.is_none_or(|m| m.get(i).is_some_and(|&v| v != 0));
            if d.is_finite() && d > 0.0 && d >= s.near && d <= s.far && in_mask {
                cam.back_project((i % w) as f64, (i / w) as f64, d)
            } else {
                V3::zeros()
            }
        })
        .collect()
}

fn valid(p: &V3) -> bool {
    p.z > 0.0
}

/// The pixel-grid mesh of a point image (camera frame): each 2×2 quad is split along its shorter diagonal (with
/// three valid corners, the one triangle they form), triangles with an edge longer than `max_edge` are dropped.
/// Triangles are wound so that their normals face the camera. Only vertices used by a triangle are created;
/// `Mesh::pixel` records their pixels. No normals.
pub fn depth_to_mesh(points: &[V3], width: usize, height: usize, max_edge: f64) -> Mesh {
    let mut vid = vec![u32::MAX; points.len()];
    let mut mesh = Mesh::default();
    let short = |a: usize, b: usize| (points[a] - points[b]).norm() <= max_edge;
    for y in 0..height.saturating_sub(1) {
        for x in 0..width.saturating_sub(1) {
            let i00 = y * width + x;
            let (i10, i01, i11) = (i00 + 1, i00 + width, i00 + width + 1);
            let (v00, v10, v01, v11) = (
                valid(&points[i00]),
                valid(&points[i10]),
                valid(&points[i01]),
                valid(&points[i11]),
            );
            let mut tris: [Option<[usize; 3]>; 2] = [None, None];
            if v00 && v10 && v01 && v11 {
                let d_main = (points[i00] - points[i11]).norm();
                let d_anti = (points[i01] - points[i10]).norm();
                if d_anti <= d_main {
                    tris = [Some([i00, i01, i10]), Some([i11, i10, i01])];
                } else {
                    tris = [Some([i00, i01, i11]), Some([i00, i11, i10])];
                }
            } else if v00 && v01 && v10 {
                tris[0] = Some([i00, i01, i10]);
            } else if v11 && v10 && v01 {
                tris[0] = Some([i11, i10, i01]);
            } else if v00 && v01 && v11 {
                tris[0] = Some([i00, i01, i11]);
            } else if v00 && v11 && v10 {
                tris[0] = Some([i00, i11, i10]);
            }
            for t in tris.into_iter().flatten() {
                if short(t[0], t[1]) && short(t[1], t[2]) && short(t[2], t[0]) {
                    let tri = t.map(|i| {
                        if vid[i] == u32::MAX {
                            vid[i] = mesh.positions.len() as u32;
                            mesh.positions.push(points[i]);
                            mesh.pixel.push(i as u32);
                        }
                        vid[i]
                    });
                    mesh.triangles.push(tri);
                }
            }
        }
    }
    mesh
}

/// Boundary erosion of the paper's code: per iteration, keep the faces whose three vertices each belong to at
/// least `min_neighbors` faces (counted on the faces that survived the previous iteration).
pub fn erode_faces(
    n_vertices: usize,
    triangles: &[[u32; 3]],
    iterations: u32,
    min_neighbors: u32,
) -> Vec<[u32; 3]> {
    let mut faces = triangles.to_vec();
    for _ in 0..iterations {
        let mut count = vec![0u32; n_vertices];
        for t in &faces {
            for &v in t {
                count[v as usize] += 1;
            }
        }
        faces.retain(|t| t.iter().all(|&v| count[v as usize] >= min_neighbors));
    }
    faces
}

/// Drop vertices used by no triangle (keeping `pixel` and `normals` aligned).
pub fn drop_isolated(mesh: &Mesh) -> Mesh {
    let mut map = vec![u32::MAX; mesh.positions.len()];
    let mut out = Mesh::default();
    for t in &mesh.triangles {
        for &v in t {
            let v = v as usize;
            if map[v] == u32::MAX {
                map[v] = out.positions.len() as u32;
                out.positions.push(mesh.positions[v]);
                if let Some(p) = mesh.pixel.get(v) {
                    out.pixel.push(*p);
                }
                if let Some(n) = mesh.normals.get(v) {
                    out.normals.push(*n);
                }
            }
        }
    }
    out.triangles = mesh
        .triangles
        .iter()
        .map(|t| t.map(|v| map[v as usize]))
        .collect();
    out
}

/// Flip `n` (camera frame) to face the camera at the origin from point `p`.
fn toward_camera(n: V3, p: &V3) -> V3 {
    if n.dot(p) > 0.0 {
        -n
    } else {
        n
    }
}

/// Normals of a point image from its 4-neighbours (camera frame, facing the camera); pixels without a valid point
/// get a zero vector, pixels without any tangent the direction to the camera.
///
/// With `window` k > 1 the neighbours are taken k pixels away (the nearest valid one within the jump limit when
/// that one is not), so that the tangents span k pixels and sensor noise tilts them k times less.
pub fn depth_normals(
    points: &[V3],
    width: usize,
    height: usize,
    max_edge: f64,
    window: u32,
) -> Vec<V3> {
    let k = window.max(1) as usize;
    // The neighbour `o` pixels along (dx, dy) from pixel i, for the largest o ≤ k that is valid and within the
    // jump limit.
    let near = |p: &V3, i: usize, dx: isize, dy: isize| -> Option<V3> {
        let (x, y) = ((i % width) as isize, (i / width) as isize);
        (1..=k as isize).rev().find_map(|o| {
            let (xx, yy) = (x + dx * o, y + dy * o);
            if xx < 0 || yy < 0 || xx >= width as isize || yy >= height as isize {
                return None;
            }
            let q = points[yy as usize * width + xx as usize];
            (valid(&q) && (q - p).norm() <= max_edge).then_some(q)
        })
    };
    (0..points.len())
        .map(|i| {
            let p = points[i];
            if !valid(&p) {
                return V3::zeros();
            }
            let l = near(&p, i, -1, 0);
            let r = near(&p, i, 1, 0);
            let u = near(&p, i, 0, -1);
            let d = near(&p, i, 0, 1);
            let tangent = |a: Option<V3>, b: Option<V3>| match (a, b) {
                (None, None) => None,
                (a, b) => Some(b.unwrap_or(p) - a.unwrap_or(p)),
            };
            let fallback = -p.normalize();
            match (tangent(l, r), tangent(u, d)) {
                (Some(tx), Some(ty)) => {
                    let n = tx.cross(&ty);
                    let len = n.norm();
                    if len > 0.0 && len.is_finite() {
                        toward_camera(n / len, &p)
                    } else {
                        fallback
                    }
                }
                _ => fallback,
            }
        })
        .collect()
}

/// The affine map of points and the linear map of normals (inverse transpose) of a `cam_to_world`.
fn world_maps(m: &M4) -> Result<(M3, V3, M3), NodeError> {
    if !m.iter().all(|v| v.is_finite()) {
        return Err(NodeError::invalid(
            "the camera's cam_to_world is not finite",
        ));
    }
    let lin: M3 = m.fixed_view::<3, 3>(0, 0).into_owned();
    let t: V3 = m.fixed_view::<3, 1>(0, 3).into_owned();
    let normal = lin
        .try_inverse()
        .ok_or_else(|| NodeError::invalid("the camera's cam_to_world is singular"))?
        .transpose();
    Ok((lin, t, normal))
}

/// Validate a depth video against its camera.
pub fn check_video(video: &DepthVideo) -> Result<(), NodeError> {
    crate::render_depth::check_camera(&video.camera)?;
    if video.frames.is_empty() {
        return Err(NodeError::invalid("the video has no frames"));
    }
    let n = video.camera.pixels();
    for (f, fr) in video.frames.iter().enumerate() {
        if fr.depth.len() != n {
            return Err(NodeError::invalid(format!(
                "frame {f} has {} depth values for a {}×{} camera",
                fr.depth.len(),
                video.camera.width,
                video.camera.height
            )));
        }
        if let Some(m) = &fr.mask {
            if m.len() != n {
                return Err(NodeError::invalid(format!(
                    "the mask of frame {f} has {} values for a {}×{} camera",
                    m.len(),
                    video.camera.width,
                    video.camera.height
                )));
            }
        }
    }
    Ok(())
}

/// Back-project a depth video: the eroded incomplete mesh of the source frame and a point cloud per frame.
pub fn back_project(
    video: &DepthVideo,
    s: &BackProjectSettings,
) -> Result<(Mesh, PointClouds), NodeError> {
    check_video(video)?;
    check_settings(video, s)?;
    let cam = &video.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let map = WorldMap(if s.world_frame {
        Some(world_maps(&cam.cam_to_world)?)
    } else {
        None
    });

    let clouds: Vec<(PointCloud, Option<Vec<V3>>)> = video
        .frames
        .par_iter()
        .enumerate()
        .map(|(f, fr)| frame_cloud(f, fr, cam, s, &map))
        .collect::<Result<_, NodeError>>()?;
    let mut frames = Vec::with_capacity(clouds.len());
    let mut source_points = None;
    for (c, p) in clouds {
        frames.push(c);
        if p.is_some() {
            source_points = p;
        }
    }
    let points = source_points.unwrap_or_default();

    let mut mesh = source_mesh(&points, w, h, s, frames[s.source_frame].points.len())?;
    for (p, n) in mesh.positions.iter_mut().zip(mesh.normals.iter_mut()) {
        (*p, *n) = map.apply(*p, *n);
    }
    Ok((
        mesh,
        PointClouds {
            frames,
            fps: video.fps,
            camera: Some(cam.clone()),
        },
    ))
}

/// Check the settings against the video: a positive `max_edge`, a non-empty depth range, an existing source
/// frame.
fn check_settings(video: &DepthVideo, s: &BackProjectSettings) -> Result<(), NodeError> {
    if !(s.max_edge.is_finite() && s.max_edge > 0.0) {
        return Err(NodeError::invalid("max_edge must be positive"));
    }
    if !(s.near.is_finite() && s.far > s.near) {
        return Err(NodeError::invalid(format!(
            "depth range [{}, {}] is empty",
            s.near, s.far
        )));
    }
    if s.source_frame >= video.frames.len() {
        return Err(NodeError::invalid(format!(
            "source_frame {} is beyond the video's {} frames",
            s.source_frame,
            video.frames.len()
        )));
    }
    Ok(())
}

/// The map of points and normals to the output frame: `cam_to_world` (its linear part, translation and normal
/// matrix) with `world_frame`, else the identity.
struct WorldMap(Option<(M3, V3, M3)>);

impl WorldMap {
    fn apply(&self, p: V3, n: V3) -> (V3, V3) {
        match &self.0 {
            Some((lin, t, nm)) => (lin * p + t, (nm * n).try_normalize(0.0).unwrap_or(n)),
            None => (p, n),
        }
    }
}

/// The point cloud of frame `f` (Eq. 1, in the output frame) and, for the source frame, its camera-space point
/// image; an error naming the pixel when a point is not finite or out of range.
fn frame_cloud(
    f: usize,
    fr: &DepthFrame,
    cam: &Camera,
    s: &BackProjectSettings,
    map: &WorldMap,
) -> Result<(PointCloud, Option<Vec<V3>>), NodeError> {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let pts = point_image(fr, cam, s);
    let normals = depth_normals(&pts, w, h, s.max_edge, s.normal_window);
    let mut cloud = PointCloud::default();
    for (i, p) in pts.iter().enumerate() {
        if valid(p) {
            let (pw, nw) = map.apply(*p, normals[i]);
            if !(crate::load_mesh::sane_position(p) && crate::load_mesh::sane_position(&pw)) {
                return Err(NodeError::invalid(format!(
                    "frame {f}, pixel ({}, {}) at depth {} m back-projects to ({:e}, {:e}, \
                     {:e}): not finite or beyond ±{:e}; check the camera's intrinsics (fx {} fy {} cx {} \
                     cy {}) and cam_to_world",
                    i % w,
                    i / w,
                    fr.depth[i],
                    pw.x,
                    pw.y,
                    pw.z,
                    crate::load_mesh::MAX_COORDINATE,
                    cam.fx,
                    cam.fy,
                    cam.cx,
                    cam.cy
                )));
            }
            cloud.points.push(pw);
            cloud.normals.push(nw);
            cloud.pixel.push(i as u32);
        }
    }
    Ok((cloud, (f == s.source_frame).then_some(pts)))
}

/// The incomplete mesh of the source frame's point image (camera space): pixel grid triangles, eroded, isolated
/// vertices dropped, normals toward the camera. `object_pixels` (the frame's point count) is for the error.
fn source_mesh(
    points: &[V3],
    w: usize,
    h: usize,
    s: &BackProjectSettings,
    object_pixels: usize,
) -> Result<Mesh, NodeError> {
    let grid = depth_to_mesh(points, w, h, s.max_edge);
    if grid.triangles.is_empty() {
        return Err(NodeError::invalid(format!(
            "source frame {} has no triangles ({} object pixels; check the mask, near/far and \
             max_edge)",
            s.source_frame, object_pixels
        )));
    }
    let faces = erode_faces(
        grid.positions.len(),
        &grid.triangles,
        s.erosion_iterations,
        s.erosion_min_neighbors,
    );
    if faces.is_empty() {
        return Err(NodeError::invalid(format!(
            "erosion ({} iterations, {} neighbours) removed all {} triangles of source frame {}",
            s.erosion_iterations,
            s.erosion_min_neighbors,
            grid.triangles.len(),
            s.source_frame
        )));
    }
    let mut mesh = drop_isolated(&Mesh {
        triangles: faces,
        ..grid
    });
    mesh.normals = if s.normal_window > 1 && mesh.pixel.len() == mesh.positions.len() {
        // The wider window's depth normals at the vertices' pixels (area-weighted face normals span one pixel).
        let image = depth_normals(points, w, h, s.max_edge, s.normal_window);
        mesh.pixel.iter().map(|&i| image[i as usize]).collect()
    } else {
        crate::geom::vertex_normals(&mesh)
            .into_iter()
            .zip(&mesh.positions)
            .map(|(n, p)| toward_camera(n, p))
            .collect()
    };
    Ok(mesh)
}

t4d_runtime::params! {
    /// Parameters of [`BackProjectNode`].
    pub struct BackProjectParams {
        use_mask: bool = true, "segment the object by the video's mask when it has one";
        near: f64 = 0.0, "pixels closer than this are dropped", range(0.0, 1.0e4), unit("m");
        far: f64 = 10.0, "pixels farther than this are dropped", range(0.0, 1.0e4), unit("m");
        source_frame: u32 = 0, "frame whose incomplete mesh is built", range(0.0, 1.0e7);
        max_edge: f64 = 0.05, "adjacent pixels are joined when all triangle edges are at most this", range(1.0e-6, 1.0e4), unit("m");
        erosion_iterations: u32 = 1, "boundary erosion iterations of the source mesh", range(0.0, 100.0);
        erosion_min_neighbors: u32 = 3, "a face survives an erosion iteration when each of its vertices lies in at least this many faces", range(0.0, 12.0);
        world_frame: bool = true, "map points and normals by the camera's cam_to_world (renders: scaled model frame, +Y up)";
        normal_window: u32 = 1, "normals (of the clouds and the source mesh) from the neighbours this many pixels away: wider tangents tilt less under sensor noise (1 = the 4-neighbours for the clouds, area-weighted faces for the mesh)", range(1.0, 16.0);
    }
}

/// Node adapter of [`back_project`].
pub struct BackProjectNode;

impl Node for BackProjectNode {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "BackProject",
            1,
            "Sources",
            "Eq. 1: depth frames to point clouds, and the eroded incomplete mesh of the source frame.",
        )
        .input("video", PortType::DepthVideo, "depth frames with intrinsics (and masks)")
        .output(
            "mesh",
            PortType::Mesh,
            "incomplete mesh of the source frame (normals toward the camera, pixel per vertex)",
        )
        .output(
            "clouds",
            PortType::PointClouds,
            "one point cloud per frame with normals and pixel indices",
        )
        .params::<BackProjectParams>()
    }

    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: BackProjectParams = ctx.params()?;
        let video = inputs.get::<DepthVideo>("video")?;
        let s = BackProjectSettings {
            use_mask: p.use_mask,
            near: p.near,
            far: p.far,
            source_frame: p.source_frame as usize,
            max_edge: p.max_edge,
            erosion_iterations: p.erosion_iterations,
            erosion_min_neighbors: p.erosion_min_neighbors,
            world_frame: p.world_frame,
            normal_window: p.normal_window,
        };
        ctx.progress(
            0.0,
            format!("back-projecting {} frames", video.frames.len()),
        );
        let (mesh, clouds) = back_project(&video, &s)?;
        ctx.progress(1.0, "done");
        Outputs::new().with("mesh", mesh)?.with("clouds", clouds)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(BackProjectNode);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render_depth::{self, tests::fox_sequence, transform_point, truth_point};

    fn small_camera(w: u32, h: u32) -> Camera {
        Camera {
            width: w,
            height: h,
            fx: 50.0,
            fy: 50.0,
            cx: w as f64 / 2.0,
            cy: h as f64 / 2.0,
            cam_to_world: M4::identity(),
        }
    }

    fn video(cam: Camera, depth: Vec<f32>, mask: Option<Vec<u8>>) -> DepthVideo {
        DepthVideo {
            camera: cam,
            fps: 30.0,
            frames: vec![DepthFrame { depth, mask }],
            truth: None,
        }
    }

    #[test]
    fn tilted_plane_follows_eq1() {
        let cam = small_camera(40, 30);
        // Plane z = 1 + 0.3·X: depth at a pixel is 1 / (1 − 0.3 (u − cx)/fx).
        let depth: Vec<f32> = (0..40 * 30)
            .map(|i| (1.0 / (1.0 - 0.3 * ((i % 40) as f64 - 20.0) / 50.0)) as f32)
            .collect();
        let v = video(cam.clone(), depth.clone(), None);
        let s = BackProjectSettings {
            erosion_iterations: 0,
            ..Default::default()
        };
        let (mesh, clouds) = back_project(&v, &s).unwrap();
        let c = &clouds.frames[0];
        assert_eq!(c.points.len(), 40 * 30);
        let plane_n = V3::new(0.3, 0.0, -1.0).normalize(); // facing the camera (−Z)
        for (k, p) in c.points.iter().enumerate() {
            let i = c.pixel[k] as usize;
            let expect = cam.back_project((i % 40) as f64, (i / 40) as f64, depth[i] as f64);
            assert_eq!(*p, expect);
            assert!((p.z - (1.0 + 0.3 * p.x)).abs() < 1e-6);
            assert!((c.normals[k] - plane_n).norm() < 1e-5, "{:?}", c.normals[k]);
        }
        // Full grid: 2 triangles per quad, every pixel a vertex, normals of the plane.
        assert_eq!(mesh.triangles.len(), 2 * 39 * 29);
        assert_eq!(mesh.positions.len(), 40 * 30);
        for (k, p) in mesh.positions.iter().enumerate() {
            assert_eq!(
                *p,
                c.points[c.pixel.iter().position(|&q| q == mesh.pixel[k]).unwrap()]
            );
            assert!((mesh.normals[k] - plane_n).norm() < 1e-5);
        }
        // Triangles face the camera as wound.
        for t in &mesh.triangles {
            let [a, b, cc] = t.map(|i| mesh.positions[i as usize]);
            assert!((b - a).cross(&(cc - a)).dot(&plane_n) > 0.0);
        }
        // Default erosion (1 iteration, ≥ 3 faces) removes only faces at the corners and where the diagonal
        // choice flips along the border.
        let (eroded, _) = back_project(&v, &BackProjectSettings::default()).unwrap();
        assert!(eroded.triangles.len() < mesh.triangles.len());
        assert!(eroded.triangles.len() >= mesh.triangles.len() - 20);
    }

    #[test]
    fn wider_normal_window_is_exact_on_a_plane_and_steadier_under_noise() {
        let cam = small_camera(40, 30);
        let plane = |i: usize| 1.0 / (1.0 - 0.3 * ((i % 40) as f64 - 20.0) / 50.0);
        let plane_n = V3::new(0.3, 0.0, -1.0).normalize();
        // A wider window on a plane: the same exact normals, for the clouds and the mesh.
        let depth: Vec<f32> = (0..40 * 30).map(|i| plane(i) as f32).collect();
        let s2 = BackProjectSettings {
            erosion_iterations: 0,
            normal_window: 2,
            ..Default::default()
        };
        let (mesh, clouds) = back_project(&video(cam.clone(), depth, None), &s2).unwrap();
        assert!(clouds.frames[0]
            .normals
            .iter()
            .chain(&mesh.normals)
            .all(|n| (n - plane_n).norm() < 1e-5));
        // Depth noise of half the pixel spacing (0.02 at depth 1): the mean normal error falls with the window.
        let mut seed = 12345u64;
        let depth: Vec<f32> = (0..40 * 30)
            .map(|i| {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let u = (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                (plane(i) + 0.02 * u) as f32
            })
            .collect();
        let v = video(cam, depth, None);
        let err = |k: u32| {
            let s = BackProjectSettings {
                erosion_iterations: 0,
                normal_window: k,
                ..Default::default()
            };
            let (mesh, clouds) = back_project(&v, &s).unwrap();
            let mean = |ns: &[V3]| {
                ns.iter()
                    .map(|n| n.dot(&plane_n).clamp(-1.0, 1.0).acos())
                    .sum::<f64>()
                    / ns.len() as f64
            };
            (mean(&clouds.frames[0].normals), mean(&mesh.normals))
        };
        let (c1, m1) = err(1);
        let (c2, m2) = err(2);
        assert!(
            c2 < 0.7 * c1 && m2 < 0.7 * m1,
            "clouds {c1} → {c2}, mesh {m1} → {m2}"
        );
    }

    #[test]
    fn shorter_diagonal_is_chosen() {
        let cam = small_camera(2, 2);
        // Pixels 0=(0,0) 1=(1,0) 2=(0,1) 3=(1,1). A bump at (1,1) makes the 00–11 diagonal the longer one.
        let run = |d: [f32; 4]| {
            let pts = point_image(
                &DepthFrame {
                    depth: d.to_vec(),
                    mask: None,
                },
                &cam,
                &BackProjectSettings::default(),
            );
            let m = depth_to_mesh(&pts, 2, 2, 1.0);
            assert_eq!(m.triangles.len(), 2);
            let has_edge = |a: u32, b: u32| {
                m.triangles.iter().all(|t| {
                    let px: Vec<u32> = t.iter().map(|&v| m.pixel[v as usize]).collect();
                    px.contains(&a) && px.contains(&b)
                })
            };
            (has_edge(0, 3), has_edge(1, 2))
        };
        assert_eq!(run([1.0, 1.0, 1.0, 1.02]), (false, true));
        assert_eq!(run([1.0, 1.02, 1.0, 1.0]), (true, false));
        // Three valid corners: one triangle.
        let pts = point_image(
            &DepthFrame {
                depth: vec![1.0, 1.0, 0.0, 1.0],
                mask: None,
            },
            &cam,
            &BackProjectSettings::default(),
        );
        let m = depth_to_mesh(&pts, 2, 2, 1.0);
        assert_eq!(m.triangles.len(), 1);
        assert_eq!(m.positions.len(), 3);
    }

    #[test]
    fn depth_jumps_are_not_joined() {
        let cam = small_camera(20, 10);
        let depth: Vec<f32> = (0..200)
            .map(|i| if i % 20 < 10 { 1.0 } else { 1.3 })
            .collect();
        let (mesh, clouds) = back_project(
            &video(cam, depth, None),
            &BackProjectSettings {
                erosion_iterations: 0,
                world_frame: false,
                ..Default::default()
            },
        )
        .unwrap();
        for t in &mesh.triangles {
            for k in 0..3 {
                let e = mesh.positions[t[k] as usize] - mesh.positions[t[(k + 1) % 3] as usize];
                assert!(e.norm() <= 0.05);
            }
        }
        assert_eq!(
            crate::geom::components(mesh.positions.len(), &mesh.triangles).1,
            2
        );
        assert_eq!(mesh.triangles.len(), 2 * 2 * 9 * 9);
        // Normals at the jump do not mix the two planes: all face straight at −Z.
        for n in &clouds.frames[0].normals {
            assert!((n - V3::new(0.0, 0.0, -1.0)).norm() < 1e-6);
        }
    }

    #[test]
    fn erosion_matches_reference_counts() {
        // 3×3 vertex grid v = 3y + x, quads split along (x, y+1)–(x+1, y).
        let v = |x: u32, y: u32| 3 * y + x;
        let mut tris = Vec::new();
        for y in 0..2 {
            for x in 0..2 {
                tris.push([v(x, y), v(x, y + 1), v(x + 1, y)]);
                tris.push([v(x + 1, y + 1), v(x + 1, y), v(x, y + 1)]);
            }
        }
        // Corner vertices lie in 1 or 2 faces, edge midpoints in 3, the centre in 6.
        let one = erode_faces(9, &tris, 1, 3);
        assert_eq!(
            one,
            vec![[v(1, 1), v(1, 0), v(0, 1)], [v(1, 1), v(1, 2), v(2, 1)]]
        );
        assert!(erode_faces(9, &tris, 2, 3).is_empty());
        assert_eq!(erode_faces(9, &tris, 0, 3), tris);
        assert_eq!(erode_faces(9, &tris, 1, 1), tris);
        let m = drop_isolated(&Mesh {
            positions: (0..9).map(|i| V3::new(i as f64, 0.0, 1.0)).collect(),
            triangles: one,
            normals: vec![],
            pixel: (0..9).collect(),
        });
        assert_eq!(m.positions.len(), 5);
        assert_eq!(m.pixel, vec![v(1, 1), v(1, 0), v(0, 1), v(1, 2), v(2, 1)]);
    }

    #[test]
    fn mask_or_depth_range_segments() {
        let cam = small_camera(20, 20);
        // A square object at 1 m in front of a wall at 3 m.
        let obj = |i: usize| (5..15).contains(&(i % 20)) && (5..15).contains(&(i / 20));
        let depth: Vec<f32> = (0..400).map(|i| if obj(i) { 1.0 } else { 3.0 }).collect();
        let mask: Vec<u8> = (0..400).map(|i| if obj(i) { 255 } else { 0 }).collect();
        let s = BackProjectSettings {
            world_frame: false,
            ..Default::default()
        };
        let (_, a) =
            back_project(&video(cam.clone(), depth.clone(), Some(mask.clone())), &s).unwrap();
        let by_range = BackProjectSettings {
            use_mask: false,
            far: 2.0,
            ..s.clone()
        };
        let (_, b) =
            back_project(&video(cam.clone(), depth.clone(), Some(mask)), &by_range).unwrap();
        let expect: Vec<u32> = (0..400u32).filter(|&i| obj(i as usize)).collect();
        assert_eq!(a.frames[0].pixel, expect);
        assert_eq!(b.frames[0].pixel, expect);
        let (_, all) = back_project(
            &video(cam, depth, None),
            &BackProjectSettings {
                use_mask: true,
                ..s
            },
        )
        .unwrap();
        assert_eq!(all.frames[0].points.len(), 400);
    }

    #[test]
    fn render_then_back_project_reproduces_fox_surface() {
        let seq = fox_sequence(3);
        let r = render_depth::render_depth(&seq, &render_depth::RenderSettings::default()).unwrap();
        let truth = r.video.truth.as_ref().unwrap();
        let cam_s = BackProjectSettings {
            world_frame: false,
            ..Default::default()
        };
        let (mesh, clouds) = back_project(&r.video, &cam_s).unwrap();
        assert!(
            mesh.positions.len() > 5000,
            "{} vertices",
            mesh.positions.len()
        );
        assert_eq!(mesh.pixel.len(), mesh.positions.len());
        let mut worst = 0.0f64;
        for (k, p) in mesh.positions.iter().enumerate() {
            let t = truth_point(&seq.frames[0], truth, 0, mesh.pixel[k] as usize).unwrap();
            worst = worst.max((p - t).norm());
            assert!(mesh.normals[k].dot(p) < 0.0, "normal away from the camera");
        }
        for (f, c) in clouds.frames.iter().enumerate() {
            for (k, p) in c.points.iter().enumerate() {
                let t = truth_point(&seq.frames[f], truth, f, c.pixel[k] as usize).unwrap();
                worst = worst.max((p - t).norm());
                assert!(c.normals[k].dot(p) < 0.0);
            }
            let masked = r.video.frames[f]
                .mask
                .as_ref()
                .unwrap()
                .iter()
                .filter(|&&m| m != 0)
                .count();
            assert_eq!(c.points.len(), masked);
        }
        eprintln!(
            "render → back-project: worst distance to the true surface {:.4} mm",
            worst * 1e3
        );
        assert!(worst <= 0.0006, "worst {worst}");

        // In the world frame, points are the scaled model frame: compare with model_to_world of the true point.
        let (wmesh, wclouds) = back_project(&r.video, &BackProjectSettings::default()).unwrap();
        assert_eq!(wmesh.pixel, mesh.pixel);
        let cam_pos = r.camera.cam_to_world.fixed_view::<3, 1>(0, 3).into_owned();
        let mut worst = 0.0f64;
        for (k, p) in wmesh.positions.iter().enumerate() {
            let px = wmesh.pixel[k] as usize;
            let (t, b) = truth.pixels[0].at(px).unwrap();
            let tri = truth.triangles[t as usize];
            let [b1, b2] = b.map(f64::from);
            let model = seq.frames[0][tri[0] as usize] * (1.0 - b1 - b2)
                + seq.frames[0][tri[1] as usize] * b1
                + seq.frames[0][tri[2] as usize] * b2;
            worst = worst.max((p - transform_point(&r.model_to_world, &model)).norm());
            assert!(wmesh.normals[k].dot(&(cam_pos - p)) > 0.0);
        }
        assert!(worst <= 0.0006, "world worst {worst}");
        assert!(wclouds.frames[1].points.iter().all(|p| p.norm() < 0.6));
    }

    #[test]
    fn absurd_cameras_are_errors_not_infinite_points() {
        let err = |edit: &dyn Fn(&mut Camera)| {
            let mut cam = small_camera(4, 4);
            edit(&mut cam);
            let v = video(cam, vec![1.0; 16], None);
            back_project(&v, &BackProjectSettings::default())
                .unwrap_err()
                .to_string()
        };
        // `443 0 1e300` in intrinsics.txt: finite but absurd; the old code emitted infinite points, "extent inf".
        let e = err(&|c| c.cx = 1e300);
        assert!(e.starts_with("principal point (1e300, 2)"), "{e}");
        // A finite cam_to_world that throws the points beyond any real extent.
        let e = err(&|c| c.cam_to_world[(0, 3)] = 1e300);
        assert!(
            e.starts_with("frame 0, pixel (0, 0)") && e.contains("cam_to_world"),
            "{e}"
        );
    }

    #[test]
    fn bad_input_gives_errors() {
        let s = BackProjectSettings::default();
        let cam = small_camera(4, 4);
        let mut v = video(cam.clone(), vec![1.0; 16], None);
        v.frames.clear();
        assert!(back_project(&v, &s).is_err());
        assert!(back_project(&video(cam.clone(), vec![1.0; 15], None), &s).is_err());
        assert!(back_project(&video(cam.clone(), vec![1.0; 16], Some(vec![1; 3])), &s).is_err());
        let bad = BackProjectSettings {
            source_frame: 1,
            ..s.clone()
        };
        assert!(back_project(&video(cam.clone(), vec![1.0; 16], None), &bad).is_err());
        let e = back_project(&video(cam.clone(), vec![0.0; 16], None), &s)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no triangles"), "{e}");
        assert!(back_project(&video(cam.clone(), vec![f32::NAN; 16], None), &s).is_err());
        let mut nan_cam = cam.clone();
        nan_cam.cam_to_world[(0, 3)] = f64::NAN;
        assert!(back_project(&video(nan_cam, vec![1.0; 16], None), &s).is_err());
        let mut empty = cam;
        empty.width = 0;
        assert!(back_project(&video(empty, vec![], None), &s).is_err());
    }

    #[test]
    fn node_adapter_cooks() {
        use t4d_runtime::{ParamMap, Value};
        let cam = small_camera(8, 8);
        let v = video(cam, vec![1.0; 64], None);
        let ctx = CookCtx::standalone("bp", ParamMap::new());
        let mut inputs = std::collections::BTreeMap::new();
        inputs.insert("video".to_string(), Value::encode(v).unwrap().0);
        assert!(BackProjectNode
            .cook(&ctx, &Inputs::from_values(inputs))
            .is_ok());
        assert_eq!(BackProjectNode.info().type_name, "BackProject");
    }
}

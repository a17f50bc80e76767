// #[cfg(test)]: this whole file is test code (declared `#[cfg(test)] mod tests;` in its parent).
use super::*;
use crate::types::Mesh;

/// Fox's bind pose read straight from the bundled glb (positions + indices of every primitive), welded.
pub(crate) fn fox_mesh() -> Mesh {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/fox/Fox.glb");
    let g = gltf::Gltf::open(path).unwrap();
    let buffers = gltf::import_buffers(&g.document, None, g.blob.clone()).unwrap();
    let (mut positions, mut triangles) = (Vec::new(), Vec::new());
    for mesh in g.document.meshes() {
        for prim in mesh.primitives() {
            let reader = prim.reader(|b| Some(&buffers[b.index()].0[..]));
            let base = positions.len() as u32;
            let pos: Vec<V3> = reader
                .read_positions()
                .unwrap()
                .map(|p| V3::new(p[0] as f64, p[1] as f64, p[2] as f64))
                .collect();
            let idx: Vec<u32> = match reader.read_indices() {
                Some(i) => i.into_u32().collect(),
                None => (0..pos.len() as u32).collect(),
            };
            positions.extend(pos);
            triangles.extend(
                idx.chunks_exact(3)
                    .map(|t| [base + t[0], base + t[1], base + t[2]]),
            );
        }
    }
    let m = Mesh {
        positions,
        triangles,
        ..Default::default()
    };
    crate::geom::weld(&m, 1e-6).0
}

/// Fox with a synthetic smooth non-rigid motion (a travelling bend about +Y plus a bob), `n` frames.
pub(crate) fn fox_sequence(n: usize) -> MeshSequence {
    let mesh = fox_mesh();
    let (lo, hi) = crate::geom::bbox(&mesh.positions).unwrap();
    let len = (hi - lo).norm();
    let frames = (0..n)
        .map(|t| {
            let ph = t as f64 * 0.15;
            mesh.positions
                .iter()
                .map(|p| {
                    let s = (p.z - lo.z) / (hi.z - lo.z).max(1e-9);
                    let ang = 0.4 * ph.sin() * (s - 0.5);
                    let (c, sn) = (ang.cos(), ang.sin());
                    V3::new(
                        c * p.x + sn * p.z,
                        p.y + 0.03 * len * (ph + 3.0 * s).sin(),
                        -sn * p.x + c * p.z,
                    )
                })
                .collect()
        })
        .collect();
    MeshSequence {
        mesh,
        frames,
        fps: 30.0,
    }
}

fn quad(z: f64, half: f64) -> MeshSequence {
    let pos = vec![
        V3::new(-half, -half, z),
        V3::new(half, -half, z),
        V3::new(half, half, z),
        V3::new(-half, half, z),
    ];
    MeshSequence {
        mesh: Mesh {
            positions: pos.clone(),
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            ..Default::default()
        },
        frames: vec![pos],
        fps: 30.0,
    }
}

/// A UV sphere of radius `r` at the origin.
fn sphere(r: f64, nu: usize, nv: usize) -> MeshSequence {
    let mut pos = vec![V3::new(0.0, r, 0.0)];
    for i in 1..nv {
        let th = std::f64::consts::PI * i as f64 / nv as f64;
        for j in 0..nu {
            let ph = std::f64::consts::TAU * j as f64 / nu as f64;
            pos.push(r * V3::new(th.sin() * ph.cos(), th.cos(), th.sin() * ph.sin()));
        }
    }
    pos.push(V3::new(0.0, -r, 0.0));
    let last = pos.len() as u32 - 1;
    let ring = |i: usize, j: usize| (1 + (i - 1) * nu + j % nu) as u32;
    let mut tris = Vec::new();
    for j in 0..nu {
        tris.push([0, ring(1, j + 1), ring(1, j)]);
        tris.push([last, ring(nv - 1, j), ring(nv - 1, j + 1)]);
    }
    for i in 1..nv - 1 {
        for j in 0..nu {
            tris.push([ring(i, j), ring(i, j + 1), ring(i + 1, j)]);
            tris.push([ring(i, j + 1), ring(i + 1, j + 1), ring(i + 1, j)]);
        }
    }
    MeshSequence {
        mesh: Mesh {
            positions: pos.clone(),
            triangles: tris,
            ..Default::default()
        },
        frames: vec![pos],
        fps: 30.0,
    }
}

/// An axis-aligned box [-a, a]³ with 12 triangles; returns (sequence, face normal of each triangle).
fn cube(a: f64) -> (MeshSequence, Vec<V3>) {
    let mut pos = Vec::new();
    let mut tris = Vec::new();
    let mut normals = Vec::new();
    for axis in 0..3 {
        for sign in [-1.0, 1.0] {
            let mut n = V3::zeros();
            n[axis] = sign;
            let (u, v) = (V3::ith((axis + 1) % 3, 1.0), V3::ith((axis + 2) % 3, 1.0));
            let base = pos.len() as u32;
            for (su, sv) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                pos.push(a * (n + su * u + sv * v));
            }
            tris.push([base, base + 1, base + 2]);
            tris.push([base, base + 2, base + 3]);
            normals.extend([n, n]);
        }
    }
    let seq = MeshSequence {
        mesh: Mesh {
            positions: pos.clone(),
            triangles: tris,
            ..Default::default()
        },
        frames: vec![pos],
        fps: 30.0,
    };
    (seq, normals)
}

fn settings(az: f64, el: f64, dist: f64, size: f64) -> RenderSettings {
    RenderSettings {
        azimuth_deg: az,
        elevation_deg: el,
        distance_m: dist,
        object_size_m: size,
        ..Default::default()
    }
}

#[test]
fn huge_render_is_an_error_not_an_abort() {
    // 8192×8192 × 60 frames: every param in range, 20 GB of output; the old code aborted in `rasterize`.
    let mut seq = quad(0.0, 0.5);
    seq.frames = vec![seq.frames[0].clone(); 60];
    let mut s = settings(0.0, 0.0, 2.0, 1.0);
    s.camera.width = 8192;
    s.camera.height = 8192;
    s.camera.cx = 4096.0;
    s.camera.cy = 4096.0;
    let e = render_depth(&seq, &s).unwrap_err().to_string();
    assert!(
        e.starts_with("60 frames at 8192×8192") && e.contains("GB"),
        "{e}"
    );
}

#[test]
fn plane_at_known_depth_and_mask() {
    // A 1×1 square in the XY plane: bbox diagonal √2, so object_size √2 keeps the scale 1. Camera on +Z at 2 m.
    let seq = quad(0.0, 0.5);
    let r = render_depth(&seq, &settings(0.0, 0.0, 2.0, 2f64.sqrt())).unwrap();
    let cam = &r.camera;
    let f = &r.video.frames[0];
    let mask = f.mask.as_ref().unwrap();
    let (mut inside, mut checked) = (0, 0);
    for y in 0..cam.height as usize {
        for x in 0..cam.width as usize {
            let i = y * cam.width as usize + x;
            // Camera at +Z looking −Z: world x = (u − cx)/fx·d, world y = −(v − cy)/fy·d.
            let wx = (x as f64 - cam.cx) / cam.fx * 2.0;
            let wy = -(y as f64 - cam.cy) / cam.fy * 2.0;
            let expect = wx.abs() < 0.5 && wy.abs() < 0.5;
            assert_eq!(mask[i] != 0, expect, "pixel ({x}, {y})");
            if expect {
                assert_eq!(f.depth[i], 2.0f32);
                inside += 1;
            } else {
                assert_eq!(f.depth[i], 0.0);
            }
            checked += 1;
        }
    }
    // 1 m at 2 m spans ±110.92 px about the principal point: 221 columns × 221 rows.
    assert_eq!(inside, 221 * 221);
    assert_eq!(checked, 512 * 500);
    assert!((r.distance_m - 2.0).abs() < 1e-12);
}

#[test]
fn sphere_depth_and_silhouette_match_analytic() {
    let rad = 0.5;
    let seq = sphere(rad, 96, 48);
    // Diagonal of the bbox of a sphere is 2r√3: keep scale 1.
    let r = render_depth(&seq, &settings(30.0, 20.0, 3.0, 2.0 * rad * 3f64.sqrt())).unwrap();
    let cam = &r.camera;
    let f = &r.video.frames[0];
    let mask = f.mask.as_ref().unwrap();
    // Sphere centre in camera space is (0, 0, 3). Max gap between the inscribed mesh and the sphere (sagitta).
    let sag = rad * (1.0 - (std::f64::consts::PI / 48.0).cos()) * 2.0;
    let mut n_obj = 0;
    for y in 0..cam.height as usize {
        for x in 0..cam.width as usize {
            let i = y * cam.width as usize + x;
            let dir = cam.back_project(x as f64, y as f64, 1.0).normalize();
            let c = V3::new(0.0, 0.0, 3.0);
            let tc = dir.dot(&c);
            let dist = (c - dir * tc).norm();
            if dist > rad {
                assert_eq!(mask[i], 0, "({x},{y}) outside the sphere");
                continue;
            }
            if dist < rad * 0.98 {
                assert_ne!(mask[i], 0, "({x},{y}) inside the sphere");
            }
            if dist < rad * 0.9 {
                let t = tc - (rad * rad - dist * dist).sqrt();
                let z = (dir * t).z;
                let d = f.depth[i] as f64;
                // The mesh lies inside the sphere: deeper by at most the sagitta along the ray.
                assert!(
                    d >= z - 0.0005 - 1e-6 && d <= z + sag * 3.0 + 0.0006,
                    "({x},{y}): {d} vs {z}"
                );
                n_obj += 1;
            }
        }
    }
    assert!(n_obj > 1000);
}

#[test]
fn depth_is_quantised_to_millimetres() {
    let seq = fox_sequence(2);
    let r = render_depth(&seq, &RenderSettings::default()).unwrap();
    let truth = r.video.truth.as_ref().unwrap();
    let mut n = 0;
    for (fi, f) in r.video.frames.iter().enumerate() {
        for (i, &d) in f.depth.iter().enumerate() {
            if d == 0.0 {
                continue;
            }
            let mm = d as f64 * 1000.0;
            assert!(
                (mm - mm.round()).abs() < 1e-3,
                "{d} is not a multiple of 1 mm"
            );
            let tz = truth_point(&seq.frames[fi], truth, fi, i).unwrap().z * 1000.0;
            assert!((mm.round() - tz).abs() <= 0.5 + 1e-3);
            n += 1;
        }
    }
    assert!(n > 10_000, "{n} object pixels");
}

#[test]
fn camera_convention_azimuth_and_elevation() {
    let (seq, normals) = cube(0.5);
    let size = 3f64.sqrt(); // bbox diagonal of the unit cube: scale 1
    let centre_face = |az: f64, el: f64| {
        let r = render_depth(&seq, &settings(az, el, 4.0, size)).unwrap();
        let cam = &r.camera;
        let i = cam.cy.round() as usize * cam.width as usize + cam.cx.round() as usize;
        let t = r.video.truth.as_ref().unwrap().pixels[0].at(i).unwrap().0;
        // The centre pixel sees the face 0.5 m in front of the centre.
        assert!((r.video.frames[0].depth[i] - 3.5).abs() < 1e-6);
        (normals[t as usize], r.camera)
    };
    let (n, cam) = centre_face(0.0, 0.0);
    assert_eq!(n, V3::z());
    // World +X appears on the right, +Y up (smaller v).
    let to_cam = cam.cam_to_world.try_inverse().unwrap();
    let (u, v, _) = cam.project(&transform_point(&to_cam, &V3::new(0.3, 0.2, 0.0)));
    assert!(u > cam.cx && v < cam.cy);
    assert_eq!(centre_face(90.0, 0.0).0, V3::x());
    assert_eq!(centre_face(180.0, 0.0).0, -V3::z());
    assert_eq!(centre_face(-90.0, 0.0).0, -V3::x());
    let (n, cam) = centre_face(0.0, 90.0);
    assert_eq!(n, V3::y());
    // Looking down with azimuth 0: image right is world +X, image up is world −Z.
    let to_cam = cam.cam_to_world.try_inverse().unwrap();
    let (u, v, _) = cam.project(&transform_point(&to_cam, &V3::new(0.3, 0.0, -0.2)));
    assert!(u > cam.cx && v < cam.cy, "{u} {v}");
    assert_eq!(centre_face(0.0, -90.0).0, -V3::y());
    // cam_to_world is a rigid transform placing the camera at distance 4 along +Z for az 0.
    let c = settings(0.0, 0.0, 4.0, size);
    let r = render_depth(&seq, &c).unwrap();
    let pos = r.camera.cam_to_world.fixed_view::<3, 1>(0, 3).into_owned();
    assert!((pos - V3::new(0.0, 0.0, 4.0)).norm() < 1e-12);
    let rot = r.camera.cam_to_world.fixed_view::<3, 3>(0, 0).into_owned();
    assert!(
        (rot.transpose() * rot - M3::identity()).norm() < 1e-12
            && (rot.determinant() - 1.0).abs() < 1e-12
    );
}

#[test]
fn scaling_and_fitted_distance_keep_the_motion_in_view() {
    let seq = fox_sequence(12);
    let r = render_depth(&seq, &settings(45.0, 30.0, 0.0, 1.0)).unwrap();
    // World points: bbox diagonal of the clip is 1 m, centred at the origin.
    let pts: Vec<V3> = seq
        .frames
        .iter()
        .flatten()
        .map(|p| transform_point(&r.model_to_world, p))
        .collect();
    let (lo, hi) = crate::geom::bbox(&pts).unwrap();
    assert!(((hi - lo).norm() - 1.0).abs() < 1e-9);
    assert!(((lo + hi) * 0.5).norm() < 1e-9);
    // Every vertex projects inside the image with the margin, and one touches it.
    let cam = &r.camera;
    let to_cam = cam.cam_to_world.try_inverse().unwrap();
    let mut tight = f64::INFINITY;
    for p in &pts {
        let (u, v, z) = cam.project(&transform_point(&to_cam, p));
        assert!(z > 0.0);
        let mu = (u.min(cam.width as f64 - 1.0 - u)) / cam.width as f64;
        let mv = (v.min(cam.height as f64 - 1.0 - v)) / cam.height as f64;
        assert!(mu >= FIT_MARGIN - 1e-9 && mv >= FIT_MARGIN - 1e-9);
        tight = tight.min(mu.min(mv));
    }
    assert!((tight - FIT_MARGIN).abs() < 1e-6, "fit not tight: {tight}");
    // Every frame has object pixels, and no object pixel touches the image border.
    for f in &r.video.frames {
        let m = f.mask.as_ref().unwrap();
        assert!(m.iter().any(|&v| v != 0));
        assert!(m[..cam.width as usize].iter().all(|&v| v == 0));
    }
}

#[test]
fn barycentric_truth_reproduces_rendered_depth() {
    let seq = fox_sequence(3);
    let r = render_depth(&seq, &settings(120.0, 15.0, 0.0, 1.0)).unwrap();
    let truth = r.video.truth.as_ref().unwrap();
    let cam = &r.camera;
    let mut worst = 0.0f64;
    let mut worst_px = 0.0f64;
    for (fi, f) in r.video.frames.iter().enumerate() {
        for (i, &d) in f.depth.iter().enumerate() {
            let m = f.mask.as_ref().unwrap()[i] != 0;
            let tp = truth_point(&seq.frames[fi], truth, fi, i);
            assert_eq!(m, tp.is_some());
            let Some(tp) = tp else { continue };
            worst = worst.max((tp.z - d as f64).abs());
            let (u, v, _) = cam.project(&tp);
            let (x, y) = (
                (i % cam.width as usize) as f64,
                (i / cam.width as usize) as f64,
            );
            worst_px = worst_px.max((u - x).abs().max((v - y).abs()));
        }
    }
    assert!(worst <= 0.0005 + 1e-6, "depth vs truth {worst}");
    assert!(worst_px < 1e-3, "truth point off its pixel by {worst_px}");
}

#[test]
fn noise_is_seeded_and_has_the_requested_std() {
    let seq = quad(0.0, 0.5);
    let mut s = settings(0.0, 0.0, 2.0, 2f64.sqrt());
    s.noise_mm = 1.0;
    s.seed = 7;
    let a = render_depth(&seq, &s).unwrap();
    let b = render_depth(&seq, &s).unwrap();
    assert_eq!(a.video, b.video);
    s.seed = 8;
    let c = render_depth(&seq, &s).unwrap();
    assert_ne!(a.video.frames[0].depth, c.video.frames[0].depth);
    // std at 2 m: 1 mm · 2² = 4 mm (plus 1/12 mm² of quantisation).
    let d: Vec<f64> = a.video.frames[0]
        .depth
        .iter()
        .filter(|&&d| d > 0.0)
        .map(|&d| d as f64 - 2.0)
        .collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64).sqrt();
    assert!(
        mean.abs() < 1e-4 && (sd - 0.004).abs() < 0.0002,
        "mean {mean} sd {sd}"
    );
    // Dropout removes about half of the edge pixels (the square's 4·221 − 4 border pixels), nothing inside.
    let mut s = settings(0.0, 0.0, 2.0, 2f64.sqrt());
    s.dropout = 0.5;
    let r = render_depth(&seq, &s).unwrap();
    let f = &r.video.frames[0];
    let mask = f.mask.as_ref().unwrap();
    let dropped = (0..f.depth.len())
        .filter(|&i| mask[i] != 0 && f.depth[i] == 0.0)
        .count();
    let border = 4 * 221 - 4;
    assert!(
        dropped > border * 2 / 5 && dropped < border * 3 / 5,
        "{dropped} of {border}"
    );
    let w = r.camera.width as usize;
    let centre = 250 * w + 256;
    assert_eq!(f.depth[centre], 2.0);
}

#[test]
fn bad_input_gives_errors() {
    let s = RenderSettings::default();
    assert!(render_depth(&MeshSequence::default(), &s).is_err());
    let mut seq = quad(0.0, 0.5);
    seq.frames[0][2].x = f64::NAN;
    let e = render_depth(&seq, &s).unwrap_err().to_string();
    assert!(e.contains("not finite"), "{e}");
    let seq = quad(0.0, 0.5);
    let mut z = s.clone();
    z.camera.width = 0;
    assert!(render_depth(&seq, &z).is_err());
    let mut z = s.clone();
    z.camera.height = 0;
    assert!(render_depth(&seq, &z).is_err());
    let mut bad = quad(0.0, 0.5);
    bad.mesh.triangles.push([0, 1, 9]);
    assert!(render_depth(&bad, &s).is_err());
    let mut nofps = quad(0.0, 0.5);
    nofps.fps = 0.0;
    assert!(render_depth(&nofps, &s).is_err());
    let mut ragged = quad(0.0, 0.5);
    ragged.frames.push(vec![V3::zeros()]);
    assert!(render_depth(&ragged, &s).is_err());
}

#[test]
fn node_adapter_cooks() {
    use t4d_runtime::{ParamMap, ParamValue, Value};
    let seq = quad(0.0, 0.5);
    let mut params = ParamMap::new();
    params.insert("width".into(), ParamValue::Int(64));
    params.insert("height".into(), ParamValue::Int(48));
    params.insert("cx".into(), ParamValue::Float(32.0));
    params.insert("cy".into(), ParamValue::Float(24.0));
    params.insert("fx".into(), ParamValue::Float(50.0));
    params.insert("fy".into(), ParamValue::Float(50.0));
    let ctx = CookCtx::standalone("render", params.clone());
    let mut inputs = std::collections::BTreeMap::new();
    inputs.insert("sequence".to_string(), Value::encode(seq).unwrap().0);
    let out = RenderDepthNode.cook(&ctx, &Inputs::from_values(inputs.clone()));
    assert!(out.is_ok());
    // With out_dir the node writes the folder and records every file it wrote.
    let dir = tempfile::tempdir().unwrap();
    params.insert(
        "out_dir".into(),
        ParamValue::Str(dir.path().join("cap").to_string_lossy().into_owned()),
    );
    let ctx = CookCtx::standalone("render", params);
    assert!(RenderDepthNode
        .cook(&ctx, &Inputs::from_values(inputs))
        .is_ok());
    for f in [
        "depth/000000.png",
        "mask/000000.png",
        "intrinsics.txt",
        "cam_to_world.txt",
    ] {
        assert!(dir.path().join("cap").join(f).is_file(), "{f}");
    }
    let info = RenderDepthNode.info();
    assert_eq!(info.type_name, "RenderDepth");
    assert!(info.output_spec("files").is_some());
}

/// 120 frames of Fox at 512×500 (the paper's clip length and resolution).
#[test]
fn fox_120_frames_timing() {
    let seq = fox_sequence(120);
    let t = std::time::Instant::now();
    let r = render_depth(&seq, &RenderSettings::default()).unwrap();
    let dt = t.elapsed().as_secs_f64();
    let px: usize = r.video.frames[0]
        .mask
        .as_ref()
        .unwrap()
        .iter()
        .filter(|&&m| m != 0)
        .count();
    eprintln!(
        "RenderDepth: 120 frames of Fox ({} triangles) at 512×500 in {dt:.3} s, {px} object pixels in frame 0",
        seq.mesh.triangles.len()
    );
    assert_eq!(r.video.frames.len(), 120);
    assert!(dt < 10.0);
}

/// Process CPU time (user + system, all threads) in seconds, from /proc/self/stat (Linux).
fn cpu_seconds() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let rest = s.rsplit(')').next().unwrap_or("");
    let f: Vec<f64> = rest
        .split_whitespace()
        .map(|t| t.parse().unwrap_or(0.0))
        .collect();
    // Fields 14 and 15 of the stat line (utime, stime) are the 12th and 13th after the `)`.
    (f.get(11).unwrap_or(&0.0) + f.get(12).unwrap_or(&0.0)) / 100.0
}

fn timed<T>(f: impl FnOnce() -> T) -> (T, f64, f64) {
    let (c, t) = (cpu_seconds(), std::time::Instant::now());
    let out = f();
    (out, t.elapsed().as_secs_f64(), cpu_seconds() - c)
}

/// Whole-node costs on 120 Fox frames: render, value encoding (digest), folder writing, back-projection.
/// Wall and CPU seconds (the CPU time is the meaningful one on a loaded machine).
/// Run with `cargo test --workspace fox_120_frames_pipeline_bench -- --ignored --nocapture`.
#[test]
#[ignore]
fn fox_120_frames_pipeline_bench() {
    let seq = fox_sequence(120);
    let (r, w1, c1) = timed(|| render_depth(&seq, &RenderSettings::default()).unwrap());
    let no_truth = RenderSettings {
        ground_truth: false,
        ..Default::default()
    };
    let (r2, w2, c2) = timed(|| render_depth(&seq, &no_truth).unwrap());
    let ((_, bytes), w3, c3) = timed(|| t4d_runtime::Value::encode(r.video.clone()).unwrap());
    let ((_, bytes2), w4, c4) = timed(|| t4d_runtime::Value::encode(r2.video.clone()).unwrap());
    let dir = tempfile::tempdir().unwrap();
    let (_, w5, c5) = timed(|| write_transfer4d_folder(dir.path(), &r2.video).unwrap());
    let ((mesh, clouds), w6, c6) =
        timed(|| crate::back_project::back_project(&r.video, &Default::default()).unwrap());
    eprintln!(
        "wall/CPU s: render {w1:.3}/{c1:.2} (no truth {w2:.3}/{c2:.2}); encode {w3:.3}/{c3:.2} ({} MB; no \
         truth {w4:.3}/{c4:.2}, {} MB); write folder {w5:.3}/{c5:.2}; back-project {w6:.3}/{c6:.2} ({} mesh \
         vertices, {} points in frame 0)",
        bytes.len() / 1_000_000,
        bytes2.len() / 1_000_000,
        mesh.positions.len(),
        clouds.frames[0].points.len()
    );
}

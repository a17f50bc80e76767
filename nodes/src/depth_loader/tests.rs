// #[cfg(test)]: this whole file is test code (declared `#[cfg(test)] mod tests;` in its parent).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use super::*;
use crate::capture_folder::tests::{write_exr, write_png16, write_png8};
use crate::types::V3;

/// A w×h frame: a box of depth `mm` in the middle, background 0.
fn box_frame(w: u32, h: u32, mm: u16) -> Vec<u16> {
    (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if x >= w / 4 && x < 3 * w / 4 && y >= h / 4 && y < 3 * h / 4 {
                mm
            } else {
                0
            }
        })
        .collect()
}
fn params(dir: &Path) -> DepthLoaderParams {
    DepthLoaderParams {
        path: dir.to_path_buf(),
        ..Default::default()
    }
}
const K3: &str = "100 0 8\n0 110 6\n0 0 1\n";
fn load_err(p: &DepthLoaderParams) -> String {
    load_depth_folder(p).unwrap_err().to_string()
}

#[test]
fn transfer4d_layout_numeric_order_masks_and_metres() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir(d.join("depth")).unwrap();
    std::fs::create_dir(d.join("mask")).unwrap();
    // Names whose lexicographic order differs from the numeric one.
    for (name, mm) in [("10", 1000u16), ("2", 1200), ("1", 1500)] {
        write_png16(
            &d.join(format!("depth/{name}.png")),
            16,
            12,
            &box_frame(16, 12, mm),
        );
    }
    let mut m = vec![0u8; 16 * 12];
    m[5 * 16 + 7] = 1;
    write_png8(&d.join("mask/000002_shirt.png"), 16, 12, &m);
    std::fs::write(d.join("intrinsics.txt"), K3).unwrap();
    // Frames 1 and 10 have no mask: allowed with `partial_masks` only.
    assert!(load_depth_folder(&params(d)).is_err());
    let params = |d: &Path| DepthLoaderParams {
        partial_masks: true,
        ..params(d)
    };
    let (v, cam, files) = load_depth_folder(&params(d)).unwrap();
    assert_eq!(v.frames.len(), 3);
    let names: Vec<String> = files
        .depth
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["1.png", "2.png", "10.png"]);
    assert_eq!(
        (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy),
        (16, 12, 100.0, 110.0, 8.0, 6.0)
    );
    assert_eq!(cam.cam_to_world, M4::identity());
    assert!((v.frames[0].depth[6 * 16 + 8] - 1.5).abs() < 1e-6);
    assert_eq!(v.frames[0].depth[0], 0.0);
    assert!((v.frames[2].depth[6 * 16 + 8] - 1.0).abs() < 1e-6);
    // The mask named 000002_shirt.png belongs to frame "2" only.
    assert!(v.frames[0].mask.is_none() && v.frames[2].mask.is_none());
    let mk = v.frames[1].mask.as_ref().unwrap();
    assert_eq!(mk.iter().filter(|x| **x == 255).count(), 1);
    assert_eq!(mk[5 * 16 + 7], 255);
    assert!(v.truth.is_none());
    // Selection: first 1, stride 1, last 1 → just "2".
    let p = DepthLoaderParams {
        first_frame: 1,
        last_frame: 1,
        ..params(d)
    };
    assert_eq!(
        load_depth_folder(&p).unwrap().2.depth,
        vec![d.join("depth/2.png")]
    );
    let p = DepthLoaderParams {
        stride: 2,
        ..params(d)
    };
    assert_eq!(load_depth_folder(&p).unwrap().0.frames.len(), 2);
    let p = DepthLoaderParams {
        first_frame: 5,
        ..params(d)
    };
    assert!(load_depth_folder(&p).is_err());
}

#[test]
fn killingfusion_layout_with_pattern_and_4x4_intrinsics() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for i in 0..3 {
        write_png16(
            &d.join(format!("depth_{i:06}.png")),
            10,
            8,
            &box_frame(10, 8, 800 + i as u16),
        );
        write_png8(&d.join(format!("omask_{i:06}.png")), 10, 8, &[255; 80]);
        write_png8(&d.join(format!("color_{i:06}.png")), 10, 8, &[7; 80]);
    }
    std::fs::write(
        d.join("intrinsics_kinect1.txt"),
        "517 0 5 0\n0 518 4 0\n0 0 1 0\n0 0 0 1\n",
    )
    .unwrap();
    for pat in ["auto", "depth_%06d.png", "depth_*.png"] {
        let p = DepthLoaderParams {
            depth_pattern: pat.into(),
            ..params(d)
        };
        let (v, cam, _) = load_depth_folder(&p).unwrap();
        assert_eq!(v.frames.len(), 3, "{pat}");
        assert_eq!((cam.fx, cam.fy, cam.cx, cam.cy), (517.0, 518.0, 5.0, 4.0));
        assert!(v
            .frames
            .iter()
            .all(|f| f.mask.as_ref().map(|m| m.iter().all(|x| *x == 255)) == Some(true)));
        assert!((v.frames[2].depth[4 * 10 + 5] - 0.802).abs() < 1e-6);
    }
    let p = DepthLoaderParams {
        mask_pattern: "none".into(),
        ..params(d)
    };
    assert!(load_depth_folder(&p).unwrap().0.frames[0].mask.is_none());
}

#[test]
fn dt4d_layout_with_extrinsics_and_clipping() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir(d.join("depth")).unwrap();
    let mut f = box_frame(8, 8, 2000);
    f[0] = 20000; // 20 m: beyond `far`
    write_png16(&d.join("depth/cam1_0009.png"), 8, 8, &f);
    write_png16(&d.join("depth/cam1_0015.png"), 8, 8, &box_frame(8, 8, 2500));
    std::fs::write(d.join("cam1intr.txt"), "443.677 0 4\n0 443.677 4\n0 0 1").unwrap();
    std::fs::write(d.join("cam2intr.txt"), "1 0 0\n0 1 0\n0 0 1").unwrap();
    std::fs::write(
        d.join("cam1extr.txt"),
        "0 -1 0 1\n1 0 0 2\n0 0 1 3\n0 0 0 1\n",
    )
    .unwrap();
    let (v, cam, files) = load_depth_folder(&params(d)).unwrap();
    assert_eq!(files.intrinsics, d.join("cam1intr.txt"));
    assert_eq!(cam.fx, 443.677);
    assert_eq!(cam.cam_to_world, M4::identity());
    assert_eq!(v.frames[0].depth[0], 0.0);
    let p = DepthLoaderParams {
        use_extrinsics: true,
        ..params(d)
    };
    let (_, cam, _) = load_depth_folder(&p).unwrap();
    assert_eq!(cam.cam_to_world[(0, 3)], 1.0);
    assert_eq!(cam.cam_to_world[(1, 0)], 1.0);
    // far clips the 2.5 m frame to nothing → error naming that file.
    let p = DepthLoaderParams {
        far: 2.2,
        ..params(d)
    };
    let e = load_depth_folder(&p).unwrap_err().to_string();
    assert!(e.contains("cam1_0015.png") && e.contains("far"), "{e}");
    let p = DepthLoaderParams {
        near: 2.1,
        ..params(d)
    };
    let e = load_depth_folder(&p).unwrap_err().to_string();
    assert!(e.contains("cam1_0009.png") && e.contains("near"), "{e}");
}

#[test]
fn exr_depth_in_metres_nan_invalid() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut v = vec![1.25f32; 6 * 4];
    v[0] = f32::NAN;
    v[1] = f32::INFINITY;
    write_exr(&d.join("frame_0001.exr"), 6, 4, v);
    std::fs::write(d.join("intrinsics.txt"), "50 50 3 2").unwrap();
    let (video, cam, _) = load_depth_folder(&params(d)).unwrap();
    assert_eq!((cam.width, cam.height), (6, 4));
    let f = &video.frames[0].depth;
    assert_eq!((f[0], f[1]), (0.0, 0.0));
    assert!((f[2] - 1.25).abs() < 1e-6);
    // A frame of only NaN is an error naming it.
    write_exr(&d.join("frame_0002.exr"), 6, 4, vec![f32::NAN; 24]);
    let e = load_err(&params(d));
    assert!(
        e.contains("frame_0002.exr") && e.contains("no valid depth"),
        "{e}"
    );
}

#[test]
fn error_cases_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Empty folder.
    let e = load_err(&params(d));
    assert!(e.contains("no depth frames"), "{e}");
    // Missing intrinsics.
    std::fs::create_dir(d.join("depth")).unwrap();
    write_png16(&d.join("depth/000000.png"), 8, 6, &box_frame(8, 6, 1000));
    let e = load_err(&params(d));
    assert!(e.contains("intrinsics"), "{e}");
    std::fs::write(d.join("intrinsics.txt"), "1 2 3").unwrap();
    let e = load_err(&params(d));
    assert!(e.contains("intrinsics.txt"), "{e}");
    std::fs::write(d.join("intrinsics.txt"), K3).unwrap();
    assert!(load_depth_folder(&params(d)).is_ok());
    // Frames of different sizes.
    write_png16(&d.join("depth/000001.png"), 9, 6, &box_frame(9, 6, 1000));
    let e = load_err(&params(d));
    assert!(e.contains("000001.png") && e.contains("9×6"), "{e}");
    // Corrupt file.
    std::fs::write(d.join("depth/000001.png"), b"\x89PNG\r\n\x1a\nbroken").unwrap();
    let e = load_err(&params(d));
    assert!(e.contains("000001.png"), "{e}");
    // All-zero frame.
    write_png16(&d.join("depth/000001.png"), 8, 6, &[0; 48]);
    let e = load_err(&params(d));
    assert!(
        e.contains("000001.png") && e.contains("no valid depth"),
        "{e}"
    );
    // 8-bit depth is refused.
    write_png8(&d.join("depth/000001.png"), 8, 6, &[3; 48]);
    let e = load_err(&params(d));
    assert!(e.contains("16-bit"), "{e}");
    // Mask of the wrong size.
    write_png16(&d.join("depth/000001.png"), 8, 6, &box_frame(8, 6, 900));
    std::fs::create_dir(d.join("mask")).unwrap();
    write_png8(&d.join("mask/000000.png"), 8, 6, &[1; 48]);
    write_png8(&d.join("mask/000001.png"), 4, 4, &[1; 16]);
    let e = load_err(&params(d));
    assert!(e.contains("mask") && e.contains("000001.png"), "{e}");
    // A folder that does not exist.
    assert!(load_depth_folder(&params(&d.join("nope"))).is_err());
}

#[test]
fn absurd_intrinsics_are_rejected_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_png16(&d.join("depth_000000.png"), 8, 6, &box_frame(8, 6, 1000));
    // Finite but absurd: BackProject used to emit infinite positions from it ("extent inf", exit 0).
    std::fs::write(d.join("intrinsics.txt"), "443 0 1e300\n0 443 250\n0 0 1\n").unwrap();
    let e = load_err(&params(d));
    assert!(
        e.contains("intrinsics.txt") && e.contains("intrinsics: principal point"),
        "{e}"
    );
    std::fs::write(d.join("intrinsics.txt"), "1e300 0 4\n0 443 3\n0 0 1\n").unwrap();
    let e = load_err(&params(d));
    assert!(e.contains("focal lengths"), "{e}");
}

#[test]
fn exr_range_error_gives_exr_advice() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_exr(&d.join("0001.exr"), 4, 4, vec![50.0; 16]);
    std::fs::write(d.join("intrinsics.txt"), K3).unwrap();
    let e = load_err(&params(d));
    assert!(e.contains("near") && !e.contains("depth_scale"), "{e}");
    write_png16(&d.join("0001.png"), 4, 4, &[50000; 16]);
    std::fs::remove_file(d.join("0001.exr")).unwrap();
    let e = load_err(&params(d));
    assert!(e.contains("depth_scale"), "{e}");
}

#[test]
fn missing_masks_and_repeated_frame_numbers_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir(d.join("depth")).unwrap();
    std::fs::create_dir(d.join("mask")).unwrap();
    std::fs::write(d.join("intrinsics.txt"), K3).unwrap();
    for i in 0..3 {
        write_png16(
            &d.join(format!("depth/{i:04}.png")),
            8,
            6,
            &box_frame(8, 6, 1000),
        );
    }
    write_png8(&d.join("mask/0000.png"), 8, 6, &[255; 48]);
    write_png8(&d.join("mask/0002.png"), 8, 6, &[255; 48]);
    // Frame 1 has no mask: the old loader used every pixel of it silently.
    let e = load_err(&params(d));
    assert!(
        e.contains("0001.png") && e.contains("no mask") && e.contains("partial_masks"),
        "{e}"
    );
    let partial = DepthLoaderParams {
        partial_masks: true,
        ..params(d)
    };
    let (v, _, _) = load_depth_folder(&partial).unwrap();
    assert!(v.frames[0].mask.is_some() && v.frames[1].mask.is_none());
    write_png8(&d.join("mask/0001.png"), 8, 6, &[255; 48]);
    assert!(load_depth_folder(&params(d)).is_ok());
    // Two objects of one frame are united; the same mask under two spellings of its number is an error.
    write_png8(&d.join("mask/0001_arm.png"), 8, 6, &[255; 48]);
    assert!(load_depth_folder(&params(d)).is_ok());
    write_png8(&d.join("mask/1.png"), 8, 6, &[255; 48]);
    let e = load_err(&params(d));
    assert!(
        e.contains("0001.png") && e.contains("1.png") && e.contains("same frame"),
        "{e}"
    );
    std::fs::remove_file(d.join("mask/1.png")).unwrap();
    // Depth frames: `0001.png` and `1.png`, or `0001.png` and `0001.exr`.
    write_png16(&d.join("depth/1.png"), 8, 6, &box_frame(8, 6, 1000));
    let e = load_err(&params(d));
    assert!(
        e.contains("depth/0001.png") && e.contains("depth/1.png"),
        "{e}"
    );
    std::fs::remove_file(d.join("depth/1.png")).unwrap();
    write_exr(&d.join("depth/0001.exr"), 8, 6, vec![1.0; 48]);
    let e = load_err(&params(d));
    assert!(
        e.contains("0001.exr") && e.contains("same frame number"),
        "{e}"
    );
}

#[test]
fn files_outside_the_folder_are_recorded() {
    let root = tempfile::tempdir().unwrap();
    let cap = root.path().join("capture");
    std::fs::create_dir_all(cap.join("depth")).unwrap();
    write_png16(&cap.join("depth/0000.png"), 8, 6, &box_frame(8, 6, 1000));
    // Intrinsics in the parent folder; no extrinsics anywhere.
    std::fs::write(root.path().join("intrinsics.txt"), K3).unwrap();
    let p = DepthLoaderParams {
        use_extrinsics: true,
        ..params(&cap)
    };
    let (_, _, files) = load_depth_folder(&p).unwrap();
    assert_eq!(files.intrinsics, root.path().join("intrinsics.txt"));
    for f in [
        root.path().join("intrinsics.txt"),
        cap.join("intrinsics.txt"),
        root.path().join("cam_to_world.txt"),
        root.path().join("extrinsics.txt"),
    ] {
        assert!(files.read.contains(&f), "{f:?} not in {:?}", files.read);
    }
    assert!(!files.read.contains(&cap.join("depth/0000.png")));
    // Depth frames named outside `path`, an intrinsics file named outside it.
    let other = root.path().join("other");
    std::fs::create_dir(&other).unwrap();
    write_png16(&other.join("0005.png"), 8, 6, &box_frame(8, 6, 1000));
    let p = DepthLoaderParams {
        depth_pattern: "../other/*.png".into(),
        intrinsics: "../intrinsics.txt".into(),
        ..params(&cap)
    };
    let (_, _, files) = load_depth_folder(&p).unwrap();
    assert!(
        files.read.contains(&cap.join("../other/0005.png")),
        "{:?}",
        files.read
    );
    assert!(
        files.read.contains(&cap.join("../intrinsics.txt")),
        "{:?}",
        files.read
    );
}

#[test]
fn node_adapter_cooks() {
    let dir = tempfile::tempdir().unwrap();
    write_png16(&dir.path().join("depth_000000.png"), 4, 4, &[1000; 16]);
    std::fs::write(dir.path().join("intrinsics.txt"), K3).unwrap();
    let mut m = t4d_runtime::ParamMap::new();
    m.insert(
        "path".into(),
        t4d_runtime::ParamValue::Str(dir.path().to_string_lossy().into()),
    );
    let ctx = CookCtx::standalone("depth", m);
    assert!(DepthLoader.cook(&ctx, &Inputs::default()).is_ok());
}

use crate::test_data::shared;

/// Back-project the valid (and, if present, masked) pixels of a frame: (count, robust extent = diagonal of
/// the per-axis 2–98 % range, median depth). Raw bbox diagonals are dominated by a few mask-edge pixels
/// that see the background.
fn cloud_stats(cam: &Camera, f: &DepthFrame, use_mask: bool) -> (usize, f64, f64) {
    let mut pts = Vec::new();
    for (i, &d) in f.depth.iter().enumerate() {
        let inside = !use_mask || f.mask.as_ref().is_none_or(|m| m[i] != 0);
        if d > 0.0 && inside {
            let (u, v) = ((i as u32 % cam.width) as f64, (i as u32 / cam.width) as f64);
            pts.push(cam.back_project(u, v, d as f64));
        }
    }
    if pts.is_empty() {
        return (0, 0.0, 0.0);
    }
    let q = |k: usize, f: f64| {
        let mut c: Vec<f64> = pts.iter().map(|p: &V3| p[k]).collect();
        c.sort_by(f64::total_cmp);
        c[((c.len() - 1) as f64 * f) as usize]
    };
    let ext = V3::new(
        q(0, 0.98) - q(0, 0.02),
        q(1, 0.98) - q(1, 0.02),
        q(2, 0.98) - q(2, 0.02),
    );
    (pts.len(), ext.norm(), q(2, 0.5))
}

#[test]
fn real_killingfusion_snoopy() {
    for set in ["A", "B", "C"] {
        let Some(dir) = shared(&format!("killingfusion-snoopy-{set}")) else {
            continue;
        };
        let (v, cam, files) = load_depth_folder(&params(&dir)).unwrap();
        assert_eq!(v.frames.len(), 2);
        assert_eq!(
            (cam.width, cam.height, cam.fx, cam.cx, cam.cy),
            (640, 480, 517.0, 320.0, 240.0)
        );
        assert!(files.intrinsics.ends_with("intrinsics_kinect1.txt"));
        for f in &v.frames {
            assert!(f.mask.is_some());
            let (n, ext, z) = cloud_stats(&cam, f, true);
            eprintln!(
                "snoopy-{set}: {n} masked valid pixels, extent {ext:.3} m, median depth {z:.3} m"
            );
            // A toy of tens of centimetres at about 1 m.
            assert!(n > 2000, "{n}");
            assert!(ext > 0.15 && ext < 0.8, "extent {ext}");
            assert!(z > 0.4 && z < 1.5, "depth {z}");
        }
    }
}

#[test]
fn real_deepdeform() {
    if let Some(dir) = shared("deepdeform-seq258") {
        // Only frame 0 is annotated with a mask.
        assert!(load_depth_folder(&params(&dir))
            .unwrap_err()
            .to_string()
            .contains("partial_masks"));
        let p = DepthLoaderParams {
            partial_masks: true,
            ..params(&dir)
        };
        let (v, cam, files) = load_depth_folder(&p).unwrap();
        assert_eq!(v.frames.len(), 2);
        assert!((cam.fx - 575.548).abs() < 1e-3 && (cam.fy - 577.46).abs() < 1e-3);
        assert_eq!(files.masks[0].len(), 1);
        assert!(v.frames[0].mask.is_some() && v.frames[1].mask.is_none());
        let (n, ext, z) = cloud_stats(&cam, &v.frames[0], true);
        eprintln!(
            "seq258 shirt: {n} masked valid pixels, extent {ext:.3} m, median depth {z:.3} m"
        );
        assert!(n > 5000 && ext > 0.2 && ext < 2.0 && z > 0.3 && z < 3.0);
    }
    if let Some(dir) = shared("deepdeform-seq017") {
        let (v, cam, _) = load_depth_folder(&params(&dir)).unwrap();
        assert_eq!(v.frames.len(), 2);
        for f in &v.frames {
            let (n, ext, z) = cloud_stats(&cam, f, false);
            eprintln!("seq017: {n} valid pixels, extent {ext:.3} m, median depth {z:.3} m");
            assert!(n > 30_000 && ext > 0.3 && ext < 15.0 && z > 0.3 && z < 10.0);
        }
    }
    if let Some(dir) = shared("transfer4d-moose-demo") {
        let p = DepthLoaderParams {
            use_extrinsics: true,
            ..params(&dir)
        };
        let (v, cam, files) = load_depth_folder(&p).unwrap();
        assert_eq!((cam.width, cam.height), (512, 500));
        assert!(files.intrinsics.ends_with("cam1intr.txt"));
        assert!(files.extrinsics.as_ref().unwrap().ends_with("cam1extr.txt"));
        assert!((cam.fx - 443.677).abs() < 1e-3);
        let (n, ext, z) = cloud_stats(&cam, &v.frames[0], false);
        eprintln!("moose: {n} valid pixels, extent {ext:.3} m, median depth {z:.3} m");
        assert!(n > 1000 && z > 0.5 && z < 10.0);
    }
    if let Some(dir) = shared("deformingthings4d-example") {
        let (v, cam, _) = load_depth_folder(&params(&dir)).unwrap();
        assert_eq!(v.frames.len(), 5);
        assert_eq!((cam.width, cam.height), (600, 500));
        assert!((cam.fx - 519.934).abs() < 1e-2);
    }
}

/// Timing of a 120-frame 512×500 folder (run with `--ignored --nocapture`).
#[test]
#[ignore]
fn bench_120_frames_512x500() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir(d.join("depth")).unwrap();
    (0..120u16).into_par_iter().for_each(|i| {
        // A smooth synthetic surface (compresses like a real render, not like noise).
        let data: Vec<u16> = (0..512 * 500u32)
            .map(|k| {
                let (x, y) = ((k % 512) as f32, (k / 512) as f32);
                let r = ((x - 256.0).powi(2) + (y - 250.0).powi(2)).sqrt();
                if r < 180.0 {
                    1500 + (r * 2.0) as u16 + i
                } else {
                    0
                }
            })
            .collect();
        write_png16(&d.join(format!("depth/{i:04}.png")), 512, 500, &data);
    });
    std::fs::write(
        d.join("intrinsics.txt"),
        "443.677 0 256\n0 443.677 250\n0 0 1",
    )
    .unwrap();
    let t = std::time::Instant::now();
    let (v, _, _) = load_depth_folder(&params(d)).unwrap();
    let dt = t.elapsed().as_secs_f64();
    eprintln!("120 frames 512×500: {dt:.3} s");
    assert_eq!(v.frames.len(), 120);
    assert!(dt < 1.0, "{dt} s");
}

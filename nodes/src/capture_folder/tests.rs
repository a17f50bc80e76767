// #[cfg(test)]: this whole file is test code (declared `#[cfg(test)] mod tests;` in its parent).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use super::layout::printf_to_glob;
use super::*;
use crate::depth_loader::{load_depth_folder, DepthLoaderParams};
use crate::render_depth::tests::fox_sequence;
use crate::render_depth::{render_depth, RenderSettings};

/// A 16-bit grayscale PNG (depth in raw units).
pub(crate) fn write_png16(path: &Path, w: u32, h: u32, data: &[u16]) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut e = png::Encoder::new(f, w, h);
    e.set_color(png::ColorType::Grayscale);
    e.set_depth(png::BitDepth::Sixteen);
    let mut wr = e.write_header().unwrap();
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_be_bytes()).collect();
    wr.write_image_data(&bytes).unwrap();
}

/// An 8-bit grayscale PNG (a mask).
pub(crate) fn write_png8(path: &Path, w: u32, h: u32, data: &[u8]) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut e = png::Encoder::new(f, w, h);
    e.set_color(png::ColorType::Grayscale);
    e.set_depth(png::BitDepth::Eight);
    e.write_header().unwrap().write_image_data(data).unwrap();
}

/// A one-channel (`Z`) OpenEXR file of f32 depth.
pub(crate) fn write_exr(path: &Path, w: usize, h: usize, data: Vec<f32>) {
    use exr::prelude::*;
    let ch = AnyChannel::new("Z", FlatSamples::F32(data));
    let layer = Layer::new(
        (w, h),
        LayerAttributes::named("depth"),
        Encoding::FAST_LOSSLESS,
        AnyChannels::sort(SmallVec::from_vec(vec![ch])),
    );
    Image::from_layer(layer).write().to_file(path).unwrap();
}

#[test]
fn glob_and_numbers() {
    assert!(glob_match("depth_*.png", "depth_000001.png"));
    assert!(!glob_match("depth_*.png", "omask_000001.png"));
    assert!(glob_match("*.p?g", "a.png"));
    assert!(glob_match("*_shirt.png", "000000_shirt.png"));
    assert_eq!(printf_to_glob("depth_%06d.png"), "depth_*.png");
    assert_eq!(frame_number(Path::new("cam1_0009.png")), Some(9));
    assert_eq!(frame_number(Path::new("000000_shirt.png")), Some(0));
    assert_eq!(frame_number(Path::new("abc.png")), None);
}

#[test]
fn written_frame_names() {
    assert_eq!(frame_file_name(7), "000007.png");
    assert_eq!(written_frame(&frame_file_name(123_456)), Some(123_456));
    assert_eq!(frame_number(Path::new(&frame_file_name(42))), Some(42));
    for name in ["7.png", "0000007.png", "000007.exr", "00000a.png"] {
        assert_eq!(written_frame(name), None, "{name}");
    }
}

#[test]
fn exr_header_size_is_checked_before_pixels() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("0001.exr");
    write_exr(&path, 4, 4, vec![1.0; 16]);
    let mut bytes = std::fs::read(&path).unwrap();
    // Patch the dataWindow box2i (xMin yMin xMax yMax) to claim 100000 × 100000 pixels.
    let at = bytes.windows(10).position(|w| w == b"dataWindow").unwrap();
    let v = at + b"dataWindow\0box2i\0".len() + 4;
    bytes[v + 8..v + 12].copy_from_slice(&99_999i32.to_le_bytes());
    bytes[v + 12..v + 16].copy_from_slice(&99_999i32.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let e = read_depth_exr(&path).unwrap_err().to_string();
    assert!(e.contains("0001.exr") && e.contains("100000×100000"), "{e}");
}

#[test]
fn folder_round_trips_depth_exactly() {
    let seq = fox_sequence(3);
    let s = RenderSettings {
        noise_mm: 2.0,
        ..Default::default()
    };
    let r = render_depth(&seq, &s).unwrap();
    let dir = tempfile::tempdir().unwrap();
    // A stale frame from an earlier, longer render is removed.
    std::fs::create_dir_all(dir.path().join("depth")).unwrap();
    std::fs::write(dir.path().join("depth/000007.png"), b"old").unwrap();
    let files = write_transfer4d_folder(dir.path(), &r.video).unwrap();
    assert_eq!(files.len(), 3 * 2 + 2);
    assert!(!dir.path().join("depth/000007.png").exists());
    for (fi, f) in r.video.frames.iter().enumerate() {
        let read = |sub: &str| {
            let file = std::fs::File::open(dir.path().join(format!("{sub}/{fi:06}.png"))).unwrap();
            let mut rd = png::Decoder::new(std::io::BufReader::new(file))
                .read_info()
                .unwrap();
            let mut buf = vec![0; rd.output_buffer_size().unwrap()];
            let info = rd.next_frame(&mut buf).unwrap();
            assert_eq!((info.width, info.height), (512, 500));
            (info.bit_depth, buf)
        };
        let (bd, buf) = read("depth");
        assert_eq!(bd, png::BitDepth::Sixteen);
        for (i, ch) in buf.chunks_exact(2).enumerate() {
            let mm = u16::from_be_bytes([ch[0], ch[1]]);
            assert_eq!(mm as f32 / 1000.0, f.depth[i]);
        }
        let (bd, buf) = read("mask");
        assert_eq!(bd, png::BitDepth::Eight);
        assert_eq!(&buf, f.mask.as_ref().unwrap());
    }
    let k: Vec<f64> = std::fs::read_to_string(dir.path().join("intrinsics.txt"))
        .unwrap()
        .split_whitespace()
        .map(|t| t.parse().unwrap())
        .collect();
    assert_eq!(
        k,
        vec![443.677, 0.0, 256.0, 0.0, 443.677, 250.0, 0.0, 0.0, 1.0]
    );
    let m: Vec<f64> = std::fs::read_to_string(dir.path().join("cam_to_world.txt"))
        .unwrap()
        .split_whitespace()
        .map(|t| t.parse().unwrap())
        .collect();
    assert_eq!(m.len(), 16);
    for (i, x) in m.iter().enumerate() {
        assert_eq!(*x, r.camera.cam_to_world[(i / 4, i % 4)]);
    }
}

/// The writer's folder read back by the reader: the same frames, masks and camera.
#[test]
fn written_folder_reads_back() {
    let seq = fox_sequence(3);
    let r = render_depth(&seq, &RenderSettings::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    write_transfer4d_folder(dir.path(), &r.video).unwrap();
    let p = DepthLoaderParams {
        path: dir.path().to_path_buf(),
        use_extrinsics: true,
        ..Default::default()
    };
    let (v, cam, files) = load_depth_folder(&p).unwrap();
    assert_eq!(files.intrinsics, dir.path().join(INTRINSICS_FILE));
    assert_eq!(files.extrinsics, Some(dir.path().join(CAM_TO_WORLD_FILE)));
    assert_eq!(cam, r.camera);
    assert_eq!(v.frames.len(), r.video.frames.len());
    for (a, b) in v.frames.iter().zip(&r.video.frames) {
        let mm = |f: &crate::types::DepthFrame| -> Vec<u16> {
            f.depth.iter().map(|&d| quantize_mm(d as f64)).collect()
        };
        assert_eq!(mm(a), mm(b));
        assert_eq!(a.mask, b.mask);
    }
}

// #[cfg(test)]: this whole file is test code (declared `#[cfg(test)] mod tests;` in its parent).
use std::path::{Path, PathBuf};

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
        std::os::unix::fs::symlink(dir.path().join("outside.bin"), inner.join("out.bin")).unwrap();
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

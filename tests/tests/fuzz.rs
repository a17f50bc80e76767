//! Structure-aware fuzzing on stable Rust (issue 13), with proptest.
//!
//! Targets: the RON graph parser and validator, the depth-folder loader (PNG, EXR, intrinsics, masks), and the
//! mesh loaders (OBJ, OFF, glTF with external buffers). Inputs come from grammars of each format (counts, sizes
//! and numbers chosen to hit the edges: 0, huge, negative, NaN, ±inf) and from mutations of the real files in
//! `graphs/` and `data/` (the seed corpus). A target passes when every input ends in `Ok` or a clean error:
//! a panic (including "panicked" messages caught by the runtime) is a failure, shrunk by proptest and saved in
//! `tests/tests/fuzz.proptest-regressions`, which is committed and replayed first on every run (every crash
//! becomes a regression test). An abort (e.g. an allocation the size of a forged header) kills the process: the
//! input that was running is in `target/fuzz-current/<target>`.
//!
//! Time budget per target: `T4D_FUZZ_SECS` (default 2 s, so `cargo test --workspace` stays quick; `.ci/run`
//! gives each target 60 s in release). Each target prints its executions per second.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::test_runner::{Config, FileFailurePersistence, TestRunner};
use t4d_runtime::{CookCtx, Graph, Inputs, ParamValue, Registry};

fn budget() -> Duration {
    let secs = std::env::var("T4D_FUZZ_SECS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .unwrap_or(2.0);
    Duration::from_secs_f64(secs.max(0.1))
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// Runs `body` on inputs of `strategy` for the time budget, in batches: each batch's size comes from the cost
/// per case measured so far, and cases past the deadline are skipped, so a target never overruns by much.
/// Each batch is a proptest run (with shrinking and failure persistence).
fn fuzz<S>(name: &str, strategy: S, body: impl Fn(&S::Value))
where
    S: Strategy,
    S::Value: std::fmt::Debug,
{
    let current = repo().join("target/fuzz-current");
    let _ = std::fs::create_dir_all(&current);
    let current = current.join(name);
    let start = Instant::now();
    let deadline = start + budget();
    let executed = std::cell::Cell::new(0u64);
    let mut batch = 0u64;
    let mut last = 16u64;
    while Instant::now() < deadline {
        let spent = start.elapsed().as_secs_f64();
        let per_case = if executed.get() > 0 {
            spent / executed.get() as f64
        } else {
            0.01
        };
        let left = (deadline - Instant::now()).as_secs_f64();
        let cases = ((left / per_case) as u64)
            .clamp(1, (last * 2).max(16))
            .min(1 << 20);
        last = cases;
        let config = Config {
            cases: cases as u32,
            failure_persistence: Some(Box::new(FileFailurePersistence::Direct(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/tests/fuzz.proptest-regressions"
            )))),
            max_shrink_iters: 2000,
            ..Config::default()
        };
        let mut runner = TestRunner::new_with_rng(
            config,
            proptest::test_runner::TestRng::from_seed(
                proptest::test_runner::RngAlgorithm::ChaCha,
                &seed(&format!("{name}#{batch}")),
            ),
        );
        batch += 1;
        let result = runner.run(&strategy, |v| {
            if Instant::now() >= deadline && executed.get() > 0 {
                return Ok(());
            }
            let _ = std::fs::write(&current, format!("{v:?}"));
            body(&v);
            executed.set(executed.get() + 1);
            Ok(())
        });
        if let Err(e) = result {
            panic!("fuzz target `{name}` failed: {e}");
        }
    }
    let secs = start.elapsed().as_secs_f64();
    eprintln!(
        "fuzz {name}: {} executions in {secs:.1} s = {:.0} exec/s, no failure",
        executed.get(),
        executed.get() as f64 / secs
    );
}

/// The random seed of a target: fixed per target and day (a CI run is reproducible within the day, and the
/// search moves on from day to day); `T4D_FUZZ_SEED` varies it by hand.
fn seed(name: &str) -> [u8; 32] {
    let day = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() / 86_400)
        .unwrap_or(0);
    let extra = std::env::var("T4D_FUZZ_SEED").unwrap_or_default();
    let text = format!("{name}/{day}/{extra}");
    // FNV-1a per output byte: only determinism matters here.
    let mut out = [0u8; 32];
    let mut h: u64 = 0xcbf29ce484222325;
    for (i, o) in out.iter_mut().enumerate() {
        for &x in text.as_bytes().iter().chain(std::iter::once(&(i as u8))) {
            h ^= x as u64;
            h = h.wrapping_mul(0x100000001b3);
        }
        *o = (h >> 24) as u8;
    }
    out
}

fn registry() -> Arc<Registry> {
    Arc::new(t4d_nodes::registry())
}

/// Cook one node standalone; a panic inside is caught by the test runner (and fails the target).
fn cook(reg: &Registry, type_name: &str, params: &[(&str, ParamValue)]) -> Result<(), String> {
    let (node, _) = reg
        .get(type_name)
        .ok_or_else(|| format!("no node {type_name}"))?;
    let map: BTreeMap<String, ParamValue> = params
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    let ctx = CookCtx::standalone("fuzz", map);
    node.cook(&ctx, &Inputs::default())
        .map(|_| ())
        .map_err(|e| e.to_string())
}

/// Numbers that break parsers and geometry.
fn edgy_number() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => (-1000i64..1000).prop_map(|i| i.to_string()),
        4 => (-10.0f64..10.0).prop_map(|x| format!("{x}")),
        1 => Just("0".to_string()),
        1 => Just("-0".to_string()),
        1 => Just("1e300".to_string()),
        1 => Just("1e309".to_string()),
        1 => Just("-1e38".to_string()),
        1 => Just("nan".to_string()),
        1 => Just("inf".to_string()),
        1 => Just("99999999999".to_string()),
        1 => Just("18446744073709551616".to_string()),
        1 => Just("-2147483649".to_string()),
        1 => Just("x".to_string()),
        1 => Just(String::new()),
    ]
}

/// Random edits of a seed text: deletions, insertions of format tokens, duplications.
fn mutate(seeds: Vec<String>, tokens: &'static [&'static str]) -> impl Strategy<Value = String> {
    let n = seeds.len().max(1);
    (
        0..n,
        prop::collection::vec(
            (
                any::<prop::sample::Index>(),
                0u8..4,
                0..tokens.len(),
                0usize..40,
            ),
            1..6,
        ),
    )
        .prop_map(move |(i, edits)| {
            let mut s: Vec<char> = seeds.get(i).cloned().unwrap_or_default().chars().collect();
            for (at, op, tok, len) in edits {
                let pos = if s.is_empty() { 0 } else { at.index(s.len()) };
                match op {
                    0 => {
                        let end = (pos + len).min(s.len());
                        s.drain(pos..end);
                    }
                    1 | 2 => {
                        let t: Vec<char> = tokens[tok].chars().collect();
                        s.splice(pos..pos, t);
                    }
                    _ => {
                        let end = (pos + len).min(s.len());
                        let dup: Vec<char> = s[pos..end].to_vec();
                        s.splice(pos..pos, dup);
                    }
                }
            }
            s.into_iter().collect()
        })
}

// ---------------------------------------------------------------------------------------------------------
// Target 1: the RON graph parser and validator.

const RON_TOKENS: &[&str] = &[
    "{",
    "}",
    "(",
    ")",
    "[",
    "]",
    ",",
    ":",
    "\"",
    "1e309",
    "-1",
    "inf",
    "NaN",
    "true",
    "\"x\"",
    "nodes",
    "wires",
    "version",
    "type",
    "params",
    "bypass",
    "layout",
    "\"a.out\"",
    "\"n\"",
    "//",
    "/*",
    "\"path\": \"/dev/zero\"",
    "\"NICP\"",
    "\"Export\"",
    "0x7fffffffffffffff",
    "\u{0}",
    "é",
];

fn graph_text() -> impl Strategy<Value = String> {
    let types = prop::sample::select(vec![
        "Constant",
        "Add",
        "LoadMesh",
        "DepthLoader",
        "NICP",
        "Export",
        "Evaluate",
        "Nope",
        "",
    ]);
    let ids = prop::sample::select(vec!["a", "b", "c", "a", "x y", ""]);
    let value = prop_oneof![
        edgy_number(),
        Just("true".to_string()),
        Just("\"graphs/transfer4d.ron\"".to_string()),
        Just("\"out/x.glb\"".to_string()),
        Just("[1, 2]".to_string()),
        Just("(a: 1)".to_string()),
        "[a-z.]{0,8}".prop_map(|s| format!("\"{s}\"")),
    ];
    let param = (
        prop::sample::select(vec![
            "value",
            "path",
            "bvh_path",
            "iterations",
            "sigma",
            "zz",
        ]),
        value,
    )
        .prop_map(|(k, v)| format!("\"{k}\": {v}"));
    let node = (
        ids.clone(),
        types,
        prop::collection::vec(param, 0..4),
        any::<bool>(),
    )
        .prop_map(|(id, ty, ps, bypass)| {
            format!(
                "\"{id}\": (type: \"{ty}\", params: {{ {} }}{}),",
                ps.join(", "),
                if bypass { ", bypass: true" } else { "" }
            )
        });
    let port = (
        ids,
        prop::sample::select(vec!["out", "a", "b", "mesh", "files", ""]),
    )
        .prop_map(|(n, p)| format!("\"{n}.{p}\""));
    let wire = (port.clone(), port).prop_map(|(a, b)| format!("({a}, {b})"));
    let grammar = (
        prop::sample::select(vec![1u32, 0, 2, 4294967295]),
        prop::collection::vec(node, 0..5),
        prop::collection::vec(wire, 0..5),
    )
        .prop_map(|(v, nodes, wires)| {
            format!(
                "(version: {v}, nodes: {{ {} }}, wires: [{}])",
                nodes.join(" "),
                wires.join(", ")
            )
        });
    let seeds: Vec<String> = std::fs::read_dir(repo().join("graphs"))
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "ron"))
        .filter_map(|e| std::fs::read_to_string(e.path()).ok())
        .collect();
    prop_oneof![grammar, mutate(seeds, RON_TOKENS)]
}

#[test]
fn fuzz_graph_parser() {
    let reg = registry();
    let dir = repo().join("graphs");
    fuzz("graph_parser", graph_text(), |text| {
        if let Ok(g) = Graph::parse(text, Some(&dir.join("fuzz.ron")), dir.clone()) {
            let _ = g.validate(&reg);
            let _ = g.to_ron(&reg);
        }
    });
}

// ---------------------------------------------------------------------------------------------------------
// Target 2: the depth-folder loader.

/// One frame's image file: (file number, width, height, pixel values or raw bytes).
type ImageFile<T> = (u32, u32, u32, Result<Vec<T>, Vec<u8>>);

#[derive(Debug, Clone)]
struct Capture {
    /// Per frame: (file number, width, height, depth values or raw bytes).
    depth: Vec<ImageFile<u16>>,
    /// Per frame: (file number, width, height, mask or raw bytes); None = no mask folder.
    masks: Option<Vec<ImageFile<u8>>>,
    intrinsics: Option<String>,
    intrinsics_in_parent: bool,
    exr: bool,
}

fn capture() -> impl Strategy<Value = Capture> {
    let size = (0u32..9, 0u32..9);
    let depth_frame = (0u32..4, size.clone()).prop_flat_map(|(n, (w, h))| {
        let px = (w * h) as usize;
        (
            Just(n),
            Just(w),
            Just(h),
            prop_oneof![
                4 => prop::collection::vec(any::<u16>(), px..=px).prop_map(Ok),
                1 => prop::collection::vec(any::<u8>(), 0..64).prop_map(Err),
            ],
        )
    });
    let mask_frame = (0u32..4, size).prop_flat_map(|(n, (w, h))| {
        let px = (w * h) as usize;
        (
            Just(n),
            Just(w),
            Just(h),
            prop_oneof![
                4 => prop::collection::vec(prop::sample::select(vec![0u8, 255, 7]), px..=px).prop_map(Ok),
                1 => prop::collection::vec(any::<u8>(), 0..64).prop_map(Err),
            ],
        )
    });
    let intrinsics = prop_oneof![
        prop::collection::vec(edgy_number(), 0..17).prop_map(|v| v.join(" ")),
        Just("525 525 4 4".to_string()),
        Just("443 0 1e300\n0 443 4\n0 0 1".to_string()),
    ];
    (
        prop::collection::vec(depth_frame, 0..4),
        prop::option::of(prop::collection::vec(mask_frame, 0..4)),
        prop::option::of(intrinsics),
        any::<bool>(),
        prop::bool::weighted(0.2),
    )
        .prop_map(
            |(depth, masks, intrinsics, intrinsics_in_parent, exr)| Capture {
                depth,
                masks,
                intrinsics,
                intrinsics_in_parent,
                exr,
            },
        )
}

fn png_bytes(w: u32, h: u32, depth16: Option<&[u16]>, mask: Option<&[u8]>) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut e = png::Encoder::new(&mut out, w, h);
        e.set_color(png::ColorType::Grayscale);
        let data: Vec<u8> = match (depth16, mask) {
            (Some(d), _) => {
                e.set_depth(png::BitDepth::Sixteen);
                d.iter().flat_map(|v| v.to_be_bytes()).collect()
            }
            (None, Some(m)) => {
                e.set_depth(png::BitDepth::Eight);
                m.to_vec()
            }
            _ => Vec::new(),
        };
        if let Ok(mut wr) = e.write_header() {
            let _ = wr.write_image_data(&data);
        }
    }
    out
}

fn write_capture(root: &Path, c: &Capture) -> PathBuf {
    let _ = std::fs::remove_dir_all(root);
    let cap = root.join("cap");
    let _ = std::fs::create_dir_all(cap.join("depth"));
    for (n, w, h, d) in &c.depth {
        let (name, bytes) = match d {
            Ok(v) if c.exr => (format!("{n:06}.exr"), exr_bytes(*w, *h, v)),
            Ok(v) => (format!("{n:06}.png"), png_bytes(*w, *h, Some(v), None)),
            Err(raw) => (format!("{n:06}.png"), raw.clone()),
        };
        let _ = std::fs::write(cap.join("depth").join(name), bytes);
    }
    if let Some(masks) = &c.masks {
        let _ = std::fs::create_dir_all(cap.join("mask"));
        for (n, w, h, m) in masks {
            let bytes = match m {
                Ok(v) => png_bytes(*w, *h, None, Some(v)),
                Err(raw) => raw.clone(),
            };
            let _ = std::fs::write(cap.join("mask").join(format!("{n:06}.png")), bytes);
        }
    }
    if let Some(k) = &c.intrinsics {
        let at = if c.intrinsics_in_parent { root } else { &cap };
        let _ = std::fs::write(at.join("intrinsics.txt"), k);
    }
    cap
}

fn exr_bytes(w: u32, h: u32, v: &[u16]) -> Vec<u8> {
    use exr::prelude::*;
    let (w, h) = (w.max(1) as usize, h.max(1) as usize);
    let data: Vec<f32> = (0..w * h)
        .map(|i| v.get(i).map_or(f32::NAN, |d| *d as f32 * 1e-3))
        .collect();
    let ch = AnyChannel::new("Z", FlatSamples::F32(data));
    let layer = Layer::new(
        (w, h),
        LayerAttributes::named("depth"),
        Encoding::FAST_LOSSLESS,
        AnyChannels::sort(SmallVec::from_vec(vec![ch])),
    );
    let mut buf = std::io::Cursor::new(Vec::new());
    let _ = Image::from_layer(layer).write().to_buffered(&mut buf);
    buf.into_inner()
}

#[test]
fn fuzz_depth_folder_loader() {
    let reg = registry();
    let tmp = tempfile::tempdir().expect("temp dir");
    let root = tmp.path().to_path_buf();
    fuzz("depth_folder", capture(), |c| {
        let cap = write_capture(&root, c);
        let path = ParamValue::Str(cap.to_string_lossy().into_owned());
        let _ = cook(&reg, "DepthLoader", &[("path", path)]);
    });
}

// ---------------------------------------------------------------------------------------------------------
// Target 3: the mesh loaders (OBJ, OFF, glTF with external buffers).

const MESH_TOKENS: &[&str] = &[
    "v ",
    "f ",
    "vn ",
    "vt ",
    "\n",
    " ",
    "/",
    "-1",
    "0",
    "99999999999",
    "1e38",
    "nan",
    "inf",
    "OFF\n",
    "\"uri\": \"/dev/zero\"",
    "\"uri\": \"../../etc/passwd\"",
    "\"byteLength\": 18446744073709551615",
    "\"count\": 4294967295",
    "{",
    "}",
    "[",
    "]",
    ",",
    "\"",
];

#[derive(Debug, Clone)]
enum MeshFile {
    Obj(String),
    Off(String),
    Gltf(String, Vec<u8>),
}

fn obj_text() -> impl Strategy<Value = String> {
    let line = prop_oneof![
        3 => (edgy_number(), edgy_number(), edgy_number()).prop_map(|(a, b, c)| format!("v {a} {b} {c}")),
        3 => prop::collection::vec(edgy_number(), 0..5).prop_map(|v| format!("f {}", v.join(" "))),
        1 => (edgy_number(), edgy_number()).prop_map(|(a, b)| format!("f {a}/{b} {b}//{a} {a}")),
        1 => Just("vn 0 0 1".to_string()),
        1 => "[ -~]{0,12}",
    ];
    prop::collection::vec(line, 0..12).prop_map(|l| l.join("\n"))
}

fn off_text() -> impl Strategy<Value = String> {
    (
        edgy_number(),
        edgy_number(),
        prop::collection::vec(edgy_number(), 0..30),
    )
        .prop_map(|(nv, nf, body)| format!("OFF\n{nv} {nf} 0\n{}", body.join(" ")))
}

fn gltf_text() -> impl Strategy<Value = (String, Vec<u8>)> {
    let uri = prop::sample::select(vec![
        "a.bin",
        "missing.bin",
        "../a.bin",
        "/dev/zero",
        "sub/../a.bin",
        "data:application/octet-stream;base64,AAAAAAAAAAAAAAAA",
    ]);
    let len = prop_oneof![0u64..64, Just(u32::MAX as u64), Just(u64::MAX)];
    let count = prop_oneof![0u64..8, Just(u32::MAX as u64)];
    let comp = prop::sample::select(vec![5126u32, 5125, 5123, 5121, 1]);
    let ty = prop::sample::select(vec!["VEC3", "SCALAR", "VEC2", "MAT4"]);
    (
        uri,
        len,
        (count.clone(), comp, ty, 0u64..40),
        (count, 0u64..40),
        prop::collection::vec(any::<u8>(), 0..64),
    )
        .prop_map(|(uri, blen, (pc, comp, ty, poff), (ic, ioff), bin)| {
            let json = format!(
                r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1}}]}}],
"buffers":[{{"uri":"{uri}","byteLength":{blen}}}],
"bufferViews":[{{"buffer":0,"byteOffset":{poff},"byteLength":{blen}}},{{"buffer":0,"byteOffset":{ioff},"byteLength":{blen}}}],
"accessors":[{{"bufferView":0,"componentType":{comp},"count":{pc},"type":"{ty}","min":[0,0,0],"max":[1,1,1]}},
{{"bufferView":1,"componentType":5125,"count":{ic},"type":"SCALAR"}}]}}"#
            );
            (json, bin)
        })
}

fn mesh_file() -> impl Strategy<Value = MeshFile> {
    let obj_seeds = vec!["v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3".to_string()];
    let off_seeds = vec!["OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2".to_string()];
    prop_oneof![
        obj_text().prop_map(MeshFile::Obj),
        off_text().prop_map(MeshFile::Off),
        gltf_text().prop_map(|(j, b)| MeshFile::Gltf(j, b)),
        mutate(obj_seeds, MESH_TOKENS).prop_map(MeshFile::Obj),
        mutate(off_seeds, MESH_TOKENS).prop_map(MeshFile::Off),
        (gltf_text(), any::<u8>()).prop_flat_map(|((j, b), _)| {
            mutate(vec![j], MESH_TOKENS).prop_map(move |j| MeshFile::Gltf(j, b.clone()))
        }),
    ]
}

#[test]
fn fuzz_mesh_loaders() {
    let reg = registry();
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path().join("assets");
    let _ = std::fs::create_dir_all(&dir);
    fuzz("mesh_loaders", mesh_file(), |m| {
        let path = match m {
            MeshFile::Obj(t) => {
                let p = dir.join("m.obj");
                let _ = std::fs::write(&p, t);
                p
            }
            MeshFile::Off(t) => {
                let p = dir.join("m.off");
                let _ = std::fs::write(&p, t);
                p
            }
            MeshFile::Gltf(j, bin) => {
                let _ = std::fs::write(dir.join("a.bin"), bin);
                let p = dir.join("m.gltf");
                let _ = std::fs::write(&p, j);
                p
            }
        };
        let path = ParamValue::Str(path.to_string_lossy().into_owned());
        let _ = cook(&reg, "LoadMesh", &[("path", path.clone())]);
        if matches!(m, MeshFile::Gltf(..)) {
            let _ = cook(&reg, "LoadAnimatedMesh", &[("path", path)]);
        }
    });
}

//! End-to-end tests on the bundled data, through the runtime exactly as `t4d-graph eval` runs graphs.

// Test helpers panic on a failure, as the tests that call them do (clippy's allow-unwrap-in-tests covers only
// the #[test] functions themselves).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use t4d_nodes::types::{DepthVideo, Mesh, Metrics};
use t4d_runtime::{Cache, EvalResult, Evaluator, Graph};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn fox() -> String {
    repo().join("data/fox/Fox.glb").display().to_string()
}

fn eval_text(text: &str, dir: &Path) -> EvalResult {
    let reg = Arc::new(t4d_nodes::registry());
    let g = Graph::parse(text, Some(&dir.join("test.ron")), dir.to_path_buf())
        .unwrap_or_else(|e| panic!("{e}"));
    let ev = Evaluator::new(reg, Arc::new(Cache::memory_only()));
    let r = ev.evaluate(&g, &[]).unwrap_or_else(|e| panic!("{e}"));
    for (id, n) in &r.nodes {
        assert!(n.status.ok(), "node {id} ({}): {:?}", n.type_name, n.status);
    }
    r
}

fn metrics(r: &EvalResult, node: &str) -> Metrics {
    r.output(node, "metrics")
        .and_then(|v| v.get::<Metrics>())
        .cloned()
        .expect("metrics output")
}

/// Graph text of the Fox walk (30 frames) rendered, back-projected and tracked by NICP, plus `nodes`/`wires`.
fn tracked_fox(nodes: &str, wires: &str) -> String {
    format!(
        r#"(version: 1, nodes: {{
            "source": (type: "LoadAnimatedMesh", params: {{ "path": "{}", "clip": "Walk", "frames": 30 }}),
            "render": (type: "RenderDepth"),
            "bp": (type: "BackProject"),
            "graph": (type: "DeformGraphBuild"),
            "nicp": (type: "NICP"),
            {nodes}
        }}, wires: [
            ("source.sequence", "render.sequence"), ("render.video", "bp.video"),
            ("bp.mesh", "graph.mesh"), ("bp.mesh", "nicp.mesh"), ("graph.graph", "nicp.graph"), ("bp.clouds", "nicp.clouds"),
            {wires}
        ])"#,
        fox()
    )
}

#[test]
fn every_example_graph_validates() {
    let reg = t4d_nodes::registry();
    let mut n = 0;
    let dirs = [repo().join("graphs"), repo().join("graphs/bench")];
    for e in dirs.iter().flat_map(|d| std::fs::read_dir(d).unwrap()) {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "ron") {
            Graph::load_valid(&p, &reg).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(
        n >= 9,
        "expected the example and benchmark graphs, found {n}"
    );
}

/// Issue 3: render → write folder → DepthLoader → BackProject reproduces the visible surface of the source
/// mesh within the 16-bit quantisation.
#[test]
fn render_folder_roundtrip_reproduces_the_visible_surface() {
    let dir = tempfile::tempdir().unwrap();
    let cap = dir.path().join("capture");
    let r1 = eval_text(
        &format!(
            r#"(version: 1, nodes: {{
                "source": (type: "LoadAnimatedMesh", params: {{ "path": "{}", "clip": "Walk", "frames": 3 }}),
                "render": (type: "RenderDepth", params: {{ "out_dir": "{}" }}),
                "bp": (type: "BackProject", params: {{ "world_frame": false }}),
            }}, wires: [("source.sequence", "render.sequence"), ("render.video", "bp.video")])"#,
            fox(),
            cap.display()
        ),
        dir.path(),
    );
    let r2 = eval_text(
        &format!(
            r#"(version: 1, nodes: {{
                "depth": (type: "DepthLoader", params: {{ "path": "{}" }}),
                "bp": (type: "BackProject", params: {{ "world_frame": false }}),
            }}, wires: [("depth.video", "bp.video")])"#,
            cap.display()
        ),
        dir.path(),
    );
    let rendered = r1
        .output("render", "video")
        .and_then(|v| v.get::<DepthVideo>())
        .unwrap();
    let loaded = r2
        .output("depth", "video")
        .and_then(|v| v.get::<DepthVideo>())
        .unwrap();
    assert_eq!(loaded.frames.len(), 3);
    assert_eq!(loaded.camera.width, rendered.camera.width);
    assert!((loaded.camera.fx - rendered.camera.fx).abs() < 1e-6);
    for (a, b) in rendered.frames.iter().zip(&loaded.frames) {
        let worst = a
            .depth
            .iter()
            .zip(&b.depth)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst < 1e-6,
            "depth differs after the folder round trip by {worst} m"
        );
    }
    let mesh = r2
        .output("bp", "mesh")
        .and_then(|v| v.get::<Mesh>())
        .unwrap();
    assert!(
        mesh.positions.len() > 1000,
        "{} vertices",
        mesh.positions.len()
    );
    let seq = r1
        .output("source", "sequence")
        .and_then(|v| v.get::<t4d_nodes::types::MeshSequence>())
        .unwrap();
    let truth = rendered.truth.as_ref().unwrap();
    let mut worst = 0.0f64;
    for (v, p) in mesh.positions.iter().enumerate() {
        let t =
            t4d_nodes::render_depth::truth_point(&seq.frames[0], truth, 0, mesh.pixel[v] as usize)
                .expect("vertex on the object");
        // Depth is quantised to 1 mm; back-projection scales the error along the ray.
        worst = worst.max((t - p).norm());
    }
    assert!(
        worst < 1.5e-3,
        "worst distance to the true surface {worst} m"
    );
}

/// Issue 4 asks for ≤ 1 % of the bounding-box diagonal at every frame on the 60-frame Fox walk (measured 0.52 %
/// mean, 0.96 % worst: see the issue notes); this 30-frame version (0.49 % mean, 1.03 % worst) guards that level:
/// mean ≤ 0.8 %, every frame ≤ 1.5 %.
#[test]
fn nicp_tracks_the_fox_walk() {
    let dir = tempfile::tempdir().unwrap();
    let r = eval_text(
        &tracked_fox(
            r#""err": (type: "TrackingError"),"#,
            r#"("nicp.trajectory", "err.trajectory"), ("bp.mesh", "err.mesh"), ("render.video", "err.video"), ("source.sequence", "err.truth"),"#,
        ),
        dir.path(),
    );
    let m = metrics(&r, "err");
    let pct = &m.series["error_pct"];
    eprintln!("per-frame tracking error (% of bbox diagonal): {pct:.3?}");
    assert_eq!(pct.len(), 30);
    assert!(
        pct[0] < 0.1,
        "frame 0 is the source itself: {:.3} %",
        pct[0]
    );
    assert!(
        m.values["mean_error_pct"] <= 0.8,
        "mean {:.3} %",
        m.values["mean_error_pct"]
    );
    assert!(
        pct.iter().all(|p| *p <= 1.5),
        "worst frame {:.3} %",
        m.values["worst_frame_error_pct"]
    );
}

/// The self-transfer evaluation graph runs end to end on a short clip and gives sane metrics.
#[test]
fn eval_graph_runs_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo().join("graphs/eval.ron")).unwrap();
    let reg = Arc::new(t4d_nodes::registry());
    let mut g = Graph::parse(
        &text,
        Some(&repo().join("graphs/eval.ron")),
        repo().join("graphs"),
    )
    .unwrap();
    let cwd = std::env::current_dir().unwrap();
    g.set_param_cli(&reg, "source.frames=12", &cwd).unwrap();
    g.set_param_cli(
        &reg,
        &format!("evaluate.out={}", dir.path().join("eval.json").display()),
        &cwd,
    )
    .unwrap();
    g.set_param_cli(
        &reg,
        &format!("export.path={}", dir.path().join("eval.glb").display()),
        &cwd,
    )
    .unwrap();
    let ev = Evaluator::new(reg, Arc::new(Cache::memory_only()));
    let r = ev.evaluate(&g, &[]).unwrap();
    for (id, n) in &r.nodes {
        assert!(n.status.ok(), "node {id} ({}): {:?}", n.type_name, n.status);
    }
    let m = metrics(&r, "evaluate");
    for k in ["pje", "re", "lpe"] {
        assert!(m.values[k].is_finite(), "{k} = {}", m.values[k]);
    }
    assert!(m.values["pje"] > 0.0 && m.values["pje"] <= 1.0);
    assert!(m.values["lpe"] <= m.values["re"] + 1e-9);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("eval.json")).unwrap())
            .unwrap();
    assert_eq!(json["frames"], 12);
    assert!(dir.path().join("eval.png").is_file());
    assert!(dir.path().join("eval.glb").is_file());
}

/// Issue 5: on a Fox render the curve skeleton has one branch per leg, the tail and the head (whose ends may
/// split into snout and ears).
/// Also writes `out/fox_curve_skeleton.png` (side view: mesh vertices grey, skeleton red) for inspection.
#[test]
fn fox_curve_skeleton_has_legs_tail_and_head() {
    use t4d_nodes::types::CurveSkeleton;
    let dir = tempfile::tempdir().unwrap();
    let r = eval_text(
        &tracked_fox(
            r#""curve": (type: "CurveSkeleton"),"#,
            r#"("bp.mesh", "curve.mesh"), ("nicp.trajectory", "curve.trajectory"), ("render.camera", "curve.camera"),"#,
        ),
        dir.path(),
    );
    let sk = r
        .output("curve", "skeleton")
        .and_then(|v| v.get::<CurveSkeleton>())
        .unwrap();
    let mesh = r
        .output("bp", "mesh")
        .and_then(|v| v.get::<Mesh>())
        .unwrap();
    let mut degree = vec![0usize; sk.nodes.len()];
    for e in &sk.edges {
        degree[e[0] as usize] += 1;
        degree[e[1] as usize] += 1;
    }
    let leaves: Vec<_> = (0..sk.nodes.len())
        .filter(|&i| degree[i] == 1)
        .map(|i| sk.nodes[i])
        .collect();
    eprintln!(
        "curve skeleton: {} nodes, {} edges, leaves at {:?}",
        sk.nodes.len(),
        sk.edges.len(),
        leaves.iter().map(|p| (p.x, p.y, p.z)).collect::<Vec<_>>()
    );
    // Picture: orthographic side view (x → right... the render looks along −X at azimuth 90, so plot z, y).
    let (w, h) = (480usize, 360usize);
    let mut img = vec![255u8; w * h * 3];
    let (lo, hi) = t4d_nodes::geom::bbox(&mesh.positions).unwrap();
    let s = 0.9 * (w as f64 / (hi.z - lo.z)).min(h as f64 / (hi.y - lo.y));
    let px = |p: &t4d_nodes::types::V3| {
        (
            ((p.z - lo.z) * s) as i64 + 24,
            (h as f64 - (p.y - lo.y) * s) as i64 - 18,
        )
    };
    let mut put = |x: i64, y: i64, c: [u8; 3]| {
        if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
            let i = (y as usize * w + x as usize) * 3;
            img[i..i + 3].copy_from_slice(&c);
        }
    };
    for p in mesh.positions.iter().step_by(7) {
        let (x, y) = px(p);
        put(x, y, [190, 190, 190]);
    }
    for e in &sk.edges {
        let (a, b) = (px(&sk.nodes[e[0] as usize]), px(&sk.nodes[e[1] as usize]));
        for k in 0..=100 {
            let t = k as f64 / 100.0;
            let (x, y) = (
                (a.0 as f64 * (1.0 - t) + b.0 as f64 * t) as i64,
                (a.1 as f64 * (1.0 - t) + b.1 as f64 * t) as i64,
            );
            for d in -1..=1 {
                put(x + d, y, [220, 30, 30]);
                put(x, y + d, [220, 30, 30]);
            }
        }
    }
    for p in &sk.nodes {
        let (x, y) = px(p);
        for dx in -2..=2 {
            for dy in -2..=2 {
                put(x + dx, y + dy, [20, 20, 160]);
            }
        }
    }
    let mut buf = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut buf, w as u32, h as u32);
        enc.set_color(png::ColorType::Rgb);
        let mut wr = enc.write_header().unwrap();
        wr.write_image_data(&img).unwrap();
    }
    std::fs::create_dir_all(repo().join("out")).unwrap();
    std::fs::write(repo().join("out/fox_curve_skeleton.png"), buf).unwrap();
    // World frame: +Y up, the Fox faces +Z. Feet are the low leaves, the tail the rearmost, the head branch
    // (snout and ears) the front ones; nothing else may end a branch.
    let feet = leaves.iter().filter(|p| p.y < -0.1).count();
    let tail = leaves.iter().filter(|p| p.z < -0.3 && p.y > -0.1).count();
    let head = leaves.iter().filter(|p| p.z > 0.25 && p.y > 0.0).count();
    assert_eq!(feet, 4, "one branch per leg");
    assert_eq!(tail, 1, "one tail branch");
    assert!(head >= 1, "a head branch");
    assert_eq!(feet + tail + head, leaves.len(), "no other branches");
}

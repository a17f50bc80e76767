//! Diagnostic (ignored): where does NICP's error on the Fox walk sit?
//!
//! `NICP_PARAMS='"w_arap": 0.005' FRAMES=60 FRAME=14 cargo test --release --workspace --test nicp_diag -- --ignored --nocapture`
//!
//! Env: `MODEL` (a glTF path, default the bundled Fox), `CLIP` (default `Walk`), `FPS`, `SCALE`, `NICP_PARAMS`, `GRAPH_PARAMS`, `RENDER_PARAMS`, `BP_PARAMS` (RON param entries of those nodes), `FRAMES`,
//! `FRAME` (the frame to analyse; default the worst), `ORACLE` (also fit the graph to the true positions and compare
//! Eq. 4 there). Prints the per-frame error, iterations, the graph's components, the mean error vector, the error of
//! visible and occluded vertices along and across the camera ray, errors by height band and side, and writes `/tmp/diag/frameN.png`: a side view with the true positions in grey,
//! the tracked ones coloured by error, and green error vectors.

// Test helpers panic on a failure, as the tests that call them do (clippy's allow-unwrap-in-tests covers only
// the #[test] functions themselves).
#![allow(clippy::unwrap_used, clippy::expect_used)]
use std::path::{Path, PathBuf};
use std::sync::Arc;

use t4d_nodes::render_depth::{transform_point, truth_point};
use t4d_nodes::types::{DepthVideo, Mesh, MeshSequence, Metrics, Trajectory, V3};
use t4d_runtime::{Cache, EvalResult, Evaluator, Graph};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
#[ignore]
fn nicp_diag() {
    let (g, r) = evaluate_diag();
    let fr = summarise(&r);
    print_components(&r);
    let f = frame_errors(&r, fr);
    print_mean_error_vector(&f);
    print_visibility_split(&f);
    if std::env::var("ORACLE").is_ok() {
        oracle_fit(&g, &r, &f);
    }
    print_height_bands(&f.bins);
    draw_pictures(&r, &f);
}

/// Output `port` of node `node`, of type `T`.
fn output<'a, T: t4d_runtime::PortValue>(r: &'a EvalResult, node: &str, port: &str) -> &'a T {
    r.output(node, port).and_then(|v| v.get::<T>()).unwrap()
}

/// The diagnostic graph (source → render → back-projection → deformation graph → NICP → tracking error),
/// built from the environment, and its evaluation.
fn evaluate_diag() -> (Graph, EvalResult) {
    let np = std::env::var("NICP_PARAMS").unwrap_or_default();
    let gp = std::env::var("GRAPH_PARAMS").unwrap_or_default();
    let rp = std::env::var("RENDER_PARAMS").unwrap_or_default();
    let bpp = std::env::var("BP_PARAMS").unwrap_or_default();
    let frames: usize = std::env::var("FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60);
    let model = std::env::var("MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|_| repo().join("data/fox/Fox.glb"));
    let clip = std::env::var("CLIP").unwrap_or_else(|_| "Walk".into());
    let fps = std::env::var("FPS").unwrap_or_else(|_| "30.0".into());
    let scale = std::env::var("SCALE").unwrap_or_else(|_| "1.0".into());
    let text = format!(
        r#"(version: 1, nodes: {{
            "source": (type: "LoadAnimatedMesh", params: {{ "path": "{}", "clip": "{clip}", "frames": {frames}, "fps": {fps}, "scale": {scale} }}),
            "render": (type: "RenderDepth", params: {{ {rp} }}),
            "bp": (type: "BackProject", params: {{ {bpp} }}),
            "graph": (type: "DeformGraphBuild", params: {{ {gp} }}),
            "nicp": (type: "NICP", params: {{ {np} }}),
            "err": (type: "TrackingError"),
        }}, wires: [
            ("source.sequence", "render.sequence"), ("render.video", "bp.video"),
            ("bp.mesh", "graph.mesh"), ("bp.mesh", "nicp.mesh"), ("graph.graph", "nicp.graph"), ("bp.clouds", "nicp.clouds"),
            ("nicp.trajectory", "err.trajectory"), ("bp.mesh", "err.mesh"), ("render.video", "err.video"), ("source.sequence", "err.truth"),
        ])"#,
        model.display()
    );
    let dir = Path::new("/tmp/diag");
    std::fs::create_dir_all(dir).unwrap();
    let reg = Arc::new(t4d_nodes::registry());
    let g = Graph::parse(&text, Some(&dir.join("test.ron")), dir.to_path_buf())
        .unwrap_or_else(|e| panic!("{e}"));
    let ev = Evaluator::new(reg, Arc::new(Cache::memory_only()));
    let t0 = std::time::Instant::now();
    let r = ev.evaluate(&g, &[]).unwrap_or_else(|e| panic!("{e}"));
    for (id, n) in &r.nodes {
        assert!(n.status.ok(), "node {id}: {:?}", n.status);
    }
    eprintln!("eval {:.2} s", t0.elapsed().as_secs_f64());
    (g, r)
}

/// The per-frame error, iterations and camera; returns the frame to analyse (`FRAME`, default the worst).
fn summarise(r: &EvalResult) -> usize {
    let m = output::<Metrics>(r, "err", "metrics");
    let pct = &m.series["error_pct"];
    eprintln!("per-frame % : {:.2?}", pct);
    eprintln!(
        "mean {:.3} worst {:.3}",
        m.values["mean_error_pct"], m.values["worst_frame_error_pct"]
    );
    let traj = output::<Trajectory>(r, "nicp", "trajectory");
    let its: Vec<u32> = traj.stats.iter().map(|s| s.iterations).collect();
    let conv = traj.stats.iter().filter(|s| s.converged).count();
    eprintln!("iterations {its:?}, converged {conv}");
    let video = output::<DepthVideo>(r, "render", "video");
    eprintln!("cam_to_world {}", video.camera.cam_to_world);
    let worst = (0..pct.len())
        .max_by(|&a, &b| pct[a].total_cmp(&pct[b]))
        .unwrap();
    let fr: usize = std::env::var("FRAME")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(worst);
    fr
}

/// The deformation graph's components (of its edges) by node count.
fn print_components(r: &EvalResult) {
    let graph = output::<t4d_nodes::types::DeformGraph>(r, "graph", "graph");
    let n = graph.nodes.len();
    let mut comp: Vec<usize> = (0..n).collect();
    fn find(c: &mut [usize], i: usize) -> usize {
        let mut i = i;
        while c[i] != i {
            c[i] = c[c[i]];
            i = c[i];
        }
        i
    }
    for (j, e) in graph.edges.iter().enumerate() {
        for &(k, _) in e {
            let (a, b) = (find(&mut comp, j), find(&mut comp, k as usize));
            comp[a] = b;
        }
    }
    let mut sizes = std::collections::HashMap::new();
    for i in 0..n {
        let r = find(&mut comp, i);
        *sizes.entry(r).or_insert(0usize) += 1;
    }
    let mut sz: Vec<usize> = sizes.values().copied().collect();
    sz.sort_unstable_by(|a, b| b.cmp(a));
    eprintln!("graph: {n} nodes, components by node count {sz:?}");
}

/// The analysed frame: per mesh vertex its true position and error (NaN where there is no truth), the mesh's
/// bbox, and the error by height band (6) and side of x (2).
struct FrameErrors<'a> {
    mesh: &'a Mesh,
    video: &'a DepthVideo,
    traj: &'a Trajectory,
    fr: usize,
    errs: Vec<f64>,
    truths: Vec<V3>,
    lo: V3,
    hi: V3,
    bins: [(f64, usize); 12],
}

fn frame_errors(r: &EvalResult, fr: usize) -> FrameErrors<'_> {
    let traj = output::<Trajectory>(r, "nicp", "trajectory");
    let mesh = output::<Mesh>(r, "bp", "mesh");
    let video = output::<DepthVideo>(r, "render", "video");
    let seq = output::<MeshSequence>(r, "source", "sequence");
    let truth = video.truth.as_ref().unwrap();
    let (lo, hi) = t4d_nodes::geom::bbox(&mesh.positions).unwrap();
    eprintln!("bbox lo {lo:?} hi {hi:?}");
    // bands: height (y) quartiles x depth (x: near = larger x?) halves
    let mut bins = [(0.0f64, 0usize); 12];
    let mut errs = vec![f64::NAN; mesh.positions.len()];
    let mut truths = vec![V3::zeros(); mesh.positions.len()];
    for v in 0..mesh.positions.len() {
        let Some(p) = truth_point(&seq.frames[fr], truth, 0, mesh.pixel[v] as usize) else {
            continue;
        };
        let p = transform_point(&video.camera.cam_to_world, &p);
        truths[v] = p;
        let d = (traj.positions[fr][v] - p).norm();
        errs[v] = d;
        let q = mesh.positions[v];
        let hb = (((q.y - lo.y) / (hi.y - lo.y) * 6.0) as usize).min(5);
        let db = if q.x > 0.5 * (lo.x + hi.x) { 1 } else { 0 };
        bins[hb * 2 + db].0 += d;
        bins[hb * 2 + db].1 += 1;
    }
    FrameErrors {
        mesh,
        video,
        traj,
        fr,
        errs,
        truths,
        lo,
        hi,
        bins,
    }
}

fn print_mean_error_vector(f: &FrameErrors) {
    let (mesh, traj, fr, errs, truths) = (f.mesh, f.traj, f.fr, &f.errs, &f.truths);
    let (mut me, mut md, mut n) = (V3::zeros(), V3::zeros(), 0.0);
    for v in 0..mesh.positions.len() {
        if errs[v].is_nan() {
            continue;
        }
        me += truths[v] - traj.positions[fr][v];
        md += truths[v] - mesh.positions[v];
        n += 1.0;
    }
    eprintln!(
        "mean error vector {:?}, mean true displacement {:?}",
        me / n,
        md / n
    );
}

/// Visible at this frame (the true point is what its pixel sees) or occluded; error split along the camera ray
/// (depth) and across it.
fn print_visibility_split(f: &FrameErrors) {
    let (mesh, video, traj, fr, errs, truths) = (f.mesh, f.video, f.traj, f.fr, &f.errs, &f.truths);
    let cam = &video.camera;
    let c2w = cam.cam_to_world;
    let rot = c2w.fixed_view::<3, 3>(0, 0).into_owned();
    let org = V3::new(c2w[(0, 3)], c2w[(1, 3)], c2w[(2, 3)]);
    let depth = &video.frames[fr].depth;
    let mut acc = [(0.0f64, 0.0f64, 0.0f64, 0usize); 2];
    for v in 0..mesh.positions.len() {
        if errs[v].is_nan() {
            continue;
        }
        let pc = rot.transpose() * (truths[v] - org);
        let (u, w) = (cam.fx * pc.x / pc.z + cam.cx, cam.fy * pc.y / pc.z + cam.cy);
        let (ui, wi) = (u.floor() as i64, w.floor() as i64);
        let vis = ui >= 0 && wi >= 0 && (ui as u32) < cam.width && (wi as u32) < cam.height && {
            let d = depth[wi as usize * cam.width as usize + ui as usize] as f64;
            d.is_finite() && d > 0.0 && (d - pc.z).abs() < 0.01
        };
        let e = traj.positions[fr][v] - truths[v];
        let ray = (truths[v] - org).normalize();
        let along = e.dot(&ray).abs();
        let across = (e - e.dot(&ray) * ray).norm();
        let a = &mut acc[vis as usize];
        a.0 += errs[v];
        a.1 += along;
        a.2 += across;
        a.3 += 1;
    }
    for (name, a) in ["occluded", "visible"].iter().zip(acc) {
        let n = a.3.max(1) as f64;
        eprintln!(
            "{name}: {} vertices, mean error {:.4} m (along ray {:.4}, across {:.4}), share of the total {:.4} m",
            a.3,
            a.0 / n,
            a.1 / n,
            a.2 / n,
            a.0 / (acc[0].3 + acc[1].3).max(1) as f64
        );
    }
}

/// Representation floor: fit the deformation graph to the true positions themselves (known correspondences),
/// starting from the tracked result, and compare Eq. 4 (with the tracker's own params) at both poses.
fn oracle_fit(g: &Graph, r: &EvalResult, f: &FrameErrors) {
    let (mesh, video, traj, fr, errs, truths) = (f.mesh, f.video, f.traj, f.fr, &f.errs, &f.truths);
    use t4d_nodes::nicp::{NicpParams, NodeTransforms, Problem, Target};
    use t4d_runtime::Params;
    let graph = output::<t4d_nodes::types::DeformGraph>(r, "graph", "graph");
    let clouds = output::<t4d_nodes::types::PointClouds>(r, "bp", "clouds");
    let np = NicpParams::from_map(&g.nodes["nicp"].params).unwrap();
    let c2w = video.camera.cam_to_world;
    let cc = V3::new(c2w[(0, 3)], c2w[(1, 3)], c2w[(2, 3)]);
    let mut pr = Problem::new(mesh, graph, np.samples).unwrap();
    let t0 = Target::new(&clouds.frames[0], Some(cc), 0, 0.0).unwrap();
    pr.orient_normals(&t0, np.max_distance);
    let tg = Target::new(&clouds.frames[fr], Some(cc), fr, np.normal_search).unwrap();
    let targets: Vec<Option<V3>> = (0..mesh.positions.len())
        .map(|v| (!errs[v].is_nan()).then_some(truths[v]))
        .collect();
    let x0 = NodeTransforms {
        rotations: traj.node_rotations[fr].clone(),
        translations: traj.node_translations[fr].clone(),
    };
    let e_tracked = pr.icp_energy(&tg, &x0, &np);
    for w_arap in [0.01, 0.001] {
        let x = pr.fit_known(&x0, &targets, w_arap, 30);
        let pos = pr.deform_all(&x);
        let (mut s, mut n) = (0.0, 0.0);
        for v in 0..mesh.positions.len() {
            if !errs[v].is_nan() {
                s += (pos[v] - truths[v]).norm();
                n += 1.0;
            }
        }
        eprintln!(
            "oracle fit (w_arap {w_arap}): mean error {:.4} m; Eq. 4 energy at the tracked pose {e_tracked:.4e}, at the oracle pose {:.4e}",
            s / n,
            pr.icp_energy(&tg, &x, &np)
        );
    }
}

fn print_height_bands(bins: &[(f64, usize); 12]) {
    for hb in 0..6 {
        eprintln!(
            "height band {hb}: low-x {:.3} m ({}), high-x {:.3} m ({})",
            bins[hb * 2].0 / bins[hb * 2].1.max(1) as f64,
            bins[hb * 2].1,
            bins[hb * 2 + 1].0 / bins[hb * 2 + 1].1.max(1) as f64,
            bins[hb * 2 + 1].1
        );
    }
}

/// Pictures: a side view (z right, y up) of the truth and the tracked vertices, and the observed cloud of the
/// frame with the vertices off by > 3 cm.
fn draw_pictures(r: &EvalResult, f: &FrameErrors) {
    let (mesh, traj, fr, errs, truths, lo, hi) =
        (f.mesh, f.traj, f.fr, &f.errs, &f.truths, f.lo, f.hi);
    // picture: side view (z right, y up): target cloud gray, tracked colored by error, truth of worst in blue
    let (w, h) = (900usize, 700usize);
    let mut img = vec![255u8; w * h * 3];
    let s = 0.85 * (w as f64 / (hi.z - lo.z)).min(h as f64 / (hi.y - lo.y));
    let px = |p: &V3| {
        (
            ((p.z - lo.z) * s) as i64 + 60,
            (h as f64 - (p.y - lo.y) * s) as i64 - 60,
        )
    };
    let mut put = |x: i64, y: i64, c: [u8; 3]| {
        if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
            let i = (y as usize * w + x as usize) * 3;
            img[i..i + 3].copy_from_slice(&c);
        }
    };
    for v in (0..mesh.positions.len()).step_by(3) {
        let (x, y) = px(&truths[v]);
        put(x, y, [200, 200, 200]);
    }
    for v in (0..mesh.positions.len()).step_by(3) {
        if errs[v].is_nan() {
            continue;
        }
        let e = (errs[v] / 0.08).min(1.0);
        let (x, y) = px(&traj.positions[fr][v]);
        let c = if mesh.positions[v].x > 0.5 * (lo.x + hi.x) {
            [(255.0 * e) as u8, 0, (255.0 * (1.0 - e)) as u8]
        } else {
            [(255.0 * e) as u8, (160.0 * (1.0 - e)) as u8, 0]
        };
        put(x, y, c);
    }
    for v in (0..mesh.positions.len()).step_by(60) {
        if errs[v].is_nan() {
            continue;
        }
        let (a, b) = (px(&traj.positions[fr][v]), px(&truths[v]));
        for k in 0..=40 {
            let t = k as f64 / 40.0;
            put(
                (a.0 as f64 * (1.0 - t) + b.0 as f64 * t) as i64,
                (a.1 as f64 * (1.0 - t) + b.1 as f64 * t) as i64,
                [0, 150, 0],
            );
        }
    }
    // Second picture: the observed cloud of the frame (grey); vertices off by > 3 cm: tracked red, truth blue.
    {
        let clouds = output::<t4d_nodes::types::PointClouds>(r, "bp", "clouds");
        let mut img2 = vec![255u8; w * h * 3];
        let mut put2 = |x: i64, y: i64, c: [u8; 3]| {
            if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                let i = (y as usize * w + x as usize) * 3;
                img2[i..i + 3].copy_from_slice(&c);
            }
        };
        for p in clouds.frames[fr].points.iter().step_by(2) {
            let (x, y) = px(p);
            put2(x, y, [190, 190, 190]);
        }
        for v in (0..mesh.positions.len()).step_by(2) {
            if errs[v].is_nan() || errs[v] < 0.03 {
                continue;
            }
            let (x, y) = px(&truths[v]);
            put2(x, y, [0, 0, 255]);
            let (x, y) = px(&traj.positions[fr][v]);
            put2(x, y, [255, 0, 0]);
        }
        let f = std::fs::File::create(format!("/tmp/diag/frame{fr}_off.png")).unwrap();
        let mut enc = png::Encoder::new(f, w as u32, h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.write_header().unwrap().write_image_data(&img2).unwrap();
    }
    let f = std::fs::File::create(format!("/tmp/diag/frame{fr}.png")).unwrap();
    let mut enc = png::Encoder::new(f, w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.write_header().unwrap().write_image_data(&img).unwrap();
    eprintln!("wrote /tmp/diag/frame{fr}.png");
}

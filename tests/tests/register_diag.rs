//! Diagnostic (ignored): how often Embed's registration of the captured surface finds the right heading, over a
//! sweep of views that no suite case was chosen from (issue 12). For every model × clip × camera azimuth ×
//! elevation it renders frame 0, back-projects it into the scaled model frame, and registers it onto the model's
//! own frame 0 exactly as `Embed` does (weld, normalise to 0.9, distance field, `register_yaw` from 12 starts).
//! A self-transfer's right heading is yaw 0, so the error is the best fit's yaw, wrapped to ±180°. It prints one
//! row per view (the best fit and the best fit within 20° of the truth, with their residuals and inliers) and a
//! summary: the share of views within 20°.
//!
//!   MODELS='fox:Walk,Run;robot:Walking,Wave,Punch;cesium:0;figure:0;flamingo:0;stork:0' \
//!   AZ='0,30,60,90,120,150,180,210,240,270,300,330' EL='0,15,30' \
//!   cargo test --release -p t4d-tests --test register_diag -- --ignored --nocapture
//!
//! The defaults are the tuning half's models and clips (docs/quality.md: never tune on the check half).
//! `EYE=1` turns on `register_yaw`'s camera-side starts (Embed v15's `register_camera`); `COVER=1` ranks the fits
//! by `rank_by_coverage`, a symmetric chamfer that Embed does not use (it turns the main job's cross-species fit
//! by 177°, docs/quality.md "Embed v15"); `BONE_SCALE` re-proportions the target (the suite's cross-character
//! cases).

// Test helpers panic on a failure, as the tests that call them do (clippy's allow-unwrap-in-tests covers only
// the #[test] functions themselves).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use t4d_nodes::embed::distance_field::DistanceField;
use t4d_nodes::embed::register::{rank_by_coverage, register_yaw, surface_samples};
use t4d_nodes::types::{Camera, Mesh, V3};
use t4d_runtime::{Cache, Evaluator, Graph};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn model_path(name: &str) -> (PathBuf, f64) {
    let d = repo().join("../shared/data");
    match name {
        "fox" => (d.join("khronos-fox/Fox.glb"), 1.0),
        "robot" => (d.join("threejs-robotexpressive/RobotExpressive.glb"), 100.0),
        "cesium" => (d.join("khronos-cesiumman/CesiumMan.glb"), 1.0),
        "figure" => (d.join("khronos-riggedfigure/RiggedFigure.glb"), 1.0),
        "flamingo" => (d.join("threejs-flamingo/Flamingo.glb"), 1.0),
        "parrot" => (d.join("threejs-parrot/Parrot.glb"), 1.0),
        "stork" => (d.join("threejs-stork/Stork.glb"), 1.0),
        other => panic!("unknown model {other}"),
    }
}

fn graph(path: &Path, scale: f64, clip: &str, az: f64, el: f64, bone_scale: &str) -> Graph {
    let p = path.display();
    let ron = format!(
        r#"(version: 1, nodes: {{
            "source": (type: "LoadAnimatedMesh", params: {{ "path": "{p}", "clip": "{clip}", "frames": 1, "scale": {scale} }}),
            "render": (type: "RenderDepth", params: {{ "azimuth_deg": {az}, "elevation_deg": {el} }}),
            "backproject": (type: "BackProject"),
            "target": (type: "LoadAnimatedMesh", params: {{ "path": "{p}", "clip": "{clip}", "frames": 1, "scale": {scale}, "bone_scale": "{bone_scale}" }}),
        }}, wires: [("source.sequence", "render.sequence"), ("render.video", "backproject.video")])"#
    );
    Graph::parse(&ron, None, repo()).unwrap_or_else(|e| panic!("{e}"))
}

fn list(var: &str, default: &str) -> Vec<f64> {
    std::env::var(var)
        .unwrap_or_else(|_| default.into())
        .split(',')
        .map(|s| s.trim().parse().unwrap())
        .collect()
}

fn wrap_deg(yaw: f64) -> f64 {
    (yaw.to_degrees() + 180.0).rem_euclid(360.0) - 180.0
}

#[test]
#[ignore]
fn registration_sweep() {
    let models = std::env::var("MODELS").unwrap_or_else(|_| {
        "fox:Walk,Run;robot:Walking,Wave,Punch;cesium:0;figure:0;flamingo:0;stork:0".into()
    });
    let azs = list("AZ", "0,30,60,90,120,150,180,210,240,270,300,330");
    let els = list("EL", "0,15,30");
    // COVER=1: rank the fits by the symmetric chamfer (`rank_by_coverage`).
    let cover = std::env::var("COVER").is_ok_and(|v| v == "1");
    // EYE=1: the registration's starts put the captured surface on the camera's side (`register_yaw`'s `eye`).
    let eye_start = std::env::var("EYE").is_ok_and(|v| v == "1");
    // BONE_SCALE: the target re-proportioned (a cross-character registration; e.g. `UpperLeg=1.3,LowerLeg=1.3`).
    let bone_scale = std::env::var("BONE_SCALE").unwrap_or_default();
    let reg = Arc::new(t4d_nodes::registry());
    let ev = Evaluator::new(reg, Arc::new(Cache::memory_only()));
    let (mut n, mut ok) = (0usize, 0usize);
    println!("| model | clip | az | el | best yaw err° | scale | residual coverage | inliers | right fit: err° residual coverage inliers |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for spec in models.split(';').filter(|s| !s.is_empty()) {
        let (model, clips) = spec.split_once(':').unwrap();
        let (path, scale) = model_path(model);
        for clip in clips.split(',') {
            for &el in &els {
                for &az in &azs {
                    let g = graph(&path, scale, clip, az, el, &bone_scale);
                    let r = ev
                        .evaluate(
                            &g,
                            &[
                                "backproject".to_string(),
                                "target".to_string(),
                                "render".to_string(),
                            ],
                        )
                        .unwrap_or_else(|e| panic!("{e}"));
                    let cap = r
                        .output("backproject", "mesh")
                        .and_then(|v| v.get::<Mesh>())
                        .cloned()
                        .unwrap();
                    let target = r
                        .output("target", "frame0")
                        .and_then(|v| v.get::<Mesh>())
                        .cloned()
                        .unwrap();
                    let (welded, _) = t4d_nodes::geom::weld(&target, 1e-7);
                    let (lo, hi) = t4d_nodes::geom::bbox(&welded.positions).unwrap();
                    let s = 0.9 / (hi - lo).max();
                    let npos: Vec<V3> = welded.positions.iter().map(|v| (v - lo) * s).collect();
                    let df = DistanceField::build(&npos, &welded.triangles, 128).unwrap();
                    let cam = r
                        .output("render", "camera")
                        .and_then(|v| v.get::<Camera>())
                        .cloned()
                        .unwrap();
                    let eye = cam.cam_to_world.fixed_view::<3, 1>(0, 3).into_owned();
                    let mut fits = register_yaw(
                        &cap.positions,
                        &npos,
                        &V3::y(),
                        &df,
                        12,
                        0.03,
                        eye_start.then_some(&eye),
                    );
                    if cover {
                        let samples = surface_samples(&npos, &welded.triangles, 3000);
                        rank_by_coverage(
                            &mut fits,
                            &cap.positions,
                            &eye,
                            &V3::y(),
                            &df,
                            &samples,
                            0.03,
                        );
                    }
                    if std::env::var("VERBOSE").is_ok() {
                        for f in &fits {
                            println!(
                                "    yaw {:.1} scale {:.3} residual {:.5} coverage {:.5} inliers {:.3}",
                                wrap_deg(f.yaw),
                                f.scale / s,
                                f.residual.sqrt(),
                                f.coverage.unwrap_or(0.0).sqrt(),
                                f.inliers
                            );
                        }
                    }
                    let best = &fits[0];
                    let err = wrap_deg(best.yaw);
                    let right = fits.iter().find(|f| wrap_deg(f.yaw).abs() < 20.0);
                    n += 1;
                    if err.abs() < 20.0 {
                        ok += 1;
                    }
                    println!(
                        "| {model} | {clip} | {az} | {el} | {err:.1} | {:.3} | {:.5} {:.5} | {:.3} | {} |",
                        best.scale / s,
                        best.residual.sqrt(),
                        best.coverage.unwrap_or(0.0).sqrt(),
                        best.inliers,
                        right.map_or("none".to_string(), |f| format!(
                            "{:.1} {:.5} {:.5} {:.3}",
                            wrap_deg(f.yaw),
                            f.residual.sqrt(),
                            f.coverage.unwrap_or(0.0).sqrt(),
                            f.inliers
                        ))
                    );
                }
            }
        }
    }
    println!("within 20° of the right heading: {ok} of {n} views");
}

//! Evaluation of a motion transfer against ground truth: the protocol of Transfer4D's Table 1 (Maheshwari &
//! Narain, supplement "Metrics").
//!
//! The evaluation is a *self-transfer*: the target mesh is the complete source model at frame 0, so the
//! retargeted animation can be compared vertex by vertex with the model's true motion.
//!
//! - Scale: both prediction and truth are scaled by `s = 2 / diag(truth frame 0)` (bounding-box diagonal 2).
//! - PJE (proportion of joints embedded) = embedded joints / joints of the motion skeleton (`Rig::embedded`).
//! - RE (reconstruction error) = `sqrt((1/TN) Σ_t Σ_v ‖GT_v(t) − RM_v(t)‖²)` over the compared frames and all
//!   vertices.
//! - LPE (local pose error) = RE after a per-frame Procrustes alignment of the prediction to the truth. The
//!   supplement names Procrustes without detail; we follow the usual Procrustes analysis (as in PA-MPJPE): a
//!   similarity (rotation via [`geom::kabsch`], translation, and the optimal uniform scale of Umeyama 1991)
//!   per frame; `procrustes_scale = false` gives the rigid variant.
//! - Frames: when both sequences have an fps and they differ, the truth is resampled at the animation's frame
//!   times by linear interpolation between its frames; animation frames past the end of the truth are dropped.
//!   With equal (or unknown) fps the first `min(len)` frames are compared index by index.
//! - Floors (issue 12): `re_static` and `lpe_static` are RE and LPE of a result that never moves, the target
//!   frozen in the truth's frame-0 pose (prediction = truth frame 0 for every compared frame, same frame
//!   pairing and scale). `re_ratio = re / re_static` and `lpe_ratio = lpe / lpe_static` say how much of the
//!   motion a transfer explains (1 = no better than standing still). When a floor is 0 (the truth never
//!   moves; at most [`ZERO_FLOOR`], which absorbs round-off) the ratio is undefined and left out of the
//!   metrics and the JSON report (never NaN / ∞).
//! - Distortion (issue 12): the edge strain of [`crate::distortion`], per frame the 99th percentile of
//!   `|ℓ_t/ℓ_0 − 1|` over the welded edges, for the animation (`anim.vertices` over `anim.rig.mesh`'s
//!   triangles, all its frames) and, as a reference, for the truth (all its frames; its own triangles, or the
//!   rig mesh's when it has none and the vertex counts match). Left out when there are no edges.
//!
//! The `Evaluate` node writes a JSON report and a PNG plot of the per-frame RE and LPE (drawn here: axes,
//! grid, two polylines, a legend, and small digit glyphs for the axis labels).

mod plot;

use std::path::PathBuf;

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::distortion::{self, StrainSummary};
use crate::geom;
use crate::types::{Animation, MeshSequence, Metrics, MotionSkeleton, Rig, V3};
pub use plot::{plot_path, plot_png, Canvas};

/// Result of [`evaluate`]; distances in the normalised scale (truth frame 0 has bbox diagonal 2).
#[derive(Clone, Debug, PartialEq)]
pub struct EvalReport {
    pub pje: f64,
    pub re: f64,
    pub lpe: f64,
    pub frames: usize,
    pub joints_source: usize,
    pub joints_embedded: usize,
    pub per_frame_re: Vec<f64>,
    pub per_frame_lpe: Vec<f64>,
    /// RE and LPE of the target frozen in the truth's frame-0 pose (module docs).
    pub re_static: f64,
    pub lpe_static: f64,
    pub per_frame_re_static: Vec<f64>,
    pub per_frame_lpe_static: Vec<f64>,
    /// `re / re_static`, `lpe / lpe_static`; `None` when the floor is 0 (undefined ratio).
    pub re_ratio: Option<f64>,
    pub lpe_ratio: Option<f64>,
    /// Edge strain of the animation (`None` without edges).
    pub strain: Option<StrainSummary>,
    /// Edge strain of the truth, for reference (`None` without edges).
    pub truth_strain: Option<StrainSummary>,
}

/// A floor at most this (normalised units: truth frame 0 has bbox diagonal 2) counts as zero: a truth that
/// never moves still leaves ~1e-16 of round-off in the Procrustes alignment, and a ratio over that is noise.
pub const ZERO_FLOOR: f64 = 1e-12;

/// `num / den`, or `None` when the floor `den` is (numerically) zero and the ratio undefined.
fn ratio(num: f64, den: f64) -> Option<f64> {
    let r = num / den;
    (den > ZERO_FLOOR && r.is_finite()).then_some(r)
}

/// RMS distance after aligning `pred` to `truth` by a similarity (`with_scale`) or rigid transform.
pub fn procrustes_rms(pred: &[V3], truth: &[V3], with_scale: bool) -> f64 {
    let n = pred.len().min(truth.len());
    if n == 0 {
        return 0.0;
    }
    let (pred, truth) = (&pred[..n], &truth[..n]);
    // Non-finite (or overflowing) points have no alignment: their error is undefined.
    let Some(fit) = geom::kabsch(pred, truth, None) else {
        return f64::NAN;
    };
    let r = fit.rotation;
    let cp = pred.iter().sum::<V3>() / n as f64;
    let ct = truth.iter().sum::<V3>() / n as f64;
    let rotated: Vec<V3> = pred.iter().map(|p| r * (p - cp)).collect();
    let c = if with_scale {
        let num: f64 = rotated
            .iter()
            .zip(truth)
            .map(|(q, t)| q.dot(&(t - ct)))
            .sum();
        let den: f64 = rotated.iter().map(|q| q.norm_squared()).sum();
        if den > 0.0 && num > 0.0 {
            num / den
        } else {
            1.0
        }
    } else {
        1.0
    };
    let aligned: Vec<V3> = rotated.iter().map(|q| q * c + ct).collect();
    geom::rms(&aligned, truth)
}

/// The truth frames to compare with each animation frame: (index pairs with interpolation weight).
/// Returns, per compared frame k, `(i0, i1, w)` so that truth(k) = (1−w)·truth[i0] + w·truth[i1].
fn frame_pairs(
    n_anim: usize,
    fps_anim: f64,
    n_truth: usize,
    fps_truth: f64,
) -> Vec<(usize, usize, f64)> {
    let resample = fps_anim > 0.0
        && fps_truth > 0.0
        && ((fps_anim - fps_truth).abs() > 1e-9 * fps_anim.max(fps_truth));
    if !resample {
        return (0..n_anim.min(n_truth)).map(|k| (k, k, 0.0)).collect();
    }
    let mut out = Vec::new();
    for k in 0..n_anim {
        let u = k as f64 * fps_truth / fps_anim;
        let i0 = u.floor() as usize;
        if i0 >= n_truth {
            break;
        }
        let w = u - i0 as f64;
        if i0 + 1 >= n_truth {
            if w > 1e-9 {
                break;
            }
            out.push((i0, i0, 0.0));
        } else {
            out.push((i0, i0 + 1, w));
        }
    }
    out
}

/// The paper's Table 1 metrics of a self-transfer (module docs).
pub fn evaluate(
    anim: &Animation,
    truth: &MeshSequence,
    skel: &MotionSkeleton,
    procrustes_scale: bool,
) -> Result<EvalReport, NodeError> {
    let nv = check_sequences(anim, truth, skel)?;
    let diag = geom::bbox_diagonal(&truth.frames[0]);
    if !(diag.is_finite() && diag > 0.0) {
        return Err(NodeError::invalid(format!(
            "truth frame 0 has a degenerate bounding box (diagonal {diag})"
        )));
    }
    let s = 2.0 / diag;
    let pairs = frame_pairs(anim.vertices.len(), anim.fps, truth.frames.len(), truth.fps);
    if pairs.is_empty() {
        return Err(NodeError::invalid("no frames to compare"));
    }
    let per = frame_errors(anim, truth, &pairs, s, procrustes_scale)?;
    let mean_sq = |i: usize| -> f64 {
        (per.iter().map(|p| p[i].powi(2)).sum::<f64>() / per.len() as f64).sqrt()
    };
    let column = |i: usize| -> Vec<f64> { per.iter().map(|p| p[i]).collect() };
    let (re, lpe, re_static, lpe_static) = (mean_sq(0), mean_sq(1), mean_sq(2), mean_sq(3));
    let (strain, truth_strain) = strains(anim, truth, nv)?;
    let joints_embedded = embedded_joints(&anim.rig);
    let joints_source = skel.joints.len();
    Ok(EvalReport {
        pje: joints_embedded as f64 / joints_source as f64,
        re,
        lpe,
        frames: per.len(),
        joints_source,
        joints_embedded,
        per_frame_re: column(0),
        per_frame_lpe: column(1),
        re_static,
        lpe_static,
        per_frame_re_static: column(2),
        per_frame_lpe_static: column(3),
        re_ratio: ratio(re, re_static),
        lpe_ratio: ratio(lpe, lpe_static),
        strain,
        truth_strain,
    })
}

/// Check that the animation, the truth and the skeleton are not empty and that every frame has the truth's
/// vertex count, which is returned.
fn check_sequences(
    anim: &Animation,
    truth: &MeshSequence,
    skel: &MotionSkeleton,
) -> Result<usize, NodeError> {
    if anim.vertices.is_empty() {
        return Err(NodeError::invalid("animation has no frames"));
    }
    if truth.frames.is_empty() {
        return Err(NodeError::invalid("truth has no frames"));
    }
    if skel.joints.is_empty() {
        return Err(NodeError::invalid("skeleton has no joints"));
    }
    let nv = truth.frames[0].len();
    if nv == 0 {
        return Err(NodeError::invalid("truth has no vertices"));
    }
    for (t, f) in truth.frames.iter().enumerate() {
        if f.len() != nv {
            return Err(NodeError::invalid(format!(
                "truth frame {t} has {} vertices, frame 0 has {nv}",
                f.len()
            )));
        }
    }
    for (t, f) in anim.vertices.iter().enumerate() {
        if f.len() != nv {
            return Err(NodeError::invalid(format!(
                "vertex count mismatch: animation frame {t} has {} vertices, truth has {nv}",
                f.len()
            )));
        }
    }
    Ok(nv)
}

/// Per compared frame (`pairs` of [`frame_pairs`]), scaled by `s`: (RE, LPE) of the animation, then of the
/// frozen frame-0 pose (the floors); an error when any is not finite.
fn frame_errors(
    anim: &Animation,
    truth: &MeshSequence,
    pairs: &[(usize, usize, f64)],
    s: f64,
    procrustes_scale: bool,
) -> Result<Vec<[f64; 4]>, NodeError> {
    let frozen = &truth.frames[0];
    let per: Vec<[f64; 4]> = pairs
        .par_iter()
        .enumerate()
        .map(|(k, &(i0, i1, w))| {
            let gt: Vec<V3> = truth.frames[i0]
                .iter()
                .zip(&truth.frames[i1])
                .map(|(a, b)| a * (1.0 - w) + b * w)
                .collect();
            let pred = &anim.vertices[k];
            [
                s * geom::rms(pred, &gt),
                s * procrustes_rms(pred, &gt, procrustes_scale),
                s * geom::rms(frozen, &gt),
                s * procrustes_rms(frozen, &gt, procrustes_scale),
            ]
        })
        .collect();
    if let Some(k) = per
        .iter()
        .position(|p| !p[2].is_finite() || !p[3].is_finite())
    {
        return Err(NodeError::invalid(format!(
            "truth frame {k} (as compared) has non-finite vertices"
        )));
    }
    if let Some(k) = per
        .iter()
        .position(|p| !p[0].is_finite() || !p[1].is_finite())
    {
        return Err(NodeError::invalid(format!(
            "animation frame {k} has non-finite vertices"
        )));
    }
    Ok(per)
}

/// The edge strain of the animation and of the truth.
type Strains = (Option<StrainSummary>, Option<StrainSummary>);

/// Edge strain of the animation and of the truth (module docs); the truth uses its own triangles, or the rig
/// mesh's when it has none and the vertex counts match (`nv`).
fn strains(anim: &Animation, truth: &MeshSequence, nv: usize) -> Result<Strains, NodeError> {
    let strain = distortion::sequence_strain(
        &anim.vertices,
        &anim.rig.mesh.triangles,
        distortion::WELD_TOL,
    )
    .map_err(|e| NodeError::invalid(format!("strain of the animation's rig mesh: {e}")))?;
    let truth_triangles = if !truth.mesh.triangles.is_empty() {
        &truth.mesh.triangles
    } else if anim.rig.mesh.positions.len() == nv {
        &anim.rig.mesh.triangles
    } else {
        &truth.mesh.triangles
    };
    let truth_strain =
        distortion::sequence_strain(&truth.frames, truth_triangles, distortion::WELD_TOL)
            .map_err(|e| NodeError::invalid(format!("strain of the truth: {e}")))?;
    Ok((strain, truth_strain))
}

/// PJE's numerator: the rig's embedded joints (its distinct source joints when it does not say).
fn embedded_joints(rig: &Rig) -> usize {
    if rig.embedded.is_empty() {
        let mut s: Vec<u32> = rig.source_joint.clone();
        s.sort_unstable();
        s.dedup();
        s.len()
    } else {
        rig.embedded.iter().filter(|e| **e).count()
    }
}

impl EvalReport {
    pub fn metrics(&self) -> Metrics {
        let mut m = Metrics::default();
        for (k, v) in [
            ("pje", self.pje),
            ("re", self.re),
            ("lpe", self.lpe),
            ("frames", self.frames as f64),
            ("joints_source", self.joints_source as f64),
            ("joints_embedded", self.joints_embedded as f64),
            ("re_static", self.re_static),
            ("lpe_static", self.lpe_static),
        ] {
            m.values.insert(k.to_string(), v);
        }
        for (k, v) in [("re_ratio", self.re_ratio), ("lpe_ratio", self.lpe_ratio)] {
            if let Some(v) = v {
                m.values.insert(k.to_string(), v);
            }
        }
        m.series.insert("re".into(), self.per_frame_re.clone());
        m.series.insert("lpe".into(), self.per_frame_lpe.clone());
        m.series
            .insert("re_static".into(), self.per_frame_re_static.clone());
        m.series
            .insert("lpe_static".into(), self.per_frame_lpe_static.clone());
        if let Some(st) = &self.strain {
            st.insert_into(&mut m, "");
        }
        if let Some(st) = &self.truth_strain {
            st.insert_into(&mut m, "truth_");
        }
        m
    }

    pub fn to_json(&self) -> serde_json::Value {
        let per_frame: Vec<serde_json::Value> = (0..self.per_frame_re.len())
            .map(|k| {
                let at = |v: &[f64]| v.get(k).copied();
                serde_json::json!({
                    "re": at(&self.per_frame_re),
                    "lpe": at(&self.per_frame_lpe),
                    "re_static": at(&self.per_frame_re_static),
                    "lpe_static": at(&self.per_frame_lpe_static),
                })
            })
            .collect();
        let mut obj = serde_json::Map::new();
        for (k, v) in [
            ("pje", self.pje.into()),
            ("re", self.re.into()),
            ("lpe", self.lpe.into()),
            ("frames", self.frames.into()),
            ("joints_source", self.joints_source.into()),
            ("joints_embedded", self.joints_embedded.into()),
            ("re_static", self.re_static.into()),
            ("lpe_static", self.lpe_static.into()),
        ] {
            obj.insert(k.to_string(), v);
        }
        for (k, v) in [("re_ratio", self.re_ratio), ("lpe_ratio", self.lpe_ratio)] {
            if let Some(v) = v {
                obj.insert(k.to_string(), v.into());
            }
        }
        if let Some(st) = &self.strain {
            st.insert_json(&mut obj, "");
        }
        if let Some(st) = &self.truth_strain {
            st.insert_json(&mut obj, "truth_");
        }
        obj.insert("per_frame".into(), per_frame.into());
        serde_json::Value::Object(obj)
    }
}

t4d_runtime::params! {
    /// Parameters of [`Evaluate`].
    pub struct EvaluateParams {
        out: PathBuf = "out/eval.json".into(), "JSON report to write (the per-frame plot goes beside it, same stem, .png)", output_file();
        procrustes_scale: bool = true, "LPE: align each frame by a similarity (rotation, translation, uniform scale); false = rigid only";
        plot_width: u32 = 640, "width of the PNG plot", range(160.0, 4096.0), unit("px");
        plot_height: u32 = 360, "height of the PNG plot", range(120.0, 4096.0), unit("px");
    }
}

/// PJE, RE and LPE of a self-transfer (paper Table 1), floors, ratios and strain, with a JSON report and a PNG
/// plot.
pub struct Evaluate;

impl Node for Evaluate {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "Evaluate",
            2,
            "Evaluation",
            "PJE, RE and LPE (Transfer4D Table 1) of a retargeted self-transfer against the true motion, their frozen-pose floors and ratios, and the edge strain of animation and truth; writes a JSON report and a PNG plot.",
        )
        .input("animation", PortType::Animation, "retargeted motion of the target (= the source model at frame 0)")
        .input("truth", PortType::MeshSequence, "true motion of the source model (same vertices and frame as the target)")
        .input("skeleton", PortType::MotionSkeleton, "the source motion skeleton (its joint count is PJE's denominator)")
        .output("metrics", PortType::Metrics, "pje, re, lpe, re_static, lpe_static, re_ratio, lpe_ratio, strain_p99_* and truth_strain_p99_* (when there are edges), frames, joint counts; per-frame re, lpe, re_static, lpe_static, strain_p99, truth_strain_p99 series")
        .output("files", PortType::Files, "the JSON report and the PNG plot")
        .params::<EvaluateParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: EvaluateParams = ctx.params()?;
        let anim = inputs.get::<Animation>("animation")?;
        let truth = inputs.get::<MeshSequence>("truth")?;
        let skel = inputs.get::<MotionSkeleton>("skeleton")?;
        let report = evaluate(&anim, &truth, &skel, p.procrustes_scale)?;
        let json = serde_json::to_vec_pretty(&report.to_json())
            .map_err(|e| NodeError::Other(format!("JSON encoding: {e}")))?;
        let png = plot_png(
            &report.per_frame_re,
            &report.per_frame_lpe,
            p.plot_width,
            p.plot_height,
        )?;
        let png_path = plot_path(&p.out);
        let mut files = Files::default();
        for (path, bytes) in [(&p.out, &json), (&png_path, &png)] {
            write_atomic(path, bytes).map_err(|e| NodeError::io(path, e))?;
            ctx.wrote(path.clone());
            files.files.push((
                path.display().to_string(),
                t4d_runtime::Digest::of(bytes).hex(),
            ));
        }
        Outputs::new()
            .with("metrics", report.metrics())?
            .with("files", files)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(Evaluate);
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests;

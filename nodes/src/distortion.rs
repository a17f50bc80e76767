//! Edge strain of an animated mesh: how much the animation stretches or squashes the surface (issue 12).
//!
//! A retargeted character should move its limbs rigidly: an edge of the surface keeps its rest length unless
//! it crosses a joint. Per frame t we take, over the edges of the *welded* mesh, the 99th percentile of
//! `|ℓ_t / ℓ_0 − 1|` (ℓ_0 = the edge's length in frame 0). Artist-made skinned animations score about
//! 0.46–0.62 on the worst frame, a rigid motion 0, so a transfer far above that range is visibly distorting
//! the target even when its RE / LPE look fine.
//!
//! The definition is that of `shared/tools/strain.py` (a Blender script measuring an exported glb), so the
//! numbers agree with it:
//! - weld by frame-0 position: coordinates divided by `1e-5 ×` the largest bounding-box extent of frame 0,
//!   rounded half to even (as `numpy.round`); each welded vertex is represented by the *last* original vertex
//!   that maps to it (as `rep[ids] = arange(n)` in numpy);
//! - edges = unique undirected edges of the triangles after mapping to welded ids, degenerate ones (both ends
//!   welded together) dropped;
//! - strain of an edge = `|ℓ_t / max(ℓ_0, 1e-12) − 1|`;
//! - percentile = numpy's default (`method="linear"`: linear interpolation between the closest ranks).
//!
//! Per sequence we report the per-frame series, its mean, its maximum and the first frame reaching it.
//! [`Distortion`] measures an [`Animation`]; `Evaluate` reports the same statistics for its animation and
//! for the ground truth.

use std::collections::{BTreeSet, HashMap};

use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::geom;
use crate::types::{Animation, Metrics, V3};

/// Weld tolerance of `strain.py`, relative to the largest bounding-box extent of frame 0.
pub const WELD_TOL: f64 = 1e-5;

/// The percentile reported (`strain_p99_*`).
pub const PERCENTILE: f64 = 99.0;

/// Rest lengths below this are clamped (as in `strain.py`) so a tiny edge cannot divide by zero.
const MIN_REST_LENGTH: f64 = 1e-12;

/// Welded id of each vertex and, per welded id, its representative original vertex (the last one mapping to
/// it). Positions are quantised to `tol ×` the largest bbox extent (half to even); `tol ≤ 0` (or a
/// degenerate extent) welds only bit-identical positions.
pub fn weld_ids(positions: &[V3], tol: f64) -> (Vec<u32>, Vec<u32>) {
    let extent = geom::bbox(positions).map_or(0.0, |(lo, hi)| (hi - lo).max());
    let q = tol * extent;
    let exact = !(q.is_finite() && q > 0.0);
    let key = |p: &V3| -> [i64; 3] {
        let c = [p.x, p.y, p.z];
        if exact {
            c.map(|x| (x + 0.0).to_bits() as i64) // + 0.0 merges −0 with 0
        } else {
            c.map(|x| (x / q).round_ties_even() as i64)
        }
    };
    let mut map: HashMap<[i64; 3], u32> = HashMap::with_capacity(positions.len());
    let mut rep: Vec<u32> = Vec::new();
    let mut ids = Vec::with_capacity(positions.len());
    for (i, p) in positions.iter().enumerate() {
        let next = rep.len() as u32;
        let id = *map.entry(key(p)).or_insert(next);
        if id == next {
            rep.push(i as u32);
        } else {
            rep[id as usize] = i as u32;
        }
        ids.push(id);
    }
    (ids, rep)
}

/// Unique undirected edges of `triangles` after welding `positions` (the frame-0 positions) with
/// [`WELD_TOL`]; see [`welded_edges_tol`].
pub fn welded_edges(positions: &[V3], triangles: &[[u32; 3]]) -> Result<Vec<[u32; 2]>, NodeError> {
    welded_edges_tol(positions, triangles, WELD_TOL)
}

/// Unique undirected edges of `triangles` after welding `positions` with relative tolerance `tol`
/// ([`weld_ids`]), degenerate edges dropped. Each edge names the representative *original* vertex of each
/// welded end, so it indexes the unwelded frames directly. Sorted by welded ids. An index out of range is an
/// error.
pub fn welded_edges_tol(
    positions: &[V3],
    triangles: &[[u32; 3]],
    tol: f64,
) -> Result<Vec<[u32; 2]>, NodeError> {
    let n = positions.len();
    if let Some((t, tri)) = triangles
        .iter()
        .enumerate()
        .find(|(_, tri)| tri.iter().any(|&v| v as usize >= n))
    {
        return Err(NodeError::invalid(format!(
            "triangle {t} {tri:?} indexes past the {n} vertices"
        )));
    }
    let (ids, rep) = weld_ids(positions, tol);
    let mut edges = BTreeSet::new();
    for tri in triangles {
        let w = tri.map(|v| ids[v as usize]);
        for k in 0..3 {
            let (a, b) = (w[k], w[(k + 1) % 3]);
            if a != b {
                edges.insert((a.min(b), a.max(b)));
            }
        }
    }
    Ok(edges
        .into_iter()
        .map(|(a, b)| [rep[a as usize], rep[b as usize]])
        .collect())
}

/// Length of each edge in one frame.
pub fn edge_lengths(positions: &[V3], edges: &[[u32; 2]]) -> Vec<f64> {
    edges
        .iter()
        .map(|&[a, b]| (positions[a as usize] - positions[b as usize]).norm())
        .collect()
}

/// Per-edge strain `|ℓ / max(ℓ_0, 1e-12) − 1|`.
pub fn edge_strain(lengths: &[f64], rest: &[f64]) -> Vec<f64> {
    lengths
        .iter()
        .zip(rest)
        .map(|(l, l0)| (l / l0.max(MIN_REST_LENGTH) - 1.0).abs())
        .collect()
}

/// Percentile `p` ∈ [0, 100] of `values` as numpy's default (`linear`): with the values sorted, the virtual
/// index `(n − 1)·p/100` interpolated between its neighbours. 0 for no values.
pub fn percentile(values: &[f64], p: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_unstable_by(f64::total_cmp);
    percentile_sorted(&v, p)
}

fn percentile_sorted(v: &[f64], p: f64) -> f64 {
    let n = v.len();
    if n == 0 {
        return 0.0;
    }
    let h = (n - 1) as f64 * (p / 100.0).clamp(0.0, 1.0);
    let lo = (h.floor() as usize).min(n - 1);
    let hi = (lo + 1).min(n - 1);
    let (a, b, g) = (v[lo], v[hi], h - lo as f64);
    // numpy's `_lerp`: the formula anchored at the nearer end.
    if g >= 0.5 {
        b - (b - a) * (1.0 - g)
    } else {
        a + (b - a) * g
    }
}

/// Per frame, percentile `p` of the edge strains against frame 0. Every frame must have the vertices the edges
/// index, and finite lengths.
pub fn strain_percentile_per_frame(
    frames: &[Vec<V3>],
    edges: &[[u32; 2]],
    p: f64,
) -> Result<Vec<f64>, NodeError> {
    let Some(first) = frames.first() else {
        return Err(NodeError::invalid("no frames"));
    };
    let need = edges
        .iter()
        .map(|e| e[0].max(e[1]) as usize + 1)
        .max()
        .unwrap_or(0);
    if let Some((t, f)) = frames.iter().enumerate().find(|(_, f)| f.len() < need) {
        return Err(NodeError::invalid(format!(
            "frame {t} has {} vertices, the edges need {need}",
            f.len()
        )));
    }
    let rest = edge_lengths(first, edges);
    let per: Vec<Option<f64>> = frames
        .par_iter()
        .map(|f| {
            let mut s = edge_strain(&edge_lengths(f, edges), &rest);
            if s.iter().any(|x| !x.is_finite()) {
                return None;
            }
            s.sort_unstable_by(f64::total_cmp);
            Some(percentile_sorted(&s, p))
        })
        .collect();
    per.into_iter()
        .enumerate()
        .map(|(t, v)| {
            v.ok_or_else(|| NodeError::invalid(format!("frame {t} has non-finite edge lengths")))
        })
        .collect()
}

/// Per frame, the 99th percentile of the edge strains against frame 0.
pub fn strain_p99_per_frame(frames: &[Vec<V3>], edges: &[[u32; 2]]) -> Result<Vec<f64>, NodeError> {
    strain_percentile_per_frame(frames, edges, PERCENTILE)
}

/// Strain statistics of one sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct StrainSummary {
    /// Per-frame 99th-percentile strain (frame 0 is 0 by definition).
    pub per_frame: Vec<f64>,
    /// Mean of `per_frame`.
    pub mean: f64,
    /// Maximum of `per_frame`.
    pub max: f64,
    /// First frame reaching `max` (0 when every frame is 0).
    pub worst_frame: usize,
    /// Welded edges measured.
    pub edges: usize,
}

impl StrainSummary {
    /// Summary of a per-frame series (`None` for an empty one).
    pub fn from_per_frame(per_frame: Vec<f64>, edges: usize) -> Option<Self> {
        if per_frame.is_empty() {
            return None;
        }
        let (mut worst_frame, mut max) = (0, per_frame[0]);
        for (t, &v) in per_frame.iter().enumerate() {
            if v > max {
                (worst_frame, max) = (t, v);
            }
        }
        let mean = per_frame.iter().sum::<f64>() / per_frame.len() as f64;
        Some(StrainSummary {
            per_frame,
            mean,
            max,
            worst_frame,
            edges,
        })
    }

    /// Insert `{prefix}strain_p99_mean`, `_max`, `_worst_frame`, `{prefix}strain_edges` and the series
    /// `{prefix}strain_p99`.
    pub fn insert_into(&self, m: &mut Metrics, prefix: &str) {
        for (k, v) in [
            ("strain_p99_mean", self.mean),
            ("strain_p99_max", self.max),
            ("strain_p99_worst_frame", self.worst_frame as f64),
            ("strain_edges", self.edges as f64),
        ] {
            m.values.insert(format!("{prefix}{k}"), v);
        }
        m.series
            .insert(format!("{prefix}strain_p99"), self.per_frame.clone());
    }

    /// The same keys as [`insert_into`](Self::insert_into), into a JSON object.
    pub fn insert_json(&self, obj: &mut serde_json::Map<String, serde_json::Value>, prefix: &str) {
        obj.insert(format!("{prefix}strain_p99_mean"), self.mean.into());
        obj.insert(format!("{prefix}strain_p99_max"), self.max.into());
        obj.insert(
            format!("{prefix}strain_p99_worst_frame"),
            self.worst_frame.into(),
        );
        obj.insert(format!("{prefix}strain_edges"), self.edges.into());
        obj.insert(
            format!("{prefix}strain_p99"),
            serde_json::json!(self.per_frame),
        );
    }
}

/// Strain statistics of a vertex sequence with the given triangles, welded at frame 0 with relative tolerance
/// `tol`. `Ok(None)` when there are no frames or no (non-degenerate) edges.
pub fn sequence_strain(
    frames: &[Vec<V3>],
    triangles: &[[u32; 3]],
    tol: f64,
) -> Result<Option<StrainSummary>, NodeError> {
    let Some(first) = frames.first() else {
        return Ok(None);
    };
    let edges = welded_edges_tol(first, triangles, tol)?;
    if edges.is_empty() {
        return Ok(None);
    }
    let per = strain_p99_per_frame(frames, &edges)?;
    Ok(StrainSummary::from_per_frame(per, edges.len()))
}

/// The `Distortion` metrics of an animation: the strain of `anim.vertices` over `anim.rig.mesh.triangles`.
/// No frames or no edges is an error.
pub fn distortion_metrics(anim: &Animation, tol: f64) -> Result<Metrics, NodeError> {
    if anim.vertices.is_empty() {
        return Err(NodeError::invalid("the animation has no frames"));
    }
    let nv = anim.vertices[0].len();
    if let Some((t, f)) = anim
        .vertices
        .iter()
        .enumerate()
        .find(|(_, f)| f.len() != nv)
    {
        return Err(NodeError::invalid(format!(
            "animation frame {t} has {} vertices, frame 0 has {nv}",
            f.len()
        )));
    }
    let s = sequence_strain(&anim.vertices, &anim.rig.mesh.triangles, tol)
        .map_err(|e| NodeError::invalid(format!("the animation's rig mesh: {e}")))?
        .ok_or_else(|| {
            NodeError::invalid(format!(
                "the animation's rig mesh has no edges to measure ({} triangles, {nv} vertices)",
                anim.rig.mesh.triangles.len()
            ))
        })?;
    let mut m = Metrics::default();
    s.insert_into(&mut m, "");
    m.values.insert("frames".into(), anim.vertices.len() as f64);
    Ok(m)
}

t4d_runtime::params! {
    /// Parameters of [`Distortion`].
    pub struct DistortionParams {
        weld_tol: f64 = WELD_TOL, "weld vertices closer than this, relative to the largest bounding-box extent of frame 0 (strain.py: 1e-5)", range(0.0, 0.1);
    }
}

/// Edge strain of an animation (limbs should stay rigid).
pub struct Distortion;

impl Node for Distortion {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "Distortion",
            1,
            "Evaluation",
            "Edge strain of an animated mesh: per frame the 99th percentile of |ℓ_t/ℓ_0 − 1| over the welded mesh's edges (artist-made animations: about 0.46–0.62 worst frame; rigid motion: 0).",
        )
        .input("animation", PortType::Animation, "the animation to measure (its rig mesh's triangles give the edges)")
        .output("metrics", PortType::Metrics, "strain_p99_mean, strain_p99_max, strain_p99_worst_frame, strain_edges, frames; series strain_p99")
        .params::<DistortionParams>()
    }

    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: DistortionParams = ctx.params()?;
        let anim = inputs.get::<Animation>("animation")?;
        let m = distortion_metrics(&anim, p.weld_tol)
            .map_err(|e| NodeError::invalid(format!("input `animation`: {e}")))?;
        Outputs::new().with("metrics", m)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(Distortion);
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::types::{Mesh, Quat, Rig};

    /// A closed box-ish grid surface: a (n+1)×(n+1) height field, triangulated.
    fn grid(n: u32) -> (Vec<V3>, Vec<[u32; 3]>) {
        let mut p = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                let (x, y) = (i as f64 / n as f64, j as f64 / n as f64);
                p.push(V3::new(x, y, 0.3 * (3.0 * x).sin() * (2.0 * y).cos()));
            }
        }
        let mut t = Vec::new();
        let id = |i: u32, j: u32| j * (n + 1) + i;
        for j in 0..n {
            for i in 0..n {
                t.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                t.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        (p, t)
    }

    /// The same surface with every triangle's corners split into their own vertices (as glTF stores them).
    fn split(p: &[V3], t: &[[u32; 3]]) -> (Vec<V3>, Vec<[u32; 3]>) {
        let mut q = Vec::new();
        let mut s = Vec::new();
        for tri in t {
            let base = q.len() as u32;
            for &v in tri {
                q.push(p[v as usize]);
            }
            s.push([base, base + 1, base + 2]);
        }
        (q, s)
    }

    fn edge_positions(p: &[V3], edges: &[[u32; 2]]) -> Vec<[u64; 6]> {
        let mut out: Vec<[u64; 6]> = edges
            .iter()
            .map(|&[a, b]| {
                let (pa, pb) = (p[a as usize], p[b as usize]);
                let (ka, kb) = (
                    [pa.x, pa.y, pa.z].map(f64::to_bits),
                    [pb.x, pb.y, pb.z].map(f64::to_bits),
                );
                let (lo, hi) = if ka <= kb { (ka, kb) } else { (kb, ka) };
                [lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]]
            })
            .collect();
        out.sort_unstable();
        out
    }

    #[test]
    fn split_vertices_give_the_welded_edge_set() {
        let (p, t) = grid(4);
        let welded = welded_edges(&p, &t).unwrap();
        // Grid edges: horizontal 4·5, vertical 5·4, diagonals 4·4.
        assert_eq!(welded.len(), 20 + 20 + 16);
        let (q, s) = split(&p, &t);
        assert_eq!(q.len(), 3 * t.len());
        let split_edges = welded_edges(&q, &s).unwrap();
        assert_eq!(
            edge_positions(&p, &welded),
            edge_positions(&q, &split_edges)
        );
        // Without welding the split mesh would have 3 edges per triangle.
        let (ids, rep) = weld_ids(&q, WELD_TOL);
        assert_eq!(rep.len(), p.len());
        assert!(ids.iter().all(|&i| (i as usize) < rep.len()));
    }

    #[test]
    fn weld_drops_degenerate_edges_and_checks_indices() {
        let p = vec![V3::zeros(), V3::x(), V3::new(1e-9, 0.0, 0.0), V3::y()];
        // Vertex 2 welds onto vertex 0: triangle [0, 1, 2] is degenerate, its edge 0–1 stays.
        let e = welded_edges(&p, &[[0, 1, 2], [1, 3, 0]]).unwrap();
        assert_eq!(e.len(), 3);
        assert!(e.iter().all(|&[a, b]| a != b));
        assert!(welded_edges(&p, &[[0, 1, 4]]).is_err());
        assert!(welded_edges(&[], &[]).unwrap().is_empty());
        assert!(sequence_strain(&[], &[], WELD_TOL).unwrap().is_none());
        assert!(sequence_strain(std::slice::from_ref(&p), &[], WELD_TOL)
            .unwrap()
            .is_none());
    }

    #[test]
    fn percentile_matches_numpy_linear() {
        // numpy.percentile([1, 2, 3, 4], 99) = 3.97; ([5, 1, 3], 50) = 3; ([2], 99) = 2.
        assert!((percentile(&[1.0, 2.0, 3.0, 4.0], 99.0) - 3.97).abs() < 1e-12);
        assert_eq!(percentile(&[5.0, 1.0, 3.0], 50.0), 3.0);
        assert_eq!(percentile(&[2.0], 99.0), 2.0);
        assert_eq!(percentile(&[], 99.0), 0.0);
        // 101 values 0..=100: the 99th percentile is exactly 99.
        let v: Vec<f64> = (0..=100).rev().map(f64::from).collect();
        assert_eq!(percentile(&v, 99.0), 99.0);
    }

    #[test]
    fn rigid_motion_has_zero_strain() {
        let (p, t) = grid(6);
        let (p, t) = split(&p, &t);
        let frames: Vec<Vec<V3>> = (0..8)
            .map(|k| {
                let q = Quat::from_axis_angle(&V3::y_axis(), 0.4 * k as f64)
                    * Quat::from_axis_angle(&V3::x_axis(), -0.3 * k as f64);
                let d = V3::new(0.5 * k as f64, -2.0, 0.1 * k as f64);
                p.iter().map(|v| q * v + d).collect()
            })
            .collect();
        let s = sequence_strain(&frames, &t, WELD_TOL).unwrap().unwrap();
        assert_eq!(s.per_frame.len(), 8);
        assert!(s.max <= 1e-12 && s.mean <= 1e-12, "{s:?}");
        assert_eq!(s.per_frame[0], 0.0);
    }

    #[test]
    fn uniform_stretch_strains_every_edge_by_half() {
        let (p, t) = grid(5);
        let edges = welded_edges(&p, &t).unwrap();
        let scaled: Vec<V3> = p.iter().map(|v| v * 1.5 + V3::new(1.0, 2.0, 3.0)).collect();
        let s = edge_strain(&edge_lengths(&scaled, &edges), &edge_lengths(&p, &edges));
        assert_eq!(s.len(), edges.len());
        assert!(s.iter().all(|x| (x - 0.5).abs() < 1e-12), "{s:?}");
        let frames = vec![p.clone(), scaled.clone(), p.clone()];
        let sum = sequence_strain(&frames, &t, WELD_TOL).unwrap().unwrap();
        assert!((sum.per_frame[1] - 0.5).abs() < 1e-12);
        assert!((sum.max - 0.5).abs() < 1e-12 && sum.worst_frame == 1);
        assert!((sum.mean - 0.5 / 3.0).abs() < 1e-12);
        // A squash by 0.5 is strain 0.5 too (absolute value).
        let squashed: Vec<V3> = p.iter().map(|v| v * 0.5).collect();
        let per = strain_p99_per_frame(&[p.clone(), squashed], &edges).unwrap();
        assert!((per[1] - 0.5).abs() < 1e-12);
        // Too few vertices or non-finite ones are errors.
        assert!(strain_p99_per_frame(&[p.clone(), p[..3].to_vec()], &edges).is_err());
        let mut bad = p.clone();
        bad[0].x = f64::NAN;
        assert!(strain_p99_per_frame(&[p, bad], &edges).is_err());
    }

    fn animation(frames: Vec<Vec<V3>>, triangles: Vec<[u32; 3]>) -> Animation {
        Animation {
            rig: Rig {
                mesh: Mesh {
                    positions: frames.first().cloned().unwrap_or_default(),
                    triangles,
                    ..Default::default()
                },
                ..Default::default()
            },
            fps: 24.0,
            vertices: frames,
            ..Default::default()
        }
    }

    #[test]
    fn node_adapter_cooks() {
        use t4d_runtime::{ParamMap, Value};
        let (p, t) = grid(3);
        let (p, t) = split(&p, &t);
        let frames: Vec<Vec<V3>> = (0..4)
            .map(|k| p.iter().map(|v| v * (1.0 + 0.1 * k as f64)).collect())
            .collect();
        let anim = animation(frames, t.clone());
        let m = distortion_metrics(&anim, WELD_TOL).unwrap();
        assert!((m.values["strain_p99_max"] - 0.3).abs() < 1e-12, "{m:?}");
        assert_eq!(m.values["strain_p99_worst_frame"], 3.0);
        assert!((m.values["strain_p99_mean"] - 0.15).abs() < 1e-12);
        assert_eq!(m.values["strain_edges"], (9 + 12 + 12) as f64);
        assert_eq!(m.series["strain_p99"].len(), 4);

        let cook = |anim: Animation| {
            let ctx = CookCtx::standalone("dist", ParamMap::new());
            let mut inputs = std::collections::BTreeMap::new();
            inputs.insert("animation".to_string(), Value::encode(anim).unwrap().0);
            Distortion.cook(&ctx, &Inputs::from_values(inputs))
        };
        assert!(cook(anim).is_ok());
        assert_eq!(Distortion.info().type_name, "Distortion");
        // No triangles: an error naming the input (the caller names the node, once).
        let e = cook(animation(vec![p.clone(); 2], vec![]))
            .err()
            .unwrap()
            .to_string();
        assert!(
            !e.contains("node `") && e.contains("animation") && e.contains("no edges"),
            "{e}"
        );
        assert!(cook(animation(vec![], t)).is_err());
        let mut uneven = vec![p.clone(); 2];
        uneven[1].pop();
        assert!(cook(animation(uneven, vec![[0, 1, 2]])).is_err());
    }
}

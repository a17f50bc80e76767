//! Small geometry helpers shared by many nodes: bounding boxes, welding, normals, components, Kabsch.

use std::collections::HashMap;

use nalgebra::{Matrix3, Translation3, UnitQuaternion, SVD};

use crate::types::{Iso3, Mesh, V3};

/// Length of the axis-aligned bounding-box diagonal (0 for no points).
pub fn bbox_diagonal(points: &[V3]) -> f64 {
    match bbox(points) {
        Some((lo, hi)) => (hi - lo).norm(),
        None => 0.0,
    }
}

/// Axis-aligned bounding box of finite points.
pub fn bbox(points: &[V3]) -> Option<(V3, V3)> {
    let mut it = points.iter().filter(|p| p.iter().all(|c| c.is_finite()));
    let first = *it.next()?;
    Some(it.fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p))))
}

/// Weld vertices at (nearly) the same position. Returns the welded mesh and, for each original vertex, its
/// welded index. glTF stores split vertices (per-face normals/UVs); weld before building any mesh graph.
/// Positions are quantised to `tol` (relative to the bbox diagonal when `relative`), and triangles that become
/// degenerate are dropped.
pub fn weld(mesh: &Mesh, tol: f64) -> (Mesh, Vec<u32>) {
    let diag = bbox_diagonal(&mesh.positions).max(f64::MIN_POSITIVE);
    let q = (tol * diag).max(1e-12);
    let mut map: HashMap<(i64, i64, i64), u32> = HashMap::new();
    let mut remap = Vec::with_capacity(mesh.positions.len());
    let mut positions = Vec::new();
    for p in &mesh.positions {
        let key = (
            (p.x / q).round() as i64,
            (p.y / q).round() as i64,
            (p.z / q).round() as i64,
        );
        let idx = *map.entry(key).or_insert_with(|| {
            positions.push(*p);
            (positions.len() - 1) as u32
        });
        remap.push(idx);
    }
    let triangles = mesh
        .triangles
        .iter()
        .map(|t| {
            [
                remap[t[0] as usize],
                remap[t[1] as usize],
                remap[t[2] as usize],
            ]
        })
        .filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
        .collect();
    let mut out = Mesh {
        positions,
        triangles,
        normals: vec![],
        pixel: vec![],
    };
    out.normals = vertex_normals(&out);
    (out, remap)
}

/// Area-weighted vertex normals (zero vector for isolated vertices).
pub fn vertex_normals(mesh: &Mesh) -> Vec<V3> {
    let mut n = vec![V3::zeros(); mesh.positions.len()];
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
        let f = (b - a).cross(&(c - a));
        for &i in t {
            n[i as usize] += f;
        }
    }
    for v in &mut n {
        let l = v.norm();
        if l > 0.0 {
            *v /= l;
        }
    }
    n
}

/// Connected components of a mesh's vertices through its triangles: (component id per vertex, count).
pub fn components(n_vertices: usize, triangles: &[[u32; 3]]) -> (Vec<u32>, usize) {
    let mut parent: Vec<u32> = (0..n_vertices as u32).collect();
    fn find(p: &mut [u32], mut x: u32) -> u32 {
        while p[x as usize] != x {
            p[x as usize] = p[p[x as usize] as usize];
            x = p[x as usize];
        }
        x
    }
    for t in triangles {
        for k in 0..3 {
            let (a, b) = (find(&mut parent, t[k]), find(&mut parent, t[(k + 1) % 3]));
            if a != b {
                parent[a as usize] = b;
            }
        }
    }
    let mut ids = HashMap::new();
    let comp = (0..n_vertices as u32)
        .map(|v| {
            let r = find(&mut parent, v);
            let n = ids.len() as u32;
            *ids.entry(r).or_insert(n)
        })
        .collect();
    (comp, ids.len())
}

/// Weighted Kabsch: the rigid transform `T` minimising Σ w_i ‖T(src_i) − dst_i‖². Returns identity when the
/// total weight is zero. Handles reflections (det = −1) by flipping the smallest singular direction.
pub fn kabsch(src: &[V3], dst: &[V3], weights: Option<&[f64]>) -> Iso3 {
    let w = |i: usize| weights.map_or(1.0, |w| w[i]);
    let n = src.len().min(dst.len());
    let total: f64 = (0..n).map(w).sum();
    if total <= 0.0 || n == 0 {
        return Iso3::identity();
    }
    let cs = (0..n).map(|i| src[i] * w(i)).sum::<V3>() / total;
    let cd = (0..n).map(|i| dst[i] * w(i)).sum::<V3>() / total;
    let mut h = Matrix3::zeros();
    for i in 0..n {
        h += w(i) * (src[i] - cs) * (dst[i] - cd).transpose();
    }
    let r = rotation_from_covariance(&h);
    let t = cd - r * cs;
    Iso3::from_parts(Translation3::from(t), UnitQuaternion::from_matrix(&r))
}

/// The rotation R maximising tr(R H) for a covariance H = Σ (s − s̄)(d − d̄)ᵀ, i.e. R = V diag(1,1,det) Uᵀ.
pub fn rotation_from_covariance(h: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = SVD::new(*h, true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Matrix3::identity();
    };
    let v = vt.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let d = if d == 0.0 { 1.0 } else { d };
    v * Matrix3::from_diagonal(&V3::new(1.0, 1.0, d)) * u.transpose()
}

/// Root-mean-square distance between corresponding points.
pub fn rms(a: &[V3], b: &[V3]) -> f64 {
    let n = a.len().min(b.len());
    if n == 0 {
        return 0.0;
    }
    ((0..n).map(|i| (a[i] - b[i]).norm_squared()).sum::<f64>() / n as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn kabsch_recovers_known_rotation() {
        let src: Vec<V3> = (0..20)
            .map(|i| V3::new((i as f64).sin(), (i as f64 * 0.7).cos(), i as f64 * 0.1))
            .collect();
        let truth = Iso3::new(Vector3::new(0.3, -1.0, 2.0), Vector3::new(0.4, -0.2, 1.1));
        let dst: Vec<V3> = src
            .iter()
            .map(|p| truth * nalgebra::Point3::from(*p))
            .map(|p| p.coords)
            .collect();
        let est = kabsch(&src, &dst, None);
        assert!((est.rotation.angle_to(&truth.rotation)) < 1e-9);
        assert!((est.translation.vector - truth.translation.vector).norm() < 1e-9);
    }

    #[test]
    fn weld_merges_split_vertices() {
        let m = Mesh {
            positions: vec![
                V3::zeros(),
                V3::x(),
                V3::y(),
                V3::x(),
                V3::y(),
                V3::new(1.0, 1.0, 0.0),
            ],
            triangles: vec![[0, 1, 2], [3, 5, 4]],
            ..Default::default()
        };
        let (w, remap) = weld(&m, 1e-6);
        assert_eq!(w.positions.len(), 4);
        assert_eq!(remap[3], remap[1]);
        assert_eq!(components(w.positions.len(), &w.triangles).1, 1);
    }
}

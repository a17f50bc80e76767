//! Synthetic test shapes for NICP: a bumpy open "vase" mesh, point clouds of its deformations with exact normals,
//! and a smooth articulated bend. Used by the unit tests and by `t4d-graph bench nicp`.

use nalgebra::Rotation3;

use crate::types::{Mesh, PointCloud, PointClouds, V3};

/// The test shape: an open "vase" along +y from `base` (length `len`, mean radius `r`) with an elliptic,
/// bumpy cross-section whose size varies with height, so that it has no continuous symmetry (a plain cylinder
/// would let rotations about and sliding along its axis go unobserved).
fn surf(r: f64, len: f64, base: V3, th: f64, y: f64) -> V3 {
    let s = y / len;
    let rad = r
        * (1.0 + 0.35 * s + 0.15 * (std::f64::consts::TAU * s).sin())
        * (1.0 + 0.1 * (3.0 * th).cos());
    base + V3::new(rad * th.cos(), y, 0.65 * rad * th.sin())
}

/// The shape as a mesh of `nth × ny` vertices, open ends.
pub fn tube(r: f64, len: f64, nth: usize, ny: usize, base: V3) -> Mesh {
    let mut m = Mesh::default();
    for j in 0..ny {
        for i in 0..nth {
            let th = std::f64::consts::TAU * i as f64 / nth as f64;
            let y = len * j as f64 / (ny - 1) as f64;
            m.positions.push(surf(r, len, base, th, y));
        }
    }
    for j in 0..ny - 1 {
        for i in 0..nth {
            let a = (j * nth + i) as u32;
            let b = (j * nth + (i + 1) % nth) as u32;
            let c = a + nth as u32;
            let d = b + nth as u32;
            m.triangles.push([a, b, d]);
            m.triangles.push([a, d, c]);
        }
    }
    m
}

/// Points and outward normals of the deformed shape, sampled on a grid offset from the mesh's.
pub fn tube_cloud(
    r: f64,
    len: f64,
    nth: usize,
    ny: usize,
    base: V3,
    f: &dyn Fn(&V3) -> V3,
    keep: &dyn Fn(&V3, &V3) -> bool,
) -> PointCloud {
    let mut c = PointCloud::default();
    let e = 1e-5;
    for j in 0..ny {
        for i in 0..nth {
            let th = std::f64::consts::TAU * (i as f64 + 0.37) / nth as f64;
            let y = len * (j as f64 + 0.41) / ny as f64;
            let at = |th: f64, y: f64| f(&surf(r, len, base, th, y));
            let n = (at(th + e, y) - at(th - e, y)).cross(&(at(th, y + e) - at(th, y - e)));
            let mut n = n.normalize();
            let p0 = surf(r, len, base, th, y);
            let out = V3::new(th.cos(), 0.0, th.sin());
            if n.dot(&(f(&(p0 + e * out)) - f(&p0))) < 0.0 {
                n = -n;
            }
            let p = f(&p0);
            if keep(&p, &n) {
                c.points.push(p);
                c.normals.push(n);
            }
        }
    }
    c
}

/// A smooth articulated bend of the shape (axis x = z = 0 from y = 0 to `len`) in the x–y plane: the upper part
/// turns by `phi` about a joint at mid-height, the rotation blending smoothly (C¹) over 60 % of the length.
pub fn bend(phi: f64, len: f64) -> impl Fn(&V3) -> V3 {
    move |p: &V3| {
        let (y0, w) = (0.5 * len, 0.3 * len);
        let t = ((p.y - (y0 - w)) / (2.0 * w)).clamp(0.0, 1.0);
        let th = phi * t * t * (3.0 - 2.0 * t);
        let c = V3::new(0.0, y0, 0.0);
        Rotation3::new(V3::z() * th).into_inner() * (p - c) + c
    }
}

/// The benchmark sequence of `t4d-graph bench nicp`: a 12 100-vertex vase (radius 0.15, length 1.2; about 300
/// graph nodes at σ 0.05) bending by up to 60° while twisting by up to 0.3 rad over `frames` frames, each frame a
/// 21 000-point cloud with normals.
pub fn bench_sequence(frames: usize) -> (Mesh, PointClouds) {
    let (r, len) = (0.15, 1.2);
    let mesh = tube(r, len, 100, 121, V3::zeros());
    let total = 60f64.to_radians();
    let n = frames.max(2);
    let clouds = PointClouds {
        frames: (0..n)
            .map(|t| {
                let a = t as f64 / (n - 1) as f64;
                let b = bend(total * a, len);
                let tw = 0.3 * a;
                let f = move |p: &V3| {
                    // A twist about the axis growing with height, then the bend.
                    let th = tw * p.y / len;
                    let (s, c) = th.sin_cos();
                    b(&V3::new(c * p.x - s * p.z, p.y, s * p.x + c * p.z))
                };
                tube_cloud(r, len, 150, 140, V3::zeros(), &f, &|_, _| true)
            })
            .collect(),
        fps: 30.0,
        camera: None,
    };
    (mesh, clouds)
}

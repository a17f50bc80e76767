use crate::types::{Mesh, V3};
use std::collections::HashMap;

/// A closed mesh of the boundary faces of the voxels (cell size `h`, over [lo, hi]) where `inside` holds.
pub fn voxel_mesh(lo: V3, hi: V3, h: f64, inside: impl Fn(&V3) -> bool) -> Mesh {
    let dims = [0, 1, 2].map(|a| ((hi[a] - lo[a]) / h).ceil() as i64);
    let filled = |i: i64, j: i64, k: i64| {
        i >= 0
            && j >= 0
            && k >= 0
            && i < dims[0]
            && j < dims[1]
            && k < dims[2]
            && inside(&(lo + V3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * h))
    };
    let mut verts: HashMap<(i64, i64, i64), u32> = HashMap::new();
    let mut m = Mesh::default();
    let mut vid = |p: (i64, i64, i64), m: &mut Mesh| {
        *verts.entry(p).or_insert_with(|| {
            m.positions
                .push(lo + V3::new(p.0 as f64, p.1 as f64, p.2 as f64) * h);
            (m.positions.len() - 1) as u32
        })
    };
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                if !filled(i, j, k) {
                    continue;
                }
                for a in 0..3 {
                    for sgn in [-1i64, 1] {
                        let mut n = [i, j, k];
                        n[a] += sgn;
                        if filled(n[0], n[1], n[2]) {
                            continue;
                        }
                        let (b, c) = ((a + 1) % 3, (a + 2) % 3);
                        let corner = |db: i64, dc: i64| {
                            let mut q = [i, j, k];
                            if sgn == 1 {
                                q[a] += 1;
                            }
                            q[b] += db;
                            q[c] += dc;
                            (q[0], q[1], q[2])
                        };
                        let qs = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)];
                        let ids = qs.map(|q| vid(q, &mut m));
                        if sgn == 1 {
                            m.triangles.push([ids[0], ids[1], ids[2]]);
                            m.triangles.push([ids[0], ids[2], ids[3]]);
                        } else {
                            m.triangles.push([ids[0], ids[2], ids[1]]);
                            m.triangles.push([ids[0], ids[3], ids[2]]);
                        }
                    }
                }
            }
        }
    }
    m
}

/// A capsule-like cylinder along x from 0 to `len`, radius `r`.
pub fn cylinder(len: f64, r: f64, h: f64) -> Mesh {
    voxel_mesh(
        V3::new(-0.01, -r - h, -r - h),
        V3::new(len + 0.01, r + h, r + h),
        h,
        |p| p.x > 0.0 && p.x < len && p.y * p.y + p.z * p.z < r * r,
    )
}

pub fn in_box(p: &V3, lo: [f64; 3], hi: [f64; 3]) -> bool {
    (0..3).all(|a| p[a] > lo[a] && p[a] < hi[a])
}

/// A four-legged toy: body, four legs, neck and head, optionally without the head.
pub fn quadruped(with_head: bool) -> Mesh {
    voxel_mesh(
        V3::new(-0.7, -0.05, -0.3),
        V3::new(0.9, 1.0, 0.3),
        0.02,
        |p| {
            in_box(p, [-0.5, 0.4, -0.15], [0.5, 0.6, 0.15])
                || [(-0.4, -0.1), (-0.4, 0.1), (0.4, -0.1), (0.4, 0.1)]
                    .iter()
                    .any(|&(x, z)| in_box(p, [x - 0.05, 0.0, z - 0.05], [x + 0.05, 0.45, z + 0.05]))
                || (with_head && in_box(p, [0.45, 0.45, -0.06], [0.75, 0.85, 0.06]))
        },
    )
}

//! Signed distance field of a triangle mesh on a uniform grid (Pinocchio's `constructDistanceField`, with a
//! uniform grid instead of an adaptive octree).
//!
//! Inside/outside comes from ray parity along the three grid axes (a majority vote over the axes whose ray
//! crossed the surface an even number of times, so small holes only spoil the lines through them). A mesh of
//! several connected components (a character built of separate pieces) is the *union* of their interiors:
//! parity is kept per component, a point is inside when it is inside any of them, a component with an odd
//! crossing count spoils only its own stretch of the line, and triangles that lie inside another piece (both
//! sides inside the union) are left out of the distances, so the depth is that of the union's surface. The
//! magnitude is the exact point–triangle distance, computed for every grid point within 1.5 cells of a
//! triangle, then propagated into the interior by closest-triangle transport in order of increasing distance
//! (each interior point takes the best of its neighbours' closest triangles). Outside points beyond the band
//! are only "outside" (−2 cells): nothing needs more.
//!
//! Convention: [`DistanceField::depth`] is **positive inside**, negative outside.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::error::{EmbedError, MeshProblem};
use crate::types::V3;

#[derive(PartialEq)]
struct Entry(f64, usize);
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Entry {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0)
    }
}

/// A signed distance field on a uniform grid.
#[derive(Clone, Debug)]
pub struct DistanceField {
    pub origin: V3,
    /// Grid spacing.
    pub h: f64,
    pub dims: [usize; 3],
    /// Per grid point (x fastest): distance to the surface, positive inside.
    pub depth: Vec<f64>,
    /// Connected pieces of the mesh (the interior is their union).
    pub pieces: usize,
}

/// Closest point on triangle (a, b, c) to p (Ericson, Real-Time Collision Detection §5.1.5).
pub fn closest_point_triangle(p: &V3, a: &V3, b: &V3, c: &V3) -> V3 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return a + ab * v;
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return a + ac * w;
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return b + (c - b) * w;
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    a + ab * v + ac * w
}

/// Closest point on segment a→b to p, and its parameter in [0, 1].
pub fn closest_point_segment(p: &V3, a: &V3, b: &V3) -> (V3, f64) {
    let d = b - a;
    let l2 = d.norm_squared();
    if l2 <= 0.0 {
        return (*a, 0.0);
    }
    let t = ((p - a).dot(&d) / l2).clamp(0.0, 1.0);
    (a + d * t, t)
}

impl DistanceField {
    /// Build the field of a mesh with `res` cells along its longest bounding-box side.
    pub fn build(positions: &[V3], triangles: &[[u32; 3]], res: usize) -> Result<Self, EmbedError> {
        let (lo, hi) =
            crate::geom::bbox(positions).ok_or(EmbedError::Field(MeshProblem::NoFiniteVertices))?;
        if triangles.is_empty() {
            return Err(EmbedError::Field(MeshProblem::NoTriangles));
        }
        let n = positions.len();
        if triangles.iter().any(|t| t.iter().any(|&i| i as usize >= n)) {
            return Err(EmbedError::Field(MeshProblem::MissingVertex));
        }
        let side = (hi - lo).max();
        if side <= 0.0 || !side.is_finite() {
            return Err(EmbedError::Field(MeshProblem::ZeroExtent));
        }
        let res = res.max(8);
        let t0 = std::time::Instant::now();
        let h = side / res as f64;
        // A tiny irrational offset keeps grid lines off vertices and edges (ray parity degeneracies).
        let origin = lo - V3::new(2.0173, 2.0319, 2.0241) * h;
        let ext = hi - origin;
        let dims = [0, 1, 2].map(|a| (ext[a] / h).ceil() as usize + 3);
        let grid = Grid { origin, h, dims };
        let tris: Vec<[V3; 3]> = triangles
            .iter()
            .map(|t| t.map(|i| positions[i as usize]))
            .collect();
        let (vcomp, ncomp) = crate::geom::components(n, triangles);
        let tcomp: Vec<u32> = triangles.iter().map(|t| vcomp[t[0] as usize]).collect();

        let inside = inside_by_parity(&grid, &tris, &tcomp, ncomp);
        let internal = internal_triangles(&grid, &tris, ncomp, &inside);
        let (mut best, mut closest) = narrow_band(&grid, &tris, &internal);
        log::debug!(
            "distance field: band at {:.3} s",
            t0.elapsed().as_secs_f64()
        );
        propagate_inward(&grid, &tris, &inside, &mut best, &mut closest);
        let depth = signed_depth(&grid, &inside, &best);
        log::debug!(
            "distance field: distances at {:.3} s",
            t0.elapsed().as_secs_f64()
        );
        Ok(DistanceField {
            origin,
            h,
            dims,
            depth,
            pieces: ncomp,
        })
    }

    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    #[inline]
    pub fn point(&self, i: usize, j: usize, k: usize) -> V3 {
        self.origin + V3::new(i as f64, j as f64, k as f64) * self.h
    }

    /// Trilinear depth at p (positive inside); beyond the grid, the border value minus the distance to it.
    pub fn eval(&self, p: &V3) -> f64 {
        let u = (p - self.origin) / self.h;
        let mut base = [0usize; 3];
        let mut f = [0.0; 3];
        let mut outside = 0.0;
        for a in 0..3 {
            let max = (self.dims[a] - 1) as f64;
            let c = if u[a].is_finite() { u[a] } else { 0.0 };
            let cl = c.clamp(0.0, max);
            outside += (c - cl) * (c - cl);
            let b = cl.floor().min(max - 1.0);
            base[a] = b as usize;
            f[a] = cl - b;
        }
        let mut v = 0.0;
        for corner in 0..8 {
            let (dx, dy, dz) = (corner & 1, (corner >> 1) & 1, (corner >> 2) & 1);
            let w = (if dx == 1 { f[0] } else { 1.0 - f[0] })
                * (if dy == 1 { f[1] } else { 1.0 - f[1] })
                * (if dz == 1 { f[2] } else { 1.0 - f[2] });
            v += w * self.depth[self.index(base[0] + dx, base[1] + dy, base[2] + dz)];
        }
        v - outside.sqrt() * self.h
    }

    /// Whether every sample along a→b (spacing ≤ h/2) is at least `min_depth` inside.
    pub fn segment_inside(&self, a: &V3, b: &V3, min_depth: f64) -> bool {
        let n = (((b - a).norm() / (0.5 * self.h)).ceil() as usize).clamp(1, 1000);
        (0..=n).all(|k| self.eval(&(a + (b - a) * (k as f64 / n as f64))) >= min_depth)
    }
}

/// The grid of a field being built: grid point (i, j, k) is at `origin + (i, j, k) · h`, x fastest.
struct Grid {
    origin: V3,
    h: f64,
    dims: [usize; 3],
}

impl Grid {
    fn total(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }
}

/// Inside/outside by ray parity along each axis, majority of the consistent axes.
fn inside_by_parity(grid: &Grid, tris: &[[V3; 3]], tcomp: &[u32], ncomp: usize) -> Vec<bool> {
    let (dims, total) = (grid.dims, grid.total());
    let mut inside_votes = vec![0u8; total];
    let mut valid_votes = vec![0u8; total];
    for a in 0..3 {
        let mut lines = axis_crossings(grid, tris, tcomp, a);
        let (b, c) = ((a + 1) % 3, (a + 2) % 3);
        let nb = dims[b];
        let nc = dims[c];
        let mut odd = vec![false; ncomp];
        for jc in 0..nc {
            for jb in 0..nb {
                let xs = &mut lines[jb + jc * nb];
                let line = Line { a, jb, jc };
                vote_line(
                    grid,
                    line,
                    xs,
                    ncomp,
                    &mut odd,
                    &mut inside_votes,
                    &mut valid_votes,
                );
            }
        }
    }
    (0..total)
        .map(|i| valid_votes[i] > 0 && 2 * inside_votes[i] > valid_votes[i])
        .collect()
}

/// The crossings of the grid lines along axis `a` with the triangles: per line (index `jb + jc · nb` over the
/// other two axes b, c), the crossings' coordinates along `a` and their triangles' components.
fn axis_crossings(grid: &Grid, tris: &[[V3; 3]], tcomp: &[u32], a: usize) -> Vec<Vec<(f64, u32)>> {
    let (origin, h, dims) = (grid.origin, grid.h, grid.dims);
    let (b, c) = ((a + 1) % 3, (a + 2) % 3);
    let nb = dims[b];
    let nc = dims[c];
    let mut lines: Vec<Vec<(f64, u32)>> = vec![Vec::new(); nb * nc];
    for (t, &tc) in tris.iter().zip(tcomp) {
        let (mut bmin, mut bmax) = (f64::MAX, f64::MIN);
        let (mut cmin, mut cmax) = (f64::MAX, f64::MIN);
        for v in t {
            bmin = bmin.min(v[b]);
            bmax = bmax.max(v[b]);
            cmin = cmin.min(v[c]);
            cmax = cmax.max(v[c]);
        }
        let jb0 = ((bmin - origin[b]) / h).ceil().max(0.0) as usize;
        let jb1 = (((bmax - origin[b]) / h).floor() as usize).min(nb - 1);
        let jc0 = ((cmin - origin[c]) / h).ceil().max(0.0) as usize;
        let jc1 = (((cmax - origin[c]) / h).floor() as usize).min(nc - 1);
        for jc in jc0..=jc1 {
            let qc = origin[c] + jc as f64 * h;
            for jb in jb0..=jb1 {
                let qb = origin[b] + jb as f64 * h;
                // 2D barycentrics in the (b, c) plane.
                let (x0, y0) = (t[0][b], t[0][c]);
                let (x1, y1) = (t[1][b], t[1][c]);
                let (x2, y2) = (t[2][b], t[2][c]);
                let det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0);
                if det.abs() < 1e-300 {
                    continue;
                }
                let l1 = ((qb - x0) * (y2 - y0) - (x2 - x0) * (qc - y0)) / det;
                let l2 = ((x1 - x0) * (qc - y0) - (qb - x0) * (y1 - y0)) / det;
                let l0 = 1.0 - l1 - l2;
                if l0 < 0.0 || l1 < 0.0 || l2 < 0.0 {
                    continue;
                }
                let xa = l0 * t[0][a] + l1 * t[1][a] + l2 * t[2][a];
                lines[jb + jc * nb].push((xa, tc));
            }
        }
    }
    lines
}

/// A grid line along axis `a`, at (jb, jc) on the other two axes.
#[derive(Clone, Copy)]
struct Line {
    a: usize,
    jb: usize,
    jc: usize,
}

/// The votes of one grid line: its crossings `xs` sorted, then swept with per-component parity. `odd` is
/// all false on entry and on return (scratch of `ncomp` flags).
fn vote_line(
    grid: &Grid,
    line: Line,
    xs: &mut Vec<(f64, u32)>,
    ncomp: usize,
    odd: &mut [bool],
    inside_votes: &mut [u8],
    valid_votes: &mut [u8],
) {
    let (origin, h, dims) = (grid.origin, grid.h, grid.dims);
    let stride = [1, dims[0], dims[0] * dims[1]];
    let Line { a, jb, jc } = line;
    let (b, c) = ((a + 1) % 3, (a + 2) % 3);
    if ncomp == 1 && xs.len() % 2 == 1 {
        return; // the line went through a hole: no vote
    }
    xs.sort_by(|p, q| p.0.total_cmp(&q.0));
    // Components crossed an odd number of times (through a hole): their crossings are dropped
    // and the stretch between their first and last crossing gets no vote from this line.
    let mut spoilt: Vec<(f64, f64)> = Vec::new();
    if ncomp > 1 {
        for &(_, cc) in xs.iter() {
            odd[cc as usize] ^= true;
        }
        let mut bad: Vec<u32> = xs
            .iter()
            .filter(|&&(_, cc)| odd[cc as usize])
            .map(|&(_, cc)| cc)
            .collect();
        bad.sort_unstable();
        bad.dedup();
        for &cc in &bad {
            let (lo_x, hi_x) = xs
                .iter()
                .filter(|&&(_, c2)| c2 == cc)
                .fold((f64::MAX, f64::MIN), |(l, u), &(x, _)| (l.min(x), u.max(x)));
            spoilt.push((lo_x, hi_x));
        }
        for &(_, cc) in xs.iter() {
            odd[cc as usize] = false;
        }
        if !bad.is_empty() {
            xs.retain(|&(_, cc)| !bad.contains(&cc));
        }
    }
    // Sweep: per-component parity; inside while any component is entered an odd number of times.
    let mut k = 0;
    let mut open = 0usize;
    for ja in 0..dims[a] {
        let x = origin[a] + ja as f64 * h;
        while k < xs.len() && xs[k].0 < x {
            let cc = xs[k].1 as usize;
            odd[cc] ^= true;
            if odd[cc] {
                open += 1;
            } else {
                open -= 1;
            }
            k += 1;
        }
        if spoilt.iter().any(|&(l, u)| x >= l && x <= u) {
            continue;
        }
        let idx = ja * stride[a] + jb * stride[b] + jc * stride[c];
        valid_votes[idx] += 1;
        if open > 0 {
            inside_votes[idx] += 1;
        }
    }
    for &(_, cc) in xs.iter() {
        odd[cc as usize] = false;
    }
}

/// Several pieces: a triangle with the union's inside one cell away on both sides is inside another piece, not
/// on the union's surface.
fn internal_triangles(grid: &Grid, tris: &[[V3; 3]], ncomp: usize, inside: &[bool]) -> Vec<bool> {
    let (origin, h, dims) = (grid.origin, grid.h, grid.dims);
    let inside_at = |p: &V3| -> bool {
        let u = (p - origin) / h;
        let g = [0, 1, 2].map(|a| u[a].round());
        if (0..3).any(|a| !(g[a] >= 0.0 && g[a] < dims[a] as f64)) {
            return false;
        }
        inside[g[0] as usize + dims[0] * (g[1] as usize + dims[1] * g[2] as usize)]
    };
    tris.iter()
        .map(|t| {
            if ncomp == 1 {
                return false;
            }
            let nrm = (t[1] - t[0]).cross(&(t[2] - t[0]));
            let l = nrm.norm();
            if l <= 0.0 || !l.is_finite() {
                return false;
            }
            let c = (t[0] + t[1] + t[2]) / 3.0;
            let off = nrm * (h / l);
            inside_at(&(c + off)) && inside_at(&(c - off))
        })
        .collect()
}

/// Exact distances in a narrow band (every grid point within 1.5 h of a triangle's bounding box): per grid
/// point, the distance to its closest triangle and that triangle (`u32::MAX` outside the band).
fn narrow_band(grid: &Grid, tris: &[[V3; 3]], internal: &[bool]) -> (Vec<f64>, Vec<u32>) {
    let (origin, h, dims, total) = (grid.origin, grid.h, grid.dims, grid.total());
    let mut best = vec![f64::INFINITY; total];
    let mut closest = vec![u32::MAX; total];
    let pad = 1.5 * h;
    for (ti, t) in tris.iter().enumerate() {
        if internal[ti] {
            continue;
        }
        let tlo = t[0].inf(&t[1]).inf(&t[2]);
        let thi = t[0].sup(&t[1]).sup(&t[2]);
        let r: [(usize, usize); 3] = [0, 1, 2].map(|a| {
            let a0 = ((tlo[a] - pad - origin[a]) / h).ceil().max(0.0) as usize;
            let a1 = (((thi[a] + pad - origin[a]) / h).floor().max(0.0) as usize).min(dims[a] - 1);
            (a0, a1)
        });
        for l in r[2].0..=r[2].1 {
            for j in r[1].0..=r[1].1 {
                for i in r[0].0..=r[0].1 {
                    let p = origin + V3::new(i as f64, j as f64, l as f64) * h;
                    let q = closest_point_triangle(&p, &t[0], &t[1], &t[2]);
                    let d = (q - p).norm();
                    let id = i + dims[0] * (j + dims[1] * l);
                    if d < best[id] {
                        best[id] = d;
                        closest[id] = ti as u32;
                    }
                }
            }
        }
    }
    (best, closest)
}

/// Closest-triangle propagation into the interior in order of increasing distance: each interior point takes
/// the best of its neighbours' closest triangles.
fn propagate_inward(
    grid: &Grid,
    tris: &[[V3; 3]],
    inside: &[bool],
    best: &mut [f64],
    closest: &mut [u32],
) {
    let (origin, h, dims, total) = (grid.origin, grid.h, grid.dims, grid.total());
    let mut heap: BinaryHeap<Entry> = (0..total)
        .filter(|&id| closest[id] != u32::MAX)
        .map(|id| Entry(best[id], id))
        .collect();
    let mut done = vec![false; total];
    while let Some(Entry(d, id)) = heap.pop() {
        if done[id] || d > best[id] {
            continue;
        }
        done[id] = true;
        let t = &tris[closest[id] as usize];
        let (i, j, l) = (
            id % dims[0],
            (id / dims[0]) % dims[1],
            id / (dims[0] * dims[1]),
        );
        let mut visit = |ni: usize, nj: usize, nl: usize| {
            let nid = ni + dims[0] * (nj + dims[1] * nl);
            if done[nid] || !inside[nid] {
                return;
            }
            let p = origin + V3::new(ni as f64, nj as f64, nl as f64) * h;
            let q = closest_point_triangle(&p, &t[0], &t[1], &t[2]);
            let nd = (q - p).norm();
            if nd < best[nid] {
                best[nid] = nd;
                closest[nid] = closest[id];
                heap.push(Entry(nd, nid));
            }
        };
        if i > 0 {
            visit(i - 1, j, l);
        }
        if i + 1 < dims[0] {
            visit(i + 1, j, l);
        }
        if j > 0 {
            visit(i, j - 1, l);
        }
        if j + 1 < dims[1] {
            visit(i, j + 1, l);
        }
        if l > 0 {
            visit(i, j, l - 1);
        }
        if l + 1 < dims[2] {
            visit(i, j, l + 1);
        }
    }
}

/// The signed depth, positive inside: an inside point the propagation did not reach is one cell deep, an
/// outside point beyond the band −2 cells.
fn signed_depth(grid: &Grid, inside: &[bool], best: &[f64]) -> Vec<f64> {
    let h = grid.h;
    (0..grid.total())
        .map(|id| {
            if inside[id] {
                if best[id].is_finite() {
                    best[id]
                } else {
                    h
                }
            } else if best[id].is_finite() {
                -best[id]
            } else {
                -2.0 * h
            }
        })
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A closed axis-aligned box mesh.
    pub fn box_mesh(lo: V3, hi: V3) -> (Vec<V3>, Vec<[u32; 3]>) {
        let p: Vec<V3> = (0..8)
            .map(|i| {
                V3::new(
                    if i & 1 == 1 { hi.x } else { lo.x },
                    if i & 2 == 2 { hi.y } else { lo.y },
                    if i & 4 == 4 { hi.z } else { lo.z },
                )
            })
            .collect();
        let t = vec![
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ];
        (p, t)
    }

    fn join(parts: &[(Vec<V3>, Vec<[u32; 3]>)]) -> (Vec<V3>, Vec<[u32; 3]>) {
        let (mut p, mut t) = (Vec::new(), Vec::new());
        for (pp, tt) in parts {
            let off = p.len() as u32;
            p.extend(pp.iter().copied());
            t.extend(tt.iter().map(|x| x.map(|i| i + off)));
        }
        (p, t)
    }

    #[test]
    fn overlapping_pieces_are_their_union() {
        // Two boxes overlapping in x ∈ [0.8, 1.2]: the union is the box [0, 2] × [0, 0.5]², so depth at the
        // overlap's centre is that of the union (0.25), not the distance to the inner faces (0.2).
        let (p, t) = join(&[
            box_mesh(V3::zeros(), V3::new(1.2, 0.5, 0.5)),
            box_mesh(V3::new(0.8, 0.0, 0.0), V3::new(2.0, 0.5, 0.5)),
        ]);
        let df = DistanceField::build(&p, &t, 80).unwrap();
        let c = V3::new(1.0, 0.25, 0.25);
        assert!((df.eval(&c) - 0.25).abs() < 0.01, "{}", df.eval(&c));
        assert!((df.eval(&V3::new(1.9, 0.25, 0.25)) - 0.1).abs() < 0.01);
        assert!((df.eval(&V3::new(0.1, 0.25, 0.25)) - 0.1).abs() < 0.01);
        assert!(df.segment_inside(&V3::new(0.3, 0.25, 0.25), &V3::new(1.7, 0.25, 0.25), 0.2));
        assert!(df.eval(&V3::new(2.2, 0.25, 0.25)) < 0.0);
    }

    #[test]
    fn separate_pieces_are_each_inside() {
        let (p, t) = join(&[
            box_mesh(V3::zeros(), V3::new(1.0, 0.5, 0.5)),
            box_mesh(V3::new(1.2, 0.0, 0.0), V3::new(2.0, 0.5, 0.5)),
        ]);
        let df = DistanceField::build(&p, &t, 80).unwrap();
        assert!((df.eval(&V3::new(0.5, 0.25, 0.25)) - 0.25).abs() < 0.01);
        assert!((df.eval(&V3::new(1.6, 0.25, 0.25)) - 0.25).abs() < 0.01);
        assert!(df.eval(&V3::new(1.1, 0.25, 0.25)) < 0.0);
    }

    #[test]
    fn box_field_is_exact_inside() {
        let (p, t) = box_mesh(V3::zeros(), V3::new(1.0, 0.5, 0.5));
        let df = DistanceField::build(&p, &t, 40).unwrap();
        let c = V3::new(0.5, 0.25, 0.25);
        assert!((df.eval(&c) - 0.25).abs() < 0.01, "{}", df.eval(&c));
        let q = V3::new(0.1, 0.25, 0.25);
        assert!((df.eval(&q) - 0.1).abs() < 0.01);
        assert!(df.eval(&V3::new(1.2, 0.25, 0.25)) < 0.0);
        assert!(df.segment_inside(&V3::new(0.2, 0.25, 0.25), &c, 0.1));
        assert!(!df.segment_inside(&c, &V3::new(1.5, 0.25, 0.25), 0.0));
    }
}

//! # Bone heat skinning weights (Baran & Popović 2007 §4; Pinocchio `attachment.cpp`).
//!
//! For every bone j (rig joint j with parent p stands for the bone p→j, see [`Rig`]) solve
//! (−Δ + H) w_j = H p_j on the welded target, where Δ is the cotangent Laplacian, H_i = 1/d_i² with d_i the
//! distance from vertex i to its nearest *visible* bone (the segment from the vertex to the bone's closest
//! point stays inside the mesh, tested on a signed distance field; H_i = 0 when no bone is visible), and
//! p_ij = 1 when bone j is that nearest bone (ties share). Multiplying by the vertex areas A gives the
//! symmetric system (L_c + A H) w_j = A H p_j, factorised once (faer sparse Cholesky) and solved for all bones.
//! Weights are clipped to [0, 1], entries < 1e-8 dropped, the 4 largest kept and normalised. Cotangent
//! weights are clamped at 0 (obtuse triangles) so the matrix stays positive definite.
//!
//! The solve runs on the whole welded mesh: a character built of separate pieces gets each piece's weights
//! from its own heat (the Laplacian has no entries between pieces). A piece from which no bone is visible
//! uses its nearest bones instead; split (unwelded) vertices share their welded vertex's weights.

use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Side};
use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::embed::distance_field::{closest_point_segment, DistanceField};
use crate::embed::EmbedError;
use crate::types::{Mesh, Rig, SparseWeights, V3};

/// Bone-heat weights of a mesh (as given, possibly unwelded) for joints/parents (bone convention of [`Rig`]):
/// per vertex, ≤ 4 (rig joint, weight) pairs sorted by decreasing weight, summing to 1.
pub fn bone_heat_weights(
    mesh: &Mesh,
    joints: &[V3],
    parents: &[Option<u32>],
    grid_res: usize,
) -> Result<SparseWeights, EmbedError> {
    bone_heat_weights_with_prior(mesh, joints, parents, grid_res, None)
}

/// Per given vertex: how much (0–1) to trust other evidence of which rig joints move it, and those joints'
/// weights (the captured surface's, see [`crate::embed::captured_weights`]).
pub type WeightPrior = Vec<Option<(f64, Vec<(u32, f64)>)>>;

/// [`bone_heat_weights`], where a vertex with a prior `(a, w)` takes as its heat source p_i the blend
/// (1 − a)·(nearest visible bone) + a·w instead of the nearest visible bone alone; the diffusion
/// (−Δ + H) keeps the weights smooth across the blend. Weights of the root joint (no bone) are left out of w.
pub fn bone_heat_weights_with_prior(
    mesh: &Mesh,
    joints: &[V3],
    parents: &[Option<u32>],
    grid_res: usize,
    prior: Option<&WeightPrior>,
) -> Result<SparseWeights, EmbedError> {
    crate::embed::validate_mesh(mesh, "bone heat")?;
    check_joints(joints, parents)?;
    let nj = joints.len();
    let root = parents.iter().position(|p| p.is_none()).unwrap_or(0) as u32;
    // Bones: (rig joint j, head, tail).
    let bones: Vec<(u32, V3, V3)> = (0..nj)
        .filter_map(|j| parents[j].map(|p| (j as u32, joints[p as usize], joints[j])))
        .collect();
    if bones.is_empty() {
        return Ok(vec![vec![(root, 1.0)]; mesh.positions.len()]);
    }

    let (welded, remap) = crate::geom::weld(mesh, 1e-7);
    let (pos, tris) = (&welded.positions, &welded.triangles);
    let (lo, hi) = crate::geom::bbox(pos).ok_or(EmbedError::HeatNoFiniteVertices)?;
    let side = (hi - lo).max();
    if side <= 0.0 || tris.is_empty() {
        return Err(EmbedError::HeatDegenerate);
    }
    let s = 0.9 / side;
    let npos: Vec<V3> = pos.iter().map(|v| (v - lo) * s).collect();
    let nb: Vec<(V3, V3)> = bones
        .iter()
        .map(|(_, a, b)| ((a - lo) * s, (b - lo) * s))
        .collect();
    let df = DistanceField::build(&npos, tris, grid_res)?;
    let n = npos.len();

    let heat = nearest_visible_bones(&npos, &nb, &df);
    let (mut trip, diag, area) = cotangent_laplacian(&npos, tris);
    let hval = area_heat(&npos, tris, &nb, &heat, &area, df.h);
    for i in 0..n {
        // A tiny regulariser keeps isolated vertices (no Laplacian entries, no heat) solvable.
        trip.push(Triplet::new(i, i, diag[i] + hval[i] + 1e-12));
    }
    let a = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &trip)
        .map_err(|e| EmbedError::HeatSolve(format!("sparse matrix: {e:?}")))?;
    let llt = a
        .sp_cholesky(Side::Lower)
        .map_err(|e| EmbedError::HeatSolve(format!("Cholesky failed: {e:?}")))?;
    let welded_prior = welded_prior(prior, &bones, &remap, n, nj);
    let mut rhs = Mat::<f64>::zeros(n, nb.len());
    for i in 0..n {
        if hval[i] > 0.0 {
            let a = welded_prior[i].as_ref().map_or(0.0, |p| p.0);
            let share = (1.0 - a) * hval[i] / heat[i].1.len() as f64;
            for &b in &heat[i].1 {
                rhs[(i, b)] = share;
            }
            if let Some((a, cols)) = &welded_prior[i] {
                for &(c, x) in cols {
                    rhs[(i, c)] += a * hval[i] * x;
                }
            }
        }
    }
    llt.solve_in_place(rhs.as_mut());

    let main_w: Vec<Vec<(u32, f64)>> = (0..n)
        .map(|i| {
            let mut w: Vec<(u32, f64)> = (0..nb.len())
                .map(|b| (bones[b].0, rhs[(i, b)].clamp(0.0, 1.0)))
                .filter(|x| x.1 >= 1e-8 && x.1.is_finite())
                .collect();
            w.sort_by(|x, y| y.1.total_cmp(&x.1));
            w.truncate(4);
            let sum: f64 = w.iter().map(|x| x.1).sum();
            if sum <= 0.0 {
                return vec![(bones[heat[i].1[0]].0, 1.0)];
            }
            w.iter().map(|&(j, x)| (j, x / sum)).collect()
        })
        .collect();

    // Back to the given (possibly split) vertices.
    Ok(remap.iter().map(|&w| main_w[w as usize].clone()).collect())
}

/// Check the rig: at least one joint, one parent entry per joint, finite joints, parents in range.
fn check_joints(joints: &[V3], parents: &[Option<u32>]) -> Result<(), EmbedError> {
    let nj = joints.len();
    if nj == 0 || parents.len() != nj {
        return Err(EmbedError::HeatJoints {
            joints: nj,
            parents: parents.len(),
        });
    }
    if joints.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(EmbedError::HeatNonFinite);
    }
    if parents.iter().any(|p| p.is_some_and(|p| p as usize >= nj)) {
        return Err(EmbedError::HeatParentOutOfRange);
    }
    Ok(())
}

/// H and p of the module doc: per (normalised) vertex, H_i = 1/d_i² for the distance d_i to its nearest
/// visible bone and the bones at that distance (p_ij = 1); (0, the nearest bone) when no bone is visible.
fn nearest_visible_bones(
    npos: &[V3],
    nb: &[(V3, V3)],
    df: &DistanceField,
) -> Vec<(f64, Vec<usize>)> {
    let tol = df.h;
    npos.par_iter()
        .map(|v| {
            let mut d: Vec<(f64, usize, V3)> = nb
                .iter()
                .enumerate()
                .map(|(b, (a, c))| {
                    let (q, _) = closest_point_segment(v, a, c);
                    ((q - v).norm(), b, q)
                })
                .collect();
            d.sort_by(|x, y| x.0.total_cmp(&y.0));
            let visible = |q: &V3| df.segment_inside(&(v + (q - v) * 0.02), q, -tol);
            let mut best: Option<f64> = None;
            let mut on = Vec::new();
            for (dist, b, q) in &d {
                if let Some(m) = best {
                    if *dist > m * 1.0001 + 1e-12 {
                        break;
                    }
                }
                if visible(q) {
                    best.get_or_insert(*dist);
                    on.push(*b);
                }
            }
            match best {
                Some(m) => (1.0 / m.max(1e-3 * df.h).powi(2), on),
                None => (0.0, vec![d[0].1]),
            }
        })
        .collect()
}

/// The clamped cotangent Laplacian's off-diagonal triplets, its diagonal, and the vertex areas.
type Laplacian = (Vec<Triplet<usize, usize, f64>>, Vec<f64>, Vec<f64>);

/// L_c of the module doc, cotangent weights clamped at 0: its off-diagonal triplets, its diagonal, and the
/// vertex areas A (a third of the incident triangles' areas).
fn cotangent_laplacian(npos: &[V3], tris: &[[u32; 3]]) -> Laplacian {
    let n = npos.len();
    let mut area = vec![0.0; n];
    let mut trip: Vec<Triplet<usize, usize, f64>> = Vec::with_capacity(tris.len() * 12 + n);
    let mut diag = vec![0.0; n];
    for t in tris {
        let p = t.map(|i| npos[i as usize]);
        let a2 = (p[1] - p[0]).cross(&(p[2] - p[0])).norm();
        for k in 0..3 {
            area[t[k] as usize] += a2 / 6.0;
            let (i, j, o) = (t[(k + 1) % 3] as usize, t[(k + 2) % 3] as usize, k);
            let u = npos[i] - p[o];
            let w = npos[j] - p[o];
            let cr = u.cross(&w).norm();
            if cr <= 1e-300 {
                continue;
            }
            let cot = (u.dot(&w) / cr).max(0.0) * 0.5;
            if cot > 0.0 {
                trip.push(Triplet::new(i, j, -cot));
                trip.push(Triplet::new(j, i, -cot));
                diag[i] += cot;
                diag[j] += cot;
            }
        }
    }
    (trip, diag, area)
}

/// The diagonal A H of the system: A_i H_i, where a connected piece from which no bone is visible uses the
/// distance to its nearest bone instead.
fn area_heat(
    npos: &[V3],
    tris: &[[u32; 3]],
    nb: &[(V3, V3)],
    heat: &[(f64, Vec<usize>)],
    area: &[f64],
    h: f64,
) -> Vec<f64> {
    let n = npos.len();
    // Per connected piece: does any of its vertices see a bone?
    let (piece, pieces) = crate::geom::components(n, tris);
    let mut piece_visible = vec![false; pieces];
    for (i, h) in heat.iter().enumerate() {
        if h.0 > 0.0 {
            piece_visible[piece[i] as usize] = true;
        }
    }
    (0..n)
        .map(|i| {
            let a = area[i].max(1e-12);
            if piece_visible[piece[i] as usize] {
                a * heat[i].0
            } else {
                // Nothing visible from this piece (open or inside-out mesh): use the nearest bones.
                let v = &npos[i];
                let (a0, b0) = nb[heat[i].1[0]];
                let (q, _) = closest_point_segment(v, &a0, &b0);
                a / (q - v).norm().max(1e-3 * h).powi(2)
            }
        })
        .collect()
}

/// The prior of a welded vertex: (a, [(bone column, weight)]) with the weights normalised.
type Prior = Option<(f64, Vec<(usize, f64)>)>;

/// The prior per welded vertex (from its first given vertex), as (a ≤ 1, bone columns and normalised weights).
fn welded_prior(
    prior: Option<&WeightPrior>,
    bones: &[(u32, V3, V3)],
    remap: &[u32],
    n: usize,
    nj: usize,
) -> Vec<Prior> {
    let mut welded_prior: Vec<Prior> = vec![None; n];
    if let Some(pr) = prior {
        let mut column = vec![usize::MAX; nj];
        for (b, bone) in bones.iter().enumerate() {
            column[bone.0 as usize] = b;
        }
        for (g, &w) in remap.iter().enumerate() {
            let w = w as usize;
            if welded_prior[w].is_some() {
                continue;
            }
            if let Some(Some((a, pw))) = pr.get(g) {
                let cols: Vec<(usize, f64)> = pw
                    .iter()
                    .filter_map(|&(j, x)| {
                        let c = *column.get(j as usize)?;
                        (c != usize::MAX && x > 0.0).then_some((c, x))
                    })
                    .collect();
                let sum: f64 = cols.iter().map(|c| c.1).sum();
                if sum > 0.0 && a.is_finite() && *a > 0.0 {
                    let cols = cols.into_iter().map(|(c, x)| (c, x / sum)).collect();
                    welded_prior[w] = Some((a.min(1.0), cols));
                }
            }
        }
    }
    welded_prior
}

t4d_runtime::params! {
    /// Parameters of [`BoneHeat`].
    pub struct BoneHeatParams {
        grid_res: usize = 128, "distance-field cells along the longest side (visibility test)", range(16.0, 512.0);
    }
}

/// Recomputes a rig's skinning weights by bone heat.
pub struct BoneHeat;

impl Node for BoneHeat {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "BoneHeat",
            2,
            "Embedding",
            "Bone-heat skinning weights (Pinocchio) for a rig's mesh and joints.",
        )
        .input("rig", PortType::Rig, "rig whose weights are recomputed")
        .output("rig", PortType::Rig, "the rig with bone-heat weights")
        .params::<BoneHeatParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: BoneHeatParams = ctx.params()?;
        let rig = inputs.get::<Rig>("rig")?;
        let weights = bone_heat_weights(&rig.mesh, &rig.joints, &rig.parents, p.grid_res)
            .map_err(|e| NodeError::invalid(e.to_string()))?;
        let mut out = (*rig).clone();
        out.weights = weights;
        Outputs::new().with("rig", out)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(BoneHeat);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::embed::test_meshes::cylinder;

    /// A unit cylinder along x with a two-bone chain on its axis (joints at x = 0, 0.5, 1).
    fn two_bone_cylinder() -> (Mesh, Vec<V3>, Vec<Option<u32>>) {
        let joints = vec![
            V3::new(0.0, 0.0, 0.0),
            V3::new(0.5, 0.0, 0.0),
            V3::new(1.0, 0.0, 0.0),
        ];
        (
            cylinder(1.0, 0.1, 0.025),
            joints,
            vec![None, Some(0), Some(1)],
        )
    }

    #[test]
    fn weights_follow_bones_on_a_cylinder() {
        let (mesh, joints, parents) = two_bone_cylinder();
        let t = std::time::Instant::now();
        let w = bone_heat_weights(&mesh, &joints, &parents, 64).unwrap();
        eprintln!(
            "bone heat on {} vertices: {:?}",
            mesh.positions.len(),
            t.elapsed()
        );
        assert_eq!(w.len(), mesh.positions.len());
        let weight =
            |ws: &Vec<(u32, f64)>, j: u32| ws.iter().find(|x| x.0 == j).map_or(0.0, |x| x.1);
        let mut prev_mid = None;
        for (v, ws) in w.iter().enumerate() {
            assert!(!ws.is_empty() && ws.len() <= 4);
            assert!(ws.iter().all(|x| x.1 >= 0.0 && x.0 != 0));
            assert!((ws.iter().map(|x| x.1).sum::<f64>() - 1.0).abs() < 1e-9);
            let x = mesh.positions[v].x;
            if (x - 0.25).abs() < 0.03 {
                assert!(weight(ws, 1) > 0.9, "x {x}: {ws:?}");
            }
            if (x - 0.75).abs() < 0.03 {
                assert!(weight(ws, 2) > 0.9, "x {x}: {ws:?}");
            }
            if (x - 0.5).abs() < 0.013 {
                let w1 = weight(ws, 1);
                assert!(
                    w1 > 0.2 && w1 < 0.8,
                    "x {x}: not blended across the joint: {ws:?}"
                );
                prev_mid = Some(w1);
            }
        }
        assert!(prev_mid.is_some());
        // Smooth: the weight of bone 1 decreases monotonically (up to noise) along the axis near the joint.
        let mut prof: Vec<(f64, f64)> = mesh
            .positions
            .iter()
            .zip(&w)
            .filter(|(p, _)| (p.x - 0.5).abs() < 0.2)
            .map(|(p, ws)| (p.x, weight(ws, 1)))
            .collect();
        prof.sort_by(|a, b| a.0.total_cmp(&b.0));
        for k in 1..prof.len() {
            if prof[k].0 > prof[k - 1].0 + 1e-9 {
                assert!(
                    prof[k].1 <= prof[k - 1].1 + 0.1,
                    "{:?} → {:?}",
                    prof[k - 1],
                    prof[k]
                );
            }
        }
    }

    #[test]
    fn a_prior_moves_the_heat_source() {
        let (mesh, joints, parents) = two_bone_cylinder();
        let weight =
            |ws: &Vec<(u32, f64)>, j: u32| ws.iter().find(|x| x.0 == j).map_or(0.0, |x| x.1);
        // No prior anywhere: bone heat exactly.
        let none: WeightPrior = vec![None; mesh.positions.len()];
        assert_eq!(
            bone_heat_weights_with_prior(&mesh, &joints, &parents, 64, Some(&none)).unwrap(),
            bone_heat_weights(&mesh, &joints, &parents, 64).unwrap()
        );
        // A full prior of joint 2 everywhere: (L + H) w = H·1 has the solution w = 1.
        let all2: WeightPrior = vec![Some((1.0, vec![(2, 1.0)])); mesh.positions.len()];
        let w = bone_heat_weights_with_prior(&mesh, &joints, &parents, 64, Some(&all2)).unwrap();
        assert!(
            w.iter().all(|ws| weight(ws, 2) > 1.0 - 1e-6),
            "{:?}",
            &w[..3]
        );
        // A prior only on the first half (x < 0.5) says joint 2: the first half follows it, and the weights
        // stay smooth (no vertex jumps from bone 1 to bone 2 between neighbours far from the blend).
        let half: WeightPrior = mesh
            .positions
            .iter()
            .map(|p| (p.x < 0.4).then(|| (1.0, vec![(2, 1.0)])))
            .collect();
        let w = bone_heat_weights_with_prior(&mesh, &joints, &parents, 64, Some(&half)).unwrap();
        for (p, ws) in mesh.positions.iter().zip(&w) {
            if p.x < 0.25 {
                assert!(weight(ws, 2) > 0.9, "x {}: {ws:?}", p.x);
            }
        }
    }

    #[test]
    fn rejects_bad_input() {
        let mesh = cylinder(1.0, 0.1, 0.05);
        assert!(bone_heat_weights(&mesh, &[], &[], 32).is_err());
        assert!(bone_heat_weights(&mesh, &[V3::zeros()], &[Some(3)], 32).is_err());
        assert!(bone_heat_weights(&Mesh::default(), &[V3::zeros()], &[None], 32).is_err());
    }
}

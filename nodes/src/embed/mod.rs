//! # Embed: Pinocchio skeleton embedding (Baran & Popović 2007, "Automatic Rigging and Animation of 3D
//! Characters"), as used by Transfer4D §3.5 to put the source motion skeleton into the target character.
//!
//! 1. Weld the target by position, keep its largest connected component for the medial structure, normalise it
//!    so its largest side is 0.9 (undone at the end).
//! 2. A signed distance field ([`distance_field`]), medial samples where its gradients disagree, greedy sphere
//!    packing (≤ `max_spheres`), the sphere graph and all-pairs shortest paths ([`spheres`], paper §3.1).
//! 3. The source skeleton is oriented: `source_up` → `target_up`, then (`register`) turned about up by the yaw
//!    that fits its rest vertices (the captured surface) onto the target ([`register`]; with the capture's `camera`,
//!    each yaw start is also tried with the surface on the camera's side of the target); without rest vertices
//!    or a usable fit, `yaw_search` tries 0/90/180/270° about up and mirrored (8 variants) instead. It is
//!    scaled to the medial structure's extent, compressed (degree-2 joints removed) and embedded by A* with
//!    Pinocchio's penalties plus a bone-offset prior that ranks placements without spending the penalty
//!    budget ([`astar`], §3.2). Partial
//!    embedding (Transfer4D's fix): when no full match exists, the first compressed joint never matched is
//!    dropped with its subtree and the search repeats until it succeeds. The variant with the most embedded
//!    joints, then the lowest penalty, wins. With `fill_dropped` (default, Embed v14) and a registered
//!    orientation, the dropped joints are then put back ([`fill`]): parents first, at their parent's placed
//!    position plus their registered source bone, moved to the nearest free medial sample when that lands outside
//!    the target or in another limb. The search drops joints mostly because it runs out of expansions, not
//!    because the limb has no place (docs/quality.md, "Embed v14").
//! 4. Degree-2 joints are reinserted by arc length and the joints refined continuously ([`refine`], §3.3), each
//!    within `refine_radius` of where the search put it and with the bone-offset prior (Embed v16).
//! 5. Skinning weights by bone heat ([`crate::bone_heat`], §4).
//!
//! Penalty budget: Pinocchio keeps a branch while its total penalty is < 1, tuned for its ~13-joint
//! compressed human skeleton, designed for the mesh it was drawn for. Transfer4D skeletons have up to ~30 bones
//! and come from a partial view of another body, so by default (`budget` = 0) the budget is
//! 2 · max(1, (compressed joints − 1) / 12) (Embed v13; 1 · before, which left 3 of the stork's 10 joints out,
//! docs/quality.md); a single term above 1 still rejects a placement.

pub mod astar;
pub mod captured_weights;
pub mod distance_field;
pub mod error;
pub mod fill;
pub mod penalty;
pub mod refine;
pub mod register;
pub mod spheres;

use nalgebra::Unit;
use rayon::prelude::*;
use t4d_runtime::prelude::*;

use crate::types::{Camera, Mesh, MotionSkeleton, Rig, M3, V3};
use astar::{CompressedSkeleton, Problem};
use distance_field::DistanceField;
pub use error::{EmbedError, MeshProblem, SkeletonProblem};
use spheres::{ShortestPaths, Sphere};

/// The automatic penalty budget (`budget` = 0) is this × max(1, (compressed joints − 1) / 12).
pub const AUTO_BUDGET_SCALE: f64 = 2.0;

/// Below this fraction of captured points within the registration's cutoff of the target, `register` falls back
/// to the yaw search (every registration in the quality suite has ≥ 0.99).
const MIN_INLIERS: f64 = 0.5;

const AXES: &[&str] = &["+x", "-x", "+y", "-y", "+z", "-z"];
const PLACEMENTS: &[&str] = &["bbox", "registered"];

t4d_runtime::params! {
    /// Parameters of [`Embed`].
    pub struct EmbedParams {
        source_up: String = "+y".to_string(), "up axis of the source skeleton", choices(AXES);
        target_up: String = "+y".to_string(), "up axis of the target mesh", choices(AXES);
        yaw_search: bool = true, "also try the skeleton rotated 0/90/180/270° about up and mirrored; keep the best (unused when `register` succeeds)";
        register: bool = true, "orient the skeleton by registering its rest vertices (the captured surface) onto the target: yaw about up, no mirror (falls back to yaw_search without rest vertices)";
        register_camera: bool = true, "with the `camera` input (Embed v15): every yaw start of the registration is also tried with the captured surface on the side of the target that faces the camera, so that a head-on capture is not left inside the body (and laid on the rump)";
        grid_res: usize = 128, "distance-field cells along the target's longest side", range(16.0, 512.0);
        max_spheres: usize = 1000, "maximum number of packed medial spheres", range(10.0, 4000.0);
        max_queue: usize = 100000, "A* priority-queue cap (worst entries are dropped beyond it)", range(100.0, 10000000.0);
        max_expansions: usize = 2000, "A* expansions per search before giving up on a full match", range(10.0, 10000000.0);
        depth_bonus: f64 = 0.05, "A* priority bonus per matched joint (0 = plain A*; > 0 goes deeper first)", range(0.0, 1.0);
        keep_orientations: usize = 2, "orientations kept for partial matching after the full-skeleton search", range(1.0, 8.0);
        budget: f64 = 0.0, "total penalty budget of a branch (0 = auto: 2 · max(1, (compressed joints − 1)/12))", range(0.0, 100.0);
        fat_root: bool = true, "restrict the root to the 50 largest spheres (Pinocchio's fat joints)";
        refine_iterations: usize = 10, "outer iterations of the continuous refinement", range(0.0, 100.0);
        refine_radius: f64 = 0.1, "how far the refinement may move a joint from where the search put it, per medial extent (Embed v16; 0 = anywhere, as Pinocchio)", range(0.0, 1.0);
        refine_prior: bool = true, "the refinement also pays the bone-offset prior (`offset_prior`), as the search does (Embed v16); false: Pinocchio's energy alone";
        offset_prior: f64 = astar::W_POS, "weight of the bone-offset prior (placed bone vs the oriented, scaled source bone, squared, per medial extent²; 0 = Pinocchio's terms only)", range(0.0, 20.0);
        prior_in_budget: bool = false, "the offset prior counts toward the penalty budget (and a single prior term above 1 rejects a placement); false: it only ranks placements and cannot cost joints";
        skeleton_fill: f64 = 1.0, "skeleton extent relative to the medial structure's extent (placement `bbox`)", range(0.1, 2.0);
        placement: String = "registered".to_string(), "where the skeleton is put before the search: `bbox` = scaled to the medial structure's extent and centred on it; `registered` = where the registration put its rest vertices (scale and shift too; `bbox` when there is no registration)", choices(PLACEMENTS);
        captured_weights: f64 = 0.16, "target vertices within this fraction of the target's largest side of the registered captured surface take its SSDR weights (blended into bone heat's from half this distance to this distance; 0 = bone heat only; needs `register`)", range(0.0, 1.0);
        anchor_prior: f64 = 0.0, "weight of the anchor prior: squared distance of each placed joint from its registered position, per medial extent² (outside the budget; only with placement `registered`)", range(0.0, 100.0);
        fill_dropped: bool = true, "joints the partial match left out are put back, each at its parent's position plus its registered source bone (moved to the nearest free medial sample when that is outside the target or inside another limb), then refined with the others; only with a registered orientation; false: they and their subtrees are left out of the rig";
    }
}

/// Statistics of one embedding.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EmbedReport {
    pub joints_embedded: usize,
    pub joints_total: usize,
    pub penalty: f64,
    /// Winning orientation: yaw quarter turns + 4 × mirrored (0 when registered).
    pub orientation: usize,
    /// Yaw about up of the winning orientation, degrees (registered: the fit's yaw).
    pub yaw_deg: f64,
    /// Registration (when `register`): robust residual (fraction of the target's side) and inlier fraction.
    pub register_residual: f64,
    pub register_inliers: f64,
    pub spheres: usize,
    pub expansions: usize,
}

fn parse_axis(s: &str) -> Result<V3, EmbedError> {
    Ok(match s {
        "+x" => V3::x(),
        "-x" => -V3::x(),
        "+y" => V3::y(),
        "-y" => -V3::y(),
        "+z" => V3::z(),
        "-z" => -V3::z(),
        _ => return Err(EmbedError::Axis(s.to_string())),
    })
}

fn any_perpendicular(v: &V3) -> V3 {
    let c = if v.x.abs() < 0.9 { V3::x() } else { V3::y() };
    v.cross(&c).normalize()
}

/// Rotation taking `from` to `to` (unit vectors), handling opposite vectors.
fn align(from: &V3, to: &V3) -> M3 {
    match nalgebra::Rotation3::rotation_between(from, to) {
        Some(r) => *r.matrix(),
        None => *nalgebra::Rotation3::from_axis_angle(
            &Unit::new_normalize(any_perpendicular(from)),
            std::f64::consts::PI,
        )
        .matrix(),
    }
}

/// Check a target mesh: non-empty, finite, valid indices.
pub fn validate_mesh(m: &Mesh, what: &'static str) -> Result<(), EmbedError> {
    if m.positions.is_empty() || m.triangles.is_empty() {
        return Err(EmbedError::mesh(what, MeshProblem::Empty));
    }
    if m.positions.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(EmbedError::mesh(what, MeshProblem::NonFinite));
    }
    let n = m.positions.len();
    if m.triangles
        .iter()
        .any(|t| t.iter().any(|&i| i as usize >= n))
    {
        return Err(EmbedError::mesh(what, MeshProblem::MissingVertex));
    }
    Ok(())
}

struct Oriented {
    active: Vec<bool>,
    embedded: Vec<V3>,
    given: Vec<V3>,
    penalty: f64,
    count: usize,
    expansions: usize,
    finished: bool,
    /// Compressed index where the first (full-skeleton) search stopped.
    first_depth: usize,
}

fn mark_subtree(parents: &[Option<u32>], active: &mut [bool], root: usize) {
    let n = parents.len();
    let mut children = vec![Vec::new(); n];
    for (j, p) in parents.iter().enumerate() {
        if let Some(p) = p {
            children[*p as usize].push(j);
        }
    }
    let mut stack = vec![root];
    while let Some(j) = stack.pop() {
        active[j] = false;
        stack.extend(children[j].iter().copied());
    }
}

#[allow(clippy::too_many_arguments)]
fn embed_oriented(
    given: Vec<V3>,
    parents: &[Option<u32>],
    spheres: &[Sphere],
    adj: &[Vec<u32>],
    paths: &ShortestPaths,
    p: &EmbedParams,
    start: Option<Oriented>,
    max_rounds: usize,
    anchor: f64,
) -> Result<Oriented, EmbedError> {
    let n = given.len();
    let (mut active, mut expansions) = match start {
        Some(o) => (o.active, o.expansions),
        None => (vec![true; n], 0),
    };
    let mut round = 0;
    loop {
        round += 1;
        let cs = CompressedSkeleton::new(&given, parents, &active, p.fat_root)?;
        let mut prob = Problem::new(spheres, adj, paths, &cs, &given);
        prob.w_pos = p.offset_prior;
        prob.prior_in_budget = p.prior_in_budget;
        prob.w_anchor = anchor;
        if cs.len() == 1 {
            let embedded = prob.expand(&[0]);
            return Ok(Oriented {
                active,
                embedded,
                given,
                penalty: 0.0,
                count: 1,
                expansions,
                finished: true,
                first_depth: 1,
            });
        }
        let budget = if p.budget > 0.0 {
            p.budget
        } else {
            AUTO_BUDGET_SCALE * ((cs.len() - 1) as f64 / 12.0).max(1.0)
        };
        let res = prob.search(budget, p.max_queue, p.max_expansions, p.depth_bonus);
        expansions += res.expansions;
        if let Some((m, pen)) = res.matched {
            let embedded = prob.expand(&m);
            let count = active.iter().filter(|a| **a).count();
            return Ok(Oriented {
                active,
                embedded,
                given,
                penalty: pen,
                count,
                expansions,
                finished: true,
                first_depth: usize::MAX,
            });
        }
        if res.deepest == 0 || res.deepest >= cs.len() {
            return Err(EmbedError::RootNotPlaced);
        }
        let first = cs.chain[res.deepest][0];
        log::debug!(
            "embed: round {round}: {} compressed joints {:?}, reached {}, dropping compressed {} (joint {first}), {} expansions",
            cs.len(),
            cs.full,
            res.reached,
            res.deepest,
            res.expansions
        );
        if log::log_enabled!(log::Level::Debug) {
            log::debug!("embed:   {}", prob.explain(res.deepest));
        }
        mark_subtree(parents, &mut active, first);
        if round >= max_rounds {
            // Not finished: report the progress so far.
            let count = active.iter().filter(|a| **a).count();
            return Ok(Oriented {
                active,
                embedded: Vec::new(),
                given,
                penalty: f64::INFINITY,
                count,
                expansions,
                finished: false,
                first_depth: res.reached,
            });
        }
    }
}

/// Embed a motion skeleton (rest pose = `joints`) into a target mesh; weights by bone heat.
pub fn embed(
    skel: &MotionSkeleton,
    target: &Mesh,
    p: &EmbedParams,
) -> Result<(Rig, EmbedReport), EmbedError> {
    embed_seen_from(skel, target, p, None)
}

/// [`embed`], knowing where the capture's camera was (`eye`: its centre in the skeleton's frame). With
/// `register_camera`, each yaw start of the registration is also tried with the captured surface on the camera's
/// side of the target ([`register::register_yaw`]).
pub fn embed_seen_from(
    skel: &MotionSkeleton,
    target: &Mesh,
    p: &EmbedParams,
    eye: Option<&V3>,
) -> Result<(Rig, EmbedReport), EmbedError> {
    let nj = skel.joints.len();
    if nj == 0 {
        return Err(SkeletonProblem::NoJoints.into());
    }
    if skel.parents.len() != nj {
        return Err(SkeletonProblem::ParentCount {
            joints: nj,
            parents: skel.parents.len(),
        }
        .into());
    }
    if skel.joints.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(SkeletonProblem::NonFinite.into());
    }
    if crate::geom::topological_joints(&skel.parents).is_none()
        || skel.parents.iter().filter(|p| p.is_none()).count() != 1
    {
        return Err(SkeletonProblem::NotATree.into());
    }
    validate_mesh(target, "target")?;
    let src_up = parse_axis(&p.source_up)?;
    let tgt_up = parse_axis(&p.target_up)?;

    let t0 = std::time::Instant::now();
    let tick = |what: &str| log::debug!("embed: {what} at {:.3} s", t0.elapsed().as_secs_f64());
    // 1. Weld, normalise. Every component counts: a character built of separate pieces (RobotExpressive: 63)
    // is the union of their interiors.
    let (welded, _) = crate::geom::weld(target, 1e-7);
    let (pos, tris) = (&welded.positions, &welded.triangles);
    let (lo, hi) = crate::geom::bbox(pos).ok_or(EmbedError::NoFiniteVertices)?;
    let side = (hi - lo).max();
    if side <= 0.0 || tris.is_empty() {
        return Err(EmbedError::Degenerate);
    }
    let s = 0.9 / side;
    let npos: Vec<V3> = pos.iter().map(|v| (v - lo) * s).collect();

    // 2. Distance field, medial spheres, graph.
    let df = DistanceField::build(&npos, tris, p.grid_res)?;
    tick("distance field");
    let samples = spheres::medial_samples(&df, 0.75 * df.h);
    if samples.is_empty() {
        return Err(EmbedError::NoMedialSamples);
    }
    tick("medial samples");
    let sph = spheres::pack_spheres(&samples, p.max_spheres.clamp(1, 65000));
    tick("packing");
    let mut adj = spheres::connect_spheres(&df, &sph)?;
    if df.pieces > 1 {
        // Separate pieces leave gaps no inside segment crosses: link the sphere graph across them.
        spheres::bridge_components(&sph, &mut adj);
    }
    tick("sphere graph");
    let centers: Vec<V3> = sph.iter().map(|s| s.center).collect();
    let paths = ShortestPaths::new(&centers, &adj);
    tick("shortest paths");
    let (clo, chi) = crate::geom::bbox(&centers).ok_or(EmbedError::NoSphereCentres)?;
    let cside = (chi - clo).max().max(1e-9);
    let cmid = (clo + chi) * 0.5;

    // 3. Orientations of the skeleton.
    let base = align(&src_up, &tgt_up);
    let perp = any_perpendicular(&tgt_up);
    let mirror = M3::identity() - 2.0 * perp * perp.transpose();
    let fit = if p.register {
        // A fit that leaves most of the captured surface off the target is no orientation estimate.
        register::orient_capture(
            &skel.rest_vertices,
            &base,
            eye.filter(|_| p.register_camera),
            &npos,
            &tgt_up,
            &df,
        )
        .filter(|f| f.inliers >= MIN_INLIERS)
    } else {
        None
    };
    let yaw_of = |v: usize| (v % 4) as f64 * std::f64::consts::FRAC_PI_2;
    // Orientation variants: (report index, rotation).
    let yaw_variants = || -> Vec<(usize, M3)> {
        (0..if p.yaw_search { 8 } else { 1 })
            .map(|v| {
                let yaw =
                    *nalgebra::Rotation3::from_axis_angle(&Unit::new_normalize(tgt_up), yaw_of(v))
                        .matrix();
                (
                    v,
                    if v >= 4 {
                        yaw * mirror * base
                    } else {
                        yaw * base
                    },
                )
            })
            .collect()
    };
    // Stages 1 and 2 over a set of orientations; the variant with the most embedded joints, then the lowest
    // penalty: (variant, embedding, expansions).
    let search = |variants: &[(usize, M3)],
                  placed: Option<&register::YawFit>|
     -> Result<(usize, Oriented, usize), EmbedError> {
        let centroid = skel.joints.iter().sum::<V3>() / nj as f64;
        let anchor = if placed.is_some() {
            p.anchor_prior
        } else {
            0.0
        };
        let givens: Vec<(usize, Vec<V3>)> = variants
            .iter()
            .map(|&(v, m)| {
                if let Some(f) = placed {
                    // Where the registration put the captured surface: y = s·R(yaw)·(base·x − c) + t.
                    let r = m * base.transpose();
                    let q = skel
                        .joints
                        .iter()
                        .map(|j| f.scale * (r * (base * j - f.centre)) + f.shift)
                        .collect();
                    return (v, q);
                }
                let q: Vec<V3> = skel.joints.iter().map(|j| m * (j - centroid)).collect();
                let (qlo, qhi) = crate::geom::bbox(&q).unwrap_or((V3::zeros(), V3::zeros()));
                let qside = (qhi - qlo).max();
                let sc = if qside > 0.0 {
                    p.skeleton_fill * cside / qside
                } else {
                    1.0
                };
                let qmid = (qlo + qhi) * 0.5;
                (v, q.iter().map(|x| (x - qmid) * sc + cmid).collect())
            })
            .collect();
        // Stage 1: the full skeleton in every orientation, first with an eighth of the expansion cap (a good
        // orientation usually matches quickly), then with the whole cap if none matched.
        let run = |cap: usize| -> Vec<(usize, Result<Oriented, EmbedError>)> {
            let q = EmbedParams {
                max_expansions: cap,
                ..p.clone()
            };
            givens
                .par_iter()
                .map(|(v, g)| {
                    (
                        *v,
                        embed_oriented(
                            g.clone(),
                            &skel.parents,
                            &sph,
                            &adj,
                            &paths,
                            &q,
                            None,
                            1,
                            anchor,
                        ),
                    )
                })
                .collect()
        };
        let full_found = |r: &[(usize, Result<Oriented, EmbedError>)]| {
            r.iter().any(|(_, r)| r.as_ref().is_ok_and(|o| o.finished))
        };
        let mut results = run((p.max_expansions / 8).max(100).min(p.max_expansions));
        if !full_found(&results) {
            results = run(p.max_expansions);
        }
        // Stage 2: when no orientation matched the whole skeleton, continue partial matching on the
        // `keep_orientations` that got furthest.
        let mut last_err: Option<EmbedError> = None;
        let results: Vec<(usize, Result<Oriented, EmbedError>)> = if full_found(&results) {
            results
        } else {
            let mut ok: Vec<(usize, Oriented)> = Vec::new();
            for (v, r) in results {
                match r {
                    Ok(o) => ok.push((v, o)),
                    Err(e) => last_err = Some(e),
                }
            }
            ok.sort_by_key(|a| std::cmp::Reverse(a.1.first_depth));
            ok.truncate(p.keep_orientations.max(1));
            ok.into_par_iter()
                .map(|(v, o)| {
                    let given = o.given.clone();
                    (
                        v,
                        embed_oriented(
                            given,
                            &skel.parents,
                            &sph,
                            &adj,
                            &paths,
                            p,
                            Some(o),
                            usize::MAX,
                            anchor,
                        ),
                    )
                })
                .collect()
        };
        let mut best: Option<(usize, Oriented)> = None;
        let mut expansions = 0;
        for (v, r) in results {
            match r {
                Ok(o) if o.finished => {
                    expansions += o.expansions;
                    let better = match &best {
                        None => true,
                        Some((_, b)) => {
                            o.count > b.count || (o.count == b.count && o.penalty < b.penalty)
                        }
                    };
                    if better {
                        best = Some((v, o));
                    }
                }
                Ok(_) => {}
                Err(e) => last_err = Some(e),
            }
        }
        let (v, o) = best.ok_or_else(|| EmbedError::NothingEmbedded(last_err.map(Box::new)))?;
        Ok((v, o, expansions))
    };
    // The registered orientation; the yaw search when there is none or nothing embeds in it.
    let (fit, (orientation, mut o, expansions)) = match fit {
        Some(f) => {
            let m = *nalgebra::Rotation3::from_axis_angle(&Unit::new_normalize(tgt_up), f.yaw)
                .matrix()
                * base;
            let placed = (p.placement == "registered").then_some(&f);
            match search(&[(0, m)], placed) {
                Ok(r) => (Some(f), r),
                Err(e) => {
                    log::debug!("embed: registered orientation failed ({e}); yaw search");
                    (None, search(&yaw_variants(), None)?)
                }
            }
        }
        None => (None, search(&yaw_variants(), None)?),
    };
    log::debug!(
        "embed: chosen orientation {orientation}{}, {} of {nj} joints, penalty {:.3}",
        if fit.is_some() { " (registered)" } else { "" },
        o.count,
        o.penalty
    );

    tick("discrete embedding");
    // Only a registered orientation gives source bones that point the right way; after the yaw search they may
    // not (the Fox was once turned by 177°), and filling would put limbs into other limbs.
    if p.fill_dropped && fit.is_some() {
        let mut placed = fill::Placed {
            parents: &skel.parents,
            active: &mut o.active,
            embedded: &mut o.embedded,
        };
        let filled = fill::fill_dropped(&mut placed, &o.given, &df, &samples);
        o.count += filled;
        log::debug!(
            "fill_dropped: {filled} joints put back, {} of {nj} embedded",
            o.count
        );
    }
    // 4. Refinement over the embedded joints.
    let act: Vec<usize> = (0..nj).filter(|&j| o.active[j]).collect();
    let bones: Vec<(usize, usize)> = act
        .iter()
        .filter_map(|&j| skel.parents[j].map(|pp| (j, pp as usize)))
        .collect();
    let medial_pts: Vec<V3> = samples.iter().map(|s| s.center).collect();
    let mut refiner = refine::Refiner::new(&df, medial_pts, bones, &o.given)?;
    // The medial extent (the sphere centres' largest side), the unit of the search's priors too.
    let extent = cside;
    if p.refine_radius > 0.0 {
        refiner.radius = p.refine_radius * extent;
    }
    if p.refine_prior {
        refiner.w_prior = p.offset_prior;
        refiner.extent = extent;
    }
    let mut x = o.embedded.clone();
    #[allow(clippy::needless_range_loop)] // j indexes o.active and x together
    for j in 0..nj {
        if !o.active[j] {
            x[j] = V3::zeros();
        }
    }
    let before = x.clone();
    refiner.refine(&mut x, &act, p.refine_iterations);
    if let Some((j, d)) = act
        .iter()
        .map(|&j| (j, (x[j] - before[j]).norm()))
        .max_by(|a, b| a.1.total_cmp(&b.1))
    {
        log::debug!(
            "embed: refinement moved joint {j} the most, {:.3} of the medial extent",
            d / extent
        );
    }
    if act.iter().all(|&j| x[j].iter().all(|c| c.is_finite())) {
        o.embedded = x;
    }

    tick("refinement");
    // 5. Back to the target's frame, weights.
    let mut rig_index = vec![u32::MAX; nj];
    for (r, &j) in act.iter().enumerate() {
        rig_index[j] = r as u32;
    }
    let joints: Vec<V3> = act.iter().map(|&j| o.embedded[j] / s + lo).collect();
    let parents: Vec<Option<u32>> = act
        .iter()
        .map(|&j| skel.parents[j].map(|pp| rig_index[pp as usize]))
        .collect();
    // 5. Bone heat; where the target was seen, with the captured surface's own weights as its source term
    // (captured_weights.rs).
    let prior = match (&fit, p.captured_weights > 0.0) {
        (Some(f), true) if skel.weights.len() == skel.rest_vertices.len() => {
            let r =
                *nalgebra::Rotation3::from_axis_angle(&Unit::new_normalize(tgt_up), f.yaw).matrix();
            let captured: Vec<V3> = skel
                .rest_vertices
                .iter()
                .map(|v| f.scale * (r * (base * v - f.centre)) + f.shift)
                .collect();
            let targets: Vec<V3> = target.positions.iter().map(|v| (v - lo) * s).collect();
            let bone_joint =
                captured_weights::bone_rig_joints(&skel.bones, &skel.parents, &rig_index);
            Some(captured_weights::priors(
                &targets,
                &captured,
                &skel.weights,
                &bone_joint,
                p.captured_weights * 0.9,
            ))
        }
        _ => None,
    };
    let weights = crate::bone_heat::bone_heat_weights_with_prior(
        target,
        &joints,
        &parents,
        p.grid_res.min(160),
        prior.as_ref(),
    )?;
    tick("bone heat");
    let rig = Rig {
        mesh: target.clone(),
        joints,
        parents,
        source_joint: act.iter().map(|&j| j as u32).collect(),
        embedded: o.active.clone(),
        weights,
    };
    let report = EmbedReport {
        joints_embedded: act.len(),
        joints_total: nj,
        penalty: o.penalty,
        orientation,
        yaw_deg: match &fit {
            Some(f) => f.yaw.to_degrees(),
            None => yaw_of(orientation).to_degrees(),
        },
        register_residual: fit.as_ref().map_or(0.0, |f| f.residual.sqrt() / 0.9),
        register_inliers: fit.as_ref().map_or(0.0, |f| f.inliers),
        spheres: sph.len(),
        expansions,
    };
    Ok((rig, report))
}

/// Embeds a source motion skeleton into a target mesh (Pinocchio) and skins it with bone heat.
pub struct Embed;

impl Node for Embed {
    fn info(&self) -> NodeInfo {
        NodeInfo::new(
            "Embed",
            16,
            "Embedding",
            "Pinocchio embedding of the source skeleton into the target mesh (partial when needed), bone-heat weights.",
        )
        .input("skeleton", PortType::MotionSkeleton, "source motion skeleton (rest = frame 0)")
        .input("target", PortType::Mesh, "target character mesh")
        .optional_input("camera", PortType::Camera, "camera of the capture (`register_camera`: where the captured surface was seen from)")
        .output("rig", PortType::Rig, "embedded rig with skinning weights")
        .params::<EmbedParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: EmbedParams = ctx.params()?;
        let skel = inputs.get::<MotionSkeleton>("skeleton")?;
        let target = inputs.get::<Mesh>("target")?;
        let eye = inputs
            .get_opt::<Camera>("camera")?
            .map(|c| c.cam_to_world.fixed_view::<3, 1>(0, 3).into_owned());
        ctx.progress(0.0, "embedding");
        let (rig, rep) = embed_seen_from(&skel, &target, &p, eye.as_ref())
            .map_err(|e| NodeError::invalid(e.to_string()))?;
        ctx.progress(
            1.0,
            format!(
                "joints_embedded {} of {}, penalty {:.3}, {} spheres, orientation {} (yaw {:.1}°)",
                rep.joints_embedded,
                rep.joints_total,
                rep.penalty,
                rep.spheres,
                rep.orientation,
                rep.yaw_deg
            ),
        );
        Outputs::new().with("rig", rig)
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(Embed);
}

#[cfg(test)]
pub(crate) mod test_meshes {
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
                        .any(|&(x, z)| {
                            in_box(p, [x - 0.05, 0.0, z - 0.05], [x + 0.05, 0.45, z + 0.05])
                        })
                    || (with_head && in_box(p, [0.45, 0.45, -0.06], [0.75, 0.85, 0.06]))
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::test_meshes::*;
    use super::*;

    fn skeleton(joints: Vec<V3>, parents: Vec<Option<u32>>) -> MotionSkeleton {
        let bones = parents
            .iter()
            .enumerate()
            .filter_map(|(j, p)| p.map(|p| [p, j as u32]))
            .collect();
        MotionSkeleton {
            joints,
            parents,
            bones,
            ..Default::default()
        }
    }

    fn check_weights(rig: &Rig) {
        assert_eq!(rig.weights.len(), rig.mesh.positions.len());
        for w in &rig.weights {
            assert!(!w.is_empty() && w.len() <= 4);
            assert!(w
                .iter()
                .all(|&(j, x)| x >= 0.0 && (j as usize) < rig.joints.len()));
            assert!((w.iter().map(|x| x.1).sum::<f64>() - 1.0).abs() < 1e-9);
        }
    }

    /// Quadruped skeleton: 0 root (body), 1 front spine, 2 back spine, legs 3-5 (front left hip, knee, foot),
    /// 6-8 front right, 9-11 back left, 12-14 back right; 15 neck, 16 head.
    fn quadruped_skeleton(with_head: bool) -> MotionSkeleton {
        let mut j = vec![
            V3::new(0.0, 0.5, 0.0),
            V3::new(0.4, 0.5, 0.0),
            V3::new(-0.4, 0.5, 0.0),
        ];
        let mut par = vec![None, Some(0), Some(0)];
        for (x, z, spine) in [
            (0.4, -0.1, 1),
            (0.4, 0.1, 1),
            (-0.4, -0.1, 2),
            (-0.4, 0.1, 2),
        ] {
            let b = j.len() as u32;
            j.push(V3::new(x, 0.45, z));
            j.push(V3::new(x, 0.25, z));
            j.push(V3::new(x, 0.05, z));
            par.extend([Some(spine), Some(b), Some(b + 1)]);
        }
        if with_head {
            j.push(V3::new(0.6, 0.6, 0.0));
            j.push(V3::new(0.6, 0.8, 0.0));
            par.extend([Some(1), Some(15)]);
        }
        skeleton(j, par)
    }

    #[test]
    fn chain_lands_on_cylinder_axis() {
        let mesh = cylinder(1.0, 0.1, 0.02);
        // A 3-joint chain in other units (×3) and offset, along the axis.
        let sk = skeleton(
            vec![
                V3::new(10.3, 2.0, 1.0),
                V3::new(11.5, 2.0, 1.0),
                V3::new(12.7, 2.0, 1.0),
            ],
            vec![None, Some(0), Some(1)],
        );
        let (rig, rep) = embed(&sk, &mesh, &EmbedParams::default()).unwrap();
        assert_eq!(rep.joints_embedded, 3);
        for j in &rig.joints {
            let off = (j.y * j.y + j.z * j.z).sqrt();
            assert!(off < 0.05, "joint {j} is {off} off the axis");
            assert!(j.x > -0.02 && j.x < 1.02);
        }
        assert!(
            (rig.joints[0].x - rig.joints[2].x).abs() > 0.5,
            "{:?}",
            rig.joints
        );
        check_weights(&rig);
    }

    #[test]
    fn quadruped_leaves_end_in_their_limbs() {
        let mesh = quadruped(true);
        let sk = quadruped_skeleton(true);
        let p = EmbedParams {
            yaw_search: false,
            ..Default::default()
        };
        let t = std::time::Instant::now();
        let (rig, rep) = embed(&sk, &mesh, &p).unwrap();
        eprintln!("quadruped: {:?} in {:?}", rep, t.elapsed());
        assert_eq!(rep.joints_embedded, 17);
        for (foot, x, z) in [
            (5, 0.4, -0.1),
            (8, 0.4, 0.1),
            (11, -0.4, -0.1),
            (14, -0.4, 0.1),
        ] {
            let q = rig.joints[foot];
            assert!(
                in_box(&q, [x - 0.07, -0.01, z - 0.07], [x + 0.07, 0.3, z + 0.07]),
                "foot {foot} at {q}"
            );
        }
        assert!(
            rig.joints[16].y > 0.6 && rig.joints[16].x > 0.4,
            "head at {}",
            rig.joints[16]
        );
        check_weights(&rig);
    }

    #[test]
    fn quadruped_yaw_search_recovers_rotated_skeleton() {
        let mesh = quadruped(true);
        let mut sk = quadruped_skeleton(true);
        // Skeleton facing −z instead of +x.
        let r = nalgebra::Rotation3::from_axis_angle(&V3::y_axis(), std::f64::consts::FRAC_PI_2);
        for j in &mut sk.joints {
            *j = r * *j;
        }
        let (rig, rep) = embed(&sk, &mesh, &EmbedParams::default()).unwrap();
        assert_eq!(rep.joints_embedded, 17);
        assert!(
            rig.joints[16].y > 0.6 && rig.joints[16].x > 0.4,
            "head at {}",
            rig.joints[16]
        );
        let mut legs: Vec<(i32, i32)> = [5, 8, 11, 14]
            .iter()
            .map(|&f| {
                let q = rig.joints[f];
                assert!(q.y < 0.3, "foot {f} at {q}");
                (q.x.signum() as i32, q.z.signum() as i32)
            })
            .collect();
        legs.sort();
        legs.dedup();
        assert_eq!(legs.len(), 4, "feet share a leg: {:?}", rig.joints);
    }

    #[test]
    fn extra_limb_is_dropped() {
        let mesh = quadruped(false);
        let mut sk = quadruped_skeleton(false);
        // A long limb straight up from the back: the target has nothing there.
        sk.joints.push(V3::new(-0.4, 0.9, 0.0));
        sk.joints.push(V3::new(-0.4, 1.3, 0.0));
        sk.parents.extend([Some(2), Some(15)]);
        let p = EmbedParams {
            yaw_search: false,
            max_expansions: 20000,
            fill_dropped: false,
            // The vertical limb can only lie along the body (GlobalDot and Dot penalties ≈ 0.4): with a tighter
            // budget than the rest needs (≈ 0.13) it does not fit anywhere.
            budget: 0.35,
            ..Default::default()
        };
        let (rig, rep) = embed(&sk, &mesh, &p).unwrap();
        assert!(!rig.embedded[15] && !rig.embedded[16], "{:?}", rig.embedded);
        assert!(rig.embedded[..15].iter().all(|e| *e), "{:?}", rig.embedded);
        assert_eq!(rep.joints_embedded, 15);
        assert_eq!(rig.joints.len(), 15);
        check_weights(&rig);
    }

    /// With `fill_dropped` (and a registered orientation), the limb the search leaves out is put back: every joint is in the rig, the dropped
    /// ones inside the target (nothing is outside it there, so they go to the medial samples) and no further from
    /// their parent than the source bone allows after refinement; the rest is placed as without it.
    #[test]
    fn fill_dropped_puts_the_extra_limb_back_inside() {
        let mesh = quadruped(false);
        let mut sk = quadruped_skeleton(false);
        sk.joints.push(V3::new(-0.4, 0.9, 0.0));
        sk.joints.push(V3::new(-0.4, 1.3, 0.0));
        sk.parents.extend([Some(2), Some(15)]);
        // The captured surface: the target's own (fill needs a registered orientation).
        sk.rest_vertices = mesh.positions.clone();
        let base = EmbedParams {
            yaw_search: false,
            max_expansions: 20000,
            budget: 0.35,
            fill_dropped: false,
            ..Default::default()
        };
        let (dropped, _) = embed(&sk, &mesh, &base).unwrap();
        let p = EmbedParams {
            fill_dropped: true,
            ..base
        };
        let (rig, rep) = embed(&sk, &mesh, &p).unwrap();
        assert!(rig.embedded.iter().all(|e| *e), "{:?}", rig.embedded);
        assert_eq!(rep.joints_embedded, 17);
        assert_eq!(rig.joints.len(), 17);
        assert_eq!(rig.parents[15], Some(2));
        assert_eq!(rig.parents[16], Some(15));
        // Inside the quadruped's body or one of its legs (`quadruped`'s boxes, one voxel of slack).
        let inside = |p: &V3| {
            in_box(p, [-0.52, 0.38, -0.17], [0.52, 0.62, 0.17])
                || [(-0.4, -0.1), (-0.4, 0.1), (0.4, -0.1), (0.4, 0.1)]
                    .iter()
                    .any(|&(x, z)| {
                        in_box(p, [x - 0.07, -0.02, z - 0.07], [x + 0.07, 0.47, z + 0.07])
                    })
        };
        for j in [15, 16] {
            let x = rig.joints[j];
            assert!(inside(&x), "joint {j} at {x:?} is outside the target");
            let b = (x - rig.joints[rig.parents[j].unwrap() as usize]).norm();
            assert!(b < 0.6, "joint {j}: bone {b}");
        }
        // The joints the search placed move by the refinement only (all bones take part in it).
        for j in 0..15 {
            let d = (rig.joints[j] - dropped.joints[j]).norm();
            assert!(d < 0.1, "joint {j} moved by {d}");
        }
        check_weights(&rig);
    }

    #[test]
    fn two_component_target_embeds() {
        // A limb of two separate pieces with a gap between them (how RobotExpressive is built): the skeleton
        // embeds across both, and the far piece is weighted to the bone inside it, not to the near piece's.
        let mut mesh = cylinder(1.0, 0.1, 0.02);
        let far = voxel_mesh(
            V3::new(1.0, -0.14, -0.14),
            V3::new(2.1, 0.14, 0.14),
            0.02,
            |p| p.x > 1.06 && p.x < 2.0 && p.y * p.y + p.z * p.z < 0.01,
        );
        let off = mesh.positions.len() as u32;
        mesh.positions.extend(far.positions);
        mesh.triangles
            .extend(far.triangles.iter().map(|t| t.map(|i| i + off)));
        assert_eq!(
            crate::geom::components(mesh.positions.len(), &mesh.triangles).1,
            2
        );
        let sk = skeleton(
            vec![V3::zeros(), V3::x(), V3::new(2.0, 0.0, 0.0)],
            vec![None, Some(0), Some(1)],
        );
        let (rig, rep) = embed(&sk, &mesh, &EmbedParams::default()).unwrap();
        assert_eq!(rep.joints_embedded, 3);
        // Either way round (the target is symmetric), the joints span both pieces.
        let xs: Vec<f64> = rig.joints.iter().map(|j| j.x).collect();
        assert!(
            xs.iter().any(|&x| x > 1.7) && xs.iter().any(|&x| x < 0.3),
            "{xs:?}"
        );
        check_weights(&rig);
        // Every vertex follows a bone that runs through its own stretch of the limb.
        for (v, w) in mesh.positions.iter().zip(&rig.weights) {
            let j = w[0].0 as usize;
            let p = rig.parents[j].expect("weights name bones") as usize;
            let (a, b) = (
                rig.joints[p].x.min(rig.joints[j].x),
                rig.joints[p].x.max(rig.joints[j].x),
            );
            assert!(
                v.x > a - 0.2 && v.x < b + 0.2,
                "vertex {v:?} on bone {a:.2}..{b:.2}"
            );
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let mesh = cylinder(1.0, 0.1, 0.05);
        let empty = skeleton(vec![], vec![]);
        assert!(embed(&empty, &mesh, &EmbedParams::default()).is_err());
        let sk = skeleton(vec![V3::zeros(), V3::x()], vec![None, Some(0)]);
        assert!(embed(&sk, &Mesh::default(), &EmbedParams::default()).is_err());
        let mut nan = mesh.clone();
        nan.positions[0].x = f64::NAN;
        assert!(embed(&sk, &nan, &EmbedParams::default()).is_err());
        let cyc = skeleton(vec![V3::zeros(), V3::x()], vec![Some(1), Some(0)]);
        assert!(embed(&cyc, &mesh, &EmbedParams::default()).is_err());
    }

    #[test]
    fn node_cooks() {
        use std::collections::BTreeMap;
        use t4d_runtime::Value;
        let mesh = cylinder(1.0, 0.1, 0.04);
        let sk = skeleton(vec![V3::zeros(), V3::x()], vec![None, Some(0)]);
        let mut m = BTreeMap::new();
        m.insert("skeleton".to_string(), Value::encode(sk).unwrap().0);
        m.insert("target".to_string(), Value::encode(mesh).unwrap().0);
        let inputs = Inputs::from_values(m);
        let mut params = t4d_runtime::params::ParamMap::new();
        for s in EmbedParams::specs() {
            params.insert(s.name.to_string(), s.default.clone());
        }
        let ctx = CookCtx::standalone("embed", params);
        assert!(Embed.cook(&ctx, &inputs).is_ok());
    }

    fn read_off(path: &str) -> Option<Mesh> {
        let s = std::fs::read_to_string(path).ok()?;
        let mut it = s
            .lines()
            .map(|l| l.split('#').next().unwrap_or("").trim())
            .filter(|l| !l.is_empty());
        let head = it.next()?;
        let counts = if head == "OFF" {
            it.next()?
        } else {
            head.trim_start_matches("OFF")
        };
        let c: Vec<usize> = counts
            .split_whitespace()
            .filter_map(|x| x.parse().ok())
            .collect();
        let mut m = Mesh::default();
        for _ in 0..c[0] {
            let v: Vec<f64> = it
                .next()?
                .split_whitespace()
                .filter_map(|x| x.parse().ok())
                .collect();
            m.positions.push(V3::new(v[0], v[1], v[2]));
        }
        for _ in 0..c[1] {
            let f: Vec<u32> = it
                .next()?
                .split_whitespace()
                .filter_map(|x| x.parse().ok())
                .collect();
            for k in 2..f[0] as usize {
                m.triangles.push([f[1], f[k], f[k + 1]]);
            }
        }
        Some(m)
    }

    /// A hand-made quadruped skeleton fitted to a bounding box: `fwd` = head direction axis (0 x, 2 z) and
    /// sign, `up` = 1 (y).
    fn box_quadruped(lo: V3, hi: V3, fwd: usize, sign: f64) -> MotionSkeleton {
        let side = 2 - fwd; // the remaining horizontal axis (x↔z)
        let c = (lo + hi) * 0.5;
        let e = hi - lo;
        let at = |f: f64, u: f64, s: f64| {
            let mut p = c;
            p[fwd] = c[fwd] + sign * f * e[fwd];
            p[1] = lo.y + u * e.y;
            p[side] = c[side] + s * e[side];
            p
        };
        let mut j = vec![at(0.0, 0.6, 0.0), at(0.3, 0.6, 0.0), at(-0.3, 0.6, 0.0)];
        let mut par = vec![None, Some(0), Some(0)];
        for (f, s, spine) in [
            (0.3, -0.2, 1),
            (0.3, 0.2, 1),
            (-0.3, -0.2, 2),
            (-0.3, 0.2, 2),
        ] {
            let b = j.len() as u32;
            j.push(at(f, 0.5, s));
            j.push(at(f, 0.28, s));
            j.push(at(f, 0.06, s));
            par.extend([Some(spine), Some(b), Some(b + 1)]);
        }
        j.push(at(0.42, 0.75, 0.0));
        j.push(at(0.48, 0.88, 0.0));
        par.extend([Some(1), Some(15)]);
        skeleton(j, par)
    }

    /// Feet (joints 5, 8, 11, 14 of [`box_quadruped`]) in the lower part of the mesh, head in the upper half,
    /// and the four feet in four distinct legs (quadrants around the root).
    fn check_quadruped(rig: &Rig, what: &str) {
        let (lo, hi) = crate::geom::bbox(&rig.mesh.positions).unwrap();
        let rel = |p: &V3| (p.y - lo.y) / (hi.y - lo.y);
        let src: Vec<usize> = rig.source_joint.iter().map(|&j| j as usize).collect();
        let at = |j: usize| src.iter().position(|&s| s == j).map(|r| rig.joints[r]);
        let root = rig.joints[0];
        let mut quads = Vec::new();
        for f in [5, 8, 11, 14] {
            if let Some(q) = at(f) {
                eprintln!("{what}: foot {f} at height {:.2}", rel(&q));
                assert!(rel(&q) < 0.4, "{what}: foot {f} at height {:.2}", rel(&q));
                quads.push((
                    (q.x - root.x).signum() as i32,
                    (q.z - root.z).signum() as i32,
                ));
            }
        }
        if let Some(h) = at(16) {
            eprintln!("{what}: head at height {:.2}", rel(&h));
            assert!(rel(&h) > 0.5, "{what}: head at height {:.2}", rel(&h));
        }
        let n = quads.len();
        quads.sort();
        quads.dedup();
        assert_eq!(quads.len(), n, "{what}: two feet in one leg");
    }

    #[test]
    fn real_cow_embeds() {
        // T4D_SHARED_DATA overrides the location (e.g. from a worktree that has no shared/ beside it).
        let dir = std::env::var("T4D_SHARED_DATA")
            .unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data").into());
        let path = &format!("{dir}/libigl-static-meshes/cow.off");
        let Some(mesh) = read_off(path) else {
            eprintln!("skipping: {path} absent");
            return;
        };
        let (lo, hi) = crate::geom::bbox(&mesh.positions).unwrap();
        eprintln!("cow bbox {lo} {hi}, {} v", mesh.positions.len());
        let fwd = if (hi - lo).x > (hi - lo).z { 0 } else { 2 };
        let sk = box_quadruped(lo, hi, fwd, 1.0);
        let t = std::time::Instant::now();
        let (rig, rep) = embed(&sk, &mesh, &EmbedParams::default()).unwrap();
        eprintln!(
            "cow: {:?} in {:?}, embedded {:?}",
            rep,
            t.elapsed(),
            rig.embedded
        );
        assert!(rep.joints_embedded >= 9);
        check_weights(&rig);
        check_quadruped(&rig, "cow");
    }

    #[test]
    fn real_horse_embeds() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/horse/Horse.glb");
        let Ok((doc, buffers, _)) = gltf::import(path) else {
            eprintln!("skipping: {path} absent");
            return;
        };
        let mut mesh = Mesh::default();
        for m in doc.meshes() {
            for prim in m.primitives() {
                let r = prim.reader(|b| Some(&buffers[b.index()]));
                let off = mesh.positions.len() as u32;
                let Some(ps) = r.read_positions() else {
                    continue;
                };
                mesh.positions
                    .extend(ps.map(|p| V3::new(p[0] as f64, p[1] as f64, p[2] as f64)));
                let n = mesh.positions.len() as u32 - off;
                let idx: Vec<u32> = match r.read_indices() {
                    Some(i) => i.into_u32().collect(),
                    None => (0..n).collect(),
                };
                for t in idx.chunks_exact(3) {
                    mesh.triangles.push([t[0] + off, t[1] + off, t[2] + off]);
                }
            }
        }
        let (lo, hi) = crate::geom::bbox(&mesh.positions).unwrap();
        let sk = box_quadruped(lo, hi, 2, 1.0);
        let t = std::time::Instant::now();
        let (rig, rep) = embed(&sk, &mesh, &EmbedParams::default()).unwrap();
        eprintln!(
            "horse: {:?} in {:?}, embedded {:?}",
            rep,
            t.elapsed(),
            rig.embedded
        );
        assert!(rep.joints_embedded >= 9);
        check_weights(&rig);
        check_quadruped(&rig, "horse");
    }
}

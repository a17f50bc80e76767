//! Step 3 of [`super::embed`]: the source skeleton's orientations, each embedded by A* ([`super::astar`]), the
//! partial matching when none matches whole, and the choice of the variant with the most embedded joints,
//! then the lowest penalty.

use nalgebra::Unit;
use rayon::prelude::*;

use super::astar::{CompressedSkeleton, Problem};
use super::register::{self, YawFit};
use super::spheres::{ShortestPaths, Sphere};
use super::{any_perpendicular, EmbedError, EmbedParams, Medial, AUTO_BUDGET_SCALE, MIN_INLIERS};
use crate::types::{MotionSkeleton, M3, V3};

/// One orientation's embedding.
pub(super) struct Oriented {
    pub(super) active: Vec<bool>,
    pub(super) embedded: Vec<V3>,
    pub(super) given: Vec<V3>,
    pub(super) penalty: f64,
    pub(super) count: usize,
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

/// Yaw of orientation variant `v` about up: `v mod 4` quarter turns.
pub(super) fn yaw_of(v: usize) -> f64 {
    (v % 4) as f64 * std::f64::consts::FRAC_PI_2
}

/// The winning orientation: its variant, its embedding and the expansions of the searches that finished.
pub(super) struct Chosen {
    pub(super) orientation: usize,
    pub(super) o: Oriented,
    pub(super) expansions: usize,
}

/// Step 3: the registered orientation (`register`, with a fit that leaves most of the captured surface on the
/// target); the yaw search when there is none or nothing embeds in it. Returns the registration used.
pub(super) fn orient_and_embed(
    skel: &MotionSkeleton,
    p: &EmbedParams,
    eye: Option<&V3>,
    npos: &[V3],
    med: &Medial,
    base: &M3,
    tgt_up: &V3,
) -> Result<(Option<YawFit>, Chosen), EmbedError> {
    let perp = any_perpendicular(tgt_up);
    let mirror = M3::identity() - 2.0 * perp * perp.transpose();
    let fit = if p.register {
        // A fit that leaves most of the captured surface off the target is no orientation estimate.
        register::orient_capture(
            &skel.rest_vertices,
            base,
            eye.filter(|_| p.register_camera),
            npos,
            tgt_up,
            &med.df,
        )
        .filter(|f| f.inliers >= MIN_INLIERS)
    } else {
        None
    };
    let search = |variants: &[(usize, M3)], placed: Option<&YawFit>| {
        search_orientations(skel, p, med, base, variants, placed)
    };
    // The registered orientation; the yaw search when there is none or nothing embeds in it.
    let (fit, chosen) = match fit {
        Some(f) => {
            let m = *nalgebra::Rotation3::from_axis_angle(&Unit::new_normalize(*tgt_up), f.yaw)
                .matrix()
                * base;
            let placed = (p.placement == "registered").then_some(&f);
            match search(&[(0, m)], placed) {
                Ok(r) => (Some(f), r),
                Err(e) => {
                    log::debug!("embed: registered orientation failed ({e}); yaw search");
                    (None, search(&yaw_variants(p, tgt_up, base, &mirror), None)?)
                }
            }
        }
        None => (None, search(&yaw_variants(p, tgt_up, base, &mirror), None)?),
    };
    log::debug!(
        "embed: chosen orientation {}{}, {} of {} joints, penalty {:.3}",
        chosen.orientation,
        if fit.is_some() { " (registered)" } else { "" },
        chosen.o.count,
        skel.joints.len(),
        chosen.o.penalty
    );
    Ok((fit, chosen))
}

/// Orientation variants of the yaw search: (report index, rotation), 0/90/180/270° about up, then mirrored
/// (8 with `yaw_search`, else the base orientation alone).
fn yaw_variants(p: &EmbedParams, tgt_up: &V3, base: &M3, mirror: &M3) -> Vec<(usize, M3)> {
    (0..if p.yaw_search { 8 } else { 1 })
        .map(|v| {
            let yaw =
                *nalgebra::Rotation3::from_axis_angle(&Unit::new_normalize(*tgt_up), yaw_of(v))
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
}

type Results = Vec<(usize, Result<Oriented, EmbedError>)>;

/// Stages 1 and 2 over a set of orientations; the variant with the most embedded joints, then the lowest
/// penalty.
fn search_orientations(
    skel: &MotionSkeleton,
    p: &EmbedParams,
    med: &Medial,
    base: &M3,
    variants: &[(usize, M3)],
    placed: Option<&YawFit>,
) -> Result<Chosen, EmbedError> {
    let anchor = if placed.is_some() {
        p.anchor_prior
    } else {
        0.0
    };
    let givens = place_variants(skel, p, med, base, variants, placed);
    // Stage 1: the full skeleton in every orientation, first with an eighth of the expansion cap (a good
    // orientation usually matches quickly), then with the whole cap if none matched.
    let run = |cap: usize| -> Results {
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
                        &med.sph,
                        &med.adj,
                        &med.paths,
                        &q,
                        None,
                        1,
                        anchor,
                    ),
                )
            })
            .collect()
    };
    let mut results = run((p.max_expansions / 8).max(100).min(p.max_expansions));
    if !full_found(&results) {
        results = run(p.max_expansions);
    }
    // Stage 2: when no orientation matched the whole skeleton, continue partial matching on the
    // `keep_orientations` that got furthest.
    let mut last_err: Option<EmbedError> = None;
    let results = if full_found(&results) {
        results
    } else {
        match_partially(skel, p, med, results, anchor, &mut last_err)
    };
    pick_best(results, last_err)
}

/// Where each orientation variant's joints start: where the registration put the captured surface
/// (`placed`), else scaled to the medial structure's extent and centred on it (placement `bbox`).
fn place_variants(
    skel: &MotionSkeleton,
    p: &EmbedParams,
    med: &Medial,
    base: &M3,
    variants: &[(usize, M3)],
    placed: Option<&YawFit>,
) -> Vec<(usize, Vec<V3>)> {
    let nj = skel.joints.len();
    let centroid = skel.joints.iter().sum::<V3>() / nj as f64;
    variants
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
                p.skeleton_fill * med.cside / qside
            } else {
                1.0
            };
            let qmid = (qlo + qhi) * 0.5;
            (v, q.iter().map(|x| (x - qmid) * sc + med.cmid).collect())
        })
        .collect()
}

fn full_found(r: &[(usize, Result<Oriented, EmbedError>)]) -> bool {
    r.iter().any(|(_, r)| r.as_ref().is_ok_and(|o| o.finished))
}

/// Stage 2: partial matching continued on the `keep_orientations` that got furthest in stage 1.
fn match_partially(
    skel: &MotionSkeleton,
    p: &EmbedParams,
    med: &Medial,
    results: Results,
    anchor: f64,
    last_err: &mut Option<EmbedError>,
) -> Results {
    let mut ok: Vec<(usize, Oriented)> = Vec::new();
    for (v, r) in results {
        match r {
            Ok(o) => ok.push((v, o)),
            Err(e) => *last_err = Some(e),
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
                    &med.sph,
                    &med.adj,
                    &med.paths,
                    p,
                    Some(o),
                    usize::MAX,
                    anchor,
                ),
            )
        })
        .collect()
}

/// The finished variant with the most embedded joints, then the lowest penalty.
fn pick_best(results: Results, mut last_err: Option<EmbedError>) -> Result<Chosen, EmbedError> {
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
    let (orientation, o) =
        best.ok_or_else(|| EmbedError::NothingEmbedded(last_err.map(Box::new)))?;
    Ok(Chosen {
        orientation,
        o,
        expansions,
    })
}

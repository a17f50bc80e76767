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
mod orient;
pub mod penalty;
pub mod refine;
pub mod register;
pub mod spheres;

use nalgebra::Unit;
use t4d_runtime::prelude::*;

use crate::types::{Camera, Mesh, MotionSkeleton, Rig, M3, V3};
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
    validate_skeleton(skel)?;
    validate_mesh(target, "target")?;
    let nj = skel.joints.len();
    let src_up = parse_axis(&p.source_up)?;
    let tgt_up = parse_axis(&p.target_up)?;

    let t0 = std::time::Instant::now();
    let tick = |what: &str| log::debug!("embed: {what} at {:.3} s", t0.elapsed().as_secs_f64());
    let norm = weld_and_normalise(target)?;
    let med = medial_structure(&norm, p, &tick)?;

    // 3. Orientations of the skeleton.
    let base = align(&src_up, &tgt_up);
    let (fit, chosen) = orient::orient_and_embed(skel, p, eye, &norm.npos, &med, &base, &tgt_up)?;
    let orient::Chosen {
        orientation,
        mut o,
        expansions,
    } = chosen;

    tick("discrete embedding");
    // Only a registered orientation gives source bones that point the right way; after the yaw search they may
    // not (the Fox was once turned by 177°), and filling would put limbs into other limbs.
    if p.fill_dropped && fit.is_some() {
        let mut placed = fill::Placed {
            parents: &skel.parents,
            active: &mut o.active,
            embedded: &mut o.embedded,
        };
        let filled = fill::fill_dropped(&mut placed, &o.given, &med.df, &med.samples);
        o.count += filled;
        log::debug!(
            "fill_dropped: {filled} joints put back, {} of {nj} embedded",
            o.count
        );
    }
    let act = refine_embedded(skel, p, &med, &mut o)?;

    tick("refinement");
    let rig = rig_with_weights(
        skel,
        target,
        p,
        &norm,
        &act,
        &o,
        fit.as_ref(),
        &base,
        &tgt_up,
    )?;
    tick("bone heat");
    let report = EmbedReport {
        joints_embedded: act.len(),
        joints_total: nj,
        penalty: o.penalty,
        orientation,
        yaw_deg: match &fit {
            Some(f) => f.yaw.to_degrees(),
            None => orient::yaw_of(orientation).to_degrees(),
        },
        register_residual: fit.as_ref().map_or(0.0, |f| f.residual.sqrt() / 0.9),
        register_inliers: fit.as_ref().map_or(0.0, |f| f.inliers),
        spheres: med.sph.len(),
        expansions,
    };
    Ok((rig, report))
}

/// Check a source skeleton: joints, one parent each, finite, one tree.
fn validate_skeleton(skel: &MotionSkeleton) -> Result<(), EmbedError> {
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
    Ok(())
}

/// Step 1: the target welded by position, normalised so its largest side is 0.9 (`npos` = (v − lo) · s).
struct Normalised {
    welded: Mesh,
    lo: V3,
    s: f64,
    npos: Vec<V3>,
}

/// Step 1: weld, normalise. Every component counts: a character built of separate pieces (RobotExpressive: 63)
/// is the union of their interiors.
fn weld_and_normalise(target: &Mesh) -> Result<Normalised, EmbedError> {
    let (welded, _) = crate::geom::weld(target, 1e-7);
    let (pos, tris) = (&welded.positions, &welded.triangles);
    let (lo, hi) = crate::geom::bbox(pos).ok_or(EmbedError::NoFiniteVertices)?;
    let side = (hi - lo).max();
    if side <= 0.0 || tris.is_empty() {
        return Err(EmbedError::Degenerate);
    }
    let s = 0.9 / side;
    let npos: Vec<V3> = pos.iter().map(|v| (v - lo) * s).collect();
    Ok(Normalised {
        welded,
        lo,
        s,
        npos,
    })
}

/// Step 2: the medial structure of the normalised target.
struct Medial {
    df: DistanceField,
    /// Medial samples (where the field's gradients disagree).
    samples: Vec<Sphere>,
    /// The packed spheres, their graph and its all-pairs shortest paths.
    sph: Vec<Sphere>,
    adj: Vec<Vec<u32>>,
    paths: ShortestPaths,
    /// The sphere centres' largest side (the medial extent, the unit of the priors) and their bbox's centre.
    cside: f64,
    cmid: V3,
}

/// Step 2: distance field, medial spheres, graph.
fn medial_structure(
    norm: &Normalised,
    p: &EmbedParams,
    tick: &dyn Fn(&str),
) -> Result<Medial, EmbedError> {
    let df = DistanceField::build(&norm.npos, &norm.welded.triangles, p.grid_res)?;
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
    Ok(Medial {
        df,
        samples,
        sph,
        adj,
        paths,
        cside,
        cmid,
    })
}

/// Step 4: refinement over the embedded joints; returns them (the rig's joints, in source order).
fn refine_embedded(
    skel: &MotionSkeleton,
    p: &EmbedParams,
    med: &Medial,
    o: &mut orient::Oriented,
) -> Result<Vec<usize>, EmbedError> {
    let nj = skel.joints.len();
    let act: Vec<usize> = (0..nj).filter(|&j| o.active[j]).collect();
    let bones: Vec<(usize, usize)> = act
        .iter()
        .filter_map(|&j| skel.parents[j].map(|pp| (j, pp as usize)))
        .collect();
    let medial_pts: Vec<V3> = med.samples.iter().map(|s| s.center).collect();
    let mut refiner = refine::Refiner::new(&med.df, medial_pts, bones, &o.given)?;
    // The medial extent (the sphere centres' largest side), the unit of the search's priors too.
    let extent = med.cside;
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
    Ok(act)
}

/// Step 5: back to the target's frame, weights by bone heat; where the target was seen, with the captured surface's
/// own weights as its source term (captured_weights.rs).
#[allow(clippy::too_many_arguments)]
fn rig_with_weights(
    skel: &MotionSkeleton,
    target: &Mesh,
    p: &EmbedParams,
    norm: &Normalised,
    act: &[usize],
    o: &orient::Oriented,
    fit: Option<&register::YawFit>,
    base: &M3,
    tgt_up: &V3,
) -> Result<Rig, EmbedError> {
    let (lo, s) = (norm.lo, norm.s);
    let mut rig_index = vec![u32::MAX; skel.joints.len()];
    for (r, &j) in act.iter().enumerate() {
        rig_index[j] = r as u32;
    }
    let joints: Vec<V3> = act.iter().map(|&j| o.embedded[j] / s + lo).collect();
    let parents: Vec<Option<u32>> = act
        .iter()
        .map(|&j| skel.parents[j].map(|pp| rig_index[pp as usize]))
        .collect();
    let prior = match (fit, p.captured_weights > 0.0) {
        (Some(f), true) if skel.weights.len() == skel.rest_vertices.len() => {
            let r = *nalgebra::Rotation3::from_axis_angle(&Unit::new_normalize(*tgt_up), f.yaw)
                .matrix();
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
    Ok(Rig {
        mesh: target.clone(),
        joints,
        parents,
        source_joint: act.iter().map(|&j| j as u32).collect(),
        embedded: o.active.clone(),
        weights,
    })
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
pub(crate) mod test_meshes;

#[cfg(test)]
mod tests;

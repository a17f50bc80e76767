//! Correspondences of the data terms: the frame's point cloud prepared for closest-point queries ([`Target`]:
//! kd-trees, estimated normals), the normal gate, and the forward, backward and free-space correspondences.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::SymmetricEigen;
use rayon::prelude::*;
use t4d_runtime::prelude::*;

use super::normal_search::NormalSearch;
use super::{validate_cloud, visibility, NicpParams, NodeTransforms, Problem};
use crate::types::{Camera, PointCloud, M3, V3};

/// A frame's point cloud prepared for closest-point queries.
pub struct Target<'a> {
    pub(super) points: &'a [V3],
    normals: Vec<V3>,
    /// Whether the normals have a consistent orientation (given, or estimated and turned to the camera).
    oriented: bool,
    tree: ImmutableKdTree<f64, 3>,
    /// The normal-augmented search (oriented normals and κ > 0 only).
    normal_search: Option<NormalSearch>,
    /// The frame's depth image (occlusion gate, free-space term); see [`Target::with_view`].
    view: Option<visibility::DepthView>,
}

impl<'a> Target<'a> {
    pub fn new(
        cloud: &'a PointCloud,
        camera_center: Option<V3>,
        frame: usize,
        normal_search: f64,
    ) -> Result<Self, NodeError> {
        validate_cloud(frame, cloud)?;
        let pts: Vec<[f64; 3]> = cloud.points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&pts)
            .map_err(|e| NodeError::invalid(format!("kd-tree of frame {frame}: {e:?}")))?;
        let (normals, oriented) = if cloud.normals.len() == cloud.points.len() {
            (cloud.normals.clone(), true)
        } else {
            estimate_normals(&cloud.points, &tree, camera_center)
        };
        let normal_search = if oriented && normal_search > 0.0 {
            Some(
                NormalSearch::new(&cloud.points, &normals, normal_search).map_err(|e| {
                    NodeError::invalid(format!("6-D kd-tree of frame {frame}: {e:?}"))
                })?,
            )
        } else {
            None
        };
        Ok(Target {
            points: &cloud.points,
            normals,
            oriented,
            tree,
            normal_search,
            view: None,
        })
    }

    /// Rebuild the frame's depth image from the cloud's pixels, for the occlusion gate and the free-space term
    /// (no effect without a camera or pixel indices).
    pub fn with_view(mut self, cloud: &PointCloud, camera: Option<&Camera>) -> Self {
        self.view = camera.and_then(|c| visibility::DepthView::new(cloud, c));
        self
    }

    /// Closest point in position + κ·normal space to `p` with (target-oriented) normal `n` ([`NormalSearch`]);
    /// plain closest point without the normal search or a normal. None when it is farther than `gate`.
    pub(super) fn nearest_with_normal(
        &self,
        p: &V3,
        n: Option<V3>,
        gate: f64,
    ) -> Option<(usize, f64)> {
        match (&self.normal_search, n) {
            (Some(s), Some(n)) if n.norm_squared() > 0.0 => s.nearest(self.points, p, &n, gate),
            _ => match self.nearest(p) {
                (_, d) if d > gate => None,
                c => Some(c),
            },
        }
    }

    pub(super) fn nearest(&self, p: &V3) -> (usize, f64) {
        let r = self
            .tree
            .query(&[p.x, p.y, p.z])
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        (r.item as usize, r.distance.max(0.0).sqrt())
    }
}

/// PCA normals over the 10 nearest points, turned toward the camera when its centre is known.
fn estimate_normals(
    points: &[V3],
    tree: &ImmutableKdTree<f64, 3>,
    camera_center: Option<V3>,
) -> (Vec<V3>, bool) {
    let k = NonZeroUsize::new(10.min(points.len()).max(1)).unwrap_or(NonZeroUsize::MIN);
    let normals = points
        .par_iter()
        .map(|p| {
            let nb = tree
                .query(&[p.x, p.y, p.z])
                .nearest_n::<SquaredEuclidean<f64>>(k)
                .execute();
            if nb.len() < 3 {
                return V3::zeros();
            }
            let c = nb.iter().map(|r| points[r.item as usize]).sum::<V3>() / nb.len() as f64;
            let mut cov = M3::zeros();
            for r in &nb {
                let d = points[r.item as usize] - c;
                cov += d * d.transpose();
            }
            let eig = SymmetricEigen::new(cov);
            let mut i = 0;
            for j in 1..3 {
                if eig.eigenvalues[j] < eig.eigenvalues[i] {
                    i = j;
                }
            }
            let mut n: V3 = eig.eigenvectors.column(i).into_owned();
            if let Some(cc) = camera_center {
                if n.dot(&(cc - p)) < 0.0 {
                    n = -n;
                }
            }
            n
        })
        .collect();
    (normals, camera_center.is_some())
}

impl<'a> Problem<'a> {
    /// Decide the sign between the source normals and the (oriented) normals of the source frame's cloud.
    pub fn orient_normals(&mut self, target: &Target, max_distance: f64) {
        self.normal_sign = None;
        if !target.oriented {
            return;
        }
        let (mut agree, mut disagree) = (0usize, 0usize);
        for s in &self.samples {
            let (i, d) = target.nearest(&s.rest);
            if d > max_distance {
                continue;
            }
            let c = s.normal.dot(&target.normals[i]);
            if c > 0.5 {
                agree += 1;
            } else if c < -0.5 {
                disagree += 1;
            }
        }
        let tot = agree + disagree;
        if tot >= 10 {
            let f = agree as f64 / tot as f64;
            if f > 0.75 {
                self.normal_sign = Some(1.0);
            } else if f < 0.25 {
                self.normal_sign = Some(-1.0);
            }
        }
    }

    /// The sign between source and frame normals to compare with (None: compare |cos|).
    fn sign_for(&self, target: &Target) -> Option<f64> {
        if target.oriented {
            self.normal_sign
        } else {
            None
        }
    }

    /// Closest-point correspondences with distance / normal gating and Huber weights.
    pub(super) fn correspond(
        &self,
        target: &Target,
        x: &NodeTransforms,
        p: &NicpParams,
    ) -> Vec<Option<Corr>> {
        self.correspond_at(target, &self.deformed_samples(x), p)
    }

    /// [`Problem::correspond`] for already deformed samples `def` (position, normal).
    pub(super) fn correspond_at(
        &self,
        target: &Target,
        def: &[(V3, V3)],
        p: &NicpParams,
    ) -> Vec<Option<Corr>> {
        let sign = self.sign_for(target);
        let gate = NormalGate::new(sign, p);
        let view = target.view.as_ref().filter(|_| p.occlusion_gate);
        def.par_iter()
            .with_min_len(256)
            .map(|(v, n)| {
                if view.is_some_and(|view| view.hides(v, p.visibility_margin)) {
                    return None;
                }
                let (i, d) = target.nearest_with_normal(v, sign.map(|s| s * n), p.max_distance)?;
                gate.corr(target.points[i], target.normals[i], n, d, p.huber)
            })
            .collect()
    }

    /// Forward and backward correspondences at `x` (the samples deformed once, both searches in parallel) and the
    /// per-edge ARAP weights they imply.
    pub(super) fn correspondences(
        &self,
        target: &Target,
        x: &NodeTransforms,
        p: &NicpParams,
    ) -> Corrs {
        self.correspondences_from(target, x, None, p)
    }

    /// [`Problem::correspondences`] with the island anchors' reference pose: the frame's starting pose `from`
    /// when `island_body_from_previous` is set (None: frame 0's).
    pub(super) fn correspondences_from(
        &self,
        target: &Target,
        x: &NodeTransforms,
        from: Option<&NodeTransforms>,
        p: &NicpParams,
    ) -> Corrs {
        let def = self.deformed_samples(x);
        let ((fwd, back), free) = rayon::join(
            || {
                rayon::join(
                    || self.correspond_at(target, &def, p),
                    || self.correspond_backward(target, &def, p),
                )
            },
            || self.correspond_free_space(target, &def, p),
        );
        Corrs {
            arap: self.arap_weights(&fwd, p),
            anchors: self.island_anchors(
                x,
                from.filter(|_| p.island_body_from_previous),
                &fwd,
                self.island_visibility(target, &def, p).as_deref(),
                p,
            ),
            back,
            free,
            fwd,
        }
    }

    /// Per component of the graph: the depth-tested visible fraction of its camera-facing samples (not hidden behind
    /// the observed surface; 1 without any such sample: nothing says it is hidden), for `island_visibility`. A part
    /// lost in free space is not hidden. None when it is off, no anchors are wanted, or the frame has no view.
    pub(super) fn island_visibility(
        &self,
        target: &Target,
        def: &[(V3, V3)],
        p: &NicpParams,
    ) -> Option<Vec<f64>> {
        if !p.island_visibility || p.w_island_body <= 0.0 || self.n_components < 2 {
            return None;
        }
        let view = target.view.as_ref()?;
        let seen: Vec<Option<bool>> = def
            .par_iter()
            .with_min_len(256)
            .map(|(v, n)| {
                if !view.faces_camera(v, n) {
                    return None;
                }
                Some(!view.hides(v, p.visibility_margin))
            })
            .collect();
        let (s, a) = self.node_support_by(|i| seen[i]);
        let (cs, ca) = self.component_support(&s, &a);
        Some(
            cs.iter()
                .zip(&ca)
                .map(|(s, a)| if *a > 0.0 { s / a } else { 1.0 })
                .collect(),
        )
    }

    /// Free-space correspondences ([`visibility`]): every sample the frame's camera would have seen where it saw
    /// nothing (in front of the observed depth, or outside the silhouette) is pulled to the nearest place it may
    /// be, along the pull's direction; Huber-weighted, no distance gate. `psi` carries `w_free_space`.
    fn correspond_free_space(
        &self,
        target: &Target,
        def: &[(V3, V3)],
        p: &NicpParams,
    ) -> Vec<(u32, Corr)> {
        let Some(view) = target.view.as_ref().filter(|_| p.w_free_space > 0.0) else {
            return Vec::new();
        };
        def.par_iter()
            .enumerate()
            .with_min_len(256)
            .filter_map(|(i, (v, _))| {
                match view.classify(v, p.visibility_margin, p.silhouette_margin_px) {
                    visibility::Seen::FreeSpace { q } => {
                        let d = (q - v).norm();
                        let m = (q - v).try_normalize(1e-12)?;
                        let psi = if d <= p.huber { 1.0 } else { p.huber / d };
                        Some((
                            i as u32,
                            Corr {
                                q,
                                m,
                                psi: psi * p.w_free_space,
                            },
                        ))
                    }
                    _ => None,
                }
            })
            .collect()
    }

    /// Backward correspondences: a strided subset of the frame's points, each matched to its closest deformed
    /// sample (same gates as the forward ones, the frame point's normal in the plane term). `psi` carries the
    /// term's weight relative to the forward term.
    fn correspond_backward(
        &self,
        target: &Target,
        def: &[(V3, V3)],
        p: &NicpParams,
    ) -> Vec<(u32, Corr)> {
        if p.w_backward <= 0.0 || def.is_empty() || target.points.is_empty() {
            return Vec::new();
        }
        let pts: Vec<[f64; 3]> = def.iter().map(|(v, _)| [v.x, v.y, v.z]).collect();
        let Ok(tree) = ImmutableKdTree::<f64, 3>::new_from_slice(&pts) else {
            return Vec::new();
        };
        let gate = NormalGate::new(self.sign_for(target), p);
        let stride = (target.points.len() / p.backward_samples.max(1)).max(1);
        let n_back = target.points.len().div_ceil(stride);
        let scale = p.w_backward * self.samples.len() as f64 / n_back.max(1) as f64;
        (0..target.points.len())
            .into_par_iter()
            .step_by(stride)
            .filter_map(|j| {
                let q = target.points[j];
                let r = tree
                    .query(&[q.x, q.y, q.z])
                    .nearest_one::<SquaredEuclidean<f64>>()
                    .execute();
                let d = r.distance.max(0.0).sqrt();
                if d > p.max_distance * p.backward_gate || d < p.backward_min_spacing * self.spacing
                {
                    return None;
                }
                let (_, n) = def[r.item as usize];
                let c = gate.corr(q, target.normals[j], &n, d, p.huber)?;
                Some((
                    r.item,
                    Corr {
                        psi: c.psi * scale,
                        ..c
                    },
                ))
            })
            .collect()
    }
}

/// The normal-compatibility test shared by forward and backward correspondences.
struct NormalGate {
    sign: Option<f64>,
    cos_max: f64,
}

impl NormalGate {
    fn new(sign: Option<f64>, p: &NicpParams) -> Self {
        NormalGate {
            sign,
            cos_max: p.max_normal_angle_deg.to_radians().cos(),
        }
    }

    /// The correspondence to frame point `q` (normal `m`) of a sample with normal `n` at distance `d`, unless the
    /// normals disagree; Huber-weighted with threshold `huber`.
    fn corr(&self, q: V3, m: V3, n: &V3, d: f64, huber: f64) -> Option<Corr> {
        if n.norm_squared() > 0.0 && m.norm_squared() > 0.0 {
            let c = n.dot(&m) / m.norm();
            let c = match self.sign {
                Some(s) => s * c,
                None => c.abs(),
            };
            if c < self.cos_max {
                return None;
            }
        }
        Some(Corr {
            q,
            m: m.try_normalize(1e-12).unwrap_or_else(V3::zeros),
            psi: if d <= huber { 1.0 } else { huber / d },
        })
    }
}

/// Forward correspondences (one per sample, if any) and backward ones (sample, correspondence).
pub(super) struct Corrs {
    pub(super) fwd: Vec<Option<Corr>>,
    pub(super) back: Vec<(u32, Corr)>,
    /// Free-space pulls (sample, correspondence); empty unless `w_free_space` > 0 and the frame has a view.
    pub(super) free: Vec<(u32, Corr)>,
    /// ARAP weight per edge.
    pub(super) arap: Vec<f64>,
    /// Island anchors (node, target translation, weight): `w ‖t_node − target‖²` (see
    /// [`Problem::island_anchors`]); empty unless `w_island_body` > 0 and the graph has islands.
    pub(super) anchors: Vec<(u32, V3, f64)>,
}

#[derive(Clone, Copy, Debug)]
pub(super) struct Corr {
    pub(super) q: V3,
    pub(super) m: V3,
    pub(super) psi: f64,
}

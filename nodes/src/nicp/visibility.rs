//! What the depth camera saw of each tracked sample: the frame's depth image rebuilt from its point cloud
//! (every point keeps its pixel), for two optional additions to NICP's Eq. 4 (issue 12, tracking):
//!
//! - an **occlusion gate**: a sample behind the observed surface (farther along its camera ray than every depth
//!   within `NEIGHBOURHOOD` pixels, by more than a margin) is hidden in this frame, so its closest point, on
//!   whatever occludes it, is not its counterpart. Without a correspondence it counts as unseen, and the
//!   visibility-aware stiffness keeps its shape;
//! - a **free-space term**: a sample the camera would have seen but did not — in front of the observed surface
//!   (nearer than every depth around its pixel, by more than the margin), or projecting outside the object's
//!   silhouette — is pulled onto the observed depth along its own ray, or sideways onto the nearest silhouette
//!   pixel at its own depth. Unlike closest points, this pull has no distance gate, so a limb left behind in
//!   empty space by fast motion is still told where it cannot be. The same constraint is used by articulated
//!   trackers ("the body cannot occupy free space", Ganapathi et al., ECCV 2012) and by SurfelWarp's foreground
//!   mask term.
//!
//! The depth tests compare against the minimum / maximum depth of a small pixel neighbourhood so that samples
//! near a depth edge (a near leg in front of the far one) are not misread as in front of the far surface.

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::types::{Camera, PointCloud, M3, V3};

/// Half size (pixels) of the neighbourhood whose depth range a sample is compared with.
pub const NEIGHBOURHOOD: i64 = 2;

/// Where a sample is relative to what the camera saw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Seen {
    /// On the observed surface (within the margin), or unknown (behind the camera, no image data).
    Consistent,
    /// Behind the observed surface: hidden in this frame.
    Occluded,
    /// Where the camera saw empty space: `q` is the nearest place it may be (world frame).
    FreeSpace { q: V3 },
}

/// A frame's depth image in the camera frame, with its silhouette's pixel index.
pub struct DepthView {
    /// World → camera (the inverse of `cam_to_world`), linear part and translation.
    w2c: (M3, V3),
    /// Camera → world.
    c2w: (M3, V3),
    /// World units per camera unit (cube root of |det| of `cam_to_world`'s linear part).
    scale: f64,
    cam: Camera,
    /// Minimum and maximum observed depth (camera z) over each pixel's neighbourhood; 0 / 0 without data.
    near: Vec<f32>,
    far: Vec<f32>,
    /// Silhouette pixels (u, v) and their 2-D tree.
    mask: Vec<[f64; 2]>,
    mask_tree: ImmutableKdTree<f64, 2>,
}

impl DepthView {
    /// The view of `cloud` through `cam`; None when the cloud has no pixel indices, the camera is singular or the
    /// silhouette is empty.
    pub fn new(cloud: &PointCloud, cam: &Camera) -> Option<Self> {
        let (w, h) = (cam.width as usize, cam.height as usize);
        if cloud.pixel.len() != cloud.points.len() || cloud.points.is_empty() || w * h == 0 {
            return None;
        }
        let m = &cam.cam_to_world;
        let lin: M3 = m.fixed_view::<3, 3>(0, 0).into_owned();
        let t: V3 = m.fixed_view::<3, 1>(0, 3).into_owned();
        let inv = lin.try_inverse()?;
        let det = lin.determinant().abs();
        if !(det.is_finite() && det > 0.0) {
            return None;
        }
        let w2c = (inv, -(inv * t));
        let mut depth = vec![0f32; w * h];
        let mut mask = Vec::with_capacity(cloud.points.len());
        for (p, &px) in cloud.points.iter().zip(&cloud.pixel) {
            let px = px as usize;
            if px >= w * h {
                return None;
            }
            let c = w2c.0 * p + w2c.1;
            if c.z > 0.0 && c.z.is_finite() {
                depth[px] = c.z as f32;
                mask.push([(px % w) as f64, (px / w) as f64]);
            }
        }
        if mask.is_empty() {
            return None;
        }
        let (near, far) = neighbourhood_range(&depth, w, h, NEIGHBOURHOOD);
        let mask_tree = ImmutableKdTree::new_from_slice(&mask).ok()?;
        Some(DepthView {
            w2c,
            c2w: (lin, t),
            scale: det.cbrt(),
            cam: cam.clone(),
            near,
            far,
            mask,
            mask_tree,
        })
    }

    /// Whether a surface point `v` with normal `n` (world frame) faces the camera.
    pub fn faces_camera(&self, v: &V3, n: &V3) -> bool {
        n.dot(&(self.c2w.1 - v)) > 0.0
    }

    /// Whether the world point `v` lies behind the observed surface (by more than `margin`): hidden in this frame.
    pub fn hides(&self, v: &V3, margin: f64) -> bool {
        self.classify(v, margin, f64::INFINITY) == Seen::Occluded
    }

    /// Classify the world point `v`: `margin` (world units) is the depth tolerance, `silhouette_px` how far
    /// (pixels) outside the silhouette a projection may fall before it counts as free space.
    pub fn classify(&self, v: &V3, margin: f64, silhouette_px: f64) -> Seen {
        let c = self.w2c.0 * v + self.w2c.1;
        if c.z.is_nan() || c.z <= 1e-9 {
            return Seen::Consistent;
        }
        let (u, vv, z) = self.cam.project(&c);
        let m = margin / self.scale;
        let (w, h) = (self.cam.width as i64, self.cam.height as i64);
        let (iu, iv) = (u.round() as i64, vv.round() as i64);
        if (0..w).contains(&iu) && (0..h).contains(&iv) {
            let i = (iv * w + iu) as usize;
            let (near, far) = (self.near[i] as f64, self.far[i] as f64);
            if far > 0.0 {
                if z > far + m {
                    return Seen::Occluded;
                }
                if z < near - m {
                    // Onto the nearest observed depth along its own ray.
                    let q = c * (near / z);
                    return Seen::FreeSpace {
                        q: self.c2w.0 * q + self.c2w.1,
                    };
                }
                return Seen::Consistent;
            }
        }
        // Outside the silhouette: onto the nearest silhouette pixel, at the sample's own depth.
        let r = self
            .mask_tree
            .query(&[u, vv])
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        if r.distance.max(0.0).sqrt() <= silhouette_px {
            return Seen::Consistent;
        }
        let [mu, mv] = self.mask[r.item as usize];
        let q = self.cam.back_project(mu, mv, z);
        Seen::FreeSpace {
            q: self.c2w.0 * q + self.c2w.1,
        }
    }
}

/// Per pixel, the minimum and maximum non-zero depth over the (2r+1)² neighbourhood (0 / 0 without any).
fn neighbourhood_range(depth: &[f32], w: usize, h: usize, r: i64) -> (Vec<f32>, Vec<f32>) {
    // Separable: rows, then columns (min and max of non-zero values).
    let pass = |src: &[(f32, f32)], w: usize, h: usize, along_x: bool| -> Vec<(f32, f32)> {
        let mut out = vec![(0f32, 0f32); w * h];
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let (mut lo, mut hi) = (f32::INFINITY, 0f32);
                for d in -r..=r {
                    let (xx, yy) = if along_x { (x + d, y) } else { (x, y + d) };
                    if xx < 0 || yy < 0 || xx >= w as i64 || yy >= h as i64 {
                        continue;
                    }
                    let (a, b) = src[yy as usize * w + xx as usize];
                    if b > 0.0 {
                        lo = lo.min(a);
                        hi = hi.max(b);
                    }
                }
                if hi > 0.0 {
                    out[y as usize * w + x as usize] = (lo, hi);
                }
            }
        }
        out
    };
    let start: Vec<(f32, f32)> = depth.iter().map(|&d| (d, d)).collect();
    let rows = pass(&start, w, h, true);
    let both = pass(&rows, w, h, false);
    both.into_iter().unzip()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::M4;

    /// A 20×20 camera at the origin looking down +z, and a square patch of 10×10 pixels at depth 2.
    fn patch() -> (PointCloud, Camera) {
        let cam = Camera {
            width: 20,
            height: 20,
            fx: 10.0,
            fy: 10.0,
            cx: 10.0,
            cy: 10.0,
            cam_to_world: M4::identity(),
        };
        let mut cloud = PointCloud::default();
        for v in 5..15u32 {
            for u in 5..15u32 {
                cloud.points.push(cam.back_project(u as f64, v as f64, 2.0));
                cloud.pixel.push(v * 20 + u);
            }
        }
        (cloud, cam)
    }

    #[test]
    fn samples_on_behind_in_front_of_and_beside_the_surface() {
        let (cloud, cam) = patch();
        let view = DepthView::new(&cloud, &cam).unwrap();
        let on = cam.back_project(10.0, 10.0, 2.0);
        assert_eq!(view.classify(&on, 0.05, 1.5), Seen::Consistent);
        let behind = cam.back_project(10.0, 10.0, 2.5);
        assert_eq!(view.classify(&behind, 0.05, 1.5), Seen::Occluded);
        // In front: pulled along its own ray onto depth 2.
        let front = cam.back_project(12.0, 9.0, 1.5);
        match view.classify(&front, 0.05, 1.5) {
            Seen::FreeSpace { q } => {
                assert!((q - cam.back_project(12.0, 9.0, 2.0)).norm() < 1e-12, "{q}");
            }
            s => panic!("{s:?}"),
        }
        // Beside the silhouette (pixel (18, 10), 4 px right of the last column 14): onto (14, 10) at its depth.
        let beside = cam.back_project(18.0, 10.0, 2.2);
        match view.classify(&beside, 0.05, 1.5) {
            Seen::FreeSpace { q } => {
                assert!(
                    (q - cam.back_project(14.0, 10.0, 2.2)).norm() < 1e-12,
                    "{q}"
                );
            }
            s => panic!("{s:?}"),
        }
        // Within the silhouette margin, and behind the camera: no constraint.
        let edge = cam.back_project(15.4, 10.0, 2.0);
        assert_eq!(view.classify(&edge, 0.05, 1.5), Seen::Consistent);
        assert_eq!(
            view.classify(&V3::new(0.0, 0.0, -1.0), 0.05, 1.5),
            Seen::Consistent
        );
    }

    /// A depth edge: the left half at depth 1, the right half at depth 3. A sample on the near half's edge that
    /// projects one pixel into the far half is within the neighbourhood's range, not in front of the far surface.
    #[test]
    fn depth_edges_are_not_free_space() {
        let (mut cloud, cam) = patch();
        for (p, &px) in cloud.points.iter_mut().zip(&cloud.pixel) {
            let (u, v) = ((px % 20) as f64, (px / 20) as f64);
            *p = cam.back_project(u, v, if u < 10.0 { 1.0 } else { 3.0 });
        }
        let view = DepthView::new(&cloud, &cam).unwrap();
        let s = cam.back_project(10.0, 10.0, 1.0);
        assert_eq!(view.classify(&s, 0.05, 1.5), Seen::Consistent);
        // Far from the edge, a sample at depth 1 over the far half is in free space.
        let s = cam.back_project(13.0, 10.0, 1.0);
        assert!(matches!(
            view.classify(&s, 0.05, 1.5),
            Seen::FreeSpace { .. }
        ));
    }

    /// A scaled, moved world frame: the margin is in world units and the pull lands on the world surface.
    #[test]
    fn world_frame_with_scale() {
        let (cloud_cam, mut cam) = patch();
        let mut m = M4::identity() * 3.0;
        m[(3, 3)] = 1.0;
        m[(0, 3)] = 5.0;
        cam.cam_to_world = m;
        let to_world = |p: V3| p * 3.0 + V3::new(5.0, 0.0, 0.0);
        let cloud = PointCloud {
            points: cloud_cam.points.iter().map(|&p| to_world(p)).collect(),
            normals: Vec::new(),
            pixel: cloud_cam.pixel.clone(),
        };
        let view = DepthView::new(&cloud, &cam).unwrap();
        // 0.1 camera units behind = 0.3 world units: occluded at margin 0.2, consistent at margin 0.4.
        let s = to_world(cam.back_project(10.0, 10.0, 2.1));
        assert_eq!(view.classify(&s, 0.2, 1.5), Seen::Occluded);
        assert_eq!(view.classify(&s, 0.4, 1.5), Seen::Consistent);
        let s = to_world(cam.back_project(10.0, 10.0, 1.5));
        match view.classify(&s, 0.2, 1.5) {
            Seen::FreeSpace { q } => {
                assert!((q - to_world(cam.back_project(10.0, 10.0, 2.0))).norm() < 1e-9)
            }
            s => panic!("{s:?}"),
        }
    }

    #[test]
    fn no_view_without_pixels() {
        let (mut cloud, cam) = patch();
        cloud.pixel.clear();
        assert!(DepthView::new(&cloud, &cam).is_none());
    }
}

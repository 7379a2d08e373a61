//! Greedy Box Seeker and Greedy Box Oracle (FnP paper section 3.2).
//!
//! For every 2D box: crop its frustum points, take a depth window from the
//! quantiles of their camera depth, build the frustum solid between the two
//! depths, place `k_d` sample points from its near to its far face, and at
//! each put the class anchor at every heading and scale. Each candidate is
//! moved so that its soft-nearest corner (softmin of corner range from the
//! LiDAR origin) sits on the sample point: the sample is the visible *front*
//! of the object, the box extends away from the sensor. Candidates beyond the
//! range gate or whose projection overlaps the 2D box by IoU <= `min_iou` are
//! dropped; the rest are scored
//!
//! ```text
//! score_i = density_weight * n_i / max_j n_j + iou_weight * IoU_i
//! ```
//!
//! with `n_i` the frustum points inside candidate i, and the first maximum
//! wins. `../shared/docs/REFERENCE.md` sections 1-2 describe the authors' code
//! that the `reference` parameters reproduce.
//!
//! In `ground` height mode the road returns (points less than
//! `ground_clearance` above the local ground, read off a 0.5 m grid of lowest
//! returns) are left out of the depth window and of the density, and every
//! candidate stands on the ground. `refine` optionally fits the chosen box to
//! its object points afterwards ([`refine`]).
//!
//! Speed: one pass over the sweep projects it into every camera that has
//! boxes; a frustum's candidates are generated a depth step at a time, all
//! shapes at once in f32 SIMD (`candidates.rs`); the density count sorts the
//! frustum points by camera depth (radix sort) and tests groups of candidates
//! only against the points within their depth extent (a box's depth range is
//! that of its corners, since depth is affine), with the SIMD tile kernel of
//! `boxes.rs`; frustums run in parallel, and so do the depth steps of large
//! frustums.

use crate::boxes::{BoxConst, Soa, count_into};
use crate::candidates::{ShapeSet, StepIn, StepOut};
use crate::frustum::{OnImage, on_images, proj_f32};
use crate::iou::rect_iou;
use crate::project::{Projection, rect_and_depths};
use crate::{Error, Proj};
use nalgebra::{Matrix3, Vector3};
use ndarray::ArrayView2;
use rayon::prelude::*;

/// One camera of the rig.
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    pub p: Proj,
    pub width: f64,
    pub height: f64,
}

/// Where the candidates' height comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HeightMode {
    /// The authors': z of the sample point on the (clamped) frustum axis.
    Frustum,
    /// Box bottom on the local ground under the sample point (a low quantile
    /// of the per-cell lowest LiDAR return around it), frustum z where no
    /// ground is seen.
    Ground,
}

/// Every knob of the search (see `fnp.SeekerConfig` for the defaults).
#[derive(Clone, Debug)]
pub struct Params {
    pub depth_steps: usize,
    pub scales: Vec<f64>,
    pub headings: Vec<f64>,
    pub depth_quantiles: (f64, f64),
    pub depth_range: (f64, f64),
    pub max_range: f64,
    pub min_iou: f64,
    pub density_weight: f64,
    pub iou_weight: f64,
    pub clamp_to_points: bool,
    pub inside_margin: f32,
    pub front_temperature: f64,
    pub projection: Projection,
    pub height_mode: HeightMode,
    /// minimum camera depth of a frustum point
    pub crop_near: f64,
    /// ground mode: frustum points less than this above the local ground are
    /// ground returns and take no part in the depth window or the density (m)
    pub ground_clearance: f64,
    /// fit the chosen box to its object points afterwards (see [`refine`])
    pub refine: bool,
}

/// Why a 2D box produced no 3D box.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Reason {
    Ok = 0,
    NoPoints = 1,
    OutOfRange = 2,
    IouGate = 3,
}

/// The seeker's answer for one 2D box.
#[derive(Clone, Copy, Debug)]
pub struct Found {
    pub bbox: [f32; 7],
    /// oracle score of the chosen candidate
    pub score: f32,
    /// its normalised density n / max n
    pub density: f32,
    /// IoU of its projection with the 2D box
    pub iou: f32,
    /// frustum points
    pub n_points: i64,
    /// frustum points inside the chosen box
    pub n_inside: i64,
    /// candidates that passed both gates
    pub n_candidates: i64,
    pub reason: Reason,
}

impl Found {
    fn none(reason: Reason, n_points: usize) -> Self {
        Found {
            bbox: [0.0; 7],
            score: 0.0,
            density: 0.0,
            iou: 0.0,
            n_points: n_points as i64,
            n_inside: 0,
            n_candidates: 0,
            reason,
        }
    }
}

/// numpy's default ("linear") quantile of `v` (reordered in place).
pub fn quantile(v: &mut [f64], q: f64) -> f64 {
    let n = v.len();
    let h = (n - 1) as f64 * q;
    let lo = h.floor() as usize;
    let (_, &mut a, rest) = v.select_nth_unstable_by(lo, f64::total_cmp);
    if lo + 1 >= n || h == lo as f64 {
        return a;
    }
    let b = rest.iter().copied().fold(f64::INFINITY, f64::min);
    a + (h - lo as f64) * (b - a)
}

/// Lowest LiDAR return per BEV cell, to read the local ground height from.
pub struct GroundGrid {
    x0: f64,
    y0: f64,
    nx: usize,
    ny: usize,
    zmin: Vec<f32>,
}

impl GroundGrid {
    pub const CELL: f64 = 0.5;

    pub fn new(points: &ArrayView2<f32>, half_extent: f64) -> Self {
        let n = (2.0 * half_extent / Self::CELL).ceil() as usize;
        let mut g = GroundGrid {
            x0: -half_extent,
            y0: -half_extent,
            nx: n,
            ny: n,
            zmin: vec![f32::INFINITY; n * n],
        };
        for r in points.outer_iter() {
            if let Some(k) = g.cell(r[0] as f64, r[1] as f64) {
                g.zmin[k] = g.zmin[k].min(r[2]);
            }
        }
        g
    }

    fn cell(&self, x: f64, y: f64) -> Option<usize> {
        let i = ((x - self.x0) / Self::CELL).floor();
        let j = ((y - self.y0) / Self::CELL).floor();
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.nx && (j as usize) < self.ny)
            .then(|| j as usize * self.nx + i as usize)
    }

    /// `ground_at(x, y, 2 m)`, memoised per grid cell in `cache`.
    pub fn ground_cached(
        &self,
        x: f64,
        y: f64,
        cache: &mut std::collections::HashMap<usize, Option<f64>>,
    ) -> Option<f64> {
        let k = self.cell(x, y)?;
        *cache.entry(k).or_insert_with(|| {
            let (i, j) = (k % self.nx, k / self.nx);
            let cx = self.x0 + (i as f64 + 0.5) * Self::CELL;
            let cy = self.y0 + (j as f64 + 0.5) * Self::CELL;
            self.ground_at(cx, cy, 2.0)
        })
    }

    /// Ground height near (x, y): the 20 % quantile of the lowest return of
    /// the cells within `radius`. Cells under an object hold its lowest
    /// visible point, cells around it the road, so a low quantile finds the
    /// road without trusting a single noisy return. None with < 4 cells seen.
    pub fn ground_at(&self, x: f64, y: f64, radius: f64) -> Option<f64> {
        let r = (radius / Self::CELL).ceil() as i64;
        let (ci, cj) = (
            ((x - self.x0) / Self::CELL).floor() as i64,
            ((y - self.y0) / Self::CELL).floor() as i64,
        );
        let mut z: Vec<f64> = Vec::new();
        for j in (cj - r).max(0)..=(cj + r).min(self.ny as i64 - 1) {
            for i in (ci - r).max(0)..=(ci + r).min(self.nx as i64 - 1) {
                let (dx, dy) = ((i - ci) as f64, (j - cj) as f64);
                if dx * dx + dy * dy > (r * r) as f64 {
                    continue;
                }
                let v = self.zmin[j as usize * self.nx + i as usize];
                if v.is_finite() {
                    z.push(v as f64);
                }
            }
        }
        (z.len() >= 4).then(|| quantile(&mut z, 0.2))
    }
}

/// Precomputed per-camera data.
struct CamData<'a> {
    cam: &'a Camera,
    /// inverse of the left 3x3 block, to unproject
    minv: Matrix3<f64>,
    img: OnImage,
}

impl CamData<'_> {
    fn unproject(&self, u: f64, v: f64, d: f64) -> [f64; 3] {
        let p = &self.cam.p;
        let h = Vector3::new(u * d - p[(0, 3)], v * d - p[(1, 3)], d - p[(2, 3)]);
        let x = self.minv * h;
        [x[0], x[1], x[2]]
    }
}

/// A candidate that passed the range and IoU gates.
struct Cand {
    bbox: [f64; 7],
    /// (sin, cos) of the heading, as `boxes::trig` gives them
    trig: (f32, f32),
    iou: f64,
    step: usize,
    dmin: f64,
    dmax: f64,
}

/// Seek one 3D box per 2D box.
///
/// `boxes2d` (K, 4) px, `cams[k]` the camera of box k, `anchors` (K, 3) the
/// class anchor (l, w, h) of box k, `points` (N, 3+C).
pub fn seek(
    points: ArrayView2<f32>,
    boxes2d: ArrayView2<f32>,
    cam_of: &[usize],
    anchors: ArrayView2<f32>,
    cameras: &[Camera],
    prm: &Params,
) -> Result<Vec<Found>, Error> {
    // project once per camera that has boxes (one pass over the sweep)
    let used: Vec<usize> = (0..cameras.len()).filter(|c| cam_of.contains(c)).collect();
    let views: Vec<(Proj, f64, f64)> = used
        .iter()
        .map(|&c| (cameras[c].p, cameras[c].width, cameras[c].height))
        .collect();
    let mut imgs = on_images(&points, &views, prm.crop_near).into_iter();
    let mut data = Vec::with_capacity(cameras.len());
    for (c, cam) in cameras.iter().enumerate() {
        let m = cam.p.fixed_view::<3, 3>(0, 0).into_owned();
        let minv = m
            .try_inverse()
            .ok_or_else(|| Error::BadCalibration(format!("camera {c}: singular lidar_to_image")))?;
        let img = if used.contains(&c) {
            imgs.next().unwrap_or_else(OnImage::empty)
        } else {
            OnImage::empty()
        };
        data.push(CamData { cam, minv, img });
    }
    let ground = (prm.height_mode == HeightMode::Ground || prm.refine)
        .then(|| GroundGrid::new(&points, prm.max_range + 20.0));
    Ok((0..boxes2d.nrows())
        .into_par_iter()
        .map(|k| {
            let rect: [f64; 4] = std::array::from_fn(|j| boxes2d[[k, j]] as f64);
            let anchor: [f64; 3] = std::array::from_fn(|j| anchors[[k, j]] as f64);
            seek_one(&points, &data[cam_of[k]], rect, anchor, ground.as_ref(), prm)
        })
        .collect())
}

fn seek_one(
    points: &ArrayView2<f32>,
    cd: &CamData,
    rect: [f64; 4],
    anchor: [f64; 3],
    ground: Option<&GroundGrid>,
    prm: &Params,
) -> Found {
    let members = cd.img.inside(rect);
    let n = members.len();
    let hground = if prm.height_mode == HeightMode::Ground {
        ground
    } else {
        None
    };
    if n == 0 {
        return Found::none(Reason::NoPoints, 0);
    }
    // In ground mode the ground returns inside the 2D box (the road at the
    // object's feet and behind it) are set aside: the depth window and the
    // density then describe the object, not the road.
    let mut obj: Vec<usize> = (0..n).collect();
    if let Some(g) = hground {
        let mut cache = std::collections::HashMap::new();
        let above: Vec<usize> = (0..n)
            .filter(|&k| {
                let r = cd.img.idx[members[k]] as usize;
                let (x, y, z) = (
                    points[[r, 0]] as f64,
                    points[[r, 1]] as f64,
                    points[[r, 2]] as f64,
                );
                match g.ground_cached(x, y, &mut cache) {
                    Some(gz) => z > gz + prm.ground_clearance,
                    None => true,
                }
            })
            .collect();
        if above.len() >= 3 {
            obj = above;
        }
    }
    let members: Vec<usize> = obj.iter().map(|&k| members[k]).collect();
    // depth window from the (object) frustum points' camera depth
    let mut depth: Vec<f64> = members.iter().map(|&q| cd.img.depth[q] as f64).collect();
    let d_lo = quantile(&mut depth, prm.depth_quantiles.0).max(prm.depth_range.0);
    let d_hi = quantile(&mut depth, prm.depth_quantiles.1).min(prm.depth_range.1);

    // frustum solid: corners (right,bottom) (right,top) (left,top) (left,bottom), near then far
    let [x1, y1, x2, y2] = rect;
    let uv = [[x2, y2], [x2, y1], [x1, y1], [x1, y2]];
    let mut fr: [[f64; 3]; 8] = std::array::from_fn(|i| {
        let d = if i < 4 { d_lo } else { d_hi };
        cd.unproject(uv[i % 4][0], uv[i % 4][1], d)
    });
    let rows: Vec<usize> = members.iter().map(|&q| cd.img.idx[q] as usize).collect();
    // the frustum points' xyz, gathered once (the clamp, the density count
    // and the refinement all read them)
    let xyz: Vec<[f32; 3]> = rows
        .iter()
        .map(|&r| [points[[r, 0]], points[[r, 1]], points[[r, 2]]])
        .collect();
    if prm.clamp_to_points {
        // axis by axis in the LiDAR frame, as the authors (clamp_bottom = 1):
        // bounds = intersection of the points' and the corners' extents
        for a in 0..3 {
            let (mut pmin, mut pmax) = (f64::INFINITY, f64::NEG_INFINITY);
            for q in &xyz {
                let v = q[a] as f64;
                pmin = pmin.min(v);
                pmax = pmax.max(v);
            }
            let cmin = fr.iter().map(|c| c[a]).fold(f64::INFINITY, f64::min);
            let cmax = fr.iter().map(|c| c[a]).fold(f64::NEG_INFINITY, f64::max);
            let (lo, hi) = (pmin.max(cmin), pmax.min(cmax));
            for c in fr.iter_mut() {
                c[a] = c[a].max(lo).min(hi); // lo > hi gives hi, like torch.clamp
            }
        }
    }
    let mean =
        |cs: &[[f64; 3]]| -> [f64; 3] { std::array::from_fn(|a| cs.iter().map(|c| c[a]).sum::<f64>() / 4.0) };
    let (near, far) = (mean(&fr[..4]), mean(&fr[4..]));

    // every (heading, scale) shape, placed at each depth step at once
    let kd = prm.depth_steps;
    let set = ShapeSet::new(anchor, &prm.headings, &prm.scales);
    let reach = set
        .dims
        .iter()
        .map(|d| 0.5 * d[0].hypot(d[1]))
        .fold(0.0, f64::max);
    let pf = proj_f32(&cd.cam.p);
    let mut out = StepOut::default();
    let mut cz = vec![0f32; set.padded];
    let mut cands: Vec<Cand> = Vec::with_capacity(kd * set.n);
    let trigs: Vec<(f32, f32)> = set
        .heading
        .iter()
        .map(|&h| crate::boxes::trig(h as f32))
        .collect();
    let mut any_in_range = false;
    for step in 0..kd {
        let t = if kd > 1 {
            step as f64 / (kd - 1) as f64
        } else {
            0.0
        };
        let c: [f64; 3] = std::array::from_fn(|a| near[a] + (far[a] - near[a]) * t);
        let ground_z = hground.and_then(|g| g.ground_at(c[0], c[1], reach + 1.0));
        for (j, z) in cz.iter_mut().enumerate() {
            // bottom on the ground, or the sample's z (padding copies the last shape)
            let d = set.dims[j.min(set.n - 1)];
            *z = ground_z.map_or(c[2], |g| g + 0.5 * d[2]) as f32;
        }
        let inp = StepIn {
            cx: c[0] as f32,
            cy: c[1] as f32,
            cz: &cz,
            move_z: ground_z.is_none(), // the ground fixed z: move in the ground plane only
            inv_temperature: (1.0 / prm.front_temperature) as f32,
            max_range: prm.max_range as f32,
            p: &pf,
            width: cd.cam.width as f32,
            height: cd.cam.height as f32,
            rect: rect.map(|v| v as f32),
        };
        crate::simd::seek_step(&set, inp, &mut out);
        #[allow(clippy::needless_range_loop)] // j indexes a dozen parallel arrays
        for j in 0..set.n {
            if !out.in_range[j] {
                continue;
            }
            any_in_range = true;
            let centre = [
                out.centre[0][j] as f64,
                out.centre[1][j] as f64,
                out.centre[2][j] as f64,
            ];
            let (iou, dmin, dmax) = match prm.projection {
                Projection::Clamp => (out.iou[j] as f64, out.dmin[j] as f64, out.dmax[j] as f64),
                Projection::Clip { .. } => {
                    let corners = set.corners(j, centre);
                    let (r, ds) =
                        rect_and_depths(&corners, &cd.cam.p, cd.cam.width, cd.cam.height, prm.projection);
                    let lo = ds.iter().copied().fold(f64::INFINITY, f64::min);
                    let hi = ds.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    (r.map_or(0.0, |r| rect_iou(&r, &rect)), lo, hi)
                }
            };
            if iou <= prm.min_iou {
                continue;
            }
            let d = set.dims[j];
            cands.push(Cand {
                bbox: [centre[0], centre[1], centre[2], d[0], d[1], d[2], set.heading[j]],
                trig: trigs[j],
                iou,
                step,
                dmin,
                dmax,
            });
        }
    }
    if cands.is_empty() {
        let r = if any_in_range {
            Reason::IouGate
        } else {
            Reason::OutOfRange
        };
        return Found::none(r, n);
    }

    let counts = density_counts(&xyz, &members, cd, &cands, prm.inside_margin);
    let cmax = counts.iter().copied().max().unwrap_or(0) as f64;
    let scores: Vec<f64> = cands
        .iter()
        .zip(&counts)
        .map(|(c, &cnt)| prm.density_weight * cnt as f64 / (cmax + 1e-8) + prm.iou_weight * c.iou)
        .collect();
    // First maximum wins; scores within 1e-6 of the best count as ties, so that
    // boxes that are the same shape (a square footprint turned by 90 degrees, or
    // headings 0 and pi) do not flip on float rounding.
    let top = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let i = scores.iter().position(|&s| s >= top - 1e-6).unwrap_or(0);
    let best = (i, scores[i]);
    let (i, score) = best;
    let mut bbox = cands[i].bbox;
    let mut iou = cands[i].iou;
    if prm.refine
        && let Some(g) = ground
    {
        let pts: Vec<[f64; 3]> = rows
            .iter()
            .map(|&r| {
                [
                    points[[r, 0]] as f64,
                    points[[r, 1]] as f64,
                    points[[r, 2]] as f64,
                ]
            })
            .collect();
        let base = [anchor[0], anchor[1], anchor[2]].map(|a| a * bbox[3] / anchor[0]);
        if let Some(b) = refine(&pts, &bbox, base, g) {
            let (r, _) = rect_and_depths(
                &crate::boxes::corners(&b),
                &cd.cam.p,
                cd.cam.width,
                cd.cam.height,
                prm.projection,
            );
            let riou = r.map_or(0.0, |r| rect_iou(&r, &rect));
            // keep the fit only if it still explains the 2D box
            if riou > prm.min_iou {
                bbox = b;
                iou = riou;
            }
        }
    }
    Found {
        bbox: bbox.map(|v| v as f32),
        score: score as f32,
        density: (counts[i] as f64 / (cmax + 1e-8)) as f32,
        iou: iou as f32,
        n_points: n as i64,
        n_inside: counts[i] as i64,
        n_candidates: cands.len() as i64,
        reason: Reason::Ok,
    }
}

/// Fit the chosen box to the object's points (the `fixed` preset's last step).
///
/// The seeker's grid places the box well but its heading only to the grid
/// step and its position only to where the front-corner rule puts it. Here the
/// non-ground points within reach of the box are fitted with the L-shape
/// closeness criterion (Zhang et al., "Efficient L-Shape Fitting for Vehicle
/// Detection Using Laser Scanners", 2017): for each heading in [0, 90) deg at
/// 1 deg, every point scores 1 / distance to the nearest edge of the points'
/// bounding rectangle, and the best heading wins. The box keeps the anchor
/// size (grown to the points' extent, at most 20 %), and its sensor-facing
/// sides are put on the points, since LiDAR sees the near surface. Its
/// bottom is the local ground and its height the points' top (within 75-130 %
/// of the anchor height). Returns None with fewer than 8 object points.
pub fn refine(points: &[[f64; 3]], b: &[f64; 7], dims: [f64; 3], ground: &GroundGrid) -> Option<[f64; 7]> {
    let gz = ground.ground_at(b[0], b[1], 0.5 * b[3].hypot(b[4]) + 1.0)?;
    let reach = 0.5 * b[3].max(b[4]) + 0.5;
    let near: Vec<[f64; 3]> = points
        .iter()
        .filter(|p| {
            let (dx, dy) = (p[0] - b[0], p[1] - b[1]);
            dx * dx + dy * dy <= reach * reach && p[2] > gz + 0.2 && p[2] < gz + 1.6 * dims[2]
        })
        .copied()
        .collect();
    // the object is the connected cluster (0.5 m links) that the grid's box
    // holds most of: background and neighbours within reach are left out
    let sel: Vec<[f64; 3]> = main_cluster(&near, b, 0.5).into_iter().map(|k| near[k]).collect();
    if sel.len() < 8 {
        return None;
    }
    let extent = |th: f64| {
        let (s, c) = th.sin_cos();
        let (mut a1, mut b1, mut a2, mut b2) =
            (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for p in &sel {
            let (c1, c2) = (p[0] * c + p[1] * s, -p[0] * s + p[1] * c);
            (a1, b1, a2, b2) = (a1.min(c1), b1.max(c1), a2.min(c2), b2.max(c2));
        }
        (a1, b1, a2, b2)
    };
    let mut best = (0.0, f64::NEG_INFINITY);
    for step in 0..90 {
        let th = (step as f64).to_radians();
        let (s, c) = th.sin_cos();
        let (a1, b1, a2, b2) = extent(th);
        let score: f64 = sel
            .iter()
            .map(|p| {
                let (c1, c2) = (p[0] * c + p[1] * s, -p[0] * s + p[1] * c);
                let d = (c1 - a1).min(b1 - c1).min((c2 - a2).min(b2 - c2));
                1.0 / d.max(0.01)
            })
            .sum();
        if score > best.1 {
            best = (th, score);
        }
    }
    // Which of the two rectangle axes is the box's heading (its dx side)?
    // The longer visible extent goes with the longer anchor side; when the
    // points do not tell (both extents short), stay closest to the grid's heading.
    let th = best.0;
    let (a1, b1, a2, b2) = extent(th);
    let (e1, e2) = (b1 - a1, b2 - a2);
    let long_is_dx = dims[0] >= dims[1];
    let short = dims[0].min(dims[1]);
    let along_e1 = if e1.max(e2) > short + 0.3 {
        (e1 >= e2) == long_is_dx
    } else {
        let d = |h: f64| {
            let x = (h - b[6]).rem_euclid(std::f64::consts::PI);
            x.min(std::f64::consts::PI - x)
        };
        d(th) <= d(th + std::f64::consts::FRAC_PI_2)
    };
    let heading = if along_e1 {
        th
    } else {
        th + std::f64::consts::FRAC_PI_2
    };
    let (ex, ey, (lo_x, hi_x), (lo_y, hi_y)) = if along_e1 {
        (e1, e2, (a1, b1), (a2, b2))
    } else {
        (e2, e1, (a2, b2), (-b1, -a1))
    };
    // the anchor size stays: the visible extent is only a lower bound of the
    // true size, and limbs or handlebars widen it for thin objects
    let (dx, dy) = (dims[0], dims[1]);
    let _ = (ex, ey);
    // put the sensor-facing side on the points: the sensor is at 0 on both axes
    let place = |lo: f64, hi: f64, size: f64| {
        if hi - lo >= size {
            0.5 * (lo + hi)
        } else if lo > 0.0 {
            lo + 0.5 * size
        } else if hi < 0.0 {
            hi - 0.5 * size
        } else {
            0.5 * (lo + hi)
        }
    };
    let (u, v) = (place(lo_x, hi_x, dx), place(lo_y, hi_y, dy));
    let (s, c) = heading.sin_cos();
    let (x, y) = (u * c - v * s, u * s + v * c);
    let top = sel.iter().map(|p| p[2]).fold(f64::NEG_INFINITY, f64::max);
    let dz = (top - gz).clamp(0.75 * dims[2], 1.3 * dims[2]);
    // a fit that walks away from the grid's box has latched onto something else
    if (x - b[0]).hypot(y - b[1]) > 0.5 * b[3].max(b[4]) + 1.0 {
        return None;
    }
    Some([
        x,
        y,
        gz + 0.5 * dz,
        dx,
        dy,
        dz,
        heading.rem_euclid(std::f64::consts::PI),
    ])
}

/// Indices of the connected component (points linked when closer than
/// `eps`, found on a hash grid of `eps` cells) with the most points inside
/// the BEV footprint of `b` (grown by 0.3 m); ties go to the larger component.
pub fn main_cluster(pts: &[[f64; 3]], b: &[f64; 7], eps: f64) -> Vec<usize> {
    use std::collections::HashMap;
    let key = |p: &[f64; 3]| {
        [
            (p[0] / eps).floor() as i64,
            (p[1] / eps).floor() as i64,
            (p[2] / eps).floor() as i64,
        ]
    };
    let mut grid: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
    for (i, p) in pts.iter().enumerate() {
        grid.entry(key(p)).or_default().push(i);
    }
    let mut label = vec![usize::MAX; pts.len()];
    let mut comps: Vec<Vec<usize>> = Vec::new();
    for start in 0..pts.len() {
        if label[start] != usize::MAX {
            continue;
        }
        let id = comps.len();
        let mut comp = vec![start];
        label[start] = id;
        let mut head = 0;
        while head < comp.len() {
            let i = comp[head];
            head += 1;
            let k = key(&pts[i]);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(cell) = grid.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                            for &j in cell {
                                if label[j] == usize::MAX {
                                    let d2: f64 = (0..3).map(|a| (pts[i][a] - pts[j][a]).powi(2)).sum();
                                    if d2 <= eps * eps {
                                        label[j] = id;
                                        comp.push(j);
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        comps.push(comp);
    }
    let (s, c) = b[6].sin_cos();
    let inside = |p: &[f64; 3]| {
        let (dx, dy) = (p[0] - b[0], p[1] - b[1]);
        (dx * c + dy * s).abs() <= 0.5 * b[3] + 0.3 && (-dx * s + dy * c).abs() <= 0.5 * b[4] + 0.3
    };
    comps
        .into_iter()
        .max_by_key(|comp| (comp.iter().filter(|&&i| inside(&pts[i])).count(), comp.len()))
        .unwrap_or_default()
}

/// Indices that sort `keys` ascending (stable LSD radix sort, 3 passes of
/// 11 bits): frustum sizes reach tens of thousands, where a comparison sort
/// was a tenth of the seek.
pub fn radix_argsort(keys: &[u32]) -> Vec<usize> {
    let n = keys.len();
    let mut idx: Vec<u32> = (0..n as u32).collect();
    if n < 64 {
        idx.sort_by_key(|&i| keys[i as usize]);
        return idx.into_iter().map(|i| i as usize).collect();
    }
    let mut tmp = vec![0u32; n];
    for pass in 0..3 {
        let shift = 11 * pass;
        let digit = |i: u32| ((keys[i as usize] >> shift) & 0x7ff) as usize;
        let mut count = [0usize; 2049];
        for &i in &idx {
            count[digit(i) + 1] += 1;
        }
        for d in 0..2048 {
            count[d + 1] += count[d];
        }
        for &i in &idx {
            let d = digit(i);
            tmp[count[d]] = i;
            count[d] += 1;
        }
        std::mem::swap(&mut idx, &mut tmp);
    }
    idx.into_iter().map(|i| i as usize).collect()
}

/// Frustum points inside each candidate. Points are sorted by camera depth
/// once; a depth step's candidates only see the points between their nearest
/// and farthest corner depth.
fn density_counts(
    xyz: &[[f32; 3]],
    members: &[usize],
    cd: &CamData,
    cands: &[Cand],
    margin: f32,
) -> Vec<u32> {
    // depths are > 0, where the f32 bit pattern orders like the value
    let keys: Vec<u32> = members.iter().map(|&m| cd.img.depth[m].to_bits()).collect();
    let order = radix_argsort(&keys);
    let sorted_depth: Vec<f64> = order.iter().map(|&o| cd.img.depth[members[o]] as f64).collect();
    let pts = Soa {
        x: order.iter().map(|&o| xyz[o][0]).collect(),
        y: order.iter().map(|&o| xyz[o][1]).collect(),
        z: order.iter().map(|&o| xyz[o][2]).collect(),
    };
    // group candidates by depth step (they are pushed in step order)
    let mut groups: Vec<(usize, usize)> = Vec::new();
    let mut start = 0;
    for i in 1..=cands.len() {
        if i == cands.len() || cands[i].step != cands[start].step {
            groups.push((start, i));
            start = i;
        }
    }
    // The inside test reaches `margin` beyond the box in x and y, so a box's
    // depth extent is widened by that much (times the depth gradient |p2|),
    // plus a millimetre so that float rounding never prunes an inside point.
    let p = &cd.cam.p;
    let grad = (p[(2, 0)].powi(2) + p[(2, 1)].powi(2) + p[(2, 2)].powi(2)).sqrt();
    let pad = grad * (margin as f64 * std::f64::consts::SQRT_2) + 1e-3;
    let count_group = |&(a, b): &(usize, usize)| -> Vec<u32> {
        // Candidates with similar depth extents share a pass over the points
        // between them (the tile kernel amortises its loads over the boxes).
        let mut order: Vec<usize> = (a..b).collect();
        order.sort_unstable_by(|&i, &j| cands[i].dmin.total_cmp(&cands[j].dmin));
        let mut out = vec![0u32; b - a];
        for chunk in order.chunks(8) {
            let lo = chunk.iter().map(|&i| cands[i].dmin).fold(f64::INFINITY, f64::min) - pad;
            let hi = chunk
                .iter()
                .map(|&i| cands[i].dmax)
                .fold(f64::NEG_INFINITY, f64::max)
                + pad;
            let s = sorted_depth.partition_point(|&d| d < lo);
            let e = sorted_depth.partition_point(|&d| d <= hi);
            // stack buffers: this runs for every 8 candidates of every frustum
            let mut bc = [BoxConst::default(); 8];
            for (slot, &i) in bc.iter_mut().zip(chunk) {
                let (sn, cs) = cands[i].trig;
                *slot = BoxConst::with_trig(cands[i].bbox.map(|v| v as f32), cs, sn, margin);
            }
            let mut cnt = [0u32; 8];
            let k = chunk.len();
            count_into(&pts.x[s..e], &pts.y[s..e], &pts.z[s..e], &bc[..k], &mut cnt[..k]);
            for (&i, &n) in chunk.iter().zip(&cnt) {
                out[i - a] = n;
            }
        }
        out
    };
    let work = xyz.len() * cands.len();
    if work > 1 << 20 {
        groups.par_iter().flat_map_iter(count_group).collect()
    } else {
        groups.iter().flat_map(count_group).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::project::rect_of_corners;

    #[test]
    fn radix_argsort_sorts_stably() {
        let keys: Vec<u32> = (0..5000u32)
            .map(|i| (i.wrapping_mul(2654435761) >> 7) % 1000)
            .collect();
        let order = radix_argsort(&keys);
        for w in order.windows(2) {
            assert!(keys[w[0]] < keys[w[1]] || (keys[w[0]] == keys[w[1]] && w[0] < w[1]));
        }
        assert_eq!(radix_argsort(&[3, 1, 2]), vec![1, 2, 0]);
    }

    #[test]
    fn quantile_matches_numpy_linear() {
        let mut v = vec![4.0, 1.0, 3.0, 2.0];
        assert_eq!(quantile(&mut v, 0.0), 1.0);
        assert_eq!(quantile(&mut v, 1.0), 4.0);
        assert!((quantile(&mut v, 0.25) - 1.75).abs() < 1e-12);
        assert!((quantile(&mut v, 0.5) - 2.5).abs() < 1e-12);
        let mut one = vec![7.0];
        assert_eq!(quantile(&mut one, 0.25), 7.0);
    }

    fn camera() -> Camera {
        // looking along +x from the origin, f = 500, 1000 x 500 image
        Camera {
            p: Proj::new(500., -500., 0., 0., 250., 0., -500., 0., 1., 0., 0., 0.),
            width: 1000.0,
            height: 500.0,
        }
    }

    fn params() -> Params {
        Params {
            depth_steps: 10,
            scales: vec![1.0],
            headings: (0..12).map(|i| i as f64 * std::f64::consts::PI / 12.0).collect(),
            depth_quantiles: (0.0, 0.25),
            depth_range: (2.0, 50.0),
            max_range: 50.0,
            min_iou: 0.3,
            density_weight: 1.0,
            iou_weight: 1.0,
            clamp_to_points: true,
            inside_margin: 0.01,
            front_temperature: 1.0,
            projection: Projection::Clamp,
            height_mode: HeightMode::Frustum,
            crop_near: 1e-5,
            ground_clearance: 0.2,
            refine: false,
        }
    }

    /// Points on the visible faces of a 4 x 2 x 1.5 box at x = 20 plus a flat ground.
    fn scene() -> (ndarray::Array2<f32>, [f64; 7]) {
        let gt = [21.0, 0.0, -1.0, 4.0, 2.0, 1.5, 0.0];
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..15 {
                // front face x = 19, y in (-1, 1), z in (-1.75, -0.25)
                pts.push([19.0, -0.95 + i as f32 * 0.0475, -1.7 + j as f32 * 0.1]);
            }
        }
        for i in 0..60 {
            for j in 0..40 {
                pts.push([5.0 + i as f32 * 0.5, -10.0 + j as f32 * 0.5, -1.75]);
            }
        }
        (ndarray::Array2::from(pts), gt)
    }

    #[test]
    fn finds_the_box_behind_its_front_face() {
        let (pts, gt) = scene();
        let cam = camera();
        let corners = crate::boxes::corners(&gt);
        let r = rect_of_corners(&corners, &cam.p, cam.width, cam.height, Projection::Clamp).unwrap();
        let b2 = ndarray::Array2::from_shape_vec((1, 4), r.map(|v| v as f32).to_vec()).unwrap();
        let anchors = ndarray::array![[4.0f32, 2.0, 1.5]];
        for mode in [HeightMode::Frustum, HeightMode::Ground] {
            let prm = Params {
                height_mode: mode,
                ..params()
            };
            let out = seek(pts.view(), b2.view(), &[0], anchors.view(), &[cam], &prm).unwrap();
            let f = out[0];
            assert_eq!(f.reason, Reason::Ok);
            assert!(f.n_inside > 300, "{f:?}");
            let centre_err = ((f.bbox[0] as f64 - gt[0]).powi(2) + (f.bbox[1] as f64 - gt[1]).powi(2)).sqrt();
            assert!(centre_err < 1.0, "{mode:?}: {f:?}");
            if mode == HeightMode::Ground {
                assert!((f.bbox[2] as f64 - gt[2]).abs() < 0.05, "{f:?}");
            }
        }
    }

    #[test]
    fn empty_frustum_and_gates_give_reasons() {
        let (pts, _) = scene();
        let cam = camera();
        let anchors = ndarray::array![[4.0f32, 2.0, 1.5], [4.0, 2.0, 1.5]];
        // a box in the sky sees no point; a tiny box around the ground point
        // (10, 0, -1.75) at pixel (500, 337.5) fails the IoU gate
        let b2 = ndarray::array![[0.0f32, 0.0, 10.0, 10.0], [499.0, 337.0, 502.0, 338.0]];
        let out = seek(pts.view(), b2.view(), &[0, 0], anchors.view(), &[cam], &params()).unwrap();
        assert_eq!(out[0].reason, Reason::NoPoints);
        assert_eq!(out[1].reason, Reason::IouGate);
        let far = Params {
            max_range: 1.0,
            ..params()
        };
        let b3 = ndarray::array![[499.0f32, 337.0, 502.0, 338.0]];
        let out = seek(
            pts.view(),
            b3.view(),
            &[0],
            anchors.slice(ndarray::s![..1, ..]),
            &[cam],
            &far,
        )
        .unwrap();
        assert_eq!(out[0].reason, Reason::OutOfRange);
    }
}

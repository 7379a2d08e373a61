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
//! boxes, keeping only the points that its boxes can reach (`frustum.rs`:
//! chunks of the azimuth-ordered sweep that a camera cannot see are skipped
//! whole); a frustum's candidates are generated a depth step at a time, all
//! shapes at once in f32 SIMD (`candidates.rs`; the shapes of an anchor are
//! built once per call and the buffers reused from frustum to frustum); the
//! frustum points are sorted by camera depth once (radix sort, or a packed
//! key sort when short), which gives the depth quantiles, and each candidate
//! is tested only against the points within its own depth extent (a box's
//! depth range is that of its corners, since depth is affine), found from the
//! sorted depth keys, with the SIMD window kernel [`count_windows_generic`];
//! frustums run in parallel, and so do the candidates of large frustums.

use crate::boxes::{BoxConst, Soa};
use crate::candidates::{ShapeSet, StepIn, StepOut};
use crate::frustum::{OnImage, Region, on_images, proj_f32};
use crate::iou::rect_iou;
use crate::project::{Projection, rect_and_depths};
use crate::simd::min_max;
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
        const CHUNK: usize = 1024;
        let n = (2.0 * half_extent / Self::CELL).ceil() as usize;
        let mut g = GroundGrid {
            x0: -half_extent,
            y0: -half_extent,
            nx: n,
            ny: n,
            zmin: Vec::new(),
        };
        // one grid per thread over its share of the rows, then the cell-wise
        // minimum: min is exact and order-free, so any split gives the same
        // grid (it was a serial pass over the sweep, a third of a KITTI seek
        // in ground mode)
        let rows = points.nrows();
        let shares = rayon::current_num_threads().clamp(1, rows.div_ceil(CHUNK).max(1));
        let per = rows.div_ceil(shares).next_multiple_of(CHUNK);
        let grid = &g;
        let mut grids: Vec<Vec<f32>> = (0..shares)
            .into_par_iter()
            .map(|t| {
                let mut zmin = vec![f32::INFINITY; n * n];
                let (mut x, mut y, mut z) = (vec![0f32; CHUNK], vec![0f32; CHUNK], vec![0f32; CHUNK]);
                let end = ((t + 1) * per).min(rows);
                let mut s = (t * per).min(rows);
                while s < end {
                    let e = (s + CHUNK).min(end);
                    let m = e - s;
                    crate::simd::xyz_rows(points, s, e, (&mut x[..m], &mut y[..m], &mut z[..m]));
                    for i in 0..m {
                        if let Some(k) = grid.cell(x[i] as f64, y[i] as f64) {
                            zmin[k] = zmin[k].min(z[i]);
                        }
                    }
                    s = e;
                }
                zmin
            })
            .collect();
        let mut zmin = grids.swap_remove(0);
        for other in &grids {
            zmin.par_chunks_mut(1 << 14)
                .zip(other.par_chunks(1 << 14))
                .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, &b)| *a = a.min(b)));
        }
        g.zmin = zmin;
        g
    }

    fn cell(&self, x: f64, y: f64) -> Option<usize> {
        // floor(v) >= 0 iff v >= 0, floor(v) < n iff v < n, and on [0, n)
        // truncation is floor: no libm floor call (the wheel's baseline x86-64
        // has no rounding instruction)
        let i = (x - self.x0) / Self::CELL;
        let j = (y - self.y0) / Self::CELL;
        (i >= 0.0 && j >= 0.0 && i < self.nx as f64 && j < self.ny as f64)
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
/// (Its inside-test constants and depth window are kept beside it, in
/// [`Scratch`], for the density count.)
struct Cand {
    centre: [f32; 3],
    /// the shape
    j: usize,
    iou: f64,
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
    // each camera keeps only the points its boxes can reach
    let regions: Vec<Region> = used
        .iter()
        .map(|&c| {
            let rects: Vec<[f64; 4]> = (0..boxes2d.nrows())
                .filter(|&k| cam_of[k] == c)
                .map(|k| std::array::from_fn(|j| boxes2d[[k, j]] as f64))
                .collect();
            Region::new(&rects, cameras[c].width)
        })
        .collect();
    // the ground grid is a pass over the sweep too: built beside the crop
    let need_ground = prm.height_mode == HeightMode::Ground || prm.refine;
    let (imgs, ground) = rayon::join(
        || on_images(&points, &views, prm.crop_near, Some(&regions)),
        || need_ground.then(|| GroundGrid::new(&points, prm.max_range + 20.0)),
    );
    let mut imgs = imgs?.into_iter();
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
    // the candidate shapes of each distinct anchor (boxes of one class share them)
    let mut anchor_list: Vec<[f32; 3]> = Vec::new();
    let shape_of: Vec<usize> = (0..boxes2d.nrows())
        .map(|k| {
            let a: [f32; 3] = std::array::from_fn(|j| anchors[[k, j]]);
            match anchor_list
                .iter()
                .position(|b| b.map(f32::to_bits) == a.map(f32::to_bits))
            {
                Some(i) => i,
                None => {
                    anchor_list.push(a);
                    anchor_list.len() - 1
                }
            }
        })
        .collect();
    let shapes: Vec<Shapes> = anchor_list
        .iter()
        .map(|a| Shapes::new(a.map(|v| v as f64), prm))
        .collect();
    Ok((0..boxes2d.nrows())
        .into_par_iter()
        .map_init(Scratch::default, |scratch, k| {
            let rect: [f64; 4] = std::array::from_fn(|j| boxes2d[[k, j]] as f64);
            let cd = &data[cam_of[k]];
            let sh = &shapes[shape_of[k]];
            seek_one(&points, cd, rect, sh, ground.as_ref(), prm, scratch)
        })
        .collect())
}

/// The candidate shapes of one anchor, with what every frustum reads of them.
struct Shapes {
    anchor: [f64; 3],
    set: ShapeSet,
    /// (sin, cos) of each shape's heading, as `boxes::trig` gives them
    trigs: Vec<(f32, f32)>,
    /// largest half-diagonal of a footprint (m)
    reach: f64,
    /// half sizes of the inside test, f32 as in `BoxConst::with_trig`:
    /// dx/2 + margin, dy/2 + margin, dz/2
    half: Vec<[f32; 3]>,
}

impl Shapes {
    fn new(anchor: [f64; 3], prm: &Params) -> Self {
        let set = ShapeSet::new(anchor, &prm.headings, &prm.scales);
        let reach = set
            .dims
            .iter()
            .map(|d| 0.5 * d[0].hypot(d[1]))
            .fold(0.0, f64::max);
        let trigs = set
            .heading
            .iter()
            .map(|&h| crate::boxes::trig(h as f32))
            .collect();
        let m = prm.inside_margin;
        let half = set
            .dims
            .iter()
            .map(|d| [d[0] as f32 / 2.0 + m, d[1] as f32 / 2.0 + m, d[2] as f32 / 2.0])
            .collect();
        Shapes {
            anchor,
            set,
            trigs,
            reach,
            half,
        }
    }
}

/// Buffers one thread reuses from frustum to frustum.
#[derive(Default)]
struct Scratch {
    out: StepOut,
    cz: Vec<f32>,
    cands: Vec<Cand>,
    /// inside-test constants and depth-key window of each candidate
    bc: Vec<BoxConst>,
    lim: Vec<(u32, u32)>,
}

fn seek_one(
    points: &ArrayView2<f32>,
    cd: &CamData,
    rect: [f64; 4],
    shapes: &Shapes,
    ground: Option<&GroundGrid>,
    prm: &Params,
    scratch: &mut Scratch,
) -> Found {
    let anchor = shapes.anchor;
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
    // The (object) frustum points sorted by camera depth, once: the depth
    // window reads its quantiles off them, and the density count tests each
    // candidate only against the points within its depth extent.
    let fp = Frustum::new(points, &members, cd);
    let d_lo = fp.quantile(prm.depth_quantiles.0).max(prm.depth_range.0);
    let d_hi = fp.quantile(prm.depth_quantiles.1).min(prm.depth_range.1);

    // frustum solid: corners (right,bottom) (right,top) (left,top) (left,bottom), near then far
    let [x1, y1, x2, y2] = rect;
    let uv = [[x2, y2], [x2, y1], [x1, y1], [x1, y2]];
    let mut fr: [[f64; 3]; 8] = std::array::from_fn(|i| {
        let d = if i < 4 { d_lo } else { d_hi };
        cd.unproject(uv[i % 4][0], uv[i % 4][1], d)
    });
    if prm.clamp_to_points {
        // axis by axis in the LiDAR frame, as the authors (clamp_bottom = 1):
        // bounds = intersection of the points' and the corners' extents
        for (a, col) in [&fp.pts.x, &fp.pts.y, &fp.pts.z].into_iter().enumerate() {
            let (pmin, pmax) = min_max(&col[..fp.len]);
            let (pmin, pmax) = (pmin as f64, pmax as f64);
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
    let (set, trigs, reach) = (&shapes.set, &shapes.trigs, shapes.reach);
    let pf = proj_f32(&cd.cam.p);
    let Scratch {
        out,
        cz,
        cands,
        bc,
        lim,
    } = scratch;
    cz.resize(set.padded, 0.0);
    cands.clear();
    bc.clear();
    lim.clear();
    let pad = depth_pad(cd, prm.inside_margin);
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
            cz,
            move_z: ground_z.is_none(), // the ground fixed z: move in the ground plane only
            inv_temperature: (1.0 / prm.front_temperature) as f32,
            max_range: prm.max_range as f32,
            p: &pf,
            width: cd.cam.width as f32,
            height: cd.cam.height as f32,
            rect: rect.map(|v| v as f32),
        };
        crate::simd::seek_step(set, inp, out);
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
            let c = [out.centre[0][j], out.centre[1][j], out.centre[2][j]];
            let ([hx, hy, hz], (sin, cos)) = (shapes.half[j], trigs[j]);
            bc.push(BoxConst {
                cx: c[0],
                cy: c[1],
                cz: c[2],
                cos,
                sin,
                hx,
                hy,
                hz,
            });
            lim.push(key_window(dmin - pad, dmax + pad));
            cands.push(Cand { centre: c, j, iou });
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

    let counts = density_counts(&fp, bc, lim);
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
    let (c, j) = (cands[i].centre, cands[i].j);
    let d = set.dims[j];
    let mut bbox = [
        c[0] as f64,
        c[1] as f64,
        c[2] as f64,
        d[0],
        d[1],
        d[2],
        set.heading[j],
    ];
    let mut iou = cands[i].iou;
    if prm.refine
        && let Some(g) = ground
    {
        // the points in crop order (the clustering's labels follow it)
        let pts: Vec<[f64; 3]> = members
            .iter()
            .map(|&q| {
                let r = cd.img.idx[q] as usize;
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

/// Indices that sort `keys` ascending, stably (ties in index order). Short
/// inputs sort (key, index) pairs packed in a u64; longer ones run an LSD
/// radix sort of 3 passes of 11 bits: frustum sizes reach tens of thousands,
/// where a comparison sort was a tenth of the seek, and most are under a few
/// hundred, where the radix sort's 3 x 2048 buckets would cost more than the keys.
pub fn radix_argsort(keys: &[u32]) -> Vec<usize> {
    let n = keys.len();
    if n < 512 {
        let mut packed: Vec<u64> = keys
            .iter()
            .enumerate()
            .map(|(i, &k)| ((k as u64) << 32) | i as u64)
            .collect();
        packed.sort_unstable();
        return packed.into_iter().map(|p| (p & 0xffff_ffff) as usize).collect();
    }
    let mut idx: Vec<u32> = (0..n as u32).collect();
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

/// Lanes of a block of [`count_windows_generic`].
pub const LANES: usize = 16;

/// A frustum's points sorted by camera depth, xyz as structure of arrays.
struct Frustum {
    /// number of points
    len: usize,
    /// camera depth (> 0) as f32 bits, ascending (positive floats order like
    /// their bit patterns), then `LANES` u32::MAX
    keys: Vec<u32>,
    /// every `LANES`-th key, padded with u32::MAX to a multiple of `LANES`
    coarse: Vec<u32>,
    /// `len` points, then `LANES` NaN (never inside a box) so that the last
    /// block of a depth window can always read `LANES` values
    pts: Soa,
}

impl Frustum {
    fn new(points: &ArrayView2<f32>, members: &[usize], cd: &CamData) -> Self {
        // depths are > 0, where the f32 bit pattern orders like the value
        let keys: Vec<u32> = members.iter().map(|&m| cd.img.depth[m].to_bits()).collect();
        let order = radix_argsort(&keys);
        let len = members.len();
        let mut sorted: Vec<u32> = Vec::with_capacity(len + LANES);
        sorted.extend(order.iter().map(|&o| keys[o]));
        let mut coarse: Vec<u32> = sorted.iter().step_by(LANES).copied().collect();
        coarse.resize(coarse.len().div_ceil(LANES) * LANES, u32::MAX);
        sorted.resize(len + LANES, u32::MAX);
        let (mut x, mut y, mut z) = (
            Vec::with_capacity(len + LANES),
            Vec::with_capacity(len + LANES),
            Vec::with_capacity(len + LANES),
        );
        let flat = points.as_slice();
        for &o in &order {
            let r = cd.img.idx[members[o]] as usize;
            let p = match flat {
                // C order: the row is one slice (no per-element index checks)
                Some(f) => {
                    let c = points.ncols();
                    [f[r * c], f[r * c + 1], f[r * c + 2]]
                }
                None => [points[[r, 0]], points[[r, 1]], points[[r, 2]]],
            };
            x.push(p[0]);
            y.push(p[1]);
            z.push(p[2]);
        }
        for v in [&mut x, &mut y, &mut z] {
            v.resize(len + LANES, f32::NAN);
        }
        Frustum {
            len,
            keys: sorted,
            coarse,
            pts: Soa { x, y, z },
        }
    }

    /// numpy's default ("linear") quantile of the depths (as [`quantile`]).
    fn quantile(&self, q: f64) -> f64 {
        let n = self.len;
        let h = (n - 1) as f64 * q;
        let lo = h.floor() as usize;
        let d = |i: usize| f32::from_bits(self.keys[i]) as f64;
        let a = d(lo);
        if lo + 1 >= n || h == lo as f64 {
            return a;
        }
        let b = d(lo + 1);
        a + (h - lo as f64) * (b - a)
    }
}

/// Depth-key bounds `(lo, hi)` of a window: the depths `d` (> 0) with
/// `lo <= bits(d) <= hi` are those with `d_lo <= d <= d_hi` in f64.
fn key_window(d_lo: f64, d_hi: f64) -> (u32, u32) {
    // smallest f32 >= d_lo, and largest f32 <= d_hi, as bits (all depths are > 0)
    let lo = if d_lo <= 0.0 {
        0
    } else {
        let f = d_lo as f32;
        f.to_bits() + ((f as f64) < d_lo) as u32
    };
    let hi = if d_hi <= 0.0 {
        0
    } else {
        let f = d_hi as f32;
        f.to_bits() - ((f as f64) > d_hi) as u32
    };
    (lo, hi)
}

/// Number of the sorted, padded `keys` below `t` (<= 0x7F80_0000: the
/// padding never counts), found on the `coarse` keys (every `LANES`-th) first:
/// by counting the coarse keys below `t` (vectorised; frustums are mostly a
/// few hundred points), or by binary search for the largest frustums, then by
/// counting within one block of `LANES` keys.
#[inline(always)]
fn rank(keys: &[u32], coarse: &[u32], t: u32) -> usize {
    let c = if coarse.len() <= 8 * LANES {
        coarse.iter().map(|&k| (k < t) as u32).sum::<u32>() as usize
    } else {
        coarse.partition_point(|&k| k < t)
    };
    if c == 0 {
        return 0;
    }
    // keys[base] < t <= keys[base + LANES]
    let base = (c - 1) * LANES;
    base + keys[base..base + LANES]
        .iter()
        .map(|&k| (k < t) as u32)
        .sum::<u32>() as usize
}

/// `out[j]` = the points with depth key in `lim[j]` (inclusive) inside
/// `boxes[j]`; `keys` sorted ascending (see [`rank`] for them and `coarse`),
/// `x, y, z` the points in that order.
///
/// Each window is swept in blocks of [`LANES`] points; the last, partial block
/// reads past the window (the arrays must hold `LANES - 1` values beyond the
/// last point) and masks the lanes beyond it, so no scalar remainder loop
/// runs: depth windows are mostly tens to hundreds of points. Written for
/// auto-vectorisation; `simd.rs` compiles it per ISA.
#[inline(always)]
pub fn count_windows_generic(
    (keys, coarse): (&[u32], &[u32]),
    (x, y, z): (&[f32], &[f32], &[f32]),
    boxes: &[BoxConst],
    lim: &[(u32, u32)],
    out: &mut [u32],
) {
    for ((b, &(klo, khi)), o) in boxes.iter().zip(lim).zip(out.iter_mut()) {
        // keys <= khi are the keys < khi + 1 (khi is below the infinity's bits)
        let s = rank(keys, coarse, klo);
        let e = rank(keys, coarse, khi + 1).max(s);
        let mut acc = [0u32; LANES];
        let (wx, wy, wz) = (&x[s..e], &y[s..e], &z[s..e]);
        for ((bx, by), bz) in wx
            .chunks_exact(LANES)
            .zip(wy.chunks_exact(LANES))
            .zip(wz.chunks_exact(LANES))
        {
            for l in 0..LANES {
                acc[l] += b.contains(bx[l], by[l], bz[l]) as u32;
            }
        }
        let i = s + (e - s) / LANES * LANES;
        if i < e {
            let rem = (e - i) as u32;
            let (bx, by, bz) = (&x[i..i + LANES], &y[i..i + LANES], &z[i..i + LANES]);
            for l in 0..LANES {
                acc[l] += (b.contains(bx[l], by[l], bz[l]) & ((l as u32) < rem)) as u32;
            }
        }
        *o = acc.iter().sum();
    }
}

/// How far a box's depth window reaches beyond its corners' depth extent:
/// the inside test reaches `margin` beyond the box in x and y, so by that
/// much times the depth gradient |p2|, plus a millimetre so that float
/// rounding never prunes an inside point.
fn depth_pad(cd: &CamData, margin: f32) -> f64 {
    let p = &cd.cam.p;
    let grad = (p[(2, 0)].powi(2) + p[(2, 1)].powi(2) + p[(2, 2)].powi(2)).sqrt();
    grad * (margin as f64 * std::f64::consts::SQRT_2) + 1e-3
}

/// Frustum points inside each candidate (`bc`, with its depth-key window
/// `lim`). A candidate only sees the points between its nearest and farthest
/// corner depth (depth is affine, so those bound the box), plus
/// [`depth_pad`]: a window of the depth-sorted points.
fn density_counts(fp: &Frustum, bc: &[BoxConst], lim: &[(u32, u32)]) -> Vec<u32> {
    let mut out = vec![0u32; bc.len()];
    let keys = (&fp.keys[..], &fp.coarse[..]);
    let xyz = (&fp.pts.x[..], &fp.pts.y[..], &fp.pts.z[..]);
    if fp.len * bc.len() > 1 << 20 {
        // large frustums: split the candidates over the threads
        const CHUNK: usize = 64;
        out.par_chunks_mut(CHUNK)
            .zip(bc.par_chunks(CHUNK))
            .zip(lim.par_chunks(CHUNK))
            .for_each(|((o, b), l)| crate::simd::count_windows(keys, xyz, b, l, o));
    } else {
        crate::simd::count_windows(keys, xyz, bc, lim, &mut out);
    }
    out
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
    fn windows_count_like_brute_force() {
        // points on a line of depths with repeats, boxes of every window size
        let n: usize = 300;
        let depth: Vec<f32> = (0..n).map(|i| 2.0 + (i / 3) as f32 * 0.1).collect();
        let mut keys: Vec<u32> = depth.iter().map(|d| d.to_bits()).collect();
        let coarse_len = n.div_ceil(LANES).div_ceil(LANES) * LANES;
        let mut coarse: Vec<u32> = keys.iter().step_by(LANES).copied().collect();
        coarse.resize(coarse_len, u32::MAX);
        keys.resize(n + LANES, u32::MAX);
        let coord = |k: usize, i: usize| ((i * (7 + 3 * k)) % 17) as f32 * 0.25 - 2.0;
        let mut pts: [Vec<f32>; 3] = std::array::from_fn(|k| (0..n).map(|i| coord(k, i)).collect());
        for v in pts.iter_mut() {
            v.resize(n + LANES, f32::NAN);
        }
        let bc: Vec<BoxConst> = (0..40)
            .map(|m| {
                let b = [
                    0.1 * m as f32 - 2.0,
                    0.3,
                    -0.2,
                    2.0 + 0.05 * m as f32,
                    1.5,
                    1.8,
                    0.1 * m as f32,
                ];
                BoxConst::new(b, 0.01)
            })
            .collect();
        for (d_lo, d_hi) in [
            (0.0, 100.0),
            (2.05, 2.05),
            (2.1, 4.0),
            (3.0, 3.3),
            (9.0, 1.0),
            (-1.0, 2.0),
        ] {
            let lim = vec![key_window(d_lo, d_hi); bc.len()];
            let mut got = vec![0u32; bc.len()];
            let xyz = (&pts[0][..], &pts[1][..], &pts[2][..]);
            crate::simd::count_windows((&keys, &coarse), xyz, &bc, &lim, &mut got);
            for (b, g) in bc.iter().zip(&got) {
                let want = (0..n)
                    .filter(|&i| {
                        let d = depth[i] as f64;
                        d >= d_lo && d <= d_hi && b.contains(pts[0][i], pts[1][i], pts[2][i])
                    })
                    .count() as u32;
                assert_eq!(*g, want, "window ({d_lo}, {d_hi})");
            }
        }
    }

    #[test]
    fn ground_grid_is_the_cell_minimum_for_any_thread_count() {
        let mut rnd = crate::test_rng(3);
        // 5000 points over +-12 m (some outside the +-10 m grid), 4 columns
        let pts = ndarray::Array2::from_shape_fn((5000, 4), |(_, c)| 24.0 * rnd() - 12.0 + c as f32);
        let grids: Vec<Vec<f32>> = [1, 2, 3]
            .map(|t| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap();
                pool.install(|| GroundGrid::new(&pts.view(), 10.0)).zmin
            })
            .into();
        let g = GroundGrid::new(&pts.view(), 10.0);
        let mut brute = vec![f32::INFINITY; g.nx * g.ny];
        for r in pts.outer_iter() {
            let (i, j) = (
                ((r[0] as f64 + 10.0) / 0.5).floor(),
                ((r[1] as f64 + 10.0) / 0.5).floor(),
            );
            if (0.0..40.0).contains(&i) && (0.0..40.0).contains(&j) {
                let k = j as usize * 40 + i as usize;
                brute[k] = brute[k].min(r[2]);
            }
        }
        assert_eq!((g.nx, g.ny), (40, 40));
        for z in &grids {
            assert_eq!(z, &brute);
        }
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

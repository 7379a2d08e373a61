//! The search: per 2D box, the frustum's depth window, the candidates of
//! every depth step, the range and IoU gates, the density count and the
//! oracle score (the module doc of `seek` describes the algorithm).
//!
//! Speed: one pass over the sweep projects it into every camera that has
//! boxes, keeping only the points that its boxes can reach (`frustum.rs`:
//! chunks of the azimuth-ordered sweep that a camera cannot see are skipped
//! whole); a frustum's candidates are generated a depth step at a time, all
//! shapes at once in f32 SIMD (`kernels::step`; the shapes of an anchor are
//! built once per call and the buffers reused from frustum to frustum); the
//! frustum points are sorted by camera depth once (radix sort, or a packed
//! key sort when short), which gives the depth quantiles, and each candidate
//! is tested only against the points within its own depth extent
//! (`seek::window`); frustums run in parallel, and so do the candidates of
//! large frustums.

use super::freespace::{core_half, crossings};
use super::ground::GroundGrid;
use super::params::{HeightMode, Params};
use super::recenter::recenter;
use super::refine::refine;
use super::window::{Frustum, density_counts, depth_pad, key_window};
use crate::frustum::{OnImage, Region, on_images, proj_f32};
use crate::iou::rect_iou;
use crate::kernels::inside::BoxConst;
use crate::kernels::step::{ShapeSet, StepIn, StepOut};
use crate::project::{Projection, rect_and_depths};
use crate::simd::min_max;
use crate::{Error, Proj};
use nalgebra::{Matrix3, Vector3};
use ndarray::ArrayView2;
use rayon::prelude::*;

/// Minimum camera depth of a frustum point (m), as the authors' crop.
pub const CROP_NEAR: f64 = 1e-5;

/// One camera of the rig.
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    pub p: Proj,
    pub width: f64,
    pub height: f64,
}

/// Why a 2D box produced no 3D box (`fnp.seeker.REASONS`, by code). The
/// search gives the first four; the Python side adds the 2D filters' codes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Reason {
    Ok = 0,
    /// the frustum holds no point
    NoPoints = 1,
    /// every candidate is beyond the range gate
    OutOfRange = 2,
    /// every candidate in range fails the IoU gate
    IouGate = 3,
    /// the 2D box was removed by the 2D NMS, or its box by the cross-camera NMS
    RemovedByNms = 4,
    /// the 2D score is below `min_score`
    BelowScore = 5,
}

impl Reason {
    /// Every reason, in code order.
    pub const ALL: [Reason; 6] = [
        Reason::Ok,
        Reason::NoPoints,
        Reason::OutOfRange,
        Reason::IouGate,
        Reason::RemovedByNms,
        Reason::BelowScore,
    ];

    /// The words of `SeekResult.reason`.
    pub fn label(self) -> &'static str {
        match self {
            Reason::Ok => "ok",
            Reason::NoPoints => "no points",
            Reason::OutOfRange => "nothing in range",
            Reason::IouGate => "IoU gate",
            Reason::RemovedByNms => "removed by NMS",
            Reason::BelowScore => "score",
        }
    }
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
    /// a step of the deeper free-space window, beyond the grid's far face
    extra: bool,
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
        || on_images(&points, &views, CROP_NEAR, Some(&regions)),
        || need_ground.then(|| GroundGrid::new(&points, prm.max_range + 20.0, prm.ground_plane)),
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
            .map(|&h| crate::kernels::inside::trig(h as f32))
            .collect();
        let m = prm.inside_margin as f32;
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
    // every frustum point, road included, is a ray for the free-space check
    let rays_of = members.clone();
    let members: Vec<usize> = obj.iter().map(|&k| members[k]).collect();
    // The (object) frustum points sorted by camera depth, once: the depth
    // window reads its quantiles off them, and the density count tests each
    // candidate only against the points within its depth extent.
    let fp = Frustum::new(points, &members, &cd.img);
    let d_lo = fp.quantile(prm.depth_quantiles.0).max(prm.depth_range.0);
    let d_hi = fp.quantile(prm.depth_quantiles.1).min(prm.depth_range.1);
    // A shape with a free-space core is also searched deeper, to the
    // `free_space_quantile` depth, by extra steps of the same size beyond the
    // far face: a candidate behind the object's front is crossed by the rays
    // that hit the front. The grid's own steps stay as they are, and the extra
    // candidates can only win through the free-space re-ranking.
    let deep = prm.free_space_weight > 0.0
        && prm.free_space_quantile > prm.depth_quantiles.1
        && shapes
            .set
            .dims
            .iter()
            .any(|d| core_half(*d, prm.free_space_core).is_some());
    let d_deep = if deep {
        fp.quantile(prm.free_space_quantile).min(prm.depth_range.1)
    } else {
        d_hi
    };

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
    // at most FS_EXTRA_STEPS extra steps, the grid's step or longer, evenly up to the deep end
    let (extra, t_max) = if deep && kd > 1 && d_hi > d_lo + 1e-6 && d_deep > d_hi {
        let t_max = (d_deep - d_lo) / (d_hi - d_lo);
        let n = ((t_max - 1.0) * (kd - 1) as f64).floor() as usize;
        (n.min(FS_EXTRA_STEPS), t_max)
    } else {
        (0, 1.0)
    };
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
    let projection = prm.projection();
    let pad = depth_pad(&cd.cam.p, prm.inside_margin as f32);
    let mut any_in_range = false;
    for step in 0..kd + extra {
        let t = if step >= kd {
            1.0 + (t_max - 1.0) * (step + 1 - kd) as f64 / extra as f64
        } else if kd > 1 {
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
            any_in_range |= step < kd;
            let centre = [
                out.centre[0][j] as f64,
                out.centre[1][j] as f64,
                out.centre[2][j] as f64,
            ];
            let (iou, dmin, dmax) = match projection {
                Projection::Clamp => (out.iou[j] as f64, out.dmin[j] as f64, out.dmax[j] as f64),
                Projection::Clip { .. } => {
                    let corners = set.corners(j, centre);
                    let (r, ds) =
                        rect_and_depths(&corners, &cd.cam.p, cd.cam.width, cd.cam.height, projection);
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
            cands.push(Cand {
                centre: c,
                j,
                iou,
                extra: step >= kd,
            });
        }
    }
    // the extra free-space steps only offer alternatives to the grid's box
    if cands.iter().all(|c| c.extra) {
        cands.clear();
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
    // normalised over the grid's own steps, so that the extra free-space
    // steps leave the grid's scores (and choice) as they are
    let any_own = cands.iter().any(|c| !c.extra);
    let cmax = cands
        .iter()
        .zip(&counts)
        .filter(|(c, _)| !c.extra || !any_own)
        .map(|(_, &n)| n)
        .max()
        .unwrap_or(0) as f64;
    let scores: Vec<f64> = cands
        .iter()
        .zip(&counts)
        .map(|(c, &cnt)| prm.density_weight * cnt as f64 / (cmax + 1e-8) + prm.iou_weight * c.iou)
        .collect();
    // First maximum wins; scores within 1e-6 of the best count as ties, so that
    // boxes that are the same shape (a square footprint turned by 90 degrees, or
    // headings 0 and pi) do not flip on float rounding.
    // the grid's choice is made among its own steps
    let own = |k: usize| !cands[k].extra || cands.iter().all(|c| c.extra);
    let top = (0..scores.len())
        .filter(|&k| own(k))
        .map(|k| scores[k])
        .fold(f64::NEG_INFINITY, f64::max);
    let mut i = (0..scores.len())
        .position(|k| own(k) && scores[k] >= top - 1e-6)
        .unwrap_or(0);
    if prm.free_space_weight > 0.0 {
        let boxes: Vec<[f64; 7]> = cands
            .iter()
            .map(|c| {
                let d = set.dims[c.j];
                [
                    c.centre[0] as f64,
                    c.centre[1] as f64,
                    c.centre[2] as f64,
                    d[0],
                    d[1],
                    d[2],
                    set.heading[c.j],
                ]
            })
            .collect();
        let rays: Vec<[f32; 3]> = rays_of
            .iter()
            .map(|&q| {
                let r = cd.img.idx[q] as usize;
                [points[[r, 0]], points[[r, 1]], points[[r, 2]]]
            })
            .collect();
        i = free_space_rerank(&boxes, &scores, &counts, cmax, i, &rays, prm);
    }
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
    // the object's points in crop order (the clustering's labels follow it)
    let object_points = || -> Vec<[f64; 3]> {
        members
            .iter()
            .map(|&q| {
                let r = cd.img.idx[q] as usize;
                [
                    points[[r, 0]] as f64,
                    points[[r, 1]] as f64,
                    points[[r, 2]] as f64,
                ]
            })
            .collect()
    };
    // the projected IoU of a moved box: a move is kept only if it still explains the 2D box
    let projected_iou = |b: &[f64; 7]| -> f64 {
        let (r, _) = rect_and_depths(
            &crate::boxes::corners(b),
            &cd.cam.p,
            cd.cam.width,
            cd.cam.height,
            projection,
        );
        r.map_or(0.0, |r| rect_iou(&r, &rect))
    };
    if prm.recenter
        && core_half(d, prm.free_space_core).is_none()
        && let Some(b) = recenter(&object_points(), &bbox)
        && projected_iou(&b) > prm.min_iou
    {
        // the oracle's terms (score, density, iou, n_inside) stay the grid candidate's
        bbox = b;
    }
    if prm.refine
        && let Some(g) = ground
    {
        let pts = object_points();
        let base = [anchor[0], anchor[1], anchor[2]].map(|a| a * bbox[3] / anchor[0]);
        if let Some(b) = refine(&pts, &bbox, base, g) {
            let riou = projected_iou(&b);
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

/// Candidates the free-space check looks at (by oracle score; the others
/// cannot win), and the rays it casts at most (an even subset).
const FS_TOP: usize = 64;
/// Extra depth steps of the deeper free-space window, at most.
const FS_EXTRA_STEPS: usize = 8;
const FS_RAYS: usize = 128;

/// The free-space re-ranking of the grid's best candidates: among the
/// [`FS_TOP`] best by oracle score, the one with the best
/// `score - free_space_weight * f / max n` (f: rays that cross its core and
/// end behind it, [`crossings`]) replaces the grid's choice `best` only if it
/// also scores higher than `best` does with that penalty and is crossed by
/// fewer rays, by at least 1 % of `best`'s count: the check acts on evidence
/// against the grid's box, never on the count alone.
fn free_space_rerank(
    boxes: &[[f64; 7]],
    scores: &[f64],
    counts: &[u32],
    cmax: f64,
    best: usize,
    rays: &[[f32; 3]],
    prm: &Params,
) -> usize {
    let step = rays.len().div_ceil(FS_RAYS).max(1);
    let sub: Vec<[f32; 3]> = rays.iter().step_by(step).copied().collect();
    let weight = rays.len() as f64 / sub.len().max(1) as f64;
    let f = |k: usize| crossings(&sub, &boxes[k], prm.free_space_core) as f64 * weight;
    let pen = |k: usize, fk: f64| scores[k] - prm.free_space_weight * fk / (cmax + 1e-8);
    let mut order: Vec<usize> = (0..scores.len()).collect();
    if order.len() > FS_TOP {
        order.select_nth_unstable_by(FS_TOP - 1, |&a, &b| {
            scores[b].total_cmp(&scores[a]).then(a.cmp(&b))
        });
        order.truncate(FS_TOP);
    }
    order.sort_unstable();
    let f_best = f(best);
    let s_best = pen(best, f_best);
    let mut pick = (best, s_best, f_best);
    for &k in &order {
        let fk = f(k);
        let sk = pen(k, fk);
        if sk > pick.1 + 1e-9 {
            pick = (k, sk, fk);
        }
    }
    if pick.0 != best && pick.2 < f_best - 0.01 * (counts[best] as f64).max(1.0) {
        pick.0
    } else {
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::project::rect_of_corners;
    use crate::seek::ProjectionMode;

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
            projection: ProjectionMode::Clamp,
            near_plane: 0.1,
            height_mode: HeightMode::Frustum,
            ground_clearance: 0.2,
            ground_plane: false,
            refine: false,
            free_space_weight: 0.0,
            free_space_core: 0.4,
            free_space_quantile: 0.9,
            recenter: false,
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
    fn free_space_rerank_acts_on_evidence_against_the_best() {
        // candidate 0 (the grid's best) sits in front of a wall of returns at
        // x = 30 that its rays cross; candidate 1 scores a little lower and is
        // crossed by none
        let boxes = [
            [10.0, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0],
            [30.5, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0],
        ];
        let rays: Vec<[f32; 3]> = (0..50).map(|k| [30.0, -0.5 + 0.02 * k as f32, 0.0]).collect();
        let counts = [50, 40];
        let prm = Params {
            free_space_weight: 2.0,
            ..params()
        };
        assert_eq!(
            free_space_rerank(&boxes, &[1.8, 1.6], &counts, 50.0, 0, &rays, &prm),
            1
        );
        // too weak a penalty to outweigh the score difference
        let weak = Params {
            free_space_weight: 0.05,
            ..params()
        };
        assert_eq!(
            free_space_rerank(&boxes, &[1.8, 1.6], &counts, 50.0, 0, &rays, &weak),
            0
        );
        // no evidence against the best: it stays
        let far: Vec<[f32; 3]> = rays.iter().map(|p| [p[0], p[1] + 20.0, p[2]]).collect();
        assert_eq!(
            free_space_rerank(&boxes, &[1.8, 1.9], &counts, 50.0, 0, &far, &prm),
            0
        );
    }

    #[test]
    fn free_space_keeps_a_box_nothing_speaks_against() {
        let (pts, gt) = scene();
        let cam = camera();
        let corners = crate::boxes::corners(&gt);
        let r = rect_of_corners(&corners, &cam.p, cam.width, cam.height, Projection::Clamp).unwrap();
        let b2 = ndarray::Array2::from_shape_vec((1, 4), r.map(|v| v as f32).to_vec()).unwrap();
        let anchors = ndarray::array![[4.0f32, 2.0, 1.5]];
        let off = seek(pts.view(), b2.view(), &[0], anchors.view(), &[cam], &params()).unwrap();
        let on = Params {
            free_space_weight: 2.0,
            ..params()
        };
        let on = seek(pts.view(), b2.view(), &[0], anchors.view(), &[cam], &on).unwrap();
        assert_eq!(off[0].bbox, on[0].bbox);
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

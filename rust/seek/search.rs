//! The search: per 2D box, the frustum's depth window, the candidates of
//! every depth step, the range and IoU gates, the density count, the oracle
//! (`seek::oracle`) and the fitting of its choice (`seek::fit`, `recenter`,
//! `refine`); the module doc of `seek` describes the algorithm.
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

use super::elevation::on_the_edges;
use super::exclusive::{Held, claims, shared};
use super::fit::{self, Kind, SizePrior, in_box, in_footprint};
use super::freespace::core_half;
use super::ground::GroundGrid;
use super::oracle::{self, Cand};
use super::params::{HeightMode, Params};
use super::recenter::{recenter, to_the_band};
use super::refine::refine;
use super::views;
use super::window::{Frustum, density_counts, depth_pad, key_window};
use crate::frustum::{OnImage, Region, on_images, proj_f32};
use crate::iou::rect_iou;
use crate::kernels::inside::BoxConst;
use crate::kernels::step::{ShapeSet, StepIn, StepOut};
use crate::project::{Projection, focal_y, rect_and_depths};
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
    /// how far the final box can be trusted, in [0, 1]: the IoU of its
    /// projection with the 2D box times `n / (n + QUALITY_RETURNS)`, n the
    /// object returns inside it (`Found::quality` ranks pseudo-labels)
    pub quality: f32,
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
            quality: 0.0,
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
    /// the rows in front of the camera but off its image, with the borders
    /// they lie past (`past_borders`); only with the fitting stage and a 2D
    /// box of this camera cut by its border (`beyond_the_image`)
    off_image: Vec<(u32, u8)>,
}

impl CamData<'_> {
    /// xyz of on-image point `m` (an index into `img`).
    fn xyz(&self, points: &ArrayView2<f32>, m: usize) -> [f32; 3] {
        let r = self.img.idx[m] as usize;
        [points[[r, 0]], points[[r, 1]], points[[r, 2]]]
    }

    fn unproject(&self, u: f64, v: f64, d: f64) -> [f64; 3] {
        let p = &self.cam.p;
        let h = Vector3::new(u * d - p[(0, 3)], v * d - p[(1, 3)], d - p[(2, 3)]);
        let x = self.minv * h;
        [x[0], x[1], x[2]]
    }
}

/// Seek one 3D box per 2D box.
///
/// `boxes2d` (K, 4) px, `cams[k]` the camera of box k, `anchors` (K, 3) the
/// class anchor (l, w, h) of box k, or (K, 6) with the class's size spreads
/// (one sd of l, w, h; the fitting stage's prior, 0 where absent) after it,
/// `points` (N, 3+C).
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
        let off_image = off_image_rows(&points, &boxes2d, cam_of, c, cam, prm);
        data.push(CamData {
            cam,
            minv,
            img,
            off_image,
        });
    }
    // the candidate shapes of each distinct anchor and spread (boxes of one class share them)
    let (shape_of, shapes) = shapes_of(anchors, boxes2d.nrows(), prm);
    let rect_of = |k: usize| -> [f64; 4] { std::array::from_fn(|j| boxes2d[[k, j]] as f64) };
    let search = |k: usize, scratch: &mut Scratch, excluded: &[[f64; 7]]| {
        let cam = &data[cam_of[k]];
        let shapes = &shapes[shape_of[k]];
        seek_one(
            &points,
            cam,
            rect_of(k),
            shapes,
            ground.as_ref(),
            excluded,
            prm,
            scratch,
        )
    };
    let mut found: Vec<Found> = (0..boxes2d.nrows())
        .into_par_iter()
        .map_init(Scratch::default, |scratch, k| search(k, scratch, &[]))
        .collect();
    if prm.exclusive_returns {
        let claimed = claimed_boxes(&points, &data, boxes2d, cam_of, &found);
        let again: Vec<(usize, Found)> = claimed
            .par_iter()
            .enumerate()
            .filter(|(_, by)| !by.is_empty())
            .map_init(Scratch::default, |scratch, (k, by)| {
                let excluded: Vec<[f64; 7]> = by.iter().map(|&j| found[j].bbox.map(|v| v as f64)).collect();
                (k, search(k, scratch, &excluded))
            })
            .collect();
        for (k, f) in again {
            found[k] = f;
        }
    }
    if prm.two_views {
        one_box_per_object(&points, &data, boxes2d, cam_of, &shape_of, &mut found, prm);
    }
    Ok(found)
}

/// An object in two cameras' views gets one box (`seek::views`): 2D boxes of
/// one class in two cameras, one of them cut by its image's border, that
/// share object returns (more than `ground_clearance` above the found box's
/// bottom: the road under both says nothing of the object) are paired, and both take
/// the box whose projections explain both 2D boxes best, if it passes the
/// other's gates (projected IoU above `min_iou`, the centre in its frustum).
/// The oracle's terms of the box that takes the other's stay its own; its
/// `iou`, `n_inside` and `quality` are the taken box's in its own view.
fn one_box_per_object(
    points: &ArrayView2<f32>,
    data: &[CamData],
    boxes2d: ArrayView2<f32>,
    cam_of: &[usize],
    class_of: &[usize],
    found: &mut [Found],
    prm: &Params,
) {
    let n = found.len();
    let rect_of = |k: usize| -> [f64; 4] { std::array::from_fn(|j| boxes2d[[k, j]] as f64) };
    let cam_at = |k: usize| data[cam_of[k]].cam;
    let cut: Vec<[bool; 4]> = (0..n)
        .map(|k| truncated(rect_of(k), cam_at(k).width, cam_at(k).height))
        .collect();
    let may = |a: usize, b: usize| {
        found[a].reason == Reason::Ok
            && found[b].reason == Reason::Ok
            && cam_of[a] != cam_of[b]
            && class_of[a] == class_of[b]
            && (cut[a].contains(&true) || cut[b].contains(&true))
    };
    // the object returns (rows of the sweep, sorted) of each box that may pair: a
    // frame of one camera, or with no partner for any box, reads none
    let pairable: Vec<bool> = (0..n).map(|a| (0..n).any(|b| b != a && may(a, b))).collect();
    if !pairable.contains(&true) {
        return;
    }
    let rows: Vec<Vec<usize>> = (0..n)
        .into_par_iter()
        .map(|k| {
            if !pairable[k] {
                return Vec::new();
            }
            let cam = &data[cam_of[k]];
            // above the box's bottom (the ground under it): the road under both boxes
            // says nothing of the object
            let b = &found[k].bbox;
            let floor = b[2] - 0.5 * b[5] + prm.ground_clearance as f32;
            let mut r: Vec<usize> = cam
                .img
                .inside(rect_of(k))
                .into_iter()
                .filter(|&m| cam.xyz(points, m)[2] > floor)
                .map(|m| cam.img.idx[m] as usize)
                .collect();
            r.sort_unstable();
            r
        })
        .collect();
    let in_both = |a: usize, b: usize| {
        if may(a, b) { shared(&rows[a], &rows[b]) } else { 0 }
    };
    let piou = |b: &[f64; 7], k: usize| projected_iou(cam_at(k), rect_of(k), b, prm);
    for (a, b) in views::pairs(n, in_both, 1) {
        let boxes = [a, b].map(|k| found[k].bbox.map(|v| v as f64));
        let e = boxes.map(|x| [piou(&x, a), piou(&x, b)]);
        let w = views::choose(e);
        // the loser takes the winner's box, if it passes the loser's gates
        let (loser, view) = if w == 0 { (b, 1) } else { (a, 0) };
        let riou = e[w][view];
        if riou > prm.min_iou && in_frustum(cam_at(loser), rect_of(loser), cut[loser])(&boxes[w]) {
            let inside = returns_of(&boxes[w]);
            let held = rows[loser]
                .iter()
                .filter(|&&r| inside(&std::array::from_fn(|j| points[[r, j]] as f64)))
                .count();
            let f = &mut found[loser];
            f.bbox = boxes[w].map(|v| v as f32);
            f.iou = riou as f32;
            f.n_inside = held as i64;
            f.quality = (riou * held as f64 / (held as f64 + QUALITY_RETURNS)) as f32;
        }
    }
}

/// The candidate shapes of each distinct anchor and spread among the `n` rows
/// of `anchors` (boxes of one class share them), and each row's shape index.
fn shapes_of(anchors: ArrayView2<f32>, n: usize, prm: &Params) -> (Vec<usize>, Vec<Shapes>) {
    let mut anchor_list: Vec<[f32; 6]> = Vec::new();
    let shape_of: Vec<usize> = (0..n)
        .map(|k| {
            let a: [f32; 6] =
                std::array::from_fn(|j| if j < anchors.ncols() { anchors[[k, j]] } else { 0.0 });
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
        .map(|a| {
            let prior = SizePrior {
                mean: [a[0], a[1], a[2]].map(|v| v as f64),
                spread: [a[3], a[4], a[5]].map(|v| v as f64),
            };
            Shapes::new(prior, prm)
        })
        .collect();
    (shape_of, shapes)
}

/// For each found box, the better boxes of its camera that claim its returns
/// (`seek::exclusive`): its returns are its frustum's points in or on its box.
fn claimed_boxes(
    points: &ArrayView2<f32>,
    data: &[CamData],
    boxes2d: ArrayView2<f32>,
    cam_of: &[usize],
    found: &[Found],
) -> Vec<Vec<usize>> {
    let returns: Vec<Vec<usize>> = (0..found.len())
        .into_par_iter()
        .map(|k| {
            let f = &found[k];
            if f.reason != Reason::Ok {
                return Vec::new();
            }
            let cam = &data[cam_of[k]];
            let b = f.bbox.map(|v| v as f64);
            let inside = returns_of(&b);
            let rect: [f64; 4] = std::array::from_fn(|j| boxes2d[[k, j]] as f64);
            let mut r: Vec<usize> = cam
                .img
                .inside(rect)
                .into_iter()
                .filter(|&m| inside(&cam.xyz(points, m).map(|v| v as f64)))
                .collect();
            r.sort_unstable();
            r
        })
        .collect();
    let held: Vec<Option<Held>> = found
        .iter()
        .zip(&returns)
        .enumerate()
        .map(|(k, (f, r))| {
            (f.reason == Reason::Ok).then(|| Held {
                camera: cam_of[k],
                quality: f.quality as f64,
                returns: r,
            })
        })
        .collect();
    claims(&held)
}

/// The test of box `b`'s returns: the points inside it, its footprint grown
/// by [`fit::COUNT_MARGIN`] (returns lie on an object's faces, which a fitted
/// box may leave a few centimetres outside).
fn returns_of(b: &[f64; 7]) -> impl Fn(&[f64; 3]) -> bool {
    in_box(b, fit::COUNT_MARGIN)
}

/// The candidate shapes of one anchor, with what every frustum reads of them.
struct Shapes {
    anchor: [f64; 3],
    /// the class's size distribution (its mean is `anchor`)
    prior: SizePrior,
    /// how the fitting stage treats the class
    kind: Kind,
    set: ShapeSet,
    /// (sin, cos) of each shape's heading, as `boxes::trig` gives them
    trigs: Vec<(f32, f32)>,
    /// largest half-diagonal of a footprint (m)
    reach: f64,
    /// half sizes of the inside test, f32 as in `BoxConst::with_trig`:
    /// dx/2 + margin, dy/2 + margin, dz/2
    half: Vec<[f32; 3]>,
    /// the oracle's height term's relative spread (None: no term)
    height_sigma: Option<f64>,
}

impl Shapes {
    fn new(prior: SizePrior, prm: &Params) -> Self {
        let anchor = prior.mean;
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
        // the height term reads the clipped projection's rectangle
        let height_sigma = match prm.projection() {
            Projection::Clip { .. } => oracle::height_sigma(prior.mean[2], prior.spread[2], prm),
            Projection::Clamp => None,
        };
        Shapes {
            anchor,
            prior,
            height_sigma,
            kind: Kind::of(anchor, prm.free_space_core),
            set,
            trigs,
            reach,
            half,
        }
    }

    /// Candidate `c` as a box `[x, y, z, dx, dy, dz, heading]`.
    fn placed(&self, c: &Cand) -> [f64; 7] {
        let d = self.set.dims[c.shape];
        let [x, y, z] = c.centre.map(|v| v as f64);
        [x, y, z, d[0], d[1], d[2], self.set.heading[c.shape]]
    }
}

/// Buffers one thread reuses from frustum to frustum.
#[derive(Default)]
struct Scratch {
    out: StepOut,
    /// each shape's centre z at the current depth step
    cz: Vec<f32>,
    cands: Vec<Cand>,
    /// inside-test constants of each candidate
    consts: Vec<BoxConst>,
    /// depth-key window of each candidate
    windows: Vec<(u32, u32)>,
}

/// Seek the 3D box of one 2D box `rect` (px) of camera `cam`: the phases
/// in order, each a function below.
#[allow(clippy::too_many_arguments)] // the search's whole context, one per phase
fn seek_one(
    points: &ArrayView2<f32>,
    cam: &CamData,
    rect: [f64; 4],
    shapes: &Shapes,
    ground: Option<&GroundGrid>,
    excluded: &[[f64; 7]],
    prm: &Params,
    scratch: &mut Scratch,
) -> Found {
    let mut frustum = cam.img.inside(rect);
    // the returns of the better boxes that claimed this one are theirs (`seek::exclusive`)
    let claimers: Vec<_> = excluded.iter().map(returns_of).collect();
    if !excluded.is_empty() {
        frustum.retain(|&m| {
            let p = cam.xyz(points, m).map(|v| v as f64);
            !claimers.iter().any(|theirs| theirs(&p))
        });
    }
    let n = frustum.len();
    if n == 0 {
        return Found::none(Reason::NoPoints, 0);
    }
    let height_ground = if prm.height_mode == HeightMode::Ground {
        ground
    } else {
        None
    };
    let object = object_returns(points, cam, &frustum, height_ground, prm);
    // The object's frustum points sorted by camera depth, once: the depth
    // window reads its quantiles off them, and the density count tests each
    // candidate only against the points within its depth extent.
    let sorted = Frustum::new(points, &object, &cam.img);
    let window = DepthWindow::new(&sorted, shapes, pinhole_depth(cam.cam, rect, shapes), prm);
    let axis = frustum_axis(cam, rect, &window, &sorted, prm);
    if let Err(reason) = candidates(
        cam,
        rect,
        shapes,
        &axis,
        &window,
        height_ground,
        excluded,
        prm,
        scratch,
    ) {
        return Found::none(reason, n);
    }
    let Scratch {
        cands,
        consts,
        windows,
        ..
    } = scratch;
    let counts = density_counts(&sorted, consts, windows);
    let (scores, cmax) = oracle::scores(cands, &counts, shapes.height_sigma, prm);
    let mut i = oracle::choose(cands, &scores);
    if prm.free_space_weight > 0.0 {
        let boxes: Vec<[f64; 7]> = cands.iter().map(|c| shapes.placed(c)).collect();
        // every frustum point, road included, is a ray for the free-space check
        let rays: Vec<[f32; 3]> = frustum.iter().map(|&m| cam.xyz(points, m)).collect();
        i = oracle::free_space_rerank(&boxes, &scores, &counts, cmax, i, &rays, prm);
    }
    let chosen = &cands[i];
    let (bbox, iou, quality) = fit_chosen(points, cam, rect, &object, &claimers, shapes, chosen, ground, prm);
    Found {
        bbox: bbox.map(|v| v as f32),
        score: scores[i] as f32,
        density: (counts[i] as f64 / (cmax + 1e-8)) as f32,
        iou: iou as f32,
        quality: quality as f32,
        n_points: n as i64,
        n_inside: counts[i] as i64,
        n_candidates: cands.len() as i64,
        reason: Reason::Ok,
    }
}

/// The object's returns among the frustum points `frustum` (indices into
/// the camera's `OnImage`). In ground mode the ground returns inside the 2D
/// box (the road at the object's feet and behind it) are set aside, so that
/// the depth window and the density describe the object, not the road;
/// unless fewer than 3 points would remain.
fn object_returns(
    points: &ArrayView2<f32>,
    cam: &CamData,
    frustum: &[usize],
    ground: Option<&GroundGrid>,
    prm: &Params,
) -> Vec<usize> {
    let Some(g) = ground else {
        return frustum.to_vec();
    };
    let mut cache = std::collections::HashMap::new();
    let above: Vec<usize> = frustum
        .iter()
        .copied()
        .filter(|&m| {
            let [x, y, z] = cam.xyz(points, m).map(|v| v as f64);
            match g.ground_cached(x, y, &mut cache) {
                Some(gz) => z > gz + prm.ground_clearance,
                None => true,
            }
        })
        .collect();
    if above.len() >= 3 { above } else { frustum.to_vec() }
}

/// The camera-depth window of the candidates (m): `lo`..`hi` from the
/// quantiles of the object points' depth, clamped to `depth_range`.
struct DepthWindow {
    lo: f64,
    hi: f64,
    /// A shape with a free-space core is also searched deeper, to the
    /// `free_space_quantile` depth, by extra steps of the same size beyond
    /// the far face: a candidate behind the object's front is crossed by the
    /// rays that hit the front. The grid's own steps stay as they are, and
    /// the extra candidates can only win through the free-space re-ranking.
    /// `deep` = `hi` when there are none.
    deep: f64,
    /// With `Params::pinhole_window`, the nearest depth the 2D box's height
    /// allows ([`pinhole_depth`]) where it lies beyond `hi`: the grid goes on
    /// to it, by at most [`PINHOLE_STEPS`] steps of the grid's size or longer,
    /// on the ray through the 2D box's centre. The quantiles read the
    /// frustum's returns, and where most of them are an occluder's (a far car
    /// behind a parked one, a hedge) or the object has one or two, `hi` stops
    /// short of every depth the object can stand at. The grid's own steps stay
    /// as they are.
    beyond: Option<f64>,
}

/// The most steps the grid goes on by, past its far face, to the pinhole
/// depth: a bound on the cost. (1, 3, 5, 10 and 20 give the same figures to
/// 0.001 on every source of the shared data; docs/seeker-fidelity.md.)
const PINHOLE_STEPS: usize = 5;

impl DepthWindow {
    fn new(sorted: &Frustum, shapes: &Shapes, pinhole: Option<f64>, prm: &Params) -> Self {
        let lo = sorted.quantile(prm.depth_quantiles.0).max(prm.depth_range.0);
        let hi = sorted.quantile(prm.depth_quantiles.1).min(prm.depth_range.1);
        let searched_deeper = prm.free_space_weight > 0.0
            && prm.free_space_quantile > prm.depth_quantiles.1
            && shapes
                .set
                .dims
                .iter()
                .any(|d| core_half(*d, prm.free_space_core).is_some());
        let deep = if searched_deeper {
            sorted.quantile(prm.free_space_quantile).min(prm.depth_range.1)
        } else {
            hi
        };
        let beyond = pinhole
            .filter(|_| prm.pinhole_window)
            .map(|d| d.min(prm.depth_range.1))
            .filter(|&d| d > hi);
        DepthWindow { lo, hi, deep, beyond }
    }

    /// The centre (LiDAR frame) of each depth step on the frustum's `axis`
    /// (`lo` to `hi`), and whether it is one of the free-space window's extra
    /// steps: the grid's `depth_steps` steps, then its steps on to the pinhole
    /// depth, then the extra ones (at most `FS_EXTRA_STEPS`, the grid's step or
    /// longer, evenly up to the deep end).
    fn steps(
        &self,
        cam: &CamData,
        rect: [f64; 4],
        axis: &[[f64; 3]; 2],
        prm: &Params,
    ) -> Vec<([f64; 3], bool)> {
        let [near, far] = *axis;
        let on_axis = |t: f64| -> [f64; 3] { std::array::from_fn(|a| near[a] + (far[a] - near[a]) * t) };
        let steps = prm.depth_steps;
        let grid_t = |k: usize| {
            if steps > 1 {
                k as f64 / (steps - 1) as f64
            } else {
                0.0
            }
        };
        let mut out: Vec<([f64; 3], bool)> = (0..steps).map(|k| (on_axis(grid_t(k)), false)).collect();
        if let Some(d) = self.beyond {
            // the grid's step (none in a window of one depth: then the most steps)
            let step = (self.hi - self.lo) * grid_t(1);
            let n = if step > 0.0 {
                ((d - self.hi) / step).ceil() as usize
            } else {
                PINHOLE_STEPS
            };
            let n = n.clamp(1, PINHOLE_STEPS);
            let (u, v) = (0.5 * (rect[0] + rect[2]), 0.5 * (rect[1] + rect[3]));
            out.extend((1..=n).map(|k| {
                (
                    cam.unproject(u, v, self.hi + (d - self.hi) * k as f64 / n as f64),
                    false,
                )
            }));
        }
        if steps > 1 && self.hi > self.lo + 1e-6 && self.deep > self.hi {
            let t_max = (self.deep - self.lo) / (self.hi - self.lo);
            let extra = (((t_max - 1.0) * (steps - 1) as f64).floor() as usize).min(FS_EXTRA_STEPS);
            out.extend((1..=extra).map(|k| (on_axis(1.0 + (t_max - 1.0) * k as f64 / extra as f64), true)));
        }
        out
    }
}

/// The nearest camera depth (m) the 2D box `rect`'s height allows: where the
/// class's shortest plausible object (`SizePrior::lo`, the mean height less
/// two spreads) projects as tall as the box, `fy h / (y2 - y1)`
/// (`project::focal_y`); nothing of the class stands nearer. None for a box
/// cut by the image's top or bottom border (its height is not the object's)
/// or without height.
fn pinhole_depth(cam: &Camera, rect: [f64; 4], shapes: &Shapes) -> Option<f64> {
    let cut = truncated(rect, cam.width, cam.height);
    let h = rect[3] - rect[1];
    (!cut[1] && !cut[3] && h > 0.0).then(|| focal_y(&cam.p) * shapes.prior.lo(2) / h)
}

/// The frustum solid between the window's depths, as the centres of its near
/// and far faces (LiDAR frame): the line the depth steps are placed on.
fn frustum_axis(
    cam: &CamData,
    rect: [f64; 4],
    window: &DepthWindow,
    sorted: &Frustum,
    prm: &Params,
) -> [[f64; 3]; 2] {
    // corners (right,bottom) (right,top) (left,top) (left,bottom), near then far
    let [x1, y1, x2, y2] = rect;
    let uv = [[x2, y2], [x2, y1], [x1, y1], [x1, y2]];
    let mut corners: [[f64; 3]; 8] = std::array::from_fn(|i| {
        let d = if i < 4 { window.lo } else { window.hi };
        cam.unproject(uv[i % 4][0], uv[i % 4][1], d)
    });
    if prm.clamp_to_points {
        // axis by axis in the LiDAR frame, as the authors (clamp_bottom = 1):
        // bounds = intersection of the points' and the corners' extents
        let pts = &sorted.pts;
        for (a, col) in [&pts.x, &pts.y, &pts.z].into_iter().enumerate() {
            let (pmin, pmax) = min_max(&col[..sorted.len]);
            let (pmin, pmax) = (pmin as f64, pmax as f64);
            let cmin = corners.iter().map(|c| c[a]).fold(f64::INFINITY, f64::min);
            let cmax = corners.iter().map(|c| c[a]).fold(f64::NEG_INFINITY, f64::max);
            let (lo, hi) = (pmin.max(cmin), pmax.min(cmax));
            for c in corners.iter_mut() {
                c[a] = c[a].max(lo).min(hi); // lo > hi gives hi, like torch.clamp
            }
        }
    }
    let mean =
        |cs: &[[f64; 3]]| -> [f64; 3] { std::array::from_fn(|a| cs.iter().map(|c| c[a]).sum::<f64>() / 4.0) };
    [mean(&corners[..4]), mean(&corners[4..])]
}

/// Every (heading, scale) shape placed at each depth step of `axis` at
/// once, gated by range and projected IoU: the survivors go into
/// `scratch.cands` (with their inside-test constants and depth windows).
/// The error is why none survived.
#[allow(clippy::too_many_arguments)] // the phases share the search's whole context
fn candidates(
    cam: &CamData,
    rect: [f64; 4],
    shapes: &Shapes,
    axis: &[[f64; 3]; 2],
    window: &DepthWindow,
    ground: Option<&GroundGrid>,
    excluded: &[[f64; 7]],
    prm: &Params,
    scratch: &mut Scratch,
) -> Result<(), Reason> {
    let set = &shapes.set;
    let pf = proj_f32(&cam.cam.p);
    let Scratch {
        out,
        cz,
        cands,
        consts,
        windows,
    } = scratch;
    cz.resize(set.padded, 0.0);
    cands.clear();
    consts.clear();
    windows.clear();
    let projection = prm.projection();
    let pad = depth_pad(&cam.cam.p, prm.inside_margin as f32);
    // the footprints of the boxes that claimed this one (`seek::exclusive`), built once
    let claimers: Vec<_> = excluded.iter().map(|b| in_footprint(b, 0.0)).collect();
    let mut any_in_range = false;
    for (c, is_extra) in window.steps(cam, rect, axis, prm) {
        let ground_z = ground.and_then(|g| g.ground_at(c[0], c[1], shapes.reach + 1.0));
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
            width: cam.cam.width as f32,
            height: cam.cam.height as f32,
            rect: rect.map(|v| v as f32),
        };
        crate::simd::seek_step(set, inp, out);
        #[allow(clippy::needless_range_loop)] // j indexes a dozen parallel arrays
        for j in 0..set.n {
            if !out.in_range[j] {
                continue;
            }
            any_in_range |= !is_extra;
            let centre = [out.centre[0][j], out.centre[1][j], out.centre[2][j]];
            let (iou, dmin, dmax, height_ratio) = match projection {
                Projection::Clamp => (
                    out.iou[j] as f64,
                    out.dmin[j] as f64,
                    out.dmax[j] as f64,
                    f64::NAN,
                ),
                Projection::Clip { .. } => clipped_iou_and_depths(cam, rect, set, j, centre, projection),
            };
            if iou <= prm.min_iou {
                continue;
            }
            // objects do not overlap: no candidate stands in a box that claimed this one
            let c64 = centre.map(|v| v as f64);
            if claimers.iter().any(|under| under(&c64)) {
                continue;
            }
            let ([hx, hy, hz], (sin, cos)) = (shapes.half[j], shapes.trigs[j]);
            consts.push(BoxConst {
                cx: centre[0],
                cy: centre[1],
                cz: centre[2],
                cos,
                sin,
                hx,
                hy,
                hz,
            });
            windows.push(key_window(dmin - pad, dmax + pad));
            cands.push(Cand {
                centre,
                shape: j,
                iou,
                extra: is_extra,
                height_ratio,
            });
        }
    }
    // the extra free-space steps only offer alternatives to the grid's box
    if cands.iter().all(|c| c.extra) {
        cands.clear();
    }
    if cands.is_empty() {
        return Err(if any_in_range {
            Reason::IouGate
        } else {
            Reason::OutOfRange
        });
    }
    Ok(())
}

/// The `clip` projection's IoU with `rect` of shape `j` placed at `centre`,
/// the camera-depth range of its corners (the step kernel gives the `clamp`
/// projection's own) and its height over `rect`'s (NaN where it does not
/// project or `rect` has no height).
fn clipped_iou_and_depths(
    cam: &CamData,
    rect: [f64; 4],
    set: &ShapeSet,
    j: usize,
    centre: [f32; 3],
    projection: Projection,
) -> (f64, f64, f64, f64) {
    let corners = set.corners(j, centre.map(|v| v as f64));
    let (r, ds) = rect_and_depths(&corners, &cam.cam.p, cam.cam.width, cam.cam.height, projection);
    let lo = ds.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = ds.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let h = rect[3] - rect[1];
    let ratio = r.map_or(f64::NAN, |r| if h > 0.0 { (r[3] - r[1]) / h } else { f64::NAN });
    (r.map_or(0.0, |r| rect_iou(&r, &rect)), lo, hi, ratio)
}

/// The oracle's chosen candidate as a box, then moved onto its returns
/// where that is asked for and still explains the 2D box: re-centring of
/// thin shapes (`seek::recenter`), the L-shape refinement (`seek::refine`).
/// Returns the box, the projected IoU that `Found::iou` reports (the grid
/// candidate's, as its other oracle terms, unless the L-shape refinement
/// moved it) and `Found::quality`.
#[allow(clippy::too_many_arguments)] // the phases share the search's whole context
fn fit_chosen(
    points: &ArrayView2<f32>,
    cam: &CamData,
    rect: [f64; 4],
    object: &[usize],
    claimers: &[impl Fn(&[f64; 3]) -> bool],
    shapes: &Shapes,
    chosen: &Cand,
    ground: Option<&GroundGrid>,
    prm: &Params,
) -> ([f64; 7], f64, f64) {
    let mut bbox = shapes.placed(chosen);
    let mut iou = chosen.iou;
    let dims = shapes.set.dims[chosen.shape];
    // the object's points in crop order (the clustering's labels follow it)
    let mut pts: Vec<[f64; 3]> = object
        .iter()
        .map(|&m| cam.xyz(points, m).map(|v| v as f64))
        .collect();
    // A 2D box on the image border is cut by the image, not the object: the
    // LiDAR sees the rest of it beyond the border (`beyond_the_image`)
    let cut = truncated(rect, cam.cam.width, cam.cam.height);
    let theirs = |p: &[f64; 3]| claimers.iter().any(|claim| claim(p));
    // the fit reads returns up to the class's tallest plausible object and a little
    let top = shapes.prior.hi(2) + 0.3;
    if prm.fit && cut.contains(&true) {
        let beyond = beyond_the_image(points, &cam.off_image, &bbox, fit::REACH, top, cut);
        pts.extend(beyond.filter(|p| !theirs(p)));
    }
    // the projected IoU of a moved box: a move is kept only if it still explains the 2D box
    let projected_iou = |b: &[f64; 7]| projected_iou(cam.cam, rect, b, prm);
    let in_frustum = in_frustum(cam.cam, rect, cut);
    let explains = |b: &[f64; 7]| -> Option<f64> {
        let riou = projected_iou(b);
        (riou > prm.min_iou && in_frustum(b)).then_some(riou)
    };
    if prm.fit {
        let prior = &shapes.prior;
        let near = fit::object_cluster(&pts, &bbox, top);
        let cluster: Vec<[f64; 3]> = near.iter().map(|&k| pts[k]).collect();
        match shapes.kind {
            Kind::Vehicle => {
                // the grid's box and the fits to the cluster and to its whole
                // component, by projected IoU + share of the object's returns held
                let grown = (prm.grow_cluster && fit::goes_beyond(&pts, &near, &bbox))
                    .then(|| {
                        // the component may reach a plausible length past the image's
                        // border: those returns too, beyond the footprint read so far
                        let mut more = Vec::new();
                        if cut.contains(&true) {
                            let far = prior.hi(0).max(prior.hi(1)) + fit::REACH;
                            let read = in_footprint(&bbox, fit::REACH);
                            let past = beyond_the_image(points, &cam.off_image, &bbox, far, top, cut);
                            more.extend(past.filter(|p| !read(p) && !theirs(p)));
                        }
                        fit::grown_cluster(&pts, &more, &near, &bbox, top, prior)
                    })
                    .flatten();
                let object = grown.as_ref().map_or(&cluster[..], |g| &g.pts[..]);
                let mut best = (bbox, iou + fit::share_inside(object, &bbox));
                let mut fits = fit::fit_vehicle(&cluster, &bbox, prior);
                if let Some(g) = &grown {
                    fits.extend(fit::fit_grown(g, &bbox, prior));
                }
                for h in fits {
                    if let Some(riou) = explains(&h) {
                        let s = riou + fit::share_inside(object, &h);
                        if s > best.1 {
                            best = (h, s);
                        }
                    }
                }
                bbox = best.0;
            }
            kind => {
                let b = fit::fit_thin(&cluster, &bbox, prior, kind);
                if explains(&b).is_some() {
                    bbox = b;
                }
            }
        }
    }
    // a box that holds no returns where its projection allows some
    if prm.fit
        && let Some(b) = band_move(
            cam.cam,
            &pts[..object.len()],
            &bbox,
            dims[0] / shapes.anchor[0],
            prm,
        )
        && explains(&b).is_some()
    {
        bbox = b;
    }
    if prm.recenter
        && core_half(dims, prm.free_space_core).is_none()
        && let Some(b) = recenter(&pts, &bbox)
        && explains(&b).is_some()
    {
        // the oracle's terms (score, density, iou, n_inside) stay the grid candidate's
        bbox = b;
    }
    if prm.refine
        && let Some(g) = ground
    {
        let anchor = shapes.anchor;
        let base = anchor.map(|a| a * bbox[3] / anchor[0]);
        if let Some(b) = refine(&pts, &bbox, base, g) {
            let riou = projected_iou(&b);
            if riou > prm.min_iou {
                bbox = b;
                iou = riou;
            }
        }
    }
    // the bottom and the height from the 2D box's edges (`elevation`)
    if prm.fit
        && let Some(b) = on_the_edges(&bbox, rect, cut, cam.cam, prm, &shapes.prior)
        && explains(&b).is_some()
    {
        bbox = b;
    }
    let quality = {
        let n = fit::count_inside(&pts, &bbox, fit::COUNT_MARGIN) as f64;
        projected_iou(&bbox) * n / (n + QUALITY_RETURNS)
    };
    (bbox, iou, quality)
}

/// The returns at which `Found::quality` gives a box's projected IoU half its
/// weight: a box that holds none of its object's returns is a guess. (1 ranks
/// best by Spearman's rho with the 3D IoU over the shared KITTI classes and
/// nuScenes groups of 0, 1 and 5: docs/seeker-fidelity.md.)
pub const QUALITY_RETURNS: f64 = 1.0;

/// Extra depth steps of the deeper free-space window, at most.
const FS_EXTRA_STEPS: usize = 8;

/// `recenter::to_the_band` of box `b` (scale `s` of its anchor) among
/// the frustum's object returns `framed`: the band the grid's scales allow.
fn band_move(cam: &Camera, framed: &[[f64; 3]], b: &[f64; 7], s: f64, prm: &Params) -> Option<[f64; 7]> {
    let depth = |q: &[f64; 3]| crate::project::apply(&cam.p, q[0], q[1], q[2])[2];
    let (s_lo, s_hi) = prm
        .scales
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    to_the_band(framed, depth, b, depth(&[b[0], b[1], b[2]]), (s_lo / s, s_hi / s))
}

/// The test that a moved box still stands in the frustum of `rect`: its
/// centre seen inside the 2D box. A side `cut` by the image border is open
/// (the object is cut by the image there, and its centre may lie beyond it).
fn in_frustum(cam: &Camera, rect: [f64; 4], cut: [bool; 4]) -> impl Fn(&[f64; 7]) -> bool {
    let open = |edge: bool| if edge { f64::INFINITY } else { 0.0 };
    let bounds = [
        rect[0] - open(cut[0]),
        rect[1] - open(cut[1]),
        rect[2] + open(cut[2]),
        rect[3] + open(cut[3]),
    ];
    let p = cam.p;
    move |b| {
        let [uw, vw, w] = crate::project::apply(&p, b[0], b[1], b[2]);
        let (u, v) = (uw / w, vw / w);
        w > 0.0 && (bounds[0]..=bounds[2]).contains(&u) && (bounds[1]..=bounds[3]).contains(&v)
    }
}

/// The IoU of box `b`'s projection in camera `cam` with the 2D box `rect`
/// (0 where nothing of it is on the image).
fn projected_iou(cam: &Camera, rect: [f64; 4], b: &[f64; 7], prm: &Params) -> f64 {
    let (r, _) = rect_and_depths(
        &crate::boxes::corners(b),
        &cam.p,
        cam.width,
        cam.height,
        prm.projection(),
    );
    r.map_or(0.0, |r| rect_iou(&r, &rect))
}

/// Which sides of `rect` (x1, y1, x2, y2) lie on the border of a `width` x
/// `height` image (within a pixel): there the object is cut by the image.
fn truncated(rect: [f64; 4], width: f64, height: f64) -> [bool; 4] {
    [
        rect[0] <= 1.0,
        rect[1] <= 1.0,
        rect[2] >= width - 1.0,
        rect[3] >= height - 1.0,
    ]
}

/// The returns within `reach` (m) of box `b`'s footprint (LiDAR frame), more
/// than `fit::CLEARANCE` and less than `top` above its bottom, that its
/// camera sees in front of it and past a `cut` border of its image
/// (`off_image`, from `past_borders`). Of a 2D box cut by the image border, the frustum holds only
/// the part on the image; the LiDAR sees the object whole, and the fitting
/// stage reads these returns with the frustum's (the object's connected
/// cluster decides which of them are the object's). In KITTI every car at the
/// image's edge, in nuScenes every object between two cameras (mmdetection3d's
/// 2D boxes are the projections clipped to the image). Only the sides that
/// are cut: the rest of a 360-degree sweep is other cameras' objects.
fn beyond_the_image<'a>(
    points: &'a ArrayView2<f32>,
    off_image: &'a [(u32, u8)],
    b: &'a [f64; 7],
    reach: f64,
    top: f64,
    cut: [bool; 4],
) -> impl Iterator<Item = [f64; 3]> + 'a {
    let near = in_footprint(b, reach);
    let mask = cut
        .iter()
        .enumerate()
        .fold(0u8, |m, (i, &c)| m | ((c as u8) << i));
    // the fit reads returns above the grid box's bottom only (`fit::object_cluster`)
    let (lo, hi) = (b[2] - 0.5 * b[5] + fit::CLEARANCE, b[2] - 0.5 * b[5] + top);
    off_image.iter().filter_map(move |&(r, past)| {
        let r = r as usize;
        let q = [
            points[[r, 0]] as f64,
            points[[r, 1]] as f64,
            points[[r, 2]] as f64,
        ];
        (past & mask != 0 && q[2] > lo && q[2] < hi && near(&q)).then_some(q)
    })
}

/// `past_borders` of camera `c` when the fitting stage will read it: with a
/// 2D box of that camera (`boxes2d`, `cam_of`) cut by its image border.
fn off_image_rows(
    points: &ArrayView2<f32>,
    boxes2d: &ArrayView2<f32>,
    cam_of: &[usize],
    c: usize,
    cam: &Camera,
    prm: &Params,
) -> Vec<(u32, u8)> {
    let cut_here = (0..boxes2d.nrows()).any(|k| {
        let r: [f64; 4] = std::array::from_fn(|j| boxes2d[[k, j]] as f64);
        cam_of[k] == c && truncated(r, cam.width, cam.height).contains(&true)
    });
    if prm.fit && cut_here {
        past_borders(points, cam)
    } else {
        Vec::new()
    }
}

/// The rows of `points` in front of `cam` (camera depth > 0) whose
/// projection lies off its image, each with the borders it lies past: bit 0
/// left (u < 0), 1 top (v < 0), 2 right (u >= width), 3 bottom (v >= height).
/// One pass per camera, for all its cut boxes, in parallel over the sweep (the rows
/// in order): a full sweep is some 120k returns, and a serial pass would be the
/// seek's longest with a dozen threads.
fn past_borders(points: &ArrayView2<f32>, cam: &Camera) -> Vec<(u32, u8)> {
    let p = cam.p;
    let (w, h) = (cam.width, cam.height);
    (0..points.nrows())
        .into_par_iter()
        .with_min_len(PAST_BORDERS_CHUNK)
        .filter_map(|r| {
            let (x, y, z) = (
                points[[r, 0]] as f64,
                points[[r, 1]] as f64,
                points[[r, 2]] as f64,
            );
            let [uz, vz, z] = crate::project::apply(&p, x, y, z);
            if z <= 0.0 {
                return None;
            }
            let (u, v) = (uz / z, vz / z);
            let past =
                (u < 0.0) as u8 | ((v < 0.0) as u8) << 1 | ((u >= w) as u8) << 2 | ((v >= h) as u8) << 3;
            (past != 0).then_some((r as u32, past))
        })
        .collect()
}

/// Rows of the sweep one task of `past_borders` projects at least.
const PAST_BORDERS_CHUNK: usize = 8192;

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
            fit: false,
            density_pseudo_count: 0.0,
            height_weight: 0.0,
            height_noise: 0.05,
            ground_sigma: 0.0,
            exclusive_returns: false,
            two_views: false,
            pinhole_window: false,
            grow_cluster: false,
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

    /// A 4.4 x 1.8 x 1.5 car whose sensor-facing side straddles the image's
    /// right border (u = 1000 at y = -x): the frustum holds only its far
    /// 3.1 m, shorter than any car of the prior.
    fn car_cut_by_the_border() -> (Vec<[f32; 3]>, [f64; 7]) {
        let gt = [14.0, -14.0, -1.0, 4.4, 1.8, 1.5, 0.0];
        let mut pts = Vec::new();
        for k in 0..12 {
            let z = -1.5 + k as f32 * 0.1;
            for i in 0..=44 {
                pts.push([11.8 + i as f32 * 0.1, -13.1, z]); // the side facing the sensor
            }
            for i in 1..=18 {
                pts.push([11.8, -13.1 - i as f32 * 0.1, z]); // the rear
            }
        }
        for i in 0..60 {
            for j in 0..60 {
                pts.push([2.0 + i as f32 * 0.5, -25.0 + j as f32 * 0.5, -1.75]);
            }
        }
        (pts, gt)
    }

    #[test]
    fn a_box_cut_by_the_image_border_is_fitted_to_the_returns_beyond_it() {
        let (pts, gt) = car_cut_by_the_border();
        let cam = camera();
        let corners = crate::boxes::corners(&gt);
        let r = rect_of_corners(
            &corners,
            &cam.p,
            cam.width,
            cam.height,
            Projection::Clip { near: 0.1 },
        )
        .unwrap();
        assert!(r[2] >= cam.width - 1.0, "the 2D box is cut by the border: {r:?}");
        let b2 = ndarray::Array2::from_shape_vec((1, 4), r.map(|v| v as f32).to_vec()).unwrap();
        let anchors = ndarray::array![[4.4f32, 1.8, 1.5, 0.4, 0.15, 0.15]];
        let prm = Params {
            fit: true,
            height_mode: HeightMode::Ground,
            projection: ProjectionMode::Clip,
            ..params()
        };
        let on_image = |p: &[f32; 3]| {
            let q = cam.p * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
            q[2] > 0.0 && (0.0..cam.width).contains(&(q[0] / q[2]))
        };
        let cropped: Vec<[f32; 3]> = pts.iter().copied().filter(on_image).collect();
        assert!(cropped.len() < pts.len(), "some of the car is beyond the border");
        let err = |pts: Vec<[f32; 3]>| {
            let a = ndarray::Array2::from(pts);
            let f = seek(a.view(), b2.view(), &[0], anchors.view(), &[cam], &prm).unwrap()[0];
            assert_eq!(f.reason, Reason::Ok);
            let d = (f.bbox[6] as f64 - gt[6]).rem_euclid(std::f64::consts::PI);
            let centre = (f.bbox[0] as f64 - gt[0]).hypot(f.bbox[1] as f64 - gt[1]);
            (centre, d.min(std::f64::consts::PI - d).to_degrees())
        };
        // the whole sweep: the returns beyond the border complete the L
        let (centre, heading) = err(pts);
        assert!(
            centre < 0.2 && heading < 2.0,
            "centre {centre} m, heading {heading} deg"
        );
        // a sweep cropped to the image (as some KITTI copies are) has only the far part
        let (centre_cropped, _) = err(cropped);
        assert!(
            centre_cropped > centre + 0.3,
            "cropped {centre_cropped} m against {centre} m"
        );
    }

    #[test]
    fn past_borders_names_the_borders_a_return_lies_past() {
        // the camera looks along +x, u = 500 - 500 y / x, v = 250 - 500 z / x
        let pts = ndarray::array![
            [10.0f32, 0.0, 0.0],  // on the image
            [10.0, -20.0, 0.0],   // past the right border
            [10.0, 20.0, 0.0],    // past the left one
            [10.0, 0.0, 10.0],    // past the top
            [10.0, -20.0, -10.0], // past the right and the bottom
            [-5.0, 0.0, 0.0]      // behind the camera: no border
        ];
        assert_eq!(
            past_borders(&pts.view(), &camera()),
            vec![(1, 0b0100), (2, 0b0001), (3, 0b0010), (4, 0b1100)]
        );
    }

    /// A 4 x 2 x 1.3 car at x = 45 on the ground (z = -1.75), as short as
    /// its class's prior allows (1.5 +- 0.1 m: 1.3 is its mean less two
    /// spreads), that a wall at x = 20 (to z = -0.6) hides up to its
    /// windows: 2 returns of its own above the wall's line of sight and some
    /// 250 of the wall in its frustum. Its 2D box is the car's projection.
    fn car_behind_a_wall() -> (ndarray::Array2<f32>, [f64; 7], [f32; 4]) {
        let gt = [45.0, 0.0, -1.1, 4.0, 2.0, 1.3, 0.0];
        let mut pts = vec![[43.0f32, -0.3, -0.8], [43.0, 0.4, -1.0]];
        for i in 0..60 {
            for j in 0..23 {
                pts.push([20.0, -1.5 + i as f32 * 0.05, -1.75 + j as f32 * 0.05]);
            }
        }
        let cam = camera();
        let corners = crate::boxes::corners(&gt);
        let r = rect_of_corners(&corners, &cam.p, cam.width, cam.height, Projection::Clamp).unwrap();
        (ndarray::Array2::from(pts), gt, r.map(|v| v as f32))
    }

    #[test]
    fn the_pinhole_window_reaches_a_car_behind_a_wall() {
        let (pts, gt, rect) = car_behind_a_wall();
        let cam = camera();
        let b2 = ndarray::Array2::from_shape_vec((1, 4), rect.to_vec()).unwrap();
        // the `fixed` oracle's terms: the height term (the pinhole's cue, on the
        // prior's height spread) and the density weighed by its returns
        let anchors = ndarray::array![[4.0f32, 2.0, 1.5, 0.4, 0.2, 0.1]];
        let run = |pinhole_window: bool| {
            let prm = Params {
                pinhole_window,
                projection: ProjectionMode::Clip,
                height_weight: 1.0,
                density_pseudo_count: 10.0,
                ..params()
            };
            seek(pts.view(), b2.view(), &[0], anchors.view(), &[cam], &prm).unwrap()[0]
        };
        // every return in the frustum's nearest quarter is the wall's: the
        // window's boxes stand at the wall, projected far larger than the 2D
        // box, and none passes the gate; the window reaches the depth where
        // the shortest car of the prior projects as tall as the 2D box
        let off = run(false);
        assert_eq!(off.reason, Reason::IouGate, "{off:?}");
        let on = run(true);
        assert_eq!(on.reason, Reason::Ok, "{on:?}");
        let err = (on.bbox[0] as f64 - gt[0]).hypot(on.bbox[1] as f64 - gt[1]);
        assert!(err < 2.0, "{on:?}");
        assert!(on.iou > 0.7, "{on:?}");
    }

    #[test]
    fn the_pinhole_depth_of_a_box_and_of_a_cut_one() {
        let cam = camera();
        let prior = SizePrior {
            mean: [4.0, 2.0, 1.5],
            spread: [0.0; 3],
        };
        let shapes = Shapes::new(prior, &params());
        // 25 px tall at f = 500: an object 1.5 m tall stands 30 m away
        let d = pinhole_depth(&cam, [480.0, 240.0, 520.0, 265.0], &shapes).unwrap();
        assert!((d - 30.0).abs() < 1e-9, "{d}");
        // the shortest plausible object of the class: 1.5 - 2 x 0.1 m, at 26 m
        let spread = Shapes::new(
            SizePrior {
                spread: [0.0, 0.0, 0.1],
                ..prior
            },
            &params(),
        );
        let d = pinhole_depth(&cam, [480.0, 240.0, 520.0, 265.0], &spread).unwrap();
        assert!((d - 26.0).abs() < 1e-9, "{d}");
        assert_eq!(
            pinhole_depth(&cam, [480.0, 0.0, 520.0, 265.0], &shapes),
            None,
            "cut at the top"
        );
        assert_eq!(
            pinhole_depth(&cam, [480.0, 240.0, 520.0, 500.0], &shapes),
            None,
            "cut at the bottom"
        );
        assert_eq!(
            pinhole_depth(&cam, [480.0, 240.0, 520.0, 240.0], &shapes),
            None,
            "no height"
        );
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

    /// A 10 m truck along y at (20, -22) seen by two cameras at the origin
    /// looking along +x: A's image (`camera()`) cuts it at its right border and
    /// holds 3 m of it, B's (principal point moved 800 px) holds all of it. Its
    /// visible faces x = 18.75 and y = -17, a flat road.
    fn two_view_scene() -> (ndarray::Array2<f32>, [f64; 7], [Camera; 2]) {
        let gt = [20.0, -22.0, -0.25, 10.0, 2.5, 3.0, std::f64::consts::FRAC_PI_2];
        let mut pts = Vec::new();
        for j in 0..29 {
            let z = -1.65 + j as f32 * 0.1;
            for i in 0..100 {
                pts.push([18.75, -26.95 + i as f32 * 0.099, z]);
            }
            for i in 0..25 {
                pts.push([18.8 + i as f32 * 0.098, -17.0, z]);
            }
        }
        for i in 0..60 {
            for j in 0..70 {
                pts.push([5.0 + i as f32 * 0.5, -35.0 + j as f32 * 0.5, -1.75]);
            }
        }
        let a = camera();
        let b = Camera {
            p: Proj::new(-300., -500., 0., 0., 250., 0., -500., 0., 1., 0., 0., 0.),
            ..camera()
        };
        (ndarray::Array2::from(pts), gt, [a, b])
    }

    #[test]
    fn an_object_in_two_views_gets_one_box() {
        let (pts, gt, cams) = two_view_scene();
        let corners = crate::boxes::corners(&gt);
        let rects: Vec<f32> = cams
            .iter()
            .flat_map(|c| {
                rect_of_corners(&corners, &c.p, c.width, c.height, Projection::Clip { near: 0.1 })
                    .unwrap()
                    .map(|v| v as f32)
            })
            .collect();
        let b2 = ndarray::Array2::from_shape_vec((2, 4), rects).unwrap();
        assert!(
            b2[[0, 2]] >= 999.0 && b2[[1, 2]] < 999.0 && b2[[1, 0]] > 1.0,
            "A cuts it, B does not: {b2:?}"
        );
        let anchors = ndarray::array![
            [10.0f32, 2.5, 3.0, 2.0, 0.3, 0.3],
            [10.0, 2.5, 3.0, 2.0, 0.3, 0.3]
        ];
        let run = |two_views: bool| {
            // the grown cluster finds the truck whole from A's 3 m of it on its own
            // (`fit::grown_cluster`); without it, A's view needs B's box
            let prm = Params {
                two_views,
                grow_cluster: false,
                ..Params::default()
            };
            seek(pts.view(), b2.view(), &[0, 1], anchors.view(), &cams, &prm).unwrap()
        };
        let iou = |f: &Found| {
            use crate::iou::{Footprint, bev_iou_pair};
            bev_iou_pair(&Footprint::new(&f.bbox.map(|v| v as f64)), &Footprint::new(&gt))
        };
        let (off, on) = (run(false), run(true));
        assert!(off.iter().chain(&on).all(|f| f.reason == Reason::Ok));
        assert_eq!(on[0].bbox, on[1].bbox, "one object, one box");
        // the shared box is one of the two, the one nearer the truck: the view that
        // had the other gains
        let (ia, ib, shared) = (iou(&off[0]), iou(&off[1]), iou(&on[0]));
        assert!(on[0].bbox == off[0].bbox || on[0].bbox == off[1].bbox);
        assert!(
            shared == ia.max(ib) && shared > ia.min(ib) + 0.1 && shared > 0.6,
            "{ia} {ib} {shared}"
        );
        // A's row reports the taken box in its own view
        assert!(on[0].iou > 0.3 && on[0].n_inside > 0);
        // two boxes of different classes never pair
        let other = ndarray::array![
            [10.0f32, 2.5, 3.0, 2.0, 0.3, 0.3],
            [10.1, 2.5, 3.0, 2.0, 0.3, 0.3]
        ];
        let prm = Params {
            grow_cluster: false,
            ..Params::default()
        };
        let apart = seek(pts.view(), b2.view(), &[0, 1], other.view(), &cams, &prm).unwrap();
        assert_ne!(apart[0].bbox, apart[1].bbox);
    }
}

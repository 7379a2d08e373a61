//! FGR, "Frustum-Aware Geometric Reasoning for Weakly Supervised 3D Vehicle
//! Detection" (Wei et al., ICRA 2021): the paper's Baseline IV, bottom-up.
//!
//! Per frame, following the authors' release (`weiyithu/FGR` @ 3f794fe,
//! `FGR/save_region_grow_result.py`, `FGR/detect.py`,
//! `FGR/utils/kitti_utils_official.py`, `configs/config.yaml`):
//!
//! 1. [`ground_ransac`]: RANSAC planes on the lowest quarter of the sweep;
//!    the inliers of the best plane of each of 5 rounds are ground.
//! 2. [`region_grow`]: per camera, frustums near to far (median camera depth
//!    of their points), the object's points grown from the frustum's
//!    non-ground points through the camera's non-ground points, at distance
//!    thresholds 0.1, 0.2, ... 0.7 m, keeping the largest segment
//!    ([`best_segment`]); a segment is claimed and left out of later frustums;
//!    a box at the image border is regrown through the whole sweep.
//! 3. [`fit_rectangle`]: the BEV rectangle whose 10 %-shrunk core holds the
//!    fewest points (the points lie on its edges), with noisy points deleted
//!    until the key vertex stops moving ([`key_vertex`]).
//! 4. [`fit_box`]: the height from the 2D box's top and bottom planes at the
//!    key vertex, the two edges from the key vertex extended to the frustum's
//!    sides ([`extend_edges`]), the anchor ratio where an edge runs along a
//!    side ([`anchor_fit`]), and the class's size prior.
//!
//! The authors work in KITTI's camera frame (x right, y down, z forward);
//! this module keeps the points in the LiDAR frame (z up) and fits the box in
//! the camera's bird's-eye axes (right, forward; origin at the camera), their
//! x and z for a level camera, so that the frustum's sides are lines through
//! the origin and corner order and tie-breaks are theirs. Deviations are
//! listed in `docs/fgr.md`.

use crate::Proj;
use crate::seek::Camera;
use ndarray::ArrayView2;
use rayon::prelude::*;
use std::collections::HashMap;

/// Every knob of FGR, with the authors' defaults (`configs/config.yaml`,
/// and the constants in their code where the config has none).
#[derive(Clone, Debug)]
pub struct FgrParams {
    /// RANSAC inlier distance, m (`calculate_ground(..., 0.2)` in
    /// `save_region_grow_result.py`; the config's `THRESH_RANSAC` 0.15 is unused there)
    pub ground_threshold: f64,
    /// RANSAC rounds; the best plane of each removes its inliers
    pub ground_rounds: usize,
    /// plane hypotheses per round
    pub ground_iterations: usize,
    /// hypotheses are drawn from the lowest `ground_low_share` of the points
    pub ground_low_share: f64,
    /// |cos| between a plane's normal and up must exceed this
    pub ground_min_cos: f64,
    /// seed of the RANSAC's random draws
    pub seed: u64,
    /// frustums with fewer points are not lifted (the FnP authors' port)
    pub min_frustum_points: usize,
    /// region growing thresholds are `grow_step * (j + 1)`, j < `grow_steps`
    pub grow_step: f64,
    /// `THRESH_SEG_MAX`
    pub grow_steps: usize,
    /// `REGION_GROWTH_RATIO`: a region whose share of frustum points drops
    /// below this while it grows is abandoned
    pub grow_ratio: f64,
    /// boxes whose 2D box is within this many pixels of the image border are
    /// truncated (`check_truncate`: x1 < 1, y1 < 1, x2 > W - 2, y2 > H - 2)
    pub truncate_margin: f64,
    /// segments with more points are skipped (`generate_result`)
    pub max_segment_points: usize,
    /// `RECT_SHRINK_THRESHOLD`
    pub rect_shrink: f64,
    /// angular step of the rectangle search over [0, 90] degrees
    pub angle_step_deg: f64,
    /// `CUT_RATE_MAX`, `CUT_RATE_MAX_2`, `CUT_RATE_MIN`
    pub cut_rate_max: f64,
    pub cut_rate_max_2: f64,
    pub cut_rate_min: f64,
    /// `THRESH_MIN_POINTS_AFTER_DELETING` (also the least points of a segment)
    pub min_points: usize,
    /// `DELETE_TIMES_EVERY_EPOCH`
    pub delete_per_round: usize,
    /// `KEY_VERTEX_MOVE_DIST_THRESH`, m^2
    pub key_vertex_move: f64,
    /// `FINAL_POINT_FLIP_THRESH`
    pub flip_thresh: f64,
    /// `ANCHOR_FIT_DEGREE_THRESH`, degrees
    pub anchor_fit_deg: f64,
    /// `HEIGHT_LENGTH_RATE`, `HEIGHT_WIDTH_RATE`, `LENGTH_WIDTH_BOUNDARY`
    /// (for a box of `reference_size`; scaled by the class anchor)
    pub height_length_rate: f64,
    pub height_width_rate: f64,
    pub length_width_boundary: f64,
    /// `MIN_HEIGHT_NORMAL`, `MAX_HEIGHT_NORMAL`, `MIN/MAX_LENGTH`,
    /// `MIN/MAX_WIDTH`, m (for a box of `reference_size`)
    pub min_height: f64,
    pub max_height: f64,
    pub min_length: f64,
    pub max_length: f64,
    pub min_width: f64,
    pub max_width: f64,
    /// truncated boxes: the bottom `MIN/MAX_TOP_TRUNCATE` and the top
    /// `MIN/MAX_BOT_TRUNCATE` m below the camera
    pub truncated_bottom: (f64, f64),
    pub truncated_top: (f64, f64),
    /// (l, w, h) of the car the size knobs are for: a class with anchor `a`
    /// gets every size knob times `a / reference_size`
    pub reference_size: [f64; 3],
}

impl Default for FgrParams {
    fn default() -> Self {
        FgrParams {
            ground_threshold: 0.2,
            ground_rounds: 5,
            ground_iterations: 100,
            ground_low_share: 0.25,
            ground_min_cos: 0.9,
            seed: 0,
            min_frustum_points: 30,
            grow_step: 0.1,
            grow_steps: 7,
            grow_ratio: 0.8,
            truncate_margin: 2.0,
            max_segment_points: 4000,
            rect_shrink: 0.1,
            angle_step_deg: 0.5,
            cut_rate_max: 0.007,
            cut_rate_max_2: 0.005,
            cut_rate_min: 0.01,
            min_points: 10,
            delete_per_round: 2,
            key_vertex_move: 0.001,
            flip_thresh: -0.0001,
            anchor_fit_deg: 10.0,
            height_length_rate: 0.3969212090597959,
            height_width_rate: 0.9305644265920366,
            length_width_boundary: 2.2,
            min_height: 1.0,
            max_height: 2.0,
            min_length: 3.0,
            max_length: 5.0,
            min_width: 1.2,
            max_width: 2.2,
            truncated_bottom: (0.0, 5.0),
            truncated_top: (-5.0, 5.0),
            reference_size: [3.9, 1.6, 1.56],
        }
    }
}

/// Why FGR gave no box for a 2D box (`fnp.baselines.fgr.FGR_REASONS`, by code).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Fail {
    Ok = 0,
    /// the frustum holds no point
    NoPoints = 1,
    /// fewer than `min_frustum_points` frustum points, or fewer than
    /// `min_points` left in the segment or after deleting noisy points
    TooFewPoints = 2,
    /// region growing found no segment
    NoSegment = 3,
    /// the segment has more than `max_segment_points` points
    SegmentTooLarge = 4,
    /// the height is outside the class's range
    HeightPrior = 5,
    /// length or width outside the class's range
    SizePrior = 6,
    /// the key vertex is not one of the two corners nearest the camera
    KeyVertex = 7,
}

impl Fail {
    pub const ALL: [Fail; 8] = [
        Fail::Ok,
        Fail::NoPoints,
        Fail::TooFewPoints,
        Fail::NoSegment,
        Fail::SegmentTooLarge,
        Fail::HeightPrior,
        Fail::SizePrior,
        Fail::KeyVertex,
    ];

    pub fn label(self) -> &'static str {
        match self {
            Fail::Ok => "ok",
            Fail::NoPoints => "no points",
            Fail::TooFewPoints => "too few points",
            Fail::NoSegment => "no segment",
            Fail::SegmentTooLarge => "segment too large",
            Fail::HeightPrior => "height prior",
            Fail::SizePrior => "size prior",
            Fail::KeyVertex => "key vertex",
        }
    }
}

/// FGR's answer for one 2D box.
#[derive(Clone, Copy, Debug)]
pub struct FgrFound {
    /// `[x, y, z, dx, dy, dz, heading]` LiDAR frame, zeros unless `reason` is Ok
    pub bbox: [f32; 7],
    /// frustum points
    pub n_points: i64,
    /// non-ground frustum points (the region growing's origin)
    pub n_free: i64,
    /// points of the object's segment
    pub n_inside: i64,
    pub reason: Fail,
}

// ---------------------------------------------------------------------------------------------
// small geometry

type V2 = [f64; 2];

fn sub(a: V2, b: V2) -> V2 {
    [a[0] - b[0], a[1] - b[1]]
}
fn add(a: V2, b: V2) -> V2 {
    [a[0] + b[0], a[1] + b[1]]
}
fn dot(a: V2, b: V2) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}
fn cross(a: V2, b: V2) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}
fn norm(a: V2) -> f64 {
    dot(a, a).sqrt()
}

/// splitmix64: the RANSAC's reproducible random numbers (no dependency).
pub struct SplitMix(u64);

impl SplitMix {
    pub fn new(seed: u64) -> Self {
        SplitMix(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// uniform in 0..n (n > 0)
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }
}

// ---------------------------------------------------------------------------------------------
// 1. ground

/// A plane `n . p = d`, `n` a unit normal with n.z >= 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub n: [f64; 3],
    pub d: f64,
}

impl Plane {
    /// The plane through three points; None if they are (nearly) collinear
    /// (triangle area below 1e-2 m^2, the authors' `check_parallel`).
    pub fn through(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> Option<Plane> {
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let mut n = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        // NaN-safe: a NaN area is collinear too
        if len.is_nan() || len / 2.0 < 1e-2 {
            return None;
        }
        let s = if n[2] < 0.0 { -1.0 } else { 1.0 } / len;
        n = [n[0] * s, n[1] * s, n[2] * s];
        Some(Plane {
            n,
            d: n[0] * a[0] + n[1] * a[1] + n[2] * a[2],
        })
    }
    pub fn distance(&self, p: [f64; 3]) -> f64 {
        (self.n[0] * p[0] + self.n[1] * p[1] + self.n[2] * p[2] - self.d).abs()
    }
    /// z of the plane above (x, y); None for a vertical plane
    pub fn z_at(&self, x: f64, y: f64) -> Option<f64> {
        (self.n[2].abs() > 1e-9).then(|| (self.d - self.n[0] * x - self.n[1] * y) / self.n[2])
    }
}

fn xyz(points: &ArrayView2<f32>, i: usize) -> [f64; 3] {
    [
        points[[i, 0]] as f64,
        points[[i, 1]] as f64,
        points[[i, 2]] as f64,
    ]
}

/// (N,) ground mask and the best plane (None: no hypothesis passed).
///
/// `rounds` times: `iterations` planes through 3 random points of the lowest
/// `low_share` of the sweep (by z; collinear triples are redrawn), those whose
/// normal is within acos(`min_cos`) of up kept; the one with the most inliers
/// (distance < `threshold`, over all points) marks its inliers as ground.
/// The rounds draw from the same low points (as the authors' do), so their
/// planes are variants of the road; the union is the ground.
pub fn ground_ransac(points: &ArrayView2<f32>, prm: &FgrParams) -> (Vec<bool>, Option<Plane>) {
    let n = points.nrows();
    let mut ground = vec![false; n];
    if n < 3 {
        return (ground, None);
    }
    let mut z: Vec<(f32, usize)> = (0..n).map(|i| (points[[i, 2]], i)).collect();
    z.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    // the authors keep the points below the 25 % quantile of height
    let low: Vec<usize> = z[..((n as f64 * prm.ground_low_share) as usize).max(3).min(n)]
        .iter()
        .map(|&(_, i)| i)
        .collect();
    let mut rng = SplitMix::new(prm.seed);
    let mut best_overall: Option<(usize, Plane)> = None;
    for _ in 0..prm.ground_rounds {
        // the hypotheses first (sequential, so the result does not depend on the threads)
        let mut hyp = Vec::with_capacity(prm.ground_iterations.min(low.len()));
        for _ in 0..prm.ground_iterations.min(low.len()) {
            let mut plane = None;
            for _ in 0..100 {
                let (a, b, c) = (
                    low[rng.below(low.len())],
                    low[rng.below(low.len())],
                    low[rng.below(low.len())],
                );
                if a == b || b == c || a == c {
                    continue;
                }
                plane = Plane::through(xyz(points, a), xyz(points, b), xyz(points, c));
                if plane.is_some() {
                    break;
                }
            }
            if let Some(p) = plane.filter(|p| p.n[2].abs() > prm.ground_min_cos) {
                hyp.push(p);
            }
        }
        let counts: Vec<usize> = hyp
            .par_iter()
            .map(|p| {
                (0..n)
                    .filter(|&i| p.distance(xyz(points, i)) < prm.ground_threshold)
                    .count()
            })
            .collect();
        // first maximum
        let Some((k, &c)) = counts
            .iter()
            .enumerate()
            .fold(None, |acc: Option<(usize, &usize)>, (i, c)| match acc {
                Some((_, b)) if b >= c => acc,
                _ => Some((i, c)),
            })
        else {
            continue;
        };
        let plane = hyp[k];
        ground
            .par_iter_mut()
            .enumerate()
            .for_each(|(i, g)| *g |= plane.distance(xyz(points, i)) < prm.ground_threshold);
        if best_overall.is_none_or(|(b, _)| c > b) {
            best_overall = Some((c, plane));
        }
    }
    (ground, best_overall.map(|(_, p)| p))
}

// ---------------------------------------------------------------------------------------------
// 2. region growing

/// Points hashed into cubic cells of side `r`, for radius-`r` neighbour queries.
pub struct Grid {
    r: f64,
    cells: HashMap<(i64, i64, i64), Vec<usize>>,
}

impl Grid {
    /// Cells over `members` (indices into `xyz`), each cell's list in index order.
    pub fn new(xyz: &[[f64; 3]], members: &[usize], r: f64) -> Self {
        let mut cells: HashMap<(i64, i64, i64), Vec<usize>> = HashMap::new();
        for &i in members {
            cells.entry(Self::key(xyz[i], r)).or_default().push(i);
        }
        Grid { r, cells }
    }
    fn key(p: [f64; 3], r: f64) -> (i64, i64, i64) {
        (
            (p[0] / r).floor() as i64,
            (p[1] / r).floor() as i64,
            (p[2] / r).floor() as i64,
        )
    }
    /// Members within distance < r of `p`, pushed to `out` (any order).
    pub fn near(&self, xyz: &[[f64; 3]], p: [f64; 3], out: &mut Vec<usize>) {
        let (a, b, c) = Self::key(p, self.r);
        let r2 = self.r * self.r;
        for i in a - 1..=a + 1 {
            for j in b - 1..=b + 1 {
                for k in c - 1..=c + 1 {
                    if let Some(v) = self.cells.get(&(i, j, k)) {
                        for &q in v {
                            let d = [xyz[q][0] - p[0], xyz[q][1] - p[1], xyz[q][2] - p[2]];
                            if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < r2 {
                                out.push(q);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The authors' `region_grow_my_version`: regions grown breadth-first from
/// the `origin` points (seeds in index order) through the grid's points
/// (`usable` says which of them may join) with steps shorter than the grid's
/// radius; with `ratio`, a region whose share of origin points falls below
/// it at any step is abandoned. Returns the largest complete region (its
/// points in index order), intersected with the origin when `ratio` is set;
/// empty if there is none.
pub fn region_grow(
    xyz: &[[f64; 3]],
    grid: &Grid,
    usable: &(dyn Fn(usize) -> bool + Sync),
    origin: &[usize],
    ratio: Option<f64>,
) -> Vec<usize> {
    // per point: bit 0 an origin point, bit 1 reached by an earlier seed; and the
    // region (seed number + 1) that reached it (arrays, not sets: this is the hot loop)
    const ORIGIN: u8 = 1;
    const TAKEN: u8 = 2;
    let mut flag = vec![0u8; xyz.len()];
    for &q in origin {
        flag[q] |= ORIGIN;
    }
    let mut region = vec![0u32; xyz.len()];
    let mut best: Vec<usize> = Vec::new();
    let mut near = Vec::new();
    let mut marked: Vec<usize> = Vec::new();
    let mut queue = std::collections::VecDeque::new();
    for (id, &seed) in origin.iter().enumerate() {
        if flag[seed] & TAKEN != 0 {
            continue;
        }
        let id = id as u32 + 1;
        marked.clear();
        marked.push(seed);
        region[seed] = id;
        let mut n_origin = 1usize;
        queue.clear();
        queue.push_back(seed);
        let mut complete = true;
        while let Some(t) = queue.pop_front() {
            near.clear();
            grid.near(xyz, xyz[t], &mut near);
            // the authors add the neighbours in index order
            near.sort_unstable();
            for &q in &near {
                if region[q] != id && usable(q) {
                    region[q] = id;
                    marked.push(q);
                    n_origin += (flag[q] & ORIGIN) as usize;
                    queue.push_back(q);
                }
            }
            if let Some(r) = ratio {
                if (n_origin as f64) < r * marked.len() as f64 {
                    complete = false;
                    break;
                }
            }
        }
        // every point reached, complete or not, is no longer a seed
        for &q in &marked {
            flag[q] |= TAKEN;
        }
        if complete && marked.len() > best.len() {
            best = marked.clone();
        }
    }
    if ratio.is_some() {
        best.retain(|&q| flag[q] & ORIGIN != 0);
    }
    best.sort_unstable();
    best
}

/// The authors' choice among the segments grown at thresholds 1..=steps
/// (`segments[j]` at threshold j + 1, empty if none): consecutive thresholds
/// whose segment contains the previous one form a family, each family keeps
/// its last (largest) segment, and the largest of those wins (the first
/// family on ties). None if all are empty.
pub fn best_segment(segments: &[Vec<usize>]) -> Option<usize> {
    let mut rows: Vec<(usize, usize)> = Vec::new(); // (j, size) per family
    let mut last: Option<&Vec<usize>> = None;
    for (j, s) in segments.iter().enumerate() {
        if s.is_empty() {
            continue;
        }
        let grows = last.is_some_and(|old| {
            let set: std::collections::HashSet<_> = s.iter().collect();
            old.iter().all(|q| set.contains(q))
        });
        if grows || rows.is_empty() {
            if rows.is_empty() {
                rows.push((j, s.len()));
            } else {
                *rows.last_mut().unwrap() = (j, s.len());
            }
        } else {
            rows.push((j, s.len()));
        }
        last = Some(s);
    }
    rows.iter()
        .fold(None, |acc: Option<(usize, usize)>, &(j, n)| match acc {
            Some((_, b)) if b >= n => acc,
            _ => Some((j, n)),
        })
        .map(|(j, _)| j)
}

// ---------------------------------------------------------------------------------------------
// 3. rectangle and key vertex

/// A BEV rectangle: corners 0..3 in order around it.
pub type Rect = [V2; 4];

/// Sides shorter than this (m) are flat: a face seen square-on puts its
/// returns on a line, and the rectangle around a line has two sides of float
/// noise.
pub const FLAT: f64 = 1e-3;

/// `r` (the camera's bird's-eye frame, camera at the origin) as the edges of
/// key vertex `k` see it: where one of its two edges is flat (shorter than
/// [`FLAT`]: the returns lie on one line), that edge is turned to point away
/// from the camera, perpendicular to the other one, and made [`FLAT`] long
/// (the corner across from `k` moves with it). The object lies behind the
/// face the sensor sees; the authors' code extends an edge of float-noise
/// length in whichever direction the noise points, which puts a car seen
/// end-on in front of its own rear face or behind it by chance (fnp's
/// deviation, docs/fgr.md). Otherwise `r` is returned as is.
pub fn open_flat(r: &Rect, k: usize) -> Rect {
    let kv = r[k];
    let (prev, next) = ((k + 3) % 4, (k + 1) % 4);
    let (lp, ln) = (norm(sub(r[prev], kv)), norm(sub(r[next], kv)));
    // the flat edge's far corner, and the other edge
    let (flat, long) = match (lp < FLAT, ln < FLAT) {
        (true, false) => (prev, next),
        (false, true) => (next, prev),
        _ => return *r, // a proper rectangle, or a point: nothing to orient
    };
    let u = sub(r[long], kv);
    let lu = norm(u);
    let mut nrm = [-u[1] / lu, u[0] / lu];
    // away from the camera: the normal points the way the line's midpoint lies from it
    let mid = [kv[0] + 0.5 * u[0], kv[1] + 0.5 * u[1]];
    if dot(nrm, mid) < 0.0 {
        nrm = [-nrm[0], -nrm[1]];
    }
    let step = [nrm[0] * FLAT, nrm[1] * FLAT];
    let mut out = *r;
    out[flat] = add(kv, step);
    out[(k + 2) % 4] = add(r[long], step);
    out
}

/// The authors' rectangle search: for each angle in [0, 90] degrees in
/// `step_deg` steps, the bounding rectangle of the points in that frame and
/// the share of them inside it shrunk by `shrink` of each side; the first
/// angle with the smallest share wins. Returns the rectangle, the points in
/// its frame and the angle (rad).
pub fn fit_rectangle(pts: &[V2], step_deg: f64, shrink: f64) -> (Rect, Vec<V2>, f64) {
    let n_angles = (90.0 / step_deg + 1e-9).floor() as usize + 1;
    let mut best: Option<(f64, f64, [f64; 4])> = None;
    for a in 0..n_angles {
        let t = (a as f64 * step_deg).to_radians();
        let (c, s) = (t.cos(), t.sin());
        let rot = |p: &V2| [p[0] * c + p[1] * s, -p[0] * s + p[1] * c];
        let (mut x0, mut y0, mut x1, mut y1) =
            (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for p in pts {
            let q = rot(p);
            x0 = x0.min(q[0]);
            x1 = x1.max(q[0]);
            y0 = y0.min(q[1]);
            y1 = y1.max(q[1]);
        }
        let (sx, sy) = (shrink * (x1 - x0), shrink * (y1 - y0));
        let inside = pts
            .iter()
            .filter(|p| {
                let q = rot(p);
                q[0] >= x0 + sx && q[0] <= x1 - sx && q[1] >= y0 + sy && q[1] <= y1 - sy
            })
            .count();
        let share = inside as f64 / pts.len() as f64;
        if best.is_none_or(|(b, _, _)| share < b) {
            best = Some((share, t, [x0, y0, x1, y1]));
        }
    }
    let (_, t, [x0, y0, x1, y1]) = best.expect("at least one angle");
    let (c, s) = (t.cos(), t.sin());
    let back = |a: f64, b: f64| [a * c - b * s, a * s + b * c];
    let rect = [back(x0, y0), back(x0, y1), back(x1, y1), back(x1, y0)];
    let rotated = pts
        .iter()
        .map(|p| [p[0] * c + p[1] * s, -p[0] * s + p[1] * c])
        .collect();
    (rect, rotated, t)
}

/// The key vertex (the corner whose two edges the points lie along, nearest
/// the sensor): for each diagonal, the corner off it on the side holding more
/// points; of the two, the one with more points (the first diagonal's on
/// ties). Returns ((index, points) of the winner, (index, points) of the other).
pub fn key_vertex(pts: &[V2], r: &Rect) -> ((usize, usize), (usize, usize)) {
    let n = pts.len();
    let side = |a: V2, b: V2, p: V2| cross(sub(b, a), sub(p, a)) > 0.0;
    let pick = |a: usize, b: usize, c0: usize| {
        // diagonal a-b; candidates c0 and c0 + 2
        let pos = pts.iter().filter(|&&p| side(r[a], r[b], p)).count();
        let c0_pos = side(r[a], r[b], r[c0]);
        let (mut idx, mut cnt) = if c0_pos { (c0, pos) } else { ((c0 + 2) % 4, pos) };
        if (cnt as f64) < n as f64 / 2.0 {
            cnt = n - cnt;
            idx = (idx + 2) % 4;
        }
        (idx, cnt)
    };
    let first = pick(1, 3, 0);
    let second = pick(0, 2, 1);
    if first.1 < second.1 {
        (second, first)
    } else {
        (first, second)
    }
}

/// Delete the `times` most extreme points (in the rectangle's frame) on the
/// key vertex's two sides (corner k of the rectangle is (min x, min y),
/// (min x, max y), (max x, max y), (max x, min y) for k = 0..3).
fn delete_noisy(pts: &mut Vec<V2>, rot: &mut Vec<V2>, corner: usize, times: usize) {
    let mut drop_extreme = |axis: usize, max: bool| {
        for _ in 0..times {
            if rot.is_empty() {
                return;
            }
            let mut k = 0;
            for (i, q) in rot.iter().enumerate() {
                let better = if max {
                    q[axis] > rot[k][axis]
                } else {
                    q[axis] < rot[k][axis]
                };
                if better {
                    k = i;
                }
            }
            rot.remove(k);
            pts.remove(k);
        }
    };
    if corner == 2 || corner == 3 {
        drop_extreme(0, true);
    }
    if corner == 0 || corner == 1 {
        drop_extreme(0, false);
    }
    if corner == 1 || corner == 2 {
        drop_extreme(1, true);
    }
    if corner == 0 || corner == 3 {
        drop_extreme(1, false);
    }
}

/// The rectangle after the authors' noisy-point deletion (`Find_2d_box`'s
/// loop): delete points on the key vertex's sides in rounds until, after a
/// round, the key vertex moved less than `key_vertex_move` (squared m). The
/// `maximum` pass deletes `cut_rate_max` of the points in the first round and
/// `cut_rate_max_2` later (at least 1 deletion step each); the other at most one step.
/// Returns the rectangle, the points left, and the key-vertex pair of
/// [`key_vertex`]; Err if fewer than `min_points` would be left.
#[allow(clippy::type_complexity)]
pub fn rectangle_after_deletion(
    pts: &[V2],
    maximum: bool,
    prm: &FgrParams,
) -> Result<(Rect, Vec<V2>, ((usize, usize), (usize, usize))), Fail> {
    let mut kp = pts.to_vec();
    let cuts = |n: usize, rate: f64| {
        let c = (n as f64 * rate) as usize;
        if maximum { c.max(1) } else { c.min(1) }
    };
    let mut cut = cuts(
        kp.len(),
        if maximum {
            prm.cut_rate_max
        } else {
            prm.cut_rate_min
        },
    );
    let mut last = [0.0, 0.0];
    // each round deletes points, so this ends; the cap is a guard only
    for _ in 0..100_000 {
        if kp.len() < 3 {
            return Err(Fail::TooFewPoints);
        }
        let (rect, mut rot, _) = fit_rectangle(&kp, prm.angle_step_deg, prm.rect_shrink);
        let kv = key_vertex(&kp, &rect);
        let cur = rect[kv.0.0];
        let moved = dot(sub(cur, last), sub(cur, last));
        if cut == 0 && moved < prm.key_vertex_move {
            return Ok((rect, kp, kv));
        }
        if cut == 0 {
            last = cur;
            cut = cuts(
                kp.len(),
                if maximum {
                    prm.cut_rate_max_2
                } else {
                    prm.cut_rate_min
                },
            );
        } else {
            cut -= 1;
            if kp.len() < prm.min_points {
                return Err(Fail::TooFewPoints);
            }
            delete_noisy(&mut kp, &mut rot, kv.0.0, prm.delete_per_round);
        }
    }
    Err(Fail::TooFewPoints)
}

// ---------------------------------------------------------------------------------------------
// 4. box from the key vertex and the frustum

/// The frustum of one 2D box as FGR uses it, in the BEV frame centred on the
/// camera: its two side rays and the planes of the 2D box's top and bottom rows.
#[derive(Clone, Copy, Debug)]
pub struct Frustum2 {
    /// BEV directions of the left (u = x1) and right (u = x2) sides
    pub left: V2,
    pub right: V2,
    /// the camera's forward direction in BEV (unit)
    pub forward: V2,
    /// the camera centre, LiDAR frame
    pub centre: [f64; 3],
    /// planes `a . [x, y, z] + d = 0` of the rows v = y1 (top) and v = y2 (bottom)
    pub top: [f64; 4],
    pub bottom: [f64; 4],
}

impl Frustum2 {
    /// From the camera matrix and the 2D box; None for a camera whose
    /// centre cannot be found (never for a matrix the boundary accepted).
    pub fn new(p: &Proj, b: [f64; 4]) -> Option<Self> {
        let m = p.fixed_view::<3, 3>(0, 0).into_owned();
        let inv = m.try_inverse()?;
        let t = nalgebra::Vector3::new(p[(0, 3)], p[(1, 3)], p[(2, 3)]);
        let c = -(inv * t);
        let vmid = (b[1] + b[3]) / 2.0;
        let ray = |u: f64| {
            let d = inv * nalgebra::Vector3::new(u, vmid, 1.0);
            [d[0], d[1]]
        };
        let f = [m[(2, 0)], m[(2, 1)]];
        let fl = norm(f).max(1e-12);
        let row = |v: f64| {
            let r: Vec<f64> = (0..4).map(|j| p[(1, j)] - v * p[(2, j)]).collect();
            [r[0], r[1], r[2], r[3]]
        };
        Some(Frustum2 {
            left: ray(b[0]),
            right: ray(b[2]),
            forward: [f[0] / fl, f[1] / fl],
            centre: [c[0], c[1], c[2]],
            top: row(b[1]),
            bottom: row(b[3]),
        })
    }

    /// Coefficients of `q` (BEV, camera-centred) in the basis (left, right):
    /// both >= 0 inside the frustum's wedge.
    pub fn weights(&self, q: V2) -> V2 {
        let det = cross(self.left, self.right);
        [cross(q, self.right) / det, cross(self.left, q) / det]
    }

    /// z where the plane `pl` meets the vertical line at camera-centred BEV `q`.
    fn plane_z(&self, pl: [f64; 4], q: V2) -> Option<f64> {
        let (x, y) = (q[0] + self.centre[0], q[1] + self.centre[1]);
        (pl[2].abs() > 1e-12).then(|| -(pl[0] * x + pl[1] * y + pl[3]) / pl[2])
    }
}

/// Where the line through `a` along `dir` meets the line through the origin
/// along `ray`; None if parallel.
fn meet(a: V2, dir: V2, ray: V2) -> Option<V2> {
    let det = cross(dir, ray);
    if det.abs() < 1e-12 * norm(dir) * norm(ray) {
        return None;
    }
    // a + s dir = t ray  ->  s = cross(ray, a) / cross(dir, ray)... solved with cross products
    let s = cross(a, ray) / -det;
    Some(add(a, [dir[0] * s, dir[1] * s]))
}

/// One edge from the key vertex `kv` towards the rectangle corner `to`,
/// extended to the frustum's side: `first` ray, else `second`; if neither
/// meets the edge on `to`'s side of `kv`, the corner itself (the authors'
/// `Find_Intersection_Point`). Returns (end point, angle between the edge and
/// the side it meets (rad), whether it fell back to the corner).
pub fn extend_edge(kv: V2, to: V2, first: V2, second: V2) -> (V2, f64, bool) {
    let dir = sub(to, kv);
    let angle = |v: V2, ray: V2| {
        (cross(ray, v) / (norm(v) * norm(ray)))
            .clamp(-1.0, 1.0)
            .asin()
            .abs()
    };
    for ray in [first, second] {
        if let Some(p) = meet(kv, dir, ray) {
            let v = sub(p, kv);
            if dot(v, dir) > 0.0 {
                return (p, angle(v, ray), false);
            }
        }
    }
    (to, angle(dir, second), true)
}

/// Both edges of [`extend_edge`] (the edge to corner k - 1 first meets the
/// left side, the edge to k + 1 the right side) -> (loc1, loc2, loc3, angle1,
/// angle2, fell back 1, fell back 2), loc3 = loc1 + loc2 - kv.
#[allow(clippy::type_complexity)]
pub fn extend_edges(r: &Rect, k: usize, fr: &Frustum2) -> (V2, V2, V2, f64, f64, bool, bool) {
    let kv = r[k];
    let (l1, a1, f1) = extend_edge(kv, r[(k + 3) % 4], fr.left, fr.right);
    let (l2, a2, f2) = extend_edge(kv, r[(k + 1) % 4], fr.right, fr.left);
    (l1, l2, sub(add(l1, l2), kv), a1, a2, f1, f2)
}

/// The authors' `check_anchor_fitting`: an edge that fell back to the
/// rectangle, runs within `anchor_fit_deg` of the side it meets, or points
/// away from its corner is set from the height by the anchor ratios: the
/// width `h / height_width_rate` if the other edge is longer than
/// `boundary`, else the length `h / height_length_rate`. Edge 1 is checked
/// first; at most one edge changes.
#[allow(clippy::too_many_arguments)]
pub fn anchor_fit(
    r: &Rect,
    k: usize,
    mut l1: V2,
    mut l2: V2,
    e: (f64, f64, bool, bool),
    h: f64,
    rates: (f64, f64, f64),
    deg: f64,
) -> (V2, V2, V2) {
    let kv = r[k];
    let (a1, a2, f1, f2) = e;
    let (hw, hl, boundary) = rates;
    let away = |l: V2, to: V2| dot(sub(l, kv), sub(to, kv)) < 0.0;
    let rescale = |l: V2, other: V2| {
        let d = norm(sub(l, kv));
        if d <= 0.0 {
            return l;
        }
        let want = if norm(sub(other, kv)) > boundary {
            h / hw
        } else {
            h / hl
        };
        add(kv, [(l[0] - kv[0]) * want / d, (l[1] - kv[1]) * want / d])
    };
    if f1 || a1.to_degrees() < deg || away(l1, r[(k + 3) % 4]) {
        l1 = rescale(l1, l2);
    } else if f2 || a2.to_degrees() < deg || away(l2, r[(k + 1) % 4]) {
        l2 = rescale(l2, l1);
    }
    (l1, l2, sub(add(l1, l2), kv))
}

/// The size knobs for a class of anchor (l, w, h): the authors' car ranges
/// scaled by `anchor / reference_size`.
#[derive(Clone, Copy, Debug)]
pub struct Priors {
    pub length: (f64, f64),
    pub width: (f64, f64),
    pub height: (f64, f64),
    /// (height / width, height / length, width-length boundary)
    pub rates: (f64, f64, f64),
}

impl Priors {
    pub fn of(anchor: [f64; 3], prm: &FgrParams) -> Self {
        let [rl, rw, rh] = prm.reference_size;
        let (sl, sw, sh) = (anchor[0] / rl, anchor[1] / rw, anchor[2] / rh);
        Priors {
            length: (prm.min_length * sl, prm.max_length * sl),
            width: (prm.min_width * sw, prm.max_width * sw),
            height: (prm.min_height * sh, prm.max_height * sh),
            rates: (
                prm.height_width_rate * sh / sw,
                prm.height_length_rate * sh / sl,
                prm.length_width_boundary * sw,
            ),
        }
    }
}

/// `Find_2d_box` for one segment: (n, 3) LiDAR points -> the box, or why not.
/// `plane` is the ground (for truncated boxes).
pub fn fit_box(
    seg: &[[f64; 3]],
    fr: &Frustum2,
    truncated: bool,
    plane: Option<Plane>,
    pri: &Priors,
    maximum: bool,
    prm: &FgrParams,
) -> Result<[f64; 7], Fail> {
    if seg.len() < prm.min_points {
        return Err(Fail::TooFewPoints);
    }
    let c = fr.centre;
    // the authors' frame: the camera's right and forward axes in the bird's-eye view, origin
    // at the camera (their x and z), so that corner order, tie-breaks and "nearest" are theirs
    let (fw, rt) = (fr.forward, [fr.forward[1], -fr.forward[0]]);
    let to_cam = |q: V2| [dot(q, rt), dot(q, fw)];
    let to_bev = |a: V2| [a[0] * rt[0] + a[1] * fw[0], a[0] * rt[1] + a[1] * fw[1]];
    let fr_lidar = fr;
    let fr = &Frustum2 {
        left: to_cam(fr.left),
        right: to_cam(fr.right),
        forward: [0.0, 1.0],
        ..*fr
    };
    let bev: Vec<V2> = seg.iter().map(|p| to_cam([p[0] - c[0], p[1] - c[1]])).collect();
    let (rect, _kp, ((mut k, _), (k_other, _))) = rectangle_after_deletion(&bev, maximum, prm)?;
    let kv0 = rect[k];
    let kv0_bev = to_bev(kv0);
    // height: the 2D box's rows at the key vertex, or for a truncated box the
    // segment's top and the ground under the key vertex
    let (top, bottom) = if truncated {
        let top = seg.iter().map(|p| p[2]).fold(f64::NEG_INFINITY, f64::max);
        let bottom = plane
            .and_then(|pl| pl.z_at(kv0_bev[0] + c[0], kv0_bev[1] + c[1]))
            .unwrap_or_else(|| seg.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min));
        (top, bottom)
    } else {
        match (
            fr_lidar.plane_z(fr.top, kv0_bev),
            fr_lidar.plane_z(fr.bottom, kv0_bev),
        ) {
            (Some(t), Some(b)) => (t, b),
            _ => return Err(Fail::HeightPrior),
        }
    };
    let h = top - bottom;
    let bad_trunc = truncated && {
        let (bl, bh) = prm.truncated_bottom;
        let (tl, th) = prm.truncated_top;
        let below_b = c[2] - bottom;
        let below_t = c[2] - top;
        !(bl..=bh).contains(&below_b) || !(tl..=th).contains(&below_t)
    };
    if !(pri.height.0..=pri.height.1).contains(&h) || bad_trunc {
        return Err(Fail::HeightPrior);
    }
    // the edges
    let w = fr.weights(kv0);
    // the rectangle as the chosen key vertex's edges see it (a flat edge points away from the camera)
    let (l1, l2, l3, rect) = if truncated || w[0] < prm.flip_thresh || w[1] < prm.flip_thresh {
        let r = open_flat(&rect, k);
        let (l1, l2) = (r[(k + 3) % 4], r[(k + 1) % 4]);
        (l1, l2, sub(add(l1, l2), kv0), r)
    } else {
        let mut r = open_flat(&rect, k);
        let mut e = extend_edges(&r, k, fr);
        let w3 = fr.weights(e.2);
        if w3[0] <= prm.flip_thresh || w3[1] <= prm.flip_thresh {
            // the key vertex was the wrong corner (close to a side): the other candidate
            k = k_other;
            r = open_flat(&rect, k);
            e = extend_edges(&r, k, fr);
        }
        let (l1, l2, l3) = anchor_fit(
            &r,
            k,
            e.0,
            e.1,
            (e.3, e.4, e.5, e.6),
            h,
            pri.rates,
            prm.anchor_fit_deg,
        );
        (l1, l2, l3, r)
    };
    let kv = rect[k];
    // the key vertex must be one of the two corners nearest the camera
    let depth = |q: V2| dot(q, fr.forward);
    if (0..4)
        .filter(|&i| i != k && depth(rect[i]) < depth(rect[k]))
        .count()
        >= 2
    {
        return Err(Fail::KeyVertex);
    }
    let (e1, e2) = (sub(l1, kv), sub(l2, kv));
    let (n1, n2) = (norm(e1), norm(e2));
    let (length, width, along) = if n1 >= n2 { (n1, n2, e1) } else { (n2, n1, e2) };
    if !(pri.width.0..=pri.width.1).contains(&width) || !(pri.length.0..=pri.length.1).contains(&length) {
        return Err(Fail::SizePrior);
    }
    let mid = to_bev([(kv[0] + l3[0]) / 2.0, (kv[1] + l3[1]) / 2.0]);
    let mid = [mid[0] + c[0], mid[1] + c[1]];
    let along = to_bev(along);
    let heading = along[1].atan2(along[0]).rem_euclid(std::f64::consts::PI);
    Ok([mid[0], mid[1], (top + bottom) / 2.0, length, width, h, heading])
}

// ---------------------------------------------------------------------------------------------
// the frame

/// FGR over a frame: (N, 3+C) points, (K, 4) 2D boxes, the camera of each,
/// (K, 3+) class anchors (l, w, h), the rig -> one row per 2D box.
pub fn fgr(
    points: ArrayView2<f32>,
    boxes2d: ArrayView2<f32>,
    cam_of: &[usize],
    anchors: ArrayView2<f32>,
    cams: &[Camera],
    prm: &FgrParams,
) -> Vec<FgrFound> {
    let n = points.nrows();
    let k = boxes2d.nrows();
    let empty = FgrFound {
        bbox: [0.0; 7],
        n_points: 0,
        n_free: 0,
        n_inside: 0,
        reason: Fail::NoPoints,
    };
    let mut out = vec![empty; k];
    if k == 0 {
        return out;
    }
    let xyz: Vec<[f64; 3]> = (0..n).map(|i| xyz(&points, i)).collect();
    let (ground, plane) = ground_ransac(&points, prm);
    let all_free: Vec<usize> = (0..n).filter(|&i| !ground[i]).collect();
    // per camera, sequentially near to far (segments are claimed); cameras in parallel
    let per_cam: Vec<Vec<Grown>> = (0..cams.len())
        .into_par_iter()
        .map(|ci| grow_camera(&xyz, &ground, &all_free, boxes2d, cam_of, ci, &cams[ci], prm))
        .collect();
    let mut jobs = Vec::new();
    for rows in per_cam {
        for (i, seg, n_pts, n_free, truncated) in rows {
            out[i].n_points = n_pts;
            out[i].n_free = n_free;
            out[i].n_inside = seg.len() as i64;
            jobs.push((i, seg, truncated));
        }
    }
    let fits: Vec<(usize, Result<[f64; 7], Fail>)> = jobs
        .par_iter()
        .map(|(i, seg, truncated)| {
            let i = *i;
            let r = (|| {
                if out[i].n_points == 0 {
                    return Err(Fail::NoPoints);
                }
                if (out[i].n_points as usize) < prm.min_frustum_points {
                    return Err(Fail::TooFewPoints);
                }
                if seg.is_empty() {
                    return Err(Fail::NoSegment);
                }
                if seg.len() > prm.max_segment_points {
                    return Err(Fail::SegmentTooLarge);
                }
                let b = boxes2d.row(i);
                let b = [b[0] as f64, b[1] as f64, b[2] as f64, b[3] as f64];
                let fr = Frustum2::new(&cams[cam_of[i]].p, b).ok_or(Fail::NoPoints)?;
                let a = anchors.row(i);
                let pri = Priors::of([a[0] as f64, a[1] as f64, a[2] as f64], prm);
                let pts: Vec<[f64; 3]> = seg.iter().map(|&q| xyz[q]).collect();
                fit_box(&pts, &fr, *truncated, plane, &pri, true, prm)
                    .or_else(|_| fit_box(&pts, &fr, *truncated, plane, &pri, false, prm))
            })();
            (i, r)
        })
        .collect();
    for (i, r) in fits {
        match r {
            Ok(b) => {
                out[i].bbox = b.map(|v| v as f32);
                out[i].reason = Fail::Ok;
            }
            Err(f) => out[i].reason = f,
        }
    }
    out
}

/// One box's region-growing result: (box, segment, frustum points, non-ground
/// frustum points, truncated).
type Grown = (usize, Vec<usize>, i64, i64, bool);

/// Projection of one point: (u, v, depth).
fn project(p: &Proj, q: [f64; 3]) -> [f64; 3] {
    let h = crate::project::apply(p, q[0], q[1], q[2]);
    [h[0] / h[2], h[1] / h[2], h[2]]
}

/// Region growing for the boxes of camera `ci`: (box, segment, frustum points,
/// non-ground frustum points, truncated) per box of that camera.
#[allow(clippy::too_many_arguments)]
fn grow_camera(
    xyz: &[[f64; 3]],
    ground: &[bool],
    all_free: &[usize],
    boxes2d: ArrayView2<f32>,
    cam_of: &[usize],
    ci: usize,
    cam: &Camera,
    prm: &FgrParams,
) -> Vec<Grown> {
    let mine: Vec<usize> = (0..boxes2d.nrows()).filter(|&i| cam_of[i] == ci).collect();
    if mine.is_empty() {
        return Vec::new();
    }
    let uvw: Vec<[f64; 3]> = xyz.iter().map(|&q| project(&cam.p, q)).collect();
    let in_image = |q: usize| {
        let [u, v, w] = uvw[q];
        w > 0.0 && u > 0.0 && u < cam.width && v > 0.0 && v < cam.height
    };
    let fov_free: Vec<usize> = (0..xyz.len()).filter(|&q| in_image(q) && !ground[q]).collect();
    // the frustum of each box (all its points, ground included), and its median depth
    let mut order: Vec<(f64, usize, Vec<usize>)> = mine
        .iter()
        .map(|&i| {
            let b = boxes2d.row(i);
            let inside: Vec<usize> = (0..xyz.len())
                .filter(|&q| {
                    let [u, v, w] = uvw[q];
                    in_image(q)
                        && w > 0.0
                        && u > b[0] as f64
                        && u < b[2] as f64
                        && v > b[1] as f64
                        && v < b[3] as f64
                })
                .collect();
            let mut d: Vec<f64> = inside.iter().map(|&q| uvw[q][2]).collect();
            let med = if d.is_empty() {
                f64::INFINITY
            } else {
                crate::seek::ground::quantile(&mut d, 0.5)
            };
            (med, i, inside)
        })
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let grids: Vec<Grid> = (0..prm.grow_steps)
        .map(|j| Grid::new(xyz, &fov_free, prm.grow_step * (j + 1) as f64))
        .collect();
    let mut whole: Vec<Option<Grid>> = (0..prm.grow_steps).map(|_| None).collect();
    let mut claimed = vec![false; xyz.len()];
    let mut rows = Vec::with_capacity(order.len());
    for (_, i, inside) in order {
        let origin: Vec<usize> = inside
            .iter()
            .copied()
            .filter(|&q| !ground[q] && !claimed[q])
            .collect();
        let n_free = origin.len() as i64;
        let usable = |q: usize| !claimed[q];
        let segs: Vec<Vec<usize>> = grids
            .par_iter()
            .map(|g| region_grow(xyz, g, &usable, &origin, Some(prm.grow_ratio)))
            .collect();
        let Some(j) = best_segment(&segs) else {
            rows.push((i, Vec::new(), inside.len() as i64, n_free, false));
            continue;
        };
        let mut seg = segs[j].clone();
        for &q in &seg {
            claimed[q] = true;
        }
        let b = boxes2d.row(i);
        let m = prm.truncate_margin;
        let truncated = (b[0] as f64) < m - 1.0
            || (b[1] as f64) < m - 1.0
            || b[2] as f64 > cam.width - m
            || b[3] as f64 > cam.height - m;
        if truncated {
            // regrown through the whole sweep (points outside the image too), no ratio
            let g = whole[j].get_or_insert_with(|| Grid::new(xyz, all_free, prm.grow_step * (j + 1) as f64));
            let regrown = region_grow(xyz, g, &|_| true, &seg, None);
            if !regrown.is_empty() {
                seg = regrown;
            }
        }
        rows.push((i, seg, inside.len() as i64, n_free, truncated));
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    #[test]
    fn a_flat_edge_of_the_key_vertex_points_away_from_the_camera() {
        // a rear face seen square-on 10 m ahead: its returns on a line, the rectangle
        // around them 2 mm-of-noise deep, corners 0 ~ 1 and 2 ~ 3
        let eps = 1e-6;
        let line: Rect = [[-0.8, 10.0], [-0.8, 10.0 + eps], [0.8, 10.0 + eps], [0.8, 10.0]];
        for k in 0..4 {
            let r = open_flat(&line, k);
            assert_eq!(r[k], line[k], "the key vertex stays");
            // the edge that was flat now points away from the camera (+forward), FLAT long
            let flat = if k % 2 == 0 { (k + 1) % 4 } else { (k + 3) % 4 };
            let e = sub(r[flat], r[k]);
            assert!(
                (norm(e) - FLAT).abs() < 1e-9 && e[1] > 0.99 * FLAT,
                "k {k}: {e:?}"
            );
            // still a parallelogram: the fourth corner closes it
            let c = add(sub(r[(k + 1) % 4], r[k]), r[(k + 3) % 4]);
            assert!(norm(sub(c, r[(k + 2) % 4])) < 1e-9, "k {k}");
        }
        // behind the camera's other side the normal flips with the line
        let behind: Rect = [
            [-0.8, -10.0],
            [-0.8, -10.0 - eps],
            [0.8, -10.0 - eps],
            [0.8, -10.0],
        ];
        let r = open_flat(&behind, 0);
        assert!(r[1][1] < -10.0 - 0.99 * FLAT);
        // a proper rectangle and a point are left as they are
        let car: Rect = [[-0.8, 10.0], [-0.8, 14.0], [0.8, 14.0], [0.8, 10.0]];
        assert_eq!(open_flat(&car, 0), car);
        let dot_: Rect = [[1.0, 10.0]; 4];
        assert_eq!(open_flat(&dot_, 2), dot_);
    }

    /// A level KITTI-like camera at the LiDAR origin + 0.08 m up, looking along +x.
    fn camera() -> Camera {
        // lidar (x fwd, y left, z up) -> camera (x right, y down, z fwd)
        let r = nalgebra::Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0);
        let k = nalgebra::Matrix3::new(720.0, 0.0, 620.0, 0.0, 720.0, 187.0, 0.0, 0.0, 1.0);
        let t = nalgebra::Vector3::new(0.0, 0.08, 0.0); // camera 0.08 m above the LiDAR
        let kr = k * r;
        let kt = k * t;
        let p = Proj::from_fn(|i, j| if j < 3 { kr[(i, j)] } else { kt[i] });
        Camera {
            p,
            width: 1242.0,
            height: 375.0,
        }
    }

    fn lcg(seed: u64) -> impl FnMut() -> f64 {
        let mut r = SplitMix::new(seed);
        move || (r.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Points on the two visible sides (an L) and the top of a box on the road at z = -1.73.
    #[allow(clippy::too_many_arguments)]
    fn car_l(cx: f64, cy: f64, l: f64, w: f64, h: f64, yaw: f64, n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut r = lcg(seed);
        let (c, s) = (yaw.cos(), yaw.sin());
        let mut out = Vec::new();
        // the corners in the box frame; the visible corner is the one nearest the origin
        let corners = [
            [l / 2.0, w / 2.0],
            [l / 2.0, -w / 2.0],
            [-l / 2.0, -w / 2.0],
            [-l / 2.0, w / 2.0],
        ];
        let world = |a: f64, b: f64| [cx + a * c - b * s, cy + a * s + b * c];
        let near = (0..4)
            .min_by(|&i, &j| {
                let a = world(corners[i][0], corners[i][1]);
                let b = world(corners[j][0], corners[j][1]);
                (a[0] * a[0] + a[1] * a[1]).total_cmp(&(b[0] * b[0] + b[1] * b[1]))
            })
            .unwrap();
        let kv = corners[near];
        for m in 0..n {
            let z = -1.73 + 0.2 + r() * (h - 0.2);
            let t = r();
            let (a, b) = if m % 2 == 0 {
                (kv[0], kv[1] - t * kv[1] * 2.0)
            } else {
                (kv[0] - t * kv[0] * 2.0, kv[1])
            };
            let p = world(a + (r() - 0.5) * 0.02, b + (r() - 0.5) * 0.02);
            out.push([p[0], p[1], z]);
        }
        out
    }

    fn road(seed: u64) -> Vec<[f64; 3]> {
        let mut r = lcg(seed);
        let mut out = Vec::new();
        let mut x = 3.0;
        while x < 40.0 {
            let mut y = -15.0;
            while y < 15.0 {
                out.push([x, y, -1.73 + (r() - 0.5) * 0.02]);
                y += 0.3;
            }
            x += 0.3;
        }
        out
    }

    fn to_array(pts: &[[f64; 3]]) -> Array2<f32> {
        Array2::from_shape_fn(
            (pts.len(), 4),
            |(i, j)| if j < 3 { pts[i][j] as f32 } else { 0.5 },
        )
    }

    #[test]
    fn plane_through_three_points() {
        let p = Plane::through([0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]).unwrap();
        assert!((p.n[2] - 1.0).abs() < 1e-12 && (p.d - 1.0).abs() < 1e-12);
        assert!((p.distance([5.0, 5.0, 3.0]) - 2.0).abs() < 1e-12);
        assert_eq!(p.z_at(3.0, 4.0), Some(1.0));
        // normal points up whatever the winding
        let q = Plane::through([0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 0.0, 1.0]).unwrap();
        assert_eq!(p, q);
        assert!(Plane::through([0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]).is_none());
    }

    #[test]
    fn ground_is_the_road_not_the_car() {
        let mut pts = road(1);
        let n_road = pts.len();
        pts.extend(car_l(12.0, 2.0, 3.9, 1.6, 1.5, 0.3, 400, 2));
        let a = to_array(&pts);
        let (g, plane) = ground_ransac(&a.view(), &FgrParams::default());
        let road_share = g[..n_road].iter().filter(|&&x| x).count() as f64 / n_road as f64;
        assert!(road_share > 0.99, "{road_share}");
        // car points 0.2 m and more above the road: only some of the lowest band can be
        // ground (the rounds' planes tilt a little), nothing 0.45 m up
        let car = &pts[n_road..];
        let low_band = car.iter().filter(|p| p[2] < -1.73 + 0.45).count();
        let car_ground: Vec<usize> = (0..car.len()).filter(|&i| g[n_road + i]).collect();
        assert!(
            car_ground.len() * 2 < low_band,
            "{} of {low_band}",
            car_ground.len()
        );
        assert!(car_ground.iter().all(|&i| car[i][2] < -1.73 + 0.45));
        let pl = plane.unwrap();
        let z = pl.z_at(10.0, 0.0).unwrap();
        assert!((z + 1.73).abs() < 0.1, "{z}"); // a 3-point plane: within the inlier band
        // reproducible
        assert_eq!(ground_ransac(&a.view(), &FgrParams::default()).0, g);
        // a wall is not ground
        let wall: Vec<[f64; 3]> = (0..2000)
            .map(|i| [10.0, (i % 50) as f64 * 0.2, (i / 50) as f64 * 0.1])
            .collect();
        let (gw, pw) = ground_ransac(&to_array(&wall).view(), &FgrParams::default());
        assert!(!gw.iter().any(|&x| x) && pw.is_none());
    }

    #[test]
    fn region_growing_keeps_the_connected_object() {
        // two blobs 2 m apart; the origin holds most of blob A and a sliver of B
        let mut r = lcg(3);
        let mut xyz = Vec::new();
        for _ in 0..300 {
            xyz.push([10.0 + r() * 1.0, r() * 1.0, r() * 1.0]);
        }
        for _ in 0..300 {
            xyz.push([13.0 + r() * 1.0, r() * 1.0, r() * 1.0]);
        }
        let all: Vec<usize> = (0..600).collect();
        let grid = Grid::new(&xyz, &all, 0.3);
        // origin: all of A and 10 points of B
        let origin: Vec<usize> = (0..300).chain(300..310).collect();
        let seg = region_grow(&xyz, &grid, &|_| true, &origin, Some(0.8));
        assert_eq!(seg, (0..300).collect::<Vec<_>>());
        // B's region is 300 points with only 10 from the origin: abandoned by the ratio;
        // without the ratio the largest region wins and is returned whole
        let seg = region_grow(&xyz, &grid, &|_| true, &(295..310).collect::<Vec<_>>(), None);
        assert_eq!(seg.len(), 300);
        // a step longer than the gap joins them, and the region fails the ratio
        let big = Grid::new(&xyz, &all, 2.5);
        let seg = region_grow(&xyz, &big, &|_| true, &origin, Some(0.8));
        assert!(seg.is_empty());
        // points that may not join (claimed) are not reached
        let origin: Vec<usize> = (100..310).collect();
        let seg = region_grow(&xyz, &grid, &|q| q >= 100, &origin, Some(0.8));
        assert!(seg.iter().all(|&q| q >= 100) && seg.len() == 200, "{}", seg.len());
    }

    #[test]
    fn best_segment_is_the_largest_family_end() {
        let a = vec![1, 2];
        let b = vec![1, 2, 3];
        let c = vec![7, 8, 9, 10];
        assert_eq!(best_segment(&[a.clone(), b.clone()]), Some(1));
        assert_eq!(best_segment(&[a.clone(), vec![], b.clone(), c.clone()]), Some(3));
        // equal sizes: the first family
        assert_eq!(best_segment(&[vec![1, 2, 3], vec![7, 8, 9]]), Some(0));
        assert_eq!(best_segment(&[vec![], vec![]]), None);
    }

    #[test]
    fn rectangle_of_an_l_finds_the_heading_and_key_vertex() {
        for &yaw in &[0.2f64, 0.7, 1.2] {
            let pts: Vec<V2> = car_l(15.0, 0.0, 4.0, 1.7, 1.5, yaw, 600, 5)
                .iter()
                .map(|p| [p[0], p[1]])
                .collect();
            let (rect, _, t) = fit_rectangle(&pts, 0.5, 0.1);
            // every angle whose 10 %-shrunk core is empty ties; the first one wins, so the
            // heading is only as good as the shrink band allows (a few degrees for a car)
            let dt = (t - yaw).rem_euclid(std::f64::consts::FRAC_PI_2);
            assert!(
                dt.min(std::f64::consts::FRAC_PI_2 - dt) < 3f64.to_radians(),
                "{yaw} {t}"
            );
            let share_at = |a: f64| {
                let (c, s) = (a.cos(), a.sin());
                let q: Vec<V2> = pts
                    .iter()
                    .map(|p| [p[0] * c + p[1] * s, -p[0] * s + p[1] * c])
                    .collect();
                let (x0, x1) = q.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                    (a.min(p[0]), b.max(p[0]))
                });
                let (y0, y1) = q.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                    (a.min(p[1]), b.max(p[1]))
                });
                let (sx, sy) = (0.1 * (x1 - x0), 0.1 * (y1 - y0));
                q.iter()
                    .filter(|p| p[0] >= x0 + sx && p[0] <= x1 - sx && p[1] >= y0 + sy && p[1] <= y1 - sy)
                    .count()
            };
            assert_eq!(share_at(t), 0);
            assert!(share_at(yaw + 0.3) > 0, "a wrong heading has points in its core");
            // the key vertex is the corner nearest the sensor
            let ((k, _), _) = key_vertex(&pts, &rect);
            let nearest = (0..4)
                .min_by(|&i, &j| norm(rect[i]).total_cmp(&norm(rect[j])))
                .unwrap();
            assert_eq!(k, nearest, "{yaw}");
        }
    }

    #[test]
    fn deletion_drops_the_outlier_and_stops() {
        let mut pts: Vec<V2> = car_l(15.0, 0.0, 4.0, 1.7, 1.5, 0.4, 600, 6)
            .iter()
            .map(|p| [p[0], p[1]])
            .collect();
        let (clean, _, _) = fit_rectangle(&pts, 0.5, 0.1);
        let ((k, _), _) = key_vertex(&pts, &clean);
        // two stray returns 0.6 m in front of the key vertex (towards the sensor)
        let kv = clean[k];
        let toward = [-kv[0] / norm(kv) * 0.6, -kv[1] / norm(kv) * 0.6];
        pts.push(add(kv, toward));
        pts.push(add(kv, [toward[0] * 1.1, toward[1] * 1.1]));
        let (noisy, _, _) = fit_rectangle(&pts, 0.5, 0.1);
        let (rect, kept, _) = rectangle_after_deletion(&pts, true, &FgrParams::default()).unwrap();
        assert!(kept.len() < pts.len());
        assert!(!kept.contains(&pts[pts.len() - 1]) && !kept.contains(&pts[pts.len() - 2]));
        // the rectangle is the clean one again, near enough
        let area = |r: &Rect| norm(sub(r[1], r[0])) * norm(sub(r[3], r[0]));
        assert!(
            (area(&rect) - area(&clean)).abs() < 0.5 * (area(&noisy) - area(&clean)).abs(),
            "{} {} {}",
            area(&rect),
            area(&clean),
            area(&noisy)
        );
        let few: Vec<V2> = pts[..5].to_vec();
        assert_eq!(
            rectangle_after_deletion(&few, true, &FgrParams::default()).unwrap_err(),
            Fail::TooFewPoints
        );
    }

    #[test]
    fn edges_meet_the_frustum_sides() {
        // a wedge of +-45 degrees about +x; a square's corner at (10, 0), edges along the diagonals
        let fr = Frustum2 {
            left: [1.0, 1.0],
            right: [1.0, -1.0],
            forward: [1.0, 0.0],
            centre: [0.0; 3],
            top: [0.0; 4],
            bottom: [0.0; 4],
        };
        let rect: Rect = [[10.0, 0.0], [11.0, -1.0], [12.0, 0.0], [11.0, 1.0]];
        // corner 0 is the key vertex; its edges go to corners 3 (left) and 1 (right)
        let (l1, l2, l3, a1, a2, f1, f2) = extend_edges(&rect, 0, &fr);
        // the edge towards (11, 1) runs parallel to the left side: no meeting, it meets the right side
        // behind the key vertex only -> falls back to the corner
        assert!(f1 && l1 == [11.0, 1.0]);
        assert!(f2 && l2 == [11.0, -1.0]);
        assert_eq!(l3, [12.0, 0.0]);
        let _ = (a1, a2);
        // a rectangle corner inside the wedge whose edge crosses the left side
        let rect: Rect = [[10.0, 0.0], [10.0, -1.0], [12.0, -1.0], [12.0, 0.0]];
        let (l1, _, _, a1, _, f1, _) = extend_edges(&rect, 0, &fr);
        // edge to corner 3 runs along +x from (10, 0): meets the right side? no, left (y = x) never
        // for y = 0 ahead; the right side y = -x neither: falls back
        assert!(f1 && l1 == [12.0, 0.0], "{l1:?} {a1}");
        let rect: Rect = [[10.0, 0.0], [12.0, 0.0], [12.0, 3.0], [10.0, 3.0]];
        let (l1, l2, _, a1, a2, f1, f2) = extend_edges(&rect, 0, &fr);
        // edge to corner 3 goes +y: meets the left side y = x at (10, 10)
        assert!(!f1 && (l1[0] - 10.0).abs() < 1e-9 && (l1[1] - 10.0).abs() < 1e-9);
        assert!((a1.to_degrees() - 45.0).abs() < 1e-6);
        // edge to corner 1 goes +x along y = 0: parallel to neither side, meets neither ahead
        assert!(f2 && l2 == [12.0, 0.0]);
        let _ = a2;
    }

    #[test]
    fn anchor_fit_sets_the_short_edge_from_the_height() {
        let rect: Rect = [[0.0, 0.0], [4.0, 0.0], [4.0, 1.0], [0.0, 1.0]];
        let prm = FgrParams::default();
        // edge 1 (to corner 3) fell back; edge 2 is 4 m (> 2.2): edge 1 becomes the width h / 0.93
        let (l1, l2, l3) = anchor_fit(
            &rect,
            0,
            [0.0, 1.0],
            [4.0, 0.0],
            (0.5, 0.5, true, false),
            1.5,
            (prm.height_width_rate, prm.height_length_rate, 2.2),
            10.0,
        );
        assert!((l1[1] - 1.5 / prm.height_width_rate).abs() < 1e-9 && l1[0] == 0.0);
        assert_eq!(l2, [4.0, 0.0]);
        assert!((l3[0] - 4.0).abs() < 1e-9 && (l3[1] - l1[1]).abs() < 1e-9);
        // nothing to fix: unchanged
        let (l1, l2, _) = anchor_fit(
            &rect,
            0,
            [0.0, 1.0],
            [4.0, 0.0],
            (0.5, 0.5, false, false),
            1.5,
            (0.93, 0.4, 2.2),
            10.0,
        );
        assert_eq!((l1, l2), ([0.0, 1.0], [4.0, 0.0]));
    }

    #[test]
    fn priors_scale_with_the_anchor() {
        let prm = FgrParams::default();
        let car = Priors::of([3.9, 1.6, 1.56], &prm);
        assert_eq!(car.length, (3.0, 5.0));
        assert_eq!(car.width, (1.2, 2.2));
        assert_eq!(car.height, (1.0, 2.0));
        let ped = Priors::of([0.8, 0.6, 1.73], &prm);
        assert!((ped.length.1 - 5.0 * 0.8 / 3.9).abs() < 1e-12);
        assert!((ped.width.0 - 1.2 * 0.6 / 1.6).abs() < 1e-12);
    }

    #[test]
    fn frustum_weights_and_rows() {
        let cam = camera();
        // a 2D box around the image centre
        let fr = Frustum2::new(&cam.p, [520.0, 150.0, 720.0, 250.0]).unwrap();
        assert!((fr.forward[0] - 1.0).abs() < 1e-9);
        let w = fr.weights([20.0, 0.0]);
        assert!(w[0] > 0.0 && w[1] > 0.0);
        let w = fr.weights([20.0, 10.0]); // far to the left
        assert!(w[1] < 0.0);
        // the bottom row v = 250 is (250 - 187) / 720 below the axis: at 20 m, 1.75 m below the camera
        let z = fr.plane_z(fr.bottom, [20.0, 0.0]).unwrap();
        assert!((z - (0.08 - 20.0 * 63.0 / 720.0)).abs() < 1e-9, "{z}");
    }

    #[test]
    fn a_car_in_a_scene_gets_its_box() {
        let cam = camera();
        let (cx, cy, l, w, h, yaw) = (15.0, 1.0, 3.9, 1.6, 1.5, 0.4);
        let mut pts = road(7);
        let car = car_l(cx, cy, l, w, h, yaw, 800, 8);
        pts.extend(&car);
        let a = to_array(&pts);
        // the 2D box: the projection of the car's true box
        let corners: Vec<[f64; 3]> = (0..8)
            .map(|i| {
                let s = crate::CORNER_SIGNS[i];
                let (a, b) = (s[0] * l / 2.0, s[1] * w / 2.0);
                [
                    cx + a * yaw.cos() - b * yaw.sin(),
                    cy + a * yaw.sin() + b * yaw.cos(),
                    -1.73 + h / 2.0 + s[2] * h / 2.0,
                ]
            })
            .collect();
        let uv: Vec<[f64; 3]> = corners.iter().map(|&c| project(&cam.p, c)).collect();
        let b2 = [
            uv.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min),
            uv.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min),
            uv.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max),
            uv.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max),
        ];
        let boxes = Array2::from_shape_fn((1, 4), |(_, j)| b2[j] as f32);
        let anchors = Array2::from_shape_fn((1, 3), |(_, j)| [3.9f32, 1.6, 1.56][j]);
        let found = crate::par::install(|| {
            fgr(
                a.view(),
                boxes.view(),
                &[0],
                anchors.view(),
                &[cam],
                &FgrParams::default(),
            )
        });
        let f = found[0];
        assert_eq!(f.reason, Fail::Ok, "{f:?}");
        let bb = f.bbox;
        assert!(
            ((bb[0] as f64 - cx).powi(2) + (bb[1] as f64 - cy).powi(2)).sqrt() < 0.5,
            "{bb:?}"
        );
        assert!(
            (bb[3] as f64 - l).abs() < 0.6 && (bb[4] as f64 - w).abs() < 0.5,
            "{bb:?}"
        );
        let dh = (bb[6] as f64 - yaw).rem_euclid(std::f64::consts::PI);
        assert!(dh.min(std::f64::consts::PI - dh) < 0.05, "{bb:?}");
        assert!(f.n_inside > 500 && f.n_points > f.n_inside);
        // a pedestrian-sized prior refuses the car
        let ped = Array2::from_shape_fn((1, 3), |(_, j)| [0.8f32, 0.6, 1.73][j]);
        let found = crate::par::install(|| {
            fgr(
                a.view(),
                boxes.view(),
                &[0],
                ped.view(),
                &[camera()],
                &FgrParams::default(),
            )
        });
        assert_ne!(found[0].reason, Fail::Ok, "{:?}", found[0]);
        // a box in the sky: nothing
        let sky = Array2::from_shape_fn((1, 4), |(_, j)| [100.0f32, 1.0, 200.0, 20.0][j]);
        let found = crate::par::install(|| {
            fgr(
                a.view(),
                sky.view(),
                &[0],
                anchors.view(),
                &[camera()],
                &FgrParams::default(),
            )
        });
        assert_eq!(found[0].reason, Fail::NoPoints);
    }
}

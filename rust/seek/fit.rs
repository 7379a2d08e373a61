//! The fitting stage (`Params::fit`): the oracle's chosen candidate fitted to
//! the frustum's object returns, within the class size prior.
//!
//! The grid places a box of the class's mean size at one of a dozen
//! headings, so a box can be no tighter than its grid: a car of 4.4 x 1.7 m
//! scored against a 3.9 x 1.6 m anchor on a 15 degree heading grid rarely
//! reaches 3D IoU 0.7. The returns say more, and differently by shape
//! ([`Kind`], from the class's mean size):
//!
//! * **Vehicles** (shapes with a free-space core): LiDAR sees one or two of
//!   the sides, an L in bird's-eye view. The heading is the L-shape fit's
//!   (the closeness criterion of Zhang et al., "Efficient L-Shape Fitting for
//!   Vehicle Detection Using Laser Scanners", IV 2017); each side's size is
//!   the returns' extent along it when that extent is a plausible full side
//!   (within the prior, [`SizePrior::size`]), the grid box's otherwise (an
//!   occluded or unseen side: its extent only bounds the size from below,
//!   and the density chose the grid's scale); the box is put with its
//!   sensor-facing sides on the returns and extends away from the sensor.
//!   Which rectangle axis is the length is left to the caller, who scores
//!   both fits of [`fit_vehicle`] (and the grid's box) by the projected IoU
//!   with the 2D box and the share of the object's returns they hold.
//! * **Elongated thin objects** (cyclists, bicycles, motorcycles, barriers):
//!   the heading is the returns' principal axis when their extent along it
//!   is a plausible long side, else the grid's; the size is the prior's,
//!   widened to the returns' extent within it.
//! * **Round thin objects** (pedestrians, cones): the heading cannot be seen
//!   (a person is about as deep as wide, and arms and legs move), and a
//!   confident wrong heading costs more than a hedge: the footprint is the
//!   square of the grid box's area (side `sqrt(l w)` of the anchor at the
//!   scale the density chose), whose BEV IoU with the true rectangle at any
//!   heading stays within a few points of its mean (0.65 for a 0.9 x 0.56 m
//!   person and the 0.8 x 0.6 m anchor), where the anchor-shaped rectangle
//!   drops to 0.52 when it is turned by 90 degrees.
//!
//! Every box keeps the grid box's bottom (the ground in `ground` height
//! mode) and is at least as tall as its highest return and as the grid box,
//! within the prior (`height`).

use super::cluster::{bounded_component, main_cluster};
use super::freespace::core_half;
use std::f64::consts::{FRAC_PI_2, PI};

/// A class's size distribution: the mean size (l, w, h) and its spread (one
/// standard deviation per side), metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SizePrior {
    pub mean: [f64; 3],
    pub spread: [f64; 3],
}

/// The plausible sizes are the mean within this many spreads.
pub const SPREADS: f64 = 2.0;

impl SizePrior {
    /// The smallest plausible size of side `a` (never below half the mean).
    pub fn lo(&self, a: usize) -> f64 {
        (self.mean[a] - SPREADS * self.spread[a]).max(0.5 * self.mean[a])
    }

    /// The largest plausible size of side `a`.
    pub fn hi(&self, a: usize) -> f64 {
        self.mean[a] + SPREADS * self.spread[a]
    }

    /// The size of side `a` given the returns' extent `e` along it: a
    /// plausible full side (at least [`lo`](Self::lo)) is taken as seen, up
    /// to [`hi`](Self::hi); a shorter one is a side partly hidden or seen
    /// end-on, and `fallback` stands (the grid box's side: the anchor at the
    /// scale the density chose), within the prior.
    pub fn size(&self, a: usize, e: f64, fallback: f64) -> f64 {
        if e >= self.lo(a) {
            e.min(self.hi(a))
        } else {
            fallback.clamp(self.lo(a), self.hi(a))
        }
    }
}

/// How a class's boxes are fitted, from its mean size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// a shape with a free-space core (`freespace::core_half`): cars, vans,
    /// trucks, buses
    Vehicle,
    /// thin, and at least [`ELONGATED`] times longer than wide
    Elongated,
    /// thin and about as long as wide
    Round,
}

/// Length-to-width ratio from which a thin class counts as elongated.
pub const ELONGATED: f64 = 1.5;

impl Kind {
    pub fn of(mean: [f64; 3], core_margin: f64) -> Kind {
        let (long, short) = (mean[0].max(mean[1]), mean[0].min(mean[1]));
        if core_half(mean, core_margin).is_some() {
            Kind::Vehicle
        } else if long >= ELONGATED * short {
            Kind::Elongated
        } else {
            Kind::Round
        }
    }
}

/// Returns less than this above the box bottom are left out (road, kerbs).
pub const CLEARANCE: f64 = 0.25;
/// The returns searched for the object reach this far beyond the grid box's
/// footprint (m): the grid's centre errors are up to about half a metre.
pub const REACH: f64 = 1.0;
/// Returns within this of each other (m) are one object (`main_cluster`).
pub const LINK: f64 = 0.5;
/// The L-shape criterion reads at most this many returns (an even subset).
pub const HEADING_POINTS: usize = 512;
/// A vehicle fit needs this many returns; fewer leave the grid's box.
pub const MIN_VEHICLE_POINTS: usize = 5;

/// The object's returns for box `b`, as indices into `points` (ascending):
/// the connected cluster ([`LINK`]) that `b` holds most of, among the returns
/// within [`REACH`] of its footprint, between [`CLEARANCE`] above its bottom
/// and `top` above it.
pub fn object_cluster(points: &[[f64; 3]], b: &[f64; 7], top: f64) -> Vec<usize> {
    let bottom = b[2] - 0.5 * b[5];
    let reach = in_footprint(b, REACH);
    let near: Vec<usize> = (0..points.len())
        .filter(|&k| {
            let p = &points[k];
            reach(p) && p[2] > bottom + CLEARANCE && p[2] < bottom + top
        })
        .collect();
    let coords: Vec<[f64; 3]> = near.iter().map(|&k| points[k]).collect();
    main_cluster(&coords, b, LINK)
        .into_iter()
        .map(|k| near[k])
        .collect()
}

/// Whether the cluster `local` (indices into `points`, [`object_cluster`]'s
/// for box `b`) goes on beyond the footprint it was read in: a vehicle fit
/// with at least [`MIN_VEHICLE_POINTS`] returns, some of them within [`LINK`]
/// of the edge of `b`'s footprint grown by [`REACH`] ([`grown_cluster`]).
pub fn goes_beyond(points: &[[f64; 3]], local: &[usize], b: &[f64; 7]) -> bool {
    let inner = in_footprint(b, REACH - LINK);
    local.len() >= MIN_VEHICLE_POINTS && !local.iter().all(|&k| inner(&points[k]))
}

/// A vehicle's whole connected component ([`grown_cluster`]) and its L-shape
/// heading.
pub struct Grown {
    pub pts: Vec<[f64; 3]>,
    pub heading: f64,
}

/// The whole connected component of a vehicle's returns, when the cluster
/// [`object_cluster`] found for box `b` (`local`: indices into `points`)
/// goes on beyond the searched footprint (it has returns within [`LINK`] of
/// its edge): the component of `local` among the returns (`points` and
/// `more`, those the cluster was not read from) within a plausible
/// length ([`SizePrior::hi`] + [`REACH`]) of `b`'s centre (between
/// [`CLEARANCE`] and `top` above its bottom), if it is larger than `local` and
/// no larger than a plausible object of the class (along and across its
/// L-shape heading, within [`LINK`]). A trailer the grid box lies across is
/// one component 15 m long; a car beside a wall or a hedge is one component
/// with the wall, too large to be a car: None (and the search for it stops
/// once it outgrows the largest plausible object's diagonal,
/// [`bounded_component`]).
pub fn grown_cluster(
    points: &[[f64; 3]],
    more: &[[f64; 3]],
    local: &[usize],
    b: &[f64; 7],
    top: f64,
    prior: &SizePrior,
) -> Option<Grown> {
    if !goes_beyond(points, local, b) {
        return None;
    }
    let (hl, hs) = (prior.hi(0).max(prior.hi(1)), prior.hi(0).min(prior.hi(1)));
    let bottom = b[2] - 0.5 * b[5];
    let r2 = (hl + REACH).powi(2);
    // the returns the component may reach, and where each of `points` is among them
    let mut at = vec![u32::MAX; points.len()];
    let mut wide: Vec<[f64; 3]> = Vec::new();
    for (k, p) in points.iter().chain(more).enumerate() {
        let near = (p[0] - b[0]).powi(2) + (p[1] - b[1]).powi(2) <= r2;
        if near && p[2] > bottom + CLEARANCE && p[2] < bottom + top {
            if k < points.len() {
                at[k] = wide.len() as u32;
            }
            wide.push(*p);
        }
    }
    // `local` lies within REACH of the grid box, whose half diagonal is below `hl`
    let seed: Vec<usize> = local
        .iter()
        .filter(|&&k| at[k] != u32::MAX)
        .map(|&k| at[k] as usize)
        .collect();
    let diagonal = hl.hypot(hs) + 2.0 * LINK;
    let grown: Vec<[f64; 3]> = bounded_component(&wide, &seed, LINK, diagonal)?
        .into_iter()
        .map(|k| wide[k])
        .collect();
    if grown.len() <= local.len() {
        return None;
    }
    let heading = closeness_heading(&grown);
    let (a1, b1, a2, b2) = extent(&grown, heading);
    let (long, short) = ((b1 - a1).max(b2 - a2), (b1 - a1).min(b2 - a2));
    (long <= hl + LINK && short <= hs + LINK).then_some(Grown { pts: grown, heading })
}

/// The extents `(a1, b1, a2, b2)` of `pts` along the axes `(cos th, sin th)`
/// and `(-sin th, cos th)`.
pub fn extent(pts: &[[f64; 3]], th: f64) -> (f64, f64, f64, f64) {
    let (s, c) = th.sin_cos();
    let (mut a1, mut b1, mut a2, mut b2) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for p in pts {
        let (c1, c2) = (p[0] * c + p[1] * s, -p[0] * s + p[1] * c);
        (a1, b1, a2, b2) = (a1.min(c1), b1.max(c1), a2.min(c2), b2.max(c2));
    }
    (a1, b1, a2, b2)
}

/// The L-shape criterion's floor on a return's distance to an edge (m): the
/// closeness criterion scores each return by 1 / its distance to the nearer
/// edge, and a distance below the sensor's range noise says nothing about
/// which edge is nearer. Zhang et al. floor it at 0.01 m for a single-layer
/// scanner; the Velodyne HDL-64E (KITTI) and HDL-32E (nuScenes) datasheets
/// give a range accuracy of 2 cm, and 0.05 m is 2.5 of those. At 0.01 m the
/// few returns that touch the rectangle's edges at every heading (its
/// extremes) decide a sparse car's heading (docs/seeker-fidelity.md: KITTI
/// cars more than 5 degrees off, of their own returns: 35 % at 0.01 m, 21 %
/// at 0.05 m).
pub const CLOSENESS_FLOOR: f64 = 0.05;

/// The L-shape fit's heading in [0, 90) degrees (1 degree steps): the
/// closeness criterion of Zhang et al., "Efficient L-Shape Fitting for
/// Vehicle Detection Using Laser Scanners" (IV 2017, Algorithm 4). At each
/// heading, per axis the edge of the returns' bounding rectangle that they
/// lie nearer to (the smaller sum of squared distances) is that axis' visible
/// side; each return scores 1 / its distance to the nearer of the two visible
/// sides, floored at [`CLOSENESS_FLOOR`].
pub fn closeness_heading(pts: &[[f64; 3]]) -> f64 {
    // an even subset of at most HEADING_POINTS: a close car has thousands of
    // returns, and its L is as clear in a few hundred
    let step = pts.len().div_ceil(HEADING_POINTS).max(1);
    let sub: Vec<[f64; 2]> = pts.iter().step_by(step).map(|p| [p[0], p[1]]).collect();
    let mut rotated = vec![[0.0; 2]; sub.len()];
    let mut best = (0.0, f64::NEG_INFINITY);
    for deg in 0..90 {
        let th = (deg as f64).to_radians();
        let (s, c) = th.sin_cos();
        // the axes' statistics in four lanes (the rotated returns are
        // independent; one chain of additions would wait on each), merged
        let mut lanes = [[Axis::default(); 2]; 4];
        let mut rows = rotated.chunks_exact_mut(4).zip(sub.chunks_exact(4));
        for (rs, ps) in &mut rows {
            for ((r, p), lane) in rs.iter_mut().zip(ps).zip(&mut lanes) {
                *r = [p[0] * c + p[1] * s, -p[0] * s + p[1] * c];
                lane[0].add(r[0]);
                lane[1].add(r[1]);
            }
        }
        let done = rotated.len() / 4 * 4;
        for (r, p) in rotated[done..].iter_mut().zip(&sub[done..]) {
            *r = [p[0] * c + p[1] * s, -p[0] * s + p[1] * c];
            lanes[0][0].add(r[0]);
            lanes[0][1].add(r[1]);
        }
        let axes = [0, 1].map(|a| {
            lanes[0][a]
                .merge(lanes[1][a])
                .merge(lanes[2][a].merge(lanes[3][a]))
        });
        // the distance to each axis' visible side is sign * v + offset
        let [(s1, o1), (s2, o2)] = axes.map(|a| a.visible_side());
        // four partial sums: the terms are independent, and one chain of
        // additions would wait on each
        let mut acc = [0.0f64; 4];
        let mut chunks = rotated.chunks_exact(4);
        for ch in &mut chunks {
            for (a, r) in acc.iter_mut().zip(ch) {
                *a += 1.0 / (s1 * r[0] + o1).min(s2 * r[1] + o2).max(CLOSENESS_FLOOR);
            }
        }
        let tail: f64 = chunks
            .remainder()
            .iter()
            .map(|r| 1.0 / (s1 * r[0] + o1).min(s2 * r[1] + o2).max(CLOSENESS_FLOOR))
            .sum();
        let score = (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail;
        if score > best.1 {
            best = (th, score);
        }
    }
    best.0
}

/// The coordinates of returns along one axis: their extent, sum and sum of
/// squares (one pass).
#[derive(Clone, Copy)]
struct Axis {
    lo: f64,
    hi: f64,
    n: f64,
    sum: f64,
    sum_sq: f64,
}

impl Default for Axis {
    fn default() -> Self {
        Axis {
            lo: f64::INFINITY,
            hi: f64::NEG_INFINITY,
            n: 0.0,
            sum: 0.0,
            sum_sq: 0.0,
        }
    }
}

impl Axis {
    fn add(&mut self, v: f64) {
        (self.lo, self.hi) = (self.lo.min(v), self.hi.max(v));
        self.n += 1.0;
        self.sum += v;
        self.sum_sq += v * v;
    }

    /// The statistics of two sets of coordinates together.
    fn merge(self, o: Axis) -> Axis {
        Axis {
            lo: self.lo.min(o.lo),
            hi: self.hi.max(o.hi),
            n: self.n + o.n,
            sum: self.sum + o.sum,
            sum_sq: self.sum_sq + o.sum_sq,
        }
    }

    /// The distance to the visible side as `(sign, offset)`: `sign * v +
    /// offset` is `v - lo` or `hi - v` (to the bit: a product by one is
    /// exact), for the edge (`lo` or `hi`) the coordinates lie nearer to in
    /// the least-squares sense, sum (v - e)^2 = sum_sq - 2 e sum + n e^2.
    fn visible_side(self) -> (f64, f64) {
        let sq = |e: f64| self.sum_sq - 2.0 * e * self.sum + self.n * e * e;
        if sq(self.lo) <= sq(self.hi) {
            (1.0, -self.lo)
        } else {
            (-1.0, self.hi)
        }
    }
}

/// The centre along one box axis of a side of `size` whose returns span
/// `lo..hi` on that axis (the sensor at 0): a side seen whole is centred on
/// its returns; otherwise its sensor-facing end is put on them and it
/// extends away from the sensor.
pub fn place(lo: f64, hi: f64, size: f64) -> f64 {
    if hi - lo >= size {
        0.5 * (lo + hi)
    } else if lo > 0.0 {
        lo + 0.5 * size
    } else if hi < 0.0 {
        hi - 0.5 * size
    } else {
        0.5 * (lo + hi)
    }
}

/// The height of a box standing on `bottom` whose highest return is at
/// `top`: at least `top - bottom` (the roof is rarely hit at its highest
/// point, so the returns bound the height from below) and at least
/// `fallback` (the grid box's height, the anchor at the density's scale),
/// within the prior.
fn height(prior: &SizePrior, bottom: f64, pts: &[[f64; 3]], fallback: f64) -> f64 {
    let top = pts.iter().map(|p| p[2]).fold(f64::NEG_INFINITY, f64::max);
    (top - bottom).max(fallback).clamp(prior.lo(2), prior.hi(2))
}

/// The two fitted boxes of a vehicle (its length along either axis of the
/// L-shape fit), from its returns `pts` ([`object_cluster`]'s) and the grid box
/// `b`, whose bottom stays. Empty with fewer than [`MIN_VEHICLE_POINTS`].
pub fn fit_vehicle(pts: &[[f64; 3]], b: &[f64; 7], prior: &SizePrior) -> Vec<[f64; 7]> {
    if pts.len() < MIN_VEHICLE_POINTS {
        return Vec::new();
    }
    fit_vehicle_at(pts, closeness_heading(pts), b, prior, false)
}

/// The two fitted boxes of a vehicle's whole component ([`grown_cluster`]):
/// [`fit_vehicle`]'s, each side at least the grid box's. The component's
/// extent reaches as far as its links do (a far trailer's side breaks where
/// its returns thin out), so it bounds the size from below and is not a side
/// seen whole.
pub fn fit_grown(g: &Grown, b: &[f64; 7], prior: &SizePrior) -> Vec<[f64; 7]> {
    if g.pts.len() < MIN_VEHICLE_POINTS {
        return Vec::new();
    }
    fit_vehicle_at(&g.pts, g.heading, b, prior, true)
}

/// [`fit_vehicle`] at the L-shape heading `th`; with `at_least_grid`, each
/// side at least the grid box's (within the prior).
fn fit_vehicle_at(
    pts: &[[f64; 3]],
    th: f64,
    b: &[f64; 7],
    prior: &SizePrior,
    at_least_grid: bool,
) -> Vec<[f64; 7]> {
    let size = |a: usize, e: f64, grid: f64| {
        let s = prior.size(a, e, grid);
        if at_least_grid {
            s.max(grid.clamp(prior.lo(a), prior.hi(a)))
        } else {
            s
        }
    };
    let bottom = b[2] - 0.5 * b[5];
    let dz = height(prior, bottom, pts, b[5]);
    let (a1, b1, a2, b2) = extent(pts, th);
    // (heading, extent along the heading, extent across it)
    let axes = [(th, (a1, b1), (a2, b2)), (th + FRAC_PI_2, (a2, b2), (-b1, -a1))];
    axes.iter()
        .map(|&(heading, (lo_x, hi_x), (lo_y, hi_y))| {
            let dx = size(0, hi_x - lo_x, b[3]);
            let dy = size(1, hi_y - lo_y, b[4]);
            let (u, v) = (place(lo_x, hi_x, dx), place(lo_y, hi_y, dy));
            let (s, c) = heading.sin_cos();
            [
                u * c - v * s,
                u * s + v * c,
                bottom + 0.5 * dz,
                dx,
                dy,
                dz,
                heading.rem_euclid(PI),
            ]
        })
        .collect()
}

/// The fitted box of a thin object (centre and bottom of the grid box `b`
/// stay; the re-centring moves it afterwards): see the module doc.
pub fn fit_thin(pts: &[[f64; 3]], b: &[f64; 7], prior: &SizePrior, kind: Kind) -> [f64; 7] {
    let bottom = b[2] - 0.5 * b[5];
    let (heading, dx, dy, dz) = match kind {
        Kind::Round => {
            // the footprint's shape changes, not its area: the square of the
            // grid box's (the anchor at the scale the density chose: the one
            // size the returns of a thin, round object speak to)
            let side = (b[3] * b[4]).sqrt();
            (b[6], side, side, height(prior, bottom, pts, b[5]))
        }
        _ => {
            // a side of the returns as long as a plausible long side is the
            // long side: the heading's (dx) for cyclists, across it (dy) for
            // barriers, whose anchors are wider than long
            let long = if prior.mean[0] >= prior.mean[1] { 0 } else { 1 };
            let heading = principal_axis(pts)
                .filter(|&(_, extent)| extent >= prior.lo(long))
                .map_or(b[6], |(axis, _)| axis + long as f64 * FRAC_PI_2);
            let (a1, b1, a2, b2) = extent(pts, heading);
            let (ex, ey) = if pts.is_empty() {
                (0.0, 0.0)
            } else {
                (b1 - a1, b2 - a2)
            };
            let grow = |a: usize, e: f64| prior.mean[a].max(e.min(prior.hi(a)));
            let dz = height(prior, bottom, pts, b[5]);
            (heading, grow(0, ex), grow(1, ey), dz)
        }
    };
    // the same height is the same z, to the bit
    let z = if dz == b[5] { b[2] } else { bottom + 0.5 * dz };
    [b[0], b[1], z, dx, dy, dz, heading.rem_euclid(PI)]
}

/// The direction (radians, in [0, pi)) of the largest spread of `pts` in
/// bird's-eye view and their extent along it, or None with fewer than 3.
pub fn principal_axis(pts: &[[f64; 3]]) -> Option<(f64, f64)> {
    if pts.len() < 3 {
        return None;
    }
    let n = pts.len() as f64;
    let (mx, my) = (
        pts.iter().map(|p| p[0]).sum::<f64>() / n,
        pts.iter().map(|p| p[1]).sum::<f64>() / n,
    );
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in pts {
        let (dx, dy) = (p[0] - mx, p[1] - my);
        (sxx, sxy, syy) = (sxx + dx * dx, sxy + dx * dy, syy + dy * dy);
    }
    let axis = (0.5 * (2.0 * sxy).atan2(sxx - syy)).rem_euclid(PI);
    let (a1, b1, _, _) = extent(pts, axis);
    Some((axis, b1 - a1))
}

/// The BEV margin of [`count_inside`] (m): returns on a box's faces count.
pub const COUNT_MARGIN: f64 = 0.1;

/// The test "in the BEV footprint of box `b` grown by `margin` (m)".
pub fn in_footprint(b: &[f64; 7], margin: f64) -> impl Fn(&[f64; 3]) -> bool {
    let (s, c) = b[6].sin_cos();
    let (hx, hy) = (0.5 * b[3] + margin, 0.5 * b[4] + margin);
    let (x, y) = (b[0], b[1]);
    move |p| {
        let (dx, dy) = (p[0] - x, p[1] - y);
        (dx * c + dy * s).abs() <= hx && (-dx * s + dy * c).abs() <= hy
    }
}

/// The test of a point in box `b`: in its footprint grown by `margin` (m)
/// and within its height.
pub fn in_box(b: &[f64; 7], margin: f64) -> impl Fn(&[f64; 3]) -> bool {
    let footprint = in_footprint(b, margin);
    let (cz, hz) = (b[2], 0.5 * b[5]);
    move |p| footprint(p) && (p[2] - cz).abs() <= hz
}

/// How many of `pts` lie in box `b`, its footprint grown by `margin` (m).
pub fn count_inside(pts: &[[f64; 3]], b: &[f64; 7], margin: f64) -> usize {
    let inside = in_box(b, margin);
    pts.iter().filter(|p| inside(p)).count()
}

/// The share of `pts` inside the BEV footprint of `b` grown by [`COUNT_MARGIN`].
pub fn share_inside(pts: &[[f64; 3]], b: &[f64; 7]) -> f64 {
    if pts.is_empty() {
        return 0.0;
    }
    let inside = in_footprint(b, COUNT_MARGIN);
    pts.iter().filter(|p| inside(p)).count() as f64 / pts.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    const CAR: SizePrior = SizePrior {
        mean: [3.9, 1.6, 1.56],
        spread: [0.37, 0.11, 0.17],
    };

    /// Returns on the two sensor-facing sides of a box (an L), 5 cm apart,
    /// at heights 0.3-1.4 m above z = -1.7.
    fn l_shape(b: &[f64; 7]) -> Vec<[f64; 3]> {
        let (s, c) = b[6].sin_cos();
        let mut pts = Vec::new();
        let (hx, hy) = (0.5 * b[3], 0.5 * b[4]);
        // the corner nearest the sensor, in the box frame
        let o = [-b[0] * c - b[1] * s, b[0] * s - b[1] * c];
        let (sx, sy) = (o[0].signum() * hx, o[1].signum() * hy);
        let mut push = |u: f64, v: f64| {
            for k in 0..4 {
                let z = -1.4 + 0.3 * k as f64;
                pts.push([b[0] + u * c - v * s, b[1] + u * s + v * c, z]);
            }
        };
        let nx = (b[3] / 0.05) as usize;
        for i in 0..=nx {
            push(-hx + i as f64 * 0.05, sy);
        }
        let ny = (b[4] / 0.05) as usize;
        for i in 0..=ny {
            push(sx, -hy + i as f64 * 0.05);
        }
        pts
    }

    fn centre_and_heading_err(a: &[f64; 7], b: &[f64; 7]) -> (f64, f64) {
        let d = (a[6] - b[6]).rem_euclid(PI);
        ((a[0] - b[0]).hypot(a[1] - b[1]), d.min(PI - d))
    }

    const TRAILER: SizePrior = SizePrior {
        mean: [12.29, 2.9, 3.87],
        spread: [2.9, 0.27, 0.29],
    };

    #[test]
    fn a_trailer_the_grid_box_lies_across_is_found_whole() {
        // a 15 x 2.9 m trailer broadside at 40 m: its near side is a line of
        // returns 15 m long; the grid's box (mean size) lies across its middle
        let gt = [40.0, 0.0, -0.1, 15.0, 2.9, 3.9, FRAC_PI_2];
        let pts = l_shape(&gt);
        let grid = [40.5, 0.5, -0.1, 11.76, 2.78, 3.7, 0.0];
        let top = TRAILER.hi(2) + 0.3;
        let near = object_cluster(&pts, &grid, top);
        assert!(
            near.len() < pts.len() / 2,
            "the near cluster holds a slice of the side"
        );
        let local: Vec<[f64; 3]> = near.iter().map(|&k| pts[k]).collect();
        let grown = grown_cluster(&pts, &[], &near, &grid, top, &TRAILER)
            .expect("the slice goes on beyond the footprint");
        assert_eq!(grown.pts.len(), pts.len(), "the whole side is one component");
        // the near cluster's fits see 5 m of the side and keep the grid's
        // length; the component's see the whole trailer
        let err = |h: &[f64; 7]| centre_and_heading_err(h, &gt);
        for h in fit_vehicle(&local, &grid, &TRAILER) {
            assert!(h[3].max(h[4]) < 12.0, "{h:?}");
        }
        let whole = fit_grown(&grown, &grid, &TRAILER);
        let best = whole.iter().min_by(|a, b| err(a).0.total_cmp(&err(b).0)).unwrap();
        let (centre, heading) = err(best);
        assert!(centre < 0.1 && heading < 1f64.to_radians(), "{best:?}");
        assert!(
            (best[3] - 15.0).abs() < 0.1 && (best[4] - 2.9).abs() < 0.1,
            "{best:?}"
        );
    }

    #[test]
    fn a_car_beside_a_wall_keeps_its_near_cluster() {
        // the car's L touches a 20 m wall along its far side: one component,
        // too long for a car
        let gt = [15.0, 3.0, -0.9, 4.2, 1.7, 1.5, 0.0];
        let mut pts = l_shape(&gt);
        let wall: Vec<[f64; 3]> = (0..400)
            .flat_map(|i| (0..4).map(move |k| [5.0 + 0.05 * i as f64, 3.9, -1.4 + 0.3 * k as f64]))
            .collect();
        pts.extend(&wall);
        let grid = [15.3, 3.1, -0.9, 3.9, 1.6, 1.56, 0.0];
        let top = CAR.hi(2) + 0.3;
        let near = object_cluster(&pts, &grid, top);
        assert!(
            near.len() > l_shape(&gt).len() && near.len() < pts.len(),
            "the car and some wall"
        );
        assert!(grown_cluster(&pts, &[], &near, &grid, top, &CAR).is_none());
        // the wall is too long for a car, not for a 22 m prior
        let long = SizePrior {
            mean: [22.0, 2.9, 3.9],
            spread: [1.0, 0.3, 0.3],
        };
        assert!(grown_cluster(&pts, &[], &near, &grid, top, &long).is_some());
    }

    #[test]
    fn a_cluster_inside_its_footprint_is_not_grown() {
        let gt = [12.0, 4.0, -0.9, 4.4, 1.75, 1.6, 0.5];
        let pts = l_shape(&gt);
        let grid = [12.1, 4.1, -0.92, 3.9, 1.6, 1.56, 0.5];
        let top = CAR.hi(2) + 0.3;
        let near = object_cluster(&pts, &grid, top);
        assert_eq!(near.len(), pts.len());
        assert!(grown_cluster(&pts, &[], &near, &grid, top, &CAR).is_none());
    }

    #[test]
    fn a_grown_clusters_extent_bounds_the_sides_from_below() {
        // 7 m of a far trailer's side: a plausible full side by the prior
        // (at least lo = 6.49 m), but a component's end is where its links
        // break, so the grid's 11.76 m stands
        let pts: Vec<[f64; 3]> = (0..140)
            .flat_map(|i| (0..3).map(move |k| [30.0 + 0.05 * i as f64, 20.0, -1.0 + 0.5 * k as f64]))
            .collect();
        let grid = [33.0, 21.5, -0.1, 11.76, 2.78, 3.7, 0.0];
        let seen = fit_vehicle(&pts, &grid, &TRAILER);
        let grown = Grown {
            heading: closeness_heading(&pts),
            pts,
        };
        let bounded = fit_grown(&grown, &grid, &TRAILER);
        let along = |hs: &[[f64; 7]]| hs.iter().find(|h| h[6].min(PI - h[6]) < 0.1).copied().unwrap();
        assert!((along(&seen)[3] - 7.0).abs() < 0.1, "{:?}", along(&seen));
        assert!((along(&bounded)[3] - 11.76).abs() < 1e-9, "{:?}", along(&bounded));
        // its sensor-facing end on the returns, extending away
        assert!(
            (along(&bounded)[0] - (30.0 + 0.5 * 11.76)).abs() < 0.1,
            "{:?}",
            along(&bounded)
        );
    }

    #[test]
    fn an_l_shaped_car_gets_its_heading_size_and_centre() {
        let gt = [12.0, 4.0, -0.9, 4.4, 1.75, 1.6, 0.5];
        let pts = l_shape(&gt);
        // the grid's box: mean size, 0.5 m off, 12 degrees off
        let grid = [12.4, 4.3, -0.92, 3.9, 1.6, 1.56, 0.5 + 0.21];
        let hyps = fit_vehicle(&pts, &grid, &CAR);
        assert_eq!(hyps.len(), 2);
        // the hypothesis with the length along the long visible side is the truth
        let best = hyps
            .iter()
            .min_by(|a, b| {
                let (ea, _) = centre_and_heading_err(a, &gt);
                let (eb, _) = centre_and_heading_err(b, &gt);
                ea.total_cmp(&eb)
            })
            .unwrap();
        let (centre, heading) = centre_and_heading_err(best, &gt);
        assert!(centre < 0.05, "{best:?}");
        assert!(heading < 1.5f64.to_radians(), "{best:?}");
        assert!(
            (best[3] - 4.4).abs() < 0.06 && (best[4] - 1.75).abs() < 0.06,
            "{best:?}"
        );
    }

    #[test]
    fn a_car_seen_end_on_keeps_the_prior_length_and_extends_away() {
        // only the rear face of a 4.2 x 1.7 m car at x = 15 is seen, straight ahead
        let pts: Vec<[f64; 3]> = (0..35)
            .flat_map(|i| (0..3).map(move |k| [12.9, -0.85 + 0.05 * i as f64, -1.3 + 0.3 * k as f64]))
            .collect();
        let grid = [14.8, 0.2, -0.92, 3.9, 1.6, 1.56, 0.0];
        let hyps = fit_vehicle(&pts, &grid, &CAR);
        let along_x = hyps
            .iter()
            .find(|h| h[6].sin().abs() < 0.1)
            .expect("a hypothesis along x");
        // length unseen: the prior's mean, placed behind the face
        assert!((along_x[3] - 3.9).abs() < 1e-9);
        assert!((along_x[0] - (12.9 + 1.95)).abs() < 1e-6, "{:?}", along_x);
        assert!((along_x[4] - 1.7).abs() < 1e-6);
        assert!(along_x[1].abs() < 1e-6);
    }

    /// A sparse car 25-35 m away as a 32-beam LiDAR sees it: two scan lines,
    /// 6 returns on the long side and 3 on the rear, both faces bowed (10 cm
    /// at the long side's ends, 20 cm at the rear's), 2 cm range noise.
    fn curved_sparse_l(seed: u64) -> (Vec<[f64; 3]>, f64) {
        let mut state = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let mut unif = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let mut normal = move || (-2.0 * unif().ln()).sqrt() * (2.0 * PI * unif()).cos();
        let (l, w, bulge, noise) = (4.4, 1.75, 0.1, 0.02); // noise: sd (m)
        let yaw = PI * normal().abs().min(3.0) / 3.0;
        let (cx, cy) = (30.0 + 1.5 * normal(), 3.0 * normal());
        let (s, c) = f64::sin_cos(yaw);
        let (sx, sy) = ((-cx * c - cy * s).signum(), (cx * s - cy * c).signum());
        let mut pts = Vec::new();
        for z in [-1.2, -0.8] {
            let sd = noise;
            let mut push = |u: f64, v: f64, noise: &mut dyn FnMut() -> f64| {
                let (u, v) = (u + sd * noise(), v + sd * noise());
                pts.push([cx + u * c - v * s, cy + u * s + v * c, z]);
            };
            for i in 0..6 {
                let t = -0.5 * l + 0.2 + i as f64 * (l - 0.4) / 5.0;
                push(t, sy * (0.5 * w - bulge * (2.0 * t / l).powi(2)), &mut normal);
            }
            for i in 0..3 {
                let t = -0.5 * w + 0.15 + i as f64 * (w - 0.3) / 2.0;
                push(
                    sx * (0.5 * l - 2.0 * bulge * (2.0 * t / w).powi(2)),
                    t,
                    &mut normal,
                );
            }
        }
        (pts, yaw)
    }

    #[test]
    fn a_sparse_curved_car_gets_its_heading_despite_range_noise() {
        // with the paper's 1 cm floor the returns at the rectangle's extremes
        // decide; a quarter of such cars came out more than 3 degrees off
        let n = 100;
        let within = (0..n)
            .filter(|&seed| {
                let (pts, yaw) = curved_sparse_l(seed);
                let d = (closeness_heading(&pts) - yaw).rem_euclid(FRAC_PI_2);
                d.min(FRAC_PI_2 - d) < 3f64.to_radians()
            })
            .count();
        assert!(within >= 90, "{within} of {n} within 3 degrees");
    }

    #[test]
    fn a_sparse_far_car_is_left_to_the_grid() {
        let pts = vec![[40.0, 1.0, -1.0]; MIN_VEHICLE_POINTS - 1];
        assert!(fit_vehicle(&pts, &[40.5, 1.0, -0.9, 3.9, 1.6, 1.56, 0.0], &CAR).is_empty());
    }

    #[test]
    fn a_pedestrian_gets_the_square_hedge_and_a_cyclist_its_axis() {
        let ped = SizePrior {
            mean: [0.8, 0.6, 1.73],
            spread: [0.19, 0.19, 0.12],
        };
        assert_eq!(Kind::of(ped.mean, 0.4), Kind::Round);
        let pts: Vec<[f64; 3]> = (0..20)
            .map(|k| [10.0, 0.01 * k as f64, -1.5 + 0.07 * k as f64])
            .collect();
        // the grid's box: the anchor at scale 1.1, heading 1.0; its height is
        // above the returns' (0.33 m above the bottom to 1.66 m)
        let grid = [10.2, 0.1, -0.9, 0.88, 0.66, 1.9, 1.0];
        let b = fit_thin(&pts, &grid, &ped, Kind::Round);
        // a square of the grid box's area; centre, bottom, height and heading stay
        assert!(
            (b[3] - (0.88f64 * 0.66).sqrt()).abs() < 1e-9 && b[3] == b[4],
            "{b:?}"
        );
        assert_eq!([b[0], b[1], b[2], b[5]], [grid[0], grid[1], grid[2], grid[5]]);
        // a taller grid box is cut to the prior's tallest (mean + 2 spreads)
        let tall = fit_thin(&pts, &[10.2, 0.1, -0.9, 0.96, 0.72, 2.07, 1.0], &ped, Kind::Round);
        assert!((tall[5] - ped.hi(2)).abs() < 1e-12, "{tall:?}");
        // the hedge: its BEV IoU with a 0.9 x 0.56 m person stays close to its mean
        // at any heading, where the anchor-shaped box drops when turned by 90 degrees
        use crate::iou::{Footprint, bev_iou_pair};
        let iou = |a: &[f64; 7], h: f64| {
            bev_iou_pair(
                &Footprint::new(a),
                &Footprint::new(&[b[0], b[1], b[2], 0.9, 0.56, 1.7, h]),
            )
        };
        let hedge: Vec<f64> = (0..10).map(|k| iou(&b, 0.157 * k as f64)).collect();
        let rect: Vec<f64> = (0..10)
            .map(|k| iou(&[b[0], b[1], b[2], 0.8, 0.6, 1.7, 0.0], 0.157 * k as f64))
            .collect();
        let spread =
            |v: &[f64]| v.iter().cloned().fold(0.0, f64::max) - v.iter().cloned().fold(1.0, f64::min);
        assert!(
            spread(&hedge) < 0.05 && spread(&rect) > 0.25,
            "{hedge:?} {rect:?}"
        );
        let cyc = SizePrior {
            mean: [1.76, 0.6, 1.73],
            spread: [0.13, 0.1, 0.05],
        };
        assert_eq!(Kind::of(cyc.mean, 0.4), Kind::Elongated);
        // returns along a bicycle seen from the side, heading 0.3 rad
        let (s, c) = 0.3f64.sin_cos();
        let side: Vec<[f64; 3]> = (0..30)
            .map(|k| {
                let t = -0.8 + 0.055 * k as f64;
                [8.0 + t * c, 2.0 + t * s, -1.2 + 0.02 * k as f64]
            })
            .collect();
        let b = fit_thin(
            &side,
            &[8.0, 2.0, -0.9, 1.76, 0.6, 1.73, 1.2],
            &cyc,
            Kind::Elongated,
        );
        assert!((b[6] - 0.3).abs() < 1e-6, "{b:?}");
        assert_eq!((b[3], b[4]), (1.76, 0.6));
        // seen from behind (a short strip across): the grid's heading stays
        let strip: Vec<[f64; 3]> = (0..10).map(|k| [8.0, 2.0 + 0.02 * k as f64, -1.2]).collect();
        let b = fit_thin(
            &strip,
            &[8.0, 2.0, -0.9, 1.76, 0.6, 1.73, 1.2],
            &cyc,
            Kind::Elongated,
        );
        assert_eq!(b[6], 1.2);
    }

    #[test]
    fn sizes_stay_within_the_prior() {
        for e in [0.0, 1.0, 3.2, 3.9, 4.5, 9.0] {
            let s = CAR.size(0, e, 3.9);
            assert!(s >= CAR.lo(0) && s <= CAR.hi(0), "{e} -> {s}");
        }
        // a short (partly seen) side takes the fallback, within the prior
        assert_eq!(CAR.size(0, 1.0, 3.9), 3.9);
        assert_eq!(CAR.size(0, 1.0, 4.3), 4.3);
        assert_eq!(CAR.size(0, 1.0, 9.0), CAR.hi(0));
        assert_eq!(CAR.size(0, 4.2, 3.9), 4.2);
        assert_eq!(CAR.size(0, 9.0, 3.9), CAR.hi(0));
    }
}

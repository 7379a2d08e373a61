//! The box's bottom and height from the 2D box's edges: where the ground under
//! an object is poorly seen, the image says how high the object stands.
//!
//! The grid puts every box on the local ground (`ground`), read off the lowest
//! returns around it. Under sparse beams (a 32-beam sweep past 30 m: its ground
//! rings are 5-20 m apart) the cells around a parked car hold the car, the
//! estimate falls back to the sweep's plane, and a road that is not one plane
//! leaves the box 0.3-1 m too low or too high. The pinhole camera measures the
//! same height another way: the 2D box's bottom edge is the row where the
//! object meets the ground (its nearest bottom corner, for a box drawn around
//! the whole object), so the box's height is the one at which its projection's
//! bottom edge lies on that row. One pixel of that edge is `depth / f` metres,
//! and an edge drawn to a few percent of the box's height is a few centimetres
//! of height at any range (the box's pixel height shrinks as `f / depth` too).
//!
//! The two measurements are combined by their variances (the inverse-variance
//! mean of two independent Gaussian estimates): the ground's by
//! `Params::ground_sigma`, the edge's from `Params::height_noise` (the relative
//! noise of a 2D box's height, the oracle's height term's) spread over its two
//! edges, `height_noise / sqrt(2)` of the box's pixel height per edge, turned
//! into metres at the box's depth.
//!
//! The top edge then sets the height the same way, the box's bottom kept: the
//! height at which the projection's top edge meets the 2D box's, weighed
//! against the class's height prior (its mean, one sd its spread) and kept
//! within its plausible heights (`fit::SizePrior`). A 2D box cut by the
//! image's bottom (top) border keeps its bottom (its height): that edge is
//! the image's, not the object's.

use super::fit::SizePrior;
use super::params::Params;
use super::search::Camera;
use crate::Proj;
use crate::project::{Projection, rect_of_corners};

/// How far (m) the edge may move a box up or down: more is not a ground the
/// grid misread but a box at the wrong depth or a 2D box that is not the
/// object's (an occluder's bottom edge).
pub const SEARCH: f64 = 2.0;

/// The value `x` in `[lo, hi]` at which the falling image row `row_of(x)`
/// equals `row`: bisection. None where `row` lies outside the rows at `lo` and
/// `hi`, or where the box leaves the image on the way (`row_of` None).
fn solve(row_of: impl Fn(f64) -> Option<f64>, lo: f64, hi: f64, row: f64) -> Option<f64> {
    let (mut lo, mut hi) = (lo, hi);
    if row_of(lo)? < row || row_of(hi)? > row {
        return None;
    }
    // 20 halvings of at most 4 m: 4 micrometres
    for _ in 0..20 {
        let mid = 0.5 * (lo + hi);
        if row_of(mid)? > row {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(0.5 * (lo + hi))
}

/// The rectangle of box `b` in the camera `p` (`width x height` image).
fn rect(b: &[f64; 7], p: &Proj, width: f64, height: f64, mode: Projection) -> Option<[f64; 4]> {
    rect_of_corners(&crate::boxes::corners(b), p, width, height, mode)
}

/// The centre height at which box `b`, moved vertically, projects with its
/// rectangle's bottom edge on image row `row` (the rectangle's `y2` falls as
/// the box rises, the box in front of the camera). None where no height
/// within [`SEARCH`] of `b`'s puts it there, or where the box leaves the image
/// on the way.
pub fn z_at_row(b: &[f64; 7], p: &Proj, width: f64, height: f64, mode: Projection, row: f64) -> Option<f64> {
    let y2 = |z: f64| {
        let mut m = *b;
        m[2] = z;
        rect(&m, p, width, height, mode).map(|r| r[3])
    };
    solve(y2, b[2] - SEARCH, b[2] + SEARCH, row)
}

/// The height (m) at which box `b`, grown or shrunk from its bottom, projects
/// with its rectangle's top edge on image row `row` (`y1` falls as the box
/// grows). None where no height within [`SEARCH`] of `b`'s (and above 0.1 m)
/// puts it there.
pub fn h_at_row(b: &[f64; 7], p: &Proj, width: f64, height: f64, mode: Projection, row: f64) -> Option<f64> {
    let bottom = b[2] - 0.5 * b[5];
    let y1 = |h: f64| {
        let mut m = *b;
        m[2] = bottom + 0.5 * h;
        m[5] = h;
        rect(&m, p, width, height, mode).map(|r| r[1])
    };
    solve(y1, (b[5] - SEARCH).max(0.1), b[5] + SEARCH, row)
}

/// Box `b` (on the ground, one sd `Params::ground_sigma` m) raised or lowered
/// toward the height where its projection in camera `cam` has its bottom edge on
/// the 2D box `rect`'s (one sd `height_noise / sqrt(2)` of the rectangle's pixel
/// height, in metres at the box), by the inverse-variance weights of the two.
/// None when the edge gives no height (`z_at_row`), the rectangle has no
/// height or `ground_sigma` is 0.
pub fn on_the_bottom_edge(b: &[f64; 7], rect: [f64; 4], cam: &Camera, prm: &Params) -> Option<[f64; 7]> {
    let px = rect[3] - rect[1];
    if !(px > 0.0 && prm.ground_sigma > 0.0) {
        return None;
    }
    let at = |row: f64| z_at_row(b, &cam.p, cam.width, cam.height, prm.projection(), row);
    let z_edge = at(rect[3])?;
    // one sd of the edge in metres: the height that moves the edge by one sd of pixels
    let edge_px = prm.height_noise * px / std::f64::consts::SQRT_2;
    let edge_sigma = if edge_px > 0.0 {
        (at(rect[3] + edge_px).or_else(|| at(rect[3] - edge_px))? - z_edge).abs()
    } else {
        0.0
    };
    let (vg, ve) = (prm.ground_sigma.powi(2), edge_sigma.powi(2));
    let mut out = *b;
    out[2] = b[2] + vg / (vg + ve) * (z_edge - b[2]);
    Some(out)
}

/// Box `b` (its bottom kept) grown or shrunk toward the height at which its
/// projection in camera `cam` has its top edge on the 2D box `rect`'s, weighed
/// against the class's height `prior` (its mean, one sd its spread) by the
/// inverse variances as the bottom is, and kept within the prior's plausible
/// heights. None when the edge gives no height (`h_at_row`), the rectangle has
/// no height or the prior no spread.
pub fn on_the_top_edge(
    b: &[f64; 7],
    rect: [f64; 4],
    cam: &Camera,
    prm: &Params,
    prior: &SizePrior,
) -> Option<[f64; 7]> {
    let px = rect[3] - rect[1];
    if !(px > 0.0 && prior.spread[2] > 0.0) {
        return None;
    }
    let at = |row: f64| h_at_row(b, &cam.p, cam.width, cam.height, prm.projection(), row);
    let h_edge = at(rect[1])?;
    let edge_px = prm.height_noise * px / std::f64::consts::SQRT_2;
    let edge_sigma = if edge_px > 0.0 {
        (at(rect[1] - edge_px).or_else(|| at(rect[1] + edge_px))? - h_edge).abs()
    } else {
        0.0
    };
    let (vp, ve) = (prior.spread[2].powi(2), edge_sigma.powi(2));
    let h = (prior.mean[2] + vp / (vp + ve) * (h_edge - prior.mean[2])).clamp(prior.lo(2), prior.hi(2));
    let mut out = *b;
    out[2] = b[2] - 0.5 * b[5] + 0.5 * h;
    out[5] = h;
    Some(out)
}

/// Box `b` with its bottom from the 2D box's bottom edge (`on_the_bottom_edge`)
/// and then its height from the top edge (`on_the_top_edge`), each unless the
/// image's border `cut` that edge (`[left, top, right, bottom]`). None when
/// neither edge moved it, and with `Params::ground_sigma` 0 (the step off: the
/// ground and the grid's height stand).
pub fn on_the_edges(
    b: &[f64; 7],
    rect: [f64; 4],
    cut: [bool; 4],
    cam: &Camera,
    prm: &Params,
    prior: &SizePrior,
) -> Option<[f64; 7]> {
    if prm.ground_sigma <= 0.0 {
        return None;
    }
    let bottom = (!cut[3]).then(|| on_the_bottom_edge(b, rect, cam, prm)).flatten();
    let base = bottom.unwrap_or(*b);
    let top = (!cut[1])
        .then(|| on_the_top_edge(&base, rect, cam, prm, prior))
        .flatten();
    top.or(bottom)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera 1.7 m above the LiDAR frame's z = 0, looking along +x (f = 700).
    fn cam() -> Proj {
        // u = 600 - 700 y / x, v = 200 - 700 (z - 1.7) / x
        Proj::new(600., -700., 0., 0., 200., 0., -700., 1190., 1., 0., 0., 0.)
    }

    fn camera() -> Camera {
        Camera {
            p: cam(),
            width: 1200.0,
            height: 400.0,
        }
    }

    fn prm(ground_sigma: f64, height_noise: f64) -> Params {
        Params {
            ground_sigma,
            height_noise,
            projection: crate::seek::ProjectionMode::Clip,
            near_plane: 0.1,
            ..Params::default()
        }
    }

    fn rect_of(b: &[f64; 7]) -> [f64; 4] {
        rect_of_corners(
            &crate::boxes::corners(b),
            &cam(),
            1200.0,
            400.0,
            Projection::Clip { near: 0.1 },
        )
        .unwrap()
    }

    const CLIP: Projection = Projection::Clip { near: 0.1 };

    #[test]
    fn the_edge_finds_the_height_of_a_box_on_its_row() {
        // a car standing on z = 0 at 20, 40 and 60 m; the grid put it 0.5 m too low or too high
        for x in [20.0, 40.0, 60.0] {
            let truth = [x, 1.0, 0.75, 4.0, 1.8, 1.5, 0.3];
            let r = rect_of(&truth);
            for dz in [-0.5, 0.5] {
                let mut b = truth;
                b[2] += dz;
                let z = z_at_row(&b, &cam(), 1200.0, 400.0, CLIP, r[3]).unwrap();
                assert!((z - 0.75).abs() < 1e-3, "x {x} dz {dz}: {z}");
            }
        }
    }

    #[test]
    fn the_weights_follow_the_variances() {
        let truth = [30.0, 0.0, 0.75, 4.0, 1.8, 1.5, 0.0];
        let r = rect_of(&truth);
        let mut b = truth;
        b[2] -= 0.4;
        // an exact edge (no noise) or a ground no better than a guess: the edge's height
        let exact = on_the_bottom_edge(&b, r, &camera(), &prm(0.2, 0.0)).unwrap();
        assert!((exact[2] - 0.75).abs() < 1e-3);
        // equal variances: half way
        let px = r[3] - r[1];
        let z1 = z_at_row(
            &truth,
            &cam(),
            1200.0,
            400.0,
            CLIP,
            r[3] + 0.05 * px / 2f64.sqrt(),
        )
        .unwrap();
        let edge_sigma = (z1 - 0.75).abs();
        let half = on_the_bottom_edge(&b, r, &camera(), &prm(edge_sigma, 0.05)).unwrap();
        assert!((half[2] - (0.75 - 0.2)).abs() < 0.01, "{}", half[2]);
        // a precise ground barely moves
        let kept = on_the_bottom_edge(&b, r, &camera(), &prm(0.01, 0.05)).unwrap();
        assert!((kept[2] - b[2]).abs() < 0.05);
        // only z moves
        for k in [0, 1, 3, 4, 5, 6] {
            assert_eq!(half[k], b[k]);
        }
    }

    #[test]
    fn a_row_out_of_reach_gives_no_height() {
        let b = [20.0, 0.0, 0.75, 4.0, 1.8, 1.5, 0.0];
        // a row that needs the box 3.4 m below its ground, or 4.3 m above it
        for row in [399.0, 100.0] {
            assert_eq!(z_at_row(&b, &cam(), 1200.0, 400.0, CLIP, row), None, "row {row}");
        }
        // a box behind the camera
        let behind = [-20.0, 0.0, 0.75, 4.0, 1.8, 1.5, 0.0];
        assert_eq!(z_at_row(&behind, &cam(), 1200.0, 400.0, CLIP, 300.0), None);
        assert_eq!(
            on_the_bottom_edge(&b, [0.0, 5.0, 10.0, 5.0], &camera(), &prm(0.2, 0.05)),
            None
        );
    }

    #[test]
    fn the_top_edge_gives_the_height_within_the_prior() {
        // a 1.85 m person at 15 m on z = 0; the grid gave the prior's 1.73 m
        let truth = [15.0, 1.0, 0.925, 0.6, 0.6, 1.85, 0.0];
        let r = rect_of(&truth);
        let mut b = truth;
        b[5] = 1.73;
        b[2] = 0.5 * 1.73;
        assert!((h_at_row(&b, &cam(), 1200.0, 400.0, CLIP, r[1]).unwrap() - 1.85).abs() < 1e-3);
        let prior = SizePrior {
            mean: [0.8, 0.6, 1.73],
            spread: [0.2, 0.1, 0.1],
        };
        // an exact edge: its height, the bottom kept
        let exact = on_the_top_edge(&b, r, &camera(), &prm(0.2, 0.0), &prior).unwrap();
        assert!((exact[5] - 1.85).abs() < 1e-3 && (exact[2] - 0.5 * exact[5]).abs() < 1e-9);
        // a noisy edge: between the prior's mean and the edge's height
        let noisy = on_the_top_edge(&b, r, &camera(), &prm(0.2, 0.2), &prior).unwrap();
        assert!(noisy[5] > 1.73 && noisy[5] < 1.85, "{}", noisy[5]);
        // an edge that says 2.6 m is held at the prior's tallest (mean + 2 sd)
        let tall = [15.0, 1.0, 1.3, 0.6, 0.6, 2.6, 0.0];
        let capped = on_the_top_edge(&b, rect_of(&tall), &camera(), &prm(0.2, 0.0), &prior).unwrap();
        assert!((capped[5] - prior.hi(2)).abs() < 1e-9);
        // no spread, no weighing: None
        let rigid = SizePrior {
            spread: [0.0; 3],
            ..prior
        };
        assert_eq!(on_the_top_edge(&b, r, &camera(), &prm(0.2, 0.0), &rigid), None);
    }

    #[test]
    fn an_edge_on_the_image_border_is_not_the_objects() {
        let truth = [15.0, 1.0, 0.925, 0.6, 0.6, 1.85, 0.0];
        let r = rect_of(&truth);
        let mut b = truth;
        b[2] -= 0.3; // the grid's ground 0.3 m low
        b[5] = 1.73;
        let prior = SizePrior {
            mean: [0.8, 0.6, 1.73],
            spread: [0.2, 0.1, 0.1],
        };
        let p = prm(0.2, 0.0);
        let both = on_the_edges(&b, r, [false; 4], &camera(), &p, &prior).unwrap();
        assert!((both[2] - truth[2]).abs() < 1e-3 && (both[5] - truth[5]).abs() < 1e-3);
        // the bottom cut by the border: the ground's bottom stays, the height is the top edge's
        let cut_bottom = on_the_edges(&b, r, [false, false, false, true], &camera(), &p, &prior).unwrap();
        assert!((cut_bottom[2] - 0.5 * cut_bottom[5] - (b[2] - 0.5 * b[5])).abs() < 1e-9);
        // the top cut too: nothing to go by
        assert_eq!(
            on_the_edges(&b, r, [false, true, false, true], &camera(), &p, &prior),
            None
        );
        // the step off
        assert_eq!(
            on_the_edges(&b, r, [false; 4], &camera(), &prm(0.0, 0.0), &prior),
            None
        );
    }
}

//! Re-centring a thin box on its returns (`Params::recenter`).
//!
//! The grid places a pedestrian or a cyclist only to its step: along the ray
//! by the depth step and the front-corner rule, across it by the frustum's
//! centre line. On a 0.6 m wide footprint an error of 0.15 m either way is
//! already below 3D IoU 0.5, and the density term cannot tell such positions
//! apart (a thin object's few returns fit in many of them). The returns
//! themselves can: LiDAR sees the object's near surface, so across the ray the
//! box centre is the mean of its returns, and along the ray it lies a little
//! behind their median.
//!
//! Measured at the ground-truth boxes (returns inside the box, more than
//! 0.15 m above its bottom), the box centre lies beyond the returns' median
//! range by 0.10 m (pedestrians) and 0.08-0.10 m (cyclists) on the synthetic
//! KITTI frames, spread 0.03-0.06 m, and across the ray within 0.04 m (sd) of
//! their mean. On the 16 shared real frames the pedestrians' offset is
//! 0.04 m. [`DEPTH_OFFSET`] is 0.07 m, between the two, so this one constant
//! was not chosen on synthetic frames alone (docs/seeker-fidelity.md gives the
//! recall at 0.04, 0.07 and 0.10 m).
//!
//! A box (of any class) that holds (almost) none of the returns may stand at
//! the wrong depth altogether: its projection fixes only the ratio of its
//! size to its depth. [`to_the_band`] moves it to the nearest surface that
//! ratio allows (on in `fixed` with the fitting stage, before the
//! re-centring).
//!
//! Only shapes that the free-space re-ranking has nothing to say about (no
//! core, `freespace::core_half`) are re-centred: a car's returns form an L on
//! two faces, and their mean is no estimate of its centre.

/// Returns this far (m) outside the box footprint still count as the object's.
pub const MARGIN: f64 = 0.2;
/// The box centre lies this far (m) beyond the returns' median range.
pub const DEPTH_OFFSET: f64 = 0.07;
/// Returns less than this (m) above the box bottom are left out (road, feet).
pub const CLEARANCE: f64 = 0.15;
/// Re-centring rounds: the second one sees the returns of the moved box.
pub const ROUNDS: usize = 2;
/// Fewer returns than this leave the box where it is.
pub const MIN_POINTS: usize = 3;
/// The move is clamped to this fraction of the footprint's narrower side: the
/// grid's step error that it corrects is smaller, and a longer move follows
/// the returns of something else (a neighbour, or the stray returns around a
/// far object that has only a handful of its own).
pub const MAX_MOVE: f64 = 0.5;

/// Box `b` (x, y, z, l, w, h, yaw; LiDAR frame, sensor at the origin)
/// re-centred on `points` (the object's returns, LiDAR frame): across the ray
/// to the returns' mean, along it to their median range plus
/// [`DEPTH_OFFSET`], the move clamped to [`MAX_MOVE`] of the narrower side.
/// Size, height and heading stay. Returns None when no round
/// had [`MIN_POINTS`] returns in the box (grown by [`MARGIN`]) or the box sits
/// on the sensor.
pub fn recenter(points: &[[f64; 3]], b: &[f64; 7]) -> Option<[f64; 7]> {
    let mut out = *b;
    let mut moved = false;
    for _ in 0..ROUNDS {
        let r = out[0].hypot(out[1]);
        if r < 1e-6 {
            break;
        }
        let holds = held_by(out);
        let inside: Vec<&[f64; 3]> = points.iter().filter(|p| holds(p)).collect();
        if inside.len() < MIN_POINTS {
            break;
        }
        [out[0], out[1]] = centre_on(&inside, [out[0] / r, out[1] / r]);
        moved = true;
    }
    let (dx, dy) = (out[0] - b[0], out[1] - b[1]);
    let (dist, cap) = (dx.hypot(dy), MAX_MOVE * b[3].min(b[4]));
    if dist > cap {
        out[0] = b[0] + dx * cap / dist;
        out[1] = b[1] + dy * cap / dist;
    }
    moved.then_some(out)
}

/// Returns this far apart in camera depth (m) are separate surfaces.
pub const SURFACE_GAP: f64 = 0.5;

/// A box `b` that holds fewer than [`MIN_POINTS`] of the frustum's object
/// returns `points` (LiDAR xyz; `depth_of` gives their camera depth), moved
/// to the nearest of them that its projection allows. A box `k` times larger `k` times
/// farther projects onto the same 2D box, so the projection fixes only the
/// ratio of size and depth, and the grid's scales let the depth range over
/// `depth * k_range` (`depth`: the box centre's camera depth; `k_range`: the
/// factors that keep the scale within the grid's). The object is seen (its
/// detector boxed it) and LiDAR sees its near surface: the nearest surface
/// in that band, returns within [`SURFACE_GAP`] of each other, is it. The
/// box is scaled by that surface's depth over `depth` (its bottom stays)
/// and centred on it as [`recenter`] centres, whatever the move: for a
/// vehicle too, whose few returns in the band come from across its visible
/// depth (their median near its centre; docs/seeker-fidelity.md). None when
/// the box holds enough returns, no return lies in the band, or the box
/// sits on the sensor.
pub fn to_the_band(
    points: &[[f64; 3]],
    depth_of: impl Fn(&[f64; 3]) -> f64,
    b: &[f64; 7],
    depth: f64,
    k_range: (f64, f64),
) -> Option<[f64; 7]> {
    let bottom = b[2] - 0.5 * b[5];
    let holds = held_by(*b);
    let held = points.iter().filter(|p| holds(p)).take(MIN_POINTS).count();
    if held >= MIN_POINTS || depth <= 0.0 {
        return None;
    }
    let (lo, hi) = (depth * k_range.0, depth * k_range.1);
    let tallest = bottom + b[5] * k_range.1.max(1.0);
    let mut band: Vec<([f64; 3], f64)> = points
        .iter()
        .filter(|p| p[2] >= bottom + CLEARANCE && p[2] <= tallest)
        .map(|p| (*p, depth_of(p)))
        .filter(|(_, d)| (lo..=hi).contains(d))
        .collect();
    band.sort_by(|a, b| a.1.total_cmp(&b.1));
    band.first()?;
    let mut end = 1;
    while end < band.len() && band[end].1 - band[end - 1].1 <= SURFACE_GAP {
        end += 1;
    }
    let surface = &band[..end];
    let mut depths: Vec<f64> = surface.iter().map(|(_, d)| *d).collect();
    let at = median(&mut depths);
    // a surface within the box's own depth span is the returns it holds (or
    // grazes): the box is at its depth already, and 1-2 returns are no
    // better a centre than the grid's (the reason for `MIN_POINTS`)
    if (at - depth).abs() <= 0.5 * b[3].max(b[4]) + MARGIN {
        return None;
    }
    let k = (at / depth).clamp(k_range.0, k_range.1);
    let mut out = *b;
    for a in 3..6 {
        out[a] = b[a] * k;
    }
    out[2] = bottom + 0.5 * out[5];
    // centred on the surface's returns as `recenter` centres, along the ray from
    // the sensor to their mean
    let n = surface.len() as f64;
    let (mx, my) = surface
        .iter()
        .fold((0.0, 0.0), |(x, y), (p, _)| (x + p[0] / n, y + p[1] / n));
    let r = mx.hypot(my);
    if r < 1e-6 {
        return None;
    }
    let pts: Vec<&[f64; 3]> = surface.iter().map(|(p, _)| p).collect();
    [out[0], out[1]] = centre_on(&pts, [mx / r, my / r]);
    Some(out)
}

/// The test of a return held by box `b`: in its footprint grown by [`MARGIN`],
/// from [`CLEARANCE`] above its bottom to its top.
fn held_by(b: [f64; 7]) -> impl Fn(&[f64; 3]) -> bool {
    let (bottom, top) = (b[2] - 0.5 * b[5] + CLEARANCE, b[2] + 0.5 * b[5]);
    let (s, c) = b[6].sin_cos();
    let (hx, hy) = (0.5 * b[3] + MARGIN, 0.5 * b[4] + MARGIN);
    let (x, y) = (b[0], b[1]);
    move |p| {
        let (dx, dy) = (p[0] - x, p[1] - y);
        (dx * c + dy * s).abs() <= hx && (-dx * s + dy * c).abs() <= hy && p[2] >= bottom && p[2] <= top
    }
}

/// The centre (x, y) on returns `pts` seen along the unit ray `u` from the
/// sensor: across the ray their mean, along it their median range plus
/// [`DEPTH_OFFSET`].
fn centre_on(pts: &[&[f64; 3]], u: [f64; 2]) -> [f64; 2] {
    let mut radial: Vec<f64> = pts.iter().map(|p| p[0] * u[0] + p[1] * u[1]).collect();
    let along = median(&mut radial) + DEPTH_OFFSET;
    let across = pts.iter().map(|p| -p[0] * u[1] + p[1] * u[0]).sum::<f64>() / pts.len() as f64;
    [along * u[0] - across * u[1], along * u[1] + across * u[0]]
}

/// numpy's median (the mean of the two middle values for an even count) of a
/// non-empty slice, which it reorders.
fn median(v: &mut [f64]) -> f64 {
    let n = v.len();
    let (lo, mid, _) = v.select_nth_unstable_by(n / 2, f64::total_cmp);
    let m = *mid;
    if n % 2 == 1 {
        m
    } else {
        let below = lo.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (below + m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pedestrian-like surface: returns on an arc 0.3 m wide, at range `r`
    /// along direction `phi`, 0.2-1.6 m above z = -1.7 (the box bottom).
    fn body(r: f64, phi: f64) -> Vec<[f64; 3]> {
        let (s, c) = phi.sin_cos();
        let mut pts = Vec::new();
        for i in 0..7 {
            let t = -0.15 + 0.05 * i as f64; // across the ray
            let depth = r + 2.0 * t * t; // the near surface curves away
            for k in 0..8 {
                let z = -1.5 + 0.2 * k as f64;
                pts.push([depth * c - t * s, depth * s + t * c, z]);
            }
        }
        pts
    }

    #[test]
    fn moves_a_misplaced_box_onto_its_returns() {
        let (r, phi) = (15.0, 0.4f64);
        let pts = body(r, phi);
        let (s, c) = phi.sin_cos();
        // the grid's box: 0.15 m short and 0.12 m to the side
        let (along, across) = (r - 0.15 + 0.3, 0.12);
        let b = [
            along * c - across * s,
            along * s + across * c,
            -0.85,
            0.8,
            0.6,
            1.7,
            0.3,
        ];
        let out = recenter(&pts, &b).expect("enough returns");
        let mut rad: Vec<f64> = pts.iter().map(|p| p[0] * c + p[1] * s).collect();
        let want = median(&mut rad) + DEPTH_OFFSET;
        let got_along = out[0] * c + out[1] * s;
        let got_across = -out[0] * s + out[1] * c;
        assert!((got_along - want).abs() < 0.01, "{got_along} vs {want}");
        assert!(got_across.abs() < 0.01, "{got_across}");
        assert_eq!(&out[2..], &b[2..], "size, height and heading stay");
    }

    #[test]
    fn a_long_move_is_clamped() {
        // returns 0.8 m to the side of a 0.6 m wide box (within the margin of its
        // 0.8 m long side): followed only by half the narrow side, 0.3 m
        let pts: Vec<[f64; 3]> = (0..10).map(|k| [10.0, 0.55, -1.5 + 0.1 * k as f64]).collect();
        let b = [10.3, 0.0, -0.85, 0.6, 0.8, 1.7, 0.0];
        let out = recenter(&pts, &b).expect("enough returns");
        let moved = (out[0] - b[0]).hypot(out[1] - b[1]);
        assert!((moved - 0.3).abs() < 1e-9, "{moved}");
    }

    #[test]
    fn ignores_returns_outside_the_box_and_at_its_feet() {
        let pts = body(10.0, 0.0);
        let b = [10.3, 0.0, -0.85, 0.8, 0.6, 1.7, 0.0];
        let mut more = pts.clone();
        more.push([13.0, 0.0, -1.0]); // background, beyond the margin
        more.push([10.3, 0.2, -1.65]); // the road at its feet
        assert_eq!(recenter(&pts, &b), recenter(&more, &b));
    }

    #[test]
    fn too_few_returns_leave_the_box() {
        let b = [10.3, 0.0, -0.85, 0.8, 0.6, 1.7, 0.0];
        assert_eq!(recenter(&[[10.0, 0.0, -1.0], [10.0, 0.1, -1.0]], &b), None);
        assert_eq!(recenter(&[], &b), None);
        let on_sensor = [0.0, 0.0, -0.85, 0.8, 0.6, 1.7, 0.0];
        assert_eq!(recenter(&body(0.1, 0.0), &on_sensor), None);
    }

    /// Depth (camera along +x) of a point: its x.
    fn x(p: &[f64; 3]) -> f64 {
        p[0]
    }

    #[test]
    fn an_empty_box_moves_to_the_nearest_surface_its_projection_allows() {
        // a far person's two returns at 30 m, a wall at 35 m, the box at 33 m
        // holding neither: 1.2 x the anchor, so 0.8-1.0 x its depth is allowed
        let mut pts = vec![[30.0, 0.1, -1.0], [30.05, 0.0, -0.5]];
        for i in 0..40 {
            pts.push([35.0, -1.0 + 0.05 * i as f64, -1.2 + 0.02 * i as f64]);
        }
        let b = [33.0, 0.05, -0.7, 0.84, 0.84, 2.1, 0.0];
        let out = to_the_band(&pts, x, &b, 33.0, (0.8, 1.0)).expect("a surface in the band");
        let k = 30.025 / 33.0;
        assert!((out[0] - (30.025 + DEPTH_OFFSET)).abs() < 0.01, "{out:?}");
        assert!((out[1] - 0.05).abs() < 0.01, "{out:?}");
        for a in 3..6 {
            assert!(
                (out[a] - b[a] * k).abs() < 1e-9,
                "size scaled by the depth ratio: {out:?}"
            );
        }
        assert!(
            (out[2] - 0.5 * out[5] - (b[2] - 0.5 * b[5])).abs() < 1e-9,
            "the bottom stays"
        );
        // the wall alone lies beyond the band's far end (1.0 x 33 m): nothing to move to
        let wall: Vec<[f64; 3]> = pts[2..].to_vec();
        assert_eq!(to_the_band(&wall, x, &b, 33.0, (0.8, 1.0)), None);
        // a box at the surface's depth stays: its one or two returns are no better a centre
        let there = [30.3, 0.3, -0.7, 0.84, 0.84, 2.1, 0.0];
        assert_eq!(to_the_band(&pts, x, &there, 30.3, (0.8, 1.0)), None);
        // a box that holds three returns stays
        let held: Vec<[f64; 3]> = (0..3).map(|i| [33.0, 0.1 * i as f64, -0.8]).collect();
        assert_eq!(to_the_band(&[held, pts].concat(), x, &b, 33.0, (0.8, 1.0)), None);
    }

    #[test]
    fn median_is_numpys() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&mut [5.0]), 5.0);
    }
}

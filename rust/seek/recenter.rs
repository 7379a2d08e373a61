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
    let (bottom, top) = (b[2] - 0.5 * b[5] + CLEARANCE, b[2] + 0.5 * b[5]);
    let (s, c) = b[6].sin_cos();
    let (hx, hy) = (0.5 * b[3] + MARGIN, 0.5 * b[4] + MARGIN);
    let mut radial: Vec<f64> = Vec::new();
    for _ in 0..ROUNDS {
        let r = out[0].hypot(out[1]);
        if r < 1e-6 {
            break;
        }
        let u = [out[0] / r, out[1] / r];
        radial.clear();
        let mut lateral = 0.0;
        for p in points {
            let (dx, dy) = (p[0] - out[0], p[1] - out[1]);
            let inside = (dx * c + dy * s).abs() <= hx
                && (-dx * s + dy * c).abs() <= hy
                && p[2] >= bottom
                && p[2] <= top;
            if inside {
                radial.push(p[0] * u[0] + p[1] * u[1]);
                lateral += -p[0] * u[1] + p[1] * u[0];
            }
        }
        let n = radial.len();
        if n < MIN_POINTS {
            break;
        }
        let along = median(&mut radial) + DEPTH_OFFSET;
        let across = lateral / n as f64;
        out[0] = along * u[0] - across * u[1];
        out[1] = along * u[1] + across * u[0];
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

    #[test]
    fn median_is_numpys() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&mut [5.0]), 5.0);
    }
}

//! The L-shape refinement: fit a box found by the search to its object's
//! points (heading from the L-shape criterion, sensor-facing sides on the
//! points, bottom on the ground).

use super::cluster::main_cluster;
use super::fit::{closeness_heading, extent, place};
use super::ground::GroundGrid;

/// Fit the chosen box `b` to the object's points (optional last step of the
/// search, `Params::refine`).
///
/// The seeker's grid places the box well but its heading only to the grid
/// step and its position only to where the front-corner rule puts it. Here the
/// non-ground points within reach of the box, in the connected cluster that
/// the box holds most of ([`main_cluster`]), are fitted with the L-shape
/// closeness criterion (`fit::closeness_heading`: Zhang et al., "Efficient
/// L-Shape Fitting for Vehicle Detection Using Laser Scanners", 2017). The footprint keeps the
/// size `dims` it was given (the anchor at the chosen scale; the visible
/// extent only bounds the true size from below), and its sensor-facing sides
/// are put on the points, since LiDAR sees the near surface. Its bottom is the
/// local ground and its height the points' top, within 75-130 % of `dims`'
/// height. Returns None with fewer than 8 object points, where no ground is
/// seen, or when the fit moves the centre by more than half the box's longer
/// side plus 1 m (it latched onto something else).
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
    // Which of the two rectangle axes is the box's heading (its dx side)?
    // The longer visible extent goes with the longer anchor side; when the
    // points do not tell (both extents short), stay closest to the grid's heading.
    let th = closeness_heading(&sel);
    let (a1, b1, a2, b2) = extent(&sel, th);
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
    let ((lo_x, hi_x), (lo_y, hi_y)) = if along_e1 {
        ((a1, b1), (a2, b2))
    } else {
        ((a2, b2), (-b1, -a1))
    };
    // the given size stays: the visible extent is only a lower bound of the
    // true size, and limbs or handlebars widen it for thin objects
    let (dx, dy) = (dims[0], dims[1]);
    // put the sensor-facing side on the points: the sensor is at 0 on both axes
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

//! The L-shape refinement: fit a box found by the search to its object's
//! points (heading from the L-shape criterion, sensor-facing sides on the
//! points, bottom on the ground).

use super::ground::GroundGrid;

/// Fit the chosen box `b` to the object's points (optional last step of the
/// search, `Params::refine`).
///
/// The seeker's grid places the box well but its heading only to the grid
/// step and its position only to where the front-corner rule puts it. Here the
/// non-ground points within reach of the box, in the connected cluster that
/// the box holds most of ([`main_cluster`]), are fitted with the L-shape
/// closeness criterion (Zhang et al., "Efficient L-Shape Fitting for Vehicle
/// Detection Using Laser Scanners", 2017): for each heading in [0, 90) deg at
/// 1 deg, every point scores 1 / distance to the nearest edge of the points'
/// bounding rectangle, and the best heading wins. The footprint keeps the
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
    let ((lo_x, hi_x), (lo_y, hi_y)) = if along_e1 {
        ((a1, b1), (a2, b2))
    } else {
        ((a2, b2), (-b1, -a1))
    };
    // the given size stays: the visible extent is only a lower bound of the
    // true size, and limbs or handlebars widen it for thin objects
    let (dx, dy) = (dims[0], dims[1]);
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

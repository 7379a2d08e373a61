//! Box corners and points in rotated boxes.
//!
//! The inside rule is OpenPCDet's (`roiaware_pool3d`): a point p is inside box
//! b when `|p.z - b.z| <= dz/2` and, in the box frame,
//! `|x'| < dx/2 + margin` and `|y'| < dy/2 + margin` with
//! `x' = dx_w cos(h) + dy_w sin(h)`, `y' = -dx_w sin(h) + dy_w cos(h)`
//! (dx_w, dy_w the world offsets from the centre). OpenPCDet's CPU op uses
//! margin 0.01, its GPU op (which the authors' seeker calls) 1e-5. The test
//! runs in f32 with the same operation order, so counts match bit for bit.
//! A point inside two boxes counts for both; no M x N mask is ever built.

use crate::kernels::inside::BoxConst;
use crate::{CORNER_SIGNS, Error, try_with_capacity, try_zeros};
use ndarray::ArrayView2;
use rayon::prelude::*;

/// The 12 edges of a box as pairs of corner indices.
pub const EDGES: [[usize; 2]; 12] = [
    [0, 1],
    [1, 2],
    [2, 3],
    [3, 0],
    [4, 5],
    [5, 6],
    [6, 7],
    [7, 4],
    [0, 4],
    [1, 5],
    [2, 6],
    [3, 7],
];

/// Read box row `m` of an `(M, 7)` view as f64.
#[inline]
pub fn row7(boxes: &ArrayView2<f32>, m: usize) -> [f64; 7] {
    let r = boxes.row(m);
    std::array::from_fn(|k| r[k] as f64)
}

/// The 8 corners of one box `[x, y, z, dx, dy, dz, heading]`.
pub fn corners(b: &[f64; 7]) -> [[f64; 3]; 8] {
    let (s, c) = b[6].sin_cos();
    CORNER_SIGNS.map(|[sx, sy, sz]| {
        let lx = sx * b[3] * 0.5;
        let ly = sy * b[4] * 0.5;
        [
            b[0] + lx * c - ly * s,
            b[1] + lx * s + ly * c,
            b[2] + sz * b[5] * 0.5,
        ]
    })
}

/// `(M, 7) -> (M * 8 * 3)` corners, row-major `(M, 8, 3)`.
pub fn box_corners(boxes: ArrayView2<f32>) -> Result<Vec<f32>, Error> {
    let m = boxes.nrows();
    let n = m.saturating_mul(24);
    let mut out = try_zeros(n, "box_corners", || format!("the corners of {m} boxes"))?;
    out.par_chunks_mut(24).enumerate().for_each(|(i, o)| {
        for (k, p) in corners(&row7(&boxes, i)).iter().enumerate() {
            o[3 * k] = p[0] as f32;
            o[3 * k + 1] = p[1] as f32;
            o[3 * k + 2] = p[2] as f32;
        }
    });
    Ok(out)
}

fn consts(boxes: &ArrayView2<f32>, margin: f32) -> Vec<BoxConst> {
    (0..boxes.nrows())
        .map(|m| {
            let r = boxes.row(m);
            BoxConst::new(std::array::from_fn(|k| r[k]), margin)
        })
        .collect()
}

/// Points per tile: 3 x 4 B x 2048 = 24 KiB of SoA coordinates stay in L1
/// while every box sweeps over them, so DRAM traffic is per point, not per test.
pub const TILE: usize = 2048;

/// Structure-of-arrays copy of the xyz columns of `points`.
pub struct Soa {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub z: Vec<f32>,
}

impl Soa {
    /// The xyz columns of a whole sweep, copied once per call (in parallel chunks).
    pub fn from_points(points: &ArrayView2<f32>) -> Self {
        let n = points.nrows();
        Self::filled(points, vec![0f32; n], vec![0f32; n], vec![0f32; n])
    }

    /// [`Soa::from_points`], with a failed allocation an [`Error::NoMemory`] naming `func`.
    pub fn try_from_points(points: &ArrayView2<f32>, func: &'static str) -> Result<Self, Error> {
        let n = points.nrows();
        let col = || try_zeros(n, func, || format!("a copy of {n} points"));
        Ok(Self::filled(points, col()?, col()?, col()?))
    }

    fn filled(points: &ArrayView2<f32>, mut x: Vec<f32>, mut y: Vec<f32>, mut z: Vec<f32>) -> Self {
        const CHUNK: usize = 16384;
        x.par_chunks_mut(CHUNK)
            .zip(y.par_chunks_mut(CHUNK))
            .zip(z.par_chunks_mut(CHUNK))
            .enumerate()
            .for_each(|(c, ((x, y), z))| {
                crate::simd::xyz_rows(points, c * CHUNK, c * CHUNK + x.len(), (x, y, z))
            });
        Soa { x, y, z }
    }

    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
}

/// Counts of `pts` inside each of `boxes`, serially (one tile sweep).
pub fn count_soa(pts: &Soa, boxes: &[BoxConst]) -> Vec<u32> {
    count_slices(&pts.x, &pts.y, &pts.z, boxes)
}

/// Counts of the points `(x[i], y[i], z[i])` inside each of `boxes`, serially.
pub fn count_slices(x: &[f32], y: &[f32], z: &[f32], boxes: &[BoxConst]) -> Vec<u32> {
    let mut out = vec![0u32; boxes.len()];
    count_into(x, y, z, boxes, &mut out);
    out
}

/// `count_slices` adding into `out` (one count per box).
pub fn count_into(x: &[f32], y: &[f32], z: &[f32], boxes: &[BoxConst], out: &mut [u32]) {
    for start in (0..x.len()).step_by(TILE) {
        let end = (start + TILE).min(x.len());
        crate::simd::count_tile(&x[start..end], &y[start..end], &z[start..end], boxes, out);
    }
}

/// `(N, 3+C), (M, 7) -> (M,)`: number of points inside each box.
///
/// Parallel over box chunks when there are many boxes, otherwise over point
/// tiles (per-thread counts are summed), so both "many candidates, few
/// points" and "few boxes, a whole sweep" use every core.
pub fn points_in_boxes(points: ArrayView2<f32>, boxes: ArrayView2<f32>, margin: f32) -> Vec<i64> {
    let m = boxes.nrows();
    if m == 0 || points.nrows() == 0 {
        return vec![0; m];
    }
    let pts = Soa::from_points(&points);
    let bc = consts(&boxes, margin);
    let threads = crate::par::num_threads();
    let n = pts.len();
    // Few points and many boxes (a frustum's candidates): split the boxes.
    // Otherwise split the point tiles, each sweeping every box while it sits
    // in L1, and sum the per-thread counts: a whole sweep then streams once.
    let counts: Vec<u32> = if m >= 8 * threads && n < 16 * TILE * threads {
        // chunks of boxes, each sweeping all point tiles
        let chunk = m.div_ceil(4 * threads).max(8);
        bc.par_chunks(chunk)
            .flat_map_iter(|bs| count_soa(&pts, bs))
            .collect()
    } else {
        (0..n.div_ceil(TILE))
            .into_par_iter()
            .fold(
                || vec![0u32; m],
                |mut acc, t| {
                    let (s, e) = (t * TILE, ((t + 1) * TILE).min(n));
                    crate::simd::count_tile(&pts.x[s..e], &pts.y[s..e], &pts.z[s..e], &bc, &mut acc);
                    acc
                },
            )
            .reduce(
                || vec![0u32; m],
                |mut a, b| {
                    a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
                    a
                },
            )
    };
    counts.into_iter().map(i64::from).collect()
}

/// `(N, 3+C), (M, 7) -> offsets (M+1,), indices`: the points inside each box,
/// CSR style (box m owns `indices[offsets[m]..offsets[m+1]]`, ascending).
/// More indices than memory holds is [`Error::NoMemory`], naming their number.
pub fn points_in_boxes_indices(
    points: ArrayView2<f32>,
    boxes: ArrayView2<f32>,
    margin: f32,
) -> Result<(Vec<i64>, Vec<i64>), Error> {
    const FUNC: &str = "points_in_boxes_indices";
    let pts = Soa::try_from_points(&points, FUNC)?;
    let bc = consts(&boxes, margin);
    let per_box: Vec<Result<Vec<i64>, ()>> = bc.par_iter().map(|b| hits(b, &pts)).collect();
    // on an error, every list is dropped here (before the count below)
    let lists = per_box.into_iter().collect::<Result<Vec<_>, ()>>();
    match lists {
        Ok(lists) => csr(lists, FUNC),
        Err(()) => {
            // count (one pass, no lists) to say how many
            let total: i64 = points_in_boxes(points, boxes, margin).iter().sum();
            Err(Error::NoMemory {
                func: FUNC,
                bytes: (total as usize).saturating_mul(8),
                what: format!("{total} point indices in {} boxes", boxes.nrows()),
            })
        }
    }
}

/// The indices of the points of `pts` inside `b`, ascending; the list grows
/// fallibly (`Err` when it cannot). The slices are cut to one length so that
/// the loop has no bounds checks.
#[inline(never)]
fn hits(b: &BoxConst, pts: &Soa) -> Result<Vec<i64>, ()> {
    let mut v: Vec<i64> = Vec::new();
    let (x, y, z) = (&pts.x[..], &pts.y[..pts.len()], &pts.z[..pts.len()]);
    for i in 0..x.len() {
        if b.contains(x[i], y[i], z[i]) {
            if v.len() == v.capacity() {
                v.try_reserve(v.len().max(1024)).map_err(drop)?;
            }
            v.push(i as i64);
        }
    }
    Ok(v)
}

/// Flatten per-item index lists into (offsets, indices); `func` is the
/// function named if the flat array cannot be allocated.
pub fn csr(lists: Vec<Vec<i64>>, func: &'static str) -> Result<(Vec<i64>, Vec<i64>), Error> {
    let k = lists.len();
    let mut offsets = try_with_capacity(k.saturating_add(1), func, || format!("the offsets of {k} lists"))?;
    offsets.push(0i64);
    let total: usize = lists.iter().map(Vec::len).sum();
    let mut flat = try_with_capacity(total, func, || format!("{total} point indices in {k} boxes"))?;
    for l in lists {
        flat.extend_from_slice(&l);
        offsets.push(flat.len() as i64);
    }
    Ok((offsets, flat))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn corners_of_unit_box_rotated_90() {
        let c = corners(&[1.0, 2.0, 3.0, 4.0, 2.0, 2.0, std::f64::consts::FRAC_PI_2]);
        // corner 0 = centre + R(90)(2, 1, -1) = (1 - 1, 2 + 2, 2)
        assert!((c[0][0] - 0.0).abs() < 1e-12);
        assert!((c[0][1] - 4.0).abs() < 1e-12);
        assert!((c[0][2] - 2.0).abs() < 1e-12);
        assert!((c[6][2] - 4.0).abs() < 1e-12);
    }

    #[test]
    fn inside_rule_faces() {
        let boxes = array![[0.0f32, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]];
        // on the z face: inside (<=); on the x face: outside (<) with margin 0
        let pts = array![
            [0.0f32, 0.0, 1.0],
            [1.0, 0.0, 0.0],
            [0.5, 0.5, 0.5],
            [0.0, 0.0, 1.01]
        ];
        assert_eq!(points_in_boxes(pts.view(), boxes.view(), 0.0), vec![2]);
        // the x face counts with a margin
        assert_eq!(points_in_boxes(pts.view(), boxes.view(), 0.01), vec![3]);
        let (o, i) = points_in_boxes_indices(pts.view(), boxes.view(), 0.0).unwrap();
        assert_eq!((o, i), (vec![0, 2], vec![0, 2]));
    }

    #[test]
    fn rotated_box_and_overlap_counts_twice() {
        // a 4 x 1 box rotated by 90 degrees spans y in (-2, 2), x in (-0.5, 0.5)
        let boxes = array![
            [0.0f32, 0.0, 0.0, 4.0, 1.0, 1.0, std::f32::consts::FRAC_PI_2],
            [0.0f32, 0.0, 0.0, 4.0, 1.0, 1.0, 0.0]
        ];
        let pts = array![[0.0f32, 1.5, 0.0], [1.5, 0.0, 0.0], [0.0, 0.0, 0.0]];
        assert_eq!(points_in_boxes(pts.view(), boxes.view(), 0.0), vec![2, 2]);
    }

    #[test]
    fn tiles_and_parallel_paths_agree() {
        let n = 3 * TILE + 17;
        let pts = ndarray::Array2::from_shape_fn((n, 4), |(i, c)| {
            ((i * 7919 + c * 104729) % 1000) as f32 / 100.0 - 5.0
        });
        let boxes = ndarray::Array2::from_shape_fn((50, 7), |(m, c)| match c {
            0..=2 => (m % 7) as f32 - 3.0,
            3..=5 => 1.0 + (m % 3) as f32,
            _ => m as f32 * 0.3,
        });
        let all = points_in_boxes(pts.view(), boxes.view(), 0.01);
        let few = points_in_boxes(pts.view(), boxes.slice(ndarray::s![..2, ..]), 0.01);
        assert_eq!(&all[..2], &few[..]);
        let (o, _) = points_in_boxes_indices(pts.view(), boxes.view(), 0.01).unwrap();
        let from_csr: Vec<i64> = o.windows(2).map(|w| w[1] - w[0]).collect();
        assert_eq!(all, from_csr);
    }
}

#[cfg(test)]
mod alloc_tests {
    use super::*;

    #[test]
    fn csr_flattens_and_a_huge_box_count_is_no_memory() {
        let (o, i) = csr(vec![vec![1, 2], vec![], vec![0]], "f").unwrap();
        assert_eq!((o, i), (vec![0, 2, 2, 3], vec![1, 2, 0]));
        let e = try_zeros::<f32>(usize::MAX / 8, "box_corners", || {
            "the corners of many boxes".into()
        })
        .unwrap_err();
        assert!(e.to_string().starts_with("box_corners: cannot allocate "), "{e}");
    }
}

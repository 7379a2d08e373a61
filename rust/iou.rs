//! 2D, rotated bird's-eye-view and 3D IoU, and greedy NMS.
//!
//! BEV overlap is exact: the intersection of two rotated rectangles is the
//! convex polygon left after clipping one by the four half-planes of the other
//! (Sutherland-Hodgman), in f64. Pairs whose circumscribed circles do not
//! meet are rejected with a distance test first, which is what makes sparse
//! scenes cheap. 3D IoU is BEV intersection x vertical overlap over the union
//! of the volumes (boxes rotate about z only, so this is exact).

use crate::boxes::row7;
use crate::{Error, try_zeros};
use ndarray::ArrayView2;
use rayon::prelude::*;

type Poly = [[f64; 2]; 4];

/// A box's BEV footprint with what the pair test needs.
#[derive(Clone, Copy, Debug)]
pub struct Footprint {
    pub poly: Poly,
    pub area: f64,
    pub cx: f64,
    pub cy: f64,
    pub radius: f64,
    pub zlo: f64,
    pub zhi: f64,
}

impl Footprint {
    pub fn new(b: &[f64; 7]) -> Self {
        let (s, c) = b[6].sin_cos();
        let (hx, hy) = (b[3] * 0.5, b[4] * 0.5);
        // counter-clockwise in the box frame; a rotation keeps the orientation
        let local = [[hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]];
        let poly = local.map(|[x, y]| [b[0] + x * c - y * s, b[1] + x * s + y * c]);
        Footprint {
            poly,
            area: b[3] * b[4],
            cx: b[0],
            cy: b[1],
            radius: hx.hypot(hy),
            zlo: b[2] - b[5] * 0.5,
            zhi: b[2] + b[5] * 0.5,
        }
    }

    pub fn volume(&self) -> f64 {
        self.area * (self.zhi - self.zlo)
    }
}

#[inline]
fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Area of the intersection of two footprints.
pub fn bev_intersection(a: &Footprint, b: &Footprint) -> f64 {
    let (dx, dy) = (a.cx - b.cx, a.cy - b.cy);
    let r = a.radius + b.radius;
    if dx * dx + dy * dy >= r * r {
        return 0.0;
    }
    // At most 4 + 4 vertices survive clipping a quadrilateral by 4 half-planes.
    let mut cur = [[0f64; 2]; 12];
    let mut nxt = [[0f64; 2]; 12];
    cur[..4].copy_from_slice(&a.poly);
    let mut n = 4;
    for e in 0..4 {
        let (p, q) = (b.poly[e], b.poly[(e + 1) % 4]);
        let mut m = 0;
        // walk the edges (s -> t) of the current polygon, carrying the side
        // test of s from the previous step (no modulo, one cross per vertex)
        let mut s = cur[n - 1];
        let mut ds = cross(p, q, s);
        for &t in &cur[..n] {
            let dt = cross(p, q, t);
            if (ds >= 0.0) != (dt >= 0.0) {
                let k = ds / (ds - dt);
                nxt[m] = [s[0] + k * (t[0] - s[0]), s[1] + k * (t[1] - s[1])];
                m += 1;
            }
            if dt >= 0.0 {
                nxt[m] = t;
                m += 1;
            }
            (s, ds) = (t, dt);
        }
        std::mem::swap(&mut cur, &mut nxt);
        n = m;
        if n < 3 {
            return 0.0;
        }
    }
    let mut area2 = 0.0;
    for i in 0..n {
        let (s, t) = (cur[i], cur[(i + 1) % n]);
        area2 += s[0] * t[1] - s[1] * t[0];
    }
    (area2 * 0.5).max(0.0)
}

/// BEV IoU of two footprints.
pub fn bev_iou_pair(a: &Footprint, b: &Footprint) -> f64 {
    let inter = bev_intersection(a, b);
    if inter <= 0.0 {
        return 0.0;
    }
    (inter / (a.area + b.area - inter)).clamp(0.0, 1.0)
}

/// 3D IoU of two footprints.
pub fn iou3d_pair(a: &Footprint, b: &Footprint) -> f64 {
    let h = a.zhi.min(b.zhi) - a.zlo.max(b.zlo);
    if h <= 0.0 {
        return 0.0;
    }
    let inter = bev_intersection(a, b) * h;
    if inter <= 0.0 {
        return 0.0;
    }
    (inter / (a.volume() + b.volume() - inter)).clamp(0.0, 1.0)
}

pub fn footprints(boxes: &ArrayView2<f32>) -> Vec<Footprint> {
    (0..boxes.nrows())
        .map(|m| Footprint::new(&row7(boxes, m)))
        .collect()
}

/// The zeroed `(na * nb)` result of `func`, or [`Error::NoMemory`].
fn pair_result(na: usize, nb: usize, func: &'static str) -> Result<Vec<f32>, Error> {
    let n = na.saturating_mul(nb);
    try_zeros(n, func, || format!("a {na} x {nb} result"))
}

fn matrix<T: Sync>(
    a: &[T],
    b: &[T],
    func: &'static str,
    f: impl Fn(&T, &T) -> f64 + Sync,
) -> Result<Vec<f32>, Error> {
    let nb = b.len();
    let mut out = pair_result(a.len(), nb, func)?;
    if nb == 0 {
        return Ok(out);
    }
    out.par_chunks_mut(nb)
        .with_min_len((4096 / nb).max(1))
        .zip(a.par_iter())
        .for_each(|(row, x)| {
            for (o, y) in row.iter_mut().zip(b) {
                *o = f(x, y) as f32;
            }
        });
    Ok(out)
}

/// All pairs of footprints: the circle reject runs first over a compact
/// (x, y, radius) copy of `b` that stays in L1, and only overlapping
/// candidates touch the full footprints.
fn footprint_matrix(
    a: &[Footprint],
    b: &[Footprint],
    func: &'static str,
    f: impl Fn(&Footprint, &Footprint) -> f64 + Sync,
) -> Result<Vec<f32>, Error> {
    let nb = b.len();
    let mut out = pair_result(a.len(), nb, func)?;
    if nb == 0 {
        return Ok(out);
    }
    let disc: Vec<[f64; 3]> = b.iter().map(|q| [q.cx, q.cy, q.radius]).collect();
    out.par_chunks_mut(nb)
        .with_min_len((4096 / nb).max(1))
        .zip(a.par_iter())
        .for_each(|(row, x)| {
            for (j, (o, d)) in row.iter_mut().zip(&disc).enumerate() {
                let (dx, dy, r) = (x.cx - d[0], x.cy - d[1], x.radius + d[2]);
                if dx * dx + dy * dy < r * r {
                    *o = f(x, &b[j]) as f32;
                }
            }
        });
    Ok(out)
}

/// `(Ma, 7), (Mb, 7) -> (Ma * Mb)` rotated BEV IoU; a result too large to
/// allocate is [`Error::NoMemory`] (as for every pairwise matrix here).
pub fn iou_bev(a: ArrayView2<f32>, b: ArrayView2<f32>) -> Result<Vec<f32>, Error> {
    footprint_matrix(&footprints(&a), &footprints(&b), "iou_bev", bev_iou_pair)
}

/// `(Ma, 7), (Mb, 7) -> (Ma * Mb)` 3D IoU.
pub fn iou_3d(a: ArrayView2<f32>, b: ArrayView2<f32>) -> Result<Vec<f32>, Error> {
    footprint_matrix(&footprints(&a), &footprints(&b), "iou_3d", iou3d_pair)
}

/// IoU of two image rectangles `[x1, y1, x2, y2]` (pixel areas, no "+1").
#[inline]
pub fn rect_iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

fn rects(r: &ArrayView2<f32>) -> Vec<[f64; 4]> {
    (0..r.nrows())
        .map(|i| std::array::from_fn(|k| r[[i, k]] as f64))
        .collect()
}

/// `(Ka, 4), (Kb, 4) -> (Ka * Kb)` axis-aligned 2D IoU.
pub fn iou_2d(a: ArrayView2<f32>, b: ArrayView2<f32>) -> Result<Vec<f32>, Error> {
    matrix(&rects(&a), &rects(&b), "iou_2d", rect_iou)
}

/// `(K, 4), (K, 4) -> (K,)` IoU of `a[i]` with `b[i]`.
pub fn iou_2d_pairs(a: ArrayView2<f32>, b: ArrayView2<f32>) -> Vec<f32> {
    const CHUNK: usize = 4096;
    let mut out = vec![0f32; a.nrows()];
    out.par_chunks_mut(CHUNK).enumerate().for_each(|(c, o)| {
        for (k, v) in o.iter_mut().enumerate() {
            let i = c * CHUNK + k;
            let x: [f64; 4] = std::array::from_fn(|j| a[[i, j]] as f64);
            let y: [f64; 4] = std::array::from_fn(|j| b[[i, j]] as f64);
            *v = rect_iou(&x, &y) as f32;
        }
    });
    out
}

/// Greedy NMS: visit items by descending score (ties: lower index first),
/// keep one unless its IoU with an already kept item is > `threshold`.
/// Returns the kept indices in visiting order.
pub fn nms<T>(items: &[T], scores: &[f32], threshold: f64, iou: impl Fn(&T, &T) -> f64) -> Vec<i64> {
    let mut order: Vec<usize> = (0..items.len()).collect();
    // stable sort, and -0.0 == 0.0 (scores are finite, checked at the boundary)
    order.sort_by(|&i, &j| {
        scores[j]
            .partial_cmp(&scores[i])
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let mut kept: Vec<usize> = Vec::new();
    for i in order {
        if kept.iter().all(|&k| iou(&items[k], &items[i]) <= threshold) {
            kept.push(i);
        }
    }
    kept.into_iter().map(|i| i as i64).collect()
}

/// `(M, 7), (M,) -> kept indices`: rotated-BEV NMS (OpenPCDet's `nms_gpu`
/// semantics: suppress when IoU > threshold).
pub fn nms_bev(boxes: ArrayView2<f32>, scores: &[f32], threshold: f64) -> Vec<i64> {
    nms(&footprints(&boxes), scores, threshold, bev_iou_pair)
}

/// `(K, 4), (K,) -> kept indices`: 2D NMS (torchvision `nms` semantics).
pub fn nms_2d(boxes: ArrayView2<f32>, scores: &[f32], threshold: f64) -> Vec<i64> {
    nms(&rects(&boxes), scores, threshold, rect_iou)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_4;

    fn fp(b: [f64; 7]) -> Footprint {
        Footprint::new(&b)
    }

    #[test]
    fn identical_disjoint_touching_nested() {
        let a = fp([0., 0., 0., 2., 2., 2., 0.3]);
        assert!((bev_iou_pair(&a, &a) - 1.0).abs() < 1e-12);
        assert!((iou3d_pair(&a, &a) - 1.0).abs() < 1e-12);
        assert_eq!(bev_iou_pair(&a, &fp([10., 0., 0., 2., 2., 2., 0.])), 0.0);
        let (l, r) = (fp([0., 0., 0., 2., 2., 2., 0.]), fp([2., 0., 0., 2., 2., 2., 0.]));
        assert!(bev_iou_pair(&l, &r).abs() < 1e-12);
        let inner = fp([0., 0., 0., 1., 1., 1., 0.]);
        assert!((bev_iou_pair(&l, &inner) - 0.25).abs() < 1e-12);
        assert!((iou3d_pair(&l, &inner) - 0.125).abs() < 1e-12);
    }

    #[test]
    fn square_rotated_45_over_itself() {
        // the intersection of a unit square and itself rotated by 45 degrees
        // is a regular octagon of area 2 (sqrt 2 - 1)
        let a = fp([0., 0., 0., 1., 1., 1., 0.]);
        let b = fp([0., 0., 0., 1., 1., 1., FRAC_PI_4]);
        let oct = 2.0 * (2f64.sqrt() - 1.0);
        assert!((bev_intersection(&a, &b) - oct).abs() < 1e-12);
        assert!((bev_iou_pair(&a, &b) - oct / (2.0 - oct)).abs() < 1e-12);
    }

    #[test]
    fn half_overlap_and_vertical_offset() {
        let a = fp([0., 0., 0., 2., 2., 2., 0.]);
        let b = fp([1., 0., 1., 2., 2., 2., 0.]);
        assert!((bev_iou_pair(&a, &b) - 2.0 / 6.0).abs() < 1e-12);
        // 2 x 1 of overlap, no BEV shift gives 1/3... here both: 1 x 2 x 1
        assert!((iou3d_pair(&a, &b) - 2.0 / 14.0).abs() < 1e-12);
    }

    #[test]
    fn rect_iou_and_nms() {
        assert!((rect_iou(&[0., 0., 2., 2.], &[1., 0., 3., 2.]) - 1.0 / 3.0).abs() < 1e-12);
        let items = [[0., 0., 2., 2.], [0.1, 0., 2.1, 2.], [5., 5., 6., 6.]];
        assert_eq!(nms(&items, &[0.5, 0.9, 0.1], 0.5, rect_iou), vec![1, 2]);
        // ties keep the first index
        assert_eq!(nms(&items, &[0.5, 0.5, 0.5], 0.5, rect_iou), vec![0, 2]);
    }
}

#[cfg(test)]
mod alloc_tests {
    use super::*;

    #[test]
    fn a_pair_matrix_too_large_is_no_memory() {
        let e = pair_result(usize::MAX / 2, 3, "iou_bev").unwrap_err();
        assert!(e.to_string().starts_with("iou_bev: cannot allocate "), "{e}");
        assert!(
            e.to_string()
                .ends_with(&format!("for a {} x 3 result", usize::MAX / 2)),
            "{e}"
        );
        assert_eq!(pair_result(2, 3, "iou_2d").unwrap(), vec![0.0; 6]);
    }
}

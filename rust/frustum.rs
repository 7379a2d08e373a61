//! Frustum cropping: the points whose projection falls inside a 2D box.
//!
//! A point belongs to box `[x1, y1, x2, y2]` when its camera depth is > `near`,
//! it lands on the image (`0 <= u < width`, `0 <= v < height`) and
//! `x1 <= u < x2`, `y1 <= v < y2` (half-open, as the authors' `on_box` mask).
//! All depths are kept: ground, occluders and background are in the frustum.

use crate::kernels::project::Window;
use crate::{Error, Proj, try_with_capacity, try_zeros};
use ndarray::ArrayView2;
use rayon::prelude::*;

/// The points of a sweep that project onto one camera's image, bucketed by
/// image column so that a 2D box only scans the points under its columns.
pub struct OnImage {
    /// row index into the original points
    pub idx: Vec<u32>,
    pub u: Vec<f32>,
    pub v: Vec<f32>,
    /// camera depth (m)
    pub depth: Vec<f32>,
    /// The points of column bucket b are, in run r (a run of consecutive
    /// rows, sorted on its own), `bucket[r * (nb + 1) + b]` up to the next
    /// entry, nb the number of buckets: a run's points are contiguous, and
    /// within a run they are ordered by bucket, then row.
    bucket: Vec<u32>,
    /// the number of column buckets
    nb: usize,
}

/// Width of a column bucket, pixels.
const BUCKET: f32 = 8.0;

/// `p` as f32, row-major: the per-point projection runs in f32 like the
/// numpy and torch references (1e-4 px at 1600 px, 1e-5 relative in depth).
pub fn proj_f32(p: &Proj) -> [f32; 12] {
    std::array::from_fn(|k| p[(k / 4, k % 4)] as f32)
}

/// Project every point once and keep those in front of the camera and on the image.
pub fn on_image(points: &ArrayView2<f32>, p: &Proj, width: f64, height: f64, near: f64) -> OnImage {
    on_images(points, &[(*p, width, height)], near, None)
        .expect("finite test points")
        .pop()
        .unwrap_or_else(OnImage::empty)
}

/// Where a set of 2D boxes can reach on one image: [`OnImage::inside`] of any
/// of them only returns points within the boxes' column buckets and within
/// their union's pixel bounds, so the other points need not be kept.
pub struct Region {
    /// bucket b is scanned by some box
    cols: Vec<bool>,
    /// the union of the boxes, in the f32 pixels that `inside` compares
    u0: f32,
    u1: f32,
    v0: f32,
    v1: f32,
}

impl Region {
    /// The region of `rects` (`[x1, y1, x2, y2]` px) on a `width`-wide image.
    pub fn new(rects: &[[f64; 4]], width: f64) -> Self {
        let nb = n_buckets(width as f32);
        let mut r = Region {
            cols: vec![false; nb],
            u0: f32::INFINITY,
            u1: f32::NEG_INFINITY,
            v0: f32::INFINITY,
            v1: f32::NEG_INFINITY,
        };
        for rect in rects {
            let [x1, y1, x2, y2] = rect.map(|v| v as f32);
            let (b0, b1) = bucket_span(x1, x2, nb);
            r.cols[b0..b1].iter_mut().for_each(|c| *c = true);
            (r.u0, r.u1) = (r.u0.min(x1), r.u1.max(x2));
            (r.v0, r.v1) = (r.v0.min(y1), r.v1.max(y2));
        }
        r
    }

    /// The projection mask's window: the region's bounds widened by a pixel
    /// (so that `a < u1 w` rounding differently from `a / w < u1` never drops
    /// a point of the region), within the image.
    fn window(&self, width: f32, height: f32, near: f32) -> Window {
        let lo = |v: f32| if v - 1.0 > 0.0 { v - 1.0 } else { 0.0 };
        let hi = |v: f32, lim: f32| if v + 1.0 < lim { v + 1.0 } else { lim };
        // u < width and u < u1 is u < min(width, u1)
        let min = |a: f32, b: f32| if a < b { a } else { b };
        Window {
            u0: lo(self.u0),
            u1: hi(self.u1, width),
            v0: lo(self.v0),
            v1: hi(self.v1, height),
            near,
            u_lo: self.u0,
            u_hi: min(self.u1, width),
            v_lo: self.v0,
            v_hi: min(self.v1, height),
        }
    }

    /// The column test of a point in bucket `col` (the window holds the
    /// bounds test).
    #[inline]
    fn holds(&self, col: usize) -> bool {
        self.cols[col]
    }
}

/// Column buckets of a `width`-wide image (one more for u = width rounding).
fn n_buckets(width: f32) -> usize {
    (width / BUCKET).ceil() as usize + 1
}

/// The bucket of a point at column u (>= 0).
#[inline]
fn bucket_of(u: f32, nb: usize) -> usize {
    // u / 8 == u * 0.125 exactly; u32 converts faster than usize
    ((u * (1.0 / BUCKET)) as u32 as usize).min(nb - 1)
}

/// The buckets `b0..b1` that [`OnImage::inside`] scans for columns `[x1, x2)`
/// (any finite x1 <= x2: far off-image columns clamp to the first or last
/// bucket before the integer conversion, so `b0 <= b1 <= nb` always holds).
fn bucket_span(x1: f32, x2: f32, nb: usize) -> (usize, usize) {
    let nbf = nb as f32;
    let b0 = ((x1.max(0.0) / BUCKET).min(nbf) as usize).min(nb);
    let b1 = ((x2.max(0.0) / BUCKET).min(nbf) as usize + 1).min(nb);
    (b0.min(b1), b1)
}

/// An image size the crop takes: finite, positive, at most
/// [`MAX_IMAGE_SIDE`](crate::MAX_IMAGE_SIDE) on each side.
pub fn check_image_size(width: f64, height: f64) -> Result<(), Error> {
    let max = crate::MAX_IMAGE_SIDE;
    for (arg, v) in [("width", width), ("height", height)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(Error::Invalid {
                arg,
                msg: format!("expected a positive image {arg}, got {v}"),
            });
        }
        if v > max {
            return Err(Error::Invalid {
                arg,
                msg: format!("expected an image {arg} of at most {max} px, got {v}"),
            });
        }
    }
    Ok(())
}

/// The first non-finite xyz value of the sweep, in row order.
pub fn first_non_finite(points: &ArrayView2<f32>) -> Option<(usize, f32)> {
    points
        .outer_iter()
        .enumerate()
        .find_map(|(i, r)| r.iter().take(3).find(|x| !x.is_finite()).map(|&x| (i, x)))
}

/// No point of the axis-aligned box `[lo, hi]` passes `kernels::project::project_mask`
/// with `p` and `win`: each of the mask's five tests (`w > near`,
/// `a >= u0 w`, `a < u1 w`, `b >= v0 w`, `b < v1 w`) is a linear inequality
/// in the point, and one of them fails at all 8 corners of the box, so on all
/// of it. It must fail by a margin of 1e-5 of the terms' magnitude, far above
/// the rounding of the kernel's f32 arithmetic (< 1e-6 of it), so that a point
/// the kernel would keep is never skipped.
pub fn misses(p: &[f32; 12], win: &Window, lo: [f32; 3], hi: [f32; 3]) -> bool {
    let row = |r: usize| -> [f64; 4] { std::array::from_fn(|k| p[4 * r + k] as f64) };
    let (a, b, w) = (row(0), row(1), row(2));
    // |terms| of a linear form over the box
    let mag = |c: &[f64; 4]| -> f64 {
        c[3].abs()
            + (0..3)
                .map(|i| c[i].abs() * (lo[i] as f64).abs().max((hi[i] as f64).abs()))
                .sum::<f64>()
    };
    // the largest value of s * (f - t g) on the box, against its margin
    let fails = |f: &[f64; 4], g: &[f64; 4], t: f64, s: f64| -> bool {
        let c: [f64; 4] = std::array::from_fn(|k| s * (f[k] - t * g[k]));
        let top = c[3]
            + (0..3)
                .map(|i| (c[i] * lo[i] as f64).max(c[i] * hi[i] as f64))
                .sum::<f64>();
        let margin = 1e-5 * (mag(f) + t.abs() * mag(g)) + 1e-9;
        top < -margin
    };
    let (u0, u1, v0, v1) = (win.u0 as f64, win.u1 as f64, win.v0 as f64, win.v1 as f64);
    let one = [0.0, 0.0, 0.0, 1.0];
    // keep needs: w - near > 0, a - u0 w >= 0, u1 w - a > 0, b - v0 w >= 0, v1 w - b > 0
    fails(&w, &one, win.near as f64, 1.0)
        || fails(&a, &w, u0, 1.0)
        || fails(&a, &w, u1, -1.0)
        || fails(&b, &w, v0, 1.0)
        || fails(&b, &w, v1, -1.0)
}

/// One chunk's accepted points of one camera.
type Part = Vec<Hit>;

/// A point accepted by a camera.
#[derive(Clone, Copy)]
struct Hit {
    row: u32,
    /// its column bucket
    col: u16,
    u: f32,
    v: f32,
    depth: f32,
}

/// `on_image` for several cameras in one pass over the sweep: each chunk of
/// rows is de-interleaved once (into L1-sized buffers) and projected into
/// every camera with the SIMD kernel; only the few accepted points are
/// divided and stored. With `regions` (one per camera), a camera keeps only
/// the points in its region, which changes no [`OnImage::inside`] of the
/// boxes the region was made of.
///
/// This pass reads every point, so it is also where the xyz columns are
/// checked: a NaN or infinite coordinate is an [`Error::Invalid`] naming the
/// first such row (the bindings skip their own walk over the sweep).
pub fn on_images(
    points: &ArrayView2<f32>,
    cams: &[(Proj, f64, f64)],
    near: f64,
    regions: Option<&[Region]>,
) -> Result<Vec<OnImage>, Error> {
    const CHUNK: usize = 1024;
    let n = points.nrows();
    if n > u32::MAX as usize {
        // rows are stored as u32
        return Err(Error::Invalid {
            arg: "points",
            msg: format!("expected at most {} points, got {n}", u32::MAX),
        });
    }
    for &(_, w, h) in cams {
        check_image_size(w, h)?;
    }
    let pfs: Vec<[f32; 12]> = cams.iter().map(|c| proj_f32(&c.0)).collect();
    let wins: Vec<Window> = cams
        .iter()
        .enumerate()
        .map(|(ci, c)| {
            let (wd, ht, nr) = (c.1 as f32, c.2 as f32, near as f32);
            match regions {
                Some(r) => r[ci].window(wd, ht, nr),
                None => Window {
                    u0: 0.0,
                    u1: wd,
                    v0: 0.0,
                    v1: ht,
                    near: nr,
                    u_lo: f32::NEG_INFINITY,
                    u_hi: wd,
                    v_lo: f32::NEG_INFINITY,
                    v_hi: ht,
                },
            }
        })
        .collect();
    // per chunk its accepted points per camera, or None if it holds a
    // non-finite coordinate
    let parts: Vec<Option<Vec<Part>>> = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map_init(
            || (vec![vec![0f32; CHUNK]; 6], vec![0u8; CHUNK]),
            |(buf, keep), c| {
                let (s, e) = (c * CHUNK, ((c + 1) * CHUNK).min(n));
                let m = e - s;
                let [x, y, z, a, b, w] = buf.as_mut_slice() else {
                    unreachable!("six buffers")
                };
                crate::simd::xyz_rows(points, s, e, (&mut x[..m], &mut y[..m], &mut z[..m]));
                // the chunk's bounding box: sweeps are ordered by azimuth, so a
                // chunk is a narrow sector that most cameras cannot see
                let [(x0, x1, fx), (y0, y1, fy), (z0, z1, fz)] =
                    [&x[..m], &y[..m], &z[..m]].map(crate::simd::bounds);
                if !(fx && fy && fz) {
                    return None;
                }
                let (lo, hi) = ([x0, y0, z0], [x1, y1, z1]);
                let parts = cams
                    .iter()
                    .zip(&pfs)
                    .zip(&wins)
                    .enumerate()
                    .map(|(ci, ((_, pf), &win))| {
                        if m == 0 || misses(pf, &win, lo, hi) {
                            return Part::new();
                        }
                        crate::simd::project_mask(
                            pf,
                            (&x[..m], &y[..m], &z[..m]),
                            win,
                            (&mut a[..m], &mut b[..m], &mut w[..m]),
                            &mut keep[..m],
                        );
                        let kept = keep[..m].iter().map(|&k| k as usize).sum::<usize>();
                        let mut out = Part::with_capacity(kept);
                        if kept == 0 {
                            return out;
                        }
                        let region = regions.map(|r| &r[ci]);
                        let nb = n_buckets(cams[ci].1 as f32);
                        // most points miss a camera: skip 8 at a time
                        for (g, k8) in keep[..m].chunks(8).enumerate() {
                            if k8.iter().all(|&k| k == 0) {
                                continue;
                            }
                            for (j, &k) in k8.iter().enumerate() {
                                let i = 8 * g + j;
                                // the kernel divided a, b into u, v and tested them
                                if k != 0 {
                                    let col = bucket_of(a[i], nb);
                                    if region.is_none_or(|r| r.holds(col)) {
                                        out.push(Hit {
                                            row: (s + i) as u32,
                                            col: col as u16,
                                            u: a[i],
                                            v: b[i],
                                            depth: w[i],
                                        });
                                    }
                                }
                            }
                        }
                        out
                    })
                    .collect();
                Some(parts)
            },
        )
        .collect();
    if parts.iter().any(Option::is_none) {
        let (row, x) = first_non_finite(points).unwrap_or((0, f32::NAN));
        return Err(Error::Invalid {
            arg: "points",
            msg: format!("expected finite values, got {x} in row {row}"),
        });
    }
    let parts: Vec<Vec<Part>> = parts.into_iter().flatten().collect();
    // one group of consecutive chunks per thread, each sorted by its own
    // thread (a camera's counting sort is otherwise the crop's serial tail)
    let groups = rayon::current_num_threads().max(1);
    Ok((0..cams.len())
        .into_par_iter()
        .map(|ci| bucketed(&parts, ci, cams[ci].1 as f32, groups))
        .collect())
}

/// Counting sort of camera `ci`'s accepted points by column bucket.
///
/// The chunks are cut into `groups` runs of about equal numbers of points,
/// and each run is sorted on its own, in parallel, into its own contiguous
/// slice of the output (stable: ascending row within a bucket). Since the
/// runs are in row order, reading bucket b of every run in turn gives bucket
/// b's points in ascending row order, which is what [`OnImage::inside`]
/// does: its output does not depend on `groups`.
fn bucketed(parts: &[Vec<Part>], ci: usize, width: f32, groups: usize) -> OnImage {
    let nb = n_buckets(width);
    // cut the chunks at about equal shares of this camera's points
    let total: usize = parts.iter().map(|p| p[ci].len()).sum();
    let groups = groups.clamp(1, parts.len().max(1));
    let mut cuts = vec![0usize];
    let mut acc = 0usize;
    for (c, p) in parts.iter().enumerate() {
        acc += p[ci].len();
        if cuts.len() < groups && acc * groups >= total * cuts.len() && acc > 0 {
            cuts.push(c + 1);
        }
    }
    cuts.push(parts.len());
    cuts.dedup();
    let runs: Vec<&[Vec<Part>]> = cuts.windows(2).map(|w| &parts[w[0]..w[1]]).collect();
    let sizes: Vec<usize> = runs.iter().map(|r| r.iter().map(|p| p[ci].len()).sum()).collect();
    let mut out = OnImage {
        idx: vec![0; total],
        u: vec![0.0; total],
        v: vec![0.0; total],
        depth: vec![0.0; total],
        bucket: Vec::with_capacity(runs.len() * (nb + 1)),
        nb,
    };
    // each run's slice of the four output columns
    let mut slices = Vec::with_capacity(runs.len());
    let (mut idx, mut u, mut v, mut depth) = (
        &mut out.idx[..],
        &mut out.u[..],
        &mut out.v[..],
        &mut out.depth[..],
    );
    let mut base = 0u32;
    for &m in &sizes {
        let (i0, i1) = std::mem::take(&mut idx).split_at_mut(m);
        let (u0, u1) = std::mem::take(&mut u).split_at_mut(m);
        let (v0, v1) = std::mem::take(&mut v).split_at_mut(m);
        let (d0, d1) = std::mem::take(&mut depth).split_at_mut(m);
        slices.push((base, i0, u0, v0, d0));
        (idx, u, v, depth) = (i1, u1, v1, d1);
        base += m as u32;
    }
    let buckets: Vec<Vec<u32>> = runs
        .par_iter()
        .zip(slices.into_par_iter())
        .map(|(run, (base, idx, u, v, depth))| {
            // two interleaved histograms: neighbouring points mostly share a
            // bucket, and one histogram would chain every increment on the
            // previous one
            let mut hist = vec![0u32; 2 * nb];
            for part in run.iter() {
                let mut pairs = part[ci].chunks_exact(2);
                for q in &mut pairs {
                    hist[q[0].col as usize] += 1;
                    hist[nb + q[1].col as usize] += 1;
                }
                for q in pairs.remainder() {
                    hist[q.col as usize] += 1;
                }
            }
            let mut bucket = vec![0u32; nb + 1];
            for b in 0..nb {
                bucket[b + 1] = bucket[b] + hist[b] + hist[nb + b];
            }
            let mut fill = bucket.clone();
            for h in run.iter().flat_map(|p| p[ci].iter()) {
                let k = &mut fill[h.col as usize];
                let q = *k as usize;
                *k += 1;
                (idx[q], u[q], v[q], depth[q]) = (h.row, h.u, h.v, h.depth);
            }
            bucket.iter_mut().for_each(|b| *b += base);
            bucket
        })
        .collect();
    out.bucket = buckets.concat();
    out
}

impl OnImage {
    /// No points.
    pub fn empty() -> Self {
        OnImage {
            idx: vec![],
            u: vec![],
            v: vec![],
            depth: vec![],
            bucket: vec![0, 0],
            nb: 1,
        }
    }

    /// Positions (into this struct's arrays) of the points inside `rect`,
    /// by column bucket, then row.
    pub fn inside(&self, rect: [f64; 4]) -> Vec<usize> {
        let mut out = vec![0usize; self.scanned(rect)];
        let c = self.inside_into(rect, &mut out);
        out.truncate(c);
        out
    }

    /// [`OnImage::inside`], with a failed allocation an [`Error::NoMemory`] naming `func`.
    pub fn try_inside(&self, rect: [f64; 4], func: &'static str) -> Result<Vec<usize>, Error> {
        let n = self.scanned(rect);
        let mut out = try_zeros(n, func, || format!("the {n} candidate points of a 2D box"))?;
        let c = self.inside_into(rect, &mut out);
        out.truncate(c);
        Ok(out)
    }

    /// The points under `rect`'s columns (an upper bound of those inside it).
    fn scanned(&self, rect: [f64; 4]) -> usize {
        let [x1, _, x2, _] = rect.map(|v| v as f32);
        let nb = self.nb;
        let (b0, b1) = bucket_span(x1, x2, nb);
        self.bucket
            .chunks_exact(nb + 1)
            .map(|r| (r[b1] - r[b0]) as usize)
            .sum()
    }

    /// How many points [`OnImage::inside`] gives, without allocating.
    pub fn count_inside(&self, rect: [f64; 4]) -> usize {
        let [x1, y1, x2, y2] = rect.map(|v| v as f32);
        let nb = self.nb;
        let (b0, b1) = bucket_span(x1, x2, nb);
        let mut c = 0;
        for r in self.bucket.chunks_exact(nb + 1) {
            let (s, e) = (r[b0] as usize, r[b1] as usize);
            let (u, v) = (&self.u[s..e], &self.v[s..e]);
            c += u
                .iter()
                .zip(v)
                .map(|(&uk, &vk)| ((uk >= x1) & (uk < x2) & (vk >= y1) & (vk < y2)) as usize)
                .sum::<usize>();
        }
        c
    }

    /// Write [`OnImage::inside`]'s positions to `out` (at least [`OnImage::scanned`]
    /// long), returning how many there are.
    fn inside_into(&self, rect: [f64; 4], out: &mut [usize]) -> usize {
        let [x1, y1, x2, y2] = rect.map(|v| v as f32);
        let nb = self.nb;
        let runs: Vec<&[u32]> = self.bucket.chunks_exact(nb + 1).collect();
        let (b0, b1) = bucket_span(x1, x2, nb);
        let mut c = 0;
        for b in b0..b1 {
            for r in &runs {
                let (s, e) = (r[b] as usize, r[b + 1] as usize);
                // branch-free compaction: about half the points of the
                // columns are in the box, which a filter's branch would mispredict
                let (u, v) = (&self.u[s..e], &self.v[s..e]);
                for (k, (&uk, &vk)) in u.iter().zip(v).enumerate() {
                    out[c] = s + k;
                    c += ((uk >= x1) & (uk < x2) & (vk >= y1) & (vk < y2)) as usize;
                }
            }
        }
        c
    }
}

/// `(N, 3+C), (K, 4) -> offsets (K+1,), indices`: the frustum points of each
/// 2D box, CSR style, indices into `points` in ascending order.
pub fn crop_frustum(
    points: ArrayView2<f32>,
    boxes2d: ArrayView2<f32>,
    p: &Proj,
    width: f64,
    height: f64,
    near: f64,
) -> Result<(Vec<i64>, Vec<i64>), Error> {
    crop_frustum_within(points, boxes2d, p, width, height, near, crate::MAX_OUTPUT)
}

/// [`crop_frustum`] that refuses to return more than `max` indices.
fn crop_frustum_within(
    points: ArrayView2<f32>,
    boxes2d: ArrayView2<f32>,
    p: &Proj,
    width: f64,
    height: f64,
    near: f64,
    max: usize,
) -> Result<(Vec<i64>, Vec<i64>), Error> {
    let rects: Vec<[f64; 4]> = (0..boxes2d.nrows())
        .map(|k| std::array::from_fn(|j| boxes2d[[k, j]] as f64))
        .collect();
    let region = [Region::new(&rects, width)];
    let img = on_images(&points, &[(*p, width, height)], near, Some(&region))?
        .pop()
        .unwrap_or_else(OnImage::empty);
    // Many large boxes over a dense cloud can ask for more indices than memory
    // holds, and a failed allocation aborts the process: count them first when
    // the cheap bound (boxes x points on the image) is above the limit.
    if rects.len().saturating_mul(img.idx.len()) > max {
        let mut total = 0usize;
        for &r in &rects {
            total += img.count_inside(r);
            if total > max {
                return Err(Error::Invalid {
                    arg: "boxes2d",
                    msg: format!(
                        "the {} frustums hold more than the {max} point indices one call \
                         returns; crop fewer boxes per call",
                        rects.len()
                    ),
                });
            }
        }
    }
    const FUNC: &str = "crop_frustum";
    let lists: Result<(Vec<i64>, Vec<i64>), Error> = rects
        .par_iter()
        .map(|&r| {
            // buckets order the points by column; the contract is ascending rows
            let at = img.try_inside(r, FUNC)?;
            let n = at.len();
            let mut rows = try_with_capacity(n, FUNC, || format!("the {n} point indices of a 2D box"))?;
            rows.extend(at.into_iter().map(|q| img.idx[q] as i64));
            rows.sort_unstable();
            Ok(rows)
        })
        .collect::<Result<Vec<Vec<i64>>, Error>>()
        .and_then(|lists| crate::boxes::csr(lists, FUNC));
    lists.map_err(|_| {
        // what is held is freed: count (without allocating) to say how many
        let total: usize = rects.par_iter().map(|&r| img.count_inside(r)).sum();
        Error::NoMemory {
            func: FUNC,
            bytes: total.saturating_mul(8),
            what: format!("{total} point indices in {} frustums", rects.len()),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_crop_larger_than_the_limit_is_refused() {
        let p = Proj::new(
            500.0, -500.0, 0.0, 0.0, 250.0, 0.0, -500.0, 0.0, 1.0, 0.0, 0.0, 0.0,
        );
        let pts = ndarray::Array2::from_shape_fn((400, 3), |(i, c)| {
            [10.0, (i % 20) as f32 * 0.2 - 2.0, (i / 20) as f32 * 0.1 - 1.0][c]
        });
        let boxes = ndarray::Array2::from_shape_fn((8, 4), |(_, j)| [0.0, 0.0, 1000.0, 500.0][j]);
        let (o, _) = crop_frustum_within(pts.view(), boxes.view(), &p, 1000.0, 500.0, 1e-5, 3200)
            .expect("within the limit");
        assert_eq!(o[8], 3200); // every point in every box
        let e = crop_frustum_within(pts.view(), boxes.view(), &p, 1000.0, 500.0, 1e-5, 3199).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("boxes2d: the 8 frustums hold more than"),
            "{e}"
        );
    }

    #[test]
    fn regions_and_culling_keep_every_box_crop() {
        // a ring of points around a camera looking along +x: chunks behind it
        // are culled, and the region keeps exactly what the boxes crop
        let p = Proj::new(
            500.0, -500.0, 0.0, 0.0, 250.0, 0.0, -500.0, 0.0, 1.0, 0.0, 0.0, 0.0,
        );
        let n = 5000;
        let pts = ndarray::Array2::from_shape_fn((n, 3), |(i, c)| {
            let az = i as f32 / n as f32 * std::f32::consts::TAU - std::f32::consts::PI;
            let r = 5.0 + (i % 13) as f32;
            [r * az.cos(), r * az.sin(), -1.5 + (i % 7) as f32 * 0.4][c]
        });
        let rects = [
            [100.0, 50.0, 300.0, 400.0],
            [650.0, 0.0, 1000.0, 500.0],
            [480.0, 240.0, 481.0, 241.0],
        ];
        let cams = [(p, 1000.0, 500.0)];
        let all = on_images(&pts.view(), &cams, 1e-5, None).unwrap().pop().unwrap();
        let reg = [Region::new(&rects, 1000.0)];
        let some = on_images(&pts.view(), &cams, 1e-5, Some(&reg))
            .unwrap()
            .pop()
            .unwrap();
        assert!(some.idx.len() < all.idx.len());
        for r in rects {
            let a: Vec<u32> = all.inside(r).into_iter().map(|q| all.idx[q]).collect();
            let b: Vec<u32> = some.inside(r).into_iter().map(|q| some.idx[q]).collect();
            assert_eq!(a, b);
        }
        // a chunk behind the camera is missed, one in front is not
        let pf = proj_f32(&p);
        let win = reg[0].window(1000.0, 500.0, 1e-5);
        assert!(misses(&pf, &win, [-9.0, -1.0, -1.0], [-5.0, 1.0, 1.0]));
        assert!(!misses(&pf, &win, [5.0, -1.0, -1.0], [9.0, 1.0, 1.0]));
    }

    #[test]
    fn sorting_in_runs_gives_the_same_crops_for_any_thread_count() {
        // 20 chunks of points in random order (every chunk spans the image),
        // bucketed in 1, 2, 3 and 7 runs: the same points in the same order
        let p = Proj::new(
            500.0, -500.0, 0.0, 0.0, 250.0, 0.0, -500.0, 0.0, 1.0, 0.0, 0.0, 0.0,
        );
        let n = 20 * 1024 + 77;
        let mut rnd = crate::test_rng(7);
        let pts = ndarray::Array2::from_shape_fn((n, 4), |(_, c)| match c {
            0 => 2.0 + 30.0 * rnd(),
            3 => f32::NAN, // extra channels may hold anything
            _ => 20.0 * rnd() - 10.0,
        });
        let cams = [(p, 1000.0, 500.0)];
        let rects = [
            [0.0, 0.0, 1000.0, 500.0],
            [100.0, 50.0, 300.0, 400.0],
            [651.5, 0.0, 652.5, 500.0],
        ];
        let crops = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let img = pool
                .install(|| on_images(&pts.view(), &cams, 1e-5, None))
                .unwrap()
                .pop()
                .unwrap();
            rects.map(|r| {
                img.inside(r)
                    .into_iter()
                    .map(|q| (img.idx[q], img.depth[q]))
                    .collect::<Vec<_>>()
            })
        };
        let one = crops(1);
        assert!(one[0].len() > 1000 && !one[2].is_empty());
        for t in [2, 3, 7] {
            assert_eq!(crops(t), one, "{t} threads");
        }
    }

    #[test]
    fn bucket_spans_of_far_off_image_boxes_stay_in_range() {
        let nb = n_buckets(1242.0);
        for (x1, x2) in [
            (2000.0f32, 1e21),
            (5.0, 1e21),
            (-1e30, 1e30),
            (-1e30, -1e20),
            (0.0, 7.9),
            (1241.0, 1242.0),
            (f32::MAX / 2.0, f32::MAX),
        ] {
            let (b0, b1) = bucket_span(x1, x2, nb);
            assert!(b0 <= b1 && b1 <= nb, "({x1}, {x2}): {b0}..{b1} of {nb}");
            if x1 < 1242.0 && x2 > 0.0 {
                assert!(b1 > b0, "({x1}, {x2}) overlaps the image");
            }
        }
        // x1 < 8 with a huge x2 scans from the first bucket to the last
        assert_eq!(bucket_span(5.0, 1e21, nb), (0, nb));
    }

    #[test]
    fn image_sizes_are_bounded() {
        assert!(check_image_size(1242.0, 375.0).is_ok());
        assert!(check_image_size(crate::MAX_IMAGE_SIDE, crate::MAX_IMAGE_SIDE).is_ok());
        for (w, h, arg) in [
            (1e21, 375.0, "width"),
            (1e9, 1.0, "width"),
            (5.0, 65537.0, "height"),
        ] {
            match check_image_size(w, h) {
                Err(Error::Invalid { arg: a, msg }) => {
                    assert_eq!(a, arg);
                    assert!(msg.contains("at most 65536"), "{msg}");
                }
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn a_non_finite_coordinate_names_its_row() {
        let p = Proj::new(50.0, -50.0, 0.0, 0.0, 50.0, 0.0, -50.0, 0.0, 1.0, 0.0, 0.0, 0.0);
        let mut pts = ndarray::Array2::<f32>::ones((5000, 3));
        let boxes = ndarray::array![[40.0f32, 40.0, 60.0, 60.0]];
        for (row, bad) in [(4321, f32::NAN), (17, f32::INFINITY), (2048, f32::NEG_INFINITY)] {
            pts[[row, row % 3]] = bad;
            let e = crop_frustum(pts.view(), boxes.view(), &p, 100.0, 100.0, 1e-5).unwrap_err();
            assert_eq!(
                e.to_string(),
                format!("points: expected finite values, got {bad} in row {row}")
            );
            pts[[row, row % 3]] = 1.0;
        }
        assert!(crop_frustum(pts.view(), boxes.view(), &p, 100.0, 100.0, 1e-5).is_ok());
    }

    #[test]
    fn crop_keeps_front_points_in_half_open_box() {
        // camera at the origin looking along +x, f = 50, 100 x 100 image
        let p = Proj::new(50.0, -50.0, 0.0, 0.0, 50.0, 0.0, -50.0, 0.0, 1.0, 0.0, 0.0, 0.0);
        let pts = ndarray::array![
            [10.0f32, 0.0, 0.0], // (50, 50)
            [-10.0, 0.0, 0.0],   // behind
            [10.0, -2.0, 0.0],   // (60, 50): on x2, excluded
            [20.0, 0.0, 0.0],    // (50, 50) again, farther
            [10.0, 30.0, 0.0]    // off the image
        ];
        let boxes = ndarray::array![[40.0f32, 40.0, 60.0, 60.0], [0.0, 0.0, 1.0, 1.0]];
        let (o, i) = crop_frustum(pts.view(), boxes.view(), &p, 100.0, 100.0, 1e-5).unwrap();
        assert_eq!(o, vec![0, 2, 2]);
        assert_eq!(i, vec![0, 3]);
    }
}

#[cfg(test)]
mod alloc_tests {
    use super::*;

    #[test]
    fn counting_agrees_with_the_positions() {
        let p = Proj::new(
            500.0, -500.0, 0.0, 0.0, 250.0, 0.0, -500.0, 0.0, 1.0, 0.0, 0.0, 0.0,
        );
        let mut rng = crate::test_rng(7);
        let pts = ndarray::Array2::from_shape_fn((3000, 3), |(_, c)| {
            [10.0, rng() * 8.0 - 4.0, rng() * 4.0 - 2.0][c]
        });
        let img = on_images(&pts.view(), &[(p, 1000.0, 500.0)], 1e-5, None)
            .unwrap()
            .pop()
            .unwrap();
        for r in [
            [0.0, 0.0, 1000.0, 500.0],
            [100.0, 50.0, 433.0, 321.0],
            [990.0, 0.0, 2000.0, 9.0],
        ] {
            let at = img.try_inside(r, "crop_frustum").unwrap();
            assert_eq!(at, img.inside(r));
            assert_eq!(img.count_inside(r), at.len());
        }
    }
}

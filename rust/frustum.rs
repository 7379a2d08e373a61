//! Frustum cropping: the points whose projection falls inside a 2D box.
//!
//! A point belongs to box `[x1, y1, x2, y2]` when its camera depth is > `near`,
//! it lands on the image (`0 <= u < width`, `0 <= v < height`) and
//! `x1 <= u < x2`, `y1 <= v < y2` (half-open, as the authors' `on_box` mask).
//! All depths are kept: ground, occluders and background are in the frustum.

use crate::Proj;
use crate::boxes::Soa;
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
    /// points of column bucket b are `bucket[b]..bucket[b + 1]`
    bucket: Vec<u32>,
}

/// Width of a column bucket, pixels.
const BUCKET: f32 = 8.0;

/// Copy rows `start..end` of the xyz columns into `x, y, z` (fast path for
/// C-contiguous input, where the rows are one slice).
pub fn xyz_rows(
    points: &ArrayView2<f32>,
    start: usize,
    end: usize,
    x: &mut [f32],
    y: &mut [f32],
    z: &mut [f32],
) {
    // With the row length known at compile time LLVM de-interleaves with
    // vector shuffles; 3, 4 (KITTI) and 5 (nuScenes) columns are the common cases.
    fn rows<const C: usize>(flat: &[f32], x: &mut [f32], y: &mut [f32], z: &mut [f32]) {
        for (((r, xi), yi), zi) in flat
            .chunks_exact(C)
            .zip(x.iter_mut())
            .zip(y.iter_mut())
            .zip(z.iter_mut())
        {
            (*xi, *yi, *zi) = (r[0], r[1], r[2]);
        }
    }
    if let Some(flat) = points.as_slice() {
        let c = points.ncols();
        let flat = &flat[start * c..end * c];
        match c {
            3 => rows::<3>(flat, x, y, z),
            4 => rows::<4>(flat, x, y, z),
            5 => rows::<5>(flat, x, y, z),
            _ => {
                for (((r, xi), yi), zi) in flat
                    .chunks_exact(c)
                    .zip(x.iter_mut())
                    .zip(y.iter_mut())
                    .zip(z.iter_mut())
                {
                    (*xi, *yi, *zi) = (r[0], r[1], r[2]);
                }
            }
        }
    } else {
        for k in 0..end - start {
            (x[k], y[k], z[k]) = (
                points[[start + k, 0]],
                points[[start + k, 1]],
                points[[start + k, 2]],
            );
        }
    }
}

/// Structure-of-arrays xyz of a whole sweep, copied once per call.
pub fn soa(points: &ArrayView2<f32>) -> Soa {
    const CHUNK: usize = 16384;
    let n = points.nrows();
    let (mut x, mut y, mut z) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
    x.par_chunks_mut(CHUNK)
        .zip(y.par_chunks_mut(CHUNK))
        .zip(z.par_chunks_mut(CHUNK))
        .enumerate()
        .for_each(|(c, ((x, y), z))| xyz_rows(points, c * CHUNK, c * CHUNK + x.len(), x, y, z));
    Soa { x, y, z }
}

/// `p` as f32, row-major: the per-point projection runs in f32 like the
/// numpy and torch references (1e-4 px at 1600 px, 1e-5 relative in depth).
pub fn proj_f32(p: &Proj) -> [f32; 12] {
    std::array::from_fn(|k| p[(k / 4, k % 4)] as f32)
}

/// `project_chunk_generic` plus `keep[i] = 1` where the point is in front
/// (w > near) and on the `width x height` image, tested without a division:
/// `0 <= a < W w` and `0 <= b < H w`. Branch-free, so it vectorises.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub fn project_mask_generic(
    p: &[f32; 12],
    (x, y, z): (&[f32], &[f32], &[f32]),
    (wd, ht, nr): (f32, f32, f32),
    a: &mut [f32],
    b: &mut [f32],
    w: &mut [f32],
    keep: &mut [u8],
) {
    project_chunk_generic(p, x, y, z, a, b, w);
    let n = keep.len().min(a.len()).min(b.len()).min(w.len());
    for i in 0..n {
        let (ai, bi, wi) = (a[i], b[i], w[i]);
        keep[i] = ((wi > nr) & (ai >= 0.0) & (ai < wd * wi) & (bi >= 0.0) & (bi < ht * wi)) as u8;
    }
}

/// Homogeneous projection of a chunk of points: `a = u*w, b = v*w, w`.
/// Written for auto-vectorisation; `simd.rs` dispatches it per ISA.
#[inline(always)]
pub fn project_chunk_generic(
    p: &[f32; 12],
    x: &[f32],
    y: &[f32],
    z: &[f32],
    a: &mut [f32],
    b: &mut [f32],
    w: &mut [f32],
) {
    for i in 0..x
        .len()
        .min(a.len())
        .min(b.len())
        .min(w.len())
        .min(y.len())
        .min(z.len())
    {
        let (xi, yi, zi) = (x[i], y[i], z[i]);
        a[i] = p[0] * xi + p[1] * yi + p[2] * zi + p[3];
        b[i] = p[4] * xi + p[5] * yi + p[6] * zi + p[7];
        w[i] = p[8] * xi + p[9] * yi + p[10] * zi + p[11];
    }
}

/// Project every point once and keep those in front of the camera and on the image.
pub fn on_image(points: &ArrayView2<f32>, p: &Proj, width: f64, height: f64, near: f64) -> OnImage {
    on_images(points, &[(*p, width, height)], near)
        .pop()
        .unwrap_or_else(OnImage::empty)
}

/// `on_image` for several cameras in one pass over the sweep: each chunk of
/// rows is de-interleaved once (into L1-sized buffers) and projected into
/// every camera with the SIMD kernel; only the few accepted points are
/// divided and stored.
pub fn on_images(points: &ArrayView2<f32>, cams: &[(Proj, f64, f64)], near: f64) -> Vec<OnImage> {
    const CHUNK: usize = 4096;
    type Part = Vec<(u32, f32, f32, f32)>;
    let n = points.nrows();
    let pfs: Vec<[f32; 12]> = cams.iter().map(|c| proj_f32(&c.0)).collect();
    let parts: Vec<Vec<Part>> = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map_init(
            || (vec![vec![0f32; CHUNK]; 6], vec![0u8; CHUNK]),
            |(buf, keep), c| {
                let (s, e) = (c * CHUNK, ((c + 1) * CHUNK).min(n));
                let m = e - s;
                let [x, y, z, a, b, w] = buf.as_mut_slice() else {
                    unreachable!("six buffers")
                };
                xyz_rows(points, s, e, &mut x[..m], &mut y[..m], &mut z[..m]);
                cams.iter()
                    .zip(&pfs)
                    .map(|(cam, pf)| {
                        let lim = (cam.1 as f32, cam.2 as f32, near as f32);
                        crate::simd::project_mask(
                            pf,
                            (&x[..m], &y[..m], &z[..m]),
                            lim,
                            (&mut a[..m], &mut b[..m], &mut w[..m]),
                            &mut keep[..m],
                        );
                        let mut out = Part::new();
                        // most points miss a camera: skip 8 at a time
                        for (g, k8) in keep[..m].chunks(8).enumerate() {
                            if k8.iter().all(|&k| k == 0) {
                                continue;
                            }
                            for (j, &k) in k8.iter().enumerate() {
                                let i = 8 * g + j;
                                if k != 0 {
                                    let (u, v) = (a[i] / w[i], b[i] / w[i]);
                                    if u < lim.0 && v < lim.1 {
                                        out.push(((s + i) as u32, u, v, w[i]));
                                    }
                                }
                            }
                        }
                        out
                    })
                    .collect()
            },
        )
        .collect();
    (0..cams.len())
        .map(|ci| {
            bucketed(
                parts.iter().flat_map(|p| p[ci].iter().copied()),
                cams[ci].1 as f32,
            )
        })
        .collect()
}

/// Counting sort of the accepted points by column bucket (stable: ascending
/// row index within a bucket).
fn bucketed(pts: impl Iterator<Item = (u32, f32, f32, f32)> + Clone, width: f32) -> OnImage {
    let nb = (width / BUCKET).ceil() as usize + 1;
    let col = |u: f32| ((u / BUCKET) as usize).min(nb - 1);
    let mut bucket = vec![0u32; nb + 1];
    for (_, u, _, _) in pts.clone() {
        bucket[col(u) + 1] += 1;
    }
    for b in 0..nb {
        bucket[b + 1] += bucket[b];
    }
    let total = bucket[nb] as usize;
    let mut fill = bucket.clone();
    let mut out = OnImage {
        idx: vec![0; total],
        u: vec![0.0; total],
        v: vec![0.0; total],
        depth: vec![0.0; total],
        bucket,
    };
    for (i, u, v, w) in pts {
        let k = &mut fill[col(u)];
        let q = *k as usize;
        *k += 1;
        (out.idx[q], out.u[q], out.v[q], out.depth[q]) = (i, u, v, w);
    }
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
        }
    }

    /// Positions (into this struct's arrays) of the points inside `rect`.
    pub fn inside(&self, rect: [f64; 4]) -> Vec<usize> {
        let [x1, y1, x2, y2] = rect.map(|v| v as f32);
        let nb = self.bucket.len() - 1;
        let b0 = ((x1.max(0.0) / BUCKET) as usize).min(nb);
        let b1 = ((x2.max(0.0) / BUCKET) as usize + 1).min(nb);
        let (s, e) = (self.bucket[b0] as usize, self.bucket[b1] as usize);
        (s..e)
            .filter(|&k| self.u[k] >= x1 && self.u[k] < x2 && self.v[k] >= y1 && self.v[k] < y2)
            .collect()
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
) -> (Vec<i64>, Vec<i64>) {
    let img = on_image(&points, p, width, height, near);
    let lists: Vec<Vec<i64>> = (0..boxes2d.nrows())
        .into_par_iter()
        .map(|k| {
            let r = std::array::from_fn(|j| boxes2d[[k, j]] as f64);
            // buckets order the points by column; the contract is ascending rows
            let mut rows: Vec<i64> = img.inside(r).into_iter().map(|q| img.idx[q] as i64).collect();
            rows.sort_unstable();
            rows
        })
        .collect();
    crate::boxes::csr(lists)
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let (o, i) = crop_frustum(pts.view(), boxes.view(), &p, 100.0, 100.0, 1e-5);
        assert_eq!(o, vec![0, 2, 2]);
        assert_eq!(i, vec![0, 3]);
    }
}

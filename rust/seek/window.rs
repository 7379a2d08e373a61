//! The depth-sorted window counter: a frustum's points sorted by camera
//! depth once, so that each candidate box is tested only against the points
//! within its own depth extent (a box's depth range is that of its corners,
//! since depth is affine), a window of the sorted points found from the
//! sorted depth keys and counted with the SIMD kernel
//! `kernels::inside::count_windows`.

use crate::Proj;
use crate::boxes::Soa;
use crate::frustum::OnImage;
use crate::kernels::inside::{BoxConst, LANES};
use ndarray::ArrayView2;
use rayon::prelude::*;

/// Indices that sort `keys` ascending, stably (ties in index order). Short
/// inputs sort (key, index) pairs packed in a u64; longer ones run an LSD
/// radix sort of 3 passes of 11 bits: frustum sizes reach tens of thousands,
/// where a comparison sort was a tenth of the seek, and most are under a few
/// hundred, where the radix sort's 3 x 2048 buckets would cost more than the keys.
pub fn radix_argsort(keys: &[u32]) -> Vec<usize> {
    let n = keys.len();
    if n < 512 {
        let mut packed: Vec<u64> = keys
            .iter()
            .enumerate()
            .map(|(i, &k)| ((k as u64) << 32) | i as u64)
            .collect();
        packed.sort_unstable();
        return packed.into_iter().map(|p| (p & 0xffff_ffff) as usize).collect();
    }
    let mut idx: Vec<u32> = (0..n as u32).collect();
    let mut tmp = vec![0u32; n];
    for pass in 0..3 {
        let shift = 11 * pass;
        let digit = |i: u32| ((keys[i as usize] >> shift) & 0x7ff) as usize;
        let mut count = [0usize; 2049];
        for &i in &idx {
            count[digit(i) + 1] += 1;
        }
        for d in 0..2048 {
            count[d + 1] += count[d];
        }
        for &i in &idx {
            let d = digit(i);
            tmp[count[d]] = i;
            count[d] += 1;
        }
        std::mem::swap(&mut idx, &mut tmp);
    }
    idx.into_iter().map(|i| i as usize).collect()
}

/// A frustum's points sorted by camera depth, xyz as structure of arrays.
pub struct Frustum {
    /// number of points
    pub len: usize,
    /// camera depth (> 0) as f32 bits, ascending (positive floats order like
    /// their bit patterns), then `LANES` u32::MAX
    pub keys: Vec<u32>,
    /// every `LANES`-th key, padded with u32::MAX to a multiple of `LANES`
    pub coarse: Vec<u32>,
    /// `len` points, then `LANES` NaN (never inside a box) so that the last
    /// block of a depth window can always read `LANES` values
    pub pts: Soa,
}

impl Frustum {
    pub fn new(points: &ArrayView2<f32>, members: &[usize], img: &OnImage) -> Self {
        // depths are > 0, where the f32 bit pattern orders like the value
        let keys: Vec<u32> = members.iter().map(|&m| img.depth[m].to_bits()).collect();
        let order = radix_argsort(&keys);
        let len = members.len();
        let mut sorted: Vec<u32> = Vec::with_capacity(len + LANES);
        sorted.extend(order.iter().map(|&o| keys[o]));
        let mut coarse: Vec<u32> = sorted.iter().step_by(LANES).copied().collect();
        coarse.resize(coarse.len().div_ceil(LANES) * LANES, u32::MAX);
        sorted.resize(len + LANES, u32::MAX);
        let (mut x, mut y, mut z) = (
            Vec::with_capacity(len + LANES),
            Vec::with_capacity(len + LANES),
            Vec::with_capacity(len + LANES),
        );
        let flat = points.as_slice();
        for &o in &order {
            let r = img.idx[members[o]] as usize;
            let p = match flat {
                // C order: the row is one slice (no per-element index checks)
                Some(f) => {
                    let c = points.ncols();
                    [f[r * c], f[r * c + 1], f[r * c + 2]]
                }
                None => [points[[r, 0]], points[[r, 1]], points[[r, 2]]],
            };
            x.push(p[0]);
            y.push(p[1]);
            z.push(p[2]);
        }
        for v in [&mut x, &mut y, &mut z] {
            v.resize(len + LANES, f32::NAN);
        }
        Frustum {
            len,
            keys: sorted,
            coarse,
            pts: Soa { x, y, z },
        }
    }

    /// numpy's default ("linear") quantile of the depths (as `ground::quantile`).
    pub fn quantile(&self, q: f64) -> f64 {
        let n = self.len;
        let h = (n - 1) as f64 * q;
        let lo = h.floor() as usize;
        let d = |i: usize| f32::from_bits(self.keys[i]) as f64;
        let a = d(lo);
        if lo + 1 >= n || h == lo as f64 {
            return a;
        }
        let b = d(lo + 1);
        a + (h - lo as f64) * (b - a)
    }
}

/// Depth-key bounds `(lo, hi)` of a window: the depths `d` (> 0) with
/// `lo <= bits(d) <= hi` are those with `d_lo <= d <= d_hi` in f64.
pub fn key_window(d_lo: f64, d_hi: f64) -> (u32, u32) {
    // smallest f32 >= d_lo, and largest f32 <= d_hi, as bits (all depths are > 0)
    let lo = if d_lo <= 0.0 {
        0
    } else {
        let f = d_lo as f32;
        f.to_bits() + ((f as f64) < d_lo) as u32
    };
    let hi = if d_hi <= 0.0 {
        0
    } else {
        let f = d_hi as f32;
        f.to_bits() - ((f as f64) > d_hi) as u32
    };
    (lo, hi)
}

/// How far a box's depth window reaches beyond its corners' depth extent:
/// the inside test reaches `margin` beyond the box in x and y, so by that
/// much times the depth gradient |p2|, plus a millimetre so that float
/// rounding never prunes an inside point.
pub fn depth_pad(p: &Proj, margin: f32) -> f64 {
    let grad = (p[(2, 0)].powi(2) + p[(2, 1)].powi(2) + p[(2, 2)].powi(2)).sqrt();
    grad * (margin as f64 * std::f64::consts::SQRT_2) + 1e-3
}

/// Frustum points inside each candidate (`bc`, with its depth-key window
/// `lim`). A candidate only sees the points between its nearest and farthest
/// corner depth (depth is affine, so those bound the box), plus
/// [`depth_pad`]: a window of the depth-sorted points.
pub fn density_counts(fp: &Frustum, bc: &[BoxConst], lim: &[(u32, u32)]) -> Vec<u32> {
    let mut out = vec![0u32; bc.len()];
    let keys = (&fp.keys[..], &fp.coarse[..]);
    let xyz = (&fp.pts.x[..], &fp.pts.y[..], &fp.pts.z[..]);
    if fp.len * bc.len() > 1 << 20 {
        // large frustums: split the candidates over the threads
        const CHUNK: usize = 64;
        out.par_chunks_mut(CHUNK)
            .zip(bc.par_chunks(CHUNK))
            .zip(lim.par_chunks(CHUNK))
            .for_each(|((o, b), l)| crate::simd::count_windows(keys, xyz, b, l, o));
    } else {
        crate::simd::count_windows(keys, xyz, bc, lim, &mut out);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radix_argsort_sorts_stably() {
        let keys: Vec<u32> = (0..5000u32)
            .map(|i| (i.wrapping_mul(2654435761) >> 7) % 1000)
            .collect();
        let order = radix_argsort(&keys);
        for w in order.windows(2) {
            assert!(keys[w[0]] < keys[w[1]] || (keys[w[0]] == keys[w[1]] && w[0] < w[1]));
        }
        assert_eq!(radix_argsort(&[3, 1, 2]), vec![1, 2, 0]);
    }

    #[test]
    fn windows_count_like_brute_force() {
        // points on a line of depths with repeats, boxes of every window size
        let n: usize = 300;
        let depth: Vec<f32> = (0..n).map(|i| 2.0 + (i / 3) as f32 * 0.1).collect();
        let mut keys: Vec<u32> = depth.iter().map(|d| d.to_bits()).collect();
        let coarse_len = n.div_ceil(LANES).div_ceil(LANES) * LANES;
        let mut coarse: Vec<u32> = keys.iter().step_by(LANES).copied().collect();
        coarse.resize(coarse_len, u32::MAX);
        keys.resize(n + LANES, u32::MAX);
        let coord = |k: usize, i: usize| ((i * (7 + 3 * k)) % 17) as f32 * 0.25 - 2.0;
        let mut pts: [Vec<f32>; 3] = std::array::from_fn(|k| (0..n).map(|i| coord(k, i)).collect());
        for v in pts.iter_mut() {
            v.resize(n + LANES, f32::NAN);
        }
        let bc: Vec<BoxConst> = (0..40)
            .map(|m| {
                let b = [
                    0.1 * m as f32 - 2.0,
                    0.3,
                    -0.2,
                    2.0 + 0.05 * m as f32,
                    1.5,
                    1.8,
                    0.1 * m as f32,
                ];
                BoxConst::new(b, 0.01)
            })
            .collect();
        for (d_lo, d_hi) in [
            (0.0, 100.0),
            (2.05, 2.05),
            (2.1, 4.0),
            (3.0, 3.3),
            (9.0, 1.0),
            (-1.0, 2.0),
        ] {
            let lim = vec![key_window(d_lo, d_hi); bc.len()];
            let mut got = vec![0u32; bc.len()];
            let xyz = (&pts[0][..], &pts[1][..], &pts[2][..]);
            crate::simd::count_windows((&keys, &coarse), xyz, &bc, &lim, &mut got);
            for (b, g) in bc.iter().zip(&got) {
                let want = (0..n)
                    .filter(|&i| {
                        let d = depth[i] as f64;
                        d >= d_lo && d <= d_hi && b.contains(pts[0][i], pts[1][i], pts[2][i])
                    })
                    .count() as u32;
                assert_eq!(*g, want, "window ({d_lo}, {d_hi})");
            }
        }
    }
}

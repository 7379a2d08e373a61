//! Passes over a sweep's coordinates: de-interleaving rows into xyz columns,
//! and (min, max) bounds with a finiteness check.

use ndarray::ArrayView2;

/// Copy rows `start..end` of the xyz columns into `x, y, z` (fast path for
/// C-contiguous input, where the rows are one slice); `simd::xyz_rows`
/// dispatches it per ISA.
#[inline(always)]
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

/// (min, max) of a slice of finite values (+-inf for an empty one);
/// `simd::min_max` dispatches it per ISA.
#[inline(always)]
pub fn min_max(v: &[f32]) -> (f32, f32) {
    // 16 independent lanes (one running min would chain every element on
    // the previous one)
    const L: usize = 16;
    let (mut lo, mut hi) = ([f32::INFINITY; L], [f32::NEG_INFINITY; L]);
    let mut blocks = v.chunks_exact(L);
    for c in &mut blocks {
        for l in 0..L {
            lo[l] = lo[l].min(c[l]);
        }
    }
    for c in v.chunks_exact(L) {
        for l in 0..L {
            hi[l] = hi[l].max(c[l]);
        }
    }
    for &x in blocks.remainder() {
        lo[0] = lo[0].min(x);
        hi[0] = hi[0].max(x);
    }
    (
        lo.iter().fold(f32::INFINITY, |a, &b| a.min(b)),
        hi.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b)),
    )
}

/// (min, max) of a slice, and whether every value is finite: the crop's
/// one pass over each chunk both bounds it and checks the coordinates, so
/// the binding need not walk the sweep again. `simd::bounds` dispatches it.
#[inline(always)]
pub fn bounds(v: &[f32]) -> (f32, f32, bool) {
    // 16 independent lanes; written so, the loop vectorises (with
    // compare-selects instead of min / max it stays scalar)
    const L: usize = 16;
    let (mut lo, mut hi) = ([f32::INFINITY; L], [f32::NEG_INFINITY; L]);
    // x * 0 is 0 for finite x and NaN for NaN or +-inf, so the sums stay 0
    // exactly when every value is finite (min and max skip a NaN)
    let mut z = [0f32; L];
    let mut blocks = v.chunks_exact(L);
    for c in &mut blocks {
        for l in 0..L {
            lo[l] = lo[l].min(c[l]);
            hi[l] = hi[l].max(c[l]);
            z[l] += c[l] * 0.0;
        }
    }
    for &x in blocks.remainder() {
        lo[0] = lo[0].min(x);
        hi[0] = hi[0].max(x);
        z[0] += x * 0.0;
    }
    (
        lo.iter().fold(f32::INFINITY, |a, &b| a.min(b)),
        hi.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b)),
        z.iter().all(|&s| s == 0.0),
    )
}

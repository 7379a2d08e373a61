//! The point-in-box test: OpenPCDet's inside rule on a tile of points, and
//! the seeker's variant that tests each box only against a window of
//! depth-sorted points.
//!
//! The rule (`roiaware_pool3d`): a point p is inside box b when
//! `|p.z - b.z| <= dz/2` and, in the box frame, `|x'| < dx/2 + margin` and
//! `|y'| < dy/2 + margin`, all in f32 with OpenPCDet's operation order, so
//! that counts match its op bit for bit (`boxes.rs` has the callers).

/// (sin, cos) of an f32 heading, computed in f64 and rounded.
pub fn trig(h: f32) -> (f32, f32) {
    let (s, c) = (h as f64).sin_cos();
    (s as f32, c as f32)
}

/// Per-box constants of the inside test, all f32 as in OpenPCDet's kernel.
#[derive(Clone, Copy, Debug, Default)]
pub struct BoxConst {
    pub cx: f32,
    pub cy: f32,
    pub cz: f32,
    pub cos: f32,
    pub sin: f32,
    /// dx/2 + margin
    pub hx: f32,
    /// dy/2 + margin
    pub hy: f32,
    /// dz/2 (no margin on z)
    pub hz: f32,
}

impl BoxConst {
    pub fn new(b: [f32; 7], margin: f32) -> Self {
        let (sin, cos) = trig(b[6]);
        Self::with_trig(b, cos, sin, margin)
    }

    /// `new` with the heading's cos and sin already known (from [`trig`]).
    pub fn with_trig(b: [f32; 7], cos: f32, sin: f32, margin: f32) -> Self {
        BoxConst {
            cx: b[0],
            cy: b[1],
            cz: b[2],
            cos,
            sin,
            hx: b[3] / 2.0 + margin,
            hy: b[4] / 2.0 + margin,
            hz: b[5] / 2.0,
        }
    }

    #[inline(always)]
    pub fn contains(&self, x: f32, y: f32, z: f32) -> bool {
        let dx = x - self.cx;
        let dy = y - self.cy;
        let lx = dx * self.cos + dy * self.sin;
        let ly = dy * self.cos - dx * self.sin;
        (lx.abs() < self.hx) & (ly.abs() < self.hy) & ((z - self.cz).abs() <= self.hz)
    }
}

/// The inner loop, written so that LLVM vectorises it across points; `simd.rs`
/// compiles it for AVX-512 / AVX2 / baseline.
#[inline(always)]
pub fn count_tile(xs: &[f32], ys: &[f32], zs: &[f32], boxes: &[BoxConst], out: &mut [u32]) {
    for (b, o) in boxes.iter().zip(out.iter_mut()) {
        let mut n = 0u32;
        for ((&x, &y), &z) in xs.iter().zip(ys).zip(zs) {
            n += b.contains(x, y, z) as u32;
        }
        *o += n;
    }
}

/// Lanes of a block of [`count_windows`].
pub const LANES: usize = 16;

/// Number of the sorted, padded `keys` below `t` (<= 0x7F80_0000: the
/// padding never counts), found on the `coarse` keys (every `LANES`-th) first:
/// by counting the coarse keys below `t` (vectorised; frustums are mostly a
/// few hundred points), or by binary search for the largest frustums, then by
/// counting within one block of `LANES` keys.
#[inline(always)]
fn rank(keys: &[u32], coarse: &[u32], t: u32) -> usize {
    let c = if coarse.len() <= 8 * LANES {
        coarse.iter().map(|&k| (k < t) as u32).sum::<u32>() as usize
    } else {
        coarse.partition_point(|&k| k < t)
    };
    if c == 0 {
        return 0;
    }
    // keys[base] < t <= keys[base + LANES]
    let base = (c - 1) * LANES;
    base + keys[base..base + LANES]
        .iter()
        .map(|&k| (k < t) as u32)
        .sum::<u32>() as usize
}

/// `out[j]` = the points with depth key in `lim[j]` (inclusive) inside
/// `boxes[j]`; `keys` sorted ascending (see `rank` for them and `coarse`),
/// `x, y, z` the points in that order.
///
/// Each window is swept in blocks of [`LANES`] points; the last, partial block
/// reads past the window (the arrays must hold `LANES - 1` values beyond the
/// last point) and masks the lanes beyond it, so no scalar remainder loop
/// runs: depth windows are mostly tens to hundreds of points. Written for
/// auto-vectorisation; `simd.rs` compiles it per ISA.
#[inline(always)]
pub fn count_windows(
    (keys, coarse): (&[u32], &[u32]),
    (x, y, z): (&[f32], &[f32], &[f32]),
    boxes: &[BoxConst],
    lim: &[(u32, u32)],
    out: &mut [u32],
) {
    for ((b, &(klo, khi)), o) in boxes.iter().zip(lim).zip(out.iter_mut()) {
        // keys <= khi are the keys < khi + 1 (khi is below the infinity's bits)
        let s = rank(keys, coarse, klo);
        let e = rank(keys, coarse, khi + 1).max(s);
        let mut acc = [0u32; LANES];
        let (wx, wy, wz) = (&x[s..e], &y[s..e], &z[s..e]);
        for ((bx, by), bz) in wx
            .chunks_exact(LANES)
            .zip(wy.chunks_exact(LANES))
            .zip(wz.chunks_exact(LANES))
        {
            for l in 0..LANES {
                acc[l] += b.contains(bx[l], by[l], bz[l]) as u32;
            }
        }
        let i = s + (e - s) / LANES * LANES;
        if i < e {
            let rem = (e - i) as u32;
            let (bx, by, bz) = (&x[i..i + LANES], &y[i..i + LANES], &z[i..i + LANES]);
            for l in 0..LANES {
                acc[l] += (b.contains(bx[l], by[l], bz[l]) & ((l as u32) < rem)) as u32;
            }
        }
        *o = acc.iter().sum();
    }
}

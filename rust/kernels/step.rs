//! The candidates of one depth step, computed for all shapes at once.
//!
//! At a depth step every (heading, scale) shape is put at the same sample
//! point, moved so that its soft-nearest corner sits there, range-gated and
//! projected. Laid out shape-minor (structure of arrays over the shapes) in
//! f32, these loops vectorise; `simd.rs` compiles [`step`] per ISA.
//! f32 is what the numpy reference computes in, too.
// Index loops over parallel slices are what LLVM vectorises best here.
#![allow(clippy::needless_range_loop)]

/// Corner offsets of every shape, relative to its centre: `off[3 k + a][j]`
/// is axis `a` of corner `k` of shape `j` (see `crate::CORNER_SIGNS`).
pub struct ShapeSet {
    /// number of shapes
    pub n: usize,
    /// `n` rounded up to a multiple of 16: the arrays are padded with copies of
    /// the last shape so that the vector loops need no remainder (the padding
    /// is computed and ignored)
    pub padded: usize,
    pub dims: Vec<[f64; 3]>,
    pub heading: Vec<f64>,
    off: Vec<Vec<f32>>,
}

impl ShapeSet {
    /// Shapes in heading-major order: index `o * scales.len() + s`.
    pub fn new(anchor: [f64; 3], headings: &[f64], scales: &[f64]) -> Self {
        // `step` shares x and y between corners k and k + 4
        debug_assert!((0..4).all(|k| {
            let (b, t) = (crate::CORNER_SIGNS[k], crate::CORNER_SIGNS[k + 4]);
            b[..2] == t[..2]
        }));
        let n = headings.len() * scales.len();
        let padded = n.div_ceil(16) * 16;
        let mut dims = Vec::with_capacity(n);
        let mut heading = Vec::with_capacity(n);
        let mut off: Vec<Vec<f32>> = (0..24).map(|_| Vec::with_capacity(padded)).collect();
        for &h in headings {
            let (sn, cs) = h.sin_cos();
            for &s in scales {
                let d = [anchor[0] * s, anchor[1] * s, anchor[2] * s];
                for (k, [sx, sy, sz]) in crate::CORNER_SIGNS.iter().enumerate() {
                    let (lx, ly) = (sx * d[0] * 0.5, sy * d[1] * 0.5);
                    off[3 * k].push((lx * cs - ly * sn) as f32);
                    off[3 * k + 1].push((lx * sn + ly * cs) as f32);
                    off[3 * k + 2].push((sz * d[2] * 0.5) as f32);
                }
                dims.push(d);
                heading.push(h);
            }
        }
        for v in off.iter_mut() {
            let last = v.last().copied().unwrap_or(0.0);
            v.resize(padded, last);
        }
        ShapeSet {
            n,
            padded,
            dims,
            heading,
            off,
        }
    }

    /// The 8 corners of shape `j` centred at `c`, in f64.
    pub fn corners(&self, j: usize, c: [f64; 3]) -> [[f64; 3]; 8] {
        std::array::from_fn(|k| std::array::from_fn(|a| c[a] + self.off[3 * k + a][j] as f64))
    }
}

/// Per-shape results of one step (length `ShapeSet::n` each), plus scratch.
#[derive(Default)]
pub struct StepOut {
    /// box centre after the front-corner move
    pub centre: [Vec<f32>; 3],
    /// front point within the range gate
    pub in_range: Vec<bool>,
    /// clamp-mode projected rectangle `[x1, y1, x2, y2]`
    pub rect: [Vec<f32>; 4],
    /// camera depth extent of the moved box
    pub dmin: Vec<f32>,
    pub dmax: Vec<f32>,
    /// IoU of the clamp-mode rectangle with `StepIn::rect` (0 if invisible)
    pub iou: Vec<f32>,
    // corner-major scratch, 8 n each: corner coordinates and ranges
    xs: Vec<f32>,
    ys: Vec<f32>,
    zs: Vec<f32>,
    rr: Vec<f32>,
    // per shape: min range, weight sum, weighted front / then the shift
    rmin: Vec<f32>,
    wsum: Vec<f32>,
    fx: Vec<f32>,
    fy: Vec<f32>,
    fz: Vec<f32>,
}

impl StepOut {
    fn size(&mut self, n: usize) {
        for v in [&mut self.xs, &mut self.ys, &mut self.zs, &mut self.rr] {
            v.resize(8 * n, 0.0);
        }
        for v in [
            &mut self.rmin,
            &mut self.wsum,
            &mut self.fx,
            &mut self.fy,
            &mut self.fz,
            &mut self.dmin,
            &mut self.dmax,
            &mut self.iou,
        ] {
            v.resize(n, 0.0);
        }
        self.centre
            .iter_mut()
            .chain(self.rect.iter_mut())
            .for_each(|v| v.resize(n, 0.0));
        self.in_range.resize(n, false);
    }
}

#[inline(always)]
fn fmin(a: f32, b: f32) -> f32 {
    if a < b { a } else { b } // inputs are finite: no NaN handling needed
}

#[inline(always)]
fn fmax(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

/// exp(x) for x <= 0 to ~2e-7 relative (Cephes' expf polynomial with
/// branch-free range reduction), so that it vectorises; `f32::exp` is a libm
/// call per element.
#[inline(always)]
pub fn exp_neg(x: f32) -> f32 {
    let x = fmax(x, -87.0);
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // round to nearest by the 1.5 * 2^23 trick: t's low mantissa bits then
    // hold the integer n (|n| <= 126 here), read off without a float -> int
    // cast (Rust's saturating `as i32` keeps LLVM from vectorising this loop)
    let t = x * LOG2E + 12_582_912.0;
    let n = t - 12_582_912.0;
    let r = x - n * 0.693_359_4 + n * 2.121_944_4e-4;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 5e-1;
    let e = p * r * r + r + 1.0;
    // bits(t) = bits(1.5 * 2^23) + n, so the exponent field of 2^n is
    // bits(t) - 0x4B40_0000 + 127
    e * f32::from_bits(t.to_bits().wrapping_sub(0x4B40_0000 - 127) << 23)
}

/// Inputs of one step that do not depend on the shape.
#[derive(Clone, Copy)]
pub struct StepIn<'a> {
    /// sample point x, y
    pub cx: f32,
    pub cy: f32,
    /// per-shape centre z (the sample z, or ground + dz / 2), `ShapeSet::padded` long
    pub cz: &'a [f32],
    /// move z with the front point (false when the ground fixed it)
    pub move_z: bool,
    pub inv_temperature: f32,
    pub max_range: f32,
    /// lidar -> image, row-major 3 x 4
    pub p: &'a [f32; 12],
    pub width: f32,
    pub height: f32,
    /// the 2D box `[x1, y1, x2, y2]`
    pub rect: [f32; 4],
}

/// Place, range-gate and (clamp-)project every shape of a step into `out`.
#[inline(always)]
pub fn step(s: &ShapeSet, inp: StepIn, o: &mut StepOut) {
    let n = s.padded;
    o.size(n);
    // Every loop below works on local slices borrowed from distinct fields:
    // that tells LLVM they do not alias, and so lets it vectorise across shapes.
    let StepOut {
        centre,
        in_range,
        rect,
        dmin,
        dmax,
        iou,
        xs,
        ys,
        zs,
        rr,
        rmin,
        wsum,
        fx,
        fy,
        fz,
    } = o;
    let (cz, inv_t) = (&inp.cz[..n], inp.inv_temperature);
    // corners and their range from the LiDAR origin; corner k + 4 is corner k
    // raised (`crate::CORNER_SIGNS`), so the two share x, y and the partial
    // sums of x and y (the same operations, in the same order, as for one corner)
    let (xs, ys, zs, rr) = (
        &mut xs[..8 * n],
        &mut ys[..8 * n],
        &mut zs[..8 * n],
        &mut rr[..8 * n],
    );
    {
        let (xb, xt) = xs.split_at_mut(4 * n);
        let (yb, yt) = ys.split_at_mut(4 * n);
        let (zb, zt) = zs.split_at_mut(4 * n);
        let (rb, rt) = rr.split_at_mut(4 * n);
        for k in 0..4 {
            let (ox, oy) = (&s.off[3 * k][..n], &s.off[3 * k + 1][..n]);
            let (ozb, ozt) = (&s.off[3 * k + 2][..n], &s.off[3 * (k + 4) + 2][..n]);
            let (xb, xt) = (&mut xb[k * n..][..n], &mut xt[k * n..][..n]);
            let (yb, yt) = (&mut yb[k * n..][..n], &mut yt[k * n..][..n]);
            let (zb, zt) = (&mut zb[k * n..][..n], &mut zt[k * n..][..n]);
            let (rb, rt) = (&mut rb[k * n..][..n], &mut rt[k * n..][..n]);
            for j in 0..n {
                let (a, b) = (inp.cx + ox[j], inp.cy + oy[j]);
                let (cb, ct) = (cz[j] + ozb[j], cz[j] + ozt[j]);
                let h = a * a + b * b;
                (xb[j], yb[j], zb[j]) = (a, b, cb);
                (xt[j], yt[j], zt[j]) = (a, b, ct);
                rb[j] = (h + cb * cb).sqrt();
                rt[j] = (h + ct * ct).sqrt();
            }
        }
    }
    // softmin weights exp(-(r - r_min) / T) and the front point
    let rmin = &mut rmin[..n];
    rmin.copy_from_slice(&rr[..n]);
    for k in 1..8 {
        let r = &rr[k * n..][..n];
        for j in 0..n {
            rmin[j] = fmin(rmin[j], r[j]);
        }
    }
    let (wsum, fx, fy, fz) = (&mut wsum[..n], &mut fx[..n], &mut fy[..n], &mut fz[..n]);
    wsum.fill(0.0);
    fx.fill(0.0);
    fy.fill(0.0);
    fz.fill(0.0);
    for k in 0..8 {
        let (x, y, z, r) = (
            &xs[k * n..][..n],
            &ys[k * n..][..n],
            &zs[k * n..][..n],
            &rr[k * n..][..n],
        );
        for j in 0..n {
            let w = exp_neg((rmin[j] - r[j]) * inv_t);
            wsum[j] += w;
            fx[j] += w * x[j];
            fy[j] += w * y[j];
            fz[j] += w * z[j];
        }
    }
    let (mr2, zm) = (
        inp.max_range * inp.max_range,
        if inp.move_z { 1.0f32 } else { 0.0 },
    );
    let [c0, c1, c2] = centre;
    let (c0, c1, c2, ok) = (&mut c0[..n], &mut c1[..n], &mut c2[..n], &mut in_range[..n]);
    for j in 0..n {
        let (x, y, z) = (fx[j] / wsum[j], fy[j] / wsum[j], fz[j] / wsum[j]);
        ok[j] = x * x + y * y + z * z < mr2;
        // centre = sample + (sample - front): the front corner lands on the sample;
        // fx, fy, fz now hold that shift
        fx[j] = inp.cx - x;
        fy[j] = inp.cy - y;
        fz[j] = (cz[j] - z) * zm;
        c0[j] = inp.cx + fx[j];
        c1[j] = inp.cy + fy[j];
        c2[j] = cz[j] + fz[j];
    }
    // project the moved corners (the authors' clamp variant) and their depths
    let p = inp.p;
    let [r0, r1, r2, r3] = rect;
    let (r0, r1, r2, r3) = (&mut r0[..n], &mut r1[..n], &mut r2[..n], &mut r3[..n]);
    let (dlo, dhi) = (&mut dmin[..n], &mut dmax[..n]);
    r0.fill(f32::INFINITY);
    r1.fill(f32::INFINITY);
    r2.fill(f32::NEG_INFINITY);
    r3.fill(f32::NEG_INFINITY);
    dlo.fill(f32::INFINITY);
    dhi.fill(f32::NEG_INFINITY);
    // corners k and k + 4 again share x, y and `p[0] x + p[1] y` (the
    // leftmost partial sum of `p[0] x + p[1] y + p[2] z + p[3]`) and its kin
    for k in 0..4 {
        let (xk, yk) = (&xs[k * n..][..n], &ys[k * n..][..n]);
        let (zb, zt) = (&zs[k * n..][..n], &zs[(k + 4) * n..][..n]);
        for j in 0..n {
            let (x, y) = (xk[j] + fx[j], yk[j] + fy[j]);
            let (pa, pb, pw) = (p[0] * x + p[1] * y, p[4] * x + p[5] * y, p[8] * x + p[9] * y);
            for z in [zb[j] + fz[j], zt[j] + fz[j]] {
                let a = pa + p[2] * z + p[3];
                let b = pb + p[6] * z + p[7];
                let w = pw + p[10] * z + p[11];
                let r = 1.0 / fmin(fmax(w, 1e-5), 1e5);
                let u = fmin(fmax(a * r, 0.0), inp.width);
                let v = fmin(fmax(b * r, 0.0), inp.height);
                r0[j] = fmin(r0[j], u);
                r1[j] = fmin(r1[j], v);
                r2[j] = fmax(r2[j], u);
                r3[j] = fmax(r3[j], v);
                dlo[j] = fmin(dlo[j], w);
                dhi[j] = fmax(dhi[j], w);
            }
        }
    }
    // IoU with the 2D box, and visibility (some corner in front, non-empty rect)
    let [b0, b1, b2, b3] = inp.rect;
    let area_b = (b2 - b0) * (b3 - b1);
    let iou = &mut iou[..n];
    for j in 0..n {
        let iw = fmax(fmin(r2[j], b2) - fmax(r0[j], b0), 0.0);
        let ih = fmax(fmin(r3[j], b3) - fmax(r1[j], b1), 0.0);
        let inter = iw * ih;
        let union = (r2[j] - r0[j]) * (r3[j] - r1[j]) + area_b - inter;
        let visible = (dhi[j] > 0.0) & (r2[j] > r0[j]) & (r3[j] > r1[j]) & (union > 0.0);
        iou[j] = if visible { inter / union } else { 0.0 };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_neg_is_accurate() {
        for i in 0..2000 {
            let x = -(i as f32) * 0.01;
            let (a, b) = (exp_neg(x), x.exp());
            assert!((a - b).abs() <= 3e-7 * b.max(1e-30), "{x}: {a} vs {b}");
        }
        assert_eq!(exp_neg(-200.0), exp_neg(-87.0));
    }
}

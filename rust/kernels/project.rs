//! The camera kernels: homogeneous projection of a chunk of points with the
//! crop's in-window mask, and the authors' clamp projection of a chunk of
//! boxes (`frustum.rs` and `project.rs` have the callers).

use crate::CORNER_SIGNS;

/// Pixel bounds of a projection mask: `u0 <= u < u1`, `v0 <= v < v1`, with
/// u0, v0 >= 0, tested as `u0 w <= a < u1 w` (no division), the minimum
/// camera depth, and bounds `[u_lo, u_hi) x [v_lo, v_hi)` tested exactly on
/// the divided `u = a / w`, `v = b / w`.
#[derive(Clone, Copy, Debug)]
pub struct Window {
    pub u0: f32,
    pub u1: f32,
    pub v0: f32,
    pub v1: f32,
    pub near: f32,
    pub u_lo: f32,
    pub u_hi: f32,
    pub v_lo: f32,
    pub v_hi: f32,
}

/// `project_chunk` plus `keep[i] = 1` where the point is in front
/// (w > near) and projects into the window, tested without a division:
/// `u0 w <= a < u1 w` and `v0 w <= b < v1 w` (with u0 = v0 = 0 and u1, v1 the
/// image size: on the image). Branch-free, so it vectorises.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub fn project_mask(
    p: &[f32; 12],
    (x, y, z): (&[f32], &[f32], &[f32]),
    win: Window,
    a: &mut [f32],
    b: &mut [f32],
    w: &mut [f32],
    keep: &mut [u8],
) {
    project_chunk(p, x, y, z, a, b, w);
    let n = keep.len().min(a.len()).min(b.len()).min(w.len());
    let Window {
        u0,
        u1,
        v0,
        v1,
        near,
        u_lo,
        u_hi,
        v_lo,
        v_hi,
    } = win;
    for i in 0..n {
        let (ai, bi, wi) = (a[i], b[i], w[i]);
        let (u, v) = (ai / wi, bi / wi);
        let on = (wi > near) & (ai >= u0 * wi) & (ai < u1 * wi) & (bi >= v0 * wi) & (bi < v1 * wi);
        keep[i] = (on & (u >= u_lo) & (u < u_hi) & (v >= v_lo) & (v < v_hi)) as u8;
        (a[i], b[i]) = (u, v);
    }
}

/// Homogeneous projection of a chunk of points: `a = u*w, b = v*w, w`.
/// Written for auto-vectorisation; `simd.rs` dispatches it per ISA.
#[inline(always)]
pub fn project_chunk(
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

/// (sin x, cos x) in f32 to ~1e-7 absolute for |x| < 1e4: Cody-Waite
/// reduction to [-pi/4, pi/4] and Cephes' minimax polynomials, branch-free
/// so that it vectorises (libm's sincos does not).
#[inline(always)]
pub fn sincos_f32(x: f32) -> (f32, f32) {
    let q = (x * std::f32::consts::FRAC_2_PI + 12_582_912.0) - 12_582_912.0; // round
    let r = ((x - q * 1.570_312_5) - q * 4.837_513e-4) - q * 7.549_789_4e-8;
    let z = r * r;
    let sp = ((-1.951_529_6e-4 * z + 8.332_161e-3) * z - 1.666_665_5e-1) * z * r + r;
    let cp = ((2.443_315_7e-5 * z - 1.388_731_6e-3) * z + 4.166_664_6e-2) * z * z - 0.5 * z + 1.0;
    let k = (q as i32) & 3;
    let (s, c) = if k & 1 == 1 { (cp, sp) } else { (sp, cp) };
    let s = if k & 2 == 2 { -s } else { s };
    let c = if (k + 1) & 2 == 2 { -c } else { c };
    (s, c)
}

#[inline(always)]
fn fmin(a: f32, b: f32) -> f32 {
    if a < b { a } else { b } // no NaN handling: inputs are checked finite
}

#[inline(always)]
fn fmax(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

/// The authors' clamp projection for a chunk of boxes in structure-of-arrays
/// form (`cols[c][j]` = column c of box j), all in f32 and laid out so that
/// LLVM vectorises across boxes; writes `x1, y1, x2, y2, visible` per box.
/// `scratch` holds 12 rows of per-box projected centre and half-axes.
#[inline(always)]
pub fn clamp_rects(
    cols: &[Vec<f32>; 7],
    p: &[f32; 12],
    wd: f32,
    ht: f32,
    out: &mut [Vec<f32>; 5],
    scratch: &mut [Vec<f32>; 13],
) {
    let n = cols[0].len();
    let [x, y, z, dx, dy, dz, h] = cols;
    let (x, y, z, dx, dy, dz, h) = (&x[..n], &y[..n], &z[..n], &dx[..n], &dy[..n], &dz[..n], &h[..n]);
    let [c0, c1, c2, x0, x1, x2, y0, y1, y2, z0, z1, z2, wmax] = scratch;
    let (c0, c1, c2) = (&mut c0[..n], &mut c1[..n], &mut c2[..n]);
    let (x0, x1, x2, y0, y1, y2) = (
        &mut x0[..n],
        &mut x1[..n],
        &mut x2[..n],
        &mut y0[..n],
        &mut y1[..n],
        &mut y2[..n],
    );
    let (z0, z1, z2, wmax) = (&mut z0[..n], &mut z1[..n], &mut z2[..n], &mut wmax[..n]);
    // projected centre and projected half-axes: projection is linear, so
    // corner = centre +- x-axis +- y-axis +- z-axis in image space too
    for j in 0..n {
        let (sn, cs) = sincos_f32(h[j]);
        let (ax, ay, az) = (0.5 * dx[j], 0.5 * dy[j], 0.5 * dz[j]);
        c0[j] = p[0] * x[j] + p[1] * y[j] + p[2] * z[j] + p[3];
        c1[j] = p[4] * x[j] + p[5] * y[j] + p[6] * z[j] + p[7];
        c2[j] = p[8] * x[j] + p[9] * y[j] + p[10] * z[j] + p[11];
        x0[j] = ax * (p[0] * cs + p[1] * sn);
        x1[j] = ax * (p[4] * cs + p[5] * sn);
        x2[j] = ax * (p[8] * cs + p[9] * sn);
        y0[j] = ay * (p[1] * cs - p[0] * sn);
        y1[j] = ay * (p[5] * cs - p[4] * sn);
        y2[j] = ay * (p[9] * cs - p[8] * sn);
        z0[j] = az * p[2];
        z1[j] = az * p[6];
        z2[j] = az * p[10];
    }
    let [o0, o1, o2, o3, vis] = out;
    let (o0, o1, o2, o3, vis) = (
        &mut o0[..n],
        &mut o1[..n],
        &mut o2[..n],
        &mut o3[..n],
        &mut vis[..n],
    );
    o0.fill(f32::INFINITY);
    o1.fill(f32::INFINITY);
    o2.fill(f32::NEG_INFINITY);
    o3.fill(f32::NEG_INFINITY);
    wmax.fill(f32::NEG_INFINITY);
    for [sx, sy, sz] in CORNER_SIGNS {
        let (sx, sy, sz) = (sx as f32, sy as f32, sz as f32);
        for j in 0..n {
            let a = c0[j] + sx * x0[j] + sy * y0[j] + sz * z0[j];
            let b = c1[j] + sx * x1[j] + sy * y1[j] + sz * z1[j];
            let w = c2[j] + sx * x2[j] + sy * y2[j] + sz * z2[j];
            let r = 1.0 / fmin(fmax(w, 1e-5), 1e5);
            let u = fmin(fmax(a * r, 0.0), wd);
            let v = fmin(fmax(b * r, 0.0), ht);
            o0[j] = fmin(o0[j], u);
            o1[j] = fmin(o1[j], v);
            o2[j] = fmax(o2[j], u);
            o3[j] = fmax(o3[j], v);
            wmax[j] = fmax(wmax[j], w);
        }
    }
    for j in 0..n {
        let ok = (wmax[j] > 0.0) & (o2[j] > o0[j]) & (o3[j] > o1[j]);
        let m = if ok { 1.0 } else { 0.0 };
        (o0[j], o1[j], o2[j], o3[j], vis[j]) = (o0[j] * m, o1[j] * m, o2[j] * m, o3[j] * m, m);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sincos_f32_is_accurate() {
        for i in -20000..20000 {
            let x = i as f32 * 1e-3 * 3.7;
            let (s, c) = sincos_f32(x);
            let (es, ec) = (x as f64).sin_cos();
            assert!(
                (s as f64 - es).abs() < 5e-7 && (c as f64 - ec).abs() < 5e-7,
                "{x}: {s} {c}"
            );
        }
    }
}

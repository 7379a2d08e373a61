//! Projection of points and boxes into a pinhole camera.
//!
//! `P` is the 3x4 lidar -> image matrix; a point X projects to
//! `(u, v) = (p0 X / p2 X, p1 X / p2 X)` and its camera depth is `w = p2 X`.

use crate::CORNER_SIGNS;
use crate::Proj;
use crate::boxes::{EDGES, row7};
use ndarray::ArrayView2;
use rayon::prelude::*;

/// How a 3D box becomes an image rectangle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Projection {
    /// Clip the box against the plane `w = near` first, project the clipped
    /// solid's vertices, then clip the rectangle to the image. A box partly
    /// behind the camera is not inflated.
    Clip { near: f64 },
    /// The authors' variant (FnP `calc_iou`): clamp each corner's depth to
    /// >= 1e-5, project, clamp u, v to the image, take min/max.
    Clamp,
}

/// Homogeneous projection of one point: (u*w, v*w, w).
#[inline]
pub fn apply(p: &Proj, x: f64, y: f64, z: f64) -> [f64; 3] {
    let r = |i: usize| p[(i, 0)] * x + p[(i, 1)] * y + p[(i, 2)] * z + p[(i, 3)];
    [r(0), r(1), r(2)]
}

/// The vertical focal length (px) of `p = K [R | t]`, up to `p`'s scale:
/// the rows of its left block are `m2 = fy r2 + cy r3` and `m3 = r3`
/// (`r2`, `r3` orthonormal), so `fy = |m2 x m3| / |m3|^2`. It is the pinhole
/// of `seek`'s depth window: an object `h` m tall at camera depth `d` is
/// `fy h / d` px tall on the image.
pub fn focal_y(p: &Proj) -> f64 {
    let row = |i: usize| nalgebra::Vector3::new(p[(i, 0)], p[(i, 1)], p[(i, 2)]);
    let (m2, m3) = (row(1), row(2));
    m2.cross(&m3).norm() / m3.norm_squared()
}

/// `(N, 3+C) -> (N * 3)` row-major `(u, v, depth)`; u = v = NaN where depth <= 0.
/// A result too large to allocate is [`crate::Error::NoMemory`].
pub fn project_points(points: ArrayView2<f32>, p: &Proj) -> Result<Vec<f32>, crate::Error> {
    const CHUNK: usize = 4096;
    let n = points.nrows();
    let len = n.saturating_mul(3);
    let mut out = crate::try_zeros(len, "project_points", || format!("the projections of {n} points"))?;
    out.par_chunks_mut(3 * CHUNK).enumerate().for_each(|(c, o)| {
        let (s, e) = (c * CHUNK, (c * CHUNK + o.len() / 3).min(n));
        let (mut x, mut y, mut z) = (vec![0f32; e - s], vec![0f32; e - s], vec![0f32; e - s]);
        crate::simd::xyz_rows(&points, s, e, (&mut x, &mut y, &mut z));
        for (k, uvd) in o.chunks_mut(3).enumerate() {
            let [a, b, w] = apply(p, x[k] as f64, y[k] as f64, z[k] as f64);
            let (u, v) = if w > 0.0 {
                (a / w, b / w)
            } else {
                (f64::NAN, f64::NAN)
            };
            uvd.copy_from_slice(&[u as f32, v as f32, w as f32]);
        }
    });
    Ok(out)
}

/// The image rectangle `[x1, y1, x2, y2]` of a box's corners, clipped to the
/// `width x height` image, or None if nothing of it is visible.
pub fn rect_of_corners(
    c: &[[f64; 3]; 8],
    p: &Proj,
    width: f64,
    height: f64,
    mode: Projection,
) -> Option<[f64; 4]> {
    rect_and_depths(c, p, width, height, mode).0
}

/// `rect_of_corners` plus the camera depth of each corner.
pub fn rect_and_depths(
    c: &[[f64; 3]; 8],
    p: &Proj,
    width: f64,
    height: f64,
    mode: Projection,
) -> (Option<[f64; 4]>, [f64; 8]) {
    let h: [[f64; 3]; 8] = c.map(|q| apply(p, q[0], q[1], q[2]));
    (rect_h(&h, width, height, mode), h.map(|q| q[2]))
}

fn rect_h(h: &[[f64; 3]; 8], width: f64, height: f64, mode: Projection) -> Option<[f64; 4]> {
    let (mut x1, mut y1, mut x2, mut y2) =
        (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
    let mut add = |u: f64, v: f64| {
        x1 = x1.min(u);
        y1 = y1.min(v);
        x2 = x2.max(u);
        y2 = y2.max(v);
    };
    match mode {
        Projection::Clamp => {
            if h.iter().all(|q| q[2] <= 0.0) {
                return None;
            }
            for q in h {
                let r = 1.0 / q[2].clamp(1e-5, 1e5);
                add((q[0] * r).clamp(0.0, width), (q[1] * r).clamp(0.0, height));
            }
        }
        Projection::Clip { near } => {
            // Vertices of (box ∩ {w >= near}): the corners in front plus the
            // points where edges cross the plane. w is affine in X, so the
            // crossing is a linear interpolation of the homogeneous coordinates.
            for q in h {
                if q[2] >= near {
                    let r = 1.0 / q[2];
                    add(q[0] * r, q[1] * r);
                }
            }
            for [a, b] in EDGES {
                let (qa, qb) = (h[a], h[b]);
                if (qa[2] - near) * (qb[2] - near) < 0.0 {
                    let t = (near - qa[2]) / (qb[2] - qa[2]);
                    let u = qa[0] + t * (qb[0] - qa[0]);
                    let v = qa[1] + t * (qb[1] - qa[1]);
                    add(u / near, v / near);
                }
            }
            if x1 > x2 {
                return None; // entirely behind the near plane
            }
            x1 = x1.clamp(0.0, width);
            x2 = x2.clamp(0.0, width);
            y1 = y1.clamp(0.0, height);
            y2 = y2.clamp(0.0, height);
        }
    }
    (x2 > x1 && y2 > y1).then_some([x1, y1, x2, y2])
}

/// Homogeneous projections of the 8 corners of box `b` (CORNER_SIGNS order).
///
/// Projection is linear, so `P [c + R s . d / 2; 1] = P [c; 1] + sum_k s_k
/// (d_k / 2) P R e_k`: three projected half-axes and the projected centre,
/// then additions only.
pub fn homog_corners(b: &[f64; 7], p: &Proj) -> [[f64; 3]; 8] {
    let (sn, cs) = b[6].sin_cos();
    let col = |v: [f64; 3], s: f64| -> [f64; 3] {
        std::array::from_fn(|i| s * (p[(i, 0)] * v[0] + p[(i, 1)] * v[1] + p[(i, 2)] * v[2]))
    };
    let h0 = apply(p, b[0], b[1], b[2]);
    let hx = col([cs, sn, 0.0], 0.5 * b[3]);
    let hy = col([-sn, cs, 0.0], 0.5 * b[4]);
    let hz = col([0.0, 0.0, 1.0], 0.5 * b[5]);
    CORNER_SIGNS.map(|[sx, sy, sz]| std::array::from_fn(|i| h0[i] + sx * hx[i] + sy * hy[i] + sz * hz[i]))
}

/// Columns in, rectangles out and scratch of `kernels::project::clamp_rects`.
type ClampBuffers = ([Vec<f32>; 7], [Vec<f32>; 5], [Vec<f32>; 13]);

/// `(M, 7) -> rects (M * 4), visible (M,)`. Invisible boxes get a zero rect.
pub fn project_boxes(
    boxes: ArrayView2<f32>,
    p: &Proj,
    width: f64,
    height: f64,
    mode: Projection,
) -> (Vec<f32>, Vec<bool>) {
    const CHUNK: usize = 1024;
    let m = boxes.nrows();
    let mut rects = vec![0f32; 4 * m];
    let mut vis = vec![false; m];
    if mode == Projection::Clamp {
        let pf = crate::frustum::proj_f32(p);
        rects
            .par_chunks_mut(4 * CHUNK)
            .zip(vis.par_chunks_mut(CHUNK))
            .enumerate()
            .for_each_init(
                // per-thread buffers: columns in, corners scratch, rectangles out
                || -> ClampBuffers { (Default::default(), Default::default(), Default::default()) },
                |(cols, out, scratch), (c, (r, v))| {
                    let n = v.len();
                    let rows = boxes.slice(ndarray::s![c * CHUNK..c * CHUNK + n, ..]);
                    for (k, col) in cols.iter_mut().enumerate() {
                        col.clear();
                        col.extend(rows.column(k).iter());
                    }
                    for b in out.iter_mut().chain(scratch.iter_mut()) {
                        b.resize(n, 0.0);
                    }
                    crate::simd::clamp_rects(cols, &pf, width as f32, height as f32, out, scratch);
                    for j in 0..n {
                        r[4 * j..4 * j + 4].copy_from_slice(&[out[0][j], out[1][j], out[2][j], out[3][j]]);
                        v[j] = out[4][j] > 0.0;
                    }
                },
            );
        return (rects, vis);
    }
    rects
        .par_chunks_mut(4 * CHUNK)
        .zip(vis.par_chunks_mut(CHUNK))
        .enumerate()
        .for_each(|(c, (r, v))| {
            for (k, (rk, vk)) in r.chunks_mut(4).zip(v.iter_mut()).enumerate() {
                let h = homog_corners(&row7(&boxes, c * CHUNK + k), p);
                if let Some(q) = rect_h(&h, width, height, mode) {
                    rk.copy_from_slice(&q.map(|x| x as f32));
                    *vk = true;
                }
            }
        });
    (rects, vis)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boxes::corners;

    /// Camera at the origin looking along +x (lidar), image 100 x 100, f = 50.
    fn cam() -> Proj {
        // camera axes: x_c = -y, y_c = -z, z_c = x
        Proj::new(50.0, -50.0, 0.0, 0.0, 50.0, 0.0, -50.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    }

    #[test]
    fn focal_y_of_a_rotated_scaled_camera() {
        assert!((focal_y(&cam()) - 50.0).abs() < 1e-12);
        // K (fx 700, fy 650, centre 320, 240) times a rotation about z and a
        // translation, the whole scaled by 3: the scale and the rotation drop out
        let k = nalgebra::Matrix3::new(700.0, 0.0, 320.0, 0.0, 650.0, 240.0, 0.0, 0.0, 1.0);
        let (s, c) = 0.3f64.sin_cos();
        let axes = nalgebra::Matrix3::new(-s, -c, 0.0, 0.0, 0.0, -1.0, c, -s, 0.0);
        let mut rt = Proj::zeros();
        rt.fixed_view_mut::<3, 3>(0, 0).copy_from(&axes);
        rt[(2, 3)] = 1.5;
        let p = (k * rt) * 3.0;
        assert!((focal_y(&p) - 650.0).abs() < 1e-9, "{}", focal_y(&p));
    }

    #[test]
    fn centred_box_projects_symmetrically() {
        let c = corners(&[10.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
        let r = rect_of_corners(&c, &cam(), 100.0, 100.0, Projection::Clip { near: 0.1 }).unwrap();
        // nearest face at depth 9: +-1 m -> 50 -+ 50/9
        let e = 50.0 / 9.0;
        for (a, b) in r.iter().zip([50.0 - e, 50.0 - e, 50.0 + e, 50.0 + e]) {
            assert!((a - b).abs() < 1e-9, "{r:?}");
        }
    }

    #[test]
    fn box_behind_camera_is_invisible_and_straddling_box_is_not_inflated() {
        let behind = corners(&[-10.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
        assert!(rect_of_corners(&behind, &cam(), 100.0, 100.0, Projection::Clip { near: 0.1 }).is_none());
        assert!(rect_of_corners(&behind, &cam(), 100.0, 100.0, Projection::Clamp).is_none());
        // a box around the camera's near plane covers the whole image when
        // clipped; the clamp variant squeezes its behind-camera corners to 0
        let around = corners(&[0.5, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0]);
        let clip = rect_of_corners(&around, &cam(), 100.0, 100.0, Projection::Clip { near: 0.1 });
        assert_eq!(clip, Some([0.0, 0.0, 100.0, 100.0]));
        let clamp = rect_of_corners(&around, &cam(), 100.0, 100.0, Projection::Clamp).unwrap();
        for (a, b) in clamp.iter().zip([0.0, 0.0, 70.0, 70.0]) {
            assert!((a - b).abs() < 1e-9, "{clamp:?}");
        }
    }

    #[test]
    fn homogeneous_corners_equal_projected_corners() {
        let b = [7.0, -2.0, 0.5, 4.0, 1.5, 1.7, 0.7];
        let h = homog_corners(&b, &cam());
        for (q, c) in h.iter().zip(corners(&b)) {
            let want = apply(&cam(), c[0], c[1], c[2]);
            for i in 0..3 {
                assert!((q[i] - want[i]).abs() < 1e-9, "{q:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn vectorised_clamp_matches_scalar() {
        let boxes = ndarray::array![
            [10.0f32, 1.0, 0.0, 4.0, 2.0, 1.5, 0.3],
            [0.5, 0.0, 0.0, 4.0, 2.0, 2.0, 2.0],
            [-10.0, 0.0, 0.0, 2.0, 2.0, 2.0, -1.0],
            [30.0, -20.0, 1.0, 1.0, 1.0, 1.0, 7.0]
        ];
        let (r, v) = project_boxes(boxes.view(), &cam(), 100.0, 100.0, Projection::Clamp);
        for i in 0..4 {
            let want = rect_of_corners(
                &corners(&row7(&boxes.view(), i)),
                &cam(),
                100.0,
                100.0,
                Projection::Clamp,
            );
            assert_eq!(v[i], want.is_some(), "box {i}");
            if let Some(w) = want {
                for k in 0..4 {
                    assert!(
                        (r[4 * i + k] as f64 - w[k]).abs() < 1e-3,
                        "box {i}: {r:?} vs {w:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn project_points_depth_and_nan_behind() {
        let pts = ndarray::array![[10.0f32, 0.0, 0.0], [-1.0, 0.0, 0.0]];
        let out = project_points(pts.view(), &cam()).unwrap();
        assert_eq!(&out[..3], &[50.0, 50.0, 10.0]);
        assert!(out[3].is_nan() && out[5] == -1.0);
    }
}

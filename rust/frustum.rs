//! Frustum cropping: the points whose projection falls inside a 2D box.
//!
//! A point belongs to box `[x1, y1, x2, y2]` when its camera depth is > `near`,
//! it lands on the image (`0 <= u < width`, `0 <= v < height`) and
//! `x1 <= u < x2`, `y1 <= v < y2` (half-open, as the authors' `on_box` mask).
//! All depths are kept: ground, occluders and background are in the frustum.

use crate::Proj;
use crate::project::apply;
use ndarray::ArrayView2;
use rayon::prelude::*;

/// The points of a sweep that project onto one camera's image.
pub struct OnImage {
    /// row index into the original points
    pub idx: Vec<u32>,
    pub u: Vec<f64>,
    pub v: Vec<f64>,
    /// camera depth (m)
    pub depth: Vec<f64>,
}

/// Project every point once and keep those in front of the camera and on the image.
pub fn on_image(points: &ArrayView2<f32>, p: &Proj, width: f64, height: f64, near: f64) -> OnImage {
    const CHUNK: usize = 8192;
    let n = points.nrows();
    let parts: Vec<Vec<(u32, f64, f64, f64)>> = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            (c * CHUNK..((c + 1) * CHUNK).min(n))
                .filter_map(|i| {
                    let [a, b, w] = apply(
                        p,
                        points[[i, 0]] as f64,
                        points[[i, 1]] as f64,
                        points[[i, 2]] as f64,
                    );
                    if w <= near {
                        return None;
                    }
                    let (u, v) = (a / w, b / w);
                    (u >= 0.0 && u < width && v >= 0.0 && v < height).then_some((i as u32, u, v, w))
                })
                .collect()
        })
        .collect();
    let total = parts.iter().map(Vec::len).sum();
    let mut out = OnImage {
        idx: Vec::with_capacity(total),
        u: Vec::with_capacity(total),
        v: Vec::with_capacity(total),
        depth: Vec::with_capacity(total),
    };
    for (i, u, v, w) in parts.into_iter().flatten() {
        out.idx.push(i);
        out.u.push(u);
        out.v.push(v);
        out.depth.push(w);
    }
    out
}

impl OnImage {
    /// Positions (into this struct's arrays) of the points inside `rect`, ascending.
    pub fn inside(&self, rect: [f64; 4]) -> Vec<usize> {
        let [x1, y1, x2, y2] = rect;
        (0..self.idx.len())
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
            img.inside(r)
                .into_iter()
                .map(|q| img.idx[q] as i64)
                .collect()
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
        let p = Proj::new(
            50.0, -50.0, 0.0, 0.0, 50.0, 0.0, -50.0, 0.0, 1.0, 0.0, 0.0, 0.0,
        );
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

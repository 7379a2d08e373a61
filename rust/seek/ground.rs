//! The ground under the seeker's candidates: the lowest LiDAR return per
//! 0.5 m bird's-eye-view cell, and the local ground height read off it (a low
//! quantile of the cells around a point).

use ndarray::ArrayView2;
use rayon::prelude::*;

/// numpy's default ("linear") quantile of `v` (reordered in place).
pub fn quantile(v: &mut [f64], q: f64) -> f64 {
    let n = v.len();
    let h = (n - 1) as f64 * q;
    let lo = h.floor() as usize;
    let (_, &mut a, rest) = v.select_nth_unstable_by(lo, f64::total_cmp);
    if lo + 1 >= n || h == lo as f64 {
        return a;
    }
    let b = rest.iter().copied().fold(f64::INFINITY, f64::min);
    a + (h - lo as f64) * (b - a)
}

/// Lowest LiDAR return per BEV cell, to read the local ground height from.
pub struct GroundGrid {
    x0: f64,
    y0: f64,
    nx: usize,
    ny: usize,
    zmin: Vec<f32>,
}

impl GroundGrid {
    pub const CELL: f64 = 0.5;

    pub fn new(points: &ArrayView2<f32>, half_extent: f64) -> Self {
        const CHUNK: usize = 1024;
        let n = (2.0 * half_extent / Self::CELL).ceil() as usize;
        let mut g = GroundGrid {
            x0: -half_extent,
            y0: -half_extent,
            nx: n,
            ny: n,
            zmin: Vec::new(),
        };
        // one grid per thread over its share of the rows, then the cell-wise
        // minimum: min is exact and order-free, so any split gives the same
        // grid (it was a serial pass over the sweep, a third of a KITTI seek
        // in ground mode)
        let rows = points.nrows();
        let shares = rayon::current_num_threads().clamp(1, rows.div_ceil(CHUNK).max(1));
        let per = rows.div_ceil(shares).next_multiple_of(CHUNK);
        let grid = &g;
        let mut grids: Vec<Vec<f32>> = (0..shares)
            .into_par_iter()
            .map(|t| {
                let mut zmin = vec![f32::INFINITY; n * n];
                let (mut x, mut y, mut z) = (vec![0f32; CHUNK], vec![0f32; CHUNK], vec![0f32; CHUNK]);
                let end = ((t + 1) * per).min(rows);
                let mut s = (t * per).min(rows);
                while s < end {
                    let e = (s + CHUNK).min(end);
                    let m = e - s;
                    crate::simd::xyz_rows(points, s, e, (&mut x[..m], &mut y[..m], &mut z[..m]));
                    for i in 0..m {
                        if let Some(k) = grid.cell(x[i] as f64, y[i] as f64) {
                            zmin[k] = zmin[k].min(z[i]);
                        }
                    }
                    s = e;
                }
                zmin
            })
            .collect();
        let mut zmin = grids.swap_remove(0);
        for other in &grids {
            zmin.par_chunks_mut(1 << 14)
                .zip(other.par_chunks(1 << 14))
                .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, &b)| *a = a.min(b)));
        }
        g.zmin = zmin;
        g
    }

    fn cell(&self, x: f64, y: f64) -> Option<usize> {
        // floor(v) >= 0 iff v >= 0, floor(v) < n iff v < n, and on [0, n)
        // truncation is floor: no libm floor call (the wheel's baseline x86-64
        // has no rounding instruction)
        let i = (x - self.x0) / Self::CELL;
        let j = (y - self.y0) / Self::CELL;
        (i >= 0.0 && j >= 0.0 && i < self.nx as f64 && j < self.ny as f64)
            .then(|| j as usize * self.nx + i as usize)
    }

    /// `ground_at(x, y, 2 m)`, memoised per grid cell in `cache`.
    pub fn ground_cached(
        &self,
        x: f64,
        y: f64,
        cache: &mut std::collections::HashMap<usize, Option<f64>>,
    ) -> Option<f64> {
        let k = self.cell(x, y)?;
        *cache.entry(k).or_insert_with(|| {
            let (i, j) = (k % self.nx, k / self.nx);
            let cx = self.x0 + (i as f64 + 0.5) * Self::CELL;
            let cy = self.y0 + (j as f64 + 0.5) * Self::CELL;
            self.ground_at(cx, cy, 2.0)
        })
    }

    /// Ground height near (x, y): the 20 % quantile of the lowest return of
    /// the cells within `radius`. Cells under an object hold its lowest
    /// visible point, cells around it the road, so a low quantile finds the
    /// road without trusting a single noisy return. None with < 4 cells seen.
    pub fn ground_at(&self, x: f64, y: f64, radius: f64) -> Option<f64> {
        let r = (radius / Self::CELL).ceil() as i64;
        let (ci, cj) = (
            ((x - self.x0) / Self::CELL).floor() as i64,
            ((y - self.y0) / Self::CELL).floor() as i64,
        );
        let mut z: Vec<f64> = Vec::new();
        for j in (cj - r).max(0)..=(cj + r).min(self.ny as i64 - 1) {
            for i in (ci - r).max(0)..=(ci + r).min(self.nx as i64 - 1) {
                let (dx, dy) = ((i - ci) as f64, (j - cj) as f64);
                if dx * dx + dy * dy > (r * r) as f64 {
                    continue;
                }
                let v = self.zmin[j as usize * self.nx + i as usize];
                if v.is_finite() {
                    z.push(v as f64);
                }
            }
        }
        (z.len() >= 4).then(|| quantile(&mut z, 0.2))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ground_grid_is_the_cell_minimum_for_any_thread_count() {
        let mut rnd = crate::test_rng(3);
        // 5000 points over +-12 m (some outside the +-10 m grid), 4 columns
        let pts = ndarray::Array2::from_shape_fn((5000, 4), |(_, c)| 24.0 * rnd() - 12.0 + c as f32);
        let grids: Vec<Vec<f32>> = [1, 2, 3]
            .map(|t| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap();
                pool.install(|| GroundGrid::new(&pts.view(), 10.0)).zmin
            })
            .into();
        let g = GroundGrid::new(&pts.view(), 10.0);
        let mut brute = vec![f32::INFINITY; g.nx * g.ny];
        for r in pts.outer_iter() {
            let (i, j) = (
                ((r[0] as f64 + 10.0) / 0.5).floor(),
                ((r[1] as f64 + 10.0) / 0.5).floor(),
            );
            if (0.0..40.0).contains(&i) && (0.0..40.0).contains(&j) {
                let k = j as usize * 40 + i as usize;
                brute[k] = brute[k].min(r[2]);
            }
        }
        assert_eq!((g.nx, g.ny), (40, 40));
        for z in &grids {
            assert_eq!(z, &brute);
        }
    }

    #[test]
    fn quantile_matches_numpy_linear() {
        let mut v = vec![4.0, 1.0, 3.0, 2.0];
        assert_eq!(quantile(&mut v, 0.0), 1.0);
        assert_eq!(quantile(&mut v, 1.0), 4.0);
        assert!((quantile(&mut v, 0.25) - 1.75).abs() < 1e-12);
        assert!((quantile(&mut v, 0.5) - 2.5).abs() < 1e-12);
        let mut one = vec![7.0];
        assert_eq!(quantile(&mut one, 0.25), 7.0);
    }
}

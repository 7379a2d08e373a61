//! The ground under the seeker's candidates: the lowest LiDAR return per
//! 0.5 m bird's-eye-view cell, and the local ground height read off it (a low
//! quantile of the cells around a point), capped by a plane fitted to the
//! low cells of the whole sweep.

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
///
/// The grid is the square `[-h, h]^2` around the sensor in cells of
/// [`CELL`](Self::CELL) m, `h` the half extent it is made for (the range gate
/// plus a margin) but at most [`MAX_HALF_EXTENT`](Self::MAX_HALF_EXTENT): a
/// huge range gate ("no gate") reads the ground within that distance and
/// takes no more memory than it. Only the window of cells that holds the
/// sweep's points is stored (cells without points never count, so this
/// changes no ground height), and the per-thread copies of the build stay
/// within [`BUILD_BUDGET`](Self::BUILD_BUDGET) cells in all.
pub struct GroundGrid {
    x0: f64,
    y0: f64,
    /// cells per side of the whole grid
    n: usize,
    /// the stored window: cells `i0..i0 + nx` by `j0..j0 + ny`
    i0: usize,
    j0: usize,
    nx: usize,
    ny: usize,
    zmin: Vec<f32>,
    /// `z = a x + b y + c` fitted to the sweep's ground cells (`fit_plane`)
    plane: Option<[f64; 3]>,
}

impl GroundGrid {
    pub const CELL: f64 = 0.5;
    /// Largest half extent of the grid (m).
    pub const MAX_HALF_EXTENT: f64 = 512.0;
    /// Grids up to this many cells are stored whole (no pass for the
    /// points' extent): a 0.5 m grid of +-128 m, which covers the default
    /// range gates.
    const WHOLE: usize = 1 << 18;
    /// Cells of all per-thread grids of a build together (at least one grid).
    pub const BUILD_BUDGET: usize = 1 << 22;
    /// How far (m) the local ground may rise above the sweep's plane: a curb, a
    /// gentle slope and the plane's own error. A local estimate higher than that
    /// read the object's own returns, not the road (far objects under sparse
    /// beams), and the plane is used instead.
    pub const PLANE_MARGIN: f64 = 0.3;
    /// Fewest ground cells for a plane (a 5 m x 5 m patch of road).
    const MIN_PLANE_CELLS: usize = 100;

    /// With `plane`, the sweep's ground plane is fitted too (`Params::ground_plane`).
    pub fn new(points: &ArrayView2<f32>, half_extent: f64, plane: bool) -> Self {
        let mut g = Self::build(points, half_extent, None);
        if plane {
            g.plane = g.fit_plane();
        }
        g
    }

    /// `new`, with the window of stored cells forced on (`Some(true)`) or off
    /// (`Some(false)`, the whole grid) for the tests; `None` chooses by size.
    fn build(points: &ArrayView2<f32>, half_extent: f64, window: Option<bool>) -> Self {
        const CHUNK: usize = 1024;
        let h = half_extent.min(Self::MAX_HALF_EXTENT);
        let n = (2.0 * h / Self::CELL).ceil() as usize;
        let mut g = GroundGrid {
            x0: -h,
            y0: -h,
            n,
            i0: 0,
            j0: 0,
            nx: n,
            ny: n,
            zmin: Vec::new(),
            plane: None,
        };
        if window.unwrap_or(n * n > Self::WHOLE) {
            (g.i0, g.j0, g.nx, g.ny) = g.window_of(points);
        }
        // one grid per thread over its share of the rows, then the cell-wise
        // minimum: min is exact and order-free, so any split gives the same
        // grid (it was a serial pass over the sweep, a third of a KITTI seek
        // in ground mode)
        let cells = g.nx * g.ny;
        let rows = points.nrows();
        let shares = rayon::current_num_threads()
            .clamp(1, rows.div_ceil(CHUNK).max(1))
            .min((Self::BUILD_BUDGET / cells.max(1)).max(1));
        let per = rows.div_ceil(shares).next_multiple_of(CHUNK);
        let grid = &g;
        let mut grids: Vec<Vec<f32>> = (0..shares)
            .into_par_iter()
            .map(|t| {
                let mut zmin = vec![f32::INFINITY; cells];
                let (mut x, mut y, mut z) = (vec![0f32; CHUNK], vec![0f32; CHUNK], vec![0f32; CHUNK]);
                let end = ((t + 1) * per).min(rows);
                let mut s = (t * per).min(rows);
                while s < end {
                    let e = (s + CHUNK).min(end);
                    let m = e - s;
                    crate::simd::xyz_rows(points, s, e, (&mut x[..m], &mut y[..m], &mut z[..m]));
                    for i in 0..m {
                        if let Some(k) = grid.cell(x[i] as f64, y[i] as f64).and_then(|c| grid.local(c)) {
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

    /// The ground plane of the sweep: least squares on the low cells (about the
    /// 30 % with the lowest minimum return), then three times on the cells within
    /// 0.25 m of the last plane. None with fewer than
    /// [`MIN_PLANE_CELLS`](Self::MIN_PLANE_CELLS) cells to fit.
    fn fit_plane(&self) -> Option<[f64; 3]> {
        let mut cells: Vec<[f64; 3]> = Vec::new();
        for (k, &z) in self.zmin.iter().enumerate() {
            if z.is_finite() {
                let (i, j) = (self.i0 + k % self.nx, self.j0 + k / self.nx);
                let x = self.x0 + (i as f64 + 0.5) * Self::CELL;
                let y = self.y0 + (j as f64 + 0.5) * Self::CELL;
                cells.push([x, y, z as f64]);
            }
        }
        if cells.len() < Self::MIN_PLANE_CELLS {
            return None;
        }
        // the starting set needs only a rough 30 % quantile: from at most ~4096 cells
        let stride = cells.len() / 4096 + 1;
        let mut zs: Vec<f64> = cells.iter().step_by(stride).map(|c| c[2]).collect();
        let low = quantile(&mut zs, 0.3);
        let (mut plane, _) = lstsq_plane(&cells, |c| c[2] <= low)?;
        for _ in 0..3 {
            let p = plane;
            let near = |c: &[f64; 3]| (c[2] - (p[0] * c[0] + p[1] * c[1] + p[2])).abs() < 0.25;
            match lstsq_plane(&cells, near) {
                Some((q, n)) if n >= Self::MIN_PLANE_CELLS => plane = q,
                _ => break,
            }
        }
        Some(plane)
    }

    /// The cells `(i0, j0, nx, ny)` between the points' lowest and highest
    /// cell on each axis, within the grid (empty when no point is on it).
    /// The cell of a coordinate is monotonic in it, so the cells of the
    /// extreme coordinates bound every point's cell.
    fn window_of(&self, points: &ArrayView2<f32>) -> (usize, usize, usize, usize) {
        const CHUNK: usize = 4096;
        let rows = points.nrows();
        let inf = f32::INFINITY;
        let (xlo, xhi, ylo, yhi) = (0..rows.div_ceil(CHUNK))
            .into_par_iter()
            .map(|c| {
                let (s, e) = (c * CHUNK, ((c + 1) * CHUNK).min(rows));
                let m = e - s;
                let (mut x, mut y, mut z) = (vec![0f32; m], vec![0f32; m], vec![0f32; m]);
                crate::simd::xyz_rows(points, s, e, (&mut x, &mut y, &mut z));
                let (x0, x1, _) = crate::simd::bounds(&x);
                let (y0, y1, _) = crate::simd::bounds(&y);
                (x0, x1, y0, y1)
            })
            .reduce(
                || (inf, -inf, inf, -inf),
                |a, b| (a.0.min(b.0), a.1.max(b.1), a.2.min(b.2), a.3.max(b.3)),
            );
        let n = self.n as f64;
        // the cell range [lo, hi] of coordinates [a, b], within [0, n)
        let span = |a: f32, b: f32, o: f64| -> (usize, usize) {
            let lo = ((a as f64 - o) / Self::CELL).max(0.0);
            let hi = ((b as f64 - o) / Self::CELL).min(n - 1.0);
            if lo.is_nan() || hi.is_nan() || lo > hi || hi < 0.0 || lo >= n {
                return (0, 0);
            }
            (lo as usize, hi as usize - lo as usize + 1)
        };
        let (i0, nx) = span(xlo, xhi, self.x0);
        let (j0, ny) = span(ylo, yhi, self.y0);
        if nx == 0 || ny == 0 {
            return (0, 0, 0, 0);
        }
        (i0, j0, nx, ny)
    }

    /// The cell `(i, j)` of the whole grid that holds (x, y), if any.
    fn cell(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        // floor(v) >= 0 iff v >= 0, floor(v) < n iff v < n, and on [0, n)
        // truncation is floor: no libm floor call (the wheel's baseline x86-64
        // has no rounding instruction)
        let i = (x - self.x0) / Self::CELL;
        let j = (y - self.y0) / Self::CELL;
        let n = self.n as f64;
        (i >= 0.0 && j >= 0.0 && i < n && j < n).then_some((i as usize, j as usize))
    }

    /// The index into `zmin` of cell `(i, j)`, if the window holds it.
    #[inline]
    fn local(&self, (i, j): (usize, usize)) -> Option<usize> {
        let (a, b) = (i.wrapping_sub(self.i0), j.wrapping_sub(self.j0));
        (a < self.nx && b < self.ny).then_some(b * self.nx + a)
    }

    /// `ground_at(x, y, 2 m)`, memoised per grid cell in `cache`.
    pub fn ground_cached(
        &self,
        x: f64,
        y: f64,
        cache: &mut std::collections::HashMap<(usize, usize), Option<f64>>,
    ) -> Option<f64> {
        let (i, j) = self.cell(x, y)?;
        *cache.entry((i, j)).or_insert_with(|| {
            let cx = self.x0 + (i as f64 + 0.5) * Self::CELL;
            let cy = self.y0 + (j as f64 + 0.5) * Self::CELL;
            self.ground_at(cx, cy, 2.0)
        })
    }

    /// Ground height near (x, y): the 20 % quantile of the lowest return of
    /// the cells within `radius`. Cells under an object hold its lowest
    /// visible point, cells around it the road, so a low quantile finds the
    /// road without trusting a single noisy return. None with < 4 cells seen
    /// (the plane is not extrapolated there: on the KITTI frames that put far
    /// boxes on the wrong ground). With a sweep plane (`fit_plane`) the height
    /// is at most the plane's plus [`PLANE_MARGIN`](Self::PLANE_MARGIN).
    pub fn ground_at(&self, x: f64, y: f64, radius: f64) -> Option<f64> {
        let r = (radius / Self::CELL).ceil() as i64;
        let (ci, cj) = (
            ((x - self.x0) / Self::CELL).floor() as i64,
            ((y - self.y0) / Self::CELL).floor() as i64,
        );
        // the cells outside the window hold no point: only the window is read
        let (i0, j0) = (self.i0 as i64, self.j0 as i64);
        let (i1, j1) = (i0 + self.nx as i64 - 1, j0 + self.ny as i64 - 1);
        let mut z: Vec<f64> = Vec::new();
        for j in cj.saturating_sub(r).max(j0)..=cj.saturating_add(r).min(j1) {
            for i in ci.saturating_sub(r).max(i0)..=ci.saturating_add(r).min(i1) {
                let (dx, dy) = ((i - ci) as f64, (j - cj) as f64);
                if dx * dx + dy * dy > (r as f64) * (r as f64) {
                    continue;
                }
                let v = self.zmin[(j - j0) as usize * self.nx + (i - i0) as usize];
                if v.is_finite() {
                    z.push(v as f64);
                }
            }
        }
        if z.len() < 4 {
            return None;
        }
        let local = quantile(&mut z, 0.2);
        // a local height above the sweep's plane by more than the margin read the
        // object's own returns (no road under sparse far beams): the plane's is used
        Some(self.plane.map_or(local, |p| {
            local.min(p[0] * x + p[1] * y + p[2] + Self::PLANE_MARGIN)
        }))
    }
}

/// Least-squares plane `z = a x + b y + c` through the points of `pts` that
/// `keep` keeps, and their number; None when they are fewer than 3 or
/// collinear. One pass of moments (coordinates are metres around the sensor,
/// so the products stay far from f64's precision limits), Cramer's rule.
fn lstsq_plane(pts: &[[f64; 3]], keep: impl Fn(&[f64; 3]) -> bool) -> Option<([f64; 3], usize)> {
    let mut m = [0f64; 9]; // n, x, y, z, xx, xy, yy, xz, yz
    for p in pts.iter().filter(|p| keep(p)) {
        let [x, y, z] = *p;
        let t = [1.0, x, y, z, x * x, x * y, y * y, x * z, y * z];
        m.iter_mut().zip(t).for_each(|(a, b)| *a += b);
    }
    let n = m[0];
    if n < 3.0 {
        return None;
    }
    let (mx, my, mz) = (m[1] / n, m[2] / n, m[3] / n);
    let (sxx, sxy, syy) = (m[4] / n - mx * mx, m[5] / n - mx * my, m[6] / n - my * my);
    let (sxz, syz) = (m[7] / n - mx * mz, m[8] / n - my * mz);
    let det = sxx * syy - sxy * sxy;
    if det <= 1e-9 * (sxx * syy).max(f64::MIN_POSITIVE) {
        return None;
    }
    let a = (sxz * syy - syz * sxy) / det;
    let b = (syz * sxx - sxz * sxy) / det;
    Some(([a, b, mz - a * mx - b * my], n as usize))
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
                pool.install(|| GroundGrid::new(&pts.view(), 10.0, true)).zmin
            })
            .into();
        let g = GroundGrid::new(&pts.view(), 10.0, true);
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
    fn the_window_changes_no_ground_height() {
        let mut rnd = crate::test_rng(5);
        // a patch of points away from the sensor, some off the +-10 m grid
        let pts = ndarray::Array2::from_shape_fn((3000, 3), |(_, c)| match c {
            0 => 3.0 + 9.0 * rnd(),
            1 => -6.0 + 8.0 * rnd(),
            _ => -1.8 + 0.5 * rnd(),
        });
        let mut whole = GroundGrid::build(&pts.view(), 10.0, Some(false));
        let mut win = GroundGrid::build(&pts.view(), 10.0, Some(true));
        (whole.plane, win.plane) = (whole.fit_plane(), win.fit_plane());
        assert!(whole.plane.is_some() && whole.plane == win.plane);
        assert!(
            win.nx * win.ny < whole.nx * whole.ny / 4,
            "{} x {}",
            win.nx,
            win.ny
        );
        let (mut c1, mut c2) = (Default::default(), Default::default());
        for a in 0..80 {
            for b in 0..80 {
                let (x, y) = (-15.0 + 0.37 * a as f64, -15.0 + 0.37 * b as f64);
                for r in [0.5, 1.0, 2.0, 3.3] {
                    assert_eq!(
                        whole.ground_at(x, y, r),
                        win.ground_at(x, y, r),
                        "({x}, {y}, {r})"
                    );
                }
                assert_eq!(
                    whole.ground_cached(x, y, &mut c1),
                    win.ground_cached(x, y, &mut c2)
                );
            }
        }
    }

    /// A sloped road from 3 to 35 m, and (optionally) a far object at x = 45 m
    /// whose returns start 0.8 m above the road with no road return around it.
    fn road_and_far_object(object: bool) -> ndarray::Array2<f32> {
        let mut r32 = crate::test_rng(11);
        let mut rnd = move || r32() as f64;
        let road = |x: f64, y: f64| 0.01 * x - 0.02 * y - 1.7;
        let mut rows: Vec<[f32; 3]> = (0..20_000)
            .map(|_| {
                let (x, y) = (3.0 + 32.0 * rnd(), -15.0 + 30.0 * rnd());
                [x as f32, y as f32, (road(x, y) + 0.02 * (rnd() - 0.5)) as f32]
            })
            .collect();
        if object {
            for _ in 0..400 {
                let (x, y) = (44.0 + 2.0 * rnd(), -1.0 + 2.0 * rnd());
                rows.push([x as f32, y as f32, (road(x, y) + 0.8 + 1.0 * rnd()) as f32]);
            }
        }
        ndarray::Array2::from_shape_fn((rows.len(), 3), |(r, c)| rows[r][c])
    }

    #[test]
    fn the_sweep_plane_is_the_road() {
        let g = GroundGrid::new(&road_and_far_object(true).view(), 60.0, true);
        let p = g.plane.expect("a plane");
        // cell centres, not the points, are fitted: 0.25 m of x is a 2.5 mm step
        assert!((p[0] - 0.01).abs() < 2e-3 && (p[1] + 0.02).abs() < 2e-3, "{p:?}");
        assert!((p[2] + 1.7).abs() < 0.03, "{p:?}");
        // too few cells: no plane, the local heights alone
        let few = ndarray::Array2::from_shape_fn((40, 3), |(r, c)| [r as f32 * 0.5, 0.0, -1.7][c]);
        assert!(GroundGrid::new(&few.view(), 60.0, true).plane.is_none());
    }

    #[test]
    fn a_far_object_without_road_around_it_stands_on_the_plane() {
        let with_road = GroundGrid::new(&road_and_far_object(true).view(), 60.0, true);
        let road_z = 0.01 * 45.0 - 1.7;
        let got = with_road.ground_at(45.0, 0.0, 2.0).unwrap();
        assert!((got - (road_z + GroundGrid::PLANE_MARGIN)).abs() < 0.05, "{got}");
        // on the road the local height is below the cap and stays
        let near = with_road.ground_at(20.0, 5.0, 2.0).unwrap();
        assert!((near - (0.01 * 20.0 - 0.1 - 1.7)).abs() < 0.06, "{near}");
        // the object alone (no plane): its own low returns, 0.8 m up
        let mut only = road_and_far_object(true);
        only.slice_mut(ndarray::s![..20_000, 2]).fill(f32::NAN);
        let alone = GroundGrid::new(&only.slice(ndarray::s![20_000.., ..]), 60.0, true);
        assert!(alone.plane.is_none());
        assert!(alone.ground_at(45.0, 0.0, 2.0).unwrap() > road_z + 0.75);
    }

    #[test]
    fn a_huge_extent_is_capped_and_windowed() {
        let pts = ndarray::array![[10.0f32, 0.0, -1.7], [12.0, 1.0, -1.6], [1e30, -1e30, 0.0]];
        for h in [1e4, 1e9, 1e19, f64::INFINITY] {
            let g = GroundGrid::new(&pts.view(), h, true);
            assert_eq!(g.n, 2048);
            assert!(g.nx * g.ny <= 2048 * 2048 && g.zmin.len() == g.nx * g.ny);
            assert!(g.ground_at(10.0, 0.0, 5.0).is_none()); // two cells only
        }
        // no point on the grid at all
        let far = ndarray::array![[1e6f32, 1e6, 0.0]];
        let g = GroundGrid::new(&far.view(), 1e9, true);
        assert_eq!(g.zmin.len(), 0);
        assert!(g.ground_at(0.0, 0.0, 2.0).is_none());
        assert!(g.ground_at(f64::MAX, -f64::MAX, 1e9).is_none());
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

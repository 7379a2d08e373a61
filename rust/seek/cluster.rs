//! The object's connected cluster of returns: the points linked within a
//! distance, and of their components the one a box holds most of. The fitting
//! stage (`seek::fit`) and the L-shape refinement (`seek::refine`) take their
//! object's returns from it.

/// Points bucketed in cubic cells of side `eps / sqrt(3)` (so that the points
/// of one cell are all linked), sorted by cell: the index of [`main_cluster`]
/// and [`bounded_component`]. Two points within `eps` lie at most two cells
/// apart on each axis.
struct Cells<'a> {
    pts: &'a [[f64; 3]],
    origin: [f64; 3],
    side: f64,
    eps2: f64,
    /// (cell key, point index), by key
    order: Vec<(u64, u32)>,
    /// the cells: (key, start, end) into `order`
    runs: Vec<(u64, usize, usize)>,
}

/// Cell coordinates use 21 bits per axis around the origin point.
const OFF: i64 = 1 << 20;

impl<'a> Cells<'a> {
    fn new(pts: &'a [[f64; 3]], origin: [f64; 3], eps: f64) -> Self {
        let mut grid = Cells {
            pts,
            origin,
            side: eps / 3f64.sqrt(),
            eps2: eps * eps,
            order: Vec::new(),
            runs: Vec::new(),
        };
        grid.order = pts
            .iter()
            .enumerate()
            .map(|(i, p)| (Self::pack(grid.cell(p)), i as u32))
            .collect();
        grid.order.sort_unstable();
        for (k, &(key, _)) in grid.order.iter().enumerate() {
            match grid.runs.last_mut() {
                Some(last) if last.0 == key => last.2 = k + 1,
                _ => grid.runs.push((key, k, k + 1)),
            }
        }
        grid
    }

    #[inline]
    fn cell(&self, p: &[f64; 3]) -> [i64; 3] {
        std::array::from_fn(|a| {
            (((p[a] - self.origin[a]) / self.side).floor() as i64).clamp(-OFF + 2, OFF - 3)
        })
    }

    #[inline]
    fn pack(c: [i64; 3]) -> u64 {
        ((c[0] + OFF) as u64) << 42 | ((c[1] + OFF) as u64) << 21 | (c[2] + OFF) as u64
    }

    #[inline]
    fn z_of(key: u64) -> i64 {
        (key & ((1 << 21) - 1)) as i64 - OFF
    }

    /// The point indices of cell `c`.
    #[inline]
    fn points(&self, c: usize) -> impl Iterator<Item = u32> + '_ {
        let (_, s, e) = self.runs[c];
        self.order[s..e].iter().map(|&(_, i)| i)
    }

    /// The cell holding point `i`.
    fn of_point(&self, i: usize) -> usize {
        let key = Self::pack(self.cell(&self.pts[i]));
        self.runs.partition_point(|r| r.0 < key)
    }

    /// Calls `f` with each cell at most two apart on each axis from cell `c`
    /// whose key is at least `min_key`, in key order within each x column,
    /// until `f` returns false (then false). x is the key's highest field: the
    /// cells dy, dz = -2..=2 of one dx lie in one run of the sorted keys (with
    /// the cells of other dz between).
    #[inline]
    fn each_near(&self, c: usize, min_key: u64, mut f: impl FnMut(usize) -> bool) -> bool {
        let c0 = self.cell(&self.pts[self.order[self.runs[c].1].1 as usize]);
        for dx in -2..=2 {
            let lo = Self::pack([c0[0] + dx, c0[1] - 2, c0[2] - 2]);
            let hi = Self::pack([c0[0] + dx, c0[1] + 2, c0[2] + 2]);
            let start = self.runs.partition_point(|r| r.0 < lo.max(min_key));
            for (k, r) in self.runs[start..].iter().enumerate() {
                if r.0 > hi {
                    break;
                }
                if (Self::z_of(r.0) - c0[2]).abs() <= 2 && !f(start + k) {
                    return false;
                }
            }
        }
        true
    }

    /// Whether one point of cell `a` is within `eps` of one of cell `b`.
    #[inline(always)]
    fn linked(&self, a: usize, b: usize) -> bool {
        let near = |i: u32, j: u32| {
            let (p, q) = (&self.pts[i as usize], &self.pts[j as usize]);
            (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2) <= self.eps2
        };
        self.points(a).any(|i| self.points(b).any(|j| near(i, j)))
    }
}

/// Indices (ascending) of the connected component (points linked when
/// closer than `eps`) with the most points inside the BEV footprint of `b`
/// (grown by 0.3 m); ties go to the larger component, then to the one whose
/// first point comes last.
///
/// The points are bucketed in cells ([`Cells`]); a union-find joins cells,
/// two cells as soon as one pair of their points is within `eps`. Dense
/// returns (thousands on a close car) cost a pass over the cells, not a
/// comparison of every pair.
pub fn main_cluster(pts: &[[f64; 3]], b: &[f64; 7], eps: f64) -> Vec<usize> {
    let n = pts.len();
    if n == 0 {
        return Vec::new();
    }
    let grid = Cells::new(pts, pts[0], eps);
    let cells = &grid.runs;
    let mut parent: Vec<u32> = (0..cells.len() as u32).collect();
    fn find(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            parent[i as usize] = parent[parent[i as usize] as usize];
            i = parent[i as usize];
        }
        i
    }
    for (ca, &(key, _, _)) in cells.iter().enumerate() {
        // each pair of cells once (the other's key above this one's)
        grid.each_near(ca, key + 1, |cb| {
            let (ra, rb) = (find(&mut parent, ca as u32), find(&mut parent, cb as u32));
            if ra != rb && grid.linked(ca, cb) {
                parent[ra.max(rb) as usize] = ra.min(rb);
            }
            true
        });
    }
    let (s, c) = b[6].sin_cos();
    let inside = |p: &[f64; 3]| {
        let (dx, dy) = (p[0] - b[0], p[1] - b[1]);
        (dx * c + dy * s).abs() <= 0.5 * b[3] + 0.3 && (-dx * s + dy * c).abs() <= 0.5 * b[4] + 0.3
    };
    // each point's component, named by its smallest point index
    let comp_of_cell: Vec<u32> = (0..cells.len() as u32).map(|k| find(&mut parent, k)).collect();
    let mut label = vec![0u32; n];
    let mut first = vec![u32::MAX; cells.len()];
    for (k, &r) in comp_of_cell.iter().enumerate() {
        for i in grid.points(k) {
            first[r as usize] = first[r as usize].min(i);
        }
    }
    for (k, &r) in comp_of_cell.iter().enumerate() {
        for i in grid.points(k) {
            label[i as usize] = first[r as usize];
        }
    }
    // per component: (points inside the footprint, size)
    let mut tally: Vec<(usize, usize)> = vec![(0, 0); n];
    for (i, &r) in label.iter().enumerate() {
        tally[r as usize].1 += 1;
        tally[r as usize].0 += inside(&pts[i]) as usize;
    }
    // the last of the best (components in the order of their first point)
    let best = (0..n)
        .filter(|&i| label[i] as usize == i)
        .max_by_key(|&i| tally[i])
        .unwrap_or(0);
    (0..n).filter(|&i| label[i] as usize == best).collect()
}

/// The connected component (points linked when closer than `eps`) of `pts`
/// that holds the points `seed` (indices into `pts`, one component), grown
/// outward from them breadth first; indices ascending. None as soon as its
/// extent in bird's-eye view along one of four directions (0, 45, 90 and 135
/// degrees) exceeds `max_extent`: a component larger than any object it may
/// be is left at the points it had reached (a wall, a row of parked cars), so
/// that it costs no more than an object does.
///
/// The search goes cell by cell ([`Cells`]), a cell joining as soon as one
/// of its points is within `eps` of a point of a cell already in.
pub fn bounded_component(pts: &[[f64; 3]], seed: &[usize], eps: f64, max_extent: f64) -> Option<Vec<usize>> {
    let Some(&first) = seed.first() else {
        return Some(Vec::new());
    };
    let grid = Cells::new(pts, pts[first], eps);
    let d = std::f64::consts::FRAC_1_SQRT_2;
    let dirs = [[1.0, 0.0], [d, d], [0.0, 1.0], [-d, d]];
    let (mut lo, mut hi) = ([f64::INFINITY; 4], [f64::NEG_INFINITY; 4]);
    let mut joined = vec![false; grid.runs.len()];
    let mut queue: Vec<usize> = Vec::new();
    // a cell joins; false once its points widen the extents past the bound
    let mut join = |c: usize, joined: &mut [bool], queue: &mut Vec<usize>| -> bool {
        joined[c] = true;
        queue.push(c);
        grid.points(c).all(|i| {
            let p = &pts[i as usize];
            (0..4).all(|k| {
                let v = p[0] * dirs[k][0] + p[1] * dirs[k][1];
                (lo[k], hi[k]) = (lo[k].min(v), hi[k].max(v));
                hi[k] - lo[k] <= max_extent
            })
        })
    };
    for &i in seed {
        let c = grid.of_point(i);
        if !joined[c] && !join(c, &mut joined, &mut queue) {
            return None;
        }
    }
    let mut head = 0;
    while head < queue.len() {
        let ca = queue[head];
        head += 1;
        let within = grid.each_near(ca, 0, |cb| {
            joined[cb] || !grid.linked(ca, cb) || join(cb, &mut joined, &mut queue)
        });
        if !within {
            return None;
        }
    }
    let mut out: Vec<usize> = queue
        .iter()
        .flat_map(|&c| grid.points(c).map(|i| i as usize))
        .collect();
    out.sort_unstable();
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn main_cluster_keeps_the_object_the_box_holds() {
        // two blobs 2 m apart, each a chain of points 0.3 m apart; the box sits on the second
        let mut pts: Vec<[f64; 3]> = (0..10).map(|k| [10.0 + 0.3 * k as f64, 0.0, 0.0]).collect();
        pts.extend((0..6).map(|k| [15.0 + 0.3 * k as f64, 0.0, 0.0]));
        let b = [15.7, 0.0, 0.0, 2.0, 1.0, 1.5, 0.0];
        assert_eq!(main_cluster(&pts, &b, 0.5), (10..16).collect::<Vec<_>>());
        // links reach across cells: a chain crossing many cell borders is one component
        let chain: Vec<[f64; 3]> = (0..40)
            .map(|k| [0.37 * k as f64, 0.11 * k as f64, -0.05 * k as f64])
            .collect();
        let b = [7.0, 2.0, -1.0, 20.0, 10.0, 5.0, 0.0];
        assert_eq!(main_cluster(&chain, &b, 0.5).len(), 40);
        assert!(main_cluster(&[], &b, 0.5).is_empty());
    }

    #[test]
    fn bounded_component_grows_from_its_seed_and_stops_at_its_bound() {
        // a chain 0.3 m apart (12 m long), a blob 2 m beyond its end
        let mut pts: Vec<[f64; 3]> = (0..41).map(|k| [10.0 + 0.3 * k as f64, 5.0, 0.0]).collect();
        pts.extend((0..5).map(|k| [24.0 + 0.1 * k as f64, 5.0, 0.0]));
        let chain: Vec<usize> = (0..41).collect();
        assert_eq!(bounded_component(&pts, &[3, 4], 0.5, 15.0), Some(chain.clone()));
        // a seed anywhere on the chain gives the chain
        assert_eq!(bounded_component(&pts, &[40], 0.5, 15.0), Some(chain));
        // longer than the bound: none
        assert_eq!(bounded_component(&pts, &[3], 0.5, 10.0), None);
        // the diagonal directions bound it too: a chain at 45 degrees, 12 m long
        let diag: Vec<[f64; 3]> = (0..41)
            .map(|k| [0.212 * k as f64, 0.212 * k as f64, 0.0])
            .collect();
        assert_eq!(bounded_component(&diag, &[0], 0.5, 10.0), None);
        assert_eq!(
            bounded_component(&diag, &[0], 0.5, 12.5).map(|c| c.len()),
            Some(41)
        );
        // the blob alone
        assert_eq!(
            bounded_component(&pts, &[43], 0.5, 15.0),
            Some((41..46).collect())
        );
        assert_eq!(bounded_component(&pts, &[], 0.5, 15.0), Some(Vec::new()));
    }

    #[test]
    fn bounded_component_agrees_with_brute_force() {
        let mut rng = crate::test_rng(987);
        let mut rnd = || rng() as f64;
        for trial in 0..30 {
            let spread = [0.5, 2.0, 6.0][trial % 3];
            let pts: Vec<[f64; 3]> = (0..80).map(|_| [rnd() * spread, rnd() * spread, rnd()]).collect();
            let label = brute_force(&pts, 0.5);
            let seed = (rnd() * 80.0) as usize;
            let want: Vec<usize> = (0..pts.len()).filter(|&i| label[i] == label[seed]).collect();
            assert_eq!(
                bounded_component(&pts, &[seed], 0.5, 100.0),
                Some(want),
                "trial {trial}"
            );
        }
    }

    /// The components of every pair within eps, found the slow way.
    fn brute_force(pts: &[[f64; 3]], eps: f64) -> Vec<usize> {
        let n = pts.len();
        let mut label: Vec<usize> = (0..n).collect();
        loop {
            let mut changed = false;
            for i in 0..n {
                for j in 0..n {
                    let d2: f64 = (0..3).map(|a| (pts[i][a] - pts[j][a]).powi(2)).sum();
                    if d2 <= eps * eps && label[j] > label[i] {
                        label[j] = label[i];
                        changed = true;
                    }
                }
            }
            if !changed {
                return label;
            }
        }
    }

    #[test]
    fn main_cluster_agrees_with_brute_force() {
        // a small linear congruential generator: random clouds, clumped and sparse
        let mut state = 12345u64;
        let mut rnd = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for trial in 0..30 {
            let spread = [0.5, 2.0, 6.0][trial % 3];
            let pts: Vec<[f64; 3]> = (0..80).map(|_| [rnd() * spread, rnd() * spread, rnd()]).collect();
            let b = [rnd() * spread, rnd() * spread, 0.5, 1.0, 1.0, 1.0, rnd()];
            let label = brute_force(&pts, 0.5);
            let (s, c) = b[6].sin_cos();
            let inside = |p: &[f64; 3]| {
                let (dx, dy) = (p[0] - b[0], p[1] - b[1]);
                (dx * c + dy * s).abs() <= 0.5 * b[3] + 0.3 && (-dx * s + dy * c).abs() <= 0.5 * b[4] + 0.3
            };
            let best = (0..pts.len())
                .filter(|&i| label[i] == i)
                .max_by_key(|&r| {
                    let members = (0..pts.len()).filter(|&i| label[i] == r);
                    (
                        members.clone().filter(|&i| inside(&pts[i])).count(),
                        members.count(),
                    )
                })
                .unwrap();
            let want: Vec<usize> = (0..pts.len()).filter(|&i| label[i] == best).collect();
            assert_eq!(main_cluster(&pts, &b, 0.5), want, "trial {trial}");
        }
    }
}

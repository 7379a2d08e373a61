//! The object's connected cluster of returns: the points linked within a
//! distance, and of their components the one a box holds most of. The fitting
//! stage (`seek::fit`) and the L-shape refinement (`seek::refine`) take their
//! object's returns from it.

/// Indices (ascending) of the connected component (points linked when
/// closer than `eps`) with the most points inside the BEV footprint of `b`
/// (grown by 0.3 m); ties go to the larger component, then to the one whose
/// first point comes last.
///
/// The points are bucketed in cubic cells of side `eps / sqrt(3)`, so that
/// the points of one cell are all linked; a union-find joins cells, two
/// cells (at most two cells apart on each axis) as soon as one pair of
/// their points is within `eps`. Dense returns (thousands on a close car)
/// cost a pass over the cells, not a comparison of every pair.
pub fn main_cluster(pts: &[[f64; 3]], b: &[f64; 7], eps: f64) -> Vec<usize> {
    let n = pts.len();
    if n == 0 {
        return Vec::new();
    }
    // cells of 21 bits per axis around the first point
    const OFF: i64 = 1 << 20;
    let side = eps / 3f64.sqrt();
    let origin = pts[0];
    let cell = |p: &[f64; 3]| -> [i64; 3] {
        std::array::from_fn(|a| (((p[a] - origin[a]) / side).floor() as i64).clamp(-OFF + 2, OFF - 3))
    };
    let pack = |c: [i64; 3]| ((c[0] + OFF) as u64) << 42 | ((c[1] + OFF) as u64) << 21 | (c[2] + OFF) as u64;
    let mut order: Vec<(u64, u32)> = pts
        .iter()
        .enumerate()
        .map(|(i, p)| (pack(cell(p)), i as u32))
        .collect();
    order.sort_unstable();
    // the cells: (key, start, end) into `order`
    let mut cells: Vec<(u64, usize, usize)> = Vec::new();
    for (k, &(key, _)) in order.iter().enumerate() {
        match cells.last_mut() {
            Some(last) if last.0 == key => last.2 = k + 1,
            _ => cells.push((key, k, k + 1)),
        }
    }
    let mut parent: Vec<u32> = (0..cells.len() as u32).collect();
    fn find(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            parent[i as usize] = parent[parent[i as usize] as usize];
            i = parent[i as usize];
        }
        i
    }
    let eps2 = eps * eps;
    let near = |i: u32, j: u32| {
        let (p, q) = (&pts[i as usize], &pts[j as usize]);
        (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2) <= eps2
    };
    for (ca, &(key, s0, e0)) in cells.iter().enumerate() {
        let c0 = cell(&pts[order[s0].1 as usize]);
        for dx in -2..=2 {
            for dy in -2..=2 {
                // z is the key's lowest field: the cells dz = -2..=2 of one
                // (dx, dy) column are one run of the sorted keys
                let lo = pack([c0[0] + dx, c0[1] + dy, c0[2] - 2]);
                let hi = pack([c0[0] + dx, c0[1] + dy, c0[2] + 2]);
                let start = cells.partition_point(|c| c.0 < lo.max(key + 1));
                for (cb, &(other, s1, e1)) in cells.iter().enumerate().skip(start) {
                    // each pair of cells once (other > key)
                    if other > hi {
                        break;
                    }
                    let (ra, rb) = (find(&mut parent, ca as u32), find(&mut parent, cb as u32));
                    if ra == rb {
                        continue;
                    }
                    let linked = order[s0..e0]
                        .iter()
                        .any(|&(_, i)| order[s1..e1].iter().any(|&(_, j)| near(i, j)));
                    if linked {
                        parent[ra.max(rb) as usize] = ra.min(rb);
                    }
                }
            }
        }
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
    for (k, &(_, s0, e0)) in cells.iter().enumerate() {
        let r = comp_of_cell[k] as usize;
        for &(_, i) in &order[s0..e0] {
            first[r] = first[r].min(i);
        }
    }
    for (k, &(_, s0, e0)) in cells.iter().enumerate() {
        let r = comp_of_cell[k] as usize;
        for &(_, i) in &order[s0..e0] {
            label[i as usize] = first[r];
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

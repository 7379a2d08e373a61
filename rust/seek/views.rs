//! One object, two cameras: an object in the overlap of two cameras' fields
//! of view has a 2D box in each, each cut by its image's border, and each
//! frustum holds only its part of the object, so the two boxes found for it
//! differ. The LiDAR returns tell which 2D boxes are one object (counted by
//! `exclusive::shared`): a return that
//! projects inside a box of one camera and inside a box of the other lies in
//! both frustums, on the one object both boxes see. Such pairs are matched
//! greedily by the returns they share (same class, different cameras, at
//! least one of the two cut by its border), and both get the one of their two
//! boxes whose projections explain both 2D boxes best (the sum of its
//! projected IoU with each): one object, one box.

/// The pairs `(a, b)` of 2D boxes that are one object, from `shared(a, b)`,
/// the number of returns inside both (0 for boxes that may not pair), over the
/// boxes `0..n`: the pair with the most shared returns first, each box in one
/// pair at most, a pair sharing fewer than `min_shared` returns never.
pub fn pairs(n: usize, shared: impl Fn(usize, usize) -> usize, min_shared: usize) -> Vec<(usize, usize)> {
    let mut cand: Vec<(usize, usize, usize)> = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            let s = shared(a, b);
            if s >= min_shared.max(1) {
                cand.push((s, a, b));
            }
        }
    }
    // most shared first; ties by index, for one answer whatever the thread count
    cand.sort_unstable_by(|x, y| y.0.cmp(&x.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    let mut used = vec![false; n];
    let mut out = Vec::new();
    for (_, a, b) in cand {
        if !used[a] && !used[b] {
            used[a] = true;
            used[b] = true;
            out.push((a, b));
        }
    }
    out
}

/// Which of a pair's two boxes explains both 2D boxes: `explains[c][v]` is the
/// projected IoU of candidate `c` (0: the first box's, 1: the second's) with
/// the 2D box of view `v`. The first wins ties (it is already its own).
pub fn choose(explains: [[f64; 2]; 2]) -> usize {
    let s = explains.map(|e| e[0] + e[1]);
    usize::from(s[1] > s[0])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_go_by_the_most_shared_returns_one_pair_a_box() {
        // 0-1 share 5, 0-2 share 8, 1-3 share 2, 2-3 share 1
        let table = |a: usize, b: usize| match (a, b) {
            (0, 1) => 5,
            (0, 2) => 8,
            (1, 3) => 2,
            (2, 3) => 1,
            _ => 0,
        };
        assert_eq!(pairs(4, table, 1), vec![(0, 2), (1, 3)]);
        // a floor of 3 shared returns drops 1-3
        assert_eq!(pairs(4, table, 3), vec![(0, 2)]);
        // nothing shared, nothing paired; a floor of 0 still needs one return
        assert_eq!(pairs(4, |_, _| 0, 0), vec![]);
        assert_eq!(pairs(0, table, 1), vec![]);
    }

    #[test]
    fn ties_break_by_index() {
        assert_eq!(pairs(3, |_, _| 4, 1), vec![(0, 1)]);
    }

    #[test]
    fn the_box_that_explains_both_views_wins() {
        // the second box fits its own view better but the first view far worse
        assert_eq!(choose([[0.8, 0.5], [0.3, 0.7]]), 0);
        assert_eq!(choose([[0.6, 0.1], [0.5, 0.7]]), 1);
        assert_eq!(choose([[0.5, 0.5], [0.5, 0.5]]), 0);
    }
}

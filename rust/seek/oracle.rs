//! The Greedy Box Oracle (FnP paper section 3.2): the score of every
//! candidate that passed the gates, the choice of the best one and its
//! tie-break, and the free-space re-ranking of the best few.
//!
//! ```text
//! score_i = density_weight * w * n_i / max_j n_j + iou_weight * IoU_i
//! w = max_j n_j / (max_j n_j + density_pseudo_count)   (1 when the count is 0)
//! ```
//!
//! The weight `w` (`Params::density_pseudo_count`, 0 in the authors'
//! preset) gives the density its say by the evidence behind it: where the
//! best candidate holds a handful of returns (a far car under 32 beams, often
//! an occluder's), which candidate holds the most of them says little, and the
//! projected IoU, which the 2D box's size pins to a depth, decides more.
//!
//! `n_i` is the frustum's object points inside candidate i (the density),
//! `IoU_i` that of its projection with the 2D box. The maximum in the
//! normalisation and the choice are taken over the grid's own depth steps:
//! the extra steps of the deeper free-space window (`Cand::extra`) can only
//! win through [`free_space_rerank`], so that without free-space evidence the
//! oracle picks exactly the box the grid alone would.

use super::freespace::crossings;
use super::params::Params;

/// A candidate that passed the range and IoU gates, as the oracle sees it.
/// (Its inside-test constants and depth window are kept beside it, in the
/// search's scratch buffers, for the density count.)
pub struct Cand {
    /// gravity centre (m, LiDAR frame)
    pub centre: [f32; 3],
    /// its shape (heading x scale) in the anchor's `ShapeSet`
    pub shape: usize,
    /// IoU of its projection with the 2D box
    pub iou: f64,
    /// a step of the deeper free-space window, beyond the grid's far face
    pub extra: bool,
    /// height of its projection over the 2D box's height (both clipped to
    /// the image); NaN where the projection does not give it (`clamp`)
    pub height_ratio: f64,
}

/// Candidates the free-space check looks at (by oracle score; the others
/// cannot win), and the rays it casts at most (an even subset).
pub const FS_TOP: usize = 64;
pub const FS_RAYS: usize = 128;

/// Scores within this of the best count as ties (the first one wins), so
/// that boxes that are the same shape (a square footprint turned by 90
/// degrees, or headings 0 and pi) do not flip on float rounding.
pub const TIE: f64 = 1e-6;

/// The oracle's scores of `cands` (their densities `counts`), and the
/// density normaliser `max n` over the grid's own steps (over all when
/// every candidate is an extra one).
pub fn scores(cands: &[Cand], counts: &[u32], height_sigma: Option<f64>, prm: &Params) -> (Vec<f64>, f64) {
    let any_own = cands.iter().any(|c| !c.extra);
    let cmax = cands
        .iter()
        .zip(counts)
        .filter(|(c, _)| !c.extra || !any_own)
        .map(|(_, &n)| n)
        .max()
        .unwrap_or(0) as f64;
    // a frustum whose best candidate holds few returns gives the count little say
    let n0 = prm.density_pseudo_count;
    let dw = prm.density_weight * if n0 > 0.0 { cmax / (cmax + n0) } else { 1.0 };
    let hw = prm.height_weight;
    let scores = cands
        .iter()
        .zip(counts)
        .map(|(c, &n)| {
            let h = height_sigma.map_or(0.0, |s| height_term(c.height_ratio, s));
            dw * n as f64 / (cmax + 1e-8) + prm.iou_weight * c.iou + hw * h
        })
        .collect();
    (scores, cmax)
}

/// The pinhole's depth cue, in [0, 1]: an object of height H at camera depth
/// d is about f H / d pixels high, so a candidate too near or too far
/// projects taller or shorter than its 2D box by the ratio of the depths.
/// With the class's heights spread by a relative `sigma` (the size prior's
/// height spread, with the 2D box's own noise added in quadrature), the
/// log of the height ratio is about normal: the term is its likelihood,
/// `exp(-0.5 (ln ratio / sigma)^2)`, 1 at a ratio of 1. The projected IoU
/// reads the same cue only weakly (a box 10 % too far still has IoU 0.83);
/// this term reads it on the scale the prior allows. 0 for a ratio that is
/// not a positive number.
pub fn height_term(ratio: f64, sigma: f64) -> f64 {
    if !(ratio > 0.0 && ratio.is_finite()) || sigma <= 0.0 {
        return 0.0;
    }
    let z = ratio.ln() / sigma;
    (-0.5 * z * z).exp()
}

/// The height term's relative spread for a class whose prior height is
/// `mean` with spread `spread` (m), 2D boxes of relative height noise
/// `noise`; None (no term) where the prior has no height spread or the
/// term is off.
pub fn height_sigma(mean: f64, spread: f64, prm: &Params) -> Option<f64> {
    (prm.height_weight > 0.0 && spread > 0.0 && mean > 0.0)
        .then(|| ((spread / mean).powi(2) + prm.height_noise.powi(2)).sqrt())
}

/// The grid's choice: the first candidate of the grid's own steps whose score
/// is within [`TIE`] of their best.
pub fn choose(cands: &[Cand], scores: &[f64]) -> usize {
    let all_extra = cands.iter().all(|c| c.extra);
    let own = |k: usize| !cands[k].extra || all_extra;
    let top = (0..scores.len())
        .filter(|&k| own(k))
        .map(|k| scores[k])
        .fold(f64::NEG_INFINITY, f64::max);
    (0..scores.len())
        .position(|k| own(k) && scores[k] >= top - TIE)
        .unwrap_or(0)
}

/// The free-space re-ranking of the grid's best candidates: among the
/// [`FS_TOP`] best by oracle score, the one with the best
/// `score - free_space_weight * f / max n` (f: rays that cross its core and
/// end behind it, [`crossings`]) replaces the grid's choice `best` only if it
/// also scores higher than `best` does with that penalty and is crossed by
/// fewer rays, by at least 1 % of `best`'s count: the check acts on evidence
/// against the grid's box, never on the count alone.
///
/// `boxes` are the candidates as `[x, y, z, dx, dy, dz, heading]`, `rays`
/// the end points of every frustum return (road included).
pub fn free_space_rerank(
    boxes: &[[f64; 7]],
    scores: &[f64],
    counts: &[u32],
    cmax: f64,
    best: usize,
    rays: &[[f32; 3]],
    prm: &Params,
) -> usize {
    let step = rays.len().div_ceil(FS_RAYS).max(1);
    let sub: Vec<[f32; 3]> = rays.iter().step_by(step).copied().collect();
    let weight = rays.len() as f64 / sub.len().max(1) as f64;
    let crossed = |k: usize| crossings(&sub, &boxes[k], prm.free_space_core) as f64 * weight;
    let penalised = |k: usize, f: f64| scores[k] - prm.free_space_weight * f / (cmax + 1e-8);
    let mut order: Vec<usize> = (0..scores.len()).collect();
    if order.len() > FS_TOP {
        order.select_nth_unstable_by(FS_TOP - 1, |&a, &b| {
            scores[b].total_cmp(&scores[a]).then(a.cmp(&b))
        });
        order.truncate(FS_TOP);
    }
    order.sort_unstable();
    let f_best = crossed(best);
    let mut pick = (best, penalised(best, f_best), f_best);
    for &k in &order {
        let f = crossed(k);
        let s = penalised(k, f);
        if s > pick.1 + 1e-9 {
            pick = (k, s, f);
        }
    }
    if pick.0 != best && pick.2 < f_best - 0.01 * (counts[best] as f64).max(1.0) {
        pick.0
    } else {
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(iou: f64, extra: bool) -> Cand {
        Cand {
            centre: [0.0; 3],
            shape: 0,
            iou,
            extra,
            height_ratio: f64::NAN,
        }
    }

    #[test]
    fn scores_normalise_over_the_grids_own_steps() {
        let prm = Params {
            density_pseudo_count: 0.0,
            ..Params::default()
        };
        let cands = [cand(0.5, false), cand(0.6, false), cand(0.9, true)];
        let (s, cmax) = scores(&cands, &[10, 5, 40], None, &prm);
        assert_eq!(cmax, 10.0, "the extra step's 40 is not the normaliser");
        assert!((s[0] - (1.0 + 0.5)).abs() < 1e-6);
        assert!((s[1] - (0.5 + 0.6)).abs() < 1e-6);
        // the extra candidate scores above 1 + 1 but is never the grid's choice
        assert!(s[2] > s[0]);
        assert_eq!(choose(&cands, &s), 0);
        // every candidate extra: they normalise and choose among themselves
        let extra = [cand(0.5, true), cand(0.6, true)];
        let (s, cmax) = scores(&extra, &[4, 8], None, &prm);
        assert_eq!(cmax, 8.0);
        assert_eq!(choose(&extra, &s), 1);
    }

    #[test]
    fn few_returns_give_the_count_little_say() {
        // two candidates: the first holds the frustum's 2 returns, the second
        // none but projects onto the 2D box far better
        let cands = [cand(0.4, false), cand(0.9, false)];
        let off = Params {
            density_pseudo_count: 0.0,
            ..Params::default()
        };
        let on = Params {
            density_pseudo_count: 10.0,
            ..Params::default()
        };
        let (s, _) = scores(&cands, &[2, 0], None, &off);
        assert_eq!(choose(&cands, &s), 0, "count alone: 1 + 0.4 beats 0.9");
        let (s, _) = scores(&cands, &[2, 0], None, &on);
        assert!((s[0] - (2.0 / 12.0 + 0.4)).abs() < 1e-6);
        assert_eq!(choose(&cands, &s), 1, "2 returns weigh 2/12: the IoU decides");
        // with many returns the count keeps nearly its full weight
        let (s, _) = scores(&cands, &[200, 0], None, &on);
        assert!((s[0] - (200.0 / 210.0 + 0.4)).abs() < 1e-6);
        assert_eq!(choose(&cands, &s), 0);
    }

    #[test]
    fn the_height_term_is_the_log_normal_likelihood_of_the_height_ratio() {
        assert!((height_term(1.0, 0.1) - 1.0).abs() < 1e-12);
        // one sigma either way, in log space: taller by e^0.1 or shorter by e^-0.1
        let e = (-0.5f64).exp();
        assert!((height_term(0.1f64.exp(), 0.1) - e).abs() < 1e-12);
        assert!((height_term((-0.1f64).exp(), 0.1) - e).abs() < 1e-12);
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(height_term(bad, 0.1), 0.0, "ratio {bad}");
        }
        assert_eq!(height_term(1.0, 0.0), 0.0);
        // the spread: the prior's relative height spread and the box noise in quadrature
        let prm = Params {
            height_noise: 0.05,
            ..Params::default()
        };
        let s = height_sigma(1.75, 0.175, &prm).unwrap();
        assert!((s - (0.1f64.powi(2) + 0.05f64.powi(2)).sqrt()).abs() < 1e-12);
        assert_eq!(height_sigma(1.75, 0.0, &prm), None, "no spread, no term");
        let off = Params {
            height_weight: 0.0,
            ..Params::default()
        };
        assert_eq!(height_sigma(1.75, 0.175, &off), None);
    }

    #[test]
    fn the_height_term_outweighs_a_denser_background() {
        // a pedestrian's 4 returns at the depth its 2D box's height implies
        // (ratio 1; IoU 0.8, the heading off), a wall's 30 returns behind it,
        // where the same box projects 26 % shorter (IoU 0.55): the count
        // alone picks the wall
        let ped = Cand {
            height_ratio: 1.0,
            ..cand(0.8, false)
        };
        let wall = Cand {
            height_ratio: 0.74,
            ..cand(0.55, false)
        };
        let cands = [wall, ped];
        let off = Params {
            height_weight: 0.0,
            ..Params::default()
        };
        let (s, _) = scores(&cands, &[30, 4], height_sigma(1.77, 0.17, &off), &off);
        assert_eq!(choose(&cands, &s), 0, "density + IoU: the wall");
        let on = Params::default();
        let sigma = height_sigma(1.77, 0.17, &on);
        assert!(sigma.is_some());
        let (s, _) = scores(&cands, &[30, 4], sigma, &on);
        assert_eq!(choose(&cands, &s), 1, "with the pinhole's cue: the pedestrian");
    }

    #[test]
    fn ties_go_to_the_first() {
        let cands = [cand(0.5, false), cand(0.5, false), cand(0.5, false)];
        assert_eq!(choose(&cands, &[1.0, 1.0 + 0.5 * TIE, 0.9]), 0);
        assert_eq!(choose(&cands, &[1.0, 1.0 + 2.0 * TIE, 0.9]), 1);
    }

    fn params() -> Params {
        Params {
            free_space_weight: 2.0,
            free_space_core: 0.4,
            ..Params::default()
        }
    }

    #[test]
    fn free_space_rerank_acts_on_evidence_against_the_best() {
        // candidate 0 (the grid's best) sits in front of a wall of returns at
        // x = 30 that its rays cross; candidate 1 scores a little lower and is
        // crossed by none
        let boxes = [
            [10.0, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0],
            [30.5, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0],
        ];
        let rays: Vec<[f32; 3]> = (0..50).map(|k| [30.0, -0.5 + 0.02 * k as f32, 0.0]).collect();
        let counts = [50, 40];
        let prm = params();
        assert_eq!(
            free_space_rerank(&boxes, &[1.8, 1.6], &counts, 50.0, 0, &rays, &prm),
            1
        );
        // too weak a penalty to outweigh the score difference
        let weak = Params {
            free_space_weight: 0.05,
            ..params()
        };
        assert_eq!(
            free_space_rerank(&boxes, &[1.8, 1.6], &counts, 50.0, 0, &rays, &weak),
            0
        );
        // no evidence against the best: it stays
        let far: Vec<[f32; 3]> = rays.iter().map(|p| [p[0], p[1] + 20.0, p[2]]).collect();
        assert_eq!(
            free_space_rerank(&boxes, &[1.8, 1.9], &counts, 50.0, 0, &far, &prm),
            0
        );
    }
}

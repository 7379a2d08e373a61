//! Exclusive returns: a LiDAR return belongs to one object.
//!
//! Each 2D box is searched on its own, so two boxes of one camera whose
//! frusta overlap (a car behind a car, a row of parked trailers, a person in
//! front of a van) can both choose the box of the nearer object: its returns
//! fill both frusta. Physically the returns are one object's. After the
//! search, a found box is *claimed* by another box of the same camera when
//! most of its returns ([`CLAIMED_SHARE`]) are inside that other box and the
//! other explains its own 2D box better (higher `Found::quality`; ties go
//! to the lower index). A claimed box is searched again once
//! (`Params::exclusive_returns`), with the returns in or on its claimers'
//! boxes (their footprints grown by `fit::COUNT_MARGIN`: returns lie on an
//! object's faces) removed and no candidate centred inside a claimer (objects
//! do not overlap): the occluded object is then placed on what is left of its
//! own returns, or found nowhere.
//!
//! The quality decides who keeps the returns, and it can be wrong: a car box
//! that swallowed a cyclist in front of it (avod frame 000142) explains its
//! 2D box better than the cyclist's explains its own, and the cyclist is the
//! one moved (docs/seeker-fidelity.md).
//!
//! Boxes of different cameras are never compared: an object seen by two
//! cameras gives two 2D boxes that must both find it.

/// A box is claimed when more than this share of its returns lie inside a
/// better box: most of them, so that two objects that merely touch (boxes
/// a little loose, a few returns in both) keep their own.
pub const CLAIMED_SHARE: f64 = 0.5;

/// One found box, as the claim needs it.
pub struct Held<'a> {
    /// the camera of its 2D box
    pub camera: usize,
    /// `Found::quality`
    pub quality: f64,
    /// its returns: indices into its camera's on-image points, ascending
    pub returns: &'a [usize],
}

/// For each box, the boxes that claim it (empty: it keeps its returns).
/// `held[k]` is None for a box that was not found.
pub fn claims(held: &[Option<Held>]) -> Vec<Vec<usize>> {
    let better = |j: usize, k: usize, qj: f64, qk: f64| qj > qk || (qj == qk && j < k);
    held.iter()
        .enumerate()
        .map(|(k, hk)| {
            let Some(hk) = hk else {
                return Vec::new();
            };
            if hk.returns.is_empty() {
                return Vec::new();
            }
            held.iter()
                .enumerate()
                .filter_map(|(j, hj)| {
                    let hj = hj.as_ref()?;
                    let claims = j != k
                        && hj.camera == hk.camera
                        && better(j, k, hj.quality, hk.quality)
                        && shared(hk.returns, hj.returns) as f64 > CLAIMED_SHARE * hk.returns.len() as f64;
                    claims.then_some(j)
                })
                .collect()
        })
        .collect()
}

/// How many elements two ascending index lists share.
pub fn shared(a: &[usize], b: &[usize]) -> usize {
    let (mut i, mut j, mut n) = (0, 0, 0);
    while i < a.len() && j < b.len() {
        match a[i].cmp(&b[j]) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                n += 1;
                i += 1;
                j += 1;
            }
        }
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    fn held(camera: usize, quality: f64, returns: &[usize]) -> Option<Held<'_>> {
        Some(Held {
            camera,
            quality,
            returns,
        })
    }

    #[test]
    fn shared_counts_the_common_indices() {
        assert_eq!(shared(&[1, 3, 5, 7], &[2, 3, 4, 7, 9]), 2);
        assert_eq!(shared(&[], &[1]), 0);
        assert_eq!(shared(&[4], &[4]), 1);
        assert_eq!(shared(&[2, 2], &[2]), 1);
    }

    #[test]
    fn the_worse_box_on_anothers_returns_is_claimed() {
        // box 1 sits on box 0's returns (8 of its 10) and explains its own 2D box worse
        let a: Vec<usize> = (0..20).collect();
        let b: Vec<usize> = (12..22).collect();
        let c = claims(&[held(0, 0.9, &a), held(0, 0.4, &b)]);
        assert!(c[0].is_empty());
        assert_eq!(c[1], vec![0]);
        // the same boxes in two cameras: an object seen twice keeps both
        let c = claims(&[held(0, 0.9, &a), held(1, 0.4, &b)]);
        assert!(c[0].is_empty() && c[1].is_empty());
    }

    #[test]
    fn touching_boxes_keep_their_returns() {
        // 5 of 10 shared is not most of them
        let a: Vec<usize> = (0..10).collect();
        let b: Vec<usize> = (5..15).collect();
        let c = claims(&[held(0, 0.9, &a), held(0, 0.4, &b)]);
        assert!(c[1].is_empty());
    }

    #[test]
    fn equal_quality_goes_to_the_lower_index_and_missing_boxes_claim_nothing() {
        let a: Vec<usize> = (0..10).collect();
        let c = claims(&[held(0, 0.5, &a), held(0, 0.5, &a), None]);
        assert!(c[0].is_empty());
        assert_eq!(c[1], vec![0]);
        assert!(c[2].is_empty());
        // a box with no returns inside it is claimed by nobody
        let c = claims(&[held(0, 0.9, &a), held(0, 0.1, &[])]);
        assert!(c[1].is_empty());
    }

    #[test]
    fn several_better_boxes_may_claim_one() {
        let a: Vec<usize> = (0..10).collect();
        let c = claims(&[held(0, 0.9, &a), held(0, 0.8, &a), held(0, 0.1, &a)]);
        assert_eq!(c[2], vec![0, 1]);
        assert_eq!(c[1], vec![0]);
    }
}

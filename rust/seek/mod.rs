//! Greedy Box Seeker and Greedy Box Oracle (FnP paper section 3.2).
//!
//! For every 2D box: crop its frustum points, take a depth window from the
//! quantiles of their camera depth, build the frustum solid between the two
//! depths, place `depth_steps` sample points from its near to its far face,
//! and at each put the class anchor at every heading and scale. Each
//! candidate is moved so that its soft-nearest corner (softmin of corner
//! range from the LiDAR origin) sits on the sample point: the sample is the
//! visible *front* of the object, the box extends away from the sensor.
//! Candidates beyond the range gate or whose projection overlaps the 2D box
//! by IoU <= `min_iou` are dropped; the rest are scored
//!
//! ```text
//! score_i = density_weight * n_i / max_j n_j + iou_weight * IoU_i
//! ```
//!
//! with `n_i` the frustum points inside candidate i, and the first maximum
//! wins (the Greedy Box Oracle, [`oracle`]). `docs/reference.md` describes the authors' code that the
//! `reference` parameters reproduce.
//!
//! In `ground` height mode the road returns (points less than
//! `ground_clearance` above the local ground, read off a 0.5 m grid of lowest
//! returns) are left out of the depth window and of the density, and every
//! candidate stands on the ground. The fitting stage ([`fit`], `Params::fit`)
//! then fits the chosen box's centre, heading and footprint to its object's
//! returns within the class size prior, and its bottom and height to its 2D
//! box's edges ([`elevation`]); an object two cameras see gets one box
//! ([`views`]); `refine` is an older, optional L-shape fit ([`refine()`]).
//!
//! The concepts, one module each:
//!
//! * [`cluster`]: an object's connected cluster of returns (for the fit and
//!   the refinement).
//! * [`elevation`]: the fitted box's bottom and height from the 2D box's
//!   edges, weighed against the ground and the class's height prior by their
//!   variances.
//! * [`exclusive`]: a return belongs to one object: a box that sits on the
//!   returns of a better box of its camera is searched again without them.
//! * [`fit`]: the fitting stage: vehicles by the L-shape of their returns and
//!   the extent of each side within the size prior, round thin objects a
//!   square hedge, elongated ones their returns' principal axis.
//! * [`freespace`]: rays that cross a candidate and end behind it, the
//!   evidence against it that re-ranks the best candidates
//!   (`Params::free_space_weight`).
//! * [`oracle`]: the Greedy Box Oracle: each candidate's score, the choice
//!   and its tie-break, the free-space re-ranking of the best ones.
//! * [`params`]: every knob ([`Params`]) and its range checks, from one table
//!   (`params::for_each_knob`) that the pyo3 `SeekParams` is made from too.
//! * [`search`]: the search itself ([`seek()`]), frustum by frustum, a
//!   function per phase: object returns, depth window, frustum axis,
//!   candidates and their gates, density, oracle, fitting of the chosen box.
//! * [`ground`]: the grid of lowest returns that the ground height is read from.
//! * [`recenter`](mod@recenter): a thin box (no free-space core) moved onto
//!   its returns, across the ray to their mean and along it behind their median.
//! * [`refine`](mod@refine): the L-shape fit of the chosen box to its points.
//! * [`views`]: an object in two cameras' views gets one box: the 2D boxes
//!   that share its returns are paired, and both take the box that explains
//!   both.
//! * [`window`]: the frustum points sorted by camera depth, and the density
//!   count of a candidate over the window of points within its depth extent.

pub mod cluster;
pub mod elevation;
pub mod exclusive;
pub mod fit;
pub mod freespace;
pub mod ground;
pub mod oracle;
pub mod params;
pub mod recenter;
pub mod refine;
pub mod search;
pub mod views;
pub mod window;

pub use ground::GroundGrid;
pub use params::{HeightMode, Params, ProjectionMode};
pub use recenter::recenter;
pub use refine::refine;
pub use search::{Camera, Found, Reason, seek};

//! Every knob of the seeker, defined once: the table of `for_each_knob`.
//!
//! [`Params`] holds them with the names and meanings of `fnp.SeekerConfig`
//! (which maps 1:1 onto it and takes its defaults from here, through the
//! binding's `SeekParams`, made from the same table); [`Params::default`] is
//! the `fixed` preset, and [`Params::validate`] holds every range check, so
//! that the search itself trusts its parameters.

use crate::Error;
use crate::project::Projection;

/// Where the candidates' height comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeightMode {
    /// The authors': z of the sample point on the (clamped) frustum axis.
    Frustum,
    /// Box bottom on the local ground under the sample point (a low quantile
    /// of the per-cell lowest LiDAR return around it), frustum z where no
    /// ground is seen.
    Ground,
}

impl HeightMode {
    /// The knob's value as `SeekerConfig` writes it.
    pub fn name(self) -> &'static str {
        match self {
            HeightMode::Frustum => "frustum",
            HeightMode::Ground => "ground",
        }
    }

    pub fn parse(s: &str) -> Result<Self, Error> {
        match s {
            "frustum" => Ok(HeightMode::Frustum),
            "ground" => Ok(HeightMode::Ground),
            _ => Err(Error::Invalid {
                arg: "height_mode",
                msg: format!("expected 'frustum' or 'ground', got {s:?}"),
            }),
        }
    }
}

/// How a candidate's projected rectangle is computed (see [`Projection`];
/// the near plane of `Clip` is [`Params::near_plane`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProjectionMode {
    /// The authors' clamped corners.
    Clamp,
    /// Clipped at the near plane, then to the image.
    Clip,
}

impl ProjectionMode {
    /// The knob's value as `SeekerConfig` writes it.
    pub fn name(self) -> &'static str {
        match self {
            ProjectionMode::Clamp => "clamp",
            ProjectionMode::Clip => "clip",
        }
    }

    pub fn parse(s: &str) -> Result<Self, Error> {
        match s {
            "clamp" => Ok(ProjectionMode::Clamp),
            "clip" => Ok(ProjectionMode::Clip),
            _ => Err(Error::Invalid {
                arg: "projection",
                msg: format!("expected 'clamp' or 'clip', got {s:?}"),
            }),
        }
    }
}

/// The knob table: every knob of the search once, in `SeekerConfig`'s order,
/// with its type, its `fixed` default, its own range check and its doc (the
/// field docs are `fnp.SeekerConfig`'s).
///
/// `for_each_knob!(m)` calls the macro `m` with the whole table; [`Params`],
/// its `Default` (the `fixed` preset), [`Params::FIELDS`] and the per-knob
/// part of [`Params::validate`] are made from it here, and the pyo3 class
/// `SeekParams` (setter, getters, repr) in `py.rs`. A row reads
/// `doc; name: Type = default, check`, where `check` is a function
/// `(name, &value) -> Result<(), Error>`.
macro_rules! for_each_knob {
    ($m:ident) => {
        $m! {
            /// candidate positions from the near to the far frustum face
            depth_steps: usize = 20, check_depth_steps;
            /// anchor scale factors (applied to l, w, h alike)
            scales: Vec<f64> = linspace(0.957, 1.2, 4, true), check_scales;
            /// candidate headings, radians, absolute in the LiDAR frame
            headings: Vec<f64> = linspace(0.0, std::f64::consts::PI, 12, false), check_headings;
            /// (lo, hi) quantiles of the frustum points' camera depth that
            /// bound the depth window
            depth_quantiles: (f64, f64) = (0.0, 0.5), check_quantiles;
            /// (min, max) clamp of that window (m)
            depth_range: (f64, f64) = (2.0, 70.0), check_depth_range;
            /// candidates whose front point is this far from the LiDAR or
            /// farther are dropped (m); inf = no range gate (the ground is read
            /// within `GroundGrid::MAX_HALF_EXTENT` of the sensor whatever the gate)
            max_range: f64 = 70.0, check_max_range;
            /// candidates whose projection has IoU <= this with the 2D box are dropped
            min_iou: f64 = 0.3, unit_interval;
            /// weight of the normalised point count in the score
            density_weight: f64 = 1.0, nonneg;
            /// weight of the projected IoU in the score
            iou_weight: f64 = 1.0, nonneg;
            /// clamp the frustum corners, axis by axis in the LiDAR frame, to the
            /// bounding box of the frustum points (the authors' `clamp_bottom`)
            clamp_to_points: bool = true, any;
            /// x/y margin of the point-in-box test (m)
            inside_margin: f64 = 1e-5, nonneg;
            /// softmin temperature of the front-corner placement (m)
            front_temperature: f64 = 1.0, positive;
            /// how a candidate's rectangle is computed (see [`ProjectionMode`])
            projection: ProjectionMode = ProjectionMode::Clip, any;
            /// near-plane depth of the `clip` projection (m)
            near_plane: f64 = 0.1, check_near_plane;
            /// where the candidates' height comes from (see [`HeightMode`])
            height_mode: HeightMode = HeightMode::Ground, any;
            /// ground mode: frustum points less than this above the local ground
            /// are ground returns and take no part in the depth window or the
            /// density (m)
            ground_clearance: f64 = 0.2, nonneg;
            /// cap the local ground by the sweep's ground plane plus
            /// `GroundGrid::PLANE_MARGIN` (`seek::ground`)
            ground_plane: bool = true, any;
            /// fit the chosen box to its object points afterwards (`seek::refine`)
            refine: bool = false, any;
            /// weight of the free-space penalty (`seek::freespace`) against the
            /// density term when the best candidates are re-ranked; 0 = off
            free_space_weight: f64 = 2.0, nonneg;
            /// the free-space core is the box shrunk per side by at least this (m)
            free_space_core: f64 = 0.4, nonneg;
            /// with the free-space penalty on, shapes that have a core are
            /// searched to this depth quantile instead of `depth_quantiles.1`
            /// (same step density)
            free_space_quantile: f64 = 0.9, unit_interval;
            /// re-centre the chosen box on its returns when it is a shape
            /// without a free-space core (`seek::recenter`)
            recenter: bool = true, any;
            /// fit the chosen box's centre, heading and footprint to its
            /// returns within the class size prior (`seek::fit`)
            fit: bool = true, any;
            /// the density term's weight is scaled by `max n / (max n + this)`:
            /// a frustum whose best candidate holds few returns gives the count
            /// little say (`seek::oracle`); 0 = off
            density_pseudo_count: f64 = 10.0, nonneg;
            /// weight of the oracle's height term: how well the height of a
            /// candidate's projection matches the 2D box's, on the class
            /// prior's height spread (`seek::oracle::height_term`); 0 = off.
            /// Needs the `clip` projection and a prior with a height spread
            height_weight: f64 = 1.0, nonneg;
            /// relative noise of a 2D box's height (its edges as a detector
            /// or an annotator draws them), added in quadrature to the prior's
            /// relative height spread in the height term
            height_noise: f64 = 0.05, nonneg;
            /// one sd of the local ground height under an object (m): the
            /// fitted box's bottom is the inverse-variance mean of its ground and
            /// of the height at which its projection's bottom edge meets the 2D
            /// box's, then its height the top edge's weighed against the class
            /// prior (`seek::elevation`, the edges' sd from `height_noise`);
            /// 0 = off (the ground and the grid's height stand). Needs `fit`
            ground_sigma: f64 = 0.2, nonneg;
            /// a return belongs to one object: a found box most of whose
            /// returns lie in a better box of its camera is searched again
            /// without them (`seek::exclusive`)
            exclusive_returns: bool = true, any;
            /// an object in two cameras' views gets one box: 2D boxes of one
            /// class in two cameras (one cut by its image's border) that share
            /// object returns both take the box that explains both best
            /// (`seek::views`)
            two_views: bool = true, any;
            /// the candidates' depth window reaches on to the nearest depth
            /// the 2D box's height allows: where the class's shortest
            /// plausible object (its mean height less two spreads) projects
            /// as tall as the box, when that is beyond the window's far end
            /// (by at most 5 more steps; `seek::search`, `DepthWindow`). A far
            /// object behind an occluder has most frustum returns in front of
            /// it, and the far quantile can stop short of every depth the
            /// object can stand at
            pinhole_window: bool = true, any;
            /// a vehicle's fit also reads the whole connected component of its
            /// returns where the cluster near the grid box goes on beyond its
            /// footprint and the component is no larger than a plausible
            /// object of the class (`seek::fit::grown_cluster`): a trailer the
            /// grid box lies across, a bus longer than the grid box. Needs `fit`
            grow_cluster: bool = true, any;
        }
    };
}
// py.rs (the `python` feature) makes `SeekParams` from the table too
#[cfg_attr(not(feature = "python"), allow(unused_imports))]
pub(crate) use for_each_knob;

/// [`Params`], its `Default`, the name list and the per-knob checks, from the table.
macro_rules! define_params {
    ($( $(#[doc = $doc:literal])* $name:ident : $ty:ty = $default:expr, $check:ident; )*) => {
        /// Every knob of the search (the table is `for_each_knob`).
        #[derive(Clone, Debug, PartialEq)]
        pub struct Params {
            $( $(#[doc = $doc])* pub $name: $ty, )*
        }

        impl Default for Params {
            /// The `fixed` preset (`SeekerConfig.fixed()`, the default seeker).
            fn default() -> Self {
                Params { $( $name: $default, )* }
            }
        }

        impl Params {
            /// The knob names, in `SeekerConfig`'s order.
            pub const FIELDS: &'static [&'static str] = &[$( stringify!($name), )*];

            /// Each knob's own range check, in table order.
            fn validate_each(&self) -> Result<(), Error> {
                $( $check(stringify!($name), &self.$name)?; )*
                Ok(())
            }
        }
    };
}
for_each_knob!(define_params);

/// numpy's `linspace(start, stop, num, endpoint)`, value for value (the
/// defaults must be the very floats that numpy gives the Python side).
fn linspace(start: f64, stop: f64, num: usize, endpoint: bool) -> Vec<f64> {
    let div = if endpoint { num - 1 } else { num };
    let step = (stop - start) / div as f64;
    let mut v: Vec<f64> = (0..num).map(|i| i as f64 * step + start).collect();
    if endpoint && num > 1 {
        v[num - 1] = stop;
    }
    v
}

fn invalid(arg: &'static str, msg: impl Into<String>) -> Error {
    Error::Invalid { arg, msg: msg.into() }
}

fn in_range(arg: &'static str, x: f64, lo: f64, hi: f64) -> Result<(), Error> {
    if x.is_finite() && (lo..=hi).contains(&x) {
        Ok(())
    } else {
        Err(invalid(arg, format!("expected a value in [{lo}, {hi}], got {x}")))
    }
}

// The per-knob checks of the table: (name, &value) -> Result.

fn any<T>(_: &'static str, _: &T) -> Result<(), Error> {
    Ok(())
}

fn unit_interval(arg: &'static str, x: &f64) -> Result<(), Error> {
    in_range(arg, *x, 0.0, 1.0)
}

fn nonneg(arg: &'static str, x: &f64) -> Result<(), Error> {
    if x.is_finite() && *x >= 0.0 {
        Ok(())
    } else {
        Err(invalid(arg, format!("expected a finite value >= 0, got {x}")))
    }
}

fn positive(arg: &'static str, x: &f64) -> Result<(), Error> {
    if x.is_finite() && *x > 0.0 {
        Ok(())
    } else {
        Err(invalid(arg, format!("expected a finite value > 0, got {x}")))
    }
}

fn check_depth_steps(arg: &'static str, n: &usize) -> Result<(), Error> {
    if *n == 0 {
        return Err(invalid(arg, "expected >= 1, got 0"));
    }
    if *n > Params::MAX_DEPTH_STEPS {
        return Err(invalid(
            arg,
            format!("expected at most {}, got {n}", Params::MAX_DEPTH_STEPS),
        ));
    }
    Ok(())
}

/// A list as an error message shows it: whole when short.
fn short(v: &[f64]) -> String {
    match v.len() {
        0..=8 => format!("{v:?}"),
        n => format!("{n} values"),
    }
}

fn check_scales(arg: &'static str, v: &[f64]) -> Result<(), Error> {
    if v.is_empty() || v.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(invalid(
            arg,
            format!("expected a non-empty list of positive scales, got {}", short(v)),
        ));
    }
    if let Some(s) = v.iter().find(|&&s| s > Params::MAX_SCALE) {
        return Err(invalid(
            arg,
            format!("expected scales of at most {}, got {s}", Params::MAX_SCALE),
        ));
    }
    Ok(())
}

fn check_headings(arg: &'static str, v: &[f64]) -> Result<(), Error> {
    if v.is_empty() || v.iter().any(|h| !h.is_finite()) {
        return Err(invalid(
            arg,
            format!("expected a non-empty list of finite angles, got {}", short(v)),
        ));
    }
    Ok(())
}

fn check_quantiles(arg: &'static str, &(lo, hi): &(f64, f64)) -> Result<(), Error> {
    in_range(arg, lo, 0.0, 1.0)?;
    in_range(arg, hi, 0.0, 1.0)?;
    if lo > hi {
        return Err(invalid(arg, format!("expected lo <= hi, got ({lo}, {hi})")));
    }
    Ok(())
}

fn check_depth_range(arg: &'static str, &(lo, hi): &(f64, f64)) -> Result<(), Error> {
    if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo < hi) {
        return Err(invalid(
            arg,
            format!("expected 0 <= min < max (m), got ({lo}, {hi})"),
        ));
    }
    Ok(())
}

fn check_max_range(arg: &'static str, x: &f64) -> Result<(), Error> {
    // +inf (or any huge value) is "no range gate"; the ground grid caps its
    // own extent (`GroundGrid::MAX_HALF_EXTENT`)
    if x.is_nan() || *x <= 0.0 {
        return Err(invalid(
            arg,
            format!("expected a value > 0 (m; inf = no range gate), got {x}"),
        ));
    }
    Ok(())
}

fn check_near_plane(arg: &'static str, x: &f64) -> Result<(), Error> {
    if !(x.is_finite() && *x > 0.0) {
        return Err(invalid(
            arg,
            format!("expected a positive near-plane depth, got {x}"),
        ));
    }
    Ok(())
}

impl Params {
    /// Most depth steps per frustum.
    pub const MAX_DEPTH_STEPS: usize = 4096;
    /// Most shapes (headings x scales) per anchor.
    pub const MAX_SHAPES: usize = 16384;
    /// Most candidates per frustum (depth steps x shapes): a thread keeps
    /// about 64 bytes per candidate of its current frustum.
    pub const MAX_CANDIDATES: usize = 1 << 18;
    /// Largest anchor scale factor.
    pub const MAX_SCALE: f64 = 10.0;
    /// Largest anchor side (m), checked where the anchors come in.
    pub const MAX_ANCHOR_SIZE: f64 = 100.0;

    /// The projection of the candidates' rectangles.
    pub fn projection(&self) -> Projection {
        match self.projection {
            ProjectionMode::Clamp => Projection::Clamp,
            ProjectionMode::Clip => Projection::Clip {
                near: self.near_plane,
            },
        }
    }

    /// Every range check of the knobs, naming the first one out of range:
    /// each knob's own (in table order), then the candidate counts that
    /// several knobs make together.
    pub fn validate(&self) -> Result<(), Error> {
        self.validate_each()?;
        let shapes = self.headings.len().saturating_mul(self.scales.len());
        if shapes > Self::MAX_SHAPES {
            return Err(invalid(
                "headings",
                format!(
                    "expected at most {} headings x scales, got {} x {}",
                    Self::MAX_SHAPES,
                    self.headings.len(),
                    self.scales.len()
                ),
            ));
        }
        if shapes.saturating_mul(self.depth_steps) > Self::MAX_CANDIDATES {
            return Err(invalid(
                "depth_steps",
                format!(
                    "expected at most {} candidates per frustum (depth_steps x headings x scales), \
                     got {} x {} x {}",
                    Self::MAX_CANDIDATES,
                    self.depth_steps,
                    self.headings.len(),
                    self.scales.len()
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_linspace_is_numpys() {
        let p = Params::default();
        p.validate().unwrap();
        assert_eq!(p.scales.len(), 4);
        assert_eq!((p.scales[0], p.scales[3]), (0.957, 1.2));
        assert_eq!(p.headings.len(), 12);
        assert_eq!(p.headings[0], 0.0);
        // numpy: i * step + start
        assert_eq!(p.headings[5], 5.0 * (std::f64::consts::PI / 12.0));
    }

    #[test]
    fn counts_are_bounded_and_a_huge_range_is_no_gate() {
        let ok = |p: Params| p.validate().map(|_| ()).map_err(|e| e.to_string());
        let d = Params::default;
        assert!(
            ok(Params {
                max_range: f64::INFINITY,
                ..d()
            })
            .is_ok()
        );
        assert!(
            ok(Params {
                depth_steps: 4097,
                ..d()
            })
            .unwrap_err()
            .starts_with("depth_steps: expected at most 4096")
        );
        assert!(
            ok(Params {
                headings: vec![0.0; 1_000_000],
                scales: vec![1.0],
                ..d()
            })
            .unwrap_err()
            .starts_with("headings: expected at most 16384 headings x scales, got 1000000 x 1")
        );
        assert!(
            ok(Params {
                depth_steps: 4096,
                headings: vec![0.0; 64],
                scales: vec![1.0],
                ..d()
            })
            .is_ok()
        );
        assert!(
            ok(Params {
                depth_steps: 4096,
                headings: vec![0.0; 65],
                scales: vec![1.0],
                ..d()
            })
            .unwrap_err()
            .starts_with("depth_steps: expected at most 262144 candidates")
        );
    }

    #[test]
    fn validate_names_the_knob() {
        let bad = [
            Params {
                depth_steps: 0,
                ..Params::default()
            },
            Params {
                scales: vec![],
                ..Params::default()
            },
            Params {
                headings: vec![f64::NAN],
                ..Params::default()
            },
            Params {
                depth_quantiles: (0.6, 0.5),
                ..Params::default()
            },
            Params {
                depth_range: (5.0, 5.0),
                ..Params::default()
            },
            Params {
                max_range: 0.0,
                ..Params::default()
            },
            Params {
                min_iou: f64::NAN,
                ..Params::default()
            },
            Params {
                density_weight: -1.0,
                ..Params::default()
            },
            Params {
                iou_weight: f64::INFINITY,
                ..Params::default()
            },
            Params {
                inside_margin: -0.1,
                ..Params::default()
            },
            Params {
                front_temperature: 0.0,
                ..Params::default()
            },
            Params {
                near_plane: 0.0,
                ..Params::default()
            },
            Params {
                ground_clearance: f64::NAN,
                ..Params::default()
            },
            Params {
                free_space_weight: -1.0,
                ..Params::default()
            },
            Params {
                free_space_core: f64::NAN,
                ..Params::default()
            },
            Params {
                free_space_quantile: 1.5,
                ..Params::default()
            },
        ];
        let names = [
            "depth_steps",
            "scales",
            "headings",
            "depth_quantiles",
            "depth_range",
            "max_range",
            "min_iou",
            "density_weight",
            "iou_weight",
            "inside_margin",
            "front_temperature",
            "near_plane",
            "ground_clearance",
            "free_space_weight",
            "free_space_core",
            "free_space_quantile",
        ];
        for (p, name) in bad.iter().zip(names) {
            match p.validate() {
                Err(Error::Invalid { arg, .. }) => assert_eq!(arg, name),
                other => panic!("{name}: {other:?}"),
            }
        }
    }
}

//! Every knob of the seeker, defined once.
//!
//! [`Params`] holds them with the names and meanings of `fnp.SeekerConfig`
//! (which maps 1:1 onto it and takes its defaults from here, through the
//! binding's `SeekParams`); [`Params::default`] is the `fixed` preset, and
//! [`Params::validate`] holds every range check, so that the search itself
//! trusts its parameters.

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

/// Every knob of the search. The field docs are `fnp.SeekerConfig`'s.
#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    /// candidate positions from the near to the far frustum face
    pub depth_steps: usize,
    /// anchor scale factors (applied to l, w, h alike)
    pub scales: Vec<f64>,
    /// candidate headings, radians, absolute in the LiDAR frame
    pub headings: Vec<f64>,
    /// (lo, hi) quantiles of the frustum points' camera depth that bound the
    /// depth window
    pub depth_quantiles: (f64, f64),
    /// (min, max) clamp of that window (m)
    pub depth_range: (f64, f64),
    /// candidates whose front point is this far from the LiDAR or farther are
    /// dropped (m); inf = no range gate (the ground is read within
    /// `GroundGrid::MAX_HALF_EXTENT` of the sensor whatever the gate)
    pub max_range: f64,
    /// candidates whose projection has IoU <= this with the 2D box are dropped
    pub min_iou: f64,
    /// weight of the normalised point count in the score
    pub density_weight: f64,
    /// weight of the projected IoU in the score
    pub iou_weight: f64,
    /// clamp the frustum corners, axis by axis in the LiDAR frame, to the
    /// bounding box of the frustum points (the authors' `clamp_bottom`)
    pub clamp_to_points: bool,
    /// x/y margin of the point-in-box test (m)
    pub inside_margin: f64,
    /// softmin temperature of the front-corner placement (m)
    pub front_temperature: f64,
    pub projection: ProjectionMode,
    /// near-plane depth of the `clip` projection (m)
    pub near_plane: f64,
    pub height_mode: HeightMode,
    /// ground mode: frustum points less than this above the local ground are
    /// ground returns and take no part in the depth window or the density (m)
    pub ground_clearance: f64,
    /// cap the local ground by the sweep's ground plane plus
    /// `GroundGrid::PLANE_MARGIN` (`seek::ground`)
    pub ground_plane: bool,
    /// fit the chosen box to its object points afterwards (`seek::refine`)
    pub refine: bool,
    /// weight of the free-space penalty (`seek::freespace`) against the
    /// density term when the best candidates are re-ranked; 0 = off
    pub free_space_weight: f64,
    /// the free-space core is the box shrunk per side by at least this (m)
    pub free_space_core: f64,
    /// with the free-space penalty on, shapes that have a core are searched
    /// to this depth quantile instead of `depth_quantiles.1` (same step density)
    pub free_space_quantile: f64,
    /// re-centre the chosen box on its returns when it is a shape without a
    /// free-space core (`seek::recenter`)
    pub recenter: bool,
}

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

impl Default for Params {
    /// The `fixed` preset (`SeekerConfig.fixed()`, the default seeker).
    fn default() -> Self {
        Params {
            depth_steps: 20,
            scales: linspace(0.957, 1.2, 4, true),
            headings: linspace(0.0, std::f64::consts::PI, 12, false),
            depth_quantiles: (0.0, 0.5),
            depth_range: (2.0, 70.0),
            max_range: 70.0,
            min_iou: 0.3,
            density_weight: 1.0,
            iou_weight: 1.0,
            clamp_to_points: true,
            inside_margin: 1e-5,
            front_temperature: 1.0,
            projection: ProjectionMode::Clip,
            near_plane: 0.1,
            height_mode: HeightMode::Ground,
            ground_clearance: 0.2,
            ground_plane: true,
            refine: false,
            free_space_weight: 2.0,
            free_space_core: 0.4,
            free_space_quantile: 0.9,
            recenter: true,
        }
    }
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

fn nonneg(arg: &'static str, x: f64) -> Result<(), Error> {
    if x.is_finite() && x >= 0.0 {
        Ok(())
    } else {
        Err(invalid(arg, format!("expected a finite value >= 0, got {x}")))
    }
}

fn positive(arg: &'static str, x: f64) -> Result<(), Error> {
    if x.is_finite() && x > 0.0 {
        Ok(())
    } else {
        Err(invalid(arg, format!("expected a finite value > 0, got {x}")))
    }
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

    /// Every range check of the knobs, naming the first one out of range.
    pub fn validate(&self) -> Result<(), Error> {
        if self.depth_steps == 0 {
            return Err(invalid("depth_steps", "expected >= 1, got 0"));
        }
        if self.depth_steps > Self::MAX_DEPTH_STEPS {
            return Err(invalid(
                "depth_steps",
                format!(
                    "expected at most {}, got {}",
                    Self::MAX_DEPTH_STEPS,
                    self.depth_steps
                ),
            ));
        }
        let short = |v: &[f64]| -> String {
            match v.len() {
                0..=8 => format!("{v:?}"),
                n => format!("{n} values"),
            }
        };
        if self.scales.is_empty() || self.scales.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(invalid(
                "scales",
                format!(
                    "expected a non-empty list of positive scales, got {}",
                    short(&self.scales)
                ),
            ));
        }
        if let Some(s) = self.scales.iter().find(|&&s| s > Self::MAX_SCALE) {
            return Err(invalid(
                "scales",
                format!("expected scales of at most {}, got {s}", Self::MAX_SCALE),
            ));
        }
        if self.headings.is_empty() || self.headings.iter().any(|h| !h.is_finite()) {
            return Err(invalid(
                "headings",
                format!(
                    "expected a non-empty list of finite angles, got {}",
                    short(&self.headings)
                ),
            ));
        }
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
        let (qlo, qhi) = self.depth_quantiles;
        in_range("depth_quantiles", qlo, 0.0, 1.0)?;
        in_range("depth_quantiles", qhi, 0.0, 1.0)?;
        if qlo > qhi {
            return Err(invalid(
                "depth_quantiles",
                format!("expected lo <= hi, got ({qlo}, {qhi})"),
            ));
        }
        let (dmin, dmax) = self.depth_range;
        if !(dmin.is_finite() && dmax.is_finite() && 0.0 <= dmin && dmin < dmax) {
            return Err(invalid(
                "depth_range",
                format!("expected 0 <= min < max (m), got ({dmin}, {dmax})"),
            ));
        }
        // +inf (or any huge value) is "no range gate"; the ground grid caps
        // its own extent (`GroundGrid::MAX_HALF_EXTENT`)
        if self.max_range.is_nan() || self.max_range <= 0.0 {
            return Err(invalid(
                "max_range",
                format!(
                    "expected a value > 0 (m; inf = no range gate), got {}",
                    self.max_range
                ),
            ));
        }
        in_range("min_iou", self.min_iou, 0.0, 1.0)?;
        nonneg("density_weight", self.density_weight)?;
        nonneg("iou_weight", self.iou_weight)?;
        nonneg("inside_margin", self.inside_margin)?;
        positive("front_temperature", self.front_temperature)?;
        if !(self.near_plane.is_finite() && self.near_plane > 0.0) {
            return Err(invalid(
                "near_plane",
                format!("expected a positive near-plane depth, got {}", self.near_plane),
            ));
        }
        nonneg("ground_clearance", self.ground_clearance)?;
        nonneg("free_space_weight", self.free_space_weight)?;
        nonneg("free_space_core", self.free_space_core)?;
        in_range("free_space_quantile", self.free_space_quantile, 0.0, 1.0)?;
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

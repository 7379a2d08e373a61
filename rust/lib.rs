//! fnp core: the geometry kernels of Find n' Propagate, in plain Rust.
//!
//! Everything here works on `ndarray` views and plain scalars; the only file
//! that knows about Python is `py.rs` (behind the `python` feature), which
//! validates inputs once, releases the GIL and converts results to numpy.
//!
//! # Conventions (used by every module)
//!
//! * **Points**: `(N, 3 + C)` float32, LiDAR frame (x, y, z in metres, then any
//!   extra channels such as intensity, which are carried along untouched).
//! * **Boxes**: `(M, 7)` `[x, y, z, dx, dy, dz, heading]` in the LiDAR frame,
//!   OpenPCDet's layout: (x, y, z) is the *gravity centre*, dx is the length
//!   along the heading, dy the width, dz the height, heading is the rotation
//!   about +z measured from +x, counter-clockwise.
//! * **Corners** of a box (`boxes::corners`), OpenPCDet's order:
//!
//! ```text
//!       7 -------- 4          z
//!      /|         /|          |  x (heading)
//!     6 -------- 5 .          | /
//!     | |        | |          |/
//!     . 3 -------- 0   y -----+
//!     |/         |/
//!     2 -------- 1
//! ```
//!   Corner k is `centre + R(heading) * (sx * dx, sy * dy, sz * dz) / 2` with
//!   (sx, sy, sz) = (+,+,-) (+,-,-) (-,-,-) (-,+,-) for 0..3 (bottom face) and
//!   the same with sz = + for 4..7 (top face).
//! * **2D boxes**: `(K, 4)` `[x1, y1, x2, y2]` in pixels, x2 > x1, y2 > y1.
//! * **Camera**: a 3x4 matrix `P` (lidar -> homogeneous pixel) with
//!   `[u*w, v*w, w] = P [x, y, z, 1]`; `w` is the camera depth for a pinhole
//!   `K [R | t]` (KITTI's `P2 R0 Tr` has a ~3 mm offset in w, which we keep,
//!   exactly as the KITTI devkit does).
//! * Counts and indices are `i64`; geometry is computed in f64 where accuracy
//!   matters (IoU, projection) and in f32 in the point-in-box inner loop, the
//!   same arithmetic as OpenPCDet's op so that counts match bit for bit.
//!
//! # Layout
//!
//! The inner loops live in [`kernels`] (plain Rust, written for
//! auto-vectorisation); `simd.rs` compiles them per instruction set and
//! dispatches at run time; [`boxes`], [`frustum`], [`project`], [`iou`] and
//! [`seek`] do the work and reach the kernels only through `simd`, so the
//! dependencies run one way. [`par`] is the fork-safe thread pool. Only
//! `py.rs` (feature `python`) knows Python.

pub mod boxes;
pub mod frustum;
pub mod iou;
pub mod kernels;
pub mod par;
pub mod project;
pub mod seek;
mod simd;

/// Largest image width or height (px) that the kernels take. The crop sorts
/// a camera's points into column buckets of 8 px (indexed by `u16`, one
/// histogram per thread), so the image size drives memory: a calibration
/// with an absurd width is refused up front instead of allocating for it.
pub const MAX_IMAGE_SIDE: f64 = 65536.0;

/// Most elements of one array a kernel returns (2^31: 8 GiB of float32 IoU,
/// 16 GiB of int64 indices). The bindings refuse a request for more with a
/// `ValueError`: an allocation that fails aborts the process.
pub const MAX_OUTPUT: usize = 1 << 31;

/// Corner sign template, OpenPCDet's order (the diagram above): corner k is
/// `centre + R(heading) * (CORNER_SIGNS[k] * (dx, dy, dz) / 2)`.
pub const CORNER_SIGNS: [[f64; 3]; 8] = [
    [1., 1., -1.],
    [1., -1., -1.],
    [-1., -1., -1.],
    [-1., 1., -1.],
    [1., 1., 1.],
    [1., -1., 1.],
    [-1., -1., 1.],
    [-1., 1., 1.],
];

/// Uniform [0, 1) floats from a 64-bit LCG: seeded random inputs for unit tests.
#[cfg(test)]
pub(crate) fn test_rng(mut seed: u64) -> impl FnMut() -> f32 {
    move || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 40) as f32 / (1u64 << 24) as f32
    }
}

#[cfg(feature = "python")]
mod py;

use std::fmt;

/// A geometric failure that no shape check can catch up front.
#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// The camera matrix cannot be used (singular rotation block, not finite).
    BadCalibration(String),
    /// An argument is outside its documented range.
    Invalid { arg: &'static str, msg: String },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::BadCalibration(m) => write!(f, "calib: {m}"),
            Error::Invalid { arg, msg } => write!(f, "{arg}: {msg}"),
        }
    }
}

impl std::error::Error for Error {}

/// 3x4 lidar -> image projection matrix in f64.
pub type Proj = nalgebra::Matrix3x4<f64>;

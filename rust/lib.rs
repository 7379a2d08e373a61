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
pub mod fgr;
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
/// `ValueError` saying to pass fewer boxes; below it, a result that cannot be
/// allocated is an [`Error::NoMemory`] ([`try_zeros`], [`try_with_capacity`]).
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
    /// An allocation whose size the input drives failed (see [`try_zeros`]):
    /// `func` could not get `bytes` bytes for `what`.
    NoMemory {
        func: &'static str,
        bytes: usize,
        what: String,
    },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::BadCalibration(m) => write!(f, "calib: {m}"),
            Error::Invalid { arg, msg } => write!(f, "{arg}: {msg}"),
            Error::NoMemory { func, bytes, what } => {
                write!(f, "{func}: cannot allocate {} for {what}", human_bytes(*bytes))
            }
        }
    }
}

impl std::error::Error for Error {}

/// `1234567890` -> `"1.2 GB"` (decimal units, one decimal), for [`Error::NoMemory`].
pub fn human_bytes(n: usize) -> String {
    let x = n as f64;
    match n {
        0..1_000_000 => format!("{n} bytes"),
        1_000_000..1_000_000_000 => format!("{:.1} MB", x / 1e6),
        _ => format!("{:.1} GB", x / 1e9),
    }
}

mod sealed {
    pub trait Sealed {}
}

/// Plain numbers whose all-zero bytes are the value 0 (what [`try_zeros`] may allocate).
pub trait Zero: Copy + sealed::Sealed {}
macro_rules! zero {
    ($($t:ty),*) => {$(impl sealed::Sealed for $t {} impl Zero for $t {})*};
}
zero!(f32, f64, i64, u32, u8, usize);

/// `vec![T::zero; n]`, except that a failed allocation is an [`Error::NoMemory`]
/// (`func` could not allocate `n` values for `what()`) instead of an abort.
/// Zeroed memory comes from the allocator as `vec!` gets it (calloc: the
/// kernel's zero pages, not a pass over the buffer).
#[allow(unsafe_code)]
pub fn try_zeros<T: Zero>(
    n: usize,
    func: &'static str,
    what: impl FnOnce() -> String,
) -> Result<Vec<T>, Error> {
    let fail = || Error::NoMemory {
        func,
        bytes: n.saturating_mul(std::mem::size_of::<T>()),
        what: what(),
    };
    if n == 0 {
        return Ok(Vec::new());
    }
    let Ok(layout) = std::alloc::Layout::array::<T>(n) else {
        return Err(fail());
    };
    // SAFETY: `layout` has a non-zero size (n > 0 and every `Zero` type has a size).
    let ptr = unsafe { std::alloc::alloc_zeroed(layout) }.cast::<T>();
    if ptr.is_null() {
        return Err(fail());
    }
    // SAFETY: `ptr` comes from the global allocator with the layout of `[T; n]`
    // (so alignment and capacity match), and all its bytes are zero, a valid `T`
    // for every (sealed) `Zero` type, so all `n` elements are initialised.
    Ok(unsafe { Vec::from_raw_parts(ptr, n, n) })
}

/// `Vec::with_capacity(n)`, except that a failed allocation is an [`Error::NoMemory`].
pub fn try_with_capacity<T>(
    n: usize,
    func: &'static str,
    what: impl FnOnce() -> String,
) -> Result<Vec<T>, Error> {
    let mut v = Vec::new();
    v.try_reserve_exact(n).map_err(|_| Error::NoMemory {
        func,
        bytes: n.saturating_mul(std::mem::size_of::<T>()),
        what: what(),
    })?;
    Ok(v)
}

/// 3x4 lidar -> image projection matrix in f64.
pub type Proj = nalgebra::Matrix3x4<f64>;

#[cfg(test)]
mod alloc_tests {
    use super::*;

    #[test]
    fn zeros_are_zeros_and_sized() {
        let v: Vec<f32> = try_zeros(1000, "f", String::new).unwrap();
        assert_eq!(v.len(), 1000);
        assert_eq!(v.capacity(), 1000);
        assert!(v.iter().all(|&x| x == 0.0));
        let v: Vec<i64> = try_zeros(0, "f", String::new).unwrap();
        assert!(v.is_empty());
        let v: Vec<usize> = try_zeros(3, "f", String::new).unwrap();
        assert_eq!(v, vec![0, 0, 0]);
    }

    #[test]
    fn an_impossible_size_is_an_error_not_an_abort() {
        // more than the address space: the layout itself overflows
        let e = try_zeros::<f32>(usize::MAX / 2, "iou_bev", || "a huge result".into()).unwrap_err();
        assert!(matches!(e, Error::NoMemory { func: "iou_bev", .. }), "{e:?}");
        assert!(e.to_string().starts_with("iou_bev: cannot allocate "), "{e}");
        assert!(e.to_string().ends_with(" GB for a huge result"), "{e}");
        // a size the layout takes but no allocator gives (isize::MAX bytes)
        let e = try_zeros::<u8>(isize::MAX as usize, "f", || "x".into()).unwrap_err();
        assert!(matches!(e, Error::NoMemory { .. }));
        let e = try_with_capacity::<i64>(usize::MAX / 4, "crop_frustum", || "indices".into()).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "crop_frustum: cannot allocate {} for indices",
                human_bytes(usize::MAX)
            )
        );
        let v = try_with_capacity::<i64>(10, "f", String::new).unwrap();
        assert!(v.is_empty() && v.capacity() >= 10);
    }

    #[test]
    fn sizes_read_as_people_write_them() {
        assert_eq!(human_bytes(6_400_000_000), "6.4 GB");
        assert_eq!(human_bytes(2_880_000_000), "2.9 GB");
        assert_eq!(human_bytes(12_500_000), "12.5 MB");
        assert_eq!(human_bytes(999), "999 bytes");
    }

    #[test]
    fn the_message_names_function_size_and_what() {
        let e = Error::NoMemory {
            func: "iou_bev",
            bytes: 6_400_000_000,
            what: "a 40000 x 40000 result".into(),
        };
        assert_eq!(
            e.to_string(),
            "iou_bev: cannot allocate 6.4 GB for a 40000 x 40000 result"
        );
    }
}

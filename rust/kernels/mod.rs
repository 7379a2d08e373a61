//! The generic kernels: the inner loops of fnp, in plain Rust written for
//! auto-vectorisation (no intrinsics, no `unsafe`).
//!
//! Each is `#[inline(always)]` so that `simd.rs` can compile it once per
//! instruction set (AVX-512, AVX2, baseline) and pick one at run time. The
//! modules that do the work (`boxes`, `frustum`, `project`, `seek`) call the
//! kernels through `simd`; nothing here calls `simd` or those modules, so the
//! dependencies run one way: callers -> `simd` -> `kernels`.
//!
//! * [`inside`]: the point-in-box test over a tile of points, and over a
//!   window of depth-sorted points (the seeker's density count).
//! * [`project`]: projection of a chunk of points with the crop's mask, and
//!   the authors' clamp projection of a chunk of boxes.
//! * [`scan`]: de-interleaving xyz rows, (min, max) bounds and finiteness.
//! * [`step`]: the seeker's candidates of one depth step, all shapes at once.

pub mod inside;
pub mod project;
pub mod scan;
pub mod step;

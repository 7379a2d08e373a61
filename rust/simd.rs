//! Runtime CPU-feature dispatch of the generic kernels (`kernels/`).
//!
//! Each kernel is written once, in plain Rust that LLVM auto-vectorises, and
//! compiled here three times: for AVX-512, for AVX2 and for the baseline
//! target. A wheel is built for baseline x86-64 (SSE2), which alone reaches
//! only about a third of the AVX-512 speed (docs/performance.md). This module
//! only dispatches: it imports the kernels and nothing that calls it.
//!
//! Calling a `#[target_feature]` function is only sound after checking that
//! the CPU has the feature, which [`isa`] does (once, cached) right before
//! each call: with `par.rs`'s one pointer read and `py.rs`'s view of a
//! `SeekJob`'s points (read in place on a pool thread), the only `unsafe` in fnp.
#![allow(unsafe_code)]

use crate::kernels::inside::{self, BoxConst};
use crate::kernels::project::{self, Window};
use crate::kernels::scan;
use crate::kernels::step::{self, ShapeSet, StepIn, StepOut};
use ndarray::ArrayView2;
use std::sync::OnceLock;

/// `pub fn name(args) -> ret, avx2 = "features", { body }`: `body` compiled
/// for AVX-512, for AVX2 (with the listed features) and for the baseline,
/// run on the best one this CPU has.
macro_rules! dispatch {
    ($(#[$m:meta])* pub fn $name:ident($($a:ident: $t:ty),* $(,)?) $(-> $r:ty)?, avx2 = $f2:literal, $body:block) => {
        $(#[$m])*
        pub fn $name($($a: $t),*) $(-> $r)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq")]
                fn avx512($($a: $t),*) $(-> $r)? $body
                #[target_feature(enable = $f2)]
                fn avx2($($a: $t),*) $(-> $r)? $body
                match isa() {
                    // SAFETY: isa() checked that the CPU supports these features.
                    "avx512" => return unsafe { avx512($($a),*) },
                    // SAFETY: as above, for AVX2 (every AVX2 CPU has FMA, which detect() checks).
                    "avx2" => return unsafe { avx2($($a),*) },
                    _ => {}
                }
            }
            $body
        }
    };
}

type Xyz<'a> = (&'a [f32], &'a [f32], &'a [f32]);
type XyzMut<'a> = (&'a mut [f32], &'a mut [f32], &'a mut [f32]);
/// sorted depth keys and every 16th of them (`kernels::inside::count_windows`)
type Keys<'a> = (&'a [u32], &'a [u32]);

dispatch! {
    /// `out[j] += #points of this tile inside boxes[j]` (`kernels::inside::count_tile`).
    pub fn count_tile(xs: &[f32], ys: &[f32], zs: &[f32], boxes: &[BoxConst], out: &mut [u32]),
    avx2 = "avx2",
    { inside::count_tile(xs, ys, zs, boxes, out) }
}

dispatch! {
    /// The seeker's density count, a depth window per box (`kernels::inside::count_windows`).
    pub fn count_windows(keys: Keys<'_>, xyz: Xyz<'_>, boxes: &[BoxConst], lim: &[(u32, u32)], out: &mut [u32]),
    avx2 = "avx2",
    { inside::count_windows(keys, xyz, boxes, lim, out) }
}

dispatch! {
    /// Projection plus the in-front-and-in-window mask (`kernels::project::project_mask`).
    pub fn project_mask(p: &[f32; 12], xyz: Xyz<'_>, lim: Window, abw: XyzMut<'_>, keep: &mut [u8]),
    avx2 = "avx2",
    {
        let (a, b, w) = abw;
        project::project_mask(p, xyz, lim, a, b, w, keep)
    }
}

dispatch! {
    /// The clamp projection of a chunk of boxes (`kernels::project::clamp_rects`).
    pub fn clamp_rects(
        cols: &[Vec<f32>; 7],
        p: &[f32; 12],
        wd: f32,
        ht: f32,
        out: &mut [Vec<f32>; 5],
        sc: &mut [Vec<f32>; 13],
    ),
    avx2 = "avx2,fma",
    { project::clamp_rects(cols, p, wd, ht, out, sc) }
}

dispatch! {
    /// One depth step of the seeker's candidates (`kernels::step::step`).
    pub fn seek_step(s: &ShapeSet, inp: StepIn<'_>, out: &mut StepOut),
    avx2 = "avx2,fma",
    { step::step(s, inp, out) }
}

dispatch! {
    /// (min, max) of finite values (`kernels::scan::min_max`).
    pub fn min_max(v: &[f32]) -> (f32, f32),
    avx2 = "avx2",
    { scan::min_max(v) }
}

dispatch! {
    /// (min, max, all finite) of a slice (`kernels::scan::bounds`).
    pub fn bounds(v: &[f32]) -> (f32, f32, bool),
    avx2 = "avx2",
    { scan::bounds(v) }
}

dispatch! {
    /// Rows `s..e` of the xyz columns into `x, y, z` (`kernels::scan::xyz_rows`).
    pub fn xyz_rows(points: &ArrayView2<f32>, s: usize, e: usize, xyz: XyzMut<'_>),
    avx2 = "avx2",
    {
        let (x, y, z) = xyz;
        scan::xyz_rows(points, s, e, x, y, z)
    }
}

/// Which instruction set the kernels run with on this CPU.
pub fn isa() -> &'static str {
    static ISA: OnceLock<&'static str> = OnceLock::new();
    ISA.get_or_init(detect)
}

fn detect() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512vl")
            && std::is_x86_feature_detected!("avx512bw")
            && std::is_x86_feature_detected!("avx512dq")
        {
            return "avx512";
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            return "avx2";
        }
    }
    "baseline"
}

//! Runtime CPU-feature dispatch for the point-in-box inner loop.
//!
//! Each kernel is written once (`boxes::count_tile_generic`,
//! `frustum::project_mask_generic`, `seek::count_windows_generic`, ...: plain
//! Rust that LLVM auto-vectorises) and
//! compiled three times: for AVX-512, for AVX2 and
//! for the baseline target. A wheel is built for baseline x86-64 (SSE2), which
//! alone reaches only about a third of the AVX-512 speed (PERFORMANCE.md 4.1).
//! This is the one module that needs `unsafe`: calling a `#[target_feature]`
//! function is only sound after checking that the CPU has the feature, which
//! `is_x86_feature_detected!` does right before each call.
#![allow(unsafe_code)]

use crate::boxes::{BoxConst, count_tile_generic};
use crate::candidates::{ShapeSet, StepIn, StepOut, step_generic};
use crate::frustum::{
    Window, bounds_generic, min_max_generic, project_mask_generic, xyz_rows as xyz_rows_generic,
};
use crate::project::clamp_rects_generic;
use crate::seek::count_windows_generic;
use ndarray::ArrayView2;
use std::sync::OnceLock;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq")]
fn tile_avx512(xs: &[f32], ys: &[f32], zs: &[f32], boxes: &[BoxConst], out: &mut [u32]) {
    count_tile_generic(xs, ys, zs, boxes, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn tile_avx2(xs: &[f32], ys: &[f32], zs: &[f32], boxes: &[BoxConst], out: &mut [u32]) {
    count_tile_generic(xs, ys, zs, boxes, out)
}

type Xyz<'a> = (&'a [f32], &'a [f32], &'a [f32]);
type AbwMut<'a> = (&'a mut [f32], &'a mut [f32], &'a mut [f32]);

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq")]
fn mask_avx512(p: &[f32; 12], xyz: Xyz, lim: Window, (a, b, w): AbwMut, keep: &mut [u8]) {
    project_mask_generic(p, xyz, lim, a, b, w, keep)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn mask_avx2(p: &[f32; 12], xyz: Xyz, lim: Window, (a, b, w): AbwMut, keep: &mut [u8]) {
    project_mask_generic(p, xyz, lim, a, b, w, keep)
}

/// Projection plus the in-front-and-in-window mask (`frustum::project_mask_generic`).
pub fn project_mask(p: &[f32; 12], xyz: Xyz, lim: Window, abw: AbwMut, keep: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    {
        match isa() {
            // SAFETY: isa() checked that the CPU supports these features.
            "avx512" => return unsafe { mask_avx512(p, xyz, lim, abw, keep) },
            // SAFETY: as above, for AVX2.
            "avx2" => return unsafe { mask_avx2(p, xyz, lim, abw, keep) },
            _ => {}
        }
    }
    let (a, b, w) = abw;
    project_mask_generic(p, xyz, lim, a, b, w, keep)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq")]
fn step_avx512(s: &ShapeSet, inp: StepIn, out: &mut StepOut) {
    step_generic(s, inp, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn step_avx2(s: &ShapeSet, inp: StepIn, out: &mut StepOut) {
    step_generic(s, inp, out)
}

/// One depth step of the seeker's candidates (`candidates::step_generic`).
pub fn seek_step(s: &ShapeSet, inp: StepIn, out: &mut StepOut) {
    #[cfg(target_arch = "x86_64")]
    {
        match isa() {
            // SAFETY: isa() checked that the CPU supports these features.
            "avx512" => return unsafe { step_avx512(s, inp, out) },
            // SAFETY: as above, for AVX2 (every AVX2 CPU has FMA, which detect() checks).
            "avx2" => return unsafe { step_avx2(s, inp, out) },
            _ => {}
        }
    }
    step_generic(s, inp, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq")]
fn clamp_avx512(
    cols: &[Vec<f32>; 7],
    p: &[f32; 12],
    wd: f32,
    ht: f32,
    out: &mut [Vec<f32>; 5],
    sc: &mut [Vec<f32>; 13],
) {
    clamp_rects_generic(cols, p, wd, ht, out, sc)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn clamp_avx2(
    cols: &[Vec<f32>; 7],
    p: &[f32; 12],
    wd: f32,
    ht: f32,
    out: &mut [Vec<f32>; 5],
    sc: &mut [Vec<f32>; 13],
) {
    clamp_rects_generic(cols, p, wd, ht, out, sc)
}

/// The clamp projection of a chunk of boxes (`project::clamp_rects_generic`).
pub fn clamp_rects(
    cols: &[Vec<f32>; 7],
    p: &[f32; 12],
    wd: f32,
    ht: f32,
    out: &mut [Vec<f32>; 5],
    sc: &mut [Vec<f32>; 13],
) {
    #[cfg(target_arch = "x86_64")]
    {
        match isa() {
            // SAFETY: isa() checked that the CPU supports these features.
            "avx512" => return unsafe { clamp_avx512(cols, p, wd, ht, out, sc) },
            // SAFETY: as above, for AVX2 + FMA.
            "avx2" => return unsafe { clamp_avx2(cols, p, wd, ht, out, sc) },
            _ => {}
        }
    }
    clamp_rects_generic(cols, p, wd, ht, out, sc)
}

/// Which instruction set the point-in-box kernel runs with on this CPU.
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

/// `out[j] += #points of this tile inside boxes[j]`, on the best ISA available.
pub fn count_tile(xs: &[f32], ys: &[f32], zs: &[f32], boxes: &[BoxConst], out: &mut [u32]) {
    #[cfg(target_arch = "x86_64")]
    {
        match isa() {
            // SAFETY: isa() just checked that the CPU supports these features.
            "avx512" => return unsafe { tile_avx512(xs, ys, zs, boxes, out) },
            // SAFETY: as above, for AVX2.
            "avx2" => return unsafe { tile_avx2(xs, ys, zs, boxes, out) },
            _ => {}
        }
    }
    count_tile_generic(xs, ys, zs, boxes, out)
}

type Windows<'a> = (&'a [BoxConst], &'a [(u32, u32)]);
/// sorted depth keys and every 16th of them (`seek::count_windows_generic`)
type Keys<'a> = (&'a [u32], &'a [u32]);

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq")]
fn windows_avx512(keys: Keys, xyz: Xyz, (b, lim): Windows, out: &mut [u32]) {
    count_windows_generic(keys, xyz, b, lim, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn windows_avx2(keys: Keys, xyz: Xyz, (b, lim): Windows, out: &mut [u32]) {
    count_windows_generic(keys, xyz, b, lim, out)
}

/// The seeker's density count, a depth window per box (`seek::count_windows_generic`).
pub fn count_windows(keys: Keys, xyz: Xyz, boxes: &[BoxConst], lim: &[(u32, u32)], out: &mut [u32]) {
    #[cfg(target_arch = "x86_64")]
    {
        match isa() {
            // SAFETY: isa() checked that the CPU supports these features.
            "avx512" => return unsafe { windows_avx512(keys, xyz, (boxes, lim), out) },
            // SAFETY: as above, for AVX2.
            "avx2" => return unsafe { windows_avx2(keys, xyz, (boxes, lim), out) },
            _ => {}
        }
    }
    count_windows_generic(keys, xyz, boxes, lim, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq")]
fn min_max_avx512(v: &[f32]) -> (f32, f32) {
    min_max_generic(v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn min_max_avx2(v: &[f32]) -> (f32, f32) {
    min_max_generic(v)
}

/// (min, max) of finite values (`frustum::min_max_generic`).
pub fn min_max(v: &[f32]) -> (f32, f32) {
    #[cfg(target_arch = "x86_64")]
    {
        match isa() {
            // SAFETY: isa() checked that the CPU supports these features.
            "avx512" => return unsafe { min_max_avx512(v) },
            // SAFETY: as above, for AVX2.
            "avx2" => return unsafe { min_max_avx2(v) },
            _ => {}
        }
    }
    min_max_generic(v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq")]
fn bounds_avx512(v: &[f32]) -> (f32, f32, bool) {
    bounds_generic(v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn bounds_avx2(v: &[f32]) -> (f32, f32, bool) {
    bounds_generic(v)
}

/// (min, max, all finite) of a slice (`frustum::bounds_generic`).
pub fn bounds(v: &[f32]) -> (f32, f32, bool) {
    #[cfg(target_arch = "x86_64")]
    {
        match isa() {
            // SAFETY: isa() checked that the CPU supports these features.
            "avx512" => return unsafe { bounds_avx512(v) },
            // SAFETY: as above, for AVX2.
            "avx2" => return unsafe { bounds_avx2(v) },
            _ => {}
        }
    }
    bounds_generic(v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq")]
fn rows_avx512(points: &ArrayView2<f32>, s: usize, e: usize, (x, y, z): AbwMut) {
    xyz_rows_generic(points, s, e, x, y, z)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn rows_avx2(points: &ArrayView2<f32>, s: usize, e: usize, (x, y, z): AbwMut) {
    xyz_rows_generic(points, s, e, x, y, z)
}

/// Rows `s..e` of the xyz columns into `x, y, z` (`frustum::xyz_rows`).
pub fn xyz_rows(points: &ArrayView2<f32>, s: usize, e: usize, xyz: AbwMut) {
    #[cfg(target_arch = "x86_64")]
    {
        match isa() {
            // SAFETY: isa() checked that the CPU supports these features.
            "avx512" => return unsafe { rows_avx512(points, s, e, xyz) },
            // SAFETY: as above, for AVX2.
            "avx2" => return unsafe { rows_avx2(points, s, e, xyz) },
            _ => {}
        }
    }
    let (x, y, z) = xyz;
    xyz_rows_generic(points, s, e, x, y, z)
}

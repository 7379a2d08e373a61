//! The Python bindings: the only file that knows pyo3 and numpy.
//!
//! Every function validates its arguments here, once (shape, finiteness,
//! ranges), then releases the GIL and calls the pure-Rust core, which trusts
//! its inputs. Errors are `ValueError`s that name the argument, the expected
//! shape or range and what was got. Inputs may be any real array-like;
//! float32 arrays are used without a copy (C order or strided alike).

use crate::project::Projection;
use crate::{Error, Proj, boxes, frustum, iou, par, project};
use ndarray::{Array2, Array3, ArrayView2, Ix2};
use numpy::{AllowTypeChange, IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayLikeDyn};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

type Floats<'py> = PyArrayLikeDyn<'py, f32, AllowTypeChange>;
type Doubles<'py> = PyArrayLikeDyn<'py, f64, AllowTypeChange>;

impl From<Error> for PyErr {
    fn from(e: Error) -> PyErr {
        match e {
            Error::BadCalibration(_) | Error::Invalid { .. } => {
                PyValueError::new_err(e.to_string())
            }
        }
    }
}

fn err(arg: &str, msg: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{arg}: {msg}"))
}

fn shape_str(s: &[usize]) -> String {
    match s {
        [a] => format!("({a},)"),
        _ => format!(
            "({})",
            s.iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Columns a matrix argument must have.
#[derive(Clone, Copy)]
enum Cols {
    Exactly(usize),
    AtLeast(usize),
}

/// The one shape checker: a 2-D view with the right columns and finite values.
fn matrix<'a>(
    a: &'a Floats<'_>,
    name: &str,
    rows: &str,
    cols: Cols,
) -> PyResult<ArrayView2<'a, f32>> {
    let v = a.as_array();
    let ok = v.ndim() == 2
        && match cols {
            Cols::Exactly(c) => v.shape()[1] == c,
            Cols::AtLeast(c) => v.shape()[1] >= c,
        };
    if !ok {
        let want = match cols {
            Cols::Exactly(c) => format!("({rows}, {c})"),
            Cols::AtLeast(c) => format!("({rows}, {c}+C)"),
        };
        return Err(err(
            name,
            format!("expected shape {want}, got {}", shape_str(v.shape())),
        ));
    }
    let v = v.into_dimensionality::<Ix2>().map_err(|e| err(name, e))?;
    let ncheck = match cols {
        Cols::Exactly(c) | Cols::AtLeast(c) => c,
    };
    for (i, row) in v.outer_iter().enumerate() {
        if let Some(x) = row.iter().take(ncheck).find(|x| !x.is_finite()) {
            return Err(err(
                name,
                format!("expected finite values, got {x} in row {i}"),
            ));
        }
    }
    Ok(v)
}

fn boxes3d<'a>(a: &'a Floats<'_>, name: &str) -> PyResult<ArrayView2<'a, f32>> {
    let v = matrix(a, name, "M", Cols::Exactly(7))?;
    for (i, r) in v.outer_iter().enumerate() {
        if r[3] <= 0.0 || r[4] <= 0.0 || r[5] <= 0.0 {
            return Err(err(
                name,
                format!(
                    "expected sizes dx, dy, dz > 0, got ({}, {}, {}) in row {i}",
                    r[3], r[4], r[5]
                ),
            ));
        }
    }
    Ok(v)
}

fn boxes2d<'a>(a: &'a Floats<'_>, name: &str) -> PyResult<ArrayView2<'a, f32>> {
    let v = matrix(a, name, "K", Cols::Exactly(4))?;
    for (i, r) in v.outer_iter().enumerate() {
        if r[2] <= r[0] || r[3] <= r[1] {
            return Err(err(
                name,
                format!(
                    "expected x2 > x1 and y2 > y1, got [{}, {}, {}, {}] in row {i}",
                    r[0], r[1], r[2], r[3]
                ),
            ));
        }
    }
    Ok(v)
}

fn points3<'a>(a: &'a Floats<'_>) -> PyResult<ArrayView2<'a, f32>> {
    matrix(a, "points", "N", Cols::AtLeast(3))
}

fn scores_of(a: &Floats<'_>, n: usize) -> PyResult<Vec<f32>> {
    let v = a.as_array();
    if v.ndim() != 1 || v.len() != n {
        return Err(err(
            "scores",
            format!("expected shape ({n},), got {}", shape_str(v.shape())),
        ));
    }
    if let Some(x) = v.iter().find(|x| !x.is_finite()) {
        return Err(err("scores", format!("expected finite values, got {x}")));
    }
    Ok(v.iter().copied().collect())
}

/// A 3x4 lidar -> image matrix: finite, with an invertible left 3x3 block.
fn projection(a: &Doubles<'_>) -> PyResult<Proj> {
    let v = a.as_array();
    if v.shape() != [3, 4] {
        return Err(err(
            "lidar_to_image",
            format!("expected shape (3, 4), got {}", shape_str(v.shape())),
        ));
    }
    let p = Proj::from_fn(|i, j| v[[i, j]]);
    check_projection(&p)?;
    Ok(p)
}

pub(crate) fn check_projection(p: &Proj) -> Result<(), Error> {
    if p.iter().any(|x| !x.is_finite()) {
        return Err(Error::BadCalibration(
            "expected a finite (3, 4) lidar_to_image matrix".into(),
        ));
    }
    let m = p.fixed_view::<3, 3>(0, 0).into_owned();
    let scale = m.norm().max(f64::MIN_POSITIVE);
    if m.determinant().abs() <= 1e-12 * scale.powi(3) {
        return Err(Error::BadCalibration(
            "expected an invertible left 3x3 block of lidar_to_image, got a singular one".into(),
        ));
    }
    Ok(())
}

fn image_size(width: f64, height: f64) -> PyResult<()> {
    if !(width.is_finite() && width > 0.0) {
        return Err(err(
            "width",
            format!("expected a positive image width, got {width}"),
        ));
    }
    if !(height.is_finite() && height > 0.0) {
        return Err(err(
            "height",
            format!("expected a positive image height, got {height}"),
        ));
    }
    Ok(())
}

fn nonneg(name: &str, x: f64) -> PyResult<f64> {
    if x.is_finite() && x >= 0.0 {
        Ok(x)
    } else {
        Err(err(name, format!("expected a finite value >= 0, got {x}")))
    }
}

fn threshold(x: f64) -> PyResult<f64> {
    if (0.0..=1.0).contains(&x) {
        Ok(x)
    } else {
        Err(err(
            "threshold",
            format!("expected a value in [0, 1], got {x}"),
        ))
    }
}

fn mat<'py, T: numpy::Element>(py: Python<'py>, v: Vec<T>, cols: usize) -> Bound<'py, PyArray2<T>> {
    let rows = if cols == 0 { 0 } else { v.len() / cols };
    Array2::from_shape_vec((rows, cols), v)
        .expect("kernel output length is rows * cols")
        .into_pyarray(py)
}

type Csr<'py> = (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<i64>>);

/// (N, 3+C), (M, 7) -> (M,) int64: number of points inside each box.
///
/// OpenPCDet's rule: |z - cz| <= dz/2, |x'| < dx/2 + margin, |y'| < dy/2 + margin.
#[pyfunction]
#[pyo3(signature = (points, boxes, margin = 0.0))]
fn points_in_boxes<'py>(
    py: Python<'py>,
    points: Floats<'py>,
    boxes: Floats<'py>,
    margin: f64,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let (pts, bx) = (points3(&points)?, boxes3d(&boxes, "boxes")?);
    let margin = nonneg("margin", margin)? as f32;
    let out = py.detach(|| par::install(|| boxes::points_in_boxes(pts, bx, margin)));
    Ok(out.into_pyarray(py))
}

/// (N, 3+C), (M, 7) -> offsets (M+1,), indices: the points inside each box (CSR).
#[pyfunction]
#[pyo3(signature = (points, boxes, margin = 0.0))]
fn points_in_boxes_indices<'py>(
    py: Python<'py>,
    points: Floats<'py>,
    boxes: Floats<'py>,
    margin: f64,
) -> PyResult<Csr<'py>> {
    let (pts, bx) = (points3(&points)?, boxes3d(&boxes, "boxes")?);
    let margin = nonneg("margin", margin)? as f32;
    let (o, i) = py.detach(|| par::install(|| boxes::points_in_boxes_indices(pts, bx, margin)));
    Ok((o.into_pyarray(py), i.into_pyarray(py)))
}

/// (M, 7) -> (M, 8, 3) float32 corners in OpenPCDet's order.
#[pyfunction]
fn box_corners<'py>(py: Python<'py>, boxes: Floats<'py>) -> PyResult<Bound<'py, PyArray3<f32>>> {
    let bx = boxes3d(&boxes, "boxes")?;
    let m = bx.nrows();
    let out = py.detach(|| par::install(|| boxes::box_corners(bx)));
    Ok(Array3::from_shape_vec((m, 8, 3), out)
        .expect("8 x 3 corners per box")
        .into_pyarray(py))
}

/// (N, 3+C), (3, 4) -> (N, 3) float32 (u, v, camera depth); u = v = NaN where depth <= 0.
#[pyfunction]
fn project_points<'py>(
    py: Python<'py>,
    points: Floats<'py>,
    lidar_to_image: Doubles<'py>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let pts = points3(&points)?;
    let p = projection(&lidar_to_image)?;
    let out = py.detach(|| par::install(|| project::project_points(pts, &p)));
    Ok(mat(py, out, 3))
}

/// (M, 7), (3, 4) -> rects (M, 4) float32, visible (M,) bool.
///
/// mode "clip": clip each box at the plane depth = near, project, clip the
/// rectangle to the image. mode "clamp": the authors' variant.
#[pyfunction]
#[pyo3(signature = (boxes, lidar_to_image, width, height, mode = "clip", near = 0.1))]
fn project_boxes<'py>(
    py: Python<'py>,
    boxes: Floats<'py>,
    lidar_to_image: Doubles<'py>,
    width: f64,
    height: f64,
    mode: &str,
    near: f64,
) -> PyResult<(Bound<'py, PyArray2<f32>>, Bound<'py, PyArray1<bool>>)> {
    let bx = boxes3d(&boxes, "boxes")?;
    let p = projection(&lidar_to_image)?;
    image_size(width, height)?;
    let mode = projection_mode(mode, near)?;
    let (r, v) = py.detach(|| par::install(|| project::project_boxes(bx, &p, width, height, mode)));
    Ok((mat(py, r, 4), v.into_pyarray(py)))
}

fn projection_mode(mode: &str, near: f64) -> PyResult<Projection> {
    match mode {
        "clip" => {
            if !(near.is_finite() && near > 0.0) {
                return Err(err(
                    "near",
                    format!("expected a positive near-plane depth, got {near}"),
                ));
            }
            Ok(Projection::Clip { near })
        }
        "clamp" => Ok(Projection::Clamp),
        _ => Err(err(
            "mode",
            format!("expected 'clip' or 'clamp', got {mode:?}"),
        )),
    }
}

/// (N, 3+C), (K, 4), (3, 4) -> offsets (K+1,), indices: each 2D box's frustum points (CSR).
#[pyfunction]
#[pyo3(signature = (points, boxes2d, lidar_to_image, width, height, near = 1e-5))]
fn crop_frustum<'py>(
    py: Python<'py>,
    points: Floats<'py>,
    boxes2d: Floats<'py>,
    lidar_to_image: Doubles<'py>,
    width: f64,
    height: f64,
    near: f64,
) -> PyResult<Csr<'py>> {
    let pts = points3(&points)?;
    let b2 = self::boxes2d(&boxes2d, "boxes2d")?;
    let p = projection(&lidar_to_image)?;
    image_size(width, height)?;
    let near = nonneg("near", near)?;
    let (o, i) =
        py.detach(|| par::install(|| frustum::crop_frustum(pts, b2, &p, width, height, near)));
    Ok((o.into_pyarray(py), i.into_pyarray(py)))
}

/// (Ka, 4), (Kb, 4) -> (Ka, Kb) float32 IoU of image rectangles.
#[pyfunction]
fn iou_2d<'py>(
    py: Python<'py>,
    a: Floats<'py>,
    b: Floats<'py>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let (a, b) = (boxes2d(&a, "a")?, boxes2d(&b, "b")?);
    let nb = b.nrows();
    let out = py.detach(|| par::install(|| iou::iou_2d(a, b)));
    Ok(mat(py, out, nb))
}

/// (Ma, 7), (Mb, 7) -> (Ma, Mb) float32 rotated bird's-eye-view IoU (exact).
#[pyfunction]
fn iou_bev<'py>(
    py: Python<'py>,
    a: Floats<'py>,
    b: Floats<'py>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let (a, b) = (boxes3d(&a, "a")?, boxes3d(&b, "b")?);
    let nb = b.nrows();
    let out = py.detach(|| par::install(|| iou::iou_bev(a, b)));
    Ok(mat(py, out, nb))
}

/// (Ma, 7), (Mb, 7) -> (Ma, Mb) float32 3D IoU (boxes rotated about z).
#[pyfunction]
fn iou_3d<'py>(
    py: Python<'py>,
    a: Floats<'py>,
    b: Floats<'py>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let (a, b) = (boxes3d(&a, "a")?, boxes3d(&b, "b")?);
    let nb = b.nrows();
    let out = py.detach(|| par::install(|| iou::iou_3d(a, b)));
    Ok(mat(py, out, nb))
}

/// (M, 7), (M,) -> kept indices (int64), by descending score; a box is
/// suppressed when its BEV IoU with a kept box is > threshold.
#[pyfunction]
fn nms_bev<'py>(
    py: Python<'py>,
    boxes: Floats<'py>,
    scores: Floats<'py>,
    threshold: f64,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let bx = boxes3d(&boxes, "boxes")?;
    let s = scores_of(&scores, bx.nrows())?;
    let t = self::threshold(threshold)?;
    let out = py.detach(|| iou::nms_bev(bx, &s, t));
    Ok(out.into_pyarray(py))
}

/// (K, 4), (K,) -> kept indices (int64): greedy 2D NMS (suppress IoU > threshold).
#[pyfunction]
fn nms_2d<'py>(
    py: Python<'py>,
    boxes: Floats<'py>,
    scores: Floats<'py>,
    threshold: f64,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let bx = boxes2d(&boxes, "boxes")?;
    let s = scores_of(&scores, bx.nrows())?;
    let t = self::threshold(threshold)?;
    let out = py.detach(|| iou::nms_2d(bx, &s, t));
    Ok(out.into_pyarray(py))
}

/// Threads the kernels use (RAYON_NUM_THREADS, else all cores).
#[pyfunction]
fn num_threads() -> usize {
    par::num_threads()
}

/// Use n threads from now on (0 restores the default).
#[pyfunction]
fn set_num_threads(n: usize) {
    par::set_num_threads(n)
}

/// The instruction set the point-in-box kernel dispatched to ("avx512", "avx2", "baseline").
#[pyfunction]
fn simd_isa() -> &'static str {
    crate::simd::isa()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(points_in_boxes, m)?)?;
    m.add_function(wrap_pyfunction!(points_in_boxes_indices, m)?)?;
    m.add_function(wrap_pyfunction!(box_corners, m)?)?;
    m.add_function(wrap_pyfunction!(project_points, m)?)?;
    m.add_function(wrap_pyfunction!(project_boxes, m)?)?;
    m.add_function(wrap_pyfunction!(crop_frustum, m)?)?;
    m.add_function(wrap_pyfunction!(iou_2d, m)?)?;
    m.add_function(wrap_pyfunction!(iou_bev, m)?)?;
    m.add_function(wrap_pyfunction!(iou_3d, m)?)?;
    m.add_function(wrap_pyfunction!(nms_bev, m)?)?;
    m.add_function(wrap_pyfunction!(nms_2d, m)?)?;
    m.add_function(wrap_pyfunction!(num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(simd_isa, m)?)?;
    Ok(())
}

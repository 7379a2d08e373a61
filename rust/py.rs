//! The Python bindings: the only file that knows pyo3 and numpy.
//!
//! Every function validates its arguments here, once (shape, finiteness,
//! ranges), then releases the GIL and calls the pure-Rust core, which trusts
//! its inputs. Errors are `ValueError`s that name the argument, the expected
//! shape or range and what was got; a result (or a copy) whose size the input
//! drives and that cannot be allocated is a `MemoryError` naming the function
//! and the size ([`Error::NoMemory`]). Inputs may be any real array-like (the
//! dtype is checked before numpy converts it: bool and complex are refused);
//! float32 arrays are used without a copy (C order or strided alike). Every
//! binding runs under [`guard`], so a panic is an `InternalError`.

use crate::fgr::{Fail, FgrFound, FgrParams};
use crate::project::Projection;
use crate::seek::{Camera, Found, HeightMode, Params, ProjectionMode, Reason};
use crate::{Error, Proj, boxes, frustum, iou, par, project};
use ndarray::{Array2, Array3, ArrayView2, Ix2};
use numpy::{
    AllowTypeChange, IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDescrMethods, PyArrayLikeDyn,
    PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::{
    PyImportError, PyKeyboardInterrupt, PyMemoryError, PyOverflowError, PyTypeError, PyValueError,
};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyString, PyTuple};

type Floats<'py> = PyArrayLikeDyn<'py, f32, AllowTypeChange>;
type Doubles<'py> = PyArrayLikeDyn<'py, f64, AllowTypeChange>;

impl From<Error> for PyErr {
    fn from(e: Error) -> PyErr {
        match e {
            Error::BadCalibration(_) | Error::Invalid { .. } => PyValueError::new_err(e.to_string()),
            // a result (or a copy) whose size the input drives could not be allocated
            Error::NoMemory { .. } => PyMemoryError::new_err(e.to_string()),
        }
    }
}

pyo3::create_exception!(
    _core,
    InternalError,
    pyo3::exceptions::PyRuntimeError,
    "A bug in fnp's Rust core (a Rust panic), turned into a Python exception: it \
     subclasses RuntimeError, so `except Exception` catches it. Please report it."
);

/// Run a binding's body with any Rust panic in it (or in the pool threads it
/// waits for, which rayon re-raises here) turned into [`InternalError`]:
/// pyo3 alone would raise `PanicException`, a `BaseException` that `except
/// Exception` does not catch. The inputs are validated before the kernels
/// run, so this is a last line of defence, not an error path.
fn guard<T>(body: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(body)) {
        Ok(r) => r,
        Err(payload) => Err(panic_error(&panic_message(payload.as_ref()))),
    }
}

/// The text of a panic's payload (`panic!` gives a `&str` or a `String`).
fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(no message)".to_string())
}

fn panic_error(msg: &str) -> PyErr {
    let at = LAST_PANIC_AT
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .take()
        .map(|loc| format!(" (at {loc})"))
        .unwrap_or_default();
    InternalError::new_err(format!(
        "fnp internal error (a Rust panic, please report it): {msg}{at}"
    ))
}

/// Where the last panic happened, for [`panic_error`]'s message.
static LAST_PANIC_AT: std::sync::Mutex<Option<String>> = std::sync::Mutex::new(None);

/// Every fnp entry point catches its panics ([`guard`], [`start_job`]) and
/// raises them as [`InternalError`], message and place included, so Rust's
/// default hook printing "thread ... panicked at ..." to stderr would only
/// make an exception look like a crash. This hook (fnp's own: each Rust
/// extension module has its own std) keeps the place and prints nothing,
/// unless `FNP_DEBUG_PANICS` is set.
fn install_panic_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if let Some(loc) = info.location() {
                *LAST_PANIC_AT.lock().unwrap_or_else(|e| e.into_inner()) =
                    Some(format!("{}:{}", loc.file(), loc.line()));
            }
            if std::env::var_os("FNP_DEBUG_PANICS").is_some() {
                default(info);
            }
        }));
    });
}

fn err(arg: &str, msg: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{arg}: {msg}"))
}

/// An (na, nb) pairwise result within [`crate::MAX_OUTPUT`] elements.
fn pairs_fit(na: usize, nb: usize) -> PyResult<()> {
    match na.checked_mul(nb) {
        Some(n) if n <= crate::MAX_OUTPUT => Ok(()),
        _ => Err(err(
            "a, b",
            format!(
                "a ({na}) x b ({nb}) pairs is more than the {} values one call returns; \
                 pass a in blocks of rows",
                crate::MAX_OUTPUT
            ),
        )),
    }
}

/// dtype kinds accepted as coordinates and sizes: numpy would convert bool
/// (to 0 / 1) and complex (dropping the imaginary part, with only a
/// warning), which is never what a caller meant.
const REALS: &[u8] = b"fiu";
/// dtype kinds accepted as indices (a float index would be truncated).
const INTS: &[u8] = b"iu";

/// `ob` as an array of `T` (no copy when it already is one), after checking
/// that its numpy dtype is of one of `kinds`; errors name the argument.
fn real<'py, T: numpy::Element>(
    ob: &Bound<'py, PyAny>,
    name: &str,
    kinds: &[u8],
) -> PyResult<PyArrayLikeDyn<'py, T, AllowTypeChange>>
where
    PyArrayLikeDyn<'py, T, AllowTypeChange>: for<'a> FromPyObject<'a, 'py, Error = PyErr>,
{
    let arr: Bound<'py, PyUntypedArray> = match ob.cast::<PyUntypedArray>() {
        Ok(a) => a.clone(),
        Err(_) => {
            let np = ob.py().import("numpy")?;
            let a = np
                .getattr("asarray")?
                .call1((ob,))
                .map_err(|e| err(name, format!("expected an array of numbers ({e})")))?;
            a.cast_into::<PyUntypedArray>()
                .map_err(|_| err(name, "expected an array of numbers"))?
        }
    };
    let dtype = arr.dtype();
    if !kinds.contains(&dtype.kind()) {
        let want = if kinds == INTS { "integers" } else { "real numbers" };
        return Err(err(name, format!("expected {want}, got dtype {dtype}")));
    }
    arr.into_any().extract().map_err(|e: PyErr| err(name, e))
}

fn shape_str(s: &[usize]) -> String {
    match s {
        [a] => format!("({a},)"),
        _ => format!(
            "({})",
            s.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")
        ),
    }
}

/// Columns a matrix argument must have.
#[derive(Clone, Copy)]
enum Cols {
    Exactly(usize),
    AtLeast(usize),
}

/// The one input checker: a 2-D view with the right columns ([`matrix_shape`]) and finite values.
fn matrix<'a>(a: &'a Floats<'_>, name: &str, rows: &str, cols: Cols) -> PyResult<ArrayView2<'a, f32>> {
    let v = matrix_shape(a, name, rows, cols)?;
    let ncheck = match cols {
        Cols::Exactly(c) | Cols::AtLeast(c) => c,
    };
    // fast path: one vectorised pass over the whole buffer (C order is one
    // slice); only if it finds a non-finite value are the checked columns
    // looked at row by row (extra channels may hold anything)
    let bad = match v.as_slice() {
        Some(flat) => flat.iter().fold(false, |a, x| a | !x.is_finite()),
        None => true,
    };
    if bad {
        for (i, row) in v.outer_iter().enumerate() {
            if let Some(x) = row.iter().take(ncheck).find(|x| !x.is_finite()) {
                return Err(err(name, format!("expected finite values, got {x} in row {i}")));
            }
        }
    }
    Ok(v)
}

/// [`matrix`]'s shape check alone, for kernels that check the values in
/// their own pass over them.
fn matrix_shape<'a>(a: &'a Floats<'_>, name: &str, rows: &str, cols: Cols) -> PyResult<ArrayView2<'a, f32>> {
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
    v.into_dimensionality::<Ix2>().map_err(|e| err(name, e))
}

fn boxes3d<'a>(a: &'a Floats<'_>, name: &str) -> PyResult<ArrayView2<'a, f32>> {
    let v = matrix(a, name, "M", Cols::Exactly(7))?;
    // fast path: one branch-free pass over C-ordered rows; rows are only
    // walked one by one to word the error
    let ok = match v.as_slice() {
        Some(flat) => flat
            .chunks_exact(7)
            .fold(true, |acc, r| acc & (r[3] > 0.0) & (r[4] > 0.0) & (r[5] > 0.0)),
        None => false,
    };
    if ok {
        return Ok(v);
    }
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

/// The shape check of [`points3`]: for the crop, whose pass over the sweep
/// checks the coordinates itself (in parallel, without the GIL).
fn points3_shape<'a>(a: &'a Floats<'_>) -> PyResult<ArrayView2<'a, f32>> {
    matrix_shape(a, "points", "N", Cols::AtLeast(3))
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
    let arg = "lidar_to_image";
    if let Some(x) = p.iter().find(|x| !x.is_finite()) {
        return Err(Error::Invalid {
            arg,
            msg: format!("expected a finite (3, 4) matrix, got {x}"),
        });
    }
    let m = p.fixed_view::<3, 3>(0, 0).into_owned();
    let scale = m.norm().max(f64::MIN_POSITIVE);
    let det = m.determinant();
    if det.abs() <= 1e-12 * scale.powi(3) {
        return Err(Error::Invalid {
            arg,
            msg: format!("expected an invertible left 3x3 block, got a singular one (determinant {det:e})"),
        });
    }
    Ok(())
}

fn image_size(width: f64, height: f64) -> PyResult<()> {
    Ok(frustum::check_image_size(width, height)?)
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
        Err(err("threshold", format!("expected a value in [0, 1], got {x}")))
    }
}

fn mat<'py, T: numpy::Element>(
    py: Python<'py>,
    v: Vec<T>,
    rows: usize,
    cols: usize,
) -> Bound<'py, PyArray2<T>> {
    Array2::from_shape_vec((rows, cols), v)
        .expect("kernel output length is rows * cols")
        .into_pyarray(py)
}

/// (M, 4) rectangles and an (M,) visibility mask.
type Rects<'py> = (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray1<bool>>);

type Csr<'py> = (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<i64>>);

/// (N, 3+C), (M, 7) -> (M,) int64: number of points inside each box.
///
/// OpenPCDet's rule: |z - cz| <= dz/2, |x'| < dx/2 + margin, |y'| < dy/2 + margin.
#[pyfunction]
#[pyo3(signature = (points, boxes, margin = 0.0))]
fn points_in_boxes<'py>(
    py: Python<'py>,
    points: Bound<'py, PyAny>,
    boxes: Bound<'py, PyAny>,
    margin: f64,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    guard(|| {
        let points = real::<f32>(&points, "points", REALS)?;
        let boxes = real::<f32>(&boxes, "boxes", REALS)?;
        let (pts, bx) = (points3(&points)?, boxes3d(&boxes, "boxes")?);
        let margin = nonneg("margin", margin)? as f32;
        let out = py.detach(|| par::install(|| boxes::points_in_boxes(pts, bx, margin)));
        Ok(out.into_pyarray(py))
    })
}

/// (N, 3+C), (M, 7) -> offsets (M+1,), indices: the points inside each box (CSR).
#[pyfunction]
#[pyo3(signature = (points, boxes, margin = 0.0))]
fn points_in_boxes_indices<'py>(
    py: Python<'py>,
    points: Bound<'py, PyAny>,
    boxes: Bound<'py, PyAny>,
    margin: f64,
) -> PyResult<Csr<'py>> {
    guard(|| {
        let points = real::<f32>(&points, "points", REALS)?;
        let boxes = real::<f32>(&boxes, "boxes", REALS)?;
        let (pts, bx) = (points3(&points)?, boxes3d(&boxes, "boxes")?);
        let margin = nonneg("margin", margin)? as f32;
        if bx.nrows().saturating_mul(pts.nrows()) > crate::MAX_OUTPUT {
            // count first (see `crate::MAX_OUTPUT`): only when the cheap bound is above it
            let n: i64 = py
                .detach(|| par::install(|| boxes::points_in_boxes(pts, bx, margin)))
                .iter()
                .sum();
            if n as usize > crate::MAX_OUTPUT {
                return Err(err(
                    "boxes",
                    format!(
                        "the {} boxes hold {n} point indices in all, more than the {} one call \
                         returns; pass fewer boxes per call",
                        bx.nrows(),
                        crate::MAX_OUTPUT
                    ),
                ));
            }
        }
        let (o, i) = py.detach(|| par::install(|| boxes::points_in_boxes_indices(pts, bx, margin)))?;
        Ok((o.into_pyarray(py), i.into_pyarray(py)))
    })
}

/// (M, 7) -> (M, 8, 3) float32 corners in OpenPCDet's order.
#[pyfunction]
fn box_corners<'py>(py: Python<'py>, boxes: Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray3<f32>>> {
    guard(|| {
        let boxes = real::<f32>(&boxes, "boxes", REALS)?;
        let bx = boxes3d(&boxes, "boxes")?;
        let m = bx.nrows();
        let out = py.detach(|| par::install(|| boxes::box_corners(bx)))?;
        Ok(Array3::from_shape_vec((m, 8, 3), out)
            .expect("8 x 3 corners per box")
            .into_pyarray(py))
    })
}

/// (N, 3+C), (3, 4) -> (N, 3) float32 (u, v, camera depth); u = v = NaN where depth <= 0.
#[pyfunction]
fn project_points<'py>(
    py: Python<'py>,
    points: Bound<'py, PyAny>,
    lidar_to_image: Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    guard(|| {
        let points = real::<f32>(&points, "points", REALS)?;
        let lidar_to_image = real::<f64>(&lidar_to_image, "lidar_to_image", REALS)?;
        let pts = points3(&points)?;
        let n = pts.nrows();
        let p = projection(&lidar_to_image)?;
        let out = py.detach(|| par::install(|| project::project_points(pts, &p)))?;
        Ok(mat(py, out, n, 3))
    })
}

/// (M, 7), (3, 4) -> rects (M, 4) float32, visible (M,) bool.
///
/// mode "clip": clip each box at the plane depth = near, project, clip the
/// rectangle to the image. mode "clamp": the authors' variant.
#[pyfunction]
#[pyo3(signature = (boxes, lidar_to_image, width, height, mode = "clip", near = 0.1))]
fn project_boxes<'py>(
    py: Python<'py>,
    boxes: Bound<'py, PyAny>,
    lidar_to_image: Bound<'py, PyAny>,
    width: f64,
    height: f64,
    mode: &str,
    near: f64,
) -> PyResult<Rects<'py>> {
    guard(|| {
        let boxes = real::<f32>(&boxes, "boxes", REALS)?;
        let lidar_to_image = real::<f64>(&lidar_to_image, "lidar_to_image", REALS)?;
        let bx = boxes3d(&boxes, "boxes")?;
        let m = bx.nrows();
        let p = projection(&lidar_to_image)?;
        image_size(width, height)?;
        let mode = projection_mode(mode, near)?;
        let (r, v) = py.detach(|| par::install(|| project::project_boxes(bx, &p, width, height, mode)));
        Ok((mat(py, r, m, 4), v.into_pyarray(py)))
    })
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
        _ => Err(err("mode", format!("expected 'clip' or 'clamp', got {mode:?}"))),
    }
}

/// (N, 3+C), (K, 4), (3, 4) -> offsets (K+1,), indices: each 2D box's frustum points (CSR).
#[pyfunction]
#[pyo3(signature = (points, boxes2d, lidar_to_image, width, height, near = 1e-5))]
fn crop_frustum<'py>(
    py: Python<'py>,
    points: Bound<'py, PyAny>,
    boxes2d: Bound<'py, PyAny>,
    lidar_to_image: Bound<'py, PyAny>,
    width: f64,
    height: f64,
    near: f64,
) -> PyResult<Csr<'py>> {
    guard(|| {
        let points = real::<f32>(&points, "points", REALS)?;
        let boxes2d = real::<f32>(&boxes2d, "boxes2d", REALS)?;
        let lidar_to_image = real::<f64>(&lidar_to_image, "lidar_to_image", REALS)?;
        let pts = points3_shape(&points)?;
        let b2 = self::boxes2d(&boxes2d, "boxes2d")?;
        let p = projection(&lidar_to_image)?;
        image_size(width, height)?;
        let near = nonneg("near", near)?;
        let (o, i) =
            py.detach(|| par::install(|| frustum::crop_frustum(pts, b2, &p, width, height, near)))?;
        Ok((o.into_pyarray(py), i.into_pyarray(py)))
    })
}

/// (Ka, 4), (Kb, 4) -> (Ka, Kb) float32 IoU of image rectangles.
#[pyfunction]
fn iou_2d<'py>(
    py: Python<'py>,
    a: Bound<'py, PyAny>,
    b: Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    guard(|| {
        let a = real::<f32>(&a, "a", REALS)?;
        let b = real::<f32>(&b, "b", REALS)?;
        let (a, b) = (boxes2d(&a, "a")?, boxes2d(&b, "b")?);
        let (na, nb) = (a.nrows(), b.nrows());
        pairs_fit(na, nb)?;
        let out = py.detach(|| par::install(|| iou::iou_2d(a, b)))?;
        Ok(mat(py, out, na, nb))
    })
}

/// (K, 4), (K, 4) -> (K,) float32 IoU of a[i] with b[i].
#[pyfunction]
fn iou_2d_pairs<'py>(
    py: Python<'py>,
    a: Bound<'py, PyAny>,
    b: Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<f32>>> {
    guard(|| {
        let a = real::<f32>(&a, "a", REALS)?;
        let b = real::<f32>(&b, "b", REALS)?;
        let (a, b) = (boxes2d(&a, "a")?, boxes2d(&b, "b")?);
        if a.nrows() != b.nrows() {
            return Err(err(
                "b",
                format!("expected shape ({}, 4) like a, got ({}, 4)", a.nrows(), b.nrows()),
            ));
        }
        let out = py.detach(|| par::install(|| iou::iou_2d_pairs(a, b)));
        Ok(out.into_pyarray(py))
    })
}

/// (Ma, 7), (Mb, 7) -> (Ma, Mb) float32 rotated bird's-eye-view IoU (exact).
#[pyfunction]
fn iou_bev<'py>(
    py: Python<'py>,
    a: Bound<'py, PyAny>,
    b: Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    guard(|| {
        let a = real::<f32>(&a, "a", REALS)?;
        let b = real::<f32>(&b, "b", REALS)?;
        let (a, b) = (boxes3d(&a, "a")?, boxes3d(&b, "b")?);
        let (na, nb) = (a.nrows(), b.nrows());
        pairs_fit(na, nb)?;
        let out = py.detach(|| par::install(|| iou::iou_bev(a, b)))?;
        Ok(mat(py, out, na, nb))
    })
}

/// (Ma, 7), (Mb, 7) -> (Ma, Mb) float32 3D IoU (boxes rotated about z).
#[pyfunction]
fn iou_3d<'py>(
    py: Python<'py>,
    a: Bound<'py, PyAny>,
    b: Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    guard(|| {
        let a = real::<f32>(&a, "a", REALS)?;
        let b = real::<f32>(&b, "b", REALS)?;
        let (a, b) = (boxes3d(&a, "a")?, boxes3d(&b, "b")?);
        let (na, nb) = (a.nrows(), b.nrows());
        pairs_fit(na, nb)?;
        let out = py.detach(|| par::install(|| iou::iou_3d(a, b)))?;
        Ok(mat(py, out, na, nb))
    })
}

/// (M, 7), (M,) -> kept indices (int64), by descending score; a box is
/// suppressed when its BEV IoU with a kept box is > threshold.
#[pyfunction]
fn nms_bev<'py>(
    py: Python<'py>,
    boxes: Bound<'py, PyAny>,
    scores: Bound<'py, PyAny>,
    threshold: f64,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    guard(|| {
        let boxes = real::<f32>(&boxes, "boxes", REALS)?;
        let scores = real::<f32>(&scores, "scores", REALS)?;
        let bx = boxes3d(&boxes, "boxes")?;
        let s = scores_of(&scores, bx.nrows())?;
        let t = self::threshold(threshold)?;
        let out = py.detach(|| iou::nms_bev(bx, &s, t));
        Ok(out.into_pyarray(py))
    })
}

/// (K, 4), (K,) -> kept indices (int64): greedy 2D NMS (suppress IoU > threshold).
#[pyfunction]
fn nms_2d<'py>(
    py: Python<'py>,
    boxes: Bound<'py, PyAny>,
    scores: Bound<'py, PyAny>,
    threshold: f64,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    guard(|| {
        let boxes = real::<f32>(&boxes, "boxes", REALS)?;
        let scores = real::<f32>(&scores, "scores", REALS)?;
        let bx = boxes2d(&boxes, "boxes")?;
        let s = scores_of(&scores, bx.nrows())?;
        let t = self::threshold(threshold)?;
        let out = py.detach(|| iou::nms_2d(bx, &s, t));
        Ok(out.into_pyarray(py))
    })
}

/// Every knob of the seeker, checked (`seek::Params`; `fnp.SeekerConfig` maps
/// onto it 1:1 through `SeekerConfig.params()`).
///
/// `SeekParams()` is the `fixed` preset; keyword arguments replace single
/// knobs (`SeekParams(projection="clamp")`). Out-of-range values and values of
/// the wrong type raise ValueError naming the knob.
#[pyclass(frozen, module = "fnp._core", name = "SeekParams")]
struct SeekParams(Params);

fn type_name(v: &Bound<'_, PyAny>) -> String {
    v.get_type()
        .name()
        .map_or_else(|_| "?".to_string(), |n| n.to_string())
}

fn got(v: &Bound<'_, PyAny>) -> String {
    let r = v.repr().map_or_else(|_| "?".to_string(), |r| r.to_string());
    format!("{r} ({})", type_name(v))
}

fn knob_f64(v: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    if v.is_instance_of::<PyBool>() {
        return Err(err(name, format!("expected a number, got {}", got(v))));
    }
    v.extract::<f64>()
        .map_err(|_| err(name, format!("expected a number, got {}", got(v))))
}

fn knob_count(v: &Bound<'_, PyAny>, name: &str) -> PyResult<usize> {
    let bad = || err(name, format!("expected an integer >= 1, got {}", got(v)));
    if v.is_instance_of::<PyBool>() {
        return Err(bad());
    }
    let n = v.extract::<i64>().map_err(|_| bad())?;
    usize::try_from(n).map_err(|_| bad())
}

fn knob_bool(v: &Bound<'_, PyAny>, name: &str) -> PyResult<bool> {
    v.extract::<bool>()
        .map_err(|_| err(name, format!("expected True or False, got {}", got(v))))
}

fn knob_list(v: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    let bad = || err(name, format!("expected a sequence of numbers, got {}", got(v)));
    if v.is_instance_of::<PyString>() {
        return Err(bad());
    }
    let items = v.try_iter().map_err(|_| bad())?;
    let mut out = Vec::new();
    for item in items {
        out.push(knob_f64(&item.map_err(|_| bad())?, name)?);
    }
    Ok(out)
}

fn knob_pair(v: &Bound<'_, PyAny>, name: &str) -> PyResult<(f64, f64)> {
    match knob_list(v, name)?.as_slice() {
        &[a, b] => Ok((a, b)),
        other => Err(err(
            name,
            format!("expected a pair (lo, hi), got {} values", other.len()),
        )),
    }
}

fn knob_str(v: &Bound<'_, PyAny>, name: &str) -> PyResult<String> {
    v.extract::<String>()
        .map_err(|_| err(name, format!("expected a string, got {}", got(v))))
}

/// A knob's type as Python sees it: how a value is read (checked, naming
/// the knob), returned by its getter, and written by `SeekParams.__repr__`.
trait Knob: Sized {
    fn from_py(v: &Bound<'_, PyAny>, name: &str) -> PyResult<Self>;
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>>;
    fn repr(&self) -> String;
}

impl Knob for usize {
    fn from_py(v: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        knob_count(v, name)
    }
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(self.into_pyobject(py)?.into_any())
    }
    fn repr(&self) -> String {
        self.to_string()
    }
}

impl Knob for f64 {
    fn from_py(v: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        knob_f64(v, name)
    }
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(self.into_pyobject(py)?.into_any())
    }
    fn repr(&self) -> String {
        format!("{self:?}")
    }
}

impl Knob for bool {
    fn from_py(v: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        knob_bool(v, name)
    }
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(self.into_pyobject(py)?.to_owned().into_any())
    }
    fn repr(&self) -> String {
        (if *self { "True" } else { "False" }).to_string()
    }
}

impl Knob for Vec<f64> {
    fn from_py(v: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        knob_list(v, name)
    }
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(self.clone().into_pyobject(py)?.into_any())
    }
    fn repr(&self) -> String {
        format!("{self:?}")
    }
}

impl Knob for (f64, f64) {
    fn from_py(v: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        knob_pair(v, name)
    }
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(self.into_pyobject(py)?.into_any())
    }
    fn repr(&self) -> String {
        format!("{self:?}")
    }
}

impl Knob for ProjectionMode {
    fn from_py(v: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        Ok(ProjectionMode::parse(&knob_str(v, name)?)?)
    }
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(self.name().into_pyobject(py)?.into_any())
    }
    fn repr(&self) -> String {
        format!("{:?}", self.name())
    }
}

impl Knob for HeightMode {
    fn from_py(v: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        Ok(HeightMode::parse(&knob_str(v, name)?)?)
    }
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(self.name().into_pyobject(py)?.into_any())
    }
    fn repr(&self) -> String {
        format!("{:?}", self.name())
    }
}

/// `SeekParams`' setter, getters and repr, from the knob table
/// (`seek::params::for_each_knob`).
macro_rules! seek_params_methods {
    ($( $(#[doc = $doc:literal])* $name:ident : $ty:ty = $default:expr, $check:ident; )*) => {
        /// Set knob `name` of `p` from a Python value.
        fn set_knob(p: &mut Params, name: &str, v: &Bound<'_, PyAny>) -> PyResult<()> {
            match name {
                $( stringify!($name) => p.$name = <$ty as Knob>::from_py(v, name)?, )*
                _ => {
                    return Err(PyTypeError::new_err(format!(
                        "SeekParams: unexpected keyword {name:?}; the knobs are {}",
                        Params::FIELDS.join(", ")
                    )));
                }
            }
            Ok(())
        }

        #[pymethods]
        impl SeekParams {
            #[new]
            #[pyo3(signature = (**knobs))]
            fn new(knobs: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
                guard(|| {
                    let mut p = Params::default();
                    if let Some(k) = knobs {
                        for (name, v) in k.iter() {
                            set_knob(&mut p, &name.extract::<String>()?, &v)?;
                        }
                    }
                    p.validate()?;
                    Ok(SeekParams(p))
                })
            }

            /// The knob names, in `SeekerConfig`'s order.
            #[classattr]
            #[pyo3(name = "FIELDS")]
            fn fields(py: Python<'_>) -> PyResult<Py<PyTuple>> {
                Ok(PyTuple::new(py, Params::FIELDS)?.unbind())
            }

            $(
                $(#[doc = $doc])*
                #[getter]
                fn $name<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
                    self.0.$name.to_py(py)
                }
            )*

            fn __repr__(&self) -> String {
                let knobs: Vec<String> =
                    vec![$( format!("{}={}", stringify!($name), self.0.$name.repr()), )*];
                format!("SeekParams({})", knobs.join(", "))
            }
        }
    };
}
crate::seek::params::for_each_knob!(seek_params_methods);

/// The search's answer, one row per 2D box (`seek::Found`, column by column).
#[pyclass(frozen, get_all, module = "fnp._core", name = "SeekOutput")]
struct SeekOutput {
    /// (K, 7) float32 LiDAR boxes, zeros where `reason != 0`
    boxes: Py<PyArray2<f32>>,
    /// (K,) float32 oracle score of the chosen candidate
    score: Py<PyArray1<f32>>,
    /// (K,) float32 its normalised density n / max n
    density: Py<PyArray1<f32>>,
    /// (K,) float32 IoU of its projection with the 2D box
    iou: Py<PyArray1<f32>>,
    /// (K,) float32 how far the final box can be trusted, in [0, 1]
    quality: Py<PyArray1<f32>>,
    /// (K,) int64 frustum points
    n_points: Py<PyArray1<i64>>,
    /// (K,) int64 frustum points inside the chosen box
    n_inside: Py<PyArray1<i64>>,
    /// (K,) int64 candidates that passed both gates
    n_candidates: Py<PyArray1<i64>>,
    /// (K,) uint8 reason code (index into `REASONS`; 0 = ok)
    reason: Py<PyArray1<u8>>,
}

#[pymethods]
impl SeekOutput {
    fn __len__(&self, py: Python<'_>) -> PyResult<usize> {
        Ok(self.reason.bind(py).len())
    }
}

/// A frame's seek inputs after the boundary checks, borrowed from the
/// caller's arrays: points, boxes2d, camera of each box, anchors, the rig.
struct Checked<'a> {
    /// the (possibly converted) points array object, to keep it alive
    points_obj: Py<PyAny>,
    pts: ArrayView2<'a, f32>,
    b2: ArrayView2<'a, f32>,
    cam_of: Vec<usize>,
    an: ArrayView2<'a, f32>,
    cams: Vec<Camera>,
}

/// Convert and check the arrays of `seek` / `seek_start`, then hand the
/// borrowed views to `run` (they live as long as the converted arrays).
#[allow(clippy::too_many_arguments)]
fn with_checked<'py, R>(
    points: Bound<'py, PyAny>,
    boxes2d: Bound<'py, PyAny>,
    cameras: Bound<'py, PyAny>,
    anchors: Bound<'py, PyAny>,
    lidar_to_image: Bound<'py, PyAny>,
    image_sizes: Bound<'py, PyAny>,
    run: impl FnOnce(Checked<'_>) -> PyResult<R>,
) -> PyResult<R> {
    let points = real::<f32>(&points, "points", REALS)?;
    let boxes2d = real::<f32>(&boxes2d, "boxes2d", REALS)?;
    let cameras = real::<i64>(&cameras, "cameras", INTS)?;
    let anchors = real::<f32>(&anchors, "anchors", REALS)?;
    let lidar_to_image = real::<f64>(&lidar_to_image, "lidar_to_image", REALS)?;
    let image_sizes = real::<f64>(&image_sizes, "image_sizes", REALS)?;
    let pts = points3_shape(&points)?;
    let b2 = self::boxes2d(&boxes2d, "boxes2d")?;
    let k = b2.nrows();
    // (K, 3) mean sizes, or (K, 6): the sizes, then their spreads (one sd each)
    let an = matrix(&anchors, "anchors", "K", Cols::AtLeast(3))?;
    let bad_shape = an.nrows() != k || !(an.ncols() == 3 || an.ncols() == 6);
    let sizes = an.slice(ndarray::s![.., ..3]);
    if bad_shape || sizes.iter().any(|&v| v <= 0.0) {
        return Err(err(
            "anchors",
            format!(
                "expected ({k}, 3) positive sizes, or ({k}, 6) sizes then spreads, got shape {}",
                shape_str(an.shape())
            ),
        ));
    }
    if let Some(v) = an
        .slice(ndarray::s![.., 3..])
        .iter()
        .find(|v| !(v.is_finite() && **v >= 0.0))
    {
        return Err(err(
            "anchors",
            format!("expected finite spreads >= 0 in columns 3..6, got {v}"),
        ));
    }
    let max_anchor = Params::MAX_ANCHOR_SIZE;
    if let Some(v) = an.iter().find(|&&v| v as f64 > max_anchor) {
        return Err(err(
            "anchors",
            format!("expected sizes of at most {max_anchor} m, got {v}"),
        ));
    }
    let p = lidar_to_image.as_array();
    if p.ndim() != 3 || p.shape()[1..] != [3, 4] {
        return Err(err(
            "lidar_to_image",
            format!("expected shape (C, 3, 4), got {}", shape_str(p.shape())),
        ));
    }
    let c = p.shape()[0];
    let sz = image_sizes.as_array();
    if sz.shape() != [c, 2] {
        return Err(err(
            "image_sizes",
            format!("expected shape ({c}, 2), got {}", shape_str(sz.shape())),
        ));
    }
    let mut cams = Vec::with_capacity(c);
    for i in 0..c {
        let m = Proj::from_fn(|r, q| p[[i, r, q]]);
        check_projection(&m)?;
        let (w, h) = (sz[[i, 0]], sz[[i, 1]]);
        image_size(w, h)?;
        cams.push(Camera {
            p: m,
            width: w,
            height: h,
        });
    }
    let cam_arr = cameras.as_array();
    if cam_arr.ndim() != 1 || cam_arr.len() != k {
        return Err(err(
            "cameras",
            format!("expected shape ({k},), got {}", shape_str(cam_arr.shape())),
        ));
    }
    let mut cam_of = Vec::with_capacity(k);
    for &ci in cam_arr.iter() {
        if ci < 0 || ci as usize >= c {
            return Err(err(
                "cameras",
                format!("expected camera indices in [0, {c}), got {ci}"),
            ));
        }
        cam_of.push(ci as usize);
    }
    run(Checked {
        points_obj: (**points).clone().into_any().unbind(),
        pts,
        b2,
        cam_of,
        an,
        cams,
    })
}

/// The search's rows as a `SeekOutput` (column by column).
fn output(py: Python<'_>, found: &[Found]) -> SeekOutput {
    let k = found.len();
    let col = |f: &dyn Fn(&Found) -> f32| {
        found
            .iter()
            .map(f)
            .collect::<Vec<f32>>()
            .into_pyarray(py)
            .unbind()
    };
    let icol = |f: &dyn Fn(&Found) -> i64| {
        found
            .iter()
            .map(f)
            .collect::<Vec<i64>>()
            .into_pyarray(py)
            .unbind()
    };
    SeekOutput {
        boxes: mat(py, found.iter().flat_map(|f| f.bbox).collect(), k, 7).unbind(),
        score: col(&|f| f.score),
        density: col(&|f| f.density),
        iou: col(&|f| f.iou),
        quality: col(&|f| f.quality),
        n_points: icol(&|f| f.n_points),
        n_inside: icol(&|f| f.n_inside),
        n_candidates: icol(&|f| f.n_candidates),
        reason: found
            .iter()
            .map(|f| f.reason as u8)
            .collect::<Vec<u8>>()
            .into_pyarray(py)
            .unbind(),
    }
}

/// The greedy box seeker over a whole frame (see rust/seek/).
///
/// (N, 3+C) points, (K, 4) boxes2d, (K,) camera index, (K, 3) anchors (l, w, h)
/// or (K, 6) anchors and their spreads (sd of l, w, h: the fitting stage's prior),
/// (C, 3, 4) lidar_to_image, (C, 2) image sizes (width, height), the knobs
/// -> a `SeekOutput`.
#[pyfunction]
#[allow(clippy::too_many_arguments)] // the frame's arrays, then the knobs
fn seek<'py>(
    py: Python<'py>,
    points: Bound<'py, PyAny>,
    boxes2d: Bound<'py, PyAny>,
    cameras: Bound<'py, PyAny>,
    anchors: Bound<'py, PyAny>,
    lidar_to_image: Bound<'py, PyAny>,
    image_sizes: Bound<'py, PyAny>,
    params: &Bound<'py, SeekParams>,
) -> PyResult<SeekOutput> {
    guard(|| {
        let prm = params.get().0.clone();
        with_checked(
            points,
            boxes2d,
            cameras,
            anchors,
            lidar_to_image,
            image_sizes,
            |a| {
                let found = py.detach(|| {
                    par::install(|| crate::seek::seek(a.pts, a.b2, &a.cam_of, a.an, &a.cams, &prm))
                })?;
                Ok(output(py, &found))
            },
        )
    })
}

/// What a job's pool thread sends back: the search's rows, its error, or the
/// message of a panic.
type JobResult = Result<Result<Vec<Found>, Error>, String>;

/// FGR's answer, one row per 2D box (`fgr::FgrFound`, column by column).
#[pyclass(frozen, get_all, module = "fnp._core", name = "FgrOutput")]
struct FgrOutput {
    /// (K, 7) float32 LiDAR boxes, zeros where `reason != 0`
    boxes: Py<PyArray2<f32>>,
    /// (K,) int64 frustum points
    n_points: Py<PyArray1<i64>>,
    /// (K,) int64 non-ground frustum points
    n_free: Py<PyArray1<i64>>,
    /// (K,) int64 points of the object's segment
    n_inside: Py<PyArray1<i64>>,
    /// (K,) uint8 reason code (index into `FGR_REASONS`; 0 = ok)
    reason: Py<PyArray1<u8>>,
}

#[pymethods]
impl FgrOutput {
    fn __len__(&self, py: Python<'_>) -> PyResult<usize> {
        Ok(self.reason.bind(py).len())
    }
}

/// `FgrParams` with the knobs of `knobs` (a dict name -> value) set; every
/// value checked (finite; positive steps; counts >= 0 and bounded).
fn fgr_params(knobs: Option<&Bound<'_, PyDict>>) -> PyResult<FgrParams> {
    let mut p = FgrParams::default();
    let Some(knobs) = knobs else { return Ok(p) };
    for (k, v) in knobs.iter() {
        let name: String = k.extract().map_err(|_| err("knobs", "expected names as keys"))?;
        let f = |v: &Bound<'_, PyAny>| -> PyResult<f64> {
            let x = knob_f64(v, &name)?;
            if x.is_finite() {
                Ok(x)
            } else {
                Err(err(&name, format!("expected a finite number, got {x}")))
            }
        };
        let pos = |v: &Bound<'_, PyAny>| -> PyResult<f64> {
            let x = f(v)?;
            if x > 0.0 {
                Ok(x)
            } else {
                Err(err(&name, format!("expected a number > 0, got {x}")))
            }
        };
        let count = |v: &Bound<'_, PyAny>, max: usize| -> PyResult<usize> {
            let bad = || {
                err(
                    &name,
                    format!("expected an integer in [0, {max}], got {}", got(v)),
                )
            };
            if v.is_instance_of::<PyBool>() {
                return Err(bad());
            }
            let n = v.extract::<i64>().map_err(|_| bad())?;
            usize::try_from(n).ok().filter(|&n| n <= max).ok_or_else(bad)
        };
        let pair = |v: &Bound<'_, PyAny>| -> PyResult<(f64, f64)> {
            let (a, b) = knob_pair(v, &name)?;
            if a.is_finite() && b.is_finite() && a <= b {
                Ok((a, b))
            } else {
                Err(err(
                    &name,
                    format!("expected finite (low, high) with low <= high, got ({a}, {b})"),
                ))
            }
        };
        match name.as_str() {
            "ground_threshold" => p.ground_threshold = pos(&v)?,
            "ground_rounds" => p.ground_rounds = count(&v, 1000)?,
            "ground_iterations" => p.ground_iterations = count(&v, 1_000_000)?,
            "ground_low_share" => {
                p.ground_low_share = f(&v)?;
                if !(p.ground_low_share > 0.0 && p.ground_low_share <= 1.0) {
                    return Err(err(
                        &name,
                        format!("expected a share in (0, 1], got {}", p.ground_low_share),
                    ));
                }
            }
            "ground_min_cos" => p.ground_min_cos = f(&v)?,
            "seed" => {
                let bad = || {
                    err(
                        &name,
                        format!("expected an integer in [0, 2**64), got {}", got(&v)),
                    )
                };
                if v.is_instance_of::<PyBool>() {
                    return Err(bad());
                }
                p.seed = v.extract::<u64>().map_err(|_| bad())?;
            }
            "min_frustum_points" => p.min_frustum_points = count(&v, usize::MAX >> 1)?,
            "grow_step" => p.grow_step = pos(&v)?,
            "grow_steps" => p.grow_steps = count(&v, 100)?,
            "grow_ratio" => p.grow_ratio = f(&v)?,
            "truncate_margin" => p.truncate_margin = f(&v)?,
            "max_segment_points" => p.max_segment_points = count(&v, usize::MAX >> 1)?,
            "rect_shrink" => p.rect_shrink = f(&v)?,
            "angle_step_deg" => {
                p.angle_step_deg = pos(&v)?;
                if p.angle_step_deg > 90.0 {
                    return Err(err(
                        &name,
                        format!("expected a step in (0, 90] degrees, got {}", p.angle_step_deg),
                    ));
                }
            }
            "cut_rate_max" => p.cut_rate_max = f(&v)?,
            "cut_rate_max_2" => p.cut_rate_max_2 = f(&v)?,
            "cut_rate_min" => p.cut_rate_min = f(&v)?,
            "min_points" => p.min_points = count(&v, usize::MAX >> 1)?,
            "delete_per_round" => p.delete_per_round = count(&v, 1_000_000)?,
            "key_vertex_move" => p.key_vertex_move = f(&v)?,
            "flip_thresh" => p.flip_thresh = f(&v)?,
            "anchor_fit_deg" => p.anchor_fit_deg = f(&v)?,
            "height_length_rate" => p.height_length_rate = pos(&v)?,
            "height_width_rate" => p.height_width_rate = pos(&v)?,
            "length_width_boundary" => p.length_width_boundary = f(&v)?,
            "height_range" => (p.min_height, p.max_height) = pair(&v)?,
            "length_range" => (p.min_length, p.max_length) = pair(&v)?,
            "width_range" => (p.min_width, p.max_width) = pair(&v)?,
            "truncated_bottom" => p.truncated_bottom = pair(&v)?,
            "truncated_top" => p.truncated_top = pair(&v)?,
            "reference_size" => {
                let l = knob_list(&v, &name)?;
                if l.len() != 3 || l.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
                    return Err(err(&name, format!("expected 3 sizes (l, w, h) > 0, got {l:?}")));
                }
                p.reference_size = [l[0], l[1], l[2]];
            }
            _ => return Err(err("knobs", format!("unknown FGR knob {name:?}"))),
        }
    }
    Ok(p)
}

/// Check FGR knobs (a dict name -> value) as `fgr` would: a ValueError naming
/// the first bad one.
#[pyfunction]
fn fgr_check(knobs: &Bound<'_, PyDict>) -> PyResult<()> {
    guard(|| fgr_params(Some(knobs)).map(|_| ()))
}

/// The authors' defaults as a dict (the keys `fgr` takes).
#[pyfunction]
fn fgr_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let p = FgrParams::default();
    let d = PyDict::new(py);
    d.set_item("ground_threshold", p.ground_threshold)?;
    d.set_item("ground_rounds", p.ground_rounds)?;
    d.set_item("ground_iterations", p.ground_iterations)?;
    d.set_item("ground_low_share", p.ground_low_share)?;
    d.set_item("ground_min_cos", p.ground_min_cos)?;
    d.set_item("seed", p.seed)?;
    d.set_item("min_frustum_points", p.min_frustum_points)?;
    d.set_item("grow_step", p.grow_step)?;
    d.set_item("grow_steps", p.grow_steps)?;
    d.set_item("grow_ratio", p.grow_ratio)?;
    d.set_item("truncate_margin", p.truncate_margin)?;
    d.set_item("max_segment_points", p.max_segment_points)?;
    d.set_item("rect_shrink", p.rect_shrink)?;
    d.set_item("angle_step_deg", p.angle_step_deg)?;
    d.set_item("cut_rate_max", p.cut_rate_max)?;
    d.set_item("cut_rate_max_2", p.cut_rate_max_2)?;
    d.set_item("cut_rate_min", p.cut_rate_min)?;
    d.set_item("min_points", p.min_points)?;
    d.set_item("delete_per_round", p.delete_per_round)?;
    d.set_item("key_vertex_move", p.key_vertex_move)?;
    d.set_item("flip_thresh", p.flip_thresh)?;
    d.set_item("anchor_fit_deg", p.anchor_fit_deg)?;
    d.set_item("height_length_rate", p.height_length_rate)?;
    d.set_item("height_width_rate", p.height_width_rate)?;
    d.set_item("length_width_boundary", p.length_width_boundary)?;
    d.set_item("height_range", (p.min_height, p.max_height))?;
    d.set_item("length_range", (p.min_length, p.max_length))?;
    d.set_item("width_range", (p.min_width, p.max_width))?;
    d.set_item("truncated_bottom", p.truncated_bottom)?;
    d.set_item("truncated_top", p.truncated_top)?;
    d.set_item("reference_size", p.reference_size.to_vec())?;
    Ok(d)
}

/// FGR (the paper's Baseline IV, rust/fgr.rs) over a whole frame: the
/// arrays of `seek` (checked by the same code, with the same messages;
/// anchors (K, 3) or (K, 6), only the sizes are used) and the knobs
/// (`fgr_defaults()` names them) -> an `FgrOutput`.
#[pyfunction]
#[pyo3(signature = (points, boxes2d, cameras, anchors, lidar_to_image, image_sizes, knobs=None))]
#[allow(clippy::too_many_arguments)] // the frame's arrays, then the knobs
fn fgr<'py>(
    py: Python<'py>,
    points: Bound<'py, PyAny>,
    boxes2d: Bound<'py, PyAny>,
    cameras: Bound<'py, PyAny>,
    anchors: Bound<'py, PyAny>,
    lidar_to_image: Bound<'py, PyAny>,
    image_sizes: Bound<'py, PyAny>,
    knobs: Option<&Bound<'py, PyDict>>,
) -> PyResult<FgrOutput> {
    guard(|| {
        let prm = fgr_params(knobs)?;
        with_checked(
            points,
            boxes2d,
            cameras,
            anchors,
            lidar_to_image,
            image_sizes,
            |a| {
                // the seek core checks the coordinates in its crop; FGR reads every point
                if let Some((row, x)) = frustum::first_non_finite(&a.pts) {
                    return Err(err(
                        "points",
                        format!("expected finite values, got {x} in row {row}"),
                    ));
                }
                let found: Vec<FgrFound> = py
                    .detach(|| par::install(|| crate::fgr::fgr(a.pts, a.b2, &a.cam_of, a.an, &a.cams, &prm)));
                let k = found.len();
                let icol = |f: &dyn Fn(&FgrFound) -> i64| {
                    found
                        .iter()
                        .map(f)
                        .collect::<Vec<i64>>()
                        .into_pyarray(py)
                        .unbind()
                };
                Ok(FgrOutput {
                    boxes: mat(py, found.iter().flat_map(|f| f.bbox).collect(), k, 7).unbind(),
                    n_points: icol(&|f| f.n_points),
                    n_free: icol(&|f| f.n_free),
                    n_inside: icol(&|f| f.n_inside),
                    reason: found
                        .iter()
                        .map(|f| f.reason as u8)
                        .collect::<Vec<u8>>()
                        .into_pyarray(py)
                        .unbind(),
                })
            },
        )
    })
}

/// A `seek_start` running on the pool; `wait()` gives its `SeekOutput`.
#[pyclass(frozen, module = "fnp._core", name = "SeekJob")]
struct SeekJob {
    rx: std::sync::Mutex<Option<std::sync::mpsc::Receiver<JobResult>>>,
    /// the process that started it: a forked child has no pool thread to wait for
    pid: u32,
    /// the points array the pool thread reads in place (dropped after the job)
    _points: Option<Py<PyAny>>,
}

impl SeekJob {
    fn receiver(&self) -> Option<std::sync::mpsc::Receiver<JobResult>> {
        self.rx.lock().unwrap_or_else(|e| e.into_inner()).take()
    }
}

impl Drop for SeekJob {
    /// A job dropped before `wait()` still waits for its pool thread, which
    /// reads the points array that this object keeps alive.
    fn drop(&mut self) {
        if std::process::id() != self.pid {
            return; // a forked child: the parent's pool thread does not run here
        }
        if let Some(rx) = self.receiver() {
            Python::attach(|py| py.detach(move || drop(rx.recv())));
        }
    }
}

#[pymethods]
impl SeekJob {
    /// Block (without the GIL) until the seek is done -> its `SeekOutput`.
    /// A second call is a RuntimeError; a Rust error or panic is raised here.
    fn wait(&self, py: Python<'_>) -> PyResult<SeekOutput> {
        if std::process::id() != self.pid {
            return Err(pyo3::exceptions::PyRuntimeError::new_err(
                "SeekJob.wait: this job was started by the parent process before a fork; \
                 it cannot be waited for in the child",
            ));
        }
        let rx = self
            .receiver()
            .ok_or_else(|| pyo3::exceptions::PyRuntimeError::new_err("SeekJob.wait: called twice"))?;
        match py.detach(move || rx.recv()) {
            Ok(Ok(Ok(found))) => Ok(output(py, &found)),
            Ok(Ok(Err(e))) => Err(e.into()),
            Ok(Err(msg)) => Err(panic_error(&msg)),
            Err(_) => Err(InternalError::new_err(
                "fnp internal error: a seek job ended without an answer (please report it)",
            )),
        }
    }
}

/// A read-only view's raw parts, sent to a pool thread: the array object they
/// point into is held by the `SeekJob`, which outlives the thread's use of it.
struct RawView {
    ptr: *const f32,
    rows: usize,
    cols: usize,
}

#[allow(unsafe_code)]
// SAFETY: the pointer is only read, while the owning array is kept alive by
// the job (see `SeekJob::drop`); f32 data are plain values.
unsafe impl Send for RawView {}

/// The points a job reads: in place (a C-ordered array, kept alive by the
/// job), else an owned copy.
enum JobPoints {
    InPlace(RawView),
    Owned(Array2<f32>),
}

impl JobPoints {
    #[allow(unsafe_code)]
    fn view(&self) -> ArrayView2<'_, f32> {
        match self {
            // SAFETY: `RawView` was taken from a standard-layout (rows, cols)
            // view of an array that lives until the job is waited for or dropped
            JobPoints::InPlace(r) => unsafe { ArrayView2::from_shape_ptr((r.rows, r.cols), r.ptr) },
            JobPoints::Owned(a) => a.view(),
        }
    }
}

/// `seek`, started on the pool and returned at once as a `SeekJob`: the
/// caller keeps the GIL and can read or write files while the core works.
/// The arrays are checked here. A C-ordered float32 points array is read in
/// place, so it must not be written to until the job is done (the job keeps
/// it alive); other points, and the small arrays, are copied.
#[pyfunction]
#[allow(clippy::too_many_arguments)] // the frame's arrays, then the knobs
fn seek_start<'py>(
    py: Python<'py>,
    points: Bound<'py, PyAny>,
    boxes2d: Bound<'py, PyAny>,
    cameras: Bound<'py, PyAny>,
    anchors: Bound<'py, PyAny>,
    lidar_to_image: Bound<'py, PyAny>,
    image_sizes: Bound<'py, PyAny>,
    params: &Bound<'py, SeekParams>,
) -> PyResult<SeekJob> {
    guard(|| {
        let prm = params.get().0.clone();
        with_checked(
            points,
            boxes2d,
            cameras,
            anchors,
            lidar_to_image,
            image_sizes,
            |a| {
                let (pts, keep) = if a.pts.is_standard_layout() {
                    let (rows, cols) = a.pts.dim();
                    let raw = RawView {
                        ptr: a.pts.as_ptr(),
                        rows,
                        cols,
                    };
                    (JobPoints::InPlace(raw), Some(a.points_obj))
                } else {
                    (JobPoints::Owned(py.detach(|| a.pts.to_owned())), None)
                };
                let (b2, an) = (a.b2.to_owned(), a.an.to_owned());
                let (cam_of, cams) = (a.cam_of, a.cams);
                let mut job = start_job(move || {
                    crate::seek::seek(pts.view(), b2.view(), &cam_of, an.view(), &cams, &prm)
                });
                job._points = keep;
                Ok(job)
            },
        )
    })
}

/// Run `f` on the pool; its answer (or its panic's message) goes to the job.
fn start_job(f: impl FnOnce() -> Result<Vec<Found>, Error> + Send + 'static) -> SeekJob {
    let (tx, rx) = std::sync::mpsc::channel::<JobResult>();
    par::spawn(move || {
        let r =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).map_err(|p| panic_message(p.as_ref()));
        let _ = tx.send(r); // a job dropped unwaited is no error
    });
    SeekJob {
        rx: std::sync::Mutex::new(Some(rx)),
        pid: std::process::id(),
        _points: None,
    }
}

/// Threads the kernels use (RAYON_NUM_THREADS, else all cores).
#[pyfunction]
fn num_threads() -> PyResult<usize> {
    guard(|| Ok(par::num_threads()))
}

/// Use n threads from now on (0 restores the default). `n` is any Python
/// integer but a bool: one outside [0, 4096] is a ValueError (never pyo3's
/// OverflowError from the conversion to C), a non-integer a TypeError.
#[pyfunction]
fn set_num_threads(n: &Bound<'_, PyAny>) -> PyResult<()> {
    guard(|| {
        let range = |got: String| {
            err(
                "n",
                format!("expected a thread count in [0, 4096] (0 = default), got {got}"),
            )
        };
        if n.is_instance_of::<PyBool>() {
            return Err(PyTypeError::new_err(format!(
                "n: expected an integer thread count, got {}",
                got(n)
            )));
        }
        let k = match n.extract::<i128>() {
            Ok(k) => k,
            Err(e) if e.is_instance_of::<PyOverflowError>(n.py()) => {
                return Err(range(n.str().map_or_else(|_| "?".to_string(), |s| s.to_string())));
            }
            Err(_) => {
                return Err(PyTypeError::new_err(format!(
                    "n: expected an integer thread count, got {}",
                    got(n)
                )));
            }
        };
        if !(0..=4096).contains(&k) {
            return Err(range(k.to_string()));
        }
        par::set_num_threads(k as usize);
        Ok(())
    })
}

/// Panic inside the core, on a pool thread, with `message`: a check that a
/// Rust panic reaches Python as `InternalError` (an `Exception`), never as
/// pyo3's `PanicException`.
#[pyfunction]
fn trigger_panic(message: &str) -> PyResult<()> {
    guard(|| {
        let m = message.to_string();
        par::install(move || {
            rayon::join(|| (), move || panic!("{m}"));
        });
        Ok(())
    })
}

/// A `SeekJob` whose pool thread panics with `message` (inside a nested
/// parallel call, as a seek's would): `wait()` must raise `InternalError`.
#[pyfunction]
fn trigger_panic_job(message: &str) -> SeekJob {
    let m = message.to_string();
    start_job(move || {
        rayon::join(|| (), move || panic!("{m}"));
        Ok(Vec::new())
    })
}

/// The instruction set the point-in-box kernel dispatched to ("avx512", "avx2", "baseline").
#[pyfunction]
fn simd_isa() -> PyResult<&'static str> {
    guard(|| Ok(crate::simd::isa()))
}

/// Run the binding's array conversions once (see `_core`).
fn warm_up(py: Python<'_>) -> PyResult<()> {
    let f = ndarray::Array2::<f32>::zeros((1, 7)).into_pyarray(py);
    let l = pyo3::types::PyList::new(py, [0.0f64, 1.0])?;
    for ob in [f.as_any(), l.as_any()] {
        let _ = real::<f32>(ob, "warm-up", REALS)?.as_array();
        let _ = real::<f64>(ob, "warm-up", REALS)?.as_array();
    }
    let i = vec![0i64].into_pyarray(py);
    let _ = real::<i64>(i.as_any(), "warm-up", INTS)?.as_array();
    let _ = (vec![0u8].into_pyarray(py), vec![false].into_pyarray(py));
    Ok(())
}

/// numpy's C API, fetched once at import ([`warm_up`]). rust-numpy fetches
/// it on first use by importing numpy and running `numpy.lib.NumpyVersion`,
/// Python code that a Ctrl-C (a `KeyboardInterrupt`) can interrupt, and then
/// panics ("Failed to access NumPy array API capsule") with that error inside
/// its message, which pyo3 raises as a `PanicException`. So numpy is imported
/// here first, where such an error is the Python exception itself, and a panic
/// that still gets through (a signal landing inside rust-numpy's own calls) is
/// raised as the `KeyboardInterrupt` it carries, or an `ImportError` naming
/// numpy.
fn load_numpy_api(py: Python<'_>) -> PyResult<()> {
    py.import("numpy")?;
    py.import("numpy.lib")?;
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| warm_up(py))) {
        Ok(r) => r,
        Err(payload) => {
            LAST_PANIC_AT.lock().unwrap_or_else(|e| e.into_inner()).take();
            let msg = panic_message(payload.as_ref());
            if msg.contains("KeyboardInterrupt") {
                Err(PyKeyboardInterrupt::new_err(
                    "interrupted while fnp._core loaded numpy's C API",
                ))
            } else {
                Err(PyImportError::new_err(format!(
                    "fnp._core: numpy's C API could not be loaded: {msg}"
                )))
            }
        }
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // The one-time initialisations (the ISA; numpy's C API, its borrow
    // registry, the dtypes) happen now, at import. Each takes a lock while it
    // runs, and a child forked while another thread held one would wait for
    // it forever.
    crate::simd::isa();
    install_panic_hook();
    load_numpy_api(m.py())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(points_in_boxes, m)?)?;
    m.add_function(wrap_pyfunction!(points_in_boxes_indices, m)?)?;
    m.add_function(wrap_pyfunction!(box_corners, m)?)?;
    m.add_function(wrap_pyfunction!(project_points, m)?)?;
    m.add_function(wrap_pyfunction!(project_boxes, m)?)?;
    m.add_function(wrap_pyfunction!(crop_frustum, m)?)?;
    m.add_function(wrap_pyfunction!(iou_2d, m)?)?;
    m.add_function(wrap_pyfunction!(iou_2d_pairs, m)?)?;
    m.add_function(wrap_pyfunction!(iou_bev, m)?)?;
    m.add_function(wrap_pyfunction!(iou_3d, m)?)?;
    m.add_function(wrap_pyfunction!(nms_bev, m)?)?;
    m.add_function(wrap_pyfunction!(nms_2d, m)?)?;
    m.add_function(wrap_pyfunction!(seek, m)?)?;
    m.add_function(wrap_pyfunction!(seek_start, m)?)?;
    m.add_function(wrap_pyfunction!(fgr, m)?)?;
    m.add_function(wrap_pyfunction!(fgr_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(fgr_check, m)?)?;
    m.add_class::<FgrOutput>()?;
    m.add("FGR_REASONS", PyTuple::new(m.py(), Fail::ALL.map(Fail::label))?)?;
    m.add_class::<SeekJob>()?;
    m.add_class::<SeekParams>()?;
    m.add_class::<SeekOutput>()?;
    m.add("REASONS", PyTuple::new(m.py(), Reason::ALL.map(Reason::label))?)?;
    m.add_function(wrap_pyfunction!(num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(simd_isa, m)?)?;
    m.add_function(wrap_pyfunction!(trigger_panic, m)?)?;
    m.add_function(wrap_pyfunction!(trigger_panic_job, m)?)?;
    m.add("InternalError", m.py().get_type::<InternalError>())?;
    m.add("MAX_IMAGE_SIDE", crate::MAX_IMAGE_SIDE)?;
    m.add("MAX_ANCHOR_SIZE", Params::MAX_ANCHOR_SIZE)?;
    Ok(())
}

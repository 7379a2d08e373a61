"""Type stubs for the Rust extension `fnp._core` (see rust/py.rs).

All array arguments accept any real array-like (integer or float dtype; bool,
complex and object arrays are refused); float32 is the zero-copy path. Bad
shapes, non-finite values and out-of-range arguments raise ValueError naming the
argument; a result or copy too large to allocate raises MemoryError naming the
function and the size; a Rust panic (a bug) raises `InternalError`, a RuntimeError.
"""

from collections.abc import Sequence
from typing import ClassVar, final

import numpy as np
from numpy.typing import ArrayLike, NDArray

__version__: str

def points_in_boxes(points: ArrayLike, boxes: ArrayLike, margin: float = 0.0) -> NDArray[np.int64]:
    """(N, 3+C), (M, 7) -> (M,) int64: number of points inside each box.

    OpenPCDet's rule: |z - cz| <= dz/2, |x'| < dx/2 + margin, |y'| < dy/2 + margin.
    """

def points_in_boxes_indices(
    points: ArrayLike, boxes: ArrayLike, margin: float = 0.0
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(N, 3+C), (M, 7) -> offsets (M+1,), indices: the points inside each box (CSR)."""

def box_corners(boxes: ArrayLike) -> NDArray[np.float32]:
    """(M, 7) -> (M, 8, 3) float32 corners in OpenPCDet's order."""

def project_points(points: ArrayLike, lidar_to_image: ArrayLike) -> NDArray[np.float32]:
    """(N, 3+C), (3, 4) -> (N, 3) float32 (u, v, camera depth); u = v = NaN where depth <= 0."""

def project_boxes(
    boxes: ArrayLike,
    lidar_to_image: ArrayLike,
    width: float,
    height: float,
    mode: str = "clip",
    near: float = 0.1,
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """(M, 7), (3, 4) -> rects (M, 4) float32, visible (M,) bool.

    mode "clip": clip each box at the plane depth = near, project, clip the
    rectangle to the image. mode "clamp": the authors' variant.
    """

def crop_frustum(
    points: ArrayLike,
    boxes2d: ArrayLike,
    lidar_to_image: ArrayLike,
    width: float,
    height: float,
    near: float = 1e-5,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(N, 3+C), (K, 4), (3, 4) -> offsets (K+1,), indices: each 2D box's frustum points (CSR)."""

def iou_2d(a: ArrayLike, b: ArrayLike) -> NDArray[np.float32]:
    """(Ka, 4), (Kb, 4) -> (Ka, Kb) float32 IoU of image rectangles."""

def iou_2d_pairs(a: ArrayLike, b: ArrayLike) -> NDArray[np.float32]:
    """(K, 4), (K, 4) -> (K,) float32 IoU of a[i] with b[i]."""

def iou_bev(a: ArrayLike, b: ArrayLike) -> NDArray[np.float32]:
    """(Ma, 7), (Mb, 7) -> (Ma, Mb) float32 rotated bird's-eye-view IoU (exact)."""

def iou_3d(a: ArrayLike, b: ArrayLike) -> NDArray[np.float32]:
    """(Ma, 7), (Mb, 7) -> (Ma, Mb) float32 3D IoU (boxes rotated about z)."""

def nms_bev(boxes: ArrayLike, scores: ArrayLike, threshold: float) -> NDArray[np.int64]:
    """(M, 7), (M,) -> kept indices (int64), by descending score; a box is
    suppressed when its BEV IoU with a kept box is > threshold."""

def nms_2d(boxes: ArrayLike, scores: ArrayLike, threshold: float) -> NDArray[np.int64]:
    """(K, 4), (K,) -> kept indices (int64): greedy 2D NMS (suppress IoU > threshold)."""

MAX_IMAGE_SIDE: float
"""Largest image width or height (px) the kernels take (their column buckets grow with it)."""
MAX_ANCHOR_SIZE: float
"""Largest anchor side (m) that `seek` takes."""

class InternalError(RuntimeError):
    """A bug in the Rust core (a panic), raised as an ordinary exception."""

def trigger_panic(message: str) -> None:
    """Panic inside the core, on a pool thread: raises `InternalError` (a check
    that no Rust panic reaches Python as anything but an `Exception`)."""

def trigger_panic_job(message: str) -> SeekJob:
    """A `SeekJob` whose pool thread panics: its ``wait()`` raises `InternalError`."""

REASONS: tuple[str, ...]
"""Why a 2D box got no 3D box, by reason code (`SeekOutput.reason`): "ok",
"no points", "nothing in range", "IoU gate" (the search's), "removed by NMS",
"score" (the 2D filters of `fnp.seeker`)."""

@final
class SeekParams:
    """Every knob of the seeker, checked (rust/seek/params.rs).

    ``SeekParams()`` is the ``fixed`` preset; keyword arguments replace single
    knobs. `fnp.SeekerConfig` maps onto it 1:1 (``SeekerConfig.params()``).
    Out-of-range values and values of the wrong type raise ValueError naming
    the knob; an unknown keyword raises TypeError.
    """

    FIELDS: ClassVar[tuple[str, ...]]
    def __new__(
        cls,
        *,
        depth_steps: int = ...,
        scales: Sequence[float] = ...,
        headings: Sequence[float] = ...,
        depth_quantiles: Sequence[float] = ...,
        depth_range: Sequence[float] = ...,
        max_range: float = ...,
        min_iou: float = ...,
        density_weight: float = ...,
        iou_weight: float = ...,
        clamp_to_points: bool = ...,
        inside_margin: float = ...,
        front_temperature: float = ...,
        projection: str = ...,
        near_plane: float = ...,
        height_mode: str = ...,
        ground_clearance: float = ...,
        ground_plane: bool = ...,
        refine: bool = ...,
        free_space_weight: float = ...,
        free_space_core: float = ...,
        free_space_quantile: float = ...,
        recenter: bool = ...,
        fit: bool = ...,
        density_pseudo_count: float = ...,
        height_weight: float = ...,
        height_noise: float = ...,
        ground_sigma: float = ...,
        exclusive_returns: bool = ...,
        two_views: bool = ...,
        pinhole_window: bool = ...,
        grow_cluster: bool = ...,
    ) -> SeekParams: ...
    @property
    def depth_steps(self) -> int: ...
    @property
    def scales(self) -> list[float]: ...
    @property
    def headings(self) -> list[float]: ...
    @property
    def depth_quantiles(self) -> tuple[float, float]: ...
    @property
    def depth_range(self) -> tuple[float, float]: ...
    @property
    def max_range(self) -> float: ...
    @property
    def min_iou(self) -> float: ...
    @property
    def density_weight(self) -> float: ...
    @property
    def iou_weight(self) -> float: ...
    @property
    def clamp_to_points(self) -> bool: ...
    @property
    def inside_margin(self) -> float: ...
    @property
    def front_temperature(self) -> float: ...
    @property
    def projection(self) -> str: ...
    @property
    def near_plane(self) -> float: ...
    @property
    def height_mode(self) -> str: ...
    @property
    def ground_clearance(self) -> float: ...
    @property
    def ground_plane(self) -> bool: ...
    @property
    def refine(self) -> bool: ...
    @property
    def free_space_weight(self) -> float: ...
    @property
    def free_space_core(self) -> float: ...
    @property
    def free_space_quantile(self) -> float: ...
    @property
    def recenter(self) -> bool: ...
    @property
    def fit(self) -> bool: ...
    @property
    def density_pseudo_count(self) -> float: ...
    @property
    def height_weight(self) -> float: ...
    @property
    def height_noise(self) -> float: ...
    @property
    def ground_sigma(self) -> float: ...
    @property
    def exclusive_returns(self) -> bool: ...
    @property
    def two_views(self) -> bool: ...
    @property
    def pinhole_window(self) -> bool: ...
    @property
    def grow_cluster(self) -> bool: ...

@final
class SeekOutput:
    """The search's answer, one row per 2D box, in input order."""

    @property
    def boxes(self) -> NDArray[np.float32]:
        """(K, 7) LiDAR boxes, zeros where ``reason != 0``."""
    @property
    def score(self) -> NDArray[np.float32]:
        """(K,) oracle score of the chosen candidate."""
    @property
    def density(self) -> NDArray[np.float32]:
        """(K,) its normalised density n / max n."""
    @property
    def iou(self) -> NDArray[np.float32]:
        """(K,) IoU of its projection with the 2D box."""
    @property
    def quality(self) -> NDArray[np.float32]:
        """(K,) how far the final box can be trusted, in [0, 1]: its projected IoU times
        n / (n + 1), n its object returns."""
    @property
    def n_points(self) -> NDArray[np.int64]:
        """(K,) frustum points."""
    @property
    def n_inside(self) -> NDArray[np.int64]:
        """(K,) frustum points inside the chosen box."""
    @property
    def n_candidates(self) -> NDArray[np.int64]:
        """(K,) candidates that passed both gates."""
    @property
    def reason(self) -> NDArray[np.uint8]:
        """(K,) reason code, an index into `REASONS` (0 = ok, 1-3 from the search)."""
    def __len__(self) -> int: ...

def seek(
    points: ArrayLike,
    boxes2d: ArrayLike,
    cameras: ArrayLike,
    anchors: ArrayLike,
    lidar_to_image: ArrayLike,
    image_sizes: ArrayLike,
    params: SeekParams,
) -> SeekOutput:
    """The greedy box seeker over a whole frame (see rust/seek/).

    (N, 3+C) points, (K, 4) boxes2d, (K,) camera index, (K, 3) anchors (l, w, h) or (K, 6)
    anchors then their spreads (one sd of l, w, h: the fitting stage's prior),
    (C, 3, 4) lidar_to_image, (C, 2) image sizes (width, height), the knobs
    -> a `SeekOutput`.
    """

@final
class SeekJob:
    """A `seek_start` running on the pool."""

    def wait(self) -> SeekOutput:
        """Block (without the GIL) until the seek is done -> its `SeekOutput`.
        A second call, or a call in a forked child, is a RuntimeError."""

def seek_start(
    points: ArrayLike,
    boxes2d: ArrayLike,
    cameras: ArrayLike,
    anchors: ArrayLike,
    lidar_to_image: ArrayLike,
    image_sizes: ArrayLike,
    params: SeekParams,
) -> SeekJob:
    """`seek`, started on the pool and returned at once. The arrays are checked
    here; a C-ordered float32 ``points`` array is read in place (kept alive by
    the job; do not write to it until ``wait()`` returns), others are copied."""


FGR_REASONS: tuple[str, ...]
"""Why FGR gave no box, by reason code (`FgrOutput.reason`): "ok", "no points",
"too few points", "no segment", "segment too large", "height prior", "size prior",
"key vertex" (rust/fgr.rs `Fail`)."""

@final
class FgrOutput:
    """FGR's answer, one row per 2D box (rust/fgr.rs `FgrFound`)."""

    @property
    def boxes(self) -> NDArray[np.float32]:
        """(K, 7) LiDAR boxes, zeros where ``reason != 0``."""
    @property
    def n_points(self) -> NDArray[np.int64]:
        """(K,) frustum points."""
    @property
    def n_free(self) -> NDArray[np.int64]:
        """(K,) non-ground frustum points (the region growing's origin)."""
    @property
    def n_inside(self) -> NDArray[np.int64]:
        """(K,) points of the object's segment."""
    @property
    def reason(self) -> NDArray[np.uint8]:
        """(K,) reason code, an index into `FGR_REASONS` (0 = ok)."""
    def __len__(self) -> int: ...

def fgr(
    points: ArrayLike,
    boxes2d: ArrayLike,
    cameras: ArrayLike,
    anchors: ArrayLike,
    lidar_to_image: ArrayLike,
    image_sizes: ArrayLike,
    knobs: dict[str, object] | None = None,
) -> FgrOutput:
    """FGR (the paper's Baseline IV) over a whole frame: `seek`'s arrays, checked by
    the same code with the same messages ((K, 3) or (K, 6) anchors, sizes used), and
    the knobs of `fgr_defaults` -> an `FgrOutput`."""

def fgr_check(knobs: dict[str, object]) -> None:
    """Check FGR knobs as `fgr` would: a ValueError naming the first bad one."""

def fgr_defaults() -> dict[str, object]:
    """FGR's knobs with the authors' defaults (weiyithu/FGR configs/config.yaml)."""


def num_threads() -> int:
    """Threads the kernels use (RAYON_NUM_THREADS, else all cores)."""

def set_num_threads(n: int) -> None:
    """Use n threads from now on (0 restores the default). n outside [0, 4096] is a
    ValueError (any Python int, never an OverflowError); a bool or non-integer a TypeError."""

def simd_isa() -> str:
    """The instruction set the point-in-box kernel dispatched to ("avx512", "avx2", "baseline")."""

"""Geometry and density simulators of the Remote Propagator (paper §4.3).

Every training frame gets up to ``n_paste`` objects from the memory bank
(`fnp.MemoryBank`), each moved, turned, optionally thinned and pasted:

1. choose: a class uniformly, then one of its bank objects uniformly
   (`choose_objects`);
2. density simulator (`dropout_indices`): with probability ``p_drop`` drop
   ``N_drop ~ U{0, ..., floor(N/2)}`` of the object's N points, without
   replacement;
3. geometry simulator (`paste_objects`): up to ``max_tries`` placements, each
   with centre noise ``N(0, sigma_xyz^2)`` and heading noise
   ``N(0, sigma_theta^2)``, a minimum range, and a collision test (rotated BEV
   IoU) against every box already in the scene and the earlier pastes; the
   first valid try wins, no valid try = no paste;
4. the box is put on the ground at its new place, the scene points inside it are
   removed (as GT sampling does), and the object's points are rotated and
   translated there.

Presets (docs/reference.md §3.6-3.7, §8 items 9-12): ``fixed()`` is the product
default, ``reference()`` reproduces the authors' code:

=====================  ===============================  ===============================
                       fixed                            reference
=====================  ===============================  ===============================
heading noise          N(0, (pi/4)^2)                   0.785 * U[0, 1)  (one-sided)
z                      bottom on the local ground       z0 + N(0, 1)
min range              3 m, horizontal                  3 m, 3D norm of the centre
collision              any overlap (BEV IoU > 0)        BEV IoU >= 0.1
collision set          scene boxes + seeker + ego       scene boxes + ego (no seeker)
scene points in box    removed                          kept
class draw             among non-empty classes          among all classes, empty skipped
p_drop                 0.2, without replacement         0.5, randint(N//2, N) indices
                       N_drop ~ U{0..floor(N/2)}        with replacement, only N > 10
=====================  ===============================  ===============================

Collision choice (fixed): *any* BEV overlap is a collision. A pasted object
that overlaps a real one by even 9 % IoU puts points of two objects in one box,
which is a wrong label; exact rotated IoU makes "IoU > 0" cheap and well defined
(touching boxes have IoU exactly 0 and are allowed).

Ground (fixed): the scene points in the new footprint enlarged by
``ground_margin`` (m) in xy, any height, give the ground height as their
``ground_percentile``-th z percentile; the box bottom is put there. With fewer
than ``ground_min_points`` such points the object keeps its original bottom z.

Remote placement (`RemoteConfig`, optional, off in both presets): with
probability ``p_far`` a try pushes the (noised) centre out along its own ray by
``s ~ U[s_lo, s_hi)`` (``r_new = s * r``, azimuth kept, so the sensor sees the
same side of the object), within ``max_range``. A spinning LiDAR samples the
scene on a fixed angular grid (``azimuth_res`` x ``elevation_res`` rad) and
returns at most one point per beam (the first hit). An object at range ``r``
subtends angles ~ size / r, so moved from ``r_old`` to ``r_new`` its returns
drop by ``(r_old / r_new)^2``. We reproduce that by binning the pasted points'
(azimuth, elevation) as seen from the sensor *at the new place* on the sensor's
native grid (random grid phase per object) and keeping, per cell, the
``points_per_cell`` points nearest the sensor (first returns). This is the
same as binning at the old place with the resolution scaled by
``r_new / r_old``. It does not add occlusion by other objects, and it does not
up-sample objects that were sparser than the grid.

All functions are pure given an explicit `numpy.random.Generator`; the Rust
kernels do the IoU and point-in-box work.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fnp import _core
from fnp.boxes import as_boxes, iou_bev_matrix, nonempty
from fnp.memory import EGO_BOX, BankObject, MemoryBank

__all__ = [
    "MAX_PASTE",
    "MAX_TRIES",
    "DropConfig",
    "PasteConfig",
    "PasteResult",
    "PropagatorConfig",
    "RemoteConfig",
    "choose_objects",
    "dropout_indices",
    "drop_points",
    "paste_objects",
    "propagate",
    "thin_for_range",
]

# Height of the "tall" boxes used to gather ground points at any z (m).
_TALL = 1.0e6


# ---------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------


#: upper bounds of `PasteConfig.n_paste` / ``max_tries`` (defaults 10 / 10): the
#: candidate arrays and IoU matrices grow with n_paste x max_tries, so an absurd
#: value must be a clear error, not a MemoryError deep inside.
MAX_PASTE = 10_000
MAX_TRIES = 1_000


def _require_finite_fields(cfg: object, names: Sequence[str]) -> None:
    for name in names:
        v = getattr(cfg, name)
        vals = v if isinstance(v, tuple) else (v,)
        for x in vals:
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise ValueError(f"{type(cfg).__name__}.{name} must be a finite number, got {v!r}")


def _require_int(name: str, v: object) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise ValueError(f"{name} must be an int, got {v!r}")


@dataclass(frozen=True)
class DropConfig:
    """Density simulator.

    Attributes:
        p_drop: probability that an object is thinned.
        with_replacement: ``False`` (fixed): drop ``N_drop ~ U{0..floor(N/2)}``
            points without replacement, order kept. ``True`` (reference): keep
            ``randint(N//2, N)`` indices drawn with replacement, as the code.
        min_points: only objects with more than this many points are thinned
            (reference: 10, from the code's ``N > 2 * min_points``).
    """

    p_drop: float = 0.2
    with_replacement: bool = False
    min_points: int = 0

    def __post_init__(self) -> None:
        _require_int("min_points", self.min_points)
        if not 0.0 <= self.p_drop <= 1.0:
            raise ValueError(f"p_drop must be in [0, 1], got {self.p_drop}")
        if self.min_points < 0:
            raise ValueError(f"min_points must be >= 0, got {self.min_points}")

    @classmethod
    def fixed(cls) -> DropConfig:
        """The paper: p = 0.2, N_drop ~ U[0, N/2], without replacement."""
        return cls()

    @classmethod
    def reference(cls) -> DropConfig:
        """The code: p = 0.5 (the config's 0.2 never reaches it), with replacement, N > 10."""
        return cls(p_drop=0.5, with_replacement=True, min_points=10)


@dataclass(frozen=True)
class RemoteConfig:
    """Optional far placement with LiDAR-consistent thinning (module docstring).

    Attributes:
        p_far: probability that a placement try is pushed out along its ray.
        scale: ``(s_lo, s_hi)``, ``r_new / r_old ~ U[s_lo, s_hi)``, s_lo >= 1.
        max_range: far tries beyond this horizontal range (m) are rejected.
        azimuth_res / elevation_res: the sensor's angular grid (rad). Defaults:
            nuScenes' HDL-32E, about 0.33 deg x 1.33 deg.
        points_per_cell: returns kept per grid cell (1 = one sweep; more
            mimics accumulated sweeps).
    """

    p_far: float = 0.5
    scale: tuple[float, float] = (1.0, 2.0)
    max_range: float = 54.0
    azimuth_res: float = math.radians(0.33)
    elevation_res: float = math.radians(1.33)
    points_per_cell: int = 1

    def __post_init__(self) -> None:
        _require_finite_fields(self, ("p_far", "max_range", "azimuth_res", "elevation_res"))
        _require_finite_fields(self, ("scale",))
        _require_int("points_per_cell", self.points_per_cell)
        if not 0.0 <= self.p_far <= 1.0:
            raise ValueError(f"p_far must be in [0, 1], got {self.p_far}")
        lo, hi = self.scale
        if not 1.0 <= lo <= hi:
            raise ValueError(f"scale must satisfy 1 <= lo <= hi, got {self.scale}")
        if self.azimuth_res <= 0 or self.elevation_res <= 0 or self.points_per_cell < 1:
            raise ValueError("angular resolutions must be > 0 and points_per_cell >= 1")


@dataclass(frozen=True)
class PasteConfig:
    """Geometry simulator (module docstring has the preset table).

    Attributes:
        n_paste: paste attempts per frame.
        sigma_xyz: std of the centre noise (m).
        z_mode: ``"ground"`` (bottom on the local ground), ``"noise"`` (z0 +
            N(0, sigma_xyz^2), the code), ``"keep"`` (z0: noise x, y only).
        heading_noise: ``"gaussian"``: N(0, sigma_theta^2); ``"uniform"``:
            sigma_theta * U[0, 1) (the code).
        sigma_theta: heading noise scale (rad).
        min_range: tries with the centre nearer than this are rejected (m).
        range_3d: the range is the 3D norm of the centre (code) instead of the
            horizontal one.
        max_tries: placement tries per object.
        collision_iou, collision_inclusive: a try collides with a box when
            BEV IoU > collision_iou (or >= when inclusive).
        check_seeker: seeker boxes are in the collision set (the code: no).
        include_ego: the ego box `fnp.memory.EGO_BOX` is in the collision set.
        remove_points: remove the scene points inside each pasted box.
        ground_margin, ground_percentile, ground_min_points: the ground estimate.
        skip_empty_classes: draw the class among all classes and skip the
            attempt if its queue is empty (code) instead of drawing among
            non-empty classes.
        remote: far placement, None = off.
    """

    n_paste: int = 10
    sigma_xyz: float = 1.0
    z_mode: Literal["ground", "noise", "keep"] = "ground"
    heading_noise: Literal["gaussian", "uniform"] = "gaussian"
    sigma_theta: float = math.pi / 4
    min_range: float = 3.0
    range_3d: bool = False
    max_tries: int = 10
    collision_iou: float = 0.0
    collision_inclusive: bool = False
    check_seeker: bool = True
    include_ego: bool = True
    remove_points: bool = True
    ground_margin: float = 1.0
    ground_percentile: float = 10.0
    ground_min_points: int = 5
    skip_empty_classes: bool = False
    remote: RemoteConfig | None = None

    def __post_init__(self) -> None:
        # A NaN here switches a rule off without a word (``iou > nan`` is never a
        # collision, ``range >= nan`` rejects every try), so every float must be finite.
        _require_finite_fields(self, ("sigma_xyz", "sigma_theta", "min_range", "collision_iou",
                                      "ground_margin", "ground_percentile"))
        for name in ("n_paste", "max_tries", "ground_min_points"):
            _require_int(name, getattr(self, name))
        if not 0 <= self.n_paste <= MAX_PASTE:
            raise ValueError(f"n_paste must be in [0, {MAX_PASTE}], got {self.n_paste}")
        if not 1 <= self.max_tries <= MAX_TRIES:
            raise ValueError(f"max_tries must be in [1, {MAX_TRIES}], got {self.max_tries}")
        if self.sigma_xyz < 0 or self.sigma_theta < 0:
            raise ValueError("sigma_xyz and sigma_theta must be >= 0")
        if self.z_mode not in ("ground", "noise", "keep"):
            raise ValueError(f"z_mode must be ground / noise / keep, got {self.z_mode!r}")
        if self.heading_noise not in ("gaussian", "uniform"):
            raise ValueError(
                f"heading_noise must be gaussian / uniform, got {self.heading_noise!r}"
            )
        if not 0.0 <= self.ground_percentile <= 100.0:
            raise ValueError("ground_percentile must be in [0, 100]")

    @classmethod
    def fixed(cls) -> PasteConfig:
        return cls()

    @classmethod
    def reference(cls) -> PasteConfig:
        return cls(
            z_mode="noise",
            heading_noise="uniform",
            sigma_theta=0.785,
            range_3d=True,
            collision_iou=0.1,
            collision_inclusive=True,
            check_seeker=False,
            remove_points=False,
            skip_empty_classes=True,
        )


@dataclass(frozen=True)
class PropagatorConfig:
    """Geometry + density simulators together."""

    paste: PasteConfig = field(default_factory=PasteConfig)
    drop: DropConfig = field(default_factory=DropConfig)

    @classmethod
    def fixed(cls) -> PropagatorConfig:
        return cls(PasteConfig.fixed(), DropConfig.fixed())

    @classmethod
    def reference(cls) -> PropagatorConfig:
        return cls(PasteConfig.reference(), DropConfig.reference())


# ---------------------------------------------------------------------------
# Density simulator
# ---------------------------------------------------------------------------


def dropout_indices(n: int, rng: np.random.Generator, config: DropConfig) -> NDArray[np.int64]:
    """Rows of an n-point object that survive the density simulator.

    Returns (n',) int64 indices into the object's points: ascending and unique
    without replacement; in draw order, possibly repeated, with replacement.
    """
    if n <= config.min_points or n == 0 or rng.random() >= config.p_drop:
        return np.arange(n, dtype=np.int64)
    if config.with_replacement:
        # The code: np.random.randint(N // 2, N) points, np.random.randint indices.
        keep = int(rng.integers(n // 2, n))
        return rng.integers(0, n, size=keep).astype(np.int64)
    n_drop = int(rng.integers(0, n // 2 + 1))
    dropped = rng.choice(n, size=n_drop, replace=False)
    mask = np.ones(n, dtype=np.bool_)
    mask[dropped] = False
    return np.flatnonzero(mask).astype(np.int64)


def drop_points(points: NDArray[Any], rng: np.random.Generator, config: DropConfig) -> NDArray[Any]:
    """(n, 3+C) -> (n', 3+C) points after the density simulator (`dropout_indices`)."""
    return points[dropout_indices(points.shape[0], rng, config)]


# ---------------------------------------------------------------------------
# Remote thinning
# ---------------------------------------------------------------------------


def thin_for_range(
    points: ArrayLike,
    group: ArrayLike,
    rng: np.random.Generator,
    config: RemoteConfig,
) -> NDArray[np.int64]:
    """Keep the points a LiDAR at the origin would return (module docstring).

    Args:
        points: (n, 3+C) LiDAR-frame points (m) at their new place.
        group: (n,) int object id of each point; each object gets its own
            random grid phase, and cells never mix objects.
        rng: draws the grid phases.
        config: the angular grid.

    Returns:
        (n',) int64 ascending indices of the kept points.
    """
    p = np.asarray(points, dtype=np.float64)
    g = np.asarray(group, dtype=np.int64).reshape(-1)
    n = p.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    _, gi = np.unique(g, return_inverse=True)
    n_groups = int(gi.max()) + 1
    phase = rng.random((n_groups, 2))
    horiz = np.hypot(p[:, 0], p[:, 1])
    r = np.hypot(horiz, p[:, 2])
    az = np.arctan2(p[:, 1], p[:, 0])
    # Azimuth relative to the object's mean direction, so an object behind the
    # sensor (azimuth near +-pi) is not split by the wrap-around.
    ref = np.arctan2(np.bincount(gi, np.sin(az), n_groups), np.bincount(gi, np.cos(az), n_groups))
    az = np.angle(np.exp(1j * (az - ref[gi])))
    el = np.arctan2(p[:, 2], horiz)
    ca = np.floor(az / config.azimuth_res + phase[gi, 0]).astype(np.int64)
    ce = np.floor(el / config.elevation_res + phase[gi, 1]).astype(np.int64)
    order = np.lexsort((r, ce, ca, gi))
    key = np.stack([gi[order], ca[order], ce[order]], axis=1)
    new_cell = np.ones(n, dtype=np.bool_)
    new_cell[1:] = (key[1:] != key[:-1]).any(axis=1)
    start = np.maximum.accumulate(np.where(new_cell, np.arange(n), 0))
    rank = np.arange(n) - start
    return np.sort(order[rank < config.points_per_cell]).astype(np.int64)


# ---------------------------------------------------------------------------
# Choosing objects from the bank
# ---------------------------------------------------------------------------


def choose_objects(
    queues: Mapping[int, Sequence[BankObject]],
    n: int,
    rng: np.random.Generator,
    *,
    classes: Sequence[int] | None = None,
    skip_empty: bool = False,
    class_counts: Mapping[int, int] | None = None,
    class_limit: float | None = None,
) -> list[BankObject]:
    """Draw up to n objects: a class uniformly, then an object of it uniformly.

    Args:
        queues: {label: objects}, e.g. `MemoryBank.queues()`.
        n: attempts.
        classes: the classes to draw from (default: the keys of ``queues``).
        skip_empty: draw among all ``classes`` and skip an attempt whose class
            is empty (the code); otherwise draw among the non-empty ones only.
        class_counts, class_limit: the code's cap: skip an attempt when the
            class already has ``>= class_limit`` boxes in the frame, counting
            ``class_counts`` (e.g. detector boxes) plus the objects chosen so far.

    Returns:
        The chosen objects in draw order (with repetition).
    """
    _require_int("n", n)
    if class_limit is not None and math.isnan(class_limit):
        raise ValueError("class_limit: expected a number or None, got nan (which would switch the cap off)")
    pool = sorted(queues) if classes is None else sorted(int(c) for c in classes)
    if not skip_empty:
        pool = [c for c in pool if len(queues.get(c, ())) > 0]
    counts: dict[int, int] = dict(class_counts or {})
    out: list[BankObject] = []
    if not pool:
        return out
    for _ in range(n):
        c = pool[int(rng.integers(len(pool)))]
        q = queues.get(c, ())
        if len(q) == 0:
            continue
        if class_limit is not None and counts.get(c, 0) >= class_limit:
            continue
        out.append(q[int(rng.integers(len(q)))])
        counts[c] = counts.get(c, 0) + 1
    return out


# ---------------------------------------------------------------------------
# Geometry simulator
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class PasteResult:
    """Output of `paste_objects` / `propagate`; K = pasted objects.

    Attributes:
        points: (N - R + P, 3+C): the scene points that were kept, in their
            original order, then the pasted points, object by object.
        boxes: (K, 7) float64 pasted boxes.
        labels: (K,) int64; scores: (K,) float64, from the bank objects.
        objects: the K bank objects that were pasted.
        removed: (R,) int64 ascending indices of the scene points removed.
        offsets: (K+1,) int64: object k's points are
            ``points[n_scene_kept + offsets[k] : n_scene_kept + offsets[k+1]]``.
        tries: (K,) int64 the try (0-based) that succeeded.
        far: (K,) bool the remote placement was used.
        attempted: number of objects that were offered.
    """

    points: NDArray[Any]
    boxes: NDArray[np.float64]
    labels: NDArray[np.int64]
    scores: NDArray[np.float64]
    objects: tuple[BankObject, ...]
    removed: NDArray[np.int64]
    offsets: NDArray[np.int64]
    tries: NDArray[np.int64]
    far: NDArray[np.bool_]
    attempted: int

    @property
    def n_scene_kept(self) -> int:
        return int(self.points.shape[0] - self.offsets[-1])

    @property
    def pasted_points(self) -> NDArray[Any]:
        """(P, 3+C) the pasted block of ``points``."""
        return self.points[self.n_scene_kept :]


def _collides(iou: NDArray[np.float32], cfg: PasteConfig) -> NDArray[np.bool_]:
    if cfg.collision_inclusive:
        return iou >= cfg.collision_iou
    return iou > cfg.collision_iou


def _compress_rows(a: NDArray[Any], mask: NDArray[np.bool_]) -> NDArray[Any]:
    """``a[mask]`` for a 2D array, ~7x faster: rows viewed as opaque records."""
    if a.flags.c_contiguous and a.shape[1] > 0:
        rec = a.view(np.dtype((np.void, a.dtype.itemsize * a.shape[1]))).reshape(-1)
        return rec[mask].view(a.dtype).reshape(-1, a.shape[1])
    return np.compress(mask, a, axis=0)


def _near_points(pts: NDArray[Any], boxes: NDArray[np.float64], margin: float) -> NDArray[np.int64]:
    """Ascending indices of a superset of the points within ``margin`` (m) of
    the boxes' footprints, from a uniform BEV grid whose cells are marked
    where a box's bounding square touches them."""
    n = pts.shape[0]
    radius = np.hypot(boxes[:, 3] / 2 + margin, boxes[:, 4] / 2 + margin) + 0.01
    cell = max(float(2.0 * radius.max()), 0.5)
    centre = boxes[:, :2]
    # One padding cell below and above, so clipped outside points land on False cells.
    lo = (centre - radius[:, None]).min(axis=0) - cell
    hi = (centre + radius[:, None]).max(axis=0)
    shape = (np.ceil((hi - lo) / cell)).astype(np.int64) + 2
    if int(shape[0]) * int(shape[1]) > 4_000_000:
        return np.arange(n, dtype=np.int64)
    lut = np.zeros((int(shape[0]), int(shape[1])), dtype=np.bool_)
    first = np.floor((centre - radius[:, None] - lo) / cell).astype(np.int64)
    last = np.floor((centre + radius[:, None] - lo) / cell).astype(np.int64)
    for (i0, j0), (i1, j1) in zip(first, last, strict=True):
        lut[i0 : i1 + 1, j0 : j1 + 1] = True
    inv = pts.dtype.type(1.0 / cell) if np.issubdtype(pts.dtype, np.floating) else 1.0 / cell
    ix = ((pts[:, 0] - lo[0].astype(pts.dtype)) * inv).astype(np.int64)
    iy = ((pts[:, 1] - lo[1].astype(pts.dtype)) * inv).astype(np.int64)
    np.clip(ix, 0, shape[0] - 1, out=ix)
    np.clip(iy, 0, shape[1] - 1, out=iy)
    return np.flatnonzero(lut.reshape(-1)[ix * shape[1] + iy]).astype(np.int64)


def _grouped_percentile(
    values: NDArray[np.float64], offsets: NDArray[np.int64], q: float
) -> NDArray[np.float64]:
    """Per CSR group, ``np.percentile(group, q)`` (linear interpolation);
    NaN for empty groups. values: (P,), offsets: (G+1,)."""
    g = offsets.shape[0] - 1
    counts = np.diff(offsets)
    grp = np.repeat(np.arange(g), counts)
    srt = values[np.lexsort((values, grp))]
    out = np.full(g, np.nan)
    has = counts > 0
    pos = (counts[has] - 1) * (q / 100.0)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, counts[has] - 1)
    frac = pos - lo
    start = offsets[:-1][has]
    out[has] = srt[start + lo] * (1.0 - frac) + srt[start + hi] * frac
    return out


def paste_objects(
    points: ArrayLike,
    scene_boxes: ArrayLike,
    objects: Sequence[BankObject],
    rng: np.random.Generator,
    config: PasteConfig | None = None,
    drop: DropConfig | None = None,
    *,
    seeker_boxes: ArrayLike | None = None,
) -> PasteResult:
    """Place and paste bank objects into one frame.

    Args:
        points: (N, 3+C) scene points, LiDAR frame (m); C must match the
            objects' channels.
        scene_boxes: (M, 7) every box already labelled in the frame that must
            not be hit: GT (after GT sampling) and detector pseudo-labels.
        objects: the bank objects to paste, e.g. from `choose_objects`.
        rng: all the randomness.
        config: geometry simulator (default `PasteConfig.fixed()`).
        drop: density simulator applied to each object first; None = off.
        seeker_boxes: (Ms, 7) seeker pseudo-labels; in the collision set only
            if ``config.check_seeker``.

    Returns:
        `PasteResult`. Objects that find no valid try are not pasted.
    """
    cfg = config if config is not None else PasteConfig()
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points: expected (N, 3+C), got shape {pts.shape}")
    out_dtype = pts.dtype if np.issubdtype(pts.dtype, np.floating) else np.dtype(np.float32)
    d = pts.shape[1]
    # A NaN obstacle would silently drop out of the collision test.
    scene = as_boxes(scene_boxes, "scene_boxes", finite=True)
    seeker = as_boxes(seeker_boxes, "seeker_boxes", finite=True)
    objs = list(objects)
    k_all = len(objs)
    for o in objs:
        if o.points.ndim != 2 or o.points.shape[1] != d:
            raise ValueError(f"object points have shape {o.points.shape}, the scene has D = {d}")

    # Density simulator first, as the code does (it thins the sample, then places it).
    local = [o.points if drop is None else drop_points(o.points, rng, drop) for o in objs]

    t = cfg.max_tries
    base = np.array([o.box for o in objs], dtype=np.float64).reshape(k_all, 7)
    noise = rng.standard_normal((k_all, t, 3)) * cfg.sigma_xyz
    if cfg.heading_noise == "gaussian":
        dyaw = rng.standard_normal((k_all, t)) * cfg.sigma_theta
    else:
        dyaw = rng.random((k_all, t)) * cfg.sigma_theta
    cx = base[:, None, 0] + noise[..., 0]
    cy = base[:, None, 1] + noise[..., 1]
    cz = base[:, None, 2] + noise[..., 2]
    ok = np.broadcast_to(nonempty(base)[:, None], (k_all, t)).copy()
    far = np.zeros((k_all, t), dtype=np.bool_)
    if cfg.remote is not None:
        rc = cfg.remote
        far = rng.random((k_all, t)) < rc.p_far
        s = np.where(far, rng.uniform(rc.scale[0], rc.scale[1], (k_all, t)), 1.0)
        cx, cy = cx * s, cy * s
        ok &= ~far | (np.hypot(cx, cy) <= rc.max_range)
    rng_xy = np.hypot(cx, cy)
    ok &= (np.hypot(rng_xy, cz) if cfg.range_3d else rng_xy) >= cfg.min_range
    yaw = np.angle(np.exp(1j * (base[:, None, 6] + dyaw)))

    cand3 = np.empty((k_all, t, 7), dtype=np.float64)
    cand3[..., 0], cand3[..., 1], cand3[..., 2] = cx, cy, cz
    cand3[..., 3:6] = np.where(ok[..., None], base[:, None, 3:6], 1.0)  # dims > 0 for the kernel
    cand3[..., 6] = yaw
    cand = cand3.reshape(-1, 7)
    ok_flat = ok.reshape(-1)

    obstacles = [scene]
    if cfg.check_seeker and seeker_boxes is not None:
        obstacles.append(seeker)
    if cfg.include_ego:
        obstacles.append(EGO_BOX[None, :])
    obst = np.concatenate(obstacles, axis=0)
    obst = obst[nonempty(obst)]  # empty boxes cannot be hit (and the IoU kernel rejects them)

    # One IoU call of every still-valid try against the scene, one among the tries.
    live = np.flatnonzero(ok_flat)
    if live.size and obst.shape[0]:
        live = live[~_collides(iou_bev_matrix(cand[live], obst), cfg).any(axis=1)]
    hit = _collides(iou_bev_matrix(cand[live], cand[live]), cfg)
    hit |= hit.T  # symmetric, whatever the kernel's rounding
    owner = live // t
    bounds = np.searchsorted(owner, np.arange(k_all + 1))
    accepted: list[int] = []  # positions in `live`
    chosen: list[int] = []  # object indices
    for k in range(k_all):
        lo, hi = int(bounds[k]), int(bounds[k + 1])
        if lo == hi:
            continue
        free = ~hit[lo:hi][:, accepted].any(axis=1) if accepted else np.ones(hi - lo, np.bool_)
        j = np.flatnonzero(free)
        if j.size:
            accepted.append(lo + int(j[0]))
            chosen.append(k)
    flat = live[np.array(accepted, dtype=np.int64)]
    boxes = cand[flat].copy()
    boxes[:, 3:6] = base[chosen, 3:6] if chosen else np.zeros((0, 3))
    kk = len(chosen)

    n = pts.shape[0]
    removed = np.zeros(0, dtype=np.int64)
    if cfg.z_mode == "keep":
        boxes[:, 2] = base[chosen, 2]
    need_query = kk > 0 and n > 0 and (cfg.z_mode == "ground" or cfg.remove_points)
    if cfg.z_mode == "ground":
        # Fallback: the object's original bottom height.
        boxes[:, 2] = base[chosen, 2]
    if need_query:
        margin = cfg.ground_margin if cfg.z_mode == "ground" else 0.0
        # Coarse spatial hash first (one cheap numpy pass), so the exact
        # kernels only see the few thousand points near the pasted boxes.
        near = _near_points(pts, boxes, margin)
        sub_pts = pts[near]
        if cfg.z_mode == "ground":
            tall = boxes.copy()
            tall[:, 2] = 0.0
            tall[:, 5] = _TALL  # any height: ground points are below the box
            offs, ind = _core.points_in_boxes_indices(sub_pts, tall, margin)
            ground = _grouped_percentile(
                sub_pts[ind, 2].astype(np.float64), offs, cfg.ground_percentile
            )
            enough = np.diff(offs) >= max(cfg.ground_min_points, 1)
            boxes[enough, 2] = ground[enough] + boxes[enough, 5] / 2.0
        if cfg.remove_points and near.size:
            _, inside = _core.points_in_boxes_indices(sub_pts, boxes, 0.0)
            removed = np.unique(near[inside]).astype(np.int64)

    # Box frame -> new place, all pasted objects in one vectorised pass.
    loc = [local[k] for k in chosen]
    counts = np.array([p.shape[0] for p in loc], dtype=np.int64)
    if kk:
        lp = np.concatenate(loc, axis=0).astype(np.float64)
    else:
        lp = np.zeros((0, d))
    c_rep = np.repeat(np.cos(boxes[:, 6]), counts)
    s_rep = np.repeat(np.sin(boxes[:, 6]), counts)
    world = lp.copy()
    world[:, 0] = c_rep * lp[:, 0] - s_rep * lp[:, 1] + np.repeat(boxes[:, 0], counts)
    world[:, 1] = s_rep * lp[:, 0] + c_rep * lp[:, 1] + np.repeat(boxes[:, 1], counts)
    world[:, 2] = lp[:, 2] + np.repeat(boxes[:, 2], counts)
    far_acc = far.reshape(-1)[flat]
    if cfg.remote is not None and far_acc.any():
        grp = np.repeat(np.arange(kk), counts)
        is_far = far_acc[grp]
        sel = np.flatnonzero(is_far)
        kept_far = sel[thin_for_range(world[sel], grp[sel], rng, cfg.remote)]
        keep = np.concatenate([np.flatnonzero(~is_far), kept_far])
        keep.sort()
        world = world[keep]
        counts = np.bincount(grp[keep], minlength=kk).astype(np.int64)

    if removed.size:
        mask = np.ones(n, dtype=np.bool_)
        mask[removed] = False
        scene = _compress_rows(pts, mask)
    else:
        scene = pts
    out = np.concatenate([scene.astype(out_dtype, copy=False), world.astype(out_dtype)], axis=0)
    offsets = np.zeros(kk + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    chosen_objs = tuple(objs[k] for k in chosen)
    return PasteResult(
        points=out,
        boxes=boxes,
        labels=np.array([o.label for o in chosen_objs], dtype=np.int64),
        scores=np.array([o.score for o in chosen_objs], dtype=np.float64),
        objects=chosen_objs,
        removed=removed,
        offsets=offsets,
        tries=(flat % t).astype(np.int64),
        far=far_acc.astype(np.bool_),
        attempted=k_all,
    )


def propagate(
    points: ArrayLike,
    scene_boxes: ArrayLike,
    bank: MemoryBank | Mapping[int, Sequence[BankObject]],
    rng: np.random.Generator,
    config: PropagatorConfig | None = None,
    *,
    seeker_boxes: ArrayLike | None = None,
    classes: Sequence[int] | None = None,
    class_counts: Mapping[int, int] | None = None,
    class_limit: float | None = None,
) -> PasteResult:
    """The Remote Propagator for one training frame: choose, thin, place, paste.

    Args:
        points: (N, 3+C) scene points (m).
        scene_boxes: (M, 7) GT and detector boxes of the frame (collision set).
        bank: a `MemoryBank` or {label: objects}.
        rng: all the randomness.
        config: default `PropagatorConfig.fixed()`.
        seeker_boxes: (Ms, 7) seeker boxes (collision set unless reference).
        classes: classes to draw from; default: the bank's configured classes,
            else its non-empty ones.
        class_counts, class_limit: see `choose_objects`.
    """
    cfg = config if config is not None else PropagatorConfig()
    if isinstance(bank, MemoryBank):
        queues: Mapping[int, Sequence[BankObject]] = bank.queues()
        if classes is None and bank.config.classes is not None:
            classes = sorted(bank.config.classes)
    else:
        queues = bank
    objs = choose_objects(
        queues,
        cfg.paste.n_paste,
        rng,
        classes=classes,
        skip_empty=cfg.paste.skip_empty_classes,
        class_counts=class_counts,
        class_limit=class_limit,
    )
    return paste_objects(
        points, scene_boxes, objs, rng, cfg.paste, cfg.drop, seeker_boxes=seeker_boxes
    )

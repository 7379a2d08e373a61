"""Greedy Box Seeker + Greedy Box Oracle: 2D boxes and LiDAR in, 3D boxes out.

`seek` lifts every 2D box into its camera frustum, enumerates anchor boxes over
depth, heading and scale and keeps, per 2D box, the one with the best oracle
score ``density_weight * n / max n + iou_weight * IoU`` (the search itself is
`fnp._core.seek`, in Rust; see rust/seek/). This module adds the class
anchors, the 2D pre-filters (score threshold, per-camera class-aware NMS), an
optional cross-camera BEV NMS and the result container. The search's knobs
are defined once, in the Rust core (`fnp._core.SeekParams`): `SeekerConfig`
takes its defaults from there and hands them over 1:1 (`SeekerConfig.params`),
and the core checks their ranges.

Two presets (``docs/reference.md`` sections 1, 2 and 8):

* `SeekerConfig.reference()` reproduces the authors' nuScenes configuration,
  quirks included: 6 depths x 10 headings over [0, pi] *inclusive* (0 and pi
  are the same box) x one scale 0.957, depth window from the 0 % and 25 %
  depth quantiles clamped to [2, 50] m, range gate 50 m, IoU gate 0.3,
  alpha = 1, inside margin 1e-5 (their GPU op), 2D NMS 0.4, 2D score >= 0.45,
  the clamped projection and the mid-frustum height.
* `SeekerConfig.fixed()` (the default) repairs what docs/reference.md section 8 lists: 12
  headings over [0, pi) without the duplicate, the paper's 4 scales over
  [0.957, 1.2], near-plane clipping in the projection, and a ground-aware
  height (box bottom on the local ground instead of mid-frustum, road returns
  left out of the depth window and the density). It also widens the search
  in depth: the window runs from the 0 % to the 50 % depth quantile with 20
  steps, since an occluder in front of the object pulls the 25 % quantile
  short of it and the projected-IoU term already pins the depth (the
  projected size scales with 1 / depth); and the range gate is 70 m instead
  of 50 m (KITTI labels objects to 80 m). Its best candidates are re-ranked
  against free space (``free_space_weight``): returns whose ray crosses a
  candidate's core and ends behind it count against it, which moves cars
  that the grid placed short of them, on what lies in front (pedestrians and
  cyclists have no core and keep their boxes). Those coreless shapes are
  re-centred on their returns instead (``recenter``): across the ray to their
  mean, along it a little behind their median (docs/seeker-fidelity.md).
  An L-shape fit of the chosen box
  to its object points (``refine=True``) is available but off: it did not
  help on the real frames (docs/results.md), which measures each difference.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fnp import _core
from fnp.boxset import BoxSet, Source
from fnp.calib import Calib
from fnp.classes import (
    KITTI_ANCHORS,
    KITTI_ANCHORS_AUTHORS,
    KITTI_SPREADS,
    NUSCENES_ANCHORS,
    NUSCENES_SPREADS,
)

__all__ = [
    "KITTI_ANCHORS",
    "KITTI_ANCHORS_AUTHORS",
    "NUSCENES_ANCHORS",
    "REASONS",
    "REASON_NMS",
    "REASON_SCORE",
    "SeekJob",
    "SeekResult",
    "SeekerConfig",
    "check_inputs",
    "cross_camera_nms",
    "authors_anchors",
    "default_anchors",
    "default_spreads",
    "prefilter_2d",
    "seek",
    "seek_frames",
    "with_gt2d",
]

#: Why a 2D box got no 3D box (`SeekResult.reason`), by reason code; "ok" for
#: valid boxes. The codes are the Rust core's (`seek::Reason`).
REASONS: tuple[str, ...] = _core.REASONS
#: The codes that the 2D filters here give: NMS (2D or cross-camera) and score.
REASON_NMS = REASONS.index("removed by NMS")
REASON_SCORE = REASONS.index("score")

#: The core's defaults of the search's knobs (the `fixed` preset).
_DEFAULTS = _core.SeekParams()


def default_anchors() -> dict[str, tuple[float, float, float]]:
    """The anchor table of `SeekerConfig` (the `fixed` preset): nuScenes' classes, then KITTI's."""
    return {**NUSCENES_ANCHORS, **KITTI_ANCHORS}


def authors_anchors() -> dict[str, tuple[float, float, float]]:
    """The authors' anchor table (the `reference` preset): nuScenes' classes, then their KITTI port's."""
    return {**NUSCENES_ANCHORS, **KITTI_ANCHORS_AUTHORS}


def default_spreads() -> dict[str, tuple[float, float, float]]:
    """The size spreads of `SeekerConfig` (one sd of l, w, h per class): nuScenes', then KITTI's."""
    return {**NUSCENES_SPREADS, **KITTI_SPREADS}


def _is_number(v: object) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool | np.bool_)


@dataclass(frozen=True)
class SeekerConfig:
    """Every knob of the seeker. Use `dataclasses.replace` to change one.

    Attributes:
        depth_steps: candidate positions from the near to the far frustum face.
        scales: anchor scale factors (applied to l, w, h alike).
        headings: candidate headings, radians, absolute in the LiDAR frame.
        depth_quantiles: (lo, hi) quantiles of the frustum points' camera depth
            that bound the depth window.
        depth_range: (min, max) clamp of that window, metres.
        max_range: candidates whose front point is this far from the LiDAR or
            farther are dropped, metres.
        min_iou: candidates whose projected box has IoU <= this with the 2D box
            are dropped.
        density_weight: weight of the normalised point count in the score.
        iou_weight: alpha_IoU, weight of the projected IoU in the score.
        clamp_to_points: clamp the frustum corners, axis by axis in the LiDAR
            frame, to the bounding box of the frustum points (authors'
            ``clamp_bottom``).
        inside_margin: x/y margin of the point-in-box test, metres.
        front_temperature: softmin temperature (m) of the front-corner placement.
        nms_2d: per-camera class-aware 2D NMS IoU on the input boxes, None = off.
        min_score: 2D score threshold; boxes given without scores count as 1.
        cross_camera_nms: class-aware BEV NMS IoU between boxes found from
            different cameras (the same object seen twice), None = off.
        projection: "clamp" (the authors') or "clip" (clip at the near plane).
        near_plane: near-plane depth of the "clip" projection, metres.
        height_mode: "frustum" (the authors') or "ground": the box bottom on
            the local ground, and the frustum points less than
            ``ground_clearance`` (m) above it (road returns) left out of the
            depth window and the density.
        ground_clearance: see ``height_mode``, metres.
        ground_plane: in ground mode, the local ground is at most 0.3 m above
            a plane fitted to the whole sweep's lowest returns: under sparse
            beams a far object's window may hold none of the road, and its
            own returns would read as the ground (rust/seek/ground.rs).
        refine: fit the chosen box to its object points (L-shape heading,
            sensor-facing sides on the points, height from the points); see
            ``refine`` in rust/seek/refine.rs.
        free_space_weight: > 0 re-ranks the grid's 64 best candidates with a
            free-space penalty: frustum returns whose ray crosses a candidate's
            core and ends behind it count against it (weight per ray against
            one inside point); the grid's choice is replaced only by a
            candidate crossed by fewer rays. 0 = off. See rust/seek/freespace.rs
            and docs/seeker-fidelity.md.
        free_space_core: the core is the box shrunk per side by at least this
            (m; and by a quarter of the side): with 0.4, pedestrians and
            cyclists have no core and are never penalised.
        free_space_quantile: with the penalty on, shapes that have a core are
            searched to this depth quantile instead of ``depth_quantiles[1]``
            (at the same step density): a candidate behind the object's front
            is crossed by the rays that hit the front, so the deeper window
            is safe for them, not for coreless shapes.
        recenter: move the chosen box of a shape without a free-space core
            (pedestrians, cyclists, barriers, cones) onto its returns: across
            the ray to their mean, along it 0.07 m beyond their median range;
            kept only if its projection still passes ``min_iou``. See
            rust/seek/recenter.rs.
        fit: fit the chosen box's centre, heading and footprint to its returns
            within the class size prior (``anchors`` and ``spreads``): vehicles
            by the L-shape of their returns and the extent of each side,
            pedestrians and cones a square footprint of the grid box's area
            (their heading cannot be seen), cyclists and barriers the returns'
            principal axis; then the box's bottom and height from the 2D box's
            edges (``ground_sigma``). See rust/seek/fit.rs and docs/seeker-fidelity.md.
        density_pseudo_count: the density term's weight is scaled by
            ``max n / (max n + density_pseudo_count)``: where the best candidate
            of a frustum holds a handful of returns (far objects under sparse
            beams, often an occluder's), the count says little and the projected
            IoU decides more. 0 = off (the authors'). See rust/seek/oracle.rs.
        height_weight: weight of the oracle's height term, the pinhole's depth
            cue: ``exp(-0.5 (ln r / sigma)^2)`` with ``r`` the height of the
            candidate's projection over the 2D box's and ``sigma`` the class's
            relative height spread (``spreads``) and ``height_noise`` in
            quadrature. Needs ``projection="clip"``; a class without a height
            spread has no term. 0 = off (the authors'). See rust/seek/oracle.rs.
        height_noise: relative noise of a 2D box's height (its edges), in the
            height term and in ``ground_sigma``'s weighting.
        ground_sigma: one standard deviation (m) of the local ground height
            under an object. With ``fit``, the fitted box's bottom is the
            inverse-variance mean of its ground and of the height at which its
            projection's bottom edge meets the 2D box's (the edge's sd is
            ``height_noise / sqrt(2)`` of the 2D box's pixel height, in metres at
            the box), then its height the one at which the top edges meet,
            weighed the same way against the class's height prior (``anchors``,
            ``spreads``) and kept within its mean +- 2 spreads. An edge on the
            image border is not used. Detector boxes drawn looser than the object
            want a larger ``height_noise``. 0 = off, the ground and the grid's
            height stand (the authors'). See rust/seek/elevation.rs.
        exclusive_returns: a LiDAR return belongs to one object: a found box
            most of whose returns lie inside a box of the same camera with a
            higher ``quality`` (a car behind a car, a row of parked trailers)
            is searched again without the returns inside those boxes, once.
            See rust/seek/exclusive.rs.
        two_views: an object in two cameras' views gets one box: 2D boxes of
            one class in two cameras, one of them cut by its image's border,
            that share the object's returns (returns that project inside both)
            are paired, most shared first, and both take the one of their two
            boxes whose projections explain both 2D boxes best, where it passes
            the other's projected-IoU gate and frustum. See rust/seek/views.rs.
        pinhole_window: the candidates' depth window reaches on to the nearest
            depth the 2D box's height allows, ``f_y * h_lo / (y2 - y1)`` with
            ``h_lo`` the class's shortest plausible height (its anchor's less two
            ``spreads``), where that is beyond the window's far quantile: the grid
            goes on past its far end at its own step (at most 5 steps more), on
            the ray through the 2D box's centre. A far object behind an occluder,
            or with only a couple of returns, has most of its frustum's returns in
            front of it, and the window the quantiles give can end before any
            depth the object can stand at. A 2D box cut by the image's top or
            bottom border gives no depth. See ``DepthWindow`` in
            rust/seek/search.rs.
        grow_cluster: with ``fit``, a vehicle's returns are the connected
            cluster (links of 0.5 m) near its grid box, and where that cluster
            goes on beyond the footprint searched (the grid box grown by 1 m),
            also its whole connected component within a plausible length of the
            box, if the component is no larger than a plausible object of the
            class (``anchors`` within two ``spreads``, along and across its
            L-shape heading): a trailer or bus longer than its grid box, or one
            the grid box lies across. Both clusters' fits compete (by projected
            IoU + the share of the component's returns they hold); the
            component's extent bounds the sides from below only (a far side's
            returns thin out and break its links). A car beside a wall or a
            hedge is one component with it, too large for a car, and keeps the
            near cluster. See ``grown_cluster`` in rust/seek/fit.rs.
        anchors: class name -> (l, w, h) metres; the class order is the order
            of this mapping (label indices refer to it).
        spreads: class name -> one standard deviation of (l, w, h), metres: the
            size prior of ``fit`` (plausible sides are the anchor within two
            spreads); a class without one keeps its anchor's size.

    The search's knobs (all but ``nms_2d``, ``min_score``,
    ``cross_camera_nms``, ``anchors`` and ``spreads``, which are this module's 2D filters
    and class table) default to the Rust core's `fnp._core.SeekParams()`, and
    the core checks their ranges when the config is made.
    """

    depth_steps: int = _DEFAULTS.depth_steps
    scales: tuple[float, ...] = tuple(_DEFAULTS.scales)
    headings: tuple[float, ...] = tuple(_DEFAULTS.headings)
    depth_quantiles: tuple[float, float] = _DEFAULTS.depth_quantiles
    depth_range: tuple[float, float] = _DEFAULTS.depth_range
    max_range: float = _DEFAULTS.max_range
    min_iou: float = _DEFAULTS.min_iou
    density_weight: float = _DEFAULTS.density_weight
    iou_weight: float = _DEFAULTS.iou_weight
    clamp_to_points: bool = _DEFAULTS.clamp_to_points
    inside_margin: float = _DEFAULTS.inside_margin
    front_temperature: float = _DEFAULTS.front_temperature
    nms_2d: float | None = 0.4
    min_score: float = 0.45
    cross_camera_nms: float | None = None
    projection: Literal["clamp", "clip"] = _DEFAULTS.projection  # type: ignore[assignment]
    near_plane: float = _DEFAULTS.near_plane
    height_mode: Literal["frustum", "ground"] = _DEFAULTS.height_mode  # type: ignore[assignment]
    ground_clearance: float = _DEFAULTS.ground_clearance
    ground_plane: bool = _DEFAULTS.ground_plane
    refine: bool = _DEFAULTS.refine
    free_space_weight: float = _DEFAULTS.free_space_weight
    free_space_core: float = _DEFAULTS.free_space_core
    free_space_quantile: float = _DEFAULTS.free_space_quantile
    recenter: bool = _DEFAULTS.recenter
    fit: bool = _DEFAULTS.fit
    density_pseudo_count: float = _DEFAULTS.density_pseudo_count
    height_weight: float = _DEFAULTS.height_weight
    height_noise: float = _DEFAULTS.height_noise
    ground_sigma: float = _DEFAULTS.ground_sigma
    exclusive_returns: bool = _DEFAULTS.exclusive_returns
    two_views: bool = _DEFAULTS.two_views
    pinhole_window: bool = _DEFAULTS.pinhole_window
    grow_cluster: bool = _DEFAULTS.grow_cluster
    anchors: dict[str, tuple[float, float, float]] = field(default_factory=default_anchors)
    spreads: dict[str, tuple[float, float, float]] = field(default_factory=default_spreads)

    def __post_init__(self) -> None:
        # lists are accepted for convenience and stored as tuples (hashable, frozen)
        object.__setattr__(self, "scales", tuple(float(s) for s in self.scales))
        object.__setattr__(self, "headings", tuple(float(h) for h in self.headings))
        self.params()  # the core's range checks of the search's knobs
        for name in ("nms_2d", "cross_camera_nms"):
            v = getattr(self, name)
            if v is not None and not (_is_number(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name}: expected None or an IoU in [0, 1], got {v!r}")
        # NaN would switch the threshold off (every comparison with it is False)
        if not (_is_number(self.min_score) and not math.isnan(self.min_score)):
            raise ValueError(f"min_score: expected a number (not NaN), got {self.min_score!r}")
        if not self.anchors:
            raise ValueError("anchors: expected at least one class, got none")
        for name, size in self.anchors.items():
            if len(size) != 3 or not all(_is_number(s) and math.isfinite(s) and s > 0 for s in size):
                raise ValueError(f"anchors[{name!r}]: expected (l, w, h) > 0 in metres, got {size}")
            if max(size) > _core.MAX_ANCHOR_SIZE:
                raise ValueError(
                    f"anchors[{name!r}]: expected sizes of at most {_core.MAX_ANCHOR_SIZE:g} m, got {size}"
                )

        for name, sd in self.spreads.items():
            if len(sd) != 3 or not all(_is_number(v) and math.isfinite(v) and v >= 0 for v in sd):
                raise ValueError(f"spreads[{name!r}]: expected (l, w, h) >= 0 in metres, got {sd}")

    def params(self) -> _core.SeekParams:
        """The search's knobs as the core takes them (field for field, same names)."""
        return _core.SeekParams(**{name: getattr(self, name) for name in _core.SeekParams.FIELDS})

    @classmethod
    def reference(cls) -> SeekerConfig:
        """The authors' nuScenes seeker configuration, exactly (docs/reference.md sections 0-2)."""
        return cls(
            depth_steps=6,
            scales=(0.957,),
            headings=tuple(np.linspace(0.0, math.pi, 10).tolist()),
            depth_quantiles=(0.0, 0.25),
            depth_range=(2.0, 50.0),
            max_range=50.0,
            inside_margin=1e-5,
            nms_2d=0.4,
            min_score=0.45,
            projection="clamp",
            height_mode="frustum",
            ground_plane=False,
            refine=False,
            free_space_weight=0.0,
            recenter=False,
            fit=False,
            density_pseudo_count=0.0,
            height_weight=0.0,
            ground_sigma=0.0,
            exclusive_returns=False,
            two_views=False,
            pinhole_window=False,
            grow_cluster=False,
            anchors=authors_anchors(),
        )

    @classmethod
    def fixed(cls) -> SeekerConfig:
        """The repaired seeker (the default); see the module docstring."""
        return cls()

    @property
    def classes(self) -> list[str]:
        return list(self.anchors)


@dataclass
class SeekResult:
    """The seeker's answer, one row per input 2D box, in input order.

    Attributes:
        boxes: (K, 7) float32 LiDAR boxes; zeros where not valid.
        valid: (K,) bool.
        score: (K,) oracle score of the chosen candidate (the grid's; the box
            of a thin shape is then re-centred on its returns, ``recenter``,
            and score, density, iou and n_inside stay the candidate's).
        density: (K,) its normalised point count n / max n.
        iou: (K,) IoU of its projection with the 2D box.
        n_points: (K,) int64 frustum points.
        n_inside: (K,) int64 frustum points inside the chosen box.
        labels: (K,) class names.
        scores2d: (K,) the 2D detector's scores (1 where none were given).
        cameras: (K,) int64 camera index of each box.
        reason: (K,) why a box is not valid (one of `REASONS`), "ok" otherwise.
        boxes2d: (K, 4) the input 2D boxes.
        quality: (K,) float32 in [0, 1], how far the final box (after the fitting
            stage) can be trusted: the IoU of its projection with the 2D box times
            ``n / (n + 1)``, n the object returns inside it (0 returns: 0;
            rust/seek/search.rs). On the shared real data it ranks the boxes by
            their true 3D IoU better than ``score`` does for every class but KITTI
            pedestrians (docs/seeker-fidelity.md). 0 where not valid. Methods
            without one (the baselines) fill it with ``iou``.
    """

    boxes: NDArray[np.float32]
    valid: NDArray[np.bool_]
    score: NDArray[np.float32]
    density: NDArray[np.float32]
    iou: NDArray[np.float32]
    n_points: NDArray[np.int64]
    n_inside: NDArray[np.int64]
    labels: list[str]
    scores2d: NDArray[np.float32]
    cameras: NDArray[np.int64]
    reason: list[str]
    boxes2d: NDArray[np.float32]
    quality: NDArray[np.float32] | None = None

    def __post_init__(self) -> None:
        if self.quality is None:
            self.quality = np.where(self.valid, self.iou, 0).astype(np.float32)

    @property
    def ranking(self) -> NDArray[np.float64]:
        """(K,) float64 the ranking score of the boxes, ``scores2d x quality`` in [0, 1]:
        the 2D score says "is it that class", the quality "is the 3D box right". The
        score column of ``fnp seek``'s result files and of its exports."""
        q = np.zeros(len(self.valid)) if self.quality is None else self.quality
        return self.scores2d.astype(np.float64) * np.asarray(q, np.float64)

    def __len__(self) -> int:
        return len(self.valid)

    def boxset(self, classes: Sequence[str] | None = None, *, scores: Literal["2d", "ranking"] = "2d",
               camera_names: Sequence[str] | None = None) -> BoxSet:
        """The valid rows as a `fnp.boxset.BoxSet` (source `Source.SEEKER`), in input order:
        boxes and 2D boxes as float64 (of the float32 ones here, values unchanged).

        Args:
            classes: the class tuple of the ids (every valid row's label must be in it);
                default the valid labels in order of first appearance.
            scores: ``"2d"`` the 2D detector's scores (``scores2d``), ``"ranking"`` the
                ranking score (`ranking`).
            camera_names: the name of each camera index (the rig's, in the order the
                cameras were given to `seek`), to fill ``cameras``; None leaves it None.
        """
        if scores not in ("2d", "ranking"):
            raise ValueError(f"scores: expected '2d' or 'ranking', got {scores!r}")
        v = np.flatnonzero(self.valid)
        sc = self.scores2d[v].astype(np.float64) if scores == "2d" else self.ranking[v]
        cams = None
        if camera_names is not None:
            names = list(camera_names)
            bad = [int(c) for c in self.cameras[v] if not 0 <= int(c) < len(names)]
            if bad:
                raise ValueError(f"camera_names: camera index {bad[0]} out of range for {len(names)} names")
            cams = [names[int(c)] for c in self.cameras[v]]
        return BoxSet.from_names(self.boxes[v].astype(np.float64).reshape(-1, 7), [self.labels[i] for i in v],
                                 sc, classes=classes, source=Source.SEEKER,
                                 boxes2d=self.boxes2d[v].astype(np.float64).reshape(-1, 4), cameras=cams)

    def to_dict(self) -> dict[str, NDArray[Any]]:
        """All fields as numpy arrays (labels and reasons as unicode arrays)."""
        out: dict[str, NDArray[Any]] = {}
        for k, v in self.__dict__.items():
            out[k] = np.asarray(v) if not isinstance(v, list) else np.array(v, dtype=np.str_)
        return out


class ClassTable(Protocol):
    """What `_labels` reads of a config: its class names and their anchors
    (`SeekerConfig`, `fnp.baselines.FGRConfig`)."""

    @property
    def classes(self) -> list[str]: ...
    @property
    def anchors(self) -> Mapping[str, tuple[float, float, float]]: ...


def _labels(labels: Sequence[str | int] | NDArray[Any] | None, k: int, cfg: ClassTable) -> list[str]:
    classes = cfg.classes
    if labels is None:
        if len(classes) == 1 or k == 0:
            return classes[:1] * k
        raise ValueError(
            "labels: expected one class name (or index) per 2D box to choose its anchor, got None; "
            f"known classes: {classes}"
        )
    labels = list(labels)
    if len(labels) != k:
        raise ValueError(f"labels: expected {k} labels (one per 2D box), got {len(labels)}")
    out = []
    for lab in labels:
        if isinstance(lab, bool | np.bool_):
            raise ValueError(f"labels: expected class names or integer indices, got {bool(lab)} (a bool)")
        if isinstance(lab, int | np.integer):
            if not 0 <= int(lab) < len(classes):
                raise ValueError(f"labels: index {lab} out of range for {len(classes)} classes {classes}")
            out.append(classes[int(lab)])
        elif str(lab) in cfg.anchors:
            out.append(str(lab))
        else:
            raise ValueError(f"labels: unknown class {lab!r}; known classes: {classes}")
    return out


def _vector(name: str, value: ArrayLike | None, k: int, default: float, dtype: type) -> NDArray[Any]:
    if value is None:
        return np.full(k, default, dtype=dtype)
    a = np.asarray(value)
    if a.shape != (k,):
        raise ValueError(f"{name}: expected shape ({k},), got {a.shape}")
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{name}: expected numbers, got dtype {a.dtype}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite values, got {a[~np.isfinite(a)][:3].tolist()}")
    if np.issubdtype(dtype, np.integer) and a.dtype.kind == "f" and (a != np.round(a)).any():
        # an index of 1.7 must not quietly become 1
        raise ValueError(f"{name}: expected integer indices, got {a[a != np.round(a)][:3].tolist()}")
    if dtype is np.float32:
        big = np.abs(a) > np.finfo(np.float32).max
        if big.any():
            # finite as given, inf once converted: say which, not the conversion's inf
            raise ValueError(
                f"{name}: expected values within float32's range (|x| <= 3.4e38), got {a[big][:3].tolist()}"
            )
    return a.astype(dtype)


def prefilter_2d(
    boxes2d: NDArray[np.float32],
    scores: NDArray[np.float32],
    cameras: NDArray[np.int64],
    class_ids: Sequence[int],
    min_score: float,
    nms_iou: float | None,
) -> NDArray[np.uint8]:
    """The 2D detector's filters: (K,) reason codes, 0 = keep, `REASON_SCORE` =
    below ``min_score``, `REASON_NMS` = removed by per-camera class-aware NMS at
    ``nms_iou`` (None = no NMS). The threshold and the NMS commute for greedy NMS, so
    their order (the authors apply the threshold after NMS) does not matter."""
    k = len(boxes2d)
    reason = np.zeros(k, np.uint8)
    reason[scores < min_score] = REASON_SCORE
    alive = np.nonzero(reason == 0)[0]
    if nms_iou is None or len(alive) == 0:
        return reason
    # one NMS per (camera, class) group. (torchvision's batched_nms trick, moving each
    # group to its own region of the plane, needs coordinates that stay exact in the
    # kernel's float32 once offset: a box reaching 1e11 px collapsed to no area.)
    n_cls = max(class_ids) + 1 if len(class_ids) else 1
    group = cameras.astype(np.int64)[alive] * n_cls + np.asarray(class_ids, np.int64)[alive]
    removed = np.zeros(len(alive), bool)
    for g in np.unique(group):
        members = np.nonzero(group == g)[0]
        kept = _core.nms_2d(boxes2d[alive[members]], scores[alive[members]], nms_iou)
        gone = np.ones(len(members), bool)
        gone[kept] = False
        removed[members[gone]] = True
    reason[alive[removed]] = REASON_NMS
    return reason


def check_inputs(
    boxes2d: ArrayLike,
    calib: Calib | Sequence[Calib],
    scores: ArrayLike | None,
    cameras: ArrayLike | None,
) -> tuple[list[Calib], NDArray[np.float32], NDArray[np.float32], NDArray[np.int64]]:
    """The checks every 2D-box lifter shares (`seek`, `fnp.baselines.cluster_seek`):
    returns the rig, boxes2d (K, 4) float32, scores (K,) (1 where None) and
    camera indices (K,) (0 where None, which a single camera allows)."""
    if isinstance(calib, Calib):
        rig = [calib]
    else:
        try:
            rig = list(calib)
        except TypeError:
            rig = []
    if not rig or not all(isinstance(c, Calib) for c in rig):
        raise ValueError(
            "calib: expected an fnp.Calib or a non-empty list of them, "
            f"got {type(calib).__name__} {calib!r:.80}"
        )
    raw = np.asarray(boxes2d)
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"boxes2d: expected real numbers, got dtype {raw.dtype}")
    b2 = raw.astype(np.float32)
    if b2.ndim != 2 or b2.shape[1] != 4:
        raise ValueError(f"boxes2d: expected shape (K, 4), got {b2.shape}")
    # checked here, on the caller's coordinates: the 2D NMS moves the boxes
    bad = ~np.isfinite(b2).all(axis=1) | (b2[:, 2] <= b2[:, 0]) | (b2[:, 3] <= b2[:, 1])
    if bad.any():
        i = int(np.argmax(bad))
        got = ", ".join(f"{v:g}" for v in b2[i].tolist())
        want = "finite values" if not np.isfinite(b2[i]).all() else "x2 > x1 and y2 > y1"
        raise ValueError(f"boxes2d: expected {want}, got [{got}] in row {i}")
    k = len(b2)
    s2d = _vector("scores", scores, k, 1.0, np.float32)
    if cameras is None and len(rig) > 1:
        raise ValueError(f"cameras: expected ({k},) camera indices for a rig of {len(rig)} cameras, got None")
    cams = _vector("cameras", cameras, k, 0, np.int64)
    if k and (cams.min() < 0 or cams.max() >= len(rig)):
        raise ValueError(f"cameras: expected indices in [0, {len(rig)}), got {sorted(set(cams.tolist()))}")
    return rig, b2, s2d, cams


def seek(
    points: ArrayLike,
    boxes2d: ArrayLike,
    calib: Calib | Sequence[Calib],
    labels: Sequence[str | int] | NDArray[Any] | None = None,
    scores: ArrayLike | None = None,
    cameras: ArrayLike | None = None,
    config: SeekerConfig | None = None,
) -> SeekResult:
    """Find one 3D box per 2D box.

    Args:
        points: (N, 3+C) LiDAR points, metres.
        boxes2d: (K, 4) ``[x1, y1, x2, y2]`` pixels; or one frame's detections, an
            `fnp.detections.ImageDetections` or ``{camera: ImageDetections}`` (e.g.
            ``DetectionSet.for_frame(frame)``), which carry labels, scores and cameras.
        calib: one `Calib`, or a list of them (a multi-camera rig; matched to the
            detections' cameras by ``Calib.name``), or with detections ``{camera: Calib}``.
        labels: (K,) class names, or indices into ``config.classes``.
        scores: (K,) 2D detector scores; None counts as 1.
        cameras: (K,) index into ``calib`` of each box's camera (required for
            a rig of more than one camera).
        config: `SeekerConfig`; default `SeekerConfig.fixed()`.

    Returns:
        A `SeekResult` with one row per input box, in input order. A box whose
        frustum is empty, whose candidates all fail a gate, or that the 2D
        filters removed is returned with ``valid = False`` and its reason.
    """
    return SeekJob(points, boxes2d, calib, labels, scores, cameras, config).result()


class SeekJob:
    """One frame's `seek` in steps, so that a caller can overlap it with file I/O.

    ``SeekJob(...)`` takes `seek`'s arguments, checks them and applies the 2D
    filters (bad boxes, labels, scores or calibrations raise here); nothing is
    searched yet. ``start()`` checks the arrays the core reads (the points: a
    ValueError now, not later) and runs the search on the Rust core's thread
    pool, returning at once, while the
    calling thread keeps the GIL (to read the next frame or write the last one;
    ``fnp seek`` prepares frame k+1 and writes frame k-1 during frame k's
    search). ``result()`` waits for it (or, not started, searches here) and gives
    the `SeekResult` that `seek` would, the same object on later calls.

    A started job reads a C-ordered float32 ``points`` array in place: do not
    write to that array until ``result()`` returns (other arrays are copied).
    """

    def __init__(
        self,
        points: ArrayLike,
        boxes2d: ArrayLike,
        calib: Calib | Sequence[Calib],
        labels: Sequence[str | int] | NDArray[Any] | None = None,
        scores: ArrayLike | None = None,
        cameras: ArrayLike | None = None,
        config: SeekerConfig | None = None,
    ) -> None:
        cfg = config if config is not None else SeekerConfig.fixed()
        from fnp.detections import ImageDetections, seek_inputs

        if isinstance(boxes2d, ImageDetections | dict):
            if labels is not None or scores is not None or cameras is not None:
                raise ValueError("labels, scores, cameras: leave them out, the detections carry them")
            d = seek_inputs(boxes2d, calib)
            boxes2d, calib = d["boxes2d"], d["calib"]
            labels, scores, cameras = d["labels"], d["scores"], d["cameras"]
        rig, b2, s2d, cams = check_inputs(boxes2d, calib, scores, cameras)
        k = len(b2)
        names = _labels(labels, k, cfg)
        self.cfg, self.points, self.rig, self.b2, self.s2d, self.cams, self.names = (
            cfg, points, rig, b2, s2d, cams, names)
        self.reason = prefilter_2d(b2, s2d, cams, [cfg.classes.index(n) for n in names], cfg.min_score,
                                   cfg.nms_2d)
        self.run = np.nonzero(self.reason == 0)[0]
        self._job: Any = None
        self._started = False
        self._result: SeekResult | None = None

    def start(self) -> SeekJob:
        """Start the search on the pool (once); returns self."""
        if not self._started:
            self._started = True
            if len(self.run):
                self._job = _core.seek_start(*self._core_args())
            else:
                self._check_points()
        return self

    def result(self) -> SeekResult:
        """The `SeekResult`: waits for a started search (the GIL released), else
        searches here."""
        if self._result is None:
            if self._started:
                out = self._job.wait() if self._job is not None else None
            elif len(self.run):
                out = _core.seek(*self._core_args())
            else:
                self._check_points()
                out = None
            self._result = self._finish(out)
        return self._result

    def _check_points(self) -> None:
        """With no box left to seek, the points are checked all the same (as the core
        checks them in a search): one kernel call on no boxes."""
        _core.points_in_boxes(self.points, np.zeros((0, 7), np.float32))

    def _core_args(self) -> tuple[Any, ...]:
        run, cfg = self.run, self.cfg
        # (K, 6): each box's class anchor, then its size spread (zeros: the anchor stays)
        anchors = np.array(
            [(*cfg.anchors[self.names[i]], *cfg.spreads.get(self.names[i], (0.0, 0.0, 0.0))) for i in run],
            np.float32,
        ).reshape(len(run), 6)
        return (
            self.points,
            self.b2[run],
            self.cams[run],
            anchors,
            np.stack([c.lidar_to_image for c in self.rig]),
            np.array([[c.width, c.height] for c in self.rig], np.float64),
            cfg.params(),
        )

    def _finish(self, res: Any) -> SeekResult:
        """The `SeekResult` from the search's output ``res`` (None: no box was sought):
        the 2D filters' reasons, then the cross-camera NMS."""
        k, run, reason, cfg = len(self.b2), self.run, self.reason, self.cfg
        out: dict[str, NDArray[Any]] = {
            "boxes": np.zeros((k, 7), np.float32),
            "score": np.zeros(k, np.float32),
            "density": np.zeros(k, np.float32),
            "iou": np.zeros(k, np.float32),
            "quality": np.zeros(k, np.float32),
            "n_points": np.zeros(k, np.int64),
            "n_inside": np.zeros(k, np.int64),
        }
        if res is not None:
            for key in out:
                out[key][run] = getattr(res, key)
            reason[run] = res.reason
        if cfg.cross_camera_nms is not None:
            cross_camera_nms(out["boxes"], out["score"], self.cams, self.names, reason, cfg.cross_camera_nms)
        return SeekResult(
            boxes=out["boxes"],
            valid=reason == 0,
            score=out["score"],
            density=out["density"],
            iou=out["iou"],
            n_points=out["n_points"],
            n_inside=out["n_inside"],
            labels=self.names,
            scores2d=self.s2d,
            cameras=self.cams,
            reason=[REASONS[r] for r in reason],
            boxes2d=self.b2,
            quality=out["quality"],
        )


def cross_camera_nms(
    boxes: NDArray[np.float32],
    score: NDArray[np.float32],
    cams: NDArray[np.int64],
    names: list[str],
    reason: NDArray[np.uint8],
    threshold: float,
) -> None:
    """Suppress, in place, a box that overlaps a better-scored box of the same
    class found from another camera (BEV IoU > threshold): its ``reason``
    becomes `REASON_NMS`. ``boxes`` (K, 7), ``score``, ``cams``, ``names``,
    ``reason`` (K,); only rows with reason 0 take part."""
    idx = np.nonzero(reason == 0)[0]
    if len(idx) < 2:
        return
    iou = _core.iou_bev(boxes[idx], boxes[idx])
    order = idx[np.argsort(-score[idx], kind="stable")]
    pos = {int(j): p for p, j in enumerate(idx)}
    kept: list[int] = []
    for i in order:
        dup = any(
            cams[j] != cams[i] and names[j] == names[i] and iou[pos[int(i)], pos[j]] > threshold
            for j in kept
        )
        if dup:
            reason[i] = REASON_NMS
        else:
            kept.append(int(i))


def seek_frames(
    frames: Iterable[dict[str, Any]],
    config: SeekerConfig | None = None,
    workers: int = 2,
) -> list[SeekResult]:
    """`seek` over many frames; each frame is a dict of `seek`'s keyword
    arguments (``points``, ``boxes2d``, ``calib``, optional ``labels``,
    ``scores``, ``cameras``; ``dets`` = one frame's detections may stand for
    ``boxes2d``). Up to ``workers`` frames are sought at once on the Rust
    core's one thread pool (`SeekJob`): the serial steps of one frame (the 2D
    filters, the last boxes of its search) overlap the parallel ones of the
    next. Results come back in input order and equal `seek`'s."""
    from fnp.data.prefetch import overlapped

    cfg = config if config is not None else SeekerConfig.fixed()
    if workers < 1:
        raise ValueError(f"workers: expected >= 1, got {workers}")
    kws = ({("boxes2d" if k == "dets" else k): v for k, v in f.items()} for f in frames)
    out: list[SeekResult] = []
    for _ in overlapped(kws, lambda kw: kw, lambda _, kw: SeekJob(config=cfg, **kw).start(),
                        lambda _, kw, res: out.append(res), inflight=workers):
        pass
    return out


def with_gt2d(config: SeekerConfig) -> SeekerConfig:
    """The paper's GT2D protocol: label 2D boxes are the input, so the 2D
    detector's filters (score threshold, duplicate NMS) are turned off."""
    return replace(config, nms_2d=None, min_score=0.0)

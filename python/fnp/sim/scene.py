"""Synthetic urban scenes: ground, roads, kerbs, buildings, clutter and objects.

Frame: the LiDAR frame of the ego vehicle (x forward, y left, z up, metres,
origin at the sensor). The road is described in *road coordinates* (s, l): s
along the main road direction ``u`` (within a few degrees of +x), l to its left
across it, l = 0 on the road's centre line. World <-> road::

    s = p . u,        l = p . n + l_ego,      n = (-u_y, u_x)

Layout (all sizes drawn from `SceneConfig` ranges):

* ground: a plane ``z = z0 + gx x + gy y`` (z0 = -sensor height, small random
  tilt: the ego stands on the road, so the ground is nearly level in its own
  frame), optionally with a grade change of ``k`` (m/m) at ``s = s_break``;
* main road ``|l| < road_half`` (2-4 lanes), optional cross road
  ``|s - s_cross| < cross_half``; everything else is sidewalk, raised by the
  kerb height; kerbs are the vertical steps between them; dashed lane markings
  are brighter road (intensity only);
* buildings: boxes behind the sidewalks along both roads, buried 1 m so that
  the slope never opens a gap under them; an optional closing building across
  the far end of the main road;
* clutter (background, label -1): street lamps and sign poles (cylinders),
  trees (trunk + canopy ellipsoid whose underside is above every object),
  bushes (blobs of 2-3 ellipsoids);
* objects of the ten nuScenes classes (`CLASSES`), shapes from
  `fnp.sim.shapes`, placed along the roads: vehicles in lanes (heading along
  their lane's direction) or parked at the kerb, two-wheelers at the road edge
  (ridden) or on the sidewalk (parked), pedestrians on sidewalks (some
  crossing), barriers in rows along edges, cones along lane lines. No two GT
  boxes overlap in BEV (`fnp.iou_bev` == 0), nor overlap the ego vehicle,
  buildings, poles, trunks or bushes. Each object stands on the surface under
  its centre, and its GT box is the exact bounding box of its primitives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

import fnp
from fnp.sim.raycast import BOX, CYLINDER, ELLIPSOID, Primitives, rotation_zyx
from fnp.sim.shapes import Prim, build_shape

__all__ = [
    "CLASSES",
    "CLASS_SIZES",
    "KITTI_NAMES",
    "Ground",
    "Scene",
    "SceneConfig",
    "make_scene",
]

F64 = NDArray[np.float64]

CLASSES: tuple[str, ...] = (
    "car", "truck", "construction_vehicle", "bus", "trailer",
    "barrier", "motorcycle", "bicycle", "pedestrian", "traffic_cone",
)

# mean (dx, dy, dz) in metres = OpenPCDet's nuScenes anchors (docs/conventions.md section 5);
# then a log-normal spread: one shared scale (cv_shared) times one per dimension (cv_dims)
CLASS_SIZES: dict[str, tuple[tuple[float, float, float], float, tuple[float, float, float]]] = {
    "car": ((4.63, 1.97, 1.74), 0.07, (0.06, 0.04, 0.07)),
    "truck": ((6.93, 2.51, 2.84), 0.18, (0.15, 0.05, 0.10)),
    "construction_vehicle": ((6.37, 2.85, 3.19), 0.12, (0.15, 0.08, 0.10)),
    "bus": ((10.5, 2.94, 3.47), 0.08, (0.12, 0.03, 0.05)),
    "trailer": ((12.29, 2.90, 3.87), 0.12, (0.20, 0.04, 0.06)),
    "barrier": ((0.50, 2.53, 0.98), 0.05, (0.15, 0.12, 0.06)),
    "motorcycle": ((2.11, 0.77, 1.47), 0.05, (0.06, 0.10, 0.06)),
    "bicycle": ((1.70, 0.60, 1.28), 0.04, (0.06, 0.10, 0.06)),
    "pedestrian": ((0.73, 0.67, 1.77), 0.03, (0.15, 0.10, 0.06)),
    "traffic_cone": ((0.41, 0.41, 1.07), 0.08, (0.08, 0.08, 0.12)),
}

# nuScenes class -> KITTI name (KITTI has no bus/trailer/construction classes:
# they are "Misc", as KITTI labels trams/trailers; static road furniture is DontCare)
KITTI_NAMES: dict[str, str] = {
    "car": "Car",
    "truck": "Truck",
    "construction_vehicle": "Misc",
    "bus": "Misc",
    "trailer": "Misc",
    "barrier": "DontCare",
    "motorcycle": "Misc",
    "bicycle": "Cyclist",
    "pedestrian": "Pedestrian",
    "traffic_cone": "DontCare",
}

_VEHICLES = ("car", "truck", "construction_vehicle", "bus", "trailer")
_MAX_OBJECT_TOP = 4.8  # m above the ground; tree canopies start above this
_CANOPY_BOTTOM = 5.0


@dataclass(frozen=True)
class SceneConfig:
    """All scene parameters (metres, radians, counts). Use the presets
    `SceneConfig.nuscenes()` / `SceneConfig.kitti()` or `dataclasses.replace`.

    Attributes:
        sensor_height: LiDAR height above the road under the ego (m).
        extent: (back, front) road span with buildings and clutter (m along s).
        object_extent: (back, front) span of the objects (m along s).
        class_front: (class, front) per-class overrides of the front of
            ``object_extent`` (m along s): KITTI's pedestrians and cyclists are
            mostly labelled near the car.
        n_lanes: (lo, hi) inclusive range of the main road's lane count.
        lane_width, sidewalk_width, kerb_height: (lo, hi) uniform ranges (m).
        road_yaw_sigma: std of the road direction relative to the ego heading (rad).
        p_cross_road: probability of a cross road; ``cross_at``: (lo, hi) of
            its |s| (m); ``p_cross_behind``: probability it is behind the ego.
        tilt_sigma: std of the ground gradient components (m/m).
        p_slope_break, break_grade_sigma: probability and std of a grade change.
        building_length, building_depth, building_height, building_gap,
        building_setback: (lo, hi) ranges (m); ``p_building_gap``: probability
            of a gap after each building; ``p_end_wall``: a building closes the
            main road beyond the front extent.
        pole_spacing, tree_spacing, bush_spacing: (lo, hi) spacing along each
            kerb (m).
        class_counts: (class, mean count) pairs; counts are Poisson. For
            barrier and traffic_cone the mean is the number of *groups*.
        group_size: (lo, hi) inclusive size of barrier / cone groups.
        size_means: (class, (dx, dy, dz)) overrides of `CLASS_SIZES` means.
        size_cv: (class, (cv_shared, (cv_dx, cv_dy, cv_dz))) overrides of the
            `CLASS_SIZES` log-normal spreads (none in the presets).
        p_rider: (bicycle, motorcycle) probability of a rider (a ridden
            two-wheeler is on the road and taller).
        p_parked: probability that a vehicle is parked at the kerb.
        p_on_cross: probability that a road object is put on the cross road.
        p_ped_crossing: probability that a pedestrian is on the road.
        max_tries: placement attempts per object.
        tilt_mean: mean (x, y) ground gradient in the sensor frame (m/m): a
            mounting pitch of the LiDAR relative to the road shows up as a
            ground that rises (or falls) ahead.
        class_far: (class, probability, front) per-class range tails: with this
            probability an object's front of ``object_extent`` is ``front``
            instead of its ``class_front``.
        stride_fill: pedestrians stride so that their feet span the box length
            (`fnp.sim.shapes`; KITTI's label boxes, see `SceneConfig.kitti`).
        rider_limbs: riders of bicycles have arms to the handlebar grips and
            legs to the pedals.
        p_road_turn, road_turn_sigma: with probability ``p_road_turn`` the
            ego is turning (or on a bend) and the road's direction is off its
            heading by a further ``N(0, road_turn_sigma)`` (rad), on top of
            ``road_yaw_sigma``; the draw is made only when ``p_road_turn`` > 0.
    """

    sensor_height: float = 1.84
    extent: tuple[float, float] = (70.0, 75.0)
    object_extent: tuple[float, float] = (55.0, 60.0)
    class_front: tuple[tuple[str, float], ...] = ()
    n_lanes: tuple[int, int] = (2, 4)
    lane_width: tuple[float, float] = (3.0, 3.7)
    sidewalk_width: tuple[float, float] = (2.5, 5.0)
    kerb_height: tuple[float, float] = (0.10, 0.18)
    road_yaw_sigma: float = 0.04
    p_cross_road: float = 0.5
    cross_at: tuple[float, float] = (12.0, 45.0)
    p_cross_behind: float = 0.35
    tilt_sigma: float = 0.006
    p_slope_break: float = 0.5
    break_grade_sigma: float = 0.025
    building_length: tuple[float, float] = (8.0, 35.0)
    building_depth: tuple[float, float] = (8.0, 20.0)
    building_height: tuple[float, float] = (5.0, 28.0)
    building_gap: tuple[float, float] = (2.0, 10.0)
    building_setback: tuple[float, float] = (0.0, 2.0)
    p_building_gap: float = 0.3
    p_end_wall: float = 0.6
    pole_spacing: tuple[float, float] = (12.0, 30.0)
    tree_spacing: tuple[float, float] = (10.0, 40.0)
    bush_spacing: tuple[float, float] = (8.0, 30.0)
    class_counts: tuple[tuple[str, float], ...] = (
        ("car", 14.0), ("truck", 2.5), ("construction_vehicle", 0.5), ("bus", 0.6),
        ("trailer", 0.6), ("barrier", 0.9), ("motorcycle", 0.8), ("bicycle", 0.9),
        ("pedestrian", 8.0), ("traffic_cone", 0.9),
    )
    group_size: tuple[int, int] = (2, 7)
    size_means: tuple[tuple[str, tuple[float, float, float]], ...] = ()
    size_cv: tuple[tuple[str, tuple[float, tuple[float, float, float]]], ...] = ()
    p_rider: tuple[float, float] = (0.3, 0.4)
    p_parked: float = 0.4
    p_on_cross: float = 0.25
    p_ped_crossing: float = 0.12
    max_tries: int = 30
    tilt_mean: tuple[float, float] = (0.0, 0.0)
    class_far: tuple[tuple[str, float, float], ...] = ()
    stride_fill: bool = False
    rider_limbs: bool = False
    p_road_turn: float = 0.0
    road_turn_sigma: float = 0.0

    @classmethod
    def nuscenes(cls) -> SceneConfig:
        """Boston / Singapore-like: 360 degree scene, all ten classes, HDL-32 height."""
        return cls()

    @classmethod
    def kitti(cls) -> SceneConfig:
        """Karlsruhe-like: mostly cars, some pedestrians and cyclists; scene biased
        to the front (KITTI labels only the front camera's view); KITTI anchors."""
        return cls(
            sensor_height=1.73,
            extent=(40.0, 90.0),
            object_extent=(30.0, 70.0),
            class_front=(("pedestrian", 40.0), ("bicycle", 40.0)),
            n_lanes=(2, 3),
            cross_at=(15.0, 60.0),
            p_cross_behind=0.1,
            class_counts=(
                ("car", 16.0), ("truck", 0.8), ("construction_vehicle", 0.0), ("bus", 0.1),
                ("trailer", 0.2), ("barrier", 0.2), ("motorcycle", 0.2), ("bicycle", 2.0),
                ("pedestrian", 6.0), ("traffic_cone", 0.1),
            ),
            # KITTI's class mean sizes (train split, as Frustum PointNets tabulate
            # them) and the spread of the real labels in ../shared/data (std / mean
            # of l, w, h: cars 0.11 / 0.07 / 0.08, pedestrians 0.26 / 0.24 / 0.07,
            # cyclists 0.08 / 0.21 / 0.05): people and bikes vary far more than
            # cars, which a fixed-anchor seeker feels
            size_means=(("car", (3.88, 1.63, 1.53)), ("pedestrian", (0.84, 0.66, 1.76)),
                        ("bicycle", (1.76, 0.60, 1.74))),
            size_cv=(("car", (0.03, (0.10, 0.06, 0.07))), ("pedestrian", (0.02, (0.25, 0.22, 0.06))),
                     ("bicycle", (0.02, (0.08, 0.20, 0.04)))),
            p_rider=(0.9, 0.6),
            p_parked=0.55,
            # measured on the real frames of ../shared/data (label boxes and point
            # clouds; benches/sim_vs_real.py): the ground under the labelled
            # objects rises ahead of the Velodyne, bottom z = -1.70 + 0.009 r
            # (r in m; the sensor is 1.73 m above the road under the car and
            # pitched ~0.5 deg against it), and scatters 0.22 m about that line
            # (the default 0.025 grade breaks gave 0.55 m)
            tilt_mean=(0.009, 0.0),
            break_grade_sigma=0.01,
            # pedestrians and cyclists are labelled to ~55 m (2D boxes down to
            # ~23 px): 4 of the 25 real ones are beyond 50 m, half are within
            # ~20 m; most stay near the car (class_front), some are far
            class_far=(("pedestrian", 0.5, 70.0), ("bicycle", 0.5, 70.0)),
            # KITTI pedestrian boxes are 0.84 m long on average (0.95 +- 0.25 m
            # here) and their points span 0.58 m along l: walking people, drawn
            # around the stride; cyclists return ~1.3x a pedestrian's points
            # at the same range (legs and arms) and span their box's width
            stride_fill=True,
            rider_limbs=True,
            # the real cars' headings are off the sensor x axis by a per-frame
            # amount (the road's direction; crossing cars aside): in 8 of the 13
            # real frames with cars the cars are within ~3 deg of x, in 5 they
            # share an offset of 6-20 deg (000008: 15-22 deg, 000010: 8-13 deg),
            # so 31 % of the cars are > 10 deg off and the 75th / 90th percentiles
            # are 10.8 / 18.4 deg; road_yaw_sigma alone (2.3 deg) gave 3.8 / 5.8
            p_road_turn=0.4,
            road_turn_sigma=0.26,
        )


@dataclass(frozen=True, eq=False)
class Ground:
    """Analytic ground: road plane pieces, raised sidewalks, kerb faces.

    All lengths in metres; see the module docstring for (s, l).
    """

    z0: float
    gx: float
    gy: float
    u: tuple[float, float]
    l_ego: float
    s_break: float
    k_break: float
    road_half: float
    lane_width: float
    n_lanes: int
    cross: bool
    s_cross: float
    cross_half: float
    kerb: float
    reflect_road: float = 0.12
    reflect_walk: float = 0.3
    reflect_marking: float = 0.55

    @property
    def n(self) -> tuple[float, float]:
        return (-self.u[1], self.u[0])

    def road_coords(self, x: ArrayLike, y: ArrayLike) -> tuple[F64, F64]:
        """World xy -> road (s, l)."""
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        u, n = self.u, self.n
        return x * u[0] + y * u[1], x * n[0] + y * n[1] + self.l_ego

    def to_world(self, s: ArrayLike, lat: ArrayLike) -> tuple[F64, F64]:
        """Road (s, l) -> world xy."""
        s, lat = np.asarray(s, np.float64), np.asarray(lat, np.float64)
        u, n = self.u, self.n
        lw = lat - self.l_ego
        return s * u[0] + lw * n[0], s * u[1] + lw * n[1]

    def is_road(self, s: ArrayLike, lat: ArrayLike) -> NDArray[np.bool_]:
        """True where road coordinates (s, l) are on the road (not sidewalk)."""
        s, lat = np.asarray(s, np.float64), np.asarray(lat, np.float64)
        road = np.abs(lat) < self.road_half
        if self.cross:
            road = road | (np.abs(s - self.s_cross) < self.cross_half)
        return np.asarray(road)

    def height(self, x: ArrayLike, y: ArrayLike) -> F64:
        """Road-level ground height z (m) at world xy (no kerb)."""
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        s, _ = self.road_coords(x, y)
        return np.asarray(self.z0 + self.gx * x + self.gy * y
                          + self.k_break * np.maximum(s - self.s_break, 0.0))

    def surface(self, x: ArrayLike, y: ArrayLike) -> F64:
        """Walkable surface height: road level on the road, + kerb on sidewalks."""
        s, lat = self.road_coords(x, y)
        return np.asarray(self.height(x, y) + np.where(self.is_road(s, lat), 0.0, self.kerb))

    def _planes(self) -> list[tuple[float, float, float, int]]:
        """(c, a, b, piece) for z = c + a x + b y; piece 0: s <= s_break, 1: beyond."""
        k, u = self.k_break, self.u
        return [(self.z0, self.gx, self.gy, 0),
                (self.z0 - k * self.s_break, self.gx + k * u[0], self.gy + k * u[1], 1)]

    def intersect(self, origin: F64, d: F64) -> tuple[F64, F64, F64]:
        """First hit of rays ``origin + t d`` with the ground, sidewalks and kerbs.

        origin (3,), d (n, 3) unit -> (t (n,) m or inf, |cos incidence| (n,),
        reflectivity (n,)).
        """
        n_rays = len(d)
        ox, oy, oz = (float(v) for v in origin)
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        t = np.full(n_rays, np.inf)
        cos = np.zeros(n_rays)
        refl = np.zeros(n_rays)
        un, nn = self.u, self.n
        s_o = ox * un[0] + oy * un[1]
        l_o = ox * nn[0] + oy * nn[1] + self.l_ego
        ds = dx * un[0] + dy * un[1]
        dl = dx * nn[0] + dy * nn[1]
        with np.errstate(divide="ignore", invalid="ignore"):
            for c, a, b, piece in self._planes():
                den = dz - a * dx - b * dy
                norm = math.sqrt(a * a + b * b + 1.0)
                for raised in (False, True):
                    cc = c + (self.kerb if raised else 0.0)
                    tp = (cc + a * ox + b * oy - oz) / den
                    s = s_o + tp * ds
                    l_ = l_o + tp * dl
                    ok = (tp > 1e-6) & (tp < t)
                    ok &= (s <= self.s_break) if piece == 0 else (s > self.s_break)
                    road = self.is_road(s, l_)
                    ok &= ~road if raised else road
                    t = np.where(ok, tp, t)
                    cos = np.where(ok, np.abs(den) / norm, cos)
                    if raised:
                        refl = np.where(ok, self.reflect_walk, refl)
                    else:
                        refl = np.where(ok, self._road_reflect(s, l_), refl)
            # kerb faces: vertical planes l = +-road_half and s = s_cross +- cross_half
            faces: list[tuple[float, F64, F64, bool]] = [
                (self.road_half, dl, np.abs(dl), True), (-self.road_half, dl, np.abs(dl), True)]
            if self.cross:
                for sg in (-1.0, 1.0):
                    faces.append((self.s_cross + sg * self.cross_half, ds, np.abs(ds), False))
            for value, rate, cosf, along_main in faces:
                tk = (value - (l_o if along_main else s_o)) / rate
                s = s_o + tk * ds
                l_ = l_o + tk * dl
                x, y = ox + tk * dx, oy + tk * dy
                z = oz + tk * dz
                g = self.height(x, y)
                ok = (tk > 1e-6) & (tk < t) & (z >= g) & (z <= g + self.kerb)
                if along_main:
                    if self.cross:
                        ok &= np.abs(s - self.s_cross) >= self.cross_half
                else:
                    ok &= np.abs(l_) >= self.road_half
                t = np.where(ok, tk, t)
                cos = np.where(ok, cosf, cos)
                refl = np.where(ok, 0.35, refl)
        return t, cos, refl

    def _road_reflect(self, s: F64, lat: F64) -> F64:
        # dashed lane lines (3 m paint, 6 m gap, 15 cm wide) between lanes
        lane_pos = (lat + self.road_half) / self.lane_width
        near = np.abs(lane_pos - np.round(lane_pos)) * self.lane_width < 0.075
        inner = (np.round(lane_pos) > 0) & (np.round(lane_pos) < self.n_lanes)
        dash = np.mod(s, 9.0) < 3.0
        return np.where(near & inner & dash, self.reflect_marking, self.reflect_road)


@dataclass(frozen=True, eq=False)
class Scene:
    """A generated scene.

    Attributes:
        prims: all solids (objects and background), `Primitives`.
        ground: the analytic ground.
        boxes: (M, 7) float64 GT boxes ``[x, y, z, dx, dy, dz, heading]``,
            LiDAR frame, z = box centre (OpenPCDet).
        names: M class names (`CLASSES`).
        riders: (M,) bool, two-wheelers with a rider.
        clutter_boxes: (C, 7) float64 approximate boxes of background clutter
            (poles, trunks, bushes, building faces): where false positives come from.
        clutter_kinds: C kinds ("pole", "tree", "bush", "building").
        config: the `SceneConfig` used.
    """

    prims: Primitives
    ground: Ground
    boxes: F64
    names: list[str]
    riders: NDArray[np.bool_]
    clutter_boxes: F64
    clutter_kinds: list[str]
    config: SceneConfig = field(repr=False)


# --------------------------------------------------------------------------
# generation


class _Builder:
    """Collects primitives (object frame + pose) and footprints for overlap checks."""

    def __init__(self) -> None:
        self.prims: list[Prim] = []
        self.pose: list[tuple[float, float, float, float]] = []  # x, y, z(bottom), yaw
        self.owner: list[int] = []
        self.blockers: list[list[float]] = []  # (7,) boxes that objects must not overlap
        self.clutter: list[list[float]] = []
        self.clutter_kinds: list[str] = []

    def add(self, prims: list[Prim], pose: tuple[float, float, float, float], owner: int) -> None:
        self.prims.extend(prims)
        self.pose.extend([pose] * len(prims))
        self.owner.extend([owner] * len(prims))

    def finish(self) -> Primitives:
        a = np.asarray(self.prims, np.float64).reshape(-1, 11)
        pose = np.asarray(self.pose, np.float64).reshape(-1, 4)
        kind = a[:, 0].astype(np.int64)
        cy, sy = np.cos(pose[:, 3]), np.sin(pose[:, 3])
        cx_, cy_, cz_ = a[:, 1], a[:, 2], a[:, 3]
        centre = np.stack([pose[:, 0] + cy * cx_ - sy * cy_,
                           pose[:, 1] + sy * cx_ + cy * cy_,
                           pose[:, 2] + cz_], axis=1)
        m = rotation_zyx(pose[:, 3] + a[:, 7], a[:, 8], a[:, 9])
        rot = np.ascontiguousarray(np.transpose(m, (0, 2, 1)))
        order = np.argsort(kind, kind="stable")
        return Primitives(kind[order], centre[order], rot[order], a[order, 4:7].copy(),
                          np.asarray(self.owner, np.int64)[order], a[order, 10].copy())


def _shape_bounds(prims: list[Prim]) -> tuple[F64, F64]:
    """Exact-enough local AABB (lo (3,), hi (3,)) of primitives in their object frame."""
    a = np.asarray(prims, np.float64)
    pr = Primitives(a[:, 0].astype(np.int64), a[:, 1:4], np.zeros((len(a), 3, 3)), a[:, 4:7],
                    np.zeros(len(a), np.int64), a[:, 10])
    m = rotation_zyx(a[:, 7], a[:, 8], a[:, 9])
    pr = Primitives(pr.kind, pr.centre, np.transpose(m, (0, 2, 1)), pr.params, pr.owner,
                    pr.reflect)
    c = pr.corners().reshape(-1, 3)
    return c.min(axis=0), c.max(axis=0)


def _size(rng: np.random.Generator, name: str, cfg: SceneConfig, rider: bool) -> tuple[float, ...]:
    means = dict(cfg.size_means)
    mean, cv_shared, cv_dims = CLASS_SIZES[name]
    cv_shared, cv_dims = dict(cfg.size_cv).get(name, (cv_shared, cv_dims))
    m = np.array(means.get(name, mean), np.float64)
    if name in ("bicycle", "motorcycle"):
        # the class mean mixes parked (low) and ridden (tall) two-wheelers
        if name in means:
            m[2] = m[2] if rider else 0.65 * m[2]
        else:
            m[2] = (1.70 if rider else 1.10) if name == "bicycle" else (1.65 if rider else 1.30)
    scale = math.exp(rng.normal(0, cv_shared)) * np.exp(rng.normal(0, cv_dims))
    scale = np.clip(scale, 0.7, 1.45)
    s = m * scale
    s[2] = min(s[2], _MAX_OBJECT_TOP)
    return (float(s[0]), float(s[1]), float(s[2]))


def _box7(x: float, y: float, z: float, dx: float, dy: float, dz: float, h: float) -> list[float]:
    return [x, y, z, dx, dy, dz, h]


def _layout(rng: np.random.Generator, cfg: SceneConfig) -> Ground:
    n_lanes = int(rng.integers(cfg.n_lanes[0], cfg.n_lanes[1] + 1))
    lw = float(rng.uniform(*cfg.lane_width))
    half = n_lanes * lw / 2
    # right-hand traffic: lanes with centre l <= 0 drive along +u; the ego is in one
    centres = -half + (np.arange(n_lanes) + 0.5) * lw
    ego_lane = int(rng.choice(np.nonzero(centres <= 1e-9)[0]))
    l_ego = float(centres[ego_lane] + rng.normal(0, 0.2))
    yaw = float(rng.normal(0, cfg.road_yaw_sigma))
    cross = bool(rng.random() < cfg.p_cross_road)
    s_cross = float(rng.uniform(*cfg.cross_at)) * (-1.0 if rng.random() < cfg.p_cross_behind else 1.0)
    cross_half = float(rng.integers(1, 3)) * lw
    s_break = float(rng.uniform(-40, 60))
    k_break = float(rng.normal(0, cfg.break_grade_sigma)) if rng.random() < cfg.p_slope_break else 0.0
    if cfg.p_road_turn > 0 and rng.random() < cfg.p_road_turn:
        yaw += float(rng.normal(0, cfg.road_turn_sigma))
    return Ground(
        z0=-cfg.sensor_height,
        gx=cfg.tilt_mean[0] + float(rng.normal(0, cfg.tilt_sigma)),
        gy=cfg.tilt_mean[1] + float(rng.normal(0, cfg.tilt_sigma)),
        u=(math.cos(yaw), math.sin(yaw)),
        l_ego=l_ego,
        s_break=s_break,
        k_break=k_break,
        road_half=half,
        lane_width=lw,
        n_lanes=n_lanes,
        cross=cross,
        s_cross=s_cross,
        cross_half=cross_half,
        kerb=float(rng.uniform(*cfg.kerb_height)),
    )


def _yaw(g: Ground) -> float:
    return math.atan2(g.u[1], g.u[0])


def _building(b: _Builder, g: Ground, rng: np.random.Generator, s: float, lat: float,
              len_s: float, len_l: float, height: float) -> None:
    """A building with footprint centre (s, l) and sides len_s x len_l (road axes)."""
    x, y = g.to_world(np.float64(s), np.float64(lat))
    yaw = _yaw(g)
    box = [float(x), float(y), 0.0, len_s, len_l, 1.0, yaw]
    if b.blockers and (fnp.iou_bev(np.asarray([box]), np.asarray(b.blockers)) > 0).any():
        return
    cs = np.array([-1, 1, 1, -1]) * len_s / 2 + s
    cl = np.array([-1, -1, 1, 1]) * len_l / 2 + lat
    cx, cy = g.to_world(cs, cl)
    bottom = float(g.height(cx, cy).min()) - 1.0
    top = float(g.height(np.float64(x), np.float64(y))) + g.kerb + height
    hz = (top - bottom) / 2
    b.add([(BOX, 0.0, 0.0, hz, len_s / 2, len_l / 2, hz, 0.0, 0.0, 0.0,
            float(rng.uniform(0.2, 0.6)))], (float(x), float(y), bottom, yaw), -1)
    box[2], box[5] = bottom + hz, 2 * hz
    b.blockers.append(box)
    b.clutter.append(box)
    b.clutter_kinds.append("building")


def _buildings(b: _Builder, g: Ground, rng: np.random.Generator, cfg: SceneConfig,
               sw: float) -> None:
    back, front = cfg.extent
    guard = g.cross_half + sw  # keep the cross road and its sidewalks free
    for side in (-1.0, 1.0):
        s = -back - float(rng.uniform(0, 10))
        while s < front:
            length = float(rng.uniform(*cfg.building_length))
            s0, s1 = s, s + length
            if g.cross and s1 > g.s_cross - guard and s0 < g.s_cross + guard:
                # cut at the cross road; continue on its far side
                if s0 < g.s_cross - guard - 4:
                    s1 = g.s_cross - guard
                else:
                    s = g.s_cross + guard + float(rng.uniform(0, 2))
                    continue
            depth = float(rng.uniform(*cfg.building_depth))
            inner = g.road_half + sw + float(rng.uniform(*cfg.building_setback))
            _building(b, g, rng, (s0 + s1) / 2, side * (inner + depth / 2), s1 - s0, depth,
                      float(rng.uniform(*cfg.building_height)))
            s = s1 + (float(rng.uniform(*cfg.building_gap)) if rng.random() < cfg.p_building_gap
                      else 0.0)
    if g.cross:
        for side_s in (-1.0, 1.0):
            for side_l in (-1.0, 1.0):
                lpos = g.road_half + sw + 0.5
                while lpos < 60.0:
                    length = float(rng.uniform(*cfg.building_length))
                    depth = float(rng.uniform(*cfg.building_depth))
                    inner = g.cross_half + sw + float(rng.uniform(*cfg.building_setback))
                    _building(b, g, rng, g.s_cross + side_s * (inner + depth / 2),
                              side_l * (lpos + length / 2), depth, length,
                              float(rng.uniform(*cfg.building_height)))
                    lpos += length + (float(rng.uniform(*cfg.building_gap))
                                      if rng.random() < cfg.p_building_gap else 0.0)
    if rng.random() < cfg.p_end_wall:
        s_end = front + float(rng.uniform(0, 15))
        width = 2 * (g.road_half + sw) + 10
        _building(b, g, rng, s_end + 5, 0.0, 10.0, width, float(rng.uniform(*cfg.building_height)))


def _along_kerbs(rng: np.random.Generator, g: Ground, cfg: SceneConfig,
                 spacing: tuple[float, float]) -> list[tuple[float, float]]:
    """(s, side) positions along both main-road kerbs, skipping the cross road."""
    out = []
    back, front = cfg.extent
    for side in (-1.0, 1.0):
        s = -back + float(rng.uniform(0, spacing[1]))
        while s < front:
            if not (g.cross and abs(s - g.s_cross) < g.cross_half + 1.5):
                out.append((s, side))
            s += float(rng.uniform(*spacing))
    return out


def _clutter(b: _Builder, g: Ground, rng: np.random.Generator, cfg: SceneConfig, sw: float) -> None:
    yaw = _yaw(g)

    def place(s: float, lat: float) -> tuple[float, float, float]:
        x, y = g.to_world(np.float64(s), np.float64(lat))
        return float(x), float(y), float(g.surface(np.float64(x), np.float64(y)))

    def blocked(box: list[float]) -> bool:
        return bool(b.blockers) and bool(
            (fnp.iou_bev(np.asarray([box]), np.asarray(b.blockers)) > 0).any())

    for s, side in _along_kerbs(rng, g, cfg, cfg.pole_spacing):
        r = float(rng.uniform(0.05, 0.14))
        h = float(rng.uniform(2.5, 9.0))
        x, y, z = place(s, side * (g.road_half + float(rng.uniform(0.3, 0.7))))
        box = _box7(x, y, z + h / 2, 2 * r, 2 * r, h, yaw)
        if blocked(box):
            continue
        prims: list[Prim] = [(CYLINDER, 0.0, 0.0, h / 2, r, h / 2, 0.0, 0.0, 0.0, 0.0, 0.45)]
        if h > 5.5:  # street lamp arm over the road (high above every object)
            arm = float(rng.uniform(1.0, 2.5))
            prims.append((BOX, 0.0, -side * arm / 2, h - 0.1, 0.06, arm / 2, 0.06, 0.0, 0.0, 0.0,
                          0.5))
        elif rng.random() < 0.6:  # a sign plate
            prims.append((BOX, 0.0, 0.0, h - 0.35, 0.02, 0.3, 0.3, float(rng.uniform(0, 3.2)),
                          0.0, 0.0, 0.85))
        b.add(prims, (x, y, z, yaw), -1)
        b.blockers.append(box)
        b.clutter.append(box)
        b.clutter_kinds.append("pole")
    for s, side in _along_kerbs(rng, g, cfg, cfg.tree_spacing):
        tr = float(rng.uniform(0.12, 0.3))
        th = float(rng.uniform(2.0, 4.0))
        ca = float(rng.uniform(1.2, 3.0))
        cc = float(rng.uniform(1.0, 2.5))
        x, y, z = place(s, side * (g.road_half + float(rng.uniform(0.8, max(sw - 0.8, 0.9)))))
        cz = max(th + cc * 0.5, _CANOPY_BOTTOM + cc)  # canopy underside above every object
        box = _box7(x, y, z + th / 2, 2 * tr, 2 * tr, th, yaw)
        if blocked(box):
            continue
        trunk_h = cz
        b.add([(CYLINDER, 0.0, 0.0, trunk_h / 2, tr, trunk_h / 2, 0.0, 0.0, 0.0, 0.0, 0.3),
               (ELLIPSOID, 0.0, 0.0, cz, ca, ca * float(rng.uniform(0.8, 1.2)), cc, 0.0, 0.0, 0.0,
                0.5)], (x, y, z, float(rng.uniform(0, math.pi))), -1)
        b.blockers.append(box)
        b.clutter.append(box)
        b.clutter_kinds.append("tree")
    for s, side in _along_kerbs(rng, g, cfg, cfg.bush_spacing):
        x, y, z = place(s, side * (g.road_half + sw - float(rng.uniform(0.5, 1.0))))
        blobs: list[Prim] = []
        for _ in range(int(rng.integers(2, 4))):
            a, c = float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.3, 0.7))
            blobs.append((ELLIPSOID, float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.2, 0.2)),
                          c * 0.8, a, a * 0.8, c, 0.0, 0.0, 0.0, 0.45))
        lo, hi = _shape_bounds(blobs)
        box = _box7(x, y, z + (lo[2] + hi[2]) / 2, hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], yaw)
        if blocked(box):
            continue
        b.add(blobs, (x, y, z, yaw), -1)
        b.blockers.append(box)
        b.clutter.append(box)
        b.clutter_kinds.append("bush")


def _candidate(rng: np.random.Generator, g: Ground, cfg: SceneConfig, name: str, sw: float,
               rider: bool, size: tuple[float, ...], anchor: tuple[float, float, float] | None
               ) -> tuple[float, float, float, bool]:
    """Draw (s, l, heading relative to +u, on_road) for one object."""
    back, front = cfg.object_extent
    front = min(front, dict(cfg.class_front).get(name, front))
    far = {c: (p, f) for c, p, f in cfg.class_far}
    if name in far and anchor is None and rng.random() < far[name][0]:
        front = far[name][1]
    s = float(rng.uniform(-back, front))
    dy = size[1]
    lanes = -g.road_half + (np.arange(g.n_lanes) + 0.5) * g.lane_width

    def lane_heading(lat: float) -> float:
        return 0.0 if lat <= 1e-9 else math.pi

    if anchor is not None:  # next member of a barrier / cone group
        return anchor[0], anchor[1], anchor[2], bool(abs(anchor[1]) < g.road_half)
    if name in _VEHICLES:
        if g.cross and rng.random() < cfg.p_on_cross:
            k = float(rng.uniform(-g.cross_half + dy / 2 + 0.3, g.cross_half - dy / 2 - 0.3))
            lat = float(np.sign(rng.uniform(-1, 1))) * float(rng.uniform(g.road_half + 2, 60))
            return g.s_cross + k, lat, (math.pi / 2 if k > 0 else -math.pi / 2) + float(
                rng.normal(0, 0.03)), True
        if rng.random() < cfg.p_parked:
            side = 1.0 if rng.random() < 0.5 else -1.0
            lat = side * (g.road_half - dy / 2 - float(rng.uniform(0.15, 0.4)))
            return s, lat, lane_heading(lat) + float(rng.normal(0, 0.04)), True
        lat = float(lanes[int(rng.integers(g.n_lanes))] + rng.normal(0, 0.25))
        return s, lat, lane_heading(lat) + float(rng.normal(0, 0.02)), True
    if name in ("bicycle", "motorcycle"):
        side = 1.0 if rng.random() < 0.5 else -1.0
        if rider:
            lat = side * (g.road_half - float(rng.uniform(0.5, 1.5)))
            return s, lat, lane_heading(lat) + float(rng.normal(0, 0.05)), True
        lat = side * (g.road_half + float(rng.uniform(0.5, max(sw - 0.7, 0.6))))
        return s, lat, float(rng.choice([0.0, math.pi / 2, math.pi, -math.pi / 2])) + float(
            rng.normal(0, 0.2)), False
    if name == "pedestrian":
        if rng.random() < cfg.p_ped_crossing:
            if g.cross and rng.random() < 0.5:
                s = g.s_cross + float(rng.uniform(-g.cross_half, g.cross_half))
                lat = float(rng.uniform(g.road_half, g.road_half + sw)) * float(
                    np.sign(rng.uniform(-1, 1)))
            else:
                lat = float(rng.uniform(-g.road_half, g.road_half))
            return s, lat, float(rng.choice([math.pi / 2, -math.pi / 2])) + float(
                rng.normal(0, 0.2)), True
        side = 1.0 if rng.random() < 0.5 else -1.0
        lat = side * (g.road_half + float(rng.uniform(0.5, max(sw - 0.5, 0.6))))
        heading = float(rng.choice([0.0, math.pi])) + float(rng.normal(0, 0.3))
        if rng.random() < 0.2:
            heading = float(rng.uniform(-math.pi, math.pi))
        return s, lat, heading, False
    if name == "barrier":  # first of a row along the road edge; long side dy along the road
        side = 1.0 if rng.random() < 0.5 else -1.0
        on_road = rng.random() < 0.7
        lat = side * (g.road_half + (-1 if on_road else 1) * float(rng.uniform(0.4, 1.0)))
        return s, lat, math.pi / 2 + float(rng.normal(0, 0.03)), on_road
    # traffic_cone: along a lane line
    k = int(rng.integers(0, g.n_lanes + 1))
    lat = -g.road_half + k * g.lane_width + float(rng.normal(0, 0.15))
    lat = float(np.clip(lat, -g.road_half + 0.4, g.road_half - 0.4))
    return s, lat, float(rng.uniform(-math.pi, math.pi)), True


def _place_objects(b: _Builder, g: Ground, rng: np.random.Generator, cfg: SceneConfig,
                   sw: float) -> tuple[list[list[float]], list[str], list[bool]]:
    boxes: list[list[float]] = []
    names: list[str] = []
    riders: list[bool] = []
    yaw = _yaw(g)
    todo: list[str] = []
    for name, mean in cfg.class_counts:
        k = int(rng.poisson(mean))
        if name in ("barrier", "traffic_cone"):
            todo += [name] * k  # groups, expanded below
        else:
            todo += [name] * k
    order = rng.permutation(len(todo))
    # big things first: they are the hardest to fit
    todo = sorted((todo[i] for i in order), key=lambda n: -CLASS_SIZES[n][0][0])
    blockers = np.asarray(b.blockers, np.float64).reshape(-1, 7)
    placed = np.zeros((0, 7))
    p_rider = dict(zip(("bicycle", "motorcycle"), cfg.p_rider, strict=True))
    for name in todo:
        group = 1
        if name in ("barrier", "traffic_cone"):
            group = int(rng.integers(cfg.group_size[0], cfg.group_size[1] + 1))
        anchor: tuple[float, float, float] | None = None
        step = 0.0
        for _member in range(group):
            ok = False
            for _try in range(cfg.max_tries if anchor is None else 1):
                rider = bool(rng.random() < p_rider.get(name, 0.0))
                size = _size(rng, name, cfg, rider)
                s, lat, rel, on_road = _candidate(rng, g, cfg, name, sw, rider, size, anchor)
                shape = build_shape(name, (size[0], size[1], size[2]), rng, rider,
                                    stride_fill=cfg.stride_fill, rider_limbs=cfg.rider_limbs)
                lo, hi = _shape_bounds(shape)
                dims = hi - lo
                ctr_local = (lo + hi) / 2  # the box is the shape's exact bounds
                heading = yaw + rel
                ch, sh = math.cos(heading), math.sin(heading)
                x0, y0 = g.to_world(np.float64(s), np.float64(lat))
                # footprint corners must all be on one kind of surface (road or sidewalk)
                fx = np.array([1, 1, -1, -1]) * dims[0] / 2
                fy = np.array([1, -1, -1, 1]) * dims[1] / 2
                cx_w = float(x0) + ch * fx - sh * fy
                cy_w = float(y0) + sh * fx + ch * fy
                cs, cl = g.road_coords(cx_w, cy_w)
                road = g.is_road(cs, cl)
                back, front = cfg.object_extent
                if road.all() != on_road or road.any() != on_road:
                    if anchor is not None:
                        break
                    continue
                if not on_road and (np.abs(cl) > g.road_half + sw).any():
                    if anchor is not None:
                        break
                    continue
                if (cs < -back).any() or (cs > front).any():
                    if anchor is not None:
                        break
                    continue
                z_bottom = float(g.surface(np.float64(x0), np.float64(y0)))
                # shift the object frame so the GT box is centred on (x0, y0)
                sx = float(x0) - (ch * ctr_local[0] - sh * ctr_local[1])
                sy = float(y0) - (sh * ctr_local[0] + ch * ctr_local[1])
                box = [float(x0), float(y0), z_bottom + (lo[2] + hi[2]) / 2,
                       float(dims[0]), float(dims[1]), float(dims[2]), heading]
                cand = np.asarray([box])
                if len(blockers) and (fnp.iou_bev(cand, blockers) > 0).any():
                    if anchor is not None:
                        break
                    continue
                if len(placed) and (fnp.iou_bev(cand, placed) > 0).any():
                    if anchor is not None:
                        break
                    continue
                b.add(shape, (sx, sy, z_bottom, heading), len(boxes))
                boxes.append(box)
                names.append(name)
                riders.append(rider)
                placed = np.concatenate([placed, cand])
                ok = True
                if name in ("barrier", "traffic_cone"):
                    if step == 0.0:
                        step = (dims[1] + float(rng.uniform(0.05, 0.3))) if name == "barrier" \
                            else float(rng.uniform(2.0, 5.0))
                    anchor = (s + step, lat, rel)
                break
            if not ok:
                break
    return boxes, names, riders


def make_scene(rng: np.random.Generator, config: SceneConfig | None = None) -> Scene:
    """Generate one scene. Deterministic given the generator's state."""
    cfg = config if config is not None else SceneConfig()
    g = _layout(rng, cfg)
    sw = float(rng.uniform(*cfg.sidewalk_width))
    b = _Builder()
    # the ego vehicle (not drawn: its body would only block the sensor's lowest beams
    # at < 3 m, which real pipelines crop anyway) must not be overlapped by objects
    b.blockers.append([0.0, 0.0, 0.0, 4.8, 2.0, 1.8, 0.0])
    _buildings(b, g, rng, cfg, sw)
    _clutter(b, g, rng, cfg, sw)
    boxes, names, riders = _place_objects(b, g, rng, cfg, sw)
    return Scene(
        prims=b.finish(),
        ground=g,
        boxes=np.asarray(boxes, np.float64).reshape(-1, 7),
        names=names,
        riders=np.asarray(riders, bool),
        clutter_boxes=np.asarray(b.clutter, np.float64).reshape(-1, 7),
        clutter_kinds=list(b.clutter_kinds),
        config=cfg,
    )

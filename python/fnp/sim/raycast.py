"""Vectorised first-hit ray casting against analytic primitives (numpy only).

A scene is a set of `Primitives` (boxes, capped cylinders / annuli, ellipsoids,
cones; each with its own rigid pose) plus an analytic ground (`GroundModel`,
see `fnp.sim.scene.Ground`). Every function works on *pairs* (ray, primitive)
produced by a cheap culling step, never on the full rays x primitives matrix:

* `cast_grid`: a spinning LiDAR's (beam, azimuth) grid from one origin. Each
  primitive's angular footprint (an azimuth interval and an elevation interval,
  both conservative) selects a rectangle of grid cells, so the pairs are
  generated in closed form.
* `cast_bundles`: B bundles of G rays from one origin (camera rays through an
  image rectangle). A bundle's cone (axis, half-angle) is tested against each
  primitive's bounding sphere (B x P, cheap), then every ray of a surviving
  bundle is paired with the primitive.

Pairs are intersected kind by kind in the primitive's local frame, and the
first hit per ray is the minimum ``t`` (``np.minimum.at``). Units: metres and
radians; all directions are unit vectors, so ``t`` is the range.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "BOX",
    "CONE",
    "CYLINDER",
    "ELLIPSOID",
    "CastResult",
    "GroundModel",
    "Primitives",
    "cast_bundles",
    "cast_grid",
    "rotation_zyx",
]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

BOX, CYLINDER, ELLIPSOID, CONE = 0, 1, 2, 3
_EPS = 1e-6  # minimum ray parameter (m): a ray never hits at its own origin


def rotation_zyx(yaw: F64, pitch: F64, roll: F64) -> F64:
    """(n,) angles (rad) -> (n, 3, 3) local->world rotations ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    m = np.empty((len(yaw), 3, 3))
    m[:, 0, 0] = cy * cp
    m[:, 0, 1] = cy * sp * sr - sy * cr
    m[:, 0, 2] = cy * sp * cr + sy * sr
    m[:, 1, 0] = sy * cp
    m[:, 1, 1] = sy * sp * sr + cy * cr
    m[:, 1, 2] = sy * sp * cr - cy * sr
    m[:, 2, 0] = -sp
    m[:, 2, 1] = cp * sr
    m[:, 2, 2] = cp * cr
    return m


@dataclass(frozen=True, eq=False)
class Primitives:
    """P analytic solids, sorted by ``kind`` (so pairs come out grouped by kind).

    Attributes:
        kind: (P,) int64, one of BOX, CYLINDER, ELLIPSOID, CONE.
        centre: (P, 3) world (LiDAR frame) centre, metres.
        rot: (P, 3, 3) world -> local rotation (rows are the local axes).
        params: (P, 3) metres. BOX: half extents (hx, hy, hz). CYLINDER (axis =
            local z): (radius, half height, inner radius); inner radius > 0 makes
            the caps annuli (a thin wheel seen side-on shows its rim, not a
            disc). ELLIPSOID: semi-axes. CONE (axis = local z, apex at +hz,
            base radius at -hz): (base radius, half height, 0).
        owner: (P,) int64 object index, -1 for background.
        reflect: (P,) surface reflectivity in [0, 1] (the intensity model).
    """

    kind: I64
    centre: F64
    rot: F64
    params: F64
    owner: I64
    reflect: F64

    def __len__(self) -> int:
        return len(self.kind)

    def local_half_extents(self) -> F64:
        """(P, 3) half extents of each primitive's local axis-aligned bounding box (m)."""
        p = self.params
        h = p.copy()
        round_ = (self.kind == CYLINDER) | (self.kind == CONE)
        h[round_, 1] = p[round_, 0]
        h[round_, 2] = p[round_, 1]
        return h

    def corners(self) -> F64:
        """(P, 8, 3) world corners of each primitive's local bounding box."""
        sign = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, 8).T
        local = sign[None] * self.local_half_extents()[:, None, :]
        # rot is world->local, so local->world is its transpose
        return np.einsum("pji,pkj->pki", self.rot, local) + self.centre[:, None, :]

    def bound(self) -> F64:
        """(P,) bounding-sphere radius about ``centre`` (m)."""
        return np.asarray(np.linalg.norm(self.local_half_extents(), axis=1))


class GroundModel(Protocol):
    """The background surfaces that are not primitives (ground, kerbs)."""

    def intersect(self, origin: F64, d: F64) -> tuple[F64, F64, F64]:
        """origin (3,), unit directions (n, 3) -> (t (n,) m, inf = miss; |cos incidence|
        (n,); reflectivity (n,))."""
        ...


@dataclass(frozen=True, eq=False)
class CastResult:
    """First hits of n rays.

    Attributes:
        t: (n,) range to the first hit (m), inf where nothing was hit.
        prim: (n,) primitive index of the first hit, -1 for ground / no hit.
        owner: (n,) object index of the hit (-1 background or no hit).
        cos: (n,) |cos| of the incidence angle at the hit (0 where no hit).
        reflect: (n,) reflectivity at the hit (0 where no hit).
        pair_ray, pair_prim: (k,) every (ray, primitive) pair that intersected
            (not only first hits), for "would this ray hit object j if nothing
            occluded it" queries.
    """

    t: F64
    prim: I64
    owner: I64
    cos: F64
    reflect: F64
    pair_ray: I64
    pair_prim: I64


# --------------------------------------------------------------------------
# pair intersection (local frame)


def _hit_box(o: F64, d: F64, h: F64) -> F64:
    # slab test; exact zeros in d would give 0 * inf = nan on a slab boundary
    d = np.where(np.abs(d) < 1e-12, 1e-12, d)
    inv = 1.0 / d
    t1 = (-h - o) * inv
    t2 = (h - o) * inv
    tn = np.minimum(t1, t2).max(axis=1)
    tf = np.maximum(t1, t2).min(axis=1)
    return np.where((tf >= tn) & (tn > _EPS), tn, np.inf)


def _hit_cylinder(o: F64, d: F64, p: F64) -> F64:
    r, hz, rin = p[:, 0], p[:, 1], p[:, 2]
    ox, oy, oz = o[:, 0], o[:, 1], o[:, 2]
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    a = np.asarray(dx * dx + dy * dy, np.float64)
    b = np.asarray(ox * dx + oy * dy, np.float64)
    c = np.asarray(ox * ox + oy * oy - r * r, np.float64)
    disc = np.asarray(b * b - a * c, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        ts = (-b - np.sqrt(disc)) / a
        ok = (disc >= 0) & (a > 1e-12) & (ts > _EPS) & (np.abs(oz + ts * dz) <= hz)
        t = np.where(ok, ts, np.inf)
        dzs = np.where(np.abs(dz) < 1e-12, 1e-12, dz)
        for sgn in (-1.0, 1.0):
            tc = (sgn * hz - oz) / dzs
            rho2 = (ox + tc * dx) ** 2 + (oy + tc * dy) ** 2
            okc = (tc > _EPS) & (rho2 <= r * r) & (rho2 >= rin * rin)
            t = np.where(okc & (tc < t), tc, t)
    return t


def _hit_ellipsoid(o: F64, d: F64, p: F64) -> F64:
    # scaling the frame maps the ellipsoid to the unit sphere and keeps t
    o2, d2 = o / p, d / p
    a = np.einsum("ij,ij->i", d2, d2)
    b = np.einsum("ij,ij->i", o2, d2)
    c = np.einsum("ij,ij->i", o2, o2) - 1.0
    disc = b * b - a * c
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / a
    return np.where((disc >= 0) & (t > _EPS), t, np.inf)


def _hit_cone(o: F64, d: F64, p: F64) -> F64:
    r, hz = p[:, 0], p[:, 1]
    k2 = (r / (2.0 * hz)) ** 2
    ox, oy, oz = o[:, 0], o[:, 1], o[:, 2]
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    w0 = hz - oz  # distance below the apex; the surface is rho = k * w
    a = dx * dx + dy * dy - k2 * dz * dz
    b = ox * dx + oy * dy + k2 * w0 * dz
    c = ox * ox + oy * oy - k2 * w0 * w0
    disc = b * b - a * c
    t = np.full(len(o), np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        sq = np.sqrt(disc)
        lin = np.abs(a) < 1e-12
        for root in ((-b - sq) / a, (-b + sq) / a, np.where(lin, -c / (2 * b), np.nan)):
            z = oz + root * dz
            ok = (disc >= 0) & (root > _EPS) & (z >= -hz) & (z <= hz) & (root < t)
            t = np.where(ok, root, t)
        dzs = np.where(np.abs(dz) < 1e-12, 1e-12, dz)
        tc = (-hz - oz) / dzs
        rho2 = (ox + tc * dx) ** 2 + (oy + tc * dy) ** 2
        t = np.where((tc > _EPS) & (rho2 <= r * r) & (tc < t), tc, t)
    return t


def _normal_cos(kind: int, q: F64, d: F64, p: F64) -> F64:
    """|cos| between the local hit point q's surface normal and the local direction d."""
    if kind == BOX:
        rel = np.abs(q) / p
        n = np.zeros_like(q)
        ax = rel.argmax(axis=1)
        n[np.arange(len(q)), ax] = 1.0
    elif kind == CYLINDER:
        rho = np.hypot(q[:, 0], q[:, 1])
        cap = np.abs(np.abs(q[:, 2]) - p[:, 1]) < np.abs(rho - p[:, 0])
        n = np.where(cap[:, None], np.array([0.0, 0.0, 1.0]), q * np.array([1.0, 1.0, 0.0]))
    elif kind == ELLIPSOID:
        n = q / (p * p)
    else:
        k2 = (p[:, 0] / (2.0 * p[:, 1])) ** 2
        cap = np.abs(q[:, 2] + p[:, 1]) < 1e-4
        side = np.stack([q[:, 0], q[:, 1], k2 * (p[:, 1] - q[:, 2])], axis=1)
        n = np.where(cap[:, None], np.array([0.0, 0.0, 1.0]), side)
    norm = np.maximum(np.linalg.norm(n, axis=1), 1e-12)
    return np.asarray(np.abs(np.einsum("ij,ij->i", n, d)) / norm)


_HIT = {BOX: _hit_box, CYLINDER: _hit_cylinder, ELLIPSOID: _hit_ellipsoid, CONE: _hit_cone}


def _local(prims: Primitives, pi: I64, origin: F64, d: F64) -> tuple[F64, F64]:
    rot = prims.rot[pi]
    o = np.einsum("nij,nj->ni", rot, origin[None, :] - prims.centre[pi])
    dl = np.einsum("nij,nj->ni", rot, d)
    return o, dl


def _resolve(
    prims: Primitives, origin: F64, dirs: F64, ray: I64, pi: I64, max_range: float,
    ground: GroundModel | None,
) -> CastResult:
    """Intersect the candidate pairs (ray, pi) kind by kind and keep the first hit per ray."""
    n = len(dirs)
    if ground is not None:
        tg, cosg, refg = ground.intersect(origin, dirs)
    else:
        tg, cosg, refg = np.full(n, np.inf), np.zeros(n), np.zeros(n)
    tg = np.where(tg <= max_range, tg, np.inf)
    tpair = np.full(len(ray), np.inf)
    kinds = prims.kind[pi]
    # pairs arrive grouped by kind (prims are sorted by kind), so slices suffice
    bounds = np.searchsorted(kinds, np.arange(5))
    for kind in range(4):
        lo, hi = int(bounds[kind]), int(bounds[kind + 1])
        if hi <= lo:
            continue
        sl = slice(lo, hi)
        o, dl = _local(prims, pi[sl], origin, dirs[ray[sl]])
        tpair[sl] = _HIT[kind](o, dl, prims.params[pi[sl]])
    hit = np.isfinite(tpair) & (tpair <= max_range)
    ray_h, pi_h, t_h = ray[hit], pi[hit], tpair[hit]
    tobj = np.full(n, np.inf)
    np.minimum.at(tobj, ray_h, t_h)
    win = (t_h == tobj[ray_h]) & (t_h < tg[ray_h])
    prim = np.full(n, -1, np.int64)
    prim[ray_h[win]] = pi_h[win]
    t = np.minimum(tg, tobj)
    cos = np.where(np.isfinite(tg) & (tg <= tobj), cosg, 0.0)
    reflect = np.where(np.isfinite(tg) & (tg <= tobj), refg, 0.0)
    # normals only for the winners (one per ray), grouped by kind again
    wr, wp = ray_h[win], pi_h[win]
    order = np.argsort(prims.kind[wp], kind="stable")
    wr, wp = wr[order], wp[order]
    wb = np.searchsorted(prims.kind[wp], np.arange(5))
    for kind in range(4):
        lo, hi = int(wb[kind]), int(wb[kind + 1])
        if hi <= lo:
            continue
        r_, p_ = wr[lo:hi], wp[lo:hi]
        o, dl = _local(prims, p_, origin, dirs[r_])
        q = o + dl * t[r_, None]
        cos[r_] = _normal_cos(kind, q, dl, prims.params[p_])
        reflect[r_] = prims.reflect[p_]
    owner = np.where(prim >= 0, prims.owner[np.maximum(prim, 0)], -1)
    return CastResult(t, prim, owner, cos, reflect, ray_h, pi_h)


# --------------------------------------------------------------------------
# culling


def _angular_footprint(prims: Primitives, origin: F64) -> tuple[F64, F64, F64, F64, NDArray[np.bool_]]:
    """Conservative (azimuth centre, azimuth half-width, elevation lo, elevation hi)
    of each primitive seen from ``origin``, plus a "covers all azimuths" flag."""
    corners = prims.corners() - origin  # (P, 8, 3)
    c = prims.centre - origin
    az_c = np.arctan2(c[:, 1], c[:, 0])
    caz = np.arctan2(corners[..., 1], corners[..., 0])
    rel = (caz - az_c[:, None] + np.pi) % (2 * np.pi) - np.pi
    half = np.abs(rel).max(axis=1)
    # the corner hull must not contain the origin's vertical line, else all azimuths
    dxy = np.hypot(c[:, 0], c[:, 1])
    r_xy = np.hypot(corners[..., 0] - c[:, None, 0], corners[..., 1] - c[:, None, 1]).max(axis=1)
    # yaw-only primitives: exact test in the local frame; tilted ones: bounding circle
    lo_local = np.einsum("pij,pj->pi", prims.rot, -c)
    he = prims.local_half_extents()
    upright = np.abs(prims.rot[:, 2, 2]) > 1 - 1e-9
    inside_fp = np.where(
        upright,
        (np.abs(lo_local[:, 0]) <= he[:, 0] + 1e-6) & (np.abs(lo_local[:, 1]) <= he[:, 1] + 1e-6),
        dxy <= r_xy,
    )
    full = inside_fp | (half > np.pi / 2 - 1e-3)
    # nearest horizontal distance to the footprint
    dmin_up = np.hypot(np.maximum(np.abs(lo_local[:, 0]) - he[:, 0], 0),
                       np.maximum(np.abs(lo_local[:, 1]) - he[:, 1], 0))
    dmin = np.where(upright, dmin_up, np.maximum(dxy - r_xy, 0.0))
    dmax = dxy + r_xy
    zmin, zmax = corners[..., 2].min(axis=1), corners[..., 2].max(axis=1)
    el_hi = np.where(zmax >= 0, np.arctan2(zmax, dmin), np.arctan2(zmax, dmax))
    el_lo = np.where(zmin <= 0, np.arctan2(zmin, dmin), np.arctan2(zmin, dmax))
    return az_c, half, el_lo, el_hi, full


def cast_grid(
    prims: Primitives,
    ground: GroundModel | None,
    origin: F64,
    elevations: F64,
    azimuths: F64,
    max_range: float,
) -> tuple[CastResult, F64]:
    """Cast a spinning LiDAR's rays: every (beam, azimuth) pair.

    Args:
        elevations: (nb,) ascending beam elevations (rad).
        azimuths: (na,) ascending, evenly spaced azimuths covering 2 pi (rad).
    Returns:
        (result over nb * na rays in beam-major order, dirs (nb * na, 3)).
    """
    nb, na = len(elevations), len(azimuths)
    ce, se = np.cos(elevations), np.sin(elevations)
    ca, sa = np.cos(azimuths), np.sin(azimuths)
    dirs = np.stack(
        [ce[:, None] * ca[None, :], ce[:, None] * sa[None, :], np.broadcast_to(se[:, None], (nb, na))],
        axis=-1,
    ).reshape(-1, 3)
    az_c, half, el_lo, el_hi, full = _angular_footprint(prims, origin)
    dist = np.linalg.norm(prims.centre - origin, axis=1)
    keep = dist - prims.bound() <= max_range
    step = azimuths[1] - azimuths[0]
    # one extra cell either side: the footprint is conservative, the grid is discrete
    a0 = np.floor((az_c - half - azimuths[0]) / step).astype(np.int64) - 1
    a1 = np.ceil((az_c + half - azimuths[0]) / step).astype(np.int64) + 2
    a0 = np.where(full, 0, a0)
    a1 = np.where(full, na, np.minimum(a1, a0 + na))
    b0 = np.searchsorted(elevations, el_lo, "left") - 1
    b1 = np.searchsorted(elevations, el_hi, "right") + 1
    b0, b1 = np.clip(b0, 0, nb), np.clip(b1, 0, nb)
    width = np.where(keep, a1 - a0, 0)
    height = np.where(keep, b1 - b0, 0)
    count = width * height
    total = int(count.sum())
    pi = np.repeat(np.arange(len(prims)), count)
    start = np.cumsum(count) - count
    k = np.arange(total) - np.repeat(start, count)
    w = width[pi]
    bi = b0[pi] + k // np.maximum(w, 1)
    ai = (a0[pi] + k % np.maximum(w, 1)) % na
    ray = bi * na + ai
    return _resolve(prims, origin, dirs, ray, pi, max_range, ground), dirs


def cast_bundles(
    prims: Primitives,
    ground: GroundModel | None,
    origin: F64,
    dirs: F64,
    max_range: F64 | float,
) -> CastResult:
    """Cast B bundles of G rays from one origin.

    Args:
        dirs: (B, G, 3) unit directions; a bundle should be a narrow cone.
        max_range: scalar or (B,) per-bundle range limit (m); primitives
            entirely beyond it are not tested (they cannot occlude).
    Returns:
        result over B * G rays (bundle-major). Hits beyond a bundle's own
        limit may be reported when the limits differ; callers compare ``t``.
    """
    b, g = dirs.shape[:2]
    axis = dirs.mean(axis=1)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    cos_half = np.einsum("bgi,bi->bg", dirs, axis).min(axis=1)
    half = np.arccos(np.clip(cos_half, -1, 1))
    v = prims.centre - origin
    dist = np.linalg.norm(v, axis=1)
    rad = prims.bound()
    slack = np.arcsin(np.clip(rad / np.maximum(dist, 1e-9), 0, 1))
    ang = np.arccos(np.clip((axis @ v.T) / np.maximum(dist, 1e-9), -1, 1))  # (B, P)
    lim = np.broadcast_to(np.asarray(max_range, np.float64), (b,))
    cand = ((ang <= half[:, None] + slack[None, :] + 1e-6) | (dist <= rad)[None, :]) & (
        (dist - rad)[None, :] <= lim[:, None]
    )
    # transpose so the pairs come out primitive-major, i.e. grouped by kind
    pi_c, b_c = np.nonzero(cand.T)
    ray = (b_c[:, None] * g + np.arange(g)[None, :]).ravel()
    pi = np.repeat(pi_c, g)
    return _resolve(prims, origin, dirs.reshape(-1, 3), ray, pi, float(lim.max()), ground)

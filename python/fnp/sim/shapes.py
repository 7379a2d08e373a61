"""Object shapes: each class as a handful of analytic primitives.

Every builder takes the object's GT size ``(dx, dy, dz)`` (m; dx along the
heading) and returns primitives in the *object frame*: x forward (heading),
y left, z up, origin at the bottom centre of the GT box. Every primitive lies
inside ``[-dx/2, dx/2] x [-dy/2, dy/2] x [0, dz]`` and the union touches all six
faces, so the GT box tightly encloses the shape (the scene tests this).

A primitive is the tuple ``(kind, cx, cy, cz, p0, p1, p2, yaw, pitch, roll,
reflect)``: kind and params as in `fnp.sim.raycast.Primitives`, centre in the
object frame, orientation ``Rz(yaw) Ry(pitch) Rx(roll)`` relative to it.
"""

from __future__ import annotations

import math

import numpy as np

from fnp.sim.raycast import BOX, CONE, CYLINDER, ELLIPSOID

__all__ = ["Prim", "build_shape"]

Prim = tuple[int, float, float, float, float, float, float, float, float, float, float]

_HALF_PI = math.pi / 2


def _box(x: float, y: float, z: float, hx: float, hy: float, hz: float, refl: float,
         pitch: float = 0.0) -> Prim:
    return (BOX, x, y, z, hx, hy, hz, 0.0, pitch, 0.0, refl)


def _wheel(x: float, y: float, r: float, half_w: float, refl: float = 0.08,
           rin: float = 0.0) -> Prim:
    # axis along the object's y: roll the local z axis by 90 degrees
    return (CYLINDER, x, y, r, r, half_w, rin, 0.0, 0.0, _HALF_PI, refl)


def _wheels(dx: float, dy: float, r: float, xs: tuple[float, ...]) -> list[Prim]:
    hw = min(0.13, dy / 8)
    return [_wheel(x, s * (dy / 2 - hw), r, hw) for x in xs for s in (-1.0, 1.0)]


def _car(dx: float, dy: float, dz: float, rng: np.random.Generator) -> list[Prim]:
    paint = float(rng.uniform(0.15, 0.6))
    r = min(0.19 * dz, 0.2 * dx / 2 + 0.1)
    clear = 0.5 * r
    belt = float(rng.uniform(0.5, 0.6)) * dz
    cab_len = float(rng.uniform(0.45, 0.6)) * dx
    cab_x = float(rng.uniform(-0.12, 0.0)) * dx
    cab_x = float(np.clip(cab_x, -dx / 2 + cab_len / 2, dx / 2 - cab_len / 2))
    prims = [
        _box(0.0, 0.0, (clear + belt) / 2, dx / 2, dy / 2, (belt - clear) / 2, paint),
        _box(cab_x, 0.0, (belt + dz) / 2, cab_len / 2, 0.42 * dy, (dz - belt) / 2, 0.12),
    ]
    return prims + _wheels(dx, dy, r, (0.33 * dx, -0.33 * dx))


def _truck(dx: float, dy: float, dz: float, rng: np.random.Generator) -> list[Prim]:
    r = min(0.5, 0.15 * dz)
    clear = 0.6 * r
    cab_len = min(2.4, 0.3 * dx)
    gap = 0.15
    cab_top = float(rng.uniform(0.7, 0.9)) * dz
    cargo_len = dx - cab_len - gap
    prims = [
        _box(dx / 2 - cab_len / 2, 0.0, (clear + cab_top) / 2, cab_len / 2, 0.48 * dy,
             (cab_top - clear) / 2, float(rng.uniform(0.2, 0.6))),
        _box(-dx / 2 + cargo_len / 2, 0.0, (clear + dz) / 2, cargo_len / 2, dy / 2,
             (dz - clear) / 2, float(rng.uniform(0.3, 0.7))),
    ]
    return prims + _wheels(dx, dy, r, (dx / 2 - 0.5 * cab_len, -dx / 2 + 0.2 * dx, -dx / 2 + 0.35 * dx))


def _construction(dx: float, dy: float, dz: float, rng: np.random.Generator) -> list[Prim]:
    yellow = float(rng.uniform(0.5, 0.8))
    r = min(0.6, 0.2 * dz)
    chassis_top = 0.45 * dz
    cab_len, cab_w = 0.3 * dx, 0.5 * dy
    prims = [
        _box(-0.1 * dx, 0.0, (0.5 * r + chassis_top) / 2, 0.4 * dx, dy / 2,
             (chassis_top - 0.5 * r) / 2, yellow),
        _box(-0.15 * dx, dy / 2 - cab_w / 2, (chassis_top + dz) / 2, cab_len / 2, cab_w / 2,
             (dz - chassis_top) / 2, 0.15),
    ]
    # boom: a tilted beam from the body up-front, kept inside the box
    length = 0.45 * dx
    pitch = -0.5  # nose up (Ry with negative angle raises +x)
    hz = 0.12
    hx = length / 2
    cx = dx / 2 - hx * math.cos(pitch) - hz * abs(math.sin(pitch))
    cz = chassis_top + 0.25 * (dz - chassis_top)
    top = cz + hx * abs(math.sin(pitch)) + hz * math.cos(pitch)
    if top > dz:
        cz -= top - dz
    prims.append(_box(cx, -0.15 * dy, cz, hx, 0.12, hz, yellow, pitch=pitch))
    return prims + _wheels(dx, dy, r, (0.25 * dx, -0.3 * dx))


def _bus(dx: float, dy: float, dz: float, rng: np.random.Generator) -> list[Prim]:
    r = 0.5
    clear = 0.35
    roof = 0.25
    prims = [
        _box(0.0, 0.0, (clear + dz - roof) / 2, dx / 2, dy / 2, (dz - roof - clear) / 2,
             float(rng.uniform(0.3, 0.6))),
        _box(-0.05 * dx, 0.0, dz - roof / 2, 0.3 * dx, 0.35 * dy, roof / 2, 0.3),  # roof AC unit
    ]
    return prims + _wheels(dx, dy, r, (0.32 * dx, -0.3 * dx))


def _trailer(dx: float, dy: float, dz: float, rng: np.random.Generator) -> list[Prim]:
    r = 0.5
    bed = 0.33 * dz
    hitch = 1.2
    body_len = dx - hitch
    prims = [
        _box(-dx / 2 + body_len / 2, 0.0, (bed + dz) / 2, body_len / 2, dy / 2, (dz - bed) / 2,
             float(rng.uniform(0.3, 0.7))),
        _box(dx / 2 - hitch / 2, 0.0, bed - 0.1, hitch / 2, 0.1, 0.1, 0.3),
    ]
    return prims + _wheels(dx, dy, r, (-dx / 2 + 0.12 * dx, -dx / 2 + 0.22 * dx))


def _barrier(dx: float, dy: float, dz: float, rng: np.random.Generator) -> list[Prim]:
    # a jersey barrier: a wide foot and a thinner wall, both the full length dy
    refl = float(rng.uniform(0.4, 0.8))
    foot = 0.3 * dz
    return [
        _box(0.0, 0.0, foot / 2, dx / 2, dy / 2, foot / 2, refl),
        _box(0.0, 0.0, (foot + dz) / 2, 0.3 * dx, dy / 2, (dz - foot) / 2, refl),
    ]


def _cone(dx: float, dy: float, dz: float, rng: np.random.Generator) -> list[Prim]:
    base = 0.04 * dz
    r = 0.42 * min(dx, dy)
    h = dz - base
    return [
        _box(0.0, 0.0, base / 2, dx / 2, dy / 2, base / 2, 0.3),
        (CONE, 0.0, 0.0, base + h / 2, r, h / 2, 0.0, 0.0, 0.0, 0.0, 0.9),  # retro-reflective
    ]


def _limb(p0: tuple[float, float, float], p1: tuple[float, float, float], r: float,
          refl: float) -> Prim:
    """A cylinder of radius ``r`` from ``p0`` to ``p1`` (object frame)."""
    d = np.subtract(p1, p0)
    length = float(np.linalg.norm(d))
    d = d / length
    # the local z axis of Ry(pitch) Rx(roll) is (sin p cos r, -sin r, cos p cos r)
    roll = -math.asin(float(np.clip(d[1], -1.0, 1.0)))
    pitch = math.atan2(float(d[0]), float(d[2]))
    c = (np.add(p0, p1) / 2).tolist()
    return (CYLINDER, c[0], c[1], c[2], r, length / 2, 0.0, 0.0, pitch, roll, refl)


def _rider(x: float, seat: float, dy: float, dz: float) -> list[Prim]:
    """Torso ellipsoid + head sphere from the seat height up to dz."""
    head = min(0.11, (dz - seat) / 5)
    torso_h = (dz - seat - 2 * head) / 2
    return [
        (ELLIPSOID, x, 0.0, seat + torso_h, 0.16, min(0.2, dy / 2), torso_h, 0.0, 0.0, 0.0, 0.3),
        (ELLIPSOID, x + 0.03, 0.0, dz - head, head, head, head, 0.0, 0.0, 0.0, 0.25),
    ]


def _rider_limbs(x: float, seat: float, dy: float, dz: float, bar: tuple[float, float],
                 crank: tuple[float, float]) -> list[Prim]:
    """A rider's arms (shoulders to the handlebar grips) and legs (hips over the
    seat to the pedals at the crank), as thin cylinders inside the GT box.

    A real rider's arms reach the grips at the ends of the handlebar, so they
    span the bike's full width and, with the legs between the seat and the
    pedals, return about as many LiDAR points as the torso (KITTI cyclists:
    ~1.3x a pedestrian's points at the same range, ../shared/data).
    """
    head = min(0.11, (dz - seat) / 5)
    torso_h = (dz - seat - 2 * head) / 2
    shoulder_z = seat + 1.7 * torso_h
    sh_y = min(0.17, dy / 2 - 0.06)
    grip_y = dy / 2 - 0.05
    arm_r, thigh_r, shin_r = 0.045, 0.065, 0.05
    refl = 0.3
    prims: list[Prim] = []
    for s in (-1.0, 1.0):
        prims.append(_limb((x + 0.05, s * sh_y, shoulder_z), (bar[0], s * grip_y, bar[1] + 0.02),
                           arm_r, refl))
        hip = (x, s * 0.1, seat + 0.06)
        foot = (crank[0] + s * 0.12, s * 0.13, crank[1] + s * 0.12)  # pedals half a turn apart
        knee = (0.5 * (hip[0] + foot[0]) + 0.22, s * 0.13, 0.5 * (hip[2] + foot[2]) + 0.08)
        prims.append(_limb(hip, knee, thigh_r, refl))
        prims.append(_limb(knee, foot, shin_r, refl))
    return prims


def _two_wheeler(dx: float, dy: float, dz: float, rng: np.random.Generator, motor: bool,
                 rider: bool, limbs: bool = False) -> list[Prim]:
    r = min(0.34 if not motor else 0.31, dx / 4.2)
    hw = 0.03 if not motor else 0.06
    rin = 0.8 * r if not motor else 0.45 * r  # spoked rims are mostly holes
    xf, xb = dx / 2 - r, -dx / 2 + r
    prims: list[Prim] = [_wheel(xf, 0.0, r, hw, 0.1, rin), _wheel(xb, 0.0, r, hw, 0.1, rin)]
    frame_top = min(2.2 * r, 0.75 * dz if not rider else 0.55 * dz)
    if motor:
        prims.append(_box(0.0, 0.0, (0.6 * r + frame_top) / 2, 0.3 * dx, 0.2, (frame_top - 0.6 * r) / 2,
                          float(rng.uniform(0.2, 0.6))))
    else:
        # top tube and down tube as thin tilted beams between the wheel hubs
        span = xf - xb
        prims.append(_box(0.0, 0.0, (r + frame_top) / 2, 0.32 * span, 0.02, 0.02, 0.4,
                          pitch=-math.atan2(frame_top - r, span)))
        prims.append(_box(0.0, 0.0, frame_top - 0.03, 0.3 * span, 0.02, 0.02, 0.4))
    # handlebar spans the width dy
    bar_z = min(frame_top + 0.15, dz - 0.02)
    prims.append(_box(xf - 0.1 * dx, 0.0, bar_z, 0.02, dy / 2, 0.02, 0.3))
    if rider:
        prims += _rider(-0.05 * dx, frame_top, dy, dz)
        if limbs:
            prims += _rider_limbs(-0.05 * dx, frame_top, dy, dz, (xf - 0.1 * dx, bar_z),
                                  (0.0, max(r, 0.2)))
    else:
        top = max(p[3] + (p[6] if p[0] == BOX else p[4]) for p in prims)
        if top < dz - 1e-3:  # seat post / windshield up to the box top
            prims.append(_box(xb + 0.3 * dx if not motor else xf - 0.15 * dx, 0.0,
                              (frame_top + dz) / 2, 0.03, 0.05, (dz - frame_top) / 2, 0.3))
    return prims


def _pedestrian(dx: float, dy: float, dz: float, rng: np.random.Generator,
                stride_fill: bool = False) -> list[Prim]:
    head = float(np.clip(0.065 * dz, 0.08, 0.13))
    hip = 0.5 * dz
    shoulder = dz - 2 * head - 0.03
    leg_r = 0.07
    # legs: cylinders tilted by the stride angle, hip end near x = 0, foot ends
    # on z = 0 and inside |x| <= dx/2 (the stride sets how much of dx is used)
    ang = float(rng.uniform(0.05, 0.45))
    if stride_fill:
        # a walking person mid-stride whose feet reach the box's front and back
        # faces (KITTI's pedestrian boxes are drawn around the stride: l is
        # ~0.84 m on average against a ~0.3 m deep body), up to a 0.6 rad stride
        ang = 0.6
    for _ in range(40 if stride_fill else 20):
        hz = (hip / 2 - leg_r * math.sin(ang)) / math.cos(ang)
        if 2 * hz * math.sin(ang) + leg_r * math.cos(ang) <= dx / 2:
            break
        ang *= 0.95 if stride_fill else 0.85
    prims: list[Prim] = []
    for s in (-1.0, 1.0):
        prims.append((CYLINDER, s * hz * math.sin(ang), s * 0.1, hip / 2, leg_r, hz, 0.0, 0.0,
                      -s * ang, 0.0, 0.25))
    # torso and arms (arms set the width)
    arm_r = 0.05
    torso_hy = dy / 2 - 2 * arm_r
    clothes = float(rng.uniform(0.1, 0.5))
    prims.append((ELLIPSOID, 0.0, 0.0, (hip + shoulder) / 2, min(0.15, dx / 2), torso_hy,
                  (shoulder - hip) / 2 + 0.05, 0.0, 0.0, 0.0, clothes))
    arm_hz = 0.3 * dz / 2
    for s in (-1.0, 1.0):
        prims.append((ELLIPSOID, 0.0, s * (dy / 2 - arm_r), shoulder - arm_hz, arm_r, arm_r, arm_hz,
                      0.0, 0.0, 0.0, clothes))
    prims.append((ELLIPSOID, 0.02, 0.0, dz - head, head, head * 0.9, head, 0.0, 0.0, 0.0, 0.25))
    return prims


def build_shape(name: str, size: tuple[float, float, float], rng: np.random.Generator,
                rider: bool = False, stride_fill: bool = False, rider_limbs: bool = False
                ) -> list[Prim]:
    """Primitives of one object of class ``name`` with GT size ``(dx, dy, dz)`` (m).

    ``stride_fill``: pedestrians stride so that their feet span ``dx`` (KITTI's
    label lengths); ``rider_limbs``: riders of bicycles get arms and legs.
    Neither draws from ``rng``, so a scene's other objects are unchanged.
    """
    dx, dy, dz = size
    if name == "car":
        return _car(dx, dy, dz, rng)
    if name == "truck":
        return _truck(dx, dy, dz, rng)
    if name == "construction_vehicle":
        return _construction(dx, dy, dz, rng)
    if name == "bus":
        return _bus(dx, dy, dz, rng)
    if name == "trailer":
        return _trailer(dx, dy, dz, rng)
    if name == "barrier":
        return _barrier(dx, dy, dz, rng)
    if name == "traffic_cone":
        return _cone(dx, dy, dz, rng)
    if name == "motorcycle":
        return _two_wheeler(dx, dy, dz, rng, motor=True, rider=rider)
    if name == "bicycle":
        return _two_wheeler(dx, dy, dz, rng, motor=False, rider=rider, limbs=rider_limbs)
    if name == "pedestrian":
        return _pedestrian(dx, dy, dz, rng, stride_fill)
    raise ValueError(f"unknown class {name!r}")

"""Shared scene builders, synthetic cameras and hypothesis strategies.

Everything is seeded (np.random.default_rng(seed)); nothing here skips.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import strategies as st

import fnp

SEEDS = [0, 1, 2, 3, 4]

# LiDAR (x fwd, y left, z up) -> camera (x right, y down, z fwd) for a camera looking along +x.
LIDAR_TO_CAM_AXES = np.array(
    [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]],
)


def rot_z(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def rot_small(rng: np.random.Generator, scale: float) -> np.ndarray:
    """A random rotation close to the identity (Rodrigues of a small axis-angle)."""
    w = rng.normal(0, scale, 3)
    t = np.linalg.norm(w)
    if t == 0:
        return np.eye(3)
    k = w / t
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(t) * kx + (1 - np.cos(t)) * kx @ kx


def make_calib(
    rng: np.random.Generator | None = None, width: int = 1242, height: int = 375, f: float = 720.0
) -> fnp.Calib:
    """A KITTI-like forward camera; with rng, a slightly rotated/offset/skewed one."""
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    R = LIDAR_TO_CAM_AXES.copy()
    t = np.array([0.0, -0.08, -0.27])
    if rng is not None:
        K[0, 0] *= rng.uniform(0.8, 1.2)
        K[1, 1] *= rng.uniform(0.8, 1.2)
        K[0, 2] += rng.uniform(-30, 30)
        K[1, 2] += rng.uniform(-20, 20)
        K[0, 1] = rng.uniform(-2, 2)
        R = rot_small(rng, 0.05) @ R
        t = t + rng.normal(0, 0.3, 3)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return fnp.Calib(K, T, width, height)


def simple_calib(f: float = 50.0, size: int = 100) -> fnp.Calib:
    """Camera at the LiDAR origin looking along +x, f px, size x size image, centre (50, 50)."""
    K = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
    return fnp.Calib(K, T, size, size)


@pytest.fixture
def calib() -> fnp.Calib:
    return make_calib()


def random_boxes(
    rng: np.random.Generator,
    m: int,
    xy: float = 20.0,
    size: tuple[float, float] = (0.3, 5.0),
    dtype=np.float32,
) -> np.ndarray:
    """(m, 7) boxes with centres in [-xy, xy]^2 x [-2, 2] and any heading."""
    b = np.empty((m, 7))
    b[:, :2] = rng.uniform(-xy, xy, (m, 2))
    b[:, 2] = rng.uniform(-2, 2, m)
    b[:, 3:6] = rng.uniform(*size, (m, 3))
    b[:, 6] = rng.uniform(-np.pi, np.pi, m)
    return b.astype(dtype)


def points_near_boxes(
    rng: np.random.Generator, boxes: np.ndarray, n: int, channels: int = 1, xy: float = 20.0
) -> np.ndarray:
    """(n, 3 + channels) float32: half uniform in the scene, half around random boxes (so that
    many points are inside, and many are near the faces)."""
    n_uni = n // 2
    uni = np.column_stack([rng.uniform(-xy, xy, (n_uni, 2)), rng.uniform(-3, 3, n_uni)])
    k = n - n_uni
    if len(boxes):
        b = boxes[rng.integers(0, len(boxes), k)].astype(np.float64)
        local = rng.uniform(-0.7, 0.7, (k, 3)) * b[:, 3:6]
        c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
        near = np.column_stack(
            [
                b[:, 0] + local[:, 0] * c - local[:, 1] * s,
                b[:, 1] + local[:, 0] * s + local[:, 1] * c,
                b[:, 2] + local[:, 2],
            ]
        )
    else:
        near = rng.uniform(-xy, xy, (k, 3))
    xyz = np.concatenate([uni, near])
    extra = rng.uniform(0, 1, (n, channels))
    return np.concatenate([xyz, extra], axis=1).astype(np.float32)


def scene(seed: int, n: int = 3000, m: int = 40, channels: int = 1):
    rng = np.random.default_rng(seed)
    boxes = random_boxes(rng, m)
    return points_near_boxes(rng, boxes, n, channels), boxes


def camera_boxes(rng: np.random.Generator, m: int) -> np.ndarray:
    """Boxes around a +x camera: most in front, some straddling or behind it, some off-image."""
    b = np.empty((m, 7))
    b[:, 0] = rng.uniform(-8, 60, m)
    b[:, 1] = rng.uniform(-25, 25, m)
    b[:, 2] = rng.uniform(-2.5, 1.5, m)
    b[:, 3:6] = rng.uniform(0.4, 6.0, (m, 3))
    b[:, 6] = rng.uniform(-np.pi, np.pi, m)
    # a few boxes around the camera centre, cut by the near plane
    k = max(1, m // 8)
    b[:k, 0] = rng.uniform(-1.5, 1.5, k)
    b[:k, 1] = rng.uniform(-1.5, 1.5, k)
    return b.astype(np.float32)


def camera_points(rng: np.random.Generator, n: int, channels: int = 1) -> np.ndarray:
    """(n, 3 + channels) float32 points all around a +x camera (front, behind, sides)."""
    xyz = np.column_stack([rng.uniform(-10, 70, n), rng.uniform(-40, 40, n), rng.uniform(-3, 3, n)])
    return np.concatenate([xyz, rng.uniform(0, 1, (n, channels))], 1).astype(np.float32)


def random_rects(rng: np.random.Generator, k: int, w: float = 1242, h: float = 375) -> np.ndarray:
    """(k, 4) float32 [x1, y1, x2, y2] with x2 > x1, y2 > y1, some partly off the image."""
    x1 = rng.uniform(-50, w, k)
    y1 = rng.uniform(-30, h, k)
    x2 = x1 + rng.uniform(1, 300, k)
    y2 = y1 + rng.uniform(1, 150, k)
    return np.column_stack([x1, y1, x2, y2]).astype(np.float32)


# ---- hypothesis strategies --------------------------------------------------------------


def _f(lo: float, hi: float):
    lo32, hi32 = float(np.float32(lo)), float(np.float32(hi))
    if lo32 < lo:
        lo32 = float(np.nextafter(np.float32(lo), np.float32(np.inf)))
    if hi32 > hi:
        hi32 = float(np.nextafter(np.float32(hi), np.float32(-np.inf)))
    return st.floats(lo32, hi32, allow_nan=False, allow_infinity=False, width=32)


@st.composite
def bev_box(draw, xy: float = 5.0, lo: float = 0.2, hi: float = 5.0) -> list[float]:
    return [
        draw(_f(-xy, xy)),
        draw(_f(-xy, xy)),
        draw(_f(-2.0, 2.0)),
        draw(_f(lo, hi)),
        draw(_f(lo, hi)),
        draw(_f(lo, hi)),
        draw(_f(-np.pi, np.pi)),
    ]


def box_arrays(min_size: int = 1, max_size: int = 6, **kw):
    return st.lists(bev_box(**kw), min_size=min_size, max_size=max_size).map(
        lambda rows: np.array(rows, dtype=np.float32)
    )


@st.composite
def rect(draw) -> list[float]:
    x1 = draw(_f(-100.0, 100.0))
    y1 = draw(_f(-100.0, 100.0))
    return [x1, y1, x1 + draw(_f(0.5, 80.0)), y1 + draw(_f(0.5, 80.0))]


def rect_arrays(min_size: int = 1, max_size: int = 6):
    return st.lists(rect(), min_size=min_size, max_size=max_size).map(
        lambda rows: np.array(rows, dtype=np.float32)
    )

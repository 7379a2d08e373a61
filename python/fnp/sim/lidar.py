"""A spinning multi-beam LiDAR: ray-cast a `Scene` on the sensor's (beam, azimuth) grid.

Output frame: the LiDAR frame, x forward, y left, z up, origin at the sensor
(KITTI's Velodyne frame). nuScenes' real LIDAR_TOP is x right, y forward; here
both profiles use the same frame, and `fnp.sim.cameras` builds its rigs in it.

Per ray: first hit (ground, kerb, building, clutter or object), then

* range noise ``N(0, range_noise^2)`` along the ray;
* dropout: a return is lost with probability ``dropout``, or when its signal
  ``reflect * |cos incidence| * (ref_range / r)^2`` is below ``min_signal``
  (dark surfaces at grazing angles and long range return nothing, so density
  falls faster than 1/r^2 would alone); with ``signal_softness`` > 0 the
  threshold is soft instead: a return is kept with probability
  ``1 / (1 + (min_signal / signal)^(1 / signal_softness))`` (one half at
  ``min_signal``), as a real receiver's detection probability rises gradually
  with the echo's strength;
* intensity ``intensity_scale * clip(reflect * (0.3 + 0.7 |cos|) + N(0, intensity_noise^2), 0, 1)``;
* returns outside ``[min_range, max_range]`` are dropped.

Points come out in firing order: beam-major (lowest beam first), azimuth
ascending from the sweep's random start phase.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fnp.sim.raycast import cast_grid
from fnp.sim.scene import Scene

__all__ = ["KITTI_HDL64", "NUSCENES_HDL32", "PROFILES", "LidarProfile", "LidarScan", "scan"]


@dataclass(frozen=True)
class LidarProfile:
    """A spinning LiDAR.

    Attributes:
        name: profile name.
        elevations_deg: beam elevations (deg), ascending.
        azimuth_steps: firings per revolution (azimuth step = 360 / steps deg).
        sensor_height: mounting height above the road (m).
        max_range, min_range: returns outside are dropped (m).
        range_noise: range noise sigma (m).
        dropout: probability that a return is lost at random.
        min_signal, ref_range: signal threshold at the reference range (m), see module doc.
        intensity_scale: 1.0 (KITTI reflectance in [0, 1]) or 255 (nuScenes).
        intensity_noise: intensity noise sigma before scaling.
        signal_softness: 0 (default): ``min_signal`` is a hard threshold; > 0:
            the log-logistic width of a soft one (see the module doc).
    """

    name: str
    elevations_deg: tuple[float, ...]
    azimuth_steps: int
    sensor_height: float
    max_range: float
    min_range: float
    range_noise: float
    dropout: float
    min_signal: float
    ref_range: float
    intensity_scale: float
    intensity_noise: float
    signal_softness: float = 0.0

    @property
    def elevations(self) -> NDArray[np.float64]:
        """(beams,) beam elevations in radians, ascending."""
        return np.radians(np.asarray(self.elevations_deg, np.float64))

    @property
    def azimuth_step(self) -> float:
        """Azimuth step (rad)."""
        return 2 * np.pi / self.azimuth_steps


def _hdl64_elevations() -> tuple[float, ...]:
    # HDL-64E: an upper block of 32 lasers, +2.0 .. -8.33 deg (~1/3 deg apart), and
    # a lower block of 32, -8.83 .. -24.8 deg (~1/2 deg apart)
    upper = np.linspace(-8.33, 2.0, 32)
    lower = np.linspace(-24.8, -8.83, 32)
    return tuple(float(v) for v in np.concatenate([lower, upper]))


KITTI_HDL64 = LidarProfile(
    name="kitti_hdl64",
    elevations_deg=_hdl64_elevations(),
    azimuth_steps=2083,  # 0.173 deg, HDL-64E at 10 Hz
    sensor_height=1.73,
    max_range=100.0,
    min_range=2.5,
    range_noise=0.02,
    dropout=0.02,
    # a soft detection threshold, one half at 2.5e-4: on the real KITTI frames of
    # ../shared/data the road around a labelled car returns to 50 m and more
    # (a 3.6 m disc around a car holds a median of 60 / 27 / 10 occupied 0.5 m
    # cells at 20-35 / 35-50 / 50+ m); the former hard 0.004 lost the road
    # (reflect 0.12, grazing) beyond ~18 m (20 / 9 / 7 cells), so the local
    # ground read off the points sat 0.1-0.35 m high under far cars
    min_signal=2.5e-4,
    ref_range=10.0,
    intensity_scale=1.0,
    intensity_noise=0.05,
    signal_softness=1.0,
)

NUSCENES_HDL32 = LidarProfile(
    name="nuscenes_hdl32",
    elevations_deg=tuple(float(v) for v in np.linspace(-30.67, 10.67, 32)),
    azimuth_steps=1084,  # 0.332 deg, HDL-32E at 20 Hz
    sensor_height=1.84,
    max_range=70.0,
    min_range=1.0,
    range_noise=0.02,
    dropout=0.01,
    min_signal=0.002,
    ref_range=10.0,
    intensity_scale=255.0,
    intensity_noise=0.04,
)

PROFILES: dict[str, LidarProfile] = {"kitti": KITTI_HDL64, "nuscenes": NUSCENES_HDL32}


@dataclass(frozen=True, eq=False)
class LidarScan:
    """One sweep.

    Attributes:
        points: (N, 4) float32 ``(x, y, z, intensity)``, LiDAR frame, metres.
        labels: (N,) int64 object index of each point (-1 background).
        beams: (N,) int64 beam index (0 = lowest).
    """

    points: NDArray[np.float32]
    labels: NDArray[np.int64]
    beams: NDArray[np.int64]


def scan(scene: Scene, profile: LidarProfile, rng: np.random.Generator) -> LidarScan:
    """Ray-cast one full revolution of ``profile`` in ``scene``."""
    elev = profile.elevations
    step = profile.azimuth_step
    phase = float(rng.uniform(0, step))
    az = np.asarray(-np.pi + phase + step * np.arange(profile.azimuth_steps), dtype=np.float64)
    res, dirs = cast_grid(scene.prims, scene.ground, np.zeros(3), elev, az, profile.max_range)
    n = len(dirs)
    r = res.t + rng.normal(0.0, profile.range_noise, n)
    signal = res.reflect * res.cos * (profile.ref_range / np.maximum(r, 1e-3)) ** 2
    keep = (
        np.isfinite(res.t)
        & (r >= profile.min_range)
        & (r <= profile.max_range)
        & (rng.random(n) >= profile.dropout)
    )
    if profile.signal_softness > 0:
        with np.errstate(divide="ignore", over="ignore"):
            p_det = 1.0 / (1.0 + (profile.min_signal / np.maximum(signal, 1e-30))
                           ** (1.0 / profile.signal_softness))
        keep &= rng.random(n) < p_det
    else:
        keep &= signal >= profile.min_signal
    idx = np.nonzero(keep)[0]
    inten = res.reflect[idx] * (0.3 + 0.7 * res.cos[idx]) + rng.normal(0, profile.intensity_noise,
                                                                       len(idx))
    pts = np.empty((len(idx), 4), np.float32)
    pts[:, :3] = dirs[idx] * r[idx, None]
    pts[:, 3] = np.clip(inten, 0.0, 1.0) * profile.intensity_scale
    return LidarScan(pts, res.owner[idx].astype(np.int64), idx // profile.azimuth_steps)

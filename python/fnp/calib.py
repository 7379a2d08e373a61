"""Camera calibration: a pinhole camera looking at the LiDAR frame.

A `Calib` is the intrinsics ``K`` (3, 3), the rigid ``lidar_to_cam`` (4, 4)
transform and the image size. Everything fnp projects goes through the
derived ``lidar_to_image`` (3, 4) ``= K @ lidar_to_cam[:3]``:
``[u*w, v*w, w] = lidar_to_image @ [x, y, z, 1]`` with ``w`` the camera depth.
A multi-camera rig is a list of `Calib`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from os import PathLike

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fnp._core import MAX_IMAGE_SIDE
from fnp.io import read_text

__all__ = ["RIGID_TOLERANCE", "Calib", "read_kitti_calib", "rotation_error"]

#: Largest deviation of ``R^T R`` from the identity (element-wise) for the
#: rotation block of ``lidar_to_cam``. Calibration files give their numbers to
#: about 7 digits (KITTI and nuScenes: < 1e-7); a scaled or sheared matrix is
#: off by far more.
RIGID_TOLERANCE = 1e-4


def _matrix(name: str, value: ArrayLike, shape: tuple[int, int]) -> NDArray[np.float64]:
    kind = np.asarray(value).dtype.kind
    if kind not in "iuf":
        # bool and complex would convert (complex dropping its imaginary part)
        raise ValueError(f"{name}: expected real numbers, got dtype {np.asarray(value).dtype}")
    a = np.array(value, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite values, got {a.tolist()}")
    a.setflags(write=False)
    return a


def rotation_error(R: ArrayLike) -> tuple[float, float]:
    """How far a (3, 3) block is from a rotation: ``(max |R^T R - I|, det R)``. Entries so
    large that these overflow read ``inf`` (the deviation's NaN from ``inf - inf`` too; an
    overflowed determinant keeps its sign), without numpy's overflow warnings: every rigidity
    check compares these with `RIGID_TOLERANCE` and words its own error."""
    R = np.asarray(R, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        off = float(np.abs(R.T @ R - np.eye(3)).max())
        det = float(np.linalg.det(R))
    return (np.inf if np.isnan(off) else off), (np.inf if np.isnan(det) else det)


@dataclass(frozen=True, eq=False)
class Calib:
    """One pinhole camera.

    Attributes:
        K: (3, 3) pinhole intrinsics, pixels: upper triangular (a skew
            ``K[0, 1]`` is allowed), positive focal lengths, ``K[2] = [0, 0, 1]``.
        lidar_to_cam: (4, 4) rigid transform, LiDAR frame -> camera frame
            (x right, y down, z forward), metres: a rotation block (orthonormal
            within `RIGID_TOLERANCE`, determinant +1) and last row [0, 0, 0, 1].
        width, height: image size in pixels, 1 to ``fnp._core.MAX_IMAGE_SIDE``.
        name: optional camera name (e.g. ``"CAM_FRONT"``).
    """

    K: NDArray[np.float64]
    lidar_to_cam: NDArray[np.float64]
    width: int
    height: int
    name: str = ""
    lidar_to_image: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        K = _matrix("K", self.K, (3, 3))
        T = _matrix("lidar_to_cam", self.lidar_to_cam, (4, 4))
        if abs(np.linalg.det(K)) < 1e-9 or K[2, 2] == 0:
            raise ValueError(f"K: expected invertible intrinsics, got {K.tolist()}")
        pinhole = (
            K[1, 0] == 0 and K[2, 0] == 0 and K[2, 1] == 0 and K[2, 2] == 1 and K[0, 0] > 0 and K[1, 1] > 0
        )
        if not pinhole:
            raise ValueError(
                "K: expected pinhole intrinsics [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
                f"got {K.tolist()}"
            )
        if not np.allclose(T[3], [0, 0, 0, 1]):
            raise ValueError(f"lidar_to_cam: expected last row [0, 0, 0, 1], got {T[3].tolist()}")
        off, det = rotation_error(T[:3, :3])
        if abs(det) < 1e-9:
            raise ValueError("lidar_to_cam: expected an invertible rotation block, got a singular one")
        if off > RIGID_TOLERANCE or det < 0:
            raise ValueError(
                "lidar_to_cam: expected a rigid transform (rotation block orthonormal within "
                f"{RIGID_TOLERANCE:g}, determinant +1), got max |R^T R - I| = {off:.3g}, "
                f"determinant {det:.6g}"
            )
        for dim in ("width", "height"):
            v = getattr(self, dim)
            if not (isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_) and v > 0):
                raise ValueError(f"{dim}: expected a positive integer pixel count, got {v!r}")
            if v > MAX_IMAGE_SIDE:
                raise ValueError(f"{dim}: expected at most {MAX_IMAGE_SIDE:g} pixels, got {v!r}")
        with np.errstate(over="ignore", invalid="ignore"):
            P = K @ T[:3]
            # the kernels' own test of lidar_to_image (rust/py.rs check_projection), here so
            # that a reader's error names the file: a K of 1e300 passes every check above
            # but makes the projection overflow
            m = P[:, :3]
            scale = np.float64(max(float(np.linalg.norm(m)), np.finfo(np.float64).tiny))
            det = float(np.linalg.det(m)) if np.isfinite(m).all() else float("nan")
            ok = np.isfinite(P).all() and abs(det) > 1e-12 * float(scale**3)
        if not ok:
            raise ValueError(
                "lidar_to_image = K @ lidar_to_cam: not a finite projection with an invertible left 3x3 "
                f"block (determinant {det:.6g}, norm {float(scale):.6g})"
            )
        P.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "lidar_to_cam", T)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "lidar_to_image", P)

    @classmethod
    def from_matrices(
        cls, cam2img: ArrayLike, lidar2cam: ArrayLike, width: int, height: int, name: str = ""
    ) -> Calib:
        """From mmdetection3d-style matrices: ``cam2img`` (3, 3) or (3, 4) / (4, 4)
        (only the 3x3 block is used, as for nuScenes) and ``lidar2cam`` (4, 4)."""
        K = np.asarray(cam2img, dtype=np.float64)
        if K.ndim != 2 or K.shape[0] < 3 or K.shape[1] < 3:
            raise ValueError(f"cam2img: expected shape (3, 3), (3, 4) or (4, 4), got {K.shape}")
        if K.shape[1] == 4 and np.abs(K[:3, 3]).max() > 1e-9:
            raise ValueError(
                "cam2img: a non-zero 4th column (stereo baseline) is not a pinhole K; "
                "use Calib.from_projection"
            )
        return cls(K[:3, :3], np.asarray(lidar2cam, dtype=np.float64), width, height, name)

    @classmethod
    def from_projection(
        cls, P: ArrayLike, lidar_to_rect: ArrayLike, width: int, height: int, name: str = ""
    ) -> Calib:
        """From a rectified 3x4 camera matrix ``P = K [I | t]`` (KITTI's ``P2``, whose
        4th column is the stereo baseline offset) and the (4, 4) LiDAR -> rectified
        reference camera transform. Projects exactly like ``P @ lidar_to_rect``."""
        P = _matrix("P", P, (3, 4))
        T = _matrix("lidar_to_rect", lidar_to_rect, (4, 4))
        K = P[:, :3]
        # P = K [I | t]  =>  t = K^-1 P[:, 3]; fold t into the rigid transform
        offset = np.eye(4)
        offset[:3, 3] = np.linalg.solve(K, P[:, 3])
        return cls(K, offset @ T, width, height, name)

    @classmethod
    def from_kitti(cls, path: str | PathLike[str], width: int, height: int) -> Calib:
        """Read a KITTI object calib file; projects like ``P2 @ R0_rect @ Tr_velo_to_cam``.
        Errors name the file."""
        c = read_kitti_calib(path)
        try:
            return cls.from_projection(c["P2"], c["R0_rect"] @ c["Tr_velo_to_cam"], width, height, "image_2")
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None

    @property
    def cam_to_lidar(self) -> NDArray[np.float64]:
        """(4, 4) inverse of ``lidar_to_cam``."""
        return np.asarray(np.linalg.inv(self.lidar_to_cam), dtype=np.float64)

    def unproject(self, u: ArrayLike, v: ArrayLike, depth: ArrayLike) -> NDArray[np.float64]:
        """Pixels (u, v) at camera depth ``depth`` (m) -> LiDAR xyz, shape (..., 3)."""
        u, v, d = np.broadcast_arrays(*(np.asarray(x, np.float64) for x in (u, v, depth)))
        cam = np.stack([u * d, v * d, d], axis=-1) @ np.linalg.inv(self.K).T
        T = self.cam_to_lidar
        return cam @ T[:3, :3].T + T[:3, 3]


def read_kitti_calib(path: str | PathLike[str]) -> dict[str, NDArray[np.float64]]:
    """Parse a KITTI calib file into P0..P3 (3, 4), R0_rect (4, 4, padded) and
    Tr_velo_to_cam / Tr_imu_to_velo (4, 4, padded)."""
    raw: dict[str, NDArray[np.float64]] = {}
    for n, line in enumerate(read_text(path).splitlines(), 1):
        if ":" not in line:
            continue
        key, vals = line.split(":", 1)
        where = f"{path}, line {n}: {key.strip()}"
        try:
            v = np.array(vals.split(), dtype=np.float64)
        except ValueError:
            raise ValueError(f"{where}: expected numbers, got {vals.strip()!r}") from None
        if not np.isfinite(v).all():
            raise ValueError(f"{where}: expected finite numbers, got {vals.strip()!r}")
        raw[key.strip()] = v
    need = {"P2": 12, "R0_rect": 9, "Tr_velo_to_cam": 12}
    for key, n in need.items():
        if key not in raw or raw[key].size != n:
            got = raw[key].size if key in raw else "nothing"
            raise ValueError(f"{path}: expected {key} with {n} numbers, got {got}")
    out: dict[str, NDArray[np.float64]] = {}
    for key, v in raw.items():
        if v.size == 12:
            m = v.reshape(3, 4)
            if key.startswith("Tr"):
                m = np.vstack([m, [0, 0, 0, 1]])
            out[key] = m
        elif v.size == 9:
            m = np.eye(4)
            m[:3, :3] = v.reshape(3, 3)
            out[key] = m
    return out

"""fnp.Calib on synthetic cameras (real KITTI/nuScenes calibration is tested elsewhere)."""

from __future__ import annotations

import dataclasses

import numpy as np
import oracles
import pytest
from conftest import camera_points, make_calib, rot_small, rot_z

import fnp
from fnp.calib import read_kitti_calib


def _k(f=700.0, cx=600.0, cy=180.0, skew=0.0):
    return np.array([[f, skew, cx], [0, f * 1.01, cy], [0, 0, 1.0]])


def _rigid(rng):
    T = np.eye(4)
    T[:3, :3] = rot_small(rng, 0.1) @ np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]])
    T[:3, 3] = rng.normal(0, 0.5, 3)
    return T


def test_lidar_to_image_is_K_times_rigid():
    rng = np.random.default_rng(0)
    K, T = _k(skew=0.5), _rigid(rng)
    c = fnp.Calib(K, T, 1242, 375, name="cam")
    np.testing.assert_allclose(c.lidar_to_image, K @ T[:3], rtol=1e-15, atol=1e-12)
    assert c.lidar_to_image.shape == (3, 4) and c.lidar_to_image.dtype == np.float64
    assert (c.width, c.height, c.name) == (1242, 375, "cam")
    assert isinstance(c.width, int) and isinstance(c.height, int)
    np.testing.assert_allclose(c.cam_to_lidar @ T, np.eye(4), atol=1e-12)


def test_numpy_integer_sizes_accepted():
    c = fnp.Calib(_k(), np.eye(4), np.int64(640), np.int32(480))
    assert (c.width, c.height) == (640, 480)
    assert type(c.width) is int and type(c.height) is int


def test_calib_is_immutable():
    c = make_calib()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.width = 10  # type: ignore[misc]
    for a in (c.K, c.lidar_to_cam, c.lidar_to_image):
        assert not a.flags.writeable
        with pytest.raises(ValueError):
            a[0, 0] = 1.0


def test_calib_copies_its_inputs():
    K, T = _k(), _rigid(np.random.default_rng(1))
    c = fnp.Calib(K, T, 100, 100)
    P = c.lidar_to_image.copy()
    K[0, 0] = 1.0
    T[0, 3] = 99.0
    np.testing.assert_array_equal(c.lidar_to_image, P)


@pytest.mark.parametrize("shape", [(3, 3), (3, 4), (4, 4)])
def test_from_matrices(shape):
    rng = np.random.default_rng(2)
    K, T = _k(), _rigid(rng)
    cam2img = np.eye(*shape) if shape[0] == shape[1] else np.zeros(shape)
    cam2img[:3, :3] = K
    c = fnp.Calib.from_matrices(cam2img, T, 1600, 900, name="CAM_FRONT")
    np.testing.assert_allclose(c.lidar_to_image, K @ T[:3])
    assert c.name == "CAM_FRONT"


def test_from_matrices_rejects_a_stereo_baseline():
    cam2img = np.zeros((3, 4))
    cam2img[:, :3] = _k()
    cam2img[0, 3] = 44.8
    with pytest.raises(ValueError, match=r"cam2img: .*stereo baseline.*from_projection"):
        fnp.Calib.from_matrices(cam2img, np.eye(4), 100, 100)
    with pytest.raises(ValueError, match=r"cam2img: expected shape \(3, 3\), \(3, 4\) or \(4, 4\)"):
        fnp.Calib.from_matrices(np.eye(2), np.eye(4), 100, 100)


def test_from_projection_projects_like_P_times_T():
    rng = np.random.default_rng(3)
    K = _k()
    t = np.array([-0.06, 0.002, 0.003])
    P = np.column_stack([K, K @ t])  # KITTI-style P2 = K [I | t]
    R0 = np.eye(4)
    R0[:3, :3] = rot_small(rng, 0.01)
    V2C = _rigid(rng)
    c = fnp.Calib.from_projection(P, R0 @ V2C, 1242, 375)
    np.testing.assert_allclose(c.lidar_to_image, P @ R0 @ V2C, rtol=1e-12, atol=1e-9)
    pts = camera_points(rng, 2000)
    got = fnp.project_points(pts, c)
    want = oracles.project_points(pts, P @ R0 @ V2C)
    np.testing.assert_allclose(got, want, rtol=2e-6, atol=1e-4, equal_nan=True)


def _write_kitti(path, P2, R0, Tr):
    def row(a):
        return " ".join(f"{x:.12e}" for x in np.ravel(a))

    lines = [f"P0: {row(P2)}", f"P1: {row(P2)}", f"P2: {row(P2)}", f"P3: {row(P2)}"]
    lines += [f"R0_rect: {row(R0)}", f"Tr_velo_to_cam: {row(Tr)}", f"Tr_imu_to_velo: {row(Tr)}"]
    path.write_text("\n".join(lines) + "\n")


def test_from_kitti_synthetic_file(tmp_path):
    rng = np.random.default_rng(4)
    K = _k()
    P2 = np.column_stack([K, K @ np.array([0.06, -0.0003, 0.0027])])
    R0 = rot_small(rng, 0.01)
    Tr = _rigid(rng)[:3]
    f = tmp_path / "000000.txt"
    _write_kitti(f, P2, R0, Tr)
    c = fnp.Calib.from_kitti(f, 1242, 375)
    R0_4, Tr_4 = np.eye(4), np.eye(4)
    R0_4[:3, :3], Tr_4[:3] = R0, Tr
    np.testing.assert_allclose(c.lidar_to_image, P2 @ R0_4 @ Tr_4, rtol=1e-10, atol=1e-8)
    assert (c.width, c.height, c.name) == (1242, 375, "image_2")
    raw = read_kitti_calib(f)
    assert raw["P2"].shape == (3, 4) and raw["R0_rect"].shape == (4, 4)
    assert raw["Tr_velo_to_cam"].shape == (4, 4)
    np.testing.assert_array_equal(raw["Tr_velo_to_cam"][3], [0, 0, 0, 1])


def test_read_kitti_calib_missing_key(tmp_path):
    f = tmp_path / "bad.txt"
    f.write_text("P2: 1 0 0 0 0 1 0 0 0 0 1 0\nR0_rect: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(ValueError, match=r"expected Tr_velo_to_cam with 12 numbers, got nothing"):
        read_kitti_calib(f)
    f.write_text("P2: 1 0 0 0 0 1 0 0 0 0 1\nR0_rect: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(ValueError, match=r"expected P2 with 12 numbers, got 11"):
        read_kitti_calib(f)


def test_unproject_roundtrip():
    c = make_calib(np.random.default_rng(5))
    rng = np.random.default_rng(5)
    u = rng.uniform(0, c.width, 100)
    v = rng.uniform(0, c.height, 100)
    d = rng.uniform(1, 80, 100)
    xyz = c.unproject(u, v, d)
    assert xyz.shape == (100, 3)
    back = oracles.project_points(xyz, c.lidar_to_image)
    np.testing.assert_allclose(back[:, 0], u, atol=5e-3)
    np.testing.assert_allclose(back[:, 1], v, atol=5e-3)
    np.testing.assert_allclose(back[:, 2], d, atol=1e-4)


def test_camera_yaw_moves_points_across_the_image():
    # turning the camera left (+yaw about LiDAR z) moves a point straight ahead to the right
    base = make_calib()
    T = base.lidar_to_cam.copy()
    T[:3, :3] = T[:3, :3] @ rot_z(-0.1)  # camera frame = R_cam * R_z(-yaw) * lidar
    turned = fnp.Calib(base.K, T, base.width, base.height)
    p = np.array([[30.0, 0.0, 0.0]], np.float32)
    assert fnp.project_points(p, turned)[0, 0] > fnp.project_points(p, base)[0, 0]


# ---- errors (synthetic) -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"K": np.eye(2)}, r"K: expected shape \(3, 3\), got \(2, 2\)"),
        ({"K": [[1, 0, 0], [0, np.nan, 0], [0, 0, 1]]}, r"K: expected finite values, got"),
        ({"K": [[1, 0, 0], [0, np.inf, 0], [0, 0, 1]]}, r"K: expected finite values, got"),
        ({"K": np.diag([700.0, 0.0, 1.0])}, r"K: expected invertible intrinsics, got"),
        ({"K": np.ones((3, 3))}, r"K: expected invertible intrinsics, got"),
        ({"lidar_to_cam": np.eye(3)}, r"lidar_to_cam: expected shape \(4, 4\), got \(3, 3\)"),
        ({"lidar_to_cam": np.full((4, 4), np.nan)}, r"lidar_to_cam: expected finite values"),
        (
            {"lidar_to_cam": np.diag([1.0, 1.0, 1.0, 2.0])},
            r"lidar_to_cam: expected last row \[0, 0, 0, 1\], got \[0.0, 0.0, 0.0, 2.0\]",
        ),
        (
            {"lidar_to_cam": np.diag([1.0, 0.0, 1.0, 1.0])},
            r"lidar_to_cam: expected an invertible rotation block, got a singular one",
        ),
        ({"width": 0}, r"width: expected a positive integer pixel count, got 0"),
        ({"width": -5}, r"width: expected a positive integer pixel count, got -5"),
        ({"width": 100.5}, r"width: expected a positive integer pixel count, got 100.5"),
        ({"height": 0}, r"height: expected a positive integer pixel count, got 0"),
        ({"height": "375"}, r"height: expected a positive integer pixel count, got '375'"),
    ],
)
def test_calib_errors(kwargs, match):
    args = {"K": _k(), "lidar_to_cam": np.eye(4), "width": 1242, "height": 375} | kwargs
    with pytest.raises(ValueError, match=match):
        fnp.Calib(**args)


def test_from_projection_errors():
    with pytest.raises(ValueError, match=r"P: expected shape \(3, 4\), got \(3, 3\)"):
        fnp.Calib.from_projection(np.eye(3), np.eye(4), 10, 10)
    bad = np.zeros((3, 4))
    bad[:, :3] = _k()
    bad[0, 3] = np.inf
    with pytest.raises(ValueError, match=r"P: expected finite values"):
        fnp.Calib.from_projection(bad, np.eye(4), 10, 10)
    with pytest.raises(ValueError, match=r"lidar_to_rect: expected shape \(4, 4\), got \(3, 4\)"):
        fnp.Calib.from_projection(np.column_stack([_k(), np.zeros(3)]), np.eye(4)[:3], 10, 10)


@pytest.mark.parametrize("entries", [((0, 0), 1e200), ((0, 1), -1e308), ((2, 2), 1e155)])
def test_a_huge_rotation_is_an_error_not_a_numpy_warning(entries):
    """A rotation block with huge finite entries overflows R^T R: the check says what it got,
    and numpy's overflow warnings do not leak to the user's stderr beside it."""
    import warnings

    (i, j), v = entries
    T = np.eye(4)
    T[i, j] = v
    K = np.array([[700.0, 0, 600], [0, 700, 180], [0, 0, 1]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="lidar_to_cam"):
            fnp.Calib(K, T, 1242, 375)


def test_rotation_error_of_a_rotation_a_scale_and_an_overflow():
    from fnp.calib import rotation_error

    off, det = rotation_error(rot_z(0.3))
    assert off < 1e-12 and abs(det - 1) < 1e-12
    off, det = rotation_error(2 * np.eye(3))
    assert abs(off - 3) < 1e-12 and abs(det - 8) < 1e-12
    off, det = rotation_error(np.diag([1e200, 1.0, 1.0]))
    assert off == np.inf
    # an overflowed determinant keeps its sign (a huge reflection is not a rotation)
    off, det = rotation_error(np.diag([-1e200, 1e200, 1e200]))
    assert off == np.inf and det == -np.inf

"""Multi-sweep nuScenes clouds (fnp.data.sweeps) from the sweeps lists of all three
nuScenes info formats.

The shared nuScenes sample has no sweeps, so the fixtures are made from what it
has: the real keyframe cloud is moved by a known ego motion into a previous
sensor pose and written as a sweep file; each format's sweep entry describes that
motion its own way (mmdetection3d v1.x poses + lidar2sensor, 0.x sensor2lidar,
OpenPCDet transform_matrix). Stacked, the sweep must land back on the keyframe
points with its time lag.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from test_infos import to_mmdet3d_v0, to_openpcdet

from fnp.data import infos, nuscenes
from fnp.data.sweeps import Sweep, stack_sweeps

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
NUSC_DIR = DATA / "nuscenes" / "mmdetection3d"
NUSC_INFO = NUSC_DIR / "n015-2018-07-24-11-22-45+0800.pkl"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA}")

LAG = 0.05  # s: one 20 Hz sweep earlier


def _rot_z(t: float) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]
    return T


@pytest.fixture
def world(tmp_path: Path):
    """A data root with the real keyframe and one synthetic previous sweep."""
    d = pickle.loads(NUSC_INFO.read_bytes())["data_list"][0]
    (tmp_path / "samples" / "LIDAR_TOP").mkdir(parents=True)
    (tmp_path / "sweeps" / "LIDAR_TOP").mkdir(parents=True)
    key_file = NUSC_DIR / "samples" / "LIDAR_TOP" / d["lidar_points"]["lidar_path"]
    (tmp_path / "samples" / "LIDAR_TOP" / key_file.name).symlink_to(key_file)
    for cam in nuscenes.CAMERAS:
        (tmp_path / "samples" / cam).mkdir()
    l2e, e2g = np.array(d["lidar_points"]["lidar2ego"]), np.array(d["ego2global"])
    motion = np.eye(4)
    motion[:3, 3] = [-0.61, 0.03, 0.01]  # the ego was 0.6 m behind, turning slightly
    e2g_sweep = e2g @ motion @ _rot_z(-0.012)
    s2l = np.linalg.inv(e2g @ l2e) @ e2g_sweep @ l2e  # sweep LiDAR -> keyframe LiDAR
    key = nuscenes.read_pcd_bin(key_file)
    xyz = (key[:, :3].astype(np.float64) - s2l[:3, 3]) @ s2l[:3, :3]  # inverse transform
    sweep_pts = np.concatenate([xyz.astype(np.float32), key[:, 3:]], axis=1)
    sweep_pts.tofile(tmp_path / "sweeps" / "LIDAR_TOP" / "prev.pcd.bin")
    return d, key, sweep_pts, s2l, e2g_sweep, tmp_path


def _formats(world) -> dict[str, list[nuscenes.NuScenesSample]]:
    d, _, _, s2l, e2g_sweep, root = world
    l2e = np.array(d["lidar_points"]["lidar2ego"])
    v1 = dict(d)
    v1["lidar_sweeps"] = [
        {
            "timestamp": d["timestamp"] - LAG,
            "ego2global": e2g_sweep.tolist(),
            "sample_data_token": "sw1",
            "lidar_points": {
                "lidar_path": "./data/nuscenes/sweeps/LIDAR_TOP/prev.pcd.bin",
                "lidar2ego": l2e.tolist(),
                "lidar2sensor": np.linalg.inv(s2l).astype(np.float32),
            },
        }
    ]
    pc = to_openpcdet(d)
    key_rel = pc["lidar_path"]
    # OpenPCDet pads a short chain to max_sweeps - 1 by repeating the last sweep
    sw = {
        "lidar_path": "sweeps/LIDAR_TOP/prev.pcd.bin",
        "sample_data_token": "sw1",
        "transform_matrix": s2l,
        "global_from_car": e2g_sweep,
        "car_from_current": l2e,
        "time_lag": LAG,
    }
    pc["sweeps"] = [sw] * 9
    v0 = to_mmdet3d_v0(d)
    v0["sweeps"] = [
        {
            "data_path": "./data/nuscenes/sweeps/LIDAR_TOP/prev.pcd.bin",
            "type": "lidar",
            "sample_data_token": "sw1",
            "sensor2lidar_rotation": s2l[:3, :3],
            "sensor2lidar_translation": s2l[:3, 3],
            "timestamp": v0["timestamp"] - int(LAG * 1e6),
        }
    ]
    info_v1 = {"metainfo": {"categories": {c: i for i, c in enumerate(nuscenes.CLASSES)}}, "data_list": [v1]}
    p = root / "i.pkl"
    out = {
        "mmdet3d-v1": infos.read_nuscenes_infos(p, info=info_v1),
        "openpcdet": infos.read_nuscenes_infos(p, info=[pc]),
        "mmdet3d-v0": infos.read_nuscenes_infos(p, info={"infos": [v0], "metadata": {}}),
    }
    assert key_rel.startswith("samples/")
    return out


def test_every_format_stacks_the_sweep_onto_the_keyframe(world) -> None:
    d, key, sweep_pts, s2l, _, _ = world
    close = (np.abs(sweep_pts[:, 0]) < 1) & (np.abs(sweep_pts[:, 1]) < 1)
    assert close.any()  # the fixture exercises the close-point filter
    for name, (sample,) in _formats(world).items():
        np.testing.assert_allclose(sample.sweeps[0].sensor2lidar, s2l, atol=1e-9, err_msg=name)
        assert abs(sample.sweeps[0].time_lag - LAG) < 1e-6, name
        fr, stack = nuscenes.load_sample(sample, sweeps=9)
        assert stack is not None and stack.used == 1 and stack.missing == (), name
        n0 = len(key)
        assert fr.points.shape == (n0 + int((~close).sum()), 5), name
        np.testing.assert_array_equal(fr.points[:n0, :4], key[:, :4])
        assert (fr.points[:n0, 4] == 0).all()  # keyframe time lag 0, ring replaced
        moved = fr.points[n0:]
        np.testing.assert_allclose(moved[:, :3], key[~close, :3], atol=2e-4, err_msg=name)
        np.testing.assert_array_equal(moved[:, 3], key[~close, 3])
        np.testing.assert_allclose(moved[:, 4], LAG, atol=1e-6)
        if name == "openpcdet":
            assert stack.duplicates == 8  # the padding repeats are not stacked again


def test_v1_lidar2sensor_fallback_agrees(world) -> None:
    """Without the sweep poses, v1.x falls back to inv(lidar2sensor) (float32)."""
    d, _, _, s2l, _, root = world
    v1 = dict(d)
    v1["lidar_sweeps"] = [
        {
            "timestamp": d["timestamp"] - LAG,
            "lidar_points": {
                "lidar_path": "sweeps/LIDAR_TOP/prev.pcd.bin",
                "lidar2sensor": np.linalg.inv(s2l).astype(np.float32),
            },
        }
    ]
    (s,) = infos.read_nuscenes_infos(root / "i.pkl", info={"metainfo": {}, "data_list": [v1]})
    np.testing.assert_allclose(s.sweeps[0].sensor2lidar, s2l, atol=1e-4)


def test_missing_sweep_file(world) -> None:
    *_, root = world
    (root / "sweeps" / "LIDAR_TOP" / "prev.pcd.bin").unlink()
    (sample,) = _formats(world)["openpcdet"]
    with pytest.raises(FileNotFoundError, match=r"prev\.pcd\.bin.*--skip-missing"):
        nuscenes.load_sample(sample, sweeps=3)
    fr, stack = nuscenes.load_sample(sample, sweeps=3, skip_missing=True)
    assert stack.missing == (root / "sweeps" / "LIDAR_TOP" / "prev.pcd.bin",) and stack.used == 0
    assert len(fr.points) == 34688
    # sweeps=0 never touches the sweep files
    assert nuscenes.load_sample(sample)[0].points.shape == (34688, 5)


def test_stack_limits_and_errors(tmp_path: Path) -> None:
    pts = np.array([[5, 5, 0, 1, 0], [0.5, 0.2, 0, 1, 0], [-3, 9, 1, 2, 0]], np.float32)
    files = []
    for k in range(3):
        f = tmp_path / f"s{k}.bin"
        (pts + [k, 0, 0, 0, 0]).astype(np.float32).tofile(f)
        files.append(Sweep(f, np.eye(4), 0.05 * (k + 1)))
    key = np.zeros((2, 5), np.float32)
    st = stack_sweeps(key, None, files, 2)
    assert st.used == 2 and st.points.shape == (2 + 3 + 2, 5)  # sweep 0 drops its close point
    np.testing.assert_allclose(sorted(set(st.points[:, 4].round(3))), [0, 0.05, 0.1])
    assert stack_sweeps(key, None, files, 10).used == 3  # fewer listed: all of them
    assert stack_sweeps(key, None, files, 1, close_radius=0).points.shape == (5, 5)
    with pytest.raises(ValueError, match="n >= 0"):
        stack_sweeps(key, None, files, -1)
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        Sweep(tmp_path / "x", np.eye(3), 0.0)
    (tmp_path / "bad.bin").write_bytes(b"\x00" * 21)
    with pytest.raises(ValueError, match="bad.bin: 21 bytes"):
        stack_sweeps(key, None, [Sweep(tmp_path / "bad.bin", np.eye(4), 0.1)], 1)


def _rz4(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [1.0, -2.0, 0.3]
    return T


@pytest.mark.parametrize("bad", ["scaled", "reflected", "sheared", "last row", "lag", "nan lag"])
def test_sweep_transforms_are_checked_like_the_keyframe(tmp_path: Path, bad: str) -> None:
    """Issue 27 item 9: a scaled or reflected sweep transform, or a lag of 1e9 s."""
    T, lag = _rz4(0.3), 0.05
    Sweep(tmp_path / "ok.bin", T, lag)  # a rigid one passes
    if bad == "scaled":
        T[:3, :3] *= 5.0
    elif bad == "reflected":
        T[:, 1] *= -1.0
    elif bad == "sheared":
        T[0, 1] += 0.2
    elif bad == "last row":
        T[3, 0] = 0.5
    elif bad == "lag":
        lag = 1e9
    else:
        lag = float("nan")
    with pytest.raises(ValueError, match="not a rigid transform|time_lag must be finite and within"):
        Sweep(tmp_path / "x.bin", T, lag)

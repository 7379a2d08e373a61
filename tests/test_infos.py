"""Info-file readers (fnp.data.infos / openpcdet / mmdet3d) and the shared .bin reader.

Real fixtures from ../shared/data: OpenPCDet KITTI infos (000000-000005),
mmdetection3d v1.x KITTI (000008) and nuScenes (one keyframe). The shared data
has no OpenPCDet nuScenes, mmdetection3d 0.x nuScenes or 0.x KITTI infos: those
are built here from the real ones, field by field, following the layouts the
frameworks' converters write (OpenPCDet ``fill_trainval_infos``, mmdetection3d
``_fill_trainval_infos`` / ``get_kitti_image_info``), and must read back to the
same records.
"""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fnp.data import infos, kitti, nuscenes
from fnp.data.pointcloud import read_points_bin

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA}")
AVOD = DATA / "kitti" / "avod"
PCDET_KITTI = DATA / "kitti" / "OpenPCDet" / "kitti_infos_train.pkl"
MMDET_KITTI = DATA / "kitti" / "mmdetection3d" / "000008.pkl"
NUSC_DIR = DATA / "nuscenes" / "mmdetection3d"
NUSC_INFO = NUSC_DIR / "n015-2018-07-24-11-22-45+0800.pkl"


# ---- .bin reader ---------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(n=st.integers(0, 50), extra=st.integers(1, 19), feats=st.sampled_from([4, 5]))
def test_bin_reader_rejects_partial_records(tmp_path_factory, n: int, extra: int, feats: int) -> None:
    """Every size that is not a whole number of records is an error naming the file
    and its size, including those whose float count divides (e.g. 4n + 4 extra bytes
    for 5 features)."""
    if extra % (4 * feats) == 0:
        return
    p = tmp_path_factory.mktemp("bin") / "x.bin"
    p.write_bytes(np.zeros(n * feats, "<f4").tobytes() + b"\x01" * extra)
    size = n * feats * 4 + extra
    with pytest.raises(ValueError, match=rf"x\.bin: {size} bytes is not a whole number of {4 * feats}-byte"):
        read_points_bin(p, feats)


def test_bin_reader_examples_from_the_probe(tmp_path: Path) -> None:
    p = tmp_path / "v.bin"
    p.write_bytes(b"\x00" * 1_000_003)  # 250 000 floats: 62 500 "points" by a float count
    with pytest.raises(ValueError, match="1000003 bytes"):
        kitti.read_velodyne(p)
    for extra in (1, 2, 3):
        p.write_bytes(b"\x00" * (20_000 + extra))
        with pytest.raises(ValueError, match=f"{20_000 + extra} bytes"):
            nuscenes.read_pcd_bin(p)
    p.write_bytes(np.arange(10, dtype="<f4").tobytes())
    np.testing.assert_array_equal(nuscenes.read_pcd_bin(p), np.arange(10, dtype=np.float32).reshape(2, 5))
    with pytest.raises(FileNotFoundError, match="nope.bin"):
        read_points_bin(tmp_path / "nope.bin", 4)


# ---- format detection and errors -----------------------------------------------------------


def test_unknown_and_malformed_infos(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="expected an OpenPCDet or mmdetection3d info file"):
        infos.info_format({"frames": []}, "f.pkl")
    with pytest.raises(ValueError, match=r"\(empty\)"):
        infos.info_format([], "f.pkl")
    with pytest.raises(ValueError, match="not a known format"):
        infos.info_format([{"a": 1}], "f.pkl")
    with pytest.raises(ValueError, match="dataset 'waymo'"):
        infos.info_format({"metainfo": {"dataset": "waymo"}, "data_list": []}, "f.pkl")
    p = tmp_path / "bad.pkl"
    p.write_bytes(b"\x80\x04garbage")
    with pytest.raises(ValueError, match=r"bad.pkl: not a readable info file \(truncated or corrupt\?\)"):
        infos.load_info_file(p)
    with pytest.raises(FileNotFoundError, match="nope.pkl"):
        infos.load_info_file(tmp_path / "nope.pkl")
    # a missing key names the file, the entry and the key
    with pytest.raises(ValueError, match=r"bad.pkl: entry 0 has no 'calib'"):
        infos.read_kitti_infos(p, info=[{"point_cloud": {"lidar_idx": "000000"}, "image": {}}])


# ---- OpenPCDet KITTI (real fixture) --------------------------------------------------------


@needs_data
def test_openpcdet_kitti_fixture_matches_label_files() -> None:
    raw = pickle.loads(PCDET_KITTI.read_bytes())
    got = infos.read_kitti_infos(PCDET_KITTI)
    assert infos.info_format(raw) == "openpcdet-kitti"
    assert [g.frame_id for g in got] == [f"{i:06d}" for i in range(6)]
    for g, r in zip(got, raw, strict=True):
        lab = g.labels
        assert lab is not None
        # the LiDAR boxes recomputed from the camera columns = OpenPCDet's gt_boxes_lidar
        np.testing.assert_allclose(lab.boxes_3d, r["annos"]["gt_boxes_lidar"], atol=1e-5)
        np.testing.assert_array_equal(lab.difficulty, r["annos"]["difficulty"])
        # and = the label file of the same frame read with its calib file
        fid = g.frame_id
        ref = kitti.read_labels(
            AVOD / "training" / "label_2" / f"{fid}.txt", AVOD / "training" / "calib" / f"{fid}.txt"
        )
        assert lab.names == ref.names
        np.testing.assert_allclose(lab.boxes_3d, ref.boxes_3d, atol=1e-4)
        np.testing.assert_allclose(lab.boxes2d, ref.boxes2d, atol=1e-2)
        np.testing.assert_allclose(
            g.kitti_calib.lidar_to_rect,
            kitti.read_calib(AVOD / "training" / "calib" / f"{fid}.txt").lidar_to_rect,
            atol=1e-6,
        )
        assert g.image_shape == tuple(r["image"]["image_shape"])
        np.testing.assert_array_equal(g.num_points_in_gt, r["annos"]["num_points_in_gt"])


@needs_data
def test_mmdet3d_v0_kitti_built_from_the_openpcdet_fixture(tmp_path: Path) -> None:
    """mmdetection3d 0.x KITTI layout (``get_kitti_image_info``): int image_idx,
    velodyne_path, P0..P3 / R0_rect / Tr_velo_to_cam / Tr_imu_to_velo as 4x4, annos
    with int occluded, zero scores, group_ids and no gt_boxes_lidar."""
    raw = pickle.loads(PCDET_KITTI.read_bytes())
    v0 = []
    for r in raw:
        a = {k: v for k, v in r["annos"].items() if k != "gt_boxes_lidar"}
        a["occluded"] = a["occluded"].astype(np.int64)
        a["score"] = np.zeros(len(a["name"]))
        a["group_ids"] = np.arange(len(a["name"]), dtype=np.int32)
        c = r["calib"]
        v0.append(
            {
                "image": {
                    "image_idx": int(r["image"]["image_idx"]),
                    "image_shape": r["image"]["image_shape"],
                    "image_path": f"training/image_2/{r['image']['image_idx']}.png",
                },
                "point_cloud": {
                    "num_features": 4,
                    "velodyne_path": f"training/velodyne/{r['image']['image_idx']}.bin",
                },
                "calib": {
                    "P0": c["P2"],
                    "P1": c["P2"],
                    "P2": c["P2"],
                    "P3": c["P2"],
                    "R0_rect": c["R0_rect"].astype(np.float64),
                    "Tr_velo_to_cam": c["Tr_velo_to_cam"],
                    "Tr_imu_to_velo": np.eye(4),
                },
                "annos": a,
            }
        )
    p = tmp_path / "kitti_infos_train.pkl"
    p.write_bytes(pickle.dumps(v0))
    assert infos.info_format(v0) == "mmdet3d-v0-kitti"
    got, want = infos.read_kitti_infos(p), infos.read_kitti_infos(PCDET_KITTI)
    for g, w in zip(got, want, strict=True):
        assert g.frame_id == w.frame_id and g.labels.names == w.labels.names
        np.testing.assert_allclose(g.labels.boxes_3d, w.labels.boxes_3d, atol=1e-9)
        assert g.lidar_path.endswith(f"{g.frame_id}.bin")


# ---- mmdetection3d v1.x KITTI (real fixture) -----------------------------------------------


@needs_data
def test_mmdet3d_v1_kitti_fixture_is_read_as_kitti() -> None:
    """The v1.x KITTI info (older demo layout: sample_id, metainfo {'DATASET': 'KITTI'})
    is KITTI, not nuScenes; its instances are the label file's objects."""
    assert infos.info_format(pickle.loads(MMDET_KITTI.read_bytes())) == "mmdet3d-v1-kitti"
    (g,) = infos.read_kitti_infos(MMDET_KITTI)
    assert g.frame_id == "000008" and g.image_shape == (375, 1242)
    ref = kitti.read_labels(
        AVOD / "training" / "label_2" / "000008.txt", AVOD / "training" / "calib" / "000008.txt"
    )
    assert g.labels.names == ref.names  # DontCare (label -1) included
    np.testing.assert_array_equal(g.labels.has_3d, ref.has_3d)
    np.testing.assert_allclose(g.labels.boxes_3d, ref.boxes_3d, atol=2e-3)
    np.testing.assert_allclose(
        g.kitti_calib.P2, kitti.read_calib(AVOD / "training" / "calib" / "000008.txt").P2, atol=1e-3
    )
    with pytest.raises(ValueError, match="mmdet3d-v1-kitti info file, expected a nuScenes one"):
        infos.read_nuscenes_infos(MMDET_KITTI)
    with pytest.raises(ValueError, match="openpcdet-kitti info file, expected a nuScenes one"):
        infos.load_info_frame(PCDET_KITTI)


# ---- nuScenes: v1.x (real) and the two formats built from it -------------------------------


def to_openpcdet(d: dict, with_cam: bool = True) -> dict:
    """An OpenPCDet nuScenes info entry (``fill_trainval_infos``) for a v1.x entry."""
    inst = d["instances"]
    names = [nuscenes.CLASSES[i["bbox_label_3d"]] if i["bbox_label_3d"] >= 0 else "ignore" for i in inst]
    vel = np.array([i.get("velocity", [np.nan, np.nan]) for i in inst], dtype=np.float64)
    gt = np.concatenate([np.array([i["bbox_3d"] for i in inst]), vel], axis=1)
    e = {
        "lidar_path": f"samples/LIDAR_TOP/{d['lidar_points']['lidar_path']}",
        "cam_front_path": f"samples/CAM_FRONT/{Path(d['images']['CAM_FRONT']['img_path']).name}",
        "cam_intrinsic": np.array(d["images"]["CAM_FRONT"]["cam2img"]),
        "token": d["token"],
        "sweeps": [],
        "ref_from_car": np.linalg.inv(np.array(d["lidar_points"]["lidar2ego"])),
        "car_from_global": np.linalg.inv(np.array(d["ego2global"])),
        "timestamp": d["timestamp"],
        "gt_boxes": gt,
        "gt_boxes_velocity": np.concatenate([vel, np.zeros((len(vel), 1))], axis=1),
        "gt_names": np.array(names),
        "gt_boxes_token": np.array([f"t{k}" for k in range(len(inst))]),
        "num_lidar_pts": np.array([i["num_lidar_pts"] for i in inst]),
        "num_radar_pts": np.array([i["num_radar_pts"] for i in inst]),
    }
    if with_cam:
        e["cams"] = {}
        for cam, im in d["images"].items():
            s2l = np.linalg.inv(np.array(im["lidar2cam"]))
            e["cams"][cam] = {
                "data_path": f"samples/{cam}/{Path(im['img_path']).name}",
                "type": cam,
                "sensor2lidar_rotation": s2l[:3, :3],
                "sensor2lidar_translation": s2l[:3, 3],
                "camera_intrinsics": np.array(im["cam2img"]),
            }
    return e


def quat_wxyz(R: np.ndarray) -> list[float]:
    """(w, x, y, z) of a rotation matrix (Shepperd's method, w >= 0 branch is enough here)."""
    w = math.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    if w > 1e-6:
        return [
            w,
            (R[2, 1] - R[1, 2]) / (4 * w),
            (R[0, 2] - R[2, 0]) / (4 * w),
            (R[1, 0] - R[0, 1]) / (4 * w),
        ]
    x = math.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2
    return [(R[2, 1] - R[1, 2]) / (4 * x), x, (R[0, 1] + R[1, 0]) / (4 * x), (R[0, 2] + R[2, 0]) / (4 * x)]


def to_mmdet3d_v0(d: dict, legacy: bool = False) -> dict:
    """An mmdetection3d 0.x nuScenes entry (``_fill_trainval_infos``) for a v1.x entry;
    ``legacy`` writes the <= 0.18.1 box convention and no num_features key."""
    inst = d["instances"]
    l2e, e2g = np.array(d["lidar_points"]["lidar2ego"]), np.array(d["ego2global"])
    gt = np.array([i["bbox_3d"] for i in inst], dtype=np.float64)
    if legacy:
        yaw_old = -gt[:, 6] - np.pi / 2
        gt = np.concatenate([gt[:, :3], gt[:, [4, 3, 5]], yaw_old[:, None]], axis=1)
    e = {
        "lidar_path": f"./data/nuscenes/samples/LIDAR_TOP/{d['lidar_points']['lidar_path']}",
        "token": d["token"],
        "sweeps": [],
        "cams": {},
        "lidar2ego_translation": l2e[:3, 3].tolist(),
        "lidar2ego_rotation": quat_wxyz(l2e[:3, :3]),
        "ego2global_translation": e2g[:3, 3].tolist(),
        "ego2global_rotation": quat_wxyz(e2g[:3, :3]),
        "timestamp": int(round(d["timestamp"] * 1e6)),
        "gt_boxes": gt,
        "gt_names": np.array(
            [
                nuscenes.CLASSES[i["bbox_label_3d"]] if i["bbox_label_3d"] >= 0 else "movable_object.debris"
                for i in inst
            ]
        ),
        "gt_velocity": np.array([i.get("velocity", [np.nan, np.nan]) for i in inst], dtype=np.float64),
        "num_lidar_pts": np.array([i["num_lidar_pts"] for i in inst]),
        "num_radar_pts": np.array([i["num_radar_pts"] for i in inst]),
        "valid_flag": np.array([bool(i["bbox_3d_isvalid"]) for i in inst]),
    }
    if not legacy:
        e["num_features"] = 5
    for cam, im in d["images"].items():
        s2l = np.linalg.inv(np.array(im["lidar2cam"]))
        e["cams"][cam] = {
            "data_path": f"./data/nuscenes/samples/{cam}/{Path(im['img_path']).name}",
            "type": cam,
            "sensor2lidar_rotation": s2l[:3, :3],
            "sensor2lidar_translation": s2l[:3, 3],
            "cam_intrinsic": np.array(im["cam2img"]),
            "timestamp": int(im["timestamp"] * 1e6),
        }
    return e


def assert_same_sample(a: nuscenes.NuScenesSample, b: nuscenes.NuScenesSample, atol: float = 1e-6) -> None:
    assert a.token == b.token and a.lidar_path == b.lidar_path
    np.testing.assert_allclose(a.lidar2ego, b.lidar2ego, atol=atol)
    np.testing.assert_allclose(a.ego2global, b.ego2global, atol=1e-5)
    np.testing.assert_allclose(a.boxes[:, :6], b.boxes[:, :6], atol=atol)
    d = (a.boxes[:, 6] - b.boxes[:, 6] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(d).max() < 1e-9
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.num_lidar_pts, b.num_lidar_pts)
    np.testing.assert_allclose(a.velocity, b.velocity, atol=atol)
    assert [c.name for c in a.cameras] == [c.name for c in b.cameras]
    for ca, cb in zip(a.cameras, b.cameras, strict=True):
        assert ca.image_path == cb.image_path
        np.testing.assert_allclose(ca.lidar2cam, cb.lidar2cam, atol=1e-9)
        np.testing.assert_allclose(ca.K, cb.K)
    assert abs(a.timestamp - b.timestamp) < 1e-6


@needs_data
def test_nuscenes_v1_fixture() -> None:
    (s,) = infos.read_nuscenes_infos(NUSC_INFO)
    assert s.info_format == "mmdet3d-v1-nuscenes" and s.token == "ca9a282c9e77460f8360f564131a8af5"
    assert s.lidar_path.is_file() and all(c.image_path.is_file() for c in s.cameras)
    assert len(s.cameras) == 6 and len(s.boxes) == 69 and s.sweeps == []
    fr, stack = nuscenes.load_sample(s)
    assert stack is None and fr.points.shape == (34688, 5) and len(fr.cam_boxes) == 84
    # the JSON export reads to the same sample
    assert_same_sample(infos.read_nuscenes_infos(NUSC_INFO.with_suffix(".json"))[0], s)


@needs_data
@pytest.mark.parametrize("with_cam", [True, False])
def test_openpcdet_nuscenes_built_from_the_fixture(tmp_path: Path, with_cam: bool) -> None:
    d = pickle.loads(NUSC_INFO.read_bytes())["data_list"][0]
    p = NUSC_DIR / "__never_written__.pkl"  # paths resolve against the fixture's folder
    (want,) = infos.read_nuscenes_infos(NUSC_INFO)
    (got,) = infos.read_nuscenes_infos(p, info=[to_openpcdet(d, with_cam)])
    assert got.info_format == "openpcdet-nuscenes"
    if with_cam:
        assert_same_sample(got, want)
    else:
        assert got.cameras == []
    fr, _ = nuscenes.load_sample(got)
    assert fr.points.shape == (34688, 5)


@needs_data
@pytest.mark.parametrize("legacy", [False, True])
def test_mmdet3d_v0_nuscenes_built_from_the_fixture(tmp_path: Path, legacy: bool) -> None:
    d = pickle.loads(NUSC_INFO.read_bytes())["data_list"][0]
    info = {"infos": [to_mmdet3d_v0(d, legacy)], "metadata": {"version": "v1.0-mini"}}
    p = tmp_path / "nuscenes_infos_val.pkl"
    p.write_bytes(pickle.dumps(info))
    (want,) = infos.read_nuscenes_infos(NUSC_INFO)
    (got,) = infos.read_nuscenes_infos(p, data_root=NUSC_DIR)
    assert got.info_format == "mmdet3d-v0-nuscenes"
    assert_same_sample(got, want, atol=1e-6)
    # forcing the wrong convention is visible (w and l swap)
    (wrong,) = infos.read_nuscenes_infos(p, data_root=NUSC_DIR, legacy_boxes=not legacy)
    assert not np.allclose(wrong.boxes[:, 3:5], want.boxes[:, 3:5])


def test_resolve_data_path() -> None:
    r = Path("/data/nus")
    f = nuscenes.resolve_data_path
    assert f(r, "./data/nuscenes/sweeps/LIDAR_TOP/a.pcd.bin", "x") == r / "sweeps/LIDAR_TOP/a.pcd.bin"
    assert f(r, "samples/CAM_FRONT/b.jpg", "x") == r / "samples/CAM_FRONT/b.jpg"
    assert f(r, "c.pcd.bin", "samples/LIDAR_TOP") == r / "samples/LIDAR_TOP/c.pcd.bin"
    # an absolute path elsewhere (no samples/ or sweeps/ in it) leaves the root: refused (issue 27)
    with pytest.raises(ValueError, match="lies outside the data root"):
        f(r, "/abs/elsewhere/d.bin", "samples/LIDAR_TOP")


@settings(max_examples=20, deadline=None)
@given(n=st.integers(0, 40), feats=st.sampled_from([4, 5]), extra=st.integers(0, 3))
def test_bin_reader_mmap_equals_read(tmp_path_factory, n: int, feats: int, extra: int) -> None:
    """``mmap=True`` gives the same points (read-only, over the file) and the same errors."""
    d = tmp_path_factory.mktemp("bin")
    p = d / "x.bin"
    data = np.random.default_rng(n).normal(size=(n, feats)).astype("<f4")
    p.write_bytes(data.tobytes() + b"\x01" * extra)
    if extra:
        for mm in (False, True):
            with pytest.raises(ValueError, match="bytes is not a whole number"):
                read_points_bin(p, feats, mmap=mm)
        return
    got = read_points_bin(p, feats, mmap=True)
    np.testing.assert_array_equal(got, read_points_bin(p, feats))
    assert got.shape == (n, feats) and got.dtype == np.float32
    if n:
        assert not got.flags.writeable  # a view of the file: never written through
    for mm in (False, True):
        with pytest.raises(FileNotFoundError, match="not found"):
            read_points_bin(d, feats, mmap=mm)  # a folder
        with pytest.raises(FileNotFoundError, match="nope.bin"):
            read_points_bin(d / "nope.bin", feats, mmap=mm)

"""fnp infos (fnp.data.make_infos): the info files OpenPCDet / mmdetection3d write, made from the
KITTI folders and a nuScenes devkit dataroot, checked against those frameworks' own info files in
../shared/data (skipped where the data is absent) and read back with fnp's readers."""

from __future__ import annotations

import contextlib
import io
import pickle
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fnp import cli
from fnp.data import infos, make_infos, nuscenes
from fnp.data.devkit import Dataroot

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
AVOD = DATA / "kitti" / "avod"
PCDET = DATA / "kitti" / "OpenPCDet" / "kitti_infos_train.pkl"
MMDET_KITTI = DATA / "kitti" / "mmdetection3d" / "000008.pkl"
SCENE = DATA / "nuscenes" / "scene-0523"
NUSC_FIXTURE = DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800.pkl"
needs_kitti = pytest.mark.skipif(not PCDET.is_file(), reason=f"KITTI data not found at {DATA}")
needs_scene = pytest.mark.skipif(not (SCENE / "v1.0-trainval").is_dir(), reason=f"no dataroot at {SCENE}")
SIX = [f"{i:06d}" for i in range(6)]


def run_cli(*argv: str) -> tuple[int, str, str]:
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        rc = cli.main(list(argv))
    return rc, o.getvalue(), e.getvalue()


def load(p: Path) -> Any:
    with p.open("rb") as f:
        return pickle.load(f)  # noqa: S301 - files these tests wrote or the shared fixtures


def assert_same(ref: Any, got: Any, path: str = "", exact: tuple[str, ...] = ()) -> None:
    """Same keys and types; arrays of the same dtype and shape; floats to 1e-4; the fields
    named in ``exact`` (and every non-float) equal."""
    if isinstance(ref, dict):
        assert isinstance(got, dict) and list(ref) == list(got), f"{path}: keys {list(ref)} != {list(got)}"
        for k in ref:
            assert_same(ref[k], got[k], f"{path}.{k}", exact)
    elif isinstance(ref, np.ndarray):
        assert isinstance(got, np.ndarray), f"{path}: {type(got)}"
        assert (ref.dtype, ref.shape) == (got.dtype, got.shape), \
            f"{path}: {ref.dtype}{ref.shape} vs {got.dtype}{got.shape}"
        if ref.dtype.kind == "f" and path.rsplit(".", 1)[-1] not in exact:
            np.testing.assert_allclose(got, ref, atol=1e-4, err_msg=path)
        else:
            np.testing.assert_array_equal(got, ref, err_msg=path)
    elif isinstance(ref, list) and ref and isinstance(ref[0], dict | list):
        assert len(ref) == len(got), f"{path}: {len(ref)} != {len(got)} items"
        for i, (a, b) in enumerate(zip(ref, got, strict=True)):
            assert_same(a, b, f"{path}[{i}]", exact)
    elif isinstance(ref, float | list):
        np.testing.assert_allclose(np.asarray(got, float), np.asarray(ref, float), atol=1e-4, err_msg=path)
    else:
        assert type(ref) is type(got) and ref == got, f"{path}: {ref!r} != {got!r}"


# ---- KITTI --------------------------------------------------------------------------------


@needs_kitti
def test_kitti_openpcdet_equals_openpcdets_own_infos(tmp_path: Path) -> None:
    out = tmp_path / "kitti_infos_train.pkl"
    rc, so, err = run_cli("infos", "--kitti", str(AVOD), "--frames", *SIX, "--format", "openpcdet",
                          "--out", str(out))
    assert rc == 0, err
    assert "6 frames" in so
    ref, got = load(PCDET), load(out)
    assert isinstance(got, list) and len(got) == 6
    # every key, dtype and shape; names / difficulty / num_points_in_gt / index exact, floats 1e-4
    assert_same(ref, got, exact=("difficulty", "num_points_in_gt", "index"))
    assert [e["annos"]["num_points_in_gt"].tolist() for e in got][1] == [71, 9, 18, -1, -1, -1, -1]
    # the same written as JSON reads back to the same records
    js = tmp_path / "kitti_infos_train.json"
    assert run_cli("infos", "--kitti", str(AVOD), "--frames", *SIX, "--format", "openpcdet",
                   "--out", str(js))[0] == 0
    a, b = infos.read_kitti_infos(out), infos.read_kitti_infos(js)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x.labels.boxes_3d, y.labels.boxes_3d)
        assert x.labels.names == y.labels.names


@needs_kitti
def test_kitti_split_and_errors(tmp_path: Path) -> None:
    root = tmp_path / "kitti"
    (root / "ImageSets").mkdir(parents=True)
    (root / "ImageSets" / "mine.txt").write_text("000001\n000004\n")
    shutil.copytree(AVOD / "training", root / "training")
    rc, _, err = run_cli("infos", "--kitti", str(root), "--split", "mine", "--format", "openpcdet",
                         "--out", str(tmp_path / "s.pkl"))
    assert rc == 0, err
    assert [e["point_cloud"]["lidar_idx"] for e in load(tmp_path / "s.pkl")] == ["000001", "000004"]
    # DontCare before an object: both frameworks would misalign gt_boxes_lidar -> an error naming the file
    lab = root / "training" / "label_2" / "000001.txt"
    lines = lab.read_text().splitlines()
    lab.write_text("\n".join([lines[-1], *lines[:-1]]) + "\n")
    rc, _, err = run_cli("infos", "--kitti", str(root), "--frames", "1", "--format", "openpcdet",
                         "--out", str(tmp_path / "x.pkl"))
    assert rc == 1 and "000001.txt" in err and "DontCare" in err
    (root / "training" / "velodyne" / "000002.bin").unlink()
    rc, _, err = run_cli("infos", "--kitti", str(root), "--frames", "2", "--format", "mmdet3d",
                         "--out", str(tmp_path / "x.pkl"))
    assert rc == 1 and "000002.bin" in err
    rc, _, err = run_cli("infos", "--kitti", str(root), "--frames", "3", "--format", "mmdet3d",
                         "--out", str(tmp_path / "x.txt"))
    assert rc == 1 and ".pkl or .json" in err


@needs_kitti
def test_kitti_mmdet3d_matches_the_fixture_field_by_field(tmp_path: Path) -> None:
    out = tmp_path / "kitti_infos.pkl"
    rc, _, err = run_cli("infos", "--kitti", str(AVOD), "--frames", "8", "--format", "mmdet3d",
                         "--out", str(out))
    assert rc == 0, err
    got = load(out)
    ref = load(MMDET_KITTI)
    assert got["metainfo"]["dataset"] == "kitti" and got["metainfo"]["info_version"] == "1.1"
    assert got["metainfo"]["categories"]["Car"] == 2 and got["metainfo"]["categories"]["DontCare"] == -1
    g, r = got["data_list"][0], ref["data_list"][0]
    # the fixture predates two renames of the current converter: sample_id -> sample_idx, and
    # cam_instances added (FORMATS 3.1); every other field is compared
    assert g["sample_idx"] == r["sample_id"] == 8
    g_rest = {k: v for k, v in g.items() if k not in ("sample_idx", "cam_instances")}
    r_rest = {k: v for k, v in r.items() if k != "sample_id"}
    assert_same(r_rest, g_rest)
    assert [i["num_lidar_pts"] for i in g["instances"]] == [i["num_lidar_pts"] for i in r["instances"]]
    assert [i["difficulty"] for i in g["instances"]] == [i["difficulty"] for i in r["instances"]]
    # cam_instances.CAM2: one per object of a class, same 3D box and projected centre as the instance
    cam = g["cam_instances"]["CAM2"]
    objs = [i for i in g["instances"] if i["bbox_label"] >= 0]
    assert len(cam) == len(objs) == 6
    for c, i in zip(cam, objs, strict=True):
        np.testing.assert_allclose(c["bbox_3d"], i["bbox_3d"], atol=1e-5)
        np.testing.assert_allclose(c["center_2d"], i["center_2d"], atol=1e-3)
        x1, y1, x2, y2 = c["bbox"]
        assert 0 <= x1 < x2 <= 1242 and 0 <= y1 < y2 <= 375
        # the hull box of the projected 3D box is near the labelled 2D box
        assert np.abs(np.subtract(c["bbox"], i["bbox"])).max() < 40
    # read back by fnp's reader: the same LiDAR boxes as the OpenPCDet infos of the frame
    back = infos.read_kitti_infos(out)[0]
    want = infos.read_kitti_infos(MMDET_KITTI)[0]
    np.testing.assert_allclose(back.labels.boxes_3d[:, :6], want.labels.boxes_3d[:, :6], atol=1e-4)


@needs_kitti
def test_fnp_export_accepts_the_kitti_infos_fnp_writes(tmp_path: Path) -> None:
    info = tmp_path / "data" / "kitti_infos_train.pkl"
    assert run_cli("infos", "--kitti", str(AVOD), "--frames", *SIX, "--format", "openpcdet",
                   "--out", str(info))[0] == 0
    seek_out = tmp_path / "seek"
    rc, _, err = run_cli("seek", str(AVOD), "--out", str(seek_out), "--frames", *SIX, "--gt2d")
    assert rc == 0, err
    target = tmp_path / "data" / "kitti_infos_train_fnp.pkl"
    rc, so, err = run_cli("export", str(seek_out), "--format", "openpcdet", "--infos", str(info),
                          "--novel", "Pedestrian", "Cyclist", "--out", str(target))
    assert rc == 0, err
    assert "novel GT removed 3" in so
    assert len(infos.read_kitti_infos(target)) == 6
    rc, _, err = run_cli("export", str(seek_out), "--format", "kitti", "--infos", str(info),
                         "--novel", "Pedestrian", "--out", str(tmp_path / "label_2"))
    assert rc == 0, err
    assert sorted(f.stem for f in (tmp_path / "label_2").iterdir()) == SIX
    mm = tmp_path / "mm_infos.pkl"
    assert run_cli("infos", "--kitti", str(AVOD), "--frames", *SIX, "--format", "mmdet3d",
                   "--out", str(mm))[0] == 0
    rc, _, err = run_cli("export", str(seek_out), "--format", "mmdet3d", "--infos", str(mm),
                         "--novel", "Pedestrian", "--out", str(tmp_path / "mm_fnp.pkl"))
    assert rc == 0, err


# ---- nuScenes -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def nusc_info(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("infos") / "I.pkl"
    rc, _, err = run_cli("infos", "--nuscenes", str(SCENE), "--format", "mmdet3d", "--out", str(out))
    assert rc == 0, err
    return out


@needs_scene
def test_nuscenes_mmdet3d_reads_back_as_the_dataroot(nusc_info: Path) -> None:
    root = Dataroot(SCENE)
    tokens = root.sample_tokens()
    samples = infos.read_nuscenes_infos(nusc_info, SCENE)
    assert [s.token for s in samples] == tokens and len(tokens) == 40
    for i in (0, 7, 39):
        a = infos.load_info_frame(nusc_info, i, data_root=SCENE)
        b = root.load_frame(tokens[i])
        assert a.token == b.token
        np.testing.assert_allclose(a.boxes, b.boxes, atol=1e-4)
        np.testing.assert_array_equal(a.labels, b.labels)
        np.testing.assert_array_equal(a.num_lidar_pts, b.num_lidar_pts)
        assert [c.name for c in a.cameras] == [c.name for c in b.cameras] == list(nuscenes.CAMERAS)
        for ca, cb in zip(a.cameras, b.cameras, strict=True):
            np.testing.assert_allclose(ca.K, cb.K, atol=1e-4)
            np.testing.assert_allclose(ca.lidar_to_cam, cb.lidar_to_cam, atol=1e-4)
            assert (ca.width, ca.height) == (cb.width, cb.height)
        assert a.image_paths == b.image_paths
        np.testing.assert_allclose(a.cam_boxes.boxes2d, b.cam_boxes.boxes2d, atol=1e-4)
        np.testing.assert_array_equal(a.cam_boxes.camera, b.cam_boxes.camera)
        np.testing.assert_array_equal(a.cam_boxes.instance, b.cam_boxes.instance)
        np.testing.assert_allclose(a.lidar2ego, b.lidar2ego, atol=1e-6)
        np.testing.assert_allclose(a.ego2global, b.ego2global, atol=1e-6)
        np.testing.assert_array_equal(a.points, b.points)


def _structure(x: Any) -> Any:
    """Keys (recursively) and leaf kinds of an info entry."""
    if isinstance(x, dict):
        return {k: _structure(v) for k, v in x.items()}
    if isinstance(x, list) and x and isinstance(x[0], dict):
        return [_structure(x[0])]
    if isinstance(x, list | np.ndarray):
        return ("array", np.asarray(x).shape if np.asarray(x).dtype != object else None)
    if isinstance(x, bool | np.bool_):
        return "bool"
    if isinstance(x, int | np.integer):
        return "int"
    if isinstance(x, float | np.floating):
        return "float"
    return type(x).__name__


@needs_scene
@pytest.mark.skipif(not NUSC_FIXTURE.is_file(), reason=f"fixture not found: {NUSC_FIXTURE}")
def test_nuscenes_mmdet3d_has_the_fixtures_structure(nusc_info: Path) -> None:
    got, ref = load(nusc_info), load(NUSC_FIXTURE)
    assert list(got) == list(ref) == ["metainfo", "data_list"]
    assert list(got["metainfo"]) == list(ref["metainfo"])
    assert {k: v for k, v in got["metainfo"]["categories"].items() if v >= 0} == ref["metainfo"]["categories"]
    assert got["metainfo"]["version"] == "v1.0-trainval" and got["metainfo"]["info_version"] == "1.1"
    g, r = got["data_list"][5], ref["data_list"][0]
    # the fixture is a keyframe without sweeps, so it has no lidar_sweeps (emptied fields are deleted)
    assert [k for k in g if k != "lidar_sweeps"] == list(r)
    sg = _structure({k: v for k, v in g.items() if k != "lidar_sweeps"})
    sr = _structure(r)
    sg["instances"][0].pop("velocity")  # NaN-free lists either way; compared below
    sr["instances"][0].pop("velocity")
    assert sg == sr
    assert set(g["cam_instances"]) == set(nuscenes.CAMERAS)
    assert all(len(i["velocity"]) == 2 for i in g["instances"])
    # a sweep record as update_nuscenes_infos writes it
    sw = g["lidar_sweeps"][0]
    assert list(sw) == ["timestamp", "ego2global", "lidar_points", "sample_data_token"]
    assert list(sw["lidar_points"]) == ["lidar_path", "lidar2ego", "lidar2sensor"]
    assert sw["lidar_points"]["lidar_path"].startswith("sweeps/LIDAR_TOP/")
    assert 0 < g["timestamp"] - sw["timestamp"] < 0.1
    # the first keyframe of the scene has no earlier LiDAR record
    assert "lidar_sweeps" not in got["data_list"][0]


@needs_scene
def test_nuscenes_openpcdet_infos(tmp_path: Path) -> None:
    out = tmp_path / "nuscenes_infos_10sweeps.pkl"
    rc, _, err = run_cli("infos", "--nuscenes", str(SCENE), "--format", "openpcdet", "--out", str(out),
                         "--scenes", "scene-0523")
    assert rc == 0, err
    entries = load(out)
    assert len(entries) == 40
    e = entries[3]
    assert list(e)[:8] == ["lidar_path", "cam_front_path", "cam_intrinsic", "token", "sweeps",
                           "ref_from_car", "car_from_global", "timestamp"]
    assert len(e["sweeps"]) == 9 and e["gt_boxes"].shape[1] == 9
    assert set(e["gt_names"]) <= {*nuscenes.CLASSES, "ignore"}
    assert (e["num_lidar_pts"] + e["num_radar_pts"] > 0).all()
    assert entries[0]["sweeps"][0]["transform_matrix"] is None  # no earlier LiDAR record: the keyframe
    root = Dataroot(SCENE)
    samples = infos.read_nuscenes_infos(out, SCENE)
    for s in samples[:3]:
        f = root.load_frame(s.token)
        keep = f.num_lidar_pts + f.num_radar_pts > 0
        np.testing.assert_allclose(s.boxes[:, :6], f.boxes[keep, :6], atol=1e-4)
        d = (s.boxes[:, 6] - f.boxes[keep, 6] + np.pi) % (2 * np.pi) - np.pi
        assert np.abs(d).max() < 0.05  # quaternion_yaw vs yaw_pitch_roll of slightly tilted boxes
        assert [c.name for c in s.cameras] == list(nuscenes.CAMERAS)


@needs_scene
def test_nuscenes_errors(tmp_path: Path) -> None:
    rc, _, err = run_cli("infos", "--nuscenes", str(SCENE), "--format", "mmdet3d", "--scenes", "scene-0001",
                         "--out", str(tmp_path / "x.pkl"))
    assert rc == 1 and "scene-0001" in err and "scene.json" in err
    root = tmp_path / "root"
    (root / "v1.0-trainval").mkdir(parents=True)
    for t in (SCENE / "v1.0-trainval").iterdir():
        if t.name != "ego_pose.json":
            shutil.copy(t, root / "v1.0-trainval" / t.name)
    rc, _, err = run_cli("infos", "--nuscenes", str(root), "--format", "mmdet3d",
                         "--out", str(tmp_path / "x.pkl"))
    assert rc == 1 and "ego_pose.json" in err
    shutil.copy(SCENE / "v1.0-trainval" / "ego_pose.json", root / "v1.0-trainval")
    rc, _, err = run_cli("infos", "--nuscenes", str(root), "--format", "openpcdet",
                         "--out", str(tmp_path / "x.pkl"))
    assert rc == 1 and "LIDAR_TOP" in err and "not found" in err  # no samples/ folder


def test_kitti_frame_ids_rejects_non_ids() -> None:
    with pytest.raises(ValueError, match="frame ids"):
        make_infos.kitti_frame_ids(".", frames=["abc"])
    assert make_infos.kitti_frame_ids(".", frames=["8", "000010"]) == ["000008", "000010"]


# ---- dataroots in the commands ------------------------------------------------------------


@needs_scene
def test_seek_on_a_dataroot_equals_seek_on_the_infos_fnp_wrote(tmp_path: Path, nusc_info: Path) -> None:
    import json

    a, b = tmp_path / "a", tmp_path / "b"
    rc, _, err = run_cli("seek", "--nuscenes", str(SCENE), "--gt2d", "--out", str(a))
    assert rc == 0, err
    rc, _, err = run_cli("seek", "--nuscenes", str(nusc_info), "--data-root", str(SCENE), "--gt2d",
                         "--out", str(b))
    assert rc == 0, err
    ra = json.loads((a / "results_nusc.json").read_text())["results"]
    rb = json.loads((b / "results_nusc.json").read_text())["results"]
    root = Dataroot(SCENE)
    assert set(ra) == set(rb) == set(root.sample_tokens())  # every keyframe
    n = 0
    for tok in ra:
        assert len(ra[tok]) == len(rb[tok])
        for x, y in zip(ra[tok], rb[tok], strict=True):
            assert x["detection_name"] == y["detection_name"] and x["sample_token"] == tok
            for k in ("translation", "size", "rotation"):
                np.testing.assert_allclose(x[k], y[k], atol=1e-4, err_msg=f"{tok} {k}")
            n += 1
    assert n > 1000
    # global frame: label-box seeks land on the annotations (global translations of the table)
    ann = root.tables["sample_annotation"]
    dist = []
    for tok, boxes in ra.items():
        gt = np.array([r["translation"] for r in ann.values() if r["sample_token"] == tok])
        for x in boxes:
            if x["detection_name"] == "car":
                dist.append(np.linalg.norm(gt[:, :2] - np.array(x["translation"][:2]), axis=1).min())
    # (in the LiDAR or ego frame they would be hundreds of metres off; GT-2D seeks of cars are
    # a tenth within 0.3 m of their annotation, the median 1.8 m on this scene)
    assert len(dist) > 100 and float(np.percentile(dist, 10)) < 0.3 and float(np.median(dist)) < 3.0


@needs_scene
def test_dataroot_scene_and_split_selection_in_seek(tmp_path: Path) -> None:
    rc, _, err = run_cli("seek", "--nuscenes", str(SCENE), "--gt2d", "--scenes", "scene-0001",
                         "--out", str(tmp_path / "x"))
    assert rc == 1 and "scene-0001" in err
    rc, _, err = run_cli("seek", "--nuscenes", str(SCENE), "--gt2d", "--split", "mini_val",
                         "--out", str(tmp_path / "x"))
    assert rc == 1 and "mini_val" in err
    (tmp_path / "info.pkl").write_bytes(b"")
    rc, _, err = run_cli("seek", "--nuscenes", str(tmp_path / "info.pkl"), "--gt2d", "--scenes", "scene-0523",
                         "--out", str(tmp_path / "x"))
    assert rc == 1 and "dataroot" in err


@needs_scene
def test_frame_sources_read_a_dataroot_as_its_infos(nusc_info: Path) -> None:
    from fnp.frames import NuScenesSource, parse_data_spec

    a = parse_data_spec(f"nuscenes:{SCENE}", scenes=["scene-0523"])
    b = NuScenesSource(nusc_info, data_root=SCENE)
    assert isinstance(a, NuScenesSource) and len(a) == len(b) == 40
    for i in (0, 20):
        fa, fb = a.frame(i), b.frame(i)
        assert fa.labels.frame_id == fb.labels.frame_id
        assert fa.labels.gt.names == fb.labels.gt.names
        np.testing.assert_allclose(fa.labels.gt.boxes, fb.labels.gt.boxes, atol=1e-4)
        np.testing.assert_array_equal(fa.points, fb.points)
        np.testing.assert_allclose(fa.meta["ego2global"], fb.meta["ego2global"], atol=1e-6)
    with pytest.raises(ValueError, match="mini_val"):
        parse_data_spec(f"nuscenes:{SCENE}", split="mini_val")
    with pytest.raises(ValueError, match="dataroot"):
        parse_data_spec(f"nuscenes:{nusc_info}", scenes=["scene-0523"])
    with pytest.raises(ValueError, match="kitti:DIR only"):
        parse_data_spec(f"nuscenes:{SCENE}", frames=["1"])


@needs_scene
def test_detect_catalog_of_a_dataroot(nusc_info: Path) -> None:
    from fnp.detections import ImageCatalog

    a = ImageCatalog.nuscenes(SCENE)
    b = ImageCatalog.nuscenes(nusc_info, SCENE)
    assert len(a) == len(b) == 240
    assert sorted((r.frame, r.camera, r.file_name, r.width) for r in a.refs.values()) == \
        sorted((r.frame, r.camera, r.file_name, r.width) for r in b.refs.values())
    one = ImageCatalog.nuscenes(SCENE, scenes=["scene-0523"], version="v1.0-trainval")
    assert len(one) == 240


@needs_scene
def test_predict_and_train_sources_on_a_dataroot(tmp_path: Path, nusc_info: Path) -> None:
    import json

    torch = pytest.importorskip("torch")
    from fnp.checkpoint import save_checkpoint
    from fnp.commands.train import data_defaults
    from fnp.detector import PillarCenterNet
    from fnp.train import TrainConfig, make_source

    det = {"point_cloud_range": [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0], "voxel_size": [1.6, 1.6],
           "backbone_channels": [8, 8, 8], "neck_channels": 8, "head_channels": 8}
    cfg = TrainConfig.from_json({"data": f"nuscenes:{SCENE}", "detector": det})
    torch.manual_seed(0)
    model = PillarCenterNet(cfg.detector).eval()
    save_checkpoint({"config": cfg.to_json(), "model": model.state_dict()}, tmp_path / "ckpt.pt")
    rc, _, err = run_cli("predict", str(tmp_path / "ckpt.pt"), "--data", f"nuscenes:{SCENE}",
                         "--scenes", "scene-0523", "--out", str(tmp_path / "a"))
    assert rc == 0, err
    # fnp predict has no --data-root: the info file next to a samples/ folder
    (tmp_path / "root").mkdir()
    (tmp_path / "root" / "samples").symlink_to(SCENE / "samples")
    info = tmp_path / "root" / "I.pkl"
    shutil.copy(nusc_info, info)
    rc, _, err = run_cli("predict", str(tmp_path / "ckpt.pt"), "--data", f"nuscenes:{info}",
                         "--out", str(tmp_path / "b"))
    assert rc == 0, err
    ra = json.loads((tmp_path / "a" / "results_nusc.json").read_text())["results"]
    rb = json.loads((tmp_path / "b" / "results_nusc.json").read_text())["results"]
    assert set(ra) == set(rb) == set(Dataroot(SCENE).sample_tokens())
    for tok in ra:
        assert len(ra[tok]) == len(rb[tok])
        for x, y in zip(ra[tok], rb[tok], strict=True):
            np.testing.assert_allclose(x["translation"], y["translation"], atol=1e-4)
    # fnp train: a dataroot's devkit split, none for an info file
    assert data_defaults(f"nuscenes:{SCENE}", split="mini_val")["data_split"] == "mini_val"
    with pytest.raises(ValueError, match="an info file holds its split"):
        data_defaults(f"nuscenes:{info}", split="mini_val")
    src = make_source(TrainConfig.from_json({"data": f"nuscenes:{SCENE}", "detector": det}))
    assert src is not None and len(src) == 40
    d = data_defaults(f"nuscenes:{SCENE}", scenes=["scene-0523"], version="v1.0-trainval")
    assert (d["data_scenes"], d["data_version"]) == (["scene-0523"], "v1.0-trainval")
    cfg2 = TrainConfig.from_json({"data": f"nuscenes:{SCENE}", "data_scenes": ["scene-0523"],
                                  "data_version": "v1.0-trainval", "detector": det})
    assert TrainConfig.from_json(cfg2.to_json()).data_scenes == ("scene-0523",)
    src = make_source(cfg2)
    assert src is not None and len(src) == 40
    with pytest.raises(ValueError, match="scene-0001"):
        make_source(TrainConfig.from_json({"data": f"nuscenes:{SCENE}", "data_scenes": ["scene-0001"],
                                           "detector": det}))
    with pytest.raises(ValueError, match="DATAROOT"):
        data_defaults(f"nuscenes:{info}", scenes=["scene-0523"])
    with pytest.raises(ValueError, match="mini_val"):
        make_source(TrainConfig.from_json({"data": f"nuscenes:{SCENE}", "data_split": "mini_val",
                                           "detector": det}))


@needs_scene
def test_eval_on_scenes_of_a_dataroot(tmp_path: Path, nusc_info: Path) -> None:
    import json

    seek = tmp_path / "seek"
    assert run_cli("seek", "--nuscenes", str(SCENE), "--gt2d", "--out", str(seek))[0] == 0
    res = str(seek / "results_nusc.json")
    # --version defaults to the single v1.0-* folder; --scenes is the eval set
    rc, so, err = run_cli("eval", "--nuscenes", str(SCENE), "--results", res, "--scenes", "scene-0523",
                          "--json", str(tmp_path / "m.json"))
    assert rc == 0, err
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["samples"] == 40 and 0.0 < m["mAP"] < 1.0
    assert "dataroot" in so and "scene-0523" in so
    rc, _, err = run_cli("eval", "--nuscenes", str(SCENE), "--results", res, "--scenes", "scene-9999")
    assert rc == 1 and "scene-9999" in err and "scene.json" in err
    rc, _, err = run_cli("eval", "--nuscenes", str(nusc_info), "--results", res, "--scenes", "scene-0523")
    assert rc == 1 and "dataroot" in err
    rc, _, err = run_cli("eval", "--nuscenes", str(SCENE), "--results", res, "--version", "v1.0-mini")
    assert rc == 1 and "v1.0-mini" in err


def test_multi_scene_infos_read_each_table_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A synthetic dataroot of three scenes (always runs): ``fnp infos`` of all of them opens each
    table file once, and the infos of one scene are that scene's part of the whole."""
    from fnp.data import devkit
    from fnp.sim.nuscenes_dataroot import write_dataroot

    ds = write_dataroot(tmp_path / "root", n_scenes=3, samples_per_scene=2, seed=3, write_info=False)
    reads: list[str] = []
    real = devkit._read_json

    def counting(path: Path) -> Any:
        reads.append(path.name)
        return real(path)

    monkeypatch.setattr(devkit, "_read_json", counting)
    whole = make_infos.nuscenes_mmdet3d_infos(ds.root, sweeps=2)
    assert len(whole["data_list"]) == 6
    assert sorted(reads) == sorted(set(reads)) and "sample_annotation.json" in reads
    names = Dataroot(ds.root).scene_names
    part = make_infos.nuscenes_mmdet3d_infos(ds.root, scenes=[names[1]], sweeps=2)
    tokens = [e["token"] for e in part["data_list"]]
    assert tokens == [e["token"] for e in whole["data_list"][2:4]]
    for a, b in zip(part["data_list"], whole["data_list"][2:4], strict=True):
        assert_same({k: v for k, v in a.items() if k != "sample_idx"},
                    {k: v for k, v in b.items() if k != "sample_idx"})
    op = make_infos.nuscenes_openpcdet_infos(ds.root, sweeps=3)
    assert len(op) == 6 and all(len(e["sweeps"]) == 2 for e in op)


@needs_scene
def test_fnp_export_accepts_the_nuscenes_infos_fnp_writes(tmp_path: Path, nusc_info: Path) -> None:
    seek = tmp_path / "seek"
    assert run_cli("seek", "--nuscenes", str(SCENE), "--gt2d", "--out", str(seek))[0] == 0
    # no --data-root: the seek ran on the dataroot (seek_run.json), which holds the infos' files
    rc, so, err = run_cli("export", str(seek), "--format", "mmdet3d", "--infos", str(nusc_info),
                          "--novel", "pedestrian", "bicycle", "--out", str(tmp_path / "mm_fnp.pkl"))
    assert rc == 0, err
    assert "pseudo-labels added: pedestrian" in so
    op = tmp_path / "op.pkl"
    assert run_cli("infos", "--nuscenes", str(SCENE), "--format", "openpcdet", "--out", str(op))[0] == 0
    # the GT database stacks 10 sweeps; this dataroot has no sweep files: an error naming one ...
    rc, _, err = run_cli("export", str(seek), "--format", "openpcdet", "--infos", str(op), "--data-root",
                         str(SCENE), "--novel", "pedestrian", "--out", str(tmp_path / "op_fnp.pkl"))
    assert rc == 1 and "sweeps/LIDAR_TOP" in err
    # ... or, with --skip-missing, the keyframe points alone
    rc, so, err = run_cli("export", str(seek), "--format", "openpcdet", "--infos", str(op), "--data-root",
                          str(SCENE), "--novel", "pedestrian", "--out", str(tmp_path / "op_fnp.pkl"),
                          "--skip-missing")
    assert rc == 0, err
    assert len(infos.read_nuscenes_infos(tmp_path / "op_fnp.pkl", SCENE)) == 40


@needs_kitti
def test_kitti_counts_on_a_reduced_cloud_equal_openpcdets(tmp_path: Path) -> None:
    """A download with only velodyne_reduced/ (the scan cut to image_2's field of view): the
    counts are OpenPCDet's (full scan, field-of-view points) for both formats."""
    from fnp.data import kitti

    root = tmp_path / "training"
    root.mkdir()
    for sub in ("calib", "image_2", "label_2"):
        (root / sub).symlink_to(AVOD / "training" / sub)
    (root / "velodyne_reduced").mkdir()
    for fid in SIX:
        fr = kitti.load_frame(AVOD, fid, labels=False)
        keep = kitti.fov_mask(fr.points, fr.kitti_calib, *fr.image_size)
        fr.points[keep].tofile(root / "velodyne_reduced" / f"{fid}.bin")
    got = make_infos.kitti_openpcdet_infos(tmp_path, SIX)
    ref = load(PCDET)
    for g, r in zip(got, ref, strict=True):
        np.testing.assert_array_equal(g["annos"]["num_points_in_gt"], r["annos"]["num_points_in_gt"])
    mm_full = make_infos.kitti_mmdet3d_infos(AVOD, SIX)["data_list"]
    mm_red = make_infos.kitti_mmdet3d_infos(tmp_path, SIX)["data_list"]
    for a, b in zip(mm_full, mm_red, strict=True):
        assert [i["num_lidar_pts"] for i in a["instances"]] == [i["num_lidar_pts"] for i in b["instances"]]
    (root / "velodyne_reduced" / "000003.bin").unlink()
    with pytest.raises(FileNotFoundError, match="velodyne_reduced/000003.bin"):
        make_infos.kitti_openpcdet_infos(tmp_path, ["000003"])


@needs_kitti
def test_detect_refuses_dataroot_options_for_kitti(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    rc, _, err = run_cli("detect", str(AVOD), "--model", str(tmp_path / "no-model"), "--scenes", "scene-0523",
                         "--out", str(tmp_path / "d.jsonl"))
    assert rc in (1, 2) and "nuScenes dataroot" in err


@needs_scene
def test_predict_reads_the_sweeps_the_detector_was_trained_on(tmp_path: Path) -> None:
    """A checkpoint trained on keyframe + 2 sweeps is run on such clouds: scene-0523 has the sweep
    records but not their files, so the default names the first absent file, --skip-missing counts
    them (78: 39 keyframes with two earlier LiDAR records each), --sweeps 0 reads keyframes only.
    (fnp predict once read keyframes only, whatever the detector had been trained on.)"""
    import json

    torch = pytest.importorskip("torch")
    from fnp.checkpoint import save_checkpoint
    from fnp.detector import PillarCenterNet
    from fnp.train import TrainConfig

    det = {"point_cloud_range": [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0], "voxel_size": [1.6, 1.6],
           "backbone_channels": [8, 8, 8], "neck_channels": 8, "head_channels": 8}
    cfg = TrainConfig.from_json({"data": f"nuscenes:{SCENE}", "detector": det, "sweeps": 2})
    torch.manual_seed(0)
    save_checkpoint({"config": cfg.to_json(), "model": PillarCenterNet(cfg.detector).eval().state_dict()},
                    tmp_path / "ckpt.pt")
    base = ["predict", str(tmp_path / "ckpt.pt"), "--data", f"nuscenes:{SCENE}"]
    rc, _, err = run_cli(*base, "--out", str(tmp_path / "a"))
    assert rc == 1 and "sweeps/LIDAR_TOP/" in err and "Traceback" not in err, err
    rc, out, err = run_cli(*base, "--skip-missing", "--out", str(tmp_path / "b"))
    assert rc == 0, err
    rep = json.loads(out)
    assert rep["sweeps"] == 2 and rep["missing_sweeps"] == 78 and rep["frames"] == 40
    assert "78 absent sweep files skipped (--skip-missing)" in err
    rc, out, err = run_cli(*base, "--sweeps", "0", "--out", str(tmp_path / "c"))
    assert rc == 0, err
    assert json.loads(out)["sweeps"] == 0 and json.loads(out)["missing_sweeps"] == 0
    # the two keyframe-only runs agree (the skipped sweeps added nothing)
    rb = json.loads((tmp_path / "b" / "results_nusc.json").read_text())["results"]
    rc_ = json.loads((tmp_path / "c" / "results_nusc.json").read_text())["results"]
    assert rb == rc_
    for bad, msg in ((["--sweeps", "-1"], "--sweeps: expected N >= 0"),):
        rc, _, err = run_cli(*base, *bad, "--out", str(tmp_path / "d"))
        assert rc == 1 and msg in err, err
    rc, _, err = run_cli("predict", str(tmp_path / "ckpt.pt"), "--data", f"kitti:{tmp_path}", "--sweeps", "2",
                         "--out", str(tmp_path / "e"))
    assert rc == 1 and "--sweeps / --skip-missing apply to nuscenes data" in err, err
    rc, _, err = run_cli("predict", str(tmp_path / "ckpt.pt"), "--frames", "0", "--skip-missing",
                         "--out", str(tmp_path / "f"))
    assert rc == 1 and "--sweeps / --skip-missing apply to nuscenes data" in err, err


@needs_scene
def test_train_source_skips_and_counts_absent_sweeps(tmp_path: Path) -> None:
    """fnp train --sweeps N --skip-missing: the source skips the absent sweep files and the run
    says how many up front (scene-0523: 78, found by stat alone); without it the first frame
    with an earlier sweep names the absent file. --skip-missing is refused for KITTI data."""
    from fnp.commands.train import config_from_args, data_defaults
    from fnp.train import make_source

    cfg = config_from_args(None, None, [], data=f"nuscenes:{SCENE}", sweeps=2, skip_missing=True)
    assert cfg.skip_missing and cfg.sweeps == 2
    src = make_source(cfg)
    absent = src.absent_sweeps()
    assert len(absent) == 78 and all("sweeps/LIDAR_TOP/" in str(p) for p in absent)
    fr = src.frame(1)  # a keyframe with two earlier LiDAR records, both absent: the keyframe alone
    assert fr.points.shape[1] == 5 and (fr.points[:, 4] == 0).all()
    assert set(src.missing_sweeps) <= set(absent)
    strict = make_source(config_from_args(None, None, [], data=f"nuscenes:{SCENE}", sweeps=2))
    assert not strict.skip_missing
    with pytest.raises(FileNotFoundError, match="--skip-missing"):
        strict.frame(1)
    assert make_source(config_from_args(None, None, [], data=f"nuscenes:{SCENE}")).absent_sweeps() == []
    with pytest.raises(ValueError, match="--skip-missing apply to nuscenes data"):
        data_defaults(f"kitti:{tmp_path}", skip_missing=True)
    with pytest.raises(ValueError, match="--skip-missing / --scenes / --version need --data"):
        data_defaults(None, skip_missing=True)
    rc, _, err = run_cli("train", "--data", f"kitti:{tmp_path}", "--skip-missing",
                         "--out", str(tmp_path / "r"))
    assert rc == 1 and "--skip-missing apply to nuscenes data" in err, err

"""fnp.data.devkit: nuScenes devkit dataroots read from the JSON tables.

Real data: the scene-0523 dataroot and the mmdetection3d info fixture of ../shared/data
(skipped where absent). Synthetic: the dataroot `fnp.sim.nuscenes_dataroot.write_dataroot`
writes (always runs).
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

import fnp
from fnp.data import devkit, infos, nuscenes
from fnp.data.devkit import Dataroot
from fnp.data.nuscenes_splits import SCENE_SPLITS

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
SCENE = DATA / "nuscenes" / "scene-0523"
NUSC_INFO = DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800.pkl"
needs_scene = pytest.mark.skipif(not (SCENE / "v1.0-trainval").is_dir(),
                                 reason=f"real nuScenes dataroot not found at {SCENE}")
needs_info = pytest.mark.skipif(not NUSC_INFO.is_file(),
                                reason=f"nuScenes info fixture not found: {NUSC_INFO}")


def _rz(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------
# the real scene


@pytest.fixture(scope="module")
def scene() -> Dataroot:
    return Dataroot(SCENE)


@pytest.fixture(scope="module")
def scene_frames(scene: Dataroot) -> list[nuscenes.NuScenesFrame]:
    return list(scene.frames())


@needs_scene
def test_scene_layout(scene: Dataroot, scene_frames: list[nuscenes.NuScenesFrame]) -> None:
    assert scene.version == "v1.0-trainval"  # the single v1.0-* folder
    assert scene.scene_names == ["scene-0523"]
    assert scene.sample_tokens("scene-0523") == scene.sample_tokens()
    assert len(scene_frames) == 40
    assert sum(len(f.boxes) for f in scene_frames) == 2625  # the README's count
    f = scene_frames[0]
    assert isinstance(f, nuscenes.NuScenesFrame)
    assert f.points.shape[1] == 5 and f.points.dtype == np.float32
    assert [c.name for c in f.cameras] == list(nuscenes.CAMERAS)
    assert all((c.width, c.height) == (1600, 900) for c in f.cameras)
    assert all(p.is_file() for p in f.image_paths)
    # timestamps increase along the scene
    stamps = [scene.tables["sample"][t]["timestamp"] for t in scene.sample_tokens()]
    assert stamps == sorted(stamps)
    # 1481 annotations of the 10 classes with at least one LiDAR point (README)
    assert sum(int(((f.labels >= 0) & (f.num_lidar_pts > 0)).sum()) for f in scene_frames) == 1481


@needs_scene
def test_num_lidar_pts_recounted(scene: Dataroot, scene_frames: list[nuscenes.NuScenesFrame]) -> None:
    """The table's num_lidar_pts, recounted from the points with the full box poses, agree
    exactly for all 2625 annotations; the yaw-only boxes (LIDAR_TOP is tilted ~2.5 degrees
    from the gravity-aligned boxes) agree for most."""
    same = total = 0
    for tok, f in zip(scene.sample_tokens(), scene_frames, strict=True):
        poses, lwh = scene.annotation_poses(tok)
        np.testing.assert_allclose(poses[:, :3, 3], f.boxes[:, :3], atol=1e-9)
        np.testing.assert_allclose(lwh, f.boxes[:, 3:6])
        exact = devkit.points_in_annotations(f.points, poses, lwh)
        np.testing.assert_array_equal(exact, f.num_lidar_pts)
        n = fnp.points_in_boxes(f.points[:, :3], f.boxes.astype(np.float32))
        same += int((n == f.num_lidar_pts).sum())
        total += len(n)
    assert same / total > 0.75


@needs_scene
def test_centres_project_into_their_2d_boxes(scene_frames: list[nuscenes.NuScenesFrame]) -> None:
    n_all = inside_all = n_on = inside_on = 0
    for f in scene_frames:
        cb = f.cam_boxes
        assert len(cb) > 0
        assert (cb.instance >= 0).all() and (cb.labels == f.labels[cb.instance]).all()
        assert (cb.labels >= 0).all()  # detection classes only
        for c, cal in enumerate(f.cameras):
            sel = np.flatnonzero(cb.camera == c)
            if not len(sel):
                continue
            b2 = cb.boxes2d[sel]
            assert (b2[:, 0] >= 0).all() and (b2[:, 2] <= cal.width).all()
            assert (b2[:, 1] >= 0).all() and (b2[:, 3] <= cal.height).all()
            assert (b2[:, 2] > b2[:, 0]).all() and (b2[:, 3] > b2[:, 1]).all()
            gt = f.boxes[cb.instance[sel]]
            uvz = fnp.project_points(gt[:, :3], cal).astype(np.float64)
            uv, z = uvz[:, :2], uvz[:, 2]
            np.testing.assert_allclose(uv, cb.center_2d[sel], atol=1e-2)
            np.testing.assert_allclose(z, cb.depth[sel], rtol=1e-6, atol=1e-4)
            assert (z > 0).all()
            ins = (uv[:, 0] >= b2[:, 0] - 1e-6) & (uv[:, 0] <= b2[:, 2] + 1e-6) & (
                uv[:, 1] >= b2[:, 1] - 1e-6) & (uv[:, 1] <= b2[:, 3] + 1e-6)
            # a centre on the image whose 8 corners are all in front is always inside
            corners = fnp.box_corners(gt.astype(np.float32)).reshape(-1, 3)
            zc = fnp.project_points(corners, cal)[:, 2]
            all_front = (zc.reshape(-1, 8) > 0.5).all(axis=1)
            on_image = (uv[:, 0] >= 0) & (uv[:, 0] <= cal.width) & (uv[:, 1] >= 0) & (uv[:, 1] <= cal.height)
            assert ins[all_front & on_image].all()
            n_all += len(sel)
            n_on += int(on_image.sum())
            inside_all += int(ins.sum())
            inside_on += int(ins[on_image].sum())
    assert n_all == 3033
    # the others are objects cut by the image border (centre off the image)
    assert inside_on / n_on > 0.99 and inside_all == inside_on
    assert n_on / n_all > 0.85


@needs_scene
def test_missing_sweeps_are_named_or_counted(scene: Dataroot) -> None:
    tok = scene.sample_tokens()[5]
    with pytest.raises(FileNotFoundError, match=r"sweeps/LIDAR_TOP/.*\.pcd\.bin"):
        scene.load_frame(tok, sweeps=2)
    frame, stack = scene.load_frame_stack(tok, sweeps=2, skip_missing=True)
    assert stack is not None and stack.used == 0 and len(stack.missing) == 2
    assert all("sweeps/LIDAR_TOP" in str(p) for p in stack.missing)
    assert frame.points.shape == scene.load_frame(tok).points.shape
    smp = scene.sample(tok, max_sweeps=10)
    lags = [s.time_lag for s in smp.sweeps]
    assert len(lags) == 10 and lags == sorted(lags) and 0 < lags[0] < 0.1


@needs_scene
def test_split_selection(scene: Dataroot, monkeypatch: pytest.MonkeyPatch) -> None:
    # no devkit at run time: an import of it would fail here
    monkeypatch.setitem(sys.modules, "nuscenes", None)
    monkeypatch.setitem(sys.modules, "nuscenes.utils.splits", None)
    assert scene.select_scenes(split="val") == ["scene-0523"]  # a val scene (devkit splits.py)
    assert len(scene.sample_tokens(split="val")) == 40
    for other in ("mini_val", "train", "test", "train_detect"):
        with pytest.raises(ValueError, match="none of its scenes"):
            scene.select_scenes(split=other)
    with pytest.raises(ValueError, match=r"'nope'.*not one of the devkit's splits.*splits\.json"):
        scene.select_scenes(split="nope")
    with pytest.raises(ValueError, match="scene-9999"):
        scene.select_scenes(["scene-9999"])


def test_embedded_splits_are_the_devkits_partition() -> None:
    """The embedded lists (tests/devkit/test_nuscenes_splits.py compares them with the devkit
    itself) have the devkit's structure: train / val / test a partition of 1000 scenes, train
    the sorted union of its two halves, the mini splits inside trainval; spot checks from the
    devkit's splits.py."""
    S = SCENE_SPLITS
    assert list(S) == ["train", "val", "test", "mini_train", "mini_val", "train_detect", "train_track"]
    assert [len(S[k]) for k in ("train", "val", "test", "train_detect", "train_track")] == [700, 150, 150,
                                                                                             350, 350]
    assert len(set(S["train"]) | set(S["val"]) | set(S["test"])) == 1000
    assert list(S["train"]) == sorted(set(S["train_detect"]) | set(S["train_track"]))
    assert not set(S["train_detect"]) & set(S["train_track"])
    assert S["mini_val"] == ("scene-0103", "scene-0916")
    assert S["mini_train"][:2] == ("scene-0061", "scene-0553") and len(S["mini_train"]) == 8
    assert set(S["mini_train"]) | set(S["mini_val"]) <= set(S["train"]) | set(S["val"])
    assert S["val"][:2] == ("scene-0003", "scene-0012") and "scene-0523" in S["val"]
    assert S["test"][:2] == ("scene-0077", "scene-0078") and "scene-0001" in S["train_detect"]
    for k, v in S.items():
        assert devkit.split_scene_names(k) == v


@needs_scene
def test_tables_read_once(monkeypatch: pytest.MonkeyPatch) -> None:
    reads: list[Path] = []
    real = devkit._read_json

    def counting(path: Path):  # type: ignore[no-untyped-def]
        reads.append(path)
        return real(path)

    monkeypatch.setattr(devkit, "_read_json", counting)
    dr = Dataroot(SCENE)
    n_tables = len(reads)
    assert n_tables == len(devkit.REQUIRED_TABLES) + 2  # + attribute, visibility
    for tok in dr.sample_tokens()[:5]:
        dr.load_frame(tok)
    assert len(reads) == n_tables


# ---------------------------------------------------------------------------------------------
# the 2D boxes reproduce mmdetection3d's (shapely) boxes of the info fixture


def _upright_pose(box: np.ndarray, lidar2global: np.ndarray) -> np.ndarray:
    """The annotation's pose in LIDAR_TOP before mmdet3d dropped its pitch and roll: the box
    is upright in the global frame, and its LiDAR yaw (pyquaternion's) is ``box[6]``."""
    g2l = np.linalg.inv(lidar2global)[:3, :3]
    v = lidar2global[:3, :3] @ [np.cos(box[6]), np.sin(box[6]), 0.0]
    th = float(np.arctan2(v[1], v[0]))

    def err(t: float) -> float:
        return float(np.angle(np.exp(1j * (devkit.yaw_pitch_roll_yaw(g2l @ _rz(t)) - box[6]))))

    for _ in range(8):  # Newton on the global yaw
        e = err(th)
        th -= e / ((err(th + 1e-7) - e) / 1e-7)
    T = np.eye(4)
    T[:3, :3] = g2l @ _rz(th)
    T[:3, 3] = box[:3]
    return T


@needs_info
def test_2d_boxes_match_mmdet3d_converter() -> None:
    f = infos.load_info_frame(NUSC_INFO)
    l2g = f.ego2global @ f.lidar2ego
    cb = f.cam_boxes
    for c, cal in enumerate(f.cameras):
        rows, ry = [], []
        for j, b in enumerate(f.boxes):
            if f.labels[j] < 0:
                continue
            Tc = cal.lidar_to_cam @ _upright_pose(b, l2g)
            corners = devkit.annotation_corners(Tc, b[3:6])
            front = corners[corners[:, 2] > 0]
            hom = front @ cal.K.T
            bb = devkit.hull_box_in_image(hom[:, :2] / hom[:, 2:3], cal.width, cal.height)
            if bb is None or Tc[2, 3] <= 0:
                continue
            rows.append((j, bb))
            ry.append(-float(devkit.yaw_pitch_roll_yaw(Tc[:3, :3])))
        sel = np.flatnonzero(cb.camera == c)
        assert [j for j, _ in rows] == list(cb.instance[sel]), cal.name
        np.testing.assert_allclose(np.array([bb for _, bb in rows]), cb.boxes2d[sel], atol=1e-3)
        np.testing.assert_allclose(ry, cb.boxes_cam[sel, 6], atol=1e-6)


def test_hull_box_matches_shapely() -> None:
    shapely = pytest.importorskip("shapely")
    from shapely.geometry import MultiPoint, Polygon, box

    rng = np.random.default_rng(0)
    w, h = 1600, 900
    for i in range(400):
        n = int(rng.integers(0, 9))
        centre = rng.uniform([-400, -300], [w + 400, h + 300])
        uv = centre + rng.normal(0, rng.uniform(5, 600), (n, 2))
        if i % 7 == 0 and n >= 3:
            uv[:, 1] = uv[0, 1]  # collinear: a segment
        mine = devkit.hull_box_in_image(uv, w, h)
        hull = MultiPoint([tuple(p) for p in uv]).convex_hull
        ref = None
        if n and hull.intersects(box(0, 0, w, h)):
            cut = hull.intersection(box(0, 0, w, h))
            if isinstance(cut, Polygon) and cut.area > 0:
                ref = cut.bounds
        if ref is None:
            assert mine is None, (i, uv)
        else:
            assert mine is not None, (i, uv)
            np.testing.assert_allclose(mine, ref, atol=1e-6)
    del shapely


def test_hull_box_edge_cases() -> None:
    assert devkit.hull_box_in_image(np.zeros((0, 2)), 10, 10) is None
    assert devkit.hull_box_in_image([[1, 1], [5, 5]], 10, 10) is None  # a segment
    assert devkit.hull_box_in_image([[-5, -5], [-1, -5], [-1, -1]], 10, 10) is None  # off image
    assert devkit.hull_box_in_image([[-5, 0], [0, 0], [0, 5]], 10, 10) is None  # touches the border
    assert devkit.hull_box_in_image([[-5, -5], [20, -5], [20, 20], [-5, 20]], 10, 10) == (0, 0, 10, 10)


# ---------------------------------------------------------------------------------------------
# the synthetic dataroot of fnp.sim


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    from fnp.sim.nuscenes_dataroot import write_dataroot

    root = tmp_path_factory.mktemp("nusc")
    return write_dataroot(root, n_scenes=3, samples_per_scene=2, seed=3)


def test_synthetic_dataroot(synth) -> None:  # type: ignore[no-untyped-def]
    dr = Dataroot(synth.root)
    assert dr.version == "v1.0-mini"
    assert dr.scene_names == synth.scenes
    assert dr.select_scenes(split="mini_val") == synth.eval_scenes
    toks = dr.sample_tokens()
    assert toks == [s.token for s in synth.samples]
    for smp, frame in zip(synth.samples, dr.frames(), strict=True):
        assert frame.token == smp.token
        np.testing.assert_allclose(frame.boxes[:, :6], smp.boxes[:, :6], atol=1e-6)
        dyaw = np.angle(np.exp(1j * (frame.boxes[:, 6] - smp.boxes[:, 6])))
        np.testing.assert_allclose(dyaw, 0, atol=1e-6)
        assert frame.names == smp.names
        np.testing.assert_array_equal(frame.num_lidar_pts, smp.num_lidar_pts)
        # constant velocities: the devkit's finite difference is exact
        np.testing.assert_allclose(frame.velocity, smp.velocity, atol=1e-6)
        np.testing.assert_allclose(frame.lidar2ego, smp.lidar2ego, atol=1e-9)
        np.testing.assert_allclose(frame.ego2global, smp.ego2global, atol=1e-9)
        assert len(frame.cameras) == 6
    # the same keyframes through the info file the simulator writes
    info = infos.load_info_frame(synth.info_path, 0)
    mine = dr.load_frame(info.token)
    np.testing.assert_allclose(mine.boxes[:, :6], info.boxes[:, :6], atol=1e-6)
    for a, b in zip(mine.cameras, info.cameras, strict=True):
        assert a.name == b.name and (a.width, a.height) == (b.width, b.height)
        np.testing.assert_allclose(a.lidar_to_cam, b.lidar_to_cam, atol=1e-6)
    np.testing.assert_array_equal(mine.points, info.points)
    # the 2D boxes of the synthetic frame: every centre that projects in front lands inside
    cb = mine.cam_boxes
    assert len(cb) > 0
    for k in range(len(cb)):
        cal = mine.cameras[cb.camera[k]]
        uv = fnp.project_points(mine.boxes[cb.instance[k], :3][None], cal)
        x1, y1, x2, y2 = cb.boxes2d[k]
        if 0 <= uv[0, 0] <= cal.width and 0 <= uv[0, 1] <= cal.height:
            assert x1 - 1e-6 <= uv[0, 0] <= x2 + 1e-6 and y1 - 1e-6 <= uv[0, 1] <= y2 + 1e-6


def test_synthetic_sweeps(synth) -> None:  # type: ignore[no-untyped-def]
    dr = Dataroot(synth.root)
    first, second = dr.sample_tokens()[:2]
    f1 = dr.load_frame(first)
    # keyframe 2's previous LIDAR_TOP record is keyframe 1: stacked into keyframe 2's frame
    f2, stack = dr.load_frame_stack(second, sweeps=1)
    assert stack is not None and stack.used == 1
    assert len(f2.points) == len(f1.points) + len(dr.load_frame(second).points) - int(
        ((np.abs(f1.points[:, 0]) < 1) & (np.abs(f1.points[:, 1]) < 1)).sum())
    assert np.isclose(f2.points[-1, 4], 0.5)  # time lag of a keyframe 0.5 s earlier
    # the first keyframe has no previous record: nothing stacked
    _, s0 = dr.load_frame_stack(first, sweeps=3)
    assert s0 is not None and s0.used == 0


# ---------------------------------------------------------------------------------------------
# errors (on copies of the synthetic dataroot)


@pytest.fixture
def broken(synth, tmp_path: Path) -> Path:  # type: ignore[no-untyped-def]
    root = tmp_path / "root"
    shutil.copytree(synth.root, root)
    return root


def _edit(path: Path, fn) -> None:  # type: ignore[no-untyped-def]
    rows = json.loads(path.read_text())
    path.write_text(json.dumps(fn(rows)))


def test_missing_table(broken: Path) -> None:
    (broken / "v1.0-mini" / "sample.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"sample\.json"):
        Dataroot(broken)


def test_optional_tables_may_be_absent(broken: Path) -> None:
    (broken / "v1.0-mini" / "attribute.json").unlink()
    (broken / "v1.0-mini" / "visibility.json").unlink()
    dr = Dataroot(broken)
    f = dr.load_frame(dr.sample_tokens()[0])
    assert len(f.boxes) > 0


def test_missing_field(broken: Path) -> None:
    def drop(rows):  # type: ignore[no-untyped-def]
        del rows[3]["size"]
        return rows

    _edit(broken / "v1.0-mini" / "sample_annotation.json", drop)
    with pytest.raises(ValueError, match=r"sample_annotation\.json.*'size'"):
        Dataroot(broken)


def test_malformed_field(broken: Path) -> None:
    def bad(rows):  # type: ignore[no-untyped-def]
        rows[0]["translation"] = [1.0, 2.0]
        return rows

    _edit(broken / "v1.0-mini" / "sample_annotation.json", bad)
    dr = Dataroot(broken)
    tok = json.loads((broken / "v1.0-mini" / "sample_annotation.json").read_text())[0]["sample_token"]
    with pytest.raises(ValueError, match=r"sample_annotation\.json.*'translation'.*3 finite numbers"):
        dr.load_frame(tok)


def test_dangling_token(broken: Path) -> None:
    def bad(rows):  # type: ignore[no-untyped-def]
        rows[0]["scene_token"] = "nope"
        return rows

    _edit(broken / "v1.0-mini" / "sample.json", bad)
    with pytest.raises(ValueError, match=r"sample\.json.*'scene_token'.*scene\.json"):
        Dataroot(broken)


def test_table_not_a_list(broken: Path) -> None:
    (broken / "v1.0-mini" / "ego_pose.json").write_text('{"token": "x"}')
    with pytest.raises(ValueError, match=r"ego_pose\.json.*JSON list"):
        Dataroot(broken)
    (broken / "v1.0-mini" / "ego_pose.json").write_text("[{")
    with pytest.raises(ValueError, match=r"ego_pose\.json.*not valid JSON"):
        Dataroot(broken)


def test_missing_sweep_file(broken: Path) -> None:
    dr = Dataroot(broken)
    first, second = dr.sample_tokens()[:2]
    lidar = dr.sample(first).lidar_path
    lidar.unlink()
    with pytest.raises(FileNotFoundError, match=lidar.name):
        dr.load_frame(second, sweeps=1)
    _, stack = dr.load_frame_stack(second, sweeps=1, skip_missing=True)
    assert stack is not None and stack.missing == (lidar,) and stack.used == 0


def test_versions(broken: Path) -> None:
    (broken / "v1.0-test").mkdir()
    with pytest.raises(ValueError, match=r"v1\.0-mini.*v1\.0-test"):
        Dataroot(broken)
    assert Dataroot(broken, "v1.0-mini").version == "v1.0-mini"
    with pytest.raises(FileNotFoundError, match="v1.0-trainval"):
        Dataroot(broken, "v1.0-trainval")
    with pytest.raises(FileNotFoundError, match="no v1.0-"):
        Dataroot(broken / "samples")


def test_splits_json(broken: Path) -> None:
    # a predefined name in splits.json is ignored, as the devkit's get_scenes_of_split does
    (broken / "v1.0-mini" / "splits.json").write_text(json.dumps({"mine": ["scene-0916"],
                                                                  "mini_val": ["scene-0061"]}))
    dr = Dataroot(broken)
    assert dr.select_scenes(split="mine") == ["scene-0916"]
    assert devkit.split_scene_names("mini_val", broken, "v1.0-mini") == ("scene-0103", "scene-0916")
    assert dr.select_scenes(["scene-0103", "scene-0916"], split="mini_val") == ["scene-0103", "scene-0916"]


def test_cli_split_selects_the_devkit_scenes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``--split`` of the full dataset's splits, without the devkit: the keyframes of exactly
    the split's scenes (memberships read off the devkit's splits.py by hand)."""
    from fnp import cli
    from fnp.sim.nuscenes_dataroot import write_dataroot

    monkeypatch.setitem(sys.modules, "nuscenes", None)
    names = ["scene-0001", "scene-0003", "scene-0077", "scene-0523"]  # train, val, test, val
    ds = write_dataroot(tmp_path / "root", n_scenes=4, samples_per_scene=2, seed=5, version="v1.0-trainval",
                        scene_names=names, eval_set="val", write_info=False, images=False)
    assert ds.eval_scenes == ["scene-0003", "scene-0523"]
    want = {"val": {"scene-0003", "scene-0523"}, "train": {"scene-0001"}, "test": {"scene-0077"},
            "train_detect": {"scene-0001"}}
    for split, scenes in want.items():
        out = tmp_path / f"{split}.json"
        assert cli.main(["infos", "--nuscenes", str(ds.root), "--split", split, "--format", "mmdet3d",
                         "--out", str(out)]) == 0
        tokens = [d["token"] for d in json.loads(out.read_text())["data_list"]]
        assert tokens == [s.token for s in ds.samples if s.scene in scenes], split
    assert cli.main(["infos", "--nuscenes", str(ds.root), "--split", "mini_val", "--format", "mmdet3d",
                     "--out", str(tmp_path / "none.json")]) == 1

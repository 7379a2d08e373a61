"""fnp export: OpenPCDet / mmdetection3d infos and KITTI labels with pseudo-labels, checked
against the real info fixtures of ../shared/data (layout, conversions, counts) and read
back with fnp's own readers."""

from __future__ import annotations

import contextlib
import io
import pickle
from pathlib import Path

import numpy as np
import pytest

from fnp import cli
from fnp.boxset import BoxSet
from fnp.data import infos, kitti, nuscenes
from fnp.export import mmdet3d as mm
from fnp.export import openpcdet as op
from fnp.export.kitti import label_lines

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
AVOD = DATA / "kitti" / "avod"
PCDET = DATA / "kitti" / "OpenPCDet" / "kitti_infos_train.pkl"
MMDET_KITTI = DATA / "kitti" / "mmdetection3d" / "000008.pkl"
NUSC = DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800.pkl"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA}")


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def make_pseudo(names: list[str], boxes: object, boxes2d: object, scores: object,
           cameras: list[str] | None = None) -> BoxSet:
    """Pseudo-labels as `fnp.data.seekdir` reads them back."""
    return BoxSet.from_names(np.asarray(boxes, np.float64).reshape(-1, 7), names, np.asarray(scores),
                             boxes2d=np.asarray(boxes2d, np.float64).reshape(-1, 4), cameras=cameras)


def gt_as_pseudo(rec: kitti.KittiInfo, classes: set[str], score: float = 0.5) -> BoxSet:
    """The GT objects of ``classes`` as if fnp had found them exactly."""
    lab = rec.labels
    k = [i for i, n in enumerate(lab.names) if n in classes and lab.has_3d[i]]
    return make_pseudo([lab.names[i] for i in k], lab.boxes[k], lab.boxes2d[k], np.full(len(k), score))


def points(fid: str) -> np.ndarray:
    return kitti.load_frame(AVOD, fid, labels=False).points


def run_cli(*argv: str) -> tuple[int, str, str]:
    o, e = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        rc = cli.main(list(argv))
    return rc, o.getvalue(), e.getvalue()


# ---- OpenPCDet ----------------------------------------------------------------------------


def test_num_points_rule_reproduces_openpcdet() -> None:
    """fnp's FOV count reproduces the fixture's num_points_in_gt of every GT object."""
    for r in infos.read_kitti_infos(PCDET):
        a = r.raw["annos"]
        m = len(a["gt_boxes_lidar"])
        got = op.num_points_fov(points(r.frame_id), a["gt_boxes_lidar"], r.kitti_calib, r.image_shape)
        np.testing.assert_array_equal(got, a["num_points_in_gt"][:m])


def test_openpcdet_conversion_of_the_fixture() -> None:
    """Feeding the GT of a class back as pseudo-labels rebuilds its annos rows: camera
    columns, gt_boxes_lidar and point counts as OpenPCDet wrote them."""
    for r in infos.read_kitti_infos(PCDET):
        a = r.raw["annos"]
        names = list(a["name"])
        for cls in {n for n in names if n != "DontCare"}:
            st = op.ExportStats()
            new = op.merge_annos(
                a, gt_as_pseudo(r, {cls}), {cls}, r.kitti_calib, r.image_shape, points(r.frame_id), st
            )
            base = [i for i, n in enumerate(names) if n not in (cls, "DontCare")]
            orig = [i for i, n in enumerate(names) if n == cls]
            rows = list(range(len(base), len(base) + len(orig)))
            np.testing.assert_allclose(new["location"][rows], a["location"][orig], atol=1e-4)
            np.testing.assert_allclose(new["dimensions"][rows], a["dimensions"][orig], atol=1e-6)
            np.testing.assert_allclose(wrap(new["rotation_y"][rows] - a["rotation_y"][orig]), 0, atol=1e-6)
            np.testing.assert_allclose(new["gt_boxes_lidar"][rows], a["gt_boxes_lidar"][orig], atol=1e-4)
            np.testing.assert_array_equal(new["num_points_in_gt"][rows], a["num_points_in_gt"][orig])
            np.testing.assert_allclose(new["bbox"][rows], a["bbox"][orig])
            assert st.novel_gt_removed == len(orig) and st.pseudo_added[cls] == len(orig)


def test_openpcdet_export_layout_and_read_back(tmp_path: Path) -> None:
    raw = pickle.loads(PCDET.read_bytes())
    recs = infos.read_kitti_infos(PCDET)
    novel = {"Pedestrian", "Cyclist"}
    rng = np.random.default_rng(0)
    entries, pseudo = [], {}
    for r in recs:
        # pseudo-labels: the GT of the novel classes, moved a little (so they differ from GT)
        p = gt_as_pseudo(r, novel)
        moved = p.boxes.copy()
        moved[:, :2] += rng.normal(0, 0.2, (len(p), 2))
        moved[:, 6] += rng.normal(0, 0.1, len(p))
        p = make_pseudo(p.names, moved, p.boxes2d, rng.uniform(0.3, 0.9, len(p)))
        pseudo[r.frame_id] = p
        e = dict(r.raw)
        e["annos"] = op.merge_annos(
            r.raw["annos"], p, novel, r.kitti_calib, r.image_shape, points(r.frame_id), op.ExportStats()
        )
        entries.append(e)
    for e, r0 in zip(entries, raw, strict=True):
        a, a0 = e["annos"], r0["annos"]
        assert set(a) == set(a0)  # the fixture's keys, no more, no fewer
        for key in a0:
            assert a[key].dtype == a0[key].dtype, key
            assert a[key].shape[1:] == a0[key].shape[1:], key
        n, m = len(a["name"]), len(a["gt_boxes_lidar"])
        assert all(len(a[k]) == n for k in op.ROW_FIELDS)
        assert list(a["index"]) == list(range(m)) + [-1] * (n - m)
        assert all(nm == "DontCare" for nm in a["name"][m:]) and "DontCare" not in a["name"][:m]
        # base GT rows unchanged, field by field
        base0 = [i for i, nm in enumerate(a0["name"]) if nm not in novel and nm != "DontCare"]
        for key in op.ROW_FIELDS:
            if key != "index":
                np.testing.assert_array_equal(a[key][: len(base0)], a0[key][base0], err_msg=key)
        np.testing.assert_array_equal(a["gt_boxes_lidar"][: len(base0)], a0["gt_boxes_lidar"][base0])
        assert (a["score"][: len(base0)] == -1).all()
    p = tmp_path / "kitti_infos_train_fnp.pkl"
    p.write_bytes(pickle.dumps(entries))
    for back, r in zip(infos.read_kitti_infos(p), recs, strict=True):
        lab = back.labels
        # the annos are consistent: LiDAR boxes recomputed from the camera columns = gt_boxes_lidar
        np.testing.assert_allclose(lab.boxes_3d, back.raw["annos"]["gt_boxes_lidar"], atol=1e-5)
        pl = pseudo[r.frame_id]
        rows = [i for i, nm in enumerate(lab.names_3d) if nm in novel]
        assert [lab.names_3d[i] for i in rows] == pl.names
        got = lab.boxes_3d[rows]
        np.testing.assert_allclose(got[:, :6], pl.boxes[:, :6], atol=1e-4)  # float32 location
        np.testing.assert_allclose(wrap(got[:, 6] - pl.boxes[:, 6]), 0, atol=1e-6)


def test_gt_database_layout(tmp_path: Path) -> None:
    recs = infos.read_kitti_infos(PCDET)
    entries = [dict(r.raw) for r in recs]
    st = op.ExportStats()
    db_dir, dbinfos = tmp_path / "gt_database_fnp", tmp_path / "kitti_infos_fnp_dbinfos.pkl"
    op.write_gt_database(entries, points, db_dir, dbinfos, tmp_path, st)
    db = pickle.loads(dbinfos.read_bytes())
    m_total = sum(len(e["annos"]["gt_boxes_lidar"]) for e in entries)
    assert sum(len(v) for v in db.values()) == m_total == st.db_objects
    keys = {
        "name",
        "path",
        "image_idx",
        "gt_idx",
        "box3d_lidar",
        "num_points_in_gt",
        "difficulty",
        "bbox",
        "score",
    }
    import fnp

    for name, rows in db.items():
        for d in rows:
            assert set(d) == keys and d["name"] == name
            f = tmp_path / d["path"]
            assert f.name == f"{d['image_idx']}_{name}_{d['gt_idx']}.bin"
            pts = np.fromfile(f, dtype=np.float32).reshape(-1, 4)
            assert len(pts) == d["num_points_in_gt"]
            box = np.asarray(d["box3d_lidar"], np.float32)
            full = points(d["image_idx"])
            assert fnp.points_in_boxes(full, box[None])[0] == len(pts)  # the full scan, not the FOV
            shifted = pts.copy()
            shifted[:, :3] += box[:3]
            assert fnp.points_in_boxes(shifted, box[None], margin=1e-3)[0] == len(pts)
    # a second export replaces the folder as a whole
    op.write_gt_database(entries[:1], points, db_dir, dbinfos, tmp_path, op.ExportStats())
    assert {f.name.split("_")[0] for f in db_dir.iterdir()} == {"000000"}
    assert not list(tmp_path.glob("*.fnp-*"))


# ---- mmdetection3d -------------------------------------------------------------------------


def test_mmdet3d_kitti_conversion_of_the_fixture() -> None:
    """fnp's LiDAR boxes of the 000008 GT, written as mmdetection3d instances, give the
    fixture's bbox_3d (camera box, bottom centre), center_2d and depth; the instance keys
    and value types are the fixture's."""
    raw = pickle.loads(MMDET_KITTI.read_bytes())
    (r,) = infos.read_kitti_infos(MMDET_KITTI)
    cats = mm.categories_with(raw["metainfo"], {"Car"}, mm.DEFAULT_CATEGORIES["kitti"])
    assert cats["Car"] == 2 and cats["Pedestrian"] == 0
    inst = mm.kitti_instances(
        r.raw,
        gt_as_pseudo(r, {"Car"}),
        {"Car"},
        cats,
        {v: k for k, v in cats.items()},
        r.kitti_calib,
        points("000008"),
        op.ExportStats(),
    )
    old = raw["data_list"][0]["instances"]
    assert len(inst) == len(old)
    for new, ref in zip(inst, old, strict=True):
        assert set(new) == set(ref)
        for key, v in ref.items():
            assert type(new[key]) is type(v), key
        if ref["bbox_label_3d"] < 0:
            assert new == ref | {"index": new["index"], "group_id": new["group_id"]}
            continue
        np.testing.assert_allclose(new["bbox_3d"], ref["bbox_3d"], atol=2e-3)
        np.testing.assert_allclose(new["center_2d"], ref["center_2d"], atol=0.05)
        assert abs(new["depth"] - ref["depth"]) < 2e-3
        assert new["bbox_label_3d"] == ref["bbox_label_3d"] == 2
        assert abs(new["num_lidar_pts"] - ref["num_lidar_pts"]) <= 0.02 * ref["num_lidar_pts"] + 2
    # mmdetection3d's difficulty rule (h > 40 px) on the fixture's rows
    b2 = np.array([i["bbox"] for i in old])
    got = mm.mmdet3d_difficulty(
        b2, np.array([i["truncated"] for i in old]), np.array([i["occluded"] for i in old])
    )
    np.testing.assert_array_equal(got, [i["difficulty"] for i in old])


def test_mmdet3d_nuscenes_conversion_and_read_back(tmp_path: Path) -> None:
    raw = pickle.loads(NUSC.read_bytes())
    d = raw["data_list"][0]
    (s,) = infos.read_nuscenes_infos(NUSC)
    novel = {"pedestrian", "bicycle"}
    k = [i for i, lab in enumerate(s.labels) if lab >= 0 and nuscenes.CLASSES[lab] in novel]
    p = make_pseudo([nuscenes.CLASSES[s.labels[i]] for i in k], s.boxes[k], np.zeros((len(k), 4)),
                    np.full(len(k), 0.7))
    cats = mm.categories_with(raw["metainfo"], novel | {"stroller"}, mm.DEFAULT_CATEGORIES["nuscenes"])
    assert cats["stroller"] == 10 and cats["car"] == 0
    st = op.ExportStats()
    pts = nuscenes.read_pcd_bin(s.lidar_path)
    inst, cam = mm.nuscenes_instances(d, p, novel, cats, {v: kk for kk, v in cats.items()}, pts, st)
    assert len(inst) == len(d["instances"]) and st.novel_gt_removed == len(k)
    ref = d["instances"][0]
    for new in inst[-len(k) :]:
        assert set(new) == set(ref) | {"score"}
        for key, v in ref.items():
            assert type(new[key]) is type(v), key
    assert all(
        nuscenes.CLASSES[ci["bbox_label_3d"]] not in novel
        for rows in cam.values()
        for ci in rows
        if ci["bbox_label_3d"] >= 0
    )
    out = {
        **raw,
        "metainfo": {**raw["metainfo"], "categories": cats},
        "data_list": [{**d, "instances": inst, "cam_instances": cam}],
    }
    f = tmp_path / "nus_fnp.pkl"
    f.write_bytes(pickle.dumps(out))
    (back,) = infos.read_nuscenes_infos(f, data_root=NUSC.parent)
    rows = [i for i, lab in enumerate(back.labels) if lab >= 0 and nuscenes.CLASSES[lab] in novel]
    np.testing.assert_array_equal(back.boxes[rows], p.boxes)  # fnp's box is mmdet3d's nuScenes box
    keep = [i for i, lab in enumerate(s.labels) if not (lab >= 0 and nuscenes.CLASSES[lab] in novel)]
    np.testing.assert_array_equal(back.boxes[: len(keep)], s.boxes[keep])


def test_mmdet3d_nuscenes_cam_instances_of_pseudo_labels_match_the_converter() -> None:
    """GT boxes exported as pseudo-labels (with the camera of each of the fixture's own
    ``cam_instances`` rows) give that row back: the camera box, its projection and depth."""
    raw = pickle.loads(NUSC.read_bytes())
    d = raw["data_list"][0]
    novel = {"pedestrian", "barrier", "car"}
    cats = mm.categories_with(raw["metainfo"], novel, mm.DEFAULT_CATEGORIES["nuscenes"])
    id_to_name = {v: k for k, v in cats.items()}
    names, boxes, cams, want = [], [], [], []
    lidar = np.array([i["bbox_3d"] for i in d["instances"]], np.float64)
    for cam, rows in d["cam_instances"].items():
        t = np.asarray(d["images"][cam]["lidar2cam"])
        centres = lidar[:, :3] @ t[:3, :3].T + t[:3, 3]
        for ci in rows:
            if id_to_name.get(ci["bbox_label_3d"]) not in novel:
                continue
            j = int(np.argmin(np.linalg.norm(centres - np.asarray(ci["bbox_3d"][:3]), axis=1)))
            names.append(id_to_name[ci["bbox_label_3d"]])
            boxes.append(lidar[j])
            cams.append(cam)
            want.append(ci)
    assert len(want) > 20
    p = make_pseudo(names, np.array(boxes), np.array([w["bbox"] for w in want]), np.full(len(want), 0.5),
                    cams)
    st = op.ExportStats()
    _, cam = mm.nuscenes_instances(d, p, novel, cats, id_to_name, None, st)
    assert st.cam_instances_added == len(want)
    got = [r for rows in cam.values() for r in rows if "score" in r]
    got_by_cam = {c: [r for r in cam[c] if "score" in r] for c in cam}
    order = {c: 0 for c in cam}
    for w, c in zip(want, cams, strict=True):
        g = got_by_cam[c][order[c]]
        order[c] += 1
        np.testing.assert_allclose(g["bbox_3d"][:6], w["bbox_3d"][:6], atol=2e-2)
        dyaw = (g["bbox_3d"][6] - w["bbox_3d"][6] + np.pi) % (2 * np.pi) - np.pi
        assert abs(dyaw) < 2e-3
        np.testing.assert_allclose(g["center_2d"], w["center_2d"], atol=1.0)
        assert abs(g["depth"] - w["depth"]) < 2e-2
        assert set(g) == set(w) | {"score"} and g["bbox_label_3d"] == w["bbox_label_3d"]
        assert 0 <= g["attr_label"] < len(mm.MMDET3D_NUSCENES_ATTRIBUTES)
    assert len(got) == len(want)
    # without cameras (a per-sample file of an older fnp): no rows, and the summary says so
    st = op.ExportStats()
    mm.nuscenes_instances(d, make_pseudo(p.names, p.boxes, p.boxes2d, p.scores), novel, cats, id_to_name,
                          None, st)
    assert st.cam_instances_added == 0 and any("without their cameras" in n for n in st.notes)


# ---- KITTI labels --------------------------------------------------------------------------


def test_kitti_label_lines(tmp_path: Path) -> None:
    r = infos.read_kitti_infos(PCDET)[1]  # Truck, Car, Cyclist, 4 DontCare
    p = gt_as_pseudo(r, {"Cyclist"})
    lines = label_lines(r.labels, {"Cyclist"}, p, r.kitti_calib)
    assert [ln.split()[0] for ln in lines] == ["Truck", "Car", "Cyclist"] + ["DontCare"] * 4
    assert all(len(ln.split()) == 15 for ln in lines)
    back = kitti.parse_label_lines(lines, r.kitti_calib)
    ref = kitti.read_labels(
        AVOD / "training" / "label_2" / "000001.txt", AVOD / "training" / "calib" / "000001.txt"
    )
    np.testing.assert_allclose(back.boxes_3d, ref.boxes_3d, atol=2e-3)
    np.testing.assert_allclose(back.boxes2d, ref.boxes2d, atol=1e-3)
    assert back.occluded[2] == 0 and back.truncated[2] == 0  # a pseudo-label: unknown


def test_kitti_label_lines_use_only_novel_pseudo_labels() -> None:
    """Pseudo-labels of base classes are not written: base classes keep their GT (the
    export used to append every pseudo-label, e.g. a second, seeker-made Car)."""
    from fnp.export.openpcdet import ExportStats

    r = infos.read_kitti_infos(PCDET)[1]  # Truck, Car, Cyclist, 4 DontCare
    p = gt_as_pseudo(r, {"Car", "Cyclist"})  # a Car pseudo-label too
    stats = ExportStats()
    lines = label_lines(r.labels, {"Cyclist"}, p, r.kitti_calib, stats)
    assert [ln.split()[0] for ln in lines] == ["Truck", "Car", "Cyclist"] + ["DontCare"] * 4
    assert stats.base_kept == 2 and stats.novel_gt_removed == 1
    assert stats.pseudo_added == {"Cyclist": 1} and stats.pseudo_other == {"Car": 1}


# ---- the command ---------------------------------------------------------------------------


def test_fnp_export_end_to_end(tmp_path: Path) -> None:
    seek_out = tmp_path / "seek"
    rc, out, err = run_cli(
        "seek", str(AVOD), "--out", str(seek_out), "--frames", "0", "1", "2", "3", "4", "5", "--gt2d"
    )
    assert rc == 0, err
    target = tmp_path / "data" / "kitti_infos_train_fnp.pkl"
    rc, out, err = run_cli(
        "export",
        str(seek_out),
        "--format",
        "openpcdet",
        "--infos",
        str(PCDET),
        "--novel",
        "Pedestrian",
        "Cyclist",
        "--out",
        str(target),
    )
    assert rc == 0, err
    assert "novel GT removed 3" in out and "pseudo-labels added: " in out
    back = infos.read_kitti_infos(target)
    assert len(back) == 6 and (tmp_path / "data" / "gt_database_fnp").is_dir()
    assert (tmp_path / "data" / "kitti_infos_train_fnp_dbinfos.pkl").is_file()
    # pseudo-labels are the seek's: same classes and boxes as OUT/<id>.txt
    from fnp.data.seekdir import read_kitti

    for b in back:
        pl = read_kitti(seek_out, b.frame_id, b.kitti_calib).of_classes({"Pedestrian", "Cyclist"})
        rows = [i for i, n in enumerate(b.labels.names_3d) if n in ("Pedestrian", "Cyclist")]
        np.testing.assert_allclose(b.labels.boxes_3d[rows][:, :6], pl.boxes[:, :6], atol=1e-4)
        np.testing.assert_allclose(np.asarray(b.raw["annos"]["score"])[rows], pl.scores)
    rc, out, err = run_cli(
        "export",
        str(seek_out),
        "--format",
        "kitti",
        "--infos",
        str(PCDET),
        "--novel",
        "Pedestrian",
        "--out",
        str(tmp_path / "label_2"),
    )
    assert rc == 0, err
    assert sorted(f.stem for f in (tmp_path / "label_2").iterdir()) == [f"{i:06d}" for i in range(6)]
    # mmdet3d from a KITTI info whose frame was not sought: an error naming it, or --skip-missing
    rc, out, err = run_cli(
        "export",
        str(seek_out),
        "--format",
        "mmdet3d",
        "--infos",
        str(MMDET_KITTI),
        "--novel",
        "Car",
        "--out",
        str(tmp_path / "mm.pkl"),
    )
    assert rc == 1 and "000008" in err and "--skip-missing" in err
    rc, out, err = run_cli(
        "export",
        str(seek_out),
        "--format",
        "mmdet3d",
        "--infos",
        str(MMDET_KITTI),
        "--novel",
        "Car",
        "--out",
        str(tmp_path / "mm.pkl"),
        "--skip-missing",
    )
    assert rc == 0 and "1 frames without pseudo-labels" in out
    # the wrong info format for a format
    rc, out, err = run_cli(
        "export",
        str(seek_out),
        "--format",
        "openpcdet",
        "--infos",
        str(MMDET_KITTI),
        "--novel",
        "Car",
        "--out",
        str(tmp_path / "x.pkl"),
        "--skip-missing",
    )
    assert rc == 1 and "needs OpenPCDet KITTI infos" in err


def test_openpcdet_nuscenes_export(tmp_path: Path) -> None:
    """OpenPCDet nuScenes infos (built from the shared sample, see test_infos): base rows
    unchanged, pseudo rows read back, the 10-sweep GT database layout."""
    from test_infos import to_openpcdet

    d = pickle.loads(NUSC.read_bytes())["data_list"][0]
    e = to_openpcdet(d)
    info = tmp_path / "nuscenes_infos_10sweeps_train.pkl"
    info.write_bytes(pickle.dumps([e]))
    (s,) = infos.read_nuscenes_infos(info, data_root=NUSC.parent)
    novel = {"pedestrian"}
    k = [i for i, lab in enumerate(s.labels) if lab == nuscenes.CLASSES.index("pedestrian")]
    moved = s.boxes[k] + [0.1, 0, 0, 0, 0, 0, 0]
    p = make_pseudo(["pedestrian"] * len(k), moved, np.zeros((len(k), 4)), np.full(len(k), 0.6))
    st = op.ExportStats()
    new = op.merge_nuscenes_entry(e, p, novel, nuscenes.read_pcd_bin(s.lidar_path), st)
    keep = [i for i, nm in enumerate(e["gt_names"]) if nm not in novel]
    for key in op.NUSC_ROW_FIELDS:
        assert new[key].dtype.kind == np.asarray(e[key]).dtype.kind, key
        assert new[key].shape[1:] == np.asarray(e[key]).shape[1:], key
        assert len(new[key]) == len(keep) + len(k), key
        np.testing.assert_array_equal(new[key][: len(keep)], np.asarray(e[key])[keep], err_msg=key)
    assert st.novel_gt_removed == len(k) == st.pseudo_added["pedestrian"]
    out = tmp_path / "nuscenes_infos_10sweeps_train_fnp.pkl"
    out.write_bytes(pickle.dumps([new]))
    (back,) = infos.read_nuscenes_infos(out, data_root=NUSC.parent)
    np.testing.assert_allclose(back.boxes[len(keep) :], p.boxes)
    # GT database with the stacked cloud (no sweeps listed here: keyframe, lag 0)
    db_dir, dbinfos = tmp_path / "gt_database_fnp", tmp_path / "dbinfos.pkl"
    pts5 = nuscenes.load_sample(back, sweeps=9)[0].points
    op.write_nuscenes_gt_database([new], lambda i: pts5, db_dir, dbinfos, tmp_path, st)
    db = pickle.loads(dbinfos.read_bytes())
    assert sum(len(v) for v in db.values()) == len(new["gt_names"])
    row = db["pedestrian"][-1]
    assert set(row) == {"name", "path", "image_idx", "gt_idx", "box3d_lidar", "num_points_in_gt"}
    assert row["box3d_lidar"].shape == (9,) and row["image_idx"] == 0
    assert np.fromfile(tmp_path / row["path"], np.float32).size == 5 * row["num_points_in_gt"]


# ---- a full disk in the GT database (issue 27 item 11) ----------------------------------------


def _full_disk_writes(monkeypatch: pytest.MonkeyPatch, after: int = 2) -> None:
    """``Path.write_bytes`` of GT database files raises ENOSPC after ``after`` files, the
    way a real ``write`` does: an OSError without a file name."""
    import errno

    real = Path.write_bytes
    n = [0]

    def full(self: Path, data: bytes) -> int:
        if self.suffix == ".bin" and ".fnp-tmp-" in self.parent.name:
            n[0] += 1
            if n[0] > after:
                raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", full)


def test_full_disk_in_the_gt_database_names_the_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seek_out = tmp_path / "seek"
    rc, _, err = run_cli("seek", str(AVOD), "--out", str(seek_out), "--frames", "0", "1", "2", "--gt2d")
    assert rc == 0, err
    data = tmp_path / "data"
    old_db = data / "gt_database_fnp"
    old_db.mkdir(parents=True)
    (old_db / "old.bin").write_bytes(b"old")
    _full_disk_writes(monkeypatch)
    rc, _, err = run_cli("export", str(seek_out), "--format", "openpcdet", "--infos", str(PCDET), "--novel",
                         "Pedestrian", "--out", str(data / "kitti_infos_train_fnp.pkl"), "--skip-missing")
    monkeypatch.undo()
    lines = err.strip().splitlines()
    msg = lines[-1].split("\r")[-1]
    assert rc == 1 and "Traceback" not in err and msg.startswith("fnp export: error: "), err
    assert "No space left on device" in msg and str(old_db) in msg, msg
    # the old database is whole, no temporary folder is left, no dbinfos half-written
    assert sorted(p.name for p in old_db.iterdir()) == ["old.bin"]
    assert sorted(p.name for p in data.iterdir()) == ["gt_database_fnp", "kitti_infos_train_fnp.pkl"]


def test_full_disk_in_the_nuscenes_gt_database_names_the_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from test_infos import to_openpcdet

    d = pickle.loads(NUSC.read_bytes())["data_list"][0]
    e = to_openpcdet(d)
    assert len(e["gt_names"]) > 2
    _full_disk_writes(monkeypatch)
    db_dir = tmp_path / "gt_database_fnp"
    with pytest.raises(OSError) as err:
        op.write_nuscenes_gt_database([e], lambda i: np.zeros((10, 5), np.float32), db_dir,
                                      tmp_path / "dbinfos.pkl", tmp_path, op.ExportStats())
    assert err.value.errno == 28 and str(db_dir) in str(err.value) and err.value.filename is not None
    assert list(tmp_path.iterdir()) == []

"""Synthetic nuScenes dataroot, GT loading (dataroot / mmdet3d info / OpenPCDet info) and the
``fnp eval`` command (nuScenes and KITTI). No nuscenes-devkit needed (tests/devkit has the
cross-check against the official evaluation)."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
from kitti_fixtures import synthetic_kitti_folders

from fnp import cli
from fnp.classes import NUSC_CLASSES
from fnp.data.nuscenes_results import SampleDetections, write_results
from fnp.eval import nuscenes_eval
from fnp.eval.nuscenes_files import load_gt, results_frames
from fnp.sim.nuscenes_dataroot import write_dataroot


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    return write_dataroot(tmp_path_factory.mktemp("nusc"), n_scenes=2, samples_per_scene=3, seed=4)


def _perfect(ds, attributes=True):
    """The GT of every eval keyframe that has LiDAR points, as detections."""
    out = []
    for s in ds.eval_samples():
        k = s.num_lidar_pts > 0
        out.append(SampleDetections(
            s.token, s.boxes[k], np.linspace(0.9, 0.5, int(k.sum())),
            list(np.asarray(s.names)[k]), s.lidar2ego, s.ego2global, velocity=s.velocity[k],
            attributes=list(np.asarray(s.attributes)[k]) if attributes else None))
    return out


def test_dataroot_tables_link_up(ds):
    v = ds.root / ds.version
    tabs = {p.stem: json.loads(p.read_text()) for p in v.glob("*.json")}
    assert set(tabs) >= {"scene", "sample", "sample_data", "ego_pose", "calibrated_sensor",
                         "sensor", "sample_annotation", "instance", "category", "attribute",
                         "visibility", "log", "map"}
    tok = {n: {r["token"] for r in rows} for n, rows in tabs.items()}
    for sd in tabs["sample_data"]:
        assert sd["sample_token"] in tok["sample"] and sd["ego_pose_token"] in tok["ego_pose"]
        assert sd["calibrated_sensor_token"] in tok["calibrated_sensor"]
        assert (ds.root / sd["filename"]).is_file()
    anns = {a["token"]: a for a in tabs["sample_annotation"]}
    for a in anns.values():
        assert a["next"] == "" or anns[a["next"]]["prev"] == a["token"]
        assert a["instance_token"] in tok["instance"]
    assert {log for m in tabs["map"] for log in m["log_tokens"]} == tok["log"]
    assert (ds.root / tabs["map"][0]["filename"]).is_file()
    assert [s["name"] for s in tabs["scene"]] == ["scene-0103", "scene-0916"]
    # LiDAR files are (x, y, z, intensity, ring) float32 and hold the objects' points
    s = ds.samples[1]
    pts = np.fromfile(s.lidar_path, dtype="<f4").reshape(-1, 5)
    import fnp

    counts = fnp.points_in_boxes(pts[:, :3], s.boxes.astype(np.float32), margin=0.05)
    # points move with their box, so a box holds (at least most of) its own points
    assert (counts >= 0.9 * s.num_lidar_pts).mean() > 0.9


def test_info_loads_with_fnp_reader(ds):
    """fnp's own info reader takes the written info: points, six cameras, JPEG sizes."""
    from fnp.data.infos import load_info_frame
    from fnp.data.nuscenes import jpeg_size

    fr = load_info_frame(ds.info_path)
    s = ds.eval_samples()[0]
    assert fr.token == s.token and len(fr.cameras) == 6
    assert fr.points.shape[1] == 5 and len(fr.points) > 1000
    np.testing.assert_allclose(fr.boxes, s.boxes, atol=1e-9)
    assert jpeg_size(fr.image_paths[0]) == (fr.cameras[0].width, fr.cameras[0].height)
    # a GT box centre lands where the camera chain (lidar2cam, K) puts it
    import fnp

    uvd = fnp.project_points(s.boxes[:, :3], fr.cameras[0])
    sim_uvd = fnp.project_points(s.boxes[:, :3] @ np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]),
                                 ds_sim_cameras()[0])
    np.testing.assert_allclose(uvd, sim_uvd, rtol=1e-4, atol=1e-3)


def ds_sim_cameras():
    from fnp.sim import nuscenes_cameras

    return nuscenes_cameras()


def test_dataroot_gt_equals_info_gt_and_velocities(ds):
    a = load_gt(ds.root, ds.version, "mini_val")
    b = load_gt(ds.info_path)
    assert a.tokens == b.tokens == [s.token for s in ds.eval_samples()]
    for t in a.tokens:
        ga, gb = a.frames[t], b.frames[t]
        assert ga.names.tolist() == gb.names.tolist()
        np.testing.assert_allclose(ga.boxes[:, :6], gb.boxes[:, :6], atol=1e-6)
        dyaw = (ga.boxes[:, 6] - gb.boxes[:, 6] + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(dyaw, 0.0, atol=1e-6)
        np.testing.assert_allclose(ga.ego_dist, gb.ego_dist, atol=1e-6)
        # the devkit-style finite-difference velocity equals the simulated one (constant motion)
        np.testing.assert_allclose(ga.velocity, gb.velocity, atol=1e-5)
    assert a.has_attributes and not b.has_attributes


def test_perfect_results_cli(ds, tmp_path, capsys):
    results = tmp_path / "results_nusc.json"
    write_results(results, _perfect(ds))
    out = tmp_path / "m.json"
    assert cli.main(["eval", "--nuscenes", str(ds.root), "--results", str(results),
                     "--json", str(out), "--split", "setting2"]) == 0
    text = capsys.readouterr().out
    assert "official NDS" in text and "AP_N" in text and "AR_N" in text
    js = json.loads(out.read_text())
    gt = load_gt(ds.root)
    present = {c for g in gt.frames.values() for c, n in zip(g.names, g.num_pts, strict=True)
               if n > 0}
    for c in NUSC_CLASSES:
        assert js["per_class"][c]["AP"] == pytest.approx(1.0 if c in present else 0.0), c
    assert js["mAP"] == pytest.approx(len(present) / 10)
    assert js["NDS_variant"] == "official"
    assert js["tp_errors"]["trans_err"] < 1e-6 + (10 - len(present)) / 10
    assert js["split"] == "setting2" and js["AR_N"] is not None
    assert set(js) >= {"mAP", "NDS", "per_class", "tp_errors", "AP_B", "AP_N", "AR_N"}
    # the info file as GT: same mAP, attributes unknown -> the no_attr variant
    assert cli.main(["eval", "--nuscenes", str(ds.info_path), "--results", str(results),
                     "--json", str(out)]) == 0
    js2 = json.loads(out.read_text())
    assert js2["mAP"] == pytest.approx(js["mAP"]) and js2["NDS_variant"] == "no_attr"


def test_openpcdet_info_gt(ds, tmp_path):
    """An OpenPCDet-style info list of the same keyframes gives the same GT frames."""
    infos = []
    for s in ds.eval_samples():
        keep = s.num_lidar_pts > 0  # OpenPCDet keeps lidar + radar > 0 only
        infos.append({
            "lidar_path": f"samples/LIDAR_TOP/{s.lidar_path.name}", "sweeps": [],
            "token": s.token,
            "ref_from_car": np.linalg.inv(s.lidar2ego),
            "car_from_global": np.linalg.inv(s.ego2global),
            "gt_boxes": np.column_stack([s.boxes, s.velocity])[keep],
            "gt_names": np.asarray(s.names)[keep],
            "num_lidar_pts": s.num_lidar_pts[keep], "num_radar_pts": np.zeros(int(keep.sum())),
        })
    p = tmp_path / "nuscenes_infos_10sweeps_val.pkl"
    p.write_bytes(pickle.dumps(infos))
    a, b = load_gt(p), load_gt(ds.info_path)
    for t in a.tokens:
        keep = b.frames[t].num_pts > 0
        np.testing.assert_allclose(a.frames[t].boxes, b.frames[t].boxes[keep], atol=1e-9)


def test_results_errors(ds, tmp_path, capsys):
    results = tmp_path / "r.json"
    dets = _perfect(ds)
    write_results(results, dets[:-1])  # one sample short
    assert cli.main(["eval", "--nuscenes", str(ds.root), "--results", str(results)]) == 1
    assert "samples differ" in capsys.readouterr().err
    data = json.loads(json.dumps({"meta": {}, "results": {d.token: [] for d in dets}}))
    tok = dets[0].token
    data["results"][tok] = [{"sample_token": tok, "translation": [0, 0, 0], "size": [1, 0, 1],
                             "rotation": [1, 0, 0, 0], "velocity": [0, 0],
                             "detection_name": "car", "detection_score": 0.3,
                             "attribute_name": ""}]
    results.write_text(json.dumps(data))
    assert cli.main(["eval", "--nuscenes", str(ds.root), "--results", str(results)]) == 1
    err = capsys.readouterr().err
    assert f"results['{tok}'][0].size" in err and len(err.strip().splitlines()) == 1
    assert cli.main(["eval", "--nuscenes", str(ds.root)]) == 1
    assert "go together" in capsys.readouterr().err
    assert cli.main(["eval"]) == 1


def test_nds_variants_by_input(ds, tmp_path):
    results = tmp_path / "r.json"
    with pytest.warns(UserWarning, match="mAVE"):
        write_results(results, [SampleDetections(d.token, d.boxes, d.scores, d.names, d.lidar2ego,
                                                 d.ego2global) for d in _perfect(ds)])
    gt = load_gt(ds.root)
    res = nuscenes_eval(*results_frames(results, gt)[1:])
    assert res.nds_variant == "no_vel"
    assert res.nds == pytest.approx((5 * res.mean_ap + sum(
        max(0.0, 1 - res.mean_tp_errors[m]) for m in ("trans_err", "scale_err", "orient_err",
                                                      "attr_err"))) / 9)
    forced = nuscenes_eval(*results_frames(results, gt)[1:], nds_variant="official")
    assert forced.nds == pytest.approx(forced.nds_devkit)
    with pytest.raises(ValueError, match="nds_variant"):
        nuscenes_eval(*results_frames(results, gt)[1:], nds_variant="nope")


def test_write_dataroot_errors(tmp_path):
    from fnp.sim import make_frame

    with pytest.raises(ValueError, match="nuScenes-profile"):
        write_dataroot(tmp_path, [make_frame(0, "kitti")])
    with pytest.raises(ValueError, match="samples_per_scene"):
        write_dataroot(tmp_path, n_scenes=1, samples_per_scene=0)
    with pytest.raises(ValueError, match="scene_names"):
        write_dataroot(tmp_path, [make_frame(0)] * 11)


# ------------------------------------------------------------------------------------------
# KITTI folders
# ------------------------------------------------------------------------------------------


def _kitti_folders(tmp):
    """A few synthetic KITTI frames as label_2 / calib / pred folders (pred = GT, score 1)."""
    return synthetic_kitti_folders(tmp, 4)


def test_kitti_cli_split_file_json_and_warnings(tmp_path, capsys):
    label, calib, pred = _kitti_folders(tmp_path)
    (pred / "000003.txt").unlink()
    # a zero-size row in frame 0: kept as an unmatched detection, named by file and line
    rows = (pred / "000000.txt").read_text().splitlines()
    parts = rows[0].split()
    parts[8:11] = ["0.0", "0.0", "0.0"]
    (pred / "000000.txt").write_text("\n".join([*rows, " ".join(parts)]) + "\n")
    # and a zero-width 2D box in the GT of frame 1: a warning too, not an abort
    g_rows = (label / "000001.txt").read_text().splitlines()
    gp = g_rows[0].split()
    gp[6] = gp[4]
    (label / "000001.txt").write_text("\n".join([" ".join(gp), *g_rows[1:]]) + "\n")
    split = tmp_path / "val.txt"
    split.write_text("0\n1\n3")
    out = tmp_path / "k.json"
    rc = cli.main(["eval", str(pred), str(label), "--calib-dir", str(calib), "--split-file",
                   str(split), "--classes", "Car", "Cyclist", "--json", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "3 frames, 2 prediction files" in cap.out
    assert "1 GT frame(s) have no prediction file" in cap.err and "000003" in cap.err
    assert f"{pred / '000000.txt'}:{len(rows) + 1}" in cap.err
    assert "n/a" in cap.out.split("Cyclist")[1]
    js = json.loads(out.read_text())
    assert js["frames_without_predictions"] == ["000003"] and js["degenerate_predictions"] == 1
    assert js["degenerate_gt"] == 1 and f"{label / '000001.txt'}:1" in cap.err
    assert js["classes"]["Cyclist"]["AP_R40"]["3d"]["Moderate"] is None
    assert 0 < js["classes"]["Car"]["AP_R40"]["3d"]["Moderate"] <= 1
    bad = tmp_path / "bad.txt"
    bad.write_text("000001\nabc\n")
    assert cli.main(["eval", str(pred), str(label), "--split-file", str(bad)]) == 1
    assert "bad.txt:2" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------
# The real nuScenes keyframe of shared/data (mmdetection3d info)
# ------------------------------------------------------------------------------------------

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
NUSC_INFO = DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800.pkl"


@pytest.mark.skipif(not NUSC_INFO.is_file(), reason=f"real nuScenes info not found at {NUSC_INFO}")
def test_real_info_gt_round_trip(tmp_path):
    gt = load_gt(NUSC_INFO)
    assert load_gt(NUSC_INFO.with_suffix(".json")).tokens == gt.tokens
    (tok,) = gt.tokens
    g = gt.frames[tok]
    with NUSC_INFO.open("rb") as f:
        info = pickle.load(f)  # noqa: S301 - the shared fixture
    inst = info["data_list"][0]["instances"]
    assert len(g.names) == sum(i["bbox_label_3d"] >= 0 for i in inst)
    # the GT with points as detections, through a results file: AP 1 for every class with GT
    # in range (a detection of a GT without points would be an FP, as in the devkit)
    d = info["data_list"][0]
    seen = [i for i in inst if i["bbox_label_3d"] >= 0
            and i["num_lidar_pts"] + i["num_radar_pts"] > 0]
    lidar = np.array([i["bbox_3d"] for i in seen])
    names = [str(n) for n, p in zip(g.names, g.num_pts, strict=True) if p > 0]
    vel = np.nan_to_num(np.array([i["velocity"] for i in seen]))
    results = tmp_path / "results_nusc.json"
    write_results(results, [SampleDetections(tok, lidar, np.linspace(1, 0.5, len(lidar)), names,
                                             np.array(d["lidar_points"]["lidar2ego"]),
                                             np.array(d["ego2global"]), velocity=vel)])
    toks, gf, df = results_frames(results, gt)
    np.testing.assert_allclose(df[0].boxes[:, :6], gf[0].boxes[gf[0].num_pts > 0, :6], atol=1e-4)
    res = nuscenes_eval(gf, df)
    kept = {n for n, p, e in zip(g.names, g.num_pts, g.ego_dist, strict=True)
            if p > 0 and e < {"traffic_cone": 30, "barrier": 30, "pedestrian": 40,
                              "motorcycle": 40, "bicycle": 40}.get(str(n), 50)}
    for c, cls in enumerate(res.classes):
        assert res.class_ap[c] == pytest.approx(1.0 if cls in kept else 0.0), cls
        if cls in kept:
            assert res.tp_errors["trans_err"][c] < 1e-3 and res.tp_errors["scale_err"][c] < 1e-6
    assert res.nds_variant == "no_attr"


def test_info_label_ids_from_metainfo(ds, tmp_path):
    """Labels are read through metainfo.categories (ids), names with id -1 are not labels."""
    with ds.info_path.open("rb") as f:
        info = pickle.load(f)  # noqa: S301 - written by the test fixture
    cats = info["metainfo"]["categories"]
    swap = {"car": cats["truck"], "truck": cats["car"]}
    info["metainfo"]["categories"] = {**cats, **swap, "static_object.bicycle_rack": -1}
    p = tmp_path / "swapped.pkl"
    p.write_bytes(pickle.dumps(info))
    a, b = load_gt(ds.info_path), load_gt(p)
    for t in a.tokens:
        want = [{"car": "truck", "truck": "car"}.get(n, n) for n in a.frames[t].names]
        assert b.frames[t].names.tolist() == want


def test_split_names_the_devkit_split_of_a_dataroot_or_a_setting(ds, tmp_path, capsys):
    """Issue 25's ``fnp eval --nuscenes DATAROOT --results FILE --split mini_val``: --split is
    the devkit split (as --eval-set); a base/novel setting name there keeps its old meaning
    (as --setting); contradictions and a devkit split of an info file are refused."""
    results = tmp_path / "results_nusc.json"
    write_results(results, _perfect(ds))
    runs = {}
    for name, extra in (("split", ["--split", "mini_val", "--setting", "setting2"]),
                        ("eval_set", ["--eval-set", "mini_val", "--setting", "setting2"]),
                        ("old", ["--split", "setting2", "--eval-set", "mini_val"])):
        out = tmp_path / f"{name}.json"
        assert cli.main(["eval", "--nuscenes", str(ds.root), "--results", str(results),
                         "--json", str(out), *extra]) == 0
        js = json.loads(out.read_text())
        assert js["setting"] == js["split"] == "setting2" and js["eval_set"] == "mini_val", name
        runs[name] = {k: js[k] for k in ("mAP", "NDS", "AP_B", "AP_N", "AR_N", "samples")}
    assert runs["split"] == runs["eval_set"] == runs["old"]
    capsys.readouterr()
    for extra, msg in ((["--split", "mini_val", "--eval-set", "val"], "disagree"),
                       (["--split", "setting1", "--setting", "setting2"], "disagree")):
        assert cli.main(["eval", "--nuscenes", str(ds.root), "--results", str(results), *extra]) == 1
        assert msg in capsys.readouterr().err
    assert cli.main(["eval", "--nuscenes", str(ds.info_path), "--results", str(results),
                     "--split", "mini_val"]) == 1
    assert "an info file" in capsys.readouterr().err

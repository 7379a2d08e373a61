"""fnp.data and the kernels against real KITTI / nuScenes files and the frameworks' info files.

Needs ``shared/data`` next to the repository (see shared/data/README.md); skips otherwise.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import fnp
from fnp.data import infos, kitti, nuscenes

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
pytestmark = pytest.mark.skipif(
    not DATA.is_dir(), reason=f"real data not found at {DATA} (shared/data is not checked out)"
)
AVOD = DATA / "kitti" / "avod"
KITTI_ROOTS = [AVOD, DATA / "kitti" / "Complex-YOLOv3", DATA / "kitti" / "Kazuki-Hara_kitti"]
NUSC_INFO = DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800"


def _load_pickle(path: Path) -> Any:
    with path.open("rb") as f:
        return pickle.load(f)


@pytest.fixture(scope="module")
def pcdet_infos() -> dict[str, dict[str, Any]]:
    infos = _load_pickle(DATA / "kitti" / "OpenPCDet" / "kitti_infos_train.pkl")
    return {i["point_cloud"]["lidar_idx"]: i for i in infos}


FRAMES_0_5 = [f"{i:06d}" for i in range(6)]
ALL_KITTI = [(r, f) for r in KITTI_ROOTS if r.is_dir() for f in kitti.list_frames(r)]


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


# ---------------------------------------------------------------------------------------------
# KITTI vs OpenPCDet's kitti_infos_train.pkl


@pytest.mark.parametrize("fid", FRAMES_0_5)
def test_label_to_lidar_matches_openpcdet(fid: str, pcdet_infos: dict[str, Any]) -> None:
    annos = pcdet_infos[fid]["annos"]
    lab = kitti.load_frame(AVOD, fid).labels
    assert lab is not None
    assert lab.names == list(annos["name"])
    # OpenPCDet's gt_boxes_lidar covers exactly the non-DontCare rows (index >= 0)
    np.testing.assert_array_equal(lab.has_3d, annos["index"] >= 0)
    ref = annos["gt_boxes_lidar"]
    np.testing.assert_allclose(lab.boxes_3d[:, :6], ref[:, :6], rtol=0, atol=1e-4)
    np.testing.assert_allclose(_wrap(lab.boxes_3d[:, 6] - ref[:, 6]), 0, atol=1e-4)
    np.testing.assert_array_equal(lab.difficulty, annos["difficulty"])
    np.testing.assert_allclose(lab.boxes2d, annos["bbox"], atol=1e-4)
    assert (
        tuple(pcdet_infos[fid]["image"]["image_shape"])
        == kitti.load_frame(AVOD, fid).image_size[::-1]
    )


@pytest.mark.parametrize("fid", FRAMES_0_5)
def test_points_in_boxes_matches_num_points_in_gt(fid: str, pcdet_infos: dict[str, Any]) -> None:
    annos = pcdet_infos[fid]["annos"]
    fr = kitti.load_frame(AVOD, fid)
    assert fr.labels is not None
    # OpenPCDet counts over the image-FOV points, DontCare rows get -1
    fov = kitti.fov_mask(fr.points, fr.kitti_calib, *fr.image_size)
    counts = fnp.points_in_boxes(fr.points[fov], fr.labels.boxes_3d, margin=0.0)
    ref = annos["num_points_in_gt"]
    np.testing.assert_array_equal(ref[~fr.labels.has_3d], -1)
    np.testing.assert_array_equal(counts, ref[fr.labels.has_3d])
    # none of these objects straddles the FOV edge: the full cloud gives the same counts
    np.testing.assert_array_equal(fnp.points_in_boxes(fr.points, fr.labels.boxes_3d), counts)


def test_conventions_cyclist_vector() -> None:
    fr = kitti.load_frame(AVOD, "000001")
    assert fr.labels is not None and fr.labels.names[2] == "Cyclist"
    box = fr.labels.boxes[2]
    np.testing.assert_allclose(
        box, [46.1253, -4.5721, -0.0315, 2.02, 0.60, 1.86, -0.0208], atol=1e-4
    )
    assert fnp.points_in_boxes(fr.points, box[None])[0] == 18
    rect, vis = fnp.project_boxes(box[None], fr.calib, mode="clip")
    assert vis[0]
    np.testing.assert_allclose(rect[0], [676.5, 163.9, 688.9, 194.0], atol=0.1)


def test_calib_matches_openpcdet(pcdet_infos: dict[str, Any]) -> None:
    for fid in FRAMES_0_5:
        kc = kitti.load_frame(AVOD, fid).kitti_calib
        c = pcdet_infos[fid]["calib"]  # float32 in the pkl
        np.testing.assert_allclose(kc.P2, c["P2"][:3], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(kc.R0_rect, c["R0_rect"][:3, :3], atol=1e-6)
        np.testing.assert_allclose(kc.Tr_velo_to_cam, c["Tr_velo_to_cam"][:3], atol=1e-6)


# ---------------------------------------------------------------------------------------------
# KITTI vs mmdetection3d's 000008.pkl


@pytest.fixture(scope="module")
def mmdet_000008() -> dict[str, Any]:
    info: dict[str, Any] = _load_pickle(DATA / "kitti" / "mmdetection3d" / "000008.pkl")
    json_info = json.loads((DATA / "kitti" / "mmdetection3d" / "000008.json").read_text())
    assert json_info["data_list"][0]["sample_id"] == 8
    return dict(info["data_list"][0])


def test_calib_from_kitti_matches_mmdet3d_lidar2img(mmdet_000008: dict[str, Any]) -> None:
    fr = kitti.load_frame(AVOD, "000008")
    cam2 = mmdet_000008["images"]["CAM2"]
    ref = np.array(cam2["lidar2img"])[:3]
    P = fr.calib.lidar_to_image
    assert np.abs(P - ref).max() / np.abs(ref).max() < 1e-6
    nz = np.abs(ref) > 1e-3
    np.testing.assert_allclose(P[nz], ref[nz], rtol=1e-6)
    np.testing.assert_allclose(fr.kitti_calib.lidar_to_rect, cam2["lidar2cam"], atol=1e-6)
    assert fr.image_size == (int(cam2["width"]), int(cam2["height"]))
    # the raw matrices give the same camera
    np.testing.assert_allclose(
        fr.kitti_calib.to_calib(*fr.image_size).lidar_to_image, P, rtol=1e-12, atol=1e-9
    )


def test_camera_boxes_match_mmdet3d(mmdet_000008: dict[str, Any]) -> None:
    lab = kitti.load_frame(AVOD, "000008").labels
    assert lab is not None
    inst = [i for i in mmdet_000008["instances"] if i["bbox_label"] >= 0]
    mm = np.array([i["bbox_3d"] for i in inst])  # camera [x, y, z, l, h, w, ry]
    np.testing.assert_allclose(lab.kitti7[lab.has_3d], mm[:, [4, 5, 3, 0, 1, 2, 6]], atol=1e-6)
    # mmdet3d counts (num_lidar_pts) use the FOV points too
    fr = kitti.load_frame(AVOD, "000008")
    fov = kitti.fov_mask(fr.points, fr.kitti_calib, *fr.image_size)
    counts = fnp.points_in_boxes(fr.points[fov], lab.boxes_3d)
    np.testing.assert_array_equal(counts, [i["num_lidar_pts"] for i in inst])


# ---------------------------------------------------------------------------------------------
# projection of GT boxes onto their label 2D boxes, all KITTI frames


@pytest.mark.parametrize("root, fid", ALL_KITTI, ids=[f"{r.name}-{f}" for r, f in ALL_KITTI])
def test_projected_gt_boxes_hit_label_boxes(root: Path, fid: str) -> None:
    fr = kitti.load_frame(root, fid)
    lab = fr.labels
    assert lab is not None
    rects, vis = fnp.project_boxes(lab.boxes_3d, fr.calib, mode="clip")
    assert vis.all()
    label2d = lab.boxes2d[lab.has_3d]
    iou = np.diag(fnp.iou_2d(rects, label2d))
    names = np.array(lab.names_3d)
    untruncated = lab.truncated[lab.has_3d] == 0
    rigid = untruncated & (names != "Pedestrian")
    # cars, vans, trucks, cyclists: the projected 3D box is the 2D box
    assert (iou[rigid] > 0.7).all(), (names[rigid], iou[rigid])
    # pedestrians: the 2D box hugs the body, narrower than the 3D box, but the top and
    # bottom (head, feet) match
    ped = untruncated & (names == "Pedestrian")
    assert (iou[ped] > 0.4).all(), iou[ped]
    np.testing.assert_allclose(rects[ped][:, [1, 3]], label2d[ped][:, [1, 3]], atol=2.5)


def test_kitti_writer_round_trips_real_labels(tmp_path: Path) -> None:
    for root, fid in ALL_KITTI:
        fr = kitti.load_frame(root, fid)
        lab = fr.labels
        assert lab is not None
        scores = np.linspace(0.1, 0.9, int(lab.has_3d.sum()))
        lines = kitti.format_label_lines(
            lab.names_3d, lab.boxes2d[lab.has_3d], lab.boxes_3d, scores, fr.kitti_calib
        )
        out = tmp_path / f"{root.name}_{fid}.txt"
        kitti.write_label_file(out, lines)
        back = kitti.read_labels(out, fr.kitti_calib)
        assert back.names == lab.names_3d and back.has_3d.all()
        np.testing.assert_allclose(back.boxes[:, :6], lab.boxes_3d[:, :6], atol=3e-4)
        np.testing.assert_allclose(_wrap(back.boxes[:, 6] - lab.boxes_3d[:, 6]), 0, atol=1e-4)
        # the label's own camera fields come back (4 decimals vs the label's 2)
        np.testing.assert_allclose(back.kitti7[:, :6], lab.kitti7[lab.has_3d][:, :6], atol=1e-4)
        np.testing.assert_allclose(
            _wrap(back.kitti7[:, 6] - lab.kitti7[lab.has_3d][:, 6]), 0, atol=1e-4
        )
        # OpenPCDet's alpha ~ the label's alpha (observation angle)
        np.testing.assert_allclose(_wrap(back.alpha - lab.alpha[lab.has_3d]), 0, atol=0.02)


def test_kitti_frames_sizes() -> None:
    sizes = {kitti.load_frame(r, f).image_size for r, f in ALL_KITTI}
    assert sizes == {(1242, 375), (1224, 370), (1238, 374)}
    fr = kitti.load_frame(DATA / "kitti" / "Kazuki-Hara_kitti", "007347")
    assert fr.velodyne_path.parent.name == "velodyne_in_image" and len(fr.points) == 19590


# ---------------------------------------------------------------------------------------------
# nuScenes keyframe (mmdetection3d v1.x info)


@pytest.fixture(scope="module", params=["pkl", "json"])
def nusc_frame(request: pytest.FixtureRequest) -> nuscenes.NuScenesFrame:
    return infos.load_info_frame(NUSC_INFO.with_suffix("." + request.param))


def test_nuscenes_frame_contents(nusc_frame: nuscenes.NuScenesFrame) -> None:
    f = nusc_frame
    assert f.token == "ca9a282c9e77460f8360f564131a8af5"
    assert f.points.shape == (34688, 5) and f.points.dtype == np.float32
    assert [c.name for c in f.cameras] == list(nuscenes.CAMERAS)
    assert all((c.width, c.height) == (1600, 900) for c in f.cameras)
    assert all(nuscenes.jpeg_size(p) == (1600, 900) for p in f.image_paths)
    assert f.boxes.shape == (69, 7) and (~f.valid).sum() == 1
    counts = np.bincount(f.labels[f.valid], minlength=10)
    expect = {"pedestrian": 30, "barrier": 22, "car": 8, "traffic_cone": 3, "truck": 2,
              "bicycle": 1, "bus": 1, "construction_vehicle": 1}
    assert {nuscenes.CLASSES[i]: int(n) for i, n in enumerate(counts) if n} == expect
    per_cam = np.bincount(f.cam_boxes.camera, minlength=6)
    np.testing.assert_array_equal(per_cam, [47, 18, 2, 10, 2, 5])


def test_nuscenes_centres_project_to_center_2d(nusc_frame: nuscenes.NuScenesFrame) -> None:
    f = nusc_frame
    cb = f.cam_boxes
    assert (cb.instance >= 0).all()  # every 2D box found its 3D instance
    for c, cal in enumerate(f.cameras):
        sel = cb.camera == c
        centres = f.boxes[cb.instance[sel], :3]
        h = np.c_[centres, np.ones(len(centres))] @ cal.lidar_to_image.T
        np.testing.assert_allclose(h[:, :2] / h[:, 2:], cb.center_2d[sel], atol=0.5)
        np.testing.assert_allclose(h[:, 2], cb.depth[sel], atol=1e-3)
        uvd = fnp.project_points(centres, cal)  # the kernel agrees
        np.testing.assert_allclose(uvd[:, :2], cb.center_2d[sel], atol=0.5)
        np.testing.assert_allclose(uvd[:, 2], cb.depth[sel], rtol=1e-5)
        # the 3D box's projection covers its 2D box
        rects, vis = fnp.project_boxes(f.boxes[cb.instance[sel]], cal, mode="clip")
        assert vis.all()
        assert (np.diag(fnp.iou_2d(rects, cb.boxes2d[sel])) > 0.8).all()


def test_nuscenes_points_in_boxes_close_to_num_lidar_pts(
    nusc_frame: nuscenes.NuScenesFrame,
) -> None:
    f = nusc_frame
    counts = fnp.points_in_boxes(f.points, f.boxes)
    # num_lidar_pts is the devkit's count for the annotation; our count on the keyframe sweep
    # agrees exactly for most boxes and within a few percent for the big ones
    assert (counts == f.num_lidar_pts).mean() > 0.85
    np.testing.assert_allclose(counts, f.num_lidar_pts, rtol=0.1, atol=2)


def _seek_quality() -> Any:
    """benches/seek_quality.py (its cases and scoring), imported from the benches folder."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benches"))
    import seek_quality

    return seek_quality


def _gt2d_columns(config: Any) -> np.ndarray:
    """benches/seek_quality.py's nuScenes columns (its cases and scoring), GT2D protocol:
    found, BEV@0.25, BEV@0.5, 3D@0.25, 3D@0.5 (each box against its own object)."""
    from fnp.seeker import with_gt2d

    sq = _seek_quality()
    scored = [sq.score_case(fnp.seek(**c["kw"], config=with_gt2d(config)), c["gt"])
              for c in sq.nuscenes_cases(DATA)]
    m = {k: np.concatenate([x[k] for x in scored]) for k in scored[0]}
    return np.array([m["valid"].mean(), (m["bev"] >= 0.25).mean(), (m["bev"] >= 0.5).mean(),
                     (m["iou3"] >= 0.25).mean(), (m["iou3"] >= 0.5).mean()])


def test_nuscenes_default_seeker_beats_the_reference_on_every_column() -> None:
    """The sweep's ground plane caps the local ground: far boxes under sparse beams no longer
    stand on their own returns. Without it `fixed` fell below `reference` at 3D@0.25 (0.33
    against 0.35) and led by only 0.07 at BEV@0.5."""
    fixed = _gt2d_columns(fnp.SeekerConfig.fixed())
    ref = _gt2d_columns(fnp.SeekerConfig.reference())
    assert (fixed >= ref).all(), (fixed, ref)
    assert fixed[2] >= ref[2] + 0.05, (fixed, ref)


def _kitti_recall(config: Any) -> dict[str, np.ndarray]:
    """benches/seek_quality.py's KITTI cases, GT2D: class -> (BEV@0.5, 3D@0.25, 3D@0.5)."""
    from fnp.seeker import with_gt2d

    sq = _seek_quality()
    per: dict[str, list[tuple[float, float]]] = {}
    for c in sq.kitti_cases(DATA):
        m = sq.score_case(fnp.seek(**c["kw"], config=with_gt2d(config)), c["gt"])
        for i, name in enumerate(c["classes"]):
            per.setdefault(name, []).append((m["bev"][i], m["iou3"][i]))
    out = {}
    for name, rows in per.items():
        a = np.array(rows)
        out[name] = np.array([(a[:, 0] >= 0.5).mean(), (a[:, 1] >= 0.25).mean(), (a[:, 1] >= 0.5).mean()])
    return out


def test_kitti_recentring_lifts_pedestrians_and_keeps_every_cell() -> None:
    """Re-centring the coreless boxes on their returns (`SeekerConfig.recenter`): on the
    shared frames pedestrian 3D@0.5 went 0.47 -> 0.76 and no Car / Pedestrian / Cyclist
    cell fell. (Its depth offset lies between the synthetic frames' statistic and these
    frames': docs/seeker-fidelity.md.)"""
    import dataclasses

    on = _kitti_recall(fnp.SeekerConfig.fixed())
    off = _kitti_recall(dataclasses.replace(fnp.SeekerConfig.fixed(), recenter=False))
    for name in ("Car", "Pedestrian", "Cyclist"):
        assert (on[name] >= off[name]).all(), (name, on[name], off[name])
    assert on["Pedestrian"][2] >= off["Pedestrian"][2] + 0.15, (on["Pedestrian"], off["Pedestrian"])
    np.testing.assert_array_equal(on["Car"], off["Car"])  # cars have a core: untouched

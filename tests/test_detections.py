"""fnp.detections: JSON Lines / COCO readers and writers, validation, clipping, resume."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import fnp
from fnp import detections as fd
from fnp.detections import DetectionSet, ImageCatalog, ImageDetections, ImageRef

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
KITTI = DATA / "kitti" / "avod"
NUSC_INFO = DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800.pkl"
needs_data = pytest.mark.skipif(
    not DATA.is_dir(), reason=f"real data not found at {DATA} (shared/data is not checked out)"
)


def random_items(rng: np.random.Generator, n: int = 4, w: int = 1242, h: int = 375) -> list[ImageDetections]:
    out = []
    for i in range(n):
        k = int(rng.integers(0, 6))
        xy = rng.uniform([0, 0], [w - 50, h - 50], (k, 2))
        wh = rng.uniform(1, 50, (k, 2))
        boxes = np.concatenate([xy, xy + wh], axis=1)
        labels = [str(rng.choice(["Car", "Pedestrian", "Cyclist"])) for _ in range(k)]
        out.append(ImageDetections(f"{i:06d}", "image_2", boxes, rng.uniform(0, 1, k), labels, w, h))
    return out


def same(a: DetectionSet, b: DetectionSet, exact: bool = True) -> None:
    assert list(a.images) == list(b.images)
    for x, y in zip(a, b, strict=True):
        assert (x.frame, x.camera, x.width, x.height, x.labels) == (
            y.frame,
            y.camera,
            y.width,
            y.height,
            y.labels,
        )
        if exact:
            np.testing.assert_array_equal(x.boxes, y.boxes)
            np.testing.assert_array_equal(x.scores, y.scores)
        else:
            np.testing.assert_allclose(x.boxes, y.boxes, rtol=0, atol=1e-9)
            np.testing.assert_allclose(x.scores, y.scores, rtol=0, atol=0)


def as_set(items: list[ImageDetections]) -> DetectionSet:
    s = DetectionSet()
    for d in items:
        s.add(d)
    return s


# ---------------------------------------------------------------------------------------------
# JSON Lines


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jsonl_round_trip_exact(tmp_path: Path, seed: int) -> None:
    items = random_items(np.random.default_rng(seed), 6)
    p = tmp_path / "d.jsonl"
    fd.write_jsonl(p, items)
    got = fd.read_jsonl(p)
    same(as_set(items), got)
    assert got.num_clipped == 0
    assert fd.load(p).frames() == [d.frame for d in items]


def test_jsonl_line_format(tmp_path: Path) -> None:
    d = ImageDetections("000008", "image_2", [[1.5, 2, 30, 40.25]], [0.9], ["Car"], 1242, 375)
    p = tmp_path / "d.jsonl"
    fd.write_jsonl(p, [d])
    rec = json.loads(p.read_text())
    assert rec == {
        "frame": "000008", "camera": "image_2", "width": 1242, "height": 375,
        "boxes": [[1.5, 2.0, 30.0, 40.25]], "scores": [0.9], "labels": ["Car"],
    }
    assert p.read_text().count("\n") == 1


def test_jsonl_append_and_for_frame(tmp_path: Path) -> None:
    p = tmp_path / "d.jsonl"
    a = ImageDetections("tok1", "CAM_FRONT", [[0, 0, 10, 10]], [0.5], ["car"], 1600, 900)
    b = ImageDetections("tok1", "CAM_BACK", np.zeros((0, 4)), [], [], 1600, 900)
    c = ImageDetections("tok2", "CAM_FRONT", [[5, 5, 6, 6]], [0.1], ["barrier"], 1600, 900)
    fd.write_jsonl(p, [a])
    fd.write_jsonl(p, [b, c], append=True)
    s = fd.read_jsonl(p)
    assert len(s) == 3 and s.frames() == ["tok1", "tok2"]
    assert set(s.for_frame("tok1")) == {"CAM_FRONT", "CAM_BACK"}
    assert s.for_frame("nope") == {}
    assert [d.key for d in s] == [a.key, b.key, c.key]
    assert s.label_counts() == {"barrier": 1, "car": 1}


@pytest.mark.parametrize(
    ("line", "field"),
    [
        ('{"frame": "1", "camera": "image_2", "boxes": [[10, 0, 5, 5]], "scores": [1], "labels": ["a"]}',
         "x2 < x1"),
        ('{"frame": "1", "camera": "image_2", "boxes": [[0, 10, 5, 5]], "scores": [1], "labels": ["a"]}',
         "y2 < y1"),
        ('{"frame": "1", "camera": "image_2", "boxes": [[0, 0, 5, 5]], "scores": [NaN], "labels": ["a"]}',
         "'scores'[0]"),
        ('{"frame": "1", "camera": "c", "boxes": [[0, 0, 5, Infinity]], "scores": [1], "labels": ["a"]}',
         "not finite"),
        ('{"frame": "1", "camera": "image_2", "boxes": [[0, 0, 5]], "scores": [1], "labels": ["a"]}',
         "'boxes'"),
        ('{"frame": "1", "camera": "image_2", "boxes": [], "scores": [1], "labels": []}', "same length"),
        ('{"frame": "1", "boxes": [], "scores": [], "labels": []}', "missing field 'camera'"),
        ('{"frame": "1", "camera": "c", "width": 1.5, "boxes": [], "scores": [], "labels": []}', "'width'"),
        ('{"frame": "1", "camera": "c", "boxes": [], "scores": [], "labels": [3]}', "'labels'"),
        ("[1, 2]", "JSON object"),
        ('{"frame": "1", "camera"', "not valid JSON"),
    ],
)
def test_jsonl_errors_name_file_line_field(tmp_path: Path, line: str, field: str) -> None:
    p = tmp_path / "bad.jsonl"
    good = '{"frame": "0", "camera": "image_2", "boxes": [], "scores": [], "labels": []}'
    p.write_text(good + "\n\n" + line + "\n")
    with pytest.raises(ValueError, match="line 3") as e:
        fd.read_jsonl(p)
    assert str(p) in str(e.value) and field in str(e.value)


def test_jsonl_duplicate_image_is_an_error(tmp_path: Path) -> None:
    p = tmp_path / "d.jsonl"
    d = ImageDetections.empty("1", "image_2")
    fd.write_jsonl(p, [d])
    fd.write_jsonl(p, [d], append=True)
    with pytest.raises(ValueError, match=r"line 2.*1/image_2 appears twice"):
        fd.read_jsonl(p)


def test_missing_file() -> None:
    with pytest.raises(FileNotFoundError, match="nope.jsonl"):
        fd.load("nope.jsonl")


def test_writer_refuses_nan_before_writing(tmp_path: Path) -> None:
    p = tmp_path / "d.jsonl"
    d = ImageDetections("1", "image_2", [[0, 0, 1, 1]], [math.nan], ["a"])
    with pytest.raises(ValueError, match="'scores'"):
        fd.write_jsonl(p, [d])
    assert not p.exists()


def test_clipping_and_dropping_are_counted(tmp_path: Path) -> None:
    p = tmp_path / "d.jsonl"
    rec = {
        "frame": "1", "camera": "image_2", "width": 100, "height": 50,
        "boxes": [[-5, 10, 20, 30], [90, 40, 120, 60], [10, 10, 20, 20], [150, 0, 160, 10], [5, 5, 5, 9]],
        "scores": [0.9, 0.8, 0.7, 0.6, 0.5], "labels": ["a", "b", "c", "d", "e"],
    }
    p.write_text(json.dumps(rec) + "\n")
    s = fd.read_jsonl(p)
    d = s.get("1", "image_2")
    # the box right of the image and the zero-width one are dropped, with their score and label
    assert d is not None and d.labels == ["a", "b", "c"]
    np.testing.assert_array_equal(d.boxes, [[0, 10, 20, 30], [90, 40, 100, 50], [10, 10, 20, 20]])
    np.testing.assert_array_equal(d.scores, [0.9, 0.8, 0.7])
    assert (s.num_clipped, s.num_dropped) == (3, 2)
    assert "3 boxes clipped" in s.summary() and "2 boxes with no area" in s.summary()


# ---------------------------------------------------------------------------------------------
# resume


def test_resume_cuts_a_torn_last_line(tmp_path: Path) -> None:
    items = random_items(np.random.default_rng(3), 3)
    p = tmp_path / "d.jsonl"
    fd.write_jsonl(p, items)
    full = p.read_bytes()
    cut = full[: len(full) - 17]  # a kill in the middle of the third line
    p.write_bytes(cut)
    s = fd.resume_jsonl(p)
    assert [d.frame for d in s] == [items[0].frame, items[1].frame]
    assert p.read_bytes() == full[: full.index(b"\n", full.index(b"\n") + 1) + 1]
    # appending the lost image again gives the original file
    fd.write_jsonl(p, [items[2]], append=True)
    assert p.read_bytes() == full


def test_resume_only_line_torn_and_garbage_tail(tmp_path: Path) -> None:
    p = tmp_path / "d.jsonl"
    p.write_bytes(b'{"frame": "0", "cam')
    assert len(fd.resume_jsonl(p)) == 0 and p.read_bytes() == b""
    good = b'{"frame": "0", "camera": "c", "boxes": [], "scores": [], "labels": []}\n'
    p.write_bytes(good + b"\x00\x00\x00\n")  # a full disk can leave zeros behind a newline
    assert len(fd.resume_jsonl(p)) == 1 and p.read_bytes() == good
    assert len(fd.resume_jsonl(tmp_path / "new.jsonl")) == 0


def test_resume_bad_middle_line_is_an_error(tmp_path: Path) -> None:
    p = tmp_path / "d.jsonl"
    good = '{"frame": "0", "camera": "c", "boxes": [], "scores": [], "labels": []}\n'
    p.write_text(good + "garbage\n" + good.replace('"0"', '"1"'))
    with pytest.raises(ValueError, match="line 2"):
        fd.resume_jsonl(p)


# ---------------------------------------------------------------------------------------------
# COCO


def test_coco_round_trip(tmp_path: Path) -> None:
    items = random_items(np.random.default_rng(5), 5)
    items.append(ImageDetections.empty("000099", "image_2", 1242, 375))
    r, i = tmp_path / "res.json", tmp_path / "index.json"
    index = fd.write_coco(r, items, i, classes=["Car", "Pedestrian", "Cyclist"])
    assert index["images"][0]["file_name"] == "image_2/000000.png"
    assert [c["name"] for c in index["categories"]] == ["Car", "Pedestrian", "Cyclist"]
    res = json.loads(r.read_text())
    assert all(set(e) == {"image_id", "category_id", "bbox", "score"} for e in res)
    got = fd.read_coco(r, i)
    same(as_set(items), got, exact=False)
    assert fd.load(r, coco_index=i).num_boxes == got.num_boxes
    # JSONL -> COCO -> JSONL
    fd.write_jsonl(tmp_path / "x.jsonl", got)
    same(got, fd.read_jsonl(tmp_path / "x.jsonl"))


def coco_files(tmp_path: Path, results: list[dict], images: list[dict] | None = None) -> tuple[Path, Path]:
    index = {
        "images": images
        or [{"id": 7, "file_name": "training/image_2/000008.png", "width": 1242, "height": 375}],
        "categories": [{"id": 3, "name": "Car"}, {"id": 5, "name": "Pedestrian"}],
    }
    r, i = tmp_path / "r.json", tmp_path / "i.json"
    r.write_text(json.dumps(results))
    i.write_text(json.dumps(index))
    return r, i


def test_coco_maps_paths_xywh_and_clips(tmp_path: Path) -> None:
    res = [
        {"image_id": 7, "category_id": 5, "bbox": [10, 20, 30, 40], "score": 0.5},
        {"image_id": 7, "category_id": 3, "bbox": [1200, 300, 100, 100], "score": 0.25},
    ]
    s = fd.read_coco(*coco_files(tmp_path, res))
    d = s.get("000008", "image_2")
    assert d is not None and d.labels == ["Pedestrian", "Car"]
    np.testing.assert_array_equal(d.boxes, [[10, 20, 40, 60], [1200, 300, 1242, 375]])
    assert s.num_clipped == 1


@pytest.mark.parametrize(
    ("entry", "msg"),
    [
        (
            {"image_id": 8, "category_id": 3, "bbox": [0, 0, 1, 1], "score": 0.5},
            "'image_id' 8 is not in the index",
        ),
        ({"image_id": 7, "category_id": 4, "bbox": [0, 0, 1, 1], "score": 0.5}, "unknown 'category_id' 4"),
        ({"image_id": 7, "category_id": 3, "bbox": [0, 0, -1, 1], "score": 0.5}, "negative w"),
        ({"image_id": 7, "category_id": 3, "bbox": [0, 0, 1, 1], "score": None}, "'score'"),
        ({"image_id": 7, "category_id": 3, "bbox": [0, 0, 1], "score": 0.5}, "'bbox'"),
        ({"image_id": 7, "bbox": [0, 0, 1, 1], "score": 0.5}, "missing field 'category_id'"),
    ],
)
def test_coco_errors_name_entry_and_field(tmp_path: Path, entry: dict, msg: str) -> None:
    ok = {"image_id": 7, "category_id": 3, "bbox": [0, 0, 1, 1], "score": 0.5}
    r, i = coco_files(tmp_path, [ok, entry])
    with pytest.raises(ValueError, match="entry 1") as e:
        fd.read_coco(r, i)
    assert str(r) in str(e.value) and msg in str(e.value)


def test_coco_nan_score_is_an_error(tmp_path: Path) -> None:
    r, i = coco_files(tmp_path, [])
    r.write_text('[{"image_id": 7, "category_id": 3, "bbox": [0, 0, 1, 1], "score": NaN}]')
    with pytest.raises(ValueError, match=r"entry 0: 'score'"):
        fd.read_coco(r, i)


def test_coco_needs_index_and_catalog_for_unknown_images(tmp_path: Path) -> None:
    r, i = coco_files(tmp_path, [])
    with pytest.raises(ValueError, match="COCO index"):
        fd.load(r)
    cat = ImageCatalog([ImageRef("000001", "image_2", "image_2/000001.png", None, 1242, 375)])
    with pytest.raises(ValueError, match=r"images\[0\].*not an image of the dataset"):
        fd.read_coco(r, i, catalog=cat)
    r2, i2 = coco_files(tmp_path, [], [{"id": 1, "file_name": "samples/CAM_FRONT/x.jpg"}])
    with pytest.raises(ValueError, match="sample token"):
        fd.read_coco(r2, i2)


def test_catalog_validation(tmp_path: Path) -> None:
    cat = ImageCatalog([ImageRef("1", "image_2", "image_2/1.png", None, 100, 50)])
    p = tmp_path / "d.jsonl"
    fd.write_jsonl(p, [ImageDetections("1", "image_2", [[-1, 0, 200, 10]], [0.5], ["a"])])
    s = fd.read_jsonl(p, catalog=cat)  # size filled from the dataset, then clipped
    d = s.get("1", "image_2")
    assert d is not None and (d.width, d.height) == (100, 50) and s.num_clipped == 1
    np.testing.assert_array_equal(d.boxes, [[0, 0, 100, 10]])
    fd.write_jsonl(p, [ImageDetections.empty("2", "image_2")])
    with pytest.raises(ValueError, match="2/image_2 is not in the dataset"):
        fd.read_jsonl(p, catalog=cat)
    fd.write_jsonl(p, [ImageDetections.empty("1", "image_2", 99, 50)])
    with pytest.raises(ValueError, match="width 99 differs"):
        fd.read_jsonl(p, catalog=cat)


# ---------------------------------------------------------------------------------------------
# transformers outputs


def test_from_transformers_query_index_and_text_labels() -> None:
    torch = pytest.importorskip("torch")
    out = {
        "boxes": torch.tensor([[1.0, 2.0, 3.0, 4.0], [-5.0, 0.0, 2000.0, 10.0]]),
        "scores": torch.tensor([0.5, 0.25]),
        "labels": torch.tensor([2, 0]),
        "text_labels": ["traffic cone", "car"],
    }
    d = fd.from_transformers(
        out, "t", "CAM_FRONT", classes=["car", "truck", "traffic_cone"], width=1600, height=900
    )
    assert d.labels == ["traffic_cone", "car"]
    np.testing.assert_array_equal(d.boxes[1], [0, 0, 1600, 10])
    d2 = fd.from_transformers(
        {"boxes": out["boxes"], "scores": out["scores"], "text_labels": ["traffic cone", "car"]},
        "t", "CAM_FRONT", text_to_class={"traffic cone": "traffic_cone", "car": "car"},
    )
    assert d2.labels == ["traffic_cone", "car"]
    with pytest.raises(ValueError, match="maps to no class"):
        fd.from_transformers(
            {"boxes": out["boxes"], "scores": out["scores"], "text_labels": ["cone", "car"]},
            "t", "CAM_FRONT", text_to_class={"car": "car"},
        )
    with pytest.raises(ValueError, match="out of range"):
        fd.from_transformers(out, "t", "CAM_FRONT", classes=["car"])


# ---------------------------------------------------------------------------------------------
# real datasets


@needs_data
def test_kitti_catalog_and_coco_paths(tmp_path: Path) -> None:
    cat = ImageCatalog.kitti(KITTI)
    ref = cat.refs[("000008", "image_2")]
    assert (ref.width, ref.height) == (1242, 375) and ref.path is not None and ref.path.is_file()
    assert cat.lookup("image_2/000008.png") == ("000008", "image_2")
    assert cat.lookup("/data/kitti/training/image_2/000008.png") == ("000008", "image_2")
    assert cat.lookup("000008.png") == ("000008", "image_2")
    assert cat.lookup("image_2/999999.png") is None
    items = [ImageDetections("000008", "image_2", [[0, 0, 10, 10]], [0.5], ["Car"], 1242, 375)]
    fd.write_coco(tmp_path / "r.json", items, tmp_path / "i.json", catalog=cat)
    same(as_set(items), fd.read_coco(tmp_path / "r.json", tmp_path / "i.json", catalog=cat), exact=False)


@needs_data
def test_nuscenes_catalog_maps_img_path_to_sample_token(tmp_path: Path) -> None:
    cat = ImageCatalog.nuscenes(NUSC_INFO)
    assert len(cat) == 6
    token = cat.frames()[0]
    assert cat.cameras(token)[0] == "CAM_FRONT" and len(cat.cameras(token)) == 6
    ref = cat.refs[(token, "CAM_BACK")]
    assert ref.file_name.startswith("samples/CAM_BACK/") and (ref.width, ref.height) == (1600, 900)
    assert cat.lookup(ref.file_name) == (token, "CAM_BACK")
    assert cat.lookup(Path(ref.file_name).name) == (token, "CAM_BACK")
    res = [{"image_id": 3, "category_id": 1, "bbox": [100, 200, 50, 60], "score": 0.7}]
    index = {
        "images": [{"id": 3, "file_name": ref.file_name, "width": 1600, "height": 900}],
        "categories": [{"id": 1, "name": "traffic_cone"}],
    }
    s = fd.read_coco(res, index, catalog=cat)
    d = s.get(token, "CAM_BACK")
    assert d is not None and d.labels == ["traffic_cone"]
    np.testing.assert_array_equal(d.boxes, [[100, 200, 150, 260]])
    bad = {
        "images": [{"id": 3, "file_name": "samples/CAM_BACK/other.jpg"}],
        "categories": index["categories"],
    }
    with pytest.raises(ValueError, match="not an image of the dataset"):
        fd.read_coco(res, bad, catalog=cat)


# ---------------------------------------------------------------------------------------------
# into the seeker (fnp.seek / fnp.seek_frames take one frame's detections)


def assert_same_seek(a: fnp.SeekResult, b: fnp.SeekResult) -> None:
    np.testing.assert_array_equal(a.boxes, b.boxes)
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_array_equal(a.score, b.score)
    assert list(a.labels) == list(b.labels)


@needs_data
def test_seek_takes_kitti_detections() -> None:
    from fnp.data import kitti

    f = kitti.load_frame(KITTI, "000008")
    assert f.labels is not None
    keep = [i for i, n in enumerate(f.labels.names) if n in ("Car", "Pedestrian", "Cyclist")]
    boxes, names = f.labels.boxes2d[keep], [f.labels.names[i] for i in keep]
    scores = np.linspace(0.9, 0.5, len(keep))
    dets = ImageDetections("000008", "image_2", boxes, scores, names, *f.image_size)
    want = fnp.seek(f.points, boxes, f.calib, labels=names, scores=scores)
    assert want.valid.any()
    assert_same_seek(fnp.seek(f.points, dets, f.calib), want)
    got = fnp.seek_frames([{"points": f.points, "dets": dets, "calib": f.calib}] * 2, workers=2)
    for g in got:
        assert_same_seek(g, want)
    with pytest.raises(ValueError, match="leave them out"):
        fnp.seek(f.points, dets, f.calib, labels=names)


@needs_data
def test_seek_takes_a_rig_of_named_cameras() -> None:
    from fnp.data import infos, nuscenes

    f = infos.load_info_frame(NUSC_INFO)
    cb = f.cam_boxes
    ok = cb.labels >= 0
    names = [nuscenes.CLASSES[i] for i in cb.labels[ok]]
    boxes, cams = cb.boxes2d[ok], cb.camera[ok]
    scores = np.full(len(boxes), 0.8)
    want = fnp.seek(f.points, boxes, f.cameras, labels=names, scores=scores, cameras=cams)
    dets = {}
    for c, cal in enumerate(f.cameras):
        sel = np.nonzero(cams == c)[0]
        if len(sel):
            dets[cal.name] = ImageDetections(
                f.token, cal.name, boxes[sel], scores[sel], [names[i] for i in sel], cal.width, cal.height
            )
    assert len(dets) > 1
    assert_same_seek(fnp.seek(f.points, dets, f.cameras), want)
    # a DetectionSet's frame, and a {camera: Calib} rig, work too
    s = DetectionSet()
    for d in dets.values():
        s.add(d)
    assert_same_seek(fnp.seek(f.points, s.for_frame(f.token), {c.name: c for c in f.cameras}), want)
    bad = {"CAM_TOP": ImageDetections(f.token, "CAM_TOP", [[0, 0, 5, 5]], [1.0], ["car"])}
    with pytest.raises(ValueError, match="'CAM_TOP'.*not in the rig"):
        fnp.seek(f.points, bad, f.cameras)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 4), st.sampled_from([None, (100, 50), (640, 480)]),
                          st.integers(0, 10**6)), min_size=1, max_size=8))
def test_read_jsonl_batch_checks_equal_per_record_ones(tmp_path_factory, recs) -> None:
    """`read_jsonl` checks and clips all records in one pass; it must give what checking
    and clipping each record on its own gives (boxes, kept rows, counts)."""
    from fnp.detections import _parse_record, clip_boxes

    lines = []
    for i, (k, size, seed) in enumerate(recs):
        rng = np.random.default_rng(seed)
        xy = rng.uniform(-60, 700, (k, 2))
        wh = rng.uniform(0, 80, (k, 2)) * (rng.uniform(size=(k, 1)) > 0.1)
        rec = {"frame": f"{i:06d}", "camera": "image_2", "boxes": np.hstack([xy, xy + wh]).tolist(),
               "scores": rng.uniform(0, 1, k).tolist(), "labels": ["Car"] * k}
        if size is not None:
            rec["width"], rec["height"] = size
        lines.append(json.dumps(rec))
    p = tmp_path_factory.mktemp("d") / "d.jsonl"
    p.write_text("\n".join(lines) + "\n")
    got = fd.read_jsonl(p)
    clipped = dropped = 0
    for i, line in enumerate(lines):
        d = _parse_record(json.loads(line), "x")
        c, r = clip_boxes(d)
        clipped, dropped = clipped + c, dropped + r
        g = got.get(f"{i:06d}", "image_2")
        np.testing.assert_array_equal(g.boxes, d.boxes)
        np.testing.assert_array_equal(g.scores, d.scores)
        assert g.labels == d.labels
    assert (got.num_clipped, got.num_dropped) == (clipped, dropped)


# ---- numbers beyond float32 (issue 27 item 11) ------------------------------------------------


@pytest.mark.parametrize("field, value, want", [
    ("scores", [1e39], r"'scores'\[0\] = 1e\+39 is beyond float32"),
    ("scores", [-1e39], r"'scores'\[0\] = -1e\+39 is beyond float32"),
    ("boxes", [[0, 0, 1e39, 5]], r"'boxes'\[0\] = \[0\.0, 0\.0, 1e\+39, 5\.0\] is beyond float32"),
])
def test_jsonl_numbers_beyond_float32_name_the_file_line_and_field(
    tmp_path: Path, field: str, value: list, want: str
) -> None:
    """A score of 1e39 is finite in the file but inf in the float32 fnp seeks in: it was
    refused later as ``scores: expected finite values, got [inf]``, naming no file."""
    rec = {"frame": "000001", "camera": "image_2", "boxes": [[0, 0, 10, 10]], "scores": [0.5],
           "labels": ["Car"]}
    good = json.dumps(rec) + "\n"
    rec[field] = value
    p = tmp_path / "d.jsonl"
    p.write_text(good + json.dumps(rec) + "\n")
    with pytest.raises(ValueError, match=r"d\.jsonl: line 2 \(image 000001/image_2\): " + want):
        fd.read_jsonl(p)
    # the largest float32 itself is a fine score; a box coordinate that large is refused as
    # beyond any image (pixel coordinates within +-1e7)
    rec[field] = [3.4e38] if field == "scores" else [[0, 0, 3.4e38, 5]]
    p.write_text(json.dumps(rec) + "\n")
    if field == "scores":
        assert len(fd.read_jsonl(p)) == 1
    else:
        with pytest.raises(ValueError, match=r"out of range \(expected pixel coordinates within"):
            fd.read_jsonl(p)


def test_coco_numbers_beyond_float32_name_the_entry(tmp_path: Path) -> None:
    index = {"images": [{"id": 1, "file_name": "image_2/000001.png"}],
             "categories": [{"id": 1, "name": "Car"}]}
    for entry, want in [({"score": 1e39, "bbox": [0, 0, 5, 5]}, r"'score' 1e\+39 is beyond float32"),
                        ({"score": 0.5, "bbox": [0, 0, 1e39, 5]}, "'bbox' .* is beyond float32")]:
        res = [{"image_id": 1, "category_id": 1, **entry}]
        with pytest.raises(ValueError, match=r"r\.json: entry 0: " + want):
            (tmp_path / "r.json").write_text(json.dumps(res))
            fd.read_coco(tmp_path / "r.json", index)

"""Issue 27: a fuzz pass over the JSON / JSONL / info readers. Any input ends in a
result or in one ValueError (FileNotFoundError for a missing file) whose message is
one line naming the file: never a traceback of another type (RecursionError,
OverflowError, KeyError, TypeError, IndexError, AttributeError, UnicodeDecodeError...)."""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fnp.data import infos
from fnp.detections import read_coco, read_jsonl
from fnp.io import parse_json

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
NUSC_JSON = DATA / "nuscenes" / "mmdetection3d" / "n015-2018-07-24-11-22-45+0800.json"

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=6), kids, max_size=4),
    max_leaves=20,
)
# keys the readers look for, so the fuzz reaches past the format detection
KEYS = ["metainfo", "data_list", "infos", "metadata", "point_cloud", "lidar_idx", "lidar_path",
        "ref_from_car", "token", "images", "lidar_points", "instances", "calib", "image", "annos",
        "CAM_FRONT", "cam2img", "lidar2cam", "lidar2ego", "ego2global", "sweeps", "cams",
        "velodyne_path", "image_idx", "gt_boxes", "gt_names", "frame", "camera", "boxes", "scores",
        "labels", "width", "height", "dataset"]
keyed = st.recursive(
    st.none() | st.integers(-3, 3) | st.floats(-1e3, 1e3) | st.sampled_from(["", "a", "x.bin", "../x"]),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.sampled_from(KEYS), kids, max_size=5),
    max_leaves=30,
)


def _one_line(e: BaseException, name: str) -> None:
    assert isinstance(e, (ValueError, FileNotFoundError)), f"{type(e).__name__}: {e}"
    assert "\n" not in str(e), str(e)
    assert name in str(e), str(e)


FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(text=st.text(max_size=200) | json_values.map(json.dumps) | st.integers(1, 5000).map(lambda n: "[" * n))
def test_parse_json(text: str) -> None:
    try:
        parse_json(text, "where.json")
    except Exception as e:  # noqa: BLE001 - the property is about the type
        _one_line(e, "where.json")


def _read_info(p: Path) -> None:
    try:
        obj = infos.load_info_file(p)
    except Exception as e:  # noqa: BLE001
        _one_line(e, p.name)
        return
    for reader in (infos.read_kitti_infos, infos.read_nuscenes_infos):
        try:
            reader(p, info=obj)
        except Exception as e:  # noqa: BLE001
            _one_line(e, p.name)


@FUZZ
@given(data=st.binary(max_size=300), suffix=st.sampled_from([".pkl", ".json", ".JSON", ".txt", ""]))
def test_info_reader_on_bytes(tmp_path_factory: Any, data: bytes, suffix: str) -> None:
    p = tmp_path_factory.mktemp("fz") / f"info{suffix}"
    p.write_bytes(data)
    _read_info(p)


@FUZZ
@given(obj=keyed, as_pickle=st.booleans())
def test_info_reader_on_structures(tmp_path_factory: Any, obj: Any, as_pickle: bool) -> None:
    d = tmp_path_factory.mktemp("fz")
    if as_pickle:
        p = d / "info.pkl"
        p.write_bytes(pickle.dumps(obj))
    else:
        p = d / "info.json"
        p.write_text(json.dumps(obj))
    _read_info(p)


@FUZZ
@given(path=st.lists(st.sampled_from(["data_list", 0, "images", "CAM_FRONT", "lidar_points", "lidar_path",
                                      "cam2img", "lidar2cam", "instances", "token", "ego2global"]),
                     min_size=1, max_size=4),
       value=keyed)
def test_info_reader_on_a_damaged_real_info(tmp_path_factory: Any, path: list[Any], value: Any) -> None:
    if not NUSC_JSON.is_file():
        return
    doc = json.loads(NUSC_JSON.read_text())
    node: Any = doc
    for k in path[:-1]:
        try:
            node = node[k]
        except (KeyError, IndexError, TypeError):
            break
    try:
        node[path[-1]] = value
    except (TypeError, IndexError):
        pass
    p = tmp_path_factory.mktemp("fz") / "info.json"
    p.write_text(json.dumps(doc))
    try:
        infos.read_nuscenes_infos(p, NUSC_JSON.parent)
    except Exception as e:  # noqa: BLE001
        _one_line(e, p.name)


@FUZZ
@given(lines=st.lists(st.text(max_size=60) | keyed.map(json.dumps) | json_values.map(json.dumps), max_size=4))
def test_jsonl_reader(tmp_path_factory: Any, lines: list[str]) -> None:
    p = tmp_path_factory.mktemp("fz") / "dets.jsonl"
    p.write_text("\n".join(lines), encoding="utf-8", errors="surrogatepass")
    try:
        read_jsonl(p)
    except Exception as e:  # noqa: BLE001
        _one_line(e, p.name)


@FUZZ
@given(results=keyed, index=keyed)
def test_coco_reader(tmp_path_factory: Any, results: Any, index: Any) -> None:
    d = tmp_path_factory.mktemp("fz")
    rp, ip = d / "res.json", d / "index.json"
    rp.write_text(json.dumps(results))
    ip.write_text(json.dumps(index))
    try:
        read_coco(rp, ip)
    except Exception as e:  # noqa: BLE001
        _one_line(e, ".json")




@FUZZ
@given(data=st.binary(max_size=200), good=st.booleans())
def test_jsonl_reader_on_bytes(tmp_path_factory: Any, data: bytes, good: bool) -> None:
    """Invalid UTF-8 too (issue 27 item 11: a bare UnicodeDecodeError named no file)."""
    p = tmp_path_factory.mktemp("fz") / "dets.jsonl"
    rec = b'{"frame": "000000", "camera": "image_2", "boxes": [], "scores": [], "labels": []}\n'
    head = rec if good else b""
    p.write_bytes(head + data)
    try:
        read_jsonl(p)
    except Exception as e:  # noqa: BLE001
        _one_line(e, p.name)


def test_jsonl_invalid_utf8_names_the_file_and_line(tmp_path: Path) -> None:
    import pytest

    p = tmp_path / "dets.jsonl"
    p.write_bytes(b"\n\xff\xfe{}\n")
    want = r"dets\.jsonl: line 2: not UTF-8 text \(byte 1 of the line is 0xff\)"
    with pytest.raises(ValueError, match=want):
        read_jsonl(p)


def test_jsonl_line_length_is_bounded(tmp_path: Path) -> None:
    """Issue 27 item 10: a sparse 1 GB file without newlines is refused after the
    bound, without reading it whole (RSS stays far below the file's size)."""
    import resource

    import pytest

    from fnp import detections

    p = tmp_path / "sparse.jsonl"
    with p.open("wb") as f:
        f.truncate(1 << 30)  # 1 GB of holes: no newline anywhere
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(ValueError, match=r"sparse\.jsonl: line 1: longer than \d+ bytes"):
        read_jsonl(p)
    grown_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    assert grown_kb < 4 * detections.MAX_LINE_BYTES // 1024, grown_kb

"""Issue 27: nothing in an input file runs code, writes outside ``--out`` or reads
outside the data root.

* Info files: only ``.pkl`` (after a content check) is unpickled, through a
  restricted unpickler that admits builtin containers and numpy arrays / dtypes /
  scalars; every other global is refused naming the file and the global. JSON is
  read by content or a ``.json`` suffix in any case; anything else is refused.
* Every name taken from a file that becomes a path is checked.
* Every data path from an info resolves under the dataset root.
"""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from fnp import cli
from fnp.data import infos

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA}")
PCDET_KITTI = DATA / "kitti" / "OpenPCDet" / "kitti_infos_train.pkl"
MMDET_KITTI = DATA / "kitti" / "mmdetection3d" / "000008.pkl"
NUSC_DIR = DATA / "nuscenes" / "mmdetection3d"
NUSC_INFO = NUSC_DIR / "n015-2018-07-24-11-22-45+0800.pkl"


class _Evil:
    """Unpickling this creates the file ``target``."""

    def __init__(self, target: Path) -> None:
        self.target = str(target)

    def __reduce__(self):  # noqa: ANN204
        return (Path.touch, (Path(self.target),))


class _EvilOs:
    def __init__(self, target: Path) -> None:
        self.target = str(target)

    def __reduce__(self):  # noqa: ANN204
        return (os.system, (f"touch {self.target}",))


def _evil_pickle(target: Path, cls: type = _Evil, protocol: int = 4) -> bytes:
    return pickle.dumps([{"point_cloud": {"lidar_idx": "000000"}, "x": cls(target)}], protocol=protocol)


# ---- 1. code from info files -------------------------------------------------------------


@pytest.mark.parametrize("cls", [_Evil, _EvilOs])
@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
def test_crafted_pkl_runs_nothing(tmp_path: Path, cls: type, protocol: int) -> None:
    target = tmp_path / "PWNED"
    p = tmp_path / "info.pkl"
    p.write_bytes(_evil_pickle(target, cls, protocol))
    with pytest.raises(ValueError, match=r"info\.pkl: refused to unpickle global '[\w.]+ [\w.]+'") as e:
        infos.load_info_file(p)
    assert "\n" not in str(e.value)
    assert not target.exists()


@pytest.mark.parametrize(
    "name", ["info.JSON", "info.txt", "info", "info.json.gz", "info.pickle", "info.PKL.bak"]
)
def test_only_pkl_is_unpickled(tmp_path: Path, name: str) -> None:
    target = tmp_path / "PWNED"
    p = tmp_path / name
    p.write_bytes(_evil_pickle(target))
    refused = "(not an info file|not a utf-8 text file|not valid JSON)"
    with pytest.raises(ValueError, match=rf"{p.name}: {refused}") as e:
        infos.load_info_file(p)
    assert "\n" not in str(e.value)
    assert not target.exists()


def test_pkl_content_check(tmp_path: Path) -> None:
    p = tmp_path / "info.pkl"
    p.write_bytes(b"cos\nsystem\n(S'true'\ntR.")  # protocol 0: no PROTO header
    with pytest.raises(ValueError, match=r"info\.pkl: not a pickle of protocol 2-5"):
        infos.load_info_file(p)
    p.write_bytes(b"")
    with pytest.raises(ValueError, match=r"info\.pkl: (empty|not a pickle)"):
        infos.load_info_file(p)


def test_json_by_suffix_in_any_case_or_by_content(tmp_path: Path) -> None:
    data = [{"point_cloud": {"lidar_idx": "000000"}}]
    for name in ("a.JSON", "b.Json", "c.txt", "d"):
        p = tmp_path / name
        p.write_text(json.dumps(data))
        assert infos.load_info_file(p) == data
    p = tmp_path / "e.json"
    p.write_bytes(pickle.dumps(data))
    with pytest.raises(ValueError, match=r"e\.json: not "):
        infos.load_info_file(p)


def test_restricted_unpickler_admits_what_infos_hold(tmp_path: Path) -> None:
    obj = {
        "a": [1, 2.5, "s", b"b", None, True, (1, 2), {3, 4}, frozenset({5}), bytearray(b"x"), complex(1, 2)],
        "arr": np.arange(12, dtype=np.float32).reshape(3, 4),
        "f64": np.float64(1.5),
        "i64": np.int64(-3),
        "b": np.bool_(True),
        "s": np.array(["Car", "Pedestrian"]),
        "obj": np.array([{"k": 1}, None], dtype=object),
        "fortran": np.asfortranarray(np.eye(3)),
        "dt": np.dtype("<f4"),
    }
    for protocol in (2, 3, 4, 5):
        p = tmp_path / f"ok{protocol}.pkl"
        p.write_bytes(pickle.dumps(obj, protocol=protocol))
        got = infos.load_info_file(p)
        assert got.keys() == obj.keys()
        for k, v in obj.items():
            if isinstance(v, np.ndarray):
                assert got[k].dtype == v.dtype and got[k].shape == v.shape
                assert list(got[k].ravel()) == list(v.ravel())
            else:
                assert got[k] == v and type(got[k]) is type(v)


@needs_data
@pytest.mark.parametrize("path", [PCDET_KITTI, MMDET_KITTI, NUSC_INFO])
def test_real_infos_load_through_the_restricted_unpickler(path: Path) -> None:
    got = infos.load_info_file(path)
    with path.open("rb") as f:
        want = pickle.load(f)  # noqa: S301 - the real shared fixtures
    assert type(got) is type(want)
    assert repr(got) == repr(want)
    if path == NUSC_INFO:
        assert len(infos.read_nuscenes_infos(path, NUSC_DIR)) == 1
    else:
        assert len(infos.read_kitti_infos(path)) >= 1


def test_crafted_pkl_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "PWNED"
    p = tmp_path / "info.pkl"
    p.write_bytes(pickle.dumps({"infos": [_Evil(target)], "metadata": {}}))
    for argv in (
        ["seek", "--nuscenes", str(p), "--out", str(tmp_path / "o1")],
        ["eval", "--nuscenes", str(p), str(tmp_path)],
        ["export", "--format", "openpcdet", "--novel", "Car", "--infos", str(p), str(tmp_path),
         "--out", str(tmp_path / "x.pkl")],
        ["train", "--data", f"nuscenes:{p}", "--out", str(tmp_path / "run")],
    ):
        rc = cli.main(argv)
        err = capsys.readouterr().err
        assert rc != 0 and "Traceback" not in err, (argv, err)
        assert not target.exists(), argv


# ---- 2. writes outside --out: every name read from a file is checked ---------------------

ESCAPES = ["../../ESCAPED", "/tmp/fnp-sec-ESCAPED-abs", "..", "", "a\x00b", "sub/ESCAPED"]


def _error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    assert rc == 1, (rc, err)
    lines = [ln for ln in err.splitlines() if ": error: " in ln]
    assert len(lines) == 1, err
    return lines[0]


def _nothing_escaped(tmp: Path) -> None:
    found = [p for p in tmp.rglob("*ESCAPED*")] + list(Path("/tmp").glob("fnp-sec-ESCAPED-abs*"))
    assert not found, found


@needs_data
@pytest.mark.parametrize("token", ESCAPES)
def test_seek_nuscenes_token_cannot_make_a_path(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                token: str) -> None:
    doc = json.loads(NUSC_INFO.with_suffix(".json").read_text())
    doc["data_list"][0]["token"] = token
    info = tmp_path / "info.json"
    info.write_text(json.dumps(doc))
    out = tmp_path / "a" / "b" / "out"
    msg = _error(capsys, ["seek", "--nuscenes", str(info), "--data-root", str(NUSC_DIR), "--gt2d",
                          "--out", str(out)])
    assert str(info) in msg and "token" in msg, msg
    assert "cannot be a file name" in msg or (token == "" and "no sample token" in msg), msg
    _nothing_escaped(tmp_path)


@needs_data
@pytest.mark.parametrize("token", ["seek_run", "results_nusc"])
def test_seek_nuscenes_token_cannot_overwrite_the_run_files(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str],
                                                            token: str) -> None:
    doc = json.loads(NUSC_INFO.with_suffix(".json").read_text())
    doc["data_list"][0]["token"] = token
    info = tmp_path / "info.json"
    info.write_text(json.dumps(doc))
    msg = _error(capsys, ["seek", "--nuscenes", str(info), "--data-root", str(NUSC_DIR), "--gt2d",
                          "--out", str(tmp_path / "out")])
    assert token in msg and "reserved" in msg, msg


def _pcdet_with(tmp: Path, lidar_idx: object) -> Path:
    with PCDET_KITTI.open("rb") as f:
        entries = pickle.load(f)  # noqa: S301 - the real shared fixture
    entries[0]["point_cloud"]["lidar_idx"] = lidar_idx
    p = tmp / "kitti_infos_train.pkl"
    p.write_bytes(pickle.dumps(entries))
    return p


@needs_data
@pytest.mark.parametrize("fmt", ["kitti", "openpcdet"])
@pytest.mark.parametrize("lidar_idx", ESCAPES)
def test_export_lidar_idx_cannot_make_a_path(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             fmt: str, lidar_idx: str) -> None:
    info = _pcdet_with(tmp_path, lidar_idx)
    seek_out = tmp_path / "seek"
    seek_out.mkdir()
    out = tmp_path / "a" / "b" / ("labels" if fmt == "kitti" else "x.pkl")
    msg = _error(capsys, ["export", "--format", fmt, "--infos", str(info), "--novel", "Pedestrian",
                          "--kitti-dir", str(DATA / "kitti" / "avod"), str(seek_out), "--out", str(out)])
    assert str(info) in msg and "lidar_idx" in msg and "cannot be a file name" in msg, msg
    _nothing_escaped(tmp_path)


@pytest.mark.parametrize("bad", ["idx", "name"])
def test_gt_database_names_are_checked(tmp_path: Path, bad: str) -> None:
    from fnp.export import openpcdet as op

    idx, name = ("../../ESCAPED", "Car") if bad == "idx" else ("000000", "../../ESCAPED")
    annos = {"gt_boxes_lidar": np.array([[0, 0, 0, 2, 2, 2, 0.0]]), "name": np.array([name]),
             "difficulty": np.array([0]), "bbox": np.zeros((1, 4)), "score": np.array([1.0])}
    entries = [{"point_cloud": {"lidar_idx": idx}, "image": {"image_idx": idx}, "annos": annos}]
    db = tmp_path / "a" / "b" / "gt_database"
    db.parent.mkdir(parents=True)
    with pytest.raises(ValueError, match="cannot be a file name"):
        op.write_gt_database(entries, lambda _: np.zeros((5, 4), np.float32), db, db.parent / "db.pkl",
                             db.parent, op.ExportStats())
    _nothing_escaped(tmp_path)
    box = np.array([[0, 0, 0, 2, 2, 2, 0, 0, 0.0]])
    nus = [{"gt_boxes": box, "gt_names": np.array(["../../ESCAPED"])}]
    with pytest.raises(ValueError, match="cannot be a file name"):
        op.write_nuscenes_gt_database(nus, lambda _: np.zeros((5, 5), np.float32), db, db.parent / "db.pkl",
                                      db.parent, op.ExportStats())
    _nothing_escaped(tmp_path)


def test_write_sinks_check_names(tmp_path: Path) -> None:
    from fnp.export.kitti import write_kitti_labels

    out = tmp_path / "a" / "b"
    out.mkdir(parents=True)
    for name in ESCAPES:
        with pytest.raises(ValueError, match="cannot be a file name"):
            write_kitti_labels(out, name, [])
    _nothing_escaped(tmp_path)


@pytest.mark.parametrize("frame", ["../../ESCAPED", "/tmp/fnp-sec-ESCAPED-abs", "a\x00b"])
def test_kitti_frame_ids_are_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str], frame: str) -> None:
    from fnp.frames import KittiSource

    root = tmp_path / "kitti" / "training"
    (root / "calib").mkdir(parents=True)
    with pytest.raises(ValueError, match="cannot be a file name"):
        KittiSource(root, frames=[frame], require_labels=False)
    for d in ("pred", "old"):
        (tmp_path / d).mkdir()
    msg = _error(capsys, ["relabel", "--data", f"kitti:{root}", "--classes", "Car", "Pedestrian",
                          "--novel", "Pedestrian", "--predictions", str(tmp_path / "pred"),
                          "--pseudo-labels", str(tmp_path / "old"), "--out", str(tmp_path / "o"),
                          "--frames", frame])
    assert "cannot be a file name" in msg, msg
    _nothing_escaped(tmp_path)


# ---- 3. reads outside the data root ----------------------------------------------------------


@pytest.mark.parametrize("path", [
    "samples/../../../etc/hostname", "samples/LIDAR_TOP/../../../../etc/hostname", "/etc/hostname",
    "/abs/elsewhere/d.bin", "../../etc/hostname", "sweeps/LIDAR_TOP/..", "a\x00b.bin",
])
def test_info_data_paths_stay_under_the_root(path: str) -> None:
    from fnp.data.nuscenes import resolve_data_path

    with pytest.raises(ValueError, match=r"lidar_path '.*' lies outside the data root /data/nus"):
        resolve_data_path(Path("/data/nus"), path, "samples/LIDAR_TOP", "lidar_path")


def test_info_data_paths_that_stay_are_kept() -> None:
    from fnp.data.nuscenes import resolve_data_path

    r = Path("/data/nus")
    assert resolve_data_path(r, "/data/nus/extra/d.bin", "x") == r / "extra/d.bin"
    want = r / "samples/LIDAR_TOP/a.bin"
    assert resolve_data_path(r, "/elsewhere/nuscenes/samples/LIDAR_TOP/a.bin", "x") == want
    assert resolve_data_path(r, "samples/LIDAR_TOP/a..b.bin", "x") == r / "samples/LIDAR_TOP/a..b.bin"


@needs_data
@pytest.mark.parametrize("where", ["lidar", "image"])
def test_info_read_outside_the_root_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                               where: str) -> None:
    doc = json.loads(NUSC_INFO.with_suffix(".json").read_text())
    bad = "samples/../../../../../../../../etc/hostname"
    if where == "lidar":
        doc["data_list"][0]["lidar_points"]["lidar_path"] = bad
    else:
        doc["data_list"][0]["images"]["CAM_FRONT"]["img_path"] = bad
    info = tmp_path / "info.json"
    info.write_text(json.dumps(doc))
    field = "lidar_path" if where == "lidar" else "img_path"
    with pytest.raises(ValueError, match=rf"{info}: entry 0: .*{field} '{bad}' lies outside the data root"):
        infos.read_nuscenes_infos(info, NUSC_DIR)
    msg = _error(capsys, ["seek", "--nuscenes", str(info), "--data-root", str(NUSC_DIR), "--gt2d",
                          "--out", str(tmp_path / "out")])
    assert str(info) in msg and field in msg and bad in msg, msg


def test_devkit_filenames_stay_under_the_dataroot(tmp_path: Path) -> None:
    from fnp.data.devkit import Dataroot
    from fnp.sim.nuscenes_dataroot import write_dataroot

    root = tmp_path / "nus"
    write_dataroot(root, n_scenes=1, samples_per_scene=1, seed=1)
    vdir = next(p for p in root.iterdir() if p.name.startswith("v1.0"))
    t = vdir / "sample_data.json"
    rows = json.loads(t.read_text())
    for r in rows:
        if "LIDAR_TOP" in r["filename"]:
            r["filename"] = "../../../../../../../etc/hostname"
    t.write_text(json.dumps(rows))
    ds = Dataroot(root, vdir.name)
    with pytest.raises(ValueError, match=r"filename '\.\./.*/etc/hostname' lies outside the data root"):
        [ds.sample(tok) for tok in ds.sample_tokens()]


# ---- item 8: folders a killed export left behind are removed by the next one --------------


def test_gt_database_removes_the_folders_of_killed_exports(tmp_path: Path) -> None:
    import subprocess
    import sys

    from fnp.export import openpcdet as op

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    db = tmp_path / "gt_database"
    stale = [tmp_path / f"gt_database.fnp-tmp-{dead.pid}", tmp_path / f"gt_database.fnp-old-{dead.pid}"]
    live = tmp_path / f"gt_database.fnp-tmp-{os.getppid()}"  # a running process's: kept
    for d in [*stale, live]:
        (d / "sub").mkdir(parents=True)
        (d / "sub" / "x.bin").write_bytes(b"\0" * 100)
    annos = {"gt_boxes_lidar": np.array([[0, 0, 0, 2, 2, 2, 0.0]]), "name": np.array(["Car"]),
             "difficulty": np.array([0]), "bbox": np.zeros((1, 4)), "score": np.array([1.0])}
    entries = [{"point_cloud": {"lidar_idx": "000000"}, "image": {"image_idx": "000000"}, "annos": annos}]
    op.write_gt_database(entries, lambda _: np.zeros((5, 4), np.float32), db, tmp_path / "db.pkl", tmp_path,
                         op.ExportStats())
    assert not any(d.exists() for d in stale)
    assert live.exists() and (db / "000000_Car_0.bin").is_file()


AVOD = DATA / "kitti" / "avod"


@needs_data
@pytest.mark.parametrize("case", ["no bank", "no key", "bad round"])
def test_relabel_refuses_a_previous_round_without_its_bank(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str],
                                                           case: str) -> None:
    """Issue 27 item 8: the previous round's bank.npz missing started an empty bank, exit 0."""
    old, seek, pred = tmp_path / "old", tmp_path / "seek", tmp_path / "pred"
    for d in (old, seek, pred):
        d.mkdir()
    state = {"format": "fnp-relabel", "classes": ["Car", "Pedestrian"], "novel": ["Pedestrian"],
             "round": 1, "ema": {}, "seeker_in_bank": False, "seeker_labels": str(seek)}
    if case == "no key":
        del state["ema"]
    if case == "bad round":
        state["round"] = "1"
    (old / "relabel_state.json").write_text(json.dumps(state))
    msg = _error(capsys, ["relabel", "--data", f"kitti:{AVOD}", "--classes", "Car", "Pedestrian",
                          "--novel", "Pedestrian", "--predictions", str(pred), "--pseudo-labels", str(old),
                          "--out", str(tmp_path / "o"), "--frames", "000000"])
    want = {"no bank": "bank.npz: the memory bank of relabel round 1 is missing", "no key": "no 'ema' key",
            "bad round": "'round' must be an integer"}[case]
    assert want in msg, msg
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())

"""Issue 27 items 6 and 5: every numeric training / relabel setting is range-checked
in its config's own validation (NaN and inf included), a run whose loss turns
non-finite stops keeping its last good checkpoint, and bad values given at the
command line are one error line naming the key, never a traceback."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

# the small detector and the torch guard of the training tests
from test_train import SMALL_DET, needs_torch, torch

from fnp import cli

NAN, INF = math.nan, math.inf

BAD_TRAIN = [
    ("grad_clip", NAN), ("grad_clip", -1.0), ("grad_clip", 0.0), ("grad_clip", INF),
    ("lr", INF), ("lr", NAN), ("lr", 0.0), ("lr", -1e-3),
    ("div_factor", 0.0), ("div_factor", NAN), ("div_factor", -2.0),
    ("pct_start", NAN), ("pct_start", 0.0), ("pct_start", 1.0), ("pct_start", 1.5),
    ("novel_cls_weight", NAN), ("novel_cls_weight", -1.0),
    ("calib_match_dist", NAN), ("calib_match_dist", -1.0),
    ("ema_momentum", NAN), ("weight_decay", NAN), ("weight_decay", -0.1),
    ("moms", [NAN, 0.85]), ("moms", [1.5, 0.85]),
    ("rot_range", NAN), ("translate_std", -1.0), ("translate_std", INF),
    ("scale_range", [NAN, 1.0]), ("scale_range", [0.0, 1.0]), ("scale_range", [1.1, 1.0]),
    ("min_score", INF), ("bank_capacity", 0), ("num_workers", -1),
]

BAD_DETECTOR = [
    ("score_threshold", NAN), ("score_threshold", -0.1), ("score_threshold", 1.5),
    ("code_weights", [NAN] + [1.0] * 7), ("code_weights", [-1.0] + [1.0] * 7),
    ("voxel_size", [0.0, 0.0]), ("voxel_size", [NAN, 0.4]), ("voxel_size", [1e-4, 1e-4]),
    ("point_cloud_range", []), ("point_cloud_range", [25.6, -25.6, -5.0, -25.6, 25.6, 3.0]),
    ("pfn_channels", 10**9), ("pfn_channels", 0), ("nms_iou", NAN), ("gaussian_overlap", NAN),
    ("reg_weight", NAN), ("intensity_scale", INF), ("max_objects", 0),
]


@pytest.mark.parametrize(("key", "value"), BAD_TRAIN)
def test_train_config_refuses_out_of_range_values(key: str, value: Any) -> None:
    from fnp.train import TrainConfig

    with pytest.raises(ValueError, match=rf"{key}"):
        TrainConfig.from_json({key: value})
    with pytest.raises(ValueError, match=rf"{key}"):
        TrainConfig(**{key: tuple(value) if isinstance(value, list) else value})


@pytest.mark.parametrize(("key", "value"), BAD_DETECTOR)
def test_detector_config_refuses_out_of_range_values(key: str, value: Any) -> None:
    from fnp.detector import DetectorConfig
    from fnp.train import TrainConfig

    with pytest.raises(ValueError, match=rf"{key}"):
        DetectorConfig.from_json({**SMALL_DET, key: value})
    with pytest.raises(ValueError, match=rf"{key}"):
        TrainConfig.from_json({"detector": {**SMALL_DET, key: value}})


def test_presets_and_defaults_still_validate() -> None:
    from fnp.detector import DetectorConfig
    from fnp.train import PRESETS, TrainConfig

    TrainConfig()
    DetectorConfig()
    DetectorConfig.from_json(SMALL_DET)
    for cfg in PRESETS.values():
        TrainConfig.from_json(json.loads(json.dumps(cfg.to_json())))


def test_relabel_config_and_state_refuse_non_finite() -> None:
    from fnp.selftrain import RelabelConfig, SelfTrainState

    with pytest.raises(ValueError, match="calib_match_dist"):
        RelabelConfig((1,), (0,), calib_match_dist=NAN)
    with pytest.raises(ValueError, match="calib_match_dist"):
        RelabelConfig((1,), (0,), calib_match_dist=-1.0)
    with pytest.raises(ValueError, match=r"ema\['Car'\]: expected a finite number"):
        SelfTrainState.ema_from_names({"Car": NAN}, ["Car", "Pedestrian"])
    with pytest.raises(ValueError, match=r"ema\['Truck'\]: not one of the classes"):
        SelfTrainState.ema_from_names({"Truck": 0.5}, ["Car", "Pedestrian"])
    assert SelfTrainState.ema_from_names({"Pedestrian": 0.25}, ["Car", "Pedestrian"]) == {1: 0.25}


def _one_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in err, err
    assert rc == 1, (rc, out, err)
    lines = [ln for ln in err.splitlines() if ": error: " in ln]
    assert len(lines) == 1, err
    return lines[0]


@needs_torch
@pytest.mark.parametrize("setting", [
    "grad_clip=NaN", "lr=1e400", "grad_clip=-1", "div_factor=0", "pct_start=NaN", "novel_cls_weight=NaN",
    "calib_match_dist=NaN", "detector.score_threshold=NaN", 'detector.code_weights=[NaN,1,1,1,1,1,1,1]',
    "detector.voxel_size=[0,0]", "detector.pfn_channels=1000000000", "detector.point_cloud_range=[]",
])
def test_cli_train_bad_setting_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                           setting: str) -> None:
    msg = _one_error(capsys, ["train", "--preset", "smoke", "--out", str(tmp_path / "run"),
                              "--set", setting])
    key = setting.split("=")[0].split(".")[-1]
    assert key in msg, msg
    assert not (tmp_path / "run" / "ckpt.pt").exists()


def test_cli_relabel_nan_calib_match_dist_is_one_line(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "kitti"
    (root / "calib").mkdir(parents=True)
    for d in ("pred", "old"):
        (tmp_path / d).mkdir()
    msg = _one_error(capsys, ["relabel", "--data", f"kitti:{root}", "--classes", "Car", "Pedestrian",
                              "--novel", "Pedestrian", "--predictions", str(tmp_path / "pred"),
                              "--pseudo-labels", str(tmp_path / "old"), "--out", str(tmp_path / "o"),
                              "--calib-match-dist", "nan"])
    assert "calib_match_dist" in msg or "calib-match-dist" in msg, msg


@needs_torch
def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from fnp.detector import PillarCenterNet
    from fnp.train import NonFiniteLoss, TrainConfig, load_checkpoint, train

    cfg = TrainConfig.from_json({
        "train_seeds": [0, 4], "val_seeds": [1000, 1002], "epochs": 2, "warmup_epochs": 1,
        "batch_size": 2, "num_workers": 0, "lr": 3e-3, "eval_every": 0, "log_every": 0,
        "progress": False, "deterministic": True, "detector": dict(SMALL_DET), "ckpt_every_steps": 1,
    })
    real = PillarCenterNet.loss
    calls = {"n": 0}

    def loss(self, *a, **kw):  # type: ignore[no-untyped-def]
        total, parts = real(self, *a, **kw)
        calls["n"] += 1
        if calls["n"] == 2:
            return total * float("nan"), {**parts, "loss": float("nan")}
        return total, parts

    monkeypatch.setattr(PillarCenterNet, "loss", loss)
    with pytest.raises(NonFiniteLoss, match=r"loss turned non-finite \(nan\) at epoch 0, step 2") as e:
        train(cfg, tmp_path)
    assert "\n" not in str(e.value) and str(tmp_path / "ckpt.pt") in str(e.value)
    ck = load_checkpoint(tmp_path / "ckpt.pt")
    assert ck["state"]["global_step"] == 1
    assert all(torch.isfinite(v).all() for v in ck["model"].values() if v.is_floating_point())
    assert not (tmp_path / "metrics.jsonl").exists() or "NaN" not in (tmp_path / "metrics.jsonl").read_text()


# ---- item 5: tracebacks at the CLI become one line naming the file or key ------------------

DEEP = "[" * 200_000 + "]" * 200_000


@pytest.mark.parametrize("text", [DEEP, '{"a": ' * 100_000 + "1" + "}" * 100_000, "1" + "0" * 400,
                                  '{"n": 1' + "0" * 30 + "}", "9" * 5000])
def test_parse_json_any_input_is_a_result_or_one_error(text: str) -> None:
    from fnp.io import parse_json

    with pytest.raises(ValueError, match=r"^f\.json: ") as e:
        parse_json(text, "f.json")
    assert "\n" not in str(e.value)


def test_cli_deep_or_huge_json_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    info = tmp_path / "info.json"
    info.write_text(DEEP)
    msg = _one_error(capsys, ["seek", "--nuscenes", str(info), "--out", str(tmp_path / "o")])
    assert str(info) in msg and "nested too deeply" in msg, msg
    dets = tmp_path / "dets.jsonl"
    dets.write_text(DEEP + "\n")
    kitti = tmp_path / "kitti"
    (kitti / "calib").mkdir(parents=True)
    msg = _one_error(capsys, ["seek", str(kitti), "--dets", str(dets), "--out", str(tmp_path / "o2")])
    assert "Traceback" not in msg
    anchors = tmp_path / "anchors.json"
    anchors.write_text('{"Car": [1' + "0" * 400 + ", 2, 1.5]}")
    msg = _one_error(capsys, ["seek", "--nuscenes", str(info), "--anchors", str(anchors), "--out",
                              str(tmp_path / "o3")])
    assert "Traceback" not in msg


@needs_torch
@pytest.mark.parametrize(("content", "want"), [
    (DEEP, "nested too deeply"), ("[1, 2]", "expected a JSON object"),
    ('{"epochs": 1' + "0" * 40 + "}", "out of range"),
    ("\xff\xfe{}", "utf-8"),
])
def test_cli_train_bad_config_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                               content: str, want: str) -> None:
    cfg = tmp_path / "cfg.json"
    cfg.write_bytes(content.encode("latin1"))
    msg = _one_error(capsys, ["train", "--config", str(cfg), "--out", str(tmp_path / "run")])
    assert str(cfg) in msg and want in msg, msg


@needs_torch
@pytest.mark.parametrize(("setting", "want"), [
    ("epochs=" + "9" * 40, "--set epochs"), ("epochs=" + DEEP[:4000] + DEEP[-4000:], "epochs"),
    ("device=bogus", "device"),
])
def test_cli_train_bad_set_value_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             setting: str, want: str) -> None:
    msg = _one_error(capsys, ["train", "--preset", "smoke", "--out", str(tmp_path / "run"), "--set", setting])
    assert want in msg, msg


@needs_torch
@pytest.mark.skipif(torch is not None and torch.cuda.is_available(), reason="needs a machine without a GPU")
def test_cli_cuda_without_a_gpu_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    msg = _one_error(capsys, ["train", "--preset", "smoke", "--out", str(tmp_path / "run"),
                              "--set", "device=\"cuda\""])
    assert "no CUDA device" in msg, msg
    from fnp.checkpoint import resolve_device

    with pytest.raises(ValueError, match="--device cuda: torch sees no CUDA device"):
        resolve_device("cuda")


@needs_torch
def test_checkpoint_device_errors_do_not_blame_the_file(tmp_path: Path) -> None:
    from fnp.checkpoint import load_checkpoint, resolve_device

    with pytest.raises(ValueError, match="--device 'bogus': not a device"):
        load_checkpoint(tmp_path / "missing.pt", "bogus")
    assert resolve_device("cpu").type == "cpu"


def test_zero_quaternion_is_one_error() -> None:
    from fnp.data.nuscenes import pose_matrix

    for q in ([0, 0, 0, 0], [NAN, 0, 0, 0], [5, 0, 0, 0], [1, 0, 0]):
        with pytest.raises(ValueError, match="expected a unit quaternion"):
            pose_matrix([0, 0, 0], q)
    np.testing.assert_allclose(pose_matrix([1, 2, 3], [1, 0, 0, 0]), np.r_[np.c_[np.eye(3), [1, 2, 3]],
                                                                       [[0, 0, 0, 1]]])


@pytest.mark.parametrize("bad", [[1], {"a": 1}, None, True])
def test_coco_ids_must_be_scalars(tmp_path: Path, bad: Any) -> None:
    from fnp.detections import read_coco

    index = {"images": [{"id": 1, "file_name": "image_2/000000.png", "width": 10, "height": 10}],
             "categories": [{"id": 1, "name": "Car"}]}
    res = [{"image_id": 1, "category_id": 1, "bbox": [0, 0, 2, 2], "score": 0.5}]
    for where in ("image_id", "category_id"):
        r = [{**res[0], where: bad}]
        with pytest.raises(ValueError, match=rf"entry 0: '{where}' must be an integer or a string"):
            read_coco(r, index)
    with pytest.raises(ValueError, match=r"images\[0\]: 'id' must be an integer or a string"):
        read_coco(res, {**index, "images": [{**index["images"][0], "id": bad}]})

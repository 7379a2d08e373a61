"""fnp.data.nuscenes_results: the devkit results JSON, written and read back."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fnp.classes import NUSC_CLASS_ATTRIBUTES, NUSC_CLASSES
from fnp.data import nuscenes_results as nr


def _pose(yaw: float, t: tuple[float, float, float], pitch: float = 0.0) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    cp, sp = math.cos(pitch), math.sin(pitch)
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry
    T[:3, 3] = t
    return T


L2E = _pose(-math.pi / 2, (0.94, 0.0, 1.84))  # nuScenes LIDAR_TOP: lidar +y = ego +x
E2G = _pose(0.7, (400.0, 1100.0, 0.0))


def _sample(rng: np.random.Generator, k: int, token: str = "tok", velocity: bool = True):
    boxes = np.column_stack([rng.uniform(-40, 40, (k, 2)), rng.uniform(-2, 1, k),
                             rng.uniform(0.3, 8, (k, 3)), rng.uniform(-np.pi, np.pi, k)])
    return nr.SampleDetections(
        token=token, boxes=boxes, scores=rng.random(k), names=list(rng.choice(NUSC_CLASSES, k)),
        lidar2ego=L2E, ego2global=E2G,
        velocity=rng.normal(0, 3, (k, 2)) if velocity else None,
    )


def test_round_trip_and_file_layout(tmp_path):
    rng = np.random.default_rng(0)
    s = _sample(rng, 30)
    path = tmp_path / "results_nusc.json"
    rep = nr.write_results(path, [s, _sample(rng, 0, "empty")], meta={"use_camera": True})
    assert rep.num_samples == 2 and rep.num_boxes == 30 and rep.num_cut == 0 and rep.velocity_given
    data = json.loads(path.read_text())
    assert data["meta"] == {**nr.DEFAULT_META, "use_camera": True}
    assert list(data["results"]) == ["tok", "empty"] and data["results"]["empty"] == []
    box = data["results"]["tok"][0]
    assert set(box) == {"sample_token", "translation", "size", "rotation", "velocity",
                        "detection_name", "detection_score", "attribute_name"}
    # size is (w, l, h): the LiDAR box's (dy, dx, dz)
    np.testing.assert_allclose(box["size"], s.boxes[0, [4, 3, 5]])
    # translation = ego2global @ lidar2ego @ centre
    T = E2G @ L2E
    np.testing.assert_allclose(box["translation"], T[:3, :3] @ s.boxes[0, :3] + T[:3, 3])
    res = nr.read_results(path)
    back = nr.results_to_lidar(res.samples["tok"], L2E, E2G)
    np.testing.assert_allclose(back.boxes[:, :6], s.boxes[:, :6], atol=1e-9)
    dyaw = (back.boxes[:, 6] - s.boxes[:, 6] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(dyaw, 0.0, atol=1e-9)
    np.testing.assert_allclose(back.velocity, s.velocity, atol=1e-9)
    assert back.names == s.names
    # global yaw of a box = its LiDAR heading + the yaw of lidar2global (both about z)
    lidar_yaw = math.atan2(T[1, 0], T[0, 0])
    g = (res.samples["tok"].yaw - s.boxes[:, 6] - lidar_yaw + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(g, 0.0, atol=1e-9)


def test_cap_keeps_highest_scores(tmp_path):
    rng = np.random.default_rng(1)
    s = _sample(rng, 12)
    with pytest.warns(UserWarning, match="dropped"):
        rep = nr.write_results(tmp_path / "r.json", [s], max_boxes=5)
    assert rep.num_cut == 7 and rep.cut_samples == {"tok": 7}
    assert any("5-per-sample" in w for w in rep.warnings)
    got = sorted(b["detection_score"] for b in json.loads((tmp_path / "r.json").read_text())
                 ["results"]["tok"])
    np.testing.assert_allclose(got, np.sort(s.scores)[-5:])
    with pytest.raises(ValueError, match="at most 3"):
        nr.read_results(tmp_path / "r.json", max_boxes=3)


def test_no_velocity_warns_and_writes_zeros(tmp_path):
    s = _sample(np.random.default_rng(2), 4, velocity=False)
    with pytest.warns(UserWarning, match="mAVE"):
        rep = nr.write_results(tmp_path / "r.json", [s])
    assert not rep.velocity_given
    boxes = json.loads((tmp_path / "r.json").read_text())["results"]["tok"]
    assert all(b["velocity"] == [0.0, 0.0] for b in boxes)


def test_default_attributes():
    names = list(NUSC_CLASSES)
    slow = nr.attributes_from_velocity(names, None)
    assert dict(zip(names, slow, strict=True)) == {**nr.DEFAULT_ATTRIBUTE, "pedestrian":
                                                  "pedestrian.standing", "bus": "vehicle.stopped"}
    fast = nr.attributes_from_velocity(names, np.full((10, 2), 1.0))
    for n, a in zip(names, fast, strict=True):
        assert a == "" if n in ("barrier", "traffic_cone") else a in NUSC_CLASS_ATTRIBUTES[n]
    assert fast[names.index("car")] == "vehicle.moving"
    assert fast[names.index("bicycle")] == "cycle.with_rider"


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("boxes", np.array([[0, 0, 0, 0.0, 1, 1, 0]]), r"boxes\[0\]: size"),
        ("boxes", np.array([[0, np.nan, 0, 1, 1, 1, 0]]), r"boxes\[0\]: non-finite"),
        ("boxes", np.zeros((1, 5)), r"expected \(K, 7\)"),
        ("names", ["lorry"], r"names\[0\]: 'lorry'"),
        ("scores", np.array([np.nan]), r"scores\[0\]"),
        ("attributes", ["vehicle.parked"], r"attributes\[0\]"),
        ("lidar2ego", np.eye(3), "lidar2ego"),
    ],
)
def test_write_errors_name_the_field(tmp_path, field, value, match):
    s = nr.SampleDetections("t", np.array([[1.0, 2, 0, 4, 2, 1.5, 0]]), np.array([0.5]),
                            ["pedestrian"], L2E, E2G)
    setattr(s, field, value)
    with pytest.raises(ValueError, match=match):
        nr.write_results(tmp_path / "r.json", [s])
    assert not (tmp_path / "r.json").exists()


def test_read_errors(tmp_path):
    p = tmp_path / "r.json"
    good = {"sample_token": "a", "translation": [1, 2, 3], "size": [1, 2, 1], "rotation":
            [1, 0, 0, 0], "velocity": [0, 0], "detection_name": "car", "detection_score": 0.5,
            "attribute_name": ""}
    for change, match in (({"size": [0, 2, 1]}, r"results\['a'\]\[0\]\.size"),
                          ({"detection_name": "Car"}, "detection_name"),
                          ({"sample_token": "b"}, "differs from its key"),
                          ({"rotation": [0, 0, 0, 0]}, "got zeros"),
                          ({"translation": [1, 2]}, "translation")):
        p.write_text(json.dumps({"meta": {}, "results": {"a": [{**good, **change}]}}))
        with pytest.raises(ValueError, match=match):
            nr.read_results(p)
    p.write_text(json.dumps({"results": {}}))
    with pytest.raises(ValueError, match="'meta'"):
        nr.read_results(p)
    with pytest.raises(FileNotFoundError):
        nr.read_results(tmp_path / "missing.json")


@settings(max_examples=40, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-0.2, 0.2), st.floats(-4, 4))
def test_quaternion_round_trip_property(yaw, pitch, heading):
    R = _pose(yaw, (0, 0, 0), pitch)[:3, :3] @ _pose(heading, (0, 0, 0))[:3, :3]
    q = nr.matrix_to_quaternion(R)
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(nr.quaternion_to_matrix(q), R, atol=1e-12)

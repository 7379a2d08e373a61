"""fnp.config.dataclass_from_json: strict, typed JSON -> dataclass, errors name the key."""

from __future__ import annotations

import enum
import json
from dataclasses import dataclass, field
from typing import Any, Literal

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fnp.config import dataclass_from_json
from fnp.memory import BankConfig, Source


class Colour(enum.IntEnum):
    RED = 1
    BLUE = 2


@dataclass(frozen=True)
class Inner:
    size: tuple[float, float] = (0.2, 0.2)
    names: tuple[str, ...] = ("car",)


@dataclass(frozen=True)
class Outer:
    n: int
    rate: float = 1.0
    flag: bool = False
    mode: Literal["fixed", "reference"] = "fixed"
    limit: int | None = None
    colours: frozenset[Colour] | None = None
    inner: Inner = field(default_factory=Inner)
    extra: dict[str, float] = field(default_factory=dict)
    anything: Any = None

    def __post_init__(self) -> None:
        if self.n < 0:
            raise ValueError(f"n must be >= 0, got {self.n}")


def test_round_trip_converts_json_forms_back():
    got = dataclass_from_json(Outer, json.loads(json.dumps({
        "n": 3, "rate": 2, "flag": True, "mode": "reference", "limit": None, "colours": [2, 1],
        "inner": {"size": [0.4, 0.5], "names": ["a", "b"]}, "extra": {"x": 1}, "anything": [1],
    })))
    assert got == Outer(3, 2.0, True, "reference", None, frozenset({Colour.RED, Colour.BLUE}),
                        Inner((0.4, 0.5), ("a", "b")), {"x": 1.0}, [1])
    assert isinstance(got.rate, float) and isinstance(got.inner.size, tuple)
    assert dataclass_from_json(Outer, {"n": 0}) == Outer(0)


@pytest.mark.parametrize(
    ("d", "msg"),
    [
        ({"n": 1, "evil": 2}, r"^Outer: unknown key 'evil' \(known: n, rate, flag"),
        ({"n": 1, "a": 1, "b": 2}, r"^Outer: unknown keys 'a', 'b'"),
        ({}, r"^Outer: missing key\(s\) \['n'\]"),
        ({"n": "3"}, r"^Outer\.n: expected int, got '3'"),
        ({"n": True}, r"^Outer\.n: expected int, got True"),
        ({"n": 2.5}, r"^Outer\.n: expected int, got 2\.5"),
        ({"n": 1, "rate": "fast"}, r"^Outer\.rate: expected float"),
        ({"n": 1, "rate": False}, r"^Outer\.rate: expected float"),
        ({"n": 1, "flag": 1}, r"^Outer\.flag: expected bool, got 1"),
        ({"n": 1, "mode": "other"}, r"^Outer\.mode: expected one of \['fixed', 'reference'\]"),
        ({"n": 1, "limit": "x"}, r"^Outer\.limit: expected int, got 'x'"),
        ({"n": 1, "colours": [3]}, r"^Outer\.colours\[0\]: expected a Colour value \[1, 2\], got 3"),
        ({"n": 1, "colours": 1}, r"^Outer\.colours: expected frozenset"),
        ({"n": 1, "inner": {"size": [1, 2, 3]}}, r"^Outer\.inner\.size: expected 2 values"),
        ({"n": 1, "inner": {"size": [1, "b"]}}, r"^Outer\.inner\.size\[1\]: expected float"),
        ({"n": 1, "inner": {"sise": [1, 2]}}, r"^Outer\.inner: unknown key 'sise'"),
        ({"n": 1, "inner": [1, 2]}, r"^Outer\.inner: expected a JSON object"),
        ({"n": 1, "extra": {"x": "y"}}, r"^Outer\.extra\['x'\]: expected float"),
        ({"n": -1}, r"^Outer: n must be >= 0, got -1"),
    ],
)
def test_errors_name_the_key(d, msg):
    with pytest.raises(ValueError, match=msg):
        dataclass_from_json(Outer, d)


def test_not_an_object_and_not_a_dataclass():
    with pytest.raises(ValueError, match="Outer: expected a JSON object"):
        dataclass_from_json(Outer, [1, 2])
    with pytest.raises(TypeError, match="not a dataclass"):
        dataclass_from_json(dict, {})  # type: ignore[type-var]


@settings(max_examples=100, deadline=None)
@given(
    capacity=st.integers(1, 500),
    min_points=st.integers(0, 50),
    min_range=st.floats(0, 100, allow_nan=False),
    reset=st.booleans(),
    sources=st.none() | st.frozensets(st.sampled_from(list(Source))),
    classes=st.none() | st.frozensets(st.integers(-5, 30)),
    margin=st.floats(-1, 1, allow_nan=False),
)
def test_bank_config_json_round_trip(capacity, min_points, min_range, reset, sources, classes, margin):
    cfg = BankConfig(capacity, min_points, min_range, reset, sources, classes, margin)
    back = BankConfig.from_json(json.loads(json.dumps(cfg.to_json())))
    assert back == cfg and back.to_json() == cfg.to_json()
    assert back.sources is None or all(type(s) is Source for s in back.sources)


def test_detector_and_train_configs_can_adopt_it():
    # the other from_json readers (fnp.detector, fnp.train) follow the same pattern
    pytest.importorskip("torch")
    from fnp.detector import DetectorConfig
    from fnp.train import TrainConfig

    for cls in (DetectorConfig, TrainConfig):
        cfg = cls()
        assert dataclass_from_json(cls, json.loads(json.dumps(cfg.to_json()))) == cfg
    with pytest.raises(ValueError, match=r"TrainConfig\.detector\.voxel_size\[0\]: expected float"):
        dataclass_from_json(TrainConfig, {"detector": {"voxel_size": ["a", 0.2]}})
    with pytest.raises(ValueError, match=r"TrainConfig\.epochs: expected int, got '4'"):
        dataclass_from_json(TrainConfig, {"epochs": "4"})

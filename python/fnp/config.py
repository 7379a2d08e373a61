"""Dataclass configs from JSON: one strict reader for every ``from_json``.

`dataclass_from_json` builds a dataclass from a JSON object (a ``dict`` from
``json.load``, a file header, a checkpoint), checking each value against the
field's type annotation and converting the JSON forms back: lists to tuples or
frozensets, ints to `enum.Enum` members, nested objects to nested dataclasses.
Everything that does not fit is a `ValueError` naming the class, the key (with
its path for nested values, e.g. ``TrainConfig.detector.voxel_size[1]``), what
was expected and what was got; unknown keys name the key and list the known
ones. The dataclass's own ``__post_init__`` checks (ranges, cross-field rules)
run afterwards, their `TypeError` also becomes a `ValueError`.

Supported annotations: ``bool``, ``int`` (a JSON ``true`` is not an int),
``float`` (ints accepted), ``str``, ``None``, unions (``X | None``),
``Literal[...]``, `enum.Enum` subclasses, ``tuple[X, ...]``, ``tuple[X, Y]``,
``list[X]``, ``frozenset[X]`` / ``set[X]``, ``dict[str, X]`` / ``Mapping``,
nested dataclasses and ``Any``. Other annotations pass the value through.
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

__all__ = ["check_range", "dataclass_from_json", "require_finite_fields"]

T = TypeVar("T")

_MISSING = object()


def _hint_name(hint: Any) -> str:
    if isinstance(hint, type):
        return hint.__name__
    return str(hint).replace("typing.", "")


def _fail(where: str, hint: Any, value: Any) -> ValueError:
    shown = repr(value)
    if len(shown) > 80:
        shown = shown[:77] + "..."
    return ValueError(f"{where}: expected {_hint_name(hint)}, got {shown}")


def _convert(hint: Any, value: Any, where: str) -> Any:
    """``value`` (a JSON value) as type ``hint``; ValueError naming ``where`` otherwise."""
    if hint is Any or hint is object:
        return value
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin is typing.Union or origin is types.UnionType:
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:  # X | None: X's own, more precise message
            return _convert(options[0], value, where)
        for a in options:
            try:
                return _convert(a, value, where)
            except ValueError:
                continue
        raise _fail(where, hint, value)
    if origin is typing.Literal:
        for a in args:
            if type(a) is type(value) and a == value:
                return a
        raise ValueError(f"{where}: expected one of {list(args)}, got {value!r}")
    if hint is type(None) or hint is None:
        if value is not None:
            raise _fail(where, "null", value)
        return None
    if hint is bool:
        if not isinstance(value, bool):
            raise _fail(where, hint, value)
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(where, hint, value)
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _fail(where, hint, value)
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise _fail(where, hint, value)
        return value
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        if isinstance(value, hint):
            return value
        if isinstance(value, bool):
            raise _fail(where, hint, value)
        try:
            return hint(value)
        except ValueError:
            known = [m.value for m in hint]
            raise ValueError(f"{where}: expected a {hint.__name__} value {known}, got {value!r}") from None
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if isinstance(value, hint):
            return value
        return _from_json(hint, value, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise _fail(where, hint, value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if args:
            if len(value) != len(args):
                raise ValueError(f"{where}: expected {len(args)} values ({_hint_name(hint)}), "
                                 f"got {len(value)}: {value!r}")
            pairs = enumerate(zip(args, value, strict=True))
            return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in pairs)
        return tuple(value)
    if origin in (list, frozenset, set):
        if not isinstance(value, (list, tuple, set, frozenset)):
            raise _fail(where, hint, value)
        items = [_convert(args[0], v, f"{where}[{i}]") if args else v for i, v in enumerate(value)]
        return origin(items)
    if origin in (dict, Mapping) or hint in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise _fail(where, hint, value)
        if len(args) == 2:
            return {k: _convert(args[1], v, f"{where}[{k!r}]") for k, v in value.items()}
        return dict(value)
    return value


def _hints(cls: type) -> dict[str, Any]:
    try:
        return typing.get_type_hints(cls)
    except (NameError, TypeError):
        # an annotation that only exists under TYPE_CHECKING: check what resolves
        hints: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            hints[f.name] = f.type if not isinstance(f.type, str) else Any
        return hints


def _from_json(cls: type[T], d: Any, where: str) -> T:
    if not isinstance(d, Mapping):
        raise ValueError(f"{where}: expected a JSON object with the keys of {cls.__name__}, "
                         f"got {type(d).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = [k for k in d if k not in fields]
    if unknown:
        s = "s" if len(unknown) > 1 else ""
        raise ValueError(f"{where}: unknown key{s} {', '.join(repr(k) for k in unknown)} "
                         f"(known: {', '.join(fields)})")
    missing = [
        name
        for name, f in fields.items()
        if f.init and name not in d
        and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ValueError(f"{where}: missing key(s) {missing}")
    hints = _hints(cls)
    kw = {k: _convert(hints.get(k, Any), v, f"{where}.{k}") for k, v in d.items()}
    try:
        return cls(**kw)
    except (TypeError, ValueError) as e:
        # __post_init__'s range and cross-field checks; say which config failed
        raise ValueError(f"{where}: {e}") from e


def dataclass_from_json(cls: type[T], d: Any) -> T:
    """Build dataclass ``cls`` from the JSON object ``d`` (rules in the module docstring).

    Keys missing from ``d`` take the field's default. Raises `ValueError` naming
    ``cls`` and the offending key for unknown or missing keys and wrongly typed
    values, and for any error of ``cls.__post_init__``.
    """
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"dataclass_from_json: {cls!r} is not a dataclass")
    return _from_json(cls, d, cls.__name__)


def require_finite_fields(obj: Any) -> None:
    """ValueError naming the class and field of the first float of dataclass ``obj``
    (a float field, or a float inside a tuple / list field) that is NaN or infinite.

    Every config calls it first in ``__post_init__``: a NaN fails no ``<`` test, so
    without it ``grad_clip=NaN`` passes every range check and trains NaN weights."""
    import math

    cls = type(obj).__name__
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        items = list(enumerate(v)) if isinstance(v, (tuple, list)) else [(None, v)]
        for i, x in items:
            if isinstance(x, float) and not math.isfinite(x):
                where = f.name if i is None else f"{f.name}[{i}]"
                raise ValueError(f"{cls}.{where}: expected a finite number, got {x}")


def check_range(obj: Any, name: str, lo: float | None = None, hi: float | None = None, *,
                lo_open: bool = False, hi_open: bool = False) -> None:
    """ValueError naming ``ClassName.name`` unless ``lo <(=) value <(=) hi`` (each
    bound optional; ``*_open`` makes it strict). Tuples are checked item by item."""
    cls = type(obj).__name__
    v = getattr(obj, name)
    items = list(enumerate(v)) if isinstance(v, (tuple, list)) else [(None, v)]
    for i, x in items:
        if x is None:
            continue
        above = lo is None or (x > lo if lo_open else x >= lo)
        ok = above and (hi is None or (x < hi if hi_open else x <= hi))
        if not ok:
            left = "(-inf" if lo is None else f"{'(' if lo_open else '['}{lo}"
            right = "inf)" if hi is None else f"{hi}{')' if hi_open else ']'}"
            span = f"{left}, {right}"
            where = name if i is None else f"{name}[{i}]"
            raise ValueError(f"{cls}.{where}: expected a value in {span}, got {x}")

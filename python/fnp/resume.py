"""The settings record of a resumable output: what a resumed run must match.

``fnp seek`` (``OUT/seek_run.json``) and ``fnp detect`` (``DETS.jsonl.run.json``) resume
an interrupted run by keeping what is already written. That is only right when the run
that continues would have written the same: each records every setting that changes its
output, and `check_settings` refuses a resume whose settings differ, naming each setting
with its recorded and its new value. Inputs that are files are recorded by content
(`file_digest`: sha256 and size), so a detection file edited in place, or another file
under the same name, is a different input; a model folder by the content of its files
(`folder_digest`). Folders of data (a KITTI object folder, a nuScenes dataroot) are
recorded by their resolved path: hashing a dataset on every run would cost more than the
run.

The record is read and written under the output's lock (`fnp.lock`), so two runs cannot
both find no record and then write different ones.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fnp.io import JSONSyntaxError, atomic_write_text, load_json_file

__all__ = ["check_settings", "file_digest", "folder_digest", "jsonable", "settings_diff"]


def file_digest(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """``{"sha256": hex, "bytes": size}`` of the file ``path`` (``what``: the argument that
    named it, for the FileNotFoundError)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{what}: file not found: {p}")
    with p.open("rb") as f:
        digest = hashlib.file_digest(f, "sha256").hexdigest()
        size = os.fstat(f.fileno()).st_size
    return {"sha256": digest, "bytes": size}


def folder_digest(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """``{"sha256": hex, "files": n, "bytes": total}`` over the regular files under the
    folder ``path`` (symlinks followed, as a Hugging Face cache snapshot is made of them):
    the sha256 of the sorted ``relative path, file sha256`` lines."""
    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(f"{what}: folder not found: {root}")
    lines, total = [], 0
    for dirpath, dirnames, filenames in os.walk(root, followlinks=True):
        dirnames.sort()
        for name in sorted(filenames):
            p = Path(dirpath) / name
            if not p.is_file():
                continue  # a dangling link or a special file: not part of the model
            d = file_digest(p, what)
            total += d["bytes"]
            lines.append(f"{p.relative_to(root).as_posix()}\t{d['sha256']}\n")
    lines.sort()
    return {"sha256": hashlib.sha256("".join(lines).encode()).hexdigest(), "files": len(lines),
            "bytes": total}


def jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON values (dataclasses -> objects, tuples -> lists, enums -> their
    values, numpy scalars and arrays -> numbers and lists), so a record compares equal to
    itself after a JSON round trip."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set | frozenset):
        items = [jsonable(v) for v in obj]
        return sorted(items, key=repr) if isinstance(obj, set | frozenset) else items
    if isinstance(obj, enum.Enum):
        return jsonable(obj.value)
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return jsonable(obj.tolist())
    return repr(obj)


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    """Nested settings as ``{"a.b": value}``; an empty object nested in them is one value."""
    if isinstance(d, dict) and (d or not prefix):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}


_ABSENT = object()


def settings_diff(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """``name: recorded -> now`` for each setting that differs (nested settings by their
    dotted name, ``config.min_score``; values as JSON, cut to 60 characters), in the
    order of ``new``."""
    a, b = _flat(jsonable(old)), _flat(jsonable(new))
    out = []
    for k in [*b, *(k for k in a if k not in b)]:
        va, vb = a.get(k, _ABSENT), b.get(k, _ABSENT)
        if va != vb:
            out.append(f"{k}: {_show(va)} -> {_show(vb)}")
    return out


def _show(v: Any, width: int = 60) -> str:
    """A recorded value for a one-line message: its JSON, long ones (a list of 12
    headings) cut to ``width`` characters."""
    if v is _ABSENT:
        return "(not recorded)"
    text = json.dumps(v)
    return text if len(text) <= width else text[: width - 3] + "..."


def check_settings(record: Path, settings: Mapping[str, Any], *, output: str, hint: str,
                   overwrite: bool = False) -> None:
    """Refuse to resume ``output`` when its ``record`` holds other settings (unless
    ``overwrite``), then write ``settings`` as the record.

    Raises ValueError, one line: ``OUTPUT: made with other settings (recorded in RECORD):
    threshold: 0.0 -> 0.9; ...; HINT`` (at most 6 differences named, then how many more), or naming the
    record when it is not a settings record."""
    new = jsonable(settings)
    if record.is_file() and not overwrite:
        try:
            old = load_json_file(record)
        except (JSONSyntaxError, ValueError) as e:
            raise ValueError(f"{e} (not a settings record fnp wrote?); {hint}") from None
        if not isinstance(old, dict):
            raise ValueError(f"{record}: not a settings record (a JSON {type(old).__name__}); {hint}")
        diff = settings_diff(old, new)
        if diff:
            more = f"; and {len(diff) - 6} more" if len(diff) > 6 else ""
            raise ValueError(f"{output}: made with other settings (recorded in {record}): "
                             + "; ".join(diff[:6]) + more + f"; {hint}")
    atomic_write_text(record, json.dumps(new, indent=1) + "\n")

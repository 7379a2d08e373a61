"""Checkpoint files of ``fnp train``: data only, never code.

A checkpoint (``RUN/ckpt.pt``) is a `torch.save` zip whose pickle holds only
what torch's *weights-only* unpickler accepts: tensors, dicts, lists, tuples,
strings, bytes, ints, floats, bools and None. numpy arrays of the training state
are stored as tensors or lists and the memory bank as the bytes of its ``.npz``
file (`fnp.memory.MemoryBank.save`, itself loaded with ``allow_pickle=False``).
It is read with ``torch.load(weights_only=True)``, so a file crafted to run code
when unpickled (a ``__reduce__`` calling ``os.system``) is refused before any of
it runs.

Keys: ``format`` ("fnp-train-checkpoint"), ``version`` (1), ``config`` (the
`TrainConfig` JSON), ``model`` (state dict), ``optimizer``, ``scheduler``,
``scaler`` (state dicts), ``bank`` (bytes), ``state`` (`TrainState.to_dict`:
epoch, steps, EMA thresholds, pseudo-labels, history) and ``rng`` (python,
numpy Generator, torch CPU / CUDA states).

Writes are atomic (`fnp.io.atomic_write_bytes`).
"""

from __future__ import annotations

import io
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from fnp.io import atomic_write_bytes

__all__ = ["FORMAT", "VERSION", "load_checkpoint", "save_checkpoint"]

FORMAT = "fnp-train-checkpoint"
VERSION = 1


def save_checkpoint(ck: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """Write ``ck`` (plus ``format`` / ``version``) to ``path`` atomically.

    Raises ValueError when ``ck`` holds something the weights-only loader would
    refuse (checked by loading the bytes back before they replace ``path``)."""
    p = Path(path)
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "version": VERSION, **ck}, buf)
    data = buf.getvalue()
    try:  # a checkpoint we could not load back must not replace a good one
        torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise ValueError(f"checkpoint for {p} holds non-data objects: {e}") from None
    atomic_write_bytes(p, data)


def resolve_device(spec: str | torch.device, what: str = "--device") -> torch.device:
    """``spec`` ("cpu", "cuda", "cuda:N", a `torch.device`) as a device that exists
    here. ValueError naming ``what`` for a name torch does not know ("bogus") and for
    a CUDA device when torch sees none (or fewer)."""
    try:
        dev = torch.device(spec)
    except (RuntimeError, TypeError, ValueError):
        raise ValueError(f"{what} {spec!r}: not a device (cpu, cuda or cuda:N)") from None
    if dev.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0:
            raise ValueError(f"{what} {spec}: torch sees no CUDA device (use cpu)")
        if dev.index is not None and dev.index >= n:
            raise ValueError(f"{what} {spec}: torch sees {n} CUDA device(s)")
    elif dev.type != "cpu":
        raise ValueError(f"{what} {spec!r}: fnp runs on cpu or cuda")
    return dev


def load_checkpoint(path: str | os.PathLike[str], map_location: str | torch.device = "cpu"
                    ) -> dict[str, Any]:
    """Read a checkpoint written by ``fnp train`` (weights-only: no code runs).

    Raises FileNotFoundError for a missing file and ValueError, naming the file,
    for a truncated or corrupt file, a pickle that holds anything but data (a
    crafted file), or a file that is not an fnp checkpoint."""
    p = Path(path)
    map_location = resolve_device(map_location)  # a bad device is not a bad file
    if p.is_dir():
        inside = p / "ckpt.pt"
        hint = f"pass {inside}" if inside.is_file() else "fnp train writes RUN/ckpt.pt"
        raise IsADirectoryError(f"checkpoint {p}: is a folder, not a checkpoint file ({hint})")
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint not found: {p}")
    # torch.save writes a zip archive; a cut one has no central directory. Checked here
    # because torch (2.16) reports an empty or cut file as a refused pickle.
    try:
        is_zip = zipfile.is_zipfile(p)
    except OSError as e:
        raise ValueError(f"{p}: not a readable checkpoint: {e}") from None
    if not is_zip:
        raise ValueError(f"{p}: not a readable checkpoint (truncated or corrupt?): not a zip "
                         "archive, the format torch.save writes")
    try:
        ck = torch.load(p, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"{p}: refused: the checkpoint holds objects other than tensors and plain "
                         f"data (weights-only loading; nothing in it was run): {first}") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as e:
        if isinstance(e, FileNotFoundError):
            raise
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"{p}: not a readable checkpoint (truncated or corrupt?): {first}") from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise ValueError(f"{p}: not an fnp training checkpoint (no format={FORMAT!r} key)")
    if ck.get("version") != VERSION:
        raise ValueError(f"{p}: checkpoint version {ck.get('version')!r}, this fnp reads {VERSION}")
    for key in ("config", "model"):
        if key not in ck:
            raise ValueError(f"{p}: checkpoint has no {key!r} entry")
    return ck

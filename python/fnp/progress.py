"""Progress bars on stderr: tqdm when installed, else a plain counter."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator, Sized
from typing import TypeVar

__all__ = ["progress"]

T = TypeVar("T")


def progress(items: Iterable[T], desc: str, total: int | None = None, unit: str = "frame") -> Iterator[T]:
    """Iterate over ``items`` with a progress bar (count and rate) on stderr.

    Args:
        items: what to iterate over.
        desc: the bar's label.
        total: the number of items (default: ``len(items)`` where it has one).
        unit: what one item is, for the rate (``frame/s``).
    """
    if total is None and isinstance(items, Sized):
        total = len(items)
    try:
        from tqdm import tqdm
    except ImportError:
        tqdm = None
    if tqdm is not None:
        yield from tqdm(items, desc=desc, total=total, unit=unit, file=sys.stderr, leave=False)
        return
    t0 = time.perf_counter()
    i = 0
    for i, item in enumerate(items, start=1):
        yield item
        rate = i / max(time.perf_counter() - t0, 1e-9)
        of = f"/{total}" if total is not None else ""
        print(f"\r{desc}: {i}{of} ({rate:.1f} {unit}/s)", end="", file=sys.stderr, flush=True)
    if i:
        print(file=sys.stderr)

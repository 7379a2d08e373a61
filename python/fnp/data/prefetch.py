"""Read ahead: load the next items on a background thread while the caller works.

Labelling a dataset alternates reading a frame (file I/O and parsing, mostly
outside the GIL) with seeking it (the Rust core, which releases the GIL). With
`prefetch` the reads of the next ``depth`` frames overlap the current seek, and
at most ``depth`` loaded frames are held at any time, so memory does not grow
with the dataset.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

__all__ = ["prefetch"]

T = TypeVar("T")
R = TypeVar("R")


def prefetch(
    load: Callable[[T], R], items: Iterable[T], depth: int = 2, workers: int = 1
) -> Iterator[tuple[T, R]]:
    """Yield ``(item, load(item))`` in input order, loading up to ``depth`` items ahead
    on ``workers`` threads (``depth=0``: no thread, load in the caller).

    An exception raised by ``load`` is re-raised when its item's turn comes, so
    errors surface in input order. Closing the iterator early cancels the loads not
    yet started.
    """
    if depth < 0 or workers < 1:
        raise ValueError(f"prefetch: expected depth >= 0 and workers >= 1, got {depth}, {workers}")
    if depth == 0:
        for it in items:
            yield it, load(it)
        return
    source = iter(items)
    pending: deque[tuple[T, Future[R]]] = deque()
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="fnp-prefetch") as ex:
        try:
            for it in source:
                pending.append((it, ex.submit(load, it)))
                if len(pending) > depth:
                    head, fut = pending.popleft()
                    yield head, fut.result()
            while pending:
                head, fut = pending.popleft()
                yield head, fut.result()
        finally:
            for _, fut in pending:
                fut.cancel()

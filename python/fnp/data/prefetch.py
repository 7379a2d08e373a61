"""Read ahead and write behind: file I/O on background threads while the caller computes.

Labelling a dataset alternates reading a frame (file I/O and parsing, mostly
outside the GIL) with seeking it (the Rust core, which releases the GIL). With
`prefetch` the reads of the next ``depth`` frames overlap the current seek, and
at most ``depth`` loaded frames are held at any time, so memory does not grow
with the dataset. `WriteBehind` does the same for the result files: an atomic
write ends in an fsync and a rename (milliseconds each, GIL released) that
overlap the next seek instead of adding to it.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, TypeVar

__all__ = ["WriteBehind", "overlapped", "prefetch"]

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


def overlapped(
    items: Iterable[T],
    load: Callable[[T], R],
    start: Callable[[T, R], Any],
    finish: Callable[[T, R, Any], None],
    depth: int = 0,
    inflight: int = 1,
) -> Iterator[T]:
    """Compute on the items in order, each computation overlapping the I/O of its
    neighbours, all Python on the calling thread.

    ``start(item, loaded)`` launches a computation that runs without the GIL and
    returns a handle with ``result()`` (`fnp.seeker.SeekJob.start`);
    ``finish(item, loaded, result)`` consumes it (writes the result). Up to
    ``inflight`` computations run at once: the oldest is waited for only when
    that many are running, and is finished (written) once the next one has
    started, so writing item k and loading the next items happen while the
    pool computes. ``depth`` > 0 loads on a thread as in `prefetch`; at most
    ``inflight + depth + 1`` loaded items are held. Yields each item once it is
    finished (a progress bar can wrap this).
    """
    if inflight < 1:
        raise ValueError(f"overlapped: expected inflight >= 1, got {inflight}")
    running: deque[tuple[T, R, Any]] = deque()
    for item, loaded in prefetch(load, items, depth):
        done = None
        if len(running) == inflight:
            head = running.popleft()
            done = (head, head[2].result())
        running.append((item, loaded, start(item, loaded)))
        if done is not None:
            (it, ld, _), res = done
            finish(it, ld, res)
            yield it
    while running:
        it, ld, job = running.popleft()
        finish(it, ld, job.result())
        yield it


class WriteBehind:
    """Run write jobs on ``workers`` background threads, at most ``depth`` queued.

    Use as a context manager; ``submit(fn, *args)`` queues ``fn(*args)``. An
    exception of a job is re-raised by the next ``submit`` or on exit, so a failed
    write (a full disk) stops the run. With one worker the jobs run in submission
    order; with several, jobs run concurrently (an atomic write waits for two
    fsyncs, which the file system completes faster side by side), so put writes
    whose order matters into one job.
    """

    def __init__(self, depth: int = 4, workers: int = 1) -> None:
        if depth < 1 or workers < 1:
            raise ValueError(f"WriteBehind: expected depth >= 1 and workers >= 1, got {depth}, {workers}")
        self.depth = depth
        self._ex = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="fnp-write")
        self._pending: deque[Future[Any]] = deque()

    def __enter__(self) -> WriteBehind:
        return self

    def submit(self, fn: Callable[..., Any], *args: Any) -> None:
        while self._pending and (self._pending[0].done() or len(self._pending) >= self.depth):
            self._pending.popleft().result()
        self._pending.append(self._ex.submit(fn, *args))

    def close(self) -> None:
        """Wait for every queued job; re-raise the first failure."""
        try:
            while self._pending:
                self._pending.popleft().result()
        finally:
            self._ex.shutdown(wait=True)

    def __exit__(self, *exc: object) -> None:
        if exc[0] is not None:  # already failing: finish the queued writes, keep that error
            try:
                self.close()
            except Exception:  # noqa: BLE001 - the original error is the one to report
                pass
            return
        self.close()

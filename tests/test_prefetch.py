"""Read-ahead / write-behind helpers (fnp.data.prefetch) and the seek side file."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from fnp.data.prefetch import WriteBehind, overlapped, prefetch
from fnp.data.seekdir import cut_torn_line, read_scores


@pytest.mark.parametrize("depth", [0, 1, 3])
def test_prefetch_order_bound_and_errors(depth: int) -> None:
    live = []
    lock = threading.Lock()
    held = [0]

    def load(i: int) -> int:
        with lock:
            held[0] += 1
            live.append(held[0])
        time.sleep(0.001 * (i % 3))
        if i == 7:
            raise ValueError("frame 7 is bad")
        return i * i

    got = []
    with pytest.raises(ValueError, match="frame 7"):
        for i, r in prefetch(load, range(20), depth=depth):
            got.append((i, r))
            with lock:
                held[0] -= 1
    assert got == [(i, i * i) for i in range(7)]  # in order, the error at its turn
    assert max(live) <= depth + 2  # never more than depth frames ahead (+ the one in hand)


def test_write_behind_runs_everything_and_reports_failures(tmp_path: Path) -> None:
    with WriteBehind(depth=2, workers=3) as w:
        for i in range(10):
            w.submit((tmp_path / f"{i}.txt").write_text, str(i))
    assert sorted(int(p.read_text()) for p in tmp_path.iterdir()) == list(range(10))

    def boom() -> None:
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        with WriteBehind(depth=1) as w:
            w.submit(boom)
            for _ in range(5):
                w.submit(time.sleep, 0.001)
    with pytest.raises(ValueError, match="depth >= 1"):
        WriteBehind(depth=0)


def test_scores_side_file_torn_line_and_resume(tmp_path: Path) -> None:
    p = tmp_path / "scores.jsonl"
    p.write_text('{"frame": "000001", "labels": ["Car"]}\n{"frame": "000002", "lab')
    assert list(read_scores(tmp_path)) == ["000001"]  # a torn last line is ignored
    cut_torn_line(p)
    assert p.read_text() == '{"frame": "000001", "labels": ["Car"]}\n'
    with p.open("a") as f:  # the frame sought again (a resumed run): the last record wins
        f.write('{"frame": "000001", "labels": ["Van"]}\n')
    assert read_scores(tmp_path)["000001"]["labels"] == ["Van"]
    p.write_text('not json\n{"frame": "1"}\n')
    with pytest.raises(ValueError, match=r"scores.jsonl:1"):
        read_scores(tmp_path)


class _Job:
    """A stand-in for `fnp.seeker.SeekJob`: records when it was started and waited for."""

    def __init__(self, log: list[str], i: int) -> None:
        self.log, self.i = log, i
        log.append(f"start {i}")

    def result(self) -> int:
        self.log.append(f"wait {self.i}")
        return self.i * 10


@pytest.mark.parametrize("inflight", [1, 2, 3])
def test_overlapped_order_and_overlap(inflight: int) -> None:
    log: list[str] = []
    done: list[tuple[int, int, int]] = []

    def load(i: int) -> int:
        log.append(f"load {i}")
        return -i

    def finish(i: int, loaded: int, res: int) -> None:
        log.append(f"finish {i}")
        done.append((i, loaded, res))

    yielded = list(overlapped(range(6), load, lambda i, ld: _Job(log, i), finish, 0, inflight))
    assert yielded == list(range(6))
    assert done == [(i, -i, 10 * i) for i in range(6)]
    for i in range(6):
        # item i is waited for only once `inflight` later items are loaded, and written
        # after the next search started (the write overlaps it)
        if i + inflight < 6:
            assert log.index(f"load {i + inflight}") < log.index(f"wait {i}")
            assert log.index(f"start {i + inflight}") < log.index(f"finish {i}")
        running = sum(1 for j in range(6) if log.index(f"start {j}") < log.index(f"wait {i}"))
        assert running - i <= inflight  # never more than `inflight` searches at once
    with pytest.raises(ValueError, match="inflight >= 1"):
        list(overlapped(range(2), load, lambda i, ld: _Job(log, i), finish, 0, 0))


def test_overlapped_errors_surface_in_order() -> None:
    def start(i: int, ld: int) -> _Job:
        if i == 3:
            raise ValueError("frame 3 is bad")
        return _Job([], i)

    done: list[int] = []
    with pytest.raises(ValueError, match="frame 3"):
        for _ in overlapped(range(6), lambda i: i, start, lambda i, ld, r: done.append(i), 2, 2):
            pass
    assert done == [0]  # frame 1 and 2 were still running when frame 3 failed to start

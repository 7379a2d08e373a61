"""Read-ahead / write-behind helpers (fnp.data.prefetch) and the seek side file."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from fnp.commands.seek import cut_torn_line, read_scores
from fnp.data.prefetch import WriteBehind, prefetch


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

"""Thread safety, thread-count control and fork safety of the rayon-backed kernels."""

from __future__ import annotations

import multiprocessing as mp
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from conftest import camera_boxes, camera_points, make_calib, random_rects, scene

import fnp

JOIN_TIMEOUT_S = 60


def workload(seed: int = 0) -> dict[str, np.ndarray]:
    """Every parallel kernel once, on inputs big enough to use several threads."""
    rng = np.random.default_rng(seed)
    pts, boxes = scene(seed, n=30000, m=300)
    calib = make_calib(rng)
    cb = camera_boxes(rng, 600)
    cp = camera_points(rng, 30000)
    rects = random_rects(rng, 40)
    few = boxes[:3]
    o, i = fnp.points_in_boxes_indices(pts, boxes, 0.01)
    fo, fi = fnp.crop_frustum(cp, rects, calib)
    r_clip, v_clip = fnp.project_boxes(cb, calib, "clip")
    r_clamp, v_clamp = fnp.project_boxes(cb, calib, "clamp")
    return {
        "counts": fnp.points_in_boxes(pts, boxes, 0.01),
        "counts_few": fnp.points_in_boxes(pts, few),
        "csr_o": o,
        "csr_i": i,
        "corners": fnp.box_corners(boxes),
        "uvd": fnp.project_points(cp, calib),
        "r_clip": r_clip,
        "v_clip": v_clip,
        "r_clamp": r_clamp,
        "v_clamp": v_clamp,
        "fr_o": fo,
        "fr_i": fi,
        "iou_bev": fnp.iou_bev(boxes, boxes[:150]),
        "iou_3d": fnp.iou_3d(boxes[:150], boxes),
        "iou_2d": fnp.iou_2d(rects, rects),
        "nms_bev": fnp.nms_bev(boxes, np.linspace(0, 1, len(boxes)), 0.2),
        "nms_2d": fnp.nms_2d(rects, np.linspace(1, 0, len(rects)), 0.3),
    }


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        assert a[k].dtype == b[k].dtype, k


@pytest.fixture
def restore_threads():
    yield
    fnp.set_num_threads(0)


def test_num_threads_and_isa():
    assert fnp.num_threads() >= 1
    assert fnp.simd_isa() in {"avx512", "avx2", "baseline"}


def test_set_num_threads_roundtrip(restore_threads):
    default = fnp.num_threads()
    fnp.set_num_threads(3)
    assert fnp.num_threads() == 3
    fnp.set_num_threads(1)
    assert fnp.num_threads() == 1
    fnp.set_num_threads(0)
    assert fnp.num_threads() == default


def test_one_thread_equals_default(restore_threads):
    ref = workload(1)
    fnp.set_num_threads(1)
    assert_same(workload(1), ref)
    fnp.set_num_threads(5)  # more threads than cores
    assert_same(workload(1), ref)
    fnp.set_num_threads(0)
    assert_same(workload(1), ref)


def test_concurrent_calls_match_serial():
    seeds = [0, 1, 2, 3]
    serial = {s: workload(s) for s in seeds}
    jobs = [seeds[i % 4] for i in range(16)]
    with ThreadPoolExecutor(max_workers=8) as ex:
        results = list(ex.map(workload, jobs))
    for s, r in zip(jobs, results, strict=True):
        assert_same(r, serial[s])


def test_set_num_threads_while_other_threads_compute(restore_threads):
    ref = workload(2)

    def change_threads():
        for n in (1, 2, 3, 0, 4, 1, 0):
            fnp.set_num_threads(n)
        return None

    with ThreadPoolExecutor(max_workers=8) as ex:
        futs = [ex.submit(workload, 2) for _ in range(6)]
        futs += [ex.submit(change_threads) for _ in range(2)]
        out = [f.result(timeout=JOIN_TIMEOUT_S) for f in futs]
    for r in out[:6]:
        assert_same(r, ref)


# ---- fork safety --------------------------------------------------------------------------


def _child(conn, seed):
    try:
        conn.send(("ok", workload(seed), fnp.num_threads()))
    except BaseException as e:  # report, never hang
        conn.send(("error", repr(e), None))
    finally:
        conn.close()


def _run_forked(seed):
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_child, args=(child, seed))
    p.start()
    child.close()
    got = parent.recv() if parent.poll(JOIN_TIMEOUT_S) else None
    p.join(JOIN_TIMEOUT_S)
    if p.is_alive():
        p.kill()
        p.join(5)
        pytest.fail(f"forked child hung for more than {JOIN_TIMEOUT_S} s")
    assert got is not None, f"forked child sent nothing (exit code {p.exitcode})"
    assert p.exitcode == 0
    status, payload, n = got
    assert status == "ok", payload
    return payload, n


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # fork with threads, on purpose
def test_fork_after_pool_warm():
    ref = workload(3)  # warms the pool in this process
    got, n = _run_forked(3)
    assert_same(got, ref)
    assert n == fnp.num_threads()


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_fork_while_other_threads_compute():
    ref = workload(0)
    with ThreadPoolExecutor(max_workers=4) as ex:
        futs = [ex.submit(workload, 0) for _ in range(4)]
        got, _ = _run_forked(0)  # fork while the pool is busy in this process
        for f in futs:
            assert_same(f.result(timeout=JOIN_TIMEOUT_S), ref)
    assert_same(got, ref)
    assert_same(workload(0), ref)  # the parent's pool still works afterwards


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_fork_after_set_num_threads(restore_threads):
    ref = workload(4)
    fnp.set_num_threads(2)
    workload(4)
    got, n = _run_forked(4)
    assert n == 2
    assert_same(got, ref)


FORKS = 200
CHILD_TIMEOUT_S = 20.0


def _toggle(stop, errors) -> None:
    """Switch fnp between 1 and 2 threads, with a tiny parallel call after each switch:
    the pool registry's lock is taken and released all the time."""
    pts, box = np.zeros((4, 3), np.float32), np.array([[0, 0, 0, 1, 1, 1, 0]], np.float32)
    try:
        while not stop.is_set():
            for n in (1, 2):
                fnp.set_num_threads(n)
                fnp.points_in_boxes(pts, box)
    except BaseException as e:  # noqa: BLE001 - reported by the test
        errors.append(e)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # fork with threads, on purpose
def test_fork_while_another_thread_switches_the_pool(restore_threads):
    """Issue 16 item 3: a fork while another thread holds the pool's lock (in
    `set_num_threads` or the pool lookup) must not leave the child waiting on a lock
    whose holder does not exist there. Every child makes one call and exits; none may
    hang (on the old pool, about 1 child in 20 did)."""
    import threading
    import time

    stop, errors = threading.Event(), []
    th = threading.Thread(target=_toggle, args=(stop, errors), daemon=True)
    th.start()
    pts, box = np.ones((100, 3), np.float32), np.array([[1, 1, 1, 1, 1, 1, 0]], np.float32)
    hung, failed = 0, 0
    try:
        for _ in range(FORKS):
            pid = os.fork()
            if pid == 0:  # child: one call, then leave without running any Python cleanup
                code = 0
                try:
                    if fnp.points_in_boxes(pts, box)[0] != 100:
                        code = 3
                except BaseException:  # noqa: BLE001
                    code = 4
                os._exit(code)
            deadline = time.monotonic() + CHILD_TIMEOUT_S
            while True:
                done, status = os.waitpid(pid, os.WNOHANG)
                if done:
                    failed += os.waitstatus_to_exitcode(status) != 0
                    break
                if time.monotonic() > deadline:
                    hung += 1
                    os.kill(pid, 9)
                    os.waitpid(pid, 0)
                    break
                time.sleep(0.002)
    finally:
        stop.set()
        th.join(10)
    assert not errors, errors
    assert hung == 0, f"{hung} of {FORKS} forked children hung"
    assert failed == 0, f"{failed} of {FORKS} forked children failed"


def test_rayon_num_threads_env():
    env = dict(os.environ, RAYON_NUM_THREADS="3")
    code = (
        "import fnp, numpy as np; print(fnp.num_threads());"
        "fnp.points_in_boxes(np.zeros((10, 3)), np.ones((2, 7)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "3"


@pytest.mark.parametrize("n", [2**64, 2**63, -(2**64), 10**400, 4097, -1])
def test_set_num_threads_out_of_range_is_a_value_error(restore_threads, n):
    """Issue 27 item 13: a huge count was an OverflowError from the C conversion."""
    before = fnp.num_threads()
    with pytest.raises(ValueError, match=r"expected a thread count in \[0, 4096\]"):
        fnp.set_num_threads(n)
    assert fnp.num_threads() == before


@pytest.mark.parametrize("n", [1.5, "2", True, None])
def test_set_num_threads_non_integer_is_a_type_error(restore_threads, n):
    with pytest.raises(TypeError):
        fnp.set_num_threads(n)

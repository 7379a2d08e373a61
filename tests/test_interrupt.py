"""Ctrl-C during a command (issue 26 point 6): never a ``PanicException``, and once the
command's code runs, the one line ``fnp CMD: interrupted`` with exit code 130.

The cause of the old ``pyo3_runtime.PanicException: Failed to access NumPy array API
capsule``: ``fnp._core`` fetches numpy's C API at import (rust/py.rs, ``warm_up``);
rust-numpy does that by running numpy's Python code (``import numpy``,
``numpy.lib.NumpyVersion``) and panics when that raises, here the
``KeyboardInterrupt`` of a Ctrl-C landing in it. ``load_numpy_api`` now imports numpy
first and turns a panic that still gets through into the exception it carries.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import fnp

# the fnp this process imported (a checkout's python/ or site-packages), for the children
ENV = {**os.environ, "PYTHONPATH": str(Path(fnp.__file__).resolve().parents[1])}


def test_numpy_api_interrupted_inside_rust_numpy_is_a_keyboard_interrupt() -> None:
    """The deterministic case: the KeyboardInterrupt raised inside rust-numpy's own call of
    ``numpy.lib.NumpyVersion`` (what a Ctrl-C at that moment does) reaches Python as a
    KeyboardInterrupt, not a PanicException (a BaseException that names no cause)."""
    code = (
        "import numpy, numpy.lib\n"
        "def interrupted(*a, **k):\n"
        "    raise KeyboardInterrupt\n"
        "numpy.lib.NumpyVersion = interrupted\n"
        "try:\n"
        "    import fnp._core\n"
        "except KeyboardInterrupt as e:\n"
        "    print('KeyboardInterrupt', e)\n"
        "except BaseException as e:\n"
        "    print(type(e).__name__, e)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("KeyboardInterrupt interrupted while fnp._core loaded numpy's C API"), r.stdout
    assert "Panic" not in r.stdout + r.stderr


def test_numpy_api_failure_is_an_import_error_naming_numpy() -> None:
    code = (
        "import numpy, numpy.lib\n"
        "def broken(*a, **k):\n"
        "    raise RuntimeError('no version here')\n"
        "numpy.lib.NumpyVersion = broken\n"
        "try:\n"
        "    import fnp._core\n"
        "except ImportError as e:\n"
        "    print('ImportError', e)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ImportError fnp._core: numpy's C API could not be loaded"), r.stdout
    assert "no version here" in r.stdout


_NUMPY_INTERRUPTED = """
import os, signal, sys
class Finder:
    # numpy's first import, as a Ctrl-C in its C extension's start makes it: the interrupt
    # arrives, and CPython's PyCapsule_Import turns it into an ImportError naming datetime
    def find_spec(self, name, path=None, target=None):
        if name == "numpy":
            if KIND == "interrupt":
                try:
                    os.kill(os.getpid(), signal.SIGINT)
                    for _ in range(10**6):  # the handler runs between bytecodes
                        pass
                except KeyboardInterrupt:
                    pass
            raise ImportError('PyCapsule_Import could not import module "datetime"')
        return None
KIND = sys.argv[1]  # "plain": a broken numpy, no Ctrl-C
sys.meta_path.insert(0, Finder())
try:
    import fnp
except KeyboardInterrupt:
    print("KeyboardInterrupt")
except ImportError as e:
    print("ImportError", e)
"""


@pytest.mark.parametrize("kind", ["interrupt", "plain"])
def test_ctrl_c_in_numpys_first_import_is_a_keyboard_interrupt(kind: str) -> None:
    """A Ctrl-C while numpy's C extension starts came out as numpy's "Importing the numpy
    C-extensions failed" ImportError with a traceback through fnp/__init__.py (seen under
    load at a 0.06 s delay); `fnp._numpy_first` raises it as the KeyboardInterrupt it was.
    An ImportError without a Ctrl-C behind it stays one."""
    r = subprocess.run([sys.executable, "-c", _NUMPY_INTERRUPTED, kind], capture_output=True, text=True,
                       env=ENV, timeout=120)
    assert r.returncode == 0, r.stderr
    if kind == "interrupt":
        assert r.stdout.strip() == "KeyboardInterrupt", r.stdout
    else:
        assert r.stdout.startswith("ImportError PyCapsule_Import"), r.stdout


def test_import_fnp_leaves_the_sigint_handler_as_it_found_it() -> None:
    code = ("import signal\n"
            "def mine(*a): pass\n"
            "signal.signal(signal.SIGINT, mine)\n"
            "import fnp\n"
            "assert signal.getsignal(signal.SIGINT) is mine\n"
            "print('ok')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=120)
    assert r.stdout.strip() == "ok", r.stderr
    r = subprocess.run([sys.executable, "-c", "import signal, fnp\n"
                        "assert signal.getsignal(signal.SIGINT) is signal.default_int_handler"],
                       capture_output=True, text=True, env=ENV, timeout=120)
    assert r.returncode == 0, r.stderr


def _interrupt(args: list[str], delay: float) -> tuple[int, str]:
    p = subprocess.Popen([sys.executable, "-m", "fnp", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=ENV)
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    return p.returncode, err


@pytest.mark.parametrize("delay", [0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.13, 0.16])
def test_ctrl_c_in_the_first_tenth_of_a_second(tmp_path: Path, delay: float) -> None:
    """SIGINT at several small delays: while the interpreter starts (Python's own
    report, which no fnp code can change: exit 1 from its site start-up or "Fatal Python
    error: init_sys_streams"), while ``import fnp`` runs (Python's KeyboardInterrupt, exit
    by the signal), or in the command (one line, 130); never a panic."""
    rc, err = _interrupt(["demo", "--frames", "2", "--pictures", "0", "--out", str(tmp_path)], delay)
    assert "PanicException" not in err and "NumPy array API capsule" not in err, err
    assert rc in (130, -signal.SIGINT, 0, 1), (rc, err)  # 0: the demo was done before the signal
    if rc == 1:  # only the interpreter's own start-up, before any file of fnp ran
        assert f"{os.sep}fnp{os.sep}" not in err, err
    if "fnp demo: interrupted" in err:
        assert rc == 130 and err.strip() == "fnp demo: interrupted", err


def test_ctrl_c_in_a_running_command_is_one_line(tmp_path: Path) -> None:
    """Well inside the command: SIGINT once the demo's progress bar has started (200 frames
    take tens of seconds), however slow the machine is to get there."""
    p = subprocess.Popen([sys.executable, "-m", "fnp", "demo", "--frames", "200", "--pictures", "0",
                          "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV)
    assert p.stderr is not None
    seen = b""
    deadline = time.monotonic() + 120
    while b"fnp demo:" not in seen and time.monotonic() < deadline and p.poll() is None:
        seen += os.read(p.stderr.fileno(), 64)
    p.send_signal(signal.SIGINT)
    _, rest = p.communicate(timeout=120)
    rc, err = p.returncode, (seen + rest).decode()
    assert rc == 130, err
    # the progress bar (tqdm, left open) may precede it on the same line
    assert err.rstrip().endswith("fnp demo: interrupted") and err.count("interrupted") == 1, err
    assert "Traceback" not in err and "Panic" not in err

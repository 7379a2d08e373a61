"""Tests and benches run against the fnp that is installed (issue 26 point 9).

Under ``pip install .`` the checkout's ``python/`` holds the sources but no built
``fnp._core``; a child process started with that folder first on ``PYTHONPATH`` fails
with ``No module named 'fnp._core'``. Children get the folder the parent imported fnp
from (``Path(fnp.__file__).parents[1]``: site-packages, or a checkout with its
``_core`` built). Checked two ways: no test, bench or script builds a child's path from
the checkout's ``python/``; and a copy of the suite whose ``python/`` has no ``_core``
runs a subprocess test against an fnp installed elsewhere.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import fnp

REPO = Path(__file__).resolve().parents[1]
# the checkout's python/ as a path for a child (ROOT / "python", REPO / "python", ...)
CHECKOUT_PATH = re.compile(r"""(ROOT|REPO|parents\[\d\]|parent\.parent)\s*/\s*["']python["']""")


def test_no_child_is_pointed_at_the_checkouts_python_folder() -> None:
    offenders = []
    for folder in ("tests", "benches", "scripts"):
        for f in sorted((REPO / folder).rglob("*.py")):
            if f.resolve() == Path(__file__).resolve():
                continue
            for n, line in enumerate(f.read_text().splitlines(), start=1):
                if CHECKOUT_PATH.search(line):
                    offenders.append(f"{f.relative_to(REPO)}:{n}: {line.strip()}")
    assert offenders == [], "\n".join(offenders)


def test_the_pattern_catches_the_old_lines() -> None:
    """The check above can fail: the lines this issue found match it."""
    for old in ('env = {**os.environ, "PYTHONPATH": str(ROOT / "python")}',
                'sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))',
                "env = dict(os.environ, PYTHONPATH=str(REPO / 'python'))"):
        assert CHECKOUT_PATH.search(old), old
    assert not CHECKOUT_PATH.search('env = {**os.environ, "PYTHONPATH": str(checkout / "python")}')


def test_a_subprocess_test_runs_against_an_installed_fnp(tmp_path: Path) -> None:
    """A fresh clone (sources in repo/python, no _core) beside an installed fnp (site/fnp,
    with _core): the suite's subprocess test of ``import fnp`` passes against the
    installed one. With children pointed at repo/python it failed: no fnp._core there."""
    pkg = Path(fnp.__file__).resolve().parent
    site = tmp_path / "site"
    shutil.copytree(pkg, site / "fnp", ignore=shutil.ignore_patterns("__pycache__"))
    clone = tmp_path / "repo"
    shutil.copytree(pkg, clone / "python" / "fnp",
                    ignore=shutil.ignore_patterns("__pycache__", "_core*.so", "_core*.pyd"))
    shutil.copytree(REPO / "tests", clone / "tests", ignore=shutil.ignore_patterns("__pycache__", "devkit"))
    shutil.copy(REPO / "pyproject.toml", clone / "pyproject.toml")
    env = {**os.environ, "PYTHONPATH": str(site)}
    test = "tests/test_detect2d.py::test_import_fnp_imports_neither_torch_nor_transformers"
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", test],
                       cwd=clone, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "1 passed" in r.stdout

"""A restricted unpickler for the info files of OpenPCDet and mmdetection3d.

Unpickling an ordinary pickle runs whatever callable the file names (a
``__reduce__`` returning ``(os.system, ("...",))``). The info files hold only
data, so `load` admits exactly the globals that data needs and refuses every
other one before anything is called:

* builtins: ``set``, ``frozenset``, ``bytearray``, ``complex``, and
  ``collections.OrderedDict`` (dict, list, tuple, str, bytes, int, float, bool and
  None need no global);
* ``_codecs.encode`` (protocol 2 stores ``bytes`` as ``encode(str, "latin1")``),
  admitted only with the ``latin1`` / ``latin-1`` codec;
* numpy: ``numpy.ndarray``, ``numpy.dtype``, ``numpy[._]core.multiarray._reconstruct``
  and ``.scalar`` (arrays, dtypes and scalars: ``np.float64(1.0)``), and
  ``numpy[._]core.numeric._frombuffer`` (arrays under protocol 5).

Persistent ids (``persistent_load``) are refused too. A refused global is a
`RefusedGlobal` (a ValueError) naming the file and the global.
"""

from __future__ import annotations

import codecs
import collections
import pickle
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ADMITTED", "RefusedGlobal", "is_pickle_header", "load"]


class RefusedGlobal(ValueError):
    """A pickle names a global the restricted unpickler does not admit."""


def _encode_latin1(obj: str, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    if codecs.lookup(encoding).name != "iso8859-1":
        raise pickle.UnpicklingError(f"_codecs.encode with codec {encoding!r} (only latin1 is admitted)")
    return codecs.encode(obj, "latin1", errors)


def _numpy_core() -> Any:
    try:
        from numpy._core import multiarray, numeric  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core import multiarray, numeric  # type: ignore[no-redef]
    return multiarray, numeric


def _admitted() -> dict[tuple[str, str], Any]:
    multiarray, numeric = _numpy_core()
    table: dict[tuple[str, str], Any] = {
        ("builtins", "set"): set,
        ("builtins", "frozenset"): frozenset,
        ("builtins", "bytearray"): bytearray,
        ("builtins", "complex"): complex,
        ("__builtin__", "set"): set,
        ("__builtin__", "frozenset"): frozenset,
        ("__builtin__", "bytearray"): bytearray,
        ("__builtin__", "complex"): complex,
        ("collections", "OrderedDict"): collections.OrderedDict,
        ("_codecs", "encode"): _encode_latin1,
        ("numpy", "ndarray"): np.ndarray,
        ("numpy", "dtype"): np.dtype,
    }
    for core in ("numpy.core", "numpy._core"):
        table[(f"{core}.multiarray", "_reconstruct")] = multiarray._reconstruct
        table[(f"{core}.multiarray", "scalar")] = multiarray.scalar
        table[(f"{core}.numeric", "_frombuffer")] = numeric._frombuffer
    return table


ADMITTED: dict[tuple[str, str], Any] = _admitted()
"""``(module, name) -> object``: every global `load` admits."""


class _Unpickler(pickle.Unpickler):
    def __init__(self, file: Any, name: str) -> None:
        super().__init__(file)
        self._name = name

    def find_class(self, module: str, name: str) -> Any:
        try:
            return ADMITTED[(module, name)]
        except KeyError:
            raise RefusedGlobal(
                f"{self._name}: refused to unpickle global '{module} {name}' (an info file holds only "
                "builtin containers and numpy arrays, dtypes and scalars)"
            ) from None

    def persistent_load(self, pid: Any) -> Any:
        raise RefusedGlobal(f"{self._name}: refused to unpickle a persistent id")


def is_pickle_header(head: bytes) -> bool:
    """True for the first bytes of a pickle of protocol 2-5 (``\\x80`` + protocol)."""
    return len(head) >= 2 and head[0] == 0x80 and 2 <= head[1] <= 5


def load(path: str | PathLike[str]) -> Any:
    """Unpickle ``path`` admitting only `ADMITTED` globals. Raises ValueError naming
    the file when it is not a pickle of protocol 2-5, when it names any other
    global (`RefusedGlobal`, nothing called) and when it is truncated or corrupt."""
    p = Path(path)
    with p.open("rb") as f:
        head = f.read(2)
        if not is_pickle_header(head):
            what = "empty" if not head else "not a pickle of protocol 2-5"
            raise ValueError(f"{p}: {what} (truncated or corrupt? an info .pkl starts with \\x80 2-5)")
        f.seek(0)
        try:
            return _Unpickler(f, str(p)).load()
        except RefusedGlobal:
            raise
        except RecursionError:
            raise ValueError(f"{p}: the pickle nests too deeply") from None
        except MemoryError:
            raise ValueError(f"{p}: the pickle needs more memory than is available") from None
        except Exception as e:  # a corrupt pickle can raise almost anything
            raise ValueError(
                f"{p}: not a readable info file (truncated or corrupt?): {type(e).__name__}: {e}"
            ) from None

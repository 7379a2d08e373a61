"""numpy imported first, under a Ctrl-C guard (``import fnp``'s first line).

A Ctrl-C that lands while numpy's C extension starts (its first import in the process) is
turned by CPython's ``PyCapsule_Import`` into an ImportError ("could not import module
datetime", under numpy's advice on a broken install) that names no interrupt. Where SIGINT
has Python's default handler (the main thread, nothing installed by the application), a
handler that also notes the signal is in place for that import, and the ImportError it
caused is raised as the KeyboardInterrupt it was. The previous handler is restored at once.
"""

import signal
import threading
from types import FrameType

_interrupted = False


def _note_interrupt(signum: int, frame: FrameType | None) -> None:
    global _interrupted
    _interrupted = True
    raise KeyboardInterrupt


def import_numpy() -> None:
    """``import numpy``; a Ctrl-C during it is a KeyboardInterrupt, never an ImportError."""
    previous = None
    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        previous = signal.signal(signal.SIGINT, _note_interrupt)
    try:
        import numpy  # noqa: F401
    except ImportError:
        if _interrupted:
            raise KeyboardInterrupt from None
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


import_numpy()

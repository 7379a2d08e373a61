"""Optional dependencies: one-line errors that name the extra to install.

fnp's core needs only numpy and pillow. The detector and the training loop need
torch (``fnp[train]``), the open-vocabulary 2D detectors transformers
(``fnp[detect]``), the clustering baseline scikit-learn (``fnp[baselines]``).
`require` imports such a module or raises `MissingDependency`, which the CLI
prints as one line instead of a traceback.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["MissingDependency", "require"]

#: module -> PyPI distribution name, where the two differ.
_DIST = {"sklearn": "scikit-learn", "PIL": "pillow"}


class MissingDependency(ImportError):
    """An optional dependency is not installed; the message names the extra."""

    def __init__(self, module: str, extra: str, purpose: str | None = None) -> None:
        dist = _DIST.get(module, module)
        what = f"{purpose} needs {dist}" if purpose else f"{dist} is not installed"
        super().__init__(f"{what}: pip install 'fnp[{extra}]'")
        self.module = module
        self.extra = extra


def require(module: str, extra: str, purpose: str | None = None) -> ModuleType:
    """Import ``module`` or raise `MissingDependency` naming ``fnp[extra]``.

    Args:
        module: the import name, e.g. ``"torch"`` or ``"sklearn.cluster"``.
        extra: the fnp extra that installs it, e.g. ``"train"``.
        purpose: what needs it, for the message (e.g. ``"fnp train"``).
    """
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        top = module.split(".", 1)[0]
        if e.name is not None and e.name.split(".", 1)[0] != top:
            raise  # the module exists but one of *its* imports is missing: show that
        raise MissingDependency(top, extra, purpose) from e

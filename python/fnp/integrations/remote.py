"""What the framework entries share: one `fnp.propagate` call on a framework's arrays.

`RemotePropagator` holds the memory bank (read from the file ``fnp relabel`` or
`fnp.MemoryBank.from_seek` wrote), the mapping from the bank's labels to the framework's
class names, the `fnp.PropagatorConfig` and the per-process random generator. The
mmdetection3d transform (`fnp.integrations.mmdet3d`) and the OpenPCDet augmentor entry
(`fnp.integrations.openpcdet`) convert their boxes to fnp's (gravity centre, OpenPCDet's
yaw) and call `RemotePropagator.apply`, which calls `fnp.propagate` and nothing else: the
paste itself (choose, thin, place, paste) exists once, in `fnp.simulate`.

Labels: a bank stores integer labels. They are indices into ``bank_classes``, the class
list the bank was built with (``fnp relabel --classes``, ``MemoryBank.from_seek(...,
classes=...)``). A bank class that the framework does not train (not in ``classes``) is
never drawn.

Randomness: ``seed`` fixes the generator. In the main process it is
``numpy.random.default_rng(seed)``, created at the first frame and kept, so frame after
frame draws new pastes. In a torch DataLoader worker it is
``default_rng([seed, worker seed])`` with torch's per-worker seed (new every epoch for
non-persistent workers), so workers never repeat each other's pastes. ``seed=None`` draws
fresh entropy in every process. Tests and the three entry points' equality pass a
`numpy.random.Generator` to ``apply`` directly.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.config import dataclass_from_json
from fnp.memory import MemoryBank
from fnp.simulate import DropConfig, PasteConfig, PasteResult, PropagatorConfig, propagate

__all__ = ["PRESETS", "RemotePropagator", "make_config"]

PRESETS = ("fixed", "reference")


def make_config(preset: str = "fixed", paste: Mapping[str, Any] | None = None,
                drop: Mapping[str, Any] | None = None) -> PropagatorConfig:
    """`fnp.PropagatorConfig` of ``preset`` with some fields of its `fnp.PasteConfig` /
    `fnp.DropConfig` replaced by ``paste`` / ``drop`` (keys are the field names, case
    ignored, as OpenPCDet's YAML writes them upper case; ``remote`` takes a dict of
    `fnp.simulate.RemoteConfig` fields). ValueError naming the key for an unknown key or
    a wrong value."""
    if preset not in PRESETS:
        raise ValueError(f"preset: expected one of {list(PRESETS)}, got {preset!r}")
    base = PropagatorConfig.fixed() if preset == "fixed" else PropagatorConfig.reference()

    def merged(cls: type[Any], cur: Any, over: Mapping[str, Any] | None, what: str) -> Any:
        if over is None:
            return cur
        if not isinstance(over, Mapping):
            raise ValueError(f"{what}: expected a dict of {cls.__name__} fields, got {over!r}")
        d = dataclasses.asdict(cur)
        for k, v in over.items():
            key = str(k).lower()
            if key not in d:
                raise ValueError(f"{what}: unknown key {k!r}; {cls.__name__} has {sorted(d)}")
            if key == "remote" and isinstance(v, Mapping):
                v = {str(a).lower(): b for a, b in v.items()}
            d[key] = v
        return dataclass_from_json(cls, d)

    return PropagatorConfig(merged(PasteConfig, base.paste, paste, "paste"),
                            merged(DropConfig, base.drop, drop, "drop"))


def _torch_worker_seed() -> int | None:
    """torch's seed of this DataLoader worker, None outside a worker (or without torch: only
    a process that already imported torch.utils.data can be one of its workers)."""
    data = sys.modules.get("torch.utils.data")
    if data is None:
        return None
    info = data.get_worker_info()
    return None if info is None else int(info.seed)


class RemotePropagator:
    """The bank, the class mapping, the config and the generator of one framework entry.

    Args:
        bank: path of a `fnp.MemoryBank` file (``bank.npz`` of ``fnp relabel``), or a bank.
        bank_classes: the class name of each bank label (label i is ``bank_classes[i]``).
        classes: the framework's class names, in its label order (mmdetection3d's
            ``class_names``, OpenPCDet's ``CLASS_NAMES``).
        config: the propagator's config (`make_config`).
        seed: see the module docstring.

    Raises:
        FileNotFoundError / ValueError: naming the bank file when it is missing or not a
            bank; ValueError when a bank label has no name in ``bank_classes``, when
            names repeat, or when no bank class is one of ``classes``.
    """

    def __init__(self, bank: str | os.PathLike[str] | MemoryBank, bank_classes: Sequence[str],
                 classes: Sequence[str], config: PropagatorConfig | None = None,
                 seed: int | None = None) -> None:
        for name, names in (("bank_classes", bank_classes), ("classes", classes)):
            if isinstance(names, str) or not all(isinstance(n, str) for n in names):
                raise ValueError(f"{name}: expected a list of class names, got {names!r}")
            if len(set(names)) != len(names):
                raise ValueError(f"{name}: class names must be unique, got {list(names)}")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                                 or seed < 0):
            raise ValueError(f"seed: expected an integer >= 0 or None, got {seed!r}")
        if isinstance(bank, MemoryBank):
            self.bank_path: Path | None = None
            self.bank = bank
        else:
            self.bank_path = Path(bank)
            self.bank = MemoryBank.load(self.bank_path)
        self.bank_classes = tuple(bank_classes)
        self.classes = tuple(classes)
        where = f"bank {self.bank_path}" if self.bank_path is not None else "bank"
        stray = [c for c in self.bank.classes() if not 0 <= c < len(self.bank_classes)]
        if stray:
            raise ValueError(f"{where}: labels {stray} have no name in bank_classes "
                             f"{list(self.bank_classes)} (label i is bank_classes[i])")
        labels: list[int] = list(range(len(self.bank_classes)))
        if self.bank.config.classes is not None:
            labels = sorted(c for c in self.bank.config.classes if c < len(self.bank_classes))
        #: the bank labels drawn from: those the framework trains
        self.draw_labels = tuple(c for c in labels if self.bank_classes[c] in self.classes)
        if not self.draw_labels:
            raise ValueError(f"{where}: none of its classes {[self.bank_classes[c] for c in labels]} "
                             f"is one of the framework's classes {list(self.classes)}")
        #: framework label index of each bank label (-1: not trained)
        self.to_framework = np.array([self.classes.index(n) if n in self.classes else -1
                                      for n in self.bank_classes], dtype=np.int64)
        self.config = config if config is not None else PropagatorConfig.fixed()
        self.seed = None if seed is None else int(seed)
        self._rng: np.random.Generator | None = None
        self._rng_key: tuple[int, int | None] | None = None

    def __getstate__(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["_rng"], d["_rng_key"] = None, None  # each process makes its own
        return d

    def generator(self) -> np.random.Generator:
        """This process's generator (module docstring)."""
        key = (os.getpid(), _torch_worker_seed())
        if self._rng is None or self._rng_key != key:
            worker = key[1]
            if self.seed is None:
                self._rng = np.random.default_rng()
            elif worker is None:
                self._rng = np.random.default_rng(self.seed)
            else:
                self._rng = np.random.default_rng([self.seed, worker])
            self._rng_key = key
        return self._rng

    def apply(self, points: NDArray[Any], boxes: NDArray[Any],
              rng: np.random.Generator) -> tuple[PasteResult, NDArray[np.int64]]:
        """`fnp.propagate` on one frame.

        Args:
            points: (N, D) the frame's points (m), D = the bank's point width.
            boxes: (M, 7) the frame's boxes, fnp's layout (gravity centre, OpenPCDet yaw).
            rng: the randomness (`generator` in training).

        Returns:
            The `fnp.simulate.PasteResult` and (K,) int64 the framework label of each
            pasted object.
        """
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise ValueError(f"points: expected (N, 3+C), got shape {pts.shape}")
        d = self.bank.point_dim
        if d is not None and pts.shape[1] != d:
            where = self.bank_path if self.bank_path is not None else "the bank"
            raise ValueError(f"points: the frame's points have {pts.shape[1]} channels, {where} stores "
                             f"objects with {d}; build the bank from points loaded like the pipeline's "
                             "(load_dim / use_dim, NUM_POINT_FEATURES)")
        res = propagate(pts, boxes, self.bank, rng, self.config, classes=self.draw_labels)
        return res, self.to_framework[res.labels]

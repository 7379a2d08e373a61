"""Read an ``fnp seek`` output folder as per-frame pseudo-labels.

KITTI runs write ``OUT/<id>.txt`` (16-column KITTI result lines; the score column
is the ranking score ``2D x oracle`` for detections) and ``OUT/scores.jsonl``;
nuScenes runs write ``OUT/<token>.json`` (every input 2D box with its 3D box,
``valid``, ``ranking_scores``). `PseudoLabels` holds the valid boxes of one
frame in fnp's LiDAR layout.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fnp.data.kitti import KittiCalib, read_labels

__all__ = ["PseudoLabels", "read_kitti_pseudo", "read_nuscenes_pseudo"]


@dataclass(frozen=True, eq=False)
class PseudoLabels:
    """One frame's pseudo-labels.

    Attributes:
        frame: KITTI frame id or nuScenes sample token.
        names: K class names.
        boxes: (K, 7) float64 LiDAR boxes ``[x, y, z, dx, dy, dz, heading]``, z at the
            gravity centre (metres, radians).
        boxes2d: (K, 4) float64 ``[x1, y1, x2, y2]`` px of the 2D box each was sought from.
        scores: (K,) float64 confidence (the ranking score of ``fnp seek``).
        cameras: K camera names (``CAM_FRONT``...) the boxes were sought from, or None
            (KITTI: always ``image_2``).
    """

    frame: str
    names: list[str]
    boxes: NDArray[np.float64]
    boxes2d: NDArray[np.float64]
    scores: NDArray[np.float64]
    cameras: list[str] | None = None

    def __len__(self) -> int:
        return len(self.names)

    def select(self, classes: set[str]) -> PseudoLabels:
        """Only the rows whose class is in ``classes``."""
        k = [i for i, n in enumerate(self.names) if n in classes]
        cams = None if self.cameras is None else [self.cameras[i] for i in k]
        return PseudoLabels(
            self.frame, [self.names[i] for i in k], self.boxes[k], self.boxes2d[k], self.scores[k], cams
        )


def read_kitti_pseudo(out_dir: str | Path, frame_id: str, calib: KittiCalib) -> PseudoLabels | None:
    """The pseudo-labels of a KITTI frame from ``OUT/<id>.txt`` (None if it has no file).

    Boxes are recomputed from the file's camera columns (4 decimals) with ``calib``.
    Raises ValueError naming the file when it has no score column.
    """
    p = Path(out_dir) / f"{frame_id}.txt"
    if not p.is_file():
        return None
    lab = read_labels(p, calib)
    if lab.scores is None:
        raise ValueError(f"{p}: a KITTI label file (15 columns); expected fnp seek results (16 columns)")
    keep = lab.has_3d
    return PseudoLabels(
        frame=frame_id,
        names=lab.names_3d,
        boxes=lab.boxes[keep],
        boxes2d=lab.boxes2d[keep],
        scores=lab.scores[keep],
    )


def read_nuscenes_pseudo(out_dir: str | Path, token: str) -> PseudoLabels | None:
    """The valid boxes of ``OUT/<token>.json`` scored by ``ranking_scores`` (None if absent)."""
    p = Path(out_dir) / f"{token}.json"
    if not p.is_file():
        return None
    try:
        doc = json.loads(p.read_text())
        v = [i for i, ok in enumerate(doc["valid"]) if ok]
        return PseudoLabels(
            frame=token,
            names=[str(doc["labels"][i]) for i in v],
            boxes=np.array([doc["boxes"][i] for i in v], dtype=np.float64).reshape(-1, 7),
            boxes2d=np.array([doc["boxes2d"][i] for i in v], dtype=np.float64).reshape(-1, 4),
            scores=np.array([doc["ranking_scores"][i] for i in v], dtype=np.float64),
            cameras=[str(doc["cameras"][i]) for i in v] if "cameras" in doc else None,
        )
    except (json.JSONDecodeError, KeyError, IndexError, TypeError) as e:
        raise ValueError(f"{p}: not an fnp seek per-sample file ({type(e).__name__}: {e})") from None

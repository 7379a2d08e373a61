"""nuScenes detection results files (the devkit's / leaderboard's ``results_nusc.json``).

Layout (nuscenes-devkit ``eval/detection/README.md``, checked against
``nuscenes.eval.common.loaders.load_prediction``)::

    {"meta": {"use_camera": bool, "use_lidar": bool, "use_radar": bool,
              "use_map": bool, "use_external": bool},
     "results": {sample_token: [
         {"sample_token": str,                 # equal to the key (matching reads this field)
          "translation": [x, y, z],            # box centre, global frame, metres
          "size": [w, l, h],                   # metres (note: width first)
          "rotation": [qw, qx, qy, qz],        # global frame
          "velocity": [vx, vy],                # global frame, m/s
          "detection_name": str,               # one of the 10 detection classes
          "detection_score": float,
          "attribute_name": str}, ...]}}       # an attribute of the class, or "" (cone, barrier)

fnp's boxes are (K, 7) ``[x, y, z, dx, dy, dz, heading]`` in the LIDAR_TOP frame with
(x, y, z) the geometric centre, dx the length along the heading, heading counter-clockwise
from +x about +z (`SampleDetections`). `write_results` maps them to the global frame with the
sample's ``ego2global @ lidar2ego``: centre transformed as a point, rotation
``R_global = R(ego2global) R(lidar2ego) Rz(heading)`` as a unit quaternion with qw >= 0,
size reordered to (w, l, h), velocity ``R(ego2global) R(lidar2ego) [vx, vy, 0]`` and its
first two components. `read_results` and `results_to_lidar` go back.

Per sample at most ``max_boxes`` (the devkit's ``max_boxes_per_sample``, 500) boxes are
written: the highest scores, ties by original order; the cut is reported in `WriteReport`.

Attributes, when the detector gives none, follow the rule mmdetection3d's
``NuScenesMetric`` (and OpenPCDet's ``transform_det_annos_to_nusc_annos``) apply to their
baselines' output: with a speed ``> 0.2`` m/s, vehicles get ``vehicle.moving`` and
motorcycles / bicycles ``cycle.with_rider``; slower, pedestrians get ``pedestrian.standing``
and buses ``vehicle.stopped``; everything else gets the class default (`DEFAULT_ATTRIBUTE`:
car, truck, trailer, construction_vehicle ``vehicle.parked``; bus ``vehicle.moving``;
pedestrian ``pedestrian.moving``; motorcycle, bicycle ``cycle.without_rider``; barrier,
traffic_cone ``""``). Without velocities every speed is 0.

Without velocities the file carries zeros and a warning is issued (and kept in
``WriteReport.warnings``): the devkit's mAVE (and NDS through it) then measures the GT speeds,
not the detector.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.calib import RIGID_TOLERANCE, rotation_error
from fnp.classes import NUSC_ATTRIBUTES, NUSC_CLASS_ATTRIBUTES, NUSC_CLASSES
from fnp.io import JSONSyntaxError, atomic_write_text, load_json_file

__all__ = [
    "DEFAULT_ATTRIBUTE",
    "DEFAULT_META",
    "MAX_BOXES_PER_SAMPLE",
    "NuscenesResults",
    "SampleDetections",
    "SampleResults",
    "WriteReport",
    "attributes_from_velocity",
    "global_to_lidar",
    "lidar_to_global",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "read_results",
    "results_to_lidar",
    "write_results",
]

StrPath = str | PathLike[str]
F64 = NDArray[np.float64]

#: The devkit's ``max_boxes_per_sample`` (detection_cvpr_2019).
MAX_BOXES_PER_SAMPLE = 500

#: ``meta`` written when none is given (a LiDAR-only method); `write_results` merges the
#: caller's ``meta`` over it.
DEFAULT_META: dict[str, bool] = {
    "use_camera": False,
    "use_lidar": True,
    "use_radar": False,
    "use_map": False,
    "use_external": False,
}

#: Attribute of a class when nothing better is known (mmdetection3d ``DefaultAttribute``).
DEFAULT_ATTRIBUTE: dict[str, str] = {
    "car": "vehicle.parked",
    "pedestrian": "pedestrian.moving",
    "trailer": "vehicle.parked",
    "truck": "vehicle.parked",
    "bus": "vehicle.moving",
    "motorcycle": "cycle.without_rider",
    "construction_vehicle": "vehicle.parked",
    "bicycle": "cycle.without_rider",
    "barrier": "",
    "traffic_cone": "",
}

_VEHICLES = ("car", "construction_vehicle", "bus", "truck", "trailer")
_CYCLES = ("bicycle", "motorcycle")


@dataclass
class SampleDetections:
    """One sample's detections in fnp's LIDAR_TOP frame.

    Attributes:
        token: the sample token.
        boxes: (K, 7) ``[x, y, z, dx, dy, dz, heading]`` metres / radians, (x, y, z) the
            box centre, dx the length along the heading (extra columns are ignored).
        scores: (K,) detection scores (finite).
        names: K nuScenes detection names (`fnp.classes.NUSC_CLASSES`).
        lidar2ego: (4, 4) LIDAR_TOP -> ego of the keyframe.
        ego2global: (4, 4) ego -> global of the keyframe.
        velocity: (K, 2) ``(vx, vy)`` m/s in the LIDAR_TOP frame, or None (not predicted).
        attributes: K attribute names, or None (derived, see the module notes).
    """

    token: str
    boxes: NDArray[Any]
    scores: NDArray[Any]
    names: list[str]
    lidar2ego: NDArray[Any]
    ego2global: NDArray[Any]
    velocity: NDArray[Any] | None = None
    attributes: list[str] | None = None


@dataclass
class WriteReport:
    """What `write_results` wrote.

    Attributes:
        path: the file written.
        num_samples: samples in the file (empty ones included).
        num_boxes: boxes written.
        num_cut: boxes dropped by the ``max_boxes`` cap, over all samples.
        cut_samples: {sample token: boxes dropped} for the samples over the cap.
        velocity_given: every sample had a velocity.
        warnings: the warnings issued (also sent through `warnings.warn`).
    """

    path: Path
    num_samples: int
    num_boxes: int
    num_cut: int = 0
    cut_samples: dict[str, int] = field(default_factory=dict)
    velocity_given: bool = True
    warnings: list[str] = field(default_factory=list)


@dataclass
class SampleResults:
    """One sample of a results file, global frame, K boxes.

    translation: (K, 3) m; size: (K, 3) ``(w, l, h)`` m; rotation: (K, 4) ``(qw, qx, qy, qz)``;
    velocity: (K, 2) m/s (NaN allowed); scores: (K,); names, attributes: K str.
    """

    token: str
    translation: F64
    size: F64
    rotation: F64
    velocity: F64
    scores: F64
    names: list[str]
    attributes: list[str]

    def __len__(self) -> int:
        return len(self.names)

    @property
    def yaw(self) -> F64:
        """(K,) global yaw (radians) of each box's +x (length) axis, as the devkit's
        ``quaternion_yaw``: ``atan2`` of the rotated x axis in the global xy plane."""
        R = quaternion_to_matrix(self.rotation)
        return np.arctan2(R[:, 1, 0], R[:, 0, 0])


@dataclass
class NuscenesResults:
    """A results file: ``meta`` and the samples in file order (`SampleResults`)."""

    path: Path
    meta: dict[str, Any]
    samples: dict[str, SampleResults]

    def __len__(self) -> int:
        return len(self.samples)

    @property
    def num_boxes(self) -> int:
        """Boxes over all samples."""
        return sum(len(s) for s in self.samples.values())


# ---------------------------------------------------------------------------------------------
# rotations


def quaternion_to_matrix(q: NDArray[Any]) -> F64:
    """(..., 4) quaternions ``(w, x, y, z)`` (normalised here) -> (..., 3, 3) rotations."""
    a = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(a / np.where(n > 0, n, 1.0), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_to_quaternion(R: NDArray[Any]) -> F64:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions ``(w, x, y, z)`` with w >= 0.

    Shepperd's method: the largest of the four diagonal combinations is the pivot, so the
    result is accurate for every rotation (no division by a small trace).
    """
    m = np.asarray(R, dtype=np.float64)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    t = np.stack(
        [
            m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2],
            m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2],
            -m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2],
            -m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2],
        ],
        -1,
    )
    k = np.argmax(t, axis=1)
    sq = 2.0 * np.sqrt(np.maximum(1.0 + np.take_along_axis(t, k[:, None], 1)[:, 0], 1e-300))
    r = m
    d21, d02, d10 = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
    s01, s02, s12 = r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1]
    cand = np.stack(
        [
            np.stack([sq * sq / 4, d21, d02, d10], -1),
            np.stack([d21, sq * sq / 4, s01, s02], -1),
            np.stack([d02, s01, sq * sq / 4, s12], -1),
            np.stack([d10, s02, s12, sq * sq / 4], -1),
        ],
        1,
    )  # (n, 4 pivots, 4) = s * q for each pivot choice
    q = cand[np.arange(len(m)), k] / sq[:, None]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(*shape, 4)


def _rz(yaw: F64) -> F64:
    c, s = np.cos(yaw), np.sin(yaw)
    z, o = np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _transform(T: NDArray[Any], what: str) -> F64:
    a = np.asarray(T, dtype=np.float64)
    if a.shape != (4, 4) or not np.isfinite(a).all():
        raise ValueError(f"{what}: expected a finite (4, 4) transform, got shape {a.shape}")
    # the readers' rule (fnp.calib.RIGID_TOLERANCE), so a pose they admit is written
    off, det = rotation_error(a[:3, :3])
    if off > RIGID_TOLERANCE or det < 0:
        raise ValueError(f"{what}: the rotation part is not a proper rotation")
    return a


def lidar_to_global(
    boxes: NDArray[Any], lidar2ego: NDArray[Any], ego2global: NDArray[Any],
    velocity: NDArray[Any] | None = None,
) -> tuple[F64, F64, F64, F64]:
    """fnp LiDAR boxes (K, >=7) -> (translation (K, 3), size (w, l, h) (K, 3), rotation
    (K, 4) ``(w, x, y, z)``, velocity (K, 2)) in the global frame (zeros without velocity)."""
    b = np.asarray(boxes, dtype=np.float64)
    if b.size == 0:
        b = b.reshape(0, 7)
    T = _transform(ego2global, "ego2global") @ _transform(lidar2ego, "lidar2ego")
    trans = b[:, :3] @ T[:3, :3].T + T[:3, 3]
    size = b[:, [4, 3, 5]]
    rot = matrix_to_quaternion(T[:3, :3] @ _rz(b[:, 6])) if len(b) else np.zeros((0, 4))
    if velocity is None:
        vel = np.zeros((len(b), 2))
    else:
        v = np.asarray(velocity, dtype=np.float64).reshape(len(b), 2)
        v3 = np.column_stack([v, np.zeros(len(b))])
        vel = (v3 @ T[:3, :3].T)[:, :2]
    return trans, size, rot, vel


def global_to_lidar(
    sample: SampleResults, lidar2ego: NDArray[Any], ego2global: NDArray[Any]
) -> tuple[F64, F64]:
    """A results sample -> (boxes (K, 7) fnp LiDAR frame, velocity (K, 2) LiDAR frame).

    heading is the yaw of the box's +x axis seen in the LiDAR frame (exact when the
    box is upright in that frame); velocity is ``R^-1 [vx, vy, 0]``, first two components.
    """
    T = _transform(ego2global, "ego2global") @ _transform(lidar2ego, "lidar2ego")
    inv = np.linalg.inv(T)
    k = len(sample)
    xyz = sample.translation @ inv[:3, :3].T + inv[:3, 3]
    R = inv[:3, :3] @ quaternion_to_matrix(sample.rotation) if k else np.zeros((0, 3, 3))
    heading = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    boxes = np.column_stack([xyz, sample.size[:, [1, 0, 2]], heading]).reshape(k, 7)
    v3 = np.column_stack([sample.velocity, np.zeros(k)])
    return boxes, (v3 @ inv[:3, :3].T)[:, :2].reshape(k, 2)


def attributes_from_velocity(names: Sequence[str], velocity: NDArray[Any] | None) -> list[str]:
    """The baselines' attribute per box from its class and speed (see the module notes)."""
    k = len(names)
    speed = (np.zeros(k) if velocity is None
             else np.hypot(*np.asarray(velocity, dtype=np.float64).reshape(k, 2).T))
    out = []
    for n, s in zip(names, speed, strict=True):
        if s > 0.2:
            a = ("vehicle.moving" if n in _VEHICLES
                 else "cycle.with_rider" if n in _CYCLES else DEFAULT_ATTRIBUTE[n])
        else:
            a = ("pedestrian.standing" if n == "pedestrian"
                 else "vehicle.stopped" if n == "bus" else DEFAULT_ATTRIBUTE[n])
        out.append(a)
    return out


# ---------------------------------------------------------------------------------------------
# write


def _check_sample(s: SampleDetections, i: int) -> tuple[F64, F64, list[str]]:
    where = f"samples[{i}] (token {s.token!r})"
    if not isinstance(s.token, str) or not s.token:
        raise ValueError(f"samples[{i}].token: expected a non-empty sample token, got {s.token!r}")
    b = np.asarray(s.boxes, dtype=np.float64)
    if b.size == 0:
        b = b.reshape(0, 7)
    if b.ndim != 2 or b.shape[1] < 7:
        raise ValueError(f"{where}.boxes: expected (K, 7), got shape {b.shape}")
    k = len(b)
    sc = np.asarray(s.scores, dtype=np.float64).reshape(-1)
    names = [str(n) for n in s.names]
    if len(sc) != k or len(names) != k:
        raise ValueError(f"{where}: {k} boxes but {len(sc)} scores and {len(names)} names")
    bad = np.flatnonzero(~np.isfinite(b[:, :7]).all(axis=1))
    if len(bad):
        raise ValueError(f"{where}.boxes[{bad[0]}]: non-finite values {b[bad[0], :7].tolist()}")
    bad = np.flatnonzero((b[:, 3:6] <= 0).any(axis=1))
    if len(bad):
        raise ValueError(
            f"{where}.boxes[{bad[0]}]: size (dx, dy, dz) must be > 0 m, got {b[bad[0], 3:6].tolist()}"
        )
    bad = np.flatnonzero(~np.isfinite(sc))
    if len(bad):
        raise ValueError(f"{where}.scores[{bad[0]}]: expected a finite score, got {sc[bad[0]]}")
    for j, n in enumerate(names):
        if n not in NUSC_CLASS_ATTRIBUTES:
            raise ValueError(
                f"{where}.names[{j}]: {n!r} is not a nuScenes detection class {NUSC_CLASSES}"
            )
    if s.velocity is not None and np.size(s.velocity) != 2 * k:
        raise ValueError(f"{where}.velocity: expected ({k}, 2) m/s, got shape {np.shape(s.velocity)}")
    if s.attributes is not None:
        if len(s.attributes) != k:
            raise ValueError(f"{where}.attributes: expected {k} names, got {len(s.attributes)}")
        for j, (n, a) in enumerate(zip(names, s.attributes, strict=True)):
            if a != "" and a not in NUSC_CLASS_ATTRIBUTES[n]:
                raise ValueError(
                    f"{where}.attributes[{j}]: {a!r} is not an attribute of {n!r} "
                    f"(allowed: {NUSC_CLASS_ATTRIBUTES[n] or ('',)})"
                )
    return b, sc, names


def _meta(meta: Mapping[str, Any] | None) -> dict[str, bool]:
    out = dict(DEFAULT_META)
    for k, v in (meta or {}).items():
        if k not in DEFAULT_META:
            raise ValueError(f"meta: unknown key {k!r}; expected some of {sorted(DEFAULT_META)}")
        if not isinstance(v, bool | np.bool_):
            raise ValueError(f"meta[{k!r}]: expected a bool, got {v!r}")
        out[k] = bool(v)
    return out


def write_results(
    path: StrPath,
    samples: Iterable[SampleDetections],
    *,
    meta: Mapping[str, Any] | None = None,
    max_boxes: int = MAX_BOXES_PER_SAMPLE,
) -> WriteReport:
    """Write ``samples`` as a devkit results JSON at ``path`` (atomically, `fnp.io`).

    Every sample of the evaluation split must be given (an empty one is fine): the devkit
    asserts that the result tokens equal the split's. Boxes beyond ``max_boxes`` per sample
    (lowest scores) are dropped and reported. Raises ValueError naming the sample, row and
    field for bad input (non-finite values, sizes <= 0, unknown class or attribute, shapes).
    """
    if int(max_boxes) < 1:
        raise ValueError(f"max_boxes: expected >= 1, got {max_boxes}")
    results: dict[str, list[dict[str, Any]]] = {}
    report = WriteReport(path=Path(path), num_samples=0, num_boxes=0)
    no_vel = 0
    for i, s in enumerate(samples):
        b, sc, names = _check_sample(s, i)
        if s.token in results:
            raise ValueError(f"samples[{i}]: sample token {s.token!r} appears twice")
        order = np.lexsort((np.arange(len(sc)), -sc))  # descending score, stable
        keep = np.sort(order[: int(max_boxes)])
        if len(sc) > max_boxes:
            report.cut_samples[s.token] = len(sc) - int(max_boxes)
            report.num_cut += len(sc) - int(max_boxes)
        vel = None if s.velocity is None else np.asarray(s.velocity, np.float64).reshape(-1, 2)
        if vel is None:
            no_vel += 1
        trans, size, rot, gvel = lidar_to_global(b[keep, :7], s.lidar2ego, s.ego2global,
                                                 None if vel is None else vel[keep])
        kept_names = [names[j] for j in keep]
        attrs = (attributes_from_velocity(kept_names, None if vel is None else gvel)
                 if s.attributes is None else [str(s.attributes[j]) for j in keep])
        results[s.token] = [
            {
                "sample_token": s.token,
                "translation": trans[r].tolist(),
                "size": size[r].tolist(),
                "rotation": rot[r].tolist(),
                "velocity": gvel[r].tolist(),
                "detection_name": kept_names[r],
                "detection_score": float(sc[j]),
                "attribute_name": attrs[r],
            }
            for r, j in enumerate(keep)
        ]
        report.num_boxes += len(keep)
    report.num_samples = len(results)
    if no_vel:
        report.velocity_given = False
        report.warnings.append(
            f"{no_vel} of {report.num_samples} samples have no predicted velocity: velocities "
            "written as 0, so the devkit's mAVE (and the NDS through it) means nothing"
        )
    if report.num_cut:
        report.warnings.append(
            f"{report.num_cut} boxes over the {max_boxes}-per-sample limit dropped (lowest "
            f"scores) in {len(report.cut_samples)} samples"
        )
    if report.num_boxes == 0:
        report.warnings.append("no boxes at all: the devkit refuses a results file without boxes")
    text = json.dumps({"meta": _meta(meta), "results": results}, separators=(",", ":"))
    report.path = atomic_write_text(path, text)
    for w in report.warnings:
        warnings.warn(f"{report.path}: {w}", UserWarning, stacklevel=2)
    return report


# ---------------------------------------------------------------------------------------------
# read


def _floats(box: Mapping[str, Any], key: str, n: int, where: str, nan_ok: bool = False) -> list[float]:
    v = box.get(key)
    if not isinstance(v, list | tuple) or len(v) != n:
        raise ValueError(f"{where}.{key}: expected {n} numbers, got {v!r}")
    try:
        out = [float(x) for x in v]
    except (TypeError, ValueError):
        raise ValueError(f"{where}.{key}: expected {n} numbers, got {v!r}") from None
    if not nan_ok and not all(math.isfinite(x) for x in out):
        raise ValueError(f"{where}.{key}: expected finite numbers, got {v!r}")
    return out


def read_results(path: StrPath, max_boxes: int | None = MAX_BOXES_PER_SAMPLE) -> NuscenesResults:
    """Read and check a devkit results JSON (the checks ``load_prediction`` and
    ``DetectionBox`` make, as ValueErrors naming the sample, box and field).

    Sizes must be > 0 (the devkit's ``scale_iou`` asserts it when such a box is matched).
    ``max_boxes``: per-sample limit (None: unchecked). Sample order is the file's.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"nuScenes results file not found: {p}")
    try:
        data = load_json_file(p)
    except JSONSyntaxError as e:
        raise ValueError(str(e)) from None
    if not isinstance(data, dict) or "results" not in data or "meta" not in data:
        raise ValueError(f"{p}: expected a JSON object with 'meta' and 'results'")
    res = data["results"]
    if not isinstance(res, dict):
        raise ValueError(f"{p}: 'results' must map sample tokens to lists of boxes")
    samples: dict[str, SampleResults] = {}
    for token, boxes in res.items():
        if not isinstance(boxes, list):
            raise ValueError(f"{p}: results[{token!r}]: expected a list of boxes")
        if max_boxes is not None and len(boxes) > max_boxes:
            raise ValueError(
                f"{p}: results[{token!r}]: {len(boxes)} boxes, the devkit allows at most {max_boxes}"
            )
        t, sz, r, v, sc, nm, at = [], [], [], [], [], [], []
        for j, box in enumerate(boxes):
            where = f"{p}: results[{token!r}][{j}]"
            if not isinstance(box, dict):
                raise ValueError(f"{where}: expected an object")
            if box.get("sample_token") != token:
                raise ValueError(
                    f"{where}.sample_token: {box.get('sample_token')!r} differs from its key"
                )
            t.append(_floats(box, "translation", 3, where))
            size = _floats(box, "size", 3, where)
            if min(size) <= 0:
                raise ValueError(f"{where}.size: (w, l, h) must be > 0 m, got {size}")
            sz.append(size)
            q = _floats(box, "rotation", 4, where)
            if math.fsum(x * x for x in q) < 1e-12:  # any other scale is normalised, as the devkit does
                raise ValueError(f"{where}.rotation: expected a quaternion (w, x, y, z), got zeros")
            r.append(q)
            v.append(_floats(box, "velocity", 2, where, nan_ok=True))
            name = box.get("detection_name")
            if name not in NUSC_CLASS_ATTRIBUTES:
                raise ValueError(f"{where}.detection_name: {name!r} is not one of {NUSC_CLASSES}")
            nm.append(name)
            score = box.get("detection_score", -1.0)
            try:
                score = float(score)
            except (TypeError, ValueError):
                raise ValueError(f"{where}.detection_score: expected a number, got {score!r}") from None
            if math.isnan(score):
                raise ValueError(f"{where}.detection_score: NaN")
            sc.append(score)
            if "attribute_name" not in box:
                raise ValueError(f"{where}: the 'attribute_name' key is required (may be '')")
            a = box["attribute_name"]
            if a != "" and a not in NUSC_ATTRIBUTES:
                raise ValueError(f"{where}.attribute_name: unknown attribute {a!r}")
            at.append(a)
        k = len(boxes)
        samples[token] = SampleResults(
            token=token,
            translation=np.array(t, dtype=np.float64).reshape(k, 3),
            size=np.array(sz, dtype=np.float64).reshape(k, 3),
            rotation=np.array(r, dtype=np.float64).reshape(k, 4),
            velocity=np.array(v, dtype=np.float64).reshape(k, 2),
            scores=np.array(sc, dtype=np.float64).reshape(k),
            names=nm,
            attributes=at,
        )
    meta = data["meta"] if isinstance(data["meta"], dict) else {}
    return NuscenesResults(path=p, meta=meta, samples=samples)


def results_to_lidar(
    sample: SampleResults, lidar2ego: NDArray[Any], ego2global: NDArray[Any]
) -> SampleDetections:
    """A results sample back to fnp's LiDAR frame (`global_to_lidar`) as `SampleDetections`."""
    boxes, vel = global_to_lidar(sample, lidar2ego, ego2global)
    return SampleDetections(
        token=sample.token,
        boxes=boxes,
        scores=sample.scores.copy(),
        names=list(sample.names),
        lidar2ego=np.asarray(lidar2ego, dtype=np.float64),
        ego2global=np.asarray(ego2global, dtype=np.float64),
        velocity=vel,
        attributes=list(sample.attributes),
    )

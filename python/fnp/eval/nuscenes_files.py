"""nuScenes GT and results files to the arrays of `fnp.eval.nuscenes`, as ``DetectionEval``.

GT sources (`load_gt`):

* an info file of mmdetection3d (v1.x or 0.x) or OpenPCDet (``.pkl`` / ``.json``), read by
  `fnp.data.infos.read_nuscenes_infos`: the LIDAR_TOP GT boxes (gravity centre), their
  detection class (others are dropped), velocity and LiDAR / radar point counts, with the
  keyframe's ``lidar2ego`` and ``ego2global``;
* a nuScenes dataroot folder (``<root>/<version>/*.json``), read without the devkit the way
  ``load_gt`` reads it: the samples of the scenes of ``eval_set`` (the devkit's predefined
  splits, embedded in `fnp.data.nuscenes_splits`, else a name in the version folder's
  ``splits.json``: `fnp.data.devkit.split_scene_names`), annotations of the detection
  classes with their global box, the attribute, ``num_lidar_pts + num_radar_pts`` and the
  devkit's ``box_velocity``.

``.pkl`` info files are read by `fnp.data.safe_pickle` (builtin containers and numpy
arrays only: nothing in the file runs); JSON infos are parsed.

Info files carry no attributes, so their GT has none and the NDS falls back to a variant
(`fnp.eval.nuscenes`); a dataroot has them. Info velocities are LIDAR_TOP (vx, vy): they are
rotated back to the global frame as (vx, vy, 0), which matches the devkit's global velocity
up to the vertical component the converters dropped (zero for a level ego vehicle).
Everything is evaluated in the global frame: boxes ``[x, y, z, l, w, h, yaw]`` with yaw
the devkit's ``quaternion_yaw``, ego distance ``|box_xy - ego_xy|`` to the LIDAR_TOP
keyframe's ego pose, velocities global.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.classes import NUSC_CATEGORY_TO_CLASS
from fnp.data.devkit import split_scene_names
from fnp.data.nuscenes_results import (
    NuscenesResults,
    lidar_to_global,
    quaternion_to_matrix,
    read_results,
)
from fnp.data.nuscenes_splits import SCENE_SPLITS
from fnp.eval.frames import DetBoxes, GTBoxes
from fnp.io import JSONSyntaxError, load_json_file

__all__ = [
    "MINI_SPLITS",
    "NuscenesGT",
    "load_gt",
    "load_gt_dataroot",
    "load_gt_info",
    "results_frames",
]

StrPath = str | PathLike[str]
F64 = NDArray[np.float64]

#: The devkit's mini splits (`fnp.data.nuscenes_splits` holds all of its splits).
MINI_SPLITS: dict[str, tuple[str, ...]] = {k: SCENE_SPLITS[k] for k in ("mini_train", "mini_val")}


@dataclass
class NuscenesGT:
    """GT of an evaluation set, per sample token, in the global frame.

    frames: token -> `GTBoxes` (boxes (M, 7) ``[x, y, z, l, w, h, yaw]`` global, ego_dist,
    num_pts, velocity (M, 2) global m/s, attributes or None). ego_translation: token -> (3,)
    global position of the LIDAR_TOP keyframe's ego pose. lidar2ego / ego2global: token ->
    (4, 4) where known. source: what was read.
    """

    frames: dict[str, GTBoxes]
    ego_translation: dict[str, F64]
    lidar2ego: dict[str, F64] = field(default_factory=dict)
    ego2global: dict[str, F64] = field(default_factory=dict)
    source: str = ""

    @property
    def tokens(self) -> list[str]:
        """Sample tokens in GT order."""
        return list(self.frames)

    @property
    def has_attributes(self) -> bool:
        """Whether the GT carries attributes."""
        return any(g.attributes is not None for g in self.frames.values())


def _global_boxes(trans: F64, size_wlh: F64, rot: F64) -> F64:
    R = quaternion_to_matrix(rot) if len(rot) else np.zeros((0, 3, 3))
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return np.column_stack([trans, size_wlh[:, [1, 0, 2]], yaw]).reshape(-1, 7)


def _ego_dist(boxes: F64, ego: F64) -> F64:
    return np.hypot(boxes[:, 0] - ego[0], boxes[:, 1] - ego[1])


def _from_lidar(token: str, boxes: F64, names: Sequence[str], vel: F64, npts: F64,
                l2e: F64, e2g: F64) -> GTBoxes:
    trans, size, rot, gvel = lidar_to_global(boxes, l2e, e2g, vel)
    gb = _global_boxes(trans, size, rot)
    ego = e2g[:3, 3]
    return GTBoxes(list(names), gb, num_pts=npts, ego_dist=_ego_dist(gb, ego), velocity=gvel)


def load_gt_info(path: StrPath) -> NuscenesGT:
    """GT from a nuScenes info file: mmdetection3d v1.x / 0.x or OpenPCDet, parsed by
    `fnp.data.infos.read_nuscenes_infos` (see the module notes)."""
    from fnp.data.infos import read_nuscenes_infos
    from fnp.data.nuscenes import CLASSES as INFO_CLASSES

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"nuScenes info file not found: {p}")
    samples = read_nuscenes_infos(p)
    frames: dict[str, GTBoxes] = {}
    ego: dict[str, F64] = {}
    l2es: dict[str, F64] = {}
    e2gs: dict[str, F64] = {}
    formats = set()
    for s in samples:
        if s.token in frames:
            raise ValueError(f"{p}: sample {s.index}: token {s.token!r} appears twice")
        keep = np.flatnonzero(s.labels >= 0)
        names = [INFO_CLASSES[int(i)] for i in s.labels[keep]]
        # unknown point counts (-1) count as "has points", as nothing says otherwise
        npts = (np.maximum(s.num_lidar_pts[keep], 0) + np.maximum(s.num_radar_pts[keep], 0)
                + ((s.num_lidar_pts[keep] < 0) & (s.num_radar_pts[keep] < 0)))
        l2e = np.asarray(s.lidar2ego, dtype=np.float64)
        e2g = np.asarray(s.ego2global, dtype=np.float64)
        frames[s.token] = _from_lidar(s.token, s.boxes[keep], names, s.velocity[keep],
                                      npts.astype(np.float64), l2e, e2g)
        ego[s.token], l2es[s.token], e2gs[s.token] = e2g[:3, 3].copy(), l2e, e2g
        formats.add(s.info_format)
    return NuscenesGT(frames, ego, l2es, e2gs, source=f"{'/'.join(sorted(formats))} info {p}")


def _pose4(rec: Mapping[str, Any]) -> F64:
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(np.asarray(rec["rotation"], np.float64))
    T[:3, 3] = rec["translation"]
    return T


def _table(root: Path, version: str, name: str) -> list[dict[str, Any]]:
    p = root / version / f"{name}.json"
    if not p.is_file():
        raise FileNotFoundError(f"nuScenes table not found: {p}")
    try:
        t = load_json_file(p)
    except JSONSyntaxError as e:
        raise ValueError(str(e)) from None
    if not isinstance(t, list):
        raise ValueError(f"{p}: expected a JSON list of records")
    return t


def _split_scenes(root: Path, version: str, eval_set: str) -> set[str]:
    # one resolution for every reader: the devkit's predefined splits, then splits.json
    return set(split_scene_names(eval_set, root, version))


def load_gt_dataroot(dataroot: StrPath, version: str = "v1.0-mini",
                     eval_set: str = "mini_val", scenes: Sequence[str] | None = None) -> NuscenesGT:
    """GT of ``eval_set`` from a nuScenes dataroot, as the devkit's ``load_gt`` +
    ``add_center_dist`` compute it (no devkit needed).
    ``scenes``: these scene names instead of a split (what the devkit evaluates for an
    ``eval_set`` that ``splits.json`` lists as those scenes); each must be in ``scene.json``."""
    root = Path(dataroot)
    if not (root / version).is_dir():
        raise FileNotFoundError(f"nuScenes version folder not found: {root / version}")
    tab = {n: _table(root, version, n) for n in
           ("scene", "sample", "sample_data", "ego_pose", "calibrated_sensor", "sensor",
            "sample_annotation", "instance", "category", "attribute")}
    by = {n: {r["token"]: r for r in rows} for n, rows in tab.items()}
    if scenes:
        present = {str(s["name"]) for s in tab["scene"]}
        missing = sorted(set(scenes) - present)
        if missing:
            raise ValueError(f"{root / version / 'scene.json'}: scene(s) {missing} not found; "
                             f"present: {sorted(present)}")
        eval_set = "scenes " + " ".join(scenes)
        wanted = set(scenes)
    else:
        wanted = _split_scenes(root, version, eval_set)
    sensor_of = {c["token"]: by["sensor"][c["sensor_token"]]["channel"]
                 for c in tab["calibrated_sensor"]}
    lidar_sd: dict[str, dict[str, Any]] = {}
    for sd in tab["sample_data"]:
        if sd.get("is_key_frame") and sensor_of.get(sd["calibrated_sensor_token"]) == "LIDAR_TOP":
            lidar_sd[sd["sample_token"]] = sd
    anns: dict[str, list[dict[str, Any]]] = {}
    for a in tab["sample_annotation"]:
        anns.setdefault(a["sample_token"], []).append(a)
    attr_name = {a["token"]: a["name"] for a in tab["attribute"]}
    cat_of_inst = {i["token"]: by["category"][i["category_token"]]["name"]
                   for i in tab["instance"]}
    stamp = {s["token"]: 1e-6 * s["timestamp"] for s in tab["sample"]}
    sa = by["sample_annotation"]

    def velocity(a: dict[str, Any]) -> F64:
        has_prev, has_next = a["prev"] != "", a["next"] != ""
        if not has_prev and not has_next:
            return np.full(2, np.nan)
        first = sa[a["prev"]] if has_prev else a
        last = sa[a["next"]] if has_next else a
        dt = stamp[last["sample_token"]] - stamp[first["sample_token"]]
        if dt > (3.0 if has_prev and has_next else 1.5):
            return np.full(2, np.nan)
        d = np.asarray(last["translation"], np.float64) - np.asarray(first["translation"],
                                                                       np.float64)
        return (d / dt)[:2]

    frames: dict[str, GTBoxes] = {}
    ego: dict[str, F64] = {}
    l2es: dict[str, F64] = {}
    e2gs: dict[str, F64] = {}
    for s in tab["sample"]:
        if by["scene"][s["scene_token"]]["name"] not in wanted:
            continue
        tok = s["token"]
        if tok not in lidar_sd:
            raise ValueError(f"{root / version}: sample {tok!r} has no LIDAR_TOP keyframe")
        sd = lidar_sd[tok]
        pose = by["ego_pose"][sd["ego_pose_token"]]
        cs = by["calibrated_sensor"][sd["calibrated_sensor_token"]]
        rows = []
        for a in anns.get(tok, []):
            name = NUSC_CATEGORY_TO_CLASS.get(cat_of_inst[a["instance_token"]])
            if name is None:
                continue
            at = a["attribute_tokens"]
            if len(at) > 1:
                raise ValueError(f"sample_annotation {a['token']!r}: more than one attribute")
            rows.append((name, a, attr_name[at[0]] if at else ""))
        k = len(rows)
        trans = np.array([r[1]["translation"] for r in rows], np.float64).reshape(k, 3)
        size = np.array([r[1]["size"] for r in rows], np.float64).reshape(k, 3)
        rot = np.array([r[1]["rotation"] for r in rows], np.float64).reshape(k, 4)
        gb = _global_boxes(trans, size, rot)
        e = np.asarray(pose["translation"], np.float64)
        frames[tok] = GTBoxes(
            [r[0] for r in rows], gb,
            num_pts=np.array([r[1]["num_lidar_pts"] + r[1]["num_radar_pts"] for r in rows],
                             np.float64),
            ego_dist=_ego_dist(gb, e),
            velocity=np.array([velocity(r[1]) for r in rows], np.float64).reshape(k, 2),
            attributes=[r[2] for r in rows],
        )
        ego[tok] = e
        l2es[tok], e2gs[tok] = _pose4(cs), _pose4(pose)
    if not frames:
        raise ValueError(f"{root / version}: no sample of eval_set {eval_set!r} "
                         f"(scenes {sorted(wanted)})")
    return NuscenesGT(frames, ego, l2es, e2gs, source=f"dataroot {root} {version} {eval_set}")


def load_gt(path: StrPath, version: str = "v1.0-mini", eval_set: str | None = None,
            scenes: Sequence[str] | None = None) -> NuscenesGT:
    """`load_gt_dataroot` for a folder (``eval_set`` default: mini_val for a mini version,
    else val; or the named ``scenes``), `load_gt_info` for a file."""
    p = Path(path)
    if p.is_dir():
        es = eval_set or ("mini_val" if version.endswith("mini") else "val")
        return load_gt_dataroot(p, version, es, scenes)
    if scenes:
        raise ValueError(f"{p}: --scenes selects scenes of a nuScenes dataroot; an info file is "
                         "evaluated whole")
    return load_gt_info(p)


def results_frames(results: NuscenesResults | StrPath, gt: NuscenesGT,
                   ) -> tuple[list[str], list[GTBoxes], list[DetBoxes]]:
    """(tokens, GT frames, prediction frames) in the results file's sample order, the
    predictions in the global frame with ego distances to the GT's ego poses.

    Raises ValueError when the sample sets differ (the devkit asserts they are equal).
    """
    res = results if isinstance(results, NuscenesResults) else read_results(results)
    have, want = set(res.samples), set(gt.frames)
    if have != want:
        extra, missing = sorted(have - want), sorted(want - have)
        raise ValueError(
            f"{res.path}: its samples differ from the GT's ({len(have)} vs {len(want)}): "
            f"{len(missing)} GT samples without results (e.g. {missing[:3]}), "
            f"{len(extra)} result samples not in the GT (e.g. {extra[:3]})"
        )
    tokens = list(res.samples)
    dets = []
    for t in tokens:
        s = res.samples[t]
        b = _global_boxes(s.translation, s.size, s.rotation)
        dets.append(DetBoxes(s.names, b, s.scores, _ego_dist(b, gt.ego_translation[t]),
                             velocity=s.velocity, attributes=s.attributes))
    return tokens, [gt.frames[t] for t in tokens], dets

"""nuScenes devkit dataroots, read straight from the v1.0 JSON tables (no nuscenes-devkit).

A devkit dataroot is ``<root>/samples/``, ``<root>/sweeps/`` and ``<root>/v1.0-*/`` with one
JSON list per table. `Dataroot` reads each table once, indexes it by token and turns a
keyframe (``sample``) into the `fnp.data.nuscenes.NuScenesFrame` that
`fnp.data.infos.load_info_frame` returns for an mmdetection3d info file, built the way
mmdetection3d's converter builds that info (``tools/dataset_converters/nuscenes_converter.py``
``_fill_trainval_infos`` and ``mmdet3d/datasets/convert_utils.py`` ``get_nuscenes_2d_boxes``,
mmdetection3d v1.x):

* points: ``samples/LIDAR_TOP/*.pcd.bin`` (float32 x 5), LIDAR_TOP frame; with ``sweeps=N``
  the ``N`` previous LIDAR_TOP ``sample_data`` records (the ``prev`` chain, sweeps and earlier
  keyframes alike) moved into the keyframe, `fnp.data.sweeps.stack_sweeps`.
* cameras: the six ``CAM_*`` keyframes, each with its own calibrated_sensor and ego_pose:
  ``lidar2cam = inv(cam2ego) inv(ego2global(t_cam)) ego2global(t_lidar) lidar2ego``; the
  image size from the JPEG header (else the ``sample_data`` width / height, else 1600 x 900).
* GT boxes: every annotation of the sample (none dropped; non-detection categories get
  label -1), moved into LIDAR_TOP: ``[x, y, z, l, w, h, yaw]`` with the box centre (the
  devkit's centre is the gravity centre) and ``(l, w, h)`` from the table's ``(w, l, h)``;
  yaw is pyquaternion's ``yaw_pitch_roll[0]`` of the box rotation in the LiDAR frame, as the
  converter takes it. Velocity: the devkit's ``box_velocity`` (centred difference of the
  neighbouring annotations over the sample timestamps, NaN past 1.5 s / 3 s), rotated into
  LIDAR_TOP.
* 2D boxes: per camera, every annotation of a detection class whose visibility token is one
  of ``'', '1' .. '4'`` (the converter's filter, i.e. all of them): the 8 corners in the
  camera frame, those with depth > 0 projected, the convex hull of those cut by the image
  rectangle (mmdetection3d uses shapely; here a monotone-chain hull and Sutherland-Hodgman
  clipping, `hull_box_in_image`) and the bounding box of the cut; dropped when the cut has
  no area (shapely gives a point or segment, which the converter skips) or the box centre
  is not in front of the camera. One difference: the converter clips against a fixed
  1600 x 900 canvas, this reader against the camera's real image size (1600 x 900 for every
  nuScenes camera). No ``num_lidar_pts`` filter is applied (the converter has none; the
  mmdetection3d dataset and the devkit's evaluation drop GT without points later).

Scenes are chosen by name or by a split name: the devkit's predefined splits (``train``,
``val``, ``test``, ``train_detect``, ``train_track``, ``mini_train``, ``mini_val``; its lists
are embedded in `fnp.data.nuscenes_splits`, no devkit needed), else any name in
``<root>/<version>/splits.json``, in the devkit's order of precedence (`split_scene_names`).

Errors: a missing table is a FileNotFoundError naming the file; a table that is not a JSON
list of records, a record without a field the reader needs, or a field of the wrong shape
is a ValueError naming the file, the record's token and the field; a sweep file that is
absent is a FileNotFoundError naming it (``skip_missing=True`` skips it and counts it in
the returned `fnp.data.sweeps.SweepStack`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fnp.calib import Calib
from fnp.classes import NUSC_CATEGORY_TO_CLASS
from fnp.data.nuscenes import (
    CAMERAS,
    CLASSES,
    DEFAULT_IMAGE_SIZE,
    NuScenesCamera,
    NuScenesCameraBoxes,
    NuScenesFrame,
    NuScenesSample,
    frame_of,
    jpeg_size,
    read_pcd_bin,
)
from fnp.data.nuscenes_splits import SCENE_SPLITS
from fnp.data.sweeps import Sweep, SweepStack, stack_sweeps
from fnp.io import JSONSyntaxError, parse_json

__all__ = [
    "MMDET3D_ATTRIBUTES",
    "OPTIONAL_TABLES",
    "REQUIRED_TABLES",
    "VISIBILITIES",
    "Dataroot",
    "annotation_corners",
    "convex_hull",
    "clip_to_rect",
    "hull_box_in_image",
    "iter_dataroot_frames",
    "points_in_annotations",
    "load_dataroot_frame",
    "read_samples",
    "resolve_version",
    "split_scene_names",
    "yaw_pitch_roll_yaw",
]

StrPath = str | PathLike[str]
F64 = NDArray[np.float64]

#: Tables the reader needs and the fields it reads from each (the devkit's schema names).
REQUIRED_TABLES: dict[str, tuple[str, ...]] = {
    "scene": ("token", "name"),
    "log": ("token",),
    "sample": ("token", "timestamp", "scene_token"),
    "sample_data": ("token", "sample_token", "ego_pose_token", "calibrated_sensor_token",
                    "timestamp", "is_key_frame", "filename", "prev"),
    "calibrated_sensor": ("token", "sensor_token", "translation", "rotation", "camera_intrinsic"),
    "sensor": ("token", "channel"),
    "ego_pose": ("token", "translation", "rotation"),
    "sample_annotation": ("token", "sample_token", "instance_token", "translation", "size",
                          "rotation", "num_lidar_pts", "num_radar_pts", "prev", "next"),
    "instance": ("token", "category_token"),
    "category": ("token", "name"),
}
#: Tables read when present (attribute names for ``attr_label``; visibility is only listed).
OPTIONAL_TABLES: dict[str, tuple[str, ...]] = {
    "attribute": ("token", "name"),
    "visibility": ("token",),
}
#: The visibility tokens mmdetection3d's converter keeps (``get_nuscenes_2d_boxes``).
VISIBILITIES = ("", "1", "2", "3", "4")
#: ``attr_label`` ids of mmdetection3d's ``cam_instances`` (not the devkit's order).
MMDET3D_ATTRIBUTES = (
    "cycle.with_rider", "cycle.without_rider", "pedestrian.moving", "pedestrian.standing",
    "pedestrian.sitting_lying_down", "vehicle.moving", "vehicle.parked", "vehicle.stopped", "None",
)  # fmt: skip

_MAX_VEL_DT = 1.5  # seconds, devkit box_velocity (doubled for a centred difference)


# ---------------------------------------------------------------------------------------------
# geometry


def _quat_matrix(q: ArrayLike) -> F64:
    w, x, y, z = (float(v) for v in np.asarray(q, dtype=np.float64).reshape(4))
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    return np.array([
        [1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
        [s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)],
        [s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)],
    ])  # fmt: skip


def _pose(translation: ArrayLike, rotation: ArrayLike) -> F64:
    T = np.eye(4)
    T[:3, :3] = _quat_matrix(rotation)
    T[:3, 3] = np.asarray(translation, dtype=np.float64)
    return T


def _rigid_inv(T: F64) -> F64:
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def yaw_pitch_roll_yaw(R: ArrayLike) -> NDArray[np.float64]:
    """pyquaternion's ``Quaternion.yaw_pitch_roll[0]`` of rotation matrices (..., 3, 3):
    ``atan2(2 (w z - x y), 1 - 2 (y^2 + z^2)) = atan2(-R[0, 1], R[0, 0])`` (the decomposition
    ``R = Rx(roll) Ry(pitch) Rz(yaw)``). For a rotation about z alone it is the heading of
    the box's +x axis; mmdetection3d takes it for both the LiDAR and the camera yaw."""
    m = np.asarray(R, dtype=np.float64)
    return np.asarray(np.arctan2(-m[..., 0, 1], m[..., 0, 0]), dtype=np.float64)


def annotation_corners(pose: F64, lwh: ArrayLike) -> F64:
    """(8, 3) corners of a box of size ``lwh`` (l along its x, w along y, h along z) under the
    (4, 4) ``pose`` (box frame -> target frame), in the devkit's ``Box.corners`` order."""
    hl, hw, hh = (float(v) / 2 for v in np.asarray(lwh, dtype=np.float64))
    local = np.array([
        [hl, hw, hh], [hl, -hw, hh], [hl, -hw, -hh], [hl, hw, -hh],
        [-hl, hw, hh], [-hl, -hw, hh], [-hl, -hw, -hh], [-hl, hw, -hh],
    ])  # fmt: skip
    return np.asarray(local @ pose[:3, :3].T + pose[:3, 3], dtype=np.float64)


def convex_hull(points: ArrayLike) -> F64:
    """Convex hull of (n, 2) points, counter-clockwise, collinear and repeated points dropped
    (Andrew's monotone chain). Fewer than 3 rows means the hull is a point or a segment."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    pts = sorted({(float(x), float(y)) for x, y in p})
    if len(pts) <= 2:
        return np.array(pts, dtype=np.float64).reshape(-1, 2)

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for q in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    upper: list[tuple[float, float]] = []
    for q in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    return np.array(lower[:-1] + upper[:-1], dtype=np.float64).reshape(-1, 2)


def clip_to_rect(polygon: ArrayLike, x0: float, y0: float, x1: float, y1: float) -> F64:
    """A convex polygon (n, 2) cut by the rectangle ``[x0, x1] x [y0, y1]``
    (Sutherland-Hodgman, one half-plane per side); (0, 2) when nothing is left."""
    poly = [(float(x), float(y)) for x, y in np.asarray(polygon, dtype=np.float64).reshape(-1, 2)]
    # each side: (axis, bound, keep >= bound?)
    for axis, bound, keep_ge in ((0, x0, True), (0, x1, False), (1, y0, True), (1, y1, False)):
        if not poly:
            break

        def inside(q: tuple[float, float], axis: int = axis, bound: float = bound,
                   keep_ge: bool = keep_ge) -> bool:
            return q[axis] >= bound if keep_ge else q[axis] <= bound

        out: list[tuple[float, float]] = []
        for i, cur in enumerate(poly):
            prev = poly[i - 1]
            cin, pin = inside(cur), inside(prev)
            if cin != pin:
                t = (bound - prev[axis]) / (cur[axis] - prev[axis])
                cut = [prev[0] + t * (cur[0] - prev[0]), prev[1] + t * (cur[1] - prev[1])]
                cut[axis] = bound
                out.append((cut[0], cut[1]))
            if cin:
                out.append(cur)
        poly = out
    return np.array(poly, dtype=np.float64).reshape(-1, 2)


def _area(poly: F64) -> float:
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def hull_box_in_image(uv: ArrayLike, width: float, height: float) -> tuple[float, float, float, float] | None:
    """mmdetection3d's ``post_process_coords`` without shapely: the bounding box
    ``(x1, y1, x2, y2)`` of the convex hull of the projected corners ``uv`` (n, 2) cut by
    the image ``[0, width] x [0, height]``; None when the cut has no area (the hull is a
    point or a segment, misses the image, or only touches its border)."""
    hull = convex_hull(uv)
    if len(hull) < 3:
        return None
    cut = clip_to_rect(hull, 0.0, 0.0, float(width), float(height))
    if len(cut) < 3 or _area(cut) <= 0.0:
        return None
    return (float(cut[:, 0].min()), float(cut[:, 1].min()), float(cut[:, 0].max()),
            float(cut[:, 1].max()))


def points_in_annotations(points: ArrayLike, poses: ArrayLike, lwh: ArrayLike) -> NDArray[np.int64]:
    """Points inside each box the way the devkit counts ``num_lidar_pts``
    (``geometry_utils.points_in_box``: the full box rotation, faces inclusive).

    Args:
        points: (N, >= 3) LiDAR points. poses: (M, 4, 4) box -> LiDAR frame
            (`Dataroot.annotation_poses`). lwh: (M, 3) sizes.

    The (M, 7) yaw-only boxes of `NuScenesFrame.boxes` drop the box's pitch and roll in the
    LiDAR frame (LIDAR_TOP is tilted about 2-3 degrees from the gravity-aligned boxes), so
    ``fnp.points_in_boxes`` on them differs from the table's counts for some boxes.
    """
    p = np.asarray(points, dtype=np.float64)[:, :3]
    T = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    half = np.asarray(lwh, dtype=np.float64).reshape(-1, 3) / 2
    out = np.zeros(len(T), dtype=np.int64)
    for j in range(len(T)):
        R, t = T[j, :3, :3], T[j, :3, 3]
        # cheap sphere test first, then the exact box test on the few points left
        r2 = float(half[j] @ half[j])
        near = np.flatnonzero(((p - t) ** 2).sum(axis=1) <= r2)
        loc = (p[near] - t) @ R
        out[j] = int(np.count_nonzero(np.all(np.abs(loc) <= half[j], axis=1)))
    return out


# ---------------------------------------------------------------------------------------------
# tables


def resolve_version(root: StrPath, version: str | None = None) -> str:
    """The version folder to read: ``version`` if given (it must exist), else the single
    ``v1.0-*`` folder under ``root``. Raises FileNotFoundError when there is none (or the
    named one is absent) and ValueError listing them when there are several."""
    r = Path(root)
    if not r.is_dir():
        raise FileNotFoundError(f"nuScenes dataroot not found: {r}")
    present = sorted(p.name for p in r.glob("v1.0-*") if p.is_dir())
    if version is not None:
        if not (r / version).is_dir():
            raise FileNotFoundError(
                f"nuScenes version folder not found: {r / version} (present: {present or 'none'})")
        return version
    if not present:
        raise FileNotFoundError(f"{r}: no v1.0-* version folder (not a nuScenes devkit dataroot?)")
    if len(present) > 1:
        raise ValueError(f"{r}: several version folders {present}; choose one with version=")
    return present[0]


def split_scene_names(split: str, root: StrPath | None = None,
                      version: str | None = None) -> tuple[str, ...]:
    """The scene names of a split, resolved as nuscenes-devkit's ``get_scenes_of_split``
    resolves them: a predefined split (``train``, ``val``, ``test``, ``mini_train``,
    ``mini_val``, ``train_detect``, ``train_track``: the devkit's lists, embedded in
    `fnp.data.nuscenes_splits`, so no devkit is needed) first, else the name in
    ``<root>/<version>/splits.json`` (``{name: [scene, ...]}``; the devkit reads it only for
    names it does not predefine). Raises ValueError naming what was looked in otherwise."""
    if split in SCENE_SPLITS:
        return SCENE_SPLITS[split]
    sp = None
    if root is not None and version is not None:
        sp = Path(root) / version / "splits.json"
        if sp.is_file():
            custom = _read_json(sp)
            if not isinstance(custom, dict):
                raise ValueError(f"{sp}: expected a JSON object {{split: [scene names]}}")
            if split in custom:
                names = custom[split]
                if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
                    raise ValueError(f"{sp}: field {split!r}: expected a list of scene names")
                return tuple(names)
    where = ""
    if sp is not None:
        where = f", nor a name in {sp}" if sp.is_file() else f", and there is no {sp}"
    raise ValueError(
        f"split {split!r}: not one of the devkit's splits {sorted(SCENE_SPLITS)}{where} "
        f"(list its scenes in <dataroot>/<version>/splits.json as {{{split!r}: [...]}}, or pass "
        "the scene names)"
    )


def _read_json(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"nuScenes table not found: {path}") from None
    try:
        return parse_json(text, path)
    except JSONSyntaxError as e:
        raise ValueError(str(e)) from None


def _load_table(path: Path, fields: Sequence[str]) -> dict[str, dict[str, Any]]:
    rows = _read_json(path)
    if not isinstance(rows, list):
        raise ValueError(f"{path}: expected a JSON list of records, got {type(rows).__name__}")
    out: dict[str, dict[str, Any]] = {}
    for i, r in enumerate(rows):
        if not isinstance(r, dict):
            raise ValueError(f"{path}: record {i}: expected a JSON object, got {type(r).__name__}")
        for f in fields:
            if f not in r:
                who = f"record {i} (token {r['token']!r})" if "token" in r else f"record {i}"
                raise ValueError(f"{path}: {who} has no field {f!r}")
        tok = r["token"]
        if not isinstance(tok, str):
            raise ValueError(f"{path}: record {i}: field 'token' must be a string, got {tok!r}")
        out[tok] = r
    return out


class Dataroot:
    """A nuScenes devkit dataroot, its tables read once and indexed by token.

    Args:
        root: the dataroot (holding ``samples/`` and ``v1.0-*/``).
        version: the version folder; default the single ``v1.0-*`` folder there
            (`resolve_version`).

    Attributes:
        root, version: as resolved. tables: ``{table: {token: record}}`` (the optional
        tables are empty when absent).

    Raises FileNotFoundError naming a missing table file, ValueError naming a table file
    and field that is malformed (see the module notes).
    """

    def __init__(self, root: StrPath, version: str | None = None) -> None:
        self.root = Path(root)
        self.version = resolve_version(self.root, version)
        vdir = self.root / self.version
        self.tables: dict[str, dict[str, dict[str, Any]]] = {}
        for name, fields in REQUIRED_TABLES.items():
            self.tables[name] = _load_table(vdir / f"{name}.json", fields)
        for name, fields in OPTIONAL_TABLES.items():
            p = vdir / f"{name}.json"
            self.tables[name] = _load_table(p, fields) if p.is_file() else {}
        t = self.tables
        # channel of each calibrated sensor, keyframe sample_data per sample and channel
        self._channel: dict[str, str] = {}
        for tok, cs in t["calibrated_sensor"].items():
            self._channel[tok] = str(self._ref("calibrated_sensor", cs, "sensor_token", "sensor")["channel"])
        self._keyframes: dict[str, dict[str, dict[str, Any]]] = {}
        for sd in t["sample_data"].values():
            if sd["is_key_frame"]:
                ch = self._channel.get(sd["calibrated_sensor_token"])
                if ch is None:
                    self._ref("sample_data", sd, "calibrated_sensor_token", "calibrated_sensor")
                    continue
                self._keyframes.setdefault(sd["sample_token"], {})[str(ch)] = sd
        self._anns: dict[str, list[dict[str, Any]]] = {tok: [] for tok in t["sample"]}
        for a in t["sample_annotation"].values():
            self._ref("sample_annotation", a, "sample_token", "sample")
            self._anns[a["sample_token"]].append(a)
        self._scene_samples: dict[str, list[str]] = {tok: [] for tok in t["scene"]}
        for s in sorted(t["sample"].values(), key=lambda s: self._int("sample", s, "timestamp")):
            self._ref("sample", s, "scene_token", "scene")
            self._scene_samples[s["scene_token"]].append(s["token"])
        # position of each sample: scene by scene (table order), in time order
        self._index = {tok: i for i, tok in enumerate(
            t for sc in self._scene_samples.values() for t in sc)}
        self._scene_by_name: dict[str, str] = {}
        for tok, sc in t["scene"].items():
            self._scene_by_name[str(sc["name"])] = tok

    # -- field access with errors that name the table file and the field

    def _path(self, table: str) -> Path:
        return self.root / self.version / f"{table}.json"

    def _bad(self, table: str, rec: Mapping[str, Any], fld: str, what: str) -> ValueError:
        return ValueError(f"{self._path(table)}: record {rec.get('token')!r}: field {fld!r}: {what}, "
                          f"got {rec.get(fld)!r}")

    def _file(self, sd: Mapping[str, Any]) -> Path:
        """A sample_data record's file under the dataroot (one whose ``filename``
        leaves it is refused, naming the table, record and path)."""
        from fnp.io import under_root

        try:
            return under_root(self.root, str(sd["filename"]), "filename")
        except ValueError as e:
            raise ValueError(f"{self._path('sample_data')}: record {sd.get('token')!r}: {e}") from None

    def _ref(self, table: str, rec: Mapping[str, Any], fld: str, target: str) -> dict[str, Any]:
        tok = rec.get(fld)
        hit = self.tables[target].get(tok) if isinstance(tok, str) else None
        if hit is None:
            raise self._bad(table, rec, fld, f"expected a token of {self._path(target).name}")
        return hit

    def _vec(self, table: str, rec: Mapping[str, Any], fld: str, n: int) -> F64:
        try:
            v = np.asarray(rec[fld], dtype=np.float64)
        except (TypeError, ValueError):
            raise self._bad(table, rec, fld, f"expected {n} numbers") from None
        if v.shape != (n,) or not np.isfinite(v).all():
            raise self._bad(table, rec, fld, f"expected {n} finite numbers")
        if fld == "rotation" and float(v @ v) < 1e-12:
            raise self._bad(table, rec, fld, "expected a non-zero quaternion (w, x, y, z)")
        return v

    def _int(self, table: str, rec: Mapping[str, Any], fld: str) -> int:
        v = rec.get(fld)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v != int(v):
            raise self._bad(table, rec, fld, "expected an integer")
        return int(v)

    def _pose_of(self, table: str, rec: Mapping[str, Any]) -> F64:
        return _pose(self._vec(table, rec, "translation", 3), self._vec(table, rec, "rotation", 4))

    # -- scenes and samples

    @property
    def scene_names(self) -> list[str]:
        """Scene names in table order."""
        return list(self._scene_by_name)

    def select_scenes(self, scenes: Sequence[str] | str | None = None,
                      split: str | None = None) -> list[str]:
        """Scene names to read, in table order: ``scenes`` (names; each must be present),
        the present scenes of ``split`` (`split_scene_names`; at least one must be present),
        both (their intersection), or all scenes."""
        names = self.scene_names
        if isinstance(scenes, str):
            scenes = [scenes]
        if scenes is not None:
            missing = [s for s in scenes if s not in self._scene_by_name]
            if missing:
                raise ValueError(f"{self._path('scene')}: scene(s) {missing} not found; present: {names}")
            want = set(scenes)
            names = [n for n in names if n in want]
        if split is not None:
            in_split = set(split_scene_names(split, self.root, self.version))
            kept = [n for n in names if n in in_split]
            if not kept:
                raise ValueError(f"split {split!r}: none of its scenes is in {self._path('scene')} "
                                 f"(present: {self.scene_names})")
            names = kept
        return names

    def sample_tokens(self, scenes: Sequence[str] | str | None = None,
                      split: str | None = None) -> list[str]:
        """The keyframe tokens of the selected scenes (`select_scenes`), scene by scene, in
        time order."""
        out: list[str] = []
        for n in self.select_scenes(scenes, split):
            out.extend(self._scene_samples[self._scene_by_name[n]])
        return out

    def _keyframe(self, sample_token: str, channel: str) -> dict[str, Any] | None:
        return self._keyframes.get(sample_token, {}).get(channel)

    def _sample(self, sample_token: str) -> dict[str, Any]:
        s = self.tables["sample"].get(sample_token)
        if s is None:
            raise KeyError(f"{self._path('sample')}: no sample with token {sample_token!r}")
        return s

    def _sensor_pose(self, sd: Mapping[str, Any]) -> tuple[F64, F64]:
        """(sensor2ego, ego2global) of a sample_data record."""
        cs = self._ref("sample_data", sd, "calibrated_sensor_token", "calibrated_sensor")
        ep = self._ref("sample_data", sd, "ego_pose_token", "ego_pose")
        return self._pose_of("calibrated_sensor", cs), self._pose_of("ego_pose", ep)

    def _sweeps(self, lidar_sd: Mapping[str, Any], lidar2global: F64, max_sweeps: int) -> list[Sweep]:
        g2l = _rigid_inv(lidar2global)
        t_key = self._int("sample_data", lidar_sd, "timestamp")
        out: list[Sweep] = []
        sd = lidar_sd
        while len(out) < max_sweeps and sd["prev"] != "":
            sd = self._ref("sample_data", sd, "prev", "sample_data")
            s2e, e2g = self._sensor_pose(sd)
            lag = 1e-6 * (t_key - self._int("sample_data", sd, "timestamp"))
            out.append(Sweep(self._file(sd), g2l @ e2g @ s2e, lag))
        return out

    def _velocity(self, ann: Mapping[str, Any]) -> F64:
        """The devkit's ``box_velocity`` (global, 3)."""
        has_prev, has_next = ann["prev"] != "", ann["next"] != ""
        if not has_prev and not has_next:
            return np.full(3, np.nan)
        first = self._ref("sample_annotation", ann, "prev", "sample_annotation") if has_prev else ann
        last = self._ref("sample_annotation", ann, "next", "sample_annotation") if has_next else ann
        t0 = self._int("sample", self._ref("sample_annotation", first, "sample_token", "sample"), "timestamp")
        t1 = self._int("sample", self._ref("sample_annotation", last, "sample_token", "sample"), "timestamp")
        dt = 1e-6 * (t1 - t0)
        if dt > _MAX_VEL_DT * (2 if has_prev and has_next else 1) or dt <= 0:
            return np.full(3, np.nan)
        d = (self._vec("sample_annotation", last, "translation", 3)
             - self._vec("sample_annotation", first, "translation", 3))
        return np.asarray(d / dt, dtype=np.float64)

    def annotation_poses(self, sample_token: str) -> tuple[F64, F64]:
        """The sample's annotations (rows of ``NuScenesFrame.boxes``) as full poses:
        (M, 4, 4) box -> LIDAR_TOP (pitch and roll kept) and (M, 3) sizes (l, w, h)."""
        self._sample(sample_token)
        lidar_sd = self._keyframe(sample_token, "LIDAR_TOP")
        if lidar_sd is None:
            raise ValueError(f"{self._path('sample_data')}: sample {sample_token!r} has no LIDAR_TOP "
                             "keyframe record")
        l2e, e2g = self._sensor_pose(lidar_sd)
        g2l = _rigid_inv(e2g @ l2e)
        anns = self._anns.get(sample_token, [])
        poses = np.array([g2l @ self._pose_of("sample_annotation", a) for a in anns]).reshape(-1, 4, 4)
        size = np.array([self._vec("sample_annotation", a, "size", 3) for a in anns]).reshape(-1, 3)
        return poses, size[:, [1, 0, 2]]

    def sample(self, sample_token: str, max_sweeps: int = 10) -> NuScenesSample:
        """One keyframe as the info readers describe it (`fnp.data.nuscenes.NuScenesSample`):
        paths, poses, cameras, GT boxes, up to ``max_sweeps`` previous LiDAR sweeps, and
        mmdetection3d v1.x ``cam_instances`` (each entry also carries ``instance``, the index
        of its annotation in ``boxes``). `fnp.data.nuscenes.load_sample` reads it; this
        class's `load_frame` does the same and keeps the exact annotation links."""
        s = self._sample(sample_token)
        lidar_sd = self._keyframe(sample_token, "LIDAR_TOP")
        if lidar_sd is None:
            raise ValueError(f"{self._path('sample_data')}: sample {sample_token!r} has no LIDAR_TOP "
                             "keyframe record")
        lidar2ego, ego2global = self._sensor_pose(lidar_sd)
        lidar2global = ego2global @ lidar2ego
        global2lidar = _rigid_inv(lidar2global)

        # annotations -> LIDAR_TOP
        anns = self._anns.get(sample_token, [])
        m = len(anns)
        boxes = np.zeros((m, 7))
        labels = np.full(m, -1, dtype=np.int64)
        n_lidar = np.zeros(m, dtype=np.int64)
        n_radar = np.zeros(m, dtype=np.int64)
        velocity = np.full((m, 2), np.nan)
        poses_g = np.zeros((m, 4, 4))
        lwh = np.zeros((m, 3))
        vel_g = np.full((m, 3), np.nan)
        names: list[str | None] = []
        for j, a in enumerate(anns):
            inst = self._ref("sample_annotation", a, "instance_token", "instance")
            cat = self._ref("instance", inst, "category_token", "category")
            name = NUSC_CATEGORY_TO_CLASS.get(str(cat["name"]))
            names.append(name)
            labels[j] = CLASSES.index(name) if name is not None else -1
            w, length, h = self._vec("sample_annotation", a, "size", 3)
            if min(w, length, h) <= 0:
                raise self._bad("sample_annotation", a, "size", "expected a positive (w, l, h)")
            lwh[j] = (length, w, h)
            poses_g[j] = self._pose_of("sample_annotation", a)
            T = global2lidar @ poses_g[j]
            boxes[j] = [*T[:3, 3], length, w, h, float(yaw_pitch_roll_yaw(T[:3, :3]))]
            n_lidar[j] = self._int("sample_annotation", a, "num_lidar_pts")
            n_radar[j] = self._int("sample_annotation", a, "num_radar_pts")
            vel_g[j] = self._velocity(a)
            velocity[j] = (global2lidar[:3, :3] @ vel_g[j])[:2]

        attr_names = {tok: str(r["name"]) for tok, r in self.tables["attribute"].items()}
        cameras: list[NuScenesCamera] = []
        cam_instances: dict[str, list[dict[str, Any]]] = {}
        for cam in CAMERAS:
            sd = self._keyframe(sample_token, cam)
            if sd is None:
                continue
            cs = self._ref("sample_data", sd, "calibrated_sensor_token", "calibrated_sensor")
            try:
                K = np.asarray(cs["camera_intrinsic"], dtype=np.float64)
            except (TypeError, ValueError):
                K = np.zeros(0)
            if K.shape != (3, 3) or not np.isfinite(K).all():
                raise self._bad("calibrated_sensor", cs, "camera_intrinsic",
                                f"expected a 3x3 matrix for {cam}")
            cam2ego, cam_e2g = self._sensor_pose(sd)
            global2cam = _rigid_inv(cam_e2g @ cam2ego)
            lidar2cam = global2cam @ lidar2global
            path = self._file(sd)
            cameras.append(NuScenesCamera(cam, K, lidar2cam, path))
            width, height = self._image_size(path, sd)
            entries = []
            for j, a in enumerate(anns):
                if names[j] is None or a.get("visibility_token", "") not in VISIBILITIES:
                    continue
                Tc = global2cam @ poses_g[j]
                corners = annotation_corners(Tc, lwh[j])
                front = corners[corners[:, 2] > 0]
                hom = front @ K.T
                uv = hom[:, :2] / hom[:, 2:3]
                bb = hull_box_in_image(uv, width, height)
                if bb is None:
                    continue
                centre = Tc[:3, 3]
                if centre[2] <= 0:
                    continue
                c2 = K @ centre
                v_cam = global2cam[:3, :3] @ vel_g[j]
                at = a.get("attribute_tokens") or []
                attr = attr_names.get(at[0], "None") if at else "None"
                entries.append({
                    "bbox": list(bb),
                    "bbox_label": int(labels[j]),
                    "bbox_label_3d": int(labels[j]),
                    "bbox_3d_isvalid": bool(n_lidar[j] + n_radar[j] > 0),
                    "bbox_3d": [*centre.tolist(), float(lwh[j, 0]), float(lwh[j, 2]), float(lwh[j, 1]),
                                float(-yaw_pitch_roll_yaw(Tc[:3, :3]))],
                    "velocity": [float(v_cam[0]), float(v_cam[2])],
                    "center_2d": [float(c2[0] / c2[2]), float(c2[1] / c2[2])],
                    "depth": float(centre[2]),
                    "attr_label": MMDET3D_ATTRIBUTES.index(attr) if attr in MMDET3D_ATTRIBUTES else 8,
                    "instance": j,
                })
            cam_instances[cam] = entries
        return NuScenesSample(
            index=self._index[sample_token],
            token=sample_token,
            lidar_path=self._file(lidar_sd),
            timestamp=1e-6 * self._int("sample", s, "timestamp"),
            lidar2ego=lidar2ego,
            ego2global=ego2global,
            cameras=cameras,
            boxes=boxes,
            labels=labels,
            velocity=velocity,
            num_lidar_pts=n_lidar,
            num_radar_pts=n_radar,
            sweeps=self._sweeps(lidar_sd, lidar2global, max_sweeps),
            cam_instances=cam_instances,
            info_format="devkit-dataroot",
        )

    @staticmethod
    def _image_size(path: Path, sd: Mapping[str, Any]) -> tuple[int, int]:
        try:
            return jpeg_size(path)
        except (OSError, ValueError):
            w, h = sd.get("width"), sd.get("height")
            if isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0:
                return w, h
            return DEFAULT_IMAGE_SIZE

    def load_frame_stack(self, sample_token: str, sweeps: int = 0,
                         skip_missing: bool = False) -> tuple[NuScenesFrame, SweepStack | None]:
        """`load_frame` and the `SweepStack` (None for ``sweeps=0``): how many sweeps were
        stacked and which files were missing (with ``skip_missing``)."""
        if sweeps < 0:
            raise ValueError(f"sweeps: expected >= 0, got {sweeps}")
        smp = self.sample(sample_token, max_sweeps=sweeps)
        points = read_pcd_bin(smp.lidar_path)
        stack = None
        if sweeps > 0:
            stack = stack_sweeps(points, smp.lidar_path, smp.sweeps, sweeps, skip_missing)
            points = stack.points
        calibs: list[Calib] = []
        for cam in smp.cameras:
            sd = self._keyframe(sample_token, cam.name) or {}
            w, h = self._image_size(cam.image_path, sd)
            calibs.append(Calib.from_matrices(cam.K, cam.lidar2cam, w, h, cam.name))
        rows = [(c, e) for c, cam in enumerate(smp.cameras) for e in smp.cam_instances.get(cam.name, [])]
        if rows:
            cam_boxes = NuScenesCameraBoxes(
                boxes2d=np.array([e["bbox"] for _, e in rows], dtype=np.float64).reshape(-1, 4),
                labels=np.array([e["bbox_label_3d"] for _, e in rows], dtype=np.int64),
                camera=np.array([c for c, _ in rows], dtype=np.int64),
                center_2d=np.array([e["center_2d"] for _, e in rows], dtype=np.float64).reshape(-1, 2),
                depth=np.array([e["depth"] for _, e in rows], dtype=np.float64),
                boxes_cam=np.array([e["bbox_3d"] for _, e in rows], dtype=np.float64).reshape(-1, 7),
                instance=np.array([e["instance"] for _, e in rows], dtype=np.int64),
            )
        else:
            cam_boxes = NuScenesCameraBoxes.empty()
        return frame_of(smp, points, calibs, cam_boxes), stack

    def load_frame(self, sample_token: str, sweeps: int = 0, skip_missing: bool = False) -> NuScenesFrame:
        """Keyframe ``sample_token`` as a `fnp.data.nuscenes.NuScenesFrame` (see the module
        notes); ``sweeps`` previous LiDAR sweeps stacked (points then ``[x, y, z, intensity,
        time_lag]``). Raises FileNotFoundError naming a missing point-cloud or sweep file
        (``skip_missing`` skips missing sweeps; `load_frame_stack` reports them)."""
        return self.load_frame_stack(sample_token, sweeps, skip_missing)[0]

    def frames(self, scenes: Sequence[str] | str | None = None, split: str | None = None,
               sweeps: int = 0, skip_missing: bool = False) -> Iterator[NuScenesFrame]:
        """The keyframes of the selected scenes (`sample_tokens`), read one at a time."""
        for tok in self.sample_tokens(scenes, split):
            yield self.load_frame(tok, sweeps, skip_missing)


def load_dataroot_frame(root: StrPath, sample_token: str, version: str | None = None,
                        sweeps: int = 0, skip_missing: bool = False) -> NuScenesFrame:
    """One keyframe of a devkit dataroot (reads the tables; for many frames open a
    `Dataroot` once)."""
    return Dataroot(root, version).load_frame(sample_token, sweeps, skip_missing)


def iter_dataroot_frames(root: StrPath, version: str | None = None,
                         scenes: Sequence[str] | str | None = None, split: str | None = None,
                         sweeps: int = 0, skip_missing: bool = False) -> Iterator[NuScenesFrame]:
    """Every keyframe of the selected scenes of a devkit dataroot (tables read once)."""
    yield from Dataroot(root, version).frames(scenes, split, sweeps, skip_missing)


def read_samples(path: StrPath, data_root: StrPath | None = None, version: str | None = None,
                 scenes: Sequence[str] | str | None = None, split: str | None = None,
                 max_sweeps: int = 10) -> list[NuScenesSample]:
    """The keyframes a command's ``--nuscenes PATH`` names, as `fnp.data.nuscenes.NuScenesSample`:
    ``PATH`` a devkit dataroot (a folder: its tables read once, the keyframes of ``scenes`` /
    ``split`` or of every scene, scene by scene in time order, each with up to ``max_sweeps``
    previous LiDAR records), or an info file (`fnp.data.infos.read_nuscenes_infos`, paths under
    ``data_root``). ``version`` / ``scenes`` / ``split`` select from a dataroot only (ValueError
    for an info file); ``data_root`` applies to an info file only."""
    p = Path(path)
    if p.is_dir():
        if data_root is not None and Path(data_root).resolve() != p.resolve():
            raise ValueError(f"--data-root: {p} is a devkit dataroot, which holds its own samples/ "
                             "and sweeps/ (--data-root is for info files)")
        dr = Dataroot(p, version)
        return [dr.sample(t, max_sweeps) for t in dr.sample_tokens(scenes, split)]
    if version is not None or scenes or split is not None:
        raise ValueError(f"{p}: --version / --scenes / --split select scenes of a nuScenes devkit "
                         "dataroot (a folder); this is an info file")
    from fnp.data.infos import read_nuscenes_infos

    return read_nuscenes_infos(p, data_root)

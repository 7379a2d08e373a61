"""A small synthetic nuScenes: `fnp.sim` frames written as a v1.0 dataroot.

`write_dataroot` turns each synthetic frame (`fnp.sim.make_frame`, nuScenes profile) into
one scene of ``samples_per_scene`` keyframes 0.5 s apart, with a moving ego vehicle and
moving objects, and writes what ``nuscenes.NuScenes`` loads and ``DetectionEval`` evaluates:

* ``<root>/<version>/{scene, sample, sample_data, ego_pose, calibrated_sensor, sensor,
  sample_annotation, instance, category, attribute, visibility, log, map}.json`` (the 13 v1.0
  tables), with prev / next links, per-instance annotation chains and one attribute per
  annotation (none for barriers and cones);
* ``<root>/samples/LIDAR_TOP/<name>.pcd.bin`` (float32 x, y, z, intensity, ring) for every
  keyframe, and an empty ``<root>/maps/<name>.png`` (the loader only checks it exists);
* the six ``CAM_*`` keyframes in the tables (intrinsics, extrinsics) and, with ``images``,
  their files: plain grey JPEGs of the cameras' size (the simulator renders no pictures;
  the files are there so that readers that open or size them work);
* optionally an mmdetection3d v1.x info file ``<root>/nuscenes_infos_<eval_set>.pkl`` of the
  same keyframes (what `fnp.data.infos.load_info_frame` and ``fnp eval --nuscenes``
  read).

Frames. The simulator's LiDAR frame is x forward, y left; nuScenes' LIDAR_TOP is x right,
y forward, so points and boxes are rotated by +90 degrees about z and ``lidar2ego`` rotates
back (with the sensor 1.84 m above the ego origin). The ego moves along its heading at
``ego_speed`` m/s, turning at ``yaw_rate`` rad/s. Each vehicle, pedestrian and cycle moves
along its heading with probability ``moving_fraction``, at a speed drawn per class; the
object's LiDAR points move with it (no re-ray-casting), so ``num_lidar_pts`` is the
simulator's count in every keyframe. Attributes follow the motion: moving vehicles
``vehicle.moving``, still ones ``vehicle.parked`` or ``vehicle.stopped``; pedestrians
``pedestrian.moving`` / ``standing`` / ``sitting_lying_down``; cycles ``cycle.with_rider``
when moving, else either.

Scene names: a mini version uses the devkit's mini split names (``mini_val`` first:
scene-0103, scene-0916, then the 8 ``mini_train`` names), so ``eval_set="mini_val"``
selects the first two scenes; beyond 10 scenes, or for another version, pass
``scene_names`` and ``splits`` (written to ``<version>/splits.json``, which the devkit reads
for split names it does not know).

Everything is deterministic in ``seed`` (a ``numpy.random.Generator`` per scene).
"""

from __future__ import annotations

import functools
import io
import json
import math
import pickle
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fnp.classes import NUSC_ATTRIBUTES, NUSC_CATEGORY_TO_CLASS, NUSC_MMDET3D_CLASSES
from fnp.data.nuscenes_results import lidar_to_global, matrix_to_quaternion
from fnp.data.nuscenes_splits import SCENE_SPLITS
from fnp.io import atomic_write_bytes, atomic_write_text

__all__ = [
    "CAMERA_CHANNELS",
    "CATEGORY_OF_CLASS",
    "DatarootSample",
    "SyntheticNuscenes",
    "write_dataroot",
]

StrPath = str | PathLike[str]
F64 = NDArray[np.float64]

CAMERA_CHANNELS = (
    "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT",
)

#: Detection class -> the nuScenes category its annotations get.
CATEGORY_OF_CLASS: dict[str, str] = {
    "car": "vehicle.car",
    "truck": "vehicle.truck",
    "bus": "vehicle.bus.rigid",
    "trailer": "vehicle.trailer",
    "construction_vehicle": "vehicle.construction",
    "pedestrian": "human.pedestrian.adult",
    "motorcycle": "vehicle.motorcycle",
    "bicycle": "vehicle.bicycle",
    "traffic_cone": "movable_object.trafficcone",
    "barrier": "movable_object.barrier",
}

_MINI_NAMES = ("scene-0103", "scene-0916", "scene-0061", "scene-0553", "scene-0655",
               "scene-0757", "scene-0796", "scene-1077", "scene-1094", "scene-1100")
_MAX_SPEED = {"car": 12.0, "truck": 10.0, "bus": 8.0, "trailer": 8.0, "construction_vehicle": 3.0,
              "pedestrian": 1.8, "motorcycle": 10.0, "bicycle": 5.0}
_VEHICLES = ("car", "truck", "bus", "trailer", "construction_vehicle")
_DT_US = 500_000  # 2 Hz keyframes
_LIDAR_T = np.array([0.94, 0.0, 1.84])


@dataclass
class DatarootSample:
    """One written keyframe, in fnp's conventions (what a detector would be scored on).

    boxes: (M, 7) ``[x, y, z, dx, dy, dz, heading]`` LIDAR_TOP (x right, y forward), centre;
    names: M detection classes; velocity: (M, 2) m/s LIDAR_TOP; attributes: M names
    (``""`` for barrier / cone); num_lidar_pts: (M,); instance: M instance tokens;
    lidar2ego / ego2global: (4, 4); timestamp: microseconds; lidar_path: the .pcd.bin file.
    """

    token: str
    scene: str
    timestamp: int
    boxes: F64
    names: list[str]
    velocity: F64
    attributes: list[str]
    num_lidar_pts: NDArray[np.int64]
    instance: list[str]
    lidar2ego: F64
    ego2global: F64
    lidar_path: Path


@dataclass
class SyntheticNuscenes:
    """What `write_dataroot` wrote: the dataroot, version, scene names, the eval set's name
    and scenes, every keyframe (`DatarootSample`, scene by scene) and the info file."""

    root: Path
    version: str
    scenes: list[str]
    eval_set: str
    eval_scenes: list[str]
    samples: list[DatarootSample] = field(default_factory=list)
    info_path: Path | None = None

    def eval_samples(self) -> list[DatarootSample]:
        """The keyframes of the eval set's scenes."""
        keep = set(self.eval_scenes)
        return [s for s in self.samples if s.scene in keep]


@functools.cache
def _grey_jpeg(size: tuple[int, int]) -> bytes:
    """A plain grey JPEG of ``size`` (width, height), encoded once per size."""
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", size, (128, 128, 128)).save(buf, "JPEG", quality=75)
    return buf.getvalue()


def _tok(kind: str, *ids: int) -> str:
    return f"{kind}-" + "-".join(f"{i:04d}" for i in ids)


def _rz(yaw: float) -> F64:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _T(R: F64, t: Sequence[float] | F64) -> F64:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _quat(R: F64) -> list[float]:
    return [float(x) for x in matrix_to_quaternion(R)]


def _motion(rng: np.random.Generator, name: str, moving_fraction: float) -> tuple[float, str]:
    """(speed m/s along the heading, attribute)."""
    if name in ("barrier", "traffic_cone"):
        return 0.0, ""
    moving = bool(rng.random() < moving_fraction)
    speed = float(rng.uniform(0.5, _MAX_SPEED[name])) if moving else 0.0
    if name in _VEHICLES:
        attr = "vehicle.moving" if moving else str(rng.choice(["vehicle.parked", "vehicle.stopped"]))
    elif name == "pedestrian":
        attr = "pedestrian.moving" if moving else str(
            rng.choice(["pedestrian.standing", "pedestrian.sitting_lying_down"]))
    else:
        attr = "cycle.with_rider" if moving else str(
            rng.choice(["cycle.with_rider", "cycle.without_rider"]))
    return speed, attr


def write_dataroot(
    root: StrPath,
    frames: Sequence[Any] | None = None,
    *,
    n_scenes: int = 2,
    samples_per_scene: int = 3,
    seed: int = 0,
    version: str = "v1.0-mini",
    scene_names: Sequence[str] | None = None,
    eval_set: str = "mini_val",
    splits: Mapping[str, Sequence[str]] | None = None,
    ego_speed: tuple[float, float] = (0.0, 10.0),
    yaw_rate: tuple[float, float] = (-0.1, 0.1),
    moving_fraction: float = 0.5,
    write_info: bool = True,
    images: bool = True,
) -> SyntheticNuscenes:
    """Write a synthetic nuScenes dataroot at ``root`` (see the module notes).

    Args:
        frames: `fnp.sim.SimFrame` s of the nuScenes profile, one per scene (default:
            ``make_frames(n_scenes, seed, "nuscenes")``).
        samples_per_scene: keyframes per scene (>= 1), 0.5 s apart.
        seed: seeds the motion (ego, objects, attributes) and the default frames.
        version: the version folder (``v1.0-mini``, ``v1.0-trainval``, ...).
        scene_names: one name per scene (default: the mini split names, see notes).
        eval_set: the split `SyntheticNuscenes.eval_scenes` refers to; with the default
            names, ``mini_val`` is the first two scenes and ``mini_train`` the rest.
        splits: ``{split name: scene names}`` written as ``<version>/splits.json``.
        ego_speed, yaw_rate: uniform ranges (m/s, rad/s) per scene.
        moving_fraction: probability that an object (other than barrier / cone) moves.
        write_info: also write ``nuscenes_infos_<eval_set>.pkl`` (mmdetection3d v1.x) for the
            eval set's keyframes.
        images: write the camera keyframes' JPEG files (grey placeholders).

    Raises ValueError for a frame of another profile, too few names or bad ranges.
    """
    if frames is None:
        from fnp.sim import make_frames

        frames = make_frames(int(n_scenes), seed=seed, profile="nuscenes")
    frames = list(frames)
    if not frames:
        raise ValueError("frames: expected at least one synthetic frame, got none")
    if int(samples_per_scene) < 1:
        raise ValueError(f"samples_per_scene: expected >= 1, got {samples_per_scene}")
    if not 0.0 <= moving_fraction <= 1.0:
        raise ValueError(f"moving_fraction: expected a fraction in [0, 1], got {moving_fraction}")
    for i, f in enumerate(frames):
        if getattr(f, "profile", None) != "nuscenes":
            raise ValueError(f"frames[{i}]: expected a nuScenes-profile SimFrame, "
                             f"got profile {getattr(f, 'profile', None)!r}")
    if scene_names is None:
        if len(frames) > len(_MINI_NAMES):
            raise ValueError(f"{len(frames)} scenes: pass scene_names (and splits) beyond "
                             f"the {len(_MINI_NAMES)} mini names")
        scene_names = list(_MINI_NAMES[: len(frames)])
    names_list = [str(n) for n in scene_names]
    if len(names_list) != len(frames) or len(set(names_list)) != len(names_list):
        raise ValueError(f"scene_names: expected {len(frames)} distinct names, got {names_list}")
    # the devkit's precedence (`fnp.data.devkit.split_scene_names`): its predefined splits,
    # then the names of splits.json
    if eval_set in SCENE_SPLITS:
        eval_scenes = [n for n in names_list if n in SCENE_SPLITS[eval_set]]
    elif splits is not None and eval_set in splits:
        eval_scenes = [n for n in names_list if n in set(splits[eval_set])]
    else:
        raise ValueError(f"eval_set {eval_set!r}: not one of the devkit's splits and not in splits")

    out = Path(root)
    vdir = out / version
    lidar_dir = out / "samples" / "LIDAR_TOP"
    for d in (vdir, lidar_dir, out / "maps"):
        d.mkdir(parents=True, exist_ok=True)

    R_ns = _rz(math.pi / 2)  # simulator LiDAR (x fwd) -> LIDAR_TOP (x right, y fwd)
    lidar2ego = _T(R_ns.T, _LIDAR_T)
    tables: dict[str, list[dict[str, Any]]] = {k: [] for k in (
        "scene", "sample", "sample_data", "ego_pose", "calibrated_sensor", "sensor",
        "sample_annotation", "instance", "category", "attribute", "visibility", "log", "map")}
    cats = sorted(set(NUSC_CATEGORY_TO_CLASS))
    for i, c in enumerate(cats):
        tables["category"].append({"token": _tok("category", i), "name": c,
                                   "description": f"nuScenes category {c}", "index": i})
    cat_token = {c: _tok("category", i) for i, c in enumerate(cats)}
    for i, a in enumerate(NUSC_ATTRIBUTES):
        tables["attribute"].append({"token": _tok("attribute", i), "name": a,
                                    "description": f"nuScenes attribute {a}"})
    attr_token = {a: _tok("attribute", i) for i, a in enumerate(NUSC_ATTRIBUTES)}
    for i, lvl in enumerate(("v0-40", "v40-60", "v60-80", "v80-100")):
        tables["visibility"].append({"token": str(i + 1), "level": lvl,
                                     "description": f"visibility of the annotation {lvl}%"})
    channels = ("LIDAR_TOP", *CAMERA_CHANNELS)
    for i, ch in enumerate(channels):
        tables["sensor"].append({"token": _tok("sensor", i), "channel": ch,
                                 "modality": "lidar" if ch == "LIDAR_TOP" else "camera"})
    cams = frames[0].cameras
    cam_by_name = {c.name: c for c in cams}
    cam2ego: dict[str, F64] = {}
    for i, ch in enumerate(channels):
        if ch == "LIDAR_TOP":
            T, K = lidar2ego, []
        else:
            cal = cam_by_name[ch]
            # camera -> simulator LiDAR -> ego (the ego frame is the simulator's, shifted)
            T = _T(np.eye(3), _LIDAR_T) @ np.linalg.inv(cal.lidar_to_cam)
            cam2ego[ch] = T
            K = np.asarray(cal.K, dtype=np.float64).tolist()
        tables["calibrated_sensor"].append({
            "token": _tok("calibrated_sensor", i), "sensor_token": _tok("sensor", i),
            "translation": T[:3, 3].tolist(), "rotation": _quat(T[:3, :3]),
            "camera_intrinsic": K,
        })
    map_file = "maps/synthetic_map.png"
    atomic_write_bytes(out / map_file, b"")
    tables["map"].append({"token": _tok("map", 0), "log_tokens": [], "category": "semantic_prior",
                          "filename": map_file})

    result = SyntheticNuscenes(root=out, version=version, scenes=names_list, eval_set=eval_set,
                               eval_scenes=eval_scenes)
    n_samples = int(samples_per_scene)
    ann_i = inst_i = samp_i = 0
    for s_i, (fr, scene_name) in enumerate(zip(frames, names_list, strict=True)):
        rng = np.random.default_rng([seed, 7, s_i])
        log = _tok("log", s_i)
        tables["log"].append({"token": log, "logfile": f"synthetic-{s_i}", "vehicle": "fnp-sim",
                              "date_captured": "2026-01-01", "location": "synthetic"})
        tables["map"][0]["log_tokens"].append(log)
        v_ego = float(rng.uniform(*ego_speed))
        w_ego = float(rng.uniform(*yaw_rate))
        yaw0 = float(rng.uniform(-math.pi, math.pi))
        xy0 = rng.uniform(300.0, 1500.0, 2)
        t0 = 1_530_000_000_000_000 + s_i * 3_600_000_000

        boxes_sim = np.asarray(fr.boxes, dtype=np.float64)
        m = len(boxes_sim)
        motion = [_motion(rng, n, moving_fraction) for n in fr.names]
        speed = np.array([sp for sp, _ in motion], dtype=np.float64).reshape(m)
        # object velocity in the simulator / ego frame at t = 0, along the heading
        v_obj0 = np.column_stack([speed * np.cos(boxes_sim[:, 6]),
                                  speed * np.sin(boxes_sim[:, 6])]).reshape(m, 2)
        E0 = None
        insts = []
        for name in fr.names:
            tok = _tok("instance", inst_i)
            inst_i += 1
            insts.append(tok)
            tables["instance"].append({"token": tok, "category_token":
                                       cat_token[CATEGORY_OF_CLASS[name]],
                                       "nbr_annotations": n_samples,
                                       "first_annotation_token": "", "last_annotation_token": ""})
        pts_sim = np.asarray(fr.points, dtype=np.float64)
        labels = np.asarray(fr.point_labels)
        prev_ann = [""] * m
        inst_rows = tables["instance"][-m:] if m else []
        scene_tok = _tok("scene", s_i)
        sample_toks = [_tok("sample", samp_i + k) for k in range(n_samples)]
        for k in range(n_samples):
            t_s = 0.5 * k
            yaw_e = yaw0 + w_ego * t_s
            # ego position: integrate the constant-rate turn exactly
            if abs(w_ego) > 1e-9:
                dx = v_ego / w_ego * (math.sin(yaw_e) - math.sin(yaw0))
                dy = -v_ego / w_ego * (math.cos(yaw_e) - math.cos(yaw0))
            else:
                dx, dy = v_ego * t_s * math.cos(yaw0), v_ego * t_s * math.sin(yaw0)
            E = _T(_rz(yaw_e), [xy0[0] + dx, xy0[1] + dy, 0.0])
            if E0 is None:
                E0 = E
            # world state at t_s: objects moved by their (world-fixed) velocities
            v_world = (np.column_stack([v_obj0, np.zeros(m)]) @ E0[:3, :3].T).reshape(m, 3)
            centres_w = (boxes_sim[:, :3] + _LIDAR_T) @ E0[:3, :3].T + E0[:3, 3] + v_world * t_s
            yaw_w = boxes_sim[:, 6] + math.atan2(E0[1, 0], E0[0, 0])
            # into this keyframe's LIDAR_TOP frame
            L2G = E @ lidar2ego
            G2L = np.linalg.inv(L2G)
            c_l = centres_w @ G2L[:3, :3].T + G2L[:3, 3]
            yaw_l = yaw_w - math.atan2(L2G[1, 0], L2G[0, 0])
            yaw_l = (yaw_l + math.pi) % (2 * math.pi) - math.pi
            boxes_l = np.column_stack([c_l, boxes_sim[:, 3:6], yaw_l]).reshape(m, 7)
            vel_l = (v_world @ G2L[:3, :3].T)[:, :2].reshape(m, 2)
            # points: background fixed in the world, object points move with their object
            pw = (pts_sim[:, :3] + _LIDAR_T) @ E0[:3, :3].T + E0[:3, 3]
            obj = labels >= 0
            pw[obj] += v_world[labels[obj]] * t_s
            pl = pw @ G2L[:3, :3].T + G2L[:3, 3]
            cloud = np.column_stack([pl, pts_sim[:, 3], np.zeros(len(pl))]).astype("<f4")
            stamp = t0 + k * _DT_US
            s_tok = sample_toks[k]
            fname = f"samples/LIDAR_TOP/{scene_name}__LIDAR_TOP__{stamp}.pcd.bin"
            atomic_write_bytes(out / fname, cloud.tobytes())
            pose_tok = _tok("ego_pose", samp_i + k)
            tables["ego_pose"].append({"token": pose_tok, "timestamp": stamp,
                                       "translation": E[:3, 3].tolist(),
                                       "rotation": _quat(E[:3, :3])})
            tables["sample"].append({
                "token": s_tok, "timestamp": stamp, "scene_token": scene_tok,
                "prev": sample_toks[k - 1] if k else "",
                "next": sample_toks[k + 1] if k + 1 < n_samples else "",
            })
            for c_i, ch in enumerate(channels):
                sd_tok = _tok("sample_data", samp_i + k, c_i)
                is_lidar = ch == "LIDAR_TOP"
                if images and not is_lidar:
                    size = (int(cam_by_name[ch].width), int(cam_by_name[ch].height))
                    img = out / "samples" / ch / f"{scene_name}__{ch}__{stamp}.jpg"
                    img.parent.mkdir(parents=True, exist_ok=True)
                    atomic_write_bytes(img, _grey_jpeg(size))
                tables["sample_data"].append({
                    "token": sd_tok, "sample_token": s_tok, "ego_pose_token": pose_tok,
                    "calibrated_sensor_token": _tok("calibrated_sensor", c_i),
                    "timestamp": stamp, "fileformat": "pcd" if is_lidar else "jpg",
                    "is_key_frame": True,
                    "height": 0 if is_lidar else int(cam_by_name[ch].height),
                    "width": 0 if is_lidar else int(cam_by_name[ch].width),
                    "filename": fname if is_lidar else
                    f"samples/{ch}/{scene_name}__{ch}__{stamp}.jpg",
                    "prev": _tok("sample_data", samp_i + k - 1, c_i) if k else "",
                    "next": _tok("sample_data", samp_i + k + 1, c_i) if k + 1 < n_samples else "",
                })
            trans_g, size_g, rot_g, _ = lidar_to_global(boxes_l, lidar2ego, E)
            for j in range(m):
                a_tok = _tok("sample_annotation", ann_i)
                ann_i += 1
                attr = motion[j][1]
                tables["sample_annotation"].append({
                    "token": a_tok, "sample_token": s_tok, "instance_token": insts[j],
                    "visibility_token": "4", "attribute_tokens": [attr_token[attr]] if attr else [],
                    "translation": trans_g[j].tolist(), "size": size_g[j].tolist(),
                    "rotation": rot_g[j].tolist(), "prev": prev_ann[j], "next": "",
                    "num_lidar_pts": int(fr.num_points[j]), "num_radar_pts": 0,
                })
                if not prev_ann[j]:
                    inst_rows[j]["first_annotation_token"] = a_tok
                inst_rows[j]["last_annotation_token"] = a_tok
                prev_ann[j] = a_tok
            result.samples.append(DatarootSample(
                token=s_tok, scene=scene_name, timestamp=stamp, boxes=boxes_l,
                names=list(fr.names), velocity=vel_l, attributes=[a for _, a in motion],
                num_lidar_pts=np.asarray(fr.num_points, dtype=np.int64).copy(),
                instance=list(insts), lidar2ego=lidar2ego.copy(), ego2global=E,
                lidar_path=out / fname,
            ))
        samp_i += n_samples
        tables["scene"].append({
            "token": scene_tok, "name": scene_name, "description": f"fnp.sim frame {fr.seed}",
            "log_token": log, "nbr_samples": n_samples,
            "first_sample_token": sample_toks[0], "last_sample_token": sample_toks[-1],
        })
    # next links of the annotation chains
    by_tok = {r["token"]: r for r in tables["sample_annotation"]}
    for r in tables["sample_annotation"]:
        if r["prev"]:
            by_tok[r["prev"]]["next"] = r["token"]
    for name, rows in tables.items():
        atomic_write_text(vdir / f"{name}.json", json.dumps(rows, indent=0))
    if splits is not None:
        atomic_write_text(vdir / "splits.json",
                          json.dumps({k: list(v) for k, v in splits.items()}, indent=1))
    if write_info:
        result.info_path = _write_info(out, result, cam2ego, cams, R_ns, version)
    return result


def _write_info(out: Path, ds: SyntheticNuscenes, cam2ego: Mapping[str, F64], cams: Sequence[Any],
                R_ns: F64, version: str) -> Path:
    """mmdetection3d v1.x info of the eval set's keyframes (instances, lidar, cameras)."""
    label = {n: i for i, n in enumerate(NUSC_MMDET3D_CLASSES)}
    data_list = []
    R4 = _T(R_ns, [0.0, 0.0, 0.0])
    for i, s in enumerate(ds.eval_samples()):
        images = {}
        for cal in cams:
            lidar2cam = np.asarray(cal.lidar_to_cam, dtype=np.float64) @ np.linalg.inv(R4)
            images[cal.name] = {
                "img_path": f"{s.scene}__{cal.name}__{s.timestamp}.jpg",
                "cam2img": np.asarray(cal.K, dtype=np.float64).tolist(),
                "lidar2cam": lidar2cam.tolist(),
                "cam2ego": np.asarray(cam2ego[cal.name]).tolist(),
                "timestamp": s.timestamp * 1e-6,
            }
        data_list.append({
            "sample_idx": i,
            "token": s.token,
            "timestamp": s.timestamp * 1e-6,
            "ego2global": s.ego2global.tolist(),
            "lidar_points": {"num_pts_feats": 5, "lidar_path": s.lidar_path.name,
                             "lidar2ego": s.lidar2ego.tolist()},
            "lidar_sweeps": [],
            "images": images,
            "instances": [
                {"bbox_3d": s.boxes[j].tolist(), "bbox_label": label[n], "bbox_label_3d": label[n],
                 "velocity": s.velocity[j].tolist(), "num_lidar_pts": int(s.num_lidar_pts[j]),
                 "num_radar_pts": 0, "bbox_3d_isvalid": bool(s.num_lidar_pts[j] > 0)}
                for j, n in enumerate(s.names)
            ],
            "cam_instances": {},
        })
    info = {"metainfo": {"categories": label, "dataset": "nuscenes", "version": version,
                         "info_version": "1.1"}, "data_list": data_list}
    path = out / f"nuscenes_infos_{ds.eval_set}.pkl"
    atomic_write_bytes(path, pickle.dumps(info, protocol=4))
    return path

"""Info files of OpenPCDet and mmdetection3d: read once, recognise the format, parse.

Training frameworks describe a dataset split by an "info" file: a pickle (or
fnp's plain-JSON export of one) with one entry per frame holding its sensor
paths, calibration and GT objects. Six layouts are in use; `info_format` tells
them apart from their structure and the readers turn each into fnp records:

=======================  ==============================================  =====================
format                   structure                                        reader
=======================  ==============================================  =====================
``mmdet3d-v1-kitti``     ``dict(metainfo, data_list)``, ``images.CAM2``   `read_kitti_infos`
``mmdet3d-v1-nuscenes``  ``dict(metainfo, data_list)``, ``images.CAM_*``  `read_nuscenes_infos`
``mmdet3d-v0-kitti``     ``list``, ``point_cloud.velodyne_path``          `read_kitti_infos`
``mmdet3d-v0-nuscenes``  ``dict(infos, metadata)``                        `read_nuscenes_infos`
``openpcdet-kitti``      ``list``, ``point_cloud.lidar_idx``              `read_kitti_infos`
``openpcdet-nuscenes``   ``list``, ``lidar_path`` + ``ref_from_car``      `read_nuscenes_infos`
=======================  ==============================================  =====================

The file is read exactly once per call (a 28k-sample nuScenes train info is
~1 GB of pickle); parse it once and keep the records.

**Security**: ``.pkl`` info files are pickles, the format both frameworks
define; fnp unpickles them with `fnp.data.safe_pickle.load`, which admits only
builtin containers and numpy arrays, dtypes and scalars and refuses every other
global, so an info file runs no code. JSON infos run nothing either.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from os import PathLike
from pathlib import Path
from typing import Any

from fnp.data import mmdet3d, openpcdet, safe_pickle
from fnp.data.kitti import KittiInfo
from fnp.data.nuscenes import NuScenesFrame, NuScenesSample, load_sample
from fnp.io import load_json_file

__all__ = [
    "FORMATS",
    "info_format",
    "load_info_file",
    "load_info_frame",
    "read_kitti_infos",
    "read_nuscenes_infos",
]

StrPath = str | PathLike[str]

FORMATS = (
    "mmdet3d-v1-kitti",
    "mmdet3d-v1-nuscenes",
    "mmdet3d-v0-kitti",
    "mmdet3d-v0-nuscenes",
    "openpcdet-kitti",
    "openpcdet-nuscenes",
)


def load_info_file(path: StrPath) -> Any:
    """Parse (JSON) or unpickle (``.pkl``, restricted) an info file, once.

    A file is JSON when its suffix is ``.json`` in any case or its content starts
    with ``{`` or ``[``; it is unpickled only when its suffix is ``.pkl`` (any case)
    and its content starts with a pickle header of protocol 2-5, and then through
    `fnp.data.safe_pickle.load`, which admits only the builtin containers and numpy
    arrays, dtypes and scalars an info file holds (nothing in the file runs).
    Anything else is refused. Raises FileNotFoundError naming a missing file and
    ValueError naming the file otherwise (and the global, for a refused one).
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"info file not found: {p}")
    suffix = p.suffix.lower()
    with p.open("rb") as f:
        head = f.read(64)
    first = head.lstrip(b"\xef\xbb\xbf \t\r\n")[:1]
    if suffix == ".json" or first in (b"{", b"["):
        return load_json_file(p, "an info .json must be JSON")
    if suffix == ".pkl":
        return safe_pickle.load(p)
    raise ValueError(
        f"{p}: not an info file fnp reads (expected a .pkl pickle or JSON, by suffix "
        f"{p.suffix or '(none)'!r} and content)"
    )


def _first(entries: Sequence[Any]) -> dict[str, Any]:
    e = entries[0] if len(entries) else {}
    return e if isinstance(e, dict) else {}


def info_format(info: Any, path: StrPath = "<info>") -> str:
    """Which of `FORMATS` an unpickled info object is. Raises ValueError naming the
    file and what was found when it is none of them (or an empty list)."""
    if isinstance(info, dict) and "data_list" in info:
        if not isinstance(info["data_list"], list):
            raise ValueError(
                f"{path}: expected an info dict with a 'data_list' list, "
                f"got a {type(info['data_list']).__name__}"
            )
        meta = info.get("metainfo") or {}
        ds = str(meta.get("dataset") or meta.get("DATASET") or "").lower()
        if not ds:
            images = _first(info["data_list"]).get("images", {})
            ds = "kitti" if "CAM2" in images else "nuscenes" if "CAM_FRONT" in images else ""
        if ds in ("kitti", "nuscenes"):
            return f"mmdet3d-v1-{ds}"
        raise ValueError(
            f"{path}: an mmdetection3d v1.x info of dataset {ds or 'unknown'!r}; fnp reads KITTI "
            "and nuScenes infos"
        )
    if isinstance(info, dict) and "infos" in info:
        if not isinstance(info["infos"], list):
            raise ValueError(f"{path}: expected 'infos' to be a list, got a {type(info['infos']).__name__}")
        return "mmdet3d-v0-nuscenes"
    if isinstance(info, list) and info:
        e = _first(info)
        pc = e.get("point_cloud")
        if isinstance(pc, dict) and "lidar_idx" in pc:
            return "openpcdet-kitti"
        if isinstance(pc, dict) and "velodyne_path" in pc:
            return "mmdet3d-v0-kitti"
        if "lidar_path" in e and "ref_from_car" in e:
            return "openpcdet-nuscenes"
        raise ValueError(f"{path}: a list of info entries with keys {sorted(e)[:12]}: not a known format")
    what = f"a {type(info).__name__}" + (f" with keys {sorted(info)[:12]}" if isinstance(info, dict) else "")
    raise ValueError(
        f"{path}: expected an OpenPCDet or mmdetection3d info file (a list of entries, "
        f"dict(metainfo, data_list) or dict(infos, metadata)), got {what}"
        + (" (empty)" if isinstance(info, list) else "")
    )


@contextlib.contextmanager
def malformed_entries(path: StrPath, where: str = "") -> Iterator[None]:
    """Turn what a malformed entry makes the readers raise (a missing key, a wrong
    type, a ragged or overflowing array) into a ValueError naming the file (and
    ``where``, e.g. ``"sample 3"``)."""
    head = f"{path}: {where}: " if where else f"{path}: "
    try:
        yield
    except (KeyError, TypeError, AttributeError, IndexError, OverflowError) as e:
        what = f"missing key {e}" if isinstance(e, KeyError) else f"{type(e).__name__}: {e}"
        raise ValueError(f"{head}malformed info entry ({what})") from e
    except ValueError as e:
        if str(path) in str(e):
            raise
        raise ValueError(f"{head}{e}") from e


def read_kitti_infos(path: StrPath, info: Any = None) -> list[KittiInfo]:
    """Every frame of a KITTI info file (OpenPCDet, mmdetection3d v1.x or 0.x) as
    `fnp.data.kitti.KittiInfo` records, GT boxes converted to fnp's LiDAR layout.

    ``info``: the already unpickled object (skips reading ``path`` again).
    Raises ValueError naming the file when it is a nuScenes info or malformed.
    """
    p = Path(path)
    obj = load_info_file(p) if info is None else info
    with malformed_entries(p):
        fmt = info_format(obj, p)
        if fmt == "openpcdet-kitti":
            return openpcdet.kitti_infos(obj, p)
        if fmt == "mmdet3d-v1-kitti":
            return mmdet3d.kitti_infos_v1(obj, p)
        if fmt == "mmdet3d-v0-kitti":
            return mmdet3d.kitti_infos_v0(obj, p)
    raise ValueError(f"{p}: a {fmt} info file, expected a KITTI one")


def read_nuscenes_infos(
    path: StrPath,
    data_root: StrPath | None = None,
    info: Any = None,
    legacy_boxes: bool | None = None,
) -> list[NuScenesSample]:
    """Every sample of a nuScenes info file (mmdetection3d v1.x / 0.x, OpenPCDet) as
    `fnp.data.nuscenes.NuScenesSample` records.

    Args:
        path: the info file (.pkl, or .json).
        data_root: the nuScenes root holding ``samples/`` and ``sweeps/`` (default:
            the info file's folder).
        info: the already unpickled object (skips reading ``path`` again).
        legacy_boxes: mmdetection3d 0.x only: True for infos of mmdetection3d <= 0.18
            (boxes ``[x, y, z, w, l, h, -yaw - pi/2]``), False for >= 1.0.0rc0; None
            infers it (the old converter wrote no ``num_features`` key).

    Raises ValueError naming the file when it is a KITTI info or malformed.
    """
    p = Path(path)
    root = Path(data_root) if data_root is not None else p.parent
    obj = load_info_file(p) if info is None else info
    with malformed_entries(p):
        fmt = info_format(obj, p)
        if fmt == "mmdet3d-v1-nuscenes":
            return mmdet3d.nuscenes_infos_v1(obj, p, root)
        if fmt == "mmdet3d-v0-nuscenes":
            return mmdet3d.nuscenes_infos_v0(obj, p, root, legacy_boxes)
        if fmt == "openpcdet-nuscenes":
            return openpcdet.nuscenes_infos(obj, p, root)
    raise ValueError(
        f"{p}: a {fmt} info file, expected a nuScenes one"
        + (" (for KITTI run fnp seek KITTI_DIR)" if fmt.endswith("kitti") else "")
    )


def load_info_frame(
    info_path: StrPath, index: int = 0, data_root: StrPath | None = None, sweeps: int = 0
) -> NuScenesFrame:
    """Load keyframe ``index`` of a nuScenes info file (any format of
    `fnp.data.infos.read_nuscenes_infos`: mmdetection3d v1.x / 0.x, OpenPCDet).

    Paths are resolved under ``data_root`` (default: the info file's folder), see
    `resolve_data_path`. This reads (unpickles) the whole info file: for many
    samples read it once with `fnp.data.infos.read_nuscenes_infos` and call
    `load_sample` per sample. ``.pkl`` infos are read by the restricted
    unpickler of `fnp.data.safe_pickle` (nothing in them runs).
    """
    ip = Path(info_path)
    samples = read_nuscenes_infos(ip, data_root)
    if not 0 <= index < len(samples):
        raise IndexError(f"{ip}: index {index} out of range for {len(samples)} samples")
    return load_sample(samples[index], sweeps=sweeps)[0]

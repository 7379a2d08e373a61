"""fnp.data.nuscenes on a synthetic mmdetection3d v1.x info file."""

from __future__ import annotations

import importlib.util
import json
import pickle
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import fnp
from fnp.data import infos
from fnp.data import nuscenes as nu

K = [[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]]
# LIDAR_TOP (x right, y forward, z up) -> a camera looking along lidar +y (nuScenes CAM_FRONT)
FRONT = [[1.0, 0, 0, 0], [0, 0, -1.0, -0.3], [0, 1.0, 0, -0.4], [0, 0, 0, 1.0]]


def _jpeg(path: Path, width: int, height: int) -> None:
    """SOI, an APP0 segment, a baseline SOF0 segment, EOI."""
    app0 = b"\xff\xe0" + struct.pack(">H", 16) + b"JFIF\x00" + b"\x00" * 9
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, height, width, 1) + b"\x01\x11\x00"
    path.write_bytes(b"\xff\xd8" + app0 + sof + b"\xff\xd9")


def _info(tmp_path: Path) -> dict[str, Any]:
    cams = {}
    for c in nu.CAMERAS:
        cams[c] = {
            "cam2img": K,
            "lidar2cam": FRONT,
            "img_path": f"x__{c}__1.jpg",
            "timestamp": 1.0,
        }
        (tmp_path / "samples" / c).mkdir(parents=True)
    _jpeg(tmp_path / "samples" / "CAM_FRONT" / "x__CAM_FRONT__1.jpg", 1280, 720)
    (tmp_path / "samples" / "LIDAR_TOP").mkdir(parents=True)
    pts = np.array([[0.0, 10.0, 0.0, 5.0, 1.0], [3.0, 20.0, 0.5, 1.0, 7.0]], np.float32)
    pts.tofile(tmp_path / "samples" / "LIDAR_TOP" / "x__LIDAR_TOP__1.pcd.bin")
    boxes = [[0.0, 10.0, 0.0, 4.0, 2.0, 1.5, 0.3], [3.0, 20.0, 0.5, 0.7, 0.6, 1.8, -1.0]]
    T = np.array(FRONT)
    cam_inst = []
    for b, lab in zip(boxes, [0, 7], strict=True):
        c = T[:3, :3] @ b[:3] + T[:3, 3]
        uvw = np.array(K) @ c
        cam_inst.append(
            {
                "bbox": [100.0, 100.0, 200.0, 200.0],
                "bbox_3d": [*c, b[3], b[5], b[4], -b[6]],
                "bbox_label_3d": lab,
                "center_2d": list(uvw[:2] / uvw[2]),
                "depth": float(c[2]),
            }
        )
    return {
        "metainfo": {"categories": {n: i for i, n in enumerate(nu.CLASSES)}},
        "data_list": [
            {
                "token": "tok",
                "ego2global": np.eye(4).tolist(),
                "lidar_points": {
                    "lidar_path": "x__LIDAR_TOP__1.pcd.bin",
                    "lidar2ego": np.eye(4).tolist(),
                },
                "images": cams,
                "instances": [
                    {
                        "bbox_3d": boxes[0],
                        "bbox_label_3d": 0,
                        "num_lidar_pts": 1,
                        "velocity": [1, 2],
                    },
                    {"bbox_3d": boxes[1], "bbox_label_3d": 7, "num_lidar_pts": 1},
                    {"bbox_3d": [50, 0, 0, 1, 1, 1, 0], "bbox_label_3d": -1, "num_lidar_pts": 0},
                ],
                "cam_instances": {"CAM_FRONT": cam_inst[::-1]},
            }
        ],
    }


@pytest.mark.parametrize("fmt", ["pkl", "json"])
def test_load_info_frame(tmp_path: Path, fmt: str) -> None:
    info = _info(tmp_path)
    p = tmp_path / f"info.{fmt}"
    if fmt == "json":
        p.write_text(json.dumps(info))
    else:
        p.write_bytes(pickle.dumps(info))
    f = infos.load_info_frame(p)
    assert f.token == "tok"
    assert f.points.shape == (2, 5) and f.points.dtype == np.float32
    assert [c.name for c in f.cameras] == list(nu.CAMERAS)
    # size from the JPEG header where there is one, else 1600x900
    assert (f.cameras[0].width, f.cameras[0].height) == (1280, 720)
    assert (f.cameras[1].width, f.cameras[1].height) == (1600, 900)
    assert f.boxes.shape == (3, 7)
    np.testing.assert_array_equal(f.labels, [0, 7, -1])
    np.testing.assert_array_equal(f.valid, [True, True, False])
    assert f.names == ["car", "pedestrian", "ignore"]
    np.testing.assert_allclose(f.velocity[0], [1, 2])
    assert np.isnan(f.velocity[1]).all()
    cb = f.cam_boxes
    assert len(cb) == 2 and cb.boxes2d.shape == (2, 4)
    np.testing.assert_array_equal(cb.camera, [0, 0])
    np.testing.assert_array_equal(cb.instance, [1, 0])  # cam_instances were listed reversed
    uvd = fnp.project_points(f.boxes[cb.instance, :3], f.cameras[0])
    np.testing.assert_allclose(uvd[:, :2], cb.center_2d, atol=1e-3)
    np.testing.assert_allclose(uvd[:, 2], cb.depth, atol=1e-4)


def test_match_rejects_wrong_label_or_far_centre(tmp_path: Path) -> None:
    info = _info(tmp_path)
    ci = info["data_list"][0]["cam_instances"]["CAM_FRONT"]
    ci[0]["bbox_label_3d"] = 0  # pedestrian box now claims to be a car
    ci[1]["bbox_3d"][0] += 0.5  # car centre 0.5 m off
    p = tmp_path / "info.json"
    p.write_text(json.dumps(info))
    np.testing.assert_array_equal(infos.load_info_frame(p).cam_boxes.instance, [-1, -1])


def test_missing_files(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope.pkl"):
        infos.load_info_frame(tmp_path / "nope.pkl")
    info = _info(tmp_path)
    (tmp_path / "samples" / "LIDAR_TOP" / "x__LIDAR_TOP__1.pcd.bin").unlink()
    p = tmp_path / "info.json"
    p.write_text(json.dumps(info))
    with pytest.raises(FileNotFoundError, match=r"LIDAR_TOP.x__LIDAR_TOP__1\.pcd\.bin"):
        infos.load_info_frame(p)
    p.write_text(json.dumps({"frames": []}))
    with pytest.raises(ValueError, match="expected an OpenPCDet or mmdetection3d info"):
        infos.load_info_frame(p)
    p.write_text(json.dumps({"infos": [], "metadata": {"version": "v1.0-mini"}}))
    with pytest.raises(IndexError, match="out of range for 0 samples"):
        infos.load_info_frame(p)


def test_jpeg_size(tmp_path: Path) -> None:
    p = tmp_path / "a.jpg"
    _jpeg(p, 1600, 900)
    assert nu.jpeg_size(p) == (1600, 900)
    (tmp_path / "b.jpg").write_bytes(b"\x89PNG")
    with pytest.raises(ValueError, match="not a JPEG"):
        nu.jpeg_size(tmp_path / "b.jpg")


def test_pose_matches_rotation_about_z() -> None:
    t = 0.7
    q = [np.cos(t / 2), 0.0, 0.0, np.sin(t / 2)]  # (w, x, y, z)
    T = nu.pose_matrix([1, 2, 3], q)
    np.testing.assert_allclose(
        T[:3, :3], [[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]], atol=1e-12
    )
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])


@pytest.mark.skipif(
    importlib.util.find_spec("nuscenes") is not None, reason="nuscenes-devkit is installed"
)
def test_devkit_loader_names_the_package() -> None:
    with pytest.raises(ImportError, match="nuscenes-devkit"):
        nu.load_devkit_frame(object(), "token")
    with pytest.raises(ImportError, match="nuscenes-devkit"):
        nu.load_devkit_frame("/data/nuscenes", "token")

"""fnp.data.kitti on synthetic files: parsing edge cases, conversion, writer, frame loading."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from fnp.data import kitti

# KITTI's 2011_09_26 calibration (frame 000001), rounded as in the file
CALIB_TEXT = """\
P0: 7.215377e+02 0 6.095593e+02 0 0 7.215377e+02 1.728540e+02 0 0 0 1 0
P1: 7.215377e+02 0 6.095593e+02 -3.875744e+02 0 7.215377e+02 1.728540e+02 0 0 0 1 0
P2: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03
P3: 7.215377e+02 0 6.095593e+02 -3.395242e+02 0 7.215377e+02 1.728540e+02 2.199936e+00 0 0 1 2.729905e-03
R0_rect: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
Tr_velo_to_cam: 7.533745e-03 -9.999714e-01 -6.166020e-04 -4.069766e-03 1.480249e-02 7.280733e-04 -9.998902e-01 -7.631618e-02 9.998621e-01 7.523790e-03 1.480755e-02 -2.717806e-01
Tr_imu_to_velo: 9.999976e-01 7.553071e-04 -2.035826e-03 -8.086759e-01 -7.854027e-04 9.998898e-01 -1.482298e-02 3.195559e-01 2.024406e-03 1.482454e-02 9.998881e-01 -7.997231e-01
"""  # noqa: E501

LABEL_TEXT = """\
Truck 0.00 0 -1.57 599.41 156.40 629.75 189.25 2.85 2.63 12.34 0.47 1.49 69.44 -1.56
Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57
Cyclist 0.00 3 -1.65 676.60 163.95 688.98 193.93 1.86 0.60 2.02 4.59 1.32 45.84 -1.55
DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10

DontCare -1 -1 -10 511.35 174.96 527.81 187.45 -1 -1 -1 -1000 -1000 -1000 -10
"""

# docs/conventions.md 1.5 test vector: the cyclist above as an OpenPCDet box
CYCLIST_BOX = [46.1253, -4.5721, -0.0315, 2.02, 0.60, 1.86, -0.0208]


def _png(path: Path, width: int, height: int) -> Path:
    """A minimal valid PNG header (signature + IHDR chunk)."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk + b"\x00" * 16)
    return path


@pytest.fixture
def calib_path(tmp_path: Path) -> Path:
    p = tmp_path / "calib.txt"
    p.write_text(CALIB_TEXT)
    return p


@pytest.fixture
def frame_root(tmp_path: Path) -> Path:
    """A one-frame KITTI tree with a velodyne_in_image cloud only."""
    split = tmp_path / "kitti" / "training"
    for d in ("calib", "image_2", "label_2", "velodyne_in_image"):
        (split / d).mkdir(parents=True)
    (split / "calib" / "000007.txt").write_text(CALIB_TEXT)
    (split / "label_2" / "000007.txt").write_text(LABEL_TEXT)
    _png(split / "image_2" / "000007.png", 1242, 375)
    pts = np.array([[46.1, -4.57, 0.0, 0.5], [10, 0, 0, 0.1]], dtype=np.float32)
    pts.tofile(split / "velodyne_in_image" / "000007.bin")
    return tmp_path / "kitti"


def test_labels_dontcare_rows_are_kept(calib_path: Path, tmp_path: Path) -> None:
    lp = tmp_path / "l.txt"
    lp.write_text(LABEL_TEXT)
    lab = kitti.read_labels(lp, calib_path)
    assert len(lab) == 5 and lab.names == ["Truck", "Car", "Cyclist", "DontCare", "DontCare"]
    assert lab.boxes2d.shape == (5, 4) and lab.boxes.shape == (5, 7)
    np.testing.assert_array_equal(lab.has_3d, [True, True, True, False, False])
    assert np.isnan(lab.boxes[3:]).all() and np.isfinite(lab.boxes[:3]).all()
    np.testing.assert_allclose(lab.boxes2d[3], [503.89, 169.71, 590.61, 190.13])
    assert lab.boxes_3d.shape == (3, 7) and lab.names_3d == ["Truck", "Car", "Cyclist"]
    np.testing.assert_allclose(lab.boxes[2], CYCLIST_BOX, atol=1e-4)
    assert lab.scores is None
    # OpenPCDet levels (kitti_infos_train.pkl, frame 000001): Truck 1, Car/Cyclist/DontCare -1
    np.testing.assert_array_equal(lab.difficulty, [1, -1, -1, -1, -1])
    assert lab.occluded.dtype == np.int64 and lab.difficulty.dtype == np.int64


def test_difficulty_levels() -> None:
    boxes2d = [[0, 0, 10, 39], [0, 0, 10, 39], [0, 0, 10, 24], [0, 0, 10, 100], [0, 0, 10, 100]]
    got = kitti.kitti_difficulty(boxes2d, [0, 0.3, 0, 0.5, 0.51], [0, 1, 0, 2, 0])
    # height = y2 - y1 + 1: 40 px is Easy, 25 px the Moderate/Hard minimum
    np.testing.assert_array_equal(got, [0, 1, 1, 2, -1])


def test_label_with_score_column(calib_path: Path) -> None:
    lines = [
        "Car -1 -1 -1.5700 100.0 120.0 200.0 180.0 1.5 1.6 3.9 1.0 1.6 20.0 -1.5700 0.9312",
        "Pedestrian -1 -1 0.1 10.0 20.0 30.0 90.0 1.7 0.6 0.8 -3.0 1.6 15.0 0.2 0.25",
    ]
    lab = kitti.parse_label_lines(lines, calib_path)
    assert lab.scores is not None
    np.testing.assert_allclose(lab.scores, [0.9312, 0.25])
    assert lab.has_3d.all()


def test_mixed_score_columns_rejected(calib_path: Path) -> None:
    lines = [LABEL_TEXT.splitlines()[0], LABEL_TEXT.splitlines()[1] + " 0.5"]
    with pytest.raises(ValueError, match=r"res\.txt:2: 16 columns after 15"):
        kitti.parse_label_lines(lines, calib_path, source="res.txt")


@pytest.mark.parametrize(
    "bad, why",
    [
        ("Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39", "columns"),
        (
            "Car 0.00 0 1.85 387.63 181.54 x 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57",
            "could not",
        ),
        (
            "Car 0.00 0 nan 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57",
            "finite",
        ),
    ],
)
def test_malformed_line_names_file_and_line(
    bad: str, why: str, calib_path: Path, tmp_path: Path
) -> None:
    lp = tmp_path / "000042.txt"
    lp.write_text(LABEL_TEXT.splitlines()[0] + "\n\n" + bad + "\n")
    with pytest.raises(ValueError, match=rf"000042\.txt:3: .*{why}"):
        kitti.read_labels(lp, calib_path)


def test_empty_label_file(calib_path: Path, tmp_path: Path) -> None:
    lp = tmp_path / "empty.txt"
    lp.write_text("")
    lab = kitti.read_labels(lp, calib_path)
    assert len(lab) == 0 and lab.boxes.shape == (0, 7) and lab.boxes2d.shape == (0, 4)


def test_labels_without_calib_have_no_3d(tmp_path: Path) -> None:
    lp = tmp_path / "l.txt"
    lp.write_text(LABEL_TEXT)
    lab = kitti.read_labels(lp, None)
    assert not lab.has_3d.any() and np.isnan(lab.boxes).all()
    np.testing.assert_allclose(lab.kitti7[2], [1.86, 0.60, 2.02, 4.59, 1.32, 45.84, -1.55])


def test_missing_files_raise_file_not_found(tmp_path: Path, calib_path: Path) -> None:
    missing = tmp_path / "velodyne" / "000123.bin"
    with pytest.raises(FileNotFoundError, match="000123.bin"):
        kitti.read_velodyne(missing)
    with pytest.raises(FileNotFoundError, match="nolabel.txt"):
        kitti.read_labels(tmp_path / "nolabel.txt", calib_path)
    with pytest.raises(FileNotFoundError, match="nocalib.txt"):
        kitti.read_calib(tmp_path / "nocalib.txt")


def test_load_frame_missing_velodyne_names_paths(frame_root: Path) -> None:
    (frame_root / "training" / "calib" / "000008.txt").write_text(CALIB_TEXT)
    with pytest.raises(FileNotFoundError, match=r"velodyne[/\\]000008\.bin.*velodyne_in_image"):
        kitti.load_frame(frame_root, 8)


def test_read_velodyne_bad_size(tmp_path: Path) -> None:
    p = tmp_path / "x.bin"
    np.zeros(6, np.float32).tofile(p)
    with pytest.raises(ValueError, match="16-byte"):
        kitti.read_velodyne(p)


def test_image_size_from_png_header(tmp_path: Path) -> None:
    assert kitti.image_size(_png(tmp_path / "a.png", 1224, 370)) == (1224, 370)
    (tmp_path / "b.png").write_bytes(b"GIF89a" + b"\x00" * 30)
    with pytest.raises(ValueError, match="not a PNG"):
        kitti.image_size(tmp_path / "b.png")


def test_per_frame_small_reads(tmp_path: Path) -> None:
    """The PNG header and calib reads (os.read, not open): missing files and folders are
    named, and a file longer than one read comes back whole."""
    with pytest.raises(FileNotFoundError, match="image not found"):
        kitti.image_size(tmp_path / "none.png")
    (tmp_path / "dir.png").mkdir()
    with pytest.raises(FileNotFoundError, match="image not found"):
        kitti.image_size(tmp_path / "dir.png")
    data = bytes(range(256)) * 1000  # 256 kB: four reads of 64 kB
    (tmp_path / "big.txt").write_bytes(data)
    assert kitti._read_all(str(tmp_path / "big.txt")) == data
    assert kitti._read_head(str(tmp_path / "big.txt"), 24) == data[:24]


def test_load_frame_and_list_frames(frame_root: Path) -> None:
    assert kitti.list_frames(frame_root) == ["000007"]
    fr = kitti.load_frame(frame_root, 7)
    assert fr.frame_id == "000007" and fr.velodyne_path.parent.name == "velodyne_in_image"
    assert fr.points.shape == (2, 4) and fr.points.dtype == np.float32
    assert fr.image_size == (1242, 375) and fr.labels is not None
    # fnp.Calib from the same file projects like P2 @ R0_rect @ Tr_velo_to_cam
    kc = fr.kitti_calib
    p = np.array([20.0, 1.0, -0.5, 1.0])
    ref = kc.P2 @ kc.lidar_to_rect @ p
    got = fr.calib.lidar_to_image @ p
    np.testing.assert_allclose(got[:2] / got[2], ref[:2] / ref[2], rtol=1e-12)
    # the split folder itself works as root too
    assert kitti.load_frame(frame_root / "training", "000007").frame_id == "000007"


def test_camera_lidar_round_trip(calib_path: Path) -> None:
    kc = kitti.read_calib(calib_path)
    rng = np.random.default_rng(0)
    n = 50
    boxes = np.c_[
        rng.uniform(2, 70, n), rng.uniform(-30, 30, n), rng.uniform(-2, 1, n),
        rng.uniform(0.5, 12, (n, 3)), rng.uniform(-np.pi, np.pi, n),
    ]
    cam = kitti.boxes_to_kitti_camera(boxes, kc)
    assert cam.shape == (n, 7) and (np.abs(cam[:, 6]) <= np.pi).all()
    np.testing.assert_allclose(cam[:, :3], boxes[:, [5, 4, 3]])  # h, w, l
    back = kitti.kitti_camera_to_boxes(cam, kc)
    np.testing.assert_allclose(back[:, :6], boxes[:, :6], atol=1e-9)
    dh = (back[:, 6] - boxes[:, 6] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(dh, 0, atol=1e-12)


def test_writer_round_trip(calib_path: Path, tmp_path: Path) -> None:
    kc = kitti.read_calib(calib_path)
    boxes = np.array([CYCLIST_BOX, [20.0, 3.0, -0.9, 4.1, 1.7, 1.5, 2.8]])
    boxes2d = np.array([[676.6, 163.95, 688.98, 193.93], [400.0, 170.0, 520.0, 230.0]])
    lines = kitti.format_label_lines(["Cyclist", "Car"], boxes2d, boxes, [0.8, 0.35], kc)
    assert all(len(line.split()) == 16 for line in lines)
    assert lines[0].split()[:3] == ["Cyclist", "-1", "-1"]
    out = tmp_path / "res" / "000001.txt"
    kitti.write_label_file(out, lines)
    lab = kitti.read_labels(out, kc)
    np.testing.assert_allclose(lab.boxes2d, boxes2d, atol=1e-4)
    np.testing.assert_allclose(lab.boxes[:, :6], boxes[:, :6], atol=2e-4)  # 4 decimals
    dh = (lab.boxes[:, 6] - boxes[:, 6] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(dh, 0, atol=1e-4)
    assert lab.scores is not None
    np.testing.assert_allclose(lab.scores, [0.8, 0.35])
    # alpha = -atan2(-y, x) + ry (OpenPCDet)
    ry = kitti.boxes_to_kitti_camera(boxes, kc)[:, 6]
    np.testing.assert_allclose(lab.alpha, -np.arctan2(-boxes[:, 1], boxes[:, 0]) + ry, atol=1e-4)
    # without scores: 15-column label lines; precision is honoured
    lines15 = kitti.format_label_lines(["Car"], boxes2d[1:], boxes[1:], None, kc, precision=8)
    assert len(lines15[0].split()) == 15
    lab15 = kitti.parse_label_lines(lines15, kc)
    assert lab15.scores is None
    np.testing.assert_allclose(lab15.boxes[0, :6], boxes[1, :6], atol=1e-7)


def test_writer_rejects_mismatched_rows(calib_path: Path) -> None:
    with pytest.raises(ValueError, match="expected 2 rows"):
        kitti.format_label_lines(
            ["Car", "Car"], np.zeros((1, 4)), np.ones((2, 7)), None, calib_path
        )
    with pytest.raises(ValueError, match="spaces"):
        kitti.format_label_lines(["Big Car"], np.zeros((1, 4)), np.ones((1, 7)), None, calib_path)


def test_fov_mask(calib_path: Path) -> None:
    kc = kitti.read_calib(calib_path)
    pts = np.array([[20.0, 0, 0], [-20.0, 0, 0], [5.0, 40.0, 0], [30.0, 1.0, -1.0]])
    np.testing.assert_array_equal(kitti.fov_mask(pts, kc, 1242, 375), [True, False, False, True])


@pytest.mark.parametrize("width,height", [(2**31, 375), (0, 375), (1242, 2**20), (70000, 10)])
def test_png_header_size_is_bounded(tmp_path: Path, width: int, height: int) -> None:
    """A damaged PNG header must not drive the crop's allocations: the error names the PNG."""
    import struct

    png = tmp_path / "000000.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00\x00\x00\x0dIHDR" + struct.pack(">II", width, height))
    with pytest.raises(ValueError, match=rf"000000\.png: PNG header gives {width} x {height} px"):
        kitti.image_size(png)

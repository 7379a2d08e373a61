"""Test data builder: synthetic KITTI label / calib / prediction folders.

`synthetic_kitti_folders` writes KITTI-profile frames of `fnp.sim` (cars in the
camera's view) as ``label_2`` files with one fixed calib, and predictions equal
to the GT with score 1, so an evaluation of them must give AP 100.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# KITTI-like P2, identity R0_rect and the usual velodyne -> camera axis swap
CALIB_TEXT = ("P2: 721.54 0 609.56 0 0 721.54 172.85 0 0 0 1 0\nR0_rect: 1 0 0 0 1 0 0 0 1\n"
              "Tr_velo_to_cam: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n")


def synthetic_kitti_folders(tmp: Path, n_frames: int) -> tuple[Path, Path, Path]:
    """``tmp/label_2``, ``tmp/calib``, ``tmp/pred`` for sim seeds ``0 .. n_frames - 1``."""
    import fnp
    from fnp.data import kitti
    from fnp.sim import KITTI_NAMES, fov_mask, make_frame

    label, calib, pred = tmp / "label_2", tmp / "calib", tmp / "pred"
    for d in (label, calib, pred):
        d.mkdir(exist_ok=True)
    for seed in range(n_frames):
        fr = make_frame(seed, "kitti")
        keep = np.nonzero(fov_mask(fr) & np.array([KITTI_NAMES[x] == "Car" for x in fr.names]))[0]
        rects, _ = fnp.project_boxes(fr.boxes[keep], fr.cameras[0])
        fid = f"{seed:06d}"
        (calib / f"{fid}.txt").write_text(CALIB_TEXT)
        kc = kitti.read_calib(calib / f"{fid}.txt")
        lines = kitti.format_label_lines(["Car"] * len(keep), rects, fr.boxes[keep], None, kc)
        # label lines: truncated 0, occluded 0 (format_label_lines writes -1 for results)
        lines = [ln.replace("Car -1 -1", "Car 0.00 0", 1) for ln in lines]
        kitti.write_label_file(label / f"{fid}.txt", lines)
        kitti.write_label_file(pred / f"{fid}.txt", [ln + " 1.0000" for ln in lines])
    return label, calib, pred

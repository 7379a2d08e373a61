"""A simulated open-vocabulary 2D detector (a stand-in for GLIP / OWL-ViT).

For every (object, camera) pair whose GT box projects into the image:

1. visibility by ray casting: a ``grid x grid`` bundle of camera rays through
   the projected (clipped) GT rectangle is cast into the scene from the camera
   centre; rays whose *first* hit is the object are visible, rays that hit the
   object at all (ignoring everything else) are its silhouette. ``visible =
   first hits / silhouette hits``; the 2D box is the bounding box of the
   first-hit pixels (+- half a grid cell), clipped to the GT rectangle, so it
   covers the visible part only;
2. detection with probability ``recall[class] * f_dist * f_vis * f_size *
   f_trunc`` with ``f_dist = 1 / (1 + (d / dist_half)^dist_power)`` (d:
   horizontal range from the LiDAR, m), ``f_vis = clip((visible - min_visible)
   / (1 - min_visible), 0, 1)^occlusion_power``, ``f_size = s^2 / (s^2 +
   size_half_px^2)`` (s: sqrt of the visible box area, px) and ``f_trunc = 1 -
   trunc_penalty * truncated`` (truncated: fraction of the projected box
   outside the image);
3. label from the confusion matrix row of the true class (an empty label ""
   means the detector says nothing: one more miss);
4. box jitter: each edge ``N(0, (jitter * side)^2)``, or with probability
   ``p_gross`` ``N(0, (gross_jitter * side)^2)``; clipped to the image;
5. score: ``sigmoid(score_bias + score_size * log(s / size_half_px) +
   score_vis * (visible - 0.5) - score_dist * d / 50 + N(0, score_noise^2))``,
   minus ``confused_penalty`` in logit when the label is wrong.

False positives: Poisson(``fp_per_image``) per camera, a fraction
``fp_on_clutter`` on projected background clutter (poles -> pedestrian / cone,
bushes -> pedestrian / barrier, trees -> pedestrian, buildings -> car / truck /
bus crops), the rest random boxes of a class-typical size standing on the
ground at a random depth. FP scores are ``fp_score_scale * Beta(2, 5)``.
Their ``object_index`` is -1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

import fnp
from fnp.calib import Calib
from fnp.sim.cameras import camera_centre, pixel_rays
from fnp.sim.raycast import cast_bundles
from fnp.sim.scene import CLASS_SIZES, CLASSES, Scene

__all__ = ["DetectorConfig", "Detections", "detect"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class DetectorConfig:
    """Every parameter of the simulated detector (see the module docstring).

    Attributes:
        grid: camera rays per side of each projected GT rectangle.
        min_box_px: smallest visible box side (px) that can be detected.
        min_visible: visible fraction at and below which an object is never found.
        recall: (class, recall of a near, large, fully visible object).
        dist_half: (class, range in m where the distance factor is 0.5).
        dist_power: steepness of the distance factor.
        occlusion_power: exponent of the visibility factor.
        size_half_px: box size (sqrt area, px) where the size factor is 0.5.
        trunc_penalty: detection loss for a fully truncated box.
        jitter, p_gross, gross_jitter: box noise (fractions of the box side).
        confusion: (true class, ((predicted, probability), ...)); the rest of
            the row is the true class; predicted "" = no detection.
        fp_per_image: Poisson mean of false positives per camera image.
        fp_on_clutter: fraction of FPs placed on background clutter.
        fp_classes: (class, weight) of random-box FPs.
        clutter_classes: (clutter kind, (class, ...)) FP labels per clutter kind.
        fp_max_range: clutter farther than this (m) gives no FPs.
        score_*: score model (see module docstring); fp_score_scale: FP scores.
    """

    grid: int = 10
    min_box_px: float = 4.0
    min_visible: float = 0.08
    recall: tuple[tuple[str, float], ...] = (
        ("car", 0.97), ("truck", 0.92), ("construction_vehicle", 0.8), ("bus", 0.95),
        ("trailer", 0.75), ("barrier", 0.8), ("motorcycle", 0.85), ("bicycle", 0.82),
        ("pedestrian", 0.92), ("traffic_cone", 0.85),
    )
    dist_half: tuple[tuple[str, float], ...] = (
        ("car", 60.0), ("truck", 65.0), ("construction_vehicle", 55.0), ("bus", 70.0),
        ("trailer", 60.0), ("barrier", 35.0), ("motorcycle", 40.0), ("bicycle", 35.0),
        ("pedestrian", 40.0), ("traffic_cone", 30.0),
    )
    dist_power: float = 3.0
    occlusion_power: float = 1.0
    size_half_px: float = 12.0
    trunc_penalty: float = 0.5
    jitter: float = 0.04
    p_gross: float = 0.03
    gross_jitter: float = 0.25
    confusion: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = (
        ("car", (("truck", 0.04),)),
        ("truck", (("car", 0.10), ("construction_vehicle", 0.03), ("trailer", 0.03), ("bus", 0.02))),
        ("construction_vehicle", (("truck", 0.15), ("car", 0.03))),
        ("bus", (("truck", 0.08), ("car", 0.02))),
        ("trailer", (("truck", 0.20), ("", 0.10))),
        ("barrier", (("traffic_cone", 0.02), ("", 0.08))),
        ("motorcycle", (("bicycle", 0.12), ("pedestrian", 0.03))),
        ("bicycle", (("motorcycle", 0.10), ("pedestrian", 0.05))),
        ("pedestrian", (("", 0.04), ("bicycle", 0.01))),
        ("traffic_cone", (("barrier", 0.03), ("", 0.05))),
    )
    fp_per_image: float = 1.5
    fp_on_clutter: float = 0.6
    fp_classes: tuple[tuple[str, float], ...] = (
        ("car", 0.35), ("pedestrian", 0.3), ("truck", 0.1), ("barrier", 0.08),
        ("traffic_cone", 0.07), ("bicycle", 0.05), ("motorcycle", 0.05),
    )
    clutter_classes: tuple[tuple[str, tuple[str, ...]], ...] = (
        ("pole", ("pedestrian", "traffic_cone")),
        ("tree", ("pedestrian",)),
        ("bush", ("pedestrian", "barrier")),
        ("building", ("car", "truck", "bus")),
    )
    fp_max_range: float = 50.0
    score_bias: float = 1.2
    score_size: float = 0.8
    score_vis: float = 1.5
    score_dist: float = 0.8
    score_noise: float = 0.6
    confused_penalty: float = 1.0
    fp_score_scale: float = 0.7

    def confusion_row(self, name: str) -> tuple[list[str], NDArray[np.float64]]:
        """(labels, probabilities) of the predicted label for true class ``name``."""
        extra = dict(self.confusion).get(name, ())
        labels = [name] + [p for p, _ in extra]
        probs = np.array([1.0 - sum(q for _, q in extra)] + [q for _, q in extra])
        return labels, probs


@dataclass(frozen=True, eq=False)
class Detections:
    """2D detections of one frame, grouped by camera (then by descending score).

    Attributes:
        boxes2d: (K, 4) float32 ``[x1, y1, x2, y2]`` pixels, inside the image.
        labels: K predicted class names (nuScenes names, `fnp.sim.CLASSES`).
        scores: (K,) float32 in (0, 1).
        cameras: (K,) int64 index into the frame's camera list.
        object_index: (K,) int64 GT object a detection came from, -1 for FPs.
        visible: (K,) float32 visible fraction of the object (NaN for FPs).
    """

    boxes2d: NDArray[np.float32]
    labels: list[str]
    scores: NDArray[np.float32]
    cameras: NDArray[np.int64]
    object_index: NDArray[np.int64]
    visible: NDArray[np.float32]

    def __len__(self) -> int:
        return len(self.labels)


def _visibility(scene: Scene, calib: Calib, objs: NDArray[np.int64], rects: F64, grid: int
                ) -> tuple[F64, F64]:
    """Visible fraction (B,) and visible-part rectangles (B, 4) of objects ``objs``."""
    vis, vis_rect, _ = visibility(scene, calib, objs, rects, grid)
    return vis, vis_rect


def visibility(scene: Scene, calib: Calib, objs: NDArray[np.int64], rects: F64, grid: int
               ) -> tuple[F64, F64, F64]:
    """Visible fraction (B,), visible-part rectangles (B, 4) and silhouette
    rectangles (B, 4; the object's own image extent, occluders ignored: an
    amodal label box) of objects ``objs`` whose projected GT rectangles are
    ``rects`` (B, 4), from a ``grid x grid`` ray bundle each."""
    b = len(objs)
    fr = (np.arange(grid) + 0.5) / grid
    u = rects[:, 0, None] + fr[None, :] * (rects[:, 2] - rects[:, 0])[:, None]  # (B, g)
    v = rects[:, 1, None] + fr[None, :] * (rects[:, 3] - rects[:, 1])[:, None]
    uu = np.broadcast_to(u[:, None, :], (b, grid, grid)).reshape(b, -1)
    vv = np.broadcast_to(v[:, :, None], (b, grid, grid)).reshape(b, -1)
    origin = camera_centre(calib)
    dirs = pixel_rays(calib, uu, vv)  # (B, g*g, 3)
    boxes = scene.boxes[objs]
    reach = np.linalg.norm(boxes[:, :3] - origin, axis=1) + 0.5 * np.linalg.norm(boxes[:, 3:6],
                                                                                 axis=1)
    res = cast_bundles(scene.prims, scene.ground, origin, dirs, reach + 1.0)
    g2 = grid * grid
    bundle_obj = np.repeat(objs, g2)
    first = (res.owner == bundle_obj).reshape(b, g2)
    sil = np.zeros(b * g2, bool)
    own = scene.prims.owner[res.pair_prim] == bundle_obj[res.pair_ray]
    sil[res.pair_ray[own]] = True
    sil = sil.reshape(b, g2) | first
    n_sil = sil.sum(axis=1)
    vis = np.where(n_sil > 0, first.sum(axis=1) / np.maximum(n_sil, 1), 0.0)
    hu = 0.5 * (rects[:, 2] - rects[:, 0]) / grid
    hv = 0.5 * (rects[:, 3] - rects[:, 1]) / grid
    big = np.float64(1e9)
    x1 = np.where(first, uu, big).min(axis=1) - hu
    y1 = np.where(first, vv, big).min(axis=1) - hv
    x2 = np.where(first, uu, -big).max(axis=1) + hu
    y2 = np.where(first, vv, -big).max(axis=1) + hv
    vis_rect = np.stack([np.maximum(x1, rects[:, 0]), np.maximum(y1, rects[:, 1]),
                         np.minimum(x2, rects[:, 2]), np.minimum(y2, rects[:, 3])], axis=1)
    sx1 = np.where(sil, uu, big).min(axis=1) - hu
    sy1 = np.where(sil, vv, big).min(axis=1) - hv
    sx2 = np.where(sil, uu, -big).max(axis=1) + hu
    sy2 = np.where(sil, vv, -big).max(axis=1) + hv
    sil_rect = np.stack([np.maximum(sx1, rects[:, 0]), np.maximum(sy1, rects[:, 1]),
                         np.minimum(sx2, rects[:, 2]), np.minimum(sy2, rects[:, 3])], axis=1)
    none = n_sil == 0
    sil_rect[none] = rects[none]
    return vis, vis_rect, sil_rect


def _truncation(boxes: F64, calib: Calib, clipped: F64) -> F64:
    """Fraction of each projected box outside the image (0.5 when it crosses the camera plane)."""
    corners = fnp.box_corners(boxes).astype(np.float64).reshape(-1, 3)
    uvw = corners @ calib.lidar_to_image[:, :3].T + calib.lidar_to_image[:, 3]
    uvw = uvw.reshape(len(boxes), 8, 3)
    w = uvw[..., 2]
    ok = (w > 0.1).all(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = uvw[..., 0] / w
        v = uvw[..., 1] / w
    full = (u.max(1) - u.min(1)) * (v.max(1) - v.min(1))
    area = (clipped[:, 2] - clipped[:, 0]) * (clipped[:, 3] - clipped[:, 1])
    return np.where(ok, 1.0 - area / np.maximum(full, 1e-9), 0.5)


def detect(scene: Scene, cameras: list[Calib], rng: np.random.Generator,
           config: DetectorConfig | None = None) -> Detections:
    """Simulate the detector on every camera of one frame."""
    cfg = config if config is not None else DetectorConfig()
    recall = dict(cfg.recall)
    dist_half = dict(cfg.dist_half)
    rows = {c: cfg.confusion_row(c) for c in CLASSES}
    out_boxes: list[F64] = []
    out_labels: list[str] = []
    out_scores: list[float] = []
    out_cams: list[int] = []
    out_obj: list[int] = []
    out_vis: list[float] = []
    n_obj = len(scene.boxes)
    dist_all = np.hypot(scene.boxes[:, 0], scene.boxes[:, 1])
    for ci, cal in enumerate(cameras):
        W, H = cal.width, cal.height
        if n_obj:
            rects32, ok = fnp.project_boxes(scene.boxes, cal, mode="clip")
            rects = rects32.astype(np.float64)
            ok &= ((rects[:, 2] - rects[:, 0]) >= cfg.min_box_px) & (
                (rects[:, 3] - rects[:, 1]) >= cfg.min_box_px)
            objs = np.nonzero(ok)[0]
        else:
            objs = np.zeros(0, np.int64)
            rects = np.zeros((0, 4))
        if len(objs):
            vis, vrect = _visibility(scene, cal, objs, rects[objs], cfg.grid)
            trunc = _truncation(scene.boxes[objs], cal, rects[objs])
            # one fixed block of draws per candidate keeps the stream aligned
            u_det = rng.random(len(objs))
            u_lab = rng.random(len(objs))
            gross = rng.random(len(objs)) < cfg.p_gross
            noise = rng.normal(0, 1, (len(objs), 4))
            s_noise = rng.normal(0, cfg.score_noise, len(objs))
            for k, j in enumerate(objs):
                name = scene.names[j]
                vr = vrect[k]
                w, h = vr[2] - vr[0], vr[3] - vr[1]
                if vis[k] <= cfg.min_visible or w < cfg.min_box_px or h < cfg.min_box_px:
                    continue
                d = float(dist_all[j])
                size = math.sqrt(w * h)
                p = (recall[name] / (1 + (d / dist_half[name]) ** cfg.dist_power)
                     * min(max((vis[k] - cfg.min_visible) / (1 - cfg.min_visible), 0.0), 1.0)
                     ** cfg.occlusion_power
                     * size * size / (size * size + cfg.size_half_px ** 2)
                     * (1 - cfg.trunc_penalty * float(np.clip(trunc[k], 0, 1))))
                if u_det[k] >= p:
                    continue
                labels, probs = rows[name]
                lab = labels[min(int(np.searchsorted(np.cumsum(probs), u_lab[k] * probs.sum())),
                                 len(labels) - 1)]
                if lab == "":
                    continue
                sig = cfg.gross_jitter if gross[k] else cfg.jitter
                box = vr + noise[k] * sig * np.array([w, h, w, h])
                box = np.clip(box, [0, 0, 0, 0], [W, H, W, H])
                x1, x2 = min(box[0], box[2]), max(box[0], box[2])
                y1, y2 = min(box[1], box[3]), max(box[1], box[3])
                if x2 - x1 < 1 or y2 - y1 < 1:
                    continue
                logit = (cfg.score_bias + cfg.score_size * math.log(size / cfg.size_half_px)
                         + cfg.score_vis * (vis[k] - 0.5) - cfg.score_dist * d / 50 + s_noise[k]
                         - (cfg.confused_penalty if lab != name else 0.0))
                out_boxes.append(np.array([x1, y1, x2, y2]))
                out_labels.append(lab)
                out_scores.append(1.0 / (1.0 + math.exp(-logit)))
                out_cams.append(ci)
                out_obj.append(int(j))
                out_vis.append(float(vis[k]))
        for box, lab, score in _false_positives(scene, cal, rng, cfg):
            out_boxes.append(box)
            out_labels.append(lab)
            out_scores.append(score)
            out_cams.append(ci)
            out_obj.append(-1)
            out_vis.append(float("nan"))
    cams = np.asarray(out_cams, np.int64)
    scores = np.asarray(out_scores, np.float32)
    order = np.lexsort((-scores, cams)) if len(cams) else np.zeros(0, np.int64)
    return Detections(
        boxes2d=np.asarray(out_boxes, np.float32).reshape(-1, 4)[order],
        labels=[out_labels[i] for i in order],
        scores=scores[order],
        cameras=cams[order],
        object_index=np.asarray(out_obj, np.int64)[order],
        visible=np.asarray(out_vis, np.float32)[order],
    )


def _false_positives(scene: Scene, cal: Calib, rng: np.random.Generator, cfg: DetectorConfig
                     ) -> list[tuple[F64, str, float]]:
    W, H = cal.width, cal.height
    k = int(rng.poisson(cfg.fp_per_image))
    out: list[tuple[F64, str, float]] = []
    if k == 0:
        return out
    clutter_map = dict(cfg.clutter_classes)
    crects = np.zeros((0, 4))
    cidx = np.zeros(0, np.int64)
    if len(scene.clutter_boxes):
        r, ok = fnp.project_boxes(scene.clutter_boxes, cal, mode="clip")
        dist = np.hypot(scene.clutter_boxes[:, 0], scene.clutter_boxes[:, 1])
        ok &= (dist < cfg.fp_max_range) & ((r[:, 2] - r[:, 0]) >= 4) & ((r[:, 3] - r[:, 1]) >= 4)
        cidx = np.nonzero(ok)[0]
        crects = r[cidx].astype(np.float64)
    fp_names = [c for c, _ in cfg.fp_classes]
    fp_w = np.array([w for _, w in cfg.fp_classes])
    fp_w = fp_w / fp_w.sum()
    f = float(cal.K[0, 0])
    cam_h = float(-camera_centre(cal)[2] + scene.config.sensor_height)  # camera height above road
    for _ in range(k):
        on_clutter = rng.random() < cfg.fp_on_clutter and len(cidx) > 0
        depth = float(rng.uniform(5.0, 60.0))
        if on_clutter:
            i = int(rng.integers(len(cidx)))
            kind = scene.clutter_kinds[int(cidx[i])]
            choices = clutter_map.get(kind, ("pedestrian",))
            lab = choices[int(rng.integers(len(choices)))]
            r = crects[i]
            if kind == "building":
                # a vehicle-sized crop of the facade at the facade's depth
                depth = max(float(np.linalg.norm(scene.clutter_boxes[cidx[i], :2])), 5.0)
            if kind in ("building", "tree"):
                dims = CLASS_SIZES[lab][0]
                bw = f * dims[0] / depth
                bh = f * dims[2] / depth
                cu = float(rng.uniform(r[0], r[2]))
                v2 = min(r[3], cal.K[1, 2] + f * cam_h / depth)
                box = np.array([cu - bw / 2, v2 - bh, cu + bw / 2, v2])
            else:
                box = r.copy()
        else:
            lab = fp_names[int(rng.choice(len(fp_names), p=fp_w))]
            dims = CLASS_SIZES[lab][0]
            bw = f * max(dims[0], dims[1]) * float(rng.uniform(0.5, 1.0)) / depth
            bh = f * dims[2] / depth
            cu = float(rng.uniform(0, W))
            v2 = cal.K[1, 2] + f * cam_h / depth  # standing on the ground at that depth
            box = np.array([cu - bw / 2, v2 - bh, cu + bw / 2, v2])
        box = box + rng.normal(0, cfg.jitter, 4) * np.array([box[2] - box[0], box[3] - box[1]] * 2)
        box = np.clip(box, [0, 0, 0, 0], [W, H, W, H])
        x1, x2 = sorted((float(box[0]), float(box[2])))
        y1, y2 = sorted((float(box[1]), float(box[3])))
        if x2 - x1 < cfg.min_box_px or y2 - y1 < cfg.min_box_px:
            continue
        score = cfg.fp_score_scale * float(rng.beta(2.0, 5.0))
        out.append((np.array([x1, y1, x2, y2]), lab, score))
    return out

"""A CenterPoint-style pillar detector in plain torch (CPU or CUDA).

Pipeline (`PillarCenterNet`):

1. pillar feature net (`PillarFeatureNet`): points inside ``point_cloud_range``
   are binned into BEV pillars of ``voxel_size`` (one pillar spans the whole z
   range). Each point gets 9 features ``x, y, z, intensity * intensity_scale,
   (x, y, z) - pillar mean, (x, y) - pillar centre``; a two-layer PointNet
   (linear + BN + ReLU, max over the pillar, concatenated back, linear + BN +
   ReLU, max) gives one vector per pillar, scattered into a dense BEV grid.
   All of it is vectorised (`torch.unique` + `index_add_` + `scatter_reduce`);
   there is no per-point or per-pillar Python loop and no points-per-pillar cap.
2. backbone: ``len(backbone_channels)`` levels of 3x3 conv + BN + ReLU, each
   level starting with a strided conv (``backbone_strides``, relative to the
   previous level).
3. FPN-style neck: 1x1 lateral convs, top-down nearest upsampling and sum, one
   3x3 conv; output at the stride of the first level (``out_stride``).
4. head: a shared 3x3 conv, then a heat-map branch (one channel per class,
   bias -2.19 as CenterNet) and a box branch of 8 channels
   ``[dx_off, dy_off, z, log dx, log dy, log dz, sin h, cos h]``.

Training targets (`build_targets`, numpy, run in the DataLoader workers):
CenterNet Gaussian heat maps (`gaussian_radius` with ``gaussian_overlap``,
radius >= ``min_radius`` cells) on the class channel of each box, plus the 8
regression values at the box centre cell. Each box carries a classification
weight (novel pseudo-labels: 0.5, docs/reference.md 3.8): the heat-map loss of that
class channel is multiplied by it over the box's Gaussian footprint.

Loss (`PillarCenterNet.loss`): CenterNet's penalty-reduced focal loss
(alpha 2, beta 4) normalised by the number of peaks, plus ``reg_weight`` x the
masked L1 loss of the 8 regression values (``code_weights``) normalised by the
number of boxes.

Decoding (`decode`): sigmoid heat map, 3x3 max-pool peak test, top
``pre_max`` peaks over all classes, score >= ``score_threshold``, then a
class-aware rotated BEV NMS at ``nms_iou`` with the Rust kernel `fnp.nms_bev`,
at most ``max_detections`` boxes per frame.

Boxes follow fnp's conventions: (M, 7) ``[x, y, z, dx, dy, dz, heading]``,
LiDAR frame, z = box centre. Class labels are indices into
``DetectorConfig.classes``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import Tensor, nn

import fnp
from fnp.boxset import BoxSet, Source
from fnp.classes import NUSC_CLASSES, SPLITS
from fnp.config import check_range, dataclass_from_json, require_finite_fields

__all__ = [
    "DetectorConfig",
    "PillarCenterNet",
    "PillarFeatureNet",
    "build_targets",
    "collate_points",
    "collate_targets",
    "decode",
    "focal_loss",
    "gaussian_radius",
]

#: Number of regression channels: dx/dy offset, z, log-size (3), sin, cos.
BOX_CODE = 8

#: Bounds on the sizes a DetectorConfig may ask for (a BEV grid of 4096 x 4096
#: pillars, 4096 channels): past them a typo allocates until the machine dies.
MAX_GRID_CELLS = 4096 * 4096
MAX_CHANNELS = 4096

#: (field, lo, lo open, hi, hi open): the range of each numeric DetectorConfig field.
_DETECTOR_RANGES: tuple[tuple[str, float | None, bool, float | None, bool], ...] = (
    ("voxel_size", 0.0, True, None, False),
    ("point_features", 3, False, 64, False),
    ("intensity_scale", 0.0, False, None, False),
    ("pfn_channels", 1, False, MAX_CHANNELS, False),
    ("backbone_channels", 1, False, MAX_CHANNELS, False),
    ("backbone_layers", 0, False, 64, False),
    ("backbone_strides", 1, False, 8, False),
    ("neck_channels", 1, False, MAX_CHANNELS, False),
    ("head_channels", 1, False, MAX_CHANNELS, False),
    ("min_radius", 0, False, None, False),
    ("gaussian_overlap", 0.0, True, 1.0, True),
    ("max_objects", 1, False, 1_000_000, False),
    ("score_threshold", 0.0, False, 1.0, False),
    ("pre_max", 1, False, 1_000_000, False),
    ("nms_iou", 0.0, True, 1.0, False),
    ("max_detections", 1, False, 1_000_000, False),
    ("reg_weight", 0.0, False, None, False),
    ("code_weights", 0.0, False, None, False),
)


@dataclass(frozen=True)
class DetectorConfig:
    """Geometry, classes and sizes of the detector.

    Attributes:
        classes: every class the detector predicts (heat-map channels, in order).
        novel: the novel classes (a subset of ``classes``); the rest are base.
        point_cloud_range: ``(x_min, y_min, z_min, x_max, y_max, z_max)`` (m).
        voxel_size: ``(vx, vy)`` pillar size (m); pillars span the z range.
        point_features: input point channels used (x, y, z, then intensity,
            scaled by ``intensity_scale``, then extras such as nuScenes' time lag
            (s), used as they are); channels beyond it are ignored, missing
            ones read as 0.
        intensity_scale: multiplies the intensity channel (nuScenes: 0-255).
        pfn_channels: pillar feature width.
        backbone_channels / backbone_layers / backbone_strides: per level, the
            width, the extra 3x3 convs after the first one and the stride of
            the first one (relative to the previous level).
        neck_channels / head_channels: widths of the FPN neck and the head.
        min_radius / gaussian_overlap: heat-map radius, CenterPoint's defaults.
        max_objects: targets per frame (more boxes are dropped, far ones first).
        score_threshold / pre_max / nms_iou / max_detections: decoding.
        reg_weight / code_weights: loss weights (CenterPoint: 0.25, ones).
    """

    classes: tuple[str, ...] = NUSC_CLASSES
    novel: tuple[str, ...] = SPLITS["setting1"][1]
    point_cloud_range: tuple[float, float, float, float, float, float] = (
        -51.2, -51.2, -5.0, 51.2, 51.2, 3.0,
    )
    voxel_size: tuple[float, float] = (0.32, 0.32)
    point_features: int = 4
    intensity_scale: float = 1.0 / 255.0
    pfn_channels: int = 32
    backbone_channels: tuple[int, ...] = (32, 64, 128)
    backbone_layers: tuple[int, ...] = (1, 2, 2)
    backbone_strides: tuple[int, ...] = (2, 2, 2)
    neck_channels: int = 64
    head_channels: int = 32
    min_radius: int = 2
    gaussian_overlap: float = 0.1
    max_objects: int = 256
    score_threshold: float = 0.05
    pre_max: int = 500
    nms_iou: float = 0.2
    max_detections: int = 200
    reg_weight: float = 0.25
    code_weights: tuple[float, ...] = (1.0,) * BOX_CODE

    def __post_init__(self) -> None:
        for name in ("classes", "novel", "point_cloud_range", "voxel_size", "backbone_channels",
                     "backbone_layers", "backbone_strides", "code_weights"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if not self.classes or len(set(self.classes)) != len(self.classes):
            raise ValueError(f"classes must be non-empty and unique, got {self.classes}")
        bad = [c for c in self.novel if c not in self.classes]
        if bad:
            raise ValueError(f"novel classes {bad} are not in classes")
        if len(self.point_cloud_range) != 6 or len(self.voxel_size) != 2:
            raise ValueError("point_cloud_range needs 6 values and voxel_size 2")
        if not (len(self.backbone_channels) == len(self.backbone_layers) == len(self.backbone_strides)):
            raise ValueError("backbone_channels / layers / strides must have the same length")
        if len(self.code_weights) != BOX_CODE:
            raise ValueError(f"code_weights needs {BOX_CODE} values")
        require_finite_fields(self)
        for name, lo, lo_open, hi, hi_open in _DETECTOR_RANGES:
            check_range(self, name, lo, hi, lo_open=lo_open, hi_open=hi_open)
        r = self.point_cloud_range
        if not (r[0] < r[3] and r[1] < r[4] and r[2] < r[5]):
            raise ValueError(f"DetectorConfig.point_cloud_range: expected [x0, y0, z0, x1, y1, z1] with "
                             f"each min < max, got {list(r)}")
        cells = ((r[3] - r[0]) / self.voxel_size[0]) * ((r[4] - r[1]) / self.voxel_size[1])
        if cells > MAX_GRID_CELLS:
            raise ValueError(f"DetectorConfig.voxel_size: {list(self.voxel_size)} over point_cloud_range "
                             f"{list(r)} makes {cells:.3g} pillars (at most {MAX_GRID_CELLS})")
        nx, ny = self.grid_size
        total = math.prod(self.backbone_strides)
        if nx % total or ny % total:
            raise ValueError(f"grid {nx}x{ny} is not divisible by the total stride {total}")
        if self.point_features < 3:
            raise ValueError("point_features must be >= 3")

    @property
    def base(self) -> tuple[str, ...]:
        return tuple(c for c in self.classes if c not in self.novel)

    @property
    def novel_ids(self) -> tuple[int, ...]:
        return tuple(self.classes.index(c) for c in self.novel)

    @property
    def base_ids(self) -> tuple[int, ...]:
        return tuple(self.classes.index(c) for c in self.base)

    @property
    def grid_size(self) -> tuple[int, int]:
        """(nx, ny) pillars."""
        r, v = self.point_cloud_range, self.voxel_size
        return round((r[3] - r[0]) / v[0]), round((r[4] - r[1]) / v[1])

    @property
    def out_stride(self) -> int:
        return self.backbone_strides[0]

    @property
    def feature_size(self) -> tuple[int, int]:
        """(W, H) of the output maps."""
        nx, ny = self.grid_size
        return nx // self.out_stride, ny // self.out_stride

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> DetectorConfig:
        """From `to_json`'s dict; unknown keys and wrongly typed values are errors naming
        the key (`fnp.config.dataclass_from_json`)."""
        return dataclass_from_json(cls, d)


# ---------------------------------------------------------------------------
# Network
# ---------------------------------------------------------------------------


def _conv_bn(cin: int, cout: int, stride: int = 1, k: int = 3) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride, k // 2, bias=False),
        nn.BatchNorm2d(cout, eps=1e-3, momentum=0.1),
        nn.ReLU(inplace=True),
    )


class PillarFeatureNet(nn.Module):
    """Points -> dense BEV pseudo-image (B, C, ny, nx), vectorised."""

    def __init__(self, cfg: DetectorConfig) -> None:
        super().__init__()
        self.cfg = cfg
        c = cfg.pfn_channels
        # 9 geometric features (point, intensity, offsets) + the extra channels (time lag)
        self.n_extra = max(cfg.point_features - 4, 0)
        self.lin1 = nn.Linear(9 + self.n_extra, c // 2, bias=False)
        self.bn1 = nn.BatchNorm1d(c // 2, eps=1e-3, momentum=0.1)
        self.lin2 = nn.Linear(c, c, bias=False)
        self.bn2 = nn.BatchNorm1d(c, eps=1e-3, momentum=0.1)

    def forward(self, points: Tensor, batch_size: int) -> Tensor:
        """points: (N, 1+D) float, column 0 the frame index in the batch."""
        cfg = self.cfg
        x0, y0, z0, x1, y1, z1 = cfg.point_cloud_range
        vx, vy = cfg.voxel_size
        nx, ny = cfg.grid_size
        c = cfg.pfn_channels
        b = points[:, 0].long()
        xyz = points[:, 1:4].float()
        keep = (
            (xyz[:, 0] >= x0) & (xyz[:, 0] < x1) & (xyz[:, 1] >= y0) & (xyz[:, 1] < y1)
            & (xyz[:, 2] >= z0) & (xyz[:, 2] < z1)
        )
        b, xyz = b[keep], xyz[keep]
        inten = (
            points[keep, 4:5].float() * cfg.intensity_scale
            if points.shape[1] > 4 else torch.zeros_like(xyz[:, :1])
        )
        ix = ((xyz[:, 0] - x0) / vx).floor().long().clamp_(0, nx - 1)
        iy = ((xyz[:, 1] - y0) / vy).floor().long().clamp_(0, ny - 1)
        key = (b * ny + iy) * nx + ix
        uniq, inv = torch.unique(key, return_inverse=True)
        p = uniq.shape[0]
        count = torch.zeros(p, device=xyz.device, dtype=xyz.dtype).index_add_(
            0, inv, torch.ones_like(xyz[:, 0])
        )
        mean = torch.zeros(p, 3, device=xyz.device, dtype=xyz.dtype).index_add_(0, inv, xyz)
        mean = mean / count[:, None]
        cx = (ix.to(xyz.dtype) + 0.5) * vx + x0
        cy = (iy.to(xyz.dtype) + 0.5) * vy + y0
        parts = [xyz, inten, xyz - mean[inv], (xyz[:, 0] - cx)[:, None], (xyz[:, 1] - cy)[:, None]]
        if self.n_extra:
            extra = points[keep, 5 : 5 + self.n_extra].float()
            if extra.shape[1] < self.n_extra:  # a frame without the channel (e.g. no sweeps)
                extra = F.pad(extra, (0, self.n_extra - extra.shape[1]))
            parts.append(extra)
        feats = torch.cat(parts, dim=1)
        h = F.relu(self.bn1(self.lin1(feats)))
        # ReLU output is >= 0, so a zero-initialised amax is the max over the pillar's points.
        pmax = torch.zeros(p, h.shape[1], device=h.device, dtype=h.dtype).scatter_reduce_(
            0, inv[:, None].expand(-1, h.shape[1]), h, reduce="amax"
        )
        h = F.relu(self.bn2(self.lin2(torch.cat([h, pmax[inv]], dim=1))))
        pill = torch.zeros(p, c, device=h.device, dtype=h.dtype).scatter_reduce_(
            0, inv[:, None].expand(-1, c), h, reduce="amax"
        )
        canvas = torch.zeros(batch_size * ny * nx, c, device=h.device, dtype=h.dtype)
        canvas[uniq] = pill
        return canvas.view(batch_size, ny, nx, c).permute(0, 3, 1, 2).contiguous()


class PillarCenterNet(nn.Module):
    """Pillars + 2D CNN + FPN neck + CenterPoint head (module docstring)."""

    def __init__(self, cfg: DetectorConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.pfn = PillarFeatureNet(cfg)
        levels = []
        cin = cfg.pfn_channels
        for ch, n, s in zip(cfg.backbone_channels, cfg.backbone_layers, cfg.backbone_strides, strict=True):
            levels.append(nn.Sequential(_conv_bn(cin, ch, s), *[_conv_bn(ch, ch) for _ in range(n)]))
            cin = ch
        self.levels = nn.ModuleList(levels)
        self.lateral = nn.ModuleList(
            nn.Conv2d(ch, cfg.neck_channels, 1) for ch in cfg.backbone_channels
        )
        self.smooth = _conv_bn(cfg.neck_channels, cfg.neck_channels)
        hc = cfg.head_channels
        self.shared = _conv_bn(cfg.neck_channels, hc)
        self.hm = nn.Sequential(_conv_bn(hc, hc), nn.Conv2d(hc, len(cfg.classes), 1))
        self.reg = nn.Sequential(_conv_bn(hc, hc), nn.Conv2d(hc, BOX_CODE, 1))
        hm_out = self.hm[-1]
        assert isinstance(hm_out, nn.Conv2d) and hm_out.bias is not None
        nn.init.constant_(hm_out.bias, -2.19)

    def forward(self, points: Tensor, batch_size: int) -> dict[str, Tensor]:
        """points: (N, 1+D), column 0 = frame index; returns ``hm`` (B, C, H, W)
        logits and ``reg`` (B, 8, H, W)."""
        x = self.pfn(points, batch_size)
        feats = []
        for level in self.levels:
            x = level(x)
            feats.append(x)
        p = self.lateral[-1](feats[-1])
        for i in range(len(feats) - 2, -1, -1):
            lat = self.lateral[i](feats[i])
            p = lat + F.interpolate(p, size=lat.shape[-2:], mode="nearest")
        y = self.shared(self.smooth(p))
        return {"hm": self.hm(y), "reg": self.reg(y)}

    def loss(self, out: Mapping[str, Tensor], targets: Mapping[str, Tensor]
             ) -> tuple[Tensor, dict[str, float]]:
        """Focal heat-map loss + ``reg_weight`` x masked L1 box loss."""
        cfg = self.cfg
        hm_loss = focal_loss(out["hm"].float(), targets["heatmap"], targets["hm_weight"])
        b, k = targets["ind"].shape
        reg = out["reg"].float().flatten(2).transpose(1, 2)  # (B, HW, 8)
        pred = reg.gather(1, targets["ind"][..., None].expand(b, k, BOX_CODE))
        mask = targets["mask"][..., None]
        cw = torch.as_tensor(cfg.code_weights, device=pred.device, dtype=pred.dtype)
        l1 = ((pred - targets["box"]).abs() * mask * cw).sum() / mask.sum().clamp(min=1.0)
        total = hm_loss + cfg.reg_weight * l1
        return total, {"loss": float(total.detach()), "hm": float(hm_loss.detach()), "l1": float(l1.detach())}

    @torch.no_grad()
    def predict(self, points: Sequence[NDArray[Any]], device: torch.device | str | None = None
                ) -> list[BoxSet]:
        """Run on a list of (N, D) point arrays; returns one `fnp.boxset.BoxSet` of
        predictions per frame (`decode`)."""
        dev = torch.device(device) if device is not None else next(self.parameters()).device
        was = self.training
        self.eval()
        try:
            out = self(collate_points(points).to(dev), len(points))
        finally:
            self.train(was)
        return decode(out, self.cfg)


def focal_loss(logits: Tensor, gt: Tensor, weight: Tensor | None = None) -> Tensor:
    """CenterNet's penalty-reduced focal loss (alpha 2, beta 4), summed and divided
    by the number of peaks (gt == 1); ``weight`` multiplies every pixel's term."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = gt.eq(1).to(p.dtype)
    pos_l = torch.log(p) * (1 - p).pow(2) * pos
    neg_l = torch.log(1 - p) * p.pow(2) * (1 - gt).pow(4) * (1 - pos)
    w = weight if weight is not None else torch.ones_like(p)
    num = pos.sum().clamp(min=1.0)
    return -((pos_l + neg_l) * w).sum() / num


# ---------------------------------------------------------------------------
# Targets (numpy; DataLoader workers)
# ---------------------------------------------------------------------------


def gaussian_radius(height: float, width: float, min_overlap: float = 0.5) -> float:
    """CenterNet / CenterPoint ``gaussian_radius`` (cells)."""
    b1 = height + width
    c1 = width * height * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + math.sqrt(max(b1 * b1 - 4 * c1, 0.0))) / 2
    b2 = 2 * (height + width)
    c2 = (1 - min_overlap) * width * height
    r2 = (b2 + math.sqrt(max(b2 * b2 - 16 * c2, 0.0))) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (height + width)
    c3 = (min_overlap - 1) * width * height
    r3 = (b3 + math.sqrt(max(b3 * b3 - 4 * a3 * c3, 0.0))) / 2
    return min(r1, r2, r3)


def build_targets(boxes: NDArray[Any], labels: NDArray[Any], weights: NDArray[Any] | None,
                  cfg: DetectorConfig) -> dict[str, NDArray[Any]]:
    """Training targets of one frame.

    Args:
        boxes: (M, 7) boxes; labels: (M,) class indices (rows < 0 are skipped);
        weights: (M,) classification weights (None = 1).

    Returns:
        ``heatmap`` / ``hm_weight`` (C, H, W) float32, ``ind`` (K,) int64
        (row-major cell), ``mask`` (K,) float32, ``box`` (K, 8) float32 with
        K = ``max_objects``.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    lab = np.asarray(labels, dtype=np.int64).reshape(-1)
    w = np.ones(len(b)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    x0, y0 = cfg.point_cloud_range[0], cfg.point_cloud_range[1]
    fx, fy = cfg.voxel_size[0] * cfg.out_stride, cfg.voxel_size[1] * cfg.out_stride
    wd, ht = cfg.feature_size
    ncls = len(cfg.classes)
    heat = np.zeros((ncls, ht, wd), np.float32)
    hw = np.ones((ncls, ht, wd), np.float32)
    k = cfg.max_objects
    ind = np.zeros(k, np.int64)
    mask = np.zeros(k, np.float32)
    tgt = np.zeros((k, BOX_CODE), np.float32)
    cx = (b[:, 0] - x0) / fx
    cy = (b[:, 1] - y0) / fy
    ok = (lab >= 0) & (lab < ncls) & (cx >= 0) & (cx < wd) & (cy >= 0) & (cy < ht)
    ok &= (b[:, 3] > 0) & (b[:, 4] > 0) & (b[:, 5] > 0) & np.isfinite(b).all(axis=1)
    order = np.flatnonzero(ok)
    order = order[np.argsort(np.hypot(b[order, 0], b[order, 1]), kind="stable")][:k]
    for j, i in enumerate(order):
        r = max(cfg.min_radius, int(gaussian_radius(b[i, 4] / fy, b[i, 3] / fx, cfg.gaussian_overlap)))
        ci, cj = int(cx[i]), int(cy[i])
        sigma = (2 * r + 1) / 6.0
        xs = np.arange(max(0, ci - r), min(wd, ci + r + 1))
        ys = np.arange(max(0, cj - r), min(ht, cj + r + 1))
        g = np.exp(-((xs[None, :] - ci) ** 2 + (ys[:, None] - cj) ** 2) / (2 * sigma * sigma))
        g[g < np.finfo(np.float32).eps * g.max()] = 0
        c = lab[i]
        win = heat[c, ys[0] : ys[-1] + 1, xs[0] : xs[-1] + 1]
        np.maximum(win, g.astype(np.float32), out=win)
        if w[i] != 1.0:
            wwin = hw[c, ys[0] : ys[-1] + 1, xs[0] : xs[-1] + 1]
            wwin[g > 0] = np.float32(w[i])
        ind[j] = cj * wd + ci
        mask[j] = 1.0
        tgt[j] = (
            cx[i] - ci, cy[i] - cj, b[i, 2],
            math.log(b[i, 3]), math.log(b[i, 4]), math.log(b[i, 5]),
            math.sin(b[i, 6]), math.cos(b[i, 6]),
        )
    return {"heatmap": heat, "hm_weight": hw, "ind": ind, "mask": mask, "box": tgt}


def collate_points(points: Sequence[NDArray[Any]]) -> Tensor:
    """List of (N_i, D) arrays -> (sum N_i, 1+D) float32 tensor, column 0 = frame index."""
    parts = []
    for i, p in enumerate(points):
        a = np.asarray(p, dtype=np.float32)
        parts.append(np.concatenate([np.full((len(a), 1), i, np.float32), a], axis=1))
    return torch.from_numpy(np.concatenate(parts, axis=0) if parts else np.zeros((0, 5), np.float32))


def collate_targets(targets: Sequence[Mapping[str, NDArray[Any]]]) -> dict[str, Tensor]:
    """Stack per-frame `build_targets` outputs into batch tensors."""
    return {k: torch.from_numpy(np.stack([t[k] for t in targets])) for k in targets[0]}


# ---------------------------------------------------------------------------
# Decoding
# ---------------------------------------------------------------------------


@torch.no_grad()
def decode(out: Mapping[str, Tensor], cfg: DetectorConfig) -> list[BoxSet]:
    """Heat-map peaks (3x3 max-pool) -> boxes -> class-aware BEV NMS (`fnp.nms_bev`) -> per
    frame a `fnp.boxset.BoxSet` of ``cfg.classes`` (source `Source.DETECTOR`), by
    descending score."""
    hm = torch.sigmoid(out["hm"].float())
    reg = out["reg"].float()
    bsz, ncls, ht, wd = hm.shape
    peak = F.max_pool2d(hm, 3, 1, 1)
    hm = hm * (hm == peak)
    k = min(cfg.pre_max, ncls * ht * wd)
    scores, idx = hm.flatten(1).topk(k, dim=1)
    cls = idx // (ht * wd)
    pix = idx % (ht * wd)
    ys, xs = (pix // wd).float(), (pix % wd).float()
    r = reg.flatten(2).gather(2, pix[:, None, :].expand(bsz, BOX_CODE, k))  # (B, 8, K)
    fx, fy = cfg.voxel_size[0] * cfg.out_stride, cfg.voxel_size[1] * cfg.out_stride
    x = (xs + r[:, 0]) * fx + cfg.point_cloud_range[0]
    y = (ys + r[:, 1]) * fy + cfg.point_cloud_range[1]
    dims = r[:, 3:6].clamp(max=5.0).exp()
    yaw = torch.atan2(r[:, 6], r[:, 7])
    boxes = torch.stack([x, y, r[:, 2], dims[:, 0], dims[:, 1], dims[:, 2], yaw], dim=2)
    boxes_np = boxes.double().cpu().numpy()
    scores_np = scores.double().cpu().numpy()
    cls_np = cls.cpu().numpy().astype(np.int64)
    preds = []
    for i in range(bsz):
        keep = scores_np[i] >= cfg.score_threshold
        bb, ss, cc = boxes_np[i][keep], scores_np[i][keep], cls_np[i][keep]
        kept: list[NDArray[np.int64]] = []
        for c in np.unique(cc):
            sel = np.flatnonzero(cc == c)
            kept.append(sel[np.asarray(fnp.nms_bev(bb[sel], ss[sel], cfg.nms_iou), dtype=np.int64)])
        ki = np.concatenate(kept) if kept else np.zeros(0, np.int64)
        ki = ki[np.argsort(-ss[ki], kind="stable")][: cfg.max_detections]
        preds.append(BoxSet(bb[ki], cc[ki], cfg.classes, ss[ki], np.full(len(ki), Source.DETECTOR, np.int8)))
    return preds

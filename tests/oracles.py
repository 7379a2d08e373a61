"""Slow, independent numpy oracles for the fnp geometry kernels.

Written from the documented conventions (fnp/__init__.py, _core.pyi, docs/conventions.md), not
from the Rust code. Every oracle first rounds its array inputs to float32, because that is
what the kernels receive; geometry is then done in float64 unless the documented rule is
float32 (the points-in-box test, which reproduces OpenPCDet's float32 arithmetic).
"""

from __future__ import annotations

import numpy as np
import shapely

# Corner template in the box frame, OpenPCDet's order (see the fnp package docstring):
# bottom face 0-3 = (+,+) (+,-) (-,-) (-,+), then the top face 4-7 in the same order.
_SIGNS = np.array(
    [
        [1, 1, -1],
        [1, -1, -1],
        [-1, -1, -1],
        [-1, 1, -1],
        [1, 1, 1],
        [1, -1, 1],
        [-1, -1, 1],
        [-1, 1, 1],
    ],
    dtype=np.float64,
)

# The 6 faces of a box as corner cycles (each a closed quadrilateral).
_FACES = [(0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]


def f32(a) -> np.ndarray:
    """What a kernel sees: the array rounded to float32, back in float64."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def corners(boxes) -> np.ndarray:
    """(M, 7) -> (M, 8, 3) float64 corners."""
    b = f32(boxes).reshape(-1, 7)
    local = _SIGNS[None, :, :] * b[:, None, 3:6] * 0.5  # (M, 8, 3)
    c, s = np.cos(b[:, 6])[:, None], np.sin(b[:, 6])[:, None]
    x = local[..., 0] * c - local[..., 1] * s
    y = local[..., 0] * s + local[..., 1] * c
    return np.stack([x, y, local[..., 2]], axis=-1) + b[:, None, :3]


def _inside_masks(points, boxes, margin: float) -> np.ndarray:
    """(M, N) bool: OpenPCDet's rule, evaluated in float32 as its CUDA/CPU ops do.

    shift = p - c; x' = shift_x cos(h) + shift_y sin(h); y' = -shift_x sin(h) + shift_y cos(h);
    inside iff |z - cz| <= dz/2, |x'| < dx/2 + margin, |y'| < dy/2 + margin.
    """
    p = np.asarray(points, dtype=np.float32)[:, :3]
    b = np.asarray(boxes, dtype=np.float32).reshape(-1, 7)
    m32 = np.float32(margin)
    half = np.float32(2.0)
    out = np.zeros((len(b), len(p)), dtype=bool)
    for k, row in enumerate(b):
        cos = np.float32(np.cos(np.float64(row[6])))
        sin = np.float32(np.sin(np.float64(row[6])))
        sx = p[:, 0] - row[0]
        sy = p[:, 1] - row[1]
        lx = sx * cos + sy * sin
        ly = -(sx * sin) + sy * cos
        out[k] = (
            (np.abs(p[:, 2] - row[2]) <= row[5] / half)
            & (np.abs(lx) < row[3] / half + m32)
            & (np.abs(ly) < row[4] / half + m32)
        )
    return out


def points_in_boxes(points, boxes, margin: float = 0.0) -> np.ndarray:
    """(M,) int64 counts."""
    return _inside_masks(points, boxes, margin).sum(axis=1).astype(np.int64)


def points_in_boxes_indices(points, boxes, margin: float = 0.0):
    """CSR (offsets (M+1,), indices) of the points in each box."""
    return _csr([np.flatnonzero(m) for m in _inside_masks(points, boxes, margin)])


def _csr(lists) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.zeros(len(lists) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(x) for x in lists])
    idx = np.concatenate([np.asarray(x, np.int64) for x in lists]) if lists else np.zeros(0)
    return offsets, idx.astype(np.int64)


def homogeneous(xyz, P) -> np.ndarray:
    """(..., 3) float64 points -> (..., 3) ``P @ [x, y, z, 1]``, term by term (no BLAS)."""
    P = np.asarray(P, dtype=np.float64)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    return np.stack([P[i, 0] * x + P[i, 1] * y + P[i, 2] * z + P[i, 3] for i in range(3)], -1)


def project_points(points, P) -> np.ndarray:
    """(N, 3) float64 (u, v, depth); u = v = NaN where depth <= 0."""
    h = homogeneous(f32(points)[:, :3], P)
    w = h[:, 2]
    ok = w > 0
    out = np.full((len(h), 3), np.nan)
    out[ok, 0] = h[ok, 0] / w[ok]
    out[ok, 1] = h[ok, 1] / w[ok]
    out[:, 2] = w
    return out


def _rect_or_none(x1, y1, x2, y2):
    return [x1, y1, x2, y2] if (x2 > x1 and y2 > y1) else None


def project_box_clamp(corners8, P, width, height):
    """One box, the authors' variant: depth clamped to [1e-5, 1e5], u, v clamped to the image."""
    h = homogeneous(corners8, P)
    if np.all(h[:, 2] <= 0):
        return None
    w = np.clip(h[:, 2], 1e-5, 1e5)
    u = np.clip(h[:, 0] / w, 0, width)
    v = np.clip(h[:, 1] / w, 0, height)
    return _rect_or_none(u.min(), v.min(), u.max(), v.max())


def _clip_polygon_near(poly: np.ndarray, near: float) -> list[np.ndarray]:
    """Sutherland-Hodgman of one closed homogeneous polygon (k, 3) against w >= near."""
    out = []
    k = len(poly)
    for i in range(k):
        s, t = poly[i], poly[(i + 1) % k]
        if s[2] >= near:
            out.append(s)
        if (s[2] - near) * (t[2] - near) < 0:
            a = (near - s[2]) / (t[2] - s[2])
            out.append(s + a * (t - s))  # w is affine, so interpolate homogeneous coords
    return out


def project_box_clip(corners8, P, width, height, near):
    """One box: the polyhedron clipped at depth = near (face by face), vertices projected,
    rectangle clipped to the image; None when nothing is visible."""
    h = homogeneous(corners8, P)
    verts = []
    for face in _FACES:
        verts += _clip_polygon_near(h[list(face)], near)
    if not verts:
        return None
    v = np.array(verts)
    u, vv = v[:, 0] / v[:, 2], v[:, 1] / v[:, 2]
    x1, x2 = np.clip([u.min(), u.max()], 0, width)
    y1, y2 = np.clip([vv.min(), vv.max()], 0, height)
    return _rect_or_none(x1, y1, x2, y2)


def project_boxes(boxes, P, width, height, mode="clip", near=0.1):
    """(M, 4) float64 rects and (M,) bool visible; invisible rows are all zero."""
    cs = corners(boxes)
    rects = np.zeros((len(cs), 4))
    vis = np.zeros(len(cs), dtype=bool)
    for k, c in enumerate(cs):
        if mode == "clip":
            r = project_box_clip(c, P, width, height, near)
        else:
            r = project_box_clamp(c, P, width, height)
        if r is not None:
            rects[k], vis[k] = r, True
    return rects, vis


def crop_frustum(points, boxes2d, P, width, height, near=1e-5):
    """CSR of the points with depth > near, on the image, in the half-open 2D box."""
    h = homogeneous(f32(points)[:, :3], P)
    w = h[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = h[:, 0] / w, h[:, 1] / w
    on = (w > near) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    lists = []
    for x1, y1, x2, y2 in f32(boxes2d).reshape(-1, 4):
        lists.append(np.flatnonzero(on & (u >= x1) & (u < x2) & (v >= y1) & (v < y2)))
    return _csr(lists)


def iou_2d(a, b) -> np.ndarray:
    """(Ka, Kb) float64 IoU of [x1, y1, x2, y2] rectangles (no +1)."""
    a, b = f32(a).reshape(-1, 4), f32(b).reshape(-1, 4)
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(iw, 0, None) * np.clip(ih, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / (area_a[:, None] + area_b[None, :] - inter)


def footprints(boxes):
    """Shapely polygons of the BEV footprints (bottom face, x-y)."""
    return shapely.polygons(corners(boxes)[:, :4, :2])


def _bev_inter(a, b) -> np.ndarray:
    pa, pb = footprints(a), footprints(b)
    return shapely.area(shapely.intersection(pa[:, None], pb[None, :]))


def iou_bev(a, b) -> np.ndarray:
    """(Ma, Mb) float64 rotated BEV IoU via shapely."""
    a, b = f32(a).reshape(-1, 7), f32(b).reshape(-1, 7)
    inter = _bev_inter(a, b)
    area_a, area_b = a[:, 3] * a[:, 4], b[:, 3] * b[:, 4]
    return inter / (area_a[:, None] + area_b[None, :] - inter)


def iou_3d(a, b) -> np.ndarray:
    """(Ma, Mb) float64 3D IoU = BEV intersection x height overlap / union of volumes."""
    a, b = f32(a).reshape(-1, 7), f32(b).reshape(-1, 7)
    inter_bev = _bev_inter(a, b)
    lo = np.maximum((a[:, 2] - a[:, 5] / 2)[:, None], (b[:, 2] - b[:, 5] / 2)[None, :])
    hi = np.minimum((a[:, 2] + a[:, 5] / 2)[:, None], (b[:, 2] + b[:, 5] / 2)[None, :])
    inter = inter_bev * np.clip(hi - lo, 0, None)
    va, vb = a[:, 3] * a[:, 4] * a[:, 5], b[:, 3] * b[:, 4] * b[:, 5]
    return inter / (va[:, None] + vb[None, :] - inter)


def nms(iou_matrix: np.ndarray, scores, threshold: float) -> np.ndarray:
    """Greedy NMS from a full IoU matrix: descending score, ties by lower index, suppress
    when IoU with a kept item is > threshold."""
    s = np.asarray(scores, dtype=np.float32).astype(np.float64)
    order = np.argsort(-s, kind="stable")
    kept: list[int] = []
    for i in order:
        if all(iou_matrix[k, i] <= threshold for k in kept):
            kept.append(int(i))
    return np.array(kept, dtype=np.int64)


def crop_frustum_ambiguous(points, boxes2d, P, width, height, near=1e-5, tol_px=1e-3):
    """(K, N) bool: points whose in/out decision for box k is within rounding of a boundary
    (u or v within tol_px of a box or image edge, depth within 1e-6 relative of near), where
    a float32 and a float64 implementation may legitimately disagree."""
    h = homogeneous(f32(points)[:, :3], P)
    w = h[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = h[:, 0] / w, h[:, 1] / w
    tol_u = tol_px + 1e-6 * np.abs(u)
    tol_v = tol_px + 1e-6 * np.abs(v)
    front = w > 0
    near_band = np.abs(w - near) <= 1e-6 * np.maximum(1.0, np.abs(w))

    def close(x, edge, tol):
        return front & (np.abs(x - edge) <= tol)

    img = close(u, 0, tol_u) | close(u, width, tol_u) | close(v, 0, tol_v) | close(v, height, tol_v)
    out = []
    for x1, y1, x2, y2 in f32(boxes2d).reshape(-1, 4):
        box = close(u, x1, tol_u) | close(u, x2, tol_u) | close(v, y1, tol_v) | close(v, y2, tol_v)
        out.append(near_band | img | box)
    return np.array(out, dtype=bool).reshape(len(out), len(w))

"""Plain numpy reference kernels (and shapely's, when installed) that fnp is checked and timed against.

* `boxes_to_corners`: (N, 7) OpenPCDet boxes -> (N, 8, 3) corners.
* `points_in_boxes_count_numpy`: OpenPCDet's inside rule (centre z, ``|dz| <= dz/2``,
  x/y margin 0.01 m), counts per box, chunked so no (M, N) mask is kept.
* `project_rects_numpy` / `iou2d_paired_numpy` / `project_iou_numpy`: the authors'
  projected-box IoU (depth clamped to 1e-5, corners clamped to the image).
* `bev_iou_numpy` / `iou3d_numpy`: all-pairs rotated BEV / 3D IoU in float64.
* `frustum_crop_numpy`: the points whose projection falls in each 2D box.
* `shapely_refs`: shapely all-pairs / STRtree BEV and 3D IoU (imports shapely lazily).

These are the references of docs/performance.md section 4; their outputs are the ground
truth of benches/bench_kernels.py and tests/test_seek_parity.py, so change none of them.
"""

from __future__ import annotations

import numpy as np

F32 = np.float32

BOX_TEMPLATE = np.array([[1, 1, -1], [1, -1, -1], [-1, -1, -1], [-1, 1, -1],
                         [1, 1, 1], [1, -1, 1], [-1, -1, 1], [-1, 1, 1]],
                        dtype=F32) / 2


def boxes_to_corners(boxes: np.ndarray) -> np.ndarray:
    """(N, 7) -> (N, 8, 3); heading rotates about +z (counter-clockwise)."""
    boxes = np.asarray(boxes)
    local = boxes[:, None, 3:6] * BOX_TEMPLATE[None]
    c, s = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    x = local[..., 0] * c - local[..., 1] * s
    y = local[..., 0] * s + local[..., 1] * c
    return np.stack([x, y, local[..., 2]], axis=-1) + boxes[:, None, 0:3]


def points_in_boxes_count_numpy(pts, boxes, margin=1e-2, chunk_elems=1 << 20):
    """counts[m] = #points inside box m.  inside: |z-cz| <= dz/2,
    |lx| < dx/2 + margin, |ly| < dy/2 + margin (lx, ly in the box frame)."""
    pts = np.asarray(pts, F32)
    boxes = np.asarray(boxes, F32)
    n, m = len(pts), len(boxes)
    out = np.zeros(m, np.int64)
    if n == 0 or m == 0:
        return out
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    cs, sn = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    hx = boxes[:, 3] / 2 + F32(margin)
    hy = boxes[:, 4] / 2 + F32(margin)
    hz = boxes[:, 5] / 2
    step = max(1, chunk_elems // n)
    for a in range(0, m, step):
        s = slice(a, a + step)
        dx = x[None, :] - boxes[s, 0:1]
        dy = y[None, :] - boxes[s, 1:2]
        dz = np.abs(z[None, :] - boxes[s, 2:3])
        lx = np.abs(dx * cs[s, None] + dy * sn[s, None])
        ly = np.abs(dy * cs[s, None] - dx * sn[s, None])
        inside = (lx < hx[s, None]) & (ly < hy[s, None]) & (dz <= hz[s, None])
        out[s] = np.count_nonzero(inside, axis=1)
    return out


def project_rects_numpy(boxes, P, width, height):
    """3D boxes -> enclosing rectangle of their 8 projected corners, clamped
    to the image (corners behind the camera use depth clamped to 1e-5)."""
    corners = boxes_to_corners(np.asarray(boxes, F32))          # (N, 8, 3)
    P = np.asarray(P, F32)
    uvw = corners @ P[:, :3].T + P[:, 3]
    w = np.clip(uvw[..., 2], 1e-5, 1e5)
    u = np.clip(uvw[..., 0] / w, 0, width)
    v = np.clip(uvw[..., 1] / w, 0, height)
    return np.stack([u.min(1), v.min(1), u.max(1), v.max(1)], axis=1)


def iou2d_paired_numpy(a, b):
    """IoU of rectangle a[i] with b[i] (or with a single rectangle b)."""
    b = np.broadcast_to(b, a.shape)
    iw = np.clip(np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0, None)
    inter = iw * ih
    ua = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    ub = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(ua + ub - inter, 1e-8)


def project_iou_numpy(boxes, P, width, height, targets):
    return iou2d_paired_numpy(project_rects_numpy(boxes, P, width, height), targets)


def _bev_corners(b):
    c = boxes_to_corners(b)[:, :4, :2]        # (N, 4, 2) counter-clockwise
    return c


def bev_overlap_numpy(a, b, chunk_pairs=1 << 15):
    """all-pairs rotated-rectangle intersection area (Na, Nb), vectorised:
    candidate vertices = corners of each inside the other + 16 edge/edge
    intersections; sort by angle about their mean; shoelace."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    na, nb = len(a), len(b)
    ca, cb = _bev_corners(a), _bev_corners(b)
    out = np.zeros(na * nb)
    ia_all = np.repeat(np.arange(na), nb)
    ib_all = np.tile(np.arange(nb), na)
    # cheap reject by circumscribed circles
    ra = 0.5 * np.hypot(a[:, 3], a[:, 4])
    rb = 0.5 * np.hypot(b[:, 3], b[:, 4])
    d2 = (a[:, None, 0] - b[None, :, 0]) ** 2 + (a[:, None, 1] - b[None, :, 1]) ** 2
    near = (d2 < (ra[:, None] + rb[None, :]) ** 2).ravel()
    sel_all = np.nonzero(near)[0]
    for s0 in range(0, len(sel_all), chunk_pairs):
        sel = sel_all[s0:s0 + chunk_pairs]
        A, B = ca[ia_all[sel]], cb[ib_all[sel]]               # (P, 4, 2)
        ba, bb = a[ia_all[sel]], b[ib_all[sel]]
        verts = [A, B]
        valid = [_in_rect(A, bb), _in_rect(B, ba)]
        # edge intersections
        p, r = A, np.roll(A, -1, axis=1) - A                  # (P, 4, 2)
        q, s = B, np.roll(B, -1, axis=1) - B
        p, r = p[:, :, None], r[:, :, None]
        q, s = q[:, None], s[:, None]
        rxs = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]   # (P, 4, 4)
        qp = q - p
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (qp[..., 0] * s[..., 1] - qp[..., 1] * s[..., 0]) / rxs
            u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / rxs
        ok = (np.abs(rxs) > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
        X = p + t[..., None] * r                              # (P, 4, 4, 2)
        verts.append(X.reshape(len(sel), 16, 2))
        valid.append(ok.reshape(len(sel), 16))
        V = np.concatenate(verts, axis=1)                     # (P, 24, 2)
        M = np.concatenate(valid, axis=1)                     # (P, 24)
        cnt = M.sum(1)
        ctr = (V * M[..., None]).sum(1) / np.maximum(cnt, 1)[:, None]
        ang = np.arctan2(V[..., 1] - ctr[:, None, 1], V[..., 0] - ctr[:, None, 0])
        ang = np.where(M, ang, np.inf)
        order = np.argsort(ang, axis=1)
        V = np.take_along_axis(V, order[..., None], axis=1)
        M = np.take_along_axis(M, order, axis=1)
        V = np.where(M[..., None], V, V[:, :1])               # pad with v0
        Vn = np.roll(V, -1, axis=1)
        area = 0.5 * np.abs((V[..., 0] * Vn[..., 1] - Vn[..., 0] * V[..., 1]).sum(1))
        out[sel] = np.where(cnt >= 3, area, 0.0)
    return out.reshape(na, nb)


def _in_rect(pts, box):
    """pts (P, k, 2) inside rotated rect box (P, 7)?  (closed, eps 1e-6)"""
    c, s = np.cos(box[:, 6])[:, None], np.sin(box[:, 6])[:, None]
    dx = pts[..., 0] - box[:, None, 0]
    dy = pts[..., 1] - box[:, None, 1]
    lx = dx * c + dy * s
    ly = -dx * s + dy * c
    return (np.abs(lx) <= box[:, None, 3] / 2 + 1e-6) & (np.abs(ly) <= box[:, None, 4] / 2 + 1e-6)


def bev_iou_numpy(a, b):
    inter = bev_overlap_numpy(a, b)
    sa = (a[:, 3] * a[:, 4]).astype(np.float64)[:, None]
    sb = (b[:, 3] * b[:, 4]).astype(np.float64)[None]
    return inter / np.maximum(sa + sb - inter, 1e-8)


def iou3d_from_bev_overlap(a, b, inter_bev):
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    top = np.minimum(a[:, None, 2] + a[:, None, 5] / 2, b[None, :, 2] + b[None, :, 5] / 2)
    bot = np.maximum(a[:, None, 2] - a[:, None, 5] / 2, b[None, :, 2] - b[None, :, 5] / 2)
    inter = inter_bev * np.clip(top - bot, 0, None)
    va = (a[:, 3] * a[:, 4] * a[:, 5])[:, None]
    vb = (b[:, 3] * b[:, 4] * b[:, 5])[None]
    return inter / np.maximum(va + vb - inter, 1e-6)


def iou3d_numpy(a, b):
    return iou3d_from_bev_overlap(a, b, bev_overlap_numpy(a, b))


def frustum_crop_numpy(points, cams, boxes2d, box_cam):
    """For every 2D box: indices of the points whose projection falls in
    [x1, x2) x [y1, y2) with positive depth, and their camera depths."""
    out = [None] * len(boxes2d)
    pts = np.asarray(points, F32)
    for ci, cam in enumerate(cams):
        bidx = np.nonzero(box_cam == ci)[0]
        if not len(bidx):
            continue
        P = cam.P.astype(F32)
        uvw = pts @ P[:, :3].T + P[:, 3]
        dep = uvw[:, 2]
        front = dep > 1e-5
        fi = np.nonzero(front)[0]
        dep_f = dep[fi]
        u = uvw[fi, 0] / dep_f
        v = uvw[fi, 1] / dep_f
        for bi in bidx:
            x1, y1, x2, y2 = boxes2d[bi]
            m = (u >= x1) & (u < x2) & (v >= y1) & (v < y2)
            sel = np.nonzero(m)[0]
            out[bi] = (fi[sel], dep_f[sel])
    return out


# --------------------------------------------------------------------------
# greedy box seeker (straightforward numpy)


def shapely_refs():
    import shapely
    from shapely import STRtree

    def polys(b):
        return shapely.polygons(_bev_corners(np.asarray(b, np.float64)))

    def overlap_allpairs(a, b):
        pa, pb = polys(a), polys(b)
        return shapely.area(shapely.intersection(pa[:, None], pb[None, :]))

    def overlap_strtree(a, b):
        pa, pb = polys(a), polys(b)
        tree = STRtree(pb)
        ia, ib = tree.query(pa, predicate="intersects")
        out = np.zeros((len(a), len(b)))
        out[ia, ib] = shapely.area(shapely.intersection(pa[ia], pb[ib]))
        return out

    def to_iou(fn):
        def iou(a, b):
            inter = fn(a, b)
            sa = (a[:, 3] * a[:, 4]).astype(np.float64)[:, None]
            sb = (b[:, 3] * b[:, 4]).astype(np.float64)[None]
            return inter / np.maximum(sa + sb - inter, 1e-8)
        return iou

    return dict(bev_allpairs=to_iou(overlap_allpairs), bev_strtree=to_iou(overlap_strtree),
                iou3d_strtree=lambda a, b: iou3d_from_bev_overlap(a, b, overlap_strtree(a, b)))

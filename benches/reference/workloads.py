"""The synthetic workloads of docs/performance.md section 3: frames and kernel inputs.

Deterministic: the same `FrameSpec` gives bit-identical arrays (numpy PCG64 streams
``[seed, 1]`` scene, ``[seed, 2]`` detections, ``[seed, 3, n_points]`` rays). The LiDAR
returns are ray casts against the ground, the placed objects and 2-degree background wall
sectors, so density falls with range and frustums hold occluders, ground and background.

Frames: ``make_frame("nusc10" | "nusc1" | "kitti")``; kernel inputs: `make_pib_inputs`,
`make_bev_boxes`, `make_proj_inputs`. The fingerprints of docs/performance.md section 3.4
(e.g. the float64 sum of the points) are checked in tests/test_seek_parity.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .kernels import F32, boxes_to_corners, project_rects_numpy

# public mean object sizes (dx=length, dy=width, dz=height), metres
NUSC_CLASSES = ["car", "truck", "construction_vehicle", "bus", "trailer",
                "barrier", "motorcycle", "bicycle", "pedestrian", "traffic_cone"]
NUSC_ANCHORS = np.array([
    [4.63, 1.97, 1.74], [6.93, 2.51, 2.84], [6.37, 2.85, 3.19],
    [10.5, 2.94, 3.47], [12.29, 2.90, 3.87], [0.50, 2.53, 0.98],
    [2.11, 0.77, 1.47], [1.70, 0.60, 1.28], [0.73, 0.67, 1.77],
    [0.41, 0.41, 1.07]], dtype=F32)
NUSC_CLASS_P = np.array([0.42, 0.08, 0.02, 0.02, 0.02, 0.12, 0.03, 0.03,
                         0.18, 0.08])
KITTI_CLASSES = ["car", "pedestrian", "cyclist"]
KITTI_ANCHORS = np.array([[3.9, 1.6, 1.56], [0.8, 0.6, 1.73],
                          [1.76, 0.6, 1.73]], dtype=F32)
KITTI_CLASS_P = np.array([0.75, 0.17, 0.08])


@dataclass(frozen=True)
class FrameSpec:
    name: str
    n_points: int          # exact number of LiDAR returns in the frame
    n_sweeps: int          # sweeps aggregated (ego moves 0.25 m per sweep)
    beams: int             # LiDAR beams
    elev_deg: tuple        # (lowest, highest) beam elevation, degrees
    sensor_height: float   # LiDAR height above ground, metres
    max_range: float       # returns beyond this are dropped
    cams: str              # 'nusc6' or 'kitti1'
    n_boxes2d: int         # 2D detections per frame
    n_objects: int         # objects placed in the scene (before top-up)
    obj_range: tuple       # (min, max) object distance from the sensor
    wall_range: tuple      # (min, max) background wall distance (2-degree sectors)
    min_visible: float     # detections need this unoccluded fraction of their box
    seed: int


NUSC10 = FrameSpec("nusc10", 300_000, 10, 32, (-30.67, 10.67), 1.84, 70.0,
                   "nusc6", 40, 90, (6.0, 50.0), (15.0, 60.0), 0.4, 0)
NUSC1 = FrameSpec("nusc1", 35_000, 1, 32, (-30.67, 10.67), 1.84, 70.0,
                  "nusc6", 40, 90, (6.0, 50.0), (15.0, 60.0), 0.4, 0)
KITTI = FrameSpec("kitti", 120_000, 1, 64, (-24.8, 2.0), 1.73, 80.0,
                  "kitti1", 15, 30, (8.0, 60.0), (25.0, 80.0), 0.25, 0)
FRAMES = {f.name: f for f in (NUSC10, NUSC1, KITTI)}


@dataclass
class Camera:
    name: str
    K: np.ndarray        # 3x3
    R: np.ndarray        # 3x3, lidar -> camera rotation
    c: np.ndarray        # camera centre in the lidar frame
    width: int
    height: int

    @property
    def P(self) -> np.ndarray:  # 3x4 lidar -> image (homogeneous)
        Rt = np.concatenate([self.R, (-self.R @ self.c)[:, None]], axis=1)
        return (self.K @ Rt).astype(np.float64)

    def unproject(self, u, v, d) -> np.ndarray:
        """pixel (u, v) at camera depth d -> lidar xyz; broadcasts."""
        u, v, d = np.broadcast_arrays(np.asarray(u, np.float64),
                                      np.asarray(v, np.float64),
                                      np.asarray(d, np.float64))
        pix = np.stack([u * d, v * d, d], axis=-1)
        pc = pix @ np.linalg.inv(self.K).T
        return pc @ self.R + self.c       # R^T pc + c


def _cam_rotation(yaw: float) -> np.ndarray:
    """camera looks along (cos yaw, sin yaw, 0); x right, y down, z forward."""
    f = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    r = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    d = np.array([0.0, 0.0, -1.0])
    return np.stack([r, d, f])


def make_cameras(kind: str) -> list:
    cams = []
    if kind == "nusc6":
        spec = [("CAM_FRONT", 0.0, 1266.4), ("CAM_FRONT_RIGHT", -55.0, 1266.4),
                ("CAM_BACK_RIGHT", -110.0, 1266.4), ("CAM_BACK", 180.0, 809.2),
                ("CAM_BACK_LEFT", 110.0, 1266.4), ("CAM_FRONT_LEFT", 55.0, 1266.4)]
        for name, yaw_deg, f in spec:
            yaw = math.radians(yaw_deg)
            K = np.array([[f, 0, 800.0], [0, f, 450.0], [0, 0, 1]])
            c = np.array([0.5 * math.cos(yaw), 0.5 * math.sin(yaw), -0.3])
            cams.append(Camera(name, K, _cam_rotation(yaw), c, 1600, 900))
    elif kind == "kitti1":
        K = np.array([[721.54, 0, 609.56], [0, 721.54, 172.85], [0, 0, 1]])
        cams.append(Camera("CAM2", K, _cam_rotation(0.0),
                           np.array([0.27, 0.0, -0.08]), 1242, 375))
    else:
        raise ValueError(kind)
    return cams


@dataclass
class Frame:
    spec: FrameSpec
    points: np.ndarray      # (N, 3) float32, lidar frame
    objects: np.ndarray     # (M, 7) float32 [x, y, z, dx, dy, dz, heading]
    obj_cls: np.ndarray     # (M,) int
    cams: list
    boxes2d: np.ndarray     # (B, 4) float32 x1, y1, x2, y2 (pixels)
    box_cam: np.ndarray     # (B,) int camera index
    box_cls: np.ndarray     # (B,) int class index
    box_obj: np.ndarray     # (B,) int object the detection came from
    anchors: np.ndarray     # (C, 3) class mean sizes



N_SECTORS = 180   # background walls: 2-degree sectors around the sensor


@dataclass
class Scene:
    objects: np.ndarray    # (M, 7) float64
    wall_r: np.ndarray     # (N_SECTORS,) wall distance from the sensor origin
    wall_h: np.ndarray     # (N_SECTORS,) wall height above ground
    ground_z: float


def _place_objects(rng, spec, anchors, class_p, n, existing, wall_r):
    objs, cls = [], []
    tries = 0
    while len(objs) < n and tries < 200 * n:
        tries += 1
        k = rng.choice(len(anchors), p=class_p)
        size = anchors[k] * rng.uniform(0.85, 1.15, 3)
        r = rng.uniform(*spec.obj_range)
        if spec.cams == "kitti1":   # KITTI objects are labelled in front only
            az = rng.uniform(-0.75, 0.75)
        else:
            az = rng.uniform(-math.pi, math.pi)
        rad = 0.5 * math.hypot(size[0], size[1])
        sec = int((az + math.pi) / (2 * math.pi) * N_SECTORS) % N_SECTORS
        if r + rad > wall_r[sec] - 0.5:            # not inside the buildings
            continue
        x, y = r * math.cos(az), r * math.sin(az)
        ok = True
        for o in existing + objs:
            if math.hypot(o[0] - x, o[1] - y) < rad + 0.5 * math.hypot(o[3], o[4]) + 0.3:
                ok = False
                break
        if not ok:
            continue
        z = -spec.sensor_height + size[2] / 2
        objs.append([x, y, z, size[0], size[1], size[2],
                     rng.uniform(-math.pi, math.pi)])
        cls.append(k)
    return objs, cls


def _cast(scene: Scene, origin, d):
    """First hit of rays origin + t*d (d unit, (R, 3)).  Returns (t, hit)
    with hit = object index, -1 ground, -2 wall, -3 nothing."""
    origin = np.asarray(origin, np.float64)
    t = np.full(len(d), np.inf)
    hit = np.full(len(d), -3, np.int64)
    az = np.arctan2(d[:, 1], d[:, 0])
    down = d[:, 2] < -1e-6
    t[down] = (scene.ground_z - origin[2]) / d[down, 2]
    hit[down] = -1
    # walls: vertical cylinder sectors (distance measured from the ray origin)
    sec = ((az + math.pi) / (2 * math.pi) * N_SECTORS).astype(np.int64) % N_SECTORS
    dxy = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
    tw = scene.wall_r[sec] / np.maximum(dxy, 1e-9)
    zw = origin[2] + tw * d[:, 2]
    hw = (zw >= scene.ground_z) & (zw <= scene.ground_z + scene.wall_h[sec]) & (tw < t)
    t[hw] = tw[hw]
    hit[hw] = -2
    obj = scene.objects
    for j in range(len(obj)):
        cx, cy, cz, lx, ly, lz, h = obj[j]
        ox, oy = cx - origin[0], cy - origin[1]
        dist = math.hypot(ox, oy)
        rad = 0.5 * math.sqrt(lx * lx + ly * ly + lz * lz)
        half = (math.asin(min(1.0, rad / dist)) if dist > rad else math.pi) + 1e-3
        daz = np.abs((az - math.atan2(oy, ox) + math.pi) % (2 * math.pi) - math.pi)
        sel = np.nonzero(daz < half)[0]
        if not len(sel):
            continue
        ch, sh = math.cos(h), math.sin(h)
        o_l = np.array([(origin[0] - cx) * ch + (origin[1] - cy) * sh,
                        -(origin[0] - cx) * sh + (origin[1] - cy) * ch,
                        origin[2] - cz])
        ds = d[sel]
        d_l = np.stack([ds[:, 0] * ch + ds[:, 1] * sh,
                        -ds[:, 0] * sh + ds[:, 1] * ch, ds[:, 2]], 1)
        ext = np.array([lx, ly, lz]) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d_l
            t1 = (-ext - o_l) * inv
            t2 = (ext - o_l) * inv
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        tt = np.where(tmin > 0, tmin, tmax)
        upd = (tmax >= tmin) & (tmax > 0) & (tt < t[sel])
        t[sel[upd]] = tt[upd]
        hit[sel[upd]] = j
    return t, hit


def _raycast_lidar(rng, spec, scene, n_target):
    """Cast LiDAR rays; returns exactly n_target points (float32)."""
    n_sweeps = spec.n_sweeps
    per_sweep = [n_target // n_sweeps + (1 if i < n_target % n_sweeps else 0)
                 for i in range(n_sweeps)]
    elev = np.radians(np.linspace(spec.elev_deg[0], spec.elev_deg[1], spec.beams))
    pts_all = []
    for s in range(n_sweeps):
        origin = np.array([-0.25 * s, 0.0, 0.0])   # ego moved forward since
        n_want = per_sweep[s]
        oversample = 1.7
        while True:
            n_az = int(math.ceil(oversample * n_want / spec.beams))
            az = np.linspace(-math.pi, math.pi, n_az, endpoint=False)
            az = az + rng.uniform(0, 2 * math.pi / n_az)      # sweep phase
            A, E = np.meshgrid(az, elev, indexing="ij")
            A = A.ravel() + rng.normal(0, 1e-4, A.size)
            E = E.ravel() + rng.normal(0, 1e-4, E.size)
            d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], 1)
            t, _ = _cast(scene, origin, d)
            valid = np.isfinite(t) & (t < spec.max_range) & (t > 1.0)
            idx = np.nonzero(valid)[0]
            if len(idx) >= n_want:
                break
            oversample *= 1.3
        idx = np.sort(rng.choice(idx, n_want, replace=False))
        tr = t[idx] + rng.normal(0, 0.02, len(idx))
        pts_all.append(origin + d[idx] * tr[:, None])
    return np.ascontiguousarray(np.concatenate(pts_all), dtype=F32)


def _detections(spec, cams, scene, min_visible=0.4, grid=6):
    """(object, camera, rect) for every object whose centre projects into a
    camera, whose clipped rectangle keeps >= 30% of its area and >= 8 px, and
    of which >= min_visible of a grid x grid sample of camera rays through
    its rectangle hit it first (no occlusion by other objects or walls)."""
    cand = []
    for j, o in enumerate(scene.objects):
        corners = boxes_to_corners(np.asarray([o], F32))[0].astype(np.float64)
        for ci, cam in enumerate(cams):
            P = cam.P
            uvw = corners @ P[:, :3].T + P[:, 3]
            ctr = np.asarray(o[:3], np.float64) @ P[:, :3].T + P[:, 3]
            if ctr[2] < 1.0 or (uvw[:, 2] < 0.1).any():
                continue
            u, v = uvw[:, 0] / uvw[:, 2], uvw[:, 1] / uvw[:, 2]
            cu, cv = ctr[0] / ctr[2], ctr[1] / ctr[2]
            if not (0 <= cu < cam.width and 0 <= cv < cam.height):
                continue
            x1, y1, x2, y2 = u.min(), v.min(), u.max(), v.max()
            area = (x2 - x1) * (y2 - y1)
            cx1, cy1 = max(x1, 0), max(y1, 0)
            cx2, cy2 = min(x2, cam.width), min(y2, cam.height)
            carea = max(cx2 - cx1, 0) * max(cy2 - cy1, 0)
            if carea < 0.3 * area or (cx2 - cx1) < 8 or (cy2 - cy1) < 8:
                continue
            gu = cx1 + (np.arange(grid) + 0.5) / grid * (cx2 - cx1)
            gv = cy1 + (np.arange(grid) + 0.5) / grid * (cy2 - cy1)
            GU, GV = np.meshgrid(gu, gv)
            far = cam.unproject(GU.ravel(), GV.ravel(), 1.0) - cam.c
            far /= np.linalg.norm(far, axis=1, keepdims=True)
            _, hit = _cast(scene, cam.c, far)
            if (hit == j).mean() < min_visible:
                continue
            cand.append((j, ci, (cx1, cy1, cx2, cy2)))
    return cand


def make_frame(spec: FrameSpec | str) -> Frame:
    """Deterministic synthetic frame (same spec -> identical arrays).  Frames
    that differ only in n_points / n_sweeps share objects and detections."""
    if isinstance(spec, str):
        spec = FRAMES[spec]
    rng_scene = np.random.default_rng([spec.seed, 1])
    rng_det = np.random.default_rng([spec.seed, 2])
    rng_ray = np.random.default_rng([spec.seed, 3, spec.n_points])
    cams = make_cameras(spec.cams)
    if spec.cams == "kitti1":
        anchors, class_p = KITTI_ANCHORS, KITTI_CLASS_P
    else:
        anchors, class_p = NUSC_ANCHORS, NUSC_CLASS_P
    wall_r = rng_scene.uniform(*spec.wall_range, N_SECTORS)
    wall_h = rng_scene.uniform(3.0, 12.0, N_SECTORS)
    objs, cls = _place_objects(rng_scene, spec, anchors, class_p, spec.n_objects, [], wall_r)
    scene = Scene(np.asarray(objs, np.float64), wall_r, wall_h, -spec.sensor_height)
    cand = _detections(spec, cams, scene, spec.min_visible)
    rounds = 0
    while len(cand) < spec.n_boxes2d:     # top up until enough detections
        rounds += 1
        if rounds > 30:
            raise RuntimeError(f"{spec.name}: only {len(cand)} visible objects")
        o2, c2 = _place_objects(rng_scene, spec, anchors, class_p, 10, objs, wall_r)
        objs += o2
        cls += c2
        scene = Scene(np.asarray(objs, np.float64), wall_r, wall_h, -spec.sensor_height)
        cand = _detections(spec, cams, scene, spec.min_visible)
    pick = np.sort(rng_det.choice(len(cand), spec.n_boxes2d, replace=False))
    boxes, bcam, bcls, bobj = [], [], [], []
    for i in pick:
        j, ci, (x1, y1, x2, y2) = cand[i]
        w, h = x2 - x1, y2 - y1
        jit = rng_det.normal(0, 0.03, 4) * np.array([w, h, w, h])   # detector noise
        cam = cams[ci]
        b = np.array([x1, y1, x2, y2]) + jit
        b[[0, 2]] = np.clip(b[[0, 2]], 0, cam.width)
        b[[1, 3]] = np.clip(b[[1, 3]], 0, cam.height)
        boxes.append(b)
        bcam.append(ci)
        bcls.append(cls[j])
        bobj.append(j)
    points = _raycast_lidar(rng_ray, spec, scene, spec.n_points)
    order = np.argsort(np.array(bcam), kind="stable")   # group boxes by camera
    return Frame(spec, points, np.asarray(objs, F32), np.asarray(cls), cams,
                 np.asarray(boxes, F32)[order], np.asarray(bcam)[order],
                 np.asarray(bcls)[order], np.asarray(bobj)[order], anchors)


# synthetic kernel inputs ---------------------------------------------------

def make_pib_inputs(kind: str, seed: int = 1):
    """points-in-boxes inputs.
    'frustum': 8192 points in a 10x10x4 m region, 600 candidate boxes
               (car anchor, 10 centres x 5 scales x 12 headings) inside it.
    'cloud':   the nusc10 frame's 300k points x its first 40 objects.
    """
    rng = np.random.default_rng(seed)
    if kind == "frustum":
        pts = np.empty((8192, 3), F32)
        pts[:, 0] = rng.uniform(15, 25, 8192)
        pts[:, 1] = rng.uniform(-5, 5, 8192)
        pts[:, 2] = rng.uniform(-1.84, 2.16, 8192)
        ctr = np.stack([np.linspace(17, 23, 10), np.linspace(-1, 1, 10),
                        np.full(10, -1.0)], 1)
        boxes = []
        for c in ctr:
            for s in np.linspace(0.957, 1.2, 5):
                for h in np.linspace(0, np.pi, 12, endpoint=False):
                    boxes.append([*c, *(NUSC_ANCHORS[0] * s), h])
        return np.ascontiguousarray(pts), np.asarray(boxes, F32)
    if kind == "cloud":
        fr = make_frame(NUSC10)
        return fr.points, np.ascontiguousarray(fr.objects[:40])
    raise ValueError(kind)


def make_bev_boxes(kind: str, n: int = 500, seed: int = 2):
    """'dense': n boxes in a 8x8 m patch (candidate-like, heavy overlap);
    'scene': n boxes over 100x100 m (detections-like, few overlaps)."""
    rng = np.random.default_rng(seed)
    ext = 8.0 if kind == "dense" else 100.0
    b = np.empty((n, 7), F32)
    b[:, 0:2] = rng.uniform(-ext / 2, ext / 2, (n, 2))
    b[:, 2] = rng.uniform(-1.2, -0.6, n)
    b[:, 3:6] = NUSC_ANCHORS[0] * rng.uniform(0.6, 1.4, (n, 3))
    b[:, 6] = rng.uniform(-np.pi, np.pi, n)
    return b


def make_proj_inputs(n: int = 100_000, seed: int = 3):
    """n 3D boxes in front of CAM_FRONT with one target 2D box each."""
    rng = np.random.default_rng(seed)
    cam = make_cameras("nusc6")[0]
    b = np.empty((n, 7), F32)
    r = rng.uniform(5, 50, n)
    az = rng.uniform(-0.5, 0.5, n)
    b[:, 0], b[:, 1] = r * np.cos(az), r * np.sin(az)
    b[:, 3:6] = NUSC_ANCHORS[0] * rng.uniform(0.9, 1.1, (n, 3))
    b[:, 2] = -1.84 + b[:, 5] / 2
    b[:, 6] = rng.uniform(0, np.pi, n)
    rect = project_rects_numpy(b, cam.P, cam.width, cam.height)
    tgt = (rect + rng.normal(0, 10, rect.shape)).astype(F32)
    return b, cam, tgt


# --------------------------------------------------------------------------
# numpy reference kernels

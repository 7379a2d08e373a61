"""Pictures of frames, GT and found boxes, with Pillow only (no matplotlib).

Pure functions that return ``PIL.Image.Image`` objects; saving is the caller's
job (``img.save("x.png")``). Pillow is imported when a function runs, so
``import fnp.viz`` works without it.

* `bev_image`: bird's-eye view, x (forward) up the picture, y (left) to the
  left. LiDAR points coloured by height, range rings every 10 m, GT boxes in
  green (``highlight`` classes bright, the rest dim), found boxes per method in
  the colours of `METHOD_COLOURS`, each box with a tick from its centre to its
  front face (the heading), and a legend.
* `camera_image`: the sim has no images, so the canvas is a dark grey image of
  the camera's size; LiDAR points projected with `fnp.project_points` and
  coloured by depth (near = red, far = blue), GT and found 3D boxes drawn as
  projected wireframes (`fnp.box_corners` and ``calib.lidar_to_image``, edges
  clipped at a near plane), and the 2D detections as white rectangles with
  their label and score.

Boxes are (M, 7) ``[x, y, z, dx, dy, dz, heading]`` LiDAR boxes (metres).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import fnp
from fnp.calib import Calib

if TYPE_CHECKING:
    from PIL import Image, ImageDraw, ImageFont

__all__ = ["GT_COLOUR", "METHOD_COLOURS", "bev_image", "camera_image", "colour_ramp"]

RGB = tuple[int, int, int]

GT_COLOUR: RGB = (60, 230, 60)
GT_DIM: RGB = (40, 110, 40)
#: outline colour per method name (others get `_EXTRA` in order).
METHOD_COLOURS: dict[str, RGB] = {
    "fixed": (255, 150, 20),
    "reference": (235, 60, 200),
    "cluster": (40, 200, 255),
}
_EXTRA: tuple[RGB, ...] = ((255, 240, 60), (255, 80, 80), (160, 120, 255))
_BG: RGB = (18, 18, 22)

# a turbo-like ramp: blue -> cyan -> green -> yellow -> red
_RAMP = np.array([[48, 18, 59], [40, 120, 240], [30, 200, 200], [110, 240, 90],
                  [240, 220, 40], [250, 120, 20], [180, 20, 10]], np.float64)


def colour_ramp(t: ArrayLike) -> NDArray[np.uint8]:
    """(N,) values in [0, 1] -> (N, 3) uint8 RGB, blue (0) to red (1); clipped."""
    x = np.clip(np.nan_to_num(np.asarray(t, np.float64), nan=0.0), 0.0, 1.0) * (len(_RAMP) - 1)
    i = np.minimum(x.astype(np.int64), len(_RAMP) - 2)
    f = (x - i)[:, None]
    return np.asarray((_RAMP[i] * (1 - f) + _RAMP[i + 1] * f).round(), np.uint8)


def _pil() -> tuple[Any, Any, Any]:
    try:
        from PIL import Image, ImageDraw, ImageFont
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("fnp.viz needs Pillow (pip install pillow)") from e
    return Image, ImageDraw, ImageFont


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    _, _, font = _pil()
    try:
        return font.load_default(size=size)  # Pillow >= 10.1
    except TypeError:  # pragma: no cover - old Pillow
        return font.load_default()


def _method_colours(names: Sequence[str]) -> dict[str, RGB]:
    out: dict[str, RGB] = {}
    k = 0
    for n in names:
        if n in METHOD_COLOURS:
            out[n] = METHOD_COLOURS[n]
        else:
            out[n] = _EXTRA[k % len(_EXTRA)]
            k += 1
    return out


def _boxes(b: ArrayLike | None) -> NDArray[np.float64]:
    return np.asarray(b if b is not None else np.zeros((0, 7)), np.float64).reshape(-1, 7)


def _legend(draw: ImageDraw.ImageDraw, items: Sequence[tuple[str, RGB]], xy: tuple[int, int],
            font: Any, title: str = "") -> None:
    x, y = xy
    lines = ([(title, None)] if title else []) + list(items)
    w = max(int(draw.textlength(t, font=font)) for t, _ in lines) + 40
    h = 20 * len(lines) + 10
    draw.rectangle([x, y, x + w, y + h], fill=(0, 0, 0), outline=(120, 120, 120))
    yy = y + 6
    for text, col in lines:
        if col is None:
            draw.text((x + 8, yy), text, fill=(235, 235, 235), font=font)
        else:
            draw.line([x + 8, yy + 8, x + 28, yy + 8], fill=col, width=3)
            draw.text((x + 34, yy), text, fill=(235, 235, 235), font=font)
        yy += 20


def bev_image(
    points: ArrayLike,
    gt_boxes: ArrayLike | None = None,
    gt_names: Sequence[str] | None = None,
    found: Mapping[str, ArrayLike] | None = None,
    highlight: Sequence[str] | None = None,
    x_range: tuple[float, float] = (-55.0, 55.0),
    y_range: tuple[float, float] = (-55.0, 55.0),
    px_per_m: float = 9.0,
    z_range: tuple[float, float] = (-2.0, 2.0),
    ground_band: float = 0.3,
    title: str = "",
) -> Image.Image:
    """Bird's-eye view of one frame.

    Args:
        points: (N, 3+C) LiDAR points; coloured by z over ``z_range`` (m), the
            lowest ``ground_band`` m of it (the road) in grey.
        gt_boxes, gt_names: GT boxes (M, 7) and their M class names.
        found: method name -> (K, 7) boxes it found (valid ones only).
        highlight: GT classes drawn bright (e.g. the novel classes); None = all.
        x_range, y_range: metres shown (x forward is up, y left is left).
        px_per_m: scale.
        title: text at the top left.
    """
    image_mod, draw_mod, _ = _pil()
    w = int(round((y_range[1] - y_range[0]) * px_per_m))
    h = int(round((x_range[1] - x_range[0]) * px_per_m))

    def to_px(x: Any, y: Any) -> tuple[Any, Any]:
        return (y_range[1] - y) * px_per_m, (x_range[1] - x) * px_per_m

    canvas = np.zeros((h, w, 3), np.uint8)
    canvas[:] = _BG
    pts = np.asarray(points, np.float64).reshape(-1, np.asarray(points).shape[-1] if np.ndim(points) == 2
                                                  else 3)
    if len(pts):
        u, v = to_px(pts[:, 0], pts[:, 1])
        ok = (u >= 0) & (u < w - 1) & (v >= 0) & (v < h - 1)
        order = np.argsort(pts[ok, 2])  # high points drawn last (on top)
        ui, vi = u[ok][order].astype(np.int64), v[ok][order].astype(np.int64)
        z = pts[ok, 2][order]
        z_obj = z_range[0] + ground_band
        col = colour_ramp((z - z_obj) / (z_range[1] - z_obj))
        col[z < z_obj] = (75, 75, 88)  # road returns in grey: the objects stand out
        for du, dv in ((0, 0), (1, 0), (0, 1), (1, 1)):  # 2x2 dots
            canvas[vi + dv, ui + du] = col
    img = image_mod.fromarray(canvas, "RGB")
    draw = draw_mod.Draw(img)
    font = _font(14)
    small = _font(12)

    # range rings every 10 m around the sensor
    cu, cv = to_px(np.float64(0.0), np.float64(0.0))
    r_max = max(abs(x_range[0]), abs(x_range[1]), abs(y_range[0]), abs(y_range[1]))
    for r in range(10, int(r_max * 1.42) + 1, 10):
        rp = r * px_per_m
        draw.ellipse([cu - rp, cv - rp, cu + rp, cv + rp], outline=(70, 70, 80), width=1)
        ly = cv - rp + 2
        if 0 <= ly < h - 14:
            draw.text((cu + 4, ly), f"{r} m", fill=(140, 140, 150), font=small)
    # the ego vehicle: a triangle pointing forward
    s = 1.2 * px_per_m
    draw.polygon([(cu, cv - 1.6 * s), (cu - 0.8 * s, cv + s), (cu + 0.8 * s, cv + s)],
                 outline=(255, 255, 255), fill=(90, 90, 90))

    def draw_boxes(boxes: NDArray[np.float64], colour: RGB, width: int) -> None:
        if not len(boxes):
            return
        corners = fnp.box_corners(boxes.astype(np.float32)).astype(np.float64)[:, :4, :2]
        for b, c in zip(boxes, corners, strict=True):
            u, v = to_px(c[:, 0], c[:, 1])
            poly = [(float(a), float(bb)) for a, bb in zip(u, v, strict=True)]
            draw.line(poly + [poly[0]], fill=colour, width=width)
            fx = b[0] + 0.5 * b[3] * np.cos(b[6])
            fy = b[1] + 0.5 * b[3] * np.sin(b[6])
            (u0, u1), (v0, v1) = to_px(np.array([b[0], fx]), np.array([b[1], fy]))
            draw.line([(float(u0), float(v0)), (float(u1), float(v1))], fill=colour, width=width)

    gb = _boxes(gt_boxes)
    names = list(gt_names) if gt_names is not None else [""] * len(gb)
    hl = np.array([highlight is None or n in highlight for n in names], bool).reshape(-1)
    draw_boxes(gb[~hl], GT_DIM, 1)
    draw_boxes(gb[hl], GT_COLOUR, 2)
    colours = _method_colours(list(found or {}))
    for name, boxes in (found or {}).items():
        draw_boxes(_boxes(boxes), colours[name], 2)
    if highlight is not None:
        for b, n in zip(gb[hl], np.asarray(names, dtype=object)[hl], strict=True):
            u, v = to_px(np.float64(b[0]), np.float64(b[1]))
            off = 0.5 * max(b[3], b[4]) * px_per_m + 4
            if 0 <= u < w and 0 <= v < h:
                draw.text((float(u + off), float(v - 6)), str(n), fill=GT_COLOUR, font=small)

    items: list[tuple[str, RGB]] = [("GT" + (" (novel)" if highlight is not None else ""),
                                     GT_COLOUR)]
    if highlight is not None:
        items.append(("GT (other classes)", GT_DIM))
    items += [(f"found: {n}", colours[n]) for n in found or {}]
    _legend(draw, items, (10, 34 if title else 10), font)
    if title:
        draw.text((10, 8), title, fill=(255, 255, 255), font=_font(16))
    # height colour bar at the bottom left
    bar_w, bar_h = 180, 10
    x0, y0 = 12, h - 40
    ramp = colour_ramp(np.linspace(0, 1, bar_w))
    bar = np.broadcast_to(ramp[None], (bar_h, bar_w, 3)).copy()
    img.paste(image_mod.fromarray(bar, "RGB"), (x0, y0))
    z_obj = z_range[0] + ground_band
    draw.text((x0, y0 + 12), f"point height {z_obj:g} .. {z_range[1]:g} m (grey: road)",
              fill=(200, 200, 200), font=small)
    return img


_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
          (0, 4), (1, 5), (2, 6), (3, 7))


def _wireframes(boxes: NDArray[np.float64], calib: Calib, near: float = 0.3
                ) -> list[list[tuple[tuple[float, float], tuple[float, float], bool]]]:
    """Per box, its 12 projected edges ((u0, v0), (u1, v1), is_front_face), clipped at
    camera depth ``near``; edges wholly behind it are left out."""
    if not len(boxes):
        return []
    p = calib.lidar_to_image
    corners = fnp.box_corners(boxes.astype(np.float32)).astype(np.float64)  # (M, 8, 3)
    uvw = corners @ p[:, :3].T + p[:, 3]  # (M, 8, 3); w = camera depth
    out = []
    for c in uvw:
        edges = []
        for a, b in _EDGES:
            pa, pb = c[a], c[b]
            if pa[2] < near and pb[2] < near:
                continue
            if pa[2] < near or pb[2] < near:
                t = (near - pa[2]) / (pb[2] - pa[2])
                q = pa + t * (pb - pa)
                if pa[2] < near:
                    pa = q
                else:
                    pb = q
            front = a in (0, 1, 4, 5) and b in (0, 1, 4, 5)
            edges.append(((pa[0] / pa[2], pa[1] / pa[2]), (pb[0] / pb[2], pb[1] / pb[2]), front))
        out.append(edges)
    return out


def camera_image(
    calib: Calib,
    points: ArrayLike | None = None,
    gt_boxes: ArrayLike | None = None,
    gt_names: Sequence[str] | None = None,
    found: Mapping[str, ArrayLike] | None = None,
    boxes2d: ArrayLike | None = None,
    labels2d: Sequence[str] | None = None,
    scores2d: ArrayLike | None = None,
    highlight: Sequence[str] | None = None,
    max_depth: float = 50.0,
    title: str = "",
) -> Image.Image:
    """A camera's view without a photograph: projected LiDAR points coloured by
    depth (0 .. ``max_depth`` m, near red), GT (green) and found (method colours)
    3D boxes as wireframes (the front face drawn thicker), and the 2D detections
    (white, with label and score).

    Args:
        calib: the camera.
        points: (N, 3+C) LiDAR points.
        gt_boxes, gt_names: GT boxes (M, 7) and names; ``highlight`` as in `bev_image`.
        found: method name -> (K, 7) boxes.
        boxes2d, labels2d, scores2d: (D, 4) 2D detections of this camera, names, scores.
        title: text at the top left.
    """
    image_mod, draw_mod, _ = _pil()
    w, h = calib.width, calib.height
    canvas = np.zeros((h, w, 3), np.uint8)
    canvas[:] = (30, 30, 34)
    if points is not None and len(np.asarray(points)):
        pts = np.asarray(points, np.float32)
        uvd = fnp.project_points(pts, calib)
        with np.errstate(invalid="ignore"):
            ok = (uvd[:, 2] > 0.5) & (uvd[:, 0] >= 0) & (uvd[:, 0] < w - 1) & (uvd[:, 1] >= 0) & (
                uvd[:, 1] < h - 1)
        u, v, d = uvd[ok, 0], uvd[ok, 1], uvd[ok, 2]
        order = np.argsort(-d)  # near points drawn last
        ui, vi = u[order].astype(np.int64), v[order].astype(np.int64)
        col = colour_ramp(1.0 - np.clip(d[order] / max_depth, 0, 1))
        r = 1 if w <= 1300 else 2  # dot size (px) in proportion to the image
        for du in range(-r + 1, r + 1):
            for dv in range(-r + 1, r + 1):
                canvas[np.clip(vi + dv, 0, h - 1), np.clip(ui + du, 0, w - 1)] = col
    img = image_mod.fromarray(canvas, "RGB")
    draw = draw_mod.Draw(img)
    font = _font(max(12, h // 60))

    def wire(boxes: NDArray[np.float64], colour: RGB, width: int) -> None:
        for edges in _wireframes(boxes, calib):
            for (a, b, front) in edges:
                draw.line([a, b], fill=colour, width=width + (1 if front else 0))

    gb = _boxes(gt_boxes)
    names = list(gt_names) if gt_names is not None else [""] * len(gb)
    hl = np.array([highlight is None or n in highlight for n in names], bool).reshape(-1)
    wire(gb[~hl], GT_DIM, 1)
    wire(gb[hl], GT_COLOUR, 2)
    colours = _method_colours(list(found or {}))
    for name, boxes in (found or {}).items():
        wire(_boxes(boxes), colours[name], 2)
    if boxes2d is not None:
        b2 = np.asarray(boxes2d, np.float64).reshape(-1, 4)
        labs = list(labels2d) if labels2d is not None else [""] * len(b2)
        sc = np.asarray(scores2d, np.float64).reshape(-1) if scores2d is not None else None
        for i, b in enumerate(b2):
            draw.rectangle([float(b[0]), float(b[1]), float(b[2]), float(b[3])],
                           outline=(245, 245, 245), width=1)
            text = labs[i] + (f" {sc[i]:.2f}" if sc is not None else "")
            if text:
                ty = max(float(b[1]) - font.size - 4 if hasattr(font, "size") else b[1] - 16, 0.0)
                tw = draw.textlength(text, font=font)
                draw.rectangle([float(b[0]), ty, float(b[0]) + tw + 4, ty + 16], fill=(0, 0, 0))
                draw.text((float(b[0]) + 2, ty), text, fill=(245, 245, 245), font=font)
    items: list[tuple[str, RGB]] = [("GT 3D box" + (" (novel)" if highlight is not None else ""),
                                     GT_COLOUR)]
    items += [(f"found: {n}", colours[n]) for n in found or {}]
    items.append(("2D detection", (245, 245, 245)))
    _legend(draw, items, (10, 34 if title else 10), font)
    if title:
        draw.text((10, 8), title, fill=(255, 255, 255), font=_font(max(14, h // 50)))
    draw.text((10, h - 22), f"points coloured by depth: red near, blue {max_depth:g} m+",
              fill=(200, 200, 200), font=font)
    return img

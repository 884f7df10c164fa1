"""Painting one berry into its real polygon(s): flesh, achenes, gloss, calyx, peduncle."""

from __future__ import annotations

import cv2
import numpy as np

from ..masks import segmentation_to_mask
from ..schema import PLUCKABLE
from .config import RenderConfig
from .textures import _hsv_to_rgb, _smooth_noise

__all__ = ["paint_order"]


def paint_order(annotations: list[dict]) -> list[int]:
    """Indices of ``annotations`` far to near: ascending bottom of the box (``bbox[3]``).

    >>> paint_order([{"bbox": [0, 0, 1, 9]}, {"bbox": [0, 0, 1, 3]}])
    [1, 0]
    """
    return sorted(range(len(annotations)), key=lambda i: (float(annotations[i]["bbox"][3]), i))


def _polys(ann: dict) -> list[np.ndarray]:
    return [np.asarray(p, np.float64).reshape(-1, 2) for p in ann["segmentation"]]



_LIGHT_DIR = np.array([-0.45, -0.55, 0.70], np.float32) / np.linalg.norm([-0.45, -0.55, 0.70])


def _berry_colours(cat: int, rng, cfg: RenderConfig) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(flesh RGB, blush RGB, blush amount, gloss) for one berry."""
    if cat == PLUCKABLE:
        flesh = _hsv_to_rgb(rng.uniform(-3, 5), rng.uniform(205, 250), rng.uniform(150, 225))
        blush = _hsv_to_rgb(rng.uniform(8, 16), rng.uniform(120, 190), 230)  # paler shoulders
        return flesh, blush, float(rng.uniform(0, 0.35)), float(rng.uniform(0.7, 1.0))
    shades = cfg.unpluckable_shades
    names = list(shades)
    p = np.array([shades[k] for k in names], float)
    kind = names[int(rng.choice(len(names), p=p / p.sum()))]
    if kind == "white":
        flesh = _hsv_to_rgb(rng.uniform(22, 34), rng.uniform(25, 70), rng.uniform(205, 240))
    else:
        flesh = _hsv_to_rgb(rng.uniform(30, 42), rng.uniform(70, 140), rng.uniform(170, 225))
    if kind == "blush":
        return flesh, _hsv_to_rgb(rng.uniform(0, 8), rng.uniform(140, 210), 200), float(rng.uniform(0.4, 0.8)), 0.35
    return flesh, flesh, 0.0, float(rng.uniform(0.2, 0.4))


def _kp(ann: dict, i: int) -> np.ndarray | None:
    k = ann["keypoints"]
    return np.array(k[3 * i : 3 * i + 2], np.float32) if k[3 * i + 2] > 0 else None


def _paint_peduncle(img, top, pick, rng, cfg: RenderConfig, width) -> None:
    """Thin green stem from the calyx through the picking point, curving on upwards."""
    d = pick - top
    n = float(np.linalg.norm(d))
    if n < 1:
        return
    u = d / n
    ext = n * rng.uniform(0.6, 1.6)
    bend = np.array([-u[1], u[0]]) * rng.normal(0, 0.25) * ext
    end = pick + u * ext + bend
    t = np.linspace(0, 1, 12)[:, None]
    seg1 = top + (pick - top) * t
    ctrl = pick + u * ext * 0.5
    seg2 = (1 - t) ** 2 * pick + 2 * (1 - t) * t * ctrl + t**2 * end
    pts = np.round(np.vstack([seg1, seg2[1:]]) * 4).astype(np.int32)
    col = _hsv_to_rgb(rng.uniform(36, 48), rng.uniform(110, 170), rng.uniform(110, 170))
    wpx = max(1, int(round(width)))
    cv2.polylines(img, [pts], False, (col * 0.6).tolist(), wpx + 2, cv2.LINE_AA, 2)
    cv2.polylines(img, [pts], False, col.tolist(), wpx, cv2.LINE_AA, 2)
    if wpx >= 3:
        cv2.polylines(img, [pts - np.int32([4, 0])], False, np.minimum(col * 1.35, 255).tolist(), 1, cv2.LINE_AA, 2)


def _paint_calyx(img, top, axis, size, rng, cfg: RenderConfig) -> None:
    """Green sepals radiating from ``top``; ``axis`` is the unit vector top -> bottom."""
    n = int(rng.integers(cfg.sepals[0], cfg.sepals[1] + 1))
    base = np.arctan2(-axis[1], -axis[0])  # pointing away from the flesh
    col = _hsv_to_rgb(rng.uniform(38, 52), rng.uniform(140, 210), rng.uniform(90, 160))
    for k in range(n):
        ang = base + (k / max(n - 1, 1) - 0.5) * np.deg2rad(rng.uniform(200, 260)) + rng.normal(0, 0.12)
        length = size * rng.uniform(0.22, 0.42)
        wid = length * rng.uniform(0.18, 0.3)
        c, s = np.cos(ang), np.sin(ang)
        local = np.array([[0, -wid * 0.5], [length * 0.45, -wid], [length, 0], [length * 0.45, wid], [0, wid * 0.5]])
        pts = top + local @ np.array([[c, s], [-s, c]])
        p = np.round(pts * 4).astype(np.int32)
        shade = col * rng.uniform(0.8, 1.15)
        cv2.fillPoly(img, [p], shade.tolist(), cv2.LINE_AA, 2)
        cv2.polylines(img, [p], True, (shade * 0.6).tolist(), 1, cv2.LINE_AA, 2)
    cv2.circle(img, (int(top[0]), int(top[1])), max(2, int(size * 0.06)), (col * 0.8).tolist(), -1, cv2.LINE_AA)


def _paint_berry(img, ann, rng, cfg: RenderConfig) -> None:
    """Flesh inside the real polygon(s), then the calyx at the real top key-point (in place)."""
    h, w = img.shape[:2]
    polys = _polys(ann)
    allp = np.vstack(polys)
    x0, y0 = np.floor(allp.min(0)).astype(int) - 2
    x1, y1 = np.ceil(allp.max(0)).astype(int) + 3
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return
    # the berry's pixels: lab.masks (pycocotools), the polygon -> mask of every stage
    m = segmentation_to_mask([(p - [x0, y0]).ravel().tolist() for p in polys], y1 - y0, x1 - x0)
    mask = m.astype(np.uint8)
    if not m.any():
        return
    yy, xx = np.nonzero(m)
    centroid = np.array([xx.mean() + x0, yy.mean() + y0], np.float32)
    top, bottom, pick = _kp(ann, 1), _kp(ann, 2), _kp(ann, 0)
    top_est = top if top is not None else allp[np.argmin(allp[:, 1])].astype(np.float32)
    if bottom is None:
        bottom = allp[np.argmax(((allp - top_est) ** 2).sum(1))].astype(np.float32)
    axis = bottom - top_est
    length = float(np.linalg.norm(axis))
    axis = axis / length if length > 1 else np.array([0, 1], np.float32)
    normal = np.array([-axis[1], axis[0]], np.float32)
    width = float(np.ptp((allp - centroid) @ normal)) if len(allp) > 2 else 10.0
    size = max(width, 6.0)

    if pick is not None and top is not None:
        _paint_peduncle(img, top, pick, rng, cfg, np.clip(0.07 * size, *cfg.peduncle_width_px))

    # dome height from the distance to the outline, its gradient gives a normal map
    dt = cv2.distanceTransform(mask, cv2.DIST_L2, 3)
    dtn = dt / (dt.max() + 1e-6)
    dome = np.sqrt(np.clip(1 - (1 - dtn) ** 2, 0, 1)).astype(np.float32)
    gy, gx = np.gradient(cv2.GaussianBlur(dome, (0, 0), 1.0))
    k = 0.5 * max(dt.max(), 1.0)
    nrm = np.stack([-gx * k, -gy * k, np.ones_like(gx)], -1)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    lambert = np.clip(nrm @ _LIGHT_DIR, 0, 1)
    half = _LIGHT_DIR + np.array([0, 0, 1], np.float32)
    half /= np.linalg.norm(half)
    spec_base = np.clip(nrm @ half, 0, 1)

    cat = int(ann["category_id"])
    flesh, blush, blush_amt, gloss = _berry_colours(cat, rng, cfg)
    # body-aligned coordinates in pixels: a along the axis from the top, b across
    X = np.arange(x0, x1, dtype=np.float32)[None, :] - top_est[0]
    Y = np.arange(y0, y1, dtype=np.float32)[:, None] - top_est[1]
    a = X * axis[0] + Y * axis[1]
    b = X * normal[0] + Y * normal[1]
    s = np.clip(a / max(length, 1.0), 0, 1)
    if cat == PLUCKABLE:
        mix = blush_amt * np.clip(1 - s / 0.35, 0, 1)       # paler shoulders under the calyx
    else:
        mix = blush_amt * np.clip((s - 0.35) / 0.65, 0, 1)  # semi-ripe: red from the tip up
    colour = flesh[None, None] * (1 - mix[..., None]) + blush[None, None] * mix[..., None]
    colour = colour * (1 + 0.06 * _smooth_noise(rng, m.shape, 6))[..., None]

    # achenes on a jittered hexagonal lattice, compressed towards the silhouette
    pitch = float(np.clip(cfg.achene_spacing * size, 2.5, 16))
    fore = 0.45 + 0.55 * dome
    jx = 0.25 * pitch * _smooth_noise(rng, m.shape, 2 * pitch)
    jy = 0.25 * pitch * _smooth_noise(rng, m.shape, 2 * pitch)
    qa, qb = (a + jx) / fore, b + jy
    kk = 2 * np.pi / pitch
    f = sum(np.cos(kk * (qa * np.cos(t) + qb * np.sin(t))) for t in (0.0, 2 * np.pi / 3, 4 * np.pi / 3))
    dot = np.clip((f - 2.2) / 0.5, 0, 1)
    ring = np.clip((f - 1.0) / 0.8, 0, 1) * (1 - dot)
    sun = (lambert * 0.75 + 0.25)[..., None]
    out = colour * sun
    if cat == PLUCKABLE:
        out = out * (1 - 0.35 * ring[..., None])                                  # pits
        out = out * (1 - dot[..., None]) + np.array([215, 180, 70], np.float32) * sun * dot[..., None]
        spec = gloss * (spec_base ** 40) * 255 + 120 * gloss * (spec_base ** 8) * ring * (spec_base > 0.9)
    else:
        ach = flesh * np.array([0.8, 0.85, 0.55], np.float32)
        out = out * (1 - dot[..., None]) + ach * sun * dot[..., None]
        # raised: lit on the light side of each bump, shaded on the other
        fs = sum(np.cos(kk * ((qa + 1.2) * np.cos(t) + (qb + 1.2) * np.sin(t))) for t in (0.0, 2 * np.pi / 3, 4 * np.pi / 3))
        bump = np.clip((fs - 2.2) / 0.5, 0, 1) - dot
        out = out * (1 + 0.25 * bump[..., None])
        spec = gloss * (spec_base ** 20) * 160
    out = out + spec[..., None]
    crop = img[y0:y1, x0:x1]
    crop[m] = out[m]
    if top is not None:
        _paint_calyx(img, top, axis, size, rng, cfg)



"""Backgrounds of the Dataset-2 pictures: serrated trifoliate leaves, black plastic mulch, soil."""

from __future__ import annotations

import cv2
import numpy as np

from .config import RenderConfig

__all__: list[str] = []


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cell: float) -> np.ndarray:
    """(H, W) float32 band-limited noise, unit std, features about ``cell`` px wide."""
    h, w = shape
    small = rng.standard_normal((max(2, int(h / cell) + 2), max(2, int(w / cell) + 2))).astype(np.float32)
    big = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return (big - big.mean()) / (big.std() + 1e-6)


def _hsv_to_rgb(h: float, s: float, v: float) -> np.ndarray:
    """One colour, OpenCV HSV scale (H 0-180, S and V 0-255) -> float RGB 0-255."""
    px = np.array([[[h % 180, np.clip(s, 0, 255), np.clip(v, 0, 255)]]], np.uint8)
    return cv2.cvtColor(px, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32)


def _leaflet(center, angle, length, width, teeth, rng) -> np.ndarray:
    """(N, 2) outline of a serrated ovate leaflet whose base is at ``center``."""
    t = np.linspace(0, 2 * np.pi, 160, endpoint=False)
    # ovate: the widest part nearer the base; the base at x = 0, the tip at x = length
    x = 0.5 * length * (1 - np.cos(t))
    y = 0.5 * width * np.sin(t) * (1 + 0.25 * np.cos(t))
    # serration: a saw tooth on the radial distance, none near the base
    saw = (teeth * t / (2 * np.pi)) % 1.0
    tooth = 0.06 * width * saw * np.clip(x / (0.25 * length), 0, 1)
    y = y + np.sign(np.sin(t)) * tooth
    x = x + 0.3 * tooth * np.cos(t)
    y = y * (1 + 0.05 * rng.standard_normal())
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([center[0] + c * x - s * y, center[1] + s * x + c * y], 1)


def _draw_foliage(img, rng, cfg: RenderConfig) -> None:
    """Large serrated trifoliate strawberry leaves with veins, petioles and shadows (in place)."""
    h, w = img.shape[:2]
    layer = np.zeros_like(img)
    alpha = np.zeros((h, w), np.uint8)
    n = int(rng.integers(cfg.n_leaves[0], cfg.n_leaves[1] + 1))
    for _ in range(n):
        # leaves cluster in the upper part and at the sides, berries hang below them
        cx = rng.uniform(-0.1, 1.1) * w
        cy = rng.beta(1.2, 2.2) * h * 1.1 - 0.1 * h
        length = rng.uniform(*cfg.leaf_length_px)
        base_ang = rng.uniform(0, 2 * np.pi)
        col = _hsv_to_rgb(rng.uniform(36, 52), rng.uniform(140, 220), rng.uniform(55, 125))
        # petiole from out of the frame (the crown) to the leaf base
        if rng.random() < 0.6:
            ang = base_ang + np.pi + rng.normal(0, 0.4)
            plen = length * rng.uniform(0.8, 2.0)
            end = (int(cx + np.cos(ang) * plen), int(cy + np.sin(ang) * plen))
            thick = int(rng.uniform(3, 6))
            cv2.line(layer, (int(cx), int(cy)), end, (col * 0.9).tolist(), thick, cv2.LINE_AA)
            cv2.line(alpha, (int(cx), int(cy)), end, 255, thick, cv2.LINE_AA)
        for k, dang in enumerate((0.0, -1.15, 1.15)):
            ang = base_ang + dang + rng.normal(0, 0.12)
            ll = length * (1.0 if k == 0 else rng.uniform(0.8, 0.95))
            outline = _leaflet((cx, cy), ang, ll, ll * rng.uniform(0.6, 0.75), int(rng.integers(14, 22)), rng)
            pts = np.round(outline * 4).astype(np.int32)
            shade = col * rng.uniform(0.85, 1.15)
            cv2.fillPoly(layer, [pts], shade.tolist(), cv2.LINE_AA, 2)
            cv2.fillPoly(alpha, [pts], 255, cv2.LINE_AA, 2)
            cv2.polylines(layer, [pts], True, (shade * 0.55).tolist(), 2, cv2.LINE_AA, 2)
            # veins: a midrib and parallel side veins, impressed (darker)
            ca, sa = np.cos(ang), np.sin(ang)
            tip = (cx + ca * ll * 0.97, cy + sa * ll * 0.97)
            vein = (shade * 0.7).tolist()
            cv2.line(layer, (int(cx), int(cy)), (int(tip[0]), int(tip[1])), vein, 2, cv2.LINE_AA)
            for f in np.linspace(0.15, 0.85, int(rng.integers(6, 10))):
                px, py = cx + ca * ll * f, cy + sa * ll * f
                half = ll * 0.33 * np.sin(np.pi * min(1.0, f + 0.1))
                for side in (-1, 1):
                    qx = px + ca * half * 0.6 - side * sa * half
                    qy = py + sa * half * 0.6 + side * ca * half
                    cv2.line(layer, (int(px), int(py)), (int(qx), int(qy)), vein, 1, cv2.LINE_AA)
    a = alpha.astype(np.float32) / 255.0
    # texture and sheen on the leaves, a soft cast shadow on what lies beneath
    tex = 1.0 + 0.12 * _smooth_noise(rng, (h, w), 25) + 0.05 * _smooth_noise(rng, (h, w), 4)
    sheen = np.clip(_smooth_noise(rng, (h, w), 90) - 0.8, 0, None) * 40
    leaf = layer.astype(np.float32) * tex[..., None] + sheen[..., None]
    small = cv2.resize(np.roll(a, (14, 10), (0, 1)), (w // 4, h // 4), interpolation=cv2.INTER_AREA)
    shadow = cv2.resize(cv2.GaussianBlur(small, (0, 0), 2.25), (w, h), interpolation=cv2.INTER_LINEAR)
    img *= (1.0 - 0.55 * shadow * (1 - a))[..., None]
    img *= (1 - a)[..., None]
    img += leaf * a[..., None]


def _draw_ground(rng, cfg: RenderConfig, shape) -> np.ndarray:
    """(H, W, 3) float32 RGB: black plastic mulch with folds, sheen, dust, drops, a soil strip."""
    h, w = shape
    # the mulch is grey: build its luminance and the dust amount on one channel
    folds = _smooth_noise(rng, shape, 70)
    lum = 24 * rng.uniform(0.8, 1.2) + 9 * folds + 2.5 * _smooth_noise(rng, shape, 3)
    lum += np.clip(folds - 1.0, 0, None) * (45 * rng.uniform(0.5, 1.2))       # plastic sheen
    haze = np.clip(_smooth_noise(rng, shape, 120) - 0.3, 0, None) * rng.uniform(0.05, 0.16)
    specks = np.zeros(shape, np.float32)
    n_specks = int(rng.poisson(cfg.dust_density * h * w))
    specks[rng.integers(0, h, n_specks), rng.integers(0, w, n_specks)] = 1.0
    specks = cv2.GaussianBlur(specks, (0, 0), 0.8) * 2.0 * np.clip(0.4 + haze * 4, 0, 1)
    dust = np.clip(haze + np.clip(specks, 0, 1), 0, 1)                     # 0 = clean plastic
    dust_col = np.array([105, 95, 82], np.float32)
    lum *= 1 - dust
    img = cv2.merge([lum, lum, lum * 1.1]) + dust[..., None] * dust_col
    # soil strip at one side (between the ridges), wavy edge, brown texture with pebbles
    frac = rng.uniform(*cfg.soil_fraction)
    if frac > 0.02:
        ys = np.arange(h, dtype=np.float32)
        edge = frac * w + 25 * np.sin(ys / rng.uniform(60, 140) + rng.uniform(0, 6)) + 12 * _smooth_noise(rng, (h, 1), 40)[:, 0]
        left = rng.random() < 0.5
        cols = min(w, int(edge.max()) + 8)
        sl = slice(0, cols) if left else slice(w - cols, w)
        xs = np.arange(w, dtype=np.float32)[None, sl]
        soil = (xs < edge[:, None]) if left else (xs > w - edge[:, None])
        s = cv2.GaussianBlur(soil.astype(np.float32), (0, 0), 2.0)
        soil_col = _hsv_to_rgb(rng.uniform(9, 15), rng.uniform(90, 140), rng.uniform(90, 130))
        sub = (h, cols)
        grain = 1 + 0.18 * _smooth_noise(rng, sub, 6) + 0.1 * _smooth_noise(rng, sub, 30)
        grain += np.clip(_smooth_noise(rng, sub, 5) - 1.8, 0, None) * 0.6    # pebbles
        part = img[:, sl]
        part *= (1 - s)[..., None]
        part += (grain * s)[..., None] * soil_col
    # water drops: lighter lens, dark rim, a specular dot
    for _ in range(int(rng.integers(cfg.n_drops[0], cfg.n_drops[1] + 1))):
        c = (int(rng.uniform(0, w)), int(rng.uniform(0.25, 1.0) * h))
        ax = (int(rng.uniform(2, 8)), int(rng.uniform(2, 6)))
        ang = float(rng.uniform(0, 180))
        cv2.ellipse(img, c, (ax[0] + 1, ax[1] + 1), ang, 0, 360, (10, 10, 12), -1, cv2.LINE_AA)
        cv2.ellipse(img, c, ax, ang, 0, 360, (48, 50, 55), -1, cv2.LINE_AA)
        cv2.circle(img, (c[0] - ax[0] // 3, c[1] - ax[1] // 3), max(1, ax[1] // 3), (220, 220, 225), -1, cv2.LINE_AA)
    return img



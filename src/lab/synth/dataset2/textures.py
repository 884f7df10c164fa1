"""Backgrounds of the Dataset-2 pictures: grey specular plastic mulch and shaded strawberry leaves.

All painting is in display RGB (0-255 floats) under a neutral sun from the upper left
(:data:`LIGHT_DIR`); the light and the camera (:mod:`.illumination`) come afterwards.
"""

from __future__ import annotations

import cv2
import numpy as np

from .config import RenderConfig

__all__: list[str] = ["HALF", "hsv_to_rgb", "integers", "normals", "smooth_noise", "uniform", "draw_foliage", "draw_ground", "leaf_colour", "leaflet", "shade_leaf"]

#: the sun, a unit vector in camera coordinates (x right, y down, z towards the camera)
LIGHT_DIR = np.array([-0.45, -0.55, 0.70], np.float32) / np.float32(np.linalg.norm([-0.45, -0.55, 0.70]))
HALF = (LIGHT_DIR + np.float32([0, 0, 1])) / np.float32(np.linalg.norm(LIGHT_DIR + np.float32([0, 0, 1])))


def smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cell: float) -> np.ndarray:
    """(H, W) float32 band-limited noise, unit std, features about ``cell`` px wide."""
    h, w = shape
    small = rng.standard_normal((max(2, int(h / cell) + 2), max(2, int(w / cell) + 2))).astype(np.float32)
    big = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return (big - big.mean()) / (big.std() + 1e-6)


def hsv_to_rgb(h: float, s: float, v: float) -> np.ndarray:
    """One colour, OpenCV HSV scale (H 0-180, S and V 0-255) -> float RGB 0-255."""
    px = np.array([[[h % 180, np.clip(s, 0, 255), np.clip(v, 0, 255)]]], np.uint8)
    return cv2.cvtColor(px, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32)


def uniform(rng: np.random.Generator, r) -> float:
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def integers(rng: np.random.Generator, r) -> int:
    return int(rng.integers(int(r[0]), int(r[1]) + 1))


def normals(height: np.ndarray, scale: float) -> np.ndarray:
    """(H, W, 3) unit normals of a height field (pixels; ``scale`` multiplies the slopes)."""
    gy, gx = np.gradient(height)
    nrm = np.stack([-gx * scale, -gy * scale, np.ones_like(gx)], -1)
    return nrm / np.linalg.norm(nrm, axis=-1, keepdims=True)


def leaflet(center, angle, length, width, teeth, rng) -> np.ndarray:
    """(N, 2) outline of a serrated ovate leaflet whose base is at ``center``."""
    t = np.linspace(0, 2 * np.pi, 160, endpoint=False)
    x = 0.5 * length * (1 - np.cos(t))
    y = 0.5 * width * np.sin(t) * (1 + 0.25 * np.cos(t))
    saw = (teeth * t / (2 * np.pi)) % 1.0
    tooth = 0.05 * width * saw * np.clip(x / (0.25 * length), 0, 1)
    y = y + np.sign(np.sin(t)) * tooth
    y = y * (1 + 0.05 * rng.standard_normal())
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([center[0] + c * x - s * y, center[1] + s * x + c * y], 1)


def _paint_leaflet(img, cover, outline, base, angle, colour, rng, cfg: RenderConfig, allowed=None) -> np.ndarray:
    """Paint one leaflet of ``outline`` ((N, 2) pixels); ``cover`` (H, W) bool is set where it
    lands, ``allowed`` (H, W) bool, if given, limits it. Returns its (H, W) bool mask."""
    h, w = img.shape[:2]
    x0, y0 = np.maximum(np.floor(outline.min(0)).astype(int) - 2, 0)
    x1, y1 = np.minimum(np.ceil(outline.max(0)).astype(int) + 3, [w, h])
    out = np.zeros((h, w), bool)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return out
    m8 = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillPoly(m8, [np.round((outline - [x0, y0]) * 4).astype(np.int32)], 1, cv2.LINE_8, 2)
    m = m8.astype(bool)
    if allowed is not None:
        m &= allowed[y0:y1, x0:x1]
    out[y0:y1, x0:x1] = m
    shade_leaf(img, out, base, angle, colour, rng, cfg, box=(x0, y0, x1, y1))
    cover |= out
    return out


def shade_leaf(img, mask, base, angle, colour, rng, cfg: RenderConfig, box=None) -> None:
    """Paint a leaf blade over ``mask`` ((H, W) bool, inside ``box`` (x0, y0, x1, y1) if given),
    3-D shaded from a normal map: a domed blade, the midrib from ``base`` along ``angle``,
    side veins, puckering, a sheeny cuticle."""
    if box is None:
        x0, y0, bw, bh = cv2.boundingRect(mask.astype(np.uint8))
        box = (x0, y0, x0 + bw, y0 + bh)
    x0, y0, x1, y1 = box
    m = mask[y0:y1, x0:x1]
    if not m.any():
        return
    dt = cv2.distanceTransform(np.pad(m.astype(np.uint8), 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
    ca, sa = np.cos(angle), np.sin(angle)
    X = np.arange(x0, x1, dtype=np.float32)[None, :] - base[0]
    Y = np.arange(y0, y1, dtype=np.float32)[:, None] - base[1]
    a, b = X * ca + Y * sa, -X * sa + Y * ca                    # along the midrib, across
    height = 6.0 * np.sqrt(dt / (dt.max() + 1e-6))               # a gently domed blade
    height -= 2.5 * np.exp(-(b / 2.2) ** 2)                      # the midrib crease
    pitch = rng.uniform(14, 24)
    height -= 0.9 * np.clip(np.cos(2 * np.pi * (a - 0.7 * np.abs(b)) / pitch) - 0.6, 0, None)  # side veins
    height += 0.4 * smooth_noise(rng, m.shape, 10)              # puckering of the blade
    nrm = normals(cv2.GaussianBlur(height.astype(np.float32), (0, 0), 1.0), 1.0)
    lam = np.clip(nrm @ LIGHT_DIR, 0, 1)
    spec = np.clip(nrm @ HALF, 0, 1) ** 24 * uniform(rng, cfg.leaf_sheen)
    tex = 1 + 0.06 * smooth_noise(rng, m.shape, 3)
    leaf = colour[None, None] * ((0.45 + 0.75 * lam) * tex)[..., None] + spec[..., None] * np.float32([0.9, 1.0, 0.85])
    img[y0:y1, x0:x1][m] = leaf[m]


def leaf_colour(rng, cfg: RenderConfig) -> np.ndarray:
    return hsv_to_rgb(rng.uniform(34, 48), uniform(rng, cfg.leaf_saturation), uniform(rng, cfg.leaf_value))


def _paint_trifoliate(img, cover, centre, length, rng, cfg: RenderConfig, allowed=None) -> np.ndarray:
    """A trifoliate leaf (three leaflets and a petiole) at ``centre``; returns its mask."""
    base_ang = rng.uniform(0, 2 * np.pi)
    col = leaf_colour(rng, cfg)
    mask = np.zeros(img.shape[:2], bool)
    if rng.random() < 0.6:  # the petiole, back towards the crown
        ang = base_ang + np.pi + rng.normal(0, 0.4)
        plen = length * rng.uniform(0.6, 1.5)
        end = (int(centre[0] + np.cos(ang) * plen), int(centre[1] + np.sin(ang) * plen))
        stem = np.zeros(img.shape[:2], np.uint8)
        cv2.line(stem, (int(centre[0]), int(centre[1])), end, 1, int(rng.uniform(3, 6)), cv2.LINE_8)
        sm = stem.astype(bool) if allowed is None else stem.astype(bool) & allowed
        img[sm] = col * 0.9
        mask |= sm
    for k, dang in enumerate((0.0, -1.15, 1.15)):
        ang = base_ang + dang + rng.normal(0, 0.12)
        ll = length * (1.0 if k == 0 else rng.uniform(0.8, 0.95))
        outline = leaflet(centre, ang, ll, ll * rng.uniform(0.6, 0.75), int(rng.integers(14, 22)), rng)
        mask |= _paint_leaflet(img, cover, outline, centre, ang, col * rng.uniform(0.9, 1.1), rng, cfg, allowed)
    cover |= mask
    return mask


def draw_foliage(img, rng, cfg: RenderConfig, anchors: np.ndarray) -> np.ndarray:
    """The plant's own leaves behind the berries (in place); returns their (H, W) bool mask.

    Leaves grow from the crown, where the berries' peduncles lead: each is centred near one
    of ``anchors`` ((N, 2) pixels, the berries' tops and picking points), pushed away from
    the berry cluster, or at the top of the picture when there is no berry.
    """
    h, w = img.shape[:2]
    cover = np.zeros((h, w), bool)
    n = integers(rng, cfg.n_leaves)
    for _ in range(n):
        length = uniform(rng, cfg.leaf_length_px)
        if len(anchors):
            p = anchors[int(rng.integers(len(anchors)))]
            off = rng.normal(0, 0.6, 2) * length + np.array([0, -0.5 * length])
            c = p + off
        else:
            c = np.array([rng.uniform(0, w), rng.beta(1.2, 3.0) * h])
        _paint_trifoliate(img, cover, c, length, rng, cfg)
    # the leaves cast a soft shadow on the mulch beneath them
    small = cv2.resize(np.roll(cover.astype(np.float32), (14, 10), (0, 1)), (w // 4, h // 4), interpolation=cv2.INTER_AREA)
    shadow = cv2.resize(cv2.GaussianBlur(small, (0, 0), 2.5), (w, h), interpolation=cv2.INTER_LINEAR)
    img *= (1.0 - 0.5 * shadow * ~cover)[..., None]
    return cover


def _streaks(rng, shape, n: int) -> np.ndarray:
    """(H, W) float32 in [0, 1]: long thin dried-water / dirt streaks at random angles."""
    h, w = shape
    out = np.zeros(shape, np.float32)
    for _ in range(n):
        length, width = rng.uniform(0.2, 0.7) * w, rng.uniform(2, 10)
        c = np.array([rng.uniform(0, w), rng.uniform(0, h)])
        ang = rng.uniform(-0.5, 0.5) + (np.pi / 2 if rng.random() < 0.3 else 0.0)
        d = np.array([np.cos(ang), np.sin(ang)]) * length / 2
        t = np.linspace(-1, 1, 24)[:, None]
        pts = c + t * d + np.outer(np.sin(3 * t[:, 0] + rng.uniform(0, 6)), [-d[1], d[0]]) * 0.04
        cv2.polylines(out, [np.round(pts * 4).astype(np.int32)], False, float(rng.uniform(0.3, 1.0)),
                      max(1, int(width)), cv2.LINE_AA, 2)
    out = cv2.GaussianBlur(out, (0, 0), 1.5)
    return np.clip(out * (0.6 + 0.4 * np.clip(smooth_noise(rng, shape, 8), -1, 1)), 0, 1)


def draw_ground(rng, cfg: RenderConfig, shape) -> np.ndarray:
    """(H, W, 3) float32 RGB: grey plastic mulch with folds, sunlit reflections, dust, streaks, drops."""
    h, w = shape
    half = (h // 2, w // 2)
    # folds: a height field of broad wrinkles stretched along the bed, and a few sharp creases
    # (shaded at half resolution: they are smooth)
    stretch = cv2.resize(rng.standard_normal((max(2, h // 60), max(2, w // 180))).astype(np.float32),
                         (half[1], half[0]), interpolation=cv2.INTER_CUBIC)
    folds = 14 * smooth_noise(rng, half, 90) + 6 * stretch / (stretch.std() + 1e-6) + 0.5 * smooth_noise(rng, half, 12)
    folds += 3 * np.clip(0.15 - np.abs(smooth_noise(rng, half, 120)), 0, None)   # creases of the film
    nrm = normals(folds, 1.0)
    lam = np.clip(nrm @ LIGHT_DIR, 0, 1)
    gloss = np.clip(nrm @ HALF, 0, 1)
    grey = uniform(rng, cfg.mulch_grey)
    lum = grey * (0.55 + 0.6 * lam)
    # sunlit reflections: large soft specular patches where the film faces the half vector
    lum += uniform(rng, cfg.mulch_reflection) * (gloss ** 30 + 0.35 * gloss ** 6)
    lum = cv2.resize(lum, (w, h), interpolation=cv2.INTER_LINEAR)
    lam = cv2.resize(lam, (w, h), interpolation=cv2.INTER_LINEAR)
    haze = np.clip(smooth_noise(rng, shape, 150) - 0.2, 0, None) * rng.uniform(0.1, 0.3)
    specks = np.zeros(shape, np.float32)
    n_specks = int(rng.poisson(cfg.dust_density * h * w))
    specks[rng.integers(0, h, n_specks), rng.integers(0, w, n_specks)] = 1.0
    specks = np.clip(cv2.GaussianBlur(specks, (0, 0), 0.7) * 3.0, 0, 1)
    streak = _streaks(rng, shape, integers(rng, cfg.n_streaks))
    dust = np.clip(haze + specks + 0.6 * streak, 0, 1)
    lum = lum + cfg.mulch_grain * rng.standard_normal(shape, dtype=np.float32)
    tint = np.float32(cfg.mulch_tint)                            # the film's grey is not neutral
    img = lum[..., None] * tint * (1 - dust[..., None]) + dust[..., None] * np.float32([150, 138, 118]) * (0.6 + 0.5 * lam[..., None])
    # water drops: a darker lens with a bright specular dot
    for _ in range(integers(rng, cfg.n_drops)):
        c = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
        ax = (int(rng.uniform(2, 8)), int(rng.uniform(2, 6)))
        ang = float(rng.uniform(0, 180))
        cv2.ellipse(img, c, (ax[0] + 1, ax[1] + 1), ang, 0, 360, (0.55 * grey,) * 3, -1, cv2.LINE_AA)
        cv2.circle(img, (c[0] - ax[0] // 3, c[1] - ax[1] // 3), max(1, ax[1] // 3), (245, 245, 250), -1, cv2.LINE_AA)
    return img.astype(np.float32)

"""Ray casting: a vectorised numpy z-buffer of berries, calyx, peduncles, stems, leaves and background.

Berry flesh by ray marching its implicit surface (then bisection), calyx sepals as flat
ellipsoids, the peduncle and truss stems as capsules, serrated leaflets as planes, and a
textured background plane; Lambert + Blinn-Phong shading.
"""

from __future__ import annotations

import functools

import numpy as np

from ...camera import CameraModel, backproject_depth
from .berry import Berry, perp_basis, u_star, unit_rows, profile_radius
from .config import ShadingConfig
from .placement import Leaf, Scene

__all__ = ["render_scene"]


def _ray_dirs(camera: CameraModel) -> np.ndarray:
    """(H*W, 3) unit ray directions through the pixel centres, row-major (read-only, cached)."""
    if not camera.is_pinhole:
        raise ValueError("lab.synth.dataset1 renders a pinhole camera (no distortion terms)")
    return _pinhole_ray_dirs(camera.image_size, camera.fx, camera.fy, camera.cx, camera.cy)


@functools.lru_cache(maxsize=4)
def _pinhole_ray_dirs(size: tuple[int, int], fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    W, H = size
    camera = CameraModel(K=np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), dist=np.zeros(5), image_size=size)
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    d = backproject_depth(camera, np.stack([u.ravel(), v.ravel()], axis=1), 1.0)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    d.flags.writeable = False
    return d


class _Buffers:
    """z-buffer (z in m along the optical axis), object ids, colour, specular."""

    def __init__(self, camera: CameraModel):
        (W, H), K = camera.image_size, camera.K
        self.W, self.H, self.K = W, H, K
        self.dirs = _ray_dirs(camera)
        self.dz = self.dirs[:, 2]
        self.z = np.full(W * H, np.inf)
        self.ids = np.full(W * H, -1, dtype=np.int32)
        self.rgb = np.zeros((W * H, 3))
        self.spec = np.zeros(W * H)

    def pixels_in_sphere(self, c: np.ndarray, rad: float) -> np.ndarray:
        """Flat indices of pixels whose ray may hit the sphere (c, rad); empty if behind."""
        if c[2] - rad <= 1e-3:
            return np.zeros(0, dtype=np.int64)
        K = self.K
        u, v = K[0, 0] * c[0] / c[2] + K[0, 2], K[1, 1] * c[1] / c[2] + K[1, 2]
        pr = 1.3 * max(K[0, 0], K[1, 1]) * rad / (c[2] - rad) + 2
        x0, x1 = max(int(u - pr), 0), min(int(u + pr) + 1, self.W)
        y0, y1 = max(int(v - pr), 0), min(int(v + pr) + 1, self.H)
        if x0 >= x1 or y0 >= y1:
            return np.zeros(0, dtype=np.int64)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        return (yy * self.W + xx).ravel()

    def pixels_near_segment(self, p0: np.ndarray, p1: np.ndarray, r: float) -> np.ndarray:
        """Flat indices of pixels within the projected radius (plus margin) of segment p0-p1."""
        K = self.K
        if min(p0[2], p1[2]) - r <= 1e-3:
            return self.pixels_in_sphere(0.5 * (p0 + p1), float(np.linalg.norm(p1 - p0)) / 2 + r)
        a = np.array([K[0, 0] * p0[0] / p0[2] + K[0, 2], K[1, 1] * p0[1] / p0[2] + K[1, 2]])
        b = np.array([K[0, 0] * p1[0] / p1[2] + K[0, 2], K[1, 1] * p1[1] / p1[2] + K[1, 2]])
        pr = 1.3 * max(K[0, 0], K[1, 1]) * r / (min(p0[2], p1[2]) - r) + 2
        x0, x1 = max(int(min(a[0], b[0]) - pr), 0), min(int(max(a[0], b[0]) + pr) + 1, self.W)
        y0, y1 = max(int(min(a[1], b[1]) - pr), 0), min(int(max(a[1], b[1]) + pr) + 1, self.H)
        if x0 >= x1 or y0 >= y1:
            return np.zeros(0, dtype=np.int64)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        ab = b - a
        lab = max(float(ab @ ab), 1e-12)
        w = np.clip(((xx - a[0]) * ab[0] + (yy - a[1]) * ab[1]) / lab, 0, 1)
        dist2 = (xx - a[0] - w * ab[0]) ** 2 + (yy - a[1] - w * ab[1]) ** 2
        keep = dist2 <= pr * pr
        return (yy * self.W + xx)[keep]

    def composite(self, idx: np.ndarray, t: np.ndarray, obj: int, rgb: np.ndarray, spec: np.ndarray):
        z = t * self.dz[idx]
        win = z < self.z[idx]
        i = idx[win]
        self.z[i] = z[win]
        self.ids[i] = obj
        self.rgb[i] = rgb[win]
        self.spec[i] = spec[win]


def _shade(n, d, light, base, *, ks: float, shin: float, ambient: float):
    """Lambert + Blinn-Phong. n, d : (N, 3) unit normals and rays; base : (N, 3). Returns rgb, spec."""
    n = np.where((np.sum(n * d, axis=1) > 0)[:, None], -n, n)  # face the camera
    ldir = -light
    diff = np.clip(n @ ldir, 0.0, None)
    hvec = unit_rows(ldir[None, :] - d)
    spec = ks * np.clip(np.sum(n * hvec, axis=1), 0.0, None) ** shin
    rgb = base * (ambient + 1.1 * (1 - ambient) * diff)[:, None] + spec[:, None]
    return rgb, spec


def _ray_sphere(d, c, rad):
    b = d @ c
    disc = b * b - (c @ c - rad * rad)
    ok = disc > 0
    sq = np.sqrt(np.where(ok, disc, 0.0))
    return ok, b - sq, b + sq


def _ray_ellipsoid(d, centre, axes, semis):
    """Ray (from the origin, unit d (N,3)) vs ellipsoid. Returns t (inf = miss), normals (N,3)."""
    o = (axes.T @ (-centre)) / semis
    dl = (d @ axes) / semis
    A = np.sum(dl * dl, axis=1)
    B = 2 * dl @ o
    C = o @ o - 1.0
    disc = B * B - 4 * A * C
    ok = disc > 0
    t = np.where(ok, (-B - np.sqrt(np.where(ok, disc, 0))) / (2 * A), np.inf)
    t = np.where(t > 0, t, np.inf)
    pl = o[None, :] + np.where(np.isfinite(t), t, 0)[:, None] * dl
    n = unit_rows((pl / semis) @ axes.T + 1e-12)
    return t, n


def _ray_capsule(d, p0, p1, r):
    """Ray (origin, unit d) vs capsule p0-p1 of radius r. Returns t (inf = miss), normals."""
    ba = p1 - p0
    oa = -p0
    baba = ba @ ba
    bard = d @ ba
    baoa = ba @ oa
    rdoa = d @ oa
    oaoa = oa @ oa
    a = baba - bard * bard
    b = baba * rdoa - baoa * bard
    c = baba * oaoa - baoa * baoa - r * r * baba
    h = b * b - a * c
    t = np.full(len(d), np.inf)
    hit = h >= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        tb = (-b - np.sqrt(np.where(hit, h, 0))) / np.where(np.abs(a) > 1e-18, a, 1e-18)
    y = baoa + tb * bard
    body = hit & (y > 0) & (y < baba) & (tb > 0)
    t[body] = tb[body]
    # caps
    for end, sel in ((p0, hit & ~body & (y <= 0)), (p1, hit & ~body & (y >= baba))):
        oc = -end
        bb = d[sel] @ oc
        cc = oc @ oc - r * r
        hh = bb * bb - cc
        okc = hh >= 0
        tc = np.where(okc, -bb - np.sqrt(np.where(okc, hh, 0)), np.inf)
        t[sel] = np.where(tc > 0, tc, np.inf)
    P = np.where(np.isfinite(t), t, 0)[:, None] * d
    w = P - p0
    yy = np.clip((w @ ba) / baba, 0, 1)
    n = unit_rows(w - yy[:, None] * ba[None, :] + 1e-12)
    return t, n


def _berry_f(P, berry: Berry):
    """Implicit function of the flesh at points P (..., 3): < 0 inside."""
    q = P - berry.top
    s = q @ berry.axis
    rho = np.linalg.norm(q - s[..., None] * berry.axis, axis=-1)
    u = s / berry.length
    r = profile_radius(u, radius=berry.radius, a=berry.a, b=berry.b)
    return np.where((u > 0) & (u < 1), rho - r, np.abs(rho) + 1e-3)


def _ray_berry(d, berry: Berry, *, n_steps: int = 32, n_bisect: int = 12):
    """Ray-march the flesh. Returns t (inf = miss), normals (N,3), u (N,), azimuth (N,).

    Along a ray from the camera, the axial coordinate u(t) = u0 + t u1 and the squared
    distance to the axis rho^2(t) = c0 + 2 t c1 + t^2 c2 are polynomials in t; the
    implicit rho^2 - r(u)^2 is marched on ``n_steps`` samples, then bisected.
    """
    c, rad = berry.bound
    ok, t0, t1 = _ray_sphere(d, c, rad)
    t = np.full(len(d), np.inf)
    nrm = np.zeros((len(d), 3))
    uu = np.zeros(len(d))
    az = np.zeros(len(d))
    if not ok.any():
        return t, nrm, uu, az
    ii = np.nonzero(ok)[0]
    dd, a0, a1 = d[ii], np.maximum(t0[ii], 1e-4), t1[ii]
    e, L = berry.axis, berry.length
    o = -berry.top  # camera centre relative to the top
    so, sd = o @ e, dd @ e
    op = o - so * e  # perpendicular parts
    dp = dd - sd[:, None] * e[None, :]
    c0, c1, c2 = op @ op, dp @ op, np.sum(dp * dp, axis=1)
    us = u_star(berry.a, berry.b)
    k2 = (berry.radius / (us**berry.a * (1 - us) ** berry.b)) ** 2
    a2, b2 = 2 * berry.a, 2 * berry.b

    def f(tt, rows=slice(None)):
        u = (so + tt * sd[rows]) / L
        rho2 = c0 + 2 * tt * c1[rows] + tt * tt * c2[rows]
        uc = np.clip(u, 1e-9, 1 - 1e-9)
        r2 = k2 * uc**a2 * (1 - uc) ** b2
        return np.where((u > 0) & (u < 1), rho2 - r2, 1.0)

    ts = a0[:, None] + (a1 - a0)[:, None] * np.linspace(0.0, 1.0, n_steps)[None, :]
    u_s = (so + ts * sd[:, None]) / L
    rho2 = c0 + 2 * ts * c1[:, None] + ts * ts * c2[:, None]
    # coarse march on a look-up table of r^2(u) (the bisection below is exact)
    lut_u = np.linspace(0.0, 1.0, 513)
    lut = k2 * lut_u**a2 * (1 - lut_u) ** b2
    inside = rho2 < np.interp(u_s, lut_u, lut, left=-1.0, right=-1.0)
    has = inside.any(axis=1)
    if not has.any():
        return t, nrm, uu, az
    rows = np.nonzero(has)[0]
    first = np.argmax(inside[rows], axis=1)
    dd = dd[rows]
    hi = ts[rows, first]
    lo = ts[rows, np.maximum(first - 1, 0)]
    for _ in range(n_bisect):
        mid = 0.5 * (lo + hi)
        fin = f(mid, rows) < 0
        hi = np.where(fin, mid, hi)
        lo = np.where(fin, lo, mid)
    th = hi
    P = th[:, None] * dd
    q = P - berry.top
    s = q @ berry.axis
    radial = q - s[:, None] * berry.axis
    rho = np.linalg.norm(radial, axis=1)
    qr = radial / np.maximum(rho, 1e-9)[:, None]
    u = np.clip(s / berry.length, 1e-4, 1 - 1e-4)
    g = profile_radius(u, radius=berry.radius, a=berry.a, b=berry.b)
    drds = g * (berry.a / u - berry.b / (1 - u)) / berry.length
    n = unit_rows(qr - drds[:, None] * berry.axis)
    e1, e2 = perp_basis(berry.axis)
    sel = ii[rows]
    t[sel] = th
    nrm[sel] = n
    uu[sel] = u
    az[sel] = np.arctan2(qr @ e2, qr @ e1)
    return t, nrm, uu, az


def _berry_albedo(berry: Berry, u, az, shading: ShadingConfig):
    """Flesh colour at (u, azimuth): pale before the ripening front, red after it
    (``shading.flesh.<ripeness>``); achenes."""
    flesh = getattr(shading.flesh, berry.ripeness)
    red, pale = np.array(flesh.red, dtype=float), np.array(flesh.pale, dtype=float)
    if berry.ripeness == "unripe":
        pale = pale * (0.9 + 0.15 * u[:, None])  # greener at the shoulder
    m = 1.0 / (1.0 + np.exp(-(u - berry.front) / 0.06))
    base = pale * (1 - m)[:, None] + red * m[:, None] + berry.colour_jitter
    # achenes: a grid in (arc length, azimuth); seeds yellowish on red, green on pale
    s = u * berry.length
    k = max(int(round(2 * np.pi * berry.radius / 0.0035)), 6)
    row = s / 0.0032
    phase = np.floor(row) * 0.5
    fx = (az / (2 * np.pi) * k + phase) % 1.0 - 0.5
    fy = row % 1.0 - 0.5
    seed = (fx * fx + fy * fy) < 0.045
    seedcol = np.where(m[:, None] > 0.5, np.array(shading.achene_on_red, dtype=float), np.array(shading.achene_on_pale, dtype=float))
    base = np.where(seed[:, None], 0.6 * base + 0.4 * seedcol, base)
    return np.clip(base, 0, 1)


def _leaf_hit(d, leaf: Leaf):
    denom = d @ leaf.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (leaf.centre @ leaf.normal) / denom
    t = np.where(np.isfinite(t) & (t > 0), t, np.inf)
    P = np.where(np.isfinite(t), t, 0)[:, None] * d - leaf.centre
    e2 = np.cross(leaf.normal, leaf.e1)
    x = (P @ leaf.e1) / leaf.half_length
    y = (P @ e2) / leaf.half_width
    width = np.sqrt(np.clip(1 - x * x, 0, None)) * (1 - 0.12 * np.abs(np.sin(np.pi * leaf.serration * (x + 1) / 2)))
    inside = np.abs(y) < width * (0.75 + 0.25 * (x + 1) / 2)  # broader towards the apex
    t = np.where(inside, t, np.inf)
    return t, x, y


def render_scene(scene: Scene, *, shading: ShadingConfig) -> dict[str, np.ndarray]:
    """Ray-cast ``scene`` into a z-buffer, its materials ``shading`` (params ``synth.shading``).

    Returns rgb (H, W, 3) float 0-1 (noise-free), z (H, W) float m (inf = nothing), ids
    (H, W) int32 (-1 background, 1000+j leaf j, 2000 truss stems, 10 + 3k + part for
    berry k: part 0 flesh, 1 calyx, 2 peduncle), spec (H, W) specular intensity, and
    flesh: list of (flat pixel indices, z) of every berry's un-occluded flesh.
    """
    W, H = scene.camera.image_size
    buf = _Buffers(scene.camera)
    d_all = buf.dirs
    light = scene.light
    # background plane z = z0 + tilt * y (mulch / distant foliage), textured with smooth noise
    bg = scene.background
    brng = np.random.default_rng(bg["seed"])
    dz, dy = buf.dz, buf.dirs[:, 1]
    tb = bg["z0"] / (dz - bg["tilt"] * dy)
    tb = np.where(tb > 0, tb, bg["z0"])
    import cv2

    noise = cv2.resize(brng.random((H // 16 + 1, W // 16 + 1)), (W, H), interpolation=cv2.INTER_CUBIC).ravel()
    fine = cv2.resize(brng.random((H // 4 + 1, W // 4 + 1)), (W, H), interpolation=cv2.INTER_LINEAR).ravel()
    if bg["kind"] == "mulch":
        col = np.array(shading.mulch_rgb, dtype=float)[None, :] * (0.6 + 0.8 * fine[:, None]) + 0.05 * (noise > 0.8)[:, None]
    else:
        col = np.array(shading.foliage_rgb, dtype=float)[None, :] * (0.4 + 1.0 * noise[:, None]) * (0.8 + 0.4 * fine[:, None])
    buf.z = tb * dz
    buf.rgb = np.clip(col, 0, 1)

    for j, leaf in enumerate(scene.leaves):
        idx = buf.pixels_in_sphere(leaf.centre, leaf.half_length * 1.05)
        if idx.size == 0:
            continue
        d = d_all[idx]
        t, x, y = _leaf_hit(d, leaf)
        m = np.isfinite(t)
        if not m.any():
            continue
        idx, d, t, x, y = idx[m], d[m], t[m], x[m], y[m]
        vein = (np.abs(y) < 0.05) | (np.abs(((y - 0.35 * np.abs(x)) * 4) % 1 - 0.5) < 0.04)
        base = leaf.colour[None, :] * (0.85 + 0.25 * vein[:, None]) * (1 + 0.1 * x[:, None])
        rgb, spec = _shade(np.repeat(leaf.normal[None, :], len(d), 0), d, light, base, ks=shading.leaf.ks,
                           shin=shading.leaf.shininess, ambient=shading.ambient)
        buf.composite(idx, t, 1000 + j, rgb, spec)

    for p0, p1, r in scene.stems:
        idx = buf.pixels_near_segment(p0, p1, r)
        if idx.size == 0:
            continue
        t, n = _ray_capsule(d_all[idx], p0, p1, r)
        m = np.isfinite(t)
        rgb, spec = _shade(n[m], d_all[idx][m], light, np.tile(shading.stem.rgb, (m.sum(), 1)), ks=shading.stem.ks,
                           shin=shading.stem.shininess, ambient=shading.ambient)
        buf.composite(idx[m], t[m], 2000, rgb, spec)

    flesh = []
    for k, berry in enumerate(scene.berries):
        base_id = 10 + 3 * k
        c, rad = berry.bound
        idx = buf.pixels_in_sphere(c, rad)
        fl_idx, fl_z = np.zeros(0, dtype=np.int64), np.zeros(0)
        if idx.size:
            d = d_all[idx]
            t, n, u, az = _ray_berry(d, berry)
            m = np.isfinite(t)
            if m.any():
                alb = _berry_albedo(berry, u[m], az[m], shading)
                rgb, spec = _shade(n[m], d[m], light, alb, ks=getattr(shading.flesh, berry.ripeness).ks,
                                   shin=shading.flesh_shininess, ambient=shading.ambient)
                buf.composite(idx[m], t[m], base_id, rgb, spec)
                fl_idx, fl_z = idx[m], t[m] * buf.dz[idx[m]]
        flesh.append((fl_idx, fl_z))
        # calyx
        for centre, axes, semis in berry.sepals:
            idx = buf.pixels_in_sphere(centre, float(semis.max()))
            if idx.size == 0:
                continue
            d = d_all[idx]
            t, n = _ray_ellipsoid(d, centre, axes, semis)
            m = np.isfinite(t)
            if not m.any():
                continue
            base = np.tile(shading.calyx.rgb, (m.sum(), 1))
            rgb, spec = _shade(n[m], d[m], light, base, ks=shading.calyx.ks, shin=shading.calyx.shininess,
                               ambient=shading.ambient)
            buf.composite(idx[m], t[m], base_id + 1, rgb, spec)
        # peduncle
        for p0, p1 in zip(berry.peduncle[:-1], berry.peduncle[1:]):
            idx = buf.pixels_near_segment(p0, p1, berry.peduncle_r)
            if idx.size == 0:
                continue
            d = d_all[idx]
            t, n = _ray_capsule(d, p0, p1, berry.peduncle_r)
            m = np.isfinite(t)
            if not m.any():
                continue
            base = np.tile(shading.peduncle.rgb, (m.sum(), 1))
            rgb, spec = _shade(n[m], d[m], light, base, ks=shading.peduncle.ks, shin=shading.peduncle.shininess,
                               ambient=shading.ambient)
            buf.composite(idx[m], t[m], base_id + 2, rgb, spec)

    return {
        "rgb": buf.rgb.reshape(H, W, 3),
        "z": buf.z.reshape(H, W),
        "ids": buf.ids.reshape(H, W),
        "spec": buf.spec.reshape(H, W),
        "flesh": flesh,
    }



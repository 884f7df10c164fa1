"""A metric solid of revolution about the berry's top -> bottom axis, from one RGB-D view.

Per berry: the mask's pixels become viewing rays (:func:`lab.camera.backproject_depth` at unit depth), rotated so
that the berry sits on the optical axis (*rectification*: the ray through the middle of the
axis becomes +z; a berry off the image centre is then seen as if in front of the camera, so
its silhouette is not stretched by the perspective). In that rectified view the mask is cut
into slices perpendicular to the image of the axis (top key-point -> bottom key-point); each
slice's mask area (every pixel weighted by its rectified solid angle) over its width gives the
silhouette width on either side of the axis, hence a radius per slice. The metric scale comes
from the depth: the surface seen near the axis lies one radius in front of it, so the axis's
distance along each slice is ``z_front / (1 - r)`` (radius in rectified normalised units), fitted
as a line along the axis (the axis may lean towards the camera; the fit gives its tilt). The
volume is ``sum(pi R^2 dS)`` with metric radii ``R`` and axis steps ``dS``; a weight is that
volume times one density fitted on the training split.

Noisy or missing key-points: the axis is re-fitted to the mask (the line through the
slices' mid-points, ``axis_refit`` iterations), and without key-points it is the mask's
principal axis (:func:`lab.geometry.principal_axis`) with the mask's own extent.

Flags (camera-side, no truth): ``revolution_fill`` (mask area / the solid's silhouette area),
``frame_cut`` (the mask touches the image border),
``kp_hidden`` (the top or bottom key-point annotated/predicted as not visible),
``asymmetric`` (the two sides of the axis differ: one is likely occluded).

>>> import numpy as np
>>> from lab.camera import CameraModel
>>> cam = CameraModel.from_params({"fx": 600, "fy": 600, "cx": 320, "cy": 240, "width": 640, "height": 480})
>>> v, u = np.mgrid[0:480, 0:640]
>>> x, y = (u - 320) / 600, (v - 240) / 600
>>> a, b = 1 + x**2 + y**2, -2 * 0.4          # a sphere of radius 2 cm, 40 cm in front
>>> disc = b**2 - 4 * a * (0.4**2 - 0.02**2)
>>> mask = disc > 0
>>> depth = np.where(mask, np.round(1000 * (-b - np.sqrt(np.where(mask, disc, 0))) / (2 * a)), 0).astype(np.uint16)
>>> r = revolution_volume(depth, mask, cam, top_uv=(320, 210), bottom_uv=(320, 270), slice_px=1.5,
...                       axis_refit=0, end_margin_px=4.0, radius="mean", tilt=True)
>>> round(r["revolution_volume_cm3"] / (4 / 3 * np.pi * 2.0**3), 2)
1.0
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
from scipy.spatial.transform import Rotation

from ..camera import CameraModel, backproject_depth
from ..geometry import principal_axis

__all__ = ["REVOLUTION_COLUMNS", "fast_median", "mask_box", "rectifying_rotation", "revolution_volume", "perturb_mask", "fit_density"]

#: columns :func:`revolution_volume` adds to a berry's feature row
REVOLUTION_COLUMNS = ("revolution_volume_cm3", "revolution_length_mm", "revolution_tilt_deg", "axis_depth_m",
                      "revolution_fill", "frame_cut", "kp_hidden", "asymmetric")
#: pixels whose lateral offset is within this share of the slice radius give the axis depth
_NEAR_AXIS = 0.7
#: a side narrower than this share of the other (over the slices) flags the berry as asymmetric
_ASYM_RATIO = 0.75
#: a slice narrower than the concave envelope by more than this share is bridged (hidden)
_HULL_GAP = 0.05
#: tilt fits need at least this many depth pixels
_MIN_DEPTH_PX = 8


def fast_median(a: np.ndarray) -> float:
    """``np.median`` of a 1-D float array, the same value (one partition, no wrapper layers:
    the per-berry features take several medians of a few hundred values each).

    >>> x = np.array([3.0, 1.0, 4.0, 1.5]); bool(fast_median(x) == np.median(x)), bool(fast_median(x[:3]) == np.median(x[:3]))
    (True, True)
    """
    a = np.asarray(a, float).ravel()
    n = a.size
    if n == 0 or np.isnan(a).any():
        return float(np.median(a))
    h = n // 2
    if n % 2:
        return float(np.partition(a, h)[h])
    p = np.partition(a, (h - 1, h))
    return float((p[h - 1] + p[h]) / 2.0)


def mask_box(mask) -> tuple[int, int, int, int]:
    """``cv2.boundingRect`` (x0, y0, width, height) of a bool mask, without a full-image copy:
    pycocotools' masks are Fortran-ordered, and converting one to C-ordered uint8 costs more
    than all of a berry's features (all zeros: (0, 0, 0, 0)).

    >>> m = np.zeros((6, 8), bool); m[1:3, 2:7] = True
    >>> mask_box(m), mask_box(np.asfortranarray(m))
    ((2, 1, 5, 2), (2, 1, 5, 2))
    """
    import cv2

    m = np.asarray(mask, bool)
    if m.flags.c_contiguous:
        return tuple(int(a) for a in cv2.boundingRect(m.view(np.uint8)))
    if m.flags.f_contiguous:
        y0, x0, bh, bw = cv2.boundingRect(m.T.view(np.uint8))
        return int(x0), int(y0), int(bw), int(bh)
    return tuple(int(a) for a in cv2.boundingRect(np.ascontiguousarray(m, dtype=np.uint8)))


def rectifying_rotation(ray) -> np.ndarray:
    """(3, 3) rotation R with ``R @ unit(ray) = +z`` (the smallest such rotation).

    >>> R = rectifying_rotation([0.3, -0.2, 1.0])
    >>> np.abs(np.round(R @ (np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])), 9)).tolist()
    [0.0, 0.0, 1.0]
    """
    d = np.asarray(ray, float)
    d = d / np.linalg.norm(d)
    ax = np.array([d[1], -d[0], 0.0])  # d x z: the rotation's axis, |d x z| = sin(angle)
    s, c = float(np.linalg.norm(ax)), float(d[2])
    if s < 1e-12:
        return np.eye(3)
    return Rotation.from_rotvec(ax * (math.atan2(s, c) / s)).as_matrix()


def _rectified(R: np.ndarray, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rays (N, 3) -> rectified normalised coordinates (N, 2) and the rotated rays (N, 3)."""
    q = rays @ R.T
    return q[:, :2] / q[:, 2:3], q


def _slices(st: np.ndarray, w: np.ndarray, half: float, half_n: float, lo: float, hi: float, step: float):
    """Per-slice area on each side of the axis -> (edges (n+1,), left (n,), right (n,), bin (N,)).

    st : (N, 2) pixel centres (along, across the axis); w : (N,) their areas; half / half_n :
    half the footprint of a pixel along / across the axis (half <= step / 2). Each pixel's area
    is shared between the (at most two) slices its footprint overlaps, so the slice areas do not
    alias with the pixel grid (a slice 1.5 pixels wide would otherwise hold one or two pixel
    rows in turn), and a pixel the axis crosses is shared between the two sides.
    """
    n = max(int(np.ceil((hi - lo) / step)), 1)
    a = (st[:, 0] - half - lo) / step  # footprint start, in slices
    j = np.floor(a).astype(int)
    first = np.clip((j + 1 - a) * step / (2 * half), 0.0, 1.0)  # share in slice j, the rest in j + 1
    share_left = np.clip(0.5 - st[:, 1] / (2 * half_n), 0.0, 1.0)
    jj = np.clip(j + 1, 0, n + 1)
    out = []
    for ws in (w * share_left, w * (1 - share_left)):
        acc = np.bincount(jj, weights=ws * first, minlength=n + 2)[: n + 2]
        acc += np.bincount(np.clip(jj + 1, 0, n + 1), weights=ws * (1 - first), minlength=n + 2)[: n + 2]
        out.append(acc[1:-1] / step)
    k = np.floor((st[:, 0] - lo) / step).astype(int)
    return lo + step * np.arange(n + 1), out[0], out[1], np.where((k >= 0) & (k < n), k, -1)


def _upper_hull_profile(s: np.ndarray, r: np.ndarray, ends: tuple[float, float]) -> np.ndarray:
    """The least concave profile above the radii of the slices between the axis's ends (the
    others are kept): slices a leaf or a neighbour hides (both sides short) are bridged by
    their visible neighbours.

    >>> _upper_hull_profile(np.arange(5.0), np.array([1.0, 2.0, 0.0, 2.0, 1.0]), (-1.0, 5.0)).tolist()
    [1.0, 2.0, 2.0, 2.0, 1.0]
    """
    inside = (s >= ends[0]) & (s <= ends[1])
    if inside.sum() < 3:
        return r
    xs, ys = s[inside], r[inside]
    # Andrew's monotone chain (upper part) on Python floats: the same float64 arithmetic as
    # on numpy scalars, without their per-element indexing cost
    px, py = xs.tolist(), ys.tolist()
    hull: list[int] = []
    for i, (xi, yi) in enumerate(zip(px, py)):
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            if (px[b] - px[a]) * (yi - py[a]) - (py[b] - py[a]) * (xi - px[a]) >= 0:
                hull.pop()
            else:
                break
        hull.append(i)
    out = r.copy()
    env = np.interp(xs, xs[hull], ys[hull])
    # only slices well below the envelope are hidden ones: the rest keep their own (pixel-noisy,
    # unbiased) radius, which the envelope, riding on the noise's peaks, would inflate
    out[inside] = np.where(ys < (1.0 - _HULL_GAP) * env, env, ys)
    return out


def _line_fit(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Weighted least-squares line y = slope x + icpt -> (slope, icpt).

    >>> _line_fit(np.array([0.0, 1.0, 2.0]), np.array([1.0, 3.0, 5.0]), np.ones(3))
    (2.0, 1.0)
    """
    sw = w.sum()
    mx, my = (w * x).sum() / sw, (w * y).sum() / sw
    vx = (w * (x - mx) ** 2).sum()
    slope = float((w * (x - mx) * (y - my)).sum() / vx) if vx > 0 else 0.0
    return slope, float(my - slope * mx)


def _refit_axis(xy, w, origin, direction, lo, hi, step):
    """One re-fit: the line through the slices' area-weighted mid-points -> (origin, direction)."""
    n = np.array([-direction[1], direction[0]])
    st = np.column_stack([(xy - origin) @ direction, (xy - origin) @ n])
    nb = max(int(np.ceil((hi - lo) / step)), 1)
    k = np.clip(np.floor((st[:, 0] - lo) / step).astype(int), 0, nb - 1)
    area = np.bincount(k, weights=w, minlength=nb)
    ok = area > 0
    if ok.sum() < 3:
        return origin, direction
    sc = lo + step * (np.arange(nb) + 0.5)
    mid = np.bincount(k, weights=w * st[:, 1], minlength=nb)[ok] / area[ok]
    slope, icpt = _line_fit(sc[ok], mid, area[ok])
    new_dir = direction + slope * n
    new_dir /= np.linalg.norm(new_dir)
    return origin + icpt * n, new_dir


def revolution_volume(depth_mm: np.ndarray, mask: np.ndarray, camera: CameraModel, *,
                      top_uv: Optional[tuple], bottom_uv: Optional[tuple], slice_px: float, axis_refit: int,
                      end_margin_px: float, radius: str, tilt: bool, kp_hidden: bool = False,
                      box: Optional[tuple] = None) -> dict:
    """Volume of the solid of revolution of one berry, and its flags.

    depth_mm : (H, W) uint16, mm (0 = hole); mask : (H, W) bool; top_uv / bottom_uv : (u, v)
    pixels of the top (calyx) and bottom (tip) key-points, or both None (the mask's principal
    axis and extent); slice_px : slice width, pixels; axis_refit : re-fits of the axis to the
    mask (0: the key-points' axis as given); end_margin_px : the slices run this far past
    either key-point (the mask bounds them); radius : ``"mean"`` of the two sides' half-widths
    or their ``"max"`` (a side hidden by a leaf does not shrink the berry); box : the mask's
    :func:`mask_box`, when the caller has it.
    tilt : fit the axis's lean towards the camera from the depth (False: the axis is taken
    parallel to the image plane; a lean fitted on a self-occluded berry overshoots).
    Returns {revolution_volume_cm3, revolution_length_mm, revolution_tilt_deg, axis_depth_m
    (camera z of the axis's middle, m), revolution_fill (the mask's area over the solid's own
    silhouette: below 1 where something hides the berry), frame_cut, kp_hidden, asymmetric}
    (volume NaN when the mask or its depth is empty).
    """
    mask = np.asarray(mask, bool)
    H, W = mask.shape
    x0, y0, bw, bh = mask_box(mask) if box is None else box
    out = {"revolution_volume_cm3": np.nan, "revolution_length_mm": np.nan, "revolution_tilt_deg": np.nan,
           "axis_depth_m": np.nan, "revolution_fill": np.nan,
           "frame_cut": float(x0 == 0 or y0 == 0 or x0 + bw >= W or y0 + bh >= H) if bw else 0.0,
           "kp_hidden": float(bool(kp_hidden)), "asymmetric": 0.0}
    if bw == 0 or bh == 0:
        return out
    v, u = np.nonzero(mask[y0 : y0 + bh, x0 : x0 + bw])
    u, v = u + x0, v + y0
    z = depth_mm[v, u].astype(float) * 1e-3
    uv = np.column_stack([u, v]).astype(float)
    have_kp = top_uv is not None and bottom_uv is not None
    kp = np.array([top_uv, bottom_uv], float) if have_kp else np.zeros((0, 2))
    rays = backproject_depth(camera, np.concatenate([uv, kp]), 1.0)  # [x, y, 1], undistorted
    centre = rays[-2:].mean(axis=0) if have_kp else rays[: len(uv)].mean(axis=0)
    R = rectifying_rotation(centre)
    xy_all, q = _rectified(R, rays)
    xy, q = xy_all[: len(uv)], q[: len(uv)]
    # each pixel's rectified area: (1 / fx fy) / q_z^3 (a homography with det 1 applied to [x, y, 1])
    w = 1.0 / (camera.fx * camera.fy * q[:, 2] ** 3)
    f = 0.5 * (camera.fx + camera.fy)
    step = slice_px / f
    margin = end_margin_px / f
    if have_kp:
        t_xy, b_xy = xy_all[-2], xy_all[-1]
        length = float(np.linalg.norm(b_xy - t_xy))
        if length <= 1.0 / f:  # key-points on one pixel: no axis, fall back to the mask's
            have_kp = False
    if have_kp:
        origin, d = t_xy, (b_xy - t_xy) / length
        lo, hi = -margin, length + margin
        s_t, s_b = 0.0, length
        for _ in range(int(axis_refit)):
            origin, d = _refit_axis(xy, w, origin, d, lo, hi, step)
            s_t, s_b = (t_xy - origin) @ d, (b_xy - origin) @ d
            lo, hi = s_t - margin, s_b + margin
    else:
        d, _ = principal_axis(xy)
        origin = xy.mean(axis=0)
        s = (xy - origin) @ d
        lo, hi = float(s.min()) - step, float(s.max()) + step
    nrm = np.array([-d[1], d[0]])
    st = np.column_stack([(xy - origin) @ d, (xy - origin) @ nrm])
    half = 0.5 * (abs(d[0]) + abs(d[1])) / f
    if 2 * half > step:
        raise ValueError(f"slice_px {slice_px} must be at least a pixel's footprint along the axis ({2 * half * f:.2f} px)")
    half_n = 0.5 * (abs(d[0]) + abs(d[1])) / f  # the footprint across the axis: the same for a square pixel
    edges, left, right, k = _slices(st, w, half, half_n, lo, hi, step)
    if radius in ("max", "hull"):
        r = np.maximum(left, right)
    elif radius == "mean":
        r = 0.5 * (left + right)
    else:
        raise ValueError(f"radius must be 'mean', 'max' or 'hull', got {radius!r}")
    if radius == "hull":
        sc0 = 0.5 * (edges[:-1] + edges[1:])
        # the end slices stay as seen: a flat end seen in perspective spills into them
        ends = (s_t + step, s_b - step) if have_kp else (lo + 2 * step, hi - 2 * step)
        r = _upper_hull_profile(sc0, r, ends)
    big = r > 0.5 * r.max() if r.max() > 0 else r > 0
    if big.any():
        lw, rw = left[big].sum(), right[big].sum()
        out["asymmetric"] = float(min(lw, rw) < _ASYM_RATIO * max(lw, rw))
    # the axis's distance: z_front / (1 - sqrt(r^2 - t^2)) near the axis, per pixel, on a line along s
    zr = z * q[:, 2]  # the rays are [x, y, 1] (scaled by z: the point): its rectified depth
    rk = np.where(k >= 0, r[np.clip(k, 0, len(r) - 1)], 0.0)
    near = (z > 0) & (k >= 0) & (np.abs(st[:, 1]) < _NEAR_AXIS * rk)
    if near.sum() < _MIN_DEPTH_PX:
        near = (z > 0) & (k >= 0)
    if near.sum() == 0:
        return out
    bulge = np.sqrt(np.clip(rk[near] ** 2 - st[near, 1] ** 2, 0.0, None))
    za = zr[near] / (1.0 - bulge)
    sn = st[near, 0]
    med = fast_median(za)
    keep = np.abs(za - med) <= max(3 * 1.4826 * fast_median(np.abs(za - med)), 2e-3)
    if tilt and keep.sum() >= _MIN_DEPTH_PX and np.ptp(sn[keep]) > 4 * step:
        slope, icpt = _line_fit(sn[keep], za[keep], np.ones(int(keep.sum())))
    else:
        slope, icpt = 0.0, fast_median(za[keep])
    sc = 0.5 * (edges[:-1] + edges[1:])
    zs = icpt + slope * sc
    # the axis in 3-D (rectified frame): Z(s) [origin + s d, 1]; metric radius r Z
    ze = icpt + slope * edges
    axis3 = ze[:, None] * np.column_stack([origin[0] + edges * d[0], origin[1] + edges * d[1], np.ones_like(edges)])
    ds = np.linalg.norm(np.diff(axis3, axis=0), axis=1)
    vol = float(np.sum(np.pi * (r * zs) ** 2 * ds))
    used = r > 0
    span = ds[used].sum() if used.any() else 0.0
    out["revolution_volume_cm3"] = vol * 1e6
    sil = 2.0 * r.sum() * step  # the solid's own silhouette (rectified units): what an unoccluded view would show
    out["revolution_fill"] = float(w.sum() / sil) if sil > 0 else np.nan
    mid = 0.5 * (edges[0] + edges[-1])
    out["axis_depth_m"] = float((icpt + slope * mid) / np.linalg.norm(centre))  # camera z of the axis's middle
    out["revolution_length_mm"] = float(span * 1e3)
    along = np.linalg.norm(axis3[-1] - axis3[0])
    out["revolution_tilt_deg"] = float(np.degrees(np.arcsin(np.clip((ze[-1] - ze[0]) / along, -1, 1)))) if along > 0 else 0.0
    return out


def perturb_mask(mask: np.ndarray, px: int) -> np.ndarray:
    """The mask dilated (``px > 0``) or eroded (``px < 0``) by ``|px|`` pixels (3 x 3 cross steps).

    >>> m = np.zeros((9, 9), bool); m[3:6, 3:6] = True
    >>> int(perturb_mask(m, 1).sum()), int(perturb_mask(m, -1).sum())
    (21, 1)
    """
    import cv2

    mask = np.asarray(mask, bool)
    if px == 0:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    op = cv2.dilate if px > 0 else cv2.erode
    out = np.zeros(mask.shape, bool)
    x0, y0, bw, bh = mask_box(mask)
    if bw == 0:
        return out
    # only the box grown by |px| + 1 can change: the same result as on the whole image, without
    # its copies (the zero border stands for the zeros around the box)
    g = abs(int(px)) + 1
    ya, yb, xa, xb = max(y0 - g, 0), min(y0 + bh + g, mask.shape[0]), max(x0 - g, 0), min(x0 + bw + g, mask.shape[1])
    m8 = np.ascontiguousarray(mask[ya:yb, xa:xb], dtype=np.uint8)
    out[ya:yb, xa:xb] = op(m8, k, iterations=abs(int(px)), borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    return out


def fit_density(weight_g, volume_cm3) -> float:
    """One density (g/cm^3) from training berries: the median of weight / volume (NaN volumes dropped).

    >>> fit_density([10.0, 20.0, 33.0], [10.0, 20.0, 30.0])
    1.0
    """
    wgt, vol = np.asarray(weight_g, float), np.asarray(volume_cm3, float)
    ok = np.isfinite(vol) & (vol > 0) & np.isfinite(wgt)
    if not ok.any():
        raise ValueError("fit_density: no training berry with a finite positive volume")
    return float(np.median(wgt[ok] / vol[ok]))

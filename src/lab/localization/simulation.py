"""The simulated scene of P2's experiment and the four methods that locate each target.

See :mod:`lab.localization` for the set-up; public results are in millimetres.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from ..camera import (
    CameraModel,
    RigidTransform,
    backproject_depth,
    load_camera,
    pixel_to_ray,
    plane_hypothesis,
    project,
    rotation_matrix,
    stereo_depth_sd,
)
from ..picking import picking_point_3d
from .config import METHODS, LocalizationConfig

__all__ = ["Cameras", "build_cameras", "simulated_camera_pose", "plane_error_closed_form", "simulate",
           "detector_mask", "mask_median_depth", "nearest_picking_depth", "picking_rule", "median_peduncle_radius",
           "resolve_stem_offset"]

#: median of sqrt(1 - rho^2) over a disc: the visible surface of a sphere of radius r
#: lies, at the median mask pixel, sqrt(1/2) r in front of its centre.
_MEDIAN_SURFACE = np.sqrt(0.5)

# camera axes in the base frame when facing the plane: x -> x, y (down) -> -z, z -> y
_R_FACING = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_UP = np.array([0.0, 0.0, 1.0])
_TOWARDS_CAMERA = np.array([0.0, -1.0, 0.0])


@dataclass(frozen=True)
class Cameras:
    """The cameras of one run: the RGB camera the scene is rendered with (``plane_truth``),
    the one the plane hypothesis computes with (``plane_est``: recovered K if calibration
    error is on) and the RGB-D camera (``rgbd``, factory intrinsics, exact)."""

    plane_truth: CameraModel
    plane_est: CameraModel
    rgbd: CameraModel


def build_cameras(params: LocalizationConfig, *, camera_truth: dict, camera_json=None) -> Cameras:
    """Cameras from the ``localization`` params.

    camera_truth : params dict of P2's true camera (``calibration.truth``);
    camera_json : the calibration stage's recovered ``camera.json`` (used when
    ``errors.calibration`` is on). ``plane_camera: d435i`` runs the plane hypothesis on
    the D435i instead.
    """
    rgbd = CameraModel.from_params(params.rgbd_camera)
    if params.plane_camera == "d435i":
        return Cameras(rgbd, rgbd, rgbd)
    truth = CameraModel.from_params(camera_truth)
    est = truth
    if params.errors.calibration:
        if camera_json is None:
            raise ValueError("errors.calibration is on but no camera_json was given")
        est = load_camera(camera_json)
        if tuple(est.image_size) != tuple(truth.image_size):
            raise ValueError(
                f"{camera_json}: image size {est.image_size} differs from the truth camera's {truth.image_size}"
            )
    return Cameras(truth, est, rgbd)


def simulated_camera_pose(params: LocalizationConfig, angle_deg: float) -> RigidTransform:
    """``T_base_cam`` for a camera angle: the mount (``camera_mount``: camera centre in the
    base frame, ``translation_mm``; extra ``rotation_deg``) turned by ``angle_deg`` about
    ``angle_axis``, starting from the optical axis along base +y (facing the plane)."""
    mount = RigidTransform.from_params(dataclasses.asdict(params.camera_mount))
    turn = rotation_matrix(params.angle_axis, angle_deg)
    return RigidTransform(turn @ mount.R @ _R_FACING, mount.t)


def plane_error_closed_form(deviation_mm, ray_base, plane_normal) -> np.ndarray:
    """Error of the plane hypothesis for a point ``deviation_mm`` off the plane (along the
    normal), with a perfect pixel: the ray runs on to the plane, so the error is
    ``|deviation| / |cos(phi)|``, phi the angle between the viewing ray and the normal.

    ray_base : (N, 3) viewing directions; plane_normal : (3,) -> (N,) mm.
    """
    d = np.atleast_2d(np.asarray(ray_base, dtype=float))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    n = np.asarray(plane_normal, dtype=float) / np.linalg.norm(plane_normal)
    return np.abs(np.asarray(deviation_mm, dtype=float)) / np.abs(d @ n)


# --------------------------------------------------------------------------- scene


def _draw(rng: np.random.Generator, spec, n: int) -> np.ndarray:
    """n draws from a fixed number, a [low, high] uniform range or a distribution dict
    ``{dist: normal, mean, sd}`` / ``{dist: uniform, low, high}``."""
    if isinstance(spec, (int, float)):
        return np.full(n, float(spec))
    if isinstance(spec, (list, tuple)):
        lo, hi = spec
        return rng.uniform(lo, hi, n)
    kind = spec["dist"]
    if kind == "normal":
        return rng.normal(spec["mean"], spec["sd"], n)
    if kind == "uniform":
        return rng.uniform(spec["low"], spec["high"], n)
    raise ValueError(f"unknown distribution {kind!r} (normal or uniform)")


def _half_fov(cam: CameraModel) -> tuple[float, float]:
    """tan of the smaller half field of view in x and y (undistorted, from K)."""
    w, h = cam.image_size
    return min(cam.cx, w - cam.cx) / cam.fx, min(cam.cy, h - cam.cy) / cam.fy


def _cast(origin, dirs, centre, radius, stem_bottom, stem_top, stem_radius, backdrop_y):
    """Range along unit rays ``origin + s dirs`` (base frame, metres) to the nearest of:
    the berry sphere, its vertical peduncle cylinder, the backdrop plane y = backdrop_y.

    Returns (s, what) with what 0 = berry, 1 = peduncle, 2 = backdrop, -1 = nothing.
    """
    n = len(dirs)
    hits = np.full((n, 3), np.inf)
    oc = origin - centre
    b = dirs @ oc
    disc = b**2 - (oc @ oc - radius**2)
    ok = disc >= 0
    s = -b - np.sqrt(np.where(ok, disc, 0.0))
    hits[ok & (s > 0), 0] = s[ok & (s > 0)]
    # vertical cylinder through the berry centre
    dxy, oxy = dirs[:, :2], (origin - centre)[:2]
    a = np.einsum("ij,ij->i", dxy, dxy)
    bb = dxy @ oxy
    disc = bb**2 - a * (oxy @ oxy - stem_radius**2)
    ok = (disc >= 0) & (a > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (-bb - np.sqrt(np.where(ok, disc, 0.0))) / a
    zc = origin[2] + s * dirs[:, 2]
    ok &= (s > 0) & (zc >= stem_bottom) & (zc <= stem_top)
    hits[ok, 1] = s[ok]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (backdrop_y - origin[1]) / dirs[:, 1]
    ok = np.isfinite(s) & (s > 0)
    hits[ok, 2] = s[ok]
    what = np.argmin(hits, axis=1)
    best = hits[np.arange(n), what]
    what[~np.isfinite(best)] = -1
    return best, what


def _depth_reading(rng, z_mm, p: dict, rgbd: CameraModel, on: bool) -> np.ndarray:
    """The D435i reading of true depths z_mm (NaN kept): noise then quantisation."""
    if not on:
        return z_mm
    d = p.depth
    sd = stereo_depth_sd(z_mm, focal_px=d.focal_px or rgbd.fx, baseline=d.baseline_mm, subpixel=d.subpixel)
    z = z_mm + rng.normal(size=np.shape(z_mm)) * sd
    q = d.quant_mm
    return np.round(z / q) * q if q else z


#: the renderer's surfaces, by index (-1: nothing)
_SURFACES = ("berry", "peduncle", "backdrop")


@dataclass(frozen=True)
class _Patch:
    """Rendered pixels around a point: ``z_mm`` (N,) true depth (NaN: nothing), ``surface`` (N,)
    the surface hit (0 berry, 1 peduncle, 2 backdrop, -1 nothing), in row-major order of a
    (rows, cols) block; renderer truth, never read by the methods directly."""

    z_mm: np.ndarray
    surface: np.ndarray


def _union_box(parts, image_size) -> tuple[int, int, int, int]:
    """The pixel box (u0, v0, u1, v1), inclusive, holding every ``(centre_uv, half)`` square, clipped to the image."""
    w, h = image_size
    lo = np.min([np.floor(np.asarray(c, dtype=float) - hf) for c, hf in parts], axis=0).astype(int)
    hi = np.max([np.ceil(np.asarray(c, dtype=float) + hf) for c, hf in parts], axis=0).astype(int)
    u0, v0 = min(max(lo[0], 0), w - 1), min(max(lo[1], 0), h - 1)
    return u0, v0, max(min(hi[0], w - 1), u0), max(min(hi[1], h - 1), v0)


def _window_index(uv, half: int, shape):
    """Row and column index arrays of the (2 half + 1)^2 window at ``uv`` (rounded), clipped to ``shape``."""
    iu, iv = int(round(float(uv[0]))), int(round(float(uv[1])))
    rows = np.arange(max(iv - half, 0), min(iv + half, shape[0] - 1) + 1)
    cols = np.arange(max(iu - half, 0), min(iu + half, shape[1] - 1) + 1)
    return np.ix_(rows, cols)


def _render_patch(rgbd: CameraModel, T_true: RigidTransform, box, scene) -> _Patch:
    """Ray-cast the pixels of ``box`` (u0, v0, u1, v1, inclusive); arrays shaped (rows, cols)."""
    u0, v0, u1, v1 = box
    uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
    grid = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    rays = pixel_to_ray(rgbd, grid)
    s, what = _cast(T_true.t, T_true.apply_vector(rays), *scene)
    z = np.where(what >= 0, s * rays[:, 2] * 1000.0, np.nan)
    return _Patch(z.reshape(uu.shape), what.reshape(uu.shape))


def detector_mask(silhouette, shift_px, *, resolution: int) -> np.ndarray:
    """The mask a Mask R-CNN detector gives for a berry whose true silhouette is ``silhouette``.

    silhouette : (H, W) bool; shift_px : (dx, dy) px, the detector's box error (its mask is
    predicted inside its box, so it moves with it); resolution : the mask head's grid
    (Detectron-2: 28). The silhouette is area-sampled on ``resolution`` x ``resolution`` cells
    over its box, pasted back bilinearly (as Detectron-2's ``paste_masks_in_image``), moved by
    ``shift_px`` and thresholded at 0.5 -> (H, W) bool.

    >>> m = np.zeros((40, 40), bool); m[10:20, 10:20] = True
    >>> d = detector_mask(m, (3.0, -2.0), resolution=28)
    >>> int(d.sum()), np.argwhere(d).min(axis=0).tolist()   # the same square, 3 px right, 2 px up
    (100, [8, 13])
    """
    import cv2

    sil = np.asarray(silhouette, bool)
    out = np.zeros(sil.shape, np.float32)
    vs, us = np.nonzero(sil)
    if not len(us):
        return out.astype(bool)
    v0, v1, u0, u1 = vs.min(), vs.max() + 1, us.min(), us.max() + 1
    cells = cv2.resize(sil[v0:v1, u0:u1].astype(np.float32), (int(resolution), int(resolution)),
                       interpolation=cv2.INTER_AREA)
    out[v0:v1, u0:u1] = cv2.resize(cells, (int(u1 - u0), int(v1 - v0)), interpolation=cv2.INTER_LINEAR)
    dx, dy = (float(x) for x in shift_px)
    moved = cv2.warpAffine(out, np.float32([[1, 0, dx], [0, 1, dy]]), (sil.shape[1], sil.shape[0]),
                           flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return moved >= 0.5


def mask_median_depth(depth_mm, *, n_mask_px: int, fx: float) -> tuple[float, float]:
    """Method (c): the berry centre's depth from the depth readings over its mask.

    depth_mm : the readings (mm, NaN = no return) of the mask's pixels; n_mask_px : the mask's
    area (px); fx : focal length (px). The median reading lies on the visible surface,
    sqrt(1/2) r in front of the centre at the median mask pixel of a sphere, r from the mask's
    area: ``z_c = median / (1 - sqrt(1/2) a / fx)``, ``a = sqrt(area / pi)``. Returns
    (z_c, r) mm, NaN without a reading.

    >>> z, r = mask_median_depth([500.0, 500.0, 510.0], n_mask_px=314, fx=500.0)
    >>> round(z, 2), round(r, 2)
    (507.17, 10.14)
    """
    z = np.asarray(depth_mm, dtype=float)
    z = z[np.isfinite(z)]
    if not len(z) or n_mask_px <= 0:
        return float("nan"), float("nan")
    a_px = np.sqrt(n_mask_px / np.pi)
    z_c = float(np.median(z) / (1.0 - _MEDIAN_SURFACE * a_px / fx))
    return z_c, float(a_px * z_c / fx)


def nearest_picking_depth(window_mm, *, stem_offset_mm) -> tuple[float, int]:
    """Method (d) with annotated inputs (the stage before issue 24): the nearest reading of the
    window (mm, NaN = no return) plus its ``stem_offset_mm`` (one per reading: the true stem
    radius where the ray hit the peduncle). The camera-only (d) uses
    :func:`lab.picking.picking_point_3d` instead. Returns (depth mm, index; NaN, -1 when nothing).

    >>> nearest_picking_depth([580.0, 502.0, np.nan], stem_offset_mm=[0.0, 1.5, 0.0])
    (503.5, 1)
    """
    z = np.asarray(window_mm, dtype=float).ravel()
    off = np.broadcast_to(np.asarray(stem_offset_mm, dtype=float).ravel(), z.shape)
    ok = np.isfinite(z)
    if not ok.any():
        return float("nan"), -1
    k = int(np.flatnonzero(ok)[np.argmin(z[ok])])
    return float(z[k] + off[k]), k


@functools.lru_cache(maxsize=4)
def _detection_picking(path: str, mtime_ns: int) -> dict:
    """params.yaml ``detection.picking``, read once per version of the file (simulate runs often)."""
    from ..config import load_params

    return dict(load_params("detection", path=path)["picking"])


def picking_rule(detection_picking: dict | None = None) -> dict:
    """The depth check of :func:`lab.picking.picking_point_3d` as the detection stage and the robot
    use it: ``margin_ratio``, ``quantiles``, ``axis_offset_ratio`` from params.yaml
    ``detection.picking`` (``depth_margin_ratio``, ``depth_quantiles``, ``depth_axis_offset_ratio``),
    or from ``detection_picking`` when given -- one source for the rule's values.

    >>> picking_rule({"depth_margin_ratio": 0.5, "depth_quantiles": [0.25, 0.75], "depth_axis_offset_ratio": 0.3})
    {'margin_ratio': 0.5, 'quantiles': (0.25, 0.75), 'axis_offset_ratio': 0.3}
    """
    if detection_picking is None:
        from ..config import project_root

        path = project_root() / "params.yaml"
        detection_picking = _detection_picking(str(path), path.stat().st_mtime_ns)
    keys = ("depth_margin_ratio", "depth_quantiles", "depth_axis_offset_ratio")
    missing = [k for k in keys if k not in detection_picking]
    if missing:
        raise ValueError(f"params.yaml detection.picking lacks {missing} (lab.picking.picking_point_3d's rule)")
    lo, hi = detection_picking["depth_quantiles"]
    return {"margin_ratio": float(detection_picking["depth_margin_ratio"]), "quantiles": (float(lo), float(hi)),
            "axis_offset_ratio": float(detection_picking["depth_axis_offset_ratio"])}


def median_peduncle_radius(peduncle_radius_mm) -> float:
    """The median of a uniform ``[low, high]`` peduncle radius range (mm): its midpoint.

    >>> median_peduncle_radius([1.0, 1.6])
    1.3
    """
    lo, hi = (float(x) for x in peduncle_radius_mm)
    if not 0 < lo <= hi:
        raise ValueError(f"peduncle_radius_mm: expected [low, high] mm with 0 < low <= high, got {peduncle_radius_mm}")
    return round(0.5 * (lo + hi), 9)


def resolve_stem_offset(params: LocalizationConfig, *, peduncle_radius_mm=None) -> dict:
    """The stem offset (d) adds, and where it comes from: ``stem_offset_mm`` as set ("params
    override"), or (None) the median peduncle radius of Dataset-1, the data the lab's detector
    learned on (:func:`median_peduncle_radius` of params.yaml ``synth.berry.peduncle_radius_mm``,
    or of ``peduncle_radius_mm`` when given) -- never a target's ray-cast radius.
    Returns {"stem_offset_mm", "source"}."""
    if params.stem_offset_mm is not None:
        return {"stem_offset_mm": float(params.stem_offset_mm), "source": "params override"}
    source = "peduncle_radius_mm argument"
    if peduncle_radius_mm is None:
        from ..config import load_params

        peduncle_radius_mm = load_params("synth")["berry"]["peduncle_radius_mm"]
        source = "params.yaml synth.berry.peduncle_radius_mm (Dataset-1), median"
    try:
        value = median_peduncle_radius(peduncle_radius_mm)
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None
    return {"stem_offset_mm": value, "source": source}


def simulate(
    params: LocalizationConfig,
    cameras: Cameras,
    *,
    seed: int | list[int],
    n: int | None = None,
    distance_mm=None,
    angle_deg=None,
    off_plane_mm=None,
    progress: bool = False,
) -> pd.DataFrame:
    """Simulate ``n`` targets (default ``params['n_targets']``) and locate each with every method.

    distance_mm / angle_deg / off_plane_mm : a fixed number overrides the params range
    (``off_plane_mm`` given also forces the off-plane source on). The pixel noise,
    ``pixel_noise_px`` (box centre) and ``picking_point_noise_px``, is an sd per axis in px
    of ``plane_truth`` (the D435i gets the same angle); it must be resolved (not None) when
    ``errors.pixel_noise`` is on. Returns one row per
    target and method: target, method, distance_mm, angle_deg, off_plane_mm, radius_mm,
    true_x/y/z, est_x/y/z (base frame, mm), error_mm (vision), arm_error_mm (vision +
    robot positioning, Table 4), info (the RGB-D surface read: berry / peduncle / backdrop, or
    the berry's depth when (d) rejected its window), mask_iou (the target's (c) mask against
    the ray-cast silhouette: a diagnostic from truth, read by no method).
    """
    p = params
    err = p.errors
    rng = np.random.default_rng(seed)
    n = int(n or p.n_targets)
    dist = _draw(rng, p.distance_mm if distance_mm is None else distance_mm, n)
    ang = _draw(rng, p.angle_deg if angle_deg is None else angle_deg, n)
    if off_plane_mm is not None:
        dev = _draw(rng, off_plane_mm, n)
    else:
        dev = _draw(rng, dataclasses.asdict(p.off_plane_mm), n) if err.off_plane else np.zeros(n)
    berry = p.berry
    rad = _draw(rng, berry.radius_mm, n)
    # where on the plane: uniform over the part both cameras see, keeping a margin
    tx = min(_half_fov(cameras.plane_truth)[0], _half_fov(cameras.rgbd)[0])
    ty = min(_half_fov(cameras.plane_truth)[1], _half_fov(cameras.rgbd)[1])
    m = 1.0 - p.margin
    xn = rng.uniform(-tx * m, tx * m, n)
    yn = rng.uniform(-ty * m, ty * m, n)
    noise = {k: rng.normal(size=(n, 2)) for k in ("box_p", "pick_p", "box_d", "pick_d")}
    robot = rng.normal(size=(len(METHODS), n, 3)) * p.robot_noise_mm
    ext = p.extrinsic_noise
    ext_t = rng.normal(size=(n, 3)) * ext.translation_mm / 1000.0
    ext_r = rng.normal(size=(n, 3)) * ext.rotation_deg

    f_ref = cameras.plane_truth.fx
    if err.pixel_noise and (p.pixel_noise_px is None or p.picking_point_noise_px is None):
        raise ValueError("pixel_noise_px / picking_point_noise_px are null: resolve them first "
                         "(lab.localization.resolve_noise, with_noise) or switch errors.pixel_noise off")
    px_box = p.pixel_noise_px if err.pixel_noise else 0.0
    px_pick = p.picking_point_noise_px if err.pixel_noise else 0.0
    cam_y = float(p.camera_mount.translation_mm[1]) / 1000.0
    normal = _TOWARDS_CAMERA
    rgbd = cameras.rgbd
    camera_inputs = p.rgbd_inputs == "camera"
    stem_offset = p.stem_offset_mm
    picking_rule_ = picking_rule() if camera_inputs else None
    if camera_inputs and stem_offset is None:
        raise ValueError("stem_offset_mm is null: resolve it first (lab.localization.resolve_stem_offset: "
                         "the median peduncle radius of synth.berry.peduncle_radius_mm)")
    rows = []
    it = tqdm(range(n), desc="targets", leave=False) if progress else range(n)
    for i in it:
        T_nom = simulated_camera_pose(p, ang[i])
        T_true = T_nom
        if err.extrinsics:
            e = ext_r[i]
            dR = rotation_matrix("z", e[2]) @ rotation_matrix("y", e[1]) @ rotation_matrix("x", e[0])
            T_true = T_nom @ RigidTransform(dR, ext_t[i])
        plane_y = cam_y + dist[i] / 1000.0
        plane_pt = np.array([0.0, plane_y, 0.0])
        # the plane point under the sampled viewing direction of the nominal camera
        ray = T_nom.apply_vector(np.array([xn[i], yn[i], 1.0]))
        s = (plane_y - T_nom.t[1]) / ray[1]
        q = T_nom.t + s * ray
        r = rad[i] / 1000.0
        centre = q + normal * dev[i] / 1000.0
        stem_bottom = centre[2] + r * 0.9
        pick = centre + _UP * (r + berry.stem_gap_mm / 1000.0)
        stem_top = pick[2] + berry.stem_above_mm / 1000.0
        T_cam_true = T_true.inverse()
        c_cam, p_cam = T_cam_true.apply(np.stack([centre, pick]))
        est = {}
        info = {}
        # (a), (b) plane hypothesis on the RGB camera
        cam_t, cam_e = cameras.plane_truth, cameras.plane_est
        uv = project(cam_t, np.stack([c_cam, p_cam]))
        uv[0] += noise["box_p"][i] * px_box
        uv[1] += noise["pick_p"][i] * px_pick
        est["plane_box_centre"], est["plane_picking_point"] = plane_hypothesis(cam_e, uv, T_nom, plane_pt, normal)
        info["plane_box_centre"] = info["plane_picking_point"] = "plane"
        # (c), (d) RGB-D at the same pose: the renderer's truth -> what the camera + detector give
        scale = rgbd.fx / f_ref
        uvd = project(rgbd, np.stack([c_cam, p_cam]))
        uv_box = uvd[0] + noise["box_d"][i] * px_box * scale
        uv_pick = uvd[1] + noise["pick_d"][i] * px_pick * scale
        scene = (centre, r, stem_bottom, stem_top, berry.stem_radius_mm / 1000.0, plane_y + berry.background_mm / 1000.0)
        shift = uv_box - uvd[0]   # the detector's box (and its mask) error, px
        half = 1.3 * rgbd.fx * r / c_cam[2] + 3.0 + (float(np.abs(shift).max()) + 1.0 if camera_inputs else 0.0)
        w = p.picking_depth_window_px
        box = _union_box([(uvd[0], half), (np.round(uv_pick), w)], rgbd.image_size)
        patch = _render_patch(rgbd, T_true, box, scene)
        sil = patch.surface == 0
        mask = detector_mask(sil, shift, resolution=p.mask_head_resolution) if camera_inputs else sil
        z_patch = _depth_reading(rng, patch.z_mm, p, rgbd, err.depth_noise)
        iou = float((mask & sil).sum() / max((mask | sil).sum(), 1))   # diagnostic only (truth)
        # (c) median depth over the mask, at the box centre
        z_c, _ = mask_median_depth(z_patch[mask], n_mask_px=int(mask.sum()), fx=rgbd.fx)
        est["rgbd_mask_median"] = T_nom.apply(backproject_depth(rgbd, uv_box, z_c / 1000.0)[0])
        info["rgbd_mask_median"] = "berry" if mask.any() else "outside"
        # (d) the depth around the detected picking point
        crop = rgbd.crop(box[0], box[1], z_patch.shape[1], z_patch.shape[0])
        uv_local = uv_pick - np.asarray(box[:2], dtype=float)
        if camera_inputs:   # lab.picking's rule: checked against the berry's depth, + the measured stem offset
            d_patch = np.where(np.isfinite(z_patch), z_patch, 0.0)
            # a mask straddling two surfaces: the berry's range is its near one (lab.picking.berry_depth_range)
            got = picking_point_3d(uv_local, depth=d_patch, camera=crop, mask=mask, half_window=w, **picking_rule_)
            ok = got["xyz"] is not None
            xyz = np.asarray(got["xyz"], dtype=float) if ok else np.full(3, np.nan)
            if ok and got["depth_source"] == "picking_point":
                xyz = xyz * (1.0 + stem_offset / 1000.0 / xyz[2])   # along the ray to the peduncle's axis
            how = {"picking_point": "window", "mask": "berry depth (window rejected)" if got["rejected"]
                   else "berry depth (no window depth)"}.get(got["depth_source"], "outside")
        else:   # annotated: the nearest depth, + the true stem radius where the ray hit the peduncle
            win = _window_index(uv_local, w, z_patch.shape)
            win_s = patch.surface[win]
            z_p, k = nearest_picking_depth(z_patch[win], stem_offset_mm=np.where(win_s == 1, berry.stem_radius_mm, 0.0))
            ok = np.isfinite(z_p)
            xyz = backproject_depth(crop, uv_local, z_p / 1000.0)[0] if ok else np.full(3, np.nan)
            how = _SURFACES[int(win_s.ravel()[k])] if ok else "outside"
        est["rgbd_picking_point"] = T_nom.apply(xyz) if ok else np.full(3, np.nan)
        info["rgbd_picking_point"] = how
        truth = {"plane_box_centre": centre, "plane_picking_point": pick, "rgbd_mask_median": centre, "rgbd_picking_point": pick}
        for j, meth in enumerate(METHODS):
            t_mm, e_mm = truth[meth] * 1000.0, est[meth] * 1000.0
            rows.append(
                {
                    "target": i,
                    "method": meth,
                    "distance_mm": dist[i],
                    "angle_deg": ang[i],
                    "off_plane_mm": dev[i],
                    "radius_mm": rad[i],
                    "true_x": t_mm[0], "true_y": t_mm[1], "true_z": t_mm[2],
                    "est_x": e_mm[0], "est_y": e_mm[1], "est_z": e_mm[2],
                    "error_mm": float(np.linalg.norm(e_mm - t_mm)),
                    "arm_error_mm": float(np.linalg.norm(e_mm - t_mm + robot[j, i])),
                    "info": info[meth],
                    "mask_iou": iou,
                }
            )
    return pd.DataFrame(rows)

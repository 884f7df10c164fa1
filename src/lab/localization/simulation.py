"""The simulated scene of P2's experiment and the four methods that locate each target.

See :mod:`lab.localization` for the set-up; public results are in millimetres.
"""

from __future__ import annotations

import dataclasses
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
from .config import METHODS, LocalizationConfig

__all__ = ["Cameras", "build_cameras", "simulated_camera_pose", "plane_error_closed_form", "simulate"]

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


def _pixel_grid(centre_uv, half: float, image_size) -> np.ndarray:
    """Integer pixel centres within ``half`` px of ``centre_uv``, clipped to the image."""
    w, h = image_size
    u0, v0 = np.floor(centre_uv - half).astype(int)
    u1, v1 = np.ceil(centre_uv + half).astype(int)
    us = np.arange(max(u0, 0), min(u1, w - 1) + 1)
    vs = np.arange(max(v0, 0), min(v1, h - 1) + 1)
    uu, vv = np.meshgrid(us, vs)
    return np.column_stack([uu.ravel(), vv.ravel()]).astype(float)


def _depth_reading(rng, z_mm, p: dict, rgbd: CameraModel, on: bool) -> np.ndarray:
    """The D435i reading of true depths z_mm (NaN kept): noise then quantisation."""
    if not on:
        return z_mm
    d = p.depth
    sd = stereo_depth_sd(z_mm, focal_px=d.focal_px or rgbd.fx, baseline=d.baseline_mm, subpixel=d.subpixel)
    z = z_mm + rng.normal(size=np.shape(z_mm)) * sd
    q = d.quant_mm
    return np.round(z / q) * q if q else z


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
    robot positioning, Table 4), info (the RGB-D surface read: berry / peduncle / backdrop).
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
        # (c), (d) RGB-D at the same pose
        scale = rgbd.fx / f_ref
        uvd = project(rgbd, np.stack([c_cam, p_cam]))
        uv_box = uvd[0] + noise["box_d"][i] * px_box * scale
        uv_pick = uvd[1] + noise["pick_d"][i] * px_pick * scale
        scene = (centre, r, stem_bottom, stem_top, berry.stem_radius_mm / 1000.0, plane_y + berry.background_mm / 1000.0)
        # (c) the berry mask: pixels whose nearest surface is the berry
        half = 1.3 * rgbd.fx * r / c_cam[2] + 3.0
        grid = _pixel_grid(uvd[0], half, rgbd.image_size)
        rays_c = pixel_to_ray(rgbd, grid)
        rng_s, what = _cast(T_true.t, T_true.apply_vector(rays_c), *scene)
        mask = what == 0
        z = _depth_reading(rng, rng_s[mask] * rays_c[mask, 2] * 1000.0, p, rgbd, err.depth_noise)
        a_px = np.sqrt(mask.sum() / np.pi)
        z_c = np.median(z) / (1.0 - _MEDIAN_SURFACE * a_px / rgbd.fx) if mask.any() else np.nan
        est["rgbd_mask_median"] = T_nom.apply(backproject_depth(rgbd, uv_box, z_c / 1000.0)[0])
        info["rgbd_mask_median"] = "berry" if mask.any() else "outside"
        # (d) nearest depth in a window around the detected picking point
        w = p.picking_depth_window_px
        grid = _pixel_grid(np.round(uv_pick), w, rgbd.image_size)
        rays_d = pixel_to_ray(rgbd, grid)
        rng_s, what = _cast(T_true.t, T_true.apply_vector(rays_d), *scene)
        zd = _depth_reading(rng, rng_s * rays_d[:, 2] * 1000.0, p, rgbd, err.depth_noise)
        zd = np.where(what >= 0, zd, np.inf)
        if len(zd) and np.isfinite(zd.min()):
            k = int(np.argmin(zd))
            z_p = zd[k] + (berry.stem_radius_mm if what[k] == 1 else 0.0)
            est["rgbd_picking_point"] = T_nom.apply(backproject_depth(rgbd, uv_pick, z_p / 1000.0)[0])
            info["rgbd_picking_point"] = ("berry", "peduncle", "backdrop")[what[k]]
        else:  # the detected picking point fell outside the depth image
            est["rgbd_picking_point"] = np.full(3, np.nan)
            info["rgbd_picking_point"] = "outside"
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
                }
            )
    return pd.DataFrame(rows)

"""Scene sampling: berries on trusses, leaves, stems, light and camera pitch, from ``params.synth``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...camera import CameraModel, backproject_depth
from .berry import RIPENESS_STAGES, Berry, perp_basis, unit_rows
from .config import DensityConfig, SynthConfig, camera_model

__all__ = ["Leaf", "Scene", "sample_scene"]


@dataclass
class Leaf:
    centre: np.ndarray
    normal: np.ndarray
    e1: np.ndarray  # midrib direction
    half_length: float
    half_width: float
    serration: int
    colour: np.ndarray


@dataclass
class Scene:
    camera: CameraModel
    pitch_deg: float
    gravity: np.ndarray
    light: np.ndarray
    berries: list[Berry]
    leaves: list[Leaf]
    stems: list[tuple[np.ndarray, np.ndarray, float]]  # truss stems: p0, p1, radius
    background: dict

    def camera_pose_dict(self) -> dict:
        th = np.deg2rad(self.pitch_deg)
        return {
            "world_frame": "X right, Y down (gravity), Z forward horizontal; origin at the camera centre",
            "R_world_to_cam": _world_to_cam(th).tolist(),
            "t_world_to_cam": [0.0, 0.0, 0.0],
            "pitch_down_deg": float(self.pitch_deg),
        }


def _world_to_cam(th: float) -> np.ndarray:
    """Rotation taking world vectors (X right, Y down, Z forward) into a camera pitched down by th."""
    # camera axes in world coordinates: x_c=(1,0,0), y_c=(0,cos,-sin), z_c=(0,sin,cos); rows = axes
    return np.array([[1.0, 0.0, 0.0], [0.0, np.cos(th), -np.sin(th)], [0.0, np.sin(th), np.cos(th)]])


def _uniform(rng: np.random.Generator, lohi) -> float:
    return float(rng.uniform(lohi[0], lohi[1]))


def _truncated_normal(rng: np.random.Generator, d: DensityConfig) -> float:
    """One draw of N(mean, sd) truncated to [min, max] (rejection)."""
    while True:
        x = float(rng.normal(d.mean, d.sd))
        if d.min <= x <= d.max:
            return x


def _berry_colour_params(rng: np.random.Generator, ripeness: str) -> float:
    """Ripening front along u: flesh with u > front is red."""
    return {
        "unripe": 1.5,
        "semi_ripe": _uniform(rng, (0.45, 0.75)),
        "nearly_ripe": _uniform(rng, (0.12, 0.3)),
        "ripe": -0.5,
        "over_ripe": -0.5,
    }[ripeness]


def sample_scene(rng: np.random.Generator, cfg: SynthConfig, *, first_id: int) -> Scene:
    """Draw one scene (berries, leaves, stems, light, pose) from ``cfg``; berry ids from ``first_id``."""
    camera = camera_model(cfg)
    W, H = camera.image_size
    pitch = _uniform(rng, cfg.pitch_deg)
    th = np.deg2rad(pitch)
    gravity = np.array([0.0, np.cos(th), np.sin(th)])  # world down in camera coordinates
    bp = cfg.berry
    stages = list(RIPENESS_STAGES)
    probs = np.array([getattr(cfg.ripeness_p, s) for s in stages], dtype=float)
    probs /= probs.sum()
    dens = bp.density_g_cm3
    zlo, zhi = cfg.distance_m

    n_berries = int(rng.integers(cfg.berries_per_image[0], cfg.berries_per_image[1] + 1))
    n_clusters = int(rng.integers(cfg.clusters_per_image[0], cfg.clusters_per_image[1] + 1))
    n_clusters = max(1, min(n_clusters, n_berries))
    trusses = []
    for _ in range(n_clusters):
        z = _uniform(rng, (zlo + 0.04, zhi - 0.03))
        # the truss sits above the berries: aim the cluster centre into the image
        u = _uniform(rng, (0.2 * W, 0.8 * W))
        v = _uniform(rng, (0.3 * H, 0.75 * H))
        centre = backproject_depth(camera, [u, v], z)[0]
        trusses.append(centre - gravity * _uniform(rng, (0.05, 0.09)))

    berries: list[Berry] = []
    stems = []
    for t in trusses:
        top_of_truss = t - gravity * 0.25 + rng.normal(0, 0.03, 3) * np.array([1, 0, 1])
        stems.append((t, top_of_truss, 0.0022))
    for k in range(n_berries):
        truss = trusses[k % n_clusters]
        for _attempt in range(40):
            ripeness = stages[int(rng.choice(len(stages), p=probs))]
            length = _uniform(rng, bp.length_mm) * 1e-3
            radius = _uniform(rng, bp.width_ratio) * length / 2
            a = _uniform(rng, bp.shape_a)
            b = _uniform(rng, bp.shape_b)
            density = _truncated_normal(rng, dens)
            # hang below the truss; axis from gravity tilted up to ~40 degrees
            off = rng.normal(0.0, 1.0, 3) * np.array([0.035, 0.0, 0.025])
            drop = _uniform(rng, (0.025, 0.075))
            top = truss + gravity * drop + off - np.dot(off, gravity) * gravity
            tilt = unit_rows(gravity + rng.normal(0.0, 0.45, 3))
            if np.dot(tilt, gravity) < 0.6:
                continue
            cand = Berry(
                berry_id=first_id + k, top=top, axis=tilt, length=length, radius=radius, a=a, b=b,
                density=density, ripeness=ripeness, picking_mm=_uniform(rng, bp.picking_point_mm),
                peduncle_r=_uniform(rng, bp.peduncle_radius_mm) * 1e-3,
            )
            c, rad = cand.bound
            if not (zlo <= c[2] <= zhi):
                continue
            if any(np.linalg.norm(c - o.bound[0]) < rad + o.bound[1] + 0.002 for o in berries):
                continue
            break
        else:
            continue
        # peduncle: straight out of the calyx along -axis, then to the truss
        p1 = top - cand.axis * (cand.picking_mm * 1e-3 + _uniform(rng, (0.006, 0.015)))
        cand.peduncle = [top.copy(), p1, truss.copy()]
        # calyx: sepals radiating from the top, drooping over the shoulders
        e1, e2 = perp_basis(cand.axis)
        n_sep = int(rng.integers(7, 11))
        phase = _uniform(rng, (0, 2 * np.pi))
        for j in range(n_sep):
            ang = phase + 2 * np.pi * j / n_sep + rng.normal(0, 0.12)
            out = np.cos(ang) * e1 + np.sin(ang) * e2
            droop = _uniform(rng, (0.25, 0.9))
            along = unit_rows(out + droop * cand.axis)
            slen = cand.radius * _uniform(rng, (0.55, 0.95))
            centre = top + along * slen * 0.5 + cand.axis * 0.0008
            tang = unit_rows(np.cross(cand.axis, out))
            nrm = unit_rows(np.cross(along, tang))
            axes = np.stack([along, tang, nrm], axis=1)  # columns
            semis = np.array([slen * 0.5, slen * _uniform(rng, (0.16, 0.26)), 0.0006])
            cand.sepals.append((centre, axes, semis))
        cand.colour_jitter = rng.normal(0.0, 0.03, 3)
        cand.front = _berry_colour_params(rng, ripeness)
        berries.append(cand)

    leaves: list[Leaf] = []
    zs_b = [b.bound[0][2] for b in berries] or [0.4]
    for kind in ("front", "back"):
        n = int(rng.integers(getattr(cfg.leaves, kind)[0], getattr(cfg.leaves, kind)[1] + 1))
        for _ in range(n):
            bref = berries[int(rng.integers(len(berries)))] if berries else None
            zc = float(rng.choice(zs_b))
            if kind == "front":
                z = zc - _uniform(rng, (0.015, 0.07))
                # beside a berry, so that the leaf edge crosses it at most partly
                anchor = bref.bound[0] if bref is not None else np.array([0, 0, z])
                lat = unit_rows(np.array([rng.normal(), rng.normal(), 0.0]))
                xy = anchor[:2] * z / anchor[2] + lat[:2] * _uniform(rng, (0.03, 0.07))
            else:
                z = zc + _uniform(rng, (0.02, 0.25))
                u = _uniform(rng, (-0.1 * W, 1.1 * W))
                v = _uniform(rng, (-0.1 * H, 1.1 * H))
                xy = backproject_depth(camera, [u, v], z)[0, :2]
            centre = np.array([xy[0], xy[1], max(z, 0.12)])
            normal = unit_rows(np.array([0.0, 0.0, -1.0]) + rng.normal(0, 0.45, 3))
            e1 = unit_rows(np.cross(normal, rng.normal(0, 1, 3)))
            hl = _uniform(rng, (0.025, 0.05))
            g = np.array([0.22, 0.50, 0.14]) * _uniform(rng, (0.75, 1.35)) + rng.normal(0, 0.025, 3)
            leaves.append(Leaf(centre, normal, e1, hl, hl * _uniform(rng, (0.5, 0.7)),
                               int(rng.integers(9, 15)), np.clip(g, 0, 1)))
    light = unit_rows(np.array([rng.normal(0, 0.5), -1.0, -_uniform(rng, (0.3, 1.2))]))
    background = {
        "z0": _uniform(rng, cfg.leaves.background_m),
        "tilt": _uniform(rng, (-0.3, 0.3)),
        "seed": int(rng.integers(2**31)),
        "kind": "mulch" if rng.random() < 0.5 else "foliage",
    }
    return Scene(camera, pitch, gravity, light, berries, leaves, stems, background)



"""The berry body: radius profile, volume (the weight truth), :class:`Berry` and its key-points.

A surface of revolution about the axis (calyx -> tip) with radius
``r(s) = R * g(s / L)``, ``g(u) = u^a (1 - u)^b / (u*^a (1 - u*)^b)``, ``u* = a / (a + b)``.

>>> round(berry_volume_analytic(0.04, 0.02, 0.5, 0.5) / (4 / 3 * np.pi * 0.02**3), 9)
1.0
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import beta as _beta_fn

__all__ = ["RIPENESS_STAGES", "Berry", "profile_radius", "berry_volume", "berry_volume_analytic", "berry_keypoints_3d", "perp_basis", "u_star", "unit_rows"]

#: ripeness stages, in order of ripening
RIPENESS_STAGES: tuple[str, ...] = ("unripe", "semi_ripe", "nearly_ripe", "ripe", "over_ripe")


def unit_rows(v: np.ndarray) -> np.ndarray:
    """Row-wise unit vectors (last axis); :func:`lab.geometry.unit` normalises a single vector."""
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def perp_basis(e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to unit ``e`` and to each other."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(e[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = unit_rows(np.cross(e, ref))
    return e1, np.cross(e, e1)


def u_star(a: float, b: float) -> float:
    return a / (a + b)


def profile_radius(u: np.ndarray, *, radius: float, a: float, b: float) -> np.ndarray:
    """Radius of the body at normalised axial position ``u`` (0 calyx, 1 tip), same unit as ``radius``."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    us = u_star(a, b)
    norm = us**a * (1.0 - us) ** b
    return radius * u**a * (1.0 - u) ** b / norm


def berry_volume(length: float, radius: float, a: float, b: float, *, n: int = 4001) -> float:
    """Volume of the body, numerically: integral of pi r(s)^2 ds (Simpson), unit^3 of the inputs."""
    from scipy.integrate import simpson

    n = n | 1
    s = np.linspace(0.0, length, n)
    r = profile_radius(s / length, radius=radius, a=a, b=b)
    return float(simpson(np.pi * r**2, x=s))


def berry_volume_analytic(length: float, radius: float, a: float, b: float) -> float:
    """Closed-form volume pi R^2 L B(2a+1, 2b+1) / (u*^a (1-u*)^b)^2."""
    us = u_star(a, b)
    return float(np.pi * radius**2 * length * _beta_fn(2 * a + 1, 2 * b + 1) / (us**a * (1 - us) ** b) ** 2)


@dataclass
class Berry:
    """One strawberry in the camera frame (m). ``top`` is the calyx/flesh contact on the
    axis, ``axis`` the unit vector from the calyx towards the tip."""

    berry_id: int
    top: np.ndarray
    axis: np.ndarray
    length: float
    radius: float
    a: float
    b: float
    density: float
    ripeness: str
    picking_mm: float
    peduncle_r: float
    peduncle: list[np.ndarray] = field(default_factory=list)  # polyline from the top upwards
    sepals: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    colour_jitter: np.ndarray = field(default_factory=lambda: np.zeros(3))
    front: float = 0.0  # ripening front along u (red below it)

    @property
    def volume_m3(self) -> float:
        return berry_volume_analytic(self.length, self.radius, self.a, self.b)

    @property
    def volume_cm3(self) -> float:
        return self.volume_m3 * 1e6

    @property
    def weight_g(self) -> float:
        return self.volume_cm3 * self.density

    @property
    def centroid(self) -> np.ndarray:
        """Centre of volume on the axis, m."""
        s = np.linspace(0.0, self.length, 801)
        w = profile_radius(s / self.length, radius=self.radius, a=self.a, b=self.b) ** 2
        return self.top + self.axis * float(np.sum(s * w) / np.sum(w))

    @property
    def bound(self) -> tuple[np.ndarray, float]:
        """Bounding sphere of the flesh (centre, radius), m."""
        return self.top + self.axis * self.length / 2, float(np.hypot(self.length / 2, self.radius))


def berry_keypoints_3d(berry: Berry, *, camera_center: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The five key-points of ``berry`` in the camera frame, m (before the left/right swap).

    picking_point: on the peduncle axis ``picking_mm`` above the calyx; top: the
    calyx/flesh contact; bottom: the tip (the flesh point farthest from the calyx for
    ``b >= 0.5`` and ``R <= 0.7 L``); grasp points: the widest ring of the body, where the
    line perpendicular to both the axis and the viewing ray meets it (the two silhouette
    points a horizontal gripper closes on). ``left_grasp``/``right_grasp`` are assigned
    after projection (smaller image x = left), see :func:`annotate_scene`.
    """
    cam = np.zeros(3) if camera_center is None else np.asarray(camera_center, dtype=float)
    us = u_star(berry.a, berry.b)
    ring = berry.top + berry.axis * us * berry.length
    w = np.cross(berry.axis, ring - cam)
    w = unit_rows(w)
    return {
        "picking_point": _point_on_polyline(berry.peduncle, berry.picking_mm * 1e-3),
        "top": berry.top.copy(),
        "bottom": berry.top + berry.axis * berry.length,
        "grasp_a": ring + w * berry.radius,
        "grasp_b": ring - w * berry.radius,
    }


def _point_on_polyline(poly: list[np.ndarray], dist: float) -> np.ndarray:
    for p0, p1 in zip(poly[:-1], poly[1:]):
        seg = float(np.linalg.norm(p1 - p0))
        if dist <= seg:
            return p0 + (p1 - p0) * (dist / seg)
        dist -= seg
    return poly[-1].copy()


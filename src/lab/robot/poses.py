"""Robot-side geometry: the workspace envelope, the camera pose in the base frame, tool
orientation and UR pose structs (metres, axis-angle radians, robot base frame).

Rigid transforms are :class:`lab.camera.RigidTransform` (scipy ``Rotation`` inside); this
module only adds the robot's own checks on them (keys ``R`` / ``T``, ``|T|`` in metres).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from ..camera import RigidTransform
from .config import EnvelopeConfig

__all__ = [
    "EMPTY_POSE",
    "P2_EMPTY_POSE",
    "Envelope",
    "camera_pose",
    "load_extrinsics",
    "tool_rotation",
    "pose_vector",
    "pose_struct",
    "p2_pose",
]

#: z of the empty-queue sentinel, metres: 1 km below the robot base. No arm reaches it (movel
#: fails before any motion, is_within_safety_limits() is False), no envelope contains it, and
#: it stays out of reach when a P2 program divides P2's millimetres by 1000 (-1e6 mm -> -1000 m).
_EMPTY_Z_M = -1000.0

#: pose struct served when no target is queued (never a target: far outside every envelope)
EMPTY_POSE: dict[str, float] = {"x": 0.0, "y": 0.0, "z": _EMPTY_Z_M, "rx": 0.0, "ry": 0.0, "rz": 0.0}

#: P2's ``get_next_pose()`` answer when no target is queued: [x, y, z, 0, 0, 0] in millimetres
P2_EMPTY_POSE: list[float] = [0.0, 0.0, _EMPTY_Z_M * 1000.0, 0.0, 0.0, 0.0]

_POSE_KEYS = ("x", "y", "z", "rx", "ry", "rz")

#: a camera farther than this from the base is a unit mistake (T typed in millimetres)
_MAX_CAMERA_DISTANCE_M = 10.0


@dataclass(frozen=True)
class Envelope:
    """Workspace safety envelope in the robot base frame (metres).

    box_min, box_max : (3,) corners of an axis-aligned box; min_distance_m : the smallest
    allowed distance from the base origin (keeps the arm off its own column and makes the
    base origin unreachable as a target); max_distance_m : reach, or None.

    >>> env = Envelope((0.1, -0.5, 0.0), (0.8, 0.5, 0.9), 0.2, None)
    >>> env.contains([0.4, 0.0, 0.4]), env.violation([0.0, 0.0, 0.0])
    (True, 'x=0.000 m below envelope minimum 0.100 m')
    """

    box_min: tuple[float, float, float]
    box_max: tuple[float, float, float]
    min_distance_m: float
    max_distance_m: Optional[float]

    def __post_init__(self):
        lo = np.asarray(self.box_min, dtype=float).ravel()
        hi = np.asarray(self.box_max, dtype=float).ravel()
        if lo.shape != (3,) or hi.shape != (3,):
            raise ValueError(f"envelope box_min/box_max need 3 values each, got {lo.size} and {hi.size}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ValueError(f"envelope box is empty or not finite: min {lo.tolist()} max {hi.tolist()}")
        dmin = float(self.min_distance_m)
        if not (math.isfinite(dmin) and dmin > 0):
            raise ValueError(f"envelope min_distance_m must be > 0 (got {self.min_distance_m})")
        dmax = None if self.max_distance_m is None else float(self.max_distance_m)
        if dmax is not None and not (math.isfinite(dmax) and dmax > dmin):
            raise ValueError(f"envelope max_distance_m must exceed min_distance_m (got {self.max_distance_m})")
        object.__setattr__(self, "box_min", tuple(float(v) for v in lo))
        object.__setattr__(self, "box_max", tuple(float(v) for v in hi))
        object.__setattr__(self, "min_distance_m", dmin)
        object.__setattr__(self, "max_distance_m", dmax)

    @classmethod
    def from_config(cls, cfg: EnvelopeConfig) -> "Envelope":
        """From the typed ``robot.envelope`` section."""
        return cls(tuple(cfg.box_min), tuple(cfg.box_max), cfg.min_distance_m, cfg.max_distance_m)

    def violation(self, pose: Sequence[float]) -> str | None:
        """Why ``pose`` (x, y, z[, rx, ry, rz]) may not be served, or None if it may."""
        v = np.asarray(pose, dtype=float).ravel()
        if v.size not in (3, 6):
            return f"pose needs 3 or 6 values, got {v.size}"
        if not np.all(np.isfinite(v)):
            return f"non-finite value in pose {v.tolist()}"
        for axis, val, lo, hi in zip("xyz", v[:3], self.box_min, self.box_max):
            if val < lo:
                return f"{axis}={val:.3f} m below envelope minimum {lo:.3f} m"
            if val > hi:
                return f"{axis}={val:.3f} m above envelope maximum {hi:.3f} m"
        dist = float(np.linalg.norm(v[:3]))
        if dist < self.min_distance_m:
            return f"{dist:.3f} m from the base, closer than min_distance_m {self.min_distance_m:.3f} m"
        if self.max_distance_m is not None and dist > self.max_distance_m:
            return f"{dist:.3f} m from the base, beyond max_distance_m {self.max_distance_m:.3f} m"
        return None

    def contains(self, pose: Sequence[float]) -> bool:
        return self.violation(pose) is None


def camera_pose(spec: Any) -> RigidTransform:
    """The camera pose in the robot base frame, ``p_base = R @ p_cam + T``, as ``T_base_cam``.

    spec : a :class:`~lab.camera.RigidTransform`; a :class:`~lab.robot.config.ExtrinsicsParams`
    (``robot.extrinsics``) or a mapping with ``R`` (3x3, camera axes as columns in base
    coordinates, or a rotation vector, rad) and ``T`` (3, metres); or the path of a YAML /
    JSON file holding that mapping (``robot.extrinsics_file``, :func:`load_extrinsics`);
    :meth:`RobotConfig.extrinsics_spec` picks the one a config sets. A ``T`` more
    than 10 m from the base is refused (millimetres typed for metres).

    >>> T = camera_pose({"R": [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], "T": [0.05, 0.0, 0.45]})
    >>> T.apply([0.0, 0.0, 0.3]).round(6).tolist()
    [0.35, 0.0, 0.45]
    """
    if isinstance(spec, RigidTransform):
        transform = spec
    elif isinstance(spec, (str, os.PathLike)):
        return load_extrinsics(spec)
    elif dataclasses.is_dataclass(spec) and not isinstance(spec, type):
        return camera_pose(dataclasses.asdict(spec))
    elif isinstance(spec, Mapping):
        if "R" not in spec or "T" not in spec:
            raise ValueError(f"extrinsics need keys R and T, got {sorted(spec)}")
        try:
            transform = RigidTransform(np.asarray(spec["R"], dtype=float), np.asarray(spec["T"], dtype=float))
        except ValueError as exc:
            raise ValueError(f"extrinsics: {exc}") from None
    else:
        raise TypeError(f"extrinsics: expected R and T (a mapping or ExtrinsicsParams) or a file path, got {type(spec).__name__}")
    if np.linalg.norm(transform.t) > _MAX_CAMERA_DISTANCE_M:
        raise ValueError(f"extrinsics T = {transform.t.tolist()} is more than {_MAX_CAMERA_DISTANCE_M:g} m "
                         "from the base: millimetres? T is in metres")
    return transform


def load_extrinsics(path: str | os.PathLike) -> RigidTransform:
    """Read an extrinsics YAML (or JSON): ``R`` (3x3 or rotation vector, rad), ``T`` (3, m)."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"{path}: cannot read extrinsics ({exc})") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path}: extrinsics must be a mapping with keys R and T")
    try:
        return camera_pose(data)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{path}: {exc}") from exc


def tool_rotation(axis: Sequence[float]) -> np.ndarray:
    """Tool orientation whose z axis points along ``axis`` (the approach direction).

    axis : (3,) base frame, any length > 0. The tool x axis is the base's downward
    direction (-z) made orthogonal to the approach (base +x when the approach is vertical),
    so the gripper keeps a fixed roll about the approach. Returns (3, 3), columns = tool
    x, y, z in base coordinates.

    >>> R = tool_rotation([2.0, 0.0, 0.0])   # approach along base +x
    >>> R[:, 2].tolist(), R[:, 0].tolist()  # tool z = the approach, tool x = base down
    ([1.0, 0.0, 0.0], [0.0, 0.0, -1.0])
    """
    z = np.asarray(axis, dtype=float).ravel()
    n = np.linalg.norm(z)
    if z.shape != (3,) or not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"approach axis must be a finite non-zero 3-vector, got {np.asarray(axis).tolist()}")
    z = z / n
    ref = np.array([0.0, 0.0, -1.0])
    if abs(float(z @ ref)) > 0.99:
        ref = np.array([1.0, 0.0, 0.0])
    x = ref - (ref @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def pose_vector(position: Sequence[float], axis: Sequence[float]) -> np.ndarray:
    """UR pose ``[x, y, z, rx, ry, rz]``: position (m) + rotation vector (rad) of :func:`tool_rotation`."""
    p = np.asarray(position, dtype=float).ravel()
    if p.shape != (3,):
        raise ValueError(f"position must have 3 values, got {p.size}")
    a = np.asarray(axis, dtype=float).ravel()
    rv = _rotvec(tuple(float(v) for v in a)) if a.shape == (3,) else _rotvec(tuple(a.tolist()))
    return np.concatenate([p, rv])


@functools.lru_cache(maxsize=1024)
def _rotvec(axis: tuple[float, ...]) -> np.ndarray:
    """The rotation vector of :func:`tool_rotation` (cached: most targets share an axis).
    Read-only, so a cached array cannot be changed by a caller."""
    rv = Rotation.from_matrix(tool_rotation(axis)).as_rotvec()
    rv.flags.writeable = False
    return rv


def pose_struct(pose: Sequence[float]) -> dict[str, float]:
    """(6,) pose -> the XML-RPC struct URScript reads as a pose (plain Python floats).

    >>> pose_struct([0.4, 0, 0.3, 3.14, 0, 0])
    {'x': 0.4, 'y': 0.0, 'z': 0.3, 'rx': 3.14, 'ry': 0.0, 'rz': 0.0}
    """
    v = [float(a) for a in np.asarray(pose, dtype=float).ravel()]
    if len(v) != 6:
        raise ValueError(f"pose needs 6 values, got {len(v)}")
    if not all(math.isfinite(a) for a in v):
        raise ValueError(f"non-finite pose {v}")
    return dict(zip(_POSE_KEYS, v))


def p2_pose(pose: Sequence[float]) -> list[float]:
    """P2's answer for a target: ``[x, y, z, 0, 0, 0]``, position in **millimetres**, base
    frame, no orientation (P2's robot program divides by 1000 and sets its own).

    >>> p2_pose([0.4, 0.0, 0.3, 3.14, 0.0, 0.0])
    [400.0, 0.0, 300.0, 0.0, 0.0, 0.0]
    """
    xyz = [round(float(a) * 1000.0, 6) for a in np.asarray(pose, dtype=float).ravel()[:3]]
    if len(xyz) != 3 or not all(math.isfinite(a) for a in xyz):
        raise ValueError(f"p2_pose needs a finite position, got {xyz}")
    return [*xyz, 0.0, 0.0, 0.0]

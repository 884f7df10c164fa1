"""Schema of the ``robot`` section of ``params.yaml`` (``python -m lab serve``).

Types only, no values: every value lives in ``params.yaml`` and is validated by
:func:`lab.params.load_config`, so a missing, unknown or mistyped key is an error naming it.

>>> from lab.params import load_config
>>> env = {"box_min": [0.1, -0.4, 0.0], "box_max": [0.8, 0.4, 0.8], "min_distance_m": 0.2, "max_distance_m": None}
>>> load_config(EnvelopeConfig, env, section="robot.envelope").max_distance_m is None
True
>>> load_config(EnvelopeConfig, {**env, "max_distance": 0.85}, section="robot.envelope")
Traceback (most recent call last):
...
lab.params.ConfigError: params.yaml section 'robot.envelope': unknown key 'max_distance'

The camera pose is ``R`` (3x3, or a rotation vector of 3, rad) and ``T`` (3 numbers, metres):

>>> load_config(ExtrinsicsParams, {"R": [0.0, 0.0, 1.5708], "T": [0.05, 0.0, 0.45]}, section="robot.extrinsics").T
[0.05, 0.0, 0.45]
>>> load_config(ExtrinsicsParams, {"R": [[1.0, 0.0], [0.0, 1.0]], "T": [0.0, 0.0, 0.4]}, section="robot.extrinsics")
Traceback (most recent call last):
...
lab.params.ConfigError: params.yaml section 'robot.extrinsics': R must be 3x3 or a rotation vector of 3 numbers, got shape (2, 2)
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any, Optional

import numpy as np

from ..camera import PinholeParams
from ..params import MISSING

__all__ = ["Approach", "EnvelopeConfig", "ExtrinsicsParams", "RobotConfig"]


class Approach(str, Enum):
    """Tool z axis: the detector's approach axis (else the view ray), or always the view ray."""

    berry = "berry"
    view = "view"


@dataclass
class EnvelopeConfig:
    """``robot.envelope``: workspace safety envelope, base frame, metres."""

    box_min: list[float] = MISSING          # (3,) lower corner of the axis-aligned box
    box_max: list[float] = MISSING          # (3,) upper corner
    min_distance_m: float = MISSING         # from the base origin (rules out the all-zero sentinel)
    max_distance_m: Optional[float] = MISSING   # reach; null disables


@dataclass
class ExtrinsicsParams:
    """``robot.extrinsics``: the camera pose in the robot base frame, ``p_base = R p_cam + T``."""

    R: list[Any] = MISSING                  # 3x3 (camera axes as columns, base coordinates) or a rotation vector (3,), rad
    T: list[float] = MISSING                # (3,) metres

    def __post_init__(self):
        try:
            R = np.asarray(self.R, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"R must be 3x3 or a rotation vector of 3 numbers, got {self.R!r}") from None
        if R.shape not in ((3, 3), (3,)):
            raise ValueError(f"R must be 3x3 or a rotation vector of 3 numbers, got shape {R.shape}")
        if len(self.T) != 3:
            raise ValueError(f"T must be 3 numbers (metres), got {len(self.T)}")


def _exactly_one(cfg: Any, inline: str, path: str, what: str) -> None:
    given = [k for k in (inline, path) if getattr(cfg, k) is not None]
    if len(given) != 1:
        state = "both are set" if given else "both are null"
        raise ValueError(f"{what}: set exactly one of '{inline}' and '{path}' ({state})")


@dataclass
class RobotConfig:
    """``robot``: the XML-RPC target server and its picking loop."""

    host: str = MISSING                     # listen address
    port: int = MISSING                     # never one of the controller's own ports
    max_request_bytes: int = MISSING        # larger request bodies get HTTP 413
    connection_timeout_s: float = MISSING   # idle keep-alive connections are closed after this
    request_timeout_s: float = MISSING      # a request must arrive (first byte to last) within this; the work is not bounded
    max_connections: int = MISSING          # concurrent connections; more are answered HTTP 503
    lease_s: float = MISSING                # a claimed target returns to the queue after this without a report
    log: str = MISSING                      # the pick log (JSON Lines, append-only), replayed on restart
    log_fsync: str = MISSING                # "every": each record fsynced before its call is answered; "clean": on close
    model: str = MISSING                    # a trained model folder (lab.detection) or "annotations"
    frames: str = MISSING                   # a frames folder, or "camera:N" (OpenCV device N)
    camera: Optional[PinholeParams] = MISSING   # fx fy cx cy width height (a rectified stream), or null
    camera_json: Optional[str] = MISSING    # a camera.json (lab.calibration: K, distortion), or null
    extrinsics: Optional[ExtrinsicsParams] = MISSING  # {R, T}: the camera pose in the base frame, or null
    extrinsics_file: Optional[str] = MISSING  # a YAML / JSON file holding R and T, or null
    classes: list[str] = MISSING            # only these classes become targets
    min_score: Optional[float] = MISSING    # null: the model's score threshold chosen on val (operating_point.json)
    require_visible: bool = MISSING         # skip berries whose picking point is occluded
    depth_window_px: int = MISSING          # half window of the depth median at the picking point
    depth_range_m: list[float] = MISSING    # [lo, hi]: depth outside counts as a hole
    min_valid_px: int = MISSING             # fewer valid depth pixels in the window: the berry is skipped
    approach: Approach = MISSING
    approach_offset_m: float = MISSING      # approach pose = picking point - offset * axis
    duplicate_distance_m: float = MISSING   # a target this close to an accepted one is skipped
    envelope: EnvelopeConfig = MISSING

    def __post_init__(self):
        _exactly_one(self, "camera", "camera_json", "intrinsics")
        _exactly_one(self, "extrinsics", "extrinsics_file", "camera pose")
        if self.log_fsync not in ("every", "clean"):
            raise ValueError(f"log_fsync must be 'every' or 'clean', got {str(self.log_fsync)[:40]!r}")

    def camera_spec(self) -> PinholeParams | str:
        """What :func:`lab.camera.as_camera` reads: ``camera_json`` when set, else ``camera``."""
        return self.camera_json if self.camera_json is not None else self.camera

    def extrinsics_spec(self) -> ExtrinsicsParams | str:
        """What :func:`lab.robot.poses.camera_pose` reads: ``extrinsics_file`` when set, else ``extrinsics``."""
        return self.extrinsics_file if self.extrinsics_file is not None else self.extrinsics

"""The picking loop: frames -> detector -> picking points -> 3-D (depth) -> base frame ->
:class:`TargetQueue`; and :func:`serve`, which runs it behind a :class:`TargetServer`."""

from __future__ import annotations

import logging
import math
import time
from typing import Callable, Iterable, Optional

import numpy as np

from ..camera import CameraModel, RigidTransform, as_camera, backproject_depth, depth_at
from .config import Approach, RobotConfig
from .detectors import Instance, make_detector
from .frames import Frame, frame_source
from .geometry import camera_pose
from .queue import TargetQueue
from .server import TargetServer

__all__ = ["fill_queue", "build_loop", "serve"]

log = logging.getLogger(__name__)

Detector = Callable[[Frame], list[Instance]]


def fill_queue(queue: TargetQueue, frames: Iterable[Frame], detector: Detector, camera: CameraModel,
               T_base_cam: RigidTransform, *, cfg: RobotConfig, progress: bool = True) -> dict:
    """Frames -> detector -> picking points -> 3-D -> base frame -> ``queue``.

    An instance's 3-D picking point is the detector's own (``point_cam``) or comes from
    the frame's depth at its pixel (:func:`lab.camera.depth_at` with ``cfg.depth_window_px``
    and ``cfg.depth_range_m``, then :func:`lab.camera.backproject_depth`); without either,
    the instance is rejected ("no depth"). ``cfg.approach`` berry: the tool follows the
    instance's approach axis when the detector gives one, else the viewing ray through the
    picking point; view: always the viewing ray. Instances not in ``cfg.classes`` or under
    ``cfg.min_score`` are filtered, and with ``cfg.require_visible`` so is an instance whose
    picking point is occluded (or estimated): its depth is the occluder's (on synthetic
    Dataset-1: median 3-D error 57 mm against 1.2 mm when seen) and a hidden peduncle cannot
    be cut. ``T_base_cam`` maps camera points into the robot base. Returns counts: frames,
    instances, queued, rejected, filtered (class / score / occluded), duplicates.
    """
    from tqdm import tqdm

    approach = Approach(cfg.approach)
    counts = {"frames": 0, "instances": 0, "queued": 0, "rejected": 0, "filtered": 0, "duplicates": 0}
    for frame in tqdm(frames, desc="frames", unit="frame", disable=not progress):
        counts["frames"] += 1
        for j, inst in enumerate(detector(frame)):
            counts["instances"] += 1
            source = f"{frame.stem}#{j}"
            if inst.class_name not in cfg.classes or not inst.score >= cfg.min_score or (
                    cfg.require_visible and not inst.visible):
                counts["filtered"] += 1
                continue
            n_rej = len(queue.rejected)
            if inst.point_cam is not None:
                p_cam = np.asarray(inst.point_cam, dtype=float)
            elif frame.depth is None:
                queue.reject(source, "no depth for this frame (RGB only)")
                counts["rejected"] += 1
                continue
            else:
                z = depth_at(frame.depth, inst.picking_point, half_window=cfg.depth_window_px,
                             depth_range_m=cfg.depth_range_m)
                if not math.isfinite(z):
                    queue.reject(source, f"no valid depth at picking point {tuple(inst.picking_point)}")
                    counts["rejected"] += 1
                    continue
                p_cam = backproject_depth(camera, np.asarray([inst.picking_point], dtype=float), np.array([z]))[0]
            use_own = approach is Approach.berry and inst.approach_axis is not None
            axis_cam = np.asarray(inst.approach_axis, dtype=float) if use_own else p_cam
            t = queue.offer(T_base_cam.apply(p_cam), T_base_cam.apply_vector(axis_cam),
                            class_name=inst.class_name, score=inst.score, source=source)
            if t is not None:
                counts["queued"] += 1
            elif len(queue.rejected) > n_rej:
                counts["rejected"] += 1
            else:
                counts["duplicates"] += 1
    return counts


def build_loop(cfg: RobotConfig, *, detector: Optional[Detector] = None
               ) -> tuple[TargetQueue, Callable[[bool], dict]]:
    """An empty queue for ``cfg`` and ``fill(progress)``, which runs the picking loop into it.

    The camera (:func:`lab.camera.as_camera` of ``cfg.camera``), its pose in the base frame
    (:func:`~lab.robot.geometry.camera_pose` of ``cfg.extrinsics``) and the detector
    (``cfg.model``, unless ``detector`` is given) are read here, before any frame.
    """
    camera = as_camera(cfg.camera)
    T_base_cam = camera_pose(cfg.extrinsics)
    queue = TargetQueue.from_config(cfg)
    detector = detector or make_detector(cfg.model, camera=camera)

    def fill(progress: bool = True) -> dict:
        return fill_queue(queue, frame_source(cfg.frames, camera=camera), detector, camera, T_base_cam,
                          cfg=cfg, progress=progress)

    return queue, fill


def serve(cfg: RobotConfig, *, detector: Optional[Detector] = None, exit_when_done: bool = False,
          max_seconds: Optional[float] = None, on_ready: Optional[Callable[[TargetServer], None]] = None,
          progress: bool = True) -> dict:
    """Run the picking loop into a queue and serve it until interrupted.

    cfg : the typed ``robot`` section. With ``exit_when_done`` the server stops once the
    loop has finished and every target has been claimed and reported; ``max_seconds``
    bounds the run. ``on_ready(server)`` is called once the server listens. Returns the
    fill counts plus ``served``, ``results`` and ``rejections``.
    """
    queue, fill = build_loop(cfg, detector=detector)
    t0 = time.monotonic()
    with TargetServer.from_config(queue, cfg) as server:
        log.info("serving picking targets on %s (XML-RPC, HTTP/1.1)", server.url)
        if on_ready:
            on_ready(server)
        counts = fill(progress)
        log.info("picking loop done: %s; %d target(s) queued", counts, queue.pending())
        try:
            while True:
                if exit_when_done and queue.pending() == 0 and queue.in_flight() == 0:
                    break
                if max_seconds is not None and time.monotonic() - t0 > max_seconds:
                    log.info("max_seconds reached; stopping")
                    break
                time.sleep(0.05)
        except KeyboardInterrupt:
            log.info("interrupted; stopping")
    return {**counts, "served": list(queue.served), "results": queue.results,
            "rejections": [r.reason for r in queue.rejected]}

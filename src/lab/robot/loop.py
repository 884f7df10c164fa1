"""The picking loop: frames -> detector -> picking points -> 3-D (depth) -> base frame ->
:class:`TargetQueue`; and :func:`serve`, which runs it behind a :class:`TargetServer` with
its pick log.

:func:`frame_targets` is the loop for one frame (RGB, depth, camera) -> :class:`Candidate` s,
pure: the detection benchmark calls it; :func:`fill_queue` runs it over frames into a queue.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Optional

import numpy as np

from ..camera import CameraModel, RigidTransform, as_camera
from ..masks import segmentation_to_mask
from ..picking import picking_point_3d
from .config import Approach, RobotConfig
from .detectors import Instance, make_detector
from .frames import Frame, frame_source
from .poses import Envelope, camera_pose, pose_vector
from .picklog import PickLog
from .queue import TargetQueue
from .server import TargetServer

__all__ = ["Candidate", "picking_params", "min_score_of", "frame_targets", "fill_queue", "build_loop", "serve", "summary_line"]

log = logging.getLogger(__name__)

Detector = Callable[[Frame], list[Instance]]


@dataclass(frozen=True)
class Candidate:
    """One detected berry of a frame, and what the robot loop makes of it.

    source : ``<stem>#<j>``; picking_px : (u, v) pixels; depth_px : valid depth pixels behind
    its 3-D point (-1: the detector's own point); position, axis : (3,) base frame, m / unit
    (None without depth); picking, approach : (6,) UR poses (m, rad) or None; skip : None for
    a target, else "filtered: ..." (class, score, occluded) or the reason it is rejected;
    depth_source : where its depth came from (:func:`lab.picking.picking_point_3d`:
    "picking_point", "top", "mask", "box"; "detector": the detector's own point; None).
    """

    source: str
    frame: str
    class_name: str
    score: float
    picking_px: tuple[float, float]
    depth_px: int
    position: Optional[tuple[float, float, float]]
    axis: Optional[tuple[float, float, float]]
    picking: Optional[tuple[float, ...]]
    approach: Optional[tuple[float, ...]]
    skip: Optional[str]
    depth_source: Optional[str] = None

    @property
    def is_target(self) -> bool:
        return self.skip is None


def _check_depth_params(cfg: RobotConfig) -> None:
    window = (2 * cfg.depth_window_px + 1) ** 2
    if not 1 <= cfg.min_valid_px <= window:
        raise ValueError(f"robot.min_valid_px {cfg.min_valid_px} must be 1..{window}, the pixels of the "
                         f"depth window (2 x depth_window_px {cfg.depth_window_px} + 1)^2")


def picking_params(path=None):
    """``detection.picking`` of ``path`` (None: the project's params.yaml), typed: the picking
    point's depth rule (margin, quantiles) the robot shares with the detection evaluation."""
    from types import SimpleNamespace

    from ..config import load_params

    p = load_params("detection", path=path).get("picking") or {}
    missing = [k for k in ("depth_margin_ratio", "depth_quantiles", "depth_axis_offset_ratio") if k not in p]
    if missing:
        raise ValueError(f"{path or 'params.yaml'}: section 'detection.picking' lacks {', '.join(missing)}")
    lo, hi = (float(q) for q in p["depth_quantiles"])
    if not 0.0 <= lo <= hi <= 1.0:
        raise ValueError(f"{path or 'params.yaml'}: detection.picking.depth_quantiles {p['depth_quantiles']} "
                         "must be 0 <= lo <= hi <= 1")
    return SimpleNamespace(depth_margin_ratio=float(p["depth_margin_ratio"]), depth_quantiles=(lo, hi),
                           depth_axis_offset_ratio=float(p["depth_axis_offset_ratio"]))


def _berry(inst: Instance, shape) -> dict:
    """What the instance says of its berry (``extra``: mask / segmentation, box, top_px, length_px)."""
    e = inst.extra or {}
    mask = e.get("mask")
    if mask is None and e.get("segmentation"):
        mask = segmentation_to_mask(e["segmentation"], int(shape[0]), int(shape[1]))
    return {"mask": mask, "box": e.get("box"), "top_px": e.get("top_px"),
            "length_px": float(e.get("length_px", float("nan")))}


def min_score_of(cfg: RobotConfig, detector) -> float:
    """The score a berry needs to become a target: ``robot.min_score``, or with ``null`` the detector's own
    threshold chosen on val (``operating_threshold``: the model folder's ``operating_point.json``). A null with
    no such threshold is a ValueError naming the model folder."""
    if cfg.min_score is not None:
        return float(cfg.min_score)
    t = getattr(detector, "operating_threshold", None)
    if t is None:
        where = getattr(detector, "model_dir", None)
        raise ValueError(f"robot.min_score is null (the model's val-chosen threshold), but {where or 'the detector'} "
                         "has no operating_point.json (a model trained before the val-chosen threshold): "
                         "retrain it or set robot.min_score to a number")
    return float(t)


def _candidates(frame: Frame, detector: Detector, camera: CameraModel, T_base_cam: RigidTransform,
                envelope: Envelope, cfg: RobotConfig, rule) -> list[Candidate]:
    approach = Approach(cfg.approach)
    min_score = min_score_of(cfg, detector)
    out = []
    for j, inst in enumerate(detector(frame)):
        base = dict(source=f"{frame.stem}#{j}", frame=frame.stem, class_name=inst.class_name,
                    score=float(inst.score), picking_px=tuple(float(a) for a in inst.picking_point))
        none = dict(position=None, axis=None, picking=None, approach=None)
        if inst.class_name not in cfg.classes:
            out.append(Candidate(**base, depth_px=0, **none, skip=f"filtered: class {inst.class_name}"))
            continue
        if not inst.score >= min_score:
            out.append(Candidate(**base, depth_px=0, **none, skip=f"filtered: score {inst.score:.3f}"))
            continue
        if cfg.require_visible and not inst.visible:
            out.append(Candidate(**base, depth_px=0, **none, skip="filtered: picking point occluded"))
            continue
        if frame.depth is None and inst.point_cam is None:
            out.append(Candidate(**base, depth_px=0, **none, skip="no depth for this frame (RGB only)"))
            continue
        source = "detector"
        if frame.depth is None:   # the detector's own 3-D point, no depth map to check it against
            p_cam, n = np.asarray(inst.point_cam, dtype=float), -1
        else:                     # the one picking-depth rule (lab.picking), checked against the berry
            r = picking_point_3d(inst.picking_point, depth=frame.depth, camera=camera,
                                 **_berry(inst, frame.depth.shape), half_window=cfg.depth_window_px,
                                 margin_ratio=rule.depth_margin_ratio, quantiles=rule.depth_quantiles,
                                 axis_offset_ratio=rule.depth_axis_offset_ratio,
                                 min_valid_px=cfg.min_valid_px, depth_range_m=cfg.depth_range_m)
            n = r["window_px"]
            window = (2 * cfg.depth_window_px + 1) ** 2
            whose = "" if inst.point_cam is None else "detector point: "
            if inst.point_cam is not None or r["xyz"] is None:
                if n == 0:
                    out.append(Candidate(**base, depth_px=0, **none,
                                         skip=f"{whose}no valid depth at picking point {base['picking_px']}"))
                    continue
                if n < cfg.min_valid_px:
                    out.append(Candidate(**base, depth_px=n, **none,
                                         skip=f"{whose}depth from {n} of {window} pixels at picking point "
                                              f"{base['picking_px']}, fewer than min_valid_px {cfg.min_valid_px}"))
                    continue
            if inst.point_cam is not None:
                p_cam = np.asarray(inst.point_cam, dtype=float)
                lo_hi = r["range_m"]
                if lo_hi is not None and not lo_hi[0] <= p_cam[2] <= lo_hi[1] and r["xyz"] is not None:
                    p_cam, n, source = np.asarray(r["xyz"], dtype=float), r["depth_px"], r["depth_source"]
            elif r["xyz"] is None:
                why = (r["reason"] if r["range_m"] is None and r.get("reason") else   # a berry without depth of its own
                       f"picking point depth {r['window_z']:.3f} m off its berry "
                       f"{r['range_m']} and fewer than min_valid_px {cfg.min_valid_px} depth pixels on the berry")
                out.append(Candidate(**base, depth_px=n, **none, skip=why))
                continue
            else:
                p_cam, n, source = np.asarray(r["xyz"], dtype=float), r["depth_px"], r["depth_source"]
        use_own = approach is Approach.berry and inst.approach_axis is not None
        axis_cam = np.asarray(inst.approach_axis, dtype=float) if use_own else p_cam
        p = T_base_cam.apply(p_cam)
        a = T_base_cam.apply_vector(axis_cam)
        geo = dict(position=tuple(float(v) for v in p), axis=tuple(float(v) for v in a), picking=None, approach=None)
        na = float(np.linalg.norm(a))
        if not (np.all(np.isfinite(p)) and math.isfinite(na) and na > 1e-9):
            out.append(Candidate(**base, depth_px=n, **geo, skip=f"non-finite position {p.tolist()} or axis",
                                 depth_source=source))
            continue
        a = a / na
        picking = pose_vector(p, a)
        appr = pose_vector(p - cfg.approach_offset_m * a, a)
        why = next((f"{name} pose outside the envelope: {w}" for name, pose in (("picking", picking), ("approach", appr))
                    if (w := envelope.violation(pose))), None)
        geo.update(picking=tuple(float(v) for v in picking), approach=tuple(float(v) for v in appr))
        out.append(Candidate(**base, depth_px=n, **geo, skip=why, depth_source=source))
    return out


def frame_targets(rgb: np.ndarray, depth: Optional[np.ndarray], camera: CameraModel, *, detector: Detector,
                  T_base_cam: RigidTransform, cfg: RobotConfig, stem: str = "frame", picking=None,
                  annotations: Optional[list] = None) -> list[Candidate]:
    """The robot loop on one frame: every berry ``detector`` finds, as a :class:`Candidate`.

    rgb : (H, W, 3) uint8; depth : (H, W) uint16 mm, or None; camera : its intrinsics;
    ``T_base_cam`` the camera pose in the robot base frame; cfg : the typed ``robot``
    section (classes, min_score, require_visible, depth window / range / ``min_valid_px``,
    approach, approach offset, envelope); picking : ``detection.picking`` (:func:`picking_params`;
    None: params.yaml's). A berry's 3-D point is :func:`lab.picking.picking_point_3d` -- the
    window's depth where it lies on the berry (the instance's mask / box / top key-point),
    else the berry's -- or the detector's own (``point_cam``, replaced by the berry's where it
    lies off the berry's depth range); the window must hold at least ``cfg.min_valid_px``
    valid pixels unless the berry gave the depth (without a depth map only a detector's own
    point is used, ``depth_px`` -1). annotations : the frame's (for the annotations detector). Candidates with ``skip`` None are the targets;
    the duplicate filter across frames is the queue's (:meth:`TargetQueue.offer`).
    """
    _check_depth_params(cfg)
    frame = Frame(stem=stem, rgb=rgb, depth=depth, path=Path(stem), annotations=annotations)
    return _candidates(frame, detector, camera, T_base_cam, Envelope.from_config(cfg.envelope), cfg,
                       picking or picking_params())


def fill_queue(queue: TargetQueue, frames: Iterable[Frame], detector: Detector, camera: CameraModel,
               T_base_cam: RigidTransform, *, cfg: RobotConfig, progress: bool = True, picking=None) -> dict:
    """Frames -> :func:`frame_targets` -> ``queue``.

    Filtered candidates (class, score, occluded: an occluded picking point's depth is the
    occluder's -- on synthetic Dataset-1 a median 3-D error of 57 mm against 1.2 mm when
    seen) are counted; rejected ones (no depth, too few valid depth pixels, outside the
    envelope) are logged with their reason (:meth:`TargetQueue.reject`); targets are
    offered, and the queue skips duplicates (never within one frame) and sources already in
    its pick log. picking : ``detection.picking`` (None: params.yaml's, :func:`picking_params`).
    Returns counts: frames, instances, queued, rejected, filtered,
    duplicates, logged.
    """
    from tqdm import tqdm

    _check_depth_params(cfg)
    envelope = Envelope.from_config(cfg.envelope)
    picking = picking or picking_params()
    counts = {"frames": 0, "instances": 0, "queued": 0, "rejected": 0, "filtered": 0, "duplicates": 0, "logged": 0}
    for frame in tqdm(frames, desc="frames", unit="frame", disable=not progress):
        counts["frames"] += 1
        for c in _candidates(frame, detector, camera, T_base_cam, envelope, cfg, picking):
            counts["instances"] += 1
            if c.skip is not None and c.skip.startswith("filtered"):
                counts["filtered"] += 1
            elif c.skip is not None:
                queue.reject(c.source, c.skip, c.position)
                counts["rejected"] += 1
            else:
                before = dict(queue.skips)
                t = queue.offer(c.position, c.axis, class_name=c.class_name, score=c.score, source=c.source,
                                frame=c.frame)
                if t is not None:
                    counts["queued"] += 1
                elif queue.skips["logged"] > before.get("logged", 0):
                    counts["logged"] += 1
                elif queue.skips["duplicate"] > before.get("duplicate", 0):
                    counts["duplicates"] += 1
                else:
                    counts["rejected"] += 1
    return counts


def build_loop(cfg: RobotConfig, *, detector: Optional[Detector] = None, log: Optional[PickLog] = None
               ) -> tuple[TargetQueue, Callable[[bool], dict]]:
    """A queue for ``cfg`` (restored from ``log`` when given, or later through
    :meth:`TargetQueue.attach_log`) and ``fill(progress)``, which runs the picking loop into it.

    The camera (:func:`lab.camera.as_camera` of ``cfg.camera`` or ``cfg.camera_json``), its
    pose in the base frame (:func:`~lab.robot.poses.camera_pose` of ``cfg.extrinsics`` or
    ``cfg.extrinsics_file``), the picking-depth rule (:func:`picking_params`) and the detector
    (``cfg.model``, unless ``detector`` is given) are read here, before any frame.
    """
    _check_depth_params(cfg)
    camera = as_camera(cfg.camera_spec(), source="robot.camera")
    T_base_cam = camera_pose(cfg.extrinsics_spec())
    detector = detector or make_detector(cfg.model, camera=camera)
    picking = picking_params()
    queue = TargetQueue.from_config(cfg, log=log)

    def fill(progress: bool = True) -> dict:
        return fill_queue(queue, frame_source(cfg.frames, camera=camera), detector, camera, T_base_cam,
                          cfg=cfg, progress=progress, picking=picking)

    return queue, fill


def _interrupt(signum, _frame):
    raise KeyboardInterrupt(f"signal {signum}")


def serve(cfg: RobotConfig, *, detector: Optional[Detector] = None, exit_when_done: bool = False,
          max_seconds: Optional[float] = None, on_ready: Optional[Callable[[TargetServer], None]] = None,
          progress: bool = True) -> dict:
    """Run the picking loop into a queue and serve it until interrupted.

    cfg : the typed ``robot`` section. Camera, extrinsics, detector and the listen address
    are checked first; only then is the pick log ``cfg.log`` opened (and its earlier runs
    restored), so bad input writes nothing. With ``exit_when_done`` the server stops once
    the loop has finished and every target has been claimed and reported; ``max_seconds``
    bounds the run; SIGINT and (in the main thread) SIGTERM stop it cleanly. Either way the
    summary (:meth:`TargetQueue.summary`) ends the pick log as a ``stop`` event.
    ``on_ready(server)`` is called once the server listens. Returns the fill counts plus
    ``served``, ``results``, ``rejections``, ``summary`` and ``stopped`` (why it stopped).
    """
    queue, fill = build_loop(cfg, detector=detector)
    server = TargetServer.from_config(queue, cfg)        # binds: a bad address fails here
    try:
        picklog = PickLog(cfg.log, frames=str(cfg.frames), model=str(cfg.model))
    except BaseException:
        server.server_close()
        raise
    old_term = None
    if threading.current_thread() is threading.main_thread():
        old_term = signal.signal(signal.SIGTERM, _interrupt)
    counts: dict = {}
    stopped = "done"
    try:
        queue.attach_log(picklog)
        t0 = time.monotonic()
        with server:
            log.info("serving picking targets on %s (XML-RPC, HTTP/1.1); pick log %s, run %d",
                     server.url, picklog.path, picklog.run)
            if on_ready:
                on_ready(server)
            try:
                counts = fill(progress)
                log.info("picking loop done: %s; %d target(s) queued", counts, queue.pending())
                while True:
                    if exit_when_done and queue.pending() == 0 and queue.in_flight() == 0:
                        break
                    if max_seconds is not None and time.monotonic() - t0 > max_seconds:
                        stopped = "max_seconds"
                        log.info("max_seconds reached; stopping")
                        break
                    time.sleep(0.05)
            except KeyboardInterrupt as exc:
                stopped = f"interrupted ({exc or 'SIGINT'})"
                log.info("%s; stopping", stopped)
        summary = {**queue.summary(), "stopped": stopped}
        picklog.append({"e": "stop", "summary": summary})
    finally:
        picklog.close()
        server.server_close()
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    return {**counts, "served": list(queue.served), "results": queue.results,
            "rejections": [r.reason for r in queue.rejected], "summary": summary, "stopped": stopped}


def summary_line(out: dict) -> str:
    """The one-line JSON summary ``python -m lab serve`` prints when it stops."""
    return json.dumps(out["summary"], sort_keys=True)

"""Detectors of the picking loop: callables ``frame -> list[Instance]``.

:class:`AnnotationDetector` replays a Dataset-1 sample's annotations (dry runs, tests);
:class:`ModelDetector` wraps a trained model through :mod:`lab.detection`.
"""

from __future__ import annotations

import importlib
import json
import inspect
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from ..camera import CameraModel
from ..schema import CLASSES, KEYPOINT_NAMES
from .frames import Frame

__all__ = ["Instance", "AnnotationDetector", "ModelDetector", "make_detector"]


@dataclass(frozen=True)
class Instance:
    """One detected berry. picking_point : (u, v) pixels; approach_axis : (3,) camera
    frame, the direction the tool moves in to reach the picking point (None: along the
    viewing ray); score : 0..1; class_name : one of lab.schema.CLASSES; point_cam : (3,)
    camera frame, m, when the detector already computed the 3-D picking point (else it
    comes from the frame's depth at ``picking_point``); visible : the picking point was
    seen, not occluded (its depth would be the occluder's)."""

    picking_point: tuple[float, float]
    score: float = 1.0
    class_name: str = CLASSES[0]
    approach_axis: Optional[tuple[float, float, float]] = None
    extra: dict = field(default_factory=dict)
    point_cam: Optional[tuple[float, float, float]] = None
    visible: bool = True


class AnnotationDetector:
    """Detector that replays the annotations of a Dataset-1 frame (:attr:`Frame.annotations`).

    For dry runs and tests: every annotated berry with a labelled picking point (key-point
    ``picking_point``, visibility > 0) is an instance with score 1 (or its ``score``);
    ``visible`` is True for COCO visibility 2, False for 1 (occluded).
    """

    #: ``robot.min_score: null`` keeps every annotated berry (each scores 1)
    operating_threshold = 0.0

    def __call__(self, frame: Frame) -> list[Instance]:
        if frame.annotations is None:
            raise ValueError(f"frame {frame.path}: no annotations; the annotations detector reads a "
                             "Dataset-1 folder (<stem>_rgb.png, <stem>_rdepth.npy, <stem>.json)")
        k = KEYPOINT_NAMES.index("picking_point")
        out = []
        for i, ann in enumerate(frame.annotations):
            try:
                kp = ann["keypoints"]
                u, v, vis = (float(a) for a in kp[3 * k: 3 * k + 3])
                cls = CLASSES[int(ann["category_id"])]
            except (KeyError, IndexError, TypeError, ValueError) as exc:
                raise ValueError(f"frame {frame.stem}: annotation {i} lacks a picking point or class ({exc})") from exc
            if vis <= 0:
                continue
            extra = {"annotation": i, **_berry_of(ann)}
            if "berry_id" in ann:
                extra["berry_id"] = ann["berry_id"]
            out.append(Instance((u, v), float(ann.get("score", 1.0)), cls, None, extra, visible=vis >= 2))
        return out


def _berry_of(ann: dict) -> dict:
    """The berry of one Detectron-2 annotation for :func:`lab.picking.picking_point_3d`:
    ``segmentation``, ``box`` [x0, y0, x1, y1] (``bbox_mode`` 0 XYXY, 1 XYWH), ``top_px`` and
    ``length_px`` (top -> bottom) where its key-points are labelled."""
    out: dict = {}
    if ann.get("segmentation"):
        out["segmentation"] = ann["segmentation"]
    if ann.get("bbox") is not None and len(ann["bbox"]) == 4:
        x0, y0, a, b = (float(v) for v in ann["bbox"])
        out["box"] = [x0, y0, a, b] if int(ann.get("bbox_mode", 0)) == 0 else [x0, y0, x0 + a, y0 + b]
    kp = np.asarray(ann.get("keypoints", []), dtype=float).ravel()
    if kp.size == 3 * len(KEYPOINT_NAMES):
        kp = kp.reshape(-1, 3)
        top, bottom = kp[KEYPOINT_NAMES.index("top")], kp[KEYPOINT_NAMES.index("bottom")]
        if top[2] > 0:
            out["top_px"] = (float(top[0]), float(top[1]))
            if bottom[2] > 0:
                out["length_px"] = float(np.linalg.norm(bottom[:2] - top[:2]))
    return out


class ModelDetector:
    """Detector wrapping a trained Detectron-2 model through :mod:`lab.detection`.

    Uses ``lab.detection.load_predictor(model_dir)`` and
    ``lab.detection.predict_instances(predictor, rgb, depth=..., K=...)`` (imported
    lazily). Each predicted instance may be an :class:`Instance`, or a dict / object with
    ``picking_px`` / ``picking_point`` (u, v) or ``keypoints`` ((5, 3), 15 numbers, or
    {name: [x, y, s]}), ``score``, ``class`` / ``class_name`` or ``class_id`` /
    ``category_id``; optionally ``picking_xyz`` (3-D picking point, camera frame, m: the
    detection stage's own depth fallbacks) and ``axis_xyz`` (the berry axis, top ->
    bottom, camera frame), whose reverse (bottom -> top: the tool slides up the berry onto
    the peduncle) becomes the approach axis. Its ``bbox`` and ``top`` / ``bottom`` key-points
    go to ``extra`` (``box``, ``top_px``, ``length_px``): the berry the loop checks the picking
    depth against (:func:`lab.picking.picking_point_3d`).
    """

    def __init__(self, model_dir: str | os.PathLike, *, camera: Optional[CameraModel] = None, exported: str = "auto",
                 windowed: bool = True):
        try:
            detection = importlib.import_module("lab.detection")
        except ImportError as exc:
            raise RuntimeError(f"--model {model_dir}: lab.detection is not available ({exc}); "
                               "use --model annotations for a dry run") from exc
        for name in ("load_predictor", "predict_instances"):
            if not hasattr(detection, name):
                raise RuntimeError(f"--model {model_dir}: lab.detection has no {name}(); "
                                   "use --model annotations for a dry run")
        self._detection = detection
        self.camera = camera
        # windowed: each berry's picking geometry on its own window of the frame, not on full-frame masks
        self.windowed = bool(windowed)
        #: seconds of the predictor and of the picking geometry, accumulated (lab.robot.benchmark reads them)
        self.times: dict = {}
        # exported: the OpenVINO export of the backbone where it measured faster (lab.detection.export)
        self.predictor = detection.load_predictor(model_dir, exported=exported)
        # the score threshold chosen on val when the model was trained (robot.min_score: null takes it)
        op = Path(model_dir) / "operating_point.json"
        self.operating_threshold = json.loads(op.read_text()).get("robot_threshold") if op.is_file() else None
        self.model_dir = Path(model_dir)
        # a lab.detection without the windowed geometry / timings (an older one, a stand-in) gets neither
        takes = inspect.signature(detection.predict_instances).parameters
        self._kw = {"polygons": False, **({"windowed": self.windowed} if "windowed" in takes else {}),
                    **({"times": self.times} if "times" in takes else {})}

    def __call__(self, frame: Frame) -> list[Instance]:
        kw = self._kw
        if frame.depth is not None and self.camera is not None:
            found = self._detection.predict_instances(self.predictor, frame.rgb, depth=frame.depth, K=self.camera.K, **kw)
        else:
            found = self._detection.predict_instances(self.predictor, frame.rgb, **kw)
        return [_as_instance(obj) for obj in found]


def _get(obj: Any, *names: str, default: Any = None) -> Any:
    for n in names:
        if isinstance(obj, dict) and n in obj:
            return obj[n]
        if not isinstance(obj, dict) and hasattr(obj, n):
            return getattr(obj, n)
    return default


def _vec(v: Any, n: int) -> Optional[tuple[float, ...]]:
    if v is None:
        return None
    a = np.asarray(v, dtype=float).ravel()
    return tuple(float(x) for x in a[:n]) if a.size >= n else None


def _as_instance(obj: Any) -> Instance:
    if isinstance(obj, Instance):
        return obj
    pp = _get(obj, "picking_px", "picking_point")
    if pp is None:
        kp = _get(obj, "keypoints")
        if kp is None:
            raise ValueError(f"detection result has neither picking_px nor keypoints: {obj!r}")
        if isinstance(kp, dict):
            pp = kp["picking_point"][:2]
        else:
            pp = np.asarray(kp, dtype=float).reshape(-1, 3)[KEYPOINT_NAMES.index("picking_point"), :2]
    pp = _vec(pp, 2)
    cls = _get(obj, "class_name", "class")
    if not isinstance(cls, str):
        cid = _get(obj, "class_id", "category_id", "pred_class", default=0)
        cls = CLASSES[int(cid)]
    axis = _vec(_get(obj, "approach_axis"), 3)
    if axis is None:
        berry = _vec(_get(obj, "axis_xyz"), 3)
        axis = None if berry is None else tuple(-a for a in berry)
    extra = {}
    box = _vec(_get(obj, "bbox"), 4)
    if box is not None:
        extra["box"] = list(box)   # lab.detection's [x0, y0, x1, y1]
    kp = _get(obj, "keypoints")
    if isinstance(kp, dict) and "top" in kp:
        extra["top_px"] = tuple(float(a) for a in kp["top"][:2])
        if "bottom" in kp:
            extra["length_px"] = float(np.linalg.norm(np.subtract(kp["bottom"][:2], kp["top"][:2])))
    return Instance(pp, float(_get(obj, "score", default=1.0)), str(cls), axis, extra,
                    point_cam=_vec(_get(obj, "picking_xyz"), 3),
                    visible=bool(_get(obj, "picking_visible", default=True)))


def make_detector(model: str, *, camera: Optional[CameraModel] = None) -> Callable[[Frame], list[Instance]]:
    """``"annotations"`` -> :class:`AnnotationDetector`; else a model folder -> :class:`ModelDetector`."""
    if model == "annotations":
        return AnnotationDetector()
    if not Path(model).is_dir():
        raise FileNotFoundError(f"--model {model}: not a folder (and not 'annotations')")
    return ModelDetector(model, camera=camera)

"""Inference with a trained lab model: the predictor, per-berry results with picking geometry, overlays."""

from __future__ import annotations

import functools
import logging
import os
from pathlib import Path

import numpy as np

from .. import picking
from ..camera import CameraModel, as_camera
from ..io import read_rgb  # re-exported: lab.detection.read_rgb
from ..masks import mask_to_polygons
from ..schema import CLASSES, KEYPOINT_NAMES
from .config import add_strawberry_config, check_strawberry_config
from .backbones import register_backbones
from .heads import register_heads

log = logging.getLogger(__name__)

__all__ = ["read_rgb", "read_model_config", "read_strawberry_config", "load_predictor", "predict_instances", "drawable_instances", "draw_predictions"]


def read_model_config(model_dir: str | os.PathLike):
    """The Detectron-2 config of a trained lab model folder (its ``config.yaml``, lab keys checked),
    not frozen. FileNotFoundError / ValueError naming the file."""
    from detectron2.config import get_cfg

    cfg_file = Path(model_dir) / "config.yaml"
    if not cfg_file.is_file():
        raise FileNotFoundError(f"{cfg_file}: missing from the model directory")
    register_heads()
    register_backbones()
    cfg = get_cfg()
    add_strawberry_config(cfg)
    try:
        cfg.merge_from_file(str(cfg_file))
    except Exception as exc:
        raise ValueError(f"{cfg_file}: not a valid lab model config ({exc})") from exc
    check_strawberry_config(cfg, source=str(cfg_file))
    return cfg


def read_strawberry_config(model_dir: str | os.PathLike):
    """``cfg.STRAWBERRY`` of a trained lab model folder: its backbone, data set, precision, ..."""
    return read_model_config(model_dir).STRAWBERRY


def _device() -> str:
    """The device a predictor runs on: ``cuda`` where torch sees a GPU, else ``cpu``."""
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def load_predictor(model_dir: str | os.PathLike, *, exported: str = "auto", opts: dict | None = None):
    """A Detectron-2 ``DefaultPredictor`` for a trained lab model directory
    (config.yaml + model_final.pth). Raises FileNotFoundError / ValueError naming the
    file when the directory is missing or corrupt.

    exported : ``auto`` runs the OpenVINO export of the backbone (:mod:`lab.detection.export`,
    ``<model_dir>/exported/backbone.xml``) only on a CPU, where the same-run benchmark on this CPU
    (``exported/choice.json``, :func:`lab.detection.export.choose_export`) measured it faster and the IR
    was exported from the folder's current ``model_final.pth`` (else the PyTorch model, the reason
    logged); ``always`` (or ``yes``) requires the export (a missing IR: FileNotFoundError; one of other
    weights: :class:`~lab.detection.export.StaleExportError`; on CUDA: ValueError), at the precision of
    ``choice.json`` or else ``STRAWBERRY.EXPORT_PRECISION``; ``never`` is the PyTorch model.
    ``predictor.exported`` says which ran, ``predictor.export_reason`` why. opts : Detectron-2
    ``{KEY: value}`` merged into the model's config before the predictor is built (e.g. the test-time
    size ``INPUT.MIN_SIZE_TEST`` / ``INPUT.MAX_SIZE_TEST`` of the data set it runs on); a key the
    config lacks is a ValueError naming it."""
    if exported == "yes":
        exported = "always"
    if exported not in ("auto", "always", "never"):
        raise ValueError(f"exported must be auto, always (yes) or never, got '{exported}'")
    import torch
    from detectron2.engine import DefaultPredictor

    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise FileNotFoundError(f"{model_dir}: model directory not found")
    cfg_file, weights = model_dir / "config.yaml", model_dir / "model_final.pth"
    for p in (cfg_file, weights):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: missing from the model directory")
    device = _device()
    if exported == "always" and device != "cpu":
        raise ValueError(f"{model_dir}: exported='always' on {device}: the OpenVINO export is for the CPU")
    cfg = read_model_config(model_dir)
    cfg.MODEL.WEIGHTS = str(weights)
    cfg.MODEL.DEVICE = device
    cfg.DATASETS.TEST = ()
    if opts:
        try:
            cfg.merge_from_list([v for k, val in opts.items() for v in (k, val)])
        except Exception as exc:
            raise ValueError(f"{model_dir}: cannot apply {opts} to config.yaml ({exc})") from exc
    cfg.freeze()
    try:
        with open(weights, "rb") as fh:
            torch.load(fh, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise ValueError(f"{weights}: corrupt checkpoint ({type(exc).__name__}: {exc})") from exc
    try:
        predictor = DefaultPredictor(cfg)
    except Exception as exc:
        raise ValueError(f"{model_dir}: cannot build the model from config.yaml + model_final.pth ({exc})") from exc
    from . import export as X

    predictor.exported, predictor.export_reason = False, "exported='never'"
    if exported == "never":
        return predictor
    if exported == "always":
        if not X.exported_backbone_path(model_dir).is_file():
            raise FileNotFoundError(f"{X.exported_backbone_path(model_dir)}: exported backbone (.xml + .bin) not found")
        stale = X.export_staleness(model_dir)
        if stale:
            raise X.StaleExportError(stale)
        choice = X.read_choice(model_dir) or {}
        precision, reason = choice.get("precision") or str(cfg.STRAWBERRY.EXPORT_PRECISION), "exported='always'"
    else:
        precision, reason = X.export_choice(model_dir, device=device)
        if precision is None:
            if X.exported_backbone_path(model_dir).is_file():
                log.info("%s: the export is not used: %s", model_dir, reason)
            predictor.export_reason = reason
            return predictor
    X.use_exported(predictor, model_dir, precision=precision, num_threads=int(cfg.STRAWBERRY.NUM_THREADS))
    predictor.exported, predictor.export_reason = True, f"OpenVINO {precision}: {reason}"
    return predictor


def _camera_of(camera, K, size: tuple[int, int]) -> CameraModel | None:
    if camera is not None and K is not None:
        raise ValueError("give camera or K, not both")
    if K is not None:  # a bare (3, 3) matrix: a pinhole camera of this image's size
        return CameraModel(K=np.asarray(K, dtype=float), dist=np.zeros(5), image_size=size)
    return None if camera is None else as_camera(camera)


def _window(box, kp: np.ndarray, extra, *, pad: int, size: tuple[int, int]) -> tuple[int, int, int, int]:
    """[x0, y0, x1, y1) integer window of the image (W, H = ``size``) holding ``box``, the finite key-points
    and the ``extra`` pixels, each ``pad`` pixels around."""
    xs = [float(box[0]), float(box[2]), *(float(p[0]) for p in extra)]
    ys = [float(box[1]), float(box[3]), *(float(p[1]) for p in extra)]
    ok = np.all(np.isfinite(kp[:, :2]), axis=1)
    xs += kp[ok, 0].tolist()
    ys += kp[ok, 1].tolist()
    w, h = size
    return (min(max(int(np.floor(min(xs))) - pad, 0), w), min(max(int(np.floor(min(ys))) - pad, 0), h),
            max(min(int(np.ceil(max(xs))) + pad + 1, w), 0), max(min(int(np.ceil(max(ys))) + pad + 1, h), 0))


def _geometry_in_window(kp: np.ndarray, mask: np.ndarray | None, box, *, depth, cam, size, **rule) -> dict:
    """:func:`lab.picking.picking_geometry` of one instance computed on the window of the image that holds its
    box, key-points and picking pixel (each with the depth window's margin) instead of the whole frame: the
    same pixels and depths, so the same result (to float rounding of the PCA means), at the cost of the berry's
    region instead of the frame's. kp : (5, 3) float64, full-image pixels; mask : (H, W) bool or None."""
    pad = int(rule["half_window"]) + 2    # Detectron-2 pastes a mask at most one pixel outside its box
    x0, y0, x1, y1 = _window(box, kp, (), pad=pad, size=size)
    off = np.array([x0, y0, 0.0])

    def shifted(b):
        return None if b is None else [float(b[0]) - x0, float(b[1]) - y0, float(b[2]) - x0, float(b[3]) - y0]

    if depth is None or cam is None:      # the 2-D part only: the window of the box and key-points holds it
        g = picking.picking_geometry(kp - off, mask=None if mask is None else mask[y0:y1, x0:x1], box=shifted(box),
                                     **rule)
        g["picking_px"] = (np.asarray(g["picking_px"], dtype=float) + off[:2]).tolist()
        return g
    if rule.get("estimate_unseen", True) and not kp[KEYPOINT_NAMES.index("picking_point"), 2] > rule["score_thresh"]:
        # the picking pixel is estimated (top + axis): the window must hold it and its depth window too
        g = picking.picking_geometry(kp - off, mask=None if mask is None else mask[y0:y1, x0:x1], box=shifted(box),
                                     **rule)
        px = np.asarray(g["picking_px"], dtype=float) + off[:2]
        w = _window(box, kp, [px], pad=pad, size=size)
        if w != (x0, y0, x1, y1):
            x0, y0, x1, y1 = w
            off = np.array([x0, y0, 0.0])
    g = picking.picking_geometry(kp - off, mask=None if mask is None else mask[y0:y1, x0:x1], box=shifted(box),
                                 depth=depth[y0:y1, x0:x1], camera=cam.crop(x0, y0, x1 - x0, y1 - y0), **rule)
    g["picking_px"] = (np.asarray(g["picking_px"], dtype=float) + off[:2]).tolist()
    return g


def _params_rule() -> dict:
    """params.yaml's picking rule: {"depth_rule" (the depth rule and the robot's gates), "top_fallback_thresh"},
    read once per version of the file (:func:`lab.detection.evaluate.picking_rule_of_params`)."""
    from ..config import project_root

    path = project_root() / "params.yaml"
    geo, depth_rule = _params_rule_of(str(path), path.stat().st_mtime_ns)
    return {"depth_rule": dict(depth_rule), "top_fallback_thresh": dict(geo)["top_fallback_thresh"],
            "estimate_unseen": dict(geo)["estimate_unseen"]}


@functools.lru_cache(maxsize=4)
def _params_rule_of(path: str, mtime_ns: int) -> tuple:
    from .evaluate import _split_rule, picking_rule_of_params

    geo, depth_rule = _split_rule(picking_rule_of_params(path))
    return tuple(geo.items()), tuple(depth_rule.items())


def predict_instances(predictor, rgb: np.ndarray, *, depth: np.ndarray | None = None, camera=None,
                      K: np.ndarray | None = None, polygons: bool = True, windowed: bool = False,
                      times: dict | None = None, depth_rule: dict | None = None) -> list[dict]:
    """Run ``predictor`` on one image; one dict per detected berry.

    rgb : (H, W, 3) uint8 RGB; depth : (H, W) aligned depth, uint16 mm (optional, same
    size); camera : the intrinsics (anything :func:`lab.camera.as_camera` reads), or K :
    a (3, 3) pinhole matrix; needed with depth. Each dict: class, class_id, score,
    bbox [x0, y0, x1, y1], mask_polygon [[x, y, ...], ...], keypoints {name: [x, y, score]},
    and the picking geometry of :func:`lab.picking.picking_geometry` (thresholds, offset and
    depth window from the model's ``cfg.STRAWBERRY``). polygons : False leaves ``mask_polygon``
    empty (the robot's loop needs no outline: tracing it at full resolution costs more than the heads).
    windowed : the picking geometry on each berry's window of the frame (:func:`_geometry_in_window`: the
    robot's loop; the same picking points) instead of full-frame masks. times : a dict that accumulates the
    seconds of ``predictor`` (resize + model + Detectron-2's post-processing) and ``picking_geometry``.
    depth_rule : with depth, the picking point's depth rule of :func:`lab.picking.picking_geometry`
    (``margin_ratio``, ``quantiles``, ``axis_offset_ratio``, ``min_valid_px``, ``depth_range_m``: the
    berry's mask, else its box, checks the window; no point and a ``depth_reason`` for a berry without depth
    of its own); None: params.yaml's (:func:`lab.detection.evaluate.picking_rule_of_params`), the rule
    the evaluation and the robot loop share.
    """
    import time

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3), got shape {rgb.shape}")
    if depth is not None and depth.shape[:2] != rgb.shape[:2]:
        raise ValueError(f"depth size {depth.shape[1]}x{depth.shape[0]} differs from image size {rgb.shape[1]}x{rgb.shape[0]}")
    cam = _camera_of(camera, K, (rgb.shape[1], rgb.shape[0]))
    t0 = time.perf_counter()
    out = predictor(np.ascontiguousarray(rgb[:, :, ::-1]))["instances"].to("cpu")
    t1 = time.perf_counter()
    st = predictor.cfg.STRAWBERRY
    rule = dict(score_thresh=float(st.KEYPOINT_VISIBLE_THRESH), half_window=int(st.DEPTH_HALF_WINDOW),
                offset_ratio=float(st.PICKING_OFFSET_RATIO))
    params_rule = _params_rule()
    rule["top_fallback_thresh"] = params_rule["top_fallback_thresh"]   # the key-point score gate (issue 30; None: off)
    rule["estimate_unseen"] = params_rule["estimate_unseen"]           # an unseen picking key-point: estimated or kept
    if depth is not None:
        rule["depth_rule"] = params_rule["depth_rule"] if depth_rule is None else dict(depth_rule)
    res = []
    for i in range(len(out)):
        cid = int(out.pred_classes[i])
        mask = out.pred_masks[i].numpy() if out.has("pred_masks") else None
        kp = out.pred_keypoints[i].numpy() if out.has("pred_keypoints") else np.zeros((len(KEYPOINT_NAMES), 3))
        box = out.pred_boxes.tensor[i].tolist()
        if windowed:
            geo = _geometry_in_window(np.asarray(kp, dtype=float), mask, box, depth=depth, cam=cam,
                                      size=(rgb.shape[1], rgb.shape[0]), **rule)
        else:
            geo = picking.picking_geometry(kp, mask=mask, box=box, depth=depth, camera=cam, **rule)
        res.append({
            "class": CLASSES[cid], "class_id": cid, "score": float(out.scores[i]),
            "bbox": box,
            "mask_polygon": mask_to_polygons(mask) if mask is not None and polygons else [],
            "keypoints": {n: kp[j].tolist() for j, n in enumerate(KEYPOINT_NAMES)},
            **geo,
        })
    if times is not None:
        times["predictor"] = times.get("predictor", 0.0) + t1 - t0
        times["picking_geometry"] = times.get("picking_geometry", 0.0) + time.perf_counter() - t1
    return res


def drawable_instances(instances: list[dict]) -> list[dict]:
    """:func:`predict_instances` results -> instances for :func:`lab.draw.draw_instances`
    (``segmentation`` polygons, ``bbox`` XYWH, flat ``keypoints``, picking point).

    >>> d = drawable_instances([{"class_id": 0, "score": 0.9, "bbox": [1, 2, 5, 8], "mask_polygon": [],
    ...                          "keypoints": {"picking_point": [3, 1, 0.5]}, "picking_px": [3, 1],
    ...                          "picking_estimated": False}])[0]
    >>> d["bbox"], d["keypoints"]
    ([1.0, 2.0, 4.0, 6.0], [3, 1, 0.5])
    """
    out = []
    for inst in instances:
        x0, y0, x1, y1 = (float(v) for v in inst["bbox"])
        out.append({
            "segmentation": inst["mask_polygon"], "bbox": [x0, y0, x1 - x0, y1 - y0],
            "keypoints": [v for n in KEYPOINT_NAMES if n in inst["keypoints"] for v in inst["keypoints"][n]],
            "class_id": inst["class_id"], "score": inst["score"],
            "picking_px": inst["picking_px"], "picking_estimated": inst["picking_estimated"],
        })
    return out


def draw_predictions(rgb: np.ndarray, instances: list[dict], *, kpt_thresh: float) -> np.ndarray:
    """Overlay (RGB uint8) of :func:`predict_instances` results through :func:`lab.draw.draw_instances`:
    mask outline, box, key-points above ``kpt_thresh``, picking point (dot seen, cross estimated)."""
    from ..draw import draw_instances

    return draw_instances(rgb, drawable_instances(instances), kpt_thresh=kpt_thresh)

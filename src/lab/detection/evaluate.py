"""Evaluation on a pycocotools ground truth + a COCO results list (testable without a model).

- :func:`table3_metrics`: P1's Table III (mask AP and key-point AP per class at IoU/OKS thresholds);
- :func:`standard_coco`: COCO AP / AP50 / AP75 for boxes, masks and key-points;
- :func:`detector_metrics`: P2's view (pluckable precision / recall, box mAP, per illumination);
- :func:`picking_errors`: picking-point (px, mm) and orientation (deg) errors of matched berries.

Matching is :func:`lab.masks.mask_iou` + :func:`lab.masks.greedy_match`; depth and intrinsics of a
Dataset-1 image come from :func:`lab.datasets.read_dataset1_sample` (:func:`image_depth`).
"""

from __future__ import annotations

import contextlib
import copy
import io
import os
import re
from pathlib import Path

import numpy as np

from .. import picking
from ..masks import greedy_match, mask_iou, segmentation_to_mask, to_rle
from ..schema import CLASSES, KEYPOINT_NAMES, PLUCKABLE

__all__ = [
    "load_coco",
    "table3_metrics",
    "keypoint_ap",
    "standard_coco",
    "match_image",
    "illumination_of",
    "detector_metrics",
    "image_depth",
    "image_truth_points",
    "pick_err_distribution",
    "pick_tail_causes",
    "picking_errors",
    "picking_rule_of_params",
]

_LIGHTS = ("normal", "low", "high")
_LIGHT_RE = re.compile(r"_(normal|low|high)\.[A-Za-z]+$")


def load_coco(json_file: str | os.PathLike):
    """A pycocotools ``COCO`` of ``json_file``, quietly."""
    from pycocotools.coco import COCO

    with contextlib.redirect_stdout(io.StringIO()):
        return COCO(str(json_file))


def _cocoeval(coco_gt, dts: list, iou_type: str, *, iou_thrs=None, sigmas=None, img_ids=None):
    """Run pycocotools COCOeval; None when there is nothing to evaluate."""
    from pycocotools.cocoeval import COCOeval

    dts = copy.deepcopy(dts)
    if iou_type == "segm":
        for d in dts:
            d.pop("bbox", None)  # mask area, not box area (as Detectron-2 does)
            im = coco_gt.imgs[d["image_id"]]
            d["segmentation"] = to_rle(d["segmentation"], im["height"], im["width"])
    if iou_type == "keypoints":
        dts = [d for d in dts if "keypoints" in d]
    if img_ids is not None:
        ids = set(img_ids)
        dts = [d for d in dts if d["image_id"] in ids]
    if not dts:
        return None
    with contextlib.redirect_stdout(io.StringIO()):
        coco_dt = coco_gt.loadRes(dts)
        ev = COCOeval(coco_gt, coco_dt, iou_type)
        if iou_thrs is not None:
            ev.params.iouThrs = np.asarray(iou_thrs, dtype=float)
        if sigmas is not None:
            ev.params.kpt_oks_sigmas = np.asarray(sigmas, dtype=float)
        if img_ids is not None:
            ev.params.imgIds = sorted(img_ids)
        ev.evaluate()
        ev.accumulate()
        if iou_thrs is None:
            ev.summarize()
    return ev


def _ap_per_class(ev, n_thr: int, cat_ids: list) -> np.ndarray:
    """(n_cat, n_thr) AP in % from a COCOeval's precision array (area all, max dets); NaN where no gt."""
    out = np.full((len(cat_ids), n_thr), np.nan)
    if ev is None:
        return out
    prec = ev.eval["precision"]  # [T, R, K, A, M]
    for k, cid in enumerate(cat_ids):
        if cid not in ev.params.catIds:
            continue
        kk = ev.params.catIds.index(cid)
        for t in range(n_thr):
            p = prec[t, :, kk, 0, -1]
            out[k, t] = float(np.mean(p[p > -1])) * 100 if np.any(p > -1) else np.nan
    return out


def _cat_ids(coco_gt) -> list[int]:
    return [c["id"] for c in sorted(coco_gt.loadCats(coco_gt.getCatIds()), key=lambda c: c["id"])]


def table3_metrics(coco_gt, results: list, *, iou_thrs, kpt_sigmas_avg) -> dict:
    """P1's Table III for one model: AP (%) at IoU ``iou_thrs`` per class for the masks,
    and key-point AP at the same OKS thresholds averaged over OKS computed with every
    key-point's sigma set to each value of ``kpt_sigmas_avg`` (P1: 0.5, 0.3, 0.1).

    coco_gt : pycocotools COCO; results : COCO results (bbox, segmentation, keypoints, score).
    Returns {"segm": {class: {"AP50": .., "AP70": .., "AP90": ..}}, "keypoints": {...}};
    a class without ground truth gives NaN (None in JSON); no prediction gives 0.
    """
    cats = _cat_ids(coco_gt)
    n = len(iou_thrs)
    seg = _zero_if_gt(coco_gt, _ap_per_class(_cocoeval(coco_gt, results, "segm", iou_thrs=iou_thrs), n, cats))
    kps = []
    for s in kpt_sigmas_avg:
        ev = _cocoeval(coco_gt, results, "keypoints", iou_thrs=iou_thrs, sigmas=[s] * len(KEYPOINT_NAMES))
        kps.append(_zero_if_gt(coco_gt, _ap_per_class(ev, n, cats)))
    kp = np.mean(kps, axis=0)
    return {"segm": _per_class(coco_gt, seg, iou_thrs), "keypoints": _per_class(coco_gt, kp, iou_thrs)}


def _zero_if_gt(coco_gt, ap: np.ndarray) -> np.ndarray:
    """No predictions at all: AP 0 for the classes that do have ground truth."""
    for k, cid in enumerate(_cat_ids(coco_gt)):
        if coco_gt.getAnnIds(catIds=[cid]) and np.all(np.isnan(ap[k])):
            ap[k] = 0.0
    return ap


def _per_class(coco_gt, arr: np.ndarray, iou_thrs) -> dict:
    cats = _cat_ids(coco_gt)
    names = {c["id"]: c["name"] for c in coco_gt.loadCats(cats)}
    labels = [f"AP{int(round(t * 100))}" for t in iou_thrs]
    return {names[cid]: {lab: (None if np.isnan(v) else round(float(v), 3)) for lab, v in zip(labels, arr[k])}
            for k, cid in enumerate(cats)}


def keypoint_ap(coco_gt, results: list, *, iou_thrs, sigmas) -> dict:
    """Key-point AP (%) per class at OKS thresholds ``iou_thrs`` with one sigma per key-point
    (``sigmas``: COCO-style, the schema's :data:`~lab.schema.OKS_SIGMAS`), as {class: {"AP50": ..}}."""
    cats = _cat_ids(coco_gt)
    ev = _cocoeval(coco_gt, results, "keypoints", iou_thrs=iou_thrs, sigmas=list(sigmas))
    return _per_class(coco_gt, _zero_if_gt(coco_gt, _ap_per_class(ev, len(iou_thrs), cats)), iou_thrs)


def standard_coco(coco_gt, results: list, *, oks_sigmas) -> dict:
    """COCO AP / AP50 / AP75 (%) for bbox, segm and key-points (``oks_sigmas``: the schema's)."""
    out = {}
    for task in ("bbox", "segm", "keypoints"):
        ev = _cocoeval(coco_gt, results, task, sigmas=list(oks_sigmas) if task == "keypoints" else None)
        s = ev.stats if ev is not None else np.zeros(3)
        out[task] = {"AP": float(s[0]) * 100, "AP50": float(s[1]) * 100, "AP75": float(s[2]) * 100}
    return out


def match_image(coco_gt, results: list, img_id: int, *, min_iou: float, score_thresh: float = 0.0,
                cat_id: int | None = None):
    """Greedy (by score) mask-IoU matching in one image -> (pairs [(dt, gt)], unmatched dts, unmatched gts).

    Predictions below ``score_thresh`` and, with ``cat_id``, of another class (both sides) are left out.
    """
    img = coco_gt.imgs[img_id]
    gts = [a for a in coco_gt.imgToAnns.get(img_id, []) if cat_id is None or a["category_id"] == cat_id]
    dts = sorted((r for r in results if r["image_id"] == img_id and r["score"] >= score_thresh
                  and (cat_id is None or r["category_id"] == cat_id)), key=lambda r: -r["score"])
    ious = mask_iou([d["segmentation"] for d in dts], [g["segmentation"] for g in gts], img["height"], img["width"])
    pairs = greedy_match(ious, min_iou=min_iou)
    used_d, used_g = {i for i, _ in pairs}, {j for _, j in pairs}
    return ([(dts[i], gts[j]) for i, j in pairs], [d for i, d in enumerate(dts) if i not in used_d],
            [g for j, g in enumerate(gts) if j not in used_g])


def illumination_of(image: dict) -> str | None:
    """An image's illumination: its ``illumination`` field, else ``<id>_<light>.png``.

    >>> illumination_of({"file_name": "data/synthetic/dataset2/img/0007_low.png"})
    'low'
    """
    if image.get("illumination"):
        return str(image["illumination"])
    m = _LIGHT_RE.search(str(image.get("file_name", "")))
    return m.group(1) if m else None


def _pr(coco_gt, results, img_ids, *, score_thresh, cat_id, min_iou):
    tp = fp = fn = 0
    for i in img_ids:
        pairs, fps, fns = match_image(coco_gt, results, i, min_iou=min_iou, score_thresh=score_thresh, cat_id=cat_id)
        tp, fp, fn = tp + len(pairs), fp + len(fps), fn + len(fns)
    prec = tp / (tp + fp) if tp + fp else float("nan")
    rec = tp / (tp + fn) if tp + fn else float("nan")
    return {"precision": prec, "recall": rec, "tp": tp, "fp": fp, "fn": fn}


def detector_metrics(coco_gt, results: list, *, score_thresh: float, match_iou: float) -> dict:
    """P2's detector view: pluckable precision / recall at ``score_thresh`` (mask IoU >= ``match_iou``),
    box mAP@0.5 and mAP@0.5:0.95 (%, both classes), and the same per illumination
    (normal / low / high) where images carry one."""
    cid_pluck = _cat_ids(coco_gt)[PLUCKABLE]

    def one(img_ids):
        ev = _cocoeval(coco_gt, results, "bbox", img_ids=img_ids)
        m = {"map50": float(ev.stats[1]) * 100 if ev else 0.0, "map50_95": float(ev.stats[0]) * 100 if ev else 0.0}
        m["n_images"] = len(img_ids)
        pr = _pr(coco_gt, results, img_ids, score_thresh=score_thresh, cat_id=cid_pluck, min_iou=match_iou)
        m.update({f"pluckable_{k}": v for k, v in pr.items()})
        return m

    all_ids = sorted(coco_gt.getImgIds())
    out = {"score_thresh": score_thresh, "all": one(all_ids), "illumination": {}}
    groups: dict = {}
    for i in all_ids:
        light = illumination_of(coco_gt.imgs[i])
        if light:
            groups.setdefault(light, []).append(i)
    for light in [x for x in _LIGHTS if x in groups] + sorted(set(groups) - set(_LIGHTS)):
        out["illumination"][light] = one(groups[light])
    return out


def image_depth(image: dict, *, root: str | os.PathLike):
    """(depth (H, W) uint16 mm, :class:`~lab.camera.CameraModel`) of a Dataset-1 COCO image entry,
    read by :func:`lab.datasets.read_dataset1_sample`; None for an image of another layout or
    without ``_truth.json`` intrinsics.

    The sample is ``<stem>`` of its ``depth_file`` field (``<stem>_rdepth.npy``), else of the
    ``<stem>_rgb.png`` file name; paths relative to ``root``.
    """
    from ..datasets import read_dataset1_sample

    root = Path(root)
    if image.get("depth_file"):
        p, suffix = root / str(image["depth_file"]), "_rdepth.npy"
    else:
        p, suffix = root / str(image.get("file_name", "")), "_rgb.png"
    if not p.name.endswith(suffix):
        return None
    stem = p.name[: -len(suffix)]
    if not ((p.parent / f"{stem}_rdepth.npy").is_file() and (p.parent / f"{stem}_truth.json").is_file()):
        return None
    s = read_dataset1_sample(p.parent, stem, rgb=False)
    return s.depth, s.camera


def pick_err_distribution(errors_mm) -> dict:
    """The whole distribution of 3-D picking errors (mm; NaN: no 3-D point, left out):
    ``pick_err_mm_p50`` / ``_p90`` / ``_p95`` / ``_max`` and ``pick_err_mm_over_20_share``
    (the fraction > :data:`PICK_ERR_MM_LIMIT`); NaN for each without any finite error.

    >>> d = pick_err_distribution([1.0, 2.0, 3.0, 50.0, float("nan")])
    >>> d["pick_err_mm_p50"], d["pick_err_mm_max"], d["pick_err_mm_over_20_share"]
    (2.5, 50.0, 0.25)
    """
    v = np.asarray(errors_mm, dtype=float)
    v = v[np.isfinite(v)]
    out = {f"pick_err_mm_p{q}": float(np.percentile(v, q)) if v.size else float("nan") for q in (50, 90, 95)}
    out["pick_err_mm_max"] = float(v.max()) if v.size else float("nan")
    out["pick_err_mm_over_20_share"] = float(np.mean(v > PICK_ERR_MM_LIMIT)) if v.size else float("nan")
    return out


def _box_centre_err(box_dt, box_gt) -> float:
    """Distance (px) between the centres of two COCO ``[x, y, w, h]`` boxes.

    >>> _box_centre_err([0, 0, 4, 4], [3, 4, 4, 4])
    5.0
    """
    cd = np.array([box_dt[0] + box_dt[2] / 2, box_dt[1] + box_dt[3] / 2], dtype=float)
    cg = np.array([box_gt[0] + box_gt[2] / 2, box_gt[1] + box_gt[3] / 2], dtype=float)
    return float(np.linalg.norm(cd - cg))


def image_truth_points(image: dict, *, root: str | os.PathLike) -> dict | None:
    """{berry_id: (3,) picking point, camera frame, m} of a Dataset-1 COCO image entry: the
    annotated 3-D key-point ``keypoints_3d_m.picking_point`` of its ``truth_file`` (read by
    :func:`lab.datasets.read_dataset1_sample`); None without one."""
    from ..datasets import read_dataset1_sample

    if not image.get("truth_file"):
        return None
    p = Path(root) / str(image["truth_file"])
    if not p.is_file() or not p.name.endswith("_truth.json"):
        return None
    s = read_dataset1_sample(p.parent, p.name[: -len("_truth.json")], rgb=False)
    return {int(k): np.asarray(b["keypoints_3d_m"]["picking_point"], dtype=float)
            for k, b in s.truth.items() if "picking_point" in b.get("keypoints_3d_m", {})}


#: the keys of the picking rule every caller shares (:func:`picking_rule_of_params`)
_RULE_KEYS = ("score_thresh", "offset_ratio", "half_window", "margin_ratio", "quantiles", "axis_offset_ratio",
              "min_valid_px", "depth_range_m")


def picking_rule_of_params(path=None) -> dict:
    """The one picking rule of the evaluation, the robot and the model's inference, from ``path``
    (None: the project's params.yaml): ``detection.picking`` (``keypoint_visible_thresh`` ->
    ``score_thresh``, ``offset_ratio``, ``depth_half_window_px`` -> ``half_window``, ``depth_margin_ratio``,
    ``depth_quantiles``, ``depth_axis_offset_ratio``) and the robot's depth gates (``robot.min_valid_px``,
    ``robot.depth_range_m`` [lo, hi] m), ``top_fallback_thresh`` (``detection.picking.top_fallback_thresh``;
    None, the default while the key is absent: off). The keys of :func:`lab.picking.picking_geometry`
    (``score_thresh``, ``offset_ratio``, ``half_window``, ``top_fallback_thresh``) and of its ``depth_rule``
    (the rest)."""
    from ..config import load_params

    pk = load_params("detection", path=path)["picking"]
    rb = load_params("robot", path=path)
    lo, hi = (float(q) for q in pk["depth_quantiles"])
    return {"score_thresh": float(pk["keypoint_visible_thresh"]), "offset_ratio": float(pk["offset_ratio"]),
            "half_window": int(pk["depth_half_window_px"]), "margin_ratio": float(pk["depth_margin_ratio"]),
            "quantiles": (lo, hi), "axis_offset_ratio": float(pk["depth_axis_offset_ratio"]),
            "min_valid_px": int(rb["min_valid_px"]),
            "depth_range_m": None if rb["depth_range_m"] is None else [float(v) for v in rb["depth_range_m"]],
            # the key-point score gate with the berry's top as the fallback (issue 30; absent / null: off)
            "top_fallback_thresh": None if pk.get("top_fallback_thresh") is None else float(pk["top_fallback_thresh"]),
            # an unseen picking key-point: estimated from top + axis, or kept where the heat-map puts it
            "estimate_unseen": bool(pk.get("estimate_unseen", True))}


def _split_rule(rule: dict) -> tuple[dict, dict]:
    """A :func:`picking_rule_of_params` dict -> (picking_geometry's keywords, its ``depth_rule``)."""
    geo = {k: rule[k] for k in ("score_thresh", "offset_ratio", "half_window")}
    geo["top_fallback_thresh"] = rule.get("top_fallback_thresh")
    geo["estimate_unseen"] = bool(rule.get("estimate_unseen", True))
    return geo, {k: rule[k] for k in ("margin_ratio", "quantiles", "axis_offset_ratio", "min_valid_px", "depth_range_m")}


def _berry_point_3d(kp: np.ndarray, segmentation, bbox_xywh, *, depth, camera, rule: dict) -> dict:
    """The 3-D picking point of one instance (COCO key-points (5, 3), its segmentation and XYWH box) as
    the robot computes it: :func:`lab.picking.picking_geometry` with the rule's key-point score gate
    (an unseen picking point estimated from top + axis) and :func:`lab.picking.picking_point_3d` with the
    robot's depth gates, the mask (else the box) as the berry.
    Returns {"xyz" (m or None), "picking_px", "picking_estimated", "depth_source", "reason"}."""
    h, w = depth.shape[:2]
    mask = segmentation_to_mask(segmentation, h, w) if segmentation else None
    x, y, bw, bh = (float(v) for v in bbox_xywh)
    geo, depth_rule = _split_rule(rule)
    g = picking.picking_geometry(kp, mask=mask, box=[x, y, x + bw, y + bh], depth=depth, camera=camera,
                                 depth_rule=depth_rule, **geo)
    return {"xyz": g["picking_xyz"], "picking_px": g["picking_px"], "picking_estimated": g["picking_estimated"],
            "picking_source": g["picking_source"], "depth_source": g["depth_source"], "reason": g["depth_reason"]}


#: the tail of the 3-D picking error the summary counts (the robot's failure, issue 24)
PICK_ERR_MM_LIMIT = 20.0


def picking_errors(coco_gt, results: list, *, match_iou: float, half_window: int, margin_ratio: float,
                   quantiles, axis_offset_ratio: float, depth_lookup=None, truth_lookup=None,
                   gates: dict | None = None) -> dict:
    """Picking-point error (px; mm where ``depth_lookup(image) -> (depth, camera)`` gives depth),
    box-centre error (px, P2's detector output) and orientation error (deg, top->bottom axis) of predictions matched to the ground
    truth by mask IoU >= ``match_iou`` (any class), per gt class and per picking-point visibility
    (v = 2 visible, 1 occluded).

    3-D: the predicted point is the robot's (:func:`_berry_point_3d`: :func:`lab.picking.picking_point_3d`,
    its window depth only where it lies on the berry: ``half_window``, ``margin_ratio``, ``quantiles``,
    ``axis_offset_ratio``; the mask, else the box, as the berry; its ``depth_source`` in the row) under the
    robot's gates: ``gates`` {"score_thresh", "offset_ratio" (a picking key-point scoring at most score_thresh is
    estimated from top + axis, as the robot's detector does), "min_valid_px", "depth_range_m", optionally
    "top_fallback_thresh" (:func:`lab.picking.picking_geometry`)}; None: params.yaml's
    (:func:`picking_rule_of_params`: ``detection.picking``, ``robot.min_valid_px``, ``robot.depth_range_m``).
    A berry the rule gives no point (no depth of its own, too few valid pixels) is counted in the
    summary's ``rejected``, its ``reject_reason`` in the row, never given the background's depth.
    The annotated point is the truth's 3-D key-point where ``truth_lookup(image) -> {berry_id: xyz}``
    has it, else the annotated 2-D point through the same rule with the annotated mask.
    Rows also hold what the key-point tail comes from (:func:`pick_tail_causes`): ``pick_xyz``, ``pick_kp_score``
    (the predicted picking key-point's score), ``picking_estimated``, ``pick_rule_err_px`` (the rule's pixel),
    ``top_to_box_top_px`` (the predicted top key-point to the predicted box's top edge, px).
    Summary per group: ``n``, ``<err>_median`` / ``_mean``, for the px errors ``_rms``
    (sqrt of the mean squared Euclidean error: per-axis sd x sqrt 2 for isotropic Gaussian error),
    and for ``pick_err_mm`` the distribution: ``_p50`` / ``_p90`` / ``_p95`` / ``_max`` and
    ``pick_err_mm_over_20_share`` (fraction of berries with a 3-D error > 20 mm).
    Returns {"rows": [...per matched berry...], "summary": {...}}."""
    names = {c["id"]: c["name"] for c in coco_gt.loadCats(coco_gt.getCatIds())}
    g = picking_rule_of_params() if gates is None else gates
    rule = {"half_window": half_window, "margin_ratio": margin_ratio, "quantiles": quantiles,
            "axis_offset_ratio": axis_offset_ratio,
            **{k: g[k] for k in ("score_thresh", "offset_ratio", "min_valid_px", "depth_range_m")},
            "top_fallback_thresh": g.get("top_fallback_thresh"), "estimate_unseen": bool(g.get("estimate_unseen", True))}
    # the annotated key-points: seen where labelled (v 1, 2), whatever the score gates of the predictions
    rule_gt = {**rule, "score_thresh": 0.0, "top_fallback_thresh": None, "estimate_unseen": True}
    rows = []
    for img_id in sorted(coco_gt.getImgIds()):
        pairs, _, _ = match_image(coco_gt, results, img_id, min_iou=match_iou)
        dk = depth_lookup(coco_gt.imgs[img_id]) if depth_lookup and pairs else None
        truth = truth_lookup(coco_gt.imgs[img_id]) if truth_lookup and pairs and dk is not None else None
        for d, g in pairs:
            gk = np.asarray(g["keypoints"], dtype=float).reshape(-1, 3)
            pk = np.asarray(d["keypoints"], dtype=float).reshape(-1, 3)
            if gk[0, 2] <= 0:
                continue
            row = {"image_id": img_id, "class": names[g["category_id"]],
                   "visibility": "visible" if gk[0, 2] >= 2 else "occluded",
                   "pick_err_px": float(np.linalg.norm(pk[0, :2] - gk[0, :2])),
                   "box_centre_err_px": _box_centre_err(d["bbox"], g["bbox"]),
                   "orient_err_deg": picking.angle_between_deg(pk[2, :2] - pk[1, :2], gk[2, :2] - gk[1, :2])
                   if gk[1, 2] > 0 and gk[2, 2] > 0 else float("nan"),
                   "pick_err_mm": float("nan"), "depth_source": None, "reject_reason": None, "pick_xyz": None,
                   "pick_kp_score": float(pk[0, 2]), "picking_estimated": not pk[0, 2] > rule["score_thresh"],
                   "pick_rule_err_px": float("nan"), "picking_source": None,
                   "top_to_box_top_px": float(abs(pk[1, 1] - float(d["bbox"][1]))) if pk[1, 2] > rule["score_thresh"]
                   else float("nan")}
            if dk is not None:
                depth, camera = dk
                pred = _berry_point_3d(pk, d.get("segmentation"), d["bbox"], depth=depth, camera=camera, rule=rule)
                if truth is not None and g.get("berry_id") in truth:
                    true_xyz = truth[g["berry_id"]]
                else:
                    true_xyz = _berry_point_3d(gk, g.get("segmentation"), g["bbox"], depth=depth, camera=camera,
                                               rule=rule_gt)["xyz"]
                row["depth_source"], row["reject_reason"], row["pick_xyz"] = pred["depth_source"], pred["reason"], pred["xyz"]
                row["picking_estimated"], row["picking_source"] = bool(pred["picking_estimated"]), pred["picking_source"]
                row["pick_rule_err_px"] = float(np.linalg.norm(np.asarray(pred["picking_px"]) - gk[0, :2]))
                if pred["xyz"] is not None and true_xyz is not None:
                    row["pick_err_mm"] = float(np.linalg.norm(np.asarray(pred["xyz"]) - np.asarray(true_xyz)) * 1000)
            rows.append(row)

    def stats(sel):
        out = {"n": len(sel)}
        for key in ("pick_err_px", "box_centre_err_px", "pick_err_mm", "orient_err_deg"):
            v = np.array([r[key] for r in sel], dtype=float)
            v = v[np.isfinite(v)]
            out[f"{key}_median"] = float(np.median(v)) if v.size else float("nan")
            out[f"{key}_mean"] = float(np.mean(v)) if v.size else float("nan")
            if key.endswith("_px"):
                out[f"{key}_rms"] = float(np.sqrt(np.mean(v ** 2))) if v.size else float("nan")
        out.update(pick_err_distribution([r["pick_err_mm"] for r in sel]))
        out["rejected"] = sum(r["reject_reason"] is not None for r in sel)
        return out

    summary = {"all": stats(rows)}
    for c in CLASSES:
        summary[c] = stats([r for r in rows if r["class"] == c])
    for vis in ("visible", "occluded"):
        summary[vis] = stats([r for r in rows if r["visibility"] == vis])
    return {"rows": rows, "summary": summary}


#: the causes :func:`pick_tail_causes` assigns a tail berry to, in the order they are tried
TAIL_CAUSES = ("no_keypoint", "occluded", "low_score", "top_off_box", "berry_depth", "other")


def pick_tail_causes(rows: list, *, score_thresh: float, top_gap_px: float, limit_mm: float = PICK_ERR_MM_LIMIT) -> dict:
    """Where the 3-D picking error's tail comes from: each :func:`picking_errors` row with ``pick_err_mm`` >
    ``limit_mm`` is given the first cause of :data:`TAIL_CAUSES` that holds -- ``no_keypoint`` (its pixel was
    estimated or the berry's top: ``picking_estimated``), ``occluded`` (the annotated point's visibility 1),
    ``low_score`` (``pick_kp_score`` < ``score_thresh``), ``top_off_box`` (``top_to_box_top_px`` >
    ``top_gap_px``: the top key-point off the box's top edge), ``berry_depth`` (the depth is the berry's, not
    the window's), else ``other``. Returns {"n": berries with a 3-D error, "n_tail", "count": {cause: n},
    "share": {cause: share of the tail}} (shares sum to 1; NaN without a tail).

    >>> rows = [{"pick_err_mm": 30.0, "picking_estimated": False, "visibility": "visible", "pick_kp_score": 0.1,
    ...          "top_to_box_top_px": 2.0, "depth_source": "picking_point"},
    ...         {"pick_err_mm": 25.0, "picking_estimated": False, "visibility": "occluded", "pick_kp_score": 0.9,
    ...          "top_to_box_top_px": 2.0, "depth_source": "picking_point"},
    ...         {"pick_err_mm": 3.0, "picking_estimated": False, "visibility": "visible", "pick_kp_score": 0.9,
    ...          "top_to_box_top_px": 2.0, "depth_source": "picking_point"}]
    >>> t = pick_tail_causes(rows, score_thresh=0.5, top_gap_px=10.0)
    >>> t["n"], t["n_tail"], t["share"]["low_score"], t["share"]["occluded"], t["share"]["other"]
    (3, 2, 0.5, 0.5, 0.0)
    """
    def cause(r) -> str:
        gap = r.get("top_to_box_top_px", float("nan"))
        tests = {"no_keypoint": bool(r.get("picking_estimated")), "occluded": r.get("visibility") == "occluded",
                 "low_score": float(r.get("pick_kp_score", float("nan"))) < score_thresh,
                 "top_off_box": gap is not None and np.isfinite(gap) and gap > top_gap_px,
                 "berry_depth": r.get("depth_source") not in ("picking_point", "estimated")}
        return next((c for c in TAIL_CAUSES[:-1] if tests[c]), "other")

    with_err = [r for r in rows if np.isfinite(float(r.get("pick_err_mm", float("nan"))))]
    tail = [r for r in with_err if float(r["pick_err_mm"]) > limit_mm]
    count = {c: 0 for c in TAIL_CAUSES}
    for r in tail:
        count[cause(r)] += 1
    share = {c: (count[c] / len(tail) if tail else float("nan")) for c in TAIL_CAUSES}
    return {"n": len(with_err), "n_tail": len(tail), "count": count, "share": share}

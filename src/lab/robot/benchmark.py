"""The frame -> robot benchmark: ``lab serve``'s loop timed with a trained model.

It sits above both :mod:`lab.detection` (the model, the eval split's frames) and :mod:`lab.robot`
(the loop it times), so neither imports the other through it: the detection stages that train
models do not depend on the robot package; the summary stage does.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from .detectors import ModelDetector
from .loop import frame_targets
from .poses import camera_pose

__all__ = ["SERVE_PARTS", "serve_benchmark", "serve_table", "eval_frames", "serve_summary", "served_errors", "dry_run_errors",
           "pick_log_benchmark"]


#: the parts of a served frame (:func:`serve_benchmark`): the network, then what lies outside it
SERVE_PARTS = ("backbone", "heads", "resize, normalize, mask paste", "picking geometry", "robot: depth, base frame, envelope")


def _serve_paths(model_dir) -> tuple[dict, str]:
    """{path: (exported, windowed)} timed by :func:`serve_benchmark`, and the one ``exported="auto"`` serves."""
    from ..detection.export import export_choice, export_staleness, exported_backbone_path, openvino_available

    paths = {"pytorch": ("never", True), "pytorch, full-frame masks": ("never", False)}
    if exported_backbone_path(model_dir).is_file() and openvino_available() and export_staleness(model_dir) is None:
        paths["exported"] = ("always", True)
    return paths, "exported" if export_choice(model_dir)[0] is not None else "pytorch"


def serve_benchmark(model_dir, frames: list, *, robot_cfg, warmup: int = 1, progress: bool = False) -> dict:
    """Frame -> robot targets with a trained model, as ``python -m lab serve`` runs it
    (:func:`lab.robot.frame_targets` with :class:`lab.robot.detectors.ModelDetector`), on every path side by
    side, frame by frame interleaved: ``pytorch`` (the PyTorch model, picking geometry on each berry's window),
    ``exported`` (the OpenVINO backbone, where the folder has a current export) and ``pytorch, full-frame
    masks`` (the geometry on full-frame masks: the loop before issue 29, for the ratio).

    frames : [(rgb, depth uint16 mm, CameraModel)] (in memory: reading is not timed); robot_cfg : the typed
    ``robot`` section. Per path: ``total_ms`` and ``forward_ms`` (medians per frame; forward = the network:
    backbone + proposals + ROI heads, by module hooks), ``outside_forward_fraction`` (1 - sum forward /
    sum total), ``parts`` {:data:`SERVE_PARTS`: mean ms per frame, adding up to ``mean_total_ms``},
    ``n_targets``. Returns {"paths": {...}, "chosen" (what ``exported="auto"`` serves), "n_frames", and the
    chosen path's ``total_ms``, ``forward_ms``, ``outside_forward_fraction``, ``n_targets``, ``exported``}.
    """
    from .loop import picking_params

    if not frames:
        raise ValueError("serve_benchmark: no frames")
    paths, chosen = _serve_paths(model_dir)
    dets = {k: ModelDetector(model_dir, camera=frames[0][2], exported=e, windowed=w) for k, (e, w) in paths.items()}
    T = camera_pose(robot_cfg.extrinsics_spec())
    picking = picking_params()    # once, as lab serve's build_loop reads it (not a params.yaml parse per frame)
    acc = {k: {"total": [], "forward": [], **{p: 0.0 for p in SERVE_PARTS}, "n_targets": 0} for k in dets}
    handles = []
    for k, det in dets.items():
        m = det.predictor.model
        for name, mods in (("backbone", [m.backbone]), ("heads", [m.proposal_generator, m.roi_heads])):
            for mod in mods:
                st: list = []
                handles.append(mod.register_forward_pre_hook(lambda *_, st=st: st.append(time.perf_counter())))
                handles.append(mod.register_forward_hook(
                    lambda *_, st=st, k=k, name=name: det_times[k].__setitem__(name, det_times[k][name] + time.perf_counter() - st.pop())))
    det_times = {k: {"backbone": 0.0, "heads": 0.0} for k in dets}
    n = 0
    try:
        for i, (rgb, depth, cam) in enumerate([frames[0]] * warmup + list(frames)):
            for k, det in dets.items():
                det.camera = cam
                det.times.clear()
                det_times[k].update(backbone=0.0, heads=0.0)
                t = time.perf_counter()
                cands = frame_targets(rgb, depth, cam, detector=det, T_base_cam=T, cfg=robot_cfg, stem=f"frame{i}",
                                      picking=picking)
                dt = time.perf_counter() - t
                if i < warmup:
                    continue
                a, net = acc[k], det_times[k]
                fwd = net["backbone"] + net["heads"]
                a["total"].append(dt)
                a["forward"].append(fwd)
                a["backbone"] += net["backbone"]
                a["heads"] += net["heads"]
                a["resize, normalize, mask paste"] += det.times.get("predictor", 0.0) - fwd
                a["picking geometry"] += det.times.get("picking_geometry", 0.0)
                a["robot: depth, base frame, envelope"] += dt - det.times.get("predictor", 0.0) - det.times.get("picking_geometry", 0.0)
                a["n_targets"] += sum(c.skip is None for c in cands)
            n += i >= warmup
    finally:
        for h in handles:
            h.remove()
    out_paths = {}
    for k, a in acc.items():
        out_paths[k] = {"total_ms": float(np.median(a["total"])) * 1000, "forward_ms": float(np.median(a["forward"])) * 1000,
                        "mean_total_ms": float(np.mean(a["total"])) * 1000,
                        "outside_forward_fraction": float(1 - sum(a["forward"]) / sum(a["total"])),
                        "parts": {p: a[p] / n * 1000 for p in SERVE_PARTS}, "n_targets": int(a["n_targets"]),
                        "exported": bool(dets[k].predictor.exported)}
    c = out_paths[chosen]
    return {"paths": out_paths, "chosen": chosen, "n_frames": n,
            **{k: c[k] for k in ("total_ms", "forward_ms", "outside_forward_fraction", "n_targets", "exported")}}


def serve_table(result: dict) -> str:
    """The split of a served frame per path of :func:`serve_benchmark`, as text: ms per part and each path's
    total relative to the chosen one's (measured side by side)."""
    paths, chosen = result["paths"], result["chosen"]
    ref = paths[chosen]["mean_total_ms"]
    rows = [f"{'part (mean ms / frame)':38s}" + "".join(f"{k:>28s}" for k in paths)]
    for p in SERVE_PARTS:
        rows.append(f"{p:38s}" + "".join(f"{v['parts'][p]:28.1f}" for v in paths.values()))
    rows.append(f"{'total':38s}" + "".join(f"{v['mean_total_ms']:28.1f}" for v in paths.values()))
    rows.append(f"{'network share':38s}" + "".join(f"{1 - v['outside_forward_fraction']:28.1%}" for v in paths.values()))
    rows.append(f"{'total / chosen (' + chosen + ')':38s}" + "".join(f"{v['mean_total_ms'] / ref:28.2f}" for v in paths.values()))
    return "\n".join(rows)


def pick_log_benchmark(folder: str | os.PathLike, *, n: int = 200) -> dict:
    """What ``robot.log_fsync`` costs: ``n`` report-sized records appended to a fresh pick log
    in ``folder`` (the disk the log lives on) under each policy (:class:`lab.robot.PickLog`).

    Returns {"n", "every_us", "clean_us"}: median microseconds per record (``every``: one
    write + fsync; ``clean``: one write, fsync only on close).
    """
    from .picklog import FSYNC_POLICIES, PickLog

    if n < 1:
        raise ValueError("pick_log_benchmark: n must be >= 1")
    out: dict = {"n": int(n)}
    for policy in FSYNC_POLICIES:
        path = Path(folder) / f"pick_log_benchmark_{policy}.jsonl"
        path.unlink(missing_ok=True)
        times = []
        with PickLog(path, frames="benchmark", model="none", fsync=policy) as log:
            for i in range(n):
                t = time.perf_counter()
                log.append({"e": "report", "id": i + 1, "status": "picked"})
                times.append(time.perf_counter() - t)
        path.unlink()
        out[f"{policy}_us"] = float(np.median(times)) * 1e6
    return out


def eval_frames(coco_file, *, image_root, n: int) -> list:
    """The first ``n`` images of a COCO split that have aligned depth, as (rgb, depth, CameraModel)."""
    from ..detection import image_depth, load_coco, read_rgb

    coco = load_coco(coco_file)
    frames = []
    for im in sorted(coco.imgs.values(), key=lambda im: im["id"]):
        if len(frames) >= n:
            break
        dk = image_depth(im, root=image_root)
        if dk is not None:
            frames.append((read_rgb(Path(image_root) / im["file_name"]), dk[0], dk[1]))
    return frames


def serve_summary(det_cfg, robot_cfg, *, image_root: str | os.PathLike | None = None) -> dict:
    """:func:`serve_benchmark` of the robot's model (``robot.model``, a model folder of the detection
    stage) on the first ``detection.bench_images`` eval-split frames of its data set that have depth,
    with the exported backbone (as served) and with the PyTorch one, same frames, same run."""
    from ..config import project_root
    from ..detection import read_strawberry_config

    model_dir = Path(robot_cfg.model)
    if not model_dir.is_dir():
        raise FileNotFoundError(f"robot.model {model_dir}: not a trained model folder (the detection stage writes it)")
    image_root = Path(image_root) if image_root else project_root()
    st = read_strawberry_config(model_dir)
    frames = eval_frames(Path(det_cfg.coco_root) / st.DATASET / f"{det_cfg.eval_split}.json", image_root=image_root,
                         n=max(int(det_cfg.bench_images), 1))
    served = serve_benchmark(model_dir, frames, robot_cfg=robot_cfg)
    pytorch = served["paths"]["pytorch"]
    return {"model": model_dir.name, "backbone": st.BACKBONE, "dataset": st.DATASET, **served,
            "pytorch": {k: pytorch[k] for k in ("total_ms", "forward_ms", "outside_forward_fraction")}}


def served_errors(candidates: list, berry_ids: list, truth: dict, *, T_base_cam) -> list[dict]:
    """Distance (mm) of each served target (``skip`` None) of one frame to its berry's annotated
    3-D picking point.

    candidates : :func:`lab.robot.frame_targets` output; berry_ids : the berry of each detector
    instance, same order (None: unknown); truth : {berry_id: (3,) camera frame, m};
    T_base_cam : the camera pose the targets were served in. Targets without an annotated
    berry are left out. Returns [{"source", "berry_id", "depth_source", "err_mm"}].
    """
    out = []
    for c, bid in zip(candidates, berry_ids):
        if c.skip is not None or bid is None or bid not in truth:
            continue
        true_base = T_base_cam.apply(np.asarray(truth[bid], dtype=float)[None])[0]
        out.append({"source": c.source, "berry_id": bid, "depth_source": c.depth_source,
                    "err_mm": float(np.linalg.norm(np.asarray(c.position) - true_base) * 1000)})
    return out


def berry_ids_of(instances: list, annotations: list, *, min_iou: float) -> list:
    """The annotated berry of each detector instance: its own ``extra["berry_id"]`` (the
    annotations detector), else the annotation whose box overlaps the instance's ``extra["box"]``
    most (box IoU >= ``min_iou``, each annotation used once, greedy by IoU); None where none.

    instances : :class:`~lab.robot.detectors.Instance` list; annotations : Detectron-2 dicts
    (``bbox`` with ``bbox_mode`` 0 XYXY or 1 XYWH, ``berry_id``).

    >>> from lab.robot.detectors import Instance
    >>> anns = [{"bbox": [0, 0, 10, 10], "bbox_mode": 0, "berry_id": 4}, {"bbox": [20, 0, 10, 10], "bbox_mode": 1, "berry_id": 5}]
    >>> berry_ids_of([Instance((5, 5), extra={"box": [21, 0, 30, 10]}), Instance((1, 1), extra={"box": [50, 50, 60, 60]}),
    ...               Instance((2, 2), extra={"berry_id": 9})], anns, min_iou=0.5)
    [5, None, 9]
    """
    def xyxy(a):
        x0, y0, u, v = (float(t) for t in a["bbox"])
        return (x0, y0, u, v) if int(a.get("bbox_mode", 0)) == 0 else (x0, y0, x0 + u, y0 + v)

    def iou(p, q):
        w = max(0.0, min(p[2], q[2]) - max(p[0], q[0]))
        h = max(0.0, min(p[3], q[3]) - max(p[1], q[1]))
        union = (p[2] - p[0]) * (p[3] - p[1]) + (q[2] - q[0]) * (q[3] - q[1]) - w * h
        return w * h / union if union > 0 else 0.0

    out = [i.extra.get("berry_id") for i in instances]
    boxes = [xyxy(a) for a in annotations]
    pairs = sorted(((iou(tuple(i.extra["box"]), b), k, j) for k, i in enumerate(instances)
                    if out[k] is None and i.extra.get("box") is not None for j, b in enumerate(boxes)), reverse=True)
    used: set = set()
    for v, k, j in pairs:
        if v >= min_iou and out[k] is None and j not in used and "berry_id" in annotations[j]:
            out[k] = annotations[j]["berry_id"]
            used.add(j)
    return out


def dry_run_errors(coco_file, *, image_root, robot_cfg, picking=None, detector=None, min_iou: float = 0.5) -> dict:
    """The robot's dry run (:func:`lab.robot.frame_targets`, the annotations detector unless
    ``detector``) on the Dataset-1 frames of a COCO split, each served target's distance to its
    berry's annotated 3-D picking point (``<stem>_truth.json``; :func:`served_errors`; a model's
    instances are matched to berries by :func:`berry_ids_of`, box IoU >= ``min_iou``).

    Returns {"n_frames", "n_targets", "rows", and the distribution of
    :func:`lab.detection.evaluate.pick_err_distribution` (``pick_err_mm_p50`` ... ``_max``,
    ``pick_err_mm_over_20_share``)}.
    """
    from ..datasets import read_dataset1_sample
    from ..detection.evaluate import load_coco, pick_err_distribution
    from .detectors import AnnotationDetector

    detector = detector or AnnotationDetector()
    T = camera_pose(robot_cfg.extrinsics_spec())
    coco = load_coco(coco_file)
    rows, n_frames = [], 0
    for im in sorted(coco.imgs.values(), key=lambda im: im["id"]):
        if not im.get("truth_file"):
            continue
        p = Path(image_root) / str(im["truth_file"])
        s = read_dataset1_sample(p.parent, p.name[: -len("_truth.json")], rgb=True)
        truth = {int(k): b["keypoints_3d_m"]["picking_point"] for k, b in s.truth.items() if "keypoints_3d_m" in b}
        seen: list = []

        def det(frame, _seen=seen):
            found = detector(frame)
            _seen.extend(berry_ids_of(found, frame.annotations or [], min_iou=min_iou))
            return found

        det.operating_threshold = getattr(detector, "operating_threshold", None)  # robot.min_score: null
        det.model_dir = getattr(detector, "model_dir", None)

        cands = frame_targets(s.rgb, s.depth, s.camera, detector=det, T_base_cam=T, cfg=robot_cfg, stem=s.stem,
                              picking=picking, annotations=s.annotations)
        rows += served_errors(cands, seen, truth, T_base_cam=T)
        n_frames += 1
    return {"n_frames": n_frames, "n_targets": len(rows), "rows": rows,
            **pick_err_distribution([r["err_mm"] for r in rows])}

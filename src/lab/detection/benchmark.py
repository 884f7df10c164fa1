"""Training-step benchmarks: step time of several configs side by side, and a per-component table.

- :func:`build_trainers` -- one ``StrawberryTrainer`` per Detectron-2 config on the same data;
- :func:`step_times` -- their steps interleaved (A, B, A, B, ...), so that other load on the
  machine hits every config alike; the ratio of medians is the speed-up;
- :func:`component_times` -- forward time of trunk, FPN, RPN, ROI pooling, box / mask / key-point
  heads (each head's loss included: Detectron-2 computes it inside the head), the loss sum,
  backward, optimizer step and data loading, per step.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .train import setup_torch, trainer_class

__all__ = ["build_trainers", "close_trainers", "step_times", "component_times", "speedup", "training_benchmark", "component_table", "serve_benchmark"]


def build_trainers(cfgs: dict, *, registrations: list | None = None, coco_root: str | None = None) -> dict:
    """{name: StrawberryTrainer} of the frozen Detectron-2 ``cfgs`` ({name: cfg}); the data sets
    are registered as :func:`lab.detection.train.train` does."""
    from ..datasets import register_coco_split, register_datasets
    from .heads import register_heads

    register_heads()
    if coco_root:
        register_datasets(coco_root)
    for name, js, root in registrations or []:
        register_coco_split(name, js, root)
    out = {}
    for name, cfg in cfgs.items():
        Path(cfg.OUTPUT_DIR).mkdir(parents=True, exist_ok=True)
        setup_torch(cfg)
        out[name] = trainer_class()(cfg)
    return out


def close_trainers(trainers: dict) -> None:
    """Close the writers (``metrics.json``) that Detectron-2's hooks of each trainer hold open."""
    for tr in trainers.values():
        for h in getattr(tr, "_hooks", []):
            for w in getattr(h, "_writers", []):
                w.close()


def step_times(trainers: dict, *, n_steps: int, warmup: int = 2, progress: bool = True,
               clock: str = "wall") -> dict[str, list[float]]:
    """Seconds of each of ``n_steps`` training steps (after ``warmup``) per trainer, interleaved.

    clock : ``wall`` (``time.perf_counter``) or ``cpu`` (this process's CPU time, all threads:
    steadier than wall time when other work shares the machine)."""
    timer = {"wall": time.perf_counter, "cpu": time.process_time}[clock]
    from detectron2.utils.events import EventStorage
    from tqdm.auto import tqdm

    times: dict[str, list[float]] = {k: [] for k in trainers}
    with EventStorage(0):
        for i in tqdm(range(warmup + n_steps), desc="training steps", disable=not progress):
            for name, tr in trainers.items():
                t = timer()
                tr._trainer.run_step()
                if i >= warmup:
                    times[name].append(timer() - t)
    return times


def speedup(times: dict[str, list[float]], *, baseline: str) -> dict[str, float]:
    """Median step time of ``baseline`` / median step time of each config.

    >>> speedup({"old": [2.0, 2.2, 1.8], "new": [0.5, 0.7, 0.6]}, baseline="old")
    {'old': 1.0, 'new': 3.3333333333333335}
    """
    ref = float(np.median(times[baseline]))
    return {k: ref / float(np.median(v)) for k, v in times.items()}


def _components(model) -> dict:
    """{component: module} of a Detectron-2 GeneralizedRCNN (FPN or C4)."""
    m = getattr(model, "module", model)
    parts = {}
    bb = m.backbone
    parts["trunk"] = getattr(bb, "bottom_up", bb)
    if hasattr(bb, "bottom_up"):
        parts["backbone (trunk + FPN)"] = bb
    parts["RPN"] = m.proposal_generator
    rh = m.roi_heads
    for name in ("box_pooler", "mask_pooler", "keypoint_pooler", "pooler"):
        if getattr(rh, name, None) is not None:
            parts[f"ROI pooling ({name})"] = getattr(rh, name)
    for name in ("box_head", "box_predictor", "mask_head", "keypoint_head", "res5"):
        if getattr(rh, name, None) is not None:
            parts[name] = getattr(rh, name)
    parts["whole model (forward + losses)"] = m
    return parts


@contextmanager
def _timed(modules: dict, acc: dict):
    handles, starts = [], {}
    for name, mod in modules.items():
        def pre(_m, _i, name=name):
            starts.setdefault(name, []).append(time.perf_counter())

        def post(_m, _i, _o, name=name):
            acc[name] = acc.get(name, 0.0) + time.perf_counter() - starts[name].pop()

        handles += [mod.register_forward_pre_hook(pre), mod.register_forward_hook(post)]
    try:
        yield
    finally:
        for h in handles:
            h.remove()


def component_times(trainer, *, n_steps: int, warmup: int = 1, progress: bool = True) -> dict[str, float]:
    """Seconds per step of each component of one trainer's step (forward times by module hooks;
    ``FPN`` = backbone - trunk; ``backward``, ``optimizer step``, ``data loading`` and ``step``
    (the whole) timed around the calls). Runs the trainer's own step logic (its precision)."""
    import torch
    from detectron2.utils.events import EventStorage
    from tqdm.auto import tqdm

    st = trainer._trainer
    bf16 = trainer.cfg.STRAWBERRY.PRECISION == "bf16"
    acc: dict[str, float] = {}
    parts = _components(st.model)
    with EventStorage(0):
        for i in tqdm(range(warmup + n_steps), desc="profiled steps", disable=not progress):
            step: dict[str, float] = {}
            t0 = time.perf_counter()
            data = next(st._data_loader_iter)
            t1 = time.perf_counter()
            with _timed(parts, step), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                loss_dict = st.model(data)
            losses = sum(v.float() for v in loss_dict.values())
            st.optimizer.zero_grad()
            t2 = time.perf_counter()
            losses.backward()
            t3 = time.perf_counter()
            st.optimizer.step()
            t4 = time.perf_counter()
            step.update({"data loading": t1 - t0, "backward": t3 - t2, "optimizer step": t4 - t3, "step": t4 - t0})
            if i >= warmup:
                for k, v in step.items():
                    acc[k] = acc.get(k, 0.0) + v
    out = {k: v / n_steps for k, v in acc.items()}
    if "backbone (trunk + FPN)" in out:
        out["FPN"] = out.pop("backbone (trunk + FPN)") - out["trunk"]
    return out


def _variant(cfg, *, precision: str | None = None, channels_last: bool | None = None, opts: dict | None = None,
             output_dir: str):
    c = cfg.clone()
    c.defrost()
    if opts:
        c.merge_from_list([x for k, v in opts.items() for x in (k, tuple(v) if isinstance(v, list) else v)])
    if precision is not None:
        c.STRAWBERRY.PRECISION = precision
    if channels_last is not None:
        c.STRAWBERRY.CHANNELS_LAST = channels_last
    c.OUTPUT_DIR = output_dir
    c.TEST.EVAL_PERIOD = 0
    c.freeze()
    return c


def training_benchmark(d2cfg, *, baseline_opts: dict, n_steps: int, warmup: int, registrations: list | None = None,
                       coco_root: str | None = None, progress: bool = True) -> dict:
    """The training step of one model three ways, side by side in one run (:func:`step_times`):

    - ``baseline``: the settings the ``cpu`` profile had before it was profiled (``baseline_opts``
      merged over ``d2cfg``), fp32, NCHW;
    - ``fp32``: this profile with bf16 and channels_last switched off;
    - ``this profile``: ``d2cfg`` as trained (its precision and layout).

    Returns {"step_s": {name: median s}, "speedup_vs_fp32": baseline / this profile,
    "speedup_bf16": fp32 / this profile, "precision", "channels_last", "components":
    {"fp32": {...}, "this profile": {...}} (:func:`component_times`)}.
    """
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        cfgs = {
            "baseline": _variant(d2cfg, precision="fp32", channels_last=False, opts=baseline_opts, output_dir=f"{tmp}/a"),
            "fp32": _variant(d2cfg, precision="fp32", channels_last=False, output_dir=f"{tmp}/b"),
            "this profile": _variant(d2cfg, output_dir=f"{tmp}/c"),
        }
        trainers = build_trainers(cfgs, registrations=registrations, coco_root=coco_root)
        try:
            times = step_times(trainers, n_steps=n_steps, warmup=warmup, progress=progress)
            comps = {k: component_times(trainers[k], n_steps=max(n_steps - 1, 1), warmup=0, progress=progress)
                     for k in ("fp32", "this profile")}
        finally:
            close_trainers(trainers)
    sp = speedup(times, baseline="baseline")
    return {"step_s": {k: float(np.median(v)) for k, v in times.items()},
            "speedup_vs_fp32": sp["this profile"], "speedup_bf16": sp["this profile"] / sp["fp32"],
            "precision": d2cfg.STRAWBERRY.PRECISION, "channels_last": bool(d2cfg.STRAWBERRY.CHANNELS_LAST),
            "n_steps": n_steps, "components": comps}


def component_table(metrics: list[dict]):
    """Seconds per training step of each component (fp32 vs this profile, and the ratio) per model,
    from the models' ``benchmark.components`` (:func:`training_benchmark`).

    >>> m = {"dataset": "d", "backbone": "b", "benchmark": {"components": {"fp32": {"trunk": 0.4},
    ...      "this profile": {"trunk": 0.2}}}}
    >>> component_table([m]).reset_index().values.tolist()
    [['d', 'b', 'trunk', 0.4, 0.2, 2.0]]
    """
    import pandas as pd

    rows = []
    for x in metrics:
        comps = x.get("benchmark", {}).get("components") or {}
        a, b = comps.get("fp32", {}), comps.get("this profile", {})
        for k in a:
            rows.append({"dataset": x["dataset"], "backbone": x["backbone"], "component": k, "fp32 s": a[k],
                         "this profile s": b.get(k), "speed-up": a[k] / b[k] if b.get(k) else None})
    return pd.DataFrame(rows).set_index(["dataset", "backbone", "component"]) if rows else pd.DataFrame()


def serve_benchmark(model_dir, frames: list, *, robot_cfg, warmup: int = 1) -> dict:
    """Frame -> robot targets with a trained model, as ``python -m lab serve`` runs it
    (:func:`lab.robot.frame_targets` with :class:`lab.robot.detectors.ModelDetector`), per frame:
    the whole (detector + picking geometry + depth + base frame + envelope) and the model's
    forward pass alone (a hook on the Detectron-2 model).

    frames : [(rgb, depth uint16 mm, CameraModel)]; robot_cfg : the typed ``robot`` section.
    Returns {"n_frames", "total_ms", "forward_ms" (medians), "outside_forward_fraction"
    (1 - sum forward / sum total), "n_targets"}.
    """
    from ..robot import camera_pose, frame_targets
    from ..robot.detectors import ModelDetector

    if not frames:
        raise ValueError("serve_benchmark: no frames")
    det = ModelDetector(model_dir, camera=frames[0][2])
    model = det.predictor.model
    fwd: list[float] = []
    start: list[float] = []
    h1 = model.register_forward_pre_hook(lambda *_: start.append(time.perf_counter()))
    h2 = model.register_forward_hook(lambda *_: fwd.append(time.perf_counter() - start.pop()))
    T = camera_pose(robot_cfg.extrinsics)
    total, forward, n_targets = [], [], 0
    try:
        for i, (rgb, depth, cam) in enumerate([frames[0]] * warmup + list(frames)):
            det.camera = cam
            fwd.clear()
            t = time.perf_counter()
            cands = frame_targets(rgb, depth, cam, detector=det, T_base_cam=T, cfg=robot_cfg, stem=f"frame{i}")
            dt = time.perf_counter() - t
            if i >= warmup:
                total.append(dt)
                forward.append(sum(fwd))
                n_targets += sum(c.skip is None for c in cands)
    finally:
        h1.remove()
        h2.remove()
    return {"n_frames": len(total), "total_ms": float(np.median(total)) * 1000,
            "forward_ms": float(np.median(forward)) * 1000,
            "outside_forward_fraction": float(1 - sum(forward) / sum(total)), "n_targets": int(n_targets)}

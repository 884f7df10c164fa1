"""Training-step and inference benchmarks: step time of every compute path side by side, a
per-component table, and the PyTorch vs exported forward pass. (The frame -> robot benchmark sits
above both detection and robot: :func:`lab.robot.benchmark.serve_benchmark`.)

- :func:`build_trainers` -- one ``StrawberryTrainer`` per Detectron-2 config on the same data;
- :func:`step_times` -- their steps interleaved (A, B, A, B, ...), so that other load on the
  machine hits every config alike; the ratio of medians is the speed-up;
- :func:`component_times` -- forward time of trunk, FPN, RPN, ROI pooling, box / mask / key-point
  heads (each head's loss included: Detectron-2 computes it inside the head), the loss sum,
  backward, optimizer step and data loading, per step, around the trainer's own ``run_step``;
- :func:`training_benchmark` -- the baseline and each of :data:`FORCED_PATHS` on the same data;
- :func:`inference_benchmark` -- the PyTorch predictor and the exported one, image by image.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .train import setup_torch, trainer_class

__all__ = ["FORCED_PATHS", "build_trainers", "close_trainers", "step_times", "component_times", "speedup",
           "training_benchmark", "inference_benchmark", "component_table"]


def build_trainers(cfgs: dict, *, registrations: list | None = None, coco_root: str | None = None) -> dict:
    """{name: StrawberryTrainer} of the frozen Detectron-2 ``cfgs`` ({name: cfg}); the data sets
    are registered as :func:`lab.detection.train.train` does."""
    from ..datasets import register_coco_split, register_datasets
    from .backbones import register_backbones
    from .heads import register_heads

    register_heads()
    register_backbones()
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


class _TimedIterator:
    """Wraps a data-loader iterator; ``seconds`` accumulates the time spent in ``next``."""

    def __init__(self, it):
        self.it, self.seconds = it, 0.0

    def __iter__(self):
        return self

    def __next__(self):
        t = time.perf_counter()
        try:
            return next(self.it)
        finally:
            self.seconds += time.perf_counter() - t


def component_times(trainer, *, n_steps: int, warmup: int = 1, progress: bool = True) -> dict[str, float]:
    """Seconds per step of each component of one trainer's step, timed around the trainer's own
    ``run_step`` (Detectron-2's ``SimpleTrainer`` or the lab's ``Bf16Step``, whichever it trains with):
    forward times by module hooks (``FPN`` = backbone - trunk), ``data loading`` by a timed wrapper of the
    loader's iterator, ``optimizer step`` by a timed wrapper of ``optimizer.step``, ``step`` the whole,
    and ``backward (+ bookkeeping)`` the rest of the step (loss sum, backward, zero_grad, metric writes)."""
    from detectron2.utils.events import EventStorage
    from tqdm.auto import tqdm

    st = trainer._trainer
    acc: dict[str, float] = {}
    parts = _components(st.model)
    loader = _TimedIterator(st._data_loader_iter)
    opt_step = st.optimizer.step
    opt_s = [0.0]

    def timed_step(*a, **k):
        t = time.perf_counter()
        try:
            return opt_step(*a, **k)
        finally:
            opt_s[0] += time.perf_counter() - t

    st._data_loader_iter = loader
    st.optimizer.step = timed_step
    try:
        with EventStorage(0):
            for i in tqdm(range(warmup + n_steps), desc="profiled steps", disable=not progress):
                step: dict[str, float] = {}
                loader.seconds, opt_s[0] = 0.0, 0.0
                t0 = time.perf_counter()
                with _timed(parts, step):
                    st.run_step()
                total = time.perf_counter() - t0
                fwd = step["whole model (forward + losses)"]
                step.update({"data loading": loader.seconds, "optimizer step": opt_s[0], "step": total,
                             "backward (+ bookkeeping)": total - loader.seconds - opt_s[0] - fwd})
                if i >= warmup:
                    for k, v in step.items():
                        acc[k] = acc.get(k, 0.0) + v
    finally:
        st.optimizer.step = opt_step
        st._data_loader_iter = loader.it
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


#: the compute paths the side-by-side benchmark forces on every machine: (precision, channels_last)
FORCED_PATHS: dict[str, tuple[str, bool]] = {
    "fp32+nchw": ("fp32", False),
    "fp32+channels_last": ("fp32", True),
    "bf16+nchw": ("bf16", False),
    "bf16+channels_last": ("bf16", True),
}


def training_benchmark(d2cfg, *, baseline_opts: dict, n_steps: int, warmup: int, registrations: list | None = None,
                       coco_root: str | None = None, progress: bool = True) -> dict:
    """The training step of one model on every compute path, side by side in one run (:func:`step_times`):

    - ``baseline``: the settings the ``cpu`` profile had before it was profiled (``baseline_opts``
      merged over ``d2cfg``), fp32, NCHW;
    - each of :data:`FORCED_PATHS` (fp32 / bf16 x NCHW / channels_last), forced whatever the CPU (bf16
      without native bf16 units runs emulated: that is the figure an AVX2 machine would get from it);
    - ``this profile`` is the path ``d2cfg`` resolved to (``path``) on this machine.

    Returns {"step_s": {name: median s} (``this profile`` included), "speedup_vs_fp32": baseline / this
    profile, "speedup_bf16": fp32+nchw / this profile, "path", "faster_path" (the fastest forced path),
    "isa" (:func:`lab.detection.train.cpu_isa`), "precision", "channels_last", "components":
    {"fp32": {...}, "this profile": {...}} (:func:`component_times`)}.
    """
    import tempfile

    from .train import compute_path, cpu_isa

    this = compute_path(d2cfg.STRAWBERRY.PRECISION, bool(d2cfg.STRAWBERRY.CHANNELS_LAST))
    with tempfile.TemporaryDirectory() as tmp:
        cfgs = {"baseline": _variant(d2cfg, precision="fp32", channels_last=False, opts=baseline_opts,
                                     output_dir=f"{tmp}/baseline")}
        for i, (name, (prec, cl)) in enumerate(FORCED_PATHS.items()):
            cfgs[name] = _variant(d2cfg, precision=prec, channels_last=cl, output_dir=f"{tmp}/p{i}")
        if this not in cfgs:  # e.g. CUDA AMP
            cfgs[this] = _variant(d2cfg, output_dir=f"{tmp}/this")
        trainers = build_trainers(cfgs, registrations=registrations, coco_root=coco_root)
        try:
            times = step_times(trainers, n_steps=n_steps, warmup=warmup, progress=progress)
            comps = {label: component_times(trainers[k], n_steps=max(n_steps - 1, 1), warmup=0, progress=progress)
                     for label, k in (("fp32", "fp32+nchw"), ("this profile", this))}
        finally:
            close_trainers(trainers)
    step_s = {k: float(np.median(v)) for k, v in times.items()}
    step_s["this profile"] = step_s[this]
    return {"step_s": step_s,
            "speedup_vs_fp32": step_s["baseline"] / step_s[this], "speedup_bf16": step_s["fp32+nchw"] / step_s[this],
            "path": this, "faster_path": min(FORCED_PATHS, key=lambda k: step_s[k]), "isa": cpu_isa(),
            "precision": d2cfg.STRAWBERRY.PRECISION, "channels_last": bool(d2cfg.STRAWBERRY.CHANNELS_LAST),
            "n_steps": n_steps, "components": comps}


def inference_benchmark(model_dir, images: list, *, warmup: int = 1) -> dict:
    """Forward time per image of a trained model, the PyTorch predictor and the exported one
    (:mod:`lab.detection.export`) side by side, interleaved image by image (same machine, same run).

    images : [(H, W, 3) uint8 RGB]. Returns {"forward_ms", "exported_ms" (medians; the export at the
    precision ``exported="always"`` runs, None without an export), "exported_speedup", "n_images",
    "chosen" (what ``exported="auto"`` runs: ``pytorch`` or ``openvino-<precision>``), "choice_reason",
    "infer_ms_per_image" (the median of the chosen one)}.
    """
    from .export import exported_backbone_path, openvino_available
    from .inference import load_predictor

    if not images:
        raise ValueError("inference_benchmark: no images")
    auto = load_predictor(model_dir)
    preds = {"forward_ms": load_predictor(model_dir, exported="never")}
    if exported_backbone_path(model_dir).is_file() and openvino_available():
        preds["exported_ms"] = load_predictor(model_dir, exported="always")
    ms: dict[str, list[float]] = {k: [] for k in preds}
    for i, rgb in enumerate([images[0]] * warmup + list(images)):
        bgr = np.ascontiguousarray(rgb[:, :, ::-1])
        for k, p in preds.items():
            t = time.perf_counter()
            p(bgr)
            if i >= warmup:
                ms[k].append((time.perf_counter() - t) * 1000)
    out = {k: float(np.median(v)) for k, v in ms.items()}
    out.setdefault("exported_ms", None)
    out["exported_speedup"] = out["forward_ms"] / out["exported_ms"] if out["exported_ms"] else None
    out["n_images"] = len(images)
    prec = auto.model.backbone._precision if auto.exported else None
    out["chosen"] = f"openvino-{prec}" if auto.exported else "pytorch"
    out["choice_reason"] = auto.export_reason
    same = auto.exported and prec == preds["exported_ms"].model.backbone._precision
    out["infer_ms_per_image"] = out["exported_ms"] if same else out["forward_ms"]
    return out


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

"""Schema of the ``detection`` section of ``params.yaml`` and the Detectron-2 config of one model.

Config order (:func:`build_config`): ``get_cfg()`` + :func:`add_strawberry_config`, the zoo
file, ``configs/Base-Strawberry.yaml``, the backbone's lab file, the schema (classes,
key-points, OKS sigmas), the lab keys from params (``augment``, ``picking``), the params
profile, overrides; frozen.

Three backbones as in P1, each a zoo YAML + a small lab YAML in ``configs/``:

========== ================================================================ ==========================================
name       zoo base                                                          lab file
========== ================================================================ ==========================================
R50-FPN    COCO-Keypoints/keypoint_rcnn_R_50_FPN_3x.yaml                     keypoint_rcnn_R_50_FPN_strawberry.yaml
X101       COCO-InstanceSegmentation/mask_rcnn_R_101_C4_3x.yaml (ResNeXt)    keypoint_rcnn_X_101_32x8d_C4_strawberry.yaml
X101-FPN   COCO-Keypoints/keypoint_rcnn_X_101_32x8d_FPN_3x.yaml              keypoint_rcnn_X_101_32x8d_FPN_strawberry.yaml
========== ================================================================ ==========================================

and the robot's CPU-sized backbone (issue 21), chosen by measured forward cost among what Detectron-2 builds
without downloads: ``RegNetY-400MF-FPN`` (zoo base R50-FPN key-points, trunk swapped for Detectron-2's RegNet
through :mod:`lab.detection.backbones`; lab file keypoint_rcnn_RegNetY_400MF_FPN_strawberry.yaml).

>>> picking = {"keypoint_visible_thresh": 0.5, "offset_ratio": 0.25, "depth_half_window_px": 2,
...            "depth_margin_ratio": 0.5, "depth_quantiles": [0.25, 0.75], "depth_axis_offset_ratio": 0.3,
...            "top_fallback_thresh": None, "estimate_unseen": False}
>>> load_config(PickingConfig, picking, section="detection.picking").depth_half_window_px
2
>>> load_config(PickingConfig, {**picking, "offset": 0.1}, section="detection.picking")
Traceback (most recent call last):
...
lab.params.ConfigError: params.yaml section 'detection.picking': unknown key 'offset'
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Optional

from ..params import MISSING, load_config
from ..schema import CLASSES, KEYPOINT_NAMES, OKS_SIGMAS
from .targets import TargetsConfig
from .train import MEMORY_FORMATS, resolve_memory_format, resolve_precision

__all__ = [
    "BACKBONES",
    "P1_BACKBONES",
    "DATASETS",
    "RENDER_DATASETS",
    "check_init",
    "CONFIG_DIR",
    "BASE_CONFIG",
    "Profile",
    "AugmentConfig",
    "PickingConfig",
    "BenchmarkConfig",
    "ModelSpec",
    "DetectionConfig",
    "add_strawberry_config",
    "check_strawberry_config",
    "schedule",
    "profile_opts",
    "dataset_name",
    "init_weights",
    "build_config",
]

#: lab backbone name -> (model-zoo base config, lab config file in configs/)
BACKBONES: dict[str, tuple[str, str]] = {
    "R50-FPN": ("COCO-Keypoints/keypoint_rcnn_R_50_FPN_3x.yaml", "keypoint_rcnn_R_50_FPN_strawberry.yaml"),
    "X101": ("COCO-InstanceSegmentation/mask_rcnn_R_101_C4_3x.yaml", "keypoint_rcnn_X_101_32x8d_C4_strawberry.yaml"),
    "X101-FPN": ("COCO-Keypoints/keypoint_rcnn_X_101_32x8d_FPN_3x.yaml", "keypoint_rcnn_X_101_32x8d_FPN_strawberry.yaml"),
    # the robot's CPU-sized backbone (issue 21): not in P1; Detectron-2's RegNet under its FPN
    "RegNetY-400MF-FPN": ("COCO-Keypoints/keypoint_rcnn_R_50_FPN_3x.yaml", "keypoint_rcnn_RegNetY_400MF_FPN_strawberry.yaml"),
}
#: P1's three backbones (Table III); the others are the lab's own
P1_BACKBONES: tuple[str, ...] = ("R50-FPN", "X101", "X101-FPN")
#: the data-set keys of the conversion stage the detector trains on: the two render sets and the real
#: StrawDI_Db1 pictures of ``convert.sdi_root`` (``sdi``; trained on only where the root holds pictures)
DATASETS: tuple[str, ...] = ("dataset1", "dataset2", "sdi")
#: the data sets of the lab's own renders: a real model can start from one (``init``)
RENDER_DATASETS: tuple[str, ...] = ("dataset1", "dataset2")
CONFIG_DIR = Path(__file__).resolve().parents[3] / "configs"
BASE_CONFIG = "Base-Strawberry.yaml"


# --------------------------------------------------------------------------- params schema
@dataclass
class Profile:
    """One training schedule (``detection.profiles.<name>``; DVC lists each profile as its own key)."""

    # the schedule of a data set (:func:`schedule`), first that applies: epochs[dataset] (passes over its train
    # split: scales with the number of pictures, e.g. the real ones), budget_s[dataset] (training seconds per model
    # on this machine, the same for every backbone: iterations = budget / the measured step, so a comparison of
    # backbones holds on every CPU), else max_iter[dataset] x iter_factor[backbone]
    max_iter: dict[str, int] = MISSING            # {dataset: iterations}
    # {backbone: factor on max_iter}: one factor per backbone, whatever the data set (the data set's own
    # length is max_iter[dataset]; e.g. 0.8 x dataset2 200 = 160 iterations)
    iter_factor: dict[str, float] = MISSING
    budget_s: dict[str, Optional[float]] = MISSING  # {dataset: training seconds per model} ({} / null: none)
    epochs: dict[str, Optional[float]] = MISSING    # {dataset: passes over the train split} ({} / null: none)
    min_iter: int = MISSING                       # the floor of a budget or epoch schedule
    steps: list[float] = MISSING                  # fractions of max_iter where the LR drops x0.1
    base_lr: dict[str, float] = MISSING           # {backbone: lr}
    opts: dict[str, Any] = MISSING                # {Detectron-2 KEY: value} for every model
    backbone_opts: dict[str, dict[str, Any]] = MISSING   # {backbone: {KEY: value}}
    dataset_opts: dict[str, dict[str, Any]] = MISSING    # {dataset: {KEY: value}} (e.g. input size)
    precision: str = MISSING                      # auto | bf16 | fp32 | amp (lab.detection.train.resolve_precision)
    memory_format: str = MISSING                  # auto | channels_last | contiguous (lab.detection.train.resolve_memory_format)
    eval_points: int = MISSING                    # val-split evaluations spread evenly over the schedule (0: none)
    patience: int = MISSING                       # stop after this many val evaluations without a better val box AP50 (0: never)
    val_max_images: int = MISSING                 # the val evaluations on the first N val pictures (0: all)

    def __post_init__(self):
        for name in ("budget_s", "epochs"):
            bad = {k: v for k, v in getattr(self, name).items() if v is not None and float(v) <= 0}
            if bad:
                raise ValueError(f"{name} must be positive, got {bad}")
        if self.eval_points < 0 or self.patience < 0 or self.min_iter < 1:
            raise ValueError(f"eval_points and patience must be >= 0 and min_iter >= 1, got {self.eval_points}, "
                             f"{self.patience}, {self.min_iter}")


@dataclass
class AugmentConfig:
    """Training photometric augmentation (illumination robustness, P2 Table 5)."""

    brightness: list[float] = MISSING   # RandomBrightness [lo, hi]; [] turns it off
    contrast: list[float] = MISSING     # RandomContrast [lo, hi]; [] turns it off


@dataclass
class PickingConfig:
    """Picking geometry of a predicted berry (:func:`lab.picking.picking_geometry`)."""

    keypoint_visible_thresh: float = MISSING   # a key-point counts as seen above this heat-map score
    offset_ratio: float = MISSING              # estimated picking point: this x top->bottom above the top
    depth_half_window_px: int = MISSING        # depth: median of a (2w+1)^2 window
    depth_margin_ratio: float = MISSING        # picking depth within the berry's range +- this x its length
    depth_quantiles: list[float] = MISSING     # the berry's depth range: these quantiles of its mask's depths
    depth_axis_offset_ratio: float = MISSING   # berry-derived depth: near surface + this x its length
    top_fallback_thresh: Optional[float] = MISSING  # picking key-point score below this: the mask / box top instead (null: off)
    estimate_unseen: bool = MISSING             # an unseen picking key-point: top + axis estimate (true) or kept (false)


@dataclass
class BenchmarkConfig:
    """The training-step benchmark of each model (:func:`lab.detection.benchmark.training_benchmark`)."""

    steps: int = MISSING                  # timed steps per variant, interleaved
    warmup: int = MISSING
    baseline_opts: dict[str, Any] = MISSING   # {KEY: value}: the profile's settings before it was profiled


@dataclass
class ModelSpec:
    """One trained model of the pipeline (``detection.models.<name>``): a backbone on a data set."""

    backbone: str = MISSING   # a key of BACKBONES
    dataset: str = MISSING    # a key of DATASETS
    init: str = "scratch"     # scratch, or a render data set whose <backbone>_<init> model it starts from

    def __post_init__(self):
        if self.backbone not in BACKBONES:
            raise ValueError(f"backbone must be one of {', '.join(BACKBONES)}, got '{self.backbone}'")
        if self.dataset not in DATASETS:
            raise ValueError(f"dataset must be one of {', '.join(DATASETS)}, got '{self.dataset}'")
        check_init(self.init, dataset=self.dataset)


def check_init(init: str, *, dataset: str) -> None:
    """Raise ValueError unless ``init`` is ``scratch`` or a render data set other than ``dataset``.

    >>> check_init("dataset2", dataset="sdi")
    >>> check_init("sdi", dataset="sdi")
    Traceback (most recent call last):
    ...
    ValueError: init must be scratch or one of dataset1, dataset2 (not the model's own data set sdi), got 'sdi'
    """
    if init != "scratch" and (init not in RENDER_DATASETS or init == dataset):
        raise ValueError(f"init must be scratch or one of {', '.join(RENDER_DATASETS)} "
                         f"(not the model's own data set {dataset}), got '{init}'")


@dataclass
class DetectionConfig:
    """The ``detection`` section of ``params.yaml``."""

    seed: int = MISSING
    num_threads: int = MISSING       # torch intra-op threads (0: torch's default); fixed for reproducibility
    backbone: str = MISSING          # a key of BACKBONES
    dataset: str = MISSING           # a key of DATASETS
    init: str = MISSING              # scratch | a render data set: start from <models_dir>/<backbone>_<init>
    part: str = MISSING              # train | summary
    models: dict[str, ModelSpec] = MISSING  # the models the pipeline trains from scratch ({name: backbone + data set}; dvc foreach)
    # the pretraining chain: models that start from an earlier model of the same backbone (init: its data set),
    # e.g. Dataset-1 -> Dataset-2 (dvc foreach detection_chain, after the model they start from)
    chain: dict[str, ModelSpec] = MISSING
    link_scratch: bool = MISSING     # each chain model also trained from scratch on its schedule: what its start is worth
    profile: str = MISSING           # a key of profiles
    num_processes: int = MISSING     # training processes (torch.distributed: gloo on a CPU, NCCL on GPUs); 1: this process
    coco_root: str = MISSING
    models_dir: str = MISSING
    metrics_dir: str = MISSING
    train_split: str = MISSING
    val_split: str = MISSING         # the learning curve's split (profiles.<p>.eval_points), the best checkpoint, the score threshold
    eval_split: str = MISSING
    eval_max_images: int = MISSING   # 0: the whole eval split
    bench_images: int = MISSING
    export_precision: str = MISSING  # f32 | bf16: OpenVINO's precision for the exported backbone (lab.detection.export)
    benchmark: BenchmarkConfig = MISSING
    score_thresh: float = MISSING
    match_iou: float = MISSING       # mask IoU for a prediction to match a berry (P2 view, picking errors)
    iou_thrs: list[float] = MISSING
    kpt_sigmas_avg: list[float] = MISSING
    augment: AugmentConfig = MISSING
    picking: PickingConfig = MISSING
    targets: TargetsConfig = MISSING  # what the cpu profile aims at (the summary's targets table)
    profiles: dict[str, Profile] = MISSING

    def __post_init__(self):
        if self.profile not in self.profiles:
            raise ValueError(f"profile '{self.profile}' is not a key of profiles ({', '.join(self.profiles)})")
        if self.part not in ("train", "summary"):
            raise ValueError(f"part must be train or summary, got '{self.part}'")
        for group in ("models", "chain"):
            for name, m in getattr(self, group).items():
                if name != f"{m.backbone}_{m.dataset}":
                    raise ValueError(f"{group}.{name}: the name must be <backbone>_<dataset> ({m.backbone}_{m.dataset})")
        for name, m in self.models.items():
            if m.init != "scratch":
                raise ValueError(f"models.{name}: starts from {m.init}: a model that starts from another belongs in chain")
        known = set(self.models)
        for name, m in self.chain.items():  # in order: each starts from a model trained before it
            start = f"{m.backbone}_{m.init}"
            if m.init == "scratch" or start not in known:
                raise ValueError(f"chain.{name}: init must name the data set of an earlier model of {m.backbone} "
                                 f"(models or chain before it: {', '.join(sorted(known))}), got '{m.init}'")
            known.add(name)
        if self.export_precision not in ("f32", "bf16"):
            raise ValueError(f"export_precision must be f32 or bf16, got '{self.export_precision}'")
        if self.backbone not in BACKBONES:
            raise ValueError(f"backbone must be one of {', '.join(BACKBONES)}, got '{self.backbone}'")
        check_init(self.init, dataset=self.dataset)
        for name, prof in self.profiles.items():
            if prof.precision not in ("auto", "bf16", "fp32", "amp"):
                raise ValueError(f"profiles.{name}.precision must be auto, bf16, fp32 or amp, got '{prof.precision}'")
            if prof.memory_format not in MEMORY_FORMATS:
                raise ValueError(f"profiles.{name}.memory_format must be one of {', '.join(MEMORY_FORMATS)}, "
                                 f"got '{prof.memory_format}'")


# --------------------------------------------------------------------------- Detectron-2 config
def add_strawberry_config(cfg) -> None:
    """Add the lab's keys (``cfg.STRAWBERRY``) to a Detectron-2 config, in place.

    The values are None here: :func:`build_config` sets them from ``params.yaml``, and a
    trained model's ``config.yaml`` carries them to inference.
    """
    from detectron2.config import CfgNode as CN

    from .backbones import add_regnet_config

    add_regnet_config(cfg)  # MODEL.REGNETS: the robot backbone's RegNet parameters (lab.detection.backbones)
    cfg.STRAWBERRY = CN()
    # lab backbone name the config was built for (a key of lab.detection.BACKBONES)
    cfg.STRAWBERRY.BACKBONE = ""
    # data set key (dataset1 / dataset2 / sdi); "" for a config not tied to one
    cfg.STRAWBERRY.DATASET = ""
    # the render data set whose model's weights the training started from ("": from scratch;
    # detection.init). Not None: a model trained before this key reads as from scratch
    cfg.STRAWBERRY.INIT = ""
    # params profile the config came from (cpu / paper / a test profile)
    cfg.STRAWBERRY.PROFILE = ""
    # training photometric augmentation (detection.augment): RandomBrightness /
    # RandomContrast ranges; an empty tuple turns one off
    cfg.STRAWBERRY.BRIGHTNESS = None
    cfg.STRAWBERRY.CONTRAST = None
    # a predicted key-point counts as seen when its heat-map score exceeds this
    # (detection.picking.keypoint_visible_thresh)
    cfg.STRAWBERRY.KEYPOINT_VISIBLE_THRESH = None
    # an unseen picking point: this fraction of top->bottom above the top key-point
    # (detection.picking.offset_ratio)
    cfg.STRAWBERRY.PICKING_OFFSET_RATIO = None
    # depth of a key-point: median of a (2w+1)^2 window (detection.picking.depth_half_window_px)
    cfg.STRAWBERRY.DEPTH_HALF_WINDOW = None
    # training precision as resolved for the device (bf16 / fp32 / amp; profiles.<p>.precision)
    cfg.STRAWBERRY.PRECISION = None
    # NHWC weights, resolved from profiles.<p>.memory_format and the precision (resolve_memory_format)
    cfg.STRAWBERRY.CHANNELS_LAST = None
    # torch intra-op threads, 0 = torch's default (detection.num_threads)
    cfg.STRAWBERRY.NUM_THREADS = None
    # OpenVINO inference precision of the exported backbone, f32 | bf16 (detection.export_precision)
    cfg.STRAWBERRY.EXPORT_PRECISION = None
    # stop after this many val evaluations without a better val box AP50, 0 = never (profiles.<p>.patience)
    cfg.STRAWBERRY.PATIENCE = None


def check_strawberry_config(cfg, *, source: str) -> None:
    """Raise ValueError naming ``source`` when a lab key was never set."""
    unset = [k for k, v in cfg.STRAWBERRY.items() if v is None]
    if unset:
        raise ValueError(f"{source}: STRAWBERRY.{', STRAWBERRY.'.join(unset)} not set (a config built before "
                         "these keys came from params.yaml: retrain the model)")


def _as_opts(overrides: dict | Iterable | None) -> list:
    if not overrides:
        return []
    if isinstance(overrides, dict):
        out: list = []
        for k, v in overrides.items():
            out += [k, tuple(v) if isinstance(v, list) else v]
        return out
    return list(overrides)


def schedule(profile: Profile, *, backbone: str, dataset: str | None, n_train: int = 0, ims_per_batch: int = 1,
             step_s: float | None = None) -> dict:
    """The training schedule of one model: ``{"source", "max_iter", "steps", "eval_period"}``.

    ``source`` is the first that applies: ``epochs`` (``epochs[dataset]`` passes over ``n_train`` pictures,
    ``ims_per_batch`` a step), ``budget`` (``budget_s[dataset]`` seconds at ``step_s`` seconds a step; None:
    not measured yet, ``min_iter`` stands in), else ``iterations`` (``max_iter[dataset]``, the largest with no
    data set, times ``iter_factor[backbone]``). A budget or epoch schedule has at least ``min_iter`` iterations.
    ``steps``: the LR drops at these fractions (a milestone strictly inside the schedule: fvcore refuses one
    at or past the end); ``eval_period``: ``eval_points`` val evaluations spread evenly, the last at the end
    (0: none).

    >>> p = Profile(max_iter={"dataset1": 10}, iter_factor={"R50-FPN": 1.0}, budget_s={"dataset2": 60.0},
    ...             epochs={"sdi": 4}, min_iter=20, steps=[0.5], base_lr={}, opts={}, backbone_opts={},
    ...             dataset_opts={}, precision="auto", memory_format="auto", eval_points=5, patience=0,
    ...             val_max_images=0)
    >>> schedule(p, backbone="R50-FPN", dataset="dataset1")
    {'source': 'iterations', 'max_iter': 10, 'steps': (5,), 'eval_period': 2}
    >>> schedule(p, backbone="R50-FPN", dataset="dataset2", step_s=0.5)["max_iter"]
    120
    >>> schedule(p, backbone="R50-FPN", dataset="sdi", n_train=100, ims_per_batch=2)["max_iter"]
    200
    >>> schedule(p, backbone="R50-FPN", dataset="sdi", n_train=6, ims_per_batch=2)["max_iter"]  # the floor
    20
    """
    import math

    epochs = profile.epochs.get(dataset) if dataset else None   # a null entry: no such schedule
    budget = profile.budget_s.get(dataset) if dataset else None
    if epochs is not None:
        source, it = "epochs", max(int(profile.min_iter), math.ceil(float(epochs) * int(n_train) / max(int(ims_per_batch), 1)))
    elif budget is not None:
        source = "budget"
        it = int(profile.min_iter) if step_s is None else max(int(profile.min_iter), int(float(budget) / float(step_s)))
    else:
        source = "iterations"
        base = profile.max_iter.get(dataset) if dataset else None
        if base is None:
            if not profile.max_iter:
                raise ValueError(f"profile: no schedule for data set '{dataset}' (max_iter, budget_s and epochs "
                                 "have no entry for it)")
            base = max(profile.max_iter.values())
        if backbone not in profile.iter_factor:
            raise ValueError(f"profile: iter_factor has no entry for backbone '{backbone}'")
        it = max(int(round(base * profile.iter_factor[backbone])), 1)
    steps = tuple(s for s in (int(round(f * it)) for f in profile.steps) if 0 < s < it)
    period = math.ceil(it / int(profile.eval_points)) if int(profile.eval_points) > 0 else 0
    return {"source": source, "max_iter": int(it), "steps": steps, "eval_period": int(period)}


def profile_opts(profile: Profile, *, backbone: str, dataset: str | None) -> list:
    """Flatten a params profile into a Detectron-2 ``opts`` list for one model.

    The :func:`schedule` (a budget schedule before its step is measured: ``min_iter``; the runner replaces
    it, :func:`lab.detection.runner.train_and_evaluate`) as ``SOLVER.MAX_ITER`` / ``SOLVER.STEPS`` /
    ``TEST.EVAL_PERIOD``; ``base_lr[backbone]``; ``opts``; ``dataset_opts[dataset]``; ``backbone_opts[backbone]``.

    >>> p = Profile(max_iter={"dataset1": 10}, iter_factor={"R50-FPN": 1.0}, budget_s={}, epochs={}, min_iter=1,
    ...             steps=[0.5], base_lr={"R50-FPN": 0.01}, opts={}, backbone_opts={}, dataset_opts={},
    ...             precision="auto", memory_format="auto", eval_points=0, patience=0, val_max_images=0)
    >>> profile_opts(p, backbone="R50-FPN", dataset="dataset1")
    ['SOLVER.MAX_ITER', 10, 'SOLVER.STEPS', (5,), 'TEST.EVAL_PERIOD', 0, 'SOLVER.BASE_LR', 0.01]
    """
    sch = schedule(profile, backbone=backbone, dataset=dataset)
    opts: list = ["SOLVER.MAX_ITER", sch["max_iter"], "SOLVER.STEPS", sch["steps"], "TEST.EVAL_PERIOD", sch["eval_period"]]
    lr = profile.base_lr.get(backbone)
    if lr is not None:
        opts += ["SOLVER.BASE_LR", float(lr)]
    opts += _as_opts(profile.opts)
    opts += _as_opts(profile.dataset_opts.get(dataset) if dataset else None)
    opts += _as_opts(profile.backbone_opts.get(backbone))
    return opts


def init_weights(params: DetectionConfig, *, backbone: str) -> Path:
    """``<models_dir>/<backbone>_<init>/model_final.pth``: the render model a fine-tuning starts from.

    >>> p = DetectionConfig.__new__(DetectionConfig); p.models_dir, p.init = "data/models", "dataset2"
    >>> init_weights(p, backbone="R50-FPN").as_posix()
    'data/models/R50-FPN_dataset2/model_final.pth'
    """
    return Path(params.models_dir) / f"{backbone}_{params.init}" / "model_final.pth"


def dataset_name(dataset: str, split: str) -> str:
    """Detectron-2 catalog name of one COCO split: ``strawberry_<dataset>_<split>``.

    >>> dataset_name("dataset1", "train")
    'strawberry_dataset1_train'
    """
    return f"strawberry_{dataset}_{split}"


def build_config(
    backbone: str,
    params: DetectionConfig,
    *,
    dataset: str | None,
    overrides: dict | list | None = None,
    output_dir: str | os.PathLike | None = None,
):
    """The frozen Detectron-2 config of one lab model.

    backbone : a key of :data:`BACKBONES`; params : the ``detection`` section (its
    ``profile``, splits, seed, ``augment`` and ``picking`` are used); dataset : data-set
    key naming the catalog entries ``strawberry_<dataset>_<split>`` (None: no data sets;
    registration is separate); overrides : {KEY: value} or an opts list, merged last.
    """
    import torch
    from detectron2 import model_zoo
    from detectron2.config import get_cfg

    if backbone not in BACKBONES:
        raise ValueError(f"unknown backbone '{backbone}' (choose from {', '.join(BACKBONES)})")
    zoo, lab_file = BACKBONES[backbone]
    cfg = get_cfg()
    add_strawberry_config(cfg)
    cfg.merge_from_file(model_zoo.get_config_file(zoo))
    cfg.merge_from_file(str(CONFIG_DIR / BASE_CONFIG))
    cfg.merge_from_file(str(CONFIG_DIR / lab_file))
    # the schema is the one source of classes, key-points and OKS sigmas
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = len(CLASSES)
    cfg.MODEL.RETINANET.NUM_CLASSES = len(CLASSES)
    cfg.MODEL.ROI_KEYPOINT_HEAD.NUM_KEYPOINTS = len(KEYPOINT_NAMES)
    cfg.TEST.KEYPOINT_OKS_SIGMAS = list(OKS_SIGMAS)
    st = cfg.STRAWBERRY
    st.BACKBONE, st.PROFILE = backbone, params.profile
    st.BRIGHTNESS, st.CONTRAST = tuple(params.augment.brightness), tuple(params.augment.contrast)
    st.KEYPOINT_VISIBLE_THRESH = float(params.picking.keypoint_visible_thresh)
    st.PICKING_OFFSET_RATIO = float(params.picking.offset_ratio)
    st.DEPTH_HALF_WINDOW = int(params.picking.depth_half_window_px)
    if params.profile not in params.profiles:
        raise ValueError(f"unknown profile '{params.profile}' (choose from {', '.join(params.profiles)})")
    prof = params.profiles[params.profile]
    if dataset:
        st.DATASET = dataset
        cfg.DATASETS.TRAIN = (dataset_name(dataset, params.train_split),)
        # evaluated eval_points times during training: the learning curve, the best checkpoint
        cfg.DATASETS.TEST = (dataset_name(dataset, params.val_split),) if prof.eval_points > 0 else ()
    else:
        cfg.DATASETS.TRAIN, cfg.DATASETS.TEST = (), ()
    cfg.merge_from_list(profile_opts(prof, backbone=backbone, dataset=dataset))
    if params.init != "scratch":
        # fine-tuning: Detectron-2's DetectionCheckpointer loads the render model's weights
        # (lab.detection.train.check_init_weights first refuses a head of another shape)
        st.INIT = params.init
        cfg.MODEL.WEIGHTS = str(init_weights(params, backbone=backbone))
    cfg.merge_from_list(_as_opts(overrides))
    if output_dir is not None:
        cfg.OUTPUT_DIR = str(output_dir)
    cfg.SEED = int(params.seed)
    cfg.MODEL.DEVICE = "cuda" if torch.cuda.is_available() else "cpu"
    st.PRECISION = resolve_precision(prof.precision, device=cfg.MODEL.DEVICE)
    cfg.SOLVER.AMP.ENABLED = st.PRECISION == "amp"
    st.CHANNELS_LAST = resolve_memory_format(prof.memory_format, precision=st.PRECISION)
    st.NUM_THREADS = int(params.num_threads)
    st.EXPORT_PRECISION = params.export_precision
    st.PATIENCE = int(prof.patience)
    cfg.freeze()
    return cfg

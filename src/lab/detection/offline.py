"""Scoring a trained model on any converted split, after training: ``python -m lab evaluate``
and the sim-to-real stage (``06_sim_to_real``).

:func:`evaluate_model` runs a trained model folder (``model_final.pth`` + ``config.yaml``, whose
``STRAWBERRY`` keys are the lab's metadata: backbone, training data set, profile, picking
settings) over the pictures of one COCO split written by :mod:`lab.conversion` (resolved
through its ``info.image_root``), turns the predictions into COCO results the way
Detectron-2's ``COCOEvaluator`` does, and scores them with
:func:`lab.detection.runner.evaluation_metrics`, the code the detection stage uses: Table III,
COCO AP, P2's view and picking errors.

The sim-to-real stage (:class:`SimToRealConfig`, :func:`sim_to_real`) evaluates every
Dataset-2 model (trained on the renders) on the real StrawDI pictures and sets its score
beside the one on the renders (:func:`gap_table`). Dataset-2's renders are laid out from
StrawDI's test split, so the real split is the first of ``sim2real.splits`` (val) that has
pictures the renders never saw (:func:`unseen_split`: those laid out as renders dropped). Without real pictures the stage is skipped (:func:`skipped_metrics` says how to
turn it on).

Command line::

    python -m lab evaluate --model data/models/R50-FPN_dataset2 --coco data/coco/sdi/val.json --out m.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io import get_path, read_json, write_json
from ..params import MISSING
from ..schema import CLASSES, KEYPOINT_NAMES

__all__ = [
    "SimToRealConfig",
    "check_model_matches",
    "INPUT_SIZE_TEST_KEYS",
    "input_size_opts",
    "predictions_to_coco",
    "evaluate_model",
    "headline",
    "real_split",
    "picture_key",
    "render_layout_keys",
    "unseen_split",
    "operating_points",
    "skipped_metrics",
    "results_path",
    "sim_to_real",
    "gap_table",
    "operating_table",
    "real_examples",
    "add_arguments",
    "main",
]

#: how to turn the sim-to-real stage on (its report and its skipped metrics say it)
HOW_TO_ENABLE = ("set convert.sdi_root in params.yaml to a StrawDI_Db1 root holding <split>/img/N.png, "
                 "<split>/label/N.png and the imanlab JSONs (<split>/json/ or <split>.zip), then dvc repro")

#: the headline scores of :func:`headline`: name -> path in an evaluation dict
_HEADLINE = {
    "box AP": ("coco", "bbox", "AP"),
    "mask AP": ("coco", "segm", "AP"),
    "key-point AP": ("coco", "keypoints", "AP"),
    "box mAP@0.5": ("p2", "all", "map50"),
    "pluckable precision": ("p2", "all", "pluckable_precision"),
    "pluckable recall": ("p2", "all", "pluckable_recall"),
    "picking error px (median)": ("picking", "all", "pick_err_px_median"),
}


@dataclass
class SimToRealConfig:
    """Schema of params.yaml's ``sim2real`` section."""

    coco_root: str = MISSING  # the conversion stage's output (convert.out_dir)
    real_dataset: str = MISSING  # its real StrawDI data set (from convert.sdi_root)
    renders_dataset: str = MISSING  # the data set the models were trained on (Dataset-2's renders)
    backbones: list[str] = MISSING  # one model each: <detection.models_dir>/<backbone>_<renders_dataset>
    splits: list[str] = MISSING  # real splits in order of preference (val: the renders come from test)
    max_images: int = MISSING  # 0 = the whole real split
    n_examples: int = MISSING  # real pictures drawn with each model's predictions
    results_dir: str = MISSING  # the stage's COCO results per model (<backbone>_<dataset>_<split>_results.json)
    metrics: str = MISSING

    def __post_init__(self):
        from ..datasets import SPLITS

        bad = [s for s in self.splits if s not in SPLITS]
        if bad or not self.splits:
            raise ValueError(f"splits must be a non-empty list of {', '.join(SPLITS)}, got {self.splits}")


# ----------------------------------------------------------------------------- one model, one split

#: the Detectron-2 keys of the test-time input size (:func:`input_size_opts`)
INPUT_SIZE_TEST_KEYS = ("INPUT.MIN_SIZE_TEST", "INPUT.MAX_SIZE_TEST")


def input_size_opts(cfg, dataset: str | None) -> dict:
    """The test-time input size for pictures of ``dataset``: ``INPUT.MIN_SIZE_TEST`` /
    ``INPUT.MAX_SIZE_TEST`` of the profile's ``dataset_opts[dataset]`` (cfg : the ``detection``
    section), so that a model scored on another data set's pictures (renders on the real 1008 x 756
    StrawDI ones) sees them at that data set's stated size, not its training set's; ``{}`` where
    the profile states none (the model's own size then).

    >>> from types import SimpleNamespace as NS
    >>> cfg = NS(profile="cpu", profiles={"cpu": NS(dataset_opts={"sdi": {"INPUT.MIN_SIZE_TEST": 400,
    ...          "INPUT.MAX_SIZE_TEST": 544, "INPUT.MIN_SIZE_TRAIN": [400]}})})
    >>> input_size_opts(cfg, "sdi"), input_size_opts(cfg, "dataset1"), input_size_opts(cfg, None)
    ({'INPUT.MIN_SIZE_TEST': 400, 'INPUT.MAX_SIZE_TEST': 544}, {}, {})
    """
    profile = getattr(cfg, "profiles", {}).get(getattr(cfg, "profile", None))
    opts = (getattr(profile, "dataset_opts", None) or {}).get(dataset) or {} if dataset else {}
    return {k: opts[k] for k in INPUT_SIZE_TEST_KEYS if k in opts}


def check_model_matches(d2cfg, coco: dict, *, model_dir: str | os.PathLike, coco_json: str | os.PathLike) -> None:
    """ValueError naming both files when the model (its ``config.yaml``) cannot be scored on ``coco``:
    class count or names, key-point count, or a model without mask / key-point heads."""
    cats = sorted(coco["categories"], key=lambda c: c["id"])
    where = f"model {model_dir} vs {coco_json}"
    if not (d2cfg.MODEL.MASK_ON and d2cfg.MODEL.KEYPOINT_ON):
        raise ValueError(f"{where}: the model has no mask or key-point head (MASK_ON / KEYPOINT_ON false)")
    if int(d2cfg.MODEL.ROI_HEADS.NUM_CLASSES) != len(cats):
        raise ValueError(f"{where}: the model predicts {d2cfg.MODEL.ROI_HEADS.NUM_CLASSES} classes, "
                         f"the split has {len(cats)} categories")
    if [c["name"] for c in cats] != list(CLASSES):
        raise ValueError(f"{where}: categories {[c['name'] for c in cats]} are not the lab's {list(CLASSES)}")
    n_kp = int(d2cfg.MODEL.ROI_KEYPOINT_HEAD.NUM_KEYPOINTS)
    lens = {len(a["keypoints"]) // 3 for a in coco["annotations"] if "keypoints" in a}
    if n_kp != len(KEYPOINT_NAMES) or (lens and lens != {n_kp}):
        raise ValueError(f"{where}: the model predicts {n_kp} key-points, the split has {sorted(lens)} "
                         f"(the lab's: {len(KEYPOINT_NAMES)})")


def predictions_to_coco(instances, image_id: int, *, category_ids: list[int]) -> list[dict]:
    """Detectron-2 ``Instances`` of one image -> COCO result dicts, as ``COCOEvaluator`` writes them
    (``instances_to_coco_json``: RLE masks, key-points -0.5 px back to COCO's convention), with
    class k mapped to ``category_ids[k]``."""
    from detectron2.evaluation.coco_evaluation import instances_to_coco_json

    out = instances_to_coco_json(instances, image_id)
    for r in out:
        r["category_id"] = int(category_ids[int(r["category_id"])])
    return out


def _coco_from_dict(d: dict):
    import contextlib
    import io

    from pycocotools.coco import COCO

    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO()
        coco.dataset = d
        coco.createIndex()
    return coco


def evaluate_model(model_dir: str | os.PathLike, coco_json: str | os.PathLike, *, cfg,
                   image_root: str | os.PathLike | None = None, max_images: int = 0,
                   progress: bool = True) -> tuple[dict, list[dict]]:
    """Score a trained model folder on one COCO split; return ``(metrics, results)``.

    cfg : the ``detection`` section (:class:`~lab.detection.DetectionConfig`: thresholds, IoUs,
    picking); image_root : where ``file_name`` is relative to (default: the split's
    ``info.image_root``); max_images : the first N images by id (0 = all). ``metrics`` holds
    :func:`~lab.detection.runner.evaluation_metrics` (``table3``, ``coco``, ``p2``, ``picking``, ...;
    ``picking_rows`` left out) plus the model's metadata (backbone, training data set, profile),
    the split, the test-time size (:func:`input_size_opts` of the split's data set, else the
    model's: ``input_size_test`` [short edge, long edge cap], ``input_size_from``) and the time
    (``infer_ms_per_image``: the model's median; ``seconds_per_image`` / ``cpu_seconds_per_image``:
    wall and process CPU time of reading, inference, COCO results and scoring per picture, model
    loading left out); ``results`` the COCO results. Raises FileNotFoundError /
    ValueError naming the file: model folder or split missing, model/metadata mismatch
    (:func:`check_model_matches`), a picture that cannot be read.
    """
    from ..datasets import coco_image_root, resolve_image
    from .inference import load_predictor, read_rgb
    from .runner import evaluation_metrics

    coco_json = Path(coco_json)
    if not coco_json.is_file():
        raise FileNotFoundError(f"{coco_json}: COCO split not found")
    coco = read_json(coco_json)
    for key in ("images", "annotations", "categories"):
        if key not in coco:
            raise ValueError(f"{coco_json}: not a COCO file (no '{key}')")
    root = Path(image_root) if image_root else coco_image_root(coco_json, coco)
    images = sorted(coco["images"], key=lambda im: im["id"])
    if max_images:
        images = images[: int(max_images)]
    paths = {im["id"]: resolve_image(im, image_root=root) for im in images}
    missing = [str(p) for p in paths.values() if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"{coco_json}: {len(missing)} of {len(paths)} images not found under {root} "
                                f"(e.g. {missing[0]}); give --images or convert with the pictures")
    dataset = coco.get("info", {}).get("dataset")
    size_opts = input_size_opts(cfg, dataset)
    predictor = load_predictor(model_dir, opts=size_opts)
    check_model_matches(predictor.cfg, coco, model_dir=model_dir, coco_json=coco_json)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    cat_ids = [c["id"] for c in sorted(coco["categories"], key=lambda c: c["id"])]
    results, ms = [], []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(images), desc=f"{Path(model_dir).name} on {coco_json.name}", unit="img")
    for im in images:
        rgb = read_rgb(paths[im["id"]])
        t = time.perf_counter()
        out = predictor(np.ascontiguousarray(rgb[:, :, ::-1]))["instances"].to("cpu")
        ms.append((time.perf_counter() - t) * 1000)
        results += predictions_to_coco(out, im["id"], category_ids=cat_ids)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    keep = {im["id"] for im in images}
    gt = _coco_from_dict(dict(coco, images=images, annotations=[a for a in coco["annotations"] if a["image_id"] in keep]))
    scores = evaluation_metrics(gt, results, cfg, image_root=root,
                                oks_sigmas=list(predictor.cfg.TEST.KEYPOINT_OKS_SIGMAS))
    scores.pop("picking_rows", None)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    st = predictor.cfg.STRAWBERRY
    metrics = {
        "model": str(model_dir), "backbone": st.BACKBONE, "trained_on": st.DATASET, "profile": st.PROFILE,
        "coco": str(coco_json), "dataset": coco.get("info", {}).get("dataset"),
        "split": coco.get("info", {}).get("split"), "n_eval_images": len(images),
        "input_size_test": [int(predictor.cfg.INPUT.MIN_SIZE_TEST), int(predictor.cfg.INPUT.MAX_SIZE_TEST)],
        "input_size_from": f"detection.profiles.{cfg.profile}.dataset_opts.{dataset}" if size_opts else "the model's config.yaml",
        "infer_ms_per_image": float(np.median(ms)) if ms else float("nan"),
        "seconds_per_image": wall / max(len(images), 1),
        "cpu_seconds_per_image": cpu / max(len(images), 1),
        "scores": scores,
    }
    return metrics, results


# ----------------------------------------------------------------------------- the sim-to-real stage

def headline(scores: dict) -> dict:
    """The headline numbers of one evaluation (``coco`` / ``p2`` / ``picking`` as
    :func:`~lab.detection.runner.evaluation_metrics` returns them): box, mask, key-point AP,
    box mAP@0.5, pluckable precision / recall (%, None where undefined), median picking error px.

    >>> headline({"coco": {"bbox": {"AP": 50.0}}})["box AP"], headline({})["mask AP"]
    (50.0, None)
    """
    out = {}
    for name, path in _HEADLINE.items():
        v = get_path(scores, path)
        out[name] = None if v is None else float(v)
    return out


def real_split(meta: dict, *, splits: list[str]) -> str | None:
    """The first of ``splits`` whose pictures the conversion found (``meta.json`` of the real data set:
    ``images_available_splits``, ``splits[s]["images"]``), or None.

    >>> m = {"images_available_splits": {"val": False, "test": True}, "splits": {"val": {"images": 0}, "test": {"images": 2}}}
    >>> real_split(m, splits=["val", "test"])
    'test'
    """
    avail = meta.get("images_available_splits", {})
    for s in splits:
        if avail.get(s) and meta.get("splits", {}).get(s, {}).get("images", 0) > 0:
            return s
    return None


def picture_key(file_name: str, *, split: str | None = None) -> tuple[str | None, str]:
    """``(split, stem)`` naming one StrawDI picture: the file stem and the split folder in its path
    (or ``split`` given), None where the path names none.

    >>> picture_key("/data/picking_point/StrawDI_Db1/test/img/223.png"), picture_key("223.png", split="val")
    (('test', '223'), ('val', '223'))
    """
    from pathlib import PurePosixPath

    from ..datasets.records import split_from

    name = str(file_name).replace("\\", "/")
    return (split or split_from(name), PurePosixPath(name).stem)


def render_layout_keys(annotations: str | os.PathLike) -> set[tuple[str | None, str]]:
    """The pictures the Dataset-2 renders are laid out from (``synth2.annotations``, read by the renderer's
    own reader :func:`lab.synth.dataset2.read_sdi_annotations`): a :func:`picture_key` each."""
    from ..synth.dataset2.synthesize import read_sdi_annotations

    records, _ = read_sdi_annotations(annotations)
    return {picture_key(r["file_name"]) for r in records}


def _overlaps(key, layouts) -> bool:
    """Same stem, and splits that do not contradict each other (either unknown or equal)."""
    split, stem = key
    return any(stem == s and (split is None or sp is None or split == sp) for sp, s in layouts)


def unseen_split(cfg: SimToRealConfig, *, render_annotations: str | os.PathLike | None,
                 splits: list[str] | None = None, meta: dict | None = None) -> dict | None:
    """The real evaluation split with the pictures the renders were laid out from dropped.

    Tries ``splits`` (default ``cfg.splits``) in order, each with pictures (the conversion's
    ``meta.json``, as :func:`real_split`); drops every picture whose :func:`picture_key` (the
    picture's ``original_file_name``, else ``file_name``, and its ``split``) matches a render layout
    (:func:`render_layout_keys` of ``render_annotations``); a split left empty falls back to the next.
    Returns ``{"split", "coco" (the file to score on), "n_images", "n_dropped_overlap", "dropped"
    (file names), "tried" ({split: dropped count} of the splits before it), "overlap_checked"}``, or None
    when no split has pictures left. With pictures dropped ``coco`` is a filtered copy
    ``<results_dir>/eval/<real_dataset>_<split>_unseen.json`` (absolute file names); else the
    conversion's own file. ``render_annotations`` None: nothing is checked (``overlap_checked`` false).
    """
    coco_dir = Path(cfg.coco_root) / cfg.real_dataset
    if meta is None:
        meta_file = coco_dir / "meta.json"
        meta = read_json(meta_file) if meta_file.is_file() else {}
    layouts = render_layout_keys(render_annotations) if render_annotations else set()
    tried = {}
    for split in (splits or list(cfg.splits)):
        if real_split(meta, splits=[split]) is None:
            continue
        js = coco_dir / f"{split}.json"
        coco = read_json(js)
        drop = [im for im in coco["images"]
                if _overlaps(picture_key(im.get("original_file_name", im["file_name"]), split=im.get("split")), layouts)]
        keep = [im for im in coco["images"] if im not in drop]
        if not keep:
            tried[split] = len(drop)
            continue
        out = {"split": split, "coco": str(js), "n_images": len(keep), "n_dropped_overlap": len(drop),
               "dropped": sorted(im["file_name"] for im in drop), "tried": tried,
               "overlap_checked": render_annotations is not None}
        if drop:
            from ..datasets import coco_image_root, resolve_image

            root = coco_image_root(js, coco)
            ids = {im["id"] for im in keep}
            images = [dict(im, file_name=str(Path(os.path.abspath(resolve_image(im, image_root=root))))) for im in keep]
            target = Path(cfg.results_dir) / "eval" / f"{cfg.real_dataset}_{split}_unseen.json"
            target.parent.mkdir(parents=True, exist_ok=True)
            write_json(target, dict(coco, info=dict(coco.get("info", {}), image_root=str(Path(root).absolute()),
                                                     unseen_by_renders=str(render_annotations)),
                                    images=images, annotations=[a for a in coco["annotations"] if a["image_id"] in ids]),
                       indent=None)
            out["coco"] = str(target)
        return out
    return None


def operating_points(gt, results: list, *, threshold: dict, match_iou: float, fixed: float = 0.5) -> dict:
    """P2's pluckable precision / recall on ``gt`` at the val-chosen ``threshold``
    (:func:`lab.detection.operating.choose_score_threshold`'s dict, recorded as ``val_threshold``) and at
    the ``fixed`` threshold: ``{"val_threshold", "at_val_threshold": {precision, recall, f1}, "at_0.5"}``
    (``at_val_threshold`` None where no threshold was chosen)."""
    from .evaluate import detector_metrics

    def at(t):
        a = detector_metrics(gt, results, score_thresh=float(t), match_iou=match_iou)["all"]
        p, r = a["pluckable_precision"], a["pluckable_recall"]
        f1 = 2 * p * r / (p + r) if p == p and r == r and p + r > 0 else float("nan")
        return {"threshold": float(t), "precision": p, "recall": r, "f1": f1}

    t = threshold.get("threshold")
    return {"val_threshold": threshold, "at_val_threshold": None if t is None else at(t), f"at_{fixed}": at(fixed)}


def _renders_val_threshold(mdir: Path, dcfg, cfg: SimToRealConfig, *, progress: bool) -> dict:
    """The score threshold of one render model chosen on its own data set's val split (the renders:
    no real picture is looked at to choose it); ``threshold`` None and ``reason`` without val pictures."""
    from .operating import choose_score_threshold
    from .runner import train_pictures

    val = Path(cfg.coco_root) / cfg.renders_dataset / f"{dcfg.val_split}.json"
    if train_pictures(val) == 0:
        return {"threshold": None, "reason": f"no val pictures in {val}", "chosen_on": str(val)}
    m, results = evaluate_model(mdir, val, cfg=dcfg, max_images=cfg.max_images, progress=progress)
    coco = read_json(val)
    images = sorted(coco["images"], key=lambda im: im["id"])[: int(cfg.max_images) or None]
    ids = {im["id"] for im in images}
    gt = _coco_from_dict(dict(coco, images=images, annotations=[a for a in coco["annotations"] if a["image_id"] in ids]))
    return {**choose_score_threshold(gt, results, match_iou=dcfg.match_iou), "chosen_on": str(val)}


def skipped_metrics(reason: str) -> dict:
    """The stage's metrics when it cannot run: ``skipped`` true, why, and how to turn it on."""
    return {"skipped": True, "reason": reason, "how_to_enable": HOW_TO_ENABLE}


def results_path(cfg: SimToRealConfig, backbone: str, split: str) -> Path:
    """``<results_dir>/<backbone>_<renders_dataset>_on_<real_dataset>_<split>.json``: one model's COCO results."""
    return Path(cfg.results_dir) / f"{backbone}_{cfg.renders_dataset}_on_{cfg.real_dataset}_{split}.json"


def sim_to_real(cfg: SimToRealConfig, dcfg, *, render_annotations: str | os.PathLike | None = None,
                progress: bool = True) -> dict:
    """Evaluate every ``<detection.models_dir>/<backbone>_<renders_dataset>`` model on the real split the
    renders never saw (:func:`unseen_split` with ``render_annotations``, ``synth2.annotations``: the
    pictures the renders are laid out from dropped, the next split where none is left) and read its score
    on the renders (the detection stage's metrics file).

    dcfg : the ``detection`` section. Returns the stage's metrics: ``skipped`` false, ``split``,
    ``n_dropped_overlap``, ``dropped``, ``eval_coco``, ``note`` (why that split), per backbone ``real``
    and ``renders`` (:func:`headline`), ``real_scores`` (the full evaluation) and ``operating``
    (:func:`operating_points`: P/R at the score threshold chosen on the renders' val split and at 0.5);
    or :func:`skipped_metrics` when there are no real pictures. Writes ``cfg.results_dir``: each
    model's COCO results (:func:`results_path`), or ``skipped.json``; earlier top-level files are
    removed, its ``curve/`` (the curve's cached points) and ``eval/`` folders kept.
    """
    meta_file = Path(cfg.coco_root) / cfg.real_dataset / "meta.json"
    meta = read_json(meta_file) if meta_file.is_file() else None
    unseen = unseen_split(cfg, render_annotations=render_annotations, meta=meta) if meta else None
    results_dir = Path(cfg.results_dir)
    results_dir.mkdir(parents=True, exist_ok=True)
    for p in results_dir.iterdir():  # the last run's results; the curve's cache and eval files stay
        if p.is_file():
            p.unlink()
    if unseen is None:
        if meta is None:
            reason = f"{meta_file} not found: the conversion stage wrote no real data set"
        elif real_split(meta, splits=list(cfg.splits)) is not None:
            reason = (f"every real picture of {', '.join(cfg.splits)} is one the renders are laid out from "
                      f"({render_annotations}): no real split the renders never saw")
        else:
            reason = (f"no real pictures: {cfg.real_dataset} has none in {', '.join(cfg.splits)} "
                      f"(convert.sdi_root = {meta.get('source')})")
        out = skipped_metrics(reason)
        write_json(results_dir / "skipped.json", out)
        return out
    split = unseen["split"]
    note = f"real split: {split}"
    if unseen["tried"]:
        note += (" (" + ", ".join(f"{s}: all {n} pictures are render layouts" for s, n in unseen["tried"].items())
                 + ")")
    elif split != cfg.splits[0]:
        note += f" ({cfg.splits[0]} has no pictures)"
    if unseen["n_dropped_overlap"]:
        note += (f"; {unseen['n_dropped_overlap']} of its pictures dropped: the Dataset-2 renders are laid out "
                 f"from them")
    elif not unseen["overlap_checked"]:
        note += "; not checked against the render layouts (no synth2.annotations given)"
    out = {"skipped": False, "split": split, "n_dropped_overlap": unseen["n_dropped_overlap"],
           "dropped": unseen["dropped"], "overlap_checked": unseen["overlap_checked"], "eval_coco": unseen["coco"],
           "note": note, "real_dataset": cfg.real_dataset, "renders_dataset": cfg.renders_dataset, "models": {}}
    eval_file = Path(unseen["coco"])
    coco = read_json(eval_file)
    images = sorted(coco["images"], key=lambda im: im["id"])[: int(cfg.max_images) or None]
    ids = {im["id"] for im in images}
    gt = _coco_from_dict(dict(coco, images=images, annotations=[a for a in coco["annotations"] if a["image_id"] in ids]))
    for backbone in cfg.backbones:
        mdir = Path(dcfg.models_dir) / f"{backbone}_{cfg.renders_dataset}"
        renders_file = Path(dcfg.metrics_dir) / f"03_detectron2_{backbone}_{cfg.renders_dataset}.json"
        metrics, results = evaluate_model(mdir, eval_file, cfg=dcfg, max_images=cfg.max_images, progress=progress)
        write_json(results_dir / results_path(cfg, backbone, split).name, results, indent=None)
        renders = read_json(renders_file) if renders_file.is_file() else {}
        threshold = _renders_val_threshold(mdir, dcfg, cfg, progress=progress)
        out["models"][backbone] = {"real": headline(metrics["scores"]), "renders": headline(renders),
                                   "n_real_images": metrics["n_eval_images"],
                                   "infer_ms_per_image": metrics["infer_ms_per_image"],
                                   "operating": operating_points(gt, results, threshold=threshold,
                                                                 match_iou=dcfg.match_iou),
                                   "real_scores": metrics["scores"]}
    return out


def operating_table(metrics: dict):
    """pandas DataFrame of :func:`sim_to_real`'s ``operating``: per backbone, the threshold chosen on the
    renders' val split and the real pluckable precision / recall / F1 at it and at 0.5."""
    import pandas as pd

    rows = []
    for backbone, m in metrics.get("models", {}).items():
        op = m.get("operating", {})
        for label, key in (("val-chosen", "at_val_threshold"), ("fixed 0.5", "at_0.5")):
            v = op.get(key) or {}
            rows.append({"backbone": backbone, "threshold from": label, "threshold": v.get("threshold"),
                         "precision": v.get("precision"), "recall": v.get("recall"), "f1": v.get("f1")})
    return pd.DataFrame(rows, columns=["backbone", "threshold from", "threshold", "precision", "recall", "f1"]
                        ).set_index(["backbone", "threshold from"])


def gap_table(metrics: dict):
    """pandas DataFrame of :func:`sim_to_real`'s metrics: per backbone and headline score, the score on
    the renders, on the real pictures and the gap (real - renders)."""
    import pandas as pd

    rows = []
    for backbone, m in metrics.get("models", {}).items():
        for name in _HEADLINE:
            r, s = m["renders"].get(name), m["real"].get(name)
            rows.append({"backbone": backbone, "score": name, "renders": r, "real": s,
                         "gap": None if r is None or s is None else s - r})
    return pd.DataFrame(rows, columns=["backbone", "score", "renders", "real", "gap"]).set_index(["backbone", "score"])


def real_examples(cfg: SimToRealConfig, dcfg, metrics: dict, *, score_thresh: float) -> list[tuple[str, np.ndarray]]:
    """``(title, RGB overlay)`` of the first ``cfg.n_examples`` real pictures with each model's
    predictions above ``score_thresh`` (from the results :func:`sim_to_real` wrote), drawn by
    :func:`lab.draw.draw_instances`; empty when the stage was skipped."""
    from ..datasets import coco_image_root, resolve_image
    from ..draw import coco_instances, draw_instances
    from .inference import read_rgb

    if metrics.get("skipped", True):
        return []
    split = metrics["split"]
    js = Path(metrics.get("eval_coco") or Path(cfg.coco_root) / cfg.real_dataset / f"{split}.json")
    coco = read_json(js)
    root = coco_image_root(js, coco)
    images = sorted(coco["images"], key=lambda im: im["id"])[: int(cfg.n_examples)]
    out = []
    for backbone in metrics["models"]:
        results = read_json(results_path(cfg, backbone, split))
        for im in images:
            dts = [r for r in results if r["image_id"] == im["id"] and r["score"] >= score_thresh]
            rgb = read_rgb(resolve_image(im, image_root=root))
            out.append((f"{backbone} on real {split} {Path(im['file_name']).name}: {len(dts)} berries",
                        draw_instances(rgb, coco_instances(dts))))
    return out


# ----------------------------------------------------------------------------- CLI

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, help="trained model folder (model_final.pth + config.yaml)")
    parser.add_argument("--coco", required=True, help="a converted COCO split, e.g. data/coco/sdi/val.json")
    parser.add_argument("--images", help="image root file_name is relative to (default: the split's info.image_root)")
    parser.add_argument("--out", required=True, help="metrics JSON to write")
    parser.add_argument("--results", help="also write the COCO results (predictions) here")
    parser.add_argument("--max-images", type=int, default=0, help="only the first N images (default: all)")


def main(args: argparse.Namespace) -> int:
    from ..params import load_config
    from .config import DetectionConfig

    cfg = load_config(DetectionConfig, None, section="detection")
    try:
        metrics, results = evaluate_model(args.model, args.coco, cfg=cfg, image_root=args.images,
                                          max_images=args.max_images, progress=sys.stderr.isatty())
    except (FileNotFoundError, ValueError) as exc:
        print(f"evaluate: error: {exc}", file=sys.stderr)
        return 1
    write_json(args.out, metrics)
    if args.results:
        write_json(args.results, results, indent=None)
    for name, v in headline(metrics["scores"]).items():
        print(f"{name}: {'-' if v is None else f'{v:.2f}'}")
    print(f"{metrics['backbone']} trained on {metrics['trained_on']}, {metrics['n_eval_images']} images of "
          f"{args.coco}: wrote {args.out}")
    print(f"test-time size {metrics['input_size_test'][0]} px short edge (max {metrics['input_size_test'][1]}, from "
          f"{metrics['input_size_from']}): {metrics['seconds_per_image']:.2f} s per picture "
          f"({metrics['cpu_seconds_per_image']:.2f} CPU s; the model {metrics['infer_ms_per_image']:.0f} ms median)")
    return 0

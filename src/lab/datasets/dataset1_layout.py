"""P1's Dataset-1 layout (real Dyson or synthetic): one reader of a sample's files.

Per sample ``<stem>_rgb.png``, ``<stem>_rdepth.npy`` (uint16 mm), ``<stem>_label.npy``
(col 0 berry id, col 1 weight g, cols 5-6 the marked pixel), ``<stem>.json`` (Detectron-2
dict), and, for the synthetic set, ``<stem>_truth.json`` (camera and per-berry truth).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..camera import DISTORTION_KEYS, PINHOLE_KEYS, CameraModel, as_camera
from ..io import read_rgb
from .archive import is_junk
from .records import (AnnotationError, LoadResult, parse_json, split_from, locate_record, remap_file_name,
                      validate_record)

__all__ = [
    "Dataset1Sample",
    "dataset1_stems",
    "sample_stem",
    "STEM_SUFFIXES",
    "read_dataset1_sample",
    "load_dyson",
    "read_depth",
    "read_label",
]


@dataclass
class Dataset1Sample:
    """One Dataset-1 sample as read from disk.

    stem : the file stem; rgb : (H, W, 3) uint8 or None (not read); depth : (H, W) uint16, mm,
    0 = hole; camera : the intrinsics the sample was taken (or rendered) with; annotations :
    the Detectron-2 annotation list of ``<stem>.json``; image_id, height, width : from that
    JSON (height/width default to the depth map's); weights : {berry_id: g} from
    ``label.npy`` (col 1 by col 0), else from the truth; truth : {berry_id: dict} from
    ``<stem>_truth.json`` (empty without one); paths : the files read, by role
    (``depth``, ``annotation``, and ``rgb``, ``label``, ``truth`` where present).
    """

    stem: str
    rgb: np.ndarray | None
    depth: np.ndarray
    camera: CameraModel
    annotations: list[dict]
    image_id: Any
    height: int
    width: int
    weights: dict[int, float]
    truth: dict[int, dict]
    paths: dict[str, Path] = field(default_factory=dict)


#: the endings a Dataset-1 sample's image may be named by (file name, COCO ``file_name``,
#: predictions key), stripped by :func:`sample_stem`; the first that matches
STEM_SUFFIXES = ("_rgb.png", ".png", ".json")


def sample_stem(name: str | os.PathLike) -> str:
    """The Dataset-1 stem a file name or path names: its last part less one of :data:`STEM_SUFFIXES`.

    >>> sample_stem("images/test/0007_rgb.png"), sample_stem("0007.json"), sample_stem("0007")
    ('0007', '0007', '0007')
    """
    stem = Path(str(name)).name
    for suf in STEM_SUFFIXES:
        if stem.endswith(suf):
            return stem[: -len(suf)]
    return stem


def dataset1_stems(root: str | os.PathLike) -> list[str]:
    """Sample stems of a Dataset-1 folder (those with a ``<stem>_rdepth.npy``), sorted.

    Raises FileNotFoundError naming the folder when it is missing or holds no sample.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such Dataset-1 folder (run the synth stage first)")
    stems = sorted(p.name[: -len("_rdepth.npy")] for p in root.glob("*_rdepth.npy") if not is_junk(p.name))
    if not stems:
        raise FileNotFoundError(f"{root}: no <stem>_rdepth.npy files (not a Dataset-1 folder)")
    return stems


def _truth_berries(truth: dict) -> dict[int, dict]:
    """Per-berry truth keyed by berry id, from a list or a dict under ``berries``."""
    b = truth.get("berries", truth.get("strawberries", []))
    if isinstance(b, dict):
        return {int(k): dict(v) for k, v in b.items()}
    return {int(item.get("berry_id", item.get("id", i))): dict(item) for i, item in enumerate(b)}


def _truth_camera_spec(truth: dict) -> dict | None:
    """The intrinsics held in a ``_truth.json``, as a mapping :func:`lab.camera.as_camera` reads.

    Layouts: ``camera`` / ``intrinsics`` holding fx fy cx cy [width height] or K (or nesting
    ``intrinsics``), a top-level ``K`` matrix, or top-level fx fy cx cy. None when absent.
    """
    for key in ("intrinsics", "camera"):
        d = truth.get(key)
        if isinstance(d, dict) and isinstance(d.get("intrinsics"), dict):
            d = {**d, **d["intrinsics"]}
        if isinstance(d, dict) and "K" in d:
            return d
        if isinstance(d, dict) and all(k in d for k in ("fx", "fy", "cx", "cy")):
            return {k: d[k] for k in PINHOLE_KEYS + DISTORTION_KEYS if k in d}
    if isinstance(truth.get("K"), list):
        return {k: truth[k] for k in ("K", "dist", "image_size", "width", "height") if k in truth}
    if all(k in truth for k in ("fx", "fy", "cx", "cy")):
        return {k: truth[k] for k in PINHOLE_KEYS + DISTORTION_KEYS if k in truth}
    return None


def _sample_camera(truth: dict, camera, *, truth_path: Path, image_size: tuple[int, int]) -> CameraModel:
    spec = _truth_camera_spec(truth)
    where = truth_path if truth else truth_path.with_name(truth_path.name.replace("_truth.json", "_rdepth.npy"))
    if spec is None:
        if camera is None:
            raise ValueError(f"{where}: no camera intrinsics (fx, fy, cx, cy) in the truth file and no camera given")
        if not hasattr(camera, "keys"):
            return as_camera(camera)
        spec = camera  # a params mapping: the image size, where it gives none, is the sample's
    spec = dict(spec)
    if "K" in spec:
        spec.setdefault("image_size", image_size)
    else:
        spec.setdefault("width", image_size[0])
        spec.setdefault("height", image_size[1])
    try:
        return as_camera(spec)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{truth_path}: bad camera intrinsics ({exc})") from exc


def read_dataset1_sample(root: str | os.PathLike, stem: str, *, camera=None, rgb: bool = True) -> Dataset1Sample:
    """Read one Dataset-1 sample ``<root>/<stem>_*`` -- the one reader of this layout.

    camera : intrinsics used when ``<stem>_truth.json`` holds none (a params mapping
    fx fy cx cy [width height] -- the sample's size where absent --, a
    :class:`~lab.camera.CameraModel`, or a camera.json path);
    a sample with neither is an error naming the file. rgb : read the image (False: None).
    Bad files raise naming the file (depth not (H, W) uint16 mm, a label without 7 columns,
    a missing annotation JSON or image).
    """
    d = Path(root)
    dpath, jpath = d / f"{stem}_rdepth.npy", d / f"{stem}.json"
    tpath, lpath = d / f"{stem}_truth.json", d / f"{stem}_label.npy"
    depth = read_depth(dpath)
    if not jpath.is_file():
        raise FileNotFoundError(f"{jpath}: annotation JSON missing")
    ann = parse_json(str(jpath), jpath.read_bytes())
    paths = {"depth": dpath, "annotation": jpath}
    truth = {}
    if tpath.is_file():
        truth = parse_json(str(tpath), tpath.read_bytes())
        paths["truth"] = tpath
    weights: dict[int, float] = {}
    if lpath.is_file():
        weights = {int(r[0]): float(r[1]) for r in read_label(lpath)}
        paths["label"] = lpath
    tb = _truth_berries(truth)
    if not weights:
        weights = {k: float(v["weight_g"]) for k, v in tb.items() if "weight_g" in v}
    img = None
    if rgb:
        fname = str(ann.get("file_name") or f"{stem}_rgb.png")
        ipath = Path(fname) if os.path.isabs(fname) else d / fname
        if not ipath.is_file():
            ipath = d / f"{stem}_rgb.png"
        if not ipath.is_file():
            raise FileNotFoundError(f"{ipath}: RGB image missing")
        img = read_rgb(ipath)
        paths["rgb"] = ipath
    height, width = int(ann.get("height", depth.shape[0])), int(ann.get("width", depth.shape[1]))
    return Dataset1Sample(
        stem=stem,
        rgb=img,
        depth=depth,
        camera=_sample_camera(truth, camera, truth_path=tpath, image_size=(width, height)),
        annotations=list(ann.get("annotations", [])),
        image_id=ann.get("image_id"),
        height=height,
        width=width,
        weights=weights,
        truth=tb,
        paths=paths,
    )

def load_dyson(root: str | os.PathLike, *, skip_bad: bool = False) -> LoadResult:
    """Read P1's Dataset-1 layout (real or synthetic) under ``root`` (searched recursively).

    A sample is a ``<stem>_rgb.png`` with its ``<stem>.json`` annotation; its side files
    (``<stem>_rdepth.npy``, ``<stem>_label.npy``, ``<stem>_truth.json``, ...) are
    recorded as ``depth_file``, ``label_file``, ``truth_file`` when present. Each
    annotation gets ``weight_g`` from ``label.npy`` (column 1) matched on ``berry_id``
    (column 0). ``file_name`` is resolved relative to the JSON's folder (an absolute
    name is remapped by its base name).
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: Dataset-1 root not found")
    result = LoadResult()
    for f in sorted(root.rglob("*")):
        if is_junk(f.relative_to(root).as_posix()) and f.is_file():
            result.junk.append(f.relative_to(root).as_posix())
    for rgb in sorted(p for p in root.rglob("*_rgb.png") if not is_junk(p.relative_to(root).as_posix())):
        stem = sample_stem(rgb.name)
        ann_file = rgb.with_name(f"{stem}.json")
        try:
            if not ann_file.exists():
                raise AnnotationError(rgb, f"no annotation file {ann_file.name} next to the image")
            rec = validate_record(parse_json(str(ann_file), ann_file.read_bytes()), name=str(ann_file))
            path, exists = remap_file_name(str(rec["file_name"]), candidates=[ann_file.parent])
            if not exists:
                path = rgb
            label = rgb.with_name(f"{stem}_label.npy")
            weights = {}
            if label.exists():
                try:
                    rows = read_label(label)
                except ValueError as exc:
                    raise AnnotationError(label, f"unreadable berry label ({exc})") from exc
                weights = {int(r[0]): float(r[1]) for r in rows}
        except AnnotationError as exc:
            if not skip_bad:
                raise
            result.skipped.append((exc.path, exc.problem))
            continue
        locate_record(rec, path=path, available=True, source=str(ann_file),
                      split=split_from(str(rgb.relative_to(root))), group=stem)
        for key, suffix in (("depth_file", "_rdepth.npy"), ("label_file", "_label.npy"),
                            ("truth_file", "_truth.json"), ("bgremoved_file", "_bgremoved.png"),
                            ("pc_file", "_pc.ply")):
            side = rgb.with_name(stem + suffix)
            if side.exists():
                rec[key] = str(side)
        for ann in rec["annotations"]:
            if "berry_id" in ann and int(ann["berry_id"]) in weights:
                ann["weight_g"] = weights[int(ann["berry_id"])]
        result.records.append(rec)
    return result



def read_depth(path: str | os.PathLike) -> np.ndarray:
    """Read ``<stem>_rdepth.npy``: depth : (H, W) uint16, mm, 0 = hole."""
    depth = np.load(path, allow_pickle=False)
    if depth.ndim != 2:
        raise ValueError(f"{path}: depth must be 2-D (H, W), got shape {depth.shape}")
    if depth.dtype != np.uint16:
        if np.issubdtype(depth.dtype, np.floating) or depth.min() < 0 or depth.max() > 65535:
            raise ValueError(f"{path}: depth must be uint16 millimetres, got {depth.dtype}")
        depth = depth.astype(np.uint16)
    return depth


def read_label(path: str | os.PathLike) -> np.ndarray:
    """Read ``<stem>_label.npy``: (N, 7) float, one row per berry (col 0 id, col 1 weight g,
    cols 5-6 the marked x, y pixel)."""
    rows = np.load(path, allow_pickle=False)
    rows = np.atleast_2d(np.asarray(rows, dtype=float))
    if rows.size == 0:
        return rows.reshape(0, 7)
    if rows.ndim != 2 or rows.shape[1] != 7:
        raise ValueError(f"{path}: label must have 7 columns (one row per berry), got shape {rows.shape}")
    return rows



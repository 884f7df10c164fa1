"""Dataset dicts: the record type every loader returns, its validation, file-name remapping."""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from .. import schema

__all__ = ["AnnotationError", "LoadResult", "SPLITS", "parse_record", "validate_record", "remap_file_name",
           "candidate_paths", "locate_record", "LIGHT_SUFFIX", "parse_json", "split_from"]

#: split names of StrawDI_Db1 (2,800 / 100 / 200 images)
SPLITS: tuple[str, ...] = ("train", "val", "test")
_N_KEYPOINT_VALUES = 3 * len(schema.KEYPOINT_NAMES)
LIGHT_SUFFIX = re.compile(r"_(normal|low|high)$")


class AnnotationError(ValueError):
    """A bad annotation file: ``path`` and ``problem`` say which and why."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


@dataclass
class LoadResult:
    """What a loader read.

    records : list of dataset dicts; junk : archive junk entries skipped;
    skipped : (file, problem) of bad files skipped with ``skip_bad=True``;
    missing_images : annotation files whose picture is absent (images not given: a warning);
    label_disagreements : berries whose label level and JSON polygon disagree (not an error).
    """

    records: list[dict] = field(default_factory=list)
    junk: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    #: annotation files whose image is absent, when no image folder was given (a counted warning)
    missing_images: list[str] = field(default_factory=list)
    #: berries whose label-mask level disagrees with their JSON polygon and were kept as the polygon or
    #: dropped (:func:`lab.datasets.attach_label_masks`): {"file", "level", "annotation", "iou", "action"}
    label_disagreements: list[dict] = field(default_factory=list)

    @property
    def n_berries(self) -> int:
        return sum(len(r["annotations"]) for r in self.records)



def parse_json(name: str, raw: bytes) -> dict:
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise AnnotationError(name, f"not valid JSON ({exc})") from exc
    if not isinstance(obj, dict):
        raise AnnotationError(name, f"expected a JSON object (a dataset dict), got {type(obj).__name__}")
    return obj



# ----------------------------------------------------------------------------- records

def parse_record(name: str, raw: bytes) -> dict:
    """One annotation file's bytes -> its dataset dict, unchanged, after :func:`validate_record`
    (raises :class:`AnnotationError` naming ``name``)."""
    obj = parse_json(name, raw)
    validate_record(obj, name=name)
    return obj


def validate_record(obj: dict, *, name: str = "<record>") -> dict:
    """Check one dataset dict and return a normalised copy; see :func:`_validate_record`."""
    try:
        return _validate_record(obj, name=name)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, AnnotationError):
            raise
        raise AnnotationError(name, f"malformed value ({exc})") from exc


def _validate_record(obj: dict, *, name: str) -> dict:
    """Check one dataset dict and return a normalised copy (boxes XYXY, floats).

    Raises :class:`AnnotationError` (naming ``name``) for: missing keys, a key-point list
    whose length is not 15, a polygon with fewer than 3 points, a box with x1 < x0 or
    y1 < y0, an unknown ``category_id`` or ``bbox_mode``.
    """
    for key in ("file_name", "height", "width", "annotations"):
        if key not in obj:
            raise AnnotationError(name, f"missing key '{key}'")
    rec = dict(obj)
    rec["height"], rec["width"] = int(obj["height"]), int(obj["width"])
    anns = []
    for i, ann in enumerate(obj["annotations"]):
        where = f"annotation {i}"
        for key in ("bbox", "category_id", "keypoints", "segmentation"):
            if key not in ann:
                raise AnnotationError(name, f"{where}: missing key '{key}'")
        kp = [float(v) for v in ann["keypoints"]]
        if len(kp) != _N_KEYPOINT_VALUES:
            raise AnnotationError(name, f"{where}: {len(kp)} key-point values, expected {_N_KEYPOINT_VALUES} "
                                        f"({len(schema.KEYPOINT_NAMES)} points x, y, v)")
        if any(v not in (0.0, 1.0, 2.0) for v in kp[2::3]):
            raise AnnotationError(name, f"{where}: key-point visibility not in {{0, 1, 2}}: {kp[2::3]}")
        box = [float(v) for v in ann["bbox"]]
        if len(box) != 4:
            raise AnnotationError(name, f"{where}: bbox has {len(box)} numbers, expected 4")
        mode = int(ann.get("bbox_mode", 0))
        if mode == 1:  # XYWH_ABS
            if box[2] < 0 or box[3] < 0:
                raise AnnotationError(name, f"{where}: bbox {box} has a negative width or height")
            box = [box[0], box[1], box[0] + box[2], box[1] + box[3]]
        elif mode != 0:
            raise AnnotationError(name, f"{where}: bbox_mode {mode} not supported (0 = XYXY_ABS, 1 = XYWH_ABS)")
        if box[2] < box[0]:
            raise AnnotationError(name, f"{where}: bbox {box} has x1 < x0")
        if box[3] < box[1]:
            raise AnnotationError(name, f"{where}: bbox {box} has y1 < y0")
        seg = ann["segmentation"]
        if not isinstance(seg, list) or not seg:
            raise AnnotationError(name, f"{where}: segmentation must be a non-empty list of polygons")
        polys = []
        for j, poly in enumerate(seg):
            if not isinstance(poly, list) or len(poly) % 2:
                raise AnnotationError(name, f"{where}: polygon {j} is not a flat list of x, y pairs")
            if len(poly) < 6:
                raise AnnotationError(name, f"{where}: polygon {j} has {len(poly) // 2} points, needs at least 3")
            polys.append([float(v) for v in poly])
        cat = ann["category_id"]
        if cat not in range(len(schema.CLASSES)):
            raise AnnotationError(name, f"{where}: category_id {cat!r} not in 0..{len(schema.CLASSES) - 1} "
                                        f"({', '.join(schema.CLASSES)})")
        out = dict(ann)
        out.update(bbox=box, bbox_mode=0, segmentation=polys, category_id=int(cat), keypoints=kp)
        anns.append(out)
    rec["annotations"] = anns
    return rec


def remap_file_name(file_name: str, *, candidates: list[Path]) -> tuple[Path, bool]:
    """Map an annotation's ``file_name`` onto local roots; return ``(path, exists)``.

    A relative name is tried under each root of ``candidates``; an absolute one (the
    authors' machine) by its tail: ``<split>/img/N.png``, ``img/N.png``, then ``N.png``.
    The first existing path wins; if none exists, the first candidate is returned.

    >>> remap_file_name("/data/x/StrawDI_Db1/test/img/223.png", candidates=[Path("root")])
    (PosixPath('root/test/img/223.png'), False)
    """
    fn = PurePosixPath(file_name.replace("\\", "/"))
    if fn.is_absolute() and Path(file_name).exists():
        return Path(file_name), True
    tried = candidate_paths(file_name, candidates=candidates)
    for p in tried:
        if p.exists():
            return p, True
    return tried[0], False


def candidate_paths(file_name: str, *, candidates: list[Path]) -> list[Path]:
    """Every local path :func:`remap_file_name` tries for ``file_name``, in order (for error messages).

    >>> [p.as_posix() for p in candidate_paths("/a/b/test/img/1.png", candidates=[Path("r")])]
    ['r/test/img/1.png', 'r/img/1.png', 'r/1.png']
    """
    fn = PurePosixPath(file_name.replace("\\", "/"))
    if fn.is_absolute():
        parts = fn.parts
        tails = [PurePosixPath(*parts[i:]) for i in range(max(1, len(parts) - 3), len(parts))]
    else:
        tails = [fn, PurePosixPath(fn.name)] if len(fn.parts) > 1 else [fn]
    return [Path(root) / tail for tail in tails for root in candidates]


def split_from(*names: str) -> str | None:
    for name in names:
        for part in reversed(PurePosixPath(name.replace("\\", "/")).parts[:-1]):
            if part in SPLITS:
                return part
    return None




def locate_record(rec: dict, *, path: Path, available: bool, source: str, split: str | None, group: str) -> dict:
    """Record where a loaded annotation's picture is: the layout readers' common tail.

    ``file_name`` becomes the resolved ``path`` (the annotation's own name is kept as
    ``original_file_name``); ``image_available``, ``source`` (the annotation file),
    ``split`` and ``group`` (the picture a record belongs to, for seeded splits) are set.
    """
    rec["original_file_name"] = rec["file_name"]
    rec["file_name"] = str(path)
    rec["image_available"] = bool(available)
    rec["source"] = source
    rec["split"] = split
    rec["group"] = group
    return rec

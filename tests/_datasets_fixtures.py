"""Tiny hand-built data sets in the real on-disk layouts (for tests and the notebook check).

Each berry is a square ``[x, x + s] x [y, y + s]`` (polygon area s * s) with key-points
picking point above the box (outside it: growing must catch it), top on the upper
edge, bottom on the lower edge, grasps on the sides.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import cv2
import numpy as np

__all__ = ["berry", "make_dyson", "make_dataset2", "make_strawdi", "REAL_BERRIES", "make_strawdi_root"]

AUTHORS = "/data/picking_point/StrawDI_Db1"


def berry(x: float, y: float, s: float, *, cat: int = 0, vis: int = 2, berry_id: int | None = None) -> dict:
    """One annotation (Detectron-2 dict) of an s x s square berry at (x, y)."""
    kp = [x + s / 2, y - 4, vis, x + s / 2, y, vis, x + s / 2, y + s, vis, x, y + s / 2, 1, x + s, y + s / 2, vis]
    ann = {"bbox": [x, y, x + s, y + s], "bbox_mode": 0,
           "segmentation": [[x, y, x + s, y, x + s, y + s, x, y + s]],
           "category_id": cat, "keypoints": [float(v) for v in kp]}
    if berry_id is not None:
        ann["berry_id"] = berry_id
    return ann


def _image(path: Path, w: int, h: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))


def make_dyson(root: str | Path, *, n: int = 4, w: int = 64, h: int = 48) -> Path:
    """P1 Dataset-1 layout: n samples, 2 berries each (one pluckable, one unpluckable)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        stem = f"{i:04d}"
        _image(root / f"{stem}_rgb.png", w, h, i)
        _image(root / f"{stem}_bgremoved.png", w, h, i + 100)
        _image(root / f"{stem}_odepth.png", w, h, i + 200)
        np.save(root / f"{stem}_rdepth.npy", np.full((h, w), 400 + i, np.uint16))
        (root / f"{stem}_pc.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
        anns = [berry(10, 10, 12, cat=0, berry_id=1), berry(35, 20, 10, cat=1, berry_id=2)]
        label = np.array([[1, 20.0 + i, 0, 0, 0, 16, 16], [2, 8.5, 0, 0, 0, 40, 25]], float)
        np.save(root / f"{stem}_label.npy", label)
        rec = {"file_name": f"{stem}_rgb.png", "image_id": i, "height": h, "width": w, "annotations": anns}
        (root / f"{stem}.json").write_text(json.dumps(rec))
        (root / f"{stem}_truth.json").write_text(json.dumps({"berries": []}))
    (root / ".DS_Store").write_bytes(b"\0junk")
    return root


def make_dataset2(root: str | Path, *, n: int = 3, w: int = 80, h: int = 60) -> Path:
    """Semi-synthetic Dataset-2 layout: n pictures x 3 lights, img/<id>_<light>.png + json/."""
    root = Path(root)
    for i in range(n):
        for light in ("normal", "low", "high"):
            stem = f"{100 + i}_{light}"
            _image(root / "img" / f"{stem}.png", w, h, i)
            rec = {"file_name": f"img/{stem}.png", "image_id": i, "height": h, "width": w, "illumination": light,
                   "annotations": [berry(5, 10, 20, cat=1), berry(40, 20, 15, cat=0 if i else 1, vis=1)]}
            (root / "json").mkdir(parents=True, exist_ok=True)
            (root / "json" / f"{stem}.json").write_text(json.dumps(rec))
    (root / "index.json").write_text(json.dumps({"images": []}))  # the generator's side file
    return root


def make_strawdi(images: str | Path, annotations: str | Path, *, per_split: dict | None = None,
                 w: int = 60, h: int = 45) -> tuple[Path, Path]:
    """Real StrawDI layout: ``images/<split>/{img,label}/N.png`` and
    ``annotations/<split>/json/N.json`` whose file_name is the authors' absolute path."""
    images, annotations = Path(images), Path(annotations)
    per_split = per_split or {"train": 3, "val": 1, "test": 2}
    k = 0
    for split, n in per_split.items():
        for _ in range(n):
            k += 1
            _image(images / split / "img" / f"{k}.png", w, h, k)
            mask = np.zeros((h, w), np.uint8)
            mask[10:22, 10:22] = 1
            mask[20:30, 35:45] = 2
            (images / split / "label").mkdir(parents=True, exist_ok=True)
            assert cv2.imwrite(str(images / split / "label" / f"{k}.png"), mask)
            rec = {"file_name": f"{AUTHORS}/{split}/img/{k}.png", "image_id": k, "height": h, "width": w,
                   "annotations": [berry(10, 10, 12, cat=0), berry(35, 20, 10, cat=1)]}
            (annotations / split / "json").mkdir(parents=True, exist_ok=True)
            (annotations / split / "json" / f"{k}.json").write_text(json.dumps(rec))
    return images, annotations


#: the berries of every :func:`make_strawdi_root` picture, as their label masks draw them:
#: (x, y, s) of an s x s square at level k + 1; berry 0 has a 4 x 4 hole, berry 1 touches the
#: left edge (its JSON box starts at -1), berry 2 is small (64 px)
REAL_BERRIES = [(14, 12, 18), (0, 30, 12), (50, 40, 8)]
REAL_HOLE = (slice(18, 22), slice(20, 24))


def _real_annotation(x: int, y: int, s: int, cat: int) -> dict:
    """A berry as the imanlab JSONs have it: polygon 1 px up-left of the label mask, box from
    the picking point (its top edge) to the berry, 1 px up-left too."""
    ann = berry(x, y, s, cat=cat)
    ann["segmentation"] = [[v - 1 for v in ann["segmentation"][0]]]
    ann["bbox"] = [x - 1, y - 5, x + s - 1, y + s - 1]
    return ann


def make_strawdi_root(root: str | Path, *, per_split: dict | None = None, zipped: tuple = ("test",),
                      pictures: bool = True, w: int = 80, h: int = 60) -> Path:
    """A real StrawDI_Db1 root as the issue describes it: ``<split>/img/N.png``, ``<split>/label/N.png``
    (level k + 1 = annotation k, :data:`REAL_BERRIES`, one with a hole) and the imanlab JSONs, as
    ``<split>.zip`` (members ``<split>/json/N.json``, plus ``__MACOSX`` junk) for the splits in
    ``zipped``, else ``<split>/json/N.json``; ``file_name`` the authors' absolute path."""
    root = Path(root)
    per_split = per_split or {"val": 2, "test": 1}
    k = 0
    for split, n in per_split.items():
        members = {}
        for _ in range(n):
            k += 1
            if pictures:
                _image(root / split / "img" / f"{k}.png", w, h, k)
                mask = np.zeros((h, w), np.uint8)
                for level, (x, y, s) in enumerate(REAL_BERRIES, start=1):
                    mask[y:y + s, x:x + s] = level
                mask[REAL_HOLE] = 0
                (root / split / "label").mkdir(parents=True, exist_ok=True)
                assert cv2.imwrite(str(root / split / "label" / f"{k}.png"), mask)
            rec = {"file_name": f"{AUTHORS}/{split}/img/{k}.png", "image_id": k, "height": h, "width": w,
                   "annotations": [_real_annotation(x, y, s, cat=i % 2) for i, (x, y, s) in enumerate(REAL_BERRIES)]}
            members[f"{split}/json/{k}.json"] = json.dumps(rec)
        if split in zipped:
            root.mkdir(parents=True, exist_ok=True)
            with zipfile.ZipFile(root / f"{split}.zip", "w") as zf:
                for name, text in members.items():
                    zf.writestr(name, text)
                zf.writestr(f"__MACOSX/{split}/json/._1.json", b"\0\0junk")
        else:
            for name, text in members.items():
                (root / name).parent.mkdir(parents=True, exist_ok=True)
                (root / name).write_text(text)
    return root

"""Frame sources of the picking loop: a Dataset-1 folder (read through :mod:`lab.datasets`),
a plain folder of pictures, or a live camera."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from ..camera import CameraModel
from ..datasets import dataset1_stems, read_dataset1_sample
from ..io import read_rgb

__all__ = ["Frame", "iter_frames", "iter_camera_frames", "frame_source"]

_PICTURE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass
class Frame:
    """stem; rgb : (H, W, 3) uint8 RGB; depth : (H, W) uint16 mm or None; path : the RGB file
    (or ``camera:N``); annotations : the Detectron-2 list of a Dataset-1 sample, or None."""

    stem: str
    rgb: np.ndarray
    depth: Optional[np.ndarray]
    path: Path
    annotations: Optional[list] = None


def _frame_stem(path: Path) -> str:
    name = path.stem
    return name[: -len("_rgb")] if name.endswith("_rgb") else name


def _dataset1_frames(folder: Path, camera: CameraModel) -> Iterator[Frame]:
    for stem in dataset1_stems(folder):
        s = read_dataset1_sample(folder, stem, camera=camera, rgb=True)
        if s.depth.shape != s.rgb.shape[:2]:
            raise ValueError(f"{s.paths['depth']}: depth shape {s.depth.shape} does not match image {s.rgb.shape[:2]}")
        yield Frame(stem=stem, rgb=s.rgb, depth=s.depth, path=Path(s.paths["rgb"]), annotations=list(s.annotations))


def _picture_frames(folder: Path) -> Iterator[Frame]:
    files = sorted(folder.glob("*_rgb.png"))
    if not files:
        files = sorted(p for p in folder.iterdir()
                       if p.suffix.lower() in _PICTURE_SUFFIXES and not p.name.startswith("."))
    for path in files:
        yield Frame(stem=_frame_stem(path), rgb=read_rgb(path), depth=None, path=path)


def iter_frames(folder: str | os.PathLike, *, camera: CameraModel) -> Iterator[Frame]:
    """Frames of a folder in sorted order.

    A folder holding ``<stem>_rdepth.npy`` files is a Dataset-1 folder: each sample is read
    by :func:`lab.datasets.read_dataset1_sample` (RGB, depth (H, W) uint16 mm, annotations;
    ``camera`` is the intrinsics for a sample without its own). Any other folder is a
    folder of pictures, RGB only: its ``*_rgb.png``, else every ``*.png`` / ``*.jpg``.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: frames folder not found")
    if any(folder.glob("*_rdepth.npy")):
        return _dataset1_frames(folder, camera)
    return _picture_frames(folder)


def iter_camera_frames(index: int, *, max_frames: int | None = None, capture_factory=None) -> Iterator[Frame]:
    """Frames from a live camera (OpenCV device ``index``), RGB only, until it stops or
    ``max_frames`` were read. ``capture_factory`` (None: ``cv2.VideoCapture``) is a seam
    for tests and for other drivers; it must return an object with ``isOpened``, ``read``
    and ``release`` as OpenCV's.
    """
    import cv2

    cap = (capture_factory or cv2.VideoCapture)(int(index))
    if not cap.isOpened():
        raise RuntimeError(f"camera {index}: cannot be opened (is it connected, is another program using it?)")
    try:
        n = 0
        while max_frames is None or n < max_frames:
            ok, bgr = cap.read()
            if not ok or bgr is None:
                break
            yield Frame(stem=f"camera{index}_{n:06d}", rgb=bgr[:, :, ::-1].copy(), depth=None,
                        path=Path(f"camera:{index}"))
            n += 1
    finally:
        cap.release()


def frame_source(frames: str | int | os.PathLike, *, camera: CameraModel,
                 max_frames: int | None = None) -> Iterator[Frame]:
    """``frames`` as a folder (:func:`iter_frames`) or a camera: an int or ``"camera:N"``."""
    text = str(frames)
    if isinstance(frames, int) or text.isdigit() or text.startswith("camera:"):
        return iter_camera_frames(int(text.removeprefix("camera:")), max_frames=max_frames)
    return iter_frames(frames, camera=camera)

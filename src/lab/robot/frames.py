"""Frame sources of the picking loop: a Dataset-1 folder (read through :mod:`lab.datasets`),
a plain folder of pictures, or a live camera."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from ..camera import CameraModel
from ..datasets import dataset1_stems, read_dataset1_sample
from ..io import read_rgb

__all__ = ["Frame", "iter_frames", "iter_camera_frames", "frame_source"]

log = logging.getLogger(__name__)

#: what reading a corrupt or truncated frame file raises (numpy, OpenCV / PIL, JSON)
_UNREADABLE = (ValueError, OSError, EOFError, KeyError)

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
        try:
            s = read_dataset1_sample(folder, stem, camera=camera, rgb=True)
        except FileNotFoundError:    # a missing file is a broken folder: named, it stops the loop
            raise
        except _UNREADABLE as exc:   # one corrupt frame does not stop a running server
            _skip(folder, stem, exc)
            continue
        if s.depth.shape != s.rgb.shape[:2]:
            log.warning("%s: skipped: depth shape %s does not match image %s", s.paths["depth"], s.depth.shape,
                        s.rgb.shape[:2])
            continue
        yield Frame(stem=stem, rgb=s.rgb, depth=s.depth, path=Path(s.paths["rgb"]), annotations=list(s.annotations))


def _picture_frames(folder: Path) -> Iterator[Frame]:
    files = sorted(folder.glob("*_rgb.png"))
    if not files:
        files = sorted(p for p in folder.iterdir()
                       if p.suffix.lower() in _PICTURE_SUFFIXES and not p.name.startswith("."))
    for path in files:
        try:
            rgb = read_rgb(path)
        except _UNREADABLE as exc:
            log.warning("%s: skipped, cannot be read (%s)", path, str(exc)[:160])
            continue
        yield Frame(stem=_frame_stem(path), rgb=rgb, depth=None, path=path)


def _skip(folder: Path, stem: str, exc: BaseException) -> None:
    """Log a Dataset-1 sample that cannot be read, naming its files (the message may not)."""
    text = str(exc)
    named = str(folder) in text or stem in text
    files = "" if named else f" ({', '.join(sorted(p.name for p in folder.glob(stem + '_*')))[:200]})"
    log.warning("%s/%s%s: skipped, cannot be read: %s", folder, stem, files, text[:160])


def iter_frames(folder: str | os.PathLike, *, camera: CameraModel) -> Iterator[Frame]:
    """Frames of a folder in sorted order.

    A folder holding ``<stem>_rdepth.npy`` files is a Dataset-1 folder: each sample is read
    by :func:`lab.datasets.read_dataset1_sample` (RGB, depth (H, W) uint16 mm, annotations;
    ``camera`` is the intrinsics for a sample without its own). Any other folder is a
    folder of pictures, RGB only: its ``*_rgb.png``, else every ``*.png`` / ``*.jpg``.
    A frame that cannot be read (a truncated file, a depth of another shape) is skipped with
    a warning naming its files; the frames after it are served. A missing file is an error.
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

"""One sample (sample, render, depth model, annotate) and the data set in the P1 Dataset-1 layout."""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np

from ...camera import backproject_depth
from ...io import atomic_dir, to_jsonable
from ...params import to_dict
from ...report import machine_line
from ...schema import CLASSES, KEYPOINT_NAMES, RIPENESS_TO_CLASS
from .annotate import annotate_scene
from .berry import RIPENESS_STAGES
from .config import SynthConfig, camera_model, depth_focal_px
from .depth import depth_holes, depth_noise
from .placement import sample_scene
from .render import render_scene

__all__ = ["SAMPLE_SUFFIXES", "LABEL_COLUMNS", "make_sample", "write_sample", "generate_dataset1"]

#: files written per stem
SAMPLE_SUFFIXES: tuple[str, ...] = (
    "_rgb.png",
    "_rdepth.npy",
    "_bgremoved.png",
    "_odepth.png",
    "_pc.ply",
    "_label.npy",
    ".json",
    "_truth.json",
)

#: columns of ``<stem>_label.npy``
LABEL_COLUMNS: tuple[str, ...] = (
    "berry_id", "weight_g", "class_id", "mask_area_px", "depth_median_mm", "marked_x_px", "marked_y_px",
)

#: keys of the ``synth`` section that say where products go, not what they hold: not
#: recorded in ``index.json`` (so moving the output does not change the data set)
_LOCATION_KEYS = ("out_dir", "metrics")


def make_sample(index: int, cfg: SynthConfig) -> dict:
    """Sample, render and annotate image ``index``; pure (nothing is written).

    The random stream is ``default_rng([seed, index])``, so every image is reproducible
    on its own, whatever the order or the number of workers. Returns rgb (H, W, 3) uint8,
    depth (H, W) uint16 mm, the scene, the annotations and the render.
    """
    rng = np.random.default_rng([int(cfg.seed), int(index)])
    scene = sample_scene(rng, cfg, first_id=index * 100)
    render = render_scene(scene, shading=cfg.shading)
    import cv2

    rgb = cv2.GaussianBlur(render["rgb"].astype(np.float32), (0, 0), 0.6)
    rgb = rgb * 255.0 + rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(cfg.rgb_noise)
    rgb = np.clip(np.round(rgb), 0, 255).astype(np.uint8)
    dn = cfg.depth_noise
    f = depth_focal_px(cfg)
    z = depth_noise(render["z"], rng=rng, subpixel=dn.subpixel, focal_px=f, baseline_m=dn.baseline_m, unit_mm=dn.unit_mm)
    holes = depth_holes(render["z"], rng=rng, noise=dn, focal_px=f, specular=render["spec"])
    depth = np.where(holes, 0.0, np.round(z * 1000.0))
    depth = np.clip(depth, 0, 65535).astype(np.uint16)
    ann = annotate_scene(scene, render, depth, min_visible_px=cfg.min_visible_px,
                         min_visible_fraction=cfg.min_visible_fraction)
    return {"rgb": rgb, "depth": depth, "scene": scene, "annotations": ann, "render": render}


def _write_png(path: Path, rgb: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: could not write PNG")


def write_sample(out_dir: str | os.PathLike, stem: str, sample: dict, cfg: SynthConfig) -> list[Path]:
    """Write one sample in the P1 Dataset-1 layout (see the module docstring); returns the paths."""
    import cv2
    import open3d as o3d

    out_dir = Path(out_dir)
    rgb, depth, scene = sample["rgb"], sample["depth"], sample["scene"]
    H, W = depth.shape
    paths = [out_dir / f"{stem}{s}" for s in SAMPLE_SUFFIXES]
    _write_png(paths[0], rgb)
    np.save(paths[1], depth)
    near = (depth > 0) & (depth <= cfg.clip_m * 1000.0)
    _write_png(paths[2], np.where(near[..., None], rgb, 0).astype(np.uint8))
    lo, hi = cfg.odepth_range_m
    norm = np.clip((depth.astype(float) / 1000.0 - lo) / (hi - lo), 0, 1)
    col = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_JET)  # BGR
    col[depth == 0] = 0
    if not cv2.imwrite(str(paths[3]), col):
        raise OSError(f"{paths[3]}: could not write PNG")
    st = int(cfg.pc_stride)
    sel = np.zeros_like(near)
    sel[::st, ::st] = True
    ys, xs = np.nonzero(near & sel)
    z = depth[ys, xs].astype(float) / 1000.0
    pts = backproject_depth(camera_model(cfg), np.stack([xs, ys], axis=1).astype(float), z)
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(pts)
    pcd.colors = o3d.utility.Vector3dVector(rgb[ys, xs].astype(float) / 255.0)
    if not o3d.io.write_point_cloud(str(paths[4]), pcd, write_ascii=False):
        raise OSError(f"{paths[4]}: could not write PLY")
    ann = sample["annotations"]
    label = np.array([a["label"] for a in ann], dtype=np.float64).reshape(-1, 7)
    np.save(paths[5], label)
    dd = {
        "file_name": paths[0].name,
        "image_id": int(sample.get("image_id", 0)),
        "height": int(H),
        "width": int(W),
        "annotations": [a["annotation"] for a in ann],
    }
    paths[6].write_text(json.dumps(to_jsonable(dd)) + "\n")
    truth = {
        "stem": stem,
        "camera": dataclasses.asdict(cfg.camera),
        "camera_pose": scene.camera_pose_dict(),
        "gravity_in_camera": scene.gravity,
        "n_berries_in_scene": len(scene.berries),
        "berries": [
            {
                "berry_id": a["berry"].berry_id,
                "ripeness": a["berry"].ripeness,
                "category_id": RIPENESS_TO_CLASS[a["berry"].ripeness],
                "class_name": CLASSES[RIPENESS_TO_CLASS[a["berry"].ripeness]],
                "volume_cm3": a["berry"].volume_cm3,
                "density_g_cm3": a["berry"].density,
                "weight_g": a["berry"].weight_g,
                "length_mm": a["berry"].length * 1e3,
                "diameter_mm": 2 * a["berry"].radius * 1e3,
                "shape_a": a["berry"].a,
                "shape_b": a["berry"].b,
                "top_m": a["berry"].top,
                "axis": a["berry"].axis,
                "centroid_m": a["berry"].centroid,
                "distance_m": float(np.linalg.norm(a["berry"].centroid)),
                "depth_m": float(a["berry"].centroid[2]),
                "keypoints_3d_m": a["keypoints_3d"],
                "visible_fraction": a["visible_fraction"],
            }
            for a in ann
        ],
    }
    paths[7].write_text(json.dumps(to_jsonable(truth), indent=1) + "\n")
    return paths


def generate_dataset1(cfg: SynthConfig, *, progress: bool = True) -> dict:
    """Generate Synthetic Dataset-1 (``cfg.n_images`` images) into ``cfg.out_dir`` (replaced
    atomically) and return a summary.

    cfg : the ``synth`` section (``dataclasses.replace`` it to change the seed, the size or
    the folder); progress : show a progress bar. The summary holds n_images, n_berries, per-class and per-stage
    counts, seconds per image, and the per-berry truth table (``berries``: list of dicts).
    """
    from tqdm.auto import tqdm

    n = int(cfg.n_images)
    out_dir = cfg.out_dir
    if n < 1:
        raise ValueError(f"n_images must be >= 1, got {n}")
    stems, rows = [], []
    n_scene_berries = 0
    t0 = time.perf_counter()
    with atomic_dir(out_dir) as tmp:
        for i in tqdm(range(n), desc="synth dataset1", disable=not progress):
            stem = f"{i:05d}"
            sample = make_sample(i, cfg)
            sample["image_id"] = i
            write_sample(tmp, stem, sample, cfg)
            stems.append(stem)
            n_scene_berries += len(sample["scene"].berries)
            for a in sample["annotations"]:
                b = a["berry"]
                kv = a["annotation"]["keypoints"][2::3]
                rows.append({
                    "stem": stem, "berry_id": b.berry_id, "ripeness": b.ripeness,
                    "category_id": RIPENESS_TO_CLASS[b.ripeness], "volume_cm3": b.volume_cm3,
                    "density_g_cm3": b.density, "weight_g": b.weight_g, "length_mm": b.length * 1e3,
                    "diameter_mm": 2e3 * b.radius, "depth_m": float(b.centroid[2]),
                    "visible_fraction": a["visible_fraction"], "mask_px": a["label"][3],
                    **{f"v_{name}": int(v) for name, v in zip(KEYPOINT_NAMES, kv)},
                })
        elapsed = time.perf_counter() - t0
        index = {
            "generator": "lab.synth.dataset1.generate_dataset1",
            "layout": "P1 Dataset-1",
            "suffixes": list(SAMPLE_SUFFIXES),
            "label_columns": list(LABEL_COLUMNS),
            "stems": stems,
            "n_images": n,
            "n_berries": len(rows),
            "params": {k: v for k, v in to_dict(cfg).items() if k not in _LOCATION_KEYS},
        }
        (Path(tmp) / "index.json").write_text(json.dumps(to_jsonable(index), indent=1) + "\n")
    per_class = {c: sum(r["category_id"] == i for r in rows) for i, c in enumerate(CLASSES)}
    per_stage = {s: sum(r["ripeness"] == s for r in rows) for s in RIPENESS_STAGES}
    return {
        "out_dir": str(out_dir),
        "n_images": n,
        "n_berries": len(rows),
        "n_berries_in_scenes": n_scene_berries,
        "n_berries_per_class": per_class,
        "n_berries_per_stage": per_stage,
        "seconds": elapsed,
        "s_per_image": elapsed / n,
        "machine": machine_line(),
        "berries": rows,
    }

"""``python -m lab detect``: run a trained model on one RGB(-D) image, write the instances (and an overlay)."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from ..io import atomic_path, write_json
from .inference import draw_predictions, load_predictor, predict_instances, read_rgb

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, help="trained model directory (config.yaml + model_final.pth)")
    parser.add_argument("--rgb", required=True, help="RGB image (png/jpg)")
    parser.add_argument("--depth", help="aligned depth map .npy, (H, W) uint16 mm, same size as the image")
    parser.add_argument("--camera", help="camera.json (K, dist, image_size); needed with --depth")
    parser.add_argument("--out", required=True, help="result JSON to write")
    parser.add_argument("--overlay", help="overlay PNG to write")


def main(args: argparse.Namespace) -> int:
    import cv2

    from ..camera import load_camera

    try:
        rgb = read_rgb(args.rgb)
        depth = camera = None
        if args.depth:
            if not args.camera:
                raise ValueError("--depth needs --camera (the intrinsics to back-project with)")
            try:
                depth = np.load(args.depth)
            except Exception as exc:
                raise ValueError(f"{args.depth}: cannot read the depth map ({exc})") from exc
            if depth.ndim != 2 or depth.shape != rgb.shape[:2]:
                raise ValueError(f"{args.depth}: depth size {tuple(depth.shape)} differs from the image {args.rgb} "
                                 f"({rgb.shape[0]}, {rgb.shape[1]})")
        if args.camera:
            camera = load_camera(args.camera)
            if tuple(camera.image_size) != (rgb.shape[1], rgb.shape[0]):
                raise ValueError(f"{args.camera}: calibrated for {camera.image_size[0]}x{camera.image_size[1]} images, "
                                 f"but {args.rgb} is {rgb.shape[1]}x{rgb.shape[0]}")
        predictor = load_predictor(args.model)
        instances = predict_instances(predictor, rgb, depth=depth, camera=camera)
        png = None
        if args.overlay:
            overlay = draw_predictions(rgb, instances, kpt_thresh=float(predictor.cfg.STRAWBERRY.KEYPOINT_VISIBLE_THRESH))
            ok, buf = cv2.imencode(".png", overlay[:, :, ::-1])
            if not ok:
                raise ValueError(f"{args.overlay}: cannot encode the overlay")
            png = buf.tobytes()
    except (OSError, ValueError) as exc:
        print(f"detect: {exc}", file=sys.stderr)
        return 1
    result = {"model": str(args.model), "image": str(args.rgb), "image_size": [rgb.shape[1], rgb.shape[0]],
              "depth": args.depth, "instances": instances}
    write_json(args.out, result)
    if png is not None:
        with atomic_path(args.overlay) as tmp:
            tmp.write_bytes(png)
    print(f"detect: {len(instances)} instance(s) -> {args.out}")
    return 0

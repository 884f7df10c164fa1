"""``python -m lab convert``: one annotation source to one COCO JSON."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..datasets import LABEL_DISAGREEMENT_ACTIONS, AnnotationError, load_dataset, load_sdi, load_sdi_root
from ..io import write_json
from ..params import load_config
from .coco import coco_summary, records_to_coco
from .config import ConvertConfig

__all__ = ["add_arguments", "main"]


# ----------------------------------------------------------------------------- CLI

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--format", choices=("sdi", "dyson"), required=True,
                        help="sdi: StrawDI / imanlab key-point JSONs (and Dataset-2); dyson: P1 Dataset-1 layout")
    parser.add_argument("--annotations", help="sdi: a .zip of JSONs or a folder (e.g. data/raw/sdi_keypoints/test.zip)")
    parser.add_argument("--root", help="dyson: the Dataset-1 folder; sdi: a StrawDI_Db1 root (every split: "
                                       "<split>/{img,label,json} or <split>.zip)")
    parser.add_argument("--images", help="sdi: local image root; a referenced image that is missing is then an error")
    parser.add_argument("--out", required=True, help="the COCO JSON to write (all images, one file)")
    parser.add_argument("--absolute", action="store_true",
                        help="write absolute file_name (default: relative to info.image_root, itself "
                             "relative to the output file's folder)")
    parser.add_argument("--skip-bad", action="store_true", help="skip bad annotation files and list them")
    parser.add_argument("--box-margin", type=float, default=None,
                        help="px kept around key-points when growing boxes (default: params.yaml convert.box_margin_px)")
    parser.add_argument("--label-min-iou", type=float, default=None,
                        help="least IoU of a label-mask level with its JSON polygon (default: params.yaml "
                             "convert.label_min_iou)")
    parser.add_argument("--label-disagreement", choices=LABEL_DISAGREEMENT_ACTIONS, default=None,
                        help="a berry whose label level disagrees with its JSON polygon (IoU below the least): keep "
                             "the polygon, drop the berry or stop (default: params.yaml convert.label_disagreement)")


def _image_root(args) -> Path:
    """The root ``file_name`` is written relative to: --images, the --root, or the annotations' folder."""
    if args.images:
        return Path(args.images)
    if args.root:
        return Path(args.root)
    ann = Path(args.annotations)
    base = ann.parent if ann.is_file() else ann
    return base.parent if base.name == "json" else base


def main(args: argparse.Namespace) -> int:
    if args.format == "dyson" and not args.root:
        print("convert: error: --format dyson needs --root", file=sys.stderr)
        return 2
    if args.format == "sdi" and not (args.annotations or args.root):
        print("convert: error: --format sdi needs --annotations (or --root, a StrawDI_Db1 root)", file=sys.stderr)
        return 2
    if args.images and not Path(args.images).is_dir():
        print(f"convert: error: {args.images}: --images folder not found", file=sys.stderr)
        return 1
    cfg = None
    if args.box_margin is None or args.label_min_iou is None or args.label_disagreement is None:
        cfg = load_config(ConvertConfig, None, section="convert")
    margin = cfg.box_margin_px if args.box_margin is None else args.box_margin
    min_iou = cfg.label_min_iou if args.label_min_iou is None else args.label_min_iou
    on_dis = cfg.label_disagreement if args.label_disagreement is None else args.label_disagreement
    t0 = time.perf_counter()
    src = args.annotations or args.root
    try:
        if args.format == "sdi" and not args.annotations:
            loaded = load_sdi_root(args.root, skip_bad=args.skip_bad, label_min_iou=min_iou, label_disagreement=on_dis)
        elif args.format == "sdi":
            loaded = load_sdi(args.annotations, images=args.images, skip_bad=args.skip_bad, label_min_iou=min_iou,
                              label_disagreement=on_dis)
        else:
            loaded = load_dataset(args.format, args.root, skip_bad=args.skip_bad)
    except (AnnotationError, FileNotFoundError) as exc:
        print(f"convert: error: {exc}", file=sys.stderr)
        return 1
    coco = records_to_coco(loaded.records, margin=margin, root=_image_root(args), info={"source": str(src)},
                           out_file=args.out, absolute=args.absolute)
    write_json(args.out, coco, indent=None)
    s = coco_summary(coco)
    dt = time.perf_counter() - t0
    print(f"images: {s['images']}")
    print(f"berries: {s['berries']}")
    for name, n in s["per_class"].items():
        print(f"  {name}: {n}")
    if s["class_unknown"]:
        print(f"  no class (label PNGs without key-point JSONs: masks and boxes only, key-points 0, category "
              f"{coco['categories'][-1]['name']}): {s['class_unknown']}")
    print(f"splits: {', '.join(coco['info'].get('splits', [])) or 'none'}")
    print(f"label masks used: {s['label_masks']} of {s['berries']} berries")
    print(f"archive junk skipped: {len(loaded.junk)}")
    print(f"bad files skipped: {len(loaded.skipped)}")
    for f, problem in loaded.skipped:
        print(f"  {f}: {problem}")
    if loaded.label_disagreements:
        print(f"warning: {len(loaded.label_disagreements)} berries whose label level disagrees with its JSON polygon "
              f"(IoU < {min_iou}): {'kept as the polygon' if on_dis == 'polygon' else 'dropped'}")
        for d in loaded.label_disagreements:
            print(f"  {d['file']}:{d['level']}: IoU {d['iou']:.2f}")
    if loaded.missing_images:
        print(f"warning: {len(loaded.missing_images)} of {s['images']} images not found (no --images given: "
              f"annotations only), e.g. {coco['images'][0]['file_name'] if coco['images'] else '-'}")
    print(f"boxes holding their key-points: before growing {100 * s['raw_keypoints_inside']:.1f}%, "
          f"after {100 * s['keypoints_inside']:.1f}% (as Detectron-2 reads them: {100 * s['keypoints_inside_d2']:.1f}%)")
    print(f"visible key-points outside their box: {s['visible_outside']}")
    print(f"image root: {coco['info']['image_root']} (relative to {Path(args.out).parent or '.'})")
    print(f"wrote {args.out} in {dt:.2f} s")
    return 0

"""``python -m lab convert``: one annotation source to one COCO JSON."""

from __future__ import annotations

import argparse
import sys
import time

from ..datasets import AnnotationError, load_dataset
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
    parser.add_argument("--root", help="dyson: the Dataset-1 folder (<stem>_rgb.png, <stem>.json, ...)")
    parser.add_argument("--images", help="sdi: local image root; a referenced image that is missing is then an error")
    parser.add_argument("--out", required=True, help="the COCO JSON to write (all images, one file)")
    parser.add_argument("--skip-bad", action="store_true", help="skip bad annotation files and list them")
    parser.add_argument("--box-margin", type=float, default=None,
                        help="px kept around key-points when growing boxes (default: params.yaml convert.box_margin_px)")


def main(args: argparse.Namespace) -> int:
    src = args.annotations if args.format == "sdi" else args.root
    if not src:
        print(f"convert: error: --format {args.format} needs {'--annotations' if args.format == 'sdi' else '--root'}",
              file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        loaded = load_dataset(args.format, src, images=args.images, skip_bad=args.skip_bad)
    except (AnnotationError, FileNotFoundError) as exc:
        print(f"convert: error: {exc}", file=sys.stderr)
        return 1
    margin = args.box_margin
    if margin is None:
        margin = load_config(ConvertConfig, None, section="convert").box_margin_px
    coco = records_to_coco(loaded.records, margin=margin, info={"source": str(src)})
    write_json(args.out, coco, indent=None)
    s = coco_summary(coco)
    dt = time.perf_counter() - t0
    print(f"images: {s['images']}")
    print(f"berries: {s['berries']}")
    for name, n in s["per_class"].items():
        print(f"  {name}: {n}")
    print(f"archive junk skipped: {len(loaded.junk)}")
    print(f"bad files skipped: {len(loaded.skipped)}")
    for f, problem in loaded.skipped:
        print(f"  {f}: {problem}")
    print(f"boxes holding their key-points: before growing {100 * s['raw_keypoints_inside']:.1f}%, "
          f"after {100 * s['keypoints_inside']:.1f}% (as Detectron-2 reads them: {100 * s['keypoints_inside_d2']:.1f}%)")
    print(f"visible key-points outside their box: {s['visible_outside']}")
    print(f"wrote {args.out} in {dt:.2f} s")
    return 0

"""``python -m lab serve``: the ``robot`` section of params.yaml, overridden by the flags."""

from __future__ import annotations

import argparse
import json
import logging
import sys

from ..params import load_config
from .config import RobotConfig
from .loop import build_loop, serve, summary_line
from .server import check_port

__all__ = ["add_arguments", "main", "config_from_args"]

log = logging.getLogger(__name__)

#: flags (argparse dest) that replace the robot key of the same name
_OVERRIDES = ("model", "frames", "host", "port")
#: flags naming a file: flag -> (the key it sets, the inline key it clears; exactly one of them may be set)
_FILE_OVERRIDES = {"camera": ("camera_json", "camera"), "extrinsics": ("extrinsics_file", "extrinsics")}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", default=None,
                        help="trained model folder (lab.detection), or 'annotations' to replay <stem>.json "
                             "(overrides robot.model)")
    parser.add_argument("--frames", default=None,
                        help="Dataset-1 folder, folder of pictures, or camera:N for OpenCV camera N "
                             "(overrides robot.frames)")
    parser.add_argument("--camera", default=None,
                        help="camera.json (sets robot.camera_json, replacing robot.camera)")
    parser.add_argument("--extrinsics", default=None,
                        help="YAML with R (3x3 or rotation vector) and T (m): camera pose in the base frame "
                             "(sets robot.extrinsics_file, replacing robot.extrinsics)")
    parser.add_argument("--host", default=None, help="listen address (overrides robot.host)")
    parser.add_argument("--port", type=int, default=None, help="listen port (overrides robot.port)")
    parser.add_argument("--params", default=None, help="params.yaml to read section 'robot' from")
    parser.add_argument("--exit-when-done", action="store_true",
                        help="stop once every queued target has been served and reported")
    parser.add_argument("--max-seconds", type=float, default=None, help="stop after this many seconds")
    parser.add_argument("--dry-run", action="store_true",
                        help="run the picking loop and print the targets as JSON lines; no server")


def config_from_args(args: argparse.Namespace) -> RobotConfig:
    """The ``robot`` section of ``args.params`` (None: params.yaml) with every flag given
    replacing its key (``--camera`` / ``--extrinsics`` set ``camera_json`` / ``extrinsics_file``
    and clear ``camera`` / ``extrinsics``), validated as a whole by :func:`lab.params.load_config`."""
    from ..config import load_params

    params = dict(load_params("robot", path=args.params))
    params.update({k: getattr(args, k) for k in _OVERRIDES if getattr(args, k) is not None})
    for flag, (key, inline) in _FILE_OVERRIDES.items():
        if getattr(args, flag) is not None:
            params.update({key: getattr(args, flag), inline: None})
    cfg = load_config(RobotConfig, params, section="robot", path=args.params)
    check_port(cfg.port)
    return cfg


def main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        cfg = config_from_args(args)
        if args.dry_run:
            queue, fill = build_loop(cfg)
            counts = fill(True)
            while (t := queue.claim()) is not None:
                print(json.dumps(t.to_struct()))
            log.info("dry run: %s", counts)
            return 0
        out = serve(cfg, exit_when_done=args.exit_when_done, max_seconds=args.max_seconds)
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        # a bad section, port, address, camera, extrinsics, frames source or pick log: named, no traceback
        print(f"serve: {exc.args[0] if isinstance(exc, KeyError) and exc.args else exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # before the server started
        print("serve: interrupted", file=sys.stderr)
        return 130
    print(f"serve: summary {summary_line(out)}", flush=True)
    return 0

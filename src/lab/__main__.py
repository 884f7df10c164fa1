"""Command line of the lab: ``python -m lab COMMAND ...``.

Each command lives in the module that does the work; that module defines
``add_arguments(parser)`` and ``main(args) -> int``. Modules are imported only when
their command runs, so ``python -m lab --help`` is fast and never needs torch.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "calibrate": ("lab.calibration", "calibrate a camera from chessboard photos (prints RMS and K)"),
    "convert": ("lab.conversion", "convert StrawDI / Dyson annotations to COCO JSON"),
    "detect": ("lab.detection", "run a trained model on an RGB(-D) image: instances, picking points"),
    "evaluate": ("lab.detection.offline", "score a trained model on a converted COCO split (Table III, COCO AP, P2, picking)"),
    "serve": ("lab.robot", "serve picking targets to a UR arm over XML-RPC"),
    "run-notebook": ("lab.pipeline", "execute a stage notebook with papermill and render its HTML report"),
    "index": ("lab.report", "write reports/index.html linking every stage report"),
    "deps": ("lab.deps", "list the src/lab files a stage notebook imports (its dvc.yaml deps)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m lab", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_module, help_) in COMMANDS.items():
        sub.add_parser(name, help=help_, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        parser = build_parser()
        if argv and argv[0] not in ("-h", "--help"):
            parser.error(f"unknown command '{argv[0]}' (choose from {', '.join(COMMANDS)})")
        parser.print_help()
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    module = importlib.import_module(COMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=f"python -m lab {name}", description=COMMANDS[name][1])
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    return int(module.main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

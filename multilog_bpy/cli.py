"""The ``multilog`` command: parses arguments, calls one package function per subcommand, prints.

Each subcommand lives in ``multilog_bpy/commands/<name>.py`` with ``register(subparsers)``; it holds no
logic beyond gathering arguments and showing results. Bad input (any MultilogError) prints one line
``multilog: error: <file>: <problem>`` on stderr and exits 2; never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

# One BLAS thread unless the user says otherwise, set before numpy loads: the solves here are small dense
# problems (a joint calibration's normal equations are a few hundred unknowns), where OpenBLAS's threads
# spin more than they help; on 2 shared cores they cost the joint calibration 40 % more CPU and 45 % more wall
# time for the same result (issue 14; docs/calibration.md). Processes we start (render, tune workers) inherit it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from . import __version__  # noqa: E402
from .errors import MultilogError  # noqa: E402

COMMAND_MODULES = (
    "multilog_bpy.commands.session",
    "multilog_bpy.commands.synth",
    "multilog_bpy.commands.mocap",
    "multilog_bpy.commands.intrinsics",
    "multilog_bpy.commands.calibrate",
    "multilog_bpy.commands.evaluate",
    "multilog_bpy.commands.tune",
    "multilog_bpy.commands.scene",
    "multilog_bpy.commands.annotate",
    "multilog_bpy.commands.validate",
    "multilog_bpy.commands.report",
)
"""Modules registering subcommands, in the order of ``multilog --help``. Only commands that work."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="multilog",
        description="Turn a fixed-camera + motion-capture recording into an annotated 6D object-pose dataset.")
    parser.add_argument("--version", action="version", version=f"multilog_bpy {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
    except MultilogError as exc:
        print(f"multilog: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("multilog: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""The `gvl` command: each subcommand is a module of this package, found at start-up.

A subcommand module defines `HELP`, `add_arguments(parser)` and `run(args) -> int`, and
imports its heavy dependencies inside `run`, so `gvl --help` stays fast.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from gvl.errors import GVLError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gvl", description="Vision-language models as value functions for robot videos.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        name = getattr(module, "NAME", info.name.replace("_", "-"))
        command = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(command)
        command.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except GVLError as exc:
        print(f"gvl {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gvl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""The ``mdcsan`` command. Each subcommand lives in its own module, which exposes
``add_parser(subparsers)`` registering the subcommand with ``set_defaults(func=run)``, where
``run(args) -> int`` returns the exit status."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from . import __version__
from .errors import UserError

COMMAND_MODULES = (
    "mdcsan.train",
    "mdcsan.evaluate",
    "mdcsan.popsan_import",
    "mdcsan.nir_export",
    "mdcsan.analysis.report",
    "mdcsan.analysis.dynamics",
    "mdcsan.analysis.energy",
    "mdcsan.analysis.receptive_fields",
    "mdcsan.experiment.cli",
    "mdcsan.prelearn",
    "mdcsan.bench",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mdcsan",
        description="Spiking actor networks (MDC-SAN, PopSAN, ILC-SAN) and their deep baselines (DAN, Pop-DAN) "
        "trained with TD3 on Gymnasium MuJoCo tasks, many seeds at once.",
    )
    parser.add_argument("--version", action="version", version=f"mdcsan {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as err:
        print(f"mdcsan {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

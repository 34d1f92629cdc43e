"""The ``jaxvvo`` command line: one program, one subcommand per job.

Each subcommand lives in its own module exposing ``register(subparsers)`` (adds its parser and
sets ``func``); heavy imports (JAX, OpenDSS) happen inside the command, so ``jaxvvo --help`` stays
fast. Exit status: 0 on success, 1 when a check fails its tolerance, 2 on bad input.
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["COMMANDS", "build_parser", "main"]

#: Subcommand modules, in the order ``--help`` lists them.
COMMANDS: tuple[str, ...] = (
    "jaxvvo.info",
    "jaxvvo.crosscheck",
    "jaxvvo.conformal_cli",
    "jaxvvo.dataset",
    "jaxvvo.micp.cli",
    "jaxvvo.train_cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxvvo",
        description="Robust deep RL for Volt-VAR optimisation: power flow, conformal intervals, "
        "agents, OpenDSS cross-checks.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        importlib.import_module(module).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from jaxvvo.feeders import FeederNotFoundError
    from jaxvvo.opendss import FeederCompileError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (FeederNotFoundError, FeederCompileError, ValueError) as err:
        print(f"jaxvvo {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

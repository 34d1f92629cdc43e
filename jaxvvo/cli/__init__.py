"""The ``jaxvvo`` command line: one program, one subcommand per job.

Each subcommand lives in its own module of this package, which exposes ``register(subparsers)``
(adds its parsers with :func:`add_command` and sets ``func``). :func:`main` imports only the
module of the command it runs, so the command modules import JAX, OpenDSS and the agents at
their top, and ``jaxvvo --help`` lists the commands from :data:`COMMANDS` without loading any.
Exit status: 0 on success, 1 when a check fails its tolerance, 2 on bad input.
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["COMMANDS", "add_command", "build_parser", "main"]

#: Every subcommand: its module and its one-line help, in the order ``--help`` lists them.
COMMANDS: dict[str, tuple[str, str]] = {
    "info": ("jaxvvo.cli.info", "summarise a case or feeder as OpenDSS compiles it"),
    "crosscheck": (
        "jaxvvo.cli.crosscheck",
        "compare the JAX power flow with OpenDSS on random scenarios",
    ),
    "conformal": (
        "jaxvvo.cli.conformal",
        "EnbPI prediction intervals of a series (coverage, width) or of a case (figures)",
    ),
    "dataset": (
        "jaxvvo.cli.dataset",
        "the historical dataset: OpenDSS's own controllers over the profiles (parquet)",
    ),
    "micp": ("jaxvvo.cli.micp", "run the MICP (DistFlow) baseline on a case's test steps"),
    "train": ("jaxvvo.cli.train", "train an agent on a case (Algorithm 1), seeds vmapped"),
    "evaluate": ("jaxvvo.cli.train", "online testing of a trained run on the test split"),
    "paper": (
        "jaxvvo.cli.paper",
        "every method of the paper and ours on one case: Tables III-VI and the figures",
    ),
}


def add_command(sub, name: str, **kwargs) -> argparse.ArgumentParser:
    """The parser of command ``name``, with its help from :data:`COMMANDS`."""
    return sub.add_parser(name, help=COMMANDS[name][1], **kwargs)


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The program's parser; with ``argv``, only the command it names is fully built."""
    parser = argparse.ArgumentParser(
        prog="jaxvvo",
        description="Robust deep RL for Volt-VAR optimisation: power flow, conformal intervals, "
        "agents, OpenDSS cross-checks.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = None
    if argv is not None:
        name = next((a for a in argv if not a.startswith("-")), None)
        chosen = COMMANDS[name][0] if name in COMMANDS else None
    for name, (module, help_) in COMMANDS.items():
        if name in sub.choices:
            continue  # registered with an earlier command of its module
        if argv is None or module == chosen:
            importlib.import_module(module).register(sub)
        else:
            sub.add_parser(name, help=help_, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv).parse_args(argv)
    from jaxvvo.grid.feeders import FeederNotFoundError
    from jaxvvo.grid.opendss import FeederCompileError  # loads OpenDSS: not at --help

    try:
        return int(args.func(args) or 0)
    except (FeederNotFoundError, FeederCompileError, ValueError) as err:
        print(f"jaxvvo {args.command}: error: {err}", file=sys.stderr)
        return 2

"""The ``safefilter`` command.

Each subcommand lives in its own module under :mod:`safefilter.commands`, listed in
:data:`COMMAND_MODULES`.

Subcommands live in a registry (:data:`SUBCOMMANDS`, name → :class:`Subcommand`);
add one with :func:`register_subcommand` (its ``add_arguments`` fills the
sub-parser, its ``run`` gets the parsed arguments and returns the exit code).

"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["Subcommand", "SUBCOMMANDS", "register_subcommand", "build_parser", "main"]


@dataclass(frozen=True)
class Subcommand:
    """One ``safefilter <name>`` subcommand."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


SUBCOMMANDS: dict[str, Subcommand] = {}


def register_subcommand(
    name: str,
    help: str,
    add_arguments: Callable[[argparse.ArgumentParser], None],
    run: Callable[[argparse.Namespace], int],
) -> None:
    """Add (or replace) the subcommand ``name``."""
    SUBCOMMANDS[name] = Subcommand(help=help, add_arguments=add_arguments, run=run)


# ------------------------------------------------------------------------ subcommands
#: Modules that register subcommands when imported (one module per subcommand
#: family, in safefilter/commands/). Imported only when the parser is built.
COMMAND_MODULES: tuple[str, ...] = (
    "safefilter.commands.demo",
    "safefilter.commands.evaluate",
    "safefilter.commands.diagnose",
    "safefilter.commands.collect",
    "safefilter.commands.train",
    "safefilter.commands.ensemble",
    "safefilter.commands.safe_region",
    "safefilter.commands.model_card",
    "safefilter.commands.export",
    "safefilter.commands.bags",
)


def _load_commands() -> None:
    import importlib

    for module in COMMAND_MODULES:
        importlib.import_module(module)


# ---------------------------------------------------------------------------------- entry
def build_parser() -> argparse.ArgumentParser:
    """The argument parser with one sub-parser per registered subcommand."""
    _load_commands()
    parser = argparse.ArgumentParser(prog="safefilter", description="Safety filters for robot commands.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, cmd in SUBCOMMANDS.items():
        cmd.add_arguments(sub.add_parser(name, help=cmd.help, description=cmd.help))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the ``safefilter`` command; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    from safefilter.errors import SafeFilterError

    try:
        return SUBCOMMANDS[args.command].run(args)
    except SafeFilterError as exc:
        print(f"safefilter {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

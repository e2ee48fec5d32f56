"""The ``fleetpilot`` command line (its commands, flags and exit statuses: README.md).

Each sub-command is a module of this package exposing ``add_parser(subparsers)`` and
``main(args) -> int``; heavy imports happen inside ``main`` so that ``fleetpilot --help`` and
bad-input errors are quick. Exit statuses: 0 success, 1 failure (no route,
mission failed, refused), 2 bad input. Bad input is one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from autopilot.scenario import ScenarioError

#: sub-command modules, in the order ``--help`` lists them
COMMAND_MODULES = ("run", "up", "gcs", "plan", "bridge", "vessel", "sim")
#: the commands a launcher starts as the fleet's processes (autopilot.ground.lifeline)
FLEET_CHILD_COMMANDS = frozenset({"sim", "vessel", "bridge"})

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


class BadInput(Exception):
    """Input the user must fix (a file, an option): printed as one line, exit 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line and exit 2, as the contract says
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fleetpilot", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"autopilot.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"autopilot.cli.{name}":
                raise
            continue
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command in FLEET_CHILD_COMMANDS:
        from autopilot.ground.lifeline import bind_to_parent

        bind_to_parent()  # started by a launcher: die with it
    try:
        return int(args.handler(args))
    except (ScenarioError, BadInput) as exc:
        print(f"fleetpilot {args.command}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())

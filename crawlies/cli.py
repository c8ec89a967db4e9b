"""The ``crawlies`` command line. Each subcommand lives in ``crawlies/commands/<name>.py`` and exposes
``register(subparsers)``; the function it sets as ``func`` returns an exit code.

Bad input ends with a one-line ``crawlies: error: ...`` message and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from crawlies.render.context import RenderError

#: Subcommand modules, in --help order.
COMMANDS = ("demo", "evolve", "motions", "replay", "render", "show", "creatures", "simulate", "compare", "export",
            "gait", "doctor")


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""


def one_line_errors(parser: argparse.ArgumentParser) -> None:
    """Make argparse report bad flags as one ``crawlies <cmd>: error: ...`` line (exit code 2)."""

    def error(message: str):
        print(f"{parser.prog}: error: {message} (see {parser.prog} --help)", file=sys.stderr)
        sys.exit(2)

    parser.error = error  # type: ignore[method-assign]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                one_line_errors(child)


def build_parser() -> argparse.ArgumentParser:
    from crawlies import __version__

    parser = argparse.ArgumentParser(
        prog="crawlies",
        description="Evolve locomotion for non-humanoid spring-mass creatures, and render it.",
    )
    parser.add_argument("--version", action="version", version=f"crawlies {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"crawlies.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"crawlies.commands.{name}":
                continue  # not built yet
            raise
        module.register(sub)
    one_line_errors(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING, format="%(levelname)s %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (UserError, ValueError, TypeError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        if os.environ.get("CRAWLIES_DEBUG"):
            raise
        print(f"crawlies: error: {exc}", file=sys.stderr)
        return 2
    except (OSError, RenderError) as exc:  # the machine's fault, not the input's: a full disk, a read-only
        if os.environ.get("CRAWLIES_DEBUG"):  # folder, no OpenGL (RenderError names what to install)
            raise
        print(f"crawlies: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("crawlies: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""Checks the commands share: output files that may not be replaced unasked, and flags past the input limits.

Not a command (``crawlies.cli.COMMANDS`` does not list it): the command modules import it.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from pathlib import Path

from crawlies.creatures.limits import LIMITS, check_count, check_number


def add_overwrite_flag(parser: argparse.ArgumentParser) -> None:
    """``--overwrite``: replace an existing output file (without it, one is refused)."""
    parser.add_argument("--overwrite", action="store_true", help="replace the output file if it exists")


def check_output(path: str | Path, *, overwrite: bool, flag: str = "--out") -> Path:
    """``path`` as an output file the command may write, checked before any work is done.

    Raises:
        UserError: ``path`` is a directory, or it exists and ``overwrite`` is false
            (``"OUT exists; pass --overwrite to replace it"``).
    """
    from crawlies.cli import UserError

    path = Path(path)
    if path.is_dir():
        raise UserError(f"{flag}: {path} is a directory; expected a file name")
    if not overwrite and (path.exists() or path.is_symlink()):
        raise UserError(f"{path} exists; pass --overwrite to replace it")
    return path


def check_flag_limits(args: argparse.Namespace, limits: Mapping[str, str]) -> None:
    """Refuse, before anything is loaded or allocated, a flag past its limit in ``LIMITS``.

    Args:
        args: The parsed flags.
        limits: Flag destination (``"population"``) -> the ``LIMITS`` field it may not exceed. Only the upper
            limit is checked here (and non-finite numbers): lower bounds and types stay with the code that
            uses the value, whose messages say what it needs.

    Raises:
        InputLimitError: ``"--population: 1,000,000,000 is past the limit of 1,000,000"``.
    """
    for dest, field in limits.items():
        value = getattr(args, dest, None)
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        limit = getattr(LIMITS, field)
        flag = "--" + dest.replace("_", "-")
        if isinstance(value, int):
            if value > limit:
                check_count(value, name=flag, limit=limit)
        elif value > limit or value in (float("inf"), float("-inf")):
            check_number(value, name=flag, limit=limit)


def task_with_options(task: str | None, options: Mapping[str, object]) -> str | dict | None:
    """The ``--task`` value with the options other flags set (``--loop-weight``, ``--robust``...): the name alone
    when there are none; a table when the task is a bare name; else the task string with ``:key=value`` appended,
    so that ``--task natural-walk:slip_weight=40 --loop-weight 40`` keeps both (the flags win over the string)."""
    if not options:
        return task
    if task is None or ":" not in task:
        return {"name": task or "walk", **options}
    return task + "".join(f":{key}={value}" for key, value in options.items())

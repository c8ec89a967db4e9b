"""The shipped creature files (``creatures/data/*.toml``): written from the built-in builders, never by hand.

``python -m crawlies.creatures --write`` regenerates them; tests/test_creature_library.py checks that they
match the builders. This is the one place that joins the library (the builders) and the file format, so
neither of those two imports the other at module level.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

from crawlies.creatures.format import save_creature
from crawlies.creatures.library import BUILTIN_CREATURES, DATA_DIR


def library_file_header(name: str) -> str:
    """The comment written at the top of a shipped creature file."""
    return (f"crawlies built-in creature {name!r}, generated from crawlies.creatures.library.\n"
            "Do not edit: change the builder and run `python -m crawlies.creatures --write`.")


def write_library_files(directory: str | Path = DATA_DIR) -> list[Path]:
    """Write every built-in creature as ``<directory>/<name>.toml``; return the paths written."""
    directory = Path(directory)
    return [save_creature(entry.build(), directory / f"{name}.toml", header=library_file_header(name))
            for name, entry in BUILTIN_CREATURES.items()]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m crawlies.creatures --write``: regenerate the shipped files; anything else prints usage."""
    if list(sys.argv[1:] if argv is None else argv) != ["--write"]:
        sys.stderr.write("usage: python -m crawlies.creatures --write\n"
                         f"  regenerates the shipped creature files in {DATA_DIR}\n")
        return 2
    for path in write_library_files():
        sys.stdout.write(f"wrote {path}\n")
    return 0

"""``crawlies show CREATURE --out pose.png``: a picture of a creature's rest pose."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from crawlies.commands.checks import add_overwrite_flag

#: What a default output name keeps of a creature's name (the loader allows no more; a spec built in code may).
_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("show", help="render a creature's rest pose to PNG",
                       description="Render a built-in creature or creature file in its rest pose.")
    p.add_argument("creature", help="built-in name or creature file")
    p.add_argument("--out", default=None, help="output PNG (default: <name>.png in the current directory)")
    p.add_argument("--size", default="640x480", help="WIDTHxHEIGHT (default 640x480)")
    add_overwrite_flag(p)
    p.set_defaults(func=_run)


def default_png(name: str) -> Path:
    """``<name>.png`` in the current directory: a plain file name, whatever the (file's) creature name holds."""
    stem = _UNSAFE.sub("_", name).strip("._-") or "creature"  # no separator, no "..", no leading dot
    return Path(f"{stem}.png")


def _run(args) -> int:
    from crawlies.cli import UserError
    from crawlies.commands.checks import check_output
    from crawlies.commands.creatures import describe
    from crawlies.commands.render import parse_size
    from crawlies.creatures.format import load_creature
    from crawlies.render import render_pose

    if args.out is not None:
        if Path(args.out).suffix != ".png":
            raise UserError(f"--out: expected a .png file, got {args.out!r}")
        check_output(args.out, overwrite=args.overwrite)
    size = parse_size(args.size)
    spec = load_creature(args.creature)
    out = Path(args.out) if args.out is not None else check_output(default_png(spec.name), overwrite=args.overwrite)
    render_pose(spec, out, size=size, caption=spec.name)
    print(describe(spec))
    print(f"wrote {out}")
    return 0

"""``crawlies show CREATURE --out pose.png``: a picture of a creature's rest pose."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("show", help="render a creature's rest pose to PNG",
                       description="Render a built-in creature or creature file in its rest pose.")
    p.add_argument("creature", help="built-in name or creature file")
    p.add_argument("--out", default=None, help="output PNG (default: <name>.png)")
    p.add_argument("--size", default="640x480", help="WIDTHxHEIGHT (default 640x480)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from crawlies.cli import UserError
    from crawlies.commands.creatures import describe
    from crawlies.commands.render import parse_size
    from crawlies.creatures.format import load_creature
    from crawlies.render import render_pose

    spec = load_creature(args.creature)
    out = Path(args.out or f"{spec.name}.png")
    if out.suffix != ".png":
        raise UserError(f"--out: expected a .png file, got {args.out!r}")
    render_pose(spec, out, size=parse_size(args.size), caption=spec.name)
    print(describe(spec))
    print(f"wrote {out}")
    return 0

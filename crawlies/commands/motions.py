"""``crawlies motions CREATURE --out DIR``: a creature's motion set (walk, run, turns, jump) in one .glb."""

from __future__ import annotations

import argparse
from pathlib import Path

from crawlies.motions import MOTIONS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "motions",
        help="evolve walk, run, turn-left, turn-right and jump for one creature and export them as one .glb",
        description="Evolve (or reuse the runs under DIR/runs/ of) one motion each — walk (natural-walk), run, "
        "turn-left, turn-right (looping clips, each cut to one seamless cycle) and jump — then write DIR/"
        "<creature>-motions.glb with every clip as a named animation, an MP4 and a gait diagram per clip, and "
        "DIR/summary.md. Running it again reuses (or continues) the runs.",
    )
    p.add_argument("creature", help="a legged built-in (quadruped-3d, hexapod-3d, crab-3d, ...) or creature file")
    p.add_argument("--out", required=True, help="output directory (runs go to DIR/runs/<motion>)")
    p.add_argument("--motions", default=",".join(MOTIONS), help=f"comma-separated subset (default {','.join(MOTIONS)})")
    p.add_argument("--controller", default="gait", help="controller of every run (default gait)")
    p.add_argument("--optimizer", default=None, help="optimizer of every run (default cmaes for the cpg and gait "
                   "controllers, ga for the others)")
    p.add_argument("--population", type=int, default=None, help="individuals per generation (default 64)")
    p.add_argument("--generations", type=int, default=None, help="generations per motion (default 250)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--seconds", type=float, default=None, help="evaluation length [s] (default 10)")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when present)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    import sys

    from crawlies.commands.checks import check_flag_limits
    from crawlies.commands.evolve import ProgressLine
    from crawlies.motions import motion_set, parse_motions
    from crawlies.runs import TOP_LEVEL_DEFAULTS

    check_flag_limits(args, {"population": "population", "generations": "generations", "seconds": "seconds"})
    motions = parse_motions(args.motions)
    progress: list[ProgressLine] = []

    def on_motion(name: str, k: int, count: int) -> None:
        for line in progress:
            line.close()
        progress[:] = [ProgressLine(args.generations or TOP_LEVEL_DEFAULTS["generations"])]
        print(f"crawlies motions: [{k + 1}/{count}] {name} -> {Path(args.out) / 'runs' / name}", file=sys.stderr)

    def forward(p):
        return progress[0](p) if progress else None

    try:
        result = motion_set(args.creature, args.out, motions=motions, controller=args.controller,
                            optimizer=args.optimizer, population=args.population, generations=args.generations,
                            seed=args.seed, seconds=args.seconds, device=args.device, on_motion=on_motion,
                            callbacks=[forward])
    finally:
        for line in progress:
            line.close()
    print(result.summary.read_text(encoding="utf-8"), end="")
    print(f"wrote {result.glb}, {result.summary} and one MP4 and gait diagram per motion in {args.out}")
    return 0

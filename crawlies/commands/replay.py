"""``crawlies replay RUN/best.json [--out traj.npz]``: re-simulate a run's best genome."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="re-simulate a run's best genome and check its fitness",
        description="Re-simulate the genome of a best.json (or a run directory) and print its fitness, "
        "which equals the logged one exactly on the CPU. --out saves the trajectory for `crawlies render`.",
    )
    p.add_argument("best", help="best.json of a run, or the run directory")
    p.add_argument("--out", help="save the trajectory here (.npz)")
    p.add_argument("--device", help="cpu or cuda:0 (default: the device the run used)")
    p.add_argument("--fps", type=float, default=100.0, help="recorded frames per second with --out (default 100)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from crawlies.evolve import replay

    result = replay(args.best, out=args.out, device=args.device, fps=args.fps)
    if result.matches:
        verdict = "matches the logged fitness"
    else:
        verdict = (f"differs from the logged {result.logged_fitness!r} by "
                   f"{result.fitness - result.logged_fitness:+.3g}; replays are exact on the CPU only")
    print(f"{result.creature.name}: fitness {result.fitness!r} ({verdict})")
    if result.trajectory_path is not None:
        print(f"  trajectory {result.trajectory_path}")
    # On the CPU a mismatch means the run is not reproducible; on CUDA float reordering is expected.
    return 0 if result.matches or result.device != "cpu" else 1

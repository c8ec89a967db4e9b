"""``crawlies replay RUN/best.json [--out traj.npz]``: re-simulate a run's best genome."""

from __future__ import annotations

import argparse

from crawlies.commands.checks import add_overwrite_flag


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="re-simulate a run's best genome and check its fitness",
        description="Re-simulate the genome of a best.json (or a run directory) and print its fitness, "
        "which equals the logged one exactly on the CPU with the crawlies and Warp versions that wrote the file "
        "(exit 1 if it does not). --out saves the trajectory for `crawlies render`.",
    )
    p.add_argument("best", help="best.json of a run, or the run directory")
    p.add_argument("--out", help="save the trajectory here (.npz)")
    p.add_argument("--device", help="cpu or cuda:0 (default: the device the run used)")
    p.add_argument("--fps", type=float, default=100.0, help="recorded frames per second with --out (default 100)")
    p.add_argument("--perturb", type=int, default=0, metavar="N",
                   help="also score N copies with every continuous parameter nudged by relative noise --sigma: "
                   "a robust gait barely moves, one riding on chaotic contacts scatters")
    p.add_argument("--sigma", type=float, default=1e-6, help="relative size of the nudge (default 1e-6)")
    add_overwrite_flag(p)
    p.set_defaults(func=_run)


def _run(args) -> int:
    from crawlies.commands.checks import check_flag_limits, check_output
    from crawlies.replays import replay

    if args.out is not None:
        check_output(args.out, overwrite=args.overwrite)
    check_flag_limits(args, {"fps": "fps", "perturb": "perturb"})

    result = replay(args.best, out=args.out, device=args.device, fps=args.fps, perturb=args.perturb,
                    sigma=args.sigma)
    # On the CPU, with the versions that wrote the file, a mismatch means the run is not reproducible (exit 1);
    # on CUDA float sums reorder, and other versions may compute the last bits otherwise: expected there.
    expected = result.device != "cpu" or bool(result.version_drift)
    if result.matches:
        verdict = "matches the logged fitness"
    else:
        gap = result.fitness - result.logged_fitness
        verdict = f"differs from the logged {result.logged_fitness!r} by {gap:+.3g}; "
        if result.version_drift:
            verdict += f"the file was written with {', '.join(result.version_drift)}, so it need not be exact"
        elif result.device != "cpu":
            verdict += "replays are exact on the CPU only"
        else:
            verdict += "with the same versions on the CPU it should be exact: this run does not reproduce here"
    print(f"{result.creature.name}: fitness {result.fitness!r} ({verdict})")
    if result.trajectory_path is not None:
        print(f"  trajectory {result.trajectory_path}")
    if result.perturbed is not None:
        print(robustness_line(result))
    return 0 if result.matches or expected else 1


def robustness_line(result) -> str:
    """One line summing up the nudged copies' fitness (and body lengths where the task is a distance)."""
    import numpy as np

    p = result.perturbed
    f = np.asarray(p.fitness, dtype=np.float64)
    lo, mid, hi = np.percentile(f, [10, 50, 90])
    line = (f"  robustness: {len(f)} copies nudged by {result.sigma:g} (relative): fitness median {mid:.4g}, "
            f"10-90 % {lo:.4g} to {hi:.4g}, min {f.min():.4g}, max {f.max():.4g}")
    bl = np.asarray(p.body_lengths, dtype=np.float64)
    if np.isfinite(bl).any():
        line += f"; body lengths median {np.nanmedian(bl):.3g}"
    failed = int(np.sum(p.failed))
    return line + (f"; {failed} failed" if failed else "")

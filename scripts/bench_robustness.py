"""How robust are evolved gaits? Evolve each built-in walker (GA defaults, 30 generations unless
``--generations``), then score copies of its best genome nudged by a tiny relative noise (``crawlies replay
--perturb``) and tabulate the spread.

A gait that rides on a pattern keeps its distance under a nudge of 1e-6; one that rides on chaotic contact
dynamics (a lucky tumble) scatters. Run directories are kept under ``--out`` and reused on a rerun, so the
table can be rebuilt without evolving again.

    python scripts/bench_robustness.py --out benchmarks/robustness
    python scripts/bench_robustness.py --creatures hexapod-3d,crab-3d --loop-weights 0,40 --out DIR
    python scripts/bench_robustness.py --smoke --out DIR     # seconds: tiny budget, one creature
    python scripts/bench_robustness.py --creatures starfish-3d --loop-weights 0 --seeds 30,31 --robust 0,4 --out DIR

``--robust 0,4`` also evolves each creature with the robust walk (``crawlies evolve --robust 4``: fitness is
the median over the genome and 4 nudged copies), so the table compares how robust the two tasks' gaits are.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import sys
import time
from pathlib import Path

import numpy as np
from bench_args import add_generations_argument, creatures_and_budget, floats, ints

DEFAULT_CREATURES = ("worm-2d", "inchworm-2d", "quadruped-2d", "biped-2d", "jumper-2d", "quadruped-3d",
                     "hexapod-3d", "crab-3d", "snake-3d", "starfish-3d")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="folder for the run directories and summary.md")
    parser.add_argument("--creatures", default=",".join(DEFAULT_CREATURES), help="comma-separated names")
    parser.add_argument("--controller", default="opcodes", help="opcodes, trees or cpg (default opcodes)")
    parser.add_argument("--loop-weights", type=floats, default=(0.0, 40.0),
                        help="walk tasks to evolve: 0 is plain walk, > 0 the loop-aware walk (default 0,40)")
    parser.add_argument("--seeds", type=ints, default=(0,), help="comma-separated evolution seeds (default 0)")
    parser.add_argument("--robust", type=ints, default=(0,),
                        help="nudged copies each genome is scored with while evolving (crawlies evolve --robust): "
                             "comma-separated, 0 is the plain task (default 0)")
    parser.add_argument("--robust-sigma", type=float, default=1e-3,
                        help="relative nudge of those copies (default 0.001)")
    parser.add_argument("--copies", type=int, default=31, help="nudged copies per best genome (default 31)")
    parser.add_argument("--sigma", type=float, default=1e-6, help="relative nudge (default 1e-6)")
    add_generations_argument(parser)
    parser.add_argument("--smoke", action="store_true", help="tiny budget and one creature, for the tests")
    args = parser.parse_args(argv)

    import crawlies

    creatures, budget = creatures_and_budget(args.creatures, args.smoke, args.generations)
    if (args.copies < 1 or args.sigma < 0 or not creatures or any(w < 0 for w in args.loop_weights)
            or not args.seeds or not args.robust or any(k < 0 for k in args.robust) or not args.robust_sigma > 0):
        print("bench_robustness: expected --copies >= 1, --sigma >= 0, creatures, loop weights >= 0, seeds, "
              "--robust counts >= 0 and --robust-sigma > 0", file=sys.stderr)
        return 2
    out = Path(args.out)
    rows, medians = [], {}
    t0 = time.perf_counter()
    for weight in args.loop_weights:
        for k in args.robust:
            task = {"name": "walk", **({"loop_weight": weight} if weight else {}),
                    **({"robust_copies": k, "robust_sigma": args.robust_sigma} if k else {})}
            label = ", ".join(["walk"] + ([f"loop weight {weight:g}"] if weight else [])
                              + ([f"robust {k} × {args.robust_sigma:g}"] if k else []))
            for name in creatures:
                for seed in args.seeds:
                    robust = f"-robust{k}x{args.robust_sigma:g}" if k else ""
                    run = out / "runs" / f"{name}-{args.controller}-loop{weight:g}{robust}-seed{seed}"
                    if not (run / "best.json").exists():
                        crawlies.evolve(name, task=task, controller=args.controller, seed=seed, device="cpu",
                                        out=run, resume=(run / "checkpoints").is_dir(), **budget)
                    result = crawlies.replay(run, perturb=args.copies, sigma=args.sigma, device="cpu")
                    bl = np.asarray(result.perturbed.body_lengths, dtype=np.float64)
                    lo, mid, hi = np.percentile(bl, [10, 50, 90])
                    medians.setdefault(label, []).append(mid)
                    row = (f"| {name} | {label} | {seed} | {float(result.score.body_lengths[0]):.2f} | {mid:.2f} "
                           f"| {lo:.2f} – {hi:.2f} | {bl.min():.2f} |")
                    print(row, flush=True)
                    rows.append(row)
    seeds = ", ".join(str(s) for s in args.seeds)
    head = [
        "# Robustness of evolved gaits",
        "",
        f"- {args.controller}, seed{'s' if len(args.seeds) > 1 else ''} {seeds}, "
        f"{'smoke budget' if args.smoke else f'GA defaults, {args.generations} generations'}, CPU; "
        f"{args.copies} copies of each best genome with every continuous parameter × (1 + N(0, {args.sigma:g}²))",
        f"- date {datetime.date.today()}, python {platform.python_version()}, "
        f"command `python scripts/bench_robustness.py {' '.join(argv if argv is not None else sys.argv[1:])}`, "
        f"{time.perf_counter() - t0:.0f} s",
        "- cells: body lengths walked in 10 s — the evolved genome's, then the nudged copies' median, 10–90 % "
        "range and minimum",
        "",
        "| creature | task | seed | evolved | nudged: median | 10–90 % | min |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    means = ["", "Mean of the nudged medians per task (over every creature and seed above):", ""]
    means += [f"- {label}: {np.mean(m):.2f} ({len(m)} runs)" for label, m in medians.items()]
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.md").write_text("\n".join(head + rows + means) + "\n", encoding="utf-8")
    print(f"wrote {out / 'summary.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Evolution quality: best walk distance (body lengths) per creature × controller × seed after the
default GA budget (64 individuals × 250 generations × 10 s), written to a results CSV and a Markdown table.

    python scripts/bench_evolve.py                       # every built-in walker, 3 controllers, seeds 0 1
    python scripts/bench_evolve.py --report-at 30,100    # also tabulate the best at those generations
    python scripts/bench_evolve.py --smoke               # seconds-long sanity run (used by the tests)
    python scripts/bench_evolve.py --out benchmarks/evolve
    python scripts/bench_evolve.py --creatures my-starfish.toml --controllers opcodes --out DIR  # creature files too

Finished runs are skipped on a rerun (each lands in its own run directory under OUT/runs/), so an
interrupted benchmark continues where it stopped.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import platform
import sys
import time
from pathlib import Path

from crawlies.runs import TOP_LEVEL_DEFAULTS

WALKERS = ("worm-2d", "inchworm-2d", "quadruped-2d", "biped-2d", "jumper-2d", "quadruped-3d", "hexapod-3d",
           "crab-3d", "snake-3d", "starfish-3d")
CONTROLLERS = ("opcodes", "trees", "cpg")
FIELDS = ("creature", "controller", "seed", "fitness_m", "body_lengths", "rollouts", "wall_seconds")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--creatures", default=",".join(WALKERS),
                        help="comma-separated built-in names or creature files (.toml/.json; labelled by file stem)")
    parser.add_argument("--controllers", default=",".join(CONTROLLERS))
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--population", type=int, default=TOP_LEVEL_DEFAULTS["population"])
    parser.add_argument("--generations", type=int, default=TOP_LEVEL_DEFAULTS["generations"])
    parser.add_argument("--seconds", type=float, default=TOP_LEVEL_DEFAULTS["seconds"])
    parser.add_argument("--report-at", default="", metavar="GENS",
                        help="comma-separated earlier generations: one more table each, of the best so far then "
                             "(from each run's trace, so the same runs give every budget)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--smoke", action="store_true", help="tiny budget, for tests")
    parser.add_argument("--out", default="benchmarks/evolve")
    args = parser.parse_args(argv)
    try:
        report_at = [int(g) for g in args.report_at.split(",") if g.strip()]
    except ValueError:
        parser.error(f"--report-at: expected comma-separated generations, got {args.report_at!r}")
    if args.smoke:
        args.creatures, args.controllers, args.seeds = "worm-2d", "opcodes,cpg", "0"
        args.population, args.generations, args.seconds = 8, 1, 0.5
    if any(not 0 <= g <= args.generations for g in report_at):
        parser.error(f"--report-at: expected generations in [0, {args.generations}], got {args.report_at!r}")

    import crawlies

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for creature in args.creatures.split(","):
        label = Path(creature).stem if Path(creature).suffix in (".toml", ".json") else creature
        for controller in args.controllers.split(","):
            for seed in (int(s) for s in args.seeds.split(",")):
                run_dir = out / "runs" / f"{label}-{controller}-s{seed}"
                t0 = time.perf_counter()
                if (run_dir / "best.json").exists() and not args.smoke:
                    result = crawlies.evolve(out=run_dir, resume=True, generations=args.generations)
                else:
                    result = crawlies.evolve(creature, task="walk", controller=controller, population=args.population,
                                             generations=args.generations, seed=seed, seconds=args.seconds,
                                             device=args.device, out=run_dir)
                row = {"creature": label, "controller": controller, "seed": seed, "fitness_m": result.fitness,
                       "body_lengths": result.metrics.get("body_lengths", float("nan")), "rollouts": result.rollouts,
                       "wall_seconds": result.wall_seconds,
                       "at": {g: best_body_lengths_at(result.trace, g) for g in report_at}}
                rows.append(row)
                print(f"{label:14s} {controller:8s} seed {seed}: {row['body_lengths']:6.2f} body lengths "
                      f"({row['fitness_m']:.3f} m, {time.perf_counter() - t0:.0f} s)", flush=True)
    with open(out / "results.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, FIELDS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    _table(out / "summary.md", rows, args, report_at)
    return 0


def best_body_lengths_at(trace, generation: int) -> float:
    """The best-so-far body lengths of a run's ``trace`` (its ``log.csv`` rows) at ``generation``."""
    for record in trace:
        if record.iteration == generation:
            return float(record.best_metrics.get("body_lengths", float("nan")))
    raise ValueError(f"no trace record for generation {generation}")


def _cells(rows: list[dict], controllers: list[str], value) -> list[str]:
    lines = []
    for creature in dict.fromkeys(r["creature"] for r in rows):
        cells = []
        for c in controllers:
            vals = [value(r) for r in rows if r["creature"] == creature and r["controller"] == c]
            cells.append(" / ".join(f"{v:.2f}" for v in vals) or "-")
        lines.append(f"| {creature} | " + " | ".join(cells) + " |")
    return lines


def _table(path: Path, rows: list[dict], args, report_at: list[int]) -> None:
    controllers = args.controllers.split(",")
    lines = [
        "# Evolved walk distance after the default budget",
        "",
        f"- {args.population} individuals × {args.generations} generations × {args.seconds:g} s per evaluation, "
        f"GA defaults, task walk, device {args.device}",
        f"- date {datetime.date.today().isoformat()}, python {platform.python_version()}, "
        f"command `python scripts/bench_evolve.py {' '.join(sys.argv[1:])}`",
        "- cells: best COM displacement in body lengths per seed (target: op-codes ≥ 1 on every walker)",
        "",
        "| creature | " + " | ".join(controllers) + " |",
        "|---|" + "---:|" * len(controllers),
        *_cells(rows, controllers, lambda r: r["body_lengths"]),
    ]
    for g in report_at:
        lines += ["", f"Best so far at generation {g} of the same runs:", "",
                  "| creature | " + " | ".join(controllers) + " |", "|---|" + "---:|" * len(controllers),
                  *_cells(rows, controllers, lambda r, g=g: r["at"][g])]
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())

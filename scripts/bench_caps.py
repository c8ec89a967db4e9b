"""What muscle force caps do to evolved gaits: evolve each creature with every muscle's force capped at a
fraction of its isometric strength (``CreatureSpec.with_muscle_caps``), then tabulate the distance walked,
the actuator work and how violent the motion is.

A muscle's isometric strength is the pull of the fully contracted muscle held at its rest length,
stiffness × (1 − min_ratio) × rest_length. Uncapped, a spring muscle stretched past that pulls harder, in
proportion, the way no animal's muscle does. Violence is the 99th percentile over nodes and steps of
each node's acceleration, from the replay recorded at every step.

Run directories are kept under ``--out`` and reused on a rerun, so the table can be rebuilt without
evolving again.

    python scripts/bench_caps.py --out benchmarks/caps
    python scripts/bench_caps.py --creatures quadruped-3d --fractions inf,0.5 --seeds 3 --out DIR
    python scripts/bench_caps.py --smoke --out DIR     # seconds: tiny budget, one creature
"""

from __future__ import annotations

import argparse
import datetime
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np
from bench_args import add_generations_argument, creatures_and_budget, floats, ints

DEFAULT_CREATURES = ("quadruped-2d", "quadruped-3d", "hexapod-3d")


def violence(positions: np.ndarray, dt: float) -> float:
    """99th percentile of the nodes' acceleration magnitudes [m/s²] over a trajectory of one frame per step."""
    a = (positions[2:] - 2.0 * positions[1:-1] + positions[:-2]) / (dt * dt)
    return float(np.percentile(np.sqrt((a * a).sum(-1)), 99))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="folder for the run directories and summary.md")
    parser.add_argument("--creatures", default=",".join(DEFAULT_CREATURES), help="comma-separated names")
    parser.add_argument("--controller", default="opcodes", help="opcodes, trees or cpg (default opcodes)")
    parser.add_argument("--fractions", type=floats, default=(math.inf, 1.0, 0.5, 0.25),
                        help="caps as fractions of each muscle's isometric strength, inf for none "
                             "(default inf,1,0.5,0.25)")
    parser.add_argument("--seeds", type=ints, default=(0, 1), help="comma-separated evolution seeds (default 0,1)")
    add_generations_argument(parser)
    parser.add_argument("--smoke", action="store_true", help="tiny budget and one creature, for the tests")
    args = parser.parse_args(argv)

    import crawlies
    from crawlies.creatures.format import load_creature

    creatures, budget = creatures_and_budget(args.creatures, args.smoke, args.generations)
    if not creatures or not args.seeds or not args.fractions or not all(f > 0 for f in args.fractions):
        print("bench_caps: expected creatures, seeds and fractions > 0 (inf for no cap)", file=sys.stderr)
        return 2
    out = Path(args.out)
    rows, means = [], {}
    t0 = time.perf_counter()
    for name in creatures:
        base = load_creature(name)
        for fraction in args.fractions:
            spec = base if math.isinf(fraction) else base.with_muscle_caps(fraction)
            label = "none" if math.isinf(fraction) else f"{fraction:g} ×"
            for seed in args.seeds:
                run = out / "runs" / f"{name}-{args.controller}-cap{fraction:g}-seed{seed}"
                if not (run / "best.json").exists():
                    crawlies.evolve(spec, controller=args.controller, seed=seed, device="cpu", out=run,
                                    resume=(run / "checkpoints").is_dir(), **budget)
                result = crawlies.replay(run, record=True, fps=1000.0, device="cpu")
                traj = result.trajectory
                assert traj is not None
                bl = float(result.score.body_lengths[0])
                work = float(result.score.work[0])
                acc = violence(traj.positions, float(traj.times[1] - traj.times[0]))
                means.setdefault((name, label), []).append((bl, work, acc))
                row = f"| {name} | {label} | {seed} | {bl:.2f} | {work:.2f} | {acc:.1f} |"
                print(row, flush=True)
                rows.append(row)
    seeds = ", ".join(str(s) for s in args.seeds)
    command = " ".join(argv if argv is not None else sys.argv[1:])
    head = [
        "# Muscle force caps and evolved gaits",
        "",
        f"- {args.controller}, walk, seed{'s' if len(args.seeds) > 1 else ''} {seeds}, "
        f"{'smoke budget' if args.smoke else f'GA defaults, {args.generations} generations'}, CPU; every muscle's "
        "force capped at a fraction of its isometric strength, stiffness × (1 − min_ratio) × rest_length",
        f"- date {datetime.date.today()}, python {platform.python_version()}, "
        f"command `python scripts/bench_caps.py {command}`, {time.perf_counter() - t0:.0f} s",
        "- cells: body lengths walked in 10 s, actuator work ∫ Σ |F · v| dt [J], and the 99th percentile of node "
        "accelerations [m/s²] over the replay",
        "",
        "| creature | cap | seed | body lengths | work [J] | p99 acceleration [m/s²] |",
        "|---|---|---:|---:|---:|---:|",
    ]
    tail = ["", "Means over the seeds:", "", "| creature | cap | body lengths | work [J] | p99 acceleration [m/s²] |",
            "|---|---|---:|---:|---:|"]
    for (name, label), values in means.items():
        bl, work, acc = np.mean(values, axis=0)
        tail.append(f"| {name} | {label} | {bl:.2f} | {work:.2f} | {acc:.1f} |")
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.md").write_text("\n".join(head + rows + tail) + "\n", encoding="utf-8")
    print(f"wrote {out / 'summary.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

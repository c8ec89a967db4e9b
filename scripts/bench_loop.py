"""Loop quality of gait clips: the loop error (body-relative pose mismatch at the seam, in body lengths)
of the most periodic window that ``crawlies export --loop`` would cut, one row per gait.

    python scripts/bench_loop.py RUN_DIR [best.json | traj.npz ...]   # gaits you already have
    python scripts/bench_loop.py --evolve                             # evolve every built-in walker now
    python scripts/bench_loop.py --random-cpg --seeds 3               # random periodic CPG controllers
    python scripts/bench_loop.py --smoke                              # seconds-long sanity run (tests)
    python scripts/bench_loop.py --evolve --out benchmarks/loop.md    # write the table

The quality target is a loop error below 2 % of body length for every built-in walker's evolved gait.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: The built-in creatures of the ``legged`` family (see crawlies.creatures.library): the walkers.
WALKERS = ("quadruped-2d", "biped-2d", "jumper-2d", "quadruped-3d", "hexapod-3d", "crab-3d")
TARGET = 0.02


@dataclass(frozen=True)
class Row:
    creature: str
    source: str
    controller_period: float | None  # [s], when the controller has one
    window: object  # LoopWindow
    seconds: float  # wall time of the loop search [s]


def _measure(traj, creature: str, source: str, controller_period: float | None) -> Row:
    from crawlies.render.loop import find_loop

    t0 = time.perf_counter()
    window = find_loop(traj)
    return Row(creature, source, controller_period, window, time.perf_counter() - t0)


def _program_period(program) -> float | None:
    frequency = getattr(program, "frequency", None)
    if frequency is not None and len(set(frequency)) == 1:
        return 1.0 / frequency[0]
    period = getattr(program, "period", None)
    return float(period) if period is not None else None


def from_files(paths: list[str]) -> list[Row]:
    from crawlies.commands.export import load_trajectory

    rows = []
    for path in paths:
        traj = load_trajectory(path)
        period = None
        if Path(path).suffix.lower() != ".npz":
            from crawlies import replay

            period = _program_period(replay(path).program)
        rows.append(_measure(traj, traj.creature.name, Path(path).name, period))
    return rows


def from_evolution(creatures, *, task: str, controller: str, population: int, generations: int, seconds: float,
                   seed: int, device: str | None, keep: Path | None) -> list[Row]:
    from crawlies import evolve, replay

    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        root = keep or Path(scratch)
        for name in creatures:
            run = root / f"{name}-{task}-{controller}-s{seed}"
            if not (run / "best.json").is_file():  # a kept run is measured again, not evolved again
                evolve(name, task=task, controller=controller, population=population, generations=generations,
                       seconds=seconds, seed=seed, device=device, out=run)
            result = replay(run, device=device, record=True, fps=100.0)
            rows.append(_measure(result.trajectory, name, f"{task} {controller} seed {seed}",
                                 _program_period(result.program)))
    return rows


def from_random_cpg(creatures, *, seeds: int, seconds: float, device: str | None) -> list[Row]:
    from crawlies.creatures.format import load_creature
    from crawlies.kernels.controllers import CpgConfig, CpgProgram
    from crawlies.kernels.simulate import simulate

    config = CpgConfig()
    specs, programs, labels = [], [], []
    for name in creatures:
        spec = load_creature(name)
        for seed in range(seeds):
            x = np.random.default_rng(seed).random(config.dimension(spec.channel_count))
            specs.append(spec)
            programs.append(CpgProgram.from_vector(x, spec.channel_count, config))
            labels.append((name, seed))
    trajs = simulate(specs, controls=programs, seconds=seconds, device=device, record_every=10)
    return [_measure(traj, name, f"random CPG seed {seed}", _program_period(program))
            for (name, seed), traj, program in zip(labels, trajs, programs, strict=True)]


def meets_target(window) -> bool:
    """Loop error below the target, for a body that moves (standing still loops trivially)."""
    from crawlies.render.loop import MIN_MOTION

    return window.loop_error < TARGET and window.motion >= MIN_MOTION


def table(rows: list[Row]) -> str:
    lines = ["| creature | gait | controller period [s] | loop period [s] | loop error [% BL] | worst node [% BL] "
             "| velocity error [BL/s] | motion [% BL] | periodicity | periodic | meets target | search [s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        w = r.window
        period = f"{r.controller_period:.3f}" if r.controller_period is not None else "-"
        lines.append(f"| {r.creature} | {r.source} | {period} | {w.period:.3f} | {100 * w.loop_error:.2f} | "
                     f"{100 * w.loop_error_max:.2f} | {w.velocity_error:.3f} | {100 * w.motion:.1f} | "
                     f"{w.periodicity:.3f} | {'yes' if w.periodic else 'no'} | "
                     f"{'yes' if meets_target(w) else 'NO'} | {r.seconds:.2f} |")
    groups: dict[str, list[Row]] = {}
    for r in rows:
        groups.setdefault(r.source.rsplit(" seed", 1)[0], []).append(r)
    lines.append("")
    for group, members in groups.items():
        met = sum(meets_target(r.window) for r in members)
        periodic = sum(r.window.periodic for r in members)
        lines.append(f"- {group}: {met} of {len(members)} gaits loop with an error below {100 * TARGET:g} % of "
                     f"body length while moving (pose spread >= 1 % of body length); {periodic} are periodic.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("inputs", nargs="*", help="run directories, best.json files or traj.npz files")
    parser.add_argument("--evolve", action="store_true", help="evolve a walking gait for each creature first")
    parser.add_argument("--random-cpg", action="store_true", help="random periodic CPG controllers")
    parser.add_argument("--creatures", default=",".join(WALKERS), help="comma-separated (default: the walkers)")
    parser.add_argument("--task", default="walk", help="--evolve: tasks, comma-separated (default walk)")
    parser.add_argument("--controller", default="cpg",
                        help="--evolve: controller kinds, comma-separated (default cpg)")
    parser.add_argument("--population", type=int, default=64)
    parser.add_argument("--generations", type=int, default=30)
    parser.add_argument("--seeds", type=int, default=1, help="seeds per creature (evolution or random CPG)")
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per gait (default 10)")
    parser.add_argument("--device", default=None, help="cpu or cuda (default: cuda when present)")
    parser.add_argument("--keep-runs", type=Path, default=None,
                        help="--evolve: keep the run directories here (runs already there are reused)")
    parser.add_argument("--smoke", action="store_true", help="a few seconds: one creature, tiny budgets")
    parser.add_argument("--out", type=Path, default=None, help="also write the table (Markdown) here")
    args = parser.parse_args(argv)

    creatures = [c for c in args.creatures.split(",") if c]
    rows: list[Row] = from_files(args.inputs) if args.inputs else []
    if args.smoke:
        rows += from_random_cpg(["quadruped-2d"], seeds=1, seconds=4.0, device="cpu")
        rows += from_evolution(["quadruped-2d"], task="walk", controller="cpg", population=8, generations=1,
                               seconds=4.0, seed=0, device="cpu", keep=None)
    if args.evolve:
        for task in args.task.split(","):
            for controller in args.controller.split(","):
                for seed in range(args.seeds):
                    rows += from_evolution(creatures, task=task, controller=controller, population=args.population,
                                           generations=args.generations, seconds=args.seconds, seed=seed,
                                           device=args.device, keep=args.keep_runs)
    if args.random_cpg:
        rows += from_random_cpg(creatures, seeds=args.seeds, seconds=args.seconds, device=args.device)
    if not rows:
        parser.error("nothing to measure: give inputs, --evolve, --random-cpg or --smoke")
    text = table(rows)
    print(text)
    if args.out is not None:
        command = "python scripts/bench_loop.py " + " ".join(sys.argv[1:] if argv is None else argv)
        header = (f"# Loop error of gait clips\n\nMeasured {datetime.date.today().isoformat()} on "
                  f"{platform.processor() or platform.machine()} ({platform.system()}), command:\n\n"
                  f"    {command}\n\n")
        args.out.write_text(header + text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

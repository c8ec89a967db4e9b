"""Loop quality of gait clips: the loop error (body-relative pose mismatch at the seam, in body lengths)
of the most periodic window that ``crawlies export --loop`` would cut, one row per gait.

    python scripts/bench_loop.py RUN_DIR [best.json | traj.npz ...]   # gaits you already have
    python scripts/bench_loop.py --evolve                             # evolve every built-in walker now
    python scripts/bench_loop.py --random-cpg --seeds 3               # random periodic CPG controllers
    python scripts/bench_loop.py --smoke                              # seconds-long sanity run (tests)
    python scripts/bench_loop.py --evolve --out benchmarks/loop.md    # write the table

The quality target is a loop error below 2 % of body length for every built-in walker's evolved gait.
Task ``walk-loop`` is ``walk`` with ``loop_weight`` (``--loop-weight``): the fitness that trades distance
for gaits that repeat themselves (see crawlies.kernels.tasks.loop_mismatch). An evolved gait is measured
as ``crawlies export RUN_DIR --loop`` sees it: re-simulated for 3 × the evaluated duration, and searched
with the controller's period (seams a whole number of controller cycles apart are tried too).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import re
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from bench_args import cpu_name


def walkers() -> tuple[str, ...]:
    """Every built-in creature, in library order: all of them walk (crawlers and legged alike), and
    scripts/bench_evolve.py measures the same ten. Read lazily so ``--help`` stays fast."""
    from crawlies.creatures.library import BUILTIN_CREATURES

    return tuple(BUILTIN_CREATURES)


TARGET = 0.02
#: ``walk-loop``'s default loop weight: metres of distance traded per metre of loop mismatch (at 20, 17 of
#: the 18 legged walkers' CPG gaits met the target; at 40, all 36 of theirs, and all 60 gaits of the ten
#: built-ins once the loop term charged near-still bodies: benchmarks/loop.md).
LOOP_WEIGHT = 40.0


@dataclass(frozen=True)
class Row:
    creature: str
    source: str
    controller_period: float | None  # [s], when the controller has one
    window: object  # LoopWindow
    seconds: float  # wall time of the loop search [s]
    body_lengths: float | None = None  # distance walked in the evaluation [body lengths], for evolved gaits


def _measure(traj, creature: str, source: str, controller_period: float | None,
             body_lengths: float | None = None) -> Row:
    from crawlies.creatures.loop import find_loop

    t0 = time.perf_counter()
    window = find_loop(traj, controller_period=controller_period)
    return Row(creature, source, controller_period, window, time.perf_counter() - t0, body_lengths)


def _program_period(program) -> float | None:
    from crawlies.kernels.tasks import controller_period

    return controller_period(program)


def task_label(name: str, loop_weight: float) -> str:
    """The label of a task in the table and in run directory names: ``walk-loop`` becomes ``walk-loopW``."""
    return f"walk-loop{loop_weight:g}" if name == "walk-loop" else name


def task_spec(name: str, loop_weight: float):
    """A task name, ``walk-loop`` (walk with ``loop_weight``) or ``walk-loopW`` (walk with loop weight W), as
    :func:`crawlies.evolve` takes it."""
    match = re.fullmatch(r"walk-loop(\d+(?:\.\d+)?)?", name)
    if match is None:
        return name
    return {"name": "walk", "loop_weight": float(match.group(1)) if match.group(1) else loop_weight}


def from_files(paths: list[str]) -> list[Row]:
    from crawlies.commands.export import load_gait

    rows = []
    for path in paths:
        traj, period = load_gait(path, loop=True)
        rows.append(_measure(traj, traj.creature.name, Path(path).name, period))
    return rows


def from_evolution(creatures, *, task: str, controller: str, population: int, generations: int, seconds: float,
                   seed: int, device: str | None, keep: Path | None, loop_weight: float = LOOP_WEIGHT) -> list[Row]:
    from crawlies import evolve, replay
    from crawlies.commands.export import load_gait

    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        root = keep or Path(scratch)
        task = task_label(task, loop_weight)
        for name in creatures:
            run = root / f"{name}-{task}-{controller}-s{seed}"
            if not (run / "best.json").is_file():  # a kept run is measured again, not evolved again
                evolve(name, task=task_spec(task, loop_weight), controller=controller, population=population,
                       generations=generations, seconds=seconds, seed=seed, device=device, out=run)
            distance = float(replay(run, device=device).score.body_lengths[0])
            traj, period = load_gait(str(run), device=device, loop=True)  # what `crawlies export RUN --loop` sees
            rows.append(_measure(traj, name, f"{task} {controller} seed {seed}", period, distance))
    return rows


def from_random_cpg(creatures, *, seeds: int, seconds: float, device: str | None) -> list[Row]:
    from crawlies.creatures.format import load_creature
    from crawlies.kernels.simulate import simulate
    from crawlies.optim.genomes import CpgConfig, CpgProgram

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
    from crawlies.creatures.loop import MIN_MOTION

    return window.loop_error < TARGET and window.motion >= MIN_MOTION


def table(rows: list[Row]) -> str:
    lines = ["| creature | gait | distance [BL] | controller period [s] | loop period [s] | loop error [% BL] "
             "| worst node [% BL] | velocity error [BL/s] | motion [% BL] | periodicity | periodic | meets target "
             "| search [s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        w = r.window
        period = f"{r.controller_period:.3f}" if r.controller_period is not None else "-"
        distance = f"{r.body_lengths:.2f}" if r.body_lengths is not None else "-"
        lines.append(f"| {r.creature} | {r.source} | {distance} | {period} | {w.period:.3f} | "
                     f"{100 * w.loop_error:.2f} | {100 * w.loop_error_max:.2f} | {w.velocity_error:.3f} | "
                     f"{100 * w.motion:.1f} | {w.periodicity:.3f} | {'yes' if w.periodic else 'no'} | "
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
    parser.add_argument("--creatures", default=None,
                        help="comma-separated (default: every built-in creature, all of them walkers)")
    parser.add_argument("--task", default="walk-loop",
                        help="--evolve: tasks, comma-separated; walk-loop: walk with --loop-weight, walk-loopW: with "
                        "weight W (default walk-loop)")
    parser.add_argument("--loop-weight", type=float, default=LOOP_WEIGHT,
                        help=f"walk-loop: metres of distance per metre of loop mismatch (default {LOOP_WEIGHT:g})")
    parser.add_argument("--controller", default="cpg,opcodes",
                        help="--evolve: controller kinds, comma-separated (default cpg,opcodes)")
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

    creatures = [c for c in (args.creatures or ",".join(walkers())).split(",") if c]
    started, load_before = time.perf_counter(), os.getloadavg()
    rows: list[Row] = from_files(args.inputs) if args.inputs else []
    if args.smoke:
        rows += from_random_cpg(["quadruped-2d"], seeds=1, seconds=4.0, device="cpu")
        rows += from_evolution(["quadruped-2d"], task="walk-loop", controller="cpg", population=8, generations=1,
                               seconds=4.0, seed=0, device="cpu", keep=None)
    if args.evolve:
        for task in args.task.split(","):
            for controller in args.controller.split(","):
                for seed in range(args.seeds):
                    rows += from_evolution(creatures, task=task, controller=controller, population=args.population,
                                           generations=args.generations, seconds=args.seconds, seed=seed,
                                           device=args.device, keep=args.keep_runs, loop_weight=args.loop_weight)
    if args.random_cpg:
        rows += from_random_cpg(creatures, seeds=args.seeds, seconds=args.seconds, device=args.device)
    if not rows:
        parser.error("nothing to measure: give inputs, --evolve, --random-cpg or --smoke")
    text = table(rows)
    print(text)
    if args.out is not None:
        command = "python scripts/bench_loop.py " + " ".join(sys.argv[1:] if argv is None else argv)
        load_after = os.getloadavg()
        header = (f"# Loop error of gait clips\n\nMeasured {datetime.date.today().isoformat()} on {_machine()}, "
                  f"load average {load_before[0]:.1f} at the start and {load_after[0]:.1f} at the end, "
                  f"{(time.perf_counter() - started) / 60:.1f} min in all; command:\n\n    {command}\n\n")
        args.out.write_text(header + text + "\n", encoding="utf-8")
    return 0


def _machine() -> str:
    """CPU model, core count and OS, for the benchmark header."""
    return f"{cpu_name()}, {os.cpu_count()} cores ({platform.system()})"


if __name__ == "__main__":
    raise SystemExit(main())

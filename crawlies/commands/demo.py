"""``crawlies demo``: the main job — evolve a built-in creature and write its MP4 preview.

Embedded defaults evolve ``quadruped-3d`` to walk with an op-code controller — a walk that must also
repeat itself (loop weight 40: plain distance rewards tumbling and hopping, which no animator wants) — then
render the best gait (``best.mp4``), plot fitness over generations (``fitness.png``) and print where
everything is.
Running it again continues (or simply re-renders) the same run directory: nothing is lost.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class DemoPreset:
    creature: str
    controller: str
    population: int
    generations: int
    seconds: float
    size: tuple[int, int]
    loop_weight: float = 40.0  # walk only


FULL = DemoPreset("quadruped-3d", "opcodes", population=128, generations=40, seconds=10.0, size=(640, 480))
QUICK = DemoPreset("quadruped-3d", "opcodes", population=32, generations=8, seconds=4.0, size=(480, 360))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="evolve a built-in creature and render its gait to MP4 (the main job)",
        description=f"Evolve {FULL.creature} to walk ({FULL.population} individuals × {FULL.generations} generations "
        f"× {FULL.seconds:g} s on the CPU by default, well under a minute on 2 cores), then write best.mp4, "
        "fitness.png and the run directory. --quick finishes in seconds.",
    )
    p.add_argument("--quick", action="store_true", help="a small, fast run (seconds on 2 CPU cores)")
    p.add_argument("--creature", default=None, help=f"built-in name or file (default {FULL.creature})")
    p.add_argument("--task", default="walk", help="walk, walk-efficient, jump, climb or reach (default walk)")
    p.add_argument(
        "--loop-weight",
        type=float,
        default=None,
        help=f"walk: metres of distance traded per metre of loop mismatch (default {FULL.loop_weight:g}: a gait "
        "that repeats itself; 0: plain distance)",
    )
    p.add_argument("--controller", choices=("opcodes", "trees", "cpg"), default=None,
                   help=f"controller representation (default {FULL.controller})")
    p.add_argument("--population", type=int, default=None, help="individuals per generation")
    p.add_argument("--generations", type=int, default=None, help="generations after the random start")
    p.add_argument("--seconds", type=float, default=None, help="evaluation length [s]")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when present)")
    p.add_argument("--out", default=None, help="run directory (default demo/<creature>-<controller>[-quick])")
    p.set_defaults(func=_run)


def plot_fitness(log_csv: Path, out_png: Path, *, title: str, unit: str) -> Path:
    """Best and median fitness per generation, from a run's log.csv."""
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(log_csv, newline="") as fh:
        rows = list(csv.DictReader(fh))
    gen = [int(r["generation"]) for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    ax.plot(gen, [float(r["best"]) for r in rows], label="best", lw=2)
    ax.plot(gen, [float(r["median"]) for r in rows], label="median", lw=1.5)
    ax.set_xlabel("generation")
    ax.set_ylabel(f"fitness [{unit}]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_png)
    plt.close(fig)
    return out_png


def _run(args) -> int:
    import sys

    from crawlies.cli import UserError
    from crawlies.commands.evolve import ProgressLine
    from crawlies.commands.render import ProgressBar, caption_for
    from crawlies.evolve import evolve, replay
    from crawlies.render import render_trajectory

    preset = QUICK if args.quick else FULL
    loop_weight = args.loop_weight
    if loop_weight is None:
        loop_weight = preset.loop_weight if args.task == "walk" else 0.0
    task = {"name": args.task, "loop_weight": loop_weight} if loop_weight else args.task
    label = f"{args.task} (loop weight {loop_weight:g})" if loop_weight else args.task
    creature = args.creature or preset.creature
    controller = args.controller or preset.controller
    generations = args.generations if args.generations is not None else preset.generations
    out = Path(args.out or f"demo/{Path(creature).stem}-{controller}{'-quick' if args.quick else ''}")
    resume = (out / "config.toml").exists()
    start = time.perf_counter()
    print(f"crawlies demo: evolving {creature} ({label}, {controller}) into {out}"
          + (" (continuing the run there)" if resume else ""), file=sys.stderr)
    progress = ProgressLine(generations)
    try:
        if resume:
            result = evolve(out=out, resume=True, generations=generations, device=args.device, callbacks=[progress])
        else:
            result = evolve(
                creature, task=task, controller=controller, population=args.population or preset.population,
                generations=generations, seed=args.seed, seconds=args.seconds or preset.seconds,
                device=args.device, out=out, callbacks=[progress],
            )
    except ValueError as exc:
        raise UserError(f"{exc} (use --out for a new run directory)") from exc
    finally:
        progress.close()
    replayed = replay(out, device=args.device, record=True, fps=100.0)
    traj = replayed.recorded()
    traj.metadata["fitness"] = replayed.fitness  # replay's metadata names the task (with its loop weight)
    video = render_trajectory(traj, out / "best.mp4", fps=30, size=preset.size, caption=caption_for(traj, creature),
                              progress=ProgressBar("rendering best.mp4"))
    unit = "m/J" if args.task == "walk-efficient" else "m"
    title = f"{replayed.creature.name}: {traj.metadata['task']}"
    plot = plot_fitness(out / "log.csv", out / "fitness.png", title=title, unit=unit)
    body, distance = result.metrics.get("body_lengths"), result.metrics.get("distance")
    walked = ""
    if body is not None and args.task.startswith("walk"):
        walked = f" ({body:.2f} body lengths)"
        if loop_weight:
            walked = f" (walked {distance:.3f} m, {body:.2f} body lengths)"
    print(f"{replayed.creature.name} evolved to {label}: fitness {result.fitness:.3f} {unit}{walked}"
          + f" in {time.perf_counter() - start:.0f} s")
    for label, path in (("video", video), ("fitness plot", plot), ("run directory", out),
                        ("best genome", out / "best.json")):
        print(f"  {label:<14} {path}")
    return 0

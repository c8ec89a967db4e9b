"""``crawlies demo``: the main job — evolve a built-in creature and write its MP4 preview.

Embedded defaults evolve ``quadruped-3d`` on the natural walk (``natural-walk``: distance along its own
heading, with its feet planted, its body upright and no spin, see :mod:`crawlies.kernels.gait_objective`)
with the gait-structured controller (one stroke shared by the legs, shifted per leg) evolved by CMA-ES, a
walk that must also repeat itself (loop weight 40) — then render the best gait (``best.mp4``), plot fitness over
generations (``fitness.png``), measure the gait (``gait.md``, ``gait-diagram.png``) and print its numbers
beside the distance.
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
    task: str = "natural-walk"
    loop_weight: float = 40.0  # walk tasks only



FULL = DemoPreset("quadruped-3d", "gait", population=64, generations=80, seconds=10.0, size=(640, 480))
QUICK = DemoPreset("quadruped-3d", "gait", population=16, generations=4, seconds=4.0, size=(480, 360))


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
    p.add_argument("--task", default=FULL.task, help="natural-walk, run, turn-left, turn-right (legged creatures), "
                   f"walk, walk-efficient, jump, climb or reach (default {FULL.task})")
    p.add_argument(
        "--loop-weight",
        type=float,
        default=None,
        help=f"walk tasks: metres of fitness traded per metre of loop mismatch (default {FULL.loop_weight:g}: a "
        "gait that repeats itself; 0: none)",
    )
    p.add_argument("--controller", choices=("opcodes", "trees", "cpg", "gait"), default=None,
                   help=f"controller representation (default {FULL.controller})")
    p.add_argument("--optimizer", default=None,
                   help="ga, cmaes, hybrid, grad, nlopt:ALGORITHM (default cmaes for the cpg and gait controllers, "
                   "ga for the others)")
    p.add_argument("--population", type=int, default=None, help="individuals per generation")
    p.add_argument("--generations", type=int, default=None, help="generations after the random start")
    p.add_argument("--seconds", type=float, default=None, help="evaluation length [s]")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when present)")
    p.add_argument("--out", default=None,
                   help="run directory (default demo/<creature>-<controller>[-<optimizer>][-quick], the optimizer "
                   "named unless it is the GA)")
    p.set_defaults(func=_run)


def plot_fitness(log_csv: Path, out_png: Path, *, title: str, unit: str) -> Path:
    """Best and median fitness per generation, from a run's log.csv."""
    import csv

    import matplotlib

    from crawlies.creatures.atomic import atomic_output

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
    try:
        with atomic_output(out_png) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
    return out_png


def _run(args) -> int:
    import sys

    from crawlies.cli import UserError
    from crawlies.commands.checks import check_flag_limits, task_with_options
    from crawlies.commands.evolve import ProgressLine
    from crawlies.commands.render import ProgressBar, caption_for
    from crawlies.creatures.gait import ANALYSIS_FPS
    from crawlies.creatures.limits import InputLimitError
    from crawlies.evolve import evolve
    from crawlies.kernels.tasks import LOOP_TASKS
    from crawlies.motions import default_optimizer
    from crawlies.render import render_trajectory
    from crawlies.replays import replay

    check_flag_limits(args, {"population": "population", "generations": "generations", "seconds": "seconds"})
    preset = QUICK if args.quick else FULL
    loop_weight = args.loop_weight
    if loop_weight is None:
        loop_weight = preset.loop_weight if args.task in LOOP_TASKS else 0.0
    task = task_with_options(args.task, {"loop_weight": loop_weight} if loop_weight else {})
    label = f"{args.task} (loop weight {loop_weight:g})" if loop_weight else args.task
    creature = args.creature or preset.creature
    controller = args.controller or preset.controller
    optimizer = args.optimizer or default_optimizer(controller)
    generations = args.generations if args.generations is not None else preset.generations
    named = f"-{optimizer.replace(':', '-')}" if optimizer != "ga" else ""
    out = Path(args.out or f"demo/{Path(creature).stem}-{controller}{named}{'-quick' if args.quick else ''}")
    resume = (out / "config.toml").exists()
    start = time.perf_counter()
    print(f"crawlies demo: evolving {creature} ({label}, {controller}, {optimizer}) into {out}"
          + (" (continuing the run there)" if resume else ""), file=sys.stderr)
    progress = ProgressLine(generations)
    try:
        if resume:
            result = evolve(out=out, resume=True, generations=generations, device=args.device, callbacks=[progress])
        else:
            result = evolve(
                creature, task=task, controller=controller, optimizer=optimizer,
                population=args.population or preset.population,
                generations=generations, seed=args.seed, seconds=args.seconds or preset.seconds,
                device=args.device, out=out, callbacks=[progress],
            )
    except InputLimitError:
        raise  # a size past its limit: another run directory would not help
    except ValueError as exc:
        raise UserError(f"{exc} (use --out for a new run directory)") from exc
    finally:
        progress.close()
    # One replay, at the frame rate the gait objectives score, feeds the video and the gait report.
    replayed = replay(out, device=args.device, record=True, fps=ANALYSIS_FPS)
    traj = replayed.recorded()
    traj.metadata["fitness"] = replayed.fitness  # replay's metadata names the task (with its loop weight)
    video = render_trajectory(traj, out / "best.mp4", fps=30, size=preset.size, caption=caption_for(traj, creature),
                              progress=ProgressBar("rendering best.mp4"))
    unit = "m/J" if args.task == "walk-efficient" else "m"
    title = f"{replayed.creature.name}: {traj.metadata['task']}"
    plot = plot_fitness(out / "log.csv", out / "fitness.png", title=title, unit=unit)
    report = _gait(replayed, out)
    print(f"{replayed.creature.name} evolved to {label}: fitness {result.fitness:.3f} {unit} in "
          f"{time.perf_counter() - start:.0f} s")
    if report is not None:
        print("  " + gait_line(report))
    paths = [("video", video), ("fitness plot", plot)]
    if report is not None:
        paths += [("gait", out / "gait.md"), ("gait diagram", out / "gait-diagram.png")]
    for name, path in (*paths, ("run directory", out), ("best genome", out / "best.json")):
        print(f"  {name:<14} {path}")
    return 0


def gait_line(report) -> str:
    """One line of the numbers an animator looks at first, from a :class:`~crawlies.creatures.gait.GaitReport`."""
    def num(value, spec: str) -> str:
        return "n/a" if value is None else format(value, spec)

    yaw = f", turned {num(report.net_yaw_deg, '+.0f')}°" if report.net_yaw_deg is not None else ""
    return (f"walked {report.forward_distance:.2f} m along its heading ({report.body_lengths:.1f} body lengths), "
            f"heading error {num(report.heading_error_deg, '.0f')}°{yaw}, feet slip "
            f"{num(report.stance_slip, '.2f')} of its speed, tilt {report.tilt_mean_deg:.0f}°, a foot down "
            f"{100 * report.foot_down_share:.0f} % of the time, gait: {report.gait}")


def _gait(replayed, out: Path):
    """Measure the replayed gait and write its report and plots into ``out`` (None: no foot on the ground)."""
    from crawlies.commands.gait import write_gait_outputs

    try:
        report = replayed.gait_report()
    except ValueError:  # no foot ever touches the ground (a tumble): nothing to measure
        return None
    write_gait_outputs(report, out, source=str(out / "best.json"))
    return report

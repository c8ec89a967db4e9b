"""``crawlies evolve --creature NAME|FILE --task T --controller C --out DIR [--resume] [--config FILE.toml]``."""

from __future__ import annotations

import argparse
import sys
import time

from crawlies.runs import TOP_LEVEL_DEFAULTS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evolve",
        help="evolve a controller for a creature (resumable run directory)",
        description="Evolve a locomotion controller. Flags override the --config file; the run directory "
        "gets config.toml, log.csv, best.json and checkpoints/. After a crash or Ctrl-C, --resume --out DIR "
        "continues from the newest checkpoint and ends as the uninterrupted run would.",
    )
    p.add_argument("--creature", help="built-in name or creature file (.toml/.json)")
    p.add_argument("--task", help="walk, walk-efficient, jump, climb, reach, or a natural-gait task for legged "
                   "creatures: natural-walk (heading, planted feet, upright body, no spin), run, turn-left, "
                   "turn-right; each with optional :key=value weights, e.g. natural-walk:slip_weight=40 "
                   "(default walk)")
    p.add_argument(
        "--loop-weight",
        type=float,
        default=None,
        help="walk tasks only: metres of fitness traded per metre of loop mismatch, so the gait repeats itself "
        "(loopable clips; 0 or unset: plain walk)",
    )
    p.add_argument("--robust", type=int, metavar="K", default=None,
                   help="score each genome as the median fitness of itself and K copies with every continuous "
                        "parameter nudged (see --robust-sigma), so evolution favours gaits that survive small "
                        "changes; each evaluation then simulates 1 + K worlds (0 or unset: the genome alone)")
    p.add_argument("--robust-sigma", type=float, metavar="S", default=None,
                   help="relative size of those nudges (default 0.001)")
    p.add_argument("--muscle-caps", type=float, metavar="F", default=None,
                   help="cap every muscle's force at F × its isometric strength (stiffness × (1 − min_ratio) × "
                        "rest length), for gentler motion; the capped creature, named NAME-capsF, is stored in "
                        "the run directory (unset: the creature's own caps, none for the built-ins)")
    p.add_argument("--controller", help="opcodes, trees, cpg, or gait for legged creatures (one stroke shared by "
                   "every leg, shifted per leg; decodes to a CPG) (default opcodes)")
    p.add_argument("--optimizer", help="ga (default), hybrid; with --controller cpg or gait also cmaes, grad or "
                                       "nlopt:ALGORITHM (e.g. nlopt:LN_BOBYQA)")
    p.add_argument("--population", type=int,
                   help=f"individuals per generation (default {TOP_LEVEL_DEFAULTS['population']})")
    p.add_argument("--generations", type=int,
                   help=f"generations after the random initial one (default {TOP_LEVEL_DEFAULTS['generations']})")
    p.add_argument("--seed", type=int, help="random seed (default 0)")
    p.add_argument("--device", help="cpu or cuda:0 (default: cuda when present)")
    p.add_argument("--seconds", type=float, help="evaluation duration [s] (default 10)")
    p.add_argument("--out", help="run directory (default runs/<creature>-<controller>-<time>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its newest checkpoint")
    p.add_argument("--config", metavar="FILE.toml", help="configuration file (see config.toml of any run)")
    p.add_argument("--islands", type=int, metavar="N", help="island-model GA: N populations of --population each")
    p.add_argument("--migration-interval", type=int, metavar="K", help="migrate every K generations (default 5)")
    p.add_argument("--migrants", type=int, metavar="M", help="best individuals sent to the ring neighbour (default 2)")
    p.add_argument("--ray", nargs="?", const=True, metavar="ADDRESS|auto|local",
                   help="one Ray actor per island (bare: RAY_ADDRESS, else this machine's cluster, else a new one)")
    p.add_argument("--quiet", action="store_true", help="no start line and no progress line")
    p.add_argument("--dry-run", action="store_true",
                   help="check the configuration as a run would and print it (its config.toml); run and write "
                        "nothing")
    p.set_defaults(func=_run)


class ProgressLine:
    """Generation, best and median fitness and evaluations/s on stderr: one carriage-return line on a
    terminal, one line per generation otherwise."""

    def __init__(self, total_generations: int | None = None, stream=None) -> None:
        self.total = total_generations  # or set by start()
        self.label = "gen"
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.previous = None
        self.shown = False

    def start(self, info) -> None:
        """The run's one start line (a :class:`crawlies.RunStart`), before generation 0 is evaluated; it also
        sets the total, in iterations where the optimizer's batches are not all generations (the hybrid's)."""
        self.total = info.iterations
        self.label = "gen" if _in_generations(info.config) else "iter"
        self.stream.write(f"crawlies: {info.describe()}\n")
        self.stream.flush()

    def __call__(self, progress) -> None:
        r, prev = progress.record, self.previous
        rollouts, seconds = (r.rollouts, r.wall_seconds) if prev is None else (
            r.rollouts - prev.rollouts, r.wall_seconds - prev.wall_seconds)
        self.previous = r
        rate = f"  {rollouts / seconds:7.0f} evals/s" if seconds > 0 and (prev or r.iteration == 0) else ""
        eta = ""
        if self.total and r.iteration > 0 and r.wall_seconds > 0 and r.rollouts > 0:
            # at the run's rollout rate, for batches of the size coming next (CMA-ES restarts grow them)
            batch = getattr(progress.optimizer, "next_batch_size", None) or r.rollouts / (r.iteration + 1)
            left = max(0, self.total - r.iteration) * batch * r.wall_seconds / r.rollouts
            eta = f"  ETA {left // 60:.0f}:{left % 60:02.0f}"
        restarts = getattr(progress.optimizer, "restarts", 0)
        restarted = f"  restarts {restarts}" if isinstance(restarts, int) and restarts > 0 else ""
        line = (f"{self.label} {r.iteration:4d}/{self.total}  best {r.best:+.4f}  median {r.median:+.4f}"
                f"{rate}{eta}{restarted}")
        self.stream.write(("\r" + line + "\x1b[K") if self.tty else line + "\n")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _default_out(args) -> str:
    from pathlib import Path

    stem = Path(args.creature).stem if args.creature else "run"
    return str(Path("runs") / f"{stem}-{args.controller or 'opcodes'}-{time.strftime('%Y%m%d-%H%M%S')}")


def _task(args):
    """The task as the flags give it: its name (or ``None``), or a table or string with the options set."""
    from crawlies.cli import UserError
    from crawlies.commands.checks import task_with_options

    table = {"loop_weight": args.loop_weight or None, "robust_copies": args.robust or None,
             "robust_sigma": args.robust_sigma}
    table = {k: v for k, v in table.items() if v is not None}
    if args.robust_sigma is not None and not args.robust:
        raise UserError("--robust-sigma: applies only with --robust K (K > 0)")
    return task_with_options(args.task, table)


def _creature(args):
    """The creature as the flags give it: its name or file, or with --muscle-caps the capped spec."""
    from crawlies.cli import UserError

    if args.muscle_caps is None:
        return args.creature
    if not args.muscle_caps > 0:
        raise UserError(f"--muscle-caps: expected a positive fraction of the isometric strength, "
                        f"got {args.muscle_caps!r}")
    if not args.creature:
        raise UserError("--muscle-caps: expected --creature NAME|FILE, the creature to cap")
    from dataclasses import replace

    from crawlies.creatures.format import load_creature

    spec = load_creature(args.creature).with_muscle_caps(args.muscle_caps)
    return replace(spec, name=f"{spec.name}-caps{args.muscle_caps:g}")


#: Count flags of ``evolve`` and the ``LIMITS`` field each may not exceed (``--seconds`` is checked with the
#: evaluator's step count, in :func:`crawlies.evolve.evolve`).
EVOLVE_FLAG_LIMITS = {"population": "population", "generations": "generations", "islands": "islands",
                      "migration_interval": "generations", "migrants": "population"}


def _run(args) -> int:
    from crawlies.cli import UserError
    from crawlies.commands.checks import check_flag_limits
    from crawlies.evolve import evolve

    check_flag_limits(args, EVOLVE_FLAG_LIMITS)
    if args.resume and not args.out:
        raise UserError("--resume: expected --out DIR naming the run to continue")
    creature = _creature(args)
    from crawlies.distributed import check_ray_flag

    check_ray_flag(args.ray)
    out = args.out or _default_out(args)
    progress = ProgressLine()
    callbacks = () if args.quiet else (progress,)
    settings = {k: getattr(args, k) for k in ("controller", "optimizer", "population", "generations", "seed",
                                               "device", "resume", "config", "seconds", "islands",
                                               "migration_interval", "migrants", "ray")}
    settings["task"] = _task(args)
    settings["out"] = out
    if args.dry_run:
        from crawlies.evolve import check_config

        sys.stdout.write(check_config(creature, **settings).to_toml())
        return 0
    try:
        result = evolve(creature, **settings, callbacks=callbacks,
                        on_start=None if args.quiet else progress.start)
    except KeyboardInterrupt:
        progress.close()
        print(f"crawlies: interrupted; continue with: crawlies evolve --resume --out {out}", file=sys.stderr)
        return 130
    except OSError as exc:
        # A disk that fills up or goes read-only mid-run: checkpoints are written atomically, so the newest
        # complete one is intact and the run continues from it. Before the first one, it is a plain error.
        progress.close()
        from crawlies.runs import RunDirectory

        if isinstance(exc, (FileNotFoundError, IsADirectoryError)) or not RunDirectory(out).checkpoints():
            raise
        print(f"crawlies: error: {exc}; the run's checkpoints are intact: once that is fixed, continue with: "
              f"crawlies evolve --resume --out {out}", file=sys.stderr)
        return 1
    progress.close()
    cfg = result.config
    if result.resumed_from is not None:
        skipped = ", ".join(p.name for p, _ in result.skipped_checkpoints)
        print(f"resumed from {result.resumed_from}" + (f" (unusable, see the warning: {skipped})" if skipped else ""))
    m = result.metrics
    done = len(result.trace) - 1
    unit = "generation" if _in_generations(cfg) else "iteration"
    own = "the genome itself: " if cfg.task.robust_copies else ""  # the fitness is its nudged copies' median
    print(
        f"{result.creature_name} / {cfg.task.label} / {cfg.controller}: best fitness {result.fitness!r} {cfg.task.unit}"
        f" ({own}{m.get('body_lengths', float('nan')):.3f} body lengths) after {done} {unit}{'' if done == 1 else 's'},"
        f" {result.rollouts} rollouts, {result.wall_seconds:.1f} s"
    )
    for name, path in result.files.items():
        print(f"  {name:<10} {path}")
    print(f"replay with: crawlies replay {result.files['best']}")
    return 0


def _in_generations(cfg) -> bool:
    """Whether the run's iterations are all generations (not the hybrid's, which include refinement steps)."""
    return cfg.planned_iterations() == cfg.generations

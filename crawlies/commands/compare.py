"""``crawlies compare --out DIR [--config FILE.toml] [--optimizers A,B] [--creatures X,Y] [--seeds 0-4] ...``."""

from __future__ import annotations

import argparse
import math
import shlex
import sys

#: Flags that take a value, in the order the reconstructed command line lists them.
_VALUE_FLAGS = ("config", "optimizers", "creatures", "tasks", "seeds", "budget", "seconds", "checkpoints", "target",
                "device", "workers", "video_seconds", "checkpoint_seconds", "robustness_copies",
                "robustness_sigma", "out")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare",
        help="compare optimizers at equal rollout budgets (resumable)",
        description="Run optimizers × creatures × tasks × seeds at equal rollout budgets and write results.csv, "
        "summary.md, convergence.png and best_grid.mp4 into --out. Flags override the --config file. Rerunning "
        "the same command skips the runs already finished (an interrupted compare resumes); a run that fails is "
        "recorded as failed and the others go on.",
    )
    p.add_argument("--config", metavar="FILE.toml", help="comparison file (keys: the long flags, plus optimizer "
                   "sections such as [ga], [cmaes], [nlopt], [\"nlopt:LN_BOBYQA\"] and a [controllers] table)")
    p.add_argument("--optimizers", metavar="A,B,...", help="registry names, e.g. ga,cmaes,nlopt:LN_BOBYQA "
                   "(crawlies compare --list-optimizers shows them)")
    p.add_argument("--creatures", metavar="X,Y,...", help="built-in names or creature files")
    p.add_argument("--tasks", metavar="T,...", help="walk, walk-efficient, jump, climb, reach, natural-walk, "
                   "run, turn-left, turn-right, each with optional "
                   ":key=value options, e.g. walk:robust_copies=4 or walk:loop_weight=40 (default walk)")
    p.add_argument("--seeds", metavar="LIST", help="seeds: 0,1,2 or a range 0-4 (default 0,1,2; with fewer than 4, "
                   "no rank test of two optimizers can reach p < 0.05)")
    p.add_argument("--budget", type=int, help="rollouts per run (default 2000; a backward pass counts as one)")
    p.add_argument("--seconds", type=float, help="evaluation duration [s] (default 10)")
    p.add_argument("--checkpoints", type=int, help="budget checkpoints per run in results.csv (default 20)")
    p.add_argument("--target", type=float, help="fitness for 'rollouts to target' (default: the GA's median)")
    p.add_argument("--device", help="cpu or cuda:0 (default: cuda when present)")
    p.add_argument("--workers", type=int, help="runs at once, in separate processes (default 1)")
    p.add_argument("--no-video", dest="video", action="store_false", default=None, help="skip best_grid.mp4")
    p.add_argument("--video-seconds", type=float, help="seconds of each best run in the video (default --seconds)")
    p.add_argument("--checkpoint-seconds", type=float, help="a run checkpoints itself this often [s] (default 60)")
    p.add_argument("--robustness-copies", type=int, metavar="N",
                   help="re-score each run's best genome N times nudged by --robustness-sigma; summary.md reports "
                   "the median (default 31; 0: skip)")
    p.add_argument("--robustness-sigma", type=float, metavar="S", help="relative size of that nudge (default 1e-6)")
    p.add_argument("--retry-failed", action="store_true", help="run again the runs recorded as failed")
    p.add_argument("--mixed-versions", action="store_true",
                   help="put runs made with different package versions (crawlies, warp, numpy, cmaes, nlopt, Python) "
                   "into one table; without it such an --out is refused (summary.md lists each set of versions)")
    p.add_argument("--ray", nargs="?", const=True, metavar="ADDRESS|auto|local",
                   help="every run a Ray task (bare: RAY_ADDRESS, else this machine's cluster, else a new one)")
    p.add_argument("--out", help="output directory (reuse it to resume)")
    p.add_argument("--list-optimizers", action="store_true", help="print the registered optimizers and exit")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_run)


def parse_list(text: str | None) -> tuple[str, ...] | None:
    """``"a, b,c"`` -> ``("a", "b", "c")``; ``None`` stays ``None``."""
    if text is None:
        return None
    return tuple(item.strip() for item in text.split(",") if item.strip())


def parse_seeds(text: str | None) -> tuple[int, ...] | None:
    """``"0,1,2"``, ``"0-4"`` or a mix (``"0-2,7"``) -> the seeds; raises ``ValueError`` naming the flag."""
    from crawlies.creatures.limits import LIMITS, check_count

    if text is None:
        return None
    seeds: list[int] = []
    for item in parse_list(text) or ():
        try:
            low, high = (int(v) for v in item.split("-", 1)) if "-" in item else (int(item),) * 2
        except ValueError:
            raise ValueError(f"--seeds: expected integers or ranges such as 0,1,2 or 0-4, got {text!r}") from None
        if high < low:
            raise ValueError(f"--seeds: expected ranges low-high with low <= high, got {item!r}")
        # counted before the range is expanded: 0-1000000000 is refused, not a billion-element list
        check_count(len(seeds) + high - low + 1, name="--seeds", limit=LIMITS.seeds)
        seeds.extend(range(low, high + 1))
    return tuple(seeds)


class ProgressLines:
    """One stderr line per run: done (with its best fitness, rollouts and wall time) or skipped."""

    def __init__(self, stream=None) -> None:
        self.stream = stream or sys.stderr

    def __call__(self, event) -> None:
        width = len(str(event.total))
        head = f"[{event.index:{width}d}/{event.total}]"
        doc = event.result
        if event.kind == "skip":
            text = f"{head} skip  {event.spec.label} (finished earlier: {doc['status']})"
        elif doc["status"] == "failed":
            text = f"{head} FAIL  {event.spec.label}: {doc.get('message', '')}"
        else:
            best = doc.get("best_fitness")
            best_text = "none" if best is None else f"{best:+.4f}"
            text = (f"{head} done  {event.spec.label}: best {best_text} "
                    f"({doc.get('rollouts', 0)} rollouts, {doc['wall_seconds']:.1f} s)")
        self.stream.write(text + "\n")
        self.stream.flush()


def command_line(args) -> str:
    """The canonical ``crawlies compare`` command of these arguments (quoted in summary.md)."""
    parts = ["crawlies", "compare"]
    for name in _VALUE_FLAGS:
        value = getattr(args, name)
        if value is not None:
            parts += [f"--{name.replace('_', '-')}", str(value)]
    if args.video is False:
        parts.append("--no-video")
    if args.retry_failed:
        parts.append("--retry-failed")
    if args.mixed_versions:
        parts.append("--mixed-versions")
    return shlex.join(parts)


#: Count and duration flags of ``compare`` and the ``LIMITS`` field each may not exceed.
COMPARE_FLAG_LIMITS = {"budget": "budget", "checkpoints": "checkpoints", "workers": "workers",
                       "robustness_copies": "perturb", "seconds": "seconds", "video_seconds": "seconds"}


def _run(args) -> int:
    from crawlies.cli import UserError
    from crawlies.commands.checks import check_flag_limits

    if args.list_optimizers:
        from crawlies.optim import OPTIMIZERS

        print("\n".join(sorted(OPTIMIZERS)))
        return 0
    if not args.out:
        raise UserError("--out: expected an output directory, got none")
    check_flag_limits(args, COMPARE_FLAG_LIMITS)
    for name in ("budget", "checkpoints", "workers"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise UserError(f"--{name}: expected an integer >= 1, got {v}")
    from crawlies.comparison import compare
    from crawlies.distributed import check_ray_flag, ray_executor

    check_ray_flag(args.ray)
    overrides = {
        "optimizers": parse_list(args.optimizers),
        "creatures": parse_list(args.creatures),
        "tasks": parse_list(args.tasks),
        "seeds": parse_seeds(args.seeds),
        "budget": args.budget,
        "seconds": args.seconds,
        "checkpoints": args.checkpoints,
        "target": args.target,
        "device": args.device,
        "workers": args.workers,
        "video": args.video,
        "video_seconds": args.video_seconds,
        "checkpoint_seconds": args.checkpoint_seconds,
        "robustness_copies": args.robustness_copies,
        "robustness_sigma": args.robustness_sigma,
    }
    try:
        result = compare(args.config, out=args.out, retry_failed=args.retry_failed, mixed_versions=args.mixed_versions,
                         command=command_line(args),
                         progress=None if args.quiet else ProgressLines(),
                         executor=ray_executor(args.ray) if args.ray else None, **overrides)
    except KeyboardInterrupt:
        print("crawlies: interrupted; finished runs are saved: rerun the same command to continue", file=sys.stderr)
        return 130
    except OSError as exc:
        if isinstance(exc, (FileNotFoundError, IsADirectoryError)):
            raise  # a path the user gave: the usual one-line input error
        print(f"crawlies: error: {exc}; finished runs are saved: once that is fixed, rerun the same command to "
              "continue", file=sys.stderr)
        return 1
    _print_table(result)
    return 0


def _print_table(result) -> None:
    from crawlies.optim.compare_summary import verdict, versions_text

    rows = result.summary
    print(f"{result.ran} runs done, {result.skipped} found finished, {result.wall_seconds:.1f} s")
    print(versions_text(result.runs).replace("**", "").replace("`", ""))
    width = max(len(r.optimizer) for r in rows)
    for creature in result.config.creatures:
        for task in result.config.tasks:
            print(f"\n{creature} / {task} (median best fitness at {result.config.budget} rollouts, [IQR], failed, "
                  "best nudged)")
            cell = sorted((r for r in rows if r.creature == creature and r.task == task),
                          key=lambda r: -r.median if math.isfinite(r.median) else math.inf)
            for r in cell:
                nudged = "" if math.isnan(r.nudged_median) else f"  nudged {r.nudged_median:+.4f}"
                print(f"  {r.optimizer:<{width}}  {r.median:+.4f}  [{r.q25:+.4f}, {r.q75:+.4f}]  {r.failed}/{r.runs}"
                      f"{nudged}")
    print("\n" + verdict(result.config, rows).replace("**", ""))
    for name, path in result.files.items():
        print(f"  {name:<12} {path}")

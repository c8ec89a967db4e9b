"""Gait quality: what the evolved motions look like, measured as an animator would, per creature × task ×
controller × seed at the default budget (64 individuals × 250 generations × 10 s), against the natural-walk
targets of issue 36.

    python scripts/bench_gait.py --out benchmarks/gait --jobs 16      # the full table (parallel processes)
    python scripts/bench_gait.py --report benchmarks/gait             # re-tabulate the runs already there
    python scripts/bench_gait.py --smoke --out /tmp/g                 # seconds-long sanity run (tests)

Controllers: ``opcodes``, ``cpg``, ``gait``, ``gait-feedback`` (the gait controller with ``[gait]
contact_feedback = true``) and ``gait-feedback-limit`` (the same with ``feedback_limit = 0.8``), all evolved by
the GA, and ``gait-cmaes`` / ``gait-feedback-limit-cmaes`` (the gait controller, open loop or with the limited
feedback, evolved by CMA-ES with the same population and generations). Tasks: ``walk``
(plain COM distance), ``walk-loop`` (walk with loop weight 40, the old demo's), ``natural-walk``
(:mod:`crawlies.kernels.gait_objective`). Every run's best genome is replayed at 50 frames per second and
measured by :func:`crawlies.gait_report` (feet: the legs' feet for a legged creature, else the nodes that touch
the ground), then nudged 31 times (relative noise 1e-6, as ``crawlies replay --perturb 31``) for the median
distance. Finished runs are skipped on a rerun, so an interrupted benchmark continues where it stopped.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

LEGGED = ("quadruped-2d", "biped-2d", "jumper-2d", "quadruped-3d", "hexapod-3d", "crab-3d")
LIMBLESS = ("worm-2d", "inchworm-2d", "snake-3d", "starfish-3d")
PLANAR = ("quadruped-2d", "biped-2d", "jumper-2d", "worm-2d", "inchworm-2d")
TASKS = {"walk": "walk", "walk-loop": "walk:loop_weight=40", "natural-walk": "natural-walk",
         "turn-left": "turn-left", "turn-right": "turn-right", "run": "run"}
#: Tasks a 2D creature cannot do (it cannot yaw).
TASKS_3D = ("turn-left", "turn-right")
#: The run task's target speed [body lengths / s] (its default ``target_speed``).
RUN_SPEED = 2.5
CONTROLLERS = ("opcodes", "cpg", "gait", "gait-feedback", "gait-feedback-limit", "gait-cmaes",
               "gait-feedback-limit-cmaes")
#: Controllers that are another's with another optimizer or a config section: name -> (controller, optimizer,
#: TOML of the run's config file). The others run with the GA.
VARIANTS = {"gait-feedback": ("gait", "ga", "[gait]\ncontact_feedback = true\n"),
            "gait-feedback-limit": ("gait", "ga", "[gait]\ncontact_feedback = true\nfeedback_limit = 0.8\n"),
            "gait-cmaes": ("gait", "cmaes", ""),
            "gait-feedback-limit-cmaes": ("gait", "cmaes", "[gait]\ncontact_feedback = true\nfeedback_limit = 0.8\n"),
            # CMA-ES restarted (IPOP) when its best has not risen by 0.05 m in 30 generations (what crawlies
            # motions uses, crawlies.motions.GAIT_SECTIONS), and that with the gait controller's stance warp
            "gait-cmaes-restart": ("gait", "cmaes", "[cmaes]\nstagnation = 30\nstagnation_tolerance = 0.05\n"),
            "gait-warp-restart": ("gait", "cmaes", "[cmaes]\nstagnation = 30\nstagnation_tolerance = 0.05\n\n"
                                  "[gait]\nstance_warp = true\n")}
FIELDS = ("creature", "task", "controller", "seed", "fitness", "body_lengths", "nudged_body_lengths",
          "heading_error_deg", "net_yaw_deg", "straightness", "stance_slip", "tilt_mean_deg", "foot_contact_share",
          "foot_down_share", "duty_min", "duty_max", "loop_error_pct", "gait", "stride_frequency", "froude",
          "cost_of_transport", "jitter", "meets", "misses", "wall_seconds", "rollouts")


def targets(r: dict) -> list[str]:
    """The targets of issue 36 that a result row misses; an empty list means all are met.

    Walks (every walk task is judged against the natural walk's targets): heading, yaw, straightness, slip,
    tilt, feet-only contacts, a foot down, loop, duty factors, distance. Turns: ≥ 90° of yaw in 10 s in the
    commanded direction, with the walk's slip and tilt limits. The run: the run task's own speed (≥ 2.5 body
    lengths per second) with the walk's heading, slip and tilt limits.
    """
    slip = r["stance_slip"] is not None and r["stance_slip"] <= 0.15
    tilt = r["tilt_mean_deg"] <= 10.0
    heading = r["heading_error_deg"] is not None and r["heading_error_deg"] <= 15.0
    if r["task"] in TASKS_3D:
        sign = 1.0 if r["task"] == "turn-left" else -1.0
        yaw = r["net_yaw_deg"] is not None and sign * r["net_yaw_deg"] * 10.0 / r.get("duration", 10.0) >= 90.0
        checks = [("turn", yaw), ("slip", slip), ("tilt", tilt)]
    elif r["task"] == "run":
        fast = r["body_lengths"] / r.get("duration", 10.0) >= RUN_SPEED
        checks = [("speed", fast), ("heading", heading), ("slip", slip), ("tilt", tilt)]
    else:
        checks = [
            ("heading", heading),
            ("yaw", r["net_yaw_deg"] is None or abs(r["net_yaw_deg"]) <= 20.0),
            ("straightness", r["straightness"] is not None and r["straightness"] >= 0.9),
            ("slip", slip),
            ("tilt", tilt),
            ("foot contacts", r["foot_contact_share"] >= 0.9),
            ("foot down", r["foot_down_share"] >= 0.9),
            ("loop", r["loop_error_pct"] is not None and r["loop_error_pct"] <= 1.0),
            ("duty", 0.3 <= r["duty_min"] and r["duty_max"] <= 0.8),
            ("distance", r["body_lengths"] >= 3.0),
        ]
    return [name for name, ok in checks if not ok]


def run_cell(cell: tuple[str, str, str, int, str, dict]) -> dict:
    """Evolve (or reuse) one run and measure its best gait; returns a result row."""
    import crawlies
    from crawlies.creatures.gait import ANALYSIS_FPS
    from crawlies.replays import replay

    creature, task, controller, seed, root, budget = cell
    run_dir = Path(root) / "runs" / f"{creature}-{task}-{controller}-s{seed}"
    t0 = time.perf_counter()
    if (run_dir / "best.json").exists() and (run_dir / "gait.json").exists():
        return json.loads((run_dir / "gait.json").read_text())
    resume = (run_dir / "config.toml").exists()
    kind, optimizer, section = VARIANTS.get(controller, (controller, "ga", ""))
    config = None
    if section:
        config = Path(root) / f"{controller}.toml"
        config.parent.mkdir(parents=True, exist_ok=True)
        tmp = config.with_name(f".{config.name}.{os.getpid()}")
        tmp.write_text(section)
        tmp.replace(config)  # whole, whichever process wrote it last
    result = crawlies.evolve(out=run_dir, resume=True) if resume else crawlies.evolve(
        creature, task=TASKS[task], controller=kind, optimizer=optimizer, seed=seed, device="cpu", out=run_dir,
        config=config, **budget)
    replayed = replay(run_dir / "best.json", record=True, fps=ANALYSIS_FPS)
    nudged = replay(run_dir / "best.json", perturb=31, sigma=1e-6)
    report = replayed.gait_report()
    duties = [f.duty_factor for f in report.feet]
    row = {"creature": creature, "task": task, "controller": controller, "seed": seed, "fitness": result.fitness,
           "body_lengths": report.body_lengths,
           "nudged_body_lengths": statistics.median(nudged.perturbed.body_lengths.tolist()),
           **{k: getattr(report, k) for k in ("heading_error_deg", "net_yaw_deg", "straightness", "stance_slip",
                                              "tilt_mean_deg", "foot_contact_share", "foot_down_share", "gait",
                                              "stride_frequency", "froude", "cost_of_transport", "jitter")},
           "duty_min": min(duties), "duty_max": max(duties), "duration": report.duration,
           "loop_error_pct": None if report.loop_error is None else 100.0 * report.loop_error,
           "wall_seconds": result.wall_seconds if not resume else time.perf_counter() - t0,
           "rollouts": result.rollouts}
    misses = targets(row)
    row.update(meets=not misses, misses=", ".join(misses))
    (run_dir / "gait.json").write_text(json.dumps(row, indent=1))
    return row


def _fmt(value, spec: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return format(value, spec)


TARGET_NAMES = ("heading", "yaw", "straightness", "slip", "tilt", "foot contacts", "foot down", "loop", "duty",
                "distance", "turn", "speed")


def _present(rows: list[dict]) -> tuple[list[str], list[str]]:
    """The controllers (:data:`CONTROLLERS`, then the other variants) and the tasks that ``rows`` hold, in order."""
    held = {r["controller"] for r in rows}, {r["task"] for r in rows}
    return ([c for c in dict.fromkeys((*CONTROLLERS, *VARIANTS)) if c in held[0]],
            [t for t in TASKS if t in held[1]])


def _medians(rows: list[dict]) -> str:
    """One row per task × controller: run count, median metrics, then misses per target."""
    head = ("| task | controller | runs | BL | slip | heading° | tilt° | feet-only | foot down | "
            + " | ".join(TARGET_NAMES) + " |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    controllers, tasks = _present(rows)
    for t in tasks:
        for c in controllers:
            group = [r for r in rows if r["task"] == t and r["controller"] == c]
            if not group:
                continue

            def med(key: str, group=group) -> float | None:
                values = [r[key] for r in group if r[key] is not None]
                return statistics.median(values) if values else None

            missed = [sum(name in r["misses"].split(", ") for r in group) for name in TARGET_NAMES]
            lines.append(f"| {t} | {c} | {len(group)} | {_fmt(med('body_lengths'), '.1f')} | "
                         f"{_fmt(med('stance_slip'), '.2f')} | {_fmt(med('heading_error_deg'), '.0f')} | "
                         f"{_fmt(med('tilt_mean_deg'), '.0f')} | {_fmt(100 * med('foot_contact_share'), '.0f')} % | "
                         f"{_fmt(100 * med('foot_down_share'), '.0f')} % | " + " | ".join(map(str, missed)) + " |")
    return "\n".join(lines)


def summary(rows: list[dict], *, command: str, budget: dict, commit: str | None = None,
            measured: str | None = None) -> str:
    """The results page: device, commit, command, table, reading."""
    commit = commit or subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                      cwd=Path(__file__).resolve().parents[1]).stdout.strip() or "unknown"
    head = ("| creature | task | controller | seed | BL | nudged BL | heading° | yaw° | straight | slip | tilt° | "
            "feet-only | foot down | duty | loop % | gait | misses |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in sorted(rows, key=lambda r: (r["creature"], list(TASKS).index(r["task"]), r["controller"], r["seed"])):
        lines.append(
            f"| {r['creature']} | {r['task']} | {r['controller']} | {r['seed']} | {_fmt(r['body_lengths'], '.2f')} | "
            f"{_fmt(r['nudged_body_lengths'], '.2f')} | {_fmt(r['heading_error_deg'], '.0f')} | "
            f"{_fmt(r['net_yaw_deg'], '+.0f')} | {_fmt(r['straightness'], '.2f')} | {_fmt(r['stance_slip'], '.2f')} | "
            f"{_fmt(r['tilt_mean_deg'], '.0f')} | {_fmt(100 * r['foot_contact_share'], '.0f')} % | "
            f"{_fmt(100 * r['foot_down_share'], '.0f')} % | {r['duty_min']:.2f}–{r['duty_max']:.2f} | "
            f"{_fmt(r['loop_error_pct'], '.2f')} | {r['gait']} | {r['misses'] or '**all met**'} |")
    cmaes = ", ".join(name for name, (_, optimizer, _) in VARIANTS.items() if optimizer == "cmaes")
    controllers, tasks = _present(rows)
    met = {(t, c): sum(1 for r in rows if r["task"] == t and r["controller"] == c and r["meets"]) for t in tasks
           for c in controllers}
    counts = {(t, c): sum(1 for r in rows if r["task"] == t and r["controller"] == c) for t in tasks
              for c in controllers}
    tally = ["| task | " + " | ".join(controllers) + " |", "|---|" + "---|" * len(controllers)]
    for t in tasks:
        tally.append(f"| {t} | " + " | ".join(f"{met[t, c]} / {counts[t, c]}" for c in controllers) + " |")
    tally += ["", "Medians over the runs of each task and controller, and how many runs miss each target:", "",
              _medians(rows)]
    measured = measured or (f"Measured {datetime.date.today()} on {platform.processor() or 'cpu'} ({os.cpu_count()} "
                            f"cores, {platform.system()}, Python {platform.python_version()}), device cpu")
    return (f"# Gait quality of evolved motion\n\n{measured}, commit {commit}; budget "
            f"{budget or 'the defaults (64 x 250 x 10 s; the GA, or CMA-ES for ' + cmaes + ')'}; "
            f"command:\n\n    {command}\n\n"
            "Runs that meet every target of their task: walks, the natural walk's (heading ≤ 15°, |yaw| ≤ 20°, "
            "straightness ≥ 0.9, slip ≤ 0.15, tilt ≤ 10°, ≥ 90 % of contacts by feet, a foot down in ≥ 90 % of "
            "frames, loop error ≤ 1 % BL, every duty factor in 0.3–0.8, ≥ 3 body lengths); turns, ≥ 90° of yaw in "
            "10 s in the commanded direction with slip ≤ 0.15 and tilt ≤ 10°; the run, ≥ 2.5 body lengths/s with "
            "heading ≤ 15°, slip ≤ 0.15 and tilt ≤ 10°:\n\n" + "\n".join(tally) + "\n\nEvery run:\n\n"
            + "\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--creatures", default=",".join(LEGGED))
    p.add_argument("--tasks", default=",".join(TASKS))
    p.add_argument("--controllers", default=",".join(CONTROLLERS))
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--generations", type=int, default=None, help="GA generations (default: the GA's own)")
    p.add_argument("--jobs", type=int, default=1, help="runs in parallel, one process each (default 1)")
    p.add_argument("--out", type=Path, default=Path("benchmarks/gait"))
    p.add_argument("--report", type=Path, default=None, help="tabulate the gait.json files under this folder")
    p.add_argument("--smoke", action="store_true", help="one tiny run, for tests")
    p.add_argument("--commit", default=None, help="the commit to name (default: git's HEAD, for a copy without .git)")
    args = p.parse_args(argv)
    command = "python scripts/bench_gait.py " + " ".join(argv if argv is not None else sys.argv[1:])
    budget = {} if args.generations is None else {"generations": args.generations}
    if args.smoke:
        args.creatures, args.tasks, args.controllers, args.seeds = "quadruped-2d", "natural-walk", "gait", "0"
        budget = {"population": 6, "generations": 1, "seconds": 1.0}
    if args.report is not None:
        rows = [json.loads(f.read_text()) for f in sorted(args.report.glob("runs/*/gait.json"))]
        for row in rows:  # judged again, so a change of targets() applies to runs measured before it
            misses = targets(row)
            row.update(meets=not misses, misses=", ".join(misses))
        out = args.report
    else:
        if not 1 <= args.jobs <= 256:
            p.error(f"--jobs: expected 1 to 256, got {args.jobs}")
        # Tasks outermost, in the order given: a benchmark cut short has whole tasks done first.
        cells = [(c, t, k, int(s), str(args.out), budget) for t in args.tasks.split(",")
                 for k in args.controllers.split(",") for c in args.creatures.split(",") for s in args.seeds.split(",")
                 if not (t in TASKS_3D and c in PLANAR)]
        if unknown := {t for _, t, *_ in cells} - set(TASKS):
            p.error(f"--tasks: unknown {sorted(unknown)}; expected some of {','.join(TASKS)}")
        rows = []
        t0 = time.perf_counter()
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            for k, row in enumerate(pool.map(run_cell, cells), 1):
                rows.append(row)
                eta = (time.perf_counter() - t0) / k * (len(cells) - k)
                print(f"[{k}/{len(cells)}, ETA {eta / 60:.0f} min] {row['creature']} {row['task']} {row['controller']} "
                      f"seed {row['seed']}: {row['body_lengths']:.2f} BL, misses: {row['misses'] or 'none'}",
                      file=sys.stderr, flush=True)
        out = args.out
    measured = None if args.report is None else (f"Tabulated {datetime.date.today()} from the runs under {out} (each "
                                                 "run's gait.json, measured where it ran: see README.md there)")
    text = summary(rows, command=command, budget=budget, commit=args.commit, measured=measured)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.md").write_text(text)
    with open(out / "results.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, FIELDS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
